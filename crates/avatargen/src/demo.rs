//! `avatargen demo`: what `make demo` shows. Until the trained-avatar demo lands, it
//! renders the bundled default body in a few SMPL poses and shapes from several views.

use crate::atomic::write_atomic;
use crate::image_io::{grid, write_gif, write_png};
use crate::preview::{render_view, render_views, PreviewSettings, SKIN_COLOUR};
use anyhow::{Context, Result};
use avatargen_body::assets::asset_path;
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::Path;
use tch::{Device, Kind};

/// The pose files under `assets/poses/` the demo shows, in order.
pub const DEMO_POSES: [&str; 6] = ["t_pose", "a_pose", "walk", "wave", "contrapposto", "squat"];

pub fn load_asset_pose(name: &str) -> Result<BodyPose> {
    let path = asset_path(&format!("poses/{name}.json"))?;
    Ok(BodyPose::from_json_file(&path)?)
}

/// Renders the default body into `out`: `poses.png` (rows poses, columns views),
/// `shapes.png` (first shape coefficients at ±2), `turntable.gif`, and `index.html`.
pub fn run_body_demo(out: &Path, views: usize, resolution: usize) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let model = BodyModel::load_named("default")?;
    let settings = PreviewSettings {
        resolution,
        ..PreviewSettings::default()
    };
    let render = |pose: &BodyPose| -> Result<avatargen_geometry::TriMesh> {
        let params = BodyParams::from_poses(
            std::slice::from_ref(pose),
            model.num_betas(),
            Device::Cpu,
            Kind::Float,
        );
        let output = model.forward(&params);
        Ok(model.mesh(&output.vertices, 0)?)
    };
    let bar = ProgressBar::new((DEMO_POSES.len() * views + 4 * 2 + 24) as u64).with_style(
        ProgressStyle::with_template("{msg:12} {bar:40} {pos}/{len} [{elapsed}]")?,
    );
    bar.set_message("poses");
    let mut tiles = Vec::new();
    for name in DEMO_POSES {
        let mesh = render(&load_asset_pose(name)?)?;
        let colours = vec![SKIN_COLOUR; mesh.positions.len()];
        for image in render_views(&mesh, &colours, views, &settings)? {
            tiles.push(image);
            bar.inc(1);
        }
    }
    write_png(
        &out.join("poses.png"),
        &grid(&tiles, views, 4, [255, 255, 255])?,
    )?;
    bar.set_message("shapes");
    let mut shape_tiles = Vec::new();
    for coefficient in 0..4.min(model.num_betas()) {
        for value in [-2.0f32, 2.0] {
            let mut pose = load_asset_pose("a_pose")?;
            pose.betas = vec![0.0; model.num_betas()];
            pose.betas[coefficient] = value;
            let mesh = render(&pose)?;
            let colours = vec![SKIN_COLOUR; mesh.positions.len()];
            shape_tiles.push(render_view(&mesh, &colours, 0.0, &settings)?);
            bar.inc(1);
        }
    }
    write_png(
        &out.join("shapes.png"),
        &grid(&shape_tiles, 2, 4, [255, 255, 255])?,
    )?;
    bar.set_message("turntable");
    let mesh = render(&load_asset_pose("contrapposto")?)?;
    let colours = vec![SKIN_COLOUR; mesh.positions.len()];
    let frames = (0..24)
        .map(|i| {
            bar.inc(1);
            render_view(
                &mesh,
                &colours,
                i as f32 / 24.0 * std::f32::consts::TAU,
                &settings,
            )
        })
        .collect::<Result<Vec<_>>>()?;
    write_gif(&out.join("turntable.gif"), &frames, 80)?;
    bar.finish_with_message("done");
    let html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>avatargen demo</title></head>\
<body style=\"font-family:sans-serif;max-width:1100px;margin:auto\"><h1>avatargen: the default body</h1>\
<p>The free default body (built from anny / MakeHuman, see assets/body/CREDITS.md) driven by SMPL poses \
({poses}), {views} views each.</p><img src=\"poses.png\" style=\"max-width:100%\">\
<h2>Shape coefficients</h2><p>Rows: coefficients 0..3; columns: -2, +2.</p><img src=\"shapes.png\">\
<h2>Turntable</h2><img src=\"turntable.gif\"></body></html>\n",
        poses = DEMO_POSES.join(", "),
    );
    write_atomic(&out.join("index.html"), html.as_bytes())?;
    Ok(())
}
