//! DDS round trip LowCmd → LowState between two processes over `lo`, without the 2 ms
//! quantisation of a control loop: the transport's own cost.
//!
//! ```sh
//! cargo run --release -p doggy-go2 --example dds_rtt -- echo 21 &   # plays the robot
//! cargo run --release -p doggy-go2 --example dds_rtt -- ping 21 5000
//! ```
//! `ping` writes a sealed LowCmd, spins on rt/lowstate until the echo of its sequence number
//! arrives, and prints p50 / p99 / max over N round trips.

use std::time::{Duration, Instant};

use doggy_go2::dds::{DdsConfig, Participant};
use doggy_go2::wire::{LowCmd, LowState};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let role = args.get(1).map(String::as_str).unwrap_or("ping");
    let domain: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(21);
    let n: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(5000);
    let p = Participant::new(&DdsConfig {
        domain,
        interface: "lo".into(),
    })
    .expect("participant");
    match role {
        "echo" => {
            let cmd_in = p.reader::<LowCmd>("rt/lowcmd", 8).unwrap();
            let out = p.writer::<LowState>("rt/lowstate").unwrap();
            let mut c = LowCmd::new();
            let mut s = LowState::new();
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(120) {
                if cmd_in.take(&mut c).unwrap() && c.crc_ok() {
                    s.reserve = c.reserve;
                    s.seal();
                    out.write(&s).unwrap();
                } else {
                    std::thread::yield_now();
                }
            }
        }
        _ => {
            let out = p.writer::<LowCmd>("rt/lowcmd").unwrap();
            let state_in = p.reader::<LowState>("rt/lowstate", 8).unwrap();
            while out.matched() < 1 || state_in.matched() < 1 {
                std::thread::sleep(Duration::from_millis(10));
            }
            std::thread::sleep(Duration::from_millis(200));
            let mut c = LowCmd::new();
            let mut s = LowState::new();
            let mut rtt = Vec::with_capacity(n);
            for k in 1..=(n as u32 + 100) {
                c.reserve = k;
                c.seal();
                let t = Instant::now();
                out.write(&c).unwrap();
                loop {
                    if state_in.take(&mut s).unwrap() && s.reserve == k {
                        break;
                    }
                    if t.elapsed() > Duration::from_secs(1) {
                        break; // lost: counted as 1 s
                    }
                    std::thread::yield_now();
                }
                if k > 100 {
                    rtt.push(t.elapsed().as_nanos() as u64);
                }
                std::thread::sleep(Duration::from_micros(500));
            }
            rtt.sort_unstable();
            let q = |f: f64| rtt[((rtt.len() - 1) as f64 * f) as usize] as f64 / 1e3;
            println!(
                "dds round trip over lo, {} samples: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
                rtt.len(),
                q(0.5),
                q(0.99),
                q(1.0)
            );
        }
    }
}
