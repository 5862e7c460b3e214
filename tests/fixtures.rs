//! The committed fixtures (`fixtures/README.md`): each is what `pipeline/make-fixtures` makes
//! with the tool itself, so a fixture edited by hand, or a generator that no longer writes the
//! same bytes for the same seed, fails here; and the short sequence tracks with the committed
//! model to a known accuracy.

use std::path::{Path, PathBuf};

mod common;
use common::ok;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// Every file under `dir`, relative to it, sorted.
fn files(dir: &Path) -> Vec<PathBuf> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).expect("a folder") {
            let p = e.expect("an entry").path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push(p.strip_prefix(root).expect("inside").to_path_buf());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// The folder `made` holds the same files as `fixtures/<committed>`, byte for byte.
fn assert_same_files(made: &Path, committed: &str, generator: &str) {
    let dir = fixtures().join(committed);
    let listed = files(&dir);
    assert_eq!(files(made), listed, "the same files");
    assert!(listed.len() >= 13, "{listed:?}");
    for f in &listed {
        let a = std::fs::read(dir.join(f)).unwrap();
        let b = std::fs::read(made.join(f)).unwrap();
        assert!(
            a == b,
            "fixtures/{committed}/{} differs from what {generator} writes",
            f.display()
        );
    }
}

#[test]
fn the_committed_fixtures_are_what_the_generator_makes() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("sequence");
    ok(&[
        "synth",
        "seq",
        "--person",
        "M1",
        "--motion",
        "walk",
        "--frames",
        "3",
        "--seed",
        "1",
        "-o",
        s(&seq),
    ]);
    assert_same_files(&seq, "sequence", "synth seq");
    let scan = tmp.path().join("scan");
    ok(&[
        "synth",
        "scan",
        "--person",
        "M1",
        "--frames",
        "1",
        "--clean",
        "--seed",
        "1",
        "-o",
        s(&scan),
    ]);
    assert_same_files(&scan, "scan", "synth scan");
    let model = tmp.path().join("m1-1200.tri");
    ok(&["decimate", "builtin:M1", "--faces", "1200", "-o", s(&model)]);
    let committed = std::fs::read(fixtures().join("models/m1-1200.tri")).unwrap();
    assert!(
        committed == std::fs::read(&model).unwrap(),
        "fixtures/models/m1-1200.tri differs from what decimate writes"
    );
}

/// Three frames from a standing start: the (re)initialisation and two tracked frames, every
/// truth frame scored. 40 mm is the method's 2-4 cm band with room for a first frame's fit.
#[test]
fn the_fixture_sequence_tracks_with_the_fixture_model_within_40_mm() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let seq = fixtures().join("sequence");
    let model = fixtures().join("models/m1-1200.tri");
    ok(&[
        "track",
        s(&seq),
        "--model",
        s(&model),
        "-o",
        s(&run),
        "--device",
        "cpu",
    ]);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    let delta = summary["delta_mm"].as_f64().expect("delta_mm");
    let coverage = summary["coverage"].as_f64().expect("coverage");
    assert_eq!(summary["tracked"].as_u64(), Some(3), "{summary}");
    assert!(coverage >= 1.0, "coverage {coverage}");
    assert!(delta > 0.0 && delta <= 40.0, "Δ {delta:.1} mm");
}

/// The four views fuse into one closed surface on the true body: its vertices, carried into
/// view 0's camera by the scan's own report, lie on average within 3 mm of the true surface (the
/// 5 mm voxels' half-width; noise-free depth leaves only registration and extraction error).
#[test]
fn the_fixture_scan_closes_into_a_surface_within_3_mm_of_the_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m1.ply");
    let said = ok(&["scan", s(&fixtures().join("scan")), "-o", s(&out)]);
    assert!(
        said.contains("watertight") && !said.contains("NOT"),
        "{said}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("m1.scan.json")).unwrap()).unwrap();
    let m: Vec<f32> = report["avatar_to_view0_camera"]
        .as_array()
        .expect("the scan's frame")
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    let view0_from_avatar = nalgebra::Matrix4::from_row_slice(&m);
    let ours = avatar::io::ply::read(&out).unwrap();
    let truth = avatar::io::ply::read(&fixtures().join("scan/groundTruth.ply")).unwrap();
    let placed: Vec<_> = ours
        .positions
        .iter()
        .map(|p| view0_from_avatar.transform_point(p))
        .collect();
    let d = avatar::mesh::closest::TriangleIndex::of_mesh(&truth).distances(&placed);
    let mean = d.iter().sum::<f32>() / d.len() as f32;
    println!(
        "fixture scan: {} vertices, mean distance to the truth {mean:.2} mm",
        d.len()
    );
    assert!(mean > 0.0 && mean <= 3.0, "mean {mean:.2} mm");
}
