//! Intel RealSense `.bag` recordings (ROS1 bags written by librealsense).
//!
//! realsense-viewer, `rs-record` and `rs2::recorder` write a ROS1 bag (format 2.0) with one topic
//! family per stream, `/device_D/sensor_S/<Stream>_<I>/...`: `image/data` (sensor_msgs/Image),
//! `info/camera_info` (sensor_msgs/CameraInfo), `info` (realsense_msgs/StreamInfo: the frame
//! rate), `tf/<ref>` (geometry_msgs/Transform), and per sensor `option/<name>/value`
//! (std_msgs/Float32; `Depth Units` is metres per depth count). The bag is parsed here by hand,
//! in pure Rust: the `rosbag` crate would bring C libraries (lz4-sys, bzip2-sys) and read
//! through a memory map, where a file cut short while it is read is a crash instead of an error.
//!
//! A bag can be gigabytes, so opening keeps only where each image message lies; it does read
//! every chunk once (decompressed one at a time) because the frames' own timestamps, which pair
//! depth with colour, sit inside the messages.

use anyhow::{Result, anyhow, bail};
use image::RgbImage;
use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3};
use std::collections::btree_map::Entry;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Display;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::geom::registration::distort;
use crate::geom::{Calibration, Intrinsics};
use crate::io::bytes::ByteReader;
use crate::io::depth::DepthFrame;
use crate::io::recording::{RecordedFrame, Recording, RecordingHeader};
use crate::io::tum::{Stamped, associate};

const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
const OP_MESSAGE: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_CHUNK: u8 = 0x05;
const OP_CHUNK_INFO: u8 = 0x06;
const OP_CONNECTION: u8 = 0x07;

/// Record headers hold a few fields and, for connections, a message definition (a few kB); a
/// larger claim is a damaged length, refused before allocating.
const MAX_RECORD_HEADER: u64 = 16 << 20;
/// Largest uncompressed chunk accepted: a chunk holds at least one frame, and a 4K RGBA frame is
/// 33 MB; a bigger claim in a tiny compressed chunk would be a decompression bomb.
const MAX_CHUNK_BYTES: u64 = 256 << 20;
/// Largest image side accepted (no depth or colour sensor comes near).
const MAX_SIDE: u32 = 16_384;
/// Decompressed chunks kept while reading frames: a depth frame and its colour partner can lie
/// in neighbouring chunks, and frames come in nearly file order.
const CHUNK_CACHE: usize = 3;
/// Nominal rate of RealSense depth streams, for a bag that neither states its rate nor holds two
/// frames to measure it from.
const DEFAULT_FPS: f64 = 30.0;

/// A RealSense `.bag` read frame by frame through [`Recording`].
pub struct RealSenseBag {
    bag: BagFile,
    header: RecordingHeader,
    chunks: Vec<ChunkLoc>,
    frames: Vec<Planned>,
    next: usize,
    cache: Vec<(usize, Vec<u8>)>,
    /// `Depth Units` over the recording (bag time, mm per count): the unit for frames that do
    /// not carry their own.
    units: Vec<(f64, f64)>,
    color_size: Option<(u32, u32)>,
    warnings: Vec<String>,
}

/// Where one image message lies, and its two clocks.
#[derive(Debug, Clone, Copy)]
struct MsgRef {
    chunk: usize,
    offset: usize,
    len: usize,
    /// The frame's own timestamp (header.stamp), when the message holds one.
    stamp_s: Option<f64>,
    /// When the recorder wrote it (the bag record's time).
    bag_time_s: f64,
}

/// A depth frame and the colour frame paired with it, on the clock used to pair them.
#[derive(Debug, Clone, Copy)]
struct Planned {
    depth: MsgRef,
    depth_time_s: f64,
    color: Option<(MsgRef, f64)>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Compression {
    None,
    Lz4,
    Bz2,
}

/// A chunk record: its compressed bytes in the file and its uncompressed size.
#[derive(Debug, Clone, Copy)]
struct ChunkLoc {
    record_pos: u64,
    data_pos: u64,
    data_len: u64,
    size: u64,
    compression: Compression,
}

/// The file, read with every position and length checked against its size.
struct BagFile {
    path: PathBuf,
    file: BufReader<File>,
    len: u64,
}

/// A record's header bytes and where its data lies.
struct RecordHead {
    header: Vec<u8>,
    data_pos: u64,
    data_len: u64,
    next: u64,
}

impl BagFile {
    fn err(&self, msg: impl Display) -> anyhow::Error {
        anyhow!("{}: {msg}", self.path.display())
    }

    fn truncated(&self, what: &str, end: u64) -> anyhow::Error {
        self.err(format!(
            "truncated: {what} runs to byte {end}, past the end of the file ({} bytes)",
            self.len
        ))
    }

    fn read_at(&mut self, pos: u64, n: u64, what: &str) -> Result<Vec<u8>> {
        let end = pos.saturating_add(n);
        if end > self.len {
            return Err(self.truncated(what, end));
        }
        let mut buf = vec![0u8; n as usize];
        self.file
            .seek(SeekFrom::Start(pos))
            .and_then(|_| self.file.read_exact(&mut buf))
            .map_err(|e| self.err(format!("cannot read {what} at byte {pos}: {e}")))?;
        Ok(buf)
    }

    fn u32_at(&mut self, pos: u64, what: &str) -> Result<u32> {
        let b = self.read_at(pos, 4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// The record at `pos`, which must end by `end` (the file's end, or the index's start for
    /// a chunk).
    fn record_at(&mut self, pos: u64, end: u64) -> Result<RecordHead> {
        let header_len = self.u32_at(pos, "a record's header length")? as u64;
        if header_len > MAX_RECORD_HEADER {
            return Err(self.err(format!(
                "the record at byte {pos} claims a {header_len}-byte header: damaged"
            )));
        }
        let header = self.read_at(pos + 4, header_len, "a record header")?;
        let len_pos = pos + 4 + header_len;
        let data_len = self.u32_at(len_pos, "a record's data length")? as u64;
        let data_pos = len_pos + 4;
        let next = data_pos + data_len;
        if next > end {
            if end == self.len {
                return Err(self.truncated(&format!("the record at byte {pos}"), next));
            }
            return Err(self.err(format!(
                "the record at byte {pos} runs to byte {next}, past its section's end at byte \
                 {end}: damaged"
            )));
        }
        Ok(RecordHead {
            header,
            data_pos,
            data_len,
            next,
        })
    }

    /// A chunk's records, decompressed.
    fn chunk(&mut self, c: &ChunkLoc) -> Result<Vec<u8>> {
        let raw = self.read_at(c.data_pos, c.data_len, "a chunk")?;
        let at = c.record_pos;
        let out = match c.compression {
            Compression::None => raw,
            Compression::Lz4 => inflate(lz4_flex::frame::FrameDecoder::new(&raw[..]), c.size)
                .map_err(|e| {
                    self.err(format!("the lz4 chunk at byte {at} does not decode: {e}"))
                })?,
            Compression::Bz2 => {
                inflate(bzip2::read::BzDecoder::new(&raw[..]), c.size).map_err(|e| {
                    self.err(format!("the bz2 chunk at byte {at} does not decode: {e}"))
                })?
            }
        };
        if out.len() as u64 != c.size {
            return Err(self.err(format!(
                "the chunk at byte {at} holds {} bytes, its header says {}: damaged",
                out.len(),
                c.size
            )));
        }
        Ok(out)
    }
}

/// Decompresses at most one byte more than `size`, so a lying size is seen without letting the
/// stream grow without bound.
fn inflate(reader: impl Read, size: u64) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::with_capacity(size.min(64 << 20) as usize);
    reader.take(size + 1).read_to_end(&mut out)?;
    Ok(out)
}

/// The `name=value` fields of a record header or a connection header.
struct Fields<'a>(Vec<(&'a [u8], &'a [u8])>);

impl<'a> Fields<'a> {
    fn parse(bytes: &'a [u8]) -> Result<Fields<'a>> {
        let mut r = ByteReader::new(bytes);
        let mut out = Vec::new();
        while !r.is_at_end() {
            let n = r.u32("a header field's length")? as usize;
            let field = r.bytes(n, "a header field")?;
            let Some(eq) = field.iter().position(|b| *b == b'=') else {
                bail!(
                    "header field {:?} has no '='",
                    String::from_utf8_lossy(&field[..field.len().min(40)])
                );
            };
            out.push((&field[..eq], &field[eq + 1..]));
        }
        Ok(Fields(out))
    }

    fn get(&self, name: &str) -> Result<&'a [u8]> {
        self.0
            .iter()
            .find(|(k, _)| *k == name.as_bytes())
            .map(|(_, v)| *v)
            .ok_or_else(|| anyhow!("no `{name}` field"))
    }

    fn fixed<const N: usize>(&self, name: &str) -> Result<[u8; N]> {
        let v = self.get(name)?;
        v.try_into()
            .map_err(|_| anyhow!("`{name}` is {} bytes, not {N}", v.len()))
    }

    fn op(&self) -> Result<u8> {
        Ok(self.fixed::<1>("op")?[0])
    }

    fn u32(&self, name: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.fixed(name)?))
    }

    fn u64(&self, name: &str) -> Result<u64> {
        Ok(u64::from_le_bytes(self.fixed(name)?))
    }

    /// A ROS time field: seconds then nanoseconds, each u32.
    fn time_s(&self, name: &str) -> Result<f64> {
        let b: [u8; 8] = self.fixed(name)?;
        let sec = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let nsec = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
        Ok(sec as f64 + nsec as f64 * 1e-9)
    }

    fn string(&self, name: &str) -> Result<String> {
        Ok(String::from_utf8_lossy(self.get(name)?).into_owned())
    }
}

// ROS1 message serialisation: little-endian, strings and arrays prefixed by a u32 count.

fn ros_string(r: &mut ByteReader<'_>, what: &str) -> Result<String> {
    let n = r.u32(what)? as usize;
    Ok(String::from_utf8_lossy(r.bytes(n, what)?).into_owned())
}

fn ros_f64(r: &mut ByteReader<'_>, what: &str) -> Result<f64> {
    Ok(f64::from_le_bytes(r.array(what)?))
}

/// std_msgs/Header: the stamp (seconds) and frame_id.
fn ros_header(r: &mut ByteReader<'_>) -> Result<(f64, String)> {
    r.u32("header.seq")?;
    let sec = r.u32("header.stamp")?;
    let nsec = r.u32("header.stamp")?;
    let frame_id = ros_string(r, "header.frame_id")?;
    Ok((sec as f64 + nsec as f64 * 1e-9, frame_id))
}

/// A sensor_msgs/Image, its pixels borrowed from the chunk.
struct ImageMsg<'a> {
    width: u32,
    height: u32,
    encoding: String,
    big_endian: bool,
    step: usize,
    data: &'a [u8],
    /// librealsense's own field: since file version 4 its Image serialiser appends a float32
    /// `depth_units` after `data` when the header's frame_id (which it uses as a format
    /// version) is "1"; older recorders wrote frame_id "0" and nothing after the data.
    depth_units: Option<f32>,
}

fn parse_image(bytes: &[u8]) -> Result<ImageMsg<'_>> {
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
    fn rows(&self, bpp: usize) -> Result<impl Iterator<Item = &[u8]>> {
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
fn decode_depth(img: &ImageMsg<'_>, unit_mm: f64) -> Result<DepthFrame> {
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

/// BT.601 limited range, as librealsense unpacks the colour sensor's YUY2.
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = 298 * (y as i32 - 16);
    let d = u as i32 - 128;
    let e = v as i32 - 128;
    let clamp = |x: i32| ((x + 128) >> 8).clamp(0, 255) as u8;
    [
        clamp(c + 409 * e),
        clamp(c - 100 * d - 208 * e),
        clamp(c + 516 * d),
    ]
}

fn decode_color(img: &ImageMsg<'_>) -> Result<RgbImage> {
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
                rgb.extend(yuv_to_rgb(p[0], p[1], p[3]));
                rgb.extend(yuv_to_rgb(p[2], p[1], p[3]));
            }),
            Px::Uyvy => row.chunks_exact(4).for_each(|p| {
                rgb.extend(yuv_to_rgb(p[1], p[0], p[2]));
                rgb.extend(yuv_to_rgb(p[3], p[0], p[2]));
            }),
        }
    }
    RgbImage::from_raw(img.width, img.height, rgb)
        .ok_or_else(|| anyhow!("{}x{} colour image is short", img.width, img.height))
}

/// What a sensor_msgs/CameraInfo says that a calibration needs.
#[derive(Debug, Clone)]
struct CameraInfo {
    width: u32,
    height: u32,
    model: String,
    d: Vec<f64>,
    k: [f64; 9],
}

fn parse_camera_info(bytes: &[u8]) -> Result<CameraInfo> {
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
fn parse_transform(bytes: &[u8]) -> Result<Matrix4<f64>> {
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
fn decimal(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(v as f64)
}

/// librealsense's forward lens model for "Modified Brown Conrady" and "Inverse Brown Conrady"
/// (`rs2_project_point_to_pixel` in rsutil.h): the tangential terms act on the radially
/// distorted point, with the undistorted radius.
fn rs_modified_brown(x: f64, y: f64, k: &[f64; 5]) -> (f64, f64) {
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
fn modified_brown_error_px(k: &[f64; 5], i: &Intrinsics) -> f64 {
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
fn opencv_distortion(info: &CameraInfo, k: &Intrinsics) -> Result<([f64; 5], Option<String>)> {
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
fn calibration_from(info: &CameraInfo) -> Result<(Calibration, Option<String>)> {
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

/// `/device_D/sensor_S/<Kind>_<I>` of a stream topic.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct StreamId {
    device: u32,
    sensor: u32,
    kind: String,
    index: u32,
}

fn split_topic(topic: &str) -> Option<(StreamId, Vec<&str>)> {
    let mut parts = topic.strip_prefix('/')?.split('/');
    let device = parts.next()?.strip_prefix("device_")?.parse().ok()?;
    let sensor = parts.next()?.strip_prefix("sensor_")?.parse().ok()?;
    let (kind, index) = parts.next()?.rsplit_once('_')?;
    let id = StreamId {
        device,
        sensor,
        kind: kind.to_string(),
        index: index.parse().ok()?,
    };
    Some((id, parts.collect()))
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    Image(bool),
    Info(bool),
    Stream(bool),
    Tf(bool, u32),
    DepthUnits,
    DeviceInfo,
}

/// What the open-time pass over the chunks collected.
#[derive(Default)]
struct Scan {
    depth: Vec<MsgRef>,
    color: Vec<MsgRef>,
    depth_info: Option<CameraInfo>,
    color_info: Option<CameraInfo>,
    tf: [BTreeMap<u32, Matrix4<f64>>; 2],
    fps: [Option<u32>; 2],
    units: Vec<(f64, f64)>,
    first_frame_units: Option<f64>,
    device_name: Option<String>,
}

impl Scan {
    /// Keeps what one message says (the first of each kind: the recorder writes each once).
    fn take(&mut self, role: Role, mut m: MsgRef, bytes: &[u8]) -> Result<()> {
        match role {
            Role::Image(depth) => {
                let mut r = ByteReader::new(bytes);
                m.stamp_s = ros_header(&mut r).ok().map(|h| h.0);
                if depth {
                    if self.first_frame_units.is_none()
                        && let Some(u) = parse_image(bytes).ok().and_then(|i| i.depth_units)
                        && u.is_finite()
                        && u > 0.0
                    {
                        self.first_frame_units = Some(decimal(u) * 1000.0);
                    }
                    self.depth.push(m);
                } else {
                    self.color.push(m);
                }
            }
            Role::Info(depth) => {
                let slot = if depth {
                    &mut self.depth_info
                } else {
                    &mut self.color_info
                };
                if slot.is_none() {
                    *slot = Some(parse_camera_info(bytes)?);
                }
            }
            Role::Tf(depth, reference) => {
                if let Entry::Vacant(e) = self.tf[usize::from(!depth)].entry(reference) {
                    e.insert(parse_transform(bytes)?);
                }
            }
            Role::Stream(depth) => {
                let mut r = ByteReader::new(bytes);
                if let Ok(fps) = r.u32("fps") {
                    self.fps[usize::from(!depth)].get_or_insert(fps);
                }
            }
            Role::DepthUnits => {
                let v = ByteReader::new(bytes).f32("data")?;
                if !(v.is_finite() && v > 0.0 && v < 1.0) {
                    bail!("Depth Units {v} m per count is impossible");
                }
                self.units.push((m.bag_time_s, decimal(v) * 1000.0));
            }
            Role::DeviceInfo => {
                let mut r = ByteReader::new(bytes);
                if let (Ok(k), Ok(v)) = (ros_string(&mut r, "key"), ros_string(&mut r, "value"))
                    && k == "Name"
                    && !v.is_empty()
                {
                    self.device_name.get_or_insert(v);
                }
            }
        }
        Ok(())
    }
}

/// Opens a RealSense `.bag`: its index read, every chunk passed over once for the frames' time
/// stamps and the calibration, depth frames paired with colour frames.
pub fn open(path: &Path) -> Result<RealSenseBag> {
    let file = File::open(path).map_err(|e| anyhow!("cannot open {}: {e}", path.display()))?;
    let len = file
        .metadata()
        .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?
        .len();
    let mut bag = BagFile {
        path: path.to_path_buf(),
        file: BufReader::new(file),
        len,
    };
    if len < MAGIC.len() as u64 || bag.read_at(0, MAGIC.len() as u64, "the magic line")? != MAGIC {
        return Err(bag.err("not a ROS bag v2.0 (no `#ROSBAG V2.0` line at its start)"));
    }

    let head = bag.record_at(MAGIC.len() as u64, len)?;
    let fields = Fields::parse(&head.header).map_err(|e| bag.err(format!("bag header: {e}")))?;
    let (index_pos, conn_count, chunk_count) = (|| -> Result<_> {
        if fields.op()? != OP_BAG_HEADER {
            bail!("the first record is not a bag header");
        }
        Ok((
            fields.u64("index_pos")?,
            fields.u32("conn_count")?,
            fields.u32("chunk_count")?,
        ))
    })()
    .map_err(|e| bag.err(format!("bag header: {e}")))?;
    if index_pos == 0 {
        return Err(bag.err(
            "the bag has no index: the recording was not closed (`rosbag reindex` rebuilds it)",
        ));
    }
    if index_pos > len {
        return Err(bag.err(format!(
            "truncated: its index should start at byte {index_pos}, the file is {len} bytes"
        )));
    }
    if index_pos < head.next {
        return Err(bag.err(format!(
            "the index position {index_pos} lies inside the bag header: damaged"
        )));
    }

    // The index: every connection, and where each chunk lies.
    let mut connections: BTreeMap<u32, (String, String)> = BTreeMap::new();
    let mut chunk_pos = Vec::new();
    let mut pos = index_pos;
    while pos < len {
        let rec = bag.record_at(pos, len)?;
        let at = pos;
        let what = |e: anyhow::Error| anyhow!("the index record at byte {at}: {e}");
        let f = Fields::parse(&rec.header)
            .map_err(what)
            .map_err(|e| bag.err(e))?;
        match f.op().map_err(what).map_err(|e| bag.err(e))? {
            OP_CONNECTION => {
                let data = bag.read_at(rec.data_pos, rec.data_len, "a connection header")?;
                let parsed = (|| -> Result<_> {
                    let conn = f.u32("conn")?;
                    let topic = f.string("topic")?;
                    let c = Fields::parse(&data)?;
                    Ok((conn, topic, c.string("type")?))
                })();
                let (conn, topic, ty) = parsed.map_err(what).map_err(|e| bag.err(e))?;
                connections.insert(conn, (topic, ty));
            }
            OP_CHUNK_INFO => {
                chunk_pos.push(f.u64("chunk_pos").map_err(what).map_err(|e| bag.err(e))?);
            }
            _ => {}
        }
        pos = rec.next;
    }
    chunk_pos.sort_unstable();
    chunk_pos.dedup();
    if connections.len() != conn_count as usize || chunk_pos.len() != chunk_count as usize {
        return Err(bag.err(format!(
            "truncated or damaged: the bag header announces {conn_count} connections and \
             {chunk_count} chunks, its index holds {} and {}",
            connections.len(),
            chunk_pos.len()
        )));
    }

    let mut chunks = Vec::with_capacity(chunk_pos.len());
    for &p in &chunk_pos {
        if p < head.next {
            return Err(bag.err(format!(
                "the index places a chunk at byte {p}, inside the bag header: damaged"
            )));
        }
        let rec = bag.record_at(p, index_pos)?;
        let f =
            Fields::parse(&rec.header).map_err(|e| bag.err(format!("chunk at byte {p}: {e}")))?;
        let parsed = (|| -> Result<_> {
            if f.op()? != OP_CHUNK {
                bail!("not a chunk record");
            }
            let compression = match f.get("compression")? {
                b"none" => Compression::None,
                b"lz4" => Compression::Lz4,
                b"bz2" => Compression::Bz2,
                other => bail!(
                    "compression {:?} is not none, lz4 or bz2",
                    String::from_utf8_lossy(other)
                ),
            };
            let size = f.u32("size")? as u64;
            if size > MAX_CHUNK_BYTES {
                bail!("it claims {size} bytes uncompressed, more than this reader accepts");
            }
            if compression == Compression::None && size != rec.data_len {
                bail!(
                    "uncompressed, it holds {} bytes but claims {size}",
                    rec.data_len
                );
            }
            Ok((compression, size))
        })();
        let (compression, size) = parsed.map_err(|e| bag.err(format!("chunk at byte {p}: {e}")))?;
        chunks.push(ChunkLoc {
            record_pos: p,
            data_pos: rec.data_pos,
            data_len: rec.data_len,
            size,
            compression,
        });
    }

    let roles = assign_roles(&bag, &connections)?;

    // One pass over the chunks, one decompressed at a time.
    let mut scan = Scan::default();
    for (ci, c) in chunks.iter().enumerate() {
        let data = bag.chunk(c)?;
        let mut r = ByteReader::new(&data);
        while !r.is_at_end() {
            let at = r.pos();
            let record = (|| -> Result<_> {
                let n = r.u32("a record's header length")? as usize;
                let fields = Fields::parse(r.bytes(n, "a record header")?)?;
                let n = r.u32("a record's data length")? as usize;
                let offset = r.pos();
                let bytes = r.bytes(n, "a record's data")?;
                Ok((fields, offset, bytes))
            })();
            let (fields, offset, bytes) = record.map_err(|e| {
                bag.err(format!(
                    "the chunk at byte {}: record at offset {at}: {e}",
                    c.record_pos
                ))
            })?;
            if fields.op().ok() != Some(OP_MESSAGE) {
                continue;
            }
            let (Ok(conn), Ok(time)) = (fields.u32("conn"), fields.time_s("time")) else {
                return Err(bag.err(format!(
                    "the chunk at byte {}: message at offset {at} lacks its conn or time",
                    c.record_pos
                )));
            };
            let Some(&role) = roles.get(&conn) else {
                continue;
            };
            let m = MsgRef {
                chunk: ci,
                offset,
                len: bytes.len(),
                stamp_s: None,
                bag_time_s: time,
            };
            scan.take(role, m, bytes).map_err(|e| {
                let topic = connections.get(&conn).map_or("?", |c| c.0.as_str());
                bag.err(format!("{topic} (bag time {time:.6} s): {e}"))
            })?;
        }
    }
    build(bag, chunks, &connections, roles, scan)
}

/// Which connection carries what: the depth stream is the first `.../Depth_N/image/data`
/// (lowest device, sensor, index), colour the first `.../Color_N/image/data` of that device.
fn assign_roles(
    bag: &BagFile,
    connections: &BTreeMap<u32, (String, String)>,
) -> Result<HashMap<u32, Role>> {
    let image_of = |kind: &str, device: Option<u32>| {
        connections
            .values()
            .filter_map(|(topic, _)| split_topic(topic))
            .filter(|(id, rest)| {
                id.kind == kind
                    && rest.as_slice() == ["image", "data"]
                    && device.is_none_or(|d| d == id.device)
            })
            .map(|(id, _)| id)
            .min()
    };
    let Some(depth) = image_of("Depth", None) else {
        let topics: Vec<&str> = connections.values().map(|c| c.0.as_str()).take(8).collect();
        return Err(bag.err(format!(
            "no depth stream: none of its {} topics is /device_N/sensor_N/Depth_N/image/data \
             (a librealsense recording with depth has one){}",
            connections.len(),
            if topics.is_empty() {
                String::new()
            } else {
                format!("; topics: {}", topics.join(", "))
            }
        )));
    };
    let color = image_of("Color", Some(depth.device));
    let units_topic = format!(
        "/device_{}/sensor_{}/option/Depth Units/value",
        depth.device, depth.sensor
    );
    let device_topic = format!("/device_{}/info", depth.device);

    let mut roles = HashMap::new();
    for (&conn, (topic, ty)) in connections {
        let role = if let Some((id, rest)) = split_topic(topic) {
            let is_depth = id == depth;
            if !is_depth && Some(&id) != color.as_ref() {
                continue;
            }
            match rest.as_slice() {
                ["image", "data"] => Role::Image(is_depth),
                ["info", "camera_info"] => Role::Info(is_depth),
                ["info"] => Role::Stream(is_depth),
                ["tf", reference] => match reference.parse() {
                    Ok(r) => Role::Tf(is_depth, r),
                    Err(_) => continue,
                },
                _ => continue,
            }
        } else if *topic == units_topic {
            Role::DepthUnits
        } else if *topic == device_topic {
            Role::DeviceInfo
        } else {
            continue;
        };
        let expected = match role {
            Role::Image(_) => "sensor_msgs/Image",
            Role::Info(_) => "sensor_msgs/CameraInfo",
            Role::Tf(..) => "geometry_msgs/Transform",
            Role::Stream(_) => "realsense_msgs/StreamInfo",
            Role::DepthUnits => "std_msgs/Float32",
            Role::DeviceInfo => "diagnostic_msgs/KeyValue",
        };
        if ty != expected {
            if matches!(role, Role::Image(_) | Role::Info(_) | Role::Tf(..)) {
                return Err(bag.err(format!("{topic} carries {ty}, not {expected}")));
            }
            continue;
        }
        roles.insert(conn, role);
    }
    Ok(roles)
}

/// The header and the frame plan from what the scan found.
fn build(
    bag: BagFile,
    chunks: Vec<ChunkLoc>,
    connections: &BTreeMap<u32, (String, String)>,
    roles: HashMap<u32, Role>,
    scan: Scan,
) -> Result<RealSenseBag> {
    let topic_of = |want: Role| {
        roles
            .iter()
            .find(|(_, r)| **r == want)
            .and_then(|(c, _)| connections.get(c))
            .map_or("(none)", |c| c.0.as_str())
    };
    let mut warnings = Vec::new();
    if scan.depth.is_empty() {
        return Err(bag.err(format!(
            "the depth stream {} holds no frames",
            topic_of(Role::Image(true))
        )));
    }
    let Some(depth_info) = &scan.depth_info else {
        return Err(bag.err(format!(
            "no camera_info for the depth stream {} (librealsense writes it beside the \
             stream's image topic, as .../info/camera_info)",
            topic_of(Role::Image(true))
        )));
    };
    let (mut depth_cal, depth_note) =
        calibration_from(depth_info).map_err(|e| bag.err(format!("depth camera_info: {e}")))?;

    let unit_mm = match (scan.units.first(), scan.first_frame_units) {
        (Some(&(_, u)), _) => u,
        (None, Some(u)) => u,
        (None, None) => {
            warnings.push(
                "no Depth Units in the bag: taking 1 mm per depth count (the D400 default)"
                    .to_string(),
            );
            1.0
        }
    };
    if let Some(&(t, u)) = scan.units.iter().find(|(_, u)| *u != unit_mm) {
        warnings.push(format!(
            "Depth Units change from {unit_mm} mm to {u} mm at bag time {t:.3} s: each frame is \
             converted with its own unit, the sequence's is the first"
        ));
    }
    depth_cal.depth_unit_mm = unit_mm;

    let mut notes = Vec::new();
    if let Some(n) = depth_note {
        notes.push(format!("depth distortion: {n}"));
    }

    let mut color = None;
    let mut color_frames = scan.color.clone();
    if !scan.color.is_empty() {
        match &scan.color_info {
            None => {
                warnings.push(format!(
                    "no camera_info for the colour stream {}: frames read without colour",
                    topic_of(Role::Image(false))
                ));
                color_frames.clear();
            }
            Some(info) => {
                let (mut cal, note) = calibration_from(info)
                    .map_err(|e| bag.err(format!("colour camera_info: {e}")))?;
                if let Some(n) = note {
                    notes.push(format!("colour distortion: {n}"));
                }
                let extrinsic = color_from_depth(&scan, &mut notes, &mut warnings);
                let registered = cal.intrinsics == depth_cal.intrinsics
                    && cal.distortion == depth_cal.distortion
                    && (extrinsic - Matrix4::identity()).abs().max() < 1e-6;
                if registered {
                    notes.push("colour registered to depth (same camera)".to_string());
                } else {
                    cal.camera_from_world = Some(extrinsic);
                    cal.depth_unit_mm = unit_mm;
                    color = Some(cal);
                }
            }
        }
    }
    let color_size = scan
        .color_info
        .as_ref()
        .filter(|_| !color_frames.is_empty())
        .map(|i| (i.width, i.height));

    // The frames' own stamps pair them: they are when the sensor exposed each frame (the SDK's
    // frame timestamp, one clock for the device's streams), while the bag time is when the
    // recorder got the frame off USB, which jitters by milliseconds and differs by the streams'
    // processing. Bag time is the fallback when a stamp is missing or the two streams' stamps
    // do not overlap (different clocks).
    let stamps_usable = scan.depth.iter().all(|m| m.stamp_s.is_some())
        && color_frames.iter().all(|m| m.stamp_s.is_some())
        && {
            let range = |v: &[MsgRef]| {
                v.iter()
                    .filter_map(|m| m.stamp_s)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
                        (a.min(t), b.max(t))
                    })
            };
            let (d0, d1) = range(&scan.depth);
            let (c0, c1) = range(&color_frames);
            color_frames.is_empty() || (c0 <= d1 + 1.0 && d0 <= c1 + 1.0)
        };
    if !stamps_usable {
        warnings.push(
            "the frames' timestamps are missing or on different clocks for depth and colour: \
             frames are ordered and paired by the time the recorder wrote them"
                .to_string(),
        );
    }
    let time_of = |m: &MsgRef| {
        if stamps_usable {
            m.stamp_s.unwrap_or(m.bag_time_s)
        } else {
            m.bag_time_s
        }
    };
    let mut depth = scan.depth.clone();
    depth.sort_by(|a, b| time_of(a).total_cmp(&time_of(b)));
    color_frames.sort_by(|a, b| time_of(a).total_cmp(&time_of(b)));

    let period_s = frame_period_s(scan.fps[0], &depth.iter().map(time_of).collect::<Vec<_>>());
    let max_gap_s = period_s / 2.0;
    let stamped = |v: &[MsgRef]| -> Vec<Stamped> {
        v.iter()
            .map(|m| Stamped {
                time_s: time_of(m),
                path: PathBuf::new(),
            })
            .collect()
    };
    let pairs = associate(&stamped(&depth), &stamped(&color_frames), max_gap_s);
    let paired = pairs.iter().flatten().count();
    if !color_frames.is_empty() {
        if paired < color_frames.len() {
            warnings.push(format!(
                "{} colour frames have no depth frame within {:.1} ms",
                color_frames.len() - paired,
                max_gap_s * 1e3
            ));
        }
        if paired < depth.len() {
            warnings.push(format!(
                "{} depth frames have no colour frame within {:.1} ms",
                depth.len() - paired,
                max_gap_s * 1e3
            ));
        }
    }
    let frames: Vec<Planned> = depth
        .iter()
        .zip(&pairs)
        .map(|(d, p)| Planned {
            depth: *d,
            depth_time_s: time_of(d),
            color: p.map(|ci| (color_frames[ci], time_of(&color_frames[ci]))),
        })
        .collect();

    let source = format!(
        "{} .bag",
        scan.device_name.as_deref().unwrap_or("Intel RealSense")
    );
    let mut calibration_source =
        "the bag's camera_info and tf (librealsense's record of the device calibration)"
            .to_string();
    for n in notes {
        calibration_source.push_str("; ");
        calibration_source.push_str(&n);
    }
    let header = RecordingHeader {
        depth: depth_cal,
        color,
        frames_hint: Some(frames.len()),
        source,
        calibration_source,
    };
    Ok(RealSenseBag {
        bag,
        header,
        chunks,
        frames,
        next: 0,
        cache: Vec::new(),
        units: scan.units,
        color_size,
        warnings,
    })
}

/// The depth -> colour extrinsic (mm): both tf's map a common reference stream's points into
/// their own frames, so colour-from-depth is colour-from-ref times the inverse of
/// depth-from-ref (the identity on D400s, whose reference is depth itself).
fn color_from_depth(
    scan: &Scan,
    notes: &mut Vec<String>,
    warnings: &mut Vec<String>,
) -> Matrix4<f64> {
    let [depth_tf, color_tf] = &scan.tf;
    let shared = color_tf.keys().find(|r| depth_tf.contains_key(r));
    let (reference, color_from_ref, depth_from_ref) = match (shared, color_tf.iter().next()) {
        (Some(r), _) => (*r, color_tf[r], depth_tf[r]),
        (None, Some((r, c))) => {
            notes.push(format!(
                "depth has no tf/{r}: depth taken as the extrinsic reference"
            ));
            (*r, *c, Matrix4::identity())
        }
        (None, None) => {
            warnings.push(
                "the colour stream has no extrinsic (tf): colour taken as seen from the depth \
                 camera's centre"
                    .to_string(),
            );
            return Matrix4::identity();
        }
    };
    notes.push(format!("extrinsic from tf/{reference}"));
    let depth_inv = depth_from_ref
        .try_inverse()
        .unwrap_or_else(Matrix4::identity);
    color_from_ref * depth_inv
}

/// Seconds between depth frames: the stream's stated rate, else the median interval.
fn frame_period_s(fps: Option<u32>, times: &[f64]) -> f64 {
    if let Some(f) = fps.filter(|f| (1..=1000).contains(f)) {
        return 1.0 / f as f64;
    }
    let mut gaps: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|g| *g > 0.0 && g.is_finite())
        .collect();
    if gaps.is_empty() {
        return 1.0 / DEFAULT_FPS;
    }
    gaps.sort_by(f64::total_cmp);
    gaps[gaps.len() / 2]
}

impl RealSenseBag {
    /// The message bytes of `m`, through the chunk cache.
    fn message(&mut self, m: &MsgRef) -> Result<&[u8]> {
        let hit = self.cache.iter().position(|(c, _)| *c == m.chunk);
        let slot = match hit {
            Some(i) => {
                let entry = self.cache.remove(i);
                self.cache.push(entry);
                self.cache.len() - 1
            }
            None => {
                let Some(loc) = self.chunks.get(m.chunk).copied() else {
                    return Err(self.bag.err(format!("no chunk {}", m.chunk)));
                };
                let data = self.bag.chunk(&loc)?;
                if self.cache.len() >= CHUNK_CACHE {
                    self.cache.remove(0);
                }
                self.cache.push((m.chunk, data));
                self.cache.len() - 1
            }
        };
        let data = &self.cache[slot].1;
        match data.get(m.offset..m.offset.saturating_add(m.len)) {
            Some(bytes) => Ok(bytes),
            None => Err(anyhow!(
                "{}: a message lies outside its chunk",
                self.bag.path.display()
            )),
        }
    }

    /// `Depth Units` in force when the frame was written (bag time), for frames that carry none.
    fn unit_at(&self, bag_time_s: f64) -> f64 {
        self.units
            .iter()
            .rev()
            .find(|(t, _)| *t <= bag_time_s)
            .or(self.units.first())
            .map_or(self.header.depth.depth_unit_mm, |u| u.1)
    }

    fn read_depth(&mut self, p: &Planned) -> Result<DepthFrame> {
        let fallback = self.unit_at(p.depth.bag_time_s);
        let want = self.header.depth.intrinsics;
        let bytes = self.message(&p.depth)?;
        let img = parse_image(bytes)?;
        let unit_mm = match img.depth_units {
            Some(u) if u.is_finite() && u > 0.0 && u < 1.0 => decimal(u) * 1000.0,
            _ => fallback,
        };
        let frame = decode_depth(&img, unit_mm)?;
        if (frame.width, frame.height) != (want.width, want.height) {
            bail!(
                "depth image of {}x{}, its camera_info says {}x{}",
                frame.width,
                frame.height,
                want.width,
                want.height
            );
        }
        Ok(frame)
    }

    fn read_color(&mut self, m: &MsgRef) -> Result<RgbImage> {
        let want = self.color_size;
        let bytes = self.message(m)?;
        let img = decode_color(&parse_image(bytes)?)?;
        if let Some((w, h)) = want
            && img.dimensions() != (w, h)
        {
            bail!(
                "colour image of {}x{}, its camera_info says {w}x{h}",
                img.width(),
                img.height()
            );
        }
        Ok(img)
    }
}

impl Recording for RealSenseBag {
    fn header(&self) -> &RecordingHeader {
        &self.header
    }

    fn next_frame(&mut self) -> Option<Result<RecordedFrame>> {
        let plan = *self.frames.get(self.next)?;
        let index = self.next;
        self.next += 1;
        let path = self.bag.path.display().to_string();
        let depth = match self.read_depth(&plan) {
            Ok(d) => d,
            Err(e) => {
                return Some(Err(anyhow!(
                    "{path}: depth frame {index} (t = {:.6} s): {e:#}",
                    plan.depth_time_s
                )));
            }
        };
        let color = plan.color.and_then(|(m, t)| match self.read_color(&m) {
            Ok(img) => Some((img, t)),
            Err(e) => {
                self.warnings.push(format!(
                    "{path}: colour frame at t = {t:.6} s: {e:#}: frame {index} kept without \
                     colour"
                ));
                None
            }
        });
        Some(Ok(RecordedFrame::new(depth, plan.depth_time_s, color)))
    }

    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3};

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/recordings")
            .join(name)
    }

    const LZ4: &str = "realsense_d455_lz4.bag";
    const BZ2: &str = "realsense_d435_bz2.bag";
    /// The colour lens pipeline/make_realsense_bag.py writes (a D455's).
    const COLOR_D: [f64; 5] = [-0.055, 0.068, -0.00074, 0.0007, -0.0216];
    const T0: f64 = 1_700_000_000.25;

    fn read_all(rec: &mut RealSenseBag) -> Vec<Result<RecordedFrame>> {
        std::iter::from_fn(|| rec.next_frame()).collect()
    }

    /// Both fixtures hold the same scene; see pipeline/make_realsense_bag.py.
    fn check_fixture(name: &str, model: &str) {
        let mut rec = open(&fixture(name)).unwrap();
        let h = rec.header().clone();
        let k = h.depth.intrinsics;
        assert_eq!((k.width, k.height), (160, 120));
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (140.0, 140.5, 79.6, 60.2));
        assert_eq!(h.depth.distortion, [0.0; 5]);
        assert!(h.depth.camera_from_world.is_none());
        // Depth Units 0.0001 m per count.
        assert!(
            (h.depth.depth_unit_mm - 0.1).abs() < 1e-12,
            "{}",
            h.depth.depth_unit_mm
        );
        assert_eq!(h.frames_hint, Some(5));

        let c = h.color.clone().expect("colour is its own camera");
        let ck = c.intrinsics;
        assert_eq!((ck.width, ck.height), (320, 240));
        assert_eq!((ck.fx, ck.fy, ck.cx, ck.cy), (305.5, 304.25, 159.3, 121.7));
        for (a, b) in c.distortion.iter().zip(COLOR_D) {
            assert!((a - b).abs() < 1e-15, "{:?}", c.distortion);
        }
        assert!(
            h.calibration_source.contains(model),
            "{}",
            h.calibration_source
        );
        // The extrinsic maps depth-camera points (mm) into the colour camera: 15 mm baseline.
        let m = c.camera_from_world.unwrap();
        let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        assert!((t - Vector3::new(15.0, 0.2, -0.1)).norm() < 1e-9, "{t}");
        assert!((t.norm() - 15.001666574).abs() < 1e-6, "{}", t.norm());
        let want: Matrix3<f64> =
            *(Rotation3::from_axis_angle(&Vector3::x_axis(), 0.2f64.to_radians())
                * Rotation3::from_axis_angle(&Vector3::y_axis(), 0.5f64.to_radians()))
            .matrix();
        let got = m.fixed_view::<3, 3>(0, 0).into_owned();
        assert!((got - want).abs().max() < 1e-12, "{got} vs {want}");

        let frames = read_all(&mut rec);
        assert_eq!(frames.len(), 5);
        let frames: Vec<RecordedFrame> = frames.into_iter().map(|f| f.unwrap()).collect();
        assert_eq!(frames.iter().filter(|f| f.color.is_some()).count(), 4);
        for (i, f) in frames.iter().enumerate() {
            let t = T0 + i as f64 / 30.0;
            assert!(
                (f.depth_time_s - t).abs() < 1e-6,
                "frame {i}: {}",
                f.depth_time_s
            );
            let d = &f.depth;
            assert_eq!((d.width, d.height), (160, 120));
            // Within the unit (0.1 mm): the plane, the box, no reading, a sub-mm value.
            assert!((d.at(10, 10) - 1500.0).abs() < 0.05, "{}", d.at(10, 10));
            assert!((d.at(80, 60) - 1000.0).abs() < 0.05, "{}", d.at(80, 60));
            assert_eq!(d.at(2, 50), 0.0);
            assert!((d.at(150, 100) - 1234.5).abs() < 0.05, "{}", d.at(150, 100));
            // The box moves 4 px a frame (frames come in order); row padding skipped.
            let edge = 60 + 4 * i as u32;
            assert!((d.at(edge, 60) - 1000.0).abs() < 0.05);
            assert!((d.at(edge - 1, 60) - 1500.0).abs() < 0.05);
            assert!((d.at(159, 119) - 1500.0).abs() < 0.05);
            assert_eq!(d.valid_count(), 160 * 120 - 5 * 120);
            match (i, &f.color) {
                (3, None) => assert!(f.color_time_s.is_none()),
                (3, Some(_)) => panic!("depth frame 3 has no colour partner"),
                (_, None) => panic!("depth frame {i} lost its colour"),
                (_, Some(img)) => {
                    assert_eq!(img.dimensions(), (320, 240));
                    // The marker names the colour frame: its stamp (4 ms after depth's)
                    // paired it, not its bag time (25 ms after, nearer the next depth frame).
                    assert_eq!(img.get_pixel(2, 2).0, [10 * (i as u8 + 1), 200, 50]);
                    assert_eq!(img.get_pixel(140, 120).0, [200, 20, 20]);
                    assert_eq!(img.get_pixel(319, 239).0, [30, 60, 90]);
                    let ct = f.color_time_s.unwrap();
                    assert!((ct - (t + 0.004)).abs() < 1e-6, "{ct}");
                }
            }
        }
        assert!(rec.next_frame().is_none());
        let w = rec.warnings();
        assert!(
            w.iter()
                .any(|w| w.contains("1 depth frames have no colour")),
            "{w:?}"
        );
    }

    #[test]
    fn lz4_fixture_reads_calibration_depth_and_paired_colour() {
        let rec = open(&fixture(LZ4)).unwrap();
        assert_eq!(rec.header().source, "Intel RealSense D455 .bag");
        assert!(rec.chunks.iter().all(|c| c.compression == Compression::Lz4));
        assert!(rec.chunks.len() > 1);
        check_fixture(LZ4, "Inverse Brown Conrady taken as OpenCV's");
    }

    #[test]
    fn bz2_fixture_reads_the_same_scene() {
        let rec = open(&fixture(BZ2)).unwrap();
        assert_eq!(rec.header().source, "Intel RealSense D435 .bag");
        assert!(rec.chunks.iter().all(|c| c.compression == Compression::Bz2));
        check_fixture(BZ2, "librealsense");
    }

    #[test]
    fn recording_open_reads_a_bag() {
        let rec = crate::io::recording::open(&fixture(LZ4), None).unwrap();
        assert_eq!(rec.header().frames_hint, Some(5));
        assert!(rec.header().source.contains("RealSense"));
    }

    #[test]
    fn the_modified_brown_model_is_measured_against_opencv() {
        // A D455 colour lens at 640x480: the models differ by far less than a pixel.
        let k = Intrinsics {
            width: 640,
            height: 480,
            fx: 378.8,
            fy: 378.4,
            cx: 312.0,
            cy: 246.2,
        };
        let e = modified_brown_error_px(&[-0.055, 0.068, -0.00074, 0.0007, -0.0216], &k);
        assert!(e > 1e-4 && e < 0.02, "{e}");
        // Without tangential terms the two are one model.
        assert!(modified_brown_error_px(&[-0.055, 0.068, 0.0, 0.0, -0.0216], &k) < 1e-12);
        let info = |model: &str, d: Vec<f64>| CameraInfo {
            width: 640,
            height: 480,
            model: model.to_string(),
            d,
            k: [378.8, 0.0, 312.0, 0.0, 378.4, 246.2, 0.0, 0.0, 1.0],
        };
        let (d, note) =
            opencv_distortion(&info("Brown Conrady", vec![0.1, 0.0, 0.0, 0.0, 0.0]), &k).unwrap();
        assert_eq!((d[0], note), (0.1, None));
        let e = opencv_distortion(&info("Kannala Brandt4", vec![0.1, 0.0, 0.0, 0.0]), &k);
        assert!(e.unwrap_err().to_string().contains("Kannala Brandt4"));
        let (d, _) = opencv_distortion(&info("Kannala Brandt4", vec![0.0; 4]), &k).unwrap();
        assert_eq!(d, [0.0; 5]);
    }

    #[test]
    fn yuyv_and_bgra_decode_to_rgb() {
        let data = [235, 128, 16, 128, 81, 90, 81, 240];
        let img = ImageMsg {
            width: 4,
            height: 1,
            encoding: "yuyv".into(),
            big_endian: false,
            step: 8,
            data: &data,
            depth_units: None,
        };
        let rgb = decode_color(&img).unwrap();
        assert_eq!(rgb.get_pixel(0, 0).0, [255, 255, 255]);
        assert_eq!(rgb.get_pixel(1, 0).0, [0, 0, 0]);
        // BT.601 red (Y 81, U 90, V 240) comes back red.
        let r = rgb.get_pixel(2, 0).0;
        assert!(r[0] > 250 && r[1] < 5 && r[2] < 5, "{r:?}");
        let data = [1, 2, 3, 4];
        let img = ImageMsg {
            width: 1,
            height: 1,
            encoding: "bgra8".into(),
            big_endian: false,
            step: 4,
            data: &data,
            depth_units: None,
        };
        assert_eq!(decode_color(&img).unwrap().get_pixel(0, 0).0, [3, 2, 1]);
    }

    #[test]
    fn a_truncated_bag_is_an_error_naming_the_file() {
        let bytes = std::fs::read(fixture(LZ4)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.bag");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = format!("{:#}", open(&path).err().unwrap());
        assert!(e.contains("cut.bag") && e.contains("truncated"), "{e}");
        // Every cut, in a chunk, between records, inside the index: an error, never a panic.
        for n in (0..bytes.len())
            .step_by(61)
            .chain(bytes.len() - 40..bytes.len())
        {
            std::fs::write(&path, &bytes[..n]).unwrap();
            let e = format!("{:#}", open(&path).err().expect("a cut bag opened"));
            assert!(e.contains("cut.bag"), "{n}: {e}");
        }
    }

    #[test]
    fn damaged_bytes_never_panic() {
        let bytes = std::fs::read(fixture(BZ2)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("damaged.bag");
        for at in (0..bytes.len()).step_by(37) {
            let mut b = bytes.clone();
            b[at] ^= 0x5A;
            std::fs::write(&path, &b).unwrap();
            if let Ok(mut rec) = open(&path) {
                for f in read_all(&mut rec) {
                    if let Err(e) = f {
                        assert!(format!("{e:#}").contains("damaged.bag"));
                    }
                }
            }
        }
    }

    // A minimal ROS1 bag writer (uncompressed chunk), for layouts the fixtures do not have.

    fn field(name: &str, value: &[u8]) -> Vec<u8> {
        let mut f = ((name.len() + 1 + value.len()) as u32)
            .to_le_bytes()
            .to_vec();
        f.extend(name.as_bytes());
        f.push(b'=');
        f.extend(value);
        f
    }

    fn record(fields: &[Vec<u8>], data: &[u8]) -> Vec<u8> {
        let h = fields.concat();
        let mut r = (h.len() as u32).to_le_bytes().to_vec();
        r.extend(h);
        r.extend((data.len() as u32).to_le_bytes());
        r.extend(data);
        r
    }

    fn ros_str(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend(s.as_bytes());
        v
    }

    fn ros_header_bytes(stamp_ns: u64) -> Vec<u8> {
        let mut v = 0u32.to_le_bytes().to_vec();
        v.extend(((stamp_ns / 1_000_000_000) as u32).to_le_bytes());
        v.extend(((stamp_ns % 1_000_000_000) as u32).to_le_bytes());
        v.extend(ros_str("0"));
        v
    }

    fn image_msg(stamp_ns: u64, w: u32, h: u32, encoding: &str, pixels: &[u8]) -> Vec<u8> {
        let mut v = ros_header_bytes(stamp_ns);
        v.extend(h.to_le_bytes());
        v.extend(w.to_le_bytes());
        v.extend(ros_str(encoding));
        v.push(0);
        v.extend(((pixels.len() as u32) / h.max(1)).to_le_bytes());
        v.extend((pixels.len() as u32).to_le_bytes());
        v.extend(pixels);
        v
    }

    fn depth_msg(stamp_ns: u64, w: u32, h: u32, count: u16) -> Vec<u8> {
        let px: Vec<u8> = (0..w * h).flat_map(|_| count.to_le_bytes()).collect();
        image_msg(stamp_ns, w, h, "mono16", &px)
    }

    fn camera_info_msg(w: u32, h: u32, fx: f64, model: &str, d: &[f64]) -> Vec<u8> {
        let mut v = ros_header_bytes(0);
        v.extend(h.to_le_bytes());
        v.extend(w.to_le_bytes());
        v.extend(ros_str(model));
        v.extend((d.len() as u32).to_le_bytes());
        d.iter().for_each(|x| v.extend(x.to_le_bytes()));
        let k = [
            fx,
            0.0,
            w as f64 / 2.0,
            0.0,
            fx,
            h as f64 / 2.0,
            0.0,
            0.0,
            1.0,
        ];
        k.iter()
            .chain(&[0.0; 21])
            .for_each(|x| v.extend(x.to_le_bytes()));
        v.extend([0u8; 25]);
        v
    }

    fn transform_msg(t: [f64; 3]) -> Vec<u8> {
        t.iter()
            .chain(&[0.0, 0.0, 0.0, 1.0])
            .flat_map(|x| x.to_le_bytes())
            .collect()
    }

    #[derive(Default)]
    struct Synth {
        conns: Vec<(String, String)>,
        msgs: Vec<(u32, u64, Vec<u8>)>,
    }

    impl Synth {
        fn put(&mut self, topic: &str, ty: &str, time_ns: u64, data: Vec<u8>) {
            let conn = match self.conns.iter().position(|c| c.0 == topic) {
                Some(i) => i,
                None => {
                    self.conns.push((topic.to_string(), ty.to_string()));
                    self.conns.len() - 1
                }
            } as u32;
            self.msgs.push((conn, time_ns, data));
        }

        fn conn_record(&self, i: usize) -> Vec<u8> {
            let (topic, ty) = &self.conns[i];
            let ch = [
                field("topic", topic.as_bytes()),
                field("type", ty.as_bytes()),
                field("md5sum", b"*"),
                field("message_definition", b""),
            ]
            .concat();
            record(
                &[
                    field("op", &[OP_CONNECTION]),
                    field("conn", &(i as u32).to_le_bytes()),
                    field("topic", topic.as_bytes()),
                ],
                &ch,
            )
        }

        fn bytes(&self) -> Vec<u8> {
            let mut body = Vec::new();
            for i in 0..self.conns.len() {
                body.extend(self.conn_record(i));
            }
            for (conn, t, data) in &self.msgs {
                let time = ((t / 1_000_000_000) | ((t % 1_000_000_000) << 32)).to_le_bytes();
                body.extend(record(
                    &[
                        field("op", &[OP_MESSAGE]),
                        field("conn", &conn.to_le_bytes()),
                        field("time", &time),
                    ],
                    data,
                ));
            }
            let chunk = record(
                &[
                    field("op", &[OP_CHUNK]),
                    field("compression", b"none"),
                    field("size", &(body.len() as u32).to_le_bytes()),
                ],
                &body,
            );
            let bag_header = |index_pos: u64| {
                record(
                    &[
                        field("op", &[OP_BAG_HEADER]),
                        field("index_pos", &index_pos.to_le_bytes()),
                        field("conn_count", &(self.conns.len() as u32).to_le_bytes()),
                        field("chunk_count", &1u32.to_le_bytes()),
                    ],
                    &[],
                )
            };
            let chunk_pos = (MAGIC.len() + bag_header(0).len()) as u64;
            let index_pos = chunk_pos + chunk.len() as u64;
            let mut out = MAGIC.to_vec();
            out.extend(bag_header(index_pos));
            out.extend(chunk);
            for i in 0..self.conns.len() {
                out.extend(self.conn_record(i));
            }
            out.extend(record(
                &[
                    field("op", &[OP_CHUNK_INFO]),
                    field("ver", &1u32.to_le_bytes()),
                    field("chunk_pos", &chunk_pos.to_le_bytes()),
                    field("start_time", &[0; 8]),
                    field("end_time", &[0; 8]),
                    field("count", &0u32.to_le_bytes()),
                ],
                &[],
            ));
            out
        }

        fn write(&self, dir: &Path, name: &str) -> PathBuf {
            let p = dir.join(name);
            std::fs::write(&p, self.bytes()).unwrap();
            p
        }
    }

    const DEPTH: &str = "/device_0/sensor_0/Depth_0";
    const COLOR: &str = "/device_0/sensor_1/Color_0";

    /// Depth 8x6 at 1 mm, `n` frames at 30 fps, with its camera_info.
    fn depth_bag(n: u64, info: Option<Vec<u8>>) -> Synth {
        let mut s = Synth::default();
        if let Some(info) = info {
            s.put(
                &format!("{DEPTH}/info/camera_info"),
                "sensor_msgs/CameraInfo",
                0,
                info,
            );
        }
        s.put(
            "/device_0/sensor_0/option/Depth Units/value",
            "std_msgs/Float32",
            0,
            0.001f32.to_le_bytes().to_vec(),
        );
        for i in 0..n {
            let t = 5_000_000_000 + i * 33_333_333;
            s.put(
                &format!("{DEPTH}/image/data"),
                "sensor_msgs/Image",
                t,
                depth_msg(t, 8, 6, 1000 + i as u16),
            );
        }
        s
    }

    #[test]
    fn a_bag_without_depth_or_its_camera_info_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Synth::default();
        s.put(
            &format!("{COLOR}/image/data"),
            "sensor_msgs/Image",
            1,
            image_msg(1, 2, 2, "rgb8", &[0; 12]),
        );
        let e = format!(
            "{:#}",
            open(&s.write(dir.path(), "colour_only.bag")).err().unwrap()
        );
        assert!(
            e.contains("colour_only.bag") && e.contains("no depth stream"),
            "{e}"
        );
        assert!(e.contains("Color_0/image/data"), "{e}");

        let p = depth_bag(2, None).write(dir.path(), "no_info.bag");
        let e = format!("{:#}", open(&p).err().unwrap());
        assert!(
            e.contains("no_info.bag") && e.contains("no camera_info"),
            "{e}"
        );
    }

    #[test]
    fn impossible_intrinsics_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = depth_bag(
            1,
            Some(camera_info_msg(8, 6, 0.0, "Brown Conrady", &[0.0; 5])),
        )
        .write(dir.path(), "fx0.bag");
        let e = format!("{:#}", open(&p).err().unwrap());
        assert!(e.contains("fx0.bag") && e.contains("fx 0"), "{e}");
        let p = depth_bag(
            1,
            Some(camera_info_msg(0, 6, 5.0, "Brown Conrady", &[0.0; 5])),
        )
        .write(dir.path(), "w0.bag");
        let e = format!("{:#}", open(&p).err().unwrap());
        assert!(e.contains("w0.bag") && e.contains("0x6"), "{e}");
    }

    #[test]
    fn an_undecodable_frame_is_skipped_and_reading_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = depth_bag(3, Some(camera_info_msg(8, 6, 5.0, "None", &[])));
        // Frame 1's pixels are cut short of what its data length says.
        let image = s
            .conns
            .iter()
            .position(|c| c.0.ends_with("image/data"))
            .unwrap() as u32;
        let bad = s.msgs.iter_mut().filter(|m| m.0 == image).nth(1).unwrap();
        bad.2.truncate(bad.2.len() - 10);
        let mut rec = open(&s.write(dir.path(), "bad_frame.bag")).unwrap();
        assert_eq!(rec.header().depth.depth_unit_mm, 1.0);
        assert!(rec.header().color.is_none());
        let f = read_all(&mut rec);
        assert_eq!(f.len(), 3);
        assert_eq!(f[0].as_ref().unwrap().depth.at(3, 3), 1000.0);
        let e = format!("{:#}", f[1].as_ref().err().unwrap());
        assert!(
            e.contains("bad_frame.bag") && e.contains("depth frame 1"),
            "{e}"
        );
        assert_eq!(f[2].as_ref().unwrap().depth.at(3, 3), 1002.0);
    }

    #[test]
    fn colour_through_the_depth_camera_is_registered() {
        let dir = tempfile::tempdir().unwrap();
        let info = camera_info_msg(8, 6, 5.0, "Brown Conrady", &[0.0; 5]);
        let mut s = depth_bag(2, Some(info.clone()));
        s.put(
            &format!("{COLOR}/info/camera_info"),
            "sensor_msgs/CameraInfo",
            0,
            info,
        );
        s.put(
            &format!("{DEPTH}/tf/0"),
            "geometry_msgs/Transform",
            0,
            transform_msg([0.0; 3]),
        );
        s.put(
            &format!("{COLOR}/tf/0"),
            "geometry_msgs/Transform",
            0,
            transform_msg([0.0; 3]),
        );
        for i in 0..2u64 {
            let t = 5_000_000_000 + i * 33_333_333 + 1_000_000;
            s.put(
                &format!("{COLOR}/image/data"),
                "sensor_msgs/Image",
                t,
                image_msg(t, 8, 6, "rgb8", &[7; 144]),
            );
        }
        let mut rec = open(&s.write(dir.path(), "registered.bag")).unwrap();
        assert!(rec.header().color.is_none());
        assert!(rec.header().calibration_source.contains("registered"));
        let f = read_all(&mut rec);
        assert!(f.iter().all(|f| f.as_ref().unwrap().color.is_some()));

        // A 20 mm baseline makes it a camera of its own.
        let mut s = depth_bag(
            1,
            Some(camera_info_msg(8, 6, 5.0, "Brown Conrady", &[0.0; 5])),
        );
        s.put(
            &format!("{COLOR}/info/camera_info"),
            "sensor_msgs/CameraInfo",
            0,
            camera_info_msg(8, 6, 5.0, "Brown Conrady", &[0.0; 5]),
        );
        s.put(
            &format!("{COLOR}/tf/0"),
            "geometry_msgs/Transform",
            0,
            transform_msg([0.02, 0.0, 0.0]),
        );
        s.put(
            &format!("{COLOR}/image/data"),
            "sensor_msgs/Image",
            5_000_000_000,
            image_msg(5_000_000_000, 8, 6, "rgb8", &[7; 144]),
        );
        let rec = open(&s.write(dir.path(), "apart.bag")).unwrap();
        let m = rec
            .header()
            .color
            .as_ref()
            .unwrap()
            .camera_from_world
            .unwrap();
        assert!((m[(0, 3)] - 20.0).abs() < 1e-9, "{m}");
    }

    #[test]
    fn stamps_on_different_clocks_fall_back_to_bag_time() {
        let dir = tempfile::tempdir().unwrap();
        let info = camera_info_msg(8, 6, 5.0, "None", &[]);
        let mut s = depth_bag(2, Some(info.clone()));
        s.put(
            &format!("{COLOR}/info/camera_info"),
            "sensor_msgs/CameraInfo",
            0,
            camera_info_msg(4, 2, 3.0, "None", &[]),
        );
        for i in 0..2u64 {
            // The colour stamps are on a clock 1000 s away; the bag times are 2 ms apart.
            let t = 5_000_000_000 + i * 33_333_333 + 2_000_000;
            s.put(
                &format!("{COLOR}/image/data"),
                "sensor_msgs/Image",
                t,
                image_msg(t + 1_000_000_000_000, 4, 2, "rgb8", &[9; 24]),
            );
        }
        let mut rec = open(&s.write(dir.path(), "clocks.bag")).unwrap();
        assert!(
            rec.warnings()
                .iter()
                .any(|w| w.contains("different clocks"))
        );
        let f = read_all(&mut rec);
        assert!(f.iter().all(|f| f.as_ref().unwrap().color.is_some()));
    }
}
