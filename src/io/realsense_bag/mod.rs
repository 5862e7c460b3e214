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
    open_bag(BagFile::open(path)?)
}

/// A bag held in memory, named `name` in messages: the same reading as [`open`]'s.
pub fn from_bytes(bytes: Vec<u8>, name: &Path) -> Result<RealSenseBag> {
    let (source, len) = crate::io::in_memory(bytes);
    open_bag(BagFile::from_source(source, len, name)?)
}

fn open_bag(mut bag: BagFile) -> Result<RealSenseBag> {
    let header = bag.read_bag_header()?;
    let (connections, chunk_pos) = bag.read_index(&header)?;
    let chunks = bag.read_chunk_locations(&chunk_pos, &header)?;
    let roles = assign_roles(&bag, &connections)?;
    let scan = scan_chunks(&mut bag, &chunks, &connections, &roles)?;
    build(bag, chunks, &connections, roles, scan)
}

/// One pass over the chunks, one decompressed at a time, keeping where each message of a
/// connection with a role lies and what the small ones say.
fn scan_chunks(
    bag: &mut BagFile,
    chunks: &[ChunkLoc],
    connections: &BTreeMap<u32, (String, String)>,
    roles: &HashMap<u32, Role>,
) -> Result<Scan> {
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
    Ok(scan)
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
    let (mut depth_cal, depth_note) = calibrate_depth(&bag, &scan, topic_of(Role::Image(true)))?;
    depth_cal.depth_unit_mm = choose_depth_unit(&scan, &mut warnings);

    let mut notes = Vec::new();
    if let Some(n) = depth_note {
        notes.push(format!("depth distortion: {n}"));
    }
    let color_topic = topic_of(Role::Image(false));
    let (color, color_frames) = calibrate_color(
        &bag,
        &scan,
        &depth_cal,
        color_topic,
        &mut notes,
        &mut warnings,
    )?;
    let color_size = scan
        .color_info
        .as_ref()
        .filter(|_| !color_frames.is_empty())
        .map(|i| (i.width, i.height));
    let frames = plan_frames(&scan, color_frames, &mut warnings);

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

/// The depth camera's calibration, refused when the stream has no frames or no camera_info,
/// since neither can be made up.
fn calibrate_depth(
    bag: &BagFile,
    scan: &Scan,
    depth_topic: &str,
) -> Result<(Calibration, Option<String>)> {
    if scan.depth.is_empty() {
        return Err(bag.err(format!("the depth stream {depth_topic} holds no frames")));
    }
    let Some(depth_info) = &scan.depth_info else {
        return Err(bag.err(format!(
            "no camera_info for the depth stream {depth_topic} (librealsense writes it beside \
             the stream's image topic, as .../info/camera_info)"
        )));
    };
    calibration_from(depth_info).map_err(|e| bag.err(format!("depth camera_info: {e}")))
}

/// The sequence's depth unit (mm per count): the first `Depth Units` option, else the first
/// frame's own, else the D400 default; a change over the recording is warned about because
/// frames are then converted with their own unit.
fn choose_depth_unit(scan: &Scan, warnings: &mut Vec<String>) -> f64 {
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
    unit_mm
}

/// The colour camera's calibration (`None` when colour is registered to depth, so the depth
/// camera's serves) and the colour frames to pair; without a camera_info colour is dropped
/// rather than guessed.
fn calibrate_color(
    bag: &BagFile,
    scan: &Scan,
    depth_cal: &Calibration,
    color_topic: &str,
    notes: &mut Vec<String>,
    warnings: &mut Vec<String>,
) -> Result<(Option<Calibration>, Vec<MsgRef>)> {
    let mut color_frames = scan.color.clone();
    if scan.color.is_empty() {
        return Ok((None, color_frames));
    }
    let Some(info) = &scan.color_info else {
        warnings.push(format!(
            "no camera_info for the colour stream {color_topic}: frames read without colour"
        ));
        color_frames.clear();
        return Ok((None, color_frames));
    };
    let (mut cal, note) =
        calibration_from(info).map_err(|e| bag.err(format!("colour camera_info: {e}")))?;
    if let Some(n) = note {
        notes.push(format!("colour distortion: {n}"));
    }
    let extrinsic = color_from_depth(scan, notes, warnings);
    let registered = cal.intrinsics == depth_cal.intrinsics
        && cal.distortion == depth_cal.distortion
        && (extrinsic - Matrix4::identity()).abs().max() < 1e-6;
    if registered {
        notes.push("colour registered to depth (same camera)".to_string());
        return Ok((None, color_frames));
    }
    cal.camera_from_world = Some(extrinsic);
    cal.depth_unit_mm = depth_cal.depth_unit_mm;
    Ok((Some(cal), color_frames))
}

/// Whether the frames' own stamps can order and pair them: they are when the sensor exposed
/// each frame (the SDK's frame timestamp, one clock for the device's streams), while the bag
/// time is when the recorder got the frame off USB, which jitters by milliseconds and differs
/// by the streams' processing. Bag time is the fallback when a stamp is missing or the two
/// streams' stamps do not overlap (different clocks).
fn stamps_usable(depth: &[MsgRef], color_frames: &[MsgRef]) -> bool {
    depth.iter().all(|m| m.stamp_s.is_some())
        && color_frames.iter().all(|m| m.stamp_s.is_some())
        && {
            let range = |v: &[MsgRef]| {
                v.iter()
                    .filter_map(|m| m.stamp_s)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
                        (a.min(t), b.max(t))
                    })
            };
            let (d0, d1) = range(depth);
            let (c0, c1) = range(color_frames);
            color_frames.is_empty() || (c0 <= d1 + 1.0 && d0 <= c1 + 1.0)
        }
}

/// The depth frames in time order, each with the colour frame within half a frame period.
fn plan_frames(
    scan: &Scan,
    mut color_frames: Vec<MsgRef>,
    warnings: &mut Vec<String>,
) -> Vec<Planned> {
    let stamps_usable = stamps_usable(&scan.depth, &color_frames);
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
    depth
        .iter()
        .zip(&pairs)
        .map(|(d, p)| Planned {
            depth: *d,
            depth_time_s: time_of(d),
            color: p.map(|ci| (color_frames[ci], time_of(&color_frames[ci]))),
        })
        .collect()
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
