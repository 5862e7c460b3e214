//! Skinning: linear blend (LBS) and dual-quaternion blend (DQS, Kavan et al. 2008; the method's
//! choice against LBS's candy-wrapper collapse at twisted joints).

use super::Rig;
use super::skin::MAX_INFLUENCES;
use nalgebra::{
    Matrix3, Matrix4, Point3, Quaternion, RealField, Rotation3, UnitQuaternion, Vector3,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Blend {
    Linear,
    #[default]
    DualQuaternion,
}

/// A rigid transform as a unit dual quaternion: real part the rotation, dual part half the
/// translation times the rotation.
/// Generic over the scalar: the skinner blends in f32, the decimator's costing in f64.
#[derive(Debug, Clone, Copy)]
struct DualQuat<T: RealField + Copy = f32> {
    real: Quaternion<T>,
    dual: Quaternion<T>,
}

impl<T: RealField + Copy> DualQuat<T> {
    fn from_matrix(m: &Matrix4<T>) -> Self {
        let r: Matrix3<T> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let t = Quaternion::from_imag(Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]));
        let real = *rot.quaternion();
        DualQuat {
            real,
            dual: t * real * nalgebra::convert::<f64, T>(0.5),
        }
    }
}

/// Reusable scratch for skinning many poses of one rig without allocating per pose.
#[derive(Debug, Default, Clone)]
pub struct Skinner {
    matrices: Vec<Matrix4<f32>>,
    duals: Vec<DualQuat>,
}

impl Skinner {
    pub fn new() -> Self {
        Self::default()
    }

    /// Skins the rig's rest positions under joint `globals` (posed global transforms, one per
    /// joint) into `out`.
    pub fn skin(
        &mut self,
        rig: &Rig,
        rest: &[Point3<f32>],
        globals: &[Matrix4<f32>],
        blend: Blend,
        out: &mut Vec<Point3<f32>>,
    ) {
        self.load_bones(rig, globals, blend);
        out.clear();
        out.reserve(rest.len());
        let influences = rig.skin.joints.iter().zip(&rig.skin.weights);
        match blend {
            Blend::Linear => {
                let bones = &self.matrices;
                out.extend(
                    rest.iter()
                        .zip(influences)
                        .map(|(v, (js, ws))| linear_point(bones, js, ws, v)),
                );
            }
            Blend::DualQuaternion => {
                for (v, (js, ws)) in rest.iter().zip(influences) {
                    out.push(blend_dual(&self.duals, js, ws).transform(v));
                }
            }
        }
    }

    /// Each vertex's skinning transform under joint `globals` (the map from its rest position to
    /// its posed one): rigid for dual quaternions, the blended matrix for linear blend.
    pub fn vertex_transforms(
        &mut self,
        rig: &Rig,
        globals: &[Matrix4<f32>],
        blend: Blend,
        out: &mut Vec<Matrix4<f32>>,
    ) {
        use rayon::prelude::*;
        self.load_bones(rig, globals, blend);
        out.clear();
        out.reserve(rig.skin.joints.len());
        let influences = rig.skin.joints.par_iter().zip(&rig.skin.weights);
        let this = &*self;
        match blend {
            Blend::Linear => out.par_extend(influences.map(|(js, ws)| this.linear(js, ws))),
            Blend::DualQuaternion => {
                out.par_extend(influences.map(|(js, ws)| blend_dual(&this.duals, js, ws).matrix()))
            }
        }
    }

    /// Every bone's skinning matrix (posed global times inverse bind), and its dual quaternion
    /// when blending those.
    fn load_bones(&mut self, rig: &Rig, globals: &[Matrix4<f32>], blend: Blend) {
        self.matrices.clear();
        self.matrices
            .extend(globals.iter().zip(&rig.inverse_bind).map(|(g, ib)| g * ib));
        if blend == Blend::DualQuaternion {
            self.duals.clear();
            self.duals
                .extend(self.matrices.iter().map(DualQuat::from_matrix));
        }
    }

    /// The weighted sum of a vertex's bone matrices.
    fn linear(&self, js: &[u16; MAX_INFLUENCES], ws: &[f32; MAX_INFLUENCES]) -> Matrix4<f32> {
        let mut m = Matrix4::zeros();
        for k in 0..MAX_INFLUENCES {
            if ws[k] > 0.0 {
                m += self.matrices[js[k] as usize] * ws[k];
            }
        }
        m
    }
}

/// A rest position skinned by linear blend: `Skinner::linear(js, ws).transform_point(v)`
/// without the fourth row, which an affine blend fills with 0 0 0 and the weights' sum. It is
/// the same arithmetic operation for operation (the blend row by row, the product column by
/// column as nalgebra's, the division by the weights' sum), so the same bits, without the
/// fourth row's work on every vertex of every hypothesis the tracker renders.
#[inline(always)]
fn linear_point(
    bones: &[Matrix4<f32>],
    js: &[u16; MAX_INFLUENCES],
    ws: &[f32; MAX_INFLUENCES],
    v: &Point3<f32>,
) -> Point3<f32> {
    let mut m = [[0.0f32; 4]; 3];
    let mut sum = 0.0f32;
    for k in 0..MAX_INFLUENCES {
        let w = ws[k];
        if w > 0.0 {
            let b = &bones[js[k] as usize];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x += b[(r, c)] * w;
                }
            }
            sum += w;
        }
    }
    let p = m.map(|r| r[0] * v.x + r[1] * v.y + r[2] * v.z + r[3]);
    if sum != 0.0 {
        Point3::new(p[0] / sum, p[1] / sum, p[2] / sum)
    } else {
        Point3::new(p[0], p[1], p[2])
    }
}

/// One pose's bone transforms as dual quaternions in f64, acting on positions relative to a
/// centre: for costing many blends of influences against one pose (the decimator prices merged
/// vertices with them), where `Skinner` skins whole meshes in f32.
#[derive(Debug, Clone)]
pub struct PosedBones {
    duals: Vec<DualQuat<f64>>,
}

impl PosedBones {
    /// The bones of `rig` under joint `globals` (posed global transforms, one per joint), as
    /// maps from `p - centre` at rest to `p' - centre` posed.
    pub fn new(rig: &Rig, globals: &[Matrix4<f32>], centre: Vector3<f64>) -> Self {
        let duals = globals
            .iter()
            .zip(&rig.inverse_bind)
            .map(|(g, ib)| {
                let mut m = (g * ib).cast::<f64>();
                let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
                let t = r * centre + m.fixed_view::<3, 1>(0, 3) - centre;
                m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
                DualQuat::from_matrix(&m)
            })
            .collect();
        PosedBones { duals }
    }

    /// The rigid map `(rotation, translation)` that dual-quaternion skinning gives these
    /// influences, blended as `Skinner` blends them.
    pub fn transform(
        &self,
        js: &[u16; MAX_INFLUENCES],
        ws: &[f32; MAX_INFLUENCES],
    ) -> ([[f64; 3]; 3], [f64; 3]) {
        let (rot, t) = blend_dual(&self.duals, js, ws).rotation_translation();
        let r = rot.to_rotation_matrix();
        (
            std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])),
            [t.x, t.y, t.z],
        )
    }
}

fn blend_dual<T: RealField + Copy>(
    duals: &[DualQuat<T>],
    js: &[u16; MAX_INFLUENCES],
    ws: &[f32; MAX_INFLUENCES],
) -> Blended<T> {
    let pivot = duals[js[0] as usize].real;
    let mut real = Quaternion::new(T::zero(), T::zero(), T::zero(), T::zero());
    let mut dual = real;
    for k in 0..MAX_INFLUENCES {
        if ws[k] <= 0.0 {
            continue;
        }
        let d = duals[js[k] as usize];
        // Antipodal quaternions are the same rotation: blend on the pivot's hemisphere.
        let wk = nalgebra::convert::<f32, T>(ws[k]);
        let w = if d.real.dot(&pivot) < T::zero() {
            -wk
        } else {
            wk
        };
        real += d.real * w;
        dual += d.dual * w;
    }
    let n = real.norm();
    Blended {
        real: real / n,
        dual: dual / n,
    }
}

struct Blended<T: RealField + Copy = f32> {
    real: Quaternion<T>,
    dual: Quaternion<T>,
}

impl<T: RealField + Copy> Blended<T> {
    fn rotation_translation(&self) -> (UnitQuaternion<T>, Vector3<T>) {
        // Translation of a unit dual quaternion: 2 * dual * conj(real).
        let t = (self.dual * self.real.conjugate()).imag() * nalgebra::convert::<f64, T>(2.0);
        (UnitQuaternion::new_unchecked(self.real), t)
    }
}

impl Blended {
    fn transform(&self, v: &Point3<f32>) -> Point3<f32> {
        let (rot, t) = self.rotation_translation();
        rot.transform_point(v) + t
    }

    fn matrix(&self) -> Matrix4<f32> {
        let (rot, t) = self.rotation_translation();
        let mut m = rot.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::human::{Pose, PoseMap};

    #[test]
    fn linear_blend_of_points_is_the_blended_matrix_bit_for_bit() {
        let body = crate::models::by_name("M1").unwrap();
        let rig = body.rig.as_ref().unwrap();
        let map = PoseMap::new(&rig.skeleton).unwrap();
        let mut pose = Pose::rest(
            Vector3::new(-35.0, 120.0, 2800.0),
            UnitQuaternion::from_euler_angles(0.1, -0.7, 0.2),
        );
        for (i, a) in pose.angles.iter_mut().enumerate() {
            *a = 0.8 * ((i as f32) * 1.7).sin();
        }
        let mut globals = Vec::new();
        map.globals_into(&rig.skeleton, &pose, &mut globals);
        let mut skinner = Skinner::new();
        let mut posed = Vec::new();
        skinner.skin(
            rig,
            &body.mesh.positions,
            &globals,
            Blend::Linear,
            &mut posed,
        );
        let influences = rig.skin.joints.iter().zip(&rig.skin.weights);
        for ((v, (js, ws)), p) in body.mesh.positions.iter().zip(influences).zip(&posed) {
            let m = skinner.linear(js, ws).transform_point(v);
            assert_eq!(
                [m.x, m.y, m.z].map(f32::to_bits),
                [p.x, p.y, p.z].map(f32::to_bits)
            );
        }
    }

    #[test]
    fn posed_bones_blend_as_the_skinner_does() {
        let body = crate::models::by_name("F1").unwrap();
        let rig = body.rig.as_ref().unwrap();
        let map = PoseMap::new(&rig.skeleton).unwrap();
        let mut pose = Pose::rest(Vector3::new(5.0, -20.0, 2500.0), UnitQuaternion::identity());
        for (i, a) in pose.angles.iter_mut().enumerate() {
            *a = 0.6 * ((i as f32) * 2.3).cos();
        }
        let mut globals = Vec::new();
        map.globals_into(&rig.skeleton, &pose, &mut globals);
        let centre = Vector3::new(12.0, 900.0, -30.0);
        let bones = PosedBones::new(rig, &globals, centre);
        let mut posed = Vec::new();
        Skinner::new().skin(
            rig,
            &body.mesh.positions,
            &globals,
            Blend::DualQuaternion,
            &mut posed,
        );
        let mut worst = 0.0f64;
        for v in (0..body.mesh.positions.len()).step_by(13) {
            let (r, t) = bones.transform(&rig.skin.joints[v], &rig.skin.weights[v]);
            let p = body.mesh.positions[v].cast::<f64>().coords - centre;
            for i in 0..3 {
                let mapped = r[i][0] * p.x + r[i][1] * p.y + r[i][2] * p.z + t[i] + centre[i];
                worst = worst.max((mapped - f64::from(posed[v][i])).abs());
            }
        }
        // f32 skinning of positions about 1 m out: within a few hundredths of a millimetre.
        assert!(worst < 0.02, "{worst} mm");
    }

    #[test]
    fn vertex_transforms_move_the_rest_vertices_where_skinning_does() {
        let body = crate::models::by_name("M2").unwrap();
        let rig = body.rig.as_ref().unwrap();
        let map = PoseMap::new(&rig.skeleton).unwrap();
        let mut pose = Pose::rest(Vector3::new(10.0, 20.0, 3000.0), UnitQuaternion::identity());
        for (i, a) in pose.angles.iter_mut().enumerate() {
            *a = 0.3 * ((i as f32) * 1.7).sin();
        }
        let mut globals = Vec::new();
        map.globals_into(&rig.skeleton, &pose, &mut globals);
        let mut skinner = Skinner::new();
        for blend in [Blend::Linear, Blend::DualQuaternion] {
            let (mut posed, mut maps) = (Vec::new(), Vec::new());
            skinner.skin(rig, &body.mesh.positions, &globals, blend, &mut posed);
            skinner.vertex_transforms(rig, &globals, blend, &mut maps);
            let worst = body
                .mesh
                .positions
                .iter()
                .zip(posed.iter().zip(&maps))
                .map(|(p, (q, m))| (m.transform_point(p) - q).norm())
                .fold(0.0f32, f32::max);
            // Both in f32 at 3 m from the origin: well under a micrometre apart.
            assert!(worst < 1e-3, "{blend:?}: {worst} mm");
        }
    }
}
