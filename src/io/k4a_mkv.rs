//! Azure Kinect / Orbbec Femto `.mkv` recordings: Matroska as the Azure Kinect Sensor SDK's record
//! API writes it (k4arecorder, and the Orbbec SDK's K4A wrapper, which keeps the layout). Video
//! tracks named COLOR, DEPTH and IR are `V_MS/VFW/FOURCC` with a BITMAPINFOHEADER as codec private
//! data (DEPTH `b16g`: 16-bit big-endian millimetres, 0 = no reading; COLOR `MJPG`, `NV12`, `YUY2`
//! or `BGRA`), the device's factory calibration is attached as `calibration.json`, and `K4A_*`
//! tags give the modes and the clock (`K4A_START_OFFSET_NS`: block timestamps count from the
//! first capture's device time; `K4A_DEPTH_DELAY_NS`: depth runs that far behind colour).
//!
//! The Matroska layer is a small EBML reader of our own rather than a demuxer crate: the
//! calibration lives in an attachment, which matroska-demuxer does not read, and a recording cut
//! short (an interrupted copy, a full disk) should still give the frames it holds, where a
//! demuxer that follows the SeekHead to the Cues and Tags at the file's end refuses to open it.
//!
//! Lens model: the factory calibration is the SDK's Brown-Conrady variant of OpenCV's rational
//! model (k1..k6, a centre of distortion, p1 p2), while [`Calibration`] holds OpenCV's five
//! coefficients. The five are fitted by least squares over each camera's whole image: the ray
//! every sampled pixel sees through the factory model must project back onto that pixel through
//! the fitted one. What five terms cannot follow is reported, never refused: the worst miss in
//! pixels goes into `calibration_source` and [`LensFit`]. On a retail-like calibration (the test
//! fixture's, modelled on a real device) NFOV binned depth misses by 0.17 px at most within its
//! lit 75x65 degree field and by 3 px in the image's unlit corners; the colour lens, whose
//! k4..k6 are far from 0, by 2.2 px at most (0.6 px RMS) at 720p, proportionally more at higher
//! resolutions.

use anyhow::{Context, Result, anyhow, bail};
use image::RgbImage;
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector3};
use serde::Deserialize;
use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};

use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;
use crate::io::recording::{RecordedFrame, Recording, RecordingHeader};

// EBML / Matroska element IDs (with their length markers, as they appear in the file).
const ID_EBML: u32 = 0x1A45_DFA3;
const ID_DOC_TYPE: u32 = 0x4282;
const ID_SEGMENT: u32 = 0x1853_8067;
const ID_SEEK_HEAD: u32 = 0x114D_9B74;
const ID_SEEK: u32 = 0x4DBB;
const ID_SEEK_ID: u32 = 0x53AB;
const ID_SEEK_POSITION: u32 = 0x53AC;
const ID_INFO: u32 = 0x1549_A966;
const ID_TIMESTAMP_SCALE: u32 = 0x2A_D7B1;
const ID_TRACKS: u32 = 0x1654_AE6B;
const ID_TRACK_ENTRY: u32 = 0xAE;
const ID_TRACK_NUMBER: u32 = 0xD7;
const ID_TRACK_UID: u32 = 0x73C5;
const ID_TRACK_NAME: u32 = 0x536E;
const ID_CODEC_ID: u32 = 0x86;
const ID_CODEC_PRIVATE: u32 = 0x63A2;
const ID_DEFAULT_DURATION: u32 = 0x23_E383;
const ID_VIDEO: u32 = 0xE0;
const ID_PIXEL_WIDTH: u32 = 0xB0;
const ID_PIXEL_HEIGHT: u32 = 0xBA;
const ID_CONTENT_ENCODINGS: u32 = 0x6D80;
const ID_ATTACHMENTS: u32 = 0x1941_A469;
const ID_ATTACHED_FILE: u32 = 0x61A7;
const ID_FILE_NAME: u32 = 0x466E;
const ID_FILE_DATA: u32 = 0x465C;
const ID_FILE_UID: u32 = 0x46AE;
const ID_TAGS: u32 = 0x1254_C367;
const ID_TAG: u32 = 0x7373;
const ID_TARGETS: u32 = 0x63C0;
const ID_TAG_ATTACHMENT_UID: u32 = 0x63C6;
const ID_SIMPLE_TAG: u32 = 0x67C8;
const ID_TAG_NAME: u32 = 0x45A3;
const ID_TAG_STRING: u32 = 0x4487;
const ID_CLUSTER: u32 = 0x1F43_B675;
const ID_CLUSTER_TIMESTAMP: u32 = 0xE7;
const ID_SIMPLE_BLOCK: u32 = 0xA3;
const ID_BLOCK_GROUP: u32 = 0xA0;
const ID_BLOCK: u32 = 0xA1;
const ID_CUES: u32 = 0x1C53_BB6B;
const ID_CHAPTERS: u32 = 0x1043_A770;

/// Header elements are read whole; a real recording's are a few kilobytes.
const MAX_HEADER_ELEMENT: u64 = 16 << 20;
/// The largest frame a k4a recording can hold is a 4096x3072 BGRA image (48 MiB).
const MAX_BLOCK: u64 = 256 << 20;
/// A factory calibration is about 10 kB; anything far larger is not one.
const MAX_CALIBRATION: u64 = 1 << 20;
/// Depth frames held back while waiting for the colour stream to catch up; past this a depth
/// frame goes out without colour rather than letting a colour gap fill memory.
const MAX_PENDING_DEPTH: usize = 8;

/// The Azure Kinect depth modes (K4A_DEPTH_MODE), each a crop and binning of the 1024x1024 sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthMode {
    NfovBinned,
    NfovUnbinned,
    WfovBinned,
    WfovUnbinned,
    PassiveIr,
}

impl DepthMode {
    const ALL: [DepthMode; 5] = [
        DepthMode::NfovBinned,
        DepthMode::NfovUnbinned,
        DepthMode::WfovBinned,
        DepthMode::WfovUnbinned,
        DepthMode::PassiveIr,
    ];

    /// The K4A_DEPTH_MODE tag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            DepthMode::NfovBinned => "NFOV_2X2BINNED",
            DepthMode::NfovUnbinned => "NFOV_UNBINNED",
            DepthMode::WfovBinned => "WFOV_2X2BINNED",
            DepthMode::WfovUnbinned => "WFOV_UNBINNED",
            DepthMode::PassiveIr => "PASSIVE_IR",
        }
    }

    pub fn from_name(name: &str) -> Option<DepthMode> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The image size in pixels.
    pub fn size(self) -> (u32, u32) {
        self.geometry().2
    }

    /// The SDK's mode table (transformation_get_mode_specific_depth_camera_calibration): the
    /// sensor binned to this size, then cropped by this offset, gives the image.
    fn geometry(self) -> ((f64, f64), (f64, f64), (u32, u32)) {
        match self {
            DepthMode::NfovBinned => ((512.0, 512.0), (96.0, 90.0), (320, 288)),
            DepthMode::NfovUnbinned => ((1024.0, 1024.0), (192.0, 180.0), (640, 576)),
            DepthMode::WfovBinned => ((512.0, 512.0), (0.0, 0.0), (512, 512)),
            DepthMode::WfovUnbinned | DepthMode::PassiveIr => {
                ((1024.0, 1024.0), (0.0, 0.0), (1024, 1024))
            }
        }
    }

    fn from_size(width: u32, height: u32) -> Option<DepthMode> {
        // WFOV unbinned and passive IR share a size and a calibration: either reads the same.
        Self::ALL.into_iter().find(|m| m.size() == (width, height))
    }
}

/// How a colour track's frames are encoded (the BITMAPINFOHEADER's FourCC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorFormat {
    Mjpg,
    Nv12,
    Yuy2,
    Bgra,
}

impl ColorFormat {
    /// The FourCC, as K4A_COLOR_MODE spells it.
    pub fn name(self) -> &'static str {
        match self {
            ColorFormat::Mjpg => "MJPG",
            ColorFormat::Nv12 => "NV12",
            ColorFormat::Yuy2 => "YUY2",
            ColorFormat::Bgra => "BGRA",
        }
    }
}

/// The Azure model's lens type (ModelType in calibration.json).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LensModel {
    /// `CALIBRATION_LensDistortionModelBrownConrady`: retail devices; tangential terms as OpenCV's.
    BrownConrady,
    /// `CALIBRATION_LensDistortionModelRational6KT`: early internal devices; the cross terms
    /// lack OpenCV's factor 2.
    Rational6Kt,
}

/// The lens distortion of one camera in the SDK's model, in normalised image coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AzureLens {
    pub model: LensModel,
    /// Radial terms: (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶).
    pub k: [f64; 6],
    /// Centre of distortion on the z = 1 plane.
    pub codx: f64,
    pub cody: f64,
    pub p1: f64,
    pub p2: f64,
    /// Rays further than this from the axis (on the z = 1 plane) are outside the calibrated lens.
    pub metric_radius: f64,
}

impl AzureLens {
    /// The distorted point and its Jacobian (row-major) for an ideal point, as the SDK's
    /// transformation_project_internal computes them; `None` outside the metric radius or where
    /// the rational model has a pole.
    fn project(&self, x: f64, y: f64) -> Option<((f64, f64), [f64; 4])> {
        let [k1, k2, k3, k4, k5, k6] = self.k;
        let (xp, yp) = (x - self.codx, y - self.cody);
        let rs = xp * xp + yp * yp;
        if rs > self.metric_radius * self.metric_radius {
            return None;
        }
        let a = 1.0 + rs * (k1 + rs * (k2 + rs * k3));
        let b = 1.0 + rs * (k4 + rs * (k5 + rs * k6));
        if b.abs() < 1e-9 {
            return None;
        }
        let d = a / b;
        let c = match self.model {
            LensModel::BrownConrady => 2.0,
            LensModel::Rational6Kt => 1.0,
        };
        let (p1, p2) = (self.p1, self.p2);
        let xy = xp * yp;
        let xd = xp * d + (rs + 2.0 * xp * xp) * p2 + c * xy * p1 + self.codx;
        let yd = yp * d + (rs + 2.0 * yp * yp) * p1 + c * xy * p2 + self.cody;
        let da = k1 + rs * (2.0 * k2 + 3.0 * k3 * rs);
        let db = k4 + rs * (2.0 * k5 + 3.0 * k6 * rs);
        let dd = 2.0 * (da * b - a * db) / (b * b);
        let j = [
            d + xp * xp * dd + 6.0 * xp * p2 + c * yp * p1,
            xp * yp * dd + 2.0 * yp * p2 + c * xp * p1,
            xp * yp * dd + 2.0 * xp * p1 + c * yp * p2,
            d + yp * yp * dd + 6.0 * yp * p1 + c * xp * p2,
        ];
        (xd.is_finite() && yd.is_finite()).then_some(((xd, yd), j))
    }

    /// The ideal point whose distorted image is (xd, yd), by Newton's method from the radial
    /// inverse guess (the SDK's approach); `None` where it does not converge or leaves the lens.
    fn unproject(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        let [k1, k2, k3, k4, k5, k6] = self.k;
        let (xpd, ypd) = (xd - self.codx, yd - self.cody);
        let rs = xpd * xpd + ypd * ypd;
        let a = 1.0 + rs * (k1 + rs * (k2 + rs * k3));
        let b = 1.0 + rs * (k4 + rs * (k5 + rs * k6));
        let guess = if a.abs() > 1e-9 { b / a } else { 1.0 };
        let (mut x, mut y) = (xpd * guess + self.codx, ypd * guess + self.cody);
        let mut restarted = false;
        for _ in 0..30 {
            let Some(((u, v), j)) = self.project(x, y) else {
                // A guess past the lens's edge: start again from the distorted point itself.
                if restarted {
                    return None;
                }
                restarted = true;
                (x, y) = (xd, yd);
                continue;
            };
            let (eu, ev) = (xd - u, yd - v);
            if eu * eu + ev * ev < 1e-24 {
                return Some((x, y));
            }
            let det = j[0] * j[3] - j[1] * j[2];
            if det.abs() < 1e-12 {
                return None;
            }
            x += (j[3] * eu - j[1] * ev) / det;
            y += (j[0] * ev - j[2] * eu) / det;
        }
        let ((u, v), _) = self.project(x, y)?;
        ((xd - u).hypot(yd - v) < 1e-9).then_some((x, y))
    }
}

/// One camera of the factory calibration as calibration.json gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct FactoryCamera {
    /// Principal point and focal lengths as fractions of the sensor's width and height, (0, 0)
    /// the top-left pixel's corner ("unitized and 0-cornered" in the SDK's words).
    pub cx: f64,
    pub cy: f64,
    pub fx: f64,
    pub fy: f64,
    pub lens: AzureLens,
    pub sensor_width: u32,
    pub sensor_height: u32,
    /// Maps points of the calibration's reference frame (mm) into this camera (Rt, metres in
    /// the file).
    pub camera_from_reference: Matrix4<f64>,
}

impl FactoryCamera {
    /// The SDK's mode-specific calibration: scale to the binned size, shift by the crop, then
    /// move the origin from the top-left pixel's corner to its centre.
    fn pixel_intrinsics(
        &self,
        binned: (f64, f64),
        crop: (f64, f64),
        out: (u32, u32),
    ) -> Intrinsics {
        Intrinsics {
            width: out.0,
            height: out.1,
            fx: self.fx * binned.0,
            fy: self.fy * binned.1,
            cx: self.cx * binned.0 - crop.0 - 0.5,
            cy: self.cy * binned.1 - crop.1 - 0.5,
        }
    }

    /// Pixel intrinsics of the depth image in `mode`.
    pub fn depth_intrinsics(&self, mode: DepthMode) -> Intrinsics {
        let (binned, crop, out) = mode.geometry();
        self.pixel_intrinsics(binned, crop, out)
    }

    /// Pixel intrinsics of a colour image of `width` x `height`: the 4:3 sensor scaled to the
    /// image's width and cropped top and bottom to its height, which is the SDK's table for all
    /// six colour modes (720p: 1280x960 cropped by 120 rows, ..., 3072p: the sensor itself). A
    /// legacy 16:9 sensor calibration is first extended to 4:3 as the SDK does.
    pub fn color_intrinsics(&self, width: u32, height: u32) -> Result<Intrinsics> {
        let (sw, sh) = (self.sensor_width as f64, self.sensor_height as f64);
        let (cy, fy) = if self.sensor_width * 9 == self.sensor_height * 16 {
            // 16:9 sensor: the 4:3 frame is (sh + 2 * extra) rows high around the same centre.
            let full = sw * 3.0 / 4.0;
            let extra = (full - sh) / 2.0;
            ((self.cy * sh + extra) / full, self.fy * sh / full)
        } else if self.sensor_width * 3 == self.sensor_height * 4 {
            (self.cy, self.fy)
        } else {
            bail!(
                "colour sensor of {}x{} is neither 4:3 nor 16:9",
                self.sensor_width,
                self.sensor_height
            );
        };
        let binned_h = width as f64 * 3.0 / 4.0;
        if (height as f64) > binned_h {
            bail!("a {width}x{height} colour image is taller than the 4:3 sensor allows");
        }
        let four_three = FactoryCamera {
            cy,
            fy,
            ..self.clone()
        };
        Ok(four_three.pixel_intrinsics(
            (width as f64, binned_h),
            (0.0, (binned_h - height as f64) / 2.0),
            (width, height),
        ))
    }
}

/// The parts of calibration.json this reader uses.
#[derive(Debug, Clone, PartialEq)]
pub struct FactoryCalibration {
    /// CALIBRATION_CameraLocationD0.
    pub depth: FactoryCamera,
    /// CALIBRATION_CameraLocationPV0, when the file has one.
    pub color: Option<FactoryCamera>,
    /// Metadata.DeviceName and Metadata.SerialId, for messages.
    pub device: Option<String>,
    pub serial: Option<String>,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
struct JsonFile {
    calibration_information: JsonInformation,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
struct JsonInformation {
    cameras: Vec<JsonCamera>,
    #[serde(default)]
    metadata: Option<JsonMetadata>,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
struct JsonMetadata {
    #[serde(default)]
    serial_id: Option<String>,
    #[serde(default)]
    device_name: Option<String>,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
struct JsonCamera {
    location: String,
    intrinsics: JsonIntrinsics,
    rt: JsonRt,
    sensor_width: u32,
    sensor_height: u32,
    #[serde(default)]
    metric_radius: f64,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
struct JsonIntrinsics {
    model_type: String,
    model_parameter_count: u32,
    model_parameters: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
struct JsonRt {
    rotation: Vec<f64>,
    translation: Vec<f64>,
}

fn factory_camera(c: &JsonCamera) -> Result<FactoryCamera> {
    let what = &c.location;
    let model = match c.intrinsics.model_type.as_str() {
        "CALIBRATION_LensDistortionModelBrownConrady" => LensModel::BrownConrady,
        "CALIBRATION_LensDistortionModelRational6KT" => LensModel::Rational6Kt,
        other => bail!("{what}: lens model {other:?} is not one the SDK projects with"),
    };
    let p = &c.intrinsics.model_parameters;
    if c.intrinsics.model_parameter_count < 14 || p.len() < 14 {
        bail!(
            "{what}: {} lens parameters ({} listed), the model has 14",
            c.intrinsics.model_parameter_count,
            p.len()
        );
    }
    if let Some(bad) = p[..14].iter().position(|v| !v.is_finite()) {
        bail!("{what}: lens parameter {bad} is not a number");
    }
    // The SDK's parameter order: cx cy fx fy k1..k6 codx cody p2 p1.
    let (cx, cy, fx, fy) = (p[0], p[1], p[2], p[3]);
    if !(0.05..20.0).contains(&fx) || !(0.05..20.0).contains(&fy) {
        bail!("{what}: focal length ({fx}, {fy}) of the sensor size is impossible");
    }
    if !(0.0..1.0).contains(&cx) || !(0.0..1.0).contains(&cy) {
        bail!("{what}: principal point ({cx}, {cy}) lies off the sensor");
    }
    if c.sensor_width == 0 || c.sensor_height == 0 || c.sensor_width > 1 << 16 {
        bail!(
            "{what}: sensor of {}x{} pixels is impossible",
            c.sensor_width,
            c.sensor_height
        );
    }
    if !c.metric_radius.is_finite() || c.metric_radius < 0.0 {
        bail!("{what}: MetricRadius {} is impossible", c.metric_radius);
    }
    // As the SDK: a radius of 0 means the factory did not estimate it; 1.7 is about 120 degrees.
    let metric_radius = if c.metric_radius <= 1e-4 {
        1.7
    } else {
        c.metric_radius
    };
    let (r, t) = (&c.rt.rotation, &c.rt.translation);
    if r.len() != 9 || t.len() != 3 || r.iter().chain(t).any(|v| !v.is_finite()) {
        bail!("{what}: Rt needs 9 rotation and 3 translation numbers");
    }
    let rot = Matrix3::from_row_slice(r);
    let off = (rot.transpose() * rot - Matrix3::identity()).abs().max();
    if off > 1e-3 || rot.determinant() < 0.0 {
        bail!("{what}: Rt.Rotation is not a rotation (|RᵀR - I| = {off:.2e})");
    }
    let t_mm = Vector3::new(t[0], t[1], t[2]) * 1000.0;
    if t_mm.norm() > 1000.0 {
        bail!(
            "{what}: Rt.Translation puts the camera {:.0} mm from the reference: not one device",
            t_mm.norm()
        );
    }
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t_mm);
    Ok(FactoryCamera {
        cx,
        cy,
        fx,
        fy,
        lens: AzureLens {
            model,
            k: [p[4], p[5], p[6], p[7], p[8], p[9]],
            codx: p[10],
            cody: p[11],
            p2: p[12],
            p1: p[13],
            metric_radius,
        },
        sensor_width: c.sensor_width,
        sensor_height: c.sensor_height,
        camera_from_reference: m,
    })
}

/// Reads calibration.json (the device's factory calibration), checking that its values can be
/// a real device's.
pub fn parse_calibration(json: &[u8]) -> Result<FactoryCalibration> {
    let file: JsonFile =
        serde_json::from_slice(json).context("not an Azure Kinect calibration.json")?;
    let info = file.calibration_information;
    let find = |loc: &str| info.cameras.iter().find(|c| c.location == loc);
    let depth = find("CALIBRATION_CameraLocationD0")
        .context("no depth camera (CALIBRATION_CameraLocationD0) in the calibration")?;
    let depth = factory_camera(depth)?;
    if (depth.sensor_width, depth.sensor_height) != (1024, 1024) {
        bail!(
            "depth sensor of {}x{}: the depth modes crop a 1024x1024 sensor",
            depth.sensor_width,
            depth.sensor_height
        );
    }
    let color = find("CALIBRATION_CameraLocationPV0")
        .map(factory_camera)
        .transpose()?;
    let (device, serial) = match info.metadata {
        Some(m) => (m.device_name, m.serial_id),
        None => (None, None),
    };
    Ok(FactoryCalibration {
        depth,
        color,
        device,
        serial,
    })
}

/// OpenCV's five coefficients fitted to a camera's factory lens model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensFit {
    /// k1 k2 p1 p2 k3.
    pub distortion: [f64; 5],
    /// The worst and the RMS distance (pixels) between a sampled pixel and where its ray lands
    /// through the fitted model, over the whole image.
    pub max_residual_px: f64,
    pub rms_residual_px: f64,
    /// The worst distance within the field of view given to the fit (the lit part of a depth
    /// image); the whole image's when none was given.
    pub max_residual_in_view_px: f64,
    /// Pixels sampled (a grid over the image, less any outside the calibrated lens).
    pub samples: usize,
}

/// The depth modes' fields of view (horizontal, vertical, degrees) as the SDK gives them
/// (transformation_create_depth_camera_pinhole): NFOV's illuminator lights a 75x65 degree
/// hexagon and WFOV's a 120 degree circle, so the image's corners hold no readings.
pub fn depth_field_of_view(mode: DepthMode) -> (f64, f64) {
    match mode {
        DepthMode::NfovBinned | DepthMode::NfovUnbinned => (75.0, 65.0),
        _ => (120.0, 120.0),
    }
}

/// Fits k1 k2 p1 p2 k3 to `lens` seen through `k`, by linear least squares in pixels over a grid
/// of the image's pixels. OpenCV's model is linear in its coefficients once the ideal point is
/// known, and the factory model gives every pixel's ideal point, so the fit is exact where the
/// factory model has no k4..k6 and the nearest in pixels where it has. The whole image is
/// fitted, unlit corners included: fitted to the lit field alone the polynomial is a hundred
/// times closer there and a hundred pixels off in the corners, where a depth undistorter
/// would then fetch readings from the wrong side of the image. `fov_deg` (an ellipse in ray
/// angles) only bounds the region [`LensFit::max_residual_in_view_px`] reports on.
pub fn fit_opencv5(
    lens: &AzureLens,
    k: &Intrinsics,
    fov_deg: Option<(f64, f64)>,
) -> Result<LensFit> {
    const STEPS: u32 = 48;
    let mut rays = Vec::new();
    for j in 0..=STEPS {
        for i in 0..=STEPS {
            let u = (k.width.saturating_sub(1)) as f64 * i as f64 / STEPS as f64;
            let v = (k.height.saturating_sub(1)) as f64 * j as f64 / STEPS as f64;
            let (xd, yd) = ((u - k.cx) / k.fx, (v - k.cy) / k.fy);
            if let Some((x, y)) = lens.unproject(xd, yd) {
                let inside = fov_deg.is_none_or(|(h, w)| {
                    let (ax, ay) = (
                        x.atan().to_degrees() / (h / 2.0),
                        y.atan().to_degrees() / (w / 2.0),
                    );
                    ax * ax + ay * ay <= 1.0
                });
                rays.push((x, y, xd, yd, inside));
            }
        }
    }
    let n = rays.len();
    if n < 64 || !rays.iter().any(|r| r.4) {
        bail!(
            "the lens model sends only {n} of {} sampled pixels to rays: impossible calibration",
            (STEPS + 1) * (STEPS + 1)
        );
    }
    let basis = |x: f64, y: f64| {
        let r2 = x * x + y * y;
        (
            [
                x * r2,
                x * r2 * r2,
                2.0 * x * y,
                r2 + 2.0 * x * x,
                x * r2 * r2 * r2,
            ],
            [
                y * r2,
                y * r2 * r2,
                r2 + 2.0 * y * y,
                2.0 * x * y,
                y * r2 * r2 * r2,
            ],
        )
    };
    let mut a = DMatrix::<f64>::zeros(2 * n, 5);
    let mut b = DVector::<f64>::zeros(2 * n);
    for (i, &(x, y, xd, yd, _)) in rays.iter().enumerate() {
        let (bu, bv) = basis(x, y);
        for (c, (pu, pv)) in bu.iter().zip(&bv).enumerate() {
            a[(2 * i, c)] = k.fx * pu;
            a[(2 * i + 1, c)] = k.fy * pv;
        }
        b[2 * i] = k.fx * (xd - x);
        b[2 * i + 1] = k.fy * (yd - y);
    }
    // Columns span r² to r⁶: scale them alike so the solve is well conditioned.
    let scale: Vec<f64> = (0..5)
        .map(|c| {
            let m = a.column(c).amax();
            if m > 0.0 { m } else { 1.0 }
        })
        .collect();
    for (c, s) in scale.iter().enumerate() {
        a.column_mut(c).scale_mut(1.0 / s);
    }
    let sol = a
        .svd(true, true)
        .solve(&b, 1e-12)
        .map_err(|e| anyhow!("lens fit failed: {e}"))?;
    let d: Vec<f64> = (0..5).map(|c| sol[c] / scale[c]).collect();
    let (mut worst, mut worst_in_view, mut sum2) = (0.0f64, 0.0f64, 0.0f64);
    for &(x, y, xd, yd, inside) in &rays {
        let (bu, bv) = basis(x, y);
        let fu: f64 = x + bu.iter().zip(&d).map(|(p, q)| p * q).sum::<f64>();
        let fv: f64 = y + bv.iter().zip(&d).map(|(p, q)| p * q).sum::<f64>();
        let e = (k.fx * (fu - xd)).hypot(k.fy * (fv - yd));
        worst = worst.max(e);
        sum2 += e * e;
        if inside {
            worst_in_view = worst_in_view.max(e);
        }
    }
    let distortion = [d[0], d[1], d[2], d[3], d[4]];
    if distortion.iter().any(|v| !v.is_finite()) || !worst.is_finite() {
        bail!("lens fit gave no finite coefficients: impossible calibration");
    }
    Ok(LensFit {
        distortion,
        max_residual_px: worst,
        rms_residual_px: (sum2 / n as f64).sqrt(),
        max_residual_in_view_px: worst_in_view,
        samples: n,
    })
}

/// What a recording says about its device beyond [`RecordingHeader`].
#[derive(Debug, Clone)]
pub struct K4aInfo {
    pub depth_mode: DepthMode,
    pub color_format: Option<ColorFormat>,
    /// K4A_START_OFFSET_NS: the device time of the recording's timestamp 0.
    pub start_offset_ns: i64,
    /// K4A_DEPTH_DELAY_NS: depth's device time minus colour's within one capture.
    pub depth_delay_ns: i64,
    /// The track's DefaultDuration: one capture period.
    pub frame_period_ns: i64,
    pub depth_fit: LensFit,
    pub color_fit: Option<LensFit>,
    pub calibration: FactoryCalibration,
}

// ---------------------------------------------------------------------------------------------
// EBML

/// An element's place in the file: `data` is where its payload starts, `size` is `None` for an
/// element of unknown size (a recording still being written).
#[derive(Debug, Clone, Copy)]
struct Element {
    id: u32,
    start: u64,
    data: u64,
    size: Option<u64>,
}

impl Element {
    fn end(&self) -> Option<u64> {
        self.size.map(|s| self.data.saturating_add(s))
    }
}

/// Reads a variable-length integer: (value with the marker kept or stripped, length), `Err` with
/// `true` when the bytes run out, `false` when they are not a vint.
fn vint(b: &[u8], keep_marker: bool, max_len: usize) -> std::result::Result<(u64, usize), bool> {
    let first = *b.first().ok_or(true)?;
    if first == 0 {
        return Err(false);
    }
    let len = first.leading_zeros() as usize + 1;
    if len > max_len {
        return Err(false);
    }
    if b.len() < len {
        return Err(true);
    }
    let mut v = if keep_marker {
        first as u64
    } else {
        (first as u64) & (0xFF >> len)
    };
    for &byte in &b[1..len] {
        v = (v << 8) | byte as u64;
    }
    Ok((v, len))
}

/// An element size: `None` for "unknown" (all value bits set).
fn vint_size(b: &[u8]) -> std::result::Result<(Option<u64>, usize), bool> {
    let (v, len) = vint(b, false, 8)?;
    let all_ones = (1u64 << (7 * len)) - 1;
    Ok(((v != all_ones).then_some(v), len))
}

/// The children of a master element held in memory, as (id, payload).
fn children(buf: &[u8]) -> Result<Vec<(u32, &[u8])>> {
    let mut out = Vec::new();
    let mut i = 0usize;
    while i < buf.len() {
        let (id, n) = vint(&buf[i..], true, 4)
            .map_err(|_| anyhow!("damaged element at offset {i} of a header element"))?;
        let (size, m) = vint_size(&buf[i + n..])
            .map_err(|_| anyhow!("damaged element size at offset {i} of a header element"))?;
        let start = i + n + m;
        let size = size.ok_or_else(|| anyhow!("element of unknown size inside a header"))?;
        let end = usize::try_from(size)
            .ok()
            .and_then(|s| start.checked_add(s))
            .filter(|&e| e <= buf.len())
            .ok_or_else(|| anyhow!("element at offset {i} overruns its parent"))?;
        out.push((id as u32, &buf[start..end]));
        i = end;
    }
    Ok(out)
}

fn uint(b: &[u8]) -> Result<u64> {
    if b.len() > 8 {
        bail!("{}-byte integer", b.len());
    }
    Ok(b.iter().fold(0u64, |v, &x| (v << 8) | x as u64))
}

fn text(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// The file, read through a buffer with its length known, so that every element is checked
/// against the bytes that are there before anything is allocated for it.
struct Src {
    file: BufReader<File>,
    pos: u64,
    len: u64,
    path: PathBuf,
}

impl Src {
    fn open(path: &Path) -> Result<Src> {
        let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let len = file
            .metadata()
            .with_context(|| format!("cannot read {}", path.display()))?
            .len();
        Ok(Src {
            file: BufReader::with_capacity(1 << 16, file),
            pos: 0,
            len,
            path: path.to_path_buf(),
        })
    }

    fn read_at(&mut self, at: u64, buf: &mut [u8]) -> Result<()> {
        if at.saturating_add(buf.len() as u64) > self.len {
            bail!(
                "{}: truncated: {} bytes needed at byte {at}, the file ends at {}",
                self.path.display(),
                buf.len(),
                self.len
            );
        }
        if at != self.pos {
            // Short hops keep the buffer; after a failed read the position is unknown.
            let hop = (self.pos != u64::MAX)
                .then(|| i64::try_from(at as i128 - self.pos as i128).ok())
                .flatten();
            let r = match hop {
                Some(d) => self.file.seek_relative(d),
                None => self.file.seek(std::io::SeekFrom::Start(at)).map(|_| ()),
            };
            self.pos = u64::MAX;
            r.with_context(|| format!("cannot read {}", self.path.display()))?;
        }
        self.pos = u64::MAX;
        self.file
            .read_exact(buf)
            .with_context(|| format!("cannot read {} at byte {at}", self.path.display()))?;
        self.pos = at + buf.len() as u64;
        Ok(())
    }

    /// The element starting at `at`; `None` exactly at the end of the file.
    fn element(&mut self, at: u64) -> Result<Option<Element>> {
        if at >= self.len {
            return Ok(None);
        }
        let mut head = [0u8; 12];
        let n = (self.len - at).min(12) as usize;
        self.read_at(at, &mut head[..n])?;
        let damaged = |truncated: bool| {
            if truncated {
                anyhow!(
                    "{}: truncated: the file ends inside the element at byte {at}",
                    self.path.display()
                )
            } else {
                anyhow!(
                    "{}: damaged Matroska: no element at byte {at}",
                    self.path.display()
                )
            }
        };
        let (id, a) = vint(&head[..n], true, 4).map_err(damaged)?;
        let (size, b) = vint_size(&head[a..n]).map_err(damaged)?;
        Ok(Some(Element {
            id: id as u32,
            start: at,
            data: at + (a + b) as u64,
            size,
        }))
    }

    /// An element's payload, which must be known-sized, at most `max` bytes and in the file.
    fn body(&mut self, e: &Element, max: u64, what: &str) -> Result<Vec<u8>> {
        let size = e.size.with_context(|| {
            format!(
                "{}: {what} at byte {} has no size",
                self.path.display(),
                e.start
            )
        })?;
        if size > max {
            bail!(
                "{}: {what} at byte {} claims {size} bytes, more than a recording's ever holds",
                self.path.display(),
                e.start
            );
        }
        let mut buf = vec![0u8; size as usize];
        self.read_at(e.data, &mut buf)?;
        Ok(buf)
    }
}

#[derive(Debug, Clone, Default)]
struct Track {
    number: u64,
    uid: u64,
    name: String,
    codec: String,
    private: Vec<u8>,
    default_duration_ns: Option<u64>,
    width: u32,
    height: u32,
    encoded: bool,
}

#[derive(Debug, Clone, Default)]
struct Tag {
    name: String,
    value: String,
    attachment_uids: Vec<u64>,
}

#[derive(Debug, Clone)]
struct Attachment {
    name: String,
    uid: u64,
    data: Option<Element>,
}

/// What the top level of the segment holds before (or, through the SeekHead, after) the frames.
#[derive(Default)]
struct Layout {
    /// Where the segment's payload ends, as declared (`None`: unknown size).
    declared_end: Option<u64>,
    first_cluster: Option<u64>,
    timestamp_scale: Option<u64>,
    tracks: Option<Vec<Track>>,
    tags: Vec<Tag>,
    attachments: Option<Vec<Attachment>>,
    /// Header elements the SeekHead places past the end of the file.
    lost: Vec<&'static str>,
}

fn parse_tracks(buf: &[u8]) -> Result<Vec<Track>> {
    let mut tracks = Vec::new();
    for (id, entry) in children(buf)? {
        if id != ID_TRACK_ENTRY {
            continue;
        }
        let mut t = Track::default();
        for (id, v) in children(entry)? {
            match id {
                ID_TRACK_NUMBER => t.number = uint(v)?,
                ID_TRACK_UID => t.uid = uint(v)?,
                ID_TRACK_NAME => t.name = text(v),
                ID_CODEC_ID => t.codec = text(v),
                ID_CODEC_PRIVATE => t.private = v.to_vec(),
                ID_DEFAULT_DURATION => t.default_duration_ns = Some(uint(v)?),
                ID_CONTENT_ENCODINGS => t.encoded = true,
                ID_VIDEO => {
                    for (id, v) in children(v)? {
                        match id {
                            ID_PIXEL_WIDTH => t.width = u32::try_from(uint(v)?).unwrap_or(0),
                            ID_PIXEL_HEIGHT => t.height = u32::try_from(uint(v)?).unwrap_or(0),
                            _ => {}
                        }
                    }
                }
                _ => {}
            }
        }
        tracks.push(t);
    }
    Ok(tracks)
}

fn parse_tags(buf: &[u8], out: &mut Vec<Tag>) -> Result<()> {
    for (id, tag) in children(buf)? {
        if id != ID_TAG {
            continue;
        }
        let (mut attachments, mut simple) = (Vec::new(), Vec::new());
        for (id, v) in children(tag)? {
            match id {
                ID_TARGETS => {
                    for (id, v) in children(v)? {
                        if id == ID_TAG_ATTACHMENT_UID {
                            attachments.push(uint(v)?);
                        }
                    }
                }
                ID_SIMPLE_TAG => {
                    let (mut name, mut value) = (String::new(), String::new());
                    for (id, v) in children(v)? {
                        match id {
                            ID_TAG_NAME => name = text(v),
                            ID_TAG_STRING => value = text(v),
                            _ => {}
                        }
                    }
                    simple.push((name, value));
                }
                _ => {}
            }
        }
        for (name, value) in simple {
            out.push(Tag {
                name,
                value,
                attachment_uids: attachments.clone(),
            });
        }
    }
    Ok(())
}

/// The attachments' names and UIDs, and where each one's data lies (read only when wanted).
fn parse_attachments(src: &mut Src, e: &Element) -> Result<Vec<Attachment>> {
    let end = e.end().unwrap_or(src.len).min(src.len);
    let mut out = Vec::new();
    let mut at = e.data;
    while at < end {
        let Some(file) = src.element(at)? else { break };
        let file_end = file
            .end()
            .with_context(|| format!("{}: attachment of unknown size", src.path.display()))?;
        if file.id == ID_ATTACHED_FILE {
            let mut a = Attachment {
                name: String::new(),
                uid: 0,
                data: None,
            };
            let mut p = file.data;
            while p < file_end.min(src.len) {
                let Some(c) = src.element(p)? else { break };
                let c_end = c.end().with_context(|| {
                    format!("{}: attachment field of unknown size", src.path.display())
                })?;
                match c.id {
                    ID_FILE_NAME => a.name = text(&src.body(&c, 4096, "attachment name")?),
                    ID_FILE_UID => a.uid = uint(&src.body(&c, 8, "attachment UID")?)?,
                    ID_FILE_DATA => a.data = Some(c),
                    _ => {}
                }
                p = c_end;
            }
            out.push(a);
        }
        at = file_end;
    }
    Ok(out)
}

impl Layout {
    /// Reads one header element into the layout; false for elements it does not keep.
    fn take(&mut self, src: &mut Src, e: &Element) -> Result<bool> {
        let path = src.path.display().to_string();
        match e.id {
            ID_INFO if self.timestamp_scale.is_none() => {
                let buf = src.body(e, MAX_HEADER_ELEMENT, "segment info")?;
                let mut scale = 1_000_000;
                for (id, v) in children(&buf).with_context(|| format!("{path}: segment info"))? {
                    if id == ID_TIMESTAMP_SCALE {
                        scale = uint(v)?;
                    }
                }
                if scale == 0 {
                    bail!("{path}: the timestamp scale is 0");
                }
                self.timestamp_scale = Some(scale);
            }
            ID_TRACKS if self.tracks.is_none() => {
                let buf = src.body(e, MAX_HEADER_ELEMENT, "track list")?;
                self.tracks =
                    Some(parse_tracks(&buf).with_context(|| format!("{path}: track list"))?);
            }
            ID_TAGS => {
                let buf = src.body(e, MAX_HEADER_ELEMENT, "tags")?;
                parse_tags(&buf, &mut self.tags).with_context(|| format!("{path}: tags"))?;
            }
            ID_ATTACHMENTS if self.attachments.is_none() => {
                self.attachments = Some(parse_attachments(src, e)?);
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    fn complete(&self) -> bool {
        self.timestamp_scale.is_some()
            && self.tracks.is_some()
            && self.attachments.is_some()
            && !self.tags.is_empty()
    }
}

/// A SeekHead's entries as (element id, absolute position).
fn seek_entries(buf: &[u8], segment_data: u64) -> Result<Vec<(u32, u64)>> {
    let mut out = Vec::new();
    for (id, seek) in children(buf)? {
        if id != ID_SEEK {
            continue;
        }
        let (mut target, mut pos) = (None, None);
        for (id, v) in children(seek)? {
            match id {
                ID_SEEK_ID => target = u32::try_from(uint(v)?).ok(),
                ID_SEEK_POSITION => pos = Some(uint(v)?),
                _ => {}
            }
        }
        if let (Some(t), Some(p)) = (target, pos) {
            out.push((t, segment_data.saturating_add(p)));
        }
    }
    Ok(out)
}

/// Finds the segment and its header elements: those before the first cluster by walking, those
/// after it through the SeekHead (mkvmerge and mkvpropedit put tags at the end), and, with no
/// SeekHead, by walking on over the clusters.
fn read_layout(src: &mut Src) -> Result<Layout> {
    let path = src.path.display().to_string();
    let head = src
        .element(0)?
        .filter(|e| e.id == ID_EBML)
        .with_context(|| format!("{path}: not a Matroska file"))?;
    let ebml = src.body(&head, 4096, "EBML header")?;
    let doc = children(&ebml)
        .with_context(|| format!("{path}: EBML header"))?
        .into_iter()
        .find(|(id, _)| *id == ID_DOC_TYPE)
        .map(|(_, v)| text(v))
        .unwrap_or_default();
    if doc != "matroska" && doc != "webm" {
        bail!("{path}: an EBML file of type {doc:?}, not Matroska");
    }
    let mut at = head.end().unwrap_or(src.len);
    let segment = loop {
        let e = src
            .element(at)?
            .with_context(|| format!("{path}: no Matroska segment"))?;
        if e.id == ID_SEGMENT {
            break e;
        }
        at = e
            .end()
            .with_context(|| format!("{path}: no Matroska segment"))?;
    };
    let mut layout = Layout {
        declared_end: segment.end(),
        ..Layout::default()
    };
    let limit = layout.declared_end.unwrap_or(u64::MAX).min(src.len);
    let mut seeks: Vec<(u32, u64)> = Vec::new();
    let mut at = segment.data;
    while at < limit {
        let Some(e) = src.element(at)? else { break };
        if e.id == ID_CLUSTER {
            layout.first_cluster = Some(e.start);
            break;
        }
        if e.id == ID_SEEK_HEAD {
            let buf = src.body(&e, MAX_HEADER_ELEMENT, "seek head")?;
            seeks.extend(
                seek_entries(&buf, segment.data).with_context(|| format!("{path}: seek head"))?,
            );
        } else {
            layout.take(src, &e)?;
        }
        at = e.end().with_context(|| {
            format!(
                "{path}: header element {:#x} at byte {} has no size",
                e.id, e.start
            )
        })?;
    }
    let had_seek_head = !seeks.is_empty();
    let mut followed = Vec::new();
    while let Some((id, pos)) = seeks.pop() {
        if id == ID_SEEK_HEAD {
            // mkvmerge's first SeekHead may point to a second one at the end of the file.
            if followed.contains(&pos) || followed.len() > 8 {
                continue;
            }
            followed.push(pos);
            if let Ok(Some(e)) = src.element(pos)
                && e.id == ID_SEEK_HEAD
                && e.end().is_some_and(|end| end <= src.len)
            {
                let buf = src.body(&e, MAX_HEADER_ELEMENT, "seek head")?;
                seeks.extend(
                    seek_entries(&buf, segment.data)
                        .with_context(|| format!("{path}: seek head"))?,
                );
            }
            continue;
        }
        let name = match id {
            ID_INFO if layout.timestamp_scale.is_none() => "segment info",
            ID_TRACKS if layout.tracks.is_none() => "track list",
            ID_TAGS if layout.tags.is_empty() => "tags",
            ID_ATTACHMENTS if layout.attachments.is_none() => "attachments",
            _ => continue,
        };
        if pos >= src.len {
            layout.lost.push(name);
            continue;
        }
        match src.element(pos) {
            Ok(Some(e)) if e.id == id && e.end().is_some_and(|end| end <= src.len) => {
                layout.take(src, &e)?;
            }
            // An element cut by the file's end, or a stale SeekHead: as good as lost.
            _ => layout.lost.push(name),
        }
    }
    if !layout.complete() && !had_seek_head {
        // No SeekHead to say where the rest is: walk on over the clusters by their sizes.
        if let Some(mut at) = layout.first_cluster {
            while at < limit && !layout.complete() {
                let Ok(Some(e)) = src.element(at) else { break };
                match e.end() {
                    Some(end) if end <= src.len => {
                        layout.take(src, &e)?;
                        at = end;
                    }
                    _ => break,
                }
            }
        }
    }
    Ok(layout)
}

// ---------------------------------------------------------------------------------------------
// Reading

/// One block of a track we read, its time on the recording's clock (ns from timestamp 0).
struct Raw {
    time_ns: i64,
    data: Vec<u8>,
    at: u64,
}

enum Next {
    Block {
        track: u64,
        raw: Raw,
    },
    /// A block of a wanted track that cannot be taken apart; the stream goes on after it.
    Bad {
        track: u64,
        error: anyhow::Error,
    },
    End,
}

/// Where the frame reader is in the clusters.
struct Cursor {
    pos: u64,
    /// The cluster being read: its timestamp and its end (`None`: unknown size).
    cluster: Option<(Option<u64>, Option<u64>)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DepthBytes {
    BigEndian,
    /// Early recordings stored depth as `YUY2`: 16-bit little-endian words.
    LittleEndian,
}

struct ColorStream {
    number: u64,
    format: ColorFormat,
    width: u32,
    height: u32,
}

/// An Azure Kinect / Orbbec recording read frame by frame, a block at a time.
///
/// Colour pairs with depth the way the SDK's playback regroups blocks into captures (one
/// trigger of both cameras): colour is shifted by the depth delay, and the colour block within
/// half a frame period of a depth block is its partner. TUM's nearest-first matching would be
/// wrong here: with a depth delay of 20 ms at 30 fps, the colour frame nearest in raw time is
/// the next capture's. A capture whose colour block is lost gives depth alone; a colour frame
/// that does not decode fails its capture (`Some(Err)`), and reading goes on.
pub struct K4aRecording {
    src: Src,
    header: RecordingHeader,
    info: K4aInfo,
    depth_track: u64,
    depth_bytes: DepthBytes,
    depth_size: (u32, u32),
    color: Option<ColorStream>,
    scale_ns: u64,
    /// Added to a block's time to line the two streams up as the SDK's playback does.
    depth_sync_ns: i64,
    color_sync_ns: i64,
    half_period_ns: i64,
    segment_end: u64,
    truncated: bool,
    cursor: Cursor,
    pending_depth: VecDeque<std::result::Result<Raw, anyhow::Error>>,
    pending_color: VecDeque<Raw>,
    /// The latest synchronised colour time read so far.
    color_frontier_ns: Option<i64>,
    ended: bool,
    failure: Option<anyhow::Error>,
    unpaired_color: usize,
    bad_color: usize,
    warnings: Vec<String>,
}

fn fourcc(private: &[u8]) -> Option<([u8; 4], i32, i32)> {
    if private.len() < 40 {
        return None;
    }
    let i32_at =
        |i: usize| i32::from_le_bytes([private[i], private[i + 1], private[i + 2], private[i + 3]]);
    let mut cc = [0u8; 4];
    cc.copy_from_slice(&private[16..20]);
    Some((cc, i32_at(4), i32_at(8)))
}

fn tag<'a>(tags: &'a [Tag], name: &str) -> Option<&'a Tag> {
    tags.iter().find(|t| t.name == name)
}

/// The track the SDK would pick: the one whose UID a `K4A_*_TRACK` tag names, else by name.
fn find_track<'a>(
    tracks: &'a [Track],
    tags: &[Tag],
    name: &str,
    tag_name: &str,
) -> Option<&'a Track> {
    tag(tags, tag_name)
        .and_then(|t| t.value.trim().parse::<u64>().ok())
        .and_then(|uid| tracks.iter().find(|t| t.uid == uid))
        .or_else(|| tracks.iter().find(|t| t.name == name))
}

fn signed_tag(tags: &[Tag], name: &str, path: &str) -> Result<Option<i64>> {
    tag(tags, name)
        .map(|t| {
            t.value
                .trim()
                .parse::<i64>()
                .map_err(|_| anyhow!("{path}: tag {name} = {:?} is not a number", t.value))
        })
        .transpose()
}

/// Opens a recording: header, tracks, calibration and clocks; frames are read by `next_frame`.
pub fn open(path: &Path) -> Result<K4aRecording> {
    let mut src = Src::open(path)?;
    let p = path.display().to_string();
    let layout = read_layout(&mut src)?;
    let mut warnings = Vec::new();
    let declared_end = layout.declared_end;
    let truncated = declared_end.is_some_and(|e| e > src.len);
    if truncated {
        warnings.push(format!(
            "{p}: truncated: the recording declares {} bytes, the file holds {}; frames past the \
             end are lost",
            declared_end.unwrap_or(0),
            src.len
        ));
    }
    let lost = |what: &str| {
        if layout.lost.is_empty() {
            format!("{p}: {what}")
        } else {
            format!(
                "{p}: {what} (the file is cut short: its {} lie past the end)",
                layout.lost.join(" and ")
            )
        }
    };
    let tracks = layout
        .tracks
        .as_deref()
        .ok_or_else(|| anyhow!(lost("no track list")))?;
    let scale_ns = layout.timestamp_scale.unwrap_or(1_000_000);
    let tags = &layout.tags;
    if tags.is_empty() {
        warnings.push(lost(
            "no K4A tags; depth mode taken from the image size, clock offset and depth delay as 0",
        ));
    }

    // Depth: the track, its mode and its encoding.
    let depth = find_track(tracks, tags, "DEPTH", "K4A_DEPTH_TRACK").ok_or_else(|| {
        let mode = tag(tags, "K4A_DEPTH_MODE").map(|t| t.value.as_str());
        if mode == Some("PASSIVE_IR") {
            anyhow!("{p}: a PASSIVE_IR recording has no DEPTH track: nothing to track")
        } else {
            anyhow!(
                "{p}: no DEPTH track (tracks: {}): not an Azure Kinect depth recording",
                tracks
                    .iter()
                    .map(|t| format!("{:?}", t.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    })?;
    if depth.encoded {
        bail!("{p}: the DEPTH track is compressed (ContentEncoding), which k4arecorder never does");
    }
    let (cc, bw, bh) = fourcc(&depth.private)
        .filter(|_| depth.codec == "V_MS/VFW/FOURCC")
        .ok_or_else(|| {
            anyhow!(
                "{p}: DEPTH track has codec {:?} without a BITMAPINFOHEADER; k4arecorder writes \
                 V_MS/VFW/FOURCC b16g",
                depth.codec
            )
        })?;
    let depth_bytes = match &cc {
        b"b16g" => DepthBytes::BigEndian,
        b"YUY2" => DepthBytes::LittleEndian,
        _ => bail!(
            "{p}: DEPTH track FourCC {:?}, expected b16g (16-bit big-endian)",
            String::from_utf8_lossy(&cc)
        ),
    };
    let (w, h) = (depth.width, depth.height);
    if (bw.unsigned_abs(), bh.unsigned_abs()) != (w, h) {
        bail!(
            "{p}: DEPTH track is {w}x{h} but its BITMAPINFOHEADER says {}x{}",
            bw,
            bh.unsigned_abs()
        );
    }
    let mode = match tag(tags, "K4A_DEPTH_MODE") {
        Some(t) => {
            let m = DepthMode::from_name(t.value.trim())
                .ok_or_else(|| anyhow!("{p}: unknown depth mode {:?}", t.value))?;
            if m.size() != (w, h) && !(m == DepthMode::PassiveIr && (w, h) == (1024, 1024)) {
                bail!(
                    "{p}: depth mode {} is {}x{}, the DEPTH track is {w}x{h}",
                    m.name(),
                    m.size().0,
                    m.size().1
                );
            }
            m
        }
        None => DepthMode::from_size(w, h).ok_or_else(|| {
            anyhow!("{p}: no K4A_DEPTH_MODE tag and {w}x{h} is no Azure Kinect depth mode")
        })?,
    };

    // Calibration.
    let attachments = layout.attachments.as_deref().unwrap_or(&[]);
    let calib_tag = tag(tags, "K4A_CALIBRATION_FILE");
    let calib = calib_tag
        .and_then(|t| {
            t.attachment_uids
                .iter()
                .find_map(|uid| attachments.iter().find(|a| a.uid == *uid))
                .or_else(|| attachments.iter().find(|a| a.name == t.value))
        })
        .or_else(|| attachments.iter().find(|a| a.name == "calibration.json"))
        .ok_or_else(|| {
            anyhow!(lost(
                "no calibration.json attachment (the device's calibration)"
            ))
        })?;
    let data = calib
        .data
        .with_context(|| format!("{p}: attachment {:?} has no data", calib.name))?;
    let json = src.body(&data, MAX_CALIBRATION, "calibration.json")?;
    let factory = parse_calibration(&json).with_context(|| format!("{p}: calibration.json"))?;

    let depth_k = factory.depth.depth_intrinsics(mode);
    let depth_fit = fit_opencv5(
        &factory.depth.lens,
        &depth_k,
        Some(depth_field_of_view(mode)),
    )
    .with_context(|| format!("{p}: calibration.json: depth camera"))?;
    let mut depth_cal = Calibration::new(depth_k);
    depth_cal.distortion = depth_fit.distortion;
    depth_cal.depth_unit_mm = 1.0;

    // Colour: its own camera, placed by the factory extrinsics.
    let mut color = None;
    let mut color_cal = None;
    let mut color_fit = None;
    if let Some(t) = find_track(tracks, tags, "COLOR", "K4A_COLOR_TRACK") {
        let format = match (t.codec.as_str(), fourcc(&t.private)) {
            ("V_MS/VFW/FOURCC", Some((cc, _, _))) => match &cc {
                b"MJPG" => Some(ColorFormat::Mjpg),
                b"NV12" => Some(ColorFormat::Nv12),
                b"YUY2" => Some(ColorFormat::Yuy2),
                b"BGRA" => Some(ColorFormat::Bgra),
                _ => None,
            },
            ("V_MJPEG", _) => Some(ColorFormat::Mjpg),
            _ => None,
        };
        match (format, &factory.color) {
            (None, _) => warnings.push(format!(
                "{p}: COLOR track codec {:?} is not one k4arecorder writes; colour not read",
                t.codec
            )),
            (_, None) => warnings.push(format!(
                "{p}: calibration.json has no colour camera (PV0); colour not read"
            )),
            (Some(_), _) if t.encoded => warnings.push(format!(
                "{p}: the COLOR track is compressed (ContentEncoding); colour not read"
            )),
            (Some(format), Some(cam)) => {
                let k = cam
                    .color_intrinsics(t.width, t.height)
                    .with_context(|| format!("{p}: COLOR track"))?;
                let fit = fit_opencv5(&cam.lens, &k, None)
                    .with_context(|| format!("{p}: calibration.json: colour camera"))?;
                let known = [
                    (1280, 720),
                    (1920, 1080),
                    (2560, 1440),
                    (2048, 1536),
                    (3840, 2160),
                    (4096, 3072),
                ];
                if !known.contains(&(t.width, t.height)) {
                    warnings.push(format!(
                        "{p}: colour {}x{} is no Azure Kinect mode; its calibration follows the \
                         SDK's scale-and-crop rule",
                        t.width, t.height
                    ));
                }
                let depth_from_ref = factory.depth.camera_from_reference;
                let ref_from_depth = depth_from_ref
                    .try_inverse()
                    .with_context(|| format!("{p}: depth Rt is singular"))?;
                let mut c = Calibration::new(k);
                c.distortion = fit.distortion;
                c.camera_from_world = Some(cam.camera_from_reference * ref_from_depth);
                c.depth_unit_mm = 1.0;
                color_cal = Some(c);
                color_fit = Some(fit);
                color = Some(ColorStream {
                    number: t.number,
                    format,
                    width: t.width,
                    height: t.height,
                });
            }
        }
    }

    // Clocks.
    let start_offset_ns = signed_tag(tags, "K4A_START_OFFSET_NS", &p)?.unwrap_or(0);
    let depth_delay_ns = signed_tag(tags, "K4A_DEPTH_DELAY_NS", &p)?.unwrap_or(0);
    if depth_delay_ns.unsigned_abs() > 1_000_000_000 {
        bail!("{p}: K4A_DEPTH_DELAY_NS = {depth_delay_ns}: more than a second is impossible");
    }
    let frame_period_ns = depth
        .default_duration_ns
        .filter(|&d| (1_000_000..=1_000_000_000).contains(&d))
        .map(|d| d as i64)
        .unwrap_or_else(|| {
            warnings.push(format!(
                "{p}: the DEPTH track gives no frame period; pairing colour within 1/60 s"
            ));
            33_333_333
        });
    // As the SDK's playback: colour is shifted by a positive delay, depth by a negative one,
    // and blocks within half a frame period of each other form one capture.
    let (depth_sync_ns, color_sync_ns) = if depth_delay_ns >= 0 {
        (0, depth_delay_ns)
    } else {
        (-depth_delay_ns, 0)
    };

    let serial = factory
        .serial
        .as_deref()
        .map(|s| format!(", serial {s}"))
        .unwrap_or_default();
    let device = factory.device.clone().unwrap_or_else(|| "device".into());
    let (fov_h, fov_v) = depth_field_of_view(mode);
    let mut fits = format!(
        "depth worst {:.3} px (RMS {:.3} px; {:.3} px within its lit {fov_h}x{fov_v} degree \
         field of view)",
        depth_fit.max_residual_px, depth_fit.rms_residual_px, depth_fit.max_residual_in_view_px
    );
    if let Some(f) = &color_fit {
        fits += &format!(
            "; colour worst {:.3} px (RMS {:.3} px) over its image",
            f.max_residual_px, f.rms_residual_px
        );
    }
    let color_text = color
        .as_ref()
        .map(|c| format!(", colour {} {}x{}", c.format.name(), c.width, c.height))
        .unwrap_or_default();
    let header = RecordingHeader {
        depth: depth_cal,
        color: color_cal,
        frames_hint: None,
        source: format!(
            "Azure Kinect / Orbbec K4A .mkv: depth {} {w}x{h}{color_text}",
            mode.name()
        ),
        calibration_source: format!(
            "calibration.json in the recording ({device}{serial} factory calibration); its \
             rational lens model fitted to OpenCV's k1 k2 p1 p2 k3 over each image: {fits}"
        ),
    };
    let info = K4aInfo {
        depth_mode: mode,
        color_format: color.as_ref().map(|c| c.format),
        start_offset_ns,
        depth_delay_ns,
        frame_period_ns,
        depth_fit,
        color_fit,
        calibration: factory,
    };
    let first = layout.first_cluster.unwrap_or(src.len);
    let segment_end = declared_end.unwrap_or(src.len).min(src.len);
    Ok(K4aRecording {
        depth_track: depth.number,
        depth_bytes,
        depth_size: (w, h),
        color,
        scale_ns,
        depth_sync_ns,
        color_sync_ns,
        half_period_ns: frame_period_ns / 2,
        segment_end,
        truncated,
        cursor: Cursor {
            pos: first,
            cluster: None,
        },
        pending_depth: VecDeque::new(),
        pending_color: VecDeque::new(),
        color_frontier_ns: None,
        ended: false,
        failure: None,
        unpaired_color: 0,
        bad_color: 0,
        warnings,
        header,
        info,
        src,
    })
}

fn is_top_level(id: u32) -> bool {
    matches!(
        id,
        ID_CLUSTER
            | ID_CUES
            | ID_TAGS
            | ID_ATTACHMENTS
            | ID_TRACKS
            | ID_INFO
            | ID_SEEK_HEAD
            | ID_CHAPTERS
    )
}

impl K4aRecording {
    /// The device, modes, clocks and lens fits.
    pub fn info(&self) -> &K4aInfo {
        &self.info
    }

    fn path(&self) -> String {
        self.src.path.display().to_string()
    }

    /// The next block of the depth or colour track; `Err` when the file cannot be read on.
    fn next_block(&mut self) -> Result<Next> {
        loop {
            let at = self.cursor.pos;
            if let Some((_, Some(end))) = self.cursor.cluster
                && at >= end
            {
                self.cursor.cluster = None;
            }
            if at >= self.segment_end {
                return self.end_of_data();
            }
            let Some(e) = self.src.element(at)? else {
                return self.end_of_data();
            };
            if matches!(self.cursor.cluster, Some((_, None))) && is_top_level(e.id) {
                self.cursor.cluster = None;
            }
            if e.id == ID_CLUSTER {
                self.cursor.cluster = Some((None, e.end()));
                self.cursor.pos = e.data;
                continue;
            }
            let end = e.end().ok_or_else(|| {
                anyhow!(
                    "{}: element {:#x} of unknown size at byte {}",
                    self.path(),
                    e.id,
                    e.start
                )
            })?;
            self.cursor.pos = end;
            let Some((cluster_ts, _)) = self.cursor.cluster else {
                continue;
            };
            match e.id {
                ID_CLUSTER_TIMESTAMP => {
                    let v = uint(&self.src.body(&e, 8, "cluster timestamp")?)?;
                    self.cursor.cluster = self.cursor.cluster.map(|(_, end)| (Some(v), end));
                }
                ID_SIMPLE_BLOCK => {
                    if let Some(next) = self.block(&e, cluster_ts)? {
                        return Ok(next);
                    }
                }
                ID_BLOCK_GROUP => {
                    let mut p = e.data;
                    while p < end {
                        let Some(c) = self.src.element(p)? else { break };
                        let c_end = c.end().ok_or_else(|| {
                            anyhow!("{}: block of unknown size at byte {}", self.path(), c.start)
                        })?;
                        if c.id == ID_BLOCK
                            && let Some(next) = self.block(&c, cluster_ts)?
                        {
                            return Ok(next);
                        }
                        p = c_end;
                    }
                }
                _ => {}
            }
        }
    }

    fn end_of_data(&mut self) -> Result<Next> {
        if self.truncated {
            bail!(
                "{}: truncated: the file ends at byte {} inside the recording's frames",
                self.path(),
                self.src.len
            );
        }
        Ok(Next::End)
    }

    /// Takes a (Simple)Block apart if it belongs to the depth or colour track.
    fn block(&mut self, e: &Element, cluster_ts: Option<u64>) -> Result<Option<Next>> {
        let size = e.size.unwrap_or(0);
        if e.data.saturating_add(size) > self.src.len {
            bail!(
                "{}: truncated: the block at byte {} needs {size} bytes, the file ends at {}",
                self.path(),
                e.start,
                self.src.len
            );
        }
        let mut head = [0u8; 12];
        let n = size.min(12) as usize;
        self.src.read_at(e.data, &mut head[..n])?;
        let Ok((track, tl)) = vint(&head[..n], false, 8) else {
            return Ok(None);
        };
        let wanted =
            track == self.depth_track || self.color.as_ref().is_some_and(|c| c.number == track);
        if !wanted {
            return Ok(None);
        }
        let bad = |error: anyhow::Error| Ok(Some(Next::Bad { track, error }));
        if n < tl + 3 {
            return bad(anyhow!(
                "{}: block at byte {} is too short",
                self.path(),
                e.start
            ));
        }
        let rel = i16::from_be_bytes([head[tl], head[tl + 1]]) as i64;
        let flags = head[tl + 2];
        if flags & 0x06 != 0 {
            return bad(anyhow!(
                "{}: laced block at byte {}: k4a video blocks hold one frame each",
                self.path(),
                e.start
            ));
        }
        let Some(cluster_ts) = cluster_ts else {
            return bad(anyhow!(
                "{}: block at byte {} comes before its cluster's timestamp",
                self.path(),
                e.start
            ));
        };
        let ticks = cluster_ts as i128 + rel as i128;
        let Some(time_ns) = i64::try_from(ticks * self.scale_ns as i128).ok() else {
            return bad(anyhow!(
                "{}: block at byte {} has an impossible time",
                self.path(),
                e.start
            ));
        };
        let len = size - (tl as u64 + 3);
        if len > MAX_BLOCK {
            return bad(anyhow!(
                "{}: block at byte {} claims {len} bytes, more than any k4a frame",
                self.path(),
                e.start
            ));
        }
        let mut data = vec![0u8; len as usize];
        self.src.read_at(e.data + tl as u64 + 3, &mut data)?;
        Ok(Some(Next::Block {
            track,
            raw: Raw {
                time_ns,
                data,
                at: e.start,
            },
        }))
    }

    /// Reads one more block into the queues; false at the end (or after a failure).
    fn pump(&mut self) -> bool {
        if self.ended || self.failure.is_some() {
            return false;
        }
        match self.next_block() {
            Ok(Next::Block { track, raw }) => {
                if track == self.depth_track {
                    self.pending_depth.push_back(Ok(raw));
                } else {
                    let t = raw.time_ns + self.color_sync_ns;
                    self.color_frontier_ns = Some(self.color_frontier_ns.map_or(t, |f| f.max(t)));
                    self.pending_color.push_back(raw);
                }
            }
            Ok(Next::Bad { track, error }) => {
                if track == self.depth_track {
                    self.pending_depth.push_back(Err(error));
                } else {
                    self.bad_color += 1;
                    self.warnings
                        .push(format!("{error:#}: colour frame dropped"));
                }
            }
            Ok(Next::End) => self.ended = true,
            Err(e) => self.failure = Some(e),
        }
        true
    }

    /// Whether every colour block that could pair with a depth block at `sync_ns` has been read.
    fn color_settled(&self, sync_ns: i64) -> bool {
        self.color.is_none()
            || self.ended
            || self.failure.is_some()
            || self.pending_depth.len() > MAX_PENDING_DEPTH
            || self
                .color_frontier_ns
                .is_some_and(|f| f >= sync_ns + self.half_period_ns)
    }

    /// The colour block of the same capture as a depth block at `sync_ns`: the nearest within
    /// half a frame period; older colour blocks can pair with no later depth block and go.
    fn take_color(&mut self, sync_ns: i64) -> Option<Raw> {
        let half = self.half_period_ns;
        let sync = |r: &Raw, s: i64| r.time_ns + s;
        let cs = self.color_sync_ns;
        while self
            .pending_color
            .front()
            .is_some_and(|c| sync(c, cs) <= sync_ns - half)
        {
            self.pending_color.pop_front();
            self.unpaired_color += 1;
        }
        let best = self
            .pending_color
            .iter()
            .enumerate()
            .filter(|(_, c)| (sync(c, cs) - sync_ns).abs() < half)
            .min_by_key(|(_, c)| (sync(c, cs) - sync_ns).abs())
            .map(|(i, _)| i)?;
        for _ in 0..best {
            self.pending_color.pop_front();
            self.unpaired_color += 1;
        }
        self.pending_color.pop_front()
    }

    fn device_time_s(&self, time_ns: i64) -> f64 {
        (time_ns as i128 + self.info.start_offset_ns as i128) as f64 * 1e-9
    }

    fn decode_depth(&self, raw: &Raw) -> Result<DepthFrame> {
        let (w, h) = self.depth_size;
        let n = w as usize * h as usize;
        if raw.data.len() != 2 * n {
            bail!(
                "{}: depth frame at byte {} holds {} bytes, a {w}x{h} frame needs {}",
                self.path(),
                raw.at,
                raw.data.len(),
                2 * n
            );
        }
        let mm = raw
            .data
            .chunks_exact(2)
            .map(|b| match self.depth_bytes {
                DepthBytes::BigEndian => u16::from_be_bytes([b[0], b[1]]) as f32,
                DepthBytes::LittleEndian => u16::from_le_bytes([b[0], b[1]]) as f32,
            })
            .collect();
        DepthFrame::new(w, h, mm)
    }

    fn decode_color(&self, raw: &Raw) -> Result<RgbImage> {
        let c = self.color.as_ref().context("no colour track")?;
        decode_color(c.format, c.width, c.height, &raw.data).with_context(|| {
            format!(
                "{}: colour frame at byte {} (time {:.6} s)",
                self.path(),
                raw.at,
                self.device_time_s(raw.time_ns)
            )
        })
    }
}

/// 8-bit RGB from one colour block.
fn decode_color(format: ColorFormat, w: u32, h: u32, data: &[u8]) -> Result<RgbImage> {
    let (wu, hu) = (w as usize, h as usize);
    let need = |n: usize| {
        if data.len() < n {
            bail!("{} bytes, a {w}x{h} {format:?} frame needs {n}", data.len());
        }
        Ok(())
    };
    let img = match format {
        ColorFormat::Mjpg => {
            let img = image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
                .context("corrupt or truncated JPEG")?
                .to_rgb8();
            if img.dimensions() != (w, h) {
                bail!(
                    "JPEG of {}x{} in a {w}x{h} track",
                    img.width(),
                    img.height()
                );
            }
            img
        }
        ColorFormat::Bgra => {
            need(wu * hu * 4)?;
            let rgb = data[..wu * hu * 4]
                .chunks_exact(4)
                .flat_map(|p| [p[2], p[1], p[0]])
                .collect();
            RgbImage::from_raw(w, h, rgb).context("BGRA frame size")?
        }
        ColorFormat::Nv12 => {
            let (cw, ch) = (wu.div_ceil(2), hu.div_ceil(2));
            need(wu * hu + 2 * cw * ch)?;
            let (luma, chroma) = data.split_at(wu * hu);
            let mut rgb = Vec::with_capacity(wu * hu * 3);
            for y in 0..hu {
                for x in 0..wu {
                    let c = 2 * ((y / 2) * cw + x / 2);
                    rgb.extend(yuv_to_rgb(luma[y * wu + x], chroma[c], chroma[c + 1]));
                }
            }
            RgbImage::from_raw(w, h, rgb).context("NV12 frame size")?
        }
        ColorFormat::Yuy2 => {
            let stride = 2 * wu.div_ceil(2) * 2;
            need(stride * hu)?;
            let mut rgb = Vec::with_capacity(wu * hu * 3);
            for y in 0..hu {
                let row = &data[y * stride..(y + 1) * stride];
                for x in 0..wu {
                    let q = &row[(x / 2) * 4..(x / 2) * 4 + 4];
                    rgb.extend(yuv_to_rgb(q[(x % 2) * 2], q[1], q[3]));
                }
            }
            RgbImage::from_raw(w, h, rgb).context("YUY2 frame size")?
        }
    };
    Ok(img)
}

/// BT.601 limited range, as libyuv (which the SDK converts with) reads NV12 and YUY2.
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let (y, u, v) = (
        (y as f32 - 16.0) * 1.164,
        u as f32 - 128.0,
        v as f32 - 128.0,
    );
    let c = |x: f32| x.round().clamp(0.0, 255.0) as u8;
    [
        c(y + 1.596 * v),
        c(y - 0.391 * u - 0.813 * v),
        c(y + 2.018 * u),
    ]
}

impl Recording for K4aRecording {
    fn header(&self) -> &RecordingHeader {
        &self.header
    }

    fn next_frame(&mut self) -> Option<Result<RecordedFrame>> {
        loop {
            match self.pending_depth.front() {
                Some(Err(_)) => {
                    let e = self.pending_depth.pop_front()?.err()?;
                    return Some(Err(e));
                }
                Some(Ok(d)) => {
                    let sync = d.time_ns + self.depth_sync_ns;
                    if self.color_settled(sync) {
                        let d = self.pending_depth.pop_front()?.ok()?;
                        let color = self.take_color(sync);
                        return Some(self.frame(d, color));
                    }
                }
                None => {
                    if self.ended {
                        return None;
                    }
                    if let Some(e) = self.failure.take() {
                        self.ended = true;
                        return Some(Err(e));
                    }
                }
            }
            if !self.pump() && self.pending_depth.is_empty() && self.failure.is_none() {
                return None;
            }
        }
    }

    fn warnings(&self) -> Vec<String> {
        let mut w = self.warnings.clone();
        if self.unpaired_color > 0 {
            w.push(format!(
                "{}: {} colour frames have no depth frame of their capture",
                self.path(),
                self.unpaired_color
            ));
        }
        if self.bad_color > 0 {
            w.push(format!(
                "{}: {} colour blocks could not be read",
                self.path(),
                self.bad_color
            ));
        }
        w
    }
}

impl K4aRecording {
    fn frame(&self, d: Raw, color: Option<Raw>) -> Result<RecordedFrame> {
        let depth = self.decode_depth(&d)?;
        let (color, color_time_s) = match color {
            Some(c) => (
                Some(self.decode_color(&c)?),
                Some(self.device_time_s(c.time_ns)),
            ),
            None => (None, None),
        };
        Ok(RecordedFrame {
            depth,
            color,
            depth_time_s: self.device_time_s(d.time_ns),
            color_time_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/k4a_nfov_binned_720p.mkv")
    }

    fn read_all(rec: &mut K4aRecording) -> Vec<Result<RecordedFrame>> {
        let mut out = Vec::new();
        while let Some(f) = rec.next_frame() {
            out.push(f);
            assert!(out.len() < 100, "the reader does not end");
        }
        out
    }

    /// A copy of the fixture with every `from` replaced by `to` (same length, so the Matroska
    /// structure stays valid).
    fn patched(dir: &Path, from: &[u8], to: &[u8]) -> PathBuf {
        assert_eq!(from.len(), to.len());
        let mut bytes = std::fs::read(fixture()).unwrap();
        let mut hits = 0;
        let mut i = 0;
        while i + from.len() <= bytes.len() {
            if &bytes[i..i + from.len()] == from {
                bytes[i..i + from.len()].copy_from_slice(to);
                hits += 1;
                i += from.len();
            } else {
                i += 1;
            }
        }
        assert!(
            hits > 0,
            "{:?} not in the fixture",
            String::from_utf8_lossy(from)
        );
        let out = dir.join("patched.mkv");
        std::fs::write(&out, bytes).unwrap();
        out
    }

    #[test]
    fn depth_intrinsics_follow_the_sdks_mode_table() {
        let rec = open(&fixture()).unwrap();
        let k = rec.header().depth.intrinsics;
        // calibration.json: cx cy fx fy = 0.50856 0.51202 0.49281 0.49296 of the 1024 sensor;
        // NFOV binned is the sensor binned to 512x512 and cropped by (96, 90), then the origin
        // moves half a pixel to the top-left pixel's centre.
        assert_eq!((k.width, k.height), (320, 288));
        for (got, want) in [
            (k.fx, 0.49281 * 512.0),
            (k.fy, 0.49296 * 512.0),
            (k.cx, 0.50856 * 512.0 - 96.0 - 0.5),
            (k.cy, 0.51202 * 512.0 - 90.0 - 0.5),
        ] {
            assert!((got - want).abs() < 0.01, "{got} vs {want}");
        }
        assert!((k.fx - 252.31872).abs() < 0.01 && (k.cx - 163.88272).abs() < 0.01);
        assert!((k.cy - 171.65424).abs() < 0.01 && (k.fy - 252.39552).abs() < 0.01);
        assert_eq!(rec.header().depth.depth_unit_mm, 1.0);
        assert_eq!(rec.header().depth.camera_from_world, None);
        assert_eq!(rec.info().depth_mode, DepthMode::NfovBinned);
    }

    #[test]
    fn colour_is_its_own_camera_32_mm_beside_depth() {
        let rec = open(&fixture()).unwrap();
        let c = rec.header().color.as_ref().expect("colour calibration");
        let k = c.intrinsics;
        // 720p: the 4096x3072 sensor scaled to 1280x960, 120 rows cropped top and bottom.
        assert_eq!((k.width, k.height), (1280, 720));
        assert!((k.fx - 0.47811 * 1280.0).abs() < 0.01, "{}", k.fx);
        assert!((k.fy - 0.63748 * 960.0).abs() < 0.01, "{}", k.fy);
        assert!((k.cx - 639.1416).abs() < 0.01, "{}", k.cx);
        assert!((k.cy - 364.8088).abs() < 0.01, "{}", k.cy);
        let m = c.camera_from_world.expect("extrinsic");
        // The depth camera is the reference (identity Rt), so depth -> colour is PV0's Rt in mm.
        let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        assert!(
            (t - Vector3::new(-32.0115, -2.1347, 3.9162)).norm() < 1e-9,
            "{t}"
        );
        assert!((t.norm() - 32.3207).abs() < 1e-3, "baseline {}", t.norm());
        // The tilt: 5.5 degrees about x.
        let r = m.fixed_view::<3, 3>(0, 0).into_owned();
        let angle = ((r.trace() - 1.0) / 2.0).acos().to_degrees();
        assert!((angle - 5.5).abs() < 0.01, "{angle}");
        assert_eq!(rec.info().color_format, Some(ColorFormat::Mjpg));
    }

    #[test]
    fn frames_pair_by_capture_across_the_depth_delay() {
        let mut rec = open(&fixture()).unwrap();
        assert_eq!(rec.info().start_offset_ns, 411_277_000);
        assert_eq!(rec.info().depth_delay_ns, 20_000_000);
        assert_eq!(rec.info().frame_period_ns, 33_333_000);
        let frames: Vec<RecordedFrame> =
            read_all(&mut rec).into_iter().map(|f| f.unwrap()).collect();
        assert_eq!(frames.len(), 4);
        // Device time = block time + K4A_START_OFFSET_NS; depth blocks at 20, 53.333, 86.667,
        // 120 ms, colour at 0, 33.333, 100 ms (the third capture's colour frame is missing).
        let depth_t = [0.431277, 0.464610, 0.497944, 0.531277];
        let color_t = [Some(0.411277), Some(0.444610), None, Some(0.511277)];
        for (i, f) in frames.iter().enumerate() {
            assert!(
                (f.depth_time_s - depth_t[i]).abs() < 1e-9,
                "{i}: {}",
                f.depth_time_s
            );
            match (f.color_time_s, color_t[i]) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{i}: {a}"),
                (a, b) => assert_eq!(a, b, "frame {i}"),
            }
            assert_eq!(f.color.is_some(), color_t[i].is_some());
        }
        // Without the delay, depth frame 2 (86.667 ms) would take colour 3 (100 ms, 13 ms off).
        assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
    }

    #[test]
    fn depth_is_big_endian_millimetres() {
        let mut rec = open(&fixture()).unwrap();
        for i in 0..4u32 {
            let d = rec.next_frame().unwrap().unwrap().depth;
            assert_eq!((d.width, d.height), (320, 288));
            // Plane at 1500 mm, box at 1000 mm over x 120+8i..200+8i, y 100..180, no reading
            // in columns 0..9 (the IR track's values, 400 and up, never appear).
            assert_eq!(d.at(5, 5), 0.0);
            assert_eq!(d.at(9, 200), 0.0);
            assert_eq!(d.at(10, 200), 1500.0);
            assert_eq!(d.at(300, 20), 1500.0);
            assert_eq!(d.at(120 + 8 * i, 100), 1000.0);
            assert_eq!(d.at(199 + 8 * i, 179), 1000.0);
            assert_eq!(d.at(200 + 8 * i, 140), 1500.0);
            assert_eq!(d.at(119 + 8 * i, 140), 1500.0);
            assert_eq!(d.at(150, 180), 1500.0);
            assert_eq!(d.valid_count(), 310 * 288);
        }
    }

    #[test]
    fn colour_patches_come_through_within_jpeg_error() {
        let mut rec = open(&fixture()).unwrap();
        let frames: Vec<_> = read_all(&mut rec).into_iter().map(|f| f.unwrap()).collect();
        let mean = |img: &RgbImage, x0: u32, y0: u32| {
            let mut s = [0f64; 3];
            for y in y0 + 16..y0 + 112 {
                for x in x0 + 16..x0 + 144 {
                    for (acc, v) in s.iter_mut().zip(img.get_pixel(x, y).0) {
                        *acc += v as f64 / (96.0 * 128.0);
                    }
                }
            }
            s
        };
        let close =
            |got: [f64; 3], want: [f64; 3]| got.iter().zip(want).all(|(g, w)| (g - w).abs() < 6.0);
        // The red patch's left edge is 208 + 288 k for capture k: depth frame 3 got capture 3's
        // colour frame, not capture 1's.
        for (i, k) in [(0usize, 0u32), (1, 1), (3, 3)] {
            let img = frames[i].color.as_ref().unwrap();
            assert_eq!(img.dimensions(), (1280, 720));
            let red = mean(img, 208 + 288 * k, 304);
            assert!(close(red, [200.0, 30.0, 40.0]), "frame {i} red {red:?}");
            let blue = mean(img, 48, 48);
            assert!(close(blue, [30.0, 60.0, 200.0]), "frame {i} blue {blue:?}");
            let grey = mean(img, 600, 520);
            assert!(close(grey, [90.0, 90.0, 90.0]), "frame {i} grey {grey:?}");
        }
    }

    #[test]
    fn the_five_coefficient_fit_is_bounded_and_honest() {
        let rec = open(&fixture()).unwrap();
        let info = rec.info();
        let (depth, color) = (info.depth_fit, info.color_fit.unwrap());
        // Within the lit field a quarter of a depth pixel, well under the sensor's noise; the
        // unlit corners and the colour lens (k4..k6 far from 0) bend more than five terms follow.
        assert!(depth.max_residual_in_view_px < 0.25, "{depth:?}");
        assert!(
            depth.max_residual_px < 3.5 && depth.rms_residual_px < 0.2,
            "{depth:?}"
        );
        assert!(
            color.max_residual_px < 2.5 && color.rms_residual_px < 0.75,
            "{color:?}"
        );
        assert!(
            depth.samples > 2000 && color.samples > 2000,
            "{depth:?} {color:?}"
        );
        assert!(
            rec.header()
                .calibration_source
                .contains(&format!("depth worst {:.3} px", depth.max_residual_px))
        );
        // The reported numbers hold off the fit's own grid too: pixels between its samples.
        let k = rec.header().depth.intrinsics;
        let lens = info.calibration.depth.lens;
        let [k1, k2, p1, p2, k3] = depth.distortion;
        let (mut worst, mut worst_in_view, mut in_view) = (0.0f64, 0.0f64, 0);
        for v in (3..k.height).step_by(7) {
            for u in (2..k.width).step_by(7) {
                let (xd, yd) = ((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
                let (x, y) = lens.unproject(xd, yd).unwrap();
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let xc = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yc = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                let e = (k.fx * xc + k.cx - u as f64).hypot(k.fy * yc + k.cy - v as f64);
                worst = worst.max(e);
                let (ax, ay) = (x.atan().to_degrees() / 37.5, y.atan().to_degrees() / 32.5);
                if ax * ax + ay * ay <= 1.0 {
                    worst_in_view = worst_in_view.max(e);
                    in_view += 1;
                }
            }
        }
        assert!(in_view > 500);
        assert!(
            worst <= depth.max_residual_px * 1.2 + 1e-3,
            "{worst} vs {depth:?}"
        );
        assert!(
            worst_in_view <= depth.max_residual_in_view_px * 1.2 + 1e-3,
            "{worst_in_view} vs {depth:?}"
        );
    }

    #[test]
    fn a_model_opencv_can_hold_is_fitted_exactly() {
        let lens = AzureLens {
            model: LensModel::BrownConrady,
            k: [0.1, -0.25, 0.05, 0.0, 0.0, 0.0],
            codx: 0.0,
            cody: 0.0,
            p1: 3e-4,
            p2: -2e-4,
            metric_radius: 1.7,
        };
        let k = Intrinsics {
            width: 640,
            height: 576,
            fx: 504.0,
            fy: 504.1,
            cx: 320.7,
            cy: 331.2,
        };
        let fit = fit_opencv5(&lens, &k, None).unwrap();
        let want = [0.1, -0.25, 3e-4, -2e-4, 0.05];
        for (g, w) in fit.distortion.iter().zip(want) {
            assert!((g - w).abs() < 1e-8, "{:?}", fit.distortion);
        }
        assert!(fit.max_residual_px < 1e-6, "{fit:?}");
    }

    #[test]
    fn the_sdks_colour_table_is_the_scale_and_crop_rule() {
        let rec = open(&fixture()).unwrap();
        let cam = rec.info().calibration.color.clone().unwrap();
        // (width, height, binned height, crop rows) from the SDK's
        // transformation_get_mode_specific_color_camera_calibration.
        for (w, h, bh, crop) in [
            (1280u32, 720u32, 960.0, 120.0),
            (1920, 1080, 1440.0, 180.0),
            (2560, 1440, 1920.0, 240.0),
            (2048, 1536, 1536.0, 0.0),
            (3840, 2160, 2880.0, 360.0),
            (4096, 3072, 3072.0, 0.0),
        ] {
            let k = cam.color_intrinsics(w, h).unwrap();
            assert!((k.fx - cam.fx * w as f64).abs() < 1e-9);
            assert!((k.fy - cam.fy * bh).abs() < 1e-9);
            assert!((k.cx - (cam.cx * w as f64 - 0.5)).abs() < 1e-9);
            assert!((k.cy - (cam.cy * bh - crop - 0.5)).abs() < 1e-9);
        }
        // A legacy 16:9 calibration (4096x2304) is extended to 4:3 by 384 rows, then cropped.
        let legacy = FactoryCamera {
            cy: (cam.cy * 3072.0 - 384.0) / 2304.0,
            fy: cam.fy * 3072.0 / 2304.0,
            sensor_height: 2304,
            ..cam.clone()
        };
        let (a, b) = (
            legacy.color_intrinsics(1280, 720).unwrap(),
            cam.color_intrinsics(1280, 720).unwrap(),
        );
        assert!((a.cy - b.cy).abs() < 1e-9 && (a.fy - b.fy).abs() < 1e-9);
    }

    #[test]
    fn other_depth_modes_crop_the_sensor_as_the_sdk() {
        let rec = open(&fixture()).unwrap();
        let cam = &rec.info().calibration.depth;
        let k = cam.depth_intrinsics(DepthMode::NfovUnbinned);
        assert_eq!((k.width, k.height), (640, 576));
        assert!((k.cx - (0.50856 * 1024.0 - 192.5)).abs() < 1e-9);
        assert!((k.cy - (0.51202 * 1024.0 - 180.5)).abs() < 1e-9);
        let k = cam.depth_intrinsics(DepthMode::WfovBinned);
        assert_eq!((k.width, k.height), (512, 512));
        assert!(
            (k.fx - 0.49281 * 512.0).abs() < 1e-9 && (k.cx - (0.50856 * 512.0 - 0.5)).abs() < 1e-9
        );
    }

    #[test]
    fn a_file_without_depth_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = patched(dir.path(), b"DEPTH", b"DEPTX");
        let e = format!("{:#}", open(&path).err().expect("refused"));
        assert!(
            e.contains(&path.display().to_string()) && e.contains("no DEPTH track"),
            "{e}"
        );
    }

    #[test]
    fn a_file_without_calibration_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = patched(dir.path(), b"calibration.json", b"calibration.jsoX");
        // The tag's attachment UID would still find it: unname the tag too.
        let path2 = dir.path().join("p2.mkv");
        let mut b = std::fs::read(&path).unwrap();
        let pos = b
            .windows(20)
            .position(|w| w == b"K4A_CALIBRATION_FILE")
            .unwrap();
        b[pos + 19] = b'X';
        std::fs::write(&path2, b).unwrap();
        let e = format!("{:#}", open(&path2).err().expect("refused"));
        assert!(
            e.contains(&path2.display().to_string()) && e.contains("calibration.json"),
            "{e}"
        );
    }

    #[test]
    fn impossible_calibration_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        // fx of the depth camera made negative (same length).
        let path = patched(dir.path(), b"0.49281", b"-0.4928");
        let e = format!("{:#}", open(&path).err().expect("refused"));
        assert!(
            e.contains(&path.display().to_string()) && e.contains("focal length"),
            "{e}"
        );

        let json = br#"{"CalibrationInformation":{"Cameras":[{"Location":"CALIBRATION_CameraLocationD0",
            "Intrinsics":{"ModelType":"CALIBRATION_LensDistortionModelBrownConrady","ModelParameterCount":14,
            "ModelParameters":[0.5,0.5,0.49,0.49,0.5,0,0,0.9,0,0,0,0,0,0]},
            "Rt":{"Rotation":[1,0,0,0,2,0,0,0,1],"Translation":[0,0,0]},
            "SensorWidth":1024,"SensorHeight":1024,"MetricRadius":1.74}]}}"#;
        let e = format!("{:#}", parse_calibration(json).err().unwrap());
        assert!(e.contains("not a rotation"), "{e}");
        let e = format!("{:#}", parse_calibration(b"{}").err().unwrap());
        assert!(e.contains("calibration.json"), "{e}");
    }

    #[test]
    fn truncated_files_end_in_an_error_naming_the_file_and_never_panic() {
        let dir = tempfile::tempdir().unwrap();
        let bytes = std::fs::read(fixture()).unwrap();
        let path = dir.path().join("cut.mkv");
        let name = path.display().to_string();
        // Cut inside the header (the calibration attachment): refused at open.
        std::fs::write(&path, &bytes[..2000]).unwrap();
        let e = format!("{:#}", open(&path).err().expect("refused"));
        assert!(e.contains(&name) && e.contains("truncated"), "{e}");
        // Cut inside the second capture's depth frame: the first frame, then the error.
        std::fs::write(&path, &bytes[..bytes.len() / 3]).unwrap();
        let mut rec = open(&path).unwrap();
        assert!(rec.warnings().iter().any(|w| w.contains("truncated")));
        let frames = read_all(&mut rec);
        assert!(frames[0].is_ok());
        let last = frames.last().unwrap().as_ref().expect_err("an error");
        assert!(format!("{last:#}").contains(&name), "{last:#}");
        // Anywhere else: an error at open or at the end, never a panic or a silent end.
        for cut in (1..60).map(|i| bytes.len() * i / 61) {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            match open(&path) {
                Err(e) => assert!(format!("{e:#}").contains(&name)),
                Ok(mut rec) => {
                    let frames = read_all(&mut rec);
                    let e = frames.iter().find_map(|f| f.as_ref().err());
                    assert!(
                        e.is_some_and(|e| format!("{e:#}").contains(&name)),
                        "cut {cut}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_bad_frame_is_an_error_and_reading_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        // Break the first JPEG's start of image: that capture fails, the others read.
        let mut bytes = std::fs::read(fixture()).unwrap();
        let soi = bytes
            .windows(3)
            .position(|w| w == [0xFF, 0xD8, 0xFF])
            .unwrap();
        bytes[soi + 1] = 0x00;
        let path = dir.path().join("bad.mkv");
        std::fs::write(&path, &bytes).unwrap();
        let mut rec = open(&path).unwrap();
        let frames = read_all(&mut rec);
        assert_eq!(frames.len(), 4);
        let e = frames[0].as_ref().expect_err("bad JPEG");
        assert!(
            format!("{e:#}").contains(&path.display().to_string()),
            "{e:#}"
        );
        assert!(frames[1..].iter().all(|f| f.is_ok()));
    }

    #[test]
    fn colour_conversions_match_libyuv_on_known_values() {
        // BT.601 limited: Y 235 is white, Y 16 black; U/V 128 grey.
        assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
        assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
        let red = yuv_to_rgb(81, 90, 240);
        assert!(red[0] > 250 && red[1] < 5 && red[2] < 5, "{red:?}");
        let img = decode_color(ColorFormat::Bgra, 1, 1, &[10, 20, 30, 255]).unwrap();
        assert_eq!(img.get_pixel(0, 0).0, [30, 20, 10]);
        let img = decode_color(ColorFormat::Yuy2, 2, 1, &[235, 128, 16, 128]).unwrap();
        assert_eq!(
            (img.get_pixel(0, 0).0, img.get_pixel(1, 0).0),
            ([255; 3], [0; 3])
        );
        let img = decode_color(ColorFormat::Nv12, 2, 2, &[16, 235, 235, 16, 128, 128]).unwrap();
        assert_eq!(img.get_pixel(1, 0).0, [255; 3]);
        assert!(decode_color(ColorFormat::Nv12, 2, 2, &[0; 5]).is_err());
    }
}
