//! Particle swarm optimisation over the 36-D pose vector: Clerc and Kennedy's constriction
//! (c1 = 2.8, c2 = 1.3), positions and velocities kept inside the bounds, and the method's
//! perturbations of the limbs (section 4.1.3) to escape local minima.

use crate::body::pose::{ANGLE_LIMITS, Limb, POSE_LEN, PoseVec};
use rand::Rng;

/// Lower and upper bound of every dimension.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub lo: PoseVec,
    pub hi: PoseVec,
}

impl Bounds {
    /// The Table 5.1 limits for the angles, `centre +- root_mm` for the position and
    /// `centre +- quat` (within -1..1) for the quaternion components.
    pub fn around(centre: &PoseVec, root_mm: [f32; 3], quat: f32) -> Bounds {
        let mut lo = PoseVec::ZERO;
        let mut hi = PoseVec::ZERO;
        *lo.root_mm_mut() = std::array::from_fn(|d| centre.root_mm()[d] - root_mm[d]);
        *hi.root_mm_mut() = std::array::from_fn(|d| centre.root_mm()[d] + root_mm[d]);
        *lo.quat_xyzw_mut() = centre.quat_xyzw().map(|c| (c - quat).max(-1.0));
        *hi.quat_xyzw_mut() = centre.quat_xyzw().map(|c| (c + quat).min(1.0));
        let mut bounds = Bounds { lo, hi };
        for a in 0..ANGLE_LIMITS.len() {
            bounds.free_angle(a);
        }
        bounds
    }

    pub fn clamp(&self, s: &mut PoseVec) {
        for ((v, lo), hi) in s.0.iter_mut().zip(&self.lo.0).zip(&self.hi.0) {
            *v = v.clamp(*lo, *hi);
        }
    }

    /// Angle `a` over its whole Table 5.1 range.
    pub fn free_angle(&mut self, a: usize) {
        let (lo, hi) = ANGLE_LIMITS[a];
        self.lo.angles_mut()[a] = lo;
        self.hi.angles_mut()[a] = hi;
    }

    /// Angle `a` held at `value`: the swarm does not move it.
    pub fn hold_angle(&mut self, a: usize, value: f32) {
        self.lo.angles_mut()[a] = value;
        self.hi.angles_mut()[a] = value;
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsoOptions {
    pub particles: usize,
    pub generations: usize,
    pub c1: f32,
    pub c2: f32,
    /// Perturb limbs during the run (the method's perturbed PSO); off = canonical PSO.
    pub perturb: bool,
    /// Every how many generations the perturbation happens.
    pub perturb_every: usize,
    /// Share of the particles perturbed each time (never the swarm's best).
    pub perturb_share: f32,
    /// Half-width of a perturbation of one angle (radians).
    pub perturb_rad: f32,
    /// Perturb only in this first share of the generations, so the swarm converges undisturbed.
    pub perturb_until: f32,
    /// Which limbs perturbations may disturb ([`Limb::bit`] of each).
    pub perturb_limbs: u8,
    /// Perturb a copy of the swarm's best instead of the particle's own position, so that a
    /// better placement of the one limb shows in the score with every other limb held at the
    /// best (docs/track.md: with the particle's own position the perturbed swarm lost to the
    /// canonical one, 33.8 against 31.3 mm on four sequences; from the best and only in the first
    /// half of the generations it did not, 30.9 mm).
    pub perturb_from_best: bool,
}

/// Every [`Limb`].
pub const ALL_LIMBS: u8 = (1 << Limb::COUNT) - 1;

impl Default for PsoOptions {
    fn default() -> Self {
        PsoOptions {
            particles: 64,
            generations: 64,
            c1: 2.8,
            c2: 1.3,
            perturb: true,
            perturb_every: 3,
            perturb_share: 0.1,
            perturb_rad: 0.3,
            perturb_until: 0.5,
            perturb_limbs: ALL_LIMBS,
            perturb_from_best: true,
        }
    }
}

impl PsoOptions {
    /// Clerc and Kennedy's constriction factor for psi = c1 + c2 > 4.
    pub fn constriction(&self) -> f32 {
        let psi = (self.c1 + self.c2).max(4.0 + 1e-6);
        2.0 / (2.0 - psi - (psi * psi - 4.0 * psi).sqrt()).abs()
    }
}

/// The result of one optimisation.
#[derive(Debug, Clone, Copy)]
pub struct Outcome {
    pub best: PoseVec,
    pub score: f32,
    pub evaluations: usize,
}

/// Minimises `eval` (which scores a batch of states into a slice) starting from `seeds` (used
/// as the first particles) and from random states `centre +- spread` for the rest.
/// note: the swarm's updates treat every dimension alike, so here (and only here) the pose is
/// 36 raw numbers; everything that places seeds and bounds names the part it moves.
#[allow(clippy::too_many_arguments)]
pub fn minimise<R: Rng, F: FnMut(&[PoseVec], &mut [f32])>(
    opts: &PsoOptions,
    bounds: &Bounds,
    centre: &PoseVec,
    spread: &PoseVec,
    seeds: &[PoseVec],
    rng: &mut R,
    mut eval: F,
) -> Outcome {
    let n = opts.particles.max(1);
    let chi = opts.constriction();
    let mut x = initial_particles(n, bounds, centre, spread, seeds, rng);
    let mut v: Vec<PoseVec> = vec![PoseVec::ZERO; n];
    let mut scores = vec![0.0f32; n];
    eval(&x, &mut scores);
    let mut evaluations = n;
    let mut p = x.clone();
    let mut p_score = scores.clone();
    let mut g = argmin(&p_score);
    let vmax: [f32; POSE_LEN] = std::array::from_fn(|d| 0.5 * (bounds.hi.0[d] - bounds.lo.0[d]));
    let allowed: Vec<Limb> = Limb::ALL
        .into_iter()
        .filter(|l| opts.perturb_limbs & l.bit() != 0)
        .collect();
    for generation in 1..opts.generations.max(1) {
        for i in 0..n {
            let (xi, vi) = (&mut x[i].0, &mut v[i].0);
            let (pi, pg) = (&p[i].0, &p[g].0);
            let (lo, hi) = (&bounds.lo.0, &bounds.hi.0);
            for d in 0..POSE_LEN {
                let r1: f32 = rng.random();
                let r2: f32 = rng.random();
                let mut vel =
                    chi * (vi[d] + opts.c1 * r1 * (pi[d] - xi[d]) + opts.c2 * r2 * (pg[d] - xi[d]));
                vel = vel.clamp(-vmax[d], vmax[d]);
                // Shorten the step so the particle stays inside the bounds.
                let next = xi[d] + vel;
                if next > hi[d] {
                    vel = hi[d] - xi[d];
                } else if next < lo[d] {
                    vel = lo[d] - xi[d];
                }
                vi[d] = vel;
                xi[d] += vel;
            }
        }
        let perturbing = (generation as f32) < opts.perturb_until * opts.generations as f32;
        if opts.perturb
            && perturbing
            && opts.perturb_every > 0
            && generation % opts.perturb_every == 0
            && !allowed.is_empty()
        {
            let best = p[g];
            for (i, xi) in x.iter_mut().enumerate() {
                let pick: f32 = rng.random();
                let limb = allowed[rng.random_range(0..allowed.len())];
                if i == g || pick >= opts.perturb_share {
                    continue;
                }
                if opts.perturb_from_best {
                    *xi = best;
                    v[i] = PoseVec::ZERO;
                }
                for &a in limb.angles() {
                    let delta = opts.perturb_rad * (2.0 * rng.random::<f32>() - 1.0);
                    let angle = &mut xi.angles_mut()[a];
                    *angle = (*angle + delta).clamp(bounds.lo.angles()[a], bounds.hi.angles()[a]);
                    v[i].angles_mut()[a] = 0.0;
                }
            }
        }
        eval(&x, &mut scores);
        evaluations += n;
        for i in 0..n {
            if scores[i] < p_score[i] {
                p_score[i] = scores[i];
                p[i] = x[i];
            }
        }
        g = argmin(&p_score);
    }
    Outcome {
        best: p[g],
        score: p_score[g],
        evaluations,
    }
}

/// The first `n` particles: the seeds, then random states `centre +- spread`, all inside the
/// bounds.
fn initial_particles<R: Rng>(
    n: usize,
    bounds: &Bounds,
    centre: &PoseVec,
    spread: &PoseVec,
    seeds: &[PoseVec],
    rng: &mut R,
) -> Vec<PoseVec> {
    let mut x: Vec<PoseVec> = Vec::with_capacity(n);
    for s in seeds.iter().take(n) {
        let mut s = *s;
        bounds.clamp(&mut s);
        x.push(s);
    }
    while x.len() < n {
        let mut s = *centre;
        for d in 0..POSE_LEN {
            s.0[d] += spread.0[d] * (2.0 * rng.random::<f32>() - 1.0);
        }
        bounds.clamp(&mut s);
        x.push(s);
    }
    x
}

fn argmin(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &s) in v.iter().enumerate() {
        if s < v[best] || (v[best].is_nan() && !s.is_nan()) {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn constriction_matches_clerc_kennedy() {
        let chi = PsoOptions::default().constriction();
        assert!((chi - 0.7298).abs() < 1e-3, "{chi}");
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn finds_the_minimum_of_a_shifted_bowl_inside_the_bounds() {
        let mut target = PoseVec::ZERO;
        *target.root_mm_mut() = [40.0, -25.0, 3010.0];
        target.quat_xyzw_mut()[3] = 1.0;
        for (i, t) in target.angles_mut().iter_mut().enumerate() {
            let (lo, hi) = ANGLE_LIMITS[i];
            *t = lo + 0.3 * (hi - lo);
        }
        let mut centre = PoseVec::ZERO;
        centre.root_mm_mut()[2] = 3000.0;
        centre.quat_xyzw_mut()[3] = 1.0;
        let bounds = Bounds::around(&centre, [200.0; 3], 0.2);
        let spread = PoseVec(std::array::from_fn(|d| if d < 3 { 100.0 } else { 0.3 }));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Canonical PSO: on a smooth bowl the perturbations only add noise.
        let opts = PsoOptions {
            particles: 48,
            generations: 200,
            perturb: false,
            ..PsoOptions::default()
        };
        let out = minimise(
            &opts,
            &bounds,
            &centre,
            &spread,
            &[],
            &mut rng,
            |xs, out| {
                for (x, o) in xs.iter().zip(out.iter_mut()) {
                    let (x, t) = (&x.0, &target.0);
                    let (lo, hi) = (&bounds.lo.0, &bounds.hi.0);
                    let pos: f32 = (0..3).map(|d| ((x[d] - t[d]) / 100.0).powi(2)).sum();
                    // Each angle scaled by its range, so every dimension matters alike.
                    let ang: f32 = (7..POSE_LEN)
                        .map(|d| ((x[d] - t[d]) / (hi[d] - lo[d])).powi(2))
                        .sum();
                    *o = pos + ang;
                }
            },
        );
        assert_eq!(out.evaluations, 48 * 200);
        let (best, target) = (&out.best.0, &target.0);
        let (lo, hi) = (&bounds.lo.0, &bounds.hi.0);
        for d in 0..3 {
            assert!((best[d] - target[d]).abs() < 2.0, "dim {d}: {}", best[d]);
        }
        for d in 7..POSE_LEN {
            let range = hi[d] - lo[d];
            assert!(
                (best[d] - target[d]).abs() < 0.05 * range,
                "angle {d}: {} vs {}",
                best[d],
                target[d]
            );
            assert!(best[d] >= lo[d] && best[d] <= hi[d]);
        }
    }

    #[test]
    fn a_minimum_outside_the_bounds_ends_on_the_bound() {
        let mut centre = PoseVec::ZERO;
        centre.quat_xyzw_mut()[3] = 1.0;
        let bounds = Bounds::around(&centre, [50.0; 3], 0.1);
        let spread = PoseVec::splat(0.1);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let out = minimise(
            &PsoOptions::default(),
            &bounds,
            &centre,
            &spread,
            &[],
            &mut rng,
            |xs, out| {
                for (x, o) in xs.iter().zip(out.iter_mut()) {
                    *o = (x.root_mm()[0] - 500.0).abs();
                }
            },
        );
        let x = out.best.root_mm()[0];
        assert!((x - 50.0).abs() < 1e-3, "{x}");
    }

    #[test]
    fn a_perturbation_disturbs_one_limb_of_a_copy_of_the_best() {
        let mut centre = PoseVec::ZERO;
        centre.quat_xyzw_mut()[3] = 1.0;
        let bounds = Bounds::around(&centre, [100.0; 3], 0.2);
        let spread = PoseVec::splat(0.2);
        let opts = PsoOptions {
            particles: 16,
            generations: 4,
            perturb_share: 1.0,
            perturb_until: 1.0,
            ..PsoOptions::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        // The best state evaluated so far is the swarm's best when generation 3 perturbs.
        let mut best: (f32, PoseVec) = (f32::INFINITY, centre);
        let mut calls = 0;
        minimise(
            &opts,
            &bounds,
            &centre,
            &spread,
            &[],
            &mut rng,
            |xs, out| {
                calls += 1;
                if calls == 4 {
                    // Every particle but the best one (which moves on its own, if at all) is the
                    // best state with at most one limb's angles changed.
                    let one_limb = xs
                        .iter()
                        .filter(|x| {
                            let differs: Vec<usize> =
                                (0..POSE_LEN).filter(|&d| x.0[d] != best.1.0[d]).collect();
                            Limb::ALL.iter().any(|l| {
                                differs
                                    .iter()
                                    .all(|&d| d >= 7 && l.angles().contains(&(d - 7)))
                            })
                        })
                        .count();
                    assert!(one_limb >= xs.len() - 1, "{one_limb} of {}", xs.len());
                }
                for (x, o) in xs.iter().zip(out.iter_mut()) {
                    *o = x.0.iter().map(|v| v * v).sum::<f32>() + x.0[0].sin();
                    if *o < best.0 {
                        best = (*o, *x);
                    }
                }
            },
        );
        assert_eq!(calls, 4);
    }
}
