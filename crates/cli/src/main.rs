//! The `avatargen` command line: parses flags and calls the library.

use anyhow::{bail, Context, Result};
use avatargen::image_io::{grid, write_png};
use avatargen::preview::{render_views, PreviewSettings, SKIN_COLOUR};
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use tch::{Device, Kind};

mod data;

#[derive(Parser)]
#[command(
    name = "avatargen",
    version,
    about = "Animatable 3D-aware generation of clothed humans"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Pose and shape a body model; write its mesh (and renders, to a folder).
    Body(BodyArgs),
    /// Datasets: `synth` renders a synthetic one, `check` validates and summarises one.
    Data {
        #[command(subcommand)]
        command: data::DataCommand,
    },
    /// Train on a dataset folder (see docs/datasets.md).
    Train(TrainArgs),
    /// Avatars of several seeds from many views: a PNG grid and turntable GIFs.
    Generate(GenerateArgs),
    /// Extract an avatar's surface (zero level set of d) as a coloured mesh.
    Mesh(MeshArgs),
    /// Benchmarks: `generator` (time per image by stage), `geometry` (queries/s).
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
    /// The end-to-end demo `make demo` runs.
    Demo {
        #[arg(long, default_value = "demo")]
        out: PathBuf,
        /// Training time budget in minutes.
        #[arg(long, default_value_t = 8.0)]
        minutes: f64,
        /// Synthetic images to train on.
        #[arg(long, default_value_t = 256)]
        images: usize,
        #[arg(long, default_value_t = 64)]
        resolution: usize,
        /// Only render the default body (no training).
        #[arg(long)]
        body_only: bool,
    },
}

#[derive(clap::Args)]
struct BodyArgs {
    /// `default` (the bundled free body) or an SMPL-format .npz.
    #[arg(long, default_value = "default")]
    model: String,
    /// Shape coefficients, comma-separated (overrides the pose file's betas).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    betas: Option<Vec<f32>>,
    /// Describe the person instead of giving betas (default body only), e.g.
    /// `gender=0.2,height=0.8`; names: gender, age, muscle, weight, height, proportions.
    #[arg(long, conflicts_with = "betas")]
    phenotype: Option<String>,
    /// JSON pose file with scale, transl, global_orient, body_pose, betas.
    #[arg(long)]
    pose: Option<PathBuf>,
    /// Number of renders around the body when --out is a folder.
    #[arg(long, default_value_t = 4)]
    views: usize,
    #[arg(long, default_value_t = 512)]
    resolution: usize,
    /// A mesh file (.obj, .ply, .glb) or a folder for body.glb plus renders.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct TrainArgs {
    /// Dataset folder or .zip with dataset.json.
    #[arg(long)]
    data: PathBuf,
    /// Run folder: checkpoint.safetensors, metrics.jsonl, snapshot PNGs.
    #[arg(long)]
    out: PathBuf,
    /// `tiny`, `paper` or a config JSON.
    #[arg(long, default_value = "tiny")]
    config: String,
    /// Thousands of real images to train on.
    #[arg(long)]
    kimg: f64,
    /// Stop after this many minutes even before --kimg.
    #[arg(long)]
    minutes: Option<f64>,
    /// Continue the run in --out from its checkpoint (same step, optimiser, EMA, streams).
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Forward and forward+backward time per image of the tiny and paper generators.
    Generator {
        /// Timed repeats per measurement (medians are reported).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Also time the full paper config (final 512²), not only EG3D's sizes.
        #[arg(long)]
        full: bool,
    },
    /// Seconds per thousand training images (R1 amortised) and peak memory.
    Training {
        /// `tiny`, `paper` or a config JSON.
        #[arg(long, default_value = "paper")]
        config: String,
        #[arg(long, default_value_t = 1)]
        batch: usize,
        /// Timed steps after the first (which computes R1).
        #[arg(long, default_value_t = 3)]
        steps: usize,
    },
    /// k-NN and signed-distance queries per second beside brute force with tch.
    Geometry {
        #[arg(long, default_value_t = 1_000_000)]
        points: usize,
    },
    /// Dataset decoding and batching throughput at 128² and 512².
    Data,
}

/// Where the generator comes from.
#[derive(clap::Args)]
struct ModelSource {
    /// A checkpoint written by `avatargen train` (or `GeneratorModel::save`).
    #[arg(long, required_unless_present = "random_init")]
    checkpoint: Option<PathBuf>,
    /// Untrained weights of --config instead of a checkpoint (for trying the pipeline).
    #[arg(long)]
    random_init: bool,
    /// `tiny`, `paper` or a config JSON (with --random-init).
    #[arg(long, default_value = "tiny")]
    config: String,
}

impl ModelSource {
    fn load(&self) -> Result<avatargen::model::GeneratorModel> {
        let device = tch::Device::cuda_if_available();
        match &self.checkpoint {
            Some(path) => avatargen::model::GeneratorModel::load(path, device),
            None => avatargen::model::GeneratorModel::random_init(
                &avatargen::config::Config::named(&self.config)?,
                0,
                device,
            ),
        }
    }
}

#[derive(clap::Args)]
struct GenerateArgs {
    #[command(flatten)]
    model: ModelSource,
    /// Seeds: `0-7`, `3` or `1,4,9`.
    #[arg(long, default_value = "0-3")]
    seeds: String,
    #[arg(long, default_value_t = 8)]
    views: usize,
    /// Frames of each seed's turntable GIF (0 for none).
    #[arg(long, default_value_t = 24)]
    gif_frames: usize,
    /// JSON pose file (default: the A-pose).
    #[arg(long)]
    pose: Option<PathBuf>,
    #[arg(long, default_value_t = 0.7)]
    truncation: f64,
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct MeshArgs {
    #[command(flatten)]
    model: ModelSource,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// JSON pose file (default: the A-pose).
    #[arg(long, conflicts_with = "canonical")]
    pose: Option<PathBuf>,
    /// Extract the canonical (Da-pose, zero-shape) avatar.
    #[arg(long)]
    canonical: bool,
    #[arg(long, default_value_t = 256)]
    resolution: usize,
    #[arg(long, default_value_t = 0.7)]
    truncation: f64,
    /// .glb, .ply or .obj
    #[arg(long)]
    out: PathBuf,
}

fn pose_or_a_pose(path: &Option<PathBuf>) -> Result<BodyPose> {
    match path {
        Some(p) => Ok(BodyPose::from_json_file(p)?),
        None => avatargen::demo::load_asset_pose("a_pose"),
    }
}

/// libtorch backs large CPU tensors with transparent huge pages when this is set (read
/// once, at the first allocation). Where the kernel only grants them on request
/// (`madvise`, the usual default), every fresh multi-megabyte activation otherwise
/// costs thousands of page faults: 2-2.5x on element-wise passes over 256² feature maps
/// on the 2-core test machine. The user's own setting wins.
fn enable_huge_pages_for_tensors() {
    const VARIABLE: &str = "THP_MEM_ALLOC_ENABLE";
    if std::env::var_os(VARIABLE).is_none() {
        // Still single-threaded: nothing else reads the environment yet.
        std::env::set_var(VARIABLE, "1");
    }
}

fn main() -> Result<()> {
    enable_huge_pages_for_tensors();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Body(args) => body(args),
        Command::Generate(args) => {
            let model = args.model.load()?;
            let request = avatargen::generate::GenerateRequest {
                seeds: avatargen::generate::parse_seeds(&args.seeds)?,
                views: args.views,
                pose: pose_or_a_pose(&args.pose)?,
                truncation: args.truncation,
                gif_frames: args.gif_frames,
                out: args.out,
            };
            avatargen::generate::run(&model, &request)
        }
        Command::Mesh(args) => {
            let model = args.model.load()?;
            let space = if args.canonical {
                avatargen::mesh_export::MeshSpace::Canonical
            } else {
                avatargen::mesh_export::MeshSpace::Posed(pose_or_a_pose(&args.pose)?)
            };
            let mesh = avatargen::mesh_export::extract(
                &model,
                args.seed,
                &space,
                args.resolution,
                args.truncation,
            )?;
            avatargen_geometry::io::write_mesh(&args.out, &mesh)
                .with_context(|| format!("cannot write {}", args.out.display()))?;
            eprintln!(
                "wrote {} ({} vertices, {} triangles)",
                args.out.display(),
                mesh.positions.len(),
                mesh.triangles.len()
            );
            Ok(())
        }
        Command::Bench { what } => match what {
            BenchWhat::Generator { repeats, full } => {
                let device = tch::Device::cuda_if_available();
                let paper_at_128 = avatargen::bench::paper_at_128();
                let mut configs = vec![
                    avatargen::config::Config::tiny(),
                    avatargen::bench::all_float32(&paper_at_128),
                    avatargen::bench::without_culling(&paper_at_128),
                    paper_at_128,
                ];
                if full {
                    configs.push(avatargen::config::Config::paper());
                }
                let mut rows = Vec::new();
                for config in &configs {
                    eprintln!("timing {} ...", config.name);
                    rows.push(avatargen::bench::bench_generator(config, repeats, device)?);
                }
                println!("generator, batch 1, on {device:?} (medians of {repeats}):");
                avatargen::bench::print_generator_table(&rows);
                Ok(())
            }
            BenchWhat::Training {
                config,
                batch,
                steps,
            } => {
                let device = tch::Device::cuda_if_available();
                let config = avatargen::config::Config::named(&config)?;
                eprintln!("timing {} training steps of {} ...", steps + 1, config.name);
                let row = avatargen::bench::bench_training(&config, batch, steps, device)?;
                println!("training on {device:?}:");
                avatargen::bench::print_training_table(&[row]);
                Ok(())
            }
            BenchWhat::Geometry { points } => {
                let rows = avatargen::bench_geometry::run(points)?;
                avatargen::bench_geometry::print_table(&rows);
                Ok(())
            }
            BenchWhat::Data => {
                let options = avatargen::data::BenchOptions::default();
                for row in avatargen::data::bench_loader(&options)? {
                    println!(
                        "{}²: {:.0} images/s batched ({} workers, batch {}), {:.0} images/s decoded on one thread",
                        row.resolution, row.images_per_second, row.workers, row.batch_size, row.decode_per_second_one_thread
                    );
                }
                Ok(())
            }
        },
        Command::Data { command } => data::run(command),
        Command::Train(args) => {
            let config = avatargen::config::Config::named(&args.config)?;
            let options = avatargen::train::TrainOptions {
                data: args.data,
                out: args.out,
                config,
                kimg: args.kimg,
                minutes: args.minutes,
                resume: args.resume,
                seed: args.seed,
                device: tch::Device::cuda_if_available(),
                progress: true,
            };
            avatargen::train::run(&options)?;
            eprintln!("wrote {}", options.out.display());
            Ok(())
        }
        Command::Demo {
            out,
            minutes,
            images,
            resolution,
            body_only,
        } => {
            if body_only {
                avatargen::demo::run_body_demo(&out, 6, 192)
            } else {
                avatargen::demo::run_demo(&avatargen::demo::DemoOptions {
                    out,
                    minutes,
                    images,
                    resolution,
                    seed: 0,
                })
            }
        }
    }
}

fn body(args: BodyArgs) -> Result<()> {
    let model = BodyModel::load_named(&args.model)?;
    let mut pose = match &args.pose {
        Some(path) => BodyPose::from_json_file(path)?,
        None => BodyPose::default(),
    };
    if let Some(betas) = args.betas {
        if let Some(bad) = betas.iter().find(|b| !b.is_finite()) {
            bail!("--betas: {bad} is not a finite number");
        }
        pose.betas = betas;
    }
    if let Some(spec) = &args.phenotype {
        let phenotype = avatargen_body::phenotype::Phenotype::parse(spec)?;
        pose.betas = avatargen_body::phenotype::phenotype_betas(&model, &phenotype)?;
    }
    let params = BodyParams::from_poses(&[pose], model.num_betas(), Device::Cpu, Kind::Float);
    let output = model.forward(&params);
    let mut mesh = model.mesh(&output.vertices, 0)?;
    mesh.compute_normals();
    let is_mesh_file = matches!(
        args.out.extension().and_then(|e| e.to_str()),
        Some("obj" | "ply" | "glb")
    );
    if is_mesh_file {
        avatargen_geometry::io::write_mesh(&args.out, &mesh)
            .with_context(|| format!("cannot write {}", args.out.display()))?;
        eprintln!("wrote {}", args.out.display());
        return Ok(());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let colours = vec![SKIN_COLOUR; mesh.positions.len()];
    let mut coloured = mesh.clone();
    coloured.colors = Some(colours.clone());
    avatargen_geometry::io::write_mesh(args.out.join("body.glb"), &coloured)?;
    let settings = PreviewSettings {
        resolution: args.resolution,
        ..PreviewSettings::default()
    };
    let views = render_views(&mesh, &colours, args.views.max(1), &settings)?;
    for (i, view) in views.iter().enumerate() {
        write_png(&args.out.join(format!("view_{i:02}.png")), view)?;
    }
    write_png(
        &args.out.join("views.png"),
        &grid(&views, views.len(), 4, [255, 255, 255])?,
    )?;
    eprintln!(
        "wrote {} (body.glb, {} views)",
        args.out.display(),
        views.len()
    );
    Ok(())
}
