//! `avatar track --resume`: a run killed part-way and resumed writes what a run never stopped
//! writes, a torn last journal line included; a resume against another model or other options,
//! without a journal, or of a live sensor is refused.

mod common;

use avatar::body::builtin::Preset;
use avatar::body::motion::Procedural;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const FRAMES: usize = 14;

/// A short synthetic walk and the tracking model as a file, in a folder of their own.
fn inputs() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let (person, small) = common::tracking::bodies(Preset::M1);
    let seq = dir.path().join("walk");
    let how = common::tracking::Filming {
        seed: 5,
        clean: false,
        exact_detector: false,
    };
    common::tracking::write_seq(person, &seq, Procedural::WalkInPlace, FRAMES, how);
    let model = dir.path().join("m1.tri");
    avatar::io::model::save(&model, small).unwrap();
    (dir, seq, model)
}

fn track_args<'a>(model: &'a str, seq: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "track",
        "--model",
        model,
        seq,
        "-o",
        out,
        "--particles",
        "64",
        "--generations",
        "24",
        "--tile",
        "48x64",
        "--device",
        "cpu",
    ]
}

/// Lines in the journal (the header and one per frame), 0 while there is none.
fn journal_lines(out: &Path) -> usize {
    std::fs::read(out.join("track.journal"))
        .map(|b| b.iter().filter(|&&c| c == b'\n').count())
        .unwrap_or(0)
}

/// Runs `avatar ARGS` and kills it (SIGKILL: nothing runs after it) once `frames` frames are
/// journalled in `out`.
fn kill_after(args: &[&str], out: &Path, frames: usize) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_avatar"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let began = Instant::now();
    while journal_lines(out) < 1 + frames {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be killed"
        );
        assert!(began.elapsed() < Duration::from_secs(120));
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn a_killed_run_resumes_to_the_unbroken_runs_outputs() {
    let (dir, seq, model) = inputs();
    let (seq, model_s) = (seq.to_str().unwrap(), model.to_str().unwrap());
    let whole = dir.path().join("whole");
    common::ok(&track_args(model_s, seq, whole.to_str().unwrap()));
    assert!(
        !whole.join("track.journal").exists(),
        "the journal outlives the run"
    );

    // Killed (SIGKILL: nothing runs after it) once a few frames are journalled.
    let stopped = dir.path().join("stopped");
    let stopped_s = stopped.to_str().unwrap();
    kill_after(&track_args(model_s, seq, stopped_s), &stopped, 4);
    let done = journal_lines(&stopped) - 1;
    assert!(done < FRAMES, "killed after the last frame");
    assert!(!stopped.join("poses.csv").exists());
    // The stop tore the next frame's line half-way.
    let mut journal = std::fs::OpenOptions::new()
        .append(true)
        .open(stopped.join("track.journal"))
        .unwrap();
    std::io::Write::write_all(&mut journal, b"{\"index\":99,\"outcome\":\"trac").unwrap();
    drop(journal);

    // Refused: another model (one vertex moved), other options, a live sensor.
    let mut other = avatar::io::model::load(&model).unwrap();
    other.mesh.positions[0].x += 1.0;
    let other_model = dir.path().join("other.tri");
    avatar::io::model::save(&other_model, &other).unwrap();
    let mut args = track_args(other_model.to_str().unwrap(), seq, stopped_s);
    args.push("--resume");
    let err = common::fails(&args, "track.journal");
    assert!(err.contains("another model"), "{err}");
    let mut args = track_args(model_s, seq, stopped_s);
    args.extend(["--resume", "--seed", "7"]);
    let err = common::fails(&args, "track.journal");
    assert!(err.contains("other tracking options"), "{err}");
    let err = common::fails(
        &[
            "track", "--model", model_s, "--live", "sim", "-o", stopped_s, "--resume",
        ],
        "--resume",
    );
    assert!(err.contains("live"), "{err}");
    let err = common::fails(
        &[
            track_args(model_s, seq, whole.to_str().unwrap()),
            vec!["--resume"],
        ]
        .concat(),
        "nothing to resume",
    );
    assert!(err.contains("track.journal"), "{err}");

    let mut args = track_args(model_s, seq, stopped_s);
    args.push("--resume");
    let stdout = common::ok(&args);
    assert!(
        stdout.contains(&format!("tracked {FRAMES} of {FRAMES} frames")),
        "{stdout}"
    );
    for file in ["poses.csv", "joints.csv"] {
        assert!(
            std::fs::read(whole.join(file)).unwrap() == std::fs::read(stopped.join(file)).unwrap(),
            "{file} differs from the unbroken run's"
        );
    }
    let (mut a, mut b) = (summary(&whole), summary(&stopped));
    assert_eq!(b["resumed_at"], done);
    assert!(a.get("resumed_at").is_none());
    assert!(b["delta_mm"].as_f64().is_some());
    for s in [&mut a, &mut b] {
        let s = s.as_object_mut().unwrap();
        for timing in ["tracking_s", "fps", "resumed_at"] {
            s.remove(timing);
        }
    }
    assert_eq!(a, b);
    assert!(!stopped.join("track.journal").exists());
}

#[test]
fn a_resume_takes_the_detections_the_stopped_run_made() {
    // Without detections in the sequence, the built-in detector writes them into OUT/dnnOut/
    // before the first frame is tracked. Here they are put there as such a run leaves them (the
    // run reading them through --joints, the folder its journal then names) and the run is
    // killed; the resume, with no detector to be found (--models: an empty folder), must take
    // them instead of detecting again.
    let (dir, seq, model) = inputs();
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::rename(seq.join("dnnOut"), out.join("dnnOut")).unwrap();
    let no_models = dir.path().join("no-models");
    std::fs::create_dir_all(&no_models).unwrap();
    let joints = out.join("dnnOut");
    let (seq, model, out_s) = (
        seq.to_str().unwrap(),
        model.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    let mut args = track_args(model, seq, out_s);
    args.extend(["--joints", joints.to_str().unwrap()]);
    kill_after(&args, &out, 3);
    let mut args = track_args(model, seq, out_s);
    args.extend(["--resume", "--models", no_models.to_str().unwrap()]);
    let stdout = common::ok(&args);
    assert!(
        stdout.contains(&format!("tracked {FRAMES} of {FRAMES} frames")),
        "{stdout}"
    );
    assert!(summary(&out)["resumed_at"].as_u64().unwrap() >= 3);
}
