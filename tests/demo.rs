//! `avatar demo`: the chain runs end to end on the built-in person with figures in range, the
//! report is a self-contained page that a real browser renders with every image drawn, and a
//! failing stage stops the demo with its error and leaves the report of the stages before it.

mod common;

use common::{avatar, fails};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Small settings, so the whole chain takes seconds: fewer scan frames, a short sequence, a
/// smaller swarm.
const QUICK: [&str; 10] = [
    "--scan-frames",
    "4",
    "--frames",
    "40",
    "--particles",
    "32",
    "--generations",
    "24",
    "--strip",
    "3",
];

fn number_after(text: &str, key: &str) -> f64 {
    let at = text
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} not in:\n{text}"));
    let rest = &text[at + key.len()..];
    let num: String = rest
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.')
        .collect();
    num.parse()
        .unwrap_or_else(|_| panic!("no number after {key:?}: {rest:.40}"))
}

#[test]
fn demo_runs_every_stage_and_writes_a_report_a_browser_renders() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let out_s = out.to_str().unwrap();
    let mut args = vec!["demo", "-o", out_s];
    args.extend(QUICK);
    let o = avatar(&args);
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{stdout}\n{stderr}");

    // Every stage said what it made; the figures are those of a working pipeline.
    for stage in [
        "synth scan:",
        "scan:",
        "rig:",
        "decimate:",
        "synth seq:",
        "track:",
        "eval:",
    ] {
        assert!(stdout.contains(stage), "no line for {stage}\n{stdout}");
    }
    let chamfer = number_after(&stdout, "Chamfer");
    assert!(chamfer < 3.0, "scan Chamfer {chamfer} mm\n{stdout}");
    let joints_mean = number_after(&stdout, "joints");
    let joints_worst = number_after(&stdout, "mm mean,");
    assert!(
        joints_mean <= 8.0 && joints_worst <= 20.0,
        "rig joints {joints_mean} / {joints_worst} mm\n{stdout}"
    );
    let triangles = number_after(&stdout, "->");
    assert!(
        (1100.0..=1200.0).contains(&triangles),
        "decimated to {triangles}\n{stdout}"
    );
    let delta = number_after(&stdout, "Δ =");
    assert!(delta < 60.0, "demo Δ {delta} mm\n{stdout}");
    let report = out.join("report.html");
    assert!(
        stdout.contains(&format!("report: {}", report.display())),
        "{stdout}"
    );

    // The files of each stage, as the subcommands write them.
    for f in [
        "scan/view3",
        "person.ply",
        "person.scan.json",
        "person.glb",
        "person.joints.csv",
        "person.tri",
        "seq/groundTruth.csv",
        "track/joints.csv",
        "track/summary.json",
        "accuracy.svg",
        "motion.bvh",
        "motion.glb",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // The motion as `avatar export` writes it, linked from the report, and a valid glTF.
    let motion = avatar::io::bvh::read(&out.join("motion.bvh")).unwrap();
    assert!(motion.joint_index("LeftForeArm").is_some());
    if let Some(report) = common::gltf::validate(&out.join("motion.glb")) {
        assert_eq!(report["issues"]["numErrors"], 0, "{report}");
        assert_eq!(report["info"]["animationCount"], 1, "{report}");
    }
    let model = avatar::io::model::load(&out.join("person.tri")).unwrap();
    assert!(model.rig.is_some());

    // One self-contained page: every stage's section, nothing fetched from elsewhere.
    let html = std::fs::read_to_string(&report).unwrap();
    for id in ["scan", "rig", "decimate", "track", "eval"] {
        assert!(html.contains(&format!("<section id=\"{id}\"")), "{id}");
    }
    assert!(
        !html.contains("src=\"http"),
        "the report fetches from the network"
    );
    assert!(html.contains("id=\"delta\""));
    assert!(html.contains("href=\"motion.bvh\"") && html.contains("href=\"motion.glb\""));
    assert!(!html.contains("id=\"failure\""));
    check_in_browser(
        &report,
        dir.path(),
        &["scan", "rig", "decimate", "track", "eval"],
    );
}

#[test]
fn a_failing_stage_stops_the_demo_and_keeps_the_report_of_the_stages_that_ran() {
    let dir = tempfile::tempdir().unwrap();
    let bvh = dir.path().join("broken.bvh");
    std::fs::write(&bvh, "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n").unwrap();
    let out = dir.path().join("demo");
    let mut args = vec![
        "demo",
        "-o",
        out.to_str().unwrap(),
        "--motion",
        bvh.to_str().unwrap(),
    ];
    args.extend(QUICK);
    let err = fails(&args, "broken.bvh");
    assert!(err.contains("synth seq"), "{err}");
    assert!(err.contains("report.html"), "{err}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("id=\"failure\""));
    for id in ["scan", "rig", "decimate"] {
        assert!(html.contains(&format!("<section id=\"{id}\"")), "{id}");
    }
    assert!(!html.contains("<section id=\"track\""));
    assert!(out.join("person.tri").exists());
}

#[test]
fn demo_refuses_bad_options_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("keep.txt"), "mine").unwrap();
    let d = dir.path().to_str().unwrap();
    fails(&["demo", "-o", d], "holds files");
    fails(
        &["demo", "-o", &format!("{d}/new"), "--motion", "moonwalk"],
        "moonwalk",
    );
    fails(
        &["demo", "-o", &format!("{d}/new"), "--motion", "missing.bvh"],
        "missing.bvh",
    );
    fails(
        &["demo", "-o", &format!("{d}/new"), "--frames", "1"],
        "--frames",
    );
    assert!(!dir.path().join("new").exists());
}

// ---------------------------------------------------------------------------------------------
// The browser check: headless Chromium through playwright-core (installed by .ci/run).
// ---------------------------------------------------------------------------------------------

struct Browser {
    chromium: PathBuf,
    playwright: PathBuf,
}

fn browser() -> Option<Browser> {
    let chromium = std::env::var_os("AVATAR_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    let playwright = std::env::var_os("AVATAR_PLAYWRIGHT_CORE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/tools/node_modules/playwright-core")
        });
    let playwright = std::path::absolute(&playwright).ok()?;
    let node_runs = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    (chromium.exists() && playwright.exists() && node_runs).then_some(Browser {
        chromium,
        playwright,
    })
}

/// Share of pixels that differ clearly from the image's most common colour.
fn non_background_share(png: &Path) -> f64 {
    let img = image::open(png).unwrap().to_rgb8();
    let mut counts = std::collections::HashMap::new();
    for p in img.pixels() {
        *counts.entry(p.0).or_insert(0usize) += 1;
    }
    let (bg, _) = counts.iter().max_by_key(|(_, n)| **n).unwrap();
    let differing = img
        .pixels()
        .filter(|p| (0..3).any(|k| (p.0[k] as i32 - bg[k] as i32).abs() > 24))
        .count();
    differing as f64 / (img.width() * img.height()).max(1) as f64
}

fn check_in_browser(report: &Path, scratch: &Path, sections: &[&str]) {
    let Some(b) = browser() else {
        if std::env::var_os("CI").is_some() {
            panic!(
                "the browser check is required on CI: apt-get install chromium and npm install \
                 --prefix .ci/tools playwright-core (or set AVATAR_CHROMIUM / \
                 AVATAR_PLAYWRIGHT_CORE)"
            );
        }
        println!("skipping the browser check: no /usr/bin/chromium or playwright-core");
        return;
    };
    let shots = scratch.join("shots");
    std::fs::create_dir_all(&shots).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/check-report.cjs");
    let out = Command::new("node")
        .arg(&script)
        .arg(&b.playwright)
        .arg(&b.chromium)
        .arg(report)
        .arg(&shots)
        .output()
        .expect("run node");
    assert!(
        out.status.success(),
        "browser check: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_slice(&out.stdout).expect("the check prints JSON");
    let errors = r["errors"].as_array().unwrap();
    assert!(errors.is_empty(), "the page has errors: {errors:?}");
    let found: Vec<&str> = r["sections"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for s in sections {
        assert!(found.contains(s), "section {s} not rendered: {found:?}");
    }
    let images = r["images"].as_array().unwrap();
    assert!(images.len() >= 10, "only {} images", images.len());
    for img in images {
        assert!(
            img["complete"].as_bool() == Some(true) && img["width"].as_u64().unwrap_or(0) > 0,
            "image not drawn: {img}"
        );
    }
    for shot in r["shots"].as_array().unwrap() {
        let path = PathBuf::from(shot.as_str().unwrap());
        let share = non_background_share(&path);
        assert!(share > 0.02, "{}: blank ({share:.3})", path.display());
    }
    let text = r["text"].as_str().unwrap_or_default();
    assert!(text.contains("Δ ="), "no Δ on the page");
}
