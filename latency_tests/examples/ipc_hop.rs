//! IPC hop benchmark: round trip of a `LowState` through doggy-bus vs the same through bare
//! iceoryx2 0.9 (same service sizing), in alternating rounds of the same run.
//!
//! ```text
//! cargo run --release -p doggy-latency-tests --example ipc_hop [-- ROUNDS PER_ROUND]
//! ```
//!
//! A pinger thread (core 0) sends a sample and busy-polls for the echo; an echo thread
//! (core 1) busy-polls and sends it back. One hop = half the round trip. Both threads are
//! `SCHED_OTHER` (a spinning FIFO thread would be throttled). Prints one JSON line.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use doggy_bus::Wire;
use doggy_contract::LowState;
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;

fn pin(core: usize) {
    let _ = core_affinity::set_for_current(core_affinity::CoreId { id: core });
}

fn hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static bounds")
}

/// Round trips through doggy-bus: ping on `<inst>-a`, echo on `<inst>-b`.
fn bus_round(inst: &str, n: usize, out: &mut Histogram<u64>) {
    let stop = Arc::new(AtomicBool::new(false));
    let (a, b) = (format!("{inst}-a"), format!("{inst}-b"));
    let ready = Arc::new(AtomicBool::new(false));
    let echo = {
        let (a, b, stop, ready) = (a.clone(), b.clone(), stop.clone(), ready.clone());
        std::thread::spawn(move || {
            pin(1);
            let bus_a = doggy_bus::Bus::open(&a).unwrap();
            let bus_b = doggy_bus::Bus::open(&b).unwrap();
            let mut sub = bus_a.subscriber::<LowState>().unwrap();
            let mut publ = bus_b.publisher::<LowState>().unwrap();
            ready.store(true, Ordering::SeqCst);
            while !stop.load(Ordering::Relaxed) {
                if let Some(s) = sub.receive().unwrap() {
                    let msg = *s.payload();
                    drop(s);
                    publ.publish(&msg).unwrap();
                }
            }
        })
    };
    pin(0);
    let bus_a = doggy_bus::Bus::open(&a).unwrap();
    let bus_b = doggy_bus::Bus::open(&b).unwrap();
    let mut publ = bus_a.publisher::<LowState>().unwrap();
    let mut sub = bus_b.subscriber::<LowState>().unwrap();
    while !ready.load(Ordering::SeqCst) {
        std::thread::yield_now();
    }
    let mut msg = LowState::default();
    for k in 0..n + 1000 {
        msg.seq = k as u64;
        let t = Instant::now();
        publ.publish(&msg).unwrap();
        loop {
            if let Some(s) = sub.receive().unwrap() {
                if s.payload().seq == msg.seq {
                    break;
                }
            }
        }
        if k >= 1000 {
            out.saturating_record(t.elapsed().as_nanos() as u64 / 2);
        }
    }
    stop.store(true, Ordering::SeqCst);
    echo.join().unwrap();
}

type Port<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// The bare baseline carries the same bytes as the bus: `Wire<LowState>` is `LowState` with
/// iceoryx2's marker.
fn bare_service(node: &Node<ipc::Service>, name: &str) -> Port<Wire<LowState>> {
    let o = doggy_bus::Sizing::DEFAULT;
    node.service_builder(&name.try_into().unwrap())
        .publish_subscribe::<Wire<LowState>>()
        .subscriber_max_buffer_size(o.subscriber_buffer)
        .history_size(o.history)
        .max_publishers(o.max_publishers)
        .max_subscribers(o.max_subscribers)
        .subscriber_max_borrowed_samples(o.max_borrowed)
        .enable_safe_overflow(true)
        .open_or_create()
        .unwrap()
}

/// The same round trips through bare iceoryx2.
fn bare_round(inst: &str, n: usize, out: &mut Histogram<u64>) {
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(AtomicBool::new(false));
    let (a, b) = (format!("{inst}-bare/a"), format!("{inst}-bare/b"));
    let echo = {
        let (a, b, stop, ready) = (a.clone(), b.clone(), stop.clone(), ready.clone());
        std::thread::spawn(move || {
            pin(1);
            let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
            let sub = bare_service(&node, &a)
                .subscriber_builder()
                .create()
                .unwrap();
            let publ = bare_service(&node, &b)
                .publisher_builder()
                .create()
                .unwrap();
            ready.store(true, Ordering::SeqCst);
            while !stop.load(Ordering::Relaxed) {
                if let Some(s) = sub.receive().unwrap() {
                    let msg = *s.payload();
                    drop(s);
                    publ.loan_uninit()
                        .unwrap()
                        .write_payload(msg)
                        .send()
                        .unwrap();
                }
            }
        })
    };
    pin(0);
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let publ = bare_service(&node, &a)
        .publisher_builder()
        .create()
        .unwrap();
    let sub = bare_service(&node, &b)
        .subscriber_builder()
        .create()
        .unwrap();
    while !ready.load(Ordering::SeqCst) {
        std::thread::yield_now();
    }
    let mut msg = LowState::default();
    for k in 0..n + 1000 {
        msg.seq = k as u64;
        let t = Instant::now();
        publ.loan_uninit()
            .unwrap()
            .write_payload(Wire(msg))
            .send()
            .unwrap();
        loop {
            if let Some(s) = sub.receive().unwrap() {
                if s.payload().0.seq == msg.seq {
                    break;
                }
            }
        }
        if k >= 1000 {
            out.saturating_record(t.elapsed().as_nanos() as u64 / 2);
        }
    }
    stop.store(true, Ordering::SeqCst);
    echo.join().unwrap();
}

fn main() {
    set_log_level_from_env_or(LogLevel::Error);
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let rounds = args.first().copied().unwrap_or(5);
    let per = args.get(1).copied().unwrap_or(20_000);
    let (mut bus, mut bare) = (hist(), hist());
    for r in 0..rounds {
        let inst = format!("ipchop-{}-{r}", std::process::id());
        // Alternate which goes first, so drift in the machine's load hits both alike.
        if r % 2 == 0 {
            bus_round(&inst, per, &mut bus);
            bare_round(&inst, per, &mut bare);
        } else {
            bare_round(&inst, per, &mut bare);
            bus_round(&inst, per, &mut bus);
        }
    }
    let us = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1e3;
    println!(
        "{{\"hops\": {}, \"bus_p50_us\": {:.3}, \"bus_p99_us\": {:.3}, \"bare_p50_us\": {:.3}, \"bare_p99_us\": {:.3}, \"ratio_p50\": {:.3}, \"ratio_p99\": {:.3}}}",
        bus.len(),
        us(&bus, 0.5),
        us(&bus, 0.99),
        us(&bare, 0.5),
        us(&bare, 0.99),
        us(&bus, 0.5) / us(&bare, 0.5),
        us(&bus, 0.99) / us(&bare, 0.99)
    );
}
