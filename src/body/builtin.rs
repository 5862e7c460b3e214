//! The built-in parametric body: a smooth, watertight human surface generated from a skeleton and
//! shape parameters, rigged by construction. It is the tool's embedded default (no download) and
//! the ground truth of every synthetic test.
//!
//! The surface is the zero set of a signed distance field: a lofted elliptic torso, round cones
//! along the limbs, ellipsoids for head, hands, feet and bust, blended with smooth unions. Marching
//! tetrahedra extract it (closed and manifold by construction), vertices are projected back onto
//! the field's zero set, and skin weights come from each vertex's distance to the parts, which
//! belong to the joints that move them.

use super::human::{self, JOINT_NAMES};
use super::sdf::{Primitive, smooth_min};
use super::{Model, Rig, SkinWeights};
use crate::mesh::Mesh;
use crate::mesh::iso::{Grid, extract};
use anyhow::{Result, bail};
use nalgebra::{Point3, Vector3};
use std::f32::consts::PI;

/// Body measurements, mm. Girths are circumferences.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    pub height_mm: f32,
    /// Biacromial breadth (shoulder tip to shoulder tip).
    pub shoulder_width_mm: f32,
    /// Bitrochanteric breadth (the hips' widest point).
    pub hip_width_mm: f32,
    pub chest_girth_mm: f32,
    pub waist_girth_mm: f32,
    /// Girth at the navel.
    pub belly_girth_mm: f32,
    pub upper_arm_girth_mm: f32,
    pub forearm_girth_mm: f32,
    pub thigh_girth_mm: f32,
    pub calf_girth_mm: f32,
    pub neck_girth_mm: f32,
    /// Head size relative to an average head for the height (1 = average).
    pub head_scale: f32,
    /// Forward protrusion of the bust beyond the chest ellipse (0 for none).
    pub bust_mm: f32,
    /// Arm length relative to the average proportion for the height (1 = average).
    pub arm_scale: f32,
    /// Leg length (hip height) relative to the average proportion for the height.
    pub leg_scale: f32,
}

/// The method's four subjects (Section 6.1): two men and two women of low and high BMI.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    M1,
    F1,
    M2,
    F2,
}

impl Preset {
    pub const ALL: [Preset; 4] = [Preset::M1, Preset::F1, Preset::M2, Preset::F2];

    pub fn name(self) -> &'static str {
        match self {
            Preset::M1 => "M1",
            Preset::F1 => "F1",
            Preset::M2 => "M2",
            Preset::F2 => "F2",
        }
    }

    pub fn parse(name: &str) -> Option<Preset> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name().eq_ignore_ascii_case(name))
    }

    /// Height (m) and mass (kg) of the subject.
    pub fn height_mass(self) -> (f32, f32) {
        match self {
            Preset::M1 => (1.78, 85.0),
            Preset::F1 => (1.58, 47.0),
            Preset::M2 => (1.90, 80.0),
            Preset::F2 => (1.71, 67.0),
        }
    }

    /// Measurements chosen to give each subject's height and mass (anthropometric tables for the
    /// BMI class: a stocky man, a slight woman, a tall lean man, a curvy woman).
    pub fn shape(self) -> Shape {
        let mm = |cm: f32| cm * 10.0;
        match self {
            Preset::M1 => Shape {
                height_mm: 1780.0,
                shoulder_width_mm: mm(41.5),
                hip_width_mm: mm(36.0),
                chest_girth_mm: mm(106.0),
                waist_girth_mm: mm(96.0),
                belly_girth_mm: mm(100.0),
                upper_arm_girth_mm: mm(34.0),
                forearm_girth_mm: mm(29.0),
                thigh_girth_mm: mm(60.0),
                calf_girth_mm: mm(40.0),
                neck_girth_mm: mm(41.0),
                head_scale: 1.0,
                bust_mm: 0.0,
                arm_scale: 1.0,
                leg_scale: 1.0,
            },
            Preset::F1 => Shape {
                height_mm: 1580.0,
                shoulder_width_mm: mm(32.5),
                hip_width_mm: mm(32.0),
                chest_girth_mm: mm(79.0),
                waist_girth_mm: mm(61.0),
                belly_girth_mm: mm(66.0),
                upper_arm_girth_mm: mm(22.5),
                forearm_girth_mm: mm(20.5),
                thigh_girth_mm: mm(46.0),
                calf_girth_mm: mm(31.0),
                neck_girth_mm: mm(29.5),
                head_scale: 1.04,
                bust_mm: 18.0,
                arm_scale: 0.95,
                leg_scale: 0.97,
            },
            Preset::M2 => Shape {
                height_mm: 1900.0,
                shoulder_width_mm: mm(45.5),
                hip_width_mm: mm(33.5),
                chest_girth_mm: mm(97.0),
                waist_girth_mm: mm(81.0),
                belly_girth_mm: mm(84.0),
                upper_arm_girth_mm: mm(29.0),
                forearm_girth_mm: mm(26.5),
                thigh_girth_mm: mm(54.0),
                calf_girth_mm: mm(37.5),
                neck_girth_mm: mm(38.0),
                head_scale: 0.97,
                bust_mm: 0.0,
                arm_scale: 1.04,
                leg_scale: 1.03,
            },
            Preset::F2 => Shape {
                height_mm: 1710.0,
                shoulder_width_mm: mm(36.5),
                hip_width_mm: mm(38.5),
                chest_girth_mm: mm(95.0),
                waist_girth_mm: mm(77.0),
                belly_girth_mm: mm(88.0),
                upper_arm_girth_mm: mm(29.0),
                forearm_girth_mm: mm(24.0),
                thigh_girth_mm: mm(60.0),
                calf_girth_mm: mm(37.5),
                neck_girth_mm: mm(33.0),
                head_scale: 1.0,
                bust_mm: 32.0,
                arm_scale: 0.97,
                leg_scale: 0.985,
            },
        }
    }
}

/// How the surface is made: the smooth blended body, or the method's baseline of hard-unioned
/// capsules and ellipsoids (model P).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Smooth,
    Primitives,
}

/// Which colour region a part paints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Paint {
    Skin,
    Shirt,
    Trousers,
    Shoes,
    Hair,
}

impl Paint {
    fn rgb(self) -> [f32; 3] {
        match self {
            Paint::Skin => [0.87, 0.67, 0.55],
            Paint::Shirt => [0.20, 0.42, 0.70],
            Paint::Trousers => [0.22, 0.22, 0.26],
            Paint::Shoes => [0.45, 0.28, 0.15],
            Paint::Hair => [0.25, 0.16, 0.09],
        }
    }
}

/// One piece of the body: a primitive, the joint it moves with, and its colour.
#[derive(Debug, Clone, Copy)]
struct Part {
    shape: Primitive,
    joint: usize,
    paint: Paint,
}

/// Elliptic torso cross-section at a height: half width, half depth, centre z (mm).
#[derive(Debug, Clone, Copy)]
struct Section {
    y: f32,
    a: f32,
    b: f32,
    z: f32,
}

/// A group of parts that blend with each other and with the torso, but only hard-union with the
/// other groups (so the two thighs never web together).
#[derive(Debug, Clone)]
struct Group {
    parts: Vec<usize>,
    k_torso: f32,
    k_chain: f32,
    min: Point3<f32>,
    max: Point3<f32>,
}

/// The body as a field: what the mesher samples and what skin weights are measured against.
#[derive(Debug, Clone)]
pub struct BodyField {
    shape: Shape,
    style: Style,
    joints: [Point3<f32>; 21],
    sections: Vec<Section>,
    parts: Vec<Part>,
    groups: Vec<Group>,
}

/// The parts of a body and their blending groups, as they are added.
#[derive(Default)]
struct Parts {
    parts: Vec<Part>,
    groups: Vec<Group>,
}

impl Parts {
    /// Adds `parts_of` as one group blending with the torso by `k_torso` and among itself by
    /// `k_chain` (mm), its bounds padded by the blend so the field's culling stays exact.
    fn add_group(&mut self, parts_of: Vec<Part>, k_torso: f32, k_chain: f32) {
        let parts = &mut self.parts;
        let first = parts.len();
        parts.extend(parts_of);
        let idx: Vec<usize> = (first..parts.len()).collect();
        let (mut min, mut max) = parts[first].shape.bounds();
        for &i in &idx {
            let (a, b) = parts[i].shape.bounds();
            min = min.inf(&a);
            max = max.sup(&b);
        }
        let pad = Vector3::repeat(k_torso.max(k_chain) + 5.0);
        self.groups.push(Group {
            parts: idx,
            k_torso,
            k_chain,
            min: min - pad,
            max: max + pad,
        });
    }
}

fn part(shape: Primitive, name: &str, paint: Paint) -> Part {
    Part {
        shape,
        joint: joint(name),
        paint,
    }
}

/// Radius of a circle of the given girth.
fn r_of(girth: f32) -> f32 {
    girth / (2.0 * PI)
}

/// `l_NAME` for the left side (+1), `r_NAME` for the right (-1).
fn side_name(side: f32, name: &str) -> String {
    if side > 0.0 {
        format!("l_{name}")
    } else {
        format!("r_{name}")
    }
}

/// The torso loft's cross-sections, crotch to shoulders.
fn torso_sections(shape: &Shape, j: &[Point3<f32>; 21]) -> Vec<Section> {
    let h = shape.height_mm;
    let hip_a = shape.hip_width_mm / 2.0;
    let waist_a = ellipse_a(shape.waist_girth_mm, 0.74);
    let belly_a = ellipse_a(shape.belly_girth_mm, 0.80);
    let chest_a = ellipse_a(shape.chest_girth_mm, 0.68);
    let top_a = (shape.shoulder_width_mm / 2.0 - 0.03 * h).max(chest_a * 0.8);
    vec![
        Section {
            y: j[13].y - 0.045 * h,
            a: hip_a * 0.80,
            b: hip_a * 0.55,
            z: -0.004 * h,
        },
        Section {
            y: j[13].y,
            a: hip_a,
            b: hip_a * 0.70,
            z: -0.008 * h,
        },
        Section {
            y: 0.575 * h,
            a: belly_a,
            b: belly_a * 0.80,
            z: 0.004 * h,
        },
        Section {
            y: 0.625 * h,
            a: waist_a,
            b: waist_a * 0.74,
            z: 0.0,
        },
        Section {
            y: 0.72 * h,
            a: chest_a,
            b: chest_a * 0.68,
            z: 0.004 * h,
        },
        Section {
            y: 0.77 * h,
            a: (chest_a + top_a) / 2.0,
            b: chest_a * 0.64,
            z: 0.0,
        },
        Section {
            y: 0.812 * h,
            a: top_a * 0.92,
            b: chest_a * 0.50,
            z: -0.008 * h,
        },
    ]
}

/// Neck, head, jaw and nose.
fn head_parts(shape: &Shape, j: &[Point3<f32>; 21]) -> Vec<Part> {
    let h = shape.height_mm;
    let hs = shape.head_scale;
    let head_r = Vector3::new(0.044 * h * hs, 0.066 * h * hs, 0.056 * h * hs);
    let head_c = Point3::new(0.0, h - head_r.y, 0.006 * h);
    let neck_r = r_of(shape.neck_girth_mm);
    vec![
        part(
            Primitive::RoundCone {
                // From the root of the neck (0.808 of the height, the shoulders'
                // level), below the neck joint: the cervical joint sits inside the
                // neck's base, above where its surface widens into the shoulders.
                a: Point3::new(j[3].x, 0.808 * h, j[3].z),
                b: j[4] + Vector3::new(0.0, 0.02 * h, 0.004 * h),
                ra: neck_r * 1.08,
                rb: neck_r * 0.95,
            },
            "neck",
            Paint::Skin,
        ),
        part(Primitive::ellipsoid(head_c, head_r), "head", Paint::Skin),
        part(
            Primitive::ellipsoid(
                head_c + Vector3::new(0.0, -0.042 * h * hs, 0.018 * h * hs),
                Vector3::new(0.032 * h * hs, 0.030 * h * hs, 0.036 * h * hs),
            ),
            "head",
            Paint::Skin,
        ),
        part(
            Primitive::ellipsoid(
                head_c + Vector3::new(0.0, -0.004 * h * hs, head_r.z - 0.002 * h),
                Vector3::new(0.008 * h, 0.014 * h, 0.010 * h),
            ),
            "head",
            Paint::Skin,
        ),
    ]
}

/// One arm (`side` +1 left, -1 right): collar, shoulder, upper arm, forearm, hand, thumb.
fn arm_parts(shape: &Shape, j: &[Point3<f32>; 21], side: f32) -> Vec<Part> {
    let h = shape.height_mm;
    let (collar, sh, el, wr) = if side > 0.0 {
        (j[5], j[6], j[7], j[8])
    } else {
        (j[9], j[10], j[11], j[12])
    };
    let ua = r_of(shape.upper_arm_girth_mm);
    let fa = r_of(shape.forearm_girth_mm);
    let dir = Vector3::new(side, 0.0, 0.0);
    let hand_c = wr + dir * (0.052 * h);
    vec![
        part(
            Primitive::capsule(
                collar + Vector3::new(0.0, 0.004 * h, -0.01 * h),
                sh + Vector3::new(-side * 0.01 * h, 0.008 * h, 0.0),
                0.035 * h * 0.7,
            ),
            &side_name(side, "collar"),
            Paint::Shirt,
        ),
        part(
            Primitive::ellipsoid(
                sh + Vector3::new(side * 0.004 * h, 0.002 * h, 0.0),
                Vector3::new(ua * 1.25, ua * 1.2, ua * 1.15),
            ),
            &side_name(side, "shoulder"),
            Paint::Shirt,
        ),
        part(
            Primitive::RoundCone {
                a: sh,
                b: el,
                ra: ua * 1.02,
                rb: fa * 0.82,
            },
            &side_name(side, "shoulder"),
            Paint::Shirt,
        ),
        part(
            Primitive::RoundCone {
                a: el,
                b: el + dir * (0.05 * h),
                ra: fa * 0.82,
                rb: fa,
            },
            &side_name(side, "elbow"),
            Paint::Skin,
        ),
        part(
            Primitive::RoundCone {
                a: el + dir * (0.05 * h),
                b: wr,
                ra: fa,
                rb: fa * 0.58,
            },
            &side_name(side, "elbow"),
            Paint::Skin,
        ),
        part(
            Primitive::ellipsoid(hand_c, Vector3::new(0.05 * h, 0.012 * h, 0.023 * h)),
            &side_name(side, "wrist"),
            Paint::Skin,
        ),
        part(
            Primitive::RoundCone {
                a: wr + Vector3::new(side * 0.012 * h, -0.002 * h, 0.014 * h),
                b: wr + Vector3::new(side * 0.04 * h, -0.004 * h, 0.032 * h),
                ra: 0.0075 * h,
                rb: 0.0055 * h,
            },
            &side_name(side, "wrist"),
            Paint::Skin,
        ),
    ]
}

/// One leg (`side` +1 left, -1 right): thigh, knee to calf, calf to ankle, foot, toes.
fn leg_parts(shape: &Shape, j: &[Point3<f32>; 21], side: f32) -> Vec<Part> {
    let h = shape.height_mm;
    let (hip, knee, ankle, toe) = if side > 0.0 {
        (j[13], j[14], j[15], j[16])
    } else {
        (j[17], j[18], j[19], j[20])
    };
    let th = r_of(shape.thigh_girth_mm);
    let ca = r_of(shape.calf_girth_mm);
    let calf_max = knee + (ankle - knee) * 0.28 + Vector3::new(0.0, 0.0, -0.006 * h);
    let foot_len = 0.152 * h;
    let heel_z = ankle.z - 0.03 * h;
    let foot_c = Point3::new((ankle.x + toe.x) / 2.0, 0.021 * h, heel_z + foot_len / 2.0);
    vec![
        part(
            Primitive::RoundCone {
                a: hip + Vector3::new(0.0, 0.012 * h, -0.004 * h),
                b: knee,
                ra: th * 1.0,
                rb: ca * 0.90,
            },
            &side_name(side, "hip"),
            Paint::Trousers,
        ),
        part(
            Primitive::RoundCone {
                a: knee,
                b: calf_max,
                ra: ca * 0.88,
                rb: ca,
            },
            &side_name(side, "knee"),
            Paint::Trousers,
        ),
        part(
            Primitive::RoundCone {
                a: calf_max,
                b: ankle + Vector3::new(0.0, 0.3 * ca, 0.0),
                ra: ca,
                rb: ca * 0.55,
            },
            &side_name(side, "knee"),
            Paint::Trousers,
        ),
        part(
            Primitive::ellipsoid(foot_c, Vector3::new(0.030 * h, 0.024 * h, foot_len / 2.0)),
            &side_name(side, "ankle"),
            Paint::Shoes,
        ),
        part(
            Primitive::ellipsoid(
                Point3::new(toe.x, 0.016 * h, toe.z),
                Vector3::new(0.030 * h, 0.017 * h, 0.03 * h),
            ),
            &side_name(side, "toe"),
            Paint::Shoes,
        ),
    ]
}

/// The two breasts of a body with a bust.
fn bust_parts(shape: &Shape) -> Vec<Part> {
    let h = shape.height_mm;
    let chest_a = ellipse_a(shape.chest_girth_mm, 0.68);
    let chest_b = chest_a * 0.68;
    let r = 0.035 * h + shape.bust_mm * 0.3;
    let mut bust = Vec::new();
    for side in [1.0f32, -1.0] {
        bust.push(part(
            Primitive::ellipsoid(
                Point3::new(
                    side * 0.052 * h,
                    0.715 * h,
                    0.004 * h + chest_b + shape.bust_mm - r * 0.9,
                ),
                Vector3::new(r * 1.05, r, r * 0.9),
            ),
            "chest",
            Paint::Shirt,
        ));
    }
    bust
}

fn joint(name: &str) -> usize {
    JOINT_NAMES
        .iter()
        .position(|n| *n == name)
        .expect("a tracker joint name")
}

/// Semi-axis `a` of an ellipse with girth `g` and depth ratio `b / a = r` (Ramanujan).
fn ellipse_a(g: f32, r: f32) -> f32 {
    g / (PI * (3.0 * (1.0 + r) - ((3.0 + r) * (1.0 + 3.0 * r)).sqrt()))
}

impl Shape {
    pub fn validate(&self) -> Result<()> {
        let vals = [
            self.height_mm,
            self.shoulder_width_mm,
            self.hip_width_mm,
            self.chest_girth_mm,
            self.waist_girth_mm,
            self.belly_girth_mm,
            self.upper_arm_girth_mm,
            self.forearm_girth_mm,
            self.thigh_girth_mm,
            self.calf_girth_mm,
            self.neck_girth_mm,
            self.head_scale,
            self.arm_scale,
            self.leg_scale,
        ];
        if vals.iter().any(|v| !v.is_finite() || *v <= 0.0) || !self.bust_mm.is_finite() {
            bail!("body shape has a non-positive or non-finite measurement: {self:?}");
        }
        if !(800.0..=2500.0).contains(&self.height_mm) {
            bail!("body height {} mm is outside 800..2500 mm", self.height_mm);
        }
        Ok(())
    }

    /// Rest-pose joint centres (T-pose, avatar frame), from segment proportions of the height
    /// (Drillis and Contini) and the shoulder and hip breadths.
    pub fn joint_positions(&self) -> [Point3<f32>; 21] {
        let h = self.height_mm;
        let p = Point3::new;
        let sh_x = self.shoulder_width_mm / 2.0 - 0.012 * h;
        let sh_y = 0.808 * h;
        let el_x = sh_x + 0.172 * h * self.arm_scale;
        let wr_x = el_x + 0.135 * h * self.arm_scale;
        let hip_x = 0.26 * self.hip_width_mm;
        let hip_y = 0.50 * h * self.leg_scale;
        // Feet a little apart, as people stand to be scanned.
        let knee_x = hip_x + 0.022 * h;
        let ankle_x = hip_x + 0.042 * h;
        let ankle_y = human::ANKLE_HEIGHT * h;
        let knee_y = ankle_y + (hip_y - ankle_y) * 0.528;
        [
            p(0.0, hip_y + 0.03 * h, 0.0), // pelvis
            // spine
            human::spine_position(0.0, h, p(hip_x, hip_y, 0.0), p(-hip_x, hip_y, 0.0)),
            p(0.0, 0.70 * h, -0.004 * h), // chest
            p(0.0, sh_y + human::NECK_ABOVE_SHOULDERS * h, -0.010 * h), // neck
            p(0.0, 0.885 * h, -0.004 * h), // head
            p(0.020 * h, 0.800 * h, 0.006 * h), // l_collar
            p(sh_x, sh_y, -0.004 * h),    // l_shoulder
            p(el_x, sh_y, -0.004 * h),    // l_elbow
            p(wr_x, sh_y, -0.004 * h),    // l_wrist
            p(-0.020 * h, 0.800 * h, 0.006 * h),
            p(-sh_x, sh_y, -0.004 * h),
            p(-el_x, sh_y, -0.004 * h),
            p(-wr_x, sh_y, -0.004 * h),
            p(hip_x, hip_y, 0.0),                        // l_hip
            p(knee_x, knee_y, 0.0),                      // l_knee
            p(ankle_x, ankle_y, -0.006 * h),             // l_ankle
            p(ankle_x + 0.01 * h, 0.012 * h, 0.092 * h), // l_toe
            p(-hip_x, hip_y, 0.0),
            p(-knee_x, knee_y, 0.0),
            p(-ankle_x, ankle_y, -0.006 * h),
            p(-ankle_x - 0.01 * h, 0.012 * h, 0.092 * h),
        ]
    }
}

impl BodyField {
    /// The field of a body of `shape`: the torso loft and the head, arm, leg (and bust) parts
    /// in their blending groups.
    pub fn new(shape: &Shape, style: Style) -> Result<Self> {
        shape.validate()?;
        let h = shape.height_mm;
        let j = shape.joint_positions();
        let sections = torso_sections(shape, &j);
        let mut body = Parts::default();
        body.add_group(head_parts(shape, &j), 0.045 * h * 0.5, 0.02 * h);
        for side in [1.0f32, -1.0] {
            body.add_group(arm_parts(shape, &j, side), 0.022 * h, 0.014 * h);
        }
        for side in [1.0f32, -1.0] {
            body.add_group(leg_parts(shape, &j, side), 0.03 * h, 0.012 * h);
        }
        if shape.bust_mm > 0.0 {
            body.add_group(bust_parts(shape), 0.03 * h, 0.0);
        }
        Ok(BodyField {
            shape: *shape,
            style,
            joints: j,
            sections,
            parts: body.parts,
            groups: body.groups,
        })
    }

    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    pub fn joints(&self) -> &[Point3<f32>; 21] {
        &self.joints
    }

    /// The torso section at height `y`, smoothly interpolated between the keys.
    fn section_at(&self, y: f32) -> Section {
        let s = &self.sections;
        if y <= s[0].y {
            return s[0];
        }
        for w in s.windows(2) {
            if y <= w[1].y {
                let t = (y - w[0].y) / (w[1].y - w[0].y);
                let t = t * t * (3.0 - 2.0 * t);
                let lerp = |a: f32, b: f32| a + (b - a) * t;
                return Section {
                    y,
                    a: lerp(w[0].a, w[1].a),
                    b: lerp(w[0].b, w[1].b),
                    z: lerp(w[0].z, w[1].z),
                };
            }
        }
        s[s.len() - 1]
    }

    /// Distance to the torso: an elliptic loft capped top and bottom, rounded at the caps; for
    /// the primitives model, three ellipsoids (pelvis, abdomen, chest) through the same sections.
    fn torso(&self, p: &Point3<f32>) -> f32 {
        if self.style == Style::Primitives {
            return self
                .torso_primitives()
                .iter()
                .map(|e| e.distance(p))
                .fold(f32::INFINITY, f32::min);
        }
        let bottom = self.sections[0].y;
        let top = self.sections[self.sections.len() - 1].y;
        let s = self.section_at(p.y.clamp(bottom, top));
        let q = nalgebra::Vector2::new(p.x / s.a, (p.z - s.z) / s.b);
        let k0 = q.norm();
        let k1 = nalgebra::Vector2::new(p.x / (s.a * s.a), (p.z - s.z) / (s.b * s.b)).norm();
        let d_xz = if k1 < 1e-9 {
            -s.a.min(s.b)
        } else {
            k0 * (k0 - 1.0) / k1
        };
        // Round the caps with a radius that keeps them inside the section.
        let round = 0.35 * s.b;
        let d_y = (bottom + round - p.y).max(p.y - (top - round));
        let dx = d_xz + round;
        let outside = nalgebra::Vector2::new(dx.max(0.0), d_y.max(0.0)).norm();
        outside + dx.max(d_y).min(0.0) - round
    }

    fn torso_primitives(&self) -> [Primitive; 3] {
        let s = &self.sections;
        let ell = |lo: &Section, hi: &Section, w: &Section| {
            let half_h = (hi.y - lo.y) / 2.0;
            Primitive::ellipsoid(
                Point3::new(0.0, (lo.y + hi.y) / 2.0, w.z),
                Vector3::new(w.a, half_h * 1.15, w.b),
            )
        };
        // Pelvis: crotch to belly; abdomen: hips to chest; chest: waist to shoulders.
        [
            ell(&s[0], &s[2], &s[1]),
            ell(&s[1], &s[4], &s[3]),
            ell(&s[3], &s[6], &s[4]),
        ]
    }

    /// Signed distance (approximately; exact far from the blends) to the body surface, mm.
    pub fn distance(&self, p: &Point3<f32>) -> f32 {
        let torso = self.torso(p);
        let mut d = torso;
        for g in &self.groups {
            if p.x < g.min.x
                || p.y < g.min.y
                || p.z < g.min.z
                || p.x > g.max.x
                || p.y > g.max.y
                || p.z > g.max.z
            {
                continue;
            }
            let mut chain = f32::INFINITY;
            for &i in &g.parts {
                let di = self.parts[i].shape.distance(p);
                chain = match self.style {
                    Style::Smooth => smooth_min(chain, di, g.k_chain),
                    Style::Primitives => chain.min(di),
                };
            }
            let blended = match self.style {
                Style::Smooth => smooth_min(torso, chain, g.k_torso),
                Style::Primitives => torso.min(chain),
            };
            d = d.min(blended);
        }
        // The soles stand flat on the floor.
        d.max(-p.y)
    }

    fn gradient(&self, p: &Point3<f32>) -> Vector3<f32> {
        let e = 0.5;
        let dx = Vector3::new(e, 0.0, 0.0);
        let dy = Vector3::new(0.0, e, 0.0);
        let dz = Vector3::new(0.0, 0.0, e);
        Vector3::new(
            self.distance(&(p + dx)) - self.distance(&(p - dx)),
            self.distance(&(p + dy)) - self.distance(&(p - dy)),
            self.distance(&(p + dz)) - self.distance(&(p - dz)),
        ) / (2.0 * e)
    }

    /// Per-part distances of a point, and the torso's, as (joint, paint, distance).
    fn part_distances(&self, p: &Point3<f32>, out: &mut Vec<(usize, Paint, f32)>) {
        out.clear();
        let torso = self.torso(p);
        // The torso moves with pelvis, spine and chest by height.
        let h = self.shape.height_mm;
        let ramps = [
            (joint("pelvis"), f32::NEG_INFINITY, 0.565 * h),
            (joint("spine"), 0.565 * h, 0.665 * h),
            (joint("chest"), 0.665 * h, f32::INFINITY),
        ];
        let blend = 0.03 * h;
        let paint = if p.y < 0.545 * h {
            Paint::Trousers
        } else {
            Paint::Shirt
        };
        for (j, lo, hi) in ramps {
            // Distance grows with how far outside the band the point lies, so neighbours blend.
            let outside = (lo - p.y).max(p.y - hi).max(0.0);
            out.push((j, paint, torso + outside * outside / blend));
        }
        for part in &self.parts {
            out.push((part.joint, part.paint, part.shape.distance(p)));
        }
    }

    /// Skin weights of a surface point: a softmax of the parts' distances (4 strongest kept).
    fn weights_and_paint(
        &self,
        p: &Point3<f32>,
        scratch: &mut Vec<(usize, Paint, f32)>,
    ) -> (Vec<(usize, f32)>, Paint) {
        self.part_distances(p, scratch);
        let sigma = 0.007 * self.shape.height_mm;
        let dmin = scratch.iter().map(|x| x.2).fold(f32::INFINITY, f32::min);
        let mut best = (f32::INFINITY, Paint::Skin);
        let mut w: Vec<(usize, f32)> = Vec::new();
        for &(j, paint, d) in scratch.iter() {
            if d < best.0 {
                best = (d, paint);
            }
            let x = (d - dmin) / sigma;
            if x < 6.0 {
                w.push((j, (-x).exp()));
            }
        }
        let mut paint = best.1;
        let h = self.shape.height_mm;
        // Hair on the top and back of the head.
        if paint == Paint::Skin && p.y > 0.90 * h && (p.y > 0.955 * h || p.z < 0.0) {
            paint = Paint::Hair;
        }
        (w, paint)
    }

    /// The field's surface at the given grid step, as extracted (many triangles: `models`
    /// decimates it to a working size before [`BodyField::rig_mesh`] rigs it).
    pub fn surface(&self, grid_mm: f32) -> Result<Mesh> {
        let step = grid_mm;
        if !(step.is_finite() && (2.0..=40.0).contains(&step)) {
            bail!("grid step {step} mm is outside 2..40 mm");
        }
        let (mut min, mut max) = (
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.0, self.shape.height_mm, 0.0),
        );
        for g in &self.groups {
            min = min.inf(&g.min);
            max = max.sup(&g.max);
        }
        for s in &self.sections {
            min = min.inf(&Point3::new(-s.a, s.y, s.z - s.b));
            max = max.sup(&Point3::new(s.a, s.y, s.z + s.b));
        }
        let pad = Vector3::repeat(2.0 * step);
        let origin = min - pad;
        let span = (max + pad) - origin;
        let dims = [
            (span.x / step).ceil() as usize + 1,
            (span.y / step).ceil() as usize + 1,
            (span.z / step).ceil() as usize + 1,
        ];
        let grid = Grid::sample(origin, step, dims, |p| self.distance(&p));
        let mut mesh = extract(&grid, 0.0);
        self.project_to_surface(&mut mesh);
        Ok(mesh)
    }

    /// Newton steps along the field's gradient: marching tetrahedra interpolate linearly between
    /// samples, which cuts corners off curved surfaces.
    fn project_to_surface(&self, mesh: &mut Mesh) {
        use rayon::prelude::*;
        mesh.positions.par_iter_mut().for_each(|p| {
            for _ in 0..3 {
                let d = self.distance(p);
                if d.abs() < 0.01 {
                    break;
                }
                let g = self.gradient(p);
                let n2 = g.norm_squared();
                if n2 < 1e-6 {
                    break;
                }
                let step = g * (d / n2);
                // Never move further than a grid cell's worth: keeps triangles from folding.
                let len = step.norm();
                let limit = 4.0;
                *p -= if len > limit {
                    step * (limit / len)
                } else {
                    step
                };
            }
        });
    }

    /// Skin weights, colours and normals for a mesh of this body, and the rig.
    pub fn rig_mesh(&self, mut mesh: Mesh) -> Model {
        use rayon::prelude::*;
        let per_vertex: Vec<(Vec<(usize, f32)>, Paint)> = mesh
            .positions
            .par_iter()
            .map_init(Vec::new, |scratch, p| self.weights_and_paint(p, scratch))
            .collect();
        let lists: Vec<Vec<(usize, f32)>> = per_vertex.iter().map(|(w, _)| w.clone()).collect();
        mesh.colors = Some(per_vertex.iter().map(|(_, paint)| paint.rgb()).collect());
        mesh.compute_normals();
        let skeleton = human::skeleton_from_positions(&self.joints);
        let skin = SkinWeights::from_lists(&lists, 0);
        Model {
            mesh,
            rig: Some(Rig::from_rest(skeleton, skin)),
        }
    }
}
