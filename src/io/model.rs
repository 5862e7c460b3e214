//! Models by file extension: one entry point for every command that takes or writes a model.

use crate::body::Model;
use crate::error::InputResult;
use anyhow::Result;
use std::path::Path;

/// The model formats the tool reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelFormat {
    Ply,
    Obj,
    Glb,
    Tri,
}

impl ModelFormat {
    pub fn from_path(path: &Path) -> Result<Self> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        Ok(match ext.as_str() {
            "ply" => ModelFormat::Ply,
            "obj" => ModelFormat::Obj,
            "glb" => ModelFormat::Glb,
            "tri" => ModelFormat::Tri,
            _ => crate::bail_input!(
                "{}: unknown model format {ext:?} (expected .ply, .obj, .glb or .tri)",
                path.display()
            ),
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            ModelFormat::Ply => "PLY",
            ModelFormat::Obj => "OBJ",
            ModelFormat::Glb => "glTF binary",
            ModelFormat::Tri => "TRI v10",
        }
    }

    /// What of a model this format cannot hold, in words, for `convert` to report.
    pub fn drops(self, model: &Model) -> Vec<String> {
        let mut dropped = Vec::new();
        let mesh = &model.mesh;
        let rigged = model.rig.is_some();
        let limits = model
            .rig
            .as_ref()
            .is_some_and(|r| r.skeleton.joints().iter().any(|j| j.limits.is_some()));
        match self {
            ModelFormat::Ply => {
                if mesh.uvs.is_some() {
                    dropped.push("texture coordinates".into());
                }
                if rigged {
                    dropped.push("the skeleton and skin weights".into());
                }
            }
            ModelFormat::Obj => {
                if rigged {
                    dropped.push("the skeleton and skin weights".into());
                }
            }
            ModelFormat::Glb => {
                if limits {
                    dropped.push("joint rotation limits".into());
                }
            }
            ModelFormat::Tri => {}
        }
        dropped
    }
}

/// Reads a model file of any supported format, validated.
pub fn load(path: &Path) -> Result<Model> {
    load_unmarked(path).bad_input()
}

fn load_unmarked(path: &Path) -> Result<Model> {
    let model = match ModelFormat::from_path(path)? {
        ModelFormat::Ply => Model::unrigged(super::ply::read(path)?),
        ModelFormat::Obj => Model::unrigged(super::obj::read(path)?),
        ModelFormat::Glb => super::glb::read(path)?,
        ModelFormat::Tri => super::tri::read(path)?,
    };
    model
        .validate()
        .map_err(|e| e.context(format!("{}", path.display())))?;
    Ok(model)
}

/// Writes a model in the format its extension names; returns what the format could not hold.
pub fn save(path: &Path, model: &Model) -> Result<Vec<String>> {
    let format = ModelFormat::from_path(path)?;
    match format {
        ModelFormat::Ply => super::ply::write(
            path,
            &model.mesh,
            super::ply::PlyEncoding::BinaryLittleEndian,
        )?,
        ModelFormat::Obj => super::obj::write(path, &model.mesh)?,
        ModelFormat::Glb => super::glb::write(path, model)?,
        ModelFormat::Tri => super::tri::write(path, model)?,
    }
    Ok(format.drops(model))
}
