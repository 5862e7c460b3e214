//! Where the renderer looks: a region of the camera image mapped onto a tile of pixels (the
//! method's "zoomed" projection, Section 5.1.3.5), and the depth range it keeps.

use crate::geom::camera::{Calibration, Intrinsics};
use anyhow::{Result, bail};
use nalgebra::Point3;

/// Largest tile side: keeps the rasterizer's fixed-point edge functions far from overflow.
pub const MAX_TILE: u32 = 8192;

/// A rectangle of the full camera image, in pixels measured from the image's top-left corner:
/// pixel (0, 0) spans `[0, 1] x [0, 1]` here and has its centre at (0.5, 0.5), which is (0, 0)
/// in the camera's pixel-centre coordinates. So `x0 = 0, y0 = 0, width = W, height = H` is the
/// whole image, and integer values select whole pixels `x0 .. x0 + width - 1`. Fractional values
/// are allowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Viewport {
    pub x0: f64,
    pub y0: f64,
    pub width: f64,
    pub height: f64,
}

impl Viewport {
    pub fn new(x0: f64, y0: f64, width: f64, height: f64) -> Self {
        Viewport {
            x0,
            y0,
            width,
            height,
        }
    }

    /// The whole image of `camera`.
    pub fn full(camera: &Intrinsics) -> Self {
        Viewport::new(0.0, 0.0, camera.width as f64, camera.height as f64)
    }

    /// The viewport reaching half a pixel beyond the pixel-centre coordinates `min ..= max`
    /// (e.g. a projected bounding box; integer corners select whole pixels), grown by `margin_px`
    /// on every side.
    pub fn enclosing(min: (f64, f64), max: (f64, f64), margin_px: f64) -> Self {
        Viewport::new(
            min.0 - margin_px,
            min.1 - margin_px,
            max.0 - min.0 + 1.0 + 2.0 * margin_px,
            max.1 - min.1 + 1.0 + 2.0 * margin_px,
        )
    }

    /// This viewport grown about its centre along one axis so that its aspect ratio is
    /// `tile_w : tile_h`, so the tile's pixels stay square.
    pub fn with_aspect(self, tile_w: u32, tile_h: u32) -> Self {
        let want = tile_w as f64 / tile_h.max(1) as f64;
        let (cx, cy) = (self.x0 + self.width / 2.0, self.y0 + self.height / 2.0);
        let (mut w, mut h) = (self.width, self.height);
        if w < h * want {
            w = h * want;
        } else {
            h = w / want;
        }
        Viewport::new(cx - w / 2.0, cy - h / 2.0, w, h)
    }
}

/// A camera, a viewport of its image, the tile the viewport is rendered into, and the depth range.
///
/// Tile pixel `(i, j)` (pixel-centre coordinates of the tile) sees the full-image point
/// `u = x0 + (i + 0.5) * width / tile_w - 0.5`, `v = y0 + (j + 0.5) * height / tile_h - 0.5`, so the
/// tile is the viewport resampled with pixel centres aligned; its intrinsics are
/// `fx' = fx * sx`, `cx' = (cx + 0.5 - x0) * sx - 0.5` with `sx = tile_w / width` (same for y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    camera: Intrinsics,
    viewport: Viewport,
    tile: Intrinsics,
    near_mm: f32,
    far_mm: f32,
    cull_backfaces: bool,
}

impl View {
    /// Checks that the viewport is finite and non-empty, the tile between 1 and [`MAX_TILE`]
    /// pixels a side, and `0 < near < far`.
    pub fn new(
        camera: &Intrinsics,
        viewport: Viewport,
        tile_w: u32,
        tile_h: u32,
        near_mm: f64,
        far_mm: f64,
    ) -> Result<View> {
        let Viewport {
            x0,
            y0,
            width,
            height,
        } = viewport;
        if !(x0.is_finite() && y0.is_finite() && width.is_finite() && height.is_finite()) {
            bail!("viewport {viewport:?} is not finite");
        }
        if width <= 0.0 || height <= 0.0 {
            bail!("viewport {width} x {height} px is empty");
        }
        if !(1..=MAX_TILE).contains(&tile_w) || !(1..=MAX_TILE).contains(&tile_h) {
            bail!("tile {tile_w} x {tile_h} px is outside 1..{MAX_TILE} px a side");
        }
        let finite = [camera.fx, camera.fy, camera.cx, camera.cy]
            .iter()
            .all(|v| v.is_finite());
        if !(finite && camera.fx > 0.0 && camera.fy > 0.0) {
            bail!("camera intrinsics {camera:?} need finite, positive focal lengths");
        }
        if !(near_mm.is_finite() && far_mm.is_finite() && near_mm > 0.0 && far_mm > near_mm) {
            bail!("depth range {near_mm}..{far_mm} mm needs 0 < near < far");
        }
        let sx = tile_w as f64 / width;
        let sy = tile_h as f64 / height;
        let tile = Intrinsics {
            width: tile_w,
            height: tile_h,
            fx: camera.fx * sx,
            fy: camera.fy * sy,
            cx: (camera.cx + 0.5 - x0) * sx - 0.5,
            cy: (camera.cy + 0.5 - y0) * sy - 0.5,
        };
        Ok(View {
            camera: *camera,
            viewport,
            tile,
            near_mm: near_mm as f32,
            far_mm: far_mm as f32,
            cull_backfaces: false,
        })
    }

    /// The whole image at its native size, with the calibration's near and far planes.
    pub fn full(calib: &Calibration) -> Result<View> {
        let k = &calib.intrinsics;
        View::new(
            k,
            Viewport::full(k),
            k.width,
            k.height,
            calib.near_mm,
            calib.far_mm,
        )
    }

    /// `viewport` of the calibration's image rendered into a `tile_w x tile_h` tile.
    pub fn zoomed(
        calib: &Calibration,
        viewport: Viewport,
        tile_w: u32,
        tile_h: u32,
    ) -> Result<View> {
        View::new(
            &calib.intrinsics,
            viewport,
            tile_w,
            tile_h,
            calib.near_mm,
            calib.far_mm,
        )
    }

    /// Skips triangles that face away from the camera: faster, and the same image for closed
    /// meshes seen from outside. Off by default (both faces render).
    pub fn with_backface_culling(mut self, cull: bool) -> View {
        self.cull_backfaces = cull;
        self
    }

    /// The camera whose image the viewport is taken from.
    pub fn camera(&self) -> &Intrinsics {
        &self.camera
    }

    pub fn viewport(&self) -> &Viewport {
        &self.viewport
    }

    /// The zoomed intrinsics: a pinhole camera whose image is the tile.
    pub fn tile_intrinsics(&self) -> &Intrinsics {
        &self.tile
    }

    pub fn tile_w(&self) -> u32 {
        self.tile.width
    }

    pub fn tile_h(&self) -> u32 {
        self.tile.height
    }

    /// Pixels in one tile.
    pub fn pixels(&self) -> usize {
        self.tile.width as usize * self.tile.height as usize
    }

    pub fn near_mm(&self) -> f32 {
        self.near_mm
    }

    pub fn far_mm(&self) -> f32 {
        self.far_mm
    }

    pub fn culls_backfaces(&self) -> bool {
        self.cull_backfaces
    }

    /// Full-image pixel-centre coordinates of tile pixel-centre coordinates `(x, y)`.
    pub fn tile_to_image(&self, x: f64, y: f64) -> (f64, f64) {
        let vp = &self.viewport;
        (
            vp.x0 + (x + 0.5) * vp.width / self.tile.width as f64 - 0.5,
            vp.y0 + (y + 0.5) * vp.height / self.tile.height as f64 - 0.5,
        )
    }

    /// Tile pixel-centre coordinates of full-image pixel-centre coordinates `(u, v)`.
    pub fn image_to_tile(&self, u: f64, v: f64) -> (f64, f64) {
        let vp = &self.viewport;
        (
            (u + 0.5 - vp.x0) * self.tile.width as f64 / vp.width - 0.5,
            (v + 0.5 - vp.y0) * self.tile.height as f64 / vp.height - 0.5,
        )
    }

    /// Tile pixel-centre coordinates of a camera-frame point (mm); `None` behind the camera.
    pub fn project(&self, p_mm: &Point3<f32>) -> Option<(f64, f64)> {
        if p_mm.z.is_nan() || p_mm.z <= 0.0 {
            return None;
        }
        let z = p_mm.z as f64;
        Some((
            self.tile.fx * p_mm.x as f64 / z + self.tile.cx,
            self.tile.fy * p_mm.y as f64 / z + self.tile.cy,
        ))
    }
}
