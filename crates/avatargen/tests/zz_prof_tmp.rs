use avatargen::stylegan::modulated::modulated_conv2d;
use avatargen::stylegan::upfirdn::conv2d_resample;
use std::time::{Duration, Instant};
use tch::{Device, Kind, Tensor};
fn tm<F: FnMut() -> Tensor>(mut f: F) -> Duration {
    let _ = f();
    let mut best = Duration::MAX;
    for _ in 0..3 {
        let t = Instant::now();
        let _ = f();
        best = best.min(t.elapsed());
    }
    best
}
#[test]
fn prof() {
    let opts = (Kind::Float, Device::Cpu);
    for (b, i, o, r, up) in [
        (4i64, 512i64, 512i64, 16i64, 1i64),
        (4, 256, 256, 64, 1),
        (4, 256, 128, 64, 2),
        (4, 128, 128, 128, 1),
    ] {
        let x = Tensor::randn([b, i, r, r], opts).set_requires_grad(true);
        let w = Tensor::randn([o, i, 3, 3], opts).set_requires_grad(true);
        let s = Tensor::randn([b, i], opts).set_requires_grad(true);
        let fused = tm(|| {
            let y = modulated_conv2d(&x, &w, &s, true, up);
            y.sum(Kind::Float).backward();
            y
        });
        let nonfused = tm(|| {
            let w2 = w
                .square()
                .sum_dim_intlist([2i64, 3].as_slice(), false, Kind::Float);
            let d = (s.square().matmul(&w2.tr()) + 1e-8).rsqrt();
            let y = conv2d_resample(&(&x * s.reshape([b, i, 1, 1])), &w, up, 1, 1)
                * d.reshape([b, o, 1, 1]);
            y.sum(Kind::Float).backward();
            y
        });
        println!("b{b} {i}->{o} @{r} up{up}: fused fwd+bwd {fused:?} nonfused {nonfused:?}");
    }
}
