//! Integration tests of the file formats (`src/io/`): round trips and hostile input.

#[path = "../common/mod.rs"]
mod common;

mod binary_models;
mod fuzz_regressions;
mod glb_obj;
mod sequence;
mod text_formats;
