//! Tri-plane features F(x̄): three axis-aligned feature planes sampled bilinearly at the
//! projections of a canonical point and averaged (EG3D's representation).
//!
//! The bilinear sampling is written with gathers rather than `grid_sample`: libtorch's
//! grid-sampler backward is not itself differentiable with respect to the grid, and the
//! eikonal loss needs ∇ₓd to be differentiated again.

use tch::{Kind, Tensor};

/// Which two coordinates of a box point (x, y, z) each plane holds, as (u, v).
pub const PLANE_AXES: [(usize, usize); 3] = [(0, 1), (0, 2), (2, 1)];

/// Samples `planes` (B, 3, C, R, R) at `points` (B, N, 3) given in tri-plane box
/// coordinates [−1, 1]³, returning the mean over the planes, (B, N, C). Outside the box the
/// planes read as zero. Pixel centres sit at −1 + (2i + 1)/R (`align_corners = false`).
pub fn sample_triplane(planes: &Tensor, points: &Tensor) -> Tensor {
    let size = planes.size();
    let (batch, channels, resolution) = (size[0], size[2], size[3]);
    let mut total: Option<Tensor> = None;
    for (plane, (u_axis, v_axis)) in PLANE_AXES.iter().enumerate() {
        let features =
            planes
                .select(1, plane as i64)
                .reshape([batch, channels, resolution * resolution]);
        let u = points.select(-1, *u_axis as i64);
        let v = points.select(-1, *v_axis as i64);
        let sampled = bilinear(&features, resolution, &u, &v);
        total = Some(match total {
            None => sampled,
            Some(t) => t + sampled,
        });
    }
    let total = total.expect("three planes");
    (total / 3.0).transpose(1, 2)
}

/// Bilinear sampling of flattened (B, C, R*R) features at (B, N) coordinates u (columns)
/// and v (rows) in [−1, 1], zero outside, → (B, C, N).
fn bilinear(features: &Tensor, resolution: i64, u: &Tensor, v: &Tensor) -> Tensor {
    let r = resolution as f64;
    let x = (u + 1.0) * (r / 2.0) - 0.5;
    let y = (v + 1.0) * (r / 2.0) - 0.5;
    let x0 = x.detach().floor();
    let y0 = y.detach().floor();
    // Fractions keep their gradient through x and y; the corners are constants.
    let fx = &x - &x0;
    let fy = &y - &y0;
    let channels = features.size()[1];
    let mut out: Option<Tensor> = None;
    for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
        let cx = &x0 + dx;
        let cy = &y0 + dy;
        let inside = cx
            .ge(0.0)
            .logical_and(&cx.le(r - 1.0))
            .logical_and(&cy.ge(0.0))
            .logical_and(&cy.le(r - 1.0));
        let index = (cy.clamp(0.0, r - 1.0) * r + cx.clamp(0.0, r - 1.0)).to_kind(Kind::Int64);
        let wx = if dx == 0.0 {
            1.0 - &fx
        } else {
            fx.shallow_clone()
        };
        let wy = if dy == 0.0 {
            1.0 - &fy
        } else {
            fy.shallow_clone()
        };
        let weight = wx * wy * inside.to_kind(features.kind());
        let gathered = features.gather(
            2,
            &index.unsqueeze(1).expand([-1, channels, -1], false),
            false,
        );
        let term = gathered * weight.unsqueeze(1);
        out = Some(match out {
            None => term,
            Some(o) => o + term,
        });
    }
    out.expect("four corners")
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn matches_grid_sample_on_each_plane() {
        tch::manual_seed(0);
        let planes = Tensor::randn([2, 3, 4, 8, 8], (Kind::Double, Device::Cpu));
        // Points inside and a little outside the box.
        let points = Tensor::rand([2, 50, 3], (Kind::Double, Device::Cpu)) * 2.4 - 1.2;
        let ours = sample_triplane(&planes, &points);
        let mut reference = Tensor::zeros([2, 4, 50], (Kind::Double, Device::Cpu));
        for (p, (a, b)) in PLANE_AXES.iter().enumerate() {
            let grid = Tensor::stack(
                &[points.select(-1, *a as i64), points.select(-1, *b as i64)],
                -1,
            )
            .unsqueeze(1);
            // grid_sample: mode 0 bilinear, padding 0 zeros, align_corners false.
            let s = planes.select(1, p as i64).grid_sampler(&grid, 0, 0, false);
            reference += s.squeeze_dim(2);
        }
        let reference = (reference / 3.0).transpose(1, 2);
        let err = (ours - reference).abs().max().double_value(&[]);
        assert!(err < 1e-12, "{err}");
    }

    #[test]
    fn second_derivatives_flow_through_the_sample_position() {
        tch::manual_seed(1);
        let planes =
            Tensor::randn([1, 3, 2, 6, 6], (Kind::Double, Device::Cpu)).set_requires_grad(true);
        let points = (Tensor::rand([1, 10, 3], (Kind::Double, Device::Cpu)) * 1.6 - 0.8)
            .set_requires_grad(true);
        let f = sample_triplane(&planes, &points).sum(Kind::Double);
        let g = Tensor::run_backward(&[f], &[&points], true, true).remove(0);
        // The gradient wrt position depends on the planes: a loss on it reaches them.
        let second =
            Tensor::run_backward(&[g.square().sum(Kind::Double)], &[&planes], false, false)
                .remove(0);
        assert!(second.abs().sum(Kind::Double).double_value(&[]) > 0.0);
    }
}
