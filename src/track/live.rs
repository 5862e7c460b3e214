//! A live sensor through the tracker in real time. The capture thread takes every frame at the
//! sensor's rate and hands the newest to the tracker through a one-slot mailbox: a frame the
//! tracker had no time for is dropped, never queued, so latency stays one frame's tracking
//! time however slow the machine. Every captured frame can still be recorded (`--record`, the
//! sequence layout) so the capture replays through `avatar track` at full budget.

use super::options::TrackOptions;
use super::run::{Accumulator, RunSummary, fps, into_depth_pixels};
use super::tracker::Tracker;
use crate::body::Model;
use crate::detect::blazepose::{BlazePose, PoseTracker};
use crate::detect::body25::to_body25;
use crate::error::InputResult;
use crate::geom::Calibration;
use crate::geom::registration::{ColorToDepth, DepthUndistorter};
use crate::io::ground_truth::{JointSet, JointTrack};
use crate::io::openpose::{Detections, KeypointLayout};
use crate::io::sequence::SequenceWriter;
use crate::live::mailbox::Latest;
use crate::live::{LiveFrame, LiveSource};
use crate::synth::live::{SimSource, SimSpec};
use anyhow::{Context, Result, bail};
use image::RgbImage;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};

/// `--live SPEC`: the simulated sensor (`sim[:key=value,...]`, filmed by `synth`) or a device
/// or recording `live::open` reads (`openni2[:URI]`, `kinect[:INDEX]`). The choice is made
/// here, above both, so neither the sensors nor the generators import the other's layer.
pub fn open_source(spec: &str) -> Result<Box<dyn LiveSource>> {
    match spec.split_once(':').unwrap_or((spec, "")) {
        ("sim", rest) => Ok(Box::new(SimSource::new(
            &SimSpec::parse(rest).bad_input()?,
        )?)),
        _ => crate::live::open(spec),
    }
}

/// Frames the recorder may fall behind by before frames go unrecorded (each ~1.5 MB).
const RECORD_QUEUE: usize = 64;

#[derive(Debug, Clone, Default)]
pub struct LiveOptions {
    /// Write every captured frame here in the sequence layout (`--record DIR`).
    pub record: Option<PathBuf>,
    /// Replace the recording folder if it exists.
    pub overwrite_record: bool,
    /// Stop after this many captured frames.
    pub max_frames: Option<usize>,
    /// Stop after this long.
    pub max_duration: Option<Duration>,
}

/// How a live run kept up with its sensor: in `summary.json` as `live`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LiveStats {
    pub source: String,
    pub sensor_hz: f64,
    /// Frames the sensor delivered.
    pub captured: usize,
    /// Frame numbers the sensor skipped itself (a driver, or the simulation's renderer, late).
    pub sensor_gaps: u64,
    /// Frames delivered but replaced by a newer one before the tracker was free.
    pub dropped: u64,
    /// Frames the sensor delivered broken (counted, skipped).
    pub unreadable: usize,
    /// Where 2D joints came from: the sensor's own, or the built-in detector.
    pub detector: String,
    pub recorded: usize,
    /// Frames left out of the recording because the disk fell behind.
    pub not_recorded: usize,
    pub record_dir: Option<String>,
    pub wall_s: f64,
    /// Tracked frames per second of wall time (what a user sees).
    pub tracked_fps: f64,
    /// From a frame's arrival to its pose (ms).
    pub latency_mean_ms: f64,
    pub latency_p95_ms: f64,
    pub latency_max_ms: f64,
}

/// What the caller shows while the run goes on.
#[derive(Debug, Clone, Copy)]
pub struct LiveProgress {
    pub captured: usize,
    pub tracked: usize,
    pub dropped: u64,
    pub tracked_fps: f64,
    pub latency_ms: f64,
}

#[derive(Default)]
struct Capture {
    captured: usize,
    sensor_gaps: u64,
    unreadable: usize,
    not_recorded: usize,
    truth: Vec<(u64, JointSet)>,
    all_have_truth: bool,
    warnings: Vec<String>,
}

impl Capture {
    /// A capture before its first frame: `all_have_truth` holds until a frame comes without.
    fn new() -> Self {
        Capture {
            all_have_truth: true,
            ..Capture::default()
        }
    }
}

/// Tracks `source` until it ends, `stop` is set (Ctrl-C), or a limit in `live` is reached;
/// writes `poses.csv`, `joints.csv`, `summary.json` into `out_dir` as a recorded run does.
#[allow(clippy::too_many_arguments)]
pub fn run_live(
    mut source: Box<dyn LiveSource>,
    model: &Model,
    options: &TrackOptions,
    live: &LiveOptions,
    detector: Option<&BlazePose>,
    out_dir: &Path,
    stop: &AtomicBool,
    progress: &(dyn Fn(&LiveProgress) + Sync),
) -> Result<RunSummary> {
    let calibration = source.calibration().clone();
    let color_calibration = source.color_calibration().cloned();
    let tracker = Tracker::new(model, calibration.clone(), options.clone())?;
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("{}: cannot create the output folder", out_dir.display()))?;
    let recorder = open_recorder(live, &calibration, color_calibration.as_ref())?;
    let describe = source.describe();
    let sensor_hz = source.rate_hz();
    let mailbox: Latest<LiveFrame> = Latest::default();
    let capture = Mutex::new(Capture::new());
    let (record_tx, record_rx) = mpsc::sync_channel::<LiveFrame>(RECORD_QUEUE);
    let record_tx = recorder.is_some().then_some(record_tx);
    let summary = RunSummary::start(describe.clone(), model, &tracker, options, 0, Vec::new());
    let mut session = Session::new(tracker, summary, calibration, color_calibration, detector);
    let started = Instant::now();
    let record_result = std::thread::scope(|scope| {
        // The sensor's side: never waits for the tracker.
        let (capture_ref, mailbox_ref) = (&capture, &mailbox);
        scope.spawn(move || {
            capture_frames(
                source.as_mut(),
                live,
                stop,
                started,
                capture_ref,
                mailbox_ref,
                record_tx,
            )
        });
        // The recorder's side: every frame the capture handed it, in the sequence layout.
        let record_handle =
            recorder.map(|w| scope.spawn(move || record_frames(w, record_rx, capture_ref)));
        // The tracker's side: always the newest frame.
        session.follow(&mailbox, &capture, started, progress);
        join_recorder(record_handle)
    });
    let wall_s = started.elapsed().as_secs_f64();
    let c = capture.into_inner().unwrap_or_else(|p| p.into_inner());
    if c.captured == 0 {
        bail!("{describe}: the sensor delivered no frame");
    }
    session.count_recorded(record_result, live);
    session.fold_capture(&c);
    let stats = session.live_stats(&c, describe, sensor_hz, mailbox.replaced(), wall_s, live);
    session.finish(c, stats, out_dir)
}

/// The tracker's side of a live run: the tracker and what every frame adds to the summary,
/// kept together so the run's driver reads as its threads and its steps.
struct Session<'d> {
    tracker: Tracker,
    acc: Accumulator,
    calibration: Calibration,
    color_calibration: Option<Calibration>,
    undistort: Option<DepthUndistorter>,
    /// Made at the first frame: an unregistered sensor's mapping needs the colour image's size.
    color_map: Option<ColorToDepth>,
    pose_tracker: Option<PoseTracker<'d>>,
    /// Which detector found the last frame's joints (empty before any did).
    detector_name: String,
    latencies_ms: Vec<f64>,
    tracking_s: f64,
    /// Frames the recorder wrote (0 without `--record`, or when the recording failed).
    recorded: usize,
}

impl<'d> Session<'d> {
    fn new(
        tracker: Tracker,
        summary: RunSummary,
        calibration: Calibration,
        color_calibration: Option<Calibration>,
        detector: Option<&'d BlazePose>,
    ) -> Self {
        Session {
            tracker,
            acc: Accumulator::new(summary),
            undistort: DepthUndistorter::new(&calibration),
            calibration,
            color_calibration,
            color_map: None,
            pose_tracker: detector.map(PoseTracker::new),
            detector_name: String::new(),
            latencies_ms: Vec::new(),
            tracking_s: 0.0,
            recorded: 0,
        }
    }

    /// Tracks the newest frame whenever the tracker is free until the capture closes the
    /// mailbox, telling `progress` after each one.
    fn follow(
        &mut self,
        mailbox: &Latest<LiveFrame>,
        capture: &Mutex<Capture>,
        started: Instant,
        progress: &(dyn Fn(&LiveProgress) + Sync),
    ) {
        while let Some(f) = mailbox.take() {
            let latency_ms = self.track_frame(f);
            let captured = capture.lock().unwrap_or_else(|p| p.into_inner()).captured;
            progress(&LiveProgress {
                captured,
                tracked: self.acc.summary.tracked,
                dropped: mailbox.replaced(),
                tracked_fps: fps(self.acc.summary.tracked, started.elapsed().as_secs_f64()),
                latency_ms,
            });
        }
    }

    /// One frame through the tracker: depth undistorted, joints detected and carried into the
    /// depth camera, the pose added to the run. Returns the frame's latency (ms), from its
    /// arrival to its pose.
    fn track_frame(&mut self, f: LiveFrame) -> f64 {
        let stem = format!("{:06}", f.frame_no);
        let depth = match &self.undistort {
            Some(u) => u.apply(f.depth),
            None => f.depth,
        };
        let t0 = Instant::now();
        let color_size = f.color.as_ref().map(|c| c.dimensions());
        let (calibration, color_calibration) = (&self.calibration, &self.color_calibration);
        let map = self.color_map.get_or_insert_with(|| {
            ColorToDepth::new(calibration, color_calibration.as_ref(), color_size)
        });
        let detections = detect_frame(
            f.detections,
            f.color.as_ref(),
            self.pose_tracker.as_mut(),
            &mut self.detector_name,
        )
        .unwrap_or_else(|e| {
            self.acc
                .summary
                .warnings
                .push(format!("frame {stem}: detector failed: {e:#}"));
            None
        });
        let detections = detections.map(|d| {
            if map.is_registered() {
                d
            } else {
                into_depth_pixels(map, d, &depth)
            }
        });
        let estimate = self.tracker.track(
            &depth,
            detections.as_ref(),
            map.detection_scale(),
            f.frame_no,
        );
        self.tracking_s += t0.elapsed().as_secs_f64();
        self.acc.add(f.frame_no, &stem, estimate);
        let latency = f.captured.elapsed().as_secs_f64() * 1e3;
        self.latencies_ms.push(latency);
        latency
    }

    /// How many frames the recorder wrote; a recording that failed is a warning, not the
    /// run's failure (the poses are still good).
    fn count_recorded(&mut self, record_result: Result<Option<usize>>, live: &LiveOptions) {
        self.recorded = match record_result {
            Ok(r) => r.unwrap_or(0),
            Err(e) => {
                self.acc.summary.warnings.push(format!(
                    "the recording {} was not written: {e:#}",
                    live.record.as_deref().unwrap_or(Path::new("")).display()
                ));
                0
            }
        };
    }

    /// The capture's counts and warnings into the summary: frames are what the sensor
    /// delivered, not what the tracker took.
    fn fold_capture(&mut self, c: &Capture) {
        let summary = &mut self.acc.summary;
        summary.frames = c.captured;
        summary.failed_reads += c.unreadable;
        summary.warnings.extend(c.warnings.iter().cloned());
        if c.not_recorded > 0 {
            summary.warnings.push(format!(
                "{} frames left out of the recording: the disk fell behind the sensor",
                c.not_recorded
            ));
        }
    }

    /// How the run kept up with its sensor and what it recorded (`live` in `summary.json`).
    fn live_stats(
        &mut self,
        c: &Capture,
        source: String,
        sensor_hz: f64,
        dropped: u64,
        wall_s: f64,
        live: &LiveOptions,
    ) -> LiveStats {
        self.latencies_ms.sort_by(f64::total_cmp);
        let latencies_ms = &self.latencies_ms;
        let pct = |q: f64| {
            latencies_ms
                .get(((latencies_ms.len() as f64 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        LiveStats {
            source,
            sensor_hz,
            captured: c.captured,
            sensor_gaps: c.sensor_gaps,
            dropped,
            unreadable: c.unreadable,
            detector: if self.detector_name.is_empty() {
                "none".into()
            } else {
                std::mem::take(&mut self.detector_name)
            },
            recorded: self.recorded,
            not_recorded: c.not_recorded,
            record_dir: live
                .record
                .as_ref()
                .filter(|_| self.recorded > 0)
                .map(|d| d.display().to_string()),
            wall_s,
            tracked_fps: fps(self.acc.summary.tracked, wall_s),
            latency_mean_ms: latencies_ms.iter().sum::<f64>() / latencies_ms.len().max(1) as f64,
            latency_p95_ms: pct(0.95),
            latency_max_ms: latencies_ms.last().copied().unwrap_or(0.0),
        }
    }

    /// The outputs, scored against the truth when every captured frame came with one (the
    /// simulation).
    fn finish(mut self, c: Capture, stats: LiveStats, out_dir: &Path) -> Result<RunSummary> {
        self.acc.summary.live = Some(stats);
        let truth = if c.all_have_truth && !c.truth.is_empty() {
            Some(JointTrack::from_frames(c.truth)?)
        } else {
            None
        };
        self.acc
            .finish(&self.tracker, self.tracking_s, truth.as_ref(), out_dir)
    }
}

/// Waits for the recorder to write its last frame: how many it wrote (`None` without one).
fn join_recorder(
    handle: Option<std::thread::ScopedJoinHandle<'_, Result<usize>>>,
) -> Result<Option<usize>> {
    match handle.map(|h| h.join()) {
        None => Ok(None),
        Some(Ok(r)) => r.map(Some),
        Some(Err(_)) => Err(anyhow::anyhow!("the recorder thread failed")),
    }
}

/// Creates the recording folder `--record` names, before any frame arrives (a folder that
/// cannot be written is refused at the start, not after the run).
fn open_recorder(
    live: &LiveOptions,
    calibration: &Calibration,
    color_calibration: Option<&Calibration>,
) -> Result<Option<SequenceWriter>> {
    let Some(dir) = &live.record else {
        return Ok(None);
    };
    let mut w = if live.overwrite_record {
        SequenceWriter::create_overwrite(dir, calibration)?
    } else {
        SequenceWriter::create(dir, calibration)?
    };
    if let Some(c) = color_calibration {
        w.set_color_calibration(c.clone());
    }
    Ok(Some(w))
}

/// The sensor's side: reads frames until the source ends or a limit or Ctrl-C stops it, and
/// hands each to the tracker's mailbox (replacing one it has not taken) and to the recorder.
/// note: it never waits for the tracker, so the sensor's driver never overflows.
fn capture_frames(
    source: &mut dyn LiveSource,
    live: &LiveOptions,
    stop: &AtomicBool,
    started: Instant,
    capture: &Mutex<Capture>,
    mailbox: &Latest<LiveFrame>,
    record_tx: Option<mpsc::SyncSender<LiveFrame>>,
) {
    let mut last_no: Option<u64> = None;
    loop {
        if stop.load(Ordering::Relaxed) || live.max_duration.is_some_and(|d| started.elapsed() >= d)
        {
            break;
        }
        let Some(frame) = source.next_frame() else {
            break;
        };
        let mut c = capture.lock().unwrap_or_else(|p| p.into_inner());
        c.captured += 1;
        let limit_reached = live.max_frames.is_some_and(|m| c.captured >= m);
        match frame {
            Ok(f) => {
                if let Some(prev) = last_no {
                    c.sensor_gaps += f.frame_no.saturating_sub(prev + 1);
                }
                last_no = Some(f.frame_no);
                match &f.truth {
                    Some(t) => c.truth.push((f.frame_no, *t)),
                    None => c.all_have_truth = false,
                }
                if let Some(tx) = &record_tx
                    && tx.try_send(f.clone()).is_err()
                {
                    c.not_recorded += 1;
                }
                drop(c);
                mailbox.put(f);
            }
            Err(e) => {
                c.unreadable += 1;
                let n = c.captured - 1;
                c.warnings.push(format!("sensor frame {n}: skipped: {e:#}"));
            }
        }
        if limit_reached {
            break;
        }
    }
    mailbox.close();
    drop(record_tx);
}

/// The recorder's side: every frame the capture handed it, in the sequence layout, with the
/// truth when every frame had one and the frames' timestamps. Returns how many it wrote.
fn record_frames(
    mut w: SequenceWriter,
    frames: mpsc::Receiver<LiveFrame>,
    capture: &Mutex<Capture>,
) -> Result<usize> {
    let mut stamps = String::from("frame;depth_s;color_s\n");
    let mut written = 0usize;
    let mut first: Option<Instant> = None;
    for f in frames {
        let t0 = *first.get_or_insert(f.captured);
        let t = f.captured.duration_since(t0).as_secs_f64();
        w.write_frame(
            f.frame_no as usize,
            f.color.as_ref(),
            &f.depth,
            f.detections.as_ref(),
        )?;
        let _ = writeln!(
            stamps,
            "{};{t:.6};{}",
            f.frame_no,
            if f.color.is_some() {
                format!("{t:.6}")
            } else {
                String::new()
            }
        );
        written += 1;
    }
    let c = capture.lock().unwrap_or_else(|p| p.into_inner());
    let truth = if c.all_have_truth && !c.truth.is_empty() {
        Some(JointTrack::from_frames(c.truth.clone())?)
    } else {
        None
    };
    drop(c);
    if written == 0 {
        return Ok(0);
    }
    let dir = w.finish(truth.as_ref())?;
    crate::io::atomic::write_bytes(&dir.join("timestamps.csv"), stamps.as_bytes())?;
    Ok(written)
}

/// One frame's detections: the sensor's own when it has them, else the built-in detector's on
/// the colour image, else none. `name` says which, for the summary.
fn detect_frame(
    own: Option<Detections>,
    color: Option<&RgbImage>,
    detector: Option<&mut PoseTracker<'_>>,
    name: &mut String,
) -> Result<Option<Detections>> {
    match (own, color, detector) {
        (Some(d), _, _) => {
            *name = "the sensor's own".into();
            Ok(Some(d))
        }
        (None, Some(image), Some(pt)) => {
            *name = "built-in BlazePose".into();
            let found = pt.next(image)?;
            Ok(Some(Detections {
                layout: KeypointLayout::Body25,
                people: found.iter().map(|p| to_body25(&p.body)).collect(),
            }))
        }
        _ => Ok(None),
    }
}
