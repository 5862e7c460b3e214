//! What Chamfer distances between two surfaces are made of besides the closest points
//! (`mesh::closest`): points spread evenly over a surface, and the summary the reports print.

use super::Mesh;
use nalgebra::Point3;

/// Points spread over the surface, about one per `spacing_mm` squared, deterministic.
pub fn sample_surface(mesh: &Mesh, spacing_mm: f32) -> Vec<Point3<f32>> {
    let mut out = Vec::new();
    let area_per = spacing_mm * spacing_mm;
    let mut carry = 0.0f32;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        let area = (b - a).cross(&(c - a)).norm() / 2.0;
        carry += area / area_per;
        // A fixed barycentric pattern per triangle, as many points as its area earns.
        let mut k = 0u32;
        while carry >= 1.0 {
            let (u, v) = halton(k);
            let (u, v) = if u + v > 1.0 {
                (1.0 - u, 1.0 - v)
            } else {
                (u, v)
            };
            out.push(a + (b - a) * u + (c - a) * v);
            carry -= 1.0;
            k += 1;
        }
    }
    out
}

fn halton(i: u32) -> (f32, f32) {
    let h = |mut i: u32, base: u32| {
        let (mut f, mut r) = (1.0f32, 0.0f32);
        i += 1;
        while i > 0 {
            f /= base as f32;
            r += f * (i % base) as f32;
            i /= base;
        }
        r
    };
    (h(i, 2), h(i, 3))
}

/// Mean and 95th percentile of distances (mm).
pub fn summary(mut d: Vec<f32>) -> (f32, f32) {
    if d.is_empty() {
        return (f32::NAN, f32::NAN);
    }
    d.sort_by(|a, b| a.total_cmp(b));
    let mean = d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64;
    let p95 = d[((d.len() - 1) as f32 * 0.95).round() as usize];
    (mean as f32, p95)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::closest::TriangleIndex;
    use nalgebra::Vector3;

    #[test]
    fn samples_cover_a_box_evenly_and_lie_on_it() {
        let m = Mesh::cuboid(Point3::origin(), Vector3::new(100.0, 100.0, 100.0));
        let idx = TriangleIndex::of_mesh(&m);
        let s = sample_surface(&m, 5.0);
        assert!(
            (s.len() as f32 - 60000.0 / 25.0).abs() < 10.0,
            "{}",
            s.len()
        );
        assert!(idx.distances(&s).iter().all(|d| *d < 1e-3));
    }
}
