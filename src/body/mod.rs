//! Bodies: the skeleton, its skin, and rigged models (mesh + skeleton + weights).

pub mod builtin;
pub mod human;
pub mod makehuman;
pub mod mocap;
pub mod model;
pub mod motion;
pub mod pose;
pub mod sdf;
pub mod skeleton;
pub mod skin;
pub mod skinning;

pub use model::{Model, Rig};
pub use skeleton::{Joint, JointLimits, Skeleton};
pub use skin::SkinWeights;
