//! `avatar convert IN OUT`.

use crate::io::model;
use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  avatar convert person.ply person.tri\n  avatar convert person.tri person.glb"
)]
pub struct Args {
    /// Model to read (.ply, .obj, .glb, .tri), a built-in body (builtin:M1, builtin:F1,
    /// builtin:M2, builtin:F2, builtin:P, builtin:P:F2) or a MakeHuman body
    /// (makehuman:female,weight=0.7; needs pipeline/fetch-makehuman).
    pub input: String,
    /// Model to write; the extension picks the format.
    pub output: PathBuf,
}

pub fn run(args: &Args) -> Result<()> {
    // Refuse an unknown output format before any work.
    model::ModelFormat::from_path(&args.output)?;
    let m = crate::models::load_spec(&args.input)?;
    let dropped = model::save(&args.output, &m)?;
    println!(
        "wrote {} ({} vertices, {} triangles{})",
        args.output.display(),
        m.mesh.vertex_count(),
        m.mesh.triangle_count(),
        m.rig
            .as_ref()
            .map(|r| format!(", {} joints", r.skeleton.len()))
            .unwrap_or_default()
    );
    if !dropped.is_empty() {
        println!(
            "dropped (the {} format cannot hold them): {}",
            model::ModelFormat::from_path(&args.output)?.name(),
            dropped.join(", ")
        );
    }
    Ok(())
}
