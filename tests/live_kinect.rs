//! `avatar track --live kinect` without a Kinect: a recording in fakenect's layout (INDEX.txt,
//! raw 11-bit disparity PGMs, RGB PPMs), rendered here with the Kinect v1's two cameras, and
//! replayed through Debian's fakenect library in place of libfreenect. Needs `--features
//! freenect` (libfreenect-dev) and the detector's models (the mediapipe wheel; see
//! tests/common/detector.rs).
#![cfg(feature = "freenect")]

mod common;

use avatar::io::ground_truth::{self, JointTrack};
use avatar::live::freenect::{mm_to_raw, raw_calibrations, raw_to_mm};
use avatar::synth::scene::StudioScratch;
use avatar::synth::seq::{Filming, MotionSource, SeqOptions, motion_poses};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

const FAKENECT_LIB: &str = "/usr/lib/x86_64-linux-gnu/fakenect";

#[test]
fn a_fakenect_replay_is_tracked_live_and_recorded() {
    let Some((_, models, _)) = common::detector::models() else {
        println!("skipping: no mediapipe==0.10.14 wheel (see tests/common/detector.rs)");
        return;
    };
    assert!(
        Path::new(FAKENECT_LIB).is_dir(),
        "fakenect is part of Debian's libfreenect0.5 ({FAKENECT_LIB})"
    );
    let tmp = tempfile::tempdir().unwrap();
    let dump = tmp.path().join("dump");
    std::fs::create_dir_all(&dump).unwrap();
    let (depth_cal, color_cal) = raw_calibrations();
    let model = avatar::synth::person_model("M1").unwrap();
    let frames = 40;
    let options = SeqOptions {
        frames: Some(frames),
        color_camera: Some(color_cal),
        ..SeqOptions::default()
    };
    let (motion, _) =
        motion_poses(&model, &MotionSource::parse("walk").unwrap(), &options).unwrap();
    let filming = Filming::new(&model, &motion, &depth_cal, &options).unwrap();
    let mut scratch = StudioScratch::default();
    let mut index = String::new();
    let mut truth = Vec::new();
    let mut rendered = Vec::new();
    for i in 0..frames {
        let f = filming.frame(i, &mut scratch);
        let t = 1_300_000_000.0 + i as f64 / 30.0;
        let d = format!("d-{t:.6}-{i}.pgm");
        let r = format!("r-{:.6}-{i}.ppm", t + 0.002);
        let mut pgm = b"P5 640 480 65535\n".to_vec();
        for &mm in &f.depth.mm {
            pgm.extend_from_slice(&mm_to_raw(mm).to_le_bytes());
        }
        std::fs::write(dump.join(&d), pgm).unwrap();
        let mut ppm = std::fs::File::create(dump.join(&r)).unwrap();
        ppm.write_all(b"P6 640 480 255\n").unwrap();
        ppm.write_all(f.color.as_raw()).unwrap();
        writeln!(index, "{d}\n{r}").unwrap();
        truth.push((i as u64, f.joints));
        rendered.push(
            f.depth
                .mm
                .iter()
                .map(|&mm| raw_to_mm(mm_to_raw(mm)))
                .collect::<Vec<f32>>(),
        );
    }
    std::fs::write(dump.join("INDEX.txt"), index).unwrap();
    let truth = JointTrack::from_frames(truth).unwrap();

    let (out, rec) = (tmp.path().join("out"), tmp.path().join("rec"));
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_avatar"))
        .env("FAKENECT_PATH", &dump)
        .env("LD_LIBRARY_PATH", FAKENECT_LIB)
        .args([
            "track",
            "--live",
            "kinect",
            "--model",
            "builtin:M1",
            "--models",
        ])
        .arg(models)
        .args([
            "-o",
            out.to_str().unwrap(),
            "--record",
            rec.to_str().unwrap(),
        ])
        .args([
            "--particles",
            "24",
            "--generations",
            "12",
            "--device",
            "cpu",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let live = &summary["live"];
    let captured = live["captured"].as_u64().unwrap();
    // libfreenect's synchronous wrapper hands over the newest frame of each stream, so a
    // replay loses a few; most come.
    assert!(captured as usize >= frames / 2, "{summary}");
    assert_eq!(live["recorded"].as_u64(), Some(captured), "{summary}");
    assert_eq!(
        live["detector"].as_str(),
        Some("built-in BlazePose"),
        "{summary}"
    );
    assert!(summary["tracked"].as_u64().unwrap() >= 1, "{summary}");

    // Every recorded frame came through fakenect as disparity and back to millimetres as
    // the disparity model says (holes stay holes): it is one of the rendered frames, in order.
    let seq = avatar::io::sequence::Sequence::open(&rec).unwrap();
    assert_eq!(seq.calibration().intrinsics.fx, depth_cal.intrinsics.fx);
    assert!(
        seq.color_calibration().is_some(),
        "colour is its own camera"
    );
    let mut which = Vec::new();
    for k in 0..seq.len() {
        let got = seq.read_depth(k).unwrap();
        let same = |want: &Vec<f32>| {
            let close = want
                .iter()
                .zip(&got.mm)
                .filter(|(w, g)| (*w - *g).abs() <= 1.0)
                .count();
            close as f64 >= 0.999 * want.len() as f64
        };
        let j = rendered
            .iter()
            .position(same)
            .unwrap_or_else(|| panic!("recorded frame {k} is none of the rendered ones"));
        which.push((seq.stems()[k].parse::<u64>().unwrap(), j as u64));
    }
    assert!(which.windows(2).all(|w| w[0].1 < w[1].1), "{which:?}");

    // Scored against the rendering's truth over every frame (dropped ones hold the last
    // pose), each live frame number put back to the frame it showed.
    let mut track = ground_truth::read(&out.join("joints.csv")).unwrap();
    let to_rendered: std::collections::HashMap<u64, u64> = which.into_iter().collect();
    track.frames = track
        .frames
        .into_iter()
        .map(|(f, j)| (to_rendered[&f], j))
        .collect();
    let ev = avatar::eval::compare(&track, &truth).unwrap();
    assert!(ev.delta_mm < 90.0, "{} mm", ev.delta_mm);
    println!(
        "fakenect live: {captured} of {frames} frames, delta {:.1} mm",
        ev.delta_mm
    );
}
