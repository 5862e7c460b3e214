//! `avatar info PATH`: what a file or folder is and what it holds.

use crate::body::Model;
use crate::error::InputResult;
use crate::io;
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  avatar info person.tri\n  avatar info recordings/seq01\n  avatar info motions/walk.bvh"
)]
pub struct Args {
    /// A model (.ply .obj .glb .tri, or builtin:M1 .. builtin:F2, builtin:P), a motion (.bvh), a
    /// calibration (.calib), detections (.json), a CSV of joints or poses, a depth or colour
    /// image, an RGBD sequence or a scan folder.
    pub path: PathBuf,
}

pub fn run(args: &Args) -> Result<()> {
    // note: `info` only reads what it is given, so whatever stops it is the input's fault.
    let text = describe_spec(&args.path).bad_input()?;
    print!("{text}");
    Ok(())
}

fn describe_spec(path: &Path) -> Result<String> {
    let spec = path.to_str().unwrap_or("");
    if let Some(name) = spec.strip_prefix("builtin:") {
        describe_builtin(name)
    } else if spec.starts_with("makehuman:") {
        let model = crate::models::load_spec(spec)?;
        let mut s = format!("{spec}: MakeHuman body\n");
        write_model(&mut s, &model);
        Ok(s)
    } else {
        describe(path)
    }
}

fn describe_builtin(name: &str) -> Result<String> {
    let model = crate::models::by_name(name)?;
    let mut s = format!("builtin:{name}: built-in parametric body\n");
    let b = model.mesh.bounds();
    if let Some(b) = b {
        let _ = writeln!(s, "  height: {:.1} mm", b.max.y - b.min.y);
    }
    let litres = model.mesh.signed_volume() / 1e6;
    let _ = writeln!(
        s,
        "  volume: {litres:.1} L (about {:.1} kg at 1.01 kg/L)",
        litres * 1.01
    );
    write_model(&mut s, &model);
    Ok(s)
}

/// The text `avatar info` prints for `path`.
pub fn describe(path: &Path) -> Result<String> {
    if path.is_dir() {
        if io::tum::is_tum(path) && !path.join("depth.calib").is_file() {
            return describe_tum(path);
        }
        if path.join("view0").is_dir() {
            return describe_scan(path);
        }
        if path.join("depth").is_dir() {
            return describe_sequence(path);
        }
        crate::bail_input!(
            "{}: a folder, but neither an RGBD sequence (no depth/) nor a scan (no view0/)",
            path.display()
        );
    }
    if !path.exists() {
        crate::bail_input!("{}: no such file or folder", path.display());
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "ply" | "obj" | "glb" | "tri" => describe_model(path),
        "bvh" => describe_motion(path),
        "calib" => describe_calib(path),
        "bag" | "mkv" | "oni" => describe_recording(path),
        "json" => describe_detections(path),
        "csv" => describe_csv(path),
        "png" | "exr" | "jpg" | "jpeg" => describe_image(path),
        _ => crate::bail_input!("{}: unknown kind of file {ext:?}", path.display()),
    }
}

fn describe_model(path: &Path) -> Result<String> {
    let format = io::model::ModelFormat::from_path(path)?;
    let model = io::model::load(path)?;
    let mut s = format!("{}: {} model\n", path.display(), format.name());
    write_model(&mut s, &model);
    Ok(s)
}

/// The model part of the report, shared with body presets once they exist.
pub fn write_model(s: &mut String, model: &Model) {
    let m = &model.mesh;
    let _ = writeln!(s, "  vertices:  {}", m.vertex_count());
    let _ = writeln!(s, "  triangles: {}", m.triangle_count());
    let mut attrs = vec![];
    if m.normals.is_some() {
        attrs.push("normals");
    }
    if m.colors.is_some() {
        attrs.push("colours");
    }
    if m.uvs.is_some() {
        attrs.push("texture coordinates");
    }
    let _ = writeln!(
        s,
        "  per vertex: positions{}{}",
        if attrs.is_empty() { "" } else { ", " },
        attrs.join(", ")
    );
    if let Some(b) = m.bounds() {
        let size = b.size();
        let _ = writeln!(
            s,
            "  bounds (mm): x {:.1}..{:.1}, y {:.1}..{:.1}, z {:.1}..{:.1} (size {:.1} x {:.1} x {:.1})",
            b.min.x, b.max.x, b.min.y, b.max.y, b.min.z, b.max.z, size.x, size.y, size.z
        );
    }
    let t = m.topology();
    let _ = writeln!(
        s,
        "  surface: {} ({} boundary, {} non-manifold, {} misoriented edges)",
        if t.is_watertight_manifold() {
            "watertight, manifold, consistently oriented"
        } else {
            "open or not manifold"
        },
        t.boundary_edges,
        t.non_manifold_edges,
        t.misoriented_edges
    );
    match &model.rig {
        None => {
            let _ = writeln!(s, "  rig: none");
        }
        Some(rig) => {
            let sk = &rig.skeleton;
            let roots: Vec<&str> = sk
                .joints()
                .iter()
                .filter(|j| j.parent.is_none())
                .map(|j| j.name.as_str())
                .collect();
            let _ = writeln!(s, "  bones: {} (root {})", sk.len(), roots.join(", "));
            let err = rig.skin.max_sum_error();
            let _ = writeln!(
                s,
                "  skin weights: {} (largest deviation of a vertex's sum from 1: {err:.2e})",
                if err < 1e-4 {
                    "sum to 1 on every vertex"
                } else {
                    "do NOT sum to 1"
                }
            );
            let limited = sk.joints().iter().filter(|j| j.limits.is_some()).count();
            let _ = writeln!(s, "  joints with rotation limits: {limited}");
            let names: Vec<&str> = sk.joints().iter().map(|j| j.name.as_str()).collect();
            let _ = writeln!(s, "  joint names: {}", names.join(" "));
        }
    }
}

fn describe_motion(path: &Path) -> Result<String> {
    let m = io::bvh::read(path)?;
    let mut s = format!("{}: BVH motion\n", path.display());
    let _ = writeln!(
        s,
        "  joints: {} ({} channels)",
        m.joints.len(),
        m.channel_count()
    );
    let _ = writeln!(
        s,
        "  frames: {} at {:.2} fps ({:.2} s)",
        m.frame_count(),
        m.fps(),
        m.frame_count() as f32 * m.frame_time_s
    );
    let _ = writeln!(s, "  rest height: {:.2} file units", m.rest_height());
    let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
    let _ = writeln!(s, "  joint names: {}", names.join(" "));
    Ok(s)
}

fn describe_calib(path: &Path) -> Result<String> {
    let c = io::calib::read(path)?;
    let mut s = format!("{}: camera calibration\n", path.display());
    write_calib(&mut s, &c);
    Ok(s)
}

fn write_calib(s: &mut String, c: &crate::geom::Calibration) {
    let k = &c.intrinsics;
    let _ = writeln!(
        s,
        "  image: {}x{}, fx {:.3} fy {:.3}, cx {:.3} cy {:.3}",
        k.width, k.height, k.fx, k.fy, k.cx, k.cy
    );
    let _ = writeln!(
        s,
        "  distortion: {}",
        if c.distortion.iter().all(|&d| d == 0.0) {
            "none".to_string()
        } else {
            format!("{:?}", c.distortion)
        }
    );
    let _ = writeln!(
        s,
        "  extrinsics: {}",
        if c.camera_from_world.is_some() {
            "yes"
        } else {
            "none (reference camera)"
        }
    );
    let _ = writeln!(
        s,
        "  near/far: {} / {} mm, depth unit {} mm",
        c.near_mm, c.far_mm, c.depth_unit_mm
    );
}

fn describe_detections(path: &Path) -> Result<String> {
    let d = io::openpose::read(path)?;
    let mut s = format!(
        "{}: OpenPose detections ({:?} layout)\n  people: {}\n",
        path.display(),
        d.layout,
        d.people.len()
    );
    for (i, p) in d.people.iter().enumerate() {
        let seen = p.keypoints.iter().filter(|k| k.confidence > 0.0).count();
        let _ = writeln!(
            s,
            "  person {i}: {seen} of {} joints detected",
            p.keypoints.len()
        );
    }
    Ok(s)
}

fn describe_csv(path: &Path) -> Result<String> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let header = text.lines().next().unwrap_or("");
    if header.starts_with("joint;") {
        let joints = io::ground_truth::read_named_joints(path)?;
        let names: Vec<&str> = joints.iter().map(|(n, _)| n.as_str()).collect();
        return Ok(format!(
            "{}: rest-pose joint positions (mm)\n  joints: {} ({})\n",
            path.display(),
            joints.len(),
            names.join(" ")
        ));
    }
    if header.starts_with("frame;x;y;z;qx") {
        let poses = io::tracker_csv::read_poses(path)?;
        return Ok(format!(
            "{}: tracked poses (36-D pose vectors)\n  frames: {}\n",
            path.display(),
            poses.len()
        ));
    }
    let track = io::ground_truth::read(path)?;
    let present: usize = track
        .frames
        .iter()
        .map(|(_, j)| j.iter().filter(|p| p.is_some()).count())
        .sum();
    Ok(format!(
        "{}: 13-joint positions, camera frame (mm)\n  frames: {}\n  joint positions present: {present} of {}\n",
        path.display(),
        track.frames.len(),
        track.frames.len() * 13
    ))
}

fn describe_image(path: &Path) -> Result<String> {
    if let Ok(d) = io::depth::read(path, 1.0) {
        let valid = d.valid_count();
        let (lo, hi) =
            d.mm.iter()
                .filter(|&&v| v > 0.0)
                .fold((f32::INFINITY, 0.0f32), |(lo, hi), &v| {
                    (lo.min(v), hi.max(v))
                });
        let range = if valid > 0 {
            format!(", {lo:.0}..{hi:.0} mm")
        } else {
            String::new()
        };
        return Ok(format!(
            "{}: depth image {}x{}\n  valid readings: {valid} of {}{range}\n",
            path.display(),
            d.width,
            d.height,
            d.mm.len()
        ));
    }
    let c = io::depth::read_color(path)?;
    Ok(format!(
        "{}: colour image {}x{}\n",
        path.display(),
        c.width(),
        c.height()
    ))
}

/// A RealSense `.bag`, Azure Kinect `.mkv` or OpenNI `.oni`: read through once, as `avatar
/// import` would.
fn describe_recording(path: &Path) -> Result<String> {
    let mut rec = io::recording::open(path, None)?;
    let h = rec.header().clone();
    let mut s = format!(
        "{}: {} (turn it into a sequence with `avatar import`)\n",
        path.display(),
        h.source
    );
    let (mut frames, mut with_color, mut broken) = (0usize, 0usize, 0usize);
    let (mut first, mut last) = (None::<f64>, 0.0f64);
    while let Some(f) = rec.next_frame() {
        match f {
            Ok(f) => {
                frames += 1;
                with_color += f.color.is_some() as usize;
                first.get_or_insert(f.depth_time_s);
                last = f.depth_time_s;
            }
            Err(_) => broken += 1,
        }
    }
    let _ = writeln!(
        s,
        "  depth frames: {frames} ({with_color} paired with a colour frame, {broken} unreadable)"
    );
    if let Some(t0) = first
        && frames > 1
        && last > t0
    {
        let _ = writeln!(
            s,
            "  duration: {:.2} s, {:.1} depth frames a second",
            last - t0,
            (frames - 1) as f64 / (last - t0)
        );
    }
    let _ = writeln!(s, "  calibration: {}", h.calibration_source);
    let _ = writeln!(s, "  depth camera (reference):");
    write_calib(&mut s, &h.depth);
    match &h.color {
        Some(c) => {
            let t = c
                .camera_from_world
                .map(|m| m.fixed_view::<3, 1>(0, 3).norm())
                .unwrap_or(0.0);
            let _ = writeln!(s, "  colour camera (its own, {t:.1} mm from depth):");
            write_calib(&mut s, c);
        }
        None => {
            let _ = writeln!(s, "  colour: registered to depth");
        }
    }
    for w in rec.warnings() {
        let _ = writeln!(s, "  warning: {w}");
    }
    Ok(s)
}

fn describe_tum(path: &Path) -> Result<String> {
    let rec = io::tum::open(path, None)?;
    let mut s = format!(
        "{}: TUM RGB-D recording (turn it into a sequence with `avatar import`)\n",
        path.display()
    );
    let paired = rec.frames.iter().filter(|(_, c)| c.is_some()).count();
    let _ = writeln!(
        s,
        "  depth frames: {} ({paired} paired with a colour frame within 0.02 s)",
        rec.frames.len()
    );
    let _ = writeln!(s, "  colour frames left unpaired: {}", rec.unpaired_color);
    let mut gaps: Vec<f64> = rec
        .frames
        .windows(2)
        .map(|w| w[1].0.time_s - w[0].0.time_s)
        .collect();
    if !gaps.is_empty() {
        gaps.sort_by(f64::total_cmp);
        let span = rec.frames[rec.frames.len() - 1].0.time_s - rec.frames[0].0.time_s;
        let median = gaps[gaps.len() / 2];
        let _ = writeln!(
            s,
            "  duration: {span:.2} s, {:.1} depth frames a second (median interval)",
            1.0 / median.max(1e-9)
        );
    }
    let _ = writeln!(s, "  calibration: {}", rec.calibration_source);
    write_calib(&mut s, &rec.calibration);
    Ok(s)
}

fn describe_sequence(path: &Path) -> Result<String> {
    let seq = io::sequence::Sequence::open(path)?;
    let mut s = format!("{}: RGBD sequence\n", path.display());
    let _ = writeln!(s, "  frames: {}", seq.len());
    let (w, h) = seq.frame_size()?;
    let _ = writeln!(s, "  depth size: {w}x{h}");
    write_calib(&mut s, seq.calibration());
    if let Some(c) = seq.color_calibration() {
        let k = c.intrinsics;
        let _ = writeln!(
            s,
            "  colour camera: its own (unregistered sensor): {}x{}, fx {:.1}, fy {:.1}, distortion {:?}; detections are carried into depth through both calibrations",
            k.width, k.height, k.fx, k.fy, c.distortion
        );
    }
    let _ = writeln!(
        s,
        "  colour frames: {}",
        if seq.has_color() { "yes" } else { "no" }
    );
    let _ = writeln!(s, "  detections: {} frames", seq.detections_count());
    let _ = writeln!(
        s,
        "  ground truth: {}",
        if seq.has_ground_truth() { "yes" } else { "no" }
    );
    for w in seq.warnings() {
        let _ = writeln!(s, "  warning: {w}");
    }
    Ok(s)
}

fn describe_scan(path: &Path) -> Result<String> {
    let scan = io::sequence::ScanFolder::open(path)?;
    let mut s = format!("{}: four-view scan\n", path.display());
    let _ = writeln!(s, "  views: {}", scan.views.len());
    for (i, v) in scan.views.iter().enumerate() {
        let _ = writeln!(s, "  view{i}: {} frames", v.len());
    }
    write_calib(&mut s, &scan.calibration);
    let _ = writeln!(
        s,
        "  ground-truth surface: {}",
        if scan.ground_truth_ply().is_some() {
            "yes"
        } else {
            "no"
        }
    );
    Ok(s)
}
