//! A tracked run as a robot's joint angles, through a joint map (`io/joint_map.rs`). The method's
//! own use of its Euler angles was teleoperation (a NAO mirroring the person), but a robot's
//! joints are not the person's: NAO's zero points its arms forwards, its shoulder is two motors,
//! its thigh cannot twist. So the map is solved link by link, in its group order, each link
//! against its parent link as the robot holds it: a pointing group turns its one or two joints
//! so the link lies along the person's bone (exact where the limits allow, whatever the model's
//! rest pose), a turning group splits the bone's own rotation into an Euler product of its axes
//! (the axes the robot lacks innermost, where they are dropped). Of the solutions (two in
//! general) the one whose link, clamped to the joints' limits, misses its aim least wins, with a
//! little weight on moving less since the previous frame; a turn ill defined near a singular
//! direction (an elbow nearly straight) moves only in part, so a motor does not spin on noise.

use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Matrix4, Rotation3, Unit, Vector3};
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::Path;

use super::bvh::{BvhReport, cmu_name, run_poses};
use crate::body::Skeleton;
use crate::body::human::{Pose, PoseMap};
use crate::io::joint_map::{AngleUnit, Group, JointMap, MappedJoint};
use crate::io::tracker_csv::{self, PoseRow};

/// The robot's joint angles at every frame.
#[derive(Debug, Clone)]
pub struct RobotAngles {
    /// The map's column order.
    pub columns: Vec<String>,
    /// Per frame, per column, radians.
    pub frames: Vec<Vec<f64>>,
    /// Per column: frames whose angle lay outside the joint's limits and was clamped.
    pub clamped: Vec<usize>,
}

/// One of a group's joints: output column, sign, limits (radians).
type GroupJoint = (usize, f64, Option<(f64, f64)>);

/// A map's group resolved on one skeleton.
struct Resolved {
    bone: usize,
    parent: usize,
    /// The earlier group whose robot link is this group's parent link, if any.
    parent_group: Option<usize>,
    /// For a pointing group: the link's direction at zero (parent link axes) and the bone's
    /// child joint it points at.
    points: Option<(Vector3<f64>, usize)>,
    /// Euler axes, outermost first (the group's, then for a turning group the missing ones).
    order: [usize; 3],
    joints: Vec<GroupJoint>,
}

fn rot3(m: &Matrix4<f32>) -> Matrix3<f64> {
    m.fixed_view::<3, 3>(0, 0).into_owned().cast::<f64>()
}

fn axis_rotation(axis: usize, angle: f64) -> Matrix3<f64> {
    let mut v = Vector3::zeros();
    v[axis] = 1.0;
    Rotation3::from_axis_angle(&Unit::new_unchecked(v), angle).into_inner()
}

fn unit(axis: usize) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    v[axis] = 1.0;
    v
}

/// Into (-pi, pi].
fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// The angles `(t1, t2, t3)` with `r = R_i(t1) R_j(t2) R_k(t3)` for `order = [i, j, k]` (three
/// distinct axes): both solutions, or one when `r` is at the gimbal lock (the middle angle at a
/// quarter turn), where `t1` is taken as `hint` and `t3` carries the rest.
pub fn euler_solutions(r: &Matrix3<f64>, order: [usize; 3], hint: f64) -> Vec<[f64; 3]> {
    let [i, j, k] = order;
    let s = if j == (i + 1) % 3 { 1.0 } else { -1.0 };
    let (a, b) = (-s * r[(j, k)], r[(k, k)]);
    let firsts = if a.hypot(b) < 1e-9 {
        vec![hint]
    } else {
        let t = a.atan2(b);
        vec![t, wrap(t + PI)]
    };
    let (k1, k2) = ((k + 1) % 3, (k + 2) % 3);
    firsts
        .into_iter()
        .map(|t1| {
            let r1 = axis_rotation(i, t1).transpose() * r;
            let t2 = (s * r1[(i, k)]).atan2(r1[(k, k)]);
            let r2 = axis_rotation(j, t2).transpose() * r1;
            let t3 = r2[(k2, k1)].atan2(r2[(k1, k1)]);
            [t1, t2, t3]
        })
        .collect()
}

/// How well a turn about an axis is defined, as the product of the sines of the angles `from`
/// and `to` make with the axis, below which the turn is taken only in part: sin^2 of 15 degrees.
/// A nearly straight elbow leaves its yaw to the noise of a few millimetres (the V2 validation
/// run's elbow yaw jumped 160 degrees between frames without it); held, the forearm is off by
/// at most twice its bend, and a robot's motor is spared the spin.
pub const SOFT_HOLD: f64 = 0.066_987;

/// The turn about `axis` that brings `from` nearest `to` (exactly onto it when both make the
/// same angle with the axis), moved from `hint` only in part where it is ill defined
/// ([`SOFT_HOLD`]).
fn turn_towards(axis: usize, from: &Vector3<f64>, to: &Vector3<f64>, hint: f64) -> f64 {
    let a = unit(axis);
    let (y, x) = (
        a.dot(&from.cross(to)),
        from.dot(to) - a.dot(from) * a.dot(to),
    );
    let defined = y.hypot(x);
    if defined < 1e-12 {
        return hint;
    }
    let w = (defined / SOFT_HOLD).min(1.0);
    wrap(hint + w * wrap(y.atan2(x) - hint))
}

/// The angles `(t1, t2)` with `R_a1(t1) R_a2(t2) u` along `t` (unit vectors; `order = [a1,
/// a2]`): both solutions of the inner angle, each with its outer one; where `t` is out of reach
/// (its angle to `a1` is one no inner turn gives) the inner angle comes as near as it can.
pub fn pointing_solutions(
    order: [usize; 2],
    u: &Vector3<f64>,
    t: &Vector3<f64>,
    hint: [f64; 2],
) -> Vec<[f64; 2]> {
    let (a1, a2) = (unit(order[0]), unit(order[1]));
    // a1 . R_a2(t2) u = k + A cos t2 + B sin t2 must equal a1 . t (R_a1 keeps it).
    let par = a2 * a2.dot(u);
    let (k, a, b) = (a1.dot(&par), a1.dot(&(u - par)), a1.dot(&a2.cross(u)));
    let rho = a.hypot(b);
    let inner = if rho < 1e-9 {
        vec![hint[1]]
    } else {
        let phi = b.atan2(a);
        let delta = ((a1.dot(t) - k) / rho).clamp(-1.0, 1.0).acos();
        if delta < 1e-12 {
            vec![wrap(phi)]
        } else {
            vec![wrap(phi + delta), wrap(phi - delta)]
        }
    };
    inner
        .into_iter()
        .map(|t2| {
            let v = axis_rotation(order[1], t2) * u;
            [turn_towards(order[0], &v, t, hint[0]), t2]
        })
        .collect()
}

/// Radians of a link's miss that one radian of joint motion from the previous frame weighs
/// as: half a turn weighs as a 9-degree miss. Enough to keep two solutions that miss alike
/// from trading places frame to frame; small enough that a clearly better one wins at once
/// (0.25 kept V2's elbows straight all run after a first frame chose so).
const MOTION_WEIGHT: f64 = 0.05;

/// The robot's angles for every pose of `poses` (frame order) on `skeleton`. Links are solved
/// in the map's group order, each against its parent link as the robot holds it (clamped), so
/// a child joint takes up what a clamped parent could not do.
pub fn map_poses(map: &JointMap, skeleton: &Skeleton, poses: &[Pose]) -> Result<RobotAngles> {
    let solver = Solver::new(map, skeleton)?;
    let mut globals = Vec::new();
    let mut frames = Vec::with_capacity(poses.len());
    let mut carry = Carry {
        clamped: vec![0usize; map.columns.len()],
        previous: vec![[0.0; 3]; solver.groups.len()],
        links: vec![Matrix3::identity(); solver.groups.len()],
    };
    for pose in poses {
        solver.pose_map.globals_into(skeleton, pose, &mut globals);
        frames.push(solver.map_frame(&globals, &mut carry));
    }
    Ok(RobotAngles {
        columns: map.columns.clone(),
        frames,
        clamped: carry.clamped,
    })
}

/// A map resolved on one skeleton: everything a frame's solve reads but does not change.
struct Solver<'a> {
    map: &'a JointMap,
    pose_map: PoseMap,
    rest_globals: Vec<Matrix4<f32>>,
    groups: Vec<Resolved>,
    /// Per group: the robot's zero of the parent bone and of the bone.
    zeros: Vec<(Matrix3<f64>, Matrix3<f64>)>,
    /// Output column and value (radians) of every fixed joint.
    fixed: Vec<(usize, f64)>,
}

/// What one frame's solve hands the next.
struct Carry {
    /// Per column: frames clamped so far.
    clamped: Vec<usize>,
    /// Each group's previous angles (before signs and clamping): the continuity reference.
    previous: Vec<[f64; 3]>,
    /// Each group's link as the robot held it, for the groups whose parent it is.
    links: Vec<Matrix3<f64>>,
}

/// The skeleton bone a map names, by the model's own name or its CMU name.
fn find_bone(skeleton: &Skeleton, name: &str) -> Result<usize> {
    skeleton
        .joints()
        .iter()
        .position(|j| j.name == name || cmu_name(&j.name) == name)
        .with_context(|| format!("the model's skeleton has no bone {name}"))
}

/// A joint's output column. note: the map's parser checked every name has one.
fn column(map: &JointMap, name: &str) -> usize {
    map.columns.iter().position(|n| n == name).expect("checked")
}

impl<'a> Solver<'a> {
    fn new(map: &'a JointMap, skeleton: &Skeleton) -> Result<Self> {
        let pose_map = PoseMap::new(skeleton)?;
        let rest_globals = skeleton.rest_globals();
        let children = skeleton.children();
        let mut groups: Vec<Resolved> = Vec::with_capacity(map.groups.len());
        for g in &map.groups {
            let resolved = resolve_group(map, g, skeleton, &children, &groups)?;
            groups.push(resolved);
        }
        let zero_of = |bone: usize| -> Matrix3<f64> {
            map.zero
                .get(cmu_name(&skeleton.joints()[bone].name))
                .copied()
                .unwrap_or_else(Matrix3::identity)
        };
        let zeros = groups
            .iter()
            .map(|g| (zero_of(g.parent), zero_of(g.bone)))
            .collect();
        let fixed = map
            .fixed
            .iter()
            .map(|f| (column(map, &f.name), f.value_rad))
            .collect();
        Ok(Solver {
            map,
            pose_map,
            rest_globals,
            groups,
            zeros,
            fixed,
        })
    }

    /// One frame's row of angles (radians, column order).
    fn map_frame(&self, globals: &[Matrix4<f32>], carry: &mut Carry) -> Vec<f64> {
        let posed = Posed {
            globals,
            rest_globals: &self.rest_globals,
            c: self.map.robot_from_avatar,
        };
        let mut row = vec![0.0f64; self.map.columns.len()];
        for &(col, v) in &self.fixed {
            row[col] = v;
        }
        for (gi, g) in self.groups.iter().enumerate() {
            let parent_link = match g.parent_group {
                Some(p) => carry.links[p],
                None => posed.person_link(g.parent, &self.zeros[gi].0),
            };
            let prev = carry.previous[gi];
            let (aim, solutions) = aim_group(g, &posed, &parent_link, &self.zeros[gi].1, prev);
            let best = solutions
                .iter()
                .map(|sol| hold(g, &aim, parent_link, prev, sol))
                .min_by(|a, b| a.score.total_cmp(&b.score))
                .expect("at least one solution");
            for (n, &(col, sign, _)) in g.joints.iter().enumerate() {
                row[col] = sign * best.angles[n];
                carry.clamped[col] += usize::from(best.cut[n]);
            }
            carry.links[gi] = best.link;
            carry.previous[gi] = best.angles;
        }
        row
    }
}

/// A map's group on the skeleton: bones by index, the Euler order completed.
fn resolve_group(
    map: &JointMap,
    g: &Group,
    skeleton: &Skeleton,
    children: &[Vec<usize>],
    earlier: &[Resolved],
) -> Result<Resolved> {
    let (bone, parent) = (
        find_bone(skeleton, &g.bone)?,
        find_bone(skeleton, &g.parent)?,
    );
    let points = match g.points {
        Some((axis, sign)) => {
            let [child] = children[bone].as_slice() else {
                bail!(
                    "group of bone {}: a pointing group's bone needs exactly one child bone to \
                     point at, and it has {}",
                    g.bone,
                    children[bone].len()
                );
            };
            Some((unit(axis) * sign, *child))
        }
        None => None,
    };
    Ok(Resolved {
        bone,
        parent,
        parent_group: earlier.iter().position(|o| o.bone == parent),
        points,
        order: euler_order(&g.joints),
        joints: g
            .joints
            .iter()
            .map(|j| (column(map, &j.name), j.sign, j.limits))
            .collect(),
    })
}

/// The group's axes outermost first, then the missing axes innermost, in cyclic order after
/// the last given one.
fn euler_order(joints: &[MappedJoint]) -> [usize; 3] {
    let mut order = [0usize; 3];
    let mut used = [false; 3];
    for (slot, j) in joints.iter().enumerate() {
        order[slot] = j.axis;
        used[j.axis] = true;
    }
    let mut slot = joints.len();
    let mut a = (joints[joints.len() - 1].axis + 1) % 3;
    while slot < 3 {
        if !used[a] {
            order[slot] = a;
            used[a] = true;
            slot += 1;
        }
        a = (a + 1) % 3;
    }
    order
}

/// One frame's person: bone transforms posed and at rest, and the robot's axes.
struct Posed<'a> {
    globals: &'a [Matrix4<f32>],
    rest_globals: &'a [Matrix4<f32>],
    c: Matrix3<f64>,
}

impl Posed<'_> {
    /// The person's bone as a robot link (camera from link axes): turned since the rest
    /// pose, in the robot's axes, the robot's zero undone.
    fn person_link(&self, i: usize, zero: &Matrix3<f64>) -> Matrix3<f64> {
        rot3(&self.globals[i])
            * rot3(&self.rest_globals[i]).transpose()
            * self.c.transpose()
            * zero.transpose()
    }

    fn at(&self, i: usize) -> Vector3<f64> {
        self.globals[i].column(3).xyz().cast::<f64>()
    }
}

/// What a group aims at, in the camera frame: the bone's direction (pointing) or the person's
/// link (turning).
enum Aim {
    Along(Vector3<f64>, Vector3<f64>),
    Turned(Matrix3<f64>),
}

/// The group's aim and the angle solutions that reach it from `parent_link`.
fn aim_group(
    g: &Resolved,
    posed: &Posed,
    parent_link: &Matrix3<f64>,
    bone_zero: &Matrix3<f64>,
    prev: [f64; 3],
) -> (Aim, Vec<[f64; 3]>) {
    let parent_link = *parent_link;
    match g.points {
        Some((u, child)) => {
            let world = (posed.at(child) - posed.at(g.bone))
                .try_normalize(1e-9)
                .unwrap_or(parent_link * u);
            let t = parent_link.transpose() * world;
            let sols = if g.joints.len() == 1 {
                vec![[turn_towards(g.order[0], &u, &t, prev[0]), 0.0, 0.0]]
            } else {
                pointing_solutions([g.order[0], g.order[1]], &u, &t, [prev[0], prev[1]])
                    .into_iter()
                    .map(|[a, b]| [a, b, 0.0])
                    .collect()
            };
            (Aim::Along(u, world), sols)
        }
        None => {
            let target = posed.person_link(g.bone, bone_zero);
            let r = parent_link.transpose() * target;
            (Aim::Turned(target), euler_solutions(&r, g.order, prev[0]))
        }
    }
}

/// A solution as the robot would hold it.
struct Held {
    /// The angles clamped (before signs).
    angles: [f64; 3],
    link: Matrix3<f64>,
    score: f64,
    /// Which joints the limits cut.
    cut: [bool; 3],
}

/// A solution as the robot would hold it (clamped), scored by how far the link then is from
/// its aim plus a little for how far the joints move from the previous frame
/// ([`MOTION_WEIGHT`]). note: without the motion term the solutions trade places on noise
/// where the limits leave both short of the aim.
fn hold(
    g: &Resolved,
    aim: &Aim,
    parent_link: Matrix3<f64>,
    prev: [f64; 3],
    sol: &[f64; 3],
) -> Held {
    let mut out = [0.0; 3];
    let mut cut = [false; 3];
    let mut link = parent_link;
    for (n, &(_, sign, limits)) in g.joints.iter().enumerate() {
        let raw = sign * sol[n];
        let v = match limits {
            Some((lo, hi)) => raw.clamp(lo, hi),
            None => raw,
        };
        cut[n] = v != raw;
        out[n] = sign * v;
        link *= axis_rotation(g.order[n], sign * v);
    }
    let miss = match aim {
        Aim::Along(u, world) => (link * u).dot(world).clamp(-1.0, 1.0).acos(),
        Aim::Turned(target) => (((link.transpose() * target).trace() - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos(),
    };
    let motion: f64 = (0..g.joints.len())
        .map(|n| wrap(out[n] - prev[n]).abs())
        .sum();
    Held {
        angles: out,
        link,
        score: miss + MOTION_WEIGHT * motion,
        cut,
    }
}

/// The CSV text: `frame;time_s;<joint>_<unit>...`, `;`-separated.
pub fn to_csv(angles: &RobotAngles, unit: AngleUnit, first_frame: u64, fps: f32) -> String {
    let mut s = String::from("frame;time_s");
    for c in &angles.columns {
        let _ = write!(s, ";{c}_{}", unit.suffix());
    }
    s.push('\n');
    for (k, row) in angles.frames.iter().enumerate() {
        let _ = write!(s, "{};{}", first_frame + k as u64, k as f32 / fps);
        for v in row {
            let _ = write!(s, ";{}", unit.from_rad(*v) as f32);
        }
        s.push('\n');
    }
    s
}

/// What a mapped export reports besides the frames.
#[derive(Debug, Clone)]
pub struct RobotReport {
    pub frames: BvhReport,
    pub robot: String,
    /// `(joint, frames clamped)` for every joint clamped at least once.
    pub clamped: Vec<(String, usize)>,
}

/// Writes `out` (.csv) from the run folder's `poses.csv` through `map`.
pub fn export_run(
    run_dir: &Path,
    skeleton: &Skeleton,
    map: &JointMap,
    fps: f32,
    out: &Path,
) -> Result<RobotReport> {
    let rows: Vec<PoseRow> = tracker_csv::read_poses(&run_dir.join("poses.csv"))?;
    let (seq, held) = run_poses(&rows, fps).with_context(|| format!("{}", run_dir.display()))?;
    let angles = map_poses(map, skeleton, &seq.poses)?;
    let first = rows.iter().map(|r| r.frame).min().unwrap_or(0);
    crate::io::atomic::write_bytes(out, to_csv(&angles, map.unit, first, fps).as_bytes())?;
    Ok(RobotReport {
        frames: BvhReport {
            frames: angles.frames.len(),
            held,
            fps,
        },
        robot: map.robot.clone(),
        clamped: angles
            .columns
            .iter()
            .zip(&angles.clamped)
            .filter(|(_, n)| **n > 0)
            .map(|(c, n)| (c.clone(), *n))
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::pose::ANGLE_NAMES;
    use nalgebra::UnitQuaternion;
    use rand::{Rng, SeedableRng};

    #[test]
    fn euler_solutions_rebuild_the_rotation_in_every_order() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let orders = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        for order in orders {
            for _ in 0..200 {
                let t: [f64; 3] = [
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-1.5..1.5),
                    rng.random_range(-3.0..3.0),
                ];
                let r = axis_rotation(order[0], t[0])
                    * axis_rotation(order[1], t[1])
                    * axis_rotation(order[2], t[2]);
                let sols = euler_solutions(&r, order, 0.0);
                assert_eq!(sols.len(), 2);
                for s in &sols {
                    let back = axis_rotation(order[0], s[0])
                        * axis_rotation(order[1], s[1])
                        * axis_rotation(order[2], s[2]);
                    assert!((back - r).norm() < 1e-9, "{order:?} {t:?} -> {s:?}");
                }
                // One of the two is the one built from.
                assert!(
                    sols.iter()
                        .any(|s| (0..3).all(|n| wrap(s[n] - t[n]).abs() < 1e-7)),
                    "{order:?} {t:?} {sols:?}"
                );
            }
        }
        // At the gimbal lock the first angle is the hint and the product still holds.
        let r = axis_rotation(1, 0.3) * axis_rotation(2, PI / 2.0) * axis_rotation(0, -0.2);
        let sols = euler_solutions(&r, [1, 2, 0], 0.7);
        assert_eq!(sols.len(), 1);
        assert!((sols[0][0] - 0.7).abs() < 1e-12);
        let back = axis_rotation(1, sols[0][0])
            * axis_rotation(2, sols[0][1])
            * axis_rotation(0, sols[0][2]);
        assert!((back - r).norm() < 1e-9);
    }

    /// A nearly straight elbow (3 degrees) whose bend swings 57 degrees about the upper arm each
    /// frame (the arm's twist, tracker noise): NAO's elbow yaw creeps instead of following.
    #[test]
    fn a_nearly_straight_elbow_does_not_spin_the_elbow_yaw() {
        let model = crate::models::by_name("M1").unwrap();
        let skeleton = &model.rig.as_ref().unwrap().skeleton;
        let map = JointMap::load("builtin:nao").unwrap();
        let twist = ANGLE_NAMES
            .iter()
            .position(|n| *n == "l_shoulder_roll")
            .unwrap();
        let elbow = ANGLE_NAMES
            .iter()
            .position(|n| *n == "l_elbow_yaw")
            .unwrap();
        let down = ANGLE_NAMES
            .iter()
            .position(|n| *n == "l_shoulder_pitch")
            .unwrap();
        let poses: Vec<Pose> = (0..30)
            .map(|k| {
                let mut p = Pose::rest(Vector3::new(0.0, 0.0, 2500.0), UnitQuaternion::identity());
                p.angles[down] = 1.2;
                p.angles[elbow] = -3f32.to_radians();
                p.angles[twist] = if k % 2 == 0 { 0.5 } else { -0.5 };
                p
            })
            .collect();
        let out = map_poses(&map, skeleton, &poses).unwrap();
        let yaw = out.columns.iter().position(|c| c == "LElbowYaw").unwrap();
        let worst = out
            .frames
            .windows(2)
            .map(|w| (w[1][yaw] - w[0][yaw]).abs().to_degrees())
            .fold(0.0, f64::max);
        assert!(worst < 5.0, "LElbowYaw moved {worst} degrees in a frame");
        // A bent elbow's yaw follows at once.
        let mut bent = poses.clone();
        for p in &mut bent {
            p.angles[elbow] = -60f32.to_radians();
        }
        let out = map_poses(&map, skeleton, &bent).unwrap();
        let swing = (out.frames[1][yaw] - out.frames[0][yaw]).abs().to_degrees();
        assert!(swing > 45.0, "LElbowYaw moved only {swing} degrees");
    }

    fn nao_at(angles: &[(&str, f32)]) -> Vec<(String, f64)> {
        let model = crate::models::by_name("M1").unwrap();
        let skeleton = &model.rig.as_ref().unwrap().skeleton;
        let map = JointMap::load("builtin:nao").unwrap();
        let mut pose = Pose::rest(Vector3::new(0.0, 0.0, 2500.0), UnitQuaternion::identity());
        for (name, v) in angles {
            let i = ANGLE_NAMES.iter().position(|n| n == name).unwrap();
            pose.angles[i] = *v;
        }
        let out = map_poses(&map, skeleton, &[pose]).unwrap();
        out.columns
            .into_iter()
            .zip(out.frames[0].iter().map(|v| v.to_degrees()))
            .collect()
    }

    fn get(v: &[(String, f64)], name: &str) -> f64 {
        v.iter().find(|(n, _)| n == name).unwrap().1
    }

    #[test]
    fn nao_angles_of_known_poses() {
        // T-pose: the arms straight out to the sides, past NAO's 76 degrees of shoulder roll;
        // straight elbows, past its 2 degrees of least elbow roll.
        let t = nao_at(&[]);
        assert!((get(&t, "LShoulderRoll") - 76.0).abs() < 0.1, "{t:?}");
        assert!((get(&t, "RShoulderRoll") + 76.0).abs() < 0.1, "{t:?}");
        assert!((get(&t, "LElbowRoll") + 2.0).abs() < 0.1, "{t:?}");
        for j in ["HeadYaw", "HeadPitch", "LHipPitch", "RHipPitch"] {
            assert!(get(&t, j).abs() < 0.5, "{j}: {t:?}");
        }
        // The model stands with its feet apart: NAO's legs spread as much, mirrored, feet flat
        // (the ankle's roll undoes the hip's, less the knee's share).
        let spread = get(&t, "LHipRoll");
        assert!(spread > 1.0 && spread < 10.0, "{t:?}");
        assert!((get(&t, "RHipRoll") + spread).abs() < 1e-6, "{t:?}");
        assert!((get(&t, "LAnkleRoll") + spread).abs() < 2.0, "{t:?}");
        // Arms down at the sides: shoulder pitch a quarter turn, no roll.
        let down = nao_at(&[("l_shoulder_pitch", 1.5), ("r_shoulder_pitch", 1.5)]);
        for (j, want) in [
            ("LShoulderPitch", 90.0),
            ("RShoulderPitch", 90.0),
            ("LShoulderRoll", 4.0),
            ("RShoulderRoll", -4.0),
        ] {
            assert!((get(&down, j) - want).abs() < 1.5, "{j}: {down:?}");
        }
        // The left arm swung forwards (level): NAO's zero for that arm.
        let fwd = nao_at(&[("l_shoulder_yaw", -std::f32::consts::FRAC_PI_2)]);
        assert!(get(&fwd, "LShoulderPitch").abs() < 1.5, "{fwd:?}");
        assert!(get(&fwd, "LShoulderRoll").abs() < 1.5, "{fwd:?}");
        // ... with the elbow bent 60 degrees (forwards in the T-pose, so inwards, level, once
        // the arm points forwards): NAO's elbow roll, its elbow yaw untouched.
        let bent = nao_at(&[
            ("l_shoulder_yaw", -std::f32::consts::FRAC_PI_2),
            ("l_elbow_yaw", -60f32.to_radians()),
        ]);
        assert!((get(&bent, "LElbowRoll") + 60.0).abs() < 1.0, "{bent:?}");
        assert!(get(&bent, "LElbowYaw").abs() < 1.5, "{bent:?}");
        // Thigh raised forwards 45 degrees, knee bent 60: NAO's hip pitch -45, knee +60.
        let leg = nao_at(&[
            ("l_hip_pitch", std::f32::consts::FRAC_PI_4),
            ("l_knee_pitch", -60f32.to_radians()),
        ]);
        assert!((get(&leg, "LHipPitch") + 45.0).abs() < 1.5, "{leg:?}");
        let knee = get(&leg, "LKneePitch") - get(&t, "LKneePitch");
        assert!((knee - 60.0).abs() < 1.0, "{leg:?}");
        assert!(get(&leg, "RHipPitch").abs() < 1.0, "{leg:?}");
        // Leg out to the side (abduction): + roll on the left.
        let out = nao_at(&[("l_hip_yaw", -0.35)]);
        assert!(
            (get(&out, "LHipRoll") - spread - 20.0).abs() < 1.5,
            "{out:?}"
        );
        // Head nodding forwards 15 degrees: + pitch.
        let nod = nao_at(&[("neck_pitch", 0.2618)]);
        assert!((get(&nod, "HeadPitch") - 15.0).abs() < 1.0, "{nod:?}");
    }
}
