//! Per-height summaries, the printed table, `eval.json` and `eval.html`.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use plotters::prelude::*;
use serde::Serialize;

use crate::judge::TrialResult;
use crate::layout::TrialLayout;

/// The paper's Table I (simulation): success rates at 0.5 / 0.7 / 0.9 m.
pub const PAPER_TABLE_I: [(&str, [f64; 3]); 3] = [
    ("GRU (paper)", [0.922, 0.708, 0.433]),
    ("Transformer (paper)", [0.870, 0.711, 0.437]),
    ("MLP (paper)", [0.819, 0.354, 0.000]),
];
/// The heights of Table I, m.
pub const PAPER_HEIGHTS: [f64; 3] = [0.5, 0.7, 0.9];

/// 95 % Wilson score interval of `k` successes in `n` trials.
pub fn wilson(k: u32, n: u32) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054;
    let n = f64::from(n);
    let p = f64::from(k) / n;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / (1.0 + z2 / n);
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// One height's counts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeightSummary {
    /// Trials run.
    pub trials: u32,
    /// Successes.
    pub successes: u32,
    /// successes / trials.
    pub success_rate: f64,
    /// 95 % Wilson interval, low end.
    pub ci95_low: f64,
    /// 95 % Wilson interval, high end.
    pub ci95_high: f64,
    /// Trials with a catch (successful or not).
    pub caught: u32,
    /// Trials with a fall.
    pub fell: u32,
    /// Trials without catch or fall before the time limit.
    pub timeouts: u32,
    /// Mean time from the policy's takeover to the catch over the caught trials, s.
    pub mean_time_to_catch_s: Option<f64>,
    /// Mean closest mouth–ball distance, m.
    pub mean_min_distance_m: f64,
}

impl HeightSummary {
    /// Summarise results.
    pub fn of(results: &[&TrialResult]) -> Self {
        let n = results.len() as u32;
        let successes = results.iter().filter(|r| r.success).count() as u32;
        let (lo, hi) = wilson(successes, n);
        let times: Vec<f64> = results.iter().filter_map(|r| r.catch_time_s).collect();
        Self {
            trials: n,
            successes,
            success_rate: if n == 0 {
                0.0
            } else {
                f64::from(successes) / f64::from(n)
            },
            ci95_low: lo,
            ci95_high: hi,
            caught: results.iter().filter(|r| r.caught).count() as u32,
            fell: results.iter().filter(|r| r.fell).count() as u32,
            timeouts: results.iter().filter(|r| r.timed_out).count() as u32,
            mean_time_to_catch_s: (!times.is_empty())
                .then(|| times.iter().sum::<f64>() / times.len() as f64),
            mean_min_distance_m: results
                .iter()
                .map(|r| r.min_distance_m)
                .filter(|d| d.is_finite())
                .sum::<f64>()
                / n.max(1) as f64,
        }
    }
}

/// One trial as reported.
#[derive(Debug, Clone, Serialize)]
pub struct TrialRecord {
    /// Its layout (height, distance, bearing, heading, seed).
    pub layout: TrialLayout,
    /// Its outcome.
    pub result: TrialResult,
}

/// Everything `doggy-rt eval` reports (`eval.json`).
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// The policy spec.
    pub policy: String,
    /// `camera` or `truth`.
    pub perception: String,
    /// MuJoCo contact profile the trials ran in (`fast` or `accurate`), with the step when
    /// the configuration sets one.
    pub physics: String,
    /// Run seed.
    pub seed: u64,
    /// Parallel jobs.
    pub jobs: usize,
    /// Summary per height, keyed by the height as given (`"0.5"`).
    pub heights: BTreeMap<String, HeightSummary>,
    /// Trials per second of wall time.
    pub episodes_per_s: f64,
    /// Simulated seconds per wall second, all jobs together.
    pub sim_speed: f64,
    /// Wall time of the whole evaluation, s.
    pub wall_s: f64,
    /// Share of the trials' wall time (all jobs together, set-up included) spent inside
    /// MuJoCo's step functions: the physics of the very trajectories the trials simulated.
    /// `1 / physics_share` is the full stack's cost over its own physics floor.
    #[serde(default)]
    pub physics_share: f64,
    /// CPU time of the process during the trials (user + system, all jobs), s. For the same
    /// trials it stays the same whatever `--jobs` is when parallel jobs add no work: what a
    /// shared machine's noise does not blur as much as `episodes_per_s`.
    pub cpu_s: f64,
    /// Every trial.
    pub trials: Vec<TrialRecord>,
}

/// A height as a key: the shortest decimal that reads back as the same number.
pub fn height_key(h: f64) -> String {
    format!("{h}")
}

impl EvalReport {
    /// The printed table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "doggy-rt eval: {} ({} perception, {} physics), seed {}, {} jobs, {:.1} s wall, {:.2} trials/s, {:.0} % of the trials' time in physics ({:.2}× the physics floor)\n",
            self.policy,
            self.perception,
            self.physics,
            self.seed,
            self.jobs,
            self.wall_s,
            self.episodes_per_s,
            self.physics_share * 100.0,
            1.0 / self.physics_share.max(1e-9)
        );
        let _ = writeln!(
            s,
            "{:>8} {:>7} {:>9} {:>7} {:>17} {:>7} {:>5} {:>9} {:>14}",
            "height",
            "trials",
            "successes",
            "rate",
            "95% CI (Wilson)",
            "caught",
            "fell",
            "timeouts",
            "t catch (mean)"
        );
        for (h, r) in &self.heights {
            let t = r
                .mean_time_to_catch_s
                .map_or("-".to_string(), |t| format!("{t:.2} s"));
            let _ = writeln!(
                s,
                "{:>6} m {:>7} {:>9} {:>7.3} {:>8.3} – {:<6.3} {:>7} {:>5} {:>9} {:>14}",
                h,
                r.trials,
                r.successes,
                r.success_rate,
                r.ci95_low,
                r.ci95_high,
                r.caught,
                r.fell,
                r.timeouts,
                t
            );
        }
        s
    }

    /// `eval.html`: a bar chart of the success rates with their intervals beside the paper's
    /// Table I rows, then the table and every trial.
    pub fn html(&self) -> String {
        let mut page = format!(
            "<!doctype html><html><head><meta charset=\"utf-8\"><title>doggy-rt eval: {p}</title>\
             <style>body{{font-family:sans-serif;max-width:1100px}} td,th{{padding:2px 8px;text-align:right}}</style>\
             </head><body><h1>Catch success: {p}</h1><p>{perc} perception, {phys} physics, seed {seed}, {n} trials, \
             {wall:.1} s wall ({eps:.2} trials/s). Bars: success rate with its 95&nbsp;% Wilson interval; \
             grey bars: the paper's Table&nbsp;I (simulation).</p>",
            p = esc(&self.policy),
            perc = esc(&self.perception),
            phys = esc(&self.physics),
            seed = self.seed,
            n = self.trials.len(),
            wall = self.wall_s,
            eps = self.episodes_per_s,
        );
        page.push_str("<div id=\"chart\">");
        page.push_str(&self.chart_svg());
        page.push_str("</div><h2>Per height</h2><pre>");
        page.push_str(&esc(&self.table()));
        page.push_str("</pre><h2>Trials</h2><table><tr><th>height</th><th>distance</th><th>bearing</th><th>success</th><th>caught</th><th>t catch</th><th>attempts</th><th>fell</th><th>min distance</th></tr>");
        for t in &self.trials {
            let r = &t.result;
            let _ = write!(
                page,
                "<tr><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td></tr>",
                t.layout.height_m,
                t.layout.distance_m,
                t.layout.bearing_rad,
                r.success,
                r.caught,
                r.catch_time_s.map_or("-".into(), |v| format!("{v:.2}")),
                r.attempts_at_catch,
                esc(r.fell_cause.as_deref().unwrap_or("-")),
                r.min_distance_m
            );
        }
        page.push_str("</table></body></html>");
        page
    }

    fn chart_svg(&self) -> String {
        let mut svg = String::new();
        let heights: Vec<(f64, &HeightSummary)> = self
            .heights
            .iter()
            .filter_map(|(k, v)| k.parse::<f64>().ok().map(|h| (h, v)))
            .collect();
        let mut xs: Vec<f64> = heights.iter().map(|(h, _)| *h).collect();
        xs.extend(PAPER_HEIGHTS);
        xs.sort_by(f64::total_cmp);
        xs.dedup();
        {
            let root = SVGBackend::with_string(&mut svg, (900, 380)).into_drawing_area();
            let _ = root.fill(&WHITE);
            let n = xs.len() as f64;
            let built = ChartBuilder::on(&root)
                .caption("success rate by ball height", ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(35)
                .y_label_area_size(45)
                .build_cartesian_2d(-0.5..(n - 0.5), 0.0..1.05);
            let Ok(mut c) = built else {
                return String::from("<p>cannot draw the chart</p>");
            };
            let labels = xs.clone();
            let _ = c
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(xs.len())
                .x_label_formatter(&|v| {
                    let i = v.round() as usize;
                    labels
                        .get(i)
                        .filter(|_| (v - v.round()).abs() < 1e-6)
                        .map_or(String::new(), |h| format!("{h} m"))
                })
                .y_desc("success rate")
                .draw();
            let width = 0.18;
            let ours_col = RGBColor(30, 100, 200);
            let greys = [
                RGBColor(90, 90, 90),
                RGBColor(140, 140, 140),
                RGBColor(190, 190, 190),
            ];
            for (i, h) in xs.iter().enumerate() {
                let x0 = i as f64 - 0.4;
                if let Some((_, s)) = heights.iter().find(|(hh, _)| (hh - h).abs() < 1e-9) {
                    let _ = c.draw_series(std::iter::once(Rectangle::new(
                        [(x0, 0.0), (x0 + width, s.success_rate)],
                        ours_col.filled(),
                    )));
                    let xm = x0 + width / 2.0;
                    let _ = c.draw_series(std::iter::once(PathElement::new(
                        vec![(xm, s.ci95_low), (xm, s.ci95_high)],
                        BLACK.stroke_width(2),
                    )));
                }
                if let Some(k) = PAPER_HEIGHTS.iter().position(|p| (p - h).abs() < 1e-9) {
                    for (j, (_, row)) in PAPER_TABLE_I.iter().enumerate() {
                        let xa = x0 + width * (j as f64 + 1.0) + 0.02;
                        let _ = c.draw_series(std::iter::once(Rectangle::new(
                            [(xa, 0.0), (xa + width, row[k])],
                            greys[j].filled(),
                        )));
                    }
                }
            }
            // Legend as labelled swatches.
            let mut legend = vec![(format!("{} (this run)", self.policy), ours_col)];
            for (j, (name, _)) in PAPER_TABLE_I.iter().enumerate() {
                legend.push((name.to_string(), greys[j]));
            }
            for (k, (name, col)) in legend.into_iter().enumerate() {
                let y = 1.02 - 0.06 * k as f64;
                let x = n - 1.45;
                let _ = c.draw_series(std::iter::once(Rectangle::new(
                    [(x, y - 0.035), (x + 0.08, y)],
                    col.filled(),
                )));
                let _ = c.draw_series(std::iter::once(Text::new(
                    name,
                    (x + 0.1, y),
                    ("sans-serif", 13),
                )));
            }
            let _ = root.present();
        }
        svg
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values() {
        // 0 of 20: [0, 0.161]; 20 of 20: [0.839, 1]; 50 of 100: [0.404, 0.596].
        let (lo, hi) = wilson(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-3, "{hi}");
        let (lo, hi) = wilson(20, 20);
        assert!((lo - 0.8389).abs() < 1e-3 && hi == 1.0);
        let (lo, hi) = wilson(50, 100);
        assert!((lo - 0.4038).abs() < 1e-3 && (hi - 0.5962).abs() < 1e-3);
    }

    #[test]
    fn summaries_count_what_happened() {
        let ok = TrialResult {
            success: true,
            caught: true,
            catch_time_s: Some(2.0),
            min_distance_m: 0.01,
            ..TrialResult::default()
        };
        let fell = TrialResult {
            caught: true,
            fell: true,
            catch_time_s: Some(4.0),
            min_distance_m: 0.02,
            ..TrialResult::default()
        };
        let timeout = TrialResult {
            timed_out: true,
            min_distance_m: 0.3,
            ..TrialResult::default()
        };
        let s = HeightSummary::of(&[&ok, &fell, &timeout]);
        assert_eq!(
            (s.trials, s.successes, s.caught, s.fell, s.timeouts),
            (3, 1, 2, 1, 1)
        );
        assert!((s.success_rate - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.mean_time_to_catch_s, Some(3.0));
        let report = EvalReport {
            policy: "p".into(),
            perception: "truth".into(),
            physics: "accurate".into(),
            seed: 1,
            jobs: 2,
            heights: BTreeMap::from([(height_key(0.5), s)]),
            episodes_per_s: 1.0,
            sim_speed: 10.0,
            wall_s: 3.0,
            physics_share: 0.8,
            cpu_s: 5.5,
            trials: Vec::new(),
        };
        let json: serde_json::Value = serde_json::to_value(&report).expect("json");
        assert_eq!(json["heights"]["0.5"]["successes"], 1);
        assert_eq!(json["heights"]["0.5"]["timeouts"], 1);
        assert!(report.table().contains("0.5 m"));
        let html = report.html();
        assert!(html.contains("<svg") && html.contains("GRU (paper)"));
    }
}
