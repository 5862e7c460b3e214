//! Final fit of the decimated vertices to the input surface, connectivity fixed.
//!
//! The collapses place each vertex greedily from its quadric and never revisit it; by the end a
//! vertex may sit off the surface its neighbourhood now stands for (the worst case: the
//! minimiser of two facing sides of a crease, buried between them). This pass samples the input
//! (its vertices, weighted by the area around them), projects every sample onto the decimated
//! surface near the vertex it was merged into, and moves the decimated vertices to minimise
//! the area-weighted squared distances of the samples to their projections (point to point,
//! barycentric coordinates held for each solve), plus a small share of each vertex's own
//! quadric so that it stays on the planes it collapsed from. A few rounds of project / solve
//! (conjugate gradients, block-Jacobi preconditioned); a move that would turn a face by more
//! than the collapse loop allows, or make a needle of it, is taken back.

use super::geometry::{Compact, cross, dot, normal_and_quality, sub};
use super::quadric::Quadric;
use rayon::prelude::*;

/// Tuning of the fit; `Default` is what `simplify` uses.
#[derive(Debug, Clone, Copy)]
pub(super) struct Params {
    /// Rounds of project-and-solve.
    pub passes: usize,
    /// Rounds after a light decimation (see `LIGHT_BELOW`).
    pub light_passes: usize,
    /// Conjugate-gradient iterations per round.
    pub cg_iterations: usize,
    /// Weight of each vertex's quadric against the samples.
    pub quadric_weight: f64,
    /// Damping towards the current position, relative to a vertex's sample weight.
    pub damping: f64,
    /// Always sample the input's face centroids too (else only when it has few vertices per
    /// decimated vertex, see `CENTROIDS_BELOW`).
    pub centroids: bool,
    /// Every how many faces a centroid is taken (with that many times the area): 2 measured at
    /// 107k -> 20k, where they are taken: a third fewer samples, mean 0.0605 -> 0.0608 mm.
    pub centroid_stride: usize,
}

impl Default for Params {
    /// Measured on the benchmark's bodies (docs/decimate.md): three rounds take most of the
    /// gain (six gave 1-2% more); a quadric weight of 0.1 beat 0, 0.3, 1 and 3 at 1200-2000
    /// triangles.
    fn default() -> Self {
        Params {
            passes: 3,
            light_passes: 1,
            cg_iterations: 12,
            quadric_weight: 0.1,
            damping: 0.05,
            centroids: false,
            centroid_stride: 2,
        }
    }
}

/// Face centroids are sampled too when the input has fewer than this many vertices per
/// decimated vertex: with vertices alone a light decimation (20k of 107k triangles, 5 per
/// vertex) leaves the fit underdetermined (measured: mean 0.066 mm without, 0.060 mm with). At
/// 10 per vertex (20k of 200k) they gained 2% and cost a third more time, so not there.
const CENTROIDS_BELOW: usize = 8;

/// Below this many input vertices per decimated vertex the fit takes `light_passes` rounds.
const LIGHT_BELOW: usize = 16;

/// Input vertices sampled per decimated vertex, at most: 200k -> 2k triangles then fits in a
/// quarter of the time of taking all 100k (measured: the same errors within 0.5% at 48, 1-2%
/// worse at 16).
const SAMPLES_PER_VERTEX: usize = 48;

/// Cosine of the largest turn of a face in one round (about 60 degrees).
const MIN_FACE_COS: f64 = 0.5;
const MIN_QUALITY: f64 = 1e-3;

/// Barycentric coordinates of the point of triangle `abc` closest to `p` (Ericson, Real-Time
/// Collision Detection 5.1.5) and its squared distance.
pub(super) fn closest_bary(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> ([f64; 3], f64) {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    let bary = 'b: {
        if d1 <= 0.0 && d2 <= 0.0 {
            break 'b [1.0, 0.0, 0.0];
        }
        let bp = sub(p, b);
        let d3 = dot(ab, bp);
        let d4 = dot(ac, bp);
        if d3 >= 0.0 && d4 <= d3 {
            break 'b [0.0, 1.0, 0.0];
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            let v = d1 / (d1 - d3);
            break 'b [1.0 - v, v, 0.0];
        }
        let cp = sub(p, c);
        let d5 = dot(ab, cp);
        let d6 = dot(ac, cp);
        if d6 >= 0.0 && d5 <= d6 {
            break 'b [0.0, 0.0, 1.0];
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            let w = d2 / (d2 - d6);
            break 'b [1.0 - w, 0.0, w];
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
            break 'b [0.0, 1.0 - w, w];
        }
        let denom = va + vb + vc;
        if denom.abs() < 1e-300 {
            break 'b [1.0, 0.0, 0.0];
        }
        let (v, w) = (vb / denom, vc / denom);
        [1.0 - v - w, v, w]
    };
    let q = [0, 1, 2].map(|k| a[k] * bary[0] + b[k] * bary[1] + c[k] * bary[2]);
    let d = sub(q, p);
    (bary, dot(d, d))
}

/// A point of the input surface, the area it stands for and where its projection starts.
struct Sample {
    p: [f64; 3],
    w: f64,
    start: u32,
}

/// An input sample's projection: triangle, barycentric coordinates.
#[derive(Clone, Copy)]
struct Hit {
    tri: u32,
    bary: [f64; 3],
}

/// A decimated face's corners and its plane (unit normal, offset; zero for a degenerate face).
#[derive(Clone, Copy)]
struct Face {
    corners: [[f64; 3]; 3],
    plane: [f64; 4],
}

impl Face {
    fn new(corners: [[f64; 3]; 3]) -> Self {
        let [a, b, c] = corners;
        let n = cross(sub(b, a), sub(c, a));
        let len = dot(n, n).sqrt();
        let plane = if len > 0.0 {
            let u = n.map(|x| x / len);
            [u[0], u[1], u[2], dot(u, a)]
        } else {
            [0.0; 4]
        };
        Face { corners, plane }
    }

    /// Whether this face cannot be strictly closer to `p` than `d2` (squared): its plane is at
    /// least that far. A point's distance to a triangle is never less than to its plane; the
    /// margin keeps rounding from skipping a face that `closest_bary` would have found closer,
    /// so the projections are the same as evaluating every face.
    fn farther_than(&self, p: [f64; 3], d2: f64) -> bool {
        let [x, y, z, off] = self.plane;
        let h = x * p[0] + y * p[1] + z * p[2] - off;
        h * h > d2 * (1.0 + 1e-6) + 1e-18
    }
}

/// Closest point to `p` on the decimated surface near `from` (a face to start at), by walking
/// across the vertices of the best face while the projection lies on its rim. Faces whose
/// plane is already farther than the best so far are not evaluated (at 107k -> 20k triangles
/// most of a sample's candidates: all of its owner's faces).
fn project(mesh: &Compact, faces: &[Face], p: [f64; 3], from: &[u32], steps: usize) -> Option<Hit> {
    let eval = |f: u32| {
        let t = faces[f as usize].corners;
        closest_bary(p, t[0], t[1], t[2])
    };
    let mut best: Option<(u32, [f64; 3], f64)> = None;
    for &f in from {
        if best.is_some_and(|x| faces[f as usize].farther_than(p, x.2)) {
            continue;
        }
        let (b, d) = eval(f);
        if best.is_none_or(|x| d < x.2) {
            best = Some((f, b, d));
        }
    }
    let (mut tri, mut bary, mut d2) = best?;
    for _ in 0..steps {
        let t = mesh.tris[tri as usize];
        let mut improved = false;
        // Inside the face: done. On its rim: the faces around the vertices it touches may
        // be closer.
        if bary.iter().all(|&b| b > 0.0) {
            break;
        }
        for k in 0..3 {
            if bary[k] <= 0.0 {
                continue;
            }
            for &f in mesh.faces(t[k]) {
                if f == tri || faces[f as usize].farther_than(p, d2) {
                    continue;
                }
                let (b, d) = eval(f);
                if d < d2 {
                    (tri, bary, d2) = (f, b, d);
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
    Some(Hit { tri, bary })
}

/// Solves the 3x3 symmetric system `m x = r` (Cramer; `m` is positive definite here).
fn solve3(m: &[[f64; 3]; 3], r: [f64; 3]) -> [f64; 3] {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[0][2] * m[2][1] - m[0][1] * m[2][2];
    let c02 = m[0][1] * m[1][2] - m[0][2] * m[1][1];
    let det = m[0][0] * c00 + m[1][0] * c01 + m[2][0] * c02;
    if det.is_nan() || det.abs() <= 1e-300 {
        return [0.0; 3];
    }
    let c11 = m[0][0] * m[2][2] - m[0][2] * m[2][0];
    let c12 = m[0][2] * m[1][0] - m[0][0] * m[1][2];
    let c22 = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    let inv = 1.0 / det;
    [
        (c00 * r[0] + c01 * r[1] + c02 * r[2]) * inv,
        (c01 * r[0] + c11 * r[1] + c12 * r[2]) * inv,
        (c02 * r[0] + c12 * r[1] + c22 * r[2]) * inv,
    ]
}

/// The sparsity of the fit's vertex-by-vertex matrix: per unknown vertex its ring (itself
/// included) in ascending order, and for every face corner pair where its value goes.
struct Rows {
    start: Vec<u32>,
    cols: Vec<u32>,
    /// `slot[f][3 j + k]`: the entry of row `corner j`, column `corner k` of face `f`.
    slot: Vec<[u32; 9]>,
    diag: Vec<u32>,
}

impl Rows {
    fn new(mesh: &Compact, verts: &[u32], index: &[u32]) -> Self {
        let mut start = Vec::with_capacity(verts.len() + 1);
        let mut cols = Vec::new();
        let mut diag = Vec::with_capacity(verts.len());
        start.push(0);
        let mut ring = Vec::new();
        for &v in verts {
            ring.clear();
            for &f in mesh.faces(v) {
                ring.extend(mesh.tris[f as usize].iter().map(|&w| index[w as usize]));
            }
            ring.sort_unstable();
            ring.dedup();
            let me = index[v as usize];
            diag.push(cols.len() as u32 + ring.partition_point(|&c| c < me) as u32);
            cols.extend_from_slice(&ring);
            start.push(cols.len() as u32);
        }
        let slot = mesh
            .tris
            .iter()
            .map(|t| {
                let ix = t.map(|w| index[w as usize]);
                let mut s = [0u32; 9];
                for j in 0..3 {
                    let row =
                        &cols[start[ix[j] as usize] as usize..start[ix[j] as usize + 1] as usize];
                    for k in 0..3 {
                        s[3 * j + k] =
                            start[ix[j] as usize] + row.partition_point(|&c| c < ix[k]) as u32;
                    }
                }
                s
            })
            .collect();
        Rows {
            start,
            cols,
            slot,
            diag,
        }
    }

    /// The matrix summed from every face's symmetric 3x3 `M` (upper triangle, row major).
    fn values(&self, per_face: &[[f64; 6]]) -> Vec<f64> {
        let mut vals = vec![0.0f64; self.cols.len()];
        for (m, s) in per_face.iter().zip(&self.slot) {
            let full = [m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5]];
            for (e, &slot) in full.iter().zip(s) {
                vals[slot as usize] += e;
            }
        }
        vals
    }

    /// Row `i` of the matrix times `x` (three columns at once).
    fn times(&self, vals: &[f64], x: &[[f64; 3]], i: usize) -> [f64; 3] {
        let (a, b) = (self.start[i] as usize, self.start[i + 1] as usize);
        let mut y = [0.0f64; 3];
        for (&c, &v) in self.cols[a..b].iter().zip(&vals[a..b]) {
            let xc = x[c as usize];
            for k in 0..3 {
                y[k] += v * xc[k];
            }
        }
        y
    }
}

/// Adds `w b b^T` to a face's symmetric 3x3 coupling `m` (upper triangle, row major, as
/// [`Rows::values`] reads it).
fn add_outer(m: &mut [f64; 6], w: f64, b: [f64; 3]) {
    m[0] += w * b[0] * b[0];
    m[1] += w * b[0] * b[1];
    m[2] += w * b[0] * b[2];
    m[3] += w * b[1] * b[1];
    m[4] += w * b[1] * b[2];
    m[5] += w * b[2] * b[2];
}

/// Fits the decimated vertices `pos[v]` (for `v` used by `tris`) to the input surface
/// `input_pos`/`input_tris`. `owner[v]` is the decimated vertex that input vertex `v` was merged
/// into (itself when it survived); `quad` holds every decimated vertex's quadric.
pub(super) fn refine(
    input_pos: &[[f64; 3]],
    input_tris: &[[u32; 3]],
    owner: &[u32],
    pos: &mut [[f64; 3]],
    tris: &[[u32; 3]],
    quad: &[Quadric],
    params: &Params,
) {
    let n = pos.len();
    if tris.is_empty() || params.passes == 0 {
        return;
    }
    let mesh = Compact::new(tris, n);
    let live_verts = (0..n).filter(|&v| !mesh.faces(v as u32).is_empty()).count();
    let samples = take_samples(input_pos, input_tris, owner, &mesh, live_verts, params);
    let mut hits: Vec<Option<Hit>> = vec![None; samples.len()];

    // The vertices that move, and their index among the unknowns.
    let mut index = vec![u32::MAX; n];
    let mut verts = Vec::new();
    for (v, slot) in index.iter_mut().enumerate() {
        if !mesh.faces(v as u32).is_empty() {
            *slot = verts.len() as u32;
            verts.push(v as u32);
        }
    }
    let unknowns = Unknowns {
        rows: Rows::new(&mesh, &verts, &index),
        verts,
        index,
    };

    // A light decimation leaves its vertices close to the input already: one round is enough
    // (measured at 20k of 107k and of 200k triangles: the same mean errors as two or three
    // rounds; a third round was 1% better at 2k, where it is kept).
    let passes = if input_pos.len() < LIGHT_BELOW * live_verts {
        params.passes.min(params.light_passes)
    } else {
        params.passes
    };
    for _ in 0..passes {
        // Project every sample, starting from its last face (or its owner's faces). The
        // faces' corners and planes are gathered first: the projections read them many times
        // over.
        let faces: Vec<Face> = tris
            .par_iter()
            .map(|t| Face::new(t.map(|v| pos[v as usize])))
            .collect();
        samples
            .par_iter()
            .zip(hits.par_iter_mut())
            .for_each(|(s, hit)| {
                *hit = match hit {
                    Some(h) => project(&mesh, &faces, s.p, &[h.tri], 8),
                    None => project(&mesh, &faces, s.p, mesh.faces(s.start), 8),
                }
            });
        let x = solve_moves(&samples, &hits, tris, pos, quad, &unknowns, params);
        apply_moves(&x, tris, pos, &unknowns);
    }
}

/// The samples of the input surface: its vertices, each with a third of its faces' area, and
/// (optionally) its faces' centroids; each with the decimated vertex its projection starts from.
fn take_samples(
    input_pos: &[[f64; 3]],
    input_tris: &[[u32; 3]],
    owner: &[u32],
    mesh: &Compact,
    live_verts: usize,
    params: &Params,
) -> Vec<Sample> {
    let centroids = params.centroids || input_pos.len() < CENTROIDS_BELOW * live_verts;
    let share = if centroids { 0.5 } else { 1.0 };
    // Twice each input face's area.
    let area2: Vec<f64> = input_tris
        .par_iter()
        .map(|t| {
            let p = t.map(|v| input_pos[v as usize]);
            normal_and_quality(p[0], p[1], p[2]).1
        })
        .collect();
    let mut weight = vec![0.0f64; input_pos.len()];
    for (t, &len) in input_tris.iter().zip(&area2) {
        for &v in t {
            weight[v as usize] += share * len / 6.0;
        }
    }
    // Heavy decimations take every k-th vertex only, its weight times k.
    let stride = input_pos
        .len()
        .div_ceil(SAMPLES_PER_VERTEX * live_verts.max(1))
        .max(1);
    // Sized up front: each sample is 40 bytes, and growing the vector would touch twice the
    // memory (fresh pages are zeroed on first touch, a visible share of a light decimation).
    let centroid_stride = params.centroid_stride.max(1);
    let centroid_count = if centroids {
        input_tris.len().div_ceil(centroid_stride)
    } else {
        0
    };
    let mut samples: Vec<Sample> =
        Vec::with_capacity(input_pos.len().div_ceil(stride) + centroid_count);
    for v in (0..input_pos.len()).step_by(stride) {
        if weight[v] > 0.0 && !mesh.faces(owner[v]).is_empty() {
            samples.push(Sample {
                p: input_pos[v],
                w: weight[v] * stride as f64,
                start: owner[v],
            });
        }
    }
    if centroids {
        for (t, &len) in input_tris.iter().zip(&area2).step_by(centroid_stride) {
            let start = owner[t[0] as usize];
            if len > 0.0 && !mesh.faces(start).is_empty() {
                let p = t.map(|v| input_pos[v as usize]);
                samples.push(Sample {
                    p: [0, 1, 2].map(|k| (p[0][k] + p[1][k] + p[2][k]) / 3.0),
                    w: share * len / 2.0 * centroid_stride as f64,
                    start,
                });
            }
        }
    }
    samples
}

/// The moving vertices (`verts`), each vertex's index among them (`index`, `u32::MAX` for one
/// that does not move), and the sparse rows of their coupling.
struct Unknowns {
    rows: Rows,
    verts: Vec<u32>,
    index: Vec<u32>,
}

/// One round's moves of the vertices: the normal equations of the samples' squared distances
/// to their projections plus the quadrics' share, damped, solved by preconditioned conjugate
/// gradients from zero.
fn solve_moves(
    samples: &[Sample],
    hits: &[Option<Hit>],
    tris: &[[u32; 3]],
    pos: &[[f64; 3]],
    quad: &[Quadric],
    unknowns: &Unknowns,
    params: &Params,
) -> Vec<[f64; 3]> {
    let Unknowns { rows, verts, index } = unknowns;
    let m = verts.len();
    let qw = params.quadric_weight;
    // The samples enter the normal equations only through the face they project onto,
    // and the same way in x, y and z: per face `M = sum w b b^T` (its corners coupled)
    // and `g = sum w b p`. The system is then `(K (x) I3 + blocks) x = rhs` with `K` the
    // scalar vertex-by-vertex sum of the `M`s: a product with it is a pass over the
    // vertices' rings instead of the (up to 16 times more) samples.
    let mut coupling = vec![[0.0f64; 6]; tris.len()];
    let mut pulls = vec![[[0.0f64; 3]; 3]; tris.len()];
    for (s, h) in samples.iter().zip(hits) {
        let Some(h) = h else { continue };
        let (w, b) = (s.w, h.bary);
        add_outer(&mut coupling[h.tri as usize], w, b);
        let g = &mut pulls[h.tri as usize];
        for (j, gj) in g.iter_mut().enumerate() {
            let wb = w * b[j];
            for (g, &pk) in gj.iter_mut().zip(&s.p) {
                *g += wb * pk;
            }
        }
    }
    let k_mat = rows.values(&coupling);
    let diag: Vec<f64> = (0..m).map(|i| k_mat[rows.diag[i] as usize]).collect();
    // Right-hand side: minus the gradient, `sum g - K pos`, less the quadric's pull.
    let mut rhs = vec![[0.0f64; 3]; m];
    for (f, t) in tris.iter().enumerate() {
        for (j, &v) in t.iter().enumerate() {
            let g = pulls[f][j];
            let r = &mut rhs[index[v as usize] as usize];
            for k in 0..3 {
                r[k] += g[k];
            }
        }
    }
    let here: Vec<[f64; 3]> = verts.iter().map(|&v| pos[v as usize]).collect();
    rhs.par_iter_mut().enumerate().for_each(|(i, r)| {
        let kp = rows.times(&k_mat, &here, i);
        let q = quad[verts[i] as usize].half_gradient(here[i]);
        for k in 0..3 {
            r[k] -= kp[k] + qw * q[k];
        }
    });
    let mean_diag = diag.iter().sum::<f64>() / m.max(1) as f64;
    let lambda: Vec<f64> = diag
        .iter()
        .map(|&d| params.damping * d + 1e-6 * mean_diag)
        .collect();
    let qmat: Vec<[[f64; 3]; 3]> = verts.iter().map(|&v| quad[v as usize].matrix()).collect();
    let block = |i: usize| -> [[f64; 3]; 3] {
        let mut b = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                b[r][c] = qw * qmat[i][r][c];
            }
            b[r][r] += diag[i] + lambda[i];
        }
        b
    };
    let blocks: Vec<[[f64; 3]; 3]> = (0..m).map(block).collect();
    // A x: `K` couples the vertices; the blocks hold the quadric and damping.
    let apply = |x: &[[f64; 3]], out: &mut [[f64; 3]]| {
        out.par_iter_mut().enumerate().for_each(|(i, o)| {
            let y = rows.times(&k_mat, x, i);
            let (q, l) = (&qmat[i], lambda[i]);
            for r in 0..3 {
                o[r] = qw * dot(q[r], x[i]) + l * x[i][r] + y[r];
            }
        });
    };
    let precondition = |r: &[[f64; 3]]| -> Vec<[f64; 3]> {
        r.iter().zip(&blocks).map(|(r, b)| solve3(b, *r)).collect()
    };
    conjugate_gradients(rhs, apply, precondition, params.cg_iterations)
}

/// Preconditioned conjugate gradients for `A x = rhs` from zero, `apply` giving `A p` and
/// `precondition` the preconditioned residual; stops early where the system stops being
/// positive (a NaN or a direction of no curvature).
fn conjugate_gradients(
    rhs: Vec<[f64; 3]>,
    apply: impl Fn(&[[f64; 3]], &mut [[f64; 3]]),
    precondition: impl Fn(&[[f64; 3]]) -> Vec<[f64; 3]>,
    iterations: usize,
) -> Vec<[f64; 3]> {
    let vdot =
        |a: &[[f64; 3]], b: &[[f64; 3]]| a.iter().zip(b).map(|(x, y)| dot(*x, *y)).sum::<f64>();
    let m = rhs.len();
    let mut x = vec![[0.0f64; 3]; m];
    let mut r = rhs;
    let mut z = precondition(&r);
    let mut p = z.clone();
    let mut rz = vdot(&r, &z);
    let mut ap = vec![[0.0f64; 3]; m];
    for _ in 0..iterations {
        if rz.is_nan() || rz <= 0.0 {
            break;
        }
        apply(&p, &mut ap);
        let pap = vdot(&p, &ap);
        if pap.is_nan() || pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        for i in 0..m {
            for k in 0..3 {
                x[i][k] += alpha * p[i][k];
                r[i][k] -= alpha * ap[i][k];
            }
        }
        z = precondition(&r);
        let rz_new = vdot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..m {
            for k in 0..3 {
                p[i][k] = z[i][k] + beta * p[i][k];
            }
        }
    }
    x
}

/// Moves the vertices by `x`, then takes back the moves of any face that would fold or become
/// a needle, until none does.
fn apply_moves(x: &[[f64; 3]], tris: &[[u32; 3]], pos: &mut [[f64; 3]], unknowns: &Unknowns) {
    let Unknowns { verts, index, .. } = unknowns;
    let old: Vec<[f64; 3]> = verts.iter().map(|&v| pos[v as usize]).collect();
    for (i, &v) in verts.iter().enumerate() {
        if x[i].iter().all(|c| c.is_finite()) {
            let p = &mut pos[v as usize];
            for k in 0..3 {
                p[k] += x[i][k];
            }
        }
    }
    let before: Vec<([f64; 3], f64, f64)> = tris
        .iter()
        .map(|t| {
            let p = t.map(|v| old[index[v as usize] as usize]);
            normal_and_quality(p[0], p[1], p[2])
        })
        .collect();
    loop {
        let mut reverted = false;
        for (t, &(n0, l0, q0)) in tris.iter().zip(&before) {
            let p = t.map(|v| pos[v as usize]);
            let (n1, l1, q1) = normal_and_quality(p[0], p[1], p[2]);
            let bad =
                (l0 > 0.0 && dot(n0, n1) < MIN_FACE_COS * l0 * l1) || (q1 < MIN_QUALITY && q1 < q0);
            if bad {
                for &v in t {
                    let o = old[index[v as usize] as usize];
                    if pos[v as usize] != o {
                        pos[v as usize] = o;
                        reverted = true;
                    }
                }
            }
        }
        if !reverted {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Skipping the faces whose plane is farther than the best so far finds the same face and
    /// coordinates as evaluating every candidate, walk included.
    #[test]
    fn pruned_projection_matches_every_face_evaluated() {
        // A bumpy 8 x 8 grid of quads (mm), two triangles each.
        let k = 9u32;
        let pos: Vec<[f64; 3]> = (0..k * k)
            .map(|i| {
                let (x, y) = (f64::from(i % k), f64::from(i / k));
                [x * 10.0, y * 10.0, 3.0 * (0.7 * x).sin() * (0.5 * y).cos()]
            })
            .collect();
        let mut tris = Vec::new();
        for y in 0..k - 1 {
            for x in 0..k - 1 {
                let v = y * k + x;
                tris.push([v, v + 1, v + k + 1]);
                tris.push([v, v + k + 1, v + k]);
            }
        }
        let mesh = Compact::new(&tris, pos.len());
        let faces: Vec<Face> = tris
            .iter()
            .map(|t| Face::new(t.map(|v| pos[v as usize])))
            .collect();
        // The reference: every candidate and every face around the rim, no skipping.
        let full = |p: [f64; 3], from: &[u32]| -> Hit {
            let eval = |f: u32| {
                let c = faces[f as usize].corners;
                closest_bary(p, c[0], c[1], c[2])
            };
            let mut best: Option<(u32, [f64; 3], f64)> = None;
            for &f in from {
                let (b, d) = eval(f);
                if best.is_none_or(|x| d < x.2) {
                    best = Some((f, b, d));
                }
            }
            let (mut tri, mut bary, mut d2) = best.unwrap();
            for _ in 0..8 {
                if bary.iter().all(|&b| b > 0.0) {
                    break;
                }
                let t = tris[tri as usize];
                let mut improved = false;
                for j in 0..3 {
                    if bary[j] <= 0.0 {
                        continue;
                    }
                    for &f in mesh.faces(t[j]) {
                        let (b, d) = eval(f);
                        if f != tri && d < d2 {
                            (tri, bary, d2) = (f, b, d);
                            improved = true;
                        }
                    }
                }
                if !improved {
                    break;
                }
            }
            Hit { tri, bary }
        };
        let mut x = 7u64;
        let mut next = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut skippable = 0;
        for _ in 0..2000 {
            let p = [next() * 80.0, next() * 80.0, (next() - 0.5) * 8.0];
            let start = (next() * f64::from(k * k)) as u32;
            let from = mesh.faces(start);
            let got = project(&mesh, &faces, p, from, 8).unwrap();
            let want = full(p, from);
            assert_eq!(got.tri, want.tri, "{p:?} from {start}");
            assert_eq!(got.bary, want.bary, "{p:?} from {start}");
            // Some candidate's plane is farther than the answer: a face the skip can leave out.
            let c = faces[want.tri as usize].corners;
            let d2 = closest_bary(p, c[0], c[1], c[2]).1;
            skippable += from
                .iter()
                .filter(|&&f| faces[f as usize].farther_than(p, d2))
                .count();
        }
        assert!(
            skippable > 2000,
            "the skip was barely exercised: {skippable}"
        );
    }

    /// The per-face sums give the same matrix products as summing sample by sample.
    #[test]
    fn rows_multiply_like_the_samples() {
        // Two triangles sharing the edge 1-2, vertex 3 unused.
        let tris = [[0u32, 1, 2], [2, 1, 4]];
        let mesh = Compact::new(&tris, 5);
        let verts = [0u32, 1, 2, 4];
        let index = [0u32, 1, 2, u32::MAX, 3];
        let rows = Rows::new(&mesh, &verts, &index);
        // Samples: (face, barycentric coordinates, weight).
        let samples = [
            (0usize, [0.2, 0.3, 0.5], 1.5),
            (0, [0.6, 0.1, 0.3], 0.5),
            (1, [0.1, 0.8, 0.1], 2.0),
        ];
        let mut per_face = [[0.0f64; 6]; 2];
        for &(f, b, w) in &samples {
            add_outer(&mut per_face[f], w, b);
        }
        let vals = rows.values(&per_face);
        let x = [
            [1.0, -2.0, 0.5],
            [0.0, 3.0, 1.0],
            [2.0, 2.0, -1.0],
            [-1.0, 0.5, 4.0],
        ];
        // Directly: each sample adds w b_j (sum_k b_k x_k) to corner j.
        let mut direct = [[0.0f64; 3]; 4];
        for &(f, b, w) in &samples {
            let ix = tris[f].map(|v| index[v as usize] as usize);
            let c: [f64; 3] =
                std::array::from_fn(|k| (0..3).map(|j| b[j] * x[ix[j]][k]).sum::<f64>());
            for j in 0..3 {
                for k in 0..3 {
                    direct[ix[j]][k] += w * b[j] * c[k];
                }
            }
        }
        for i in 0..4 {
            let y = rows.times(&vals, &x, i);
            for k in 0..3 {
                assert!(
                    (y[k] - direct[i][k]).abs() < 1e-12,
                    "{i} {k}: {y:?} {:?}",
                    direct[i]
                );
            }
            let d = vals[rows.diag[i] as usize];
            let want: f64 = samples
                .iter()
                .filter_map(|&(f, b, w)| {
                    let j = tris[f]
                        .iter()
                        .position(|&v| index[v as usize] as usize == i)?;
                    Some(w * b[j] * b[j])
                })
                .sum();
            assert!((d - want).abs() < 1e-12, "diag {i}: {d} {want}");
        }
    }
}
