//! The evaluation stage: how far a tracked joint track lies from the ground truth, by the
//! method's two measures (`docs/eval.md`, `/work/shared/spec/formats.md` "Metrics"):
//!
//! - Δ, the mean Euclidean distance (mm) over every ground-truth frame and every evaluation joint
//!   the truth knows there; where the run reports nothing (a dropped frame, an untracked one, a
//!   joint it left unknown) its last estimate of that joint stands in, so a tracker cannot
//!   improve Δ by skipping what it finds hard, and [`Evaluation::coverage`] says how much of the
//!   truth the run reported itself;
//! - A(t), the fraction of those distances at most t mm, for t = 0..200 mm.
//!
//! [`compare`] is the one entry point (the tracker's run summary calls it too); [`svg`] draws
//! the A(t) curves of several runs on one plot.

pub mod svg;

use crate::body::pose::EVAL_JOINTS;
use crate::io::ground_truth::JointTrack;
use anyhow::{Result, bail};
use serde::Serialize;
use std::cmp::Ordering;

/// The thresholds the method quotes A(t) at (mm).
pub const HEADLINE_THRESHOLDS_MM: [f32; 4] = [50.0, 80.0, 100.0, 150.0];

/// The A(t) curve runs from 0 to this many mm in 1 mm steps (the method's Figures 6.16-6.20).
pub const CURVE_MAX_MM: u32 = 200;

/// Error spread of one joint over the matched frames where both tracks know it. The spread
/// fields are NaN (null in JSON) when `count` is 0: no number is better than a made-up one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointStats {
    /// The joint's name in [`EVAL_JOINTS`].
    pub joint: &'static str,
    /// Distances that went into the numbers (frames where both tracks know the joint).
    pub count: usize,
    pub mean_mm: f64,
    /// Percentiles interpolate linearly between the closest ranks (numpy's default).
    pub median_mm: f64,
    pub p95_mm: f64,
    pub max_mm: f64,
}

/// One run measured against the ground truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Δ: the mean of all distances (mm).
    pub delta_mm: f64,
    /// How many joint distances Δ and A(t) are taken over.
    pub distances: usize,
    /// Frames in both tracks.
    pub frames_matched: usize,
    /// Frames the run has and the truth lacks (not evaluated).
    pub frames_missing_in_truth: usize,
    /// Frames the truth has and the run lacks (not evaluated): a tracker that skips hard frames
    /// shows here rather than in Δ.
    pub frames_missing_in_run: usize,
    /// Joints of matched frames the truth knows but the run does not (scored with the run's
    /// held estimate).
    pub joints_unknown_in_run: usize,
    /// Distances scored with a held estimate: the run's last estimate of that joint before the
    /// frame (its first one for frames before it started), where it reported nothing itself.
    pub held: usize,
    /// The share (0..1) of the truth's joint positions the run reported itself; the rest are
    /// held, or (a joint the run never estimates) left out.
    pub coverage: f64,
    /// Joint positions of the truth that nothing in the run can stand in for (the run never
    /// estimates that joint): left out of Δ, and counted against the coverage.
    pub unscored: usize,
    /// Joints of matched frames the run knows but the truth does not (skipped).
    pub joints_unknown_in_truth: usize,
    /// Per joint, in [`EVAL_JOINTS`] order.
    pub per_joint: [JointStats; 13],
    /// (t mm, A(t) as a fraction 0..1) for t = 0..=[`CURVE_MAX_MM`] in 1 mm steps.
    pub curve: Vec<(f32, f64)>,
    /// Every distance (mm), ascending, so [`Evaluation::accuracy_at`] answers any threshold.
    #[serde(skip)]
    sorted_mm: Vec<f64>,
    /// Per truth frame, in order, the mean of its scored distances (mm; NaN where none was).
    #[serde(skip)]
    per_frame_mm: Vec<f64>,
}

impl Evaluation {
    /// A(t): the fraction (0..1) of distances at most `t_mm`. 0 for a negative or NaN `t_mm`.
    pub fn accuracy_at(&self, t_mm: f64) -> f64 {
        if self.sorted_mm.is_empty() || t_mm.is_nan() {
            return 0.0;
        }
        let within = self.sorted_mm.partition_point(|&d| d <= t_mm);
        within as f64 / self.sorted_mm.len() as f64
    }

    /// A(t) at [`HEADLINE_THRESHOLDS_MM`], as (t mm, fraction).
    pub fn headline(&self) -> [(f32, f64); 4] {
        HEADLINE_THRESHOLDS_MM.map(|t| (t, self.accuracy_at(f64::from(t))))
    }

    /// Every distance (mm), ascending.
    pub fn distances_mm(&self) -> &[f64] {
        &self.sorted_mm
    }

    /// Per truth frame, in order, the mean joint error (mm) as Δ scores it (held estimates
    /// included; NaN for a frame with no joint scored): a run's error over time.
    pub fn per_frame_mm(&self) -> &[f64] {
        &self.per_frame_mm
    }

    /// One line for a run summary: Δ and A(t) at the headline thresholds, e.g.
    /// `Δ = 42.3 mm (coverage 100.0 %), A(50) = 61.2 %, A(80) = 85.0 %, A(100) = 92.1 %, A(150) = 99.0 %`.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "Δ = {:.1} mm (coverage {:.1} %)",
            self.delta_mm,
            100.0 * self.coverage
        );
        for (t, a) in self.headline() {
            s.push_str(&format!(", A({t}) = {:.1} %", 100.0 * a));
        }
        s
    }
}

/// Measures `run` against `truth` over every frame of the truth. Frames pair by frame number;
/// where the run lacks the frame or the joint, its last estimate of that joint before the frame
/// stands in (its first one, for frames before the run starts). Fails when no frame matches
/// (the run is of another sequence) or no joint can be scored, since Δ and A(t) would then be
/// undefined.
pub fn compare(run: &JointTrack, truth: &JointTrack) -> Result<Evaluation> {
    let frames_matched = truth
        .frames
        .iter()
        .filter(|(f, _)| run.get(*f).is_some())
        .count();
    let frames_missing_in_truth = run
        .frames
        .iter()
        .filter(|(f, _)| truth.get(*f).is_none())
        .count();
    let Scored {
        mut per_joint_mm,
        per_frame_mm,
        joints_unknown_in_run,
        joints_unknown_in_truth,
        held,
        reported,
        unscored,
    } = score_frames(run, truth);
    let frames_missing_in_run = truth.frames.len() - frames_matched;
    if frames_matched == 0 {
        crate::bail_input!(
            "no frame matches: the run has {}, the truth {}",
            frame_span(run),
            frame_span(truth)
        );
    }
    let truth_positions = reported + held + unscored;
    let coverage = if truth_positions > 0 {
        reported as f64 / truth_positions as f64
    } else {
        0.0
    };
    let mut sorted_mm: Vec<f64> = per_joint_mm.iter().flatten().copied().collect();
    if sorted_mm.is_empty() {
        bail!("no joint of the truth's is estimated anywhere in the run");
    }
    sorted_mm.sort_by(|a, b| a.partial_cmp(b).unwrap_or(Ordering::Equal));
    let delta_mm = sorted_mm.iter().sum::<f64>() / sorted_mm.len() as f64;
    let per_joint = std::array::from_fn(|j| joint_stats(EVAL_JOINTS[j], &mut per_joint_mm[j]));
    let mut evaluation = Evaluation {
        delta_mm,
        distances: sorted_mm.len(),
        frames_matched,
        frames_missing_in_truth,
        frames_missing_in_run,
        joints_unknown_in_run,
        joints_unknown_in_truth,
        held,
        coverage,
        unscored,
        per_joint,
        curve: Vec::new(),
        sorted_mm,
        per_frame_mm,
    };
    evaluation.curve = (0..=CURVE_MAX_MM)
        .map(|t| (t as f32, evaluation.accuracy_at(f64::from(t))))
        .collect();
    Ok(evaluation)
}

/// The distances of the run's joints (its own or held) to the truth's, per evaluation joint,
/// and the counts of how each truth joint was scored.
struct Scored {
    per_joint_mm: [Vec<f64>; 13],
    /// Per truth frame, the mean of its distances.
    per_frame_mm: Vec<f64>,
    joints_unknown_in_run: usize,
    joints_unknown_in_truth: usize,
    /// Truth joints scored with the run's last estimate.
    held: usize,
    /// Truth joints scored with the run's own estimate of that frame.
    reported: usize,
    /// Truth joints the run never estimates.
    unscored: usize,
}

/// Scores every truth frame in order, holding the run's last estimate where it lacks one.
fn score_frames(run: &JointTrack, truth: &JointTrack) -> Scored {
    let mut s = Scored {
        per_joint_mm: Default::default(),
        per_frame_mm: Vec::with_capacity(truth.frames.len()),
        joints_unknown_in_run: 0,
        joints_unknown_in_truth: 0,
        held: 0,
        reported: 0,
        unscored: 0,
    };
    // Per joint, the run's latest estimate at or before the truth frame being scored; before
    // the run's first estimate of a joint, that first one.
    let mut last: [Option<[f32; 3]>; 13] = std::array::from_fn(|j| {
        run.frames
            .iter()
            .find_map(|(_, e)| e[j].map(|p| [p[0], p[1], p[2]]))
    });
    let mut next = 0;
    for (frame, expected) in &truth.frames {
        while let Some((f, e)) = run.frames.get(next)
            && f <= frame
        {
            for (l, p) in last.iter_mut().zip(e) {
                if let Some(p) = p {
                    *l = Some([p[0], p[1], p[2]]);
                }
            }
            next += 1;
        }
        let estimate = run.get(*frame);
        let (mut frame_sum, mut frame_n) = (0.0, 0usize);
        for (j, (t, out)) in expected.iter().zip(&mut s.per_joint_mm).enumerate() {
            let own = estimate.and_then(|e| e[j]);
            if own.is_some() && t.is_none() {
                s.joints_unknown_in_truth += 1;
            }
            let Some(t) = t else { continue };
            let e = match own {
                Some(p) => {
                    s.reported += 1;
                    [p[0], p[1], p[2]]
                }
                None => {
                    if estimate.is_some() {
                        s.joints_unknown_in_run += 1;
                    }
                    let Some(p) = last[j] else {
                        s.unscored += 1;
                        continue;
                    };
                    s.held += 1;
                    p
                }
            };
            // f64 so an exactly representable offset gives an exact distance.
            let d = (0..3)
                .map(|a| f64::from(e[a]) - f64::from(t[a]))
                .map(|c| c * c)
                .sum::<f64>()
                .sqrt();
            out.push(d);
            frame_sum += d;
            frame_n += 1;
        }
        s.per_frame_mm.push(if frame_n > 0 {
            frame_sum / frame_n as f64
        } else {
            f64::NAN
        });
    }
    s
}

/// "frames A..B (N)" or "no frames", for the no-overlap error.
fn frame_span(track: &JointTrack) -> String {
    match (track.frames.first(), track.frames.last()) {
        (Some((a, _)), Some((b, _))) => format!("frames {a}..{b} ({})", track.frames.len()),
        _ => String::from("no frames"),
    }
}

fn joint_stats(joint: &'static str, mm: &mut [f64]) -> JointStats {
    mm.sort_by(|a, b| a.partial_cmp(b).unwrap_or(Ordering::Equal));
    let mean_mm = if mm.is_empty() {
        f64::NAN
    } else {
        mm.iter().sum::<f64>() / mm.len() as f64
    };
    JointStats {
        joint,
        count: mm.len(),
        mean_mm,
        median_mm: percentile(mm, 0.5),
        p95_mm: percentile(mm, 0.95),
        max_mm: mm.last().copied().unwrap_or(f64::NAN),
    }
}

/// The `q` quantile (0..1) of ascending `sorted`, interpolating between the closest ranks; NaN
/// when empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    let Some(last) = sorted.len().checked_sub(1) else {
        return f64::NAN;
    };
    let rank = q.clamp(0.0, 1.0) * last as f64;
    let lo = rank.floor() as usize;
    let hi = rank.ceil() as usize;
    match (sorted.get(lo), sorted.get(hi)) {
        (Some(&a), Some(&b)) => a + (b - a) * (rank - lo as f64),
        _ => f64::NAN,
    }
}
