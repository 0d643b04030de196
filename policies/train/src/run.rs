//! A training run on disk: `<out>/config.toml` (what ran), `metrics.csv` (one row per
//! iteration), `learning_curve.html`, `checkpoint.safetensors` + `checkpoint.json` (networks,
//! normalisers, Adam moments, counters, curriculum levels: enough to resume), and
//! `export/<name>.{onnx,toml}` (the latest export, checked against tract).

use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use candle_core::Tensor;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::ppo::{DeterministicEval, IterStats, Trainer};
use crate::TrainError;

/// Counters saved beside the tensors.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CheckpointMeta {
    /// Policy name.
    pub name: String,
    /// Iterations done.
    pub iteration: u64,
    /// Environment steps done.
    pub env_steps: u64,
    /// Training wall time, s.
    pub wall_s: f64,
    /// Curriculum level per environment.
    pub levels: Vec<u32>,
    /// Highest level reached.
    pub max_level_reached: u32,
    /// Seed of the run.
    pub seed: u64,
    /// Length of the actor observation (checked on resume).
    pub obs_len: usize,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// The files of one run.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The directory.
    pub dir: PathBuf,
}

/// The metrics CSV header, in the order [`csv_row`] writes.
pub const CSV_HEADER: &str = "iteration,env_steps,wall_s,steps_per_s,rollout_share,mean_return,mean_episode_s,catch_episodes,caught_rate,success_rate,fall_rate,walk_episodes,walk_vx_rmse,mean_level,max_level,action_std,learning_rate,kl,policy_loss,value_loss,success_h0.3,success_h0.4,success_h0.5,success_h0.6,success_h0.7,success_h0.8,success_h0.9,success_h1.0";

/// One CSV row for `s` (heights without episodes are left empty).
pub fn csv_row(s: &IterStats) -> String {
    let mut row = format!(
        "{},{},{:.1},{:.1},{:.3},{:.4},{:.3},{},{:.4},{:.4},{:.4},{},{:.4},{:.3},{},{:.4},{:.3e},{:.5},{:.5},{:.5}",
        s.iteration,
        s.env_steps,
        s.wall_s,
        s.steps_per_s,
        s.rollout_share,
        s.mean_return,
        s.mean_episode_s,
        s.catch_episodes,
        s.caught_rate,
        s.success_rate,
        s.fall_rate,
        s.walk_episodes,
        s.walk_vx_rmse,
        s.mean_level,
        s.max_level,
        s.action_std,
        s.learning_rate,
        s.kl,
        s.policy_loss,
        s.value_loss
    );
    for &(_, n, ok) in &s.success_by_height {
        if n == 0 {
            row.push(',');
        } else {
            let _ = write!(row, ",{:.3}", f64::from(ok) / f64::from(n));
        }
    }
    row
}

impl RunDir {
    /// The run in `dir` (created if missing).
    pub fn create(dir: &Path) -> Result<Self, TrainError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    /// `checkpoint.json`.
    pub fn meta_path(&self) -> PathBuf {
        self.dir.join("checkpoint.json")
    }

    /// `checkpoint.safetensors`.
    pub fn tensors_path(&self) -> PathBuf {
        self.dir.join("checkpoint.safetensors")
    }

    /// `metrics.csv`.
    pub fn metrics_path(&self) -> PathBuf {
        self.dir.join("metrics.csv")
    }

    /// Is there a checkpoint to resume from?
    pub fn has_checkpoint(&self) -> bool {
        self.meta_path().exists() && self.tensors_path().exists()
    }

    /// Save the trainer's state (atomically: tensors and counters are written beside the old
    /// ones, then renamed over them, counters last).
    pub fn save(&self, t: &Trainer) -> Result<(), TrainError> {
        let mut tensors = t.ac.state_tensors()?;
        tensors.extend(t.opt.state_tensors()?);
        let tmp = self.dir.join("checkpoint.safetensors.tmp");
        candle_core::safetensors::save(&tensors, &tmp)?;
        std::fs::rename(&tmp, self.tensors_path()).map_err(io(&tmp))?;
        let meta = CheckpointMeta {
            name: t.cfg.name.clone(),
            iteration: t.iteration,
            env_steps: t.env_steps,
            wall_s: t.wall_before_s,
            levels: t.levels(),
            max_level_reached: t.max_level_reached,
            seed: t.cfg.seed,
            obs_len: t.shared.obs_len(),
        };
        let json = serde_json::to_string_pretty(&meta).map_err(|e| TrainError::Checkpoint {
            path: self.meta_path(),
            reason: e.to_string(),
        })?;
        let tmp = self.dir.join("checkpoint.json.tmp");
        std::fs::write(&tmp, json).map_err(io(&tmp))?;
        std::fs::rename(&tmp, self.meta_path()).map_err(io(&tmp))?;
        Ok(())
    }

    /// Load a checkpoint into `t` (networks, normalisers, Adam, counters, levels).
    pub fn load(&self, t: &mut Trainer) -> Result<CheckpointMeta, TrainError> {
        let mp = self.meta_path();
        let text = std::fs::read_to_string(&mp).map_err(io(&mp))?;
        let meta: CheckpointMeta =
            serde_json::from_str(&text).map_err(|e| TrainError::Checkpoint {
                path: mp.clone(),
                reason: e.to_string(),
            })?;
        let bad = |reason: String| TrainError::Checkpoint {
            path: mp.clone(),
            reason,
        };
        if meta.obs_len != t.shared.obs_len() {
            return Err(bad(format!(
                "trained on {} observation values, the spec gives {}",
                meta.obs_len,
                t.shared.obs_len()
            )));
        }
        if meta.levels.len() != t.cfg.env.num_envs {
            return Err(bad(format!(
                "saved with {} environments, the config has {}",
                meta.levels.len(),
                t.cfg.env.num_envs
            )));
        }
        let tensors: HashMap<String, Tensor> =
            candle_core::safetensors::load(self.tensors_path(), &crate::net::DEV)?;
        t.ac.load_state(&tensors).map_err(|e| bad(e.to_string()))?;
        t.opt.load_state(&tensors).map_err(|e| bad(e.to_string()))?;
        t.iteration = meta.iteration;
        t.env_steps = meta.env_steps;
        t.wall_before_s = meta.wall_s;
        t.max_level_reached = meta.max_level_reached;
        // A config may raise the floor (or lower the ceiling) of the adaptive rate.
        t.opt.lr = t
            .opt
            .lr
            .clamp(t.cfg.ppo.min_learning_rate, t.cfg.ppo.max_learning_rate);
        t.set_levels(&meta.levels)?;
        t.reseed(meta.iteration + 1);
        Ok(meta)
    }

    /// Append one row to `metrics.csv` (header first on a new file). On resume the rows after
    /// the checkpoint's iteration (from an interrupted session) are dropped first by
    /// [`RunDir::truncate_metrics`].
    pub fn append_metrics(&self, s: &IterStats) -> Result<(), TrainError> {
        append_row(&self.metrics_path(), CSV_HEADER, &csv_row(s))
    }

    /// `eval.csv`: the deterministic policy's scores ([`Trainer::evaluate`]).
    pub fn eval_path(&self) -> PathBuf {
        self.dir.join("eval.csv")
    }

    /// Append one evaluation row to `eval.csv` (header first on a new file): iteration,
    /// cumulative env steps and wall hours, success per height, Walk speed and falls.
    pub fn append_eval(&self, t: &Trainer, e: &DeterministicEval) -> Result<(), TrainError> {
        let mut head = String::from("iteration,env_steps,wall_h");
        for (h, _) in &e.success_by_height {
            let _ = write!(head, ",success_{h:.2}m");
        }
        let _ = write!(head, ",walk_vx_{:.2},walk_fall_rate", t.cfg.eval.walk_vx);
        let mut row = format!(
            "{},{},{:.3}",
            t.iteration,
            t.env_steps,
            t.wall_before_s / 3600.0
        );
        for (_, ok) in &e.success_by_height {
            let _ = write!(row, ",{ok:.3}");
        }
        let _ = write!(row, ",{:.3},{:.3}", e.walk_vx, e.walk_fall_rate);
        append_row(&self.eval_path(), &head, &row)
    }

    /// Keep only the metrics (and evaluation) rows up to `iteration` (a resumed run repeats
    /// what came after).
    pub fn truncate_metrics(&self, iteration: u64) -> Result<(), TrainError> {
        truncate_rows(&self.eval_path(), iteration)?;
        truncate_rows(&self.metrics_path(), iteration)
    }
}

/// Append `row` to the CSV file `p`, writing `header` first when the file is new.
fn append_row(p: &Path, header: &str, row: &str) -> Result<(), TrainError> {
    let new = !p.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(p)
        .map_err(io(p))?;
    if new {
        writeln!(f, "{header}").map_err(io(p))?;
    }
    writeln!(f, "{row}").map_err(io(p))
}

/// Keep the header and the rows of `p` whose first field is an iteration ≤ `iteration`.
fn truncate_rows(p: &Path, iteration: u64) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(p) else {
        return Ok(());
    };
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        let keep = i == 0
            || line
                .split(',')
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .is_some_and(|it| it <= iteration);
        if keep {
            out.push_str(line);
            out.push('\n');
        }
    }
    std::fs::write(p, out).map_err(io(p))
}

impl RunDir {
    /// Render `learning_curve.html` from `metrics.csv`.
    pub fn render_curves(&self, title: &str) -> Result<PathBuf, TrainError> {
        let p = self.metrics_path();
        let text = std::fs::read_to_string(&p).map_err(io(&p))?;
        let eval = std::fs::read_to_string(self.eval_path()).ok();
        let html = learning_curve_html(title, &text, eval.as_deref());
        let out = self.dir.join("learning_curve.html");
        std::fs::write(&out, html).map_err(io(&out))?;
        Ok(out)
    }
}

/// Columns of a metrics CSV by name (empty cells are NaN).
pub fn parse_metrics(csv: &str) -> HashMap<String, Vec<f64>> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let mut cols: HashMap<String, Vec<f64>> =
        header.iter().map(|h| (h.to_string(), Vec::new())).collect();
    for line in lines {
        for (h, v) in header.iter().zip(line.split(',')) {
            if let Some(c) = cols.get_mut(*h) {
                c.push(v.parse().unwrap_or(f64::NAN));
            }
        }
    }
    cols
}

fn chart(title: &str, x: &[f64], series: &[(&str, &[f64])], y_desc: &str) -> String {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (640, 300)).into_drawing_area();
        let _ = root.fill(&WHITE);
        let finite = |v: &&f64| v.is_finite();
        let xmax = x.iter().filter(finite).cloned().fold(1.0, f64::max);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (_, s) in series {
            for v in s.iter().filter(finite) {
                lo = lo.min(*v);
                hi = hi.max(*v);
            }
        }
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            hi = lo + 1.0;
        }
        let pad = 0.05 * (hi - lo);
        let built = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..xmax, (lo - pad)..(hi + pad));
        let Ok(mut c) = built else {
            return format!("<p>cannot draw {title}</p>");
        };
        let _ = c
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc(y_desc)
            .x_label_formatter(&|v| format!("{:.1}M", v / 1e6))
            .draw();
        let colours = [
            BLUE,
            RED,
            GREEN,
            MAGENTA,
            CYAN,
            BLACK,
            RGBColor(200, 120, 0),
            RGBColor(120, 0, 200),
        ];
        for (k, (label, s)) in series.iter().enumerate() {
            let col = colours[k % colours.len()];
            let pts: Vec<(f64, f64)> = x
                .iter()
                .zip(s.iter())
                .filter(|(a, b)| a.is_finite() && b.is_finite())
                .map(|(a, b)| (*a, *b))
                .collect();
            if let Ok(a) = c.draw_series(LineSeries::new(pts, col.stroke_width(2))) {
                a.label(*label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 15, y)], col.stroke_width(2))
                });
            }
        }
        let _ = c
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw();
        let _ = root.present();
    }
    svg
}

/// Moving average over `w` rows (NaN cells skipped), so noisy per-iteration rates read.
pub fn smooth(v: &[f64], w: usize) -> Vec<f64> {
    (0..v.len())
        .map(|i| {
            let lo = i.saturating_sub(w - 1);
            let win: Vec<f64> = v[lo..=i]
                .iter()
                .copied()
                .filter(|x| x.is_finite())
                .collect();
            if win.is_empty() {
                f64::NAN
            } else {
                win.iter().sum::<f64>() / win.len() as f64
            }
        })
        .collect()
}

/// A self-contained learning-curve page from a metrics CSV (and, when given, the
/// deterministic evaluations of `eval.csv`: the numbers to steer by, drawn first).
pub fn learning_curve_html(title: &str, csv: &str, eval_csv: Option<&str>) -> String {
    let c = parse_metrics(csv);
    let empty = Vec::new();
    let col = |k: &str| c.get(k).unwrap_or(&empty);
    let x = col("env_steps");
    let s = |k: &str| smooth(col(k), 10);
    let mut page = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{title}</title>\
         <style>body{{font-family:sans-serif;max-width:1320px}} .plot{{display:inline-block}}</style>\
         </head><body><h1>{title}</h1><p>{} iterations, {:.1} M environment steps, {:.2} h of training. \
         Rates are averaged over 10 iterations.</p>",
        x.len(),
        x.last().copied().unwrap_or(0.0) / 1e6,
        col("wall_s").last().copied().unwrap_or(0.0) / 3600.0
    );
    let heights: Vec<(String, Vec<f64>)> = ["0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9", "1.0"]
        .iter()
        .map(|h| (format!("{h} m"), smooth(col(&format!("success_h{h}")), 20)))
        .collect();
    let height_refs: Vec<(&str, &[f64])> = heights
        .iter()
        .map(|(l, v)| (l.as_str(), v.as_slice()))
        .collect();
    let plots = [
        chart(
            "episode return",
            x,
            &[("mean return", &s("mean_return"))],
            "return",
        ),
        chart(
            "catch episodes",
            x,
            &[
                ("caught", &s("caught_rate")),
                ("caught and not fallen", &s("success_rate")),
                ("fell (all episodes)", &s("fall_rate")),
            ],
            "share",
        ),
        chart(
            "success by ball height (20-iteration average)",
            x,
            &height_refs,
            "share",
        ),
        chart(
            "height curriculum",
            x,
            &[
                ("mean level", &s("mean_level")),
                ("highest level", col("max_level")),
            ],
            "level",
        ),
        chart(
            "walk: forward speed error",
            x,
            &[("RMSE", &s("walk_vx_rmse"))],
            "m/s",
        ),
        chart(
            "throughput",
            x,
            &[("env steps / s", &s("steps_per_s"))],
            "steps / s",
        ),
        chart("action noise", x, &[("mean σ", col("action_std"))], "σ"),
        chart(
            "PPO",
            x,
            &[
                ("value loss", &s("value_loss")),
                (
                    "KL × 100",
                    &col("kl").iter().map(|v| v * 100.0).collect::<Vec<_>>(),
                ),
            ],
            "",
        ),
    ];
    let mut eval_plots = Vec::new();
    if let Some(e) = eval_csv {
        let ec = parse_metrics(e);
        let ex = ec.get("env_steps").unwrap_or(&empty);
        let mut names: Vec<&String> = ec.keys().collect();
        names.sort();
        let success: Vec<(&str, &[f64])> = names
            .iter()
            .filter(|k| k.starts_with("success_"))
            .map(|k| (k.trim_start_matches("success_"), ec[*k].as_slice()))
            .collect();
        eval_plots.push(chart(
            "deterministic policy: catch success by ball height (eval.csv)",
            ex,
            &success,
            "share",
        ));
        let walk: Vec<(&str, &[f64])> = names
            .iter()
            .filter(|k| k.starts_with("walk_"))
            .map(|k| (k.as_str(), ec[*k].as_slice()))
            .collect();
        eval_plots.push(chart(
            "deterministic policy: Walk (mean speed m/s under its command, fall share)",
            ex,
            &walk,
            "",
        ));
    }
    for p in eval_plots.into_iter().chain(plots) {
        page.push_str("<div class=\"plot\">");
        page.push_str(&p);
        page.push_str("</div>");
    }
    page.push_str("</body></html>");
    page
}
