//! The robot section of `report.html`: where the robot went and how it behaved, drawn from
//! `robot_series.json` the way the latency plots are drawn (inline SVG, `plotters`): base path
//! (x–y), base height, tilt, commanded vs measured velocity, mouth–ball distance with the
//! catches marked, and the detection and safety-mode timelines.

use std::fmt::Write as _;

use plotters::prelude::*;

use crate::Saved;
use doggy_monitor::track::RobotSeries;

const W: u32 = 640;
const H: u32 = 300;
/// The colour the page's script counts as a data line (see `html`).
const DATA: RGBColor = RGBColor(200, 60, 40);
const COMMAND: RGBColor = RGBColor(40, 90, 200);
const OTHER: RGBColor = RGBColor(60, 150, 60);

/// One line of a plot.
struct Line<'a> {
    label: &'a str,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

fn pairs(x: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    x.iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (*a, *b))
        .collect()
}

fn steps(t: &[f64], v: &[u8]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * t.len());
    for (i, (&x, &y)) in t.iter().zip(v).enumerate() {
        if i > 0 {
            out.push((x, v[i - 1] as f64));
        }
        out.push((x, y as f64));
    }
    out
}

fn bounds(lines: &[Line<'_>], pad: f64) -> Option<((f64, f64), (f64, f64))> {
    let pts = || lines.iter().flat_map(|l| l.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts() {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    if x0 > x1 {
        return None;
    }
    let (dx, dy) = ((x1 - x0).max(1e-6), (y1 - y0).max(1e-3));
    Some((
        (x0 - pad * dx, x1 + pad * dx),
        (y0 - 0.08 * dy, y1 + 0.08 * dy),
    ))
}

fn draw(
    out: &mut String,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Line<'_>],
    marks: &[f64],
    square: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let Some(((x0, x1), (mut y0, mut y1))) = bounds(lines, 0.0) else {
        return Ok(());
    };
    let (mut x0, mut x1) = (x0, x1);
    if square {
        // Equal scale on both axes: a path keeps its shape.
        let span = (x1 - x0).max(y1 - y0).max(0.2) * 1.1;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let aspect = W as f64 / H as f64;
        (x0, x1) = (cx - span * aspect / 2.0, cx + span * aspect / 2.0);
        (y0, y1) = (cy - span / 2.0, cy + span / 2.0);
    }
    let root = SVGBackend::with_string(out, (W, H)).into_drawing_area();
    let mut chart = crate::chart::chart_frame(&root, title, x_desc, y_desc, x0..x1, y0..y1)?;
    for t in marks {
        chart.draw_series(LineSeries::new(
            vec![(*t, y0), (*t, y1)],
            RGBColor(150, 150, 150).stroke_width(1),
        ))?;
    }
    for l in lines {
        let color = l.color;
        chart
            .draw_series(LineSeries::new(l.points.iter().copied(), color))?
            .label(l.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    if lines.len() > 1 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 11))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn svg(
    title: &str,
    x_desc: &str,
    y_desc: &str,
    lines: &[Line<'_>],
    marks: &[f64],
    square: bool,
) -> String {
    let mut s = String::new();
    if let Err(e) = draw(&mut s, title, x_desc, y_desc, lines, marks, square) {
        return format!("<p>cannot draw {title}: {e}</p>");
    }
    s
}

fn plot(page: &mut String, id: &str, svg: &str) {
    let _ = writeln!(
        page,
        "<div class=\"plot\" id=\"{id}\" data-kind=\"series\">{svg}</div>"
    );
}

/// Append the robot section to `page` (nothing when the run has no robot series).
pub fn section(page: &mut String, saved: &Saved) {
    let s: &RobotSeries = &saved.robot_series;
    page.push_str("<h2>Robot</h2>\n");
    if s.len() < 2 {
        page.push_str(
            "<p>No robot series in this run (ground truth comes from the simulator).</p>\n",
        );
        return;
    }
    let r = &saved.report.robot;
    if let Some(line) = doggy_monitor::track::summary_line(&r.track) {
        let _ = writeln!(
            page,
            "<p>{}</p>",
            line.replace('&', "&amp;").replace('<', "&lt;")
        );
    }
    let catches: Vec<f64> = r.track.catches.iter().map(|c| c.time_s).collect();
    let t = &s.t_s;
    plot(
        page,
        "robot-path",
        &svg(
            "base path (top view)",
            "x (m)",
            "y (m)",
            &[Line {
                label: "base",
                color: DATA,
                points: pairs(&s.x, &s.y),
            }],
            &[],
            true,
        ),
    );
    plot(
        page,
        "robot-height",
        &svg(
            "base height",
            "s",
            "m",
            &[Line {
                label: "height",
                color: DATA,
                points: pairs(t, &s.z),
            }],
            &[],
            false,
        ),
    );
    plot(
        page,
        "robot-tilt",
        &svg(
            "tilt from vertical",
            "s",
            "degrees",
            &[Line {
                label: "tilt",
                color: DATA,
                points: pairs(t, &s.tilt_deg),
            }],
            &[],
            false,
        ),
    );
    for (id, title, unit, measured, command) in [
        (
            "robot-vx",
            "forward velocity vs command (body frame)",
            "m/s",
            &s.vx,
            &s.cmd_vx,
        ),
        (
            "robot-vy",
            "lateral velocity vs command (body frame)",
            "m/s",
            &s.vy,
            &s.cmd_vy,
        ),
        (
            "robot-yaw-rate",
            "yaw rate vs command",
            "rad/s",
            &s.yaw_rate,
            &s.cmd_yaw_rate,
        ),
    ] {
        let mut lines = vec![Line {
            label: "measured",
            color: DATA,
            points: pairs(t, measured),
        }];
        let cmd = pairs(t, command);
        if !cmd.is_empty() {
            lines.push(Line {
                label: "command",
                color: COMMAND,
                points: cmd,
            });
        }
        plot(page, id, &svg(title, "s", unit, &lines, &[], false));
    }
    plot(
        page,
        "robot-mouth-ball",
        &svg(
            "mouth–ball distance (grey: catches)",
            "s",
            "m",
            &[Line {
                label: "distance",
                color: DATA,
                points: pairs(t, &s.mouth_ball_m),
            }],
            &catches,
            false,
        ),
    );
    plot(
        page,
        "robot-timelines",
        &svg(
            "timelines: detection (1 = ball detected), safety mode (0 following, 1 damping, 2 holding), held",
            "s",
            "state",
            &[
                Line {
                    label: "detected",
                    color: DATA,
                    points: steps(t, &s.detected),
                },
                Line {
                    label: "safety mode",
                    color: COMMAND,
                    points: steps(t, &s.safety_mode),
                },
                Line {
                    label: "ball held",
                    color: OTHER,
                    points: steps(t, &s.caught),
                },
            ],
            &catches,
            false,
        ),
    );
}
