//! `avatar scan`: four T-pose views of a person into one watertight, coloured surface in the
//! avatar frame. The steps are separate, testable functions, as Open3D separates integrate /
//! register / extract: `fuse` (per-view robust averaging), `segment` (floor and subject),
//! `global` (each view's stance against its neighbour's from nothing: turn and step searched),
//! `register` (point-to-plane ICP: pairwise, and against the fused volume), `posegraph` (every
//! view's stance from all pairs, the loop closed), `arms` (each view's drifted arms posed and
//! fused through that pose), `tsdf` (integration and raycasting),
//! `surface` (screened-Poisson-style closure and extraction), `color`.

pub mod arms;
pub mod color;
pub mod fuse;
pub mod global;
pub mod posegraph;
pub mod register;
pub mod segment;
pub mod surface;
pub mod tsdf;

use crate::geom::{Intrinsics, SensorNoise};
use crate::io::depth::DepthFrame;
use crate::io::sequence::ScanFolder;
use crate::mesh::Mesh;
use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Unit, Vector3};
use register::{IcpCriteria, register};
use std::time::Instant;

mod pairs;
mod volume;
use pairs::*;
use volume::*;

/// Knobs of the scanner, with the defaults the CLI prints back.
#[derive(Debug, Clone)]
pub struct ScanOptions {
    pub voxel_mm: f32,
    pub truncation_mm: f32,
    /// Nominal turn between views (degrees); both directions and `global::TURN_SEARCH_DEG` either
    /// side of it are searched.
    pub turn_deg: f32,
    /// The refinement of each view against the views before it.
    pub icp: IcpCriteria,
    /// The pairwise registration of neighbouring views.
    pub pair_icp: IcpCriteria,
    pub surface: surface::SurfaceOptions,
    /// Simplify the extracted surface to a triangle budget before it is coloured.
    pub simplify: Option<Simplify>,
    /// A view that does not register is left out with a warning instead of failing the scan.
    pub allow_missing_views: bool,
    /// Pose each view's arms against the views before it (`arms`) and fuse them through that
    /// pose. Off by default: on scans whose arms held still it found small spurious poses that
    /// cost more than they gave (turn errors of 10 degrees: Chamfer up to 3.0 mm against 1.4).
    pub pose_arms: bool,
}

/// A triangle budget for the extracted surface and the simplifier that meets it. The scan stage
/// names no simplifier itself (stages do not call each other): whoever combines the stages passes
/// one, as `avatar scan --faces` passes quadric edge collapse. It runs before colouring, so the
/// colours are sampled at the vertices that are kept.
#[derive(Debug, Clone, Copy)]
pub struct Simplify {
    pub max_triangles: usize,
    pub simplify: fn(Mesh, usize) -> Result<Mesh>,
}

impl Default for ScanOptions {
    fn default() -> Self {
        ScanOptions {
            voxel_mm: 5.0,
            truncation_mm: 20.0,
            turn_deg: 90.0,
            icp: IcpCriteria::default(),
            pair_icp: IcpCriteria {
                pixel_step: vec![4, 2, 1],
                max_distance_mm: vec![60.0, 25.0, 12.0],
                iterations: vec![12, 8, 5],
                ..IcpCriteria::default()
            },
            surface: surface::SurfaceOptions::default(),
            simplify: None,
            allow_missing_views: false,
            pose_arms: false,
        }
    }
}

/// What happened to one view.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ViewReport {
    pub view: usize,
    pub frames: usize,
    /// Estimated turn from view 0 about the vertical, degrees (positive: to the subject's left).
    pub turn_deg: f32,
    /// Turn from the view before, degrees.
    pub turn_from_previous_deg: f32,
    /// How far the subject stood from where it stood in view 0: the model frame's origin (on the
    /// floor below the body's middle) moved by this along the floor (model x and z, mm).
    pub step_mm: [f32; 2],
    /// The refinement against the views before it (the pose graph's stance stands where it
    /// does not converge).
    pub icp_rms_mm: f32,
    pub inlier_fraction: f32,
    pub converged: bool,
    pub fused: bool,
    /// Why the view was left out (empty when fused).
    pub problem: String,
    /// Fraction of the subject's pixels whose readings spread more than the sensor explains.
    pub moving_fraction: f32,
    /// Each arm's drift against view 0 (left, then right, where found), as fused.
    pub arm_poses: Vec<arms::ArmPose>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct ScanReport {
    /// Row-major 4x4 (mm): avatar frame to the view-0 camera frame.
    pub avatar_to_view0_camera: [f32; 16],
    pub views: Vec<ViewReport>,
    /// The pairwise registrations and how far each sits from the stances solved from all of them.
    pub pairs: Vec<posegraph::EdgeResidual>,
    pub voxel_mm: f32,
    pub truncation_mm: f32,
    pub triangles: usize,
    pub vertices: usize,
    pub height_mm: f32,
    pub timings_s: std::collections::BTreeMap<String, f64>,
    pub warnings: Vec<String>,
}

/// One view's frames fused, and its colour carried onto the depth pixels.
struct View {
    fused: fuse::FusedView,
    colour: Option<image::RgbImage>,
}

/// The subject in each view: the floor they share, per view the mask, the masked depth and
/// its vertex and normal maps, and how much the subject moved while the view was filmed.
struct Subjects {
    floor: segment::Plane,
    masks: Vec<Vec<bool>>,
    surface_depth: Vec<DepthFrame>,
    maps: Vec<fuse::VertexNormalMaps>,
    moving: Vec<f32>,
    /// Why a view has no subject (a view after the first may lack one: it is then left out).
    problems: Vec<Option<String>>,
}

/// Margins of the volume around the registered subject (mm): a voxel band for the closure
/// around the outermost reading, and a little below the floor for the soles.
const VOLUME_MARGIN_MM: f32 = 80.0;
const BELOW_FLOOR_MM: f32 = 30.0;
/// With the back unseen (fewer than three views registered), the volume reaches this far
/// behind the seen surface, or a quarter of the subject's height.
const UNSEEN_DEPTH_MM: f32 = 450.0;
/// Rounds of fitting the trunk with the arms brought back, then posing the arms again.
const ARM_ROUNDS: usize = 1;
/// The band within which a registered pair's points count as agreeing (mm): a few times the
/// sensor's noise after fusion.
const PAIR_AGREEMENT_BAND_MM: f32 = 15.0;
/// The avatar frame's origin lies below the middle of the hips, found as the centre of the
/// surface's slice at 48-56 % of its height.
const HIP_SLICE: (f32, f32) = (0.48, 0.56);
/// A refinement against the views before it moving a view by more than this undoes the pose graph
/// rather than polishing it: kept as the graph had it (degrees, mm).
const MAX_REFINE_DEG: f32 = 5.0;
const MAX_REFINE_MM: f32 = 50.0;

/// Whether `change` (a view's camera frame before its refinement to after) is a polish within
/// [`MAX_REFINE_DEG`] and [`MAX_REFINE_MM`], the move measured at the subject's centre
/// `centre_mm` (camera frame): a turn about the subject, 2-3 m out, moves the camera frame's
/// origin by 45 mm a degree, and read there a 3-degree correction of the pose graph's back
/// view (M1 with drifting arms: 183.4 -> 180.4 against a true 180) was thrown away as a step.
fn is_polish(change: &Matrix4<f32>, centre_mm: &Point3<f32>) -> bool {
    let angle = Rotation3::from_matrix_unchecked(change.fixed_view::<3, 3>(0, 0).into_owned())
        .angle()
        .to_degrees();
    let moved = (change.transform_point(centre_mm) - centre_mm).norm();
    angle <= MAX_REFINE_DEG && moved <= MAX_REFINE_MM
}

/// Runs the whole scanner on a scan folder. `progress` hears each stage's name as it starts.
pub fn reconstruct(
    scan: &ScanFolder,
    options: &ScanOptions,
    progress: &dyn Fn(&str),
) -> Result<(Mesh, ScanReport)> {
    let t_all = Instant::now();
    let mut timings = std::collections::BTreeMap::new();
    let mut warnings = scan.warnings.clone();
    let k = scan.calibration.intrinsics;
    if scan.views.is_empty() {
        bail!("{}: no views", scan.dir.display());
    }

    progress("fusing frames");
    let t = Instant::now();
    let views = fuse_views(scan, &mut warnings)?;
    timings.insert("fuse".into(), t.elapsed().as_secs_f64());

    progress("finding the floor and the subject");
    let t = Instant::now();
    let subjects = find_subjects(&views, &k, &mut warnings)?;
    timings.insert("segment".into(), t.elapsed().as_secs_f64());

    progress("registering the views");
    let t = Instant::now();
    let graph = register_pairs(&views, &subjects, &k, options, progress);
    timings.insert("register".into(), t.elapsed().as_secs_f64());

    let t = Instant::now();
    let camera0_from_model = model_frame(&subjects, &graph.view_from_0, &k)?;
    let (volume, mut reports, camera_from_model) = fuse_registered(
        &views,
        &subjects,
        &graph,
        &camera0_from_model,
        &k,
        options,
        progress,
    )?;
    timings.insert("integrate".into(), t.elapsed().as_secs_f64());
    check_views(&mut reports, options, &mut warnings)?;

    let mut mesh = extract_mesh(volume, options, progress, &mut timings)?;
    let (shift, h) = centre_on_hips(&mut mesh)?;

    progress("colouring");
    let t = Instant::now();
    let model_shift = Matrix4::new_translation(&shift);
    colour_mesh(
        &mut mesh,
        &views,
        &reports,
        &camera_from_model,
        &model_shift,
        &k,
    );
    timings.insert("colour".into(), t.elapsed().as_secs_f64());
    timings.insert("total".into(), t_all.elapsed().as_secs_f64());

    let camera0_from_avatar = camera0_from_model * model_shift;
    let report = ScanReport {
        avatar_to_view0_camera: std::array::from_fn(|i| camera0_from_avatar[(i / 4, i % 4)]),
        views: reports,
        pairs: graph.residuals,
        voxel_mm: options.voxel_mm,
        truncation_mm: options.truncation_mm,
        triangles: mesh.triangle_count(),
        vertices: mesh.vertex_count(),
        height_mm: h,
        timings_s: timings,
        warnings,
    };
    Ok((mesh, report))
}

/// Step 5: the surface closed and extracted from the volume, and simplified when the options
/// set a triangle budget.
fn extract_mesh(
    volume: tsdf::Tsdf,
    options: &ScanOptions,
    progress: &dyn Fn(&str),
    timings: &mut std::collections::BTreeMap<String, f64>,
) -> Result<Mesh> {
    progress("closing and extracting the surface");
    let t = Instant::now();
    let mut mesh = surface::extract_surface_from(volume, 0.0, &options.surface);
    if mesh.triangles.is_empty() {
        bail!("the fused volume holds no surface");
    }
    timings.insert("surface".into(), t.elapsed().as_secs_f64());
    if let Some(budget) = options
        .simplify
        .filter(|b| b.max_triangles < mesh.triangle_count())
    {
        progress("simplifying");
        let t = Instant::now();
        mesh = (budget.simplify)(mesh, budget.max_triangles)?;
        timings.insert("simplify".into(), t.elapsed().as_secs_f64());
    }
    Ok(mesh)
}

/// Step 6: every vertex coloured from the fused views' colour frames (`model_shift` moves the
/// mesh's frame, centred on the hips, back to the model frame the stances are in).
fn colour_mesh(
    mesh: &mut Mesh,
    views: &[View],
    reports: &[ViewReport],
    camera_from_model: &[Matrix4<f32>],
    model_shift: &Matrix4<f32>,
    k: &Intrinsics,
) {
    let colour_views: Vec<color::ColourView> = camera_from_model
        .iter()
        .zip(views)
        .zip(reports)
        .filter(|(_, r)| r.fused)
        .filter_map(|((c, v), _)| {
            Some(color::ColourView {
                camera_from_model: c * model_shift,
                color: v.colour.as_ref()?,
                depth: &v.fused.depth,
            })
        })
        .collect();
    let normals = mesh.normals.clone().unwrap_or_default();
    mesh.colors = Some(color::colour_vertices(
        &mesh.positions,
        &normals,
        k,
        &colour_views,
    ));
}

/// Step 1 for every view: its frames' depth fused (decoded in parallel), its first colour frame
/// carried onto the fused depth's pixels (the colouring step reads both on one grid).
fn fuse_views(scan: &ScanFolder, warnings: &mut Vec<String>) -> Result<Vec<View>> {
    use rayon::prelude::*;
    let k = scan.calibration.intrinsics;
    let unit = scan.calibration.depth_unit_mm;
    let mut out = Vec::new();
    for (vi, view) in scan.views.iter().enumerate() {
        let read: Vec<Result<DepthFrame>> = (0..view.len())
            .into_par_iter()
            .map(|fi| {
                let path = view.depth_path(fi).context("missing depth path")?;
                crate::io::depth::read(path, unit)
            })
            .collect();
        let mut frames = Vec::new();
        for (fi, f) in read.into_iter().enumerate() {
            match f {
                Ok(d) => {
                    if (d.width, d.height) != (k.width, k.height) {
                        bail!(
                            "view{vi} frame {fi} is {}x{}, but the calibration says {}x{}",
                            d.width,
                            d.height,
                            k.width,
                            k.height
                        );
                    }
                    frames.push(d);
                }
                Err(e) => warnings.push(format!("view{vi}: skipped a frame: {e:#}")),
            }
        }
        let colour = match view.color_path(0) {
            Some(p) => match crate::io::depth::read_color(p) {
                Ok(c) => Some(c),
                Err(e) => {
                    warnings.push(format!("view{vi}: no colour: {e:#}"));
                    None
                }
            },
            None => None,
        };
        let fused =
            fuse::fuse_frames(&frames).with_context(|| format!("{}", view.dir().display()))?;
        let colour = colour.map(|c| {
            let map = match &scan.color_calibration {
                Some(cc) => crate::geom::registration::ColorToDepth::new(
                    &scan.calibration,
                    Some(cc),
                    Some(c.dimensions()),
                ),
                // Registered: the same pixels, only perhaps at another size.
                None => crate::geom::registration::ColorToDepth::Scaled { sx: 1.0, sy: 1.0 },
            };
            map.color_in_depth_grid(&fused.depth, &c)
        });
        out.push(View { fused, colour });
    }
    Ok(out)
}

/// Step 2: the floor (from view 0: the camera stays put) and the subject in every view, and how
/// much of it moved while a view was filmed.
fn find_subjects(views: &[View], k: &Intrinsics, warnings: &mut Vec<String>) -> Result<Subjects> {
    let d0 = &views[0].fused.depth;
    let pts0: Vec<Point3<f32>> = (0..d0.mm.len())
        .filter(|&i| d0.mm[i] > 0.0)
        .map(|i| {
            k.backproject(
                (i % k.width as usize) as f32,
                (i / k.width as usize) as f32,
                d0.mm[i],
            )
        })
        .collect();
    let floor = segment::fit_floor(&pts0).context("view0")?;
    let mut masks = Vec::new();
    let mut problems = Vec::new();
    for (vi, v) in views.iter().enumerate() {
        match segment::segment_subject(&v.fused.depth, k, &floor) {
            Ok(m) => {
                masks.push(m);
                problems.push(None);
            }
            Err(e) if vi > 0 => {
                masks.push(vec![false; v.fused.depth.mm.len()]);
                problems.push(Some(format!("{e:#}")));
            }
            Err(e) => return Err(e.context("view0")),
        }
    }
    let mut moving = Vec::new();
    for (vi, (v, m)) in views.iter().zip(&masks).enumerate() {
        let fv = &v.fused;
        let (mut n, mut bad) = (0usize, 0usize);
        for ((&on, &z), &spread) in m.iter().zip(&fv.depth.mm).zip(&fv.spread_mm) {
            if on {
                n += 1;
                let sigma = fuse::sensor_sigma_mm(&SensorNoise::default(), z);
                if fv.frames > 2 && spread > 2.5 * sigma {
                    bad += 1;
                }
            }
        }
        let frac = bad as f32 / n.max(1) as f32;
        if frac > 0.03 {
            warnings.push(format!("view{vi}: {:.0}% of the subject's pixels changed between frames: did the subject move?", frac * 100.0));
        }
        moving.push(frac);
    }
    let surface_depth: Vec<DepthFrame> = views
        .iter()
        .zip(&masks)
        .map(|(v, m)| masked_depth(&v.fused.depth, m))
        .collect();
    let maps = surface_depth
        .iter()
        .map(|d| fuse::vertex_normal_maps(d, k))
        .collect();
    Ok(Subjects {
        floor,
        masks,
        surface_depth,
        maps,
        moving,
        problems,
    })
}

#[cfg(test)]
mod tests;
