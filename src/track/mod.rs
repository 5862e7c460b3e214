//! `avatar track`: the method's hybrid tracker (chapter 5). Each frame becomes an
//! [`Observation`] (box B, classified depth tile, detected and lifted joints); particle swarm
//! optimisation ([`pso`]) minimises the hybrid [`objective`] over the 36-D pose; the
//! [`Tracker`] carries the solution from frame to frame and starts again from the detections
//! when the track is lost. [`run`] drives a whole recorded sequence.

pub mod gpu;
pub mod init;
pub mod journal;
pub mod live;
pub mod log;
pub mod objective;
pub mod observation;
pub mod options;
pub mod pso;
pub mod run;
pub mod tracker;

pub use gpu::{Device, GpuScorer};
pub use objective::{CpuScorer, DepthScorer, DepthSums, Score, Weights};
pub use observation::{DepthTarget, Observation, ObservationOptions, PixelClass};
pub use options::{InvalidOption, TrackOptions};
pub use pso::PsoOptions;
pub use tracker::{FrameEstimate, Tracker};
