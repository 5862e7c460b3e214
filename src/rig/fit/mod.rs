//! Fitting the template to the scan: the built-in body's measurements by Levenberg-Marquardt on
//! the scan's distances to the body's signed distance field (no meshing inside the loop), a
//! similarity-like scaling for a template file, then a non-rigid refinement of the template's
//! surface onto the scan's (closest points both ways, displacements smoothed by a membrane whose
//! stiffness falls from pass to pass).

use super::align::{self, Landmark, Measurements};
use super::transfer::{JOINTS, Weights};
use crate::body::builtin::{BodyField, Shape, Style};
use crate::body::human::JOINT_PARENTS;
use crate::mesh::closest::TriangleIndex;
use anyhow::{Result, bail};
use nalgebra::{DMatrix, DVector, Point2, Point3, Rotation3, Vector3};
use rayon::prelude::*;

mod embed;
mod refine;
mod shape;
pub use embed::*;
pub use refine::*;
pub use shape::*;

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
