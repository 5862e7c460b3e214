//! The `avatar` binary: `info` and `convert` on every format, clean errors on bad input.

use avatar::body::Model;
use avatar::geom::Calibration;
use avatar::io;
use avatar::mesh::Mesh;
use nalgebra::{Point3, Vector3};
use std::path::Path;
use std::process::{Command, Output};

fn avatar(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_avatar"))
        .args(args)
        .output()
        .expect("the avatar binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = avatar(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "avatar {args:?} failed: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs a command that must fail on bad input: exit code 2, one `error:` line naming `name`, no panic.
fn fails(args: &[&str], name: &str) -> String {
    let out = avatar(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(avatar::error::EXIT_BAD_INPUT),
        "avatar {args:?}: {stderr}"
    );
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(stderr.contains(name), "error should name {name}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

fn coloured_box() -> Mesh {
    let mut m = Mesh::cuboid(
        Point3::new(0.0, 500.0, 0.0),
        Vector3::new(300.0, 1000.0, 200.0),
    );
    m.colors = Some(
        (0..8)
            .map(|i| [i as f32 / 8.0, 0.5, 1.0 - i as f32 / 8.0])
            .collect(),
    );
    m.compute_normals();
    m
}

fn u32_at(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes(b[off..off + 4].try_into().unwrap())
}

#[test]
fn convert_ply_to_tri_writes_the_documented_layout() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("x.ply");
    let tri = dir.path().join("y.tri");
    io::ply::write(&ply, &coloured_box(), io::ply::PlyEncoding::Ascii).unwrap();
    let out = ok(&["convert", ply.to_str().unwrap(), tri.to_str().unwrap()]);
    assert!(out.contains("8 vertices, 12 triangles"), "{out}");
    let b = std::fs::read(&tri).unwrap();
    assert_eq!(&b[0..5], b"TRI3D");
    assert_eq!(&b[5..8], &[0, 0, 0], "padding");
    assert_eq!(u32_at(&b, 8), 10, "version");
    let name_size = u32_at(&b, 12) as usize;
    assert_eq!(&b[136..136 + name_size], b"y.tri");
    assert_eq!(u32_at(&b, 16), 4, "floatSize");
    assert_eq!(u32_at(&b, 20), 0, "drawType");
    assert_eq!(u32_at(&b, 24), 24, "vertex floats");
    assert_eq!(u32_at(&b, 28), 24, "normal floats");
    assert_eq!(u32_at(&b, 32), 0, "texture coordinates");
    assert_eq!(u32_at(&b, 36), 24, "colour floats");
    assert_eq!(u32_at(&b, 40), 36, "indices");
    assert_eq!(u32_at(&b, 44), 0, "bones");
    // Identity global inverse transform, row-major.
    for r in 0..4 {
        for c in 0..4 {
            let v = f32::from_le_bytes(
                b[52 + 4 * (4 * r + c)..56 + 4 * (4 * r + c)]
                    .try_into()
                    .unwrap(),
            );
            assert_eq!(v, if r == c { 1.0 } else { 0.0 });
        }
    }
    assert_eq!(
        b.len(),
        136 + name_size + 4 * (24 + 24 + 24) + 4 * 36,
        "no bones, no texture"
    );
}

#[test]
fn convert_a_builtin_body_to_every_format_and_describe_each() {
    let dir = tempfile::tempdir().unwrap();
    for ext in ["tri", "glb", "ply", "obj"] {
        let p = dir.path().join(format!("m1.{ext}"));
        let out = ok(&["convert", "builtin:M1", p.to_str().unwrap()]);
        assert!(out.contains("21 joints"), "{out}");
        if ext == "ply" || ext == "obj" {
            assert!(out.contains("dropped") && out.contains("skeleton"), "{out}");
        }
        let info = ok(&["info", p.to_str().unwrap()]);
        assert!(info.contains("watertight"), "{ext}: {info}");
        if ext == "tri" || ext == "glb" {
            assert!(
                info.contains("bones: 21") && info.contains("sum to 1 on every vertex"),
                "{info}"
            );
        }
    }
    // The rigged .tri converts to .glb without loss of the rig.
    let tri = dir.path().join("m1.tri");
    let glb = dir.path().join("back.glb");
    ok(&["convert", tri.to_str().unwrap(), glb.to_str().unwrap()]);
    let a = io::model::load(&tri).unwrap();
    let b = io::model::load(&glb).unwrap();
    assert_eq!(a.mesh.vertex_count(), b.mesh.vertex_count());
    let worst = a
        .mesh
        .positions
        .iter()
        .zip(&b.mesh.positions)
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f32::max);
    assert!(worst < 1e-3, "{worst} mm");
    let info = ok(&["info", "builtin:F1"]);
    assert!(info.contains("height: 1580"), "{info}");
}

#[test]
fn info_describes_motions_calibrations_detections_csvs_and_images() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Motion.
    let sk = avatar::body::human::skeleton_from_positions(
        &avatar::body::builtin::Preset::M1.shape().joint_positions(),
    );
    let seq = avatar::body::motion::Procedural::Squat
        .generate(&sk, 45)
        .unwrap();
    let bvh = d.join("squat.bvh");
    io::bvh::write(&bvh, &avatar::body::motion::to_bvh(&sk, &seq).unwrap()).unwrap();
    let s = ok(&["info", bvh.to_str().unwrap()]);
    assert!(
        s.contains("joints: 21") && s.contains("frames: 45 at 30.00 fps"),
        "{s}"
    );
    // Calibration.
    let calib = d.join("depth.calib");
    io::calib::write(&calib, &Calibration::default()).unwrap();
    let s = ok(&["info", calib.to_str().unwrap()]);
    assert!(s.contains("640x480") && s.contains("fx 575.816"), "{s}");
    // Detections.
    let json = d.join("000000.json");
    std::fs::write(&json, r#"{"version":1.3,"people":[{"person_id":[-1],"pose_keypoints_2d":[1,2,0.9,3,4,0.8,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]}]}"#).unwrap();
    let s = ok(&["info", json.to_str().unwrap()]);
    assert!(s.contains("Coco18") && s.contains("2 of 18 joints"), "{s}");
    // Depth image.
    let mut depth = io::depth::DepthFrame::zeros(4, 3);
    depth.mm[5] = 2500.0;
    let png = d.join("000000.png");
    io::depth::write_png(&png, &depth, 1.0).unwrap();
    let s = ok(&["info", png.to_str().unwrap()]);
    assert!(
        s.contains("depth image 4x3") && s.contains("1 of 12") && s.contains("2500"),
        "{s}"
    );
    // Named joints.
    let joints = d.join("person.joints.csv");
    io::ground_truth::write_named_joints(
        &joints,
        &[("neck".into(), Point3::new(0.0, 1450.0, 0.0))],
    )
    .unwrap();
    let s = ok(&["info", joints.to_str().unwrap()]);
    assert!(s.contains("joints: 1 (neck)"), "{s}");
}

fn write_sequence(dir: &Path) {
    let calib = Calibration::new(avatar::geom::Intrinsics::DEFAULT.scaled_to(64, 48));
    let mut w = io::sequence::SequenceWriter::create(dir, &calib).unwrap();
    for i in 0..3 {
        let mut depth = io::depth::DepthFrame::zeros(64, 48);
        depth.mm[i * 10] = 2000.0;
        w.write_frame(i, Some(&image::RgbImage::new(64, 48)), &depth, None)
            .unwrap();
    }
    w.finish(None).unwrap();
}

#[test]
fn info_describes_sequences_and_scans() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    write_sequence(&seq);
    let s = ok(&["info", seq.to_str().unwrap()]);
    assert!(
        s.contains("frames: 3")
            && s.contains("depth size: 64x48")
            && s.contains("ground truth: no"),
        "{s}"
    );
    let scan = dir.path().join("scan");
    let calib = Calibration::new(avatar::geom::Intrinsics::DEFAULT.scaled_to(32, 24));
    let mut w = io::sequence::ScanWriter::create(&scan, &calib).unwrap();
    for view in 0..4 {
        for i in 0..2 {
            w.write_frame(view, i, None, &io::depth::DepthFrame::zeros(32, 24))
                .unwrap();
        }
    }
    w.finish(None, None).unwrap();
    let s = ok(&["info", scan.to_str().unwrap()]);
    assert!(
        s.contains("views: 4") && s.contains("view3: 2 frames"),
        "{s}"
    );
}

#[test]
fn malformed_inputs_fail_with_one_clear_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = Model::unrigged(coloured_box());
    // A truncated .tri, a PLY and a GLB of garbage, a BVH cut short, a bad calib.
    let tri = d.join("cut.tri");
    let bytes = io::tri::to_bytes(&m, "cut.tri").unwrap();
    std::fs::write(&tri, &bytes[..bytes.len() - 7]).unwrap();
    fails(&["info", tri.to_str().unwrap()], "cut.tri");
    fails(
        &[
            "convert",
            tri.to_str().unwrap(),
            d.join("o.ply").to_str().unwrap(),
        ],
        "cut.tri",
    );
    assert!(
        !d.join("o.ply").exists(),
        "nothing written from a bad input"
    );
    let ply = d.join("junk.ply");
    std::fs::write(&ply, b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\nproperty float x\nend_header\n").unwrap();
    fails(&["info", ply.to_str().unwrap()], "junk.ply");
    let glb = d.join("junk.glb");
    std::fs::write(&glb, b"glTF\x02\0\0\0\xff\xff\xff\x7f").unwrap();
    fails(&["info", glb.to_str().unwrap()], "junk.glb");
    let bvh = d.join("short.bvh");
    std::fs::write(&bvh, "HIERARCHY\nROOT hip\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n}\nMOTION\nFrames: 5\nFrame Time: 0.04\n1 2 3\n").unwrap();
    fails(&["info", bvh.to_str().unwrap()], "short.bvh");
    let calib = d.join("bad.calib");
    std::fs::write(&calib, "%I\n575\n0\n").unwrap();
    fails(&["info", calib.to_str().unwrap()], "bad.calib");
    fails(
        &["info", d.join("missing.tri").to_str().unwrap()],
        "missing.tri",
    );
    fails(&["convert", "builtin:Z9", "x.tri"], "Z9");
    fails(
        &["convert", "builtin:M1", d.join("x.stl").to_str().unwrap()],
        "x.stl",
    );
}

#[test]
fn every_command_takes_threads_and_refuses_zero() {
    for command in [
        "scan", "rig", "decimate", "track", "synth", "demo", "detect",
    ] {
        let help = ok(&[command, "--help"]);
        assert!(help.contains("--threads <N>"), "{command} --help: {help}");
    }
    fails(&["--threads", "0", "info", "README.md"], "--threads 0");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m1.ply");
    ok(&[
        "--threads",
        "1",
        "convert",
        "builtin:M1",
        out.to_str().unwrap(),
    ]);
    assert!(out.exists());
}
