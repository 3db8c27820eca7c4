//! Reading named numeric arrays from `.npz` files, whatever dtype and memory order the
//! writer chose (official SMPL conversions come as float64 and sometimes Fortran order).

use crate::error::{BodyError, Result};
use npyz::npz::NpzArchive;
use npyz::{NpyFile, Order};
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};

/// A dense array read as f64, in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
    /// The stored element type without byte order (`f8`, `i4`, `u1`, …).
    pub dtype: String,
}

/// An opened `.npz` file that remembers its path for error messages.
pub struct NpzFile<R: Read + Seek> {
    path: PathBuf,
    archive: NpzArchive<R>,
}

impl NpzFile<std::io::BufReader<std::fs::File>> {
    pub fn open(path: &Path) -> Result<Self> {
        let archive = NpzArchive::open(path).map_err(|e| BodyError::File {
            path: path.to_path_buf(),
            message: format!("cannot open as .npz: {e}"),
        })?;
        Ok(NpzFile {
            path: path.to_path_buf(),
            archive,
        })
    }
}

impl<R: Read + Seek> NpzFile<R> {
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn has(&self, name: &str) -> bool {
        self.archive.array_names().any(|n| n == name)
    }

    /// The shape `name`'s header declares, from the header alone (no data is read), or
    /// `None` when the file has no such key. A shape whose size overflows, or that holds
    /// more than [`MAX_ARRAY_VALUES`] values, is refused here: its header is a claim that
    /// costs a few bytes to make and would otherwise be allocated for.
    pub fn shape(&mut self, name: &str) -> Result<Option<Vec<usize>>> {
        let path = self.path.clone();
        let entry = npyz::npz::file_name_from_array_name(name);
        let mut file = match self.archive.zip_archive().by_name(&entry) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(BodyError::field(&path, name, format!("unreadable: {e}"))),
        };
        let shape = declared_shape(&mut file).map_err(|m| BodyError::field(&path, name, m))?;
        let values = shape
            .iter()
            .try_fold(1usize, |n, &d| n.checked_mul(d))
            .filter(|&n| n <= MAX_ARRAY_VALUES);
        if values.is_none() {
            return Err(BodyError::field(
                &path,
                name,
                format!(
                    "declares shape {shape:?}, more than the {MAX_ARRAY_VALUES} values an array may hold"
                ),
            ));
        }
        Ok(Some(shape))
    }

    /// Reads `name`, or `None` when the file has no such key.
    pub fn read_optional(&mut self, name: &str) -> Result<Option<Array>> {
        if self.shape(name)?.is_none() {
            return Ok(None);
        }
        let path = self.path.clone();
        let file = self
            .archive
            .by_name(name)
            .map_err(|e| BodyError::field(&path, name, format!("unreadable: {e}")))?;
        match file {
            None => Ok(None),
            Some(npy) => read_array(npy)
                .map(Some)
                .map_err(|message| BodyError::field(&path, name, message)),
        }
    }

    /// Reads `name`, an error naming the key when it is missing.
    pub fn read(&mut self, name: &str) -> Result<Array> {
        self.read_optional(name)?
            .ok_or_else(|| BodyError::field(&self.path, name, "missing key"))
    }
}

/// The most values one array may hold: four times SMPL-X's largest (its pose
/// blend shapes), 1 GiB as f64.
pub const MAX_ARRAY_VALUES: usize = 1 << 27;

/// The longest `.npy` header read; numpy writes a few hundred bytes.
const MAX_HEADER_BYTES: usize = 1 << 16;

/// The shape in the `.npy` header at the start of `reader`: the magic, version and
/// header length, then the dictionary's `'shape': (…)` tuple. Read here rather than by
/// the `.npy` reader because that one multiplies the shape out unchecked.
fn declared_shape(reader: &mut impl Read) -> std::result::Result<Vec<usize>, String> {
    let bad = |what: &str| format!("not a .npy array ({what})");
    let mut start = [0u8; 8];
    reader
        .read_exact(&mut start)
        .map_err(|_| bad("shorter than its header"))?;
    if &start[..6] != b"\x93NUMPY" {
        return Err(bad("no .npy magic"));
    }
    let length = match start[6] {
        1 => {
            let mut b = [0u8; 2];
            reader
                .read_exact(&mut b)
                .map_err(|_| bad("truncated header"))?;
            u16::from_le_bytes(b) as usize
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            reader
                .read_exact(&mut b)
                .map_err(|_| bad("truncated header"))?;
            u32::from_le_bytes(b) as usize
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    if length > MAX_HEADER_BYTES {
        return Err(format!(
            "a .npy header of {length} bytes, more than the {MAX_HEADER_BYTES} read"
        ));
    }
    let mut text = vec![0u8; length];
    reader
        .read_exact(&mut text)
        .map_err(|_| bad("truncated header"))?;
    let text = String::from_utf8_lossy(&text);
    let tuple = ["'shape'", "\"shape\""]
        .iter()
        .find_map(|key| text.split_once(key))
        .and_then(|(_, rest)| rest.trim_start().strip_prefix(':'))
        .and_then(|rest| rest.trim_start().strip_prefix('('))
        .and_then(|rest| rest.split_once(')'))
        .map(|(inside, _)| inside)
        .ok_or_else(|| bad("its header has no shape"))?;
    tuple
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| {
            d.trim_end_matches('L').parse::<usize>().map_err(|_| {
                let shown: String = d.chars().take(24).collect();
                let more = if shown.len() < d.len() { "…" } else { "" };
                format!("its shape holds `{shown}{more}`, not a size")
            })
        })
        .collect()
}

fn read_array<R: Read>(npy: NpyFile<R>) -> std::result::Result<Array, String> {
    let shape: Vec<usize> = npy.shape().iter().map(|&s| s as usize).collect();
    let order = npy.order();
    let type_str = match npy.dtype() {
        npyz::DType::Plain(t) => t.to_string(),
        other => {
            return Err(format!(
                "unsupported dtype {other:?} (expected plain numbers)"
            ))
        }
    };
    let io = |e: std::io::Error| format!("cannot read data: {e}");
    // The first character is the byte order; npyz converts it, so only kind and size matter.
    let data: Vec<f64> = match &type_str[1..] {
        "f8" => npy.into_vec::<f64>().map_err(io)?,
        "f4" => npy
            .into_vec::<f32>()
            .map_err(io)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "i8" => npy
            .into_vec::<i64>()
            .map_err(io)?
            .into_iter()
            .map(|v| v as f64)
            .collect(),
        "i4" => npy
            .into_vec::<i32>()
            .map_err(io)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "u8" => npy
            .into_vec::<u64>()
            .map_err(io)?
            .into_iter()
            .map(|v| v as f64)
            .collect(),
        "u4" => npy
            .into_vec::<u32>()
            .map_err(io)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "i2" => npy
            .into_vec::<i16>()
            .map_err(io)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "u2" => npy
            .into_vec::<u16>()
            .map_err(io)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "i1" => npy
            .into_vec::<i8>()
            .map_err(io)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "u1" | "b1" => npy
            .into_vec::<u8>()
            .map_err(io)?
            .into_iter()
            .map(f64::from)
            .collect(),
        other => {
            return Err(format!(
                "unsupported dtype `{other}` (expected float or integer)"
            ))
        }
    };
    let expected: usize = shape.iter().product();
    if data.len() != expected {
        return Err(format!("holds {} values for shape {shape:?}", data.len()));
    }
    let data = match order {
        Order::C => data,
        Order::Fortran => fortran_to_c(&data, &shape),
    };
    Ok(Array {
        shape,
        data,
        dtype: type_str[1..].to_string(),
    })
}

/// Reorders column-major data into row-major for the same shape.
fn fortran_to_c(data: &[f64], shape: &[usize]) -> Vec<f64> {
    let n = data.len();
    let mut out = vec![0.0; n];
    let mut index = vec![0usize; shape.len()];
    for (c_pos, value) in out.iter_mut().enumerate() {
        // Unravel c_pos in C order, ravel in Fortran order.
        let mut rest = c_pos;
        for d in (0..shape.len()).rev() {
            index[d] = rest % shape[d];
            rest /= shape[d];
        }
        let mut f_pos = 0;
        let mut stride = 1;
        for d in 0..shape.len() {
            f_pos += index[d] * stride;
            stride *= shape[d];
        }
        *value = data[f_pos];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fortran_reorder_of_a_2x3() {
        // C order [[1,2,3],[4,5,6]] is stored column-major as 1,4,2,5,3,6.
        let f = [1.0, 4.0, 2.0, 5.0, 3.0, 6.0];
        assert_eq!(
            fortran_to_c(&f, &[2, 3]),
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        );
    }
}
