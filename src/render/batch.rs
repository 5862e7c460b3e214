//! Many hypotheses of one rigged body, skinned and rendered in parallel: the tracker's inner loop.

use super::raster::{self, Headlight, Material, Scratch};
use super::tile::{DepthTile, RgbdTile, render_depth, render_rgbd};
use super::view::View;
use crate::body::human::{Pose, PoseMap};
use crate::body::skinning::{Blend, Skinner};
use crate::body::{Model, Rig};
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix4, Point3, Vector3};
use rayon::prelude::*;
use std::sync::{Mutex, PoisonError};

/// The 13 evaluation joints (`pose::EVAL_JOINTS` order), camera frame, mm.
pub type EvalJoints = [Point3<f32>; 13];

/// What one task needs between poses; reused, so rendering allocates nothing after warm-up.
#[derive(Debug, Default)]
struct Task {
    skinner: Skinner,
    globals: Vec<Matrix4<f32>>,
    posed: Vec<Point3<f32>>,
    normals: Vec<Vector3<f32>>,
    raster: Scratch,
}

/// A rigged body ready to be rendered under many poses. Holds one scratch slot per worker thread.
#[derive(Debug)]
pub struct BatchRenderer {
    rest: Vec<Point3<f32>>,
    triangles: Vec<[u32; 3]>,
    colors: Option<Vec<[f32; 3]>>,
    rig: Rig,
    map: PoseMap,
    blend: Blend,
    slots: Vec<Mutex<Task>>,
}

impl BatchRenderer {
    /// Needs a valid, rigged model whose skeleton has the tracker's joints.
    pub fn new(model: &Model) -> Result<Self> {
        model.validate().context("model to render")?;
        let Some(rig) = &model.rig else {
            bail!("the model to render has no rig");
        };
        let map = PoseMap::new(&rig.skeleton)?;
        Ok(BatchRenderer {
            rest: model.mesh.positions.clone(),
            triangles: model.mesh.triangles.clone(),
            colors: model.mesh.colors.clone(),
            rig: rig.clone(),
            map,
            blend: Blend::default(),
            slots: Vec::new(),
        })
    }

    /// Dual-quaternion skinning unless told otherwise.
    pub fn with_blend(mut self, blend: Blend) -> Self {
        self.blend = blend;
        self
    }

    pub fn set_blend(&mut self, blend: Blend) {
        self.blend = blend;
    }

    pub fn blend(&self) -> Blend {
        self.blend
    }

    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    pub fn vertex_count(&self) -> usize {
        self.rest.len()
    }

    /// Renders the depth of each pose into `out`: `poses.len()` tiles of `view.pixels()` values,
    /// row-major, one after the other; in parallel over poses.
    ///
    /// # Panics
    /// If `out.len() != poses.len() * view.pixels()`.
    pub fn render_depth_batch(&mut self, poses: &[Pose], view: &View, out: &mut [f32]) {
        self.batch(poses, view, out, None);
    }

    /// As [`Self::render_depth_batch`], and writes each pose's evaluation joints (the same
    /// forward kinematics the skinning used) into `joints`.
    ///
    /// # Panics
    /// If the output lengths do not match `poses.len()`.
    pub fn render_depth_batch_with_joints(
        &mut self,
        poses: &[Pose],
        view: &View,
        out: &mut [f32],
        joints: &mut [EvalJoints],
    ) {
        assert_eq!(joints.len(), poses.len(), "one joint set per pose");
        self.batch(poses, view, out, Some(joints));
    }

    fn batch(
        &mut self,
        poses: &[Pose],
        view: &View,
        out: &mut [f32],
        joints: Option<&mut [EvalJoints]>,
    ) {
        let px = view.pixels();
        assert_eq!(
            out.len(),
            poses.len() * px,
            "depth buffer size != poses x tile pixels"
        );
        if poses.is_empty() {
            return;
        }
        let threads = rayon::current_num_threads().max(1);
        while self.slots.len() < threads {
            self.slots.push(Mutex::new(Task::default()));
        }
        let this = &*self;
        let run = |tile: &mut [f32], pose: &Pose, joints: Option<&mut EvalJoints>| {
            let slot = rayon::current_thread_index().unwrap_or(0) % this.slots.len();
            let mut task = this.slots[slot]
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            let task = &mut *task;
            this.pose_into(task, pose, joints);
            raster::render_depth_into(&task.posed, &this.triangles, view, &mut task.raster, tile);
        };
        match joints {
            Some(joints) => out
                .par_chunks_mut(px)
                .zip(poses.par_iter())
                .zip(joints.par_iter_mut())
                .for_each(|((tile, pose), j)| run(tile, pose, Some(j))),
            None => out
                .par_chunks_mut(px)
                .zip(poses.par_iter())
                .for_each(|(tile, pose)| run(tile, pose, None)),
        }
    }

    /// Forward kinematics and skinning of `pose` into the task's buffers.
    fn pose_into(&self, task: &mut Task, pose: &Pose, joints: Option<&mut EvalJoints>) {
        self.map
            .globals_into(&self.rig.skeleton, pose, &mut task.globals);
        if let Some(j) = joints {
            *j = self.map.eval_positions(&task.globals);
        }
        task.skinner.skin(
            &self.rig,
            &self.rest,
            &task.globals,
            self.blend,
            &mut task.posed,
        );
    }

    fn with_slot<T>(&mut self, f: impl FnOnce(&Self, &mut Task) -> T) -> T {
        if self.slots.is_empty() {
            self.slots.push(Mutex::new(Task::default()));
        }
        let slot = std::mem::take(
            self.slots[0]
                .get_mut()
                .unwrap_or_else(PoisonError::into_inner),
        );
        let mut task = slot;
        let r = f(self, &mut task);
        *self.slots[0]
            .get_mut()
            .unwrap_or_else(PoisonError::into_inner) = task;
        r
    }

    /// The camera-frame vertices (mm) of the body under `pose`, into `out`.
    pub fn posed_vertices(&mut self, pose: &Pose, out: &mut Vec<Point3<f32>>) {
        self.with_slot(|this, task| {
            this.pose_into(task, pose, None);
            out.clear();
            out.extend_from_slice(&task.posed);
        });
    }

    /// The evaluation joints under `pose` (camera frame, mm): forward kinematics only.
    pub fn posed_joints(&mut self, pose: &Pose) -> EvalJoints {
        self.with_slot(|this, task| {
            this.map
                .globals_into(&this.rig.skeleton, pose, &mut task.globals);
            this.map.eval_positions(&task.globals)
        })
    }

    /// One pose's depth into `out` (single-threaded; the batch gives the same values).
    pub fn render_depth(&mut self, pose: &Pose, view: &View, out: &mut DepthTile) {
        self.with_slot(|this, task| {
            this.pose_into(task, pose, None);
            render_depth(&task.posed, &this.triangles, view, out);
        });
    }

    /// One pose in colour (the mesh's vertex colours, smooth-shaded by a headlight) and depth.
    pub fn render_rgbd(&mut self, pose: &Pose, view: &View, light: Headlight, out: &mut RgbdTile) {
        self.with_slot(|this, task| {
            this.pose_into(task, pose, None);
            raster::vertex_normals(&task.posed, &this.triangles, &mut task.normals);
            let material = Material {
                colors: this.colors.as_deref(),
                normals: Some(&task.normals),
                light,
                ..Material::default()
            };
            render_rgbd(&task.posed, &this.triangles, &material, view, out);
        });
    }
}
