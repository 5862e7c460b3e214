//! Step 4: projective point-to-plane ICP of a view against the model's raycast surface
//! (KinectFusion), coarse to fine.

use super::tsdf::{LazyRaycast, Tsdf};
use crate::geom::Intrinsics;
use nalgebra::{
    Isometry3, Matrix4, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rayon::prelude::*;

/// Knobs of the registration, one entry per pyramid level (coarse first).
#[derive(Debug, Clone)]
pub struct IcpCriteria {
    /// Use every n-th source pixel.
    pub pixel_step: Vec<usize>,
    /// Correspondences farther apart than this are outliers (mm).
    pub max_distance_mm: Vec<f32>,
    pub iterations: Vec<usize>,
    /// Normals must agree within this angle.
    pub max_normal_deg: f32,
    /// A converged registration explains at least this fraction of the view's points.
    pub min_inlier_fraction: f32,
    /// and leaves at most this RMS point-to-plane residual (mm).
    pub max_rms_mm: f32,
}

impl Default for IcpCriteria {
    fn default() -> Self {
        IcpCriteria {
            pixel_step: vec![4, 2, 1],
            max_distance_mm: vec![80.0, 30.0, 12.0],
            iterations: vec![12, 8, 5],
            max_normal_deg: 35.0,
            min_inlier_fraction: 0.05,
            max_rms_mm: 6.0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct IcpResult {
    pub model_from_camera: Matrix4<f32>,
    pub rms_mm: f32,
    pub inlier_fraction: f32,
    pub converged: bool,
    pub iterations: usize,
}

/// Point-to-plane normal equations (left increments: rotation, then translation) summed over
/// correspondences, with their count and squared residuals: both ICPs accumulate these.
#[derive(Clone, Copy)]
struct NormalEquations {
    ata: Matrix6<f64>,
    atb: Vector6<f64>,
    n: usize,
    sq: f64,
}

impl NormalEquations {
    fn zero() -> Self {
        NormalEquations {
            ata: Matrix6::zeros(),
            atb: Vector6::zeros(),
            n: 0,
            sq: 0.0,
        }
    }

    /// A point `q` matched to the plane through `m` with unit normal `mn`.
    fn add(&mut self, q: &Point3<f32>, m: &Point3<f32>, mn: &Vector3<f32>) {
        let r = (q - m).dot(mn) as f64;
        let qc = q.coords.cross(mn);
        let j = Vector6::new(
            qc.x as f64,
            qc.y as f64,
            qc.z as f64,
            mn.x as f64,
            mn.y as f64,
            mn.z as f64,
        );
        self.ata += j * j.transpose();
        self.atb += j * r;
        self.n += 1;
        self.sq += r * r;
    }

    fn merge(self, b: Self) -> Self {
        NormalEquations {
            ata: self.ata + b.ata,
            atb: self.atb + b.atb,
            n: self.n + b.n,
            sq: self.sq + b.sq,
        }
    }

    fn rms_mm(&self) -> f32 {
        (self.sq / self.n as f64).sqrt() as f32
    }

    /// The increment that minimises the residuals (applied on the left), and whether it is
    /// small enough to stop; `None` when the system is singular.
    fn increment(&self) -> Option<(Matrix4<f32>, bool)> {
        let x = self.ata.cholesky().map(|c| c.solve(&(-self.atb)))?;
        let omega = Vector3::new(x[0], x[1], x[2]).cast::<f32>();
        let trans = Vector3::new(x[3], x[4], x[5]).cast::<f32>();
        let mut delta = Rotation3::new(omega).to_homogeneous();
        delta.fixed_view_mut::<3, 1>(0, 3).copy_from(&trans);
        Some((delta, omega.norm() < 1e-5 && trans.norm() < 0.01))
    }
}

/// Registers a view (camera-frame points and normals of its subject pixels) to the model,
/// starting from `initial` (model_from_camera). The model is raycast from the current estimate
/// at the start of each level.
pub fn register(
    points: &[Option<Point3<f32>>],
    normals: &[Option<nalgebra::Vector3<f32>>],
    width: usize,
    k: &Intrinsics,
    model: &Tsdf,
    initial: &Matrix4<f32>,
    criteria: &IcpCriteria,
) -> IcpResult {
    let mut t = *initial;
    let (mut rms, mut frac, mut iters) = (f32::INFINITY, 0.0, 0);
    let total = points.iter().filter(|p| p.is_some()).count().max(1);
    for level in 0..criteria.pixel_step.len() {
        let step = criteria.pixel_step[level];
        let max_d = criteria.max_distance_mm[level];
        let camera_from_model = t.try_inverse().unwrap_or_else(Matrix4::identity);
        let map = model.raycast_lazy(k, &camera_from_model, 2);
        let cos_n = criteria.max_normal_deg.to_radians().cos();
        for _ in 0..criteria.iterations[level] {
            iters += 1;
            let eq = accumulate(
                points,
                normals,
                width,
                step,
                &t,
                &camera_from_model,
                &map,
                k,
                max_d,
                cos_n,
            );
            if eq.n < 30 {
                break;
            }
            rms = eq.rms_mm();
            frac = (eq.n * step * step) as f32 / total as f32;
            let Some((delta, done)) = eq.increment() else {
                break;
            };
            t = delta * t;
            if done {
                break;
            }
        }
    }
    IcpResult {
        model_from_camera: t,
        rms_mm: rms,
        inlier_fraction: frac,
        converged: rms <= criteria.max_rms_mm && frac >= criteria.min_inlier_fraction,
        iterations: iters,
    }
}

#[allow(clippy::too_many_arguments)]
fn accumulate(
    points: &[Option<Point3<f32>>],
    normals: &[Option<Vector3<f32>>],
    width: usize,
    step: usize,
    model_from_camera: &Matrix4<f32>,
    map_camera_from_model: &Matrix4<f32>,
    map: &LazyRaycast,
    k: &Intrinsics,
    max_d: f32,
    cos_n: f32,
) -> NormalEquations {
    let height = points.len() / width.max(1);
    let rows: Vec<usize> = (0..height).step_by(step).collect();
    // note: rows are summed in order, not by rayon's reduce, whose split points follow the
    // thread scheduling: the same frames must give the same registration under any load.
    rows.par_iter()
        .map(|&v| {
            let mut eq = NormalEquations::zero();
            for u in (0..width).step_by(step) {
                let i = v * width + u;
                let (Some(p), Some(pn)) = (points[i], normals[i]) else {
                    continue;
                };
                let q = model_from_camera.transform_point(&p);
                let qn = model_from_camera.transform_vector(&pn);
                let c = map_camera_from_model.transform_point(&q);
                if c.z <= 0.0 {
                    continue;
                }
                let mu = ((k.fx * c.x as f64 / c.z as f64 + k.cx) / map.step() as f64).round();
                let mv = ((k.fy * c.y as f64 / c.z as f64 + k.cy) / map.step() as f64).round();
                if mu < 0.0 || mv < 0.0 || mu >= map.width() as f64 || mv >= map.height() as f64 {
                    continue;
                }
                let Some((m, mn)) = map.cell(mv as usize * map.width() + mu as usize) else {
                    continue;
                };
                // The view's normals face its camera; the model's point outwards: both outward here.
                if qn.dot(&mn) < cos_n {
                    continue;
                }
                if (q - m).norm() > max_d {
                    continue;
                }
                eq.add(&q, &m, &mn);
            }
            eq
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(NormalEquations::zero(), NormalEquations::merge)
}

/// A pairwise registration: where view `b` saw the subject against where view `a` did.
#[derive(Debug, Clone)]
pub struct PairResult {
    /// Maps view `a`'s subject points onto view `b`'s (camera frame, mm).
    pub b_from_a: Isometry3<f32>,
    pub rms_mm: f32,
    /// Fraction of `a`'s points matched on `b`'s surface at the last level.
    pub inlier_fraction: f32,
    /// The point-to-plane normal matrix at the result (left increments, `b`'s camera frame):
    /// how firmly each direction of the motion is held, for the pose graph.
    pub information: Matrix6<f64>,
    pub converged: bool,
}

/// Registers view `a`'s subject (vertex and normal maps) onto view `b`'s, starting from
/// `initial` (`b_from_a`): point-to-plane with projective association into `b`'s maps, coarse
/// to fine, as KinectFusion tracks frame to frame (Open3D's pairwise step of multiway
/// registration).
#[allow(clippy::too_many_arguments)]
pub fn register_pair(
    a_points: &[Option<Point3<f32>>],
    a_normals: &[Option<Vector3<f32>>],
    b_points: &[Option<Point3<f32>>],
    b_normals: &[Option<Vector3<f32>>],
    width: usize,
    k: &Intrinsics,
    initial: &Isometry3<f32>,
    criteria: &IcpCriteria,
) -> PairResult {
    let mut t = initial.to_homogeneous();
    let (mut rms, mut frac) = (f32::INFINITY, 0.0);
    let mut information = Matrix6::zeros();
    let total = a_points.iter().filter(|p| p.is_some()).count().max(1);
    let cos_n = criteria.max_normal_deg.to_radians().cos();
    let height = b_points.len() / width.max(1);
    for level in 0..criteria.pixel_step.len() {
        let step = criteria.pixel_step[level];
        let max_d = criteria.max_distance_mm[level];
        for _ in 0..criteria.iterations[level] {
            let eq = accumulate_pair(
                a_points, a_normals, b_points, b_normals, width, height, step, &t, k, max_d, cos_n,
            );
            if eq.n < 30 {
                break;
            }
            rms = eq.rms_mm();
            frac = (eq.n * step * step) as f32 / total as f32;
            information = eq.ata;
            let Some((delta, done)) = eq.increment() else {
                break;
            };
            t = delta * t;
            if done {
                break;
            }
        }
    }
    let rotation = Rotation3::from_matrix_unchecked(t.fixed_view::<3, 3>(0, 0).into_owned());
    let b_from_a = Isometry3::from_parts(
        Translation3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&rotation),
    );
    PairResult {
        b_from_a,
        rms_mm: rms,
        inlier_fraction: frac,
        information,
        converged: rms <= criteria.max_rms_mm && frac >= criteria.min_inlier_fraction,
    }
}

#[allow(clippy::too_many_arguments)]
fn accumulate_pair(
    a_points: &[Option<Point3<f32>>],
    a_normals: &[Option<Vector3<f32>>],
    b_points: &[Option<Point3<f32>>],
    b_normals: &[Option<Vector3<f32>>],
    width: usize,
    height: usize,
    step: usize,
    b_from_a: &Matrix4<f32>,
    k: &Intrinsics,
    max_d: f32,
    cos_n: f32,
) -> NormalEquations {
    let rows: Vec<usize> = (0..height).step_by(step).collect();
    rows.par_iter()
        .map(|&v| {
            let mut eq = NormalEquations::zero();
            for u in (0..width).step_by(step) {
                let i = v * width + u;
                let (Some(p), Some(pn)) = (a_points[i], a_normals[i]) else {
                    continue;
                };
                let q = b_from_a.transform_point(&p);
                let qn = b_from_a.transform_vector(&pn);
                if q.z <= 0.0 {
                    continue;
                }
                let mu = (k.fx * q.x as f64 / q.z as f64 + k.cx).round();
                let mv = (k.fy * q.y as f64 / q.z as f64 + k.cy).round();
                if mu < 0.0 || mv < 0.0 || mu >= width as f64 || mv >= height as f64 {
                    continue;
                }
                let j = mv as usize * width + mu as usize;
                let (Some(m), Some(mn)) = (b_points[j], b_normals[j]) else {
                    continue;
                };
                // Both normals face the camera (each view's visible side).
                if qn.dot(&mn) < cos_n {
                    continue;
                }
                if (q - m).norm() > max_d {
                    continue;
                }
                eq.add(&q, &m, &mn);
            }
            eq
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(NormalEquations::zero(), NormalEquations::merge)
}
