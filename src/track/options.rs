//! What tunes the tracker, with the method's defaults, and the check that refuses settings
//! that cannot work.

use super::gpu::Device;
use super::objective::Weights;
use super::observation::ObservationOptions;
use super::pso::PsoOptions;
use crate::body::human::Pose;
use crate::body::skinning::Blend;
use crate::render::MAX_TILE;

/// Everything that tunes the tracker; the defaults are the method's.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackOptions {
    pub pso: PsoOptions,
    pub weights: Weights,
    pub observation: ObservationOptions,
    pub blend: Blend,
    pub seed: u64,
    /// How many past solutions join each frame's swarm.
    pub history: usize,
    /// Initial spread of the particles around the previous solution.
    pub root_spread_mm: f32,
    pub quat_spread: f32,
    pub angle_spread_rad: f32,
    /// How far the root may move from the previous solution within one frame (mm).
    pub root_bound_mm: f32,
    /// A solution whose E_J2D exceeds this share of the detected person's height is lost: the
    /// next frame starts again from the detections.
    pub loss_fraction: f32,
    /// Consecutive frames that must fail the loss test before the track counts as lost.
    pub loss_frames: usize,
    /// A solution whose E_D exceeds this multiple of the track's recent E_D (the median over
    /// the last [`DEPTH_BASELINE_FRAMES`](super::tracker::DEPTH_BASELINE_FRAMES) frames that
    /// passed) fails the loss test too (0: the joints alone decide). A body turned or shifted
    /// so that its joints still fit the 2D detections explains the depth far worse: a quarter
    /// turn forced on the soak's walk kept E_J2D under the joints' bar for 25 frames while E_D
    /// stayed at 2.1-4.7 times its level before; the clean frames of the same runs stayed
    /// under 1.7 times it except for single frames and the turns where the track had already
    /// gone astray (1.6-2.1). Fitted on the soak's own synthetic frames.
    pub depth_loss_ratio: f32,
    /// A smaller rise that holds: E_D above this many times its level for
    /// [`DEPTH_DRIFT_FRAMES`](super::tracker::DEPTH_DRIFT_FRAMES) frames in a row fails the
    /// loss test too (0: off). A wrong pose the swarm half corrects (the soak's squat: the
    /// pelvis left 55 degrees turned, the spine twisted back to fit the shoulders, the legs
    /// 60-100 mm off) sits at 1.8-2.05 times the level for 20 frames, under the bar above for
    /// all but single frames. Fitted on the soak's own synthetic frames; it never fires on
    /// the validation sequences (their outputs unchanged).
    pub depth_drift_ratio: f32,
    /// Budget of the joints-only fit that (re)initialises from the detections.
    pub init_particles: usize,
    pub init_generations: usize,
    /// Start from this pose instead of the detections (the first frame still checks it).
    pub initial_pose: Option<Pose>,
    /// Find the floor in the first frame and treat it as known background.
    pub floor: bool,
    /// Which implementation renders and scores the hypotheses.
    pub device: Device,
    /// Seed each frame's swarm with every arm refitted to its detected joints alone.
    pub limb_refit: bool,
    /// Hold the angles of a limb that has left the image (nothing observes it).
    pub hold_unseen_limbs: bool,
    /// Stop reporting (and reset) once the subject has left the picture: no detection and the
    /// last solution's torso outside the image.
    pub drop_out_of_view: bool,
    /// Ignore the lifted depth of an elbow or wrist that lies well in front of its shoulder
    /// in the previous solution: most likely the body in front of a hidden arm.
    pub hidden_joint_gate: bool,
    /// Turn a fresh start's root guess by how much the image foreshortens the shoulders and
    /// hips (`init::guess_root`), not only by their lifted depths, which side-on read the near
    /// side's surface for both.
    pub foreshortened_start: bool,
    /// Turn a side-on root guess half round when the face and feet detections (nose ahead of
    /// the ears, toes ahead of the heels) say it faces the other way.
    pub facing_cue: bool,
    /// When a fresh start's shoulders and hips give no left-right vector (side-on, the far
    /// ones hidden or lifted onto the near side), face the root guess along a clear facing cue
    /// instead of having none, which leaves a re-initialisation with the lost solution's facing.
    pub side_on_start: bool,
    /// In a (re)initialisation, keep limbs without a detected joint in the relaxed standing
    /// pose instead of fitting them to nothing.
    pub rest_undetected_limbs: bool,
    /// Perturb only the limbs whose end joint is detected (and the head and spine): an unseen
    /// limb lies in a flat part of the objective, where a perturbation only makes it drift.
    pub perturb_seen_limbs_only: bool,
    /// After a loss, fit the detections twice, from the detected root and from the lost
    /// solution's own root, and keep the one the full objective prefers: a side-on person's
    /// detected facing is often a quarter turn off, and the lost solution mostly had the torso
    /// right and only a limb wrong.
    pub reinit_keeps_track: bool,
    /// After a loss, also continue the lost track, and keep the re-initialisation only when
    /// the full objective says it explains the frame better.
    pub reinit_competes: bool,
    /// In a (re)initialisation, also fit the joints with the lifted 3D joints weighted up
    /// (2D share [`INIT_DEPTH_ALPHA`](super::tracker::INIT_DEPTH_ALPHA)), and start from whichever fit the full objective prefers.
    pub init_depth_fit: bool,
    /// Seed each frame's swarm with each arm mirrored in depth about its shoulder (the branch
    /// the image cannot tell apart: reaching towards the camera or as far behind the body), and
    /// after a (re)initialisation solve the frame again from each arm mirrored, keeping it when
    /// the arm changed sides and the full objective prefers it.
    pub mirror_arms: bool,
    /// In a (re)initialisation, also start from the detections with the arms' left and right
    /// exchanged, then the legs' (on top of the labels kept so far), and keep each exchange
    /// whose start explains the frame better: while tracking a swap is told from the last
    /// solution (`unswap_limbs`), a fresh start has none, and a detector that swaps a side-on
    /// person's arms in the first frame set the upper body turned round on a right pelvis
    /// (unseen u5: shoulders 190-300 mm off for 17-35 frames); swapped legs crossed the legs
    /// and turned the pelvis (100-120 mm mean joint error in the legs' test).
    pub swapped_start: bool,
    /// While tracking, put back a limb pair (arms, legs) whose detections have left and right
    /// exchanged against the last solution (`observation::unswap_limbs`), for up to
    /// [`UNSWAP_MAX_FRAMES`](super::tracker::UNSWAP_MAX_FRAMES) frames in a row.
    pub unswap_limbs: bool,
    /// While tracking, an arm or leg with none of its three joints detected keeps its elbow and
    /// wrist (knee and ankle) where the last solution had them, as detections in 2D and 3D (so
    /// does an undetected one of those that the last solution has outside the image):
    /// with nothing observing it the limb lies in a flat part of the objective, and the swarm
    /// swings it anywhere the depth term allows, half a metre in a frame.
    pub carry_undetected_limbs: bool,
}

impl Default for TrackOptions {
    fn default() -> Self {
        TrackOptions {
            pso: PsoOptions::default(),
            weights: Weights::default(),
            observation: ObservationOptions::default(),
            blend: Blend::Linear,
            seed: 1,
            history: 5,
            root_spread_mm: 60.0,
            quat_spread: 0.05,
            angle_spread_rad: 0.3,
            root_bound_mm: 400.0,
            loss_fraction: 0.05,
            loss_frames: 3,
            depth_loss_ratio: 2.0,
            depth_drift_ratio: 1.5,
            init_particles: 128,
            init_generations: 60,
            initial_pose: None,
            floor: true,
            device: Device::Cpu,
            limb_refit: true,
            hold_unseen_limbs: true,
            hidden_joint_gate: true,
            foreshortened_start: true,
            drop_out_of_view: true,
            facing_cue: true,
            side_on_start: true,
            rest_undetected_limbs: true,
            perturb_seen_limbs_only: false,
            reinit_keeps_track: true,
            reinit_competes: true,
            init_depth_fit: true,
            mirror_arms: true,
            swapped_start: true,
            unswap_limbs: true,
            carry_undetected_limbs: true,
        }
    }
}

impl TrackOptions {
    /// Refuses settings that cannot work, naming the field (`weights.w_depth`): the command
    /// line maps it to its flag.
    pub fn validate(&self) -> Result<(), InvalidOption> {
        let bad = |field, problem: String| Err(InvalidOption { field, problem });
        let p = &self.pso;
        if p.particles < 2 {
            return bad(
                "pso.particles",
                format!("the PSO needs at least 2 particles (got {})", p.particles),
            );
        }
        if p.generations < 1 {
            return bad(
                "pso.generations",
                format!(
                    "the PSO needs at least 1 generation (got {})",
                    p.generations
                ),
            );
        }
        if !(0.0..=1.0).contains(&p.perturb_until) {
            return bad(
                "pso.perturb_until",
                format!("must be a share within 0..1 (got {})", p.perturb_until),
            );
        }
        let w = &self.weights;
        for (field, v) in [
            ("weights.w_depth", w.w_depth),
            ("weights.w_joints", w.w_joints),
            ("weights.alpha", w.alpha),
        ] {
            if !v.is_finite() || v < 0.0 {
                return bad(field, format!("must be a finite number >= 0 (got {v})"));
            }
        }
        if w.alpha > 1.0 {
            return bad(
                "weights.alpha",
                format!("must be within 0..1 (got {})", w.alpha),
            );
        }
        if w.w_depth == 0.0 && w.w_joints == 0.0 {
            return bad(
                "weights.w_depth",
                "the depth and joint weights are both 0: nothing to optimise".into(),
            );
        }
        let r = self.depth_loss_ratio;
        if !(r == 0.0 || r.is_finite() && r > 1.0) {
            return bad(
                "depth_loss_ratio",
                format!("must be 0 (off) or a finite number > 1 (got {r})"),
            );
        }
        let r = self.depth_drift_ratio;
        if !(r == 0.0 || r.is_finite() && r > 1.0) {
            return bad(
                "depth_drift_ratio",
                format!("must be 0 (off) or a finite number > 1 (got {r})"),
            );
        }
        let t = &self.observation;
        if !(8..=MAX_TILE).contains(&t.tile_w) || !(8..=MAX_TILE).contains(&t.tile_h) {
            return bad(
                "observation.tile",
                format!(
                    "{}x{} is outside 8..{MAX_TILE} px a side",
                    t.tile_w, t.tile_h
                ),
            );
        }
        Ok(())
    }
}

/// A tracker setting that cannot work. Typed so that a front end can name the setting its own
/// way (the command line by its flag) and a caller can tell which one to change.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InvalidOption {
    /// The field as `TrackOptions` spells it, through its sub-structs (`pso.particles`).
    pub field: &'static str,
    pub problem: String,
}

impl std::fmt::Display for InvalidOption {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.problem)
    }
}

impl std::error::Error for InvalidOption {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_valid() {
        assert_eq!(TrackOptions::default().validate(), Ok(()));
    }

    #[test]
    fn a_setting_that_cannot_work_names_its_field() {
        let field = |edit: fn(&mut TrackOptions)| {
            let mut o = TrackOptions::default();
            edit(&mut o);
            o.validate().unwrap_err().field
        };
        assert_eq!(field(|o| o.pso.particles = 1), "pso.particles");
        assert_eq!(field(|o| o.pso.generations = 0), "pso.generations");
        assert_eq!(field(|o| o.pso.perturb_until = 1.5), "pso.perturb_until");
        assert_eq!(field(|o| o.weights.w_joints = f32::NAN), "weights.w_joints");
        assert_eq!(field(|o| o.weights.alpha = 1.2), "weights.alpha");
        assert_eq!(
            field(|o| {
                o.weights.w_depth = 0.0;
                o.weights.w_joints = 0.0
            }),
            "weights.w_depth"
        );
        assert_eq!(field(|o| o.observation.tile_w = 4), "observation.tile");
        assert_eq!(field(|o| o.depth_loss_ratio = 0.5), "depth_loss_ratio");
        assert_eq!(
            field(|o| o.depth_drift_ratio = f32::NAN),
            "depth_drift_ratio"
        );
    }
}
