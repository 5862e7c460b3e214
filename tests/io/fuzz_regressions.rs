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
