//! The Matroska layer: a small EBML reader and the recording's layout (tracks, tags,
//! attachments, the first cluster), tolerant of a file cut short.

use super::*;
use anyhow::{Context, Result, anyhow, bail};
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};

/// An element's place in the file: `data` is where its payload starts, `size` is `None` for an
/// element of unknown size (a recording still being written).
#[derive(Debug, Clone, Copy)]
pub(super) struct Element {
    pub(super) id: u32,
    pub(super) start: u64,
    pub(super) data: u64,
    pub(super) size: Option<u64>,
}

impl Element {
    pub(super) fn end(&self) -> Option<u64> {
        self.size.map(|s| self.data.saturating_add(s))
    }
}

/// Reads a variable-length integer: (value with the marker kept or stripped, length), `Err` with
/// `true` when the bytes run out, `false` when they are not a vint.
pub(super) fn vint(
    b: &[u8],
    keep_marker: bool,
    max_len: usize,
) -> std::result::Result<(u64, usize), bool> {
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
pub(super) fn vint_size(b: &[u8]) -> std::result::Result<(Option<u64>, usize), bool> {
    let (v, len) = vint(b, false, 8)?;
    let all_ones = (1u64 << (7 * len)) - 1;
    Ok(((v != all_ones).then_some(v), len))
}

/// The children of a master element held in memory, as (id, payload).
pub(super) fn children(buf: &[u8]) -> Result<Vec<(u32, &[u8])>> {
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

pub(super) fn uint(b: &[u8]) -> Result<u64> {
    if b.len() > 8 {
        bail!("{}-byte integer", b.len());
    }
    Ok(b.iter().fold(0u64, |v, &x| (v << 8) | x as u64))
}

pub(super) fn text(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// The file, read through a buffer with its length known, so that every element is checked
/// against the bytes that are there before anything is allocated for it.
pub(super) struct Src {
    pub(super) file: BufReader<Box<dyn crate::io::Source>>,
    pub(super) pos: u64,
    pub(super) len: u64,
    pub(super) path: PathBuf,
}

impl Src {
    pub(super) fn open(path: &Path) -> Result<Src> {
        let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let len = file
            .metadata()
            .with_context(|| format!("cannot read {}", path.display()))?
            .len();
        Ok(Src::from_source(Box::new(file), len, path))
    }

    /// `len` bytes from `source`, named `path` in messages.
    pub(super) fn from_source(source: Box<dyn crate::io::Source>, len: u64, path: &Path) -> Src {
        Src {
            file: BufReader::with_capacity(1 << 16, source),
            pos: 0,
            len,
            path: path.to_path_buf(),
        }
    }

    pub(super) fn read_at(&mut self, at: u64, buf: &mut [u8]) -> Result<()> {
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
    pub(super) fn element(&mut self, at: u64) -> Result<Option<Element>> {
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
    pub(super) fn body(&mut self, e: &Element, max: u64, what: &str) -> Result<Vec<u8>> {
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
pub(super) struct Track {
    pub(super) number: u64,
    pub(super) uid: u64,
    pub(super) name: String,
    pub(super) codec: String,
    pub(super) private: Vec<u8>,
    pub(super) default_duration_ns: Option<u64>,
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) encoded: bool,
}

#[derive(Debug, Clone, Default)]
pub(super) struct Tag {
    pub(super) name: String,
    pub(super) value: String,
    pub(super) attachment_uids: Vec<u64>,
}

#[derive(Debug, Clone)]
pub(super) struct Attachment {
    pub(super) name: String,
    pub(super) uid: u64,
    pub(super) data: Option<Element>,
}

/// What the top level of the segment holds before (or, through the SeekHead, after) the frames.
#[derive(Default)]
pub(super) struct Layout {
    /// Where the segment's payload ends, as declared (`None`: unknown size).
    pub(super) declared_end: Option<u64>,
    pub(super) first_cluster: Option<u64>,
    pub(super) timestamp_scale: Option<u64>,
    pub(super) tracks: Option<Vec<Track>>,
    pub(super) tags: Vec<Tag>,
    pub(super) attachments: Option<Vec<Attachment>>,
    /// Header elements the SeekHead places past the end of the file.
    pub(super) lost: Vec<&'static str>,
}

pub(super) fn parse_tracks(buf: &[u8]) -> Result<Vec<Track>> {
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

pub(super) fn parse_tags(buf: &[u8], out: &mut Vec<Tag>) -> Result<()> {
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
pub(super) fn parse_attachments(src: &mut Src, e: &Element) -> Result<Vec<Attachment>> {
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
    pub(super) fn take(&mut self, src: &mut Src, e: &Element) -> Result<bool> {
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

    pub(super) fn complete(&self) -> bool {
        self.timestamp_scale.is_some()
            && self.tracks.is_some()
            && self.attachments.is_some()
            && !self.tags.is_empty()
    }
}

/// A SeekHead's entries as (element id, absolute position).
pub(super) fn seek_entries(buf: &[u8], segment_data: u64) -> Result<Vec<(u32, u64)>> {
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
pub(super) fn read_layout(src: &mut Src) -> Result<Layout> {
    let path = src.path.display().to_string();
    let head = read_ebml_header(src, &path)?;
    let segment = find_segment(src, &head, &path)?;
    let mut layout = Layout {
        declared_end: segment.end(),
        ..Layout::default()
    };
    let limit = layout.declared_end.unwrap_or(u64::MAX).min(src.len);
    let seeks = layout.read_up_to_clusters(src, &segment, limit)?;
    let had_seek_head = !seeks.is_empty();
    layout.follow_seeks(src, seeks, segment.data)?;
    if !layout.complete() && !had_seek_head {
        // No SeekHead to say where the rest is: walk on over the clusters by their sizes.
        layout.read_between_clusters(src, limit)?;
    }
    Ok(layout)
}

fn read_ebml_header(src: &mut Src, path: &str) -> Result<Element> {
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
    Ok(head)
}

fn find_segment(src: &mut Src, head: &Element, path: &str) -> Result<Element> {
    let mut at = head.end().unwrap_or(src.len);
    loop {
        let e = src
            .element(at)?
            .with_context(|| format!("{path}: no Matroska segment"))?;
        if e.id == ID_SEGMENT {
            return Ok(e);
        }
        at = e
            .end()
            .with_context(|| format!("{path}: no Matroska segment"))?;
    }
}

impl Layout {
    /// Takes the header elements before the first cluster, noting where that cluster starts;
    /// returns the SeekHead entries met on the way.
    fn read_up_to_clusters(
        &mut self,
        src: &mut Src,
        segment: &Element,
        limit: u64,
    ) -> Result<Vec<(u32, u64)>> {
        let path = src.path.display().to_string();
        let mut seeks: Vec<(u32, u64)> = Vec::new();
        let mut at = segment.data;
        while at < limit {
            let Some(e) = src.element(at)? else { break };
            if e.id == ID_CLUSTER {
                self.first_cluster = Some(e.start);
                break;
            }
            if e.id == ID_SEEK_HEAD {
                let buf = src.body(&e, MAX_HEADER_ELEMENT, "seek head")?;
                seeks.extend(
                    seek_entries(&buf, segment.data)
                        .with_context(|| format!("{path}: seek head"))?,
                );
            } else {
                self.take(src, &e)?;
            }
            at = e.end().with_context(|| {
                format!(
                    "{path}: header element {:#x} at byte {} has no size",
                    e.id, e.start
                )
            })?;
        }
        Ok(seeks)
    }

    /// Takes the header elements the SeekHead entries point to (following further SeekHeads),
    /// and notes those that lie past the end of a cut file as lost.
    fn follow_seeks(
        &mut self,
        src: &mut Src,
        mut seeks: Vec<(u32, u64)>,
        segment_data: u64,
    ) -> Result<()> {
        let path = src.path.display().to_string();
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
                        seek_entries(&buf, segment_data)
                            .with_context(|| format!("{path}: seek head"))?,
                    );
                }
                continue;
            }
            let name = match id {
                ID_INFO if self.timestamp_scale.is_none() => "segment info",
                ID_TRACKS if self.tracks.is_none() => "track list",
                ID_TAGS if self.tags.is_empty() => "tags",
                ID_ATTACHMENTS if self.attachments.is_none() => "attachments",
                _ => continue,
            };
            if pos >= src.len {
                self.lost.push(name);
                continue;
            }
            match src.element(pos) {
                Ok(Some(e)) if e.id == id && e.end().is_some_and(|end| end <= src.len) => {
                    self.take(src, &e)?;
                }
                // An element cut by the file's end, or a stale SeekHead: as good as lost.
                _ => self.lost.push(name),
            }
        }
        Ok(())
    }

    /// Walks the top level from the first cluster on, by element sizes, taking header elements
    /// until the layout is complete or the walk meets an element cut by the file's end.
    fn read_between_clusters(&mut self, src: &mut Src, limit: u64) -> Result<()> {
        if let Some(mut at) = self.first_cluster {
            while at < limit && !self.complete() {
                let Ok(Some(e)) = src.element(at) else { break };
                match e.end() {
                    Some(end) if end <= src.len => {
                        self.take(src, &e)?;
                        at = end;
                    }
                    _ => break,
                }
            }
        }
        Ok(())
    }
}
