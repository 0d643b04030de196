//! Publishing and receiving allocate nothing once a port exists. iceoryx2 0.10 allocates a
//! reference-counted state per loaned sample; this test is what pins the version that does not.

use doggy_alloc_count::{counted, CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct Msg {
    seq: u64,
}
impl doggy_bus::Message for Msg {
    const TYPE_NAME: &'static str = "test::Msg";
    const TOPIC: &'static str = "msg";
}

#[test]
fn publish_loan_send_and_receive_do_not_allocate() {
    let instance = format!("busalloc-{}", std::process::id());
    let bus = doggy_bus::Bus::open(&instance).unwrap();
    let mut p = bus.publisher::<Msg>().unwrap();
    let run = doggy_bus::latency::Latencies::default();
    let mut s = bus
        .subscriber_filed::<Msg>(&doggy_bus::Edge::of::<Msg>("msg"), "", &run)
        .unwrap();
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
    // Every received sample's send → receive latency was recorded, inside the counted block
    // too: the histogram is pre-sized.
    drop(s);
    let lat = run.take();
    assert_eq!(lat.len(), 1);
    assert_eq!(lat[0].service, format!("{instance}/msg"));
    // 100 warm-up rounds through latest_into (the kept sample each), 2000 drained.
    assert_eq!(lat[0].histogram.len(), 2100);
}
