//! StyleGAN2's minibatch standard deviation: lets the discriminator see how much the
//! samples of a group differ, and so penalise a generator that ignores its latent.

use tch::{Kind, Tensor};

/// Group size actually used for a batch of `n`: the largest divisor of `n` not above
/// `group` (StyleGAN2 requires divisibility; this degrades gracefully for odd batches).
pub fn mbstd_group_size(group: i64, n: i64) -> i64 {
    let g = if group <= 0 { n } else { group.min(n) };
    (1..=g).rev().find(|d| n % d == 0).unwrap_or(1)
}

/// Minibatch standard deviation (StyleGAN2): samples are split into groups of `group`
/// (sample i in group i mod (N / group)), channels into `num_channels` sets; the std over
/// each group, averaged over its channels and pixels, is appended as `num_channels` new
/// constant feature maps, letting the discriminator see a lack of variety.
pub fn minibatch_std(x: &Tensor, group: i64, num_channels: i64) -> Tensor {
    let (n, c, h, w) = x.size4().expect("minibatch_std: NCHW");
    let g = mbstd_group_size(group, n);
    let f = num_channels;
    assert!(
        c % f == 0,
        "minibatch_std: {c} channels do not split into {f} sets"
    );
    let y = x.reshape([g, -1, f, c / f, h, w]);
    let y = &y - y.mean_dim(0, false, Kind::Float);
    let y = (y.square().mean_dim(0, false, Kind::Float) + 1e-8).sqrt();
    let y = y.mean_dim([2i64, 3, 4].as_slice(), false, Kind::Float);
    let y = y.reshape([-1, f, 1, 1]).repeat([g, 1, h, w]);
    Tensor::cat(&[x.shallow_clone(), y], 1)
}
