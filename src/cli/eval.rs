//! `avatar eval RUN... --truth GT [--label NAME]... [--svg PATH] [--json PATH]` (or
//! `avatar eval RUN GT`): Δ, per-joint errors and A(t) of tracker runs against ground truth, and
//! their A(t) curves on one SVG plot.

use crate::eval::{self, Evaluation, HEADLINE_THRESHOLDS_MM, JointStats};
use crate::io::ground_truth::{self, JointTrack};
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What a run folder holds: the tracker's output.
pub const RUN_FILE: &str = "joints.csv";
/// What a sequence folder holds: the ground truth.
pub const TRUTH_FILE: &str = "groundTruth.csv";
/// The plot's name beside the first run unless --svg says otherwise.
pub const DEFAULT_SVG: &str = "accuracy.svg";

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Δ is the mean distance (mm) between estimated and true joints over every frame of the ground
truth and the 13 evaluation joints it knows; A(t) is the share of those distances at most t mm.
Frames pair by frame number. Where the run reports nothing (a dropped or untracked frame, an
unknown joint) its last estimate of that joint stands in (its first one before it starts), so
skipping hard frames never lowers Δ; the coverage printed beside Δ is the share of the truth's
joints the run reported itself. Frames only the run has are counted and left out.

Inputs: each RUN is a joints.csv written by `avatar track`, or its output folder (joints.csv is
read from it). The ground truth is a groundTruth.csv, or a sequence folder holding one. Name it
with --truth; with exactly two inputs and no --truth, the second is the ground truth.

The A(t) curves (t = 0..200 mm, one per run) go to accuracy.svg beside the first run unless
--svg names another file; --json writes every number for scripts (docs/eval.md).

Examples:
  avatar eval out/joints.csv seq/groundTruth.csv
  avatar eval out seq
  avatar eval out-pso/joints.csv out-lm/joints.csv --truth seq/groundTruth.csv \\
      --label PSO --label LM --svg compare.svg --json metrics.json")]
pub struct Args {
    /// Runs to evaluate (joints.csv files or folders holding one). Without --truth: exactly two
    /// paths, RUN then GROUND_TRUTH.
    #[arg(required = true, value_name = "RUN")]
    pub inputs: Vec<PathBuf>,
    /// The ground truth: a groundTruth.csv, or a sequence folder holding one.
    #[arg(short, long, value_name = "CSV")]
    pub truth: Option<PathBuf>,
    /// A run's name in the text, the legend and the JSON; repeat once per run, in order
    /// [default: the run's folder name].
    #[arg(short, long, value_name = "NAME")]
    pub label: Vec<String>,
    /// Where to write the A(t) plot [default: accuracy.svg beside the first run].
    #[arg(long, value_name = "PATH", conflicts_with = "no_svg")]
    pub svg: Option<PathBuf>,
    /// Write no plot.
    #[arg(long)]
    pub no_svg: bool,
    /// Also write every metric (Δ, A at 50/80/100/150 mm, per-joint stats, the curve) as JSON.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
}

/// One run to evaluate: its file and its label.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInput {
    pub path: PathBuf,
    pub label: String,
}

impl Args {
    /// The runs and the ground-truth file, folders resolved, labels assigned.
    pub fn resolve(&self) -> Result<(Vec<RunInput>, PathBuf)> {
        let (runs, truth) = match (&self.truth, self.inputs.as_slice()) {
            (Some(truth), runs) => (runs.to_vec(), truth.clone()),
            (None, [run, truth]) => (vec![run.clone()], truth.clone()),
            (None, [_]) => crate::bail_input!(
                "no ground truth: give it as a second path (avatar eval RUN GROUND_TRUTH) or \
                 with --truth SEQ/groundTruth.csv"
            ),
            (None, many) => crate::bail_input!(
                "{} paths and no --truth: with several runs, name the ground truth with --truth",
                many.len()
            ),
        };
        if self.label.len() > runs.len() {
            crate::bail_input!(
                "{} --label values for {} run(s): give at most one per run",
                self.label.len(),
                runs.len()
            );
        }
        let paths: Vec<PathBuf> = runs.iter().map(|p| in_folder(p, RUN_FILE)).collect();
        let mut labels: Vec<String> = paths.iter().map(|p| default_label(p)).collect();
        // Default labels that collide fall back to the path, so the legend tells runs apart.
        let defaults = labels.clone();
        for (i, label) in labels.iter_mut().enumerate() {
            if defaults.iter().filter(|d| *d == label).count() > 1 {
                *label = paths[i].display().to_string();
            }
        }
        for (label, given) in labels.iter_mut().zip(&self.label) {
            label.clone_from(given);
        }
        let runs = paths
            .into_iter()
            .zip(labels)
            .map(|(path, label)| RunInput { path, label })
            .collect();
        Ok((runs, in_folder(&truth, TRUTH_FILE)))
    }

    /// The plot's path, or None with --no-svg.
    pub fn svg_path(&self, first_run: &Path) -> Option<PathBuf> {
        if self.no_svg {
            return None;
        }
        Some(self.svg.clone().unwrap_or_else(|| {
            first_run
                .parent()
                .map(|d| d.join(DEFAULT_SVG))
                .unwrap_or_else(|| PathBuf::from(DEFAULT_SVG))
        }))
    }
}

/// `path` itself, or `path/file` when `path` is a folder.
fn in_folder(path: &Path, file: &str) -> PathBuf {
    if path.is_dir() {
        path.join(file)
    } else {
        path.to_path_buf()
    }
}

/// A run's folder name for `.../NAME/joints.csv`, else the file's stem.
fn default_label(path: &Path) -> String {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    if path.file_name().is_some_and(|n| n == RUN_FILE)
        && let Some(folder) = path
            .parent()
            .and_then(|d| d.file_name())
            .map(|n| n.to_string_lossy().into_owned())
    {
        return folder;
    }
    stem
}

/// A(t) at the thresholds the method quotes, keyed by t in mm for scripts
/// (`run["accuracy"]["50"]`).
#[derive(Debug, Serialize)]
struct Headline {
    #[serde(rename = "50")]
    a50: f64,
    #[serde(rename = "80")]
    a80: f64,
    #[serde(rename = "100")]
    a100: f64,
    #[serde(rename = "150")]
    a150: f64,
}

#[derive(Debug, Serialize)]
struct RunJson<'a> {
    label: &'a str,
    path: String,
    /// Fractions 0..1.
    accuracy: Headline,
    #[serde(flatten)]
    evaluation: &'a Evaluation,
}

#[derive(Debug, Serialize)]
struct ReportJson<'a> {
    truth: String,
    runs: Vec<RunJson<'a>>,
}

pub fn run(args: &Args) -> Result<()> {
    let (runs, truth_path) = args.resolve()?;
    let truth = ground_truth::read(&truth_path)?;
    println!(
        "truth {}: {} frames",
        truth_path.display(),
        truth.frames.len()
    );
    let mut evaluations: Vec<Evaluation> = Vec::with_capacity(runs.len());
    for input in &runs {
        let track: JointTrack = ground_truth::read(&input.path)?;
        let evaluation = eval::compare(&track, &truth).with_context(|| {
            format!(
                "comparing {} with {}",
                input.path.display(),
                truth_path.display()
            )
        })?;
        println!();
        print_run(input, track.frames.len(), &evaluation);
        evaluations.push(evaluation);
    }
    if runs.len() > 1 {
        println!();
        print_comparison(&runs, &evaluations);
    }
    let labelled: Vec<(&str, &Evaluation)> = runs
        .iter()
        .map(|r| r.label.as_str())
        .zip(&evaluations)
        .collect();
    println!();
    if let Some(first) = runs.first()
        && let Some(svg) = args.svg_path(&first.path)
    {
        crate::io::atomic::write_bytes(&svg, eval::svg::accuracy_plot(&labelled).as_bytes())?;
        println!(
            "wrote {}: A(t) for t = 0..{} mm, {} run(s)",
            svg.display(),
            eval::CURVE_MAX_MM,
            runs.len()
        );
    }
    if let Some(json) = &args.json {
        let report = ReportJson {
            truth: truth_path.display().to_string(),
            runs: runs
                .iter()
                .zip(&evaluations)
                .map(|(input, evaluation)| {
                    let [a50, a80, a100, a150] = evaluation.headline().map(|(_, a)| a);
                    RunJson {
                        label: &input.label,
                        path: input.path.display().to_string(),
                        accuracy: Headline {
                            a50,
                            a80,
                            a100,
                            a150,
                        },
                        evaluation,
                    }
                })
                .collect(),
        };
        let mut text = serde_json::to_string_pretty(&report)?;
        text.push('\n');
        crate::io::atomic::write_bytes(json, text.as_bytes())?;
        println!("wrote {}: metrics of {} run(s)", json.display(), runs.len());
    }
    Ok(())
}

fn print_run(input: &RunInput, frames: usize, e: &Evaluation) {
    println!(
        "run {} ({}): {frames} frames",
        input.path.display(),
        input.label
    );
    println!(
        "  frames: {} in both, {} only in the truth (scored with the run's last estimate), {} only in the run (not evaluated)",
        e.frames_matched, e.frames_missing_in_run, e.frames_missing_in_truth
    );
    println!(
        "  joints: {} distances, {} of them held from the run's last estimate ({} unknown in the run's own frames); {} unknown in the truth; {} never estimated (left out)",
        e.distances, e.held, e.joints_unknown_in_run, e.joints_unknown_in_truth, e.unscored
    );
    println!(
        "  Δ = {:.1} mm over every truth frame, coverage {:.1} % (the share of the truth's joints the run reported itself)",
        e.delta_mm,
        100.0 * e.coverage
    );
    let headline: Vec<String> = e
        .headline()
        .iter()
        .map(|(t, a)| format!("A({t}) = {:.1} %", 100.0 * a))
        .collect();
    println!("  {}", headline.join("   "));
    println!(
        "  {:<12} {:>6} {:>8} {:>8} {:>8} {:>8}  (mm)",
        "joint", "n", "mean", "median", "p95", "max"
    );
    for s in &e.per_joint {
        println!("  {}", joint_row(s));
    }
}

fn joint_row(s: &JointStats) -> String {
    let mm = |v: f64| {
        if v.is_finite() {
            format!("{v:8.1}")
        } else {
            format!("{:>8}", "-")
        }
    };
    format!(
        "{:<12} {:>6} {} {} {} {}",
        s.joint,
        s.count,
        mm(s.mean_mm),
        mm(s.median_mm),
        mm(s.p95_mm),
        mm(s.max_mm)
    )
}

fn print_comparison(runs: &[RunInput], evaluations: &[Evaluation]) {
    let width = runs
        .iter()
        .map(|r| r.label.chars().count())
        .max()
        .unwrap_or(0)
        .max(3);
    let mut header = format!("{:<width$} {:>8} {:>9}", "run", "Δ (mm)", "coverage");
    for t in HEADLINE_THRESHOLDS_MM {
        header.push_str(&format!(" {:>8}", format!("A({t})")));
    }
    println!("{header}");
    for (input, e) in runs.iter().zip(evaluations) {
        let mut row = format!(
            "{:<width$} {:>8.1} {:>8.1}%",
            input.label,
            e.delta_mm,
            100.0 * e.coverage
        );
        for (_, a) in e.headline() {
            row.push_str(&format!(" {:>7.1}%", 100.0 * a));
        }
        println!("{row}");
    }
}
