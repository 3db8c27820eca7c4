//! Data-parallel training on libtorch's own torch.distributed engine (c10d): Gloo on
//! CPUs, NCCL on GPUs, through the C++ shim `csrc/process_group.cpp`.
//!
//! - [`group`]: the process group (rendezvous, all-reduce, broadcast, barrier);
//! - [`data_parallel`]: what a training step asks of it (gradient buckets, broadcasts);
//! - [`launch`]: torchrun's environment, and `--nproc N`'s local workers;
//! - [`ffi`]: the shim's C ABI.
//!
//! Facts the shim rests on: `shared/notes/distributed.md`.

pub mod data_parallel;
pub mod ffi;
pub mod group;
pub mod launch;

pub use data_parallel::DataParallel;
pub use group::{nccl_available, nccl_build, Backend, ProcessGroup, Rendezvous};
pub use launch::{from_environment, spawn_local_workers, Launch, DEFAULT_TIMEOUT};
