//! Shared geometry: cameras, rigid transforms and the depth image, in the frames of `docs/formats.md`.

pub mod camera;
pub mod depth;
pub mod noise;
pub mod plane;
pub mod registration;
pub mod transform;

pub use camera::{Calibration, Intrinsics};
pub use depth::DepthFrame;
pub use noise::SensorNoise;
