//! Depth and colour images of RGBD recordings: 16-bit single-channel PNG depth (counts times the
//! calibration's depth unit), 32-bit float EXR depth (mm), and 8-bit colour PNG/JPEG.

use crate::io::atomic;
use anyhow::{Context, Result, bail};
use image::{ColorType, DynamicImage, ImageBuffer, ImageFormat, ImageReader, Luma, RgbImage};
use std::io::Cursor;
use std::path::Path;

/// Largest number of samples (pixels times channels, all parts) of an EXR we agree to decode,
/// 256 MiB of f32: compressed EXRs can be tiny, so the header is checked before decoding.
pub const MAX_EXR_SAMPLES: u64 = 1 << 26;

/// Largest depth PNG we agree to decode, in pixels: 8 megapixels, over twice the largest depth
/// camera's (structured-light scanners reach 5 MP; time-of-flight and stereo sensors 1 MP), so
/// a header that declares more is not taken on trust (as 16-bit and as f32 it would be 48 MiB).
pub const MAX_DEPTH_PNG_PIXELS: u64 = 1 << 23;

/// Most bytes deflate can expand one byte of its stream into (a 258-byte match in 2 bits): a
/// PNG whose declared rows need more than this times its size cannot hold them.
const DEFLATE_MAX_RATIO: u64 = 1032;

/// What the depth readers fill (defined in `geom`, below both the readers and the stages).
pub use crate::geom::DepthFrame;

fn check_unit(depth_unit_mm: f64) -> Result<()> {
    if !(depth_unit_mm.is_finite() && depth_unit_mm > 0.0) {
        bail!("depth unit {depth_unit_mm} mm must be a positive number");
    }
    Ok(())
}

fn describe(c: ColorType) -> String {
    let kind = match c {
        ColorType::L8 => "8-bit grey",
        ColorType::La8 => "8-bit grey+alpha",
        ColorType::Rgb8 => "8-bit RGB",
        ColorType::Rgba8 => "8-bit RGBA",
        ColorType::L16 => "16-bit grey",
        ColorType::La16 => "16-bit grey+alpha",
        ColorType::Rgb16 => "16-bit RGB",
        ColorType::Rgba16 => "16-bit RGBA",
        _ => "another pixel format",
    };
    format!("{kind} ({c:?})")
}

/// What an image header may declare before anything is allocated for it.
struct SizeLimit {
    /// "depth PNG", "colour image": what the errors call the file.
    image: &'static str,
    /// The kind of camera whose largest frames `max_pixels` is above.
    camera: &'static str,
    max_pixels: u64,
}

impl SizeLimit {
    /// Refuses a header declaring more than `max_pixels`, or, for a PNG of `len` bytes, rows
    /// (a filter byte each, then the pixels, all inside its deflate stream) that those bytes
    /// could not hold compressed.
    fn check(&self, decoder: &impl image::ImageDecoder, len: usize, png: bool) -> Result<()> {
        let (w, h) = decoder.dimensions();
        if u64::from(w) * u64::from(h) > self.max_pixels {
            bail!(
                "{} of {w}x{h} pixels: more than any {} gives ({} megapixels at most)",
                self.image,
                self.camera,
                self.max_pixels >> 20
            );
        }
        let rows_bytes = decoder.total_bytes() + u64::from(h);
        if png && rows_bytes > DEFLATE_MAX_RATIO * len as u64 {
            bail!(
                "PNG declares {w}x{h} pixels ({rows_bytes} bytes of rows), more than its {len} \
                 bytes could hold compressed: truncated or corrupt"
            );
        }
        Ok(())
    }
}

/// Decodes a 16-bit single-channel PNG; counts times `depth_unit_mm` give millimetres.
pub fn parse_png(bytes: &[u8], depth_unit_mm: f64) -> Result<DepthFrame> {
    use image::ImageDecoder;
    check_unit(depth_unit_mm)?;
    let decoder = ImageReader::with_format(Cursor::new(bytes), ImageFormat::Png)
        .into_decoder()
        .context("not a readable PNG")?;
    let color = decoder.color_type();
    if color != ColorType::L16 {
        bail!(
            "depth PNG must be 16-bit single-channel, found {}",
            describe(color)
        );
    }
    let limit = SizeLimit {
        image: "depth PNG",
        camera: "depth camera",
        max_pixels: MAX_DEPTH_PNG_PIXELS,
    };
    limit.check(&decoder, bytes.len(), true)?;
    let img = DynamicImage::from_decoder(decoder).context("corrupt or truncated PNG")?;
    let DynamicImage::ImageLuma16(img) = img else {
        bail!(
            "depth PNG must be 16-bit single-channel, found {}",
            describe(img.color())
        );
    };
    let (width, height) = img.dimensions();
    let mm = img
        .into_raw()
        .into_iter()
        .map(|c| (c as f64 * depth_unit_mm) as f32)
        .collect();
    DepthFrame::new(width, height, mm)
}

/// Depth channel of an EXR: the first named Z, Y, R or depth (also as the last part of a
/// layered name like `depth.Z`), or the only channel there is.
fn pick_channel(names: &[String]) -> Option<usize> {
    if names.len() == 1 {
        return Some(0);
    }
    names.iter().position(|n| {
        let last = n.rsplit('.').next().unwrap_or(n);
        matches!(last, "Z" | "Y" | "R") || last.eq_ignore_ascii_case("depth")
    })
}

/// Decodes a float EXR depth image (mm); NaN, infinite and negative values mean no reading.
pub fn parse_exr(bytes: &[u8]) -> Result<DepthFrame> {
    use exr::prelude::*;
    let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false)
        .map_err(|e| anyhow::anyhow!("not a readable EXR ({e})"))?;
    if meta.headers.is_empty() {
        bail!("EXR has no image part");
    }
    let mut samples: u64 = 0;
    for header in meta.headers.iter() {
        let size = header.layer_size;
        let pixels = (size.0 as u64).saturating_mul(size.1 as u64);
        let channels = header.channels.list.len() as u64;
        if pixels == 0 || channels == 0 {
            bail!(
                "EXR part of {}x{} with {channels} channels is empty",
                size.0,
                size.1
            );
        }
        samples = samples.saturating_add(pixels.saturating_mul(channels));
        if samples > MAX_EXR_SAMPLES {
            bail!(
                "EXR of {}x{} with {channels} channels is too large (at most {MAX_EXR_SAMPLES} \
                 samples)",
                size.0,
                size.1
            );
        }
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| anyhow::anyhow!("corrupt or truncated EXR ({e})"))?;
    let layer = &image.layer_data;
    let names: Vec<String> = layer
        .channel_data
        .list
        .iter()
        .map(|c| c.name.to_string())
        .collect();
    let Some(channel) = pick_channel(&names).and_then(|i| layer.channel_data.list.get(i)) else {
        bail!(
            "EXR has no depth channel (Z, Y, R or depth) among [{}]",
            names.join(", ")
        );
    };
    let (w, h) = (layer.size.0, layer.size.1);
    let (Ok(width), Ok(height)) = (u32::try_from(w), u32::try_from(h)) else {
        bail!("EXR size {w}x{h} is absurd");
    };
    let mm: Vec<f32> = channel
        .sample_data
        .values_as_f32()
        .map(|d| if d.is_finite() && d > 0.0 { d } else { 0.0 })
        .collect();
    DepthFrame::new(width, height, mm).context("EXR channel has the wrong number of samples")
}

/// Reads a depth image by extension: `.png` (16-bit counts times `depth_unit_mm`) or `.exr`
/// (float mm). Errors name the file.
pub fn read(path: &Path, depth_unit_mm: f64) -> Result<DepthFrame> {
    let ext = extension(path);
    let parse: fn(&[u8], f64) -> Result<DepthFrame> = match ext.as_str() {
        "png" => parse_png,
        "exr" => |b, _| parse_exr(b),
        _ => bail!(
            "{}: depth images must be .png or .exr, not '.{ext}'",
            path.display()
        ),
    };
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&bytes, depth_unit_mm).with_context(|| format!("{}", path.display()))
}

/// Image size from the file header alone (PNG or EXR), without decoding the pixels.
pub fn read_size(path: &Path) -> Result<(u32, u32)> {
    let ext = extension(path);
    let result = match ext.as_str() {
        "png" => ImageReader::open(path)
            .map_err(anyhow::Error::from)
            .and_then(|mut r| {
                r.set_format(ImageFormat::Png);
                Ok(r.into_dimensions()?)
            }),
        "exr" => exr::meta::MetaData::read_from_file(path, false)
            .map_err(|e| anyhow::anyhow!("not a readable EXR ({e})"))
            .and_then(|m| {
                let size = m
                    .headers
                    .first()
                    .map(|h| h.layer_size)
                    .context("EXR has no image part")?;
                Ok((u32::try_from(size.0)?, u32::try_from(size.1)?))
            }),
        _ => Err(anyhow::anyhow!(
            "depth images must be .png or .exr, not '.{ext}'"
        )),
    };
    result.with_context(|| format!("{}", path.display()))
}

fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

fn check_writable(frame: &DepthFrame) -> Result<()> {
    if frame.width == 0 || frame.height == 0 {
        bail!(
            "cannot write an empty {}x{} depth frame",
            frame.width,
            frame.height
        );
    }
    if frame.mm.len() as u64 != frame.width as u64 * frame.height as u64 {
        bail!(
            "depth frame of {}x{} holds {} values",
            frame.width,
            frame.height,
            frame.mm.len()
        );
    }
    Ok(())
}

/// 16-bit PNG bytes: mm / depth_unit_mm rounded to counts, clamped to 0..=65535 (no reading for
/// NaN and negative values).
pub fn png_bytes(frame: &DepthFrame, depth_unit_mm: f64) -> Result<Vec<u8>> {
    check_unit(depth_unit_mm)?;
    check_writable(frame)?;
    let counts: Vec<u16> = frame
        .mm
        .iter()
        .map(|&d| {
            let c = (d as f64 / depth_unit_mm).round();
            if c.is_nan() || c <= 0.0 {
                0
            } else {
                c.min(65535.0) as u16
            }
        })
        .collect();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(frame.width, frame.height, counts)
            .context("depth frame size does not match its values")?;
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, ImageFormat::Png)
        .context("cannot encode depth PNG")?;
    Ok(out.into_inner())
}

/// Writes a 16-bit depth PNG atomically.
pub fn write_png(path: &Path, frame: &DepthFrame, depth_unit_mm: f64) -> Result<()> {
    let bytes = png_bytes(frame, depth_unit_mm).with_context(|| format!("{}", path.display()))?;
    atomic::write_bytes(path, &bytes)
}

/// Float EXR bytes with one channel `Z` in mm, losslessly compressed.
pub fn exr_bytes(frame: &DepthFrame) -> Result<Vec<u8>> {
    use exr::prelude::*;
    check_writable(frame)?;
    let w = frame.width as usize;
    let channels = SpecificChannels::build()
        .with_channel("Z")
        .with_pixel_fn(|p: Vec2<usize>| (frame.mm.get(p.1 * w + p.0).copied().unwrap_or(0.0),));
    let layer = Layer::new(
        (w, frame.height as usize),
        LayerAttributes::default(),
        Encoding::FAST_LOSSLESS,
        channels,
    );
    let mut out = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .to_buffered(&mut out)
        .map_err(|e| anyhow::anyhow!("cannot encode depth EXR ({e})"))?;
    Ok(out.into_inner())
}

/// Writes a float EXR depth image atomically.
pub fn write_exr(path: &Path, frame: &DepthFrame) -> Result<()> {
    let bytes = exr_bytes(frame).with_context(|| format!("{}", path.display()))?;
    atomic::write_bytes(path, &bytes)
}

/// Largest colour image we agree to decode, in pixels: 16 megapixels, above the largest RGBD
/// colour camera's (the Azure Kinect's 4096x3072), so a header that declares more is not taken
/// on trust (as 8-bit RGB it would be 48 MiB).
pub const MAX_COLOR_PIXELS: u64 = 1 << 24;

/// Decodes a colour PNG or JPEG (format from the content) into 8-bit RGB.
pub fn parse_color(bytes: &[u8]) -> Result<RgbImage> {
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .context("cannot read image")?;
    let png = reader.format() == Some(ImageFormat::Png);
    let decoder = reader
        .into_decoder()
        .context("corrupt, truncated or unsupported colour image")?;
    let limit = SizeLimit {
        image: "colour image",
        camera: "RGBD camera",
        max_pixels: MAX_COLOR_PIXELS,
    };
    limit.check(&decoder, bytes.len(), png)?;
    let img = DynamicImage::from_decoder(decoder)
        .context("corrupt, truncated or unsupported colour image")?;
    Ok(img.to_rgb8())
}

/// Reads a colour image (PNG or JPEG) as 8-bit RGB; errors name the file.
pub fn read_color(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_color(&bytes).with_context(|| format!("{}", path.display()))
}

/// Lossless PNG bytes of a colour image.
pub fn color_png_bytes(img: &RgbImage) -> Result<Vec<u8>> {
    if img.width() == 0 || img.height() == 0 {
        bail!(
            "cannot write an empty {}x{} colour image",
            img.width(),
            img.height()
        );
    }
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, ImageFormat::Png)
        .context("cannot encode colour PNG")?;
    Ok(out.into_inner())
}

/// Writes a colour PNG atomically.
pub fn write_color_png(path: &Path, img: &RgbImage) -> Result<()> {
    let bytes = color_png_bytes(img).with_context(|| format!("{}", path.display()))?;
    atomic::write_bytes(path, &bytes)
}

/// A YUV pixel as RGB: BT.601 limited range in the usual 8-bit fixed point, as librealsense
/// unpacks a colour sensor's YUY2 and OpenNI its YUV422 (the Azure Kinect's NV12 and YUY2 go
/// through libyuv's float coefficients instead, `k4a_mkv`).
pub fn yuv601_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_outside_the_image_is_no_reading() {
        let f = DepthFrame::new(2, 1, vec![1.0, 2.0]).unwrap();
        assert_eq!(f.at(1, 0), 2.0);
        assert_eq!(f.at(2, 0), 0.0);
        assert_eq!(f.at(0, 1), 0.0);
        assert_eq!(f.valid_count(), 2);
    }

    #[test]
    fn exr_channel_choice() {
        let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(pick_channel(&s(&["A", "B", "G", "R"])), Some(3));
        assert_eq!(pick_channel(&s(&["whatever"])), Some(0));
        assert_eq!(pick_channel(&s(&["A", "depth.Z"])), Some(1));
        assert_eq!(pick_channel(&s(&["A", "B"])), None);
    }
}
