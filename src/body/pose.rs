//! Names and limits of the 36-D pose vector (`docs/formats.md`) and of the 13 evaluation joints.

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
