//! `avatar`: personalized, rigged body models from one RGBD camera, and 3D pose tracking with
//! them. See `docs/architecture.md` for the pipeline and the module map.

pub mod body;
pub mod cli;
pub mod decimate;
pub mod demo;
pub mod detect;
pub mod error;
pub mod eval;
pub mod export;
pub mod geom;
pub mod io;
pub mod live;
pub mod mesh;
pub mod models;
pub mod render;
pub mod rig;
pub mod scan;
pub mod synth;
pub mod track;
