//! Subcommands: one thin file each, turning flags into library calls and results into text.

pub mod convert;
pub mod decimate;
pub mod demo;
pub mod detect;
pub mod detector;
pub mod eval;
pub mod export;
pub mod import;
pub mod info;
pub mod rig;
pub mod scan;
pub mod synth;
pub mod track;

use clap::{Parser, Subcommand};

/// Personalized rigged body models from one RGBD camera, and 3D pose tracking with them.
#[derive(Debug, Parser)]
#[command(name = "avatar", version, about, long_about = None)]
pub struct Cli {
    /// Worker threads for the parallel stages (default: one per core; RAYON_NUM_THREADS is
    /// read too). The outputs do not depend on it.
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
    #[command(subcommand)]
    pub command: Command,
}

/// A progress line for work with no count to show: what is being done and for how long (on
/// stderr, hidden when it is not a terminal).
pub(crate) fn spinner(message: &str) -> indicatif::ProgressBar {
    let spinner = indicatif::ProgressBar::new_spinner();
    spinner.set_style(
        indicatif::ProgressStyle::with_template("{spinner} {msg} ({elapsed})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
    );
    spinner.set_message(message.to_string());
    spinner.enable_steady_tick(std::time::Duration::from_millis(120));
    spinner
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The whole pipeline on the built-in person (scan, rig, decimate, track, eval) and an
    /// HTML report of every stage.
    Demo(demo::Args),
    /// Say what a file or folder is and what it holds.
    Info(info::Args),
    /// Convert a model between .ply, .obj, .glb and .tri (by extension).
    Convert(convert::Args),
    /// Simplify a model by quadric edge collapse into a compact .tri (rig carried).
    Decimate(decimate::Args),
    /// Fuse four T-pose views of a person into one watertight, coloured surface.
    Scan(scan::Args),
    /// Rig a T-pose scan: fit a template, carry its skeleton and skin weights over.
    Rig(rig::Args),
    /// Make synthetic scans and RGBD sequences of the built-in bodies, with exact ground truth.
    Synth(synth::Args),
    /// Turn a recording (TUM RGB-D folder, RealSense .bag, Azure Kinect .mkv, OpenNI .oni) into a sequence folder.
    Import(import::Args),
    /// Find 2D joints in every colour frame with the built-in BlazePose (OpenPose JSON out).
    Detect(detect::Args),
    /// Install (or check) the built-in detector's models.
    Detector(detector::Args),
    /// Track a person's 3D pose through an RGBD sequence with their rigged model.
    Track(track::Args),
    /// Score tracker runs against ground truth: Δ, per-joint errors, A(t) and its plot.
    Eval(eval::Args),
    /// Write a tracked run's motion for other tools (BVH, glTF animation, joint angles).
    Export(export::Args),
}

/// The exit status for a command that failed with `e`: [`crate::error::EXIT_BAD_INPUT`] when the
/// input is at fault (a marked error, a missing file, or a stage's typed refusal of its input or
/// options), else [`crate::error::EXIT_FAILURE`].
pub fn exit_code(e: &anyhow::Error) -> i32 {
    let refused = e.chain().any(|c| {
        c.is::<crate::decimate::DecimateError>() || c.is::<crate::track::options::InvalidOption>()
    });
    if refused || crate::error::is_bad_input(e) {
        crate::error::EXIT_BAD_INPUT
    } else {
        crate::error::EXIT_FAILURE
    }
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    if let Some(n) = cli.threads {
        if n == 0 {
            crate::bail_input!("--threads 0: at least one worker thread is needed");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| crate::error::bad_input(anyhow::anyhow!("--threads {n}: {e}")))?;
    }
    match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Info(args) => info::run(&args),
        Command::Convert(args) => convert::run(&args),
        Command::Decimate(args) => decimate::run(&args),
        Command::Scan(args) => scan::run(&args),
        Command::Rig(args) => rig::run(&args),
        Command::Synth(args) => synth::run(&args),
        Command::Import(args) => import::run(&args),
        Command::Detect(args) => detect::run(&args),
        Command::Detector(args) => detector::run(&args),
        Command::Track(args) => track::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Export(args) => export::run(&args),
    }
}
