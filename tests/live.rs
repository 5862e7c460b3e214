//! `avatar track --live`: the simulated sensor (the renderer on the wall clock) through the
//! real-time loop. Frames the tracker has no time for are dropped, not queued, so latency stays
//! near one frame's tracking time; every captured frame is recorded and the recording replays
//! through `avatar track` against the simulation's truth.

mod common;

use serde_json::Value;

fn summary(dir: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn a_live_run_drops_what_it_cannot_track_records_everything_and_replays() {
    let tmp = tempfile::tempdir().unwrap();
    let (out, rec, replay) = (
        tmp.path().join("live"),
        tmp.path().join("rec"),
        tmp.path().join("replay"),
    );
    let budget = [
        "--particles",
        "24",
        "--generations",
        "12",
        "--device",
        "cpu",
    ];
    let mut args = vec![
        "track",
        "--live",
        "sim:frames=45,fps=30",
        "--model",
        "builtin:M1",
        "-o",
        out.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
    ];
    args.extend(budget);
    let stdout = common::ok(&args);
    assert!(
        stdout.contains("live: ") && stdout.contains("latency"),
        "{stdout}"
    );
    let s = summary(&out);
    let live = &s["live"];
    let n = |v: &Value| v.as_u64().unwrap_or_else(|| panic!("{v}"));
    let captured = n(&live["captured"]);
    let (tracked, untracked, failed) =
        (n(&s["tracked"]), n(&s["untracked"]), n(&s["failed_reads"]));
    // Every captured frame is tracked, dropped, untracked or unreadable: none is lost unseen.
    assert_eq!(
        tracked + untracked + failed + n(&live["dropped"]),
        captured,
        "{s}"
    );
    // Frame numbers 0..45 are covered: delivered or skipped by the (simulated) sensor.
    assert!(captured + n(&live["sensor_gaps"]) <= 45, "{s}");
    assert!(captured >= 2 && tracked >= 1, "{s}");
    // No queue: a frame waits for at most the frame being tracked when it arrived, so the
    // mean latency stays within a few frames' tracking time (a queue grows it by one per frame).
    let per_frame_ms = 1e3 * s["tracking_s"].as_f64().unwrap() / tracked as f64;
    let latency = live["latency_mean_ms"].as_f64().unwrap();
    assert!(
        latency <= 2.5 * per_frame_ms + 150.0,
        "latency {latency} ms, {per_frame_ms} ms per frame: {s}"
    );
    // Scored over every captured frame (a dropped one holds the last pose).
    let delta = s["delta_mm"].as_f64().unwrap();
    assert!(delta < 90.0, "{delta} mm: {s}");
    assert_eq!(n(&live["recorded"]), captured, "{s}");

    // The recording is a sequence: every captured frame, its truth, its detections.
    let seq = avatar::io::sequence::Sequence::open(&rec).unwrap();
    assert_eq!(seq.len() as u64, captured);
    assert!(seq.has_ground_truth() && seq.detections_count() as u64 == captured);
    let mut args = vec![
        "track",
        rec.to_str().unwrap(),
        "--model",
        "builtin:M1",
        "-o",
        replay.to_str().unwrap(),
    ];
    args.extend(budget);
    common::ok(&args);
    let r = summary(&replay);
    assert_eq!(n(&r["tracked"]), captured, "{r}");
    let replay_delta = r["delta_mm"].as_f64().unwrap();
    assert!(
        replay_delta < 45.0,
        "replayed at full rate: {replay_delta} mm: {r}"
    );
}

#[test]
fn live_sources_that_are_not_built_or_not_known_say_so() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    for (spec, want) in [
        ("webcam", "unknown source"),
        ("sim:colour=red", "unknown setting"),
        #[cfg(not(feature = "openni2"))]
        ("openni2", "--features openni2"),
        #[cfg(not(feature = "freenect"))]
        ("kinect", "--features freenect"),
    ] {
        common::fails(
            &[
                "track",
                "--live",
                spec,
                "--model",
                "builtin:M1",
                "-o",
                out.to_str().unwrap(),
            ],
            want,
        );
    }
}
