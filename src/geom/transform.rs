//! Rigid-transform helpers shared by the file formats and the stages.

use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3};

/// Rotation matrix of a Rodrigues (axis times angle, radians) vector.
pub fn rotation_from_rodrigues(r: Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(r).into_inner()
}

/// Rodrigues vector of a rotation matrix (assumed orthonormal).
pub fn rodrigues_from_rotation(m: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix_unchecked(*m).scaled_axis()
}

/// Whether the upper 3x3 block is a rotation (orthonormal, det +1) and the last row is 0 0 0 1.
pub fn is_rigid(m: &Matrix4<f64>, tol: f64) -> bool {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max() < tol;
    let last =
        (m[(3, 0)].abs() + m[(3, 1)].abs() + m[(3, 2)].abs() + (m[(3, 3)] - 1.0).abs()) < tol;
    ortho && last && (r.determinant() - 1.0).abs() < tol
}

/// 4x4 matrix from a rotation and a translation.
pub fn from_rotation_translation(r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rodrigues_round_trips_a_rotation() {
        let r = Vector3::new(0.3, -1.1, 0.4);
        let back = rodrigues_from_rotation(&rotation_from_rodrigues(r));
        assert!((r - back).norm() < 1e-12);
    }
}
