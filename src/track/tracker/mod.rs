//! The per-frame tracker: observation, PSO over the hybrid objective, loss detection and
//! automatic (re-)initialisation from the detections.

use super::init::{RestBody, RootGuess, face_by_cue, guess_root, side_on_root};
use super::objective::{CpuScorer, DepthScorer, Score, joint_terms};
use super::observation::{
    LIMB_TWINS, Observation, PixelBox, drop_hidden_arm_joints, facing_cue, lift_joints,
    pick_person_index, swap_limb, unswap_limbs,
};
use crate::body::Model;
use crate::body::human::Pose;
use crate::body::pose::PoseVec;
use crate::body::skinning::Blend;
use crate::geom::plane::Plane;
use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;
use crate::io::openpose::{Detections, Person};
use crate::render::EvalJoints;
use anyhow::Result;
use nalgebra::{Point2, Point3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

use super::options::TrackOptions;

mod limbs;
mod loss;
mod solve;
mod start;

use limbs::*;
pub use limbs::{INIT_DEPTH_ALPHA, UNSWAP_MAX_FRAMES, estimate_floor, unseen_limbs};
use loss::DepthLevel;
pub use loss::{DEPTH_BASELINE_FRAMES, DEPTH_BASELINE_MIN, DEPTH_DRIFT_FRAMES};

/// How far [`Tracker::force_wrong_pose`] moves the body sideways: about a shoulder width, so
/// the wrong solution still overlaps the person, as a track gone astray does.
pub const WRONG_POSE_SHIFT_MM: f32 = 400.0;

/// What the tracker made of one frame.
#[derive(Debug, Clone)]
pub struct FrameEstimate {
    pub pose: Pose,
    /// The 13 evaluation joints of `pose` (camera frame, mm).
    pub joints: EvalJoints,
    pub score: Score,
    /// Evaluation joints detected in 2D (after the confidence cut).
    pub detected: usize,
    /// The frame started from the detections (first frame, or after a loss).
    pub initialised: bool,
    /// The solution failed the loss test; the next frame starts from the detections again.
    pub lost: bool,
    pub evaluations: usize,
    /// The detected joints the objective used (depth-camera pixels), for logs.
    pub joints_2d_px: [Option<Point2<f32>>; 13],
    /// The subject's box B (depth-camera pixels).
    pub box_px: PixelBox,
    /// The limb pairs (arms, legs) whose detections were put back to their own sides.
    pub unswapped: [bool; 2],
}

/// The tracker's state between two frames ([`Tracker::carried`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Carried {
    pub floor: Option<Plane>,
    pub floor_tried: bool,
    pub previous: Option<PoseVec>,
    /// Oldest first.
    pub history: Vec<PoseVec>,
    pub lost: bool,
    pub misses: usize,
    pub swap_runs: [usize; 2],
    /// The E_D level's frames (`DepthLevel`), oldest first, and its run of raised frames.
    pub depth_fits: Vec<f32>,
    pub depth_raised: usize,
}

/// Tracks one person through a sequence of frames, one call per frame.
pub struct Tracker {
    scorer: Box<dyn DepthScorer>,
    options: TrackOptions,
    calibration: Calibration,
    rest: RestBody,
    floor: Option<Plane>,
    floor_tried: bool,
    previous: Option<PoseVec>,
    history: VecDeque<PoseVec>,
    lost: bool,
    misses: usize,
    /// Frames in a row whose arms' and legs' detections came crossed.
    swap_runs: [usize; 2],
    depth_level: DepthLevel,
    vertices: Vec<Point3<f32>>,
}

impl Tracker {
    /// A tracker of `model` (rigged, with the tracker's skeleton) on the device the options
    /// name: `Auto` takes a hardware GPU when wgpu finds one and the CPU otherwise.
    pub fn new(model: &Model, calibration: Calibration, options: TrackOptions) -> Result<Self> {
        use super::gpu::{Device, GpuScorer};
        use crate::render::gpu::GpuContext;
        let scorer: Box<dyn DepthScorer> = match options.device {
            Device::Cpu => Box::new(CpuScorer::new(model, options.blend)?),
            Device::Gpu => Box::new(GpuScorer::new(model, options.blend, GpuContext::new()?)?),
            Device::Auto => match GpuContext::new() {
                Ok(ctx) if !ctx.is_software() && options.blend == Blend::Linear => {
                    Box::new(GpuScorer::new(model, options.blend, ctx)?)
                }
                _ => Box::new(CpuScorer::new(model, options.blend)?),
            },
        };
        Tracker::with_scorer(scorer, calibration, options)
    }

    /// The scorer's name and hardware ("cpu", "gpu: NVIDIA ...").
    pub fn scorer(&self) -> &dyn DepthScorer {
        self.scorer.as_ref()
    }

    /// A tracker over any implementation of the batch scoring interface.
    pub fn with_scorer(
        mut scorer: Box<dyn DepthScorer>,
        calibration: Calibration,
        options: TrackOptions,
    ) -> Result<Self> {
        options.validate()?;
        let rest_joints = scorer.joints(&Pose::rest(Vector3::zeros(), UnitQuaternion::identity()));
        let rest = RestBody {
            joints_from_pelvis: rest_joints.map(|p| p.coords),
        };
        let previous = options.initial_pose.map(|p| PoseVec::from(&p));
        Ok(Tracker {
            scorer,
            options,
            calibration,
            rest,
            floor: None,
            floor_tried: false,
            previous,
            history: VecDeque::new(),
            lost: false,
            misses: 0,
            swap_runs: [0; 2],
            depth_level: DepthLevel::default(),
            vertices: Vec::new(),
        })
    }

    /// Everything the next frame's estimate depends on besides that frame (each frame's swarm
    /// is seeded from the frame number, so no random state is carried): what a resumed run
    /// restores to continue exactly where a killed one stopped.
    pub(crate) fn carried(&self) -> Carried {
        Carried {
            floor: self.floor,
            floor_tried: self.floor_tried,
            previous: self.previous,
            history: self.history.iter().copied().collect(),
            lost: self.lost,
            misses: self.misses,
            swap_runs: self.swap_runs,
            depth_fits: self.depth_level.frames(),
            depth_raised: self.depth_level.raised(),
        }
    }

    /// Puts back what [`Tracker::carried`] took, as though this tracker had tracked the frames
    /// before.
    pub(crate) fn restore(&mut self, c: Carried) {
        self.floor = c.floor;
        self.floor_tried = c.floor_tried;
        self.previous = c.previous;
        self.history = c.history.into_iter().collect();
        self.lost = c.lost;
        self.misses = c.misses;
        self.swap_runs = c.swap_runs;
        self.depth_level = DepthLevel::from_frames(c.depth_fits, c.depth_raised);
    }

    pub fn options(&self) -> &TrackOptions {
        &self.options
    }

    pub fn floor(&self) -> Option<&Plane> {
        self.floor.as_ref()
    }

    /// Treats the current solution as lost, as the loss test does: the next frame starts again
    /// from its detections (a caller that knows the track went wrong, e.g. a live view's
    /// "re-initialise").
    pub fn lose_track(&mut self) {
        self.lost = self.previous.is_some();
        self.misses = 0;
        self.swap_runs = [0; 2];
        self.depth_level.clear();
    }

    /// Replaces the current solution by a wrong one, the body turned a quarter about the
    /// camera's vertical and moved `WRONG_POSE_SHIFT_MM` sideways, as a track gone astray
    /// would leave it: the soak run (`pipeline/soak`) forces it at chosen frames to measure how
    /// soon the loss test and re-initialisation bring the track back. The history is set to it
    /// too, so nothing remembers the right pose, and a pending loss is cleared, so the loss test
    /// must find the wrong pose by itself. Returns false when there is no solution to corrupt
    /// (the track never started, or was forgotten when the subject walked out).
    pub fn force_wrong_pose(&mut self) -> bool {
        let Some(mut wrong) = self
            .previous
            .and_then(|p| p.pose())
            .map(|p| PoseVec::from(&p))
        else {
            return false;
        };
        let q = wrong.quat_xyzw();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
        let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::FRAC_PI_2);
        wrong.set_orientation(&(turn * q));
        wrong.root_mm_mut()[0] += WRONG_POSE_SHIFT_MM;
        let wrong = wrong.canonical();
        self.previous = Some(wrong);
        self.history = VecDeque::from([wrong]);
        self.lost = false;
        self.misses = 0;
        self.swap_runs = [0; 2];
        self.depth_level.forget_rise();
        true
    }

    /// Forgets the track: the next frame starts from its detections.
    pub fn reset(&mut self) {
        self.previous = None;
        self.history.clear();
        self.lost = false;
        self.misses = 0;
        self.swap_runs = [0; 2];
        self.depth_level.clear();
    }

    /// Estimates the pose in one frame. `detections` are in colour pixels; `color_scale` maps
    /// them onto the depth image (1, 1 for registered frames of one size). `Ok(None)`: nothing to
    /// start from (no usable detections and no previous solution).
    pub fn track(
        &mut self,
        depth: &DepthFrame,
        detections: Option<&Detections>,
        color_scale: (f32, f32),
        frame_seed: u64,
    ) -> Result<Option<FrameEstimate>> {
        self.check_frame(depth)?;
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.options.seed ^ frame_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let k = self.calibration.intrinsics;
        let previous_joints = self
            .previous
            .and_then(|s| s.pose())
            .map(|pose| self.scorer.joints(&pose));
        let reference = previous_joints.map(|j| j.map(|p| k.project(&p)));
        let mut seen = self.read_detections(detections, color_scale, reference.as_ref());
        if self.walked_out(&seen, reference.as_ref()) {
            self.reset();
            return Ok(None);
        }
        let z_ref = match self.previous {
            Some(s) => Some(s.root_mm()[2]),
            None => median_depth_at(&seen.joints_2d, depth),
        };
        let Some(z_ref) = z_ref else {
            return Ok(None);
        };
        let joints_3d = self.lift_seen(&seen, depth, z_ref, previous_joints.as_ref());
        // The image's foreshortening of the torso sets how far a fresh start is turned; while
        // tracking, the guess only seeds the swarm and keeps the lifted reading.
        let fresh_start = self.previous.is_none() || self.lost;
        let upright = self.floor.map_or(-Vector3::y(), |f| f.normal);
        let guesser = RootGuesser {
            rest: self.rest,
            upright,
            side_on: self.options.side_on_start && fresh_start,
            foreshortening: self.options.foreshortened_start && fresh_start,
            cue_from: seen.picked.filter(|_| self.options.facing_cue),
            color_scale,
            min_confidence: self.options.observation.min_confidence,
            intrinsics: k,
        };
        let guess = guesser.guess(&joints_3d);
        let frame = FrameInput {
            depth,
            joints_2d: &seen.joints_2d,
            joints_3d: &joints_3d,
            reference: reference.as_ref(),
            guess: guess.as_ref(),
            detected: seen.detected,
            z_ref,
        };
        let (solved, initialised) = if fresh_start {
            let Some(started) = self.restart(&frame, &guesser, &mut rng)? else {
                return Ok(None);
            };
            for (limb, exchanged) in started.exchanged.iter().enumerate() {
                if *exchanged {
                    seen.unswapped[limb] = !seen.unswapped[limb];
                    swap_limb(&mut seen.detections_px, limb);
                }
            }
            (started.solved, started.initialised)
        } else {
            let centre = self.previous.expect("not lost, so tracked");
            (self.solve(&frame, centre, &[], false, &mut rng)?, false)
        };
        Ok(Some(self.conclude(solved, &seen, initialised)))
    }

    /// Refuses a frame of another size than the calibration's, and finds the floor in the first.
    fn check_frame(&mut self, depth: &DepthFrame) -> Result<()> {
        crate::io::sequence::check_frame_size(&self.calibration, depth)?;
        if self.options.floor && !self.floor_tried {
            self.floor_tried = true;
            self.floor = estimate_floor(depth, &self.calibration);
        }
        Ok(())
    }

    /// The detections of the person nearest the current estimate (`reference`: its projected
    /// joints), with limb pairs the detector crossed put back to their sides and, while tracking,
    /// an undetected limb's joints carried over from the last solution.
    fn read_detections<'d>(
        &mut self,
        detections: Option<&'d Detections>,
        color_scale: (f32, f32),
        reference: Option<&[Option<Point2<f32>>; 13]>,
    ) -> SeenJoints<'d> {
        let k = self.calibration.intrinsics;
        let min_confidence = self.options.observation.min_confidence;
        let picked = detections.and_then(|d| {
            pick_person_index(d, color_scale, min_confidence, reference)
                .map(|(i, joints)| (d, &d.people[i], joints))
        });
        let mut joints_2d = picked.map(|(_, _, j)| j).unwrap_or([None; 13]);
        let mut unswapped = [false; 2];
        // Also after a loss: the loss test reads the joints alone, and a swap (with the
        // detections' noise) is what most often fails it for a track that is right; the run
        // limit lets detections that keep disagreeing win.
        if self.options.unswap_limbs
            && let Some(r) = reference
            && let Some(b) = PixelBox::of(r.iter().flatten().map(|p| (p.x, p.y)))
        {
            let allowed = self.swap_runs.map(|n| n < UNSWAP_MAX_FRAMES);
            let crossed = unswap_limbs(&mut joints_2d, r, UNSWAP_GAIN * b.height(), allowed);
            for limb in 0..2 {
                self.swap_runs[limb] = if crossed[limb] {
                    self.swap_runs[limb] + 1
                } else {
                    0
                };
                unswapped[limb] = crossed[limb] && allowed[limb];
            }
        }
        let detected = joints_2d.iter().flatten().count();
        let detections_px = joints_2d;
        let mut carried = [false; 13];
        if self.options.carry_undetected_limbs
            && !self.lost
            && let Some(r) = reference
        {
            for chain in LIMB_TWINS
                .iter()
                .flat_map(|t| [t.map(|p| p.0), t.map(|p| p.1)])
            {
                let unseen = chain.iter().all(|&j| joints_2d[j].is_none());
                for &j in &chain[1..] {
                    // An undetected joint that the last solution has outside the image is
                    // held too: no depth pixel observes it either.
                    let outside = r[j].is_some_and(|p| outside_image(&p, &k));
                    if joints_2d[j].is_none() && (unseen || outside) {
                        joints_2d[j] = r[j];
                        carried[j] = r[j].is_some();
                    }
                }
            }
        }
        SeenJoints {
            picked: picked.map(|(d, p, _)| (d, p)),
            joints_2d,
            detections_px,
            carried,
            unswapped,
            detected,
        }
    }

    /// The subject has walked out of the picture: nothing detected and the last solution's
    /// neck and hips outside the image. Reporting nothing (as before the subject came in) beats
    /// a body frozen at the border, and the next detections start again.
    fn walked_out(
        &self,
        seen: &SeenJoints<'_>,
        reference: Option<&[Option<Point2<f32>>; 13]>,
    ) -> bool {
        let k = self.calibration.intrinsics;
        self.options.drop_out_of_view
            && seen.detected == 0
            && reference.is_some_and(|r| {
                [0usize, 7, 10]
                    .iter()
                    .all(|&j| r[j].is_none_or(|p| outside_image(&p, &k)))
            })
    }

    /// The seen joints lifted through the depth around `z_ref`; with the last solution's joints
    /// (`previous`), an arm joint in front of its shoulder dropped (most likely the body before a
    /// hidden arm) and the carried joints put where that solution had them.
    fn lift_seen(
        &self,
        seen: &SeenJoints<'_>,
        depth: &DepthFrame,
        z_ref: f32,
        previous: Option<&EvalJoints>,
    ) -> [Option<Point3<f32>>; 13] {
        let k = self.calibration.intrinsics;
        let band = self.options.observation.depth_band_mm;
        let mut joints_3d = lift_joints(&seen.joints_2d, depth, &k, Some(z_ref), band);
        if self.options.hidden_joint_gate
            && let Some(p) = previous
        {
            drop_hidden_arm_joints(&mut joints_3d, p, HIDDEN_MARGIN_MM);
        }
        if let Some(p) = previous {
            for (j, _) in seen.carried.iter().enumerate().filter(|(_, c)| **c) {
                joints_3d[j] = Some(p[j]);
            }
        }
        joints_3d
    }

    /// A fresh start (first frame, or after a loss). After a loss the lost track is continued
    /// as well, and the re-initialisation is kept only when it explains the frame better: the
    /// loss test reads the joints alone, and noisy or swapped detections fail it for a pose
    /// that is right, where a fresh start from those same detections can throw the whole body
    /// away. `None`: nothing to start from.
    fn restart(
        &mut self,
        frame: &FrameInput<'_>,
        guesser: &RootGuesser<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<Restarted>> {
        let mut evaluations = 0;
        let continued = match self.previous {
            Some(previous) if self.lost && self.options.reinit_competes => {
                let out = self.solve(frame, previous, &[], false, rng)?;
                evaluations += out.evaluations;
                Some(out)
            }
            _ => None,
        };
        let Some(mut fresh) = self.start_fresh(frame, rng)? else {
            return Ok(None);
        };
        evaluations += fresh.evaluations;
        let mut exchanged = [false; 2];
        if self.options.swapped_start {
            evaluations +=
                self.try_swapped_starts(frame, guesser, &mut fresh, &mut exchanged, rng)?;
        }
        let (mut solved, initialised) = match continued {
            Some(kept) if !self.better(frame, &fresh, &kept)? => (kept, false),
            _ => {
                self.history.clear();
                (fresh, true)
            }
        };
        solved.evaluations = evaluations;
        Ok(Some(Restarted {
            solved,
            initialised,
            exchanged,
        }))
    }

    /// Each limb pair's labels exchanged (arms, then legs) on top of those kept so far: a
    /// detector that swaps a side-on person's arms or legs in the first frame would otherwise
    /// set the body turned round on them. A start is kept when it explains its own labels
    /// better; `exchanged` says which pairs were. Returns the evaluations spent.
    fn try_swapped_starts(
        &mut self,
        frame: &FrameInput<'_>,
        guesser: &RootGuesser<'_>,
        fresh: &mut Solved,
        exchanged: &mut [bool; 2],
        rng: &mut ChaCha8Rng,
    ) -> Result<usize> {
        let mut evaluations = 0;
        let (mut j2, mut j3) = (*frame.joints_2d, *frame.joints_3d);
        for (limb, exchanged) in exchanged.iter_mut().enumerate() {
            let (mut s2, mut s3) = (j2, j3);
            swap_limb(&mut s2, limb);
            swap_limb(&mut s3, limb);
            let g = guesser.guess(&s3);
            let swapped_frame = FrameInput {
                joints_2d: &s2,
                joints_3d: &s3,
                guess: g.as_ref(),
                ..*frame
            };
            if let Some(other) = self.start_fresh(&swapped_frame, rng)? {
                evaluations += other.evaluations;
                if other.score.total < fresh.score.total {
                    *fresh = other;
                    (j2, j3) = (s2, s3);
                    *exchanged = !*exchanged;
                }
            }
        }
        Ok(evaluations)
    }

    /// The loss test and the bookkeeping of the track after a frame's solve: the joints
    /// disagreeing with many confident detections by a large share of the person's height, or
    /// the model explaining the depth far worse than it did over the last second (or somewhat
    /// worse for a few frames in a row), is a miss,
    /// and a run of misses (one bad frame of detections, a left-right swap, is not) a loss.
    fn conclude(
        &mut self,
        solved: Solved,
        seen: &SeenJoints<'_>,
        initialised: bool,
    ) -> FrameEstimate {
        let Solved {
            best,
            pose,
            joints,
            score,
            obs,
            box_px,
            evaluations,
        } = solved;
        let (j2d, _) = joint_terms(&joints, &obs);
        let height = PixelBox::of(seen.joints_2d.iter().flatten().map(|p| (p.x, p.y)))
            .map(|b| b.height())
            .unwrap_or(0.0);
        let judged = seen.detected >= 6 && height > 20.0;
        let joints_miss = j2d > self.options.loss_fraction * height;
        let depth_miss = self.depth_level.judge(
            score.depth_mm,
            self.options.depth_loss_ratio,
            self.options.depth_drift_ratio,
        );
        let miss = judged && (joints_miss || depth_miss);
        self.misses = if miss { self.misses + 1 } else { 0 };
        let lost = self.misses >= self.options.loss_frames.max(1);
        if lost {
            self.misses = 0;
            // The next frame restarts: whichever pose it keeps sets a new level.
            self.depth_level.clear();
        } else if !miss {
            self.depth_level.record(score.depth_mm);
        }
        self.lost = lost;
        self.previous = Some(best);
        self.history.push_back(best);
        while self.history.len() > self.options.history {
            self.history.pop_front();
        }
        FrameEstimate {
            pose,
            joints,
            score,
            detected: seen.detected,
            initialised,
            lost,
            evaluations,
            joints_2d_px: seen.detections_px,
            box_px,
            unswapped: seen.unswapped,
        }
    }
}

/// What one frame gives the solver: the depth, the picked person's detections (depth-camera
/// pixels) and their lifted points, the previous solution's projected joints, the root guess.
struct FrameInput<'a> {
    depth: &'a DepthFrame,
    joints_2d: &'a [Option<Point2<f32>>; 13],
    joints_3d: &'a [Option<Point3<f32>>; 13],
    reference: Option<&'a [Option<Point2<f32>>; 13]>,
    guess: Option<&'a RootGuess>,
    detected: usize,
    z_ref: f32,
}

/// One frame's detections as the tracker reads them (depth-camera pixels).
struct SeenJoints<'d> {
    /// The detections and the person picked from them (for the facing cue).
    picked: Option<(&'d Detections, &'d Person)>,
    /// The picked person's joints, limb pairs put back to their sides, undetected limbs'
    /// joints carried over from the last solution.
    joints_2d: [Option<Point2<f32>>; 13],
    /// What was detected (without the carried joints): the frame's log shows these.
    detections_px: [Option<Point2<f32>>; 13],
    carried: [bool; 13],
    /// The limb pairs (arms, legs) whose labels were exchanged.
    unswapped: [bool; 2],
    /// Joints detected, before carrying.
    detected: usize,
}

/// The root guess from lifted joints, turned by the facing cue of the picked person's face and
/// feet where the options ask for it.
struct RootGuesser<'d> {
    rest: RestBody,
    /// Where a side-on guess without a vertical of its own puts up (camera frame).
    upright: Vector3<f32>,
    /// A fresh start may face the guess by the cue alone (`TrackOptions::side_on_start`).
    side_on: bool,
    foreshortening: bool,
    cue_from: Option<(&'d Detections, &'d Person)>,
    color_scale: (f32, f32),
    min_confidence: f32,
    intrinsics: Intrinsics,
}

impl RootGuesser<'_> {
    fn guess(&self, lifted: &[Option<Point3<f32>>; 13]) -> Option<RootGuess> {
        let k = &self.intrinsics;
        let cue_at = |z_mm: f32| {
            self.cue_from.and_then(|(d, p)| {
                let px_per_mm = k.fx as f32 / z_mm.max(1.0);
                facing_cue(
                    p,
                    d.layout,
                    self.color_scale,
                    self.min_confidence,
                    px_per_mm,
                )
            })
        };
        let Some(g) = guess_root(lifted, &self.rest, self.foreshortening) else {
            if !self.side_on {
                return None;
            }
            let mut z: Vec<f32> = lifted.iter().flatten().map(|p| p.z).collect();
            z.sort_by(f32::total_cmp);
            let z_mm = *z.get(z.len() / 2)?;
            return side_on_root(lifted, &self.rest, cue_at(z_mm)?, self.upright);
        };
        Some(match cue_at(g.pelvis_mm.z) {
            Some(c) => face_by_cue(g, c, k),
            None => g,
        })
    }
}

/// A fresh start's answer: the solve kept, whether it was the re-initialisation (not the
/// continued track), and the limb pairs whose labels it exchanged.
struct Restarted {
    solved: Solved,
    initialised: bool,
    exchanged: [bool; 2],
}

/// One swarm's answer and the observation it was scored on.
struct Solved {
    best: PoseVec,
    pose: Pose,
    joints: EvalJoints,
    score: Score,
    obs: Observation,
    box_px: PixelBox,
    evaluations: usize,
}
