//! A c10d process group (TCPStore rendezvous + ProcessGroupGloo or ProcessGroupNCCL)
//! behind a safe interface: every call returns an error naming the operation and, when
//! a peer is to blame, the rank that stopped taking part.

use super::ffi;
use anyhow::{bail, Result};
use std::cell::Cell;
use std::ffi::{c_char, c_void, CStr, CString};
use std::time::Duration;
use tch::{Device, Tensor};

/// Room for c10d's error messages (they carry a C++ backtrace; the first lines matter).
const ERROR_CAPACITY: usize = 4096;

/// How often each rank's shim raises its heartbeat counter in the store.
const HEARTBEAT: Duration = Duration::from_millis(500);

/// How long a failed collective watches the other ranks' heartbeats before naming those
/// whose counter stood still: several beats, so that a rank slowed by a loaded machine
/// is not mistaken for a stopped one. Also the longest each of its reads of the store
/// waits: a store that does not answer in that time is served by a stopped rank 0.
const HEARTBEAT_WATCH: Duration = Duration::from_millis(2500);

/// Which c10d backend carries the collectives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// CPUs (and CUDA tensors copied through the host when NCCL is not built in).
    Gloo,
    /// CUDA tensors, GPU to GPU.
    Nccl,
}

impl Backend {
    fn name(self) -> &'static str {
        match self {
            Backend::Gloo => "gloo",
            Backend::Nccl => "nccl",
        }
    }

    /// NCCL for CUDA training when this build has it, Gloo otherwise.
    pub fn for_device(device: Device) -> Backend {
        if device.is_cuda() && nccl_available() {
            Backend::Nccl
        } else {
            Backend::Gloo
        }
    }
}

/// Whether the shim was compiled with ProcessGroupNCCL.
pub fn nccl_available() -> bool {
    // SAFETY: a constant function of the shim, no arguments.
    unsafe { ffi::avatargen_pg_has_nccl() != 0 }
}

/// Why NCCL is or is not in this build (from the build script).
pub fn nccl_build() -> &'static str {
    env!("AVATARGEN_NCCL_BUILD")
}

/// Where and how a group meets.
#[derive(Debug, Clone)]
pub struct Rendezvous {
    pub master_addr: String,
    pub master_port: u16,
    pub rank: usize,
    pub world_size: usize,
    /// The longest any rendezvous or collective may wait for the other ranks.
    pub timeout: Duration,
}

pub struct ProcessGroup {
    raw: *mut c_void,
    pub rank: usize,
    pub world_size: usize,
    pub backend: Backend,
    /// The device whose tensors the backend reduces (a CUDA device for NCCL).
    pub device: Device,
    pub timeout: Duration,
    /// Collectives this rank has entered, and the training step it is on: published in
    /// the job's store before each collective, so that when one fails the ranks that
    /// stopped advancing (died or hang) can be named.
    collectives: Cell<u64>,
    step: Cell<u64>,
    /// How the job's store has answered this rank's reads: once a read has failed or gone
    /// unanswered, a failure's diagnosis stops asking.
    store: Cell<StoreState>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StoreState {
    Answering,
    /// A read failed: the store is gone (its server, rank 0, ended).
    Gone,
    /// A read went unanswered within [`HEARTBEAT_WATCH`]: the store's server, rank 0, is
    /// stopped or frozen (a rank 0 that died would have closed it).
    Silent,
}

/// First line of a c10d message: the rest is a C++ backtrace.
fn first_lines(message: &str) -> String {
    let kept: Vec<&str> = message
        .lines()
        .take_while(|l| !l.starts_with("Exception raised from"))
        .take(4)
        .collect();
    kept.join(" ").trim().to_string()
}

fn message_of(buffer: &[c_char]) -> String {
    // SAFETY: the shim always NUL-terminates within the capacity it was given, and the
    // buffer starts zeroed.
    let text = unsafe { CStr::from_ptr(buffer.as_ptr()) };
    first_lines(&text.to_string_lossy())
}

impl ProcessGroup {
    /// Joins the group of ranks training on `device` (NCCL for CUDA devices when built
    /// in, Gloo otherwise): every rank blocks here until all `world_size` have arrived
    /// or the timeout passes.
    pub fn new(device: Device, at: &Rendezvous) -> Result<Self> {
        Self::with_backend(Backend::for_device(device), device, at)
    }

    /// [`ProcessGroup::new`] with the backend chosen by the caller.
    pub fn with_backend(backend: Backend, device: Device, at: &Rendezvous) -> Result<Self> {
        if backend == Backend::Nccl && !nccl_available() {
            bail!(
                "NCCL was asked for but this build has none: {}",
                nccl_build()
            );
        }
        let name = CString::new(backend.name())?;
        let master = CString::new(at.master_addr.as_str())?;
        let mut error = vec![0 as c_char; ERROR_CAPACITY];
        // SAFETY: the strings outlive the call; `error` has the capacity passed.
        let raw = unsafe {
            ffi::avatargen_pg_create(
                name.as_ptr(),
                master.as_ptr(),
                at.master_port as i32,
                at.rank as i32,
                at.world_size as i32,
                at.timeout.as_millis() as i64,
                HEARTBEAT.as_millis() as i64,
                error.as_mut_ptr(),
                ERROR_CAPACITY,
            )
        };
        if raw.is_null() {
            bail!(
                "rank {}: cannot join the {} process group of {} ranks at {}:{} within {} s: {}",
                at.rank,
                backend.name(),
                at.world_size,
                at.master_addr,
                at.master_port,
                at.timeout.as_secs(),
                message_of(&error)
            );
        }
        Ok(ProcessGroup {
            raw,
            rank: at.rank,
            world_size: at.world_size,
            backend,
            device,
            timeout: at.timeout,
            collectives: Cell::new(0),
            step: Cell::new(0),
            store: Cell::new(StoreState::Answering),
        })
    }

    /// Runs a collective on `tensor` in place: through the host when Gloo meets a CUDA
    /// tensor (Gloo's CUDA paths are not relied on), through the GPU when NCCL meets a
    /// host one (the small scalars and counts of a step).
    fn collective(
        &self,
        what: &str,
        tensor: &mut Tensor,
        call: impl Fn(*mut c_void, *mut torch_sys::C_tensor, *mut c_char) -> i32,
    ) -> Result<()> {
        self.enter(what)?;
        let home = match self.backend {
            Backend::Gloo => Device::Cpu,
            Backend::Nccl => self.device,
        };
        let copied = tensor.device() != home || !tensor.is_contiguous();
        let mut work = if copied {
            tensor.to_device(home).contiguous()
        } else {
            tensor.shallow_clone()
        };
        let mut error = vec![0 as c_char; ERROR_CAPACITY];
        let status = call(self.raw, work.as_mut_ptr(), error.as_mut_ptr());
        if status != 0 {
            bail!("{}", self.failure(what, &message_of(&error)));
        }
        if copied {
            tch::no_grad(|| tensor.copy_(&work));
        }
        Ok(())
    }

    /// Sums `tensor` over the ranks, in place on every rank.
    pub fn all_reduce_sum(&self, tensor: &mut Tensor) -> Result<()> {
        self.collective("all-reduce", tensor, |g, t, e| {
            // SAFETY: `g` is this live group, `t` a live at::Tensor, `e` ERROR_CAPACITY long.
            unsafe { ffi::avatargen_pg_all_reduce_sum(g, t, e, ERROR_CAPACITY) }
        })
    }

    /// Replaces `tensor` on every rank by rank `root`'s.
    pub fn broadcast(&self, tensor: &mut Tensor, root: usize) -> Result<()> {
        self.collective("broadcast", tensor, |g, t, e| {
            // SAFETY: as in `all_reduce_sum`.
            unsafe { ffi::avatargen_pg_broadcast(g, t, root as i32, e, ERROR_CAPACITY) }
        })
    }

    /// Returns once every rank has called it.
    pub fn barrier(&self) -> Result<()> {
        self.enter("barrier")?;
        let mut error = vec![0 as c_char; ERROR_CAPACITY];
        // SAFETY: live group; `error` has the capacity passed.
        let status =
            unsafe { ffi::avatargen_pg_barrier(self.raw, error.as_mut_ptr(), ERROR_CAPACITY) };
        if status != 0 {
            bail!("{}", self.failure("barrier", &message_of(&error)));
        }
        Ok(())
    }

    /// Notes the training step this rank is on, for the messages of failed collectives.
    pub fn mark_progress(&self, step: u64) {
        self.step.set(step);
    }

    /// Publishes "collective N of step S" before a collective.
    fn enter(&self, what: &str) -> Result<()> {
        self.collectives.set(self.collectives.get() + 1);
        let key = CString::new(format!("avatargen/progress/{}", self.rank))?;
        let value = CString::new(format!("{} {}", self.collectives.get(), self.step.get()))?;
        let mut error = vec![0 as c_char; ERROR_CAPACITY];
        // SAFETY: live group; the strings outlive the call.
        let status = unsafe {
            ffi::avatargen_pg_store_set(
                self.raw,
                key.as_ptr(),
                value.as_ptr(),
                error.as_mut_ptr(),
                ERROR_CAPACITY,
            )
        };
        if status != 0 {
            bail!("{}", self.failure(what, &message_of(&error)));
        }
        Ok(())
    }

    /// The value of `key` in the job's store, if it is set and the store still answers.
    fn store_value(&self, key: &str) -> Option<String> {
        if self.store.get() != StoreState::Answering {
            return None;
        }
        let key = CString::new(key).ok()?;
        let mut value = vec![0 as c_char; 64];
        let mut error = vec![0 as c_char; ERROR_CAPACITY];
        // SAFETY: live group; buffers have the capacities passed.
        let found = unsafe {
            ffi::avatargen_pg_store_get(
                self.raw,
                key.as_ptr(),
                HEARTBEAT_WATCH.as_millis() as i64,
                value.as_mut_ptr(),
                value.len(),
                error.as_mut_ptr(),
                ERROR_CAPACITY,
            )
        };
        match found {
            -2 => self.store.set(StoreState::Silent),
            f if f < 0 => self.store.set(StoreState::Gone),
            _ => {}
        }
        (found == 1).then(|| message_of(&value))
    }

    /// The (collective, step) `rank` last published.
    fn progress_of(&self, rank: usize) -> Option<(u64, u64)> {
        let text = self.store_value(&format!("avatargen/progress/{rank}"))?;
        let (collective, step) = text.split_once(' ')?;
        Some((collective.parse().ok()?, step.parse().ok()?))
    }

    /// `rank`'s heartbeat count (raised by a thread of its shim every [`HEARTBEAT`]).
    fn heartbeats_of(&self, rank: usize) -> Option<u64> {
        self.store_value(&format!("avatargen/alive/{rank}"))?
            .parse()
            .ok()
    }

    /// The sentence for a failed collective: this rank, the operation, c10d's reason,
    /// and, as far as the job's store (served by rank 0) still answers, the ranks to
    /// blame: those whose heartbeat stands still (stopped or frozen, wherever they are)
    /// and those that never entered this collective.
    fn failure(&self, what: &str, reason: &str) -> String {
        let own = self.collectives.get();
        let mut text = format!(
            "rank {} of {}: {what} (collective {own}, step {}) failed within the {} s collective timeout: {reason}",
            self.rank,
            self.world_size,
            self.step.get(),
            self.timeout.as_secs()
        );
        let others: Vec<usize> = (0..self.world_size).filter(|&r| r != self.rank).collect();
        let before: Vec<Option<u64>> = others.iter().map(|&r| self.heartbeats_of(r)).collect();
        if before.iter().any(Option::is_some) {
            std::thread::sleep(HEARTBEAT_WATCH);
        }
        let mut silent = Vec::new();
        let mut behind = Vec::new();
        for (&r, beats) in others.iter().zip(before) {
            if r == 0 && self.store.get() == StoreState::Silent {
                continue; // named below, by its store
            }
            let progress = self.progress_of(r);
            let last = match progress {
                Some((c, step)) => format!("at collective {c}, step {step}"),
                None => "its progress unread".to_string(),
            };
            match (beats, self.heartbeats_of(r)) {
                (Some(b), Some(a)) if a == b => silent.push(format!(
                    "rank {r} (no sign of life in {:.1} s: stopped or frozen, last {last})",
                    HEARTBEAT_WATCH.as_secs_f64()
                )),
                _ => match progress {
                    Some((c, _)) if c >= own => {}
                    Some(_) => behind.push(format!("rank {r} (stopped before it, {last})")),
                    None => behind.push(format!("rank {r} (its progress cannot be read)")),
                },
            }
        }
        if self.store.get() == StoreState::Silent && self.rank != 0 {
            silent.insert(
                0,
                format!(
                    "rank 0 (the job's store, which it serves, did not answer within {:.1} s: stopped or frozen)",
                    HEARTBEAT_WATCH.as_secs_f64()
                ),
            );
        }
        if !silent.is_empty() {
            text.push_str(&format!("; not answering: {}", silent.join(", ")));
        }
        if !behind.is_empty() {
            text.push_str(&format!("; not there: {}", behind.join(", ")));
        }
        text
    }
}

impl Drop for ProcessGroup {
    fn drop(&mut self) {
        // SAFETY: `raw` came from avatargen_pg_create and is dropped once.
        unsafe { ffi::avatargen_pg_destroy(self.raw) }
    }
}
