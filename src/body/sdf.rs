//! Signed distance primitives (negative inside, mm) and the smooth union that blends them into a
//! body surface.

use nalgebra::{Point3, Vector3};

/// Polynomial smooth minimum: equals `min(a, b)` when they differ by more than `k`, and rounds the
/// crease between them within `k` (mm).
pub fn smooth_min(a: f32, b: f32, k: f32) -> f32 {
    if k <= 0.0 {
        return a.min(b);
    }
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

/// A primitive shape and how far a point is from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// A cone with rounded ends: spheres of radius `ra` at `a` and `rb` at `b`, tangent-joined.
    RoundCone {
        a: Point3<f32>,
        b: Point3<f32>,
        ra: f32,
        rb: f32,
    },
    /// An axis-aligned ellipsoid (in its own frame, given by `axes`, an orthonormal basis).
    Ellipsoid {
        centre: Point3<f32>,
        radii: Vector3<f32>,
        axes: [Vector3<f32>; 3],
    },
}

impl Primitive {
    pub fn ellipsoid(centre: Point3<f32>, radii: Vector3<f32>) -> Self {
        Primitive::Ellipsoid {
            centre,
            radii,
            axes: [Vector3::x(), Vector3::y(), Vector3::z()],
        }
    }

    pub fn capsule(a: Point3<f32>, b: Point3<f32>, r: f32) -> Self {
        Primitive::RoundCone { a, b, ra: r, rb: r }
    }

    /// Signed distance (exact for round cones, a close bound for ellipsoids), mm.
    pub fn distance(&self, p: &Point3<f32>) -> f32 {
        match *self {
            Primitive::RoundCone { a, b, ra, rb } => round_cone(p, &a, &b, ra, rb),
            Primitive::Ellipsoid {
                centre,
                radii,
                axes,
            } => {
                let d = p - centre;
                let q = Vector3::new(d.dot(&axes[0]), d.dot(&axes[1]), d.dot(&axes[2]));
                let k0 = q.component_div(&radii).norm();
                let k1 = q.component_div(&radii.component_mul(&radii)).norm();
                if k1 < 1e-12 {
                    -radii.min()
                } else {
                    k0 * (k0 - 1.0) / k1
                }
            }
        }
    }

    /// Bounds of the primitive, mm.
    pub fn bounds(&self) -> (Point3<f32>, Point3<f32>) {
        match *self {
            Primitive::RoundCone { a, b, ra, rb } => {
                let r = Vector3::repeat(ra.max(rb));
                (a.inf(&b) - r, a.sup(&b) + r)
            }
            Primitive::Ellipsoid {
                centre,
                radii,
                axes,
            } => {
                // Extent of a rotated ellipsoid along each world axis.
                let mut ext = Vector3::zeros();
                for w in 0..3 {
                    ext[w] = (0..3)
                        .map(|i| (axes[i][w] * radii[i]).powi(2))
                        .sum::<f32>()
                        .sqrt();
                }
                (centre - ext, centre + ext)
            }
        }
    }
}

/// Exact distance to a round cone (after Inigo Quilez's derivation).
fn round_cone(p: &Point3<f32>, a: &Point3<f32>, b: &Point3<f32>, r1: f32, r2: f32) -> f32 {
    let ba = b - a;
    let l2 = ba.norm_squared();
    if l2 < 1e-9 {
        return (p - a).norm() - r1.max(r2);
    }
    let rr = r1 - r2;
    let a2 = l2 - rr * rr;
    if a2 <= 0.0 {
        // One sphere swallows the other.
        return ((p - a).norm() - r1).min((p - b).norm() - r2);
    }
    let il2 = 1.0 / l2;
    let pa = p - a;
    let y = pa.dot(&ba);
    let z = y - l2;
    let x2 = (pa * l2 - ba * y).norm_squared();
    let y2 = y * y * l2;
    let z2 = z * z * l2;
    let k = rr.signum() * rr * rr * x2;
    if z.signum() * a2 * z2 > k {
        return (x2 + z2).sqrt() * il2 - r2;
    }
    if y.signum() * a2 * y2 < k {
        return (x2 + y2).sqrt() * il2 - r1;
    }
    ((x2 * a2 * il2).sqrt() + y * rr) * il2 - r1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_cone_distance_is_exact_on_its_axis_and_sides() {
        let c = Primitive::RoundCone {
            a: Point3::origin(),
            b: Point3::new(0.0, 100.0, 0.0),
            ra: 20.0,
            rb: 10.0,
        };
        assert!((c.distance(&Point3::new(0.0, -30.0, 0.0)) - 10.0).abs() < 1e-3);
        assert!((c.distance(&Point3::new(0.0, 130.0, 0.0)) - 20.0).abs() < 1e-3);
        // Equal radii: a capsule, distance from the axis minus the radius.
        let cap = Primitive::capsule(Point3::origin(), Point3::new(100.0, 0.0, 0.0), 15.0);
        assert!((cap.distance(&Point3::new(50.0, 40.0, 0.0)) - 25.0).abs() < 1e-3);
        assert!((cap.distance(&Point3::new(50.0, 0.0, 0.0)) + 15.0).abs() < 1e-3);
    }

    #[test]
    fn ellipsoid_distance_is_zero_on_the_surface() {
        let e = Primitive::ellipsoid(Point3::new(1.0, 2.0, 3.0), Vector3::new(30.0, 20.0, 10.0));
        for p in [
            Point3::new(31.0, 2.0, 3.0),
            Point3::new(1.0, -18.0, 3.0),
            Point3::new(1.0, 2.0, 13.0),
        ] {
            assert!(e.distance(&p).abs() < 1e-3, "{p}");
        }
        assert!((e.distance(&Point3::new(1.0, 2.0, 23.0)) - 10.0).abs() < 0.5);
    }

    #[test]
    fn smooth_min_is_min_far_apart() {
        assert_eq!(smooth_min(1.0, 50.0, 10.0), 1.0);
        assert!(smooth_min(5.0, 5.0, 10.0) < 5.0);
    }
}
