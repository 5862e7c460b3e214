//! Motions: BVH retargeting round trip, procedural motions, resampling.

use avatar::body::Skeleton;
use avatar::body::builtin::Preset;
use avatar::body::human::{Pose, PoseMap};
use avatar::body::motion::{self, PoseSequence, Procedural};
use avatar::io::bvh;
use nalgebra::Point3;

fn skeleton(p: Preset) -> Skeleton {
    avatar::body::human::skeleton_from_positions(&p.shape().joint_positions())
}

fn positions(sk: &Skeleton, pose: &Pose) -> Vec<Point3<f32>> {
    let map = PoseMap::new(sk).unwrap();
    let mut g = Vec::new();
    map.globals_into(sk, pose, &mut g);
    g.iter()
        .map(|m| Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]))
        .collect()
}

#[test]
fn bvh_written_from_poses_retargets_to_the_same_joint_positions_within_1mm() {
    let sk = skeleton(Preset::M1);
    // A mix of everything: walking, raising the arms, turning.
    let mut poses = Vec::new();
    for m in [
        Procedural::WalkInPlace,
        Procedural::ArmRaise,
        Procedural::TurnInPlace,
        Procedural::Squat,
    ] {
        poses.extend(m.generate(&sk, 40).unwrap().poses);
    }
    let seq = PoseSequence { fps: 30.0, poses };
    let text = bvh::to_string(&motion::to_bvh(&sk, &seq).unwrap());
    let back = bvh::parse(&text).unwrap();
    let (got, report) = motion::retarget(&back, &sk).unwrap();
    assert_eq!(got.poses.len(), seq.poses.len());
    assert!(
        (report.root_scale - 1.0).abs() < 1e-4,
        "{}",
        report.root_scale
    );
    let mut worst = 0.0f32;
    for (a, b) in seq.poses.iter().zip(&got.poses) {
        for (p, q) in positions(&sk, a).iter().zip(positions(&sk, b)) {
            worst = worst.max((p - q).norm());
        }
    }
    assert!(worst < 1.0, "worst joint position error {worst} mm");
    assert_eq!(report.clamped_angles, 0);
}

#[test]
fn retargeting_onto_another_body_keeps_the_feet_on_the_floor() {
    let m1 = skeleton(Preset::M1);
    let f1 = skeleton(Preset::F1);
    let seq = Procedural::WalkInPlace.generate(&m1, 60).unwrap();
    let text = bvh::to_string(&motion::to_bvh(&m1, &seq).unwrap());
    let (got, report) = motion::retarget(&bvh::parse(&text).unwrap(), &f1).unwrap();
    assert!(
        report.root_scale < 0.95,
        "F1 is shorter: {}",
        report.root_scale
    );
    let ankle = f1.find("l_ankle").unwrap();
    let rest_ankle = f1.rest_positions()[ankle].y;
    for pose in &got.poses {
        let p = positions(&f1, pose);
        let low = p[ankle].y.min(p[f1.find("r_ankle").unwrap()].y);
        assert!(
            (low - rest_ankle).abs() < 25.0,
            "lowest ankle {low} vs rest {rest_ankle}"
        );
    }
}

#[test]
fn procedural_motions_stay_within_limits_and_on_the_floor() {
    let sk = skeleton(Preset::F2);
    let ankle = sk.find("l_ankle").unwrap();
    let rest_ankle = sk.rest_positions()[ankle].y;
    for m in Procedural::ALL {
        let seq = m.generate(&sk, 90).unwrap();
        assert_eq!(seq.poses.len(), 90);
        for pose in &seq.poses {
            assert!(pose.within_limits(), "{}", m.name());
            let p = positions(&sk, pose);
            let low = p[ankle].y.min(p[sk.find("r_ankle").unwrap()].y);
            // Jumping lifts both feet a few cm; nothing sinks into the floor.
            assert!(
                low > rest_ankle - 30.0 && low < rest_ankle + 80.0,
                "{}: {low}",
                m.name()
            );
        }
    }
}

#[test]
fn resampling_25_to_30_fps_keeps_duration_and_endpoints() {
    let sk = skeleton(Preset::M2);
    let mut seq = Procedural::ArmRaise.generate(&sk, 51).unwrap();
    seq.fps = 25.0; // pretend it was recorded at 25 fps: 2 s
    let r = seq.resampled(30.0).unwrap();
    assert_eq!(r.poses.len(), 61);
    assert_eq!(r.poses[0], seq.poses[0]);
    // t = 1 s is frame 25 at 25 fps and frame 30 at 30 fps.
    for (a, b) in r.poses[30].angles.iter().zip(&seq.poses[25].angles) {
        assert!((a - b).abs() < 1e-5);
    }
    assert!(seq.resampled(0.0).is_err());
}

#[test]
fn cmu_fixtures_retarget_within_limits() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures/motions");
    if !dir.exists() {
        eprintln!("skipping: {} not present", dir.display());
        return;
    }
    let sk = skeleton(Preset::M1);
    for name in ["cmu_02_03.bvh", "cmu_05_01.bvh"] {
        let m = bvh::read(&dir.join(name)).unwrap();
        let (seq, report) = motion::retarget(&m, &sk).unwrap();
        assert_eq!(seq.poses.len(), m.frame_count());
        assert!(seq.poses.iter().all(|p| p.within_limits()));
        let ankle = sk.find("l_ankle").unwrap();
        let lowest = seq
            .poses
            .iter()
            .map(|p| {
                let q = positions(&sk, p);
                q[ankle].y.min(q[sk.find("r_ankle").unwrap()].y)
            })
            .fold(f32::INFINITY, f32::min);
        let rest = sk.rest_positions()[ankle].y;
        assert!(
            (lowest - rest).abs() < 60.0,
            "{name}: lowest ankle {lowest} vs rest {rest}"
        );
        eprintln!(
            "{name}: {} frames, {} angles clamped in {} frames: {:?}",
            seq.poses.len(),
            report.clamped_angles,
            report.clamped_frames,
            report.clamped_by_angle.iter().take(4).collect::<Vec<_>>()
        );
    }
}
