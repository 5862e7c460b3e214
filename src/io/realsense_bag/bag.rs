//! The ROS1 bag container (format 2.0): the chunk index, bz2 and lz4 chunks, and a
//! record's header fields.

use super::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Compression {
    None,
    Lz4,
    Bz2,
}

/// A chunk record: its compressed bytes in the file and its uncompressed size.
#[derive(Debug, Clone, Copy)]
pub(super) struct ChunkLoc {
    pub(super) record_pos: u64,
    pub(super) data_pos: u64,
    pub(super) data_len: u64,
    pub(super) size: u64,
    pub(super) compression: Compression,
}

/// The file, read with every position and length checked against its size.
pub(super) struct BagFile {
    pub(super) path: PathBuf,
    pub(super) file: BufReader<File>,
    pub(super) len: u64,
}

/// A record's header bytes and where its data lies.
pub(super) struct RecordHead {
    pub(super) header: Vec<u8>,
    pub(super) data_pos: u64,
    pub(super) data_len: u64,
    pub(super) next: u64,
}

impl BagFile {
    pub(super) fn err(&self, msg: impl Display) -> anyhow::Error {
        anyhow!("{}: {msg}", self.path.display())
    }

    pub(super) fn truncated(&self, what: &str, end: u64) -> anyhow::Error {
        self.err(format!(
            "truncated: {what} runs to byte {end}, past the end of the file ({} bytes)",
            self.len
        ))
    }

    pub(super) fn read_at(&mut self, pos: u64, n: u64, what: &str) -> Result<Vec<u8>> {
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

    pub(super) fn u32_at(&mut self, pos: u64, what: &str) -> Result<u32> {
        let b = self.read_at(pos, 4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// The record at `pos`, which must end by `end` (the file's end, or the index's start for
    /// a chunk).
    pub(super) fn record_at(&mut self, pos: u64, end: u64) -> Result<RecordHead> {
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
    pub(super) fn chunk(&mut self, c: &ChunkLoc) -> Result<Vec<u8>> {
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
pub(super) fn inflate(reader: impl Read, size: u64) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::with_capacity(size.min(64 << 20) as usize);
    reader.take(size + 1).read_to_end(&mut out)?;
    Ok(out)
}

/// The `name=value` fields of a record header or a connection header.
pub(super) struct Fields<'a>(Vec<(&'a [u8], &'a [u8])>);

impl<'a> Fields<'a> {
    pub(super) fn parse(bytes: &'a [u8]) -> Result<Fields<'a>> {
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

    pub(super) fn get(&self, name: &str) -> Result<&'a [u8]> {
        self.0
            .iter()
            .find(|(k, _)| *k == name.as_bytes())
            .map(|(_, v)| *v)
            .ok_or_else(|| anyhow!("no `{name}` field"))
    }

    pub(super) fn fixed<const N: usize>(&self, name: &str) -> Result<[u8; N]> {
        let v = self.get(name)?;
        v.try_into()
            .map_err(|_| anyhow!("`{name}` is {} bytes, not {N}", v.len()))
    }

    pub(super) fn op(&self) -> Result<u8> {
        Ok(self.fixed::<1>("op")?[0])
    }

    pub(super) fn u32(&self, name: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.fixed(name)?))
    }

    pub(super) fn u64(&self, name: &str) -> Result<u64> {
        Ok(u64::from_le_bytes(self.fixed(name)?))
    }

    /// A ROS time field: seconds then nanoseconds, each u32.
    pub(super) fn time_s(&self, name: &str) -> Result<f64> {
        let b: [u8; 8] = self.fixed(name)?;
        let sec = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let nsec = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
        Ok(sec as f64 + nsec as f64 * 1e-9)
    }

    pub(super) fn string(&self, name: &str) -> Result<String> {
        Ok(String::from_utf8_lossy(self.get(name)?).into_owned())
    }
}
