//! Bodies: the skeleton, its skin, and rigged models (mesh + skeleton + weights).

pub mod human;
pub mod model;
pub mod pose;
pub mod skeleton;
pub mod skinning;
pub mod skin;

pub use model::{Model, Rig};
pub use skeleton::{Joint, JointLimits, Skeleton};
pub use skin::SkinWeights;
