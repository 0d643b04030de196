//! `doggy-rt top --instance I`: a live terminal monitor of a running instance, attached over
//! shared memory like any other subscriber (nothing is added to the real-time path): per task
//! rate, wakeup p50 / p99 / max and execution time over the last seconds, deadline misses;
//! safety mode and the last trip; robot height, tilt and speed; perception's detection rate;
//! the runtime's memory. `--once` prints one snapshot as text (for scripts and tests).

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::time::Duration;

use anyhow::{Context, Result};
use doggy_bus::{Bus, Subscriber};
use doggy_contract::{GroundTruth, LowState, SafetyStatus, Target, TaskTiming};
use doggy_safety::tilt_deg;
use doggy_sched::realtime::monotonic_ns;
use doggy_sched::StopFlag;

/// One task tick as `top` keeps it.
#[derive(Debug, Clone, Copy)]
struct Tick {
    at_ns: u64,
    release_ns: u64,
    wakeup_ns: u64,
    exec_ns: u64,
    skipped: u64,
}

#[derive(Debug, Default)]
struct TaskWindow {
    ticks: VecDeque<Tick>,
    misses: u64,
    misses_at_window_start: Option<(u64, u64)>,
}

/// Figures of one task over the window.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskRow {
    /// Task name.
    pub name: String,
    /// Ticks per second of executor time over the window.
    pub rate_hz: f64,
    /// Wakeup latency, µs.
    pub wake_p50_us: f64,
    /// 99th percentile.
    pub wake_p99_us: f64,
    /// Largest.
    pub wake_max_us: f64,
    /// Execution time p99, µs.
    pub exec_p99_us: f64,
    /// Deadline misses since the task started.
    pub misses: u64,
    /// Deadline misses since `top` attached.
    pub window_misses: u64,
    /// Releases skipped within the window (a tick overran them; they are not in the rate).
    pub skipped: u64,
}

/// One picture of the instance.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// Instance.
    pub instance: String,
    /// Window length, s.
    pub window_s: f64,
    /// Per task, by name.
    pub tasks: Vec<TaskRow>,
    /// Safety mode ("following", "damping", "holding"; `None` before any status).
    pub safety_mode: Option<String>,
    /// Trips since start and the last one, described.
    pub trips: u32,
    /// The latched (or last) trip.
    pub last_trip: Option<String>,
    /// Base height, m (simulation).
    pub height_m: Option<f64>,
    /// Tilt from vertical, degrees.
    pub tilt_deg: Option<f64>,
    /// Horizontal speed, m/s.
    pub speed_m_s: Option<f64>,
    /// Perception targets per second.
    pub target_hz: Option<f64>,
    /// Fraction of them that were detections.
    pub detection_rate: Option<f64>,
    /// Resident memory of the runtime process, kB.
    pub rss_kb: Option<u64>,
    /// Its pid.
    pub pid: Option<u32>,
}

struct Monitor {
    instance: String,
    window_ns: u64,
    telemetry: Subscriber<TaskTiming>,
    safety: Subscriber<SafetyStatus>,
    truth: Subscriber<GroundTruth>,
    state: Subscriber<LowState>,
    targets: Subscriber<Target>,
    tasks: BTreeMap<String, TaskWindow>,
    last_safety: Option<SafetyStatus>,
    last_trip: Option<SafetyStatus>,
    last_truth: Option<GroundTruth>,
    last_state: Option<LowState>,
    target_times: VecDeque<(u64, bool)>,
}

fn percentile(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i] as f64 / 1e3
}

impl Monitor {
    fn new(instance: &str, window_s: f64) -> Result<Self> {
        let bus = Bus::open(instance).with_context(|| format!("instance `{instance}`"))?;
        Ok(Self {
            instance: instance.to_string(),
            window_ns: (window_s * 1e9) as u64,
            telemetry: bus.subscriber()?,
            safety: bus.subscriber()?,
            truth: bus.subscriber()?,
            state: bus.subscriber()?,
            targets: bus.subscriber()?,
            tasks: BTreeMap::new(),
            last_safety: None,
            last_trip: None,
            last_truth: None,
            last_state: None,
            target_times: VecDeque::new(),
        })
    }

    /// Take what arrived; returns the number of telemetry samples.
    fn poll(&mut self) -> Result<usize> {
        let now = monotonic_ns();
        let mut n = 0;
        while let Some(s) = self.telemetry.receive()? {
            let t = *s.payload();
            n += 1;
            let w = self.tasks.entry(t.name().to_string()).or_default();
            w.misses = t.deadline_misses;
            w.ticks.push_back(Tick {
                at_ns: now,
                release_ns: t.release_ns,
                wakeup_ns: t.start_ns.saturating_sub(t.release_ns),
                exec_ns: t.exec_ns,
                skipped: t.skipped_releases,
            });
            w.misses_at_window_start
                .get_or_insert((t.deadline_misses, now));
        }
        while let Some(s) = self.safety.receive()? {
            let st = *s.payload();
            if st.latched != 0 || st.trips > self.last_trip.map_or(0, |t| t.trips) {
                self.last_trip = Some(st);
            }
            self.last_safety = Some(st);
        }
        let mut g = GroundTruth::default();
        if self.truth.latest_into(&mut g)? {
            self.last_truth = Some(g);
        }
        let mut s = LowState::default();
        if self.state.latest_into(&mut s)? {
            self.last_state = Some(s);
        }
        while let Some(t) = self.targets.receive()? {
            self.target_times
                .push_back((t.payload().publish_ns, t.payload().detected != 0));
        }
        // Keep the window: by the samples' own executor time for telemetry (so the rate is
        // ticks per executor second), by arrival for the rest.
        let window = self.window_ns;
        for w in self.tasks.values_mut() {
            if let Some(last) = w.ticks.back().map(|t| t.release_ns) {
                while w
                    .ticks
                    .front()
                    .is_some_and(|t| last.saturating_sub(t.release_ns) > window)
                {
                    w.ticks.pop_front();
                }
            }
            while w
                .ticks
                .front()
                .is_some_and(|t| now.saturating_sub(t.at_ns) > 4 * window)
            {
                w.ticks.pop_front();
            }
        }
        if let Some(last) = self.target_times.back().map(|t| t.0) {
            while self
                .target_times
                .front()
                .is_some_and(|t| last.saturating_sub(t.0) > window)
            {
                self.target_times.pop_front();
            }
        }
        Ok(n)
    }

    fn snapshot(&self) -> Snapshot {
        let mut tasks = Vec::new();
        for (name, w) in &self.tasks {
            let n = w.ticks.len();
            if n == 0 {
                continue;
            }
            let span = w.ticks.back().map_or(0, |b| b.release_ns)
                - w.ticks.front().map_or(0, |f| f.release_ns);
            let rate_hz = if n > 1 && span > 0 {
                (n - 1) as f64 * 1e9 / span as f64
            } else {
                0.0
            };
            let mut wake: Vec<u64> = w.ticks.iter().map(|t| t.wakeup_ns).collect();
            let mut exec: Vec<u64> = w.ticks.iter().map(|t| t.exec_ns).collect();
            wake.sort_unstable();
            exec.sort_unstable();
            tasks.push(TaskRow {
                name: name.clone(),
                rate_hz,
                wake_p50_us: percentile(&wake, 0.5),
                wake_p99_us: percentile(&wake, 0.99),
                wake_max_us: wake.last().copied().unwrap_or(0) as f64 / 1e3,
                exec_p99_us: percentile(&exec, 0.99),
                misses: w.misses,
                window_misses: w.misses - w.misses_at_window_start.map_or(w.misses, |m| m.0),
                skipped: w.ticks.back().map_or(0, |b| b.skipped)
                    - w.ticks.front().map_or(0, |f| f.skipped),
            });
        }
        let describe = |s: &SafetyStatus| {
            format!(
                "{} on {} (value {}, limit {}) at PD tick {}{}",
                s.cause().as_str(),
                s.joint_name().unwrap_or("the whole robot"),
                s.value,
                s.limit,
                s.trip_tick,
                if s.latched != 0 { ", latched" } else { "" }
            )
        };
        let (height_m, tilt, speed) = match (&self.last_truth, &self.last_state) {
            (Some(g), _) => (
                Some(g.base_pos[2] as f64),
                Some(tilt_deg(g.base_quat)),
                Some(
                    ((g.base_lin_vel_world[0] as f64).powi(2)
                        + (g.base_lin_vel_world[1] as f64).powi(2))
                    .sqrt(),
                ),
            ),
            (None, Some(s)) => (
                None,
                Some(tilt_deg(s.imu.quat)),
                (s.base_lin_vel_valid != 0).then(|| {
                    ((s.base_lin_vel[0] as f64).powi(2) + (s.base_lin_vel[1] as f64).powi(2)).sqrt()
                }),
            ),
            _ => (None, None, None),
        };
        let (target_hz, detection_rate) = match (
            self.target_times.front(),
            self.target_times.back(),
            self.target_times.len(),
        ) {
            (Some(a), Some(b), n) if n > 1 && b.0 > a.0 => (
                Some((n - 1) as f64 * 1e9 / (b.0 - a.0) as f64),
                Some(self.target_times.iter().filter(|t| t.1).count() as f64 / n as f64),
            ),
            _ => (None, None),
        };
        let pid = doggy_bus::instance_lock::holder_pid(&self.instance);
        Snapshot {
            instance: self.instance.clone(),
            window_s: self.window_ns as f64 * 1e-9,
            tasks,
            safety_mode: self.last_safety.map(|s| mode_name(s.mode).to_string()),
            trips: self.last_safety.map_or(0, |s| s.trips),
            last_trip: self.last_trip.as_ref().map(describe),
            height_m,
            tilt_deg: tilt,
            speed_m_s: speed,
            target_hz,
            detection_rate,
            rss_kb: pid.and_then(rss_kb),
            pid,
        }
    }
}

fn mode_name(mode: u8) -> &'static str {
    match mode {
        doggy_contract::MODE_FOLLOWING => "following",
        doggy_contract::MODE_HOLDING => "holding",
        _ => "damping",
    }
}

fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

fn opt(v: Option<f64>, unit: &str, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}{unit}"))
}

impl Snapshot {
    /// The snapshot as text: a task table, then one line each for safety, robot,
    /// perception and memory.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "doggy-rt top — instance `{}`, last {:.1} s",
            self.instance, self.window_s
        );
        let _ = writeln!(
            s,
            "{:<12} {:>9} {:>10} {:>10} {:>10} {:>10} {:>8} {:>8} {:>8}",
            "task",
            "rate Hz",
            "wake p50",
            "wake p99",
            "wake max",
            "exec p99",
            "misses",
            "new",
            "skipped"
        );
        for t in &self.tasks {
            let _ = writeln!(
                s,
                "{:<12} {:>9.2} {:>8.1}µs {:>8.1}µs {:>8.1}µs {:>8.1}µs {:>8} {:>8} {:>8}",
                t.name,
                t.rate_hz,
                t.wake_p50_us,
                t.wake_p99_us,
                t.wake_max_us,
                t.exec_p99_us,
                t.misses,
                t.window_misses,
                t.skipped
            );
        }
        let _ = writeln!(
            s,
            "safety: {}, {} trip(s){}",
            self.safety_mode.as_deref().unwrap_or("no status yet"),
            self.trips,
            self.last_trip
                .as_ref()
                .map_or(String::new(), |t| format!("; last: {t}"))
        );
        let _ = writeln!(
            s,
            "robot: height {}, tilt {}, speed {}",
            opt(self.height_m, " m", 3),
            opt(self.tilt_deg, "°", 1),
            opt(self.speed_m_s, " m/s", 2)
        );
        let _ = writeln!(
            s,
            "perception: {} targets/s, detection rate {}",
            opt(self.target_hz, "", 1),
            opt(self.detection_rate.map(|r| r * 100.0), " %", 0)
        );
        let _ = writeln!(
            s,
            "memory: {}{}",
            self.rss_kb.map_or("-".to_string(), |kb| format!(
                "{:.1} MiB RSS",
                kb as f64 / 1024.0
            )),
            self.pid.map_or(String::new(), |p| format!(" (pid {p})"))
        );
        s
    }
}

/// The line printed when nothing answers on the instance.
pub fn nothing_running(instance: &str) -> String {
    format!("no doggy-rt running on instance `{instance}` (no telemetry within 2 s)")
}

/// How long to wait for the first telemetry sample.
const FIRST_SAMPLE: Duration = Duration::from_secs(2);

/// One snapshot after watching for `window_s` seconds; `None` when nothing runs.
pub fn once(instance: &str, window_s: f64) -> Result<Option<Snapshot>> {
    let mut m = Monitor::new(instance, window_s)?;
    let t0 = std::time::Instant::now();
    let mut seen = false;
    while t0.elapsed() < FIRST_SAMPLE && !seen {
        seen = m.poll()? > 0;
        std::thread::sleep(Duration::from_millis(20));
    }
    if !seen {
        return Ok(None);
    }
    let t1 = std::time::Instant::now();
    while t1.elapsed().as_secs_f64() < window_s {
        m.poll()?;
        std::thread::sleep(Duration::from_millis(50));
    }
    m.poll()?;
    Ok(Some(m.snapshot()))
}

/// The live monitor: redraws every 250 ms until `q`, Esc, Ctrl-C or `stop`.
pub fn live(instance: &str, window_s: f64, stop: &StopFlag) -> Result<()> {
    use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
    use ratatui::layout::{Constraint, Layout};
    use ratatui::style::{Modifier, Style};
    use ratatui::widgets::{Block, Paragraph, Row, Table};

    let mut m = Monitor::new(instance, window_s)?;
    let mut terminal = ratatui::init();
    let result = (|| -> Result<()> {
        let mut last_sample = std::time::Instant::now();
        loop {
            if m.poll()? > 0 {
                last_sample = std::time::Instant::now();
            }
            let snap = m.snapshot();
            let quiet = last_sample.elapsed() > FIRST_SAMPLE;
            terminal.draw(|f| {
                let [head, table, info] = Layout::vertical([
                    Constraint::Length(1),
                    Constraint::Length(snap.tasks.len() as u16 + 3),
                    Constraint::Min(6),
                ])
                .areas(f.area());
                let title = if quiet {
                    nothing_running(instance)
                } else {
                    format!("doggy-rt top — instance `{instance}`, last {window_s:.1} s — q quits")
                };
                f.render_widget(Paragraph::new(title), head);
                let rows = snap.tasks.iter().map(|t| {
                    Row::new(vec![
                        t.name.clone(),
                        format!("{:.2}", t.rate_hz),
                        format!("{:.1}", t.wake_p50_us),
                        format!("{:.1}", t.wake_p99_us),
                        format!("{:.1}", t.wake_max_us),
                        format!("{:.1}", t.exec_p99_us),
                        t.misses.to_string(),
                        t.window_misses.to_string(),
                        t.skipped.to_string(),
                    ])
                });
                let widths = [Constraint::Length(12)]
                    .into_iter()
                    .chain(std::iter::repeat_n(Constraint::Length(11), 8));
                let header = Row::new(vec![
                    "task",
                    "rate Hz",
                    "wake p50µs",
                    "wake p99µs",
                    "wake maxµs",
                    "exec p99µs",
                    "misses",
                    "new",
                    "skipped",
                ])
                .style(Style::default().add_modifier(Modifier::BOLD));
                f.render_widget(
                    Table::new(rows, widths)
                        .header(header)
                        .block(Block::bordered().title("tasks")),
                    table,
                );
                let text: String = snap.text().lines().skip(2 + snap.tasks.len()).fold(
                    String::new(),
                    |mut acc, l| {
                        acc.push_str(l);
                        acc.push('\n');
                        acc
                    },
                );
                f.render_widget(
                    Paragraph::new(text).block(Block::bordered().title("robot")),
                    info,
                );
            })?;
            if stop.is_raised() {
                return Ok(());
            }
            if event::poll(Duration::from_millis(250))? {
                if let Event::Key(k) = event::read()? {
                    let ctrl_c =
                        k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                    if matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) || ctrl_c {
                        return Ok(());
                    }
                }
            }
        }
    })();
    ratatui::restore();
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_the_text_table() {
        let v: Vec<u64> = (1..=100).map(|i| i * 1000).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        let s = Snapshot {
            instance: "x".into(),
            window_s: 2.0,
            tasks: vec![TaskRow {
                name: "pd".into(),
                rate_hz: 500.0,
                wake_p50_us: 12.0,
                wake_p99_us: 60.0,
                wake_max_us: 400.0,
                exec_p99_us: 150.0,
                misses: 3,
                window_misses: 0,
                skipped: 0,
            }],
            ..Snapshot::default()
        };
        let t = s.text();
        assert!(t.contains("pd") && t.contains("500.00"), "{t}");
        assert!(t.contains("safety: no status yet"), "{t}");
    }
}
