//! `avatar track --live openni2` without hardware: OpenNI2's own `Dummy` device (Debian's
//! libopenni2-0 ships its driver), whose depth stream delivers empty 320x240 frames at 30 fps.
//! Needs `--features openni2` and the detector's models (see tests/common/detector.rs).
#![cfg(feature = "openni2")]

mod common;

use std::path::Path;

fn live(models: &Path, source: &str, out: &Path, rec: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "track",
        "--live",
        source,
        "--model",
        "builtin:M1",
        "--models",
        models.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
        "--device",
        "cpu",
    ];
    args.extend(extra);
    common::ok(&args);
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn the_dummy_device_streams_through_the_live_loop_into_a_recording() {
    let Some((_, models, _)) = common::detector::models() else {
        println!("skipping: no mediapipe==0.10.14 wheel (see tests/common/detector.rs)");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (out, rec) = (tmp.path().join("out"), tmp.path().join("rec"));
    let s = live(models, "openni2:Dummy", &out, &rec, &["--frames", "12"]);
    let l = &s["live"];
    assert_eq!(l["captured"].as_u64(), Some(12), "{s}");
    assert_eq!(l["recorded"].as_u64(), Some(12), "{s}");
    assert_eq!(l["sensor_hz"].as_f64(), Some(30.0), "{s}");
    // Nobody in an empty frame: nothing to start from, every frame left untracked, no panic.
    assert_eq!(s["tracked"].as_u64(), Some(0), "{s}");
    let seq = avatar::io::sequence::Sequence::open(&rec).unwrap();
    assert_eq!(seq.len(), 12);
    let k = seq.calibration().intrinsics;
    assert_eq!((k.width, k.height), (320, 240));
    assert!(k.fx > 100.0 && k.fx < 1000.0, "{k:?}");
    // Frame numbers are the device's own.
    let first: u64 = seq.stems()[0].parse().unwrap();
    let last: u64 = seq.stems()[11].parse().unwrap();
    assert!(last - first >= 11, "{:?}", seq.stems());
}
