//! StyleGAN2 building blocks: brute-force references, shapes of the presets,
//! truncation, noise, gradients and equalized learning rate.

mod common;

use avatargen::config::Config;
use avatargen::model::superres::{SuperResolution, SuperResolutionConfig};
use avatargen::stylegan::modulated::{
    modulated_conv2d, modulated_conv2d_batched, modulated_conv2d_grouped, Modulation,
};
use avatargen::stylegan::upfirdn::{
    conv2d_resample, downsample2d, gaussian_blur, gaussian_taps, normalised, upfirdn2d, upsample2d,
    FIR_TAPS,
};
use avatargen::stylegan::*;
use tch::{nn, Device, Kind, Tensor};

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_kind(Kind::Float).contiguous().view(-1)).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size());
    (a - b).abs().max().double_value(&[])
}

/// upfirdn2d written as the definition: zero insertion, padding, convolution, decimation.
#[allow(clippy::too_many_arguments)]
fn upfirdn_ref(
    x: &[f32],
    nc: usize,
    h: usize,
    w: usize,
    f: &[f64],
    up: usize,
    down: usize,
    pad: [i64; 4],
    gain: f64,
) -> (Vec<f32>, usize, usize) {
    let [px0, px1, py0, py1] = pad;
    let k = f.len();
    let ph = (h * up) as i64 + py0 + py1;
    let pw = (w * up) as i64 + px0 + px1;
    let oh = ((ph - k as i64) / down as i64 + 1) as usize;
    let ow = ((pw - k as i64) / down as i64 + 1) as usize;
    let mut out = vec![0f32; nc * oh * ow];
    for c in 0..nc {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = 0f64;
                for i in 0..k {
                    for j in 0..k {
                        // Convolution: the filter is flipped against the window.
                        let coef = f[k - 1 - i] * f[k - 1 - j];
                        let uy = (oy * down + i) as i64 - py0;
                        let ux = (ox * down + j) as i64 - px0;
                        let (hu, wu) = ((h * up) as i64, (w * up) as i64);
                        if uy < 0 || ux < 0 || uy >= hu || ux >= wu {
                            continue;
                        }
                        if uy % up as i64 != 0 || ux % up as i64 != 0 {
                            continue;
                        }
                        let (sy, sx) = ((uy / up as i64) as usize, (ux / up as i64) as usize);
                        acc += coef * x[(c * h + sy) * w + sx] as f64;
                    }
                }
                out[(c * oh + oy) * ow + ox] = (acc * gain) as f32;
            }
        }
    }
    (out, oh, ow)
}

#[test]
fn upfirdn2d_matches_direct_loops() {
    tch::manual_seed(0);
    let (n, c, h, w) = (2i64, 3i64, 5i64, 6i64);
    let x = Tensor::randn([n, c, h, w], (Kind::Float, Device::Cpu));
    let xv = to_vec(&x);
    // An asymmetric filter catches a correlation/convolution mix-up.
    let filters: [&[f64]; 3] = [&[0.1, 0.5, 0.3, 0.1], &[0.2, 0.7, -0.4], &[1.0]];
    let cases: [(i64, i64, [i64; 4], f64); 6] = [
        (1, 1, [0, 0, 0, 0], 1.0),
        (2, 1, [2, 1, 2, 1], 4.0),
        (1, 2, [1, 1, 1, 1], 1.0),
        (2, 1, [-1, 3, 0, 2], 2.5),
        (1, 2, [3, 0, -1, 2], 1.0),
        (3, 2, [1, 2, 2, 1], 1.0),
    ];
    for f in filters {
        for (up, down, pad, gain) in cases {
            let y = upfirdn2d(&x, f, up, down, pad, gain);
            let (r, oh, ow) = upfirdn_ref(
                &xv,
                (n * c) as usize,
                h as usize,
                w as usize,
                f,
                up as usize,
                down as usize,
                pad,
                gain,
            );
            assert_eq!(
                y.size(),
                [n, c, oh as i64, ow as i64],
                "shape for f={f:?} up={up} down={down} pad={pad:?}"
            );
            let yv = to_vec(&y);
            for (a, b) in yv.iter().zip(&r) {
                assert!(
                    (a - b).abs() < 1e-5,
                    "f={f:?} up={up} down={down} pad={pad:?}: {a} vs {b}"
                );
            }
        }
    }
}

#[test]
fn gaussian_blur_is_the_reflected_2d_convolution_with_gaussian_weights() {
    // The taps by hand: σ = 1 reaches ⌊3σ⌋ = 3 pixels, weights exp(−x²/2).
    let taps = gaussian_taps(1.0);
    let raw: Vec<f64> = (-3..=3)
        .map(|x: i32| (-(x * x) as f64 / 2.0).exp())
        .collect();
    let sum: f64 = raw.iter().sum();
    assert_eq!(taps.len(), 7);
    for (t, r) in taps.iter().zip(&raw) {
        assert!((t - r / sum).abs() < 1e-12);
    }
    assert_eq!(gaussian_taps(0.0), vec![1.0]);
    assert_eq!(gaussian_taps(0.3), vec![1.0]);

    // Against the definition: out(y, x) = Σ w(i) w(j) in(reflect(y + i), reflect(x + j)).
    let (h, w, sigma) = (9usize, 7usize, 1.3);
    let x = Tensor::randn([2, 3, h as i64, w as i64], (Kind::Float, Device::Cpu));
    let got = to_vec(&gaussian_blur(&x, sigma));
    let input = to_vec(&x);
    let taps = gaussian_taps(sigma);
    let r = (taps.len() / 2) as i64;
    let reflect = |i: i64, n: usize| {
        let n = n as i64;
        let i = if i < 0 { -i } else { i };
        (if i >= n { 2 * (n - 1) - i } else { i }) as usize
    };
    for plane in 0..6 {
        for yy in 0..h {
            for xx in 0..w {
                let mut acc = 0.0;
                for (a, wa) in taps.iter().enumerate() {
                    for (b, wb) in taps.iter().enumerate() {
                        let sy = reflect(yy as i64 + a as i64 - r, h);
                        let sx = reflect(xx as i64 + b as i64 - r, w);
                        acc += wa * wb * input[plane * h * w + sy * w + sx] as f64;
                    }
                }
                let g = got[plane * h * w + yy * w + xx] as f64;
                assert!((g - acc).abs() < 1e-5, "{g} vs {acc} at {plane} {yy} {xx}");
            }
        }
    }

    // A uniform image stays uniform to its border; σ = 0 is the identity; a radius past
    // the image is cut to fit rather than failing.
    let flat = Tensor::full([1, 3, 8, 8], 0.7, (Kind::Float, Device::Cpu));
    assert!(max_abs_diff(&gaussian_blur(&flat, 2.0), &flat) < 1e-6);
    assert!(gaussian_blur(&x, 0.0).equal(&x));
    assert_eq!(gaussian_blur(&x, 10.0).size(), x.size());
}

#[test]
fn resampling_keeps_constants_and_shapes() {
    let x = Tensor::full([1, 2, 8, 8], 0.7, (Kind::Float, Device::Cpu));
    let u = upsample2d(&x);
    let d = downsample2d(&x);
    assert_eq!(u.size(), [1, 2, 16, 16]);
    assert_eq!(d.size(), [1, 2, 4, 4]);
    // Away from the zero-padded border the normalised filter (gain up^2) preserves the mean.
    let ui = u.narrow(2, 2, 12).narrow(3, 2, 12);
    assert!(max_abs_diff(&ui, &Tensor::full_like(&ui, 0.7)) < 1e-6);
    let di = d.narrow(2, 1, 2).narrow(3, 1, 2);
    assert!(max_abs_diff(&di, &Tensor::full_like(&di, 0.7)) < 1e-6);
    assert_eq!(normalised(&FIR_TAPS), vec![0.125, 0.375, 0.375, 0.125]);
}

#[test]
fn conv_resample_aligns_with_fir_resampling() {
    tch::manual_seed(1);
    let x = Tensor::randn([2, 3, 6, 6], (Kind::Float, Device::Cpu));
    // A centred delta kernel reduces the resampling convolution to pure FIR resampling,
    // which pins the padding arithmetic of the transposed/strided paths.
    let delta3 = Tensor::zeros([3, 3, 3, 3], (Kind::Float, Device::Cpu));
    for ch in 0..3 {
        let _ = delta3.get(ch).get(ch).get(1).get(1).fill_(1.0);
    }
    let delta1 = Tensor::eye(3, (Kind::Float, Device::Cpu)).reshape([3, 3, 1, 1]);
    for delta in [&delta3, &delta1] {
        let up = conv2d_resample(&x, delta, 2, 1, 1);
        assert!(max_abs_diff(&up, &upsample2d(&x)) < 1e-5);
        let down = conv2d_resample(&x, delta, 1, 2, 1);
        assert!(max_abs_diff(&down, &downsample2d(&x)) < 1e-5);
        let same = conv2d_resample(&x, delta, 1, 1, 1);
        assert!(max_abs_diff(&same, &x) < 1e-6);
    }
}

#[test]
fn modulated_conv_equals_per_sample_loop() {
    tch::manual_seed(2);
    let opts = (Kind::Float, Device::Cpu);
    let x = Tensor::randn([3, 4, 8, 8], opts);
    let weight = Tensor::randn([5, 4, 3, 3], opts);
    let styles = Tensor::randn([3, 4], opts);
    for demod in [true, false] {
        for up in [1, 2] {
            let m = Modulation::plain(demod, up);
            let grouped = modulated_conv2d_grouped(&x, &weight, &styles, &m);
            let batched = modulated_conv2d_batched(&x, &weight, &styles, &m);
            assert!(modulated_conv2d(&x, &weight, &styles, &m).equal(&batched));
            let single = modulated_conv2d(&x.narrow(0, 1, 1), &weight, &styles.narrow(0, 1, 1), &m);
            assert!(single.equal(&modulated_conv2d_grouped(
                &x.narrow(0, 1, 1),
                &weight,
                &styles.narrow(0, 1, 1),
                &m
            )));
            for s in 0..3 {
                let w = &weight * styles.get(s).reshape([1, 4, 1, 1]);
                let w = if demod {
                    let norm = w
                        .square()
                        .sum_dim_intlist([1i64, 2, 3].as_slice(), true, Kind::Float)
                        .sqrt();
                    w / norm
                } else {
                    w
                };
                let r = conv2d_resample(&x.narrow(0, s, 1), &w, up, 1, 1);
                for (name, y) in [("grouped", &grouped), ("batched", &batched)] {
                    let d = max_abs_diff(&y.narrow(0, s, 1), &r);
                    assert!(d < 1e-4, "{name} demod={demod} up={up} sample {s}: {d}");
                }
            }
        }
    }
}

#[test]
fn demodulated_output_has_unit_variance() {
    tch::manual_seed(3);
    let opts = (Kind::Float, Device::Cpu);
    let x = Tensor::randn([4, 64, 24, 24], opts);
    let weight = Tensor::randn([16, 64, 3, 3], opts);
    let styles = Tensor::randn([4, 64], opts) * 3.0 + 1.0;
    let y = modulated_conv2d(&x, &weight, &styles, &Modulation::plain(true, 1));
    // The zero-padded border sees fewer taps; the interior is exactly unit variance
    // in expectation.
    let inner = y.narrow(2, 1, 22).narrow(3, 1, 22);
    let var = inner
        .transpose(0, 1)
        .reshape([16, -1])
        .var_dim(1, true, false);
    for v in to_vec(&var) {
        assert!((v - 1.0).abs() < 0.15, "per-channel variance {v}");
    }
}

#[test]
fn equalized_lr_scales_by_fan_in() {
    tch::manual_seed(4);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = FullyConnectedConfig {
        lr_multiplier: 0.01,
        bias_init: 0.5,
        ..FullyConnectedConfig::new(256, 64)
    };
    let fc = FullyConnected::new(vs.root() / "fc", &cfg);
    assert!((fc.weight_gain() - 0.01 / 16.0).abs() < 1e-12);
    // Stored at 1 / lr_multiplier scale.
    let std = fc.weight.std(true).double_value(&[]);
    assert!((std - 100.0).abs() < 5.0, "stored weight std {std}");
    let x = Tensor::randn([5, 256], (Kind::Float, Device::Cpu));
    let expect = x.matmul(&(&fc.weight * (0.01 / 16.0)).tr()) + fc.bias.as_ref().unwrap() * 0.01;
    assert!(max_abs_diff(&fc.forward(&x), &expect) < 1e-4);
    // The effective bias starts at bias_init.
    let zero = fc.forward(&Tensor::zeros([1, 256], (Kind::Float, Device::Cpu)));
    assert!(
        max_abs_diff(
            &zero,
            &Tensor::full([1, 64], 0.5, (Kind::Float, Device::Cpu))
        ) < 1e-6
    );

    let act = FullyConnected::new(
        vs.root() / "act",
        &FullyConnectedConfig {
            activation: Activation::Lrelu,
            ..FullyConnectedConfig::new(256, 64)
        },
    );
    let lin = x.matmul(&(&act.weight / 16.0).tr());
    let expect = lin.maximum(&(&lin * 0.2)) * std::f64::consts::SQRT_2;
    assert!(max_abs_diff(&act.forward(&x), &expect) < 1e-4);

    let conv = Conv2d::new(vs.root() / "conv", &Conv2dConfig::new(8, 4, 3));
    assert!((conv.weight_gain() - 1.0 / (8.0f64 * 9.0).sqrt()).abs() < 1e-12);
    let xi = Tensor::randn([2, 8, 7, 7], (Kind::Float, Device::Cpu));
    let expect = xi.conv2d(
        &(&conv.weight * conv.weight_gain()),
        conv.bias.as_ref(),
        [1, 1],
        [1, 1],
        [1, 1],
        1,
    );
    assert!(max_abs_diff(&conv.forward(&xi), &expect) < 1e-5);
    let down = Conv2d::new(
        vs.root() / "down",
        &Conv2dConfig {
            down: 2,
            ..Conv2dConfig::new(8, 4, 3)
        },
    );
    assert_eq!(
        down.forward(&xi.narrow(2, 0, 6).narrow(3, 0, 6)).size(),
        [2, 4, 3, 3]
    );
}

#[test]
fn mapping_truncation_and_w_avg() {
    tch::manual_seed(5);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = MappingConfig {
        z_dim: 16,
        c_dim: 25,
        w_dim: 12,
        num_layers: 3,
        lr_multiplier: 0.01,
        w_avg_beta: 0.9,
    };
    let map = Mapping::new(vs.root() / "mapping", &cfg);
    let opts = (Kind::Float, Device::Cpu);
    let z = Tensor::randn([4, 16], opts);
    let c = Tensor::randn([4, 25], opts);
    let w = map.map_w(Some(&z), Some(&c));
    let ws = map.forward(&z, &c, 1.0, None, 6, true);
    assert_eq!(ws.size(), [4, 6, 12]);
    for i in 0..6 {
        assert!(
            max_abs_diff(&ws.select(1, i), &w) < 1e-6,
            "psi = 1 must leave ws unchanged"
        );
    }
    // From zero, one update gives (1 - beta) * batch mean.
    let avg = map.w_avg().unwrap();
    assert!(max_abs_diff(avg, &(w.mean_dim(0, false, Kind::Float) * 0.1)) < 1e-5);
    let t0 = map.forward(&z, &c, 0.0, None, 6, false);
    assert!(
        max_abs_diff(&t0, &avg.expand([4, 6, 12], false)) < 1e-6,
        "psi = 0 must give w_avg"
    );
    let half = map.forward(&z, &c, 0.5, Some(2), 6, false);
    let expect = (&w + avg) * 0.5;
    for i in 0..6 {
        let want = if i < 2 { &expect } else { &w };
        assert!(
            max_abs_diff(&half.select(1, i), want) < 1e-5,
            "cutoff layer {i}"
        );
    }
    // The average travels with checkpoints but is not optimised.
    let vars = vs.variables();
    assert!(vars.contains_key("mapping.w_avg"));
    assert!(!vars["mapping.w_avg"].requires_grad());
    assert_eq!(vs.trainable_variables().len(), 2 + 2 * 3);
}

#[test]
fn tiny_preset_shapes() {
    tch::manual_seed(6);
    let vs = nn::VarStore::new(Device::Cpu);
    let tiny = Config::tiny();
    let mcfg = MappingConfig::from(&tiny);
    let scfg = SynthesisConfig::from(&tiny);
    let rcfg = SuperResolutionConfig::from(&tiny);
    let map = Mapping::new(vs.root() / "mapping", &mcfg);
    let syn = Synthesis::new(vs.root() / "synthesis", &scfg);
    let sr = SuperResolution::new(vs.root() / "superres", &rcfg);
    assert_eq!(syn.num_ws(), 10);
    let opts = (Kind::Float, Device::Cpu);
    let ws = map.forward(
        &Tensor::randn([2, 128], opts),
        &Tensor::randn([2, 25], opts),
        1.0,
        None,
        syn.num_ws(),
        false,
    );
    assert_eq!(ws.size(), [2, 10, 128]);
    let planes = syn.forward(&ws, NoiseMode::Random);
    assert_eq!(planes.size(), [2, 48, 64, 64]);
    // Any render from 16² to the final 64² feeds the same module.
    for r in [16, 32, 64] {
        let img = sr.forward(
            &Tensor::randn([2, 3, r, r], opts),
            &Tensor::randn([2, rcfg.in_channels, r, r], opts),
            &ws,
            NoiseMode::Random,
        );
        assert_eq!(img.size(), [2, 3, 64, 64], "render at {r}");
    }
}

#[test]
fn superres_factors() {
    tch::manual_seed(7);
    let opts = (Kind::Float, Device::Cpu);
    let ws = Tensor::randn([1, 3, 8], opts);
    for (inr, outr, work) in [(8, 64, 16), (16, 64, 16), (32, 64, 32), (64, 64, 64)] {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = SuperResolutionConfig {
            in_channels: 4,
            in_resolution: inr,
            out_resolution: outr,
            w_dim: 8,
            channels: [8, 4],
            bf16: false,
        };
        assert_eq!(cfg.work_resolution(), work);
        let sr = SuperResolution::new(vs.root(), &cfg);
        for r in [inr, 2 * inr] {
            let img = sr.forward(
                &Tensor::randn([1, 3, r, r], opts),
                &Tensor::randn([1, 4, r, r], opts),
                &ws,
                NoiseMode::Const,
            );
            assert_eq!(
                img.size(),
                [1, 3, outr, outr],
                "in {inr} (fed {r}) out {outr}"
            );
        }
    }
    let bad = SuperResolutionConfig {
        in_channels: 4,
        in_resolution: 48,
        out_resolution: 64,
        w_dim: 8,
        channels: [8, 4],
        bf16: false,
    };
    assert!(bad.validate().is_err());
}

#[test]
fn paper_preset_shapes() {
    tch::manual_seed(8);
    let vs = nn::VarStore::new(Device::Cpu);
    let paper = Config::paper();
    let scfg = SynthesisConfig::from(&paper);
    assert_eq!(scfg.num_ws(), 14);
    assert_eq!(
        scfg.block_resolutions()
            .iter()
            .map(|&r| scfg.channels_at(r))
            .collect::<Vec<_>>(),
        [512, 512, 512, 512, 512, 256, 128]
    );
    let syn = Synthesis::new(vs.root() / "synthesis", &scfg);
    let sr = SuperResolution::new(vs.root() / "superres", &SuperResolutionConfig::from(&paper));
    let opts = (Kind::Float, Device::Cpu);
    let ws = Tensor::randn([1, 14, 512], opts);
    let planes = tch::no_grad(|| syn.forward(&ws, NoiseMode::Const));
    assert_eq!(planes.size(), [1, 96, 256, 256]);
    let img = tch::no_grad(|| {
        sr.forward(
            &Tensor::randn([1, 3, 64, 64], opts),
            &Tensor::randn([1, 32, 64, 64], opts),
            &ws,
            NoiseMode::Const,
        )
    });
    assert_eq!(img.size(), [1, 3, 512, 512]);
}

#[test]
fn const_noise_is_reproducible() {
    let opts = (Kind::Float, Device::Cpu);
    let cfg = small_synthesis(16, 256, 16, 0);
    let rcfg = small_superres(16, 32, [8, 8], false);
    let build = || {
        let vs = nn::VarStore::new(Device::Cpu);
        let syn = Synthesis::new(vs.root() / "s", &cfg);
        let sr = SuperResolution::new(vs.root() / "sr", &rcfg);
        // Strengths start at 0; without this the noise mode would not matter.
        common::set_noise_strengths(&vs, 0.5);
        (vs, syn, sr)
    };
    let (vs, syn, sr) = build();
    tch::manual_seed(10);
    let ws = Tensor::randn([2, cfg.num_ws(), 16], opts);
    let run = |syn: &Synthesis, sr: &SuperResolution, mode| {
        let p = syn.forward(&ws, mode);
        let img = sr.forward(&p.narrow(1, 0, 3), &p, &ws, mode);
        (p, img)
    };
    let (p1, i1) = run(&syn, &sr, NoiseMode::Const);
    let (p2, i2) = run(&syn, &sr, NoiseMode::Const);
    assert!(p1.equal(&p2) && i1.equal(&i2));
    let (p3, _) = run(&syn, &sr, NoiseMode::Random);
    assert!(
        max_abs_diff(&p1, &p3) > 1e-4,
        "random noise must change the output"
    );
    let (p4, _) = run(&syn, &sr, NoiseMode::None);
    assert!(max_abs_diff(&p1, &p4) > 1e-4);
    // A checkpoint carries the stored noise: freshly built modules (other random init;
    // the global RNG is shared with concurrently running tests, so no seed is relied
    // on here) reproduce the image once the checkpoint is loaded.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.safetensors");
    vs.save(&path).unwrap();
    let (mut vs2, syn2, sr2) = build();
    let (p0, _) = run(&syn2, &sr2, NoiseMode::Const);
    assert!(!p0.equal(&p1));
    vs2.load(&path).unwrap();
    let (p5, i5) = run(&syn2, &sr2, NoiseMode::Const);
    assert!(p1.equal(&p5) && i1.equal(&i5));
    assert!(vs2.variables().keys().any(|k| k.ends_with("noise_const")));
}

#[test]
fn every_parameter_gets_a_gradient() {
    tch::manual_seed(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let mcfg = MappingConfig {
        z_dim: 8,
        c_dim: 25,
        w_dim: 16,
        num_layers: 2,
        lr_multiplier: 0.01,
        w_avg_beta: 0.995,
    };
    let scfg = small_synthesis(16, 256, 16, 0);
    let rcfg = small_superres(8, 32, [8, 8], false);
    let map = Mapping::new(vs.root() / "mapping", &mcfg);
    let syn = Synthesis::new(vs.root() / "synthesis", &scfg);
    let sr = SuperResolution::new(vs.root() / "superres", &rcfg);
    let opts = (Kind::Float, Device::Cpu);
    let ws = map.forward(
        &Tensor::randn([2, 8], opts),
        &Tensor::randn([2, 25], opts),
        0.7,
        Some(4),
        syn.num_ws(),
        true,
    );
    let planes = syn.forward(&ws, NoiseMode::Random);
    let img = sr.forward(&planes.narrow(1, 0, 3), &planes, &ws, NoiseMode::Random);
    let loss = (&planes * Tensor::randn_like(&planes)).sum(Kind::Float)
        + (&img * Tensor::randn_like(&img)).sum(Kind::Float);
    loss.backward();
    let vars = vs.variables();
    let mut trainable = 0;
    for (name, t) in &vars {
        if !t.requires_grad() {
            assert!(
                name.ends_with("w_avg") || name.ends_with("noise_const"),
                "{name} is not trainable"
            );
            continue;
        }
        trainable += 1;
        let g = t.grad();
        assert!(g.defined(), "{name} has no gradient");
        assert!(
            g.abs().sum(Kind::Float).double_value(&[]) > 0.0,
            "{name} has a zero gradient"
        );
    }
    assert_eq!(trainable, vs.trainable_variables().len());
}

/// Relative L2 error of `a` against the reference `b`.
fn relative_error(a: &Tensor, b: &Tensor) -> f64 {
    let a = a.to_kind(Kind::Float);
    let b = b.to_kind(Kind::Float);
    ((&a - &b).norm().double_value(&[])) / b.norm().double_value(&[]).max(1e-12)
}

#[test]
fn channels_last_keeps_values_and_resampling_keeps_the_layout() {
    // Channels-last is what makes oneDNN's convolutions fast; a path that silently falls
    // back to NCHW still computes the right values, so only the strides show it.
    use avatargen::stylegan::upfirdn::{channels_last, is_channels_last};
    tch::manual_seed(21);
    let x = Tensor::randn([2, 5, 7, 6], (Kind::Float, Device::Cpu));
    assert!(!is_channels_last(&x));
    let y = channels_last(&x);
    assert!(is_channels_last(&y));
    assert_eq!(y.stride(), [7 * 6 * 5, 1, 6 * 5, 5]);
    assert!(y.equal(&x));
    // Every resampling path gives channels-last output and the NCHW result.
    // upsample2d returns a crop (a view) of a channels-last tensor: channels innermost.
    assert_eq!(upsample2d(&y).stride()[1], 1);
    for out in [
        downsample2d(&x),
        conv2d_resample(
            &x,
            &Tensor::randn([4, 5, 3, 3], (Kind::Float, Device::Cpu)),
            2,
            1,
            1,
        ),
        conv2d_resample(
            &x,
            &Tensor::randn([4, 5, 3, 3], (Kind::Float, Device::Cpu)),
            1,
            2,
            1,
        ),
    ] {
        assert!(is_channels_last(&out), "strides {:?}", out.stride());
    }
    // One sample through the modulated convolutions keeps the exact dense strides (a
    // reshape there once left a batch stride of C, which made oneDNN 5-7x slower).
    let one = channels_last(&x.narrow(0, 0, 1));
    let w = Tensor::randn([4, 5, 3, 3], (Kind::Float, Device::Cpu));
    let styles = Tensor::randn([1, 5], (Kind::Float, Device::Cpu));
    for up in [1, 2] {
        let out = modulated_conv2d(&one, &w, &styles, &Modulation::plain(true, up));
        assert!(
            is_channels_last(&out),
            "up {up}: strides {:?}",
            out.stride()
        );
    }
    // The values of these paths are pinned by the direct-loop references above, which
    // now run through the channels-last code.
}

/// A synthesis network of w_dim 16 with two 3-channel planes.
fn small_synthesis(
    resolution: i64,
    channel_base: i64,
    channel_max: i64,
    bf16_blocks: i64,
) -> SynthesisConfig {
    SynthesisConfig {
        w_dim: 16,
        resolution,
        out_channels: 6,
        channel_base,
        channel_max,
        bf16_blocks,
    }
}

/// A super-resolution of w_dim 16 from 6 feature channels.
fn small_superres(
    in_resolution: i64,
    out_resolution: i64,
    channels: [i64; 2],
    bf16: bool,
) -> SuperResolutionConfig {
    SuperResolutionConfig {
        in_channels: 6,
        in_resolution,
        out_resolution,
        w_dim: 16,
        channels,
        bf16,
    }
}

/// A tiny synthesis + super-resolution pair, optionally in bfloat16, in its own store.
fn tiny_backbone(bf16: bool) -> (nn::VarStore, Synthesis, SuperResolution) {
    let vs = nn::VarStore::new(Device::Cpu);
    let scfg = small_synthesis(32, 512, 32, if bf16 { 2 } else { 0 });
    let rcfg = small_superres(16, 64, [16, 8], bf16);
    let syn = Synthesis::new(vs.root() / "synthesis", &scfg);
    let sr = SuperResolution::new(vs.root() / "superres", &rcfg);
    (vs, syn, sr)
}

#[test]
fn bfloat16_blocks_track_the_float32_network() {
    tch::manual_seed(22);
    let (vs32, syn32, sr32) = tiny_backbone(false);
    common::set_noise_strengths(&vs32, 0.3);
    let (mut vs16, syn16, sr16) = tiny_backbone(true);
    // Same parameters: the precision is not part of the names or shapes.
    vs16.copy(&vs32).unwrap();
    let ws = Tensor::randn([2, syn32.num_ws(), 16], (Kind::Float, Device::Cpu));
    let run = |syn: &Synthesis, sr: &SuperResolution| {
        let planes = syn.forward(&ws, NoiseMode::Const);
        let image = sr.forward(
            &planes.narrow(1, 0, 3),
            &planes.narrow(1, 0, 6),
            &ws,
            NoiseMode::Const,
        );
        (planes, image)
    };
    let (p32, i32_) = run(&syn32, &sr32);
    let (p16, i16_) = run(&syn16, &sr16);
    // Outputs stay float32 whatever the blocks computed in.
    assert_eq!(p16.kind(), Kind::Float);
    assert_eq!(i16_.kind(), Kind::Float);
    // bfloat16 keeps 8 bits of mantissa (relative steps of 2^-8) and oneDNN accumulates
    // in float32, so the networks agree to about a percent but not to float32 precision.
    let (ep, ei) = (relative_error(&p16, &p32), relative_error(&i16_, &i32_));
    assert!(ep < 2e-2 && ei < 2e-2, "relative errors {ep} {ei}");
    assert!(
        ep > 1e-5,
        "bfloat16 blocks must actually compute in bfloat16 ({ep})"
    );
    // Gradients reach every parameter in float32 and point the same way.
    let loss = |(p, i): (Tensor, Tensor)| p.square().mean(Kind::Float) + i.mean(Kind::Float);
    loss(run(&syn32, &sr32)).backward();
    loss(run(&syn16, &sr16)).backward();
    let reference = vs32.variables();
    for (name, v16) in vs16.variables() {
        if !v16.requires_grad() {
            continue;
        }
        let g16 = v16.grad();
        let g32 = reference[&name].grad();
        assert!(g16.defined(), "{name} got no gradient");
        assert_eq!(g16.kind(), Kind::Float, "{name}");
        let n32 = g32.norm().double_value(&[]);
        if n32 < 1e-8 {
            continue;
        }
        let cosine =
            (&g16 * &g32).sum(Kind::Float).double_value(&[]) / (g16.norm().double_value(&[]) * n32);
        assert!(cosine > 0.99, "{name}: gradient cosine {cosine}");
    }
}

/// leaky ReLU (slope 0.2) written out, the reference for the fused layers.
fn lrelu_reference(x: &Tensor) -> Tensor {
    x.relu() - (-x).relu() * 0.2
}

#[test]
fn fused_layers_equal_the_unfused_formulas() {
    // The layers fold the activation gain, the bias and the demodulation into the kernel
    // and the convolution (act(g z) = g act(z)); the written-out formula is the reference.
    tch::manual_seed(23);
    let opts = (Kind::Float, Device::Cpu);
    for batch in [1, 3] {
        for up in [1, 2] {
            let vs = nn::VarStore::new(Device::Cpu);
            let cfg = ModulatedConvConfig {
                up,
                ..ModulatedConvConfig::new(4, 5, 8, 8 * up)
            };
            let layer = ModulatedConv2d::new(vs.root(), &cfg);
            tch::no_grad(|| {
                layer.bias.shallow_clone().copy_(&Tensor::randn([5], opts));
            });
            common::set_noise_strengths(&vs, 0.7);
            let x = Tensor::randn([batch, 4, 8, 8], opts);
            let w = Tensor::randn([batch, 8], opts);
            let got = layer.forward(&x, &w, NoiseMode::Const);
            let styles = layer.affine.forward(&w);
            let noise = layer.noise_const.as_ref().unwrap() * 0.7;
            for s in 0..batch {
                let kernel = &layer.weight * styles.get(s).reshape([1, 4, 1, 1]);
                let norm = kernel
                    .square()
                    .sum_dim_intlist([1i64, 2, 3].as_slice(), true, Kind::Float)
                    .sqrt();
                let conv = conv2d_resample(&x.narrow(0, s, 1), &(kernel / norm), up, 1, 1);
                let expected = lrelu_reference(&(conv + &noise + layer.bias.reshape([1, 5, 1, 1])))
                    * std::f64::consts::SQRT_2;
                let d = max_abs_diff(&got.narrow(0, s, 1), &expected);
                assert!(d < 1e-4, "batch {batch} up {up} sample {s}: {d}");
            }
        }
    }
    // The plain equalized-lr convolution with its output gain folded in the same way.
    for down in [1, 2] {
        let vs = nn::VarStore::new(Device::Cpu);
        let conv = Conv2d::new(
            vs.root(),
            &Conv2dConfig {
                activation: Activation::Lrelu,
                down,
                ..Conv2dConfig::new(3, 4, 3)
            },
        );
        let bias = conv.bias.as_ref().unwrap();
        tch::no_grad(|| {
            bias.shallow_clone().copy_(&Tensor::randn([4], opts));
        });
        let x = Tensor::randn([2, 3, 8, 8], opts);
        let got = conv.forward_gain(&x, 0.5);
        let linear = conv2d_resample(&x, &(&conv.weight * conv.weight_gain()), 1, down, 1)
            + bias.reshape([1, 4, 1, 1]);
        let expected = lrelu_reference(&linear) * (std::f64::consts::SQRT_2 * 0.5);
        let d = max_abs_diff(&got, &expected);
        assert!(d < 1e-4, "down {down}: {d}");
    }
}

#[test]
fn upsample2d_by_bilinear_resizing_is_the_fir_upsampling() {
    // The bilinear shortcut against StyleGAN2's definition (zero insertion, pad [2, 1],
    // [1, 3, 3, 1] filter, gain 4), borders included, on odd and even sizes.
    tch::manual_seed(24);
    let f = normalised(&FIR_TAPS);
    for (h, w) in [(7, 6), (1, 1), (4, 9)] {
        let x = Tensor::randn([2, 3, h, w], (Kind::Float, Device::Cpu));
        let reference = upfirdn2d(&x, &f, 2, 1, [2, 1, 2, 1], 4.0);
        let got = upsample2d(&x);
        assert_eq!(got.size(), [2, 3, 2 * h, 2 * w]);
        assert!(max_abs_diff(&got, &reference) < 1e-5, "{h}x{w}");
    }
}
