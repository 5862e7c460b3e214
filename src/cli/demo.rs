//! `avatar demo -o DEMO/`: the whole pipeline on the built-in person, and `DEMO/report.html`.

use crate::demo::{self, DemoOptions, Progress};
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Runs synth scan -> scan -> rig -> decimate -> synth seq -> track -> eval on a built-in person
(nothing to download) and writes every stage's files into DEMO/ as its subcommand would:
scan/ (the simulated four-view scan), person.ply (the fused surface), person.glb and
person.joints.csv (the rigged scan), person.tri (the tracking model), seq/ (the RGBD
sequence), track/ (poses.csv, joints.csv, summary.json, log/), accuracy.svg, and report.html:
one self-contained page showing every stage. If a stage fails the demo stops with its error
and the report shows the stages that ran.

Examples:
  avatar demo -o demo
  avatar demo -o demo-f2 --person F2 --motion squat
  avatar demo -o demo-cmu --motion ../shared/fixtures/motions/cmu_02_03.bvh --frames 300")]
pub struct Args {
    /// Output folder (refused if it holds other files, unless --force; an earlier demo's
    /// folder is reused).
    #[arg(short, long)]
    pub output: PathBuf,
    /// The person: M1, F1, M2, F2, P, makehuman:<sliders> (after pipeline/fetch-makehuman), or
    /// a rigged model file.
    #[arg(long, default_value = "M1")]
    pub person: String,
    /// A built-in motion (arm-raise, squat, turn, jumping-jack, walk) or a BVH file.
    #[arg(long, default_value = "walk")]
    pub motion: String,
    /// The rig template [default: the next preset's body: M1 -> F1 -> M2 -> F2 -> M1; builtin
    /// for other persons].
    #[arg(long)]
    pub template: Option<String>,
    /// Frames a view of the simulated scan.
    #[arg(long, default_value_t = DemoOptions::default().scan_frames)]
    pub scan_frames: usize,
    /// Frames of the sequence to render and track (30 fps).
    #[arg(long, default_value_t = DemoOptions::default().frames)]
    pub frames: usize,
    /// Triangles of the tracking model.
    #[arg(long, default_value_t = DemoOptions::default().faces)]
    pub faces: usize,
    /// PSO particles per generation.
    #[arg(long, default_value_t = DemoOptions::default().particles)]
    pub particles: usize,
    /// PSO generations per frame.
    #[arg(long, default_value_t = DemoOptions::default().generations)]
    pub generations: usize,
    /// Tracked frames shown in the report.
    #[arg(long, default_value_t = DemoOptions::default().strip)]
    pub strip: usize,
    /// Seed of every random choice (scan noise, detector, swarm).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write into a folder that holds files already (the demo's files are replaced).
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: &Args) -> Result<()> {
    let options = DemoOptions {
        person: args.person.clone(),
        motion: args.motion.clone(),
        template: args.template.clone(),
        scan_frames: args.scan_frames,
        frames: args.frames,
        faces: args.faces,
        particles: args.particles,
        generations: args.generations,
        strip: args.strip,
        seed: args.seed,
        overwrite: args.force,
    };
    let pb = ProgressBar::new(0);
    pb.set_style(
        ProgressStyle::with_template("{spinner} {msg} {bar:25} {pos}/{len} ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.enable_steady_tick(Duration::from_millis(150));
    // Step reports come from worker threads; the bar is shared behind a lock.
    let bar = Mutex::new(pb);
    let summary = demo::run(&args.output, &options, &|p| {
        let pb = bar.lock().unwrap_or_else(|e| e.into_inner());
        match p {
            Progress::Stage(name) => {
                pb.set_message(name.to_string());
                pb.set_length(0);
                pb.set_position(0);
            }
            Progress::Step { done, total } => {
                pb.set_length(total as u64);
                pb.set_position(done as u64);
            }
            Progress::Done {
                stage,
                seconds,
                line,
            } => pb.suspend(|| println!("{stage:>16}: {line} ({seconds:.1} s)")),
        }
    });
    bar.into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .finish_and_clear();
    let summary = summary?;
    let total: f64 = summary.stages.iter().map(|(_, s)| s).sum();
    println!(
        "Δ = {:.1} mm ({:.1}% of joints within 100 mm); all stages {total:.0} s",
        summary.delta_mm,
        100.0 * summary.accuracy_at_100mm
    );
    println!("report: {}", summary.report.display());
    Ok(())
}
