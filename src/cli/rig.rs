//! `avatar rig person.ply -o person.glb`.

use crate::rig::{RigOptions, Template, joints_path};
use anyhow::{Context, Result};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
#[command(
    after_help = "The scan must stand in the avatar frame (mm, +Y up, facing +Z, +X the subject's left), in a\nT-pose, as `avatar scan` writes it. Writes the rigged scan (tracker skeleton, 4 skin weights a\nvertex, inverse bind matrices; .tri also carries the joint limits) and beside it\n<name>.joints.csv: the 13 evaluation joints in the rest pose (joint;x;y;z, mm).\n\nExample:\n  avatar scan scans/f2 -o f2.ply && avatar rig f2.ply -o f2.glb --keep-fit f2.fit.ply"
)]
pub struct Args {
    /// The scan (.ply, .obj, .glb or .tri; any rig it has is replaced).
    pub scan: PathBuf,
    /// Output model (.glb or .tri; .ply and .obj drop the rig).
    #[arg(short, long)]
    pub output: PathBuf,
    /// The template: builtin (from M1's measurements), builtin:F2 (another preset's),
    /// builtin:P, makehuman:SPEC (MakeHuman's body, its sliders fitted to the scan from SPEC's,
    /// e.g. makehuman:neutral; needs pipeline/fetch-makehuman), or a rigged model with the
    /// tracker's joints (file.glb, file.tri).
    #[arg(long, default_value = "builtin")]
    pub template: String,
    /// Also write the fitted template's surface (any mesh format), to see the fit.
    #[arg(long)]
    pub keep_fit: Option<PathBuf>,
}

pub fn run(args: &Args) -> Result<()> {
    crate::io::model::ModelFormat::from_path(&args.output)?;
    if let Some(k) = &args.keep_fit {
        crate::io::model::ModelFormat::from_path(k)?;
    }
    let template = Template::from_spec(&args.template)?;
    let scan = crate::io::model::load(&args.scan)?.mesh;
    let spinner = super::spinner(&format!("rigging {}", args.scan.display()));
    let rigged = crate::rig::rig_with_progress(&scan, &template, &RigOptions::default(), &|done| {
        spinner.set_message(format!("rigging {}: {done} done", args.scan.display()))
    })
    .with_context(|| format!("rigging {}", args.scan.display()))?;
    spinner.finish_and_clear();
    let dropped = crate::io::model::save(&args.output, &rigged.model)?;
    let joints_csv = joints_path(&args.output);
    crate::io::ground_truth::write_named_joints(&joints_csv, &rigged.eval_joints())?;
    if let Some(k) = &args.keep_fit {
        crate::io::model::save(k, &crate::body::Model::unrigged(rigged.fit.clone()))?;
    }
    let r = &rigged.report;
    for w in &r.warnings {
        eprintln!("warning: {w}");
    }
    for d in &dropped {
        eprintln!("warning: {} cannot hold {d}", args.output.display());
    }
    let m = &r.measurements;
    println!(
        "scan: height {:.0} mm, arm span {:.0} mm, girths (mm) chest {:.0}, waist {:.0}, hips \
         width {:.0}, thigh {:.0}, calf {:.0}, upper arm {:.0}, forearm {:.0}, neck {:.0}",
        m.height_mm,
        m.arm_span_mm,
        m.chest_girth_mm,
        m.waist_girth_mm,
        m.hip_width_mm,
        m.thigh_girth_mm,
        m.calf_girth_mm,
        m.upper_arm_girth_mm,
        m.forearm_girth_mm,
        m.neck_girth_mm
    );
    if let (Some(f), Some(sf)) = (&r.fitted, r.shape_fit_mm) {
        let parts: Vec<String> = f.iter().map(|(k, v)| format!("{k} {v:.3}")).collect();
        println!(
            "template {}: fitted ({sf:.2} mm mean, turned {:.1} deg): {}",
            r.template,
            r.yaw_deg,
            parts.join(", ")
        );
    }
    println!(
        "fit: scan to template {:.2} mm mean ({:.2} p95), template to scan {:.2} mm mean ({:.2} \
         p95)",
        r.scan_to_fit_mm.0, r.scan_to_fit_mm.1, r.fit_to_scan_mm.0, r.fit_to_scan_mm.1
    );
    if r.knee_prior > 0.0 {
        println!(
            "limb joints and neck: {:.0}% of the way from the template's proportions to the \
             scan's landmarks (knees and ankles at {} and {} of the height, wrist creases, \
             thighs' centres, arm, shin and neck sections; the template's surface does not \
             explain this body closely enough to trust its limb rules)",
            100.0 * r.knee_prior,
            crate::rig::transfer::KNEE_HEIGHT,
            crate::rig::transfer::ANKLE_HEIGHT_ACROSS
        );
    }
    let stages: Vec<String> = r
        .timings_s
        .iter()
        .filter(|(k, _)| k.as_str() != "total")
        .map(|(k, v)| format!("{k} {v:.1}"))
        .collect();
    println!(
        "wrote {} ({} vertices, 21 joints) and {} in {:.1} s ({})",
        args.output.display(),
        rigged.model.mesh.vertex_count(),
        joints_csv.display(),
        r.timings_s.get("total").copied().unwrap_or(0.0),
        stages.join(", ")
    );
    if let Some(k) = &args.keep_fit {
        println!("wrote the fitted template to {}", k.display());
    }
    Ok(())
}
