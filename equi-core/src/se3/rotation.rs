//! Rotation parametrisations at the data boundary: quaternions (xyzw / wxyz), rotation
//! matrices, axis-angle and rotation 6D (the first two ROWS of the matrix, decoded by
//! Gram-Schmidt and stacked as rows: the pytorch3d / UMI convention).

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

use crate::error::{EquiError, Result};

/// Errors unless every value is finite; `what` names the input.
pub(crate) fn check_finite(what: &str, values: &[f64]) -> Result<()> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(&value) => Err(EquiError::NonFinite { what: what.into(), value }),
        None => Ok(()),
    }
}

/// A unit quaternion from `(w, x, y, z)`, normalised; errors on zero norm or non-finite input.
pub fn quaternion_wxyz(q: [f64; 4]) -> Result<UnitQuaternion<f64>> {
    check_finite("quaternion", &q)?;
    let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
    let n = raw.norm();
    if n < 1e-12 {
        return Err(EquiError::Degenerate {
            what: "quaternion".into(),
            reason: format!("{q:?} has norm {n:.1e}; a rotation needs a non-zero quaternion"),
        });
    }
    Ok(UnitQuaternion::new_unchecked(raw / n))
}

/// A unit quaternion from robomimic's `(x, y, z, w)` order.
pub fn quaternion_xyzw(q: [f64; 4]) -> Result<UnitQuaternion<f64>> {
    quaternion_wxyz([q[3], q[0], q[1], q[2]])
}

/// A rotation from a matrix that must be orthonormal with determinant +1 (to 1e-6).
pub fn rotation_from_matrix(m: &Matrix3<f64>) -> Result<UnitQuaternion<f64>> {
    check_finite("rotation matrix", m.as_slice())?;
    let err = (m.transpose() * m - Matrix3::identity()).amax();
    let det = m.determinant();
    if err > 1e-6 || det <= 0.0 {
        return Err(EquiError::Degenerate {
            what: "rotation matrix".into(),
            reason: format!("|R^T R - I| = {err:.1e}, det = {det:.3}: not a rotation"),
        });
    }
    Ok(UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m)))
}

/// A rotation from an axis-angle vector (axis times angle in radians).
pub fn rotation_from_axis_angle(aa: [f64; 3]) -> Result<UnitQuaternion<f64>> {
    check_finite("axis-angle", &aa)?;
    Ok(UnitQuaternion::from_scaled_axis(Vector3::from(aa)))
}

/// The axis-angle vector with the angle in `[0, pi]`, accurate near 0 and near pi.
pub fn axis_angle(q: &UnitQuaternion<f64>) -> [f64; 3] {
    let q = q.quaternion();
    // q and -q are the same rotation: take w >= 0 so the angle is in [0, pi].
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let s = v.norm();
    if s < 1e-300 {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(w);
    (v * (angle / s)).into()
}

/// Rotation 6D: the first two rows of the rotation matrix, `[r11 r12 r13 r21 r22 r23]`.
pub fn rot6d(q: &UnitQuaternion<f64>) -> [f64; 6] {
    let m = q.to_rotation_matrix().into_inner();
    [m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 0)], m[(1, 1)], m[(1, 2)]]
}

/// The rotation matrix of a rotation 6D vector: Gram-Schmidt on the two rows, the third row
/// their cross product. Accepts non-orthogonal, non-unit rows; errors when the first row is
/// zero or the rows are parallel.
pub fn matrix_from_rot6d(r: &[f64]) -> Result<Matrix3<f64>> {
    if r.len() != 6 {
        return Err(EquiError::LengthMismatch {
            what: "rot6d".into(),
            expected: 6,
            actual: r.len(),
        });
    }
    check_finite("rot6d", r)?;
    let (a, b) = (Vector3::new(r[0], r[1], r[2]), Vector3::new(r[3], r[4], r[5]));
    let na = a.norm();
    if na < 1e-12 {
        return Err(EquiError::Degenerate {
            what: "rot6d".into(),
            reason: format!("first row {:?} has zero norm", [r[0], r[1], r[2]]),
        });
    }
    let a1 = a / na;
    let b2 = b - a1 * a1.dot(&b);
    let nb = b2.norm();
    if nb <= 1e-9 * b.norm().max(1e-3) {
        return Err(EquiError::Degenerate {
            what: "rot6d".into(),
            reason: format!(
                "rows {:?} and {:?} are parallel",
                [r[0], r[1], r[2]],
                [r[3], r[4], r[5]]
            ),
        });
    }
    let a2 = b2 / nb;
    let a3 = a1.cross(&a2);
    Ok(Matrix3::from_rows(&[a1.transpose(), a2.transpose(), a3.transpose()]))
}

/// A rotation from rotation 6D (see [`matrix_from_rot6d`]).
pub fn rotation_from_rot6d(r: &[f64]) -> Result<UnitQuaternion<f64>> {
    let m = matrix_from_rot6d(r)?;
    Ok(UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degenerate_inputs_are_errors() {
        assert!(quaternion_xyzw([0.0; 4]).unwrap_err().to_string().contains("norm"));
        let e = quaternion_wxyz([f64::NAN, 0.0, 0.0, 1.0]).unwrap_err();
        assert!(matches!(e, EquiError::NonFinite { .. }), "{e}");
        let e = matrix_from_rot6d(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).unwrap_err();
        assert!(e.to_string().contains("parallel"), "{e}");
        let e = matrix_from_rot6d(&[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]).unwrap_err();
        assert!(e.to_string().contains("zero norm"), "{e}");
        assert!(matrix_from_rot6d(&[1.0; 5]).is_err());
        let e = rotation_from_matrix(&(Matrix3::identity() * 2.0)).unwrap_err();
        assert!(e.to_string().contains("not a rotation"), "{e}");
        let mirror = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        assert!(rotation_from_matrix(&mirror).is_err());
    }

    #[test]
    fn gram_schmidt_orthonormalises_and_keeps_the_first_row_direction() {
        let m = matrix_from_rot6d(&[2.0, 0.0, 0.0, 1.0, 3.0, 0.0]).unwrap();
        assert!((m - Matrix3::identity()).amax() < 1e-15);
        let m = matrix_from_rot6d(&[0.3, -1.2, 0.5, 0.9, 0.1, -0.4]).unwrap();
        assert!((m * m.transpose() - Matrix3::identity()).amax() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn axis_angle_near_pi_and_zero() {
        for angle in
            [0.0, 1e-9, 1e-5, 1.0, std::f64::consts::PI - 1e-6, std::f64::consts::PI - 1e-9]
        {
            let aa = [angle * 0.6, angle * -0.8, 0.0];
            let back = axis_angle(&rotation_from_axis_angle(aa).unwrap());
            for k in 0..3 {
                assert!((back[k] - aa[k]).abs() < 1e-9, "{angle}: {back:?} vs {aa:?}");
            }
        }
    }
}
