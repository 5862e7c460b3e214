//! Models as a command line names them: the built-in bodies at their working size, MakeHuman
//! bodies, model files. The built-in bodies are combined here from two stages: the body field's
//! surface (`body::builtin`) and quadric edge collapse (`decimate`), so the body model does not
//! reach up into a pipeline stage.

use crate::body::Model;
use crate::body::builtin::{BodyField, Preset, Style};
use anyhow::Result;
use std::path::Path;

/// Mesh resolution knobs of a built-in body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BuildOptions {
    /// Grid step of the iso-surface extraction, mm.
    pub grid_mm: f32,
    /// Triangles of the final mesh (quadric edge collapse from the fine extraction); `None`
    /// keeps the extraction as it is.
    pub triangles: Option<usize>,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions {
            grid_mm: 8.0,
            triangles: Some(DEFAULT_TRIANGLES),
        }
    }
}

/// Triangles of a built-in body unless asked otherwise: enough for hands, feet and face to read
/// at 640x480 from 3 m, few enough to render thousands of times a frame.
pub const DEFAULT_TRIANGLES: usize = 16_000;

/// A body field meshed into a rigged model at `options`' resolution.
pub trait BuildBody {
    fn build(&self, options: &BuildOptions) -> Result<Model>;
}

impl BuildBody for BodyField {
    fn build(&self, options: &BuildOptions) -> Result<Model> {
        let mut mesh = self.surface(options.grid_mm)?;
        if let Some(n) = options.triangles.filter(|&n| n < mesh.triangle_count()) {
            // Strict order: the bodies stay the same when the decimator gets faster.
            let opts = crate::decimate::Options {
                target: crate::decimate::Target::Triangles(n),
                strict_order: true,
                ..Default::default()
            };
            mesh = crate::decimate::simplify(&Model::unrigged(mesh), &opts)?
                .0
                .mesh;
            mesh.normals = None;
        }
        Ok(self.rig_mesh(mesh))
    }
}

/// A built-in body by name: `M1`, `F1`, `M2`, `F2`, or `P` (the primitives model, sized like M1)
/// and `P:<preset>` (the primitives model sized like that preset).
pub fn by_name(name: &str) -> Result<Model> {
    let (style, preset) = match name.split_once(':') {
        Some((p, who)) if p.eq_ignore_ascii_case("P") => (Style::Primitives, who),
        None if name.eq_ignore_ascii_case("P") => (Style::Primitives, "M1"),
        _ => (Style::Smooth, name),
    };
    let Some(preset) = Preset::parse(preset) else {
        crate::bail_input!(
            "no built-in body {name:?}: expected M1, F1, M2, F2, P or P:<M1|F1|M2|F2>"
        );
    };
    BodyField::new(&preset.shape(), style)?.build(&BuildOptions::default())
}

/// A model by what a command line names: a file (`.ply`, `.obj`, `.glb`, `.tri`), a built-in
/// body (`builtin:M1`, `builtin:F1`, `builtin:M2`, `builtin:F2`, `builtin:P`, `builtin:P:F2`) or
/// a MakeHuman body once `pipeline/fetch-makehuman` has installed its assets
/// (`makehuman:female,weight=0.7`).
pub fn load_spec(spec: &str) -> Result<Model> {
    if let Some(name) = spec.strip_prefix("builtin:") {
        return by_name(name);
    }
    if let Some(sliders) = spec.strip_prefix("makehuman:") {
        return crate::body::makehuman::by_spec(sliders);
    }
    crate::io::model::load(Path::new(spec))
}
