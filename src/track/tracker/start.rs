//! Starting from the detections: the joints-only fits of a (re)initialisation, the limb
//! refits, and each arm tried mirrored in depth.

use super::limbs::*;
use super::solve::run_pso;
use crate::body::human::Pose;
use crate::body::pose::{ANGLE_LIMITS, Limb, PoseVec};
use crate::render::EvalJoints;
use crate::track::init::RootGuess;
use crate::track::objective::{Objective, Score};
use crate::track::observation::Observation;
use crate::track::pso::{Bounds, PsoOptions};
use anyhow::Result;
use nalgebra::{Point3, UnitQuaternion};
use rand_chacha::ChaCha8Rng;

use super::{FrameInput, Solved, Tracker};

impl Tracker {
    /// A fresh start on `frame`: the (re)initialisation's fit, its solve, and each arm tried
    /// mirrored in depth. `None`: nothing to start from.
    pub(super) fn start_fresh(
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
            for limb in Limb::ARMS {
                let (mirrored, n) =
                    self.mirror_arm(&fresh.best, &fresh.joints, limb, &fresh.obs, rng);
                evaluations += n;
                let other = self.solve(frame, mirrored, &[fresh.best], true, rng)?;
                evaluations += other.evaluations;
                // Only a real change of branch counts: the second solve alone, from a good
                // start, beats the first anywhere.
                let side = |j: &EvalJoints| {
                    limb.joints()
                        .map_or(0.0, |(s, [_, w])| (j[w].z - j[s].z).signum())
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
    pub(super) fn reinitialise(
        &mut self,
        frame: &FrameInput<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Option<PoseVec>, Vec<PoseVec>, usize)> {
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
                .map(|s| s.pose().expect("canonical state"))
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

    /// `start` with one arm refitted to its elbow and wrist mirrored in
    /// depth about its shoulder, each along its own camera ray (so it projects where it did):
    /// an arm reaching towards the camera and one reaching as far behind the body look alike in
    /// the image, and where the detection's lifted depth reads the chest beside a forearm (a
    /// wrist on the silhouette's edge) the joints cannot choose; the depth term can.
    pub(super) fn mirror_arm(
        &mut self,
        start: &PoseVec,
        joints: &EvalJoints,
        limb: Limb,
        obs: &Observation,
        rng: &mut ChaCha8Rng,
    ) -> (PoseVec, usize) {
        let Some((shoulder, ends)) = limb.joints() else {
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

    /// The state a (re)initialisation starts from: the detected root with the previous angles,
    /// or a relaxed standing pose.
    pub(super) fn initial_state(&self, guess: Option<&RootGuess>) -> Option<PoseVec> {
        let mut s = match self.previous {
            Some(p) => p,
            None => {
                let mut s = PoseVec::ZERO;
                s.set_orientation(&UnitQuaternion::identity());
                *s.angles_mut() = RELAXED;
                s
            }
        };
        match guess {
            Some(g) => {
                s.set_root_mm(&g.pelvis_mm);
                s.set_orientation(&g.orientation);
            }
            None if self.previous.is_none() => return None,
            None => {}
        }
        Some(s.canonical())
    }

    /// A joints-only fit over the whole range of every angle: cheap (no rendering), so it can
    /// afford a large swarm, and it puts the limbs where the detections are.
    pub(super) fn fit_joints(
        &mut self,
        start: &PoseVec,
        obs: &Observation,
        alpha: f32,
        rng: &mut ChaCha8Rng,
    ) -> (PoseVec, usize) {
        let pso = PsoOptions {
            particles: self.options.init_particles,
            generations: self.options.init_generations,
            ..self.options.pso
        };
        // The facing comes from the lifted torso; the joints-only fit cannot see a lean towards
        // the camera, so it may not turn far from it.
        let mut bounds = Bounds::around(start, [300.0; 3], 0.12);
        let mut centre = *start;
        let mut spread = PoseVec::ZERO;
        spread.root_mm_mut().fill(150.0);
        spread.quat_xyzw_mut().fill(0.05);
        // Around the standing pose, wide for the swings the joints reveal, narrow for the
        // twists about a limb's own axis, which joint positions hardly constrain (a wide start
        // there leaves limbs twisted and bent the wrong way).
        for (i, &(lo, hi)) in ANGLE_LIMITS.iter().enumerate() {
            centre.angles_mut()[i] = 0.0f32.clamp(lo, hi);
            spread.angles_mut()[i] = if TWISTS.contains(&i) {
                0.3
            } else {
                (0.5 * (hi - lo)).min(1.2)
            };
        }
        // A limb without a detected joint has nothing to fit here: left free, the swarm puts
        // it anywhere (a leg a metre behind the body), and the depth term cannot always undo
        // that (the leg behind the other one, or outside the image).
        if self.options.rest_undetected_limbs {
            for limb in Limb::ALL {
                for &a in undetected_angles(limb, &obs.joints_2d_px) {
                    centre.angles_mut()[a] = RELAXED[a];
                    spread.angles_mut()[a] = 0.0;
                    bounds.hold_angle(a, RELAXED[a]);
                }
            }
        }
        // Keep the start and its T-pose among the particles.
        let mut t_pose = *start;
        t_pose.angles_mut().fill(0.0);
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
        (out.best.canonical(), out.evaluations)
    }

    /// A joints-only fit of one limb's angles, the rest of `start` held:
    /// cheap (forward kinematics only). Its start includes the twist turned half a turn either
    /// way, the branch a limb hidden in depth tends to get stuck on the wrong side of, and the
    /// lifted 3D joints count more than in the tracking objective so that they pick the depth.
    pub(super) fn refit_limb(
        &mut self,
        start: &PoseVec,
        limb: Limb,
        obs: &Observation,
        rng: &mut ChaCha8Rng,
    ) -> (PoseVec, usize) {
        let pso = PsoOptions {
            particles: LIMB_PARTICLES,
            generations: LIMB_GENERATIONS,
            perturb: false,
            ..self.options.pso
        };
        let mut bounds = Bounds::around(start, [0.0; 3], 0.0);
        let mut spread = PoseVec::ZERO;
        let mut seeds = vec![*start];
        for &a in limb.angles() {
            let (lo, hi) = ANGLE_LIMITS[a];
            bounds.free_angle(a);
            spread.angles_mut()[a] = (0.5 * (hi - lo)).min(1.2);
        }
        for &a in limb.angles() {
            if TWISTS.contains(&a) {
                for turn in [-std::f32::consts::PI, std::f32::consts::PI] {
                    let mut s = *start;
                    s.angles_mut()[a] += turn;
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
        (out.best.canonical(), out.evaluations)
    }
}
