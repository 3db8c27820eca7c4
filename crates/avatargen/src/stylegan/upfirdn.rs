//! FIR resampling: upsample by zero insertion, pad, filter, downsample (StyleGAN2's
//! `upfirdn2d`), and the convolution-with-resampling every StyleGAN2 layer goes through.
//!
//! Filters are 1-D and applied separably along x then y. The padding convention is
//! StyleGAN2's: `pad = [x0, x1, y0, y1]` is added (negative: cropped) after zero
//! insertion and before filtering, so an input of size `h` gives
//! `(h * up + y0 + y1 - taps) / down + 1` rows.
//!
//! # Memory layout and precision
//!
//! Everything here keeps its input channels-last ("NHWC strides on an NCHW shape", what
//! PyTorch's `channels_last` memory format is): oneDNN's convolutions run 1.3x faster on
//! it in float32, its depthwise FIR filters 3x faster, and in bfloat16 (AMX) a 3x3
//! convolution 4-5x faster than float32 NCHW (measured on the 2-core Xeon with AMX the
//! tests run on). Weights and filter taps are cast to the activations' kind, so a block
//! runs in bfloat16 by casting only its input ([`block_input`]).

use tch::{Kind, Tensor};

/// `x` (N, C, H, W) with channels-last strides (a copy unless it already has them);
/// other ranks are returned as they are.
pub fn channels_last(x: &Tensor) -> Tensor {
    if is_channels_last(x) {
        return x.shallow_clone();
    }
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// True for a 4-D tensor with exactly the dense channels-last strides
/// (H W C, 1, W C, C). Strict even for sizes of one, where PyTorch would accept any
/// stride: oneDNN does not, and a one-sample tensor whose batch stride is C (what a
/// reshape leaves) runs its convolutions 5-7x slower than the same data restrided.
/// Other ranks count as laid out.
pub fn is_channels_last(x: &Tensor) -> bool {
    let Ok((_, c, h, w)) = x.size4() else {
        return true;
    };
    x.stride() == [h * w * c, 1, w * c, c]
}

/// `x` as a block computing in `kind` takes its input: cast, then channels-last (each a
/// no-op when it already holds).
pub fn block_input(x: &Tensor, kind: Kind) -> Tensor {
    channels_last(&cast(x, kind))
}

/// `x` cast to `kind` (no copy when it already has it).
pub fn cast(x: &Tensor, kind: Kind) -> Tensor {
    if x.kind() == kind {
        x.shallow_clone()
    } else {
        x.to_kind(kind)
    }
}

/// The binomial filter StyleGAN2 uses for every resampling step (unnormalised).
pub const FIR_TAPS: [f64; 4] = [1.0, 3.0, 3.0, 1.0];

/// `taps` scaled to sum to one, so filtering preserves the mean of a constant image.
pub fn normalised(taps: &[f64]) -> Vec<f64> {
    let sum: f64 = taps.iter().sum();
    taps.iter().map(|t| t / sum).collect()
}

/// StyleGAN2's upfirdn2d on an NCHW tensor with a separable 1-D filter `f` (used as
/// given: it is not normalised here). The filter is convolved (not correlated), which
/// only matters for asymmetric filters. `gain` scales the 2-D result (each axis takes
/// its square root).
pub fn upfirdn2d(x: &Tensor, f: &[f64], up: i64, down: i64, pad: [i64; 4], gain: f64) -> Tensor {
    upfirdn2d_bias(x, f, up, down, pad, gain, None)
}

/// [`upfirdn2d`] plus a per-channel `bias` (C,) added to the result, fused into the last
/// filter pass instead of a pass of its own.
pub fn upfirdn2d_bias(
    x: &Tensor,
    f: &[f64],
    up: i64,
    down: i64,
    pad: [i64; 4],
    gain: f64,
    bias: Option<&Tensor>,
) -> Tensor {
    assert!(up >= 1 && down >= 1, "upfirdn2d: up and down must be >= 1");
    assert!(!f.is_empty(), "upfirdn2d: empty filter");
    let (n, c, h, w) = x.size4().expect("upfirdn2d expects an NCHW tensor");
    let (kind, device) = (x.kind(), x.device());
    let x = channels_last(x);
    // Zero insertion through a reshape keeps the graph cheap and twice differentiable;
    // done on the NHWC view so the result is channels-last without another copy.
    let mut y = if up > 1 {
        x.permute([0, 2, 3, 1])
            .reshape([n, h, 1, w, 1, c])
            .constant_pad_nd([0, 0, 0, up - 1, 0, 0, 0, up - 1])
            .reshape([n, h * up, w * up, c])
            .permute([0, 3, 1, 2])
    } else {
        x
    };
    // Equal non-negative pads on both sides of an axis are the convolution's own
    // padding (no pass of their own); any other pad is applied first, negative ones
    // cropping, as in StyleGAN2.
    let symmetric = |a: i64, b: i64| a == b && a >= 0;
    let (conv_pad_x, conv_pad_y) = (
        if symmetric(pad[0], pad[1]) { pad[0] } else { 0 },
        if symmetric(pad[2], pad[3]) { pad[2] } else { 0 },
    );
    let rest = [
        pad[0] - conv_pad_x,
        pad[1] - conv_pad_x,
        pad[2] - conv_pad_y,
        pad[3] - conv_pad_y,
    ];
    if rest != [0; 4] {
        y = y.constant_pad_nd(rest);
    }
    let k = f.len() as i64;
    let axis_gain = gain.sqrt();
    // Reversed taps turn torch's correlation into a convolution.
    let taps: Vec<f32> = f.iter().rev().map(|t| (t * axis_gain) as f32).collect();
    let taps = Tensor::from_slice(&taps).to_kind(kind).to_device(device);
    // Depthwise (groups = C) rather than channels folded into the batch: the depthwise
    // kernels are several times faster on CPU for these thin filters.
    let fx = taps
        .reshape([1, 1, 1, k])
        .expand([c, 1, 1, k], false)
        .contiguous();
    let fy = taps
        .reshape([1, 1, k, 1])
        .expand([c, 1, k, 1], false)
        .contiguous();
    y = y.conv2d(&fx, None::<Tensor>, [1, down], [0, conv_pad_x], [1, 1], c);
    let bias = bias.map(|b| cast(b, kind));
    y.conv2d(&fy, bias.as_ref(), [down, 1], [conv_pad_y, 0], [1, 1], c)
}

/// Doubles the resolution with the normalised [1,3,3,1] filter (gain 4 restores the
/// energy the zero insertion removes): StyleGAN2's `upsample2d`, exactly.
///
/// That filter after zero insertion weighs each output pixel 3/4 to its nearer input
/// pixel and 1/4 to the next one, which is bilinear interpolation at half-pixel centres.
/// Bilinear resizing of the input with one zero pixel around it, cropped, therefore
/// gives the same values without the 4x zero-inserted tensor or the pad at full size:
/// 5x faster on a 96-channel 128² skip image.
pub fn upsample2d(x: &Tensor) -> Tensor {
    let (_, _, h, w) = x.size4().expect("upsample2d expects an NCHW tensor");
    let padded = channels_last(x).constant_pad_nd([1, 1, 1, 1]);
    padded
        .upsample_bilinear2d([2 * (h + 2), 2 * (w + 2)], false, None, None)
        .narrow(2, 2, 2 * h)
        .narrow(3, 2, 2 * w)
}

/// Halves the resolution with the normalised [1,3,3,1] filter.
pub fn downsample2d(x: &Tensor) -> Tensor {
    let f = normalised(&FIR_TAPS);
    let k = f.len() as i64;
    let (p0, p1) = ((k - 2 + 1) / 2, (k - 2) / 2);
    upfirdn2d(x, &f, 1, 2, [p0, p1, p0, p1], 1.0)
}

/// 2-D convolution of `x` with `w` (O, I/groups, k, k), with optional FIR up- or
/// downsampling by 2, keeping "same" resolution semantics (out = in * up / down).
///
/// Upsampling is StyleGAN2's: a stride-2 transposed convolution followed by the FIR
/// filter, which is cheaper than zero insertion plus a full convolution and avoids the
/// checkerboard a bare transposed convolution leaves. Downsampling filters first, then
/// convolves with stride 2. 1x1 kernels resample on the cheaper side of the convolution.
pub fn conv2d_resample(x: &Tensor, w: &Tensor, up: i64, down: i64, groups: i64) -> Tensor {
    conv2d_resample_bias(x, w, None, up, down, groups)
}

/// [`conv2d_resample`] plus a per-output-channel `bias` (O,), added inside the last
/// convolution or filter pass (the same result as adding it afterwards, one pass fewer).
pub fn conv2d_resample_bias(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    up: i64,
    down: i64,
    groups: i64,
) -> Tensor {
    assert!(
        up == 1 || down == 1,
        "conv2d_resample: up and down together are not used"
    );
    let (out_ch, in_per_group, kh, kw) = w.size4().expect("conv2d_resample: OIHW weight");
    let x = &channels_last(x);
    let w = &cast(w, x.kind());
    assert_eq!(kh, kw, "conv2d_resample: square kernels only");
    let k = kw;
    let padding = k / 2;
    let f = normalised(&FIR_TAPS);
    let fw = f.len() as i64;
    let (mut p0, mut p1) = (padding, padding);
    if up > 1 {
        p0 += (fw + up - 1) / 2;
        p1 += (fw - up) / 2;
    }
    if down > 1 {
        p0 += (fw - down + 1) / 2;
        p1 += (fw - down) / 2;
    }
    let bias = bias.map(|b| cast(b, x.kind()));
    let conv = |x: &Tensor, stride: i64, pad: i64, bias: Option<&Tensor>| {
        x.conv2d(w, bias, [stride, stride], [pad, pad], [1, 1], groups)
    };

    if up == 1 && down == 1 {
        return conv(x, 1, padding, bias.as_ref());
    }
    if k == 1 && down > 1 {
        let x = upfirdn2d(x, &f, 1, down, [p0, p1, p0, p1], 1.0);
        return conv(&x, 1, 0, bias.as_ref());
    }
    if k == 1 && up > 1 {
        let x = conv(x, 1, 0, None);
        let gain = (up * up) as f64;
        return upfirdn2d_bias(&x, &f, up, 1, [p0, p1, p0, p1], gain, bias.as_ref());
    }
    if down > 1 {
        let x = upfirdn2d(x, &f, 1, 1, [p0, p1, p0, p1], 1.0);
        return conv(&x, down, 0, bias.as_ref());
    }
    // Transposed convolution takes (I, O/groups, k, k) per group.
    let wt = if groups == 1 {
        w.transpose(0, 1)
    } else {
        w.reshape([groups, out_ch / groups, in_per_group, k, k])
            .transpose(1, 2)
            .reshape([groups * in_per_group, out_ch / groups, k, k])
    };
    let p0 = p0 - (k - 1);
    let p1 = p1 - (k - up);
    let pt = (-p0).min(-p1).max(0);
    let x = x.conv_transpose2d(
        &wt,
        None::<Tensor>,
        [up, up],
        [pt, pt],
        [0, 0],
        groups,
        [1, 1],
    );
    upfirdn2d_bias(
        &x,
        &f,
        1,
        1,
        [p0 + pt, p1 + pt, p0 + pt, p1 + pt],
        (up * up) as f64,
        bias.as_ref(),
    )
}

/// The taps of a Gaussian of standard deviation `sigma` pixels out to ⌊3σ⌋ on each
/// side, summing to one; a single tap of 1 (the identity) when that radius is 0.
pub fn gaussian_taps(sigma: f64) -> Vec<f64> {
    let radius = if sigma.is_finite() && sigma > 0.0 {
        (3.0 * sigma).floor() as i64
    } else {
        0
    };
    if radius == 0 {
        return vec![1.0];
    }
    let taps: Vec<f64> = (-radius..=radius)
        .map(|x| (-(x as f64).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    normalised(&taps)
}

/// `x` (NCHW) blurred along both axes by a Gaussian of standard deviation `sigma`
/// pixels, its edges reflected so that a uniform background stays uniform up to the
/// border. The radius is capped below the image's size (a reflection needs it).
/// Differentiable twice, as R1 through it needs.
pub fn gaussian_blur(x: &Tensor, sigma: f64) -> Tensor {
    let (_, _, h, w) = x.size4().expect("gaussian_blur expects an NCHW tensor");
    let mut taps = gaussian_taps(sigma);
    let cap = (h.min(w) - 1).max(0) as usize;
    if taps.len() / 2 > cap {
        let cut = taps.len() / 2 - cap;
        taps = normalised(&taps[cut..taps.len() - cut]);
    }
    let radius = (taps.len() / 2) as i64;
    if radius == 0 {
        return x.shallow_clone();
    }
    let padded = x.reflection_pad2d([radius, radius, radius, radius]);
    upfirdn2d(&padded, &taps, 1, 1, [0; 4], 1.0)
}

/// Bilinear resize (half-pixel centres) that low-pass filters when it shrinks, like
/// `F.interpolate(..., mode="bilinear", antialias=True)`; identity when sizes match.
pub fn resize_bilinear_aa(x: &Tensor, size: i64) -> Tensor {
    let (_, _, h, w) = x.size4().expect("resize expects an NCHW tensor");
    if h == size && w == size {
        return x.shallow_clone();
    }
    x.internal_upsample_bilinear2d_aa([size, size], false, None, None)
}
