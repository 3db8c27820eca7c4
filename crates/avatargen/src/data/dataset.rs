//! A validated dataset index: every entry of `dataset.json` checked up front (label
//! length, finite values, rigid camera, positive scale, image present, decodable, of the
//! dataset's one square resolution), so training never stops on entry 20,000.
//!
//! Without `skip_bad` any bad entry fails the open with an error listing them; with it,
//! bad entries are left out and reported in [`Dataset::skipped`].

use super::decode::{decode_image, image_size};
use super::error::{DataError, EntryError, Problem};
use super::folder::{Source, SourceReader, LABELS_FILE};
use super::labels::{parse_dataset_json, Label, AG3D_LABEL_LEN};
use crate::io::images::RgbImage;
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::Path;

/// How [`Dataset::open`] validates.
#[derive(Debug, Clone)]
pub struct OpenOptions {
    /// Leave bad entries out (and list them) instead of failing.
    pub skip_bad: bool,
    /// The images' side in pixels; `None` takes the most common size in the folder.
    pub resolution: Option<usize>,
    /// Decode every image (catches corrupt data, not only bad headers). On by default:
    /// it costs a few milliseconds per image once, spread over all cores.
    pub verify_pixels: bool,
}

impl Default for OpenOptions {
    fn default() -> Self {
        OpenOptions {
            skip_bad: false,
            resolution: None,
            verify_pixels: true,
        }
    }
}

/// One usable image and its label.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// Path relative to the dataset, as in `dataset.json`.
    pub name: String,
    pub label: Label,
    /// Whether the file had the 111-float AG3D layout (else the 107-float GETAvatar one).
    pub ag3d_layout: bool,
}

/// A validated dataset (folder or zip).
#[derive(Debug, Clone)]
pub struct Dataset {
    source: Source,
    entries: Vec<Entry>,
    resolution: usize,
    skipped: Vec<EntryError>,
}

impl Dataset {
    /// Opens and validates the dataset at `path` (a folder or a `.zip`).
    pub fn open(path: &Path, options: &OpenOptions) -> Result<Dataset, DataError> {
        let source = Source::open(path)?;
        let mut reader = source.reader()?;
        let labels_path = path.join(LABELS_FILE);
        let bytes = reader
            .read(LABELS_FILE)
            .map_err(|m| DataError::file(&labels_path, m))?
            .ok_or_else(|| DataError::file(&labels_path, "missing"))?;
        let text = String::from_utf8(bytes)
            .map_err(|_| DataError::file(&labels_path, "is not UTF-8 text"))?;
        let raw = parse_dataset_json(&text, &labels_path)?;
        if raw.is_empty() {
            return Err(DataError::file(&labels_path, "lists no images"));
        }

        // Labels first: cheap, and an entry with a bad label needs no image read.
        // By the file they name: `./images/x.png` and `images//x.png` are one file.
        let mut seen: HashMap<String, String> = HashMap::new();
        let labelled: Vec<Result<Entry, EntryError>> = raw
            .into_iter()
            .map(|r| {
                let fail = |p| EntryError::new(&r.name, p);
                if let Some(first) = seen.get(&same_file_key(&r.name)) {
                    return Err(fail(Problem::Duplicate(first.clone())));
                }
                seen.insert(same_file_key(&r.name), r.name.clone());
                let floats = r.floats.clone().map_err(fail)?;
                let label = Label::from_floats(&floats, &r.name)?;
                Ok(Entry {
                    name: r.name,
                    label,
                    ag3d_layout: floats.len() == AG3D_LABEL_LEN,
                })
            })
            .collect();

        // Images: read and decode (or read the header) in parallel, one reader a thread.
        let sizes: Vec<Result<(usize, usize), Problem>> = labelled
            .par_iter()
            .map_init(
                || source.reader(),
                |reader, entry| {
                    let Ok(entry) = entry else {
                        return Err(Problem::Malformed(String::new()));
                    };
                    let reader = reader
                        .as_mut()
                        .map_err(|e| Problem::UnreadableImage(e.to_string()))?;
                    probe_image(reader, &entry.name, options.verify_pixels)
                },
            )
            .collect();

        let resolution = match options.resolution {
            Some(r) => r,
            None => most_common_side(&sizes).ok_or_else(|| DataError::BadEntries {
                dataset: path.to_path_buf(),
                errors: collect_errors(&labelled, &sizes, 0),
            })?,
        };
        let errors = collect_errors(&labelled, &sizes, resolution);
        if !errors.is_empty() && !options.skip_bad {
            return Err(DataError::BadEntries {
                dataset: path.to_path_buf(),
                errors,
            });
        }
        let entries: Vec<Entry> = labelled
            .into_iter()
            .zip(&sizes)
            .filter_map(|(e, s)| match (e, s) {
                (Ok(e), Ok((w, h))) if *w == resolution && *h == resolution => Some(e),
                _ => None,
            })
            .collect();
        if entries.is_empty() {
            return Err(DataError::BadEntries {
                dataset: path.to_path_buf(),
                errors,
            });
        }
        if !errors.is_empty() {
            tracing::warn!(
                "{}: skipped {} bad entries of {}",
                path.display(),
                errors.len(),
                errors.len() + entries.len()
            );
        }
        Ok(Dataset {
            source,
            entries,
            resolution,
            skipped: errors,
        })
    }

    /// The folder or zip path.
    pub fn path(&self) -> &Path {
        self.source.path()
    }

    pub fn source(&self) -> &Source {
        &self.source
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    pub fn entry(&self, index: usize) -> &Entry {
        &self.entries[index]
    }

    /// Digest (hex) of the entries' names and labels in order: cheap (no image is
    /// read), and what tells one dataset from another for resuming a run.
    pub fn labels_digest(&self) -> String {
        let mut hasher = blake3::Hasher::new();
        for entry in &self.entries {
            hasher.update(entry.name.as_bytes());
            hasher.update(&[0]);
            for v in entry.label.to_floats() {
                hasher.update(&v.to_le_bytes());
            }
        }
        hasher.finalize().to_hex().to_string()
    }

    /// Side of the (square) images in pixels.
    pub fn resolution(&self) -> usize {
        self.resolution
    }

    /// Entries left out by `skip_bad`, with what was wrong, in file order.
    pub fn skipped(&self) -> &[EntryError] {
        &self.skipped
    }

    /// A reader for one thread.
    pub fn reader(&self) -> Result<SourceReader, DataError> {
        self.source.reader()
    }

    /// Decodes entry `index` with `reader`, checking its size again (the file may have
    /// changed since validation).
    pub fn read_image(
        &self,
        reader: &mut SourceReader,
        index: usize,
    ) -> Result<RgbImage, DataError> {
        let name = &self.entries[index].name;
        let fail = |problem| DataError::BadEntries {
            dataset: self.path().to_path_buf(),
            errors: vec![EntryError::new(name, problem)],
        };
        let bytes = reader
            .read(name)
            .map_err(|m| fail(Problem::UnreadableImage(m)))?
            .ok_or_else(|| fail(Problem::MissingImage))?;
        let image = decode_image(&bytes).map_err(|m| fail(Problem::UnreadableImage(m)))?;
        if image.width != self.resolution || image.height != self.resolution {
            return Err(fail(Problem::WrongSize {
                width: image.width,
                height: image.height,
                expected: format!("expected {0}x{0}", self.resolution),
            }));
        }
        Ok(image)
    }

    /// As [`Dataset::read_image`] with a reader of its own (for a few images).
    pub fn load_image(&self, index: usize) -> Result<RgbImage, DataError> {
        self.read_image(&mut self.reader()?, index)
    }
}

/// The smallest image side a dataset may have: below it an image holds no body to
/// learn from (training would only upsample a blur).
pub const MIN_IMAGE_SIDE: usize = 8;

/// The key under which two spellings of one file meet: the path's normal components
/// joined by `/` (`./a//b.png` and `a/b.png` are both `a/b.png`).
fn same_file_key(name: &str) -> String {
    Path::new(name)
        .components()
        .filter_map(|c| match c {
            std::path::Component::Normal(part) => Some(part.to_string_lossy().into_owned()),
            _ => None,
        })
        .collect::<Vec<_>>()
        .join("/")
}

fn probe_image(
    reader: &mut SourceReader,
    name: &str,
    decode: bool,
) -> Result<(usize, usize), Problem> {
    let bytes = reader
        .read(name)
        .map_err(Problem::UnreadableImage)?
        .ok_or(Problem::MissingImage)?;
    // The header first: its size is refused before any pixel is decoded.
    let (w, h) = image_size(&bytes).map_err(Problem::UnreadableImage)?;
    if w.min(h) < MIN_IMAGE_SIDE {
        return Err(Problem::WrongSize {
            width: w,
            height: h,
            expected: format!("images must be at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE}"),
        });
    }
    if decode {
        decode_image(&bytes)
            .map(|i| (i.width, i.height))
            .map_err(Problem::UnreadableImage)
    } else {
        Ok((w, h))
    }
}

/// The side of the most common square size (ties: the larger side).
fn most_common_side(sizes: &[Result<(usize, usize), Problem>]) -> Option<usize> {
    let mut counts: HashMap<usize, usize> = HashMap::new();
    for (w, h) in sizes.iter().flatten() {
        if w == h {
            *counts.entry(*w).or_default() += 1;
        }
    }
    counts
        .into_iter()
        .max_by_key(|&(side, count)| (count, side))
        .map(|(side, _)| side)
}

/// Every entry's first problem, in file order; `resolution` 0 reports no size errors.
fn collect_errors(
    labelled: &[Result<Entry, EntryError>],
    sizes: &[Result<(usize, usize), Problem>],
    resolution: usize,
) -> Vec<EntryError> {
    let matching = sizes
        .iter()
        .filter(|s| matches!(s, Ok((w, h)) if *w == resolution && *h == resolution))
        .count();
    labelled
        .iter()
        .zip(sizes)
        .filter_map(|(entry, size)| {
            let entry = match entry {
                Err(e) => return Some(e.clone()),
                Ok(e) => e,
            };
            let problem = match size {
                Err(p) => p.clone(),
                Ok((w, h)) if resolution > 0 && (*w != resolution || *h != resolution) => {
                    Problem::WrongSize {
                        width: *w,
                        height: *h,
                        expected: format!(
                            "the dataset's images are square, {resolution}x{resolution} \
                             ({matching} of {})",
                            sizes.len()
                        ),
                    }
                }
                Ok(_) => return None,
            };
            Some(EntryError::new(&entry.name, problem))
        })
        .collect()
}
