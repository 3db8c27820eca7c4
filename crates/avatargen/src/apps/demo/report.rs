//! The demo's HTML reports: the page of the whole demo (curves, measures, pictures) and
//! the page of the default body.

use super::DEMO_POSES;
use crate::evaluation::Evaluation;
use anyhow::{Context, Result};
use std::path::Path;

/// What the demo's page shows besides its pictures.
pub struct DemoReport<'a> {
    pub images: usize,
    pub resolution: usize,
    pub minutes: f64,
    pub before: &'a Evaluation,
    pub after: &'a Evaluation,
    /// The training run's `metrics.jsonl`.
    pub metrics: &'a Path,
    /// Frames a second `animate` rendered the walk at.
    pub animation_fps: f64,
    /// PSNR (dB) and LPIPS of the inversion of the first training image (none without
    /// the VGG16 weights).
    pub inversion: Option<(f64, f64)>,
    /// The text edits, when the demo had a CLIP.
    pub edit: Option<&'a crate::apps::edit::EditReport>,
}

/// `index.html` of the demo folder (its pictures at the paths the demo writes).
pub fn demo_html(report: &DemoReport) -> Result<String> {
    let curves = loss_curves_svg(report.metrics)?;
    let evaluation = evaluation_curves_html(report.metrics)?;
    let (before, after) = (report.before, report.after);
    let row = |name: &str, b: f64, a: f64| {
        format!("<tr><td>{name}</td><td>{b:.3}</td><td>{a:.3}</td></tr>")
    };
    Ok(format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>avatargen demo</title>\
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}img{{max-width:100%;image-rendering:pixelated}}td,th{{padding:2px 10px}}</style></head><body>\
<h1>avatargen demo</h1><p>{images} synthetic clothed people at {res}², the <code>tiny</code> config trained for {minutes:.1} minutes on this machine.</p>\
<h2>Training curves</h2>{curves}{evaluation}\
<h2>Before and after training</h2><table><tr><th></th><th>before</th><th>after</th></tr>{iou}{holes}{colour}{detail}{diversity}</table>\
<p>Mask IoU: rendered opacity &gt; 0.5 against the posed body's silhouette, over 8 labels. Holes: share of the silhouette's pixels rendered with opacity below 0.5. Colour distance: total variation between 4x4x4 RGB histograms of generated and training images (0 = same colours). Detail inside the body: mean luminance step (8-bit units) between neighbouring pixels at least 2 px inside the body's silhouette, the training images' in brackets; flat colour scores near 0, garment edges, stripes and checks raise it. Diversity: mean pairwise RMS distance (at 32², colours in [0, 1]) between {seeds} seeds rendered at the first training label; a generator that ignores its latent scores near 0.</p>\
<h2>Avatars</h2><p>Rows seeds, columns views (A-pose).</p><img src=\"avatars/grid.png\"><p><img src=\"avatars/turntable_seed0000.gif\" width=\"192\"> <img src=\"avatars/turntable_seed0001.gif\" width=\"192\"></p>\
<h2>Re-posing</h2><img src=\"reposing.gif\" width=\"192\">\
<h2>Animation</h2><p>Seed 0 driven by the built-in walk (<code>avatargen animate --motion walk --camera orbit</code>), rendered at {animation_fps:.1} frames a second from one synthesis of its tri-plane.</p><img src=\"animation/animation.gif\" width=\"192\"><img src=\"animation/frames.png\">\
<h2>Disentanglement</h2><p>Twelve seeds under one pose and shape (appearance follows z):</p><img src=\"disentangle_seeds.png\"><p>One seed under the demo poses (the body follows p, the person stays):</p><img src=\"disentangle_poses.png\"><h2>Re-shaping</h2><p>Columns: β0 −2, 0, +2 then β2 −2, +2.</p><img src=\"avatar_shapes.png\">\
<h2>Mesh</h2><p><a href=\"avatar.glb\">avatar.glb</a> (marching cubes of d, coloured by the colour branch). <a href=\"avatar_rigged.glb\">avatar_rigged.glb</a>: the canonical avatar skinned to the 24-joint skeleton with the walk as its animation (<code>mesh --rigged --motion walk</code>; opens in Blender, Unity, three.js).</p>\
<h2>Reconstruction from one image</h2>{inversion}\
<h2>Text-guided editing</h2>{edit}\
<h2>Training data</h2><img src=\"run/snapshot_latest.png\"><p>Latest snapshot (EMA generator, fixed seeds and labels).</p>\
<h2>The default body</h2><img src=\"body/poses.png\"></body></html>\n",
        images = report.images,
        res = report.resolution,
        minutes = report.minutes,
        animation_fps = report.animation_fps,
        inversion = match report.inversion {
            Some((psnr, lpips)) => format!("<p>The first training image inverted (<code>avatargen invert</code>, 300 steps on w, MSE + LPIPS): PSNR {psnr:.2} dB, LPIPS {lpips:.4}. Photo, reconstruction, difference; then new views, poses and shapes of the recovered person, and the person walking.</p><img src=\"inversion/reconstruction.png\"><img src=\"inversion/views.png\"><img src=\"inversion/poses.png\"><img src=\"inversion/shapes.png\"><img src=\"inversion/animation/animation.gif\" width=\"192\">"),
            None => "<p>Not run: LPIPS needs the VGG16 weights (<code>make weights</code>).</p>".to_string(),
        },
        edit = match report.edit {
            Some(e) => format!(
                "<p>Seed 0, then each prompt in turn (<code>avatargen edit</code>; rows: the seed, then each prompt; columns: two poses from two views). CLIP similarity: {}.</p><img src=\"edit/edits.png\">",
                e.prompts
                    .iter()
                    .map(|p| format!("“{}” {:.3} → {:.3}", p.text, p.similarity_before, p.similarity_after))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            None => "<p>Not run: it needs a TorchScript CLIP (<code>avatargen demo --clip FILE</code>; see the README, \"Text-guided editing\").</p>".to_string(),
        },
        iou = row("mask IoU", before.mask_iou, after.mask_iou),
        holes = row("holes in the body", before.hole_fraction, after.hole_fraction),
        colour = row("colour distance", before.colour_distance, after.colour_distance),
        detail = row(
            &format!("detail inside the body (training images: {:.1})", after.interior_real.gradient),
            before.interior.gradient,
            after.interior.gradient
        ),
        diversity = row("diversity across seeds", before.diversity, after.diversity),
        seeds = crate::evaluation::DIVERSITY_SEEDS,
    ))
}

/// The metrics the run computed at its snapshots (`train --metrics`), one chart each,
/// or a line saying how to get them.
pub fn evaluation_curves_html(metrics: &Path) -> Result<String> {
    let rows =
        crate::apps::evaluate::read_evaluations(&[metrics.to_path_buf()]).unwrap_or_default();
    if rows.is_empty() {
        return Ok("<p>No metrics during training: <code>make weights</code> converts the VGG16 weights that FD-VGG16 needs.</p>".into());
    }
    Ok(format!(
        "<h3>Metrics at snapshots</h3>{}<p>FD-VGG16: Fréchet distance between VGG16 features (relu5_3, averaged) of generated images, their labels drawn from the training set, and the training images; KID in the same features. Few images, so noisy; lower is better. Not FID (Inception-v3): see the README.</p>",
        super::super::evaluate::curve_svg(&rows)?
    ))
}

/// `index.html` of the default body's folder.
pub fn body_html(views: usize) -> String {
    format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>avatargen demo</title></head>\
<body style=\"font-family:sans-serif;max-width:1100px;margin:auto\"><h1>avatargen: the default body</h1>\
<p>The free default body (built from anny / MakeHuman, see assets/body/CREDITS.md) driven by SMPL poses \
({poses}), {views} views each.</p><img src=\"poses.png\" style=\"max-width:100%\">\
<h2>Shape coefficients</h2><p>Rows: coefficients 0..3; columns: -2, +2.</p><img src=\"shapes.png\">\
<h2>Turntable</h2><img src=\"turntable.gif\"></body></html>\n",
        poses = DEMO_POSES.join(", "),
    )
}

/// The generator and discriminator losses of a run as an inline SVG (moving averages).
pub fn loss_curves_svg(metrics: &Path) -> Result<String> {
    let text = std::fs::read_to_string(metrics)
        .with_context(|| format!("cannot read {}", metrics.display()))?;
    // Training steps only: snapshot evaluations share the log.
    let rows: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|r| r.get("step").is_some())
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
