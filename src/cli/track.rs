//! `avatar track --model person.tri SEQ -o OUT/`.

use crate::body::skinning::Blend;
use crate::error::InputResult;
use crate::io::sequence::Sequence;
use crate::track::run::{RunOptions, RunSummary, TruthScore, run as run_sequence};
use crate::track::{Device, InvalidOption, ObservationOptions, PsoOptions, TrackOptions, Weights};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

const INPUT: &str = "Input";
const LIVE: &str = "Live input";
const MODEL: &str = "Model";
const OBJECTIVE: &str = "Objective";
const OPTIMISER: &str = "Optimiser";
const DEVICE: &str = "Device";
const OUTPUT: &str = "Output";
const ABLATIONS: &str = "The plain method, for comparison";
const TESTING: &str = "Testing";

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Writes OUT/poses.csv (the 36-D pose per frame), OUT/joints.csv (the 13 evaluation joints,\ncamera frame, mm), OUT/summary.json (frames, fps, budget, failures; and the mean joint error\nwhen SEQ has groundTruth.csv) and, with --log, OUT/log/NNNNNN.svg per frame.\nWhile it runs, OUT/track.journal holds every frame tracked so far (removed at the end): a run\nstopped at any point continues with --resume.\n\nThe first frame, and any frame after the track is lost, starts from the detections: no manual\ninitialisation. Frames without detections are tracked on depth alone (until the subject has\nwalked out of the picture: those frames are left untracked); a frame that fails to read is\nreported and skipped.\n\nExamples:\n  avatar synth seq --person M1 --motion walk --frames 120 -o seq/m1\n  avatar track --model builtin:M1 seq/m1 -o runs/m1\n  avatar track --model person.tri seq/m1 -o runs/m1-joints --w-depth 0     (joints only)\n  avatar eval runs/m1/joints.csv seq/m1/groundTruth.csv"
)]
pub struct Args {
    /// The RGBD sequence folder (depth/, color/, dnnOut/, *.calib); not with --live.
    #[arg(required_unless_present = "live", conflicts_with = "live")]
    pub sequence: Option<PathBuf>,
    /// Detections folder (OpenPose JSON per frame stem) instead of SEQ/dnnOut/.
    #[arg(help_heading = INPUT, long)]
    pub joints: Option<PathBuf>,
    /// When the sequence has no detections, write the built-in detector's into SEQ/dnnOut/
    /// (for the next run) instead of OUT/dnnOut/.
    #[arg(help_heading = INPUT, long)]
    pub save_detections: bool,
    /// The built-in detector's models folder (default: the cache `avatar detector install`
    /// fills).
    #[arg(help_heading = INPUT, long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// Track only the first N frames (with --live: stop after N captured frames).
    #[arg(help_heading = INPUT, long)]
    pub frames: Option<usize>,
    /// Track a live sensor in real time instead of a folder: sim[:key=value,...] (the
    /// renderer as a sensor: person=M1,motion=walk,frames=300,fps=30,unregistered,furnished,
    /// detections=none), openni2[:URI] (Asus Xtion, PrimeSense, an .oni file; build with
    /// --features openni2), kinect[:INDEX] (Kinect v1; build with --features freenect).
    /// Frames the tracker has no time for are dropped, not queued; Ctrl-C stops and writes.
    #[arg(long, help_heading = LIVE, value_name = "SOURCE")]
    pub live: Option<String>,
    /// With --live: record every captured frame into DIR (the sequence layout, replayable
    /// with `avatar track DIR`).
    #[arg(long, help_heading = LIVE, value_name = "DIR", requires = "live")]
    pub record: Option<PathBuf>,
    /// With --record: replace DIR if it exists.
    #[arg(long, help_heading = LIVE, requires = "record")]
    pub force_record: bool,
    /// With --live: stop after this many seconds.
    #[arg(long, help_heading = LIVE, value_name = "SECONDS", requires = "live")]
    pub duration: Option<f64>,
    /// The rigged model: a .tri, .glb, ... file, or builtin:M1 / F1 / M2 / F2 / P.
    #[arg(help_heading = MODEL, short, long)]
    pub model: String,
    /// Dual-quaternion skinning instead of linear blend (slower, truer at twisted joints).
    #[arg(help_heading = MODEL, long)]
    pub dqs: bool,
    /// Output folder.
    #[arg(help_heading = OUTPUT, short, long)]
    pub output: PathBuf,
    /// Continue a stopped run (killed, out of power) from the last frame it wrote into OUT,
    /// with the same SEQ, model and options; the outputs are those of a run never stopped.
    #[arg(help_heading = OUTPUT, long)]
    pub resume: bool,
    /// PSO particles per generation.
    #[arg(long, default_value_t = PsoOptions::default().particles, help_heading = OPTIMISER)]
    pub particles: usize,
    /// PSO generations per frame.
    #[arg(long, default_value_t = PsoOptions::default().generations, help_heading = OPTIMISER)]
    pub generations: usize,
    /// Weight of the depth term E_D (0: joints only).
    #[arg(long, default_value_t = Weights::default().w_depth, help_heading = OBJECTIVE)]
    pub w_depth: f32,
    /// Weight of the joint term E_J (0: depth only).
    #[arg(long, default_value_t = Weights::default().w_joints, help_heading = OBJECTIVE)]
    pub w_joints: f32,
    /// Share of the 2D joint distance in E_J (the rest is 3D).
    #[arg(long, default_value_t = Weights::default().alpha, help_heading = OBJECTIVE)]
    pub alpha: f32,
    /// Tile side (px) each hypothesis is rendered into: WxH or W (square).
    #[arg(long, default_value_t = default_tile(), help_heading = OBJECTIVE)]
    pub tile: String,
    /// Canonical PSO: no perturbation of the limbs during the run.
    #[arg(help_heading = OPTIMISER, long)]
    pub canonical_pso: bool,
    /// Perturbed PSO: share of the particles that become a copy of the swarm's best with one
    /// limb disturbed, every 3rd generation.
    #[arg(help_heading = OPTIMISER, long, default_value_t = PsoOptions::default().perturb_share)]
    pub perturb_share: f32,
    /// Perturbed PSO: largest disturbance of one angle (radians).
    #[arg(help_heading = OPTIMISER, long, default_value_t = PsoOptions::default().perturb_rad)]
    pub perturb_rad: f32,
    /// Perturbed PSO: disturb only the limbs whose end joint is detected (and the head and
    /// spine), not the unseen ones.
    #[arg(help_heading = OPTIMISER, long)]
    pub perturb_seen_only: bool,
    /// Perturb only in this first share of each frame's generations (1: all of them).
    #[arg(help_heading = OPTIMISER, long, default_value_t = PsoOptions::default().perturb_until, value_name = "SHARE")]
    pub perturb_until: f32,
    /// Perturbed PSO: disturb the particle's own position instead of a copy of the swarm's
    /// best pose.
    #[arg(help_heading = OPTIMISER, long)]
    pub perturb_in_place: bool,
    /// Before each of these frames (places in the sequence, 0 first: 120,4000), replace the
    /// track by a wrong pose, the body turned a quarter and moved 400 mm sideways, to measure
    /// how soon the tracker recovers (`pipeline/soak`); the summary lists where it was forced.
    #[arg(help_heading = TESTING, long, value_name = "FRAMES", value_delimiter = ',')]
    pub force_wrong_pose: Vec<usize>,
    /// Where hypotheses are rendered and scored: cpu, gpu (wgpu: Vulkan, or GL), or auto (a
    /// hardware GPU when one is found, else the CPU).
    #[arg(help_heading = DEVICE, long, default_value = "auto", value_parser = parse_device)]
    pub device: Device,
    /// Write a per-frame SVG log into OUT/log/.
    #[arg(help_heading = OUTPUT, long)]
    pub log: bool,
    /// With --log, log only every N-th frame (from the first).
    #[arg(help_heading = OUTPUT, long, default_value_t = 1, value_name = "N", requires = "log")]
    pub log_every: usize,
    /// Seed of the swarm's random numbers (runs are reproducible).
    #[arg(long, default_value_t = TrackOptions::default().seed, help_heading = OPTIMISER)]
    pub seed: u64,
    /// Do not seed each frame's swarm with the arms refitted to their detected joints (the
    /// plain method, for comparison).
    #[arg(help_heading = ABLATIONS, long)]
    pub no_limb_refit: bool,
    /// Let the swarm move limbs that have left the image (the plain method, for comparison)
    /// instead of holding them until they are seen again.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_hold_unseen: bool,
    /// Keep the lifted depth of every detected elbow and wrist (the plain method, for
    /// comparison) instead of ignoring those well in front of their shoulder (hidden arms).
    #[arg(help_heading = ABLATIONS, long)]
    pub no_hidden_gate: bool,
    /// Turn a fresh start's root by the shoulders' and hips' lifted depths alone (the plain
    /// method, for comparison) instead of also by how much the image foreshortens them.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_foreshortened_start: bool,
    /// Keep the root guess's facing from the torso alone (the plain method, for comparison)
    /// instead of turning it when the face and feet detections say the side-on person looks
    /// the other way.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_facing_cue: bool,
    /// Start without a root guess when a side-on person's shoulders and hips give no
    /// left-right vector (the plain method; after a loss the lost solution's facing is kept)
    /// instead of facing the person the way a clear face-and-feet cue says.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_side_on_start: bool,
    /// Fit limbs without a detected joint to nothing in a (re)initialisation (the plain
    /// method, for comparison) instead of starting them in the relaxed standing pose.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_rest_undetected: bool,
    /// After a loss, restart from the detections alone (the plain method) instead of letting
    /// the lost solution's own root compete with the detected one.
    #[arg(help_heading = ABLATIONS, long)]
    pub reinit_from_detections: bool,
    /// After a loss, take the re-initialisation whatever it scores (the plain method) instead
    /// of keeping it only when it explains the frame better than the continued track.
    #[arg(help_heading = ABLATIONS, long)]
    pub reinit_always: bool,
    /// Judge a track lost by its joints against the detections alone (the plain method)
    /// instead of also by its depth term rising far above its level of the last second, which
    /// catches a body turned or shifted whose joints still fit the image.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_depth_loss: bool,
    /// Judge the depth term by its far rises alone (the plain method) instead of also by a
    /// smaller rise that holds for a few frames, which catches a wrong pose the swarm half
    /// corrected (a pelvis left turned, the spine twisted back to fit the shoulders).
    #[arg(help_heading = ABLATIONS, long)]
    pub no_depth_drift: bool,
    /// (Re)initialise from the image-led joints fit alone (the plain method) instead of also
    /// fitting with the lifted 3D joints weighted up and starting from the better of the two.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_init_depth_fit: bool,
    /// Leave each arm's depth branch to the swarm (the plain method) instead of also trying it
    /// mirrored about its shoulder (reaching towards the camera or as far behind the body,
    /// which the image cannot tell apart) every frame and after every (re)initialisation.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_mirror_arms: bool,
    /// Start (and restart after a loss) from the detections as labelled (the plain method)
    /// instead of also trying them with the arms' left and right exchanged, then the legs', and
    /// keeping each exchange that explains the frame better.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_swapped_start: bool,
    /// Take every frame's detections as labelled (the plain method) instead of putting an arm
    /// or leg pair back to its own sides when the detector swapped them against the track.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_unswap: bool,
    /// Let the swarm move an arm or leg none of whose joints is detected (the plain method)
    /// instead of holding its elbow and wrist (knee and ankle) where the last frame had them.
    #[arg(help_heading = ABLATIONS, long)]
    pub no_carry_undetected: bool,
    /// Keep reporting the last solution after the subject has walked out of the picture (no
    /// detection, torso outside the image) instead of leaving those frames untracked.
    #[arg(help_heading = OUTPUT, long)]
    pub track_out_of_view: bool,
}

fn default_tile() -> String {
    let o = ObservationOptions::default();
    if o.tile_w == o.tile_h {
        o.tile_w.to_string()
    } else {
        format!("{}x{}", o.tile_w, o.tile_h)
    }
}

/// The flag that sets a field of `TrackOptions`, for the library's refusals.
fn flag_of(field: &str) -> &str {
    match field {
        "pso.particles" => "--particles",
        "pso.generations" => "--generations",
        "pso.perturb_until" => "--perturb-until",
        "weights.w_depth" => "--w-depth",
        "weights.w_joints" => "--w-joints",
        "weights.alpha" => "--alpha",
        "observation.tile" => "--tile",
        other => other,
    }
}

fn flag_error(e: InvalidOption) -> anyhow::Error {
    crate::error::bad_input(anyhow::anyhow!("{}: {}", flag_of(e.field), e.problem))
}

fn parse_device(s: &str) -> Result<Device, String> {
    Device::parse(s).map_err(|e| e.to_string())
}

fn parse_tile(s: &str) -> Result<(u32, u32)> {
    let parse = |v: &str| {
        v.trim()
            .parse::<u32>()
            .with_context(|| format!("--tile {s:?}: expected W or WxH in pixels"))
            .bad_input()
    };
    match s.split_once(['x', 'X']) {
        Some((w, h)) => Ok((parse(w)?, parse(h)?)),
        None => {
            let w = parse(s)?;
            Ok((w, w))
        }
    }
}

pub fn run(args: &Args) -> Result<()> {
    let options = track_options(args)?;
    if args.dqs && args.device == Device::Gpu {
        crate::bail_input!(
            "--dqs is CPU only (the GPU scorer skins with linear blending): drop --dqs or use --device cpu"
        );
    }
    options.validate().map_err(flag_error)?;
    if let Some(d) = &args.joints
        && !d.is_dir()
    {
        crate::bail_input!("{}: --joints is not a folder", d.display());
    }
    let model = crate::models::load_spec(&args.model)
        .with_context(|| format!("loading the model {}", args.model))?;
    if model.rig.is_none() {
        crate::bail_input!(
            "{}: the model has no skeleton and skin weights (rig it with `avatar rig`)",
            args.model
        );
    }
    if let Some(spec) = &args.live {
        if !args.force_wrong_pose.is_empty() {
            crate::bail_input!(
                "--force-wrong-pose is for recorded sequences (the soak run); a live run cannot be repeated to compare"
            );
        }
        if args.resume {
            crate::bail_input!(
                "--resume continues a recorded sequence's run; a live sensor's frames cannot be had again (record them with --record DIR, then track DIR)"
            );
        }
        return run_live(args, spec, &model, &options);
    }
    let sequence = args
        .sequence
        .as_deref()
        .context("a sequence folder or --live SOURCE is needed")?;
    let seq = Sequence::open(sequence)?;
    if seq.is_empty() {
        crate::bail_input!("{}: the sequence has no depth frames", sequence.display());
    }
    let joints_dir = detections_dir(args, &seq, sequence)?;
    let total = args.frames.map_or(seq.len(), |n| n.min(seq.len()));
    let pb = ProgressBar::new(total as u64);
    pb.set_style(
        ProgressStyle::with_template("tracking {bar:30} {pos}/{len} frames, {msg}, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let run_options = RunOptions {
        joints_dir,
        log: args.log,
        log_every: args.log_every,
        max_frames: args.frames,
        resume: args.resume,
        wrong_pose_at: args.force_wrong_pose.clone(),
    };
    let mut summary = run_sequence(
        &seq,
        &model,
        &options,
        &run_options,
        &args.output,
        &|done, _, fps| {
            pb.set_position(done as u64);
            pb.set_message(format!("{fps:.1} fps"));
        },
    )
    .with_context(|| format!("tracking {}", sequence.display()))?;
    summary.score(&args.output, against_truth)?;
    pb.finish_and_clear();
    print_summary(&summary);
    println!("wrote {}", args.output.display());
    Ok(())
}

/// The tracker's options from the flags.
fn track_options(args: &Args) -> Result<TrackOptions> {
    let (tile_w, tile_h) = parse_tile(&args.tile)?;
    Ok(TrackOptions {
        pso: PsoOptions {
            particles: args.particles,
            generations: args.generations,
            perturb: !args.canonical_pso,
            perturb_share: args.perturb_share,
            perturb_rad: args.perturb_rad,
            perturb_until: args.perturb_until,
            perturb_from_best: !args.perturb_in_place,
            ..PsoOptions::default()
        },
        weights: Weights {
            w_depth: args.w_depth,
            w_joints: args.w_joints,
            alpha: args.alpha,
            ..Weights::default()
        },
        observation: ObservationOptions {
            tile_w,
            tile_h,
            ..ObservationOptions::default()
        },
        blend: if args.dqs {
            Blend::DualQuaternion
        } else {
            Blend::Linear
        },
        seed: args.seed,
        device: args.device,
        limb_refit: !args.no_limb_refit,
        hold_unseen_limbs: !args.no_hold_unseen,
        hidden_joint_gate: !args.no_hidden_gate,
        foreshortened_start: !args.no_foreshortened_start,
        drop_out_of_view: !args.track_out_of_view,
        facing_cue: !args.no_facing_cue,
        side_on_start: !args.no_side_on_start,
        rest_undetected_limbs: !args.no_rest_undetected,
        perturb_seen_limbs_only: args.perturb_seen_only,
        reinit_keeps_track: !args.reinit_from_detections,
        reinit_competes: !args.reinit_always,
        depth_loss_ratio: if args.no_depth_loss {
            0.0
        } else {
            TrackOptions::default().depth_loss_ratio
        },
        depth_drift_ratio: if args.no_depth_loss || args.no_depth_drift {
            0.0
        } else {
            TrackOptions::default().depth_drift_ratio
        },
        init_depth_fit: !args.no_init_depth_fit,
        mirror_arms: !args.no_mirror_arms,
        swapped_start: !args.no_swapped_start,
        unswap_limbs: !args.no_unswap,
        carry_undetected_limbs: !args.no_carry_undetected,
        ..TrackOptions::default()
    })
}

/// Where the frames' detections are read from: `--joints DIR`, the sequence's `dnnOut/`
/// (`None`), or, when it has none, the built-in detector's, made here.
fn detections_dir(args: &Args, seq: &Sequence, sequence: &Path) -> Result<Option<PathBuf>> {
    // Every start is a fit to the detections: without any, the built-in detector makes them.
    let detections = match &args.joints {
        Some(d) => crate::io::sequence::list_detections(d)?.len(),
        None => seq.detections_count(),
    };
    if detections == 0 {
        let missing = match &args.joints {
            Some(d) => format!("{} holds no .json file", d.display()),
            None => "no dnnOut/ folder, or no .json file in it named like a frame".into(),
        };
        if let Some(d) = &args.joints {
            crate::bail_input!(
                "{}: --joints holds no .json file named like a frame of {} (OpenPose BODY_25 or \
                 COCO-18 JSON per colour frame; `*_keypoints.json` names are read)",
                d.display(),
                sequence.display()
            );
        }
        if !seq.has_color() {
            crate::bail_input!(
                "{}: no 2D joint detections for its frames ({missing}) and no colour frames to \
                 detect them in: the tracker starts from them. Write OpenPose BODY_25 (or COCO-18) \
                 JSON per frame there or pass --joints DIR",
                sequence.display()
            );
        }
        // A stopped run's tracking began only once its detections were all written: resuming,
        // they are taken as they are instead of detected again.
        let made = args.output.join("dnnOut");
        if args.resume
            && !args.save_detections
            && made.is_dir()
            && args.output.join(crate::track::journal::FILE).is_file()
        {
            eprintln!(
                "{}: resuming with the detections the stopped run made in {}",
                sequence.display(),
                made.display()
            );
            return Ok(Some(made));
        }
        let detector = super::detect::load_detector(args.models.as_deref()).with_context(|| {
            format!(
                "{}: no 2D joint detections for its frames ({missing}), which the tracker starts \
                 from; either install the built-in detector, or write OpenPose BODY_25 (or COCO-18) \
                 JSON per colour frame (OpenPose's `--write_json`) or pass --joints DIR",
                sequence.display()
            )
        })?;
        let out = if args.save_detections {
            sequence.join("dnnOut")
        } else {
            args.output.join("dnnOut")
        };
        eprintln!(
            "{}: no detections; finding the joints with the built-in BlazePose into {}",
            sequence.display(),
            out.display()
        );
        let line = super::detect::detect_with_progress(seq, &detector, &out, args.frames)?;
        eprintln!("{line}");
        return Ok(Some(out));
    }
    Ok(args.joints.clone())
}

/// A run's joints against the truth, as its summary reports them: the tracker and `eval` are
/// stages side by side, so they meet here.
fn against_truth(
    run: &crate::io::ground_truth::JointTrack,
    truth: &crate::io::ground_truth::JointTrack,
) -> Option<TruthScore> {
    let ev = crate::eval::compare(run, truth).ok()?;
    Some(TruthScore {
        delta_mm: ev.delta_mm,
        accuracy_at_100mm: ev.accuracy_at(100.0),
        coverage: ev.coverage,
    })
}

/// The run's outcome in a few lines: frames, scorer, GPU timings, and Δ where there is truth.
fn print_summary(summary: &RunSummary) {
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "tracked {} of {} frames at {:.2} fps ({} x {} PSO, {} tile, {} triangles); {} without detections, {} unreadable, {} missing, {} (re)initialisations, {} with limbs' sides put back",
        summary.tracked,
        summary.frames,
        summary.fps,
        summary.particles,
        summary.generations,
        summary.tile,
        summary.model_triangles,
        summary.without_detections,
        summary.failed_reads,
        summary.missing_frames,
        summary.initialisations,
        summary.unswapped_frames.len()
    );
    println!("scorer: {}", summary.scorer);
    if let Some(g) = &summary.gpu
        && g.batches > 0
    {
        let per = |x: f64| 1e3 * x / g.batches as f64;
        println!(
            "GPU per batch of {:.0} hypotheses: upload {:.2} ms, render {:.2} ms, joint terms while it runs {:.3} ms, wait {:.2} ms, readback {:.2} ms",
            g.hypotheses as f64 / g.batches as f64,
            per(g.upload_s),
            per(g.render_s),
            per(g.overlap_s),
            per(g.wait_s),
            per(g.readback_s)
        );
        if g.gpu_timed {
            println!(
                "  on the GPU: render pass {:.3} ms, scoring pass {:.3} ms",
                per(g.gpu_render_s),
                per(g.gpu_score_s)
            );
        }
    }
    if let Some(d) = summary.delta_mm {
        println!(
            "against groundTruth.csv: mean joint error {d:.1} mm over every truth frame (coverage {:.1}%), {:.1}% of joints within 100 mm",
            100.0 * summary.coverage.unwrap_or(0.0),
            100.0 * summary.accuracy_at_100mm.unwrap_or(0.0)
        );
    }
}

fn run_live(
    args: &Args,
    spec: &str,
    model: &crate::body::Model,
    options: &TrackOptions,
) -> Result<()> {
    if args.log || args.joints.is_some() || args.save_detections {
        crate::bail_input!(
            "--log, --joints and --save-detections read or write a sequence folder: record the live run with --record DIR and track DIR"
        );
    }
    let max_duration = match args.duration {
        Some(s) if s.is_finite() && s > 0.0 => Some(std::time::Duration::from_secs_f64(s)),
        Some(s) => crate::bail_input!("--duration {s}: expected a number of seconds above 0"),
        None => None,
    };
    let source = crate::track::live::open_source(spec)?;
    let detector = if source.detects() {
        None
    } else {
        Some(super::detect::load_detector(args.models.as_deref()).with_context(|| {
            format!("--live {spec}: the tracker starts from 2D joints, which the built-in detector finds in each colour frame")
        })?)
    };
    eprintln!("live: {}", source.describe());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C while the outputs are written ends the process the usual way.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, std::sync::atomic::Ordering::Relaxed) {
                std::process::exit(130);
            }
        });
    }
    let pb = ProgressBar::new_spinner().with_style(
        ProgressStyle::with_template("live {spinner} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let live = crate::track::live::LiveOptions {
        record: args.record.clone(),
        overwrite_record: args.force_record,
        max_frames: args.frames,
        max_duration,
    };
    let mut summary = crate::track::live::run_live(
        source,
        model,
        options,
        &live,
        detector.as_ref(),
        &args.output,
        &stop,
        &|p| {
            pb.set_message(format!(
                "captured {}, tracked {}, dropped {}, {:.1} fps, latency {:.0} ms (Ctrl-C stops)",
                p.captured, p.tracked, p.dropped, p.tracked_fps, p.latency_ms
            ));
            pb.tick();
        },
    )?;
    summary.score(&args.output, against_truth)?;
    pb.finish_and_clear();
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(l) = &summary.live {
        println!(
            "live: {} frames captured at {:.0} Hz in {:.1} s; tracked {} ({:.2} fps), dropped {} (the tracker busy), {} skipped by the sensor, {} unreadable; latency mean {:.0} ms, 95% {:.0} ms, max {:.0} ms; detections: {}",
            l.captured,
            l.sensor_hz,
            l.wall_s,
            summary.tracked,
            l.tracked_fps,
            l.dropped,
            l.sensor_gaps,
            l.unreadable,
            l.latency_mean_ms,
            l.latency_p95_ms,
            l.latency_max_ms,
            l.detector
        );
        if let Some(d) = &l.record_dir {
            println!(
                "recorded {} frames into {d} (replay: avatar track {d} --model ...)",
                l.recorded
            );
        }
    }
    if let Some(d) = summary.delta_mm {
        println!(
            "against the simulation's truth: mean joint error {d:.1} mm over every captured frame (a dropped frame holds the last pose; coverage {:.1}%)",
            100.0 * summary.coverage.unwrap_or(0.0)
        );
    }
    println!("wrote {}", args.output.display());
    Ok(())
}
