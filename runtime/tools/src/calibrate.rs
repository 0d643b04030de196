//! `doggy-rt calibrate-camera`: the camera's pose in the mouth frame from the ball held at
//! known mouth-frame points (docs/perception.md, "Camera→gripper transform").
//!
//! A points file lists the points (`[[point]] mouth_m = [x, y, z]`); where the ball was seen
//! at each comes from one of:
//! - a recording (`--recording RUN.mcap`): the detected `/target` positions inside each
//!   point's window (`from_s`, `to_s`: seconds after the recording's first target);
//! - a running instance (`--instance NAME`): for each point, the operator places the ball,
//!   presses Enter, and the detected targets of the next `--window` seconds are averaged;
//! - the file itself (`camera_m = [x, y, z]` on a point, measured already).
//!
//! Targets are in the mouth frame through the *configured* camera pose; reading them back
//! through that same pose gives what the camera saw, which is what the solve needs — so the
//! configuration must be the one the recording (or the instance) ran with.

use std::io::BufRead;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use doggy_contract::Target;
use doggy_perception::calibrate::{solve, Calibration, Correspondence};
use doggy_perception::geometry::Transform;
use serde::Deserialize;

/// One known point of the points file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct KnownPoint {
    /// Where the ball's centre was, mouth frame (x forward, y left, z up), m.
    pub mouth_m: [f64; 3],
    /// Recording window start, s after the recording's first target.
    pub from_s: Option<f64>,
    /// Recording window end, s.
    pub to_s: Option<f64>,
    /// The ball's centre in the camera optical frame, if measured already, m.
    pub camera_m: Option<[f64; 3]>,
}

/// A points file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PointsFile {
    /// The points, in order.
    pub point: Vec<KnownPoint>,
}

impl PointsFile {
    /// Read and check a points file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read points file {}", path.display()))?;
        let file: PointsFile = toml::from_str(&text)
            .with_context(|| format!("{} is not a points file", path.display()))?;
        for (i, p) in file.point.iter().enumerate() {
            if !p.mouth_m.iter().all(|x| x.is_finite()) {
                bail!("{}: point {}: mouth_m is not finite", path.display(), i + 1);
            }
            if let (Some(a), Some(b)) = (p.from_s, p.to_s) {
                if !(a.is_finite() && b.is_finite() && a >= 0.0 && b > a) {
                    bail!(
                        "{}: point {}: the window must be 0 ≤ from_s < to_s, got {a} … {b}",
                        path.display(),
                        i + 1
                    );
                }
            }
        }
        Ok(file)
    }
}

impl KnownPoint {
    /// The correspondence of a point whose camera-frame position the file gives.
    fn measured(&self) -> Option<Correspondence> {
        self.camera_m.map(|c| Correspondence {
            camera_m: c,
            mouth_m: self.mouth_m,
        })
    }
}

fn mean(positions: &[[f64; 3]]) -> Option<[f64; 3]> {
    if positions.is_empty() {
        return None;
    }
    let n = positions.len() as f64;
    Some([0, 1, 2].map(|i| positions.iter().map(|p| p[i]).sum::<f64>() / n))
}

fn detected_position(t: &Target) -> Option<[f64; 3]> {
    (t.detected == 1).then(|| t.position.map(f64::from))
}

/// The correspondences of a file whose every point has `camera_m`.
pub fn from_file(points: &PointsFile) -> Result<Vec<Correspondence>> {
    points
        .point
        .iter()
        .enumerate()
        .map(|(i, p)| match p.measured() {
            Some(c) => Ok(c),
            None => bail!(
                "point {} has no camera_m: give --recording or --instance to see the ball there",
                i + 1
            ),
        })
        .collect()
}

/// The correspondences of `points` from a recording's `/target` messages, read back through
/// the configured camera pose `configured` (camera → mouth).
pub fn from_recording(
    points: &PointsFile,
    recording: &Path,
    configured: &Transform,
) -> Result<Vec<Correspondence>> {
    let targets: Vec<Target> = doggy_record::read::Recording::open(recording)
        .and_then(|r| r.messages("/target"))
        .with_context(|| format!("cannot read /target from {}", recording.display()))?;
    let Some(t0) = targets
        .iter()
        .map(|t| t.capture_ns)
        .filter(|&t| t > 0)
        .min()
    else {
        bail!("{} holds no /target messages", recording.display());
    };
    let back = configured.inverse();
    points
        .point
        .iter()
        .enumerate()
        .map(|(i, p)| {
            if let Some(c) = p.measured() {
                return Ok(c);
            }
            let (Some(from), Some(to)) = (p.from_s, p.to_s) else {
                bail!(
                    "point {}: give from_s and to_s (its window in the recording) or camera_m",
                    i + 1
                );
            };
            let seen: Vec<[f64; 3]> = targets
                .iter()
                .filter(|t| {
                    let s = t.capture_ns.saturating_sub(t0) as f64 * 1e-9;
                    s >= from && s <= to
                })
                .filter_map(detected_position)
                .collect();
            let Some(m) = mean(&seen) else {
                bail!(
                    "point {} ({:?}): no detected target between {from} s and {to} s of {}",
                    i + 1,
                    p.mouth_m,
                    recording.display()
                );
            };
            Ok(Correspondence {
                camera_m: back.apply(m),
                mouth_m: p.mouth_m,
            })
        })
        .collect()
}

/// The correspondences of `points` from a running instance: for each point without
/// `camera_m`, prompt on standard error, wait for a line on `input`, then average the
/// detected targets of the next `window`.
pub fn from_instance(
    points: &PointsFile,
    instance: &str,
    configured: &Transform,
    window: Duration,
    input: &mut dyn BufRead,
) -> Result<Vec<Correspondence>> {
    let bus = doggy_bus::Bus::open(instance)?;
    let mut targets = bus.subscriber::<Target>()?;
    let mut latest = Target::default();
    crate::attach::wait_for(instance, None, || Ok(targets.latest_into(&mut latest)?))
        .map_err(|_| anyhow::anyhow!("no Target on instance `{instance}` within {} s: is `doggy-rt start --instance {instance}` running with perception?", crate::attach::ATTACH_TIMEOUT.as_secs()))?;
    let back = configured.inverse();
    let mut out = Vec::new();
    for (i, p) in points.point.iter().enumerate() {
        if let Some(c) = p.measured() {
            out.push(c);
            continue;
        }
        eprint!(
            "point {}/{}: place the ball at {:?} m (mouth frame), then press Enter ",
            i + 1,
            points.point.len(),
            p.mouth_m
        );
        let mut line = String::new();
        if input.read_line(&mut line)? == 0 {
            bail!("standard input closed before point {}", i + 1);
        }
        // Only what is seen after the operator said the ball is in place.
        while targets.latest_into(&mut latest)? {}
        let t0 = Instant::now();
        let mut seen = Vec::new();
        while t0.elapsed() < window {
            while targets.latest_into(&mut latest)? {
                seen.extend(detected_position(&latest));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let Some(m) = mean(&seen) else {
            bail!(
                "point {} ({:?}): the ball was not detected for {:.1} s",
                i + 1,
                p.mouth_m,
                window.as_secs_f64()
            );
        };
        eprintln!("seen {} times", seen.len());
        out.push(Correspondence {
            camera_m: back.apply(m),
            mouth_m: p.mouth_m,
        });
    }
    Ok(out)
}

/// Solve and describe: each point's residual, the RMS, and the config block.
pub fn report(points: &[Correspondence]) -> Result<(Calibration, String)> {
    let fit = solve(points)?;
    let mut text = String::new();
    for (i, (p, r)) in points.iter().zip(&fit.residuals_m).enumerate() {
        text += &format!(
            "point {:>2} at [{:.3}, {:.3}, {:.3}] m: residual {:.1} mm\n",
            i + 1,
            p.mouth_m[0],
            p.mouth_m[1],
            p.mouth_m[2],
            r * 1e3
        );
    }
    text += &format!(
        "RMS residual {:.1} mm over {} points\n\n",
        fit.rms_m * 1e3,
        points.len()
    );
    text += &fit.config_block();
    Ok((fit, text))
}
