//! `avatar detect SEQ [-o DIR]`: 2D joints for every colour frame with the built-in BlazePose.

use crate::detect::{BlazePose, install, run::detect_sequence};
use crate::io::sequence::Sequence;
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Writes one OpenPose BODY_25 JSON per colour frame (SEQ/dnnOut/<stem>.json unless -o says
otherwise), in colour-image pixels, confidence = BlazePose's visibility. A frame nobody is found
in gets a file with no people. Needs `avatar detector install` once.

Examples:
  avatar detector install
  avatar detect seq/walk
  avatar track seq/walk --model person.tri -o runs/walk")]
pub struct Args {
    /// The RGBD sequence folder (color/ is read).
    pub sequence: PathBuf,
    /// Where the JSON files go (default: SEQ/dnnOut/).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// The detector's models folder (default: the cache `avatar detector install` fills).
    #[arg(long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// Detect only in the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,
}

/// Loads the installed detector, or says how to install it.
pub fn load_detector(models: Option<&Path>) -> Result<BlazePose> {
    let dir = install::models_dir(models)?;
    if install::installed(&dir).is_none() {
        crate::bail_input!(
            "the built-in detector is not installed in {}: run `avatar detector install` (or pass --models DIR)",
            dir.display()
        );
    }
    BlazePose::load(&dir)
}

/// Runs the detector over `seq` into `out` with a progress bar; returns the summary line.
pub fn detect_with_progress(
    seq: &Sequence,
    model: &BlazePose,
    out: &Path,
    frames: Option<usize>,
) -> Result<String> {
    let total = frames.map_or(seq.len(), |n| n.min(seq.len()));
    let pb = ProgressBar::new(total as u64);
    pb.set_style(
        ProgressStyle::with_template("detecting {bar:30} {pos}/{len} frames, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let summary = detect_sequence(seq, model, out, frames, &|done, _| {
        pb.set_position(done as u64)
    })?;
    pb.finish_and_clear();
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    Ok(format!(
        "detected a person in {} of {} frames ({} without colour) at {:.1} fps, {} person-detector runs; wrote {}",
        summary.detected,
        summary.frames,
        summary.without_color,
        summary.fps,
        summary.detector_runs,
        out.display()
    ))
}

pub fn run(args: &Args) -> Result<()> {
    let seq = Sequence::open(&args.sequence)?;
    if !seq.has_color() {
        crate::bail_input!(
            "{}: the sequence has no colour frames (color/) to detect joints in",
            args.sequence.display()
        );
    }
    let model = load_detector(args.models.as_deref())?;
    let out = args
        .output
        .clone()
        .unwrap_or_else(|| args.sequence.join("dnnOut"));
    println!("{}", detect_with_progress(&seq, &model, &out, args.frames)?);
    Ok(())
}
