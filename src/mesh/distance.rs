//! Distances from points to a triangle mesh's surface, with a uniform grid over the triangles so
//! that evaluating hundreds of thousands of points (Chamfer distances, overlay checks) stays fast.

use super::Mesh;
use nalgebra::Point3;
use std::collections::HashMap;

/// The closest point to `p` on triangle `abc` (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn closest_on_triangle(
    p: &Point3<f32>,
    a: &Point3<f32>,
    b: &Point3<f32>,
    c: &Point3<f32>,
) -> Point3<f32> {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// A mesh indexed for closest-point queries.
pub struct SurfaceIndex<'a> {
    mesh: &'a Mesh,
    cell: f32,
    cells: HashMap<(i32, i32, i32), Vec<u32>>,
}

impl<'a> SurfaceIndex<'a> {
    /// Indexes `mesh` with cubic cells of about twice its mean edge length.
    pub fn new(mesh: &'a Mesh) -> Self {
        let mut total = 0.0f64;
        let mut n = 0usize;
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            total += ((b - a).norm() + (c - b).norm() + (a - c).norm()) as f64;
            n += 3;
        }
        let cell = ((total / n.max(1) as f64) as f32 * 2.0).max(1.0);
        let mut cells: HashMap<(i32, i32, i32), Vec<u32>> = HashMap::new();
        for (ti, t) in mesh.triangles.iter().enumerate() {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            let lo = a.inf(&b).inf(&c);
            let hi = a.sup(&b).sup(&c);
            let (l, h) = (key(&lo, cell), key(&hi, cell));
            for x in l.0..=h.0 {
                for y in l.1..=h.1 {
                    for z in l.2..=h.2 {
                        cells.entry((x, y, z)).or_default().push(ti as u32);
                    }
                }
            }
        }
        SurfaceIndex { mesh, cell, cells }
    }

    /// The closest surface point to `p` and its distance, searching shells of cells outwards
    /// until no nearer triangle can exist. `None` for an empty mesh.
    pub fn closest(&self, p: &Point3<f32>) -> Option<(Point3<f32>, f32)> {
        if self.mesh.triangles.is_empty() {
            return None;
        }
        let k = key(p, self.cell);
        let mut best: Option<(Point3<f32>, f32)> = None;
        let max_ring = 1 + (self.cells.len() as f32).cbrt() as i32 * 4 + 64;
        for r in 0..max_ring {
            // Triangles in ring r are at least (r - 1) cells away.
            if best.is_some_and(|(_, d)| d < (r as f32 - 1.0) * self.cell) {
                break;
            }
            for x in -r..=r {
                for y in -r..=r {
                    for z in -r..=r {
                        if x.abs().max(y.abs()).max(z.abs()) != r {
                            continue;
                        }
                        let Some(list) = self.cells.get(&(k.0 + x, k.1 + y, k.2 + z)) else {
                            continue;
                        };
                        for &ti in list {
                            let [a, b, c] = self.mesh.triangles[ti as usize]
                                .map(|i| self.mesh.positions[i as usize]);
                            let q = closest_on_triangle(p, &a, &b, &c);
                            let d = (q - p).norm();
                            if best.is_none_or(|(_, bd)| d < bd) {
                                best = Some((q, d));
                            }
                        }
                    }
                }
            }
        }
        best.or_else(|| self.brute_force(p))
    }

    fn brute_force(&self, p: &Point3<f32>) -> Option<(Point3<f32>, f32)> {
        self.mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.mesh.positions[i as usize]);
                let q = closest_on_triangle(p, &a, &b, &c);
                (q, (q - p).norm())
            })
            .min_by(|x, y| x.1.total_cmp(&y.1))
    }

    /// Distances of many points, in parallel.
    pub fn distances(&self, points: &[Point3<f32>]) -> Vec<f32> {
        use rayon::prelude::*;
        points
            .par_iter()
            .map(|p| self.closest(p).map_or(f32::INFINITY, |(_, d)| d))
            .collect()
    }
}

fn key(p: &Point3<f32>, cell: f32) -> (i32, i32, i32) {
    let f = |v: f32| (v / cell).floor() as i32;
    (f(p.x), f(p.y), f(p.z))
}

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
    use nalgebra::Vector3;

    #[test]
    fn distance_to_a_box_matches_geometry() {
        let m = Mesh::cuboid(Point3::origin(), Vector3::new(100.0, 100.0, 100.0));
        let idx = SurfaceIndex::new(&m);
        let (_, d) = idx.closest(&Point3::new(80.0, 0.0, 0.0)).unwrap();
        assert!((d - 30.0).abs() < 1e-4);
        let (_, d) = idx.closest(&Point3::new(60.0, 60.0, 0.0)).unwrap();
        assert!((d - 200f32.sqrt()).abs() < 1e-3);
        let (_, d) = idx.closest(&Point3::new(0.0, 0.0, 10.0)).unwrap();
        assert!(
            (d - 40.0).abs() < 1e-4,
            "inside: distance to the nearest face"
        );
        let (_, d) = idx.closest(&Point3::new(5000.0, 0.0, 0.0)).unwrap();
        assert!((d - 4950.0).abs() < 1e-2, "far away");
        let s = sample_surface(&m, 5.0);
        assert!(
            (s.len() as f32 - 60000.0 / 25.0).abs() < 10.0,
            "{}",
            s.len()
        );
        assert!(idx.distances(&s).iter().all(|d| *d < 1e-3));
    }
}
