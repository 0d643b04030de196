//! What validating a sample from another process costs: ns per call of each check the
//! subscribers run (`docs/isolation.md`, "Trust boundaries"), and what that adds to one
//! policy tick (ten `LowState`s, a `Target` and a `Command` drained per 20 ms release) and
//! to one perception frame.
//!
//!   cargo run --release -p doggy-safety --example check_cost

use std::hint::black_box;
use std::time::Instant;

use doggy_contract::{CameraHeader, Command, CommandMode, LowState, Target};
use doggy_safety::wire;

const CALLS: u32 = 2_000_000;

/// Best of five rounds of `CALLS` calls, ns per call.
fn ns_per_call(mut f: impl FnMut() -> bool) -> f64 {
    (0..5)
        .map(|_| {
            let t = Instant::now();
            let mut ok = 0u32;
            for _ in 0..CALLS {
                ok += u32::from(black_box(f()));
            }
            black_box(ok);
            t.elapsed().as_nanos() as f64 / f64::from(CALLS)
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let mut state = LowState::default();
    state.q = [0.1; 12];
    let mut target = Target::default();
    target.position = [0.5, 0.0, 0.1];
    target.detected = 1;
    let mut command = Command::default();
    (command.mode, command.vx) = (CommandMode::Walk as u8, 0.5);
    let mut header = CameraHeader::pinhole(640, 480, 58.0);
    (header.capture_ns, header.ready_ns) = (1, 2);
    let low_state = ns_per_call(|| wire::check_low_state(black_box(&state)).is_ok());
    let target_ns = ns_per_call(|| wire::check_target(black_box(&target)).is_ok());
    let command_ns = ns_per_call(|| wire::check_command(black_box(&command)).is_ok());
    let header_ns = ns_per_call(|| wire::check_camera_header(black_box(&header)).is_ok());
    for (name, ns) in [
        ("check_low_state", low_state),
        ("check_target", target_ns),
        ("check_command", command_ns),
        ("check_camera_header", header_ns),
    ] {
        println!("{name:<20} {ns:>6.1} ns per sample");
    }
    let policy_tick = 10.0 * low_state + target_ns + command_ns;
    println!(
        "per policy tick: {policy_tick:.0} ns ({:.4} % of the 20 ms period); per camera frame: {header_ns:.0} ns ({:.5} % of 33 ms)",
        policy_tick / 20e6 * 100.0,
        header_ns / 33.3e6 * 100.0
    );
}
