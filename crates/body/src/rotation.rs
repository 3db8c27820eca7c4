//! Axis-angle rotations on tensors, differentiable everywhere including the zero angle.

use tch::Tensor;

/// Skew-symmetric cross-product matrices [a]x of (..., 3) vectors, shape (..., 3, 3).
pub fn skew(a: &Tensor) -> Tensor {
    let x = a.select(-1, 0);
    let y = a.select(-1, 1);
    let z = a.select(-1, 2);
    let zero = x.zeros_like();
    let rows = [
        Tensor::stack(&[&zero, &(-&z), &y], -1),
        Tensor::stack(&[&z, &zero, &(-&x)], -1),
        Tensor::stack(&[&(-&y), &x, &zero], -1),
    ];
    Tensor::stack(&rows, -2)
}

/// Rodrigues' formula R = I + (sin t / t) K + ((1 - cos t) / t^2) K^2 with K = [a]x and
/// t = |a|, for (..., 3) axis-angles → (..., 3, 3).
///
/// Near t = 0 the two coefficients switch to their Taylor series: the closed forms are
/// 0/0 there and would give NaN gradients even where `where` discards their value.
pub fn axis_angle_to_matrix(axis_angle: &Tensor) -> Tensor {
    let theta2 = axis_angle.square().sum_dim_intlist(-1, true, None);
    let small = theta2.lt(1e-6);
    let safe_theta2 = theta2.where_self(&small.logical_not(), &theta2.ones_like());
    let safe_theta = safe_theta2.sqrt();
    let sin_over_theta = safe_theta.sin() / &safe_theta;
    let one_minus_cos_over_theta2 = (-safe_theta.cos() + 1.0) / &safe_theta2;
    let c1 = (-(&theta2 / 6.0) + 1.0).where_self(&small, &sin_over_theta);
    let c2 = (-(&theta2 / 24.0) + 0.5).where_self(&small, &one_minus_cos_over_theta2);
    let k = skew(axis_angle);
    let k2 = k.matmul(&k);
    let eye = Tensor::eye(3, (axis_angle.kind(), axis_angle.device()));
    eye + c1.unsqueeze(-1) * k + c2.unsqueeze(-1) * k2
}

/// Rotation matrix of an axis-angle in f64, the plain reference the tensor code is
/// tested against and the form small CPU-side code (cameras, samplers) uses.
pub fn axis_angle_to_matrix_f64(a: [f64; 3]) -> [[f64; 3]; 3] {
    let t = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if t < 1e-12 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let (x, y, z) = (a[0] / t, a[1] / t, a[2] / t);
    let (s, c) = t.sin_cos();
    let v = 1.0 - c;
    [
        [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
        [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
        [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
    ]
}

/// The axis-angle of a rotation matrix, angle in [0, π], through its quaternion
/// (Shepperd's choice of the largest diagonal term keeps it accurate near π, where the
/// matrix's antisymmetric part vanishes).
pub fn matrix_to_axis_angle_f64(m: [[f64; 3]; 3]) -> [f64; 3] {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let q = if trace >= m[0][0].max(m[1][1]).max(m[2][2]) {
        let w = 0.5 * (1.0 + trace).max(0.0).sqrt();
        let k = 0.25 / w;
        [
            w,
            (m[2][1] - m[1][2]) * k,
            (m[0][2] - m[2][0]) * k,
            (m[1][0] - m[0][1]) * k,
        ]
    } else if m[0][0] >= m[1][1] && m[0][0] >= m[2][2] {
        let x = 0.5 * (1.0 + m[0][0] - m[1][1] - m[2][2]).max(0.0).sqrt();
        let k = 0.25 / x;
        [
            (m[2][1] - m[1][2]) * k,
            x,
            (m[0][1] + m[1][0]) * k,
            (m[0][2] + m[2][0]) * k,
        ]
    } else if m[1][1] >= m[2][2] {
        let y = 0.5 * (1.0 - m[0][0] + m[1][1] - m[2][2]).max(0.0).sqrt();
        let k = 0.25 / y;
        [
            (m[0][2] - m[2][0]) * k,
            (m[0][1] + m[1][0]) * k,
            y,
            (m[1][2] + m[2][1]) * k,
        ]
    } else {
        let z = 0.5 * (1.0 - m[0][0] - m[1][1] + m[2][2]).max(0.0).sqrt();
        let k = 0.25 / z;
        [
            (m[1][0] - m[0][1]) * k,
            (m[0][2] + m[2][0]) * k,
            (m[1][2] + m[2][1]) * k,
            z,
        ]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    quaternion_to_axis_angle([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

/// A unit quaternion (w, x, y, z) in f64: how motions compose and interpolate joint
/// rotations (axis-angles do neither directly).
pub type Quaternion = [f64; 4];

/// The unit quaternion of an axis-angle; the angle's sign convention is Rodrigues'.
pub fn axis_angle_to_quaternion(a: [f64; 3]) -> Quaternion {
    let t = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if t < 1e-12 {
        // sin(t/2)/t → 1/2 keeps the first-order term exact.
        return [1.0, 0.5 * a[0], 0.5 * a[1], 0.5 * a[2]];
    }
    let (s, c) = (0.5 * t).sin_cos();
    [c, s * a[0] / t, s * a[1] / t, s * a[2] / t]
}

/// The axis-angle of a unit quaternion, with the angle in [0, π] (q and −q are the
/// same rotation; the shorter way round is chosen).
pub fn quaternion_to_axis_angle(q: Quaternion) -> [f64; 3] {
    let q = if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    };
    let s = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if s < 1e-12 {
        return [2.0 * q[1], 2.0 * q[2], 2.0 * q[3]];
    }
    let angle = 2.0 * s.atan2(q[0]);
    [angle * q[1] / s, angle * q[2] / s, angle * q[3] / s]
}

/// The Hamilton product a ⊗ b: the rotation b first, then a.
pub fn quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The axis-angle of rotation `b` followed by rotation `a` (R_a R_b).
pub fn compose_axis_angles(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    quaternion_to_axis_angle(quaternion_multiply(
        axis_angle_to_quaternion(a),
        axis_angle_to_quaternion(b),
    ))
}

/// Spherical linear interpolation from `a` (t = 0) to `b` (t = 1) along the shorter arc,
/// at constant angular speed.
pub fn slerp(a: Quaternion, b: Quaternion, t: f64) -> Quaternion {
    let mut dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    let b = if dot < 0.0 {
        dot = -dot;
        [-b[0], -b[1], -b[2], -b[3]]
    } else {
        b
    };
    let (wa, wb) = if dot > 1.0 - 1e-9 {
        // Nearly the same rotation: the sine ratio is 0/0; linear is exact to first order.
        (1.0 - t, t)
    } else {
        let omega = dot.min(1.0).acos();
        let s = omega.sin();
        (((1.0 - t) * omega).sin() / s, (t * omega).sin() / s)
    };
    let q: Vec<f64> = (0..4).map(|i| wa * a[i] + wb * b[i]).collect();
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;
    use tch::{Device, Kind};

    #[test]
    fn matches_reference_and_is_a_rotation() {
        let cases = [
            [0.3, -0.2, 0.9],
            [0.0, 0.0, 0.0],
            [1e-5, 2e-5, -1e-5],
            [3.0, 0.1, 0.0],
        ];
        for a in cases {
            let t = Tensor::from_slice(&a).to_kind(Kind::Double);
            let r = axis_angle_to_matrix(&t);
            let reference = axis_angle_to_matrix_f64(a);
            for (i, row) in reference.iter().enumerate() {
                for (j, value) in row.iter().enumerate() {
                    let got = r.double_value(&[i as i64, j as i64]);
                    assert!(
                        (got - value).abs() < 1e-9,
                        "{a:?} [{i}][{j}] {got} vs {value}"
                    );
                }
            }
            let should_be_eye = r.matmul(&r.transpose(0, 1));
            let eye = Tensor::eye(3, (Kind::Double, Device::Cpu));
            let err = (should_be_eye - eye).abs().max().double_value(&[]);
            assert!(err < 1e-12);
        }
    }

    #[test]
    fn gradient_is_finite_at_zero() {
        let a = Tensor::zeros([3], (Kind::Double, Device::Cpu)).set_requires_grad(true);
        let r = axis_angle_to_matrix(&a);
        // d R[2][1] / d a_x = 1 at zero (R ≈ I + [a]x).
        let g = Tensor::run_backward(&[r.get(2).get(1)], &[&a], false, false);
        let gx = g[0].double_value(&[0]);
        assert!((gx - 1.0).abs() < 1e-9, "{gx}");
        assert!(g[0].isfinite().all().int64_value(&[]) == 1);
    }

    fn quaternion_to_matrix(q: Quaternion) -> [[f64; 3]; 3] {
        axis_angle_to_matrix_f64(quaternion_to_axis_angle(q))
    }

    fn matmul3(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
        let mut c = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        c
    }

    fn assert_close3(a: [[f64; 3]; 3], b: [[f64; 3]; 3], tol: f64) {
        for i in 0..3 {
            for j in 0..3 {
                assert!((a[i][j] - b[i][j]).abs() < tol, "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn quaternions_round_trip_and_compose_as_matrices() {
        let cases = [
            [0.3, -0.2, 0.9],
            [0.0, 0.0, 0.0],
            [1e-7, 0.0, -2e-7],
            [3.0, 0.1, 0.0],
        ];
        for a in cases {
            let back = quaternion_to_axis_angle(axis_angle_to_quaternion(a));
            for k in 0..3 {
                assert!((back[k] - a[k]).abs() < 1e-12, "{a:?} -> {back:?}");
            }
            for b in cases {
                // R(compose(a, b)) = R(a) R(b), against Rodrigues' matrices.
                let composed = axis_angle_to_matrix_f64(compose_axis_angles(a, b));
                let product = matmul3(axis_angle_to_matrix_f64(a), axis_angle_to_matrix_f64(b));
                assert_close3(composed, product, 1e-12);
            }
        }
        // An angle past π comes back the shorter way: 1.5π about z is −0.5π about z.
        let back = quaternion_to_axis_angle(axis_angle_to_quaternion([0.0, 0.0, 1.5 * PI]));
        assert!((back[2] + 0.5 * PI).abs() < 1e-12, "{back:?}");
    }

    #[test]
    fn slerp_moves_at_constant_speed_along_the_shorter_arc() {
        // About one axis, slerp is the linear blend of the angles.
        let a = axis_angle_to_quaternion([0.0, 0.2, 0.0]);
        let b = axis_angle_to_quaternion([0.0, 1.4, 0.0]);
        for t in [0.0, 0.25, 0.5, 1.0] {
            let got = quaternion_to_axis_angle(slerp(a, b, t));
            assert!((got[1] - (0.2 + t * 1.2)).abs() < 1e-12, "t {t}: {got:?}");
        }
        // From 170° to −170° about x, the midpoint is 180°, not 0°.
        let a = axis_angle_to_quaternion([170f64.to_radians(), 0.0, 0.0]);
        let b = axis_angle_to_quaternion([-170f64.to_radians(), 0.0, 0.0]);
        let mid = quaternion_to_matrix(slerp(a, b, 0.5));
        assert_close3(mid, axis_angle_to_matrix_f64([PI, 0.0, 0.0]), 1e-9);
        // Identical ends stay put (the 0/0 branch).
        let same = slerp(a, a, 0.3);
        assert_close3(quaternion_to_matrix(same), quaternion_to_matrix(a), 1e-12);
    }

    #[test]
    fn matrix_to_axis_angle_inverts_rodrigues_everywhere_including_near_pi() {
        let axes: [[f64; 3]; 4] = [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.3, -0.5, 0.81],
            [-0.6, 0.1, -0.2],
        ];
        for axis in axes {
            let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
            for angle in [0.0, 1e-7, 0.4, 1.9, PI - 1e-6, PI] {
                let a = [
                    axis[0] / n * angle,
                    axis[1] / n * angle,
                    axis[2] / n * angle,
                ];
                let back = matrix_to_axis_angle_f64(axis_angle_to_matrix_f64(a));
                // Compare rotations, not vectors: at π the axis's sign is free.
                assert_close3(
                    axis_angle_to_matrix_f64(back),
                    axis_angle_to_matrix_f64(a),
                    1e-9,
                );
                let got = (back[0] * back[0] + back[1] * back[1] + back[2] * back[2]).sqrt();
                assert!((got - angle).abs() < 1e-6, "angle {angle}: {got}");
            }
        }
    }
}
