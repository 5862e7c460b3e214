use super::*;
use crate::geom::Intrinsics;
use nalgebra::Vector3;
use std::path::PathBuf;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/k4a_nfov_binned_720p.mkv")
}

fn read_all(rec: &mut K4aRecording) -> Vec<Result<RecordedFrame>> {
    let mut out = Vec::new();
    while let Some(f) = rec.next_frame() {
        out.push(f);
        assert!(out.len() < 100, "the reader does not end");
    }
    out
}

/// A copy of the fixture with every `from` replaced by `to` (same length, so the Matroska
/// structure stays valid).
fn patched(dir: &Path, from: &[u8], to: &[u8]) -> PathBuf {
    assert_eq!(from.len(), to.len());
    let mut bytes = std::fs::read(fixture()).unwrap();
    let mut hits = 0;
    let mut i = 0;
    while i + from.len() <= bytes.len() {
        if &bytes[i..i + from.len()] == from {
            bytes[i..i + from.len()].copy_from_slice(to);
            hits += 1;
            i += from.len();
        } else {
            i += 1;
        }
    }
    assert!(
        hits > 0,
        "{:?} not in the fixture",
        String::from_utf8_lossy(from)
    );
    let out = dir.join("patched.mkv");
    std::fs::write(&out, bytes).unwrap();
    out
}

#[test]
fn depth_intrinsics_follow_the_sdks_mode_table() {
    let rec = open(&fixture()).unwrap();
    let k = rec.header().depth.intrinsics;
    // calibration.json: cx cy fx fy = 0.50856 0.51202 0.49281 0.49296 of the 1024 sensor;
    // NFOV binned is the sensor binned to 512x512 and cropped by (96, 90), then the origin
    // moves half a pixel to the top-left pixel's centre.
    assert_eq!((k.width, k.height), (320, 288));
    for (got, want) in [
        (k.fx, 0.49281 * 512.0),
        (k.fy, 0.49296 * 512.0),
        (k.cx, 0.50856 * 512.0 - 96.0 - 0.5),
        (k.cy, 0.51202 * 512.0 - 90.0 - 0.5),
    ] {
        assert!((got - want).abs() < 0.01, "{got} vs {want}");
    }
    assert!((k.fx - 252.31872).abs() < 0.01 && (k.cx - 163.88272).abs() < 0.01);
    assert!((k.cy - 171.65424).abs() < 0.01 && (k.fy - 252.39552).abs() < 0.01);
    assert_eq!(rec.header().depth.depth_unit_mm, 1.0);
    assert_eq!(rec.header().depth.camera_from_world, None);
    assert_eq!(rec.info().depth_mode, DepthMode::NfovBinned);
}

#[test]
fn colour_is_its_own_camera_32_mm_beside_depth() {
    let rec = open(&fixture()).unwrap();
    let c = rec.header().color.as_ref().expect("colour calibration");
    let k = c.intrinsics;
    // 720p: the 4096x3072 sensor scaled to 1280x960, 120 rows cropped top and bottom.
    assert_eq!((k.width, k.height), (1280, 720));
    assert!((k.fx - 0.47811 * 1280.0).abs() < 0.01, "{}", k.fx);
    assert!((k.fy - 0.63748 * 960.0).abs() < 0.01, "{}", k.fy);
    assert!((k.cx - 639.1416).abs() < 0.01, "{}", k.cx);
    assert!((k.cy - 364.8088).abs() < 0.01, "{}", k.cy);
    let m = c.camera_from_world.expect("extrinsic");
    // The depth camera is the reference (identity Rt), so depth -> colour is PV0's Rt in mm.
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    assert!(
        (t - Vector3::new(-32.0115, -2.1347, 3.9162)).norm() < 1e-9,
        "{t}"
    );
    assert!((t.norm() - 32.3207).abs() < 1e-3, "baseline {}", t.norm());
    // The tilt: 5.5 degrees about x.
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let angle = ((r.trace() - 1.0) / 2.0).acos().to_degrees();
    assert!((angle - 5.5).abs() < 0.01, "{angle}");
    assert_eq!(rec.info().color_format, Some(ColorFormat::Mjpg));
}

#[test]
fn frames_pair_by_capture_across_the_depth_delay() {
    let mut rec = open(&fixture()).unwrap();
    assert_eq!(rec.info().start_offset_ns, 411_277_000);
    assert_eq!(rec.info().depth_delay_ns, 20_000_000);
    assert_eq!(rec.info().frame_period_ns, 33_333_000);
    let frames: Vec<RecordedFrame> = read_all(&mut rec).into_iter().map(|f| f.unwrap()).collect();
    assert_eq!(frames.len(), 4);
    // Device time = block time + K4A_START_OFFSET_NS; depth blocks at 20, 53.333, 86.667,
    // 120 ms, colour at 0, 33.333, 100 ms (the third capture's colour frame is missing).
    let depth_t = [0.431277, 0.464610, 0.497944, 0.531277];
    let color_t = [Some(0.411277), Some(0.444610), None, Some(0.511277)];
    for (i, f) in frames.iter().enumerate() {
        assert!(
            (f.depth_time_s - depth_t[i]).abs() < 1e-9,
            "{i}: {}",
            f.depth_time_s
        );
        match (f.color_time_s, color_t[i]) {
            (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{i}: {a}"),
            (a, b) => assert_eq!(a, b, "frame {i}"),
        }
        assert_eq!(f.color.is_some(), color_t[i].is_some());
    }
    // Without the delay, depth frame 2 (86.667 ms) would take colour 3 (100 ms, 13 ms off).
    assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
}

#[test]
fn depth_is_big_endian_millimetres() {
    let mut rec = open(&fixture()).unwrap();
    for i in 0..4u32 {
        let d = rec.next_frame().unwrap().unwrap().depth;
        assert_eq!((d.width, d.height), (320, 288));
        // Plane at 1500 mm, box at 1000 mm over x 120+8i..200+8i, y 100..180, no reading
        // in columns 0..9 (the IR track's values, 400 and up, never appear).
        assert_eq!(d.at(5, 5), 0.0);
        assert_eq!(d.at(9, 200), 0.0);
        assert_eq!(d.at(10, 200), 1500.0);
        assert_eq!(d.at(300, 20), 1500.0);
        assert_eq!(d.at(120 + 8 * i, 100), 1000.0);
        assert_eq!(d.at(199 + 8 * i, 179), 1000.0);
        assert_eq!(d.at(200 + 8 * i, 140), 1500.0);
        assert_eq!(d.at(119 + 8 * i, 140), 1500.0);
        assert_eq!(d.at(150, 180), 1500.0);
        assert_eq!(d.valid_count(), 310 * 288);
    }
}

#[test]
fn colour_patches_come_through_within_jpeg_error() {
    let mut rec = open(&fixture()).unwrap();
    let frames: Vec<_> = read_all(&mut rec).into_iter().map(|f| f.unwrap()).collect();
    let mean = |img: &RgbImage, x0: u32, y0: u32| {
        let mut s = [0f64; 3];
        for y in y0 + 16..y0 + 112 {
            for x in x0 + 16..x0 + 144 {
                for (acc, v) in s.iter_mut().zip(img.get_pixel(x, y).0) {
                    *acc += v as f64 / (96.0 * 128.0);
                }
            }
        }
        s
    };
    let close =
        |got: [f64; 3], want: [f64; 3]| got.iter().zip(want).all(|(g, w)| (g - w).abs() < 6.0);
    // The red patch's left edge is 208 + 288 k for capture k: depth frame 3 got capture 3's
    // colour frame, not capture 1's.
    for (i, k) in [(0usize, 0u32), (1, 1), (3, 3)] {
        let img = frames[i].color.as_ref().unwrap();
        assert_eq!(img.dimensions(), (1280, 720));
        let red = mean(img, 208 + 288 * k, 304);
        assert!(close(red, [200.0, 30.0, 40.0]), "frame {i} red {red:?}");
        let blue = mean(img, 48, 48);
        assert!(close(blue, [30.0, 60.0, 200.0]), "frame {i} blue {blue:?}");
        let grey = mean(img, 600, 520);
        assert!(close(grey, [90.0, 90.0, 90.0]), "frame {i} grey {grey:?}");
    }
}

#[test]
fn the_five_coefficient_fit_is_bounded_and_honest() {
    let rec = open(&fixture()).unwrap();
    let info = rec.info();
    let (depth, color) = (info.depth_fit, info.color_fit.unwrap());
    // Within the lit field a quarter of a depth pixel, well under the sensor's noise; the
    // unlit corners and the colour lens (k4..k6 far from 0) bend more than five terms follow.
    assert!(depth.max_residual_in_view_px < 0.25, "{depth:?}");
    assert!(
        depth.max_residual_px < 3.5 && depth.rms_residual_px < 0.2,
        "{depth:?}"
    );
    assert!(
        color.max_residual_px < 2.5 && color.rms_residual_px < 0.75,
        "{color:?}"
    );
    assert!(
        depth.samples > 2000 && color.samples > 2000,
        "{depth:?} {color:?}"
    );
    assert!(
        rec.header()
            .calibration_source
            .contains(&format!("depth worst {:.3} px", depth.max_residual_px))
    );
    // The reported numbers hold off the fit's own grid too: pixels between its samples.
    let k = rec.header().depth.intrinsics;
    let lens = info.calibration.depth.lens;
    let [k1, k2, p1, p2, k3] = depth.distortion;
    let (mut worst, mut worst_in_view, mut in_view) = (0.0f64, 0.0f64, 0);
    for v in (3..k.height).step_by(7) {
        for u in (2..k.width).step_by(7) {
            let (xd, yd) = ((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
            let (x, y) = lens.unproject(xd, yd).unwrap();
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let xc = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let yc = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let e = (k.fx * xc + k.cx - u as f64).hypot(k.fy * yc + k.cy - v as f64);
            worst = worst.max(e);
            let (ax, ay) = (x.atan().to_degrees() / 37.5, y.atan().to_degrees() / 32.5);
            if ax * ax + ay * ay <= 1.0 {
                worst_in_view = worst_in_view.max(e);
                in_view += 1;
            }
        }
    }
    assert!(in_view > 500);
    assert!(
        worst <= depth.max_residual_px * 1.2 + 1e-3,
        "{worst} vs {depth:?}"
    );
    assert!(
        worst_in_view <= depth.max_residual_in_view_px * 1.2 + 1e-3,
        "{worst_in_view} vs {depth:?}"
    );
}

#[test]
fn a_model_opencv_can_hold_is_fitted_exactly() {
    let lens = AzureLens {
        model: LensModel::BrownConrady,
        k: [0.1, -0.25, 0.05, 0.0, 0.0, 0.0],
        codx: 0.0,
        cody: 0.0,
        p1: 3e-4,
        p2: -2e-4,
        metric_radius: 1.7,
    };
    let k = Intrinsics {
        width: 640,
        height: 576,
        fx: 504.0,
        fy: 504.1,
        cx: 320.7,
        cy: 331.2,
    };
    let fit = fit_opencv5(&lens, &k, None).unwrap();
    let want = [0.1, -0.25, 3e-4, -2e-4, 0.05];
    for (g, w) in fit.distortion.iter().zip(want) {
        assert!((g - w).abs() < 1e-8, "{:?}", fit.distortion);
    }
    assert!(fit.max_residual_px < 1e-6, "{fit:?}");
}

#[test]
fn the_sdks_colour_table_is_the_scale_and_crop_rule() {
    let rec = open(&fixture()).unwrap();
    let cam = rec.info().calibration.color.clone().unwrap();
    // (width, height, binned height, crop rows) from the SDK's
    // transformation_get_mode_specific_color_camera_calibration.
    for (w, h, bh, crop) in [
        (1280u32, 720u32, 960.0, 120.0),
        (1920, 1080, 1440.0, 180.0),
        (2560, 1440, 1920.0, 240.0),
        (2048, 1536, 1536.0, 0.0),
        (3840, 2160, 2880.0, 360.0),
        (4096, 3072, 3072.0, 0.0),
    ] {
        let k = cam.color_intrinsics(w, h).unwrap();
        assert!((k.fx - cam.fx * w as f64).abs() < 1e-9);
        assert!((k.fy - cam.fy * bh).abs() < 1e-9);
        assert!((k.cx - (cam.cx * w as f64 - 0.5)).abs() < 1e-9);
        assert!((k.cy - (cam.cy * bh - crop - 0.5)).abs() < 1e-9);
    }
    // A legacy 16:9 calibration (4096x2304) is extended to 4:3 by 384 rows, then cropped.
    let legacy = FactoryCamera {
        cy: (cam.cy * 3072.0 - 384.0) / 2304.0,
        fy: cam.fy * 3072.0 / 2304.0,
        sensor_height: 2304,
        ..cam.clone()
    };
    let (a, b) = (
        legacy.color_intrinsics(1280, 720).unwrap(),
        cam.color_intrinsics(1280, 720).unwrap(),
    );
    assert!((a.cy - b.cy).abs() < 1e-9 && (a.fy - b.fy).abs() < 1e-9);
}

#[test]
fn other_depth_modes_crop_the_sensor_as_the_sdk() {
    let rec = open(&fixture()).unwrap();
    let cam = &rec.info().calibration.depth;
    let k = cam.depth_intrinsics(DepthMode::NfovUnbinned);
    assert_eq!((k.width, k.height), (640, 576));
    assert!((k.cx - (0.50856 * 1024.0 - 192.5)).abs() < 1e-9);
    assert!((k.cy - (0.51202 * 1024.0 - 180.5)).abs() < 1e-9);
    let k = cam.depth_intrinsics(DepthMode::WfovBinned);
    assert_eq!((k.width, k.height), (512, 512));
    assert!((k.fx - 0.49281 * 512.0).abs() < 1e-9 && (k.cx - (0.50856 * 512.0 - 0.5)).abs() < 1e-9);
}

#[test]
fn a_file_without_depth_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = patched(dir.path(), b"DEPTH", b"DEPTX");
    let e = format!("{:#}", open(&path).err().expect("refused"));
    assert!(
        e.contains(&path.display().to_string()) && e.contains("no DEPTH track"),
        "{e}"
    );
}

#[test]
fn a_file_without_calibration_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = patched(dir.path(), b"calibration.json", b"calibration.jsoX");
    // The tag's attachment UID would still find it: unname the tag too.
    let path2 = dir.path().join("p2.mkv");
    let mut b = std::fs::read(&path).unwrap();
    let pos = b
        .windows(20)
        .position(|w| w == b"K4A_CALIBRATION_FILE")
        .unwrap();
    b[pos + 19] = b'X';
    std::fs::write(&path2, b).unwrap();
    let e = format!("{:#}", open(&path2).err().expect("refused"));
    assert!(
        e.contains(&path2.display().to_string()) && e.contains("calibration.json"),
        "{e}"
    );
}

#[test]
fn impossible_calibration_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    // fx of the depth camera made negative (same length).
    let path = patched(dir.path(), b"0.49281", b"-0.4928");
    let e = format!("{:#}", open(&path).err().expect("refused"));
    assert!(
        e.contains(&path.display().to_string()) && e.contains("focal length"),
        "{e}"
    );

    let json = br#"{"CalibrationInformation":{"Cameras":[{"Location":"CALIBRATION_CameraLocationD0",
        "Intrinsics":{"ModelType":"CALIBRATION_LensDistortionModelBrownConrady","ModelParameterCount":14,
        "ModelParameters":[0.5,0.5,0.49,0.49,0.5,0,0,0.9,0,0,0,0,0,0]},
        "Rt":{"Rotation":[1,0,0,0,2,0,0,0,1],"Translation":[0,0,0]},
        "SensorWidth":1024,"SensorHeight":1024,"MetricRadius":1.74}]}}"#;
    let e = format!("{:#}", parse_calibration(json).err().unwrap());
    assert!(e.contains("not a rotation"), "{e}");
    let e = format!("{:#}", parse_calibration(b"{}").err().unwrap());
    assert!(e.contains("calibration.json"), "{e}");
}

#[test]
fn truncated_files_end_in_an_error_naming_the_file_and_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture()).unwrap();
    let path = dir.path().join("cut.mkv");
    let name = path.display().to_string();
    // Cut inside the header (the calibration attachment): refused at open.
    std::fs::write(&path, &bytes[..2000]).unwrap();
    let e = format!("{:#}", open(&path).err().expect("refused"));
    assert!(e.contains(&name) && e.contains("truncated"), "{e}");
    // Cut inside the second capture's depth frame: the first frame, then the error.
    std::fs::write(&path, &bytes[..bytes.len() / 3]).unwrap();
    let mut rec = open(&path).unwrap();
    assert!(rec.warnings().iter().any(|w| w.contains("truncated")));
    let frames = read_all(&mut rec);
    assert!(frames[0].is_ok());
    let last = frames.last().unwrap().as_ref().expect_err("an error");
    assert!(format!("{last:#}").contains(&name), "{last:#}");
    // Anywhere else: an error at open or at the end, never a panic or a silent end.
    for cut in (1..60).map(|i| bytes.len() * i / 61) {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        match open(&path) {
            Err(e) => assert!(format!("{e:#}").contains(&name)),
            Ok(mut rec) => {
                let frames = read_all(&mut rec);
                let e = frames.iter().find_map(|f| f.as_ref().err());
                assert!(
                    e.is_some_and(|e| format!("{e:#}").contains(&name)),
                    "cut {cut}"
                );
            }
        }
    }
}

#[test]
fn a_bad_frame_is_an_error_and_reading_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    // Break the first JPEG's start of image: that capture fails, the others read.
    let mut bytes = std::fs::read(fixture()).unwrap();
    let soi = bytes
        .windows(3)
        .position(|w| w == [0xFF, 0xD8, 0xFF])
        .unwrap();
    bytes[soi + 1] = 0x00;
    let path = dir.path().join("bad.mkv");
    std::fs::write(&path, &bytes).unwrap();
    let mut rec = open(&path).unwrap();
    let frames = read_all(&mut rec);
    assert_eq!(frames.len(), 4);
    let e = frames[0].as_ref().expect_err("bad JPEG");
    assert!(
        format!("{e:#}").contains(&path.display().to_string()),
        "{e:#}"
    );
    assert!(frames[1..].iter().all(|f| f.is_ok()));
}

#[test]
fn colour_conversions_match_libyuv_on_known_values() {
    // BT.601 limited: Y 235 is white, Y 16 black; U/V 128 grey.
    assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
    assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
    let red = yuv_to_rgb(81, 90, 240);
    assert!(red[0] > 250 && red[1] < 5 && red[2] < 5, "{red:?}");
    let img = decode_color(ColorFormat::Bgra, 1, 1, &[10, 20, 30, 255]).unwrap();
    assert_eq!(img.get_pixel(0, 0).0, [30, 20, 10]);
    let img = decode_color(ColorFormat::Yuy2, 2, 1, &[235, 128, 16, 128]).unwrap();
    assert_eq!(
        (img.get_pixel(0, 0).0, img.get_pixel(1, 0).0),
        ([255; 3], [0; 3])
    );
    let img = decode_color(ColorFormat::Nv12, 2, 2, &[16, 235, 235, 16, 128, 128]).unwrap();
    assert_eq!(img.get_pixel(1, 0).0, [255; 3]);
    assert!(decode_color(ColorFormat::Nv12, 2, 2, &[0; 5]).is_err());
}
