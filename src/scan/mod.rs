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
    /// Simplify the extracted surface to at most this many triangles (quadric edge collapse).
    pub max_triangles: Option<usize>,
    /// A view that does not register is left out with a warning instead of failing the scan.
    pub allow_missing_views: bool,
    /// Pose each view's arms against the views before it (`arms`) and fuse them through that
    /// pose. Off by default: on scans whose arms held still it found small spurious poses that
    /// cost more than they gave (turn errors of 10 degrees: Chamfer up to 3.0 mm against 1.4).
    pub pose_arms: bool,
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
            max_triangles: None,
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

    progress("closing and extracting the surface");
    let t = Instant::now();
    let mut mesh = surface::extract_surface_from(volume, 0.0, &options.surface);
    if mesh.triangles.is_empty() {
        bail!("the fused volume holds no surface");
    }
    timings.insert("surface".into(), t.elapsed().as_secs_f64());
    if let Some(n) = options.max_triangles.filter(|&n| n < mesh.triangle_count()) {
        progress("simplifying");
        let t = Instant::now();
        let opts = crate::decimate::Options {
            target: crate::decimate::Target::Triangles(n),
            ..Default::default()
        };
        mesh = crate::decimate::simplify(&crate::body::Model::unrigged(mesh), &opts)?
            .0
            .mesh;
        timings.insert("simplify".into(), t.elapsed().as_secs_f64());
    }
    let (shift, h) = centre_on_hips(&mut mesh)?;

    progress("colouring");
    let t = Instant::now();
    let model_shift = Matrix4::new_translation(&shift);
    let colour_views: Vec<color::ColourView> = camera_from_model
        .iter()
        .zip(&views)
        .zip(&reports)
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
        &k,
        &colour_views,
    ));
    timings.insert("colour".into(), t.elapsed().as_secs_f64());
    timings.insert("total".into(), t_all.elapsed().as_secs_f64());

    let a2c = camera0_from_model * model_shift;
    let mut row_major = [0.0f32; 16];
    for r in 0..4 {
        for col in 0..4 {
            row_major[r * 4 + col] = a2c[(r, col)];
        }
    }
    let report = ScanReport {
        avatar_to_view0_camera: row_major,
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

/// Step 4a-c: each view against the next (and the last against the first where the turns go
/// round), a global first guess then pairwise ICP, and every view's stance from all of them.
fn register_pairs(
    views: &[View],
    subjects: &Subjects,
    k: &Intrinsics,
    options: &ScanOptions,
    progress: &dyn Fn(&str),
) -> posegraph::Solved {
    let n = views.len();
    let up = Unit::new_normalize(subjects.floor.normal);
    let search: Vec<Option<global::SearchView>> = (0..n)
        .map(|vi| {
            let (p, nn) = &subjects.maps[vi];
            global::SearchView::new(&views[vi].fused.depth, &subjects.masks[vi], p, nn)
        })
        .collect();
    let mut pairs: Vec<(usize, usize)> = (1..n).map(|b| (b - 1, b)).collect();
    // note: a person turns one way round: both directions are searched for every pair of
    // neighbours and the direction that explains all of them best is kept. An object that looks
    // alike from the front and the back (a box, nearly a T-posed body) can otherwise come out
    // turned back by 65 degrees where it turned on by 115.
    let mut guesses: Vec<[Option<global::StanceGuess>; 2]> = pairs
        .iter()
        .map(|&(a, b)| {
            progress(&format!("searching view {b}'s stance against view {a}'s"));
            match (&search[a], &search[b]) {
                (Some(sa), Some(sb)) => {
                    [1.0, -1.0].map(|d| global::search_stance(sa, sb, k, &up, options.turn_deg, d))
                }
                _ => [None, None],
            }
        })
        .collect();
    let total = |d: usize| -> f32 { guesses.iter().map(|g| g[d].map_or(0.0, |s| s.score)).sum() };
    let direction = if total(0) >= total(1) { 0 } else { 1 };
    // note: the loop edge only where the turns come round to the first view again (four
    // quarter turns), so it overlaps the first view as the others overlap their neighbours. It
    // is searched about the turn the neighbours' leave to close the circle, not the nominal
    // one: four turns of 60 degrees leave 180, which a search of 90 +- 45 can only get wrong,
    // and a wrong loop edge that agrees better than a right neighbour's outvotes it.
    let round = n as f32 * options.turn_deg;
    if n >= 3 && (round.rem_euclid(360.0) < 60.0 || round.rem_euclid(360.0) > 300.0) {
        let chain: Option<f32> = guesses
            .iter()
            .map(|g| g[direction].map(|s| s.turn_deg))
            .sum();
        if let (Some(chain), Some(sa), Some(sb)) = (chain, &search[n - 1], &search[0]) {
            let sign = if direction == 0 { 1.0 } else { -1.0 };
            let left = (sign * 360.0 - chain + 180.0).rem_euclid(360.0) - 180.0;
            progress(&format!(
                "searching view 0's stance against view {}'s",
                n - 1
            ));
            let mut g = [None, None];
            g[direction] = global::search_stance(sa, sb, k, &up, left, 1.0);
            pairs.push((n - 1, 0));
            guesses.push(g);
        }
    }
    let width = k.width as usize;
    // note: arms that drift between views pull a pair's fit after them (M1 with 10 degrees of
    // drift: the back view 1.5-5 degrees off); where the arms are posed apart, the pairs are
    // registered on the trunk, head and legs alone.
    let trunks: Vec<fuse::VertexNormalMaps> = if options.pose_arms {
        subjects
            .maps
            .iter()
            .map(|m| trunk_only(m, &subjects.floor))
            .collect()
    } else {
        Vec::new()
    };
    let maps = if options.pose_arms {
        &trunks
    } else {
        &subjects.maps
    };
    let mut edges = Vec::new();
    for (&(a, b), g) in pairs.iter().zip(&guesses) {
        let Some(guess) = g[direction] else {
            continue;
        };
        progress(&format!("registering view {b} against view {a}"));
        let (ap, an) = &maps[a];
        let (bp, bn) = &maps[b];
        let r =
            register::register_pair(ap, an, bp, bn, width, k, &guess.b_from_a, &options.pair_icp);
        if let (true, Some(sa), Some(sb)) = (r.converged, &search[a], &search[b]) {
            edges.push(posegraph::Edge {
                a,
                b,
                b_from_a: r.b_from_a,
                information: r.information,
                quality: global::agreement(sa, sb, k, &r.b_from_a, PAIR_AGREEMENT_BAND_MM),
            });
        }
    }
    posegraph::solve(n, &edges)
}

/// Where the arms begin in a T-pose, as a horizontal distance from the body's vertical axis
/// (fraction of the height): the shoulders' outer edge lies 0.13-0.15 of the height from the
/// midline, and the visible surface's centre sits up to 0.06 in front of the axis.
const TRUNK_RADIUS: f32 = 0.15;
/// Heights (fractions of the height above the floor): the band whose middle gives the body's
/// axis (the hips: no arm reaches it in a T-pose), and the height above which points off the
/// trunk are the arms (below the armpits' 0.72, above the hands' reach of a relaxed drift).
const AXIS_BAND: (f32, f32) = (0.45, 0.55);
const ARMS_ABOVE: f32 = 0.6;

/// A view's vertex and normal maps without the arms: points above [`ARMS_ABOVE`] of the
/// subject's height further than [`TRUNK_RADIUS`] from the vertical line through the middle of
/// its hips. A view without a hip band (the subject cut off) is kept whole.
fn trunk_only(maps: &fuse::VertexNormalMaps, floor: &segment::Plane) -> fuse::VertexNormalMaps {
    let up = floor.normal.normalize();
    let height_of = |p: &Point3<f32>| floor.signed_distance(p) / floor.normal.norm();
    let height = maps
        .0
        .iter()
        .flatten()
        .map(height_of)
        .fold(0.0f32, f32::max);
    let horizontal = |p: &Point3<f32>| p.coords - up * p.coords.dot(&up);
    let (mut sum, mut n) = (Vector3::zeros(), 0usize);
    for p in maps.0.iter().flatten() {
        let h = height_of(p) / height;
        if (AXIS_BAND.0..AXIS_BAND.1).contains(&h) {
            sum += horizontal(p);
            n += 1;
        }
    }
    if n == 0 || height <= 0.0 {
        return maps.clone();
    }
    let axis = sum / n as f32;
    let keep = |p: &Point3<f32>| {
        height_of(p) < ARMS_ABOVE * height || (horizontal(p) - axis).norm() < TRUNK_RADIUS * height
    };
    let points: Vec<Option<Point3<f32>>> = maps.0.iter().map(|p| p.filter(|p| keep(p))).collect();
    let normals = maps.1.iter().zip(&points).map(|(n, p)| p.and(*n)).collect();
    (points, normals)
}

/// The model frame: origin on the floor below the middle of every registered view's subject
/// (brought into view 0's stance), +Y up, +Z towards the camera of view 0.
fn model_frame(
    subjects: &Subjects,
    view_from_0: &[Option<Isometry3<f32>>],
    k: &Intrinsics,
) -> Result<Matrix4<f32>> {
    let floor = &subjects.floor;
    let up = floor.normal;
    let (mut sum, mut count) = (Vector3::zeros(), 0usize);
    for (vi, stance) in view_from_0.iter().enumerate() {
        let Some(x) = stance else { continue };
        let back = x.inverse();
        for p in masked_points(&subjects.surface_depth[vi], &subjects.masks[vi], k) {
            sum += (back * p).coords;
            count += 1;
        }
    }
    if count == 0 {
        bail!("view0: no subject pixels");
    }
    let mut centre = Point3::from(sum / count as f32);
    if view_from_0.iter().flatten().count() < 3 {
        // Only the front (and perhaps a side) seen: the middle lies about a half torso depth
        // behind the seen surface's centre.
        centre += centre.coords.normalize() * 110.0;
    }
    let origin = centre - up * floor.signed_distance(&centre);
    let to_camera = -origin.coords;
    let z_axis = (to_camera - up * up.dot(&to_camera)).normalize();
    let x_axis = up.cross(&z_axis);
    let mut camera0_from_model = Matrix4::identity();
    camera0_from_model
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::from_columns(&[x_axis, up, z_axis]));
    camera0_from_model
        .fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&origin.coords);
    Ok(camera0_from_model)
}

/// Step 3-4d: the volume around every registered view's subject, and each view, refined against
/// the views before it, integrated into it. Returns the volume, the view reports
/// and each view's camera_from_model.
#[allow(clippy::type_complexity)]
fn fuse_registered(
    views: &[View],
    subjects: &Subjects,
    graph: &posegraph::Solved,
    camera0_from_model: &Matrix4<f32>,
    k: &Intrinsics,
    options: &ScanOptions,
    progress: &dyn Fn(&str),
) -> Result<(tsdf::Tsdf, Vec<ViewReport>, Vec<Matrix4<f32>>)> {
    let model_from_camera0 = camera0_from_model
        .try_inverse()
        .context("degenerate model frame")?;
    let mut held_pairs = vec![0usize; views.len()];
    for p in graph.residuals.iter().filter(|p| !p.dropped) {
        held_pairs[p.a] += 1;
        held_pairs[p.b] += 1;
    }
    let mut camera_from_model: Vec<Option<Matrix4<f32>>> = graph
        .view_from_0
        .iter()
        .map(|s| s.map(|x| x.to_homogeneous() * camera0_from_model))
        .collect();
    let (lo, hi) = volume_bounds(subjects, &camera_from_model, k)?;
    let new_volume = || tsdf::Tsdf::new(lo, hi, options.voxel_mm, options.truncation_mm);
    let mut reports: Vec<ViewReport> = (0..views.len())
        .map(|vi| ViewReport {
            view: vi,
            frames: views[vi].fused.frames,
            turn_deg: 0.0,
            turn_from_previous_deg: 0.0,
            step_mm: [0.0; 2],
            icp_rms_mm: 0.0,
            inlier_fraction: 1.0,
            converged: true,
            fused: true,
            problem: String::new(),
            moving_fraction: subjects.moving[vi],
            arm_poses: Vec::new(),
        })
        .collect();
    for (rep, cam) in reports.iter_mut().zip(&camera_from_model) {
        if cam.is_none() {
            rep.converged = false;
            rep.fused = false;
            rep.icp_rms_mm = f32::INFINITY;
            rep.inlier_fraction = 0.0;
            rep.problem = subjects.problems[rep.view].clone().unwrap_or_else(|| {
                "no pairwise registration with a neighbouring view held (did the subject leave \
                 the image, or turn more than 45 degrees off the nominal turn?)"
                    .into()
            });
        }
    }
    // note: each view is polished against the views before it fused (KinectFusion's growing
    // model, now from the pose graph's stance rather than the nominal turn), not against all
    // the others: measured on M1 (30 frames a view), polishing against the other three left
    // 1.31 mm Chamfer mean (1.33 after three rounds), against the ones before 1.04. All of the
    // ICP's levels run, the 80 mm one too: from the graph's stance of a view turned 103 degrees
    // the finer two alone stopped on a fit 17 mm off (F1 with turn errors: 1.44 mm, 1.00 with
    // every level).
    let mut volume = new_volume();
    let mut integrated = 0usize;
    // The arms are found on every view's points in its rigid stance: near the shoulders, where
    // they are looked for, a drift moves them little, and the front and back views together put
    // the shoulder in the arm's middle rather than on its front.
    let arm_rig = if options.pose_arms {
        let mut pts = Vec::new();
        for (vi, cam) in camera_from_model.iter().enumerate() {
            let Some(m) = cam.and_then(|c| c.try_inverse()) else {
                continue;
            };
            pts.extend(
                masked_points(&subjects.surface_depth[vi], &subjects.masks[vi], k)
                    .iter()
                    .map(|p| m.transform_point(p)),
            );
        }
        let height = pts.iter().map(|p| p.y).fold(0.0f32, f32::max);
        arms::find_arms(&pts, height)
    } else {
        arms::Arms::default()
    };
    let mut arm_views: Vec<Option<arms::ArmView>> = (0..views.len()).map(|_| None).collect();
    for vi in fusion_order(&graph.view_from_0) {
        let Some(cam) = camera_from_model[vi] else {
            continue;
        };
        let centre = {
            let (sum, n) = subjects.maps[vi]
                .0
                .iter()
                .flatten()
                .fold((Vector3::zeros(), 0usize), |(s, n), p| {
                    (s + p.coords, n + 1)
                });
            Point3::from(sum / n.max(1) as f32)
        };
        if integrated > 0 {
            progress(&format!("refining view {vi}"));
            // note: with the arms posed apart, the trunk alone is polished here (as in the
            // pairs); the arms are posed against the volume afterwards.
            let trunk = options
                .pose_arms
                .then(|| trunk_only(&subjects.maps[vi], &subjects.floor));
            let (points, normals) = trunk.as_ref().unwrap_or(&subjects.maps[vi]);
            let initial = cam.try_inverse().unwrap_or_else(Matrix4::identity);
            let r = register(
                points,
                normals,
                k.width as usize,
                k,
                &volume,
                &initial,
                &options.icp,
            );
            let rep = &mut reports[vi];
            rep.icp_rms_mm = r.rms_mm;
            rep.inlier_fraction = r.inlier_fraction;
            rep.converged = r.converged;
            // A refinement that does not converge (a view turned far from those before it
            // shares little with them) leaves the pose graph's stance where the loop vouches
            // for it (two pairs held); a view only one pair placed must fit what came before.
            match r.model_from_camera.try_inverse() {
                Some(refined) if r.converged => {
                    if is_polish(&(refined * initial), &centre) {
                        camera_from_model[vi] = Some(refined);
                    }
                }
                _ if held_pairs[vi] >= 2 => {}
                _ => {
                    rep.fused = false;
                    rep.problem = format!(
                        "only one pair placed it, and it does not fit the surface of the views \
                         before it (RMS {:.1} mm, {:.0}% of its points matched)",
                        r.rms_mm,
                        r.inlier_fraction * 100.0
                    );
                    camera_from_model[vi] = None;
                    continue;
                }
            }
        }
        let mut cam = camera_from_model[vi].expect("kept above");
        let mut poses = Vec::new();
        if !arm_rig.arms.is_empty() {
            let (points, normals) = &subjects.maps[vi];
            let depth = &views[vi].fused.depth;
            let mask = &subjects.masks[vi];
            if let Some(mut av) = arms::ArmView::new(&arm_rig, cam, depth, mask, points, normals) {
                if integrated > 0 {
                    progress(&format!("posing view {vi}'s arms"));
                    let before: Vec<&arms::ArmView> = arm_views.iter().flatten().collect();
                    arms::pose_arms(&arm_rig, &mut av, &before, k);
                    // note: arms that drifted pull the rigid fit after them (M1 with 10 degrees
                    // of drift: view 2 turned 2 degrees too far); with them brought back to the
                    // first stance the trunk is fitted again, and the arms posed from there.
                    for _ in 0..ARM_ROUNDS {
                        if av.poses.iter().all(|p| p.is_straight()) {
                            break;
                        }
                        let initial = cam.try_inverse().unwrap_or_else(Matrix4::identity);
                        let (up, un) = arm_rig.unwarp_maps(&subjects.maps[vi], &initial, &av.poses);
                        let r = register(
                            &up,
                            &un,
                            k.width as usize,
                            k,
                            &volume,
                            &initial,
                            &options.icp,
                        );
                        if let (true, Some(refined)) =
                            (r.converged, r.model_from_camera.try_inverse())
                            && is_polish(&(refined * initial), &centre)
                        {
                            cam = refined;
                            camera_from_model[vi] = Some(cam);
                            reports[vi].icp_rms_mm = r.rms_mm;
                            reports[vi].inlier_fraction = r.inlier_fraction;
                            if let Some(again) =
                                arms::ArmView::new(&arm_rig, cam, depth, mask, points, normals)
                            {
                                av = again;
                                arms::pose_arms(&arm_rig, &mut av, &before, k);
                            }
                        }
                    }
                }
                poses = av.poses.clone();
                reports[vi].arm_poses = av.poses.clone();
                arm_views[vi] = Some(av);
            }
        }
        progress(&format!("integrating view {vi}"));
        let arm_warp = arms::ArmWarp::new(&arm_rig, &poses);
        let warp = |x: &Point3<f32>| arm_warp.apply(x);
        volume.integrate_warped(
            &subjects.surface_depth[vi],
            &views[vi].fused.depth,
            k,
            &cam,
            if arm_warp.is_empty() {
                None
            } else {
                Some(&warp)
            },
        );
        integrated += 1;
    }
    // Turns and steps from the final stances: rel = view k's stance in the model frame.
    let origin = Point3::origin();
    let mut previous = 0.0f32;
    for (rep, cam) in reports.iter_mut().zip(&camera_from_model) {
        let Some(cam) = cam else { continue };
        let rel = model_from_camera0 * cam;
        let turn = rel[(0, 2)].atan2(rel[(0, 0)]).to_degrees();
        let turn = if turn < -1.0 { turn + 360.0 } else { turn };
        let moved = rel.transform_point(&origin);
        rep.turn_deg = turn;
        rep.turn_from_previous_deg = turn - previous;
        rep.step_mm = [moved.x, moved.z];
        previous = turn;
    }
    let cams = camera_from_model
        .iter()
        .map(|c| c.unwrap_or_else(Matrix4::identity))
        .collect();
    Ok((volume, reports, cams))
}

/// The order views are polished and fused in: view 0, then each time the view turned least
/// from one already fused (ties to the lower index). note: a view turned 110 degrees from the
/// first shares a few per cent of its points with it; polished against that alone it stayed
/// 14 mm off (F1 with turn errors: 1.94 mm Chamfer). Polished after its other neighbour, it has
/// both to hold on to. Quarter turns keep the plain order 0, 1, 2, 3.
fn fusion_order(view_from_0: &[Option<Isometry3<f32>>]) -> Vec<usize> {
    let turn = |x: &Isometry3<f32>| x.rotation.angle().to_degrees();
    let mut order = vec![0];
    let mut left: Vec<usize> = (1..view_from_0.len())
        .filter(|&v| view_from_0[v].is_some())
        .collect();
    while !left.is_empty() {
        let gap = |v: usize| -> f32 {
            order
                .iter()
                .filter_map(|&o| Some((view_from_0[o]?, view_from_0[v]?)))
                .map(|(a, b)| turn(&(b * a.inverse())))
                .fold(f32::INFINITY, f32::min)
        };
        let (i, _) = left.iter().enumerate().map(|(i, &v)| (i, gap(v))).fold(
            (0, f32::INFINITY),
            |best, c| {
                if c.1 < best.1 - 1e-3 { c } else { best }
            },
        );
        order.push(left.remove(i));
    }
    order
}

/// The volume: every registered view's subject in the model frame, with a margin, from just
/// below the floor.
fn volume_bounds(
    subjects: &Subjects,
    camera_from_model: &[Option<Matrix4<f32>>],
    k: &Intrinsics,
) -> Result<(Point3<f32>, Point3<f32>)> {
    let (mut lo, mut hi) = (
        Point3::new(f32::INFINITY, f32::INFINITY, f32::INFINITY),
        Point3::new(f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY),
    );
    for (vi, cam) in camera_from_model.iter().enumerate() {
        let Some(m) = cam.and_then(|c| c.try_inverse()) else {
            continue;
        };
        for p in masked_points(&subjects.surface_depth[vi], &subjects.masks[vi], k) {
            let q = m.transform_point(&p);
            lo = lo.inf(&q);
            hi = hi.sup(&q);
        }
    }
    if !lo.x.is_finite() {
        bail!("view0: no subject pixels");
    }
    let height = hi.y.max(100.0);
    let m = VOLUME_MARGIN_MM;
    let (mut lo, mut hi) = (
        Point3::new(lo.x - m, -BELOW_FLOOR_MM, lo.z - m),
        Point3::new(hi.x + m, height + m, hi.z + m),
    );
    if camera_from_model.iter().flatten().count() < 3 {
        let reach = UNSEEN_DEPTH_MM.max(0.25 * height);
        lo.z = lo.z.min(-reach);
        hi.z = hi.z.max(reach);
    }
    Ok((lo, hi))
}

/// A view left out fails the scan unless the options allow it: a surface closed from fewer views
/// than were filmed is not the person.
fn check_views(
    reports: &mut [ViewReport],
    options: &ScanOptions,
    warnings: &mut Vec<String>,
) -> Result<()> {
    let missing: Vec<String> = reports
        .iter()
        .filter(|r| !r.fused)
        .map(|r| format!("view{} did not register: {}", r.view, r.problem))
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    if options.allow_missing_views {
        for m in missing {
            warnings.push(format!("{m}; left out of the surface"));
        }
        return Ok(());
    }
    bail!(
        "{} (--allow-missing-views closes the surface from the other views)",
        missing.join("; ")
    )
}

/// Moves the surface so the avatar frame's origin lies on the floor below the middle of the
/// hips; returns the shift and the surface's height.
fn centre_on_hips(mesh: &mut Mesh) -> Result<(Vector3<f32>, f32)> {
    let b = mesh.bounds().context("empty surface")?;
    let h = b.max.y;
    let slice: Vec<&Point3<f32>> = mesh
        .positions
        .iter()
        .filter(|p| p.y > HIP_SLICE.0 * h && p.y < HIP_SLICE.1 * h)
        .collect();
    let c = slice.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / slice.len().max(1) as f32;
    let shift = Vector3::new(c.x, 0.0, c.z);
    for p in &mut mesh.positions {
        *p -= shift;
    }
    mesh.normals = None;
    mesh.compute_normals();
    Ok((shift, h))
}

fn masked_depth(d: &DepthFrame, mask: &[bool]) -> DepthFrame {
    let mut out = d.clone();
    for (v, m) in out.mm.iter_mut().zip(mask) {
        if !m {
            *v = 0.0;
        }
    }
    out
}

fn masked_points(d: &DepthFrame, mask: &[bool], k: &Intrinsics) -> Vec<Point3<f32>> {
    let w = d.width as usize;
    (0..d.mm.len())
        .filter(|&i| mask[i] && d.mm[i] > 0.0)
        .map(|i| k.backproject((i % w) as f32, (i / w) as f32, d.mm[i]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A polish turns a view about its subject, 2.5 m out: 3 degrees there is a polish (the
    /// camera frame's origin moves 130 mm), a 60 mm step is not, nor is a 6-degree turn.
    #[test]
    fn a_polish_is_measured_at_the_subject() {
        let centre = Point3::new(0.0, 0.0, 2500.0);
        let about_subject = |deg: f32| {
            let r = Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians());
            let t = centre.coords - r * centre.coords;
            let mut m = r.to_homogeneous();
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
            m
        };
        assert!(about_subject(3.0).fixed_view::<3, 1>(0, 3).norm() > 100.0);
        assert!(is_polish(&about_subject(3.0), &centre));
        assert!(!is_polish(&about_subject(6.0), &centre));
        let step = Matrix4::new_translation(&Vector3::new(60.0, 0.0, 0.0));
        assert!(!is_polish(&step, &centre));
    }

    /// A T-posed stick person 1700 mm tall standing on the floor y = 0, 2 m from the camera:
    /// a trunk and legs 100 mm either side of its axis, arms along x at 1400 mm out to 800 mm.
    fn t_pose_maps() -> fuse::VertexNormalMaps {
        let mut points = Vec::new();
        for h in (0..=1700).step_by(20) {
            for x in [-100.0, 100.0] {
                points.push(Some(Point3::new(x, h as f32, 2000.0)));
            }
        }
        for x in (300..=800).step_by(20) {
            for s in [-1.0, 1.0] {
                points.push(Some(Point3::new(s * x as f32, 1400.0, 2000.0)));
            }
        }
        points.push(None);
        let normals = points.iter().map(|p| p.map(|_| -Vector3::z())).collect();
        (points, normals)
    }

    #[test]
    fn the_pairs_see_the_trunk_without_the_arms() {
        let floor = segment::Plane {
            normal: Vector3::y(),
            offset: 0.0,
        };
        let maps = t_pose_maps();
        let (points, normals) = trunk_only(&maps, &floor);
        for ((before, after), n) in maps.0.iter().zip(&points).zip(&normals) {
            let Some(p) = before else {
                assert!(after.is_none() && n.is_none());
                continue;
            };
            // The arms start 300 mm out, past 0.15 of the height (255 mm) from the axis.
            let arm = p.x.abs() >= 300.0;
            assert_eq!(after.is_none(), arm, "{p}");
            assert_eq!(n.is_none(), arm, "{p}");
        }
        // Without the hips in view there is no axis to measure from: nothing is dropped.
        let high: Vec<Option<Point3<f32>>> =
            maps.0.iter().map(|p| p.filter(|p| p.y > 1100.0)).collect();
        let n = vec![None; high.len()];
        assert_eq!(trunk_only(&(high.clone(), n), &floor).0, high);
    }
}
