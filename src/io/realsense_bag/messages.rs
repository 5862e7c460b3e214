//! The ROS1 messages a RealSense recording holds (sensor_msgs/Image, CameraInfo,
//! geometry_msgs/Transform) and the lens: RealSense's modified Brown-Conrady as OpenCV's five
//! coefficients.

use super::*;
use crate::io::depth::yuv601_to_rgb;

// ROS1 message serialisation: little-endian, strings and arrays prefixed by a u32 count.

pub(super) fn ros_string(r: &mut ByteReader<'_>, what: &str) -> Result<String> {
    let n = r.u32(what)? as usize;
    Ok(String::from_utf8_lossy(r.bytes(n, what)?).into_owned())
}

pub(super) fn ros_f64(r: &mut ByteReader<'_>, what: &str) -> Result<f64> {
    Ok(f64::from_le_bytes(r.array(what)?))
}

/// std_msgs/Header: the stamp (seconds) and frame_id.
pub(super) fn ros_header(r: &mut ByteReader<'_>) -> Result<(f64, String)> {
    r.u32("header.seq")?;
    let sec = r.u32("header.stamp")?;
    let nsec = r.u32("header.stamp")?;
    let frame_id = ros_string(r, "header.frame_id")?;
    Ok((sec as f64 + nsec as f64 * 1e-9, frame_id))
}

/// A sensor_msgs/Image, its pixels borrowed from the chunk.
pub(super) struct ImageMsg<'a> {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) encoding: String,
    pub(super) big_endian: bool,
    pub(super) step: usize,
    pub(super) data: &'a [u8],
    /// librealsense's own field: since file version 4 its Image serialiser appends a float32
    /// `depth_units` after `data` when the header's frame_id (which it uses as a format
    /// version) is "1"; older recorders wrote frame_id "0" and nothing after the data.
    pub(super) depth_units: Option<f32>,
}

pub(super) fn parse_image(bytes: &[u8]) -> Result<ImageMsg<'_>> {
    let mut r = ByteReader::new(bytes);
    let (_, frame_id) = ros_header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let encoding = ros_string(&mut r, "encoding")?;
    let big_endian = r.u8("is_bigendian")? != 0;
    let step = r.u32("step")? as usize;
    let n = r.u32("data's length")? as usize;
    let data = r.bytes(n, "data")?;
    let depth_units = if frame_id == "1" && r.remaining() >= 4 {
        Some(r.f32("depth_units")?)
    } else {
        None
    };
    Ok(ImageMsg {
        width,
        height,
        encoding,
        big_endian,
        step,
        data,
        depth_units,
    })
}

impl ImageMsg<'_> {
    /// Row `y`'s `bpp * width` bytes, `step` apart (drivers pad rows).
    pub(super) fn rows(&self, bpp: usize) -> Result<impl Iterator<Item = &[u8]>> {
        if self.width == 0 || self.height == 0 || self.width > MAX_SIDE || self.height > MAX_SIDE {
            bail!("image of {}x{} pixels", self.width, self.height);
        }
        let row = self.width as usize * bpp;
        if self.step < row {
            bail!(
                "row step {} is shorter than a {}-pixel row of {} ({row} bytes)",
                self.step,
                self.width,
                self.encoding
            );
        }
        let need = self.step * (self.height as usize - 1) + row;
        if self.data.len() < need {
            bail!(
                "{}x{} {} with row step {} needs {need} bytes, the message holds {}",
                self.width,
                self.height,
                self.encoding,
                self.step,
                self.data.len()
            );
        }
        let (data, step) = (self.data, self.step);
        Ok((0..self.height as usize).filter_map(move |y| data.get(y * step..y * step + row)))
    }
}

/// Depth in mm from 16-bit counts times `unit_mm` (0 stays 0: no reading).
pub(super) fn decode_depth(img: &ImageMsg<'_>, unit_mm: f64) -> Result<DepthFrame> {
    if !matches!(img.encoding.as_str(), "mono16" | "16UC1" | "Z16" | "z16") {
        bail!(
            "depth encoding {:?} is not 16-bit depth (mono16 or 16UC1)",
            img.encoding
        );
    }
    let mut mm = Vec::with_capacity(img.width as usize * img.height as usize);
    for row in img.rows(2)? {
        mm.extend(row.chunks_exact(2).map(|c| {
            let count = if img.big_endian {
                u16::from_be_bytes([c[0], c[1]])
            } else {
                u16::from_le_bytes([c[0], c[1]])
            };
            (count as f64 * unit_mm) as f32
        }));
    }
    DepthFrame::new(img.width, img.height, mm)
}

pub(super) fn decode_color(img: &ImageMsg<'_>) -> Result<RgbImage> {
    #[derive(Clone, Copy)]
    enum Px {
        Rgb,
        Bgr,
        Rgba,
        Bgra,
        Grey,
        Yuyv,
        Uyvy,
    }
    let (kind, bpp) = match img.encoding.as_str() {
        "rgb8" | "RGB8" => (Px::Rgb, 3),
        "bgr8" | "BGR8" => (Px::Bgr, 3),
        "rgba8" | "RGBA8" => (Px::Rgba, 4),
        "bgra8" | "BGRA8" => (Px::Bgra, 4),
        "mono8" | "8UC1" | "Y8" => (Px::Grey, 1),
        "yuyv" | "YUYV" | "yuv422_yuy2" => (Px::Yuyv, 2),
        // ROS's `yuv422` is UYVY byte order (librealsense maps its UYVY format to it).
        "uyvy" | "UYVY" | "yuv422" => (Px::Uyvy, 2),
        other => bail!(
            "colour encoding {other:?} is not one this reader decodes (rgb8, bgr8, rgba8, bgra8, \
             mono8, yuyv, uyvy)"
        ),
    };
    if matches!(kind, Px::Yuyv | Px::Uyvy) && img.width % 2 == 1 {
        bail!(
            "{} image of odd width {}: YUV 4:2:2 pairs pixels",
            img.encoding,
            img.width
        );
    }
    let mut rgb = Vec::with_capacity(img.width as usize * img.height as usize * 3);
    for row in img.rows(bpp)? {
        match kind {
            Px::Rgb => rgb.extend_from_slice(row),
            Px::Bgr => row
                .chunks_exact(3)
                .for_each(|p| rgb.extend([p[2], p[1], p[0]])),
            Px::Rgba => row
                .chunks_exact(4)
                .for_each(|p| rgb.extend([p[0], p[1], p[2]])),
            Px::Bgra => row
                .chunks_exact(4)
                .for_each(|p| rgb.extend([p[2], p[1], p[0]])),
            Px::Grey => row.iter().for_each(|g| rgb.extend([*g, *g, *g])),
            Px::Yuyv => row.chunks_exact(4).for_each(|p| {
                rgb.extend(yuv601_to_rgb(p[0], p[1], p[3]));
                rgb.extend(yuv601_to_rgb(p[2], p[1], p[3]));
            }),
            Px::Uyvy => row.chunks_exact(4).for_each(|p| {
                rgb.extend(yuv601_to_rgb(p[1], p[0], p[2]));
                rgb.extend(yuv601_to_rgb(p[3], p[0], p[2]));
            }),
        }
    }
    RgbImage::from_raw(img.width, img.height, rgb)
        .ok_or_else(|| anyhow!("{}x{} colour image is short", img.width, img.height))
}

/// What a sensor_msgs/CameraInfo says that a calibration needs.
#[derive(Debug, Clone)]
pub(super) struct CameraInfo {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) model: String,
    pub(super) d: Vec<f64>,
    pub(super) k: [f64; 9],
}

pub(super) fn parse_camera_info(bytes: &[u8]) -> Result<CameraInfo> {
    let mut r = ByteReader::new(bytes);
    ros_header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let model = ros_string(&mut r, "distortion_model")?;
    let n = r.u32("D's length")? as usize;
    if n > r.remaining() / 8 {
        bail!(
            "D claims {n} coefficients, {} bytes are left",
            r.remaining()
        );
    }
    let d = (0..n)
        .map(|_| ros_f64(&mut r, "D"))
        .collect::<Result<Vec<_>>>()?;
    let mut k = [0.0; 9];
    for v in &mut k {
        *v = ros_f64(&mut r, "K")?;
    }
    Ok(CameraInfo {
        width,
        height,
        model,
        d,
        k,
    })
}

/// geometry_msgs/Transform as librealsense writes an extrinsic: it maps points of the
/// reference stream's frame (metres) into this stream's frame. librealsense's recorder stores
/// `device::get_extrinsics(stream)`, the extrinsic from the extrinsic group's first stream (the
/// "pin" stream: depth on every D400/L500, which registers depth first) to the stream, and its
/// player reads it back as "from some reference point to the stream at hand"
/// (`playback_device::calc_extrinsic`). Returns the 4x4 in mm.
pub(super) fn parse_transform(bytes: &[u8]) -> Result<Matrix4<f64>> {
    let mut r = ByteReader::new(bytes);
    let mut v = [0.0; 7];
    for (i, x) in v.iter_mut().enumerate() {
        *x = ros_f64(&mut r, if i < 3 { "translation" } else { "rotation" })?;
    }
    if v.iter().any(|x| !x.is_finite()) {
        bail!("transform holds a non-finite value: {v:?}");
    }
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    if (q.norm() - 1.0).abs() > 1e-3 {
        bail!(
            "rotation quaternion ({}, {}, {}, {}) is not of unit length ({})",
            v[3],
            v[4],
            v[5],
            v[6],
            q.norm()
        );
    }
    let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    let t = Vector3::new(v[0], v[1], v[2]) * 1000.0;
    Ok(crate::geom::transform::from_rotation_translation(
        r.matrix(),
        &t,
    ))
}

/// A float32 as the decimal it was set as: the SDK's `Depth Units` are 0.001 or 0.0001 m, whose
/// float32 is a hair off; its shortest decimal gives back the exact unit, so depth written in
/// that unit (counts times the unit) round-trips to the same counts.
pub(super) fn decimal(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(v as f64)
}

/// librealsense's forward lens model for "Modified Brown Conrady" and "Inverse Brown Conrady"
/// (`rs2_project_point_to_pixel` in rsutil.h): the tangential terms act on the radially
/// distorted point, with the undistorted radius.
pub(super) fn rs_modified_brown(x: f64, y: f64, k: &[f64; 5]) -> (f64, f64) {
    let r2 = x * x + y * y;
    let f = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]));
    let (x, y) = (x * f, y * f);
    (
        x + 2.0 * k[2] * x * y + k[3] * (r2 + 2.0 * x * x),
        y + 2.0 * k[3] * x * y + k[2] * (r2 + 2.0 * y * y),
    )
}

/// The largest distance (pixels) over the image between librealsense's modified Brown-Conrady
/// projection and OpenCV's with the same coefficients.
pub(super) fn modified_brown_error_px(k: &[f64; 5], i: &Intrinsics) -> f64 {
    let mut worst: f64 = 0.0;
    for gy in 0..=16 {
        for gx in 0..=16 {
            let u = gx as f64 / 16.0 * (i.width as f64 - 1.0);
            let v = gy as f64 / 16.0 * (i.height as f64 - 1.0);
            let (x, y) = ((u - i.cx) / i.fx, (v - i.cy) / i.fy);
            let (ax, ay) = rs_modified_brown(x, y, k);
            let (bx, by) = distort(x, y, k);
            worst = worst.max(((ax - bx) * i.fx).hypot((ay - by) * i.fy));
        }
    }
    worst
}

/// OpenCV's k1 k2 p1 p2 k3 for a camera_info's distortion model, and a note when they are not
/// the same model.
///
/// "Brown Conrady" (librealsense) and "plumb_bob" (ROS) are OpenCV's model. librealsense
/// projects through "Modified Brown Conrady" and "Inverse Brown Conrady" alike, with the
/// tangential terms applied after the radial ones (the name "inverse" is historical: its
/// current deprojection inverts that same forward model iteratively); those coefficients are
/// taken as OpenCV's, and the largest difference the two models make over the image is
/// measured and noted (for a D455 colour lens at 640x480, -0.055 0.068 -0.0007 0.0007 -0.022,
/// it is 0.014 px, in the corners). Fisheye models (Kannala-Brandt, F-theta) have no five-coefficient
/// equivalent and are refused unless their coefficients are all zero.
pub(super) fn opencv_distortion(
    info: &CameraInfo,
    k: &Intrinsics,
) -> Result<([f64; 5], Option<String>)> {
    let mut d = [0.0; 5];
    for (slot, v) in d.iter_mut().zip(&info.d) {
        *slot = *v;
    }
    if info.d.iter().any(|v| !v.is_finite()) {
        bail!("distortion coefficients {:?} are not all finite", info.d);
    }
    let beyond_five = info.d.iter().skip(5).any(|v| *v != 0.0);
    let model = info.model.to_lowercase().replace(['_', '-'], " ");
    match model.trim() {
        "brown conrady" | "plumb bob" | "rational polynomial" if !beyond_five => Ok((d, None)),
        "none" | "" => Ok(([0.0; 5], None)),
        "modified brown conrady" | "inverse brown conrady" if !beyond_five => {
            let err = modified_brown_error_px(&d, k);
            Ok((
                d,
                Some(format!(
                    "{} taken as OpenCV's k1 k2 p1 p2 k3 (at most {err:.4} px apart over the \
                     image)",
                    info.model
                )),
            ))
        }
        _ if info.d.iter().all(|v| *v == 0.0) => Ok(([0.0; 5], None)),
        _ => bail!(
            "distortion model {:?} with coefficients {:?} has no OpenCV k1 k2 p1 p2 k3 equivalent",
            info.model,
            info.d
        ),
    }
}

/// A calibration from a camera_info, refusing what no camera has.
pub(super) fn calibration_from(info: &CameraInfo) -> Result<(Calibration, Option<String>)> {
    let [fx, _, cx, _, fy, cy, ..] = info.k;
    if info.width == 0 || info.height == 0 || info.width > MAX_SIDE || info.height > MAX_SIDE {
        bail!("image size {}x{} is impossible", info.width, info.height);
    }
    if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
        bail!("focal lengths fx {fx}, fy {fy} must be positive");
    }
    if !(cx.is_finite() && cy.is_finite()) {
        bail!("principal point ({cx}, {cy}) is not finite");
    }
    let intrinsics = Intrinsics {
        width: info.width,
        height: info.height,
        fx,
        fy,
        cx,
        cy,
    };
    let (distortion, note) = opencv_distortion(info, &intrinsics)?;
    let mut c = Calibration::new(intrinsics);
    c.distortion = distortion;
    Ok((c, note))
}
