//! What a training step asks of the process group: gradients averaged in flat buckets,
//! variables and optimiser state broadcast from rank 0, scalars and sample counts
//! reduced. Every function is a collective: all ranks call it at the same point with
//! variable stores of the same names and shapes.

use super::group::ProcessGroup;
use crate::batch_shard::BatchShard;
use anyhow::{ensure, Result};
use std::collections::BTreeMap;
use tch::{nn, Kind, Tensor};

/// Floats per gradient bucket: PyTorch DDP's default of 25 MiB. Large enough that the
/// paper's networks take a handful of calls, small enough that a bucket's copy is a
/// small fraction of GPU memory.
pub const BUCKET_FLOATS: i64 = 25 * 1024 * 1024 / 4;

pub struct DataParallel {
    pub group: ProcessGroup,
}

/// A store's variables in name order (a VarStore's map has a per-process order).
fn sorted(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Consecutive runs of `tensors` holding at most [`BUCKET_FLOATS`] elements each (a
/// larger tensor is a bucket alone).
fn buckets(tensors: &[Tensor]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    let mut size = 0;
    for (i, t) in tensors.iter().enumerate() {
        let n = t.numel() as i64;
        if i > start && size + n > BUCKET_FLOATS {
            out.push(start..i);
            start = i;
            size = 0;
        }
        size += n;
    }
    if start < tensors.len() {
        out.push(start..tensors.len());
    }
    out
}

impl DataParallel {
    pub fn rank(&self) -> usize {
        self.group.rank
    }

    pub fn world_size(&self) -> usize {
        self.group.world_size
    }

    /// This rank's shard of a global batch of `global` samples.
    pub fn shard(&self, global: usize) -> BatchShard {
        BatchShard::of_rank(self.rank(), self.world_size(), global)
    }

    /// `reduce` applied to `tensors` (all float32, any device) as few flat buffers: the
    /// results are written back into the tensors.
    fn reduce_flat(
        &self,
        tensors: &[Tensor],
        reduce: impl Fn(&mut Tensor) -> Result<()>,
    ) -> Result<()> {
        for range in buckets(tensors) {
            let part = &tensors[range];
            let flats: Vec<Tensor> = part
                .iter()
                .map(|t| t.detach().to_kind(Kind::Float).reshape([-1]))
                .collect();
            let mut flat = Tensor::cat(&flats, 0);
            reduce(&mut flat)?;
            let mut offset = 0;
            tch::no_grad(|| {
                for t in part {
                    let n = t.numel() as i64;
                    let values = flat.narrow(0, offset, n).view(t.size().as_slice());
                    t.shallow_clone().copy_(&values);
                    offset += n;
                }
            });
        }
        Ok(())
    }

    /// Replaces every gradient of `vs`'s trainable variables by its mean over the ranks.
    /// A variable whose gradient some rank lacks (its branch did not run there) counts
    /// zero on that rank; one that no rank has stays without, so the optimiser skips it
    /// everywhere alike.
    pub fn average_gradients(&self, vs: &nn::VarStore) -> Result<()> {
        let trainable: Vec<(String, Tensor)> = sorted(vs)
            .into_iter()
            .filter(|(_, v)| v.requires_grad())
            .collect();
        let device = vs.device();
        let defined: Vec<f32> = trainable
            .iter()
            .map(|(_, v)| f32::from(v.grad().defined()))
            .collect();
        let mut anywhere = Tensor::from_slice(&defined).to_device(device);
        self.group.all_reduce_sum(&mut anywhere)?;
        let anywhere = Vec::<f32>::try_from(&anywhere.to_device(tch::Device::Cpu))?;
        let mut grads = Vec::new();
        for ((_, var), count) in trainable.iter().zip(anywhere) {
            if count == 0.0 {
                continue;
            }
            if !var.grad().defined() {
                // A zero gradient to receive the other ranks' into.
                (var.sum(Kind::Float) * 0.0).backward();
            }
            grads.push(var.grad());
        }
        let scale = 1.0 / self.world_size() as f64;
        self.reduce_flat(&grads, |flat| {
            self.group.all_reduce_sum(flat)?;
            let _ = flat.g_mul_scalar_(scale);
            Ok(())
        })
    }

    /// Averages `vs`'s float variables that are not trained (running means such as the
    /// mapping network's w average, which each rank moves with its own shard).
    pub fn average_buffers(&self, vs: &nn::VarStore) -> Result<()> {
        let buffers: Vec<Tensor> = sorted(vs)
            .into_iter()
            .filter(|(_, v)| !v.requires_grad() && v.is_floating_point())
            .map(|(_, v)| v)
            .collect();
        let scale = 1.0 / self.world_size() as f64;
        self.reduce_flat(&buffers, |flat| {
            self.group.all_reduce_sum(flat)?;
            let _ = flat.g_mul_scalar_(scale);
            Ok(())
        })
    }

    /// Gives every rank rank 0's values of `tensors` (same names and shapes on every
    /// rank, checked through their element counts first).
    pub fn broadcast_named(&self, what: &str, tensors: &[(String, Tensor)]) -> Result<()> {
        let counts: Vec<f64> = tensors.iter().map(|(_, t)| t.numel() as f64).collect();
        let mut shape = Tensor::from_slice(&[tensors.len() as f64, counts.iter().sum::<f64>()]);
        self.group.broadcast(&mut shape, 0)?;
        let own = [tensors.len() as f64, counts.iter().sum::<f64>()];
        let root = Vec::<f64>::try_from(&shape)?;
        ensure!(
            root == own,
            "rank {}: its {what} ({} tensors, {} values) differ from rank 0's ({} tensors, {} values): every rank must run the same config",
            self.rank(),
            own[0],
            own[1],
            root[0],
            root[1]
        );
        let values: Vec<Tensor> = tensors
            .iter()
            .filter(|(_, t)| t.is_floating_point())
            .map(|(_, t)| t.shallow_clone())
            .collect();
        self.reduce_flat(&values, |flat| self.group.broadcast(flat, 0))
    }

    /// Every variable of `vs` (weights and buffers) from rank 0.
    pub fn broadcast_variables(&self, what: &str, vs: &nn::VarStore) -> Result<()> {
        self.broadcast_named(what, &sorted(vs))
    }

    /// The mean over the ranks of each value.
    pub fn average(&self, values: &[f64]) -> Result<Vec<f64>> {
        let mut t = Tensor::from_slice(values);
        self.group.all_reduce_sum(&mut t)?;
        let sum = Vec::<f64>::try_from(&t)?;
        Ok(sum
            .into_iter()
            .map(|s| s / self.world_size() as f64)
            .collect())
    }

    /// The sum over the ranks of each count.
    pub fn sum_counts(&self, counts: &[i64]) -> Result<Vec<i64>> {
        let mut t = Tensor::from_slice(counts);
        self.group.all_reduce_sum(&mut t)?;
        Ok(Vec::<i64>::try_from(&t)?)
    }

    /// Rank 0's value of `flag`.
    pub fn decided_by_rank_zero(&self, flag: bool) -> Result<bool> {
        let mut t = Tensor::from_slice(&[i64::from(flag)]);
        self.group.broadcast(&mut t, 0)?;
        Ok(t.int64_value(&[0]) != 0)
    }
}

/// Adam moments by name, as (name, tensor) pairs in name order, for broadcasting.
pub fn named_moments(
    first: &BTreeMap<String, Tensor>,
    second: &BTreeMap<String, Tensor>,
) -> Vec<(String, Tensor)> {
    first
        .iter()
        .map(|(k, v)| (format!("m.{k}"), v.shallow_clone()))
        .chain(
            second
                .iter()
                .map(|(k, v)| (format!("v.{k}"), v.shallow_clone())),
        )
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_every_tensor_once_within_the_cap() {
        let small = || Tensor::zeros([1000], (Kind::Float, tch::Device::Cpu));
        let big = Tensor::zeros([BUCKET_FLOATS + 1], (Kind::Float, tch::Device::Cpu));
        let tensors = vec![small(), small(), big, small()];
        assert_eq!(buckets(&tensors), vec![0..2, 2..3, 3..4]);
        assert!(buckets(&[]).is_empty());
    }
}
