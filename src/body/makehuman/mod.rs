//! Optional bodies from MakeHuman's MPFB2 assets (CC0): the `hm08` base mesh shaped by the macro
//! sliders (gender, age, muscle, weight, height), rigged to the tracker skeleton, in a T-pose.
//!
//! The assets are not part of the tool: `pipeline/fetch-makehuman` puts them in a cache
//! (`$AVATAR_MAKEHUMAN_DIR`, else `$HOME/.cache/avatar/makehuman`). Everything here works on
//! that folder: `3dobjs/base.obj` (skin and `joint-*` helper cubes), `targets/macrodetails/`
//! (morph targets and `macro.json`), `rigs/standard/rig.default.json` and
//! `weights.default.json`. See `docs/makehuman.md` for the frames, the joint and weight mapping
//! and the slider mixing.
//!
//! Every file is read as hostile input: bad numbers, indices out of range, wrong JSON shapes or a
//! bone hierarchy with a cycle give an error naming the file, never a panic.

use super::human::{self, joint_index};
use super::skinning::{Blend, Skinner};
use super::{Model, Rig, SkinWeights};
use crate::mesh::Mesh;
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix4, Point3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

mod assets;
pub use assets::*;

/// Environment variable that overrides where the assets are cached.
pub const ENV_DIR: &str = "AVATAR_MAKEHUMAN_DIR";

/// The MPFB2 rig whose skin weights are used (`rigs/standard/{rig,weights}.default.json`).
pub const RIG: &str = "default";

/// MakeHuman's unit is the decimetre; ours the millimetre.
const MM_PER_UNIT: f32 = 100.0;

/// Weights below this are dropped from the target mix, as MPFB does (its `cutoff`).
const MIX_CUTOFF: f32 = 0.01;

/// No asset file comes near this; a larger one is refused before it is read.
const MAX_FILE_BYTES: u64 = 256 << 20;

/// MakeHuman's macro sliders, each 0..1 as in MakeHuman and MPFB (0.5 everywhere is the neutral
/// default human: half male, 25 years, average muscle, weight and height).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sliders {
    /// 0 female, 1 male.
    pub gender: f32,
    /// 0 = 1 year, 0.1875 = 11 years, 0.5 = 25 years, 1 = 90 years (linear in between).
    pub age: f32,
    /// 0 minimal, 0.5 average, 1 maximal muscle tone.
    pub muscle: f32,
    /// 0 minimal, 0.5 average, 1 maximal body mass for the height.
    pub weight: f32,
    /// 0 shortest, 0.5 average for the gender and age, 1 tallest (MakeHuman's range is wide:
    /// about 1.30 m to 2.37 m for the neutral body).
    pub height: f32,
}

impl Default for Sliders {
    fn default() -> Self {
        Sliders::NEUTRAL
    }
}

/// Slider names as `parse_spec` accepts them.
pub const SLIDER_NAMES: [&str; 5] = ["gender", "age", "muscle", "weight", "height"];

/// Named slider settings `parse_spec` accepts (`default` is another name for `neutral`).
pub const PRESET_NAMES: [&str; 4] = ["neutral", "default", "male", "female"];

impl Sliders {
    pub const NEUTRAL: Sliders = Sliders {
        gender: 0.5,
        age: 0.5,
        muscle: 0.5,
        weight: 0.5,
        height: 0.5,
    };

    /// A named setting: `neutral`/`default`, `male` (gender 1), `female` (gender 0).
    pub fn preset(name: &str) -> Option<Sliders> {
        let n = name.to_ascii_lowercase();
        let gender = match n.as_str() {
            "neutral" | "default" => 0.5,
            "male" => 1.0,
            "female" => 0.0,
            _ => return None,
        };
        Some(Sliders {
            gender,
            ..Sliders::NEUTRAL
        })
    }

    /// The sliders in [`SLIDER_NAMES`] order.
    pub fn values(&self) -> [f32; 5] {
        [self.gender, self.age, self.muscle, self.weight, self.height]
    }

    /// The inverse of [`Sliders::values`].
    pub fn from_values(v: [f32; 5]) -> Sliders {
        let [gender, age, muscle, weight, height] = v;
        Sliders {
            gender,
            age,
            muscle,
            weight,
            height,
        }
    }

    fn slot(&mut self, name: &str) -> Option<&mut f32> {
        Some(match name {
            "gender" => &mut self.gender,
            "age" => &mut self.age,
            "muscle" => &mut self.muscle,
            "weight" => &mut self.weight,
            "height" => &mut self.height,
            _ => return None,
        })
    }

    /// Every slider must be a finite number in 0..1.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in SLIDER_NAMES.iter().zip(self.values()) {
            if !(0.0..=1.0).contains(&v) {
                bail!("MakeHuman slider {name} = {v} is outside 0..1");
            }
        }
        Ok(())
    }
}

/// Parses slider settings such as `gender=1,age=0.5,weight=0.7`, `female`, or
/// `male,weight=0.8` (a preset first, then overrides). Empty means neutral.
pub fn parse_spec(spec: &str) -> Result<Sliders> {
    let mut s = Sliders::NEUTRAL;
    let mut given: Vec<&str> = Vec::new();
    for item in spec.split(',').map(str::trim).filter(|i| !i.is_empty()) {
        match item.split_once('=') {
            Some((key, value)) => {
                let key = key.trim();
                let lower = key.to_ascii_lowercase();
                let Some(slot) = s.slot(&lower) else {
                    bail!(
                        "unknown MakeHuman slider {key:?} (expected {})",
                        SLIDER_NAMES.join(", ")
                    );
                };
                let value = value.trim();
                let v: f32 = value.parse().map_err(|_| {
                    anyhow::anyhow!("MakeHuman slider {key}: {value:?} is not a number")
                })?;
                if !(0.0..=1.0).contains(&v) {
                    bail!("MakeHuman slider {key} = {value} is outside 0..1");
                }
                if given.iter().any(|g| g.eq_ignore_ascii_case(key)) {
                    bail!("MakeHuman slider {key} is given twice");
                }
                given.push(key);
                *slot = v;
            }
            None => {
                if !given.is_empty() {
                    bail!("MakeHuman preset {item:?} must come before the key=value sliders");
                }
                let Some(p) = Sliders::preset(item) else {
                    bail!(
                        "unknown MakeHuman preset {item:?} (expected {} or key=value with keys {})",
                        PRESET_NAMES.join(", "),
                        SLIDER_NAMES.join(", ")
                    );
                };
                s = p;
            }
        }
    }
    Ok(s)
}

/// Where the cache is or would be: `$AVATAR_MAKEHUMAN_DIR` when set and not empty, else
/// `$HOME/.cache/avatar/makehuman`; `None` when neither variable is set.
pub fn default_dir() -> Option<PathBuf> {
    match std::env::var_os(ENV_DIR) {
        Some(d) if !d.is_empty() => Some(PathBuf::from(d)),
        _ => std::env::var_os("HOME")
            .filter(|h| !h.is_empty())
            .map(|h| PathBuf::from(h).join(".cache/avatar/makehuman")),
    }
}

/// The cache folder when it holds the assets (its `3dobjs/base.obj` exists).
pub fn cache_dir() -> Option<PathBuf> {
    default_dir().filter(|d| d.join("3dobjs/base.obj").is_file())
}

/// A body from what follows `makehuman:` in a model spec (see [`parse_spec`]), built from the
/// cache ([`default_dir`]).
pub fn by_spec(spec: &str) -> Result<Model> {
    match default_dir() {
        Some(dir) => build_spec(&dir, spec),
        None => {
            parse_spec(spec)?;
            bail!(
                "the MakeHuman assets cannot be found: neither ${ENV_DIR} nor $HOME is set (run \
                 pipeline/fetch-makehuman, or set {ENV_DIR} to where they are)"
            )
        }
    }
}

/// [`by_spec`] with the assets in `dir`; a folder without them gives the error that says how to
/// fetch them.
pub fn build_spec(dir: &Path, spec: &str) -> Result<Model> {
    let sliders = parse_spec(spec)?;
    if !dir.join("3dobjs/base.obj").is_file() {
        bail!(
            "the MakeHuman assets are not in {}: run pipeline/fetch-makehuman (or set {ENV_DIR} \
             to where they are)",
            dir.display()
        );
    }
    build(dir, &sliders).with_context(|| format!("MakeHuman body from {}", dir.display()))
}

/// Builds the body for `sliders` from the assets in `dir` (see the module docs).
pub fn build(dir: &Path, sliders: &Sliders) -> Result<Model> {
    Morph::load(dir)?.model(sliders)
}

/// The assets read once, for building many bodies: a template whose sliders are fitted to a scan
/// builds a few hundred. Targets are read the first time a slider setting needs them and kept.
#[derive(Debug)]
pub struct Morph {
    dir: PathBuf,
    base: BaseMesh,
    config: MacroConfig,
    bones: Vec<Bone>,
    bone_weights: BoneWeights,
    targets: Mutex<HashMap<String, Arc<Target>>>,
}

impl Morph {
    /// Reads the base mesh, the macro configuration and the rig from the assets in `dir`.
    pub fn load(dir: &Path) -> Result<Morph> {
        let base = read_base_obj(&dir.join("3dobjs/base.obj"))?;
        let n = base.positions.len();
        let macro_path = dir.join("targets/macrodetails/macro.json");
        let config = parse_macro_config(&read_capped(&macro_path)?)
            .with_context(|| format!("{}", macro_path.display()))?;
        let rig_dir = dir.join("rigs/standard");
        let rig_path = rig_dir.join(format!("rig.{RIG}.json"));
        let bones = parse_rig(&read_capped(&rig_path)?)
            .with_context(|| format!("{}", rig_path.display()))?;
        let weights_path = rig_dir.join(format!("weights.{RIG}.json"));
        let bone_weights = parse_weights(&read_capped(&weights_path)?, n)
            .with_context(|| format!("{}", weights_path.display()))?;
        Ok(Morph {
            dir: dir.to_path_buf(),
            base,
            config,
            bones,
            bone_weights,
            targets: Mutex::new(HashMap::new()),
        })
    }

    /// [`Morph::load`] from the cache ([`cache_dir`]), or the error that says how to fetch it.
    pub fn from_cache() -> Result<Morph> {
        match cache_dir() {
            Some(dir) => Morph::load(&dir),
            None => bail!(
                "the MakeHuman assets are not installed: run pipeline/fetch-makehuman (or set \
                 {ENV_DIR} to where they are)"
            ),
        }
    }

    /// The rigged T-pose body for `sliders` (mm, avatar frame, feet on y = 0), its joints at the
    /// tracker's definitions ([`JointSet::Tracker`]).
    pub fn model(&self, sliders: &Sliders) -> Result<Model> {
        self.model_with(sliders, JointSet::Tracker)
    }

    /// [`Morph::model`] with the rest joints of `joints`: the skin and weights are the same.
    pub fn model_with(&self, sliders: &Sliders, joints: JointSet) -> Result<Model> {
        let positions = self.positions(sliders)?;
        shape_to_model(
            &self.base,
            &positions,
            &self.bones,
            &self.bone_weights,
            joints,
        )
    }

    /// Every vertex of the base mesh (skin, helpers and joint cubes) shaped by `sliders`, in the
    /// file's frame and unit (decimetres, A-pose).
    pub fn positions(&self, sliders: &Sliders) -> Result<Vec<Point3<f32>>> {
        sliders.validate()?;
        let stack = target_stack(&self.config, sliders)?;
        let n = self.base.positions.len();
        let targets_dir = self.dir.join("targets");
        let missing: Vec<&str> = {
            let cache = self.targets.lock().unwrap_or_else(|e| e.into_inner());
            stack
                .iter()
                .map(|(name, _)| name.as_str())
                .filter(|name| !cache.contains_key(*name))
                .collect()
        };
        // Targets are independent files: read them in parallel, add them in stack order.
        let read: Vec<(String, Target)> = missing
            .par_iter()
            .map(|name| Ok((name.to_string(), read_target(&targets_dir, name, n)?)))
            .collect::<Result<_>>()?;
        let targets: Vec<Arc<Target>> = {
            let mut cache = self.targets.lock().unwrap_or_else(|e| e.into_inner());
            for (name, t) in read {
                cache.insert(name, Arc::new(t));
            }
            stack.iter().map(|(name, _)| cache[name].clone()).collect()
        };
        let mut positions = self.base.positions.clone();
        for (target, (_, w)) in targets.iter().zip(&stack) {
            for (i, d) in target.iter() {
                if let Some(p) = positions.get_mut(*i as usize) {
                    *p += d * *w;
                }
            }
        }
        Ok(positions)
    }
}

/// Where a built body's rest joints are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointSet {
    /// Moved to the tracker's definitions, as the built-in bodies have them (`torso_definitions`,
    /// `CALIBRATED_OFFSETS`, `arm_definitions`, `human::place_spine`): what `makehuman:SPEC`
    /// builds.
    Tracker,
    /// MakeHuman's own: every joint at its bone's head cube (the table of `JOINT_BONES`), only
    /// carried into the T-pose. Their heads are the heads of the `cmu_mb` rig's bones of the
    /// same cubes (`Neck` = `joint-neck`, `RightArm` = `joint-r-shoulder`, `RightForeArm` =
    /// `joint-r-elbow`, `RightHand` = `joint-r-hand`, `RightUpLeg` = `joint-r-upper-leg`,
    /// `RightLeg` = `joint-r-knee`, `RightFoot` = `joint-r-ankle`), the joints an independent
    /// generator of MakeHuman bodies reports as their truth (`docs/makehuman.md`).
    Cubes,
}

/// The rigged T-pose model from the morphed base mesh (file unit and frame).
fn shape_to_model(
    base: &BaseMesh,
    positions: &[Point3<f32>],
    bones: &[Bone],
    bone_weights: &BoneWeights,
    joint_set: JointSet,
) -> Result<Model> {
    let mut joints_a = joints_at_head_cubes(base, positions, bones)?;
    let BodySkin {
        mut mesh,
        new_index,
        vertices,
    } = extract_body_skin(base, positions)?;
    let skin_height = {
        let (lo, hi) = mesh
            .positions
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.y), hi.max(p.y))
            });
        hi - lo
    };
    if joint_set == JointSet::Tracker {
        torso_definitions(&mut joints_a, skin_height);
    }
    let joints_a = move_to_avatar_frame(&mut mesh, &joints_a)?;
    let skin = tracker_skin_weights(bones, bone_weights, &new_index, vertices)?;

    // A-pose to T-pose: skin the mesh with the A-pose rig to the T-pose, then rest the rig there.
    let (globals, mut joints_t) = t_pose_globals(&joints_a);
    if joint_set == JointSet::Tracker {
        calibrated_definitions(&mut joints_t, skin_height * MM_PER_UNIT);
        arm_definitions(&mut joints_t);
    }
    let rig_a = Rig::from_rest(human::skeleton_from_positions(&joints_a), skin);
    let mut posed = Vec::new();
    Skinner::new().skin(
        &rig_a,
        &mesh.positions,
        &globals,
        Blend::DualQuaternion,
        &mut posed,
    );
    mesh.positions = posed;
    let Rig { skin, .. } = rig_a;
    let rig = Rig::from_rest(human::skeleton_from_positions(&joints_t), skin);
    mesh.compute_normals();
    let model = Model {
        mesh,
        rig: Some(rig),
    };
    model.validate().context("the built MakeHuman model")?;
    Ok(model)
}

/// The `body` group as a mesh of its own, and where its vertices came from.
struct BodySkin {
    mesh: Mesh,
    /// The base mesh's vertex index to the skin's, `u32::MAX` for none.
    new_index: Vec<u32>,
    /// How many vertices the skin has.
    vertices: usize,
}

/// Each tracker joint at its bones' head cubes, after the targets moved them.
fn joints_at_head_cubes(
    base: &BaseMesh,
    positions: &[Point3<f32>],
    bones: &[Bone],
) -> Result<[Point3<f32>; 21]> {
    let mut joints_a = [Point3::origin(); 21];
    for (k, (joint, names)) in JOINT_BONES.iter().enumerate() {
        let mut sum = Vector3::zeros();
        for name in names.iter() {
            let Some(b) = bones.iter().find(|b| b.name == *name) else {
                bail!("the rig has no bone {name:?} (for the tracker joint {joint})");
            };
            let Some(cube) = &b.head_cube else {
                bail!("bone {name:?} is not placed by a joint cube");
            };
            sum += base.centroid(cube, positions)?.coords;
        }
        joints_a[k] = Point3::from(sum / names.len() as f32);
    }
    Ok(joints_a)
}

/// The skin: the `body` group, its vertices renumbered in file order.
fn extract_body_skin(base: &BaseMesh, positions: &[Point3<f32>]) -> Result<BodySkin> {
    let Some(body) = base.group("body") else {
        bail!("base.obj has no `body` group");
    };
    let mut new_index = vec![u32::MAX; positions.len()];
    let mut used: Vec<u32> = body.faces.iter().flatten().copied().collect();
    used.sort_unstable();
    used.dedup();
    for (k, &i) in used.iter().enumerate() {
        new_index[i as usize] = k as u32;
    }
    let mut mesh = Mesh {
        positions: used.iter().map(|&i| positions[i as usize]).collect(),
        ..Mesh::default()
    };
    for f in &body.faces {
        let f: Vec<u32> = f.iter().map(|&i| new_index[i as usize]).collect();
        triangulate(&mesh.positions, &f, &mut mesh.triangles);
    }
    Ok(BodySkin {
        mesh,
        new_index,
        vertices: used.len(),
    })
}

/// MakeHuman's frame is already ours in direction (+Y up, facing +Z, +X the subject's left):
/// checks it, then scales to mm and puts the feet on y = 0, the pelvis at x = z = 0, the
/// triangles facing out. Returns the joints moved with the mesh.
fn move_to_avatar_frame(
    mesh: &mut Mesh,
    joints_a: &[Point3<f32>; 21],
) -> Result<[Point3<f32>; 21]> {
    check_orientation(joints_a)?;
    let min_y = mesh
        .positions
        .iter()
        .map(|p| p.y)
        .fold(f32::INFINITY, f32::min);
    let origin = Vector3::new(joints_a[0].x, min_y, joints_a[0].z);
    let to_mm = |p: &Point3<f32>| Point3::from((p.coords - origin) * MM_PER_UNIT);
    for p in &mut mesh.positions {
        *p = to_mm(p);
    }
    let joints_a = joints_a.map(|p| to_mm(&p));
    if mesh.signed_volume() < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    Ok(joints_a)
}

/// Each bone's weights summed into the tracker joint that moves it.
fn tracker_skin_weights(
    bones: &[Bone],
    bone_weights: &BoneWeights,
    new_index: &[u32],
    vertices: usize,
) -> Result<SkinWeights> {
    let joint_of = tracker_joint_of_bones(bones)?;
    let mut lists: Vec<Vec<(usize, f32)>> = vec![Vec::new(); vertices];
    for (bone, list) in bone_weights {
        let Some(b) = bones.iter().position(|x| &x.name == bone) else {
            bail!("the weights name bone {bone:?}, which the rig lacks");
        };
        for &(v, w) in list {
            if let Some(&k) = new_index.get(v as usize)
                && k != u32::MAX
            {
                lists[k as usize].push((joint_of[b], w));
            }
        }
    }
    Ok(SkinWeights::from_lists(&lists, 0))
}

/// How far the hip joints move towards the midline and forwards (fractions of the height) from
/// MPFB2's `upperleg01` heads, which sit lateral of and behind the femoral heads' centres (the
/// built-in body's, and Harrington et al. 2007's regression: about 0.33 of the pelvis width plus
/// 7 mm from the midline, i.e. near 0.05 of the stature).
const HIP_INWARD: f32 = 0.009;
const HIP_FORWARD: f32 = 0.008;

/// Moves the torso joints whose MPFB2 bone heads are not where `docs/skeleton.md` defines the
/// tracker joint (`joints` in the file's frame and unit, A-pose; `height` the skin's):
/// - `neck` is the base of the neck, where BODY_25's neck keypoint is: between the shoulders,
///   level with the top of the sternum, at the centre of the thoracic inlet. MPFB2's `neck01`
///   starts at the seventh cervical vertebra, about 0.03 of the height higher and at the back.
///   The joint goes to the shoulder line (T-pose) plus [`human::NECK_ABOVE_SHOULDERS`],
///   midway between the spine there (the line from `spine01`'s head to `neck01`'s) and the
///   clavicles' inner ends (the front of the inlet).
/// - the hips: [`HIP_INWARD`], [`HIP_FORWARD`].
///
/// Muscle and weight leave the joint cubes alone, so these offsets are fractions of the height,
/// not of the skin's girths: fat does not move a joint.
fn torso_definitions(joints: &mut [Point3<f32>; 21], height: f32) {
    let [chest, neck, ls, rs, lc, rc, pelvis] = [
        "chest",
        "neck",
        "l_shoulder",
        "r_shoulder",
        "l_collar",
        "r_collar",
        "pelvis",
    ]
    .map(joint_index);
    let (_, t) = t_pose_globals(joints);
    let y = (t[ls].y + t[rs].y) / 2.0 + human::NECK_ABOVE_SHOULDERS * height;
    let (c, n) = (joints[chest], joints[neck]);
    if n.y - c.y > f32::EPSILON {
        let s = ((y - c.y) / (n.y - c.y)).clamp(0.0, 1.0);
        let spine = c + (n - c) * s;
        let front_z = (joints[lc].z + joints[rc].z) / 2.0;
        joints[neck] = Point3::new(spine.x, spine.y, (spine.z + front_z) / 2.0);
    }
    for (hip, side) in [("l_hip", 1.0f32), ("r_hip", -1.0)] {
        let h = joint_index(hip);
        joints[h].x -= side * HIP_INWARD * height;
        joints[h].z = joints[pelvis].z + HIP_FORWARD * height;
    }
}

/// Where the built-in body's definitions put the neck, shoulders, hips, knees and ankles
/// relative to MPFB2's (after `torso_definitions`), T-pose, fractions of the height: `(joint,
/// [lateral, up, forward])`, mirrored for the right side.
///
/// Measured, not derived: the built-in template fitted to seven MakeHuman bodies outside the
/// rig benchmark (`neutral`, `male`, `female` and four mixed sliders) placed these joints
/// consistently off MakeHuman's own, by the means below (spread 0.001-0.003 of the height), and
/// MakeHuman's template fitted to the built-in presets was off the opposite way. An offset
/// seen from both sides is a difference of definition, not of fit (`docs/makehuman.md`,
/// "Joints"). Offsets seen from one side only (the hips' and knees' breadth, the knee's height)
/// are left alone.
const CALIBRATED_OFFSETS: [(&str, [f32; 3]); 5] = [
    ("neck", [0.0, 0.0, 0.0031]),
    ("shoulder", [0.0083, -0.0040, -0.0019]),
    ("hip", [0.0, 0.0, 0.0058]),
    ("knee", [0.0, 0.0, -0.0012]),
    ("ankle", [0.0, 0.0, -0.0064]),
];

/// Applies [`CALIBRATED_OFFSETS`] to the T-pose joints (mm, feet on y = 0; `height_mm` the
/// skin's), then puts the spine where `human::spine_position` defines it (MPFB2's `spine03`
/// head lies 40-45 mm behind that and 0.59-0.61 of the height up, body to body) and the neck
/// back to [`human::NECK_ABOVE_SHOULDERS`] above the moved shoulders. Only the rest joints
/// move; the skin, already in its T-pose, stays.
fn calibrated_definitions(joints: &mut [Point3<f32>; 21], height_mm: f32) {
    for (name, [lateral, up, forward]) in CALIBRATED_OFFSETS {
        let sides: &[(String, f32)] = if name == "neck" {
            &[("neck".to_string(), 0.0)]
        } else {
            &[(format!("l_{name}"), 1.0), (format!("r_{name}"), -1.0)]
        };
        for (joint, sign) in sides {
            let j = &mut joints[joint_index(joint)];
            *j += Vector3::new(sign * lateral, up, forward) * height_mm;
        }
    }
    human::place_spine(joints, 0.0, height_mm);
    // The shoulders moved: the neck keeps its height above them.
    human::place_neck(joints, height_mm);
}

/// The elbows on the straightened arm, at [`human::ELBOW_SPLIT`] of the way from the shoulder to
/// the wrist. MPFB2's `lowerarm01` head makes the upper arm as long as the forearm (0.146 of the
/// height), where the humerus is about 1.2 times the forearm (Trotter and Gleser's bone lengths:
/// shoulder to elbow centre near 0.17 of the stature). MakeHuman's mesh is straightened at its
/// own elbow (`t_pose_globals`); only the rest joint moves.
fn arm_definitions(joints: &mut [Point3<f32>; 21]) {
    human::place_elbows(joints);
}

/// Quads split along their shorter diagonal; larger polygons as fans.
fn triangulate(pos: &[Point3<f32>], f: &[u32], out: &mut Vec<[u32; 3]>) {
    let p = |i: u32| pos[i as usize];
    if let [a, b, c, d] = *f {
        if (p(a) - p(c)).norm_squared() <= (p(b) - p(d)).norm_squared() {
            out.extend([[a, b, c], [a, c, d]]);
        } else {
            out.extend([[a, b, d], [b, c, d]]);
        }
        return;
    }
    for k in 1..f.len().saturating_sub(1) {
        out.push([f[0], f[k], f[k + 1]]);
    }
}

/// The assets must be upright, facing +Z, with the subject's left at +X (as MakeHuman's are).
fn check_orientation(j: &[Point3<f32>; 21]) -> Result<()> {
    let at = |n: &str| j[joint_index(n)];
    let ok_up = at("head").y > at("pelvis").y && at("pelvis").y > at("l_ankle").y;
    let ok_left = at("l_shoulder").x > at("r_shoulder").x && at("l_hip").x > at("r_hip").x;
    let ok_front = at("l_toe").z > at("l_ankle").z && at("r_toe").z > at("r_ankle").z;
    if !(ok_up && ok_left && ok_front) {
        bail!(
            "the joint cubes are not upright (+Y), left at +X and facing +Z as MakeHuman's are \
             (up {ok_up}, left {ok_left}, front {ok_front})"
        );
    }
    Ok(())
}

/// How much of the arm's lift into the T-pose turns at the collar rather than at the shoulder.
/// Lifting at the shoulder alone creases the skin at the base of the neck (MakeHuman's weights
/// there mix the upper arm with the neck and chest); a quarter at the collar, as the shoulder
/// girdle does, keeps it smooth at the cost of a slight shrug.
const COLLAR_SHARE: f32 = 0.25;

/// Globals of the tracker skeleton (rest = `a`, pure translations) for the pose that lifts each
/// arm horizontal and straightens the elbow (upper arm and forearm along +-X), and the joint
/// positions in that pose.
fn t_pose_globals(a: &[Point3<f32>; 21]) -> (Vec<Matrix4<f32>>, [Point3<f32>; 21]) {
    let mut local = [UnitQuaternion::<f32>::identity(); 21];
    for (side, sign) in [("l", 1.0f32), ("r", -1.0)] {
        let sh = joint_index(&format!("{side}_shoulder"));
        let el = joint_index(&format!("{side}_elbow"));
        let wr = joint_index(&format!("{side}_wrist"));
        let out = Vector3::x() * sign;
        let cl = joint_index(&format!("{side}_collar"));
        let upper = rotation_onto(&(a[el] - a[sh]), &out);
        let fore = rotation_onto(&(a[wr] - a[el]), &out);
        let lift = UnitQuaternion::identity().slerp(&upper, COLLAR_SHARE);
        local[cl] = lift;
        local[sh] = lift.inverse() * upper;
        local[el] = upper.inverse() * fore;
    }
    let mut rot = [UnitQuaternion::<f32>::identity(); 21];
    let mut pos = *a;
    let mut globals = Vec::with_capacity(21);
    for (i, parent) in human::JOINT_PARENTS.iter().enumerate() {
        if let Some(p) = *parent {
            pos[i] = pos[p] + rot[p] * (a[i] - a[p]);
            rot[i] = rot[p] * local[i];
        } else {
            rot[i] = local[i];
        }
        globals.push(Translation3::from(pos[i].coords).to_homogeneous() * rot[i].to_homogeneous());
    }
    (globals, pos)
}

/// The shortest rotation taking direction `from` onto `to` (identity for a degenerate `from`).
fn rotation_onto(from: &Vector3<f32>, to: &Vector3<f32>) -> UnitQuaternion<f32> {
    UnitQuaternion::rotation_between(from, to).unwrap_or_else(|| {
        if from.dot(to) < 0.0 {
            // Opposite: half a turn about Y keeps the arm in the horizontal plane.
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f32::consts::PI)
        } else {
            UnitQuaternion::identity()
        }
    })
}

#[cfg(test)]
mod tests;
