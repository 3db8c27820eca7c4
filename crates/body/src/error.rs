use std::path::PathBuf;

/// Errors of the body crate. File errors name the file and the key or field at fault.
#[derive(Debug, thiserror::Error)]
pub enum BodyError {
    #[error("{path}: `{field}`: {message}")]
    Field {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    #[error(transparent)]
    Geometry(#[from] avatargen_geometry::GeometryError),
}

impl BodyError {
    pub fn field(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        BodyError::Field {
            path: path.into(),
            field: field.into(),
            message: message.into(),
        }
    }
}

pub type Result<T> = std::result::Result<T, BodyError>;
