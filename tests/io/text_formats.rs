//! Text formats: BVH motions, OpenPose JSON, ground-truth joint CSV and the tracker's poses.csv.
//! Round trips and hostile input; every test writes its own data (the CMU fixtures are optional).

use avatar::body::pose::{ANGLE_NAMES, EVAL_JOINTS, POSE_LEN, ROOT_NAMES};
use avatar::io::bvh::{self, BvhJoint, Channel, Motion};
use avatar::io::ground_truth::{self, JointSet, JointTrack};
use avatar::io::openpose::{self, Detections, Keypoint, KeypointLayout, Person};
use avatar::io::tracker_csv::{self, PoseRow};
use nalgebra::{Matrix4, Point3, Rotation3, Vector3};
use std::path::Path;

fn err_text<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => format!("{e:#}"),
    }
}

fn assert_err_mentions<T: std::fmt::Debug>(r: anyhow::Result<T>, needles: &[&str]) {
    let e = err_text(r);
    for n in needles {
        assert!(e.contains(n), "error {e:?} should mention {n:?}");
    }
}

fn close(a: Point3<f32>, b: Point3<f32>, tol: f32) -> bool {
    (a - b).norm() <= tol
}

// ---------------------------------------------------------------------------------------------
// BVH

/// A root with 6 channels, a child 10 units up with `child_channels`, a grandchild 5 units up
/// with an End Site 2 units up. `rows` are the frame rows.
fn three_joint_bvh(root_rot: &str, rows: &[&str]) -> String {
    format!(
        "HIERARCHY\n\
         ROOT hip\n\
         {{\n\
         \tOFFSET 0 0 0\n\
         \tCHANNELS 6 Xposition Yposition Zposition {root_rot}\n\
         \tJOINT chest\n\
         \t{{\n\
         \t\tOFFSET 0 10 0\n\
         \t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\
         \t\tJOINT head\n\
         \t\t{{\n\
         \t\t\tOFFSET 0 5 0\n\
         \t\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\
         \t\t\tEnd Site\n\
         \t\t\t{{\n\
         \t\t\t\tOFFSET 0 2 0\n\
         \t\t\t}}\n\
         \t\t}}\n\
         \t}}\n\
         }}\n\
         MOTION\n\
         Frames: {}\n\
         Frame Time: 0.04\n\
         {}\n",
        rows.len(),
        rows.join("\n")
    )
}

const ZXY: &str = "Zrotation Xrotation Yrotation";

fn sample_motion() -> Motion {
    bvh::parse(&three_joint_bvh(
        ZXY,
        &[
            "0 0 0 0 0 0 0 0 0 0 0 0",
            "1 2 3 90 0 0 0 90 0 0 0 0",
            "0.5 -1.25 3.125 12.5 -33.25 7 1 2 3 -4 -5 -6",
        ],
    ))
    .unwrap()
}

#[test]
fn bvh_parses_hierarchy_and_motion() {
    let m = sample_motion();
    assert_eq!(m.joints.len(), 3);
    let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["hip", "chest", "head"]);
    assert_eq!(m.joints[0].parent, None);
    assert_eq!(m.joints[1].parent, Some(0));
    assert_eq!(m.joints[2].parent, Some(1));
    assert_eq!(m.joints[1].offset, Vector3::new(0.0, 10.0, 0.0));
    assert_eq!(m.joints[2].end_site, Some(Vector3::new(0.0, 2.0, 0.0)));
    assert_eq!(m.joints[0].end_site, None);
    assert_eq!(
        m.joints[0].channels,
        [
            Channel::Xposition,
            Channel::Yposition,
            Channel::Zposition,
            Channel::Zrotation,
            Channel::Xrotation,
            Channel::Yrotation
        ]
    );
    assert_eq!(m.channel_count(), 12);
    assert_eq!(m.frame_count(), 3);
    assert!((m.frame_time_s - 0.04).abs() < 1e-7);
    assert!((m.fps() - 25.0).abs() < 1e-3);
    assert_eq!(m.frames[2][4], -33.25);
    assert_eq!(m.joint_index("head"), Some(2));
    assert_eq!(m.joint_index("tail"), None);
}

#[test]
fn bvh_rest_height_includes_end_site() {
    let m = sample_motion();
    assert!((m.rest_height() - 17.0).abs() < 1e-5, "{}", m.rest_height());
}

#[test]
fn bvh_root_z_rotation_swings_child_to_minus_x() {
    let m = sample_motion();
    let rest = m.global_positions(0);
    assert!(close(rest[1], Point3::new(0.0, 10.0, 0.0), 1e-5));
    assert!(close(rest[2], Point3::new(0.0, 15.0, 0.0), 1e-5));

    // Frame 1: root at (1,2,3) turned 90 degrees about Z, chest turned 90 degrees about X.
    let p = m.global_positions(1);
    assert!(close(p[0], Point3::new(1.0, 2.0, 3.0), 1e-5), "{:?}", p[0]);
    assert!(close(p[1], Point3::new(-9.0, 2.0, 3.0), 1e-5), "{:?}", p[1]);
    // Head offset (0,5,0): Rx(90) takes it to (0,0,5), Rz(90) keeps it there.
    assert!(close(p[2], Point3::new(-9.0, 2.0, 8.0), 1e-5), "{:?}", p[2]);
}

#[test]
fn bvh_channel_order_defines_the_composition() {
    // Same angles (Z = 90, X = 90), two channel orders.
    let zxy = bvh::parse(&three_joint_bvh(ZXY, &["0 0 0 90 90 0 0 0 0 0 0 0"])).unwrap();
    let xyz = bvh::parse(&three_joint_bvh(
        "Xrotation Yrotation Zrotation",
        &["0 0 0 90 0 90 0 0 0 0 0 0"],
    ))
    .unwrap();
    // Rz*Rx*(0,10,0) = Rz*(0,0,10) = (0,0,10);  Rx*Rz*(0,10,0) = Rx*(-10,0,0) = (-10,0,0).
    let a = zxy.global_positions(0);
    let b = xyz.global_positions(0);
    assert!(close(a[1], Point3::new(0.0, 0.0, 10.0), 1e-5), "{:?}", a[1]);
    assert!(
        close(b[1], Point3::new(-10.0, 0.0, 0.0), 1e-5),
        "{:?}",
        b[1]
    );

    // Arbitrary angles: the local rotation is the product in file order.
    let (z, x, y) = (30.0f32, 45.0f32, -60.0f32);
    let m = bvh::parse(&three_joint_bvh(
        ZXY,
        &[&format!("4 5 6 {z} {x} {y} 0 0 0 0 0 0")],
    ))
    .unwrap();
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), z.to_radians());
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), x.to_radians());
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), y.to_radians());
    let mut expected: Matrix4<f32> = (rz * rx * ry).to_homogeneous();
    expected[(0, 3)] = 4.0;
    expected[(1, 3)] = 5.0;
    expected[(2, 3)] = 6.0;
    let local = m.local_transforms(0);
    assert!(
        (local[0] - expected).abs().max() < 1e-5,
        "{}\n{}",
        local[0],
        expected
    );
    let g = m.global_transforms(0);
    assert!((g[1] - local[0] * local[1]).abs().max() < 1e-5);
}

#[test]
fn bvh_position_channels_add_to_offset_on_any_joint() {
    let text = "HIERARCHY\nROOT a\n{\nOFFSET 1 1 1\nCHANNELS 3 Zposition Xposition Yposition\n\
                JOINT b\n{\nOFFSET 0 1 0\nCHANNELS 1 Yposition\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\n}\n\
                MOTION\nFrames: 1\nFrame Time: 0.1\n3 1 2 5\n";
    let m = bvh::parse(text).unwrap();
    let p = m.global_positions(0);
    assert!(close(p[0], Point3::new(2.0, 3.0, 4.0), 1e-6), "{:?}", p[0]);
    assert!(close(p[1], Point3::new(2.0, 9.0, 4.0), 1e-6), "{:?}", p[1]);
}

#[test]
fn bvh_frame_past_the_end_is_the_rest_pose() {
    let m = sample_motion();
    let p = m.global_positions(99);
    assert!(close(p[2], Point3::new(0.0, 15.0, 0.0), 1e-6));
}

#[test]
fn bvh_scaled_scales_lengths_not_angles() {
    let m = sample_motion();
    let s = m.scaled(10.0);
    assert_eq!(s.joints[1].offset, Vector3::new(0.0, 100.0, 0.0));
    assert_eq!(s.joints[2].end_site, Some(Vector3::new(0.0, 20.0, 0.0)));
    assert_eq!(&s.frames[1][..3], &[10.0, 20.0, 30.0]);
    assert_eq!(&s.frames[1][3..], &m.frames[1][3..]);
    assert!((s.rest_height() - 170.0).abs() < 1e-4);
    for f in 0..m.frame_count() {
        for (a, b) in m.global_positions(f).iter().zip(s.global_positions(f)) {
            assert!(close(a * 10.0, b, 1e-3), "{a:?} {b:?}");
        }
    }
}

#[test]
fn bvh_round_trip_in_memory_and_on_disk() {
    let m = sample_motion();
    let text = bvh::to_string(&m);
    assert!(text.starts_with("HIERARCHY\n"), "{text}");
    assert!(text.contains("Frames: 3\n"), "{text}");
    assert_eq!(bvh::parse(&text).unwrap(), m);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/motion.bvh");
    bvh::write(&path, &m).unwrap();
    assert_eq!(bvh::read(&path).unwrap(), m);
}

#[test]
fn bvh_writer_reorders_a_hand_built_breadth_first_skeleton() {
    // Joints parents-first but breadth first: a, b (child of a), c (child of a), d (child of b).
    // The file must list d before c, and the frame values must follow.
    let joint = |name: &str, parent: Option<usize>, y: f32| BvhJoint {
        name: name.into(),
        parent,
        offset: Vector3::new(0.0, y, 0.0),
        channels: vec![Channel::Xrotation],
        end_site: None,
    };
    let m = Motion {
        joints: vec![
            joint("a", None, 0.0),
            joint("b", Some(0), 1.0),
            joint("c", Some(0), 2.0),
            joint("d", Some(1), 3.0),
        ],
        frame_time_s: 0.5,
        frames: vec![vec![10.0, 20.0, 30.0, 40.0]],
    };
    let back = bvh::parse(&bvh::to_string(&m)).unwrap();
    let names: Vec<&str> = back.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["a", "b", "d", "c"]);
    assert_eq!(back.frames, vec![vec![10.0, 20.0, 40.0, 30.0]]);
    for (name, p) in ["a", "b", "c", "d"].iter().zip(m.global_positions(0)) {
        let i = back.joint_index(name).unwrap();
        assert!(close(back.global_positions(0)[i], p, 1e-5));
    }
}

#[test]
fn bvh_tolerates_tabs_crlf_and_odd_spacing() {
    let text = "HIERARCHY\r\nROOT\thip{\r\n  OFFSET\t0.0   0 0\r\n CHANNELS 3 zrotation XROTATION Yrotation\r\n\
                End Site {  OFFSET 0 1 0 }\r\n}\r\nMOTION\r\nFrames:\t2\r\nFrame   Time:\t0.0333333\r\n\
                1\t2   3\r\n\r\n4 5 6   \r\n";
    let m = bvh::parse(text).unwrap();
    assert_eq!(m.joints.len(), 1);
    assert_eq!(m.joints[0].name, "hip");
    assert_eq!(m.joints[0].end_site, Some(Vector3::new(0.0, 1.0, 0.0)));
    assert_eq!(m.frames, vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]);
    assert!((m.fps() - 30.0).abs() < 1e-3);
}

#[test]
fn bvh_zero_frames_is_valid() {
    let m = bvh::parse(&three_joint_bvh(ZXY, &[])).unwrap();
    assert_eq!(m.frame_count(), 0);
    assert_eq!(bvh::parse(&bvh::to_string(&m)).unwrap(), m);
}

#[test]
fn bvh_wrong_value_count_names_the_line() {
    let text = three_joint_bvh(ZXY, &["0 0 0 0 0 0 0 0 0 0 0 0", "0 0 0 0 0 0 0 0 0 0 0"]);
    // The second row is on line 25.
    assert_err_mentions(bvh::parse(&text), &["line 25", "11 values", "12 channels"]);
    let text = three_joint_bvh(ZXY, &["0 0 0 0 0 0 0 0 0 0 0 0 0"]);
    assert_err_mentions(bvh::parse(&text), &["line 24", "13 values"]);
}

#[test]
fn bvh_fewer_rows_than_frames_is_an_error_without_huge_allocation() {
    let text = three_joint_bvh(ZXY, &["0 0 0 0 0 0 0 0 0 0 0 0"])
        .replace("Frames: 1", "Frames: 18446744073709551615");
    assert_err_mentions(
        bvh::parse(&text),
        &["Frames: 18446744073709551615", "only 1"],
    );
    let text = three_joint_bvh(ZXY, &["0 0 0 0 0 0 0 0 0 0 0 0"]).replace("Frames: 1", "Frames: 2");
    assert_err_mentions(bvh::parse(&text), &["only 1 frame rows"]);
}

#[test]
fn bvh_more_rows_than_frames_is_an_error() {
    let text =
        three_joint_bvh(ZXY, &["0 0 0 0 0 0 0 0 0 0 0 0"; 2]).replace("Frames: 2", "Frames: 1");
    assert_err_mentions(bvh::parse(&text), &["line 25", "more frame rows"]);
}

#[test]
fn bvh_non_finite_values_are_rejected() {
    for bad in ["nan", "NaN", "inf", "-infinity", "1e39"] {
        let text = three_joint_bvh(ZXY, &[&format!("0 0 0 0 {bad} 0 0 0 0 0 0 0")]);
        assert_err_mentions(bvh::parse(&text), &["line 24", bad, "finite"]);
    }
    let text = three_joint_bvh(ZXY, &["0 0 0 0 zero 0 0 0 0 0 0 0"]);
    assert_err_mentions(bvh::parse(&text), &["line 24", "'zero' is not a number"]);
    let text = three_joint_bvh(ZXY, &[]).replace("OFFSET 0 10 0", "OFFSET 0 nan 0");
    assert_err_mentions(
        bvh::parse(&text),
        &["line 8", "OFFSET of joint 'chest'", "finite"],
    );
}

#[test]
fn bvh_unbalanced_braces_are_errors() {
    let full = three_joint_bvh(ZXY, &[]);
    // Drop the root's closing brace (the last "}" before MOTION).
    let missing = full.replacen("}\nMOTION", "MOTION", 1);
    assert_err_mentions(
        bvh::parse(&missing),
        &["ends early", "'}' closing joint 'hip'"],
    );
    let extra = full.replacen("}\nMOTION", "}\n}\nMOTION", 1);
    assert_err_mentions(bvh::parse(&extra), &["line 21", "unexpected '}'"]);
    let no_open = full.replacen("ROOT hip\n{", "ROOT hip\nOFFSET", 1);
    assert_err_mentions(bvh::parse(&no_open), &["line 3", "expected '{'"]);
}

#[test]
fn bvh_unknown_and_too_many_channels_are_errors() {
    let text = three_joint_bvh("Zrotation Wrotation Yrotation", &[]);
    assert_err_mentions(
        bvh::parse(&text),
        &["line 5", "unknown channel 'Wrotation'", "hip"],
    );
    let text = three_joint_bvh(ZXY, &[]).replace(
        "CHANNELS 6 Xposition Yposition Zposition",
        "CHANNELS 7 Xposition Yposition Zposition Xposition",
    );
    assert_err_mentions(bvh::parse(&text), &["line 5", "7 channels", "at most 6"]);
    let text = three_joint_bvh("Zrotation Xrotation Zrotation", &[]);
    assert_err_mentions(bvh::parse(&text), &["Zrotation repeated", "hip"]);
    let text = three_joint_bvh(ZXY, &[]).replace("CHANNELS 6", "CHANNELS six");
    assert_err_mentions(bvh::parse(&text), &["line 5", "'six' is not a count"]);
}

fn chain_bvh(depth: usize) -> String {
    let mut s = String::from("HIERARCHY\nROOT j0\n{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n");
    for i in 1..depth {
        s.push_str(&format!(
            "JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n"
        ));
    }
    s.push_str(&"}\n".repeat(depth));
    s.push_str(&format!(
        "MOTION\nFrames: 1\nFrame Time: 0.01\n{}\n",
        vec!["0"; depth].join(" ")
    ));
    s
}

#[test]
fn bvh_depth_limit_stops_deep_nesting() {
    let m = bvh::parse(&chain_bvh(200)).unwrap();
    assert_eq!(m.joints.len(), 200);
    assert!((m.global_positions(0)[199].y - 200.0).abs() < 1e-3);
    assert_err_mentions(
        bvh::parse(&chain_bvh(bvh::MAX_DEPTH + 1)),
        &["deeper than 256"],
    );
    // Far deeper than any stack could take if the parser recursed without a limit.
    assert_err_mentions(bvh::parse(&chain_bvh(100_000)), &["deeper than 256"]);
}

#[test]
fn bvh_structural_errors() {
    assert_err_mentions(bvh::parse(""), &["empty"]);
    assert_err_mentions(
        bvh::parse("ply\nformat ascii 1.0\n"),
        &["line 1", "expected HIERARCHY"],
    );
    assert_err_mentions(bvh::parse("HIERARCHY\nMOTION\n"), &["no ROOT"]);
    let full = three_joint_bvh(ZXY, &[]);
    let hierarchy_only = &full[..full.find("MOTION").unwrap()];
    assert_err_mentions(bvh::parse(hierarchy_only), &["no MOTION"]);
    let text = full.replace("Frame Time: 0.04", "Frame Time: fast");
    assert_err_mentions(bvh::parse(&text), &["line 23", "Frame Time"]);
    let text = full.replace("Frame Time: 0.04", "Frame Time: 0");
    assert_err_mentions(bvh::parse(&text), &["line 23", "positive"]);
    let text = full.replace("Frames: 0", "Frames: -3");
    assert_err_mentions(bvh::parse(&text), &["line 22", "whole number"]);
    let text = full.replace("Frames: 0\n", "");
    assert_err_mentions(bvh::parse(&text), &["line 22", "expected 'Frames:"]);
    let text = full.replace("\t\tOFFSET 0 10 0\n", "");
    assert_err_mentions(bvh::parse(&text), &["joint 'chest' has no OFFSET"]);
    let text = full.replace("OFFSET 0 2 0", "OFFSET 0 2");
    assert_err_mentions(bvh::parse(&text), &["End Site of joint 'head'"]);
    let text = full.replace("JOINT head", "JOINT");
    assert_err_mentions(bvh::parse(&text), &["line 10", "JOINT without a name"]);
    let text = full.replace("JOINT head", "BONE head");
    assert_err_mentions(bvh::parse(&text), &["line 10", "unexpected 'BONE'"]);
}

#[test]
fn bvh_read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.bvh");
    std::fs::write(&path, three_joint_bvh(ZXY, &["1 2 3"])).unwrap();
    assert_err_mentions(bvh::read(&path), &["broken.bvh", "line 24", "3 values"]);
    assert_err_mentions(bvh::read(&dir.path().join("absent.bvh")), &["absent.bvh"]);
}

#[test]
fn bvh_cmu_fixtures_if_present() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures/motions");
    if !dir.is_dir() {
        eprintln!("skipping: {} is absent", dir.display());
        return;
    }
    for (file, frames) in [("cmu_02_03.bvh", 174), ("cmu_05_01.bvh", 599)] {
        let m = bvh::read(&dir.join(file)).unwrap();
        assert_eq!(m.frame_count(), frames, "{file}");
        assert!((m.frame_time_s - 0.04).abs() < 1e-6, "{file}");
        assert_eq!(m.joints[0].name, "hip", "{file}");
        // These conversions use lower-case names (lshoulder, relbow, lhip, rknee), not the
        // DAZ spellings (lShldr, ...) the fixture README lists.
        for name in [
            "abdomen",
            "chest",
            "neck",
            "head",
            "lshoulder",
            "relbow",
            "lhip",
            "rknee",
            "lfoot",
        ] {
            assert!(m.joint_index(name).is_some(), "{file}: no {name}");
        }
        assert!(m.frames.iter().all(|r| r.len() == m.channel_count()));
        // CMU conversions are in inches or centimetres: a person is 60..200 of those.
        let h = m.rest_height();
        assert!((40.0..250.0).contains(&h), "{file}: rest height {h}");
        let back = bvh::parse(&bvh::to_string(&m)).unwrap();
        assert_eq!(back, m, "{file}");
        let last = m.frame_count() - 1;
        assert!(
            m.global_positions(last)
                .iter()
                .all(|p| p.coords.iter().all(|c| c.is_finite()))
        );
    }
}

// ---------------------------------------------------------------------------------------------
// OpenPose

fn person(count: usize, seed: f32) -> Person {
    Person {
        keypoints: (0..count)
            .map(|i| {
                let f = i as f32;
                if i % 7 == 3 {
                    Keypoint::default()
                } else {
                    Keypoint {
                        x_px: 100.0 + f * 3.3 + seed,
                        y_px: 200.5 - f * 1.7 + seed / 3.0,
                        confidence: (0.05 + f * 0.037).min(1.0),
                    }
                }
            })
            .collect(),
    }
}

#[test]
fn openpose_round_trip_both_layouts() {
    let dir = tempfile::tempdir().unwrap();
    for layout in [KeypointLayout::Body25, KeypointLayout::Coco18] {
        let d = Detections {
            layout,
            people: vec![person(layout.count(), 0.0), person(layout.count(), 17.25)],
        };
        let text = openpose::to_string(&d);
        assert!(
            text.starts_with(
                "{\"version\":1.3,\"people\":[{\"person_id\":[-1],\"pose_keypoints_2d\":["
            ),
            "{text}"
        );
        assert_eq!(openpose::parse(&text).unwrap(), d);
        let path = dir.path().join(format!("{}.json", layout.label()));
        openpose::write(&path, &d).unwrap();
        assert_eq!(openpose::read(&path).unwrap(), d);
    }
}

#[test]
fn openpose_layout_names_and_get() {
    assert_eq!(KeypointLayout::Body25.names().len(), 25);
    assert_eq!(KeypointLayout::Coco18.names().len(), 18);
    assert_eq!(KeypointLayout::Body25.names()[8], "mid_hip");
    assert_eq!(KeypointLayout::Body25.names()[24], "r_heel");
    assert_eq!(KeypointLayout::Coco18.names()[8], "r_hip");
    assert_eq!(KeypointLayout::Coco18.names()[17], "l_ear");
    let mut values = vec![0.0f32; 54];
    // COCO-18 r_shoulder (2) at (10, 20) with confidence 0.9; neck (1) undetected.
    values[6..9].copy_from_slice(&[10.0, 20.0, 0.9]);
    let text = format!(
        "{{\"version\":1.3,\"people\":[{{\"person_id\":[-1],\"pose_keypoints_2d\":{values:?},\
         \"face_keypoints_2d\":[],\"hand_left_keypoints_2d\":[1,2,3]}}],\"extra\":{{\"a\":1}}}}"
    );
    let d = openpose::parse(&text).unwrap();
    assert_eq!(d.layout, KeypointLayout::Coco18);
    let p = &d.people[0];
    assert_eq!(
        p.get("r_shoulder"),
        Some(Keypoint {
            x_px: 10.0,
            y_px: 20.0,
            confidence: 0.9
        })
    );
    assert_eq!(p.get("neck"), None);
    assert_eq!(p.get("mid_hip"), None, "not in COCO-18");
    assert_eq!(p.get("elbow"), None);
}

#[test]
fn openpose_empty_people_defaults_to_body25() {
    let d = openpose::parse("{\"version\":1.3,\"people\":[]}").unwrap();
    assert_eq!(d.layout, KeypointLayout::Body25);
    assert!(d.people.is_empty());
    assert_eq!(openpose::parse(&openpose::to_string(&d)).unwrap(), d);
}

#[test]
fn openpose_confidence_is_clamped() {
    let mut values = vec![0.0f64; 75];
    values[2] = 1.2;
    values[5] = -0.1;
    let text = format!("{{\"people\":[{{\"pose_keypoints_2d\":{values:?}}}]}}");
    let d = openpose::parse(&text).unwrap();
    assert_eq!(d.people[0].keypoints[0].confidence, 1.0);
    assert_eq!(d.people[0].keypoints[1].confidence, 0.0);
}

fn people_json(counts: &[usize]) -> String {
    let people: Vec<String> = counts
        .iter()
        .map(|&n| format!("{{\"pose_keypoints_2d\":{:?}}}", vec![0.5f32; n]))
        .collect();
    format!("{{\"version\":1.3,\"people\":[{}]}}", people.join(","))
}

#[test]
fn openpose_wrong_keypoint_count_names_the_count() {
    assert_err_mentions(
        openpose::parse(&people_json(&[60])),
        &["person 0", "60", "75", "54"],
    );
    assert_err_mentions(
        openpose::parse(&people_json(&[75, 74])),
        &["person 1", "74"],
    );
    assert_err_mentions(
        openpose::parse(&people_json(&[0])),
        &["person 0", "0 pose_keypoints_2d"],
    );
}

#[test]
fn openpose_mixed_layouts_are_an_error() {
    assert_err_mentions(
        openpose::parse(&people_json(&[75, 54])),
        &["person 1", "18 keypoints", "share a layout"],
    );
}

#[test]
fn openpose_wrong_shape_is_an_error() {
    let cases: [(&str, &[&str]); 7] = [
        ("not json", &["not OpenPose JSON"]),
        ("{\"version\":1.3}", &["not OpenPose JSON", "people"]),
        ("{\"people\":{}}", &["not OpenPose JSON", "sequence"]),
        (
            "{\"people\":[{\"pose_keypoints_2d\":[\"a\"]}]}",
            &["not OpenPose JSON", "string"],
        ),
        (
            "{\"people\":[{\"pose_keypoints_2d\":[NaN]}]}",
            &["not OpenPose JSON"],
        ),
        (
            "{\"people\":[{\"pose_keypoints_2d\":[1e400]}]}",
            &["not OpenPose JSON"],
        ),
        ("[1,2,3]", &["not OpenPose JSON"]),
    ];
    for (text, needles) in cases {
        assert_err_mentions(openpose::parse(text), needles);
    }
    // Deep nesting trips serde_json's recursion limit, not the stack.
    let deep = format!(
        "{{\"people\":[{}{}]}}",
        "[".repeat(100_000),
        "]".repeat(100_000)
    );
    assert_err_mentions(openpose::parse(&deep), &["not OpenPose JSON"]);
}

#[test]
fn openpose_beyond_f32_is_an_error() {
    let mut values = vec!["0".to_string(); 75];
    values[4] = "1e39".into();
    let text = format!(
        "{{\"people\":[{{\"pose_keypoints_2d\":[{}]}}]}}",
        values.join(",")
    );
    assert_err_mentions(
        openpose::parse(&text),
        &["person 0", "keypoint 1 (neck)", "y", "finite"],
    );
}

#[test]
fn openpose_read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("000042.json");
    std::fs::write(&path, people_json(&[51])).unwrap();
    assert_err_mentions(openpose::read(&path), &["000042.json", "51"]);
    assert_err_mentions(
        openpose::read(&dir.path().join("none.json")),
        &["none.json"],
    );
}

// ---------------------------------------------------------------------------------------------
// Ground truth CSV

fn joint_set(seed: f32, missing: &[usize]) -> JointSet {
    let mut s: JointSet = [None; 13];
    for (j, slot) in s.iter_mut().enumerate() {
        if !missing.contains(&j) {
            let f = j as f32;
            *slot = Some(Point3::new(
                seed + f * 10.1,
                -400.0 + f * 33.3,
                2500.0 + seed * 0.7 + f / 3.0,
            ));
        }
    }
    s
}

fn sample_track() -> JointTrack {
    JointTrack {
        frames: vec![
            (0, joint_set(12.5, &[])),
            (1, joint_set(-3.25, &[3, 12])),
            (7, joint_set(0.1, &[])),
        ],
    }
}

#[test]
fn ground_truth_header_is_the_documented_one() {
    let names = ground_truth::column_names();
    assert_eq!(names.len(), 40);
    assert_eq!(names[0], "frame");
    assert_eq!(&names[1..4], ["neck_x", "neck_y", "neck_z"]);
    assert_eq!(names[39], "l_ankle_z");
    assert_eq!(names[4], format!("{}_x", EVAL_JOINTS[1]));
    let text = ground_truth::to_string(&sample_track());
    assert!(
        text.starts_with("frame;neck_x;neck_y;neck_z;r_shoulder_x;"),
        "{text}"
    );
}

#[test]
fn ground_truth_round_trip() {
    let t = sample_track();
    let text = ground_truth::to_string(&t);
    assert_eq!(ground_truth::parse(&text).unwrap(), t);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("groundTruth.csv");
    ground_truth::write(&path, &t).unwrap();
    let back = ground_truth::read(&path).unwrap();
    assert_eq!(back, t);
    assert_eq!(back.get(7), Some(&t.frames[2].1));
    assert_eq!(back.get(1).unwrap()[3], None);
    assert_eq!(back.get(2), None);
}

/// The documented header with columns shuffled, an extra column in the middle and two at the
/// end, rows given out of order, one joint as `nan` and one as empty fields.
#[test]
fn ground_truth_reads_columns_by_name_and_sorts_rows() {
    let mut names = ground_truth::column_names();
    names.reverse();
    names.insert(5, "confidence".into());
    names.push("note".into());
    names.push("extra".into());
    let mut text = names.join(";") + "\r\n";
    let values = |frame: u64, neck: &str| -> String {
        names
            .iter()
            .map(|n| match n.as_str() {
                "frame" => frame.to_string(),
                "neck_x" | "neck_y" | "neck_z" => neck.to_string(),
                "l_ankle_x" => "".into(),
                "confidence" => "0,9".into(),
                "note" => "hello world".into(),
                "extra" => "".into(),
                other => {
                    let j = EVAL_JOINTS
                        .iter()
                        .position(|e| other.starts_with(e))
                        .unwrap();
                    let axis = match other.chars().last().unwrap() {
                        'x' => 0.5,
                        'y' => 1.5,
                        _ => 2.5,
                    };
                    format!("{}", j as f32 * 100.0 + axis + frame as f32)
                }
            })
            .collect::<Vec<_>>()
            .join(";")
    };
    text += &(values(5, "nan") + "\r\n");
    text += "\r\n";
    text += &(values(2, "1.25") + "\r\n");
    let t = ground_truth::parse(&text).unwrap();
    let frames: Vec<u64> = t.frames.iter().map(|(f, _)| *f).collect();
    assert_eq!(frames, [2, 5]);
    let two = t.get(2).unwrap();
    assert_eq!(two[0], Some(Point3::new(1.25, 1.25, 1.25)));
    assert_eq!(two[1], Some(Point3::new(102.5, 103.5, 104.5)));
    assert_eq!(two[12], None, "l_ankle_x empty");
    assert_eq!(t.get(5).unwrap()[0], None, "neck nan");
}

#[test]
fn ground_truth_missing_columns_are_named() {
    let names: Vec<String> = ground_truth::column_names()
        .into_iter()
        .filter(|n| n != "r_knee_y" && n != "l_ankle_z")
        .collect();
    let text = names.join(";") + "\n";
    assert_err_mentions(
        ground_truth::parse(&text),
        &["line 1", "r_knee_y", "l_ankle_z"],
    );
    assert_err_mentions(ground_truth::parse("\n\n"), &["empty", "header"]);
    let dup = ground_truth::column_names().join(";") + ";neck_x\n";
    assert_err_mentions(ground_truth::parse(&dup), &["neck_x", "twice"]);
}

#[test]
fn ground_truth_row_errors_name_line_and_column() {
    let good = ground_truth::to_string(&sample_track());
    let mut lines: Vec<String> = good.lines().map(String::from).collect();

    let mut short = lines.clone();
    short[2] = short[2].split(';').take(20).collect::<Vec<_>>().join(";");
    assert_err_mentions(
        ground_truth::parse(&short.join("\n")),
        &["line 3", "20 fields", "40"],
    );

    let mut bad = lines.clone();
    let mut f: Vec<&str> = bad[2].split(';').collect();
    f[5] = "12,5";
    bad[2] = f.join(";");
    assert_err_mentions(
        ground_truth::parse(&bad.join("\n")),
        &["line 3", "r_shoulder_y", "'12,5'"],
    );

    let mut inf = lines.clone();
    let mut f: Vec<&str> = inf[1].split(';').collect();
    f[39] = "inf";
    inf[1] = f.join(";");
    assert_err_mentions(
        ground_truth::parse(&inf.join("\n")),
        &["line 2", "l_ankle_z", "finite"],
    );

    let mut frame = lines.clone();
    frame[1] = frame[1].replacen('0', "-1", 1);
    assert_err_mentions(
        ground_truth::parse(&frame.join("\n")),
        &["line 2", "frame", "'-1'"],
    );

    lines.push(lines[1].clone());
    assert_err_mentions(
        ground_truth::parse(&lines.join("\n")),
        &["line 5", "frame 0", "twice", "line 2"],
    );
}

#[test]
fn ground_truth_from_frames_sorts_and_rejects_duplicates() {
    let t =
        JointTrack::from_frames(vec![(9, joint_set(1.0, &[])), (3, joint_set(2.0, &[]))]).unwrap();
    assert_eq!(t.frames[0].0, 3);
    assert!(t.get(9).is_some());
    assert_err_mentions(
        JointTrack::from_frames(vec![(4, joint_set(1.0, &[])), (4, joint_set(2.0, &[]))]),
        &["frame 4", "twice"],
    );
}

#[test]
fn ground_truth_read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("groundTruth.csv");
    std::fs::write(&path, "frame;neck_x\n").unwrap();
    assert_err_mentions(ground_truth::read(&path), &["groundTruth.csv", "neck_y"]);
}

fn sample_named() -> Vec<(String, Point3<f32>)> {
    EVAL_JOINTS
        .iter()
        .enumerate()
        .map(|(i, n)| {
            (
                n.to_string(),
                Point3::new(i as f32 * 1.1, -0.3 - i as f32, 2000.0 / 3.0),
            )
        })
        .collect()
}

#[test]
fn named_joints_round_trip() {
    let j = sample_named();
    let text = ground_truth::named_joints_to_string(&j);
    assert!(text.starts_with("joint;x;y;z\nneck;0;"), "{text}");
    assert_eq!(ground_truth::parse_named_joints(&text).unwrap(), j);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("person.joints.csv");
    ground_truth::write_named_joints(&path, &j).unwrap();
    assert_eq!(ground_truth::read_named_joints(&path).unwrap(), j);
}

#[test]
fn named_joints_header_optional_and_by_name() {
    let without = "neck;1;2;3\r\nhead;4;5;6\r\n";
    let j = ground_truth::parse_named_joints(without).unwrap();
    assert_eq!(
        j,
        vec![
            ("neck".into(), Point3::new(1.0, 2.0, 3.0)),
            ("head".into(), Point3::new(4.0, 5.0, 6.0))
        ]
    );
    let reordered = "Joint;z;x;y;comment\nneck;3;1;2;ok\n";
    assert_eq!(
        ground_truth::parse_named_joints(reordered).unwrap(),
        vec![("neck".into(), Point3::new(1.0, 2.0, 3.0))]
    );
    assert!(ground_truth::parse_named_joints("").unwrap().is_empty());
}

#[test]
fn named_joints_hostile() {
    assert_err_mentions(
        ground_truth::parse_named_joints("joint;x;y\nneck;1;2\n"),
        &["line 1", "z"],
    );
    assert_err_mentions(
        ground_truth::parse_named_joints("joint;x;y;z\nneck;1;2\n"),
        &["line 2", "3 fields"],
    );
    assert_err_mentions(
        ground_truth::parse_named_joints("joint;x;y;z\nneck;1;two;3\n"),
        &["line 2", "column y", "'two'"],
    );
    assert_err_mentions(
        ground_truth::parse_named_joints("neck;1;2;nan\n"),
        &["line 1", "column z", "finite"],
    );
    assert_err_mentions(
        ground_truth::parse_named_joints("neck;1;2;3\n;1;2;3\n"),
        &["line 2", "empty joint name"],
    );
    assert_err_mentions(
        ground_truth::parse_named_joints("neck;1;2;3\nhead;1;2;3\nneck;4;5;6\n"),
        &["line 3", "'neck' appears twice", "line 1"],
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("groundTruthJoints.csv");
    std::fs::write(&path, "neck;1;2\n").unwrap();
    assert_err_mentions(
        ground_truth::read_named_joints(&path),
        &["groundTruthJoints.csv", "line 1"],
    );
}

// ---------------------------------------------------------------------------------------------
// Tracker poses.csv and joints.csv

fn sample_poses() -> Vec<PoseRow> {
    (0..4u64)
        .map(|f| {
            let mut values = [0.0f32; POSE_LEN];
            for (i, v) in values.iter_mut().enumerate() {
                *v = (i as f32 + 1.0) / 3.0
                    * if (i + f as usize).is_multiple_of(2) {
                        1.0
                    } else {
                        -1.0
                    }
                    + f as f32 * 1e-7;
            }
            values[3..7].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
            values[0] = 123.456 + f as f32;
            values[2] = 2512.3;
            PoseRow {
                frame: f * 2 + 10,
                values,
            }
        })
        .collect()
}

#[test]
fn poses_header_and_round_trip() {
    let rows = sample_poses();
    let text = tracker_csv::poses_to_string(&rows);
    let header = text.lines().next().unwrap();
    let expected: Vec<&str> = std::iter::once("frame")
        .chain(ROOT_NAMES)
        .chain(ANGLE_NAMES)
        .collect();
    assert_eq!(header, expected.join(";"));
    assert!(header.starts_with("frame;x;y;z;qx;qy;qz;qw;neck_roll;"));
    // Shortest round-trip floats: bit-exact.
    assert_eq!(tracker_csv::parse_poses(&text).unwrap(), rows);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out/poses.csv");
    tracker_csv::write_poses(&path, &rows).unwrap();
    assert_eq!(tracker_csv::read_poses(&path).unwrap(), rows);
    assert!(
        tracker_csv::parse_poses(&tracker_csv::poses_to_string(&[]))
            .unwrap()
            .is_empty()
    );
}

#[test]
fn poses_columns_by_name_extra_ignored() {
    let rows = sample_poses();
    let text = tracker_csv::poses_to_string(&rows[..1]);
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(';').collect();
    let row: Vec<&str> = lines.next().unwrap().split(';').collect();
    // Swap x and qw, append an extra column.
    let swap = |v: &[&str]| -> String {
        let mut v = v.to_vec();
        v.swap(1, 7);
        v.join(";")
    };
    let text = format!("{};error_mm\n{};3.5\n", swap(&header), swap(&row));
    assert_eq!(tracker_csv::parse_poses(&text).unwrap(), &rows[..1]);
}

#[test]
fn poses_hostile() {
    let text = tracker_csv::poses_to_string(&sample_poses());
    let mut lines: Vec<String> = text.lines().map(String::from).collect();

    let no_qw = lines[0].replace(";qw;", ";w;");
    assert_err_mentions(tracker_csv::parse_poses(&no_qw), &["line 1", "qw"]);

    let mut short = lines.clone();
    short[1] = short[1].split(';').take(30).collect::<Vec<_>>().join(";");
    assert_err_mentions(
        tracker_csv::parse_poses(&short.join("\n")),
        &["line 2", "30 fields", "37"],
    );

    let mut nan = lines.clone();
    let mut f: Vec<&str> = nan[3].split(';').collect();
    f[9] = "NaN";
    nan[3] = f.join(";");
    assert_err_mentions(
        tracker_csv::parse_poses(&nan.join("\n")),
        &["line 4", "neck_pitch", "finite"],
    );

    let mut word = lines.clone();
    let mut f: Vec<&str> = word[2].split(';').collect();
    f[36] = "x";
    word[2] = f.join(";");
    assert_err_mentions(
        tracker_csv::parse_poses(&word.join("\n")),
        &["line 3", "r_ankle_yaw", "'x'"],
    );

    let mut frame = lines.clone();
    frame[1] = format!("ten{}", &frame[1][2..]);
    assert_err_mentions(
        tracker_csv::parse_poses(&frame.join("\n")),
        &["line 2", "frame", "'ten'"],
    );

    lines.push(lines[2].clone());
    assert_err_mentions(
        tracker_csv::parse_poses(&lines.join("\n")),
        &["line 6", "frame 12", "twice"],
    );

    assert_err_mentions(tracker_csv::parse_poses(""), &["empty"]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("poses.csv");
    std::fs::write(&path, "frame;x\n").unwrap();
    assert_err_mentions(tracker_csv::read_poses(&path), &["poses.csv", "qw"]);
}

#[test]
fn tracker_joints_csv_is_the_ground_truth_layout() {
    let t = sample_track();
    let dir = tempfile::tempdir().unwrap();
    let joints = dir.path().join("joints.csv");
    let truth = dir.path().join("groundTruth.csv");
    ground_truth::write(&joints, &t).unwrap();
    ground_truth::write(&truth, &t).unwrap();
    assert_eq!(
        std::fs::read(&joints).unwrap(),
        std::fs::read(&truth).unwrap()
    );
    assert_eq!(ground_truth::read(&joints).unwrap(), t);
}
