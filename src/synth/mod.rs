//! Synthetic data with exact ground truth: scans of the built-in bodies and RGBD sequences of them
//! moving, through a Kinect-like sensor and a simulated 2D detector.

pub mod detector;
pub mod noise;
