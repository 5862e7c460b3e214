//! Step 5: one watertight surface from the fused volume. The TSDF only knows a band around what
//! the camera saw; the top of the head and the soles were never seen face-on and leave holes.
//! A screened-Poisson-style fit closes them: the implicit function `f` minimises
//! `sum_v lambda w_v (f_v - tsdf_v)^2 + sum_edges (f_a - f_b)^2` (data where observed, membrane
//! smoothness everywhere), solved by red-black Gauss-Seidel on a multigrid pyramid, and its zero
//! set is extracted by marching tetrahedra (closed and manifold by construction).

use super::tsdf::Tsdf;
use crate::mesh::Mesh;
use crate::mesh::iso::{Grid, extract};
use rayon::prelude::*;

/// Knobs of the surface fit.
#[derive(Debug, Clone, Copy)]
pub struct SurfaceOptions {
    /// Data weight per unit of TSDF weight against the smoothness term.
    pub data_weight: f32,
    /// Gauss-Seidel sweeps on the finest level (coarser levels get more).
    pub fine_sweeps: usize,
}

impl Default for SurfaceOptions {
    fn default() -> Self {
        SurfaceOptions {
            data_weight: 8.0,
            fine_sweeps: 4,
        }
    }
}

struct Level {
    dims: [usize; 3],
    target: Vec<f32>,
    weight: Vec<f32>,
}

fn downsample(l: &Level) -> Level {
    let d = [
        l.dims[0].div_ceil(2),
        l.dims[1].div_ceil(2),
        l.dims[2].div_ceil(2),
    ];
    let n = d[0] * d[1] * d[2];
    let mut target = vec![0.0; n];
    let mut weight = vec![0.0; n];
    for k in 0..l.dims[2] {
        for j in 0..l.dims[1] {
            for i in 0..l.dims[0] {
                let s = (k * l.dims[1] + j) * l.dims[0] + i;
                let c = ((k / 2) * d[1] + j / 2) * d[0] + i / 2;
                target[c] += l.target[s] * l.weight[s];
                weight[c] += l.weight[s];
            }
        }
    }
    for c in 0..n {
        if weight[c] > 0.0 {
            target[c] /= weight[c];
            weight[c] /= 8.0;
        }
    }
    Level {
        dims: d,
        target,
        weight,
    }
}

/// Zebra Gauss-Seidel sweeps of the screened membrane equation: even z-slabs in parallel (in-slab
/// updates use the newest values; the neighbouring odd slabs are not written meanwhile, so they
/// are read in place), then odd ones. Boundary voxels stay fixed.
fn sweep(l: &mut Level, f: &mut [f32], lambda: f32, sweeps: usize) {
    let [nx, ny, nz] = l.dims;
    if nx < 3 || ny < 3 || nz < 3 {
        return; // no interior voxel
    }
    let slab = nx * ny;
    // Per voxel, the update's data term `w t` and denominator `w + 6` (w = lambda * weight),
    // computed once (the same operations as in the update, so the same bits) in place of the
    // target and weight, which nothing reads after the level's sweeps.
    l.target
        .par_iter_mut()
        .zip(l.weight.par_iter_mut())
        .for_each(|(t, wv)| {
            let w = lambda * *wv;
            *t *= w;
            *wv = w + 6.0;
        });
    let (data, denom) = (&l.target, &l.weight);
    for _ in 0..sweeps {
        for parity in 0..2 {
            let mut updating = Vec::with_capacity(nz / 2 + 1);
            let mut fixed: Vec<&[f32]> = Vec::with_capacity(nz);
            for (k, s) in f.chunks_mut(slab).enumerate() {
                if k % 2 == parity && k > 0 && k + 1 < nz {
                    updating.push((k, s));
                    fixed.push(&[]);
                } else {
                    fixed.push(s);
                }
            }
            updating.into_par_iter().for_each(|(k, cur)| {
                let range = k * slab..(k + 1) * slab;
                let rows = Slab {
                    nx,
                    below: fixed[k - 1],
                    above: fixed[k + 1],
                    data: &data[range.clone()],
                    denom: &denom[range],
                };
                // Blocks of rows relaxed together, each row a voxel behind the one before:
                // every update still sees exactly the values of the plain row-by-row order,
                // but a block's updates are independent, so they overlap in the pipeline.
                let mut j = 1;
                while j + ROWS < ny {
                    rows.relax::<ROWS>(cur, j);
                    j += ROWS;
                }
                while j < ny - 1 {
                    rows.relax::<1>(cur, j);
                    j += 1;
                }
            });
        }
    }
}

/// Rows per block of [`Slab::relax`].
const ROWS: usize = 8;

/// What relaxing one z-slab reads besides the slab itself.
struct Slab<'a> {
    nx: usize,
    below: &'a [f32],
    above: &'a [f32],
    data: &'a [f32],
    denom: &'a [f32],
}

impl Slab<'_> {
    #[inline(always)]
    fn update(&self, cur: &mut [f32], s: usize) {
        let nx = self.nx;
        let sum =
            cur[s - 1] + cur[s + 1] + cur[s - nx] + cur[s + nx] + self.below[s] + self.above[s];
        cur[s] = (self.data[s] + sum) / self.denom[s];
    }

    /// Gauss-Seidel over the interior of rows `j0 .. j0 + R`, in the order row by row, x
    /// fastest, would give; at step t row `j0 + r` updates x = 1 + t - r.
    #[inline(always)]
    fn relax<const R: usize>(&self, cur: &mut [f32], j0: usize) {
        let n = self.nx - 2;
        let at = |r: usize, t: usize| (j0 + r) * self.nx + 1 + t - r;
        let edge = |t: usize, cur: &mut [f32]| {
            for r in 0..R {
                if t >= r && t - r < n {
                    self.update(cur, at(r, t));
                }
            }
        };
        let steady = (R - 1)..n.max(R - 1);
        for t in 0..(R - 1).min(n + R - 1) {
            edge(t, cur);
        }
        for t in steady.clone() {
            for r in 0..R {
                self.update(cur, at(r, t));
            }
        }
        for t in steady.end..n + R - 1 {
            edge(t, cur);
        }
    }
}

fn prolong(coarse: &[f32], cd: [usize; 3], fd: [usize; 3]) -> Vec<f32> {
    // Trilinear from the coarse grid (coarse voxel c covers fine 2c, 2c+1), per axis: the two
    // coarse samples and the weight of the second.
    let axis = |nf: usize, n: usize| -> Vec<(usize, usize, f32)> {
        (0..nf)
            .map(|x| {
                let t = (x as f32 - 0.5) / 2.0;
                let t = t.clamp(0.0, (n - 1) as f32);
                let a = (t.floor() as usize).min(n - 1);
                (a, (a + 1).min(n - 1), t - a as f32)
            })
            .collect()
    };
    let (ax, ay, az) = (axis(fd[0], cd[0]), axis(fd[1], cd[1]), axis(fd[2], cd[2]));
    let mut f = vec![0.0; fd[0] * fd[1] * fd[2]];
    f.par_chunks_mut(fd[0] * fd[1])
        .enumerate()
        .for_each(|(k, slab)| {
            let (z0, z1, fz) = az[k];
            for j in 0..fd[1] {
                let (y0, y1, fy) = ay[j];
                let at = |x: usize, y: usize, z: usize| coarse[(z * cd[1] + y) * cd[0] + x];
                for i in 0..fd[0] {
                    let (x0, x1, fx) = ax[i];
                    let l = |z: usize| {
                        let a = at(x0, y0, z) * (1.0 - fx) + at(x1, y0, z) * fx;
                        let b = at(x0, y1, z) * (1.0 - fx) + at(x1, y1, z) * fx;
                        a * (1.0 - fy) + b * fy
                    };
                    slab[j * fd[0] + i] = l(z0) * (1.0 - fz) + l(z1) * fz;
                }
            }
        });
    f
}

/// Fits the implicit function to the volume and extracts its zero set in the model frame.
/// Voxels below `floor_y_mm` are pinned outside, so the soles close flat on the floor.
pub fn extract_surface(tsdf: &Tsdf, floor_y_mm: f32, options: &SurfaceOptions) -> Mesh {
    fit_and_extract(
        tsdf,
        tsdf.value.clone(),
        tsdf.weight.clone(),
        floor_y_mm,
        options,
    )
}

/// [`extract_surface`] of a volume that is not needed afterwards: its values and weights become
/// the fit's targets and weights in place (a person's volume is some 150 MB not copied).
pub fn extract_surface_from(mut tsdf: Tsdf, floor_y_mm: f32, options: &SurfaceOptions) -> Mesh {
    let (value, weight) = (
        std::mem::take(&mut tsdf.value),
        std::mem::take(&mut tsdf.weight),
    );
    fit_and_extract(&tsdf, value, weight, floor_y_mm, options)
}

/// The fit on `tsdf`'s grid, with its values and weights given apart (`tsdf.value` and
/// `tsdf.weight` are not read).
fn fit_and_extract(
    tsdf: &Tsdf,
    mut target: Vec<f32>,
    mut weight: Vec<f32>,
    floor_y_mm: f32,
    options: &SurfaceOptions,
) -> Mesh {
    let [nx, ny, nz] = tsdf.dims;
    target
        .par_chunks_mut(nx * ny)
        .zip(weight.par_chunks_mut(nx * ny))
        .enumerate()
        .for_each(|(k, (target, weight))| {
            for j in 0..ny {
                let y = tsdf.origin.y + j as f32 * tsdf.voxel_mm;
                for i in 0..nx {
                    let idx = j * nx + i;
                    let border =
                        i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz;
                    if y < floor_y_mm || border {
                        target[idx] = 1.0;
                        weight[idx] = weight[idx].max(4.0);
                    } else if weight[idx] == 0.0
                        && tsdf.views > 0
                        && tsdf.behind[k * nx * ny + idx] == tsdf.views
                    {
                        // Behind the surface in every view: inside the visual hull, a weak
                        // vote for inside, so wide unseen interiors do not cave in from the
                        // floor.
                        target[idx] = -1.0;
                        weight[idx] = 0.25;
                    }
                }
            }
        });
    let mut levels = vec![Level {
        dims: tsdf.dims,
        target,
        weight,
    }];
    while levels.len() < 5
        && levels
            .last()
            .is_some_and(|l| l.dims.iter().all(|&d| d > 12))
    {
        let next = downsample(levels.last().expect("non-empty"));
        levels.push(next);
    }
    // Coarsest: start from the data (unknown voxels at 0) and iterate to convergence.
    let coarsest = levels.last_mut().expect("non-empty");
    let mut f: Vec<f32> = coarsest
        .target
        .iter()
        .zip(&coarsest.weight)
        .map(|(t, w)| if *w > 0.0 { *t } else { 0.0 })
        .collect();
    sweep(coarsest, &mut f, options.data_weight, 300);
    for li in (0..levels.len() - 1).rev() {
        let coarse_dims = levels[li + 1].dims;
        let fine = &mut levels[li];
        let mut g = prolong(&f, coarse_dims, fine.dims);
        // Borders keep their pinned value.
        let [fx, fy, fz] = fine.dims;
        let mut pin = |idx: usize| {
            if fine.weight[idx] >= 4.0 && fine.target[idx] == 1.0 {
                g[idx] = 1.0;
            }
        };
        for k in 0..fz {
            for j in 0..fy {
                let row = (k * fy + j) * fx;
                if k == 0 || j == 0 || k + 1 == fz || j + 1 == fy {
                    (row..row + fx).for_each(&mut pin);
                } else {
                    pin(row);
                    pin(row + fx - 1);
                }
            }
        }
        let sweeps = if li == 0 { options.fine_sweeps } else { 24 };
        sweep(fine, &mut g, options.data_weight, sweeps);
        f = g;
    }
    let grid = Grid {
        origin: tsdf.origin,
        step_mm: tsdf.voxel_mm,
        dims: tsdf.dims,
        values: f,
    };
    let mesh = extract(&grid, 0.0);
    largest_component(mesh)
}

/// Keeps the connected component with the most triangles (stray blobs of noise go).
pub fn largest_component(mesh: Mesh) -> Mesh {
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(p: &mut [u32], mut i: u32) -> u32 {
        while p[i as usize] != i {
            p[i as usize] = p[p[i as usize] as usize];
            i = p[i as usize];
        }
        i
    }
    for t in &mesh.triangles {
        let a = find(&mut parent, t[0]);
        for &v in &t[1..] {
            let b = find(&mut parent, v);
            parent[b as usize] = a;
        }
    }
    let mut count: std::collections::HashMap<u32, usize> = std::collections::HashMap::new();
    for t in &mesh.triangles {
        *count.entry(find(&mut parent, t[0])).or_default() += 1;
    }
    let Some((&best, _)) = count
        .iter()
        .max_by_key(|(r, c)| (**c, std::cmp::Reverse(**r)))
    else {
        return mesh;
    };
    let mut remap = vec![u32::MAX; n];
    let mut out = Mesh::default();
    for t in &mesh.triangles {
        if find(&mut parent, t[0]) != best {
            continue;
        }
        let nt = t.map(|v| {
            if remap[v as usize] == u32::MAX {
                remap[v as usize] = out.positions.len() as u32;
                out.positions.push(mesh.positions[v as usize]);
            }
            remap[v as usize]
        });
        out.triangles.push(nt);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    // The sweep and prolongation as first written: what the faster ones must reproduce.
    fn sweep_reference(l: &Level, f: &mut [f32], lambda: f32, sweeps: usize) {
        let [nx, ny, nz] = l.dims;
        let slab = nx * ny;
        let mut snapshot = f.to_vec();
        for _ in 0..sweeps {
            for parity in 0..2 {
                snapshot.copy_from_slice(f);
                let snap = &snapshot;
                f.par_chunks_mut(slab)
                    .enumerate()
                    .filter(|(k, _)| k % 2 == parity && *k > 0 && *k + 1 < nz)
                    .for_each(|(k, cur)| {
                        let below = &snap[(k - 1) * slab..k * slab];
                        let above = &snap[(k + 1) * slab..(k + 2) * slab];
                        for j in 1..ny - 1 {
                            for i in 1..nx - 1 {
                                let s = j * nx + i;
                                let sum = cur[s - 1]
                                    + cur[s + 1]
                                    + cur[s - nx]
                                    + cur[s + nx]
                                    + below[s]
                                    + above[s];
                                let idx = k * slab + s;
                                let w = lambda * l.weight[idx];
                                cur[s] = (w * l.target[idx] + sum) / (w + 6.0);
                            }
                        }
                    });
            }
        }
    }
    fn prolong_reference(coarse: &[f32], cd: [usize; 3], fd: [usize; 3]) -> Vec<f32> {
        let mut f = vec![0.0; fd[0] * fd[1] * fd[2]];
        f.par_chunks_mut(fd[0] * fd[1])
            .enumerate()
            .for_each(|(k, slab)| {
                for j in 0..fd[1] {
                    for i in 0..fd[0] {
                        // Trilinear from the coarse grid (coarse voxel c covers fine 2c, 2c+1).
                        let g = |x: usize, n: usize| {
                            let t = (x as f32 - 0.5) / 2.0;
                            let t = t.clamp(0.0, (n - 1) as f32);
                            let a = (t.floor() as usize).min(n - 1);
                            (a, (a + 1).min(n - 1), t - a as f32)
                        };
                        let (x0, x1, fx) = g(i, cd[0]);
                        let (y0, y1, fy) = g(j, cd[1]);
                        let (z0, z1, fz) = g(k, cd[2]);
                        let at = |x: usize, y: usize, z: usize| coarse[(z * cd[1] + y) * cd[0] + x];
                        let l = |z: usize| {
                            let a = at(x0, y0, z) * (1.0 - fx) + at(x1, y0, z) * fx;
                            let b = at(x0, y1, z) * (1.0 - fx) + at(x1, y1, z) * fx;
                            a * (1.0 - fy) + b * fy
                        };
                        slab[j * fd[0] + i] = l(z0) * (1.0 - fz) + l(z1) * fz;
                    }
                }
            });
        f
    }

    fn random_level(rng: &mut rand_chacha::ChaCha8Rng, dims: [usize; 3]) -> Level {
        let n = dims[0] * dims[1] * dims[2];
        Level {
            dims,
            target: (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            weight: (0..n)
                .map(|_| match rng.random_range(0..3) {
                    0 => 0.0,
                    1 => 0.25,
                    _ => rng.random_range(0.0f32..6.0),
                })
                .collect(),
        }
    }

    #[test]
    fn sweeps_and_prolongation_match_the_plain_ones_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        // Row counts below, at and above a block of rows; odd sizes; degenerate ones.
        for dims in [
            [23, 17, 11],
            [9, 30, 5],
            [40, 3, 4],
            [6, 10, 7],
            [2, 5, 5],
            [31, 9, 2],
        ] {
            let level = random_level(&mut rng, dims);
            let n = level.target.len();
            let start: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let mut want = start.clone();
            sweep_reference(&level, &mut want, 8.0, 3);
            let mut got = start;
            let mut consumed = Level {
                dims,
                target: level.target.clone(),
                weight: level.weight.clone(),
            };
            sweep(&mut consumed, &mut got, 8.0, 3);
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "sweep {dims:?}"
            );
            let coarse = [
                dims[0].div_ceil(2),
                dims[1].div_ceil(2),
                dims[2].div_ceil(2),
            ];
            let c: Vec<f32> = (0..coarse.iter().product::<usize>())
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect();
            let (a, b) = (
                prolong(&c, coarse, dims),
                prolong_reference(&c, coarse, dims),
            );
            assert_eq!(
                a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                b.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "prolong {dims:?}"
            );
        }
    }
}
