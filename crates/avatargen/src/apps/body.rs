//! `avatargen body` and the demo's body pages: a body model posed and shaped, as a mesh
//! and as shaded views around it. One path from pose to mesh to views serves both.

use super::preview::{render_view, render_views, PreviewSettings, SKIN_COLOUR};
use crate::io::images::{grid, write_png, RgbImage};
use anyhow::{bail, Context, Result};
use avatargen_body::phenotype::{phenotype_betas, Phenotype};
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use avatargen_geometry::TriMesh;
use std::path::{Path, PathBuf};
use tch::{Device, Kind};

/// The mesh of `model` in `pose`, with vertex normals.
pub fn posed_mesh(model: &BodyModel, pose: &BodyPose) -> Result<TriMesh> {
    let params = BodyParams::from_poses(
        std::slice::from_ref(pose),
        model.num_betas(),
        Device::Cpu,
        Kind::Float,
    );
    let output = tch::no_grad(|| model.forward(&params));
    let mut mesh = model.mesh(&output.vertices, 0)?;
    mesh.compute_normals();
    Ok(mesh)
}

/// `views` skin-coloured renders of `mesh` evenly spaced in yaw, from the front.
pub fn body_views(
    mesh: &TriMesh,
    views: usize,
    settings: &PreviewSettings,
) -> Result<Vec<RgbImage>> {
    render_views(
        mesh,
        &vec![SKIN_COLOUR; mesh.positions.len()],
        views,
        settings,
    )
}

/// One skin-coloured render of `mesh` at `yaw`.
pub fn body_view(mesh: &TriMesh, yaw: f32, settings: &PreviewSettings) -> Result<RgbImage> {
    render_view(
        mesh,
        &vec![SKIN_COLOUR; mesh.positions.len()],
        yaw,
        settings,
    )
}

/// What `avatargen body` is asked for.
#[derive(Debug, Clone)]
pub struct BodyRequest {
    /// `default` or an SMPL-format `.npz`.
    pub model: String,
    /// A JSON pose file; the rest pose when absent.
    pub pose: Option<PathBuf>,
    /// Shape coefficients replacing the pose file's.
    pub betas: Option<Vec<f32>>,
    /// A description such as `gender=0.2,height=0.8` replacing the betas.
    pub phenotype: Option<String>,
    pub views: usize,
    pub resolution: usize,
    /// A mesh file (`.obj`, `.ply`, `.glb`), or a folder for `body.glb` and renders.
    pub out: PathBuf,
}

/// What `avatargen body` wrote.
#[derive(Debug, Clone)]
pub struct BodyWritten {
    pub out: PathBuf,
    /// Renders written (0 for a mesh file).
    pub views: usize,
}

/// Whether `path` names a mesh file (`.obj`, `.ply`, `.glb`, any case) rather than a
/// folder; any other extension is refused unless that folder already exists, so that
/// `--out body.stl` is an error and not a folder named `body.stl`.
fn is_mesh_file(path: &Path) -> Result<bool> {
    let Some(extension) = path.extension().and_then(|e| e.to_str()) else {
        return Ok(false);
    };
    if avatargen_geometry::io::MeshFormat::from_path(path).is_ok() {
        return Ok(true);
    }
    if path.is_dir() {
        return Ok(false);
    }
    bail!(
        "--out {}: `.{extension}` is not a mesh format avatargen writes (.obj, .ply or .glb); a folder for the renders takes a name without an extension",
        path.display()
    )
}

pub fn run(request: &BodyRequest) -> Result<BodyWritten> {
    let model = BodyModel::load_named(&request.model)?;
    let mut pose = match &request.pose {
        Some(path) => BodyPose::from_json_file(path)?,
        None => BodyPose::default(),
    };
    if let Some(betas) = &request.betas {
        if let Some(bad) = betas.iter().find(|b| !b.is_finite()) {
            bail!("--betas: {bad} is not a finite number");
        }
        pose.betas = betas.clone();
    }
    if let Some(spec) = &request.phenotype {
        pose.betas = phenotype_betas(&model, &Phenotype::parse(spec)?)?;
    }
    let out = &request.out;
    let to_mesh_file = is_mesh_file(out)?;
    let mesh = posed_mesh(&model, &pose)?;
    if to_mesh_file {
        avatargen_geometry::io::write_mesh(out, &mesh)
            .with_context(|| format!("cannot write {}", out.display()))?;
        return Ok(BodyWritten {
            out: out.clone(),
            views: 0,
        });
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut coloured = mesh.clone();
    coloured.colors = Some(vec![SKIN_COLOUR; mesh.positions.len()]);
    avatargen_geometry::io::write_mesh(out.join("body.glb"), &coloured)?;
    let settings = PreviewSettings {
        resolution: request.resolution,
        ..PreviewSettings::default()
    };
    let views = body_views(&mesh, request.views.max(1), &settings)?;
    for (i, view) in views.iter().enumerate() {
        write_png(&out.join(format!("view_{i:02}.png")), view)?;
    }
    write_png(
        &out.join("views.png"),
        &grid(&views, views.len(), 4, [255, 255, 255])?,
    )?;
    Ok(BodyWritten {
        out: out.clone(),
        views: views.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_is_a_mesh_file_a_folder_or_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(is_mesh_file(&dir.path().join("body.GLB")).unwrap());
        assert!(is_mesh_file(&dir.path().join("b.obj")).unwrap());
        assert!(!is_mesh_file(&dir.path().join("renders")).unwrap());
        let e = is_mesh_file(&dir.path().join("body.stl"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("body.stl") && e.contains(".glb"), "{e}");
        // An existing folder with a dot in its name is still a folder.
        let dotted = dir.path().join("run.v2");
        std::fs::create_dir(&dotted).unwrap();
        assert!(!is_mesh_file(&dotted).unwrap());
    }
}
