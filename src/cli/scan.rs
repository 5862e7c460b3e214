//! `avatar scan SCAN -o person.ply`.

use crate::io::sequence::ScanFolder;
use crate::scan::{self, ScanOptions};
use anyhow::{Context, Result};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Writes the surface (binary PLY, avatar frame, mm: +Y up, facing +Z, origin on the floor\nbelow the pelvis) and beside it <name>.scan.json: the avatar->view0-camera transform, each\nview's turn and step and ICP residual, the pairwise registrations, the voxel size and the\ntimings. A view that does not register fails the scan unless --allow-missing-views.\n\nExample:\n  avatar synth scan --person F2 -o scans/f2 && avatar scan scans/f2 -o f2.ply"
)]
pub struct Args {
    /// The scan folder (view0/ .. view3/, depth.calib, color.calib).
    pub scan: PathBuf,
    /// Output surface (.ply; .obj, .glb, .tri work too).
    #[arg(short, long)]
    pub output: PathBuf,
    /// TSDF voxel size (mm).
    #[arg(long, default_value_t = 5.0)]
    pub voxel: f32,
    /// TSDF truncation distance (mm).
    #[arg(long, default_value_t = 20.0)]
    pub truncation: f32,
    /// Nominal turn between views (degrees): turns up to 45 degrees either side of it, in either
    /// direction, and steps up to 30 cm off the spot are found.
    #[arg(long, default_value_t = 90.0)]
    pub turn: f32,
    /// Close the surface from the views that register when one does not (default: fail,
    /// naming the view).
    #[arg(long)]
    pub allow_missing_views: bool,
    /// Pose each view's arms against the views before it and fuse them through that pose, for a
    /// subject whose arms drifted between views (shoulders and elbows up to 12 degrees; about
    /// 1 s more); the views are then registered on the trunk alone. Off by default: on arms
    /// that held still it can find small spurious poses.
    #[arg(long)]
    pub pose_arms: bool,
    /// Simplify the surface to at most this many triangles (quadric edge collapse); 0, the
    /// default, keeps the full 5 mm extraction (about 700k triangles for an adult; `avatar
    /// decimate` makes the compact tracking model from it).
    #[arg(long, default_value_t = 0)]
    pub faces: usize,
}

/// Quadric edge collapse of the unrigged surface, for `--faces`.
fn decimate_to(mesh: crate::mesh::Mesh, triangles: usize) -> Result<crate::mesh::Mesh> {
    let options = crate::decimate::Options {
        target: crate::decimate::Target::Triangles(triangles),
        ..Default::default()
    };
    Ok(
        crate::decimate::simplify(&crate::body::Model::unrigged(mesh), &options)?
            .0
            .mesh,
    )
}

pub fn run(args: &Args) -> Result<()> {
    crate::io::model::ModelFormat::from_path(&args.output)?;
    let folder = ScanFolder::open(&args.scan)?;
    let options = ScanOptions {
        voxel_mm: args.voxel,
        truncation_mm: args.truncation,
        turn_deg: args.turn,
        simplify: (args.faces > 0).then_some(scan::Simplify {
            max_triangles: args.faces,
            simplify: decimate_to,
        }),
        allow_missing_views: args.allow_missing_views,
        pose_arms: args.pose_arms,
        ..ScanOptions::default()
    };
    if !(options.voxel_mm.is_finite() && (1.0..=50.0).contains(&options.voxel_mm)) {
        crate::bail_input!("--voxel {} mm is outside 1..50 mm", options.voxel_mm);
    }
    if !(options.truncation_mm.is_finite() && options.truncation_mm >= 2.0 * options.voxel_mm) {
        crate::bail_input!("--truncation must be at least two voxels");
    }
    let spinner = super::spinner("scanning");
    let (mesh, report) = scan::reconstruct(&folder, &options, &|stage| {
        spinner.set_message(stage.to_string())
    })
    .with_context(|| format!("scanning {}", args.scan.display()))?;
    spinner.finish_and_clear();
    let model = crate::body::Model::unrigged(mesh);
    crate::io::model::save(&args.output, &model)?;
    let json_path = args.output.with_extension("scan.json");
    let json = serde_json::to_string_pretty(&report)?;
    crate::io::atomic::write_bytes(&json_path, json.as_bytes())?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    for v in &report.views {
        if v.fused {
            println!(
                "view{}: {} frames, turned {:.1} deg ({:+.1} from the view before), stood {:.0} mm \
                 from view 0's spot, ICP RMS {:.2} mm, fused",
                v.view,
                v.frames,
                v.turn_deg,
                v.turn_from_previous_deg,
                v.step_mm[0].hypot(v.step_mm[1]),
                v.icp_rms_mm,
            );
        } else {
            println!(
                "view{}: {} frames, NOT fused: {}",
                v.view, v.frames, v.problem
            );
        }
    }
    let t = topology_words(&model.mesh);
    println!(
        "wrote {} ({} vertices, {} triangles, {t}, height {:.0} mm) and {} in {:.1} s",
        args.output.display(),
        report.vertices,
        report.triangles,
        report.height_mm,
        json_path.display(),
        report.timings_s.get("total").copied().unwrap_or(0.0)
    );
    Ok(())
}

fn topology_words(m: &crate::mesh::Mesh) -> &'static str {
    if m.topology().is_watertight_manifold() {
        "watertight"
    } else {
        "NOT watertight"
    }
}
