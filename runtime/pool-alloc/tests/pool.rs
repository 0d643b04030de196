//! The pool allocator as the global allocator of a test binary: recycling, alignment,
//! cross-thread frees, fall-back, and "no system call after warm-up".

use std::alloc::Layout;

use doggy_pool_alloc::{is_global_allocator, pool_this_thread, thread_stats, PoolAllocator};

#[global_allocator]
static ALLOCATOR: PoolAllocator = PoolAllocator;

/// The pools' shared free lists are process-wide: tests that count carving would see each
/// other's blocks. One test at a time.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// A loop shaped like a tract run: a handful of tensors of a few sizes, allocated, written,
/// read and freed every step.
fn step(k: usize) -> f32 {
    let a = vec![k as f32; 256];
    let b: Vec<f32> = a.iter().map(|x| x * 2.0).collect();
    let c = vec![0u8; 3000];
    let mut s = String::with_capacity(40);
    s.push_str("gru");
    let boxed = Box::new([1.0f64; 64]);
    b[255] + c[10] as f32 + s.len() as f32 + boxed[63] as f32
}

#[test]
fn a_warm_pooled_loop_makes_no_system_allocator_call() {
    let _serial = serial();
    assert!(is_global_allocator());
    let _guard = pool_this_thread();
    for k in 0..10 {
        step(k);
    }
    let before = thread_stats();
    let mut sum = 0.0;
    for k in 0..10_000 {
        sum += step(k);
    }
    let after = thread_stats();
    assert!(sum > 0.0);
    assert_eq!(
        after.system_calls, before.system_calls,
        "{before:?} → {after:?}"
    );
    assert_eq!(after.carved, before.carved, "working set did not grow");
    assert_eq!(after.misses, before.misses);
    assert_eq!(
        after.pool_allocs - before.pool_allocs,
        50_000,
        "five blocks per step"
    );
    assert_eq!(after.pool_frees - before.pool_frees, 50_000);
}

#[test]
fn an_unpooled_thread_uses_the_system_allocator() {
    std::thread::spawn(|| {
        let before = thread_stats();
        let v = vec![0u8; 100];
        drop(v);
        let after = thread_stats();
        assert_eq!(after.system_calls - before.system_calls, 2);
        assert_eq!(after.pool_allocs, before.pool_allocs);
    })
    .join()
    .unwrap();
}

#[test]
fn blocks_are_aligned_distinct_and_keep_their_data() {
    let _serial = serial();
    let _guard = pool_this_thread();
    let mut blocks = Vec::new();
    for (i, (size, align)) in [
        (1, 1),
        (24, 8),
        (100, 64),
        (4096, 4096),
        (70_000, 16),
        (3 << 20, 128),
    ]
    .into_iter()
    .cycle()
    .take(60)
    .enumerate()
    {
        let layout = Layout::from_size_align(size, align).unwrap();
        // SAFETY: non-zero size; freed below with the same layout.
        let p = unsafe { std::alloc::alloc(layout) };
        assert!(!p.is_null());
        assert_eq!(p as usize % align, 0, "{size} B aligned to {align}");
        // SAFETY: p points to `size` writable bytes.
        unsafe { std::ptr::write_bytes(p, i as u8, size) };
        blocks.push((p, layout, i as u8));
    }
    for &(p, layout, fill) in &blocks {
        // SAFETY: each block is live and `layout.size()` bytes long.
        let bytes = unsafe { std::slice::from_raw_parts(p, layout.size()) };
        assert!(
            bytes.iter().all(|b| *b == fill),
            "no two live blocks overlap"
        );
    }
    for (p, layout, _) in blocks {
        // SAFETY: allocated above with this layout.
        unsafe { std::alloc::dealloc(p, layout) };
    }
}

#[test]
fn zeroed_allocations_are_zero_even_when_recycled() {
    let _serial = serial();
    let _guard = pool_this_thread();
    let v = vec![0xAAu8; 512];
    drop(v);
    let z = vec![0u8; 512]; // alloc_zeroed on a recycled block
    assert!(z.iter().all(|b| *b == 0));
}

#[test]
fn blocks_freed_on_another_thread_come_back_to_the_pool() {
    let _serial = serial();
    let (tx, rx) = std::sync::mpsc::channel::<Vec<f32>>();
    let freer = std::thread::spawn(move || {
        for v in rx {
            assert_eq!(v[7], 7.0);
            drop(v); // a pool block freed by an unpooled thread
        }
    });
    let _guard = pool_this_thread();
    let class_probe = || vec![7.0f32; 2000];
    // All 100 exist at once before any is freed (else the pool would recycle while sending).
    let mut out: Vec<Vec<f32>> = Vec::with_capacity(100);
    out.extend((0..100).map(|_| class_probe()));
    for v in out.drain(..) {
        tx.send(v).unwrap();
    }
    drop(tx);
    freer.join().unwrap();
    let mut again: Vec<Vec<f32>> = Vec::with_capacity(100);
    let before = thread_stats();
    // The 100 returned blocks are on the shared list: taking them carves nothing new.
    again.extend((0..100).map(|_| class_probe()));
    let after = thread_stats();
    assert_eq!(after.carved, before.carved, "recycled, not carved");
    assert_eq!(again.len(), 100);
}

#[test]
fn larger_than_the_largest_class_falls_back_and_is_counted() {
    let _serial = serial();
    let _guard = pool_this_thread();
    let before = thread_stats();
    let v = vec![1u8; 20 << 20];
    assert_eq!(v[(20 << 20) - 1], 1);
    drop(v);
    let after = thread_stats();
    assert_eq!(after.misses - before.misses, 1);
    assert_eq!(after.system_calls - before.system_calls, 2);
}

#[test]
fn growing_a_vector_across_classes_keeps_its_contents() {
    let _serial = serial();
    let _guard = pool_this_thread();
    let mut v: Vec<u32> = Vec::new();
    for i in 0..100_000u32 {
        v.push(i);
    }
    assert!(v.iter().enumerate().all(|(i, x)| *x == i as u32));
}
