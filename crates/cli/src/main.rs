//! The `avatargen` command line: parses flags and calls the library.

use anyhow::{Context, Result};
use avatargen::apps;
use avatargen::config::Config;
use avatargen::model::{GeometryBackend, LoadedGenerator};
use avatargen::stylegan::NoiseMode;
use avatargen_body::BodyPose;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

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
    /// One avatar driven by a motion (built-in, AMASS .npz or JSON): animation.gif,
    /// frames.png and, where ffmpeg is on PATH, animation.mp4.
    Animate(AnimateArgs),
    /// Reconstruct the person of one photo: fit the latent to it (MSE + LPIPS), then
    /// render them from new views, in new poses and shapes, and animated.
    Invert(InvertArgs),
    /// Text-guided editing: move a seed's latent towards prompts with CLIP (StyleCLIP's
    /// optimisation over several poses and views), one prompt after another.
    Edit(EditArgs),
    /// Extract an avatar's surface (zero level set of d) as a coloured mesh.
    Mesh(MeshArgs),
    /// The paper's metrics of a checkpoint on a dataset (or of two image folders);
    /// `measures` (the demo's quick ones), `diversity` (seeds at one label).
    Eval(Box<EvalArgs>),
    /// The paper's ablations trained with equal budgets, evaluated, tabulated beside the
    /// paper's figures (ablation.md / .html / .json in --out).
    Ablate(AblateArgs),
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
        /// A TorchScript CLIP for the report's text-edit section.
        #[arg(long)]
        clip: Option<PathBuf>,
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
    /// Run folder: checkpoint.safetensors, metrics.jsonl, snapshot PNGs, and with
    /// --metrics best.safetensors.
    #[arg(long)]
    out: PathBuf,
    /// `tiny` (the default), `micro` (for trying the pipeline), `paper` or a config JSON.
    /// With --resume the run's own config is used; naming a different one is an error.
    #[arg(long)]
    config: Option<String>,
    /// Thousands of real images to train on.
    #[arg(long)]
    kimg: f64,
    /// Stop after this many minutes even before --kimg.
    #[arg(long)]
    minutes: Option<f64>,
    /// Continue the run in --out from its checkpoint (same step, optimiser, EMA, streams).
    #[arg(long, conflicts_with = "fresh")]
    resume: bool,
    /// Start a new run in --out even though one is there: the old folder is moved aside
    /// to OUT.old-N, never deleted.
    #[arg(long)]
    fresh: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Metrics at every snapshot, appended to metrics.jsonl (e.g. fd_vgg16,kid_vgg16;
    /// names as for `eval`). The checkpoint that scores best on the first of them is
    /// kept as best.safetensors (lowest for distances and errors, highest for iou and
    /// pck).
    #[arg(long)]
    metrics: Option<String>,
    /// Generated images per snapshot evaluation.
    #[arg(long, default_value_t = 256)]
    metrics_num: usize,
    /// Where the body geometry of each sample is computed: `engine` or `device` (see
    /// `generate --help`). Default: `device` on CUDA, `engine` on the CPU. Not saved
    /// with the run: a resumed run takes its own.
    #[arg(long, value_parser = parse_geometry)]
    geometry: Option<GeometryBackend>,
    /// Pose each step's bodies within the step instead of on a second thread during the
    /// step before (the results are the same; this is for timing comparisons).
    #[arg(long)]
    no_overlap: bool,
    /// Real images the snapshot evaluations compare with (the dataset's first).
    #[arg(long, default_value_t = 1000)]
    metrics_real: usize,
    /// TorchScript Inception-v3 for fid, kid, facefid.
    #[arg(long)]
    inception: Option<PathBuf>,
    /// TorchScript monocular depth network for depth.
    #[arg(long)]
    depth_model: Option<PathBuf>,
    /// The global batch (default: the config's), split evenly over the ranks; a
    /// resumed run keeps its own.
    #[arg(long)]
    batch: Option<usize>,
    /// Data-parallel training on this machine: starts N workers of this program (Gloo
    /// on CPUs, NCCL on GPUs, one GPU each) and stops them all when one fails. Under
    /// torchrun (or anything that sets RANK, WORLD_SIZE, MASTER_ADDR, MASTER_PORT)
    /// leave it out: each process is a rank already (README, "Training on several GPUs").
    #[arg(long)]
    nproc: Option<usize>,
    /// Seconds a rank waits for the others at a collective before the job fails naming
    /// the ranks that fell behind.
    #[arg(long, default_value_t = avatargen::training::distributed::DEFAULT_TIMEOUT.as_secs())]
    collective_timeout: u64,
}

/// This program's arguments for the workers `--nproc` starts: the same, less the flags
/// that only the launching process acts on.
fn worker_arguments(launcher_only: &[&str], with_value: &[&str]) -> Vec<std::ffi::OsString> {
    let mut out = Vec::new();
    let mut arguments = std::env::args_os().skip(1);
    while let Some(argument) = arguments.next() {
        let text = argument.to_string_lossy();
        let flag = text.split('=').next().unwrap_or_default();
        if with_value.contains(&flag) {
            if !text.contains('=') {
                arguments.next();
            }
            continue;
        }
        if launcher_only.contains(&flag) {
            continue;
        }
        out.push(argument);
    }
    out
}

/// The device of a rank: its GPU by local rank when there are GPUs, else the CPU.
fn rank_device(local_rank: usize) -> tch::Device {
    let gpus = tch::Cuda::device_count().max(0) as usize;
    if tch::Cuda::is_available() && gpus > 0 {
        tch::Device::Cuda(local_rank % gpus)
    } else {
        tch::Device::Cpu
    }
}

/// This process's launch under torchrun's environment, refusing `--nproc` there.
fn launch_of_environment(
    nproc: Option<usize>,
    timeout_seconds: u64,
) -> Result<Option<avatargen::training::distributed::Launch>> {
    anyhow::ensure!(
        timeout_seconds >= 1,
        "--collective-timeout {timeout_seconds} must be at least 1 second"
    );
    let launch = avatargen::training::distributed::from_environment(
        std::time::Duration::from_secs(timeout_seconds),
    )?;
    if let (Some(_), Some(l)) = (nproc, &launch) {
        anyhow::bail!(
            "--nproc starts its own workers, but this process is already rank {} of {} (WORLD_SIZE is set): leave --nproc out under torchrun",
            l.rendezvous.rank,
            l.rendezvous.world_size
        );
    }
    Ok(launch)
}

#[derive(clap::Args)]
struct AblateArgs {
    #[arg(long)]
    data: PathBuf,
    /// The base config every variant changes one thing of.
    #[arg(long, default_value = "tiny")]
    config: String,
    /// Thousands of real images each variant trains on.
    #[arg(long)]
    kimg: f64,
    #[arg(long)]
    out: PathBuf,
    /// Comma-separated variants (default all): base, density, is_only, rd_only,
    /// no_face_disc, sdf_unguided, sdf_canonical, sdf_raw, no_prior, steps_12,
    /// steps_48, knn_4.
    #[arg(long, value_delimiter = ',')]
    variants: Option<Vec<String>>,
    #[arg(long, default_value = "fd_vgg16,kid_vgg16,facefd_vgg16,depth_body")]
    metrics: String,
    /// Generated images per evaluation.
    #[arg(long, default_value_t = 256)]
    num: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    inception: Option<PathBuf>,
    #[arg(long)]
    depth_model: Option<PathBuf>,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct EvalArgs {
    #[command(subcommand)]
    what: Option<EvalWhat>,
    /// A checkpoint written by `avatargen train`; several (`--checkpoint run/kept/*`)
    /// give one row each, ordered by kimg, and --curve plots them.
    #[arg(long, num_args = 1.., conflicts_with_all = ["real", "fake"])]
    checkpoint: Vec<PathBuf>,
    /// Untrained weights of --config instead of a checkpoint.
    #[arg(long, conflicts_with_all = ["checkpoint", "real", "fake"])]
    random_init: bool,
    /// `tiny`, `micro`, `paper` or a config JSON (with --random-init).
    #[arg(long, default_value = "tiny")]
    config: String,
    /// The dataset whose labels condition the generator and whose images are the reals.
    #[arg(long, required_unless_present_any = ["real"])]
    data: Option<PathBuf>,
    /// Folder mode: real images ...
    #[arg(long, requires = "fake")]
    real: Option<PathBuf>,
    /// ... against these.
    #[arg(long, requires = "real")]
    fake: Option<PathBuf>,
    /// Comma-separated: fid, kid, facefid (Inception); fd_vgg16, kid_vgg16,
    /// facefd_vgg16 (VGG16, offline); fd_vgg16_raw (the same FD of the raw neural
    /// render, before super-resolution); depth (--depth-model), depth_body, iou.
    #[arg(long, default_value = "fd_vgg16,kid_vgg16,facefd_vgg16,depth_body,iou")]
    metrics: String,
    /// Generated images (the paper: 50,000).
    #[arg(long, default_value_t = 50_000)]
    num: usize,
    /// Real images (the dataset's first ones); default: all.
    #[arg(long)]
    num_real: Option<usize>,
    /// TorchScript Inception-v3 `inception-2015-12-05.pt` (see the README).
    #[arg(long)]
    inception: Option<PathBuf>,
    /// VGG16 weights (default: those `make weights` converted).
    #[arg(long)]
    vgg16: Option<PathBuf>,
    /// TorchScript monocular depth network for the paper's Depth (see the README).
    #[arg(long)]
    depth_model: Option<PathBuf>,
    /// JSON report.
    #[arg(long)]
    out: Option<PathBuf>,
    /// With several checkpoints: an SVG of every metric against kimg.
    #[arg(long)]
    curve: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Feature cache folder (default: ~/.cache/avatargen/features).
    #[arg(long, conflicts_with = "no_cache")]
    cache: Option<PathBuf>,
    /// Recompute the real images' features and store nothing.
    #[arg(long)]
    no_cache: bool,
    /// In a training checkpoint, the generator being trained instead of its average.
    #[arg(long, requires = "checkpoint")]
    training_weights: bool,
    /// Synthesis noise of the generated images: `random` (fresh per image, as
    /// StyleGAN2-ADA's and EG3D's metrics draw it), `const` (each layer's stored noise
    /// image, the same on every image, as `generate` renders) or `none`.
    #[arg(long, default_value = "random", value_parser = parse_noise)]
    noise: NoiseMode,
}

#[derive(Subcommand)]
enum EvalWhat {
    /// Plot saved evaluations against kimg: `eval --out` reports of checkpoints and
    /// training logs (`train --metrics` writes them into metrics.jsonl).
    Curve {
        /// JSON reports and metrics.jsonl files.
        #[arg(long, num_args = 1.., required = true)]
        from: Vec<PathBuf>,
        /// SVG, one chart per metric.
        #[arg(long)]
        out: PathBuf,
    },
    /// The demo's measures of a checkpoint on a dataset: mask IoU, holes in the body
    /// (all of its silhouette, its interior, and the data's own masks' where the set has
    /// them), colour distance, diversity across seeds (JSON).
    Measures {
        #[command(flatten)]
        model: ModelSource,
        #[arg(long)]
        data: PathBuf,
        /// Labels (and images) of the dataset to render.
        #[arg(long, default_value_t = 8)]
        labels: usize,
    },
    /// Pixel diversity of seeds rendered at the dataset's first label, beside the
    /// dataset's own (make the data with `data synth --pose FILE --camera front`).
    Diversity {
        #[command(flatten)]
        model: ModelSource,
        /// Dataset folder or .zip whose first label the seeds are rendered at.
        #[arg(long)]
        data: PathBuf,
        #[arg(long, default_value_t = 32)]
        seeds: usize,
        /// In a training checkpoint, the generator being trained instead of its
        /// moving average.
        #[arg(long, requires = "checkpoint")]
        training_weights: bool,
    },
    /// Is the discriminator memorising its training images (ADA's check)? Its logits on
    /// images of the run's data, on held-out images of the same distribution (make them
    /// with `data synth --seed OTHER`) and on generated ones (JSON).
    Discriminator {
        /// A training checkpoint (it holds the discriminator).
        #[arg(long)]
        checkpoint: PathBuf,
        /// The data the run trained on.
        #[arg(long)]
        data: PathBuf,
        /// Images of the same kind that the run never saw.
        #[arg(long)]
        held_out: PathBuf,
        /// Images per set.
        #[arg(long, default_value_t = 128)]
        num: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also the logit change when each outline grows or shrinks by a pixel, on the
        /// data (it needs its masks/) and on generated images: which way the
        /// discriminator would move the limbs' edges.
        #[arg(long)]
        outline: bool,
    },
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
        /// Time only this geometry backend (default: a row for each).
        #[arg(long, value_parser = parse_geometry)]
        geometry: Option<GeometryBackend>,
        /// Time only the config of this name (`tiny`, `paper@128`, `paper@128 f32`, ...).
        #[arg(long)]
        only: Option<String>,
    },
    /// Seconds per thousand training images (R1 amortised) and peak memory.
    Training {
        /// `tiny`, `paper` or a config JSON.
        #[arg(long, default_value = "paper")]
        config: String,
        /// Batch of each process (of each rank with --nproc).
        #[arg(long, default_value_t = 1)]
        batch: usize,
        /// Timed steps after the first (which computes R1).
        #[arg(long, default_value_t = 3)]
        steps: usize,
        /// Time only this geometry backend (default: a row for each; with --nproc the
        /// device's default).
        #[arg(long, value_parser = parse_geometry)]
        geometry: Option<GeometryBackend>,
        /// Time only with (`true`) or without (`false`) the bodies posed ahead on the
        /// posing thread, as `train` does unless `--no-overlap` (default: a row for
        /// each; with --nproc, with).
        #[arg(long)]
        overlap: Option<bool>,
        /// Data-parallel scaling: times 1 process, then N local ranks (`train --nproc`'s
        /// workers) at the same batch per rank, and reports sec/kimg and the scaling
        /// efficiency against 1 process.
        #[arg(long)]
        nproc: Option<usize>,
        /// Seconds a rank waits for the others at a collective.
        #[arg(long, default_value_t = avatargen::training::distributed::DEFAULT_TIMEOUT.as_secs())]
        collective_timeout: u64,
        /// Where rank 0 writes its row as JSON (the launcher of --nproc reads it).
        #[arg(long, hide = true)]
        report: Option<PathBuf>,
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
    /// A checkpoint written by `avatargen train` (or `LoadedGenerator::save`).
    #[arg(long, required_unless_present = "random_init")]
    checkpoint: Option<PathBuf>,
    /// Untrained weights of --config instead of a checkpoint (for trying the pipeline).
    #[arg(long)]
    random_init: bool,
    /// `tiny`, `micro`, `paper` or a config JSON (with --random-init).
    #[arg(long, default_value = "tiny")]
    config: String,
    /// Where the body geometry of each sample is computed: `engine` (k-d tree and BVH
    /// on the CPU, exact) or `device` (tensor operations where the networks run).
    /// Default: `device` on CUDA, `engine` on the CPU.
    #[arg(long, value_parser = parse_geometry)]
    geometry: Option<GeometryBackend>,
}

impl ModelSource {
    fn load(&self) -> Result<LoadedGenerator> {
        let device = tch::Device::cuda_if_available();
        let mut model = match &self.checkpoint {
            Some(path) => LoadedGenerator::load(path, device),
            None => LoadedGenerator::random_init(&Config::named(&self.config)?, 0, device),
        }?;
        model.set_geometry_backend(self.geometry);
        Ok(model)
    }
}

fn parse_noise(text: &str) -> Result<NoiseMode, String> {
    text.parse().map_err(|e: anyhow::Error| e.to_string())
}

fn parse_geometry(text: &str) -> Result<GeometryBackend, String> {
    text.parse().map_err(|e: anyhow::Error| e.to_string())
}

/// The backends a benchmark times: the one asked for, or both.
fn bench_backends(choice: Option<GeometryBackend>) -> Vec<GeometryBackend> {
    match choice {
        Some(backend) => vec![backend],
        None => vec![GeometryBackend::Engine, GeometryBackend::Device],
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
struct AnimateArgs {
    #[command(flatten)]
    model: ModelSource,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// `walk`, `turn` or `wave` (built in), an AMASS .npz (SMPL, SMPL-H or SMPL-X
    /// poses), or a JSON sequence {"fps": N, "frames": [pose, ...]}.
    #[arg(long)]
    motion: String,
    /// `fixed`: one camera holding the whole motion; `orbit`: one turn around the body,
    /// following it.
    #[arg(long, value_enum, default_value_t = CameraPathArg::Fixed)]
    camera: CameraPathArg,
    /// Where the camera stands (fixed) or starts (orbit), in degrees about the vertical
    /// (0: in front of the body).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    yaw: f32,
    /// Frames per second of the output; a motion file is resampled to it.
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    #[arg(long, default_value_t = 0.7)]
    truncation: f64,
    /// Frames per forward pass.
    #[arg(long, default_value_t = apps::animate::DEFAULT_BATCH)]
    batch: usize,
    /// Write no MP4 even where ffmpeg is on PATH.
    #[arg(long)]
    no_mp4: bool,
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct InvertArgs {
    #[command(flatten)]
    model: ModelSource,
    /// The photo (PNG or JPEG, square, the person framed as the label's camera says).
    #[arg(long, required_unless_present = "data")]
    image: Option<PathBuf>,
    /// Its label: {"label": [111 floats]} or {"camera": [25 floats], "body": {pose}}.
    #[arg(long, conflicts_with = "data", requires = "image")]
    label: Option<PathBuf>,
    /// A dataset whose entry --entry gives the label (and the photo, without --image).
    #[arg(long, requires = "entry")]
    data: Option<PathBuf>,
    /// The entry's name in dataset.json (e.g. images/000012.png).
    #[arg(long, requires = "data")]
    entry: Option<String>,
    /// Adam steps on one w shared by every layer.
    #[arg(long, default_value_t = 300)]
    steps: usize,
    /// Further steps with one w per layer (W+).
    #[arg(long, default_value_t = 0)]
    w_plus_steps: usize,
    #[arg(long, default_value_t = 0.05)]
    lr: f64,
    #[arg(long, default_value_t = 1.0)]
    mse: f64,
    #[arg(long, default_value_t = 1.0)]
    lpips: f64,
    /// VGG16 + LPIPS weights (default: those `make weights` converted).
    #[arg(long)]
    vgg16: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct EditArgs {
    #[command(flatten)]
    model: ModelSource,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A prompt; several --text edit one after another.
    #[arg(long = "text", required = true)]
    texts: Vec<String>,
    /// Your TorchScript export of OpenAI's CLIP (see the README: nobody ships the weights
    /// as a package).
    #[arg(long)]
    clip: PathBuf,
    /// The side CLIP's image encoder takes (224 for ViT-B/32 and ViT-B/16).
    #[arg(long, default_value_t = 224)]
    clip_size: usize,
    /// CLIP's BPE vocabulary (default: the one `make clip-vocab` copies).
    #[arg(long)]
    vocabulary: Option<PathBuf>,
    /// Adam steps per prompt.
    #[arg(long, default_value_t = 100)]
    steps: usize,
    #[arg(long, default_value_t = 0.1)]
    lr: f64,
    /// Weight of the L2 leash to the seed's latent.
    #[arg(long, default_value_t = 0.008)]
    l2: f64,
    #[arg(long, default_value_t = 0.7)]
    truncation: f64,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum CameraPathArg {
    Fixed,
    Orbit,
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
    /// The canonical avatar bound to the body's 24-joint skeleton as a glTF skin (.glb
    /// only), for Blender, Unity or three.js.
    #[arg(long, conflicts_with = "pose")]
    rigged: bool,
    /// With --rigged: a motion (walk, turn, wave, an AMASS .npz or a JSON sequence) as
    /// the file's animation track.
    #[arg(long, requires = "rigged")]
    motion: Option<String>,
    /// Frames per second of the --motion track.
    #[arg(long, default_value_t = 25.0, requires = "motion")]
    fps: f64,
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
        None => Ok(avatargen_body::assets::asset_pose("a_pose")?),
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
        Command::Body(args) => {
            let written = apps::body::run(&apps::body::BodyRequest {
                model: args.model,
                pose: args.pose,
                betas: args.betas,
                phenotype: args.phenotype,
                views: args.views,
                resolution: args.resolution,
                out: args.out,
            })?;
            match written.views {
                0 => eprintln!("wrote {}", written.out.display()),
                n => eprintln!("wrote {} (body.glb, {n} views)", written.out.display()),
            }
            Ok(())
        }
        Command::Generate(args) => {
            anyhow::ensure!(
                args.truncation.is_finite(),
                "--truncation must be a finite number"
            );
            let model = args.model.load()?;
            let request = apps::generate::GenerateRequest {
                seeds: apps::generate::parse_seeds(&args.seeds)?,
                views: args.views,
                pose: pose_or_a_pose(&args.pose)?,
                truncation: args.truncation,
                gif_frames: args.gif_frames,
                out: args.out,
            };
            let grid = apps::generate::run(&model, &request)?;
            eprintln!(
                "wrote {} ({} seeds x {} views{})",
                grid.display(),
                request.seeds.len(),
                request.views.max(1),
                if request.gif_frames > 0 {
                    ", turntable GIFs"
                } else {
                    ""
                }
            );
            Ok(())
        }
        Command::Animate(args) => {
            anyhow::ensure!(
                args.truncation.is_finite(),
                "--truncation must be a finite number"
            );
            anyhow::ensure!(
                args.yaw.is_finite(),
                "--yaw must be a finite number of degrees"
            );
            let model = args.model.load()?;
            let motion =
                apps::animate::resolve_motion(&args.motion, &model.context.model, args.fps)?;
            let yaw = args.yaw.to_radians();
            let request = apps::animate::AnimateRequest {
                identity: apps::animate::Identity::Seed {
                    seed: args.seed,
                    truncation: args.truncation,
                },
                motion,
                camera: match args.camera {
                    CameraPathArg::Fixed => apps::animate::CameraPath::Fixed { yaw },
                    CameraPathArg::Orbit => apps::animate::CameraPath::Orbit { yaw },
                },
                batch: args.batch,
                out: args.out,
                mp4: !args.no_mp4,
            };
            let report = apps::animate::run(&model, &request)?;
            eprintln!(
                "wrote {} and {} ({} frames at {} fps; rendered {:.2} frames/s)",
                report.gif.display(),
                report.contact_sheet.display(),
                report.frames,
                request.motion.fps,
                report.frames_per_second
            );
            match (&report.mp4, &report.mp4_note) {
                (Some(mp4), _) => eprintln!("wrote {}", mp4.display()),
                (None, Some(note)) => eprintln!("{note}"),
                (None, None) => {}
            }
            Ok(())
        }
        Command::Invert(args) => {
            let source = match (args.data, args.entry, args.image, args.label) {
                (Some(data), Some(name), image, _) => apps::invert::PhotoSource::DatasetEntry {
                    data,
                    name,
                    image,
                },
                (None, _, Some(image), Some(label)) => {
                    apps::invert::PhotoSource::Files { image, label }
                }
                _ => anyhow::bail!(
                    "invert needs the photo's label: --image PHOTO --label FILE.json, or --data DIR --entry NAME"
                ),
            };
            let lpips_weights = match args.vgg16 {
                Some(path) => path,
                None => avatargen::perceptual::default_vgg16_weights()?,
            };
            let model = args.model.load()?;
            let report = apps::invert::run(
                &model,
                &apps::invert::InvertRequest {
                    source,
                    settings: apps::invert::InversionSettings {
                        steps: args.steps,
                        w_plus_steps: args.w_plus_steps,
                        learning_rate: args.lr,
                        mse_weight: args.mse,
                        lpips_weight: args.lpips,
                    },
                    lpips_weights,
                    out: args.out.clone(),
                },
            )?;
            eprintln!(
                "reconstruction: PSNR {:.2} dB, LPIPS {:.4} ({} + {} steps in {:.0} s); wrote {}",
                report.psnr,
                report.lpips,
                report.steps,
                report.w_plus_steps,
                report.seconds,
                args.out.join("report.json").display()
            );
            Ok(())
        }
        Command::Edit(args) => {
            anyhow::ensure!(
                args.truncation.is_finite(),
                "--truncation must be a finite number"
            );
            let vocabulary = match args.vocabulary {
                Some(path) => path,
                None => apps::edit::default_vocabulary()?,
            };
            let model = args.model.load()?;
            let report = apps::edit::run(
                &model,
                &apps::edit::EditRequest {
                    seed: args.seed,
                    prompts: args.texts,
                    clip: args.clip,
                    clip_size: args.clip_size,
                    vocabulary,
                    settings: apps::edit::EditSettings {
                        steps: args.steps,
                        learning_rate: args.lr,
                        l2_weight: args.l2,
                        truncation: args.truncation,
                    },
                    out: args.out,
                },
            )?;
            for p in &report.prompts {
                eprintln!(
                    "`{}`: CLIP similarity {:.4} -> {:.4} (latent moved {:.3})",
                    p.text, p.similarity_before, p.similarity_after, p.distance
                );
            }
            eprintln!("wrote {}", report.grid.display());
            Ok(())
        }
        Command::Mesh(args) => {
            let model = args.model.load()?;
            anyhow::ensure!(
                args.truncation.is_finite(),
                "--truncation must be a finite number"
            );
            if args.rigged {
                let glb = args
                    .out
                    .extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
                anyhow::ensure!(
                    glb,
                    "--rigged writes a skinned glTF: --out must end in .glb (got {})",
                    args.out.display()
                );
            }
            let space = if args.canonical || args.rigged {
                apps::mesh::MeshSpace::Canonical
            } else {
                apps::mesh::MeshSpace::Posed(pose_or_a_pose(&args.pose)?)
            };
            let mesh =
                apps::mesh::extract(&model, args.seed, &space, args.resolution, args.truncation)?;
            if args.rigged {
                let motion = match &args.motion {
                    Some(spec) => Some(apps::animate::resolve_motion(
                        spec,
                        &model.context.model,
                        args.fps,
                    )?),
                    None => None,
                };
                let rig = apps::rig::rig_mesh(&model.context, &mesh, motion.as_ref())?;
                avatargen_geometry::io::gltf::write_rigged_glb(&args.out, &mesh, &rig)
                    .with_context(|| format!("cannot write {}", args.out.display()))?;
                if let Some(m) = &motion {
                    eprintln!(
                        "rigged to the 24-joint skeleton, with a {}-frame animation at {} fps",
                        m.frames.len(),
                        m.fps
                    );
                }
            } else {
                avatargen_geometry::io::write_mesh(&args.out, &mesh)
                    .with_context(|| format!("cannot write {}", args.out.display()))?;
            }
            eprintln!(
                "wrote {} ({} vertices, {} triangles)",
                args.out.display(),
                mesh.positions.len(),
                mesh.triangles.len()
            );
            Ok(())
        }
        Command::Bench { what } => bench(what),
        Command::Ablate(args) => {
            let request = apps::ablate::AblateRequest {
                data: args.data,
                config: Config::named(&args.config)?,
                kimg: args.kimg,
                out: args.out.clone(),
                seed: args.seed,
                only: args.variants,
                metrics: avatargen::evaluation::Metric::parse_list(&args.metrics)?,
                num: args.num,
                inception: args.inception,
                depth_model: args.depth_model,
                device: tch::Device::cuda_if_available(),
                progress: true,
            };
            let results = apps::ablate::run(&request)?;
            print!(
                "{}",
                apps::ablate::markdown(
                    &results,
                    &request.metrics,
                    request.config.generator.samples_per_ray
                )
            );
            eprintln!("wrote {}", args.out.join("ablation.md").display());
            Ok(())
        }
        Command::Eval(args) => match args.what {
            None => evaluate(args),
            Some(EvalWhat::Curve { from, out }) => {
                let rows = apps::evaluate::read_evaluations(&from)?;
                avatargen::io::atomic::write_atomic(
                    &out,
                    apps::evaluate::curve_svg(&rows)?.as_bytes(),
                )?;
                print!("{}", apps::evaluate::EvalOutcome::Curve(rows).table());
                eprintln!("wrote {}", out.display());
                Ok(())
            }
            Some(EvalWhat::Measures {
                model,
                data,
                labels,
            }) => {
                let model = model.load()?;
                let dataset = avatargen::data::Dataset::open(&data, &Default::default())?;
                let measures = avatargen::evaluation::evaluate(
                    &model.generator,
                    &model.context,
                    &dataset,
                    labels,
                    model.device(),
                )?;
                println!("{}", serde_json::to_string(&measures)?);
                Ok(())
            }
            Some(EvalWhat::Diversity {
                model,
                data,
                seeds,
                training_weights,
            }) => {
                let model = match (&model.checkpoint, training_weights) {
                    (Some(path), true) => LoadedGenerator::load_weights(
                        path,
                        avatargen::model::Weights::Training,
                        tch::Device::cuda_if_available(),
                    )?,
                    _ => model.load()?,
                };
                let dataset = avatargen::data::Dataset::open(&data, &Default::default())?;
                let report = avatargen::evaluation::diversity_report(
                    &model.generator,
                    &model.context,
                    &dataset,
                    seeds,
                    model.device(),
                )?;
                println!("{}", serde_json::to_string(&report)?);
                Ok(())
            }
            Some(EvalWhat::Discriminator {
                checkpoint,
                data,
                held_out,
                num,
                seed,
                outline,
            }) => {
                let trainer = avatargen::training::Trainer::resume(
                    &checkpoint,
                    tch::Device::cuda_if_available(),
                )?;
                let open = |path: &PathBuf| -> anyhow::Result<_> {
                    Ok(std::sync::Arc::new(avatargen::data::Dataset::open(
                        path,
                        &Default::default(),
                    )?))
                };
                let report = avatargen::evaluation::overfitting::discriminator_logits(
                    &trainer,
                    open(&data)?,
                    open(&held_out)?,
                    num,
                    seed,
                    outline,
                )?;
                println!("{}", serde_json::to_string(&report)?);
                Ok(())
            }
        },
        Command::Data { command } => data::run(command),
        Command::Train(args) => {
            let launch = launch_of_environment(args.nproc, args.collective_timeout)?;
            if let Some(workers) = args.nproc {
                if let Some(batch) = args.batch {
                    avatargen::training::run::check_global_batch(batch, workers)?;
                }
                if args.fresh {
                    if let Some(aside) = avatargen::training::move_run_aside(&args.out)? {
                        eprintln!(
                            "moved the run in {} to {}",
                            args.out.display(),
                            aside.display()
                        );
                    }
                }
                avatargen::training::distributed::spawn_local_workers(
                    workers,
                    &worker_arguments(&["--fresh"], &["--nproc"]),
                )?;
                eprintln!("wrote {}", args.out.display());
                return Ok(());
            }
            let rank = launch.as_ref().map_or(0, |l| l.rendezvous.rank);
            if args.fresh && rank == 0 {
                if let Some(aside) = avatargen::training::move_run_aside(&args.out)? {
                    eprintln!(
                        "moved the run in {} to {}",
                        args.out.display(),
                        aside.display()
                    );
                }
            }
            let config = Config::named(args.config.as_deref().unwrap_or("tiny"))?;
            if let (true, Some(name)) = (args.resume, &args.config) {
                let path = args.out.join(avatargen::training::CHECKPOINT_FILE);
                let saved = avatargen::training::checkpoint::read_metadata(&path)?;
                let saved: Config = saved
                    .get(avatargen::training::checkpoint::CONFIG_KEY)
                    .and_then(|text| serde_json::from_str(text).ok())
                    .with_context(|| format!("{}: no readable config", path.display()))?;
                let mut given = config.clone();
                // Measured from the data when the run started, not chosen.
                given.generator.background_rgb = saved.generator.background_rgb;
                anyhow::ensure!(
                    given == saved,
                    "--config {name} is not the config of the run in {} (resume without --config to continue it as it was)",
                    args.out.display()
                );
            }
            let mut config = config;
            config.generator.geometry_backend = args.geometry;
            let options = avatargen::training::TrainOptions {
                data: args.data,
                out: args.out,
                config,
                kimg: args.kimg,
                minutes: args.minutes,
                resume: args.resume,
                seed: args.seed,
                device: match &launch {
                    Some(l) => rank_device(l.local_rank),
                    None => tch::Device::cuda_if_available(),
                },
                progress: true,
                batch: args.batch,
                world: launch.map(|l| l.rendezvous),
                overlap: !args.no_overlap,
                evaluation: match &args.metrics {
                    Some(list) => Some(avatargen::training::TrainEvaluation {
                        metrics: avatargen::evaluation::Metric::parse_list(list)?,
                        num: args.metrics_num,
                        num_real: args.metrics_real,
                        inception: args.inception,
                        vgg16: None,
                        depth_model: args.depth_model,
                    }),
                    None => None,
                },
            };
            avatargen::training::run(&options)?;
            if rank == 0 {
                eprintln!("wrote {}", options.out.display());
            }
            Ok(())
        }
        Command::Demo {
            out,
            minutes,
            images,
            resolution,
            body_only,
            clip,
        } => {
            if body_only {
                apps::demo::run_body_demo(&out, 6, 192)?;
                eprintln!("wrote {}", out.join("index.html").display());
                return Ok(());
            }
            let summary = apps::demo::run_demo(&apps::demo::DemoOptions {
                out,
                minutes,
                images,
                resolution,
                seed: 0,
                clip,
            })?;
            let (b, a) = (&summary.before, &summary.after);
            eprintln!(
                "wrote {} (mask IoU {:.3} → {:.3}, colour distance {:.3} → {:.3})",
                summary.index.display(),
                b.mask_iou,
                a.mask_iou,
                b.colour_distance,
                a.colour_distance
            );
            Ok(())
        }
    }
}

fn evaluate(args: Box<EvalArgs>) -> Result<()> {
    use apps::evaluate::{EvalRequest, Subject};
    let device = tch::Device::cuda_if_available();
    let subject = match (args.real, args.fake) {
        (Some(real), Some(fake)) => Subject::Folders { real, fake },
        _ => {
            let data = args.data.context("--data DIR is needed with a generator")?;
            match (args.checkpoint.as_slice(), args.random_init) {
                ([], true) => Subject::Generator {
                    model: Box::new(LoadedGenerator::random_init(
                        &Config::named(&args.config)?,
                        0,
                        device,
                    )?),
                    data,
                },
                ([], false) => anyhow::bail!(
                    "give --checkpoint FILE (or --random-init), or --real DIR --fake DIR"
                ),
                (paths, _) => Subject::Checkpoints {
                    paths: paths.to_vec(),
                    training_weights: args.training_weights,
                    data,
                },
            }
        }
    };
    let request = EvalRequest {
        subject,
        metrics: avatargen::evaluation::Metric::parse_list(&args.metrics)?,
        num: args.num,
        num_real: args.num_real,
        seed: args.seed,
        batch: args.batch,
        inception: args.inception,
        vgg16: args.vgg16,
        depth_model: args.depth_model,
        cache: if args.no_cache {
            None
        } else {
            args.cache.or_else(EvalRequest::default_cache)
        },
        out: args.out.clone(),
        curve: args.curve.clone(),
        progress: true,
        noise: args.noise,
    };
    let outcome = apps::evaluate::run(&request)?;
    print!("{}", outcome.table());
    for path in [args.out, args.curve].into_iter().flatten() {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// `bench training --nproc N`: one process, then N ranks, each started as `train
/// --nproc`'s workers are, and the table of their rows.
fn bench_scaling(workers: usize) -> Result<()> {
    let mut counts = vec![1];
    if workers > 1 {
        counts.push(workers);
    }
    let mut rows = Vec::new();
    for ranks in counts {
        let report = std::env::temp_dir().join(format!(
            "avatargen-bench-{}-{ranks}.json",
            std::process::id()
        ));
        let mut arguments = worker_arguments(&[], &["--nproc", "--report"]);
        arguments.extend(["--report".into(), report.clone().into_os_string()]);
        eprintln!("timing training on {ranks} rank(s) ...");
        avatargen::training::distributed::spawn_local_workers(ranks, &arguments)?;
        let text = std::fs::read_to_string(&report)
            .with_context(|| format!("rank 0 left no report at {}", report.display()))?;
        let _ = std::fs::remove_file(&report);
        rows.push(serde_json::from_str::<apps::bench::training::ScalingRow>(
            &text,
        )?);
    }
    println!(
        "data-parallel training, batch {} per rank:",
        rows[0].batch_per_rank
    );
    print!("{}", apps::bench::training::scaling_table(&rows));
    Ok(())
}

/// One rank of `bench training --nproc` (or of a torchrun job running the bench).
fn bench_rank(
    config: &str,
    batch: usize,
    steps: usize,
    geometry: Option<GeometryBackend>,
    launch: avatargen::training::distributed::Launch,
    report: Option<PathBuf>,
) -> Result<()> {
    use avatargen::training::distributed::{DataParallel, ProcessGroup};
    let device = rank_device(launch.local_rank);
    let mut config = Config::named(config)?;
    config.generator.geometry_backend = geometry;
    let at = &launch.rendezvous;
    let data_parallel = if at.world_size > 1 {
        Some(DataParallel {
            group: ProcessGroup::new(device, at)?,
        })
    } else {
        None
    };
    let row =
        apps::bench::training::bench_training(&config, batch, steps, device, data_parallel, true)?;
    if at.rank == 0 {
        let row = apps::bench::training::ScalingRow::from(&row);
        match report {
            Some(path) => std::fs::write(&path, serde_json::to_string(&row)?)
                .with_context(|| format!("cannot write {}", path.display()))?,
            None => print!("{}", apps::bench::training::scaling_table(&[row])),
        }
    }
    Ok(())
}

fn bench(what: BenchWhat) -> Result<()> {
    let device = tch::Device::cuda_if_available();
    match what {
        BenchWhat::Generator {
            repeats,
            full,
            geometry,
            only,
        } => {
            let mut rows = Vec::new();
            let configs: Vec<Config> = apps::bench::generator::generator_configs(full)
                .into_iter()
                .filter(|c| only.as_ref().is_none_or(|name| c.name == *name))
                .collect();
            anyhow::ensure!(
                !configs.is_empty(),
                "--only {only:?} names no benchmark config"
            );
            for config in &configs {
                for backend in bench_backends(geometry) {
                    eprintln!("timing {} with the {backend} geometry ...", config.name);
                    rows.push(apps::bench::generator::bench_generator(
                        config, repeats, device, backend,
                    )?);
                }
            }
            eprintln!("timing the body-SDF grid ...");
            let grid = apps::bench::generator::bench_grid(&configs[0], repeats, device)?;
            println!("generator, batch 1, on {device:?} (medians of {repeats}):");
            print!("{}", apps::bench::generator::generator_table(&rows));
            println!("{}", apps::bench::generator::grid_line(&configs[0], &grid));
        }
        BenchWhat::Training {
            config,
            batch,
            steps,
            geometry,
            overlap,
            nproc,
            collective_timeout,
            report,
        } => {
            let launch = launch_of_environment(nproc, collective_timeout)?;
            if let Some(workers) = nproc {
                return bench_scaling(workers);
            }
            if let Some(l) = launch {
                return bench_rank(&config, batch, steps, geometry, l, report);
            }
            let mut config = Config::named(&config)?;
            let mut rows = Vec::new();
            let modes = match overlap {
                Some(ahead) => vec![ahead],
                None => vec![false, true],
            };
            for backend in bench_backends(geometry) {
                for &ahead in &modes {
                    eprintln!(
                        "timing {} training steps of {} with the {backend} geometry, bodies posed {} ...",
                        steps + 2,
                        config.name,
                        if ahead { "ahead" } else { "in the step" }
                    );
                    config.generator.geometry_backend = Some(backend);
                    rows.push(apps::bench::training::bench_training(
                        &config, batch, steps, device, None, ahead,
                    )?);
                }
            }
            println!("training on {device:?}:");
            print!("{}", apps::bench::training::training_table(&rows));
            println!(
                "\nthe median step by stage, seconds on the step's thread (rest: losses, backward passes, discriminators, Adam; ahead: posing done on the posing thread during the step before):"
            );
            print!("{}", apps::bench::training::training_stages_table(&rows));
        }
        BenchWhat::Geometry { points } => {
            let rows = apps::bench::geometry::run(points)?;
            print!("{}", apps::bench::geometry::table(&rows));
        }
        BenchWhat::Data => {
            let options = apps::bench::data::BenchOptions::default();
            for row in apps::bench::data::bench_loader(&options)? {
                println!("{}", row.line());
            }
        }
    }
    Ok(())
}
