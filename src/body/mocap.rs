//! A motion-capture clip as a joint hierarchy with channels and one row of values per frame
//! (the BVH model, which `io::bvh` reads and writes): the body layer retargets from it and
//! exports to it, so it lives here, under both.
//!
//! Units are whatever the source uses (CMU conversions come in inches or centimetres); callers
//! scale with [`Motion::scaled`], possibly after inferring the unit from [`Motion::rest_height`].
//! Rotation channels are in degrees, as in every BVH file.

use nalgebra::{Matrix4, Point3, Rotation3, Translation3, Unit, Vector3};

/// One animated degree of freedom of a joint, named as in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    /// All channels, in the order of the enum.
    pub const ALL: [Channel; 6] = [
        Channel::Xposition,
        Channel::Yposition,
        Channel::Zposition,
        Channel::Xrotation,
        Channel::Yrotation,
        Channel::Zrotation,
    ];

    /// The name as written in `CHANNELS` lines.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }

    /// Parses a channel name; exporters disagree on capitalisation, so case is ignored.
    pub fn from_name(name: &str) -> Option<Channel> {
        Channel::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(name))
    }

    /// True for the translation channels (scaled by [`Motion::scaled`]).
    pub fn is_position(self) -> bool {
        matches!(
            self,
            Channel::Xposition | Channel::Yposition | Channel::Zposition
        )
    }

    /// 0, 1 or 2 for X, Y or Z.
    pub fn axis_index(self) -> usize {
        match self {
            Channel::Xposition | Channel::Xrotation => 0,
            Channel::Yposition | Channel::Yrotation => 1,
            Channel::Zposition | Channel::Zrotation => 2,
        }
    }
}

/// A joint of the hierarchy. Joints are stored parents first, in file order, which is also the
/// order of their channels in a frame row.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    pub name: String,
    pub parent: Option<usize>,
    /// Position of the joint in its parent's frame at rest, file units.
    pub offset: Vector3<f32>,
    pub channels: Vec<Channel>,
    /// The `End Site` offset, kept on its joint because it has no channels of its own; it gives
    /// the length of the last bone (the top of the head, the tip of a toe).
    pub end_site: Option<Vector3<f32>>,
}

/// A parsed BVH file.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    pub joints: Vec<BvhJoint>,
    pub frame_time_s: f32,
    /// One row per frame, one value per channel in file order (degrees for rotations).
    pub frames: Vec<Vec<f32>>,
}

impl Motion {
    /// Values per frame row.
    pub fn channel_count(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    pub fn fps(&self) -> f32 {
        1.0 / self.frame_time_s
    }

    /// The index of the joint called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The same motion in other length units: offsets, end sites and position channels are
    /// multiplied by `factor`; rotations are unchanged.
    pub fn scaled(&self, factor: f32) -> Motion {
        let mut out = self.clone();
        for j in &mut out.joints {
            j.offset *= factor;
            if let Some(e) = &mut j.end_site {
                *e *= factor;
            }
        }
        let position_slots: Vec<bool> = self
            .joints
            .iter()
            .flat_map(|j| j.channels.iter().map(|c| c.is_position()))
            .collect();
        for row in &mut out.frames {
            for (value, &is_position) in row.iter_mut().zip(&position_slots) {
                if is_position {
                    *value *= factor;
                }
            }
        }
        out
    }

    /// Vertical (Y) extent of the rest skeleton, end sites included: a person is about 1.7 m
    /// tall, which tells inches from centimetres from millimetres.
    pub fn rest_height(&self) -> f32 {
        let rest = self.rest_positions();
        let mut lo = f32::INFINITY;
        let mut hi = f32::NEG_INFINITY;
        for (i, p) in rest.iter().enumerate() {
            lo = lo.min(p.y);
            hi = hi.max(p.y);
            if let Some(e) = self.joints.get(i).and_then(|j| j.end_site) {
                let tip = p + e;
                lo = lo.min(tip.y);
                hi = hi.max(tip.y);
            }
        }
        if hi >= lo { hi - lo } else { 0.0 }
    }

    /// Joint positions with every channel at zero (offsets only).
    fn rest_positions(&self) -> Vec<Point3<f32>> {
        let mut out: Vec<Point3<f32>> = Vec::with_capacity(self.joints.len());
        for (i, j) in self.joints.iter().enumerate() {
            let base = j
                .parent
                .filter(|&p| p < i)
                .and_then(|p| out.get(p).copied())
                .unwrap_or_else(Point3::origin);
            out.push(base + j.offset);
        }
        out
    }

    /// Each joint's transform in its parent's frame at `frame`: translation by offset plus the
    /// position channels, then the rotation channels composed in file order (for
    /// "Zrotation Xrotation Yrotation" that is Rz * Rx * Ry acting on column vectors).
    ///
    /// A frame past the end (or a row too short) reads missing values as zero, so `frame` 0 of
    /// a motion without frames is the rest pose.
    pub fn local_transforms(&self, frame: usize) -> Vec<Matrix4<f32>> {
        let row: &[f32] = self.frames.get(frame).map(Vec::as_slice).unwrap_or(&[]);
        let mut cursor = 0usize;
        let mut out = Vec::with_capacity(self.joints.len());
        for j in &self.joints {
            let mut translation = j.offset;
            let mut rotation = Matrix4::identity();
            for &c in &j.channels {
                let value = row.get(cursor).copied().unwrap_or(0.0);
                cursor += 1;
                if c.is_position() {
                    translation[c.axis_index()] += value;
                } else {
                    let axis = match c.axis_index() {
                        0 => Vector3::x_axis(),
                        1 => Vector3::y_axis(),
                        _ => Vector3::z_axis(),
                    };
                    rotation *= axis_rotation(axis, value.to_radians());
                }
            }
            out.push(Translation3::from(translation).to_homogeneous() * rotation);
        }
        out
    }

    /// Each joint's transform in the motion's world frame at `frame` (see
    /// [`Motion::local_transforms`]). A joint whose parent does not come before it is treated as
    /// a root.
    pub fn global_transforms(&self, frame: usize) -> Vec<Matrix4<f32>> {
        let local = self.local_transforms(frame);
        let mut out: Vec<Matrix4<f32>> = Vec::with_capacity(local.len());
        for (i, (j, l)) in self.joints.iter().zip(&local).enumerate() {
            let global = match j.parent.filter(|&p| p < i).and_then(|p| out.get(p)) {
                Some(parent) => parent * l,
                None => *l,
            };
            out.push(global);
        }
        out
    }

    /// Each joint's position in the motion's world frame at `frame`.
    pub fn global_positions(&self, frame: usize) -> Vec<Point3<f32>> {
        self.global_transforms(frame)
            .iter()
            .map(|m| Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]))
            .collect()
    }
}

fn axis_rotation(axis: Unit<Vector3<f32>>, radians: f32) -> Matrix4<f32> {
    Rotation3::from_axis_angle(&axis, radians).to_homogeneous()
}
