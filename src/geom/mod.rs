//! Shared geometry: cameras and rigid transforms, in the frames of `docs/formats.md`.

pub mod camera;
pub mod noise;
pub mod registration;
pub mod transform;

pub use camera::{Calibration, Intrinsics};
pub use noise::SensorNoise;
