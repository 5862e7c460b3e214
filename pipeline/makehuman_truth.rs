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
//! With `--repose DIR...` it rigs, in each folder, the skin that `pipeline/makehuman_tpose.py`
//! posed as MPFB2 does (`mesh.ply`) on that pose's joints (`skeleton.csv`, the cmu_mb bones'
//! heads; the spine put where the tracker defines it) with the importer's skin weights from
//! the folder's `model.glb`, and rewrites `model.glb`: a body that `avatar synth` films with
//! MakeHuman's own joints in MPFB2's T-pose, the validation data's definitions.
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
    if let Some(i) = args.iter().position(|a| a == "--repose") {
        args.remove(i);
        if args.is_empty() {
            bail!("usage: makehuman_truth --repose DIR...");
        }
        for dir in &args {
            repose(&PathBuf::from(dir)).with_context(|| dir.clone())?;
            println!("{dir}");
        }
        return Ok(());
    }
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

/// The importer's model of `dir` (`model.glb`) with its skin replaced by MPFB2's T-pose of the
/// same vertices (`mesh.ply`) and its joints by that pose's (`skeleton.csv`).
fn repose(dir: &std::path::Path) -> Result<()> {
    use avatar::body::human::{self, JOINT_NAMES};
    use avatar::body::model::Rig;
    use nalgebra::Point3;
    use std::collections::HashSet;
    let mut model = avatar::io::model::load(&dir.join("model.glb"))?;
    let posed = avatar::io::ply::read(&dir.join("mesh.ply"))?;
    let named = avatar::io::ground_truth::read_named_joints(&dir.join("skeleton.csv"))?;
    let rig = model.rig.take().context("model.glb has no rig")?;
    let names: Vec<&str> = rig
        .skeleton
        .joints()
        .iter()
        .map(|j| j.name.as_str())
        .collect();
    if names != JOINT_NAMES {
        bail!("model.glb's skeleton is not the tracker's 21 joints in order");
    }
    // The same base-mesh vertices in the same order: the quads' sides are shared, whichever
    // diagonal each triangulation took (a quad's five edges, four of them sides).
    let edges = |tris: &[[u32; 3]]| -> HashSet<(u32, u32)> {
        tris.iter()
            .flat_map(|t| (0..3).map(move |i| (t[i].min(t[(i + 1) % 3]), t[i].max(t[(i + 1) % 3]))))
            .collect()
    };
    let ours = edges(&model.mesh.triangles);
    let theirs = edges(&posed.triangles);
    let shared = theirs.intersection(&ours).count() as f64 / theirs.len().max(1) as f64;
    if posed.positions.len() != model.mesh.positions.len() || shared < 0.75 {
        bail!(
            "mesh.ply is not model.glb's mesh in another pose ({} and {} vertices, {:.0}% of \
             edges shared)",
            posed.positions.len(),
            model.mesh.positions.len(),
            100.0 * shared
        );
    }
    let mut joints = [Point3::origin(); 21];
    for (k, name) in JOINT_NAMES.iter().enumerate() {
        joints[k] = named
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, p)| *p)
            .with_context(|| format!("skeleton.csv lacks {name}"))?;
    }
    let bounds = posed.bounds().context("mesh.ply has no vertices")?;
    human::place_spine(&mut joints, bounds.min.y, bounds.max.y - bounds.min.y);
    model.mesh.positions = posed.positions;
    model.mesh.compute_normals();
    model.rig = Some(Rig::from_rest(
        human::skeleton_from_positions(&joints),
        rig.skin,
    ));
    model.validate()?;
    avatar::io::model::save(&dir.join("model.glb"), &model)?;
    Ok(())
}
