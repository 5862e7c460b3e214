//! `avatar export RUN -o OUT.bvh`: forward kinematics of the written file (read back by our
//! own BVH reader) reproduces the run's `joints.csv` after the documented world transform,
//! joints named as CMU/MotionBuilder name them; a frame without a pose holds the one before.

mod common;

use avatar::export::bvh::{cmu_name, world_from_camera};
use avatar::io::ground_truth;

#[test]
fn the_bvh_of_a_run_reproduces_its_joints() {
    let tmp = tempfile::tempdir().unwrap();
    let (seq, run, out) = (
        tmp.path().join("seq"),
        tmp.path().join("run"),
        tmp.path().join("m1.bvh"),
    );
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    common::ok(&[
        "synth",
        "seq",
        "--person",
        "M1",
        "--motion",
        "walk",
        "--frames",
        "20",
        "-o",
        &s(&seq),
    ]);
    common::ok(&[
        "track",
        &s(&seq),
        "--model",
        "builtin:M1",
        "-o",
        &s(&run),
        "--particles",
        "16",
        "--generations",
        "8",
        "--device",
        "cpu",
    ]);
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
/// one action over every frame. Skips where Blender is not installed, except on CI.
#[test]
fn blender_imports_the_bvh_as_one_armature_with_one_action() {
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
    common::ok(&[
        "synth",
        "seq",
        "--person",
        "F1",
        "--motion",
        "squat",
        "--frames",
        "12",
        "-o",
        &s(&seq),
    ]);
    common::ok(&[
        "track",
        &s(&seq),
        "--model",
        "builtin:F1",
        "-o",
        &s(&run),
        "--particles",
        "16",
        "--generations",
        "8",
        "--device",
        "cpu",
    ]);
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
}
