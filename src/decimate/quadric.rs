//! Garland-Heckbert error quadrics: the sum of squared distances to a set of planes, as a
//! symmetric 4x4 form, in f64 because the error is a small difference of large terms.

use std::ops::{Add, AddAssign};

/// `x^T A x + 2 b.x + c` with `A` symmetric (upper triangle stored), plus the area behind the
/// surface planes so that errors can be normalised to a mean squared distance (mm^2).
///
/// Aligned to 32 bytes (96 in all) so that one always spans exactly two cache lines: the
/// collapse loop's cost evaluations wait on loading two of them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(align(32))]
pub struct Quadric {
    a00: f64,
    a01: f64,
    a02: f64,
    a11: f64,
    a12: f64,
    a22: f64,
    b0: f64,
    b1: f64,
    b2: f64,
    c: f64,
    /// Sum of the surface areas (mm^2) of the face planes; penalty planes add none.
    pub area_mm2: f64,
}

impl Quadric {
    /// `weight * (n.x + d)^2` for a unit normal `n`; `area_mm2` is what it adds to the
    /// normalisation (the face area for surface planes, zero for boundary penalties).
    pub fn plane(n: [f64; 3], d: f64, weight: f64, area_mm2: f64) -> Self {
        let [x, y, z] = n;
        Quadric {
            a00: weight * x * x,
            a01: weight * x * y,
            a02: weight * x * z,
            a11: weight * y * y,
            a12: weight * y * z,
            a22: weight * z * z,
            b0: weight * x * d,
            b1: weight * y * d,
            b2: weight * z * d,
            c: weight * d * d,
            area_mm2,
        }
    }

    /// Weighted sum of squared plane distances at `p` (clamped at zero against round-off).
    pub fn error(&self, p: [f64; 3]) -> f64 {
        let [x, y, z] = p;
        let e = x * (self.a00 * x + 2.0 * (self.a01 * y + self.a02 * z + self.b0))
            + y * (self.a11 * y + 2.0 * (self.a12 * z + self.b1))
            + z * (self.a22 * z + 2.0 * self.b2)
            + self.c;
        e.max(0.0)
    }

    /// `A`, the Hessian of the error up to a factor 2, as a full 3x3 matrix.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.a00, self.a01, self.a02],
            [self.a01, self.a11, self.a12],
            [self.a02, self.a12, self.a22],
        ]
    }

    /// `A p + b`, the gradient of the error at `p` up to a factor 2.
    pub fn half_gradient(&self, p: [f64; 3]) -> [f64; 3] {
        let [x, y, z] = p;
        [
            self.a00 * x + self.a01 * y + self.a02 * z + self.b0,
            self.a01 * x + self.a11 * y + self.a12 * z + self.b1,
            self.a02 * x + self.a12 * y + self.a22 * z + self.b2,
        ]
    }

    /// The point of least error, when `A` is well enough conditioned for it to mean something.
    /// `det / trace^3` bounds the ratio of the smallest to the largest eigenvalue from above,
    /// so a tiny value flags a (numerically) flat or straight neighbourhood.
    pub fn minimiser(&self) -> Option<[f64; 3]> {
        let (a00, a01, a02, a11, a12, a22) =
            (self.a00, self.a01, self.a02, self.a11, self.a12, self.a22);
        let c00 = a11 * a22 - a12 * a12;
        let c01 = a02 * a12 - a01 * a22;
        let c02 = a01 * a12 - a02 * a11;
        let det = a00 * c00 + a01 * c01 + a02 * c02;
        let trace = a00 + a11 + a22;
        let conditioned = trace > 0.0 && det.abs() > 1e-10 * trace * trace * trace;
        if !conditioned {
            return None;
        }
        let c11 = a00 * a22 - a02 * a02;
        let c12 = a01 * a02 - a00 * a12;
        let c22 = a00 * a11 - a01 * a01;
        let inv = 1.0 / det;
        let (b0, b1, b2) = (-self.b0, -self.b1, -self.b2);
        let x = [
            (c00 * b0 + c01 * b1 + c02 * b2) * inv,
            (c01 * b0 + c11 * b1 + c12 * b2) * inv,
            (c02 * b0 + c12 * b1 + c22 * b2) * inv,
        ];
        x.iter().all(|v| v.is_finite()).then_some(x)
    }
}

impl Quadric {
    /// The error of `p` measured after the affine map `p -> m p + t`: the quadric of a posed
    /// surface pulled back into the rest frame through one vertex's skinning transform.
    pub fn pulled_back(&self, m: [[f64; 3]; 3], t: [f64; 3]) -> Quadric {
        let a = self.matrix();
        let b = [self.b0, self.b1, self.b2];
        // A m (3x3), then m^T (A m).
        let mut am = [[0.0f64; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                am[i][j] = (0..3).map(|k| a[i][k] * m[k][j]).sum();
            }
        }
        let mut ar = [[0.0f64; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                ar[i][j] = (0..3).map(|k| m[k][i] * am[k][j]).sum();
            }
        }
        // m^T (A t + b), and t^T A t + 2 b.t + c.
        let at_b: [f64; 3] =
            std::array::from_fn(|i| (0..3).map(|k| a[i][k] * t[k]).sum::<f64>() + b[i]);
        let br: [f64; 3] = std::array::from_fn(|i| (0..3).map(|k| m[k][i] * at_b[k]).sum());
        let c = (0..3)
            .map(|i| t[i] * ((0..3).map(|k| a[i][k] * t[k]).sum::<f64>() + 2.0 * b[i]))
            .sum::<f64>()
            + self.c;
        Quadric {
            a00: ar[0][0],
            a01: ar[0][1],
            a02: ar[0][2],
            a11: ar[1][1],
            a12: ar[1][2],
            a22: ar[2][2],
            b0: br[0],
            b1: br[1],
            b2: br[2],
            c,
            area_mm2: self.area_mm2,
        }
    }

    /// Every term times `s` (the area too, so normalised errors are unchanged).
    pub fn scaled(mut self, s: f64) -> Quadric {
        for v in [
            &mut self.a00,
            &mut self.a01,
            &mut self.a02,
            &mut self.a11,
            &mut self.a12,
            &mut self.a22,
            &mut self.b0,
            &mut self.b1,
            &mut self.b2,
            &mut self.c,
            &mut self.area_mm2,
        ] {
            *v *= s;
        }
        self
    }
}

impl AddAssign for Quadric {
    fn add_assign(&mut self, o: Quadric) {
        self.a00 += o.a00;
        self.a01 += o.a01;
        self.a02 += o.a02;
        self.a11 += o.a11;
        self.a12 += o.a12;
        self.a22 += o.a22;
        self.b0 += o.b0;
        self.b1 += o.b1;
        self.b2 += o.b2;
        self.c += o.c;
        self.area_mm2 += o.area_mm2;
    }
}

impl Add for Quadric {
    type Output = Quadric;
    fn add(mut self, o: Quadric) -> Quadric {
        self += o;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_planes_meet_at_their_corner() {
        // x = 1, y = 2, z = 3.
        let q = Quadric::plane([1.0, 0.0, 0.0], -1.0, 1.0, 1.0)
            + Quadric::plane([0.0, 1.0, 0.0], -2.0, 2.0, 1.0)
            + Quadric::plane([0.0, 0.0, 1.0], -3.0, 3.0, 1.0);
        let p = q.minimiser().unwrap();
        for (a, b) in p.iter().zip([1.0, 2.0, 3.0]) {
            assert!((a - b).abs() < 1e-12, "{p:?}");
        }
        assert!(q.error(p) < 1e-12);
        // One mm off along z costs weight 3, normalised by the area 3.
        assert!((q.error([1.0, 2.0, 4.0]) / q.area_mm2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_pulled_back_quadric_measures_the_mapped_point() {
        // Planes of a posed corner at (1, 2, 3); the pose turns a quarter about z and shifts.
        let q = Quadric::plane([1.0, 0.0, 0.0], -1.0, 1.0, 1.0)
            + Quadric::plane([0.0, 1.0, 0.0], -2.0, 2.0, 1.0)
            + Quadric::plane([0.3, 0.4, 0.5], 0.7, 1.5, 1.0);
        let m = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let t = [5.0, -2.0, 1.5];
        let r = q.pulled_back(m, t);
        for p in [[0.0, 0.0, 0.0], [1.0, -2.0, 0.5], [-3.0, 4.0, 10.0]] {
            let mapped: [f64; 3] =
                std::array::from_fn(|i| (0..3).map(|k| m[i][k] * p[k]).sum::<f64>() + t[i]);
            assert!((r.error(p) - q.error(mapped)).abs() < 1e-9, "{p:?}");
        }
        assert_eq!(r.area_mm2, q.area_mm2);
    }

    #[test]
    fn a_single_plane_has_no_minimiser() {
        let q = Quadric::plane([0.0, 0.0, 1.0], 0.0, 5.0, 5.0);
        assert!(q.minimiser().is_none());
    }
}
