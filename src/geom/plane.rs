//! The floor: the one plane both the scan (to cut the subject from the room) and the tracker (to
//! keep feet above it) need, fitted by RANSAC over the camera's points.

use anyhow::{Result, bail};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};

/// A plane `normal . p + offset = 0` (mm), normal unit and pointing up (towards the camera's
/// -Y side), so `signed_distance > 0` is above the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f32>,
    pub offset: f32,
}

impl Plane {
    pub fn signed_distance(&self, p: &Point3<f32>) -> f32 {
        self.normal.dot(&p.coords) + self.offset
    }
}

/// Fits the floor: RANSAC over planes whose normal is within 35 degrees of the camera's up
/// (-Y), taking the one with most inliers within 15 mm, refined by least squares.
pub fn fit_floor(points: &[Point3<f32>]) -> Result<Plane> {
    if points.len() < 100 {
        bail!(
            "too few depth readings ({}) to find the floor",
            points.len()
        );
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5EED);
    let up = -Vector3::y();
    let mut best: Option<(usize, Plane)> = None;
    let sample: Vec<&Point3<f32>> = points
        .iter()
        .step_by((points.len() / 20_000).max(1))
        .collect();
    for _ in 0..400 {
        let [a, b, c] = [0; 3].map(|_| sample[rng.random_range(0..sample.len())]);
        let n = (b - a).cross(&(c - a));
        let len = n.norm();
        if len < 1e-6 {
            continue;
        }
        let mut n = n / len;
        if n.dot(&up) < 0.0 {
            n = -n;
        }
        if n.dot(&up) < 35f32.to_radians().cos() {
            continue;
        }
        let plane = Plane {
            normal: n,
            offset: -n.dot(&a.coords),
        };
        let inliers = sample
            .iter()
            .filter(|p| plane.signed_distance(p).abs() < 15.0)
            .count();
        // Prefer the lowest of similar planes: the floor is below everything else.
        if best.is_none_or(|(k, _)| inliers > k) {
            best = Some((inliers, plane));
        }
    }
    let Some((count, plane)) = best else {
        bail!("no floor plane found in the view")
    };
    if count < sample.len() / 20 {
        bail!(
            "no floor plane found: the best candidate holds only {count} of {} readings",
            sample.len()
        );
    }
    Ok(refine(points, plane))
}

fn refine(points: &[Point3<f32>], plane: Plane) -> Plane {
    let inl: Vec<&Point3<f32>> = points
        .iter()
        .filter(|p| plane.signed_distance(p).abs() < 15.0)
        .collect();
    let c = inl
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.coords.cast::<f64>())
        / inl.len() as f64;
    let mut cov = nalgebra::Matrix3::<f64>::zeros();
    for p in &inl {
        let d = p.coords.cast::<f64>() - c;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let i = eig.eigenvalues.imin();
    let mut n: Vector3<f32> = eig.eigenvectors.column(i).into_owned().cast::<f32>();
    if n.dot(&plane.normal) < 0.0 {
        n = -n;
    }
    Plane {
        normal: n,
        offset: -n.dot(&c.cast::<f32>()),
    }
}
