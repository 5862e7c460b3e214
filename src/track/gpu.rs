//! The batch scoring interface on the GPU (`render::gpu`): `avatar track --device gpu`.

use super::objective::{CpuScorer, DepthScorer, DepthSums};
use super::observation::{DepthTarget, PixelClass};
use crate::body::Model;
use crate::body::human::Pose;
use crate::body::skinning::Blend;
use crate::render::EvalJoints;
use crate::render::gpu::{
    CLASS_BACKGROUND, CLASS_FLOOR, CLASS_SUBJECT, CLASS_UNKNOWN, GpuContext, GpuRenderer,
    GpuTimings, ObservedTile, TileSums,
};
use anyhow::{Result, bail};
use nalgebra::Point3;

/// Which implementation scores the hypotheses (the library defaults to the CPU, so results do
/// not depend on the machine; the command line defaults to `Auto`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Device {
    #[default]
    Cpu,
    Gpu,
    /// The GPU when a hardware adapter exists, else the CPU (a software rasteriser such as
    /// lavapipe is slower than the CPU renderer).
    Auto,
}

impl Device {
    pub fn parse(s: &str) -> Result<Device> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Device::Cpu),
            "gpu" => Ok(Device::Gpu),
            "auto" => Ok(Device::Auto),
            _ => bail!("--device {s:?}: expected cpu, gpu or auto"),
        }
    }
}

/// GPU rendering and scoring; the CPU renderer places box B once a frame (the posed vertices)
/// and takes over for good if the GPU fails mid-run.
pub struct GpuScorer {
    gpu: Option<GpuRenderer>,
    cpu: CpuScorer,
    class: Vec<u32>,
    records: Vec<TileSums>,
    failure: Option<String>,
    description: String,
}

impl std::fmt::Debug for GpuScorer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.description)
    }
}

impl GpuScorer {
    pub fn new(model: &Model, blend: Blend, context: GpuContext) -> Result<GpuScorer> {
        if blend != Blend::Linear {
            bail!("the GPU scorer skins with linear blending only; drop --dqs or use --device cpu");
        }
        let description = context.describe();
        Ok(GpuScorer {
            gpu: Some(GpuRenderer::new(context, model)?),
            cpu: CpuScorer::new(model, blend)?,
            class: Vec::new(),
            records: Vec::new(),
            failure: None,
            description,
        })
    }

    /// The adapter, e.g. "NVIDIA H100 (Vulkan, DiscreteGpu)".
    pub fn description(&self) -> &str {
        &self.description
    }

    pub fn timings(&self) -> Option<GpuTimings> {
        self.gpu.as_ref().map(GpuRenderer::timings)
    }

    /// Why the scorer fell back to the CPU, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }
}

fn class_code(c: PixelClass) -> u32 {
    match c {
        PixelClass::Subject => CLASS_SUBJECT,
        PixelClass::Background => CLASS_BACKGROUND,
        PixelClass::Floor => CLASS_FLOOR,
        PixelClass::Unknown => CLASS_UNKNOWN,
    }
}

impl DepthScorer for GpuScorer {
    fn score_batch(
        &mut self,
        poses: &[Pose],
        target: &DepthTarget,
        clamp_mm: f32,
        sums: &mut [DepthSums],
        joints: &mut [EvalJoints],
    ) {
        self.score_batch_overlapped(poses, target, clamp_mm, sums, joints, &mut |_, _| {});
    }

    fn score_batch_overlapped(
        &mut self,
        poses: &[Pose],
        target: &DepthTarget,
        clamp_mm: f32,
        sums: &mut [DepthSums],
        joints: &mut [EvalJoints],
        while_rendering: &mut dyn FnMut(std::ops::Range<usize>, &[EvalJoints]),
    ) {
        if let Some(gpu) = &mut self.gpu {
            self.class.clear();
            self.class
                .extend(target.class.iter().map(|&c| class_code(c)));
            self.records.resize(poses.len(), TileSums::default());
            let observed = ObservedTile {
                view: &target.view,
                depth_mm: &target.depth_mm,
                class: &self.class,
                clamp_mm,
            };
            // A failed batch may have handed over some chunks' joints already; the CPU's
            // retry below hands all of them over again, and the terms are simply recomputed.
            match gpu.score_batch_overlapped(
                poses,
                &observed,
                &mut self.records,
                joints,
                while_rendering,
            ) {
                Ok(()) => {
                    for (s, r) in sums.iter_mut().zip(&self.records) {
                        *s = DepthSums {
                            matched_mm: r.matched_mm,
                            matched: r.matched,
                            rendered_only: r.rendered_only,
                            floor_mm: r.floor_mm,
                            observed_only: r.observed_only,
                            rendered: r.rendered,
                        };
                    }
                    return;
                }
                Err(e) => {
                    self.failure = Some(format!("{e:#}"));
                    self.gpu = None;
                }
            }
        }
        self.cpu
            .score_batch_overlapped(poses, target, clamp_mm, sums, joints, while_rendering);
    }

    fn joints(&mut self, pose: &Pose) -> EvalJoints {
        self.cpu.joints(pose)
    }

    fn posed_vertices(&mut self, pose: &Pose, out: &mut Vec<Point3<f32>>) {
        self.cpu.posed_vertices(pose, out);
    }

    fn name(&self) -> &'static str {
        if self.gpu.is_some() {
            "gpu"
        } else {
            "cpu (the GPU failed)"
        }
    }

    fn describe(&self) -> String {
        match &self.failure {
            None => format!("gpu: {}", self.description),
            Some(e) => format!("gpu: {} failed ({e}); the CPU took over", self.description),
        }
    }

    fn gpu_timings(&self) -> Option<GpuTimings> {
        self.timings()
    }
}
