//! Step 4a-c and the model frame: each view registered against its neighbours (a global
//! guess, then pairwise ICP on the trunk), the views' stances from the pose graph, and the frame
//! the model is built in.

use super::*;

/// Step 4a-c: each view against the next (and the last against the first where the turns go
/// round), a global first guess then pairwise ICP, and every view's stance from all of them.
pub(super) fn register_pairs(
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
pub(super) const TRUNK_RADIUS: f32 = 0.15;
/// Heights (fractions of the height above the floor): the band whose middle gives the body's
/// axis (the hips: no arm reaches it in a T-pose), and the height above which points off the
/// trunk are the arms (below the armpits' 0.72, above the hands' reach of a relaxed drift).
pub(super) const AXIS_BAND: (f32, f32) = (0.45, 0.55);
pub(super) const ARMS_ABOVE: f32 = 0.6;

/// A view's vertex and normal maps without the arms: points above [`ARMS_ABOVE`] of the
/// subject's height further than [`TRUNK_RADIUS`] from the vertical line through the middle of
/// its hips. A view without a hip band (the subject cut off) is kept whole.
pub(super) fn trunk_only(
    maps: &fuse::VertexNormalMaps,
    floor: &segment::Plane,
) -> fuse::VertexNormalMaps {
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
pub(super) fn model_frame(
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
