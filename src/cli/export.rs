//! `avatar export RUN --model MODEL -o OUT.bvh|.glb`: a tracked run's motion for other tools.

use crate::error::InputResult;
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
        With --map: a robot's joint angles instead: frame; time_s; then every joint of the map
        (`<joint>_rad` or `_deg`, the map's unit), solved link by link: the robot's limbs pointed
        along the person's, its head and feet turned as the person's, angles outside a joint's
        limits clamped (counted). builtin:nao is the NAO H25's 24 joints in NAOqi's Body order;
        `--print-map nao` prints it to start another robot's (docs/export.md).
The frame rate is --fps, else the run's sequence's (timestamps.csv), else 30.

Examples:
  avatar track --model f2.tri seqs/f2 -o runs/f2
  avatar export runs/f2 --model f2.tri -o f2.bvh
  avatar export runs/f2 --model f2.tri -o nao.csv --map builtin:nao")]
pub struct Args {
    /// A `track` output folder (poses.csv, summary.json).
    #[arg(required_unless_present = "print_map")]
    pub run: Option<PathBuf>,
    /// The model the run was tracked with (its skeleton): a file or builtin:M1 ...
    #[arg(short, long, required_unless_present = "print_map")]
    pub model: Option<String>,
    /// The file to write (.bvh, .glb or .csv).
    #[arg(short, long, required_unless_present = "print_map")]
    pub output: Option<PathBuf>,
    /// A robot joint map (a .toml file, or builtin:nao): .csv output only.
    #[arg(long)]
    pub map: Option<String>,
    /// Prints a built-in joint map's file (nao) and exits.
    #[arg(long, value_name = "NAME", conflicts_with_all = ["run", "model", "output", "map"])]
    pub print_map: Option<String>,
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
    if let Some(name) = &args.print_map {
        let name = name.strip_prefix("builtin:").unwrap_or(name);
        let Some(text) = crate::io::joint_map::JointMap::builtin_text(name) else {
            crate::bail_input!("--print-map {name}: no such built-in joint map (there is: nao)");
        };
        print!("{text}");
        return Ok(());
    }
    let (Some(run), Some(model_spec), Some(output)) = (&args.run, &args.model, &args.output) else {
        bail!("export needs RUN, --model and -o (clap checks this)");
    };
    let ext = output
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !["bvh", "glb", "csv"].contains(&ext.as_str()) {
        crate::bail_input!(
            "{}: export writes .bvh, .glb and .csv files (from the output's extension)",
            output.display()
        );
    }
    if args.map.is_some() && ext != "csv" {
        crate::bail_input!(
            "--map writes a robot's joint angles as .csv, not .{ext} ({})",
            output.display()
        );
    }
    if let Some(f) = args.fps
        && !(f > 0.0 && f <= 1000.0)
    {
        crate::bail_input!("--fps {f}: expected frames per second in (0, 1000]");
    }
    if !run.join("poses.csv").is_file() {
        crate::bail_input!(
            "{}: not a track output folder (no poses.csv)",
            run.display()
        );
    }
    // The map before the model: a mistake in a hand-written file is the likelier one.
    let map = match &args.map {
        Some(spec) => Some(crate::io::joint_map::JointMap::load(spec).bad_input()?),
        None => None,
    };
    let model = crate::models::load_spec(model_spec)
        .with_context(|| format!("loading the model {model_spec}"))?;
    let Some(rig) = &model.rig else {
        crate::bail_input!("{model_spec}: the model has no skeleton");
    };
    let (fps, from) = match (args.fps, sequence_fps(run)) {
        (Some(f), _) => (f, "--fps"),
        (None, Some(f)) => (f, "the sequence's timestamps"),
        (None, None) => (30.0, "the default"),
    };
    let report = if let Some(map) = &map {
        let r = crate::export::robot::export_run(run, &rig.skeleton, map, fps, output)?;
        println!(
            "{}: {} joints in {}",
            r.robot,
            map.columns.len(),
            map.unit.suffix()
        );
        if !r.clamped.is_empty() {
            let list: Vec<String> = r.clamped.iter().map(|(j, n)| format!("{j} {n}")).collect();
            println!(
                "clamped to the robot's limits (frames): {}",
                list.join(", ")
            );
        }
        r.frames
    } else if ext == "glb" {
        crate::export::gltf::export_run(run, &model, fps, output)?
    } else if ext == "csv" {
        crate::export::angles::export_run(run, fps, output)?
    } else {
        crate::export::bvh::export_run(run, &rig.skeleton, fps, output)?
    };
    println!(
        "wrote {} ({} frames at {fps:.2} fps from {from}; {} frames without a pose hold the one before)",
        output.display(),
        report.frames,
        report.held
    );
    Ok(())
}
