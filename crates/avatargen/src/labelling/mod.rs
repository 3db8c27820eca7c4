//! Labelling people's own photos (`avatargen data label`) and importing the outputs of
//! photo estimators they already run (`avatargen data import`): every path ends in a
//! dataset folder the loader reads, with camera and body labels in the project's
//! convention (`docs/architecture.md`).
//!
//! - [`camera_space`]: a body in a camera's own frame, as estimators give it, to a label
//!   and back; how a crop changes the intrinsics.
//! - [`import`]: the saved outputs of PARE, ROMP and 4D-Humans to a dataset folder.
//! - [`photo`]: reading photos as people have them (JPEG, PNG, WebP, EXIF orientation).

pub mod camera_space;
pub mod import;
pub mod photo;
