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
