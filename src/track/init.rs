//! Automatic initialisation: a first guess of where the body is and which way it faces, from the
//! lifted detections alone, so that no frame ever needs a manual start.

use crate::body::pose::EvalJoint;
use crate::geom::Intrinsics;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector2, Vector3};

const NECK: EvalJoint = EvalJoint::Neck;
const R_SHOULDER: EvalJoint = EvalJoint::RShoulder;
const L_SHOULDER: EvalJoint = EvalJoint::LShoulder;
const R_HIP: EvalJoint = EvalJoint::RHip;
const L_HIP: EvalJoint = EvalJoint::LHip;

/// Where the rest-pose body's pelvis and evaluation joints are, relative to each other: what a
/// guess needs to place the model's pelvis from detected joints.
#[derive(Debug, Clone, Copy)]
pub struct RestBody {
    /// Evaluation joints minus the pelvis, avatar frame (mm).
    pub joints_from_pelvis: [Vector3<f32>; 13],
}

/// A rough root placement: pelvis position and avatar-to-camera orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RootGuess {
    pub pelvis_mm: Vector3<f32>,
    pub orientation: UnitQuaternion<f32>,
}

/// Guesses the root from lifted 3D joints: the avatar's +X (the subject's left) from the
/// right-to-left shoulder and hip vectors, +Y (up) from the hips to the neck, and the pelvis
/// from the joints' centroid less the rest body's offsets. `None` when the torso is not seen
/// well enough (no left-right pair, or no vertical). With `foreshortening`, a torso the image
/// shows turned far from the camera gets that turn (`foreshortened_left`) where the lifted
/// depths say less.
pub fn guess_root(
    joints: &[Option<Point3<f32>>; 13],
    rest: &RestBody,
    foreshortening: bool,
) -> Option<RootGuess> {
    let pair = |l: EvalJoint, r: EvalJoint| Some(joints[l]? - joints[r]?);
    let mut left = Vector3::zeros();
    let mut pairs = 0;
    for (l, r) in [(L_SHOULDER, R_SHOULDER), (L_HIP, R_HIP)] {
        if let Some(v) = pair(l, r) {
            left += v;
            pairs += 1;
        }
    }
    if pairs == 0 || left.norm() < 50.0 {
        return None;
    }
    let y = torso_up(joints)?;
    let left = left - y * left.dot(&y);
    let left = if foreshortening {
        foreshortened_left(left, &y, joints, rest).unwrap_or(left)
    } else {
        left
    };
    let x = left.normalize();
    Some(placed(joints, rest, x, y))
}

/// The unit vector from the hips' mean to the mean of the neck and shoulders: the torso's up.
/// `None` without a joint at either end or with them under 150 mm apart.
fn torso_up(joints: &[Option<Point3<f32>>; 13]) -> Option<Vector3<f32>> {
    let top = mean(&[joints[NECK], joints[L_SHOULDER], joints[R_SHOULDER]])?;
    let bottom = mean(&[joints[L_HIP], joints[R_HIP]])?;
    let up = top - bottom;
    (up.norm() >= 150.0).then(|| up.normalize())
}

/// The root whose +X (the subject's left) and +Y (up) are `x` and `y` (orthonormal), with the
/// pelvis where every seen joint, less its rest offset turned into the camera frame, puts it.
fn placed(
    joints: &[Option<Point3<f32>>; 13],
    rest: &RestBody,
    x: Vector3<f32>,
    y: Vector3<f32>,
) -> RootGuess {
    let z = x.cross(&y);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let orientation = UnitQuaternion::from_rotation_matrix(&r);
    let mut sum = Vector3::zeros();
    let mut n = 0.0;
    for (j, off) in joints.iter().zip(&rest.joints_from_pelvis) {
        if let Some(p) = j {
            sum += p.coords - orientation * off;
            n += 1.0;
        }
    }
    RootGuess {
        pelvis_mm: sum / n,
        orientation,
    }
}

/// The root of a person seen side-on whose shoulders and hips give no left-right vector (one
/// of each pair hidden, or both lifted onto the near side's surface, where [`guess_root`]
/// gives up): facing along a clear facing cue ([`facing_cue`](super::observation::facing_cue),
/// image-plane direction), square to the camera's ray, up from the hips to the neck (`upright`,
/// the floor's normal or the camera's up, where the torso gives no vertical). Without
/// it a re-initialisation inherits the lost solution's facing, the very thing that went wrong.
/// `None` without a clear cue or a vertical.
pub fn side_on_root(
    joints: &[Option<Point3<f32>>; 13],
    rest: &RestBody,
    cue: Vector2<f32>,
    upright: Vector3<f32>,
) -> Option<RootGuess> {
    if cue.norm() < SIDE_ON_CUE || joints.iter().flatten().count() == 0 {
        return None;
    }
    let y = torso_up(joints).unwrap_or_else(|| upright.normalize());
    // The camera's +X and +Y run along the image's; the ray's part is unknown and left out.
    let forward = Vector3::new(cue.x, cue.y, 0.0);
    let forward = forward - y * forward.dot(&y);
    if forward.norm() < 1e-3 {
        return None;
    }
    let x = y.cross(&forward.normalize());
    Some(placed(joints, rest, x, y))
}

/// The largest cosine of the torso's turn from the image plane that foreshortening may set.
/// The image breadth is read against the model's joint centres, and a detector's shoulders and
/// hips sit off those by some percent (V2's simulated detections 17% narrower: 34 degrees of
/// turn read on a person facing the camera); beyond 60 degrees such an error moves the turn by
/// a few degrees, and side-on is where lifting fails.
const FORESHORTENED_MAX_COS: f32 = 0.5;

/// The torso's left-right vector with its part along the camera ray rebuilt from the image.
/// Lifting reads the nearest surface under each detection, so side-on the far shoulder and hip
/// land on the near side's surface and the vector's depth part shrinks towards nothing: the
/// guess turns towards the camera (unseen u3 and u5, side-on: 40-45 degrees off, which the
/// initial fit kept for the pelvis). Its part across the ray comes from the image and holds:
/// against the rest body's shoulder and hip breadths it gives how far the torso is turned
/// (the cosine of the yaw), and the depth part keeps only its sign.
fn foreshortened_left(
    left: Vector3<f32>,
    up: &Vector3<f32>,
    joints: &[Option<Point3<f32>>; 13],
    rest: &RestBody,
) -> Option<Vector3<f32>> {
    let centre = mean(&[
        joints[L_SHOULDER],
        joints[R_SHOULDER],
        joints[L_HIP],
        joints[R_HIP],
    ])?;
    // The ray to the torso, made square to up: the direction the depth part lies along.
    let ray = centre - up * centre.dot(up);
    if ray.norm() < 1.0 {
        return None;
    }
    let ray = ray.normalize();
    let mut breadth = 0.0;
    for (l, r) in [(L_SHOULDER, R_SHOULDER), (L_HIP, R_HIP)] {
        if joints[l].is_some() && joints[r].is_some() {
            breadth += (rest.joints_from_pelvis[l] - rest.joints_from_pelvis[r]).norm();
        }
    }
    let across = left - ray * left.dot(&ray);
    if breadth < 1.0 || across.norm() < 1.0 {
        return None;
    }
    let cos = (across.norm() / breadth).min(1.0);
    // Both readings err towards facing the camera (lifting shrinks the depth part; detectors
    // that mark the shoulders' and hips' surface rather than their centres widen the image
    // part), so the one turned further from the camera is kept.
    if cos >= across.norm() / left.norm() || cos > FORESHORTENED_MAX_COS {
        return None;
    }
    let sign = if left.dot(&ray) < 0.0 { -1.0 } else { 1.0 };
    Some(across.normalize() * cos + ray * (sign * (1.0 - cos * cos).sqrt()))
}

/// A facing cue at least this long (share of a side-on view) is clear enough to overrule the
/// torso's left-right vector.
const SIDE_ON_CUE: f32 = 0.5;
/// The guess must face at least this far out of the image plane's normal for its sign to be
/// testable against the cue.
const SIDE_ON_GUESS: f32 = 0.2;

/// `guess` turned half a turn about its up axis when a clear side-on facing cue
/// ([`facing_cue`](super::observation::facing_cue), image-plane part of the facing) points the
/// other way. Side-on, the torso's left-right vector lies along the ray, where the far
/// shoulder and hip lift onto the near side's surface, so its sign is a coin toss; the face and
/// the feet still show which way the person looks.
pub fn face_by_cue(guess: RootGuess, cue: Vector2<f32>, k: &Intrinsics) -> RootGuess {
    if cue.norm() < SIDE_ON_CUE {
        return guess;
    }
    let p0 = Point3::from(guess.pelvis_mm);
    let step_mm = 100.0;
    let forward = guess.orientation * Vector3::z();
    let (Some(a), Some(b)) = (k.project(&p0), k.project(&(p0 + forward * step_mm))) else {
        return guess;
    };
    let facing = (b - a) / (step_mm * k.fx as f32 / p0.z);
    if facing.norm() < SIDE_ON_GUESS || facing.dot(&cue) >= 0.0 {
        return guess;
    }
    let up = guess.orientation * Vector3::y_axis();
    RootGuess {
        pelvis_mm: guess.pelvis_mm,
        orientation: UnitQuaternion::from_axis_angle(&up, std::f32::consts::PI) * guess.orientation,
    }
}

fn mean(points: &[Option<Point3<f32>>]) -> Option<Vector3<f32>> {
    let seen: Vec<Vector3<f32>> = points.iter().flatten().map(|p| p.coords).collect();
    if seen.is_empty() {
        return None;
    }
    Some(seen.iter().sum::<Vector3<f32>>() / seen.len() as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rest body with arms out, 360 mm between the shoulders and 180 between the hips.
    fn test_rest() -> RestBody {
        RestBody {
            joints_from_pelvis: [
                Vector3::new(0.0, 500.0, 0.0),
                Vector3::new(-180.0, 450.0, 0.0),
                Vector3::new(-450.0, 450.0, 0.0),
                Vector3::new(-700.0, 450.0, 0.0),
                Vector3::new(180.0, 450.0, 0.0),
                Vector3::new(450.0, 450.0, 0.0),
                Vector3::new(700.0, 450.0, 0.0),
                Vector3::new(-90.0, -60.0, 0.0),
                Vector3::new(-90.0, -500.0, 0.0),
                Vector3::new(-90.0, -900.0, 0.0),
                Vector3::new(90.0, -60.0, 0.0),
                Vector3::new(90.0, -500.0, 0.0),
                Vector3::new(90.0, -900.0, 0.0),
            ],
        }
    }

    #[test]
    fn recovers_a_turned_and_moved_torso() {
        let rest = test_rest();
        // Camera frame: +Y down. The subject faces the camera (avatar +Z = camera -Z) turned
        // 30 degrees about the vertical.
        let base = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::FRAC_PI_6);
        let q = turn * base;
        let pelvis = Vector3::new(100.0, 200.0, 3000.0);
        let joints: [Option<Point3<f32>>; 13] =
            std::array::from_fn(|i| Some(Point3::from(pelvis + q * rest.joints_from_pelvis[i])));
        let g = guess_root(&joints, &rest, true).unwrap();
        assert!((g.pelvis_mm - pelvis).norm() < 1.0, "{}", g.pelvis_mm);
        assert!(
            g.orientation.angle_to(&q) < 0.01,
            "{}",
            g.orientation.angle_to(&q)
        );
    }

    #[test]
    fn a_side_on_torso_is_turned_by_its_foreshortening() {
        let rest = test_rest();
        // Turned 80 degrees from facing the camera; lifting has put the far shoulder and hip
        // nearly on the near ones' surface (a fifth of their depth apart is left, the sign
        // that the facing cue otherwise settles).
        let base = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 80f32.to_radians());
        let q = turn * base;
        let pelvis = Vector3::new(100.0, 200.0, 3000.0);
        let mut joints: [Option<Point3<f32>>; 13] =
            std::array::from_fn(|i| Some(Point3::from(pelvis + q * rest.joints_from_pelvis[i])));
        for (a, b) in [(L_SHOULDER, R_SHOULDER), (L_HIP, R_HIP)] {
            let (pa, pb) = (joints[a].unwrap(), joints[b].unwrap());
            let shrink = |z: f32| pa.z.min(pb.z) + 0.2 * (z - pa.z.min(pb.z));
            joints[a] = Some(Point3::new(pa.x, pa.y, shrink(pa.z)));
            joints[b] = Some(Point3::new(pb.x, pb.y, shrink(pb.z)));
        }
        let err = |f: bool| {
            guess_root(&joints, &rest, f)
                .unwrap()
                .orientation
                .angle_to(&q)
                .to_degrees()
        };
        assert!(err(true) < 5.0, "{}", err(true));
        assert!(err(false) > 25.0, "{}", err(false));
        // Facing the camera (within 60 degrees) the lifted depths are kept: the image breadth
        // then depends on where a detector marks the joints.
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5) * base;
        let joints: [Option<Point3<f32>>; 13] = std::array::from_fn(|i| {
            Some(Point3::from(pelvis + q * rest.joints_from_pelvis[i] * 0.9))
        });
        let a = guess_root(&joints, &rest, true).unwrap().orientation;
        let b = guess_root(&joints, &rest, false).unwrap().orientation;
        assert!(a.angle_to(&b) < 1e-4);
    }

    #[test]
    fn a_side_on_person_without_a_left_right_pair_faces_along_the_cue() {
        let rest = test_rest();
        // Side-on, facing image +x: avatar +X (left) = camera +Z, +Y = camera -Y, +Z = camera
        // +X; the far (left) shoulder and hip are hidden, so no pair gives a left-right vector.
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[Vector3::z(), -Vector3::y(), Vector3::x()]),
        ));
        let pelvis = Vector3::new(-150.0, 100.0, 2800.0);
        let mut joints: [Option<Point3<f32>>; 13] =
            std::array::from_fn(|i| Some(Point3::from(pelvis + q * rest.joints_from_pelvis[i])));
        for j in [L_SHOULDER, L_HIP] {
            joints[j] = None;
        }
        assert!(guess_root(&joints, &rest, true).is_none());
        let up = -Vector3::y();
        let g = side_on_root(&joints, &rest, Vector2::new(0.9, 0.1), up).unwrap();
        assert!(g.orientation.angle_to(&q).to_degrees() < 0.1);
        assert!((g.pelvis_mm - pelvis).norm() < 1.0, "{}", g.pelvis_mm);
        // The other way round the guess turns with the cue.
        let g = side_on_root(&joints, &rest, Vector2::new(-0.9, 0.0), up).unwrap();
        let forward = g.orientation * Vector3::z();
        assert!((forward + Vector3::x()).norm() < 1e-4, "{forward}");
        // With the hips unseen too, up comes from `upright`, the torso leaning 10 degrees.
        joints[R_HIP] = None;
        let lean = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f32.to_radians());
        let g = side_on_root(&joints, &rest, Vector2::new(0.9, 0.0), lean * up).unwrap();
        assert!(((g.orientation * Vector3::y()) - lean * up).norm() < 1e-4);
        // A weak cue (facing the camera or away) or nothing seen: no guess.
        assert!(side_on_root(&joints, &rest, Vector2::new(0.3, 0.0), up).is_none());
        assert!(side_on_root(&[None; 13], &rest, Vector2::new(0.9, 0.0), up).is_none());
    }

    #[test]
    fn a_side_on_cue_turns_a_guess_that_faces_the_other_way() {
        let k = Intrinsics::DEFAULT;
        // Side-on, facing image +x: avatar +Z = camera +X, avatar +Y = camera -Y.
        let right = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[Vector3::z(), -Vector3::y(), Vector3::x()]),
        ));
        let guess = RootGuess {
            pelvis_mm: Vector3::new(0.0, 0.0, 3000.0),
            orientation: right,
        };
        let turned = |cue: Vector2<f32>| face_by_cue(guess, cue, &k).orientation;
        // The cue agrees, is too weak, or disagrees.
        assert!(turned(Vector2::new(0.9, 0.1)).angle_to(&right) < 1e-4);
        assert!(turned(Vector2::new(-0.3, 0.0)).angle_to(&right) < 1e-4);
        let flipped = turned(Vector2::new(-0.8, 0.2));
        let forward = flipped * Vector3::z();
        assert!((forward + Vector3::x()).norm() < 1e-4, "{forward}");
        assert!(((flipped * Vector3::y()) + Vector3::y()).norm() < 1e-4);
        // Facing the camera the cue cannot tell the sign: nothing changes.
        let front = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
        let g = RootGuess {
            orientation: front,
            ..guess
        };
        assert!(
            face_by_cue(g, Vector2::new(-0.8, 0.0), &k)
                .orientation
                .angle_to(&front)
                < 1e-4
        );
    }

    #[test]
    fn no_left_right_pair_gives_no_guess() {
        let rest = RestBody {
            joints_from_pelvis: [Vector3::zeros(); 13],
        };
        let mut joints = [None; 13];
        joints[NECK] = Some(Point3::new(0.0, -500.0, 3000.0));
        joints[L_HIP] = Some(Point3::new(90.0, 0.0, 3000.0));
        assert!(guess_root(&joints, &rest, true).is_none());
    }
}
