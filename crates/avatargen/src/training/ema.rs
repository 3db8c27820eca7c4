//! The generator's exponential moving average (StyleGAN2/EG3D): the weights snapshots,
//! evaluation and checkpoints' `generator.` tensors come from.

use tch::nn;

/// The per-step decay for a half-life of `half_life_kimg` thousand images at `batch`
/// images a step: after that many images the old weights weigh one half.
pub fn decay(batch: usize, half_life_kimg: f64) -> f64 {
    0.5f64.powf(batch as f64 / (half_life_kimg * 1000.0).max(1e-8))
}

/// The half-life in thousands of images after `images_seen` images: `ema_kimg`, or
/// with a ramp-up at most `rampup` times the images seen so far.
pub fn half_life_kimg(ema_kimg: f64, rampup: Option<f64>, images_seen: u64) -> f64 {
    match rampup {
        Some(r) => ema_kimg.min(images_seen as f64 / 1000.0 * r),
        None => ema_kimg,
    }
}

/// Moves every trainable variable of `ema` towards `source` by 1 − `beta`; buffers that
/// are not trained (w_avg) are copied as they are.
pub fn update(ema: &nn::VarStore, source: &nn::VarStore, beta: f64) {
    tch::no_grad(|| {
        let source = source.variables();
        for (name, mut target) in ema.variables() {
            let s = &source[&name];
            if s.requires_grad() {
                target.copy_(&s.lerp(&target, beta));
            } else {
                target.copy_(s);
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, Tensor};

    #[test]
    fn half_life_by_hand() {
        // 500 steps of 2 images = 1 kimg: the weight of the start is one half.
        let beta = decay(2, 1.0);
        assert!((beta.powi(500) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn rampup_shortens_the_early_half_life() {
        assert_eq!(half_life_kimg(0.5, None, 100), 0.5);
        assert_eq!(half_life_kimg(0.5, Some(0.05), 0), 0.0);
        assert!((half_life_kimg(0.5, Some(0.05), 2000) - 0.1).abs() < 1e-12);
        assert_eq!(half_life_kimg(0.5, Some(0.05), 20_000), 0.5);
        // No half-life at all: the average is the generator itself.
        assert_eq!(decay(8, 0.0), 0.0);
    }

    #[test]
    fn trained_weights_move_and_buffers_copy() {
        let source = nn::VarStore::new(Device::Cpu);
        let ema = nn::VarStore::new(Device::Cpu);
        let _ = source.root().var("w", &[2], nn::Init::Const(1.0));
        let _ = source.root().zeros_no_train("avg", &[2]);
        let _ = ema.root().var("w", &[2], nn::Init::Const(0.0));
        let _ = ema.root().var("avg", &[2], nn::Init::Const(5.0));
        tch::no_grad(|| {
            let _ = source.variables()["avg"].shallow_clone().fill_(3.0);
        });
        update(&ema, &source, 0.75);
        let vars = ema.variables();
        let expected = Tensor::from_slice(&[0.25f32, 0.25]);
        assert!(vars["w"].allclose(&expected, 1e-7, 1e-7, false));
        assert!(vars["avg"].allclose(&(expected.ones_like() * 3.0), 0.0, 0.0, false));
        assert_eq!(vars["w"].kind(), Kind::Float);
    }
}
