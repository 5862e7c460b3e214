//! MakeHuman's asset files as the body is built from them: the base mesh (OBJ with its
//! groups), the targets and the macro sliders' mixing, the rig and its bone weights.

use super::*;

/// `base.obj` as MakeHuman indexes it: every `v` in file order (targets and weights use these
/// 0-based indices), and each group's polygons.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseMesh {
    /// In the file's unit (decimetres for MakeHuman).
    pub positions: Vec<Point3<f32>>,
    pub groups: Vec<BaseGroup>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct BaseGroup {
    pub name: String,
    /// Polygons as 0-based indices into [`BaseMesh::positions`].
    pub faces: Vec<Vec<u32>>,
}

impl BaseMesh {
    pub fn group(&self, name: &str) -> Option<&BaseGroup> {
        self.groups.iter().find(|g| g.name == name)
    }

    /// Mean of the distinct vertices of a group under `positions` (which may be morphed).
    pub(super) fn centroid(&self, name: &str, positions: &[Point3<f32>]) -> Result<Point3<f32>> {
        let Some(g) = self.group(name) else {
            bail!("base.obj has no group {name:?}");
        };
        let mut idx: Vec<u32> = g.faces.iter().flatten().copied().collect();
        idx.sort_unstable();
        idx.dedup();
        let mut sum = Vector3::<f64>::zeros();
        for &i in &idx {
            let Some(p) = positions.get(i as usize) else {
                bail!("group {name:?} uses vertex {i}, past the end");
            };
            sum += p.coords.cast::<f64>();
        }
        if idx.is_empty() {
            bail!("group {name:?} has no vertices");
        }
        Ok(Point3::from(sum / idx.len() as f64).cast::<f32>())
    }
}

/// Reads `base.obj` (see [`parse_base_obj`]).
pub fn read_base_obj(path: &Path) -> Result<BaseMesh> {
    let bytes = read_capped(path)?;
    parse_base_obj(&bytes).with_context(|| format!("{}", path.display()))
}

/// Parses OBJ text keeping the file's vertex numbering (unlike `io::obj`, which renumbers per
/// group and splits vertices at texture seams). Only `v`, `g`/`o` and `f` matter; faces before
/// any group belong to `default`. Negative (relative) indices are resolved; texture and normal
/// indices are ignored.
pub fn parse_base_obj(text: &[u8]) -> Result<BaseMesh> {
    let text = String::from_utf8_lossy(text);
    let mut positions: Vec<Point3<f32>> = Vec::new();
    let mut groups: Vec<BaseGroup> = Vec::new();
    let mut current: Option<usize> = None;
    for (n, line) in text.lines().enumerate() {
        let lineno = n + 1;
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let mut c = [0f32; 3];
                for (k, slot) in c.iter_mut().enumerate() {
                    let Some(w) = words.next() else {
                        bail!("line {lineno}: vertex has {k} coordinates, expected 3");
                    };
                    *slot = parse_finite(w).with_context(|| format!("line {lineno}"))?;
                }
                positions.push(Point3::from(c));
            }
            Some(kind @ ("g" | "o")) => {
                let name = words.collect::<Vec<_>>().join(" ");
                if name.is_empty() {
                    bail!("line {lineno}: `{kind}` without a name");
                }
                current = Some(group_slot(&mut groups, &name));
            }
            Some("f") => {
                let mut face = Vec::new();
                for w in words {
                    let first = w.split('/').next().unwrap_or("");
                    let i: i64 = first.parse().map_err(|_| {
                        anyhow::anyhow!("line {lineno}: face index {w:?} is not an integer")
                    })?;
                    let count = positions.len() as i64;
                    let resolved = match i {
                        0 => bail!("line {lineno}: face index 0 (OBJ counts from 1)"),
                        i if i > 0 => i - 1,
                        i => count + i,
                    };
                    if resolved < 0 || resolved >= count {
                        bail!(
                            "line {lineno}: face uses vertex {i}, but only {count} vertices are \
                             defined so far"
                        );
                    }
                    face.push(resolved as u32);
                }
                if face.len() < 3 {
                    bail!(
                        "line {lineno}: face has {} vertices, expected 3 or more",
                        face.len()
                    );
                }
                let g = match current {
                    Some(g) => g,
                    None => {
                        let g = group_slot(&mut groups, "default");
                        current = Some(g);
                        g
                    }
                };
                groups[g].faces.push(face);
            }
            _ => {}
        }
    }
    if positions.is_empty() {
        bail!("no vertices");
    }
    if u32::try_from(positions.len()).is_err() {
        bail!(
            "{} vertices are more than 32-bit indices hold",
            positions.len()
        );
    }
    Ok(BaseMesh { positions, groups })
}

pub(super) fn group_slot(groups: &mut Vec<BaseGroup>, name: &str) -> usize {
    match groups.iter().position(|g| g.name == name) {
        Some(i) => i,
        None => {
            groups.push(BaseGroup {
                name: name.to_owned(),
                faces: Vec::new(),
            });
            groups.len() - 1
        }
    }
}

pub(super) fn parse_finite(w: &str) -> Result<f32> {
    let v: f32 = w
        .parse()
        .map_err(|_| anyhow::anyhow!("{w:?} is not a number"))?;
    if !v.is_finite() {
        bail!("{w:?} is not a finite number");
    }
    Ok(v)
}

pub(super) fn read_capped(path: &Path) -> Result<Vec<u8>> {
    let meta =
        std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
    if meta.len() > MAX_FILE_BYTES {
        bail!(
            "{}: {} bytes is more than any MakeHuman asset ({MAX_FILE_BYTES} at most)",
            path.display(),
            meta.len()
        );
    }
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

/// One morph target: per-vertex offsets in the base mesh's frame and unit.
pub type Target = Vec<(u32, Vector3<f32>)>;

/// Parses a `.target` file: lines `vertex dx dy dz` (0-based vertex), `#` comments; every vertex
/// must be below `vertex_count`.
pub fn parse_target(text: &[u8], vertex_count: usize) -> Result<Target> {
    let text = String::from_utf8_lossy(text);
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let lineno = n + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with('"') {
            continue;
        }
        let mut words = line.split_whitespace();
        let first = words.next().unwrap_or("");
        let i: u32 = first.parse().map_err(|_| {
            anyhow::anyhow!("line {lineno}: vertex index {first:?} is not a non-negative integer")
        })?;
        if i as usize >= vertex_count {
            bail!("line {lineno}: vertex {i} is out of range (the base mesh has {vertex_count})");
        }
        let mut d = [0f32; 3];
        for (k, slot) in d.iter_mut().enumerate() {
            let Some(w) = words.next() else {
                bail!("line {lineno}: offset has {k} components, expected 3");
            };
            *slot = parse_finite(w).with_context(|| format!("line {lineno}"))?;
        }
        out.push((i, Vector3::from(d)));
    }
    Ok(out)
}

/// `macro.json`: for each macro slider, the parts of its range and the target name fragments at
/// either end of each part.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct MacroConfig {
    pub macrotargets: BTreeMap<String, MacroSlider>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct MacroSlider {
    pub parts: Vec<MacroPart>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct MacroPart {
    pub lowest: f32,
    pub highest: f32,
    /// Target name fragment at `lowest` ("" for none: the base shape).
    pub low: String,
    pub high: String,
}

/// Parses `macro.json`; the five sliders must be there with sane parts.
pub fn parse_macro_config(text: &[u8]) -> Result<MacroConfig> {
    let c: MacroConfig = serde_json::from_slice(text).context("macro.json")?;
    for name in SLIDER_NAMES {
        let Some(s) = c.macrotargets.get(name) else {
            bail!("macro.json has no macro target {name:?}");
        };
        if s.parts.is_empty() {
            bail!("macro.json: {name} has no parts");
        }
        for p in &s.parts {
            if !(p.lowest.is_finite() && p.highest.is_finite() && p.highest > p.lowest) {
                bail!(
                    "macro.json: {name} has a part with range {}..{}",
                    p.lowest,
                    p.highest
                );
            }
            let safe = |f: &str| f.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !safe(&p.low) || !safe(&p.high) {
                bail!(
                    "macro.json: {name} names targets {:?}/{:?}, expected plain words",
                    p.low,
                    p.high
                );
            }
        }
    }
    Ok(c)
}

/// The target fragments a slider value selects and their weights, as MPFB interpolates them:
/// inside a part's open range `lowest..highest`, `high` gets the relative position and `low` the
/// rest (rounded to 4 decimals); empty fragments (the base shape) are left out.
pub fn slider_components(slider: &MacroSlider, value: f32) -> Vec<(String, f32)> {
    let mut out = Vec::new();
    for p in &slider.parts {
        if value > p.lowest && value < p.highest {
            let pct = (value - p.lowest) / (p.highest - p.lowest);
            let round4 = |x: f32| (x * 10_000.0).round() / 10_000.0;
            if !p.low.is_empty() {
                out.push((p.low.clone(), round4(1.0 - pct)));
            }
            if !p.high.is_empty() {
                out.push((p.high.clone(), round4(pct)));
            }
        }
    }
    out
}

/// Which targets (paths under `targets/` without `.target`) to add with which weights, following
/// MPFB's `calculate_target_stack_from_macro_info_dict`: race-gender-age (each of the three races
/// at 1/3), universal-gender-age-muscle-weight, and height/gender-age-muscle-weight-height, each a
/// product of the slider components, kept when above 0.01. Proportions, cup size and firmness stay
/// at MakeHuman's defaults, which add nothing.
pub fn target_stack(config: &MacroConfig, sliders: &Sliders) -> Result<Vec<(String, f32)>> {
    sliders.validate()?;
    let comp = |name: &str, v: f32| -> Result<Vec<(String, f32)>> {
        let Some(s) = config.macrotargets.get(name) else {
            bail!("macro.json has no macro target {name:?}");
        };
        Ok(slider_components(s, v))
    };
    let gender = comp("gender", sliders.gender)?;
    let age = comp("age", sliders.age)?;
    let muscle = comp("muscle", sliders.muscle)?;
    let weight = comp("weight", sliders.weight)?;
    let height = comp("height", sliders.height)?;
    let mut stack = Vec::new();
    let mut push = |name: String, w: f32| {
        if w > MIX_CUTOFF {
            stack.push((name, w));
        }
    };
    for race in ["african", "asian", "caucasian"] {
        for (a, aw) in &age {
            for (g, gw) in &gender {
                push(format!("macrodetails/{race}-{g}-{a}"), gw * aw / 3.0);
            }
        }
    }
    for (g, gw) in &gender {
        for (a, aw) in &age {
            for (m, mw) in &muscle {
                for (wt, ww) in &weight {
                    let w = gw * aw * mw * ww;
                    push(format!("macrodetails/universal-{g}-{a}-{m}-{wt}"), w);
                    for (h, hw) in &height {
                        push(format!("macrodetails/height/{g}-{a}-{m}-{wt}-{h}"), w * hw);
                    }
                }
            }
        }
    }
    Ok(stack)
}

pub(super) fn read_target(targets_dir: &Path, name: &str, vertex_count: usize) -> Result<Target> {
    let path = targets_dir.join(format!("{name}.target"));
    if !path.is_file() {
        let gz = targets_dir.join(format!("{name}.target.gz"));
        if gz.is_file() {
            bail!(
                "{}: only the gzip file is there (pipeline/fetch-makehuman decompresses the \
                 targets: run it again with --force)",
                path.display()
            );
        }
        bail!("{}: no such target", path.display());
    }
    let bytes = read_capped(&path)?;
    parse_target(&bytes, vertex_count).with_context(|| format!("{}", path.display()))
}

/// One MPFB2 bone: its parent and the helper cube its head sits in (when placed by a cube).
#[derive(Debug, Clone, PartialEq)]
pub struct Bone {
    pub name: String,
    pub parent: Option<String>,
    pub head_cube: Option<String>,
}

#[derive(Deserialize)]
pub(super) struct RawBone {
    #[serde(default)]
    pub(super) parent: Option<String>,
    pub(super) head: RawEnd,
}

#[derive(Deserialize)]
pub(super) struct RawEnd {
    #[serde(default)]
    pub(super) cube_name: Option<String>,
    #[serde(default)]
    pub(super) strategy: Option<String>,
}

/// Parses `rig.<name>.json` (bones by name; `parent` "" for the root). Checks that every parent
/// is a bone.
pub fn parse_rig(text: &[u8]) -> Result<Vec<Bone>> {
    let raw: BTreeMap<String, RawBone> = serde_json::from_slice(text).context("rig JSON")?;
    if raw.is_empty() {
        bail!("the rig has no bones");
    }
    let bones: Vec<Bone> = raw
        .into_iter()
        .map(|(name, b)| Bone {
            name,
            parent: b.parent.filter(|p| !p.is_empty()),
            head_cube: match b.head.strategy.as_deref() {
                Some("CUBE") | None => b.head.cube_name,
                Some(_) => None,
            },
        })
        .collect();
    for b in &bones {
        if let Some(p) = &b.parent
            && !bones.iter().any(|o| &o.name == p)
        {
            bail!(
                "bone {:?} has parent {p:?}, which is not a bone of the rig",
                b.name
            );
        }
    }
    Ok(bones)
}

#[derive(Deserialize)]
pub(super) struct RawWeights {
    pub(super) weights: BTreeMap<String, Vec<(u32, f32)>>,
}

/// Per bone, its `(vertex, weight)` pairs.
pub type BoneWeights = Vec<(String, Vec<(u32, f32)>)>;

/// Parses `weights.<name>.json`: per bone, `[vertex, weight]` pairs (0-based vertices below
/// `vertex_count`, finite non-negative weights).
pub fn parse_weights(text: &[u8], vertex_count: usize) -> Result<BoneWeights> {
    let raw: RawWeights = serde_json::from_slice(text).context("weights JSON")?;
    for (bone, list) in &raw.weights {
        for &(v, w) in list {
            if v as usize >= vertex_count {
                bail!(
                    "bone {bone:?} weights vertex {v}, but the base mesh has {vertex_count} vertices"
                );
            }
            if !w.is_finite() || w < 0.0 {
                bail!("bone {bone:?} has weight {w} on vertex {v}");
            }
        }
    }
    Ok(raw.weights.into_iter().collect())
}

/// The tracker joints and the MPFB2 bones that start them: the joint sits at the bones' head
/// cube (the mean when several, as for the toes) and owns their weights and those of their
/// descendants down to the next such bone.
pub const JOINT_BONES: [(&str, &[&str]); 21] = [
    ("pelvis", &["spine05"]),
    ("spine", &["spine03"]),
    ("chest", &["spine01"]),
    ("neck", &["neck01"]),
    ("head", &["head"]),
    ("l_collar", &["clavicle.L"]),
    ("l_shoulder", &["upperarm01.L"]),
    ("l_elbow", &["lowerarm01.L"]),
    ("l_wrist", &["wrist.L"]),
    ("r_collar", &["clavicle.R"]),
    ("r_shoulder", &["upperarm01.R"]),
    ("r_elbow", &["lowerarm01.R"]),
    ("r_wrist", &["wrist.R"]),
    ("l_hip", &["upperleg01.L"]),
    ("l_knee", &["lowerleg01.L"]),
    ("l_ankle", &["foot.L"]),
    (
        "l_toe",
        &["toe1-1.L", "toe2-1.L", "toe3-1.L", "toe4-1.L", "toe5-1.L"],
    ),
    ("r_hip", &["upperleg01.R"]),
    ("r_knee", &["lowerleg01.R"]),
    ("r_ankle", &["foot.R"]),
    (
        "r_toe",
        &["toe1-1.R", "toe2-1.R", "toe3-1.R", "toe4-1.R", "toe5-1.R"],
    ),
];

/// For each bone, the tracker joint (index into `JOINT_NAMES`) that moves it: its own when it is
/// in [`JOINT_BONES`], else its nearest ancestor's; bones under no such ancestor (the root) go to
/// the pelvis. Refuses a parent cycle.
pub fn tracker_joint_of_bones(bones: &[Bone]) -> Result<Vec<usize>> {
    let index: HashMap<&str, usize> = bones
        .iter()
        .enumerate()
        .map(|(i, b)| (b.name.as_str(), i))
        .collect();
    let own = |name: &str| JOINT_BONES.iter().position(|(_, bs)| bs.contains(&name));
    let mut out = Vec::with_capacity(bones.len());
    for b in bones {
        let mut cur = b;
        let mut steps = 0;
        let joint = loop {
            if let Some(j) = own(&cur.name) {
                break j;
            }
            let Some(parent) = &cur.parent else {
                break 0;
            };
            let Some(&p) = index.get(parent.as_str()) else {
                bail!(
                    "bone {:?} has parent {parent:?}, which is not a bone",
                    cur.name
                );
            };
            cur = &bones[p];
            steps += 1;
            if steps > bones.len() {
                bail!("the rig's bone hierarchy has a cycle through {:?}", b.name);
            }
        };
        out.push(joint);
    }
    Ok(out)
}
