//! The tracker: the objective on frames with a known answer, accuracy on a short synthetic walk,
//! recovery from a wrong start, and runs that survive bad frames.

mod common;

use avatar::body::Model;
use avatar::body::builtin::Preset;
use avatar::body::human::Pose;
use avatar::body::motion::Procedural;
use avatar::body::skinning::Blend;
use avatar::geom::Calibration;
use avatar::io::sequence::Sequence;
use avatar::io::tracker_csv;
use avatar::render::{View, Viewport};
use avatar::track::objective::{CpuScorer, Objective, compare_tile};
use avatar::track::observation::{DepthTarget, PixelClass, lift_joints};
use avatar::track::run::{RunOptions, run};
use avatar::track::{PsoOptions, Score, TrackOptions, Tracker, Weights};
use nalgebra::{Point2, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The person (full resolution, for the data) and the tracking model (decimated).
fn bodies() -> &'static (Model, Model) {
    common::tracking::bodies(Preset::M1)
}

/// A 40-frame synthetic walk of M1 (noise and the simulated detector on), made once.
fn walk() -> &'static (tempfile::TempDir, PathBuf) {
    static W: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    W.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("walk");
        write_seq(&path, Procedural::WalkInPlace, 40, 3, false);
        (dir, path)
    })
}

fn write_seq(path: &Path, motion: Procedural, frames: usize, seed: u64, clean: bool) {
    let how = common::tracking::Filming {
        seed,
        clean,
        exact_detector: false,
    };
    common::tracking::write_seq(&bodies().0, path, motion, frames, how);
}

fn fast_options() -> TrackOptions {
    TrackOptions {
        pso: PsoOptions {
            particles: 64,
            generations: 20,
            ..PsoOptions::default()
        },
        ..TrackOptions::default()
    }
}

fn delta_of(out: &Path, seq: &Path) -> f64 {
    let run = avatar::io::ground_truth::read(&out.join("joints.csv")).unwrap();
    let truth = avatar::io::ground_truth::read(&seq.join("groundTruth.csv")).unwrap();
    avatar::eval::compare(&run, &truth).unwrap().delta_mm
}

fn true_poses(seq: &Path) -> Vec<Pose> {
    common::tracking::true_poses(seq)
}

#[test]
fn compare_tile_sums_each_class_as_documented() {
    let calib = Calibration::default();
    let view = View::zoomed(&calib, Viewport::new(0.0, 0.0, 4.0, 1.0), 4, 1).unwrap();
    let target = DepthTarget {
        view,
        depth_mm: vec![3000.0, 3000.0, 4500.0, 2900.0],
        class: vec![
            PixelClass::Subject,
            PixelClass::Subject,
            PixelClass::Background,
            PixelClass::Floor,
        ],
        subject_pixels: 2,
    };
    // Pixel 0 matches 20 mm off, pixel 1 is left uncovered, pixel 2 covers background, pixel 3
    // sticks out 100 mm in front of the floor.
    let s = compare_tile(&[3020.0, 0.0, 3100.0, 2800.0], &target, 300.0);
    assert_eq!(
        (s.matched, s.observed_only, s.rendered_only, s.rendered),
        (1, 1, 1, 3)
    );
    assert!((s.matched_mm - 20.0).abs() < 1e-6);
    assert!((s.floor_mm - 100.0).abs() < 1e-3);
    let w = Weights::default();
    // (20 + 0.5 * (300 + 100) + 0.5 * 300) / 2 subject pixels.
    let e = s.depth_term_mm(2, &w);
    assert!((e - 185.0).abs() < 1e-3, "{e}");
}

/// One clean frame (no sensor noise) of the arm-raise motion.
fn clean_frame() -> &'static Path {
    static CLEAN: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &CLEAN
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("clean");
            write_seq(&path, Procedural::ArmRaise, 1, 5, true);
            (dir, path)
        })
        .1
}

/// Scores poses against frame 0 of the clean sequence.
fn scores_on_clean_frame(poses: &[Pose]) -> Vec<Score> {
    let path = clean_frame();
    let seq = Sequence::open(path).unwrap();
    let frame = seq.frame(0).unwrap();
    let truth = true_poses(path)[0];
    let (_, small) = bodies();
    let mut scorer = CpuScorer::new(small, Blend::Linear).unwrap();
    let k = seq.calibration().intrinsics;
    let target = common::tracking::target_around(&seq, 0, small, &truth);
    let person = &frame.detections.as_ref().unwrap().people[0];
    let j2: [Option<Point2<f32>>; 13] = avatar::track::observation::person_joints(
        person,
        frame.detections.as_ref().unwrap().layout,
        (1.0, 1.0),
        0.3,
    );
    let j3 = lift_joints(&j2, &frame.depth, &k, Some(truth.root_mm.z), 1200.0);
    let obs = avatar::track::Observation {
        intrinsics: k,
        joints_2d_px: j2,
        joints_3d_mm: j3,
        detected: j2.iter().flatten().count(),
        target,
    };
    let mut objective = Objective::new(&mut scorer, Weights::default());
    let mut out = vec![Score::default(); poses.len()];
    objective.evaluate(poses, &obs, &mut out);
    out
}

#[test]
fn the_true_pose_scores_best_and_hiding_the_body_gains_nothing() {
    let clean = true_poses(clean_frame())[0];
    let mut shifted = clean;
    shifted.root_mm.x += 60.0;
    let mut farther = clean;
    farther.root_mm.z += 800.0;
    let mut elbow = clean;
    elbow.angles[15] -= 0.8; // l_elbow_yaw
    let mut knee = clean;
    knee.angles[23] -= 0.9; // l_knee_pitch
    let mut turned = clean;
    turned.orientation =
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5) * turned.orientation;
    let s = scores_on_clean_frame(&[clean, shifted, farther, elbow, knee, turned]);
    // The decimated model against the full body's clean depth: a few mm.
    assert!(
        s[0].depth_mm < 12.0,
        "E_D at the truth {:.1} mm",
        s[0].depth_mm
    );
    for (name, other) in ["shifted 60 mm", "800 mm farther", "elbow", "knee", "turned"]
        .iter()
        .zip(&s[1..])
    {
        assert!(
            other.total > s[0].total && other.depth_mm > s[0].depth_mm,
            "{name}: {other:?} vs truth {:?}",
            s[0]
        );
    }
    // Farther away the body covers fewer pixels: that must cost, not pay.
    assert!(s[2].depth_mm > 5.0 * s[0].depth_mm, "{:?}", s[2]);
}

#[test]
fn hybrid_tracks_a_walk_within_45_mm_and_beats_joints_only() {
    let (_, seq_path) = walk();
    let seq = Sequence::open(seq_path).unwrap();
    let (_, small) = bodies();
    let out = tempfile::tempdir().unwrap();
    let hybrid = out.path().join("hybrid");
    let s = run(
        &seq,
        small,
        &fast_options(),
        &RunOptions::default(),
        &hybrid,
        &|_, _, _| {},
    )
    .unwrap();
    assert_eq!(s.tracked, 40);
    let joints_only = out.path().join("joints");
    let mut o = fast_options();
    o.weights.w_depth = 0.0;
    run(
        &seq,
        small,
        &o,
        &RunOptions::default(),
        &joints_only,
        &|_, _, _| {},
    )
    .unwrap();
    let (dh, dj) = (
        delta_of(&hybrid, seq_path),
        delta_of(&joints_only, seq_path),
    );
    eprintln!(
        "walk: hybrid {dh:.1} mm, joints only {dj:.1} mm, {:.1} fps",
        s.fps
    );
    assert!(dh <= 45.0, "hybrid Δ {dh:.1} mm");
    assert!(dh < 0.8 * dj, "hybrid {dh:.1} mm vs joints only {dj:.1} mm");
    // The summary is scored by whoever combines tracking with `eval`, as `avatar track` does.
    assert_eq!(s.delta_mm, None);
    let to_score = s.to_score.as_ref().unwrap();
    let d = avatar::eval::compare(&to_score.run, &to_score.truth)
        .unwrap()
        .delta_mm;
    assert!((d - dh).abs() < 1e-3, "{d} vs {dh}");
}

#[test]
fn a_wrong_start_recovers_within_10_frames() {
    let (_, seq_path) = walk();
    let seq = Sequence::open(seq_path).unwrap();
    let truth = true_poses(seq_path);
    let (_, small) = bodies();
    let mut wrong = truth[0];
    wrong.root_mm += Vector3::new(400.0, 0.0, 500.0);
    wrong.orientation =
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 1.6) * wrong.orientation;
    wrong.angles[10] = 1.5;
    wrong.angles[18] = 1.2;
    let options = TrackOptions {
        initial_pose: Some(wrong),
        ..fast_options()
    };
    let mut tracker = Tracker::new(small, seq.calibration().clone(), options).unwrap();
    let gt = seq.ground_truth().unwrap();
    // The start really is wrong: its joints are far from frame 0's.
    let mut scorer = CpuScorer::new(small, Blend::Linear).unwrap();
    let start = avatar::track::DepthScorer::joints(&mut scorer, &wrong);
    let t0 = gt.get(0).unwrap();
    let start_error: f32 = start
        .iter()
        .zip(t0)
        .map(|(p, q)| (p - q.unwrap()).norm())
        .sum::<f32>()
        / 13.0;
    assert!(start_error > 400.0, "start error {start_error:.0} mm");
    let mut errors = Vec::new();
    for i in 0..14 {
        let f = seq.frame(i).unwrap();
        let e = tracker
            .track(&f.depth, f.detections.as_ref(), (1.0, 1.0), i as u64)
            .unwrap()
            .expect("tracked");
        let t = gt.get(i as u64).unwrap();
        errors.push(mean_error_mm(&e.joints, t));
    }
    eprintln!("errors from a wrong start: {errors:.0?}");
    for (i, e) in errors.iter().enumerate().skip(10) {
        assert!(*e < 100.0, "frame {i}: {e:.0} mm");
    }
}

#[test]
fn a_run_survives_a_bad_frame_missing_and_foreign_detections() {
    let (dir, seq_path) = walk_copy("broken");
    // Frame 5: a truncated depth PNG. Frame 8: no detections. Frame 11: a second person far
    // to the side, listed first.
    let d5 = seq_path.join("depth/000005.png");
    let bytes = std::fs::read(&d5).unwrap();
    std::fs::write(&d5, &bytes[..bytes.len() / 3]).unwrap();
    std::fs::remove_file(seq_path.join("dnnOut/000008.json")).unwrap();
    let p11 = seq_path.join("dnnOut/000011.json");
    let mut det = avatar::io::openpose::read(&p11).unwrap();
    let mut other = det.people[0].clone();
    for k in &mut other.keypoints {
        if k.confidence > 0.0 {
            k.x_px = (k.x_px + 250.0).min(639.0);
        }
    }
    det.people.insert(0, other);
    avatar::io::openpose::write(&p11, &det).unwrap();

    let seq = Sequence::open(&seq_path).unwrap();
    let (_, small) = bodies();
    let out = dir.path().join("out");
    let mut options = fast_options();
    options.pso.generations = 12;
    let run_options = RunOptions {
        max_frames: Some(16),
        ..RunOptions::default()
    };
    let s = run(&seq, small, &options, &run_options, &out, &|_, _, _| {}).unwrap();
    assert_eq!(s.frames, 16);
    assert_eq!(s.failed_reads, 1, "{:?}", s.warnings);
    assert_eq!(s.tracked, 15);
    assert!(s.without_detections >= 1);
    assert!(
        s.warnings.iter().any(|w| w.contains("000005")),
        "{:?}",
        s.warnings
    );
    let rows = tracker_csv::read_poses(&out.join("poses.csv")).unwrap();
    assert_eq!(rows.len(), 15);
    assert!(rows.iter().all(|r| r.frame != 5));
    // The foreign person was not followed: frame 11 stays on the subject.
    let truth = seq.ground_truth().unwrap().get(11).unwrap();
    let run_joints = avatar::io::ground_truth::read(&out.join("joints.csv")).unwrap();
    let est = run_joints.get(11).unwrap();
    let d: f32 = est
        .iter()
        .zip(truth)
        .map(|(a, b)| (a.unwrap() - b.unwrap()).norm())
        .sum::<f32>()
        / 13.0;
    assert!(d < 100.0, "frame 11 followed the other person: {d:.0} mm");
}

/// A copy of the walk to damage, in a folder of its own: (the folder, the copy's path).
fn walk_copy(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    copy_dir(&walk().1, &path);
    (dir, path)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        let q = to.join(e.file_name());
        if p.is_dir() {
            copy_dir(&p, &q);
        } else {
            std::fs::copy(&p, &q).unwrap();
        }
    }
}

fn avatar_cmd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_avatar"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn cli_track_writes_poses_joints_summary_and_logs() {
    let (_, seq_path) = walk();
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m1.tri");
    avatar::io::model::save(&model, &bodies().1).unwrap();
    let out = dir.path().join("run");
    let o = avatar_cmd(&[
        "track",
        "--model",
        model.to_str().unwrap(),
        seq_path.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--frames",
        "6",
        "--generations",
        "10",
        "--tile",
        "48x64",
        "--log",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("tracked 6 of 6 frames"), "{stdout}");
    let header = std::fs::read_to_string(out.join("poses.csv")).unwrap();
    let first = header.lines().next().unwrap();
    assert!(
        first.starts_with("frame;x;y;z;qx;qy;qz;qw;neck_roll"),
        "{first}"
    );
    assert_eq!(header.lines().count(), 7);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["tracked"], 6);
    assert_eq!(summary["tile"], "48x64");
    assert!(summary["delta_mm"].as_f64().unwrap() < 150.0);
    let svg = std::fs::read_to_string(out.join("log/000003.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("data:image/") && svg.contains("E_D"));
    assert!(svg.trim_end().ends_with("</svg>"));
}

#[test]
fn cli_track_bad_input_gives_one_clear_error() {
    let (_, seq_path) = walk();
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("plain.ply");
    let mut m = bodies().1.clone();
    m.rig = None;
    avatar::io::model::save(&ply, &m).unwrap();
    let seq = seq_path.to_str().unwrap();
    let out = dir.path().join("o");
    let out = out.to_str().unwrap();
    // The walk without its detections, and an empty --joints folder.
    let bare = dir.path().join("bare");
    copy_dir(seq_path, &bare);
    std::fs::remove_dir_all(bare.join("dnnOut")).unwrap();
    let bare = bare.to_str().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let empty = empty.to_str().unwrap();
    // `track --model MODEL SEQ -o OUT EXTRA...`, and the message each must name.
    let ply = ply.to_str().unwrap();
    let cases: [(&str, &str, &[&str], &str); 7] = [
        (
            "builtin:M1",
            bare,
            &["--models", empty],
            "no 2D joint detections",
        ),
        ("builtin:M1", seq, &["--joints", empty], "holds no .json"),
        (ply, seq, &[], "no skeleton"),
        ("builtin:M1", seq, &["--tile", "big"], "--tile"),
        ("builtin:M1", seq, &["--particles", "1"], "particles"),
        ("builtin:M1", "/nonexistent/seq", &[], "/nonexistent/seq"),
        ("nope.tri", seq, &[], "nope.tri"),
    ];
    for (model, seq, extra, needle) in cases {
        let mut args = vec!["track", "--model", model, seq, "-o", out];
        args.extend_from_slice(extra);
        let o = avatar_cmd(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(
            o.status.code(),
            Some(avatar::error::EXIT_BAD_INPUT),
            "{args:?}: {err}"
        );
        assert!(
            err.contains("error:") && err.contains(needle),
            "{args:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn the_arm_refit_brings_back_an_arm_started_far_off() {
    // One clean frame of the arm raise, started from the truth with the right arm swung and
    // twisted well away: the refit of that arm to its detections alone puts it back in one
    // frame, where the swarm around the wrong arm alone does not get as close.
    let path = clean_frame();
    let seq = Sequence::open(path).unwrap();
    let truth = true_poses(path)[0];
    let (_, small) = bodies();
    let mut wrong = truth;
    wrong.angles[12] = (wrong.angles[12] + std::f32::consts::PI).min(4.0); // r_shoulder_roll
    wrong.angles[13] = (wrong.angles[13] - 1.2).max(-1.8); // r_shoulder_pitch: arm raised
    wrong.angles[16] = 1.5; // r_elbow_yaw: bent
    let gt = seq.ground_truth().unwrap().get(0).unwrap();
    let frame = seq.frame(0).unwrap();
    let arm_error = |refit: bool| -> f32 {
        let options = TrackOptions {
            initial_pose: Some(wrong),
            limb_refit: refit,
            ..fast_options()
        };
        let mut tracker = Tracker::new(small, seq.calibration().clone(), options).unwrap();
        let e = tracker
            .track(&frame.depth, frame.detections.as_ref(), (1.0, 1.0), 0)
            .unwrap()
            .expect("tracked");
        [2usize, 3]
            .iter()
            .map(|&j| (e.joints[j] - gt[j].unwrap()).norm())
            .sum::<f32>()
            / 2.0
    };
    let (with, without) = (arm_error(true), arm_error(false));
    eprintln!("right elbow and wrist: {with:.0} mm with the refit, {without:.0} mm without");
    assert!(with < 60.0, "with the refit {with:.0} mm");
    assert!(
        with < without,
        "{with:.0} mm with vs {without:.0} mm without"
    );
}

#[test]
fn hidden_arm_joints_lose_their_lifted_depth() {
    use avatar::track::observation::drop_hidden_arm_joints;
    use nalgebra::Point3;
    // Previous solution: right shoulder 3200 mm deep (the far side), left 2800 mm.
    let mut previous = [Point3::new(0.0, 0.0, 3000.0); 13];
    previous[1].z = 3200.0;
    previous[4].z = 2800.0;
    let mut lifted = [None; 13];
    lifted[2] = Some(Point3::new(0.0, 0.0, 2900.0)); // r_elbow on the torso: 300 in front
    lifted[3] = Some(Point3::new(0.0, 0.0, 3100.0)); // r_wrist seen: 100 in front
    lifted[5] = Some(Point3::new(0.0, 0.0, 2850.0)); // l_elbow behind its shoulder
    lifted[6] = Some(Point3::new(0.0, 0.0, 2700.0)); // l_wrist 100 in front: seen
    lifted[8] = Some(Point3::new(0.0, 0.0, 2000.0)); // a knee: never touched
    drop_hidden_arm_joints(&mut lifted, &previous, 150.0);
    let kept: Vec<usize> = (0..13).filter(|&j| lifted[j].is_some()).collect();
    assert_eq!(kept, vec![3, 5, 6, 8]);
    // Farther in front than the torso's surface can read (the near shoulder at 2800, less
    // TORSO_FRONT_MM): the arm itself, reaching towards the camera, whichever arm it is.
    let front = 2800.0 - avatar::track::observation::TORSO_FRONT_MM;
    let mut lifted = [None; 13];
    lifted[2] = Some(Point3::new(0.0, 0.0, front - 10.0)); // r_elbow: kept
    lifted[3] = Some(Point3::new(0.0, 0.0, front + 10.0)); // r_wrist on the torso: dropped
    lifted[6] = Some(Point3::new(0.0, 0.0, 2500.0)); // l_wrist 300 in front: kept
    drop_hidden_arm_joints(&mut lifted, &previous, 150.0);
    let kept: Vec<usize> = (0..13).filter(|&j| lifted[j].is_some()).collect();
    assert_eq!(kept, vec![2, 6]);
}

#[test]
fn a_limb_counts_as_unseen_only_when_it_has_left_the_image_at_its_border() {
    use avatar::track::tracker::unseen_limbs;
    let (w, h) = (640, 480);
    // Previous solution: the body at the left border, the left leg (hip 10, knee 11, ankle 12)
    // outside the image; the left arm (shoulder 4, elbow 5, wrist 6) outside too but its
    // shoulder 200 px inside (a wrong solution, not a limb that left the picture).
    let mut reference = [Some(Point2::new(100.0, 200.0)); 13];
    reference[10] = Some(Point2::new(20.0, 250.0));
    reference[11] = Some(Point2::new(-15.0, 320.0));
    reference[12] = Some(Point2::new(-30.0, 400.0));
    reference[4] = Some(Point2::new(200.0, 150.0));
    reference[5] = Some(Point2::new(-10.0, 200.0));
    reference[6] = Some(Point2::new(-40.0, 220.0));
    let none = [None; 13];
    let u = unseen_limbs(&none, Some(&reference), w, h);
    assert_eq!(u, [false, false, false, false, true, false]);
    // A detected ankle: the leg is seen after all.
    let mut detected = none;
    detected[12] = Some(Point2::new(2.0, 400.0));
    assert!(!unseen_limbs(&detected, Some(&reference), w, h)[4]);
    // Nothing to compare with on a first frame.
    assert_eq!(unseen_limbs(&none, None, w, h), [false; 6]);
}

/// A quarter-turned M1 (the turn in place at 1.5 s), noise and the simulated detector on.
fn side_on() -> &'static (tempfile::TempDir, PathBuf) {
    static S: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    S.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("turn");
        write_seq(&path, Procedural::TurnInPlace, 56, 5, false);
        (dir, path)
    })
}

/// Tracks frame `i` of `seq` once from `options` (whose `initial_pose` is the track so far),
/// after the loss test has flagged that track: the mean joint error (mm) against the truth and
/// whether the frame re-initialised.
/// The side-on sequence opened, with its true poses.
fn side_on_with_truth() -> (Sequence, Vec<Pose>) {
    let (_, path) = side_on();
    (Sequence::open(path).unwrap(), true_poses(path))
}

fn track_flagged(seq: &Sequence, i: usize, options: TrackOptions) -> (f32, bool) {
    let (_, small) = bodies();
    let frame = seq.frame(i).unwrap();
    let mut tracker = Tracker::new(small, seq.calibration().clone(), options).unwrap();
    tracker.lose_track();
    let e = tracker
        .track(
            &frame.depth,
            frame.detections.as_ref(),
            (1.0, 1.0),
            i as u64,
        )
        .unwrap()
        .expect("tracked");
    let t = seq.ground_truth().unwrap().get(i as u64).unwrap();
    (mean_error_mm(&e.joints, t), e.initialised)
}

/// The mean distance (mm) of a frame's 13 estimated joints from the truth's.
fn mean_error_mm(
    joints: &[nalgebra::Point3<f32>; 13],
    truth: &[Option<nalgebra::Point3<f32>>],
) -> f32 {
    joints
        .iter()
        .zip(truth)
        .map(|(p, q)| (p - q.unwrap()).norm())
        .sum::<f32>()
        / 13.0
}

#[test]
fn a_reinitialisation_after_a_loss_keeps_the_torso_the_track_had() {
    // A side-on person whose solution has the torso right and the right arm swung far off, then
    // declared lost. The root guessed from side-on detections is often a quarter turn off (the
    // far shoulder and hip lift onto the near side's surface); the re-initialisation that lets
    // the lost solution's own root compete keeps the torso, the plain restart does not always.
    let (seq, truth) = side_on_with_truth();
    let (mut kept, mut plain) = (Vec::new(), Vec::new());
    for i in [40usize, 45, 50, 55] {
        let mut lost = truth[i];
        lost.angles[12] = (lost.angles[12] + std::f32::consts::PI).min(4.0); // r_shoulder_roll
        lost.angles[13] = (lost.angles[13] - 1.2).max(-1.8); // r_shoulder_pitch
        lost.angles[16] = 1.5; // r_elbow_yaw
        let error = |keep: bool| -> f32 {
            let options = TrackOptions {
                initial_pose: Some(lost),
                reinit_keeps_track: keep,
                // The re-initialisation itself, not its competition with the lost track, and
                // from the image-led fit alone: the fit led by the lifted joints (on by
                // default) also mends the quarter turn, and the plain restart with it measured
                // [21, 21, 17, 33] mm here.
                reinit_competes: false,
                init_depth_fit: false,
                ..fast_options()
            };
            let (mm, initialised) = track_flagged(&seq, i, options);
            assert!(initialised, "frame {i} did not re-initialise");
            mm
        };
        kept.push(error(true));
        plain.push(error(false));
    }
    eprintln!(
        "re-initialised side-on: {kept:.0?} mm keeping the track's root, {plain:.0?} mm from the detections"
    );
    for (e, i) in kept.iter().zip([40, 45, 50, 55]) {
        assert!(*e < 40.0, "frame {i}: {e:.0} mm");
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(
        mean(&kept) < 0.75 * mean(&plain),
        "{:.1} mm keeping vs {:.1} mm from the detections",
        mean(&kept),
        mean(&plain)
    );
}

#[test]
fn a_reinitialisation_is_kept_only_when_it_explains_the_frame_better() {
    // A right track (the true pose of the frame before) that the loss test has flagged, as
    // noisy detections make it do: restarted from the side-on person's detections alone the
    // body is often turned a quarter turn (the test above); competing with the continued
    // track, the restart is dropped and the pose stays right.
    let (seq, truth) = side_on_with_truth();
    let (mut competing, mut plain) = (Vec::new(), Vec::new());
    let frames = [40usize, 45, 50, 55];
    for i in frames {
        let run = |competes: bool| {
            let options = TrackOptions {
                initial_pose: Some(truth[i - 1]),
                reinit_keeps_track: false,
                reinit_competes: competes,
                ..fast_options()
            };
            track_flagged(&seq, i, options)
        };
        competing.push(run(true));
        plain.push(run(false));
    }
    eprintln!("flagged right track: {competing:.0?} competing, {plain:.0?} restarted");
    for ((mm, _), i) in competing.iter().zip(frames) {
        assert!(*mm < 40.0, "frame {i}: {mm:.0} mm");
    }
    // Where the restart is worse it was not kept.
    for (((c, init), (p, _)), i) in competing.iter().zip(&plain).zip(frames) {
        if *p > c + 20.0 {
            assert!(
                !init,
                "frame {i}: kept a restart {p:.0} mm off over the track"
            );
        }
    }
    let mean = |v: &[(f32, bool)]| v.iter().map(|x| x.0).sum::<f32>() / v.len() as f32;
    assert!(
        mean(&competing) <= mean(&plain),
        "{:.1} mm competing vs {:.1} mm restarted",
        mean(&competing),
        mean(&plain)
    );
}

#[test]
fn a_frame_with_the_arms_detections_swapped_is_put_back() {
    // Frames 20 and 21 of the walk with the two arms' detections exchanged (BODY_25 2-4 and
    // 5-7), as the simulated detector and BlazePose do now and then: they are found against the
    // track and put back, and the arms stay where they are. (Facing the camera, as here, the
    // depth term mostly holds the arms even when the swap is taken as labelled; seen from the
    // side at three quarters, on the validation walk, it threw a wrist 460 mm across.)
    let (dir, seq_path) = walk_copy("swapped");
    let swapped = [20u64, 21];
    for f in swapped {
        let p = seq_path.join(format!("dnnOut/{f:06}.json"));
        let mut det = avatar::io::openpose::read(&p).unwrap();
        for k in 0..3 {
            det.people[0].keypoints.swap(2 + k, 5 + k);
        }
        avatar::io::openpose::write(&p, &det).unwrap();
    }
    let seq = Sequence::open(&seq_path).unwrap();
    let truth = seq.ground_truth().unwrap();
    let run_options = RunOptions {
        max_frames: Some(24),
        ..RunOptions::default()
    };
    let (s, joints) = run_small(&seq, &run_options, &dir.path().join("out"));
    // The worst wrist error (mm) over the swapped frames and the one after.
    let worst = (20u64..23)
        .flat_map(|f| {
            let (est, t) = (joints.get(f).unwrap(), truth.get(f).unwrap());
            [3usize, 6].map(|j| (est[j].unwrap() - t[j].unwrap()).norm())
        })
        .fold(0.0f32, f32::max);
    eprintln!(
        "arms swapped in frames 20-21: worst wrist {worst:.0} mm; put back in frames {:?}",
        s.unswapped_frames
    );
    // The walk's own detections swap the arms in frame 1 (the simulated detector's 1%).
    for f in [1u64, 20, 21] {
        assert!(s.unswapped_frames.contains(&f), "{:?}", s.unswapped_frames);
    }
    assert!(s.unswapped_frames.len() <= 4, "{:?}", s.unswapped_frames);
    assert!(worst < 100.0, "worst wrist {worst:.0} mm");
}

/// `seq` tracked with the small model at the fast budget into `out`: the summary and the joints
/// it wrote.
fn run_small(
    seq: &Sequence,
    run_options: &RunOptions,
    out: &Path,
) -> (
    avatar::track::run::RunSummary,
    avatar::io::ground_truth::JointTrack,
) {
    let (_, small) = bodies();
    let s = run(seq, small, &fast_options(), run_options, out, &|_, _, _| {}).unwrap();
    let joints = avatar::io::ground_truth::read(&out.join("joints.csv")).unwrap();
    (s, joints)
}

#[test]
fn a_wrong_pose_forced_mid_walk_is_left_within_ten_frames() {
    // The soak run's hook (`--force-wrong-pose`): before frame 12 the track is replaced by the
    // body turned a quarter and moved 400 mm sideways. The loss test and the re-initialisation
    // must bring it back to the walk's own accuracy within 10 frames, and the summary says
    // where it was forced.
    let seq = Sequence::open(&walk().1).unwrap();
    let truth = seq.ground_truth().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let run_options = RunOptions {
        max_frames: Some(30),
        wrong_pose_at: vec![12],
        ..RunOptions::default()
    };
    let (s, joints) = run_small(&seq, &run_options, &dir.path().join("out"));
    assert_eq!(s.forced_wrong_pose_frames, vec![12]);
    assert_eq!(s.tracked, 30);
    let error = |f: u64| {
        let (est, t) = (joints.get(f).unwrap(), truth.get(f).unwrap());
        let d: Vec<f32> = est
            .iter()
            .zip(t)
            .filter_map(|(e, t)| Some((e.as_ref()? - t.as_ref()?).norm()))
            .collect();
        d.iter().sum::<f32>() / d.len() as f32
    };
    let before = (4u64..12).map(error).fold(0.0f32, f32::max);
    let after: Vec<f32> = (12u64..30).map(error).collect();
    eprintln!("worst error before {before:.0} mm; from the forced frame on {after:.0?}");
    // The forced frame itself ends far off (150 mm here: its swarm starts from the wrong pose).
    let back = after
        .iter()
        .position(|&e| e < 60.0)
        .expect("never recovered");
    assert!(back <= 10, "back within 60 mm only {back} frames after");
    let settled = after[back..].iter().fold(0.0f32, |a, &b| a.max(b));
    assert!(
        settled < before.max(40.0) + 30.0,
        "after recovering, up to {settled:.0} mm (before: {before:.0})"
    );
}

#[test]
fn an_arm_reaching_to_the_camera_starts_in_front_of_the_body() {
    // A frame of M1 with the right forearm bent towards the camera (the wrist 180 mm in front
    // of its shoulder) and its detected wrist on the silhouette's edge, where the window under
    // it reads the chest (V1's first frame): the lifted depth cannot pick the branch, and a
    // start from the detections can put the forearm as far behind the body, which projects
    // alike. Trying each arm mirrored in depth about its shoulder keeps every start in front.
    let (person, small) = bodies();
    let mut truth = common::tracking::first_pose(person, Procedural::WalkInPlace);
    truth.angles[13] = 1.0; // r_shoulder_pitch: the upper arm down at the side
    truth.angles[16] = 1.0; // r_elbow_yaw: the forearm forward
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reach");
    let how = common::tracking::Filming {
        seed: 3,
        clean: false,
        exact_detector: false,
    };
    common::tracking::write_poses(person, &path, vec![truth], how);
    let seq = Sequence::open(&path).unwrap();
    let gt = seq.ground_truth().unwrap().get(0).unwrap();
    let (shoulder, wrist) = (gt[1].unwrap(), gt[3].unwrap());
    assert!(shoulder.z - wrist.z > 150.0, "{shoulder} {wrist}");
    let mut frame = seq.frame(0).unwrap();
    let w_px = seq.calibration().intrinsics.project(&wrist).unwrap();
    let width = frame.depth.width as usize;
    for v in (w_px.y as usize - 5)..=(w_px.y as usize + 5) {
        for u in (w_px.x as usize - 5)..=(w_px.x as usize + 5) {
            frame.depth.mm[v * width + u] = shoulder.z + 80.0;
        }
    }
    let arm_error = |mirror: bool, seed: u64| -> f32 {
        let options = TrackOptions {
            mirror_arms: mirror,
            ..fast_options()
        };
        let mut tracker = Tracker::new(small, seq.calibration().clone(), options).unwrap();
        let e = tracker
            .track(&frame.depth, frame.detections.as_ref(), (1.0, 1.0), seed)
            .unwrap()
            .expect("tracked");
        [2usize, 3]
            .iter()
            .map(|&j| (e.joints[j] - gt[j].unwrap()).norm())
            .sum::<f32>()
            / 2.0
    };
    let with: Vec<f32> = (0..6).map(|s| arm_error(true, s)).collect();
    let without: Vec<f32> = (0..6).map(|s| arm_error(false, s)).collect();
    eprintln!("right elbow and wrist, six seeds: {with:.0?} mm mirrored, {without:.0?} mm without");
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    let worst = with.iter().copied().fold(0.0f32, f32::max);
    // Measured: worst 90 mm with (the forearm in front), 187 without (behind).
    assert!(worst < 120.0, "worst start {worst:.0} mm: {with:.0?}");
    assert!(mean(&with) < mean(&without), "{with:.0?} vs {without:.0?}");
}

/// Fresh starts on four side-on frames of the turn with one limb pair's detections exchanged
/// (BODY_25 keypoints `right..right+3` with `left..left+3`), each frame's mean joint error (mm)
/// trying both labellings and as labelled; asserts the first under 60 mm each and better on
/// average.
fn swapped_start_errors(what: &str, right: usize, left: usize) {
    let (seq, _) = side_on_with_truth();
    let (_, small) = bodies();
    let error = |i: usize, swapped_start: bool| -> f32 {
        let mut frame = seq.frame(i).unwrap();
        let det = frame.detections.as_mut().expect("detections");
        for k in 0..3 {
            det.people[0].keypoints.swap(right + k, left + k);
        }
        let options = TrackOptions {
            swapped_start,
            ..fast_options()
        };
        let mut tracker = Tracker::new(small, seq.calibration().clone(), options).unwrap();
        let e = tracker
            .track(
                &frame.depth,
                frame.detections.as_ref(),
                (1.0, 1.0),
                i as u64,
            )
            .unwrap()
            .expect("tracked");
        let t = seq.ground_truth().unwrap().get(i as u64).unwrap();
        mean_error_mm(&e.joints, t)
    };
    let frames = [40usize, 45, 50, 55];
    let with: Vec<f32> = frames.iter().map(|&i| error(i, true)).collect();
    let without: Vec<f32> = frames.iter().map(|&i| error(i, false)).collect();
    eprintln!(
        "{what} swapped at the start: {with:.0?} mm trying both labellings, {without:.0?} mm as labelled"
    );
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    for (e, i) in with.iter().zip(frames) {
        assert!(*e < 60.0, "{what}, frame {i}: {e:.0} mm");
    }
    assert!(
        mean(&with) < mean(&without),
        "{what}: {with:.0?} vs {without:.0?}"
    );
}

#[test]
fn a_first_frame_with_the_arms_detections_swapped_starts_the_right_way_round() {
    // The arms' detections exchanged (BODY_25 2-4 and 5-7), as the simulated detector did in
    // unseen u5's first frame: a fresh start has no track to tell the swap from, and taken as
    // labelled it turns the upper body round on a right pelvis. Also starting from the arms
    // exchanged back, and keeping the start that explains the frame better, puts them where
    // they are.
    swapped_start_errors("arms", 2, 5);
}

#[test]
fn a_first_frame_with_the_legs_detections_swapped_starts_the_right_way_round() {
    // The legs' detections exchanged (BODY_25 9-11 and 12-14): a side-on person's legs overlap
    // in the image, a detector mixes them up, and taken as labelled the start crosses them and
    // turns the pelvis.
    swapped_start_errors("legs", 9, 12);
}
