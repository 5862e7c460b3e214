//! The built-in detector: the rewrite of MediaPipe's real models, BlazePose on frames whose
//! joints are known, `avatar track` detecting by itself, and install errors.
//!
//! The model tests need the mediapipe==0.10.14 wheel: `AVATAR_MEDIAPIPE_WHEEL`, or
//! `.ci/tools/mediapipe/*.whl` (which `.ci/run` downloads). Without it they skip, except on CI.

mod common;

use avatar::body::builtin::Preset;
use avatar::body::motion::Procedural;
use avatar::detect::install;
use avatar::detect::{BlazePose, run::detect_sequence};
use avatar::io::openpose;
use avatar::io::sequence::Sequence;
use std::path::Path;

use common::detector::models;

macro_rules! models_or_skip {
    () => {
        match models() {
            Some(m) => m,
            None => {
                println!("skipping: no mediapipe==0.10.14 wheel (see the file's note)");
                return;
            }
        }
    };
}

#[test]
fn the_real_models_are_rewritten_into_plain_graphs_that_match_the_interpreter() {
    let (_, dir, manifest) = models_or_skip!();
    let [det, lm] = &manifest.models[..] else {
        panic!("two models expected: {manifest:?}")
    };
    // Every fp16 weight expanded, every sparse one densified, every DEPTH_TO_SPACE replaced
    // (three ops each), and no op of those kinds left.
    assert_eq!(
        (det.dequantized, det.densified, det.depth_to_space),
        (144, 38, 3)
    );
    assert_eq!(det.ops_out, det.ops_in - 144 - 38 + 2 * 3);
    assert_eq!(
        (lm.dequantized, lm.densified, lm.depth_to_space),
        (192, 0, 0)
    );
    assert_eq!(lm.ops_out, lm.ops_in - 192);
    // fp32 against the interpreter's fp32 kernels: measured 1e-6 (detector), 2e-4 (landmarks,
    // the segmentation output's largest values).
    assert!(det.max_relative_error < 1e-5, "{det:?}");
    assert!(lm.max_relative_error < 1e-3, "{lm:?}");
    assert!(install::installed(dir).is_some());
    BlazePose::load(dir).unwrap();
}

/// Median and share found of the detected shoulders, elbows, wrists, knees and ankles against
/// the exact projections `avatar synth` writes (the points BlazePose and OpenPose both mark).
fn score_against(truth: &Path, found: &Path) -> (f64, f64, usize) {
    let joints = [
        "r_shoulder",
        "r_elbow",
        "r_wrist",
        "l_shoulder",
        "l_elbow",
        "l_wrist",
        "r_knee",
        "r_ankle",
        "l_knee",
        "l_ankle",
    ];
    let mut errors = Vec::new();
    let mut expected = 0;
    let mut frames = 0;
    for e in std::fs::read_dir(truth).unwrap() {
        let p = e.unwrap().path();
        let t = openpose::read(&p).unwrap();
        let d = openpose::read(&found.join(p.file_name().unwrap())).unwrap();
        frames += 1;
        for j in joints {
            let Some(tk) = t.people[0].get(j) else {
                continue;
            };
            expected += 1;
            if let Some(dk) = d
                .people
                .first()
                .and_then(|p| p.get(j))
                .filter(|k| k.confidence >= 0.3)
            {
                errors.push(((dk.x_px - tk.x_px).hypot(dk.y_px - tk.y_px)) as f64);
            }
        }
    }
    let found_share = errors.len() as f64 / expected.max(1) as f64;
    errors.sort_by(f64::total_cmp);
    (
        errors
            .get(errors.len() / 2)
            .copied()
            .unwrap_or(f64::INFINITY),
        found_share,
        frames,
    )
}

#[test]
fn blazepose_finds_the_joints_of_a_synthetic_walk() {
    let (_, dir, _) = models_or_skip!();
    let tmp = tempfile::tempdir().unwrap();
    let seq_dir = tmp.path().join("walk");
    let how = common::tracking::Filming {
        seed: 2,
        clean: true,
        exact_detector: true,
    };
    let person = &common::tracking::bodies(Preset::M1).0;
    common::tracking::write_seq(person, &seq_dir, Procedural::WalkInPlace, 12, how);
    let seq = Sequence::open(&seq_dir).unwrap();
    let model = BlazePose::load(dir).unwrap();
    let out = tmp.path().join("found");
    let summary = detect_sequence(&seq, &model, &out, None, &|_, _| {}).unwrap();
    assert_eq!((summary.frames, summary.detected), (12, 12), "{summary:?}");
    // The person detector ran once a thread's run of frames, not every frame.
    assert!(summary.detector_runs <= 2, "{summary:?}");
    let (median_px, found, frames) = score_against(&seq_dir.join("dnnOut"), &out);
    assert_eq!(frames, 12);
    // Measured 3.0 px (30 frames of the same walk); 8 px is 45 mm on the body at 3 m.
    assert!(median_px < 8.0, "median {median_px:.2} px");
    assert!(found >= 0.95, "found {:.1}%", 100.0 * found);
}

#[test]
fn track_finds_the_joints_itself_when_the_sequence_has_none() {
    let (_, dir, _) = models_or_skip!();
    let tmp = tempfile::tempdir().unwrap();
    let seq_dir = tmp.path().join("walk");
    let how = common::tracking::Filming {
        seed: 3,
        clean: false,
        exact_detector: false,
    };
    let (person, model) = common::tracking::bodies(Preset::M1);
    common::tracking::write_seq(person, &seq_dir, Procedural::WalkInPlace, 6, how);
    std::fs::remove_dir_all(seq_dir.join("dnnOut")).unwrap();
    let model_path = tmp.path().join("m1.tri");
    avatar::io::model::save(&model_path, model).unwrap();
    let out = tmp.path().join("run");
    let args = [
        "track",
        seq_dir.to_str().unwrap(),
        "--model",
        model_path.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--models",
        dir.to_str().unwrap(),
        "--particles",
        "32",
        "--generations",
        "16",
        "--device",
        "cpu",
    ];
    let (stdout, stderr) = common::ok_with_log(&args);
    assert!(stderr.contains("built-in BlazePose"), "{stderr}");
    assert!(stdout.contains("tracked 6 of 6 frames"), "{stdout}");
    assert_eq!(std::fs::read_dir(out.join("dnnOut")).unwrap().count(), 6);
    // The sequence itself is left as it was unless --save-detections says otherwise.
    assert!(!seq_dir.join("dnnOut").exists());
}

#[test]
fn install_errors_name_the_file_and_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let target = tmp.path().join("models");
    let target_s = target.to_str().unwrap();
    let missing = tmp.path().join("nowhere.whl");
    common::fails(
        &[
            "detector",
            "install",
            "--from",
            missing.to_str().unwrap(),
            "--models",
            target_s,
        ],
        "nowhere.whl",
    );
    // A zip without the models (as later mediapipe releases are).
    let zip_path = tmp.path().join("mediapipe-0.10.21-cp311-none.whl");
    {
        let mut zip = zip::ZipWriter::new(std::fs::File::create(&zip_path).unwrap());
        zip.start_file(
            "mediapipe/__init__.py",
            zip::write::SimpleFileOptions::default(),
        )
        .unwrap();
        std::io::Write::write_all(&mut zip, b"").unwrap();
        zip.finish().unwrap();
    }
    let err = common::fails(
        &[
            "detector",
            "install",
            "--from",
            zip_path.to_str().unwrap(),
            "--models",
            target_s,
        ],
        "pose_detection.tflite",
    );
    assert!(err.contains("0.10.14"), "{err}");
    // A folder with neither the wheel nor the models.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    common::fails(
        &[
            "detector",
            "install",
            "--from",
            empty.to_str().unwrap(),
            "--models",
            target_s,
        ],
        "holds neither",
    );
    // Files of the right names that are not models: refused, nothing installed, no leftovers.
    let junk = tmp.path().join("junk");
    std::fs::create_dir(&junk).unwrap();
    std::fs::write(junk.join("pose_detection.tflite"), b"not a flatbuffer").unwrap();
    std::fs::write(junk.join("pose_landmark_full.tflite"), b"not a flatbuffer").unwrap();
    common::fails(
        &[
            "detector",
            "install",
            "--from",
            junk.to_str().unwrap(),
            "--models",
            target_s,
        ],
        "TFLite",
    );
    assert!(!target.exists());
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Detecting without an install says how to install.
    let seq = tmp.path().join("seq");
    common::tracking::write_seq(
        &common::tracking::bodies(Preset::M1).0,
        &seq.join("s"),
        Procedural::WalkInPlace,
        1,
        common::tracking::Filming {
            seed: 1,
            clean: true,
            exact_detector: true,
        },
    );
    common::fails(
        &[
            "detect",
            seq.join("s").to_str().unwrap(),
            "--models",
            target_s,
        ],
        "avatar detector install",
    );
}
