//! OpenNI2 devices (Asus Xtion, PrimeSense Carmine, Orbbec Astra through their OpenNI2
//! drivers) and OpenNI2's own `.oni` recordings, through the `openni2` crate over Debian's
//! `libopenni2-dev` (build with `OPENNI2_REDIST` naming the folder of `libOpenNI2.so`).
//!
//! The device registers depth to colour itself where it can (PrimeSense's hardware
//! registration), so both share the colour camera's intrinsics; OpenNI2 gives a camera only
//! as fields of view, from which the pinhole intrinsics follow (no lens distortion: the
//! drivers do not report one).

use anyhow::{Context, Result, anyhow, bail};
use image::RgbImage;
use openni2::{
    Device, Frame, ImageRegistrationMode, OniDepthPixel, OniRGB888Pixel, PixelFormat, SensorType,
    Status,
};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::{LiveFrame, LiveSource};
use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;

/// Longer than any gap between frames: the stream has ended (an `.oni` at its end, a device
/// unplugged).
const STALL: Duration = Duration::from_secs(3);
/// PrimeSense's published depth field of view (Carmine 1.08, Xtion Pro Live).
const NOMINAL_HFOV_DEG: f64 = 58.0;
const NOMINAL_VFOV_DEG: f64 = 45.0;

/// What the device said about itself before its first frame.
struct Opened {
    describe: String,
    calibration: Calibration,
    fps: f64,
}

struct Grabbed {
    index: u64,
    depth: DepthFrame,
    color: Option<RgbImage>,
}

pub struct OpenNi2Source {
    opened: Opened,
    frames: mpsc::Receiver<Result<Grabbed>>,
    ended: bool,
}

fn status(what: &str, s: Status) -> anyhow::Error {
    anyhow!("--live openni2: {what}: {s:?}")
}

/// Pinhole intrinsics from OpenNI2's fields of view (radians).
pub fn intrinsics_from_fov(width: u32, height: u32, hfov: f64, vfov: f64) -> Result<Intrinsics> {
    Intrinsics::from_fov(width, height, hfov, vfov).ok_or_else(|| {
        anyhow!(
            "--live openni2: the device reports an impossible camera ({width}x{height}, fields of view {hfov:.3} x {vfov:.3} rad)"
        )
    })
}

impl OpenNi2Source {
    /// `uri`: empty for the first device, else a device URI or an `.oni` file.
    pub fn open(uri: &str) -> Result<OpenNi2Source> {
        let (info_tx, info_rx) = mpsc::sync_channel::<Result<Opened>>(1);
        let (tx, rx) = mpsc::sync_channel::<Result<Grabbed>>(1);
        let uri = uri.to_string();
        // OpenNI2's streams borrow their device and its reads block: all of it lives on one
        // thread, which hands frames over.
        std::thread::Builder::new()
            .name("openni2".into())
            .spawn(move || capture(&uri, &info_tx, &tx))
            .context("cannot start the OpenNI2 capture thread")?;
        let opened = match info_rx.recv_timeout(Duration::from_secs(20)) {
            Ok(r) => r?,
            Err(_) => bail!("--live openni2: the device did not open within 20 s"),
        };
        Ok(OpenNi2Source {
            opened,
            frames: rx,
            ended: false,
        })
    }
}

fn capture(
    uri: &str,
    info: &mpsc::SyncSender<Result<Opened>>,
    tx: &mpsc::SyncSender<Result<Grabbed>>,
) {
    let setup = || -> Result<_> {
        openni2::init().map_err(|s| status("cannot start OpenNI2", s))?;
        let device = if uri.is_empty() {
            Device::open_default()
                .map_err(|s| status("no device found (plug one in, or name an .oni file)", s))?
        } else {
            Device::open_uri(uri).map_err(|s| status(&format!("cannot open {uri:?}"), s))?
        };
        Ok(device)
    };
    let mut device = match setup() {
        Ok(d) => d,
        Err(e) => {
            let _ = info.send(Err(e));
            return;
        }
    };
    // Depth and colour frames of one moment, where the device can pair them.
    let _ = device.enable_color_depth_sync(true);
    if uri.ends_with(".oni") {
        // A recording plays once; its end ends the run.
        let _ = device.set_playback_repeat_enabled(false);
    }
    let depth = match device.create_stream(SensorType::DEPTH) {
        Ok(s) => s,
        Err(s) => {
            let _ = info.send(Err(status("the device has no depth sensor", s)));
            return;
        }
    };
    let color = device.create_stream(SensorType::COLOR).ok();
    let registered = color.is_some()
        && device.is_image_registration_mode_supported(ImageRegistrationMode::DEPTH_TO_COLOR)
        && device.set_image_registration(true).is_ok();
    let mode = match depth.get_video_mode() {
        Ok(m) => m,
        Err(s) => {
            let _ = info.send(Err(status("the depth stream has no mode", s)));
            return;
        }
    };
    let unit_mm = match mode.pixel_format {
        PixelFormat::DEPTH_1_MM => 1.0f32,
        PixelFormat::DEPTH_100_UM => 0.1,
        other => {
            let _ = info.send(Err(anyhow!(
                "--live openni2: depth in {other:?}, not millimetres or 100 um (the driver's raw shift formats are not read)"
            )));
            return;
        }
    };
    // Registered depth is in the colour camera's geometry.
    let fov = |s: &openni2::Stream| (s.get_horizontal_fov(), s.get_vertical_fov());
    let (hfov, vfov) = match (&color, registered) {
        (Some(c), true) => fov(c),
        _ => fov(&depth),
    };
    let (w, h) = (
        mode.resolution_x.max(0) as u32,
        mode.resolution_y.max(0) as u32,
    );
    // A driver without the property (OpenNI2's Dummy device) gets PrimeSense's nominal
    // depth camera, and the description says so.
    let (hfov, vfov, nominal) = match (hfov, vfov) {
        (Ok(hf), Ok(vf)) => (hf as f64, vf as f64, false),
        _ => (
            NOMINAL_HFOV_DEG.to_radians(),
            NOMINAL_VFOV_DEG.to_radians(),
            true,
        ),
    };
    let calibration = intrinsics_from_fov(w, h, hfov, vfov).map(Calibration::new);
    let calibration = match calibration {
        Ok(c) => c,
        Err(e) => {
            let _ = info.send(Err(e));
            return;
        }
    };
    let name = device
        .info()
        .map(|i| format!("{} {}", i.vendor, i.name).trim().to_string())
        .unwrap_or_default();
    let started = depth
        .start()
        .map_err(|s| status("cannot start depth", s))
        .and_then(|_| match &color {
            Some(c) => c.start().map_err(|s| status("cannot start colour", s)),
            None => Ok(()),
        });
    if let Err(e) = started {
        let _ = info.send(Err(e));
        return;
    }
    let opened = Opened {
        describe: format!(
            "OpenNI2 {}{} ({w}x{h} at {} fps, {}{})",
            if name.is_empty() { "device" } else { &name },
            if uri.is_empty() {
                String::new()
            } else {
                format!(" {uri}")
            },
            mode.fps,
            match (&color, registered) {
                (None, _) => "no colour",
                (Some(_), true) => "depth registered to colour by the device",
                (Some(_), false) =>
                    "colour not registered to depth by the device: taken as one camera",
            },
            if nominal {
                "; no field of view reported: PrimeSense's nominal 58 x 45 degrees"
            } else {
                ""
            }
        ),
        calibration,
        fps: mode.fps.max(1) as f64,
    };
    if info.send(Ok(opened)).is_err() {
        return;
    }
    loop {
        let grabbed = (|| -> Result<Grabbed> {
            let f: Frame<OniDepthPixel> =
                depth.read_frame().map_err(|s| status("reading depth", s))?;
            let (fw, fh) = (f.width() as u32, f.height() as u32);
            let mm = f.pixels().iter().map(|&d| d as f32 * unit_mm).collect();
            let depth = DepthFrame::new(fw, fh, mm)?;
            let color = match &color {
                Some(c) => match c.get_video_mode() {
                    Ok(m) if matches!(m.pixel_format, PixelFormat::RGB888) => {
                        let cf: Frame<OniRGB888Pixel> =
                            c.read_frame().map_err(|s| status("reading colour", s))?;
                        let bytes = cf.pixels().iter().flat_map(|p| [p.r, p.g, p.b]).collect();
                        RgbImage::from_raw(cf.width() as u32, cf.height() as u32, bytes)
                    }
                    _ => None,
                },
                None => None,
            };
            Ok(Grabbed {
                index: f.index() as u64,
                depth,
                color,
            })
        })();
        if tx.send(grabbed).is_err() {
            return;
        }
    }
}

impl LiveSource for OpenNi2Source {
    fn describe(&self) -> String {
        self.opened.describe.clone()
    }

    fn calibration(&self) -> &Calibration {
        &self.opened.calibration
    }

    fn rate_hz(&self) -> f64 {
        self.opened.fps
    }

    fn next_frame(&mut self) -> Option<Result<LiveFrame>> {
        if self.ended {
            return None;
        }
        match self.frames.recv_timeout(STALL) {
            Ok(Ok(g)) => Some(Ok(LiveFrame {
                frame_no: g.index,
                captured: Instant::now(),
                depth: g.depth,
                color: g.color,
                detections: None,
                truth: None,
            })),
            Ok(Err(e)) => Some(Err(e)),
            Err(_) => {
                self.ended = true;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_field_of_view_gives_the_pinhole_focal_length() {
        // A PrimeSense depth camera: 58 x 45 degrees at 640x480 is the well-known ~570 px.
        let k = intrinsics_from_fov(640, 480, 58f64.to_radians(), 45f64.to_radians()).unwrap();
        assert!((k.fx - 577.3).abs() < 0.5, "{}", k.fx);
        assert!((k.fy - 579.4).abs() < 0.5, "{}", k.fy);
        assert!(intrinsics_from_fov(640, 480, 0.0, 0.8).is_err());
    }
}
