//! Training (paper sec. 3.4, appendix): the generator against EG3D's dual discriminator
//! and a face discriminator, both conditioned on camera and body.
//!
//! - [`run`]: the loop: it only schedules, logs, snapshots and checkpoints;
//! - [`phases`]: one step in named phases (generator main, generator regularisation,
//!   discriminator main, R1), as EG3D's `loss.py`;
//! - [`losses`]: the paper's loss terms; [`ema`]: the generator average;
//!   [`adam`]: the optimiser with its state in checkpoints;
//! - [`trainer`]: the networks and counters of a run, saved and resumed exactly;
//! - [`checkpoint`]: the safetensors format and its metadata; [`snapshot`]: grids;
//! - [`prefetch`]: the next batch's bodies posed on another thread during a step.

pub mod adam;
pub mod checkpoint;
pub mod distributed;
pub mod ema;
pub mod losses;
pub mod phases;
pub mod prefetch;
pub mod run;
pub mod snapshot;
pub mod trainer;

pub use phases::StepMetrics;
pub use run::{
    kept_best, move_run_aside, remove_stale_temporaries, run, tidy_log_for_resume,
    SnapshotEvaluation, TrainEvaluation, TrainOptions, BEST_CHECKPOINT_FILE, BEST_METRIC_KEY,
    BEST_VALUE_KEY, CHECKPOINT_FILE, METRICS_FILE,
};
pub use trainer::Trainer;
