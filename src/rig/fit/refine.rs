//! The non-rigid refinement of the template's surface onto the scan's: closest points both
//! ways, displacements smoothed by a membrane whose stiffness falls from pass to pass.

use super::*;

/// Knobs of the non-rigid refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// Membrane stiffness per pass (relative to the data term), stiff first.
    pub stiffness: Vec<f32>,
    /// Correspondences further than this (mm) are ignored.
    pub max_distance_mm: f32,
    /// Correspondences whose surfaces face more apart than this (cosine) are ignored: keeps the
    /// inside of an arm from snapping to the torso.
    pub min_normal_cos: f32,
    /// Smoothing sweeps per pass.
    pub sweeps: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            stiffness: vec![16.0, 8.0, 4.0, 2.0, 1.0],
            max_distance_mm: 40.0,
            min_normal_cos: 0.3,
            sweeps: 40,
        }
    }
}

/// What the template is pulled onto: the scan's triangles, indexed, and samples of its surface
/// with their normals (for the scan-to-template direction).
#[derive(Clone, Copy)]
pub struct ScanTarget<'a> {
    pub index: &'a TriangleIndex<'a>,
    pub samples: &'a [(Point3<f32>, Vector3<f32>)],
}

/// A scan sample's pull on a template triangle: which, where (barycentric), and by how much.
pub(super) type Pull = (usize, [f32; 3], Vector3<f32>);

/// Area-weighted vertex normals.
pub fn vertex_normals(positions: &[Point3<f32>], triangles: &[[u32; 3]]) -> Vec<Vector3<f32>> {
    let mut acc = vec![Vector3::zeros(); positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = (b - a).cross(&(c - a));
        for &i in t {
            acc[i as usize] += n;
        }
    }
    acc.into_iter()
        .map(|n| n.try_normalize(1e-12).unwrap_or_else(Vector3::zeros))
        .collect()
}

/// Pulls the template surface onto the scan: each pass, template vertices go towards their
/// closest scan points and scan samples pull their closest template points, the displacements
/// are smoothed over the template's edges (a membrane solved by Jacobi sweeps) and applied.
pub fn refine(
    vertices: &mut [Point3<f32>],
    triangles: &[[u32; 3]],
    adjacency: &[Vec<u32>],
    target: ScanTarget,
    options: &RefineOptions,
) {
    let (scan, samples) = (target.index, target.samples);
    let n = vertices.len();
    for &lambda in &options.stiffness {
        let normals = vertex_normals(vertices, triangles);
        let mut target = vec![Vector3::<f32>::zeros(); n];
        let mut weight = vec![0.0f32; n];
        let forward: Vec<Option<Vector3<f32>>> = vertices
            .par_iter()
            .zip(&normals)
            .map(|(v, nv)| {
                let hit = scan.closest(v)?;
                let ok = hit.distance <= options.max_distance_mm
                    && scan.normal(hit.triangle).dot(nv) >= options.min_normal_cos;
                ok.then_some(hit.point - v)
            })
            .collect();
        for (i, d) in forward.iter().enumerate() {
            if let Some(d) = d {
                target[i] += d;
                weight[i] += 1.0;
            }
        }
        {
            let index = TriangleIndex::new(vertices, triangles);
            let backward: Vec<Option<Pull>> = samples
                .par_iter()
                .map(|(s, ns)| {
                    let hit = index.closest(s)?;
                    let ok = hit.distance <= options.max_distance_mm
                        && index.normal(hit.triangle).dot(ns) >= options.min_normal_cos;
                    ok.then_some((hit.triangle, hit.bary, s - hit.point))
                })
                .collect();
            for (t, bary, d) in backward.into_iter().flatten() {
                for (k, &vi) in triangles[t].iter().enumerate() {
                    target[vi as usize] += d * bary[k];
                    weight[vi as usize] += bary[k];
                }
            }
        }
        // Mean target per vertex, then the membrane: minimise
        // sum w |u - d|^2 + lambda sum_edges |u_i - u_j|^2.
        let data: Vec<Vector3<f32>> = target
            .iter()
            .zip(&weight)
            .map(|(t, &w)| if w > 0.0 { t / w } else { Vector3::zeros() })
            .collect();
        let wdata: Vec<f32> = weight.iter().map(|w| w.min(2.0)).collect();
        let mut u = data.clone();
        for _ in 0..options.sweeps {
            u = (0..n)
                .into_par_iter()
                .map(|i| {
                    let nb = &adjacency[i];
                    let mut acc = data[i] * wdata[i];
                    for &j in nb {
                        acc += u[j as usize] * lambda;
                    }
                    let den = wdata[i] + lambda * nb.len() as f32;
                    if den > 0.0 {
                        acc / den
                    } else {
                        Vector3::zeros()
                    }
                })
                .collect();
        }
        for (v, d) in vertices.iter_mut().zip(&u) {
            *v += d;
        }
    }
}

/// Mean and 95th percentile of the distances from points to a surface, mm.
pub fn distances_to(index: &TriangleIndex, points: &[Point3<f32>]) -> (f32, f32) {
    crate::mesh::distance::summary(index.distances(points))
}
