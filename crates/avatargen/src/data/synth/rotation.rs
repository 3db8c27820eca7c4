//! Small f64 rotation algebra for building poses from elementary rotations, and the
//! matrix → axis-angle map that turns them into SMPL parameters.

pub type Mat3 = [[f64; 3]; 3];

pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub fn rx(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

pub fn ry(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

pub fn rz(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// `a · b` (applies `b` first to a vector).
pub fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// Product of a sequence, left to right: `chain(&[a, b, c]) = a · b · c`.
pub fn chain(ms: &[Mat3]) -> Mat3 {
    ms.iter().fold(IDENTITY, |acc, m| mul(&acc, m))
}

/// The mirror image `M R M` with `M = diag(−1, 1, 1)` (left ↔ right).
pub fn mirror(m: &Mat3) -> Mat3 {
    let s = [-1.0, 1.0, 1.0];
    std::array::from_fn(|i| std::array::from_fn(|j| s[i] * s[j] * m[i][j]))
}

/// Axis-angle (rotation vector) of a rotation matrix, angle in [0, π].
pub fn to_axis_angle(m: &Mat3) -> [f32; 3] {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let cos = ((trace - 1.0) * 0.5).clamp(-1.0, 1.0);
    let angle = cos.acos();
    let w = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]];
    if angle < 1e-9 {
        return [0.0; 3];
    }
    let s = angle.sin();
    if s > 1e-4 {
        let f = angle / (2.0 * s);
        return w.map(|v| (v * f) as f32);
    }
    // Near π: the axis from the diagonal (R = 2 a aᵀ − I), the sign from `w`.
    let mut axis: [f64; 3] = std::array::from_fn(|i| ((m[i][i] + 1.0) * 0.5).max(0.0).sqrt());
    let big = (0..3)
        .max_by(|&a, &b| axis[a].total_cmp(&axis[b]))
        .unwrap_or(0);
    for i in 0..3 {
        if i != big {
            let off = m[big][i] + m[i][big];
            axis[i] = axis[i].copysign(off);
        }
    }
    if w[big] < 0.0 {
        axis = axis.map(|v| -v);
    }
    axis.map(|v| (v * angle) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use avatargen_body::rotation::axis_angle_to_matrix_f64;

    #[test]
    fn axis_angle_round_trips() {
        for m in [
            chain(&[rx(0.3), rz(-1.2), rx(1.4)]),
            ry(-2.0),
            rz(3.1),
            chain(&[rx(3.0), ry(0.2)]),
            IDENTITY,
        ] {
            let a = to_axis_angle(&m);
            let back = axis_angle_to_matrix_f64(a.map(|v| v as f64));
            for i in 0..3 {
                for j in 0..3 {
                    assert!((back[i][j] - m[i][j]).abs() < 1e-4, "{m:?} {back:?}");
                }
            }
        }
        // M Rz(a) M = Rz(-a).
        let m = mirror(&rz(0.4));
        assert!((to_axis_angle(&m)[2] + 0.4).abs() < 1e-6);
    }
}
