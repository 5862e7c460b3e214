//! `avatar scan`: four T-pose views of a person into one watertight, coloured surface in the
//! avatar frame. The steps are separate, testable functions, as Open3D separates integrate /
//! register / extract: `fuse` (per-view robust averaging), `segment` (floor and subject),
//! `tsdf` (integration and raycasting), `register` (projective point-to-plane ICP), `surface`
//! (screened-Poisson-style closure and extraction), `color`.

pub mod color;
pub mod fuse;
pub mod register;
pub mod segment;
pub mod surface;
pub mod tsdf;

use crate::geom::Intrinsics;
use crate::io::sequence::ScanFolder;
use crate::mesh::Mesh;
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Matrix4, Point3, Rotation3, Vector3};
use register::{IcpCriteria, register};
use std::time::Instant;

/// Knobs of the scanner, with the defaults the CLI prints back.
#[derive(Debug, Clone)]
pub struct ScanOptions {
    pub voxel_mm: f32,
    pub truncation_mm: f32,
    /// Nominal turn between views (degrees); both directions are tried.
    pub turn_deg: f32,
    pub icp: IcpCriteria,
    pub surface: surface::SurfaceOptions,
    /// Simplify the extracted surface to at most this many triangles (quadric edge collapse).
    pub max_triangles: Option<usize>,
}

impl Default for ScanOptions {
    fn default() -> Self {
        ScanOptions {
            voxel_mm: 5.0,
            truncation_mm: 20.0,
            turn_deg: 90.0,
            icp: IcpCriteria::default(),
            surface: surface::SurfaceOptions::default(),
            max_triangles: None,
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
    pub icp_rms_mm: f32,
    pub inlier_fraction: f32,
    pub converged: bool,
    pub fused: bool,
    /// Fraction of the subject's pixels whose readings spread more than the sensor explains.
    pub moving_fraction: f32,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct ScanReport {
    /// Row-major 4x4 (mm): avatar frame to the view-0 camera frame.
    pub avatar_to_view0_camera: [f32; 16],
    pub views: Vec<ViewReport>,
    pub voxel_mm: f32,
    pub truncation_mm: f32,
    pub triangles: usize,
    pub vertices: usize,
    pub height_mm: f32,
    pub timings_s: std::collections::BTreeMap<String, f64>,
    pub warnings: Vec<String>,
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

    // 1. Fuse each view's frames.
    progress("fusing frames");
    let t = Instant::now();
    let mut fused = Vec::new();
    let mut colours = Vec::new();
    for (vi, view) in scan.views.iter().enumerate() {
        // Depth of every frame (decoded in parallel); colour only from the first, which is all
        // the colouring step uses.
        use rayon::prelude::*;
        let unit = scan.calibration.depth_unit_mm;
        let read: Vec<Result<crate::io::depth::DepthFrame>> = (0..view.len())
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
        let fv = fuse::fuse_frames(&frames).with_context(|| format!("{}", view.dir().display()))?;
        // Colour through its own camera (or at another size) is carried onto the depth
        // pixels once, through the fused depth: the colouring step reads both on one grid.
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
            map.color_in_depth_grid(&fv.depth, &c)
        });
        fused.push(fv);
        colours.push(colour);
    }
    timings.insert("fuse".into(), t.elapsed().as_secs_f64());

    // 2. Floor and subject.
    progress("finding the floor and the subject");
    let t = Instant::now();
    let pts0: Vec<Point3<f32>> = (0..fused[0].depth.mm.len())
        .filter(|&i| fused[0].depth.mm[i] > 0.0)
        .map(|i| {
            k.backproject(
                (i % k.width as usize) as f32,
                (i / k.width as usize) as f32,
                fused[0].depth.mm[i],
            )
        })
        .collect();
    let floor = segment::fit_floor(&pts0).context("view0")?;
    let mut masks = Vec::new();
    for (vi, fv) in fused.iter().enumerate() {
        let m =
            segment::segment_subject(&fv.depth, &k, &floor).with_context(|| format!("view{vi}"))?;
        masks.push(m);
    }
    let mut moving = Vec::new();
    for (vi, (fv, m)) in fused.iter().zip(&masks).enumerate() {
        let (mut n, mut bad) = (0usize, 0usize);
        for ((&on, &z), &spread) in m.iter().zip(&fv.depth.mm).zip(&fv.spread_mm) {
            if on {
                n += 1;
                let sigma = 1.2 + 1.9 * (z / 1000.0 - 0.4).powi(2);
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
    timings.insert("segment".into(), t.elapsed().as_secs_f64());

    // The model frame: origin on the floor below the turn axis, +Y up, +Z towards the camera.
    let up = floor.normal;
    let subject0: Vec<Point3<f32>> = masked_points(&fused[0].depth, &masks[0], &k);
    let centroid =
        subject0.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / subject0.len().max(1) as f32;
    let estimate = estimate_axis(&fused, &masks, &k, &up, options.turn_deg);
    let axis_guess = estimate.map(|e| e.0).unwrap_or_else(|| {
        // One view only: the axis stands about a half torso depth behind the front surface.
        let mut depths: Vec<f32> = subject0.iter().map(|p| p.z).collect();
        depths.sort_by(|a, b| a.total_cmp(b));
        let front = depths.get(depths.len() / 4).copied().unwrap_or(centroid.z);
        Point3::new(centroid.x, centroid.y, front + 110.0)
    });
    let origin = axis_guess - up * floor.signed_distance(&axis_guess);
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
    let model_from_camera0 = camera0_from_model
        .try_inverse()
        .context("degenerate model frame")?;

    // 3. The volume around the subject.
    let sub_model: Vec<Point3<f32>> = subject0
        .iter()
        .map(|p| model_from_camera0.transform_point(p))
        .collect();
    let (mut lo, mut hi) = (
        Point3::new(f32::INFINITY, 0.0, 0.0),
        Point3::new(f32::NEG_INFINITY, 0.0, 0.0),
    );
    for p in &sub_model {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if sub_model.is_empty() {
        bail!("view0: no subject pixels");
    }
    let height = hi.y.max(100.0);
    // Depth: what views 0 and 2 say lies before and behind the axis, with a margin; without
    // them, a generous slab.
    let (front, back) = estimate
        .map(|e| (e.1 + 80.0, e.2 + 80.0))
        .unwrap_or((450.0f32.max(0.25 * height), 450.0f32.max(0.25 * height)));
    let lo = Point3::new(lo.x - 80.0, -30.0, -back);
    let hi = Point3::new(hi.x + 80.0, height + 80.0, front);
    let mut volume = tsdf::Tsdf::new(lo, hi, options.voxel_mm, options.truncation_mm);
    let t = Instant::now();
    progress("integrating view 0");
    let surface_depth = |vi: usize| masked_depth(&fused[vi].depth, &masks[vi]);
    volume.integrate(&surface_depth(0), &fused[0].depth, &k, &camera0_from_model);
    timings.insert("integrate".into(), t.elapsed().as_secs_f64());

    // 4. Register and integrate the other views.
    let mut reports = vec![ViewReport {
        view: 0,
        frames: fused[0].frames,
        turn_deg: 0.0,
        icp_rms_mm: 0.0,
        inlier_fraction: 1.0,
        converged: true,
        fused: true,
        moving_fraction: moving[0],
    }];
    let mut camera_from_model = vec![Some(camera0_from_model)];
    let t_reg = Instant::now();
    for vi in 1..fused.len() {
        progress(&format!("registering view {vi}"));
        let (points, normals) = fuse::vertex_normal_maps(&surface_depth(vi), &k);
        let mut best: Option<(register::IcpResult, f32)> = None;
        debug_assert!(!options.icp.pixel_step.is_empty());
        let dirs: &[f32] = if (vi as f32 * options.turn_deg).rem_euclid(360.0) == 180.0 {
            &[1.0]
        } else {
            &[1.0, -1.0]
        };
        // Both turn directions at the coarsest level; the better one goes on to the finer levels.
        let coarse = IcpCriteria {
            pixel_step: options.icp.pixel_step[..1].to_vec(),
            max_distance_mm: options.icp.max_distance_mm[..1].to_vec(),
            iterations: options.icp.iterations[..1].to_vec(),
            ..options.icp.clone()
        };
        let fine = IcpCriteria {
            pixel_step: options.icp.pixel_step[1..].to_vec(),
            max_distance_mm: options.icp.max_distance_mm[1..].to_vec(),
            iterations: options.icp.iterations[1..].to_vec(),
            ..options.icp.clone()
        };
        for &s in dirs {
            let nominal = s * vi as f32 * options.turn_deg;
            let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), nominal.to_radians())
                .to_homogeneous();
            let initial = (camera0_from_model * rot)
                .try_inverse()
                .unwrap_or_else(Matrix4::identity);
            let r = register(
                &points,
                &normals,
                k.width as usize,
                &k,
                &volume,
                &initial,
                &coarse,
            );
            let score = |r: &register::IcpResult| (r.inlier_fraction > 0.02, -r.rms_mm);
            if best.as_ref().is_none_or(|(b, _)| score(&r) > score(b)) {
                best = Some((r, nominal));
            }
        }
        let (coarse_result, _) = best.expect("at least one direction");
        let r = if fine.pixel_step.is_empty() {
            coarse_result
        } else {
            register(
                &points,
                &normals,
                k.width as usize,
                &k,
                &volume,
                &coarse_result.model_from_camera,
                &fine,
            )
        };
        // camera_k_from_model = camera0_from_model * R_y(turn): the turn is rel's rotation.
        let cam_k_from_model = r
            .model_from_camera
            .try_inverse()
            .unwrap_or_else(Matrix4::identity);
        let rel = model_from_camera0 * cam_k_from_model;
        let turn = rel[(0, 2)].atan2(rel[(0, 0)]).to_degrees();
        let turn = if turn < -1.0 { turn + 360.0 } else { turn };
        let mut rep = ViewReport {
            view: vi,
            frames: fused[vi].frames,
            turn_deg: turn,
            icp_rms_mm: r.rms_mm,
            inlier_fraction: r.inlier_fraction,
            converged: r.converged,
            fused: false,
            moving_fraction: moving[vi],
        };
        if r.converged {
            progress(&format!("integrating view {vi}"));
            volume.integrate(&surface_depth(vi), &fused[vi].depth, &k, &cam_k_from_model);
            rep.fused = true;
            camera_from_model.push(Some(cam_k_from_model));
        } else {
            warnings.push(format!(
                "view{vi} did not register (RMS {:.1} mm, {:.0}% of its points matched): left out of the surface",
                r.rms_mm,
                r.inlier_fraction * 100.0
            ));
            camera_from_model.push(None);
        }
        reports.push(rep);
    }
    timings.insert("register".into(), t_reg.elapsed().as_secs_f64());

    // 5. Surface.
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

    // The avatar frame: origin on the floor below the pelvis (the hips' slice centre).
    let b = mesh.bounds().context("empty surface")?;
    let h = b.max.y;
    let slice: Vec<&Point3<f32>> = mesh
        .positions
        .iter()
        .filter(|p| p.y > 0.48 * h && p.y < 0.56 * h)
        .collect();
    let c = slice.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / slice.len().max(1) as f32;
    let shift = Vector3::new(c.x, 0.0, c.z);
    for p in &mut mesh.positions {
        *p -= shift;
    }
    mesh.normals = None;
    mesh.compute_normals();

    // 6. Colour.
    progress("colouring");
    let t = Instant::now();
    let model_shift = Matrix4::new_translation(&shift);
    let views: Vec<color::ColourView> = camera_from_model
        .iter()
        .enumerate()
        .filter_map(|(vi, c)| {
            let cm = (*c)?;
            Some(color::ColourView {
                camera_from_model: cm * model_shift,
                color: colours[vi].as_ref()?,
                depth: &fused[vi].depth,
            })
        })
        .collect();
    let normals = mesh.normals.clone().unwrap_or_default();
    mesh.colors = Some(color::colour_vertices(
        &mesh.positions,
        &normals,
        &k,
        &views,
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

/// The turn axis from the first three views' extents. In camera terms with `x` horizontal and
/// `z` the horizontal depth: view 0 spans x in [a - right, a + left] and view 2 (half a turn)
/// [a - left, a + right], so the axis's x is the mean of their centres; view 0's nearest point
/// lies `front` before the axis, view 2's `back` before it, and view 1 (a quarter turn) is
/// `front + back` wide, so the axis's depth is (near0 + near2 + width1) / 2.
fn estimate_axis(
    fused: &[fuse::FusedView],
    masks: &[Vec<bool>],
    k: &Intrinsics,
    up: &Vector3<f32>,
    turn_deg: f32,
) -> Option<(Point3<f32>, f32, f32)> {
    if fused.len() < 3 || (turn_deg - 90.0).abs() > 1e-3 {
        return None;
    }
    let x_dir = (Vector3::x() - up * up.dot(&Vector3::x())).normalize();
    let z_dir = x_dir.cross(up);
    let z_dir = if z_dir.z < 0.0 { -z_dir } else { z_dir };
    let stats = |vi: usize| -> Option<(f32, f32, f32, Vector3<f32>)> {
        let pts = masked_points(&fused[vi].depth, &masks[vi], k);
        if pts.len() < 100 {
            return None;
        }
        let mut xs: Vec<f32> = pts.iter().map(|p| p.coords.dot(&x_dir)).collect();
        let mut zs: Vec<f32> = pts.iter().map(|p| p.coords.dot(&z_dir)).collect();
        xs.sort_by(|a, b| a.total_cmp(b));
        zs.sort_by(|a, b| a.total_cmp(b));
        // Extremes matter (a toe tip is a few pixels): skip only a handful of stray readings.
        let skip = 10.min(pts.len() / 100);
        let mean = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / pts.len() as f32;
        Some((xs[skip], xs[xs.len() - 1 - skip], zs[skip], mean))
    };
    let (x0a, x0b, z0, mean0) = stats(0)?;
    let (x1a, x1b, _, _) = stats(1)?;
    let (x2a, x2b, z2, _) = stats(2)?;
    let ax = ((x0a + x0b) / 2.0 + (x2a + x2b) / 2.0) / 2.0;
    let az = (z0 + z2 + (x1b - x1a)) / 2.0;
    // Height along `up` does not matter (the axis is vertical): keep view 0's mean.
    let h = mean0.dot(up);
    let (front, back) = (az - z0, az - z2);
    if !(front > 0.0 && back > 0.0 && front < 2000.0 && back < 2000.0) {
        return None;
    }
    Some((Point3::from(x_dir * ax + z_dir * az + up * h), front, back))
}

fn masked_depth(d: &crate::io::depth::DepthFrame, mask: &[bool]) -> crate::io::depth::DepthFrame {
    let mut out = d.clone();
    for (v, m) in out.mm.iter_mut().zip(mask) {
        if !m {
            *v = 0.0;
        }
    }
    out
}

fn masked_points(
    d: &crate::io::depth::DepthFrame,
    mask: &[bool],
    k: &Intrinsics,
) -> Vec<Point3<f32>> {
    let w = d.width as usize;
    (0..d.mm.len())
        .filter(|&i| mask[i] && d.mm[i] > 0.0)
        .map(|i| k.backproject((i % w) as f32, (i / w) as f32, d.mm[i]))
        .collect()
}
