//! Fitting a MakeHuman template's macro sliders to a scan (the issue's step 2 for a template that
//! has shape parameters): the body MakeHuman builds for the sliders, scaled to the scan's height
//! and moved onto its centre line, is compared with the scan both ways; Nelder-Mead over the five
//! sliders and a horizontal offset finds the best. The joints then come from MakeHuman's own rule
//! for those sliders (its joint cubes), so a person MakeHuman can make is rigged as MakeHuman
//! rigs them; embedded deformation and refinement (`fit.rs`) take the rest.

use super::align::Measurements;
use crate::body::Model;
use crate::body::makehuman::{Morph, SLIDER_NAMES, Sliders};
use crate::mesh::closest::TriangleIndex;
use anyhow::{Result, bail};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Residuals beyond this (mm) count linearly: a hand or a stray blob does not steer the sliders.
const HUBER_MM: f32 = 10.0;

/// The parameters: the five sliders, the body's horizontal offset from the scan's centre line
/// (x, z, mm), its stretch across (x) and in depth (z) relative to the scale that matches the
/// heights, the arms' length (the issue's bone lengths: M2's span is 1.06 of his height, more
/// than MakeHuman's bodies have) and the shoulders' breadth (each arm moved out along X with its
/// shoulder, the clavicles' length: M2's shoulders are 455 mm across on hips of 335, broader than
/// any MakeHuman slider makes them, and the template's shoulders stayed 14 mm inside his; out
/// only: the sliders already make narrow shoulders, and moved in, the arms of the built-in
/// women pulled the shoulders 16-21 mm inside theirs). These
/// let a body outside MakeHuman's proportions still be met by the surface, instead of the sliders
/// bending to it.
const P: usize = 11;

/// Search ranges. Age stays at 11 years and over (a child's proportions are not what a scan of a
/// standing adult needs); the other sliders span MakeHuman's whole range.
const LOWER: [f32; P] = [
    0.0, 0.1875, 0.0, 0.0, 0.0, -60.0, -60.0, 0.95, 0.95, 0.9, 0.0,
];
const UPPER: [f32; P] = [1.0, 1.0, 1.0, 1.0, 1.0, 60.0, 60.0, 1.05, 1.05, 1.12, 30.0];

/// Function evaluations per Nelder-Mead start.
const EVALUATIONS: usize = 40;

/// Spacing of the scan samples the objective uses (mm), and the share of the body's vertices
/// (every `VERTEX_STEP`-th): a closest-point query costs tens of microseconds on MakeHuman's
/// uneven mesh, and a few thousand each way fix the sliders.
pub const SAMPLE_SPACING_MM: f32 = 30.0;
const VERTEX_STEP: usize = 4;

/// The fitted MakeHuman body.
#[derive(Debug, Clone)]
pub struct SliderFit {
    pub sliders: Sliders,
    /// Height scale applied to MakeHuman's body (scan height over the body's).
    pub scale: f32,
    /// Offset of the body's pelvis from the scan's centre line (x, z), mm.
    pub offset_mm: [f32; 2],
    /// Stretch across and in depth on top of `scale`.
    pub stretch: [f32; 2],
    /// Arm length factor (the arms stretched about the shoulders).
    pub arm_length: f32,
    /// How far each arm, shoulder joint included, was moved out from the body (mm, MakeHuman's
    /// frame before scaling).
    pub shoulder_shift_mm: f32,
    /// The body in the scan's frame (mm), rig included.
    pub model: Model,
    /// Mean of the two one-way mean distances (scan samples to the body, body vertices to the
    /// scan), mm.
    pub mean_distance_mm: f32,
}

impl SliderFit {
    /// The fitted values by name, for the rig report.
    pub fn table(&self) -> BTreeMap<String, f32> {
        let mut t: BTreeMap<String, f32> = SLIDER_NAMES
            .iter()
            .zip(self.sliders.values())
            .map(|(n, v)| (n.to_string(), v))
            .collect();
        t.insert("scale".into(), self.scale);
        t.insert("offset_x_mm".into(), self.offset_mm[0]);
        t.insert("offset_z_mm".into(), self.offset_mm[1]);
        t.insert("stretch_x".into(), self.stretch[0]);
        t.insert("stretch_z".into(), self.stretch[1]);
        t.insert("arm_length".into(), self.arm_length);
        t.insert("shoulder_shift_mm".into(), self.shoulder_shift_mm);
        t
    }
}

/// Fits the sliders from `start` (and from its opposite gender, since the objective has a valley
/// between the sexes) to the scan: `samples` on its surface, `scan` its triangle index, `m` its
/// measurements.
pub fn fit_sliders(
    morph: &Morph,
    start: &Sliders,
    samples: &[Point3<f32>],
    scan: &TriangleIndex,
    m: &Measurements,
) -> Result<SliderFit> {
    if samples.is_empty() {
        bail!("the scan has no surface to fit the MakeHuman sliders to");
    }
    let cost = |x: &[f32; P]| -> f32 {
        match place(morph, x, m) {
            Ok((model, _)) => two_way(&model, samples, scan) + bound_penalty(x),
            Err(_) => f32::INFINITY,
        }
    };
    let s = start.values();
    let mut best: Option<([f32; P], f32)> = None;
    for gender in [s[0].clamp(0.15, 0.85), 1.0 - s[0].clamp(0.15, 0.85)] {
        let x0 = [
            gender,
            s[1].max(LOWER[1]),
            s[2],
            s[3],
            s[4],
            0.0,
            0.0,
            1.0,
            1.0,
            1.0,
            0.0,
        ];
        let steps = [0.3, 0.15, 0.2, 0.2, 0.25, 10.0, 10.0, 0.04, 0.04, 0.05, 8.0];
        let (x, f) = nelder_mead(&cost, x0, steps, EVALUATIONS);
        if best.is_none_or(|(_, g)| f < g) {
            best = Some((x, f));
        }
    }
    let (x, _) = best.expect("two starts ran");
    let x = polish(morph, clamp(&x), samples, scan, m)?;

    let (model, scale) = place(morph, &x, m)?;
    let mean_distance_mm = mean_two_way(&model, samples, scan);

    Ok(SliderFit {
        sliders: sliders_of(&x),
        scale,
        offset_mm: [x[5], x[6]],
        stretch: [x[7], x[8]],
        arm_length: x[9],
        shoulder_shift_mm: x[10],
        model,
        mean_distance_mm,
    })
}

/// Levenberg-Marquardt iterations of [`polish`], and the forward-difference steps (sliders, mm).
const POLISH_ITERATIONS: usize = 20;
const STEP: [f32; P] = [
    0.01, 0.01, 0.01, 0.01, 0.01, 0.5, 0.5, 0.002, 0.002, 0.002, 0.5,
];

/// Where a residual's point lies: a scan sample against the body (a body triangle and the
/// barycentric coordinates of its closest point), or a body vertex against the scan.
enum Pair {
    SampleOnBody {
        sample: Point3<f32>,
        vertices: [u32; 3],
        bary: [f32; 3],
        normal: Vector3<f32>,
    },
    VertexOnScan {
        vertex: u32,
        point: Point3<f32>,
        normal: Vector3<f32>,
    },
}

impl Pair {
    /// Signed point-to-plane distance for the body's vertex positions `v`, mm.
    fn residual(&self, v: &[Point3<f32>]) -> f32 {
        match self {
            Pair::SampleOnBody {
                sample,
                vertices,
                bary,
                normal,
            } => {
                let q = (0..3).fold(Vector3::zeros(), |acc, k| {
                    acc + v[vertices[k] as usize].coords * bary[k]
                });
                normal.dot(&(sample.coords - q))
            }
            Pair::VertexOnScan {
                vertex,
                point,
                normal,
            } => normal.dot(&(v[*vertex as usize] - point)),
        }
    }
}

/// What `polish` fits: the body, and the scan it is fitted to.
struct PolishProblem<'a> {
    morph: &'a Morph,
    samples: &'a [Point3<f32>],
    scan: &'a TriangleIndex<'a>,
    m: &'a Measurements,
}

/// The sliders, their cost and the Levenberg-Marquardt damping, as `polish` goes.
struct PolishState {
    x: [f32; P],
    cost: f32,
    lambda: f64,
}

/// Nelder-Mead gets near the sliders but crawls at the end; the body's vertices are smooth
/// (multilinear) in the sliders, so Gauss-Newton on point-to-plane residuals with correspondences
/// refreshed every iteration finishes the job in a few steps (Huber-weighted, Levenberg-Marquardt
/// damping, forward-difference Jacobian).
fn polish(
    morph: &Morph,
    x: [f32; P],
    samples: &[Point3<f32>],
    scan: &TriangleIndex,
    m: &Measurements,
) -> Result<[f32; P]> {
    let problem = PolishProblem {
        morph,
        samples,
        scan,
        m,
    };
    let cost = {
        let (model, _) = place(morph, &x, m)?;
        two_way(&model, samples, scan)
    };
    let mut state = PolishState {
        x,
        cost,
        lambda: 1e-3f64,
    };
    for _ in 0..POLISH_ITERATIONS {
        let (model, _) = place(morph, &state.x, m)?;
        let v0 = &model.mesh.positions;
        let pairs = pair_up(&problem, &model);
        let r0: Vec<f32> = pairs.iter().map(|p| p.residual(v0)).collect();
        let columns = jacobian_columns(&problem, &state.x, &pairs, &r0)?;
        let (jtj, jtr) = normal_equations(&pairs, &r0, &columns);
        if !try_damped_steps(&problem, &mut state, &jtj, &jtr)? {
            break;
        }
    }
    Ok(state.x)
}

/// Scan samples on their closest body points, then every `VERTEX_STEP`th body vertex on its
/// closest scan point.
fn pair_up(problem: &PolishProblem, model: &Model) -> Vec<Pair> {
    let (samples, scan) = (problem.samples, problem.scan);
    let v0 = &model.mesh.positions;
    let body = TriangleIndex::new(v0, &model.mesh.triangles);
    let mut pairs: Vec<Pair> = samples
        .par_iter()
        .filter_map(|s| {
            let hit = body.closest(s)?;
            Some(Pair::SampleOnBody {
                sample: *s,
                vertices: body.triangle(hit.triangle),
                bary: hit.bary,
                normal: body.normal(hit.triangle),
            })
        })
        .collect();
    pairs.extend(
        (0..v0.len())
            .into_par_iter()
            .step_by(VERTEX_STEP)
            .filter_map(|i| {
                let hit = scan.closest(&v0[i])?;
                Some(Pair::VertexOnScan {
                    vertex: i as u32,
                    point: hit.point,
                    normal: scan.normal(hit.triangle),
                })
            })
            .collect::<Vec<_>>(),
    );
    pairs
}

/// One forward (or, at an upper bound, backward) difference per parameter.
fn jacobian_columns(
    problem: &PolishProblem,
    x: &[f32; P],
    pairs: &[Pair],
    r0: &[f32],
) -> Result<Vec<Vec<f32>>> {
    (0..P)
        .into_par_iter()
        .map(|k| -> Result<Vec<f32>> {
            let mut xk = *x;
            let up = xk[k] + STEP[k] <= UPPER[k];
            let h = if up { STEP[k] } else { -STEP[k] };
            xk[k] += h;
            let (mk, _) = place(problem.morph, &xk, problem.m)?;
            let vk = &mk.mesh.positions;
            Ok(pairs
                .iter()
                .zip(r0)
                .map(|(p, r)| (p.residual(vk) - r) / h)
                .collect())
        })
        .collect::<Result<_>>()
}

/// The Huber-weighted normal equations; note: the two sets are averaged separately, as in the
/// objective.
fn normal_equations(
    pairs: &[Pair],
    r0: &[f32],
    columns: &[Vec<f32>],
) -> (nalgebra::SMatrix<f64, P, P>, nalgebra::SVector<f64, P>) {
    let mut jtj = nalgebra::SMatrix::<f64, P, P>::zeros();
    let mut jtr = nalgebra::SVector::<f64, P>::zeros();
    let samples_n = pairs
        .iter()
        .filter(|p| matches!(p, Pair::SampleOnBody { .. }))
        .count()
        .max(1) as f64;
    let vertices_n = (pairs.len() as f64 - samples_n).max(1.0);
    for (i, (p, r)) in pairs.iter().zip(r0).enumerate() {
        let set = if matches!(p, Pair::SampleOnBody { .. }) {
            samples_n
        } else {
            vertices_n
        };
        let w = (HUBER_MM / r.abs().max(1e-6)).min(1.0) as f64 / set;
        let g: [f64; P] = std::array::from_fn(|k| columns[k][i] as f64);
        for a in 0..P {
            jtr[a] += w * g[a] * *r as f64;
            for b in 0..P {
                jtj[(a, b)] += w * g[a] * g[b];
            }
        }
    }
    (jtj, jtr)
}

/// Up to four damped steps, taking the first that lowers the cost; false when none did.
fn try_damped_steps(
    problem: &PolishProblem,
    state: &mut PolishState,
    jtj: &nalgebra::SMatrix<f64, P, P>,
    jtr: &nalgebra::SVector<f64, P>,
) -> Result<bool> {
    for _ in 0..4 {
        let mut a = *jtj;
        for k in 0..P {
            a[(k, k)] += state.lambda * jtj[(k, k)].max(1e-9);
        }
        let Some(delta) = a.lu().solve(&(-jtr)) else {
            state.lambda *= 10.0;
            continue;
        };
        let candidate = clamp(&std::array::from_fn(|k| state.x[k] + delta[k] as f32));
        let (mc, _) = place(problem.morph, &candidate, problem.m)?;
        let c = two_way(&mc, problem.samples, problem.scan);
        if c < state.cost {
            (state.x, state.cost) = (candidate, c);
            state.lambda = (state.lambda / 3.0).max(1e-7);
            return Ok(true);
        }
        state.lambda *= 8.0;
    }
    Ok(false)
}

fn sliders_of(x: &[f32; P]) -> Sliders {
    Sliders::from_values([x[0], x[1], x[2], x[3], x[4]])
}

fn clamp(x: &[f32; P]) -> [f32; P] {
    std::array::from_fn(|k| x[k].clamp(LOWER[k], UPPER[k]))
}

/// Outside the box the cost rises with the distance to it, so the simplex comes back in (the
/// body is built at the clamped point).
fn bound_penalty(x: &[f32; P]) -> f32 {
    let c = clamp(x);
    // Per unit of each parameter's range, a tenth of a millimetre's cost per percent.
    (0..P)
        .map(|k| 1000.0 * (x[k] - c[k]).abs() / (UPPER[k] - LOWER[k]))
        .sum()
}

/// MakeHuman's body for the clamped point, scaled to the scan's height about its feet and put
/// on the scan's floor and centre line plus the offset; returns the scale too.
fn place(morph: &Morph, x: &[f32; P], m: &Measurements) -> Result<(Model, f32)> {
    use crate::body::human::{JOINT_NAMES, joint_index};
    let x = clamp(x);
    let mut model = morph.model(&sliders_of(&x))?;
    let Some(rig) = &model.rig else {
        bail!("the MakeHuman body has no rig");
    };
    let rest = rig.skeleton.rest_positions();
    let mut joints = [Point3::origin(); 21];
    for (k, name) in JOINT_NAMES.iter().enumerate() {
        match rig.skeleton.find(name) {
            Some(i) => joints[k] = rest[i],
            None => bail!("the MakeHuman rig lacks the tracker joint {name}"),
        }
    }
    // Arm length and shoulder breadth: each arm (its skin weights) stretched along itself about
    // its shoulder, then moved out along X with it.
    let (arm, shift) = (x[9], x[10]);
    if arm != 1.0 || shift != 0.0 {
        let chains = [("l", 1.0f32), ("r", -1.0)].map(|(side, sign)| {
            let names = ["shoulder", "elbow", "wrist"].map(|n| format!("{side}_{n}"));
            let chain = names
                .each_ref()
                .map(|n| rig.skeleton.find(n).unwrap_or(0) as u16);
            let shoulder_x = joints[joint_index(&names[0])].x;
            (sign, shoulder_x, chain, names.map(|n| joint_index(&n)))
        });
        let skin = &rig.skin;
        for (v, (js, ws)) in model
            .mesh
            .positions
            .iter_mut()
            .zip(skin.joints.iter().zip(&skin.weights))
        {
            let mut dx = 0.0;
            for (sign, shoulder_x, chain, _) in &chains {
                let w: f32 = js
                    .iter()
                    .zip(ws)
                    .filter(|(j, _)| chain.contains(j))
                    .map(|(_, w)| *w)
                    .sum();
                dx += w * ((arm - 1.0) * (v.x - shoulder_x) + sign * shift);
            }
            v.x += dx;
        }
        for (sign, shoulder_x, _, [shoulder, elbow, wrist]) in chains {
            for j in [elbow, wrist] {
                joints[j].x = shoulder_x + arm * (joints[j].x - shoulder_x);
            }
            for j in [shoulder, elbow, wrist] {
                joints[j].x += sign * shift;
            }
        }
    }
    let (lo, hi) = model
        .mesh
        .positions
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
    if hi - lo <= 0.0 {
        bail!("the MakeHuman body has no height");
    }
    let scale = m.height_mm / (hi - lo);
    // MakeHuman's frame: feet on y = 0, the pelvis at x = z = 0.
    let to = Vector3::new(
        m.centre_x_mm + x[5],
        m.floor_y_mm - lo * scale,
        m.centre_z_mm + x[6],
    );
    let k = Vector3::new(scale * x[7], scale, scale * x[8]);
    let map = |p: &Point3<f32>| Point3::from(p.coords.component_mul(&k) + to);
    model.mesh.positions.iter_mut().for_each(|p| *p = map(p));
    let skin = model.rig.take().map(|r| r.skin).unwrap_or_default();
    model.rig = Some(crate::body::Rig::from_rest(
        crate::body::human::skeleton_from_positions(&joints.map(|p| map(&p))),
        skin,
    ));
    Ok((model, scale))
}

fn huber(d: f32) -> f32 {
    if d <= HUBER_MM {
        0.5 * d * d
    } else {
        HUBER_MM * (d - 0.5 * HUBER_MM)
    }
}

/// The two one-way distance sets: scan samples to the body, body vertices to the scan.
fn distances(model: &Model, samples: &[Point3<f32>], scan: &TriangleIndex) -> [Vec<f32>; 2] {
    let body = TriangleIndex::new(&model.mesh.positions, &model.mesh.triangles);
    let to_body = samples
        .par_iter()
        .map(|p| body.closest(p).map_or(f32::INFINITY, |h| h.distance))
        .collect();
    let to_scan = model
        .mesh
        .positions
        .par_iter()
        .step_by(VERTEX_STEP)
        .map(|p| scan.closest(p).map_or(f32::INFINITY, |h| h.distance))
        .collect();
    [to_body, to_scan]
}

/// The objective: mean Huber cost of each way, added.
fn two_way(model: &Model, samples: &[Point3<f32>], scan: &TriangleIndex) -> f32 {
    distances(model, samples, scan)
        .iter()
        .map(|d| d.iter().map(|&x| huber(x)).sum::<f32>() / d.len().max(1) as f32)
        .sum()
}

fn mean_two_way(model: &Model, samples: &[Point3<f32>], scan: &TriangleIndex) -> f32 {
    let [a, b] = distances(model, samples, scan);
    let mean = |d: &[f32]| d.iter().sum::<f32>() / d.len().max(1) as f32;
    0.5 * (mean(&a) + mean(&b))
}

/// Nelder-Mead (reflection 1, expansion 2, contraction and shrink 1/2) from `x0` with a simplex
/// of the given steps, for at most `budget` evaluations. Returns the best point and its cost.
fn nelder_mead<const N: usize>(
    f: &dyn Fn(&[f32; N]) -> f32,
    x0: [f32; N],
    steps: [f32; N],
    budget: usize,
) -> ([f32; N], f32) {
    let mut simplex: Vec<([f32; N], f32)> = Vec::with_capacity(N + 1);
    simplex.push((x0, f(&x0)));
    for k in 0..N {
        let mut x = x0;
        x[k] += steps[k];
        simplex.push((x, f(&x)));
    }
    let mut used = N + 1;
    let along = |a: &[f32; N], b: &[f32; N], t: f32| -> [f32; N] {
        std::array::from_fn(|k| a[k] + t * (b[k] - a[k]))
    };
    while used < budget {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let centroid: [f32; N] =
            std::array::from_fn(|k| simplex[..N].iter().map(|(x, _)| x[k]).sum::<f32>() / N as f32);
        let worst = simplex[N];
        let reflected = along(&centroid, &worst.0, -1.0);
        let fr = f(&reflected);
        used += 1;
        if fr < simplex[0].1 {
            let expanded = along(&centroid, &worst.0, -2.0);
            let fe = f(&expanded);
            used += 1;
            simplex[N] = if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            };
        } else if fr < simplex[N - 1].1 {
            simplex[N] = (reflected, fr);
        } else {
            let (towards, fw) = if fr < worst.1 {
                (reflected, fr)
            } else {
                (worst.0, worst.1)
            };
            let contracted = along(&centroid, &towards, 0.5);
            let fc = f(&contracted);
            used += 1;
            if fc < fw {
                simplex[N] = (contracted, fc);
            } else {
                let best = simplex[0].0;
                for v in simplex.iter_mut().skip(1) {
                    v.0 = along(&best, &v.0, 0.5);
                    v.1 = f(&v.0);
                }
                used += N;
            }
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    simplex[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nelder_mead_finds_the_minimum_of_a_tilted_bowl() {
        let f = |x: &[f32; 3]| {
            (x[0] - 0.3).powi(2) + 4.0 * (x[1] + 0.2).powi(2) + (x[2] - x[0]).powi(2)
        };
        let (x, fx) = nelder_mead(&f, [1.0, 1.0, 1.0], [0.5, 0.5, 0.5], 400);
        assert!(fx < 1e-6, "{fx}");
        assert!(
            (x[0] - 0.3).abs() < 2e-3 && (x[1] + 0.2).abs() < 2e-3,
            "{x:?}"
        );
        assert!((x[2] - 0.3).abs() < 3e-3, "{x:?}");
    }
}
