//! Skeleton, pose vector and skinning conventions (`docs/skeleton.md`).

use avatar::body::human::{self, JOINT_NAMES, Pose, PoseMap};
use avatar::body::pose::{ANGLE_LIMITS, ANGLE_NAMES};
use avatar::body::skinning::{Blend, Skinner};
use avatar::body::{Joint, Rig, Skeleton, SkinWeights};
use nalgebra::{Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A tube along +X (an arm): rings of `seg` vertices every 10 mm from x = 0 to 600, radius 40.
fn arm_tube(seg: usize) -> (Vec<Point3<f32>>, Vec<f32>) {
    let mut pts = Vec::new();
    let mut xs = Vec::new();
    for ring in 0..=60 {
        let x = ring as f32 * 10.0;
        for s in 0..seg {
            let a = s as f32 / seg as f32 * std::f32::consts::TAU;
            pts.push(Point3::new(x, 40.0 * a.cos(), 40.0 * a.sin()));
            xs.push(x);
        }
    }
    (pts, xs)
}

/// Shoulder at 0, elbow at 300, wrist at 600; weights ramp from upper arm to forearm over
/// 250..350 mm.
fn arm_rig(xs: &[f32]) -> Rig {
    let j = |name: &str, parent, x| Joint {
        name: name.into(),
        parent,
        rest_local: Translation3::new(x, 0.0, 0.0).to_homogeneous(),
        limits: None,
    };
    let sk = Skeleton::new(vec![
        j("shoulder", None, 0.0),
        j("elbow", Some(0), 300.0),
        j("wrist", Some(1), 300.0),
    ])
    .unwrap();
    let lists: Vec<Vec<(usize, f32)>> = xs
        .iter()
        .map(|&x| {
            let t = ((x - 250.0) / 100.0).clamp(0.0, 1.0);
            vec![(0, 1.0 - t), (1, t)]
        })
        .collect();
    Rig::from_rest(sk, SkinWeights::from_lists(&lists, 0))
}

fn globals(rig: &Rig, elbow_rot: Rotation3<f32>) -> Vec<Matrix4<f32>> {
    let sk = &rig.skeleton;
    let mut g: Vec<Matrix4<f32>> = Vec::new();
    for (i, jt) in sk.joints().iter().enumerate() {
        let local = if i == 1 {
            jt.rest_local * elbow_rot.to_homogeneous()
        } else {
            jt.rest_local
        };
        g.push(match jt.parent {
            Some(p) => g[p] * local,
            None => local,
        });
    }
    g
}

#[test]
fn rest_pose_reproduces_the_rest_mesh() {
    let (pts, xs) = arm_tube(16);
    let rig = arm_rig(&xs);
    let g = rig.skeleton.rest_globals();
    let mut out = Vec::new();
    for blend in [Blend::Linear, Blend::DualQuaternion] {
        Skinner::new().skin(&rig, &pts, &g, blend, &mut out);
        let worst = pts
            .iter()
            .zip(&out)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f32::max);
        assert!(
            worst < 1e-3,
            "{blend:?}: rest pose moved a vertex by {worst} mm"
        );
    }
}

#[test]
fn elbow_bend_of_90_degrees_keeps_forearm_rigid() {
    let (pts, xs) = arm_tube(16);
    let rig = arm_rig(&xs);
    let bend = Rotation3::from_axis_angle(&Vector3::y_axis(), -std::f32::consts::FRAC_PI_2);
    let g = globals(&rig, bend);
    let elbow_inv = (g[1] * rig.inverse_bind[1]).try_inverse().unwrap();
    let mut out = Vec::new();
    for blend in [Blend::Linear, Blend::DualQuaternion] {
        Skinner::new().skin(&rig, &pts, &g, blend, &mut out);
        // Forearm vertices (fully weighted to the elbow) in the forearm bone's frame are where
        // they were at rest.
        let worst = pts
            .iter()
            .zip(&out)
            .zip(&xs)
            .filter(|(_, x)| **x >= 350.0)
            .map(|((rest, posed), _)| (elbow_inv.transform_point(posed) - rest).norm())
            .fold(0.0, f32::max);
        assert!(worst < 0.01, "{blend:?}: forearm deformed by {worst} mm");
        // The wrist ring ends up in front of the elbow: the forearm points along +Z.
        let wrist = out[out.len() - 8];
        assert!(
            (wrist.z - 300.0).abs() < 41.0 && (wrist.x - 300.0).abs() < 41.0,
            "{wrist}"
        );
    }
}

/// Area of the ring of vertices at x = 300 (the blend's middle) after a twist of the forearm.
fn ring_area(out: &[Point3<f32>], seg: usize, ring: usize) -> f32 {
    let r = &out[ring * seg..(ring + 1) * seg];
    let c = r.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / seg as f32;
    (0..seg)
        .map(|i| {
            let a = r[i].coords - c;
            let b = r[(i + 1) % seg].coords - c;
            a.cross(&b).norm() / 2.0
        })
        .sum()
}

#[test]
fn dqs_keeps_wrist_area_at_150_degrees_twist_where_lbs_shrinks() {
    let seg = 32;
    let (pts, xs) = arm_tube(seg);
    let rig = arm_rig(&xs);
    let twist = Rotation3::from_axis_angle(&Vector3::x_axis(), 150f32.to_radians());
    let g = globals(&rig, twist);
    let rest_area = ring_area(&pts, seg, 30);
    let mut out = Vec::new();
    Skinner::new().skin(&rig, &pts, &g, Blend::DualQuaternion, &mut out);
    let dqs = ring_area(&out, seg, 30);
    Skinner::new().skin(&rig, &pts, &g, Blend::Linear, &mut out);
    let lbs = ring_area(&out, seg, 30);
    assert!(
        (dqs / rest_area - 1.0).abs() < 0.10,
        "DQS area ratio {}",
        dqs / rest_area
    );
    assert!(
        lbs / rest_area < 0.5,
        "LBS area ratio {} should collapse",
        lbs / rest_area
    );
}

fn t_pose_skeleton() -> Skeleton {
    // A plain T-pose: pelvis 1000 mm up, arms along X, legs down.
    let p = |x: f32, y: f32, z: f32| Point3::new(x, y, z);
    human::skeleton_from_positions(&[
        p(0.0, 1000.0, 0.0),   // pelvis
        p(0.0, 1100.0, 0.0),   // spine
        p(0.0, 1300.0, 0.0),   // chest
        p(0.0, 1500.0, 0.0),   // neck
        p(0.0, 1600.0, 0.0),   // head
        p(30.0, 1450.0, 0.0),  // l_collar
        p(180.0, 1450.0, 0.0), // l_shoulder
        p(480.0, 1450.0, 0.0), // l_elbow
        p(730.0, 1450.0, 0.0), // l_wrist
        p(-30.0, 1450.0, 0.0),
        p(-180.0, 1450.0, 0.0),
        p(-480.0, 1450.0, 0.0),
        p(-730.0, 1450.0, 0.0),
        p(100.0, 950.0, 0.0), // l_hip
        p(100.0, 520.0, 0.0), // l_knee
        p(100.0, 90.0, 0.0),  // l_ankle
        p(100.0, 20.0, 150.0),
        p(-100.0, 950.0, 0.0),
        p(-100.0, 520.0, 0.0),
        p(-100.0, 90.0, 0.0),
        p(-100.0, 20.0, 150.0),
    ])
}

fn joint_position(map: &PoseMap, sk: &Skeleton, pose: &Pose, name: &str) -> Point3<f32> {
    let mut g = Vec::new();
    map.globals_into(sk, pose, &mut g);
    let m = g[sk.find(name).unwrap()];
    Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])
}

fn angle(name: &str) -> usize {
    ANGLE_NAMES.iter().position(|n| *n == name).unwrap()
}

/// Each limit's extreme moves the named joint the anatomical way (avatar frame = camera frame
/// here: identity orientation, pelvis at its rest height).
#[test]
fn angle_signs_follow_anatomy() {
    let sk = t_pose_skeleton();
    let map = PoseMap::new(&sk).unwrap();
    let rest = Pose::rest(Vector3::new(0.0, 1000.0, 0.0), UnitQuaternion::identity());
    let moved = |a: &str, value: f32, joint: &str| {
        let mut p = rest;
        p.angles[angle(a)] = value;
        joint_position(&map, &sk, &p, joint) - joint_position(&map, &sk, &rest, joint)
    };
    let lim = |a: &str| ANGLE_LIMITS[angle(a)];
    // Knees bend backwards only: the most negative pitch sends the ankle back (-Z) and up.
    // negative pitch sends the ankle back (-Z) and up; the positive end barely moves it.
    assert!(lim("l_knee_pitch").0 < -2.0 && lim("l_knee_pitch").1 <= 0.1);
    for (a, j) in [("l_knee_pitch", "l_ankle"), ("r_knee_pitch", "r_ankle")] {
        let d = moved(a, -1.57, j);
        assert!(d.z < -400.0 && d.y > 400.0, "{a}: {d}");
        let d = moved(a, lim(a).0, j);
        assert!(d.y > 800.0, "{a} at its limit: {d}");
    }
    // Hip flexion (max pitch) raises the knee forwards.
    let d = moved("l_hip_pitch", 1.57, "l_knee");
    assert!(d.z > 400.0, "hip flexion: {d}");
    // Elbows bend the forearm forwards at their range's far end.
    let d = moved("l_elbow_yaw", -1.57, "l_wrist");
    assert!(d.z > 240.0 && d.x < -240.0, "left elbow: {d}");
    let d = moved("r_elbow_yaw", 1.57, "r_wrist");
    assert!(d.z > 240.0 && d.x > 240.0, "right elbow: {d}");
    // Shoulder pitch +1.57 puts each arm down at the side.
    for (a, j) in [
        ("l_shoulder_pitch", "l_wrist"),
        ("r_shoulder_pitch", "r_wrist"),
    ] {
        let d = moved(a, 1.57, j);
        assert!(d.y < -540.0, "{a}: {d}");
    }
    // Shoulder yaw swings the arm forwards: negative on the left, positive on the right.
    assert!(moved("l_shoulder_yaw", -1.0, "l_wrist").z > 400.0);
    assert!(moved("r_shoulder_yaw", 1.0, "r_wrist").z > 400.0);
    // Hip yaw's larger range end is abduction: the leg goes outwards.
    assert!(moved("l_hip_yaw", -1.2, "l_ankle").x > 500.0);
    assert!(moved("r_hip_yaw", 1.2, "r_ankle").x < -500.0);
    // Spine pitch's larger end bends forwards; neck pitch + nods forwards.
    assert!(moved("spine_pitch", 0.5, "neck").z > 150.0);
    assert!(moved("neck_pitch", 0.3, "head").z > 20.0);
    // Collar roll + shrugs both shoulders up.
    assert!(moved("l_collar_roll", 0.1, "l_shoulder").y > 10.0);
    assert!(moved("r_collar_roll", 0.1, "r_shoulder").y > 10.0);
    // Ankle pitch + lifts the toes.
    assert!(moved("l_ankle_pitch", 0.5, "l_toe").y > 50.0);
    assert!(moved("r_ankle_pitch", 0.5, "r_toe").y > 50.0);
}

#[test]
fn root_position_and_orientation_place_the_pelvis() {
    let sk = t_pose_skeleton();
    let map = PoseMap::new(&sk).unwrap();
    // Facing the camera: avatar +Z towards the camera (-Z camera), +Y up (-Y camera).
    let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
    let pose = Pose::rest(Vector3::new(10.0, 200.0, 3000.0), q);
    let pelvis = joint_position(&map, &sk, &pose, "pelvis");
    assert!((pelvis - Point3::new(10.0, 200.0, 3000.0)).norm() < 1e-3);
    let neck = joint_position(&map, &sk, &pose, "neck");
    assert!(
        (neck - Point3::new(10.0, -300.0, 3000.0)).norm() < 1e-2,
        "{neck}"
    );
}

#[test]
fn pose_vector_round_trips_and_clamps() {
    let mut v = [0.0f32; 36];
    v[2] = 2500.0;
    v[6] = 2.0; // unnormalised quaternion (w)
    v[7 + angle("l_knee_pitch")] = -3.5;
    v[7 + angle("r_elbow_yaw")] = 1.0;
    let mut p = Pose::from_vector(&v).unwrap();
    assert_eq!(p.orientation, UnitQuaternion::identity());
    assert!(!p.within_limits());
    assert_eq!(p.clamp_to_limits(), 1);
    assert_eq!(p.angles[angle("l_knee_pitch")], -2.8);
    let back = p.to_vector();
    assert_eq!(back[7 + angle("r_elbow_yaw")], 1.0);
    assert_eq!(back[6], 1.0);
    assert!(Pose::from_vector(&[0.0; 36]).is_err(), "zero quaternion");
}

#[test]
fn pose_map_names_missing_joints() {
    let sk = Skeleton::new(vec![Joint {
        name: "pelvis".into(),
        parent: None,
        rest_local: Matrix4::identity(),
        limits: None,
    }])
    .unwrap();
    let e = PoseMap::new(&sk).unwrap_err().to_string();
    assert!(e.contains("l_knee") && e.contains("neck"), "{e}");
    assert_eq!(JOINT_NAMES.len(), 21);
}
