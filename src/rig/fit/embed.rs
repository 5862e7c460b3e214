//! Embedded deformation with the skeleton as the deformation graph: one affine map per joint,
//! blended by the skin weights, fitted to the scan by closest points both ways, its normal
//! equations summed in a fixed order.

use super::*;

/// Knobs of the skeleton-embedded deformation.
#[derive(Debug, Clone, PartialEq)]
pub struct EmbedOptions {
    /// Per pass: (weight of keeping each joint's affine map near the identity, weight of each
    /// joint's map agreeing with where its neighbours go), both relative to the data; stiff
    /// first.
    pub schedule: Vec<(f64, f64)>,
    pub max_distance_mm: f32,
    pub min_normal_cos: f32,
    /// Weight of the point-to-point rows beside the point-to-plane ones (keeps the surface from
    /// sliding along itself).
    pub point_weight: f64,
}

impl Default for EmbedOptions {
    fn default() -> Self {
        EmbedOptions {
            schedule: vec![
                (1.0, 10.0),
                (0.3, 3.0),
                (0.1, 1.0),
                (0.05, 0.5),
                (0.03, 0.3),
                (0.03, 0.3),
                (0.03, 0.3),
            ],
            max_distance_mm: 80.0,
            min_normal_cos: 0.3,
            point_weight: 0.1,
        }
    }
}

/// Unknowns per joint: the affine map's three rows, then the joint's translation.
pub(super) const NODE: usize = 12;
pub(super) const NODES: usize = JOINTS;
pub(super) const UNKNOWNS: usize = NODE * NODES;

/// Items per chunk of [`sum_in_order`]: fixed, so the sums' order does not depend on the
/// number of threads either.
pub(super) const SUM_CHUNK: usize = 2048;

/// The normal equations `add` builds from every item, summed chunk by chunk in the items'
/// order: rayon's fold and reduce split where the thread scheduling lands, and float sums in
/// another order round differently, so the same scan would not rig byte for byte the same
/// under another load.
pub(super) fn sum_in_order<T: Sync>(
    items: &[T],
    add: impl Fn(&mut Normal, usize, &T) + Sync,
) -> Normal {
    items
        .par_chunks(SUM_CHUNK)
        .enumerate()
        .map(|(c, chunk)| {
            let mut acc = Normal::new();
            for (k, item) in chunk.iter().enumerate() {
                add(&mut acc, c * SUM_CHUNK + k, item);
            }
            acc
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(Normal::new(), Normal::merge)
}

/// Normal equations of a linear least-squares problem in the nodes' unknowns.
pub(super) struct Normal {
    pub(super) ata: Vec<f64>,
    pub(super) atb: Vec<f64>,
    pub(super) weight: f64,
}

impl Normal {
    pub(super) fn new() -> Self {
        Normal {
            ata: vec![0.0; UNKNOWNS * UNKNOWNS],
            atb: vec![0.0; UNKNOWNS],
            weight: 0.0,
        }
    }

    /// Adds the row `coeffs . x = rhs` with weight `w`.
    pub(super) fn add(&mut self, coeffs: &[(usize, f64)], rhs: f64, w: f64) {
        for &(i, ci) in coeffs {
            self.atb[i] += w * ci * rhs;
            let row = &mut self.ata[i * UNKNOWNS..(i + 1) * UNKNOWNS];
            for &(j, cj) in coeffs {
                row[j] += w * ci * cj;
            }
        }
        self.weight += w;
    }

    pub(super) fn merge(mut self, other: Normal) -> Normal {
        self.ata
            .iter_mut()
            .zip(&other.ata)
            .for_each(|(a, b)| *a += b);
        self.atb
            .iter_mut()
            .zip(&other.atb)
            .for_each(|(a, b)| *a += b);
        self.weight += other.weight;
        self
    }
}

/// One deformed template vertex as a linear function of the unknowns, projected on `dir`:
/// `dir . v' = coeffs . x + constant`.
pub(super) fn vertex_row(
    v: &Point3<f32>,
    w: &Weights,
    nodes: &[Point3<f32>; NODES],
    dir: &Vector3<f64>,
    scale: f64,
    coeffs: &mut Vec<(usize, f64)>,
) -> f64 {
    let mut constant = 0.0;
    for j in 0..NODES {
        let wj = w[j] as f64 * scale;
        if wj <= 0.0 {
            continue;
        }
        let d = (v - nodes[j]).cast::<f64>();
        let base = NODE * j;
        for r in 0..3 {
            if dir[r] == 0.0 {
                continue;
            }
            for c in 0..3 {
                coeffs.push((base + 3 * r + c, wj * dir[r] * d[c]));
            }
            coeffs.push((base + 9 + r, wj * dir[r]));
        }
        constant += wj * dir.dot(&nodes[j].coords.cast::<f64>());
    }
    constant
}

/// The deformed position of a template vertex under the unknowns `x`.
pub(super) fn deform(
    v: &Point3<f32>,
    w: &Weights,
    nodes: &[Point3<f32>; NODES],
    x: &[f64],
) -> Point3<f32> {
    let mut out = Vector3::<f64>::zeros();
    for j in 0..NODES {
        let wj = w[j] as f64;
        if wj <= 0.0 {
            continue;
        }
        let d = (v - nodes[j]).cast::<f64>();
        let b = NODE * j;
        let mut p = nodes[j].coords.cast::<f64>();
        for r in 0..3 {
            p[r] += x[b + 3 * r] * d[0]
                + x[b + 3 * r + 1] * d[1]
                + x[b + 3 * r + 2] * d[2]
                + x[b + 9 + r];
        }
        out += p * wj;
    }
    Point3::from(out.cast::<f32>())
}

/// What every pass of `embed` fits against: the template at rest and its graph.
struct Embedding<'a> {
    rest: &'a [Point3<f32>],
    triangles: &'a [[u32; 3]],
    weights: &'a [Weights],
    nodes: &'a [Point3<f32>; NODES],
    options: &'a EmbedOptions,
}

/// Deforms the template with one affine map per skeleton joint, blended by its skin weights
/// (embedded deformation, Sumner et al. 2007, with the skeleton as the deformation graph), fitted
/// to the scan by iterated closest points both ways: the bones stretch, thicken and bend to the
/// scan's proportions and the joints, being the graph's nodes, go where their bones put them.
/// Returns the moved joints; `vertices` are deformed in place.
pub fn embed(
    vertices: &mut [Point3<f32>],
    triangles: &[[u32; 3]],
    weights: &[Weights],
    joints: &[Point3<f32>; NODES],
    target: ScanTarget,
    height_mm: f32,
    options: &EmbedOptions,
) -> Result<[Point3<f32>; NODES]> {
    let (scan, samples) = (target.index, target.samples);
    let rest: Vec<Point3<f32>> = vertices.to_vec();
    let nodes = *joints;
    let fit = Embedding {
        rest: &rest,
        triangles,
        weights,
        nodes: &nodes,
        options,
    };
    let mut x = identity_maps();
    let edges = graph_edges();
    let bone_mm = 0.1 * height_mm as f64;
    for &(alpha, beta) in &options.schedule {
        let normals = vertex_normals(vertices, triangles);
        let current: &[Point3<f32>] = vertices;
        let forward = sum_forward(&fit, current, &normals, scan);
        let backward = sum_backward(&fit, current, samples);
        let mut sys = forward.merge(backward);
        let data = sys.weight.max(1.0);
        add_edge_rows(&mut sys, &nodes, &edges, beta * data / edges.len() as f64);
        add_identity_rows(
            &mut sys,
            alpha * data * bone_mm * bone_mm / (9 * NODES) as f64,
        );
        x = solve_maps(sys)?;
        vertices
            .par_iter_mut()
            .zip(&rest)
            .zip(weights)
            .for_each(|((v, r), w)| *v = deform(r, w, &nodes, &x));
    }
    Ok(moved_joints(&nodes, &x))
}

/// Every joint's affine map the identity, its translation zero.
fn identity_maps() -> Vec<f64> {
    let mut x = vec![0.0f64; UNKNOWNS];
    for j in 0..NODES {
        for r in 0..3 {
            x[NODE * j + 3 * r + r] = 1.0;
        }
    }
    x
}

/// The skeleton's bones, both ways.
fn graph_edges() -> Vec<(usize, usize)> {
    let mut edges: Vec<(usize, usize)> = Vec::new();
    for (k, p) in JOINT_PARENTS.iter().enumerate() {
        if let Some(p) = *p {
            edges.push((p, k));
            edges.push((k, p));
        }
    }
    edges
}

/// Template vertices to their closest scan points.
fn sum_forward(
    fit: &Embedding,
    current: &[Point3<f32>],
    normals: &[Vector3<f32>],
    scan: &TriangleIndex,
) -> Normal {
    let (rest, weights, nodes, options) = (fit.rest, fit.weights, fit.nodes, fit.options);
    sum_in_order(current, |acc, i, v| {
        let Some(hit) = scan.closest(v) else {
            return;
        };
        let n = scan.normal(hit.triangle);
        if hit.distance > options.max_distance_mm || n.dot(&normals[i]) < options.min_normal_cos {
            return;
        }
        let mut coeffs = Vec::with_capacity(64);
        let target = hit.point.coords.cast::<f64>();
        let n64 = n.cast::<f64>();
        let c = vertex_row(&rest[i], &weights[i], nodes, &n64, 1.0, &mut coeffs);
        acc.add(&coeffs, n64.dot(&target) - c, 1.0);
        for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
            coeffs.clear();
            let c = vertex_row(&rest[i], &weights[i], nodes, &axis, 1.0, &mut coeffs);
            acc.add(&coeffs, axis.dot(&target) - c, options.point_weight);
        }
    })
}

/// Scan samples to their closest template points.
fn sum_backward(
    fit: &Embedding,
    current: &[Point3<f32>],
    samples: &[(Point3<f32>, Vector3<f32>)],
) -> Normal {
    let (rest, triangles, weights, nodes, options) =
        (fit.rest, fit.triangles, fit.weights, fit.nodes, fit.options);
    let index = TriangleIndex::new(current, triangles);
    sum_in_order(samples, |acc, _, (s, ns)| {
        let Some(hit) = index.closest(s) else {
            return;
        };
        if hit.distance > options.max_distance_mm
            || index.normal(hit.triangle).dot(ns) < options.min_normal_cos
        {
            return;
        }
        let tri = triangles[hit.triangle];
        let target = s.coords.cast::<f64>();
        let mut dirs = vec![(ns.cast::<f64>(), 1.0)];
        for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
            dirs.push((axis, options.point_weight));
        }
        let mut coeffs = Vec::with_capacity(192);
        for (dir, w) in dirs {
            coeffs.clear();
            let mut c = 0.0;
            for (k, &vi) in tri.iter().enumerate() {
                let vi = vi as usize;
                c += vertex_row(
                    &rest[vi],
                    &weights[vi],
                    nodes,
                    &dir,
                    hit.bary[k] as f64,
                    &mut coeffs,
                );
            }
            acc.add(&coeffs, dir.dot(&target) - c, w);
        }
    })
}

/// Neighbouring joints agree on where they go.
fn add_edge_rows(
    sys: &mut Normal,
    nodes: &[Point3<f32>; NODES],
    edges: &[(usize, usize)],
    wb: f64,
) {
    for &(j, k) in edges {
        let d = (nodes[k] - nodes[j]).cast::<f64>();
        for r in 0..3 {
            let mut coeffs: Vec<(usize, f64)> =
                (0..3).map(|c| (NODE * j + 3 * r + c, d[c])).collect();
            coeffs.push((NODE * j + 9 + r, 1.0));
            coeffs.push((NODE * k + 9 + r, -1.0));
            sys.add(&coeffs, d[r], wb);
        }
    }
}

/// Each map stays near the identity (in bone-length units).
fn add_identity_rows(sys: &mut Normal, wa: f64) {
    for j in 0..NODES {
        for r in 0..3 {
            for c in 0..3 {
                sys.add(
                    &[(NODE * j + 3 * r + c, 1.0)],
                    if r == c { 1.0 } else { 0.0 },
                    wa,
                );
            }
        }
    }
}

/// The maps that solve the normal equations.
fn solve_maps(sys: Normal) -> Result<Vec<f64>> {
    let a = DMatrix::from_row_slice(UNKNOWNS, UNKNOWNS, &sys.ata);
    let b = DVector::from_vec(sys.atb);
    let Some(ch) = a.cholesky() else {
        bail!("the template's deformation is under-determined (too little scan overlap)");
    };
    Ok(ch.solve(&b).iter().copied().collect())
}

/// The joints moved by their own maps' translations.
fn moved_joints(nodes: &[Point3<f32>; NODES], x: &[f64]) -> [Point3<f32>; NODES] {
    let mut moved = *nodes;
    for j in 0..NODES {
        for r in 0..3 {
            moved[j][r] += x[NODE * j + 9 + r] as f32;
        }
    }
    moved
}
