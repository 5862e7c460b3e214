//! CPU rendering of triangle meshes into depth and colour tiles, for the tracker's hypotheses and
//! for synthetic data (`docs/render.md`).
//!
//! Conventions: the camera frame of `formats.md` (OpenCV: +X right, +Y down, +Z forward, mm);
//! pixel centres at integer coordinates; depth is Z in mm, 0 for background. A [`View`] maps a
//! [`Viewport`] of the camera image onto a tile (the method's "zoomed" projection); triangles are
//! clipped at the near plane, cut at the far plane per pixel, filled with the top-left rule on
//! 1/4096 px fixed-point coordinates (no cracks, no double coverage), and depth-tested on 1/z
//! interpolated in screen space (perspective-correct). Both faces render unless the view culls
//! back faces.

mod batch;
pub mod gpu;
mod raster;
pub mod snapshot;
mod tile;
mod view;

pub use batch::{BatchRenderer, EvalJoints};
pub use raster::{
    Headlight, Material, Scratch, coverage, render_depth_into, render_rgbd_into, vertex_normals,
};
pub use tile::{DepthTile, RgbdTile, depth_mm_to_u16, render_depth, render_rgbd};
pub use view::{MAX_TILE, View, Viewport};
