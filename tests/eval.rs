//! `avatar eval` and `avatar::eval`: Δ and A(t) on tracks whose distances are known exactly,
//! frame and joint bookkeeping, the SVG plot, the JSON report, and one clear error line on bad
//! input.

use avatar::body::pose::EVAL_JOINTS;
use avatar::eval::{self, Evaluation};
use avatar::io::ground_truth::{self, JointSet, JointTrack};
use nalgebra::{Point3, Vector3};
use std::path::Path;

/// A plausible body in the camera frame (mm), different in every frame; every coordinate is a
/// multiple of 1/4 so integer offsets stay exact in f32.
fn body(frame: u64) -> JointSet {
    std::array::from_fn(|j| {
        Some(Point3::new(
            -300.0 + 37.5 * j as f32 + 2.25 * frame as f32,
            -600.0 + 100.0 * j as f32,
            2500.0 - 12.25 * frame as f32,
        ))
    })
}

fn truth(frames: std::ops::Range<u64>) -> JointTrack {
    JointTrack::from_frames(frames.map(|f| (f, body(f))).collect()).unwrap()
}

/// `track` with every joint of frame `f` joint `j` moved by `offset(f, j)`.
fn moved(track: &JointTrack, offset: impl Fn(u64, usize) -> Vector3<f32>) -> JointTrack {
    let frames = track
        .frames
        .iter()
        .map(|(f, joints)| {
            let mut out = *joints;
            for (j, p) in out.iter_mut().enumerate() {
                if let Some(p) = p {
                    *p += offset(*f, j);
                }
            }
            (*f, out)
        })
        .collect();
    JointTrack::from_frames(frames).unwrap()
}

fn offset_30_40_0(_: u64, _: usize) -> Vector3<f32> {
    Vector3::new(30.0, 40.0, 0.0)
}

#[test]
fn a_run_equal_to_the_truth_scores_zero() {
    let t = truth(0..20);
    let e = eval::compare(&t, &t).unwrap();
    assert_eq!(e.delta_mm, 0.0);
    assert_eq!(e.accuracy_at(0.0), 1.0);
    assert_eq!(e.distances, 20 * 13);
    assert_eq!(e.frames_matched, 20);
    assert_eq!((e.frames_missing_in_run, e.frames_missing_in_truth), (0, 0));
    assert_eq!(e.curve.len(), 201);
    assert!(e.curve.iter().all(|&(_, a)| a == 1.0));
    for (s, name) in e.per_joint.iter().zip(EVAL_JOINTS) {
        assert_eq!(s.joint, name);
        assert_eq!(s.count, 20);
        assert_eq!([s.mean_mm, s.median_mm, s.p95_mm, s.max_mm], [0.0; 4]);
    }
}

#[test]
fn a_constant_30_40_0_offset_gives_delta_50_exactly() {
    let t = truth(0..30);
    let run = moved(&t, offset_30_40_0);
    let e = eval::compare(&run, &t).unwrap();
    assert_eq!(e.delta_mm, 50.0);
    assert_eq!(e.accuracy_at(49.0), 0.0);
    assert_eq!(e.accuracy_at(49.999), 0.0);
    assert_eq!(e.accuracy_at(50.0), 1.0);
    assert_eq!(e.curve[49], (49.0, 0.0));
    assert_eq!(e.curve[50], (50.0, 1.0));
    assert_eq!(e.curve[200], (200.0, 1.0));
    let [a50, a80, a100, a150] = e.headline();
    assert_eq!([a50, a80, a100, a150].map(|(_, a)| a), [1.0; 4]);
    assert_eq!(a80.0, 80.0);
    for s in &e.per_joint {
        assert_eq!([s.mean_mm, s.median_mm, s.p95_mm, s.max_mm], [50.0; 4]);
    }
    assert!(
        e.summary()
            .starts_with("Δ = 50.0 mm (coverage 100.0 %), A(50) = 100.0 %"),
        "{}",
        e.summary()
    );
}

/// Frame f, joint j lies 10 j + 100 f mm away (along (3, 4, 0)/5): two frames give the 26
/// distances 0, 10, ..., 120 and 100, 110, ..., 220.
#[test]
fn known_mixed_distances_give_exact_mean_accuracy_and_percentiles() {
    let t = truth(0..2);
    let run = moved(&t, |f, j| {
        // (6 k, 8 k, 0) is 10 k long, in whole millimetres, so exact in f32.
        let k = j as f32 + 10.0 * f as f32;
        Vector3::new(6.0 * k, 8.0 * k, 0.0)
    });
    let e = eval::compare(&run, &t).unwrap();
    assert_eq!(e.distances, 26);
    // (0 + ... + 120) + (100 + ... + 220) = 780 + 2080 = 2860, over 26.
    assert!((e.delta_mm - 110.0).abs() < 1e-9, "{}", e.delta_mm);
    assert_eq!(e.accuracy_at(0.0), 1.0 / 26.0);
    assert_eq!(e.accuracy_at(99.0), 10.0 / 26.0);
    assert_eq!(e.accuracy_at(100.0), 12.0 / 26.0);
    assert_eq!(e.accuracy_at(150.0), 19.0 / 26.0);
    assert_eq!(e.accuracy_at(200.0), 24.0 / 26.0);
    assert_eq!(e.accuracy_at(220.0), 1.0);
    assert_eq!(e.accuracy_at(-1.0), 0.0);
    assert_eq!(e.accuracy_at(f64::NAN), 0.0);
    // The curve is the same function at whole millimetres, and never falls.
    for &(t_mm, a) in &e.curve {
        assert_eq!(a, e.accuracy_at(f64::from(t_mm)));
    }
    assert!(e.curve.windows(2).all(|w| w[0].1 <= w[1].1));
    let d = e.distances_mm();
    assert_eq!((d[0], d[25]), (0.0, 220.0));
    // Joint j sees 10 j and 10 j + 100: the median is halfway, p95 at 95 %, the max the far one.
    for (j, s) in e.per_joint.iter().enumerate() {
        let base = 10.0 * j as f64;
        assert_eq!(s.count, 2);
        assert!((s.mean_mm - (base + 50.0)).abs() < 1e-9, "{s:?}");
        assert!((s.median_mm - (base + 50.0)).abs() < 1e-9, "{s:?}");
        assert!((s.p95_mm - (base + 95.0)).abs() < 1e-9, "{s:?}");
        assert!((s.max_mm - (base + 100.0)).abs() < 1e-9, "{s:?}");
    }
}

#[test]
fn percentiles_interpolate_between_ranks() {
    let v = [1.0, 2.0, 3.0, 4.0, 5.0];
    assert_eq!(eval::percentile(&v, 0.5), 3.0);
    assert_eq!(eval::percentile(&v, 0.95), 4.8);
    assert_eq!(eval::percentile(&v, 0.0), 1.0);
    assert_eq!(eval::percentile(&v, 1.0), 5.0);
    assert_eq!(eval::percentile(&[7.0], 0.95), 7.0);
    assert!(eval::percentile(&[], 0.5).is_nan());
}

#[test]
fn unknown_joints_are_skipped_and_counted() {
    let t = truth(0..4);
    let mut run = moved(&t, offset_30_40_0);
    let mut t2 = t.clone();
    // The run loses the right wrist everywhere and the neck in frame 0; the truth loses the
    // left knee in frame 3. The joints it keeps are 50 mm off; a far-off estimate where the
    // truth is unknown must not count.
    for (f, joints) in &mut run.frames {
        joints[3] = None;
        if *f == 0 {
            joints[0] = None;
        }
    }
    for (f, joints) in &mut t2.frames {
        if *f == 3 {
            joints[11] = None;
        }
    }
    if let Some((_, joints)) = run.frames.get_mut(3) {
        joints[11] = Some(Point3::new(1e5, 1e5, 1e5));
    }
    let e = eval::compare(&run, &t2).unwrap();
    // The wrist is never estimated: left out (4 positions). The neck of frame 0 is scored with
    // the run's first neck (frame 1's), 1 held distance: |body(1) + (30, 40, 0) - body(0)|.
    let held_mm = (32.25f64.powi(2) + 40.0f64.powi(2) + 12.25f64.powi(2)).sqrt();
    assert_eq!(e.distances, 4 * 13 - 4 - 1);
    assert_eq!((e.held, e.unscored), (1, 4));
    assert_eq!(e.joints_unknown_in_run, 5);
    assert_eq!(e.joints_unknown_in_truth, 1);
    assert!((e.coverage - 46.0 / 51.0).abs() < 1e-12, "{}", e.coverage);
    let want = (46.0 * 50.0 + held_mm) / 47.0;
    assert!((e.delta_mm - want).abs() < 1e-9, "{} vs {want}", e.delta_mm);
    assert_eq!(e.accuracy_at(50.0), 46.0 / 47.0);
    let wrist = &e.per_joint[3];
    assert_eq!((wrist.joint, wrist.count), ("r_wrist", 0));
    assert!(wrist.mean_mm.is_nan() && wrist.median_mm.is_nan() && wrist.max_mm.is_nan());
    assert_eq!(e.per_joint[0].count, 4);
    assert_eq!(e.per_joint[11].count, 3);
    // NaN spreads become null in JSON, not invalid text.
    let json = serde_json::to_value(&e).unwrap();
    assert!(
        json["per_joint"][3]["mean_mm"].is_null(),
        "{}",
        json["per_joint"][3]
    );
    assert_eq!(json["per_joint"][1]["mean_mm"], 50.0);
}

#[test]
fn frames_pair_by_number_and_the_rest_are_counted() {
    let t = truth(5..15);
    let run = moved(&truth(0..10), offset_30_40_0);
    let e = eval::compare(&run, &t).unwrap();
    assert_eq!(e.frames_matched, 5);
    assert_eq!(e.frames_missing_in_truth, 5);
    assert_eq!(e.frames_missing_in_run, 5);
    // Every truth frame counts: 10..14, which the run stopped before, are scored with its
    // last estimate (frame 9's), k frames of motion behind.
    assert_eq!(e.distances, 10 * 13);
    assert_eq!(e.held, 5 * 13);
    assert!((e.coverage - 0.5).abs() < 1e-12);
    let held = |k: f64| ((30.0 - 2.25 * k).powi(2) + 40.0f64.powi(2) + (12.25 * k).powi(2)).sqrt();
    let want = (5.0 * 50.0 + (1..=5).map(|k| held(k as f64)).sum::<f64>()) / 10.0;
    assert!((e.delta_mm - want).abs() < 1e-9, "{} vs {want}", e.delta_mm);
    assert!(e.delta_mm > 50.0);
}

#[test]
fn a_dropped_frame_counts_as_the_last_estimate() {
    let t = truth(0..10);
    let mut run = t.clone();
    // The run reports nothing for frames 4 and 5: they are scored with frame 3's estimate.
    run.frames.retain(|(f, _)| *f != 4 && *f != 5);
    let e = eval::compare(&run, &t).unwrap();
    assert_eq!((e.distances, e.held), (10 * 13, 2 * 13));
    let held = |k: f64| ((2.25 * k).powi(2) + (12.25 * k).powi(2)).sqrt();
    let want = 13.0 * (held(1.0) + held(2.0)) / 130.0;
    assert!((e.delta_mm - want).abs() < 1e-9, "{} vs {want}", e.delta_mm);
    assert!((e.coverage - 0.8).abs() < 1e-12);
    // Per frame: nothing off where the run reported, the held estimate's error on 4 and 5.
    let per_frame = e.per_frame_mm();
    assert_eq!(per_frame.len(), 10);
    for (f, &d) in per_frame.iter().enumerate() {
        let want = match f {
            4 => held(1.0),
            5 => held(2.0),
            _ => 0.0,
        };
        assert!((d - want).abs() < 1e-9, "frame {f}: {d} vs {want}");
    }
}

#[test]
fn no_common_frame_or_joint_is_an_error() {
    let e = eval::compare(&truth(0..10), &truth(100..110)).unwrap_err();
    let text = format!("{e:#}");
    assert!(text.contains("no frame matches"), "{text}");
    assert!(text.contains("0..9") && text.contains("100..109"), "{text}");
    assert!(eval::compare(&JointTrack::default(), &truth(0..3)).is_err());

    let blank = JointTrack::from_frames(vec![(0, [None; 13]), (1, [None; 13])]).unwrap();
    let e = eval::compare(&blank, &truth(0..2)).unwrap_err();
    assert!(
        format!("{e:#}").contains("no joint of the truth's is estimated anywhere in the run"),
        "{e:#}"
    );
}

/// Tag balance of the SVG (every element closed, in order) and only the five XML entities.
fn assert_well_formed(svg: &str) {
    let mut stack: Vec<String> = Vec::new();
    let mut rest = svg;
    while let Some(open) = rest.find('<') {
        let text = &rest[..open];
        assert!(!text.contains('>'), "stray '>' in text: {text}");
        let close = rest[open..].find('>').expect("unclosed tag") + open;
        let tag = &rest[open + 1..close];
        assert!(!tag.contains('<'), "'<' inside a tag: {tag}");
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(
                stack.pop().as_deref(),
                Some(name.trim()),
                "mismatched </{name}>"
            );
        } else if !tag.ends_with('/') {
            let name = tag.split_whitespace().next().unwrap().to_string();
            stack.push(name);
        }
        rest = &rest[close + 1..];
    }
    assert!(stack.is_empty(), "unclosed: {stack:?}");
    for (i, _) in svg.match_indices('&') {
        let entity = &svg[i..];
        assert!(
            ["&amp;", "&lt;", "&gt;", "&quot;", "&apos;"]
                .iter()
                .any(|e| entity.starts_with(e)),
            "bare '&' at {i}"
        );
    }
}

#[test]
fn the_plot_has_one_curve_per_run_axes_and_escaped_labels() {
    let t = truth(0..10);
    let good = eval::compare(&t, &t).unwrap();
    let off = eval::compare(&moved(&t, offset_30_40_0), &t).unwrap();
    let far = eval::compare(
        &moved(&t, |_, j| Vector3::new(0.0, 0.0, 20.0 * j as f32)),
        &t,
    )
    .unwrap();
    let runs: [(&str, &Evaluation); 3] =
        [("exact", &good), ("<PSO & \"LM\">", &off), ("far", &far)];
    let svg = eval::svg::accuracy_plot(&runs);
    assert!(svg.starts_with("<svg"), "{}", &svg[..40]);
    assert!(svg.trim_end().ends_with("</svg>"));
    assert_eq!(svg.matches("<polyline").count(), 3);
    assert!(svg.contains("&lt;PSO &amp; &quot;LM&quot;&gt;"));
    assert!(!svg.contains("<PSO"));
    assert!(svg.contains("distance threshold t (mm)"));
    assert!(svg.contains("joints within t (%)"));
    assert!(svg.contains("(Δ = 50.0 mm)") && svg.contains("(Δ = 0.0 mm)"));
    for tick in [">0<", ">100<", ">200<"] {
        assert!(svg.contains(tick), "tick {tick}");
    }
    // Distinct colours, one per run.
    let colours: Vec<String> = (0..12).map(eval::svg::colour).collect();
    for (i, a) in colours.iter().enumerate() {
        assert!(
            colours[i + 1..].iter().all(|b| b != a),
            "colour {a} repeats"
        );
    }
    // Each curve has the 201 points of t = 0..200 mm, starting at x of t = 0.
    let first = svg.split("points=\"").nth(1).unwrap();
    let points = first.split('"').next().unwrap();
    assert_eq!(points.split_whitespace().count(), 201);
    assert_well_formed(&svg);
    assert_well_formed(&eval::svg::accuracy_plot(&[]));
    assert_eq!(
        eval::svg::escape("a\u{1}b'"),
        "a b&apos;",
        "control characters XML forbids become spaces"
    );
}

// ---- the command line ----

mod common;
use common::{fails, ok};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A sequence folder with its ground truth and two run folders: `exact` (the truth itself)
/// and `off` (30, 40, 0 mm off on every joint, one frame short).
fn dataset(dir: &Path) {
    let t = truth(0..12);
    ground_truth::write(&dir.join("seq/groundTruth.csv"), &t).unwrap();
    ground_truth::write(&dir.join("exact/joints.csv"), &t).unwrap();
    let mut off = moved(&t, offset_30_40_0);
    off.frames.pop();
    ground_truth::write(&dir.join("off/joints.csv"), &off).unwrap();
}

#[test]
fn cli_two_paths_prints_metrics_and_writes_the_plot_beside_the_run() {
    let dir = tempfile::tempdir().unwrap();
    dataset(dir.path());
    let run = dir.path().join("off/joints.csv");
    let gt = dir.path().join("seq/groundTruth.csv");
    let out = ok(&["eval", s(&run), s(&gt)]);
    // The run lacks the last frame: scored with frame 10's estimate, 50.2 mm off.
    assert!(out.contains("Δ = 50.0 mm"), "{out}");
    assert!(out.contains("coverage 91.7 %"), "{out}");
    assert!(out.contains("A(50) = 91.7 %"), "{out}");
    assert!(
        out.contains("11 in both, 1 only in the truth (scored with the run's last estimate), 0 only in the run"),
        "{out}"
    );
    assert!(out.contains("l_ankle"), "{out}");
    let svg_path = dir.path().join("off/accuracy.svg");
    assert!(
        out.contains(&format!("wrote {}", svg_path.display())),
        "{out}"
    );
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    assert!(svg.starts_with("<svg"));
    assert_eq!(svg.matches("<polyline").count(), 1);
    assert_well_formed(&svg);

    // Folders work as well: joints.csv in the run's, groundTruth.csv in the sequence's.
    let out = ok(&[
        "eval",
        s(&dir.path().join("exact")),
        s(&dir.path().join("seq")),
        "--no-svg",
    ]);
    assert!(out.contains("Δ = 0.0 mm"), "{out}");
    assert!(!dir.path().join("exact/accuracy.svg").exists());
}

#[test]
fn cli_compares_several_runs_on_one_plot_and_in_json() {
    let dir = tempfile::tempdir().unwrap();
    dataset(dir.path());
    let svg_path = dir.path().join("plots/compare.svg");
    let json_path = dir.path().join("metrics.json");
    let out = ok(&[
        "eval",
        s(&dir.path().join("exact")),
        s(&dir.path().join("off/joints.csv")),
        "--truth",
        s(&dir.path().join("seq")),
        "--label",
        "truth <copy>",
        "--label",
        "off & away",
        "--svg",
        s(&svg_path),
        "--json",
        s(&json_path),
    ]);
    // The comparison table lists both runs under their labels.
    assert!(out.contains("A(150)"), "{out}");
    assert!(
        out.lines()
            .any(|l| l.starts_with("truth <copy>") && l.contains("0.0")),
        "{out}"
    );
    assert!(
        out.lines()
            .any(|l| l.starts_with("off & away") && l.contains("50.0")),
        "{out}"
    );

    let svg = std::fs::read_to_string(&svg_path).unwrap();
    assert_eq!(svg.matches("<polyline").count(), 2);
    assert!(svg.contains("truth &lt;copy&gt;") && svg.contains("off &amp; away"));
    assert_well_formed(&svg);

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["label"], "truth <copy>");
    assert_eq!(runs[0]["delta_mm"], 0.0);
    let held_mm = (27.75f64.powi(2) + 40.0f64.powi(2) + 12.25f64.powi(2)).sqrt();
    let delta = runs[1]["delta_mm"].as_f64().unwrap();
    assert!(
        (delta - (11.0 * 50.0 + held_mm) / 12.0).abs() < 1e-9,
        "{delta}"
    );
    assert_eq!(runs[1]["accuracy"]["50"], 11.0 / 12.0);
    assert_eq!(runs[1]["frames_missing_in_run"], 1);
    assert_eq!(runs[1]["held"], 13);
    assert_eq!(runs[1]["per_joint"].as_array().unwrap().len(), 13);
    assert_eq!(runs[1]["per_joint"][12]["joint"], "l_ankle");
    assert_eq!(runs[1]["per_joint"][12]["median_mm"], 50.0);
    let curve = runs[1]["curve"].as_array().unwrap();
    assert_eq!(curve.len(), 201);
    assert_eq!(curve[49][1], 0.0);
    assert_eq!(curve[50][0], 50.0);
    assert_eq!(curve[50][1], 11.0 / 12.0);
    assert_eq!(curve[51][1], 1.0);
    assert!(json["truth"].as_str().unwrap().ends_with("groundTruth.csv"));
}

#[test]
fn cli_bad_input_gives_one_error_line_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    dataset(dir.path());
    let gt = dir.path().join("seq/groundTruth.csv");
    let run = dir.path().join("off/joints.csv");

    let missing = dir.path().join("nowhere/joints.csv");
    fails(&["eval", s(&missing), s(&gt)], "nowhere/joints.csv");
    fails(
        &["eval", s(&run), s(&dir.path().join("no-gt.csv"))],
        "no-gt.csv",
    );

    let bad = dir.path().join("bad.csv");
    let mut text = ground_truth::to_string(&truth(0..3));
    text = text.replacen("\n1;", "\n1;oops", 1);
    std::fs::write(&bad, text).unwrap();
    let e = fails(&["eval", s(&bad), s(&gt)], "bad.csv");
    assert!(e.contains("line 3") && e.contains("oops"), "{e}");

    let headerless = dir.path().join("headerless.csv");
    std::fs::write(&headerless, "0;1;2;3\n").unwrap();
    fails(
        &["eval", s(&run), "--truth", s(&headerless)],
        "headerless.csv",
    );

    let late = dir.path().join("late.csv");
    ground_truth::write(&late, &truth(500..510)).unwrap();
    let e = fails(&["eval", s(&late), s(&gt)], "late.csv");
    assert!(
        e.contains("no frame matches") && e.contains("groundTruth.csv"),
        "{e}"
    );

    fails(&["eval", s(&run)], "--truth");
    fails(&["eval", s(&run), s(&run), s(&gt)], "--truth");
    fails(
        &["eval", s(&run), "--truth", s(&gt), "-l", "a", "-l", "b"],
        "--label",
    );
    // Nothing was written for the failed runs.
    assert!(!dir.path().join("accuracy.svg").exists());
    assert!(!dir.path().join("off/accuracy.svg").exists());
}

#[test]
fn cli_help_explains_the_inputs_with_an_example() {
    let help = ok(&["eval", "--help"]);
    for needle in [
        "--truth",
        "--label",
        "--svg",
        "--json",
        "accuracy.svg",
        "avatar eval out",
    ] {
        assert!(help.contains(needle), "--help lacks {needle}: {help}");
    }
}
