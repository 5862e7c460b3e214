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
    pub(super) file: BufReader<Box<dyn crate::io::Source>>,
    pub(super) len: u64,
}

/// A record's header bytes and where its data lies.
pub(super) struct RecordHead {
    pub(super) header: Vec<u8>,
    pub(super) data_pos: u64,
    pub(super) data_len: u64,
    pub(super) next: u64,
}

/// Each connection's topic and message type, by connection id.
pub(super) type Connections = BTreeMap<u32, (String, String)>;

/// What the bag header record says: where the index lies and what it must hold.
pub(super) struct BagHeader {
    pub(super) index_pos: u64,
    pub(super) conn_count: u32,
    pub(super) chunk_count: u32,
    /// Where the bag header record ends: no chunk or index can lie before it.
    pub(super) end: u64,
}

impl BagFile {
    /// The file, once its magic line says it is a bag.
    pub(super) fn open(path: &Path) -> Result<BagFile> {
        let file = File::open(path).map_err(|e| anyhow!("cannot open {}: {e}", path.display()))?;
        let len = file
            .metadata()
            .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?
            .len();
        BagFile::from_source(Box::new(file), len, path)
    }

    /// `len` bytes from `source`, named `path` in messages, once its magic line says it is a bag.
    pub(super) fn from_source(
        source: Box<dyn crate::io::Source>,
        len: u64,
        path: &Path,
    ) -> Result<BagFile> {
        let mut bag = BagFile {
            path: path.to_path_buf(),
            file: BufReader::new(source),
            len,
        };
        if len < MAGIC.len() as u64
            || bag.read_at(0, MAGIC.len() as u64, "the magic line")? != MAGIC
        {
            return Err(bag.err("not a ROS bag v2.0 (no `#ROSBAG V2.0` line at its start)"));
        }
        Ok(bag)
    }

    /// The bag header, refused when its index is missing (a recording not closed), past the
    /// end (a cut file) or inside the header itself.
    pub(super) fn read_bag_header(&mut self) -> Result<BagHeader> {
        let len = self.len;
        let head = self.record_at(MAGIC.len() as u64, len)?;
        let fields =
            Fields::parse(&head.header).map_err(|e| self.err(format!("bag header: {e}")))?;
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
        .map_err(|e| self.err(format!("bag header: {e}")))?;
        if index_pos == 0 {
            return Err(self.err(
                "the bag has no index: the recording was not closed (`rosbag reindex` rebuilds it)",
            ));
        }
        if index_pos > len {
            return Err(self.err(format!(
                "truncated: its index should start at byte {index_pos}, the file is {len} bytes"
            )));
        }
        if index_pos < head.next {
            return Err(self.err(format!(
                "the index position {index_pos} lies inside the bag header: damaged"
            )));
        }
        Ok(BagHeader {
            index_pos,
            conn_count,
            chunk_count,
            end: head.next,
        })
    }

    /// The index: every connection's topic and type, and where each chunk lies (sorted, each
    /// once), checked against the counts the bag header announces.
    pub(super) fn read_index(&mut self, header: &BagHeader) -> Result<(Connections, Vec<u64>)> {
        let len = self.len;
        let mut connections: Connections = BTreeMap::new();
        let mut chunk_pos = Vec::new();
        let mut pos = header.index_pos;
        while pos < len {
            let rec = self.record_at(pos, len)?;
            let at = pos;
            let what = |e: anyhow::Error| anyhow!("the index record at byte {at}: {e}");
            let f = Fields::parse(&rec.header)
                .map_err(what)
                .map_err(|e| self.err(e))?;
            match f.op().map_err(what).map_err(|e| self.err(e))? {
                OP_CONNECTION => {
                    let data = self.read_at(rec.data_pos, rec.data_len, "a connection header")?;
                    let parsed = (|| -> Result<_> {
                        let conn = f.u32("conn")?;
                        let topic = f.string("topic")?;
                        let c = Fields::parse(&data)?;
                        Ok((conn, topic, c.string("type")?))
                    })();
                    let (conn, topic, ty) = parsed.map_err(what).map_err(|e| self.err(e))?;
                    connections.insert(conn, (topic, ty));
                }
                OP_CHUNK_INFO => {
                    chunk_pos.push(f.u64("chunk_pos").map_err(what).map_err(|e| self.err(e))?);
                }
                _ => {}
            }
            pos = rec.next;
        }
        chunk_pos.sort_unstable();
        chunk_pos.dedup();
        let (conn_count, chunk_count) = (header.conn_count, header.chunk_count);
        if connections.len() != conn_count as usize || chunk_pos.len() != chunk_count as usize {
            return Err(self.err(format!(
                "truncated or damaged: the bag header announces {conn_count} connections and \
                 {chunk_count} chunks, its index holds {} and {}",
                connections.len(),
                chunk_pos.len()
            )));
        }
        Ok((connections, chunk_pos))
    }

    /// The chunk records at `chunk_pos`, each checked to lie between the bag header and the
    /// index and to claim a size this reader accepts.
    pub(super) fn read_chunk_locations(
        &mut self,
        chunk_pos: &[u64],
        header: &BagHeader,
    ) -> Result<Vec<ChunkLoc>> {
        let mut chunks = Vec::with_capacity(chunk_pos.len());
        for &p in chunk_pos {
            if p < header.end {
                return Err(self.err(format!(
                    "the index places a chunk at byte {p}, inside the bag header: damaged"
                )));
            }
            chunks.push(self.read_chunk_location(p, header.index_pos)?);
        }
        Ok(chunks)
    }

    fn read_chunk_location(&mut self, p: u64, index_pos: u64) -> Result<ChunkLoc> {
        let rec = self.record_at(p, index_pos)?;
        let f =
            Fields::parse(&rec.header).map_err(|e| self.err(format!("chunk at byte {p}: {e}")))?;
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
        let (compression, size) =
            parsed.map_err(|e| self.err(format!("chunk at byte {p}: {e}")))?;
        Ok(ChunkLoc {
            record_pos: p,
            data_pos: rec.data_pos,
            data_len: rec.data_len,
            size,
            compression,
        })
    }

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
