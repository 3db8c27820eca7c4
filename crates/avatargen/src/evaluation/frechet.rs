//! The Fréchet distance between two Gaussians fitted to feature sets (FID when the
//! features are Inception-v3's, FD-VGG16 when they are VGG16's):
//!
//! FD = |μ₁ − μ₂|² + Tr(Σ₁ + Σ₂ − 2 (Σ₁ Σ₂)^½).
//!
//! Everything is float64. The trace of the square root uses the identity
//! Tr((Σ₁ Σ₂)^½) = Tr((Σ₁^½ Σ₂ Σ₁^½)^½): the inner matrix is symmetric positive
//! semi-definite, so its eigenvalues are real and non-negative and the trace is the sum of
//! their square roots, exact up to rounding even when the covariances are singular (fewer
//! samples than feature dimensions), where `scipy.linalg.sqrtm` of the non-symmetric
//! product needs an ε fudge.

use anyhow::{ensure, Result};
use tch::{Device, Kind, Tensor};

/// Mean and covariance of a feature set, float64 on the CPU.
#[derive(Debug)]
pub struct GaussianStatistics {
    /// (D,)
    pub mean: Tensor,
    /// (D, D), unbiased (divides by n − 1).
    pub covariance: Tensor,
    /// Number of feature vectors they were fitted to.
    pub count: i64,
}

impl GaussianStatistics {
    /// Fits (N, D) features, N ≥ 2.
    pub fn fit(features: &Tensor) -> Result<Self> {
        let (n, d) = features.size2()?;
        ensure!(
            n >= 2,
            "statistics need at least two feature vectors, got {n}"
        );
        ensure!(d >= 1, "feature vectors are empty");
        let x = features.to_device(Device::Cpu).to_kind(Kind::Double);
        ensure!(
            bool::try_from(x.isfinite().all())?,
            "features hold NaN or infinite values"
        );
        let mean = x.mean_dim(0, false, Kind::Double);
        let centred = &x - mean.unsqueeze(0);
        let covariance = centred.transpose(0, 1).matmul(&centred) / (n - 1) as f64;
        Ok(GaussianStatistics {
            mean,
            covariance,
            count: n,
        })
    }

    pub fn dim(&self) -> i64 {
        self.mean.size()[0]
    }
}

/// Eigenvalues below this fraction of the largest are rounding noise of zero (a
/// singular covariance's null space): their square roots, ~1e-8 each, would otherwise add
/// up to a visible error.
const ZERO_EIGENVALUE: f64 = 1e-12;

/// Eigenvalues with rounding noise about zero set to exactly zero.
fn clean_eigenvalues(values: &Tensor) -> Tensor {
    let largest = values.abs().max().double_value(&[]);
    let small = values.le(ZERO_EIGENVALUE * largest);
    values.clamp_min(0.0).masked_fill(&small, 0.0)
}

/// Square root of a symmetric positive semi-definite matrix (D, D), float64, by its
/// eigendecomposition; eigenvalues that are zero up to rounding are taken as zero.
pub fn psd_sqrt(matrix: &Tensor) -> Tensor {
    let symmetric = (matrix + matrix.transpose(0, 1)) / 2.0;
    let (values, vectors) = symmetric.linalg_eigh("L");
    let roots = clean_eigenvalues(&values).sqrt();
    (&vectors * roots.unsqueeze(0)).matmul(&vectors.transpose(0, 1))
}

/// Tr((Σ₁ Σ₂)^½) for symmetric positive semi-definite Σ₁, Σ₂.
pub fn trace_sqrt_product(sigma1: &Tensor, sigma2: &Tensor) -> f64 {
    let root1 = psd_sqrt(sigma1);
    let inner = root1.matmul(sigma2).matmul(&root1);
    let inner = (&inner + inner.transpose(0, 1)) / 2.0;
    let values = inner.linalg_eigvalsh("L");
    clean_eigenvalues(&values)
        .sqrt()
        .sum(Kind::Double)
        .double_value(&[])
}

/// A Fréchet distance in its two terms, with each set's spread: whether two sets differ
/// in where their features sit or in how widely they vary, and if the latter, which is
/// the narrower (a generator that makes fewer kinds of image than the data has a smaller
/// `spread` than its `reference_spread`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrechetParts {
    /// |μ₁ − μ₂|².
    pub mean: f64,
    /// Tr(Σ₁ + Σ₂ − 2 (Σ₁ Σ₂)^½), ≥ 0.
    pub covariance: f64,
    /// Tr Σ₁: the total variance of the first set (the generated one, in an evaluation).
    pub spread: f64,
    /// Tr Σ₂: the total variance of the second set (the reference).
    pub reference_spread: f64,
}

impl FrechetParts {
    /// Their sum: the Fréchet distance.
    pub fn distance(&self) -> f64 {
        self.mean + self.covariance
    }
}

/// The two terms of the Fréchet distance between the Gaussians `a` and `b`.
pub fn frechet_parts(a: &GaussianStatistics, b: &GaussianStatistics) -> Result<FrechetParts> {
    ensure!(
        a.dim() == b.dim(),
        "feature dimensions differ: {} and {}",
        a.dim(),
        b.dim()
    );
    let mean = (&a.mean - &b.mean)
        .square()
        .sum(Kind::Double)
        .double_value(&[]);
    let spread = a.covariance.trace().double_value(&[]);
    let reference_spread = b.covariance.trace().double_value(&[]);
    let cross = trace_sqrt_product(&a.covariance, &b.covariance);
    Ok(FrechetParts {
        mean,
        covariance: (spread + reference_spread - 2.0 * cross).max(0.0),
        spread,
        reference_spread,
    })
}

/// The Fréchet distance between the Gaussians `a` and `b` (≥ 0; 0 for a set against
/// itself up to rounding).
pub fn frechet_distance(a: &GaussianStatistics, b: &GaussianStatistics) -> Result<f64> {
    Ok(frechet_parts(a, b)?.distance())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> (Kind, Device) {
        (Kind::Double, Device::Cpu)
    }

    fn stats(mean: &[f64], covariance: Tensor) -> GaussianStatistics {
        GaussianStatistics {
            mean: Tensor::from_slice(mean),
            covariance,
            count: 0,
        }
    }

    #[test]
    fn closed_form_for_commuting_covariances() {
        // Diagonal covariances commute: Tr((Σ₁Σ₂)^½) = Σ √(a_i b_i), so
        // FD = |Δμ|² + Σ (√a_i − √b_i)².
        let a = [4.0, 1.0, 0.25, 9.0];
        let b = [1.0, 1.0, 4.0, 0.0];
        let (sa, sb) = (
            stats(&[0.0, 1.0, 2.0, 3.0], Tensor::from_slice(&a).diag(0)),
            stats(&[1.0, 1.0, 0.0, 3.0], Tensor::from_slice(&b).diag(0)),
        );
        let fd = frechet_distance(&sa, &sb).unwrap();
        let expected = (1.0 + 0.0 + 4.0 + 0.0)
            + a.iter()
                .zip(&b)
                .map(|(x, y): (&f64, &f64)| (x.sqrt() - y.sqrt()).powi(2))
                .sum::<f64>();
        assert!((fd - expected).abs() < 1e-10, "{fd} vs {expected}");
        // Its parts by hand: |Δμ|² = 5; Σ (√a_i − √b_i)² = 1 + 0 + 2.25 + 9 = 12.25; the
        // spreads Σa = 14.25 and Σb = 6.
        let parts = frechet_parts(&sa, &sb).unwrap();
        assert!((parts.mean - 5.0).abs() < 1e-12, "{parts:?}");
        assert!((parts.covariance - 12.25).abs() < 1e-9, "{parts:?}");
        assert!((parts.spread - 14.25).abs() < 1e-12, "{parts:?}");
        assert!((parts.reference_spread - 6.0).abs() < 1e-12, "{parts:?}");
    }

    #[test]
    fn closed_form_for_a_rotated_pair() {
        // Σ₂ = R Σ₁ Rᵀ with R a rotation by 90° in 2D and Σ₁ = diag(a, b): then
        // Σ₂ = diag(b, a), Σ₁Σ₂ = diag(ab, ab), Tr sqrt = 2√(ab), and
        // FD = 2(a + b) − 4√(ab) = 2(√a − √b)².
        let (a, b) = (9.0f64, 1.0f64);
        let s1 = Tensor::from_slice(&[a, 0.0, 0.0, b]).view([2, 2]);
        let r = Tensor::from_slice(&[0.0f64, -1.0, 1.0, 0.0]).view([2, 2]);
        let s2 = r.matmul(&s1).matmul(&r.transpose(0, 1));
        let fd = frechet_distance(&stats(&[0.0, 0.0], s1), &stats(&[0.0, 0.0], s2)).unwrap();
        assert!((fd - 2.0 * (a.sqrt() - b.sqrt()).powi(2)).abs() < 1e-10);
    }

    #[test]
    fn matches_a_direct_square_root_on_random_features() {
        // Against Tr of the principal square root of Σ₁Σ₂ computed the other way: Σ₁Σ₂ is
        // similar to a PSD matrix, so its eigenvalues are real and non-negative and the
        // trace of its square root is the sum of their roots (general eigensolver).
        tch::manual_seed(3);
        let x = Tensor::randn([200, 12], opts());
        let y = Tensor::randn([150, 12], opts()).matmul(&Tensor::randn([12, 12], opts())) + 0.5;
        let a = GaussianStatistics::fit(&x).unwrap();
        let b = GaussianStatistics::fit(&y).unwrap();
        let product = a.covariance.matmul(&b.covariance);
        let eigen = product.linalg_eigvals();
        let real = eigen.real();
        assert!(eigen.imag().abs().max().double_value(&[]) < 1e-6);
        let direct: f64 = real
            .clamp_min(0.0)
            .sqrt()
            .sum(Kind::Double)
            .double_value(&[]);
        let ours = trace_sqrt_product(&a.covariance, &b.covariance);
        assert!(
            (ours - direct).abs() < 1e-8 * direct.max(1.0),
            "{ours} vs {direct}"
        );
    }

    #[test]
    fn a_set_against_itself_is_zero_even_when_singular() {
        // 10 samples in 32 dimensions: rank-deficient covariances.
        tch::manual_seed(4);
        let x = Tensor::randn([10, 32], opts());
        let a = GaussianStatistics::fit(&x).unwrap();
        let b = GaussianStatistics::fit(&x).unwrap();
        assert!(frechet_distance(&a, &b).unwrap() < 1e-9);
        // Shifting every feature by 1 adds exactly D to the distance.
        let c = GaussianStatistics::fit(&(&x + 1.0)).unwrap();
        assert!((frechet_distance(&a, &c).unwrap() - 32.0).abs() < 1e-8);
    }

    #[test]
    fn fit_is_the_unbiased_sample_covariance() {
        let x = Tensor::from_slice(&[1.0f64, 2.0, 3.0, 6.0, 5.0, 4.0]).view([3, 2]);
        let s = GaussianStatistics::fit(&x).unwrap();
        // Means (3, 4); deviations (-2,-2), (0, 2), (2, 0): Σ = [[8, 4], [4, 8]] / 2.
        let expected = Tensor::from_slice(&[4.0f64, 2.0, 2.0, 4.0]).view([2, 2]);
        assert!(s.covariance.allclose(&expected, 1e-12, 1e-12, false));
        assert!(s
            .mean
            .allclose(&Tensor::from_slice(&[3.0f64, 4.0]), 1e-12, 1e-12, false));
        assert!(GaussianStatistics::fit(&x.narrow(0, 0, 1)).is_err());
        let nan = Tensor::from_slice(&[f64::NAN, 0.0, 1.0, 1.0]).view([2, 2]);
        assert!(GaussianStatistics::fit(&nan).is_err());
    }
}
