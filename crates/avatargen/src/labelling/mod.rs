//! Labelling people's own photos (`avatargen data label`) and importing the outputs of
//! photo estimators they already run (`avatargen data import`): every path ends in a
//! dataset folder the loader reads, with camera and body labels in the project's
//! convention (`docs/architecture.md`).
//!
//! - [`camera_space`]: a body in a camera's own frame, as estimators give it, to a label
//!   and back; how a crop changes the intrinsics;
//! - [`photo`]: reading photos as people have them (JPEG, PNG, WebP, EXIF orientation);
//! - [`fit`]: the SMPLify-style body and camera fit to BlazePose's joints and mask;
//! - [`align`]: the crop around the fitted body, background removed;
//! - [`label`]: the `data label` pipeline that joins them, with filtering as the paper;
//! - [`import`]: the saved outputs of PARE, ROMP and 4D-Humans to a dataset folder.

pub mod align;
pub mod camera_space;
pub mod fit;
pub mod import;
pub mod label;
pub mod photo;
