//! MakeHuman bodies with MakeHuman's own joints, for measuring `avatar rig` across body
//! families: for each `NAME=SPEC` (a `makehuman:` slider spec, e.g. `m1=male,age=0.6`) writes
//! `OUT/NAME/mesh.ply` (the T-pose skin, mm, avatar frame) and `OUT/NAME/joints.csv` (the 13
//! evaluation joints at their bones' head cubes, `makehuman::JointSet::Cubes`: the heads of the
//! `cmu_mb` rig's bones, as the validation data define them), `OUT/NAME/model.glb` (the body
//! rigged on those joints with MakeHuman's own skin weights: `avatar synth --person` films it,
//! and its ground truth is then MakeHuman's joints) and `OUT/NAME/base.xyz` (every vertex
//! of the shaped base mesh, decimetres, MakeHuman's frame, A-pose: `pipeline/makehuman_tpose.py`
//! poses it as MPFB2 does).
//!
//! With `--tracker-joints` the joints are the importer's moved to the tracker's definitions
//! (`JointSet::Tracker`, `docs/makehuman.md`: the spec's base of the neck, the calibrated
//! shoulders and hips) instead: in this T-pose (arms lifted a quarter at the collar) MakeHuman's
//! own shoulder cubes sit 0.037 of the height below its neck, where MPFB2's T-pose and the spec
//! have 0.023.
//!
//!   cargo run --release --example makehuman_truth -- OUT m1=male,age=0.6 f1=female,weight=0.3
//!
//! (`pipeline/makehuman_truth.rs`, registered as an example in `Cargo.toml`.)
use anyhow::{Context, Result, bail};
use avatar::body::makehuman::{JointSet, Morph, parse_spec};
use avatar::io::ply::{self, PlyEncoding};
use avatar::rig::{eval_joints, transfer::tracker_rig};
use std::fmt::Write;
use std::path::PathBuf;

fn main() -> Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    // `--tracker-joints`: the joints moved to the tracker's definitions (the spec's neck,
    // `JointSet::Tracker`) instead of the cubes.
    let set = match args.iter().position(|a| a == "--tracker-joints") {
        Some(i) => {
            args.remove(i);
            JointSet::Tracker
        }
        None => JointSet::Cubes,
    };
    let Some((out, specs)) = args.split_first() else {
        bail!("usage: makehuman_truth [--tracker-joints] OUT NAME=SPEC...");
    };
    let morph = Morph::from_cache()?;
    for item in specs {
        let Some((name, spec)) = item.split_once('=') else {
            bail!("{item:?}: expected NAME=SPEC");
        };
        let sliders = parse_spec(spec).with_context(|| item.clone())?;
        let model = morph.model_with(&sliders, set)?;
        let (joints, _) = tracker_rig(&model)?;
        let dir = PathBuf::from(out).join(name);
        std::fs::create_dir_all(&dir)?;
        ply::write(
            &dir.join("mesh.ply"),
            &model.mesh,
            PlyEncoding::BinaryLittleEndian,
        )?;
        let mut csv = String::from("joint;x;y;z\n");
        for (j, p) in eval_joints(&joints) {
            writeln!(csv, "{j};{:.3};{:.3};{:.3}", p.x, p.y, p.z)?;
        }
        std::fs::write(dir.join("joints.csv"), csv)?;
        avatar::io::model::save(&dir.join("model.glb"), &model)?;
        // The shaped base mesh (all vertices, file frame and unit) for posing elsewhere.
        let mut all = String::new();
        for p in morph.positions(&sliders)? {
            writeln!(all, "{} {} {}", p.x, p.y, p.z)?;
        }
        std::fs::write(dir.join("base.xyz"), all)?;
        println!("{}", dir.display());
    }
    Ok(())
}
