//! Datasets: full-body images with a camera and SMPL label each, as AvatarGen trains on
//! (DeepFashion, SHHQ, UBC, MPV in the paper), read from folders or EG3D-style zips, and
//! a synthetic generator for when none is at hand. The format is documented for users in
//! `docs/datasets.md`.
//!
//! - [`labels`]: `dataset.json` and the 111-float (AG3D) / 107-float (GETAvatar) layouts;
//! - [`folder`], [`decode`]: folder or zip storage, PNG/JPEG decoding;
//! - [`dataset`]: the validated index (every entry checked up front, `skip_bad`);
//! - [`loader`], [`sampler`], [`flip`]: background-decoded batches in a seeded order, with
//!   flip augmentation and yaw rebalancing;
//! - [`synth`]: `avatargen data synth`; [`check`]: `avatargen data check`;
//!   [`posed`]: posing a label's body for overlays and silhouettes.
//!
//! Decisions where the paper and `docs/architecture.md` are silent are stated in each file's header.

pub mod background;
pub mod check;
pub mod dataset;
pub mod decode;
pub mod error;
pub mod flip;
pub mod folder;
pub mod labels;
pub mod loader;
pub mod posed;
pub mod sampler;
pub mod synth;

pub use check::{check_dataset, CheckOptions, CheckReport};
pub use dataset::{Dataset, Entry, OpenOptions};
pub use error::{DataError, EntryError, Problem};
pub use flip::{flip_image, mirror_camera};
pub use labels::{
    read_dataset_json, write_dataset_json, Label, AG3D_LABEL_LEN, GETAVATAR_LABEL_LEN,
};
pub use loader::{Batch, BatchLoader, LoaderOptions};
pub use sampler::{view_yaw, YawRebalance};
pub use synth::{synthesize, CameraChoice, Lighting, SynthOptions, SynthSummary};
