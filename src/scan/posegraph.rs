//! Step 4c: every view's stance from all the pairwise registrations at once (a pose graph, as
//! Open3D's multiway registration): chaining the views one after another lets each turn's error
//! pile up onto the last view, which then meets the first one doubled; with the loop from the
//! last view back to the first in the graph, that error is spread over every turn, and a
//! pairwise result that does not fit the others shows up and is dropped.

use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Translation3, UnitQuaternion, Vector6};

/// One pairwise measurement: `b_from_a` maps view `a`'s subject onto view `b`'s.
#[derive(Debug, Clone)]
pub struct Edge {
    pub a: usize,
    pub b: usize,
    pub b_from_a: Isometry3<f32>,
    /// 6x6 information (rotation first, then translation; left increments in `b`'s frame).
    pub information: Matrix6<f64>,
    /// How well the pair agreed (e.g. the fraction of points matched): when the loop does not
    /// close, the weakest edge goes.
    pub quality: f32,
}

/// How far an edge's measurement sits from the solved stances.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct EdgeResidual {
    pub a: usize,
    pub b: usize,
    pub rotation_deg: f32,
    pub translation_mm: f32,
    /// Left out: it did not fit the other edges.
    pub dropped: bool,
}

/// An edge off the others by more than either is wrong, not noisy: a pairwise registration that
/// converged is good to a degree and a centimetre.
pub const MAX_EDGE_ROTATION_DEG: f32 = 4.0;
pub const MAX_EDGE_TRANSLATION_MM: f32 = 40.0;

/// The solved graph: per view its stance `view_from_0` (view 0's subject onto the view's;
/// `None` for a view no kept edge reaches from view 0) and each edge's residual.
#[derive(Debug, Clone)]
pub struct Solved {
    pub view_from_0: Vec<Option<Isometry3<f32>>>,
    pub residuals: Vec<EdgeResidual>,
}

/// Solves for the stances of `views` views from `edges`, dropping an edge while one is off by
/// more than `MAX_EDGE_*` and a loop remains to check it against. note: least squares spreads a
/// wrong edge's error over the whole loop, so the residuals alone cannot say which edge is
/// wrong; of the edges off by too much, the one whose pair agreed least goes.
pub fn solve(views: usize, edges: &[Edge]) -> Solved {
    let mut kept: Vec<bool> = vec![true; edges.len()];
    loop {
        let active: Vec<&Edge> = edges
            .iter()
            .zip(&kept)
            .filter(|(_, k)| **k)
            .map(|(e, _)| e)
            .collect();
        let stances = optimise(views, &active);
        let residuals: Vec<(usize, f32)> = edges
            .iter()
            .enumerate()
            .filter(|(i, _)| kept[*i])
            .filter_map(|(i, e)| {
                let (xa, xb) = (stances[e.a]?, stances[e.b]?);
                let (r, t) = edge_error(&xa, &xb, e);
                let off = (r.to_degrees() as f32 / MAX_EDGE_ROTATION_DEG)
                    .max(t as f32 / MAX_EDGE_TRANSLATION_MM);
                Some((i, off))
            })
            .collect();
        let redundant = active.len() >= views.max(1);
        let worst = residuals
            .iter()
            .filter(|r| r.1 > 1.0)
            .min_by(|x, y| edges[x.0].quality.total_cmp(&edges[y.0].quality));
        if let (Some(&(i, ..)), true) = (worst, redundant) {
            kept[i] = false;
            continue;
        }
        let view_from_0 = stances.iter().map(|s| s.map(|x| x.cast::<f32>())).collect();
        let residuals = edges
            .iter()
            .enumerate()
            .map(|(i, e)| {
                let (r, t) = match (stances[e.a], stances[e.b]) {
                    (Some(xa), Some(xb)) => {
                        let (r, t) = edge_error(&xa, &xb, e);
                        (r.to_degrees() as f32, t as f32)
                    }
                    _ => (f32::NAN, f32::NAN),
                };
                EdgeResidual {
                    a: e.a,
                    b: e.b,
                    rotation_deg: r,
                    translation_mm: t,
                    dropped: !kept[i],
                }
            })
            .collect();
        return Solved {
            view_from_0,
            residuals,
        };
    }
}

/// Rotation (radians) and translation (mm) between an edge's measurement and the stances'.
fn edge_error(xa: &Isometry3<f64>, xb: &Isometry3<f64>, e: &Edge) -> (f64, f64) {
    let d = residual(xa, xb, e);
    (
        Vector6::new(d[0], d[1], d[2], 0.0, 0.0, 0.0).norm(),
        Vector6::new(0.0, 0.0, 0.0, d[3], d[4], d[5]).norm(),
    )
}

/// `log(X_b X_a^-1 Z^-1)`: the left increment that takes the measurement onto the stances.
fn residual(xa: &Isometry3<f64>, xb: &Isometry3<f64>, e: &Edge) -> Vector6<f64> {
    let z = e.b_from_a.cast::<f64>();
    let d = xb * xa.inverse() * z.inverse();
    let w = d.rotation.scaled_axis();
    let t = d.translation.vector;
    Vector6::new(w.x, w.y, w.z, t.x, t.y, t.z)
}

fn exp(x: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x[3], x[4], x[5]),
        UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(x[0], x[1], x[2])),
    )
}

/// Starting stances: breadth-first, each edge from a placed view places the other.
fn chain_from_view0(x: &mut [Option<Isometry3<f64>>], edges: &[&Edge]) {
    let mut changed = true;
    while changed {
        changed = false;
        for e in edges {
            let z = e.b_from_a.cast::<f64>();
            match (x[e.a], x[e.b]) {
                (Some(xa), None) => {
                    x[e.b] = Some(z * xa);
                    changed = true;
                }
                (None, Some(xb)) => {
                    x[e.a] = Some(z.inverse() * xb);
                    changed = true;
                }
                _ => {}
            }
        }
    }
}

/// One Gauss-Newton step's normal equations (H, g) over the unknown stances (`slots`: each
/// view's place among them, none for view 0 and views no edge reaches).
fn normal_equations(
    x: &[Option<Isometry3<f64>>],
    slots: &[Option<usize>],
    unknowns: usize,
    edges: &[&Edge],
) -> (DMatrix<f64>, DVector<f64>) {
    let mut h = DMatrix::<f64>::zeros(unknowns, unknowns);
    let mut g = DVector::<f64>::zeros(unknowns);
    for e in edges {
        let (Some(xa), Some(xb)) = (x[e.a], x[e.b]) else {
            continue;
        };
        let r0 = residual(&xa, &xb, e);
        // note: numerical Jacobians (a handful of views): each column is the residual's
        // change under a small left increment of one stance.
        let mut blocks: Vec<(usize, nalgebra::Matrix6<f64>)> = Vec::new();
        for (view, is_b) in [(e.a, false), (e.b, true)] {
            let Some(slot) = slots[view] else { continue };
            let mut jac = Matrix6::<f64>::zeros();
            for c in 0..6 {
                let mut dx = [0.0; 6];
                let eps = if c < 3 { 1e-6 } else { 1e-3 };
                dx[c] = eps;
                let moved = exp(&dx) * if is_b { xb } else { xa };
                let r = if is_b {
                    residual(&xa, &moved, e)
                } else {
                    residual(&moved, &xb, e)
                };
                jac.set_column(c, &((r - r0) / eps));
            }
            blocks.push((slot, jac));
        }
        for &(si, ref ji) in &blocks {
            let jt_omega = ji.transpose() * e.information;
            let gi = jt_omega * r0;
            for c in 0..6 {
                g[6 * si + c] += gi[c];
            }
            for &(sj, ref jj) in &blocks {
                let hij = jt_omega * jj;
                for r in 0..6 {
                    for c in 0..6 {
                        h[(6 * si + r, 6 * sj + c)] += hij[(r, c)];
                    }
                }
            }
        }
    }
    (h, g)
}

/// Gauss-Newton over the stances of views 1.. (view 0 is the reference), started from the
/// edges chained outwards from view 0; views no edge reaches stay `None`.
fn optimise(views: usize, edges: &[&Edge]) -> Vec<Option<Isometry3<f64>>> {
    let mut x: Vec<Option<Isometry3<f64>>> = vec![None; views];
    if views == 0 {
        return x;
    }
    x[0] = Some(Isometry3::identity());
    chain_from_view0(&mut x, edges);
    // Unknowns: 6 per placed view other than view 0.
    let slots: Vec<Option<usize>> = {
        let mut next = 0;
        (0..views)
            .map(|v| {
                (v > 0 && x[v].is_some()).then(|| {
                    next += 1;
                    next - 1
                })
            })
            .collect()
    };
    let unknowns = 6 * slots.iter().flatten().count();
    if unknowns == 0 {
        return x;
    }
    for _ in 0..20 {
        let (mut h, g) = normal_equations(&x, &slots, unknowns, edges);
        // A touch of damping keeps an edge-poor view (one edge only) well posed.
        for i in 0..unknowns {
            h[(i, i)] += 1e-9 * h[(i, i)].abs() + 1e-12;
        }
        let Some(step) = h.clone().cholesky().map(|c| c.solve(&(-&g))) else {
            break;
        };
        for (v, slot) in slots.iter().enumerate() {
            if let (Some(s), Some(xv)) = (slot, x[v]) {
                x[v] = Some(exp(&step.as_slice()[6 * s..6 * s + 6]) * xv);
            }
        }
        if step.amax() < 1e-7 {
            break;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn turn(deg: f32, tx: f32, tz: f32) -> Isometry3<f32> {
        Isometry3::from_parts(
            Translation3::new(tx, 0.0, tz),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), deg.to_radians()),
        )
    }

    fn edge(a: usize, b: usize, m: Isometry3<f32>) -> Edge {
        Edge {
            a,
            b,
            b_from_a: m,
            information: Matrix6::identity() * 1e4,
            quality: 0.5,
        }
    }

    /// Four quarter turns where each measured turn is 1 degree short: the loop spreads the
    /// 4-degree gap over the four edges instead of leaving it all on the last view.
    #[test]
    fn a_loop_spreads_its_gap_over_every_turn() {
        let edges: Vec<Edge> = (0..4)
            .map(|i| edge(i, (i + 1) % 4, turn(89.0, 0.0, 0.0)))
            .collect();
        let s = solve(4, &edges);
        for v in 1..4 {
            let angle = s.view_from_0[v].unwrap().rotation.angle().to_degrees();
            let want = (90.0 * v as f32).min(360.0 - 90.0 * v as f32);
            assert!((angle - want).abs() < 0.05, "view {v}: {angle} vs {want}");
        }
        assert!(
            s.residuals
                .iter()
                .all(|r| !r.dropped && r.rotation_deg < 1.05)
        );
    }

    /// One pairwise result 30 degrees off (a wrong first guess that ICP settled on) is dropped;
    /// the stances come from the other three.
    #[test]
    fn a_wrong_edge_is_dropped() {
        let mut edges: Vec<Edge> = (0..4)
            .map(|i| edge(i, (i + 1) % 4, turn(90.0, 10.0, -20.0)))
            .collect();
        edges[2].b_from_a = turn(120.0, 10.0, -20.0);
        edges[2].quality = 0.2;
        let s = solve(4, &edges);
        assert!(s.residuals[2].dropped, "{:?}", s.residuals);
        let x2 = s.view_from_0[2].unwrap();
        let truth = turn(90.0, 10.0, -20.0) * turn(90.0, 10.0, -20.0);
        assert!((x2.translation.vector - truth.translation.vector).norm() < 0.01);
        assert!(x2.rotation.angle_to(&truth.rotation).to_degrees() < 0.01);
    }

    /// A view no edge reaches has no stance.
    #[test]
    fn an_unreached_view_has_no_stance() {
        let s = solve(3, &[edge(0, 1, turn(90.0, 0.0, 0.0))]);
        assert!(s.view_from_0[1].is_some() && s.view_from_0[2].is_none());
    }
}
