//! The NI10 record layer: the file's records and their fields, the nodes (streams) and
//! the properties recorded for them, and the walk that indexes every frame, to the end record or
//! to where a cut file stops.

use super::*;

/// One stream (an OpenNI production node) and the properties recorded for it so far.
#[derive(Debug, Clone)]
pub(super) struct Node {
    pub(super) name: String,
    pub(super) kind: u32,
    pub(super) codec: Codec,
    /// `xnMapOutputMode`: width, height, frames a second.
    pub(super) mode: Option<(u32, u32, u32)>,
    pub(super) oni_format: Option<u64>,
    pub(super) xn_format: Option<u64>,
    /// `xnFOV`: horizontal and vertical, radians.
    pub(super) fov: Option<(f64, f64)>,
    /// `ZPD` (mm) and `ZPPS` (mm per sensor pixel at that distance).
    pub(super) zpd: Option<u64>,
    pub(super) zpps: Option<f64>,
    /// OpenNI 1.0's `xnRealWorldTranslationData`: zero-plane distance, pixel size there,
    /// source-to-depth pixel ratio.
    pub(super) real_world: Option<[f64; 3]>,
    /// `oniOriginalDevice`: the device the recorder recorded.
    pub(super) device: Option<String>,
}

impl Node {
    pub(super) fn format(&self) -> PixelFormat {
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
pub(super) struct FrameRef {
    pub(super) record_pos: u64,
    pub(super) payload_pos: u64,
    pub(super) payload_len: u64,
    /// `None` when the record was cut before its timestamp.
    pub(super) time_us: Option<u64>,
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) format: PixelFormat,
    pub(super) codec: Codec,
}

impl FrameRef {
    pub(super) fn time_s(&self) -> Option<f64> {
        self.time_us.map(|t| t as f64 / 1e6)
    }
}

/// The file, read with every position and length checked against its size.
pub(super) struct OniFile {
    pub(super) path: PathBuf,
    pub(super) file: BufReader<Box<dyn crate::io::Source>>,
    pub(super) len: u64,
    /// Where the reader stands, so short forward moves keep the buffer.
    pub(super) pos: u64,
}

impl OniFile {
    pub(super) fn err(&self, msg: impl Display) -> anyhow::Error {
        anyhow!("{}: {msg}", self.path.display())
    }

    pub(super) fn goto(&mut self, pos: u64) -> Result<()> {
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
    pub(super) fn read_at(&mut self, pos: u64, n: u64, what: &str) -> Result<Vec<u8>> {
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
pub(super) struct Fields<'a> {
    pub(super) data: &'a [u8],
    pub(super) at: usize,
}

impl<'a> Fields<'a> {
    pub(super) fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let left = self.data.len() - self.at;
        if n > left {
            bail!("{what} ({n} bytes) runs past the record's fields ({left} bytes left)");
        }
        let s = &self.data[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }

    pub(super) fn u32(&mut self, what: &str) -> Result<u32> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub(super) fn u64(&mut self, what: &str) -> Result<u64> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A string as OpenNI writes one: its length with the terminating NUL, then the bytes.
    pub(super) fn string(&mut self, what: &str) -> Result<String> {
        let n = self.u32(what)? as usize;
        let b = self.take(n, what)?;
        let b = b.split(|&c| c == 0).next().unwrap_or(b);
        Ok(String::from_utf8_lossy(b).into_owned())
    }
}

/// `N` little-endian f64 values, if `data` is exactly that long.
pub(super) fn f64s<const N: usize>(data: &[u8]) -> Option<[f64; N]> {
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
pub(super) fn u32s<const N: usize>(data: &[u8]) -> Option<[u32; N]> {
    if data.len() != 4 * N {
        return None;
    }
    let mut out = [0u32; N];
    for (o, c) in out.iter_mut().zip(data.chunks_exact(4)) {
        *o = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    Some(out)
}

pub(super) fn record_name(kind: u32) -> &'static str {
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
pub(super) struct Scan {
    pub(super) nodes: Vec<Node>,
    /// Node id to its entry in `nodes`, while the node is in the recording.
    pub(super) live: HashMap<u32, usize>,
    pub(super) depth: Option<usize>,
    pub(super) color: Option<usize>,
    /// The depth and colour streams' properties when their first frame was recorded.
    pub(super) depth_at_first: Option<Node>,
    pub(super) color_at_first: Option<Node>,
    pub(super) depth_frames: Vec<FrameRef>,
    pub(super) color_frames: Vec<FrameRef>,
    /// Where the records stopped, when they stop before an end record.
    pub(super) cut_at: Option<u64>,
}

impl Scan {
    pub(super) fn node(&mut self, file: &OniFile, id: u32, pos: u64) -> Result<&mut Node> {
        match self.live.get(&id) {
            Some(&i) => Ok(&mut self.nodes[i]),
            None => Err(file.err(format!(
                "the record at byte {pos} belongs to node {id}, which the recording never added \
                 (or removed): damaged"
            ))),
        }
    }

    pub(super) fn node_added(
        &mut self,
        id: u32,
        kind: u32,
        old32: bool,
        fields: &[u8],
    ) -> Result<()> {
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

    pub(super) fn property(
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
/// Every record from the file header to the end record (or to where the file stops).
pub(super) fn walk(file: &mut OniFile, old32: bool) -> Result<Scan> {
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
pub(super) fn push_frame(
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
