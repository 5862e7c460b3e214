//! `avatar rig`: built-in persons as scans with known joints and weights, rigged with another
//! person's template: joint placement, weights, posed surfaces, the CLI's outputs and bad input.
//! `bench_presets` (ignored; `pipeline/bench-rig`) gives the figures of `docs/rig.md`.

mod common;

use avatar::body::builtin::{BodyField, Preset, Style};
use avatar::body::human::{JOINT_NAMES, Pose, PoseMap};
use avatar::body::pose::{ANGLE_LIMITS, ANGLE_NAMES, EVAL_JOINTS};
use avatar::body::skinning::{Blend, Skinner};
use avatar::body::{Model, Rig};
use avatar::mesh::Mesh;
use avatar::mesh::closest::TriangleIndex;
use avatar::models::{BuildBody, BuildOptions};
use avatar::rig::{RigOptions, Rigged, Template, rig};
use common::{fails, ok_with_log as run_ok};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::time::Instant;

/// A preset's body meshed differently from any template's (another grid step, no or another
/// decimation), without its rig, and the true rigged body: what a perfect scanner would give.
fn scan_of(p: Preset, grid_mm: f32) -> (Mesh, Model) {
    let field = BodyField::new(&p.shape(), Style::Smooth).unwrap();
    let scan = field
        .build(&BuildOptions {
            grid_mm,
            triangles: None,
        })
        .unwrap()
        .mesh;
    let truth = field.build(&BuildOptions::default()).unwrap();
    (scan, truth)
}

fn eval_truth(p: Preset) -> Vec<Point3<f32>> {
    let j = p.shape().joint_positions();
    EVAL_JOINTS
        .iter()
        .map(|n| j[JOINT_NAMES.iter().position(|m| m == n).unwrap()])
        .collect()
}

fn truth_eval(model: &Model) -> Vec<Point3<f32>> {
    let sk = &model.rig.as_ref().unwrap().skeleton;
    let rest = sk.rest_positions();
    EVAL_JOINTS
        .iter()
        .map(|n| rest[sk.find(n).unwrap()])
        .collect()
}

/// Seeded poses, every angle uniform within its Table 5.1 range.
fn random_poses(n: usize, seed: u64) -> Vec<[f32; 29]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| ANGLE_LIMITS.map(|(lo, hi)| rng.random_range(lo..=hi)))
        .collect()
}

/// The model's vertices under `angles`, its pelvis kept where it is (dual-quaternion skinning).
fn posed(model: &Model, angles: &[f32; 29]) -> Vec<Point3<f32>> {
    let rig: &Rig = model.rig.as_ref().unwrap();
    let map = PoseMap::new(&rig.skeleton).unwrap();
    let pelvis = rig.skeleton.rest_positions()[map.root()];
    let pose = Pose {
        root_mm: pelvis.coords,
        orientation: UnitQuaternion::identity(),
        angles: *angles,
    };
    let mut g = Vec::new();
    map.globals_into(&rig.skeleton, &pose, &mut g);
    let mut out = Vec::new();
    Skinner::new().skin(
        rig,
        &model.mesh.positions,
        &g,
        Blend::DualQuaternion,
        &mut out,
    );
    out
}

/// Mean and 95th percentile distance of the posed rigged scan's vertices to the posed true
/// surface, over all poses.
fn posed_distance(rigged: &Model, truth: &Model, poses: &[[f32; 29]]) -> (f32, f32) {
    let mut all = Vec::new();
    for a in poses {
        let mut t = truth.mesh.clone();
        t.positions = posed(truth, a);
        let idx = TriangleIndex::of_mesh(&t);
        let s = posed(rigged, a);
        all.extend(idx.distances(&s));
    }
    avatar::mesh::distance::summary(all)
}

/// Mean and worst distance of 13 joints to the truth, mm.
fn joint_errors(found: &[(String, Point3<f32>)], truth: &[Point3<f32>]) -> (f32, f32, Vec<f32>) {
    assert_eq!(found.len(), 13);
    let errs: Vec<f32> = found
        .iter()
        .zip(truth)
        .map(|((_, a), b)| (a - b).norm())
        .collect();
    let mean = errs.iter().sum::<f32>() / errs.len() as f32;
    (mean, errs.iter().copied().fold(0.0, f32::max), errs)
}

struct Figures {
    mean_mm: f32,
    worst_mm: f32,
    posed_mean_mm: f32,
    posed_p95_mm: f32,
    seconds: f64,
    rigged: Rigged,
}

fn evaluate(
    label: &str,
    scan: &Mesh,
    truth: &Model,
    truth_j: &[Point3<f32>],
    template: &str,
    options: &RigOptions,
    poses: usize,
) -> Figures {
    let template = Template::from_spec(template).unwrap();
    let t = Instant::now();
    let r = rig(scan, &template, options).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    let (mean, worst, errs) = joint_errors(&r.eval_joints(), truth_j);
    let (pm, p95) = posed_distance(&r.model, truth, &random_poses(poses, 7));
    if std::env::var_os("RIG_BENCH_SIGNED").is_some() {
        // Rigged minus true, per joint (x: the subject's left, y: up, z: forward), to tell a
        // systematic offset (a joint definition) from scatter (the fit).
        let signed: Vec<[i32; 3]> = r
            .eval_joints()
            .iter()
            .zip(truth_j)
            .map(|(a, b)| {
                let d = a.1 - b;
                [d.x.round() as i32, d.y.round() as i32, d.z.round() as i32]
            })
            .collect();
        eprintln!("signed {label} / {}: {signed:?}", template.name());
        let m = &r.report.measurements;
        let truth_at = |n: &str| truth_j[EVAL_JOINTS.iter().position(|e| *e == n).unwrap()];
        let kp: Vec<f32> = ["r_knee", "l_knee"]
            .map(|k| {
                m.floor_y_mm + avatar::rig::transfer::KNEE_HEIGHT * m.height_mm - truth_at(k).y
            })
            .to_vec();
        let kj: Vec<[f32; 3]> = ["r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle"]
            .map(|k| truth_at(k).coords.into())
            .to_vec();
        // The knees' height rule (`transfer::knees_to_height`): its weight here, what the height
        // alone would give (minus the truth, y), and the true hips, knees and ankles.
        eprintln!(
            "knee {label} / {}: H {} floor {} weight {} prior-minus-true {kp:?} legs {kj:?}",
            template.name(),
            m.height_mm,
            m.floor_y_mm,
            r.report.knee_prior
        );
        if scan.vertex_count() == truth.mesh.vertex_count() {
            // The scan is the truth's own mesh: swap rigs to split joints from weights.
            let (tr, rr) = (truth.rig.as_ref().unwrap(), r.model.rig.as_ref().unwrap());
            let mk = |sk: &avatar::body::skeleton::Skeleton,
                      skin: &avatar::body::skin::SkinWeights| Model {
                mesh: truth.mesh.clone(),
                rig: Some(Rig::from_rest(sk.clone(), skin.clone())),
            };
            let p = random_poses(poses, 7);
            let a = posed_distance(&mk(&tr.skeleton, &rr.skin), truth, &p);
            let b = posed_distance(&mk(&rr.skeleton, &tr.skin), truth, &p);
            eprintln!(
                "split {label}: true joints + rigged weights {a:?}; rigged joints + true weights {b:?}"
            );
        }
    }
    if std::env::var_os("RIG_BENCH_GROUPS").is_some() {
        // Which joints the posed figure pays for: the rigged model with one group of joints
        // moved to the truth's (weights and mesh the rigged model's own).
        let rr = r.model.rig.as_ref().unwrap();
        let trs = truth.rig.as_ref().unwrap();
        let rigged_rest = rr.skeleton.rest_positions();
        let true_rest = trs.skeleton.rest_positions();
        // (The pelvis, chest and head carry no angles: moving them changes no posed surface.)
        let groups: [(&str, &[&str]); 8] = [
            ("eval13", &EVAL_JOINTS),
            ("torso", &["pelvis", "spine", "chest", "neck", "head"]),
            ("spine", &["spine"]),
            ("collars", &["l_collar", "r_collar"]),
            (
                "arms",
                &[
                    "l_shoulder",
                    "l_elbow",
                    "l_wrist",
                    "r_shoulder",
                    "r_elbow",
                    "r_wrist",
                ],
            ),
            ("hips", &["l_hip", "r_hip"]),
            (
                "knees+ankles",
                &["l_knee", "l_ankle", "r_knee", "r_ankle", "l_toe", "r_toe"],
            ),
            ("all", &JOINT_NAMES),
        ];
        let p = random_poses(poses, 7);
        let mut line = String::new();
        for (name, g) in groups {
            // The rigged skeleton is in JOINT_NAMES order (`skeleton_from_positions`).
            let mix: [Point3<f32>; 21] = std::array::from_fn(|i| {
                let n = JOINT_NAMES[i];
                if g.contains(&n) {
                    true_rest[trs.skeleton.find(n).unwrap()]
                } else {
                    rigged_rest[i]
                }
            });
            let m = Model {
                mesh: r.model.mesh.clone(),
                rig: Some(Rig::from_rest(
                    avatar::body::human::skeleton_from_positions(&mix),
                    rr.skin.clone(),
                )),
            };
            let (a, b) = posed_distance(&m, truth, &p);
            line += &format!(" {name} {a:.2}/{b:.2}");
        }
        let torso: Vec<String> = ["pelvis", "spine", "chest", "neck", "head"]
            .iter()
            .map(|n| {
                let a = rigged_rest[rr.skeleton.find(n).unwrap()];
                let b = true_rest[trs.skeleton.find(n).unwrap()];
                format!(
                    "{n} {:.0},{:.0},{:.0} (true y {:.0})",
                    a.x - b.x,
                    a.y - b.y,
                    a.z - b.z,
                    b.y
                )
            })
            .collect();
        eprintln!(
            "groups {label} / {}: rigged {pm:.2}/{p95:.2}, true:{line}",
            template.name()
        );
        eprintln!("torso {label}: {}", torso.join("; "));
    }
    println!(
        "| {label} | {} | {mean:.2} | {worst:.2} | {pm:.2} | {p95:.2} | {:.2} | {seconds:.1} | {errs:.0?}",
        Path::new(template.name())
            .file_name()
            .map_or(template.name().into(), |n| n.to_string_lossy()),
        r.report.scan_to_fit_mm.0
    );
    Figures {
        mean_mm: mean,
        worst_mm: worst,
        posed_mean_mm: pm,
        posed_p95_mm: p95,
        seconds,
        rigged: r,
    }
}

// ---------------------------------------------------------------------------------------------
// The library
// ---------------------------------------------------------------------------------------------

/// F2 meshed on a 9 mm grid, rigged from M1's measurements: the fit recovers F2's shape, so its
/// joints come out within a millimetre, and every vertex's weights match F2's own.
#[test]
fn a_preset_rigged_from_another_presets_template() {
    let (scan, truth) = scan_of(Preset::F2, 9.0);
    let f = evaluate(
        "F2",
        &scan,
        &truth,
        &eval_truth(Preset::F2),
        "builtin",
        &RigOptions::default(),
        5,
    );
    // The issue's bounds, and what the fit reaches inside the template's family.
    assert!(
        f.mean_mm <= 8.0 && f.worst_mm <= 20.0,
        "{} {}",
        f.mean_mm,
        f.worst_mm
    );
    assert!(
        f.mean_mm <= 1.0 && f.worst_mm <= 3.0,
        "{} {}",
        f.mean_mm,
        f.worst_mm
    );
    assert!(f.posed_mean_mm <= 2.0, "{}", f.posed_mean_mm);
    assert!(f.posed_p95_mm <= 8.0, "{}", f.posed_p95_mm);
    // Time is a benchmark figure (pipeline/bench-rig), not asserted: a loaded machine would
    // make it flaky.
    println!("rigged in {:.1} s", f.seconds);

    let r = &f.rigged;
    // The spine, the pivot of the upper body, where F2's own skeleton has it.
    let spine = JOINT_NAMES.iter().position(|n| *n == "spine").unwrap();
    let true_spine = Preset::F2.shape().joint_positions()[spine];
    assert!(
        (r.joints[spine] - true_spine).norm() < 3.0,
        "spine {} vs {true_spine}",
        r.joints[spine]
    );
    // Inside the family the template's own knee rule stands (`transfer::knees_to_height`).
    assert_eq!(r.report.knee_prior, 0.0, "{:?}", r.report.scan_to_fit_mm);
    let rig = r.model.rig.as_ref().unwrap();
    assert_eq!(rig.skin.len(), scan.vertex_count());
    assert!(rig.skin.max_sum_error() < 1e-5);
    assert!(
        rig.skin
            .weights
            .iter()
            .all(|w| w.iter().all(|x| (0.0..=1.0).contains(x)))
    );
    PoseMap::new(&rig.skeleton).unwrap();
    assert!(rig.skeleton.joints().iter().any(|j| j.limits.is_some()));
    // The true weights at the scan's own vertices: F2's field weights them directly.
    let exact = BodyField::new(&Preset::F2.shape(), Style::Smooth)
        .unwrap()
        .rig_mesh(scan.clone());
    let exact = &exact.rig.unwrap().skin;
    let dense = |s: &avatar::body::SkinWeights, v: usize| {
        let mut d = [0.0f32; 21];
        for k in 0..4 {
            d[s.joints[v][k] as usize] += s.weights[v][k];
        }
        d
    };
    let l1: Vec<f32> = (0..scan.vertex_count())
        .map(|v| {
            let (a, b) = (dense(&rig.skin, v), dense(exact, v));
            a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f32>() / 2.0
        })
        .collect();
    let mean_l1 = l1.iter().sum::<f32>() / l1.len() as f32;
    println!("weights: mean total-variation distance to the truth {mean_l1:.4}");
    assert!(mean_l1 < 0.05, "{mean_l1}");

    let fitted = r.report.fitted.as_ref().unwrap();
    let s = Preset::F2.shape();
    for (k, want) in [
        ("height_mm", s.height_mm),
        ("shoulder_width_mm", s.shoulder_width_mm),
        ("hip_width_mm", s.hip_width_mm),
        ("chest_girth_mm", s.chest_girth_mm),
    ] {
        assert!(
            (fitted[k] - want).abs() < 0.01 * want,
            "{k}: {} vs {want}",
            fitted[k]
        );
    }
    assert!(r.report.scan_to_fit_mm.0 < 0.5 && r.report.fit_to_scan_mm.0 < 0.5);
    assert!(r.report.warnings.is_empty(), "{:?}", r.report.warnings);
}

/// A template file (no shape parameters): F2's model as a `.tri`, scaled and deformed onto M2.
#[test]
fn a_template_file_rigs_through_the_embedded_deformation() {
    let dir = tempfile::tempdir().unwrap();
    let template = dir.path().join("f2.tri");
    avatar::io::model::save(&template, &avatar::models::by_name("F2").unwrap()).unwrap();
    let (scan, truth) = scan_of(Preset::M2, 10.0);
    let f = evaluate(
        "M2",
        &scan,
        &truth,
        &eval_truth(Preset::M2),
        template.to_str().unwrap(),
        &RigOptions::default(),
        3,
    );
    // Measured 8.8 / 13.1 mm and 5.5 mm posed; a plain scaling gave 18.8 / 43.5 mm.
    assert!(
        f.mean_mm <= 12.0 && f.worst_mm <= 20.0,
        "{} {}",
        f.mean_mm,
        f.worst_mm
    );
    assert!(f.posed_mean_mm <= 8.0, "{}", f.posed_mean_mm);
    assert!(f.rigged.report.fitted.is_none());
    assert!(f.rigged.report.scan_to_fit_mm.0 < 1.5);
}

/// A MakeHuman body of the rig's cross-family fit set (`f05` of `docs/rig.md`), in MPFB2's own
/// T-pose with MakeHuman's own joints (`pipeline/makehuman_tpose.py`, the independent
/// validation data's generator reproduced), rigged with the built-in template: the section and
/// proportion rules of `landmarks` put its joints within 10 mm on average and 20 mm at worst
/// (measured 7.8 / 12.4 mm; the rules before them gave 27.9 / 55.9: the neck 43 mm low, the
/// hips 56 mm inside and in front). Skipped without the assets or `python3`.
#[test]
fn a_makehuman_body_gets_its_own_joints_with_the_builtin_template() {
    use avatar::body::makehuman::{Morph, parse_spec};
    if avatar::body::makehuman::cache_dir().is_none() {
        eprintln!("skipping: no MakeHuman assets (run pipeline/fetch-makehuman)");
        return;
    }
    let python = std::process::Command::new("python3")
        .arg("--version")
        .output();
    if !python.is_ok_and(|o| o.status.success()) {
        eprintln!("skipping: no python3 to pose the body (pipeline/makehuman_tpose.py)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let morph = Morph::from_cache().unwrap();
    let sliders = parse_spec("male,age=0.65,muscle=0.9,weight=0.4,height=0.6").unwrap();
    let mut xyz = String::new();
    for p in morph.positions(&sliders).unwrap() {
        xyz.push_str(&format!("{} {} {}\n", p.x, p.y, p.z));
    }
    std::fs::write(dir.path().join("base.xyz"), xyz).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipeline/makehuman_tpose.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let scan = avatar::io::ply::read(&dir.path().join("mesh.ply")).unwrap();
    let truth: Vec<(String, Point3<f32>)> = std::fs::read_to_string(dir.path().join("joints.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(';').collect();
            let v: Vec<f32> = f[1..4].iter().map(|x| x.parse().unwrap()).collect();
            (f[0].to_string(), Point3::new(v[0], v[1], v[2]))
        })
        .collect();
    let rigged = rig(
        &scan,
        &Template::from_spec("builtin").unwrap(),
        &RigOptions::default(),
    )
    .unwrap();
    let found = rigged.eval_joints();
    let mut errors = Vec::new();
    for (name, want) in &truth {
        let got = found.iter().find(|(n, _)| n == name).unwrap().1;
        let e = (got - want).norm();
        eprintln!(
            "{name}: {e:.1} mm ({:+.1} {:+.1} {:+.1})",
            got.x - want.x,
            got.y - want.y,
            got.z - want.z
        );
        errors.push(e);
    }
    let mean = errors.iter().sum::<f32>() / errors.len() as f32;
    let worst = errors.iter().copied().fold(0.0f32, f32::max);
    assert!(
        mean <= 10.0 && worst <= 20.0,
        "mean {mean:.1} worst {worst:.1} mm"
    );
}

/// A MakeHuman body as a user would bring it, through `synth scan` -> `scan` (which smooths the
/// surface), is still told from the built-in family: the shape fit stays far from it (measured
/// 9.4-16 mm on the six unseen bodies at 30 frames a view; the built-in presets' scans fit within
/// 1.35 mm), so the other families' rules apply in full. The refined fit's distance, the cue
/// before, ended 0.67-0.91 mm away here, inside the built-in scans' range, and gave the scans
/// of four of six unseen bodies none of those rules. Skipped without the assets.
#[test]
fn a_scanned_makehuman_body_gets_the_other_families_rules() {
    if avatar::body::makehuman::cache_dir().is_none() {
        eprintln!("skipping: no MakeHuman assets (run pipeline/fetch-makehuman)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let views = dir.path().join("views");
    let ply = dir.path().join("scan.ply");
    run_ok(&[
        "synth",
        "scan",
        "--person",
        "makehuman:gender=0.1,age=0.65,muscle=0.6,weight=0.15,height=0.3",
        "--frames",
        "4",
        "-o",
        views.to_str().unwrap(),
    ]);
    run_ok(&["scan", views.to_str().unwrap(), "-o", ply.to_str().unwrap()]);
    let scan = avatar::io::model::load(&ply).unwrap().mesh;
    let r = rig(
        &scan,
        &Template::from_spec("builtin").unwrap(),
        &RigOptions::default(),
    )
    .unwrap();
    let shape_fit = r.report.shape_fit_mm.unwrap();
    eprintln!(
        "shape fit {shape_fit:.2} mm, scan to fit {:?}, weight {}",
        r.report.scan_to_fit_mm, r.report.knee_prior
    );
    assert!(shape_fit >= 5.0, "shape fit {shape_fit:.2} mm");
    assert_eq!(r.report.knee_prior, 1.0);
}

/// A MakeHuman body rigged with the MakeHuman template: the slider fit finds the body's sliders,
/// so its joints are MakeHuman's own (skipped without the assets, `pipeline/fetch-makehuman`).
#[test]
fn a_makehuman_template_fits_its_sliders() {
    if avatar::body::makehuman::cache_dir().is_none() {
        eprintln!("skipping: no MakeHuman assets (run pipeline/fetch-makehuman)");
        return;
    }
    let truth = avatar::models::load_spec("makehuman:female,weight=0.3,height=0.3").unwrap();
    let f = evaluate(
        "makehuman:female,weight=0.3,height=0.3",
        &truth.mesh,
        &truth,
        &truth_eval(&truth),
        "makehuman:neutral",
        &RigOptions::default(),
        3,
    );
    // Measured 0.14 / 0.50 mm; the neutral body as a file template gave 8.2 / 24.0 mm.
    assert!(
        f.mean_mm <= 1.5 && f.worst_mm <= 4.0,
        "{} {}",
        f.mean_mm,
        f.worst_mm
    );
    assert!(f.posed_mean_mm <= 2.0, "{}", f.posed_mean_mm);
    let fitted = f.rigged.report.fitted.as_ref().unwrap();
    for (name, want) in [("gender", 0.0), ("weight", 0.3), ("height", 0.3)] {
        assert!(
            (fitted[name] - want).abs() < 0.03,
            "{name} {}",
            fitted[name]
        );
    }
}

#[test]
fn bad_templates_say_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let f1 = avatar::models::by_name("F1").unwrap();
    let plain = dir.path().join("plain.ply");
    avatar::io::model::save(&plain, &f1).unwrap();
    let e = format!(
        "{:#}",
        Template::from_spec(plain.to_str().unwrap()).unwrap_err()
    );
    assert!(
        e.contains("plain.ply") && e.contains("no skeleton and skin weights"),
        "{e}"
    );

    // A skeleton whose arm joints go by other names.
    let mut renamed = f1.clone();
    let rig = renamed.rig.as_mut().unwrap();
    let mut joints = rig.skeleton.joints().to_vec();
    for j in &mut joints {
        if j.name == "l_elbow" || j.name == "r_wrist" {
            j.name = format!("{}_bone", j.name);
        }
    }
    rig.skeleton = avatar::body::Skeleton::new(joints).unwrap();
    let odd = dir.path().join("odd.tri");
    avatar::io::model::save(&odd, &renamed).unwrap();
    let e = format!(
        "{:#}",
        Template::from_spec(odd.to_str().unwrap()).unwrap_err()
    );
    assert!(
        e.contains("odd.tri") && e.contains("l_elbow") && e.contains("r_wrist"),
        "{e}"
    );

    let e = format!("{:#}", Template::from_spec("builtin:Q7").unwrap_err());
    assert!(e.contains("no built-in body"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// The command line
// ---------------------------------------------------------------------------------------------

fn khronos_issues(file: &Path) -> Option<(u64, u64, String)> {
    let report = common::gltf::validate(file)?;
    let issues = &report["issues"];
    Some((
        issues["numErrors"].as_u64().unwrap(),
        issues["numWarnings"].as_u64().unwrap(),
        issues["messages"].to_string(),
    ))
}

/// F1 meshed on a 10 mm grid, with a stray blob beside it and two triangles missing, rigged by
/// the binary from M2's measurements: warnings for both, and a `.glb` (valid, importable,
/// posing like F1), a `.tri` (with the joint limits), the joints file and the fitted template.
/// The same scan rigs the same, byte for byte, on one thread or several (the fit's normal
/// equations were summed where rayon's split fell, which follows the load).
#[test]
fn a_rig_is_the_same_on_any_number_of_threads() {
    let dir = tempfile::tempdir().unwrap();
    let (scan, _) = scan_of(Preset::M2, 10.0);
    let input = dir.path().join("m2.ply");
    avatar::io::model::save(&input, &Model::unrigged(scan)).unwrap();
    let rig = |threads: usize| -> (Vec<u8>, Vec<u8>) {
        let glb = dir.path().join(format!("t{threads}.glb"));
        common::ok_on_threads(
            Some(threads),
            &[
                "rig",
                input.to_str().unwrap(),
                "--template",
                "builtin:F1",
                "-o",
                glb.to_str().unwrap(),
            ],
        );
        let joints = dir.path().join(format!("t{threads}.joints.csv"));
        (std::fs::read(glb).unwrap(), std::fs::read(joints).unwrap())
    };
    let (glb1, joints1) = rig(1);
    let (glb3, joints3) = rig(3);
    assert_eq!(
        String::from_utf8_lossy(&joints1),
        String::from_utf8_lossy(&joints3)
    );
    assert!(glb1 == glb3, "one thread and three wrote different models");
}

#[test]
fn cli_writes_a_rigged_glb_tri_joints_and_the_fit() {
    let dir = tempfile::tempdir().unwrap();
    let (mut scan, truth) = scan_of(Preset::F1, 10.0);
    let blob = Mesh::cuboid(
        Point3::new(600.0, 30.0, 300.0),
        Vector3::new(20.0, 20.0, 20.0),
    );
    let base = scan.positions.len() as u32;
    scan.colors = None;
    scan.normals = None;
    scan.positions.extend(blob.positions);
    scan.triangles
        .extend(blob.triangles.iter().map(|t| t.map(|i| i + base)));
    scan.triangles.remove(100);
    scan.triangles.remove(5000);
    let input = dir.path().join("f1.ply");
    avatar::io::model::save(&input, &Model::unrigged(scan.clone())).unwrap();
    let glb = dir.path().join("f1.glb");
    let fit = dir.path().join("f1.fit.ply");
    let (out, err) = run_ok(&[
        "rig",
        input.to_str().unwrap(),
        "--template",
        "builtin:M2",
        "-o",
        glb.to_str().unwrap(),
        "--keep-fit",
        fit.to_str().unwrap(),
    ]);
    println!("{out}{err}");
    assert!(
        err.contains("2 separate pieces") && err.contains("holes"),
        "{err}"
    );
    assert!(out.contains("f1.joints.csv"), "{out}");

    // The joints file: the 13 evaluation joints, in order, where F1 has them.
    let joints =
        avatar::io::ground_truth::read_named_joints(&dir.path().join("f1.joints.csv")).unwrap();
    let names: Vec<&str> = joints.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, EVAL_JOINTS);
    let (mean, worst, _) = joint_errors(&joints, &eval_truth(Preset::F1));
    assert!(mean <= 2.0 && worst <= 5.0, "{mean} {worst}");

    // The .glb: valid, and the gltf crate finds the skin; read back, it poses like F1.
    if let Some((errors, warnings, messages)) = khronos_issues(&glb) {
        assert_eq!((errors, warnings), (0, 0), "{messages}");
    }
    let bytes = std::fs::read(&glb).unwrap();
    let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
    let skin = doc.skins().next().expect("a skin");
    assert_eq!(skin.joints().count(), 21);
    let ibm = skin
        .reader(|b| Some(&buffers[b.index()]))
        .read_inverse_bind_matrices()
        .unwrap()
        .count();
    assert_eq!(ibm, 21);
    let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let weights: Vec<[f32; 4]> = reader.read_weights(0).unwrap().into_f32().collect();
    assert_eq!(weights.len(), scan.vertex_count());
    assert!(
        weights
            .iter()
            .all(|w| (w.iter().sum::<f32>() - 1.0).abs() < 1e-3)
    );
    let model = avatar::io::model::load(&glb).unwrap();
    assert_eq!(model.mesh.vertex_count(), scan.vertex_count());
    // The blob rides with whatever is nearest; the body itself poses like F1.
    let mut body_only = model.clone();
    body_only.mesh.positions.truncate(base as usize);
    let rig = body_only.rig.as_mut().unwrap();
    rig.skin.joints.truncate(base as usize);
    rig.skin.weights.truncate(base as usize);
    let (pm, p95) = posed_distance(&body_only, &truth, &random_poses(3, 11));
    println!("posed .glb: {pm:.2} mm mean, {p95:.2} p95");
    assert!(pm <= 3.0 && p95 <= 10.0, "{pm} {p95}");

    // The .tri carries the rig with the Table 5.1 limits.
    let tri = dir.path().join("f1.tri");
    run_ok(&[
        "rig",
        input.to_str().unwrap(),
        "--template",
        "builtin:M2",
        "-o",
        tri.to_str().unwrap(),
    ]);
    let t = avatar::io::model::load(&tri).unwrap();
    let trig = t.rig.as_ref().unwrap();
    assert_eq!(t.mesh.vertex_count(), scan.vertex_count());
    assert_eq!(trig.skeleton.len(), 21);
    let lim = trig.skeleton.joints()[trig.skeleton.find("l_knee").unwrap()]
        .limits
        .unwrap();
    assert!(
        (lim.min[0] + 0.1).abs() < 1e-6 && (lim.max[0] - 2.8).abs() < 1e-6,
        "{lim:?}"
    );
    let tri_joints =
        avatar::io::ground_truth::read_named_joints(&dir.path().join("f1.joints.csv")).unwrap();
    for ((_, a), (_, b)) in tri_joints.iter().zip(&joints) {
        assert!((a - b).norm() < 0.5, "{a} vs {b}");
    }

    // The fitted template, as a mesh.
    let fit_mesh = avatar::io::model::load(&fit).unwrap().mesh;
    assert!(fit_mesh.triangle_count() > 10_000);
}

/// The same body with its arms lowered, and scans in the wrong frame, are refused with the
/// reason; so are a scan without triangles and an unknown template.
/// The hips go back onto the crotch landmark (0.050 of the height above it) from a carried
/// place a little off, and stay where the fit put them when the landmark is implausibly far
/// (a skirt's hem, a blob between the legs), with a note saying so.
#[test]
fn hips_follow_the_crotch_unless_it_is_implausible() {
    use avatar::rig::transfer::hips_above_crotch;
    let (scan, truth) = scan_of(Preset::F1, 9.0);
    let sk = &truth.rig.as_ref().unwrap().skeleton;
    let rest = sk.rest_positions();
    let mut joints = [Point3::origin(); JOINT_NAMES.len()];
    for (j, name) in joints.iter_mut().zip(JOINT_NAMES) {
        *j = rest[sk.find(name).unwrap()];
    }
    let height = 1580.0;
    let all = vec![true; scan.triangle_count()];
    let hips = ["l_hip", "r_hip"].map(|n| JOINT_NAMES.iter().position(|m| *m == n).unwrap());
    // 20 mm high: put back within the families' spread (0.048-0.052 of the height, 3 mm here).
    let mut off = joints;
    for h in hips {
        off[h].y += 20.0;
    }
    let (placed, note) = hips_above_crotch(&off, &scan, &all, height);
    assert!(note.is_none(), "{note:?}");
    for h in hips {
        assert!(
            (placed[h].y - joints[h].y).abs() < 4.0,
            "{} vs true {}",
            placed[h].y,
            joints[h].y
        );
        assert_eq!(placed[h].x, off[h].x);
        assert_eq!(placed[h].z, off[h].z);
    }
    // 80 mm high: the landmark disagrees too much to be the crotch; nothing moves.
    let mut far = joints;
    for h in hips {
        far[h].y += 80.0;
    }
    let (kept, note) = hips_above_crotch(&far, &scan, &all, height);
    assert_eq!(kept, far);
    assert!(note.unwrap().contains("hips stay"));
    // No body triangles between the legs: nothing to measure, nothing moves.
    let none = vec![false; scan.triangle_count()];
    let (kept, note) = hips_above_crotch(&off, &scan, &none, height);
    assert_eq!(kept, off);
    assert!(note.unwrap().contains("no crotch"));
}

/// The landmarks the rig uses across families find each preset's own wrists and hips on a scan
/// of it: wrists carried 25 mm up the forearm or 20 mm into the hand go back to the crease
/// within 5 mm (the rule splits the two families' offsets: 1-4 mm from the built-in's). The
/// hip rule puts MakeHuman's femoral heads (`landmarks::HIP_INSIDE_THIGH`, fitted on MakeHuman
/// bodies): hips carried 15 mm out and 10 mm back go within 5 mm of where the built-in body's
/// own offsets from the same thigh cut and crotch (0.0075 of the height inside the thigh's
/// centre, 0.0026 in front of it, 0.050 above the crotch) and the two families' difference
/// put them.
#[test]
fn wrists_and_hips_come_from_the_scans_landmarks() {
    use avatar::rig::landmarks::{self, hips_from_thighs, wrists_at_crease};
    for p in Preset::ALL {
        let (scan, truth) = scan_of(p, 5.0);
        let sk = &truth.rig.as_ref().unwrap().skeleton;
        let rest = sk.rest_positions();
        let mut joints = [Point3::origin(); JOINT_NAMES.len()];
        for (j, name) in joints.iter_mut().zip(JOINT_NAMES) {
            *j = rest[sk.find(name).unwrap()];
        }
        let at = |n: &str| JOINT_NAMES.iter().position(|m| *m == n).unwrap();
        let height = p.shape().height_mm;
        let all = vec![true; scan.triangle_count()];
        for shift in [-25.0f32, 20.0] {
            let mut off = joints;
            for (e, w) in [("l_elbow", "l_wrist"), ("r_elbow", "r_wrist")] {
                let dir = (joints[at(w)] - joints[at(e)]).normalize();
                off[at(w)] += dir * shift;
            }
            let (placed, missed) = wrists_at_crease(&off, &scan, &all, height, 1.0);
            assert!(missed.is_empty(), "{}: {missed:?}", p.name());
            for w in ["l_wrist", "r_wrist"] {
                let d = (placed[at(w)] - joints[at(w)]).norm();
                assert!(d < 5.0, "{} {w} from {shift} mm: {d:.1} mm off", p.name());
            }
        }
        let mut off = joints;
        off[at("l_hip")] += Vector3::new(15.0, 0.0, -10.0);
        off[at("r_hip")] += Vector3::new(-15.0, 0.0, -10.0);
        let crotch = joints[at("l_hip")].y - avatar::rig::transfer::HIP_ABOVE_CROTCH * height;
        let (placed, missed) =
            hips_from_thighs(&off, &scan, &all, crotch, height, &landmarks::HIPS_OWN, 1.0);
        assert!(missed.is_empty(), "{}: {missed:?}", p.name());
        use avatar::rig::landmarks::{HIP_ABOVE_CROTCH_ACROSS, HIP_BEFORE_THIGH, HIP_INSIDE_THIGH};
        for (h, sign) in [("l_hip", 1.0f32), ("r_hip", -1.0)] {
            let want = joints[at(h)]
                + Vector3::new(
                    sign * (0.0075 - HIP_INSIDE_THIGH),
                    HIP_ABOVE_CROTCH_ACROSS - avatar::rig::transfer::HIP_ABOVE_CROTCH,
                    HIP_BEFORE_THIGH - 0.0026,
                ) * height;
            let d = (placed[at(h)] - want).norm();
            assert!(d < 5.0, "{} {h}: {d:.1} mm off", p.name());
        }
    }
}

#[test]
fn cli_refuses_what_is_not_a_t_pose_scan() {
    let dir = tempfile::tempdir().unwrap();
    let f1 = avatar::models::by_name("F1").unwrap();
    let mut angles = [0.0f32; 29];
    let a = |n: &str| ANGLE_NAMES.iter().position(|m| *m == n).unwrap();
    angles[a("l_shoulder_pitch")] = 1.35;
    angles[a("r_shoulder_pitch")] = 1.35;
    let mut down = f1.mesh.clone();
    down.positions = posed(&f1, &angles);
    let path = dir.path().join("arms_down.ply");
    avatar::io::model::save(&path, &Model::unrigged(down)).unwrap();
    let out = dir.path().join("x.glb");
    let e = fails(
        &["rig", path.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "not a T-pose",
    );
    assert!(
        e.contains("arms_down.ply") && e.contains("arms down"),
        "{e}"
    );
    assert!(!out.exists());

    // Legs crossed: both thighs turned in until the shins meet.
    let mut angles = [0.0f32; 29];
    angles[a("l_hip_yaw")] = 0.3;
    angles[a("r_hip_yaw")] = -0.3;
    let mut crossed = f1.mesh.clone();
    crossed.positions = posed(&f1, &angles);
    let path = dir.path().join("crossed.ply");
    avatar::io::model::save(&path, &Model::unrigged(crossed)).unwrap();
    fails(
        &["rig", path.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "legs touch or cross",
    );

    // Upside down (a camera frame has +Y down).
    let mut flipped = f1.mesh.clone();
    flipped
        .positions
        .iter_mut()
        .for_each(|p| *p = Point3::new(p.x, 2000.0 - p.y, -p.z));
    let path = dir.path().join("flipped.ply");
    avatar::io::model::save(&path, &Model::unrigged(flipped)).unwrap();
    fails(
        &["rig", path.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "upside down",
    );

    // Facing -Z.
    let mut back = f1.mesh.clone();
    back.positions
        .iter_mut()
        .for_each(|p| *p = Point3::new(-p.x, p.y, -p.z));
    let path = dir.path().join("back.ply");
    avatar::io::model::save(&path, &Model::unrigged(back)).unwrap();
    fails(
        &["rig", path.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "faces -Z",
    );

    // In metres.
    let mut metres = f1.mesh.clone();
    metres.positions.iter_mut().for_each(|p| *p /= 1000.0);
    let path = dir.path().join("metres.ply");
    avatar::io::model::save(&path, &Model::unrigged(metres)).unwrap();
    fails(
        &["rig", path.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "millimetres",
    );

    fails(
        &[
            "rig",
            path.to_str().unwrap(),
            "--template",
            "builtin:Z",
            "-o",
            out.to_str().unwrap(),
        ],
        "no built-in body",
    );
    fails(
        &[
            "rig",
            path.to_str().unwrap(),
            "-o",
            dir.path().join("x.xyz").to_str().unwrap(),
        ],
        "unknown model format",
    );
}

// ---------------------------------------------------------------------------------------------
// The benchmark
// ---------------------------------------------------------------------------------------------

/// The rigid transform (rotation, translation) that best maps `from` onto `to` (Kabsch).
fn kabsch(
    from: &[Point3<f32>],
    to: &[Point3<f32>],
) -> (nalgebra::Rotation3<f32>, nalgebra::Vector3<f32>) {
    let n = from.len() as f32;
    let cf = from
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
        / n;
    let ct = to
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
        / n;
    let mut h = nalgebra::Matrix3::<f32>::zeros();
    for (a, b) in from.iter().zip(to) {
        h += (a.coords - cf) * (b.coords - ct).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = nalgebra::Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    let r = nalgebra::Rotation3::from_matrix_unchecked(r);
    (r, ct - r * cf)
}

/// A preset's true body moved into the frame of its `avatar scan` output.
fn truth_in_scan_frame(p: Preset, dir: &std::path::Path, stem: &str) -> (Model, Vec<Point3<f32>>) {
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(format!("{stem}.scan.json"))).unwrap(),
    )
    .unwrap();
    let m: Vec<f32> = json["avatar_to_view0_camera"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    let to_cam = nalgebra::Matrix4::from_row_slice(&m);
    let to_avatar = to_cam.try_inverse().unwrap();
    let cam =
        avatar::io::ground_truth::read_named_joints(&dir.join(stem).join("groundTruthJoints.csv"))
            .unwrap();
    let truth_avatar: Vec<Point3<f32>> = EVAL_JOINTS
        .iter()
        .map(|n| to_avatar.transform_point(&cam.iter().find(|(m, _)| m == n).unwrap().1))
        .collect();
    let (r, t) = kabsch(&eval_truth(p), &truth_avatar);
    let model = avatar::models::by_name(p.name()).unwrap();
    let joints = p.shape().joint_positions().map(|j| r * j + t);
    let mut mesh = model.mesh.clone();
    mesh.positions.iter_mut().for_each(|v| *v = r * *v + t);
    let skin = model.rig.unwrap().skin;
    let rig = Rig::from_rest(avatar::body::human::skeleton_from_positions(&joints), skin);
    let moved = Model {
        mesh,
        rig: Some(rig),
    };
    let ej = truth_eval(&moved);
    (moved, ej)
}

/// `pipeline/bench-rig`: the four presets, each rigged with another preset's template, from the
/// exact surface and from `avatar scan`'s output of a noisy synthetic scan, posed with 20 seeded
/// in-limit poses; then MakeHuman bodies with the built-in template and the other way round.
#[test]
#[ignore]
fn bench_presets() {
    // The harness's "test bench_presets ... " has no newline: keep the table's rows apart from it.
    println!();
    let work = std::path::PathBuf::from(
        std::env::var("RIG_BENCH_WORK").unwrap_or_else(|_| "target/bench-rig".into()),
    );
    std::fs::create_dir_all(&work).unwrap();
    let frames = std::env::var("RIG_BENCH_FRAMES").unwrap_or_else(|_| "30".into());
    let poses = 20;
    let o = RigOptions::default();
    // RIG_BENCH_PARTS picks rows: "family" (the presets with each other's templates), "mh-builtin"
    // (MakeHuman bodies, built-in template), "mh-mh" (MakeHuman bodies, MakeHuman template),
    // "presets-mh" (the presets, MakeHuman template).
    let parts = std::env::var("RIG_BENCH_PARTS")
        .unwrap_or_else(|_| "family,mh-builtin,mh-mh,presets-mh".into());
    let part = |name: &str| parts.split(',').any(|p| p == name);
    let pairs = [
        (Preset::M1, "builtin:F1"),
        (Preset::F1, "builtin:M2"),
        (Preset::M2, "builtin:F2"),
        (Preset::F2, "builtin:M1"),
    ];
    for (p, t) in pairs {
        if !part("family") {
            break;
        }
        let (scan, truth) = scan_of(p, 6.0);
        evaluate(
            &format!("{} exact surface", p.name()),
            &scan,
            &truth,
            &eval_truth(p),
            t,
            &o,
            poses,
        );
        let stem = p.name().to_lowercase();
        let sdir = work.join(&stem);
        let ply = work.join(format!("{stem}.ply"));
        run_ok(&[
            "synth",
            "scan",
            "--person",
            p.name(),
            "--frames",
            &frames,
            "--force",
            "-o",
            sdir.to_str().unwrap(),
        ]);
        run_ok(&["scan", sdir.to_str().unwrap(), "-o", ply.to_str().unwrap()]);
        let scanned = avatar::io::model::load(&ply).unwrap().mesh;
        let (truth_s, tj) = truth_in_scan_frame(p, &work, &stem);
        evaluate(
            &format!("{} avatar scan", p.name()),
            &scanned,
            &truth_s,
            &tj,
            t,
            &o,
            poses,
        );
    }
    if !(part("mh-builtin") || part("mh-mh") || part("presets-mh")) {
        return;
    }
    if avatar::body::makehuman::cache_dir().is_none() {
        println!("MakeHuman assets not installed: skipping the cross-family rows");
        return;
    }
    // RIG_BENCH_MH_TEMPLATE: the MakeHuman template (default its sliders fitted from neutral;
    // "file" for the neutral body saved as a `.tri`, rigged through embedded deformation alone).
    let mh_template = match std::env::var("RIG_BENCH_MH_TEMPLATE").as_deref() {
        Ok("file") => {
            let file = work.join("makehuman-neutral.tri");
            avatar::io::model::save(
                &file,
                &avatar::models::load_spec("makehuman:neutral").unwrap(),
            )
            .unwrap();
            file.to_str().unwrap().to_string()
        }
        Ok(spec) => spec.to_string(),
        Err(_) => "makehuman:neutral".to_string(),
    };
    // RIG_BENCH_MH_BODIES: the MakeHuman bodies (slider specs separated by ';'), for other
    // bodies than the four of the table.
    let bodies = std::env::var("RIG_BENCH_MH_BODIES").unwrap_or_else(|_| {
        "male,weight=0.7;female,weight=0.3,height=0.3;male,weight=0.4,height=0.8;female,weight=0.65"
            .into()
    });
    for spec in bodies.split(';') {
        let truth = avatar::models::load_spec(&format!("makehuman:{spec}")).unwrap();
        if part("mh-builtin") {
            evaluate(
                &format!("makehuman:{spec}"),
                &truth.mesh,
                &truth,
                &truth_eval(&truth),
                "builtin",
                &o,
                poses,
            );
        }
        if part("mh-mh") {
            evaluate(
                &format!("makehuman:{spec}"),
                &truth.mesh,
                &truth,
                &truth_eval(&truth),
                &mh_template,
                &o,
                poses,
            );
        }
    }
    for p in Preset::ALL {
        if !part("presets-mh") {
            break;
        }
        let (scan, truth) = scan_of(p, 6.0);
        evaluate(
            &format!("{} exact surface", p.name()),
            &scan,
            &truth,
            &eval_truth(p),
            &mh_template,
            &o,
            poses,
        );
    }
}
