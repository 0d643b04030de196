//! Publishing and receiving allocate nothing once a port exists. iceoryx2 0.10 allocates a
//! reference-counted state per loaned sample; this test is what pins the version that does not.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards to the system allocator; the bookkeeping touches only const-initialised
// thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|on| on.set(true));
    let r = f();
    COUNTING.with(|on| on.set(false));
    (r, COUNT.with(|c| c.get()))
}

use iceoryx2::prelude::ZeroCopySend;
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("test::Msg")]
struct Msg {
    seq: u64,
}
impl doggy_bus::Topic for Msg {
    const NAME: &'static str = "msg";
    const VERSION: u32 = 1;
    const OPTIONS: doggy_bus::ServiceOptions = doggy_bus::ServiceOptions::DEFAULT;
}

#[test]
fn publish_loan_send_and_receive_do_not_allocate() {
    let bus = doggy_bus::Bus::open(&format!("busalloc-{}", std::process::id())).unwrap();
    let mut p = bus.publisher::<Msg>().unwrap();
    let mut s = bus.subscriber::<Msg>().unwrap();
    let mut m = Msg::default();
    for _ in 0..100 {
        p.publish(&m).unwrap();
        s.latest_into(&mut m).unwrap();
    }
    let (got, n) = counted(|| {
        let mut got = 0;
        for i in 0..1000 {
            m.seq = i;
            p.publish(&m).unwrap();
            let mut loan = p.loan_zeroed().unwrap();
            loan.payload_mut().seq = i;
            p.send(loan).unwrap();
            got += s.drain(|_| ()).unwrap();
        }
        got
    });
    assert_eq!(
        n, 0,
        "{n} allocations in 1000 publish/loan/send/receive rounds"
    );
    assert_eq!(got, 2000, "every sample arrived");
}
