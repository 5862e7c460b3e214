//! `avatar synth seq`: an RGBD sequence of a body performing a motion in a room, filmed by a
//! Kinect-like sensor, with 2D detections from the simulated detector and the true joints.

use super::detector::{DetectorModel, body25_points};
use super::scene::{CameraPlacement, Occluder, Room, Studio, StudioScratch, pose_in_camera};
use super::stream_rng;
use crate::body::Model;
use crate::body::human::Pose;
use crate::body::motion::{self, PoseSequence, Procedural};
use crate::geom::Calibration;
use crate::geom::SensorNoise;
use crate::io::depth::DepthFrame;
use crate::io::ground_truth::{JointSet, JointTrack};
use crate::io::openpose::Detections;
use crate::io::sequence::SequenceWriter;
use crate::io::tracker_csv::PoseRow;
use anyhow::{Context, Result, bail};
use image::RgbImage;
use nalgebra::{Matrix4, UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Where the motion comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum MotionSource {
    Procedural(Procedural),
    Bvh(PathBuf),
}

impl MotionSource {
    /// A procedural motion's name (`walk`, `squat`, ...) or a BVH file's path.
    pub fn parse(s: &str) -> Result<Self> {
        if let Some(p) = Procedural::parse(s) {
            return Ok(MotionSource::Procedural(p));
        }
        let path = PathBuf::from(s);
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("bvh"))
        {
            return Ok(MotionSource::Bvh(path));
        }
        let names: Vec<&str> = Procedural::ALL.iter().map(|m| m.name()).collect();
        crate::bail_input!(
            "motion {s:?} is neither a .bvh file nor one of {}",
            names.join(", ")
        )
    }
}

#[derive(Debug, Clone)]
pub struct SeqOptions {
    /// Frames to render; `None` renders the whole motion (from `start`).
    pub frames: Option<usize>,
    pub fps: f32,
    pub start: usize,
    pub seed: u64,
    pub clean: bool,
    pub noise: SensorNoise,
    pub detector: DetectorModel,
    /// Distance from the camera to the motion's centre.
    pub distance_mm: f32,
    pub camera_height_mm: f32,
    /// A box between the camera and the person, covering part of the body.
    pub occluder: bool,
    /// Turn the motion so the person faces the camera on average.
    pub face_camera: bool,
    pub overwrite: bool,
    /// Colour through its own camera (an unregistered sensor; `scene::unregistered_color_camera`)
    /// instead of the depth camera's: the colour images, the detections and `color.calib` are
    /// that camera's.
    pub color_camera: Option<Calibration>,
    /// A table, a chair and a shelf beside the person (`Room::furniture`).
    pub furnished: bool,
}

impl Default for SeqOptions {
    fn default() -> Self {
        SeqOptions {
            frames: None,
            fps: 30.0,
            start: 0,
            seed: 1,
            clean: false,
            noise: SensorNoise::default(),
            detector: DetectorModel::default(),
            distance_mm: 3000.0,
            camera_height_mm: 1100.0,
            occluder: false,
            face_camera: true,
            overwrite: false,
            color_camera: None,
            furnished: false,
        }
    }
}

#[derive(Debug, Clone)]
pub struct SeqReport {
    pub dir: PathBuf,
    pub frames: usize,
    /// Nearest and farthest pelvis distance from the camera over the sequence (mm).
    pub distance_range_mm: (f32, f32),
    /// Notes from retargeting (clamped angles).
    pub notes: Vec<String>,
}

/// The motion as world-frame poses of `model`'s skeleton: retargeted (BVH) or generated,
/// resampled to `fps`, windowed, centred over the origin and turned to face the camera.
pub fn motion_poses(
    model: &Model,
    source: &MotionSource,
    options: &SeqOptions,
) -> Result<(PoseSequence, Vec<String>)> {
    let Some(rig) = &model.rig else {
        bail!("the person's model has no rig")
    };
    let mut notes = Vec::new();
    let seq = match source {
        MotionSource::Procedural(p) => {
            let n = options.start + options.frames.unwrap_or(300);
            p.generate(&rig.skeleton, n)?
        }
        MotionSource::Bvh(path) => {
            let m = crate::io::bvh::read(path)?;
            let (seq, report) = motion::retarget(&m, &rig.skeleton)
                .with_context(|| format!("{}", path.display()))?;
            if report.clamped_angles > 0 {
                let top: Vec<String> = report
                    .clamped_by_angle
                    .iter()
                    .take(3)
                    .map(|(n, c)| format!("{n} {c}x"))
                    .collect();
                notes.push(format!(
                    "{} joint angles clamped to the Table 5.1 limits in {} of {} frames ({})",
                    report.clamped_angles,
                    report.clamped_frames,
                    seq.poses.len(),
                    top.join(", ")
                ));
            }
            seq
        }
    };
    let seq = seq.resampled(options.fps)?;
    let seq = seq.window(options.start, options.frames.unwrap_or(usize::MAX));
    if seq.poses.is_empty() {
        bail!("the motion has no frames from frame {}", options.start);
    }
    Ok((place(seq, options.face_camera), notes))
}

/// Centres the motion's root over the origin and turns it to face +Z on average, unless the
/// motion travels more than a metre: then its main direction of travel is turned across the
/// view, so the person stays 2.5-3.5 m from the camera.
fn place(mut seq: PoseSequence, face_camera: bool) -> PoseSequence {
    let n = seq.poses.len() as f32;
    let centre = seq
        .poses
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.root_mm)
        / n;
    let heading = seq
        .poses
        .iter()
        .map(|p| p.orientation * Vector3::z())
        .fold(Vector3::zeros(), |a, f| a + Vector3::new(f.x, 0.0, f.z));
    // Principal horizontal direction of the root's travel.
    let (mut sxx, mut sxz, mut szz) = (0.0f32, 0.0f32, 0.0f32);
    for p in &seq.poses {
        let (x, z) = (p.root_mm.x - centre.x, p.root_mm.z - centre.z);
        sxx += x * x;
        sxz += x * z;
        szz += z * z;
    }
    let t = 0.5 * (2.0 * sxz).atan2(sxx - szz);
    let dir = Vector3::new(t.cos(), 0.0, t.sin());
    let (lo, hi) = seq
        .poses
        .iter()
        .map(|p| (p.root_mm - centre).dot(&dir))
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    let yaw = if face_camera && hi - lo > 1000.0 {
        dir.z.atan2(dir.x)
    } else if face_camera && heading.norm() > 1e-3 {
        -heading.x.atan2(heading.z)
    } else {
        0.0
    };
    let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
    for p in &mut seq.poses {
        let r = p.root_mm - Vector3::new(centre.x, 0.0, centre.z);
        p.root_mm = turn * r;
        p.orientation = turn * p.orientation;
    }
    seq
}

/// One rendered frame: what the sensor and the simulated detector give, and the truth.
pub struct Frame {
    pub color: RgbImage,
    pub depth: DepthFrame,
    pub detections: Detections,
    /// The evaluation joints, camera frame (mm).
    pub joints: JointSet,
    /// The true pose in the camera frame.
    pub pose: [f32; 36],
}

/// Pinhole detections through the colour camera's lens: where the distorted image shows them.
fn distort_detections(mut d: Detections, c: &Calibration) -> Detections {
    let k = c.intrinsics;
    for person in &mut d.people {
        for kp in &mut person.keypoints {
            if kp.confidence <= 0.0 {
                continue;
            }
            let (x, y) = (
                (kp.x_px as f64 - k.cx) / k.fx,
                (kp.y_px as f64 - k.cy) / k.fy,
            );
            let (xd, yd) = crate::geom::registration::distort(x, y, &c.distortion);
            kp.x_px = (k.fx * xd + k.cx) as f32;
            kp.y_px = (k.fy * yd + k.cy) as f32;
        }
    }
    d
}

/// A person performing a motion in front of the sensor, rendered one frame at a time, so
/// `synth seq` writes it and the live simulation plays it out on the clock.
pub struct Filming {
    model: Model,
    motion: PoseSequence,
    calibration: Calibration,
    options: SeqOptions,
    studio: Studio,
}

impl Filming {
    pub fn new(
        model: &Model,
        motion: &PoseSequence,
        calibration: &Calibration,
        options: &SeqOptions,
    ) -> Result<Filming> {
        let camera = CameraPlacement::aimed(options.camera_height_mm, options.distance_mm, 900.0);
        let room = Room {
            occluder: options.occluder.then_some(Occluder {
                centre_x_mm: 300.0,
                centre_z_mm: options.distance_mm * 0.3,
                size_mm: Vector3::new(450.0, 700.0, 350.0),
            }),
            ..Room::default()
        }
        .furnished(options.furnished);
        let mut studio = Studio::new(calibration.clone(), &camera, &room, model)?;
        if let Some(c) = &options.color_camera {
            studio = studio.with_color_camera(c.clone())?;
        }
        Ok(Filming {
            model: model.clone(),
            motion: motion.clone(),
            calibration: calibration.clone(),
            options: options.clone(),
            studio,
        })
    }

    pub fn len(&self) -> usize {
        self.motion.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.motion.poses.is_empty()
    }

    /// The depth camera's calibration.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// The colour camera's own calibration (an unregistered sensor).
    pub fn color_calibration(&self) -> Option<&Calibration> {
        self.studio.color_calibration()
    }

    /// Frame `i`, the same bytes whichever thread renders it and in whatever order (its
    /// random numbers come from streams keyed by the frame).
    pub fn frame(&self, i: usize, scratch: &mut StudioScratch) -> Frame {
        let options = &self.options;
        let calibration = &self.calibration;
        let studio = &self.studio;
        let rig = self.model.rig.as_ref().expect("checked by the studio");
        let world: &Pose = &self.motion.poses[i];
        let shot = studio.shoot(world, scratch);
        let points = body25_points(
            &rig.skeleton,
            &shot.globals,
            &options.detector.hip_offset_mm,
        )
        .expect("the studio checked the skeleton");
        let mut det_rng = stream_rng(options.seed, 100, i as u64);
        let detections = match (studio.color_calibration(), &shot.color_depth) {
            (Some(c), Some(color_depth)) => {
                let m = c
                    .camera_from_world
                    .unwrap_or_else(Matrix4::identity)
                    .cast::<f32>();
                let in_color = points.map(|p| m.transform_point(&p));
                let d = options.detector.detect(
                    &in_color,
                    &c.intrinsics,
                    Some(color_depth),
                    &mut det_rng,
                );
                distort_detections(d, c)
            }
            _ => options.detector.detect(
                &points,
                &calibration.intrinsics,
                Some(&shot.depth),
                &mut det_rng,
            ),
        };
        let mut depth = shot.depth;
        if !options.clean {
            let mut rng = stream_rng(options.seed, 200, i as u64);
            options
                .noise
                .apply(&mut depth, &calibration.intrinsics, &mut rng);
        }
        let eval = studio.pose_map().eval_positions(&shot.globals);
        let cam = pose_in_camera(&studio.camera_from_world, world);
        Frame {
            color: shot.color,
            depth,
            detections,
            joints: eval.map(Some),
            pose: cam.to_vector(),
        }
    }
}

/// Renders and writes the sequence.
pub fn write_sequence(
    model: &Model,
    motion: &PoseSequence,
    dir: &Path,
    calibration: &Calibration,
    options: &SeqOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SeqReport> {
    let filming = Filming::new(model, motion, calibration, options)?;
    let mut writer = if options.overwrite {
        SequenceWriter::create_overwrite(dir, calibration)?
    } else {
        SequenceWriter::create(dir, calibration)?
    };
    if let Some(c) = filming.color_calibration() {
        writer.set_color_calibration(c.clone());
    }
    let total = filming.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let mut track = Vec::with_capacity(total);
    let mut rows = Vec::with_capacity(total);
    let mut range = (f32::INFINITY, 0.0f32);
    // Chunks bound memory; within a chunk frames render in parallel, then write in order.
    for chunk_start in (0..total).step_by(32) {
        let chunk_end = (chunk_start + 32).min(total);
        let frames: Vec<Frame> = (chunk_start..chunk_end)
            .into_par_iter()
            .map_init(StudioScratch::default, |scratch, i| {
                let f = filming.frame(i, scratch);
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(n, total);
                f
            })
            .collect();
        for (k, f) in frames.into_iter().enumerate() {
            let i = chunk_start + k;
            writer.write_frame(i, Some(&f.color), &f.depth, Some(&f.detections))?;
            let z = f.pose[2];
            range = (range.0.min(z), range.1.max(z));
            track.push((i as u64, f.joints));
            rows.push(PoseRow {
                frame: i as u64,
                values: f.pose,
            });
        }
    }
    let track = JointTrack::from_frames(track)?;
    let dir = writer.finish(Some(&track))?;
    crate::io::tracker_csv::write_poses(&dir.join("groundTruthPoses.csv"), &rows)?;
    Ok(SeqReport {
        dir,
        frames: total,
        distance_range_mm: range,
        notes: Vec::new(),
    })
}
