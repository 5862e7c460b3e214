//! Recordings in other tools' layouts (TUM RGB-D folders, RealSense `.bag`, Azure Kinect `.mkv`,
//! OpenNI `.oni`) seen through one interface, so `avatar import`, `avatar info` and a live capture's replay
//! share one loop: a header with the calibration carried over, then frames one at a time (a
//! recording may be far larger than memory).

use crate::error::InputResult;
use anyhow::{Result, bail};
use image::RgbImage;
use std::path::Path;

use crate::geom::Calibration;
use crate::io::depth::DepthFrame;

/// One depth frame, in the depth camera's grid, with the colour frame paired to it.
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    pub depth: DepthFrame,
    pub color: Option<RgbImage>,
    /// Seconds on the recording's clock.
    pub depth_time_s: f64,
    pub color_time_s: Option<f64>,
}

impl RecordedFrame {
    /// A depth frame and its colour partner (image and time), if it has one.
    pub fn new(depth: DepthFrame, depth_time_s: f64, color: Option<(RgbImage, f64)>) -> Self {
        let (color, color_time_s) = match color {
            Some((img, t)) => (Some(img), Some(t)),
            None => (None, None),
        };
        RecordedFrame {
            depth,
            color,
            depth_time_s,
            color_time_s,
        }
    }
}

/// What a recording says about its sensor before any frame is read.
#[derive(Debug, Clone)]
pub struct RecordingHeader {
    /// The depth camera, the reference camera: intrinsics, its lens distortion, and the unit
    /// the sequence's depth PNGs are written in (`depth_unit_mm`, chosen so nothing is rounded).
    pub depth: Calibration,
    /// The colour camera when it is its own (an unregistered sensor): intrinsics, distortion
    /// and the extrinsic mapping depth-camera points (mm) into it. `None` when colour is
    /// registered to depth, as a TUM folder's is.
    pub color: Option<Calibration>,
    /// Depth frames the recording holds, where its index says so without decoding them.
    pub frames_hint: Option<usize>,
    /// The format and sensor, for messages (`Intel RealSense D435 .bag`, ...).
    pub source: String,
    /// Where the calibration came from (the recording itself, a dataset's published values).
    pub calibration_source: String,
}

/// A recording read frame by frame.
pub trait Recording {
    fn header(&self) -> &RecordingHeader;
    /// The next depth frame. `Some(Err)` is a frame that could not be decoded: the caller skips
    /// and counts it and goes on; `None` is the end.
    fn next_frame(&mut self) -> Option<Result<RecordedFrame>>;
    /// Problems seen so far that did not stop reading (colour frames without a partner, a
    /// stream that ended early), for the import's summary.
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
}

/// The recording formats `open` tells apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Tum,
    RealSenseBag,
    AzureKinectMkv,
    Oni,
}

/// Which format `path` is in, from its layout and magic bytes (not only its extension).
pub fn sniff(path: &Path) -> Result<Format> {
    if path.is_dir() {
        if crate::io::tum::is_tum(path) {
            return Ok(Format::Tum);
        }
        bail!(
            "{}: not a recording this version reads (a TUM RGB-D folder has rgb.txt and depth.txt)",
            path.display()
        );
    }
    let mut head = [0u8; 13];
    let n = {
        use std::io::Read;
        let mut f = std::fs::File::open(path)
            .map_err(|e| anyhow::anyhow!("cannot open {}: {e}", path.display()))?;
        let mut n = 0;
        while n < head.len() {
            match f.read(&mut head[n..]) {
                Ok(0) => break,
                Ok(k) => n += k,
                Err(e) => bail!("cannot read {}: {e}", path.display()),
            }
        }
        n
    };
    if head[..n].starts_with(b"#ROSBAG V2.0") {
        return Ok(Format::RealSenseBag);
    }
    if head[..n].starts_with(&[0x1A, 0x45, 0xDF, 0xA3]) {
        return Ok(Format::AzureKinectMkv);
    }
    if head[..n].starts_with(crate::io::oni::MAGIC) {
        return Ok(Format::Oni);
    }
    bail!(
        "{}: not a recording this version reads (TUM RGB-D folders, RealSense .bag (ROS1 bag), \
         Azure Kinect / Orbbec .mkv (Matroska), OpenNI .oni (NI10))",
        path.display()
    )
}

/// Opens any recording `sniff` recognises. `depth_calibration` replaces the depth camera's
/// calibration the recording carries (or, for TUM, the dataset's published one); the depth
/// unit stays the recording's.
pub fn open(path: &Path, depth_calibration: Option<Calibration>) -> Result<Box<dyn Recording>> {
    open_unmarked(path, depth_calibration).bad_input()
}

fn open_unmarked(
    path: &Path,
    depth_calibration: Option<Calibration>,
) -> Result<Box<dyn Recording>> {
    let mut rec: Box<dyn Recording> = match sniff(path)? {
        Format::Tum => Box::new(crate::io::tum::TumReader::new(crate::io::tum::open(
            path,
            depth_calibration.clone(),
        )?)),
        Format::RealSenseBag => Box::new(crate::io::realsense_bag::open(path)?),
        Format::AzureKinectMkv => Box::new(crate::io::k4a_mkv::open(path)?),
        Format::Oni => Box::new(crate::io::oni::open(path)?),
    };
    if let Some(given) = depth_calibration {
        let mut header = rec.header().clone();
        header.depth = Calibration {
            depth_unit_mm: header.depth.depth_unit_mm,
            ..given
        };
        header.calibration_source = "given".to_string();
        rec = Box::new(Recalibrated { inner: rec, header });
    }
    Ok(rec)
}

/// A recording whose depth calibration the user gave (`--calib`).
struct Recalibrated {
    inner: Box<dyn Recording>,
    header: RecordingHeader,
}

impl Recording for Recalibrated {
    fn header(&self) -> &RecordingHeader {
        &self.header
    }
    fn next_frame(&mut self) -> Option<Result<RecordedFrame>> {
        self.inner.next_frame()
    }
    fn warnings(&self) -> Vec<String> {
        self.inner.warnings()
    }
}
