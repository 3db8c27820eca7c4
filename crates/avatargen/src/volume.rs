//! Volume rendering along rays (paper eq. 7): stratified samples between near and far,
//! and the integration I(R) = Σ_i T_i (1 − exp(−σ_i δ_i)) f_i with
//! T_i = exp(−Σ_{j<i} σ_j δ_j).

use tch::{Kind, Tensor};

/// Sample distances (R, N) between `near` and `far` (R,), N strata of equal length; the
/// midpoints, or a uniform random point per stratum with `jitter`. Also each sample's
/// δ_i = t_{i+1} − t_i (the last one takes its stratum length).
pub fn stratified_depths(
    near: &Tensor,
    far: &Tensor,
    samples: i64,
    jitter: bool,
) -> (Tensor, Tensor) {
    let rays = near.size()[0];
    let options = (Kind::Float, near.device());
    let offset = if jitter {
        Tensor::rand([rays, samples], options)
    } else {
        Tensor::full([rays, samples], 0.5, options)
    };
    let strata = Tensor::arange(samples, options).unsqueeze(0) + offset;
    let step = ((far - near) / samples as f64).unsqueeze(1);
    let t = near.unsqueeze(1) + &strata * &step;
    let gaps = t.narrow(1, 1, samples - 1) - t.narrow(1, 0, samples - 1);
    let deltas = Tensor::cat(&[gaps, step], 1);
    (t, deltas)
}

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

/// σ = sigmoid(−d/α)/α, the SDF-to-density map of the paper (VolSDF/StyleSDF family).
pub fn sdf_density(sdf: &Tensor, alpha: &Tensor) -> Tensor {
    (-(sdf / alpha)).sigmoid() / alpha
}

#[cfg(test)]
mod tests {
    use super::*;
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

    #[test]
    fn jittered_samples_stay_in_their_strata() {
        tch::manual_seed(3);
        let near = Tensor::from_slice(&[1.0f32, 2.0]);
        let far = Tensor::from_slice(&[2.0f32, 4.0]);
        let (t, d) = stratified_depths(&near, &far, 10, true);
        for r in 0..2 {
            let (n, f) = ([1.0, 2.0][r], [2.0, 4.0][r]);
            for i in 0..10 {
                let v = t.double_value(&[r as i64, i]);
                let lo = n + (f - n) * i as f64 / 10.0;
                assert!(v >= lo - 1e-6 && v <= lo + (f - n) / 10.0 + 1e-6);
            }
            assert!(d.min().double_value(&[]) > 0.0);
        }
    }
}
