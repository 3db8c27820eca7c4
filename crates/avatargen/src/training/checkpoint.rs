//! Checkpoints as safetensors files: every named tensor of one or more variable stores
//! (f32, little-endian) and string metadata holding the config, so a file alone rebuilds
//! its model. Written atomically; loading checks every name and shape and names what is
//! wrong. (The format is a u64 header length, a JSON header of
//! `{name: {dtype, shape, data_offsets}, "__metadata__": {...}}`, then the raw bytes.)

use crate::config::Config;
use crate::io::atomic::write_atomic;
use anyhow::{bail, Context, Result};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::Path;
use tch::{nn, Device, Kind, Tensor};

/// Metadata key of the format tag, and the tag.
pub const FORMAT_KEY: &str = "format";
pub const FORMAT: &str = "avatargen/1";
/// Metadata key of the config (JSON) the tensors belong to.
pub const CONFIG_KEY: &str = "config";
/// Prefix of the generator's tensors (the EMA generator in training checkpoints), which
/// every checkpoint holds.
pub const GENERATOR_PREFIX: &str = "generator";
/// Prefix of the generator being trained (not averaged), in training checkpoints only.
pub const TRAINING_GENERATOR_PREFIX: &str = "generator_train";

/// The metadata of a checkpoint of `config`: the format tag, the config, and `extra`
/// entries (a training run's counters).
pub fn metadata(config: &Config, extra: &[(&str, String)]) -> Result<BTreeMap<String, String>> {
    let mut metadata = BTreeMap::from([
        (FORMAT_KEY.to_string(), FORMAT.to_string()),
        (CONFIG_KEY.to_string(), serde_json::to_string(config)?),
    ]);
    for (key, value) in extra {
        metadata.insert(key.to_string(), value.clone());
    }
    Ok(metadata)
}

/// The config stored in a checkpoint's metadata, validated.
pub fn config_of(file: &Checkpoint, path: &Path) -> Result<Config> {
    match file.metadata.get(FORMAT_KEY) {
        Some(f) if f == FORMAT => {}
        other => bail!(
            "{}: not an avatargen checkpoint (format {other:?})",
            path.display()
        ),
    }
    let text = file.metadata.get(CONFIG_KEY).with_context(|| {
        format!(
            "{}: checkpoint has no `{CONFIG_KEY}` metadata",
            path.display()
        )
    })?;
    let config: Config = serde_json::from_str(text)
        .with_context(|| format!("{}: the stored config is invalid", path.display()))?;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: stored config: {e}", path.display()))?;
    Ok(config)
}

/// The contents of a checkpoint file.
#[derive(Debug)]
pub struct Checkpoint {
    pub metadata: BTreeMap<String, String>,
    /// Tensors by name, on the CPU.
    pub tensors: BTreeMap<String, Tensor>,
}

/// Writes `tensors` and `metadata` to `path` atomically.
pub fn save(
    path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    let mut header = Map::new();
    let mut data: Vec<u8> = Vec::new();
    for (name, tensor) in tensors {
        let t = tensor
            .detach()
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous();
        let numel = t.numel();
        let mut values = vec![0f32; numel];
        t.view([-1]).copy_data(&mut values, numel);
        let start = data.len();
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        header.insert(
            name.clone(),
            json!({"dtype": "F32", "shape": t.size(), "data_offsets": [start, data.len()]}),
        );
    }
    header.insert("__metadata__".into(), json!(metadata));
    let mut header_bytes = serde_json::to_vec(&Value::Object(header))?;
    // Pad so the data starts 8-byte aligned (the format allows trailing spaces).
    while (header_bytes.len() + 8) % 8 != 0 {
        header_bytes.push(b' ');
    }
    let mut bytes = Vec::with_capacity(8 + header_bytes.len() + data.len());
    bytes.extend_from_slice(&(header_bytes.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&header_bytes);
    bytes.extend_from_slice(&data);
    write_atomic(path, &bytes)
}

/// The string metadata of a checkpoint, from its header alone (the tensors are not read).
pub fn read_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    use std::io::Read;
    let bad = |message: String| anyhow::anyhow!("{}: {message}", path.display());
    let mut file = std::fs::File::open(path)
        .with_context(|| format!("cannot read checkpoint {}", path.display()))?;
    let size = file.metadata()?.len();
    let mut length = [0u8; 8];
    file.read_exact(&mut length)
        .map_err(|_| bad("too short to be a safetensors checkpoint".into()))?;
    let header_len = u64::from_le_bytes(length);
    if header_len > size.saturating_sub(8) {
        return Err(bad(format!(
            "header length {header_len} runs past the end of the file (truncated?)"
        )));
    }
    let mut header = vec![0u8; header_len as usize];
    file.read_exact(&mut header)?;
    let header: Value = serde_json::from_slice(&header)
        .map_err(|e| bad(format!("header is not valid JSON: {e}")))?;
    let mut metadata = BTreeMap::new();
    if let Some(object) = header.get("__metadata__").and_then(Value::as_object) {
        for (k, v) in object {
            let v = v
                .as_str()
                .ok_or_else(|| bad(format!("metadata `{k}` is not a string")))?;
            metadata.insert(k.clone(), v.to_string());
        }
    }
    Ok(metadata)
}

/// Reads a checkpoint, validating the header and every tensor's byte range.
pub fn read(path: &Path) -> Result<Checkpoint> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("cannot read checkpoint {}", path.display()))?;
    let bad = |message: String| anyhow::anyhow!("{}: {message}", path.display());
    if bytes.len() < 8 {
        return Err(bad("too short to be a safetensors checkpoint".into()));
    }
    let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    if header_len > bytes.len() - 8 {
        return Err(bad(format!(
            "header length {header_len} runs past the end of the file (truncated?)"
        )));
    }
    let header: Value = serde_json::from_slice(&bytes[8..8 + header_len])
        .map_err(|e| bad(format!("header is not valid JSON: {e}")))?;
    let header = header
        .as_object()
        .ok_or_else(|| bad("header is not a JSON object".into()))?;
    let data = &bytes[8 + header_len..];
    let mut metadata = BTreeMap::new();
    let mut tensors = BTreeMap::new();
    for (name, entry) in header {
        if name == "__metadata__" {
            let object = entry
                .as_object()
                .ok_or_else(|| bad("`__metadata__` is not an object".into()))?;
            for (k, v) in object {
                let v = v
                    .as_str()
                    .ok_or_else(|| bad(format!("metadata `{k}` is not a string")))?;
                metadata.insert(k.clone(), v.to_string());
            }
            continue;
        }
        let field = |key: &str| {
            entry
                .get(key)
                .ok_or_else(|| bad(format!("tensor `{name}` has no `{key}`")))
        };
        if field("dtype")?.as_str() != Some("F32") {
            return Err(bad(format!("tensor `{name}` is not F32")));
        }
        let shape: Vec<i64> = serde_json::from_value(field("shape")?.clone())
            .map_err(|_| bad(format!("tensor `{name}` has a malformed shape")))?;
        let offsets: [usize; 2] = serde_json::from_value(field("data_offsets")?.clone())
            .map_err(|_| bad(format!("tensor `{name}` has malformed data_offsets")))?;
        // The declared size, refused rather than overflowing (a corrupt header can
        // claim any shape).
        let bytes_declared = shape
            .iter()
            .try_fold(4u64, |n, &s| u64::try_from(s).ok().and_then(|s| n.checked_mul(s)))
            .filter(|&n| n <= data.len() as u64)
            .ok_or_else(|| {
                bad(format!(
                    "tensor `{name}`: shape {shape:?} declares more than the file's {} data bytes (corrupt)",
                    data.len()
                ))
            })? as usize;
        if offsets[1] < offsets[0]
            || offsets[1] > data.len()
            || offsets[1] - offsets[0] != bytes_declared
        {
            return Err(bad(format!(
                "tensor `{name}`: data_offsets {offsets:?} do not fit shape {shape:?} in {} data bytes (truncated or corrupt)",
                data.len()
            )));
        }
        let values: Vec<f32> = data[offsets[0]..offsets[1]]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        if values.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("tensor `{name}` holds NaN or infinite values")));
        }
        tensors.insert(
            name.clone(),
            Tensor::from_slice(&values).view(shape.as_slice()),
        );
    }
    Ok(Checkpoint { metadata, tensors })
}

/// All variables of `vs` under `prefix.` (trainable or not).
pub fn named_variables(vs: &nn::VarStore, prefix: &str) -> BTreeMap<String, Tensor> {
    vs.variables()
        .into_iter()
        .map(|(name, t)| (format!("{prefix}.{name}"), t))
        .collect()
}

/// Copies the tensors under `prefix.` into `vs`, requiring exactly its variables with
/// their shapes; the error lists what is missing, unexpected or of the wrong shape.
pub fn load_into(
    checkpoint: &Checkpoint,
    prefix: &str,
    vs: &mut nn::VarStore,
    path: &Path,
) -> Result<()> {
    let variables = vs.variables();
    let lead = format!("{prefix}.");
    let mut problems = Vec::new();
    for (name, var) in &variables {
        match checkpoint.tensors.get(&format!("{lead}{name}")) {
            None => problems.push(format!("missing `{lead}{name}`")),
            Some(t) if t.size() != var.size() => problems.push(format!(
                "`{lead}{name}` has shape {:?}, the model needs {:?}",
                t.size(),
                var.size()
            )),
            Some(_) => {}
        }
    }
    for name in checkpoint.tensors.keys() {
        if let Some(rest) = name.strip_prefix(&lead) {
            if !variables.contains_key(rest) {
                problems.push(format!("unexpected `{name}`"));
            }
        }
    }
    if !problems.is_empty() {
        let shown: Vec<&String> = problems.iter().take(8).collect();
        bail!(
            "{}: does not match the model ({} problems): {}{}",
            path.display(),
            problems.len(),
            shown
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join("; "),
            if problems.len() > 8 { "; ..." } else { "" }
        );
    }
    tch::no_grad(|| {
        for (name, mut var) in variables {
            let source = &checkpoint.tensors[&format!("{lead}{name}")];
            var.copy_(&source.to_device(var.device()).to_kind(var.kind()));
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint file of one tensor entry with `shape` and `offsets`, and 16 data bytes.
    fn file_with(dir: &Path, shape: &str, offsets: &str) -> std::path::PathBuf {
        let header =
            format!(r#"{{"t":{{"dtype":"F32","shape":{shape},"data_offsets":{offsets}}}}}"#);
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(&[0u8; 16]);
        let path = dir.join("bad.safetensors");
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn a_shape_that_overflows_the_size_computation_is_refused_naming_the_file_and_tensor() {
        let dir = tempfile::tempdir().unwrap();
        let good = file_with(dir.path(), "[2,2]", "[0,16]");
        assert_eq!(read(&good).unwrap().tensors["t"].size(), vec![2, 2]);
        for (shape, offsets) in [
            ("[4294967296,4294967296]", "[0,16]"),
            ("[9223372036854775807,2]", "[0,16]"),
            // 4 x (2^62 + 1) elements wrap to 4 in 64 bits: the old check passed it and
            // libtorch's view then panicked.
            ("[4611686018427387905,4]", "[0,16]"),
            ("[2,-2]", "[0,16]"),
            ("[1000000]", "[0,16]"),
        ] {
            let path = file_with(dir.path(), shape, offsets);
            let e = read(&path).unwrap_err().to_string();
            assert!(
                e.contains("bad.safetensors") && e.contains("tensor `t`"),
                "{shape}: {e}"
            );
        }
        let path = file_with(dir.path(), "[2,2]", "[8,24]");
        assert!(read(&path)
            .unwrap_err()
            .to_string()
            .contains("data_offsets"));
    }
}
