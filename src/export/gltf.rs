//! A tracked run as a glTF animation of the skinned avatar: the model as `avatar convert`
//! writes it, plus one animation whose node channels move every joint through the run's poses,
//! in the same world as the BVH export (+Y up; glTF's metres).

use anyhow::{Context, Result};
use std::path::Path;

use super::bvh::{BvhReport, run_poses};
use crate::body::Model;
use crate::body::human::PoseMap;
use crate::io::glb::JointAnimation;
use crate::io::tracker_csv::{self, PoseRow};

/// The joints' local transforms at every frame of the run (gaps held).
pub fn animation(model: &Model, rows: &[PoseRow], fps: f32) -> Result<(JointAnimation, BvhReport)> {
    let rig = model
        .rig
        .as_ref()
        .context("the model has no skeleton to animate")?;
    let skeleton = &rig.skeleton;
    let (seq, held) = run_poses(rows, fps)?;
    let map = PoseMap::new(skeleton)?;
    let mut globals = Vec::new();
    let mut locals = Vec::with_capacity(seq.poses.len());
    for pose in &seq.poses {
        map.globals_into(skeleton, pose, &mut globals);
        let frame: Vec<_> = skeleton
            .joints()
            .iter()
            .enumerate()
            .map(|(i, j)| match j.parent {
                Some(p) => {
                    globals[p]
                        .try_inverse()
                        .unwrap_or_else(nalgebra::Matrix4::identity)
                        * globals[i]
                }
                None => globals[i],
            })
            .collect();
        locals.push(frame);
    }
    let times_s = (0..locals.len()).map(|i| i as f32 / fps).collect();
    let report = BvhReport {
        frames: locals.len(),
        held,
        fps,
    };
    Ok((
        JointAnimation {
            name: "tracked".into(),
            times_s,
            locals,
        },
        report,
    ))
}

/// Writes `out` (.glb) from the run folder's `poses.csv`.
pub fn export_run(run_dir: &Path, model: &Model, fps: f32, out: &Path) -> Result<BvhReport> {
    let rows = tracker_csv::read_poses(&run_dir.join("poses.csv"))?;
    let (a, report) =
        animation(model, &rows, fps).with_context(|| format!("{}", run_dir.display()))?;
    crate::io::glb::write_animated(out, model, &a)?;
    Ok(report)
}
