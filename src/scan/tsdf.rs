//! Step 3: a truncated signed distance volume (KinectFusion), integrated view by view, and its
//! raycast (the model's predicted surface, which registration aligns each new view against).

use crate::geom::Intrinsics;
use crate::io::depth::DepthFrame;
use nalgebra::{Matrix4, Point3, Vector3};
use rayon::prelude::*;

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
        let [nx, ny, _] = self.dims;
        let trunc = self.truncation_mm;
        let (origin, voxel) = (self.origin, self.voxel_mm);
        let (w, h) = (surface.width as i64, surface.height as i64);
        self.views = self.views.saturating_add(1);
        self.value
            .par_chunks_mut(nx * ny)
            .zip(self.weight.par_chunks_mut(nx * ny))
            .zip(self.behind.par_chunks_mut(nx * ny))
            .enumerate()
            .for_each(|(kz, ((vals, wts), behind))| {
                for j in 0..ny {
                    for i in 0..nx {
                        let p = origin + Vector3::new(i as f32, j as f32, kz as f32) * voxel;
                        let c = camera_from_model.transform_point(&p);
                        if c.z <= 0.0 {
                            continue;
                        }
                        let u = (k.fx * c.x as f64 / c.z as f64 + k.cx).round() as i64;
                        let v = (k.fy * c.y as f64 / c.z as f64 + k.cy).round() as i64;
                        if u < 0 || v < 0 || u >= w || v >= h {
                            continue;
                        }
                        let pix = (v * w + u) as usize;
                        let idx = j * nx + i;
                        let d = surface.mm[pix];
                        if d > 0.0 {
                            let sdf = d - c.z;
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
                            if b > 0.0 && b - c.z > 2.0 * trunc {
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
        let (i, j, k) = (g.x.floor(), g.y.floor(), g.z.floor());
        if i < 0.0 || j < 0.0 || k < 0.0 {
            return None;
        }
        let (i, j, k) = (i as usize, j as usize, k as usize);
        if i + 1 >= self.dims[0] || j + 1 >= self.dims[1] || k + 1 >= self.dims[2] {
            return None;
        }
        let (fx, fy, fz) = (g.x - i as f32, g.y - j as f32, g.z - k as f32);
        let mut acc = 0.0;
        for (dk, wz) in [(0, 1.0 - fz), (1, fz)] {
            for (dj, wy) in [(0, 1.0 - fy), (1, fy)] {
                for (di, wx) in [(0, 1.0 - fx), (1, fx)] {
                    let idx = self.index(i + di, j + dj, k + dk);
                    if self.weight[idx] <= 0.0 {
                        return None;
                    }
                    acc += self.value[idx] * wx * wy * wz;
                }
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
        let model_from_camera = camera_from_model
            .try_inverse()
            .unwrap_or_else(Matrix4::identity);
        let eye = model_from_camera.transform_point(&Point3::origin());
        let (w, h) = (
            (k.width as usize).div_ceil(step),
            (k.height as usize).div_ceil(step),
        );
        // The volume's depth range along the optical axis bounds the march.
        let corners: Vec<f32> = (0..8)
            .map(|c| {
                let p = self.origin
                    + Vector3::new(
                        if c & 1 != 0 { self.dims[0] as f32 } else { 0.0 },
                        if c & 2 != 0 { self.dims[1] as f32 } else { 0.0 },
                        if c & 4 != 0 { self.dims[2] as f32 } else { 0.0 },
                    ) * self.voxel_mm;
                camera_from_model.transform_point(&p).z
            })
            .collect();
        let near = corners
            .iter()
            .cloned()
            .fold(f32::INFINITY, f32::min)
            .max(100.0);
        let far = corners.iter().cloned().fold(0.0, f32::max);
        let march = self.truncation_mm * 0.5;
        let cells: Vec<Option<(Point3<f32>, Vector3<f32>)>> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let (u, v) = ((i % w) * step, (i / w) * step);
                let ray_cam = k.backproject(u as f32, v as f32, 1.0).coords;
                let dir = model_from_camera.transform_vector(&ray_cam);
                let mut z = near;
                let mut prev: Option<(f32, f32)> = None;
                while z < far {
                    let p = eye + dir * z;
                    match self.sample(&p) {
                        Some(val) => {
                            if let Some((pz, pv)) = prev {
                                if pv > 0.0 && val <= 0.0 {
                                    let t = pv / (pv - val);
                                    let zc = pz + (z - pz) * t;
                                    let hit = eye + dir * zc;
                                    let g = self.gradient(&hit)?;
                                    let n = g.try_normalize(1e-9)?;
                                    return Some((hit, n));
                                }
                                if pv < 0.0 && val > 0.0 {
                                    return None; // a back face first: not a visible surface
                                }
                            }
                            // Skip free space quickly; step finely near the surface.
                            let adv = if val > 0.9 {
                                self.truncation_mm * 0.8
                            } else {
                                march.min(self.voxel_mm)
                            };
                            prev = Some((z, val));
                            z += adv;
                        }
                        None => {
                            // Unobserved space holds no surface to find: cross it quickly.
                            prev = None;
                            z += self.truncation_mm * 0.8;
                        }
                    }
                }
                None
            })
            .collect();
        RaycastMap {
            width: w,
            height: h,
            step,
            cells,
        }
    }
}

/// The raycast surface: per (subsampled) pixel, a model-frame point and outward normal.
pub struct RaycastMap {
    pub width: usize,
    pub height: usize,
    pub step: usize,
    pub cells: Vec<Option<(Point3<f32>, Vector3<f32>)>>,
}
