//! MakeHuman bodies (`src/body/makehuman/`, `docs/makehuman.md`).
//!
//! The parsers and the whole build run on small assets the tests write themselves. The checks on
//! the real MPFB2 assets need the cache made by `pipeline/fetch-makehuman`; without it they print
//! why and return.

use avatar::body::Model;
use avatar::body::human::{JOINT_NAMES, Pose, PoseMap};
use avatar::body::makehuman::{self, Bone, Sliders};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn joint(name: &str) -> usize {
    JOINT_NAMES.iter().position(|n| *n == name).unwrap()
}

fn err<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.unwrap_err())
}

fn rest(m: &Model) -> Vec<Point3<f32>> {
    m.rig.as_ref().unwrap().skeleton.rest_positions()
}

/// Width (x extent) of the skin in a horizontal band.
fn width_at(m: &Model, y: f32, half_band: f32) -> f32 {
    let xs = m
        .mesh
        .positions
        .iter()
        .filter(|p| (p.y - y).abs() < half_band)
        .map(|p| p.x);
    let (lo, hi) = xs.fold((f32::MAX, f32::MIN), |(lo, hi), x| (lo.min(x), hi.max(x)));
    hi - lo
}

// ---------------------------------------------------------------------------------------------
// Specs and hostile input (no assets needed).

#[test]
fn specs_parse_and_unknown_keys_are_named() {
    assert_eq!(makehuman::parse_spec("").unwrap(), Sliders::NEUTRAL);
    assert_eq!(
        makehuman::parse_spec("default").unwrap(),
        Sliders::default()
    );
    let s = makehuman::parse_spec("gender=1,age=0.5,weight=0.7").unwrap();
    assert_eq!((s.gender, s.age, s.weight, s.muscle), (1.0, 0.5, 0.7, 0.5));
    let s = makehuman::parse_spec("female, height=0.6").unwrap();
    assert_eq!((s.gender, s.height), (0.0, 0.6));
    assert_eq!(makehuman::parse_spec("MALE").unwrap().gender, 1.0);

    let e = err(makehuman::parse_spec("gender=1,bmi=0.3"));
    assert!(e.contains("\"bmi\"") && e.contains("gender, age"), "{e}");
    let e = err(makehuman::parse_spec("weight=2"));
    assert!(e.contains("weight") && e.contains("outside 0..1"), "{e}");
    let e = err(makehuman::parse_spec("weight=NaN"));
    assert!(e.contains("outside 0..1"), "{e}");
    let e = err(makehuman::parse_spec("age=old"));
    assert!(e.contains("not a number"), "{e}");
    let e = err(makehuman::parse_spec("giant"));
    assert!(e.contains("\"giant\"") && e.contains("male"), "{e}");
    let e = err(makehuman::parse_spec("age=0.2,male"));
    assert!(e.contains("before"), "{e}");
}

#[test]
fn a_folder_without_assets_says_how_to_fetch_them() {
    let dir = tempfile::tempdir().unwrap();
    let e = err(makehuman::build_spec(dir.path(), "male"));
    assert!(e.contains("pipeline/fetch-makehuman"), "{e}");
    assert!(e.contains(&dir.path().display().to_string()), "{e}");
    // A bad spec is reported before the missing assets.
    let e = err(makehuman::build_spec(dir.path(), "size=3"));
    assert!(e.contains("\"size\""), "{e}");
    // build itself names the file it could not read.
    let e = err(makehuman::build(dir.path(), &Sliders::NEUTRAL));
    assert!(e.contains("base.obj"), "{e}");
}

#[test]
fn base_obj_keeps_file_numbering_and_refuses_bad_input() {
    let text = "# x\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\ng body\nf 1/1 2/2 3/3 4/4\n\
                g joint-a\nf -1 -2 -3\ng body\nf 4 3 1\n";
    let b = makehuman::parse_base_obj(text.as_bytes()).unwrap();
    assert_eq!(b.positions.len(), 4);
    let names: Vec<&str> = b.groups.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(names, ["default", "body", "joint-a"]);
    assert_eq!(
        b.group("body").unwrap().faces,
        vec![vec![0, 1, 2, 3], vec![3, 2, 0]]
    );
    assert_eq!(b.group("joint-a").unwrap().faces, vec![vec![3, 2, 1]]);

    for (bad, want) in [
        ("v 0 0 0\nv 1 0 0\nf 1 2 5\n", "line 3: face uses vertex 5"),
        ("v 0 0 0\nf 0 1 1\n", "line 2: face index 0"),
        ("v 0 0 0\nv 1 0 0\nf 1 2\n", "face has 2 vertices"),
        ("v 0 0\n", "line 1: vertex has 2 coordinates"),
        ("v 0 nan 0\n", "not a finite number"),
        ("v 0 1e39 0\n", "not a finite number"),
        ("v 0 x 0\n", "\"x\" is not a number"),
        ("v 0 0 0\nf 1 a 1\n", "\"a\" is not an integer"),
        ("v 0 0 0\nv 1 0 0\nf 1 2 -3\n", "face uses vertex -3"),
        ("g body\n", "no vertices"),
        ("v 0 0 0\ng\n", "without a name"),
    ] {
        let e = err(makehuman::parse_base_obj(bad.as_bytes()));
        assert!(e.contains(want), "{bad:?}: {e}");
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.obj");
    std::fs::write(&path, "v 1 2\n").unwrap();
    let e = err(makehuman::read_base_obj(&path));
    assert!(
        e.contains("broken.obj") && e.contains("2 coordinates"),
        "{e}"
    );
}

#[test]
fn targets_refuse_bad_lines() {
    let t = makehuman::parse_target(b"# c\n0 .1 -.2 3\n\n2 0 0 1e-3\n", 3).unwrap();
    assert_eq!(t.len(), 2);
    assert_eq!(t[0], (0, Vector3::new(0.1, -0.2, 3.0)));
    for (bad, want) in [
        ("3 0 0 0\n", "vertex 3 is out of range"),
        ("-1 0 0 0\n", "not a non-negative integer"),
        ("99999999999 0 0 0\n", "not a non-negative integer"),
        ("1 0 0\n", "line 1: offset has 2 components"),
        ("0 0 0 0\n1 0 inf 0\n", "line 2"),
    ] {
        let e = err(makehuman::parse_target(bad.as_bytes(), 3));
        assert!(e.contains(want), "{bad:?}: {e}");
    }
}

fn macro_json(sliders: &[&str]) -> String {
    let mut s = String::from("{\"macrotargets\": {");
    for (i, name) in sliders.iter().enumerate() {
        if i > 0 {
            s.push(',');
        }
        let (lo, mid, hi) = match *name {
            "gender" => ("female", "", "male"),
            "age" => ("baby", "young", "old"),
            "height" => ("minheight", "", "maxheight"),
            "muscle" => ("minmuscle", "averagemuscle", "maxmuscle"),
            _ => ("minweight", "averageweight", "maxweight"),
        };
        if *name == "gender" {
            write!(
                s,
                "\"gender\": {{\"parts\": [{{\"lowest\": -0.01, \"highest\": 1.01, \
                 \"low\": \"{lo}\", \"high\": \"{hi}\"}}]}}"
            )
            .unwrap();
        } else {
            write!(
                s,
                "\"{name}\": {{\"parts\": [\
                 {{\"lowest\": -0.01, \"highest\": 0.49998, \"low\": \"{lo}\", \"high\": \"{mid}\"}},\
                 {{\"lowest\": 0.49999, \"highest\": 1.01, \"low\": \"{mid}\", \"high\": \"{hi}\"}}]}}"
            )
            .unwrap();
        }
    }
    s.push_str("}}");
    s
}

#[test]
fn macro_config_and_the_mpfb_mix() {
    let all = ["gender", "age", "muscle", "weight", "height"];
    let c = makehuman::parse_macro_config(macro_json(&all).as_bytes()).unwrap();
    let stack = makehuman::target_stack(&c, &Sliders::NEUTRAL).unwrap();
    let names: Vec<&str> = stack.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "macrodetails/african-female-young",
            "macrodetails/african-male-young",
            "macrodetails/asian-female-young",
            "macrodetails/asian-male-young",
            "macrodetails/caucasian-female-young",
            "macrodetails/caucasian-male-young",
            "macrodetails/universal-female-young-averagemuscle-averageweight",
            "macrodetails/universal-male-young-averagemuscle-averageweight",
        ]
    );
    assert!((stack[0].1 - 0.5 / 3.0).abs() < 1e-6 && (stack[7].1 - 0.5).abs() < 1e-6);
    // Tall: the height targets come in with the product of all the components.
    let tall = Sliders {
        height: 1.0,
        gender: 1.0,
        ..Sliders::NEUTRAL
    };
    let stack = makehuman::target_stack(&c, &tall).unwrap();
    let h = stack
        .iter()
        .find(|(n, _)| n == "macrodetails/height/male-young-averagemuscle-averageweight-maxheight")
        .unwrap();
    assert!((h.1 - 0.99 * 0.98).abs() < 2e-3, "{h:?}");
    assert!(stack.iter().all(|(_, w)| *w > 0.01));

    let e = err(makehuman::parse_macro_config(
        macro_json(&["gender", "age"]).as_bytes(),
    ));
    assert!(e.contains("\"muscle\""), "{e}");
    let e = err(makehuman::parse_macro_config(b"{\"macrotargets\": []}"));
    assert!(e.contains("macro.json"), "{e}");
    let bad = macro_json(&all).replace("\"maxheight\"", "\"../../etc\"");
    let e = err(makehuman::parse_macro_config(bad.as_bytes()));
    assert!(e.contains("plain words"), "{e}");
    let bad = macro_json(&all).replace("\"highest\": 1.01", "\"highest\": -5");
    let e = err(makehuman::parse_macro_config(bad.as_bytes()));
    assert!(e.contains("range"), "{e}");
}

#[test]
fn rig_and_weights_refuse_bad_input() {
    let e = err(makehuman::parse_rig(
        br#"{"a": {"parent": "nope", "head": {"cube_name": "joint-a", "strategy": "CUBE"}}}"#,
    ));
    assert!(e.contains("\"nope\""), "{e}");
    let e = err(makehuman::parse_rig(b"[1, 2]"));
    assert!(e.contains("rig JSON"), "{e}");
    let e = err(makehuman::parse_rig(b"{}"));
    assert!(e.contains("no bones"), "{e}");
    let e = err(makehuman::parse_rig(br#"{"a": {"parent": ""}}"#));
    assert!(e.contains("head"), "{e}");

    let w = makehuman::parse_weights(br#"{"weights": {"a": [[0, 0.5], [2, 1]]}}"#, 3).unwrap();
    assert_eq!(w, vec![("a".to_string(), vec![(0, 0.5), (2, 1.0)])]);
    for (bad, want) in [
        (&br#"{"weights": {"a": [[3, 0.5]]}}"#[..], "vertex 3"),
        (br#"{"weights": {"a": [[0, -0.5]]}}"#, "weight -0.5"),
        (br#"{"weights": {"a": [[0]]}}"#, "weights JSON"),
        (br#"{"weights": {"a": [[-1, 0.5]]}}"#, "weights JSON"),
        (br#"{"bones": {}}"#, "weights JSON"),
    ] {
        let e = err(makehuman::parse_weights(bad, 3));
        assert!(e.contains(want), "{}: {e}", String::from_utf8_lossy(bad));
    }

    let bone = |name: &str, parent: Option<&str>| Bone {
        name: name.into(),
        parent: parent.map(Into::into),
        head_cube: None,
    };
    let bones = vec![
        bone("root", None),
        bone("wrist.L", Some("root")),
        bone("finger1-1.L", Some("wrist.L")),
        bone("finger1-2.L", Some("finger1-1.L")),
        bone("breast.L", Some("spine02")),
        bone("spine02", Some("spine03")),
        bone("spine03", Some("root")),
    ];
    let j = makehuman::tracker_joint_of_bones(&bones).unwrap();
    let wrist = joint("l_wrist");
    assert_eq!(
        j,
        vec![
            0,
            wrist,
            wrist,
            wrist,
            joint("spine"),
            joint("spine"),
            joint("spine")
        ]
    );
    let e = err(makehuman::tracker_joint_of_bones(&[
        bone("a", Some("b")),
        bone("b", Some("a")),
    ]));
    assert!(e.contains("cycle"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// A whole build on small assets written here.

/// Writes a tiny MakeHuman-shaped folder: every joint cube the importer needs (as one triangle
/// each, in decimetres, an A-pose), a `body` of two boxes (torso on the pelvis, left upper arm
/// on the shoulder), the eight targets a neutral body mixes (one lifts the head cube), the rig
/// and its weights.
fn write_fake_assets(dir: &Path) {
    let mut cubes: Vec<(String, [f32; 3])> = vec![
        ("joint-pelvis".into(), [0.0, 0.7, 0.1]),
        ("joint-spine-3".into(), [0.0, 1.8, 0.1]),
        ("joint-spine-1".into(), [0.0, 4.3, 0.0]),
        ("joint-neck".into(), [0.0, 5.9, 0.0]),
        ("joint-head".into(), [0.0, 7.0, 0.1]),
    ];
    for (s, x) in [("l", 1.0f32), ("r", -1.0)] {
        for (name, p) in [
            ("clavicle", [0.3, 5.2, 0.7]),
            ("shoulder", [1.7, 5.2, 0.1]),
            ("elbow", [3.1, 3.5, 0.1]),
            ("hand", [4.3, 2.4, 1.7]),
            ("upper-leg", [1.1, 0.5, 0.1]),
            ("knee", [1.5, -3.7, 0.3]),
            ("ankle", [2.2, -7.4, 0.0]),
        ] {
            cubes.push((format!("joint-{s}-{name}"), [p[0] * x, p[1], p[2]]));
        }
        for t in 1..=5 {
            cubes.push((
                format!("joint-{s}-toe-{t}-1"),
                [(1.8 + 0.1 * t as f32) * x, -8.0, 1.35],
            ));
        }
    }
    let mut obj = String::new();
    let mut faces = String::new();
    let mut n = 0;
    // Body first, so its vertices are 0.. as in MakeHuman: a torso box and a left arm box.
    let boxes = [
        ([-1.0, -8.2, -1.0], [1.0, 5.0, 1.0]),
        ([1.75, 4.6, -0.3], [2.35, 5.2, 0.3]),
    ];
    writeln!(faces, "g body").unwrap();
    for (lo, hi) in boxes {
        for k in 0..8 {
            let c = |bit: usize, a: usize| if k & bit != 0 { hi[a] } else { lo[a] };
            writeln!(obj, "v {} {} {}", c(1, 0), c(2, 1), c(4, 2)).unwrap();
        }
        for q in [
            [0, 4, 6, 2],
            [1, 3, 7, 5],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 2, 3, 1],
            [4, 5, 7, 6],
        ] {
            writeln!(
                faces,
                "f {} {} {} {}",
                q[0] + n + 1,
                q[1] + n + 1,
                q[2] + n + 1,
                q[3] + n + 1
            )
            .unwrap();
        }
        n += 8;
    }
    let head_cube_first = n + 12; // joint-head is the fifth cube
    for (name, p) in &cubes {
        for d in [[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.02, 0.0]] {
            writeln!(obj, "v {} {} {}", p[0] + d[0], p[1] + d[1], p[2] + d[2]).unwrap();
        }
        writeln!(faces, "g {name}\nf {} {} {}", n + 1, n + 2, n + 3).unwrap();
        n += 3;
    }
    obj.push_str(&faces);
    let vertex_count = n;
    std::fs::create_dir_all(dir.join("3dobjs")).unwrap();
    std::fs::write(dir.join("3dobjs/base.obj"), obj).unwrap();

    let md = dir.join("targets/macrodetails");
    std::fs::create_dir_all(&md).unwrap();
    let all = ["gender", "age", "muscle", "weight", "height"];
    std::fs::write(md.join("macro.json"), macro_json(&all)).unwrap();
    for race in ["african", "asian", "caucasian"] {
        for g in ["female", "male"] {
            let mut t = String::from("# test target\n");
            if race == "caucasian" && g == "male" {
                // Lift the head cube by 1 dm: at weight 1/6 the head joint rises 16.7 mm.
                for v in head_cube_first..head_cube_first + 3 {
                    writeln!(t, "{v} 0 1 0").unwrap();
                }
            }
            std::fs::write(md.join(format!("{race}-{g}-young.target")), t).unwrap();
        }
    }
    for g in ["female", "male"] {
        let name = format!("universal-{g}-young-averagemuscle-averageweight.target");
        std::fs::write(md.join(name), "").unwrap();
    }

    let rigs = dir.join("rigs/standard");
    std::fs::create_dir_all(&rigs).unwrap();
    let mut bones: Vec<(String, String, Option<String>)> = vec![
        ("root".into(), "".into(), None),
        ("spine05".into(), "root".into(), Some("joint-pelvis".into())),
        (
            "spine03".into(),
            "spine05".into(),
            Some("joint-spine-3".into()),
        ),
        (
            "spine01".into(),
            "spine03".into(),
            Some("joint-spine-1".into()),
        ),
        ("neck01".into(), "spine01".into(), Some("joint-neck".into())),
        ("head".into(), "neck01".into(), Some("joint-head".into())),
    ];
    for s in ["L", "R"] {
        let c = s.to_lowercase();
        for (bone, parent, cube) in [
            ("clavicle", "spine01", "clavicle"),
            ("upperarm01", "clavicle", "shoulder"),
            ("lowerarm01", "upperarm01", "elbow"),
            ("wrist", "lowerarm01", "hand"),
            ("upperleg01", "root", "upper-leg"),
            ("lowerleg01", "upperleg01", "knee"),
            ("foot", "lowerleg01", "ankle"),
        ] {
            let parent = if parent.starts_with("spine") || parent == "root" {
                parent.to_string()
            } else {
                format!("{parent}.{s}")
            };
            bones.push((
                format!("{bone}.{s}"),
                parent,
                Some(format!("joint-{c}-{cube}")),
            ));
        }
        for t in 1..=5 {
            bones.push((
                format!("toe{t}-1.{s}"),
                format!("foot.{s}"),
                Some(format!("joint-{c}-toe-{t}-1")),
            ));
        }
    }
    let mut rig = String::from("{");
    for (i, (name, parent, cube)) in bones.iter().enumerate() {
        let head = match cube {
            Some(c) => format!("{{\"cube_name\": \"{c}\", \"strategy\": \"CUBE\"}}"),
            None => "{\"strategy\": \"VERTEX\", \"vertex_index\": 3}".into(),
        };
        if i > 0 {
            rig.push(',');
        }
        write!(
            rig,
            "\"{name}\": {{\"parent\": \"{parent}\", \"head\": {head}}}"
        )
        .unwrap();
    }
    rig.push('}');
    std::fs::write(rigs.join("rig.default.json"), rig).unwrap();
    // Torso to the pelvis, arm box to the upper arm; a cube vertex too (ignored: not skin).
    let torso: Vec<String> = (0..8).map(|v| format!("[{v}, 1.0]")).collect();
    let arm: Vec<String> = (8..16).map(|v| format!("[{v}, 1.0]")).collect();
    let weights = format!(
        "{{\"weights\": {{\"spine05\": [{}], \"upperarm01.L\": [{}, [{}, 1.0]]}}}}",
        torso.join(","),
        arm.join(","),
        vertex_count - 1
    );
    std::fs::write(rigs.join("weights.default.json"), weights).unwrap();
}

#[test]
fn builds_a_rigged_t_pose_from_small_assets() {
    let dir = tempfile::tempdir().unwrap();
    write_fake_assets(dir.path());
    let m = makehuman::build_spec(dir.path(), "").unwrap();
    m.validate().unwrap();
    assert_eq!(m.mesh.vertex_count(), 16, "only the body group is kept");
    assert_eq!(m.mesh.triangle_count(), 24);
    assert!(m.mesh.topology().is_watertight_manifold());
    assert!(m.mesh.signed_volume() > 0.0);
    assert!(m.mesh.normals.is_some());
    let rig = m.rig.as_ref().unwrap();
    assert!(rig.skin.max_sum_error() < 1e-6);
    let p = rest(&m);
    // Frame: mm, feet (lowest skin vertex) on y = 0, pelvis at x = z = 0.
    let min_y = m
        .mesh
        .positions
        .iter()
        .map(|q| q.y)
        .fold(f32::MAX, f32::min);
    assert!(min_y.abs() < 1e-3, "{min_y}");
    assert!(p[0].x.abs() < 1e-3 && p[0].z.abs() < 1e-3, "{}", p[0]);
    // A cube's joint is its centroid (the test triangles sit 0.02/3 dm off their corner);
    // the lowest skin vertex is at -8.2 dm.
    let mm = |y_dm: f32| (y_dm + 0.02 / 3.0 + 8.2) * 100.0;
    assert!((p[0].y - mm(0.7)).abs() < 0.1, "pelvis {}", p[0]);
    // The caucasian-male-young target lifted the head cube by 1 dm at weight 1/6.
    let head = p[joint("head")];
    assert!((head.y - mm(7.0 + 1.0 / 6.0)).abs() < 0.1, "head {head}");
    // The toe joint is the mean of the five toe cubes.
    assert!(
        (p[joint("l_toe")].x - 210.0).abs() < 1.0,
        "{}",
        p[joint("l_toe")]
    );
    // T-pose: the left arm is straight along +X at the shoulder's height.
    let (s, e, w) = (
        p[joint("l_shoulder")],
        p[joint("l_elbow")],
        p[joint("l_wrist")],
    );
    // The tracker's definitions (docs/makehuman.md, skin 1340 mm tall): the elbow at
    // 0.186 : 0.146 of the shoulder-wrist line; the neck 31.5 mm (0.0235 of the height, the
    // spec's base of the neck) above the shoulders' line, in depth midway between the spine (z -10 mm) and the clavicles'
    // inner ends (60 mm); the hips 12.06 mm in from the upper-leg cubes (110 mm out) and 10.72
    // mm in front of the pelvis. Then the calibrated offsets (fractions of the height): the neck
    // 0.0031 forwards, the shoulders 0.0083 out, 0.0040 down and 0.0019 back (the arm's line
    // from the wrist slopes up to them by that much; the neck keeps its height above them), the
    // hips 0.0058 forwards.
    let split = s + (w - s) * (0.186 / 0.332);
    assert!((e - split).norm() < 0.1, "elbow {e} vs {split}");
    let neck = p[joint("neck")];
    let shoulders_y = (s.y + p[joint("r_shoulder")].y) / 2.0;
    let h = 1340.0;
    assert!(
        (neck.y - shoulders_y - 0.0235 * h).abs() < 0.1
            && (neck.z - (25.0 + 0.0031 * h)).abs() < 0.1
            && neck.x.abs() < 0.1,
        "neck {neck}, shoulders at {shoulders_y}"
    );
    for (hip, side) in [("l_hip", 1.0f32), ("r_hip", -1.0)] {
        let q = p[joint(hip)];
        assert!(
            (q.x * side - 97.94).abs() < 1.0 && (q.z - (10.72 + 0.0058 * h)).abs() < 0.1,
            "{hip} {q}"
        );
    }
    // The spine by the tracker's definition: 0.60 of the height up, 0.004 of it behind the hips.
    let spine = p[joint("spine")];
    let hips_z = (p[joint("l_hip")].z + p[joint("r_hip")].z) / 2.0;
    assert!(
        spine.x.abs() < 1e-3
            && (spine.y - 0.60 * h).abs() < 0.1
            && (spine.z - (hips_z - 0.004 * h)).abs() < 0.1,
        "spine {spine}"
    );
    assert!(
        (w.y - s.y - 0.0040 * h).abs() < 1e-2 && (w.z - s.z - 0.0019 * h).abs() < 1e-2,
        "{s} {e} {w}"
    );
    assert!(w.x > e.x && e.x > s.x);
    let (rs, rw) = (p[joint("r_shoulder")], p[joint("r_wrist")]);
    assert!((rs.x + s.x).abs() < 0.1 && (rw.x + w.x).abs() < 0.1 && (rw.y - w.y).abs() < 0.1);
    // The arm box went with the upper arm: it now lies along X, at the shoulder's height.
    let arm = &m.mesh.positions[8..16];
    for q in arm {
        assert!((q.y - s.y).abs() < 60.0, "arm vertex {q} vs shoulder {s}");
    }
    let arm_x = arm.iter().map(|q| q.x).fold(f32::MIN, f32::max);
    assert!(arm_x > s.x + 40.0, "{arm_x}");
    // The torso did not move.
    assert!(m.mesh.positions[..8].iter().all(|q| q.y < 1321.0));
    PoseMap::new(&rig.skeleton).unwrap();
}

#[test]
fn a_broken_asset_is_named() {
    let dir = tempfile::tempdir().unwrap();
    write_fake_assets(dir.path());
    let target = dir
        .path()
        .join("targets/macrodetails/asian-male-young.target");
    std::fs::write(&target, "0 0 0\n").unwrap();
    let e = err(makehuman::build(dir.path(), &Sliders::NEUTRAL));
    assert!(
        e.contains("asian-male-young.target") && e.contains("line 1"),
        "{e}"
    );

    std::fs::remove_file(&target).unwrap();
    let e = err(makehuman::build(dir.path(), &Sliders::NEUTRAL));
    assert!(
        e.contains("asian-male-young.target") && e.contains("no such target"),
        "{e}"
    );
    std::fs::write(target.with_extension("target.gz"), b"").unwrap();
    let e = err(makehuman::build(dir.path(), &Sliders::NEUTRAL));
    assert!(e.contains("gzip") && e.contains("fetch-makehuman"), "{e}");

    let dir = tempfile::tempdir().unwrap();
    write_fake_assets(dir.path());
    let rig = dir.path().join("rigs/standard/rig.default.json");
    let text = std::fs::read_to_string(&rig).unwrap();
    std::fs::write(&rig, text.replace("\"foot.L\":", "\"heel.L\":")).unwrap();
    let e = err(makehuman::build(dir.path(), &Sliders::NEUTRAL));
    assert!(
        e.contains("rig.default.json") || e.contains("foot.L"),
        "{e}"
    );

    let dir = tempfile::tempdir().unwrap();
    write_fake_assets(dir.path());
    let w = dir.path().join("rigs/standard/weights.default.json");
    std::fs::write(&w, "{\"weights\": {\"tail\": [[0, 1.0]]}}").unwrap();
    let e = err(makehuman::build(dir.path(), &Sliders::NEUTRAL));
    assert!(e.contains("\"tail\""), "{e}");
}

// ---------------------------------------------------------------------------------------------
// The real MPFB2 assets (skipped without the cache).

fn cache() -> Option<PathBuf> {
    let dir = makehuman::cache_dir();
    if dir.is_none() {
        eprintln!(
            "skipping: no MakeHuman assets in {} (run pipeline/fetch-makehuman)",
            makehuman::default_dir()
                .map(|d| d.display().to_string())
                .unwrap_or_else(|| "$HOME/.cache/avatar/makehuman".into())
        );
    }
    dir
}

/// Bodies built once per test binary (each build reads ~10 MB of assets).
fn real(spec: &'static str) -> Option<&'static Model> {
    static CACHE: OnceLock<std::sync::Mutex<Vec<(&'static str, &'static Model)>>> = OnceLock::new();
    let dir = cache()?;
    let cache = CACHE.get_or_init(Default::default);
    let mut built = cache.lock().unwrap();
    if let Some((_, m)) = built.iter().find(|(s, _)| *s == spec) {
        return Some(m);
    }
    let t = std::time::Instant::now();
    let m: &'static Model = Box::leak(Box::new(makehuman::build_spec(&dir, spec).unwrap()));
    eprintln!("makehuman:{spec} built in {:?}", t.elapsed());
    built.push((spec, m));
    Some(m)
}

fn height_mm(m: &Model) -> f32 {
    m.mesh.bounds().unwrap().size().y
}

#[test]
fn real_neutral_body_is_closed_rigged_and_on_the_floor() {
    let Some(m) = real("") else { return };
    m.validate().unwrap();
    let topo = m.mesh.topology();
    eprintln!(
        "makehuman neutral: {} vertices, {} triangles, {topo:?}, volume {:.1} L",
        m.mesh.vertex_count(),
        m.mesh.triangle_count(),
        m.mesh.signed_volume() / 1e6
    );
    assert!(topo.is_watertight_manifold(), "{topo:?}");
    assert_eq!(m.mesh.vertex_count(), 13380);
    assert!(m.mesh.signed_volume() > 40e6, "{}", m.mesh.signed_volume());
    let rig = m.rig.as_ref().unwrap();
    assert!(
        rig.skin.max_sum_error() < 1e-5,
        "{}",
        rig.skin.max_sum_error()
    );
    assert_eq!(rig.skeleton.len(), 21);
    let b = m.mesh.bounds().unwrap();
    assert!(b.min.y.abs() < 1e-3, "feet at {}", b.min.y);
    let p = rest(m);
    assert!(
        p[0].x.abs() < 1e-3 && p[0].z.abs() < 1e-3,
        "pelvis {}",
        p[0]
    );
    // Symmetric, and the body faces +Z with its left at +X.
    assert!(p[joint("l_hip")].x > 50.0 && (p[joint("l_hip")].x + p[joint("r_hip")].x).abs() < 1.0);
    assert!(p[joint("l_toe")].z > p[joint("l_ankle")].z + 80.0);
    let nose_z = m
        .mesh
        .positions
        .iter()
        .filter(|q| q.y > p[joint("head")].y)
        .map(|q| q.z)
        .fold(f32::MIN, f32::max);
    assert!(nose_z > 80.0, "{nose_z}");
    // Joints go up the body in order.
    let ys: Vec<f32> = [
        "l_ankle", "l_knee", "l_hip", "pelvis", "spine", "chest", "neck", "head",
    ]
    .iter()
    .map(|n| p[joint(n)].y)
    .collect();
    assert!(ys.windows(2).all(|w| w[0] < w[1]), "{ys:?}");
    // Every joint lies inside the skin's bounds.
    for (n, q) in JOINT_NAMES.iter().zip(&p) {
        assert!(
            (b.min.x..=b.max.x).contains(&q.x) && (b.min.z..=b.max.z).contains(&q.z),
            "{n} at {q}"
        );
    }
}

#[test]
fn real_heights_follow_the_sliders() {
    // Bounding-box heights of MPFB's mix of these targets, computed independently from the
    // asset files (see docs/makehuman.md); the base mesh itself is 1666 mm.
    for (spec, want) in [
        ("", 1659.4),
        ("female", 1590.5),
        ("male", 1729.8),
        ("height=0", 1299.8),
        ("height=1", 2367.7),
    ] {
        let Some(m) = real(spec) else { return };
        let h = height_mm(m);
        eprintln!("makehuman:{spec}: height {h:.1} mm");
        assert!((h - want).abs() < 30.0, "{spec}: {h} mm, expected {want}");
    }
    let (Some(lo), Some(mid), Some(hi)) = (real("height=0"), real(""), real("height=1")) else {
        return;
    };
    assert!(height_mm(lo) + 100.0 < height_mm(mid) && height_mm(mid) + 100.0 < height_mm(hi));
}

#[test]
fn real_arms_are_horizontal_in_the_t_pose() {
    let Some(m) = real("") else { return };
    let p = rest(m);
    for s in ["l", "r"] {
        let j = |n: &str| p[joint(&format!("{s}_{n}"))];
        let (sh, el, wr) = (j("shoulder"), j("elbow"), j("wrist"));
        assert!((wr.y - sh.y).abs() < 30.0, "{s}: wrist {wr}, shoulder {sh}");
        assert!((el.y - sh.y).abs() < 30.0, "{s}: elbow {el}, shoulder {sh}");
        let out = if s == "l" { 1.0 } else { -1.0 };
        assert!(
            wr.x * out > el.x * out && el.x * out > sh.x * out,
            "{s}: {sh} {el} {wr}"
        );
        // Arm span about the height, as in people.
        let reach = m
            .mesh
            .positions
            .iter()
            .map(|q| q.x * out)
            .fold(f32::MIN, f32::max);
        assert!(reach > wr.x * out + 120.0, "{s}: fingertips at {reach}");
    }
    let span = m.mesh.bounds().unwrap().size().x;
    assert!((span / height_mm(m) - 1.0).abs() < 0.06, "span {span}");
}

#[test]
fn real_hands_are_weighted_to_the_wrists() {
    let Some(m) = real("") else { return };
    let rig = m.rig.as_ref().unwrap();
    let p = rest(m);
    for (wrist, out) in [(joint("l_wrist"), 1.0f32), (joint("r_wrist"), -1.0)] {
        let mut count = 0;
        for (i, q) in m.mesh.positions.iter().enumerate() {
            if q.x * out > p[wrist].x * out + 20.0 {
                count += 1;
                let w: f32 = (0..4)
                    .filter(|&k| rig.skin.joints[i][k] as usize == wrist)
                    .map(|k| rig.skin.weights[i][k])
                    .sum();
                assert!(
                    w > 0.8,
                    "hand vertex {i} at {q}: {w} on {}",
                    JOINT_NAMES[wrist]
                );
            }
        }
        assert!(count > 1000, "{count} hand vertices");
    }
    // The feet's front goes to the toes, the head to the head.
    let toe_front = m
        .mesh
        .positions
        .iter()
        .enumerate()
        .filter(|(_, q)| q.z > p[joint("l_toe")].z + 30.0 && q.x > 0.0)
        .all(|(i, _)| rig.skin.joints[i][0] as usize == joint("l_toe"));
    assert!(toe_front);
    let top = m
        .mesh
        .positions
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.y.total_cmp(&b.1.y))
        .unwrap()
        .0;
    assert_eq!(rig.skin.joints[top][0] as usize, joint("head"));
}

#[test]
fn real_gender_changes_the_shape() {
    let (Some(f), Some(m)) = (real("gender=0"), real("gender=1")) else {
        return;
    };
    // Hip breadth of the skin over the shoulder joints' breadth.
    let ratio = |b: &Model| {
        let p = rest(b);
        let hips = width_at(b, p[joint("l_hip")].y - 30.0, 10.0);
        hips / (p[joint("l_shoulder")].x - p[joint("r_shoulder")].x)
    };
    let (rf, rm) = (ratio(f), ratio(m));
    eprintln!("hip/shoulder breadth: female {rf:.3}, male {rm:.3}");
    assert!(rf > rm * 1.05, "female {rf}, male {rm}");
    assert!(height_mm(m) > height_mm(f) + 50.0);
}

#[test]
fn real_skeleton_drives_the_tracker_pose() {
    let Some(m) = real("") else { return };
    let skel = &m.rig.as_ref().unwrap().skeleton;
    let map = PoseMap::new(skel).unwrap();
    let rest_p = skel.rest_positions();
    let root = rest_p[map.root()].coords;
    let pose = Pose::rest(root, UnitQuaternion::identity());
    let mut g = Vec::new();
    map.globals_into(skel, &pose, &mut g);
    for (i, q) in rest_p.iter().enumerate() {
        let at = Point3::new(g[i][(0, 3)], g[i][(1, 3)], g[i][(2, 3)]);
        assert!((at - q).norm() < 1e-2, "{}: {at} vs {q}", JOINT_NAMES[i]);
    }
    // The rest transforms are pure translations with the avatar's axes.
    for j in skel.joints() {
        let r = j.rest_local.fixed_view::<3, 3>(0, 0);
        assert!(
            (r - nalgebra::Matrix3::identity()).norm() < 1e-6,
            "{}",
            j.name
        );
    }
}

#[test]
fn real_by_spec_uses_the_cache() {
    if cache().is_none() {
        return;
    }
    let m = makehuman::by_spec("female,weight=0.7").unwrap();
    m.validate().unwrap();
    let e = err(makehuman::by_spec("weight=0.7,bust=1"));
    assert!(e.contains("\"bust\""), "{e}");
}
