//! `avatar export RUN -o OUT.bvh`: forward kinematics of the written file (read back by our
//! own BVH reader) reproduces the run's `joints.csv` after the documented world transform,
//! joints named as CMU/MotionBuilder name them; a frame without a pose holds the one before.

mod common;

use avatar::export::bvh::{cmu_name, world_from_camera};
use avatar::io::ground_truth;
use std::path::Path;

/// `synth seq` of a built-in person into `seq`, tracked with its own body at a small budget
/// into `run`.
fn tracked_run(seq: &Path, run: &Path, person: &str, motion: &str, frames: usize) {
    let (seq, run) = (seq.to_str().unwrap(), run.to_str().unwrap());
    let frames = frames.to_string();
    let model = format!("builtin:{person}");
    common::ok(&[
        "synth", "seq", "--person", person, "--motion", motion, "--frames", &frames, "-o", seq,
    ]);
    common::ok(&[
        "track",
        seq,
        "--model",
        &model,
        "-o",
        run,
        "--particles",
        "16",
        "--generations",
        "8",
        "--device",
        "cpu",
    ]);
}

#[test]
fn the_bvh_of_a_run_reproduces_its_joints() {
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run, out) = (
        tmp.path().join("seq"),
        tmp.path().join("run"),
        tmp.path().join("m1.bvh"),
    );
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    tracked_run(&seq, &run, "M1", "walk", 20);
    let said = common::ok(&[
        "export",
        &s(&run),
        "--model",
        "builtin:M1",
        "-o",
        &s(&out),
        "--fps",
        "30",
    ]);
    assert!(said.contains("20 frames at 30.00 fps"), "{said}");
    let m = avatar::io::bvh::read(&out).unwrap();
    assert_eq!(m.frame_count(), 20);
    assert!((m.fps() - 30.0).abs() < 1e-3);
    for name in [
        "Hips",
        "Spine",
        "Neck",
        "Head",
        "LeftArm",
        "RightForeArm",
        "LeftUpLeg",
        "RightFoot",
    ] {
        assert!(m.joint_index(name).is_some(), "{name} missing");
    }
    let joints = ground_truth::read(&run.join("joints.csv")).unwrap();
    let w = world_from_camera();
    let (mut sum, mut n, mut worst) = (0.0f32, 0usize, 0.0f32);
    for (k, (frame, set)) in joints.frames.iter().enumerate() {
        assert_eq!(*frame as usize, k);
        let fk = m.global_positions(k);
        for (i, tracker) in avatar::body::pose::EVAL_JOINTS.iter().enumerate() {
            let want = w.transform_point(&set[i].unwrap());
            let got = fk[m.joint_index(cmu_name(tracker)).unwrap()];
            let d = (got - want).norm();
            sum += d;
            n += 1;
            worst = worst.max(d);
        }
    }
    let mean = sum / n as f32;
    println!("BVH against joints.csv: mean {mean:.4} mm, worst {worst:.4} mm");
    assert!(
        mean < 1.0 && worst < 3.0,
        "mean {mean} mm, worst {worst} mm"
    );

    // A frame without a pose (dropped, untracked) holds the one before: the animation stays
    // one frame per frame.
    let poses = std::fs::read_to_string(run.join("poses.csv")).unwrap();
    let cut: Vec<&str> = poses
        .lines()
        .enumerate()
        .filter(|(i, _)| *i != 6)
        .map(|(_, l)| l)
        .collect();
    std::fs::write(run.join("poses.csv"), cut.join("\n") + "\n").unwrap();
    let said = common::ok(&["export", &s(&run), "--model", "builtin:M1", "-o", &s(&out)]);
    assert!(
        said.contains("20 frames") && said.contains("1 frames without a pose"),
        "{said}"
    );
    let m2 = avatar::io::bvh::read(&out).unwrap();
    assert_eq!(m2.frames[5], m2.frames[4]);
    // Not a run, or not a format it writes: one clear error.
    common::fails(
        &["export", &s(&seq), "--model", "builtin:M1", "-o", &s(&out)],
        "poses.csv",
    );
    common::fails(
        &[
            "export",
            &s(&run),
            "--model",
            "builtin:M1",
            "-o",
            &s(&tmp.path().join("m.fbx")),
        ],
        ".bvh",
    );
}

/// Blender (Debian's, headless) imports the BVH as one armature of the 21 CMU-named bones with
/// one action over every frame, and the glTF as one skinned mesh on one armature with its
/// animation. Skips where Blender is not installed, except on CI.
#[test]
fn blender_imports_the_bvh_and_the_gltf_with_their_animation() {
    let blender = std::process::Command::new("blender")
        .arg("--version")
        .output();
    if blender.is_err() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI installs Debian's blender (.ci/run)"
        );
        println!("skipping: no blender");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run, out) = (
        tmp.path().join("seq"),
        tmp.path().join("run"),
        tmp.path().join("f1.bvh"),
    );
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    tracked_run(&seq, &run, "F1", "squat", 12);
    common::ok(&["export", &s(&run), "--model", "builtin:F1", "-o", &s(&out)]);
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/blender/check_bvh.py");
    let o = std::process::Command::new("blender")
        .args(["-b", "--factory-startup", "--python"])
        .arg(&script)
        .arg("--")
        .arg(&out)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    let line = text
        .lines()
        .find(|l| l.starts_with("armatures="))
        .unwrap_or_else(|| panic!("Blender did not import it: {text}"));
    assert!(
        line.starts_with("armatures=1 bones=21 actions=1 frames=1..12 fps=30 "),
        "{line}"
    );
    for name in [
        "Hips",
        "Neck",
        "LeftArm",
        "RightForeArm",
        "LeftHand",
        "RightUpLeg",
        "LeftLeg",
        "RightFoot",
    ] {
        assert!(line.contains(name), "{name}: {line}");
    }
    // The glTF: 12 frames at 30 fps span 0.367 s, which Blender's default 24 fps scene
    // shows as frames 0..8 (8.8 rounded down).
    let glb = tmp.path().join("f1.glb");
    common::ok(&["export", &s(&run), "--model", "builtin:F1", "-o", &s(&glb)]);
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/blender/check_gltf.py");
    let o = std::process::Command::new("blender")
        .args(["-b", "--factory-startup", "--python"])
        .arg(&script)
        .arg("--")
        .arg(&glb)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    let line = text
        .lines()
        .find(|l| l.starts_with("meshes="))
        .unwrap_or_else(|| panic!("Blender did not import it: {text}"));
    assert_eq!(
        line, "meshes=1 skinned=1 armatures=1 actions=1 frames=0..8",
        "{text}"
    );
}

/// The glTF export passes the Khronos validator, and its animation, read back with the gltf
/// crate and composed down the node tree at each keyframe, puts the 13 evaluation joints where
/// `joints.csv` has them (after the same world transform as the BVH).
#[test]
fn the_gltf_animation_reproduces_the_runs_joints_and_validates() {
    use nalgebra::{Matrix4, Quaternion, Translation3, UnitQuaternion};
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run, out) = (
        tmp.path().join("seq"),
        tmp.path().join("run"),
        tmp.path().join("m1.glb"),
    );
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    tracked_run(&seq, &run, "M1", "squat", 10);
    let said = common::ok(&["export", &s(&run), "--model", "builtin:M1", "-o", &s(&out)]);
    assert!(said.contains("10 frames"), "{said}");
    if let Some(report) = common::gltf::validate(&out) {
        assert_eq!(report["issues"]["numErrors"], 0, "{report}");
    }
    let bytes = std::fs::read(&out).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let doc = &g.document;
    let anim = doc.animations().next().expect("one animation");
    let nodes: Vec<gltf::Node> = doc.nodes().collect();
    let mut parent = vec![None; nodes.len()];
    for n in &nodes {
        for c in n.children() {
            parent[c.index()] = Some(n.index());
        }
    }
    // Keyframe values per node: translation and rotation tracks.
    let frames = 10;
    let mut t = vec![vec![[0.0f32; 3]; frames]; nodes.len()];
    let mut r = vec![vec![[0.0f32, 0.0, 0.0, 1.0]; frames]; nodes.len()];
    for ch in anim.channels() {
        let reader = ch.reader(|_| Some(blob));
        assert_eq!(reader.read_inputs().unwrap().count(), frames);
        let node = ch.target().node().index();
        match reader.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Translations(it) => t[node] = it.collect(),
            gltf::animation::util::ReadOutputs::Rotations(it) => r[node] = it.into_f32().collect(),
            _ => panic!("only translation and rotation channels"),
        }
    }
    let joints = ground_truth::read(&run.join("joints.csv")).unwrap();
    let w = world_from_camera();
    let (mut sum, mut n, mut worst) = (0.0f32, 0usize, 0.0f32);
    for (k, (_, set)) in joints.frames.iter().enumerate() {
        let local = |i: usize| -> Matrix4<f32> {
            let q = r[i][k];
            Translation3::new(t[i][k][0], t[i][k][1], t[i][k][2]).to_homogeneous()
                * UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]))
                    .to_homogeneous()
        };
        let global = |mut i: usize| {
            let mut m = local(i);
            while let Some(p) = parent[i] {
                m = local(p) * m;
                i = p;
            }
            m
        };
        for (ji, name) in avatar::body::pose::EVAL_JOINTS.iter().enumerate() {
            let node = nodes.iter().position(|nd| nd.name() == Some(name)).unwrap();
            let m = global(node);
            let got = nalgebra::Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]) * 1000.0;
            let want = w.transform_point(&set[ji].unwrap());
            let d = (got - want).norm();
            sum += d;
            n += 1;
            worst = worst.max(d);
        }
    }
    let mean = sum / n as f32;
    println!("glTF animation against joints.csv: mean {mean:.4} mm, worst {worst:.4} mm");
    assert!(
        mean < 1.0 && worst < 3.0,
        "mean {mean} mm, worst {worst} mm"
    );
}

/// The joint-angle CSV: named columns with units, each angle the run's own in degrees, gaps
/// held like the BVH's.
#[test]
fn the_angles_csv_names_its_columns_and_holds_the_runs_angles() {
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run, out) = (
        tmp.path().join("seq"),
        tmp.path().join("run"),
        tmp.path().join("angles.csv"),
    );
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    tracked_run(&seq, &run, "M1", "walk", 8);
    common::ok(&["export", &s(&run), "--model", "builtin:M1", "-o", &s(&out)]);
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(';').collect();
    assert_eq!(&header[..3], ["frame", "time_s", "root_x_mm"]);
    assert!(header.contains(&"l_elbow_yaw_deg") && header.contains(&"r_knee_pitch_deg"));
    let rows = avatar::io::tracker_csv::read_poses(&run.join("poses.csv")).unwrap();
    let names = avatar::io::tracker_csv::pose_column_names();
    let got: Vec<Vec<f64>> = lines
        .map(|l| l.split(';').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(got.len(), 8);
    for (row, want) in got.iter().zip(&rows) {
        assert_eq!(row[0] as u64, want.frame);
        for angle in ["l_elbow_yaw", "r_knee_pitch", "spine_yaw"] {
            let c = header
                .iter()
                .position(|h| *h == format!("{angle}_deg"))
                .unwrap();
            let p = names.iter().position(|n| n == angle).unwrap() - 1;
            let deg = (want.values[p] as f64).to_degrees();
            assert!((row[c] - deg).abs() < 1e-3, "{angle}: {} vs {deg}", row[c]);
        }
    }
}

/// What [`nao_check`] found.
struct NaoCheck {
    checked: usize,
    skipped: usize,
    /// Degrees beyond what NAO can reach, worst over the limbs checked.
    worst: f64,
    worst_off_plane: f64,
    held_limbs: usize,
}

/// Exports `run` (tracked or posed on M1) with the NAO map into `out` and points NAO's limbs by
/// its own forward kinematics (written here from its URDF's axes, not from the map): upper arms
/// and forearms against the chest, thighs and shins against the pelvis, against the person's.
fn nao_check(run: &Path, out: &Path) -> NaoCheck {
    use avatar::body::human::{Pose, PoseMap};
    use nalgebra::{Matrix3, Rotation3, Vector3};
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let said = common::ok(&[
        "export",
        &s(run),
        "--model",
        "builtin:M1",
        "-o",
        &s(out),
        "--map",
        "builtin:nao",
    ]);
    assert!(said.contains("NAO H25 V5: 24 joints in rad"), "{said}");
    let text = std::fs::read_to_string(out).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(';').collect();
    assert_eq!(
        &header[..4],
        ["frame", "time_s", "HeadYaw_rad", "HeadPitch_rad"]
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(';').map(|v| v.parse().unwrap()).collect())
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == format!("{name}_rad"))
            .unwrap_or_else(|| panic!("{name}"))
    };

    let model = avatar::models::load_spec("builtin:M1").unwrap();
    let skeleton = &model.rig.as_ref().unwrap().skeleton;
    let map = PoseMap::new(skeleton).unwrap();
    let rest = skeleton.rest_globals();
    let idx = |n: &str| skeleton.find(n).unwrap();
    let poses = avatar::io::tracker_csv::read_poses(&run.join("poses.csv")).unwrap();
    assert_eq!(rows.len(), poses.len(), "one row a frame");
    // NAO's frame (x forwards, y left, z up) from the avatar frame's (+X left, +Y up, +Z
    // forwards).
    let c = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    let rx = |a: f64| Rotation3::from_axis_angle(&Vector3::x_axis(), a).into_inner();
    let ry = |a: f64| Rotation3::from_axis_angle(&Vector3::y_axis(), a).into_inner();
    let rz = |a: f64| Rotation3::from_axis_angle(&Vector3::z_axis(), a).into_inner();
    let limit_hit = |name: &str, v: f64| {
        let limits: &[(&str, f64, f64)] = &[
            ("LShoulderPitch", -2.08567, 2.08567),
            ("LShoulderRoll", -0.314159, 1.32645),
            ("LElbowYaw", -2.08567, 2.08567),
            ("LElbowRoll", -1.54462, -0.0349066),
            ("RShoulderPitch", -2.08567, 2.08567),
            ("RShoulderRoll", -1.32645, 0.314159),
            ("RElbowYaw", -2.08567, 2.08567),
            ("RElbowRoll", 0.0349066, 1.54462),
            ("LHipRoll", -0.379435, 0.79046),
            ("LHipPitch", -1.53589, 0.48398),
            ("LKneePitch", -0.0923279, 2.11255),
            ("RHipRoll", -0.79046, 0.379435),
            ("RHipPitch", -1.53589, 0.48398),
            ("RKneePitch", -0.0923279, 2.11255),
        ];
        let (_, lo, hi) = limits.iter().find(|(n, _, _)| *n == name).unwrap();
        (v - lo).abs() < 1e-6 || (v - hi).abs() < 1e-6
    };
    let (mut checked, mut skipped, mut worst) = (0usize, 0usize, 0.0f64);
    let (mut worst_off_plane, mut held_limbs) = (0.0f64, 0usize);
    let mut globals = Vec::new();
    for (row, pose) in rows.iter().zip(&poses) {
        let pose = Pose::from_vector(&pose.values).unwrap();
        map.globals_into(skeleton, &pose, &mut globals);
        let turned = |i: usize| -> Matrix3<f64> {
            let g = globals[i]
                .fixed_view::<3, 3>(0, 0)
                .into_owned()
                .cast::<f64>();
            let r = rest[i].fixed_view::<3, 3>(0, 0).into_owned().cast::<f64>();
            g * r.transpose()
        };
        let at = |i: usize| globals[i].column(3).xyz().cast::<f64>();
        // The person's bone from joint a to joint b, in the robot's frame of `torso`.
        let person = |torso: &str, a: &str, b: &str| -> Vector3<f64> {
            (c * turned(idx(torso)).transpose() * (at(idx(b)) - at(idx(a)))).normalize()
        };
        let v = |name: &str| row[col(name)];
        for side in ["L", "R"] {
            let t = if side == "L" { "l" } else { "r" };
            let n = |j: &str| format!("{side}{j}");
            let shoulder = ry(v(&n("ShoulderPitch"))) * rz(v(&n("ShoulderRoll")));
            let upper = shoulder * Vector3::x();
            let fore = shoulder * rx(v(&n("ElbowYaw"))) * rz(v(&n("ElbowRoll"))) * Vector3::x();
            let hip = rx(v(&n("HipRoll"))) * ry(v(&n("HipPitch")));
            let thigh = hip * -Vector3::z();
            let shin = hip * ry(v(&n("KneePitch"))) * -Vector3::z();
            let person_shin = person("pelvis", &format!("{t}_knee"), &format!("{t}_ankle"));
            // NAO's knee bends its shin in one plane (its thigh's xz), and it cannot twist
            // its thigh: the part of the person's shin off that plane is out of its reach.
            let off_plane = (person_shin.dot(&(hip * Vector3::y())).abs())
                .asin()
                .to_degrees();
            worst_off_plane = worst_off_plane.max(off_plane);
            // Near a direction where an outer joint is ill defined (an elbow within 15 degrees
            // of straight, an arm within 15 of straight out to the side) the map holds that
            // joint rather than spin it on noise: the limb may be off by twice that angle.
            let person_upper = person("chest", &format!("{t}_shoulder"), &format!("{t}_elbow"));
            let person_fore = person("chest", &format!("{t}_elbow"), &format!("{t}_wrist"));
            let held = |deg: f64| if deg < 15.0 { 2.0 * deg } else { 0.0 };
            // ... and a thigh within 15 of level forwards or backwards, its roll ill defined.
            let person_thigh = person("pelvis", &format!("{t}_hip"), &format!("{t}_knee"));
            let forwards = person_thigh.x.abs().clamp(-1.0, 1.0).acos().to_degrees();
            let sideways = person_upper.y.abs().clamp(-1.0, 1.0).acos().to_degrees();
            let bend = person_upper
                .dot(&person_fore)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            held_limbs += usize::from(held(bend) > 0.0);
            let limbs = [
                (
                    upper,
                    person_upper,
                    held(sideways),
                    vec!["ShoulderPitch", "ShoulderRoll"],
                ),
                (
                    fore,
                    person_fore,
                    held(sideways).max(held(bend)),
                    vec!["ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll"],
                ),
                (
                    thigh,
                    person_thigh,
                    held(forwards),
                    vec!["HipRoll", "HipPitch"],
                ),
                (
                    shin,
                    person_shin,
                    off_plane + held(forwards),
                    vec!["HipRoll", "HipPitch", "KneePitch"],
                ),
            ];
            for (robot, person, out_of_reach, joints) in limbs {
                if joints.iter().any(|j| limit_hit(&n(j), v(&n(j)))) {
                    skipped += 1;
                    continue;
                }
                let deg = robot.dot(&person).clamp(-1.0, 1.0).acos().to_degrees();
                worst = worst.max(deg - out_of_reach);
                checked += 1;
            }
        }
    }
    NaoCheck {
        checked,
        skipped,
        worst,
        worst_off_plane,
        held_limbs,
    }
}

/// `--map builtin:nao`: NAO's limbs point where the person's do, wherever no joint of the limb
/// was clamped to NAO's limits, on a tracked run and on posed frames with bent arms; a map only
/// writes `.csv`, and a broken map names its file.
#[test]
fn nao_angles_point_the_robots_limbs_where_the_person_points() {
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run, out) = (
        tmp.path().join("seq"),
        tmp.path().join("run"),
        tmp.path().join("nao.csv"),
    );
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    tracked_run(&seq, &run, "M1", "jumping-jack", 16);
    let c = nao_check(&run, &out);
    println!(
        "tracked: NAO limbs against the person's: {} checked, worst {:.4} degrees beyond NAO's \
         reach (shins off NAO's knee plane by up to {:.2}, {} forearms held near straight); {} \
         clamped",
        c.checked, c.worst, c.worst_off_plane, c.held_limbs, c.skipped
    );
    assert!(c.worst < 0.05, "worst {} degrees", c.worst);
    assert!(
        c.checked >= 16 * 8 / 2,
        "only {} limb directions free of NAO's limits",
        c.checked
    );

    // Posed frames with the elbows bent 20 to 85 degrees, everything else anywhere in the
    // tracker's ranges: NAO's whole arm exact where its limits allow.
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31);
    let posed = tmp.path().join("posed");
    std::fs::create_dir(&posed).unwrap();
    let names = avatar::body::pose::ANGLE_NAMES;
    let rows: Vec<avatar::io::tracker_csv::PoseRow> = (0..60u64)
        .map(|frame| {
            let mut values = [0.0f32; avatar::body::pose::POSE_LEN];
            values[2] = 2500.0;
            values[6] = 1.0;
            for (k, &(lo, hi)) in avatar::body::pose::ANGLE_LIMITS.iter().enumerate() {
                values[7 + k] = rng.random_range(lo..=hi);
            }
            let bend = |rng: &mut rand_chacha::ChaCha8Rng| rng.random_range(0.35f32..1.48);
            let l = names.iter().position(|n| *n == "l_elbow_yaw").unwrap();
            let r = names.iter().position(|n| *n == "r_elbow_yaw").unwrap();
            values[7 + l] = -bend(&mut rng);
            values[7 + r] = bend(&mut rng);
            avatar::io::tracker_csv::PoseRow { frame, values }
        })
        .collect();
    avatar::io::tracker_csv::write_poses(&posed.join("poses.csv"), &rows).unwrap();
    let c = nao_check(&posed, &tmp.path().join("posed.csv"));
    println!(
        "posed: {} checked, worst {:.4} degrees beyond NAO's reach, {} held; {} clamped",
        c.checked, c.worst, c.held_limbs, c.skipped
    );
    assert!(c.worst < 0.05, "worst {} degrees", c.worst);
    assert_eq!(c.held_limbs, 0);
    assert!(
        c.checked >= 60,
        "only {} limb directions free of NAO's limits",
        c.checked
    );

    // --map only writes .csv; a broken map names its file.
    common::fails(
        &[
            "export",
            &s(&run),
            "--model",
            "builtin:M1",
            "-o",
            &s(&tmp.path().join("n.bvh")),
            "--map",
            "builtin:nao",
        ],
        ".csv",
    );
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "robot = \"x\"\nunit = \"rad\"\naxes = { forward = \"x\", left = \"y\", up = \"z\" }\n[[group]]\nbone = \"LeftElbow\"\nparent = \"Spine1\"\njoints = [{ name = \"a\", axis = \"y\" }]\n").unwrap();
    let e = common::fails(
        &[
            "export",
            &s(&run),
            "--model",
            "builtin:M1",
            "-o",
            &s(&out),
            "--map",
            &s(&bad),
        ],
        "bad.toml",
    );
    assert!(e.contains("LeftElbow"), "{e}");
    // The built-in map prints, for a robot's own to start from.
    let text = common::ok(&["export", "--print-map", "nao"]);
    assert!(text.contains("[[group]]") && text.contains("LShoulderPitch"));
}
