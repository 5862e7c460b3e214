//! Tracked motion out to other tools: a `track` run's poses as a BVH animation in the
//! CMU/MotionBuilder naming, on the model's own skeleton.

pub mod bvh;
