//! Deformation-sensitive quadrics (after Mohr and Gleicher 2003): a rigged model is posed in a
//! few sample poses, and each posed face plane is pulled back into the rest frame through the
//! vertex's own skinning transform. A collapse then pays for the error its placement makes in
//! those poses too, so vertices stay where the surface bends when the body moves (elbows,
//! knees, shoulders) although it is flat at rest.

use super::collapse::face_plane;
use super::quadric::Quadric;
use super::refine::Compact;
use crate::body::Rig;
use crate::body::human::{Pose, PoseMap};
use crate::body::pose::ANGLE_LIMITS;
use crate::body::skinning::{Blend, Skinner};
use anyhow::Result;
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// Seed of the sample poses (fixed: the same input decimates the same way).
const POSE_SEED: u64 = 0x5eed_d0c5;

/// `count` poses with every angle uniform within its limits (the tracker's search space).
pub fn sample_poses(count: usize) -> Vec<Pose> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(POSE_SEED);
    (0..count)
        .map(|_| {
            let mut p = Pose::rest(Vector3::zeros(), UnitQuaternion::identity());
            for (a, &(lo, hi)) in p.angles.iter_mut().zip(&ANGLE_LIMITS) {
                *a = rng.random_range(lo..=hi);
            }
            p
        })
        .collect()
}

/// Per vertex, the mean over `poses` of its posed faces' plane quadrics (area weighted),
/// pulled back into the rest frame; positions are relative to `centre` as in the work mesh.
/// Errors when the rig's skeleton is not the tracker's.
pub(super) fn pose_quadrics(
    rig: &Rig,
    rest: &[Point3<f32>],
    centre: Point3<f64>,
    tris: &[[u32; 3]],
    poses: &[Pose],
) -> Result<Vec<Quadric>> {
    let map = PoseMap::new(&rig.skeleton)?;
    let n = rest.len();
    // Each vertex's faces in ascending order: the per-vertex sums gather in parallel and add
    // in the order a scatter over the faces would.
    let adjacency = Compact::new(tris, n);
    let mut total = vec![Quadric::default(); n];
    let mut skinner = Skinner::new();
    let mut globals = Vec::new();
    let mut transforms = Vec::new();
    let mut maps = vec![([[0.0f64; 3]; 3], [0.0f64; 3]); n];
    let mut posed = vec![[0.0f64; 3]; n];
    let mut planes = vec![Quadric::default(); tris.len()];
    let share = 1.0 / poses.len().max(1) as f64;
    let c = [centre.x, centre.y, centre.z];
    for pose in poses {
        map.globals_into(&rig.skeleton, pose, &mut globals);
        skinner.vertex_transforms(rig, &globals, Blend::DualQuaternion, &mut transforms);
        // Posed positions relative to the centre, and each vertex's map from its centred rest
        // position to them: p' - c = M (p - c) + (M c + t - c).
        maps.par_iter_mut()
            .zip(posed.par_iter_mut())
            .zip(transforms.par_iter().zip(rest))
            .for_each(|((map, out), (m, p))| {
                let m = m.cast::<f64>();
                let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
                let t = std::array::from_fn(|i| {
                    (0..3).map(|k| r[i][k] * c[k]).sum::<f64>() + m[(i, 3)] - c[i]
                });
                let q = [
                    f64::from(p.x) - c[0],
                    f64::from(p.y) - c[1],
                    f64::from(p.z) - c[2],
                ];
                *out = std::array::from_fn(|i| (0..3).map(|k| r[i][k] * q[k]).sum::<f64>() + t[i]);
                *map = (r, t);
            });
        planes.par_iter_mut().zip(tris).for_each(|(q, t)| {
            let [a, b, c] = t.map(|v| posed[v as usize]);
            *q = face_plane(a, b, c).map_or(Quadric::default(), |(u, d, area)| {
                Quadric::plane(u, d, area * share, area * share)
            });
        });
        total
            .par_iter_mut()
            .zip(maps.par_iter())
            .enumerate()
            .for_each(|(v, (acc, (r, t)))| {
                let mut sum = Quadric::default();
                for &f in adjacency.faces(v as u32) {
                    sum += planes[f as usize];
                }
                *acc += sum.pulled_back(*r, *t);
            });
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vertex_lies_on_its_own_posed_planes() {
        let mut body = crate::body::builtin::by_name("F1").unwrap();
        body.mesh.compute_normals();
        let rig = body.rig.as_ref().unwrap();
        let centre = Point3::new(10.0, 900.0, -5.0);
        let q = pose_quadrics(
            rig,
            &body.mesh.positions,
            centre,
            &body.mesh.triangles,
            &sample_poses(3),
        )
        .unwrap();
        let normals = body.mesh.normals.clone().unwrap();
        let mut off = 0.0f64;
        for (v, (p, qv)) in body.mesh.positions.iter().zip(&q).enumerate().step_by(97) {
            let here = [
                f64::from(p.x) - centre.x,
                f64::from(p.y) - centre.y,
                f64::from(p.z) - centre.z,
            ];
            // Every posed face around the vertex passes through its posed position.
            assert!(qv.error(here) / qv.area_mm2 < 1e-6, "vertex {v}");
            // One mm along the normal costs about one mm^2 (the faces turn a little).
            let n = normals[v].cast::<f64>();
            let out = [here[0] + n.x, here[1] + n.y, here[2] + n.z];
            off = off.max((qv.error(out) / qv.area_mm2 - 1.0).abs());
        }
        assert!(off < 0.6, "{off}");
    }
}
