//! Fitting the template to the scan: the built-in body's measurements by Levenberg-Marquardt on
//! the scan's distances to the body's signed distance field (no meshing inside the loop), a
//! similarity-like scaling for a template file, then a non-rigid refinement of the template's
//! surface onto the scan's (closest points both ways, displacements smoothed by a membrane whose
//! stiffness falls from pass to pass).

use super::align::{self, Landmark, Measurements};
use super::transfer::{JOINTS, TriangleIndex, Weights};
use crate::body::builtin::{BodyField, Shape, Style};
use crate::body::human::JOINT_PARENTS;
use anyhow::{Result, bail};
use nalgebra::{DMatrix, DVector, Point2, Point3, Rotation3, Vector3};
use rayon::prelude::*;

/// Fitted parameters: 15 measurements of the built-in body, then the placement of the body in
/// the scan's frame (translation x, y, z in mm and a turn about +Y in radians).
const P: usize = 19;

/// What one unit of the optimiser's variables is in each parameter (mm, ratios, radians): puts
/// the normal equations on a common scale.
const UNIT: [f64; P] = [
    10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 0.01, 5.0, 0.01, 0.01, 5.0,
    5.0, 5.0, 0.01,
];
const LOWER: [f64; P] = [
    800.0, 200.0, 200.0, 500.0, 400.0, 400.0, 150.0, 120.0, 300.0, 200.0, 220.0, 0.7, 0.0, 0.7,
    0.7, -150.0, -60.0, -150.0, -0.4,
];
const UPPER: [f64; P] = [
    2500.0, 700.0, 700.0, 1800.0, 1800.0, 1800.0, 600.0, 500.0, 1100.0, 700.0, 700.0, 1.4, 120.0,
    1.4, 1.4, 300.0, 100.0, 300.0, 0.4,
];
const BUST: usize = 12;

/// The built-in body placed in the scan's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placed {
    pub shape: Shape,
    /// Turn about +Y of the body in the scan's frame (radians).
    pub yaw_rad: f32,
    pub translation_mm: Vector3<f32>,
}

impl Placed {
    fn to_vec(self) -> [f64; P] {
        let s = &self.shape;
        let t = self.translation_mm;
        [
            s.height_mm,
            s.shoulder_width_mm,
            s.hip_width_mm,
            s.chest_girth_mm,
            s.waist_girth_mm,
            s.belly_girth_mm,
            s.upper_arm_girth_mm,
            s.forearm_girth_mm,
            s.thigh_girth_mm,
            s.calf_girth_mm,
            s.neck_girth_mm,
            s.head_scale,
            s.bust_mm,
            s.arm_scale,
            s.leg_scale,
            t.x,
            t.y,
            t.z,
            self.yaw_rad,
        ]
        .map(|v| v as f64)
    }

    fn from_vec(v: &[f64; P]) -> Self {
        let f = v.map(|x| x as f32);
        Placed {
            shape: Shape {
                height_mm: f[0],
                shoulder_width_mm: f[1],
                hip_width_mm: f[2],
                chest_girth_mm: f[3],
                waist_girth_mm: f[4],
                belly_girth_mm: f[5],
                upper_arm_girth_mm: f[6],
                forearm_girth_mm: f[7],
                thigh_girth_mm: f[8],
                calf_girth_mm: f[9],
                neck_girth_mm: f[10],
                head_scale: f[11],
                bust_mm: f[12],
                arm_scale: f[13],
                leg_scale: f[14],
            },
            translation_mm: Vector3::new(f[15], f[16], f[17]),
            yaw_rad: f[18],
        }
    }

    /// Body frame to scan frame.
    pub fn rotation(&self) -> Rotation3<f32> {
        Rotation3::from_axis_angle(&Vector3::y_axis(), self.yaw_rad)
    }

    pub fn to_scan(&self, p: &Point3<f32>) -> Point3<f32> {
        self.rotation() * p + self.translation_mm
    }
}

// ---------------------------------------------------------------------------------------------
// Measuring the template the way the scan is measured
// ---------------------------------------------------------------------------------------------

/// Boundary of the cross-section through `centre` (inside the body) in the plane spanned by
/// `u` and `v`: the first exit of 64 rays, bisected to 0.1 mm.
fn section(
    field: &BodyField,
    centre: Point3<f32>,
    u: Vector3<f32>,
    v: Vector3<f32>,
) -> Vec<Point2<f32>> {
    let h = field.shape().height_mm;
    let step = 0.004 * h;
    let reach = 0.35 * h;
    let mut out = Vec::with_capacity(64);
    for k in 0..64 {
        let a = k as f32 * std::f32::consts::TAU / 64.0;
        let dir = u * a.cos() + v * a.sin();
        let mut inside = 0.0f32;
        let mut t = step;
        let mut exit = None;
        while t <= reach {
            if field.distance(&(centre + dir * t)) > 0.0 {
                exit = Some(t);
                break;
            }
            inside = t;
            t += step;
        }
        let Some(mut outside) = exit else { continue };
        for _ in 0..12 {
            let mid = (inside + outside) / 2.0;
            if field.distance(&(centre + dir * mid)) > 0.0 {
                outside = mid;
            } else {
                inside = mid;
            }
        }
        let t = (inside + outside) / 2.0;
        out.push(Point2::new(t * a.cos(), t * a.sin()));
    }
    out
}

/// A point on the segment a-b where coordinate `axis` equals `value` (clamped to the segment).
fn along(a: Point3<f32>, b: Point3<f32>, axis: usize, value: f32) -> Point3<f32> {
    let d = b[axis] - a[axis];
    let s = if d.abs() < 1e-6 {
        0.0
    } else {
        ((value - a[axis]) / d).clamp(0.0, 1.0)
    };
    a + (b - a) * s
}

/// Girth of the body field at a landmark (mm), measured like the scan's.
pub fn field_girth(field: &BodyField, l: Landmark) -> f32 {
    let h = field.shape().height_mm;
    let j = field.joints();
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    match l {
        Landmark::Horizontal { y: fy, .. } => {
            let c = if fy > 0.8 {
                along(j[3], j[4], 1, fy * h)
            } else {
                Point3::new(0.0, fy * h, 0.0)
            };
            align::hull_perimeter(&section(field, c, x, z))
        }
        Landmark::Leg { y: fy } => {
            let yv = fy * h;
            let c = if yv > j[14].y {
                along(j[13], j[14], 1, yv)
            } else {
                along(j[14], j[15], 1, yv)
            };
            align::hull_perimeter(&section(field, c, x, z))
        }
        Landmark::Arm { x: fx } => {
            let xv = fx * h;
            let c = if xv < j[7].x {
                along(j[6], j[7], 0, xv)
            } else {
                along(j[7], j[8], 0, xv)
            };
            align::hull_perimeter(&section(field, c, y, z))
        }
    }
}

/// Width across (x) of the body field's hip section, mm.
fn field_hip_width(field: &BodyField) -> f32 {
    let h = field.shape().height_mm;
    let c = Point3::new(0.0, align::HIPS_Y * h, -0.008 * h);
    let s = section(field, c, Vector3::x(), Vector3::z());
    let (lo, hi) = s.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
        (lo.min(p.x), hi.max(p.x))
    });
    hi - lo
}

/// Fingertip x of the body's left hand (mm): the hand ellipsoid's far end.
fn hand_tip_x(shape: &Shape) -> f32 {
    shape.joint_positions()[8].x + 0.102 * shape.height_mm
}

/// The template's shape made to measure: scaled to the scan's height, then each measurement's
/// parameter multiplied by the ratio of the scan's measurement to the template's own (three
/// rounds, as the parts influence each other's sections a little), the arm length from the span.
pub fn initial_shape(template: &Shape, style: Style, m: &Measurements) -> Result<Shape> {
    let s = m.height_mm / template.height_mm;
    let mut shape = Shape {
        height_mm: m.height_mm,
        shoulder_width_mm: template.shoulder_width_mm * s,
        hip_width_mm: template.hip_width_mm * s,
        chest_girth_mm: template.chest_girth_mm * s,
        waist_girth_mm: template.waist_girth_mm * s,
        belly_girth_mm: template.belly_girth_mm * s,
        upper_arm_girth_mm: template.upper_arm_girth_mm * s,
        forearm_girth_mm: template.forearm_girth_mm * s,
        thigh_girth_mm: template.thigh_girth_mm * s,
        calf_girth_mm: template.calf_girth_mm * s,
        neck_girth_mm: template.neck_girth_mm * s,
        bust_mm: template.bust_mm * s,
        ..*template
    };
    let clampv = |v: f32, k: usize| v.clamp(LOWER[k] as f32, UPPER[k] as f32);
    for _ in 0..3 {
        let field = BodyField::new(&shape, style)?;
        let ratio = |scan: f32, l: Landmark| {
            let t = field_girth(&field, l);
            if scan > 0.0 && t > 0.0 {
                (scan / t).clamp(0.6, 1.6)
            } else {
                1.0
            }
        };
        let r_chest = ratio(m.chest_girth_mm, align::CHEST);
        let r_waist = ratio(m.waist_girth_mm, align::WAIST);
        let r_belly = ratio(m.belly_girth_mm, align::BELLY);
        let r_neck = ratio(m.neck_girth_mm, align::NECK);
        let r_thigh = ratio(m.thigh_girth_mm, align::THIGH);
        let r_calf = ratio(m.calf_girth_mm, align::CALF);
        let r_upper = ratio(m.upper_arm_girth_mm, align::UPPER_ARM);
        let r_fore = ratio(m.forearm_girth_mm, align::FOREARM);
        let hw = field_hip_width(&field);
        let r_hip = if hw > 0.0 {
            (m.hip_width_mm / hw).clamp(0.6, 1.6)
        } else {
            1.0
        };
        shape.chest_girth_mm = clampv(shape.chest_girth_mm * r_chest, 3);
        shape.waist_girth_mm = clampv(shape.waist_girth_mm * r_waist, 4);
        shape.belly_girth_mm = clampv(shape.belly_girth_mm * r_belly, 5);
        shape.upper_arm_girth_mm = clampv(shape.upper_arm_girth_mm * r_upper, 6);
        shape.forearm_girth_mm = clampv(shape.forearm_girth_mm * r_fore, 7);
        shape.thigh_girth_mm = clampv(shape.thigh_girth_mm * r_thigh, 8);
        shape.calf_girth_mm = clampv(shape.calf_girth_mm * r_calf, 9);
        shape.neck_girth_mm = clampv(shape.neck_girth_mm * r_neck, 10);
        shape.hip_width_mm = clampv(shape.hip_width_mm * r_hip, 2);
        let tip = hand_tip_x(&shape);
        let per_scale = 0.307 * shape.height_mm;
        shape.arm_scale = clampv(
            shape.arm_scale + (m.arm_span_mm / 2.0 - tip) / per_scale,
            13,
        );
    }
    Ok(shape)
}

// ---------------------------------------------------------------------------------------------
// Levenberg-Marquardt on the field
// ---------------------------------------------------------------------------------------------

/// The shape fit's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeFit {
    pub placed: Placed,
    /// Mean absolute distance of the scan samples to the fitted surface, mm.
    pub mean_distance_mm: f32,
    pub iterations: usize,
}

/// Beyond this distance (mm) a scan sample counts linearly, not quadratically (Huber): stray
/// points and holes' edges do not drag the fit.
const HUBER_MM: f32 = 10.0;

fn residuals(points: &[Point3<f32>], v: &[f64; P], style: Style) -> Option<Vec<f32>> {
    let placed = Placed::from_vec(v);
    let field = BodyField::new(&placed.shape, style).ok()?;
    let inv = placed.rotation().inverse();
    let t = placed.translation_mm;
    Some(
        points
            .par_iter()
            .with_min_len(256)
            .map(|p| field.distance(&(inv * (p - t))))
            .collect(),
    )
}

fn huber_cost(r: &[f32]) -> f64 {
    r.iter()
        .map(|&x| {
            let a = x.abs() as f64;
            let k = HUBER_MM as f64;
            if a <= k {
                0.5 * a * a
            } else {
                k * (a - 0.5 * k)
            }
        })
        .sum()
}

fn clamp_vec(v: &mut [f64; P]) {
    for k in 0..P {
        v[k] = v[k].clamp(LOWER[k], UPPER[k]);
    }
}

/// A prior on the shape: free within a plausible range around where each parameter is expected
/// (from the scan's measurements or human proportions), Gaussian beyond it. It keeps parameters
/// the surface barely pins down (shoulder breadth against arm length, on a body outside the
/// template's family) from running to their bounds, without biasing a body that lies within the
/// ranges.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub mean: [f64; P],
    /// Half width of the free range per parameter.
    pub free: [f64; P],
    /// Standard deviation beyond the free range; infinite for no prior.
    pub sigma: [f64; P],
    /// Cost of one standard deviation in mean squared scan distance (mm^2).
    pub weight_mm2: f64,
}

impl Prior {
    /// How far beyond its free range parameter `k` lies, signed, in standard deviations.
    fn excess(&self, k: usize, v: f64) -> f64 {
        if !self.sigma[k].is_finite() {
            return 0.0;
        }
        let d = v - self.mean[k];
        (d.abs() - self.free[k]).max(0.0).copysign(d) / self.sigma[k]
    }

    fn cost(&self, v: &[f64; P], n: usize) -> f64 {
        let w = self.weight_mm2 * n as f64;
        (0..P).map(|k| 0.5 * w * self.excess(k, v[k]).powi(2)).sum()
    }
}

/// Levenberg-Marquardt with IRLS (Huber) weights and forward-difference Jacobians over the
/// `active` parameters, plus the prior's quadratic terms.
fn levenberg_marquardt(
    points: &[Point3<f32>],
    start: [f64; P],
    active: &[usize],
    style: Style,
    prior: &Prior,
    max_iterations: usize,
) -> Result<([f64; P], f64, usize)> {
    let mut v = start;
    clamp_vec(&mut v);
    let Some(mut r) = residuals(points, &v, style) else {
        bail!("the starting shape is not a valid body");
    };
    let n = points.len();
    let m = active.len();
    let total = |r: &[f32], v: &[f64; P]| huber_cost(r) + prior.cost(v, n);
    let mut cost = total(&r, &v);
    let mut mu = 1e-3;
    let mut iterations = 0;
    let wp = prior.weight_mm2 * n as f64;
    for _ in 0..max_iterations {
        iterations += 1;
        let w: Vec<f64> = r
            .iter()
            .map(|&x| {
                let a = x.abs();
                if a <= HUBER_MM {
                    1.0
                } else {
                    (HUBER_MM / a) as f64
                }
            })
            .collect();
        let columns: Vec<Option<Vec<f32>>> = active
            .par_iter()
            .map(|&k| {
                let mut vk = v;
                let step = 0.1 * UNIT[k];
                // Step inwards at an upper bound so the difference stays inside the box.
                vk[k] = if v[k] + step > UPPER[k] {
                    v[k] - step
                } else {
                    v[k] + step
                };
                let rk = residuals(points, &vk, style)?;
                let dk = ((vk[k] - v[k]) / UNIT[k]) as f32;
                Some(rk.iter().zip(&r).map(|(a, b)| (a - b) / dk).collect())
            })
            .collect();
        let mut jac = DMatrix::<f64>::zeros(n, m);
        for (c, col) in columns.iter().enumerate() {
            if let Some(col) = col {
                for i in 0..n {
                    jac[(i, c)] = col[i] as f64;
                }
            }
        }
        let mut jtw = jac.transpose();
        for i in 0..n {
            for c in 0..m {
                jtw[(c, i)] *= w[i];
            }
        }
        let mut a = &jtw * &jac;
        let rv = DVector::from_iterator(n, r.iter().map(|&x| x as f64));
        let mut g = &jtw * rv;
        // The prior in the optimiser's units: residual excess / sigma, slope UNIT / sigma.
        for (c, &k) in active.iter().enumerate() {
            let e = prior.excess(k, v[k]);
            if e != 0.0 {
                let slope = UNIT[k] / prior.sigma[k];
                a[(c, c)] += wp * slope * slope;
                g[c] += wp * slope * e;
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut damped = a.clone();
            for c in 0..m {
                damped[(c, c)] += mu * a[(c, c)].max(1e-9) + 1e-9;
            }
            let Some(delta) = damped.cholesky().map(|ch| ch.solve(&(-&g))) else {
                mu *= 10.0;
                continue;
            };
            let mut cand = v;
            for (c, &k) in active.iter().enumerate() {
                cand[k] += delta[c] * UNIT[k];
            }
            clamp_vec(&mut cand);
            if let Some(rc) = residuals(points, &cand, style) {
                let cc = total(&rc, &cand);
                if cc < cost {
                    let gain = (cost - cc) / cost.max(1e-12);
                    v = cand;
                    r = rc;
                    cost = cc;
                    mu = (mu / 3.0).max(1e-7);
                    improved = gain > 1e-6;
                    break;
                }
            }
            mu *= 4.0;
        }
        if !improved {
            break;
        }
    }
    Ok((v, cost, iterations))
}

/// The shape prior: measured girths and hip width may move 8% and 5% freely, the height 5 mm;
/// shoulder breadth 0.200-0.244 of the height and arm, leg and head scales 0.92-1.08, 0.94-1.06
/// and 0.9-1.1 cover adults (biacromial breadth is about 0.23 of the stature in men, 0.22 in
/// women).
fn prior_for(start: &[f64; P], height_mm: f64, weight_mm2: f64) -> Prior {
    let mut mean = *start;
    let mut free = [0.0; P];
    let mut sigma = [f64::INFINITY; P];
    free[0] = 5.0;
    sigma[0] = 10.0;
    mean[1] = 0.222 * height_mm;
    free[1] = 0.022 * height_mm;
    sigma[1] = 0.01 * height_mm;
    free[2] = 0.05 * mean[2];
    sigma[2] = 0.05 * mean[2];
    for k in 3..=10 {
        free[k] = 0.08 * mean[k];
        sigma[k] = 0.08 * mean[k];
    }
    (mean[11], free[11], sigma[11]) = (1.0, 0.1, 0.05);
    (mean[13], free[13], sigma[13]) = (1.0, 0.08, 0.04);
    (mean[14], free[14], sigma[14]) = (1.0, 0.06, 0.03);
    Prior {
        mean,
        free,
        sigma,
        weight_mm2,
    }
}

/// Fits the built-in body's measurements and placement to scan surface samples.
pub fn fit_shape(
    points: &[Point3<f32>],
    init: &Shape,
    style: Style,
    m: &Measurements,
    prior_mm2: f64,
) -> Result<ShapeFit> {
    if points.len() < 100 {
        bail!(
            "the scan has too little surface to fit ({} samples)",
            points.len()
        );
    }
    // The template's sections are centred 0.008 of the height behind the hip joints. The fit
    // runs on points shifted by this first guess, so the translation's bounds are about it.
    let t0 = Vector3::new(
        m.centre_x_mm,
        m.floor_y_mm,
        m.centre_z_mm + 0.008 * m.height_mm,
    );
    let shifted: Vec<Point3<f32>> = points.iter().map(|p| p - t0).collect();
    let points = &shifted[..];
    let start = Placed {
        shape: *init,
        yaw_rad: 0.0,
        translation_mm: Vector3::zeros(),
    };
    let all: Vec<usize> = (0..P).filter(|&k| k != BUST).collect();
    let with_bust: Vec<usize> = (0..P).collect();
    // A bust is a part that is there or not (its blend adds a bump even at zero size), so both
    // choices are fitted and the better kept.
    let mut no_bust = start.to_vec();
    no_bust[BUST] = 0.0;
    let mut bust = start.to_vec();
    bust[BUST] = bust[BUST].max(0.012 * m.height_mm as f64);
    let prior = prior_for(&start.to_vec(), m.height_mm as f64, prior_mm2);
    let (a, b) = rayon::join(
        || levenberg_marquardt(points, no_bust, &all, style, &prior, 40),
        || levenberg_marquardt(points, bust, &with_bust, style, &prior, 40),
    );
    let (a, b) = (a?, b?);
    let (v, _, iterations) = if a.1 <= b.1 { a } else { b };
    let r = residuals(points, &v, style).unwrap_or_default();
    let mean = r.iter().map(|x| x.abs() as f64).sum::<f64>() / r.len().max(1) as f64;
    let mut placed = Placed::from_vec(&v);
    placed.translation_mm += t0;
    Ok(ShapeFit {
        placed,
        mean_distance_mm: mean as f32,
        iterations,
    })
}

// ---------------------------------------------------------------------------------------------
// A template file: scaling to the scan
// ---------------------------------------------------------------------------------------------

/// Scales a template mesh (and anything in its frame) onto the scan: height along Y, arm span
/// along X, the chest's girth ratio along Z, about the floor point below each one's centre line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisScale {
    pub scale: Vector3<f32>,
    pub from: Point3<f32>,
    pub to: Point3<f32>,
}

impl AxisScale {
    pub fn between(template: &Measurements, scan: &Measurements) -> Self {
        let sy = scan.height_mm / template.height_mm;
        let sx = scan.arm_span_mm / template.arm_span_mm;
        let sz = if template.chest_girth_mm > 0.0 && scan.chest_girth_mm > 0.0 {
            (scan.chest_girth_mm / template.chest_girth_mm).clamp(0.7 * sy, 1.4 * sy)
        } else {
            sy
        };
        AxisScale {
            scale: Vector3::new(sx, sy, sz),
            from: Point3::new(
                template.centre_x_mm,
                template.floor_y_mm,
                template.centre_z_mm,
            ),
            to: Point3::new(scan.centre_x_mm, scan.floor_y_mm, scan.centre_z_mm),
        }
    }

    pub fn apply(&self, p: &Point3<f32>) -> Point3<f32> {
        self.to + (p - self.from).component_mul(&self.scale)
    }
}

// ---------------------------------------------------------------------------------------------
// Non-rigid refinement
// ---------------------------------------------------------------------------------------------

/// Knobs of the non-rigid refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// Membrane stiffness per pass (relative to the data term), stiff first.
    pub stiffness: Vec<f32>,
    /// Correspondences further than this (mm) are ignored.
    pub max_distance_mm: f32,
    /// Correspondences whose surfaces face more apart than this (cosine) are ignored: keeps the
    /// inside of an arm from snapping to the torso.
    pub min_normal_cos: f32,
    /// Smoothing sweeps per pass.
    pub sweeps: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            stiffness: vec![16.0, 8.0, 4.0, 2.0, 1.0],
            max_distance_mm: 40.0,
            min_normal_cos: 0.3,
            sweeps: 40,
        }
    }
}

/// What the template is pulled onto: the scan's triangles, indexed, and samples of its surface
/// with their normals (for the scan-to-template direction).
#[derive(Clone, Copy)]
pub struct ScanTarget<'a> {
    pub index: &'a TriangleIndex<'a>,
    pub samples: &'a [(Point3<f32>, Vector3<f32>)],
}

/// A scan sample's pull on a template triangle: which, where (barycentric), and by how much.
type Pull = (usize, [f32; 3], Vector3<f32>);

/// Area-weighted vertex normals.
pub fn vertex_normals(positions: &[Point3<f32>], triangles: &[[u32; 3]]) -> Vec<Vector3<f32>> {
    let mut acc = vec![Vector3::zeros(); positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = (b - a).cross(&(c - a));
        for &i in t {
            acc[i as usize] += n;
        }
    }
    acc.into_iter()
        .map(|n| n.try_normalize(1e-12).unwrap_or_else(Vector3::zeros))
        .collect()
}

/// Pulls the template surface onto the scan: each pass, template vertices go towards their
/// closest scan points and scan samples pull their closest template points, the displacements
/// are smoothed over the template's edges (a membrane solved by Jacobi sweeps) and applied.
pub fn refine(
    vertices: &mut [Point3<f32>],
    triangles: &[[u32; 3]],
    adjacency: &[Vec<u32>],
    target: ScanTarget,
    options: &RefineOptions,
) {
    let (scan, samples) = (target.index, target.samples);
    let n = vertices.len();
    for &lambda in &options.stiffness {
        let normals = vertex_normals(vertices, triangles);
        let mut target = vec![Vector3::<f32>::zeros(); n];
        let mut weight = vec![0.0f32; n];
        let forward: Vec<Option<Vector3<f32>>> = vertices
            .par_iter()
            .zip(&normals)
            .map(|(v, nv)| {
                let hit = scan.closest(v)?;
                let ok = hit.distance <= options.max_distance_mm
                    && scan.normal(hit.triangle).dot(nv) >= options.min_normal_cos;
                ok.then_some(hit.point - v)
            })
            .collect();
        for (i, d) in forward.iter().enumerate() {
            if let Some(d) = d {
                target[i] += d;
                weight[i] += 1.0;
            }
        }
        {
            let index = TriangleIndex::new(vertices, triangles);
            let backward: Vec<Option<Pull>> = samples
                .par_iter()
                .map(|(s, ns)| {
                    let hit = index.closest(s)?;
                    let ok = hit.distance <= options.max_distance_mm
                        && index.normal(hit.triangle).dot(ns) >= options.min_normal_cos;
                    ok.then_some((hit.triangle, hit.bary, s - hit.point))
                })
                .collect();
            for (t, bary, d) in backward.into_iter().flatten() {
                for (k, &vi) in triangles[t].iter().enumerate() {
                    target[vi as usize] += d * bary[k];
                    weight[vi as usize] += bary[k];
                }
            }
        }
        // Mean target per vertex, then the membrane: minimise
        // sum w |u - d|^2 + lambda sum_edges |u_i - u_j|^2.
        let data: Vec<Vector3<f32>> = target
            .iter()
            .zip(&weight)
            .map(|(t, &w)| if w > 0.0 { t / w } else { Vector3::zeros() })
            .collect();
        let wdata: Vec<f32> = weight.iter().map(|w| w.min(2.0)).collect();
        let mut u = data.clone();
        for _ in 0..options.sweeps {
            u = (0..n)
                .into_par_iter()
                .map(|i| {
                    let nb = &adjacency[i];
                    let mut acc = data[i] * wdata[i];
                    for &j in nb {
                        acc += u[j as usize] * lambda;
                    }
                    let den = wdata[i] + lambda * nb.len() as f32;
                    if den > 0.0 {
                        acc / den
                    } else {
                        Vector3::zeros()
                    }
                })
                .collect();
        }
        for (v, d) in vertices.iter_mut().zip(&u) {
            *v += d;
        }
    }
}

/// Mean and 95th percentile of the distances from points to a surface, mm.
pub fn distances_to(index: &TriangleIndex, points: &[Point3<f32>]) -> (f32, f32) {
    let d: Vec<f32> = points
        .par_iter()
        .map(|p| index.closest(p).map_or(f32::INFINITY, |h| h.distance))
        .collect();
    crate::mesh::distance::summary(d)
}

// ---------------------------------------------------------------------------------------------
// Embedded deformation on the skeleton
// ---------------------------------------------------------------------------------------------

/// Knobs of the skeleton-embedded deformation.
#[derive(Debug, Clone, PartialEq)]
pub struct EmbedOptions {
    /// Per pass: (weight of keeping each joint's affine map near the identity, weight of each
    /// joint's map agreeing with where its neighbours go), both relative to the data; stiff
    /// first.
    pub schedule: Vec<(f64, f64)>,
    pub max_distance_mm: f32,
    pub min_normal_cos: f32,
    /// Weight of the point-to-point rows beside the point-to-plane ones (keeps the surface from
    /// sliding along itself).
    pub point_weight: f64,
}

impl Default for EmbedOptions {
    fn default() -> Self {
        EmbedOptions {
            schedule: vec![
                (1.0, 10.0),
                (0.3, 3.0),
                (0.1, 1.0),
                (0.05, 0.5),
                (0.03, 0.3),
                (0.03, 0.3),
                (0.03, 0.3),
            ],
            max_distance_mm: 80.0,
            min_normal_cos: 0.3,
            point_weight: 0.1,
        }
    }
}

/// Unknowns per joint: the affine map's three rows, then the joint's translation.
const NODE: usize = 12;
const NODES: usize = JOINTS;
const UNKNOWNS: usize = NODE * NODES;

/// Items per chunk of [`sum_in_order`]: fixed, so the sums' order does not depend on the
/// number of threads either.
const SUM_CHUNK: usize = 2048;

/// The normal equations `add` builds from every item, summed chunk by chunk in the items'
/// order: rayon's fold and reduce split where the thread scheduling lands, and float sums in
/// another order round differently, so the same scan would not rig byte for byte the same
/// under another load.
fn sum_in_order<T: Sync>(items: &[T], add: impl Fn(&mut Normal, usize, &T) + Sync) -> Normal {
    items
        .par_chunks(SUM_CHUNK)
        .enumerate()
        .map(|(c, chunk)| {
            let mut acc = Normal::new();
            for (k, item) in chunk.iter().enumerate() {
                add(&mut acc, c * SUM_CHUNK + k, item);
            }
            acc
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(Normal::new(), Normal::merge)
}

/// Normal equations of a linear least-squares problem in the nodes' unknowns.
struct Normal {
    ata: Vec<f64>,
    atb: Vec<f64>,
    weight: f64,
}

impl Normal {
    fn new() -> Self {
        Normal {
            ata: vec![0.0; UNKNOWNS * UNKNOWNS],
            atb: vec![0.0; UNKNOWNS],
            weight: 0.0,
        }
    }

    /// Adds the row `coeffs . x = rhs` with weight `w`.
    fn add(&mut self, coeffs: &[(usize, f64)], rhs: f64, w: f64) {
        for &(i, ci) in coeffs {
            self.atb[i] += w * ci * rhs;
            let row = &mut self.ata[i * UNKNOWNS..(i + 1) * UNKNOWNS];
            for &(j, cj) in coeffs {
                row[j] += w * ci * cj;
            }
        }
        self.weight += w;
    }

    fn merge(mut self, other: Normal) -> Normal {
        self.ata
            .iter_mut()
            .zip(&other.ata)
            .for_each(|(a, b)| *a += b);
        self.atb
            .iter_mut()
            .zip(&other.atb)
            .for_each(|(a, b)| *a += b);
        self.weight += other.weight;
        self
    }
}

/// One deformed template vertex as a linear function of the unknowns, projected on `dir`:
/// `dir . v' = coeffs . x + constant`.
fn vertex_row(
    v: &Point3<f32>,
    w: &Weights,
    nodes: &[Point3<f32>; NODES],
    dir: &Vector3<f64>,
    scale: f64,
    coeffs: &mut Vec<(usize, f64)>,
) -> f64 {
    let mut constant = 0.0;
    for j in 0..NODES {
        let wj = w[j] as f64 * scale;
        if wj <= 0.0 {
            continue;
        }
        let d = (v - nodes[j]).cast::<f64>();
        let base = NODE * j;
        for r in 0..3 {
            if dir[r] == 0.0 {
                continue;
            }
            for c in 0..3 {
                coeffs.push((base + 3 * r + c, wj * dir[r] * d[c]));
            }
            coeffs.push((base + 9 + r, wj * dir[r]));
        }
        constant += wj * dir.dot(&nodes[j].coords.cast::<f64>());
    }
    constant
}

/// The deformed position of a template vertex under the unknowns `x`.
fn deform(v: &Point3<f32>, w: &Weights, nodes: &[Point3<f32>; NODES], x: &[f64]) -> Point3<f32> {
    let mut out = Vector3::<f64>::zeros();
    for j in 0..NODES {
        let wj = w[j] as f64;
        if wj <= 0.0 {
            continue;
        }
        let d = (v - nodes[j]).cast::<f64>();
        let b = NODE * j;
        let mut p = nodes[j].coords.cast::<f64>();
        for r in 0..3 {
            p[r] += x[b + 3 * r] * d[0]
                + x[b + 3 * r + 1] * d[1]
                + x[b + 3 * r + 2] * d[2]
                + x[b + 9 + r];
        }
        out += p * wj;
    }
    Point3::from(out.cast::<f32>())
}

/// Deforms the template with one affine map per skeleton joint, blended by its skin weights
/// (embedded deformation, Sumner et al. 2007, with the skeleton as the deformation graph), fitted
/// to the scan by iterated closest points both ways: the bones stretch, thicken and bend to the
/// scan's proportions and the joints, being the graph's nodes, go where their bones put them.
/// Returns the moved joints; `vertices` are deformed in place.
pub fn embed(
    vertices: &mut [Point3<f32>],
    triangles: &[[u32; 3]],
    weights: &[Weights],
    joints: &[Point3<f32>; NODES],
    target: ScanTarget,
    height_mm: f32,
    options: &EmbedOptions,
) -> Result<[Point3<f32>; NODES]> {
    let (scan, samples) = (target.index, target.samples);
    let rest: Vec<Point3<f32>> = vertices.to_vec();
    let nodes = *joints;
    let mut x = vec![0.0f64; UNKNOWNS];
    for j in 0..NODES {
        for r in 0..3 {
            x[NODE * j + 3 * r + r] = 1.0;
        }
    }
    let mut edges: Vec<(usize, usize)> = Vec::new();
    for (k, p) in JOINT_PARENTS.iter().enumerate() {
        if let Some(p) = *p {
            edges.push((p, k));
            edges.push((k, p));
        }
    }
    let bone_mm = 0.1 * height_mm as f64;
    for &(alpha, beta) in &options.schedule {
        let normals = vertex_normals(vertices, triangles);
        let current: &[Point3<f32>] = vertices;
        // Template vertices to their closest scan points.
        let forward = sum_in_order(current, |acc, i, v| {
            let Some(hit) = scan.closest(v) else {
                return;
            };
            let n = scan.normal(hit.triangle);
            if hit.distance > options.max_distance_mm || n.dot(&normals[i]) < options.min_normal_cos
            {
                return;
            }
            let mut coeffs = Vec::with_capacity(64);
            let target = hit.point.coords.cast::<f64>();
            let n64 = n.cast::<f64>();
            let c = vertex_row(&rest[i], &weights[i], &nodes, &n64, 1.0, &mut coeffs);
            acc.add(&coeffs, n64.dot(&target) - c, 1.0);
            for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
                coeffs.clear();
                let c = vertex_row(&rest[i], &weights[i], &nodes, &axis, 1.0, &mut coeffs);
                acc.add(&coeffs, axis.dot(&target) - c, options.point_weight);
            }
        });
        // Scan samples to their closest template points.
        let index = TriangleIndex::new(current, triangles);
        let backward = sum_in_order(samples, |acc, _, (s, ns)| {
            let Some(hit) = index.closest(s) else {
                return;
            };
            if hit.distance > options.max_distance_mm
                || index.normal(hit.triangle).dot(ns) < options.min_normal_cos
            {
                return;
            }
            let tri = triangles[hit.triangle];
            let target = s.coords.cast::<f64>();
            let mut dirs = vec![(ns.cast::<f64>(), 1.0)];
            for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
                dirs.push((axis, options.point_weight));
            }
            let mut coeffs = Vec::with_capacity(192);
            for (dir, w) in dirs {
                coeffs.clear();
                let mut c = 0.0;
                for (k, &vi) in tri.iter().enumerate() {
                    let vi = vi as usize;
                    c += vertex_row(
                        &rest[vi],
                        &weights[vi],
                        &nodes,
                        &dir,
                        hit.bary[k] as f64,
                        &mut coeffs,
                    );
                }
                acc.add(&coeffs, dir.dot(&target) - c, w);
            }
        });
        let mut sys = forward.merge(backward);
        let data = sys.weight.max(1.0);
        // Neighbouring joints agree on where they go.
        let wb = beta * data / edges.len() as f64;
        for &(j, k) in &edges {
            let d = (nodes[k] - nodes[j]).cast::<f64>();
            for r in 0..3 {
                let mut coeffs: Vec<(usize, f64)> =
                    (0..3).map(|c| (NODE * j + 3 * r + c, d[c])).collect();
                coeffs.push((NODE * j + 9 + r, 1.0));
                coeffs.push((NODE * k + 9 + r, -1.0));
                sys.add(&coeffs, d[r], wb);
            }
        }
        // Each map stays near the identity (in bone-length units).
        let wa = alpha * data * bone_mm * bone_mm / (9 * NODES) as f64;
        for j in 0..NODES {
            for r in 0..3 {
                for c in 0..3 {
                    sys.add(
                        &[(NODE * j + 3 * r + c, 1.0)],
                        if r == c { 1.0 } else { 0.0 },
                        wa,
                    );
                }
            }
        }
        let a = DMatrix::from_row_slice(UNKNOWNS, UNKNOWNS, &sys.ata);
        let b = DVector::from_vec(sys.atb);
        let Some(ch) = a.cholesky() else {
            bail!("the template's deformation is under-determined (too little scan overlap)");
        };
        x = ch.solve(&b).iter().copied().collect();
        vertices
            .par_iter_mut()
            .zip(&rest)
            .zip(weights)
            .for_each(|((v, r), w)| *v = deform(r, w, &nodes, &x));
    }
    let mut moved = nodes;
    for j in 0..NODES {
        for r in 0..3 {
            moved[j][r] += x[NODE * j + 9 + r] as f32;
        }
    }
    Ok(moved)
}
