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

/// How a stream's frames are stored (the node's codec FourCC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    /// `NONE` (or no codec at all): the frame as the device delivered it.
    Uncompressed,
    /// `16zP`: PrimeSense's 16-bit delta and run-length code.
    Z16,
    /// `16zT`: the same over indices into a table of the values the frame holds, which comes
    /// first (what OpenNI2's recorder writes for depth).
    Z16Table,
    /// `JPEG`: one JPEG image per frame (OpenNI2's recorder for colour, when lossy is allowed).
    Jpeg,
    /// Anything else (OpenNI's `Im8z` among them): named in the error.
    Other([u8; 4]),
}

impl Codec {
    fn from_fourcc(c: [u8; 4]) -> Codec {
        match &c {
            b"NONE" | b"NULL" | [0, 0, 0, 0] => Codec::Uncompressed,
            b"16zP" => Codec::Z16,
            b"16zT" => Codec::Z16Table,
            b"JPEG" => Codec::Jpeg,
            _ => Codec::Other(c),
        }
    }

    /// The FourCC as OpenNI spells it.
    pub fn name(self) -> String {
        match self {
            Codec::Uncompressed => "NONE".into(),
            Codec::Z16 => "16zP".into(),
            Codec::Z16Table => "16zT".into(),
            Codec::Jpeg => "JPEG".into(),
            Codec::Other(c) if c.iter().all(|b| b.is_ascii_graphic()) => {
                String::from_utf8_lossy(&c).into_owned()
            }
            Codec::Other(c) => format!("0x{:08x}", u32::from_le_bytes(c)),
        }
    }
}

/// A stream's pixel format (OpenNI2's `OniPixelFormat`, or OpenNI 1.x's `XnPixelFormat`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Depth1Mm,
    Depth100Um,
    Shift92,
    Shift93,
    Rgb888,
    /// OpenNI's YUV422 is UYVY.
    Yuv422,
    Yuyv,
    Gray8,
    Gray16,
    Jpeg,
    Unknown(u64),
}

impl PixelFormat {
    fn from_oni(v: u64) -> PixelFormat {
        match v {
            100 => PixelFormat::Depth1Mm,
            101 => PixelFormat::Depth100Um,
            102 => PixelFormat::Shift92,
            103 => PixelFormat::Shift93,
            200 => PixelFormat::Rgb888,
            201 => PixelFormat::Yuv422,
            202 => PixelFormat::Gray8,
            203 => PixelFormat::Gray16,
            204 => PixelFormat::Jpeg,
            205 => PixelFormat::Yuyv,
            other => PixelFormat::Unknown(other),
        }
    }

    /// OpenNI 1.x's formats; its depth is always millimetres, whatever the property says.
    fn from_xn(v: u64, depth: bool) -> PixelFormat {
        if depth {
            return PixelFormat::Depth1Mm;
        }
        match v {
            1 => PixelFormat::Rgb888,
            2 => PixelFormat::Yuv422,
            3 => PixelFormat::Gray8,
            4 => PixelFormat::Gray16,
            5 => PixelFormat::Jpeg,
            other => PixelFormat::Unknown(other),
        }
    }

    pub fn name(self) -> String {
        match self {
            PixelFormat::Depth1Mm => "DEPTH_1_MM".into(),
            PixelFormat::Depth100Um => "DEPTH_100_UM".into(),
            PixelFormat::Shift92 => "SHIFT_9_2".into(),
            PixelFormat::Shift93 => "SHIFT_9_3".into(),
            PixelFormat::Rgb888 => "RGB888".into(),
            PixelFormat::Yuv422 => "YUV422".into(),
            PixelFormat::Yuyv => "YUYV".into(),
            PixelFormat::Gray8 => "GRAY8".into(),
            PixelFormat::Gray16 => "GRAY16".into(),
            PixelFormat::Jpeg => "JPEG".into(),
            PixelFormat::Unknown(v) => format!("pixel format {v}"),
        }
    }
}

/// One stream (an OpenNI production node) and the properties recorded for it so far.
#[derive(Debug, Clone)]
struct Node {
    name: String,
    kind: u32,
    codec: Codec,
    /// `xnMapOutputMode`: width, height, frames a second.
    mode: Option<(u32, u32, u32)>,
    oni_format: Option<u64>,
    xn_format: Option<u64>,
    /// `xnFOV`: horizontal and vertical, radians.
    fov: Option<(f64, f64)>,
    /// `ZPD` (mm) and `ZPPS` (mm per sensor pixel at that distance).
    zpd: Option<u64>,
    zpps: Option<f64>,
    /// OpenNI 1.0's `xnRealWorldTranslationData`: zero-plane distance, pixel size there,
    /// source-to-depth pixel ratio.
    real_world: Option<[f64; 3]>,
    /// `oniOriginalDevice`: the device the recorder recorded.
    device: Option<String>,
}

impl Node {
    fn format(&self) -> PixelFormat {
        let depth = self.kind == NODE_DEPTH;
        if let Some(v) = self.oni_format {
            return PixelFormat::from_oni(v);
        }
        if let Some(v) = self.xn_format {
            return PixelFormat::from_xn(v, depth);
        }
        if depth {
            PixelFormat::Depth1Mm
        } else {
            PixelFormat::Rgb888
        }
    }
}

/// Where one frame lies and how to decode it: the stream's mode when it was recorded.
#[derive(Debug, Clone, Copy)]
struct FrameRef {
    record_pos: u64,
    payload_pos: u64,
    payload_len: u64,
    /// `None` when the record was cut before its timestamp.
    time_us: Option<u64>,
    width: u32,
    height: u32,
    format: PixelFormat,
    codec: Codec,
}

impl FrameRef {
    fn time_s(&self) -> Option<f64> {
        self.time_us.map(|t| t as f64 / 1e6)
    }
}

/// The file, read with every position and length checked against its size.
struct OniFile {
    path: PathBuf,
    file: BufReader<File>,
    len: u64,
    /// Where the reader stands, so short forward moves keep the buffer.
    pos: u64,
}

impl OniFile {
    fn err(&self, msg: impl Display) -> anyhow::Error {
        anyhow!("{}: {msg}", self.path.display())
    }

    fn goto(&mut self, pos: u64) -> Result<()> {
        if pos == self.pos {
            return Ok(());
        }
        let moved = match pos.checked_sub(self.pos) {
            Some(ahead) if ahead <= i64::MAX as u64 => self.file.seek_relative(ahead as i64),
            _ => self.file.seek(SeekFrom::Start(pos)).map(|_| ()),
        };
        moved.map_err(|e| self.err(format!("cannot seek to byte {pos}: {e}")))?;
        self.pos = pos;
        Ok(())
    }

    /// `n` bytes at `pos`, which the caller has checked lie inside the file.
    fn read_at(&mut self, pos: u64, n: u64, what: &str) -> Result<Vec<u8>> {
        let end = pos.saturating_add(n);
        if end > self.len {
            return Err(self.err(format!(
                "truncated: {what} runs to byte {end}, past the end of the file ({} bytes)",
                self.len
            )));
        }
        self.goto(pos)?;
        let mut buf = vec![0u8; n as usize];
        if let Err(e) = self.file.read_exact(&mut buf) {
            // Where the reader stands after a failed read is unknown: seek afresh next time.
            self.pos = u64::MAX;
            return Err(self.err(format!("cannot read {what} at byte {pos}: {e}")));
        }
        self.pos = end;
        Ok(buf)
    }
}

/// A checked cursor over one record's fields.
struct Fields<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let left = self.data.len() - self.at;
        if n > left {
            bail!("{what} ({n} bytes) runs past the record's fields ({left} bytes left)");
        }
        let s = &self.data[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }

    fn u32(&mut self, what: &str) -> Result<u32> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self, what: &str) -> Result<u64> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A string as OpenNI writes one: its length with the terminating NUL, then the bytes.
    fn string(&mut self, what: &str) -> Result<String> {
        let n = self.u32(what)? as usize;
        let b = self.take(n, what)?;
        let b = b.split(|&c| c == 0).next().unwrap_or(b);
        Ok(String::from_utf8_lossy(b).into_owned())
    }
}

/// `N` little-endian f64 values, if `data` is exactly that long.
fn f64s<const N: usize>(data: &[u8]) -> Option<[f64; N]> {
    if data.len() != 8 * N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, c) in out.iter_mut().zip(data.chunks_exact(8)) {
        let mut a = [0u8; 8];
        a.copy_from_slice(c);
        *o = f64::from_le_bytes(a);
    }
    Some(out)
}

/// `N` little-endian u32 values, if `data` is exactly that long.
fn u32s<const N: usize>(data: &[u8]) -> Option<[u32; N]> {
    if data.len() != 4 * N {
        return None;
    }
    let mut out = [0u32; N];
    for (o, c) in out.iter_mut().zip(data.chunks_exact(4)) {
        *o = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    Some(out)
}

fn record_name(kind: u32) -> &'static str {
    match kind {
        REC_NODE_ADDED_1_0_0_4 | REC_NODE_ADDED_1_0_0_5 | REC_NODE_ADDED => "node-added",
        REC_INT_PROPERTY | REC_REAL_PROPERTY | REC_STRING_PROPERTY | REC_GENERAL_PROPERTY => {
            "property"
        }
        REC_NODE_REMOVED => "node-removed",
        REC_NODE_DATA_BEGIN => "data-begin",
        REC_NODE_STATE_READY => "state-ready",
        REC_NEW_DATA => "new-data",
        REC_END => "end",
        REC_SEEK_TABLE => "seek-table",
        _ => "unknown",
    }
}

/// What one walk over the record headers found.
#[derive(Default)]
struct Scan {
    nodes: Vec<Node>,
    /// Node id to its entry in `nodes`, while the node is in the recording.
    live: HashMap<u32, usize>,
    depth: Option<usize>,
    color: Option<usize>,
    /// The depth and colour streams' properties when their first frame was recorded.
    depth_at_first: Option<Node>,
    color_at_first: Option<Node>,
    depth_frames: Vec<FrameRef>,
    color_frames: Vec<FrameRef>,
    /// Where the records stopped, when they stop before an end record.
    cut_at: Option<u64>,
}

impl Scan {
    fn node(&mut self, file: &OniFile, id: u32, pos: u64) -> Result<&mut Node> {
        match self.live.get(&id) {
            Some(&i) => Ok(&mut self.nodes[i]),
            None => Err(file.err(format!(
                "the record at byte {pos} belongs to node {id}, which the recording never added \
                 (or removed): damaged"
            ))),
        }
    }

    fn node_added(&mut self, id: u32, kind: u32, old32: bool, fields: &[u8]) -> Result<()> {
        let mut f = Fields {
            data: fields,
            at: 0,
        };
        let name = f.string("the node's name")?;
        let node_kind = f.u32("the node's type")?;
        let codec = f.take(4, "the node's codec")?;
        let codec = Codec::from_fourcc([codec[0], codec[1], codec[2], codec[3]]);
        if kind != REC_NODE_ADDED_1_0_0_4 {
            // Frame count and first and last timestamps; the count is what the recorder
            // patched in when it was closed (u32::MAX if it never was): the walk counts instead.
            f.take(4 + 8 + 8, "the node's frame count and timestamps")?;
        }
        if kind == REC_NODE_ADDED {
            f.take(if old32 { 4 } else { 8 }, "the node's seek table position")?;
        }
        let index = self.nodes.len();
        self.nodes.push(Node {
            name,
            kind: node_kind,
            codec,
            mode: None,
            oni_format: None,
            xn_format: None,
            fov: None,
            zpd: None,
            zpps: None,
            real_world: None,
            device: None,
        });
        self.live.insert(id, index);
        if node_kind == NODE_DEPTH && self.depth.is_none() {
            self.depth = Some(index);
        }
        if node_kind == NODE_IMAGE && self.color.is_none() {
            self.color = Some(index);
        }
        Ok(())
    }

    fn property(
        &mut self,
        file: &OniFile,
        id: u32,
        pos: u64,
        kind: u32,
        fields: &[u8],
    ) -> Result<()> {
        let mut f = Fields {
            data: fields,
            at: 0,
        };
        let (name, data) = (|| -> Result<(String, &[u8])> {
            let name = f.string("the property's name")?;
            let size = f.u32("the property's size")?;
            Ok((
                name.clone(),
                f.take(size as usize, &format!("property {name}"))?,
            ))
        })()
        .map_err(|e| file.err(format!("damaged property record at byte {pos}: {e:#}")))?;
        let word = <[u8; 8]>::try_from(data).ok();
        let int = word
            .filter(|_| kind == REC_INT_PROPERTY)
            .map(u64::from_le_bytes);
        let real = word
            .filter(|_| kind == REC_REAL_PROPERTY)
            .map(f64::from_le_bytes);
        let node = self.node(file, id, pos)?;
        match name.as_str() {
            "xnMapOutputMode" => {
                if let Some([w, h, fps]) = u32s::<3>(data) {
                    node.mode = Some((w, h, fps));
                }
            }
            "oniPixelFormat" => node.oni_format = int.or(node.oni_format),
            "xnPixelFormat" => node.xn_format = int.or(node.xn_format),
            "xnFOV" => {
                if let Some([h, v]) = f64s::<2>(data) {
                    node.fov = Some((h, v));
                }
            }
            "ZPD" => node.zpd = int.or(node.zpd),
            "ZPPS" => node.zpps = real.or(node.zpps),
            "xnRealWorldTranslationData" => node.real_world = f64s::<3>(data).or(node.real_world),
            "oniOriginalDevice" => {
                let s = data.split(|&c| c == 0).next().unwrap_or(data);
                let s = String::from_utf8_lossy(s).trim().to_string();
                if !s.is_empty() {
                    node.device = Some(s);
                }
            }
            _ => {}
        }
        Ok(())
    }
}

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
    let mut file = OniFile {
        path: path.to_path_buf(),
        file: BufReader::with_capacity(1 << 16, f),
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

/// Every record from the file header to the end record (or to where the file stops).
fn walk(file: &mut OniFile, old32: bool) -> Result<Scan> {
    let header_len: u64 = if old32 { 24 } else { 28 };
    let mut scan = Scan::default();
    let mut pos = FILE_HEADER_LEN;
    loop {
        if pos == file.len || file.len - pos < header_len {
            scan.cut_at = Some(pos);
            return Ok(scan);
        }
        let h = file.read_at(pos, header_len, "a record header")?;
        let word = |i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
        if word(0) != RECORD_MAGIC {
            return Err(file.err(format!(
                "damaged: no record at byte {pos} (its bytes {:02x?} are not OpenNI's NIR mark)",
                &h[..4]
            )));
        }
        let (kind, id, fields_size, payload_size) =
            (word(4), word(8), word(12) as u64, word(16) as u64);
        let name = record_name(kind);
        if name == "unknown" {
            return Err(file.err(format!(
                "damaged: the record at byte {pos} has type {kind}, which no OpenNI recorder writes"
            )));
        }
        if fields_size < header_len || fields_size > MAX_FIELDS {
            return Err(file.err(format!(
                "damaged: the {name} record at byte {pos} claims {fields_size} bytes of fields"
            )));
        }
        let fields_end = pos + fields_size;
        let end = fields_end + payload_size;
        let is_frame = kind == REC_NEW_DATA;
        let ours = |scan: &Scan| {
            let i = scan.live.get(&id).copied();
            (
                i.is_some() && i == scan.depth,
                i.is_some() && i == scan.color,
            )
        };
        if fields_end > file.len {
            // Cut inside the record's fields: a depth frame is counted unreadable.
            if is_frame && ours(&scan).0 {
                push_frame(&mut scan, true, pos, fields_end, payload_size, None);
            }
            scan.cut_at = Some(pos);
            return Ok(scan);
        }
        let fields = file.read_at(
            pos + header_len,
            fields_size - header_len,
            "a record's fields",
        )?;
        let damaged =
            |e: anyhow::Error| file.err(format!("damaged {name} record at byte {pos}: {e:#}"));
        match kind {
            REC_NODE_ADDED_1_0_0_4 | REC_NODE_ADDED_1_0_0_5 | REC_NODE_ADDED => {
                scan.node_added(id, kind, old32, &fields).map_err(damaged)?;
            }
            REC_INT_PROPERTY | REC_REAL_PROPERTY | REC_STRING_PROPERTY | REC_GENERAL_PROPERTY => {
                scan.property(file, id, pos, kind, &fields)?;
            }
            REC_NODE_REMOVED => {
                scan.node(file, id, pos)?;
                scan.live.remove(&id);
            }
            REC_NODE_DATA_BEGIN | REC_NODE_STATE_READY | REC_SEEK_TABLE => {}
            REC_NEW_DATA => {
                scan.node(file, id, pos)?;
                let mut f = Fields {
                    data: &fields,
                    at: 0,
                };
                let time = f.u64("the frame's timestamp").map_err(damaged)?;
                f.u32("the frame's number").map_err(damaged)?;
                let (depth, color) = ours(&scan);
                if payload_size > MAX_FRAME && (depth || color) {
                    return Err(file.err(format!(
                        "damaged: the frame at byte {pos} claims {payload_size} bytes"
                    )));
                }
                // A colour frame cut short is left out: the depth frames are the ones counted.
                if depth || (color && end <= file.len) {
                    push_frame(&mut scan, depth, pos, fields_end, payload_size, Some(time));
                }
            }
            REC_END => return Ok(scan),
            _ => unreachable!("record types are checked above"),
        }
        if end > file.len {
            scan.cut_at = Some(pos);
            return Ok(scan);
        }
        pos = end;
    }
}

/// Notes a frame of the depth or colour stream with the stream's mode as it is now.
fn push_frame(
    scan: &mut Scan,
    depth: bool,
    pos: u64,
    payload_pos: u64,
    len: u64,
    time: Option<u64>,
) {
    let Some(i) = (if depth { scan.depth } else { scan.color }) else {
        return;
    };
    let node = scan.nodes[i].clone();
    let (width, height) = node.mode.map_or((0, 0), |m| (m.0, m.1));
    let frame = FrameRef {
        record_pos: pos,
        payload_pos,
        payload_len: len,
        time_us: time,
        width,
        height,
        format: node.format(),
        codec: node.codec,
    };
    if depth {
        scan.depth_at_first.get_or_insert(node);
        scan.depth_frames.push(frame);
    } else {
        scan.color_at_first.get_or_insert(node);
        scan.color_frames.push(frame);
    }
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
    let mut depth_cal = Calibration::new(k);
    depth_cal.depth_unit_mm = unit_mm;

    // The colour stream, if this reader decodes it.
    let mut color_node = scan.color.map(|ci| {
        scan.color_at_first
            .clone()
            .unwrap_or_else(|| scan.nodes[ci].clone())
    });
    if let Some(c) = &color_node {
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
            color_node = None;
        }
    }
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
        if (cw, ch) != (w, h) {
            let (chf, cvf, _) = match c.fov {
                Some(_) => field_of_view(c, cw, ch),
                None => (hfov, vfov, String::new()),
            };
            if let Some(ck) = Intrinsics::from_fov(cw, ch, chf, cvf) {
                let mut cal = Calibration::new(ck);
                cal.camera_from_world = Some(Matrix4::identity());
                cal.depth_unit_mm = unit_mm;
                color_cal = Some(cal);
            }
        }
        let times: Vec<f64> = color_frames.iter().filter_map(|f| f.time_s()).collect();
        let period = frame_period_s(cfps, &times);
        let stamp = |t: f64| Stamped {
            time_s: t,
            path: PathBuf::new(),
        };
        // Depth frames without a timestamp (cut short) stand at -inf, where nothing pairs.
        let depth_stamps: Vec<Stamped> = scan
            .depth_frames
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
        pairs = associate(&depth_stamps, &color_stamps, period / 2.0)
            .into_iter()
            .map(|p| p.map(|j| color_order[j]))
            .collect();
        let paired = pairs.iter().flatten().count();
        if paired < color_frames.len() {
            warnings.push(format!(
                "{}: {} colour frames had no depth frame within half a frame period and were \
                 left out",
                file.path.display(),
                color_frames.len() - paired
            ));
        }
    }
    if let Some(at) = scan.cut_at {
        warnings.push(format!(
            "{}: the recording stops at byte {at} without OpenNI's end record (cut short, or its \
             recorder was never closed): the frames before are read",
            file.path.display()
        ));
    }
    let device = depth_node
        .device
        .as_ref()
        .map(|d| format!(" of {d}"))
        .unwrap_or_default();
    let mut calibration_source = format!("{fov_source}, as a pinhole without lens distortion");
    if color_node.is_some() {
        calibration_source.push_str(
            "; colour taken to be seen from the depth camera (an .oni does not say whether the \
             device registered them)",
        );
    }
    let header = RecordingHeader {
        depth: depth_cal,
        color: color_cal,
        frames_hint: Some(scan.depth_frames.len()),
        source: format!(
            "OpenNI .oni (format {version}{device}): depth '{}' {w}x{h} at {fps} fps ({}){color_text}",
            depth_node.name,
            depth_node.codec.name()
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

/// Decodes PrimeSense's 16-bit code (`16zP`, or `16zT` when `table` maps the decoded indices to
/// values) into exactly `pixels` values.
///
/// The code: the first value as little-endian u16, then bytes. A byte below 0xE0 holds two
/// nibbles, each a step of nibble - 6 downwards from the previous value; a low nibble of 0xD is
/// padding, and one of 0xF means a larger step follows (as after a lone 0xFF): a byte with its
/// top bit set is a step of byte - 192, else it and the next byte are the new value, big-endian.
/// 0xE1..0xFE repeat the last value twice per count above 0xE0.
fn decode_16z(data: &[u8], pixels: usize, table: Option<&[u16]>) -> Result<Vec<u16>> {
    if data.len() < 2 {
        bail!(
            "a 16z frame of {} bytes, shorter than its first value",
            data.len()
        );
    }
    let mut out: Vec<u16> = Vec::with_capacity(pixels);
    let mut value = u16::from_le_bytes([data[0], data[1]]);
    let emit = |out: &mut Vec<u16>, v: u16| -> Result<()> {
        if out.len() >= pixels {
            bail!("the frame decodes to more than its {pixels} pixels");
        }
        let px = match table {
            Some(t) => match t.get(v as usize) {
                Some(&x) => x,
                None => bail!(
                    "pixel {} refers to entry {v} of a {}-entry value table",
                    out.len(),
                    t.len()
                ),
            },
            None => v,
        };
        out.push(px);
        Ok(())
    };
    emit(&mut out, value)?;
    let mut i = 2;
    let byte_at = |i: usize| -> Result<u8> {
        data.get(i)
            .copied()
            .ok_or_else(|| anyhow!("the code stops inside a value ({} bytes)", data.len()))
    };
    while i < data.len() {
        let b = data[i];
        let big_step = if b < 0xE0 {
            let (hi, lo) = (b >> 4, b & 0x0F);
            value = value.wrapping_sub((hi as u16).wrapping_sub(6));
            emit(&mut out, value)?;
            i += 1;
            match lo {
                0x0F => true,
                0x0D => false,
                _ => {
                    value = value.wrapping_sub((lo as u16).wrapping_sub(6));
                    emit(&mut out, value)?;
                    false
                }
            }
        } else if b == 0xFF {
            i += 1;
            true
        } else {
            for _ in 0..(b - 0xE0) {
                emit(&mut out, value)?;
                emit(&mut out, value)?;
            }
            i += 1;
            false
        };
        if big_step {
            let c = byte_at(i)?;
            if c & 0x80 != 0 {
                value = value.wrapping_sub((c as u16).wrapping_sub(192));
                i += 1;
            } else {
                value = u16::from_be_bytes([c, byte_at(i + 1)?]);
                i += 2;
            }
            emit(&mut out, value)?;
        }
    }
    if out.len() != pixels {
        bail!("the frame decodes to {} of its {pixels} pixels", out.len());
    }
    Ok(out)
}

/// The depth values (the sensor's counts) of one frame.
fn decode_depth_values(f: &FrameRef, data: &[u8]) -> Result<Vec<u16>> {
    let pixels = f.width as usize * f.height as usize;
    match f.codec {
        Codec::Uncompressed => {
            if data.len() != pixels * 2 {
                bail!(
                    "{} bytes, a {}x{} 16-bit frame needs {}",
                    data.len(),
                    f.width,
                    f.height,
                    pixels * 2
                );
            }
            Ok(data
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect())
        }
        Codec::Z16 => decode_16z(data, pixels, None),
        Codec::Z16Table => {
            if data.len() < 2 {
                bail!(
                    "a 16zT frame of {} bytes, shorter than its table's size",
                    data.len()
                );
            }
            let n = u16::from_le_bytes([data[0], data[1]]) as usize;
            let Some(table) = data.get(2..2 + 2 * n) else {
                bail!(
                    "a 16zT frame of {} bytes, shorter than its {n}-entry value table",
                    data.len()
                );
            };
            let table: Vec<u16> = table
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            decode_16z(&data[2 + 2 * n..], pixels, Some(&table))
        }
        other => bail!("depth in codec {}", other.name()),
    }
}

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

fn decode_color(f: &FrameRef, data: &[u8]) -> Result<RgbImage> {
    let (w, h) = (f.width, f.height);
    let pixels = w as usize * h as usize;
    let need = |n: usize| {
        if data.len() != n {
            bail!(
                "{} bytes, a {w}x{h} {} frame needs {n}",
                data.len(),
                f.format.name()
            );
        }
        Ok(())
    };
    let img = match (f.codec, f.format) {
        (Codec::Jpeg, _) => {
            let img = image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
                .context("corrupt or truncated JPEG")?
                .to_rgb8();
            if img.dimensions() != (w, h) {
                bail!(
                    "a JPEG of {}x{} in a {w}x{h} stream",
                    img.width(),
                    img.height()
                );
            }
            img
        }
        (_, PixelFormat::Rgb888) => {
            need(pixels * 3)?;
            RgbImage::from_raw(w, h, data.to_vec()).context("RGB888 frame size")?
        }
        (_, PixelFormat::Gray8) => {
            need(pixels)?;
            let rgb = data.iter().flat_map(|&g| [g, g, g]).collect();
            RgbImage::from_raw(w, h, rgb).context("GRAY8 frame size")?
        }
        (_, PixelFormat::Yuv422 | PixelFormat::Yuyv) => {
            if w % 2 != 0 {
                bail!("a {w}x{h} YUV 4:2:2 frame: its width is odd");
            }
            need(pixels * 2)?;
            let uyvy = f.format == PixelFormat::Yuv422;
            let rgb = data
                .chunks_exact(4)
                .flat_map(|q| {
                    let (y0, u, y1, v) = if uyvy {
                        (q[1], q[0], q[3], q[2])
                    } else {
                        (q[0], q[1], q[2], q[3])
                    };
                    let (a, b) = (yuv_to_rgb(y0, u, v), yuv_to_rgb(y1, u, v));
                    [a[0], a[1], a[2], b[0], b[1], b[2]]
                })
                .collect();
            RgbImage::from_raw(w, h, rgb).context("YUV frame size")?
        }
        (codec, format) => bail!("colour {} in codec {}", format.name(), codec.name()),
    };
    Ok(img)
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
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/recordings")
            .join(name)
    }

    const JPEG: &str = "openni2_dummy_jpeg.oni";
    const RGB: &str = "openni2_dummy_rgb.oni";

    fn read_all(rec: &mut OniRecording) -> Vec<Result<RecordedFrame>> {
        std::iter::from_fn(|| rec.next_frame()).collect()
    }

    /// A 16z encoder of our own, using every kind of code the format has (steps packed two to a
    /// byte, runs, one-byte and full values), for the round trips.
    fn encode_16z(values: &[u16]) -> Vec<u8> {
        let mut out = values[0].to_le_bytes().to_vec();
        let (mut last, mut pending, mut run) = (values[0], None::<u8>, 0u8);
        let flush = |out: &mut Vec<u8>, run: &mut u8| {
            if *run > 0 {
                out.push(0xE0 + *run);
                *run = 0;
            }
        };
        for &v in &values[1..] {
            let d = last as i32 - v as i32;
            if d.abs() <= 6 {
                let nibble = (d + 6) as u8;
                match pending.take() {
                    None => pending = Some(nibble),
                    Some(hi) => {
                        let byte = hi << 4 | nibble;
                        if byte == 0x66 {
                            run += 1;
                            if run == 15 {
                                flush(&mut out, &mut run);
                            }
                        } else {
                            flush(&mut out, &mut run);
                            out.push(byte);
                        }
                    }
                }
            } else {
                flush(&mut out, &mut run);
                out.push(pending.take().map_or(0xFF, |hi| hi << 4 | 0x0F));
                if d.abs() <= 63 {
                    out.push((d + 192) as u8);
                } else {
                    assert!(v < 0x8000, "a full value needs its top bit clear");
                    out.extend(v.to_be_bytes());
                }
            }
            last = v;
        }
        flush(&mut out, &mut run);
        if let Some(hi) = pending {
            out.push(hi << 4 | 0x0D);
        }
        out
    }

    /// Depth-like values: flat runs, ramps, small noise and jumps, from a fixed seed.
    fn depth_like(n: usize, seed: u64) -> Vec<u16> {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (s >> 33) as u32
        };
        let mut v = 1000u16;
        (0..n)
            .map(|_| {
                let r = next() % 100;
                v = match r {
                    0..=39 => v,
                    40..=79 => v.saturating_add((next() % 13) as u16).saturating_sub(6),
                    80..=89 => v.saturating_add((next() % 120) as u16).saturating_sub(60),
                    90..=94 => 0,
                    _ => (next() % 0x7FFF) as u16,
                }
                .min(0x7FFF);
                v
            })
            .collect()
    }

    #[test]
    fn sixteen_z_round_trips_every_kind_of_code() {
        for seed in 0..20 {
            let values = depth_like(1 + seed as usize * 37, seed);
            let code = encode_16z(&values);
            assert_eq!(decode_16z(&code, values.len(), None).unwrap(), values);
            // 16zT: the same code over indices into the sorted distinct values.
            let mut table = values.clone();
            table.sort_unstable();
            table.dedup();
            let idx: Vec<u16> = values
                .iter()
                .map(|v| table.binary_search(v).unwrap() as u16)
                .collect();
            let mut data = (table.len() as u16).to_le_bytes().to_vec();
            table.iter().for_each(|t| data.extend(t.to_le_bytes()));
            data.extend(encode_16z(&idx));
            let f = FrameRef {
                record_pos: 0,
                payload_pos: 0,
                payload_len: data.len() as u64,
                time_us: Some(0),
                width: values.len() as u32,
                height: 1,
                format: PixelFormat::Depth1Mm,
                codec: Codec::Z16Table,
            };
            assert_eq!(decode_depth_values(&f, &data).unwrap(), values);
        }
        // Long flat stretches are runs of 15 pairs at most per byte.
        let flat = vec![700u16; 1001];
        let code = encode_16z(&flat);
        assert!(code.len() < 40, "{}", code.len());
        assert_eq!(decode_16z(&code, 1001, None).unwrap(), flat);
    }

    #[test]
    fn damaged_16z_is_refused_not_panicked_on() {
        let values = depth_like(200, 7);
        let code = encode_16z(&values);
        let e = decode_16z(&code, 199, None).unwrap_err().to_string();
        assert!(e.contains("more than its 199 pixels"), "{e}");
        let e = decode_16z(&code, 201, None).unwrap_err().to_string();
        assert!(e.contains("200 of its 201 pixels"), "{e}");
        let e = decode_16z(&[0, 0, 0xFF], 2, None).unwrap_err().to_string();
        assert!(e.contains("stops inside a value"), "{e}");
        let e = decode_16z(&[5, 0], 1, Some(&[1, 2]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("entry 5 of a 2-entry value table"), "{e}");
        // Whatever the bytes, an answer and never a panic.
        let mut s = 1u64;
        for n in 0..3000usize {
            let bytes: Vec<u8> = (0..n % 64)
                .map(|_| {
                    s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                    (s >> 56) as u8
                })
                .collect();
            let _ = decode_16z(&bytes, n % 50, None);
            let _ = decode_16z(&bytes, n % 50, Some(&[0, 1, 2]));
            for codec in [Codec::Z16Table, Codec::Uncompressed, Codec::Z16] {
                let f = FrameRef {
                    record_pos: 0,
                    payload_pos: 0,
                    payload_len: bytes.len() as u64,
                    time_us: None,
                    width: (n % 7) as u32 + 1,
                    height: 3,
                    format: PixelFormat::Depth1Mm,
                    codec,
                };
                let _ = decode_depth_values(&f, &bytes);
            }
        }
    }

    /// Writes `.oni` files record by record, as OpenNI lays them out.
    struct Writer {
        old32: bool,
        out: Vec<u8>,
    }

    impl Writer {
        fn new(version: (u8, u8, u16, u32)) -> Writer {
            let mut out = MAGIC.to_vec();
            out.extend([version.0, version.1]);
            out.extend(version.2.to_le_bytes());
            out.extend(version.3.to_le_bytes());
            out.extend(u64::MAX.to_le_bytes());
            out.extend(2u32.to_le_bytes());
            Writer {
                old32: version < FIRST_64BIT,
                out,
            }
        }

        fn record(&mut self, kind: u32, node: u32, fields: &[u8], payload: &[u8]) -> &mut Self {
            let header = if self.old32 { 24 } else { 28 };
            self.out.extend(RECORD_MAGIC.to_le_bytes());
            self.out.extend(kind.to_le_bytes());
            self.out.extend(node.to_le_bytes());
            self.out
                .extend(((header + fields.len()) as u32).to_le_bytes());
            self.out.extend((payload.len() as u32).to_le_bytes());
            if self.old32 {
                self.out.extend(0u32.to_le_bytes());
            } else {
                self.out.extend(0u64.to_le_bytes());
            }
            self.out.extend(fields);
            self.out.extend(payload);
            self
        }

        fn string(s: &str) -> Vec<u8> {
            let mut b = ((s.len() + 1) as u32).to_le_bytes().to_vec();
            b.extend(s.as_bytes());
            b.push(0);
            b
        }

        fn node(
            &mut self,
            kind: u32,
            id: u32,
            name: &str,
            node_type: u32,
            codec: &[u8; 4],
        ) -> &mut Self {
            let mut f = Self::string(name);
            f.extend(node_type.to_le_bytes());
            f.extend(codec);
            if kind != REC_NODE_ADDED_1_0_0_4 {
                f.extend(0u32.to_le_bytes());
                f.extend([0u8; 16]);
            }
            if kind == REC_NODE_ADDED {
                f.extend(if self.old32 {
                    vec![0u8; 4]
                } else {
                    vec![0u8; 8]
                });
            }
            self.record(kind, id, &f, &[])
        }

        fn prop(&mut self, kind: u32, id: u32, name: &str, data: &[u8]) -> &mut Self {
            let mut f = Self::string(name);
            f.extend((data.len() as u32).to_le_bytes());
            f.extend(data);
            self.record(kind, id, &f, &[])
        }

        fn mode(&mut self, id: u32, w: u32, h: u32, fps: u32) -> &mut Self {
            let data: Vec<u8> = [w, h, fps].iter().flat_map(|v| v.to_le_bytes()).collect();
            self.prop(REC_GENERAL_PROPERTY, id, "xnMapOutputMode", &data)
        }

        fn frame(&mut self, id: u32, time_us: u64, number: u32, payload: &[u8]) -> &mut Self {
            let mut f = time_us.to_le_bytes().to_vec();
            f.extend(number.to_le_bytes());
            self.record(REC_NEW_DATA, id, &f, payload)
        }

        fn end(&mut self) -> &mut Self {
            self.record(REC_END, 0, &[], &[])
        }

        fn save(&self, dir: &Path, name: &str) -> PathBuf {
            let p = dir.join(name);
            std::fs::write(&p, &self.out).unwrap();
            p
        }
    }

    const W: u32 = 64;
    const H: u32 = 48;

    /// A recording with a field of view, 100 um depth in 16zP and UYVY colour.
    fn synthetic(color_codec: &[u8; 4]) -> (Writer, Vec<Vec<u16>>) {
        let mut w = Writer::new((1, 0, 1, 0));
        w.node(REC_NODE_ADDED, 1, "Depth", NODE_DEPTH, b"16zP")
            .mode(1, W, H, 30)
            .prop(REC_INT_PROPERTY, 1, "oniPixelFormat", &101u64.to_le_bytes())
            .prop(
                REC_GENERAL_PROPERTY,
                1,
                "xnFOV",
                &[1.0f64.to_le_bytes(), 0.8f64.to_le_bytes()].concat(),
            )
            .node(REC_NODE_ADDED, 2, "Image", NODE_IMAGE, color_codec)
            .mode(2, W, H, 30)
            .prop(REC_INT_PROPERTY, 2, "xnPixelFormat", &2u64.to_le_bytes())
            .record(REC_NODE_STATE_READY, 1, &[], &[])
            .record(REC_NODE_DATA_BEGIN, 1, &[0u8; 12], &[]);
        let frames: Vec<Vec<u16>> = (0..3)
            .map(|i| depth_like((W * H) as usize, 100 + i))
            .collect();
        // UYVY mid-grey with a brighter left half.
        let uyvy: Vec<u8> = (0..W * H / 2)
            .flat_map(|i| {
                let y = if (i % (W / 2)) < W / 4 { 200 } else { 128 };
                [128, y, 128, y]
            })
            .collect();
        w.frame(1, 0, 1, &encode_16z(&frames[0]))
            .frame(2, 1_000, 1, &uyvy)
            .frame(1, 33_333, 2, &encode_16z(&frames[1]))
            .frame(2, 34_333, 2, &uyvy)
            .frame(1, 66_667, 3, &encode_16z(&frames[2]))
            .record(REC_NODE_REMOVED, 2, &[], &[])
            .record(REC_SEEK_TABLE, 1, &[], &[0u8; 80])
            .end();
        (w, frames)
    }

    #[test]
    fn a_recording_with_a_field_of_view_gives_its_pinhole_and_its_frames() {
        let dir = tempfile::tempdir().unwrap();
        let (w, frames) = synthetic(b"NONE");
        let mut rec = open(&w.save(dir.path(), "fov.oni")).unwrap();
        let h = rec.header().clone();
        let k = h.depth.intrinsics;
        assert_eq!((k.width, k.height), (W, H));
        assert!((k.fx - 32.0 / 0.5f64.tan()).abs() < 1e-9, "{k:?}");
        assert!((k.fy - 24.0 / 0.4f64.tan()).abs() < 1e-9, "{k:?}");
        assert_eq!((k.cx, k.cy), (31.5, 23.5));
        assert_eq!(h.depth.depth_unit_mm, 0.1);
        assert!(h.color.is_none(), "same size: seen from the depth camera");
        assert_eq!(h.frames_hint, Some(3));
        assert!(
            h.calibration_source.contains("xnFOV: 57.30 x 45.84"),
            "{}",
            h.calibration_source
        );
        assert!(
            h.source.contains("16zP") && h.source.contains("YUV422 (NONE)"),
            "{}",
            h.source
        );
        let got = read_all(&mut rec);
        assert_eq!(got.len(), 3);
        for (i, f) in got.iter().enumerate() {
            let f = f.as_ref().unwrap();
            let want: Vec<f32> = frames[i].iter().map(|&v| v as f32 * 0.1).collect();
            assert_eq!(f.depth.mm, want, "frame {i}");
            assert!((f.depth_time_s - [0.0, 0.033333, 0.066667][i]).abs() < 1e-9);
        }
        // Colour 1 ms after depth pairs; the third depth frame has none within half a period.
        let c = got[1].as_ref().unwrap();
        assert_eq!(c.color_time_s, Some(0.034333));
        let img = c.color.as_ref().unwrap();
        assert_eq!(img.get_pixel(0, 0).0, [214, 214, 214]);
        assert_eq!(img.get_pixel(W - 1, 0).0, [130, 130, 130]);
        assert!(got[2].as_ref().unwrap().color.is_none());
        assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
    }

    #[test]
    fn old_32_bit_records_and_zero_plane_values_give_primesenses_camera() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = Writer::new((1, 0, 0, 5));
        let depth: Vec<u16> = (0..640 * 480).map(|i| (i % 5000) as u16).collect();
        let raw: Vec<u8> = depth.iter().flat_map(|v| v.to_le_bytes()).collect();
        w.node(REC_NODE_ADDED_1_0_0_5, 1, "Depth1", NODE_DEPTH, b"NONE")
            .mode(1, 640, 480, 30)
            .prop(REC_INT_PROPERTY, 1, "ZPD", &120u64.to_le_bytes())
            .prop(REC_REAL_PROPERTY, 1, "ZPPS", &0.1042f64.to_le_bytes())
            .frame(1, 5, 1, &raw)
            .end();
        let mut rec = open(&w.save(dir.path(), "old.oni")).unwrap();
        let k = rec.header().depth.intrinsics;
        // PrimeSense's VGA focal length: ZPD / (2 ZPPS).
        assert!((k.fx - 120.0 / 0.2084).abs() < 1e-6, "{k:?}");
        assert!((k.fy - 120.0 / 0.2084).abs() < 1e-6, "{k:?}");
        assert!(rec.header().calibration_source.contains("ZPD 120 mm"));
        let f = rec.next_frame().unwrap().unwrap();
        assert_eq!(f.depth.mm[4999], 4999.0);
        assert_eq!(f.depth_time_s, 5e-6);
        assert!(rec.next_frame().is_none());
    }

    #[test]
    fn codecs_it_does_not_decode_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = Writer::new((1, 0, 1, 0));
        w.node(REC_NODE_ADDED, 1, "Depth", NODE_DEPTH, b"Im8z")
            .mode(1, W, H, 30)
            .end();
        let e = open(&w.save(dir.path(), "im8z.oni"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("im8z.oni") && e.contains("codec Im8z"), "{e}");
        // A colour stream in one is left out with a warning; depth still reads.
        let (w, _) = synthetic(b"XYZW");
        let mut rec = open(&w.save(dir.path(), "xyzw.oni")).unwrap();
        assert!(
            rec.header().source.contains("no colour"),
            "{}",
            rec.header().source
        );
        assert!(
            rec.warnings()[0].contains("codec XYZW"),
            "{:?}",
            rec.warnings()
        );
        assert!(
            read_all(&mut rec)
                .iter()
                .all(|f| f.as_ref().unwrap().color.is_none())
        );
    }

    #[test]
    fn the_recorders_own_file_opens_with_the_nominal_camera() {
        let mut rec = open(&fixture(RGB)).unwrap();
        let h = rec.header().clone();
        let k = h.depth.intrinsics;
        assert_eq!((k.width, k.height), (320, 240));
        assert!(
            (k.fx - 160.0 / 29f64.to_radians().tan()).abs() < 1e-9,
            "{k:?}"
        );
        assert_eq!(h.depth.depth_unit_mm, 1.0);
        assert!(
            h.calibration_source.contains("nominal 58 x 45"),
            "{}",
            h.calibration_source
        );
        assert!(
            h.source.contains(
                "depth 'Depth' 320x240 at 30 fps (16zT), colour 'Image' 320x240 RGB888 (NONE)"
            ),
            "{}",
            h.source
        );
        let got = read_all(&mut rec);
        assert_eq!(Some(got.len()), h.frames_hint);
        assert!(got.iter().all(|f| f.is_ok()));
        assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
    }

    #[test]
    fn what_follows_the_end_record_is_ignored() {
        // Debian's recorder leaves zeros after it; the fixtures have them cut off.
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = std::fs::read(fixture(JPEG)).unwrap();
        let n = bytes.len();
        bytes.resize(2 * n, 0);
        let p = dir.path().join("padded.oni");
        std::fs::write(&p, &bytes).unwrap();
        let mut rec = open(&p).unwrap();
        let mut plain = open(&fixture(JPEG)).unwrap();
        assert_eq!(rec.header().frames_hint, plain.header().frames_hint);
        let (a, b) = (read_all(&mut rec), read_all(&mut plain));
        assert!(
            a.iter()
                .zip(&b)
                .all(|(a, b)| a.as_ref().unwrap().depth.mm == b.as_ref().unwrap().depth.mm)
        );
        assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
    }

    #[test]
    fn a_cut_recording_keeps_its_frames_and_counts_the_cut_one() {
        let dir = tempfile::tempdir().unwrap();
        let bytes = std::fs::read(fixture(JPEG)).unwrap();
        let p = dir.path().join("cut.oni");
        let whole = read_all(&mut open(&fixture(JPEG)).unwrap()).len();
        let mut cut_frames = 0;
        for len in (0..bytes.len()).step_by(97) {
            std::fs::write(&p, &bytes[..len]).unwrap();
            let Ok(mut rec) = open(&p) else {
                // Cut before the depth stream was described: an error, never a panic.
                let e = open(&p).err().unwrap().to_string();
                assert!(e.contains("cut.oni"), "{e}");
                continue;
            };
            let frames = read_all(&mut rec);
            assert!(frames.len() <= whole);
            let bad: Vec<String> = frames
                .iter()
                .filter_map(|f| f.as_ref().err().map(|e| format!("{e:#}")))
                .collect();
            assert!(bad.len() <= 1, "{bad:?}");
            if let Some(e) = bad.first() {
                assert!(e.contains("cut.oni") && e.contains("truncated"), "{e}");
                assert!(
                    frames.last().unwrap().is_err(),
                    "only the last frame is cut"
                );
                cut_frames += 1;
            }
            assert!(
                rec.warnings()
                    .iter()
                    .any(|w| w.contains("without OpenNI's end record")),
                "{len}: {:?}",
                rec.warnings()
            );
        }
        assert!(cut_frames > 10, "{cut_frames}");
    }

    #[test]
    fn a_damaged_record_header_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = std::fs::read(fixture(JPEG)).unwrap();
        // A record among the frames.
        let at = bytes
            .windows(4)
            .enumerate()
            .filter(|(_, w)| w == b"NIR\0")
            .nth(30)
            .unwrap()
            .0;
        bytes[at] = b'X';
        let p = dir.path().join("damaged.oni");
        std::fs::write(&p, &bytes).unwrap();
        let e = open(&p).err().unwrap().to_string();
        assert!(
            e.contains("damaged.oni") && e.contains(&format!("byte {at}")),
            "{e}"
        );
        // A size that no record has.
        let mut bytes = std::fs::read(fixture(JPEG)).unwrap();
        bytes[24 + 12..24 + 16].copy_from_slice(&3u32.to_le_bytes());
        std::fs::write(&p, &bytes).unwrap();
        let e = open(&p).err().unwrap().to_string();
        assert!(
            e.contains("damaged.oni") && e.contains("3 bytes of fields"),
            "{e}"
        );
        // Not an OpenNI file at all.
        std::fs::write(&p, b"NI10 but nothing else").unwrap();
        assert!(open(&p).is_err());
    }
}
