//! The metrics against independent references: VGG16 and LPIPS against the converter's
//! torch computation, the TorchScript paths against networks written here, the depth
//! normalisation against the synthetic set's exact depth, and whole evaluations (a
//! set against itself, the cache, two folders).

mod common;

use avatargen::config::Config;
use avatargen::data::dataset::{Dataset, OpenOptions};
use avatargen::data::posed::depth_and_silhouette;
use avatargen::data::posed::pose_labels;
use avatargen::data::synth::{read_depth_png, synthesize, SynthOptions};
use avatargen::evaluation::cache::{dataset_digest, FeatureCache};
use avatargen::evaluation::depth::{normalised_depth_error, DepthEstimator};
use avatargen::evaluation::features::FeatureNetwork;
use avatargen::evaluation::metrics::{
    evaluate_folders, evaluate_generator, EvaluationOptions, Metric, Networks,
};
use avatargen::io::images::{read_png, write_png, RgbImage};
use avatargen::model::LoadedGenerator;
use avatargen::perceptual::{default_vgg16_weights, Lpips, Vgg16};
use avatargen::stylegan::NoiseMode;
use avatargen_body::BodyModel;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use tch::{Device, Kind, Tensor};

fn synthetic() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        synthesize(&SynthOptions {
            out: dir.path().to_path_buf(),
            count: 6,
            resolution: 64,
            seed: 3,
            progress: false,
            ..SynthOptions::default()
        })
        .unwrap();
        dir
    })
    .path()
}

fn python() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python")
}

/// Runs a Python script with the project's torch; it gets the output path as argv[1].
/// (`torch.jit.script` reads the source, so the script goes to a file first.)
fn script(code: &str, out: &Path) {
    let source = out.with_extension("py");
    std::fs::write(&source, code).unwrap();
    let status = Command::new(python())
        .arg(&source)
        .arg(out)
        .status()
        .expect("the .venv python (make setup) runs");
    assert!(status.success(), "python failed");
}

fn vgg16() -> FeatureNetwork {
    FeatureNetwork::vgg16(&default_vgg16_weights().unwrap(), Device::Cpu).unwrap()
}

fn reference() -> std::collections::HashMap<String, Tensor> {
    let path = default_vgg16_weights()
        .unwrap()
        .with_file_name("vgg16_reference.safetensors");
    Tensor::read_safetensors(path)
        .unwrap()
        .into_iter()
        .collect()
}

#[test]
fn vgg16_stages_match_the_torch_reference() {
    let vgg = Vgg16::load(&default_vgg16_weights().unwrap(), Device::Cpu).unwrap();
    let r = reference();
    let stages = tch::no_grad(|| vgg.stages(&r["input"]));
    assert_eq!(stages.len(), 5);
    for (k, s) in stages.iter().enumerate() {
        let means = s.mean_dim([2i64, 3].as_slice(), false, Kind::Float);
        let expected = &r[&format!("stage{k}_channel_means")];
        let scale = expected.abs().max().double_value(&[]);
        let error = (&means - expected).abs().max().double_value(&[]);
        assert!(
            error < 1e-4 * scale.max(1.0),
            "stage {k}: error {error} of {scale}"
        );
    }
    // The pooled features are relu5_3 averaged, after resizing to 224².
    let pooled = tch::no_grad(|| vgg.pooled_features(&r["input"]));
    assert_eq!(pooled.size(), [2, 512]);
    assert!(pooled.min().double_value(&[]) >= 0.0);
}

#[test]
fn lpips_matches_the_reference_and_behaves_as_a_distance() {
    let lpips = Lpips::load(&default_vgg16_weights().unwrap(), Device::Cpu).unwrap();
    let r = reference();
    let x = &r["input"];
    let (a, b) = (x.narrow(0, 0, 1), x.narrow(0, 1, 1));
    let d = tch::no_grad(|| lpips.distance(&a, &b)).double_value(&[0]);
    let expected = r["lpips_0_1"].double_value(&[0]);
    assert!(
        (d - expected).abs() < 1e-4 * expected.max(1e-3),
        "{d} vs {expected}"
    );
    let same = tch::no_grad(|| lpips.distance(&a, &a)).double_value(&[0]);
    let back = tch::no_grad(|| lpips.distance(&b, &a)).double_value(&[0]);
    assert!(same.abs() < 1e-9);
    assert!((back - d).abs() < 1e-6 * d.max(1e-6));
    // A slight change of brightness is closer than the added noise.
    let brighter = (&a * 0.95 + 0.02).clamp(-1.0, 1.0);
    let near = tch::no_grad(|| lpips.distance(&a, &brighter)).double_value(&[0]);
    assert!(near < d / 3.0, "{near} vs {d}");
}

#[test]
fn torchscript_feature_networks_load_from_a_file() {
    // A stand-in for Inception with the same calling convention: uint8 images in,
    // (N, D) features out with return_features=True.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("features.pt");
    script(
        r#"
import sys, torch
class Net(torch.nn.Module):
    def forward(self, img: torch.Tensor, return_features: bool = False) -> torch.Tensor:
        x = img.to(torch.float32)
        f = torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], 1)
        return f if return_features else f.sum(1, keepdim=True)
torch.jit.script(Net()).save(sys.argv[1])
"#,
        &path,
    );
    let net = FeatureNetwork::torchscript(&path, Device::Cpu).unwrap();
    let images = Tensor::rand([3, 3, 10, 12], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let f = net.features(&images).unwrap();
    assert_eq!(f.size(), [3, 6]);
    // By hand: the same quantisation to 0..=255, then per-channel mean and maximum.
    let bytes = ((&images + 1.0) * 127.5).round().clamp(0.0, 255.0);
    let expected = Tensor::cat(
        &[
            bytes.mean_dim([2i64, 3].as_slice(), false, Kind::Float),
            bytes.amax([2i64, 3].as_slice(), false),
        ],
        1,
    );
    assert!(f.allclose(&expected.to_kind(Kind::Double), 1e-5, 1e-4, false));
    assert!(net.name().starts_with("torchscript:"));
    // Not a module: one clear error naming the file.
    let bad = dir.path().join("bad.pt");
    std::fs::write(&bad, b"nope").unwrap();
    let e = FeatureNetwork::torchscript(&bad, Device::Cpu)
        .err()
        .unwrap();
    assert!(format!("{e:#}").contains("bad.pt"));
}

#[test]
fn depth_estimators_load_from_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("depth.pt");
    // "Depth" = 3 − 2·red, returned (N, H, W) at half size.
    script(
        r#"
import sys, torch
class Net(torch.nn.Module):
    def forward(self, img: torch.Tensor) -> torch.Tensor:
        d = 3.0 - 2.0 * img[:, 0]
        return torch.nn.functional.avg_pool2d(d.unsqueeze(1), 2).squeeze(1)
torch.jit.script(Net()).save(sys.argv[1])
"#,
        &path,
    );
    let estimator = DepthEstimator::load(&path, Device::Cpu).unwrap();
    let images = Tensor::full([2, 3, 8, 8], 0.5, (Kind::Float, Device::Cpu));
    let depth = estimator.estimate(&images, 8).unwrap();
    assert_eq!(depth.size(), [2, 1, 8, 8]);
    // Red 0.5 in [−1, 1] is 0.75 in [0, 1]: depth 1.5 everywhere.
    assert!((depth - 1.5).abs().max().double_value(&[]) < 1e-6);
}

#[test]
fn depth_normalisation_against_the_synthetic_ground_truth() {
    let dir = synthetic();
    let dataset = Dataset::open(dir, &OpenOptions::default()).unwrap();
    let model = BodyModel::load_named("default").unwrap();
    let labels: Vec<_> = dataset.entries().iter().map(|e| &e.label).collect();
    let bodies = pose_labels(&model, &labels).unwrap();
    let (mut matched, mut shuffled) = (0.0, 0.0);
    for (i, entry) in dataset.entries().iter().enumerate() {
        let name = Path::new(&entry.name).file_name().unwrap();
        let (side, stored) = read_depth_png(&dir.join("depth").join(name)).unwrap();
        assert_eq!(side, 64);
        // Background is 0 in the file: the person's mask.
        let person: Vec<bool> = stored.iter().map(|&d| d > 0.0).collect();
        assert!(normalised_depth_error(&stored, &stored, &person).unwrap() < 1e-12);
        let affine: Vec<f32> = stored.iter().map(|d| 1.7 * d + 0.4).collect();
        assert!(normalised_depth_error(&stored, &affine, &person).unwrap() < 1e-9);
        // The body under the clothes, rasterised with the label's camera, has nearly the
        // stored shape inside its own silhouette; another image's body does not.
        let (body, silhouette) =
            depth_and_silhouette(&bodies[i].mesh, &entry.label.camera(), 64).unwrap();
        let inside: Vec<bool> = silhouette
            .iter()
            .zip(&person)
            .map(|(a, b)| *a && *b)
            .collect();
        matched += normalised_depth_error(&body, &stored, &inside).unwrap();
        let other = (i + 1) % dataset.len();
        let (wrong, wrong_mask) =
            depth_and_silhouette(&bodies[other].mesh, &entry.label.camera(), 64).unwrap();
        let inside: Vec<bool> = wrong_mask
            .iter()
            .zip(&person)
            .map(|(a, b)| *a && *b)
            .collect();
        shuffled += normalised_depth_error(&wrong, &stored, &inside).unwrap_or(2.0);
    }
    let n = dataset.len() as f64;
    assert!(matched / n < 0.5, "matched labels: {}", matched / n);
    assert!(
        shuffled / n > 2.0 * matched / n,
        "{} vs {}",
        shuffled / n,
        matched / n
    );
}

fn offline_networks() -> Networks {
    Networks {
        vgg16: Some(vgg16()),
        keypoints: Some(avatargen::keypoints::PoseLandmarker::load_default().unwrap()),
        ..Networks::default()
    }
}

#[test]
fn a_generator_evaluation_runs_every_offline_metric_and_caches_real_features() {
    let dataset = Dataset::open(synthetic(), &OpenOptions::default()).unwrap();
    let loaded = LoadedGenerator::random_init(&Config::tiny(), 0, Device::Cpu).unwrap();
    let cache_dir = tempfile::tempdir().unwrap();
    let metrics =
        Metric::parse_list("fd_vgg16,kid_vgg16,facefd_vgg16,fd_vgg16_raw,depth_body,iou,pck")
            .unwrap();
    let mut options = EvaluationOptions::new(metrics, 4);
    options.batch = 4;
    options.cache = Some(FeatureCache::new(cache_dir.path().to_path_buf()));
    options.kid.subsets = 10;
    let networks = offline_networks();
    let hidden = ProgressBar::hidden();
    let first = evaluate_generator(
        &loaded.generator,
        &loaded.context,
        &dataset,
        &networks,
        &options,
        &hidden,
    )
    .unwrap();
    for v in &first.values {
        assert!(v.value.is_finite(), "{v:?}");
        assert_eq!(v.generated, 4, "{v:?}");
    }
    assert!(first.value(Metric::FdVgg16).unwrap() > 0.0);
    // The raw render is another image than the final one: its own distance, from its own
    // real features (the reals resized to the neural resolution).
    let raw = first.value(Metric::FdVgg16Raw).unwrap();
    assert!(raw > 0.0 && raw != first.value(Metric::FdVgg16).unwrap());
    assert!(first
        .timings
        .iter()
        .any(|t| t.stage == "real vgg16 raw features"));
    let iou = first.value(Metric::Iou).unwrap();
    assert!((0.0..=1.0).contains(&iou));
    let pck = first.value(Metric::Pck).unwrap();
    assert!((0.0..=1.0).contains(&pck), "{pck}");
    assert!(first.timings.iter().any(|t| t.stage == "keypoints"));
    assert!(first
        .timings
        .iter()
        .any(|t| t.stage == "real vgg16 features"));
    // Again: the real features come from the cache, and the figures are the same (up to
    // the last digits of float32 convolutions).
    let second = evaluate_generator(
        &loaded.generator,
        &loaded.context,
        &dataset,
        &networks,
        &options,
        &hidden,
    )
    .unwrap();
    assert!(!second.timings.iter().any(|t| t.stage.starts_with("real")));
    for (a, b) in first.values.iter().zip(&second.values) {
        assert!(
            (a.value - b.value).abs() <= 1e-6 * a.value.abs().max(1.0),
            "{a:?} {b:?}"
        );
    }
    // Unknown metrics and missing networks are refused by name.
    assert!(Metric::parse_list("fid,nope").is_err());
    let e = evaluate_generator(
        &loaded.generator,
        &loaded.context,
        &dataset,
        &networks,
        &EvaluationOptions::new(vec![Metric::Fid], 4),
        &hidden,
    )
    .err()
    .unwrap();
    assert!(format!("{e}").contains("--inception"));
}

/// Fresh noise per image (the metrics' default, as StyleGAN2-ADA's and EG3D's draw it)
/// is reproducible from the seed, and is another protocol than rendering every image
/// with the same stored noise images.
#[test]
fn generated_images_draw_fresh_reproducible_noise_unless_told_otherwise() {
    let dataset = Dataset::open(synthetic(), &OpenOptions::default()).unwrap();
    let mut config = Config::tiny();
    config.generator.superres_noise = true;
    let loaded = LoadedGenerator::random_init(&config, 0, Device::Cpu).unwrap();
    common::set_noise_strengths(&loaded.vs, 0.5);
    let networks = offline_networks();
    let hidden = ProgressBar::hidden();
    let cache_dir = tempfile::tempdir().unwrap();
    let fd = |noise: NoiseMode| {
        let mut options = EvaluationOptions::new(vec![Metric::FdVgg16], 4);
        options.batch = 4;
        options.noise = noise;
        options.cache = Some(FeatureCache::new(cache_dir.path().to_path_buf()));
        evaluate_generator(
            &loaded.generator,
            &loaded.context,
            &dataset,
            &networks,
            &options,
            &hidden,
        )
        .unwrap()
        .value(Metric::FdVgg16)
        .unwrap()
    };
    assert_eq!(EvaluationOptions::new(vec![], 1).noise, NoiseMode::Random);
    // Something else drawing from torch's generator in between changes nothing.
    let first = fd(NoiseMode::Random);
    let _ = Tensor::randn([1000], (Kind::Float, Device::Cpu));
    let again = fd(NoiseMode::Random);
    assert!(
        (first - again).abs() <= 1e-6 * first.abs(),
        "{first} {again}"
    );
    let constant = fd(NoiseMode::Const);
    let without = fd(NoiseMode::None);
    assert!(
        (first - constant).abs() > 1e-3 * first.abs(),
        "{first} {constant}"
    );
    assert!(
        (constant - without).abs() > 1e-3 * constant.abs(),
        "{constant} {without}"
    );
    assert!("random".parse::<NoiseMode>().unwrap() == NoiseMode::Random);
    assert!("fresh".parse::<NoiseMode>().is_err());
}

#[test]
fn the_dataset_digest_follows_the_content() {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(synthetic()).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            let target = dir.path().join(p.file_name().unwrap());
            std::fs::create_dir_all(&target).unwrap();
            for f in std::fs::read_dir(&p).unwrap() {
                let f = f.unwrap().path();
                std::fs::copy(&f, target.join(f.file_name().unwrap())).unwrap();
            }
        } else {
            std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
        }
    }
    let open = |d: &Path| Dataset::open(d, &OpenOptions::default()).unwrap();
    let original = dataset_digest(&open(synthetic())).unwrap();
    assert_eq!(dataset_digest(&open(dir.path())).unwrap(), original);
    // One pixel of one image changes the digest.
    let copy = open(dir.path());
    let first = dir.path().join(&copy.entries()[0].name);
    let mut image = read_png(&first).unwrap();
    image.data[0] = image.data[0].wrapping_add(1);
    write_png(&first, &image).unwrap();
    assert_ne!(dataset_digest(&open(dir.path())).unwrap(), original);
}

#[test]
fn two_folders_a_set_against_itself_and_against_noise() {
    let dataset = Dataset::open(synthetic(), &OpenOptions::default()).unwrap();
    let root = tempfile::tempdir().unwrap();
    let (real, same, noise) = (
        root.path().join("real"),
        root.path().join("same"),
        root.path().join("noise"),
    );
    for d in [&real, &same, &noise] {
        std::fs::create_dir_all(d).unwrap();
    }
    let mut state = 12345u32;
    for i in 0..dataset.len() {
        let image = dataset.load_image(i).unwrap();
        write_png(&real.join(format!("{i}.png")), &image).unwrap();
        write_png(&same.join(format!("{i}.png")), &image).unwrap();
        let data = (0..image.data.len())
            .map(|_| {
                state = state.wrapping_mul(1664525).wrapping_add(1013904223);
                (state >> 24) as u8
            })
            .collect();
        write_png(
            &noise.join(format!("{i}.png")),
            &RgbImage::new(64, 64, data).unwrap(),
        )
        .unwrap();
    }
    let networks = offline_networks();
    let metrics = [Metric::FdVgg16, Metric::KidVgg16];
    let kid = avatargen::evaluation::kid::KidOptions {
        subsets: 10,
        ..Default::default()
    };
    let hidden = ProgressBar::hidden();
    let itself = evaluate_folders(&real, &same, &metrics, &networks, &kid, &hidden).unwrap();
    let versus = evaluate_folders(&real, &noise, &metrics, &networks, &kid, &hidden).unwrap();
    let fd_same = itself.value(Metric::FdVgg16).unwrap();
    let fd_noise = versus.value(Metric::FdVgg16).unwrap();
    assert!(fd_same < 1e-6 * fd_noise, "{fd_same} vs {fd_noise}");
    assert!(
        versus.value(Metric::KidVgg16).unwrap()
            > 10.0 * itself.value(Metric::KidVgg16).unwrap().abs()
    );
    // Metrics that need labels are refused in folder mode.
    assert!(
        evaluate_folders(&real, &same, &[Metric::DepthBody], &networks, &kid, &hidden).is_err()
    );
}

/// `src` copied into `dst` file by file (one level of sub-folders, as a synthetic set).
fn copy_dataset(src: &Path, dst: &Path) {
    for entry in std::fs::read_dir(src).unwrap() {
        let path = entry.unwrap().path();
        let to = dst.join(path.file_name().unwrap());
        if path.is_dir() {
            std::fs::create_dir_all(&to).unwrap();
            for file in std::fs::read_dir(&path).unwrap() {
                let file = file.unwrap().path();
                std::fs::copy(&file, to.join(file.file_name().unwrap())).unwrap();
            }
        } else {
            std::fs::copy(&path, &to).unwrap();
        }
    }
}

#[test]
fn the_measures_set_the_datas_own_masks_beside_the_generators_holes() {
    let loaded = LoadedGenerator::random_init(&Config::tiny(), 0, Device::Cpu).unwrap();
    let measure = |dir: &Path| {
        let dataset = Dataset::open(dir, &OpenOptions::default()).unwrap();
        avatargen::evaluation::evaluate(
            &loaded.generator,
            &loaded.context,
            &dataset,
            4,
            Device::Cpu,
        )
        .unwrap()
    };
    // A synthetic person covers the body under the clothes: only the antialiased
    // outline's pixels fall to 0.5 or below, and none inside it.
    let own = measure(synthetic());
    let (holes, inside) = (
        own.real_hole_fraction.unwrap(),
        own.real_interior_hole_fraction.unwrap(),
    );
    assert!(holes < 0.02, "the data's holes {holes}");
    assert_eq!(inside, 0.0);
    // The clothes reach beyond the body: the mask's pixels outside the silhouette.
    let beyond = own.real_beyond_body_fraction.unwrap();
    assert!(
        beyond > 0.02 && beyond < 1.0,
        "the data beyond the body {beyond}"
    );
    // Each image's mask is set against its own label: two swapped, the others' bodies
    // show through.
    let swapped = tempfile::tempdir().unwrap();
    copy_dataset(synthetic(), swapped.path());
    let masks = swapped.path().join("masks");
    let (a, b) = (masks.join("00000000.png"), masks.join("00000001.png"));
    std::fs::rename(&a, masks.join("t.png")).unwrap();
    std::fs::rename(&b, &a).unwrap();
    std::fs::rename(masks.join("t.png"), &b).unwrap();
    let crossed = measure(swapped.path()).real_hole_fraction.unwrap();
    assert!(
        crossed > 0.05 + holes,
        "swapped masks {crossed} against {holes}"
    );
    // The generator's own figures do not depend on the masks; a set without them has
    // no reference.
    std::fs::remove_dir_all(&masks).unwrap();
    let without = measure(swapped.path());
    assert_eq!(without.real_hole_fraction, None);
    assert_eq!(without.real_beyond_body_fraction, None);
    assert_eq!(without.hole_fraction, own.hole_fraction);
    assert_eq!(without.beyond_body_fraction, own.beyond_body_fraction);
}
