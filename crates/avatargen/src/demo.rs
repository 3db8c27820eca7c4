//! `avatargen demo`: what `make demo` shows. It synthesises a small dataset, trains the
//! `tiny` config for a bounded time, then renders avatars from many views, in new poses
//! and shapes, extracts a mesh, and writes `index.html` with the curves and the before /
//! after measures. `run_body_demo` shows the bundled default body on its own.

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

#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub out: std::path::PathBuf,
    /// Wall-clock budget of the training, minutes.
    pub minutes: f64,
    pub images: usize,
    pub resolution: usize,
    pub seed: u64,
}

/// The whole demo (see the module notes).
pub fn run_demo(options: &DemoOptions) -> Result<()> {
    use crate::config::Config;
    use crate::data::{synthesize, Dataset, OpenOptions, SynthOptions};
    use crate::evaluation::evaluate;
    use crate::train::{run, TrainOptions, Trainer};
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let device = tch::Device::cuda_if_available();
    let data = out.join("data");
    eprintln!(
        "1/5 synthesising {} images at {}²",
        options.images, options.resolution
    );
    synthesize(&SynthOptions {
        out: data.clone(),
        count: options.images,
        resolution: options.resolution,
        seed: options.seed,
        overwrite: true,
        ..SynthOptions::default()
    })?;
    let mut config = Config::tiny();
    config.generator.image_resolution = options.resolution;
    let dataset = Dataset::open(&data, &OpenOptions::default())?;
    let untrained = Trainer::new(&config, options.seed, device)?;
    let before = evaluate(&untrained.ema, &untrained.context, &dataset, 8, device)?;
    drop(untrained);
    eprintln!(
        "2/5 training the tiny config for {:.1} minutes",
        options.minutes
    );
    let run_dir = out.join("run");
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir)
            .with_context(|| format!("cannot clear {}", run_dir.display()))?;
    }
    let trainer = run(&TrainOptions {
        data: data.clone(),
        out: run_dir.clone(),
        config,
        kimg: 1e6,
        minutes: Some(options.minutes),
        resume: false,
        seed: options.seed,
        device,
        progress: true,
    })?;
    let after = evaluate(&trainer.ema, &trainer.context, &dataset, 8, device)?;
    drop(trainer);
    eprintln!("3/5 rendering avatars");
    let model =
        crate::model::GeneratorModel::load(&run_dir.join(crate::train::CHECKPOINT_FILE), device)?;
    let a_pose = load_asset_pose("a_pose")?;
    crate::generate::run(
        &model,
        &crate::generate::GenerateRequest {
            seeds: (0..6).collect(),
            views: 6,
            pose: a_pose.clone(),
            truncation: 0.7,
            gif_frames: 24,
            out: out.join("avatars"),
        },
    )?;
    reposing_gif(&model, &out.join("reposing.gif"))?;
    shapes_grid(&model, &a_pose, &out.join("avatar_shapes.png"))?;
    eprintln!("4/5 extracting a mesh");
    let mesh = crate::mesh_export::extract(
        &model,
        0,
        &crate::mesh_export::MeshSpace::Posed(a_pose),
        128,
        0.7,
    )?;
    avatargen_geometry::io::write_mesh(out.join("avatar.glb"), &mesh)?;
    eprintln!("5/5 the default body and the report");
    run_body_demo(&out.join("body"), 6, 160)?;
    let curves = loss_curves_svg(&run_dir.join(crate::train::METRICS_FILE))?;
    let measures = serde_json::json!({"before": before, "after": after});
    write_atomic(
        &out.join("measures.json"),
        serde_json::to_string_pretty(&measures)?.as_bytes(),
    )?;
    let row = |name: &str, b: f64, a: f64| {
        format!("<tr><td>{name}</td><td>{b:.3}</td><td>{a:.3}</td></tr>")
    };
    let html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>avatargen demo</title>\
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}img{{max-width:100%;image-rendering:pixelated}}td,th{{padding:2px 10px}}</style></head><body>\
<h1>avatargen demo</h1><p>{images} synthetic clothed people at {res}², the <code>tiny</code> config trained for {minutes:.1} minutes on this machine.</p>\
<h2>Training curves</h2>{curves}\
<h2>Before and after training</h2><table><tr><th></th><th>before</th><th>after</th></tr>{iou}{colour}</table>\
<p>Mask IoU: rendered opacity &gt; 0.5 against the posed body's silhouette, over 8 labels. Colour distance: total variation between 4x4x4 RGB histograms of generated and training images (0 = same colours).</p>\
<h2>Avatars</h2><p>Rows seeds, columns views (A-pose).</p><img src=\"avatars/grid.png\"><p><img src=\"avatars/turntable_seed0000.gif\" width=\"192\"> <img src=\"avatars/turntable_seed0001.gif\" width=\"192\"></p>\
<h2>Re-posing</h2><img src=\"reposing.gif\" width=\"192\"><h2>Re-shaping</h2><p>Columns: β0 −2, 0, +2 then β2 −2, +2.</p><img src=\"avatar_shapes.png\">\
<h2>Mesh</h2><p><a href=\"avatar.glb\">avatar.glb</a> (marching cubes of d, coloured by the colour branch).</p>\
<h2>Training data</h2><img src=\"run/snapshot_latest.png\"><p>Latest snapshot (EMA generator, fixed seeds and labels).</p>\
<h2>The default body</h2><img src=\"body/poses.png\"></body></html>\n",
        images = options.images,
        res = options.resolution,
        minutes = options.minutes,
        iou = row("mask IoU", before.mask_iou, after.mask_iou),
        colour = row("colour distance", before.colour_distance, after.colour_distance),
    );
    write_atomic(&out.join("index.html"), html.as_bytes())?;
    eprintln!(
        "wrote {} (mask IoU {:.3} → {:.3}, colour distance {:.3} → {:.3})",
        out.join("index.html").display(),
        before.mask_iou,
        after.mask_iou,
        before.colour_distance,
        after.colour_distance
    );
    Ok(())
}

/// Seed 0 walking through the asset poses, from the front.
fn reposing_gif(model: &crate::model::GeneratorModel, path: &Path) -> Result<()> {
    let keys: Vec<BodyPose> = ["a_pose", "walk", "wave", "contrapposto", "squat", "a_pose"]
        .iter()
        .map(|n| load_asset_pose(n))
        .collect::<Result<_>>()?;
    let mut poses = Vec::new();
    for pair in keys.windows(2) {
        for step in 0..6 {
            let t = step as f32 / 6.0;
            let mut p = pair[0].clone();
            for (a, b) in p.body_pose.iter_mut().zip(&pair[1].body_pose) {
                *a += t * (b - *a);
            }
            for k in 0..3 {
                p.global_orient[k] += t * (pair[1].global_orient[k] - p.global_orient[k]);
            }
            poses.push(p);
        }
    }
    let camera = crate::generate::turntable_cameras(model, &keys[0], 1)?.remove(0);
    let options = crate::generator::GenerateOptions::inference(model.config(), 0.7);
    let mut frames = Vec::new();
    for pose in &poses {
        let out = model.render_seed(0, pose, &camera, std::slice::from_ref(&camera), &options)?;
        frames.extend(crate::image_io::images_from_tensor(&out.image)?);
    }
    write_gif(path, &frames, 120)
}

/// Seed 0 with its shape changed.
fn shapes_grid(model: &crate::model::GeneratorModel, pose: &BodyPose, path: &Path) -> Result<()> {
    let camera = crate::generate::turntable_cameras(model, pose, 1)?.remove(0);
    let options = crate::generator::GenerateOptions::inference(model.config(), 0.7);
    let mut tiles = Vec::new();
    for (coefficient, value) in [(0usize, -2.0f32), (0, 0.0), (0, 2.0), (2, -2.0), (2, 2.0)] {
        let mut p = pose.clone();
        p.betas = vec![0.0; 10];
        p.betas[coefficient] = value;
        let out = model.render_seed(0, &p, &camera, std::slice::from_ref(&camera), &options)?;
        tiles.extend(crate::image_io::images_from_tensor(&out.image)?);
    }
    write_png(path, &grid(&tiles, tiles.len(), 2, [255, 255, 255])?)
}

/// The generator and discriminator losses of a run as an inline SVG (moving averages).
pub fn loss_curves_svg(metrics: &Path) -> Result<String> {
    let text = std::fs::read_to_string(metrics)
        .with_context(|| format!("cannot read {}", metrics.display()))?;
    let rows: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let (w, h) = (900.0, 260.0);
    let mut svg = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" style=\"background:#fafafa\">");
    let series = [
        ("generator", "#c0392b"),
        ("discriminator", "#2471a3"),
        ("prior", "#27ae60"),
    ];
    let smooth = |key: &str| -> Vec<f64> {
        let v: Vec<f64> = rows
            .iter()
            .map(|r| r[key].as_f64().unwrap_or(0.0))
            .collect();
        let k = (v.len() / 50).max(1);
        (0..v.len())
            .map(|i| {
                let lo = i.saturating_sub(k);
                v[lo..=i].iter().sum::<f64>() / (i - lo + 1) as f64
            })
            .collect()
    };
    let all: Vec<Vec<f64>> = series.iter().map(|(k, _)| smooth(k)).collect();
    let top = all.iter().flatten().copied().fold(1e-6, f64::max);
    for ((name, colour), values) in series.iter().zip(&all) {
        if values.len() < 2 {
            continue;
        }
        let points: Vec<String> = values
            .iter()
            .enumerate()
            .map(|(i, v)| {
                format!(
                    "{:.1},{:.1}",
                    40.0 + (w - 60.0) * i as f64 / (values.len() - 1) as f64,
                    h - 20.0 - (h - 40.0) * v / top
                )
            })
            .collect();
        svg.push_str(&format!(
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\" points=\"{}\"/>",
            points.join(" ")
        ));
        svg.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" fill=\"{colour}\" font-size=\"12\">{name}</text>",
            w - 120.0,
            20.0 + 15.0 * series.iter().position(|s| s.0 == *name).unwrap_or(0) as f64
        ));
    }
    svg.push_str(&format!("<text x=\"5\" y=\"15\" font-size=\"11\">{top:.2}</text><text x=\"5\" y=\"{}\" font-size=\"11\">0</text><text x=\"40\" y=\"{}\" font-size=\"11\">steps: {}</text></svg>", h - 20.0, h - 5.0, rows.len()));
    Ok(svg)
}
