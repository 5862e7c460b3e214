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

#[cfg(test)]
mod tests {
    use super::*;

    /// A 160x120 depth camera, 60 degrees across: 7 mm pixels at 1 m, fine enough for the
    /// pixel grid not to limit the answer, small enough to be quick.
    const K: Intrinsics = Intrinsics {
        width: 160,
        height: 120,
        fx: 140.0,
        fy: 140.0,
        cx: 79.5,
        cy: 59.5,
    };

    /// Three balls about 1 m in front of the scene's camera (centre, radius, mm): three centres
    /// hold a rigid motion in every direction.
    const BALLS: [([f32; 3], f32); 3] = [
        ([-150.0, -80.0, 1000.0], 120.0),
        ([170.0, 40.0, 950.0], 140.0),
        ([0.0, 160.0, 1050.0], 100.0),
    ];

    /// The wall behind the balls, tilted, through (0, 0, `WALL_MM`): its normal towards the
    /// camera. Balls alone let the first, coarse steps slide off them.
    const WALL_MM: f32 = 1180.0;

    fn wall_normal() -> Vector3<f32> {
        Vector3::new(0.2, 0.1, -1.0).normalize()
    }

    /// Where a unit ray first meets the balls and the wall, with the normal facing back along
    /// the ray.
    fn cast(eye: &Point3<f32>, dir: &Vector3<f32>) -> Option<(Point3<f32>, Vector3<f32>)> {
        let mut best: Option<(f32, Vector3<f32>)> = None;
        for (c, r) in BALLS {
            let c = Point3::from(c);
            let oc = eye - c;
            let b = oc.dot(dir);
            let disc = b * b - (oc.norm_squared() - r * r);
            let t = -b - disc.max(0.0).sqrt();
            if disc >= 0.0 && t > 0.0 && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, (eye + dir * t - c) / r));
            }
        }
        let n = wall_normal();
        let den = n.dot(dir);
        let t = (n.z * WALL_MM - n.dot(&eye.coords)) / den;
        if den.abs() > 1e-6 && t > 0.0 && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, if den < 0.0 { n } else { -n }));
        }
        best.map(|(t, n)| (eye + dir * t, n))
    }

    type Maps = (Vec<Option<Point3<f32>>>, Vec<Option<Vector3<f32>>>);

    /// The vertex and normal maps (camera frame) of a view whose camera sits at `scene_from_view`.
    fn view(scene_from_view: &Isometry3<f32>) -> Maps {
        let eye = scene_from_view * Point3::origin();
        let view_from_scene = scene_from_view.inverse();
        (0..K.height * K.width)
            .map(|i| {
                let (u, v) = ((i % K.width) as f64, (i / K.width) as f64);
                let ray = Vector3::new(((u - K.cx) / K.fx) as f32, ((v - K.cy) / K.fy) as f32, 1.0);
                let hit = cast(&eye, &(scene_from_view * ray).normalize());
                (
                    hit.map(|(p, _)| view_from_scene * p),
                    hit.map(|(_, n)| view_from_scene * n),
                )
            })
            .unzip()
    }

    /// A motion of 3 degrees and 27 mm, about what hand-held views differ by frame to frame.
    fn motion() -> Isometry3<f32> {
        Isometry3::new(
            Vector3::new(20.0, -10.0, 15.0),
            Vector3::new(0.3, 1.0, 0.2).normalize() * 3f32.to_radians(),
        )
    }

    /// How far apart two rigid motions are: degrees and mm.
    fn apart(a: &Isometry3<f32>, b: &Isometry3<f32>) -> (f32, f32) {
        let d = a.inverse() * b;
        (
            d.rotation.angle().to_degrees(),
            (a.translation.vector - b.translation.vector).norm(),
        )
    }

    #[test]
    fn a_pair_is_registered_within_half_a_mm_and_a_tenth_of_a_degree() {
        let truth = motion();
        let (bp, bn) = view(&Isometry3::identity());
        let (ap, an) = view(&truth);
        let criteria = IcpCriteria::default();
        let r = register_pair(
            &ap,
            &an,
            &bp,
            &bn,
            160,
            &K,
            &Isometry3::identity(),
            &criteria,
        );
        let (deg, mm) = apart(&truth, &r.b_from_a);
        assert!(deg < 0.1 && mm < 0.5, "{deg} degrees, {mm} mm off");
        assert!(r.converged && r.rms_mm < 0.2, "rms {} mm", r.rms_mm);
        assert!(r.inlier_fraction > 0.8, "{}", r.inlier_fraction);
        // The start is 3 degrees off: that must have been worth correcting.
        assert!(apart(&truth, &Isometry3::identity()).0 > 2.9);
    }

    #[test]
    fn a_view_is_registered_onto_the_model_volume_within_half_a_mm() {
        // The scene's signed distances in a volume, as fusion would have left them (the wall
        // as far as the volume reaches).
        let mut model = Tsdf::new(
            Point3::new(-330.0, -260.0, 760.0),
            Point3::new(370.0, 320.0, 1300.0),
            4.0,
            16.0,
        );
        let [nx, ny, nz] = model.dims;
        for (k, j, i) in
            (0..nz).flat_map(|k| (0..ny).flat_map(move |j| (0..nx).map(move |i| (k, j, i))))
        {
            let p = model.voxel_centre(i, j, k);
            let d = BALLS
                .iter()
                .map(|(c, r)| (p - Point3::from(*c)).norm() - r)
                .fold(
                    wall_normal().dot(&p.coords) - wall_normal().z * WALL_MM,
                    f32::min,
                );
            let at = model.index(i, j, k);
            model.value[at] = (d / model.truncation_mm).clamp(-1.0, 1.0);
            model.weight[at] = 1.0;
        }
        let truth = motion();
        let (points, normals) = view(&truth);
        let criteria = IcpCriteria::default();
        let r = register(
            &points,
            &normals,
            160,
            &K,
            &model,
            &Matrix4::identity(),
            &criteria,
        );
        let m = r.model_from_camera;
        let found = Isometry3::from_parts(
            Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(
                &m.fixed_view::<3, 3>(0, 0).into_owned(),
            )),
        );
        let (deg, mm) = apart(&truth, &found);
        assert!(deg < 0.1 && mm < 0.5, "{deg} degrees, {mm} mm off");
        assert!(r.converged && r.rms_mm < 0.5, "{r:?}");
    }

    #[test]
    fn too_few_correspondences_leave_the_start_unconverged() {
        let truth = motion();
        let (bp, bn) = view(&Isometry3::identity());
        let (mut ap, an) = view(&truth);
        // 20 points: fewer than the 30 that one step of the solve needs.
        ap.iter_mut()
            .filter(|p| p.is_some())
            .skip(20)
            .for_each(|p| *p = None);
        let start = Isometry3::translation(5.0, 0.0, 0.0);
        let criteria = IcpCriteria::default();
        let r = register_pair(&ap, &an, &bp, &bn, 160, &K, &start, &criteria);
        assert!(!r.converged && r.rms_mm.is_infinite(), "{r:?}");
        let (deg, mm) = apart(&start, &r.b_from_a);
        assert!(deg < 1e-4 && mm < 1e-4, "moved {deg} degrees, {mm} mm");
        // Nothing to register onto: an empty second view, and a volume never observed.
        let nothing = vec![None; ap.len()];
        let (all, _) = view(&truth);
        let r = register_pair(
            &all,
            &an,
            &nothing,
            &vec![None; ap.len()],
            160,
            &K,
            &start,
            &criteria,
        );
        assert!(!r.converged && r.inlier_fraction == 0.0, "{r:?}");
        let empty = Tsdf::new(
            Point3::new(-300.0, -300.0, 700.0),
            Point3::new(300.0, 300.0, 1300.0),
            8.0,
            24.0,
        );
        let r = register(&all, &an, 160, &K, &empty, &Matrix4::identity(), &criteria);
        assert!(
            !r.converged && r.iterations <= criteria.pixel_step.len(),
            "{r:?}"
        );
        assert_eq!(r.model_from_camera, Matrix4::identity());
    }
}
