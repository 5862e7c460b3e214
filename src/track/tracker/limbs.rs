//! The limbs as the tracker handles them (which joints end which limb, which angles move only
//! undetected joints, the relaxed pose), the tracker's constants, and small state helpers.

use crate::body::pose::{ANGLE_COUNT, Limb};
use crate::geom::plane::{Plane, fit_floor};
use crate::geom::{Calibration, Intrinsics};
use crate::io::depth::DepthFrame;
use nalgebra::Point2;

/// How near the image border (px) a limb's base joint must be for the limb to have left the
/// image rather than merely been put outside it by a wrong solution.
pub(super) const BORDER_PX: f32 = 48.0;

/// Which limbs (by [`Limb::index`]) have left the image: in the previous solution (`reference`, pixels) the
/// limb's base joint is at the image border and its end joints outside the image, and no end
/// joint is detected.
pub fn unseen_limbs(
    joints_2d: &[Option<Point2<f32>>; 13],
    reference: Option<&[Option<Point2<f32>>; 13]>,
    width: u32,
    height: u32,
) -> [bool; Limb::COUNT] {
    let Some(r) = reference else {
        return [false; Limb::COUNT];
    };
    let (w, h) = (width as f32, height as f32);
    let within = |p: &Option<Point2<f32>>, m: f32| {
        p.is_some_and(|p| p.x < m || p.y < m || p.x >= w - m || p.y >= h - m)
    };
    Limb::ALL.map(|limb| {
        limb.joints().is_some_and(|(base, ends)| {
            within(&r[base], BORDER_PX)
                && ends
                    .iter()
                    .all(|&j| joints_2d[j].is_none() && within(&r[j], 0.0))
        })
    })
}

/// The angles of `limb` that move only joints nobody detected: all of them without the middle
/// and end joint, the [`outer_angles`] without the end joint.
pub(super) fn undetected_angles(
    limb: Limb,
    joints_2d: &[Option<Point2<f32>>; 13],
) -> &'static [usize] {
    let Some((_, [middle, end])) = limb.joints() else {
        return &[];
    };
    match (joints_2d[middle].is_some(), joints_2d[end].is_some()) {
        (_, true) => &[],
        (true, false) => outer_angles(limb),
        (false, false) => limb.angles(),
    }
}

/// The angles of `limb` that move only its end joint (wrist, ankle) and not its middle one
/// (elbow, knee): the twist of the upper limb, the elbow or knee, the ankle.
pub(super) fn outer_angles(limb: Limb) -> &'static [usize] {
    match limb {
        Limb::Head | Limb::Spine => &[],
        Limb::LeftArm => &[11, 15],
        Limb::RightArm => &[14, 16],
        Limb::LeftLeg => &[19, 23, 25, 26],
        Limb::RightLeg => &[22, 24, 27, 28],
    }
}

/// The relaxed standing pose's angles: straight, the arms halfway down (a fair middle between
/// a T-pose and at the side).
pub(super) const RELAXED: [f32; ANGLE_COUNT] = {
    let mut a = [0.0; ANGLE_COUNT];
    a[10] = 0.9;
    a[13] = 0.9;
    a
};

/// How far in front of its shoulder a lifted elbow or wrist may be before it counts as hidden.
pub(super) const HIDDEN_MARGIN_MM: f32 = 150.0;

/// Budget and 2D share of the joints-only refit of one limb (forward kinematics only).
pub(super) const LIMB_PARTICLES: usize = 32;
pub(super) const LIMB_GENERATIONS: usize = 30;
pub(super) const LIMB_ALPHA: f32 = 0.9;
/// 2D share of the joint term in the second fit of a (re)initialisation: there the lifted
/// joints decide on which side of the body each limb lies, which the image cannot tell.
pub const INIT_DEPTH_ALPHA: f32 = 0.8;

/// A limb pair's detections are put back only when its two sides lie this share of the
/// person's image height apart in the last solution (per joint, `observation::unswap_limbs`):
/// 0.08 is 24 px, about 24 cm, for a person 300 px tall, ten times what a limb moves between
/// frames at walking speed, and side-on arms closer than that gain nothing from a swap.
pub(super) const UNSWAP_GAIN: f32 = 0.08;

/// Frames in a row a limb pair is put back at most: the simulated detector and BlazePose
/// swap for one to three frames; a longer run more likely says the last solution had the sides
/// wrong, and the detections are followed again.
pub const UNSWAP_MAX_FRAMES: usize = 5;

/// Angles (indices into the 29) that twist a limb about its own axis.
pub(super) const TWISTS: [usize; 6] = [9, 12, 17, 20, 26, 28];

/// Whether a pixel lies outside the depth image.
pub(super) fn outside_image(p: &Point2<f32>, k: &Intrinsics) -> bool {
    p.x < 0.0 || p.y < 0.0 || p.x >= k.width as f32 || p.y >= k.height as f32
}

/// The median depth under the detected joints (the subject's distance before any solution).
pub(super) fn median_depth_at(
    joints: &[Option<Point2<f32>>; 13],
    depth: &DepthFrame,
) -> Option<f32> {
    let mut z: Vec<f32> = joints
        .iter()
        .flatten()
        .filter_map(|p| {
            let (u, v) = (p.x.round(), p.y.round());
            if u < 0.0 || v < 0.0 || u >= depth.width as f32 || v >= depth.height as f32 {
                return None;
            }
            let d = depth.at(u as u32, v as u32);
            (d > 0.0).then_some(d)
        })
        .collect();
    if z.is_empty() {
        return None;
    }
    let mid = z.len() / 2;
    let (_, m, _) = z.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

/// The floor plane from one frame's depth (static camera: found once per sequence); `None` when
/// no plane below the camera holds a tenth of the readings.
pub fn estimate_floor(depth: &DepthFrame, calibration: &Calibration) -> Option<Plane> {
    let k = &calibration.intrinsics;
    let mut points = Vec::new();
    for v in (0..depth.height).step_by(2) {
        for u in (0..depth.width).step_by(2) {
            let d = depth.at(u, v);
            if d > 0.0 {
                points.push(k.backproject(u as f32, v as f32, d));
            }
        }
    }
    let plane = fit_floor(&points).ok()?;
    // A floor holds a good share of the lower image; otherwise it is some other plane.
    let inliers = points
        .iter()
        .filter(|p| plane.signed_distance(p).abs() < 20.0)
        .count();
    (inliers * 10 >= points.len()).then_some(plane)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::pose::EvalJoint;

    #[test]
    fn each_limbs_outer_angles_are_its_own_and_twists_belong_to_limbs() {
        for limb in Limb::ALL {
            for a in outer_angles(limb) {
                assert!(limb.angles().contains(a), "{limb:?}: angle {a}");
            }
        }
        for t in TWISTS {
            assert!(
                Limb::ALL.iter().any(|l| l.angles().contains(&t)),
                "twist {t}"
            );
        }
    }

    #[test]
    fn a_limb_whose_end_is_detected_frees_no_angle() {
        let mut j = [None; 13];
        let arm = Limb::LeftArm;
        assert_eq!(undetected_angles(arm, &j), arm.angles());
        j[EvalJoint::LElbow] = Some(Point2::new(10.0, 10.0));
        assert_eq!(undetected_angles(arm, &j), outer_angles(arm));
        j[EvalJoint::LWrist] = Some(Point2::new(12.0, 30.0));
        assert!(undetected_angles(arm, &j).is_empty());
        assert!(
            undetected_angles(Limb::Head, &j).is_empty(),
            "the head has no end joint"
        );
    }

    #[test]
    fn the_median_depth_skips_holes_and_joints_outside_the_image() {
        let mut depth = DepthFrame::zeros(8, 8);
        let mut j = [None; 13];
        for (i, (u, v, z)) in [(1, 1, 1000.0), (2, 5, 3000.0), (6, 6, 2000.0), (3, 3, 0.0)]
            .into_iter()
            .enumerate()
        {
            depth.mm[v * 8 + u] = z;
            j[i] = Some(Point2::new(u as f32, v as f32));
        }
        j[4] = Some(Point2::new(-3.0, 2.0));
        j[5] = Some(Point2::new(2.0, 9.0));
        assert_eq!(median_depth_at(&j, &depth), Some(2000.0));
        assert_eq!(median_depth_at(&[None; 13], &depth), None);
    }

    #[test]
    fn a_limb_has_left_the_image_only_from_the_border() {
        let (w, h) = (640, 480);
        let mut r = [Some(Point2::new(320.0, 240.0)); 13];
        // Left arm: the shoulder at the right border, elbow and wrist beyond it.
        r[4] = Some(Point2::new(630.0, 200.0));
        r[5] = Some(Point2::new(700.0, 200.0));
        r[6] = Some(Point2::new(760.0, 200.0));
        let none = [None; 13];
        assert_eq!(
            unseen_limbs(&none, Some(&r), w, h),
            [false, false, true, false, false, false]
        );
        // A detected wrist says the arm is in the picture after all.
        let mut seen = none;
        seen[6] = Some(Point2::new(600.0, 210.0));
        assert_eq!(unseen_limbs(&seen, Some(&r), w, h), [false; 6]);
        // A shoulder in the middle of the image with the hand put outside: a wrong solution.
        r[4] = Some(Point2::new(400.0, 200.0));
        assert_eq!(unseen_limbs(&none, Some(&r), w, h), [false; 6]);
        assert_eq!(unseen_limbs(&none, None, w, h), [false; 6]);
    }
}
