//! `avatar export RUN --model MODEL -o OUT.bvh|.glb`: a tracked run's motion for other tools.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Writes the run's poses (RUN/poses.csv) on the model's skeleton. Formats, from OUT's extension:
  .bvh  one frame per frame from the run's first tracked frame to its last (a frame without a
        pose, dropped or untracked, holds the one before it), joints in the CMU/MotionBuilder
        names (Hips, Spine, Spine1, Neck, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand,
        LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase and the Right twins), ZXY rotations, root
        position in mm; world: the depth camera turned half a turn about X (+Y up, +Z towards
        the camera). Blender: File > Import > BVH with scale 0.001.
  .glb  the skinned avatar (as `avatar convert` writes it) with one animation: every joint's
        translation and rotation per frame (linear), the same frames and world as .bvh, metres.
  .csv  per frame: frame; time_s; the root's position (mm) and orientation (quaternion) in the
        same world; then every angle of the pose vector in degrees (`<angle>_deg`, the names
        and axes of poses.csv and docs/skeleton.md).
The frame rate is --fps, else the run's sequence's (timestamps.csv), else 30.

Examples:
  avatar track --model f2.tri seqs/f2 -o runs/f2
  avatar export runs/f2 --model f2.tri -o f2.bvh")]
pub struct Args {
    /// A `track` output folder (poses.csv, summary.json).
    pub run: PathBuf,
    /// The model the run was tracked with (its skeleton): a file or builtin:M1 ...
    #[arg(short, long)]
    pub model: String,
    /// The file to write (.bvh, .glb or .csv).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Frames per second (default: the sequence's, else 30).
    #[arg(long)]
    pub fps: Option<f32>,
}

/// The run's sequence frame rate from its `timestamps.csv` (median interval), if it has one.
fn sequence_fps(run: &Path) -> Option<f32> {
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).ok()?).ok()?;
    let seq = PathBuf::from(summary["sequence"].as_str()?);
    let text = std::fs::read_to_string(seq.join("timestamps.csv")).ok()?;
    let times: Vec<f64> = text
        .lines()
        .skip(1)
        .filter_map(|l| l.split(';').nth(1)?.parse().ok())
        .collect();
    let mut gaps: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|g| *g > 0.0)
        .collect();
    if gaps.is_empty() {
        return None;
    }
    gaps.sort_by(f64::total_cmp);
    let fps = 1.0 / gaps[gaps.len() / 2];
    (fps.is_finite() && fps > 0.5 && fps < 1000.0).then_some(fps as f32)
}

pub fn run(args: &Args) -> Result<()> {
    let ext = args
        .output
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !["bvh", "glb", "csv"].contains(&ext.as_str()) {
        bail!(
            "{}: export writes .bvh, .glb and .csv files (from the output's extension)",
            args.output.display()
        );
    }
    if let Some(f) = args.fps
        && !(f > 0.0 && f <= 1000.0)
    {
        bail!("--fps {f}: expected frames per second in (0, 1000]");
    }
    if !args.run.join("poses.csv").is_file() {
        bail!(
            "{}: not a track output folder (no poses.csv)",
            args.run.display()
        );
    }
    let model = crate::io::model::load_spec(&args.model)
        .with_context(|| format!("loading the model {}", args.model))?;
    let Some(rig) = &model.rig else {
        bail!("{}: the model has no skeleton", args.model);
    };
    let (fps, from) = match (args.fps, sequence_fps(&args.run)) {
        (Some(f), _) => (f, "--fps"),
        (None, Some(f)) => (f, "the sequence's timestamps"),
        (None, None) => (30.0, "the default"),
    };
    let report = if ext == "glb" {
        crate::export::gltf::export_run(&args.run, &model, fps, &args.output)?
    } else if ext == "csv" {
        crate::export::angles::export_run(&args.run, fps, &args.output)?
    } else {
        crate::export::bvh::export_run(&args.run, &rig.skeleton, fps, &args.output)?
    };
    println!(
        "wrote {} ({} frames at {fps:.2} fps from {from}; {} frames without a pose hold the one before)",
        args.output.display(),
        report.frames,
        report.held
    );
    Ok(())
}
