//! Calibration files, depth/colour images, RGBD sequences and scan folders.

use avatar::geom::camera::{Calibration, Intrinsics};
use avatar::geom::transform;
use avatar::io::calib;
use avatar::io::depth::{self, DepthFrame};
use avatar::io::ground_truth::{JointSet, JointTrack};
use avatar::io::openpose::{Detections, Keypoint, KeypointLayout, Person};
use avatar::io::sequence::{ScanFolder, ScanWriter, Sequence, SequenceWriter};
use image::{GrayImage, Rgb, RgbImage};
use nalgebra::{Matrix4, Point3, Vector3};
use std::fs;
use std::path::Path;

fn err_text<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

fn assert_mentions(text: &str, parts: &[&str]) {
    for p in parts {
        assert!(text.contains(p), "'{text}' should mention '{p}'");
    }
}

fn sample_calibration() -> Calibration {
    let mut c = Calibration::new(Intrinsics {
        width: 64,
        height: 48,
        fx: 57.5816,
        fy: 57.9,
        cx: 31.7,
        cy: 24.25,
    });
    c.distortion = [0.1, -0.25, 0.001, -0.002, 0.03];
    c.near_mm = 250.0;
    c.far_mm = 6500.5;
    c.depth_unit_mm = 0.25;
    c
}

// ---------------------------------------------------------------------------------------------
// Calibration

#[test]
fn calib_round_trips_intrinsics_distortion_near_far_unit() {
    let c = sample_calibration();
    let text = calib::to_string(&c);
    assert!(text.starts_with('%'), "{text}");
    assert!(!text.contains("%T") && !text.contains("%RT4*4"), "{text}");
    assert_eq!(calib::parse(&text).unwrap(), c);

    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("depth.calib");
    calib::write(&p, &c).unwrap();
    assert_eq!(calib::read(&p).unwrap(), c);
}

#[test]
fn calib_round_trips_rigid_extrinsics_through_t_and_r() {
    let mut c = sample_calibration();
    let r = transform::rotation_from_rodrigues(Vector3::new(0.1, -0.7, 0.25));
    let m = transform::from_rotation_translation(&r, &Vector3::new(120.5, -33.0, 2100.0));
    c.camera_from_world = Some(m);
    let text = calib::to_string(&c);
    assert!(text.contains("%T\n") && text.contains("%R\n"), "{text}");
    assert!(!text.contains("%RT4*4"), "{text}");
    let back = calib::parse(&text).unwrap();
    let bm = back.camera_from_world.expect("extrinsics");
    assert!((bm - m).abs().max() < 1e-9, "{bm} vs {m}");
    // A world point lands where the matrix says it does.
    let p = bm * nalgebra::Vector4::new(10.0, 20.0, 30.0, 1.0);
    let q = m * nalgebra::Vector4::new(10.0, 20.0, 30.0, 1.0);
    assert!((p - q).norm() < 1e-6);
    assert_eq!(back.intrinsics, c.intrinsics);
}

#[test]
fn calib_round_trips_a_non_rigid_matrix_through_rt44() {
    let mut c = sample_calibration();
    let m = Matrix4::new(
        2.0, 0.0, 0.0, 5.0, //
        0.0, 1.5, 0.1, -6.0, //
        0.0, 0.0, 1.0, 7.25, //
        0.0, 0.0, 0.0, 1.0,
    );
    c.camera_from_world = Some(m);
    let text = calib::to_string(&c);
    assert!(text.contains("%RT4*4"), "{text}");
    assert!(!text.contains("%T\n"), "{text}");
    assert_eq!(calib::parse(&text).unwrap(), c);
}

#[test]
fn calib_rt44_is_row_major_and_overrides_t_and_r() {
    let mut text = String::from("%T\n1\n2\n3\n%R\n0.5\n0\n0\n%RT4*4\n");
    for v in [1, 0, 0, 10, 0, 1, 0, 20, 0, 0, 1, 30, 0, 0, 0, 1] {
        text.push_str(&format!("{v}\n"));
    }
    let m = calib::parse(&text).unwrap().camera_from_world.unwrap();
    assert_eq!(m, Matrix4::new_translation(&Vector3::new(10.0, 20.0, 30.0)));
}

#[test]
fn calib_t_only_and_r_only_give_extrinsics() {
    let m = calib::parse("%T\n1\n2\n3\n")
        .unwrap()
        .camera_from_world
        .unwrap();
    assert_eq!(m, Matrix4::new_translation(&Vector3::new(1.0, 2.0, 3.0)));
    let m = calib::parse("%R\n0\n0\n1.5707963267948966\n")
        .unwrap()
        .camera_from_world
        .unwrap();
    // 90 degrees about Z: X goes to Y.
    let x = m * nalgebra::Vector4::new(1.0, 0.0, 0.0, 1.0);
    assert!(
        (x - nalgebra::Vector4::new(0.0, 1.0, 0.0, 1.0)).norm() < 1e-12,
        "{x}"
    );
}

#[test]
fn calib_reads_an_rgbdacquisition_style_file() {
    let text = "%Calibration File\n%CameraID=0\n%CameraNo=0\n%Date=2014-05-01\n\
                %ImageWidth=320\n%ImageHeight=240\n%Description=After 1 images\n\
                %I\n2.878500e+02\n0\n1.600000e+02\n0\n2.879e+02\n1.2e+02\n0\n0\n1\n\
                %D\n0\n0\n0\n0\n0\n\n\
                %NF\n1\n10000\n%UNIT\n1\n";
    let c = calib::parse(text).unwrap();
    assert_eq!((c.intrinsics.width, c.intrinsics.height), (320, 240));
    assert_eq!(c.intrinsics.fx, 287.85);
    assert_eq!(c.intrinsics.fy, 287.9);
    assert_eq!((c.intrinsics.cx, c.intrinsics.cy), (160.0, 120.0));
    assert_eq!((c.near_mm, c.far_mm), (1.0, 10000.0));
    assert_eq!(c.camera_from_world, None);
}

#[test]
fn calib_width_section_wins_over_image_width_comment() {
    let c =
        calib::parse("%ImageWidth=1280\n%ImageHeight=720\n%Width\n800\n%Height\n600\n").unwrap();
    assert_eq!((c.intrinsics.width, c.intrinsics.height), (800, 600));
    let c = calib::parse("% imagewidth = 1280\n%ImageHeight=720\n").unwrap();
    assert_eq!((c.intrinsics.width, c.intrinsics.height), (1280, 720));
    // Without %I, the default sensor is rescaled to the stated size.
    assert!((c.intrinsics.fx - 2.0 * Intrinsics::DEFAULT.fx).abs() < 1e-9);
}

#[test]
fn calib_numbers_are_locale_proof() {
    let c =
        calib::parse("%I\n5.758160e+02\n0\n3.195E2\n0\n+575.816\n2.395e+02\n0\n0\n1\n").unwrap();
    assert_eq!(c.intrinsics.fx, 575.816);
    assert_eq!(c.intrinsics.cx, 319.5);
    assert_eq!(c.intrinsics.cy, 239.5);
    let e = err_text(calib::parse(
        "%I\n575,816\n0\n320\n0\n575.816\n240\n0\n0\n1\n",
    ));
    assert_mentions(&e, &["line 2", "575,816", "comma"]);
}

#[test]
fn calib_defaults_when_sections_are_missing() {
    let c = calib::parse("%D\n0.1\n0\n0\n0\n0\n").unwrap();
    assert_eq!(c.intrinsics, Intrinsics::DEFAULT);
    assert_eq!(c.distortion[0], 0.1);
    assert_eq!(c.depth_unit_mm, 1.0);
    assert_eq!(c.camera_from_world, None);
}

#[test]
fn calib_errors_name_the_problem() {
    let i9 = "%I\n575\n0\n320\n0\n575\n240\n0\n0\n1\n";
    let cases: Vec<(String, Vec<&str>)> = vec![
        (
            "%I\n1\n2\n3\n4\n5\n".into(),
            vec!["%I", "5 values", "needs 9"],
        ),
        (
            "%D\n0\n0\n%T\n1\n2\n3\n".into(),
            vec!["%D", "2 values", "needs 5"],
        ),
        ("%NF\n100\n".into(), vec!["%NF", "1 values", "needs 2"]),
        (
            "%UNIT\n\n%D\n0\n0\n0\n0\n0\n".into(),
            vec!["%UNIT", "0 values"],
        ),
        (
            "%T\n1\n2\nabc\n".into(),
            vec!["line 4", "'abc'", "not a number"],
        ),
        ("%T\n1\n2\n3\n4\n".into(), vec!["line 5", "%T", "takes 3"]),
        ("%T\n1\ninf\n3\n".into(), vec!["line 3", "not finite"]),
        ("%T\n1\nNaN\n3\n".into(), vec!["line 3", "not finite"]),
        (
            "%I\n0\n0\n320\n0\n575\n240\n0\n0\n1\n".into(),
            vec!["%I", "fx", "> 0"],
        ),
        (
            "%I\n575\n0\n320\n0\n-5\n240\n0\n0\n1\n".into(),
            vec!["%I", "fy = -5", "> 0"],
        ),
        (format!("{i9}%Width\n0\n"), vec!["width", "line 11"]),
        (format!("{i9}%Height\n100001\n"), vec!["height", "100001"]),
        ("%Width\n64.5\n".into(), vec!["width", "64.5"]),
        ("%ImageWidth=0\n".into(), vec!["width", "line 1"]),
        ("%UNIT\n0\n".into(), vec!["%UNIT", "must be > 0"]),
        ("%UNIT\n-1\n".into(), vec!["%UNIT", "must be > 0"]),
        (
            "%NF\n5000\n100\n".into(),
            vec!["%NF", "near 5000", "far 100"],
        ),
        ("%NF\n100\n100\n".into(), vec!["%NF", "near 100"]),
        ("42\n".into(), vec!["line 1", "outside any section"]),
    ];
    for (text, parts) in cases {
        let e = err_text(calib::parse(&text));
        assert_mentions(&e, &parts);
    }
}

#[test]
fn calib_read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("broken.calib");
    fs::write(&p, "%UNIT\n-3\n").unwrap();
    assert_mentions(&err_text(calib::read(&p)), &["broken.calib", "%UNIT"]);
    fs::write(&p, [0xff, 0xfe, 0x00]).unwrap();
    assert_mentions(&err_text(calib::read(&p)), &["broken.calib", "UTF-8"]);
    assert_mentions(
        &err_text(calib::read(&dir.path().join("none.calib"))),
        &["none.calib"],
    );
}

#[test]
fn load_or_default_uses_defaults_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let (c, w) = calib::load_or_default(dir.path()).unwrap();
    assert_eq!(c, Calibration::default());
    assert_mentions(&w.expect("warning"), &["default calibration", "640x480"]);
}

#[test]
fn load_or_default_prefers_depth_and_warns_when_not_registered() {
    let dir = tempfile::tempdir().unwrap();
    let d = sample_calibration();
    let mut c = d.clone();
    c.intrinsics.fx += 1.0;
    calib::write(&dir.path().join("color.calib"), &c).unwrap();
    // Colour only: registered cameras, the colour calibration serves depth too.
    assert_eq!(
        calib::load_or_default(dir.path()).unwrap(),
        (c.clone(), None)
    );
    calib::write(&dir.path().join("depth.calib"), &d).unwrap();
    let (got, w) = calib::load_or_default(dir.path()).unwrap();
    assert_eq!(got, d);
    assert_mentions(&w.expect("warning"), &["not registered", "depth.calib"]);
    // The colour camera's own calibration is kept for carrying detections into depth.
    assert_eq!(
        calib::load_unregistered_color(dir.path()).unwrap(),
        Some(c.clone())
    );
    calib::write(&dir.path().join("color.calib"), &d).unwrap();
    assert_eq!(calib::load_unregistered_color(dir.path()).unwrap(), None);
    assert_eq!(calib::load_or_default(dir.path()).unwrap(), (d, None));
    // A broken file is an error naming it, not a silent default.
    fs::write(dir.path().join("depth.calib"), "%NF\n9\n1\n").unwrap();
    assert_mentions(
        &err_text(calib::load_or_default(dir.path())),
        &["depth.calib", "%NF"],
    );
}

// ---------------------------------------------------------------------------------------------
// Depth and colour images

fn ramp_depth(width: u32, height: u32, offset: f32) -> DepthFrame {
    let mm = (0..width * height)
        .map(|i| {
            if i % 7 == 3 {
                0.0
            } else {
                400.0 + offset + i as f32 * 13.37
            }
        })
        .collect();
    DepthFrame::new(width, height, mm).unwrap()
}

fn ramp_color(width: u32, height: u32, seed: u8) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| {
        Rgb([
            (x as u8).wrapping_mul(3).wrapping_add(seed),
            (y as u8).wrapping_mul(5),
            seed,
        ])
    })
}

#[test]
fn depth_png_round_trips_within_half_a_unit() {
    let dir = tempfile::tempdir().unwrap();
    let f = ramp_depth(17, 9, 0.3);
    for unit in [1.0, 0.25] {
        let p = dir.path().join(format!("d{unit}.png"));
        depth::write_png(&p, &f, unit).unwrap();
        let back = depth::read(&p, unit).unwrap();
        assert_eq!((back.width, back.height), (17, 9));
        for (a, b) in f.mm.iter().zip(&back.mm) {
            assert!((a - b).abs() <= 0.5 * unit as f32 + 1e-3, "{a} vs {b}");
        }
        assert_eq!(back.valid_count(), f.valid_count());
        assert_eq!(depth::read_size(&p).unwrap(), (17, 9));
    }
}

#[test]
fn depth_png_clamps_and_drops_invalid_values() {
    let f = DepthFrame::new(4, 1, vec![70_000.0, -5.0, f32::NAN, 12.4]).unwrap();
    let back = depth::parse_png(&depth::png_bytes(&f, 1.0).unwrap(), 1.0).unwrap();
    assert_eq!(back.mm, vec![65535.0, 0.0, 0.0, 12.0]);
    assert_eq!(back.at(3, 0), 12.0);
    assert_eq!(back.at(4, 0), 0.0);
}

#[test]
fn depth_exr_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let mut f = ramp_depth(13, 11, 0.123_456);
    let p = dir.path().join("d.exr");
    depth::write_exr(&p, &f).unwrap();
    assert_eq!(depth::read(&p, 1.0).unwrap(), f);
    assert_eq!(depth::read_size(&p).unwrap(), (13, 11));
    // No-reading values come back as 0.
    f.mm[0] = f32::NAN;
    f.mm[1] = -3.0;
    f.mm[2] = f32::INFINITY;
    let back = depth::parse_exr(&depth::exr_bytes(&f).unwrap()).unwrap();
    assert_eq!(&back.mm[..3], &[0.0, 0.0, 0.0]);
    assert_eq!(&back.mm[3..], &f.mm[3..]);
}

#[test]
fn depth_exr_picks_the_depth_channel_among_several() {
    use exr::prelude::*;
    let (w, h) = (5usize, 3usize);
    let channels = SpecificChannels::build()
        .with_channel("A")
        .with_channel("B")
        .with_channel("Z")
        .with_pixel_fn(|p: Vec2<usize>| (-1.0f32, -2.0f32, (p.0 + 10 * p.1) as f32 + 0.5));
    let mut bytes = std::io::Cursor::new(Vec::new());
    Image::from_channels((w, h), channels)
        .write()
        .to_buffered(&mut bytes)
        .unwrap();
    let f = depth::parse_exr(bytes.get_ref()).unwrap();
    assert_eq!((f.width, f.height), (5, 3));
    assert_eq!(f.at(2, 1), 12.5);
    assert_eq!(f.at(0, 0), 0.5);
}

#[test]
fn depth_8_bit_and_rgb_pngs_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("grey8.png");
    GrayImage::from_pixel(4, 4, image::Luma([9]))
        .save(&p)
        .unwrap();
    assert_mentions(
        &err_text(depth::read(&p, 1.0)),
        &[
            "grey8.png",
            "depth PNG must be 16-bit single-channel, found 8-bit grey",
        ],
    );
    let p = dir.path().join("rgb.png");
    ramp_color(4, 4, 1).save(&p).unwrap();
    assert_mentions(
        &err_text(depth::read(&p, 1.0)),
        &["rgb.png", "found 8-bit RGB"],
    );
}

#[test]
fn depth_truncated_or_garbage_files_are_refused_with_their_path() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = depth::png_bytes(&ramp_depth(32, 32, 0.0), 1.0).unwrap();
    let p = dir.path().join("cut.png");
    fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    assert_mentions(&err_text(depth::read(&p, 1.0)), &["cut.png", "PNG"]);
    fs::write(&p, &bytes[..20]).unwrap();
    assert_mentions(&err_text(depth::read(&p, 1.0)), &["cut.png"]);

    let exr = depth::exr_bytes(&ramp_depth(32, 32, 0.0)).unwrap();
    let p = dir.path().join("cut.exr");
    fs::write(&p, &exr[..exr.len() / 2]).unwrap();
    assert_mentions(&err_text(depth::read(&p, 1.0)), &["cut.exr", "EXR"]);
    fs::write(&p, b"not an exr at all").unwrap();
    assert_mentions(&err_text(depth::read(&p, 1.0)), &["cut.exr", "EXR"]);

    let p = dir.path().join("d.tiff");
    fs::write(&p, b"x").unwrap();
    assert_mentions(&err_text(depth::read(&p, 1.0)), &["d.tiff", ".png or .exr"]);
    assert_mentions(
        &err_text(depth::read(&dir.path().join("gone.png"), 1.0)),
        &["gone.png"],
    );
    let good = dir.path().join("good.png");
    fs::write(&good, &bytes).unwrap();
    assert_mentions(&err_text(depth::read(&good, 0.0)), &["depth unit"]);
}

#[test]
fn depth_writers_refuse_mismatched_frames() {
    let f = DepthFrame {
        width: 3,
        height: 3,
        mm: vec![1.0; 4],
    };
    assert_mentions(&err_text(depth::png_bytes(&f, 1.0)), &["3x3", "4 values"]);
    assert_mentions(
        &err_text(depth::exr_bytes(&DepthFrame::zeros(0, 5))),
        &["empty"],
    );
    assert!(DepthFrame::new(2, 2, vec![0.0; 3]).is_err());
}

#[test]
fn color_png_round_trips_and_jpeg_reads_as_rgb() {
    let dir = tempfile::tempdir().unwrap();
    let img = ramp_color(19, 7, 40);
    let p = dir.path().join("c.png");
    depth::write_color_png(&p, &img).unwrap();
    assert_eq!(depth::read_color(&p).unwrap(), img);

    let p = dir.path().join("c.jpg");
    img.save(&p).unwrap();
    let back = depth::read_color(&p).unwrap();
    assert_eq!(back.dimensions(), (19, 7));

    let p = dir.path().join("bad.jpg");
    fs::write(&p, b"\xff\xd8\xff garbage").unwrap();
    assert_mentions(&err_text(depth::read_color(&p)), &["bad.jpg"]);
}

// ---------------------------------------------------------------------------------------------
// Sequences

fn small_calibration(width: u32, height: u32) -> Calibration {
    let mut c = Calibration::new(Intrinsics::DEFAULT.scaled_to(width, height));
    c.depth_unit_mm = 1.0;
    c
}

fn detections(seed: f32) -> Detections {
    let keypoints = (0..25)
        .map(|k| Keypoint {
            x_px: seed + k as f32,
            y_px: 2.0 * seed + k as f32 * 0.5,
            confidence: if k == 3 { 0.0 } else { 0.75 },
        })
        .collect();
    Detections {
        layout: KeypointLayout::Body25,
        people: vec![Person { keypoints }],
    }
}

fn joint_set(seed: f32) -> JointSet {
    let mut s: JointSet = [None; 13];
    for (j, slot) in s.iter_mut().enumerate() {
        if j != 5 {
            *slot = Some(Point3::new(
                seed + j as f32,
                -10.0 * j as f32,
                2000.0 + seed,
            ));
        }
    }
    s
}

fn write_png_depth(dir: &Path, stem: &str, width: u32, height: u32) {
    depth::write_png(
        &dir.join("depth").join(format!("{stem}.png")),
        &ramp_depth(width, height, 0.0),
        1.0,
    )
    .unwrap();
}

#[test]
fn written_sequence_reopens_with_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("seq");
    let calib = small_calibration(16, 12);
    let mut w = SequenceWriter::create(&target, &calib).unwrap();
    let mut originals = Vec::new();
    for i in 0..3 {
        let color = ramp_color(16, 12, i as u8 * 50);
        let d = ramp_depth(16, 12, i as f32 * 100.0);
        // Frame 1 has neither colour nor detections.
        let (c, det) = if i == 1 {
            (None, None)
        } else {
            (Some(color), Some(detections(i as f32)))
        };
        w.write_frame(i, c.as_ref(), &d, det.as_ref()).unwrap();
        originals.push((c, d, det));
    }
    let track = JointTrack {
        frames: vec![(0, joint_set(1.0)), (2, joint_set(3.0))],
    };
    assert!(!target.exists(), "nothing appears before finish");
    assert_eq!(w.finish(Some(&track)).unwrap(), target);

    let seq = Sequence::open(&target).unwrap();
    assert!(seq.warnings().is_empty(), "{:?}", seq.warnings());
    assert_eq!(seq.dir(), target);
    assert_eq!(seq.len(), 3);
    assert!(!seq.is_empty());
    assert_eq!(seq.stems(), ["000000", "000001", "000002"]);
    assert_eq!(seq.calibration(), &calib);
    assert!(seq.has_color());
    assert_eq!(seq.detections_count(), 2);
    assert!(seq.has_ground_truth());
    assert_eq!(seq.frame_size().unwrap(), (16, 12));
    assert!(target.join("depth/000000.png").is_file());
    assert!(target.join("color/000002.png").is_file());
    assert!(target.join("dnnOut/000002.json").is_file());
    assert!(target.join("depth.calib").is_file() && target.join("color.calib").is_file());

    let frames: Vec<_> = seq.frames().collect::<anyhow::Result<_>>().unwrap();
    for (i, (f, (c, d, det))) in frames.iter().zip(&originals).enumerate() {
        assert_eq!(f.index, i);
        assert_eq!(f.stem, format!("{i:06}"));
        assert_eq!(&f.color, c);
        for (a, b) in f.depth.mm.iter().zip(&d.mm) {
            assert!((a - b).abs() <= 0.5, "{a} vs {b}");
        }
        assert_eq!(&f.detections, det);
    }
    assert_eq!(frames[0].ground_truth, Some(joint_set(1.0)));
    assert_eq!(frames[1].ground_truth, None);
    assert_eq!(frames[2].ground_truth, Some(joint_set(3.0)));
    assert_mentions(&err_text(seq.frame(3)), &["frame 3", "out of range"]);
}

#[test]
fn stems_sort_numerically_and_colour_pairs_by_stem() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    for stem in ["10", "2", "1"] {
        write_png_depth(root, stem, 8, 6);
    }
    depth::write_color_png(&root.join("color/2.png"), &ramp_color(8, 6, 2)).unwrap();
    ramp_color(8, 6, 10)
        .save(root.join("color/10.jpg"))
        .unwrap();
    // Colour without depth: ignored, with a warning.
    depth::write_color_png(&root.join("color/77.png"), &ramp_color(8, 6, 7)).unwrap();
    calib::write(&root.join("depth.calib"), &small_calibration(8, 6)).unwrap();
    let seq = Sequence::open(root).unwrap();
    assert_eq!(seq.stems(), ["1", "2", "10"]);
    assert_eq!(seq.frame(0).unwrap().color, None);
    assert_eq!(seq.frame(1).unwrap().color, Some(ramp_color(8, 6, 2)));
    assert_eq!(
        seq.frame(2).unwrap().color.map(|c| c.dimensions()),
        Some((8, 6))
    );
    assert!(!seq.has_ground_truth());
    assert_eq!(seq.detections_count(), 0);
    assert_eq!(seq.warnings().len(), 1, "{:?}", seq.warnings());
    assert_mentions(&seq.warnings()[0], &["colour", "77.png"]);

    // A stem that is not a number switches to lexicographic order.
    write_png_depth(root, "a", 8, 6);
    let seq = Sequence::open(root).unwrap();
    assert_eq!(seq.stems(), ["1", "10", "2", "a"]);
}

#[test]
fn a_bad_frame_errors_and_the_iterator_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    write_png_depth(root, "000000", 8, 6);
    write_png_depth(root, "000001", 9, 6);
    write_png_depth(root, "000002", 8, 6);
    fs::write(
        root.join("depth/000003.png"),
        b"\x89PNG\r\n\x1a\n truncated",
    )
    .unwrap();
    write_png_depth(root, "000004", 8, 6);
    fs::create_dir_all(root.join("dnnOut")).unwrap();
    fs::write(root.join("dnnOut/000004.json"), "{\"people\": 3}").unwrap();
    write_png_depth(root, "000005", 8, 6);
    calib::write(&root.join("depth.calib"), &small_calibration(8, 6)).unwrap();

    let seq = Sequence::open(root).unwrap();
    let results: Vec<_> = seq.frames().collect();
    assert_eq!(results.len(), 6);
    assert!(results[0].is_ok() && results[2].is_ok() && results[5].is_ok());
    let e = format!("{:#}", results[1].as_ref().unwrap_err());
    assert_mentions(&e, &["000001.png", "9x6", "8x6"]);
    let e = format!("{:#}", results[3].as_ref().unwrap_err());
    assert_mentions(&e, &["000003.png"]);
    let e = format!("{:#}", results[4].as_ref().unwrap_err());
    assert_mentions(&e, &["000004.json"]);
    assert_eq!(results[5].as_ref().unwrap().stem, "000005");
}

#[test]
fn frames_lost_from_a_one_by_one_numbering_are_counted_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    for stem in ["000000", "000001", "000004", "000005", "000006"] {
        write_png_depth(root, stem, 8, 6);
    }
    calib::write(&root.join("depth.calib"), &small_calibration(8, 6)).unwrap();
    let seq = Sequence::open(root).unwrap();
    assert_eq!(seq.len(), 5);
    assert_eq!(seq.missing_frames_before(2), 0);
    assert_eq!(seq.missing_frames_before(3), 2);
    assert_eq!(seq.missing_frames_before(99), 2);
    assert_eq!(seq.warnings().len(), 1, "{:?}", seq.warnings());
    assert_mentions(&seq.warnings()[0], &["2 frame(s)", "missing", "000004.png"]);
}

#[test]
fn default_calibration_is_used_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    write_png_depth(dir.path(), "0", 640, 480);
    let seq = Sequence::open(dir.path()).unwrap();
    assert_eq!(seq.calibration(), &Calibration::default());
    assert_mentions(&seq.warnings().join("\n"), &["default calibration"]);
    assert_eq!(seq.frame(0).unwrap().depth.width, 640);
}

#[test]
fn sequence_folder_errors_name_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("rec");
    assert_mentions(&err_text(Sequence::open(&root)), &["rec", "no such folder"]);
    fs::create_dir_all(&root).unwrap();
    assert_mentions(
        &err_text(Sequence::open(&root)),
        &["depth", "no such folder"],
    );
    fs::create_dir_all(root.join("depth")).unwrap();
    fs::write(root.join("depth/notes.txt"), "x").unwrap();
    assert_mentions(
        &err_text(Sequence::open(&root)),
        &["depth", "no .png or .exr"],
    );
    write_png_depth(&root, "000000", 8, 6);
    depth::write_exr(&root.join("depth/000000.exr"), &ramp_depth(8, 6, 0.0)).unwrap();
    assert_mentions(
        &err_text(Sequence::open(&root)),
        &["000000.exr", "000000.png", "two files"],
    );
}

#[test]
fn exr_depth_frames_are_read_in_a_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let f = ramp_depth(8, 6, 0.5);
    depth::write_exr(&root.join("depth/000000.exr"), &f).unwrap();
    let mut c = small_calibration(8, 6);
    c.depth_unit_mm = 0.1; // applies to PNG counts only
    calib::write(&root.join("depth.calib"), &c).unwrap();
    let seq = Sequence::open(root).unwrap();
    assert_eq!(seq.frame(0).unwrap().depth, f);
}

#[test]
fn writer_dropped_unfinished_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("seq");
    {
        let mut w = SequenceWriter::create(&target, &small_calibration(8, 6)).unwrap();
        w.write_frame(0, None, &ramp_depth(8, 6, 0.0), None)
            .unwrap();
        assert_eq!(
            fs::read_dir(dir.path()).unwrap().count(),
            1,
            "the temporary folder"
        );
    }
    assert!(!target.exists());
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    // A wrong-size frame is refused and an empty writer cannot finish.
    let mut w = SequenceWriter::create(&target, &small_calibration(8, 6)).unwrap();
    assert_mentions(
        &err_text(w.write_frame(0, None, &ramp_depth(4, 6, 0.0), None)),
        &["4x6", "8x6"],
    );
    assert_mentions(&err_text(w.finish(None)), &["no frames"]);
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn writer_refuses_to_overwrite_unless_asked() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("seq");
    let calib = small_calibration(8, 6);
    let write = |w: &mut SequenceWriter, offset: f32| {
        w.write_frame(0, None, &ramp_depth(8, 6, offset), None)
            .unwrap();
    };
    let mut w = SequenceWriter::create(&target, &calib).unwrap();
    write(&mut w, 0.0);
    w.finish(None).unwrap();
    assert_mentions(
        &err_text(SequenceWriter::create(&target, &calib)),
        &["seq", "already exists"],
    );

    // The target appearing while writing is caught at finish, and the old content survives.
    let other = dir.path().join("other");
    let mut w = SequenceWriter::create(&other, &calib).unwrap();
    write(&mut w, 0.0);
    fs::create_dir_all(other.join("keep")).unwrap();
    assert_mentions(&err_text(w.finish(None)), &["other", "already exists"]);
    assert!(other.join("keep").is_dir());

    // create_overwrite replaces the old folder only at the rename.
    let mut w = SequenceWriter::create_overwrite(&target, &calib).unwrap();
    write(&mut w, 1000.0);
    assert!(
        target.join("depth/000000.png").is_file(),
        "old sequence still there"
    );
    w.finish(None).unwrap();
    let seq = Sequence::open(&target).unwrap();
    assert!((seq.frame(0).unwrap().depth.mm[0] - 1400.0).abs() <= 0.5);
    let names: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

// ---------------------------------------------------------------------------------------------
// Scan folders

#[test]
fn scan_folder_with_four_views_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("scan");
    let calib = small_calibration(10, 8);
    let mut w = ScanWriter::create(&target, &calib).unwrap();
    for view in 0..4 {
        for i in 0..=view {
            let d = ramp_depth(10, 8, (view * 10 + i) as f32);
            let c = ramp_color(10, 8, (view * 10 + i) as u8);
            w.write_frame(view, i, Some(&c), &d).unwrap();
        }
    }
    let ply = b"ply\nformat ascii 1.0\nend_header\n".to_vec();
    let joints = vec![
        ("neck".to_string(), Point3::new(1.5, -400.25, 2500.0)),
        ("l_knee".to_string(), Point3::new(-90.0, 350.0, 2480.125)),
    ];
    assert!(!target.exists());
    w.finish(Some(&ply), Some(&joints)).unwrap();

    let scan = ScanFolder::open(&target).unwrap();
    assert!(scan.warnings.is_empty(), "{:?}", scan.warnings);
    assert_eq!(scan.dir, target);
    assert_eq!(scan.calibration, calib);
    assert_eq!(scan.views.len(), 4);
    for (view, seq) in scan.views.iter().enumerate() {
        assert_eq!(seq.len(), view + 1);
        assert_eq!(seq.calibration(), &calib);
        for (i, f) in seq.frames().enumerate() {
            let f = f.unwrap();
            assert_eq!(f.color, Some(ramp_color(10, 8, (view * 10 + i) as u8)));
            let d = ramp_depth(10, 8, (view * 10 + i) as f32);
            assert!(
                f.depth
                    .mm
                    .iter()
                    .zip(&d.mm)
                    .all(|(a, b)| (a - b).abs() <= 0.5)
            );
        }
    }
    assert_eq!(fs::read(scan.ground_truth_ply().unwrap()).unwrap(), ply);
    assert_eq!(scan.ground_truth_joints().unwrap(), Some(joints));
}

#[test]
fn scan_views_use_the_top_level_calibration_and_must_not_have_gaps() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    assert_mentions(&err_text(ScanFolder::open(root)), &["no view0"]);
    write_png_depth(&root.join("view0"), "000000", 640, 480);
    write_png_depth(&root.join("view2"), "000000", 640, 480);
    assert_mentions(
        &err_text(ScanFolder::open(root)),
        &["view1 is missing", "view0, view2"],
    );
    write_png_depth(&root.join("view01"), "000000", 640, 480);
    assert_mentions(&err_text(ScanFolder::open(root)), &["view1 is missing"]);
    write_png_depth(&root.join("view1"), "000000", 640, 480);
    let scan = ScanFolder::open(root).unwrap();
    assert_eq!(scan.views.len(), 3);
    assert_mentions(&scan.warnings.join("\n"), &["default calibration"]);
    assert_eq!(scan.ground_truth_ply(), None);
    assert_eq!(scan.ground_truth_joints().unwrap(), None);
    fs::create_dir_all(root.join("view3")).unwrap();
    assert_mentions(&err_text(ScanFolder::open(root)), &["view3", "depth"]);
}

#[test]
fn scan_writer_refuses_gaps_and_cleans_up() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("scan");
    let calib = small_calibration(4, 4);
    let mut w = ScanWriter::create(&target, &calib).unwrap();
    w.write_frame(0, 0, None, &ramp_depth(4, 4, 0.0)).unwrap();
    w.write_frame(2, 0, None, &ramp_depth(4, 4, 0.0)).unwrap();
    assert_mentions(&err_text(w.finish(None, None)), &["view1"]);
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    let mut w = ScanWriter::create(&target, &calib).unwrap();
    w.write_frame(0, 0, None, &ramp_depth(4, 4, 0.0)).unwrap();
    let bad = [("a;b".to_string(), Point3::origin())];
    assert_mentions(&err_text(w.finish(None, Some(&bad))), &["a;b"]);
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn depth_exr_with_an_absurd_size_is_refused_before_decoding() {
    let mut bytes = depth::exr_bytes(&ramp_depth(4, 4, 0.0)).unwrap();
    let key = b"dataWindow\0box2i\0";
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
    bytes[at + 8..at + 12].copy_from_slice(&999_999i32.to_le_bytes());
    bytes[at + 12..at + 16].copy_from_slice(&999_999i32.to_le_bytes());
    let e = err_text(depth::parse_exr(&bytes));
    assert_mentions(&e, &["1000000x1000000", "too large"]);
}

/// Colour of another shape than a registered sensor's depth is named on opening (detections
/// scaled by the image sizes would miss the person); the same shape at another size is fine.
#[test]
fn colour_of_another_shape_than_its_calibration_is_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let calib = Calibration::default();
    let k = calib.intrinsics;
    let depth = DepthFrame::new(
        k.width,
        k.height,
        vec![1500.0; (k.width * k.height) as usize],
    )
    .unwrap();
    for (name, (w, h), warned) in [
        ("wide", (1280u32, 720u32), true),
        ("double", (2 * k.width, 2 * k.height), false),
    ] {
        let dir = tmp.path().join(name);
        let mut wr = SequenceWriter::create(&dir, &calib).unwrap();
        wr.write_frame(0, Some(&RgbImage::new(w, h)), &depth, None)
            .unwrap();
        wr.finish(None).unwrap();
        let seq = Sequence::open(&dir).unwrap();
        let said = seq.warnings().iter().any(|m| {
            m.contains(&format!("colour images are {w}x{h}")) && m.contains("another shape")
        });
        assert_eq!(said, warned, "{name}: {:?}", seq.warnings());
    }
}
