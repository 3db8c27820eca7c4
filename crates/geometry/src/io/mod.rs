//! Mesh files: Wavefront OBJ, PLY and binary glTF 2.0 (`.glb`).
//!
//! - Writers check the mesh ([`TriMesh::validate`]) and write to a temporary file in the
//!   destination folder that is renamed into place once complete, so a failed or
//!   interrupted write never leaves a half-written file under the real name and never
//!   destroys an existing one.
//! - Readers check everything they read and fail with [`GeometryError::File`] naming
//!   the file and the line (OBJ), element and index (PLY) or accessor (glTF) at fault;
//!   the mesh they return satisfies the [`TriMesh`] invariant.
//! - Colours are written and read as stored (the `TriMesh` convention: linear RGB in
//!   [0, 1]); 8-bit channels map `v / 255`, with rounding and clamping on write.

pub mod gltf;
pub mod obj;
pub mod ply;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::GeometryError;
use crate::mesh::TriMesh;

/// A mesh file format, chosen by file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    Obj,
    /// Binary little-endian on write; ascii and binary (either endianness) on read.
    Ply,
    /// Binary glTF 2.0.
    Glb,
}

impl MeshFormat {
    /// The format for `path`'s extension (case-insensitive: `obj`, `ply`, `glb`).
    pub fn from_path(path: &Path) -> Result<Self, GeometryError> {
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        match extension.as_deref() {
            Some("obj") => Ok(MeshFormat::Obj),
            Some("ply") => Ok(MeshFormat::Ply),
            Some("glb") => Ok(MeshFormat::Glb),
            _ => Err(GeometryError::file(
                path,
                "unknown mesh format: the extension must be .obj, .ply or .glb",
            )),
        }
    }
}

/// Writes `mesh` in the format given by `path`'s extension.
pub fn write_mesh(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<(), GeometryError> {
    let path = path.as_ref();
    match MeshFormat::from_path(path)? {
        MeshFormat::Obj => obj::write_obj(path, mesh),
        MeshFormat::Ply => ply::write_ply(path, mesh),
        MeshFormat::Glb => gltf::write_glb(path, mesh),
    }
}

/// Reads a mesh in the format given by `path`'s extension.
pub fn read_mesh(path: impl AsRef<Path>) -> Result<TriMesh, GeometryError> {
    let path = path.as_ref();
    match MeshFormat::from_path(path)? {
        MeshFormat::Obj => obj::read_obj(path),
        MeshFormat::Ply => ply::read_ply(path),
        MeshFormat::Glb => gltf::read_glb(path),
    }
}

/// Writes a file through `write` into a temporary sibling of `path`, then renames it
/// into place (atomic on one file system). The temporary file is removed on failure.
pub(crate) fn write_atomically<F>(path: &Path, write: F) -> Result<(), GeometryError>
where
    F: FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
{
    let temporary = temporary_sibling(path);
    let result = (|| -> std::io::Result<()> {
        let file = File::create(&temporary)?;
        let mut writer = BufWriter::new(file);
        write(&mut writer)?;
        writer.flush()?;
        let file = writer.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&temporary, path)
    })();
    result.map_err(|source| {
        // Best effort: the temporary may not exist if creating it failed.
        let _ = std::fs::remove_file(&temporary);
        GeometryError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}

/// `dir/.name.tmp-<pid>-<n>` beside `path`: same folder, so the rename stays on one file
/// system; hidden, and unique per process and write, so concurrent writers of the same
/// file do not collide (the last rename wins).
fn temporary_sibling(path: &Path) -> PathBuf {
    static WRITES: AtomicU64 = AtomicU64::new(0);
    let n = WRITES.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".to_string());
    path.with_file_name(format!(".{name}.tmp-{}-{n}", std::process::id()))
}

/// Reads a whole file, naming it in the error.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, GeometryError> {
    std::fs::read(path).map_err(|source| GeometryError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Checks a mesh just read and names the file in the error.
pub(crate) fn checked(path: &Path, mesh: TriMesh) -> Result<TriMesh, GeometryError> {
    mesh.validate()
        .map_err(|e| GeometryError::file(path, format!("invalid mesh: {e}")))?;
    Ok(mesh)
}

/// Checks a mesh before writing it and names the destination in the error.
pub(crate) fn check_for_writing(path: &Path, mesh: &TriMesh) -> Result<(), GeometryError> {
    mesh.validate()
        .map_err(|e| GeometryError::file(path, format!("cannot write an invalid mesh: {e}")))?;
    for (name, attribute) in [("normal", &mesh.normals), ("colour", &mesh.colors)] {
        let values = attribute.as_deref().unwrap_or(&[]);
        if let Some(index) = values.iter().position(|v| !v.iter().all(|c| c.is_finite())) {
            return Err(GeometryError::file(
                path,
                format!(
                    "cannot write a mesh whose vertex {index} {name} is not finite: {:?}",
                    values[index]
                ),
            ));
        }
    }
    Ok(())
}

/// A colour channel in [0, 1] to a byte, rounding and clamping (NaN becomes 0).
pub(crate) fn unit_to_byte(value: f32) -> u8 {
    if value.is_nan() {
        0
    } else {
        (value.clamp(0.0, 1.0) * 255.0).round() as u8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_from_extension() {
        assert_eq!(
            MeshFormat::from_path(Path::new("a/b.OBJ")).unwrap(),
            MeshFormat::Obj
        );
        assert_eq!(
            MeshFormat::from_path(Path::new("b.glb")).unwrap(),
            MeshFormat::Glb
        );
        assert!(MeshFormat::from_path(Path::new("b.stl")).is_err());
        assert!(MeshFormat::from_path(Path::new("b")).is_err());
    }
}
