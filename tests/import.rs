//! `avatar import`: a TUM RGB-D folder (made here from a synthetic sequence, in TUM's layout:
//! its own clocks, 5000 counts per metre, an unpaired colour frame and an unreadable depth
//! frame) into the sequence layout, depth kept to the count and frames paired by timestamp.

mod common;

use avatar::body::builtin::Preset;
use avatar::body::motion::Procedural;
use avatar::io::depth;
use avatar::io::sequence::Sequence;
use std::fmt::Write as _;

#[test]
fn a_tum_folder_imports_with_its_frames_paired_and_depth_to_the_count() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("synth");
    let how = common::tracking::Filming {
        seed: 1,
        clean: false,
        exact_detector: true,
    };
    common::tracking::write_seq(
        &common::tracking::bodies(Preset::M1).0,
        &src,
        Procedural::WalkInPlace,
        4,
        how,
    );
    let synth = Sequence::open(&src).unwrap();
    // TUM's layout: depth at 5000 per metre, colour and depth on clocks 4 ms apart.
    let tum = tmp.path().join("rgbd_dataset_freiburg3_test");
    std::fs::create_dir_all(tum.join("rgb")).unwrap();
    std::fs::create_dir_all(tum.join("depth")).unwrap();
    let (mut rgb_txt, mut depth_txt) = (
        String::from("# color images\n"),
        String::from("# depth maps\n"),
    );
    for i in 0..synth.len() {
        let f = synth.frame(i).unwrap();
        let (td, tc) = (
            1305031102.0 + i as f64 / 30.0,
            1305031102.004 + i as f64 / 30.0,
        );
        depth::write_png(&tum.join(format!("depth/{td:.6}.png")), &f.depth, 0.2).unwrap();
        depth::write_color_png(
            &tum.join(format!("rgb/{tc:.6}.png")),
            f.color.as_ref().unwrap(),
        )
        .unwrap();
        writeln!(depth_txt, "{td:.6} depth/{td:.6}.png").unwrap();
        writeln!(rgb_txt, "{tc:.6} rgb/{tc:.6}.png").unwrap();
    }
    // A colour frame far from any depth frame, and a depth frame whose file is missing.
    writeln!(rgb_txt, "1305031200.000000 rgb/{:.6}.png", 1305031102.004).unwrap();
    writeln!(depth_txt, "1305031300.000000 depth/missing.png").unwrap();
    std::fs::write(tum.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(tum.join("depth.txt"), depth_txt).unwrap();

    let out = tmp.path().join("seq");
    let (stdout, stderr) =
        common::ok_with_log(&["import", tum.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(
        stdout.contains("imported 4 frames (0 without colour, 1 skipped)"),
        "{stdout}"
    );
    assert!(stdout.contains("TUM freiburg3"), "{stdout}");
    assert!(stderr.contains("missing.png"), "{stderr}");
    assert!(
        stderr.contains("1 colour frames have no depth frame"),
        "{stderr}"
    );
    let seq = Sequence::open(&out).unwrap();
    assert_eq!(seq.len(), 4);
    assert_eq!(seq.calibration().intrinsics.fx, 535.4);
    for i in 0..4 {
        let (a, b) = (synth.frame(i).unwrap(), seq.frame(i).unwrap());
        let worst = a
            .depth
            .mm
            .iter()
            .zip(&b.depth.mm)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(worst <= 0.1, "frame {i}: depth off by {worst} mm");
        assert_eq!(
            a.color.unwrap(),
            b.color.unwrap(),
            "frame {i}: its own colour frame"
        );
    }
    let stamps = std::fs::read_to_string(out.join("timestamps.csv")).unwrap();
    assert_eq!(
        stamps.lines().nth(1),
        Some("0;1305031102.000000;1305031102.004000")
    );
    // `info` says what the folder is; `track` refuses it rather than misread its depth units.
    let info = common::ok(&["info", tum.to_str().unwrap()]);
    assert!(
        info.contains("TUM RGB-D recording") && info.contains("depth frames: 5 (4 paired"),
        "{info}"
    );
    common::fails(
        &[
            "track",
            tum.to_str().unwrap(),
            "--model",
            "builtin:M1",
            "-o",
            tmp.path().join("r").to_str().unwrap(),
        ],
        "avatar import",
    );
    // Not a recording, and an existing output: one clear error each.
    common::fails(
        &[
            "import",
            src.to_str().unwrap(),
            "-o",
            tmp.path().join("x").to_str().unwrap(),
        ],
        "TUM",
    );
    common::fails(
        &["import", tum.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "seq",
    );
}

fn fixture(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/recordings")
        .join(name)
}

/// Depth (mm) at pixel (u, v) of frame `i`, as the sequence reads it.
fn depth_at(seq: &Sequence, i: usize, u: u32, v: u32) -> f32 {
    let f = seq.frame(i).unwrap();
    f.depth.mm[(v * f.depth.width + u) as usize]
}

#[test]
fn realsense_bags_import_with_their_units_and_the_colour_cameras_place() {
    let tmp = tempfile::tempdir().unwrap();
    for name in ["realsense_d455_lz4.bag", "realsense_d435_bz2.bag"] {
        let out = tmp.path().join(name);
        let stdout = common::ok(&[
            "import",
            fixture(name).to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ]);
        assert!(
            stdout.contains("imported 5 frames (1 without colour, 0 skipped)"),
            "{stdout}"
        );
        let seq = Sequence::open(&out).unwrap();
        assert_eq!(seq.len(), 5);
        // 0.1 mm counts carried over, so the written PNGs lose nothing.
        assert_eq!(seq.calibration().depth_unit_mm, 0.1);
        assert!((depth_at(&seq, 0, 150, 100) - 1234.5).abs() <= 0.05);
        assert_eq!(depth_at(&seq, 0, 2, 60), 0.0);
        // The colour camera is its own, 15 mm beside depth (the bag's tf).
        let c = seq
            .color_calibration()
            .expect("an unregistered colour camera");
        let t = c.camera_from_world.unwrap().fixed_view::<3, 1>(0, 3).norm();
        assert!((t - 15.0).abs() < 0.01, "{t} mm");
        assert_eq!((c.intrinsics.width, c.intrinsics.fx), (320, 305.5));
    }
    // A bag cut short is refused by name, never half-imported.
    let cut = tmp.path().join("cut.bag");
    let bytes = std::fs::read(fixture("realsense_d455_lz4.bag")).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = tmp.path().join("cut");
    common::fails(
        &["import", cut.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "cut.bag",
    );
    assert!(!out.exists());
}

#[test]
fn an_azure_kinect_mkv_imports_with_its_factory_calibration() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("k4a");
    let mkv = fixture("k4a_nfov_binned_720p.mkv");
    let stdout = common::ok(&["import", mkv.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(
        stdout.contains("imported 4 frames (1 without colour, 0 skipped)"),
        "{stdout}"
    );
    let seq = Sequence::open(&out).unwrap();
    assert_eq!(seq.len(), 4);
    let k = seq.calibration().intrinsics;
    assert_eq!((k.width, k.height), (320, 288));
    assert!((k.fx - 252.31872).abs() < 0.01, "{k:?}");
    let c = seq.color_calibration().expect("colour is its own camera");
    let t = c.camera_from_world.unwrap().fixed_view::<3, 1>(0, 3).norm();
    assert!((t - 32.3207).abs() < 0.01, "{t} mm");
    assert_eq!(c.intrinsics.width, 1280);
    // The raw frames keep their millimetres: the plane, and the box in front of it.
    let raw = depth::read(&out.join("depth/000000.png"), 1.0).unwrap();
    assert_eq!(raw.mm[(140 * 320 + 260) as usize], 1500.0);
    assert_eq!(raw.mm[(140 * 320 + 160) as usize], 1000.0);
    let info = common::ok(&["info", mkv.to_str().unwrap()]);
    assert!(
        info.contains("depth frames: 4 (3 paired") && info.contains("32.3 mm from depth"),
        "{info}"
    );
}
