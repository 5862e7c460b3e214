//! Deformation-sensitive quadrics (after Mohr and Gleicher 2003): a rigged model is posed in a
//! few sample poses, and each posed face plane is pulled back into the rest frame through the
//! vertex's own skinning transform. A collapse then pays for the error its placement makes in
//! those poses too, so vertices stay where the surface bends when the body moves (elbows,
//! knees, shoulders) although it is flat at rest.

use super::geometry::{Compact, Skin, blend_skin, face_plane};
use super::quadric::Quadric;
use crate::body::Rig;
use crate::body::human::{Pose, PoseMap};
use crate::body::pose::ANGLE_LIMITS;
use crate::body::skinning::{Blend, PosedBones, Skinner};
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

/// The input posed in the sample poses: what both pose terms are built from.
pub(super) struct Posed {
    /// Per pose, the bones' transforms (on positions relative to the centre).
    bones: Vec<PosedBones>,
    /// Per pose, every input vertex's posed position relative to the centre (mm).
    positions: Vec<Vec<[f64; 3]>>,
}

/// Per vertex, the mean over `poses` of its posed faces' plane quadrics (area weighted),
/// pulled back into the rest frame through its own skinning transform; positions are relative
/// to `centre` as in the work mesh. Also returns the posed input, for [`PoseTerm`]. Errors when
/// the rig's skeleton is not the tracker's.
pub(super) fn pose_quadrics(
    rig: &Rig,
    rest: &[Point3<f32>],
    centre: Point3<f64>,
    tris: &[[u32; 3]],
    poses: &[Pose],
) -> Result<(Vec<Quadric>, Posed)> {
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
    let mut planes = vec![Quadric::default(); tris.len()];
    let share = 1.0 / poses.len().max(1) as f64;
    let c = [centre.x, centre.y, centre.z];
    let mut out = Posed {
        bones: Vec::with_capacity(poses.len()),
        positions: Vec::with_capacity(poses.len()),
    };
    for pose in poses {
        map.globals_into(&rig.skeleton, pose, &mut globals);
        skinner.vertex_transforms(rig, &globals, Blend::DualQuaternion, &mut transforms);
        let mut posed = vec![[0.0f64; 3]; n];
        // Posed positions relative to the centre, and each vertex's map from its centred rest
        // position to them: p' - c = M (p - c) + (M c + t - c).
        maps.par_iter_mut()
            .zip(posed.par_iter_mut())
            .zip(transforms.par_iter().zip(rest))
            .for_each(|((map, out), (m, p))| {
                let (r, t) = centred_map(m, c);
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
        out.bones.push(PosedBones::new(
            rig,
            &globals,
            Vector3::new(c[0], c[1], c[2]),
        ));
        out.positions.push(posed);
    }
    Ok((total, out))
}

/// A rest-to-posed map `m` (mm) as it acts on positions relative to `c`:
/// `p' - c = r (p - c) + t`.
fn centred_map(m: &nalgebra::Matrix4<f32>, c: [f64; 3]) -> ([[f64; 3]; 3], [f64; 3]) {
    let m = m.cast::<f64>();
    let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
    let t = std::array::from_fn(|i| (0..3).map(|k| r[i][k] * c[k]).sum::<f64>() + m[(i, 3)] - c[i]);
    (r, t)
}

/// What the joined phase builds its [`PoseTerm`] from.
pub(super) struct PoseInput<'a> {
    pub posed: Posed,
    /// The input's triangles (those the work mesh was made of).
    pub tris: &'a [[u32; 3]],
    /// All poses together, against the rest pose's 1.
    pub weight: f64,
}

/// What a collapse needs to cost a merge in the sample poses as Mohr and Gleicher do: each
/// vertex's posed faces' quadrics kept in the posed frames, and pulled back into the rest
/// frame when an edge is costed, through the transform the merged vertex will have (its
/// blended weights). `pose_quadrics` pulls each vertex's own faces back through its own
/// transform once, at the start, which cannot see that a vertex merged across a joint no
/// longer follows all the faces it took over; this term can, at eight pull-backs a costing,
/// so it serves the joined phase, where the coarse decisions are made.
pub(super) struct PoseTerm {
    bones: Vec<PosedBones>,
    /// Per work vertex, its row in `quads` and `skin` (`u32::MAX` for none).
    slot: Vec<u32>,
    /// Per row, one quadric per pose, in that pose's frame (relative to the centre).
    quads: Vec<Quadric>,
    skin: Vec<([u16; 4], [f32; 4])>,
}

impl PoseTerm {
    /// The term for a work mesh whose input vertex `v` now lives in `owner[v]`, with the
    /// current weights `skin` (indexed by work vertex); `weight` is all the poses' together,
    /// against the rest pose's 1.
    pub(super) fn build(
        posed: &Posed,
        tris: &[[u32; 3]],
        owner: &[u32],
        skin: &Skin,
        weight: f64,
    ) -> PoseTerm {
        let mut slot = vec![u32::MAX; owner.len()];
        let mut rows = 0u32;
        for &o in owner {
            if slot[o as usize] == u32::MAX {
                slot[o as usize] = rows;
                rows += 1;
            }
        }
        let k = posed.positions.len();
        let share = weight / k.max(1) as f64;
        let row_of: Vec<u32> = owner.iter().map(|&o| slot[o as usize]).collect();
        let per_pose: Vec<Vec<Quadric>> = posed
            .positions
            .par_iter()
            .map(|pos| {
                let mut q = vec![Quadric::default(); rows as usize];
                for t in tris {
                    let [a, b, c] = t.map(|v| pos[v as usize]);
                    if let Some((u, d, area)) = face_plane(a, b, c) {
                        let plane = Quadric::plane(u, d, area * share, area * share);
                        for &v in t {
                            q[row_of[v as usize] as usize] += plane;
                        }
                    }
                }
                q
            })
            .collect();
        let mut quads = vec![Quadric::default(); rows as usize * k];
        for (i, q) in per_pose.iter().enumerate() {
            for (r, q) in q.iter().enumerate() {
                quads[r * k + i] = *q;
            }
        }
        let mut rows_skin = vec![([0u16; 4], [0f32; 4]); rows as usize];
        for (v, &s) in slot.iter().enumerate() {
            if s != u32::MAX {
                rows_skin[s as usize] = (skin.0[v], skin.1[v]);
            }
        }
        PoseTerm {
            bones: posed.bones.clone(),
            slot,
            quads,
            skin: rows_skin,
        }
    }

    /// The error, as a rest-frame quadric, that a vertex merged from `a` and `b` (weights
    /// blended half and half) makes in the sample poses.
    pub(super) fn merged(&self, a: u32, b: u32) -> Quadric {
        let (sa, sb) = (
            self.slot[a as usize] as usize,
            self.slot[b as usize] as usize,
        );
        let (ja, wa) = self.skin[sa];
        let (jb, wb) = self.skin[sb];
        let (j, w) = blend_skin(ja, wa, jb, wb, 0.5);
        let k = self.bones.len();
        let mut total = Quadric::default();
        for (i, bones) in self.bones.iter().enumerate() {
            let (r, t) = bones.transform(&j, &w);
            total += (self.quads[sa * k + i] + self.quads[sb * k + i]).pulled_back(r, t);
        }
        total
    }

    /// The error that work vertex `v`, placed at `x` (rest frame) with the weights `joints`,
    /// `weights`, makes in the sample poses against the posed faces it took over; `None` for a
    /// vertex the term does not hold.
    pub(super) fn error_with(
        &self,
        v: usize,
        joints: &[u16; 4],
        weights: &[f32; 4],
        x: [f64; 3],
    ) -> Option<f64> {
        let s = *self.slot.get(v)?;
        if s == u32::MAX {
            return None;
        }
        let k = self.bones.len();
        let total = self
            .bones
            .iter()
            .enumerate()
            .map(|(i, bones)| {
                let (m, t) = bones.transform(joints, weights);
                let y: [f64; 3] =
                    std::array::from_fn(|r| (0..3).map(|c| m[r][c] * x[c]).sum::<f64>() + t[r]);
                self.quads[s as usize * k + i].error(y)
            })
            .sum();
        Some(total)
    }

    /// `b` merged into `a` at parameter `t`.
    pub(super) fn merge(&mut self, a: u32, b: u32, t: f32) {
        let (sa, sb) = (
            self.slot[a as usize] as usize,
            self.slot[b as usize] as usize,
        );
        let k = self.bones.len();
        for i in 0..k {
            let q = self.quads[sb * k + i];
            self.quads[sa * k + i] += q;
        }
        let (ja, wa) = self.skin[sa];
        let (jb, wb) = self.skin[sb];
        self.skin[sa] = blend_skin(ja, wa, jb, wb, t);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `p` relative to `centre`, as the work mesh holds it.
    fn centred(p: &Point3<f32>, centre: Point3<f64>) -> [f64; 3] {
        let d = p.cast::<f64>() - centre;
        [d.x, d.y, d.z]
    }

    #[test]
    fn a_vertex_lies_on_its_own_posed_planes() {
        let mut body = crate::models::by_name("F1").unwrap();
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
        .unwrap()
        .0;
        let normals = body.mesh.normals.clone().unwrap();
        let mut off = 0.0f64;
        for (v, (p, qv)) in body.mesh.positions.iter().zip(&q).enumerate().step_by(97) {
            let here = centred(p, centre);
            // Every posed face around the vertex passes through its posed position.
            assert!(qv.error(here) / qv.area_mm2 < 1e-6, "vertex {v}");
            // One mm along the normal costs about one mm^2 (the faces turn a little).
            let n = normals[v].cast::<f64>();
            let out = [here[0] + n.x, here[1] + n.y, here[2] + n.z];
            off = off.max((qv.error(out) / qv.area_mm2 - 1.0).abs());
        }
        assert!(off < 0.6, "{off}");
    }

    #[test]
    fn a_vertex_with_its_own_weights_lies_on_its_posed_faces_and_with_another_bone_does_not() {
        let body = crate::models::by_name("F1").unwrap();
        let rig = body.rig.as_ref().unwrap();
        let (pos, tris) = (&body.mesh.positions, &body.mesh.triangles);
        let centre = Point3::new(10.0, 900.0, -5.0);
        let posed = pose_quadrics(rig, pos, centre, tris, &sample_poses(4))
            .unwrap()
            .1;
        let owner: Vec<u32> = (0..pos.len() as u32).collect();
        let skin = (rig.skin.joints.clone(), rig.skin.weights.clone());
        let term = PoseTerm::build(&posed, tris, &owner, &skin, 1.0);
        let thigh = rig.skeleton.find("l_hip").unwrap() as u16;
        let pelvis = rig.skeleton.find("pelvis").unwrap() as u16;
        let mut checked = 0;
        for v in (0..pos.len()).filter(|&v| skin.0[v][0] == thigh && skin.1[v][0] >= 1.0) {
            let p = pos[v];
            let here = centred(&p, centre);
            let area = term.quads[term.slot[v] as usize * 4..][..4]
                .iter()
                .map(|q| q.area_mm2)
                .sum::<f64>();
            let own = term.error_with(v, &skin.0[v], &skin.1[v], here).unwrap();
            assert!(own / area < 1e-6, "vertex {v}: {own} mm^2 mm^2");
            // Moved with the pelvis instead, a thigh vertex leaves its posed faces by
            // centimetres in poses that bend the hip.
            let other = term
                .error_with(v, &[pelvis, 0, 0, 0], &[1.0, 0.0, 0.0, 0.0], here)
                .unwrap();
            assert!(other / area > 100.0, "vertex {v}: {other} mm^2 mm^2");
            checked += 1;
        }
        assert!(checked > 10, "{checked} thigh vertices");
    }

    #[test]
    fn a_merge_across_a_joint_pays_in_the_poses_one_within_a_bone_does_not() {
        let body = crate::models::by_name("F1").unwrap();
        let rig = body.rig.as_ref().unwrap();
        let (pos, tris) = (&body.mesh.positions, &body.mesh.triangles);
        let centre = Point3::new(10.0, 900.0, -5.0);
        let (own, posed) = pose_quadrics(rig, pos, centre, tris, &sample_poses(4)).unwrap();
        let owner: Vec<u32> = (0..pos.len() as u32).collect();
        let skin = (rig.skin.joints.clone(), rig.skin.weights.clone());
        let term = PoseTerm::build(&posed, tris, &owner, &skin, 1.0);
        // Normalised errors (mm^2) in the poses of `b` merged into `a`, placed where `a` is:
        // each end's faces pulled back through its own transform (`pose_quadrics`), and all
        // of them through the merged vertex's (`PoseTerm`).
        let merged_at_a = |a: u32, b: u32| {
            let p = pos[a as usize];
            let here = centred(&p, centre);
            let (o, m) = (own[a as usize] + own[b as usize], term.merged(a, b));
            (o.error(here) / o.area_mm2, m.error(here) / m.area_mm2)
        };
        // How far apart two vertices' influences are (summed over joints).
        let apart = |a: usize, b: usize| {
            let mut w = std::collections::BTreeMap::new();
            for k in 0..4 {
                *w.entry(skin.0[a][k]).or_insert(0.0f32) += skin.1[a][k];
                *w.entry(skin.0[b][k]).or_insert(0.0f32) -= skin.1[b][k];
            }
            w.values().map(|d| d.abs()).sum::<f32>()
        };
        let edges = tris
            .iter()
            .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]);
        // An edge inside one bone: the merged vertex moves as both ends, and sees what they do.
        let (a, b) = edges
            .clone()
            .find(|&(a, b)| {
                let (a, b) = (a as usize, b as usize);
                skin.1[a][0] >= 1.0 && apart(a, b) == 0.0
            })
            .unwrap();
        let (own_err, merged_err) = merged_at_a(a, b);
        assert!(
            (merged_err - own_err).abs() < 1e-3 + 1e-3 * own_err,
            "within a bone: {own_err} {merged_err}"
        );
        // Across the left hip: the merged term is the posed distance, over the poses, of a
        // vertex with the blended weights to every face either end had, posed.
        let (pelvis, thigh) = (
            rig.skeleton.find("pelvis").unwrap() as u16,
            rig.skeleton.find("l_hip").unwrap() as u16,
        );
        let (a, b) = edges
            .filter(|&(a, b)| skin.0[a as usize][0] == pelvis && skin.0[b as usize][0] == thigh)
            .max_by(|x, y| {
                let d = |(a, b): (u32, u32)| apart(a as usize, b as usize);
                d(*x).total_cmp(&d(*y))
            })
            .unwrap();
        let (ja, wa) = (skin.0[a as usize], skin.1[a as usize]);
        let (jb, wb) = (skin.0[b as usize], skin.1[b as usize]);
        let blended = super::super::geometry::blend_skin(ja, wa, jb, wb, 0.5);
        let mut one = rig.clone();
        one.skin = crate::body::SkinWeights {
            joints: vec![blended.0],
            weights: vec![blended.1],
        };
        let x = Point3::from((pos[a as usize].coords + pos[b as usize].coords) / 2.0);
        let map = PoseMap::new(&rig.skeleton).unwrap();
        let (mut globals, mut posed_mesh, mut posed_x) = (Vec::new(), Vec::new(), Vec::new());
        let mut skinner = Skinner::new();
        let (mut sum, mut area) = (0.0f64, 0.0f64);
        for pose in &sample_poses(4) {
            map.globals_into(&rig.skeleton, pose, &mut globals);
            skinner.skin(rig, pos, &globals, Blend::DualQuaternion, &mut posed_mesh);
            skinner.skin(&one, &[x], &globals, Blend::DualQuaternion, &mut posed_x);
            for v in [a, b] {
                for t in tris.iter().filter(|t| t.contains(&v)) {
                    let [p, q, r] = t.map(|i| posed_mesh[i as usize].cast::<f64>());
                    let n = (q - p).cross(&(r - p));
                    let d = (posed_x[0].cast::<f64>() - p).dot(&n.normalize());
                    sum += n.norm() / 2.0 * d * d;
                    area += n.norm() / 2.0;
                }
            }
        }
        let m = term.merged(a, b);
        let here = centred(&x, centre);
        let (expected, got) = (sum / area, m.error(here) / m.area_mm2);
        assert!(
            expected > 1.0,
            "{expected} mm^2: the hip does not bend in the poses"
        );
        assert!(
            (got - expected).abs() < 0.01 * expected,
            "across a joint: {got} mm^2, posed {expected}"
        );
    }
}
