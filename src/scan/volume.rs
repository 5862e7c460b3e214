//! Steps 3-4: the registered views fused into one TSDF volume in an order that polishes each
//! view against those before it, the volume's bounds, and the checks of the views that went in.

use super::*;

/// Step 3-4d: the volume around every registered view's subject, and each view, refined against
/// the views before it, integrated into it. Returns the volume, the view reports
/// and each view's camera_from_model.
#[allow(clippy::type_complexity)]
pub(super) fn fuse_registered(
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
    let held_pairs = held_pair_counts(graph, views.len());
    let mut camera_from_model: Vec<Option<Matrix4<f32>>> = graph
        .view_from_0
        .iter()
        .map(|s| s.map(|x| x.to_homogeneous() * camera0_from_model))
        .collect();
    let (lo, hi) = volume_bounds(subjects, &camera_from_model, k)?;
    let mut reports = initial_reports(views, subjects, &camera_from_model);
    // note: each view is polished against the views before it fused (KinectFusion's growing
    // model, from the pose graph's stance rather than the nominal turn), not against all
    // the others: measured on M1 (30 frames a view), polishing against the other three left
    // 1.31 mm Chamfer mean (1.33 after three rounds), against the ones before 1.04. All of the
    // ICP's levels run, the 80 mm one too: from the graph's stance of a view turned 103 degrees
    // the finer two alone stopped on a fit 17 mm off (F1 with turn errors: 1.44 mm, 1.00 with
    // every level).
    let mut volume = tsdf::Tsdf::new(lo, hi, options.voxel_mm, options.truncation_mm);
    let mut integrated = 0usize;
    let arm_rig = if options.pose_arms {
        find_arm_rig(subjects, &camera_from_model, k)
    } else {
        arms::Arms::default()
    };
    let mut arm_views: Vec<Option<arms::ArmView>> = (0..views.len()).map(|_| None).collect();
    for vi in fusion_order(&graph.view_from_0) {
        let Some(cam) = camera_from_model[vi] else {
            continue;
        };
        let centre = subject_centre(&subjects.maps[vi]);
        if integrated > 0 {
            progress(&format!("refining view {vi}"));
            let polish = polish_view(vi, cam, subjects, &volume, k, options);
            match judge_polish(&polish, held_pairs[vi], &centre, &mut reports[vi]) {
                Judged::Moved(refined) => camera_from_model[vi] = Some(refined),
                Judged::Kept => {}
                Judged::Dropped => {
                    camera_from_model[vi] = None;
                    continue;
                }
            }
        }
        let mut cam = camera_from_model[vi].expect("kept above");
        let mut poses = Vec::new();
        if !arm_rig.arms.is_empty() {
            let seen = ViewArms {
                rig: &arm_rig,
                view: &views[vi],
                subjects,
                vi,
            };
            if let Some(av) = seen.pose(
                &mut cam,
                integrated > 0,
                &arm_views,
                &volume,
                k,
                options,
                &centre,
                &mut reports[vi],
                progress,
            ) {
                camera_from_model[vi] = Some(cam);
                poses = av.poses.clone();
                reports[vi].arm_poses = av.poses.clone();
                arm_views[vi] = Some(av);
            }
        }
        progress(&format!("integrating view {vi}"));
        let arm_warp = arms::ArmWarp::new(&arm_rig, &poses);
        integrate_view(
            &mut volume,
            &views[vi],
            &subjects.surface_depth[vi],
            k,
            &cam,
            &arm_warp,
        );
        integrated += 1;
    }
    report_stances(&mut reports, &camera_from_model, &model_from_camera0);
    let cams = camera_from_model
        .iter()
        .map(|c| c.unwrap_or_else(Matrix4::identity))
        .collect();
    Ok((volume, reports, cams))
}

/// How many of the pose graph's pairs that were kept each view is in: a polish that moves a view
/// held by no pair has nothing to be checked against.
fn held_pair_counts(graph: &posegraph::Solved, views: usize) -> Vec<usize> {
    let mut held = vec![0usize; views];
    for p in graph.residuals.iter().filter(|p| !p.dropped) {
        held[p.a] += 1;
        held[p.b] += 1;
    }
    held
}

/// One view's subject integrated into the volume through its camera; where its arms were posed,
/// each voxel is looked up through the warp of the first stance into this view's arm poses, so
/// the arms land where the first view's are rather than beside them.
fn integrate_view(
    volume: &mut tsdf::Tsdf,
    view: &View,
    surface_depth: &DepthFrame,
    k: &Intrinsics,
    camera_from_model: &Matrix4<f32>,
    arm_warp: &arms::ArmWarp,
) {
    let warp = |x: &Point3<f32>| arm_warp.apply(x);
    volume.integrate_warped(
        surface_depth,
        &view.fused.depth,
        k,
        camera_from_model,
        if arm_warp.is_empty() {
            None
        } else {
            Some(&warp)
        },
    );
}

/// What a view's polish against the views fused before it decides.
enum Judged {
    /// The refined camera_from_model replaces the graph's.
    Moved(Matrix4<f32>),
    /// The graph's stance stays.
    Kept,
    /// The view is left out of the fusion (its report says why).
    Dropped,
}

/// Records the polish in the view's report and judges it. A refinement that does not converge
/// (a view turned far from those before it shares little with them) leaves the pose graph's
/// stance where the loop vouches for it (two pairs held); a view only one pair placed must
/// fit what came before.
fn judge_polish(
    polish: &Polish,
    held_pairs: usize,
    centre: &Point3<f32>,
    rep: &mut ViewReport,
) -> Judged {
    rep.icp_rms_mm = polish.rms_mm;
    rep.inlier_fraction = polish.inlier_fraction;
    rep.converged = polish.converged;
    match polish.refined {
        Some(refined) if polish.converged => {
            if is_polish(&(refined * polish.initial), centre) {
                Judged::Moved(refined)
            } else {
                Judged::Kept
            }
        }
        _ if held_pairs >= 2 => Judged::Kept,
        _ => {
            rep.fused = false;
            rep.problem = format!(
                "only one pair placed it, and it does not fit the surface of the views before \
                 it (RMS {:.1} mm, {:.0}% of its points matched)",
                polish.rms_mm,
                polish.inlier_fraction * 100.0
            );
            Judged::Dropped
        }
    }
}

/// Every view's report before fusion: a view the pose graph could not place is not fused, and
/// says why.
fn initial_reports(
    views: &[View],
    subjects: &Subjects,
    camera_from_model: &[Option<Matrix4<f32>>],
) -> Vec<ViewReport> {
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
    for (rep, cam) in reports.iter_mut().zip(camera_from_model) {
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
    reports
}

/// The arms, found on every view's points in its rigid stance: near the shoulders, where they
/// are looked for, a drift moves them little, and the front and back views together put the
/// shoulder in the arm's middle rather than on its front.
fn find_arm_rig(
    subjects: &Subjects,
    camera_from_model: &[Option<Matrix4<f32>>],
    k: &Intrinsics,
) -> arms::Arms {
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
}

/// The mean of a view's subject points (camera frame): what a polish may not move far.
fn subject_centre(maps: &fuse::VertexNormalMaps) -> Point3<f32> {
    let (sum, n) = maps
        .0
        .iter()
        .flatten()
        .fold((Vector3::zeros(), 0usize), |(s, n), p| {
            (s + p.coords, n + 1)
        });
    Point3::from(sum / n.max(1) as f32)
}

/// One view's ICP against the volume fused so far, from its stance `cam`.
struct Polish {
    initial: Matrix4<f32>,
    /// camera_from_model after the ICP (`None`: degenerate).
    refined: Option<Matrix4<f32>>,
    converged: bool,
    rms_mm: f32,
    inlier_fraction: f32,
}

/// View `vi` registered against the volume of the views before it. note: with the arms posed
/// apart, the trunk alone is polished here (as in the pairs); the arms are posed against the
/// volume afterwards.
fn polish_view(
    vi: usize,
    cam: Matrix4<f32>,
    subjects: &Subjects,
    volume: &tsdf::Tsdf,
    k: &Intrinsics,
    options: &ScanOptions,
) -> Polish {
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
        volume,
        &initial,
        &options.icp,
    );
    Polish {
        initial,
        refined: r.model_from_camera.try_inverse(),
        converged: r.converged,
        rms_mm: r.rms_mm,
        inlier_fraction: r.inlier_fraction,
    }
}

/// One view's arms as the fusion poses them.
struct ViewArms<'a> {
    rig: &'a arms::Arms,
    view: &'a View,
    subjects: &'a Subjects,
    vi: usize,
}

impl<'a> ViewArms<'a> {
    /// The view's arms posed against the views before it (none before the first view: its arms
    /// are the straight reference). `cam` may be refitted on the way. `None` where the view
    /// shows no arm to pose.
    #[allow(clippy::too_many_arguments)]
    fn pose(
        &self,
        cam: &mut Matrix4<f32>,
        after_first: bool,
        arm_views: &[Option<arms::ArmView<'a>>],
        volume: &tsdf::Tsdf,
        k: &Intrinsics,
        options: &ScanOptions,
        centre: &Point3<f32>,
        report: &mut ViewReport,
        progress: &dyn Fn(&str),
    ) -> Option<arms::ArmView<'a>> {
        let vi = self.vi;
        let (view, subjects): (&'a View, &'a Subjects) = (self.view, self.subjects);
        let maps = &subjects.maps[vi];
        let (points, normals) = maps;
        let depth = &view.fused.depth;
        let mask = &subjects.masks[vi];
        let mut av = arms::ArmView::new(self.rig, *cam, depth, mask, points, normals)?;
        if !after_first {
            return Some(av);
        }
        progress(&format!("posing view {vi}'s arms"));
        let before: Vec<&arms::ArmView> = arm_views.iter().flatten().collect();
        arms::pose_arms(self.rig, &mut av, &before, k);
        // note: arms that drifted pull the rigid fit after them (M1 with 10 degrees of drift:
        // view 2 turned 2 degrees too far); with them brought back to the first stance the
        // trunk is fitted again, and the arms posed from there.
        for _ in 0..ARM_ROUNDS {
            if av.poses.iter().all(|p| p.is_straight()) {
                break;
            }
            let initial = cam.try_inverse().unwrap_or_else(Matrix4::identity);
            let (up, un) = self.rig.unwarp_maps(maps, &initial, &av.poses);
            let r = register(
                &up,
                &un,
                k.width as usize,
                k,
                volume,
                &initial,
                &options.icp,
            );
            if let (true, Some(refined)) = (r.converged, r.model_from_camera.try_inverse())
                && is_polish(&(refined * initial), centre)
            {
                *cam = refined;
                report.icp_rms_mm = r.rms_mm;
                report.inlier_fraction = r.inlier_fraction;
                if let Some(again) =
                    arms::ArmView::new(self.rig, *cam, depth, mask, points, normals)
                {
                    av = again;
                    arms::pose_arms(self.rig, &mut av, &before, k);
                }
            }
        }
        Some(av)
    }
}

/// Turns and steps from the final stances: each view's stance in the model frame, turned
/// about +Y from view 0 and stepped on the floor.
fn report_stances(
    reports: &mut [ViewReport],
    camera_from_model: &[Option<Matrix4<f32>>],
    model_from_camera0: &Matrix4<f32>,
) {
    let origin = Point3::origin();
    let mut previous = 0.0f32;
    for (rep, cam) in reports.iter_mut().zip(camera_from_model) {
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
}

/// The order views are polished and fused in: view 0, then each time the view turned least
/// from one already fused (ties to the lower index). note: a view turned 110 degrees from the
/// first shares a few per cent of its points with it; polished against that alone it stayed
/// 14 mm off (F1 with turn errors: 1.94 mm Chamfer). Polished after its other neighbour, it has
/// both to hold on to. Quarter turns keep the plain order 0, 1, 2, 3.
pub(super) fn fusion_order(view_from_0: &[Option<Isometry3<f32>>]) -> Vec<usize> {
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
pub(super) fn volume_bounds(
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
pub(super) fn check_views(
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
pub(super) fn centre_on_hips(mesh: &mut Mesh) -> Result<(Vector3<f32>, f32)> {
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

pub(super) fn masked_depth(d: &DepthFrame, mask: &[bool]) -> DepthFrame {
    let mut out = d.clone();
    for (v, m) in out.mm.iter_mut().zip(mask) {
        if !m {
            *v = 0.0;
        }
    }
    out
}

pub(super) fn masked_points(d: &DepthFrame, mask: &[bool], k: &Intrinsics) -> Vec<Point3<f32>> {
    let w = d.width as usize;
    (0..d.mm.len())
        .filter(|&i| mask[i] && d.mm[i] > 0.0)
        .map(|i| k.backproject((i % w) as f32, (i / w) as f32, d.mm[i]))
        .collect()
}
