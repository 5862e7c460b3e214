//! Carrying the fitted template's rig over to the scan: the template's weights in tracker joints,
//! weight transfer with smoothing over the scan's surface (barycentric over the closest
//! template triangle, from `mesh::closest`), and joints that follow the fit.

use crate::body::human::{JOINT_NAMES, PoseMap, joint_index};
use crate::body::skin::MAX_INFLUENCES;
use crate::body::{Model, SkinWeights};
use crate::mesh::Mesh;
use crate::mesh::closest::TriangleIndex;
use anyhow::{Context, Result, bail};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

/// Joints of the tracker skeleton; every weight vector below is indexed by them.
pub const JOINTS: usize = JOINT_NAMES.len();

/// Dense per-vertex weights over the tracker joints (sum 1).
pub type Weights = [f32; JOINTS];

/// A rigged template in tracker terms: its 21 joint centres (rest pose) and each vertex's
/// weights folded onto the tracker joints (a joint the tracker lacks gives its weight to its
/// nearest tracker ancestor, so finger or twist bones still count).
pub fn tracker_rig(model: &Model) -> Result<([Point3<f32>; JOINTS], Vec<Weights>)> {
    let Some(rig) = &model.rig else {
        bail!("the template has no skeleton and skin weights (a rigged .glb or .tri is needed)");
    };
    let sk = &rig.skeleton;
    PoseMap::new(sk).context("the template's skeleton does not map onto the tracker's")?;
    let rest = sk.rest_positions();
    let mut joints = [Point3::origin(); JOINTS];
    for (k, name) in JOINT_NAMES.iter().enumerate() {
        let Some(i) = sk.find(name) else {
            bail!("the template's skeleton lacks the tracker joint {name}");
        };
        joints[k] = rest[i];
    }
    let pelvis = 0;
    let tracker_of: Vec<usize> = (0..sk.len())
        .map(|mut i| {
            loop {
                let name = &sk.joints()[i].name;
                if let Some(k) = JOINT_NAMES.iter().position(|n| n == name) {
                    break k;
                }
                match sk.joints()[i].parent {
                    Some(p) => i = p,
                    None => break pelvis,
                }
            }
        })
        .collect();
    let weights = rig
        .skin
        .joints
        .iter()
        .zip(&rig.skin.weights)
        .map(|(js, ws)| {
            let mut w = [0.0f32; JOINTS];
            for k in 0..MAX_INFLUENCES {
                if ws[k] > 0.0 {
                    w[tracker_of[js[k] as usize]] += ws[k];
                }
            }
            normalise(&mut w);
            w
        })
        .collect();
    Ok((joints, weights))
}

fn normalise(w: &mut Weights) {
    let s: f32 = w.iter().sum();
    if s > 0.0 && s.is_finite() {
        w.iter_mut().for_each(|x| *x /= s);
    } else {
        *w = [0.0; JOINTS];
        w[0] = 1.0;
    }
}

/// Keeps the four strongest influences, renormalised (ties broken by joint order).
pub fn top_four(w: &Weights) -> Weights {
    let mut order: Vec<usize> = (0..JOINTS).collect();
    order.sort_by(|&a, &b| w[b].total_cmp(&w[a]).then(a.cmp(&b)));
    let mut out = [0.0; JOINTS];
    for &j in order.iter().take(MAX_INFLUENCES) {
        out[j] = w[j].max(0.0);
    }
    normalise(&mut out);
    out
}

/// Skin weights for every scan vertex: interpolated over the closest fitted-template triangle,
/// four strongest kept, then `passes` rounds of averaging with the vertex's neighbours on the
/// scan (half self, half neighbours), four kept again and normalised.
pub fn transfer_weights(
    scan: &Mesh,
    fit_positions: &[Point3<f32>],
    fit_triangles: &[[u32; 3]],
    fit_weights: &[Weights],
    passes: usize,
) -> Result<Vec<Weights>> {
    let index = TriangleIndex::new(fit_positions, fit_triangles);
    let mut w: Vec<Weights> = scan
        .positions
        .par_iter()
        .map(|p| -> Result<Weights> {
            let hit = index
                .closest(p)
                .context("the fitted template has no triangles")?;
            let tri = index.triangle(hit.triangle);
            let mut acc = [0.0f32; JOINTS];
            for (k, &v) in tri.iter().enumerate() {
                let wv = &fit_weights[v as usize];
                for j in 0..JOINTS {
                    acc[j] += hit.bary[k] * wv[j];
                }
            }
            Ok(top_four(&acc))
        })
        .collect::<Result<_>>()?;
    if passes > 0 {
        let adjacency = vertex_adjacency(scan.positions.len(), &scan.triangles);
        for _ in 0..passes {
            w = (0..w.len())
                .into_par_iter()
                .map(|i| {
                    let nbrs = &adjacency[i];
                    if nbrs.is_empty() {
                        return w[i];
                    }
                    let mut acc = w[i].map(|x| 0.5 * x);
                    let share = 0.5 / nbrs.len() as f32;
                    for &n in nbrs {
                        for j in 0..JOINTS {
                            acc[j] += share * w[n as usize][j];
                        }
                    }
                    top_four(&acc)
                })
                .collect();
        }
    }
    Ok(w)
}

/// Neighbouring vertices of each vertex (through the triangles), sorted, without duplicates.
pub fn vertex_adjacency(vertices: usize, triangles: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut adj = vec![Vec::new(); vertices];
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            adj[a as usize].push(b);
            adj[b as usize].push(a);
        }
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    adj
}

/// Dense weights into the fixed four-influence form.
pub fn to_skin(weights: &[Weights]) -> SkinWeights {
    let lists: Vec<Vec<(usize, f32)>> = weights
        .iter()
        .map(|w| {
            w.iter()
                .enumerate()
                .filter(|(_, x)| **x > 0.0)
                .map(|(j, x)| (j, *x))
                .collect()
        })
        .collect();
    SkinWeights::from_lists(&lists, 0)
}

/// Moves each joint by the weighted mean displacement of the template vertices it dominates
/// (weight at least one half), so that the skeleton follows the non-rigid part of the fit; a
/// joint that dominates no vertex (rare) keeps its place.
pub fn carry_joints(
    joints: &[Point3<f32>; JOINTS],
    before: &[Point3<f32>],
    after: &[Point3<f32>],
    weights: &[Weights],
) -> [Point3<f32>; JOINTS] {
    let mut sum = [Vector3::<f64>::zeros(); JOINTS];
    let mut total = [0.0f64; JOINTS];
    for ((b, a), w) in before.iter().zip(after).zip(weights) {
        let d = (a - b).cast::<f64>();
        for j in 0..JOINTS {
            if w[j] >= 0.5 {
                sum[j] += d * w[j] as f64;
                total[j] += w[j] as f64;
            }
        }
    }
    let mut out = *joints;
    for j in 0..JOINTS {
        if total[j] > 0.0 {
            out[j] += (sum[j] / total[j]).cast::<f32>();
        }
    }
    out
}

/// Limb joints re-centred on their limb's cross-section: (joint, bone axis from, bone axis to,
/// where the ring sits along that axis from the joint, in fractions of the height). Wrists take
/// the ring a little up the forearm, clear of the hand. Ankles are left to `carry_joints`: a
/// ring on the shin moved them 1-2 mm off between two built-in bodies (calves differ), more
/// than it gained.
const RINGS: [(&str, &str, &str, f32); 4] = [
    ("l_wrist", "l_elbow", "l_wrist", -0.02),
    ("r_wrist", "r_elbow", "r_wrist", -0.02),
    ("l_knee", "l_hip", "l_ankle", 0.0),
    ("r_knee", "r_hip", "r_ankle", 0.0),
];

/// Half the thickness of a ring along its bone, and its reach from the bone's axis (fractions of
/// the height): a slice through one limb only, never the other leg or the torso.
const RING_HALF: f32 = 0.01;
const RING_REACH: f32 = 0.055;

/// Puts each wrist and knee across its bone where the template had it relative to the
/// surface around it. The template's joint sits at some offset from the centroid of a ring of its
/// vertices around the bone; after the fit the joint is put at the same offset from that ring's
/// new centroid, across the bone only (along the bone, `joints` stay). Template families agree
/// that wrists and knees lie near the middle of their limb's section, but their
/// surfaces differ (a straight built-in leg, MakeHuman's knees ahead of the hip-ankle line), and
/// joints carried by the mean motion of the vertices they dominate (`carry_joints`) follow the
/// bulk of the segment, not the section at the joint.
pub fn recentre_limb_joints(
    joints: &[Point3<f32>; JOINTS],
    placed_joints: &[Point3<f32>; JOINTS],
    placed: &[Point3<f32>],
    fitted: &[Point3<f32>],
    height_mm: f32,
) -> [Point3<f32>; JOINTS] {
    let mut out = *joints;
    for (joint, from, to, shift) in RINGS {
        let [j, a, b] = [joint, from, to].map(joint_index);
        let Some(axis) = (placed_joints[b] - placed_joints[a]).try_normalize(1e-6) else {
            continue;
        };
        let centre = placed_joints[j] + axis * (shift * height_mm);
        let (half, reach) = (RING_HALF * height_mm, RING_REACH * height_mm);
        let mut sum = [Vector3::<f64>::zeros(); 2];
        let mut count = 0usize;
        for (p, q) in placed.iter().zip(fitted) {
            let d = p - centre;
            let along = d.dot(&axis);
            if along.abs() > half || (d - axis * along).norm() > reach {
                continue;
            }
            sum[0] += p.coords.cast::<f64>();
            sum[1] += q.coords.cast::<f64>();
            count += 1;
        }
        if count < 8 {
            continue;
        }
        let [c0, c1] = sum.map(|s| (s / count as f64).cast::<f32>());
        let target = c1 + (placed_joints[j].coords - c0);
        let Some(now_axis) = (joints[b] - joints[a]).try_normalize(1e-6) else {
            continue;
        };
        let d = target - joints[j].coords;
        out[j] += d - now_axis * d.dot(&now_axis);
    }
    out
}

/// The crotch's height: the lowest point where the sagittal plane `x = centre.x` cuts the chosen
/// triangles between 0.3 and 0.6 of the height, within a torso's depth of `centre`; `None` when
/// the plane cuts nothing there.
fn crotch_height(
    scan: &Mesh,
    use_tri: &[bool],
    centre: &Point3<f32>,
    height_mm: f32,
) -> Option<f32> {
    let (lo, hi, reach) = (0.3 * height_mm, 0.6 * height_mm, 0.12 * height_mm);
    super::align::cut(scan, use_tri, 0, centre.x)
        .into_iter()
        .filter(|q| q.y > lo && q.y < hi && (q.z - centre.z).abs() < reach)
        .map(|q| q.y)
        .min_by(f32::total_cmp)
}

/// How far the hip joints sit above the crotch, as a fraction of the height. Both rig families
/// agree on it: the built-in presets 0.048-0.051, MakeHuman bodies 0.048-0.052 (neutral 0.050).
pub const HIP_ABOVE_CROTCH: f32 = 0.050;

/// The most the crotch may move the hips from where the fit carried them (fraction of the
/// height). The corrections measured on people were at most 0.008; a larger one means the plane
/// found something else (a skirt's hem, a blob between the legs), and the carried hips stay.
const CROTCH_MAX_SHIFT: f32 = 0.02;

/// Puts each hip joint [`HIP_ABOVE_CROTCH`] above the scan's crotch, a landmark every body
/// shows, using the scan's body triangles (`use_tri`). Hips carried by the mean motion of their
/// thighs (`carry_joints`) keep the template's proportions: the MakeHuman template's stayed
/// 11-13 mm high on the built-in bodies. A template's own offset does not carry over either:
/// fitted to MakeHuman bodies, the built-in shape's hips sat 0.055-0.057 of the height above
/// its crotch. Returns the joints and, when the crotch was not used, why.
pub fn hips_above_crotch(
    joints: &[Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    height_mm: f32,
) -> ([Point3<f32>; JOINTS], Option<String>) {
    let [pelvis, l_hip, r_hip] = ["pelvis", "l_hip", "r_hip"].map(joint_index);
    let mut out = *joints;
    let Some(crotch) = crotch_height(scan, use_tri, &joints[pelvis], height_mm) else {
        return (
            out,
            Some("no crotch found between the legs: the hips stay where the fit put them".into()),
        );
    };
    let y = crotch + HIP_ABOVE_CROTCH * height_mm;
    let shift = (y - (joints[l_hip].y + joints[r_hip].y) / 2.0).abs();
    if shift > CROTCH_MAX_SHIFT * height_mm {
        return (
            out,
            Some(format!(
                "the crotch found is {shift:.0} mm away from where the hips fit (a skirt, or \
                 something between the legs?): the hips stay where the fit put them"
            )),
        );
    }
    for h in [l_hip, r_hip] {
        out[h].y = y;
    }
    (out, None)
}

/// Knee height above the floor as a fraction of the standing height, across families: the mean
/// of the fit set of `landmarks::limbs_from_sections` (MakeHuman bodies in MPFB2's T-pose,
/// their knees at MakeHuman's own `LeftLeg`/`RightLeg` heads: 0.276-0.313, spread 0.0098).
/// No single surface landmark did better (the popliteal hollow, the calf's bulge, the leg's
/// centre line bending, the crotch height or the thigh:shank proportion: all spread 0.012-0.03
/// of the height), but the narrowest girth mixed with the height and the hips' height does
/// (`landmarks::KNEE_FROM_NARROWING`); this stays where a scan's legs give no profile. The
/// built-in bodies put theirs at 0.276-0.292 (Drillis and Contini's 0.285).
pub const KNEE_HEIGHT: f32 = 0.291;

/// The knee height of the tracker's definitions (the built-in bodies' and the MakeHuman
/// import's, least squares over the eight benchmark bodies: Drillis and Contini's 0.285), for the MakeHuman template, whose joints follow those definitions.
pub const KNEE_HEIGHT_TRACKER: f32 = 0.285;

/// Mean scan-to-fit distances (mm) between which the knees go over from the template's
/// proportions to [`KNEE_HEIGHT`]. Inside its own family a template's surface ends within
/// 0.5 mm of the scan (0.01-0.06 mm on exact surfaces, 0.39-0.47 from `avatar scan`) and its
/// knee rule is the body's; across families the fit stays 0.8-1.2 mm away and the rules
/// differ: the built-in knee sits at 0.528 of the way from ankle to hip, MakeHuman's at
/// 0.47-0.55 as its height slider goes (69 mm apart on a 2.1 m MakeHuman man), while the
/// height fraction is off by at most 14 mm on any of them.
pub const KNEE_TRUST_MM: (f32, f32) = (0.5, 0.75);

/// How much the knees follow [`KNEE_HEIGHT`] rather than the template, from the fit's mean
/// scan-to-fit distance: 0 up to `KNEE_TRUST_MM.0`, 1 from `KNEE_TRUST_MM.1`, linear between.
pub fn knee_prior_weight(scan_to_fit_mm: f32) -> f32 {
    let (lo, hi) = KNEE_TRUST_MM;
    ((scan_to_fit_mm - lo) / (hi - lo)).clamp(0.0, 1.0)
}

/// Mean distances (mm) of the scan to the fitted parametric built-in body (the shape fit,
/// before any refinement) between which the built-in template's joints go over to the rules
/// fitted to other families' own joints (`landmarks`, [`KNEE_HEIGHT`], [`ANKLE_HEIGHT_ACROSS`]).
/// Those rules change definitions, not only fits (the neck, the elbows' split, the hips'
/// breadth), so they must not reach a noisy scan of the template's own family. The shape fit
/// tells the families apart where the refined fit does not: the built-in presets' scans fit
/// their parametric body within 0.79-0.84 mm from `avatar scan` at 30 frames a view and 1.35 mm
/// at 4 (the demo test's scan), while MakeHuman bodies stay 9.4-19.9 mm away, as exact
/// surfaces (the 20 bodies of `pipeline/bench-rig-families`) and through `synth scan` -> `scan`
/// (the unseen bodies of `pipeline/bench-track`). After refinement the two overlap (0.44-0.87 mm against
/// 0.67-1.33), so [`FAMILY_TRUST_MM`] is only the fallback for a template without a shape fit.
pub const FAMILY_SHAPE_FIT_MM: (f32, f32) = (3.0, 5.0);

/// How far the built-in template's joints go over to the other families' rules, from the shape
/// fit's mean distance: 0 up to `FAMILY_SHAPE_FIT_MM.0`, 1 from `FAMILY_SHAPE_FIT_MM.1`, linear
/// between.
pub fn family_weight_from_shape_fit(shape_fit_mm: f32) -> f32 {
    let (lo, hi) = FAMILY_SHAPE_FIT_MM;
    ((shape_fit_mm - lo) / (hi - lo)).clamp(0.0, 1.0)
}

/// Mean scan-to-fit distances (mm, after refinement) between which a template file's joints
/// (no shape fit to read [`FAMILY_SHAPE_FIT_MM`] on) go over to the other families' rules: the
/// built-in presets fit within 0.01-0.06 mm on exact surfaces, 0.39-0.47 mm from `avatar scan`
/// at 30 frames a view and 0.87 mm at 4, where MakeHuman bodies stay 0.96-1.33 mm away as exact
/// surfaces (but 0.67-0.91 mm through `synth scan` -> `scan`, which smooths them).
pub const FAMILY_TRUST_MM: (f32, f32) = (0.88, 0.95);

/// How far a template file's joints go over to the other families' rules, from the fit's
/// mean scan-to-fit distance: 0 up to `FAMILY_TRUST_MM.0`, 1 from `FAMILY_TRUST_MM.1`, linear
/// between.
pub fn family_weight(scan_to_fit_mm: f32) -> f32 {
    let (lo, hi) = FAMILY_TRUST_MM;
    ((scan_to_fit_mm - lo) / (hi - lo)).clamp(0.0, 1.0)
}

/// Ankle height above the floor across families, as a fraction of the standing height: the
/// fit set of `landmarks::limbs_from_sections` (MakeHuman bodies in MPFB2's T-pose) has its
/// ankles at 0.0430-0.0485, mean 0.0449, where the built-in bodies define theirs at
/// `human::ANKLE_HEIGHT` (0.043).
pub const ANKLE_HEIGHT_ACROSS: f32 = 0.0449;

/// Moves each ankle along its knee-to-ankle line until its height is `weight` of the way from
/// where it is to `fraction` of the height above the floor ([`ANKLE_HEIGHT_ACROSS`],
/// `human::ANKLE_HEIGHT`), as the knees go to
/// theirs (the same weight: both follow the population where the template's family does not
/// explain the scan). Across families the carried ankles sat up to 10 mm high on MakeHuman's
/// men, whose ankles are at 0.041-0.045 of the height like the built-in's 0.043.
pub fn ankles_to_height(
    joints: &[Point3<f32>; JOINTS],
    floor_y_mm: f32,
    height_mm: f32,
    fraction: f32,
    weight: f32,
) -> [Point3<f32>; JOINTS] {
    let want = floor_y_mm + fraction * height_mm;
    // Along the shin: from the ankle towards the knee.
    let lines = [
        ["l_ankle", "l_knee", "l_ankle"],
        ["r_ankle", "r_knee", "r_ankle"],
    ];
    slide_legs_to_height(joints, lines, want, weight)
}

/// Each `[joint, from, to]` of `lines` slid along `from - to` by [`slide_to_height`]; a line
/// that does not stand keeps its joint. Nothing moves at `weight` 0.
fn slide_legs_to_height(
    joints: &[Point3<f32>; JOINTS],
    lines: [[&str; 3]; 2],
    want_y: f32,
    weight: f32,
) -> [Point3<f32>; JOINTS] {
    let mut out = *joints;
    if weight <= 0.0 {
        return out;
    }
    for [joint, from, to] in lines.map(|names| names.map(joint_index)) {
        if let Some(p) = slide_to_height(joints[joint], joints[from] - joints[to], want_y, weight) {
            out[joint] = p;
        }
    }
    out
}

/// `p` moved along `line` until its height is `weight` of the way to `want_y`; `None` for a
/// line that does not stand (a limb more across than up, which a refused pose would have).
fn slide_to_height(
    p: Point3<f32>,
    line: Vector3<f32>,
    want_y: f32,
    weight: f32,
) -> Option<Point3<f32>> {
    if line.y < 0.5 * line.norm() {
        return None;
    }
    let y = p.y + weight * (want_y - p.y);
    Some(p + line * ((y - p.y) / line.y))
}

/// Moves each knee along its hip-to-ankle line (so it stays on the leg) until its height is
/// `weight` of the way from where it is to `fraction` of the height above the floor
/// ([`KNEE_HEIGHT`], [`KNEE_HEIGHT_TRACKER`]).
pub fn knees_to_height(
    joints: &[Point3<f32>; JOINTS],
    floor_y_mm: f32,
    height_mm: f32,
    fraction: f32,
    weight: f32,
) -> [Point3<f32>; JOINTS] {
    let want = floor_y_mm + fraction * height_mm;
    let lines = [
        ["l_knee", "l_hip", "l_ankle"],
        ["r_knee", "r_hip", "r_ankle"],
    ];
    slide_legs_to_height(joints, lines, want, weight)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limb_joints_follow_their_section_across_the_bone_only() {
        let at = joint_index;
        let mut placed_joints = [Point3::origin(); JOINTS];
        placed_joints[at("l_hip")] = Point3::new(100.0, 0.0, 0.0);
        placed_joints[at("l_knee")] = Point3::new(300.0, 0.0, 2.0);
        placed_joints[at("l_ankle")] = Point3::new(500.0, 0.0, 0.0);
        // A leg of radius 40 mm (lying along +X: the rule has no up); the fit moves it 5 mm up,
        // 3 mm back and 7 mm out.
        let mut placed = Vec::new();
        for i in 0..=80 {
            for k in 0..16 {
                let a = k as f32 * std::f32::consts::TAU / 16.0;
                placed.push(Point3::new(
                    100.0 + 5.0 * i as f32,
                    40.0 * a.cos(),
                    40.0 * a.sin(),
                ));
            }
        }
        let shift = Vector3::new(7.0, 5.0, -3.0);
        let fitted: Vec<Point3<f32>> = placed.iter().map(|p| p + shift).collect();
        // Carried joints that went 2 mm further out along the bone and nowhere across it.
        let mut carried = placed_joints;
        for n in ["l_hip", "l_knee", "l_ankle"] {
            carried[at(n)].x += 2.0;
        }
        let out = recentre_limb_joints(&carried, &placed_joints, &placed, &fitted, 1000.0);
        let e = out[at("l_knee")];
        let want = Point3::new(302.0, 5.0, -1.0);
        assert!((e - want).norm() < 1e-3, "{e} vs {want}");
        assert_eq!(out[at("neck")], carried[at("neck")]);
        assert_eq!(out[at("l_hip")], carried[at("l_hip")]);
        // Elbows are not re-centred: `human::place_elbows` puts them on the arm's line.
        assert_eq!(out[at("l_elbow")], carried[at("l_elbow")]);
    }

    #[test]
    fn ankles_go_to_their_height_along_the_shin() {
        let at = joint_index;
        let mut j = [Point3::origin(); JOINTS];
        // A 1000 mm body on y = 5; the shins lean 20 mm out over 230 mm, the ankles 10 mm high.
        j[at("l_knee")] = Point3::new(20.0, 290.0, 0.0);
        j[at("l_ankle")] = Point3::new(40.0, 60.0, 0.0);
        j[at("r_knee")] = Point3::new(-20.0, 290.0, 0.0);
        j[at("r_ankle")] = Point3::new(-40.0, 60.0, 0.0);
        assert_eq!(
            ankles_to_height(&j, 5.0, 1000.0, ANKLE_HEIGHT_ACROSS, 0.0),
            j
        );
        let out = ankles_to_height(&j, 5.0, 1000.0, ANKLE_HEIGHT_ACROSS, 1.0);
        let want_y = 5.0 + ANKLE_HEIGHT_ACROSS * 1000.0;
        for (a, x_sign) in [("l_ankle", 1.0), ("r_ankle", -1.0)] {
            let p = out[at(a)];
            assert!((p.y - want_y).abs() < 1e-3, "{a}: {p}");
            let x = x_sign * (20.0 + 20.0 * (290.0 - p.y) / 230.0);
            assert!((p.x - x).abs() < 1e-3, "{a}: {p} vs x {x}");
        }
        assert_eq!(out[at("l_knee")], j[at("l_knee")]);
    }

    #[test]
    fn knees_go_to_their_height_along_the_leg() {
        let at = joint_index;
        let mut j = [Point3::origin(); JOINTS];
        // Legs 10 mm apart at the hips, 30 mm at the ankles; a 1000 mm tall body on y = 5.
        j[at("l_hip")] = Point3::new(10.0, 505.0, 0.0);
        j[at("l_ankle")] = Point3::new(30.0, 45.0, 0.0);
        j[at("l_knee")] = Point3::new(20.0, 275.0, 0.0);
        j[at("r_hip")] = Point3::new(-10.0, 505.0, 0.0);
        j[at("r_ankle")] = Point3::new(-30.0, 45.0, 0.0);
        j[at("r_knee")] = Point3::new(-20.0, 275.0, 0.0);
        assert_eq!(knees_to_height(&j, 5.0, 1000.0, KNEE_HEIGHT, 0.0), j);
        let full = knees_to_height(&j, 5.0, 1000.0, KNEE_HEIGHT, 1.0);
        let want_y = 5.0 + KNEE_HEIGHT * 1000.0;
        for (k, x_sign) in [("l_knee", 1.0), ("r_knee", -1.0)] {
            let p = full[at(k)];
            assert!((p.y - want_y).abs() < 1e-3, "{k}: {p}");
            // Still on the hip-ankle line: x goes 20 mm per 460 mm down.
            let x = x_sign * (10.0 + 20.0 * (505.0 - p.y) / 460.0);
            assert!((p.x - x).abs() < 1e-3, "{k}: {p} vs x {x}");
        }
        let half = knees_to_height(&j, 5.0, 1000.0, KNEE_HEIGHT, 0.5);
        assert!((half[at("l_knee")].y - (275.0 + want_y) / 2.0).abs() < 1e-3);
        assert_eq!(half[at("l_hip")], j[at("l_hip")]);
        assert_eq!(knee_prior_weight(0.3), 0.0);
        assert_eq!(knee_prior_weight(2.0), 1.0);
        assert!((knee_prior_weight(0.625) - 0.5).abs() < 1e-6);
        assert_eq!(family_weight_from_shape_fit(1.35), 0.0);
        assert_eq!(family_weight_from_shape_fit(9.4), 1.0);
        assert!((family_weight_from_shape_fit(4.0) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn top_four_keeps_the_strongest() {
        let mut w = [0.0; JOINTS];
        w[..6].copy_from_slice(&[0.1, 0.3, 0.05, 0.2, 0.25, 0.1]);
        let t = top_four(&w);
        assert_eq!(t.iter().filter(|x| **x > 0.0).count(), 4);
        assert!((t.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(t[2], 0.0);
    }
}
