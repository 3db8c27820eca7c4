//! Loading the bundled BlazePose networks: where they are, and tract's load with the
//! input and output shapes this module's decoders assume checked once, at load.

use anyhow::{ensure, Result};
use std::path::{Path, PathBuf};
use tract_onnx::prelude::*;

/// The path of a network committed in `assets/` (`asset` relative to it).
pub fn bundled_path(asset: &str) -> Result<PathBuf> {
    avatargen_body::assets::asset_path(asset).map_err(|e| {
        anyhow::anyhow!(
            "{e}. The file is committed in the repository (assets/keypoints/); \
             tools/convert_blazepose.py regenerates it (see tools/README.md)"
        )
    })
}

/// An ONNX network with one `1 × side × side × 3` float input (NHWC), run for the named
/// outputs, each of which must have the given shape.
pub fn load(
    path: &Path,
    side: usize,
    outputs: &[(&str, Vec<usize>)],
) -> Result<Arc<TypedRunnableModel>> {
    ensure!(path.is_file(), "no such file");
    let model = tract_onnx::onnx()
        .model_for_path(path)
        .map_err(|e| anyhow::anyhow!("not a readable ONNX model: {e}"))?
        .with_input_fact(0, f32::fact([1, side, side, 3]).into())
        .map_err(|e| anyhow::anyhow!("input 0 is not a 1×{side}×{side}×3 float image: {e}"))?
        .with_outputs_by_name(outputs.iter().map(|(name, _)| *name))
        .map_err(|e| anyhow::anyhow!("outputs: {e}"))?
        .into_optimized()
        .map_err(|e| anyhow::anyhow!("cannot type or optimise the network: {e}"))?
        .into_runnable()
        .map_err(|e| anyhow::anyhow!("cannot plan the network: {e}"))?;
    for (ix, (name, shape)) in outputs.iter().enumerate() {
        let fact = model
            .model()
            .output_fact(ix)
            .map_err(|e| anyhow::anyhow!("output {name}: {e}"))?;
        let got: Option<Vec<usize>> = fact.shape.as_concrete().map(|s| s.to_vec());
        ensure!(
            got.as_ref() == Some(shape),
            "output `{name}` has shape {:?}, expected {shape:?}",
            fact.shape
        );
    }
    Ok(model)
}
