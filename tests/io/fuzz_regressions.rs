//! The readers' in-memory entries, which `pipeline/fuzz` drives, read as their path readers do;
//! an input fuzzing finds goes in `fixtures/fuzz/<target>/` with a test here asserting its error.

use avatar::io::recording::Recording;
use std::path::{Path, PathBuf};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(rel)
}

/// Everything a recording gives: its header as text and every frame's sizes, times and pixels.
fn replay(rec: &mut dyn Recording) -> Vec<String> {
    let h = rec.header();
    let mut out = vec![format!(
        "{:?} {:?} {:?} {} {}",
        h.depth, h.color, h.frames_hint, h.source, h.calibration_source
    )];
    while let Some(frame) = rec.next_frame() {
        out.push(match frame {
            Ok(f) => format!(
                "{}x{} {:?} {} {:?} {:?}",
                f.depth.width,
                f.depth.height,
                f.depth.mm.iter().map(|v| v.to_bits() as u64).sum::<u64>(),
                f.depth_time_s,
                f.color_time_s,
                f.color
                    .map(|c| c.into_raw().iter().map(|&b| b as u64).sum::<u64>()),
            ),
            Err(e) => format!("{e:#}"),
        });
    }
    out.extend(rec.warnings());
    out
}

#[test]
fn recordings_read_from_memory_as_from_their_files() {
    for name in [
        "recordings/k4a_nfov_binned_720p.mkv",
        "recordings/realsense_d455_lz4.bag",
        "recordings/realsense_d435_bz2.bag",
        "recordings/openni2_dummy_jpeg.oni",
    ] {
        let path = fixture(name);
        let bytes = std::fs::read(&path).unwrap();
        let (mut from_file, mut from_bytes): (Box<dyn Recording>, Box<dyn Recording>) =
            match path.extension().and_then(|e| e.to_str()) {
                Some("mkv") => (
                    Box::new(avatar::io::k4a_mkv::open(&path).unwrap()),
                    Box::new(avatar::io::k4a_mkv::from_bytes(bytes, &path).unwrap()),
                ),
                Some("bag") => (
                    Box::new(avatar::io::realsense_bag::open(&path).unwrap()),
                    Box::new(avatar::io::realsense_bag::from_bytes(bytes, &path).unwrap()),
                ),
                _ => (
                    Box::new(avatar::io::oni::open(&path).unwrap()),
                    Box::new(avatar::io::oni::from_bytes(bytes, &path).unwrap()),
                ),
            };
        let a = replay(from_file.as_mut());
        assert!(a.len() > 2, "{name}: {a:?}");
        assert_eq!(a, replay(from_bytes.as_mut()), "{name}");
    }
}

#[test]
fn a_depth_png_declaring_more_pixels_than_a_depth_camera_gives_is_refused_before_decoding() {
    // pipeline/fuzz, depth_png: a 64 KiB file declaring 640x65367 16-bit pixels made the
    // decoder allocate 84 MB for rows the file cannot hold.
    let bytes = std::fs::read(fixture("fuzz/depth_png/oom-640x65367.png")).unwrap();
    let e = format!(
        "{:#}",
        avatar::io::depth::parse_png(&bytes, 1.0).unwrap_err()
    );
    assert!(e.contains("640x65367") && e.contains("depth camera"), "{e}");
    // The same bytes through the colour reader (the target feeds both), which allocated alike.
    let e = format!("{:#}", avatar::io::depth::parse_color(&bytes).unwrap_err());
    assert!(e.contains("640x65367") && e.contains("RGBD camera"), "{e}");
}

#[test]
fn a_depth_png_cut_short_of_its_declared_rows_is_refused_before_decoding() {
    // A real 1000x1000 frame (2 MB of rows) cut to its first 500 bytes: deflate expands at most
    // 1032-fold, so those cannot hold the rows its header declares.
    let frame = avatar::geom::DepthFrame::new(1000, 1000, vec![1500.0; 1_000_000]).unwrap();
    let bytes = avatar::io::depth::png_bytes(&frame, 1.0).unwrap();
    assert!(avatar::io::depth::parse_png(&bytes, 1.0).is_ok());
    let e = format!(
        "{:#}",
        avatar::io::depth::parse_png(&bytes[..500], 1.0).unwrap_err()
    );
    assert!(
        e.contains("1000x1000") && e.contains("truncated or corrupt"),
        "{e}"
    );
    let e = format!(
        "{:#}",
        avatar::io::depth::parse_color(&bytes[..500]).unwrap_err()
    );
    assert!(
        e.contains("1000x1000") && e.contains("truncated or corrupt"),
        "{e}"
    );
}
