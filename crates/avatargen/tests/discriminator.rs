//! Dual and face discriminators: shapes, the projection head, minibatch std, gradients.

use avatargen::config::Config;
use avatargen::discriminator::*;
use tch::{nn, Device, Kind, Tensor};

const OPTS: (Kind, Device) = (Kind::Float, Device::Cpu);

fn small(resolution: i64, in_channels: i64, c_dim: i64) -> DiscriminatorConfig {
    DiscriminatorConfig {
        resolution,
        in_channels,
        c_dim,
        channel_base: 256,
        channel_max: 16,
        mapping_layers: 2,
        mapping_lr_multiplier: 0.01,
        mbstd_group: 4,
        mbstd_channels: 1,
        bf16_blocks: 0,
    }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.contiguous().view(-1)).unwrap()
}

#[test]
fn output_shapes_of_presets() {
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = DiscriminatorConfig::from(&Config::tiny());
    let d = Discriminator::new(vs.root() / "d", &cfg);
    let face_cfg = cfg.face();
    assert_eq!(
        (face_cfg.resolution, face_cfg.in_channels, face_cfg.c_dim),
        (16, 3, 111)
    );
    let face = Discriminator::new(vs.root() / "face", &face_cfg);
    let c = Tensor::randn([2, 111], OPTS);
    let image = Tensor::randn([2, 3, 64, 64], OPTS);
    let raw = Tensor::randn([2, 3, 32, 32], OPTS);
    assert_eq!(d.forward_dual(&image, &raw, &c).size(), [2, 1]);
    let centers = Tensor::from_slice(&[32.0f32, 10.0, 5.0, 60.0]).reshape([2, 2]);
    let crop = crop_resize(&image, &centers, face_crop_size(64), face_cfg.resolution);
    assert_eq!(crop.size(), [2, 3, 16, 16]);
    assert_eq!(face.forward(&crop, &c).size(), [2, 1]);
    // Paper: 80 px heads out of 512, run at 64^2.
    assert_eq!(face_crop_size(512), 80);
    assert_eq!(
        DiscriminatorConfig::from(&Config::paper())
            .face()
            .resolution,
        64
    );
    assert_eq!(face_resolution(256), 32);
    // Unconditional variant.
    let u = Discriminator::new(vs.root() / "u", &small(16, 3, 0));
    assert_eq!(
        u.forward(
            &Tensor::randn([3, 3, 16, 16], OPTS),
            &Tensor::zeros([3, 0], OPTS)
        )
        .size(),
        [3, 1]
    );
}

#[test]
fn crop_resize_picks_the_window() {
    // An image whose value encodes its column: the crop must read the right columns.
    let cols = Tensor::arange(32, OPTS)
        .reshape([1, 1, 1, 32])
        .expand([1, 1, 32, 32], false)
        .contiguous();
    let centers = Tensor::from_slice(&[12.0f32, 16.0]).reshape([1, 2]);
    let crop = crop_resize(&cols, &centers, 8, 8);
    // Pixels 8..16 around x = 12.
    let row = to_vec(&crop.get(0).get(0).get(3));
    let expect: Vec<f32> = (8..16).map(|v| v as f32).collect();
    for (a, b) in row.iter().zip(&expect) {
        assert!((a - b).abs() < 1e-4, "{row:?}");
    }
}

#[test]
fn projection_matches_hand_computation() {
    tch::manual_seed(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = small(16, 6, 111);
    let d = Discriminator::new(vs.root(), &cfg);
    let img = Tensor::randn([3, 6, 16, 16], OPTS);
    let c = Tensor::randn([3, 111], OPTS);
    let out = to_vec(&d.forward(&img, &c));
    let x = to_vec(&d.features(&img));
    let cmap = to_vec(&d.cmap(&c).unwrap());
    let k = cfg.cmap_dim() as usize;
    assert_eq!(x.len(), 3 * k);
    for b in 0..3 {
        let dot: f64 = (0..k)
            .map(|i| x[b * k + i] as f64 * cmap[b * k + i] as f64)
            .sum();
        let want = dot / (k as f64).sqrt();
        assert!(
            (out[b] as f64 - want).abs() < 1e-4,
            "sample {b}: {} vs {want}",
            out[b]
        );
    }
}

/// The minibatch-std value of each group, computed with plain loops.
fn mbstd_ref(x: &[f32], n: usize, chw: usize, g: usize) -> Vec<f64> {
    let groups = n / g;
    let mut per_sample = vec![0f64; n];
    for j in 0..groups {
        let members: Vec<usize> = (0..g).map(|m| m * groups + j).collect();
        let mut acc = 0f64;
        for e in 0..chw {
            let vals: Vec<f64> = members.iter().map(|&s| x[s * chw + e] as f64).collect();
            let mean = vals.iter().sum::<f64>() / g as f64;
            let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / g as f64;
            acc += (var + 1e-8).sqrt();
        }
        for &s in &members {
            per_sample[s] = acc / chw as f64;
        }
    }
    per_sample
}

#[test]
fn minibatch_std_matches_hand_computation() {
    tch::manual_seed(2);
    for (n, group, g) in [(4, 2, 2), (4, 4, 4), (2, 4, 2), (6, 4, 3), (3, 4, 3)] {
        let x = Tensor::randn([n, 3, 2, 2], OPTS);
        assert_eq!(mbstd_group_size(group, n), g);
        let y = minibatch_std(&x, group, 1);
        assert_eq!(y.size(), [n, 4, 2, 2]);
        assert!(y.narrow(1, 0, 3).equal(&x));
        let want = mbstd_ref(&to_vec(&x), n as usize, 12, g as usize);
        for s in 0..n {
            for v in to_vec(&y.get(s).get(3)) {
                assert!(
                    (v as f64 - want[s as usize]).abs() < 1e-5,
                    "n={n} group={group} sample {s}: {v} vs {}",
                    want[s as usize]
                );
            }
        }
    }
}

#[test]
fn minibatch_std_with_several_channel_sets() {
    // Each set of channels gets its own appended map: the hand computation on that set.
    tch::manual_seed(4);
    let (n, group) = (4, 2);
    let x = Tensor::randn([n, 4, 2, 2], OPTS);
    let y = minibatch_std(&x, group, 2);
    assert_eq!(y.size(), [n, 6, 2, 2]);
    for set in 0..2 {
        let part = x.narrow(1, 2 * set, 2).contiguous();
        let want = mbstd_ref(&to_vec(&part), n as usize, 8, 2);
        for s in 0..n {
            for v in to_vec(&y.get(s).get(4 + set)) {
                assert!((v as f64 - want[s as usize]).abs() < 1e-5, "set {set}");
            }
        }
    }
    // The discriminator's epilogue takes the extra maps.
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = DiscriminatorConfig {
        mbstd_channels: 2,
        ..small(16, 3, 0)
    };
    let d = Discriminator::new(vs.root(), &cfg);
    assert_eq!(
        d.forward(
            &Tensor::randn([4, 3, 16, 16], OPTS),
            &Tensor::zeros([4, 0], OPTS)
        )
        .size(),
        [4, 1]
    );
}

#[test]
fn gradient_reaches_every_parameter_and_r1_is_twice_differentiable() {
    tch::manual_seed(3);
    let vs = nn::VarStore::new(Device::Cpu);
    let d = Discriminator::new(vs.root(), &small(16, 6, 111));
    let image = Tensor::randn([4, 3, 16, 16], OPTS).set_requires_grad(true);
    let raw = Tensor::randn([4, 3, 8, 8], OPTS).set_requires_grad(true);
    let c = Tensor::randn([4, 111], OPTS);
    let logits = d.forward_dual(&image, &raw, &c);
    // R1 as the training loop computes it: the gradient norm w.r.t. both inputs,
    // then backpropagated into the parameters.
    let grads = Tensor::run_backward(&[logits.sum(Kind::Float)], &[&image, &raw], true, true);
    let r1 = grads
        .iter()
        .map(|g| g.square().sum(Kind::Float))
        .fold(Tensor::zeros([], OPTS), |a, b| a + b);
    let loss = logits.softplus().mean(Kind::Float) + r1;
    loss.backward();
    for (name, t) in vs.variables() {
        let g = t.grad();
        assert!(g.defined(), "{name} has no gradient");
        assert!(
            g.abs().sum(Kind::Float).double_value(&[]) > 0.0,
            "{name} has a zero gradient"
        );
    }
    assert_eq!(
        vs.variables().len(),
        vs.trainable_variables().len(),
        "D keeps no buffers"
    );
}
