//! Adam with its state in plain named tensors, so checkpoints carry it and a resumed run
//! continues exactly (tch's optimiser keeps its state out of reach).

use std::collections::BTreeMap;
use tch::{nn, Tensor};

#[derive(Debug)]
pub struct Adam {
    pub learning_rate: f64,
    pub betas: [f64; 2],
    pub epsilon: f64,
    pub step: i64,
    /// First and second moments by variable name.
    pub first: BTreeMap<String, Tensor>,
    pub second: BTreeMap<String, Tensor>,
}

impl Adam {
    pub fn new(learning_rate: f64, betas: [f64; 2]) -> Self {
        Adam {
            learning_rate,
            betas,
            epsilon: 1e-8,
            step: 0,
            first: BTreeMap::new(),
            second: BTreeMap::new(),
        }
    }

    /// One update of every trainable variable of `vs` that has a gradient.
    pub fn update(&mut self, vs: &nn::VarStore) {
        self.step += 1;
        let [b1, b2] = self.betas;
        let correction1 = 1.0 - b1.powi(self.step as i32);
        let correction2 = 1.0 - b2.powi(self.step as i32);
        tch::no_grad(|| {
            for (name, mut var) in vs.variables() {
                if !var.requires_grad() {
                    continue;
                }
                let grad = var.grad();
                if !grad.defined() {
                    continue;
                }
                let m = self
                    .first
                    .entry(name.clone())
                    .or_insert_with(|| var.zeros_like());
                let v = self.second.entry(name).or_insert_with(|| var.zeros_like());
                let _ = m.g_mul_scalar_(b1).g_add_(&(&grad * (1.0 - b1)));
                let _ = v.g_mul_scalar_(b2).g_add_(&(grad.square() * (1.0 - b2)));
                let step = (&*m / correction1) / ((&*v / correction2).sqrt() + self.epsilon);
                let _ = var.g_sub_(&(step * self.learning_rate));
            }
        });
    }

    /// The state as named tensors under `prefix`, for checkpoints.
    pub fn state(&self, prefix: &str) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (name, t) in &self.first {
            out.insert(format!("{prefix}.m.{name}"), t.shallow_clone());
        }
        for (name, t) in &self.second {
            out.insert(format!("{prefix}.v.{name}"), t.shallow_clone());
        }
        out
    }

    /// Restores moments saved by [`Adam::state`] (the step count travels separately).
    pub fn restore(
        &mut self,
        prefix: &str,
        tensors: &BTreeMap<String, Tensor>,
        device: tch::Device,
    ) {
        let lead_m = format!("{prefix}.m.");
        let lead_v = format!("{prefix}.v.");
        for (name, t) in tensors {
            if let Some(rest) = name.strip_prefix(&lead_m) {
                self.first.insert(rest.to_string(), t.to_device(device));
            } else if let Some(rest) = name.strip_prefix(&lead_v) {
                self.second.insert(rest.to_string(), t.to_device(device));
            }
        }
    }
}

/// Clears the gradients of every variable of `vs`.
pub fn zero_grad(vs: &nn::VarStore) {
    for (_, mut t) in vs.variables() {
        t.zero_grad();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn first_step_moves_each_weight_by_the_learning_rate() {
        // With bias correction, Adam's first step is lr * sign(grad) (up to ε).
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[3], nn::Init::Const(1.0));
        let loss = (&w * Tensor::from_slice(&[2.0f32, -3.0, 0.5])).sum(Kind::Float);
        loss.backward();
        let mut adam = Adam::new(0.1, [0.0, 0.99]);
        adam.update(&vs);
        let got = Vec::<f32>::try_from(&w.detach()).unwrap();
        for (g, e) in got.iter().zip([0.9f32, 1.1, 0.9]) {
            assert!((g - e).abs() < 1e-5, "{got:?}");
        }
    }
}
