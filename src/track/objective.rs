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
