//! Where the robot went: the base path, velocity against the operator's command, catches, and
//! time series of height, tilt, mouth–ball distance, detection and safety mode for the
//! report's plots. Fed by the monitor task from ground truth (simulation), commands, targets
//! and safety status.

use doggy_contract::{Command, GroundTruth};
use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};

/// Seconds between two points of the series (the plots do not need 500 Hz).
pub const SERIES_PERIOD_S: f64 = 0.04;
/// Points kept at most (one hour at 25 Hz); later points are not stored.
pub const SERIES_MAX_POINTS: usize = 90_000;

/// A catch: the ball entered the mouth.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CatchEvent {
    /// Time from the first ground-truth sample, s.
    pub time_s: f64,
    /// Mouth site to ball centre at that instant, m.
    pub mouth_ball_m: f64,
}

/// Velocity tracking against the operator's command (body frame).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Tracking {
    /// Samples compared (series points after settling with a command in force).
    pub samples: u64,
    /// RMSE of forward velocity, m/s.
    pub vx_rmse: f64,
    /// RMSE of lateral velocity, m/s.
    pub vy_rmse: f64,
    /// RMSE of yaw rate, rad/s.
    pub yaw_rate_rmse: f64,
    /// Mean horizontal speed over those samples, m/s.
    pub mean_speed_m_s: f64,
}

/// `report.json` `robot`, the part about where the robot went.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct TrackSummary {
    /// Horizontal path length of the base, m.
    pub distance_m: f64,
    /// Base position at the end, m (world).
    pub final_base_pos: Option<[f64; 3]>,
    /// Base yaw at the end, degrees.
    pub final_yaw_deg: Option<f64>,
    /// Velocity tracking, when a command was received.
    pub tracking: Option<Tracking>,
    /// Every catch, in order.
    pub catches: Vec<CatchEvent>,
}

/// JSON has no NaN: serde_json writes a NaN point (no command yet, no ball) as `null`; read it
/// back as NaN so a saved run re-renders.
fn nan_for_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    let v: Vec<Option<f64>> = serde::Deserialize::deserialize(d)?;
    Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
}

/// Time series for the plots (`robot_series.json`), one point every [`SERIES_PERIOD_S`].
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct RobotSeries {
    /// Time from the first ground-truth sample, s.
    #[serde(deserialize_with = "nan_for_null")]
    pub t_s: Vec<f64>,
    /// Base x, m.
    #[serde(deserialize_with = "nan_for_null")]
    pub x: Vec<f64>,
    /// Base y, m.
    #[serde(deserialize_with = "nan_for_null")]
    pub y: Vec<f64>,
    /// Base height, m.
    #[serde(deserialize_with = "nan_for_null")]
    pub z: Vec<f64>,
    /// Tilt of the body z axis from vertical, degrees.
    #[serde(deserialize_with = "nan_for_null")]
    pub tilt_deg: Vec<f64>,
    /// Body-frame forward velocity, m/s.
    #[serde(deserialize_with = "nan_for_null")]
    pub vx: Vec<f64>,
    /// Body-frame lateral velocity, m/s.
    #[serde(deserialize_with = "nan_for_null")]
    pub vy: Vec<f64>,
    /// Yaw rate, rad/s.
    #[serde(deserialize_with = "nan_for_null")]
    pub yaw_rate: Vec<f64>,
    /// Commanded vx (NaN: no command yet).
    #[serde(deserialize_with = "nan_for_null")]
    pub cmd_vx: Vec<f64>,
    /// Commanded vy.
    #[serde(deserialize_with = "nan_for_null")]
    pub cmd_vy: Vec<f64>,
    /// Commanded yaw rate.
    #[serde(deserialize_with = "nan_for_null")]
    pub cmd_yaw_rate: Vec<f64>,
    /// Mouth site to ball centre, m.
    #[serde(deserialize_with = "nan_for_null")]
    pub mouth_ball_m: Vec<f64>,
    /// 1 when perception's newest target was a detection.
    pub detected: Vec<u8>,
    /// Safety mode (`LowState::damping` codes: 0 following, 1 damping, 2 holding).
    pub safety_mode: Vec<u8>,
    /// 1 while the ball is held.
    pub caught: Vec<u8>,
}

impl RobotSeries {
    /// Points stored.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }
    /// No points.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }
}

/// Accumulates [`TrackSummary`] and [`RobotSeries`].
#[derive(Debug, Default)]
pub struct Tracker {
    settle_s: f64,
    first_ns: Option<u64>,
    last_xy: Option<[f64; 2]>,
    was_caught: bool,
    command: Option<Command>,
    detected: bool,
    safety_mode: u8,
    next_point_s: f64,
    last_point: Option<(f64, f64)>,
    sq: [f64; 3],
    speed_sum: f64,
    samples: u64,
    /// The summary so far.
    pub summary: TrackSummary,
    /// The series so far.
    pub series: RobotSeries,
}

fn yaw_of(q: DQuat) -> f64 {
    let (x, y, z, w) = (q.x, q.y, q.z, q.w);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

impl Tracker {
    /// A tracker that starts comparing velocities `settle_s` after the first sample.
    pub fn new(settle_s: f64) -> Self {
        Self {
            settle_s,
            ..Self::default()
        }
    }

    /// The operator's newest command.
    pub fn command(&mut self, c: &Command) {
        self.command = Some(*c);
    }

    /// Perception's newest target.
    pub fn detection(&mut self, detected: bool) {
        self.detected = detected;
    }

    /// The PD loop's safety mode.
    pub fn safety_mode(&mut self, mode: u8) {
        self.safety_mode = mode;
    }

    /// One ground-truth sample.
    pub fn truth(&mut self, g: &GroundTruth) {
        let first = *self.first_ns.get_or_insert(g.stamp_ns);
        let t = g.stamp_ns.saturating_sub(first) as f64 * 1e-9;
        let pos = DVec3::new(
            g.base_pos[0] as f64,
            g.base_pos[1] as f64,
            g.base_pos[2] as f64,
        );
        let [w, x, y, z] = g.base_quat.map(|v| v as f64);
        let q = DQuat::from_xyzw(x, y, z, w);
        let q = if q.length_squared() > 0.0 {
            q.normalize()
        } else {
            DQuat::IDENTITY
        };
        let yaw = yaw_of(q);
        if let Some([lx, ly]) = self.last_xy {
            self.summary.distance_m += ((pos.x - lx).powi(2) + (pos.y - ly).powi(2)).sqrt();
        }
        self.last_xy = Some([pos.x, pos.y]);
        self.summary.final_base_pos = Some(pos.to_array());
        self.summary.final_yaw_deg = Some(yaw.to_degrees());
        let v3 = |a: [f32; 3]| DVec3::new(a[0] as f64, a[1] as f64, a[2] as f64);
        let mouth_ball = (v3(g.mouth_pos) - v3(g.ball_pos)).length();
        let caught = g.caught != 0;
        if caught && !self.was_caught {
            self.summary.catches.push(CatchEvent {
                time_s: t,
                mouth_ball_m: mouth_ball,
            });
        }
        self.was_caught = caught;
        if t + 1e-9 < self.next_point_s {
            return;
        }
        self.next_point_s = t + SERIES_PERIOD_S;
        let v_body = q.inverse() * v3(g.base_lin_vel_world);
        let yaw_rate = match self.last_point {
            Some((t0, y0)) if t > t0 => wrap(yaw - y0) / (t - t0),
            _ => 0.0,
        };
        self.last_point = Some((t, yaw));
        let tilt = doggy_safety::tilt_deg([q.w, q.x, q.y, q.z].map(|v| v as f32));
        let cmd = self.command;
        if t >= self.settle_s {
            if let Some(c) = cmd {
                let e = [
                    v_body.x - c.vx as f64,
                    v_body.y - c.vy as f64,
                    yaw_rate - c.yaw_rate as f64,
                ];
                for (s, e) in self.sq.iter_mut().zip(e) {
                    *s += e * e;
                }
                self.speed_sum += (v_body.x * v_body.x + v_body.y * v_body.y).sqrt();
                self.samples += 1;
                let n = self.samples as f64;
                self.summary.tracking = Some(Tracking {
                    samples: self.samples,
                    vx_rmse: (self.sq[0] / n).sqrt(),
                    vy_rmse: (self.sq[1] / n).sqrt(),
                    yaw_rate_rmse: (self.sq[2] / n).sqrt(),
                    mean_speed_m_s: self.speed_sum / n,
                });
            }
        }
        let s = &mut self.series;
        if s.len() >= SERIES_MAX_POINTS {
            return;
        }
        let nan = f64::NAN;
        s.t_s.push(t);
        s.x.push(pos.x);
        s.y.push(pos.y);
        s.z.push(pos.z);
        s.tilt_deg.push(tilt);
        s.vx.push(v_body.x);
        s.vy.push(v_body.y);
        s.yaw_rate.push(yaw_rate);
        s.cmd_vx.push(cmd.map_or(nan, |c| c.vx as f64));
        s.cmd_vy.push(cmd.map_or(nan, |c| c.vy as f64));
        s.cmd_yaw_rate.push(cmd.map_or(nan, |c| c.yaw_rate as f64));
        s.mouth_ball_m.push(mouth_ball);
        s.detected.push(self.detected as u8);
        s.safety_mode.push(self.safety_mode);
        s.caught.push(caught as u8);
    }
}

/// One line for the run table: path, final pose, tracking, catches (`None`: no samples).
pub fn summary_line(t: &TrackSummary) -> Option<String> {
    let p = t.final_base_pos?;
    let mut line = format!(
        "robot path: {:.2} m travelled, final base ({:.2}, {:.2}, {:.3}) m, yaw {:.1}°",
        t.distance_m,
        p[0],
        p[1],
        p[2],
        t.final_yaw_deg.unwrap_or(0.0)
    );
    if let Some(tr) = &t.tracking {
        line.push_str(&format!(
            "; tracking RMSE vx {:.3} vy {:.3} m/s, yaw rate {:.3} rad/s, mean speed {:.2} m/s",
            tr.vx_rmse, tr.vy_rmse, tr.yaw_rate_rmse, tr.mean_speed_m_s
        ));
    }
    if !t.catches.is_empty() {
        let first = &t.catches[0];
        line.push_str(&format!(
            "; {} catch(es), first at {:.2} s ({:.3} m mouth–ball)",
            t.catches.len(),
            first.time_s,
            first.mouth_ball_m
        ));
    }
    Some(line)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(t_s: f64, x: f32, yaw: f32, vx_world: f32) -> GroundTruth {
        let mut g = GroundTruth::default();
        g.stamp_ns = (t_s * 1e9) as u64;
        g.base_pos = [x, 0.0, 0.3];
        g.base_quat = [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()];
        g.base_lin_vel_world = [vx_world, 0.0, 0.0];
        g
    }

    #[test]
    fn path_final_pose_and_tracking_against_the_command() {
        let mut t = Tracker::new(1.0);
        let mut c = Command::default();
        c.vx = 0.5;
        c.yaw_rate = 0.1;
        t.command(&c);
        // 3 s walking forward at 0.4 m/s while yawing at 0.1 rad/s, 500 Hz.
        for k in 0..=1500 {
            let s = k as f64 * 0.002;
            t.truth(&truth(s, (0.4 * s) as f32, (0.1 * s) as f32, 0.4));
        }
        let sum = &t.summary;
        assert!((sum.distance_m - 1.2).abs() < 1e-3, "{}", sum.distance_m);
        assert!((sum.final_yaw_deg.unwrap() - 0.3f64.to_degrees()).abs() < 1e-3);
        let tr = sum.tracking.as_ref().unwrap();
        // Body-frame vx: the world velocity is along x, the body yawed by ≤ 0.3 rad.
        assert!((tr.vx_rmse - 0.1).abs() < 0.02, "{tr:?}");
        assert!(tr.yaw_rate_rmse < 1e-3, "{tr:?}");
        assert!((tr.mean_speed_m_s - 0.4).abs() < 1e-3, "{tr:?}");
        assert!(tr.samples >= 49 && tr.samples <= 51, "{tr:?}");
        // 25 points a second.
        assert!((75..=77).contains(&t.series.len()), "{}", t.series.len());
    }

    #[test]
    fn catches_are_events_with_their_distance() {
        let mut t = Tracker::new(0.0);
        let mut g = truth(0.0, 0.0, 0.0, 0.0);
        g.mouth_pos = [0.36, 0.0, 0.3];
        g.ball_pos = [0.37, 0.0, 0.3];
        t.truth(&g);
        g.caught = 1;
        g.stamp_ns = 500_000_000;
        t.truth(&g);
        g.stamp_ns = 600_000_000;
        t.truth(&g);
        assert_eq!(t.summary.catches.len(), 1);
        assert!((t.summary.catches[0].time_s - 0.5).abs() < 1e-9);
        assert!((t.summary.catches[0].mouth_ball_m - 0.01).abs() < 1e-6);
        assert!(t.summary.tracking.is_none(), "no command, no tracking");
    }

    #[test]
    fn a_saved_series_with_nan_points_reads_back() {
        let mut s = RobotSeries::default();
        s.t_s = vec![0.0, 0.04];
        s.cmd_vx = vec![f64::NAN, 0.5];
        let text = serde_json::to_string(&s).expect("serialise");
        assert!(text.contains("null"), "NaN is written as null: {text}");
        let back: RobotSeries = serde_json::from_str(&text).expect("reads back");
        assert!(back.cmd_vx[0].is_nan());
        assert_eq!(back.cmd_vx[1], 0.5);
        assert_eq!(back.t_s, s.t_s);
    }
}
