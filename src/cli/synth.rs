//! `avatar synth scan|seq`: synthetic scans and sequences with exact ground truth.

use crate::geom::Calibration;
use crate::synth::detector::DetectorModel;
use crate::synth::scan::{self, ScanOptions};
use crate::synth::seq::{self, MotionSource, SeqOptions};
use anyhow::Result;
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Vector3;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(Debug, Subcommand)]
pub enum What {
    /// Four T-pose views of a person turning 90 degrees to its left between views, with
    /// groundTruth.ply and groundTruthJoints.csv (view-0 camera frame, mm).
    #[command(after_help = "Example:\n  avatar synth scan --person M1 -o scans/m1")]
    Scan(ScanArgs),
    /// An RGBD sequence of a person performing a motion 2.5-3.5 m from the camera, with 2D
    /// detections in dnnOut/ and groundTruth.csv.
    #[command(
        after_help = "Examples:\n  avatar synth seq --person F2 --motion walk -o seqs/f2-walk\n  avatar synth seq --person M1 --motion cmu_02_03.bvh --frames 300 -o seqs/m1"
    )]
    Seq(SeqArgs),
}

#[derive(Debug, clap::Args)]
pub struct Common {
    /// The person: M1, F1, M2, F2, P, P:<preset>, makehuman:<sliders> (after
    /// pipeline/fetch-makehuman), or any rigged model file the tool reads.
    #[arg(long, default_value = "M1")]
    pub person: String,
    /// Output folder (refused if it exists, unless --force).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Seed of every random choice: the same seed gives byte-identical output.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No sensor noise (exact depth, nothing missing).
    #[arg(long)]
    pub clean: bool,
    /// Replace the output folder if it exists.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, clap::Args)]
pub struct ScanArgs {
    #[command(flatten)]
    pub common: Common,
    /// Frames per view (the scanner averages them).
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Degrees turned between views (positive: to the subject's left).
    #[arg(long, default_value_t = 90.0)]
    pub turn: f32,
    /// Camera distance (mm); default 1.35 times the person's height (2.1-2.7 m), so the person
    /// fits the image.
    #[arg(long)]
    pub distance: Option<f32>,
    /// Furnish the room: a table to the person's left, a chair to the right, a shelf against
    /// the back wall.
    #[arg(long)]
    pub furnished: bool,
    /// Film colour through a camera of its own beside the depth camera (an unregistered
    /// sensor, as `synth seq --unregistered`); color.calib then holds it.
    #[arg(long)]
    pub unregistered: bool,
    /// Each turn misses --turn by a normal error of this sigma (degrees), as a person told to
    /// turn 90 degrees turns 80 or 100.
    #[arg(long, default_value_t = 0.0)]
    pub turn_error: f32,
    /// Each view after the first stands off the first view's spot by a normal step of this
    /// sigma per horizontal axis (mm).
    #[arg(long, default_value_t = 0.0)]
    pub step: f32,
    /// Each view after the first changes each shoulder's raise and swing and each elbow's bend
    /// by up to this many degrees (a T-pose is not held identically four times).
    #[arg(long, default_value_t = 0.0)]
    pub arm_drift: f32,
}

#[derive(Debug, clap::Args)]
pub struct SeqArgs {
    #[command(flatten)]
    pub common: Common,
    /// A BVH file, or a built-in motion: arm-raise, squat, turn, jumping-jack, walk.
    #[arg(long, default_value = "walk")]
    pub motion: String,
    /// Frames to render (default: the whole motion; 300 for built-in motions).
    #[arg(long)]
    pub frames: Option<usize>,
    #[arg(long, default_value_t = 30.0)]
    pub fps: f32,
    /// First frame of the (resampled) motion to render.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Distance of the motion's centre from the camera (mm).
    #[arg(long, default_value_t = 3000.0)]
    pub distance: f32,
    /// Put a box between the camera and the person.
    #[arg(long)]
    pub occluder: bool,
    /// Detector pixel noise, times the default per-joint figures (0: exact projections).
    #[arg(long, default_value_t = 1.0)]
    pub detector_noise: f32,
    /// Chance that a visible joint goes undetected.
    #[arg(long, default_value_t = 0.03)]
    pub missing: f32,
    /// Film colour through a camera of its own beside the depth camera (an unregistered sensor:
    /// 1280x720, a wider lens with barrel distortion, 30 mm to the right, turned half a
    /// degree); color.calib then holds its intrinsics, distortion and extrinsic.
    #[arg(long)]
    pub unregistered: bool,
    /// Furnish the room: a table to the person's left, a chair to the right, a shelf against
    /// the back wall.
    #[arg(long)]
    pub furnished: bool,
    /// Chance that a joint hidden behind the body (or the occluder) goes undetected (1: only
    /// the visible joints are written, as a truth for 2D detectors).
    #[arg(long, default_value_t = DetectorModel::default().occluded_missing)]
    pub occluded_missing: f32,
    /// Chance per frame that an arm or the legs swap left and right.
    #[arg(long, default_value_t = 0.01)]
    pub swap: f32,
    /// Chance that a joint is an outlier 30-80 px away.
    #[arg(long, default_value_t = 0.01)]
    pub outlier: f32,
    /// Detected hips' offset from the hip joint centres: outwards,upwards,forwards (mm).
    #[arg(long, default_value = "30,20,0", value_parser = parse_vec3)]
    pub hip_offset: Vector3<f32>,
}

fn parse_vec3(s: &str) -> Result<Vector3<f32>, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [a, b, c] if v.iter().all(|x| x.is_finite()) => Ok(Vector3::new(*a, *b, *c)),
        _ => Err(format!("expected three numbers like 30,20,0, got {s:?}")),
    }
}

fn bar(len: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len as u64);
    pb.set_style(
        ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} frames, {per_sec}, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_message(what.to_string());
    pb
}

pub fn run(args: &Args) -> Result<()> {
    match &args.what {
        What::Scan(a) => {
            let model = crate::synth::person_model(&a.common.person)?;
            let options = ScanOptions {
                frames_per_view: a.frames,
                turn_deg: a.turn,
                seed: a.common.seed,
                clean: a.common.clean,
                distance_mm: a.distance,
                overwrite: a.common.force,
                furnished: a.furnished,
                color_camera: a
                    .unregistered
                    .then(crate::synth::scene::unregistered_color_camera),
                turn_error_deg: a.turn_error,
                step_mm: a.step,
                arm_drift_deg: a.arm_drift,
                ..ScanOptions::default()
            };
            for (name, v) in [
                ("--turn-error", a.turn_error),
                ("--step", a.step),
                ("--arm-drift", a.arm_drift),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    crate::bail_input!("{name} {v} must be a non-negative number");
                }
            }
            let pb = bar(4 * a.frames, "rendering views");
            let report = scan::write_scan(
                &model,
                &a.common.output,
                &Calibration::default(),
                &options,
                &|n, _| pb.set_position(n as u64),
            )?;
            pb.finish_and_clear();
            println!(
                "wrote {} (4 views x {} frames, camera {:.2} m away, tilted {:.1} degrees down)",
                report.dir.display(),
                a.frames,
                report.distance_mm / 1000.0,
                report.pitch_deg
            );
        }
        What::Seq(a) => {
            let model = crate::synth::person_model(&a.common.person)?;
            let options = SeqOptions {
                frames: a.frames,
                fps: a.fps,
                start: a.start,
                seed: a.common.seed,
                clean: a.common.clean,
                distance_mm: a.distance,
                occluder: a.occluder,
                overwrite: a.common.force,
                detector: DetectorModel {
                    noise_scale: a.detector_noise,
                    missing: a.missing,
                    occluded_missing: a.occluded_missing,
                    swap: a.swap,
                    outlier: a.outlier,
                    hip_offset_mm: a.hip_offset,
                },
                color_camera: a
                    .unregistered
                    .then(crate::synth::scene::unregistered_color_camera),
                furnished: a.furnished,
                ..SeqOptions::default()
            };
            let source = MotionSource::parse(&a.motion)?;
            let (motion, notes) = seq::motion_poses(&model, &source, &options)?;
            for n in &notes {
                println!("note: {n}");
            }
            let pb = bar(motion.poses.len(), "rendering");
            let report = seq::write_sequence(
                &model,
                &motion,
                &a.common.output,
                &Calibration::default(),
                &options,
                &|n, _| pb.set_position(n as u64),
            )?;
            pb.finish_and_clear();
            println!(
                "wrote {} ({} frames at {} fps, person {:.2}-{:.2} m from the camera)",
                report.dir.display(),
                report.frames,
                a.fps,
                report.distance_range_mm.0 / 1000.0,
                report.distance_range_mm.1 / 1000.0
            );
        }
    }
    Ok(())
}
