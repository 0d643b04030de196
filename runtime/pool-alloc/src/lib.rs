//! A global allocator for hot loops that call code which allocates per call.
//!
//! tract (the ONNX engine of the policy task) allocates every node's output tensor on each
//! run and frees it on the next: about 30 allocations and 30 frees per GRU step. Through the
//! system allocator each of those may take a lock, touch `brk`/`mmap`, or walk a free list of
//! unbounded length. [`PoolAllocator`] removes all of that for the threads that opt in:
//!
//! - A thread calls [`pool_this_thread`] once (the policy task does, at construction on its
//!   own thread). From then on its allocations come from **size classes** (powers of two,
//!   16 B … 16 MiB) carved out of one arena that is mapped once, the first time it is needed.
//! - A freed pool block goes back onto its class's free list: the owning thread's private
//!   list when it frees its own block, or a lock-free shared list when another thread frees
//!   it (pushed with a CAS, taken back whole with one `swap`, so there is no ABA hazard).
//! - After a warm-up that has seen the loop's peak demand once, every request is a pop from a
//!   free list: O(1), no lock, no syscall, no call into the system allocator. The
//!   `system_calls` counter of [`thread_stats`] proves it in tests.
//! - Every other thread, and any request larger than the largest class or made after the
//!   arena is full, goes to the system allocator unchanged (counted as a `miss` on a pooled
//!   thread).
//!
//! Memory from the pool is never returned to the operating system: pools are for loops with
//! a steady working set.
//!
//! ```
//! use doggy_pool_alloc::{pool_this_thread, thread_stats, PoolAllocator};
//!
//! #[global_allocator]
//! static ALLOCATOR: PoolAllocator = PoolAllocator;
//!
//! let _guard = pool_this_thread();
//! let warm = vec![0u8; 1000]; // first request of its class: carved from the arena
//! drop(warm);
//! let before = thread_stats();
//! for _ in 0..100 {
//!     let v = vec![1.0f32; 256]; // a recycled block every time
//!     assert_eq!(v.len(), 256);
//! }
//! let after = thread_stats();
//! assert_eq!(after.system_calls, before.system_calls);
//! assert!(after.pool_allocs >= before.pool_allocs + 100);
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ptr;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};

/// Smallest block: 16 bytes (2^4), enough for the intrusive free-list link.
const MIN_SHIFT: u32 = 4;
/// Largest block: 16 MiB (2^24).
const MAX_SHIFT: u32 = 24;
const CLASSES: usize = (MAX_SHIFT - MIN_SHIFT + 1) as usize;
/// Virtual size of the arena. It is only touched where blocks are carved, but `mlockall`
/// (MCL_FUTURE) makes a mapping resident at once, so keep it modest.
pub const ARENA_BYTES: usize = 64 << 20;
/// A thread carves small blocks from a private chunk of this size, so carving needs no
/// atomic per block.
const CHUNK_BYTES: usize = 1 << 20;

/// The arena: mapped once, never unmapped.
static ARENA_BASE: AtomicUsize = AtomicUsize::new(0);
/// Bytes of the arena handed out as chunks or large blocks.
static ARENA_USED: AtomicUsize = AtomicUsize::new(0);
/// 0: not mapped, 1: mapping in progress, 2: mapped, 3: mapping failed.
static ARENA_STATE: AtomicUsize = AtomicUsize::new(0);

/// Blocks freed by a thread that does not own a pool list for them, per class.
static SHARED_FREE: [AtomicPtr<u8>; CLASSES] = [const { AtomicPtr::new(ptr::null_mut()) }; CLASSES];
static SHARED_FREES: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static POOLED: Cell<bool> = const { Cell::new(false) };
    static LOCAL_FREE: [Cell<*mut u8>; CLASSES] = const { [const { Cell::new(ptr::null_mut()) }; CLASSES] };
    static CHUNK_NEXT: Cell<usize> = const { Cell::new(0) };
    static CHUNK_END: Cell<usize> = const { Cell::new(0) };
    static STATS: Cell<Stats> = const { Cell::new(Stats::ZERO) };
}

/// What the allocator did on the calling thread (counts since the thread started).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Stats {
    /// Calls forwarded to the system allocator (alloc, realloc or free).
    pub system_calls: u64,
    /// Allocations served from a pool free list or freshly carved pool memory.
    pub pool_allocs: u64,
    /// Of those, blocks carved from the arena (not recycled): growth of the working set.
    pub carved: u64,
    /// Pool blocks returned (to this thread's list or the shared list).
    pub pool_frees: u64,
    /// Requests a pooled thread had to send to the system allocator (too large, arena full).
    pub misses: u64,
}

impl Stats {
    const ZERO: Stats = Stats {
        system_calls: 0,
        pool_allocs: 0,
        carved: 0,
        pool_frees: 0,
        misses: 0,
    };
}

fn bump(f: impl FnOnce(&mut Stats)) {
    // `try_with`: the allocator also runs while thread-locals are being torn down.
    let _ = STATS.try_with(|s| {
        let mut v = s.get();
        f(&mut v);
        s.set(v);
    });
}

/// The calling thread's counters.
pub fn thread_stats() -> Stats {
    STATS.try_with(Cell::get).unwrap_or_default()
}

/// Bytes of the arena in use by all threads (chunks and large blocks), for reports.
pub fn arena_used_bytes() -> usize {
    ARENA_USED.load(Ordering::Relaxed)
}

/// While alive, the calling thread is pooled. Dropping it (on the same thread) hands the
/// thread's free blocks to the shared lists so that no pool memory is stranded.
pub struct PoolGuard {
    // Not Send: the guard must be dropped on the thread it pooled.
    _not_send: std::marker::PhantomData<*const ()>,
}

/// Serve the calling thread's allocations from the pools from now on (until the guard is
/// dropped). Call it on the thread that runs the hot loop, before its warm-up. Harmless when
/// [`PoolAllocator`] is not the global allocator (nothing changes then; see
/// [`is_global_allocator`]).
pub fn pool_this_thread() -> PoolGuard {
    POOLED.with(|p| p.set(true));
    PoolGuard {
        _not_send: std::marker::PhantomData,
    }
}

impl Drop for PoolGuard {
    fn drop(&mut self) {
        POOLED.with(|p| p.set(false));
        let _ = LOCAL_FREE.try_with(|lists| {
            for (class, head) in lists.iter().enumerate() {
                let mut p = head.replace(ptr::null_mut());
                while !p.is_null() {
                    // SAFETY: `p` is a free pool block of this class; its first word is the link.
                    let next = unsafe { p.cast::<*mut u8>().read() };
                    push_shared(class, p);
                    p = next;
                }
            }
        });
    }
}

/// Is [`PoolAllocator`] this program's global allocator? (Allocates a probe block once.)
pub fn is_global_allocator() -> bool {
    let b = std::hint::black_box(Box::new(0u64));
    drop(b);
    PROBED.load(Ordering::Relaxed)
}
static PROBED: AtomicBool = AtomicBool::new(false);

fn note_probe() {
    // A load first: no shared cache-line write on every allocation.
    if !PROBED.load(Ordering::Relaxed) {
        PROBED.store(true, Ordering::Relaxed);
    }
}

fn class_of(layout: Layout) -> Option<usize> {
    let need = layout.size().max(layout.align()).max(1 << MIN_SHIFT);
    let shift = need.next_power_of_two().trailing_zeros();
    (shift <= MAX_SHIFT).then(|| (shift - MIN_SHIFT) as usize)
}

fn class_bytes(class: usize) -> usize {
    1 << (class as u32 + MIN_SHIFT)
}

fn in_arena(p: *mut u8) -> bool {
    let base = ARENA_BASE.load(Ordering::Acquire);
    let a = p as usize;
    base != 0 && a >= base && a < base + ARENA_BYTES
}

fn arena_base() -> Option<usize> {
    loop {
        match ARENA_STATE.load(Ordering::Acquire) {
            2 => return Some(ARENA_BASE.load(Ordering::Acquire)),
            3 => return None,
            0 => {
                if ARENA_STATE
                    .compare_exchange(0, 1, Ordering::AcqRel, Ordering::Acquire)
                    .is_ok()
                {
                    // SAFETY: a fresh private anonymous mapping; no existing memory is touched.
                    let p = unsafe {
                        libc::mmap(
                            ptr::null_mut(),
                            ARENA_BYTES,
                            libc::PROT_READ | libc::PROT_WRITE,
                            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS | libc::MAP_NORESERVE,
                            -1,
                            0,
                        )
                    };
                    if p == libc::MAP_FAILED {
                        ARENA_STATE.store(3, Ordering::Release);
                        return None;
                    }
                    ARENA_BASE.store(p as usize, Ordering::Release);
                    ARENA_STATE.store(2, Ordering::Release);
                }
            }
            _ => std::hint::spin_loop(),
        }
    }
}

/// Reserve `bytes` (a multiple of `align`, a power of two ≤ the arena's page alignment or a
/// class size) from the arena.
fn arena_take(bytes: usize, align: usize) -> Option<usize> {
    let base = arena_base()?;
    let mut used = ARENA_USED.load(Ordering::Relaxed);
    loop {
        let start = (base + used).next_multiple_of(align);
        let end = start + bytes;
        if end > base + ARENA_BYTES {
            return None;
        }
        match ARENA_USED.compare_exchange_weak(
            used,
            end - base,
            Ordering::AcqRel,
            Ordering::Relaxed,
        ) {
            Ok(_) => return Some(start),
            Err(now) => used = now,
        }
    }
}

fn carve(class: usize) -> *mut u8 {
    let size = class_bytes(class);
    if size > CHUNK_BYTES / 4 {
        // Large blocks come straight from the arena, aligned to their size.
        return arena_take(size, size).map_or(ptr::null_mut(), |a| a as *mut u8);
    }
    let (next, end) = (CHUNK_NEXT.get(), CHUNK_END.get());
    let start = next.next_multiple_of(size);
    if next != 0 && start + size <= end {
        CHUNK_NEXT.set(start + size);
        return start as *mut u8;
    }
    match arena_take(CHUNK_BYTES, CHUNK_BYTES) {
        Some(chunk) => {
            CHUNK_NEXT.set(chunk + size);
            CHUNK_END.set(chunk + CHUNK_BYTES);
            chunk as *mut u8
        }
        None => ptr::null_mut(),
    }
}

fn push_shared(class: usize, p: *mut u8) {
    let head = &SHARED_FREE[class];
    let mut cur = head.load(Ordering::Relaxed);
    loop {
        // SAFETY: `p` is a free pool block of at least 16 bytes owned by us until published.
        unsafe { p.cast::<*mut u8>().write(cur) };
        match head.compare_exchange_weak(cur, p, Ordering::Release, Ordering::Relaxed) {
            Ok(_) => return,
            Err(now) => cur = now,
        }
    }
}

/// Pop a block of `class` for a pooled thread: own list, then the whole shared list, then
/// fresh arena memory.
fn pool_alloc(class: usize) -> *mut u8 {
    let popped = LOCAL_FREE.with(|lists| {
        let head = &lists[class];
        let mut p = head.get();
        if p.is_null() {
            // Take every block other threads returned, at once: no ABA with a swap.
            p = SHARED_FREE[class].swap(ptr::null_mut(), Ordering::Acquire);
        }
        if p.is_null() {
            return p;
        }
        // SAFETY: `p` heads a list of free blocks of this class; the first word links them.
        head.set(unsafe { p.cast::<*mut u8>().read() });
        p
    });
    if !popped.is_null() {
        bump(|s| s.pool_allocs += 1);
        return popped;
    }
    let p = carve(class);
    if !p.is_null() {
        bump(|s| {
            s.pool_allocs += 1;
            s.carved += 1;
        });
    }
    p
}

fn pool_free(class: usize, p: *mut u8) {
    bump(|s| s.pool_frees += 1);
    let pooled = POOLED.try_with(Cell::get).unwrap_or(false);
    if pooled {
        let pushed = LOCAL_FREE.try_with(|lists| {
            let head = &lists[class];
            // SAFETY: `p` is a pool block of this class being freed; we own it now.
            unsafe { p.cast::<*mut u8>().write(head.get()) };
            head.set(p);
        });
        if pushed.is_ok() {
            return;
        }
    }
    SHARED_FREES.fetch_add(1, Ordering::Relaxed);
    push_shared(class, p);
}

fn pooled() -> bool {
    POOLED.try_with(Cell::get).unwrap_or(false)
}

/// The allocator. Install it with `#[global_allocator]` in a binary (or test) whose hot
/// threads call [`pool_this_thread`].
pub struct PoolAllocator;

// SAFETY: pool blocks are disjoint ranges of one never-unmapped arena, each handed out to one
// owner at a time (free lists are thread-private or CAS/swap-published); a block's class is a
// pure function of its layout, which `dealloc`/`realloc` receive unchanged; everything else
// is forwarded to the system allocator.
unsafe impl GlobalAlloc for PoolAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_probe();
        if pooled() {
            if let Some(class) = class_of(layout) {
                let p = pool_alloc(class);
                if !p.is_null() {
                    return p;
                }
            }
            bump(|s| s.misses += 1);
        }
        bump(|s| s.system_calls += 1);
        // SAFETY: the caller's contract for `alloc` is passed on unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_probe();
        if pooled() {
            if let Some(class) = class_of(layout) {
                let p = pool_alloc(class);
                if !p.is_null() {
                    // Recycled blocks hold old data.
                    // SAFETY: `p` is a block of this layout's class, at least `size` bytes.
                    unsafe { ptr::write_bytes(p, 0, layout.size()) };
                    return p;
                }
            }
            bump(|s| s.misses += 1);
        }
        bump(|s| s.system_calls += 1);
        // SAFETY: the caller's contract for `alloc_zeroed` is passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        if in_arena(p) {
            if let Some(class) = class_of(layout) {
                pool_free(class, p);
                return;
            }
        }
        bump(|s| s.system_calls += 1);
        // SAFETY: `p` is not in the arena, so the system allocator gave it out.
        unsafe { System.dealloc(p, layout) }
    }

    unsafe fn realloc(&self, p: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !in_arena(p) && !pooled() {
            bump(|s| s.system_calls += 1);
            // SAFETY: `p` is not in the arena (the system allocator's); contract passed on.
            return unsafe { System.realloc(p, layout, new_size) };
        }
        if in_arena(p) {
            // SAFETY: the caller guarantees new_size is valid for layout.align().
            let grown = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
            if class_of(layout).is_some() && class_of(layout) == class_of(grown) {
                return p; // still fits its block
            }
        }
        // SAFETY: as above.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        // SAFETY: a valid layout (as above).
        let q = unsafe { self.alloc(new_layout) };
        if !q.is_null() {
            // SAFETY: `q` is a fresh block of `new_size` bytes, `p` a live one of
            // `layout.size()`: distinct, both valid for the copied length; `p` is then freed
            // once, with its own layout.
            unsafe {
                ptr::copy_nonoverlapping(p, q, layout.size().min(new_size));
                self.dealloc(p, layout);
            }
        }
        q
    }
}

/// Blocks ever returned through the shared (cross-thread) lists, for tests.
pub fn shared_frees() -> u64 {
    SHARED_FREES.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_cover_size_and_alignment() {
        let l = |s, a| Layout::from_size_align(s, a).unwrap();
        assert_eq!(class_of(l(1, 1)), Some(0), "16 B minimum");
        assert_eq!(class_bytes(class_of(l(17, 1)).unwrap()), 32);
        assert_eq!(class_bytes(class_of(l(1024, 8)).unwrap()), 1024);
        assert_eq!(
            class_bytes(class_of(l(8, 128)).unwrap()),
            128,
            "alignment rounds up"
        );
        assert_eq!(class_bytes(class_of(l(16 << 20, 64)).unwrap()), 16 << 20);
        assert_eq!(
            class_of(l((16 << 20) + 1, 8)),
            None,
            "beyond the largest class"
        );
    }
}
