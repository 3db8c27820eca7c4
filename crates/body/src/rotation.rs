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

#[cfg(test)]
mod tests {
    use super::*;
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
}
