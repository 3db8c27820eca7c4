//! Volume integration along rays (paper eq. 7): I(R) = Σ_i T_i (1 − exp(−σ_i δ_i)) f_i
//! with T_i = exp(−Σ_{j<i} σ_j δ_j).

use tch::{Kind, Tensor};

/// Compositing weights (R, N) and accumulated opacity (R,) of densities σ (R, N) over
/// intervals δ (R, N).
pub fn compositing_weights(sigma: &Tensor, deltas: &Tensor) -> (Tensor, Tensor) {
    let optical = sigma * deltas;
    let alpha: Tensor = 1.0 - (-&optical).exp();
    // Exclusive cumulative sum: the transmittance in front of each sample.
    let before = optical.cumsum(1, Kind::Float) - &optical;
    let weights = (-before).exp() * alpha;
    let opacity = weights.sum_dim_intlist(1, false, Kind::Float);
    (weights, opacity)
}

/// Σ_i w_i v_i for per-sample values (R, N, C) → (R, C).
pub fn composite(weights: &Tensor, values: &Tensor) -> Tensor {
    (weights.unsqueeze(-1) * values).sum_dim_intlist(1, false, Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rendering::sampling::stratified_depths;
    use tch::Device;

    #[test]
    fn constant_slab_gives_beer_lambert_opacity() {
        // σ = 2 over [1, 2] along a ray sampled on [0, 3]: opacity 1 − e^{−2}.
        let n = 3000;
        let near = Tensor::from_slice(&[0.0f32]);
        let far = Tensor::from_slice(&[3.0f32]);
        let (t, deltas) = stratified_depths(&near, &far, n, false);
        let inside = t.ge(1.0).logical_and(&t.lt(2.0)).to_kind(Kind::Float);
        let sigma = inside * 2.0;
        let (weights, opacity) = compositing_weights(&sigma, &deltas);
        let expected = 1.0 - (-2.0f64).exp();
        assert!((opacity.double_value(&[0]) - expected).abs() < 2e-3);
        // Expected depth of that slab, by hand: ∫ t σ e^{−σ(t−1)} dt / opacity on [1, 2].
        let depth = composite(&weights, &t.unsqueeze(-1)).double_value(&[0, 0])
            / opacity.double_value(&[0]);
        let s = 2.0f64;
        let numerator = (1.0 / s + 1.0) - (2.0 + 1.0 / s) * (-s).exp();
        assert!((depth - numerator / expected).abs() < 2e-3, "{depth}");
    }

    #[test]
    fn weights_of_an_opaque_first_sample() {
        let sigma = Tensor::from_slice(&[1e4f32, 5.0, 5.0]).view([1, 3]);
        let deltas = Tensor::full([1, 3], 0.1, (Kind::Float, Device::Cpu));
        let (w, opacity) = compositing_weights(&sigma, &deltas);
        assert!((w.double_value(&[0, 0]) - 1.0).abs() < 1e-6);
        assert!(w.double_value(&[0, 1]).abs() < 1e-6);
        assert!((opacity.double_value(&[0]) - 1.0).abs() < 1e-6);
    }
}
