//! The part of a global batch this process computes, for random draws that must not
//! depend on how the batch is split.
//!
//! Data-parallel training runs rank r on samples [r·B, (r+1)·B) of each global batch.
//! Every per-sample random draw of a training step (latents, the conditioning swap,
//! synthesis and super-resolution noise, ray jitter) is made for the whole global
//! batch from the step's seeded stream and narrowed to the shard. So sample j gets the
//! same numbers whatever the world size: ranks draw different numbers (those of their
//! own samples), the run is reproducible, and 2 ranks of batch B train as 1 process of
//! batch 2B does — which is also what lets a run resume on another number of ranks.
//!
//! The shard is a thread-local set around one step by [`with_shard`]: the draws sit
//! deep inside the networks, and a training step runs on one thread. The draws come from
//! the thread's seeded stream ([`crate::random_stream`]).

use std::cell::Cell;
use tch::{Kind, Tensor};

/// This process's rows `[offset, offset + local)` of a batch of `global` rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchShard {
    pub offset: i64,
    pub local: i64,
    pub global: i64,
}

impl BatchShard {
    /// Shard `rank` of `world` equal shards of a batch of `global` rows.
    pub fn of_rank(rank: usize, world: usize, global: usize) -> BatchShard {
        let local = (global / world) as i64;
        BatchShard {
            offset: rank as i64 * local,
            local,
            global: global as i64,
        }
    }
}

thread_local! {
    static CURRENT: Cell<Option<BatchShard>> = const { Cell::new(None) };
}

/// Runs `body` with `shard` as this thread's shard (None: the batch is whole), and puts
/// the previous one back afterwards.
pub fn with_shard<R>(shard: Option<BatchShard>, body: impl FnOnce() -> R) -> R {
    struct Restore(Option<BatchShard>);
    impl Drop for Restore {
        fn drop(&mut self) {
            CURRENT.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(CURRENT.with(|c| c.replace(shard)));
    body()
}

/// The shard in force for a batch of `local` rows: None when the batch is whole or the
/// call is not about the sharded batch (another row count).
pub fn current(local: i64) -> Option<BatchShard> {
    CURRENT
        .with(|c| c.get())
        .filter(|s| s.local == local && s.global != s.local)
}

/// Which distribution a draw takes.
#[derive(Debug, Clone, Copy)]
pub enum Draw {
    /// U[0, 1).
    Uniform,
    /// N(0, 1).
    Normal,
}

fn draw(shape: &[i64], distribution: Draw, options: (Kind, tch::Device)) -> Tensor {
    match distribution {
        Draw::Uniform => crate::random_stream::rand(shape, options),
        Draw::Normal => crate::random_stream::randn(shape, options),
    }
}

/// A random tensor of shape `[rows, rest...]` whose rows are this shard's rows of the
/// draw the whole batch would make.
pub fn batch_random(
    rows: i64,
    rest: &[i64],
    distribution: Draw,
    options: (Kind, tch::Device),
) -> Tensor {
    match current(rows) {
        None => draw(&[&[rows], rest].concat(), distribution, options),
        Some(s) => {
            draw(&[&[s.global], rest].concat(), distribution, options).narrow(0, s.offset, rows)
        }
    }
}

/// For draws made one sample at a time (the renderer's ray jitter, sample by sample):
/// how many samples of the whole batch come before this shard's and after it, whose
/// draws this process makes and drops to keep the stream where the whole batch has it.
pub fn samples_around(rows: i64) -> (i64, i64) {
    match current(rows) {
        None => (0, 0),
        Some(s) => (s.offset, s.global - s.offset - s.local),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn a_shards_draw_is_its_rows_of_the_whole_batch_draw() {
        let options = (Kind::Float, Device::Cpu);
        let (whole, after_whole) = crate::random_stream::with_stream(11, || {
            let whole = batch_random(6, &[3, 2], Draw::Normal, options);
            (whole, crate::random_stream::rand(&[4], options))
        });
        for rank in 0..3 {
            let shard = BatchShard::of_rank(rank, 3, 6);
            let (part, after) = crate::random_stream::with_stream(11, || {
                let part = with_shard(Some(shard), || {
                    batch_random(2, &[3, 2], Draw::Normal, options)
                });
                (part, crate::random_stream::rand(&[4], options))
            });
            assert!(
                part.equal(&whole.narrow(0, 2 * rank as i64, 2)),
                "rank {rank}"
            );
            // The stream goes on where the whole batch's left it.
            assert!(after.equal(&after_whole));
        }
        // Another row count is not the sharded batch, and the shard is gone after.
        let shard = BatchShard::of_rank(1, 3, 6);
        with_shard(Some(shard), || {
            assert_eq!(current(5), None);
            assert_eq!(samples_around(2), (2, 2));
        });
        assert_eq!(current(2), None);
    }
}
