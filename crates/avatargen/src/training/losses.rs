//! The training losses of the paper (sec. 3.4 and appendix), each a function of its own;
//! their weights live in `LossConfig`.

use tch::{Kind, Tensor};

/// Non-saturating logistic loss of the generator: softplus(−D(G(z))), mean over the batch.
pub fn generator_adversarial(fake_logits: &Tensor) -> Tensor {
    (-fake_logits).softplus().mean(fake_logits.kind())
}

/// Logistic loss of the discriminator: softplus(D(G(z))) + softplus(−D(x)).
pub fn discriminator_adversarial(real_logits: &Tensor, fake_logits: &Tensor) -> Tensor {
    fake_logits.softplus().mean(fake_logits.kind())
        + (-real_logits).softplus().mean(real_logits.kind())
}

/// R1: E‖∇ₓ D(x)‖² on real inputs (every input tensor the discriminator saw, e.g. the
/// image, its raw twin and the face crop). The gradient keeps its graph, so the penalty
/// trains the discriminator (second-order autograd). Multiply by γ/2 (and by the lazy
/// interval) outside.
pub fn r1_penalty(real_logits: &Tensor, real_inputs: &[&Tensor]) -> Tensor {
    let kind = real_logits.kind();
    let grads = Tensor::run_backward(&[real_logits.sum(kind)], real_inputs, true, true);
    let batch = real_logits.size()[0];
    grads
        .iter()
        .map(|g| {
            g.square()
                .reshape([batch, -1])
                .sum_dim_intlist(1, false, kind)
        })
        .reduce(|a, b| a + b)
        .expect("at least one input")
        .mean(kind)
}

/// Eikonal: mean (‖∇ₓ d‖ − 1)² at the samples, with the gradient kept for training.
/// `points` are the leaf tensors d was computed from (each row's d depends on its own
/// row only), in the order of d's rows.
pub fn eikonal(sdf: &Tensor, points: &[Tensor]) -> Tensor {
    if sdf.numel() == 0 || points.is_empty() {
        return Tensor::zeros([], (Kind::Float, sdf.device()));
    }
    let kind = sdf.kind();
    let leaves: Vec<&Tensor> = points.iter().collect();
    let grad = Tensor::cat(
        &Tensor::run_backward(&[sdf.sum(kind)], &leaves, true, true),
        0,
    );
    let norm = (grad.square().sum_dim_intlist(-1, false, kind) + 1e-12).sqrt();
    (norm - 1.0).square().mean(kind)
}

/// Minimal surface: mean exp(−k |d|) (k = 100 in the paper).
pub fn minimal_surface(sdf: &Tensor, sharpness: f64) -> Tensor {
    mean_or_zero(&(sdf.abs() * -sharpness).exp())
}

/// Deformation regulariser: mean ‖Δx̄‖.
pub fn deformation(delta: &Tensor) -> Tensor {
    if delta.numel() == 0 {
        return Tensor::zeros([], (Kind::Float, delta.device()));
    }
    mean_or_zero(&(delta.square().sum_dim_intlist(-1, false, delta.kind()) + 1e-12).sqrt())
}

/// Body-SDF prior: mean w(x) |d − d_o| with w = exp(−d_o²/κ), so the prior holds near
/// the body and lets go further out (hair, loose clothes).
pub fn sdf_prior(sdf: &Tensor, body_sdf: &Tensor, kappa: f64) -> Tensor {
    mean_or_zero(&(prior_weight(body_sdf, kappa) * (sdf - body_sdf).abs()))
}

/// w(x) = exp(−d_o²/κ), held constant: the prior holds near the body surface.
fn prior_weight(body_sdf: &Tensor, kappa: f64) -> Tensor {
    (-(body_sdf.detach().square() / kappa)).exp()
}

/// Body enclosure: mean w(x) max(0, d − d_o), w as in [`sdf_prior`]. A clothed surface
/// encloses the body, and for nested shapes the outer one's SDF is nowhere above the
/// inner one's, so d ≤ d_o holds wherever the garments are right; only a surface drawn
/// inside the body (a hole one can see the background through) pays. Not in the
/// paper: its prior is symmetric, so raising it to stop holes also holds the garments,
/// skirts and hair to the body.
pub fn body_enclosure(sdf: &Tensor, body_sdf: &Tensor, kappa: f64) -> Tensor {
    mean_or_zero(&(prior_weight(body_sdf, kappa) * (sdf - body_sdf).relu()))
}

/// Appearance diversity (MSGAN's mode-seeking term, restricted to the body): for each
/// pair of seeds rendered at one label, samples 2k and 2k + 1 of `images` (B, C, H, W)
/// with opacities `masks` (B, 1, H, W) and latents `z` (B, Z), the mean over pixels of
/// their absolute difference weighted by the smaller of their two opacities (held
/// constant), over the mean absolute difference of their latents, capped at `cap`; the
/// loss is minus its mean over the pairs. The weight asks for different appearances
/// where both seeds have a body, not for different silhouettes: without it the cheapest
/// way to differ is to leave the body. Seeds that render alike gain nothing; pairs that
/// differ by `cap` per unit of latent distance get no further push. An odd last sample
/// is in no pair; fewer than two samples: 0.
pub fn appearance_diversity(images: &Tensor, masks: &Tensor, z: &Tensor, cap: f64) -> Tensor {
    let pairs = images.size()[0] / 2;
    let kind = images.kind();
    if pairs == 0 {
        return Tensor::zeros([], (kind, images.device()));
    }
    let paired = |t: &Tensor| {
        let size = t.size();
        let mut shape = vec![pairs, 2];
        shape.extend_from_slice(&size[1..]);
        let t = t.narrow(0, 0, 2 * pairs).reshape(shape.as_slice());
        (t.select(1, 0), t.select(1, 1))
    };
    let (a, b) = paired(images);
    let (ma, mb) = paired(&masks.detach().to_kind(kind));
    let shared = ma.minimum(&mb);
    let image_gap = ((a - b).abs() * shared)
        .reshape([pairs, -1])
        .mean_dim(-1, false, kind);
    let (za, zb) = paired(&z.to_kind(kind));
    let latent_gap = (za - zb).abs().mean_dim(-1, false, kind);
    -(image_gap / latent_gap.clamp_min(1e-12))
        .clamp_max(cap)
        .mean(kind)
}

fn mean_or_zero(t: &Tensor) -> Tensor {
    if t.numel() == 0 {
        Tensor::zeros([], (Kind::Float, t.device()))
    } else {
        t.mean(t.kind())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn t(v: &[f64]) -> Tensor {
        Tensor::from_slice(v).to_kind(Kind::Double)
    }

    fn close(a: &Tensor, b: f64) {
        let a = a.double_value(&[]);
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    #[test]
    fn adversarial_losses_by_hand() {
        let sp = |x: f64| (1.0 + x.exp()).ln();
        close(
            &generator_adversarial(&t(&[0.5, -1.0])),
            (sp(-0.5) + sp(1.0)) / 2.0,
        );
        close(
            &discriminator_adversarial(&t(&[2.0]), &t(&[-0.3, 0.7])),
            (sp(-0.3) + sp(0.7)) / 2.0 + sp(-2.0),
        );
    }

    #[test]
    fn geometry_losses_by_hand() {
        close(
            &minimal_surface(&t(&[0.0, 0.01, -0.02]), 100.0),
            (1.0 + (-1.0f64).exp() + (-2.0f64).exp()) / 3.0,
        );
        let delta = t(&[3.0, 4.0, 0.0, 0.0, 0.0, 1.0]).view([2, 3]);
        close(&deformation(&delta), (5.0 + 1.0) / 2.0);
        let d = t(&[0.1, -0.2]);
        let d_o = t(&[0.0, -0.1]);
        let kappa = 0.01;
        let expected = (1.0 * 0.1 + (-0.01f64 / kappa).exp() * 0.1) / 2.0;
        close(&sdf_prior(&d, &d_o, kappa), expected);
    }

    #[test]
    fn body_enclosure_by_hand_and_on_nested_spheres() {
        // Only the sample whose d is above d_o pays: 0.1 − 0 at weight 1, of three.
        let kappa = 0.01;
        let d = t(&[0.1, -0.2, -0.05]).set_requires_grad(true);
        let d_o = t(&[0.0, -0.1, -0.05]);
        let loss = body_enclosure(&d, &d_o, kappa);
        close(&loss, 0.1 / 3.0);
        loss.backward();
        let grad = d.grad();
        let grads: Vec<f64> = (0..3).map(|i| grad.double_value(&[i])).collect();
        assert_eq!(
            grads,
            [1.0 / 3.0, 0.0, 0.0],
            "d's gradient where it is below d_o"
        );

        // Points along a ray through a body sphere of radius 0.3: a garment sphere of
        // 0.35 around it has d = |x| − 0.35 ≤ d_o everywhere and costs nothing; one of
        // 0.25 inside it costs w · 0.05 wherever w's weight reaches.
        let radii: Vec<f64> = (0..60).map(|i| i as f64 * 0.01).collect();
        let at = |r: f64| t(&radii.iter().map(|x| x - r).collect::<Vec<_>>());
        let body = at(0.3);
        close(&body_enclosure(&at(0.35), &body, kappa), 0.0);
        let expected = radii
            .iter()
            .map(|x| (-(x - 0.3f64).powi(2) / kappa).exp() * 0.05)
            .sum::<f64>()
            / radii.len() as f64;
        close(&body_enclosure(&at(0.25), &body, kappa), expected);
        // The symmetric prior charges both alike: it cannot tell a garment from a hole.
        close(&sdf_prior(&at(0.35), &body, kappa), expected);
    }

    #[test]
    fn appearance_diversity_by_hand() {
        // Five one-channel images of 1 x 2 pixels: pairs (0, 1) and (2, 3); 4 is alone.
        let images = t(&[0.0, 0.0, 0.2, 0.4, 0.5, 0.5, 0.5, 0.7, 9.0, 9.0]).view([5, 1, 1, 2]);
        let full = Tensor::ones([5, 1, 1, 2], (Kind::Double, Device::Cpu));
        let z = t(&[0.0, 0.0, 1.0, 1.0, 0.0, 2.0, 0.0, 0.0, 5.0, 5.0]).view([5, 2]);
        // Pair (0, 1): images (0.2 + 0.4) / 2 = 0.3 over latents 1 → 0.3;
        // pair (2, 3): (0 + 0.2) / 2 = 0.1 over (0 + 2) / 2 = 1 → 0.1.
        close(
            &appearance_diversity(&images, &full, &z, 10.0),
            -(0.3 + 0.1) / 2.0,
        );
        // The cap bounds each pair.
        close(
            &appearance_diversity(&images, &full, &z, 0.25),
            -(0.25 + 0.1) / 2.0,
        );
        // Pixels weigh by the smaller opacity of the pair: pair (0, 1) with opacities
        // (1, 0.5) and (0.25, 1) counts 0.25 · 0.2 and 0.5 · 0.4 → (0.05 + 0.2) / 2.
        let masks = t(&[1.0, 0.5, 0.25, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]).view([5, 1, 1, 2]);
        close(
            &appearance_diversity(&images, &masks, &z, 10.0),
            -(0.125 + 0.1) / 2.0,
        );
        // A silhouette difference alone (where one seed has no body) gains nothing.
        let apart = t(&[1.0, 0.0, 0.0, 1.0]).view([2, 1, 1, 2]);
        close(
            &appearance_diversity(&apart, &apart, &z.narrow(0, 0, 2), 10.0),
            0.0,
        );
        // Pairs that render alike gain nothing; one sample makes no pair.
        close(
            &appearance_diversity(
                &Tensor::zeros([4, 1, 1, 2], (Kind::Double, Device::Cpu)),
                &full.narrow(0, 0, 4),
                &z.narrow(0, 0, 4),
                1.0,
            ),
            0.0,
        );
        close(
            &appearance_diversity(
                &images.narrow(0, 0, 1),
                &full.narrow(0, 0, 1),
                &z.narrow(0, 0, 1),
                1.0,
            ),
            0.0,
        );
        // The gradient: a capped pair is pushed no further, an uncapped one apart.
        let x = images.detach().set_requires_grad(true);
        let loss = appearance_diversity(&x, &full, &z, 0.25);
        let g = Tensor::run_backward(&[&loss], &[&x], false, false).remove(0);
        assert!(g.narrow(0, 0, 2).abs().max().double_value(&[]) == 0.0);
        // d/dx of −(|x3 − x2| / 2) / 1 / 2 at the second pixel (sample 3 above sample 2;
        // equal at the first: sign 0 there).
        assert!((g.double_value(&[3, 0, 0, 1]) + 0.25).abs() < 1e-9);
        assert!((g.double_value(&[2, 0, 0, 1]) - 0.25).abs() < 1e-9);
        assert!(g.narrow(0, 4, 1).abs().max().double_value(&[]) == 0.0);
    }

    #[test]
    fn eikonal_is_zero_for_a_true_distance_and_known_otherwise() {
        let x = Tensor::from_slice(&[0.3, 0.4, 0.0, 1.0, 2.0, 2.0])
            .to_kind(Kind::Double)
            .view([2, 3])
            .set_requires_grad(true);
        let distance = (x.square().sum_dim_intlist(-1, false, Kind::Double)).sqrt() - 1.0;
        close(&eikonal(&distance, &[x.shallow_clone()]), 0.0);
        // d = 2 |x|: gradient norm 2 everywhere, penalty (2 − 1)² = 1.
        close(&eikonal(&(distance * 2.0), &[x.shallow_clone()]), 1.0);
    }

    #[test]
    fn r1_matches_finite_differences_of_a_small_discriminator() {
        tch::manual_seed(0);
        // D(x) = Σ tanh(W x) · v, a tiny network with a known input gradient.
        let w = Tensor::randn([4, 6], (Kind::Double, Device::Cpu)).set_requires_grad(true);
        let v = Tensor::randn([4], (Kind::Double, Device::Cpu));
        let d = |x: &Tensor, w: &Tensor| x.matmul(&w.transpose(0, 1)).tanh().matmul(&v);
        let x = Tensor::randn([3, 6], (Kind::Double, Device::Cpu)).set_requires_grad(true);
        let penalty = r1_penalty(&d(&x, &w), &[&x]);
        // Value by finite differences of D in x.
        let eps = 1e-6;
        let mut expected = 0.0;
        for b in 0..3 {
            for i in 0..6 {
                let bump = |s: f64| {
                    let xs = x.detach().copy();
                    let _ = xs.get(b).get(i).f_add_scalar_(s * eps).unwrap();
                    d(&xs, &w.detach()).get(b).double_value(&[])
                };
                let g = (bump(1.0) - bump(-1.0)) / (2.0 * eps);
                expected += g * g;
            }
        }
        expected /= 3.0;
        assert!((penalty.double_value(&[]) - expected).abs() < 1e-6 * (1.0 + expected));
        // Its gradient with respect to the weights, against finite differences of R1.
        let grad = Tensor::run_backward(&[&penalty], &[&w], false, false).remove(0);
        for (r, c) in [(0, 0), (2, 3), (3, 5)] {
            let at = |s: f64| {
                let ws = w.detach().copy();
                let _ = ws.get(r).get(c).f_add_scalar_(s * 1e-5).unwrap();
                let xs = x.detach().set_requires_grad(true);
                r1_penalty(&d(&xs, &ws), &[&xs]).double_value(&[])
            };
            let numeric = (at(1.0) - at(-1.0)) / 2e-5;
            let analytic = grad.double_value(&[r, c]);
            assert!(
                (numeric - analytic).abs() < 1e-5 * (1.0 + numeric.abs()),
                "{numeric} vs {analytic}"
            );
        }
    }
}
