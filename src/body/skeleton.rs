//! Joint hierarchies with rest transforms, in millimetres.

use anyhow::{Result, bail};
use nalgebra::{Matrix4, Point3};

/// Rotation limits about a joint's local X, Y, Z axes (radians, min..max).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Index of the parent joint; always smaller than this joint's own index.
    pub parent: Option<usize>,
    /// Rest transform relative to the parent (to the model frame for a root), mm.
    pub rest_local: Matrix4<f32>,
    pub limits: Option<JointLimits>,
}

/// Joints in topological order (every parent before its children), so that one forward pass
/// computes all global transforms.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Skeleton {
    joints: Vec<Joint>,
}

impl Skeleton {
    /// Checks the order invariant and that names are unique.
    pub fn new(joints: Vec<Joint>) -> Result<Self> {
        for (i, j) in joints.iter().enumerate() {
            if let Some(p) = j.parent.filter(|&p| p >= i) {
                bail!(
                    "joint {i} ({}) has parent {p}: parents must come before their children",
                    j.name
                );
            }
            if !j.rest_local.iter().all(|v| v.is_finite()) {
                bail!("joint {i} ({}) has a non-finite rest transform", j.name);
            }
            if joints[..i].iter().any(|o| o.name == j.name) {
                bail!("joint name {:?} appears twice", j.name);
            }
        }
        Ok(Skeleton { joints })
    }

    /// Builds a skeleton from joints in any order with arbitrary parent ids (as in `.tri` files),
    /// reordering them parents-first. Returns the skeleton and, for every input joint, its new
    /// index. Refuses parent ids out of range and cycles.
    pub fn from_unordered(joints: Vec<Joint>) -> Result<(Self, Vec<usize>)> {
        let n = joints.len();
        for (i, j) in joints.iter().enumerate() {
            if let Some(p) = j.parent.filter(|&p| p >= n) {
                bail!(
                    "joint {i} ({}) has parent id {p}, but there are {n} joints",
                    j.name
                );
            }
        }
        // Depth-first from the roots; anything unvisited afterwards lies on a cycle.
        let mut children = vec![Vec::new(); n];
        let mut roots = Vec::new();
        for (i, j) in joints.iter().enumerate() {
            match j.parent {
                Some(p) => children[p].push(i),
                None => roots.push(i),
            }
        }
        let mut order = Vec::with_capacity(n);
        let mut stack: Vec<usize> = roots.into_iter().rev().collect();
        while let Some(i) = stack.pop() {
            order.push(i);
            stack.extend(children[i].iter().rev());
        }
        if order.len() != n {
            let on_cycle = (0..n).find(|i| !order.contains(i)).unwrap_or(0);
            bail!(
                "the joint hierarchy has a cycle through joint {on_cycle} ({})",
                joints[on_cycle].name
            );
        }
        let mut new_index = vec![0; n];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new;
        }
        let mut slots: Vec<Option<Joint>> = joints.into_iter().map(Some).collect();
        let reordered = order
            .iter()
            .map(|&old| {
                let mut j = slots[old].take().expect("each joint visited once");
                j.parent = j.parent.map(|p| new_index[p]);
                j
            })
            .collect();
        Ok((Skeleton::new(reordered)?, new_index))
    }

    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    pub fn len(&self) -> usize {
        self.joints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    pub fn find(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Children of each joint.
    pub fn children(&self) -> Vec<Vec<usize>> {
        let mut c = vec![Vec::new(); self.joints.len()];
        for (i, j) in self.joints.iter().enumerate() {
            if let Some(p) = j.parent {
                c[p].push(i);
            }
        }
        c
    }

    /// Global (model-frame) rest transforms of every joint.
    pub fn rest_globals(&self) -> Vec<Matrix4<f32>> {
        let mut g: Vec<Matrix4<f32>> = Vec::with_capacity(self.joints.len());
        for j in &self.joints {
            let m = match j.parent {
                Some(p) => g[p] * j.rest_local,
                None => j.rest_local,
            };
            g.push(m);
        }
        g
    }

    /// Rest-pose joint centres in the model frame, mm.
    pub fn rest_positions(&self) -> Vec<Point3<f32>> {
        self.rest_globals()
            .iter()
            .map(|m| Point3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]))
            .collect()
    }
}

/// A pure translation, mm.
pub fn translation(x: f32, y: f32, z: f32) -> Matrix4<f32> {
    Matrix4::new_translation(&nalgebra::Vector3::new(x, y, z))
}

/// The skeleton's joint names and their CMU/MotionBuilder names: BVH files, joint maps and robot
/// retargeting all speak the CMU names, so the table lives with the skeleton they all share.
pub const CMU_NAMES: [(&str, &str); 21] = [
    ("pelvis", "Hips"),
    ("spine", "Spine"),
    ("chest", "Spine1"),
    ("neck", "Neck"),
    ("head", "Head"),
    ("l_collar", "LeftShoulder"),
    ("l_shoulder", "LeftArm"),
    ("l_elbow", "LeftForeArm"),
    ("l_wrist", "LeftHand"),
    ("r_collar", "RightShoulder"),
    ("r_shoulder", "RightArm"),
    ("r_elbow", "RightForeArm"),
    ("r_wrist", "RightHand"),
    ("l_hip", "LeftUpLeg"),
    ("l_knee", "LeftLeg"),
    ("l_ankle", "LeftFoot"),
    ("l_toe", "LeftToeBase"),
    ("r_hip", "RightUpLeg"),
    ("r_knee", "RightLeg"),
    ("r_ankle", "RightFoot"),
    ("r_toe", "RightToeBase"),
];

/// The CMU name of a tracker joint (the name itself when it is not one of the 21).
pub fn cmu_name(tracker: &str) -> &str {
    CMU_NAMES
        .iter()
        .find(|(t, _)| *t == tracker)
        .map_or(tracker, |(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joint(name: &str, parent: Option<usize>, y: f32) -> Joint {
        Joint {
            name: name.into(),
            parent,
            rest_local: translation(0.0, y, 0.0),
            limits: None,
        }
    }

    #[test]
    fn rest_positions_chain_translations() {
        let s = Skeleton::new(vec![
            joint("root", None, 900.0),
            joint("spine", Some(0), 100.0),
            joint("neck", Some(1), 400.0),
        ])
        .unwrap();
        let p = s.rest_positions();
        assert_eq!(p[2], Point3::new(0.0, 1400.0, 0.0));
    }

    #[test]
    fn from_unordered_reorders_and_rejects_cycles() {
        let (s, idx) = Skeleton::from_unordered(vec![
            joint("neck", Some(2), 400.0),
            joint("root", None, 900.0),
            joint("spine", Some(1), 100.0),
        ])
        .unwrap();
        assert_eq!(s.joints()[0].name, "root");
        assert_eq!(idx, vec![2, 0, 1]);
        let e = Skeleton::from_unordered(vec![joint("a", Some(1), 0.0), joint("b", Some(0), 0.0)])
            .unwrap_err();
        assert!(e.to_string().contains("cycle"), "{e}");
        let e = Skeleton::from_unordered(vec![joint("a", Some(7), 0.0)]).unwrap_err();
        assert!(e.to_string().contains("parent id 7"), "{e}");
    }
}
