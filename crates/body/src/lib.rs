//! The body model of avatargen: SMPL-format `.npz` models (SMPL itself, or the free
//! default body bundled in `assets/`), the batched differentiable forward pass, forward
//! kinematics and LBS, the canonical Da-pose and inverse LBS, and the left/right mirror.
//!
//! Conventions (`docs/architecture.md`): metres, Y up, the body faces +Z; SMPL's 24 joints and tree;
//! a posed point is `scale * (LBS(v; θ, β) + transl)`.

pub mod assets;
pub mod body_model;
pub mod canonical;
pub mod error;
pub mod kinematics;
pub mod motion;
pub mod npz;
pub mod phenotype;
pub mod pose;
pub mod rotation;
pub mod skeleton;
pub mod tensors;
#[doc(hidden)]
pub mod testing;

pub use body_model::{BodyModel, BodyOutput};
pub use canonical::{da_pose, CanonicalBody, CanonicalBox};
pub use error::{BodyError, Result};
pub use motion::{BuiltinMotion, Motion};
pub use pose::{BodyParams, BodyPose};
