//! The tracker's human skeleton and how the 36-D pose vector drives it.
//!
//! Every joint's local frame is aligned with the avatar frame in the rest pose (a T-pose: +Y up,
//! facing +Z, +X the subject's left), so each angle is a rotation about one of X, Y, Z of that
//! joint's parent-carried frame. Which axis and which sign each angle uses is chosen so that the
//! method's Table 5.1 ranges allow the anatomical motion (see `docs/skeleton.md`).

use super::pose::{ANGLE_COUNT, ANGLE_LIMITS, EVAL_JOINTS, POSE_LEN};
use super::{Joint, Skeleton};
use anyhow::{Result, bail};
use nalgebra::{Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Joint names of the tracker skeleton, parents first.
pub const JOINT_NAMES: [&str; 21] = [
    "pelvis",
    "spine",
    "chest",
    "neck",
    "head",
    "l_collar",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_collar",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_hip",
    "l_knee",
    "l_ankle",
    "l_toe",
    "r_hip",
    "r_knee",
    "r_ankle",
    "r_toe",
];

/// Index of a tracker joint in [`JOINT_NAMES`]; the callers name joints from that list, and a
/// name outside it gives 0 (the pelvis).
pub fn joint_index(name: &str) -> usize {
    JOINT_NAMES.iter().position(|n| *n == name).unwrap_or(0)
}

/// The `spine` joint, the pivot of the spine's three angles (the whole upper body turns about
/// it): this high above the floor, as a fraction of the standing height (the lumbar spine,
/// L3-L4, near 0.60 of the stature in Drillis and Contini's proportions), on the midline.
pub const SPINE_HEIGHT: f32 = 0.60;

/// How far the `spine` joint sits behind the hip joints' line, as a fraction of the height.
pub const SPINE_BEHIND_HIPS: f32 = 0.004;

/// Where [`SPINE_HEIGHT`] and [`SPINE_BEHIND_HIPS`] put the `spine` joint of a body standing
/// on `floor_y_mm` with the given hip joints. Every body family defines it this way (the
/// built-in body, the MakeHuman import) and the rig puts it there: a spine pivot a few
/// centimetres off swings the whole upper body about the wrong point (MPFB2's `spine03` sits
/// 40-45 mm further back, and moved the posed surface of a rigged body 11 mm on average).
pub fn spine_position(
    floor_y_mm: f32,
    height_mm: f32,
    l_hip: Point3<f32>,
    r_hip: Point3<f32>,
) -> Point3<f32> {
    Point3::new(
        (l_hip.x + r_hip.x) / 2.0,
        floor_y_mm + SPINE_HEIGHT * height_mm,
        (l_hip.z + r_hip.z) / 2.0 - SPINE_BEHIND_HIPS * height_mm,
    )
}

/// Where the elbow divides the straight arm from the shoulder to the wrist: Drillis and
/// Contini's upper arm and forearm, 0.186 and 0.146 of the height. The built-in body's arm
/// (0.172 and 0.135 of the height, the same split to 2e-5), the MakeHuman import and the rig
/// all put it there.
pub const ELBOW_SPLIT: f32 = 0.186 / (0.186 + 0.146);

/// How far the base of the neck (the `neck` joint) sits above the shoulder joints' line in the
/// T-pose, as a fraction of the height: the spec's neck (`formats.md`: the cervical joint at
/// the top of the thorax, 40-50 mm above the line between the shoulder centres on an adult;
/// 0.0235 is 41 mm at 1.75 m, the mean of MakeHuman's cmu_mb necks over the rig's fit set,
/// 0.0209-0.0266, `rig::landmarks::NECK_ABOVE_SHOULDERS_ACROSS`). The built-in bodies, the MakeHuman import and the rig all put it
/// there, not at the suprasternal notch (about 0.010), which is OpenPose's neck keypoint.
pub const NECK_ABOVE_SHOULDERS: f32 = 0.0235;

/// Height of the ankle joints above the floor, as a fraction of the standing height: the
/// built-in body's definition; MakeHuman's bodies put theirs at 0.041-0.045 (`avatar rig` puts a
/// scan's ankles there when its template's family does not explain the scan).
pub const ANKLE_HEIGHT: f32 = 0.043;

/// Puts the `spine` joint of a T-pose skeleton (joints in [`JOINT_NAMES`] order) where
/// [`spine_position`] defines it, from its hips.
pub fn place_spine(joints: &mut [Point3<f32>; 21], floor_y_mm: f32, height_mm: f32) {
    let [spine, l_hip, r_hip] = ["spine", "l_hip", "r_hip"].map(joint_index);
    joints[spine] = spine_position(floor_y_mm, height_mm, joints[l_hip], joints[r_hip]);
}

/// Puts each elbow on its shoulder-to-wrist line, [`ELBOW_SPLIT`] of the way along, where
/// every body family defines the rest elbow.
pub fn place_elbows(joints: &mut [Point3<f32>; 21]) {
    place_elbows_at(joints, ELBOW_SPLIT);
}

/// Puts each elbow on its shoulder-to-wrist line, `split` of the way along.
pub fn place_elbows_at(joints: &mut [Point3<f32>; 21], split: f32) {
    for side in ["l", "r"] {
        let [sh, el, wr] =
            ["shoulder", "elbow", "wrist"].map(|j| joint_index(&format!("{side}_{j}")));
        joints[el] = joints[sh] + (joints[wr] - joints[sh]) * split;
    }
}

/// Puts the neck [`NECK_ABOVE_SHOULDERS`] of the height above the shoulders' line (its x and
/// z stay).
pub fn place_neck(joints: &mut [Point3<f32>; 21], height_mm: f32) {
    place_neck_at(joints, NECK_ABOVE_SHOULDERS * height_mm);
}

/// Puts the neck `above_mm` above the shoulders' line (its x and z stay).
pub fn place_neck_at(joints: &mut [Point3<f32>; 21], above_mm: f32) {
    let [neck, ls, rs] = ["neck", "l_shoulder", "r_shoulder"].map(joint_index);
    joints[neck].y = (joints[ls].y + joints[rs].y) / 2.0 + above_mm;
}

/// Parent of each joint in [`JOINT_NAMES`].
pub const JOINT_PARENTS: [Option<usize>; 21] = [
    None,
    Some(0),
    Some(1),
    Some(2),
    Some(3),
    Some(2),
    Some(5),
    Some(6),
    Some(7),
    Some(2),
    Some(9),
    Some(10),
    Some(11),
    Some(0),
    Some(13),
    Some(14),
    Some(15),
    Some(0),
    Some(17),
    Some(18),
    Some(19),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub fn unit(self) -> Vector3<f32> {
        match self {
            Axis::X => Vector3::x(),
            Axis::Y => Vector3::y(),
            Axis::Z => Vector3::z(),
        }
    }
}

/// One angle of the pose vector: the joint it turns, about which local axis, and the sign that
/// maps the Table 5.1 range onto the anatomical motion.
#[derive(Debug, Clone, Copy)]
pub struct Dof {
    pub joint: &'static str,
    pub axis: Axis,
    /// +1 or -1: the rotation is `sign * angle` about `axis`.
    pub sign: f32,
}

const fn dof(joint: &'static str, axis: Axis, sign: f32) -> Dof {
    Dof { joint, axis, sign }
}

/// The 29 angles in pose-vector order (matching `pose::ANGLE_NAMES`).
pub const DOFS: [Dof; ANGLE_COUNT] = [
    dof("neck", Axis::Z, 1.0),  // neck_roll: + tilts towards the right shoulder
    dof("neck", Axis::X, 1.0),  // neck_pitch: + nods forward
    dof("spine", Axis::Z, 1.0), // spine_roll: side bend
    dof("spine", Axis::X, 1.0), // spine_pitch: + bends forward (0.5), - backward (0.2)
    dof("spine", Axis::Y, 1.0), // spine_yaw: twist
    dof("l_collar", Axis::Z, 1.0), // l_collar_roll: + shrugs up
    dof("l_collar", Axis::Y, 1.0), // l_collar_yaw: - brings the shoulder forward
    dof("r_collar", Axis::Z, -1.0), // r_collar_roll: + shrugs up
    dof("r_collar", Axis::Y, 1.0), // r_collar_yaw: + brings the shoulder forward
    dof("l_shoulder", Axis::X, 1.0), // l_shoulder_roll: twist about the arm
    dof("l_shoulder", Axis::Z, -1.0), // l_shoulder_pitch: + lowers the arm (1.57 = at the side)
    dof("l_shoulder", Axis::Y, 1.0), // l_shoulder_yaw: - swings the arm forward
    dof("r_shoulder", Axis::X, -1.0), // r_shoulder_roll: twist about the arm (mirrored)
    dof("r_shoulder", Axis::Z, 1.0), // r_shoulder_pitch: + lowers the arm
    dof("r_shoulder", Axis::Y, 1.0), // r_shoulder_yaw: + swings the arm forward
    dof("l_elbow", Axis::Y, 1.0), // l_elbow_yaw: - bends the forearm forward
    dof("r_elbow", Axis::Y, 1.0), // r_elbow_yaw: + bends the forearm forward
    dof("l_hip", Axis::Y, 1.0), // l_hip_roll: twist about the thigh
    dof("l_hip", Axis::X, -1.0), // l_hip_pitch: + raises the thigh forward (flexion)
    dof("l_hip", Axis::Z, -1.0), // l_hip_yaw: - moves the leg outwards (abduction)
    dof("r_hip", Axis::Y, -1.0), // r_hip_roll: twist about the thigh (mirrored)
    dof("r_hip", Axis::X, -1.0), // r_hip_pitch: + raises the thigh forward
    dof("r_hip", Axis::Z, -1.0), // r_hip_yaw: + moves the leg outwards
    dof("l_knee", Axis::X, -1.0), // l_knee_pitch: - bends the knee (shin goes back)
    dof("r_knee", Axis::X, -1.0), // r_knee_pitch: - bends the knee
    dof("l_ankle", Axis::X, -1.0), // l_ankle_pitch: + lifts the toes (dorsiflexion)
    dof("l_ankle", Axis::Y, 1.0), // l_ankle_yaw: turns the toes
    dof("r_ankle", Axis::X, -1.0), // r_ankle_pitch: + lifts the toes
    dof("r_ankle", Axis::Y, -1.0), // r_ankle_yaw: turns the toes (mirrored)
];

/// A pose of the tracker skeleton: where the avatar frame sits in the camera frame and the 29
/// joint angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position of the pelvis joint in the camera frame, mm.
    pub root_mm: Vector3<f32>,
    /// Orientation of the avatar frame in the camera frame.
    pub orientation: UnitQuaternion<f32>,
    /// Radians, in `pose::ANGLE_NAMES` order.
    pub angles: [f32; ANGLE_COUNT],
}

impl Pose {
    /// The rest pose (T-pose) with the pelvis at `root_mm`, avatar axes as given.
    pub fn rest(root_mm: Vector3<f32>, orientation: UnitQuaternion<f32>) -> Self {
        Pose {
            root_mm,
            orientation,
            angles: [0.0; ANGLE_COUNT],
        }
    }

    /// From the 36 numbers of `formats.md` (the quaternion is normalised; a zero one is refused).
    pub fn from_vector(v: &[f32; POSE_LEN]) -> Result<Self> {
        if !v.iter().all(|x| x.is_finite()) {
            bail!("pose vector has a non-finite value");
        }
        let q = nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]);
        if q.norm() < 1e-6 {
            bail!("pose vector has a zero quaternion");
        }
        let mut angles = [0.0; ANGLE_COUNT];
        angles.copy_from_slice(&v[7..]);
        Ok(Pose {
            root_mm: Vector3::new(v[0], v[1], v[2]),
            orientation: UnitQuaternion::from_quaternion(q),
            angles,
        })
    }

    pub fn to_vector(&self) -> [f32; POSE_LEN] {
        let mut v = [0.0; POSE_LEN];
        v[..3].copy_from_slice(self.root_mm.as_slice());
        let q = self.orientation.quaternion();
        v[3..7].copy_from_slice(&[q.i, q.j, q.k, q.w]);
        v[7..].copy_from_slice(&self.angles);
        v
    }

    /// Clamps every angle into its Table 5.1 range; returns how many were out of range.
    pub fn clamp_to_limits(&mut self) -> usize {
        let mut clamped = 0;
        for (a, &(lo, hi)) in self.angles.iter_mut().zip(&ANGLE_LIMITS) {
            if *a < lo || *a > hi {
                clamped += 1;
                *a = a.clamp(lo, hi);
            }
        }
        clamped
    }

    pub fn within_limits(&self) -> bool {
        self.angles
            .iter()
            .zip(&ANGLE_LIMITS)
            .all(|(a, &(lo, hi))| *a >= lo && *a <= hi)
    }
}

/// Which skeleton joint each of the 29 angles turns, resolved once per skeleton.
#[derive(Debug, Clone)]
pub struct PoseMap {
    dof_joint: [usize; ANGLE_COUNT],
    root: usize,
    eval_joints: [usize; 13],
    /// The root joint's rest position (avatar frame), cached: the tracker poses thousands of
    /// hypotheses a frame and must not walk the skeleton for it each time.
    rest_root: Point3<f32>,
}

impl PoseMap {
    /// Resolves the tracker's joint names on `skeleton`; names every missing joint.
    pub fn new(skeleton: &Skeleton) -> Result<Self> {
        let mut missing: Vec<&str> = Vec::new();
        let mut find = |name: &'static str| -> usize {
            skeleton.find(name).unwrap_or_else(|| {
                if !missing.contains(&name) {
                    missing.push(name);
                }
                0
            })
        };
        let root = find("pelvis");
        let dof_joint = DOFS.map(|d| find(d.joint));
        let eval_joints = EVAL_JOINTS.map(&mut find);
        if !missing.is_empty() {
            bail!(
                "the skeleton lacks joints the tracker needs: {}",
                missing.join(", ")
            );
        }
        Ok(PoseMap {
            dof_joint,
            root,
            eval_joints,
            rest_root: skeleton_root_rest(skeleton, root),
        })
    }

    /// Global transforms of every joint under `pose`, in the camera frame (mm), written into
    /// `out` (resized once, then reused without allocating).
    pub fn globals_into(&self, skeleton: &Skeleton, pose: &Pose, out: &mut Vec<Matrix4<f32>>) {
        let joints = skeleton.joints();
        out.clear();
        out.resize(joints.len(), Matrix4::identity());
        let rest_root = self.rest_root;
        // camera_from_avatar: the rest pelvis lands on root_mm, turned by the orientation.
        let camera_from_avatar = Translation3::from(pose.root_mm).to_homogeneous()
            * pose.orientation.to_homogeneous()
            * Translation3::from(-rest_root.coords).to_homogeneous();
        for (i, j) in joints.iter().enumerate() {
            let parent = match j.parent {
                Some(p) => out[p],
                None => camera_from_avatar,
            };
            out[i] = parent * j.rest_local * self.local_rotation(i, &pose.angles);
        }
    }

    /// The rotation the pose applies at joint `i`: yaw * pitch * roll of its angles, composed in
    /// pose-vector order reversed so the first-listed angle acts innermost.
    fn local_rotation(&self, i: usize, angles: &[f32; ANGLE_COUNT]) -> Matrix4<f32> {
        let mut r = Rotation3::<f32>::identity();
        for (k, d) in DOFS.iter().enumerate() {
            if self.dof_joint[k] == i && angles[k] != 0.0 {
                let rk = Rotation3::from_axis_angle(
                    &nalgebra::Unit::new_unchecked(d.axis.unit()),
                    d.sign * angles[k],
                );
                r = rk * r;
            }
        }
        r.to_homogeneous()
    }

    /// The 13 evaluation joints' positions from global transforms (camera frame, mm).
    pub fn eval_positions(&self, globals: &[Matrix4<f32>]) -> [Point3<f32>; 13] {
        self.eval_joints.map(|j| {
            let m = &globals[j];
            Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])
        })
    }

    pub fn root(&self) -> usize {
        self.root
    }
}

fn skeleton_root_rest(skeleton: &Skeleton, root: usize) -> Point3<f32> {
    skeleton.rest_positions()[root]
}

/// Joint centres (avatar frame, mm) of a tracker skeleton, in [`JOINT_NAMES`] order, into a
/// skeleton whose rest transforms are pure translations (local axes = avatar axes).
pub fn skeleton_from_positions(positions: &[Point3<f32>; 21]) -> Skeleton {
    let joints = JOINT_NAMES
        .iter()
        .zip(JOINT_PARENTS)
        .enumerate()
        .map(|(i, (name, parent))| {
            let offset = match parent {
                Some(p) => positions[i] - positions[p],
                None => positions[i].coords,
            };
            let limits = joint_limits(name);
            Joint {
                name: (*name).to_string(),
                parent,
                rest_local: Translation3::from(offset).to_homogeneous(),
                limits,
            }
        })
        .collect();
    Skeleton::new(joints).expect("the tracker skeleton is parents-first with unique names")
}

/// Table 5.1 limits of a joint as rotation ranges about its local X, Y, Z (radians); `None` for
/// joints the pose vector does not move.
pub fn joint_limits(name: &str) -> Option<super::JointLimits> {
    let mut lim = super::JointLimits {
        min: [0.0; 3],
        max: [0.0; 3],
    };
    let mut any = false;
    for (k, d) in DOFS.iter().enumerate() {
        if d.joint == name {
            let (lo, hi) = ANGLE_LIMITS[k];
            let (lo, hi) = if d.sign > 0.0 { (lo, hi) } else { (-hi, -lo) };
            let a = d.axis as usize;
            lim.min[a] = lo;
            lim.max[a] = hi;
            any = true;
        }
    }
    any.then_some(lim)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every joint but `moved` as it was.
    fn only_moved(out: &[Point3<f32>; 21], before: &[Point3<f32>; 21], moved: &[&str]) {
        for (k, (a, b)) in out.iter().zip(before).enumerate() {
            if !moved.contains(&JOINT_NAMES[k]) {
                assert_eq!(a, b, "{}", JOINT_NAMES[k]);
            }
        }
    }

    #[test]
    fn elbows_go_to_the_split_of_the_arm() {
        let at = joint_index;
        let mut j = [Point3::origin(); 21];
        // A left arm 500 mm long along +X, its elbow 30 mm too far out and 4 mm below the line.
        j[at("l_shoulder")] = Point3::new(180.0, 1300.0, 0.0);
        j[at("l_wrist")] = Point3::new(680.0, 1300.0, 0.0);
        j[at("l_elbow")] = Point3::new(180.0 + 0.56 * 500.0 + 30.0, 1296.0, 0.0);
        // The right arm slopes down and back.
        j[at("r_shoulder")] = Point3::new(-180.0, 1300.0, 0.0);
        j[at("r_wrist")] = Point3::new(-580.0, 1000.0, -30.0);
        let mut out = j;
        place_elbows(&mut out);
        let want_l = Point3::new(180.0 + ELBOW_SPLIT * 500.0, 1300.0, 0.0);
        let want_r = Point3::new(
            -180.0 - ELBOW_SPLIT * 400.0,
            1300.0 - ELBOW_SPLIT * 300.0,
            -ELBOW_SPLIT * 30.0,
        );
        assert!(
            (out[at("l_elbow")] - want_l).norm() < 1e-3,
            "{}",
            out[at("l_elbow")]
        );
        assert!(
            (out[at("r_elbow")] - want_r).norm() < 1e-3,
            "{}",
            out[at("r_elbow")]
        );
        only_moved(&out, &j, &["l_elbow", "r_elbow"]);
    }

    #[test]
    fn the_neck_goes_above_the_shoulders() {
        let at = joint_index;
        let mut j = [Point3::new(3.0, 4.0, 5.0); 21];
        j[at("l_shoulder")] = Point3::new(180.0, 1300.0, -4.0);
        j[at("r_shoulder")] = Point3::new(-180.0, 1304.0, -4.0);
        j[at("neck")] = Point3::new(1.0, 1340.0, -9.0);
        let mut out = j;
        place_neck(&mut out, 1600.0);
        let want = Point3::new(1.0, 1302.0 + NECK_ABOVE_SHOULDERS * 1600.0, -9.0);
        assert!(
            (out[at("neck")] - want).norm() < 1e-3,
            "{}",
            out[at("neck")]
        );
        only_moved(&out, &j, &["neck"]);
    }

    #[test]
    fn the_spine_goes_to_its_definition() {
        let at = joint_index;
        let mut j = [Point3::new(1.0, 2.0, 3.0); 21];
        // A 1600 mm body standing on y = 10, hips a little to the left and 20 mm forward.
        j[at("l_hip")] = Point3::new(95.0, 810.0, 20.0);
        j[at("r_hip")] = Point3::new(-85.0, 812.0, 22.0);
        j[at("spine")] = Point3::new(4.0, 1010.0, -30.0);
        let mut out = j;
        place_spine(&mut out, 10.0, 1600.0);
        let s = out[at("spine")];
        assert!((s.x - 5.0).abs() < 1e-3, "{s}");
        assert!((s.y - (10.0 + 0.60 * 1600.0)).abs() < 1e-3, "{s}");
        assert!((s.z - (21.0 - 0.004 * 1600.0)).abs() < 1e-3, "{s}");
        only_moved(&out, &j, &["spine"]);
    }
}
