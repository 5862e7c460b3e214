//! The built-in body's measurements fitted by Levenberg-Marquardt on the scan's distances
//! to the body's signed distance field, with a prior that holds what the scan does not see; and a
//! template file's per-axis scaling to the scan.

use super::*;

/// The shape fit's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeFit {
    pub placed: Placed,
    /// Mean absolute distance of the scan samples to the fitted surface, mm.
    pub mean_distance_mm: f32,
    pub iterations: usize,
}

/// Beyond this distance (mm) a scan sample counts linearly, not quadratically (Huber): stray
/// points and holes' edges do not drag the fit.
pub(super) const HUBER_MM: f32 = 10.0;

pub(super) fn residuals(points: &[Point3<f32>], v: &[f64; P], style: Style) -> Option<Vec<f32>> {
    let placed = Placed::from_vec(v);
    let field = BodyField::new(&placed.shape, style).ok()?;
    let inv = placed.rotation().inverse();
    let t = placed.translation_mm;
    Some(
        points
            .par_iter()
            .with_min_len(256)
            .map(|p| field.distance(&(inv * (p - t))))
            .collect(),
    )
}

pub(super) fn huber_cost(r: &[f32]) -> f64 {
    r.iter()
        .map(|&x| {
            let a = x.abs() as f64;
            let k = HUBER_MM as f64;
            if a <= k {
                0.5 * a * a
            } else {
                k * (a - 0.5 * k)
            }
        })
        .sum()
}

pub(super) fn clamp_vec(v: &mut [f64; P]) {
    for k in 0..P {
        v[k] = v[k].clamp(LOWER[k], UPPER[k]);
    }
}

/// A prior on the shape: free within a plausible range around where each parameter is expected
/// (from the scan's measurements or human proportions), Gaussian beyond it. It keeps parameters
/// the surface barely pins down (shoulder breadth against arm length, on a body outside the
/// template's family) from running to their bounds, without biasing a body that lies within the
/// ranges.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub mean: [f64; P],
    /// Half width of the free range per parameter.
    pub free: [f64; P],
    /// Standard deviation beyond the free range; infinite for no prior.
    pub sigma: [f64; P],
    /// Cost of one standard deviation in mean squared scan distance (mm^2).
    pub weight_mm2: f64,
}

impl Prior {
    /// How far beyond its free range parameter `k` lies, signed, in standard deviations.
    pub(super) fn excess(&self, k: usize, v: f64) -> f64 {
        if !self.sigma[k].is_finite() {
            return 0.0;
        }
        let d = v - self.mean[k];
        (d.abs() - self.free[k]).max(0.0).copysign(d) / self.sigma[k]
    }

    pub(super) fn cost(&self, v: &[f64; P], n: usize) -> f64 {
        let w = self.weight_mm2 * n as f64;
        (0..P).map(|k| 0.5 * w * self.excess(k, v[k]).powi(2)).sum()
    }
}

/// What `levenberg_marquardt` fits: the scan's points, the parameters it may move, the prior.
struct LmProblem<'a> {
    points: &'a [Point3<f32>],
    active: &'a [usize],
    style: Style,
    prior: &'a Prior,
}

impl LmProblem<'_> {
    /// The Huber cost of the residuals plus the prior's.
    fn total(&self, r: &[f32], v: &[f64; P]) -> f64 {
        huber_cost(r) + self.prior.cost(v, self.points.len())
    }
}

/// The parameters, their residuals and cost, and the damping, as the fit goes.
struct LmState {
    v: [f64; P],
    r: Vec<f32>,
    cost: f64,
    mu: f64,
}

/// Levenberg-Marquardt with IRLS (Huber) weights and forward-difference Jacobians over the
/// `active` parameters, plus the prior's quadratic terms.
pub(super) fn levenberg_marquardt(
    points: &[Point3<f32>],
    start: [f64; P],
    active: &[usize],
    style: Style,
    prior: &Prior,
    max_iterations: usize,
) -> Result<([f64; P], f64, usize)> {
    let mut v = start;
    clamp_vec(&mut v);
    let Some(r) = residuals(points, &v, style) else {
        bail!("the starting shape is not a valid body");
    };
    let problem = LmProblem {
        points,
        active,
        style,
        prior,
    };
    let cost = problem.total(&r, &v);
    let mut state = LmState {
        v,
        r,
        cost,
        mu: 1e-3,
    };
    let mut iterations = 0;
    for _ in 0..max_iterations {
        iterations += 1;
        let w = huber_weights(&state.r);
        let jac = jacobian(&problem, &state.v, &state.r);
        let (a, g) = weighted_normal_equations(&problem, &state, &jac, &w);
        if !try_damped_steps(&problem, &mut state, &a, &g) {
            break;
        }
    }
    Ok((state.v, state.cost, iterations))
}

/// The IRLS weights: 1 within `HUBER_MM`, falling as its inverse beyond.
fn huber_weights(r: &[f32]) -> Vec<f64> {
    r.iter()
        .map(|&x| {
            let a = x.abs();
            if a <= HUBER_MM {
                1.0
            } else {
                (HUBER_MM / a) as f64
            }
        })
        .collect()
}

/// Forward differences of the residuals over the active parameters, in `UNIT`s (a column stays
/// zero where the stepped shape is not a valid body).
fn jacobian(problem: &LmProblem, v: &[f64; P], r: &[f32]) -> DMatrix<f64> {
    let (points, style) = (problem.points, problem.style);
    let (n, m) = (points.len(), problem.active.len());
    let columns: Vec<Option<Vec<f32>>> = problem
        .active
        .par_iter()
        .map(|&k| {
            let mut vk = *v;
            let step = 0.1 * UNIT[k];
            // Step inwards at an upper bound so the difference stays inside the box.
            vk[k] = if v[k] + step > UPPER[k] {
                v[k] - step
            } else {
                v[k] + step
            };
            let rk = residuals(points, &vk, style)?;
            let dk = ((vk[k] - v[k]) / UNIT[k]) as f32;
            Some(rk.iter().zip(r).map(|(a, b)| (a - b) / dk).collect())
        })
        .collect();
    let mut jac = DMatrix::<f64>::zeros(n, m);
    for (c, col) in columns.iter().enumerate() {
        if let Some(col) = col {
            for i in 0..n {
                jac[(i, c)] = col[i] as f64;
            }
        }
    }
    jac
}

/// `J^T W J` and `J^T W r`, with the prior in the optimiser's units: residual excess / sigma,
/// slope UNIT / sigma.
fn weighted_normal_equations(
    problem: &LmProblem,
    state: &LmState,
    jac: &DMatrix<f64>,
    w: &[f64],
) -> (DMatrix<f64>, DVector<f64>) {
    let (n, m) = (problem.points.len(), problem.active.len());
    let prior = problem.prior;
    let wp = prior.weight_mm2 * n as f64;
    let mut jtw = jac.transpose();
    for i in 0..n {
        for c in 0..m {
            jtw[(c, i)] *= w[i];
        }
    }
    let mut a = &jtw * jac;
    let rv = DVector::from_iterator(n, state.r.iter().map(|&x| x as f64));
    let mut g = &jtw * rv;
    for (c, &k) in problem.active.iter().enumerate() {
        let e = prior.excess(k, state.v[k]);
        if e != 0.0 {
            let slope = UNIT[k] / prior.sigma[k];
            a[(c, c)] += wp * slope * slope;
            g[c] += wp * slope * e;
        }
    }
    (a, g)
}

/// Up to eight damped steps, taking the first that lowers the cost; false when none did or
/// the gain was negligible.
fn try_damped_steps(
    problem: &LmProblem,
    state: &mut LmState,
    a: &DMatrix<f64>,
    g: &DVector<f64>,
) -> bool {
    let m = problem.active.len();
    for _ in 0..8 {
        let mut damped = a.clone();
        for c in 0..m {
            damped[(c, c)] += state.mu * a[(c, c)].max(1e-9) + 1e-9;
        }
        let Some(delta) = damped.cholesky().map(|ch| ch.solve(&(-g))) else {
            state.mu *= 10.0;
            continue;
        };
        let mut cand = state.v;
        for (c, &k) in problem.active.iter().enumerate() {
            cand[k] += delta[c] * UNIT[k];
        }
        clamp_vec(&mut cand);
        if let Some(rc) = residuals(problem.points, &cand, problem.style) {
            let cc = problem.total(&rc, &cand);
            if cc < state.cost {
                let gain = (state.cost - cc) / state.cost.max(1e-12);
                state.v = cand;
                state.r = rc;
                state.cost = cc;
                state.mu = (state.mu / 3.0).max(1e-7);
                return gain > 1e-6;
            }
        }
        state.mu *= 4.0;
    }
    false
}

/// The shape prior: measured girths and hip width may move 8% and 5% freely, the height 5 mm;
/// shoulder breadth 0.200-0.244 of the height and arm, leg and head scales 0.92-1.08, 0.94-1.06
/// and 0.9-1.1 cover adults (biacromial breadth is about 0.23 of the stature in men, 0.22 in
/// women).
pub(super) fn prior_for(start: &[f64; P], height_mm: f64, weight_mm2: f64) -> Prior {
    let mut mean = *start;
    let mut free = [0.0; P];
    let mut sigma = [f64::INFINITY; P];
    free[0] = 5.0;
    sigma[0] = 10.0;
    mean[1] = 0.222 * height_mm;
    free[1] = 0.022 * height_mm;
    sigma[1] = 0.01 * height_mm;
    free[2] = 0.05 * mean[2];
    sigma[2] = 0.05 * mean[2];
    for k in 3..=10 {
        free[k] = 0.08 * mean[k];
        sigma[k] = 0.08 * mean[k];
    }
    (mean[11], free[11], sigma[11]) = (1.0, 0.1, 0.05);
    (mean[13], free[13], sigma[13]) = (1.0, 0.08, 0.04);
    (mean[14], free[14], sigma[14]) = (1.0, 0.06, 0.03);
    Prior {
        mean,
        free,
        sigma,
        weight_mm2,
    }
}

/// Fits the built-in body's measurements and placement to scan surface samples.
pub fn fit_shape(
    points: &[Point3<f32>],
    init: &Shape,
    style: Style,
    m: &Measurements,
    prior_mm2: f64,
) -> Result<ShapeFit> {
    if points.len() < 100 {
        bail!(
            "the scan has too little surface to fit ({} samples)",
            points.len()
        );
    }
    // The template's sections are centred 0.008 of the height behind the hip joints. The fit
    // runs on points shifted by this first guess, so the translation's bounds are about it.
    let t0 = Vector3::new(
        m.centre_x_mm,
        m.floor_y_mm,
        m.centre_z_mm + 0.008 * m.height_mm,
    );
    let shifted: Vec<Point3<f32>> = points.iter().map(|p| p - t0).collect();
    let points = &shifted[..];
    let start = Placed {
        shape: *init,
        yaw_rad: 0.0,
        translation_mm: Vector3::zeros(),
    };
    let all: Vec<usize> = (0..P).filter(|&k| k != BUST).collect();
    let with_bust: Vec<usize> = (0..P).collect();
    // A bust is a part that is there or not (its blend adds a bump even at zero size), so both
    // choices are fitted and the better kept.
    let mut no_bust = start.to_vec();
    no_bust[BUST] = 0.0;
    let mut bust = start.to_vec();
    bust[BUST] = bust[BUST].max(0.012 * m.height_mm as f64);
    let prior = prior_for(&start.to_vec(), m.height_mm as f64, prior_mm2);
    let (a, b) = rayon::join(
        || levenberg_marquardt(points, no_bust, &all, style, &prior, 40),
        || levenberg_marquardt(points, bust, &with_bust, style, &prior, 40),
    );
    let (a, b) = (a?, b?);
    let (v, _, iterations) = if a.1 <= b.1 { a } else { b };
    let r = residuals(points, &v, style).unwrap_or_default();
    let mean = r.iter().map(|x| x.abs() as f64).sum::<f64>() / r.len().max(1) as f64;
    let mut placed = Placed::from_vec(&v);
    placed.translation_mm += t0;
    Ok(ShapeFit {
        placed,
        mean_distance_mm: mean as f32,
        iterations,
    })
}

/// Scales a template mesh (and anything in its frame) onto the scan: height along Y, arm span
/// along X, the chest's girth ratio along Z, about the floor point below each one's centre line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisScale {
    pub scale: Vector3<f32>,
    pub from: Point3<f32>,
    pub to: Point3<f32>,
}

impl AxisScale {
    pub fn between(template: &Measurements, scan: &Measurements) -> Self {
        let sy = scan.height_mm / template.height_mm;
        let sx = scan.arm_span_mm / template.arm_span_mm;
        let sz = if template.chest_girth_mm > 0.0 && scan.chest_girth_mm > 0.0 {
            (scan.chest_girth_mm / template.chest_girth_mm).clamp(0.7 * sy, 1.4 * sy)
        } else {
            sy
        };
        AxisScale {
            scale: Vector3::new(sx, sy, sz),
            from: Point3::new(
                template.centre_x_mm,
                template.floor_y_mm,
                template.centre_z_mm,
            ),
            to: Point3::new(scan.centre_x_mm, scan.floor_y_mm, scan.centre_z_mm),
        }
    }

    pub fn apply(&self, p: &Point3<f32>) -> Point3<f32> {
        self.to + (p - self.from).component_mul(&self.scale)
    }
}
