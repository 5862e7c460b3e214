//! The frame codecs: the stream's codec and pixel format, PrimeSense's 16z depth code
//! (`16zP`, `16zT`), and colour as JPEG, RGB888 or YUV422.

use super::*;
use crate::io::depth::yuv601_to_rgb;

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
    pub(super) fn from_fourcc(c: [u8; 4]) -> Codec {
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
    pub(super) fn from_oni(v: u64) -> PixelFormat {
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
    pub(super) fn from_xn(v: u64, depth: bool) -> PixelFormat {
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
/// Decodes PrimeSense's 16-bit code (`16zP`, or `16zT` when `table` maps the decoded indices to
/// values) into exactly `pixels` values.
///
/// The code: the first value as little-endian u16, then bytes. A byte below 0xE0 holds two
/// nibbles, each a step of nibble - 6 downwards from the previous value; a low nibble of 0xD is
/// padding, and one of 0xF means a larger step follows (as after a lone 0xFF): a byte with its
/// top bit set is a step of byte - 192, else it and the next byte are the new value, big-endian.
/// 0xE1..0xFE repeat the last value twice per count above 0xE0.
pub(super) fn decode_16z(data: &[u8], pixels: usize, table: Option<&[u16]>) -> Result<Vec<u16>> {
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
pub(super) fn decode_depth_values(f: &FrameRef, data: &[u8]) -> Result<Vec<u16>> {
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

pub(super) fn decode_color(f: &FrameRef, data: &[u8]) -> Result<RgbImage> {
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
                    let (a, b) = (yuv601_to_rgb(y0, u, v), yuv601_to_rgb(y1, u, v));
                    [a[0], a[1], a[2], b[0], b[1], b[2]]
                })
                .collect();
            RgbImage::from_raw(w, h, rgb).context("YUV frame size")?
        }
        (codec, format) => bail!("colour {} in codec {}", format.name(), codec.name()),
    };
    Ok(img)
}
