//! The Azure Kinect's modes and its factory calibration (`calibration.json`): the SDK's
//! Brown-Conrady lens, and the least-squares fit of OpenCV's five coefficients to it.

use crate::geom::Intrinsics;
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector3};
use serde::Deserialize;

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
    pub(super) const ALL: [DepthMode; 5] = [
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
    pub(super) fn geometry(self) -> ((f64, f64), (f64, f64), (u32, u32)) {
        match self {
            DepthMode::NfovBinned => ((512.0, 512.0), (96.0, 90.0), (320, 288)),
            DepthMode::NfovUnbinned => ((1024.0, 1024.0), (192.0, 180.0), (640, 576)),
            DepthMode::WfovBinned => ((512.0, 512.0), (0.0, 0.0), (512, 512)),
            DepthMode::WfovUnbinned | DepthMode::PassiveIr => {
                ((1024.0, 1024.0), (0.0, 0.0), (1024, 1024))
            }
        }
    }

    pub(super) fn from_size(width: u32, height: u32) -> Option<DepthMode> {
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
    pub(super) fn project(&self, x: f64, y: f64) -> Option<((f64, f64), [f64; 4])> {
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
    pub(super) fn unproject(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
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
    pub(super) fn pixel_intrinsics(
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
pub(super) struct JsonFile {
    pub(super) calibration_information: JsonInformation,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
pub(super) struct JsonInformation {
    pub(super) cameras: Vec<JsonCamera>,
    #[serde(default)]
    pub(super) metadata: Option<JsonMetadata>,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
pub(super) struct JsonMetadata {
    #[serde(default)]
    pub(super) serial_id: Option<String>,
    #[serde(default)]
    pub(super) device_name: Option<String>,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
pub(super) struct JsonCamera {
    pub(super) location: String,
    pub(super) intrinsics: JsonIntrinsics,
    pub(super) rt: JsonRt,
    pub(super) sensor_width: u32,
    pub(super) sensor_height: u32,
    #[serde(default)]
    pub(super) metric_radius: f64,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
pub(super) struct JsonIntrinsics {
    pub(super) model_type: String,
    pub(super) model_parameter_count: u32,
    pub(super) model_parameters: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(rename_all = "PascalCase")]
pub(super) struct JsonRt {
    pub(super) rotation: Vec<f64>,
    pub(super) translation: Vec<f64>,
}

pub(super) fn factory_camera(c: &JsonCamera) -> Result<FactoryCamera> {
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
    let rays = sample_rays(lens, k, fov_deg);
    let n = rays.len();
    if n < 64 || !rays.iter().any(|r| r.inside) {
        bail!(
            "the lens model sends only {n} of {} sampled pixels to rays: impossible calibration",
            (FIT_STEPS + 1) * (FIT_STEPS + 1)
        );
    }
    let d = solve_opencv5(&rays, k)?;
    let (mut worst, mut worst_in_view, mut sum2) = (0.0f64, 0.0f64, 0.0f64);
    for r in &rays {
        let (bu, bv) = opencv5_basis(r.x, r.y);
        let fu: f64 = r.x + bu.iter().zip(&d).map(|(p, q)| p * q).sum::<f64>();
        let fv: f64 = r.y + bv.iter().zip(&d).map(|(p, q)| p * q).sum::<f64>();
        let e = (k.fx * (fu - r.xd)).hypot(k.fy * (fv - r.yd));
        worst = worst.max(e);
        sum2 += e * e;
        if r.inside {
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

/// Grid steps across each image side for the lens fit.
const FIT_STEPS: u32 = 48;

/// One sampled pixel: its ideal ray (`x`, `y`) and distorted point (`xd`, `yd`) on the z = 1
/// plane, and whether the ray is within the given field of view.
struct SampledRay {
    x: f64,
    y: f64,
    xd: f64,
    yd: f64,
    inside: bool,
}

/// The rays of a grid of pixels through the factory model, less pixels outside the
/// calibrated lens.
fn sample_rays(lens: &AzureLens, k: &Intrinsics, fov_deg: Option<(f64, f64)>) -> Vec<SampledRay> {
    let mut rays = Vec::new();
    for j in 0..=FIT_STEPS {
        for i in 0..=FIT_STEPS {
            let u = (k.width.saturating_sub(1)) as f64 * i as f64 / FIT_STEPS as f64;
            let v = (k.height.saturating_sub(1)) as f64 * j as f64 / FIT_STEPS as f64;
            let (xd, yd) = ((u - k.cx) / k.fx, (v - k.cy) / k.fy);
            if let Some((x, y)) = lens.unproject(xd, yd) {
                let inside = fov_deg.is_none_or(|(h, w)| {
                    let (ax, ay) = (
                        x.atan().to_degrees() / (h / 2.0),
                        y.atan().to_degrees() / (w / 2.0),
                    );
                    ax * ax + ay * ay <= 1.0
                });
                rays.push(SampledRay {
                    x,
                    y,
                    xd,
                    yd,
                    inside,
                });
            }
        }
    }
    rays
}

/// What each of k1 k2 p1 p2 k3 adds to the distorted x and y of an ideal point.
fn opencv5_basis(x: f64, y: f64) -> ([f64; 5], [f64; 5]) {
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
}

/// k1 k2 p1 p2 k3 by linear least squares in pixels over the sampled rays.
fn solve_opencv5(rays: &[SampledRay], k: &Intrinsics) -> Result<Vec<f64>> {
    let n = rays.len();
    let mut a = DMatrix::<f64>::zeros(2 * n, 5);
    let mut b = DVector::<f64>::zeros(2 * n);
    for (i, r) in rays.iter().enumerate() {
        let (bu, bv) = opencv5_basis(r.x, r.y);
        for (c, (pu, pv)) in bu.iter().zip(&bv).enumerate() {
            a[(2 * i, c)] = k.fx * pu;
            a[(2 * i + 1, c)] = k.fy * pv;
        }
        b[2 * i] = k.fx * (r.xd - r.x);
        b[2 * i + 1] = k.fy * (r.yd - r.y);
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
    Ok((0..5).map(|c| sol[c] / scale[c]).collect())
}
