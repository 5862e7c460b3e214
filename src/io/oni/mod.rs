//! OpenNI `.oni` recordings (magic `NI10`): what OpenNI 1.x's recorder and OpenNI2's `Recorder`
//! write for Asus Xtion, PrimeSense Carmine and Kinect v1 devices, and what old datasets of them
//! come as.
//!
//! Read here in pure Rust rather than played back through OpenNI2: its file driver replays a
//! recording on the wall clock from a thread of its own and, with Debian's libopenni2, reports an
//! `.oni`'s frames but never delivers one. The layout is OpenNI's own (the player and data records
//! of OpenNI2's OniFile driver): a file header, then records, each a `NIR\0` header (type, node
//! id, the size of its fields, the size of its payload, where the record it undoes lies), its
//! fields, then its payload. A node-added record names a stream and its codec, property records
//! give its video mode, pixel format and camera, a new-data record is one frame (timestamp in
//! microseconds, frame number, the compressed frame as payload).
//!
//! Opening walks every record header once, seeking past the frames, so that every frame's
//! timestamp is known (depth and colour are paired on them) before any frame is decoded; frames
//! are then read one at a time, as a recording can be far larger than memory. The recorder writes
//! its end record and seek tables only when it is closed, so a recording interrupted or cut short
//! keeps the frames it holds, the cut frame counted unreadable; a record header that is not one
//! is an error, since nothing after it can be found.
//!
//! Calibration: an `.oni` carries no lens model. The depth camera's pinhole comes from the field
//! of view the recorder stored (`xnFOV`), else from PrimeSense's zero-plane distance and pixel
//! size (`ZPD`, `ZPPS`, turned into a field of view as PrimeSense's driver does), else from
//! OpenNI 1.0's real-world translation data, else it is PrimeSense's nominal 58 x 45 degree depth
//! camera; `calibration_source` says which. Nor does the file say whether depth was registered to
//! colour: colour is taken to be seen from the depth camera (as `--live openni2` takes an
//! unregistered device), through a pinhole of its own field of view when its size differs.
//! OpenNI2's recorder restarts each stream's clock at that stream's first recorded frame, and
//! the pairing can only follow those clocks.

use anyhow::{Context, Result, anyhow, bail};
use image::RgbImage;
use nalgebra::Matrix4;
use std::collections::HashMap;
use std::fmt::Display;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;
use crate::io::recording::{RecordedFrame, Recording, RecordingHeader};
use crate::io::tum::{Stamped, associate};

mod codecs;
mod records;
pub use codecs::*;
use records::*;

/// The file header's first four bytes.
pub const MAGIC: &[u8; 4] = b"NI10";
/// `NIR\0`, read little-endian: the start of every record.
const RECORD_MAGIC: u32 = 0x0052_494E;
/// Magic, version (major u8, minor u8, maintenance u16, build u32), the largest timestamp
/// (u64), the largest node id (u32).
const FILE_HEADER_LEN: u64 = 24;

const REC_NODE_ADDED_1_0_0_4: u32 = 0x02;
const REC_INT_PROPERTY: u32 = 0x03;
const REC_REAL_PROPERTY: u32 = 0x04;
const REC_STRING_PROPERTY: u32 = 0x05;
const REC_GENERAL_PROPERTY: u32 = 0x06;
const REC_NODE_REMOVED: u32 = 0x07;
const REC_NODE_DATA_BEGIN: u32 = 0x08;
const REC_NODE_STATE_READY: u32 = 0x09;
const REC_NEW_DATA: u32 = 0x0A;
const REC_END: u32 = 0x0B;
const REC_NODE_ADDED_1_0_0_5: u32 = 0x0C;
const REC_NODE_ADDED: u32 = 0x0D;
const REC_SEEK_TABLE: u32 = 0x0E;

/// OpenNI's production node types that this reader looks at.
const NODE_DEPTH: u32 = 2;
const NODE_IMAGE: u32 = 3;

/// The oldest format OpenNI reads, the first with 64-bit file positions (record headers of 28
/// bytes instead of 24), and the newest any recorder writes.
const OLDEST: (u8, u8, u16, u32) = (1, 0, 0, 4);
const FIRST_64BIT: (u8, u8, u16, u32) = (1, 0, 1, 0);
const NEWEST: (u8, u8, u16, u32) = (1, 0, 1, 0);

/// A record's fields are a name and a few values; property blobs (PrimeSense's shift-to-depth
/// tables) are tens of kilobytes. A larger claim is a damaged size, refused before allocating.
const MAX_FIELDS: u64 = 16 << 20;
/// The largest frame accepted (a 4096x4096 RGB frame is 48 MiB).
const MAX_FRAME: u64 = 256 << 20;
/// Largest image side accepted (no OpenNI device comes near).
const MAX_SIDE: u32 = 16_384;
/// PrimeSense's published depth field of view (Carmine 1.08, Xtion Pro Live), for recordings
/// that store no camera.
const NOMINAL_HFOV_DEG: f64 = 58.0;
const NOMINAL_VFOV_DEG: f64 = 45.0;
/// PrimeSense's driver states its zero-plane pixel size for the 1280x960 sensor.
const SENSOR_WIDTH: f64 = 1280.0;
const SENSOR_HEIGHT: f64 = 960.0;
/// The rate of OpenNI devices, for a colour stream that states none and has too few frames to
/// measure one.
const DEFAULT_FPS: f64 = 30.0;

/// An OpenNI `.oni` recording read frame by frame through [`Recording`].
pub struct OniRecording {
    file: OniFile,
    header: RecordingHeader,
    /// The depth stream's frame rate (its video mode's, else from its timestamps).
    rate_hz: f64,
    depth: Vec<FrameRef>,
    color: Vec<FrameRef>,
    /// For each depth frame, the colour frame paired with it.
    pairs: Vec<Option<usize>>,
    next: usize,
    warnings: Vec<String>,
}

impl OniRecording {
    /// The depth stream's frame rate: its video mode's, else the timestamps' usual gap.
    pub fn frame_rate_hz(&self) -> f64 {
        self.rate_hz
    }
}

/// Opens `path` and walks its records; frames are decoded later, one at a time.
pub fn open(path: &Path) -> Result<OniRecording> {
    let f = File::open(path).map_err(|e| anyhow!("cannot open {}: {e}", path.display()))?;
    let len = f
        .metadata()
        .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?
        .len();
    open_source(Box::new(f), len, path)
}

/// A recording held in memory, named `name` in messages: the same reading as [`open`]'s.
pub fn from_bytes(bytes: Vec<u8>, name: &Path) -> Result<OniRecording> {
    let (source, len) = crate::io::in_memory(bytes);
    open_source(source, len, name)
}

fn open_source(source: Box<dyn crate::io::Source>, len: u64, path: &Path) -> Result<OniRecording> {
    let mut file = OniFile {
        path: path.to_path_buf(),
        file: BufReader::with_capacity(1 << 16, source),
        len,
        pos: 0,
    };
    if len < FILE_HEADER_LEN {
        return Err(file.err(format!(
            "truncated: {len} bytes, shorter than an OpenNI file header ({FILE_HEADER_LEN})"
        )));
    }
    let head = file.read_at(0, FILE_HEADER_LEN, "the file header")?;
    if &head[..4] != MAGIC {
        return Err(file.err("not an OpenNI recording (no NI10 magic)"));
    }
    let version = (
        head[4],
        head[5],
        u16::from_le_bytes([head[6], head[7]]),
        u32::from_le_bytes([head[8], head[9], head[10], head[11]]),
    );
    let v_text = format!("{}.{}.{}.{}", version.0, version.1, version.2, version.3);
    if version < OLDEST || version > NEWEST {
        return Err(file.err(format!(
            "OpenNI file format {v_text}, which no OpenNI release reads (1.0.0.4 to 1.0.1.0)"
        )));
    }
    let old32 = version < FIRST_64BIT;
    let scan = walk(&mut file, old32)?;
    build(file, scan, &v_text)
}

/// The stream's field of view and where it came from.
fn field_of_view(node: &Node, width: u32, height: u32) -> (f64, f64, String) {
    let deg = |h: f64, v: f64| format!("{:.2} x {:.2} degrees", h.to_degrees(), v.to_degrees());
    let plausible = |h: f64, v: f64| Intrinsics::from_fov(width, height, h, v).is_some();
    if let Some((h, v)) = node.fov.filter(|&(h, v)| plausible(h, v)) {
        return (
            h,
            v,
            format!("the recording's field of view (xnFOV: {})", deg(h, v)),
        );
    }
    if let (Some(zpd), Some(zpps)) = (node.zpd, node.zpps) {
        let zpd = zpd as f64;
        let h = 2.0 * (zpps * SENSOR_WIDTH / 2.0 / zpd).atan();
        let v = 2.0 * (zpps * SENSOR_HEIGHT / 2.0 / zpd).atan();
        if plausible(h, v) {
            return (
                h,
                v,
                format!(
                    "the recording's zero-plane distance and pixel size (ZPD {zpd} mm, ZPPS \
                     {zpps} mm, a field of view of {} as PrimeSense's driver derives it)",
                    deg(h, v)
                ),
            );
        }
    }
    if let Some([distance, pixel, ratio]) = node.real_world {
        let h = 2.0 * (pixel * ratio * width as f64 / 2.0 / distance).atan();
        let v = 2.0 * (pixel * ratio * height as f64 / 2.0 / distance).atan();
        if plausible(h, v) {
            return (
                h,
                v,
                format!(
                    "the recording's real-world translation data (OpenNI 1.0: zero plane at \
                     {distance} mm, a field of view of {})",
                    deg(h, v)
                ),
            );
        }
    }
    let (h, v) = (NOMINAL_HFOV_DEG.to_radians(), NOMINAL_VFOV_DEG.to_radians());
    (
        h,
        v,
        "none in the recording (no xnFOV, ZPD or ZPPS): PrimeSense's nominal 58 x 45 degree \
         depth field of view"
            .to_string(),
    )
}

fn frame_period_s(fps: u32, times: &[f64]) -> f64 {
    if (1..=1000).contains(&fps) {
        return 1.0 / fps as f64;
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

/// Whether this reader decodes a colour stream of this codec and pixel format.
fn color_readable(codec: Codec, format: PixelFormat) -> std::result::Result<(), String> {
    let ok = match codec {
        Codec::Uncompressed => matches!(
            format,
            PixelFormat::Rgb888 | PixelFormat::Yuv422 | PixelFormat::Yuyv | PixelFormat::Gray8
        ),
        Codec::Jpeg => matches!(
            format,
            PixelFormat::Rgb888 | PixelFormat::Gray8 | PixelFormat::Jpeg
        ),
        _ => false,
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "its frames are {} in codec {}, which this reader does not decode (it reads RGB888, \
             YUV422, YUYV and GRAY8 uncompressed, and JPEG)",
            format.name(),
            codec.name()
        ))
    }
}

fn build(file: OniFile, scan: Scan, version: &str) -> Result<OniRecording> {
    let mut warnings = Vec::new();
    let depth = read_depth_stream(&file, &scan)?;
    let (w, h, fps) = (depth.width, depth.height, depth.fps);
    let color_node = readable_color_node(&file, &scan, &mut warnings);
    let color_frames = if color_node.is_some() {
        scan.color_frames.clone()
    } else {
        Vec::new()
    };
    let mut color_cal = None;
    let mut color_text = ", no colour".to_string();
    let mut pairs = vec![None; scan.depth_frames.len()];
    if let Some(c) = &color_node {
        let (cw, ch, cfps) = c.mode.unwrap_or((w, h, 0));
        color_text = format!(
            ", colour '{}' {cw}x{ch} {} ({})",
            c.name,
            c.format().name(),
            c.codec.name()
        );
        color_cal = calibrate_color(c, &depth);
        pairs = pair_color(&scan.depth_frames, &color_frames, cfps);
        warn_unpaired(&file, &pairs, color_frames.len(), &mut warnings);
    }
    if let Some(at) = scan.cut_at {
        warnings.push(format!(
            "{}: the recording stops at byte {at} without OpenNI's end record (cut short, or its \
             recorder was never closed): the frames before are read",
            file.path.display()
        ));
    }
    let device = depth
        .node
        .device
        .as_ref()
        .map(|d| format!(" of {d}"))
        .unwrap_or_default();
    let mut calibration_source =
        format!("{}, as a pinhole without lens distortion", depth.fov_source);
    if color_node.is_some() {
        calibration_source.push_str(
            "; colour taken to be seen from the depth camera (an .oni does not say whether the \
             device registered them)",
        );
    }
    let header = RecordingHeader {
        depth: depth.calibration,
        color: color_cal,
        frames_hint: Some(scan.depth_frames.len()),
        source: format!(
            "OpenNI .oni (format {version}{device}): depth '{}' {w}x{h} at {fps} fps ({}){color_text}",
            depth.node.name,
            depth.node.codec.name()
        ),
        calibration_source,
    };
    let depth_times: Vec<f64> = scan
        .depth_frames
        .iter()
        .filter_map(|f| f.time_s())
        .collect();
    let rate_hz = 1.0 / frame_period_s(fps, &depth_times);
    Ok(OniRecording {
        file,
        header,
        rate_hz,
        depth: scan.depth_frames,
        color: color_frames,
        pairs,
        next: 0,
        warnings,
    })
}

/// The depth stream's node as its first frame saw it, its video mode and its pinhole.
struct DepthStream {
    node: Node,
    width: u32,
    height: u32,
    fps: u32,
    /// The field of view (radians), which a colour stream of another size that states none
    /// borrows.
    hfov: f64,
    vfov: f64,
    fov_source: String,
    calibration: Calibration,
}

/// The depth stream, refused when it is missing, in a codec or unit this reader does not
/// decode, or without a usable video mode: there is nothing to track without it.
fn read_depth_stream(file: &OniFile, scan: &Scan) -> Result<DepthStream> {
    let depth_node = find_depth_node(file, scan)?;
    let Some((w, h, fps)) = depth_node.mode else {
        return Err(file.err(format!(
            "depth stream '{}' has no video mode (no xnMapOutputMode before its first frame)",
            depth_node.name
        )));
    };
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
        return Err(file.err(format!(
            "depth stream '{}' records an impossible video mode of {w}x{h}",
            depth_node.name
        )));
    }
    let unit_mm = match depth_node.format() {
        PixelFormat::Depth1Mm => 1.0,
        PixelFormat::Depth100Um => 0.1,
        other => {
            return Err(file.err(format!(
                "depth stream '{}' holds {}, not millimetres or 100 um (the sensor's raw shift \
                 values are not converted)",
                depth_node.name,
                other.name()
            )));
        }
    };
    let (hfov, vfov, fov_source) = field_of_view(&depth_node, w, h);
    let Some(k) = Intrinsics::from_fov(w, h, hfov, vfov) else {
        return Err(file.err("no usable depth field of view"));
    };
    let mut calibration = Calibration::new(k);
    calibration.depth_unit_mm = unit_mm;
    Ok(DepthStream {
        node: depth_node,
        width: w,
        height: h,
        fps,
        hfov,
        vfov,
        fov_source,
        calibration,
    })
}

/// The depth node with its properties at its first frame, if its codec is one this reader
/// decodes.
fn find_depth_node(file: &OniFile, scan: &Scan) -> Result<Node> {
    let Some(di) = scan.depth else {
        let held: Vec<String> = scan
            .nodes
            .iter()
            .map(|n| format!("'{}' (node type {})", n.name, n.kind))
            .collect();
        return Err(file.err(format!(
            "no depth stream in this OpenNI recording (it holds {})",
            if held.is_empty() {
                "no streams".to_string()
            } else {
                held.join(", ")
            }
        )));
    };
    let depth_node = scan
        .depth_at_first
        .clone()
        .unwrap_or_else(|| scan.nodes[di].clone());
    if !matches!(
        depth_node.codec,
        Codec::Uncompressed | Codec::Z16 | Codec::Z16Table
    ) {
        return Err(file.err(format!(
            "depth stream '{}' is stored with codec {}, which this reader does not decode (it \
             reads NONE, 16zP and 16zT)",
            depth_node.name,
            depth_node.codec.name()
        )));
    }
    Ok(depth_node)
}

/// The colour node as its first frame saw it, if this reader decodes it; one it cannot is
/// warned about and left out, since depth alone still tracks.
fn readable_color_node(file: &OniFile, scan: &Scan, warnings: &mut Vec<String>) -> Option<Node> {
    let c = scan.color.map(|ci| {
        scan.color_at_first
            .clone()
            .unwrap_or_else(|| scan.nodes[ci].clone())
    })?;
    let readable = match c.mode {
        Some((cw, ch, _)) if cw > 0 && ch > 0 && cw <= MAX_SIDE && ch <= MAX_SIDE => {
            color_readable(c.codec, c.format())
        }
        Some((cw, ch, _)) => Err(format!("it records an impossible video mode of {cw}x{ch}")),
        None => Err("it has no video mode (no xnMapOutputMode)".to_string()),
    };
    if let Err(why) = readable {
        warnings.push(format!(
            "{}: colour stream '{}' left out: {why}",
            file.path.display(),
            c.name
        ));
        return None;
    }
    Some(c)
}

/// A pinhole of colour's own field of view when its size differs from depth's; of the same
/// size colour is read through the depth camera's calibration (`None`).
fn calibrate_color(c: &Node, depth: &DepthStream) -> Option<Calibration> {
    let (w, h) = (depth.width, depth.height);
    let (cw, ch, _) = c.mode.unwrap_or((w, h, 0));
    if (cw, ch) == (w, h) {
        return None;
    }
    let (chf, cvf, _) = match c.fov {
        Some(_) => field_of_view(c, cw, ch),
        None => (depth.hfov, depth.vfov, String::new()),
    };
    let ck = Intrinsics::from_fov(cw, ch, chf, cvf)?;
    let mut cal = Calibration::new(ck);
    cal.camera_from_world = Some(Matrix4::identity());
    cal.depth_unit_mm = depth.calibration.depth_unit_mm;
    Some(cal)
}

fn warn_unpaired(
    file: &OniFile,
    pairs: &[Option<usize>],
    color_frames: usize,
    warnings: &mut Vec<String>,
) {
    let paired = pairs.iter().flatten().count();
    if paired < color_frames {
        warnings.push(format!(
            "{}: {} colour frames had no depth frame within half a frame period and were \
             left out",
            file.path.display(),
            color_frames - paired
        ));
    }
}

/// For each depth frame, the colour frame within half a colour frame period.
fn pair_color(
    depth_frames: &[FrameRef],
    color_frames: &[FrameRef],
    cfps: u32,
) -> Vec<Option<usize>> {
    let times: Vec<f64> = color_frames.iter().filter_map(|f| f.time_s()).collect();
    let period = frame_period_s(cfps, &times);
    let stamp = |t: f64| Stamped {
        time_s: t,
        path: PathBuf::new(),
    };
    // Depth frames without a timestamp (cut short) stand at -inf, where nothing pairs.
    let depth_stamps: Vec<Stamped> = depth_frames
        .iter()
        .map(|f| stamp(f.time_s().unwrap_or(f64::NEG_INFINITY)))
        .collect();
    let mut color_order: Vec<usize> = (0..color_frames.len()).collect();
    color_order.sort_by(|&a, &b| {
        let t = |i: usize| color_frames[i].time_s().unwrap_or(f64::NEG_INFINITY);
        t(a).total_cmp(&t(b))
    });
    let color_stamps: Vec<Stamped> = color_order
        .iter()
        .map(|&i| stamp(color_frames[i].time_s().unwrap_or(f64::NEG_INFINITY)))
        .collect();
    // Depth in file order may step back in time; associate wants colour sorted only.
    associate(&depth_stamps, &color_stamps, period / 2.0)
        .into_iter()
        .map(|p| p.map(|j| color_order[j]))
        .collect()
}

impl OniRecording {
    fn payload(&mut self, f: &FrameRef) -> Result<Vec<u8>> {
        if f.width == 0 || f.height == 0 || f.width > MAX_SIDE || f.height > MAX_SIDE {
            bail!(
                "the stream's video mode when it was recorded is {}x{}",
                f.width,
                f.height
            );
        }
        let end = f.payload_pos.saturating_add(f.payload_len);
        if end > self.file.len {
            bail!(
                "truncated: the frame runs to byte {end}, past the end of the file ({} bytes)",
                self.file.len
            );
        }
        self.file.read_at(f.payload_pos, f.payload_len, "a frame")
    }

    fn read_depth(&mut self, f: &FrameRef) -> Result<DepthFrame> {
        let data = self.payload(f)?;
        let want = self.header.depth.intrinsics;
        if (f.width, f.height) != (want.width, want.height) {
            bail!(
                "depth of {}x{} (the stream's mode changed), the recording's first frame is {}x{}",
                f.width,
                f.height,
                want.width,
                want.height
            );
        }
        let unit = match f.format {
            PixelFormat::Depth1Mm => 1.0f32,
            PixelFormat::Depth100Um => 0.1,
            other => bail!("depth in {}", other.name()),
        };
        let values = decode_depth_values(f, &data)?;
        DepthFrame::new(
            f.width,
            f.height,
            values.into_iter().map(|v| v as f32 * unit).collect(),
        )
    }
}

impl Recording for OniRecording {
    fn header(&self) -> &RecordingHeader {
        &self.header
    }

    fn next_frame(&mut self) -> Option<Result<RecordedFrame>> {
        let f = *self.depth.get(self.next)?;
        let index = self.next;
        self.next += 1;
        let path = self.file.path.display().to_string();
        let depth = match self.read_depth(&f) {
            Ok(d) => d,
            Err(e) => {
                return Some(Err(anyhow!(
                    "{path}: depth frame {index} (the record at byte {}): {e:#}",
                    f.record_pos
                )));
            }
        };
        let color = self
            .pairs
            .get(index)
            .copied()
            .flatten()
            .and_then(|ci| self.color.get(ci).copied())
            .and_then(|c| {
                let t = c.time_s().unwrap_or(0.0);
                match self.payload(&c).and_then(|data| decode_color(&c, &data)) {
                    Ok(img) => Some((img, t)),
                    Err(e) => {
                        self.warnings.push(format!(
                            "{path}: colour frame at t = {t:.6} s (the record at byte {}): \
                             {e:#}: depth frame {index} kept without colour",
                            c.record_pos
                        ));
                        None
                    }
                }
            });
        Some(Ok(RecordedFrame::new(
            depth,
            f.time_s().unwrap_or(0.0),
            color,
        )))
    }

    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
}

#[cfg(test)]
mod tests;
