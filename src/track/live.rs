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
use crate::geom::Calibration;
use crate::geom::registration::{ColorToDepth, DepthUndistorter};
use crate::io::ground_truth::{JointSet, JointTrack};
use crate::io::openpose::{Detections, KeypointLayout};
use crate::io::sequence::SequenceWriter;
use crate::live::mailbox::Latest;
use crate::live::{LiveFrame, LiveSource};
use anyhow::{Context, Result, bail};
use image::RgbImage;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};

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
    let mut tracker = Tracker::new(model, calibration.clone(), options.clone())?;
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("{}: cannot create the output folder", out_dir.display()))?;
    let mut recorder = open_recorder(live, &calibration, color_calibration.as_ref())?;
    let undistort = DepthUndistorter::new(&calibration);
    let describe = source.describe();
    let sensor_hz = source.rate_hz();
    let mailbox: Latest<LiveFrame> = Latest::default();
    let capture = Mutex::new(Capture {
        all_have_truth: true,
        ..Capture::default()
    });
    let (record_tx, record_rx) = mpsc::sync_channel::<LiveFrame>(RECORD_QUEUE);
    let record_tx = recorder.is_some().then_some(record_tx);
    let mut acc = Accumulator::new(RunSummary::start(
        describe.clone(),
        model,
        &tracker,
        options,
        0,
        Vec::new(),
    ));
    let mut latencies_ms: Vec<f64> = Vec::new();
    let mut tracking_s = 0.0;
    let mut detector_name = String::new();
    let started = Instant::now();
    let mut record_result: Result<Option<usize>> = Ok(None);
    std::thread::scope(|scope| -> Result<()> {
        // The sensor's side: never waits for the tracker.
        let capture_ref = &capture;
        let mailbox_ref = &mailbox;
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
        let record_handle = recorder
            .take()
            .map(|w| scope.spawn(move || record_frames(w, record_rx, capture_ref)));
        // The tracker's side: always the newest frame.
        let mut pose_tracker = detector.map(PoseTracker::new);
        let mut color_map: Option<ColorToDepth> = None;
        while let Some(f) = mailbox.take() {
            let stem = format!("{:06}", f.frame_no);
            let depth = match &undistort {
                Some(u) => u.apply(f.depth),
                None => f.depth,
            };
            let t0 = Instant::now();
            let color_size = f.color.as_ref().map(|c| c.dimensions());
            let map = color_map.get_or_insert_with(|| {
                ColorToDepth::new(&calibration, color_calibration.as_ref(), color_size)
            });
            let detections = detect_frame(
                f.detections,
                f.color.as_ref(),
                pose_tracker.as_mut(),
                &mut detector_name,
            )
            .unwrap_or_else(|e| {
                acc.summary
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
            let estimate = tracker.track(
                &depth,
                detections.as_ref(),
                map.detection_scale(),
                f.frame_no,
            );
            tracking_s += t0.elapsed().as_secs_f64();
            acc.add(f.frame_no, &stem, estimate);
            let latency = f.captured.elapsed().as_secs_f64() * 1e3;
            latencies_ms.push(latency);
            let captured = capture.lock().unwrap_or_else(|p| p.into_inner()).captured;
            progress(&LiveProgress {
                captured,
                tracked: acc.summary.tracked,
                dropped: mailbox.replaced(),
                tracked_fps: fps(acc.summary.tracked, started.elapsed().as_secs_f64()),
                latency_ms: latency,
            });
        }
        if let Some(h) = record_handle {
            record_result = match h.join() {
                Ok(r) => r.map(Some),
                Err(_) => Err(anyhow::anyhow!("the recorder thread failed")),
            };
        }
        Ok(())
    })?;
    let wall_s = started.elapsed().as_secs_f64();
    let c = capture.into_inner().unwrap_or_else(|p| p.into_inner());
    if c.captured == 0 {
        bail!("{describe}: the sensor delivered no frame");
    }
    let recorded = match record_result {
        Ok(r) => r.unwrap_or(0),
        Err(e) => {
            acc.summary.warnings.push(format!(
                "the recording {} was not written: {e:#}",
                live.record.as_deref().unwrap_or(Path::new("")).display()
            ));
            0
        }
    };
    latencies_ms.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        latencies_ms
            .get(((latencies_ms.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    acc.summary.frames = c.captured;
    acc.summary.failed_reads += c.unreadable;
    acc.summary.warnings.extend(c.warnings.iter().cloned());
    if c.not_recorded > 0 {
        acc.summary.warnings.push(format!(
            "{} frames left out of the recording: the disk fell behind the sensor",
            c.not_recorded
        ));
    }
    acc.summary.live = Some(LiveStats {
        source: describe,
        sensor_hz,
        captured: c.captured,
        sensor_gaps: c.sensor_gaps,
        dropped: mailbox.replaced(),
        unreadable: c.unreadable,
        detector: if detector_name.is_empty() {
            "none".into()
        } else {
            detector_name
        },
        recorded,
        not_recorded: c.not_recorded,
        record_dir: live
            .record
            .as_ref()
            .filter(|_| recorded > 0)
            .map(|d| d.display().to_string()),
        wall_s,
        tracked_fps: fps(acc.summary.tracked, wall_s),
        latency_mean_ms: latencies_ms.iter().sum::<f64>() / latencies_ms.len().max(1) as f64,
        latency_p95_ms: pct(0.95),
        latency_max_ms: latencies_ms.last().copied().unwrap_or(0.0),
    });
    let truth = if c.all_have_truth && !c.truth.is_empty() {
        Some(JointTrack::from_frames(c.truth)?)
    } else {
        None
    };
    acc.finish(&tracker, tracking_s, truth.as_ref(), out_dir)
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
