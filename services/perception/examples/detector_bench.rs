//! Detector time per 640×480 frame, and the same steps in Python OpenCV on the same frames.
//!
//! ```text
//! cargo run --release -p doggy-perception --example detector_bench -- [--frames 60] [--iters 5]
//!     [--rounds 3] [--synthetic] [--dump DIR] [--no-python] [--python python3]
//! ```
//!
//! Frames are rendered by the MuJoCo backend's camera (a ball swinging 1–1.6 m in front of
//! the mouth; `--synthetic` paints them instead). Timed: the [`Pipeline`] as the task runs
//! it (search window around the track, filter, transform), then [`Detector::detect`] alone
//! on the whole frame and on the windows the pipeline used. The frames and windows are
//! written to DIR (`bgr.npy`, `depth.npy`, `windows.npy`) and handed to
//! `services/perception/bench/detector_bench.py`, which does the same detector steps in
//! Python OpenCV (full frame and windows); the Rust/Python ratios are printed.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use doggy_contract::{CameraFrame, GroundTruth, CAMERA_HEIGHT, CAMERA_WIDTH};
use doggy_hal::{CameraHal, RobotHal};
use doggy_perception::detector::{Detector, PixelRect};
use doggy_perception::{PerceptionConfig, Pipeline};

struct Args {
    frames: usize,
    iters: usize,
    rounds: usize,
    synthetic: bool,
    dump: PathBuf,
    python: Option<String>,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        frames: 60,
        iters: 5,
        rounds: 3,
        synthetic: false,
        dump: std::env::temp_dir().join("doggy_detector_bench"),
        python: Some("python3".into()),
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut val = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match arg.as_str() {
            "--frames" => a.frames = val("--frames")?.parse().map_err(|e| format!("{e}"))?,
            "--iters" => a.iters = val("--iters")?.parse().map_err(|e| format!("{e}"))?,
            "--rounds" => a.rounds = val("--rounds")?.parse().map_err(|e| format!("{e}"))?,
            "--synthetic" => a.synthetic = true,
            "--dump" => a.dump = val("--dump")?.into(),
            "--no-python" => a.python = None,
            "--python" => a.python = Some(val("--python")?),
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if a.frames == 0 || a.iters == 0 || a.rounds == 0 {
        return Err("--frames, --iters and --rounds must be > 0".into());
    }
    Ok(a)
}

/// Where the ball is in frame `k` (gripper frame): swinging 1–1.6 m ahead, up to ~3 m/s.
fn ball_at(k: usize) -> [f64; 3] {
    let phase = std::f64::consts::TAU * 0.8 * k as f64 / 30.0;
    [1.3 + 0.3 * phase.cos(), 0.55 * phase.sin(), 0.1]
}

fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let c = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = c([x, y, z], v).map(|e| 2.0 * e);
    let ut = c([x, y, z], t);
    [0, 1, 2].map(|i| v[i] + w * t[i] + ut[i])
}

fn rendered(n: usize) -> Result<Vec<Box<CameraFrame>>, String> {
    let mut sim =
        doggy_mujoco::MujocoBackend::open(&Default::default(), 7).map_err(|e| e.to_string())?;
    let mut cam = doggy_mujoco_render::SimCamera::for_backend(&sim, &Default::default(), 1)
        .map_err(|e| e.to_string())?;
    let mut truth = GroundTruth::default();
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let (_, q) = sim.base_pose();
        let m = sim.mouth_pos();
        let off = rotate(q, ball_at(k));
        sim.set_ball_state([0, 1, 2].map(|i| m[i] + off[i]), [0.0; 3])
            .map_err(|e| e.to_string())?;
        sim.ground_truth(&mut truth);
        let mut f = doggy_mujoco_render::new_boxed_frame();
        cam.capture(&mut f).map_err(|e| e.to_string())?;
        f.header.seq = k as u64 + 1;
        f.header.capture_ns = 1_000_000_000 + k as u64 * 33_333_333;
        out.push(f);
    }
    Ok(out)
}

fn synthetic(n: usize) -> Vec<Box<CameraFrame>> {
    let to_cam = PerceptionConfig::default()
        .camera_to_gripper
        .transform()
        .expect("default transform")
        .inverse();
    (0..n)
        .map(|k| {
            let mut f = doggy_mujoco_render::new_boxed_frame();
            f.header = doggy_contract::CameraHeader::pinhole(640, 480, 58.0);
            f.header.seq = k as u64 + 1;
            f.header.capture_ns = 1_000_000_000 + k as u64 * 33_333_333;
            let h = f.header;
            for (i, px) in f.bgr.chunks_exact_mut(3).enumerate() {
                // A textured grey background so colour conversion is not trivial.
                let v = 90 + ((i * 7919) % 61) as u8;
                px.copy_from_slice(&[v, v.wrapping_add(10), v]);
            }
            f.depth.fill(3500);
            let c = to_cam.apply(ball_at(k));
            let c2: f64 = c.iter().map(|x| x * x).sum();
            for v in 0..CAMERA_HEIGHT {
                for u in 0..CAMERA_WIDTH {
                    let d = [
                        (u as f64 - h.cx as f64) / h.fx as f64,
                        (v as f64 - h.cy as f64) / h.fy as f64,
                        1.0,
                    ];
                    let dd: f64 = d.iter().map(|x| x * x).sum();
                    let dc: f64 = (0..3).map(|i| d[i] * c[i]).sum();
                    let disc = dc * dc - dd * (c2 - 0.02 * 0.02);
                    if disc >= 0.0 {
                        let i = v * CAMERA_WIDTH + u;
                        f.depth[i] = (((dc - disc.sqrt()) / dd) * 1000.0) as u16;
                        f.bgr[i * 3..i * 3 + 3].copy_from_slice(&[25, 230, 25]);
                    }
                }
            }
            f
        })
        .collect()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn write_npy(path: &Path, descr: &str, shape: &[usize], bytes: &[&[u8]]) -> std::io::Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': ({},), }}",
        dims.join(", ")
    );
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    f.write_all(b"\x93NUMPY\x01\x00")?;
    f.write_all(&(header.len() as u16).to_le_bytes())?;
    f.write_all(header.as_bytes())?;
    for b in bytes {
        f.write_all(b)?;
    }
    f.flush()
}

fn dump(dir: &Path, frames: &[Box<CameraFrame>], windows: &[[i32; 4]]) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let n = frames.len();
    let bgr: Vec<&[u8]> = frames.iter().map(|f| &f.bgr[..]).collect();
    write_npy(
        &dir.join("bgr.npy"),
        "|u1",
        &[n, CAMERA_HEIGHT, CAMERA_WIDTH, 3],
        &bgr,
    )?;
    let depth: Vec<&[u8]> = frames
        .iter()
        .map(|f| -> &[u8] { bytemuck::cast_slice(&f.depth[..]) })
        .collect();
    write_npy(
        &dir.join("depth.npy"),
        "<u2",
        &[n, CAMERA_HEIGHT, CAMERA_WIDTH],
        &depth,
    )?;
    let win: Vec<&[u8]> = windows
        .iter()
        .map(|w| -> &[u8] { bytemuck::cast_slice(&w[..]) })
        .collect();
    write_npy(&dir.join("windows.npy"), "<i4", &[windows.len(), 4], &win)?;
    Ok(())
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("detector_bench: {e}");
            std::process::exit(2);
        }
    };
    let cfg = PerceptionConfig::default();
    if let Err(e) = opencv::core::set_num_threads(cfg.opencv_threads) {
        eprintln!("opencv set_num_threads: {e}");
    }
    let t = Instant::now();
    let (frames, source) = if args.synthetic {
        (synthetic(args.frames), "synthetic")
    } else {
        match rendered(args.frames) {
            Ok(f) => (f, "MuJoCo-rendered"),
            Err(e) => {
                eprintln!("rendering failed ({e}); using synthetic frames");
                (synthetic(args.frames), "synthetic")
            }
        }
    };
    println!(
        "{} {source} 640x480 frames ready in {:.1} s; {} iterations each; opencv threads {}",
        frames.len(),
        t.elapsed().as_secs_f64(),
        args.iters,
        cfg.opencv_threads
    );

    // 1. The pipeline as the task runs it: search window around the track, filter,
    //    transform. Its windows are kept for the like-for-like windowed comparison.
    let mut times = Vec::with_capacity(frames.len() * args.iters);
    let mut reported = 0usize;
    let mut stats = None;
    let mut windows: Vec<[i32; 4]> = Vec::with_capacity(frames.len());
    for iter in 0..args.iters {
        let mut p = Pipeline::new(&cfg).expect("pipeline");
        for f in &frames {
            let t = Instant::now();
            let out = p.process(f, f.header.capture_ns);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            reported += usize::from(out.detected());
            if iter == 0 {
                let w = out.blob.map(|b| b.window).unwrap_or(PixelRect {
                    x: 0,
                    y: 0,
                    width: f.header.width as i32,
                    height: f.header.height as i32,
                });
                windows.push([w.x, w.y, w.width, w.height]);
            }
        }
        stats = Some(p.stats());
    }
    times.sort_by(f64::total_cmp);
    println!(
        "rust pipeline (task path):    p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms  ({}/{} reported; {:?})",
        percentile(&times, 0.5),
        percentile(&times, 0.99),
        times[times.len() - 1],
        reported,
        times.len(),
        stats
    );

    // 2. The detector alone, on the whole frame and on the pipeline's windows, and 3. the
    //    same steps in Python OpenCV on the same frames and windows; alternated for
    //    `--rounds` rounds so both see the same machine load (this machine is shared).
    let python = args.python.clone();
    if python.is_some() {
        if let Err(e) = dump(&args.dump, &frames, &windows) {
            eprintln!("could not write frames to {}: {e}", args.dump.display());
            return;
        }
    }
    let mut det = Detector::new(&cfg).expect("detector");
    // Per round: [full p50, full p99, window p50, window p99] for Rust and for Python.
    let mut rust_rounds = Vec::new();
    let mut py_rounds = Vec::new();
    for round in 1..=args.rounds {
        println!("round {round}:");
        let mut r = [0.0; 4];
        for (m, windowed) in [false, true].into_iter().enumerate() {
            let times = time_detector(&mut det, &frames, &windows, windowed, args.iters);
            let (p50, p99) = (percentile(&times, 0.5), percentile(&times, 0.99));
            println!(
                "  rust detector, {:6}: p50 {p50:.3} ms  p99 {p99:.3} ms  max {:.3} ms",
                if windowed { "window" } else { "full" },
                times[times.len() - 1],
            );
            r[2 * m] = p50;
            r[2 * m + 1] = p99;
        }
        rust_rounds.push(r);
        if let Some(py) = &python {
            match run_python(py, &args.dump, args.iters) {
                Ok(p) => py_rounds.push(p),
                Err(e) => eprintln!("  python benchmark: {e}"),
            }
        }
    }
    let med = |rounds: &[[f64; 4]], i: usize| {
        let mut v: Vec<f64> = rounds.iter().map(|r| r[i]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!("median over {} rounds:", rust_rounds.len());
    let rust = [0, 1, 2, 3].map(|i| med(&rust_rounds, i));
    println!(
        "  rust:   full p50 {:.3} ms  p99 {:.3} ms;  window p50 {:.3} ms  p99 {:.3} ms",
        rust[0], rust[1], rust[2], rust[3]
    );
    if py_rounds.is_empty() {
        return;
    }
    let py = [0, 1, 2, 3].map(|i| med(&py_rounds, i));
    println!(
        "  python: full p50 {:.3} ms  p99 {:.3} ms;  window p50 {:.3} ms  p99 {:.3} ms",
        py[0], py[1], py[2], py[3]
    );
    println!(
        "ratio rust/python, same steps: full frame p50 {:.2}x p99 {:.2}x; window p50 {:.2}x p99 {:.2}x",
        rust[0] / py[0],
        rust[1] / py[1],
        rust[2] / py[2],
        rust[3] / py[3]
    );
    println!(
        "ratio rust (task path, search window) / python (paper, full frame): p50 {:.2}x p99 {:.2}x",
        rust[2] / py[0],
        rust[3] / py[1]
    );
}

fn time_detector(
    det: &mut Detector,
    frames: &[Box<CameraFrame>],
    windows: &[[i32; 4]],
    windowed: bool,
    iters: usize,
) -> Vec<f64> {
    for f in frames.iter().take(5) {
        let _ = det.detect(f, None);
    }
    let mut times = Vec::with_capacity(frames.len() * iters);
    for _ in 0..iters {
        for (f, w) in frames.iter().zip(windows) {
            let win = windowed.then_some(PixelRect {
                x: w[0],
                y: w[1],
                width: w[2],
                height: w[3],
            });
            let t = Instant::now();
            let blob = det.detect(f, win).expect("detect");
            times.push(t.elapsed().as_secs_f64() * 1e3);
            assert!(blob.is_some(), "the detector lost the ball");
        }
    }
    times.sort_by(f64::total_cmp);
    times
}

/// Runs the Python script; its [full p50, full p99, window p50, window p99], ms.
fn run_python(python: &str, dir: &Path, iters: usize) -> Result<[f64; 4], String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/detector_bench.py");
    let out = std::process::Command::new(python)
        .arg(&script)
        .arg(dir)
        .arg("--iters")
        .arg(iters.to_string())
        .output()
        .map_err(|e| format!("could not run {python}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    for l in text.lines().filter(|l| !l.starts_with("RESULT")) {
        println!("  {l}");
    }
    let field = |mode: &str, name: &str| -> Result<f64, String> {
        text.lines()
            .find(|l| l.starts_with("RESULT") && l.split_whitespace().nth(1) == Some(mode))
            .and_then(|line| {
                line.split_whitespace()
                    .find_map(|kv| kv.strip_prefix(name)?.strip_prefix('=')?.parse().ok())
            })
            .ok_or(format!("no RESULT {mode} {name} from the script"))
    };
    Ok([
        field("full", "p50_ms")?,
        field("full", "p99_ms")?,
        field("window", "p50_ms")?,
        field("window", "p99_ms")?,
    ])
}
