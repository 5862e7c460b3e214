//! Closest points on a triangle mesh, for everything that measures a surface against another:
//! the demo report's and the tests' Chamfer and Hausdorff distances, the rig's fit and its
//! weight transfer (which triangle, and where on it). One grid serves them all so that they agree
//! to the bit on what "the distance to a surface" is and share one tuned search.

use super::Mesh;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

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

/// Where a query point's closest surface point lies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub triangle: usize,
    pub point: Point3<f32>,
    /// Barycentric coordinates of `point` in the triangle's vertex order.
    pub bary: [f32; 3],
    pub distance: f32,
}

/// Triangles binned in a dense uniform grid (compressed rows): on a 430k-triangle body it built
/// in 60% of the time and answered in half the time of the hashed cells it replaced
/// (`benches/closest.rs`), and it names the triangle and the barycentric coordinates that
/// weight transfer needs.
pub struct TriangleIndex<'a> {
    positions: &'a [Point3<f32>],
    triangles: &'a [[u32; 3]],
    origin: Point3<f32>,
    cell: f32,
    dims: [usize; 3],
    start: Vec<u32>,
    items: Vec<u32>,
}

/// Cells the grid may have at most: bounds memory on sparse, far-flung meshes.
const MAX_CELLS: f32 = 4.0e6;

impl<'a> TriangleIndex<'a> {
    /// The index of a mesh's triangles.
    pub fn of_mesh(mesh: &'a Mesh) -> Self {
        Self::new(&mesh.positions, &mesh.triangles)
    }

    /// Indexes the triangles with cells of one and a half mean edge lengths.
    pub fn new(positions: &'a [Point3<f32>], triangles: &'a [[u32; 3]]) -> Self {
        let mut lo = Point3::new(f32::INFINITY, f32::INFINITY, f32::INFINITY);
        let mut hi = -lo;
        let mut edge_sum = 0.0f64;
        for t in triangles {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            lo = lo.inf(&a.inf(&b).inf(&c));
            hi = hi.sup(&a.sup(&b).sup(&c));
            edge_sum += ((b - a).norm() + (c - b).norm() + (a - c).norm()) as f64;
        }
        if triangles.is_empty() {
            lo = Point3::origin();
            hi = Point3::origin();
        }
        let size = hi - lo;
        let mean_edge = (edge_sum / (3 * triangles.len()).max(1) as f64) as f32;
        let volume_cell = ((size.x + 1.0) * (size.y + 1.0) * (size.z + 1.0) / MAX_CELLS).cbrt();
        let cell = (1.5 * mean_edge).max(volume_cell).max(1.0);
        let dims = [0, 1, 2].map(|k| ((size[k] / cell).floor() as usize + 1).max(1));
        let cell_of = |p: &Point3<f32>| -> [usize; 3] {
            [0, 1, 2].map(|k| (((p[k] - lo[k]) / cell).floor().max(0.0) as usize).min(dims[k] - 1))
        };
        let flat = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
        let n_cells = dims[0] * dims[1] * dims[2];
        let mut count = vec![0u32; n_cells + 1];
        let ranges: Vec<([usize; 3], [usize; 3])> = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                (cell_of(&a.inf(&b).inf(&c)), cell_of(&a.sup(&b).sup(&c)))
            })
            .collect();
        for (l, h) in &ranges {
            for z in l[2]..=h[2] {
                for y in l[1]..=h[1] {
                    for x in l[0]..=h[0] {
                        count[flat([x, y, z]) + 1] += 1;
                    }
                }
            }
        }
        for i in 0..n_cells {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut items = vec![0u32; count[n_cells] as usize];
        for (ti, (l, h)) in ranges.iter().enumerate() {
            for z in l[2]..=h[2] {
                for y in l[1]..=h[1] {
                    for x in l[0]..=h[0] {
                        let f = flat([x, y, z]);
                        items[fill[f] as usize] = ti as u32;
                        fill[f] += 1;
                    }
                }
            }
        }
        TriangleIndex {
            positions,
            triangles,
            origin: lo,
            cell,
            dims,
            start: count,
            items,
        }
    }

    /// The closest point on the surface, searching rings of cells outwards until no unvisited
    /// triangle can be nearer. `None` for a mesh without triangles.
    pub fn closest(&self, p: &Point3<f32>) -> Option<Hit> {
        let (triangle, point, distance) = self.nearest(p)?;
        let [a, b, c] = self.triangles[triangle].map(|i| self.positions[i as usize]);
        Some(Hit {
            triangle,
            point,
            bary: barycentric(&point, &a, &b, &c),
            distance,
        })
    }

    /// Distances of many points to the surface, in parallel; infinite for a mesh without
    /// triangles (a Chamfer summary then says so rather than reading 0).
    pub fn distances(&self, points: &[Point3<f32>]) -> Vec<f32> {
        points
            .par_iter()
            .map(|p| self.nearest(p).map_or(f32::INFINITY, |(_, _, d)| d))
            .collect()
    }

    /// The closest triangle, the point on it and the distance.
    fn nearest(&self, p: &Point3<f32>) -> Option<(usize, Point3<f32>, f32)> {
        if self.triangles.is_empty() {
            return None;
        }
        let d = self.dims.map(|d| d as i64);
        // The clamped cell holds p's projection onto the grid box; projection onto a box never
        // lengthens distances, so the ring bound below holds for outside points too.
        let c = [0, 1, 2]
            .map(|k| (((p[k] - self.origin[k]) / self.cell).floor() as i64).clamp(0, d[k] - 1));
        // How far p lies inside its own cell: everything within that plus r rings has been
        // visited after ring r (no margin for a point outside the grid).
        let margin = (0..3)
            .map(|k| {
                let o = p[k] - self.origin[k] - c[k] as f32 * self.cell;
                if (0.0..=self.cell).contains(&o) {
                    o.min(self.cell - o)
                } else {
                    0.0
                }
            })
            .fold(f32::INFINITY, f32::min);
        let mut best: Option<(usize, Point3<f32>, f32)> = None;
        let max_ring = d[0].max(d[1]).max(d[2]);
        for r in 0..=max_ring {
            let mut visit = |x: i64, y: i64, z: i64| {
                let f = ((z * d[1] + y) * d[0] + x) as usize;
                let (s, e) = (self.start[f] as usize, self.start[f + 1] as usize);
                for &ti in &self.items[s..e] {
                    let [a, b, cc] =
                        self.triangles[ti as usize].map(|i| self.positions[i as usize]);
                    let q = closest_on_triangle(p, &a, &b, &cc);
                    let dist = (q - p).norm();
                    if best.is_none_or(|(_, _, bd)| dist < bd) {
                        best = Some((ti as usize, q, dist));
                    }
                }
            };
            for z in (c[2] - r).max(0)..=(c[2] + r).min(d[2] - 1) {
                for y in (c[1] - r).max(0)..=(c[1] + r).min(d[1] - 1) {
                    if (z - c[2]).abs() == r || (y - c[1]).abs() == r {
                        for x in (c[0] - r).max(0)..=(c[0] + r).min(d[0] - 1) {
                            visit(x, y, z);
                        }
                    } else {
                        if c[0] - r >= 0 {
                            visit(c[0] - r, y, z);
                        }
                        if c[0] + r < d[0] {
                            visit(c[0] + r, y, z);
                        }
                    }
                }
            }
            if best.is_some_and(|(_, _, bd)| bd <= r as f32 * self.cell + margin) {
                break;
            }
        }
        best
    }

    /// Unit normal of a triangle (counter-clockwise = outward); zero when degenerate.
    pub fn normal(&self, triangle: usize) -> Vector3<f32> {
        let [a, b, c] = self.triangles[triangle].map(|i| self.positions[i as usize]);
        (b - a)
            .cross(&(c - a))
            .try_normalize(1e-12)
            .unwrap_or_else(Vector3::zeros)
    }

    pub fn triangle(&self, triangle: usize) -> [u32; 3] {
        self.triangles[triangle]
    }
}

/// Barycentric coordinates of a point on (or near) triangle abc, clamped and renormalised.
pub fn barycentric(p: &Point3<f32>, a: &Point3<f32>, b: &Point3<f32>, c: &Point3<f32>) -> [f32; 3] {
    let (v0, v1, v2) = (b - a, c - a, p - a);
    let (d00, d01, d11) = (v0.dot(&v0), v0.dot(&v1), v1.dot(&v1));
    let (d20, d21) = (v2.dot(&v0), v2.dot(&v1));
    let den = d00 * d11 - d01 * d01;
    if den.abs() < 1e-12 {
        return [1.0, 0.0, 0.0];
    }
    let v = ((d11 * d20 - d01 * d21) / den).max(0.0);
    let w = ((d00 * d21 - d01 * d20) / den).max(0.0);
    let u = (1.0 - v - w).max(0.0);
    let s = u + v + w;
    [u / s, v / s, w / s]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_to_a_box_matches_geometry() {
        let m = Mesh::cuboid(Point3::origin(), Vector3::new(100.0, 100.0, 100.0));
        let idx = TriangleIndex::of_mesh(&m);
        let d = |p: Point3<f32>| idx.closest(&p).unwrap().distance;
        assert!((d(Point3::new(80.0, 0.0, 0.0)) - 30.0).abs() < 1e-4);
        assert!((d(Point3::new(60.0, 60.0, 0.0)) - 200f32.sqrt()).abs() < 1e-3);
        assert!(
            (d(Point3::new(0.0, 0.0, 10.0)) - 40.0).abs() < 1e-4,
            "inside: distance to the nearest face"
        );
        assert!(
            (d(Point3::new(5000.0, 0.0, 0.0)) - 4950.0).abs() < 1e-2,
            "far away"
        );
        let far = [Point3::new(80.0, 0.0, 0.0), Point3::new(0.0, 0.0, 10.0)];
        assert_eq!(idx.distances(&far), far.map(d).to_vec());
        let empty = Mesh::default();
        assert_eq!(
            TriangleIndex::of_mesh(&empty).distances(&far),
            [f32::INFINITY; 2]
        );
    }

    #[test]
    fn index_finds_the_triangle_and_barycentrics() {
        let m = Mesh::cuboid(Point3::origin(), Vector3::new(100.0, 100.0, 100.0));
        let idx = TriangleIndex::new(&m.positions, &m.triangles);
        for p in [
            Point3::new(80.0, 10.0, -5.0),
            Point3::new(0.0, 0.0, 10.0),
            Point3::new(3000.0, -200.0, 40.0),
            Point3::new(60.0, 60.0, 0.0),
        ] {
            let hit = idx.closest(&p).unwrap();
            let brute = m
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| m.positions[i as usize]);
                    (closest_on_triangle(&p, &a, &b, &c) - p).norm()
                })
                .fold(f32::INFINITY, f32::min);
            assert!(
                (hit.distance - brute).abs() < 1e-3,
                "{p}: {hit:?} vs {brute}"
            );
            let [a, b, c] = idx.triangle(hit.triangle).map(|i| m.positions[i as usize]);
            let q = a.coords * hit.bary[0] + b.coords * hit.bary[1] + c.coords * hit.bary[2];
            assert!((q - hit.point.coords).norm() < 1e-3, "{q} vs {}", hit.point);
        }
    }
}
