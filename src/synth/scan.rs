//! `avatar synth scan`: the four-view T-pose scan of a body, as a person turning in front of a
//! static camera would give it, with the true surface and joints.

use super::noise::SensorNoise;
use super::scene::{CameraPlacement, Room, Studio, StudioScratch};
use super::stream_rng;
use crate::body::Model;
use crate::body::human::{Pose, PoseMap};
use crate::geom::Calibration;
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
    for view in 0..options.views {
        let pose = turned_rest_pose(model, view as f32 * options.turn_deg)?;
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
    let dir = writer.finish(Some(&ply), Some(&joints))?;
    Ok(ScanReport {
        dir,
        distance_mm: distance,
        pitch_deg: camera.pitch_deg,
        frames: total,
    })
}
