//! Step 3: a truncated signed distance volume (KinectFusion), integrated view by view, and its
//! raycast (the model's predicted surface, which registration aligns each new view against).

use crate::geom::Intrinsics;
use crate::io::depth::DepthFrame;
use nalgebra::{Matrix4, Point3, Vector3};
use rayon::prelude::*;
use std::sync::OnceLock;

/// Where a view saw the model-frame point that a voxel holds, when not where the rigid stance
/// puts it (`None`: where it does).
pub type VoxelWarp<'a> = dyn Fn(&Point3<f32>) -> Option<Point3<f32>> + Sync + 'a;

/// A dense volume over the subject in the model frame. Values are signed distances divided by
/// the truncation (so -1..1), positive outside; weight 0 means never observed.
#[derive(Debug, Clone)]
pub struct Tsdf {
    pub origin: Point3<f32>,
    pub voxel_mm: f32,
    pub truncation_mm: f32,
    pub dims: [usize; 3],
    pub value: Vec<f32>,
    pub weight: Vec<f32>,
    /// Per voxel: how many integrated views saw it behind the subject's surface (beyond the
    /// truncation band). A voxel behind the surface in every view lies inside the visual hull.
    pub behind: Vec<u8>,
    /// Views integrated so far.
    pub views: u8,
}

impl Tsdf {
    pub fn new(min: Point3<f32>, max: Point3<f32>, voxel_mm: f32, truncation_mm: f32) -> Tsdf {
        let size = max - min;
        let dims = [
            (size.x / voxel_mm).ceil() as usize + 1,
            (size.y / voxel_mm).ceil() as usize + 1,
            (size.z / voxel_mm).ceil() as usize + 1,
        ];
        let n = dims[0] * dims[1] * dims[2];
        Tsdf {
            origin: min,
            voxel_mm,
            truncation_mm,
            dims,
            value: vec![1.0; n],
            weight: vec![0.0; n],
            behind: vec![0; n],
            views: 0,
        }
    }

    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.dims[1] + j) * self.dims[0] + i
    }

    pub fn voxel_centre(&self, i: usize, j: usize, k: usize) -> Point3<f32> {
        self.origin + Vector3::new(i as f32, j as f32, k as f32) * self.voxel_mm
    }

    /// Integrates one view. `surface` holds the subject's depth (0 elsewhere); `background` the
    /// view's other readings, which only carve free space (a voxel well in front of a reading is
    /// empty). `camera_from_model` places the volume in the view's camera.
    pub fn integrate(
        &mut self,
        surface: &DepthFrame,
        background: &DepthFrame,
        k: &Intrinsics,
        camera_from_model: &Matrix4<f32>,
    ) {
        self.integrate_warped(surface, background, k, camera_from_model, None);
    }

    /// `integrate`, with the voxels `warp` moves (model frame to model frame: where that part of
    /// the subject stood in this view, e.g. a drifted arm) looked up where it puts them.
    pub fn integrate_warped(
        &mut self,
        surface: &DepthFrame,
        background: &DepthFrame,
        k: &Intrinsics,
        camera_from_model: &Matrix4<f32>,
        warp: Option<&VoxelWarp<'_>>,
    ) {
        let [nx, ny, _] = self.dims;
        let trunc = self.truncation_mm;
        let (origin, voxel) = (self.origin, self.voxel_mm);
        let (w, h) = (surface.width as i64, surface.height as i64);
        let project = Projector::new(k, camera_from_model, w, h);
        // The voxels' model-frame x, as `origin + Vector3::new(i, j, k) * voxel` has it.
        let xs: Vec<f32> = (0..nx).map(|i| origin.x + i as f32 * voxel).collect();
        self.views = self.views.saturating_add(1);
        self.value
            .par_chunks_mut(nx * ny)
            .zip(self.weight.par_chunks_mut(nx * ny))
            .zip(self.behind.par_chunks_mut(nx * ny))
            .enumerate()
            .for_each(|(kz, ((vals, wts), behind))| {
                let (mut cam_z, mut code) = (vec![0.0f32; nx], vec![0i32; nx]);
                for j in 0..ny {
                    let row =
                        project.row(&(origin + Vector3::new(0.0, j as f32, kz as f32) * voxel));
                    row.project(&project, &xs, &mut cam_z, &mut code);
                    for i in 0..nx {
                        let moved = warp.and_then(|f| {
                            f(&(origin + Vector3::new(i as f32, j as f32, kz as f32) * voxel))
                        });
                        let (cz, pix) = if let Some(x) = moved {
                            let c = camera_from_model.transform_point(&x);
                            if c.z <= 0.0 {
                                continue;
                            }
                            let Some((u, v)) = project.pixel(&c) else {
                                continue;
                            };
                            (c.z, v * w as usize + u)
                        } else {
                            let cz = cam_z[i];
                            if cz <= 0.0 {
                                continue;
                            }
                            let pix = match code[i] {
                                -1 => continue,
                                -2 => {
                                    let Some((u, v)) = project.pixel(&row.at(xs[i])) else {
                                        continue;
                                    };
                                    v * w as usize + u
                                }
                                p => p as usize,
                            };
                            (cz, pix)
                        };
                        let idx = j * nx + i;
                        let d = surface.mm[pix];
                        if d > 0.0 {
                            let sdf = d - cz;
                            if sdf < -trunc {
                                behind[idx] = behind[idx].saturating_add(1);
                                continue;
                            }
                            let t = (sdf / trunc).min(1.0);
                            let wt = 1.0;
                            let old = wts[idx];
                            vals[idx] = (vals[idx] * old + t * wt) / (old + wt);
                            wts[idx] = old + wt;
                        } else {
                            let b = background.mm[pix];
                            if b > 0.0 && b - cz > 2.0 * trunc {
                                // Seen through: free space, a weaker vote.
                                let wt = 0.5;
                                let old = wts[idx];
                                vals[idx] = (vals[idx] * old + wt) / (old + wt);
                                wts[idx] = old + wt;
                            }
                        }
                    }
                }
            });
    }

    /// Trilinear sample of the value; `None` outside the volume or next to unobserved voxels.
    pub fn sample(&self, p: &Point3<f32>) -> Option<f32> {
        let g = (p - self.origin) / self.voxel_mm;
        // Truncation is the floor for non-negative values (and `floor` is a libm call here).
        if g.x < 0.0 || g.y < 0.0 || g.z < 0.0 {
            return None;
        }
        let (i, j, k) = (g.x as usize, g.y as usize, g.z as usize);
        if i + 1 >= self.dims[0] || j + 1 >= self.dims[1] || k + 1 >= self.dims[2] {
            return None;
        }
        let (fx, fy, fz) = (g.x - i as f32, g.y - j as f32, g.z - k as f32);
        let (sy, sz) = (self.dims[0], self.dims[0] * self.dims[1]);
        let base = self.index(i, j, k);
        let mut acc = 0.0;
        for (dk, wz) in [(0, 1.0 - fz), (sz, fz)] {
            for (dj, wy) in [(0, 1.0 - fy), (sy, fy)] {
                let row = base + dk + dj;
                let (w2, v2) = (&self.weight[row..row + 2], &self.value[row..row + 2]);
                if w2[0] <= 0.0 || w2[1] <= 0.0 {
                    return None;
                }
                acc += v2[0] * (1.0 - fx) * wy * wz;
                acc += v2[1] * fx * wy * wz;
            }
        }
        Some(acc)
    }

    fn gradient(&self, p: &Point3<f32>) -> Option<Vector3<f32>> {
        let e = self.voxel_mm;
        let d = |v: Vector3<f32>| Some(self.sample(&(p + v))? - self.sample(&(p - v))?);
        Some(Vector3::new(
            d(Vector3::x() * e)?,
            d(Vector3::y() * e)?,
            d(Vector3::z() * e)?,
        ))
    }

    /// The model's surface seen from a camera: for every `step`-th pixel, the first zero
    /// crossing (outside to inside) along its ray, as model-frame points and outward normals.
    pub fn raycast(
        &self,
        k: &Intrinsics,
        camera_from_model: &Matrix4<f32>,
        step: usize,
    ) -> RaycastMap {
        let rays = Rays::new(self, k, camera_from_model, step);
        let cells = (0..rays.width * rays.height)
            .into_par_iter()
            .map(|i| rays.cast(self, i))
            .collect();
        RaycastMap {
            width: rays.width,
            height: rays.height,
            step,
            cells,
        }
    }

    /// The same raycast, each cell cast when first asked for: registration reads only the cells
    /// its points project to, and the rays that miss the subject (the costly ones, which cross
    /// the whole volume) are mostly never cast.
    pub fn raycast_lazy(
        &self,
        k: &Intrinsics,
        camera_from_model: &Matrix4<f32>,
        step: usize,
    ) -> LazyRaycast<'_> {
        let rays = Rays::new(self, k, camera_from_model, step);
        let cells = (0..rays.width * rays.height)
            .map(|_| OnceLock::new())
            .collect();
        LazyRaycast {
            tsdf: self,
            rays,
            cells,
        }
    }
}

/// What every ray of one raycast shares.
struct Rays {
    k: Intrinsics,
    model_from_camera: Matrix4<f32>,
    eye: Point3<f32>,
    width: usize,
    height: usize,
    step: usize,
    near: f32,
    far: f32,
}

impl Rays {
    fn new(tsdf: &Tsdf, k: &Intrinsics, camera_from_model: &Matrix4<f32>, step: usize) -> Rays {
        let model_from_camera = camera_from_model
            .try_inverse()
            .unwrap_or_else(Matrix4::identity);
        let eye = model_from_camera.transform_point(&Point3::origin());
        let (width, height) = (
            (k.width as usize).div_ceil(step),
            (k.height as usize).div_ceil(step),
        );
        // The volume's depth range along the optical axis bounds the march.
        let corners: Vec<f32> = (0..8)
            .map(|c| {
                let p = tsdf.origin
                    + Vector3::new(
                        if c & 1 != 0 { tsdf.dims[0] as f32 } else { 0.0 },
                        if c & 2 != 0 { tsdf.dims[1] as f32 } else { 0.0 },
                        if c & 4 != 0 { tsdf.dims[2] as f32 } else { 0.0 },
                    ) * tsdf.voxel_mm;
                camera_from_model.transform_point(&p).z
            })
            .collect();
        let near = corners
            .iter()
            .cloned()
            .fold(f32::INFINITY, f32::min)
            .max(100.0);
        let far = corners.iter().cloned().fold(0.0, f32::max);
        Rays {
            k: *k,
            model_from_camera,
            eye,
            width,
            height,
            step,
            near,
            far,
        }
    }

    /// The first outside-to-inside zero crossing along cell `i`'s ray.
    fn cast(&self, tsdf: &Tsdf, i: usize) -> Hit {
        let (eye, far) = (self.eye, self.far);
        let march = tsdf.truncation_mm * 0.5;
        let (u, v) = ((i % self.width) * self.step, (i / self.width) * self.step);
        let ray_cam = self.k.backproject(u as f32, v as f32, 1.0).coords;
        let dir = self.model_from_camera.transform_vector(&ray_cam);
        // Where the ray lies within a voxel of the volume: outside that every sample is
        // `None`, so those steps are only counted, not sampled (the same march).
        let (enter, exit) = tsdf.ray_span(&eye, &dir)?;
        let mut z = self.near;
        let mut prev: Option<(f32, f32)> = None;
        while z < far {
            if z < enter {
                prev = None;
                z += tsdf.truncation_mm * 0.8;
                continue;
            }
            if z > exit {
                break;
            }
            let p = eye + dir * z;
            match tsdf.sample(&p) {
                Some(val) => {
                    if let Some((pz, pv)) = prev {
                        if pv > 0.0 && val <= 0.0 {
                            let t = pv / (pv - val);
                            let zc = pz + (z - pz) * t;
                            let hit = eye + dir * zc;
                            let g = tsdf.gradient(&hit)?;
                            let n = g.try_normalize(1e-9)?;
                            return Some((hit, n));
                        }
                        if pv < 0.0 && val > 0.0 {
                            return None; // a back face first: not a visible surface
                        }
                    }
                    // Skip free space quickly; step finely near the surface.
                    let adv = if val > 0.9 {
                        tsdf.truncation_mm * 0.8
                    } else {
                        march.min(tsdf.voxel_mm)
                    };
                    prev = Some((z, val));
                    z += adv;
                }
                None => {
                    // Unobserved space holds no surface to find: cross it quickly.
                    prev = None;
                    z += tsdf.truncation_mm * 0.8;
                }
            }
        }
        None
    }
}

/// A raycast whose cells are cast on first use (thread-safe; each cell is the same pure
/// function of the volume and pose as in [`Tsdf::raycast`], so the result does not depend on
/// the order of the requests).
pub struct LazyRaycast<'a> {
    tsdf: &'a Tsdf,
    rays: Rays,
    cells: Vec<OnceLock<Hit>>,
}

/// A raycast cell: the model-frame surface point and outward normal, if the ray met one.
pub type Hit = Option<(Point3<f32>, Vector3<f32>)>;

impl LazyRaycast<'_> {
    pub fn width(&self) -> usize {
        self.rays.width
    }

    pub fn height(&self) -> usize {
        self.rays.height
    }

    pub fn step(&self) -> usize {
        self.rays.step
    }

    /// Cell `i` (row-major): the model-frame surface point and outward normal, if any.
    pub fn cell(&self, i: usize) -> Hit {
        *self.cells[i].get_or_init(|| self.rays.cast(self.tsdf, i))
    }
}

impl Tsdf {
    /// The ray parameters between which `eye + dir * t` lies within a voxel of the sampled box
    /// (a margin far above rounding); `None` when it misses.
    fn ray_span(&self, eye: &Point3<f32>, dir: &Vector3<f32>) -> Option<(f32, f32)> {
        let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
        for a in 0..3 {
            let lo = self.origin[a] - self.voxel_mm;
            let hi = self.origin[a] + self.dims[a] as f32 * self.voxel_mm;
            if dir[a].abs() < 1e-12 {
                if eye[a] < lo || eye[a] > hi {
                    return None;
                }
                continue;
            }
            let (ta, tb) = ((lo - eye[a]) / dir[a], (hi - eye[a]) / dir[a]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        (t0 <= t1).then_some((t0, t1))
    }
}

/// The raycast surface: per (subsampled) pixel, a model-frame point and outward normal.
pub struct RaycastMap {
    pub width: usize,
    pub height: usize,
    pub step: usize,
    pub cells: Vec<Option<(Point3<f32>, Vector3<f32>)>>,
}

/// The integration's projection of voxels into a view, bit for bit what
/// `camera_from_model.transform_point` and `(k.fx * x as f64 / z as f64 + k.cx).round()` give,
/// but without their divisions where they cannot matter: the homogeneous divide by exactly 1
/// of a rigid transform, and the f64 divisions wherever an f32 estimate is clear of a rounding
/// boundary (see [`classify`]).
struct Projector {
    m: Matrix4<f32>,
    rigid: bool,
    k: Intrinsics,
    f32s: [f32; 4],
    width: i64,
    height: i64,
}

impl Projector {
    fn new(k: &Intrinsics, camera_from_model: &Matrix4<f32>, width: i64, height: i64) -> Projector {
        let m = *camera_from_model;
        Projector {
            m,
            rigid: m[(3, 0)] == 0.0 && m[(3, 1)] == 0.0 && m[(3, 2)] == 0.0 && m[(3, 3)] == 1.0,
            k: *k,
            f32s: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            width,
            height,
        }
    }

    /// The camera-frame points of a row of voxels (`p` at its start; x varies along it).
    fn row(&self, p: &Point3<f32>) -> Row {
        let m = &self.m;
        Row {
            m: *m,
            rigid: self.rigid,
            y: p.y,
            z: p.z,
            // nalgebra's order of operations: column by column, then the translation (and the
            // homogeneous coordinate of a rigid transform is exactly 1).
            yz: [0, 1, 2].map(|r| (m[(r, 1)] * p.y, m[(r, 2)] * p.z)),
            x_col: [m[(0, 0)], m[(1, 0)], m[(2, 0)]],
            t: [m[(0, 3)], m[(1, 3)], m[(2, 3)]],
        }
    }

    /// The pixel (column, row) of a camera-frame point with `z > 0`, if inside the image: the
    /// exact computation.
    fn pixel(&self, c: &Point3<f32>) -> Option<(usize, usize)> {
        let (z, k) = (c.z as f64, &self.k);
        let u = pixel_index(k.fx * c.x as f64 / z + k.cx, self.width)?;
        let v = pixel_index(k.fy * c.y as f64 / z + k.cy, self.height)?;
        Some((u, v))
    }
}

/// One row of voxels of [`Projector::row`].
struct Row {
    m: Matrix4<f32>,
    rigid: bool,
    y: f32,
    z: f32,
    yz: [(f32, f32); 3],
    x_col: [f32; 3],
    t: [f32; 3],
}

impl Row {
    /// Bit for bit `camera_from_model.transform_point(&Point3::new(x, y, z))`.
    #[inline(always)]
    fn at(&self, x: f32) -> Point3<f32> {
        if !self.rigid {
            return self.m.transform_point(&Point3::new(x, self.y, self.z));
        }
        let c = |r: usize| ((self.x_col[r] * x + self.yz[r].0) + self.yz[r].1) + self.t[r];
        Point3::new(c(0), c(1), c(2))
    }

    /// For a row of voxels at model-frame `xs`: their camera-frame depth (bit for bit
    /// [`Row::at`]'s) and pixel code: the row-major pixel index, -1 where the voxel surely
    /// projects outside the image, -2 where only the exact [`Projector::pixel`] can tell. A
    /// plain loop over arrays, so it vectorises.
    fn project(&self, p: &Projector, xs: &[f32], cam_z: &mut [f32], code: &mut [i32]) {
        if !self.rigid {
            for ((x, z), c) in xs.iter().zip(cam_z.iter_mut()).zip(code.iter_mut()) {
                *z = self.at(*x).z;
                *c = -2;
            }
            return;
        }
        let [fx, fy, cx, cy] = p.f32s;
        let (w, h) = (p.width as f32, p.height as f32);
        let (margin_u, margin_v) = (margin(cx), margin(cy));
        let axis =
            |r: usize, x: f32| ((self.x_col[r] * x + self.yz[r].0) + self.yz[r].1) + self.t[r];
        for ((&x, z), c) in xs.iter().zip(cam_z.iter_mut()).zip(code.iter_mut()) {
            let (px, py, pz) = (axis(0, x), axis(1, x), axis(2, x));
            let inv_z = 1.0 / pz;
            let u = classify(fx * px * inv_z + cx, w, margin_u);
            let v = classify(fy * py * inv_z + cy, h, margin_v);
            *z = pz;
            *c = if (u >= 0) & (v >= 0) {
                v * p.width as i32 + u
            } else if (u == -1) | (v == -1) {
                -1
            } else {
                -2
            };
        }
    }
}

/// The fixed part of [`classify`]'s margin for a principal point `c` (px).
fn margin(c: f32) -> f32 {
    1e-3 + 1e-5 * c.abs()
}

/// `(f * x / z + c).round()` from its f32 estimate `f * x * (1 / z) + c`: the index into `0..n`
/// where no rounding boundary lies near, -1 where it surely lies outside, -2 where the exact
/// computation must decide. The estimate (four f32 roundings, f and c as f32, then the + 0.5
/// here) is off by under 1e-4 px + 4e-7 (|estimate| + |c|); the margin, `margin(c)` +
/// 1e-5 |estimate|, is ten times that.
#[inline(always)]
fn classify(estimate: f32, n: f32, margin: f32) -> i32 {
    let err = margin + 1e-5 * estimate.abs();
    let r = estimate + 0.5;
    let t = r as i32;
    let frac = r - t as f32;
    let clear = (r > err) & (r < n - err) & (frac > err) & (frac < 1.0 - err);
    let outside = (r < -err) | (r > n + err);
    if clear {
        t
    } else if outside {
        -1
    } else {
        -2
    }
}

/// `x.round()` as an index into `0..n`, or `None` outside; exact, without the libm call that
/// `f64::round` costs on the baseline x86-64 target.
#[inline]
fn pixel_index(x: f64, n: i64) -> Option<usize> {
    // Also refuses NaN.
    if x.is_nan() || x <= -0.5 {
        return None;
    }
    let t = x as i64;
    let r = if x - t as f64 >= 0.5 { t + 1 } else { t };
    (r < n).then_some(r as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Translation3};
    use rand::{Rng, SeedableRng};

    /// The integration's projection as first written.
    fn reference(
        m: &Matrix4<f32>,
        k: &Intrinsics,
        p: &Point3<f32>,
    ) -> (f32, Option<(usize, usize)>) {
        let c = m.transform_point(p);
        let u = (k.fx * c.x as f64 / c.z as f64 + k.cx).round() as i64;
        let v = (k.fy * c.y as f64 / c.z as f64 + k.cy).round() as i64;
        let inside = u >= 0 && v >= 0 && u < k.width as i64 && v < k.height as i64;
        (c.z, inside.then_some((u as usize, v as usize)))
    }

    #[test]
    fn fast_projection_is_the_plain_one_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let k = Intrinsics::DEFAULT;
        let (origin, voxel) = (Point3::new(-1003.0, -31.5, -412.25), 5.0f32);
        let nx = 420;
        let xs: Vec<f32> = (0..nx).map(|i| origin.x + i as f32 * voxel).collect();
        let (mut cam_z, mut code) = (vec![0.0; nx], vec![0; nx]);
        let (mut checked, mut exact) = (0usize, 0usize);
        for _ in 0..60 {
            // A camera some 2-3 m away looking at the volume, turned about the vertical.
            let turn = Rotation3::from_axis_angle(&Vector3::y_axis(), rng.random_range(0.0..6.3));
            let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), rng.random_range(-0.2..0.2));
            let shift = Vector3::new(
                rng.random_range(-200.0..200.0),
                rng.random_range(-1200.0..-600.0),
                rng.random_range(2000.0..3000.0),
            );
            let m = Translation3::from(shift).to_homogeneous() * (tilt * turn).to_homogeneous();
            let project = Projector::new(&k, &m, k.width as i64, k.height as i64);
            for _ in 0..40 {
                let (j, kz) = (rng.random_range(0..400), rng.random_range(0..130));
                let start = origin + Vector3::new(0.0, j as f32, kz as f32) * voxel;
                let row = project.row(&start);
                row.project(&project, &xs, &mut cam_z, &mut code);
                for i in 0..nx {
                    let p = origin + Vector3::new(i as f32, j as f32, kz as f32) * voxel;
                    let (z, pixel) = reference(&m, &k, &p);
                    assert_eq!(
                        row.at(xs[i]).coords.map(f32::to_bits),
                        m.transform_point(&p).coords.map(f32::to_bits)
                    );
                    assert_eq!(cam_z[i].to_bits(), z.to_bits());
                    if z <= 0.0 {
                        continue;
                    }
                    let got = match code[i] {
                        -1 => None,
                        -2 => {
                            exact += 1;
                            project.pixel(&row.at(xs[i]))
                        }
                        c => Some((c as usize % 640, c as usize / 640)),
                    };
                    assert_eq!(got, pixel, "voxel {i} {j} {kz}");
                    checked += 1;
                }
            }
        }
        // All but a few per cent of the voxels are decided by the estimate alone.
        assert!(
            checked > 900_000 && exact * 20 < checked,
            "{exact} of {checked}"
        );
    }
}
