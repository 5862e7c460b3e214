//! Kinect v1 through libfreenect's synchronous wrapper (`libfreenect_sync`, Debian's
//! `libfreenect-dev`), and recordings of one through fakenect (libfreenect's replay library,
//! selected by `FAKENECT_PATH` and `LD_LIBRARY_PATH`).
//!
//! Depth is asked for registered to the colour camera in millimetres when the driver can
//! (the device's own factory registration), so colour and depth share the colour camera's
//! intrinsics. fakenect replays only the raw 11-bit disparity, so a replay (or `raw` in the
//! spec) takes that and converts it with the published Kinect v1 disparity model; colour is
//! then its own camera, placed by the sensor's nominal calibration.

use anyhow::{Context, Result, bail};
use image::RgbImage;
use std::ffi::{c_int, c_void};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::{LiveFrame, LiveSource};
use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;

const WIDTH: u32 = 640;
const HEIGHT: u32 = 480;
const FREENECT_VIDEO_RGB: c_int = 0;
const FREENECT_DEPTH_11BIT: c_int = 0;
const FREENECT_DEPTH_REGISTERED: c_int = 4;
/// The raw value the driver writes where the sensor saw nothing.
const RAW_NO_VALUE: u16 = 2047;
/// The Kinect v1 disparity model (Burrus's fit, the one ROS and libfreenect's examples use):
/// `z_m = 1 / (raw * A + B)`.
pub const DISPARITY_A: f64 = -0.003_071_101_6;
pub const DISPARITY_B: f64 = 3.330_949_516_1;
/// Longer than any gap between a Kinect's frames: the stream is taken to have ended (a
/// fakenect replay at its last frame, a device unplugged).
const STALL: Duration = Duration::from_secs(3);

#[link(name = "freenect_sync")]
unsafe extern "C" {
    fn freenect_sync_get_depth(
        depth: *mut *mut c_void,
        timestamp: *mut u32,
        index: c_int,
        fmt: c_int,
    ) -> c_int;
    fn freenect_sync_get_video(
        video: *mut *mut c_void,
        timestamp: *mut u32,
        index: c_int,
        fmt: c_int,
    ) -> c_int;
}

/// Millimetres for one raw 11-bit disparity; 0 where there is no reading or the model has
/// none (beyond ~10 m).
pub fn raw_to_mm(raw: u16) -> f32 {
    if raw >= RAW_NO_VALUE {
        return 0.0;
    }
    let d = raw as f64 * DISPARITY_A + DISPARITY_B;
    if d <= 0.1 {
        return 0.0;
    }
    (1000.0 / d) as f32
}

/// The raw disparity nearest to `mm` (the inverse of `raw_to_mm`), for writing replays.
pub fn mm_to_raw(mm: f32) -> u16 {
    if mm <= 0.0 {
        return RAW_NO_VALUE;
    }
    let raw = ((1000.0 / mm as f64) - DISPARITY_B) / DISPARITY_A;
    raw.round().clamp(0.0, (RAW_NO_VALUE - 1) as f64) as u16
}

/// The colour camera's intrinsics (ROS's nominal Kinect v1 values), to which registered depth
/// is aligned.
pub fn color_intrinsics() -> Intrinsics {
    Intrinsics {
        width: WIDTH,
        height: HEIGHT,
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    }
}

/// The infrared (depth) camera's nominal intrinsics and its place relative to colour
/// (Burrus's published Kinect v1 calibration).
pub fn raw_calibrations() -> (Calibration, Calibration) {
    let depth = Calibration::new(Intrinsics {
        width: WIDTH,
        height: HEIGHT,
        fx: 594.21,
        fy: 591.04,
        cx: 339.5,
        cy: 242.7,
    });
    let mut color = Calibration::new(color_intrinsics());
    let mut m = nalgebra::Matrix4::identity();
    m[(0, 3)] = 19.985;
    m[(1, 3)] = -0.744;
    m[(2, 3)] = -10.917;
    color.camera_from_world = Some(m);
    (depth, color)
}

struct Grabbed {
    depth: DepthFrame,
    color: RgbImage,
}

pub struct FreenectSource {
    index: c_int,
    raw: bool,
    calibration: Calibration,
    color: Option<Calibration>,
    frames: mpsc::Receiver<Result<Grabbed>>,
    /// The frame `open` waited for, delivered first.
    first: Option<Grabbed>,
    frame_no: u64,
    ended: bool,
}

impl FreenectSource {
    /// `spec`: `[INDEX][,raw]`.
    pub fn open(spec: &str) -> Result<FreenectSource> {
        let mut index: c_int = 0;
        let mut raw = std::env::var_os("FAKENECT_PATH").is_some();
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "raw" => raw = true,
                n => {
                    index = n.parse().with_context(|| {
                        format!("--live kinect:{spec}: {n:?} is neither a device index nor raw")
                    })?
                }
            }
        }
        let (calibration, color) = if raw {
            let (d, c) = raw_calibrations();
            (d, Some(c))
        } else {
            (Calibration::new(color_intrinsics()), None)
        };
        // The wrapper blocks until a frame comes and, under fakenect, forever after the last
        // one: it runs on its own thread and a stall ends the stream.
        let (tx, rx) = mpsc::sync_channel(1);
        std::thread::Builder::new()
            .name("freenect".into())
            .spawn(move || {
                loop {
                    let r = grab(index, raw);
                    let failed = r.is_err();
                    if tx.send(r).is_err() || failed {
                        return;
                    }
                }
            })
            .context("cannot start the Kinect capture thread")?;
        let mut source = FreenectSource {
            index,
            raw,
            calibration,
            color,
            frames: rx,
            first: None,
            frame_no: 0,
            ended: false,
        };
        // The first frame proves there is a device (or a replay) at all.
        match source.frames.recv_timeout(STALL) {
            Ok(Ok(g)) => source.first = Some(g),
            Ok(Err(e)) => return Err(e),
            Err(_) => bail!(
                "--live kinect: no frame from Kinect {index} within {} s",
                STALL.as_secs()
            ),
        }
        Ok(source)
    }
}

fn grab(index: c_int, raw: bool) -> Result<Grabbed> {
    let fmt = if raw {
        FREENECT_DEPTH_11BIT
    } else {
        FREENECT_DEPTH_REGISTERED
    };
    let mut depth_ptr: *mut c_void = std::ptr::null_mut();
    let mut video_ptr: *mut c_void = std::ptr::null_mut();
    let mut ts = 0u32;
    let mut vts = 0u32; // the wrapper's timestamps are not used: frames are counted
    // SAFETY: the wrapper hands back a pointer to its own 640x480 buffer of u16 (depth) or
    // RGB bytes (video), valid until the next call on this thread; both are copied at once.
    let depth = unsafe {
        if freenect_sync_get_depth(&mut depth_ptr, &mut ts, index, fmt) != 0 || depth_ptr.is_null()
        {
            bail!(
                "--live kinect: no Kinect {index} (libfreenect found no device, or cannot claim it)"
            );
        }
        std::slice::from_raw_parts(depth_ptr as *const u16, (WIDTH * HEIGHT) as usize).to_vec()
    };
    let color = unsafe {
        if freenect_sync_get_video(&mut video_ptr, &mut vts, index, FREENECT_VIDEO_RGB) != 0
            || video_ptr.is_null()
        {
            bail!("--live kinect: Kinect {index} sends depth but no colour");
        }
        std::slice::from_raw_parts(video_ptr as *const u8, (WIDTH * HEIGHT * 3) as usize).to_vec()
    };
    let mm: Vec<f32> = if raw {
        depth.iter().map(|&r| raw_to_mm(r & 0x07ff)).collect()
    } else {
        depth.iter().map(|&v| v as f32).collect()
    };
    Ok(Grabbed {
        depth: DepthFrame::new(WIDTH, HEIGHT, mm)?,
        color: RgbImage::from_raw(WIDTH, HEIGHT, color)
            .context("--live kinect: a colour frame of the wrong size")?,
    })
}

impl LiveSource for FreenectSource {
    fn describe(&self) -> String {
        format!(
            "Kinect v1 {} through libfreenect ({})",
            self.index,
            if self.raw {
                "raw disparity, the nominal calibration"
            } else {
                "depth registered to colour by the device"
            }
        )
    }

    fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    fn color_calibration(&self) -> Option<&Calibration> {
        self.color.as_ref()
    }

    fn rate_hz(&self) -> f64 {
        30.0
    }

    fn next_frame(&mut self) -> Option<Result<LiveFrame>> {
        if self.ended {
            return None;
        }
        let next = match self.first.take() {
            Some(g) => Ok(Ok(g)),
            None => self.frames.recv_timeout(STALL),
        };
        let g = match next {
            Ok(Ok(g)) => g,
            Ok(Err(e)) => {
                self.ended = true;
                return Some(Err(e));
            }
            // A stall: the replay reached its end, or the device went away.
            Err(_) => {
                self.ended = true;
                return None;
            }
        };
        self.frame_no += 1;
        Some(Ok(LiveFrame {
            frame_no: self.frame_no - 1,
            captured: Instant::now(),
            depth: g.depth,
            color: Some(g.color),
            detections: None,
            truth: None,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disparity_and_millimetres_round_trip_within_one_step() {
        for mm in [600.0f32, 1000.0, 2000.0, 3000.0, 4500.0] {
            let back = raw_to_mm(mm_to_raw(mm));
            // One disparity step is z^2 * |A| (28 mm at 3 m): half of it at most.
            let step = (mm / 1000.0).powi(2) * DISPARITY_A.abs() as f32 * 1000.0;
            assert!((back - mm).abs() <= 0.5 * step + 0.5, "{mm} -> {back}");
        }
        assert_eq!(raw_to_mm(RAW_NO_VALUE), 0.0);
        assert_eq!(mm_to_raw(0.0), RAW_NO_VALUE);
    }
}
