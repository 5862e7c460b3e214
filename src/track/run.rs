//! A whole recorded sequence through the tracker: frames read ahead on a second thread, a bad
//! frame reported and skipped, every frame journalled as it is tracked (so a stopped run can be
//! resumed: `journal`), results written atomically at the end, and a summary.

use super::journal::{self, Entry, Header, Journal, Outcome, Tracked};
use super::log::frame_svg;
use super::options::TrackOptions;
use super::tracker::{FrameEstimate, Tracker};
use crate::body::Model;
use crate::geom::registration::ColorToDepth;
use crate::io::depth;
use crate::io::ground_truth::{self, JointSet, JointTrack};
use crate::io::openpose::{self, Detections};
use crate::io::sequence::Sequence;
use crate::io::tracker_csv::{self, PoseRow};
use anyhow::{Context, Result};
use nalgebra::Point2;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

/// Where the tracker writes and what it reads besides the sequence.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Detections folder instead of `SEQ/dnnOut/` (`--joints DIR`).
    pub joints_dir: Option<PathBuf>,
    /// Write `OUT/log/NNNNNN.svg` per frame.
    pub log: bool,
    /// With `log`, write only every n-th frame's (from the first; 0 and 1: every frame).
    pub log_every: usize,
    /// Track at most this many frames (from the first).
    pub max_frames: Option<usize>,
    /// Continue the run whose journal is in the output folder from its last written frame,
    /// instead of starting afresh (`--resume`).
    pub resume: bool,
    /// Frames (places in the sequence, 0 first) before which the tracker's solution is
    /// replaced by a wrong one ([`Tracker::force_wrong_pose`]): the soak run's measure of
    /// recovery (`--force-wrong-pose`).
    pub wrong_pose_at: Vec<usize>,
}

/// What a run did: written as `OUT/summary.json` and printed.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub sequence: String,
    pub model_triangles: usize,
    pub scorer: String,
    pub frames: usize,
    pub tracked: usize,
    /// Frames whose files could not be read (skipped, each named in `warnings`).
    pub failed_reads: usize,
    /// Frame numbers missing between the depth files (lost frames: a gap in the numbering);
    /// not in `frames`, but scored against the truth like any untracked frame.
    pub missing_frames: u64,
    /// Frames with no usable detection (tracked on depth alone).
    pub without_detections: usize,
    /// Frames that could not be tracked at all (no detection and nothing to carry over).
    pub untracked: usize,
    /// Frames that started from the detections (the first one, and after each loss).
    pub initialisations: usize,
    pub losses: usize,
    /// Frame numbers of the (re)initialisations and of the losses, for diagnosing a run.
    pub initialised_frames: Vec<u64>,
    pub lost_frames: Vec<u64>,
    /// Frames whose detections had an arm or leg pair put back to its own sides.
    pub unswapped_frames: Vec<u64>,
    /// Places in the sequence (0 first) where a wrong pose was forced (`--force-wrong-pose`;
    /// only there when asked for).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub forced_wrong_pose_frames: Vec<u64>,
    pub particles: usize,
    pub generations: usize,
    pub tile: String,
    pub w_depth: f32,
    pub w_joints: f32,
    pub alpha: f32,
    pub perturbed_pso: bool,
    /// Tracking time only (reading overlaps it), seconds.
    pub tracking_s: f64,
    pub fps: f64,
    pub evaluations_per_frame: f64,
    /// Mean joint error against `groundTruth.csv` when the sequence has it (never read by the
    /// tracker itself).
    pub delta_mm: Option<f64>,
    pub accuracy_at_100mm: Option<f64>,
    /// The share of the truth's joint positions the run reported itself (Δ holds the last
    /// estimate over the rest: `eval::compare`).
    pub coverage: Option<f64>,
    pub warnings: Vec<String>,
    /// Where the GPU scorer's time went (host-side split), when it ran.
    pub gpu: Option<crate::render::gpu::GpuTimings>,
    /// A live run's sensor, frame drops and latency (`avatar track --live`).
    pub live: Option<super::live::LiveStats>,
    /// The frames a resumed run found already tracked in its journal (the rest were tracked by
    /// the last resume); absent for a run never stopped. Only the timings (`tracking_s`, `fps`,
    /// `gpu`) differ from an unbroken run's: `tracking_s` sums every part's frames, `gpu` is
    /// the last part's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resumed_at: Option<usize>,
    /// The run's joints and the ground truth they are to be scored against, when the input had
    /// any: Δ is the `eval` stage's, beside this one, so whoever combines the two fills
    /// `delta_mm`, `accuracy_at_100mm` and `coverage` ([`RunSummary::score`]).
    #[serde(skip)]
    pub to_score: Option<ToScore>,
}

/// A run's joints and the truth of the same frames (never seen by the tracker).
#[derive(Debug, Clone)]
pub struct ToScore {
    pub run: JointTrack,
    pub truth: JointTrack,
}

/// A run against ground truth, as its summary reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthScore {
    /// Mean joint error over every truth frame.
    pub delta_mm: f64,
    /// The share of joints within 100 mm.
    pub accuracy_at_100mm: f64,
    /// The share of the truth's joint positions the run reported itself.
    pub coverage: f64,
}

impl RunSummary {
    /// A run about to start: its settings filled in, its counts zero.
    pub(crate) fn start(
        sequence: String,
        model: &Model,
        tracker: &Tracker,
        options: &TrackOptions,
        frames: usize,
        warnings: Vec<String>,
    ) -> RunSummary {
        RunSummary {
            sequence,
            model_triangles: model.mesh.triangles.len(),
            scorer: tracker.scorer().describe(),
            frames,
            tracked: 0,
            failed_reads: 0,
            missing_frames: 0,
            without_detections: 0,
            untracked: 0,
            initialisations: 0,
            losses: 0,
            initialised_frames: Vec::new(),
            lost_frames: Vec::new(),
            unswapped_frames: Vec::new(),
            forced_wrong_pose_frames: Vec::new(),
            particles: options.pso.particles,
            generations: options.pso.generations,
            tile: format!(
                "{}x{}",
                options.observation.tile_w, options.observation.tile_h
            ),
            w_depth: options.weights.w_depth,
            w_joints: options.weights.w_joints,
            alpha: options.weights.alpha,
            perturbed_pso: options.pso.perturb,
            tracking_s: 0.0,
            fps: 0.0,
            evaluations_per_frame: 0.0,
            delta_mm: None,
            accuracy_at_100mm: None,
            coverage: None,
            warnings,
            gpu: None,
            live: None,
            resumed_at: None,
            to_score: None,
        }
    }

    /// Fills Δ through `compare` (the run's joints, the truth: `None` when they cannot be
    /// compared) and rewrites `summary.json` in `out_dir`, when the run had ground truth.
    pub fn score(
        &mut self,
        out_dir: &Path,
        compare: impl FnOnce(&JointTrack, &JointTrack) -> Option<TruthScore>,
    ) -> Result<()> {
        let Some(s) = self
            .to_score
            .as_ref()
            .and_then(|t| compare(&t.run, &t.truth))
        else {
            return Ok(());
        };
        self.delta_mm = Some(s.delta_mm);
        self.accuracy_at_100mm = Some(s.accuracy_at_100mm);
        self.coverage = Some(s.coverage);
        self.write(out_dir)
    }

    /// `summary.json` in `out_dir`.
    pub fn write(&self, out_dir: &Path) -> Result<()> {
        let json = serde_json::to_string_pretty(self)?;
        crate::io::atomic::write_bytes(&out_dir.join("summary.json"), json.as_bytes())
    }
}

/// The estimates of a run as they come, recorded or live, and the files they end in.
pub(crate) struct Accumulator {
    rows: Vec<PoseRow>,
    joints: Vec<(u64, JointSet)>,
    evaluations: usize,
    pub summary: RunSummary,
}

impl Accumulator {
    pub fn new(summary: RunSummary) -> Accumulator {
        Accumulator {
            rows: Vec::with_capacity(summary.frames),
            joints: Vec::with_capacity(summary.frames),
            evaluations: 0,
            summary,
        }
    }

    /// A frame whose depth could not be read.
    pub fn unreadable(&mut self, stem: &str, e: &anyhow::Error) {
        self.summary
            .warnings
            .push(format!("frame {stem}: skipped: {e:#}"));
        self.count(&Outcome::Unreadable);
    }

    /// One frame's outcome; the estimate back for the caller's log.
    pub fn add(
        &mut self,
        frame_no: u64,
        stem: &str,
        estimate: Result<Option<FrameEstimate>>,
    ) -> Option<FrameEstimate> {
        self.take(frame_no, stem, estimate).1
    }

    /// [`Accumulator::add`], with the outcome as the journal keeps it.
    fn take(
        &mut self,
        frame_no: u64,
        stem: &str,
        estimate: Result<Option<FrameEstimate>>,
    ) -> (Outcome, Option<FrameEstimate>) {
        match estimate {
            Ok(Some(e)) => {
                let outcome = Outcome::Tracked(Box::new(Tracked::of(frame_no, &e)));
                self.count(&outcome);
                (outcome, Some(e))
            }
            Ok(None) => {
                self.count(&Outcome::Untracked);
                (Outcome::Untracked, None)
            }
            Err(e) => {
                self.unreadable(stem, &e);
                (Outcome::Unreadable, None)
            }
        }
    }

    /// A frame the journal holds, as though it had been tracked now.
    fn replay(&mut self, entry: &Entry) {
        self.summary.warnings.extend(entry.warnings.iter().cloned());
        if entry.forced_wrong_pose {
            self.forced_wrong_pose(entry.index);
        }
        self.count(&entry.outcome);
    }

    fn forced_wrong_pose(&mut self, index: usize) {
        self.summary.forced_wrong_pose_frames.push(index as u64);
    }

    fn count(&mut self, outcome: &Outcome) {
        let summary = &mut self.summary;
        match outcome {
            Outcome::Tracked(t) => {
                summary.tracked += 1;
                summary.without_detections += t.without_detections as usize;
                summary.initialisations += t.initialised as usize;
                summary.losses += t.lost as usize;
                if t.initialised {
                    summary.initialised_frames.push(t.frame);
                }
                if t.lost {
                    summary.lost_frames.push(t.frame);
                }
                if t.unswapped {
                    summary.unswapped_frames.push(t.frame);
                }
                self.evaluations += t.evaluations;
                self.rows.push(PoseRow {
                    frame: t.frame,
                    values: t.pose,
                });
                self.joints.push((t.frame, t.joints.map(Some)));
            }
            Outcome::Untracked => {
                summary.untracked += 1;
                summary.without_detections += 1;
            }
            Outcome::Unreadable => summary.failed_reads += 1,
        }
    }

    /// Writes `poses.csv`, `joints.csv` and `summary.json`, and keeps `truth` (never seen by
    /// the tracker) beside the run's joints for the caller to score ([`RunSummary::score`]).
    pub fn finish(
        mut self,
        tracker: &Tracker,
        tracking_s: f64,
        truth: Option<&JointTrack>,
        out_dir: &Path,
    ) -> Result<RunSummary> {
        let summary = &mut self.summary;
        summary.tracking_s = tracking_s;
        summary.fps = fps(summary.tracked, tracking_s);
        summary.scorer = tracker.scorer().describe();
        summary.gpu = tracker.scorer().gpu_timings();
        summary.evaluations_per_frame = self.evaluations as f64 / summary.tracked.max(1) as f64;
        let track = JointTrack::from_frames(self.joints)?;
        tracker_csv::write_poses(&out_dir.join("poses.csv"), &self.rows)?;
        ground_truth::write(&out_dir.join("joints.csv"), &track)?;
        self.summary.write(out_dir)?;
        if let Some(truth) = truth
            && !track.frames.is_empty()
        {
            self.summary.to_score = Some(ToScore {
                run: track,
                truth: truth.clone(),
            });
        }
        Ok(self.summary)
    }
}

struct Input {
    index: usize,
    stem: String,
    depth: Result<depth::DepthFrame>,
    detections: Option<Result<Detections>>,
    color: Option<PathBuf>,
}

/// Tracks `seq` with `model`, writing `poses.csv`, `joints.csv`, `summary.json` (and the logs)
/// into `out_dir`; with `run_options.resume`, continues the run whose journal `out_dir` holds.
/// `progress(done, total, fps)` is called after every frame.
pub fn run(
    seq: &Sequence,
    model: &Model,
    options: &TrackOptions,
    run_options: &RunOptions,
    out_dir: &Path,
    progress: &(dyn Fn(usize, usize, f64) + Sync),
) -> Result<RunSummary> {
    let mut tracker = Tracker::new(model, seq.calibration().clone(), options.clone())?;
    let log_dir = prepare_output(out_dir, run_options.log)?;
    let total = run_options
        .max_frames
        .map_or(seq.len(), |m| m.min(seq.len()));
    // A registered sensor's detections only scale (the tracker does it); an unregistered one's
    // are carried into the depth camera here, each at the depth the frame reads there.
    let color_map = seq.color_to_depth();
    let color_scale = color_map.detection_scale();
    let detection_paths = detection_paths(seq, run_options, total)?;
    let mut acc = Accumulator::new(RunSummary::start(
        seq.dir().display().to_string(),
        model,
        &tracker,
        options,
        total,
        seq.warnings().to_vec(),
    ));
    acc.summary.missing_frames = seq.missing_frames_before(total);
    let mut tracking = 0.0f64;
    let header = Header::new(
        seq,
        model,
        options,
        tracker.scorer().name(),
        run_options,
        total,
    );
    let (mut journal, first) = open_journal(
        &out_dir.join(journal::FILE),
        &header,
        run_options.resume,
        &mut acc,
        &mut tracker,
        &mut tracking,
    )?;
    let frames = Frames {
        seq,
        run_options,
        color_map: &color_map,
        color_scale,
        log_dir: &log_dir,
    };
    let (tx, rx) = mpsc::sync_channel::<Input>(4);
    std::thread::scope(|scope| -> Result<()> {
        scope.spawn(|| read_ahead(seq, &detection_paths, first, tx));
        for input in rx {
            let (index, warned) = (input.index, acc.summary.warnings.len());
            let forced_wrong_pose =
                run_options.wrong_pose_at.contains(&index) && tracker.force_wrong_pose();
            if forced_wrong_pose {
                acc.forced_wrong_pose(index);
            }
            let (outcome, tracking_s) = frames.track_input(input, &mut tracker, &mut acc);
            tracking += tracking_s;
            journal.append(&Entry {
                index,
                outcome,
                warnings: acc.summary.warnings[warned..].to_vec(),
                tracking_s,
                forced_wrong_pose,
                state: tracker.carried(),
            })?;
            progress(index + 1, total, fps(index + 1, tracking));
        }
        Ok(())
    })?;
    let summary = acc.finish(&tracker, tracking, seq.ground_truth(), out_dir)?;
    journal.remove()?;
    Ok(summary)
}

/// The journal the run appends to: a fresh one, or with `resume` the one already in the output
/// folder, its frames replayed into the accumulator (and their tracking time into `tracking`)
/// and the tracker put in the state it had after the last of them. Returns it and the first
/// frame still to track.
fn open_journal(
    path: &Path,
    header: &Header,
    resume: bool,
    acc: &mut Accumulator,
    tracker: &mut Tracker,
    tracking: &mut f64,
) -> Result<(Journal, usize)> {
    if !resume {
        return Ok((Journal::create(path, header)?, 0));
    }
    let (journal, done) = Journal::resume(path, header)?;
    for entry in &done {
        acc.replay(entry);
        *tracking += entry.tracking_s;
    }
    if let Some(last) = done.last() {
        tracker.restore(last.state.clone());
    }
    acc.summary.resumed_at = Some(done.len());
    Ok((journal, done.len()))
}

/// What every frame of a recorded run is tracked with: the sequence, its colour-to-depth map
/// and where the logs go.
struct Frames<'a> {
    seq: &'a Sequence,
    run_options: &'a RunOptions,
    color_map: &'a ColorToDepth,
    color_scale: (f32, f32),
    log_dir: &'a Path,
}

impl Frames<'_> {
    /// One read-ahead frame through the tracker: an unreadable one counted and skipped, its
    /// detections carried into the depth camera (an unregistered sensor's) or set aside with a
    /// warning when they do not read, the estimate taken and logged. Returns the outcome and the
    /// seconds the tracker took.
    fn track_input(
        &self,
        input: Input,
        tracker: &mut Tracker,
        acc: &mut Accumulator,
    ) -> (Outcome, f64) {
        let frame_no: u64 = input.stem.parse().unwrap_or(input.index as u64);
        let depth = match input.depth {
            Err(e) => {
                acc.unreadable(&input.stem, &e);
                return (Outcome::Unreadable, 0.0);
            }
            Ok(depth) => depth,
        };
        let detections = match input.detections {
            Some(Ok(d)) if !self.color_map.is_registered() => {
                Some(into_depth_pixels(self.color_map, d, &depth))
            }
            Some(Ok(d)) => Some(d),
            Some(Err(e)) => {
                acc.summary
                    .warnings
                    .push(format!("frame {}: detections ignored: {e:#}", input.stem));
                None
            }
            None => None,
        };
        let t0 = Instant::now();
        let estimate = tracker.track(&depth, detections.as_ref(), self.color_scale, frame_no);
        let tracking_s = t0.elapsed().as_secs_f64();
        let (outcome, estimate) = acc.take(frame_no, &input.stem, estimate);
        let options = self.run_options;
        if let Some(e) = estimate
            && options.log
            && input.index.is_multiple_of(options.log_every.max(1))
        {
            let truth = self.seq.ground_truth().and_then(|t| t.get(frame_no));
            write_log(
                self.log_dir,
                &input.stem,
                &e,
                input.color.as_deref().map(|p| (p, self.color_map, &depth)),
                truth,
                &self.seq.calibration().intrinsics,
                &mut acc.summary.warnings,
            );
        }
        (outcome, tracking_s)
    }
}

/// The output folder, and its `log/` folder when the run writes logs (returned either way).
fn prepare_output(out_dir: &Path, log: bool) -> Result<PathBuf> {
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("{}: cannot create the output folder", out_dir.display()))?;
    let log_dir = out_dir.join("log");
    if log {
        std::fs::create_dir_all(&log_dir)
            .with_context(|| format!("{}: cannot create the log folder", log_dir.display()))?;
    }
    Ok(log_dir)
}

/// Each of the first `total` frames' detections file: `--joints DIR`'s matched to the frames as
/// `dnnOut/`'s are (OpenPose's own `*_keypoints.json` names included), else the sequence's.
fn detection_paths(
    seq: &Sequence,
    run_options: &RunOptions,
    total: usize,
) -> Result<Vec<Option<PathBuf>>> {
    let mut joints_files = match &run_options.joints_dir {
        Some(d) => Some(crate::io::sequence::list_detections(d)?),
        None => None,
    };
    Ok((0..total)
        .map(|i| match &mut joints_files {
            Some(files) => crate::io::sequence::take_detection(files, &seq.stems()[i]),
            None => seq.detections_path(i).map(Path::to_path_buf),
        })
        .collect())
}

/// Reads the frames ahead of the tracker, in order from `first`, until the tracker stops taking
/// them: each frame's depth (checked against the calibration's size, undistorted when
/// depth.calib says so), detections and colour path. A frame that fails to read is sent as its
/// error.
fn read_ahead(
    seq: &Sequence,
    detection_paths: &[Option<PathBuf>],
    first: usize,
    tx: mpsc::SyncSender<Input>,
) {
    for (i, detection_path) in detection_paths.iter().enumerate().skip(first) {
        let input = Input {
            index: i,
            stem: seq.stems()[i].clone(),
            depth: seq.read_depth(i),
            detections: detection_path.as_deref().map(openpose::read),
            color: seq.color_path(i).map(Path::to_path_buf),
        };
        if tx.send(input).is_err() {
            return;
        }
    }
}

pub(crate) fn fps(frames: usize, seconds: f64) -> f64 {
    if seconds > 0.0 {
        frames as f64 / seconds
    } else {
        0.0
    }
}

/// Every person's keypoints from colour into depth pixels; a keypoint whose ray misses the
/// depth camera loses its confidence.
pub(crate) fn into_depth_pixels(
    map: &ColorToDepth,
    mut d: Detections,
    depth: &depth::DepthFrame,
) -> Detections {
    for person in &mut d.people {
        let uvs: Vec<Option<Point2<f32>>> = person
            .keypoints
            .iter()
            .map(|k| {
                (k.confidence > 0.0 && k.x_px.is_finite() && k.y_px.is_finite())
                    .then(|| Point2::new(k.x_px, k.y_px))
            })
            .collect();
        for (k, p) in person.keypoints.iter_mut().zip(map.map_joints(&uvs, depth)) {
            match p {
                Some(p) => (k.x_px, k.y_px) = (p.x, p.y),
                None => k.confidence = 0.0,
            }
        }
    }
    d
}

/// The frame's colour for its log, in the depth camera's pixels: the file as it is for a
/// registered sensor, carried through both cameras (`color_in_depth_grid`) for one whose colour
/// camera is its own, so the drawn joints sit on the person.
fn log_color(
    path: &Path,
    map: &ColorToDepth,
    depth: &depth::DepthFrame,
) -> Result<(Vec<u8>, &'static str)> {
    if map.is_registered() {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let png = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("png"));
        return Ok((bytes, if png { "image/png" } else { "image/jpeg" }));
    }
    let img = depth::read_color(path)?;
    let mapped = map.color_in_depth_grid(depth, &img);
    Ok((depth::color_png_bytes(&mapped)?, "image/png"))
}

pub(crate) fn write_log(
    dir: &Path,
    stem: &str,
    e: &FrameEstimate,
    color: Option<(&Path, &ColorToDepth, &depth::DepthFrame)>,
    truth: Option<&JointSet>,
    k: &crate::geom::Intrinsics,
    warnings: &mut Vec<String>,
) {
    let color = match color.map(|(p, map, d)| log_color(p, map, d)) {
        Some(Ok(c)) => Some(c),
        Some(Err(err)) => {
            warnings.push(format!("frame {stem}: log without colour: {err:#}"));
            None
        }
        None => None,
    };
    let svg = frame_svg(
        stem,
        e,
        color.as_ref().map(|(b, m)| (b.as_slice(), *m)),
        truth,
        k,
    );
    let path = dir.join(format!("{stem}.svg"));
    if let Err(err) = crate::io::atomic::write_bytes(&path, svg.as_bytes()) {
        warnings.push(format!("{}: log not written: {err:#}", path.display()));
    }
}
