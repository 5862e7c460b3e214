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

mod bag;
mod messages;
use bag::*;
use messages::*;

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
mod tests;
