//! A counting global allocator, for tests that prove a hot loop allocates nothing.
//!
//! Counting is per thread and only inside [`counted`], so allocations made by other threads
//! (the test harness, background workers) never pollute the count. Allocations,
//! reallocations and frees all count: a loop that frees what it did not allocate in the
//! window is touching the allocator too.
//!
//! ```
//! use doggy_alloc_count::{counted, CountingAllocator};
//!
//! #[global_allocator]
//! static ALLOCATOR: CountingAllocator = CountingAllocator;
//!
//! let mut buf = Vec::with_capacity(16);
//! let ((), n) = counted(|| buf.extend_from_slice(&[1u8, 2, 3]));
//! assert_eq!(n, 0, "pushing within capacity does not allocate");
//! let (_v, n) = counted(|| vec![0u8; 64]);
//! assert_eq!(n, 1);
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the allocator also runs while thread-locals are being torn down.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

/// Forwards to the system allocator and counts calls made inside [`counted`] on the calling
/// thread. Install it with `#[global_allocator]` in the test binary.
pub struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to the system allocator; the bookkeeping touches
// only const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Run `f` and return its result with the number of allocator calls it made on this thread.
/// Only meaningful when [`CountingAllocator`] is the global allocator.
pub fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|on| on.set(true));
    let r = f();
    COUNTING.with(|on| on.set(false));
    (r, COUNT.with(|c| c.get()))
}
