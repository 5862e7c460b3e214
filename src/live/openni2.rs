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
    Status, Stream, VideoMode,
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

/// The capture thread: opens the device, tells `open` what it found (or why it could not),
/// then hands over frames until `open`'s side hangs up.
fn capture(
    uri: &str,
    info: &mpsc::SyncSender<Result<Opened>>,
    tx: &mpsc::SyncSender<Result<Grabbed>>,
) {
    let device = match open_device(uri) {
        Ok(d) => d,
        Err(e) => {
            let _ = info.send(Err(e));
            return;
        }
    };
    let (streams, opened) = match Streams::start(&device, uri) {
        Ok(s) => s,
        Err(e) => {
            let _ = info.send(Err(e));
            return;
        }
    };
    if info.send(Ok(opened)).is_err() {
        return;
    }
    while tx.send(streams.grab()).is_ok() {}
}

/// Starts OpenNI2 and opens the device `uri` names (the first one when empty), set up before
/// any stream borrows it: depth and colour paired where the device can, a recording played once.
fn open_device(uri: &str) -> Result<Device> {
    openni2::init().map_err(|s| status("cannot start OpenNI2", s))?;
    let mut device = if uri.is_empty() {
        Device::open_default()
            .map_err(|s| status("no device found (plug one in, or name an .oni file)", s))?
    } else {
        Device::open_uri(uri).map_err(|s| status(&format!("cannot open {uri:?}"), s))?
    };
    // Depth and colour frames of one moment, where the device can pair them.
    let _ = device.enable_color_depth_sync(true);
    if uri.ends_with(".oni") {
        // A recording plays once; its end ends the run.
        let _ = device.set_playback_repeat_enabled(false);
    }
    Ok(device)
}

/// A started device's streams, and the depth unit they deliver.
///
/// note: colour is declared first so it is dropped (stopped and destroyed) before depth, the
/// order the streams were made in reversed: the Dummy driver's frame thread crashes when depth
/// goes first while the two are synced.
struct Streams<'d> {
    color: Option<Stream<'d>>,
    depth: Stream<'d>,
    unit_mm: f32,
}

impl<'d> Streams<'d> {
    /// Creates the depth stream (and colour where the device has it, registered to it where
    /// the device can), reads the camera off them and starts them; what the device said about
    /// itself comes back with them for `open`.
    fn start(device: &'d Device, uri: &str) -> Result<(Streams<'d>, Opened)> {
        let depth = device
            .create_stream(SensorType::DEPTH)
            .map_err(|s| status("the device has no depth sensor", s))?;
        let color = device.create_stream(SensorType::COLOR).ok();
        let registered = color.is_some()
            && device.is_image_registration_mode_supported(ImageRegistrationMode::DEPTH_TO_COLOR)
            && device.set_image_registration(true).is_ok();
        let mode = depth
            .get_video_mode()
            .map_err(|s| status("the depth stream has no mode", s))?;
        let unit_mm = depth_unit_mm(mode.pixel_format)?;
        // Registered depth is in the colour camera's geometry.
        let camera = match (&color, registered) {
            (Some(c), true) => c,
            _ => &depth,
        };
        let (calibration, nominal) = calibration_of(camera, &mode)?;
        let name = device
            .info()
            .map(|i| format!("{} {}", i.vendor, i.name).trim().to_string())
            .unwrap_or_default();
        depth.start().map_err(|s| status("cannot start depth", s))?;
        if let Some(c) = &color {
            c.start().map_err(|s| status("cannot start colour", s))?;
        }
        let opened = Opened {
            describe: describe_device(&name, uri, &mode, color.is_some(), registered, nominal),
            calibration,
            fps: mode.fps.max(1) as f64,
        };
        let streams = Streams {
            color,
            depth,
            unit_mm,
        };
        Ok((streams, opened))
    }

    /// The next depth frame in millimetres and, where the colour stream is RGB, its colour
    /// image (blocking until the device delivers).
    fn grab(&self) -> Result<Grabbed> {
        let f: Frame<OniDepthPixel> = self
            .depth
            .read_frame()
            .map_err(|s| status("reading depth", s))?;
        let (fw, fh) = (f.width() as u32, f.height() as u32);
        let mm = f
            .pixels()
            .iter()
            .map(|&d| d as f32 * self.unit_mm)
            .collect();
        let depth = DepthFrame::new(fw, fh, mm)?;
        Ok(Grabbed {
            index: f.index() as u64,
            depth,
            color: self.grab_color()?,
        })
    }

    /// The colour frame paired with the depth just read; `None` without a colour stream or
    /// where it is not RGB888 (other pixel formats, YUV or JPEG, are not read).
    fn grab_color(&self) -> Result<Option<RgbImage>> {
        let Some(c) = &self.color else {
            return Ok(None);
        };
        match c.get_video_mode() {
            Ok(m) if matches!(m.pixel_format, PixelFormat::RGB888) => {
                let cf: Frame<OniRGB888Pixel> =
                    c.read_frame().map_err(|s| status("reading colour", s))?;
                let bytes = cf.pixels().iter().flat_map(|p| [p.r, p.g, p.b]).collect();
                Ok(RgbImage::from_raw(
                    cf.width() as u32,
                    cf.height() as u32,
                    bytes,
                ))
            }
            _ => Ok(None),
        }
    }
}

/// Millimetres per depth unit of the stream's format: only the two metric formats are read,
/// so every depth frame is in millimetres whatever the driver.
fn depth_unit_mm(format: PixelFormat) -> Result<f32> {
    match format {
        PixelFormat::DEPTH_1_MM => Ok(1.0),
        PixelFormat::DEPTH_100_UM => Ok(0.1),
        other => bail!(
            "--live openni2: depth in {other:?}, not millimetres or 100 um (the driver's raw shift formats are not read)"
        ),
    }
}

/// The depth camera's pinhole from `camera`'s fields of view at the depth mode's size, and
/// whether it is PrimeSense's nominal one: a driver without the property (OpenNI2's Dummy
/// device) gets that, and the description says so.
fn calibration_of(camera: &Stream<'_>, mode: &VideoMode) -> Result<(Calibration, bool)> {
    let (w, h) = mode_size(mode);
    let (hfov, vfov, nominal) = match (camera.get_horizontal_fov(), camera.get_vertical_fov()) {
        (Ok(hf), Ok(vf)) => (hf as f64, vf as f64, false),
        _ => (
            NOMINAL_HFOV_DEG.to_radians(),
            NOMINAL_VFOV_DEG.to_radians(),
            true,
        ),
    };
    let calibration = intrinsics_from_fov(w, h, hfov, vfov).map(Calibration::new)?;
    Ok((calibration, nominal))
}

/// The mode's resolution in pixels (a driver's negative value read as 0, which the
/// intrinsics then refuse).
fn mode_size(mode: &VideoMode) -> (u32, u32) {
    (
        mode.resolution_x.max(0) as u32,
        mode.resolution_y.max(0) as u32,
    )
}

/// The device as messages and `summary.json` name it: vendor and model, the URI, the depth
/// mode, how colour relates to depth, and whether the camera is a guess.
fn describe_device(
    name: &str,
    uri: &str,
    mode: &VideoMode,
    has_color: bool,
    registered: bool,
    nominal: bool,
) -> String {
    let (w, h) = mode_size(mode);
    format!(
        "OpenNI2 {}{} ({w}x{h} at {} fps, {}{})",
        if name.is_empty() { "device" } else { name },
        if uri.is_empty() {
            String::new()
        } else {
            format!(" {uri}")
        },
        mode.fps,
        match (has_color, registered) {
            (false, _) => "no colour",
            (true, true) => "depth registered to colour by the device",
            (true, false) => "colour not registered to depth by the device: taken as one camera",
        },
        if nominal {
            "; no field of view reported: PrimeSense's nominal 58 x 45 degrees"
        } else {
            ""
        }
    )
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
