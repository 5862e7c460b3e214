//! `avatar decimate IN -o OUT [--faces N | --ratio R] [--max-error MM]`: quadric edge collapse
//! of any model the tool reads, rig and attributes carried.

use crate::decimate::{self, DEFAULT_FACES, Options, Report, Target};
use crate::io::model;
use crate::mesh::Mesh;
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, clap::Args)]
#[command(after_help = "\
The output keeps the input's rig (skin weights merged, at most 4 influences, renormalised),
colours, normals and texture coordinates where its format can hold them. A watertight manifold
input stays watertight and manifold; open boundaries stay in place.

Without --faces or --ratio the target is 1200 triangles, the method's trade between tracking
speed and accuracy (about 1% of a 119k-triangle scan).

Examples:
  avatar decimate scan.ply -o person.tri
  avatar decimate builtin:M1 -o m1-2k.tri --faces 2000
  avatar decimate person.glb -o person-small.glb --ratio 0.1
  avatar decimate scan.ply -o person.tri --faces 500 --max-error 2")]
pub struct Args {
    /// Model to read (.glb, .tri, .ply, .obj), a built-in body (builtin:M1, builtin:F1,
    /// builtin:M2, builtin:F2, builtin:P, builtin:P:F2) or a MakeHuman body
    /// (makehuman:female,weight=0.7; needs pipeline/fetch-makehuman).
    pub input: String,
    /// Model to write; the extension picks the format (.tri, .glb, .ply, .obj). A path without
    /// an extension gets .tri.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Triangles to keep [default: 1200]. An interior collapse removes two, so the result may be
    /// one below.
    #[arg(long, conflicts_with = "ratio")]
    pub faces: Option<usize>,
    /// Fraction of the input's triangles to keep, 0..1.
    #[arg(long)]
    pub ratio: Option<f32>,
    /// Stop before the first collapse whose error exceeds this many mm (roughly an RMS distance
    /// to the input surface), even above the target.
    #[arg(long, value_name = "MM")]
    pub max_error: Option<f32>,
    /// Rigged input: sample poses whose error the collapses also weigh, so that the model
    /// keeps its shape where it bends (0: the rest pose only).
    #[arg(long, default_value_t = Options::default().pose_samples, value_name = "N")]
    pub poses: usize,
    /// Weight of the sample poses' error, all together, against the rest pose's: the final
    /// phase's merges pay it in full (each merged vertex posed with its blended weights), the
    /// first phase's per-vertex quadrics a quarter of it.
    #[arg(long, default_value_t = Options::default().pose_weight, value_name = "W")]
    pub pose_weight: f32,
    /// Collapse strictly cheapest first throughout (large inputs otherwise go most of the way
    /// in faster passes): 10-15% slower, the order the built-in bodies are built with.
    #[arg(long)]
    pub strict_order: bool,
}

impl Args {
    fn options(&self) -> Result<Options> {
        let target = match (self.faces, self.ratio) {
            (Some(n), _) => Target::Triangles(n),
            (None, Some(r)) => {
                if !(r.is_finite() && r > 0.0 && r <= 1.0) {
                    crate::bail_input!(
                        "--ratio {r} is not a fraction in 0..1 (above 0, at most 1)"
                    );
                }
                Target::Ratio(r)
            }
            (None, None) => Target::Triangles(DEFAULT_FACES),
        };
        if let Some(e) = self.max_error
            && !(e.is_finite() && e >= 0.0)
        {
            crate::bail_input!("--max-error {e} is not a non-negative number of mm");
        }
        let w = self.pose_weight;
        if !(w.is_finite() && w >= 0.0) {
            crate::bail_input!("--pose-weight {w} is not a non-negative number");
        }
        Ok(Options {
            target,
            max_error_mm: self.max_error,
            pose_samples: self.poses,
            pose_weight: self.pose_weight,
            strict_order: self.strict_order,
            ..Options::default()
        })
    }

    /// The output path, `.tri` added when it has no extension.
    fn output_path(&self) -> PathBuf {
        if self.output.extension().is_none() {
            self.output.with_extension("tri")
        } else {
            self.output.clone()
        }
    }
}

pub fn run(args: &Args) -> Result<()> {
    let start = Instant::now();
    let options = args.options()?;
    let output = args.output_path();
    // Refuse an unknown output format before any work.
    let format = model::ModelFormat::from_path(&output)?;
    let input = crate::models::load_spec(&args.input)?;
    let t0 = Instant::now();
    let spinner = super::spinner(&format!(
        "simplifying {} triangles of {}",
        input.mesh.triangle_count(),
        args.input
    ));
    let simplified = decimate::simplify(&input, &options).with_context(|| args.input.clone());
    spinner.finish_and_clear();
    let (out, report) = simplified?;
    let simplify_s = t0.elapsed().as_secs_f64();
    println!(
        "read {}: {} vertices, {} triangles ({})",
        args.input,
        input.mesh.vertex_count(),
        input.mesh.triangle_count(),
        input_surface(&report)
    );
    let dropped = model::save(&output, &out)?;
    print_report(&report, simplify_s);
    println!(
        "wrote {}: {}{}",
        output.display(),
        describe(&out.mesh),
        out.rig
            .as_ref()
            .map(|r| format!(", {} joints", r.skeleton.len()))
            .unwrap_or_default()
    );
    if !dropped.is_empty() {
        println!(
            "dropped (the {} format cannot hold them): {}",
            format.name(),
            dropped.join(", ")
        );
    }
    println!(
        "time: {:.3} s simplifying, {:.3} s in all",
        simplify_s,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn print_report(r: &Report, seconds: f64) {
    println!(
        "decimated {} -> {} triangles in {:.3} s: {} collapses, max error {:.3} mm",
        r.input_triangles, r.output_triangles, seconds, r.collapses, r.max_error_mm
    );
    if r.rejected_flips + r.rejected_topology > 0 {
        println!(
            "  skipped collapses: {} that would fold or sliver a face, {} that would break the \
             topology",
            r.rejected_flips, r.rejected_topology
        );
    }
    for note in &r.notes {
        println!("note: {note}");
    }
}

/// The input's edges as the simplifier counted them.
fn input_surface(r: &Report) -> String {
    match (r.input_boundary_edges, r.input_non_manifold_edges) {
        (0, 0) => "closed, manifold".into(),
        (b, 0) => format!("{b} boundary edges"),
        (0, n) => format!("{n} non-manifold edges"),
        (b, n) => format!("{b} boundary edges, {n} non-manifold edges"),
    }
}

/// Counts and the surface's topology in one line.
fn describe(mesh: &Mesh) -> String {
    let t = mesh.topology();
    let surface = if t.is_watertight_manifold() {
        "watertight manifold".to_string()
    } else {
        let mut parts = Vec::new();
        if t.boundary_edges > 0 {
            parts.push(format!("{} boundary edges", t.boundary_edges));
        }
        if t.non_manifold_edges > 0 {
            parts.push(format!("{} non-manifold edges", t.non_manifold_edges));
        }
        if t.misoriented_edges > 0 {
            parts.push(format!("{} misoriented edges", t.misoriented_edges));
        }
        parts.join(", ")
    };
    format!(
        "{} vertices, {} triangles ({surface})",
        mesh.vertex_count(),
        mesh.triangle_count()
    )
}
