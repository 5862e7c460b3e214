//! Names and limits of the 36-D pose vector (`docs/formats.md`) and of the 13 evaluation joints.

use crate::body::human::Pose;
use nalgebra::{UnitQuaternion, Vector3};

/// Number of joint angles after the 3 position and 4 quaternion components.
pub const ANGLE_COUNT: usize = 29;
/// Total length of the pose vector.
pub const POSE_LEN: usize = 3 + 4 + ANGLE_COUNT;

/// The angles in pose-vector order, as they appear in `poses.csv` headers.
pub const ANGLE_NAMES: [&str; ANGLE_COUNT] = [
    "neck_roll",
    "neck_pitch",
    "spine_roll",
    "spine_pitch",
    "spine_yaw",
    "l_collar_roll",
    "l_collar_yaw",
    "r_collar_roll",
    "r_collar_yaw",
    "l_shoulder_roll",
    "l_shoulder_pitch",
    "l_shoulder_yaw",
    "r_shoulder_roll",
    "r_shoulder_pitch",
    "r_shoulder_yaw",
    "l_elbow_yaw",
    "r_elbow_yaw",
    "l_hip_roll",
    "l_hip_pitch",
    "l_hip_yaw",
    "r_hip_roll",
    "r_hip_pitch",
    "r_hip_yaw",
    "l_knee_pitch",
    "r_knee_pitch",
    "l_ankle_pitch",
    "l_ankle_yaw",
    "r_ankle_pitch",
    "r_ankle_yaw",
];

/// The method's Table 5.1 limits (radians, min..max), in [`ANGLE_NAMES`] order.
pub const ANGLE_LIMITS: [(f32, f32); ANGLE_COUNT] = [
    (-0.4, 0.4),
    (-0.3, 0.3),
    (-0.5, 0.5),
    (-0.2, 0.5),
    (-1.5, 1.5),
    (-0.1, 0.1),
    (-0.15, 0.1),
    (-0.1, 0.1),
    (-0.1, 0.15),
    (-4.0, 4.0),
    (-1.8, 1.57),
    (-2.0, 1.4),
    (-4.0, 4.0),
    (-1.8, 1.57),
    (-1.4, 2.0),
    (-2.5, 0.0),
    (0.0, 2.5),
    (-1.57, 1.57),
    (-0.78, 2.0),
    (-1.2, 0.5),
    (-1.57, 1.57),
    (-0.78, 2.0),
    (-0.5, 1.2),
    (-2.8, 0.1),
    (-2.8, 0.1),
    (-0.6, 0.6),
    (-0.7, 0.7),
    (-0.6, 0.6),
    (-0.7, 0.7),
];

/// Column names of the first seven pose-vector entries.
pub const ROOT_NAMES: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];

/// The 13 evaluation joints, in file order.
pub const EVAL_JOINTS: [&str; 13] = [
    "neck",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_hip",
    "r_knee",
    "r_ankle",
    "l_hip",
    "l_knee",
    "l_ankle",
];

/// One of the 13 evaluation joints; its discriminant is its place in [`EVAL_JOINTS`] and in
/// every per-joint array, which it indexes directly (`joints[EvalJoint::LWrist]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EvalJoint {
    Neck,
    RShoulder,
    RElbow,
    RWrist,
    LShoulder,
    LElbow,
    LWrist,
    RHip,
    RKnee,
    RAnkle,
    LHip,
    LKnee,
    LAnkle,
}

impl EvalJoint {
    /// Every joint, in file order.
    pub const ALL: [EvalJoint; 13] = {
        use EvalJoint::*;
        [
            Neck, RShoulder, RElbow, RWrist, LShoulder, LElbow, LWrist, RHip, RKnee, RAnkle, LHip,
            LKnee, LAnkle,
        ]
    };

    pub const fn index(self) -> usize {
        self as usize
    }

    /// The name `formats.md` gives the joint (CSV headers).
    pub fn name(self) -> &'static str {
        EVAL_JOINTS[self.index()]
    }
}

impl<T> std::ops::Index<EvalJoint> for [T; 13] {
    type Output = T;
    fn index(&self, j: EvalJoint) -> &T {
        &self[j.index()]
    }
}

impl<T> std::ops::IndexMut<EvalJoint> for [T; 13] {
    fn index_mut(&mut self, j: EvalJoint) -> &mut T {
        &mut self[j.index()]
    }
}

/// A part of the body whose angles move together: what a PSO perturbation disturbs at once,
/// what the tracker holds when it has left the image or refits on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Limb {
    Head,
    Spine,
    LeftArm,
    RightArm,
    LeftLeg,
    RightLeg,
}

impl Limb {
    pub const COUNT: usize = 6;
    pub const ALL: [Limb; Limb::COUNT] = [
        Limb::Head,
        Limb::Spine,
        Limb::LeftArm,
        Limb::RightArm,
        Limb::LeftLeg,
        Limb::RightLeg,
    ];
    pub const ARMS: [Limb; 2] = [Limb::LeftArm, Limb::RightArm];

    pub const fn index(self) -> usize {
        self as usize
    }

    /// The limb's bit in a set of limbs kept as a mask (`PsoOptions::perturb_limbs`).
    pub const fn bit(self) -> u8 {
        1 << self as usize
    }

    /// Its angles, as indices into the 29 of [`ANGLE_NAMES`].
    pub fn angles(self) -> &'static [usize] {
        match self {
            Limb::Head => &[0, 1],
            Limb::Spine => &[2, 3, 4],
            Limb::LeftArm => &[5, 6, 9, 10, 11, 15],
            Limb::RightArm => &[7, 8, 12, 13, 14, 16],
            Limb::LeftLeg => &[17, 18, 19, 23, 25, 26],
            Limb::RightLeg => &[20, 21, 22, 24, 27, 28],
        }
    }

    /// The joint it hangs from (shoulder, hip) and its middle and end joints (elbow and wrist,
    /// knee and ankle); the head and spine have none.
    pub fn joints(self) -> Option<(EvalJoint, [EvalJoint; 2])> {
        use EvalJoint::*;
        match self {
            Limb::Head | Limb::Spine => None,
            Limb::LeftArm => Some((LShoulder, [LElbow, LWrist])),
            Limb::RightArm => Some((RShoulder, [RElbow, RWrist])),
            Limb::LeftLeg => Some((LHip, [LKnee, LAnkle])),
            Limb::RightLeg => Some((RHip, [RKnee, RAnkle])),
        }
    }
}

/// The pose vector as the optimiser moves it: the root (mm), the quaternion (x, y, z, w) and
/// the 29 angles, each part read through its name instead of an offset into 36 numbers.
/// note: between steps the quaternion is not kept unit, so this is not yet a
/// [`Pose`](crate::body::human::Pose); [`PoseVec::pose`] makes one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseVec(pub [f32; POSE_LEN]);

/// Where the parts start in the 36 numbers (`formats.md`).
const QUAT_AT: usize = 3;
const ANGLES_AT: usize = 7;

impl PoseVec {
    pub const ZERO: PoseVec = PoseVec([0.0; POSE_LEN]);

    /// Every component `v` (a spread or bound the same in each dimension).
    pub fn splat(v: f32) -> Self {
        PoseVec([v; POSE_LEN])
    }

    /// Position of the pelvis joint in the camera frame, mm.
    pub fn root_mm(&self) -> &[f32; 3] {
        part(&self.0, 0)
    }

    pub fn root_mm_mut(&mut self) -> &mut [f32; 3] {
        part_mut(&mut self.0, 0)
    }

    /// The orientation's quaternion as (x, y, z, w), possibly not unit.
    pub fn quat_xyzw(&self) -> &[f32; 4] {
        part(&self.0, QUAT_AT)
    }

    pub fn quat_xyzw_mut(&mut self) -> &mut [f32; 4] {
        part_mut(&mut self.0, QUAT_AT)
    }

    /// The joint angles (radians) in [`ANGLE_NAMES`] order.
    pub fn angles(&self) -> &[f32; ANGLE_COUNT] {
        part(&self.0, ANGLES_AT)
    }

    pub fn angles_mut(&mut self) -> &mut [f32; ANGLE_COUNT] {
        part_mut(&mut self.0, ANGLES_AT)
    }

    /// The root and the orientation: the seven numbers that place the body as a whole.
    pub fn placement(&self) -> &[f32; ANGLES_AT] {
        part(&self.0, 0)
    }

    pub fn placement_mut(&mut self) -> &mut [f32; ANGLES_AT] {
        part_mut(&mut self.0, 0)
    }

    pub fn set_root_mm(&mut self, root: &Vector3<f32>) {
        *self.root_mm_mut() = [root.x, root.y, root.z];
    }

    pub fn set_orientation(&mut self, q: &UnitQuaternion<f32>) {
        let q = q.quaternion();
        *self.quat_xyzw_mut() = [q.i, q.j, q.k, q.w];
    }

    /// The same rotation with a unit quaternion whose w is not negative, so that successive
    /// solutions (and the bounds around them) stay in one hemisphere.
    pub fn canonical(mut self) -> Self {
        let q = self.quat_xyzw_mut();
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if n > 1e-6 {
            let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
            for v in q.iter_mut() {
                *v *= sign / n;
            }
        }
        self
    }

    /// The pose this stands for (its quaternion normalised); `None` for a zero quaternion.
    pub fn pose(&self) -> Option<Pose> {
        Pose::from_vector(&self.0).ok()
    }
}

impl From<&Pose> for PoseVec {
    fn from(pose: &Pose) -> Self {
        PoseVec(pose.to_vector())
    }
}

fn part<const N: usize>(v: &[f32; POSE_LEN], at: usize) -> &[f32; N] {
    v[at..at + N]
        .try_into()
        .expect("a part inside the pose vector")
}

fn part_mut<const N: usize>(v: &mut [f32; POSE_LEN], at: usize) -> &mut [f32; N] {
    (&mut v[at..at + N])
        .try_into()
        .expect("a part inside the pose vector")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The parts land where `formats.md` puts them: x y z, qx qy qz qw, then the angles.
    #[test]
    fn parts_follow_the_file_layout() {
        let mut v = PoseVec::ZERO;
        v.set_root_mm(&Vector3::new(1.0, 2.0, 3.0));
        *v.quat_xyzw_mut() = [0.1, 0.2, 0.3, 0.4];
        v.angles_mut()[ANGLE_COUNT - 1] = 5.0;
        assert_eq!(&v.0[..7], &[1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.4]);
        assert_eq!(v.0[POSE_LEN - 1], 5.0);
        assert_eq!(v.angles()[0], 0.0);
    }

    /// The enums agree with the name tables: joints with `EVAL_JOINTS`, limbs' joints with
    /// their sides, and every angle in exactly one limb.
    #[test]
    fn joints_and_limbs_agree_with_the_tables() {
        for (i, j) in EvalJoint::ALL.iter().enumerate() {
            assert_eq!(j.index(), i);
            assert_eq!(j.name(), EVAL_JOINTS[i]);
        }
        for limb in Limb::ALL {
            if let Some((base, ends)) = limb.joints() {
                let side = &base.name()[..2];
                assert!(ends.iter().all(|e| e.name().starts_with(side)), "{limb:?}");
            }
        }
        let mut owners = [0; ANGLE_COUNT];
        for limb in Limb::ALL {
            for &a in limb.angles() {
                owners[a] += 1;
                let name = ANGLE_NAMES[a];
                let side_ok = match limb {
                    Limb::LeftArm | Limb::LeftLeg => name.starts_with("l_"),
                    Limb::RightArm | Limb::RightLeg => name.starts_with("r_"),
                    Limb::Head => name.starts_with("neck"),
                    Limb::Spine => name.starts_with("spine"),
                };
                assert!(side_ok, "{limb:?} has {name}");
            }
        }
        assert_eq!(owners, [1; ANGLE_COUNT]);
    }

    /// A quaternion with a negative w is flipped and scaled to unit length: the same rotation.
    #[test]
    fn canonical_is_unit_with_w_not_negative() {
        let mut v = PoseVec::ZERO;
        *v.quat_xyzw_mut() = [0.0, 0.0, 0.6, -0.8];
        v.quat_xyzw_mut().iter_mut().for_each(|c| *c *= 2.0);
        let c = v.canonical();
        let q = c.quat_xyzw();
        assert!(
            (q[2] + 0.6).abs() < 1e-6 && (q[3] - 0.8).abs() < 1e-6,
            "{q:?}"
        );
        let angle = c
            .pose()
            .unwrap()
            .orientation
            .angle_to(&v.pose().unwrap().orientation);
        assert!(angle < 1e-3, "{angle} rad");
        assert!(PoseVec::ZERO.pose().is_none());
        assert_eq!(
            PoseVec::ZERO.canonical(),
            PoseVec::ZERO,
            "a zero quaternion stays"
        );
    }
}
