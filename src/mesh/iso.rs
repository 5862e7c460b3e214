//! Iso-surface extraction by marching tetrahedra: each grid cube is split into six tetrahedra
//! around its main diagonal (the Kuhn split, identical in every cube, so neighbouring cubes agree
//! on their shared faces). Unlike classic marching cubes this has no ambiguous cases: a field
//! whose boundary samples are all outside gives a closed, manifold, consistently oriented mesh.

use super::Mesh;
use nalgebra::{Point3, Vector3};
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A multiplicative hash for the edge keys: SipHash's DoS resistance buys nothing here and costs
/// a third of the extraction time.
#[derive(Default)]
struct EdgeHasher(u64);

impl Hasher for EdgeHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x100_0000_01B3);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (v ^ (v >> 29)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        self.0 ^= self.0 >> 32;
    }
}

/// Samples of a scalar field on a regular grid, x fastest, then y, then z. Negative is inside.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Position of sample (0, 0, 0), mm.
    pub origin: Point3<f32>,
    pub step_mm: f32,
    pub dims: [usize; 3],
    pub values: Vec<f32>,
}

impl Grid {
    /// Samples `f` at every grid point; parallel over z-slices.
    pub fn sample<F>(origin: Point3<f32>, step_mm: f32, dims: [usize; 3], f: F) -> Grid
    where
        F: Fn(Point3<f32>) -> f32 + Sync,
    {
        use rayon::prelude::*;
        let [nx, ny, nz] = dims;
        let mut values = vec![0.0f32; nx * ny * nz];
        values
            .par_chunks_mut(nx * ny)
            .enumerate()
            .for_each(|(k, slice)| {
                for j in 0..ny {
                    for i in 0..nx {
                        slice[j * nx + i] =
                            f(origin + Vector3::new(i as f32, j as f32, k as f32) * step_mm);
                    }
                }
            });
        Grid {
            origin,
            step_mm,
            dims,
            values,
        }
    }

    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.dims[1] + j) * self.dims[0] + i
    }

    pub fn point(&self, idx: usize) -> Point3<f32> {
        let nx = self.dims[0];
        let ny = self.dims[1];
        let i = idx % nx;
        let j = (idx / nx) % ny;
        let k = idx / (nx * ny);
        self.origin + Vector3::new(i as f32, j as f32, k as f32) * self.step_mm
    }
}

/// Corner offsets of a cube by bit (x = 1, y = 2, z = 4).
const CORNER: [[usize; 3]; 8] = [
    [0, 0, 0],
    [1, 0, 0],
    [0, 1, 0],
    [1, 1, 0],
    [0, 0, 1],
    [1, 0, 1],
    [0, 1, 1],
    [1, 1, 1],
];

/// The six Kuhn tetrahedra: 0 -> one axis -> two axes -> 7, for every order of the axes.
const TETS: [[usize; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 1, 5, 7],
    [0, 2, 3, 7],
    [0, 2, 6, 7],
    [0, 4, 5, 7],
    [0, 4, 6, 7],
];

/// Extracts the surface `value == iso` (inside: `value < iso`), triangles counter-clockwise seen
/// from outside. Samples within a hair of `iso` are nudged outside so no vertex sits exactly on a
/// grid point (which would make zero-area triangles).
pub fn extract(grid: &Grid, iso: f32) -> Mesh {
    let [nx, ny, nz] = grid.dims;
    let eps = grid.step_mm * 1e-4;
    let value = |idx: usize| {
        let v = grid.values[idx] - iso;
        if v.abs() < eps { eps } else { v }
    };
    let mut edge_vertex: HashMap<u64, u32, BuildHasherDefault<EdgeHasher>> = HashMap::default();
    let mut positions: Vec<Point3<f32>> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut vertex_on = |a: usize, b: usize, va: f32, vb: f32, positions: &mut Vec<Point3<f32>>| {
        let key = ((a.min(b) as u64) << 32) | a.max(b) as u64;
        *edge_vertex.entry(key).or_insert_with(|| {
            let t = va / (va - vb);
            let p = grid.point(a) + (grid.point(b) - grid.point(a)) * t;
            positions.push(p);
            (positions.len() - 1) as u32
        })
    };
    for k in 0..nz.saturating_sub(1) {
        for j in 0..ny.saturating_sub(1) {
            for i in 0..nx.saturating_sub(1) {
                let idx: [usize; 8] = CORNER.map(|c| grid.index(i + c[0], j + c[1], k + c[2]));
                let v: [f32; 8] = idx.map(value);
                let inside = v.iter().filter(|&&x| x < 0.0).count();
                if inside == 0 || inside == 8 {
                    continue;
                }
                for tet in &TETS {
                    let ti = tet.map(|c| idx[c]);
                    let tv = tet.map(|c| v[c]);
                    let ins: Vec<usize> = (0..4).filter(|&q| tv[q] < 0.0).collect();
                    let outs: Vec<usize> = (0..4).filter(|&q| tv[q] >= 0.0).collect();
                    if ins.is_empty() || outs.is_empty() {
                        continue;
                    }
                    // Direction from inside to outside: triangles must face along it.
                    let centroid = |qs: &[usize]| {
                        qs.iter()
                            .fold(Vector3::zeros(), |s, &q| s + grid.point(ti[q]).coords)
                            / qs.len() as f32
                    };
                    let outward = centroid(&outs) - centroid(&ins);
                    let mut cut = |a: usize, b: usize, positions: &mut Vec<Point3<f32>>| {
                        vertex_on(ti[a], ti[b], tv[a], tv[b], positions)
                    };
                    let mut emit = |t: [u32; 3], positions: &Vec<Point3<f32>>| {
                        let [a, b, c] = t.map(|x| positions[x as usize]);
                        let n = (b - a).cross(&(c - a));
                        triangles.push(if n.dot(&outward) >= 0.0 {
                            t
                        } else {
                            [t[0], t[2], t[1]]
                        });
                    };
                    match (ins.len(), outs.len()) {
                        (1, 3) | (3, 1) => {
                            let (lone, others) = if ins.len() == 1 {
                                (ins[0], &outs)
                            } else {
                                (outs[0], &ins)
                            };
                            let t = [
                                cut(lone, others[0], &mut positions),
                                cut(lone, others[1], &mut positions),
                                cut(lone, others[2], &mut positions),
                            ];
                            emit(t, &positions);
                        }
                        _ => {
                            // Two in, two out: the cut is a quad a0b0, a0b1, a1b1, a1b0.
                            let (a0, a1, b0, b1) = (ins[0], ins[1], outs[0], outs[1]);
                            let q = [
                                cut(a0, b0, &mut positions),
                                cut(a0, b1, &mut positions),
                                cut(a1, b1, &mut positions),
                                cut(a1, b0, &mut positions),
                            ];
                            emit([q[0], q[1], q[2]], &positions);
                            emit([q[0], q[2], q[3]], &positions);
                        }
                    }
                }
            }
        }
    }
    Mesh {
        positions,
        triangles,
        ..Mesh::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_is_closed_manifold_and_near_its_radius() {
        let r = 100.0;
        let g = Grid::sample(
            Point3::new(-120.0, -120.0, -120.0),
            8.0,
            [31, 31, 31],
            |p| p.coords.norm() - r,
        );
        let m = extract(&g, 0.0);
        let t = m.topology();
        assert!(t.is_watertight_manifold(), "{t:?}");
        assert!(m.signed_volume() > 0.0, "outward orientation");
        let worst = m
            .positions
            .iter()
            .map(|p| (p.coords.norm() - r).abs())
            .fold(0.0, f32::max);
        // Linear interpolation of an exact distance field: error well under a grid step.
        assert!(worst < 1.0, "{worst} mm");
        let vol = m.signed_volume();
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 1e6;
        assert!((vol / exact - 1.0).abs() < 0.02, "{vol} vs {exact}");
    }

    #[test]
    fn two_touching_blobs_stay_manifold() {
        // Two spheres whose surfaces nearly meet: the saddle must not produce non-manifold edges.
        let g = Grid::sample(Point3::new(-60.0, -40.0, -40.0), 5.0, [25, 17, 17], |p| {
            let a = (p - Point3::new(-20.5, 0.0, 0.0)).norm() - 20.0;
            let b = (p - Point3::new(20.5, 0.0, 0.0)).norm() - 20.0;
            a.min(b)
        });
        let m = extract(&g, 0.0);
        assert!(m.topology().is_watertight_manifold(), "{:?}", m.topology());
    }
}
