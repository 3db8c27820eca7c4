use std::path::PathBuf;

/// Errors of the geometry crate. Every variant says what is wrong and where, so callers
/// can pass it to the user as it is.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    #[error("mesh has no triangles")]
    NoTriangles,
    #[error("mesh has no vertices")]
    NoVertices,
    #[error("vertex {index} is not finite: {value:?}")]
    NonFiniteVertex { index: usize, value: [f32; 3] },
    #[error("triangle {triangle} refers to vertex {vertex}, but the mesh has {count} vertices")]
    IndexOutOfRange {
        triangle: usize,
        vertex: u32,
        count: usize,
    },
    #[error("triangle {triangle} is degenerate (zero area or repeated vertex)")]
    DegenerateTriangle { triangle: usize },
    #[error("{0}")]
    Invalid(String),
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl GeometryError {
    pub fn file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        GeometryError::File {
            path: path.into(),
            message: message.into(),
        }
    }
}
