//! Iso-surface extraction by marching tetrahedra: each grid cube is split into six tetrahedra
//! around its main diagonal (the Kuhn split, identical in every cube, so neighbouring cubes agree
//! on their shared faces). Unlike classic marching cubes this has no ambiguous cases: a field
//! whose boundary samples are all outside gives a closed, manifold, consistently oriented mesh.

use super::Mesh;
use nalgebra::{Point3, Vector3};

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

    pub fn point(&self, idx: usize) -> Point3<f32> {
        let nx = self.dims[0];
        let ny = self.dims[1];
        let i = idx % nx;
        let j = (idx / nx) % ny;
        let k = idx / (nx * ny);
        self.origin + Vector3::new(i as f32, j as f32, k as f32) * self.step_mm
    }
}

/// The six Kuhn tetrahedra: 0 -> one axis -> two axes -> 7, for every order of the axes.
/// Corners by bit: x = 1, y = 2, z = 4.
const TETS: [[usize; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 1, 5, 7],
    [0, 2, 3, 7],
    [0, 2, 6, 7],
    [0, 4, 5, 7],
    [0, 4, 6, 7],
];

/// Layers of cubes per parallel task of [`extract`]: fixed, so the work split (and with it
/// nothing of the output, which is the same for any split) does not depend on the thread count.
const LAYERS_PER_TASK: usize = 6;

/// Extracts the surface `value == iso` (inside: `value < iso`), triangles counter-clockwise seen
/// from outside. Samples within a hair of `iso` are nudged outside so no vertex sits exactly on a
/// grid point (which would make zero-area triangles).
///
/// Slabs of cube layers are extracted in parallel and stitched in order; the result is exactly
/// what one pass over the cubes (z slowest, x fastest) gives: the same vertices in the same
/// order, the same triangles.
pub fn extract(grid: &Grid, iso: f32) -> Mesh {
    use rayon::prelude::*;
    let [nx, ny, nz] = grid.dims;
    if nx < 2 || ny < 2 || nz < 2 {
        return Mesh::default();
    }
    let tasks: Vec<(usize, usize)> = (0..nz - 1)
        .step_by(LAYERS_PER_TASK)
        .map(|k0| (k0, (k0 + LAYERS_PER_TASK).min(nz - 1)))
        .collect();
    let parts: Vec<SlabMesh> = tasks
        .par_iter()
        .map(|&(k0, k1)| extract_slab(grid, iso, k0, k1))
        .collect();
    stitch(grid, parts)
}

/// The cubes of layers `k0..k1`, with local vertex numbers.
struct SlabMesh {
    positions: Vec<Point3<f32>>,
    triangles: Vec<[u32; 3]>,
    /// Triangles (by index) with a vertex on an edge in the slab's bottom plane, and the
    /// direction they must face: that vertex may be the previous slab's, whose position can
    /// differ in the last bit, so they are oriented once the positions are final.
    deferred: Vec<(u32, Vector3<f32>)>,
    /// Vertices on edges in the bottom plane (which the previous slab also cuts), by edge slot.
    bottom: Vec<(u32, u32)>,
    /// Vertices on edges in the top plane (the next slab's bottom), by edge slot.
    top: Vec<(u32, u32)>,
}

/// Edge slots of one grid plane: per grid point, the seven cube edges that leave it towards
/// +x, +y, +z (all that the Kuhn split uses), numbered by their corner offset bits minus 1.
struct PlaneEdges {
    vertex: Vec<u32>,
    written: Vec<u32>,
}

impl PlaneEdges {
    fn new(n: usize) -> PlaneEdges {
        PlaneEdges {
            vertex: vec![0; n * 7],
            written: Vec::new(),
        }
    }

    fn clear(&mut self) {
        for s in self.written.drain(..) {
            self.vertex[s as usize] = 0;
        }
    }
}

fn extract_slab(grid: &Grid, iso: f32, k0: usize, k1: usize) -> SlabMesh {
    let [nx, ny, _] = grid.dims;
    let plane = nx * ny;
    let mut work = SlabWork {
        grid,
        k0,
        out: SlabMesh {
            positions: Vec::new(),
            triangles: Vec::new(),
            deferred: Vec::new(),
            bottom: Vec::new(),
            top: Vec::new(),
        },
        on_bottom: Vec::new(),
        edges: [PlaneEdges::new(plane), PlaneEdges::new(plane)],
    };
    let mut lower = nudged_plane(grid, iso, k0);
    for k in k0..k1 {
        let upper = nudged_plane(grid, iso, k + 1);
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let s0 = j * nx + i;
                let v: [f32; 8] = [
                    lower[s0],
                    lower[s0 + 1],
                    lower[s0 + nx],
                    lower[s0 + nx + 1],
                    upper[s0],
                    upper[s0 + 1],
                    upper[s0 + nx],
                    upper[s0 + nx + 1],
                ];
                let inside = v.iter().filter(|&&x| x < 0.0).count();
                if inside == 0 || inside == 8 {
                    continue;
                }
                for tet in &TETS {
                    work.march_tet(Cube { i, j, k }, tet, tet.map(|c| v[c]));
                }
            }
        }
        if k + 1 == k1 {
            let top = &work.edges[1];
            work.out.top = top
                .written
                .iter()
                .map(|&s| (s, top.vertex[s as usize] - 1))
                .collect();
        }
        work.edges[0].clear();
        work.edges.swap(0, 1);
        lower = upper;
    }
    work.out
}

/// Plane `k` of the field less `iso`. note: values within `eps` of zero are pushed to `+eps`
/// so that no vertex lands exactly on a grid point (a zero-length edge cut).
fn nudged_plane(grid: &Grid, iso: f32, k: usize) -> Vec<f32> {
    let [nx, ny, _] = grid.dims;
    let plane = nx * ny;
    let eps = grid.step_mm * 1e-4;
    grid.values[k * plane..(k + 1) * plane]
        .iter()
        .map(|&x| {
            let v = x - iso;
            if v.abs() < eps { eps } else { v }
        })
        .collect()
}

fn grid_point(grid: &Grid, i: usize, j: usize, k: usize) -> Point3<f32> {
    grid.origin + Vector3::new(i as f32, j as f32, k as f32) * grid.step_mm
}

/// A grid cube by its lowest corner.
#[derive(Clone, Copy)]
struct Cube {
    i: usize,
    j: usize,
    k: usize,
}

impl Cube {
    /// The grid point of corner `c` (offset bits x, y, z).
    fn corner(self, c: usize) -> (usize, usize, usize) {
        (
            self.i + (c & 1),
            self.j + ((c >> 1) & 1),
            self.k + ((c >> 2) & 1),
        )
    }
}

/// One slab's extraction in progress.
struct SlabWork<'g> {
    grid: &'g Grid,
    k0: usize,
    out: SlabMesh,
    /// Per vertex: whether it lies on an edge in the slab's bottom plane.
    on_bottom: Vec<bool>,
    /// The vertices made on the current layer's lower and upper planes' edges.
    edges: [PlaneEdges; 2],
}

impl SlabWork<'_> {
    /// The surface's piece in one tetrahedron (`tv`: its corners' values): one triangle where
    /// one corner is apart from the other three, two where the cut is a quad.
    fn march_tet(&mut self, cube: Cube, tet: &[usize; 4], tv: [f32; 4]) {
        let (mut ins, mut outs) = ([0usize; 4], [0usize; 4]);
        let (mut n_in, mut n_out) = (0, 0);
        for (q, &x) in tv.iter().enumerate() {
            if x < 0.0 {
                ins[n_in] = q;
                n_in += 1;
            } else {
                outs[n_out] = q;
                n_out += 1;
            }
        }
        if n_in == 0 || n_out == 0 {
            return;
        }
        let (ins, outs) = (&ins[..n_in], &outs[..n_out]);
        // Direction from inside to outside: triangles must face along it.
        let outward = self.centroid(cube, tet, outs) - self.centroid(cube, tet, ins);
        let mut shared = false;
        let mut cut = |a: usize, b: usize| {
            let local = self.cut_edge(cube, tet, &tv, a, b);
            shared |= self.on_bottom[local as usize];
            local
        };
        let mut tris = [[0u32; 3]; 2];
        let count = if n_in == 1 || n_out == 1 {
            let (lone, others) = if n_in == 1 {
                (ins[0], outs)
            } else {
                (outs[0], ins)
            };
            tris[0] = [
                cut(lone, others[0]),
                cut(lone, others[1]),
                cut(lone, others[2]),
            ];
            1
        } else {
            // Two in, two out: the cut is a quad a0b0, a0b1, a1b1, a1b0.
            let (a0, a1, b0, b1) = (ins[0], ins[1], outs[0], outs[1]);
            let q = [cut(a0, b0), cut(a0, b1), cut(a1, b1), cut(a1, b0)];
            tris = [[q[0], q[1], q[2]], [q[0], q[2], q[3]]];
            2
        };
        let out = &mut self.out;
        for &t in &tris[..count] {
            if shared {
                out.deferred.push((out.triangles.len() as u32, outward));
                out.triangles.push(t);
            } else {
                out.triangles.push(orient(t, &out.positions, &outward));
            }
        }
    }

    /// The mean position of the tetrahedron's corners `qs`.
    fn centroid(&self, cube: Cube, tet: &[usize; 4], qs: &[usize]) -> Vector3<f32> {
        qs.iter().fold(Vector3::zeros(), |s, &q| {
            let (a, b, c) = cube.corner(tet[q]);
            s + grid_point(self.grid, a, b, c).coords
        }) / qs.len() as f32
    }

    /// The vertex where the surface cuts the tetrahedron's edge `a`-`b`, made once per grid
    /// edge and shared by every tetrahedron on it.
    fn cut_edge(&mut self, cube: Cube, tet: &[usize; 4], tv: &[f32; 4], a: usize, b: usize) -> u32 {
        let nx = self.grid.dims[0];
        let (ca, cb) = (tet[a], tet[b]);
        // Kuhn edges join a corner to one whose offset bits include its own.
        let (lo, d) = (ca.min(cb), ca ^ cb);
        let (li, lj, lk) = cube.corner(lo);
        let buf = &mut self.edges[lk - cube.k];
        let slot = ((lj * nx + li) * 7 + d - 1) as u32;
        let known = buf.vertex[slot as usize];
        if known != 0 {
            return known - 1;
        }
        let (pa, pb) = (grid_point(self.grid, li, lj, lk), {
            let (hi, hj, hk) = cube.corner(ca.max(cb));
            grid_point(self.grid, hi, hj, hk)
        });
        // As the first tet to meet the edge has it: from `a` towards `b`.
        let (from, to) = if ca == lo { (pa, pb) } else { (pb, pa) };
        let t = tv[a] / (tv[a] - tv[b]);
        self.out.positions.push(from + (to - from) * t);
        let local = (self.out.positions.len() - 1) as u32;
        buf.vertex[slot as usize] = local + 1;
        buf.written.push(slot);
        let bottom = lk == self.k0 && d & 4 == 0;
        if bottom {
            self.out.bottom.push((slot, local));
        }
        self.on_bottom.push(bottom);
        local
    }
}

/// `t` as is if it faces along `outward`, else reversed.
fn orient(t: [u32; 3], positions: &[Point3<f32>], outward: &Vector3<f32>) -> [u32; 3] {
    let [a, b, c] = t.map(|x| positions[x as usize]);
    let n = (b - a).cross(&(c - a));
    if n.dot(outward) >= 0.0 {
        t
    } else {
        [t[0], t[2], t[1]]
    }
}

/// Joins the slabs in order: a slab's bottom-plane vertices are the previous slab's top-plane
/// ones, the rest are numbered in the order they were made.
fn stitch(grid: &Grid, parts: Vec<SlabMesh>) -> Mesh {
    let [nx, ny, _] = grid.dims;
    let mut positions: Vec<Point3<f32>> =
        Vec::with_capacity(parts.iter().map(|p| p.positions.len()).sum());
    let mut triangles: Vec<[u32; 3]> =
        Vec::with_capacity(parts.iter().map(|p| p.triangles.len()).sum());
    // Per edge slot of the previous slab's top plane: its global vertex + 1.
    let mut top = vec![0u32; nx * ny * 7];
    let mut top_slots: Vec<u32> = Vec::new();
    for part in parts {
        let mut global = vec![u32::MAX; part.positions.len()];
        for &(slot, local) in &part.bottom {
            if let Some(g) = top[slot as usize].checked_sub(1) {
                global[local as usize] = g;
            }
        }
        for (l, p) in part.positions.iter().enumerate() {
            if global[l] == u32::MAX {
                global[l] = positions.len() as u32;
                positions.push(*p);
            }
        }
        for s in top_slots.drain(..) {
            top[s as usize] = 0;
        }
        for &(slot, local) in &part.top {
            top[slot as usize] = global[local as usize] + 1;
            top_slots.push(slot);
        }
        let base = triangles.len();
        triangles.extend(part.triangles.iter().map(|t| t.map(|v| global[v as usize])));
        for (ti, outward) in &part.deferred {
            let t = &mut triangles[base + *ti as usize];
            *t = orient(*t, &positions, outward);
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
    use std::collections::HashMap;
    use std::hash::{BuildHasherDefault, Hasher};

    // The one-pass extraction this module had before it went parallel: the reference that the
    // parallel one must reproduce exactly.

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

    fn index(grid: &Grid, i: usize, j: usize, k: usize) -> usize {
        (k * grid.dims[1] + j) * grid.dims[0] + i
    }

    fn extract_serial(grid: &Grid, iso: f32) -> Mesh {
        let [nx, ny, nz] = grid.dims;
        let eps = grid.step_mm * 1e-4;
        let value = |idx: usize| {
            let v = grid.values[idx] - iso;
            if v.abs() < eps { eps } else { v }
        };
        let mut edge_vertex: HashMap<u64, u32, BuildHasherDefault<EdgeHasher>> = HashMap::default();
        let mut positions: Vec<Point3<f32>> = Vec::new();
        let mut triangles: Vec<[u32; 3]> = Vec::new();
        let mut vertex_on =
            |a: usize, b: usize, va: f32, vb: f32, positions: &mut Vec<Point3<f32>>| {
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
                    let idx: [usize; 8] = CORNER.map(|c| index(grid, i + c[0], j + c[1], k + c[2]));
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

    #[test]
    fn parallel_extraction_is_the_one_pass_extraction_exactly() {
        // Several slabs, values exactly on the iso level (nudged), saddles and thin features,
        // grid sizes that leave a short last slab; and any thread count.
        let fields: Vec<Grid> = vec![
            Grid::sample(Point3::new(-61.0, -47.0, -53.0), 4.0, [33, 27, 29], |p| {
                let a = (p - Point3::new(-20.5, 0.0, 0.0)).norm() - 22.0;
                let b = (p - Point3::new(19.5, 3.0, -2.0)).norm() - 19.0;
                let ripple = (p.x * 0.31).sin() * (p.y * 0.23).cos() * (p.z * 0.17).sin() * 6.0;
                a.min(b) + ripple
            }),
            Grid::sample(Point3::new(0.0, 0.0, 0.0), 1.0, [17, 15, 40], |p| {
                // Integer samples exactly at the level, and a gyroid's many components.
                let g = (p.x * 0.7).sin() * (p.y * 0.7).cos()
                    + (p.y * 0.7).sin() * (p.z * 0.7).cos()
                    + (p.z * 0.7).sin() * (p.x * 0.7).cos();
                if (p.x + p.y + p.z) as i32 % 5 == 0 {
                    0.0
                } else {
                    g
                }
            }),
            Grid::sample(Point3::new(-5.0, -5.0, -5.0), 2.5, [5, 6, 7], |p| {
                p.coords.norm() - 4.0
            }),
        ];
        for (n, g) in fields.iter().enumerate() {
            let want = extract_serial(g, 0.0);
            assert!(!want.triangles.is_empty(), "field {n}");
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let got = pool.install(|| extract(g, 0.0));
                assert_eq!(
                    got.triangles, want.triangles,
                    "field {n}, {threads} threads"
                );
                assert_eq!(got.positions.len(), want.positions.len(), "field {n}");
                for (a, b) in got.positions.iter().zip(&want.positions) {
                    assert_eq!(
                        a.coords.map(f32::to_bits),
                        b.coords.map(f32::to_bits),
                        "field {n}"
                    );
                }
            }
        }
    }
}
