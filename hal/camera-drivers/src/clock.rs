//! Device time onto the runtime clock.
//!
//! A camera stamps each frame with its own clock (RealSense: the hardware clock, or its
//! "global time" already moved onto the host's wall clock), which neither starts at the
//! runtime's zero nor runs at exactly its rate. What the host knows is when each frame
//! *arrived*: `arrival = capture + delay`, the delay varying from frame to frame (USB
//! transfer, the SDK's queues, alignment) but never below the fastest frame's. So the
//! offset `arrival − device` is smallest for the least-delayed frames, and its running
//! minimum is the mapping — shifted by `min_latency` (that fastest delay, which no stamp
//! can reveal: measure it once, e.g. with an LED in view). To follow the two clocks'
//! drift (tens of ppm: a millisecond a minute), the minimum is let rise slowly between
//! samples, so a drift that raises the offset is followed and one frame's outlier is not.

/// How fast the kept minimum may rise, ns per second of arrival time: 100 ppm, above a
/// crystal's drift.
pub const RELAX_NS_PER_S: u64 = 100_000;

/// An offset this much above the kept one is a jump of the device clock, not a late frame.
const JUMP_NS: i128 = 1_000_000_000;

/// The mapping from one device clock to the runtime clock.
#[derive(Debug, Clone, Default)]
pub struct ClockMap {
    min_latency_ns: u64,
    /// `min(arrival − device)` so far, relaxed, ns.
    offset_ns: Option<i128>,
    last_arrival_ns: u64,
}

impl ClockMap {
    /// A mapping that assumes the least-delayed frame arrived `min_latency_ns` after capture.
    pub fn new(min_latency_ns: u64) -> Self {
        Self {
            min_latency_ns,
            ..Self::default()
        }
    }

    /// The fastest frame's delay this mapping assumes, ns.
    pub fn min_latency_ns(&self) -> u64 {
        self.min_latency_ns
    }

    /// The capture time on the runtime clock of a frame stamped `device_ns` by the camera
    /// and arriving at `arrival_ns` (runtime clock); never after its arrival.
    pub fn capture_ns(&mut self, device_ns: u64, arrival_ns: u64) -> u64 {
        let sample = i128::from(arrival_ns) - i128::from(device_ns);
        let offset = match self.offset_ns {
            None => sample,
            // The device clock jumped back (a reset; an NTP step of a clock the SDK took
            // from the host's wall time): a minimum that rises at 100 ppm would take hours
            // to follow, so start again from this frame.
            Some(kept) if sample > kept + JUMP_NS => sample,
            Some(kept) => {
                let dt = arrival_ns.saturating_sub(self.last_arrival_ns);
                let relaxed = kept + i128::from(dt) * i128::from(RELAX_NS_PER_S) / 1_000_000_000;
                relaxed.min(sample)
            }
        };
        self.offset_ns = Some(offset);
        self.last_arrival_ns = arrival_ns;
        let capture = i128::from(device_ns) + offset - i128::from(self.min_latency_ns);
        capture.clamp(0, i128::from(arrival_ns)) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames every 33.3 ms with a delay of 20–45 ms (a fixed pattern standing in for jitter),
    /// the first ones slow: a mapping that kept the first frame's offset would stay late.
    fn delays() -> impl Iterator<Item = u64> {
        (0..).map(|k: u64| 20_000_000 + ((k + 3) * 7_919_000) % 25_000_000)
    }

    #[test]
    fn capture_times_come_within_the_jitter_of_the_truth_and_settle_on_the_fastest_frame() {
        let mut map = ClockMap::new(0);
        let device0 = 5_000_000_000_000; // the camera's clock started long before ours
        let mut worst_late = 0u64;
        for (k, delay) in delays().take(300).enumerate() {
            let capture = 1_000_000_000 + k as u64 * 33_333_333;
            let got = map.capture_ns(device0 + k as u64 * 33_333_333, capture + delay);
            assert!(got >= capture, "frame {k}: mapped before it was captured");
            if k > 30 {
                worst_late = worst_late.max(got - capture);
            }
        }
        // Once the fastest frame (20 ms) has been seen, every stamp is 20 ms late (plus the
        // slow relaxation), whatever that frame's own delay.
        assert!(
            (20_000_000..21_000_000).contains(&worst_late),
            "{worst_late} ns"
        );
    }

    #[test]
    fn the_known_fastest_delay_is_taken_off() {
        let mut map = ClockMap::new(20_000_000);
        let mut errs = Vec::new();
        for (k, delay) in delays().take(120).enumerate() {
            let capture = k as u64 * 33_333_333 + 1_000_000_000;
            let got = map.capture_ns(k as u64 * 33_333_333, capture + delay);
            errs.push(got.abs_diff(capture));
        }
        assert!(errs[30..].iter().all(|&e| e < 1_000_000), "{errs:?}");
    }

    #[test]
    fn a_device_clock_running_slow_is_followed_not_left_behind() {
        // 50 ppm slow: after 10 minutes it is 30 ms behind; a plain minimum would keep the
        // first offset and stamp frames 30 ms too early by then.
        let mut map = ClockMap::new(0);
        let mut last_err = 0i64;
        for k in 0..18_000u64 {
            let capture = k * 33_333_333;
            let device = capture - capture / 20_000;
            let delay = 20_000_000 + (k * 7_919_000) % 25_000_000;
            let got = map.capture_ns(device, capture + delay) as i64;
            last_err = got - capture as i64 - 20_000_000;
        }
        assert!(last_err.abs() < 2_000_000, "{last_err} ns after 10 min");
    }

    #[test]
    fn a_device_clock_that_jumps_back_is_followed_at_once() {
        let mut map = ClockMap::new(0);
        for k in 0..30u64 {
            map.capture_ns(
                1_000_000_000_000 + k * 33_333_333,
                2_000_000_000 + k * 33_333_333 + 20_000_000,
            );
        }
        // Reset: the device counts from 0 again, one frame later.
        let arrival = 2_000_000_000 + 30 * 33_333_333 + 20_000_000;
        let got = map.capture_ns(0, arrival);
        assert_eq!(got, arrival, "re-seeded on the frame after the jump");
        let next = map.capture_ns(33_333_333, arrival + 33_333_333);
        assert_eq!(next, arrival + 33_333_333);
    }

    #[test]
    fn a_stamp_is_never_after_the_arrival() {
        let mut map = ClockMap::new(0);
        map.capture_ns(1_000, 10_000_000);
        // A device stamp that jumps ahead (a clock reset) cannot put capture after arrival.
        assert!(map.capture_ns(900_000_000, 20_000_000) <= 20_000_000);
    }
}
