//! Joints placed from landmarks of the scan's own surface, where the template's proportions
//! are not the person's.
//!
//! The wrist: the carried wrist keeps the template's hand length, and the two rig families'
//! hands differ (wrist to fingertip 0.1015 of the height on the built-in bodies, 0.102-0.114 on
//! MakeHuman's), so the MakeHuman template's wrists sat 9-25 mm up the built-in bodies'
//! forearms. Every arm shows where its forearm ends: the girth falls along the forearm to the
//! wrist and rises into the hand.

use super::align::{cut_segments, hull_perimeter};
use super::transfer::JOINTS;
use crate::body::human::{self, joint_index};
use crate::mesh::Mesh;
use nalgebra::{Point2, Point3, Vector3};

/// How far each way along the forearm's line the crease is looked for, as a fraction of the
/// height (about 90 mm on a 1.8 m person; the carried wrists were at most 25 mm off).
const CREASE_REACH: f32 = 0.05;

/// Radius around the forearm's line that counts as the arm, fraction of the height (the hand is
/// about 0.023 of it across from its centre line, the torso several times that away).
const ARM_RADIUS: f32 = 0.07;

/// The end of the wrist's narrowest stretch: where the girth first rises this much above its
/// minimum on the way into the hand.
const CREASE_RISE: f32 = 0.02;

/// The wrist joint from the crease, along the forearm, fraction of the height (negative: before
/// it). Measured with [`wrist_crease`] on the benchmark's exact surfaces: the built-in presets'
/// wrists lie -0.0009 to 0.0024 of the height beyond their crease, MakeHuman bodies' 0.0017 to
/// 0.0023 before it; the value splits the two families' means (a wrist's centre lies about at
/// its distal crease), at most 5 mm from either's wrists.
pub const WRIST_BEYOND_CREASE: f32 = -0.0003;

/// Slices of the profile, mm apart, and the running mean's reach either way.
const STEP_MM: f32 = 1.0;
const SMOOTH_MM: f32 = 2.0;

/// Girth (mm: the convex hull's perimeter of the cross-section, a tape measure round it) of the
/// scan's body triangles (`use_tri`) cut by planes across the line `origin + s * dir`, for `s`
/// from `-reach` to `reach` every `STEP_MM`, counting only the cut within `radius` of the line.
/// The hull and not the cut's own length: a scanner's rough surface lengthens the cut by tens
/// of millimetres from one slice to the next (a 4-frames-a-view scan), not its hull.
fn girth_profile(
    scan: &Mesh,
    use_tri: &[bool],
    origin: &Point3<f32>,
    dir: &Vector3<f32>,
    reach: f32,
    radius: f32,
) -> Vec<f32> {
    let n = (2.0 * reach / STEP_MM).floor() as usize + 1;
    let mut cuts: Vec<Vec<Point2<f32>>> = vec![Vec::new(); n];
    let across = if dir.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = dir.cross(&across).normalize();
    let v = dir.cross(&u);
    let along = |p: &Point3<f32>| (p - origin).dot(dir);
    let off_line = |p: &Point3<f32>| {
        let d = p - origin;
        (d - dir * d.dot(dir)).norm()
    };
    for (t, _) in scan.triangles.iter().zip(use_tri).filter(|(_, u)| **u) {
        let p = t.map(|i| scan.positions[i as usize]);
        let s = p.map(|q| along(&q));
        let (lo, hi) = (s[0].min(s[1]).min(s[2]), s[0].max(s[1]).max(s[2]));
        if hi < -reach || lo > reach || p.iter().all(|q| off_line(q) > radius + 0.1 * reach) {
            continue;
        }
        let first = (((lo + reach) / STEP_MM).ceil().max(0.0)) as usize;
        let last = (((hi + reach) / STEP_MM).floor() as usize).min(n - 1);
        for (k, cut) in cuts.iter_mut().enumerate().take(last + 1).skip(first) {
            let c = -reach + k as f32 * STEP_MM;
            for e in 0..3 {
                let (a, b) = (e, (e + 1) % 3);
                if (s[a] < c) != (s[b] < c) {
                    let q = p[a] + (p[b] - p[a]) * ((c - s[a]) / (s[b] - s[a]));
                    if off_line(&q) < radius {
                        let d = q - origin;
                        cut.push(Point2::new(d.dot(&u), d.dot(&v)));
                    }
                }
            }
        }
    }
    let girth: Vec<f32> = cuts.iter().map(|c| hull_perimeter(c)).collect();
    // A running mean over SMOOTH_MM either way; a gap (no cut) stays a gap.
    let half = (SMOOTH_MM / STEP_MM).round() as usize;
    (0..n)
        .map(|k| {
            let window = &girth[k.saturating_sub(half)..(k + half + 1).min(n)];
            if window.iter().any(|&g| g <= 0.0) {
                0.0
            } else {
                window.iter().sum::<f32>() / window.len() as f32
            }
        })
        .collect()
}

/// Where the forearm ends: the signed distance (mm) along the elbow-to-wrist line from `wrist`
/// to the distal end of the narrowest stretch between forearm and hand. `None` when the
/// profile has no minimum inside the searched stretch, or a gap (a hole, the hand missing).
pub fn wrist_crease(
    scan: &Mesh,
    use_tri: &[bool],
    elbow: &Point3<f32>,
    wrist: &Point3<f32>,
    height_mm: f32,
) -> Option<f32> {
    let dir = (wrist - elbow).try_normalize(1e-6)?;
    let reach = CREASE_REACH * height_mm;
    let g = girth_profile(scan, use_tri, wrist, &dir, reach, ARM_RADIUS * height_mm);
    let (k_min, g_min) = g
        .iter()
        .copied()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let edge = (3.0 / STEP_MM).ceil() as usize;
    if g_min <= 0.0 || k_min < edge || k_min + edge >= g.len() {
        return None;
    }
    let rise = g_min * (1.0 + CREASE_RISE);
    let k = (k_min..g.len()).find(|&k| g[k] > rise)?;
    // Between slices k-1 (at or below the rise) and k (above it).
    let f = (rise - g[k - 1]) / (g[k] - g[k - 1]);
    Some(-reach + (k as f32 - 1.0 + f) * STEP_MM)
}

/// Slides each wrist along its forearm's line `weight` of the way from where the fit carried it
/// to [`WRIST_BEYOND_CREASE`] past the scan's crease. An arm whose crease is not found keeps its
/// wrist; the names of such arms are returned.
pub fn wrists_at_crease(
    joints: &[Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    height_mm: f32,
    weight: f32,
) -> ([Point3<f32>; JOINTS], Vec<&'static str>) {
    let mut out = *joints;
    let mut missed = Vec::new();
    if weight <= 0.0 {
        return (out, missed);
    }
    for (side, elbow, wrist) in [
        ("left", "l_elbow", "l_wrist"),
        ("right", "r_elbow", "r_wrist"),
    ] {
        let (e, w) = (joint_index(elbow), joint_index(wrist));
        let Some(s) = wrist_crease(scan, use_tri, &joints[e], &joints[w], height_mm) else {
            missed.push(side);
            continue;
        };
        let dir = (joints[w] - joints[e]).normalize();
        out[w] = joints[w] + dir * (weight * (s + WRIST_BEYOND_CREASE * height_mm));
    }
    (out, missed)
}

/// How far below the crotch the thighs are cut to find their centres, fraction of the height
/// (the legs are apart there on a T-pose scan, and the cut is still at the hip's thigh).
const THIGH_CUT_BELOW_CROTCH: f32 = 0.02;

/// The hip joint from the centre of its thigh's cut (the cut's perimeter-weighted centroid),
/// fractions of the height: towards the midline (negative: outwards), and forward (negative:
/// behind). Measured with this cut on the fit set of [`limbs_from_sections`]' rules (the rig's
/// signed errors with the earlier constants, 0.0087 and 0.0012, there: 0.0143 of the height too
/// far in, spread 0.0035, and 0.0178 too far forward, spread 0.0020): MakeHuman's femoral heads
/// (its `upperleg01`/`UpLeg` heads) lie a little outside the thigh's centre just below the
/// crotch and well behind it, where the built-in bodies put theirs 0.0073-0.0077 inside and
/// 0.0026 in front (their own definition, which the template keeps inside its family).
pub const HIP_INSIDE_THIGH: f32 = -0.0056;
pub const HIP_BEFORE_THIGH: f32 = -0.0166;

/// Where [`hips_from_thighs`] puts the hips from their thigh's centre and the crotch, fractions
/// of the height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HipOffsets {
    /// Towards the midline (negative: outwards).
    pub inside: f32,
    /// Forward (negative: behind).
    pub before: f32,
    /// Above the crotch; `None` keeps the hips' height.
    pub above_crotch: Option<f32>,
}

/// MakeHuman's own femoral heads, the spec's and the validation data's truth: the rules for a
/// scan outside the built-in template's family ([`HIP_INSIDE_THIGH`], [`HIP_BEFORE_THIGH`],
/// [`HIP_ABOVE_CROTCH_ACROSS`]).
pub const HIPS_OWN: HipOffsets = HipOffsets {
    inside: HIP_INSIDE_THIGH,
    before: HIP_BEFORE_THIGH,
    above_crotch: Some(HIP_ABOVE_CROTCH_ACROSS),
};

/// The tracker's definitions as the built-in bodies and the MakeHuman import (`makehuman:SPEC`,
/// `JointSet::Tracker`) share them: offsets that split the built-in presets' (0.0073-0.0077
/// inside, 0.0026 in front) and the import's moved hips; the height
/// stays at `transfer::HIP_ABOVE_CROTCH`. The rule for the MakeHuman template, whose joints
/// are those definitions.
pub const HIPS_TRACKER: HipOffsets = HipOffsets {
    inside: 0.0087,
    before: 0.0012,
    above_crotch: None,
};

/// The hip joints above the crotch across families (fraction of the height): the fit set's
/// 0.036-0.049 (mean 0.0432 from the rig's signed errors with `transfer::HIP_ABOVE_CROTCH`'s
/// 0.050, spread 0.005), where the built-in bodies have 0.048-0.051.
pub const HIP_ABOVE_CROTCH_ACROSS: f32 = 0.0432;

/// Moves each hip across (X), in depth (Z) and in height `weight` of the way from where the fit
/// carried it to `offsets` from the centre of its thigh, cut [`THIGH_CUT_BELOW_CROTCH`] below
/// `crotch_y_mm`, and above it ([`HIPS_OWN`], [`HIPS_TRACKER`]). A thigh whose cut is empty, or does not
/// reach the hip's side of the midline, keeps its hip; the names of such sides are returned.
pub fn hips_from_thighs(
    joints: &[Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    crotch_y_mm: f32,
    height_mm: f32,
    offsets: &HipOffsets,
    weight: f32,
) -> ([Point3<f32>; JOINTS], Vec<&'static str>) {
    let mut out = *joints;
    let mut missed = Vec::new();
    if weight <= 0.0 {
        return (out, missed);
    }
    let mid_x = joints[joint_index("pelvis")].x;
    let segments = cut_segments(
        scan,
        use_tri,
        1,
        crotch_y_mm - THIGH_CUT_BELOW_CROTCH * height_mm,
    );
    let reach = 0.15 * height_mm;
    for (side, hip, sign) in [("left", "l_hip", 1.0f32), ("right", "r_hip", -1.0)] {
        let h = joint_index(hip);
        let (mut sum, mut total) = (Vector3::zeros(), 0.0f32);
        for [a, b] in &segments {
            let m = Point3::from((a.coords + b.coords) * 0.5);
            let across = sign * (m.x - mid_x);
            if across > 0.0 && (m.x - joints[h].x).abs() < reach {
                let l = (b - a).norm();
                sum += m.coords * l;
                total += l;
            }
        }
        if total <= 0.0 {
            missed.push(side);
            continue;
        }
        let centre = sum / total;
        let want_x = centre.x - sign * offsets.inside * height_mm;
        let want_z = centre.z + offsets.before * height_mm;
        let want_y = offsets
            .above_crotch
            .map_or(out[h].y, |a| crotch_y_mm + a * height_mm);
        out[h].x += weight * (want_x - out[h].x);
        out[h].y += weight * (want_y - out[h].y);
        out[h].z += weight * (want_z - out[h].z);
    }
    (out, missed)
}

/// The stretch of the leg searched for the calf's bulge and, above it, the narrowest girth
/// (fractions of the way from ankle to hip): the calf bulges in its lower part on every body,
/// and the thigh widens into the hip well before its upper quarter.
const CALF_BAND: (f32, f32) = (0.15, 0.45);
const NARROW_TOP: f32 = 0.75;

/// Horizontal slices of the leg, mm apart, and the running mean's reach either way: the leg's
/// narrowest stretch is flat over tens of millimetres, so a scan's rough surface must not pick
/// its argmin.
const LEG_STEP_MM: f32 = 3.0;
const LEG_SMOOTH_MM: f32 = 9.0;

/// Height (mm) of the narrowest girth of each leg between its calf's bulge and
/// [`NARROW_TOP`] of the way up to its hip, averaged over the legs where both are found (one
/// person's legs are alike, and one side's scan may be rough); `None` when neither leg gives a
/// profile (holes, a leg missing).
pub fn knee_narrowing_y(
    joints: &[Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    height_mm: f32,
) -> Option<f32> {
    let cx = joints[joint_index("pelvis")].x;
    let ankle_y = (joints[joint_index("l_ankle")].y + joints[joint_index("r_ankle")].y) / 2.0;
    let hip_y = (joints[joint_index("l_hip")].y + joints[joint_index("r_hip")].y) / 2.0;
    let leg = hip_y - ankle_y;
    if leg < 0.2 * height_mm {
        return None;
    }
    let (y0, y1) = (ankle_y + CALF_BAND.0 * leg, ankle_y + NARROW_TOP * leg);
    let n = ((y1 - y0) / LEG_STEP_MM).floor() as usize + 1;
    let ys: Vec<f32> = (0..n).map(|k| y0 + k as f32 * LEG_STEP_MM).collect();
    let mut girth = [vec![0.0f32; n], vec![0.0f32; n]];
    for (k, &y) in ys.iter().enumerate() {
        let pts = super::align::cut(scan, use_tri, 1, y);
        for (g, sign) in girth.iter_mut().zip([1.0f32, -1.0]) {
            let s: Vec<Point2<f32>> = pts
                .iter()
                .filter(|p| (0.0..0.2 * height_mm).contains(&(sign * (p.x - cx))))
                .map(|p| Point2::new(p.x, p.z))
                .collect();
            g[k] = hull_perimeter(&s);
        }
    }
    let half = (LEG_SMOOTH_MM / LEG_STEP_MM).round() as usize;
    let found: Vec<f32> = girth
        .iter()
        .filter_map(|g| {
            if g.iter().any(|&v| v <= 0.0) {
                return None;
            }
            let smooth: Vec<f32> = (0..n)
                .map(|k| {
                    let w = &g[k.saturating_sub(half)..(k + half + 1).min(n)];
                    w.iter().sum::<f32>() / w.len() as f32
                })
                .collect();
            let calf_top = ys.iter().position(|&y| y > ankle_y + CALF_BAND.1 * leg)?;
            let calf = (0..calf_top).max_by(|&a, &b| smooth[a].total_cmp(&smooth[b]))?;
            let narrow = (calf + 1..n).min_by(|&a, &b| smooth[a].total_cmp(&smooth[b]))?;
            Some(ys[narrow])
        })
        .collect();
    if found.is_empty() {
        return None;
    }
    let y = found.iter().sum::<f32>() / found.len() as f32;
    Some(y)
}

/// The knee's height above the floor from the height, the hips' and the leg's narrowest girth
/// ([`knee_narrowing_y`]), each above the floor: `KNEE_FROM_NARROWING[0] * height +
/// [1] * hips + [2] * narrowest`. Least squares over the fit set of [`limbs_from_sections`]
/// (`f01`-`f12`), scale-free (no constant term), so a child's or a tall person's knee scales
/// with them: residuals 10.2 mm rms, 17 mm worst there, where [`transfer::KNEE_HEIGHT`] alone
/// leaves 16.2 rms and 35 worst. MakeHuman's knee sits 1-80 mm above the narrowest girth (the
/// narrowing spans the joint line and the top of the calf, and the height slider moves the
/// knee against the skin), so the narrowing carries two thirds of the rule and the height and
/// the thigh's length the rest.
///
/// [`transfer::KNEE_HEIGHT`]: super::transfer::KNEE_HEIGHT
pub const KNEE_FROM_NARROWING: [f32; 3] = [0.3571, -0.4729, 0.6738];

/// Slides each knee along its hip-to-ankle line `weight` of the way to the height that
/// [`KNEE_FROM_NARROWING`] gives; where no leg gives a profile, to `transfer::KNEE_HEIGHT` of
/// the height.
pub fn knees_from_narrowing(
    joints: &[Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    floor_y_mm: f32,
    height_mm: f32,
    weight: f32,
) -> [Point3<f32>; JOINTS] {
    use super::transfer::{KNEE_HEIGHT, knees_to_height};
    if weight <= 0.0 {
        return *joints;
    }
    let fraction = knee_narrowing_y(joints, scan, use_tri, height_mm).map_or(KNEE_HEIGHT, |y| {
        let hip_y = (joints[joint_index("l_hip")].y + joints[joint_index("r_hip")].y) / 2.0;
        let [h, hip, narrow] = KNEE_FROM_NARROWING;
        h + hip * (hip_y - floor_y_mm) / height_mm + narrow * (y - floor_y_mm) / height_mm
    });
    knees_to_height(joints, floor_y_mm, height_mm, fraction, weight)
}

// ---------------------------------------------------------------------------------------------
// Joints from the scan's sections, across body families.
//
// Each rule below places a joint at a fixed offset, in fractions of the height, from the middle
// of a cut of the scan's surface near it (the box around the points where a plane through the
// limb cuts it: a tape-measure's view of the limb, whatever the person's girth). The offsets are
// measured on a fit set of ten MakeHuman bodies built by `examples/makehuman_truth` and posed by
// `pipeline/makehuman_tpose.py` as MPFB2 poses them (the independent validation generator's
// T-pose and truth, reproduced within 4 mm: `docs/rig.md`), their joints at MakeHuman's own
// cmu_mb bone heads: `f01`-`f10` of `docs/rig.md`'s "Joints on other body families" (gender
// 0-1, age 0.5-0.9, muscle 0.1-0.9, weight 0.1-0.9, height 0.2-0.7, none equal to the
// validation persons'). They were not fitted on the validation persons or on the unseen set
// (`u1`-`u6`) the figures are reported on. The spread quoted with each is over the fit set.

/// The shoulder's section: a cut across the arm this far out from the shoulder joint (fraction
/// of the height), clear of the torso and the armpit's fold.
pub const SHOULDER_SECTION_OUT: f32 = 0.03;

/// The shoulder joint above and in front of the middle of its section (fractions of the
/// height; spread 0.0014 and 0.0018): the humeral head's centre sits a little above the arm's
/// middle where the deltoid covers it.
pub const SHOULDER_ABOVE_SECTION: f32 = 0.0043;
pub const SHOULDER_BEFORE_SECTION: f32 = 0.0026;

/// The shoulder joint across: this far (fraction of the height) inside the point where the
/// arm's depth (front to back) leaves the torso's, read going outwards along the arm: the first
/// section thinner than [`SHOULDER_DEPTH_RATIO`] times the arm's depth [`SHOULDER_DEPTH_REF`]
/// of the way from the shoulder to the elbow. On the fit set 0.0221 (spread 0.0020) read from
/// the true joints, 0.0251 from the rig's own (the profile is read around the carried shoulder
/// and elbow: with 0.0221 the rig's shoulders sat 0.0030 out, spread 0.0028); the fitted
/// built-in shoulders spread 0.0063, the armpit's fold 0.0058, the torso's side 0.0056.
pub const SHOULDER_INSIDE_ARM: f32 = 0.0251;
pub const SHOULDER_DEPTH_RATIO: f32 = 1.15;
pub const SHOULDER_DEPTH_REF: f32 = 0.3;

/// Where the shoulder joint lies across (its x) from the arm's depth profile (see
/// [`SHOULDER_INSIDE_ARM`]), from the current shoulder `s` and elbow `e`; `sign` is +1 on the
/// left; `None` when the profile has no such section.
fn shoulder_across(
    scan: &Mesh,
    use_tri: &[bool],
    s: &Point3<f32>,
    e: &Point3<f32>,
    sign: f32,
    h: f32,
) -> Option<f32> {
    let depth = |x: f32| {
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for q in super::align::cut(scan, use_tri, 0, x) {
            if q.y > s.y - 0.09 * h && q.y < s.y + 0.10 * h && (q.z - s.z).abs() < 0.12 * h {
                lo = lo.min(q.z);
                hi = hi.max(q.z);
            }
        }
        (hi > lo).then_some(hi - lo)
    };
    let x_ref = s.x + SHOULDER_DEPTH_REF * (e.x - s.x);
    let limit = SHOULDER_DEPTH_RATIO * depth(x_ref)?;
    let mut x = sign * 0.04 * h;
    while sign * (x_ref - x) > 0.0 {
        if depth(x).is_some_and(|d| d < limit) {
            return Some(x - sign * SHOULDER_INSIDE_ARM * h);
        }
        x += sign * 3.0;
    }
    None
}

/// Where the elbow divides the shoulder-to-wrist line on the fit set (0.485-0.539, mean 0.512):
/// MakeHuman's upper arm and forearm are near equal, unlike Drillis and Contini's 0.56
/// ([`human::ELBOW_SPLIT`], which the built-in bodies keep).
pub const ELBOW_SPLIT_ACROSS: f32 = 0.512;

/// The elbow above and in front of the middle of the arm's section through it (fractions of the
/// height; spread 0.0007 and 0.0030: the elbow's axis lies towards the back of the arm).
pub const ELBOW_ABOVE_SECTION: f32 = 0.0009;
pub const ELBOW_BEFORE_SECTION: f32 = -0.0038;

/// The wrist above and in front of the middle of the section through it (spread 0.0006 and
/// 0.0003: the wrist's centre is its section's).
pub const WRIST_ABOVE_SECTION: f32 = 0.0006;
pub const WRIST_BEFORE_SECTION: f32 = -0.0004;

/// The ankle's section: a cut across the shin this far above the ankle joint (fraction of the
/// height), above the malleoli and the heel.
pub const ANKLE_SECTION_UP: f32 = 0.03;

/// The ankle outwards of and in front of the middle of its section (fractions of the height;
/// spread 0.0012 and 0.0018): the talus sits a little inside the shin's middle (the lateral
/// malleolus reaches lower and further out).
pub const ANKLE_OUTSIDE_SECTION: f32 = -0.0045;
pub const ANKLE_BEFORE_SECTION: f32 = 0.0012;

/// The base of the neck above the shoulder joints' line across families (fraction of the
/// height; fit set 0.0209-0.0266, mean 0.0235: 41 mm on a 1.75 m person, the spec's 40-50 mm).
pub const NECK_ABOVE_SHOULDERS_ACROSS: f32 = 0.0235;

/// The neck's section: a cut across the neck this far above its base (fraction of the height),
/// above the trapezius and the collarbones: at the base itself the section's middle moved
/// 17-18 mm back on the heaviest, most muscular bodies (f11, f12), up here 1-3 mm.
pub const NECK_SECTION_UP: f32 = 0.04;

/// The base of the neck in front of the middle of the neck's section (fraction of the height;
/// f01-f12 mean, spread 0.0033: the cervical joint is well behind the neck's middle up there).
pub const NECK_BEFORE_SECTION: f32 = -0.0345;

/// The middle of the box around the points where the plane `p[axis] = value` cuts the body
/// triangles, over the points `keep` accepts; `None` with fewer than 6 (a hole, nothing there).
fn section_middle(
    scan: &Mesh,
    use_tri: &[bool],
    axis: usize,
    value: f32,
    keep: impl Fn(&Point3<f32>) -> bool,
) -> Option<Point3<f32>> {
    let pts: Vec<Point3<f32>> = super::align::cut(scan, use_tri, axis, value)
        .into_iter()
        .filter(|q| keep(q))
        .collect();
    if pts.len() < 6 {
        return None;
    }
    let (mut lo, mut hi) = (pts[0], pts[0]);
    for q in &pts {
        lo = lo.inf(q);
        hi = hi.sup(q);
    }
    Some(Point3::from((lo.coords + hi.coords) / 2.0))
}

fn toward(p: &mut Point3<f32>, want: Point3<f32>, weight: f32) {
    *p += (want - *p) * weight;
}

/// [`toward`] the point a section rule wants, or `name` noted as missed when its section was
/// empty (the joint stays).
fn settle(
    p: &mut Point3<f32>,
    want: Option<Point3<f32>>,
    weight: f32,
    name: &'static str,
    missed: &mut Vec<&'static str>,
) {
    match want {
        Some(w) => toward(p, w, weight),
        None => missed.push(name),
    }
}

/// Moves shoulders, wrists and ankles (T-pose: arms along X, legs upright) `weight` of the way
/// from where they are to the section rules above; a joint whose section is empty stays, and
/// its name is returned.
pub fn limbs_from_sections(
    joints: &[Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    height_mm: f32,
    weight: f32,
) -> ([Point3<f32>; JOINTS], Vec<&'static str>) {
    let mut out = *joints;
    let mut missed = Vec::new();
    if weight <= 0.0 {
        return (out, missed);
    }
    let h = height_mm;
    for (side, sign) in [("l", 1.0f32), ("r", -1.0)] {
        let names = if side == "l" {
            ["l_shoulder", "l_wrist", "l_ankle"]
        } else {
            ["r_shoulder", "r_wrist", "r_ankle"]
        };
        let [sh, wr, an] = names.map(joint_index);
        // Shoulder: across from the arm's depth, then up and in depth across the arm just
        // outside it.
        let el = joint_index(if side == "l" { "l_elbow" } else { "r_elbow" });
        let mut s = joints[sh];
        let Some(x) = shoulder_across(scan, use_tri, &s, &joints[el], sign, h) else {
            missed.push(names[0]);
            continue;
        };
        s.x = x;
        let x = s.x + sign * SHOULDER_SECTION_OUT * h;
        let arm = |q: &Point3<f32>| {
            q.y > s.y - 0.08 * h && q.y < s.y + 0.10 * h && (q.z - s.z).abs() < 0.10 * h
        };
        let section = section_middle(scan, use_tri, 0, x, arm).map(|m| {
            Point3::new(
                s.x,
                m.y + SHOULDER_ABOVE_SECTION * h,
                m.z + SHOULDER_BEFORE_SECTION * h,
            )
        });
        settle(&mut out[sh], section, weight, names[0], &mut missed);
        // Wrist: across the forearm at the wrist.
        let w = joints[wr];
        let near = |q: &Point3<f32>| (q.y - w.y).abs() < 0.06 * h && (q.z - w.z).abs() < 0.06 * h;
        let section = section_middle(scan, use_tri, 0, w.x, near).map(|m| {
            Point3::new(
                w.x,
                m.y + WRIST_ABOVE_SECTION * h,
                m.z + WRIST_BEFORE_SECTION * h,
            )
        });
        settle(&mut out[wr], section, weight, names[1], &mut missed);
        // Ankle: across the shin above it, on its own side of the midline.
        let a = joints[an];
        let y = a.y + ANKLE_SECTION_UP * h;
        let shin = |q: &Point3<f32>| {
            sign * q.x > 0.0 && (q.x - a.x).abs() < 0.10 * h && (q.z - a.z).abs() < 0.10 * h
        };
        let section = section_middle(scan, use_tri, 1, y, shin).map(|m| {
            Point3::new(
                m.x + sign * ANKLE_OUTSIDE_SECTION * h,
                a.y,
                m.z + ANKLE_BEFORE_SECTION * h,
            )
        });
        settle(&mut out[an], section, weight, names[2], &mut missed);
    }
    (out, missed)
}

/// The elbows: on the shoulder-to-wrist line at the split of the two families' rules mixed by
/// `weight` ([`human::ELBOW_SPLIT`] at 0, [`ELBOW_SPLIT_ACROSS`] at 1), then `weight` of the way
/// to the section rule across the arm. An elbow whose section is empty stays on the line.
pub fn place_elbows(
    joints: &mut [Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    height_mm: f32,
    weight: f32,
) {
    let w = weight.clamp(0.0, 1.0);
    human::place_elbows_at(
        joints,
        human::ELBOW_SPLIT + w * (ELBOW_SPLIT_ACROSS - human::ELBOW_SPLIT),
    );
    if w <= 0.0 {
        return;
    }
    let h = height_mm;
    for el in ["l_elbow", "r_elbow"].map(joint_index) {
        let e = joints[el];
        let near = |q: &Point3<f32>| (q.y - e.y).abs() < 0.06 * h && (q.z - e.z).abs() < 0.08 * h;
        if let Some(m) = section_middle(scan, use_tri, 0, e.x, near) {
            let want = Point3::new(
                e.x,
                m.y + ELBOW_ABOVE_SECTION * h,
                m.z + ELBOW_BEFORE_SECTION * h,
            );
            toward(&mut joints[el], want, w);
        }
    }
}

/// The neck: above the shoulders' line by the two families' rules mixed by `weight`
/// ([`human::NECK_ABOVE_SHOULDERS`] at 0, [`NECK_ABOVE_SHOULDERS_ACROSS`] at 1), and `weight`
/// of the way in depth to [`NECK_BEFORE_SECTION`] from the middle of the neck's section
/// [`NECK_SECTION_UP`] above it.
pub fn place_neck(
    joints: &mut [Point3<f32>; JOINTS],
    scan: &Mesh,
    use_tri: &[bool],
    height_mm: f32,
    weight: f32,
) {
    let w = weight.clamp(0.0, 1.0);
    let above = human::NECK_ABOVE_SHOULDERS
        + w * (NECK_ABOVE_SHOULDERS_ACROSS - human::NECK_ABOVE_SHOULDERS);
    human::place_neck_at(joints, above * height_mm);
    if w <= 0.0 {
        return;
    }
    let h = height_mm;
    let n = joints[joint_index("neck")];
    let near = |q: &Point3<f32>| (q.x - n.x).abs() < 0.08 * h && (q.z - n.z).abs() < 0.12 * h;
    if let Some(m) = section_middle(scan, use_tri, 1, n.y + NECK_SECTION_UP * h, near) {
        let z = m.z + NECK_BEFORE_SECTION * h;
        joints[joint_index("neck")].z += w * (z - n.z);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tube along +X: radius 20 mm up to x = 100 narrowing linearly to 12 at x = 300, constant
    /// to x = 320, then widening to 30 at x = 360 and closed; rings every 2 mm.
    fn arm() -> Mesh {
        let radius = |x: f32| {
            if x < 100.0 {
                20.0
            } else if x < 300.0 {
                20.0 - 8.0 * (x - 100.0) / 200.0
            } else if x < 320.0 {
                12.0
            } else {
                12.0 + 18.0 * ((x - 320.0) / 40.0).min(1.0)
            }
        };
        let (rings, around) = (201usize, 24usize);
        let mut positions = Vec::new();
        for i in 0..rings {
            let x = i as f32 * 2.0;
            for j in 0..around {
                let a = j as f32 / around as f32 * std::f32::consts::TAU;
                positions.push(Point3::new(x, radius(x) * a.cos(), radius(x) * a.sin()));
            }
        }
        let mut triangles = Vec::new();
        for i in 0..rings - 1 {
            for j in 0..around {
                let a = (i * around + j) as u32;
                let b = (i * around + (j + 1) % around) as u32;
                let (c, d) = (a + around as u32, b + around as u32);
                triangles.push([a, b, d]);
                triangles.push([a, d, c]);
            }
        }
        Mesh {
            positions,
            triangles,
            ..Mesh::default()
        }
    }

    #[test]
    fn the_crease_is_where_the_forearm_ends() {
        let m = arm();
        let all = vec![true; m.triangles.len()];
        let elbow = Point3::new(50.0, 0.0, 0.0);
        // The crease (the narrow stretch's end plus a 2% rise, 0.53 mm further) at x ~ 320.5;
        // found from wrists carried 20 mm short and 15 mm long.
        for carried in [300.0, 335.0] {
            let wrist = Point3::new(carried, 0.0, 0.0);
            let s = wrist_crease(&m, &all, &elbow, &wrist, 1000.0).unwrap();
            let at = carried + s;
            assert!((at - 320.5).abs() < 1.0, "crease at x {at}");
        }
        let mut j = [Point3::origin(); JOINTS];
        j[joint_index("l_elbow")] = elbow;
        j[joint_index("l_wrist")] = Point3::new(300.0, 1.0, 0.0);
        j[joint_index("r_elbow")] = Point3::new(-50.0, 0.0, 0.0);
        j[joint_index("r_wrist")] = Point3::new(-300.0, 0.0, 0.0);
        assert_eq!(wrists_at_crease(&j, &m, &all, 1000.0, 0.0).0, j);
        let (out, missed) = wrists_at_crease(&j, &m, &all, 1000.0, 1.0);
        // The right arm is not in the mesh: its wrist stays, and the arm is named.
        assert_eq!(missed, vec!["right"]);
        assert_eq!(out[joint_index("r_wrist")], j[joint_index("r_wrist")]);
        let w = out[joint_index("l_wrist")];
        let want = 320.5 + WRIST_BEYOND_CREASE * 1000.0;
        assert!((w.x - want).abs() < 1.0, "left wrist {w}");
        let (half, _) = wrists_at_crease(&j, &m, &all, 1000.0, 0.5);
        assert!((half[joint_index("l_wrist")].x - (300.0 + want) / 2.0).abs() < 1.0);
    }

    /// Upright tubes (legs) around `(x, 0, 0)` for each of `xs`, from the floor to 880 mm: an
    /// ankle's 35 mm radius widening to the calf's 55 at y = 330, narrowing to 45 over 460-480
    /// (the knee's narrowest stretch), then widening to a thigh's 80 at 800; rings every 3 mm.
    fn legs(xs: &[f32]) -> Mesh {
        let radius = |y: f32| {
            let lerp = |a: f32, b: f32, y0: f32, y1: f32| a + (b - a) * ((y - y0) / (y1 - y0));
            match y {
                y if y < 100.0 => 35.0,
                y if y < 330.0 => lerp(35.0, 55.0, 100.0, 330.0),
                y if y < 460.0 => lerp(55.0, 45.0, 330.0, 460.0),
                y if y < 480.0 => 45.0,
                y if y < 800.0 => lerp(45.0, 80.0, 480.0, 800.0),
                _ => 80.0,
            }
        };
        let (rings, around) = (294usize, 32usize);
        let mut m = Mesh::default();
        for &cx in xs {
            let base = m.positions.len() as u32;
            for i in 0..rings {
                let y = i as f32 * 3.0;
                for j in 0..around {
                    let a = j as f32 / around as f32 * std::f32::consts::TAU;
                    m.positions.push(Point3::new(
                        cx + radius(y) * a.cos(),
                        y,
                        radius(y) * a.sin(),
                    ));
                }
            }
            for i in 0..rings - 1 {
                for j in 0..around {
                    let a = base + (i * around + j) as u32;
                    let b = base + (i * around + (j + 1) % around) as u32;
                    let (c, d) = (a + around as u32, b + around as u32);
                    m.triangles.push([a, b, d]);
                    m.triangles.push([a, d, c]);
                }
            }
        }
        m
    }

    /// Hips at 870 mm over ankles at 70, 100 mm either side of the midline.
    fn leg_joints() -> [Point3<f32>; JOINTS] {
        let mut j = [Point3::origin(); JOINTS];
        for (name, x, y) in [
            ("pelvis", 0.0, 900.0),
            ("l_hip", 100.0, 870.0),
            ("r_hip", -100.0, 870.0),
            ("l_knee", 100.0, 480.0),
            ("r_knee", -100.0, 480.0),
            ("l_ankle", 100.0, 70.0),
            ("r_ankle", -100.0, 70.0),
        ] {
            j[joint_index(name)] = Point3::new(x, y, 0.0);
        }
        j
    }

    #[test]
    fn knees_follow_the_legs_narrowest_girth() {
        let j = leg_joints();
        for xs in [&[100.0f32, -100.0][..], &[100.0]] {
            let m = legs(xs);
            let all = vec![true; m.triangles.len()];
            // The narrowest stretch's middle, 470 mm, within the running mean's reach.
            let y = knee_narrowing_y(&j, &m, &all, 1700.0).unwrap();
            assert!((y - 470.0).abs() <= LEG_SMOOTH_MM, "narrowest at {y}");
            let [h, hip, narrow] = KNEE_FROM_NARROWING;
            let want = h * 1700.0 + hip * 870.0 + narrow * y;
            let out = knees_from_narrowing(&j, &m, &all, 0.0, 1700.0, 1.0);
            for k in ["l_knee", "r_knee"] {
                let p = out[joint_index(k)];
                assert!(
                    (p.y - want).abs() < 0.01 && p.x.abs() == 100.0,
                    "{k} at {p}"
                );
            }
            assert_eq!(knees_from_narrowing(&j, &m, &all, 0.0, 1700.0, 0.0), j);
        }
        // No legs in the scan: the height's rule.
        let none = legs(&[]);
        assert_eq!(knee_narrowing_y(&j, &none, &[], 1700.0), None);
        let out = knees_from_narrowing(&j, &none, &[], 0.0, 1700.0, 1.0);
        let want = super::super::transfer::KNEE_HEIGHT * 1700.0;
        assert!((out[joint_index("l_knee")].y - want).abs() < 0.01);
    }

    #[test]
    fn hips_go_inside_their_thighs_centres() {
        // Two upright tubes (thighs) of radius 60 around x = +-100, z = 10, from y = 0 to 800.
        let mut m = Mesh::default();
        for cx in [100.0f32, -100.0] {
            let base = m.positions.len() as u32;
            let around = 32u32;
            for y in [0.0f32, 800.0] {
                for j in 0..around {
                    let a = j as f32 / around as f32 * std::f32::consts::TAU;
                    m.positions
                        .push(Point3::new(cx + 60.0 * a.cos(), y, 10.0 + 60.0 * a.sin()));
                }
            }
            for j in 0..around {
                let (a, b) = (base + j, base + (j + 1) % around);
                m.triangles.push([a, b, b + around]);
                m.triangles.push([a, b + around, a + around]);
            }
        }
        let all = vec![true; m.triangles.len()];
        let mut j = [Point3::origin(); JOINTS];
        j[joint_index("pelvis")] = Point3::new(0.0, 900.0, 0.0);
        j[joint_index("l_hip")] = Point3::new(80.0, 850.0, 0.0);
        j[joint_index("r_hip")] = Point3::new(-95.0, 850.0, 30.0);
        let (same, _) = hips_from_thighs(&j, &m, &all, 700.0, 1000.0, &HIPS_OWN, 0.0);
        assert_eq!(same, j);
        let (out, missed) = hips_from_thighs(&j, &m, &all, 700.0, 1000.0, &HIPS_OWN, 1.0);
        assert!(missed.is_empty());
        for (hip, sign) in [("l_hip", 1.0f32), ("r_hip", -1.0)] {
            let p = out[joint_index(hip)];
            let want = Point3::new(
                sign * (100.0 - HIP_INSIDE_THIGH * 1000.0),
                700.0 + HIP_ABOVE_CROTCH_ACROSS * 1000.0,
                10.0 + HIP_BEFORE_THIGH * 1000.0,
            );
            assert!((p - want).norm() < 0.5, "{hip}: {p} vs {want}");
        }
        // Only the left thigh: the right hip stays, and its side is named.
        let left: Vec<bool> = (0..m.triangles.len()).map(|t| t < 64).collect();
        let (out, missed) = hips_from_thighs(&j, &m, &left, 700.0, 1000.0, &HIPS_OWN, 1.0);
        assert_eq!(missed, vec!["right"]);
        assert_eq!(out[joint_index("r_hip")], j[joint_index("r_hip")]);
    }

    #[test]
    fn a_tube_without_a_narrowing_has_no_crease() {
        let mut m = arm();
        // Cut the hand off: the tube ends at the narrowing.
        let keep: Vec<bool> = m
            .triangles
            .iter()
            .map(|t| t.iter().all(|&i| m.positions[i as usize].x <= 300.0))
            .collect();
        let elbow = Point3::new(50.0, 0.0, 0.0);
        let wrist = Point3::new(280.0, 0.0, 0.0);
        assert_eq!(wrist_crease(&m, &keep, &elbow, &wrist, 1000.0), None);
        m.triangles.clear();
        assert_eq!(wrist_crease(&m, &[], &elbow, &wrist, 1000.0), None);
    }
}
