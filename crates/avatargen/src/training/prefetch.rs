//! Posing ahead, as a data loader decodes ahead: the CPU work of a step's bodies
//! (the body model's forward pass, the posed bodies' k-d trees and BVHs, the device
//! backend's signed-distance grids, the real labels' head joints) done on a thread of
//! its own for the next batch while the current step runs.
//!
//! Only pure work moves: nothing here draws from libtorch's random generator (it is
//! global, and a step's draws must keep their order), so a step that takes prepared
//! bodies computes bit for bit what it would have computed posing them itself. The
//! thread poses with a [`Poser`], copies of the context's tensors (tensors are `Send`,
//! not `Sync`), through the same operations as [`PosedBodies::new`].

use crate::discriminator::head_joints;
use crate::model::body_context::{PosedBodies, Poser};
use crate::model::device_geometry::GridSpec;
use anyhow::{anyhow, Context, Result};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, sync_channel, Receiver, Sender, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tch::{Device, Kind, Tensor};

/// What a step needs prepared for its batch, fixed by the trainer's config when the
/// batch is handed over.
#[derive(Debug)]
pub struct PrepareSpec {
    /// The training device: the step's bodies and the grids live there.
    pub device: Device,
    /// Which of the batch's labels the fakes take (`phases::fake_label_index`); None:
    /// each its own.
    pub fake_index: Option<Tensor>,
    /// The device backend's ray box margin and grid, when the step renders with it.
    pub device_geometry: Option<(f32, GridSpec)>,
}

/// One step's bodies, prepared.
pub struct PreparedBodies {
    /// The fakes' bodies posed (with their device geometry when the spec asked for it).
    pub posed: PosedBodies,
    /// Head joints of the real labels (B, 3), before projection.
    pub heads: Tensor,
    /// What the preparation took on its thread.
    pub elapsed: Duration,
}

/// Counters of a [`BodyPrefetch`], for benchmarks and tests.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct PrefetchStats {
    /// Steps that took prepared bodies.
    pub taken: u64,
    /// Steps whose batch was not the one prepared next (it was dropped; they posed
    /// their own).
    pub missed: u64,
    /// Time the preparations took on their thread, over the steps that took them.
    pub background: Duration,
    /// Time those steps waited for their preparation: the posing left on the critical
    /// path.
    pub waited: Duration,
}

struct Pending {
    /// The batch's body labels as handed over: a step takes the preparation only for
    /// exactly these.
    key: Tensor,
    result: Receiver<Result<PreparedBodies>>,
}

/// One batch for the posing thread.
struct Job {
    bodies: Tensor,
    spec: PrepareSpec,
    result: SyncSender<Result<PreparedBodies>>,
}

/// Prepares the bodies of batches handed over with [`BodyPrefetch::submit`], in order,
/// on a thread that owns the [`Poser`]; each preparation's parallel loops run in a rayon
/// pool of its own, since in the global pool they would queue behind the step's (and the
/// step's behind them).
pub struct BodyPrefetch {
    jobs: Option<Sender<Job>>,
    /// Set when the prefetcher goes: batches still queued are not prepared.
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    pending: VecDeque<Pending>,
    stats: PrefetchStats,
}

impl BodyPrefetch {
    /// A prefetcher posing with `poser` on one core less than the machine has (the step
    /// keeps one), at least one.
    pub fn new(poser: Poser) -> Result<Self> {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        // libtorch's intra-op thread count is per thread under OpenMP: the posing
        // threads take the step's, so that their operations split their work as the
        // step's own posing would. (Only when it differs: libtorch's native thread pool,
        // where the count is global, refuses to change it once used.)
        let torch_threads = tch::get_num_threads();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cores.saturating_sub(1).max(1))
            .thread_name(|i| format!("avatargen-posing-{i}"))
            .start_handler(move |_| {
                if tch::get_num_threads() != torch_threads {
                    tch::set_num_threads(torch_threads);
                }
            })
            .build()
            .context("cannot start the posing threads")?;
        let (jobs, queue) = channel::<Job>();
        let stop = Arc::new(AtomicBool::new(false));
        let stopped = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("avatargen-posing".into())
            .spawn(move || {
                let mut poser = Some(poser);
                for job in queue {
                    if stopped.load(Ordering::Relaxed) {
                        break;
                    }
                    let Some(owned) = poser.take() else { break };
                    // The poser travels into the pool and back: it is not `Sync`, so the
                    // pool cannot borrow it.
                    let (owned, prepared) = pool.install(move || {
                        let started = Instant::now();
                        let prepared =
                            prepare(&owned, &job.bodies, job.spec).map(|(posed, heads)| {
                                PreparedBodies {
                                    posed,
                                    heads,
                                    elapsed: started.elapsed(),
                                }
                            });
                        (owned, prepared)
                    });
                    poser = Some(owned);
                    // The taker may have gone (a run that stopped): nothing to hand over.
                    let _ = job.result.send(prepared);
                }
            })
            .context("cannot start the posing thread")?;
        Ok(BodyPrefetch {
            jobs: Some(jobs),
            stop,
            thread: Some(thread),
            pending: VecDeque::new(),
            stats: PrefetchStats::default(),
        })
    }

    /// Starts preparing the bodies of a batch with body labels `bodies` (B, 86), for a
    /// later step that [`Self::take`]s them.
    pub fn submit(&mut self, bodies: &Tensor, spec: PrepareSpec) -> Result<()> {
        let (sender, result) = sync_channel(1);
        let job = Job {
            // A copy of its own for the thread: the caller keeps `bodies`.
            bodies: bodies.copy(),
            spec,
            result: sender,
        };
        self.jobs
            .as_ref()
            .and_then(|jobs| jobs.send(job).ok())
            .ok_or_else(|| anyhow!("the posing thread stopped"))?;
        self.pending.push_back(Pending {
            key: bodies.shallow_clone(),
            result,
        });
        Ok(())
    }

    /// The preparation of the batch handed over first, waiting for it, if its body
    /// labels are `bodies`; otherwise None (the preparation is dropped and the step
    /// poses its own). A preparation that failed gives its error, as posing in the step
    /// would have.
    pub fn take(&mut self, bodies: &Tensor) -> Result<Option<PreparedBodies>> {
        let Some(pending) = self.pending.pop_front() else {
            return Ok(None);
        };
        let same = pending.key.size() == bodies.size()
            && pending.key.kind() == bodies.kind()
            && pending.key.device() == bodies.device()
            && pending.key.equal(bodies);
        if !same {
            self.stats.missed += 1;
            return Ok(None);
        }
        let started = Instant::now();
        let prepared = pending
            .result
            .recv()
            .map_err(|_| anyhow!("the posing thread stopped"))??;
        self.stats.waited += started.elapsed();
        self.stats.background += prepared.elapsed;
        self.stats.taken += 1;
        Ok(Some(prepared))
    }

    /// Batches handed over and not yet taken.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    pub fn stats(&self) -> PrefetchStats {
        self.stats
    }
}

impl Drop for BodyPrefetch {
    /// Waits for the preparation under way (at most one batch's posing): a thread left
    /// running libtorch operations while the process exits could crash it.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.pending.clear();
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The work itself, the same operations the step runs when it poses its own bodies
/// (`Trainer::step_batch`, `Generator::forward`, the renderer's device geometry).
fn prepare(poser: &Poser, bodies: &Tensor, spec: PrepareSpec) -> Result<(PosedBodies, Tensor)> {
    let bodies = bodies.to_device(spec.device).to_kind(Kind::Float);
    let heads = head_joints(poser.model(), &bodies);
    let fakes = match &spec.fake_index {
        Some(index) => bodies.index_select(0, index),
        None => bodies,
    };
    let mut posed = poser.pose(&fakes)?;
    if let Some((margin, grid)) = spec.device_geometry {
        posed.prepare_device_bodies(margin, &grid, spec.device)?;
    }
    Ok((posed, heads))
}
