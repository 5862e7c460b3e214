//! A tracked run as BVH. The tracker's poses are in the depth camera's frame (+Y down, +Z away
//! from the camera); the file's world turns that half a turn about X, so +Y is up and +Z points
//! back at the camera (BVH's and Blender's convention), in millimetres (Blender: import with
//! scale 0.001). Joints take the CMU/MotionBuilder names, so the heads of Neck, Left/RightArm,
//! ForeArm, Hand, UpLeg, Leg and Foot are the 13 evaluation joints of `joints.csv`.

use anyhow::{Context, Result, bail};
use nalgebra::{Matrix4, Rotation3, UnitQuaternion, Vector3};
use std::path::Path;

use crate::body::Skeleton;
use crate::body::human::Pose;
use crate::body::mocap::Motion;
use crate::body::motion::{PoseSequence, to_bvh};
pub use crate::body::skeleton::cmu_name;
use crate::io::tracker_csv::{self, PoseRow};

/// The file's world from the tracker's camera frame: half a turn about X.
pub fn world_from_camera() -> Matrix4<f32> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI).to_homogeneous()
}

/// What `export` reports besides the file.
#[derive(Debug, Clone)]
pub struct BvhReport {
    pub frames: usize,
    /// Frames between the first and the last tracked one that the run has no pose for (dropped,
    /// untracked): each holds the pose before it, as `eval` scores them.
    pub held: usize,
    pub fps: f32,
}

/// The run's poses, one per frame from its first tracked frame to its last (gaps hold the
/// previous pose), turned into the file's world.
pub fn run_poses(rows: &[PoseRow], fps: f32) -> Result<(PoseSequence, usize)> {
    if rows.is_empty() {
        bail!("no tracked frame");
    }
    let mut rows: Vec<&PoseRow> = rows.iter().collect();
    rows.sort_by_key(|r| r.frame);
    let (first, last) = (rows[0].frame, rows[rows.len() - 1].frame);
    let span = (last - first + 1) as usize;
    if span > 10_000_000 {
        bail!("frames {first}..{last}: too long a span for one animation");
    }
    let w = world_from_camera();
    let w_rot = UnitQuaternion::from_matrix(&w.fixed_view::<3, 3>(0, 0).into_owned());
    let mut poses = Vec::with_capacity(span);
    let mut next = 0usize;
    let mut current: Option<Pose> = None;
    let mut held = 0usize;
    for f in first..=last {
        if next < rows.len() && rows[next].frame == f {
            let p = Pose::from_vector(&rows[next].values).with_context(|| format!("frame {f}"))?;
            current = Some(Pose {
                root_mm: w.transform_vector(&p.root_mm),
                orientation: w_rot * p.orientation,
                angles: p.angles,
            });
            next += 1;
        } else {
            held += 1;
        }
        poses.push(current.expect("the first frame is tracked"));
    }
    Ok((PoseSequence { poses, fps }, held))
}

/// The BVH motion of `rows` on `skeleton`, joints in CMU names.
pub fn motion(skeleton: &Skeleton, rows: &[PoseRow], fps: f32) -> Result<(Motion, BvhReport)> {
    let (seq, held) = run_poses(rows, fps)?;
    let mut m = to_bvh(skeleton, &seq)?;
    for j in &mut m.joints {
        j.name = cmu_name(&j.name).to_string();
    }
    let report = BvhReport {
        frames: seq.poses.len(),
        held,
        fps,
    };
    Ok((m, report))
}

/// Writes `out` from the run folder's `poses.csv`.
pub fn export_run(run_dir: &Path, skeleton: &Skeleton, fps: f32, out: &Path) -> Result<BvhReport> {
    let rows = tracker_csv::read_poses(&run_dir.join("poses.csv"))?;
    let (m, report) =
        motion(skeleton, &rows, fps).with_context(|| format!("{}", run_dir.display()))?;
    crate::io::bvh::write(out, &m)?;
    Ok(report)
}
