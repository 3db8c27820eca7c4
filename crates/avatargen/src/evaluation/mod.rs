//! How good a generator is.
//!
//! - [`metrics`]: the paper's metrics on EG3D's protocol (FID, KID, FaceFID in a user's
//!   Inception; FD-VGG16, KID and FaceFD in VGG16 offline; Depth against a monocular
//!   estimate or the conditioning body; mask IoU), and the folder-against-folder mode.
//! - [`frechet`] and [`kid`]: the two distances between feature sets, in float64.
//! - [`features`]: the feature networks; [`cache`]: real images' features, stored once
//!   per dataset content; [`depth`]: the normalised depth error; [`images`]: image files.
//! - [`measures`]: quick measures the demo reports after minutes of training (mask IoU,
//!   holes, colour distance, pixel diversity across seeds).
//! - [`overfitting`]: ADA's check of a training checkpoint's discriminator (its logits on
//!   training, held-out and generated images).

pub mod cache;
pub mod depth;
pub mod features;
pub mod frechet;
pub mod images;
pub mod kid;
pub mod measures;
pub mod metrics;
pub mod overfitting;

pub use measures::*;
pub use metrics::{
    evaluate_folders, evaluate_generator, EvaluationOptions, EvaluationReport, Metric, Networks,
};
