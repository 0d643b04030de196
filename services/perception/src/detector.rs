//! The paper's HSV ball detector, with OpenCV, on a [`CameraFrame`] in place.
//!
//! BGR → HSV, `inRange` (OR of the configured ranges), `findContours`, the biggest contour
//! of at least the minimum size, a filled mask of that contour over its bounding box, and a
//! robust statistic of the valid depths inside it. The colour image is wrapped in a `Mat`
//! header that borrows the frame's bytes (no copy); the working images are allocated once,
//! at full frame size, and every step writes into a view of them sized to the search
//! window, so OpenCV never reallocates them. `findContours` allocates its own output (a few
//! small vectors, bounded by [`PerceptionConfig::max_contours`]); the `opencv` crate also
//! boxes a small C++ header per argument of each call.

use doggy_contract::{CameraFrame, CAMERA_HEIGHT, CAMERA_PIXELS, CAMERA_WIDTH};
use opencv::core::{self, Mat, Point, Rect, Scalar, Vec3b, Vector, CV_8UC1, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;

use crate::config::{DepthStatistic, PerceptionConfig};
use crate::PerceptionError;

/// A rectangle of pixels, image coordinates (x right, y down).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelRect {
    /// Left column.
    pub x: i32,
    /// Top row.
    pub y: i32,
    /// Width, px.
    pub width: i32,
    /// Height, px.
    pub height: i32,
}

impl PixelRect {
    /// The intersection with a `width × height` image, if not empty.
    pub fn clamp_to(&self, width: i32, height: i32) -> Option<Self> {
        let x0 = self.x.max(0);
        let y0 = self.y.max(0);
        let x1 = self.x.saturating_add(self.width).min(width);
        let y1 = self.y.saturating_add(self.height).min(height);
        (x1 > x0 && y1 > y0).then_some(Self {
            x: x0,
            y: y0,
            width: x1 - x0,
            height: y1 - y0,
        })
    }

    /// A square of side `side` centred on `(u, v)`.
    pub fn centred(u: f64, v: f64, side: i32) -> Self {
        let half = f64::from(side) / 2.0;
        Self {
            x: (u - half).round() as i32,
            y: (v - half).round() as i32,
            width: side,
            height: side,
        }
    }

    fn cv(self) -> Rect {
        Rect::new(self.x, self.y, self.width, self.height)
    }
}

/// The ball as one frame shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centroid of the filled contour, px, full-frame coordinates (pixel centres at integers).
    pub centroid: [f64; 2],
    /// Bounding box of the contour, full-frame coordinates.
    pub bbox: PixelRect,
    /// The area searched.
    pub window: PixelRect,
    /// Points on the contour.
    pub contour_points: usize,
    /// Contour area, px².
    pub area_px: f64,
    /// Pixels inside the filled contour.
    pub filled_px: usize,
    /// Of those, pixels with a valid depth.
    pub valid_depth_px: usize,
    /// The depth statistic of the valid depths (the ball's front surface), m; `None` when no
    /// pixel inside the contour has a valid depth.
    pub surface_depth_m: Option<f64>,
    /// The contour touches a side of the window that is not a side of the image (the ball
    /// may extend outside the window).
    pub clipped_by_window: bool,
}

/// Whether the frame's geometry is usable at all (size within the contract's buffers,
/// finite positive depth scale). Intrinsics are checked by [`crate::geometry::Intrinsics`].
pub fn frame_geometry_ok(frame: &CameraFrame) -> bool {
    let h = &frame.header;
    let (w, hh) = (h.width as usize, h.height as usize);
    (8..=CAMERA_WIDTH).contains(&w)
        && (8..=CAMERA_HEIGHT).contains(&hh)
        && w * hh <= CAMERA_PIXELS
        && h.depth_scale.is_finite()
        && h.depth_scale > 0.0
}

/// The HSV detector with its preallocated working images.
pub struct Detector {
    ranges: Vec<(Scalar, Scalar)>,
    min_points: usize,
    min_area: f64,
    max_area: f64,
    max_contours: usize,
    statistic: DepthStatistic,
    min_depth_m: f64,
    max_depth_m: f64,
    hsv: Mat,
    mask: Mat,
    mask2: Mat,
    fill: Mat,
    contours: Vector<Vector<Point>>,
    depths: Vec<u16>,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("ranges", &self.ranges.len())
            .field("min_points", &self.min_points)
            .field("statistic", &self.statistic)
            .finish()
    }
}

impl Detector {
    /// A detector for `config` (validated here), with its working images allocated.
    pub fn new(config: &PerceptionConfig) -> Result<Self, PerceptionError> {
        config.validate()?;
        let ranges = config
            .split_hsv_ranges()
            .iter()
            .map(|[lo, hi]| {
                let s = |c: [u8; 3]| {
                    Scalar::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]), 0.0)
                };
                (s(*lo), s(*hi))
            })
            .collect();
        let (rows, cols) = (CAMERA_HEIGHT as i32, CAMERA_WIDTH as i32);
        let zeros = |typ| Mat::new_rows_cols_with_default(rows, cols, typ, Scalar::all(0.0));
        Ok(Self {
            ranges,
            min_points: config.min_contour_points,
            min_area: config.min_contour_area_px,
            max_area: config.max_contour_area_px,
            max_contours: config.max_contours,
            statistic: config.depth_statistic,
            min_depth_m: config.min_depth_m,
            max_depth_m: config.max_depth_m,
            hsv: zeros(CV_8UC3)?,
            mask: zeros(CV_8UC1)?,
            mask2: zeros(CV_8UC1)?,
            fill: zeros(CV_8UC1)?,
            contours: Vector::with_capacity(max_contours_hint(config.max_contours)),
            depths: Vec::with_capacity(CAMERA_PIXELS),
        })
    }

    /// Finds the ball in `window` of `frame` (the whole frame when `None` or when the window
    /// misses the image). `Ok(None)`: no ball, or an unusable frame.
    pub fn detect(
        &mut self,
        frame: &CameraFrame,
        window: Option<PixelRect>,
    ) -> Result<Option<Blob>, PerceptionError> {
        if !frame_geometry_ok(frame) {
            return Ok(None);
        }
        let (w, h) = (frame.header.width as i32, frame.header.height as i32);
        let full = PixelRect {
            x: 0,
            y: 0,
            width: w,
            height: h,
        };
        let win = window.and_then(|r| r.clamp_to(w, h)).unwrap_or(full);
        let local = Rect::new(0, 0, win.width, win.height);

        // The colour image, borrowed in place from the frame.
        let bgr_len = (w * h * 3) as usize;
        let bgr = Mat::new_rows_cols_with_bytes::<Vec3b>(h, w, &frame.bgr[..bgr_len])?;
        let bgr_win = Mat::roi(&bgr, win.cv())?;

        let (min_points, min_area, max_area, max_contours) = (
            self.min_points,
            self.min_area,
            self.max_area,
            self.max_contours,
        );
        let (statistic, min_depth_m, max_depth_m) =
            (self.statistic, self.min_depth_m, self.max_depth_m);
        let Self {
            ranges,
            hsv,
            mask,
            mask2,
            fill,
            contours,
            depths,
            ..
        } = &mut *self;
        let mut hsv = Mat::roi_mut(hsv, local)?;
        imgproc::cvt_color_def(&bgr_win, &mut hsv, imgproc::COLOR_BGR2HSV)?;
        let mut mask = Mat::roi_mut(mask, local)?;
        let mut first = true;
        for (lo, hi) in ranges.iter() {
            if first {
                core::in_range(&hsv, lo, hi, &mut mask)?;
                first = false;
            } else {
                let mut other = Mat::roi_mut(mask2, local)?;
                core::in_range(&hsv, lo, hi, &mut other)?;
                // OR: copy the second mask's set pixels onto the first.
                other.copy_to_masked(&mut mask, &other)?;
            }
        }
        imgproc::find_contours(
            &mask,
            contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_NONE,
            Point::new(0, 0),
        )?;
        let n = contours.len();
        if n == 0 || n > max_contours {
            return Ok(None);
        }

        // The biggest contour of at least the minimum size.
        let mut best: Option<(usize, f64, usize, Rect)> = None;
        for i in 0..n {
            let c = contours.get(i)?;
            let points = c.len();
            if points < min_points {
                continue;
            }
            let area = imgproc::contour_area(&c, false)?;
            if area < min_area || area > max_area || best.is_some_and(|(_, a, _, _)| a >= area) {
                continue;
            }
            best = Some((i, area, points, imgproc::bounding_rect(&c)?));
        }
        let Some((idx, area, points, bb)) = best else {
            return Ok(None);
        };

        // Fill that contour into a mask over its bounding box.
        let mut fill = Mat::roi_mut(fill, Rect::new(0, 0, bb.width, bb.height))?;
        fill.set_to(&Scalar::all(0.0), &core::no_array())?;
        imgproc::draw_contours(
            &mut fill,
            &*contours,
            idx as i32,
            Scalar::all(255.0),
            imgproc::FILLED,
            imgproc::LINE_8,
            &core::no_array(),
            i32::MAX,
            Point::new(-bb.x, -bb.y),
        )?;
        let m = imgproc::moments(&fill, true)?;
        if m.m00 <= 0.0 {
            return Ok(None);
        }
        let x0 = win.x + bb.x;
        let y0 = win.y + bb.y;
        let centroid = [m.m10 / m.m00 + f64::from(x0), m.m01 / m.m00 + f64::from(y0)];

        // Valid depths inside the filled contour, read in place from the frame.
        let scale = f64::from(frame.header.depth_scale);
        let lo = (min_depth_m / scale).ceil().max(1.0);
        let hi = (max_depth_m / scale).floor().min(f64::from(u16::MAX));
        let (lo, hi) = (lo as u16, hi as u16);
        depths.clear();
        let mut filled = 0usize;
        for r in 0..bb.height {
            let mrow = fill.at_row::<u8>(r)?;
            let start = ((y0 + r) * w + x0) as usize;
            let drow = &frame.depth[start..start + bb.width as usize];
            for (&mk, &d) in mrow.iter().zip(drow) {
                if mk != 0 {
                    filled += 1;
                    if (lo..=hi).contains(&d) {
                        depths.push(d);
                    }
                }
            }
        }
        let valid = depths.len();
        let surface_depth_m = depth_statistic(depths, statistic).map(|d| f64::from(d) * scale);

        let clipped_by_window = (bb.x == 0 && win.x > 0)
            || (bb.y == 0 && win.y > 0)
            || (bb.x + bb.width >= win.width && win.x + win.width < w)
            || (bb.y + bb.height >= win.height && win.y + win.height < h);
        Ok(Some(Blob {
            centroid,
            bbox: PixelRect {
                x: x0,
                y: y0,
                width: bb.width,
                height: bb.height,
            },
            window: win,
            contour_points: points,
            area_px: area,
            filled_px: filled,
            valid_depth_px: valid,
            surface_depth_m,
            clipped_by_window,
        }))
    }
}

fn max_contours_hint(max: usize) -> usize {
    max.min(1024)
}

/// The statistic of `values` (reordered in place, no allocation); `None` when empty.
///
/// `NearHalfMedian` is the median of the smallest `ceil(n/2)` values, i.e. about the 25th
/// percentile: it stays on the ball as long as fewer than ~75 % of the values come from
/// the (farther) background.
pub fn depth_statistic(values: &mut [u16], statistic: DepthStatistic) -> Option<u16> {
    if values.is_empty() {
        return None;
    }
    let n = values.len();
    let (pool, k) = match statistic {
        DepthStatistic::Median => (n, (n - 1) / 2),
        DepthStatistic::NearHalfMedian => {
            let half = n.div_ceil(2);
            if half < n {
                values.select_nth_unstable(half - 1);
            }
            (half, (half - 1) / 2)
        }
    };
    let (_, v, _) = values[..pool].select_nth_unstable(k);
    Some(*v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_on_small_sets() {
        assert_eq!(depth_statistic(&mut [], DepthStatistic::Median), None);
        assert_eq!(
            depth_statistic(&mut [7], DepthStatistic::NearHalfMedian),
            Some(7)
        );
        assert_eq!(
            depth_statistic(&mut [5, 1, 4, 2, 3], DepthStatistic::Median),
            Some(3)
        );
        // Nearer half of 1..=5 is 1, 2, 3: its median is 2.
        assert_eq!(
            depth_statistic(&mut [5, 1, 4, 2, 3], DepthStatistic::NearHalfMedian),
            Some(2)
        );
        // Nearer half of 1..=8 is 1..=4: lower median 2.
        let mut v: Vec<u16> = (1..=8).rev().collect();
        assert_eq!(
            depth_statistic(&mut v, DepthStatistic::NearHalfMedian),
            Some(2)
        );
    }

    #[test]
    fn near_half_median_survives_background_leak_that_breaks_the_median() {
        // 40 % ball at ~1000 mm, 60 % background at 2500 mm.
        let mut v: Vec<u16> = (0..400).map(|i| 990 + (i % 20) as u16).collect();
        v.extend(std::iter::repeat_n(2500u16, 600));
        let mut a = v.clone();
        assert_eq!(depth_statistic(&mut a, DepthStatistic::Median), Some(2500));
        let d = depth_statistic(&mut v, DepthStatistic::NearHalfMedian).unwrap();
        assert!((990..1010).contains(&d), "{d}");
    }

    #[test]
    fn rects_clamp() {
        let r = PixelRect::centred(5.0, 5.0, 20);
        assert_eq!(
            r.clamp_to(640, 480),
            Some(PixelRect {
                x: 0,
                y: 0,
                width: 15,
                height: 15
            })
        );
        assert_eq!(PixelRect::centred(-100.0, 5.0, 20).clamp_to(640, 480), None);
        let far = PixelRect {
            x: i32::MAX - 1,
            y: 0,
            width: i32::MAX,
            height: 10,
        };
        assert_eq!(far.clamp_to(640, 480), None);
    }
}
