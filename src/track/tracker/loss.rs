//! The depth half of the loss test: the level of E_D the track has held, against which a frame
//! whose model explains the depth far worse counts as a miss.

use std::collections::VecDeque;

/// How many of the last frames that passed the loss test set the level: a second at 30 fps,
/// long against the single bad frames the run of misses forgives and short against a motion's
/// slow changes of how much of the body the camera sees.
pub const DEPTH_BASELINE_FRAMES: usize = 30;

/// The fewest such frames a level is trusted from.
pub const DEPTH_BASELINE_MIN: usize = 10;

/// Frames in a row E_D must stay above `TrackOptions::depth_drift_ratio` times its level to
/// fail the loss test: a tenth of a second, longer than the single frames a clean track's
/// depth term jumps for (one frame of sensor noise, a limb passing behind another), and
/// with the loss test's run of misses after it, a restart within 6 frames of the rise.
pub const DEPTH_DRIFT_FRAMES: usize = 3;

/// E_D (mm) of the last frames that passed the loss test since the track (re)started, oldest
/// first, and how many frames in a row E_D has stayed raised. Frames that failed the test stay
/// out, so a wrong pose cannot raise the level it is judged by; a restart clears it, so
/// whichever pose the restart keeps sets a new one.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct DepthLevel {
    frames: VecDeque<f32>,
    raised: usize,
}

impl DepthLevel {
    pub fn from_frames(depth_mm: Vec<f32>, raised: usize) -> DepthLevel {
        DepthLevel {
            frames: depth_mm.into(),
            raised,
        }
    }

    pub fn frames(&self) -> Vec<f32> {
        self.frames.iter().copied().collect()
    }

    /// Frames in a row whose E_D exceeded the drift ratio (`judge`).
    pub fn raised(&self) -> usize {
        self.raised
    }

    /// Whether `depth_mm` exceeds `ratio` times the level (the median of the frames kept);
    /// never while fewer than [`DEPTH_BASELINE_MIN`] frames set it, nor with `ratio` 0 (off).
    /// The tests' view of the level; the tracker asks [`DepthLevel::judge`].
    #[cfg(test)]
    pub fn exceeded_by(&self, depth_mm: f32, ratio: f32) -> bool {
        self.level()
            .is_some_and(|level| ratio > 0.0 && depth_mm > ratio * level)
    }

    /// The median of the frames kept, once at least [`DEPTH_BASELINE_MIN`] set it.
    fn level(&self) -> Option<f32> {
        if self.frames.len() < DEPTH_BASELINE_MIN {
            return None;
        }
        let mut level: Vec<f32> = self.frames.iter().copied().collect();
        level.sort_by(f32::total_cmp);
        Some(level[level.len() / 2])
    }

    /// The depth half of the loss test on one frame: a miss when E_D exceeds `loss_ratio`
    /// times the level, or `drift_ratio` times it for the [`DEPTH_DRIFT_FRAMES`]-th frame in a
    /// row (the run is counted here, so call it once a frame).
    pub fn judge(&mut self, depth_mm: f32, loss_ratio: f32, drift_ratio: f32) -> bool {
        let over = |ratio: f32, level: f32| ratio > 0.0 && depth_mm > ratio * level;
        let (far, raised) = self.level().map_or((false, false), |l| {
            (over(loss_ratio, l), over(drift_ratio, l))
        });
        self.raised = if raised { self.raised + 1 } else { 0 };
        far || self.raised >= DEPTH_DRIFT_FRAMES
    }

    /// Adds a frame that passed the loss test (a frame without a depth term, 0, says nothing).
    pub fn record(&mut self, depth_mm: f32) {
        if depth_mm > 0.0 && depth_mm.is_finite() {
            self.frames.push_back(depth_mm);
            while self.frames.len() > DEPTH_BASELINE_FRAMES {
                self.frames.pop_front();
            }
        }
    }

    /// Forgets a rise in progress, keeping the level.
    pub fn forget_rise(&mut self) {
        self.raised = 0;
    }

    pub fn clear(&mut self) {
        self.frames.clear();
        self.raised = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_level_is_trusted_only_from_ten_frames_on() {
        let mut level = DepthLevel::default();
        for _ in 0..DEPTH_BASELINE_MIN - 1 {
            level.record(20.0);
        }
        assert!(!level.exceeded_by(1000.0, 2.0));
        level.record(20.0);
        assert!(level.exceeded_by(40.5, 2.0));
        assert!(!level.exceeded_by(39.5, 2.0));
        assert!(!level.exceeded_by(1000.0, 0.0), "ratio 0 switches it off");
    }

    #[test]
    fn the_level_is_the_median_of_the_last_second() {
        let mut level = DepthLevel::default();
        // A spike among the frames moves the median by nothing.
        for i in 0..20 {
            level.record(if i == 7 { 500.0 } else { 20.0 });
        }
        assert!(level.exceeded_by(41.0, 2.0));
        // Thirty frames at 30 mm push the 20s out entirely.
        for _ in 0..DEPTH_BASELINE_FRAMES {
            level.record(30.0);
        }
        assert_eq!(level.frames().len(), DEPTH_BASELINE_FRAMES);
        assert!(!level.exceeded_by(59.0, 2.0));
        assert!(level.exceeded_by(61.0, 2.0));
        // Frames without a depth term are not recorded.
        level.record(0.0);
        level.record(f32::NAN);
        assert_eq!(level.frames(), vec![30.0; DEPTH_BASELINE_FRAMES]);
        level.clear();
        assert!(!level.exceeded_by(1000.0, 2.0));
    }

    #[test]
    fn a_smaller_rise_fails_only_when_it_holds() {
        let mut level = DepthLevel::default();
        for _ in 0..DEPTH_BASELINE_MIN {
            level.record(20.0);
        }
        // 1.6 times the level: a miss on the third frame in a row, and on each one after.
        let misses: Vec<bool> = (0..5).map(|_| level.judge(32.0, 2.0, 1.5)).collect();
        assert_eq!(misses, [false, false, true, true, true]);
        assert_eq!(level.raised(), 5);
        // A frame back near the level ends the run.
        assert!(!level.judge(21.0, 2.0, 1.5));
        assert!(!level.judge(32.0, 2.0, 1.5));
        assert!(!level.judge(32.0, 2.0, 1.5));
        level.forget_rise();
        assert!(!level.judge(32.0, 2.0, 1.5));
        // Twice the level fails at once; a drift ratio of 0 never counts.
        assert!(level.judge(41.0, 2.0, 1.5));
        let mut off = DepthLevel::from_frames(vec![20.0; DEPTH_BASELINE_MIN], 0);
        assert!((0..10).all(|_| !off.judge(39.0, 2.0, 0.0)));
        assert_eq!(off.raised(), 0);
        off.clear();
        assert_eq!((off.frames().len(), off.raised()), (0, 0));
    }
}
