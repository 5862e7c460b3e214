//! Motions for the tracker skeleton: BVH retargeting, export back to BVH, resampling, and a few
//! procedural motions for tests that must not depend on files.
//!
//! Motion poses live in a world frame with the avatar conventions (+Y up, floor at y = 0): the
//! pose's root is the pelvis position in that frame. Whoever films the motion (the synthetic
//! sequence generator) composes its own camera-from-world transform.

use super::Skeleton;
use super::human::{self, DOFS, JOINT_NAMES, JOINT_PARENTS, Pose, PoseMap};
use super::pose::{ANGLE_COUNT, ANGLE_LIMITS, ANGLE_NAMES};
use crate::body::mocap::{BvhJoint, Channel, Motion};
use anyhow::{Result, bail};
use nalgebra::{Matrix3, Matrix4, Point3, Rotation3, UnitQuaternion, Vector3};

/// A sequence of poses at a fixed rate.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseSequence {
    pub fps: f32,
    pub poses: Vec<Pose>,
}

/// What retargeting had to give up to fit the tracker's skeleton and limits.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RetargetReport {
    /// Angle values that fell outside the Table 5.1 limits and were clamped.
    pub clamped_angles: usize,
    /// Frames with at least one clamped angle.
    pub clamped_frames: usize,
    /// The clamped angle names, most frequent first, with counts.
    pub clamped_by_angle: Vec<(String, usize)>,
    /// Root translation scale applied (target pelvis height / source hip height).
    pub root_scale: f32,
    /// BVH joint used for each tracker joint.
    pub joint_map: Vec<(String, String)>,
}

/// Candidate BVH names for each tracker joint: the DAZ-style and lower-case CMU conversions, and
/// MakeHuman's cmu_mb rig. Compared case-insensitively.
fn candidates(joint: &str) -> &'static [&'static str] {
    match joint {
        "pelvis" => &["hip", "hips", "pelvis", "root"],
        "spine" => &["abdomen", "lowerback", "spine", "spine01"],
        "chest" => &["chest", "spine1", "spine02", "spine2"],
        "neck" => &["neck", "neck01"],
        "head" => &["head"],
        "l_collar" => &["lcollar", "leftshoulder", "clavicle.l", "lclavicle"],
        "l_shoulder" => &["lshoulder", "lshldr", "leftarm", "upperarm.l", "lupperarm"],
        "l_elbow" => &["lelbow", "lforearm", "leftforearm", "lowerarm.l"],
        "l_wrist" => &["lhand", "lefthand", "wrist.l", "hand.l"],
        "l_hip" => &["lhip", "lthigh", "leftupleg", "upperleg.l", "thigh.l"],
        "l_knee" => &["lknee", "lshin", "leftleg", "lowerleg.l", "shin.l"],
        "l_ankle" => &["lfoot", "leftfoot", "foot.l"],
        "l_toe" => &["ltoe", "ltoes", "lefttoebase", "toe.l"],
        "r_collar" => &["rcollar", "rightshoulder", "clavicle.r", "rclavicle"],
        "r_shoulder" => &["rshoulder", "rshldr", "rightarm", "upperarm.r", "rupperarm"],
        "r_elbow" => &["relbow", "rforearm", "rightforearm", "lowerarm.r"],
        "r_wrist" => &["rhand", "righthand", "wrist.r", "hand.r"],
        "r_hip" => &["rhip", "rthigh", "rightupleg", "upperleg.r", "thigh.r"],
        "r_knee" => &["rknee", "rshin", "rightleg", "lowerleg.r", "shin.r"],
        "r_ankle" => &["rfoot", "rightfoot", "foot.r"],
        "r_toe" => &["rtoe", "rtoes", "righttoebase", "toe.r"],
        _ => &[],
    }
}

/// For a joint with angles, the joint whose world orientation they must reproduce: the spine
/// carries the rigid chest, the neck the rigid head.
fn orientation_target(joint: usize) -> usize {
    match JOINT_NAMES[joint] {
        "spine" => 2,
        "neck" => 4,
        _ => joint,
    }
}

fn rotation_of(m: &Matrix4<f32>) -> Matrix3<f32> {
    m.fixed_view::<3, 3>(0, 0).into_owned()
}

/// Retargets a BVH motion onto a tracker skeleton. The BVH rest pose must be a T-pose facing +Z
/// with +X to the subject's left (as CMU conversions are); the motion's bone rotations are
/// carried over joint by joint, fitted to each joint's degrees of freedom and limits.
pub fn retarget(motion: &Motion, skeleton: &Skeleton) -> Result<(PoseSequence, RetargetReport)> {
    let map = PoseMap::new(skeleton)?;
    let bvh_of = match_joints(motion)?;
    if motion.frame_count() == 0 {
        bail!("the BVH has no frames");
    }
    let source = Source {
        motion,
        bvh_of,
        rest_bvh: motion.global_transforms(usize::MAX),
    };
    let root_scale = source.root_scale(skeleton.rest_positions()[map.root()])?;
    let mut report = RetargetReport {
        root_scale,
        joint_map: source.joint_map(),
        ..Default::default()
    };
    let mut clamped_count = [0usize; ANGLE_COUNT];
    let mut poses = Vec::with_capacity(motion.frame_count());
    for f in 0..motion.frame_count() {
        let mut pose = source.fit_frame(f, root_scale);
        clamp_counted(&mut pose, &mut clamped_count, &mut report);
        poses.push(pose);
    }
    report.clamped_by_angle = clamped_by_angle(clamped_count);
    Ok((
        PoseSequence {
            fps: motion.fps(),
            poses,
        },
        report,
    ))
}

/// The BVH joint of each tracker joint (`usize::MAX`: none, allowed for toes only).
fn match_joints(motion: &Motion) -> Result<[usize; 21]> {
    let mut bvh_of = [usize::MAX; 21];
    let mut missing = Vec::new();
    for (j, name) in JOINT_NAMES.iter().enumerate() {
        let found = std::iter::once(name).chain(candidates(name)).find_map(|c| {
            motion
                .joints
                .iter()
                .position(|b| b.name.eq_ignore_ascii_case(c))
        });
        match found {
            Some(b) => bvh_of[j] = b,
            None if name.ends_with("_toe") => {}
            None => missing.push(*name),
        }
    }
    if !missing.is_empty() {
        bail!(
            "the BVH has no joint for {} (known names: e.g. {})",
            missing.join(", "),
            missing
                .iter()
                .map(|m| candidates(m).join("/"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(bvh_of)
}

/// The BVH motion with its joints matched to the tracker's.
struct Source<'a> {
    motion: &'a Motion,
    bvh_of: [usize; 21],
    rest_bvh: Vec<Matrix4<f32>>,
}

impl Source<'_> {
    /// The factor from the BVH's units to the skeleton's mm: the skeleton's pelvis height over
    /// the BVH hip's height above its lowest rest point.
    fn root_scale(&self, pelvis_rest: Point3<f32>) -> Result<f32> {
        let hip_rest_y =
            self.rest_bvh[self.bvh_of[0]][(1, 3)] - lowest_rest_point(self.motion, &self.rest_bvh);
        if hip_rest_y <= 0.0 {
            bail!("the BVH's hip is not above its feet in the rest pose");
        }
        Ok(pelvis_rest.y / hip_rest_y)
    }

    fn joint_map(&self) -> Vec<(String, String)> {
        JOINT_NAMES
            .iter()
            .zip(&self.bvh_of)
            .filter(|(_, b)| **b != usize::MAX)
            .map(|(j, b)| (j.to_string(), self.motion.joints[*b].name.clone()))
            .collect()
    }

    /// Frame `f` as a tracker pose, before the limits.
    fn fit_frame(&self, f: usize, root_scale: f32) -> Pose {
        let g = self.motion.global_transforms(f);
        // World orientation of each tracker joint: the BVH bone's rotation from its rest.
        let target = |j: usize| -> Matrix3<f32> {
            let b = self.bvh_of[j];
            if b == usize::MAX {
                return target_parent_fallback(j, &self.bvh_of, &g, &self.rest_bvh);
            }
            rotation_of(&g[b]) * rotation_of(&self.rest_bvh[b]).transpose()
        };
        let root_rot = target(0);
        // BVH worlds stand on y = 0 (CMU's hip Yposition is its height above the floor).
        let hip = g[self.bvh_of[0]];
        let root_mm = Vector3::new(hip[(0, 3)], hip[(1, 3)], hip[(2, 3)]) * root_scale;
        let mut pose = Pose::rest(
            root_mm,
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(root_rot)),
        );
        // Parents first: each joint's angles fit what its parent actually achieved.
        let mut achieved = [Matrix3::<f32>::identity(); 21];
        achieved[0] = *pose.orientation.to_rotation_matrix().matrix();
        for j in 1..21 {
            let parent = JOINT_PARENTS[j].unwrap_or(0);
            let dofs: Vec<usize> = (0..ANGLE_COUNT)
                .filter(|&k| DOFS[k].joint == JOINT_NAMES[j])
                .collect();
            if !dofs.is_empty() {
                let want_world = target(orientation_target(j));
                let want_local = achieved[parent].transpose() * want_world;
                let bone = bone_direction(j);
                fit_angles(&mut pose.angles, &dofs, &want_local, &bone);
            }
            achieved[j] = achieved[parent] * local_rotation(j, &pose.angles);
        }
        pose
    }
}

/// Clamps the pose to the limits, counting what moved per angle and in the report.
fn clamp_counted(
    pose: &mut Pose,
    clamped_count: &mut [usize; ANGLE_COUNT],
    report: &mut RetargetReport,
) {
    let before = pose.angles;
    pose.clamp_to_limits();
    // Report only real excursions, not the fit's rounding at a limit.
    let mut n = 0;
    for k in 0..ANGLE_COUNT {
        if (before[k] - pose.angles[k]).abs() > 1e-3 {
            clamped_count[k] += 1;
            n += 1;
        }
    }
    if n > 0 {
        report.clamped_frames += 1;
        report.clamped_angles += n;
    }
}

/// The angles ever clamped, most often first (then by name).
fn clamped_by_angle(clamped_count: [usize; ANGLE_COUNT]) -> Vec<(String, usize)> {
    let mut by: Vec<(String, usize)> = ANGLE_NAMES
        .iter()
        .zip(clamped_count)
        .filter(|(_, c)| *c > 0)
        .map(|(n, c)| (n.to_string(), c))
        .collect();
    by.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    by
}

/// A joint with no BVH counterpart (a toe) keeps its parent's orientation.
fn target_parent_fallback(
    j: usize,
    bvh_of: &[usize; 21],
    g: &[Matrix4<f32>],
    rest: &[Matrix4<f32>],
) -> Matrix3<f32> {
    let mut p = JOINT_PARENTS[j];
    while let Some(pj) = p {
        if bvh_of[pj] != usize::MAX {
            return rotation_of(&g[bvh_of[pj]]) * rotation_of(&rest[bvh_of[pj]]).transpose();
        }
        p = JOINT_PARENTS[pj];
    }
    Matrix3::identity()
}

fn lowest_rest_point(motion: &Motion, rest: &[Matrix4<f32>]) -> f32 {
    let mut lo = f32::INFINITY;
    for (j, m) in motion.joints.iter().zip(rest) {
        lo = lo.min(m[(1, 3)]);
        if let Some(e) = j.end_site {
            lo = lo.min((m * e.push(1.0)).y);
        }
    }
    lo
}

/// The rest direction of the bone a joint moves (towards its child), in the avatar frame.
fn bone_direction(j: usize) -> Vector3<f32> {
    let name = JOINT_NAMES[j];
    let side = if name.starts_with("l_") { 1.0 } else { -1.0 };
    if name.ends_with("collar") || name.ends_with("shoulder") || name.ends_with("elbow") {
        Vector3::new(side, 0.0, 0.0)
    } else if name.ends_with("hip") || name.ends_with("knee") {
        -Vector3::y()
    } else if name.ends_with("ankle") {
        Vector3::z()
    } else {
        Vector3::y()
    }
}

/// The rotation the pose's angles apply at tracker joint `j` (as `PoseMap` composes them).
fn local_rotation(j: usize, angles: &[f32; ANGLE_COUNT]) -> Matrix3<f32> {
    let mut r = Matrix3::identity();
    for (k, d) in DOFS.iter().enumerate() {
        if d.joint == JOINT_NAMES[j] {
            let axis = nalgebra::Unit::new_unchecked(d.axis.unit());
            r = Rotation3::from_axis_angle(&axis, d.sign * angles[k]).into_inner() * r;
        }
    }
    r
}

/// Fits a joint's angles (indices `dofs`) to a wanted local rotation by Gauss-Newton on the
/// rotation's difference, weighting the bone's direction most (it places the child joint).
fn fit_angles(
    angles: &mut [f32; ANGLE_COUNT],
    dofs: &[usize],
    want: &Matrix3<f32>,
    bone: &Vector3<f32>,
) {
    let joint = human::DOFS[dofs[0]].joint;
    let j = human::joint_index(joint);
    let residual = |a: &[f32; ANGLE_COUNT]| -> [f32; 12] {
        let r = local_rotation(j, a);
        let d = r - want;
        let b = (r - want) * bone * 2.0;
        let mut out = [0.0; 12];
        out[..9].copy_from_slice(d.as_slice());
        out[9..].copy_from_slice(b.as_slice());
        out
    };
    // Start from the exact Euler solution's neighbourhood: zero, then a few restarts.
    let mut best = *angles;
    let mut best_cost = f32::INFINITY;
    for start in [0.0f32, 1.5, -1.5] {
        let mut a = *angles;
        for &k in dofs {
            a[k] = start;
        }
        for _ in 0..30 {
            let r0 = residual(&a);
            let n = dofs.len();
            let mut jac = vec![[0.0f32; 12]; n];
            for (c, &k) in dofs.iter().enumerate() {
                let mut ap = a;
                ap[k] += 1e-3;
                let rp = residual(&ap);
                for i in 0..12 {
                    jac[c][i] = (rp[i] - r0[i]) / 1e-3;
                }
            }
            // Normal equations (n <= 3).
            let mut jtj = nalgebra::DMatrix::<f32>::zeros(n, n);
            let mut jtr = nalgebra::DVector::<f32>::zeros(n);
            for p in 0..n {
                for q in 0..n {
                    jtj[(p, q)] = (0..12).map(|i| jac[p][i] * jac[q][i]).sum();
                }
                jtj[(p, p)] += 1e-6;
                jtr[p] = (0..12).map(|i| jac[p][i] * r0[i]).sum();
            }
            let Some(step) = jtj.lu().solve(&jtr) else {
                break;
            };
            let mut moved = 0.0f32;
            for (c, &k) in dofs.iter().enumerate() {
                let s = step[c].clamp(-0.5, 0.5);
                a[k] -= s;
                moved = moved.max(s.abs());
            }
            if moved < 1e-6 {
                break;
            }
        }
        // Angles are periodic: bring each into (-pi, pi].
        for &k in dofs {
            a[k] = wrap_angle(a[k]);
        }
        let cost: f32 = residual(&a).iter().map(|x| x * x).sum();
        if cost < best_cost - 1e-9 {
            best_cost = cost;
            best = a;
        }
    }
    *angles = best;
}

fn wrap_angle(a: f32) -> f32 {
    let tau = std::f32::consts::TAU;
    let w = (a + std::f32::consts::PI).rem_euclid(tau) - std::f32::consts::PI;
    if w <= -std::f32::consts::PI {
        w + tau
    } else {
        w
    }
}

impl PoseSequence {
    /// Resamples to `fps` by interpolation (positions and angles linearly, orientation by slerp).
    pub fn resampled(&self, fps: f32) -> Result<PoseSequence> {
        if !(fps.is_finite() && fps > 0.0) {
            bail!("frame rate {fps} is not positive");
        }
        if self.poses.is_empty() || (fps - self.fps).abs() < 1e-6 {
            return Ok(PoseSequence {
                fps,
                poses: self.poses.clone(),
            });
        }
        let duration = (self.poses.len() - 1) as f32 / self.fps;
        let n = (duration * fps).floor() as usize + 1;
        let poses = (0..n)
            .map(|i| {
                let t = i as f32 / fps * self.fps;
                let a = (t.floor() as usize).min(self.poses.len() - 1);
                let b = (a + 1).min(self.poses.len() - 1);
                let u = t - a as f32;
                interpolate(&self.poses[a], &self.poses[b], u)
            })
            .collect();
        Ok(PoseSequence { fps, poses })
    }

    /// Frames `start..start + count` (clipped to what exists).
    pub fn window(&self, start: usize, count: usize) -> PoseSequence {
        let end = (start + count).min(self.poses.len());
        PoseSequence {
            fps: self.fps,
            poses: self.poses[start.min(end)..end].to_vec(),
        }
    }
}

pub fn interpolate(a: &Pose, b: &Pose, u: f32) -> Pose {
    let angles = std::array::from_fn(|k| a.angles[k] + (b.angles[k] - a.angles[k]) * u);
    Pose {
        root_mm: a.root_mm + (b.root_mm - a.root_mm) * u,
        orientation: a.orientation.slerp(&b.orientation, u),
        angles,
    }
}

/// Writes poses of a tracker skeleton as a BVH motion (ZXY rotation channels, mm), so that any
/// BVH tool can play what the tracker estimated or the generator rendered.
pub fn to_bvh(skeleton: &Skeleton, seq: &PoseSequence) -> Result<Motion> {
    let map = PoseMap::new(skeleton)?;
    let rest = skeleton.rest_positions();
    let joints: Vec<BvhJoint> = skeleton
        .joints()
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let offset = match j.parent {
                Some(p) => rest[i] - rest[p],
                None => Vector3::zeros(),
            };
            let mut channels = vec![Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];
            if j.parent.is_none() {
                channels.splice(
                    0..0,
                    [Channel::Xposition, Channel::Yposition, Channel::Zposition],
                );
            }
            // Toes end on the floor, so a reader can tell the skeleton's height above it.
            let end_site = j
                .name
                .ends_with("_toe")
                .then(|| Vector3::new(0.0, -rest[i].y, 0.0));
            BvhJoint {
                name: j.name.clone(),
                parent: j.parent,
                offset,
                channels,
                end_site,
            }
        })
        .collect();
    let mut frames = Vec::with_capacity(seq.poses.len());
    let mut globals = Vec::new();
    for pose in &seq.poses {
        map.globals_into(skeleton, pose, &mut globals);
        let mut row = Vec::new();
        for (i, j) in skeleton.joints().iter().enumerate() {
            let local = match j.parent {
                Some(p) => rotation_of(&globals[p]).transpose() * rotation_of(&globals[i]),
                None => rotation_of(&globals[i]),
            };
            if j.parent.is_none() {
                let p = globals[i].fixed_view::<3, 1>(0, 3).into_owned();
                row.extend_from_slice(&[p.x, p.y, p.z]);
            }
            let (z, x, y) = euler_zxy(&local);
            row.extend_from_slice(&[z.to_degrees(), x.to_degrees(), y.to_degrees()]);
        }
        frames.push(row);
    }
    Ok(Motion {
        joints,
        frame_time_s: 1.0 / seq.fps,
        frames,
    })
}

/// Angles (z, x, y) with `m = Rz(z) Rx(x) Ry(y)`.
fn euler_zxy(m: &Matrix3<f32>) -> (f32, f32, f32) {
    // Rz Rx Ry: m[(2,1)] = sin x; m[(0,1)] = -sin z cos x; m[(1,1)] = cos z cos x;
    // m[(2,0)] = -cos x sin y; m[(2,2)] = cos x cos y.
    let x = m[(2, 1)].clamp(-1.0, 1.0).asin();
    if x.cos() > 1e-6 {
        let z = (-m[(0, 1)]).atan2(m[(1, 1)]);
        let y = (-m[(2, 0)]).atan2(m[(2, 2)]);
        (z, x, y)
    } else {
        // Gimbal lock: fold everything into z.
        let z = m[(1, 0)].atan2(m[(0, 0)]);
        (z, x, 0.0)
    }
}

/// Procedural motions, each a smooth loop of the given length at 30 fps, standing at the origin
/// facing +Z (world frame: +Y up, floor y = 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Procedural {
    ArmRaise,
    Squat,
    TurnInPlace,
    JumpingJack,
    WalkInPlace,
}

impl Procedural {
    pub const ALL: [Procedural; 5] = [
        Procedural::ArmRaise,
        Procedural::Squat,
        Procedural::TurnInPlace,
        Procedural::JumpingJack,
        Procedural::WalkInPlace,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Procedural::ArmRaise => "arm-raise",
            Procedural::Squat => "squat",
            Procedural::TurnInPlace => "turn",
            Procedural::JumpingJack => "jumping-jack",
            Procedural::WalkInPlace => "walk",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// `frames` poses at 30 fps for a skeleton whose rest pelvis is at `pelvis_rest`.
    pub fn generate(self, skeleton: &Skeleton, frames: usize) -> Result<PoseSequence> {
        let map = PoseMap::new(skeleton)?;
        let pelvis = skeleton.rest_positions()[map.root()].coords;
        let fps = 30.0;
        let a = |name: &str| {
            ANGLE_NAMES
                .iter()
                .position(|n| *n == name)
                .expect("angle name")
        };
        let ankles = [
            map_joint(skeleton, "l_ankle")?,
            map_joint(skeleton, "r_ankle")?,
        ];
        let rest_ankle_y = skeleton.rest_positions()[ankles[0]].y;
        let mut globals = Vec::new();
        let poses = (0..frames)
            .map(|i| {
                let t = i as f32 / fps;
                let mut p = Pose::rest(pelvis, UnitQuaternion::identity());
                // A relaxed start: arms 60 degrees down from the T-pose.
                let relax = 1.0;
                p.angles[a("l_shoulder_pitch")] = relax;
                p.angles[a("r_shoulder_pitch")] = relax;
                let mut hop = 0.0;
                let cycle = |period: f32| (std::f32::consts::TAU * t / period).sin();
                let half = |period: f32| 0.5 - 0.5 * (std::f32::consts::TAU * t / period).cos();
                match self {
                    Procedural::ArmRaise => {
                        let s = half(3.0);
                        p.angles[a("l_shoulder_pitch")] = relax - 2.6 * s;
                        p.angles[a("r_shoulder_pitch")] = relax - 2.6 * s;
                        p.angles[a("l_elbow_yaw")] = -0.4 * s;
                        p.angles[a("r_elbow_yaw")] = 0.4 * s;
                    }
                    Procedural::Squat => {
                        let s = half(2.5);
                        let knee = 1.6 * s;
                        p.angles[a("l_knee_pitch")] = -knee;
                        p.angles[a("r_knee_pitch")] = -knee;
                        p.angles[a("l_hip_pitch")] = 0.9 * s;
                        p.angles[a("r_hip_pitch")] = 0.9 * s;
                        p.angles[a("l_ankle_pitch")] = 0.5 * s;
                        p.angles[a("r_ankle_pitch")] = 0.5 * s;
                        p.angles[a("spine_pitch")] = 0.35 * s;
                        p.angles[a("l_shoulder_yaw")] = -1.2 * s;
                        p.angles[a("r_shoulder_yaw")] = 1.2 * s;
                        p.root_mm.z -= 60.0 * s;
                    }
                    Procedural::TurnInPlace => {
                        let yaw = std::f32::consts::TAU * t / 6.0;
                        p.orientation = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
                        p.angles[a("l_hip_pitch")] = 0.15 * cycle(1.0).max(0.0);
                        p.angles[a("r_hip_pitch")] = 0.15 * (-cycle(1.0)).max(0.0);
                        p.angles[a("l_knee_pitch")] = -0.3 * cycle(1.0).max(0.0);
                        p.angles[a("r_knee_pitch")] = -0.3 * (-cycle(1.0)).max(0.0);
                    }
                    Procedural::JumpingJack => {
                        let s = half(1.2);
                        p.angles[a("l_shoulder_pitch")] = relax + 0.5 - 2.8 * s;
                        p.angles[a("r_shoulder_pitch")] = relax + 0.5 - 2.8 * s;
                        p.angles[a("l_hip_yaw")] = -0.35 * s;
                        p.angles[a("r_hip_yaw")] = 0.35 * s;
                        hop = 60.0 * (std::f32::consts::TAU * t / 0.6).sin().abs() * s;
                    }
                    Procedural::WalkInPlace => {
                        let c = cycle(1.1);
                        p.angles[a("l_hip_pitch")] = 0.6 * c.max(0.0);
                        p.angles[a("r_hip_pitch")] = 0.6 * (-c).max(0.0);
                        p.angles[a("l_knee_pitch")] = -c.max(0.0);
                        p.angles[a("r_knee_pitch")] = -(-c).max(0.0);
                        p.angles[a("l_shoulder_yaw")] = 0.35 * c;
                        p.angles[a("r_shoulder_yaw")] = 0.35 * c;
                        p.angles[a("l_elbow_yaw")] = -0.5;
                        p.angles[a("r_elbow_yaw")] = 0.5;
                        p.angles[a("spine_yaw")] = 0.1 * c;
                    }
                }
                p.clamp_to_limits();
                // Stand on the lower foot: its ankle at its rest height (plus any hop).
                map.globals_into(skeleton, &p, &mut globals);
                let low = ankles
                    .iter()
                    .map(|&j| globals[j][(1, 3)])
                    .fold(f32::INFINITY, f32::min);
                p.root_mm.y += rest_ankle_y - low + hop;
                p
            })
            .collect();
        Ok(PoseSequence { fps, poses })
    }
}

fn map_joint(skeleton: &Skeleton, name: &str) -> Result<usize> {
    skeleton
        .find(name)
        .ok_or_else(|| anyhow::anyhow!("the skeleton has no joint {name}"))
}

/// Limits in order, for documentation and tests.
pub fn limits() -> &'static [(f32, f32); ANGLE_COUNT] {
    &ANGLE_LIMITS
}
