//! Tracked motion out to other tools: a `track` run's poses on the model's own skeleton, as a
//! BVH animation in the CMU/MotionBuilder naming, as the skinned avatar's glTF animation, or as
//! per-frame joint angles, the person's or (through a joint map) a robot's.

pub mod angles;
pub mod bvh;
pub mod gltf;
pub mod robot;
