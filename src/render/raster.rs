//! The triangle rasterizer: fixed-point edge functions with the top-left rule, near-plane and
//! guard-band clipping in the camera frame, a z-buffer on 1/z (perspective-correct), and small
//! "shaders" that decide what a covered pixel writes (depth, colour, a coverage count).

use super::view::View;
use nalgebra::{Point3, Vector3};

/// Sub-pixel bits of the snapped vertex coordinates: 1/4096 px, finer than a GPU's 1/256 so
/// that snapping moves depth by well under 0.1 mm even on surfaces seen at grazing angles.
const SUB_BITS: u32 = 12;
const SUB: f32 = (1 << SUB_BITS) as f32;
/// Vertices projecting further than this from the tile's origin (px) are clipped in 3D against
/// the guard band first, so that fixed-point coordinates stay small.
const GUARD_PX: f32 = 65536.0;
/// Hard bound on snapped coordinates (px), 2^17: coordinates stay below 2^29 in 1/4096 px, so
/// edge functions (products of differences) stay below 2^61 in i64.
const CLAMP_PX: f32 = 131_072.0;

/// The vertex needs the clipper: in front of the near plane or beyond the guard band.
const CLIP: u8 = 1;
/// Beyond the far plane.
const FAR: u8 = 2;
/// Non-finite coordinates: triangles using it are skipped.
const BAD: u8 = 4;

#[derive(Debug, Clone, Copy, Default)]
struct Proj {
    /// Tile coordinates in 1/4096 px.
    x: i32,
    y: i32,
    inv_z: f32,
    flags: u8,
}

/// Reusable per-render memory (projected vertices). Keep one per thread and reuse it: renders
/// then allocate nothing.
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    proj: Vec<Proj>,
}

impl Scratch {
    pub fn new() -> Self {
        Self::default()
    }
}

/// A raster vertex: snapped tile coordinates and 1/z.
#[derive(Debug, Clone, Copy)]
struct FixV {
    x: i64,
    y: i64,
    inv_z: f32,
}

/// The view in the rasterizer's terms.
#[derive(Debug, Clone, Copy)]
struct Camera {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    near: f32,
    far: f32,
    inv_far: f32,
    w: i64,
    h: i64,
    cull: bool,
}

impl Camera {
    fn new(view: &View) -> Self {
        let k = view.tile_intrinsics();
        Camera {
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            near: view.near_mm(),
            far: view.far_mm(),
            inv_far: 1.0 / view.far_mm(),
            w: k.width as i64,
            h: k.height as i64,
            cull: view.culls_backfaces(),
        }
    }

    /// Tile coordinates (px) of a point with z > 0. Every path projects through here, so a
    /// vertex shared by two triangles snaps to the same fixed-point position in both.
    #[inline(always)]
    fn project(&self, p: &[f32; 3]) -> (f32, f32, f32) {
        let inv_z = 1.0 / p[2];
        (
            self.fx * p[0] * inv_z + self.cx,
            self.fy * p[1] * inv_z + self.cy,
            inv_z,
        )
    }

    /// Rounds to the nearest 1/4096 px (ties away from zero) without a libm call.
    #[inline(always)]
    fn snap(v: f32) -> i32 {
        let s = (v * SUB).clamp(-CLAMP_PX * SUB, CLAMP_PX * SUB);
        (s + 0.5f32.copysign(s)) as i32
    }

    /// Every vertex of every render goes through here: flags instead of early returns.
    #[inline(always)]
    fn vertex(&self, p: &Point3<f32>) -> Proj {
        let (x, y, inv_z) = self.project(&[p.x, p.y, p.z]);
        let finite = p.x.is_finite() & p.y.is_finite() & p.z.is_finite();
        let outside = !(x.abs() <= GUARD_PX && y.abs() <= GUARD_PX);
        let mut flags = 0;
        if !finite {
            flags |= BAD;
        }
        if p.z < self.near || outside {
            flags |= CLIP;
        }
        if p.z > self.far {
            flags |= FAR;
        }
        Proj {
            x: Self::snap(x),
            y: Self::snap(y),
            inv_z,
            flags,
        }
    }

    fn fix(&self, p: &[f32; 3]) -> FixV {
        let (x, y, inv_z) = self.project(p);
        FixV {
            x: Self::snap(x) as i64,
            y: Self::snap(y) as i64,
            inv_z,
        }
    }
}

/// One triangle as rasterized: 1/z at its three corners and, for each corner, its barycentric
/// coordinates in the source triangle (the identity unless the triangle was clipped).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RasterTri {
    pub inv_z: [f32; 3],
    pub bary: [[f32; 3]; 3],
}

const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

impl RasterTri {
    /// Perspective-correct barycentric coordinates in the source triangle of a fragment with
    /// screen-space weights `w` and interpolated `inv_z`.
    #[inline(always)]
    pub fn source_bary(&self, w: [f32; 3], inv_z: f32) -> [f32; 3] {
        let l = [
            w[0] * self.inv_z[0] / inv_z,
            w[1] * self.inv_z[1] / inv_z,
            w[2] * self.inv_z[2] / inv_z,
        ];
        let mut out = [0.0; 3];
        for (k, o) in out.iter_mut().enumerate() {
            *o = l[0] * self.bary[0][k] + l[1] * self.bary[1][k] + l[2] * self.bary[2][k];
        }
        out
    }
}

/// What a covered pixel does.
pub(crate) trait Shader {
    /// Before the fragments of source triangle `tri` (which may still cover nothing).
    #[inline(always)]
    fn begin(&mut self, _tri: usize) {}
    /// Pixel `idx` (row-major in the tile) is covered with 1/z `inv_z`; `w` are the screen-space
    /// barycentric weights of the raster triangle's corners.
    fn fragment(&mut self, idx: usize, inv_z: f32, w: [f32; 3], tri: &RasterTri);
}

/// Rasterizes `triangles` of camera-frame `positions` (mm) for `view` through `shader`.
pub(crate) fn draw<S: Shader>(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    view: &View,
    scratch: &mut Scratch,
    shader: &mut S,
) {
    let cam = Camera::new(view);
    scratch.proj.clear();
    scratch.proj.extend(positions.iter().map(|p| cam.vertex(p)));
    let proj = &scratch.proj;
    for (t, tri) in triangles.iter().enumerate() {
        let (Some(a), Some(b), Some(c)) = (
            proj.get(tri[0] as usize),
            proj.get(tri[1] as usize),
            proj.get(tri[2] as usize),
        ) else {
            continue;
        };
        let any = a.flags | b.flags | c.flags;
        if any & BAD != 0 || a.flags & b.flags & c.flags & FAR != 0 {
            continue;
        }
        if any & CLIP == 0 {
            shader.begin(t);
            let v = [a, b, c].map(|p| FixV {
                x: p.x as i64,
                y: p.y as i64,
                inv_z: p.inv_z,
            });
            raster(&cam, v, &IDENTITY, shader);
        } else {
            let p = [tri[0], tri[1], tri[2]].map(|i| {
                let q = positions[i as usize];
                [q.x, q.y, q.z]
            });
            if p.iter().all(|q| q[2] < cam.near) {
                continue;
            }
            shader.begin(t);
            clip_and_raster(&cam, p, shader);
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct ClipV {
    p: [f32; 3],
    bary: [f32; 3],
}

/// A clip plane through the camera frame: inside where `n . p + d >= 0`.
type Plane = ([f32; 3], f32);

#[inline(always)]
fn distance(plane: &Plane, p: &[f32; 3]) -> f32 {
    plane.0[0] * p[0] + plane.0[1] * p[1] + plane.0[2] * p[2] + plane.1
}

/// The point where segment `a b` crosses `plane`, computed from the endpoints in a canonical
/// order so that two triangles sharing the edge get the very same point (no cracks).
fn crossing(plane: &Plane, a: &ClipV, b: &ClipV) -> ClipV {
    let (a, b) = if a.p.partial_cmp(&b.p) == Some(std::cmp::Ordering::Greater) {
        (b, a)
    } else {
        (a, b)
    };
    let (da, db) = (distance(plane, &a.p), distance(plane, &b.p));
    let t = da / (da - db);
    let mut out = ClipV::default();
    for k in 0..3 {
        out.p[k] = a.p[k] + (b.p[k] - a.p[k]) * t;
        out.bary[k] = a.bary[k] + (b.bary[k] - a.bary[k]) * t;
    }
    out
}

/// Most corners a triangle can have after five planes.
const MAX_POLY: usize = 8;

fn clip_and_raster<S: Shader>(cam: &Camera, p: [[f32; 3]; 3], shader: &mut S) {
    let g = GUARD_PX;
    let planes: [Plane; 5] = [
        ([0.0, 0.0, 1.0], -cam.near),
        ([-cam.fx, 0.0, g - cam.cx], 0.0),
        ([cam.fx, 0.0, g + cam.cx], 0.0),
        ([0.0, -cam.fy, g - cam.cy], 0.0),
        ([0.0, cam.fy, g + cam.cy], 0.0),
    ];
    let mut poly = [ClipV::default(); MAX_POLY + 1];
    let mut next = [ClipV::default(); MAX_POLY + 1];
    for k in 0..3 {
        poly[k] = ClipV {
            p: p[k],
            bary: IDENTITY[k],
        };
    }
    let mut n = 3;
    for plane in &planes {
        let mut m = 0;
        for i in 0..n {
            let a = &poly[i];
            let b = &poly[(i + 1) % n];
            let (ia, ib) = (distance(plane, &a.p) >= 0.0, distance(plane, &b.p) >= 0.0);
            if ia && m < MAX_POLY {
                next[m] = *a;
                m += 1;
            }
            if ia != ib && m < MAX_POLY {
                next[m] = crossing(plane, a, b);
                m += 1;
            }
        }
        std::mem::swap(&mut poly, &mut next);
        n = m;
        if n < 3 {
            return;
        }
    }
    let fixed: [FixV; MAX_POLY + 1] = poly.map(|v| {
        if v.p[2] > 0.0 {
            cam.fix(&v.p)
        } else {
            FixV {
                x: 0,
                y: 0,
                inv_z: 0.0,
            }
        }
    });
    for i in 1..n - 1 {
        let bary = [poly[0].bary, poly[i].bary, poly[i + 1].bary];
        raster(cam, [fixed[0], fixed[i], fixed[i + 1]], &bary, shader);
    }
}

/// Top-left rule for edge `a -> b` of a triangle with positive area (interior where the edge
/// function is positive, tile y pointing down): a pixel centre exactly on the edge belongs to the
/// triangle only on a left edge (going up) or a top edge (horizontal, going right). Returns the
/// bias added to the edge function before the `>= 0` test.
#[inline(always)]
fn bias(a: &FixV, b: &FixV) -> i64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    if dy < 0 || (dy == 0 && dx > 0) { 0 } else { -1 }
}

#[inline(always)]
fn raster<S: Shader>(cam: &Camera, v: [FixV; 3], bary: &[[f32; 3]; 3], shader: &mut S) {
    let [v0, mut v1, mut v2] = v;
    let sub = 1i64 << SUB_BITS;
    let min_x = v0.x.min(v1.x).min(v2.x);
    let max_x = v0.x.max(v1.x).max(v2.x);
    let min_y = v0.y.min(v1.y).min(v2.y);
    let max_y = v0.y.max(v1.y).max(v2.y);
    // Pixel centres sit on multiples of `sub`; keep those inside the box and the tile.
    let x_lo = ((min_x + sub - 1) >> SUB_BITS).max(0);
    let x_hi = (max_x >> SUB_BITS).min(cam.w - 1);
    let y_lo = ((min_y + sub - 1) >> SUB_BITS).max(0);
    let y_hi = (max_y >> SUB_BITS).min(cam.h - 1);
    if x_lo > x_hi || y_lo > y_hi {
        return;
    }
    let mut area = (v1.x - v0.x) * (v2.y - v0.y) - (v1.y - v0.y) * (v2.x - v0.x);
    if area == 0 {
        return;
    }
    // Front faces (counter-clockwise seen from outside) have negative area in y-down pixels.
    if area > 0 && cam.cull {
        return;
    }
    let mut corners = [0usize, 1, 2];
    if area < 0 {
        std::mem::swap(&mut v1, &mut v2);
        corners.swap(1, 2);
        area = -area;
    }
    let tri = RasterTri {
        inv_z: [v0.inv_z, v1.inv_z, v2.inv_z],
        bary: [bary[corners[0]], bary[corners[1]], bary[corners[2]]],
    };
    // Edge k is opposite corner k; E_k(p) = (b - a) x (p - a).
    let edges = [(v1, v2), (v2, v0), (v0, v1)];
    let px = x_lo * sub;
    let py = y_lo * sub;
    let mut row = [0i64; 3];
    let mut step_x = [0i64; 3];
    let mut step_y = [0i64; 3];
    let mut biases = [0i64; 3];
    for (k, (a, b)) in edges.iter().enumerate() {
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        biases[k] = bias(a, b);
        row[k] = dx * (py - a.y) - dy * (px - a.x) + biases[k];
        step_x[k] = -dy * sub;
        step_y[k] = dx * sub;
    }
    let inv_area = 1.0 / area as f32;
    let w = cam.w as usize;
    for y in y_lo..=y_hi {
        let mut e = row;
        let base = y as usize * w;
        for x in x_lo..=x_hi {
            if (e[0] | e[1] | e[2]) >= 0 {
                let wts = [
                    (e[0] - biases[0]) as f32 * inv_area,
                    (e[1] - biases[1]) as f32 * inv_area,
                    (e[2] - biases[2]) as f32 * inv_area,
                ];
                let inv_z = wts[0] * tri.inv_z[0] + wts[1] * tri.inv_z[1] + wts[2] * tri.inv_z[2];
                if inv_z >= cam.inv_far {
                    shader.fragment(base + x as usize, inv_z, wts, &tri);
                }
            }
            e[0] += step_x[0];
            e[1] += step_x[1];
            e[2] += step_x[2];
        }
        row[0] += step_y[0];
        row[1] += step_y[1];
        row[2] += step_y[2];
    }
}

/// Keeps the nearest fragment's 1/z.
struct InvDepth<'a> {
    buf: &'a mut [f32],
}

impl Shader for InvDepth<'_> {
    #[inline(always)]
    fn fragment(&mut self, idx: usize, inv_z: f32, _w: [f32; 3], _tri: &RasterTri) {
        let d = &mut self.buf[idx];
        if inv_z > *d {
            *d = inv_z;
        }
    }
}

/// Turns a buffer of 1/z (0 for background) into depth in mm in place.
fn inv_to_depth(buf: &mut [f32]) {
    for v in buf {
        *v = if *v > 0.0 { 1.0 / *v } else { 0.0 };
    }
}

/// Renders the depth (mm along +Z, 0 = background) of camera-frame triangles into `out`, a
/// row-major tile of `view.pixels()` values, overwriting it.
///
/// # Panics
/// If `out.len() != view.pixels()`.
pub fn render_depth_into(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    view: &View,
    scratch: &mut Scratch,
    out: &mut [f32],
) {
    assert_eq!(out.len(), view.pixels(), "depth buffer size != tile pixels");
    out.fill(0.0);
    draw(
        positions,
        triangles,
        view,
        scratch,
        &mut InvDepth { buf: &mut *out },
    );
    inv_to_depth(out);
}

/// Counts the triangles covering each pixel, without a depth test (overdraw, watertightness).
struct Count<'a> {
    buf: &'a mut [u32],
}

impl Shader for Count<'_> {
    #[inline(always)]
    fn fragment(&mut self, idx: usize, _inv_z: f32, _w: [f32; 3], _tri: &RasterTri) {
        self.buf[idx] += 1;
    }
}

/// How many triangles cover each pixel of the tile (no depth test; near/far still apply):
/// a diagnostic for overdraw and for cracks or double coverage on shared edges.
pub fn coverage(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    view: &View,
    scratch: &mut Scratch,
    out: &mut Vec<u32>,
) {
    out.clear();
    out.resize(view.pixels(), 0);
    draw(
        positions,
        triangles,
        view,
        scratch,
        &mut Count {
            buf: out.as_mut_slice(),
        },
    );
}

/// A light at the camera (a headlight) plus ambient light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Headlight {
    /// Fraction of the colour a surface shows whatever its orientation.
    pub ambient: f32,
    /// Fraction added times the cosine between the surface normal and the direction to the
    /// camera (two-sided: the absolute cosine).
    pub diffuse: f32,
}

impl Default for Headlight {
    fn default() -> Self {
        Headlight {
            ambient: 0.3,
            diffuse: 0.7,
        }
    }
}

/// How triangles are painted in colour renders.
#[derive(Debug, Clone, Copy)]
pub struct Material<'a> {
    /// Per-vertex linear RGB in 0..1 (as in `Mesh::colors`); `None` paints everything `base`.
    pub colors: Option<&'a [[f32; 3]]>,
    /// Per-vertex unit normals in the camera frame, for smooth shading; `None` shades each
    /// triangle flat with its face normal.
    pub normals: Option<&'a [Vector3<f32>]>,
    pub base: [f32; 3],
    pub light: Headlight,
    /// Colour of pixels nothing covers.
    pub background: [u8; 3],
}

impl Default for Material<'_> {
    fn default() -> Self {
        Material {
            colors: None,
            normals: None,
            base: [0.8, 0.8, 0.8],
            light: Headlight::default(),
            background: [0, 0, 0],
        }
    }
}

/// Gouraud-shaded colour and depth.
struct Paint<'a> {
    inv_z: &'a mut [f32],
    rgb: &'a mut [u8],
    positions: &'a [Point3<f32>],
    triangles: &'a [[u32; 3]],
    material: &'a Material<'a>,
    /// The current triangle's lit corner colours.
    corner: [[f32; 3]; 3],
}

impl Paint<'_> {
    fn lit(&self, n: &Vector3<f32>, p: &Point3<f32>) -> f32 {
        let to_cam = -p.coords;
        let d = n.norm() * to_cam.norm();
        let cos = if d > 0.0 {
            (n.dot(&to_cam) / d).abs()
        } else {
            0.0
        };
        self.material.light.ambient + self.material.light.diffuse * cos
    }
}

impl Shader for Paint<'_> {
    fn begin(&mut self, tri: usize) {
        let t = self.triangles[tri].map(|i| i as usize);
        let colors = self.material.colors;
        let base = self.material.base;
        let color = |i: usize| colors.and_then(|c| c.get(i).copied()).unwrap_or(base);
        let normals = self.material.normals;
        let smooth = normals.is_some_and(|n| t.iter().all(|&i| i < n.len()));
        let p = t.map(|i| self.positions[i]);
        let face = (p[1] - p[0]).cross(&(p[2] - p[0]));
        let centroid = Point3::from((p[0].coords + p[1].coords + p[2].coords) / 3.0);
        let flat = self.lit(&face, &centroid);
        for k in 0..3 {
            let s = match normals {
                Some(n) if smooth => self.lit(&n[t[k]], &p[k]),
                _ => flat,
            };
            self.corner[k] = color(t[k]).map(|c| c * s);
        }
    }

    #[inline(always)]
    fn fragment(&mut self, idx: usize, inv_z: f32, w: [f32; 3], tri: &RasterTri) {
        let d = &mut self.inv_z[idx];
        if inv_z > *d {
            *d = inv_z;
            let b = tri.source_bary(w, inv_z);
            let c = &self.corner;
            for (k, out) in self.rgb[idx * 3..idx * 3 + 3].iter_mut().enumerate() {
                let v = b[0] * c[0][k] + b[1] * c[1][k] + b[2] * c[2][k];
                *out = (v * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// Renders colour (RGB8, `material` lit by a headlight) and depth (mm, 0 = background).
///
/// # Panics
/// If `depth.len() != view.pixels()` or `rgb.len() != 3 * view.pixels()`.
pub fn render_rgbd_into(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    material: &Material,
    view: &View,
    scratch: &mut Scratch,
    depth: &mut [f32],
    rgb: &mut [u8],
) {
    assert_eq!(
        depth.len(),
        view.pixels(),
        "depth buffer size != tile pixels"
    );
    assert_eq!(
        rgb.len(),
        3 * view.pixels(),
        "colour buffer size != 3 x tile pixels"
    );
    depth.fill(0.0);
    for px in rgb.chunks_exact_mut(3) {
        px.copy_from_slice(&material.background);
    }
    let mut paint = Paint {
        inv_z: &mut *depth,
        rgb,
        positions,
        triangles,
        material,
        corner: [[0.0; 3]; 3],
    };
    draw(positions, triangles, view, scratch, &mut paint);
    inv_to_depth(depth);
}

/// Area-weighted vertex normals (unit, or zero for unused vertices) of a triangle mesh, into
/// `out` (reused without allocating once large enough).
pub fn vertex_normals(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    out: &mut Vec<Vector3<f32>>,
) {
    out.clear();
    out.resize(positions.len(), Vector3::zeros());
    for t in triangles {
        let [a, b, c] = t.map(|i| i as usize);
        let (Some(pa), Some(pb), Some(pc)) = (positions.get(a), positions.get(b), positions.get(c))
        else {
            continue;
        };
        let n = (pb - pa).cross(&(pc - pa));
        out[a] += n;
        out[b] += n;
        out[c] += n;
    }
    for n in out.iter_mut() {
        let len = n.norm();
        if len > 0.0 && len.is_finite() {
            *n /= len;
        } else {
            *n = Vector3::zeros();
        }
    }
}
