//! What spawning a child process costs a PD-like thread of the spawning process — the cost of
//! a `--isolate` restart, isolated from the machine's other noise by alternating, in the same
//! run, windows with no spawn, a spawn by `fork` (what `Command` does when it has a
//! `pre_exec` hook: doggy-rt's supervisor did, for `PR_SET_PDEATHSIG`) and a spawn by
//! `posix_spawn` (what `Command` does without one: vfork, shared page tables; what the
//! supervisor does now).
//!
//! The process locks its memory and holds `--rss-mb` MB (the runtime's size), like doggy-rt.
//! The "PD" thread: core 1, SCHED_FIFO 80, 2 ms absolute releases, each tick writing to 256
//! pages of a 16 MB working set (its state, histograms, buffers). Every 300 ms the main thread
//! (core 0, normal priority) spawns `/bin/true` one way or the other, or not at all, in turn.
//! For each kind it prints the PD's worst tick (wakeup latency + execution) in the 100 ms
//! after the spawn, as percentiles over the windows, and the ticks that ran over 500 µs.
//!
//! ```sh
//! cargo run --release -p doggy-latency-tests --example spawn_stall -- [ROUNDS] [RSS_MB]
//! ```

use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use doggy_sched::realtime::{lock_memory, monotonic_ns, sleep_until_ns};

const PERIOD_NS: u64 = 2_000_000;
const WINDOW_NS: u64 = 100_000_000;
const WORKING_SET: usize = 16 << 20;

/// (tick start − release, tick end − release) per PD tick, with its release time.
type Ticks = Arc<Mutex<Vec<(u64, u64, u64)>>>;

fn pd_thread(stop: Arc<AtomicBool>, ticks: Ticks, started: Arc<AtomicU64>) {
    core_affinity::set_for_current(core_affinity::CoreId { id: 1 });
    let param = libc::sched_param { sched_priority: 80 };
    // SAFETY: valid param, the calling thread.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    let mut ws = vec![1u8; WORKING_SET];
    let mut log = Vec::with_capacity(1 << 20);
    let start = monotonic_ns() + 10_000_000;
    started.store(start, Ordering::SeqCst);
    let mut k = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let release = start + k * PERIOD_NS;
        sleep_until_ns(release);
        let t0 = monotonic_ns();
        for p in 0..256 {
            let i = (p * 4096 * 16 + (k as usize % 64)) % WORKING_SET;
            ws[i] = ws[i].wrapping_add(1);
        }
        let t1 = monotonic_ns();
        if log.len() < log.capacity() {
            log.push((release, t0 - release, t1 - release));
        }
        k = (monotonic_ns() - start) / PERIOD_NS + 1;
    }
    std::hint::black_box(&ws);
    *ticks.lock().unwrap() = log;
}

fn pct(v: &mut [u64], q: f64) -> f64 {
    v.sort_unstable();
    if v.is_empty() {
        return 0.0;
    }
    v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)] as f64 / 1e3
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let rounds: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(30);
    let rss_mb: usize = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(300);
    if let Err(w) = lock_memory() {
        eprintln!("warning: {w}");
    }
    let ballast = vec![7u8; rss_mb << 20];
    core_affinity::set_for_current(core_affinity::CoreId { id: 0 });
    let stop = Arc::new(AtomicBool::new(false));
    let ticks: Ticks = Arc::default();
    let started = Arc::new(AtomicU64::new(0));
    let pd = {
        let (s, t, st) = (stop.clone(), ticks.clone(), started.clone());
        std::thread::spawn(move || pd_thread(s, t, st))
    };
    while started.load(Ordering::SeqCst) == 0 {
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(Duration::from_millis(200));
    let kinds = ["none", "fork", "posix_spawn"];
    let mut marks: Vec<(usize, u64)> = Vec::new();
    for _ in 0..rounds {
        for (kind, _) in kinds.iter().enumerate() {
            let at = monotonic_ns();
            marks.push((kind, at));
            match kind {
                1 => {
                    let mut c = Command::new("/bin/true");
                    // A no-op hook, as a PR_SET_PDEATHSIG prctl would be: std must fork.
                    // SAFETY: the hook does nothing.
                    unsafe { c.pre_exec(|| Ok(())) };
                    let _ = c.status();
                }
                2 => {
                    let _ = Command::new("/bin/true").status();
                }
                _ => {}
            }
            std::thread::sleep(Duration::from_millis(300));
        }
    }
    stop.store(true, Ordering::Relaxed);
    pd.join().unwrap();
    std::hint::black_box(&ballast);
    let log = ticks.lock().unwrap().clone();
    let mut out = Vec::new();
    for (kind, name) in kinds.iter().enumerate() {
        let (mut worst_wake, mut worst_end, mut over) = (Vec::new(), Vec::new(), 0u64);
        for &(_, at) in marks.iter().filter(|m| m.0 == kind) {
            let w: Vec<_> = log
                .iter()
                .filter(|t| t.0 >= at && t.0 < at + WINDOW_NS)
                .collect();
            worst_wake.push(w.iter().map(|t| t.1).max().unwrap_or(0));
            worst_end.push(w.iter().map(|t| t.2).max().unwrap_or(0));
            over += w.iter().filter(|t| t.2 > 500_000).count() as u64;
        }
        out.push(format!(
            "\"{name}\": {{\"windows\": {}, \"worst_tick_end_us_p50\": {:.1}, \"worst_tick_end_us_p90\": {:.1}, \"worst_tick_end_us_max\": {:.1}, \"worst_wakeup_us_p50\": {:.1}, \"ticks_over_500us\": {over}}}",
            worst_end.len(),
            pct(&mut worst_end.clone(), 0.5),
            pct(&mut worst_end.clone(), 0.9),
            pct(&mut worst_end, 1.0),
            pct(&mut worst_wake, 0.5),
        ));
    }
    println!(
        "{{\"rss_mb\": {rss_mb}, \"rounds\": {rounds}, {}}}",
        out.join(", ")
    );
}
