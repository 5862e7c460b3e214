//! The per-frame tracker: observation, PSO over the hybrid objective, loss detection and
//! automatic (re-)initialisation from the detections.

use super::init::{RestBody, RootGuess, face_by_cue, guess_root};
use super::objective::{CpuScorer, DepthScorer, Objective, Score, joint_terms};
use super::observation::{
    DepthTarget, LIMB_TWINS, Observation, PixelBox, depth_target, drop_hidden_arm_joints,
    facing_cue, lift_joints, pick_person, pick_person_index, swap_limb, unswap_limbs,
};
use super::pso::{self, Bounds, LIMBS, PsoOptions, State};
use crate::body::Model;
use crate::body::human::Pose;
use crate::body::pose::{ANGLE_COUNT, ANGLE_LIMITS, POSE_LEN};
use crate::body::skinning::Blend;
use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;
use crate::io::openpose::Detections;
use crate::render::EvalJoints;
use crate::scan::segment::{Plane, fit_floor};
use anyhow::{Result, bail};
use nalgebra::{Point2, Point3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

use super::options::TrackOptions;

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

/// Tracks one person through a sequence of frames, one call per frame.
pub struct Tracker {
    scorer: Box<dyn DepthScorer>,
    options: TrackOptions,
    calibration: Calibration,
    rest: RestBody,
    floor: Option<Plane>,
    floor_tried: bool,
    previous: Option<State>,
    history: VecDeque<State>,
    lost: bool,
    misses: usize,
    /// Frames in a row whose arms' and legs' detections came crossed.
    swap_runs: [usize; 2],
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
        let previous = options.initial_pose.map(|p| p.to_vector());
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
            vertices: Vec::new(),
        })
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
    }

    /// Forgets the track: the next frame starts from its detections.
    pub fn reset(&mut self) {
        self.previous = None;
        self.history.clear();
        self.lost = false;
        self.misses = 0;
        self.swap_runs = [0; 2];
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
        let k = self.calibration.intrinsics;
        if (depth.width, depth.height) != (k.width, k.height) {
            bail!(
                "depth frame is {}x{} but the calibration says {}x{}",
                depth.width,
                depth.height,
                k.width,
                k.height
            );
        }
        if self.options.floor && !self.floor_tried {
            self.floor_tried = true;
            self.floor = estimate_floor(depth, &self.calibration);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.options.seed ^ frame_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let opts = self.options.observation;
        // Detections of the person nearest the current estimate.
        let previous_joints = self
            .previous
            .and_then(|s| state_pose(&s))
            .map(|pose| self.scorer.joints(&pose));
        let reference = previous_joints.map(|j| j.map(|p| k.project(&p)));
        let picked = detections.and_then(|d| {
            pick_person_index(d, color_scale, opts.min_confidence, reference.as_ref())
                .map(|(i, joints)| (d, &d.people[i], joints))
        });
        let mut joints_2d = picked.map(|(_, _, j)| j).unwrap_or([None; 13]);
        let mut unswapped = [false; 2];
        // Also after a loss: the loss test reads the joints alone, and a swap (with the
        // detections' noise) is what most often fails it for a track that is right; the run
        // limit lets detections that keep disagreeing win.
        if self.options.unswap_limbs
            && let Some(r) = &reference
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
        let mut detections_px = joints_2d;
        let mut carried = [false; 13];
        if self.options.carry_undetected_limbs
            && !self.lost
            && let Some(r) = &reference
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
        // The subject has walked out of the picture: nothing detected and the last solution's
        // neck and hips outside the image. Report nothing (as before the subject came in)
        // rather than a body frozen at the border, and start again from the next detections.
        if self.options.drop_out_of_view
            && detected == 0
            && let Some(r) = &reference
            && [0usize, 7, 10]
                .iter()
                .all(|&j| r[j].is_none_or(|p| outside_image(&p, &k)))
        {
            self.reset();
            return Ok(None);
        }
        let z_ref = match self.previous {
            Some(s) => Some(s[2]),
            None => median_depth_at(&joints_2d, depth),
        };
        let Some(z_ref) = z_ref else {
            return Ok(None);
        };
        let mut joints_3d = lift_joints(&joints_2d, depth, &k, Some(z_ref), opts.depth_band_mm);
        if self.options.hidden_joint_gate
            && let Some(p) = &previous_joints
        {
            drop_hidden_arm_joints(&mut joints_3d, p, HIDDEN_MARGIN_MM);
        }
        if let Some(p) = &previous_joints {
            for (j, _) in carried.iter().enumerate().filter(|(_, c)| **c) {
                joints_3d[j] = Some(p[j]);
            }
        }
        // The image's foreshortening of the torso sets how far a fresh start is turned; while
        // tracking, the guess only seeds the swarm and keeps the lifted reading.
        let fresh_start = self.previous.is_none() || self.lost;
        let foreshortening = self.options.foreshortened_start && fresh_start;
        let (rest, facing) = (self.rest, self.options.facing_cue);
        let guess_from = |lifted: &[Option<Point3<f32>>; 13]| {
            guess_root(lifted, &rest, foreshortening).map(|g| {
                let cue = picked.filter(|_| facing).and_then(|(d, p, _)| {
                    let px_per_mm = k.fx as f32 / g.pelvis_mm.z.max(1.0);
                    facing_cue(p, d.layout, color_scale, opts.min_confidence, px_per_mm)
                });
                match cue {
                    Some(c) => face_by_cue(g, c, &k),
                    None => g,
                }
            })
        };
        let guess = guess_from(&joints_3d);

        let frame = FrameInput {
            depth,
            joints_2d: &joints_2d,
            joints_3d: &joints_3d,
            reference: reference.as_ref(),
            guess: guess.as_ref(),
            detected,
            z_ref,
        };
        // Start: the previous solution, or a fit to the detections when there is none or the
        // track was lost. After a loss both run, and the re-initialisation is kept only when it
        // explains the frame better than the continued track: the loss test reads the joints
        // alone, and noisy or swapped detections fail it for a pose that is right, where a
        // fresh start from those same detections can throw the whole body away.
        let mut evaluations = 0;
        let continued = match self.previous {
            Some(previous) if self.lost && self.options.reinit_competes => {
                let out = self.solve(&frame, previous, &[], false, &mut rng)?;
                evaluations += out.evaluations;
                Some(out)
            }
            _ => None,
        };
        let mut initialised = false;
        let mut solved = if fresh_start {
            let Some(mut fresh) = self.start_fresh(&frame, &mut rng)? else {
                return Ok(None);
            };
            evaluations += fresh.evaluations;
            // Each limb pair's labels exchanged (arms, then legs) on top of those kept so far: a
            // detector that swaps a side-on person's arms or legs in the first frame would
            // otherwise set the body turned round on them. A start is kept when it explains its
            // own labels better.
            if self.options.swapped_start {
                let (mut j2, mut j3) = (joints_2d, joints_3d);
                for (limb, exchanged) in unswapped.iter_mut().enumerate() {
                    let (mut s2, mut s3) = (j2, j3);
                    swap_limb(&mut s2, limb);
                    swap_limb(&mut s3, limb);
                    let g = guess_from(&s3);
                    let swapped_frame = FrameInput {
                        joints_2d: &s2,
                        joints_3d: &s3,
                        guess: g.as_ref(),
                        ..frame
                    };
                    if let Some(other) = self.start_fresh(&swapped_frame, &mut rng)? {
                        evaluations += other.evaluations;
                        if other.score.total < fresh.score.total {
                            fresh = other;
                            (j2, j3) = (s2, s3);
                            *exchanged = !*exchanged;
                            swap_limb(&mut detections_px, limb);
                        }
                    }
                }
            }
            match continued {
                Some(kept) if !self.better(&frame, &fresh, &kept)? => kept,
                _ => {
                    initialised = true;
                    self.history.clear();
                    fresh
                }
            }
        } else {
            let centre = self.previous.expect("not lost, so tracked");
            let out = self.solve(&frame, centre, &[], false, &mut rng)?;
            evaluations += out.evaluations;
            out
        };
        solved.evaluations = evaluations;
        let Solved {
            best,
            pose,
            joints,
            score,
            obs,
            box_px,
            ..
        } = solved;
        // Loss: the joints disagree with many confident detections by a large share of the
        // person's height.
        let (j2d, _) = joint_terms(&joints, &obs);
        let height = PixelBox::of(joints_2d.iter().flatten().map(|p| (p.x, p.y)))
            .map(|b| b.height())
            .unwrap_or(0.0);
        let miss = detected >= 6 && height > 20.0 && j2d > self.options.loss_fraction * height;
        self.misses = if miss { self.misses + 1 } else { 0 };
        // One bad frame of detections (a left-right swap) is not a loss; a run of them is.
        let lost = self.misses >= self.options.loss_frames.max(1);
        if lost {
            self.misses = 0;
        }
        self.lost = lost;
        self.previous = Some(best);
        self.history.push_back(best);
        while self.history.len() > self.options.history {
            self.history.pop_front();
        }
        Ok(Some(FrameEstimate {
            pose,
            joints,
            score,
            detected,
            initialised,
            lost,
            evaluations,
            joints_2d_px: detections_px,
            box_px,
            unswapped,
        }))
    }

    /// A fresh start on `frame`: the (re)initialisation's fit, its solve, and each arm tried
    /// mirrored in depth. `None`: nothing to start from.
    fn start_fresh(
        &mut self,
        frame: &FrameInput<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<Solved>> {
        let (centre, runners_up, mut evaluations) = self.reinitialise(frame, rng)?;
        let Some(centre) = centre else {
            return Ok(None);
        };
        let mut fresh = self.solve(frame, centre, &runners_up, true, rng)?;
        evaluations += fresh.evaluations;
        if self.options.mirror_arms {
            for limb in ARMS {
                let (mirrored, n) =
                    self.mirror_arm(&fresh.best, &fresh.joints, limb, &fresh.obs, rng);
                evaluations += n;
                let other = self.solve(frame, mirrored, &[fresh.best], true, rng)?;
                evaluations += other.evaluations;
                // Only a real change of branch counts: the second solve alone, from a good
                // start, beats the first anywhere.
                let side = |j: &EvalJoints| {
                    LIMB_JOINTS[limb].map_or(0.0, |(s, [_, w])| (j[w].z - j[s].z).signum())
                };
                let flipped = side(&other.joints) != side(&fresh.joints);
                if flipped && self.better(frame, &other, &fresh)? {
                    fresh = other;
                }
            }
        }
        fresh.evaluations = evaluations;
        Ok(Some(fresh))
    }

    /// The start of a (re)initialisation: a joints-only fit from the detected root and, after
    /// a loss, a second one from the lost solution's own root, the full objective picking the
    /// centre (the other fit is returned to join the swarm). `None` as the centre: nothing to
    /// start from.
    fn reinitialise(
        &mut self,
        frame: &FrameInput<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Option<State>, Vec<State>, usize)> {
        let lost_track = self.previous.filter(|_| self.options.reinit_keeps_track);
        let Some(start) = self.initial_state(frame.guess) else {
            return Ok((None, Vec::new(), 0));
        };
        let obs = self.observation_for(frame, &start)?;
        let alpha = self.options.weights.alpha;
        let (fit, mut evaluations) = self.fit_joints(&start, &obs, alpha, rng);
        let mut candidates = vec![fit];
        if self.options.init_depth_fit {
            let (deep, n) = self.fit_joints(&start, &obs, alpha.min(INIT_DEPTH_ALPHA), rng);
            evaluations += n;
            candidates.push(deep);
        }
        if let Some(kept) = lost_track {
            let (own, n) = self.fit_joints(&kept, &obs, alpha, rng);
            evaluations += n;
            candidates.push(own);
        }
        if candidates.len() > 1 {
            let obs = self.observation_for(frame, &fit)?;
            let poses: Vec<Pose> = candidates
                .iter()
                .map(|s| state_pose(s).expect("canonical state"))
                .collect();
            let mut sc = vec![Score::default(); poses.len()];
            Objective::new(self.scorer.as_mut(), self.options.weights)
                .evaluate(&poses, &obs, &mut sc);
            evaluations += poses.len();
            let best = (0..sc.len())
                .min_by(|&a, &b| sc[a].total.total_cmp(&sc[b].total))
                .expect("candidates");
            candidates.swap(0, best);
        }
        let centre = candidates.remove(0);
        Ok((Some(centre), candidates, evaluations))
    }

    /// `start` with one arm (index into [`LIMBS`]) refitted to its elbow and wrist mirrored in
    /// depth about its shoulder, each along its own camera ray (so it projects where it did):
    /// an arm reaching towards the camera and one reaching as far behind the body look alike in
    /// the image, and where the detection's lifted depth reads the chest beside a forearm (a
    /// wrist on the silhouette's edge) the joints cannot choose; the depth term can.
    fn mirror_arm(
        &mut self,
        start: &State,
        joints: &EvalJoints,
        limb: usize,
        obs: &Observation,
        rng: &mut ChaCha8Rng,
    ) -> (State, usize) {
        let Some((shoulder, ends)) = LIMB_JOINTS[limb] else {
            return (*start, 0);
        };
        let mut mirrored = obs.clone();
        for j in ends {
            let p = joints[j];
            let z = 2.0 * joints[shoulder].z - p.z;
            if p.z <= 0.0 || z <= 0.0 {
                return (*start, 0);
            }
            mirrored.joints_3d_mm[j] = Some(Point3::from(p.coords * (z / p.z)));
            mirrored.joints_2d_px[j] = obs.joints_2d_px[j].or_else(|| obs.intrinsics.project(&p));
        }
        self.refit_limb(start, limb, &mirrored, rng)
    }

    /// One frame's swarm around `centre`: seeds, bounds, the PSO, and the best pose's score.
    /// `fresh`: a (re)initialised start, far from converged (twice the generations, no
    /// history).
    fn solve(
        &mut self,
        frame: &FrameInput<'_>,
        centre: State,
        runners_up: &[State],
        fresh: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<Solved> {
        let k = self.calibration.intrinsics;
        let (joints_2d, joints_3d) = (frame.joints_2d, frame.joints_3d);
        let obs = self.observation_for(frame, &centre)?;
        let box_px = viewport_box(&obs);
        let mut evaluations = 0;

        // Seeds: the previous solution, the last few, and the previous moved onto the detected
        // root.
        let mut seeds: Vec<State> = vec![centre];
        seeds.extend_from_slice(runners_up);
        if !fresh {
            seeds.extend(self.history.iter().rev().copied());
        }
        let mut root_spread = [self.options.root_spread_mm; 3];
        if let Some(g) = frame.guess {
            // The detected root, the detected facing, and both: ways out of a solution that
            // drifted off or leans where the detections say upright.
            let q = g.orientation.quaternion();
            let mut q = [q.i, q.j, q.k, q.w];
            if q.iter().zip(&centre[3..7]).map(|(a, b)| a * b).sum::<f32>() < 0.0 {
                q = q.map(|v| -v);
            }
            let mut moved = centre;
            moved[..3].copy_from_slice(g.pelvis_mm.as_slice());
            let mut turned = centre;
            turned[3..7].copy_from_slice(&q);
            let mut both = moved;
            both[3..7].copy_from_slice(&q);
            seeds.extend([moved, turned, both]);
            for (d, s) in root_spread.iter_mut().enumerate() {
                *s = s.max(1.2 * (g.pelvis_mm[d] - centre[d]).abs());
            }
        }
        // Each arm refitted to its detected joints alone, over the whole range of its angles:
        // a way out of a twist branch that puts the forearm at the wrong depth (which the
        // clamped depth term cannot see once it is 300 mm off).
        if self.options.limb_refit && frame.detected > 0 {
            let mut both = centre;
            let mut refitted = 0;
            for limb in ARMS {
                // Without a lifted elbow or wrist (hidden, or not detected) the depth branch has
                // nothing to choose it, and a fit to the 2D detections alone only adds noise.
                let lifted = LIMB_JOINTS[limb]
                    .is_some_and(|(_, ends)| ends.iter().any(|&j| joints_3d[j].is_some()));
                if !lifted {
                    continue;
                }
                let (fit, n) = self.refit_limb(&centre, limb, &obs, rng);
                evaluations += n;
                for &a in LIMBS[limb] {
                    both[7 + a] = fit[7 + a];
                }
                seeds.push(fit);
                refitted += 1;
            }
            if refitted == 2 {
                seeds.push(both);
            }
            // note: the swarm weighs the mirrored arm with the rest of the body already in
            // place, where the depth term can tell the branches apart; a seed at a fresh
            // start cannot (V1's first frame: the left forearm in front of the chest scored
            // worse than behind before the solve, 27.2 against 32.6 mm of depth after it).
            if self.options.mirror_arms {
                let pose = state_pose(&centre).expect("canonical state");
                let joints = self.scorer.joints(&pose);
                for limb in ARMS {
                    let (m, n) = self.mirror_arm(&centre, &joints, limb, &obs, rng);
                    evaluations += n;
                    seeds.push(m);
                }
            }
        }
        let bound = root_spread.map(|s| s.max(self.options.root_bound_mm));
        let mut bounds = Bounds::around(&centre, bound, 3.0 * self.options.quat_spread);
        // A limb that has left the image (its undetected end joints project outside it) has
        // nothing to fit: no depth, no detection. Left free, the swarm moves it at random, and
        // over frames it wanders off (a leg raised a metre outside the picture); held, it
        // stays where it was last seen until it comes back.
        let unseen = if self.options.hold_unseen_limbs {
            unseen_limbs(joints_2d, frame.reference, k.width, k.height)
        } else {
            [false; LIMBS.len()]
        };
        for (limb, _) in unseen.iter().enumerate().filter(|(_, u)| **u) {
            for &a in LIMBS[limb] {
                bounds.lo[7 + a] = centre[7 + a];
                bounds.hi[7 + a] = centre[7 + a];
            }
        }
        let mut spread = [self.options.angle_spread_rad; POSE_LEN];
        spread[..3].copy_from_slice(&root_spread);
        spread[3..7].fill(self.options.quat_spread);
        // The rest of the swarm: the previous solution jittered a little everywhere and a lot
        // in one limb (or in the root), so each particle explores one part of the body while
        // the rest stays where it fits. Fully random particles in 36 dimensions are almost all
        // far worse than the previous solution, and 20 generations cannot bring them back.
        while seeds.len() < self.options.pso.particles {
            let mut p = centre;
            for d in 0..POSE_LEN {
                p[d] += 0.15 * spread[d] * (2.0 * rng.random::<f32>() - 1.0);
            }
            let part = rng.random_range(0..=LIMBS.len());
            if part == LIMBS.len() {
                for d in 0..7 {
                    p[d] += spread[d] * (2.0 * rng.random::<f32>() - 1.0);
                }
            } else {
                for &a in LIMBS[part] {
                    p[7 + a] += spread[7 + a] * (2.0 * rng.random::<f32>() - 1.0);
                }
            }
            seeds.push(p);
        }
        let mut pso_options = self.options.pso;
        if self.options.perturb_seen_limbs_only {
            pso_options.perturb_limbs = (0..LIMBS.len())
                .filter(|&l| undetected_angles(l, joints_2d).is_empty())
                .fold(0u8, |m, l| m | (1 << l));
        }
        if fresh {
            // A fresh start is far from converged: give it twice the generations.
            pso_options.generations *= 2;
        }
        let out = self.optimise(&pso_options, &bounds, &centre, &spread, &seeds, &obs, rng);
        evaluations += out.evaluations;
        let best = canonical(out.best);
        let pose = state_pose(&best).expect("PSO keeps the quaternion away from zero");
        let joints = self.scorer.joints(&pose);
        let mut objective = Objective::new(self.scorer.as_mut(), self.options.weights);
        let mut sc = [Score::default()];
        objective.evaluate(&[pose], &obs, &mut sc);
        Ok(Solved {
            best,
            pose,
            joints,
            score: sc[0],
            obs,
            box_px,
            evaluations,
        })
    }

    /// Whether `fresh` explains the frame better than `kept`: both scored by the full
    /// objective on the observations around each of them (the box and the depth band follow
    /// the solution, so one observation alone favours the pose it was built around), the
    /// totals added.
    fn better(&mut self, frame: &FrameInput<'_>, fresh: &Solved, kept: &Solved) -> Result<bool> {
        let poses = [fresh.pose, kept.pose];
        let mut total = [0.0f32; 2];
        for around in [&fresh.best, &kept.best] {
            let obs = self.observation_for(frame, around)?;
            let mut sc = [Score::default(); 2];
            Objective::new(self.scorer.as_mut(), self.options.weights)
                .evaluate(&poses, &obs, &mut sc);
            total[0] += sc[0].total;
            total[1] += sc[1].total;
        }
        Ok(total[0] < total[1])
    }

    /// [`Self::observation`] of one frame's input.
    fn observation_for(&mut self, frame: &FrameInput<'_>, around: &State) -> Result<Observation> {
        self.observation(
            frame.depth,
            frame.joints_2d,
            frame.joints_3d,
            around,
            frame.z_ref,
        )
    }

    /// Scores `poses` on a frame with the observation built around `around` (as a frame
    /// tracked from `around` would see it): for diagnostics and tests of the objective.
    pub fn score_poses(
        &mut self,
        depth: &DepthFrame,
        detections: Option<&Detections>,
        color_scale: (f32, f32),
        around: &Pose,
        poses: &[Pose],
    ) -> Result<Vec<Score>> {
        if self.options.floor && !self.floor_tried {
            self.floor_tried = true;
            self.floor = estimate_floor(depth, &self.calibration);
        }
        let k = self.calibration.intrinsics;
        let centre = canonical(around.to_vector());
        let j = self.scorer.joints(around).map(|p| k.project(&p));
        let opts = self.options.observation;
        let joints_2d = detections
            .and_then(|d| pick_person(d, color_scale, opts.min_confidence, Some(&j)))
            .unwrap_or([None; 13]);
        let joints_3d = lift_joints(&joints_2d, depth, &k, Some(centre[2]), opts.depth_band_mm);
        let obs = self.observation(depth, &joints_2d, &joints_3d, &centre, centre[2])?;
        let mut objective = Objective::new(self.scorer.as_mut(), self.options.weights);
        let mut out = vec![Score::default(); poses.len()];
        objective.evaluate(poses, &obs, &mut out);
        Ok(out)
    }

    /// The state a (re)initialisation starts from: the detected root with the previous angles,
    /// or a relaxed standing pose.
    fn initial_state(&self, guess: Option<&RootGuess>) -> Option<State> {
        let mut s = match self.previous {
            Some(p) => p,
            None => {
                let mut s = [0.0; POSE_LEN];
                s[6] = 1.0;
                s[7..].copy_from_slice(&RELAXED);
                s
            }
        };
        match guess {
            Some(g) => {
                s[..3].copy_from_slice(g.pelvis_mm.as_slice());
                let q = g.orientation.quaternion();
                s[3..7].copy_from_slice(&[q.i, q.j, q.k, q.w]);
            }
            None if self.previous.is_none() => return None,
            None => {}
        }
        Some(canonical(s))
    }

    /// A joints-only fit over the whole range of every angle: cheap (no rendering), so it can
    /// afford a large swarm, and it puts the limbs where the detections are.
    fn fit_joints(
        &mut self,
        start: &State,
        obs: &Observation,
        alpha: f32,
        rng: &mut ChaCha8Rng,
    ) -> (State, usize) {
        let pso = PsoOptions {
            particles: self.options.init_particles,
            generations: self.options.init_generations,
            ..self.options.pso
        };
        // The facing comes from the lifted torso; the joints-only fit cannot see a lean towards
        // the camera, so it may not turn far from it.
        let mut bounds = Bounds::around(start, [300.0; 3], 0.12);
        let mut centre = *start;
        let mut spread = [0.0; POSE_LEN];
        spread[..3].fill(150.0);
        spread[3..7].fill(0.05);
        // Around the standing pose, wide for the swings the joints reveal, narrow for the
        // twists about a limb's own axis, which joint positions hardly constrain (a wide start
        // there leaves limbs twisted and bent the wrong way).
        for (i, &(lo, hi)) in ANGLE_LIMITS.iter().enumerate() {
            centre[7 + i] = 0.0f32.clamp(lo, hi);
            spread[7 + i] = if TWISTS.contains(&i) {
                0.3
            } else {
                (0.5 * (hi - lo)).min(1.2)
            };
        }
        // A limb without a detected joint has nothing to fit here: left free, the swarm puts
        // it anywhere (a leg a metre behind the body), and the depth term cannot always undo
        // that (the leg behind the other one, or outside the image).
        if self.options.rest_undetected_limbs {
            for limb in 0..LIMBS.len() {
                for &a in undetected_angles(limb, &obs.joints_2d_px) {
                    let d = 7 + a;
                    centre[d] = RELAXED[a];
                    spread[d] = 0.0;
                    bounds.lo[d] = RELAXED[a];
                    bounds.hi[d] = RELAXED[a];
                }
            }
        }
        // Keep the start and its T-pose among the particles.
        let mut t_pose = *start;
        t_pose[7..].fill(0.0);
        let seeds = [*start, t_pose];
        let mut weights = self.options.weights;
        weights.w_depth = 0.0;
        weights.alpha = alpha;
        if weights.w_joints == 0.0 {
            weights.w_joints = 1.0;
        }
        let mut objective = Objective::new(self.scorer.as_mut(), weights);
        let out = run_pso(
            &pso,
            &bounds,
            &centre,
            &spread,
            &seeds,
            obs,
            &mut objective,
            rng,
        );
        (canonical(out.best), out.evaluations)
    }

    /// A joints-only fit of one limb's angles (index into [`LIMBS`]), the rest of `start` held:
    /// cheap (forward kinematics only). Its start includes the twist turned half a turn either
    /// way, the branch a limb hidden in depth tends to get stuck on the wrong side of, and the
    /// lifted 3D joints count more than in the tracking objective so that they pick the depth.
    fn refit_limb(
        &mut self,
        start: &State,
        limb: usize,
        obs: &Observation,
        rng: &mut ChaCha8Rng,
    ) -> (State, usize) {
        let pso = PsoOptions {
            particles: LIMB_PARTICLES,
            generations: LIMB_GENERATIONS,
            perturb: false,
            ..self.options.pso
        };
        let mut bounds = Bounds::around(start, [0.0; 3], 0.0);
        let mut spread = [0.0; POSE_LEN];
        let mut seeds = vec![*start];
        for &a in LIMBS[limb] {
            let (lo, hi) = ANGLE_LIMITS[a];
            bounds.lo[7 + a] = lo;
            bounds.hi[7 + a] = hi;
            spread[7 + a] = (0.5 * (hi - lo)).min(1.2);
        }
        for &a in LIMBS[limb] {
            if TWISTS.contains(&a) {
                for turn in [-std::f32::consts::PI, std::f32::consts::PI] {
                    let mut s = *start;
                    s[7 + a] += turn;
                    seeds.push(s);
                }
            }
        }
        let mut weights = self.options.weights;
        weights.w_depth = 0.0;
        weights.w_joints = 1.0;
        weights.alpha = weights.alpha.min(LIMB_ALPHA);
        let mut objective = Objective::new(self.scorer.as_mut(), weights);
        let out = run_pso(
            &pso,
            &bounds,
            start,
            &spread,
            &seeds,
            obs,
            &mut objective,
            rng,
        );
        (canonical(out.best), out.evaluations)
    }

    #[allow(clippy::too_many_arguments)]
    fn optimise(
        &mut self,
        pso: &PsoOptions,
        bounds: &Bounds,
        centre: &State,
        spread: &State,
        seeds: &[State],
        obs: &Observation,
        rng: &mut ChaCha8Rng,
    ) -> pso::Outcome {
        let mut objective = Objective::new(self.scorer.as_mut(), self.options.weights);
        run_pso(pso, bounds, centre, spread, seeds, obs, &mut objective, rng)
    }

    /// The frame's observation around the solution `around`.
    fn observation(
        &mut self,
        depth: &DepthFrame,
        joints_2d: &[Option<Point2<f32>>; 13],
        joints_3d: &[Option<Point3<f32>>; 13],
        around: &State,
        z_ref: f32,
    ) -> Result<Observation> {
        let k = self.calibration.intrinsics;
        let pose = state_pose(around).expect("a tracked state has a quaternion");
        self.scorer.posed_vertices(&pose, &mut self.vertices);
        let step = (self.vertices.len() / 2000).max(1);
        let model_box = PixelBox::of(
            self.vertices
                .iter()
                .step_by(step)
                .filter_map(|p| k.project(p))
                .map(|q| (q.x, q.y)),
        );
        let det_box = PixelBox::of(joints_2d.iter().flatten().map(|p| (p.x, p.y))).map(|b| {
            // Joints are inside the silhouette: grow by the head above the neck and the feet
            // below the ankles.
            let m = 0.15 * b.height().max(40.0);
            PixelBox {
                min: (b.min.0 - m, b.min.1 - m),
                max: (b.max.0 + m, b.max.1 + m),
            }
        });
        let b = match (model_box, det_box) {
            (Some(a), Some(b)) => a.union(b),
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => PixelBox {
                min: (0.0, 0.0),
                max: (k.width as f32 - 1.0, k.height as f32 - 1.0),
            },
        };
        let target: DepthTarget = depth_target(
            depth,
            &self.calibration,
            b,
            if around[2] > 0.0 { around[2] } else { z_ref },
            self.floor.as_ref(),
            &self.options.observation,
        )?;
        Ok(Observation {
            intrinsics: k,
            joints_2d_px: *joints_2d,
            joints_3d_mm: *joints_3d,
            target,
            detected: joints_2d.iter().flatten().count(),
        })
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

/// One swarm's answer and the observation it was scored on.
struct Solved {
    best: State,
    pose: Pose,
    joints: EvalJoints,
    score: Score,
    obs: Observation,
    box_px: PixelBox,
    evaluations: usize,
}

/// The image area the observation's tile covers.
fn viewport_box(obs: &Observation) -> PixelBox {
    let v = obs.target.view.viewport();
    PixelBox {
        min: (v.x0 as f32, v.y0 as f32),
        max: ((v.x0 + v.width) as f32, (v.y0 + v.height) as f32),
    }
}

#[allow(clippy::too_many_arguments)]
fn run_pso(
    pso: &PsoOptions,
    bounds: &Bounds,
    centre: &State,
    spread: &State,
    seeds: &[State],
    obs: &Observation,
    objective: &mut Objective<'_>,
    rng: &mut ChaCha8Rng,
) -> pso::Outcome {
    let mut poses: Vec<Pose> = Vec::with_capacity(pso.particles);
    let mut scores: Vec<Score> = Vec::with_capacity(pso.particles);
    let fallback =
        state_pose(centre).unwrap_or(Pose::rest(Vector3::zeros(), UnitQuaternion::identity()));
    pso::minimise(pso, bounds, centre, spread, seeds, rng, |xs, out| {
        poses.clear();
        poses.extend(xs.iter().map(|x| state_pose(x).unwrap_or(fallback)));
        scores.resize(xs.len(), Score::default());
        objective.evaluate(&poses, obs, &mut scores);
        for (o, s) in out.iter_mut().zip(&scores) {
            *o = s.total;
        }
    })
}

/// The base joint (shoulder, hip) and the end joints (evaluation indices) of each of
/// [`LIMBS`]; the head and spine have none.
const LIMB_JOINTS: [Option<(usize, [usize; 2])>; 6] = [
    None,
    None,
    Some((4, [5, 6])),
    Some((1, [2, 3])),
    Some((10, [11, 12])),
    Some((7, [8, 9])),
];

/// How near the image border (px) a limb's base joint must be for the limb to have left the
/// image rather than merely been put outside it by a wrong solution.
const BORDER_PX: f32 = 48.0;

/// Which of [`LIMBS`] have left the image: in the previous solution (`reference`, pixels) the
/// limb's base joint is at the image border and its end joints outside the image, and no end
/// joint is detected.
pub fn unseen_limbs(
    joints_2d: &[Option<Point2<f32>>; 13],
    reference: Option<&[Option<Point2<f32>>; 13]>,
    width: u32,
    height: u32,
) -> [bool; LIMBS.len()] {
    let Some(r) = reference else {
        return [false; LIMBS.len()];
    };
    let (w, h) = (width as f32, height as f32);
    let within = |p: &Option<Point2<f32>>, m: f32| {
        p.is_some_and(|p| p.x < m || p.y < m || p.x >= w - m || p.y >= h - m)
    };
    std::array::from_fn(|limb| {
        LIMB_JOINTS[limb].is_some_and(|(base, ends)| {
            within(&r[base], BORDER_PX)
                && ends
                    .iter()
                    .all(|&j| joints_2d[j].is_none() && within(&r[j], 0.0))
        })
    })
}

/// The angles of limb `limb` (index into [`LIMBS`]) that move only joints nobody detected: all
/// of them without the middle and end joint, the [`OUTER`] ones without the end joint.
fn undetected_angles(limb: usize, joints_2d: &[Option<Point2<f32>>; 13]) -> &'static [usize] {
    let Some((_, [middle, end])) = LIMB_JOINTS[limb] else {
        return &[];
    };
    match (joints_2d[middle].is_some(), joints_2d[end].is_some()) {
        (_, true) => &[],
        (true, false) => OUTER[limb],
        (false, false) => LIMBS[limb],
    }
}

/// The angles of each of [`LIMBS`] that move only its end joint (wrist, ankle) and not its
/// middle one (elbow, knee): the twist of the upper limb, the elbow or knee, the ankle.
const OUTER: [&[usize]; 6] = [
    &[],
    &[],
    &[11, 15],
    &[14, 16],
    &[19, 23, 25, 26],
    &[22, 24, 27, 28],
];

/// The relaxed standing pose's angles: straight, the arms halfway down (a fair middle between
/// a T-pose and at the side).
const RELAXED: [f32; ANGLE_COUNT] = {
    let mut a = [0.0; ANGLE_COUNT];
    a[10] = 0.9;
    a[13] = 0.9;
    a
};

/// How far in front of its shoulder a lifted elbow or wrist may be before it counts as hidden.
const HIDDEN_MARGIN_MM: f32 = 150.0;

/// The arms among [`LIMBS`]: refitted to their joints every frame.
const ARMS: [usize; 2] = [2, 3];
/// Budget and 2D share of the joints-only refit of one limb (forward kinematics only).
const LIMB_PARTICLES: usize = 32;
const LIMB_GENERATIONS: usize = 30;
const LIMB_ALPHA: f32 = 0.9;
/// 2D share of the joint term in the second fit of a (re)initialisation: there the lifted
/// joints decide on which side of the body each limb lies, which the image cannot tell.
pub const INIT_DEPTH_ALPHA: f32 = 0.8;

/// A limb pair's detections are put back only when its two sides lie this share of the
/// person's image height apart in the last solution (per joint, `observation::unswap_limbs`):
/// 0.08 is 24 px, about 24 cm, for a person 300 px tall, ten times what a limb moves between
/// frames at walking speed, and side-on arms closer than that gain nothing from a swap.
const UNSWAP_GAIN: f32 = 0.08;

/// Frames in a row a limb pair is put back at most: the simulated detector and BlazePose
/// swap for one to three frames; a longer run more likely says the last solution had the sides
/// wrong, and the detections are followed again.
pub const UNSWAP_MAX_FRAMES: usize = 5;

/// Angles (indices into the 29) that twist a limb about its own axis.
const TWISTS: [usize; 6] = [9, 12, 17, 20, 26, 28];

/// The pose a state stands for (its quaternion normalised); `None` for a zero quaternion.
/// Whether a pixel lies outside the depth image.
fn outside_image(p: &Point2<f32>, k: &Intrinsics) -> bool {
    p.x < 0.0 || p.y < 0.0 || p.x >= k.width as f32 || p.y >= k.height as f32
}

pub fn state_pose(s: &State) -> Option<Pose> {
    Pose::from_vector(s).ok()
}

/// The state with a unit quaternion whose w is not negative, so that successive solutions (and
/// the bounds around them) stay in one hemisphere.
fn canonical(mut s: State) -> State {
    let n = (s[3] * s[3] + s[4] * s[4] + s[5] * s[5] + s[6] * s[6]).sqrt();
    if n > 1e-6 {
        let sign = if s[6] < 0.0 { -1.0 } else { 1.0 };
        for v in &mut s[3..7] {
            *v *= sign / n;
        }
    }
    s
}

/// The median depth under the detected joints (the subject's distance before any solution).
fn median_depth_at(joints: &[Option<Point2<f32>>; 13], depth: &DepthFrame) -> Option<f32> {
    let mut z: Vec<f32> = joints
        .iter()
        .flatten()
        .filter_map(|p| {
            let (u, v) = (p.x.round(), p.y.round());
            if u < 0.0 || v < 0.0 || u >= depth.width as f32 || v >= depth.height as f32 {
                return None;
            }
            let d = depth.at(u as u32, v as u32);
            (d > 0.0).then_some(d)
        })
        .collect();
    if z.is_empty() {
        return None;
    }
    let mid = z.len() / 2;
    let (_, m, _) = z.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

/// The floor plane from one frame's depth (static camera: found once per sequence); `None` when
/// no plane below the camera holds a tenth of the readings.
pub fn estimate_floor(depth: &DepthFrame, calibration: &Calibration) -> Option<Plane> {
    let k = &calibration.intrinsics;
    let mut points = Vec::new();
    for v in (0..depth.height).step_by(2) {
        for u in (0..depth.width).step_by(2) {
            let d = depth.at(u, v);
            if d > 0.0 {
                points.push(k.backproject(u as f32, v as f32, d));
            }
        }
    }
    let plane = fit_floor(&points).ok()?;
    // A floor holds a good share of the lower image; otherwise it is some other plane.
    let inliers = points
        .iter()
        .filter(|p| plane.signed_distance(p).abs() < 20.0)
        .count();
    (inliers * 10 >= points.len()).then_some(plane)
}
