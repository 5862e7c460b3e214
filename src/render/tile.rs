//! Output images that carry their own scratch, so rendering into a reused tile never allocates.

use super::raster::{self, Material, Scratch};
use super::view::View;
use crate::io::depth::DepthFrame;
use image::RgbImage;
use nalgebra::Point3;

/// A depth image in mm along +Z (0 = background), row-major.
#[derive(Debug, Clone, Default)]
pub struct DepthTile {
    width: u32,
    height: u32,
    depth_mm: Vec<f32>,
    scratch: Scratch,
}

impl DepthTile {
    /// An empty tile: the first render sizes it.
    pub fn new() -> Self {
        Self::default()
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Depth in mm, row-major, 0 where nothing was rendered.
    pub fn depth_mm(&self) -> &[f32] {
        &self.depth_mm
    }

    /// Depth at pixel (x, y); 0 outside the tile.
    pub fn at(&self, x: u32, y: u32) -> f32 {
        if x >= self.width || y >= self.height {
            return 0.0;
        }
        self.depth_mm[y as usize * self.width as usize + x as usize]
    }

    /// Whole millimetres as a 16-bit depth image stores them (see [`depth_mm_to_u16`]).
    pub fn to_u16_mm(&self, out: &mut Vec<u16>) {
        out.clear();
        out.resize(self.depth_mm.len(), 0);
        depth_mm_to_u16(&self.depth_mm, out);
    }

    /// The tile as a depth frame, for `io::depth` writers and comparisons with recorded frames.
    pub fn to_frame(&self) -> DepthFrame {
        DepthFrame {
            width: self.width,
            height: self.height,
            mm: self.depth_mm.clone(),
        }
    }

    fn prepare(&mut self, view: &View) {
        self.width = view.tile_w();
        self.height = view.tile_h();
        self.depth_mm.resize(view.pixels(), 0.0);
    }
}

/// Depth in mm rounded to whole millimetres (16-bit depth PNGs): 0 stays 0 (no reading), and
/// values saturate at 1 and 65535 so a rendered surface never reads as "no reading".
///
/// # Panics
/// If the slices differ in length.
pub fn depth_mm_to_u16(depth_mm: &[f32], out: &mut [u16]) {
    assert_eq!(
        depth_mm.len(),
        out.len(),
        "depth and u16 buffers differ in length"
    );
    for (o, &d) in out.iter_mut().zip(depth_mm) {
        *o = if d > 0.0 {
            d.round().clamp(1.0, 65535.0) as u16
        } else {
            0
        };
    }
}

/// A colour image and its depth, rendered together.
#[derive(Debug, Clone, Default)]
pub struct RgbdTile {
    depth: DepthTile,
    color: RgbImage,
}

impl RgbdTile {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn depth(&self) -> &DepthTile {
        &self.depth
    }

    pub fn color(&self) -> &RgbImage {
        &self.color
    }

    /// Takes the colour image out (the tile keeps an empty one and resizes on the next render).
    pub fn take_color(&mut self) -> RgbImage {
        std::mem::take(&mut self.color)
    }
}

/// Renders the depth of camera-frame triangles (mm) for `view` into `out`, resizing it to the
/// tile; allocation-free when `out` is reused at the same size.
pub fn render_depth(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    view: &View,
    out: &mut DepthTile,
) {
    out.prepare(view);
    raster::render_depth_into(
        positions,
        triangles,
        view,
        &mut out.scratch,
        &mut out.depth_mm,
    );
}

/// Renders colour and depth of camera-frame triangles (mm) for `view` into `out`.
pub fn render_rgbd(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    material: &Material,
    view: &View,
    out: &mut RgbdTile,
) {
    out.depth.prepare(view);
    if out.color.dimensions() != (view.tile_w(), view.tile_h()) {
        out.color = RgbImage::new(view.tile_w(), view.tile_h());
    }
    let depth = &mut out.depth;
    raster::render_rgbd_into(
        positions,
        triangles,
        material,
        view,
        &mut depth.scratch,
        &mut depth.depth_mm,
        &mut out.color,
    );
}
