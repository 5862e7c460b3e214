//! A checked little-endian reader over a byte slice, for the binary formats (`.tri`, binary PLY).
//!
//! Every read names what it was reading, so that a truncated or lying file gives an error like
//! "vertices: 3000000 values (12000000 bytes) run past the end of the file (136 bytes left)"
//! instead of a panic, and no vector is allocated before its byte size is known to be present.

use anyhow::{Result, bail};

/// A cursor over `data`; `pos` never passes `data.len()`.
#[derive(Debug, Clone)]
pub struct ByteReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> ByteReader<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        ByteReader { data, pos: 0 }
    }

    /// Bytes consumed so far.
    pub fn pos(&self) -> usize {
        self.pos
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    pub fn is_at_end(&self) -> bool {
        self.remaining() == 0
    }

    /// The next `n` bytes.
    pub fn bytes(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let left = self.remaining();
        if n > left {
            bail!("{what} ({n} bytes) runs past the end of the file ({left} bytes left)");
        }
        let start = self.pos;
        let end = start + n;
        match self.data.get(start..end) {
            Some(s) => {
                self.pos = end;
                Ok(s)
            }
            None => bail!("{what} ({n} bytes) runs past the end of the file ({left} bytes left)"),
        }
    }

    /// Skips `n` bytes (padding, data this reader does not keep), checking they are there.
    pub fn skip(&mut self, n: usize, what: &str) -> Result<()> {
        self.bytes(n, what).map(|_| ())
    }

    /// The next `N` bytes as an array, for callers that decode other byte orders themselves.
    pub fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        let s = self.bytes(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.array::<1>(what)?[0])
    }

    pub fn u32(&mut self, what: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    pub fn f32(&mut self, what: &str) -> Result<f32> {
        Ok(f32::from_le_bytes(self.array(what)?))
    }

    /// Checks that `count` items of `item_size` bytes are present, before anything is allocated.
    fn check_items(&self, count: usize, item_size: usize, what: &str) -> Result<usize> {
        let left = self.remaining();
        let Some(total) = count.checked_mul(item_size) else {
            bail!("{what}: count {count} is impossibly large ({left} bytes left in the file)");
        };
        if total > left {
            bail!(
                "{what}: {count} values ({total} bytes) run past the end of the file \
                 ({left} bytes left)"
            );
        }
        Ok(total)
    }

    /// `count` little-endian f32 values.
    pub fn f32_vec(&mut self, count: usize, what: &str) -> Result<Vec<f32>> {
        let total = self.check_items(count, 4, what)?;
        let s = self.bytes(total, what)?;
        Ok(s.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    /// `count` little-endian u32 values.
    pub fn u32_vec(&mut self, count: usize, what: &str) -> Result<Vec<u32>> {
        let total = self.check_items(count, 4, what)?;
        let s = self.bytes(total, what)?;
        Ok(s.chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_little_endian_values_in_order() {
        let mut data = vec![7u8];
        data.extend(0x0102_0304u32.to_le_bytes());
        data.extend(1.5f32.to_le_bytes());
        data.extend([1, 0, 0, 0, 2, 0, 0, 0]);
        let mut r = ByteReader::new(&data);
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.u32("b").unwrap(), 0x0102_0304);
        assert_eq!(r.f32("c").unwrap(), 1.5);
        assert_eq!(r.u32_vec(2, "d").unwrap(), vec![1, 2]);
        assert!(r.is_at_end());
    }

    #[test]
    fn running_out_names_the_field_and_what_is_left() {
        let data = [0u8; 6];
        let mut r = ByteReader::new(&data);
        r.u32("first").unwrap();
        let e = r.u32("the version").unwrap_err().to_string();
        assert!(
            e.contains("the version") && e.contains("2 bytes left"),
            "{e}"
        );
        // A failed read consumes nothing.
        assert_eq!(r.remaining(), 2);
    }

    #[test]
    fn huge_counts_fail_before_allocating() {
        let data = [0u8; 8];
        let mut r = ByteReader::new(&data);
        let e = r.f32_vec(usize::MAX, "vertices").unwrap_err().to_string();
        assert!(
            e.contains("vertices") && e.contains("impossibly large"),
            "{e}"
        );
        let e = r.f32_vec(1_000_000, "normals").unwrap_err().to_string();
        assert!(
            e.contains("1000000 values") && e.contains("8 bytes left"),
            "{e}"
        );
    }
}
