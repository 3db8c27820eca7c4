//! Where a dataset's files live: a folder, or a `.zip` as EG3D's `dataset_tool.py`
//! writes them (uncompressed; deflated entries are read too). Both hold `dataset.json`
//! at the top (a zip may also hold one folder that holds it) and the images at the
//! relative paths its entries name, `/`-separated.

use super::error::DataError;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Component, Path, PathBuf};

/// The label file's name inside a dataset.
pub const LABELS_FILE: &str = "dataset.json";

/// A dataset's storage.
#[derive(Debug, Clone)]
pub enum Source {
    Folder(PathBuf),
    Zip {
        path: PathBuf,
        /// Folder inside the zip that holds `dataset.json` (`""` or `"name/"`).
        prefix: String,
    },
}

impl Source {
    /// A folder holding `dataset.json`, or a zip file holding it.
    pub fn open(path: &Path) -> Result<Source, DataError> {
        if path.is_dir() {
            if !path.join(LABELS_FILE).is_file() {
                return Err(DataError::file(
                    path,
                    format!("has no {LABELS_FILE} (see docs/datasets.md for the format)"),
                ));
            }
            return Ok(Source::Folder(path.to_path_buf()));
        }
        if !path.exists() {
            return Err(DataError::file(path, "no such folder or zip file"));
        }
        let archive = open_zip(path)?;
        let names: Vec<&str> = archive.file_names().collect();
        let prefix = if names.contains(&LABELS_FILE) {
            String::new()
        } else {
            let nested: Vec<&str> = names
                .iter()
                .copied()
                .filter(|n| {
                    n.strip_suffix(LABELS_FILE)
                        .is_some_and(|d| d.ends_with('/') && d.matches('/').count() == 1)
                })
                .collect();
            match nested.as_slice() {
                [one] => one.trim_end_matches(LABELS_FILE).to_string(),
                _ => {
                    return Err(DataError::file(
                        path,
                        format!("the zip has no {LABELS_FILE} at its top (or in one folder there)"),
                    ))
                }
            }
        };
        Ok(Source::Zip {
            path: path.to_path_buf(),
            prefix,
        })
    }

    /// The folder or zip path.
    pub fn path(&self) -> &Path {
        match self {
            Source::Folder(p) => p,
            Source::Zip { path, .. } => path,
        }
    }

    pub fn is_zip(&self) -> bool {
        matches!(self, Source::Zip { .. })
    }

    /// A reader for one thread (a zip reader holds its own file handle).
    pub fn reader(&self) -> Result<SourceReader, DataError> {
        Ok(match self {
            // Canonical, so that every entry can be checked to resolve inside it.
            Source::Folder(p) => SourceReader::Folder(
                std::fs::canonicalize(p)
                    .map_err(|e| DataError::file(p, format!("cannot resolve: {e}")))?,
            ),
            Source::Zip { path, prefix } => SourceReader::Zip {
                archive: Box::new(open_zip(path)?),
                prefix: prefix.clone(),
            },
        })
    }
}

fn open_zip(path: &Path) -> Result<zip::ZipArchive<BufReader<File>>, DataError> {
    let file = File::open(path).map_err(|e| DataError::file(path, format!("cannot open: {e}")))?;
    zip::ZipArchive::new(BufReader::new(file)).map_err(|e| {
        DataError::file(
            path,
            format!("is neither a dataset folder nor a readable zip ({e})"),
        )
    })
}

/// The largest file (image or `dataset.json`) a dataset may hold (a 4096² 16-bit PNG
/// fits well within it).
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;

/// Reads files of a [`Source`] by their relative name.
pub enum SourceReader {
    Folder(PathBuf),
    Zip {
        archive: Box<zip::ZipArchive<BufReader<File>>>,
        prefix: String,
    },
}

impl SourceReader {
    /// The bytes of `name`, `Ok(None)` when there is no such file, `Err` with a message
    /// when it exists but cannot be read or the name leaves the dataset.
    pub fn read(&mut self, name: &str) -> Result<Option<Vec<u8>>, String> {
        check_relative(name)?;
        match self {
            SourceReader::Folder(root) => {
                let path = root.join(name);
                // A symlink may point anywhere and a FIFO would block: only regular
                // files that resolve inside the dataset are read.
                let resolved = match std::fs::canonicalize(&path) {
                    Ok(p) => p,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
                    Err(e) => return Err(format!("cannot resolve {}: {e}", path.display())),
                };
                if !resolved.starts_with(root.as_path()) {
                    return Err(format!(
                        "{name} resolves to {}, outside the dataset",
                        resolved.display()
                    ));
                }
                let meta = std::fs::metadata(&resolved)
                    .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
                if !meta.is_file() {
                    return Err(format!("{name} is not a regular file"));
                }
                if meta.len() > MAX_IMAGE_BYTES {
                    return Err(format!(
                        "{name} is {} bytes, more than the {MAX_IMAGE_BYTES} a dataset file may have",
                        meta.len()
                    ));
                }
                std::fs::read(&resolved)
                    .map(Some)
                    .map_err(|e| format!("cannot read {}: {e}", path.display()))
            }
            SourceReader::Zip { archive, prefix } => {
                let full = format!("{prefix}{name}");
                let mut file = match archive.by_name(&full) {
                    Ok(f) => f,
                    Err(zip::result::ZipError::FileNotFound) => return Ok(None),
                    Err(e) => return Err(format!("cannot read {full} from the zip: {e}")),
                };
                // The declared size is the archive's claim, not a fact: capped before
                // reserving, and the read itself is bounded.
                if file.size() > MAX_IMAGE_BYTES {
                    return Err(format!(
                        "{full} in the zip claims {} bytes, more than the {MAX_IMAGE_BYTES} a dataset file may have",
                        file.size()
                    ));
                }
                let mut bytes = Vec::with_capacity(file.size() as usize);
                (&mut file)
                    .take(MAX_IMAGE_BYTES + 1)
                    .read_to_end(&mut bytes)
                    .map_err(|e| format!("cannot read {full} from the zip: {e}"))?;
                if bytes.len() as u64 > MAX_IMAGE_BYTES {
                    return Err(format!(
                        "{full} in the zip is larger than {MAX_IMAGE_BYTES} bytes"
                    ));
                }
                Ok(Some(bytes))
            }
        }
    }
}

/// Entry names are relative paths inside the dataset; anything that could reach outside
/// it (absolute, `..`) is refused rather than followed.
fn check_relative(name: &str) -> Result<(), String> {
    let path = Path::new(name);
    let fine = !name.is_empty()
        && path
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if fine {
        Ok(())
    } else {
        Err(format!(
            "{name:?} is not a relative path inside the dataset"
        ))
    }
}
