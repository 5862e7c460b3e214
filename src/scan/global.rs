//! Step 4a: a first guess of how the subject stood in one view against another, found without
//! one: a person told to turn 90 degrees turns 80 or 110 and steps aside, far outside the few
//! centimetres and degrees a projective ICP converges from. Standing on the floor, the subject
//! can only have turned about the vertical and moved along the floor: three numbers, searched
//! exhaustively against what the other view saw, as a silhouette check would.

use crate::geom::Intrinsics;
use crate::io::depth::DepthFrame;
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rayon::prelude::*;

/// Turns the search covers on either side of the nominal one (degrees): people told to turn 90
/// turn anywhere in 60-120.
pub const TURN_SEARCH_DEG: f32 = 45.0;
/// How far along the floor the subject may have stepped from where the turn puts it (mm).
pub const STEP_SEARCH_MM: f32 = 300.0;
/// The coarse grid: turn and step spacing. The refinement then halves the cell twice.
const COARSE_TURN_DEG: f32 = 3.0;
const COARSE_STEP_MM: f32 = 40.0;
/// A sampled point within this many cells of the other view's depth agrees with it: wide enough
/// for a hypothesis half a cell off (a cell moves a point by the step and by the turn at arm's
/// length), narrow enough that a limb beside the right one does not.
const AGREE_CELLS: f32 = 1.5;
/// The middle of a body lies about this far behind the centre of its seen surface (half a
/// torso's depth): the search turns each view about that point, so the step left to search is
/// the person's and not the seen surface's swing about the turn axis.
const MIDDLE_BEHIND_SURFACE_MM: f32 = 110.0;
/// Points the search scores per view: enough for a body's silhouette, few enough for tens of
/// thousands of hypotheses.
const SAMPLES: usize = 400;

/// One view as the search sees it: the fused depth of the whole image (background included:
/// seen-through space is evidence) and a sample of the subject's points with their normals.
pub struct SearchView<'a> {
    pub depth: &'a DepthFrame,
    pub mask: &'a [bool],
    pub samples: Vec<(Point3<f32>, Vector3<f32>)>,
    /// Where the subject's middle is guessed to be: behind the mean of its seen points
    /// (camera frame, mm).
    pub centroid: Point3<f32>,
}

impl<'a> SearchView<'a> {
    /// `points`/`normals`: the subject's vertex and normal maps (`fuse::vertex_normal_maps` of
    /// its masked depth).
    pub fn new(
        depth: &'a DepthFrame,
        mask: &'a [bool],
        points: &[Option<Point3<f32>>],
        normals: &[Option<Vector3<f32>>],
    ) -> Option<SearchView<'a>> {
        let all: Vec<(Point3<f32>, Vector3<f32>)> = points
            .iter()
            .zip(normals)
            .enumerate()
            .filter(|(i, _)| mask[*i])
            .filter_map(|(_, (p, n))| Some(((*p)?, (*n)?)))
            .collect();
        if all.len() < 100 {
            return None;
        }
        let seen = all.iter().fold(Vector3::zeros(), |a, (p, _)| a + p.coords) / all.len() as f32;
        let centroid = Point3::from(seen + seen.normalize() * MIDDLE_BEHIND_SURFACE_MM);
        let stride = all.len().div_ceil(SAMPLES).max(1);
        let samples = all.into_iter().step_by(stride).collect();
        Some(SearchView {
            depth,
            mask,
            samples,
            centroid,
        })
    }
}

/// The best stance found: `b_from_a` maps the subject's points as view `a` saw them onto where
/// view `b` saw them (camera frame, mm).
#[derive(Debug, Clone, Copy)]
pub struct StanceGuess {
    pub b_from_a: Isometry3<f32>,
    pub turn_deg: f32,
    /// Agreement of both views' samples with the other's depth, less what the other saw
    /// through (per sample, at most 1).
    pub score: f32,
}

/// Searches turns of `direction * nominal_deg` +- `TURN_SEARCH_DEG` about `up` (`direction`
/// +1 or -1) and steps along the floor for the stance that best explains both views: coarse
/// grid, then two finer passes around the best cells.
pub fn search_stance(
    a: &SearchView,
    b: &SearchView,
    k: &Intrinsics,
    up: &Unit<Vector3<f32>>,
    nominal_deg: f32,
    direction: f32,
) -> Option<StanceGuess> {
    let (e1, e2) = floor_axes(up);
    // Both stand on the floor: the step has no vertical part, so b's centre is taken at a's
    // height.
    let cb = b.centroid - up.into_inner() * up.dot(&(b.centroid - a.centroid));
    let hypothesis = |turn_deg: f32, s1: f32, s2: f32| -> Isometry3<f32> {
        let r = UnitQuaternion::from_axis_angle(up, turn_deg.to_radians());
        let t = cb.coords + e1 * s1 + e2 * s2 - r * a.centroid.coords;
        Isometry3::from_parts(Translation3::from(t), r)
    };
    let score = |m: &Isometry3<f32>, band_mm: f32| agreement(a, b, k, m, band_mm);

    let mut turns = Vec::new();
    let steps = (TURN_SEARCH_DEG / COARSE_TURN_DEG).round() as i32;
    for i in -steps..=steps {
        turns.push(direction * nominal_deg + i as f32 * COARSE_TURN_DEG);
    }
    let n = (STEP_SEARCH_MM / COARSE_STEP_MM).round() as i32;
    let cells: Vec<(f32, f32, f32)> = turns
        .iter()
        .flat_map(|&t| {
            (-n..=n).flat_map(move |i| {
                (-n..=n).map(move |j| (t, i as f32 * COARSE_STEP_MM, j as f32 * COARSE_STEP_MM))
            })
        })
        .collect();
    let mut scored: Vec<((f32, f32, f32), f32)> = cells
        .par_iter()
        .map(|&(t, s1, s2)| {
            let band = AGREE_CELLS * COARSE_STEP_MM;
            ((t, s1, s2), score(&hypothesis(t, s1, s2), band))
        })
        .collect();
    scored.sort_by(|x, y| y.1.total_cmp(&x.1));
    // note: the best few distinct cells go on, not only the best one: on a coarse grid a
    // wrong turn can edge out the right one by a sample or two.
    let mut seeds: Vec<(f32, f32, f32)> = Vec::new();
    for &(c, _) in &scored {
        if seeds.len() == 4 {
            break;
        }
        let far = seeds.iter().all(|s| {
            (s.0 - c.0).abs() > 2.0 * COARSE_TURN_DEG
                || (s.1 - c.1).hypot(s.2 - c.2) > 2.0 * COARSE_STEP_MM
        });
        if far {
            seeds.push(c);
        }
    }
    let mut best: Option<((f32, f32, f32), f32)> = None;
    for seed in seeds {
        let (mut c, mut cell_deg, mut cell_mm) = (seed, COARSE_TURN_DEG, COARSE_STEP_MM);
        let mut s_best = f32::NEG_INFINITY;
        for _ in 0..2 {
            cell_deg /= 2.0;
            cell_mm /= 2.0;
            let local: Vec<(f32, f32, f32)> = (-2..=2)
                .flat_map(|i| {
                    (-2..=2).flat_map(move |j| {
                        (-2..=2).map(move |l| {
                            (
                                c.0 + i as f32 * cell_deg,
                                c.1 + j as f32 * cell_mm,
                                c.2 + l as f32 * cell_mm,
                            )
                        })
                    })
                })
                .collect();
            let (bc, bs) = local
                .par_iter()
                .map(|&h| (h, score(&hypothesis(h.0, h.1, h.2), AGREE_CELLS * cell_mm)))
                .max_by(|x, y| x.1.total_cmp(&y.1))?;
            c = bc;
            s_best = bs;
        }
        if best.is_none_or(|(_, s)| s_best > s) {
            best = Some((c, s_best));
        }
    }
    let ((t, s1, s2), s) = best?;
    Some(StanceGuess {
        b_from_a: hypothesis(t, s1, s2),
        turn_deg: t,
        score: s,
    })
}

/// How well both views agree under `b_from_a` (as the search scores it, with a band of
/// `band_mm`): the pose graph's measure of a pairwise result, since ICP can settle with most
/// points matched on a wrong fit of flat faces that the other view saw through.
pub fn agreement(
    a: &SearchView,
    b: &SearchView,
    k: &Intrinsics,
    b_from_a: &Isometry3<f32>,
    band_mm: f32,
) -> f32 {
    (view_agreement(&a.samples, b_from_a, b, k, band_mm)
        + view_agreement(&b.samples, &b_from_a.inverse(), a, k, band_mm))
        / 2.0
}

/// One camera-frame point `q` (outward normal `n`) against a view's depth: +1 (tapering with
/// distance) on the view's subject within `band_mm` of its reading and facing the camera, -1
/// where the view saw through it (its reading lies more than `free_mm` beyond), 0 where it
/// could be hidden, has no reading or falls outside the image.
pub fn point_agreement(
    q: &Point3<f32>,
    n: &Vector3<f32>,
    depth: &DepthFrame,
    mask: &[bool],
    k: &Intrinsics,
    band_mm: f32,
    free_mm: f32,
) -> f32 {
    if q.z <= 0.0 {
        return 0.0;
    }
    let (w, h) = (depth.width as i64, depth.height as i64);
    let u = (k.fx * q.x as f64 / q.z as f64 + k.cx).round() as i64;
    let v = (k.fy * q.y as f64 / q.z as f64 + k.cy).round() as i64;
    if u < 0 || v < 0 || u >= w || v >= h {
        return 0.0;
    }
    let i = (v * w + u) as usize;
    let seen = depth.mm[i];
    if seen <= 0.0 {
        return 0.0;
    }
    let r = q.z - seen;
    if r < -free_mm {
        -1.0
    } else if r.abs() <= band_mm && mask[i] && n.dot(&q.coords) < 0.0 {
        let x = r / band_mm;
        1.0 - x * x
    } else {
        0.0
    }
}

/// Two horizontal unit axes orthogonal to `up`.
pub fn floor_axes(up: &Unit<Vector3<f32>>) -> (Vector3<f32>, Vector3<f32>) {
    let x = Vector3::x() - up.into_inner() * up.dot(&Vector3::x());
    let e1 = if x.norm() > 0.1 {
        x.normalize()
    } else {
        (Vector3::z() - up.into_inner() * up.dot(&Vector3::z())).normalize()
    };
    (e1, up.cross(&e1))
}

/// How well `samples` moved by `m` agree with what `other` saw: +1 (tapering with distance) for
/// a sample facing the camera on the other view's subject within `band_mm` of its depth, -1 for
/// one the other view saw through (its reading lies beyond it), 0 where it could be hidden or
/// fell outside the image; averaged over the samples.
fn view_agreement(
    samples: &[(Point3<f32>, Vector3<f32>)],
    m: &Isometry3<f32>,
    other: &SearchView,
    k: &Intrinsics,
    band_mm: f32,
) -> f32 {
    let mut sum = 0.0f32;
    for (p, n) in samples {
        sum += point_agreement(
            &(m * p),
            &(m * n),
            other.depth,
            other.mask,
            k,
            band_mm,
            band_mm,
        );
    }
    sum / samples.len().max(1) as f32
}
