//! The hybrid objective E(h, o) = w_D E_D + w_J E_J of the method's section 5.1.3, split so that
//! the expensive part (rendering and comparing depth) sits behind one batch interface that a CPU
//! and a GPU implementation share, while the cheap joint terms are computed here.

use super::observation::{DepthTarget, Observation, PixelClass};
use crate::body::Model;
use crate::body::human::Pose;
use crate::body::skinning::Blend;
use crate::render::{BatchRenderer, EvalJoints};
use anyhow::Result;
use nalgebra::Point3;
use rayon::prelude::*;

/// The weights and constants of the objective (defaults: the method's section 6.6.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    pub w_depth: f32,
    pub w_joints: f32,
    /// Share of the 2D joint term in E_J (the rest is the 3D term).
    pub alpha: f32,
    /// Clamp of a per-pixel depth difference (mm).
    pub clamp_mm: f32,
    /// Balance of precision (rendered pixels that no observation explains) and recall (observed
    /// pixels that no rendering explains) in the depth term.
    pub precision_recall: f32,
}

impl Default for Weights {
    fn default() -> Self {
        Weights {
            w_depth: 3.0,
            w_joints: 1.0,
            alpha: 0.97,
            clamp_mm: 300.0,
            precision_recall: 0.5,
        }
    }
}

/// What the depth comparison of one hypothesis sums up: the only numbers a renderer must return.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DepthSums {
    /// Sum of the clamped differences where both the hypothesis and the subject are seen (mm).
    pub matched_mm: f64,
    /// Pixels where both are seen.
    pub matched: u32,
    /// Rendered pixels over known background (or in front of the floor): precision misses.
    pub rendered_only: u32,
    /// Sum of how far rendered pixels stick out in front of the floor, clamped (mm).
    pub floor_mm: f64,
    /// Observed subject pixels that the hypothesis leaves uncovered: recall misses.
    pub observed_only: u32,
    /// All rendered pixels of the tile.
    pub rendered: u32,
}

impl DepthSums {
    /// E_D in mm: the clamped differences plus the clamp for every pixel one side leaves
    /// unexplained, weighted `a` (precision) and `1 - a` (recall), over the number of observed
    /// subject pixels. The normaliser is the same for every hypothesis of a frame, so rendering
    /// less of the body never lowers the score: an uncovered subject pixel costs as much as a
    /// badly matched one.
    pub fn depth_term_mm(&self, target_pixels: u32, w: &Weights) -> f32 {
        let a = w.precision_recall as f64;
        let t = w.clamp_mm as f64;
        let sum = self.matched_mm
            + a * (self.rendered_only as f64 * t + self.floor_mm)
            + (1.0 - a) * self.observed_only as f64 * t;
        (sum / target_pixels.max(1) as f64) as f32
    }
}

/// Compares one rendered tile with the target; the reference for every implementation.
pub fn compare_tile(rendered: &[f32], target: &DepthTarget, clamp_mm: f32) -> DepthSums {
    let mut s = DepthSums::default();
    for ((&r, &d), &class) in rendered.iter().zip(&target.depth_mm).zip(&target.class) {
        let seen = r > 0.0;
        s.rendered += seen as u32;
        match class {
            PixelClass::Subject => {
                if seen {
                    s.matched += 1;
                    s.matched_mm += (r - d).abs().min(clamp_mm) as f64;
                } else {
                    s.observed_only += 1;
                }
            }
            PixelClass::Background => s.rendered_only += seen as u32,
            PixelClass::Floor => {
                if seen {
                    s.floor_mm += (d - r).clamp(0.0, clamp_mm) as f64;
                }
            }
            PixelClass::Unknown => {}
        }
    }
    s
}

/// Renders and compares a batch of hypotheses against one frame's depth target: the interface
/// that the CPU renderer implements here and a GPU one can implement the same way.
pub trait DepthScorer: Send {
    /// Fills `sums[i]` and `joints[i]` (the hypothesis' 13 evaluation joints, camera frame, mm)
    /// for every `poses[i]`.
    fn score_batch(
        &mut self,
        poses: &[Pose],
        target: &DepthTarget,
        clamp_mm: f32,
        sums: &mut [DepthSums],
        joints: &mut [EvalJoints],
    );

    /// [`score_batch`](Self::score_batch), handing the joints of `poses[range]` to
    /// `while_rendering` as soon as they are known, before their depth sums are: the host
    /// computes the joint terms while a GPU renders. The default scores first, then hands all
    /// the joints over.
    fn score_batch_overlapped(
        &mut self,
        poses: &[Pose],
        target: &DepthTarget,
        clamp_mm: f32,
        sums: &mut [DepthSums],
        joints: &mut [EvalJoints],
        while_rendering: &mut dyn FnMut(std::ops::Range<usize>, &[EvalJoints]),
    ) {
        self.score_batch(poses, target, clamp_mm, sums, joints);
        while_rendering(0..poses.len(), joints);
    }

    /// The evaluation joints of one pose (forward kinematics only).
    fn joints(&mut self, pose: &Pose) -> EvalJoints;

    /// The posed model's vertices (camera frame, mm): once a frame, to place the box B.
    fn posed_vertices(&mut self, pose: &Pose, out: &mut Vec<Point3<f32>>);

    /// A short name for logs ("cpu", "gpu").
    fn name(&self) -> &'static str;

    /// The name and the hardware, for run summaries.
    fn describe(&self) -> String {
        self.name().to_string()
    }

    /// Where the GPU's time went, for a GPU implementation.
    fn gpu_timings(&self) -> Option<crate::render::gpu::GpuTimings> {
        None
    }
}

/// The CPU implementation: rayon over hypotheses, the software rasteriser into zoomed tiles.
#[derive(Debug)]
pub struct CpuScorer {
    renderer: BatchRenderer,
    tiles: Vec<f32>,
}

impl CpuScorer {
    pub fn new(model: &Model, blend: Blend) -> Result<Self> {
        Ok(CpuScorer {
            renderer: BatchRenderer::new(model)?.with_blend(blend),
            tiles: Vec::new(),
        })
    }

    pub fn renderer_mut(&mut self) -> &mut BatchRenderer {
        &mut self.renderer
    }
}

impl DepthScorer for CpuScorer {
    fn score_batch(
        &mut self,
        poses: &[Pose],
        target: &DepthTarget,
        clamp_mm: f32,
        sums: &mut [DepthSums],
        joints: &mut [EvalJoints],
    ) {
        let px = target.view.pixels();
        self.tiles.resize(poses.len() * px, 0.0);
        self.renderer
            .render_depth_batch_with_joints(poses, &target.view, &mut self.tiles, joints);
        self.tiles
            .par_chunks(px)
            .zip(sums.par_iter_mut())
            .for_each(|(tile, s)| *s = compare_tile(tile, target, clamp_mm));
    }

    fn joints(&mut self, pose: &Pose) -> EvalJoints {
        self.renderer.posed_joints(pose)
    }

    fn posed_vertices(&mut self, pose: &Pose, out: &mut Vec<Point3<f32>>) {
        self.renderer.posed_vertices(pose, out);
    }

    fn name(&self) -> &'static str {
        "cpu"
    }
}

/// Joint weights in [`crate::body::pose::EVAL_JOINTS`] order (the method's Table 5.1 column):
/// the extremities, with little surface, count most; the detector's biased hips least.
pub const JOINT_WEIGHTS: [f32; 13] = [
    1.0, // neck
    1.0, // r_shoulder
    1.4, // r_elbow
    1.8, // r_wrist
    1.0, // l_shoulder
    1.4, // l_elbow
    1.8, // l_wrist
    0.4, // r_hip
    1.4, // r_knee
    1.8, // r_ankle
    0.4, // l_hip
    1.4, // l_knee
    1.8, // l_ankle
];

/// One hypothesis' score and the terms it is made of.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Score {
    pub total: f32,
    /// E_D (mm).
    pub depth_mm: f32,
    /// E_J2D (px).
    pub joints_2d_px: f32,
    /// E_J3D (mm).
    pub joints_3d_mm: f32,
}

/// The joint terms: weighted mean distances in the image and in 3D, over the detected joints.
/// Without any detection both are 0 (the frame is tracked on depth alone).
pub fn joint_terms(joints: &EvalJoints, obs: &Observation) -> (f32, f32) {
    let k = &obs.intrinsics;
    let (mut s2, mut w2, mut s3, mut w3) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for (i, p) in joints.iter().enumerate() {
        let w = JOINT_WEIGHTS[i];
        if let Some(d) = obs.joints_2d_px[i]
            && let Some(q) = k.project(p)
        {
            s2 += w * ((q.x - d.x).powi(2) + (q.y - d.y).powi(2)).sqrt();
            w2 += w;
        }
        if let Some(d) = obs.joints_3d_mm[i] {
            s3 += w * (p - d).norm();
            w3 += w;
        }
    }
    let m2 = if w2 > 0.0 { s2 / w2 } else { 0.0 };
    let m3 = if w3 > 0.0 { s3 / w3 } else { 0.0 };
    (m2, m3)
}

/// Combines a hypothesis' depth sums and joints into its score.
pub fn score(sums: &DepthSums, joints: &EvalJoints, obs: &Observation, w: &Weights) -> Score {
    score_with_joint_terms(sums, joint_terms(joints, obs), obs, w)
}

/// [`score`] with the joint terms `(E_J2D px, E_J3D mm)` already computed.
fn score_with_joint_terms(
    sums: &DepthSums,
    (j2, j3): (f32, f32),
    obs: &Observation,
    w: &Weights,
) -> Score {
    let depth_mm = if w.w_depth != 0.0 {
        sums.depth_term_mm(obs.target.subject_pixels, w)
    } else {
        0.0
    };
    let ej = w.alpha * j2 + (1.0 - w.alpha) * j3;
    Score {
        total: w.w_depth * depth_mm + w.w_joints * ej,
        depth_mm,
        joints_2d_px: j2,
        joints_3d_mm: j3,
    }
}

/// Scores a batch of hypotheses: renders only when the depth term counts.
pub struct Objective<'a> {
    pub scorer: &'a mut dyn DepthScorer,
    pub weights: Weights,
    sums: Vec<DepthSums>,
    joints: Vec<EvalJoints>,
    /// `(E_J2D px, E_J3D mm)` of each hypothesis, filled while the scorer renders.
    joint_terms: Vec<(f32, f32)>,
}

impl<'a> Objective<'a> {
    pub fn new(scorer: &'a mut dyn DepthScorer, weights: Weights) -> Self {
        Objective {
            scorer,
            weights,
            sums: Vec::new(),
            joints: Vec::new(),
            joint_terms: Vec::new(),
        }
    }

    /// Scores `poses` against `obs` into `out`; returns the evaluation count (renders).
    pub fn evaluate(&mut self, poses: &[Pose], obs: &Observation, out: &mut [Score]) -> usize {
        let n = poses.len();
        self.sums.resize(n, DepthSums::default());
        self.joints.resize(n, [Point3::origin(); 13]);
        self.joint_terms.resize(n, (0.0, 0.0));
        let terms = &mut self.joint_terms;
        let mut joint_terms_of = |range: std::ops::Range<usize>, joints: &[EvalJoints]| {
            for (t, j) in terms[range].iter_mut().zip(joints) {
                *t = joint_terms(j, obs);
            }
        };
        if self.weights.w_depth != 0.0 && obs.target.subject_pixels > 0 {
            self.scorer.score_batch_overlapped(
                poses,
                &obs.target,
                self.weights.clamp_mm,
                &mut self.sums,
                &mut self.joints,
                &mut joint_terms_of,
            );
        } else {
            for (j, p) in self.joints.iter_mut().zip(poses) {
                *j = self.scorer.joints(p);
            }
            self.sums.fill(DepthSums::default());
            joint_terms_of(0..n, &self.joints);
        }
        for ((o, s), t) in out.iter_mut().zip(&self.sums).zip(&self.joint_terms) {
            *o = score_with_joint_terms(s, *t, obs, &self.weights);
        }
        n
    }

    /// The joints of the last evaluated batch.
    pub fn last_joints(&self) -> &[EvalJoints] {
        &self.joints
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::builtin::{BodyField, Preset, Style};
    use crate::geom::{Calibration, Intrinsics};
    use crate::models::{BuildBody, BuildOptions};
    use crate::render::{View, Viewport};
    use crate::track::observation::PixelBox;
    use nalgebra::{UnitQuaternion, Vector2, Vector3};

    /// A target that only supplies E_D's normaliser: the joint terms never read its pixels.
    fn blank_target(subject_pixels: u32) -> DepthTarget {
        let view = View::zoomed(
            &Calibration::default(),
            Viewport::new(0.0, 0.0, 4.0, 4.0),
            4,
            4,
        )
        .unwrap();
        DepthTarget {
            view,
            depth_mm: vec![0.0; 16],
            class: vec![PixelClass::Unknown; 16],
            subject_pixels,
        }
    }

    #[test]
    fn joint_terms_are_weighted_means_over_the_detected_joints_only() {
        let k = Calibration::default().intrinsics;
        // The 13 joints on a 100 mm grid, 2.5 m from the camera.
        let joints: EvalJoints = std::array::from_fn(|i| {
            Point3::new(
                (i % 4) as f32 * 100.0 - 150.0,
                (i / 4) as f32 * 100.0 - 200.0,
                2500.0,
            )
        });
        // In 3D every detection is 5 mm off, the left wrist (weight 1.8) 50 mm; the right hip
        // (0.4 of 16.6) is missing: (5 * (16.2 - 1.8) + 50 * 1.8) / 16.2 = 10 mm.
        let mut j3 = joints.map(|p| Some(p + Vector3::new(3.0, 4.0, 0.0)));
        j3[6] = Some(joints[6] + Vector3::new(0.0, 0.0, 50.0));
        j3[7] = None;
        // In the image 10 px off, the right wrist (1.8) 30 px; the neck (1.0) is missing:
        // (10 * (15.6 - 1.8) + 30 * 1.8) / 15.6 px.
        let mut j2 = joints.map(|p| k.project(&p).map(|q| q + Vector2::new(6.0, 8.0)));
        j2[3] = k.project(&joints[3]).map(|q| q + Vector2::new(18.0, 24.0));
        j2[0] = None;
        let obs = Observation {
            intrinsics: k,
            joints_2d_px: j2,
            joints_3d_mm: j3,
            target: blank_target(20),
            detected: 12,
        };
        let (e2, e3) = joint_terms(&joints, &obs);
        let want_2d = 192.0 / 15.6;
        assert!((e2 - want_2d).abs() < 1e-3, "E_J2D {e2} px");
        assert!((e3 - 10.0).abs() < 1e-3, "E_J3D {e3} mm");

        // E_D = (1000 + 0.5 * 2 * 300 + 0.5 * 4 * 300) / 20 = 95 mm, weighted 3 against the
        // joints' 0.97 * E_J2D + 0.03 * E_J3D.
        let sums = DepthSums {
            matched_mm: 1000.0,
            matched: 10,
            rendered_only: 2,
            observed_only: 4,
            rendered: 12,
            floor_mm: 0.0,
        };
        let w = Weights::default();
        let s = score(&sums, &joints, &obs, &w);
        assert!((s.depth_mm - 95.0).abs() < 1e-3, "{s:?}");
        let want = 3.0 * 95.0 + 0.97 * want_2d + 0.03 * 10.0;
        assert!((s.total - want).abs() < 1e-2, "{s:?} vs {want}");
        // Without the depth term only the joints count; without detections nothing does.
        let joints_only = score(&sums, &joints, &obs, &Weights { w_depth: 0.0, ..w });
        assert_eq!(joints_only.depth_mm, 0.0);
        assert!((joints_only.total - (want - 285.0)).abs() < 1e-3);
        let none = Observation {
            joints_2d_px: [None; 13],
            joints_3d_mm: [None; 13],
            detected: 0,
            ..obs
        };
        assert_eq!(joint_terms(&joints, &none), (0.0, 0.0));
    }

    /// M1 meshed coarsely (20 mm): a body to render, fast to build.
    fn coarse_m1() -> Model {
        BodyField::new(&Preset::M1.shape(), Style::Smooth)
            .unwrap()
            .build(&BuildOptions {
                grid_mm: 20.0,
                triangles: None,
            })
            .unwrap()
    }

    /// The rest pose 3 m in front of the camera and facing it, and the same pose with its left
    /// shoulder pitched 20 degrees: a change whose joint costs follow in closed form.
    fn facing_and_arm_lowered() -> (Pose, Pose) {
        let facing = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
        let truth = Pose::rest(Vector3::new(0.0, 0.0, 3000.0), facing);
        let mut lowered = truth;
        lowered.angles[10] += 20f32.to_radians(); // l_shoulder_pitch
        (truth, lowered)
    }

    /// What a perfect sensor sees of `truth`: its depth in a 64x64 tile around the body
    /// (subject where the body shows, background elsewhere) and its own joints as the
    /// detections, so every term is zero at `truth`.
    fn observe(scorer: &mut CpuScorer, calib: &Calibration, truth: &Pose) -> Observation {
        let k = calib.intrinsics;
        let mut verts = Vec::new();
        scorer.posed_vertices(truth, &mut verts);
        let b = PixelBox::of(
            verts
                .iter()
                .filter_map(|p| k.project(p))
                .map(|q| (q.x, q.y)),
        )
        .unwrap();
        let viewport = Viewport::enclosing(
            (b.min.0 as f64, b.min.1 as f64),
            (b.max.0 as f64, b.max.1 as f64),
            0.1 * b.height() as f64,
        );
        let view = View::zoomed(calib, viewport, 64, 64)
            .unwrap()
            .with_backface_culling(true);
        let mut depth_mm = vec![0.0; view.pixels()];
        scorer
            .renderer_mut()
            .render_depth_batch(&[*truth], &view, &mut depth_mm);
        let joints = scorer.joints(truth);
        Observation {
            intrinsics: k,
            joints_2d_px: joints.map(|p| k.project(&p)),
            joints_3d_mm: joints.map(Some),
            target: DepthTarget::of_body_alone(view, depth_mm),
            detected: 13,
        }
    }

    /// E_J3D (mm) and E_J2D (px) of the lowered arm against the true `joints`. Lowering the
    /// arm turns the elbow and wrist about the shoulder in the image plane (the avatar's Z is
    /// the optical axis): each moves a chord 2 r sin(10 degrees), r its distance from the
    /// shoulder across that axis, and fx / z times that in pixels.
    fn arm_chord_costs(joints: &EvalJoints, k: &Intrinsics) -> (f32, f32) {
        let (shoulder, elbow, wrist) = (4, 5, 6);
        let chord = |j: usize| {
            let d = joints[j] - joints[shoulder];
            2.0 * d.xy().norm() * 10f32.to_radians().sin()
        };
        let total_weight: f32 = JOINT_WEIGHTS.iter().sum();
        let want_3d = (JOINT_WEIGHTS[elbow] * chord(elbow) + JOINT_WEIGHTS[wrist] * chord(wrist))
            / total_weight;
        let px = |j: usize| k.fx as f32 * chord(j) / joints[j].z;
        let want_2d =
            (JOINT_WEIGHTS[elbow] * px(elbow) + JOINT_WEIGHTS[wrist] * px(wrist)) / total_weight;
        (want_3d, want_2d)
    }

    #[test]
    fn the_true_pose_scores_zero_and_an_arm_lowered_20_degrees_costs_its_joints_chords() {
        let model = coarse_m1();
        let mut scorer = CpuScorer::new(&model, Blend::Linear).unwrap();
        let calib = Calibration::default();
        let (truth, lowered) = facing_and_arm_lowered();
        let obs = observe(&mut scorer, &calib, &truth);
        let (want_3d, want_2d) = arm_chord_costs(&scorer.joints(&truth), &calib.intrinsics);

        let mut objective = Objective::new(&mut scorer, Weights::default());
        let mut out = [Score::default(); 2];
        assert_eq!(objective.evaluate(&[truth, lowered], &obs, &mut out), 2);
        let [at_truth, arm] = out;
        assert!(
            at_truth.depth_mm < 1e-3
                && at_truth.joints_2d_px < 1e-3
                && at_truth.joints_3d_mm < 1e-3,
            "{at_truth:?}"
        );
        assert!(
            (arm.joints_3d_mm - want_3d).abs() < 0.5,
            "E_J3D {} mm, want {want_3d}",
            arm.joints_3d_mm
        );
        assert!(
            (arm.joints_2d_px - want_2d).abs() < 0.1,
            "E_J2D {} px, want {want_2d}",
            arm.joints_2d_px
        );
        // Every tile pixel the arm leaves or newly covers costs half the 300 mm clamp over the
        // ~530 subject pixels; 20 degrees of arm at 3 m move a few dozen of them (20.6 mm).
        assert!(arm.depth_mm > 10.0, "{arm:?}");
        assert!(
            arm.total > 3.0 * arm.depth_mm && arm.total > at_truth.total + 30.0,
            "{arm:?}"
        );
    }
}
