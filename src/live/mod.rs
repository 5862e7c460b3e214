//! Live RGBD input: a sensor delivering frames on its own clock. Sensors come through their
//! vendors' libraries behind cargo features (`openni2`, `freenect`), so a default build needs
//! no system library; the simulated sensor (`synth::live`, the renderer playing a motion out
//! in real time) stands in for hardware in the tests. This module reads devices and files
//! only, so it sits under the stages and `synth` can implement its trait.

#[cfg(feature = "freenect")]
pub mod freenect;
pub mod mailbox;
#[cfg(feature = "openni2")]
pub mod openni2;
pub mod replay;

use crate::error::InputResult;
use anyhow::Result;
use image::RgbImage;
use std::time::Instant;

use crate::geom::Calibration;
use crate::io::depth::DepthFrame;
use crate::io::ground_truth::JointSet;
use crate::io::openpose::Detections;

/// One frame as the sensor delivered it.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    /// The sensor's own frame counter (gaps are frames the driver lost).
    pub frame_no: u64,
    /// When it arrived: latency is measured from here.
    pub captured: Instant,
    pub depth: DepthFrame,
    pub color: Option<RgbImage>,
    /// Detections that come with the frame (the simulation's detector model); others are
    /// found by the built-in detector.
    pub detections: Option<Detections>,
    /// The true joints (camera frame, mm), only where the source knows them (the simulation).
    pub truth: Option<JointSet>,
}

/// A sensor. `next_frame` blocks until the sensor's next frame, so the caller's capture
/// thread runs at the sensor's rate whatever the tracker does.
pub trait LiveSource: Send {
    /// The sensor and how it is set up, for messages and `summary.json`.
    fn describe(&self) -> String;
    /// The depth camera (the reference camera).
    fn calibration(&self) -> &Calibration;
    /// The colour camera when it is its own; `None` when colour is registered to depth.
    fn color_calibration(&self) -> Option<&Calibration> {
        None
    }
    /// Whether frames come with their own detections (else the built-in detector is needed).
    fn detects(&self) -> bool {
        false
    }
    /// The sensor's nominal frame rate.
    fn rate_hz(&self) -> f64;
    /// `None` at the end of the stream (a replayed file, a finished simulation); `Some(Err)`
    /// for a frame that could not be read (the caller counts it and goes on).
    fn next_frame(&mut self) -> Option<Result<LiveFrame>>;
}

/// `--live SPEC` for a device or a recording: `openni2[:URI]`, `kinect[:INDEX]`. The simulated
/// sensor (`sim[:key=value,...]`) is `synth`'s, opened by `track::live::open_source` before
/// it asks here; an unknown kind's message still lists it, as the user's choices.
pub fn open(spec: &str) -> Result<Box<dyn LiveSource>> {
    let (kind, rest) = spec.split_once(':').unwrap_or((spec, ""));
    match kind {
        // A recording is replayed through the Rust reader, with or without the library.
        "openni2" if rest.to_ascii_lowercase().ends_with(".oni") => {
            let path = std::path::Path::new(rest);
            let rec = crate::io::oni::open(path).bad_input()?;
            let rate = rec.frame_rate_hz();
            Ok(Box::new(replay::ReplaySource::new(rec, rest, rate)))
        }
        "openni2" => open_openni2(rest),
        "kinect" | "freenect" => open_freenect(rest),
        _ => crate::bail_input!(
            "--live {spec:?}: unknown source (sim[:key=value,...], openni2[:URI] for Asus Xtion / \
             PrimeSense / .oni files, kinect[:INDEX] for a Kinect v1)"
        ),
    }
}

#[cfg(feature = "openni2")]
fn open_openni2(uri: &str) -> Result<Box<dyn LiveSource>> {
    Ok(Box::new(openni2::OpenNi2Source::open(uri)?))
}

#[cfg(not(feature = "openni2"))]
fn open_openni2(_uri: &str) -> Result<Box<dyn LiveSource>> {
    crate::bail_input!(
        "--live openni2: this avatar was built without OpenNI2; install libopenni2-dev and build \
         with `cargo build --release --features openni2`"
    )
}

#[cfg(feature = "freenect")]
fn open_freenect(index: &str) -> Result<Box<dyn LiveSource>> {
    Ok(Box::new(freenect::FreenectSource::open(index)?))
}

#[cfg(not(feature = "freenect"))]
fn open_freenect(_index: &str) -> Result<Box<dyn LiveSource>> {
    crate::bail_input!(
        "--live kinect: this avatar was built without libfreenect; install libfreenect-dev and \
         build with `cargo build --release --features freenect`"
    )
}
