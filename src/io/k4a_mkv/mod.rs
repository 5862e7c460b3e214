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
use std::collections::VecDeque;
use std::path::Path;

use crate::geom::Calibration;
use crate::io::depth::DepthFrame;
use crate::io::recording::{RecordedFrame, Recording, RecordingHeader};

mod calibration;
mod ebml;
mod header;
pub use calibration::*;
use ebml::*;
use header::*;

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

/// Opens a recording: header, tracks, calibration and clocks; frames are read by `next_frame`.
pub fn open(path: &Path) -> Result<K4aRecording> {
    open_src(Src::open(path)?)
}

/// A recording held in memory, named `name` in messages: the same reading as [`open`]'s.
pub fn from_bytes(bytes: Vec<u8>, name: &Path) -> Result<K4aRecording> {
    let (source, len) = crate::io::in_memory(bytes);
    open_src(Src::from_source(source, len, name))
}

fn open_src(mut src: Src) -> Result<K4aRecording> {
    let p = src.path.display().to_string();
    let layout = read_layout(&mut src)?;
    let mut warnings = Vec::new();
    let truncated = check_truncation(&layout, &src, &p, &mut warnings);
    let tracks = layout
        .tracks
        .as_deref()
        .ok_or_else(|| anyhow!(lost_message(&layout, &p, "no track list")))?;
    let scale_ns = layout.timestamp_scale.unwrap_or(1_000_000);
    let tags = &layout.tags;
    if tags.is_empty() {
        warnings.push(lost_message(
            &layout,
            &p,
            "no K4A tags; depth mode taken from the image size, clock offset and depth delay as 0",
        ));
    }
    let depth = read_depth_track(tracks, tags, &p)?;
    let factory = read_factory_calibration(&mut src, &layout, &p)?;
    let (depth_cal, depth_fit) = calibrate_depth(&factory, depth.mode, &p)?;
    let color = read_color_stream(tracks, tags, &factory, &p, &mut warnings)?;
    let clocks = read_clocks(tags, depth.track, &p, &mut warnings)?;

    let (color, color_cal, color_fit) = match color {
        Some(c) => (Some(c.stream), Some(c.calibration), Some(c.fit)),
        None => (None, None, None),
    };
    let header = RecordingHeader {
        depth: depth_cal,
        color: color_cal,
        frames_hint: None,
        source: describe_source(&depth, color.as_ref()),
        calibration_source: describe_calibration(
            &factory,
            depth.mode,
            &depth_fit,
            color_fit.as_ref(),
        ),
    };
    let info = K4aInfo {
        depth_mode: depth.mode,
        color_format: color.as_ref().map(|c| c.format),
        start_offset_ns: clocks.start_offset_ns,
        depth_delay_ns: clocks.depth_delay_ns,
        frame_period_ns: clocks.frame_period_ns,
        depth_fit,
        color_fit,
        calibration: factory,
    };
    let first = layout.first_cluster.unwrap_or(src.len);
    let segment_end = layout.declared_end.unwrap_or(src.len).min(src.len);
    Ok(K4aRecording {
        depth_track: depth.track.number,
        depth_bytes: depth.bytes,
        depth_size: depth.size(),
        color,
        scale_ns,
        depth_sync_ns: clocks.depth_sync_ns,
        color_sync_ns: clocks.color_sync_ns,
        half_period_ns: clocks.frame_period_ns / 2,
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
mod tests;
