//! Can the generator draw one person at all? Fits the appearance of one synthetic person
//! (`data synth --lighting flat`, so a colour field in canonical space can match it
//! exactly) with the generator's own renderer, one of three ways:
//!
//! - `canonical`: a free tri-plane and the colour decoder regressed on the person's
//!   colours at points on (and within 3α of) the canonical body, then rendered: what
//!   the tri-plane, the canonical mapping and the volume renderer can show;
//! - `planes`: a free tri-plane and the colour decoder fitted through the renderer to the
//!   person worn in other people's poses and views (L1 on the raw render);
//! - `synthesis`: the same fit through the mapping and synthesis networks from one
//!   fixed z, as the GAN must produce it.
//!
//! Geometry is held at the body's (Δd = 0, no residual deformation, α not trained), so
//! only appearance is fitted. Prints one JSON line: PSNR inside the body on the fitted
//! views and on held-out ones, and the detail inside the body of the renders and of the
//! data (`avatargen::evaluation::interior_detail`); writes `pairs.png` (rows: data, render).
//!
//! ```sh
//! cargo run --release --example fit_one_person -- --fit synthesis --person 22 --out fit
//! ```
//! `--help` lists the flags and their defaults.

use anyhow::{bail, ensure, Context, Result};
use avatargen::config::Config;
use avatargen::data::synth::{garments, pose_batch, Lighting, Person, Synthesizer};
use avatargen::evaluation::{interior_detail, InteriorDetail};
use avatargen::io::images::{write_png, RgbImage};
use avatargen::model::{BodyContext, GenerateOptions, Generator};
use avatargen::stylegan::NoiseMode;
use avatargen_body::pose::BodyPose;
use avatargen_body::BodyModel;
use std::collections::HashMap;
use std::path::PathBuf;
use tch::nn::OptimizerConfig;
use tch::{nn, Device, Kind, Tensor};

/// Held-out poses and views scored after the fit.
const HELD_OUT: usize = 8;
/// The synthetic set's background, which the raw render's must match.
const BACKGROUND: u8 = 236;
/// Canonical points per step of the `canonical` fit.
const POINTS_PER_STEP: i64 = 32768;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fit {
    Canonical,
    Planes,
    Synthesis,
}

struct Args {
    fit: Fit,
    config: String,
    seed: u64,
    person: usize,
    views: usize,
    steps: usize,
    lr: f64,
    betas: (f64, f64),
    batch: usize,
    out: PathBuf,
}

const USAGE: &str = "fit_one_person: can the generator draw one synthetic person?
  --fit canonical|planes|synthesis  what is fitted (planes)
  --config NAME|FILE                the generator's config (tiny)
  --seed N --person N               which person of `data synth --seed N` (7, 22)
  --views N                         poses and views fitted (32)
  --steps N --batch N               Adam steps and views per step (400, 4)
  --lr X --betas B1,B2              Adam (1e-2, or 2e-3 for synthesis; 0.9,0.999)
  --out DIR                         where pairs.png goes (fit_one_person)";

fn parse_args() -> Result<Args> {
    let mut flags: HashMap<String, String> = HashMap::new();
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        if flag == "--help" || flag == "-h" {
            println!("{USAGE}");
            std::process::exit(0);
        }
        let name = flag
            .strip_prefix("--")
            .with_context(|| format!("expected a --flag, got {flag:?}"))?;
        let value = it
            .next()
            .with_context(|| format!("--{name} needs a value"))?;
        flags.insert(name.to_string(), value);
    }
    let mut take = |name: &str, default: &str| flags.remove(name).unwrap_or(default.into());
    fn number<T: std::str::FromStr>(name: &str, v: String) -> Result<T> {
        v.parse()
            .map_err(|_| anyhow::anyhow!("--{name}: {v:?} is not a valid number"))
    }
    let fit = match take("fit", "planes").as_str() {
        "canonical" => Fit::Canonical,
        "planes" => Fit::Planes,
        "synthesis" => Fit::Synthesis,
        other => bail!("--fit: {other:?} is not one of canonical, planes, synthesis"),
    };
    let betas = take("betas", "0.9,0.999");
    let betas = match betas.split_once(',') {
        Some((a, b)) => (number("betas", a.into())?, number("betas", b.into())?),
        None => bail!("--betas: expected B1,B2, got {betas:?}"),
    };
    let args = Args {
        fit,
        config: take("config", "tiny"),
        seed: number("seed", take("seed", "7"))?,
        person: number("person", take("person", "22"))?,
        views: number("views", take("views", "32"))?,
        steps: number("steps", take("steps", "400"))?,
        // Free planes take 1e-2; at that rate the synthesis's first Adam steps can
        // saturate the colour decoder for good, depending on the seed.
        lr: number(
            "lr",
            take(
                "lr",
                if fit == Fit::Synthesis {
                    "2e-3"
                } else {
                    "1e-2"
                },
            ),
        )?,
        betas,
        batch: number("batch", take("batch", "4"))?,
        out: PathBuf::from(take("out", "fit_one_person")),
    };
    if let Some(unknown) = flags.keys().next() {
        bail!("unknown flag --{unknown}");
    }
    ensure!(
        (1..=4096).contains(&args.views) && (1..=64).contains(&args.batch),
        "--views must be 1..=4096 and --batch 1..=64"
    );
    Ok(args)
}

/// (3, H, W) in [−1, 1].
fn image_tensor(image: &RgbImage) -> Tensor {
    Tensor::from_slice(&image.data)
        .view([image.height as i64, image.width as i64, 3])
        .permute([2, 0, 1])
        .to_kind(Kind::Float)
        / 127.5
        - 1.0
}

fn tensor_image(t: &Tensor) -> Result<RgbImage> {
    let (_, h, w) = t.size3()?;
    let bytes = ((t + 1.0) * 127.5)
        .clamp(0.0, 255.0)
        .round()
        .to_kind(Kind::Uint8)
        .permute([1, 2, 0])
        .contiguous()
        .view([-1]);
    RgbImage::new(w as usize, h as usize, Vec::<u8>::try_from(bytes)?)
}

/// Linear RGB in [0, 1] to sRGB in [0, 1], as the synthetic images are encoded.
fn linear_to_srgb(v: &Tensor) -> Tensor {
    let v = v.clamp(0.0, 1.0);
    let low = &v * 12.92;
    let high = v.pow_tensor_scalar(1.0 / 2.4) * 1.055 - 0.055;
    low.where_self(&v.le(0.003_130_8), &high)
}

/// The person's colour at random points of the canonical body's triangles, offset along
/// their normals by up to `band` (the shell the volume renderer integrates over).
struct CanonicalColours {
    corners: [Tensor; 3],
    colours: [Tensor; 3],
    normals: Tensor,
}

impl CanonicalColours {
    fn new(context: &BodyContext, model: &BodyModel, vertex_colours: &[[f32; 3]]) -> Self {
        let colours = Tensor::from_slice(vertex_colours.as_flattened()).view([-1, 3]);
        let faces: Vec<i64> = model
            .faces
            .as_flattened()
            .iter()
            .map(|&i| i as i64)
            .collect();
        let faces = Tensor::from_slice(&faces).view([-1, 3]);
        let vertices = context.canonical.vertices.to_kind(Kind::Float);
        let pick = |t: &Tensor, k: i64| t.index_select(0, &faces.select(1, k));
        let corners = [0, 1, 2].map(|k| pick(&vertices, k));
        let normals = (&corners[1] - &corners[0]).cross(&(&corners[2] - &corners[0]), -1);
        let normals = &normals / normals.norm_scalaropt_dim(2.0, [-1], true).clamp_min(1e-12);
        CanonicalColours {
            colours: [0, 1, 2].map(|k| pick(&colours, k)),
            corners,
            normals,
        }
    }

    /// (points (n, 3) in metres, their sRGB colours (n, 3) in [0, 1]).
    fn sample(&self, n: i64, band: f64) -> (Tensor, Tensor) {
        let opts = (Kind::Float, Device::Cpu);
        let face = Tensor::randint(self.normals.size()[0], [n], (Kind::Int64, Device::Cpu));
        let s = Tensor::rand([n, 1], opts).sqrt();
        let t = Tensor::rand([n, 1], opts);
        let weights = [1.0 - &s, &s * (1.0 - &t), &s * &t];
        let blend = |corners: &[Tensor; 3]| {
            (0..3)
                .map(|k| corners[k].index_select(0, &face) * &weights[k])
                .reduce(|a, b| a + b)
                .expect("three corners")
        };
        let offset = (Tensor::rand([n, 1], opts) * 2.0 - 1.0) * band;
        let points = blend(&self.corners) + self.normals.index_select(0, &face) * offset;
        (points, linear_to_srgb(&blend(&self.colours)))
    }
}

fn main() -> Result<()> {
    let args = parse_args()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    tch::manual_seed(0);

    let mut config = Config::named(&args.config)?;
    let g = &mut config.generator;
    g.residual_deformation = false;
    g.background_rgb = Some([BACKGROUND as f32 / 127.5 - 1.0; 3]);
    let resolution = g.neural_resolution_final;

    // The person, worn in other people's poses and views (their shapes included).
    let synth = Synthesizer::new("default", args.seed, 0.0)?.with_lighting(Lighting::Flat);
    let wearer = synth.people(&[args.person])?.remove(0);
    let others: Vec<usize> = (0..args.views + HELD_OUT).map(|i| 1_000_000 + i).collect();
    let people: Vec<Person> = synth
        .people(&others)?
        .into_iter()
        .map(|mut p| {
            p.outfit = wearer.outfit.clone();
            p
        })
        .collect();
    let shots = synth.render(&people, resolution, [BACKGROUND; 3], 2)?;
    let images: Vec<Tensor> = shots.iter().map(|s| image_tensor(&s.image)).collect();
    let labels: Vec<(Tensor, Tensor)> = shots
        .iter()
        .map(|s| {
            let floats = s.label.to_floats();
            (
                Tensor::from_slice(&floats[..25]).view([1, 25]),
                Tensor::from_slice(&s.label.body_vector()).view([1, 86]),
            )
        })
        .collect();

    let model = BodyModel::load_named("default")?;
    let context = BodyContext::new(BodyModel::load_named("default")?)?;
    let vs = nn::VarStore::new(Device::Cpu);
    let mut generator = Generator::new(vs.root() / "generator", &config)?;
    generator.field.sdf.zero_output();
    let (c, r) = (
        config.generator.triplane_channels as i64,
        config.generator.triplane_resolution as i64,
    );
    let free_planes = (args.fit != Fit::Synthesis).then(|| {
        vs.root()
            .var("planes", &[1, 3, c, r, r], nn::Init::Const(0.0))
    });
    let z = Tensor::randn(
        [1, config.generator.z_dim as i64],
        (Kind::Float, Device::Cpu),
    );
    let conditioning = labels[0].0.shallow_clone();
    let planes_now = |g: &Generator| match &free_planes {
        Some(p) => p.shallow_clone(),
        None => g.triplane(&g.map(&z, &conditioning, 1.0, false), NoiseMode::Const),
    };
    // Geometry stays the body's: the SDF decoder and α get no updates.
    let frozen: Vec<Tensor> = vs
        .variables()
        .into_iter()
        .filter(|(name, _)| name.contains(".sdf.") || name.ends_with("log_alpha"))
        .map(|(_, t)| t)
        .collect();
    let mut opt = nn::Adam {
        beta1: args.betas.0,
        beta2: args.betas.1,
        ..Default::default()
    }
    .build(&vs, args.lr)?;

    let canonical = (args.fit == Fit::Canonical).then(|| {
        let rest = pose_batch(&model, &[BodyPose::default()]);
        let regions = garments::BodyRegions::new(
            rest[0].rest.clone(),
            rest[0].rest_joints.clone(),
            model.weights_rows(),
        );
        let posed = pose_batch(&model, std::slice::from_ref(&wearer.pose));
        let dressed = garments::dress(
            &regions,
            &wearer.outfit,
            &posed[0].rest,
            &posed[0].rest_joints,
            &model.faces,
        );
        CanonicalColours::new(&context, &model, &dressed.colours)
    });
    let training = GenerateOptions::training(&config, resolution as i64);
    let started = std::time::Instant::now();
    let progress = indicatif::ProgressBar::new(args.steps as u64);
    for step in 0..args.steps {
        let loss = match &canonical {
            Some(colours) => {
                let (points, target) =
                    colours.sample(POINTS_PER_STEP, 3.0 * config.generator.alpha_init);
                let planes = planes_now(&generator);
                let predicted = generator
                    .field
                    .canonical_colours(&context, &planes, &points)
                    .squeeze_dim(0);
                (predicted - target).square().mean(Kind::Float)
            }
            None => {
                let picks: Vec<usize> = (0..args.batch)
                    .map(|k| (step * args.batch + k) % args.views)
                    .collect();
                let gather = |f: &dyn Fn(usize) -> Tensor| {
                    Tensor::cat(&picks.iter().map(|&i| f(i)).collect::<Vec<_>>(), 0)
                };
                let cameras = gather(&|i| labels[i].0.shallow_clone());
                let bodies = gather(&|i| labels[i].1.shallow_clone());
                let target = gather(&|i| images[i].unsqueeze(0));
                let b = args.batch as i64;
                let out = generator.render_planes(
                    &context,
                    generator
                        .map(&z, &conditioning, 1.0, false)
                        .expand([b, -1, -1], false),
                    planes_now(&generator).expand([b, -1, -1, -1, -1], false),
                    &bodies,
                    &cameras,
                    &training,
                )?;
                (out.raw_rgb - target).abs().mean(Kind::Float)
            }
        };
        opt.zero_grad();
        loss.backward();
        for t in &frozen {
            let mut grad = t.grad();
            if grad.defined() {
                let _ = grad.zero_();
            }
        }
        opt.step();
        progress.set_message(format!("loss {:.4}", loss.double_value(&[])));
        progress.inc(1);
    }
    progress.finish();

    // Score the first fitted views and the held-out ones.
    let inference = GenerateOptions::inference(&config, 1.0);
    let scored: Vec<usize> = (0..args.views.min(HELD_OUT))
        .chain(args.views..args.views + HELD_OUT)
        .collect();
    let mut renders = Vec::new();
    tch::no_grad(|| -> Result<()> {
        let planes = planes_now(&generator);
        let ws = generator.map(&z, &conditioning, 1.0, false);
        for &i in &scored {
            let out = generator.render_planes(
                &context,
                ws.shallow_clone(),
                planes.shallow_clone(),
                &labels[i].1,
                &labels[i].0,
                &inference,
            )?;
            renders.push(out.raw_rgb.squeeze_dim(0));
        }
        Ok(())
    })?;
    let psnr = |which: &[usize]| {
        let (mut se, mut n) = (0.0, 0.0);
        for &k in which {
            let i = scored[k];
            let inside = Tensor::from_slice(&shots[i].mask)
                .eq(255)
                .view([1, resolution as i64, resolution as i64])
                .to_kind(Kind::Float);
            se += (((&renders[k] - &images[i]) * 127.5).square() * &inside)
                .sum(Kind::Double)
                .double_value(&[]);
            n += inside.sum(Kind::Double).double_value(&[]) * 3.0;
        }
        10.0 * (255.0f64 * 255.0 * n / se.max(1e-12)).log10()
    };
    let fitted: Vec<usize> = (0..scored.len() - HELD_OUT).collect();
    let held: Vec<usize> = (scored.len() - HELD_OUT..scored.len()).collect();
    let silhouettes: Vec<Vec<bool>> = scored
        .iter()
        .map(|&i| shots[i].mask.iter().map(|&m| m > 127).collect())
        .collect();
    let detail = |set: &[Tensor]| -> Result<InteriorDetail> {
        interior_detail(&Tensor::stack(set, 0), &silhouettes)
    };
    let data: Vec<Tensor> = scored.iter().map(|&i| images[i].shallow_clone()).collect();
    let (render_detail, data_detail) = (detail(&renders)?, detail(&data)?);

    let side = resolution;
    let mut pixels = Vec::with_capacity(scored.len() * side * side * 6);
    for (k, &i) in scored.iter().enumerate() {
        let render = tensor_image(&renders[k])?;
        for y in 0..side {
            pixels.extend_from_slice(&shots[i].image.data[y * side * 3..(y + 1) * side * 3]);
            pixels.extend_from_slice(&render.data[y * side * 3..(y + 1) * side * 3]);
        }
    }
    write_png(
        &args.out.join("pairs.png"),
        &RgbImage::new(2 * side, side * scored.len(), pixels)?,
    )?;
    let report = serde_json::json!({
        "fit": format!("{:?}", args.fit).to_lowercase(),
        "config": args.config,
        "person": args.person,
        "outfit": wearer.outfit.describe(),
        "views": args.views,
        "steps": args.steps,
        "lr": args.lr,
        "betas": [args.betas.0, args.betas.1],
        "psnr_fitted": psnr(&fitted),
        "psnr_held_out": psnr(&held),
        "interior_render": render_detail,
        "interior_data": data_detail,
        "seconds": started.elapsed().as_secs_f64(),
    });
    println!("{report}");
    Ok(())
}
