//! The report as text: the terminal table and the side-by-side comparison of two runs.

use std::fmt::Write as _;

use super::*;

impl Report {
    /// The headline figures of two runs side by side, with B/A ratios.
    pub fn compare(a: &Report, b: &Report, name_a: &str, name_b: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "A: {name_a} ({} {}, {:.1} s)",
            a.mode, a.backend, a.duration_s
        );
        let _ = writeln!(
            s,
            "B: {name_b} ({} {}, {:.1} s)",
            b.mode, b.backend, b.duration_s
        );
        let _ = writeln!(
            s,
            "{:<44} {:>11} {:>11} {:>7}",
            "figure (µs)", "A", "B", "B/A"
        );
        let mut line = |label: String, x: Option<f64>, y: Option<f64>| {
            let f = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.1}"));
            let ratio = match (x, y) {
                (Some(x), Some(y)) if x > 0.0 => format!("{:.2}", y / x),
                _ => "—".to_string(),
            };
            let _ = writeln!(s, "{label:<44} {:>11} {:>11} {ratio:>7}", f(x), f(y));
        };
        let pick = |p: Option<&Percentiles>| {
            [
                p.map(|p| p.p50),
                p.map(|p| p.p99),
                p.map(|p| p.p999),
                p.map(|p| p.max),
            ]
        };
        let names = ["p50", "p99", "p99.9", "max"];
        let tasks: std::collections::BTreeSet<&String> =
            a.tasks.keys().chain(b.tasks.keys()).collect();
        for t in tasks {
            for (metric, get) in [
                (
                    "wakeup",
                    (|r: &TaskReport| &r.wakeup_latency_us) as fn(&TaskReport) -> &Percentiles,
                ),
                ("exec", |r: &TaskReport| &r.exec_time_us),
            ] {
                let x = pick(a.tasks.get(t).map(get));
                let y = pick(b.tasks.get(t).map(get));
                for i in [1, 3] {
                    line(format!("{t} {metric} {}", names[i]), x[i], y[i]);
                }
            }
            let misses = |r: &Report| r.tasks.get(t).map(|x| x.deadline_misses as f64);
            line(format!("{t} deadline misses (count)"), misses(a), misses(b));
        }
        let hops: std::collections::BTreeSet<&String> =
            a.hops.keys().chain(b.hops.keys()).collect();
        for h in hops {
            let x = pick(a.hops.get(h).and_then(|p| p.latency_us.as_ref()));
            let y = pick(b.hops.get(h).and_then(|p| p.latency_us.as_ref()));
            for i in [0, 1, 3] {
                line(format!("hop {h} {}", names[i]), x[i], y[i]);
            }
        }
        for (part, get) in [
            (
                "total",
                (|e: &EndToEndReport| e.total.as_ref())
                    as fn(&EndToEndReport) -> Option<&Percentiles>,
            ),
            ("processing", |e: &EndToEndReport| e.processing.as_ref()),
        ] {
            let x = pick(get(&a.end_to_end_us));
            let y = pick(get(&b.end_to_end_us));
            for i in [0, 1, 3] {
                line(format!("end-to-end {part} {}", names[i]), x[i], y[i]);
            }
        }
        let kb = |r: &Report| (r.memory.samples > 0).then_some(r.memory.max_kb as f64);
        line("max RSS (kB)".to_string(), kb(a), kb(b));
        s
    }

    /// The terminal summary.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "doggy-rt {} run, backend {}, {:.1} s ({:.2} s wall), seed {}, trace_hash {}",
            self.mode, self.backend, self.duration_s, self.wall_time_s, self.seed, self.trace_hash
        );
        if let Some(f) = &self.failure {
            let _ = writeln!(
                s,
                "FAILED: task `{}` {} {} at {:.3} s: {} — the run was stopped, the PD loop damping",
                f.task,
                if f.panicked { "panicked" } else { "failed" },
                f.tick
                    .map_or(format!("in {}", f.phase), |t| format!("in {} {t}", f.phase)),
                f.time_s,
                f.message
            );
        }
        let _ = writeln!(
            s,
            "{:<11} {:>8} {:>7} {:>4} {:<14} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7}",
            "task",
            "rate Hz",
            "ticks",
            "core",
            "policy",
            "wake p50",
            "wake p99",
            "p99.9",
            "wake max",
            "exec p99",
            "misses"
        );
        for (name, t) in &self.tasks {
            let _ = writeln!(
                s,
                "{:<11} {:>8.2} {:>7} {:>4} {:<14} {:>7.1}µs {:>7.1}µs {:>7.1}µs {:>7.1}µs {:>8.1}µs {:>7}",
                name,
                t.rate_hz,
                t.ticks,
                t.core,
                short_policy(&t.sched_policy),
                t.wakeup_latency_us.p50,
                t.wakeup_latency_us.p99,
                t.wakeup_latency_us.p999,
                t.wakeup_latency_us.max,
                t.exec_time_us.p99,
                t.deadline_misses
            );
        }
        for (topic, h) in &self.hops {
            if let Some(p) = &h.latency_us {
                let _ = writeln!(
                    s,
                    "hop {:<14} → {:<11} p50 {:>8.1}µs  p99 {:>8.1}µs  p99.9 {:>8.1}µs  max {:>8.1}µs  ({} samples{})",
                    topic,
                    h.receiver,
                    p.p50,
                    p.p99,
                    p.p999,
                    p.max,
                    p.count,
                    if h.clock == "virtual" { ", virtual time" } else { "" }
                );
            }
            for (receiver, n) in &h.refused {
                let _ = writeln!(
                    s,
                    "hop {topic:<14} → {receiver:<11} REFUSED {n} implausible samples (not used)"
                );
            }
        }
        let e = &self.end_to_end_us;
        if let (Some(t), Some(p)) = (&e.total, &e.processing) {
            let _ = writeln!(
                s,
                "end to end (capture → torque, {} observations{}): total p50 {:.1} ms p99 {:.1} ms max {:.1} ms; processing p50 {:.1}µs p99 {:.1}µs{}",
                e.samples,
                if e.clock == "virtual" { ", virtual time" } else { "" },
                t.p50 / 1e3,
                t.p99 / 1e3,
                t.max / 1e3,
                p.p50,
                p.p99,
                e.camera_latency_ms
                    .as_ref()
                    .map_or(String::new(), |c| format!("; modelled camera latency {:.0}–{:.0} ms", c.min, c.max))
            );
        } else {
            let _ = writeln!(
                s,
                "end to end: no observation reached the PD loop (the stand policy uses none; run a learned policy with the camera)"
            );
        }
        let m = &self.memory;
        if m.samples > 0 {
            let _ = writeln!(
                s,
                "memory: RSS {} kB after warm-up, {} kB at the end ({:+} kB), max {} kB, {} samples",
                m.start_kb, m.end_kb, m.growth_kb, m.max_kb, m.samples
            );
        }
        if let Some(d) = self.drift.get("pd") {
            let _ = writeln!(
                s,
                "pd schedule drift: wakeup p99 {:.1}µs in the first {:.0} s, {:.1}µs in the last ({:+.1}µs); largest release offset from the grid {} ns",
                d.first_window.wakeup_p99_us,
                d.window_s,
                d.last_window.wakeup_p99_us,
                d.wakeup_p99_change_us,
                d.release_offset_max_ns
            );
        }
        let r = &self.robot;
        let f =
            |v: Option<f64>, unit: &str| v.map_or("n/a".to_string(), |v| format!("{v:.3}{unit}"));
        let _ = writeln!(
            s,
            "robot: min base height {} (final {}), max |pitch| {}, fell: {}",
            f(r.base_height_min_m, " m"),
            f(r.base_height_final_m, " m"),
            f(r.pitch_max_deg, "°"),
            if r.fell { "YES" } else { "no" }
        );
        if let Some(line) = doggy_monitor::track::summary_line(&r.track) {
            let _ = writeln!(s, "{line}");
        }
        if !self.restarts.is_empty() {
            let list: Vec<String> = self
                .restarts
                .iter()
                .map(|(task, n)| format!("{task} {n}"))
                .collect();
            let _ = writeln!(s, "isolated tasks, restarts: {}", list.join(", "));
        }
        if let Some(g) = &self.go2 {
            let _ = writeln!(
                s,
                "go2: {} on {}, LowCmd {} at {:.1} Hz, round trip p50 {:.0} µs p99 {:.0} µs ({} samples), LowState {} (bad CRC {}), phases {}, fault {}",
                if g.live { "live" } else { "dry run" },
                g.lowcmd_topic,
                g.lowcmd_sent,
                g.lowcmd_rate_hz,
                g.round_trip_p50_us,
                g.round_trip_p99_us,
                g.round_trip_samples,
                g.lowstate_received,
                g.lowstate_crc_drops,
                g.phases.join(" → "),
                g.fault.as_deref().unwrap_or("none")
            );
        }
        let p = &self.perception;
        let num = |path: &[&str]| {
            let mut v = p;
            for k in path {
                v = v.get(k)?;
            }
            v.as_f64()
        };
        let frames = num(&["frames"]).unwrap_or(0.0);
        if frames > 0.0 {
            let _ = writeln!(
                s,
                "perception: {} frames, {} with the ball in view, detection rate {}, false positives {}, error p50 {} p90 {} max {}",
                frames,
                num(&["in_view"]).unwrap_or(0.0),
                f(num(&["detection_rate"]), ""),
                f(num(&["false_positive_rate"]), ""),
                f(num(&["position_error_m", "p50"]), " m"),
                f(num(&["position_error_m", "p90"]), " m"),
                f(num(&["position_error_m", "max"]), " m"),
            );
        }
        for t in &self.safety.trips {
            let _ = writeln!(
                s,
                "safety trip: {} on {} (value {:.3}, limit {:.3}) at PD tick {} ({:.3} s){}",
                t.cause,
                t.joint
                    .as_deref()
                    .map_or("the whole robot".to_string(), |j| format!("joint {j}")),
                t.value,
                t.limit,
                t.tick,
                t.time_s,
                if t.detail.is_empty() {
                    String::new()
                } else {
                    format!(": {}", t.detail)
                }
            );
        }
        s
    }
}

fn short_policy(p: &str) -> &str {
    if p.starts_with("lockstep") {
        "lockstep"
    } else {
        p
    }
}
