//! One frame as the objective sees it: the subject's box B, the observed depth resampled into the
//! hypotheses' tile and classified, and the detected joints in 2D and lifted to 3D.

use crate::body::pose::{EVAL_JOINTS, EvalJoint};
use crate::geom::plane::Plane;
use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;
use crate::io::openpose::{Detections, KeypointLayout, Person};
use crate::render::{View, Viewport};
use anyhow::Result;
use nalgebra::{Point2, Point3, Vector2};

/// What an observed pixel of the tile is, for the depth term.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelClass {
    /// Within the depth band around the previous solution: the subject (to be explained).
    Subject,
    /// Beyond the band: the room behind the subject; rendering over it is a precision miss.
    Background,
    /// On the floor plane: rendering in front of it costs how far it sticks out.
    Floor,
    /// No reading, or something in front of the band (an occluder): says nothing.
    Unknown,
}

/// The observed depth of box B at the tile's resolution: what every hypothesis is compared with.
#[derive(Debug, Clone)]
pub struct DepthTarget {
    pub view: View,
    /// Observed depth per tile pixel (mm; 0 where unknown), row-major.
    pub depth_mm: Vec<f32>,
    pub class: Vec<PixelClass>,
    /// Pixels of class [`PixelClass::Subject`]: the shared normaliser of E_D.
    pub subject_pixels: u32,
}

impl DepthTarget {
    /// What a perfect sensor sees of a body alone in an empty room, from its rendered depth
    /// (`depth_mm`, 0 where it does not show): subject where it shows, background elsewhere. The
    /// body's own pose then scores E_D 0: a known answer for tests and benchmarks of scorers.
    pub fn of_body_alone(view: View, depth_mm: Vec<f32>) -> DepthTarget {
        let class: Vec<PixelClass> = depth_mm
            .iter()
            .map(|&d| {
                if d > 0.0 {
                    PixelClass::Subject
                } else {
                    PixelClass::Background
                }
            })
            .collect();
        let subject_pixels = class.iter().filter(|c| **c == PixelClass::Subject).count() as u32;
        DepthTarget {
            view,
            depth_mm,
            class,
            subject_pixels,
        }
    }
}

/// How the observation is made from a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationOptions {
    pub tile_w: u32,
    pub tile_h: u32,
    /// Observed depths farther than this from the previous solution's depth are not the subject.
    pub depth_band_mm: f32,
    /// Detections below this confidence are skipped.
    pub min_confidence: f32,
    /// Margin around the union of boxes, as a fraction of its larger side.
    pub box_margin: f32,
    /// Observed points this close to the floor plane are floor (mm).
    pub floor_tolerance_mm: f32,
}

impl Default for ObservationOptions {
    fn default() -> Self {
        ObservationOptions {
            tile_w: 64,
            tile_h: 64,
            depth_band_mm: 1200.0,
            min_confidence: 0.3,
            box_margin: 0.08,
            floor_tolerance_mm: 25.0,
        }
    }
}

/// One frame ready for scoring.
#[derive(Debug, Clone)]
pub struct Observation {
    /// The depth camera's intrinsics (the detections are mapped into its pixels).
    pub intrinsics: Intrinsics,
    /// Detected evaluation joints (px), `None` where missing or unsure.
    pub joints_2d_px: [Option<Point2<f32>>; 13],
    /// The detections lifted through the depth map and pushed back inside the body (mm).
    pub joints_3d_mm: [Option<Point3<f32>>; 13],
    pub target: DepthTarget,
    /// How many evaluation joints were detected.
    pub detected: usize,
}

/// Keypoint index of each evaluation joint in the two OpenPose layouts.
fn layout_index(layout: KeypointLayout, eval: usize) -> usize {
    const BODY25: [usize; 13] = [1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14];
    const COCO18: [usize; 13] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13];
    match layout {
        KeypointLayout::Body25 => BODY25[eval],
        KeypointLayout::Coco18 => COCO18[eval],
    }
}

/// How far behind the visible surface each evaluation joint's centre lies (mm): the method
/// pushes lifted joints 5-10 cm back along the ray by joint type.
const PUSH_BACK_MM: [f32; 13] = [
    80.0,  // neck
    70.0,  // r_shoulder
    50.0,  // r_elbow
    40.0,  // r_wrist
    70.0,  // l_shoulder
    50.0,  // l_elbow
    40.0,  // l_wrist
    100.0, // r_hip
    60.0,  // r_knee
    50.0,  // r_ankle
    100.0, // l_hip
    60.0,  // l_knee
    50.0,  // l_ankle
];

/// One person's evaluation joints in depth-camera pixels; `scale` maps colour to depth pixels.
pub fn person_joints(
    person: &Person,
    layout: KeypointLayout,
    scale: (f32, f32),
    min_confidence: f32,
) -> [Option<Point2<f32>>; 13] {
    std::array::from_fn(|i| {
        let k = person.keypoints.get(layout_index(layout, i))?;
        let ok = k.confidence >= min_confidence
            && k.confidence > 0.0
            && k.x_px.is_finite()
            && k.y_px.is_finite();
        ok.then(|| Point2::new(k.x_px * scale.0, k.y_px * scale.1))
    })
}

/// The person whose joints lie closest (mean image distance) to `reference`, else the one with
/// the most detected joints; `None` without anybody.
pub fn pick_person(
    detections: &Detections,
    scale: (f32, f32),
    min_confidence: f32,
    reference: Option<&[Option<Point2<f32>>; 13]>,
) -> Option<[Option<Point2<f32>>; 13]> {
    pick_person_index(detections, scale, min_confidence, reference).map(|(_, joints)| joints)
}

/// [`pick_person`]'s choice with its index into `detections.people`.
pub fn pick_person_index(
    detections: &Detections,
    scale: (f32, f32),
    min_confidence: f32,
    reference: Option<&[Option<Point2<f32>>; 13]>,
) -> Option<(usize, [Option<Point2<f32>>; 13])> {
    let candidates: Vec<(usize, [Option<Point2<f32>>; 13])> = detections
        .people
        .iter()
        .map(|p| person_joints(p, detections.layout, scale, min_confidence))
        .enumerate()
        .filter(|(_, j)| j.iter().flatten().count() >= 2)
        .collect();
    let mut best: Option<(f32, usize)> = None;
    for (ci, (_, c)) in candidates.iter().enumerate() {
        let key = match reference {
            Some(r) => {
                let d: Vec<f32> = c
                    .iter()
                    .zip(r)
                    .filter_map(|(a, b)| Some((a.as_ref()? - b.as_ref()?).norm()))
                    .collect();
                if d.is_empty() {
                    f32::MAX / 2.0
                } else {
                    d.iter().sum::<f32>() / d.len() as f32
                }
            }
            None => -(c.iter().flatten().count() as f32),
        };
        if best.is_none_or(|(k, _)| key < k) {
            best = Some((key, ci));
        }
    }
    best.map(|(_, ci)| candidates[ci])
}

/// The evaluation joints' left-right twins, limb by limb as (right, left): the arms, then the
/// legs. A detector that confuses the sides does so for a whole limb pair at once.
pub const LIMB_TWINS: [[(EvalJoint, EvalJoint); 3]; 2] = {
    use EvalJoint::*;
    [
        [(RShoulder, LShoulder), (RElbow, LElbow), (RWrist, LWrist)],
        [(RHip, LHip), (RKnee, LKnee), (RAnkle, LAnkle)],
    ]
};

/// Exchanges the left and right labels of one limb pair (`limb`: 0 the arms, 1 the legs).
pub fn swap_limb<T>(joints: &mut [Option<T>; 13], limb: usize) {
    for &(r, l) in &LIMB_TWINS[limb] {
        joints.swap(r.index(), l.index());
    }
}

/// A swap must explain the prediction at least this much better (its cost over the kept
/// labels' cost): a side-on person's two arms project near one another, and there either
/// labelling fits and the detections are left alone.
const SWAP_COST_RATIO: f32 = 0.5;

/// Which limb pairs (arms, legs) of `joints` had their left and right labels exchanged, judged
/// against `predicted` (where the last solution puts the same joints, same pixels), and puts
/// them back. A pair is exchanged when the crossed labels fit the prediction under
/// [`SWAP_COST_RATIO`] of the kept ones' distance and at least `min_gain_px` closer per joint: one frame
/// of swapped detections pulls a tracked limb across the body, where the objective then finds a
/// second minimum (the other limb's depth), and the next frames' detections pull it back: two
/// jumps of half a metre where the person moved a few centimetres. `allowed` says which pairs
/// may be put back (the tracker stops after a few frames in a row: then the detections more
/// likely say that the last solution had the sides wrong).
pub fn unswap_limbs(
    joints: &mut [Option<Point2<f32>>; 13],
    predicted: &[Option<Point2<f32>>; 13],
    min_gain_px: f32,
    allowed: [bool; 2],
) -> [bool; 2] {
    let mut swapped = [false; 2];
    for (limb, twins) in LIMB_TWINS.iter().enumerate() {
        let (mut kept, mut crossed, mut n) = (0.0f32, 0.0f32, 0u32);
        for &(r, l) in twins {
            let (Some(pr), Some(pl)) = (predicted[r], predicted[l]) else {
                continue;
            };
            // Each side's detection against its own prediction and against its twin's.
            for (d, own, twin) in [(joints[r], pr, pl), (joints[l], pl, pr)] {
                if let Some(d) = d {
                    kept += (d - own).norm();
                    crossed += (d - twin).norm();
                    n += 1;
                }
            }
        }
        if n > 0 && crossed < SWAP_COST_RATIO * kept && kept - crossed >= min_gain_px * n as f32 {
            swapped[limb] = true;
            if allowed[limb] {
                swap_limb(joints, limb);
            }
        }
    }
    swapped
}

/// Side-on length (mm) of the facing cues: nose ahead of the ears, big toe ahead of the heel.
const NOSE_EARS_MM: f32 = 110.0;
const HEEL_TOE_MM: f32 = 240.0;

/// Which way a person faces in the image, from what a side view shows and the torso's joints
/// do not: the nose ahead of the ears and the toes ahead of the heels. Each cue is divided by
/// its side-on length, so the result approximates the image-plane part of the unit facing
/// direction (near 1 long side-on, near 0 facing the camera or away). `px_per_mm`: depth
/// pixels per mm at the subject's distance. `None` without any cue.
pub fn facing_cue(
    person: &Person,
    layout: KeypointLayout,
    scale: (f32, f32),
    min_confidence: f32,
    px_per_mm: f32,
) -> Option<Vector2<f32>> {
    let at = |name: &str| -> Option<Vector2<f32>> {
        let k = person.keypoints.get(layout.index_of(name)?)?;
        let ok = k.confidence >= min_confidence && k.x_px.is_finite() && k.y_px.is_finite();
        ok.then(|| Vector2::new(k.x_px * scale.0, k.y_px * scale.1))
    };
    let mut cues: Vec<Vector2<f32>> = Vec::with_capacity(3);
    if let Some(nose) = at("nose") {
        let ears: Vec<Vector2<f32>> = ["r_ear", "l_ear"].iter().filter_map(|n| at(n)).collect();
        if !ears.is_empty() {
            let ear = ears.iter().sum::<Vector2<f32>>() / ears.len() as f32;
            cues.push((nose - ear) / (NOSE_EARS_MM * px_per_mm));
        }
    }
    for (toe, heel) in [("r_big_toe", "r_heel"), ("l_big_toe", "l_heel")] {
        if let (Some(t), Some(h)) = (at(toe), at(heel)) {
            cues.push((t - h) / (HEEL_TOE_MM * px_per_mm));
        }
    }
    if cues.is_empty() || px_per_mm <= 0.0 {
        return None;
    }
    Some(cues.iter().sum::<Vector2<f32>>() / cues.len() as f32)
}

/// Robust depth at a pixel: the `quantile` (0.5: the median) of the readings in a small window
/// within `band` of `z_ref` (any reading when there is no reference).
fn sample_depth(
    depth: &DepthFrame,
    p: Point2<f32>,
    z_ref: Option<f32>,
    band: f32,
    quantile: f32,
) -> Option<f32> {
    let r = 3i64;
    let (u0, v0) = (p.x.round() as i64, p.y.round() as i64);
    let mut vals: Vec<f32> = Vec::with_capacity(49);
    for v in v0 - r..=v0 + r {
        for u in u0 - r..=u0 + r {
            if u < 0 || v < 0 || u >= depth.width as i64 || v >= depth.height as i64 {
                continue;
            }
            let d = depth.at(u as u32, v as u32);
            if d > 0.0 && z_ref.is_none_or(|z| (d - z).abs() <= band) {
                vals.push(d);
            }
        }
    }
    if vals.len() < 3 {
        return None;
    }
    let rank = ((vals.len() - 1) as f32 * quantile).round() as usize;
    let (_, m, _) = vals.select_nth_unstable_by(rank, f32::total_cmp);
    Some(*m)
}

/// Which depth of the window under a detection is the joint's own surface, as a quantile of
/// the readings within the band: the median, except at the elbows and wrists, whose forearm
/// covers only part of the window and, reaching towards the camera, lies in front of the torso
/// that fills the rest (where the median reads the torso, and the arm's lifted point lands on
/// the wrong side of the body). Not the knees and ankles: side-on, the near leg covers the far
/// leg's knee, and the nearer reading is the wrong leg (four own-synth sequences: a leg 120-150
/// mm off for 50 frames of F2's cmu_05_01 with them at 0.25).
const LIFT_QUANTILE: [f32; 13] = [
    0.5, 0.5, 0.25, 0.25, 0.5, 0.25, 0.25, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5,
];

/// Lifts detected joints to 3D through the depth map, pushed back along the ray.
pub fn lift_joints(
    joints_2d: &[Option<Point2<f32>>; 13],
    depth: &DepthFrame,
    k: &Intrinsics,
    z_ref: Option<f32>,
    band: f32,
) -> [Option<Point3<f32>>; 13] {
    std::array::from_fn(|i| {
        let p = joints_2d[i]?;
        let d = sample_depth(depth, p, z_ref, band, LIFT_QUANTILE[i])?;
        let surface = k.backproject(p.x, p.y, d);
        let ray = surface.coords.normalize();
        Some(surface + ray * PUSH_BACK_MM[i])
    })
}

/// Forgets the lifted depth of elbows and wrists that lie more than `margin_mm` in front of
/// their shoulder in `previous` (the last solution's evaluation joints) but not clearly in
/// front of the whole torso. Lifting reads the nearest surface at the detected pixel; when the
/// arm is behind the body (the far arm of a subject side-on to the camera) that surface is the
/// torso, and the lifted point would pull the arm through the body towards the camera. A
/// reading more than [`TORSO_FRONT_MM`] in front of the nearest torso joint (neck, shoulders,
/// hips) cannot be the torso's surface: it is the arm itself, reaching towards the camera (a
/// forearm swung forward in a walk), and it is the only thing that tells that branch from the
/// one behind the body, which projects alike. The 2D detection is kept either way.
pub fn drop_hidden_arm_joints(
    joints_3d: &mut [Option<Point3<f32>>; 13],
    previous: &[Point3<f32>; 13],
    margin_mm: f32,
) {
    let torso_front = [0usize, 1, 4, 7, 10]
        .iter()
        .map(|&j| previous[j].z)
        .fold(f32::INFINITY, f32::min)
        - TORSO_FRONT_MM;
    // (shoulder, elbow, wrist) in evaluation order, right then left.
    for (shoulder, ends) in [(1, [2, 3]), (4, [5, 6])] {
        let limit = previous[shoulder].z - margin_mm;
        for j in ends {
            if joints_3d[j].is_some_and(|p| p.z < limit && p.z >= torso_front) {
                joints_3d[j] = None;
            }
        }
    }
}

/// How far in front of its nearest joint centre the torso's surface can read once lifted
/// (mm): the chest's front lies 100-130 mm ahead of the shoulder joints' line on an adult
/// (half a chest depth of 200-260 mm), less the 40-50 mm an arm joint's lifted point is
/// pushed back; 120 leaves room for depth noise at 3 m.
pub const TORSO_FRONT_MM: f32 = 120.0;

/// Axis-aligned pixel bounds, grown as points are added.
#[derive(Debug, Clone, Copy)]
pub struct PixelBox {
    pub min: (f32, f32),
    pub max: (f32, f32),
}

impl PixelBox {
    pub fn of(points: impl IntoIterator<Item = (f32, f32)>) -> Option<PixelBox> {
        let mut b: Option<PixelBox> = None;
        for (x, y) in points {
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            b = Some(match b {
                None => PixelBox {
                    min: (x, y),
                    max: (x, y),
                },
                Some(b) => PixelBox {
                    min: (b.min.0.min(x), b.min.1.min(y)),
                    max: (b.max.0.max(x), b.max.1.max(y)),
                },
            });
        }
        b
    }

    pub fn union(self, o: PixelBox) -> PixelBox {
        PixelBox {
            min: (self.min.0.min(o.min.0), self.min.1.min(o.min.1)),
            max: (self.max.0.max(o.max.0), self.max.1.max(o.max.1)),
        }
    }

    pub fn height(&self) -> f32 {
        self.max.1 - self.min.1
    }
}

/// Builds the depth target for box `b`: each tile pixel samples the observed depth at its centre
/// (the same point sampling the renderer uses) and is classified.
pub fn depth_target(
    depth: &DepthFrame,
    calib: &Calibration,
    b: PixelBox,
    z_ref_mm: f32,
    floor: Option<&Plane>,
    opts: &ObservationOptions,
) -> Result<DepthTarget> {
    let k = &calib.intrinsics;
    let side = (b.max.0 - b.min.0).max(b.max.1 - b.min.1).max(8.0);
    let margin = (opts.box_margin * side) as f64;
    let clip = |v: f32, hi: u32| v.clamp(0.0, hi as f32 - 1.0) as f64;
    let min = (clip(b.min.0, k.width), clip(b.min.1, k.height));
    let max = (clip(b.max.0, k.width), clip(b.max.1, k.height));
    let viewport = Viewport::enclosing(min, max, margin);
    let view = View::zoomed(calib, viewport, opts.tile_w, opts.tile_h)?.with_backface_culling(true);
    let n = view.pixels();
    let mut depth_mm = vec![0.0f32; n];
    let mut class = vec![PixelClass::Unknown; n];
    let mut subject = 0u32;
    for y in 0..opts.tile_h {
        for x in 0..opts.tile_w {
            let i = (y * opts.tile_w + x) as usize;
            let (u, v) = view.tile_to_image(x as f64, y as f64);
            let (u, v) = (u.round(), v.round());
            if u < 0.0 || v < 0.0 || u >= k.width as f64 || v >= k.height as f64 {
                continue;
            }
            let d = depth.at(u as u32, v as u32);
            if d <= 0.0 {
                continue;
            }
            depth_mm[i] = d;
            let on_floor = floor.is_some_and(|f| {
                let p = k.backproject(u as f32, v as f32, d);
                f.signed_distance(&p) < opts.floor_tolerance_mm
            });
            class[i] = if on_floor {
                PixelClass::Floor
            } else if d > z_ref_mm + opts.depth_band_mm {
                PixelClass::Background
            } else if d < z_ref_mm - opts.depth_band_mm {
                PixelClass::Unknown
            } else {
                subject += 1;
                PixelClass::Subject
            };
        }
    }
    Ok(DepthTarget {
        view,
        depth_mm,
        class,
        subject_pixels: subject,
    })
}

/// The names of the evaluation joints (for messages).
pub fn joint_name(i: usize) -> &'static str {
    EVAL_JOINTS[i]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::openpose::Keypoint;

    /// A BODY_25 person with the named keypoints at the given pixels.
    fn person(points: &[(&str, f32, f32)]) -> Person {
        let layout = KeypointLayout::Body25;
        let mut keypoints = vec![Keypoint::default(); layout.count()];
        for &(name, x, y) in points {
            keypoints[layout.index_of(name).unwrap()] = Keypoint {
                x_px: x,
                y_px: y,
                confidence: 0.9,
            };
        }
        Person { keypoints }
    }

    #[test]
    fn a_limb_pair_with_its_sides_exchanged_is_put_back() {
        // The last solution's arms and legs (px), a person facing the camera.
        let mut predicted = [None; 13];
        for (i, (x, y)) in [
            (320.0, 140.0), // neck
            (290.0, 165.0),
            (280.0, 205.0),
            (270.0, 240.0), // right arm
            (350.0, 165.0),
            (365.0, 205.0),
            (360.0, 240.0), // left arm
            (305.0, 250.0),
            (300.0, 320.0),
            (298.0, 390.0), // right leg
            (340.0, 250.0),
            (342.0, 320.0),
            (345.0, 390.0), // left leg
        ]
        .into_iter()
        .enumerate()
        {
            predicted[i] = Some(Point2::new(x, y));
        }
        // This frame: the person moved 4 px, the arms came out crossed, one wrist undetected.
        let truth: [Option<Point2<f32>>; 13] =
            predicted.map(|p| p.map(|p| p + Vector2::new(4.0, 1.0)));
        let mut seen = truth;
        for (r, l) in LIMB_TWINS[0] {
            seen.swap(r.index(), l.index());
        }
        seen[6] = None;
        let mut expected = truth;
        expected[3] = None; // the undetected joint, now under its own label
        let mut fixed = seen;
        assert_eq!(
            unswap_limbs(&mut fixed, &predicted, 10.0, [true; 2]),
            [true, false]
        );
        assert_eq!(fixed, expected);
        // Not allowed: reported, left alone.
        let mut held = seen;
        assert_eq!(
            unswap_limbs(&mut held, &predicted, 10.0, [false; 2]),
            [true, false]
        );
        assert_eq!(held, seen);
        // Right labels stay; side-on (both arms on one line) either labelling fits: no swap.
        let mut right = truth;
        assert_eq!(
            unswap_limbs(&mut right, &predicted, 10.0, [true; 2]),
            [false, false]
        );
        let mut side_on = predicted;
        for (r, l) in LIMB_TWINS[0] {
            side_on[l] = side_on[r].map(|p| p + Vector2::new(6.0, 0.0));
        }
        let mut crossed = side_on;
        for (r, l) in LIMB_TWINS[0] {
            crossed.swap(r.index(), l.index());
        }
        assert_eq!(
            unswap_limbs(&mut crossed, &side_on, 10.0, [true; 2]),
            [false, false]
        );
    }

    #[test]
    fn the_facing_cue_is_the_side_on_share_of_the_facing() {
        // 0.2 px per mm (about 2.9 m from a VGA Kinect): side-on the nose is 22 px ahead of
        // the ears and the toes 48 px ahead of the heels.
        let px_per_mm = 0.2;
        let side = person(&[
            ("nose", 322.0, 100.0),
            ("r_ear", 300.0, 100.0),
            ("r_big_toe", 348.0, 400.0),
            ("r_heel", 300.0, 400.0),
            ("l_big_toe", 358.0, 398.0),
            ("l_heel", 310.0, 398.0),
        ]);
        let layout = KeypointLayout::Body25;
        let c = facing_cue(&side, layout, (1.0, 1.0), 0.3, px_per_mm).unwrap();
        assert!((c.x - 1.0).abs() < 0.05 && c.y.abs() < 0.05, "{c}");
        // Facing the camera: the nose between the ears, the feet foreshortened.
        let front = person(&[
            ("nose", 300.0, 102.0),
            ("r_ear", 285.0, 100.0),
            ("l_ear", 315.0, 100.0),
            ("r_big_toe", 290.0, 405.0),
            ("r_heel", 290.0, 398.0),
        ]);
        let c = facing_cue(&front, layout, (1.0, 1.0), 0.3, px_per_mm).unwrap();
        assert!(c.norm() < 0.2, "{c}");
        // Mirrored colour-to-depth scale and no cue at all.
        let c = facing_cue(&side, layout, (-1.0, 1.0), 0.3, px_per_mm).unwrap();
        assert!(c.x < -0.9, "{c}");
        assert!(facing_cue(&person(&[("neck", 1.0, 1.0)]), layout, (1.0, 1.0), 0.3, 0.2).is_none());
    }
}
