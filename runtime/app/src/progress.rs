//! A progress bar on stderr for long commands (lockstep runs, recordings), shown only when
//! stderr is a terminal: scripts, tests and CI logs get no control characters.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

/// A bar over a known total (seconds of executor time), or a spinner without one.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    /// A bar for `total_s` seconds (a spinner if `None`), labelled `what`; hidden when stderr
    /// is not a terminal.
    pub fn new(total_s: Option<f64>, what: &str) -> Self {
        if !std::io::stderr().is_terminal() {
            return Self { bar: None };
        }
        let bar = match total_s {
            Some(t) => {
                let bar = indicatif::ProgressBar::new((t * 1000.0).round() as u64);
                bar.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{msg} [{bar:30}] {prefix} ({elapsed} wall, eta {eta})",
                    )
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                    .progress_chars("=> "),
                );
                bar
            }
            None => indicatif::ProgressBar::new_spinner(),
        };
        bar.set_message(what.to_string());
        Self { bar: Some(bar) }
    }

    /// Seconds done.
    pub fn set(&mut self, done_s: f64) {
        if let Some(bar) = &self.bar {
            bar.set_position((done_s * 1000.0).max(0.0) as u64);
            bar.set_prefix(format!("{done_s:.1} s"));
        }
    }

    /// Remove the bar.
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// A thread that shows a run's progress (PD releases against the duration) until dropped.
pub struct Watcher {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Watcher {
    /// Watch the run against `total_s` (a spinner without one) on `pd_release` (the PD
    /// loop's newest release plus one, ns; 0 until its first tick, see
    /// [`crate::wiring::RunWiring`]); `None` when stderr is not a terminal (nothing to show).
    pub fn start(total_s: Option<f64>, what: &str, pd_release: Arc<AtomicU64>) -> Option<Self> {
        if !std::io::stderr().is_terminal() {
            return None;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let what = what.to_string();
        let thread = std::thread::Builder::new()
            .name("progress".into())
            .spawn(move || {
                let mut p = Progress::new(total_s, &what);
                let mut first = None;
                while !flag.load(Ordering::Relaxed) {
                    let now = pd_release.load(Ordering::Relaxed);
                    if now > 0 {
                        let t0 = *first.get_or_insert(now);
                        p.set((now - t0) as f64 * 1e-9);
                    }
                    // Unparked on drop: a run's end never waits for the next redraw.
                    std::thread::park_timeout(std::time::Duration::from_millis(100));
                }
                p.finish();
            })
            .ok()?;
        Some(Self {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}
