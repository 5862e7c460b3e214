//! glTF 2.0 binary (`.glb`): one mesh, optionally skinned with one skin whose joints are nodes.
//!
//! Millimetres in memory, metres in the file (glTF's unit): positions, joint translations and
//! inverse bind translations are divided by 1000 on writing and multiplied on reading.
//! Texture coordinates are kept in memory with the OBJ convention (origin at the bottom-left,
//! v up); glTF puts the origin at the top-left, so v is flipped (`1 - v`) both ways.
//!
//! The writer is hand-made so that its output passes the Khronos glTF validator without errors
//! or warnings; the reader goes through the `gltf` crate, after checking the GLB container and
//! every accessor it reads against the bytes that are really there (the crate's readers panic on
//! out-of-range or mistyped accessors).

use crate::body::{Joint, Model, Rig, Skeleton, SkinWeights};
use crate::geom::transform::is_rigid;
use crate::mesh::Mesh;
use anyhow::{Context, Result, anyhow, bail};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;
use gltf::{Semantic, buffer::Source, scene::Transform};
use nalgebra::{Matrix3, Matrix4, Point3, Quaternion, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::path::Path;

mod read;
mod write;
pub use read::*;
pub use write::*;

const MAGIC: &[u8; 4] = b"glTF";
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const HEADER_BYTES: usize = 12;
const CHUNK_HEADER_BYTES: usize = 8;

/// Millimetres per metre.
const MM_PER_M: f64 = 1000.0;

const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const TRIANGLES: u32 = 4;

#[cfg(test)]
mod tests;
