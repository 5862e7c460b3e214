//! Robot joint maps (`docs/export.md`): a small TOML file that says how the tracked body's bone
//! rotations become a robot's joint angles. Each group names one of the person's bones, the bone
//! it is measured against, and the robot joints (one to three, each about one axis of the
//! robot's frame) whose product of rotations stands in for it; `[zero]` says where the person's
//! bones are when the robot is at its zero pose, since a robot's zero is rarely a T-pose (NAO's
//! arms point forwards). The file is user data: every mistake is refused with its name and why.

use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The built-in maps (`--map builtin:NAME`).
const BUILTIN: [(&str, &str); 1] = [("nao", include_str!("../export/maps/nao.toml"))];

/// The unit a map writes its limits, fixed values and output in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AngleUnit {
    Radians,
    Degrees,
}

impl AngleUnit {
    /// Radians from a value in this unit.
    pub fn to_rad(self, v: f64) -> f64 {
        match self {
            AngleUnit::Radians => v,
            AngleUnit::Degrees => v.to_radians(),
        }
    }

    /// A value in this unit from radians.
    pub fn from_rad(self, v: f64) -> f64 {
        match self {
            AngleUnit::Radians => v,
            AngleUnit::Degrees => v.to_degrees(),
        }
    }

    pub fn suffix(self) -> &'static str {
        match self {
            AngleUnit::Radians => "rad",
            AngleUnit::Degrees => "deg",
        }
    }
}

/// One robot joint of a group: a rotation about `axis` (a unit axis of the robot's frame, its
/// sign included) by the joint's angle.
#[derive(Debug, Clone, PartialEq)]
pub struct MappedJoint {
    pub name: String,
    /// 0, 1, 2 for the robot's x, y, z.
    pub axis: usize,
    /// -1 when the file says `-x` and so on: the joint turns the other way about the axis.
    pub sign: f64,
    /// Radians, min..max; angles outside are clamped (and counted).
    pub limits: Option<(f64, f64)>,
}

/// A bone of the person driving one to three robot joints, outermost first.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// The person's bone, as the skeleton names it (tracker or CMU names are both accepted in
    /// the file; this is the CMU one).
    pub bone: String,
    /// The bone its rotation is measured against: the robot link the first joint hangs from
    /// (the link an earlier group made, when one drives this bone; else the person's bone).
    pub parent: String,
    /// A pointing group: the robot link's direction at zero, in its parent link's axes (a
    /// signed axis). Its one or two joints point the link along the person's bone (to the
    /// bone's one child joint); the twist about the bone is left to a later group (NAO's elbow
    /// yaw). Without it the group turns as the bone turns (the head, the feet).
    pub points: Option<(usize, f64)>,
    pub joints: Vec<MappedJoint>,
}

/// A robot joint the tracker has nothing for (a wrist twist, NAO's shared hip yaw-pitch): it
/// is written at this value.
#[derive(Debug, Clone, PartialEq)]
pub struct FixedJoint {
    pub name: String,
    pub value_rad: f64,
}

/// A parsed, checked map.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMap {
    pub robot: String,
    pub unit: AngleUnit,
    /// Robot axes from the avatar frame's (+X the person's left, +Y up, +Z forwards).
    pub robot_from_avatar: Matrix3<f64>,
    /// Per bone (CMU names): the rotation, in the robot's axes, that takes the bone from the
    /// T-pose to where it is when the robot is at zero. Bones not listed: the identity.
    pub zero: BTreeMap<String, Matrix3<f64>>,
    pub groups: Vec<Group>,
    pub fixed: Vec<FixedJoint>,
    /// Output column order: every joint name once.
    pub columns: Vec<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileMap {
    robot: String,
    unit: String,
    axes: FileAxes,
    #[serde(default)]
    zero: BTreeMap<String, String>,
    #[serde(default, rename = "group")]
    groups: Vec<FileGroup>,
    #[serde(default, rename = "fixed")]
    fixed: Vec<FileFixed>,
    #[serde(default)]
    columns: Vec<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileAxes {
    forward: String,
    left: String,
    up: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileGroup {
    bone: String,
    parent: String,
    points: Option<String>,
    joints: Vec<FileJoint>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileJoint {
    name: String,
    axis: String,
    min: Option<f64>,
    max: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileFixed {
    name: String,
    value: f64,
}

/// A signed unit axis: `x`, `-y`, `+z` ...
fn parse_axis(s: &str) -> Result<(usize, f64)> {
    let t = s.trim();
    let (sign, rest) = match t.strip_prefix('-') {
        Some(r) => (-1.0, r),
        None => (1.0, t.strip_prefix('+').unwrap_or(t)),
    };
    let axis = match rest {
        "x" | "X" => 0,
        "y" | "Y" => 1,
        "z" | "Z" => 2,
        _ => bail!("axis {s:?}: expected x, y or z, optionally with a sign (-y)"),
    };
    Ok((axis, sign))
}

fn unit_vector(axis: usize, sign: f64) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    v[axis] = sign;
    v
}

/// `"z -90 x 10"`: rotations about the robot's axes in degrees, applied left to right (each
/// about the fixed axes, after the ones before it).
fn parse_turns(s: &str) -> Result<Matrix3<f64>> {
    let words: Vec<&str> = s.split_whitespace().collect();
    if words.is_empty() || !words.len().is_multiple_of(2) {
        bail!("{s:?}: expected pairs of an axis and degrees, as \"z -90\"");
    }
    let mut r = Matrix3::identity();
    for pair in words.chunks(2) {
        let (axis, sign) = parse_axis(pair[0])?;
        let deg: f64 = pair[1]
            .parse()
            .ok()
            .filter(|d: &f64| d.is_finite())
            .with_context(|| format!("{s:?}: {:?} is not a number of degrees", pair[1]))?;
        let turn = Rotation3::from_axis_angle(
            &Unit::new_unchecked(unit_vector(axis, sign)),
            deg.to_radians(),
        );
        r = turn.into_inner() * r;
    }
    Ok(r)
}

/// A bone name of the file as the CMU name, accepting the tracker's names too.
fn bone_name(name: &str) -> Result<String> {
    use crate::body::skeleton::CMU_NAMES;
    if let Some((_, cmu)) = CMU_NAMES.iter().find(|(t, c)| *c == name || *t == name) {
        return Ok(cmu.to_string());
    }
    let known: Vec<&str> = CMU_NAMES.iter().map(|(_, c)| *c).collect();
    bail!(
        "bone {name:?}: not a joint of the tracker's skeleton (one of {})",
        known.join(", ")
    )
}

impl JointMap {
    /// Parses and checks a map's text; `source` names it in errors.
    pub fn parse(text: &str, source: &str) -> Result<Self> {
        let file: FileMap = toml::from_str(text)
            .map_err(|e| anyhow::anyhow!("{source}: {}", e.to_string().trim_end()))?;
        Self::from_file(file).with_context(|| source.to_string())
    }

    /// A file, or `builtin:NAME`.
    pub fn load(spec: &str) -> Result<Self> {
        if let Some(name) = spec.strip_prefix("builtin:") {
            let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name) else {
                let names: Vec<String> = BUILTIN
                    .iter()
                    .map(|(n, _)| format!("builtin:{n}"))
                    .collect();
                bail!(
                    "{spec}: no such built-in joint map (there are: {})",
                    names.join(", ")
                );
            };
            return Self::parse(text, spec);
        }
        let path = Path::new(spec);
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the joint map {}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The built-in map's text (`docs/export.md` shows how to start a robot's own from it).
    pub fn builtin_text(name: &str) -> Option<&'static str> {
        BUILTIN.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
    }

    fn from_file(f: FileMap) -> Result<Self> {
        if f.robot.trim().is_empty() {
            bail!("robot: give the robot's name");
        }
        let unit = parse_unit(&f.unit)?;
        let m = parse_axes(&f.axes)?;
        let zero = parse_zero(&f.zero)?;
        let mut names = JointNames::default();
        let mut groups = Vec::with_capacity(f.groups.len());
        for g_i in 0..f.groups.len() {
            let group = parse_group(&f.groups, g_i, &groups, unit, &mut names)?;
            groups.push(group);
        }
        let fixed = parse_fixed(&f.fixed, unit, &mut names)?;
        if names.0.is_empty() {
            bail!("the map has no joint: add [[group]] or [[fixed]] tables");
        }
        let columns = order_columns(&f.columns, names.0)?;
        Ok(JointMap {
            robot: f.robot,
            unit,
            robot_from_avatar: m,
            zero,
            groups,
            fixed,
            columns,
        })
    }
}

fn parse_unit(unit: &str) -> Result<AngleUnit> {
    Ok(match unit {
        "rad" | "radians" => AngleUnit::Radians,
        "deg" | "degrees" => AngleUnit::Degrees,
        u => bail!("unit {u:?}: expected \"rad\" or \"deg\""),
    })
}

/// `robot_from_avatar`, refused unless it is a rotation: a frame that names an axis twice or
/// is left-handed would mirror the robot's angles.
fn parse_axes(axes: &FileAxes) -> Result<Matrix3<f64>> {
    // Columns of robot_from_avatar: where the avatar's +X (left), +Y (up), +Z (forwards) go.
    let axis = |what: &str, s: &str| -> Result<Vector3<f64>> {
        let (a, sign) = parse_axis(s).with_context(|| format!("axes.{what}"))?;
        Ok(unit_vector(a, sign))
    };
    let m = Matrix3::from_columns(&[
        axis("left", &axes.left)?,
        axis("up", &axes.up)?,
        axis("forward", &axes.forward)?,
    ]);
    let det = m.determinant();
    if (det - 1.0).abs() > 1e-9 {
        bail!(
            "axes: forward {:?}, left {:?}, up {:?} {}",
            axes.forward,
            axes.left,
            axes.up,
            if det.abs() < 0.5 {
                "name an axis twice"
            } else {
                "make a left-handed frame (robot frames are right-handed: forward x, left y, up z)"
            }
        );
    }
    Ok(m)
}

fn parse_zero(zero: &BTreeMap<String, String>) -> Result<BTreeMap<String, Matrix3<f64>>> {
    let mut out = BTreeMap::new();
    for (bone, turns) in zero {
        let r = parse_turns(turns).with_context(|| format!("zero.{bone}"))?;
        out.insert(bone_name(bone).with_context(|| format!("zero.{bone}"))?, r);
    }
    Ok(out)
}

/// The map's joint names so far, in the order the file gives them: the default column order.
#[derive(Default)]
struct JointNames(Vec<String>);

impl JointNames {
    /// Takes a new joint name; a name that is empty, would break the CSV output, or is taken
    /// already is refused.
    fn claim(&mut self, name: &str, what: &str) -> Result<()> {
        if name.trim().is_empty() || name.contains([';', '\n', '"']) {
            bail!("{what}: joint name {name:?} is empty or has a ';', '\"' or a line break");
        }
        if self.0.iter().any(|n| n == name) {
            bail!("{what}: joint {name:?} appears twice");
        }
        self.0.push(name.to_string());
        Ok(())
    }
}

/// Group `g_i` of the file, checked against the groups before it (`done`) and after it: a
/// parent must be driven before its child, since the child is measured against it.
fn parse_group(
    file_groups: &[FileGroup],
    g_i: usize,
    done: &[Group],
    unit: AngleUnit,
    names: &mut JointNames,
) -> Result<Group> {
    let g = &file_groups[g_i];
    let what = format!("group {} (bone {})", g_i + 1, g.bone);
    let bone = bone_name(&g.bone).with_context(|| what.clone())?;
    let parent = bone_name(&g.parent).with_context(|| what.clone())?;
    if bone == parent {
        bail!("{what}: the bone is its own parent");
    }
    if g.joints.is_empty() || g.joints.len() > 3 {
        bail!(
            "{what}: a group drives one to three joints, not {}",
            g.joints.len()
        );
    }
    let points = match &g.points {
        Some(p) => Some(parse_axis(p).with_context(|| format!("{what}, points"))?),
        None => None,
    };
    if points.is_some() && g.joints.len() > 2 {
        bail!(
            "{what}: a pointing group drives one or two joints (a direction has two \
             degrees of freedom); give the twist to the next group"
        );
    }
    if done.iter().any(|o: &Group| o.bone == bone) {
        bail!("{what}: another group drives the bone {bone} already");
    }
    if let Some(later) = file_groups[g_i + 1..]
        .iter()
        .find(|o| bone_name(&o.bone).ok().as_deref() == Some(parent.as_str()))
    {
        bail!(
            "{what}: its parent {parent} is driven by a later group (bone {}); put the \
             parent's group first",
            later.bone
        );
    }
    let mut joints = Vec::with_capacity(g.joints.len());
    for j in &g.joints {
        let joint = parse_group_joint(j, &joints, &what, unit)?;
        names.claim(&j.name, &what)?;
        joints.push(joint);
    }
    Ok(Group {
        bone,
        parent,
        points,
        joints,
    })
}

/// One joint of a group; two joints of a group about one axis would be one degree of freedom.
fn parse_group_joint(
    j: &FileJoint,
    done: &[MappedJoint],
    what: &str,
    unit: AngleUnit,
) -> Result<MappedJoint> {
    let (axis, sign) = parse_axis(&j.axis).with_context(|| format!("{what}, joint {}", j.name))?;
    if done.iter().any(|o: &MappedJoint| o.axis == axis) {
        bail!(
            "{what}: two of its joints turn about the {} axis",
            ["x", "y", "z"][axis]
        );
    }
    let limits = match (j.min, j.max) {
        (None, None) => None,
        (Some(lo), Some(hi)) if lo.is_finite() && hi.is_finite() && lo <= hi => {
            Some((unit.to_rad(lo), unit.to_rad(hi)))
        }
        (Some(_), Some(_)) => {
            bail!(
                "{what}, joint {}: min must be at most max, both finite",
                j.name
            )
        }
        _ => bail!(
            "{what}, joint {}: give both min and max, or neither",
            j.name
        ),
    };
    Ok(MappedJoint {
        name: j.name.clone(),
        axis,
        sign,
        limits,
    })
}

fn parse_fixed(
    fixed: &[FileFixed],
    unit: AngleUnit,
    names: &mut JointNames,
) -> Result<Vec<FixedJoint>> {
    let mut out = Vec::with_capacity(fixed.len());
    for x in fixed {
        if !x.value.is_finite() {
            bail!("fixed joint {}: value must be finite", x.name);
        }
        names.claim(&x.name, "fixed")?;
        out.push(FixedJoint {
            name: x.name.clone(),
            value_rad: unit.to_rad(x.value),
        });
    }
    Ok(out)
}

/// The output columns: the file's order when it gives one, which must list every joint once.
fn order_columns(columns: &[String], names: Vec<String>) -> Result<Vec<String>> {
    if columns.is_empty() {
        return Ok(names);
    }
    for c in columns {
        if !names.contains(c) {
            bail!("columns: {c:?} is not a joint of the map");
        }
    }
    if let Some(missing) = names.iter().find(|n| !columns.contains(n)) {
        bail!("columns: {missing:?} is missing (list every joint once, or leave columns out)");
    }
    if columns.len() != names.len() {
        bail!("columns: a joint is listed twice");
    }
    Ok(columns.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = r#"
robot = "arm"
unit = "deg"
axes = { forward = "x", left = "y", up = "z" }
zero = { LeftArm = "z -90" }
[[group]]
bone = "LeftArm"
parent = "Spine1"
joints = [{ name = "pitch", axis = "y", min = -90, max = 90 }, { name = "roll", axis = "z" }]
"#;

    #[test]
    fn parses_a_small_map() {
        let m = JointMap::parse(SMALL, "small").unwrap();
        assert_eq!(m.unit, AngleUnit::Degrees);
        assert_eq!(m.columns, vec!["pitch", "roll"]);
        let lim = m.groups[0].joints[0].limits.unwrap();
        assert!((lim.1 - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // The person's left (+X) is the robot's +y, up (+Y) its +z, forwards (+Z) its +x.
        let v = m.robot_from_avatar * Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(v, Vector3::new(3.0, 1.0, 2.0));
        // zero: the left arm (robot +y) turned -90 degrees about z points forwards (+x).
        let z = m.zero["LeftArm"] * Vector3::y();
        assert!((z - Vector3::x()).norm() < 1e-12, "{z}");
    }

    #[test]
    fn refuses_mistakes_by_name() {
        let cases = [
            (SMALL.replace("\"Spine1\"", "\"Spline\""), "bone \"Spline\""),
            (
                SMALL.replace("axis = \"z\"", "axis = \"y\""),
                "two of its joints",
            ),
            (SMALL.replace("axis = \"z\"", "axis = \"w\""), "axis \"w\""),
            (
                SMALL.replace("max = 90", "max = -100"),
                "min must be at most max",
            ),
            (SMALL.replace("min = -90, ", ""), "both min and max"),
            (SMALL.replace("up = \"z\"", "up = \"-z\""), "left-handed"),
            (SMALL.replace("up = \"z\"", "up = \"x\""), "an axis twice"),
            (SMALL.replace("\"z -90\"", "\"z\""), "pairs of an axis"),
            (
                SMALL.replace("unit = \"deg\"", "unit = \"grad\""),
                "unit \"grad\"",
            ),
            (
                SMALL.replace("name = \"roll\"", "name = \"pitch\""),
                "appears twice",
            ),
            (SMALL.replace("parent =", "parnet ="), "unknown field"),
            (
                SMALL.replace("parent = \"Spine1\"", "parent = \"Spine1\"\npoints = \"q\""),
                "points",
            ),
        ];
        for (text, want) in cases {
            let e = format!("{:#}", JointMap::parse(&text, "m.toml").unwrap_err());
            assert!(e.contains(want) && e.contains("m.toml"), "{want}: {e}");
        }
    }

    #[test]
    fn the_builtin_nao_map_parses() {
        let m = JointMap::load("builtin:nao").unwrap();
        assert_eq!(m.columns.len(), 24);
        assert_eq!(m.columns[0], "HeadYaw");
        let e = JointMap::load("builtin:asimo").unwrap_err().to_string();
        assert!(e.contains("builtin:nao"), "{e}");
    }
}
