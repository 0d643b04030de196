//! `report.html`: one self-contained page (inline SVG drawn with `plotters`' SVG backend, no
//! external files, fonts or scripts from elsewhere).
//!
//! - one latency histogram per task (wakeup latency, execution time), per iceoryx2 hop and
//!   receiver, and per end-to-end part: log-scale latency axis, log-scale counts so the tail
//!   is visible, p50 / p99 / p99.9 / max marked;
//! - a wakeup-latency time series per task (maximum per bucket of ticks, so every spike shows);
//! - the robot: base path, height, tilt, velocity vs command, mouth–ball distance, detection
//!   and safety-mode timelines (`robot_html`);
//! - RSS over the run.
//!
//! Every plot is a `<div class="plot" id="…" data-kind="histogram|series">`; a small inline
//! script counts, once the page has laid out, each plot's histogram bars with an area
//! (`data-bars`) and data lines with a length (`data-lines`), which the headless-Chromium test
//! reads back.
//!
//! ```
//! let mut h = doggy_bus::latency::histogram();
//! for v in [20_000u64, 25_000, 30_000, 900_000] { h.record(v).unwrap(); }
//! let svg = doggy_report::html::histogram_svg("pd wakeup", &h);
//! assert!(svg.starts_with("<svg") && svg.contains("p99.9"));
//! ```

use std::fmt::Write as _;

use hdrhistogram::Histogram;
use plotters::prelude::*;

use anyhow::Context as _;

use crate::Saved;

const W: u32 = 640;
const H: u32 = 300;
/// Points a time series is reduced to (maximum per bucket).
const SERIES_POINTS: usize = 1500;

fn us(ns: u64) -> f64 {
    ns.max(1) as f64 / 1e3
}

/// A latency in µs as a short axis label.
fn fmt_us(v: f64) -> String {
    if v >= 1e6 {
        format!("{:.3} s", v / 1e6)
    } else if v >= 1e3 {
        format!("{} ms", trim(v / 1e3))
    } else {
        format!("{} µs", trim(v))
    }
}

fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// One histogram as an SVG document.
pub fn histogram_svg(title: &str, h: &Histogram<u64>) -> String {
    let mut svg = String::new();
    if let Err(e) = draw_histogram(&mut svg, title, h) {
        return format!("<p>cannot draw {title}: {e}</p>");
    }
    svg
}

fn draw_histogram(
    out: &mut String,
    title: &str,
    h: &Histogram<u64>,
) -> Result<(), Box<dyn std::error::Error>> {
    // Log-spaced bins, 8 per factor of two, from the smallest to the largest sample.
    let mut bins: Vec<(f64, f64, u64)> = Vec::new();
    let mut prev = 0u64;
    for v in h.iter_log(h.min().max(1), 2f64.powf(1.0 / 8.0)) {
        let top = v.value_iterated_to();
        let n = v.count_since_last_iteration();
        if n > 0 {
            let a = us(prev.max(h.min()));
            // At least a visible sliver on the log axis (a histogram of zeros, say).
            bins.push((a, us(top).max(a * 1.12), n));
        }
        prev = top;
    }
    let x_lo = us(h.min()) / 1.5;
    let x_hi = (us(h.max()) * 1.5).max(x_lo * 10.0);
    let y_hi = bins.iter().map(|b| b.2).max().unwrap_or(1) as f64 * 3.0;
    let marks = [
        ("p50", h.value_at_quantile(0.5), &BLUE),
        ("p99", h.value_at_quantile(0.99), &MAGENTA),
        ("p99.9", h.value_at_quantile(0.999), &RED),
        ("max", h.max(), &BLACK),
    ];
    {
        let root = SVGBackend::with_string(out, (W, H)).into_drawing_area();
        root.fill(&WHITE)?;
        let caption = format!(
            "{title} — {} samples; p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1} µs",
            h.len(),
            us(marks[0].1),
            us(marks[1].1),
            us(marks[2].1),
            us(marks[3].1)
        );
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 13))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(48)
            .build_cartesian_2d((x_lo..x_hi).log_scale(), (0.8f64..y_hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("latency (log)")
            .y_desc("samples (log)")
            .x_labels(8)
            .x_label_formatter(&|v| fmt_us(*v))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style(("sans-serif", 11))
            .draw()?;
        chart.draw_series(bins.iter().map(|(a, b, n)| {
            Rectangle::new(
                [(*a, 0.8), (*b, *n as f64)],
                RGBColor(70, 130, 180).filled(),
            )
        }))?;
        for (i, (name, v, color)) in marks.iter().enumerate() {
            let x = us(*v);
            chart.draw_series(LineSeries::new(
                vec![(x, 0.8), (x, y_hi)],
                color.stroke_width(1),
            ))?;
            let y = y_hi / 1.6f64.powi(i as i32 + 1);
            chart.draw_series(std::iter::once(Text::new(
                name.to_string(),
                (x, y),
                ("sans-serif", 11).into_font().color(*color),
            )))?;
        }
        root.present()?;
    }
    Ok(())
}

/// A time series (x, y) as an SVG line plot.
pub fn series_svg(title: &str, x_desc: &str, y_desc: &str, points: &[(f64, f64)]) -> String {
    let mut svg = String::new();
    if let Err(e) = draw_series(&mut svg, title, x_desc, y_desc, points) {
        return format!("<p>cannot draw {title}: {e}</p>");
    }
    svg
}

fn draw_series(
    out: &mut String,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    points: &[(f64, f64)],
) -> Result<(), Box<dyn std::error::Error>> {
    let x_hi = points
        .iter()
        .map(|p| p.0)
        .fold(f64::MIN, f64::max)
        .max(1e-9);
    let x_lo = points
        .iter()
        .map(|p| p.0)
        .fold(f64::MAX, f64::min)
        .min(x_hi - 1e-9);
    let y_hi = points.iter().map(|p| p.1).fold(0.0, f64::max).max(1e-3) * 1.1;
    let y_lo = points.iter().map(|p| p.1).fold(f64::MAX, f64::min).min(0.0);
    let root = SVGBackend::with_string(out, (W, H)).into_drawing_area();
    let mut chart =
        crate::chart::chart_frame(&root, title, x_desc, y_desc, x_lo..x_hi, y_lo..y_hi)?;
    chart.draw_series(LineSeries::new(
        points.iter().copied(),
        RGBColor(200, 60, 40),
    ))?;
    root.present()?;
    Ok(())
}

/// A wakeup series (one value per tick, `period_s` apart) as (time s, largest value) per
/// plotted bucket, so a long run's spikes survive the downsampling.
pub fn bucket_max(series: &[u32], period_s: f64) -> Vec<(f64, f64)> {
    let per = series.len().div_ceil(SERIES_POINTS).max(1);
    series
        .chunks(per)
        .enumerate()
        .map(|(i, c)| {
            let max = c.iter().copied().max().unwrap_or(0);
            ((i * per) as f64 * period_s, max as f64 / 1e3)
        })
        .collect()
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn plot(page: &mut String, id: &str, kind: &str, svg: &str) {
    let _ = writeln!(
        page,
        "<div class=\"plot\" id=\"{}\" data-kind=\"{kind}\">{svg}</div>",
        esc(id)
    );
}

const SCRIPT: &str = r##"<script>
// Count what each plot actually drew once laid out: histogram bars with an area, data lines
// with a length (mesh and axes not counted).
window.addEventListener('load', function () {
  var plots = document.querySelectorAll('div.plot');
  for (var i = 0; i < plots.length; i++) {
    var bars = 0, lines = 0;
    var rects = plots[i].querySelectorAll('svg rect[fill="#4682B4"]');
    for (var j = 0; j < rects.length; j++) {
      var b = rects[j].getBBox();
      if (b.width > 0 && b.height > 0) bars++;
    }
    var polys = plots[i].querySelectorAll('svg polyline[stroke="#C83C28"]');
    for (var k = 0; k < polys.length; k++) {
      var c = polys[k].getBBox();
      if (c.width > 0) lines++;
    }
    plots[i].setAttribute('data-bars', String(bars));
    plots[i].setAttribute('data-lines', String(lines));
  }
  document.body.setAttribute('data-plots', String(plots.length));
});
</script>"##;

/// The whole page.
pub fn render(saved: &Saved) -> String {
    let r = &saved.report;
    let mut page = String::new();
    let _ = writeln!(
        page,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>doggy-rt {} run, {}</title>\n<style>body{{font-family:sans-serif;margin:1.5em;max-width:1340px}} div.plot{{display:inline-block;margin:4px;border:1px solid #ddd}} pre{{background:#f6f6f6;padding:.8em;overflow-x:auto}} h2{{margin-top:1.4em}}</style></head><body>",
        esc(&r.mode),
        esc(&r.backend)
    );
    let _ = writeln!(
        page,
        "<h1>doggy-rt {} run — {} — {:.1} s</h1>\n<pre>{}</pre>",
        esc(&r.mode),
        esc(&r.backend),
        r.duration_s,
        esc(&r.table())
    );
    if r.mode == "lockstep" {
        page.push_str("<p>Lockstep: hop and end-to-end figures are in <b>virtual time</b> (rate quantisation only); wakeup latency is zero by construction; execution times are wall clock.</p>\n");
    }
    let hist = |tag: &str| {
        saved
            .histograms
            .iter()
            .find(|(t, _)| t == tag)
            .map(|(_, h)| h)
            .filter(|h| !h.is_empty())
    };
    page.push_str("<h2>Tasks</h2>\n");
    for (name, t) in &r.tasks {
        let _ = writeln!(page, "<h3>{}</h3>", esc(name));
        for (metric, label) in [
            ("wakeup_latency", "wakeup latency"),
            ("exec_time", "execution time"),
        ] {
            if let Some(h) = hist(&format!("task.{name}.{metric}")) {
                plot(
                    &mut page,
                    &format!("hist-task-{name}-{metric}"),
                    "histogram",
                    &histogram_svg(&format!("{name} {label}"), h),
                );
            }
        }
        if let Some(s) = saved.series.get(name).filter(|s| !s.is_empty()) {
            let period_s = 1.0 / t.nominal_rate_hz.max(1e-9);
            let points = bucket_max(s, period_s);
            let per = s.len().div_ceil(SERIES_POINTS).max(1);
            plot(
                &mut page,
                &format!("series-task-{name}-wakeup"),
                "series",
                &series_svg(
                    &format!(
                        "{name} wakeup latency over the first {} ticks (max per {per})",
                        s.len()
                    ),
                    "s since first release",
                    "µs",
                    &points,
                ),
            );
        }
    }
    page.push_str("<h2>iceoryx2 hops (send → receive, every sample)</h2>\n");
    for (tag, h) in &saved.histograms {
        let Some(rest) = tag.strip_prefix("hop.") else {
            continue;
        };
        if h.is_empty() {
            continue;
        }
        let (topic, receiver) = rest.rsplit_once('.').unwrap_or((rest, "?"));
        plot(
            &mut page,
            &format!("hist-hop-{topic}-{receiver}"),
            "histogram",
            &histogram_svg(&format!("{topic} → {receiver}"), h),
        );
    }
    page.push_str("<h2>End to end: camera capture → torque applied</h2>\n");
    let mut any = false;
    for part in ["total", "processing", "waiting", "capture_to_target"] {
        if let Some(h) = hist(&format!("e2e.{part}")) {
            any = true;
            plot(
                &mut page,
                &format!("hist-e2e-{part}"),
                "histogram",
                &histogram_svg(&format!("end to end: {part}"), h),
            );
        }
    }
    if !any {
        page.push_str(
            "<p>No observation reached the PD loop in this run (the stand policy uses none).</p>\n",
        );
    }
    if let Some(c) = &r.end_to_end_us.camera_latency_ms {
        let _ = writeln!(
            page,
            "<p>Configured modelled camera latency: {:.0}–{:.0} ms (uniform), part of capture_to_target.</p>",
            c.min, c.max
        );
    }
    crate::robot_html::section(&mut page, saved);
    let m = &r.memory;
    if m.series.len() >= 2 {
        page.push_str("<h2>Memory</h2>\n");
        let points: Vec<(f64, f64)> = m
            .series
            .iter()
            .map(|(t, kb)| (*t, *kb as f64 / 1024.0))
            .collect();
        plot(
            &mut page,
            "series-rss",
            "series",
            &series_svg("resident memory", "s", "MiB", &points),
        );
    }
    page.push_str(SCRIPT);
    page.push_str("\n</body></html>\n");
    page
}

/// A report's files: the data is `report`'s, the page is this module's.
impl Saved {
    /// Write report.json, latency.hlog, wakeup_series.json and report.html into `dir`.
    pub fn write(&self, dir: &std::path::Path) -> anyhow::Result<std::path::PathBuf> {
        let path = self.report.write(dir)?;
        crate::write_hdr_log(&dir.join(crate::HDR_LOG), &self.histograms)?;
        let series = dir.join(crate::WAKEUP_SERIES);
        std::fs::write(&series, serde_json::to_string(&self.series)?)
            .with_context(|| format!("cannot write {}", series.display()))?;
        let robot = dir.join(crate::ROBOT_SERIES);
        std::fs::write(&robot, serde_json::to_string(&self.robot_series)?)
            .with_context(|| format!("cannot write {}", robot.display()))?;
        self.write_html(dir)?;
        Ok(path)
    }

    /// (Re-)render `dir/report.html`.
    pub fn write_html(&self, dir: &std::path::Path) -> anyhow::Result<std::path::PathBuf> {
        let html = dir.join(crate::REPORT_HTML);
        std::fs::write(&html, render(self))
            .with_context(|| format!("cannot write {}", html.display()))?;
        Ok(html)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bucket_max_keeps_every_spike() {
        let mut s = vec![10_000u32; 100_000];
        s[54_321] = 2_000_000;
        let p = bucket_max(&s, 0.002);
        assert!(p.len() <= SERIES_POINTS);
        let top = p.iter().map(|p| p.1).fold(0.0, f64::max);
        assert_eq!(top, 2_000.0);
    }

    #[test]
    fn a_histogram_of_zeros_still_draws() {
        let mut h = doggy_bus::latency::histogram();
        h.record_n(0, 100).unwrap();
        let svg = histogram_svg("lockstep wakeup", &h);
        assert!(svg.contains("<rect"), "{svg}");
    }
}
