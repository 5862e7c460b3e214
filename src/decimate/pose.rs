//! Deformation-sensitive quadrics (after Mohr and Gleicher 2003): a rigged model is posed in a
//! few sample poses, and each posed face plane is pulled back into the rest frame through the
//! vertex's own skinning transform. A collapse then pays for the error its placement makes in
//! those poses too, so vertices stay where the surface bends when the body moves (elbows,
//! knees, shoulders) although it is flat at rest.

use super::collapse::face_plane;
use super::quadric::Quadric;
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
    let mut total = vec![Quadric::default(); n];
    let mut skinner = Skinner::new();
    let mut globals = Vec::new();
    let mut transforms = Vec::new();
    let share = 1.0 / poses.len().max(1) as f64;
    for pose in poses {
        map.globals_into(&rig.skeleton, pose, &mut globals);
        skinner.vertex_transforms(rig, &globals, Blend::DualQuaternion, &mut transforms);
        // Posed positions relative to the centre, and each vertex's map from its centred rest
        // position to them: p' - c = M (p - c) + (M c + t - c).
        let maps: Vec<([[f64; 3]; 3], [f64; 3])> = transforms
            .par_iter()
            .map(|m| {
                let m = m.cast::<f64>();
                let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
                let c = [centre.x, centre.y, centre.z];
                let t = std::array::from_fn(|i| {
                    (0..3).map(|k| r[i][k] * c[k]).sum::<f64>() + m[(i, 3)] - c[i]
                });
                (r, t)
            })
            .collect();
        let posed: Vec<[f64; 3]> = rest
            .par_iter()
            .zip(&maps)
            .map(|(p, (r, t))| {
                let q = [
                    f64::from(p.x) - centre.x,
                    f64::from(p.y) - centre.y,
                    f64::from(p.z) - centre.z,
                ];
                std::array::from_fn(|i| (0..3).map(|k| r[i][k] * q[k]).sum::<f64>() + t[i])
            })
            .collect();
        let planes: Vec<Quadric> = tris
            .par_iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| posed[v as usize]);
                face_plane(a, b, c).map_or(Quadric::default(), |(u, d, area)| {
                    Quadric::plane(u, d, area * share, area * share)
                })
            })
            .collect();
        let mut posed_sum = vec![Quadric::default(); n];
        for (t, q) in tris.iter().zip(&planes) {
            for &v in t {
                posed_sum[v as usize] += *q;
            }
        }
        total
            .par_iter_mut()
            .zip(posed_sum.par_iter().zip(&maps))
            .for_each(|(acc, (q, (r, t)))| *acc += q.pulled_back(*r, *t));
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
