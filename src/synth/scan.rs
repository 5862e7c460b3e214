//! `avatar synth scan`: the four-view T-pose scan of a body, as a person turning in front of a
//! static camera would give it, with the true surface and joints.

use super::scene::{CameraPlacement, Room, Studio, StudioScratch};
use super::stream_rng;
use crate::body::Model;
use crate::body::human::{Pose, PoseMap};
use crate::geom::Calibration;
use crate::geom::SensorNoise;
use crate::io::sequence::ScanWriter;
use anyhow::{Result, bail};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct ScanOptions {
    pub frames_per_view: usize,
    /// Degrees turned between views (to the subject's left when positive).
    pub turn_deg: f32,
    pub views: usize,
    pub seed: u64,
    /// No sensor noise at all (exact depth).
    pub clean: bool,
    pub noise: SensorNoise,
    /// Camera distance; `None` picks 1.35 times the person's height (2.1-2.7 m), so the whole
    /// person fits a 640x480 Kinect image with a margin.
    pub distance_mm: Option<f32>,
    pub camera_height_mm: f32,
    pub overwrite: bool,
    /// A table, a chair and a shelf beside the person (`Room::furniture`).
    pub furnished: bool,
    /// Colour through its own camera (an unregistered sensor), written as `color.calib`.
    pub color_camera: Option<Calibration>,
    /// A person told to turn by `turn_deg` turns by a little more or less: each turn's error
    /// is drawn from a normal distribution of this sigma (degrees).
    pub turn_error_deg: f32,
    /// and steps off the spot: each view after the first stands this far (sigma per horizontal
    /// axis, mm) from where the first stood.
    pub step_mm: f32,
    /// and cannot hold the T-pose identically: each view after the first changes each
    /// shoulder's raise and swing and each elbow's bend by up to this much (uniform, degrees).
    pub arm_drift_deg: f32,
}

impl Default for ScanOptions {
    fn default() -> Self {
        ScanOptions {
            frames_per_view: 30,
            turn_deg: 90.0,
            views: 4,
            seed: 1,
            clean: false,
            noise: SensorNoise::default(),
            distance_mm: None,
            camera_height_mm: 1100.0,
            overwrite: false,
            furnished: false,
            color_camera: None,
            turn_error_deg: 0.0,
            step_mm: 0.0,
            arm_drift_deg: 0.0,
        }
    }
}

/// What was written, for the CLI to print.
#[derive(Debug, Clone)]
pub struct ScanReport {
    pub dir: PathBuf,
    pub distance_mm: f32,
    pub pitch_deg: f32,
    pub frames: usize,
    /// Each view's true stance against the first (also written as `groundTruthViews.csv`).
    pub views: Vec<ViewStance>,
}

/// Where a view's subject stands against the first view's: turned about the vertical by
/// `turn_deg` (positive: to its left) and moved by `step_mm` on the floor (world x and z, mm),
/// its shoulders and elbows off the T-pose by `arm_deg` (in `DRIFTING_ANGLES` order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewStance {
    pub turn_deg: f32,
    pub step_mm: [f32; 2],
    pub arm_deg: [f32; 6],
}

impl ViewStance {
    /// The largest change of an arm angle from the T-pose (degrees).
    pub fn arm_change_deg(&self) -> f32 {
        self.arm_deg.iter().fold(0.0f32, |a, d| a.max(d.abs()))
    }
}

/// The angles an arm drift moves: both shoulders' pitch (raise) and yaw (swing), both elbows.
pub const DRIFTING_ANGLES: [&str; 6] = [
    "l_shoulder_pitch",
    "l_shoulder_yaw",
    "r_shoulder_pitch",
    "r_shoulder_yaw",
    "l_elbow_yaw",
    "r_elbow_yaw",
];

/// Each view's stance: nominal turns with their errors accumulated, steps and arm drift drawn
/// from each view's own random stream (the plain scan's poses come out as they always did).
pub fn view_stances(options: &ScanOptions) -> Vec<ViewStance> {
    use rand::Rng;
    use rand_distr::{Distribution, StandardNormal};
    let mut turn = 0.0f32;
    (0..options.views)
        .map(|view| {
            if view == 0 {
                return ViewStance {
                    turn_deg: 0.0,
                    step_mm: [0.0; 2],
                    arm_deg: [0.0; 6],
                };
            }
            let mut rng = stream_rng(options.seed, 1000 + view as u64, 0);
            let mut normal = || -> f32 { StandardNormal.sample(&mut rng) };
            let (e, sx, sz) = (normal(), normal(), normal());
            turn += options.turn_deg + options.turn_error_deg * e;
            let drift = options.arm_drift_deg.abs();
            let arm_deg = std::array::from_fn(|_| {
                if drift > 0.0 {
                    rng.random_range(-drift..=drift)
                } else {
                    0.0
                }
            });
            ViewStance {
                turn_deg: turn,
                step_mm: [options.step_mm * sx, options.step_mm * sz],
                arm_deg,
            }
        })
        .collect()
}

/// The rest pose standing at the world origin, turned by `turn_deg` about the vertical axis.
pub fn turned_rest_pose(model: &Model, turn_deg: f32) -> Result<Pose> {
    let Some(rig) = &model.rig else {
        bail!("the person's model has no rig")
    };
    let map = PoseMap::new(&rig.skeleton)?;
    let pelvis = rig.skeleton.rest_positions()[map.root()];
    let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), turn_deg.to_radians());
    Ok(Pose::rest(pelvis.coords, q))
}

/// The T-pose turned and stepped as `stance` says, its arms drifted.
fn view_pose(model: &Model, stance: &ViewStance) -> Result<Pose> {
    let mut pose = turned_rest_pose(model, stance.turn_deg)?;
    pose.root_mm.x += stance.step_mm[0];
    pose.root_mm.z += stance.step_mm[1];
    for (name, d) in DRIFTING_ANGLES.iter().zip(stance.arm_deg) {
        let i = crate::body::pose::ANGLE_NAMES
            .iter()
            .position(|n| n == name)
            .expect("a pose angle");
        pose.angles[i] += d.to_radians();
    }
    Ok(pose)
}

/// Writes the scan folder of `model` (rest pose: a T-pose) to `dir`. Progress goes to
/// `progress(done, total)`.
pub fn write_scan(
    model: &Model,
    dir: &Path,
    calibration: &Calibration,
    options: &ScanOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ScanReport> {
    if options.frames_per_view == 0 || options.views == 0 {
        bail!("a scan needs at least one view and one frame per view");
    }
    let height = model
        .mesh
        .bounds()
        .map(|b| b.max.y - b.min.y)
        .unwrap_or(1700.0);
    let distance = options
        .distance_mm
        .unwrap_or_else(|| (height * 1.35).clamp(2100.0, 2700.0));
    let camera = CameraPlacement::aimed(options.camera_height_mm, distance, height * 0.5);
    let room = Room::default().furnished(options.furnished);
    let mut studio = Studio::new(calibration.clone(), &camera, &room, model)?;
    if let Some(c) = &options.color_camera {
        studio = studio.with_color_camera(c.clone())?;
    }
    let mut writer = if options.overwrite {
        ScanWriter::create_overwrite(dir, calibration)?
    } else {
        ScanWriter::create(dir, calibration)?
    };
    if let Some(c) = studio.color_calibration() {
        writer.set_color_calibration(c.clone());
    }
    let total = options.views * options.frames_per_view;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let stances = view_stances(options);
    for (view, stance) in stances.iter().enumerate() {
        let pose = view_pose(model, stance)?;
        let shot = studio.shoot(&pose, &mut StudioScratch::default());
        let frames: Vec<_> = (0..options.frames_per_view)
            .into_par_iter()
            .map(|f| {
                let mut depth = shot.depth.clone();
                if !options.clean {
                    let mut rng = stream_rng(options.seed, 1 + view as u64, f as u64);
                    options
                        .noise
                        .apply(&mut depth, &calibration.intrinsics, &mut rng);
                }
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(n, total);
                depth
            })
            .collect();
        for (f, depth) in frames.iter().enumerate() {
            writer.write_frame(view, f, Some(&shot.color), depth)?;
        }
    }
    // Ground truth in the view-0 camera frame.
    let rest = turned_rest_pose(model, 0.0)?;
    let surface = studio.posed_mesh(&rest);
    let ply = crate::io::ply::to_bytes(&surface, crate::io::ply::PlyEncoding::BinaryLittleEndian);
    let rig = model.rig.as_ref().expect("checked by the studio");
    let mut globals = Vec::new();
    let cam_pose = super::scene::pose_in_camera(&studio.camera_from_world, &rest);
    studio
        .pose_map()
        .globals_into(&rig.skeleton, &cam_pose, &mut globals);
    let eval = studio.pose_map().eval_positions(&globals);
    let joints: Vec<(String, Point3<f32>)> = crate::body::pose::EVAL_JOINTS
        .iter()
        .zip(eval)
        .map(|(n, p)| (n.to_string(), p))
        .collect();
    let mut csv = String::from("view;turn_deg;step_x_mm;step_z_mm");
    for name in DRIFTING_ANGLES {
        csv.push_str(&format!(";{name}_deg"));
    }
    csv.push('\n');
    for (view, s) in stances.iter().enumerate() {
        csv.push_str(&format!(
            "{view};{:.3};{:.2};{:.2}",
            s.turn_deg, s.step_mm[0], s.step_mm[1]
        ));
        for d in s.arm_deg {
            csv.push_str(&format!(";{d:.3}"));
        }
        csv.push('\n');
    }
    writer.add_file("groundTruthViews.csv", csv.as_bytes());
    let dir = writer.finish(Some(&ply), Some(&joints))?;
    Ok(ScanReport {
        dir,
        distance_mm: distance,
        pitch_deg: camera.pitch_deg,
        frames: total,
        views: stances,
    })
}
