//! Errors of the data module. Every one names the dataset (folder or zip) and the entry
//! (the image's relative path in `dataset.json`) or the field, so a user can fix the
//! file without a debugger.

use avatargen_geometry::number::compact;
use std::fmt;
use std::path::PathBuf;

/// What is wrong with one dataset entry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    #[error("image file is missing")]
    MissingImage,
    #[error("image cannot be read: {0}")]
    UnreadableImage(String),
    #[error("image is {width}x{height}; {expected}")]
    WrongSize {
        width: usize,
        height: usize,
        expected: String,
    },
    #[error(
        "label has {0} floats; expected 111 (AG3D: camera 25, scale 1, transl 3, \
         global_orient 3, body_pose 69, betas 10) or 107 (GETAvatar: camera 25, \
         global_orient 3, body_pose 69, betas 10)"
    )]
    LabelLength(usize),
    #[error("label field {field} is {value}, not a finite number")]
    NonFinite { field: String, value: f32 },
    #[error("camera is not a rigid cam-to-world transform with valid intrinsics: {0}")]
    Camera(String),
    #[error("scale is {}; it must be positive", compact(*.0))]
    Scale(f32),
    #[error("label field {field}: {message}")]
    OutOfRange { field: String, message: String },
    #[error("is listed more than once in dataset.json (as {0:?} before)")]
    Duplicate(String),
    #[error("{0}")]
    Malformed(String),
}

/// A [`Problem`] with the entry it belongs to.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("entry {entry:?}: {problem}")]
pub struct EntryError {
    /// The image's path as written in `dataset.json` (or `#N` when it has none).
    pub entry: String,
    pub problem: Problem,
}

impl EntryError {
    pub fn new(entry: impl Into<String>, problem: Problem) -> Self {
        EntryError {
            entry: entry.into(),
            problem,
        }
    }
}

/// Errors of opening, validating and loading datasets.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The dataset as a whole (missing folder, unreadable `dataset.json`, broken zip).
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    /// Entries that failed validation (all of them, in file order).
    #[error("{}", BadEntriesMessage { dataset, errors })]
    BadEntries {
        dataset: PathBuf,
        errors: Vec<EntryError>,
    },
}

impl DataError {
    pub fn file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        DataError::File {
            path: path.into(),
            message: message.into(),
        }
    }

    /// The entry errors of a validation failure (empty for other errors).
    pub fn entry_errors(&self) -> &[EntryError] {
        match self {
            DataError::BadEntries { errors, .. } => errors,
            DataError::File { .. } => &[],
        }
    }
}

/// How many bad entries an error message lists before it says "and N more".
const LISTED: usize = 5;

struct BadEntriesMessage<'a> {
    dataset: &'a PathBuf,
    errors: &'a [EntryError],
}

impl fmt::Display for BadEntriesMessage<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let dataset = self.dataset.display();
        match self.errors {
            [one] => write!(f, "{dataset}: {one}")?,
            many => {
                write!(f, "{dataset}: {} bad entries: ", many.len())?;
                for (i, e) in many.iter().take(LISTED).enumerate() {
                    if i > 0 {
                        write!(f, "; ")?;
                    }
                    write!(f, "{e}")?;
                }
                if many.len() > LISTED {
                    write!(f, "; and {} more", many.len() - LISTED)?;
                }
            }
        }
        // Only `data check` takes --skip-bad, and every command that opens a dataset
        // can print this, so the hint is a whole command that works from any of them.
        write!(
            f,
            " (fix them or remove them from dataset.json; `avatargen data check {dataset} --skip-bad` lists them all)"
        )
    }
}
