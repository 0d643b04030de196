//! Policy step time of the GRU-256 backbone in tract, and of the same ONNX file in
//! onnxruntime from Python in the same run (if `python3 -c "import onnxruntime"` works),
//! with their ratio. Also counts, per step, the pool blocks tract takes and the calls that
//! reach the system allocator (0 after warm-up).
//!
//! ```text
//! cargo run --release -p doggy-policy --example bench_gru [-- SPEC [STEPS]]
//! ```
//! Needs for the comparison: `pip install onnxruntime numpy`.

use std::path::PathBuf;
use std::time::Instant;

use doggy_contract::{Command, CommandMode, LowState, Target};
use doggy_policy::{Inputs, Policy};
use doggy_pool_alloc::{pool_this_thread, thread_stats, PoolAllocator};

// The runtime's allocator, as in the `doggy-rt` binary: tract's per-run tensors come from
// recycled pool blocks on the policy thread.
#[global_allocator]
static ALLOCATOR: PoolAllocator = PoolAllocator;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut args = std::env::args().skip(1);
    let spec_path = args
        .next()
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("policies/doggybot_gru.toml"));
    let steps: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(5000);
    let _pool = pool_this_thread();
    let mut policy = match Policy::load(&spec_path) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let model_path = policy.spec().model_path();
    let mut state = LowState::default();
    state.q = [
        0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5,
    ];
    let mut target = Target::default();
    target.detected = 1;
    target.position = [0.6, 0.1, -0.1];
    let mut command = Command::default();
    command.mode = CommandMode::Walk as u8;
    command.vx = 0.5;
    let mut times = Vec::with_capacity(steps);
    let (mut pool_blocks, mut system_calls) = (0, 0);
    for k in 0..steps + 200 {
        state.imu.gyro = [(k as f32 * 0.1).sin() * 0.3, 0.0, 0.1];
        target.seq = k as u64 / 2 + 1;
        let inputs = Inputs {
            state: &state,
            target: Some(&target),
            command: &command,
            now_ns: 0,
        };
        let a0 = thread_stats();
        let t = Instant::now();
        let out = policy.step(&inputs);
        let dt = t.elapsed().as_secs_f64() * 1e6;
        let a1 = thread_stats();
        assert!(out.ok, "non-finite output at step {k}");
        if k >= 200 {
            times.push(dt);
            pool_blocks += a1.pool_allocs - a0.pool_allocs;
            system_calls += a1.system_calls - a0.system_calls;
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let (p50, p99) = (percentile(&times, 0.5), percentile(&times, 0.99));
    println!(
        "tract       {}: p50 {:.1} µs  p99 {:.1} µs  ({} steps; per step {:.1} pool blocks, {:.2} system-allocator calls; build: {})",
        policy.spec().name,
        p50,
        p99,
        steps,
        pool_blocks as f64 / steps as f64,
        system_calls as f64 / steps as f64,
        if cfg!(debug_assertions) { "debug" } else { "release" }
    );
    // The physical floor at batch 1: every step must read all weights once (the GRU's
    // 2 MB do not stay in a 2 MB L2 beside everything else). Reading as many bytes as the
    // ONNX file holds (≈ its weights), timed here in the same run, bounds any engine.
    let weight_bytes = std::fs::metadata(&model_path).map_or(0, |m| m.len() as usize);
    let (f50, f99) = streaming_floor(weight_bytes, steps);
    println!(
        "floor       {:.2} MB read once (the weights, memcpy): p50 {f50:.1} µs  p99 {f99:.1} µs  ({:.1} GB/s); tract/floor p50 {:.2}×",
        weight_bytes as f64 / 1e6,
        weight_bytes as f64 / f50 / 1e3,
        p50 / f50
    );
    let script = root.join("policies/bench_onnxruntime.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(&model_path)
        .arg(steps.to_string())
        .output();
    let line = match out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        Ok(o) => {
            println!(
                "onnxruntime: not measured ({})",
                String::from_utf8_lossy(&o.stderr)
                    .lines()
                    .last()
                    .unwrap_or("python failed")
            );
            return;
        }
        Err(e) => {
            println!("onnxruntime: not measured (python3: {e})");
            return;
        }
    };
    let field = |name: &str| -> Option<f64> {
        let rest = &line[line.find(&format!("\"{name}\":"))? + name.len() + 3..];
        rest.trim_start()
            .split([',', '}'])
            .next()?
            .trim()
            .parse()
            .ok()
    };
    match (field("p50_us"), field("p99_us")) {
        (Some(o50), Some(o99)) => {
            println!(
                "onnxruntime {}: p50 {o50:.1} µs  p99 {o99:.1} µs  (Python, 1 thread)",
                policy.spec().name
            );
            println!(
                "ratio tract/onnxruntime: p50 {:.2}×  p99 {:.2}×  (goal ≤ 0.4×)",
                p50 / o50,
                p99 / o99
            );
            println!(
                "onnxruntime/floor p50 {:.2}×: an engine at the floor would be {:.2}× of onnxruntime",
                o50 / f50,
                f50 / o50
            );
        }
        _ => println!("onnxruntime: could not parse `{line}`"),
    }
}

/// p50/p99 µs to read `bytes` once from memory that does not fit the core's caches with
/// the others (the weights of a model that is streamed every step): glibc's vectorised
/// memcpy of 4 KiB pieces into one L1-resident buffer, so only the reads cost.
fn streaming_floor(bytes: usize, steps: usize) -> (f64, f64) {
    const PIECE: usize = 4096;
    let src: Vec<u8> = (0..bytes.max(PIECE)).map(|i| (i % 251) as u8).collect();
    let mut dst = vec![0u8; PIECE];
    let mut times = Vec::with_capacity(steps);
    for k in 0..steps + 200 {
        let t = Instant::now();
        for piece in src.chunks_exact(PIECE) {
            dst.copy_from_slice(piece);
            std::hint::black_box(&mut dst);
        }
        if k >= 200 {
            times.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    (percentile(&times, 0.5), percentile(&times, 0.99))
}
