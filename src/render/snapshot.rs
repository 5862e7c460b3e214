//! Pictures of a body for people to look at (the demo's report): a shaded colour image of a mesh
//! in the avatar frame (+Y up, facing +Z, mm) seen from a virtual camera in front of it.

use super::raster::{Headlight, Material, Scratch, render_rgbd_into, vertex_normals};
use super::view::{View, Viewport};
use crate::geom::Intrinsics;
use crate::mesh::{Aabb, Mesh};
use anyhow::{Result, bail};
use image::RgbImage;
use nalgebra::{Point3, UnitQuaternion, Vector3};

/// How a snapshot is taken.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    pub width: u32,
    pub height: u32,
    /// Turn of the body about the vertical before it is seen (degrees; 0: from the front,
    /// 90: from the subject's left).
    pub yaw_deg: f32,
    /// Shade each triangle flat (shows a coarse model's facets) instead of smoothly.
    pub flat: bool,
    /// Ignore the mesh's colours and paint it a uniform grey.
    pub grey: bool,
    pub background: [u8; 3],
}

impl Default for Snapshot {
    fn default() -> Self {
        Snapshot {
            width: 240,
            height: 320,
            yaw_deg: 0.0,
            flat: false,
            grey: false,
            background: [245, 245, 245],
        }
    }
}

/// The camera's distance in multiples of the framed box's largest side: far enough that the
/// perspective barely distorts, near enough for depth precision.
const DISTANCE_FACTOR: f32 = 4.0;

/// Renders `mesh` framed so that `frame` (avatar frame, mm; usually the mesh's own bounds, or the
/// union of several meshes' bounds so that they share one scale) fills the image with a margin.
pub fn snapshot(mesh: &Mesh, frame: &Aabb, options: &Snapshot) -> Result<RgbImage> {
    if options.width == 0 || options.height == 0 {
        bail!("a snapshot needs a non-empty image");
    }
    mesh.validate()?;
    let size = frame.size();
    if !(size.iter().all(|s| s.is_finite()) && size.max() > 0.0) {
        bail!("nothing to frame: the bounds are empty");
    }
    let centre = Point3::from((frame.min.coords + frame.max.coords) / 2.0);
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -options.yaw_deg.to_radians());
    let distance = DISTANCE_FACTOR * size.max();
    // Camera in front (+Z) looking back along -Z with +Y up: camera x = +X, y = -Y, z = -Z.
    let to_camera = |p: &Point3<f32>| {
        let q = yaw * (p - centre);
        Point3::new(q.x, -q.y, distance - q.z)
    };
    let positions: Vec<Point3<f32>> = mesh.positions.iter().map(to_camera).collect();
    // Fit the framed box (its half-diagonal in the image plane, turned any way) with a margin.
    let half_w = 0.5 * (size.x * size.x + size.z * size.z).sqrt();
    let half_h = 0.5 * size.y;
    let (w, h) = (options.width as f64, options.height as f64);
    // The box's nearest face is the largest in the image: fit that.
    let nearest = (distance - half_w) as f64;
    let f = 0.92 * (w / (2.0 * half_w as f64)).min(h / (2.0 * half_h as f64)) * nearest;
    let camera = Intrinsics {
        width: options.width,
        height: options.height,
        fx: f,
        fy: f,
        cx: (w - 1.0) / 2.0,
        cy: (h - 1.0) / 2.0,
    };
    let view = View::new(
        &camera,
        Viewport::new(0.0, 0.0, w, h),
        options.width,
        options.height,
        nearest * 0.5,
        distance as f64 * 2.0,
    )?;
    let mut normals = Vec::new();
    if !options.flat {
        vertex_normals(&positions, &mesh.triangles, &mut normals);
    }
    let material = Material {
        colors: if options.grey {
            None
        } else {
            mesh.colors.as_deref()
        },
        normals: (!options.flat).then_some(normals.as_slice()),
        base: [0.72, 0.74, 0.78],
        light: Headlight {
            ambient: 0.25,
            diffuse: 0.75,
        },
        background: options.background,
    };
    let pixels = view.pixels();
    let mut depth = vec![0.0f32; pixels];
    let mut rgb = vec![0u8; 3 * pixels];
    render_rgbd_into(
        &positions,
        &mesh.triangles,
        &material,
        &view,
        &mut Scratch::new(),
        &mut depth,
        &mut rgb,
    );
    RgbImage::from_raw(options.width, options.height, rgb)
        .ok_or_else(|| anyhow::anyhow!("snapshot buffer has the wrong size"))
}

/// The union of boxes (for framing several meshes alike); `None` for none.
pub fn union(boxes: impl IntoIterator<Item = Aabb>) -> Option<Aabb> {
    boxes.into_iter().reduce(|a, b| Aabb {
        min: a.min.inf(&b.min),
        max: a.max.sup(&b.max),
    })
}
