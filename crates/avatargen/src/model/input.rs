//! The generator's input: latent codes, the conditioning and render cameras, and the
//! body vectors, and the one way to build it from seeds and labels.

use anyhow::{ensure, Result};
use avatargen_body::pose::BODY_VECTOR_LEN;
use avatargen_geometry::camera::LABEL_LEN as CAMERA_LABEL_LEN;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

/// One batch of generator inputs.
#[derive(Debug)]
pub struct GeneratorInput {
    /// Latent codes (B, z_dim).
    pub z: Tensor,
    /// Conditioning cameras c (B, 25) for the mapping network.
    pub conditioning_camera: Tensor,
    /// Render cameras c' (B, 25); equal to c unless conditioning is swapped.
    pub render_camera: Tensor,
    /// Body vectors p (B, 86) in the label layout.
    pub body: Tensor,
}

/// A camera label: cam-to-world (16, row-major) then normalised intrinsics (9).
pub type CameraLabel = [f32; CAMERA_LABEL_LEN];

impl GeneratorInput {
    /// The latents of `seeds` ([`latent`]) with, per sample, a conditioning camera, a
    /// render camera and a body vector. Each list holds one entry per seed, or a single
    /// entry that every seed shares.
    pub fn from_seeds(
        seeds: &[u64],
        z_dim: usize,
        conditioning: &[CameraLabel],
        render: &[CameraLabel],
        bodies: &[Vec<f32>],
        device: Device,
    ) -> Result<Self> {
        let n = seeds.len();
        ensure!(n > 0, "generator input: no seeds");
        let per_sample = |name: &str, len: usize| {
            ensure!(
                len == n || len == 1,
                "generator input: {len} {name} for {n} seeds (give one, or one per seed)"
            );
            Ok(())
        };
        per_sample("conditioning cameras", conditioning.len())?;
        per_sample("render cameras", render.len())?;
        per_sample("bodies", bodies.len())?;
        if let Some(bad) = bodies.iter().find(|b| b.len() != BODY_VECTOR_LEN) {
            anyhow::bail!(
                "generator input: a body vector of {} floats (expected {BODY_VECTOR_LEN})",
                bad.len()
            );
        }
        let z: Vec<Tensor> = seeds.iter().map(|&s| latent(s, z_dim)).collect();
        let rows = |flat: Vec<f32>, given: usize, width: usize| {
            let t = Tensor::from_slice(&flat).view([given as i64, width as i64]);
            t.expand([n as i64, width as i64], false)
                .contiguous()
                .to_device(device)
        };
        let cameras =
            |labels: &[CameraLabel]| rows(labels.concat(), labels.len(), CAMERA_LABEL_LEN);
        Ok(GeneratorInput {
            z: Tensor::stack(&z, 0).to_device(device),
            conditioning_camera: cameras(conditioning),
            render_camera: cameras(render),
            body: rows(bodies.concat(), bodies.len(), BODY_VECTOR_LEN),
        })
    }

    pub fn batch_size(&self) -> i64 {
        self.z.size()[0]
    }
}

/// The latent code of a seed: N(0, 1) from a seeded ChaCha stream, the same on every
/// device and platform.
pub fn latent(seed: u64, dim: usize) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values: Vec<f32> = (0..dim)
        .map(|_| {
            // Box–Muller; 1 − u keeps the logarithm finite.
            let u: f64 = 1.0 - rng.gen::<f64>();
            let v: f64 = rng.gen();
            ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
        })
        .collect();
    Tensor::from_slice(&values).to_kind(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn label(v: f32) -> CameraLabel {
        [v; CAMERA_LABEL_LEN]
    }

    #[test]
    fn shared_entries_broadcast_and_per_seed_entries_stay_in_order() {
        let bodies = vec![vec![0.5; BODY_VECTOR_LEN]];
        let input = GeneratorInput::from_seeds(
            &[3, 7],
            8,
            &[label(1.0)],
            &[label(2.0), label(3.0)],
            &bodies,
            Device::Cpu,
        )
        .unwrap();
        assert_eq!(input.z.size(), [2, 8]);
        let first = latent(3, 8);
        assert!(input.z.get(0).allclose(&first, 0.0, 0.0, false));
        assert!(input.z.get(1).allclose(&latent(7, 8), 0.0, 0.0, false));
        assert_eq!(input.conditioning_camera.size(), [2, 25]);
        assert_eq!(input.conditioning_camera.double_value(&[1, 4]), 1.0);
        assert_eq!(input.render_camera.double_value(&[0, 0]), 2.0);
        assert_eq!(input.render_camera.double_value(&[1, 24]), 3.0);
        assert_eq!(input.body.size(), [2, 86]);
        assert_eq!(input.body.double_value(&[1, 85]), 0.5);
    }

    #[test]
    fn mismatched_counts_and_lengths_are_refused() {
        let body = vec![vec![0.0; BODY_VECTOR_LEN]];
        let two = [label(0.0), label(0.0)];
        let err = GeneratorInput::from_seeds(&[0, 1, 2], 4, &two, &two[..1], &body, Device::Cpu)
            .unwrap_err();
        assert!(err.to_string().contains("conditioning cameras"), "{err}");
        let short = vec![vec![0.0; 10]];
        let err = GeneratorInput::from_seeds(&[0], 4, &two[..1], &two[..1], &short, Device::Cpu)
            .unwrap_err();
        assert!(err.to_string().contains("body vector"), "{err}");
    }

    #[test]
    fn latents_are_standard_normal_and_seeded() {
        let z = latent(11, 20_000);
        let mean = z.mean(Kind::Float).double_value(&[]);
        let std = z.std(true).double_value(&[]);
        assert!(
            mean.abs() < 0.03 && (std - 1.0).abs() < 0.03,
            "{mean} {std}"
        );
        assert!(latent(11, 16).equal(&latent(11, 16)));
        assert!(!latent(11, 16).equal(&latent(12, 16)));
    }
}
