//! One frame's swarm: seeds, bounds, the PSO over the hybrid objective, and the observation it
//! is scored on.

use super::limbs::*;
use crate::body::human::Pose;
use crate::body::pose::{Limb, PoseVec};
use crate::io::depth::DepthFrame;
use crate::io::openpose::Detections;
use crate::track::objective::{Objective, Score};
use crate::track::observation::{
    DepthTarget, Observation, PixelBox, depth_target, lift_joints, pick_person,
};
use crate::track::pso::{self, Bounds, PsoOptions};
use anyhow::Result;
use nalgebra::{Point2, Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{FrameInput, Solved, Tracker};

impl Tracker {
    /// One frame's swarm around `centre`: seeds, bounds, the PSO, and the best pose's score.
    /// `fresh`: a (re)initialised start, far from converged (twice the generations, no
    /// history).
    pub(super) fn solve(
        &mut self,
        frame: &FrameInput<'_>,
        centre: PoseVec,
        runners_up: &[PoseVec],
        fresh: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<Solved> {
        let obs = self.observation_for(frame, &centre)?;
        let box_px = viewport_box(&obs);
        let mut seeds = self.seed_swarm(frame, &centre, runners_up, fresh, &obs, rng);
        let bounds = self.bound_swarm(frame, &centre, seeds.root_spread_mm);
        let spread = self.spread_swarm(seeds.root_spread_mm);
        self.fill_swarm(&mut seeds.poses, &centre, &spread, rng);
        let pso_options = self.swarm_options(frame, fresh);
        let out = self.optimise(
            &pso_options,
            &bounds,
            &centre,
            &spread,
            &seeds.poses,
            &obs,
            rng,
        );
        let evaluations = seeds.evaluations + out.evaluations;
        let best = out.best.canonical();
        let pose = best
            .pose()
            .expect("PSO keeps the quaternion away from zero");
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

    /// The swarm's chosen particles: the previous solution, the last few, the previous moved
    /// onto the detected root and turned to the detected facing, and each arm refitted or
    /// mirrored in depth.
    fn seed_swarm(
        &mut self,
        frame: &FrameInput<'_>,
        centre: &PoseVec,
        runners_up: &[PoseVec],
        fresh: bool,
        obs: &Observation,
        rng: &mut ChaCha8Rng,
    ) -> Seeds {
        let centre = *centre;
        let joints_3d = frame.joints_3d;
        let mut evaluations = 0;
        let mut seeds: Vec<PoseVec> = vec![centre];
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
            if q.iter()
                .zip(centre.quat_xyzw())
                .map(|(a, b)| a * b)
                .sum::<f32>()
                < 0.0
            {
                q = q.map(|v| -v);
            }
            let mut moved = centre;
            moved.set_root_mm(&g.pelvis_mm);
            let mut turned = centre;
            *turned.quat_xyzw_mut() = q;
            let mut both = moved;
            *both.quat_xyzw_mut() = q;
            seeds.extend([moved, turned, both]);
            for (d, s) in root_spread.iter_mut().enumerate() {
                *s = s.max(1.2 * (g.pelvis_mm[d] - centre.root_mm()[d]).abs());
            }
        }
        // Each arm refitted to its detected joints alone, over the whole range of its angles:
        // a way out of a twist branch that puts the forearm at the wrong depth (which the
        // clamped depth term cannot see once it is 300 mm off).
        if self.options.limb_refit && frame.detected > 0 {
            let mut both = centre;
            let mut refitted = 0;
            for limb in Limb::ARMS {
                // Without a lifted elbow or wrist (hidden, or not detected) the depth branch has
                // nothing to choose it, and a fit to the 2D detections alone only adds noise.
                let lifted = limb
                    .joints()
                    .is_some_and(|(_, ends)| ends.iter().any(|&j| joints_3d[j].is_some()));
                if !lifted {
                    continue;
                }
                let (fit, n) = self.refit_limb(&centre, limb, obs, rng);
                evaluations += n;
                for &a in limb.angles() {
                    both.angles_mut()[a] = fit.angles()[a];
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
                let pose = centre.pose().expect("canonical state");
                let joints = self.scorer.joints(&pose);
                for limb in Limb::ARMS {
                    let (m, n) = self.mirror_arm(&centre, &joints, limb, obs, rng);
                    evaluations += n;
                    seeds.push(m);
                }
            }
        }
        Seeds {
            poses: seeds,
            root_spread_mm: root_spread,
            evaluations,
        }
    }

    /// The search space around `centre`: the root within the spread the seeds needed, the
    /// angles within their limits, and a limb that has left the image held where it was.
    fn bound_swarm(
        &self,
        frame: &FrameInput<'_>,
        centre: &PoseVec,
        root_spread: [f32; 3],
    ) -> Bounds {
        let k = self.calibration.intrinsics;
        let joints_2d = frame.joints_2d;
        let bound = root_spread.map(|s| s.max(self.options.root_bound_mm));
        let mut bounds = Bounds::around(centre, bound, 3.0 * self.options.quat_spread);
        // A limb that has left the image (its undetected end joints project outside it) has
        // nothing to fit: no depth, no detection. Left free, the swarm moves it at random, and
        // over frames it wanders off (a leg raised a metre outside the picture); held, it
        // stays where it was last seen until it comes back.
        let unseen = if self.options.hold_unseen_limbs {
            unseen_limbs(joints_2d, frame.reference, k.width, k.height)
        } else {
            [false; Limb::COUNT]
        };
        for limb in Limb::ALL.into_iter().filter(|l| unseen[l.index()]) {
            for &a in limb.angles() {
                bounds.hold_angle(a, centre.angles()[a]);
            }
        }
        bounds
    }

    /// How far the random particles range from the centre in each dimension.
    fn spread_swarm(&self, root_spread: [f32; 3]) -> PoseVec {
        let mut spread = PoseVec::splat(self.options.angle_spread_rad);
        *spread.root_mm_mut() = root_spread;
        spread.quat_xyzw_mut().fill(self.options.quat_spread);
        spread
    }

    /// The rest of the swarm, up to the particle budget: the previous solution jittered a
    /// little everywhere and a lot in one limb (or in the root), so each particle explores one
    /// part of the body while the rest stays where it fits.
    /// note: fully random particles in 36 dimensions are almost all far worse than the
    /// previous solution, and 20 generations cannot bring them back.
    fn fill_swarm(
        &self,
        seeds: &mut Vec<PoseVec>,
        centre: &PoseVec,
        spread: &PoseVec,
        rng: &mut ChaCha8Rng,
    ) {
        while seeds.len() < self.options.pso.particles {
            let mut p = *centre;
            for (x, s) in p.0.iter_mut().zip(&spread.0) {
                *x += 0.15 * s * (2.0 * rng.random::<f32>() - 1.0);
            }
            // One limb, or (one chance more) the placement of the whole body.
            match Limb::ALL.get(rng.random_range(0..=Limb::COUNT)) {
                Some(limb) => {
                    for &a in limb.angles() {
                        let s = spread.angles()[a];
                        p.angles_mut()[a] += s * (2.0 * rng.random::<f32>() - 1.0);
                    }
                }
                None => {
                    for (x, s) in p.placement_mut().iter_mut().zip(spread.placement()) {
                        *x += s * (2.0 * rng.random::<f32>() - 1.0);
                    }
                }
            }
            seeds.push(p);
        }
    }

    /// The frame's PSO settings: perturbations only of limbs with detections, twice the
    /// generations for a fresh start.
    fn swarm_options(&self, frame: &FrameInput<'_>, fresh: bool) -> PsoOptions {
        let joints_2d = frame.joints_2d;
        let mut pso_options = self.options.pso;
        if self.options.perturb_seen_limbs_only {
            pso_options.perturb_limbs = Limb::ALL
                .into_iter()
                .filter(|&l| undetected_angles(l, joints_2d).is_empty())
                .fold(0u8, |m, l| m | l.bit());
        }
        if fresh {
            // A fresh start is far from converged: give it twice the generations.
            pso_options.generations *= 2;
        }
        pso_options
    }

    /// Whether `fresh` explains the frame better than `kept`: both scored by the full
    /// objective on the observations around each of them (the box and the depth band follow
    /// the solution, so one observation alone favours the pose it was built around), the
    /// totals added.
    pub(super) fn better(
        &mut self,
        frame: &FrameInput<'_>,
        fresh: &Solved,
        kept: &Solved,
    ) -> Result<bool> {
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
    pub(super) fn observation_for(
        &mut self,
        frame: &FrameInput<'_>,
        around: &PoseVec,
    ) -> Result<Observation> {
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
        let centre = PoseVec::from(around).canonical();
        let j = self.scorer.joints(around).map(|p| k.project(&p));
        let opts = self.options.observation;
        let joints_2d = detections
            .and_then(|d| pick_person(d, color_scale, opts.min_confidence, Some(&j)))
            .unwrap_or([None; 13]);
        let z_mm = centre.root_mm()[2];
        let joints_3d = lift_joints(&joints_2d, depth, &k, Some(z_mm), opts.depth_band_mm);
        let obs = self.observation(depth, &joints_2d, &joints_3d, &centre, z_mm)?;
        let mut objective = Objective::new(self.scorer.as_mut(), self.options.weights);
        let mut out = vec![Score::default(); poses.len()];
        objective.evaluate(poses, &obs, &mut out);
        Ok(out)
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn optimise(
        &mut self,
        pso: &PsoOptions,
        bounds: &Bounds,
        centre: &PoseVec,
        spread: &PoseVec,
        seeds: &[PoseVec],
        obs: &Observation,
        rng: &mut ChaCha8Rng,
    ) -> pso::Outcome {
        let mut objective = Objective::new(self.scorer.as_mut(), self.options.weights);
        run_pso(pso, bounds, centre, spread, seeds, obs, &mut objective, rng)
    }

    /// The frame's observation around the solution `around`.
    pub(super) fn observation(
        &mut self,
        depth: &DepthFrame,
        joints_2d: &[Option<Point2<f32>>; 13],
        joints_3d: &[Option<Point3<f32>>; 13],
        around: &PoseVec,
        z_ref: f32,
    ) -> Result<Observation> {
        let k = self.calibration.intrinsics;
        let pose = around.pose().expect("a tracked state has a quaternion");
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
            match around.root_mm()[2] {
                z if z > 0.0 => z,
                _ => z_ref,
            },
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

/// The particles chosen before the random ones, the root spread they call for (mm), and what
/// choosing them cost in evaluations.
struct Seeds {
    poses: Vec<PoseVec>,
    root_spread_mm: [f32; 3],
    evaluations: usize,
}

/// The image area the observation's tile covers.
pub(super) fn viewport_box(obs: &Observation) -> PixelBox {
    let v = obs.target.view.viewport();
    PixelBox {
        min: (v.x0 as f32, v.y0 as f32),
        max: ((v.x0 + v.width) as f32, (v.y0 + v.height) as f32),
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn run_pso(
    pso: &PsoOptions,
    bounds: &Bounds,
    centre: &PoseVec,
    spread: &PoseVec,
    seeds: &[PoseVec],
    obs: &Observation,
    objective: &mut Objective<'_>,
    rng: &mut ChaCha8Rng,
) -> pso::Outcome {
    let mut poses: Vec<Pose> = Vec::with_capacity(pso.particles);
    let mut scores: Vec<Score> = Vec::with_capacity(pso.particles);
    let fallback = centre
        .pose()
        .unwrap_or(Pose::rest(Vector3::zeros(), UnitQuaternion::identity()));
    pso::minimise(pso, bounds, centre, spread, seeds, rng, |xs, out| {
        poses.clear();
        poses.extend(xs.iter().map(|x| x.pose().unwrap_or(fallback)));
        scores.resize(xs.len(), Score::default());
        objective.evaluate(&poses, obs, &mut scores);
        for (o, s) in out.iter_mut().zip(&scores) {
            *o = s.total;
        }
    })
}
