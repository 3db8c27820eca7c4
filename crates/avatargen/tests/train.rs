//! The training loop on a small synthetic dataset: it stays finite, the discriminator
//! learns to separate real from fake, and a resumed run continues the continuous one.

use avatargen::config::Config;
use avatargen::data::{synthesize, SynthOptions};
use avatargen::training::{checkpoint, run, TrainOptions, Trainer};
use std::path::Path;
use tch::Device;

/// libtorch's random generator is global to the process: tests that train take turns,
/// so each run's random stream is its own.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn micro_config() -> Config {
    let mut c = Config::micro();
    c.train.snapshot_kimg = 1000.0;
    c.train.face_discriminator = true;
    c.loss.r1_interval = 4;
    c
}

fn dataset(dir: &Path) -> std::path::PathBuf {
    let out = dir.join("data");
    synthesize(&SynthOptions {
        out: out.clone(),
        count: 16,
        resolution: 32,
        seed: 1,
        ..SynthOptions::default()
    })
    .unwrap();
    out
}

fn read_metrics(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// A micro-config run of `steps` steps (4 images each) on `data` into `out`.
fn micro_run(data: &Path, out: &Path, steps: usize, resume: bool) -> TrainOptions {
    TrainOptions {
        batch: None,
        world: None,
        overlap: true,
        data: data.to_path_buf(),
        out: out.to_path_buf(),
        config: micro_config(),
        kimg: steps as f64 * 4.0 / 1000.0,
        minutes: None,
        resume,
        seed: 5,
        device: Device::Cpu,
        progress: false,
        evaluation: None,
    }
}

/// A fresh micro-config run of `steps` steps into `dir/name` with the config edited by
/// `edit`; its logged rows.
fn edited_micro_run(
    data: &Path,
    dir: &Path,
    name: &str,
    steps: usize,
    edit: impl FnOnce(&mut Config),
) -> Vec<serde_json::Value> {
    let out = dir.join(name);
    let mut options = micro_run(data, &out, steps, false);
    edit(&mut options.config);
    run(&options).unwrap();
    read_metrics(&out)
}

#[test]
fn twenty_steps_stay_finite_and_the_discriminator_learns() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let out = dir.path().join("run");
    let options = TrainOptions {
        batch: None,
        world: None,
        overlap: true,
        data,
        out: out.clone(),
        config: micro_config(),
        kimg: 20.0 * 4.0 / 1000.0,
        minutes: None,
        resume: false,
        seed: 3,
        device: Device::Cpu,
        progress: false,
        evaluation: None,
    };
    run(&options).unwrap();
    let metrics = read_metrics(&out);
    assert_eq!(metrics.len(), 20);
    // The run took its raw background from the data (synthetic sets: grey 236).
    let meta = checkpoint::read_metadata(&out.join("checkpoint.safetensors")).unwrap();
    let config: Config = serde_json::from_str(&meta["config"]).unwrap();
    let grey = 236.0 / 127.5 - 1.0;
    assert_eq!(
        config
            .generator
            .background_rgb
            .map(|c| (c[0] - grey).abs() < 1e-6),
        Some(true)
    );
    for m in &metrics {
        for key in ["generator", "discriminator", "eikonal", "prior", "r1"] {
            assert!(
                m[key].as_f64().unwrap().is_finite(),
                "{key} not finite: {m}"
            );
        }
    }
    // D's logistic loss starts at about 2 ln 2 (it cannot tell) and falls as it learns.
    let d = |range: std::ops::Range<usize>| {
        range
            .clone()
            .map(|i| metrics[i]["discriminator"].as_f64().unwrap())
            .sum::<f64>()
            / range.len() as f64
    };
    let (early, late) = (d(0..5), d(15..20));
    assert!(late < early, "discriminator loss {early} → {late}");
    assert!(out.join("checkpoint.safetensors").is_file());
    assert!(out.join("snapshot_latest.png").is_file());
}

#[test]
fn alpha_trains_unless_it_is_fixed_and_stays_above_its_floor() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let alphas = |learnable: bool, floor: Option<f64>| {
        let name = format!("run_{learnable}_{floor:?}");
        edited_micro_run(&data, dir.path(), &name, 3, |c| {
            c.generator.alpha_learnable = learnable;
            c.generator.alpha_min = floor;
        })
        .iter()
        .map(|m| m["alpha"].as_f64().unwrap())
        .collect::<Vec<_>>()
    };
    let init = Config::micro().generator.alpha_init;
    // The logged α is the one after the step's update, in float32.
    let fixed = alphas(false, None);
    assert!(fixed.iter().all(|a| (a - init).abs() < 1e-9), "{fixed:?}");
    let trained = alphas(true, None);
    assert!((trained[2] - init).abs() > 1e-7, "{trained:?}");
    // A floor that no step reaches changes nothing.
    let above = alphas(true, Some(init * 0.5));
    assert_eq!(above, trained);
    // A learnt α below the floor (as a long run's falls) is put back up to it by each
    // step: runs resumed from a checkpoint whose α is half the floor.
    let resumed_below = |floor: Option<f64>| {
        let out = dir.path().join(format!("below_{floor:?}"));
        std::fs::create_dir_all(&out).unwrap();
        let mut config = micro_config();
        config.generator.alpha_min = floor;
        let trainer = Trainer::new(&config, 5, Device::Cpu).unwrap();
        tch::no_grad(|| {
            let mut log_alpha = trainer.generator.field.log_alpha.shallow_clone();
            let _ = log_alpha.fill_((init / 2.0).ln());
        });
        trainer
            .save(&out.join(avatargen::training::CHECKPOINT_FILE), &data)
            .unwrap();
        run(&micro_run(&data, &out, 2, true)).unwrap();
        read_metrics(&out)
            .iter()
            .map(|m| m["alpha"].as_f64().unwrap())
            .collect::<Vec<_>>()
    };
    let free = resumed_below(None);
    assert!(free.iter().all(|&a| a < init * 0.6), "{free:?}");
    // The first step lands on the floor; from there α is free to rise again.
    let held = resumed_below(Some(init));
    assert!((held[0] - init).abs() < 1e-9, "{held:?}");
    assert!(held.iter().all(|&a| a >= init * (1.0 - 1e-7)), "{held:?}");
}

#[test]
fn the_generator_loss_is_its_weighted_terms_and_the_enclosure_term_is_one_of_them() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let weight = 5.0;
    let without = edited_micro_run(&data, dir.path(), "without", 2, |c| c.loss.enclosure = 0.0);
    let with = edited_micro_run(&data, dir.path(), "with", 2, |c| c.loss.enclosure = weight);
    let l = micro_config().loss;
    for (rows, enclosure) in [(&without, 0.0), (&with, weight)] {
        for m in rows.iter() {
            let v = |key: &str| m[key].as_f64().unwrap();
            let total = v("adversarial_g")
                + l.eikonal * v("eikonal")
                + l.minimal_surface * v("minimal_surface")
                + l.deformation * v("deformation")
                + l.prior * v("prior")
                + enclosure * v("enclosure")
                + l.appearance_diversity * v("appearance_diversity");
            assert!(
                (v("generator") - total).abs() <= 1e-5 * (1.0 + total.abs()),
                "generator {} against its terms' {total}: {m}",
                v("generator")
            );
        }
    }
    // Off, the term is not computed; on, the untrained field's surface, a small
    // residual about the body's, dips inside it somewhere and pays.
    assert!(without.iter().all(|m| m["enclosure"].as_f64() == Some(0.0)));
    assert!(with[0]["enclosure"].as_f64().unwrap() > 0.0, "{}", with[0]);
    // The first step renders the same fakes either way: only what is optimised differs.
    assert_eq!(with[0]["adversarial_g"], without[0]["adversarial_g"]);
    assert_eq!(with[0]["prior"], without[0]["prior"]);
}

#[test]
fn the_discriminators_blur_changes_what_it_judges_not_what_is_rendered_and_fades() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let rows = |sigma: f64| {
        edited_micro_run(&data, dir.path(), &format!("run_{sigma}"), 4, |c| {
            c.loss.blur_sigma = sigma;
            // 4 images a step: σ, σ/2, then none from the third step on.
            c.loss.blur_fade_kimg = 0.008;
        })
    };
    let (sharp, blurred) = (rows(0.0), rows(1.5));
    let values = |rows: &[serde_json::Value], key: &str| -> Vec<f64> {
        rows.iter().map(|m| m[key].as_f64().unwrap()).collect()
    };
    assert_eq!(values(&blurred, "blur_sigma"), [1.5, 0.75, 0.0, 0.0]);
    assert_eq!(values(&sharp, "blur_sigma"), [0.0; 4]);
    // The first step renders the same fakes from the same weights either way: the
    // regularisers of its samples agree, while both discriminators' verdicts differ.
    assert_eq!(sharp[0]["eikonal"], blurred[0]["eikonal"]);
    assert_eq!(sharp[0]["prior"], blurred[0]["prior"]);
    for key in ["adversarial_g", "discriminator", "real_logit"] {
        assert_ne!(sharp[0][key], blurred[0][key], "{key}");
    }
    // R1 (every fourth step, so on the first) goes through the blur and stays finite.
    assert!(blurred[0]["r1"].as_f64().unwrap().is_finite());
    assert!(blurred[0]["r1"].as_f64().unwrap() > 0.0);
}

#[test]
fn resume_reproduces_the_continuous_run() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let options = |out: &Path, steps: usize, resume: bool| micro_run(&data, out, steps, resume);
    let continuous = dir.path().join("continuous");
    run(&options(&continuous, 6, false)).unwrap();
    let split = dir.path().join("split");
    run(&options(&split, 3, false)).unwrap();
    run(&options(&split, 6, true)).unwrap();
    let a = read_metrics(&continuous);
    let b = read_metrics(&split);
    assert_eq!(a.len(), 6);
    assert_eq!(b.len(), 6);
    for step in 3..6 {
        for key in ["generator", "discriminator", "prior"] {
            let (x, y) = (
                a[step][key].as_f64().unwrap(),
                b[step][key].as_f64().unwrap(),
            );
            assert!(
                (x - y).abs() <= 1e-5 * (1.0 + x.abs()),
                "step {step} {key}: {x} vs {y}"
            );
        }
    }
}

/// Posing the next batch's bodies on the posing thread during a step is pure work moved
/// off the step's path: a run with it logs bit for bit the losses of a run that poses in
/// each step, and ends with bit for bit the same networks.
#[test]
fn posing_ahead_changes_no_result() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let steps = 5;
    let train = |overlap: bool| {
        let out = dir.path().join(format!("run_{overlap}"));
        let mut options = micro_run(&data, &out, steps, false);
        options.overlap = overlap;
        let trainer = run(&options).unwrap();
        (read_metrics(&out), trainer)
    };
    let (ahead, with) = train(true);
    let (inline, without) = train(false);
    // Every step took its bodies ready (the appearance-diversity pairs of `micro` and
    // the face discriminator's head joints included); none was posed in the step.
    let stats = with.prefetch_stats().unwrap();
    assert_eq!((stats.taken, stats.missed), (steps as u64, 0), "{stats:?}");
    assert!(without.prefetch_stats().is_none());
    assert!(Config::micro().loss.appearance_diversity > 0.0);
    assert_eq!(ahead.len(), steps);
    assert_eq!(inline.len(), steps);
    for (a, b) in ahead.iter().zip(&inline) {
        for key in [
            "generator",
            "discriminator",
            "adversarial_g",
            "r1",
            "eikonal",
            "minimal_surface",
            "deformation",
            "prior",
            "appearance_diversity",
            "real_logit",
            "fake_logit",
            "alpha",
        ] {
            let (x, y) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
            assert_eq!(
                x.to_bits(),
                y.to_bits(),
                "step {} {key}: {x} vs {y}",
                a["step"]
            );
        }
    }
    for (vs_a, vs_b) in [
        (&with.generator_vs, &without.generator_vs),
        (&with.ema_vs, &without.ema_vs),
        (&with.discriminators.vs, &without.discriminators.vs),
    ] {
        let b = vs_b.variables();
        for (name, x) in vs_a.variables() {
            assert!(x.equal(&b[&name]), "{name} differs");
        }
    }
}

#[test]
fn a_second_run_refuses_to_start_over_a_trained_one_and_leaves_it_as_it_was() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let out = dir.path().join("run");
    let options = |kimg: f64, minutes: Option<f64>| TrainOptions {
        batch: None,
        world: None,
        overlap: true,
        kimg,
        minutes,
        ..micro_run(&data, &out, 0, false)
    };
    run(&options(0.008, None)).unwrap();
    let checkpoint = out.join("checkpoint.safetensors");
    let before = std::fs::read(&checkpoint).unwrap();
    for (kimg, minutes) in [
        (0.008, None),
        (0.0, None),
        (f64::NAN, None),
        (0.008, Some(-1.0)),
    ] {
        let err = run(&options(kimg, minutes))
            .err()
            .expect("refused")
            .to_string();
        assert!(
            err.contains("--resume") || err.contains("--kimg") || err.contains("--minutes"),
            "{err}"
        );
        assert_eq!(
            std::fs::read(&checkpoint).unwrap(),
            before,
            "the checkpoint is untouched"
        );
    }
    // --fresh moves the run aside, whole, and the folder is free again.
    let aside = avatargen::training::move_run_aside(&out).unwrap().unwrap();
    assert_eq!(aside.file_name().unwrap(), "run.old-1");
    assert_eq!(
        std::fs::read(aside.join("checkpoint.safetensors")).unwrap(),
        before
    );
    assert!(!out.exists());
    run(&options(0.004, None)).unwrap();
    assert!(out.join("checkpoint.safetensors").is_file());
}

#[test]
fn resume_after_a_crash_leaves_one_row_per_step_and_no_temporaries() {
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let out = dir.path().join("run");
    let options = |steps: usize, resume: bool| micro_run(&data, &out, steps, resume);
    run(&options(3, false)).unwrap();
    // What a kill leaves: rows of steps past the checkpoint, a torn line, a temporary.
    let log = out.join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("{\"step\":4,\"kimg\":0.016}\n{\"step\":5,\"kimg\":0.02}\n{\"step\":6,\"ki");
    std::fs::write(&log, text).unwrap();
    let temporary = out.join(".checkpoint.safetensors.tmp4242");
    std::fs::write(&temporary, vec![0u8; 1000]).unwrap();
    // Resuming on other data is refused (and changes nothing).
    let other = dir.path().join("other");
    synthesize(&SynthOptions {
        out: other.clone(),
        count: 16,
        resolution: 32,
        seed: 2,
        ..SynthOptions::default()
    })
    .unwrap();
    let err = run(&TrainOptions {
        batch: None,
        world: None,
        overlap: true,
        data: other,
        ..options(6, true)
    })
    .err()
    .expect("other data refused")
    .to_string();
    assert!(
        err.contains("not the dataset this run was trained on"),
        "{err}"
    );
    run(&options(6, true)).unwrap();
    assert!(!temporary.exists(), "the stale temporary is removed");
    let rows = read_metrics(&out);
    let steps: Vec<u64> = rows.iter().filter_map(|r| r["step"].as_u64()).collect();
    assert_eq!(steps, vec![1, 2, 3, 4, 5, 6]);
    assert!(
        rows.iter().all(|r| r["generator"].is_number()),
        "the fake rows are gone"
    );
}

#[test]
fn resume_refuses_a_checkpoint_without_readable_counters() {
    // Building trainers reseeds libtorch's generator: not while another test trains.
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.safetensors");
    let mut trainer = Trainer::new(&micro_config(), 7, Device::Cpu).unwrap();
    (trainer.step, trainer.images_seen) = (12, 48);
    (trainer.adam_g.step, trainer.adam_d.step) = (12, 11);
    trainer.save(&path, Path::new("data")).unwrap();
    let resumed = Trainer::resume(&path, Device::Cpu).unwrap();
    assert_eq!((resumed.step, resumed.images_seen), (12, 48));
    assert_eq!((resumed.adam_g.step, resumed.adam_d.step), (12, 11));
    // The same file with a counter removed, or unreadable.
    let file = checkpoint::read(&path).unwrap();
    for (key, value) in [
        ("adam_steps", None),
        ("adam_steps", Some("12")),
        ("adam_steps", Some("12 eleven")),
        ("step", Some("-3")),
        ("images_seen", None),
    ] {
        let mut metadata = file.metadata.clone();
        match value {
            None => metadata.remove(key),
            Some(v) => metadata.insert(key.to_string(), v.to_string()),
        };
        let broken = dir.path().join("broken.safetensors");
        checkpoint::save(&broken, &file.tensors, &metadata).unwrap();
        let err = Trainer::resume(&broken, Device::Cpu)
            .err()
            .unwrap_or_else(|| panic!("{key} = {value:?} was accepted"))
            .to_string();
        assert!(
            err.contains("broken.safetensors") && err.contains(key),
            "{key} = {value:?}: {err}"
        );
    }
}

#[test]
fn metrics_at_snapshots_go_into_the_log_and_plot() {
    use avatargen::apps::evaluate::{curve_svg, read_evaluations};
    use avatargen::evaluation::Metric;
    use avatargen::training::kept_best;
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let out = dir.path().join("run");
    let mut config = micro_config();
    // A snapshot after every two steps of 4 images.
    config.train.snapshot_kimg = 0.008;
    let options = TrainOptions {
        batch: None,
        world: None,
        overlap: true,
        data,
        out: out.clone(),
        config,
        kimg: 4.0 * 4.0 / 1000.0,
        minutes: None,
        resume: false,
        seed: 3,
        device: Device::Cpu,
        progress: false,
        evaluation: Some(avatargen::training::TrainEvaluation {
            metrics: vec![Metric::DepthBody, Metric::Iou],
            num: 4,
            num_real: 16,
            inception: None,
            vgg16: None,
            depth_model: None,
        }),
    };
    run(&options).unwrap();
    let lines = read_metrics(&out);
    let steps = lines.iter().filter(|l| l.get("step").is_some()).count();
    let evaluations: Vec<_> = lines
        .iter()
        .filter(|l| l.get("evaluation").is_some())
        .collect();
    assert_eq!(steps, 4);
    // Before training, after two steps, after four (the periodic snapshot there is also
    // the final one: not computed twice).
    let kimg: Vec<f64> = evaluations
        .iter()
        .map(|l| l["kimg"].as_f64().unwrap())
        .collect();
    assert_eq!(kimg, [0.0, 0.008, 0.016]);
    let iou = evaluations[0]["evaluation"]["iou"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&iou));
    let rows = read_evaluations(&[out.join("metrics.jsonl")]).unwrap();
    assert_eq!(rows.len(), 3);
    let svg = curve_svg(&rows).unwrap();
    assert!(svg.contains("depth_body") && svg.contains("iou"));

    // best.safetensors: the checkpoint of the trained snapshot (the untrained one has
    // none) with the lowest depth_body, the first metric; resumed with iou first, the
    // kept best was chosen by another metric and gives way to the highest iou after.
    let best_of = |lines: &[serde_json::Value], metric: &str, lowest: bool| {
        lines
            .iter()
            .filter(|l| l.get("evaluation").is_some() && l["kimg"].as_f64().unwrap() > 0.0)
            .map(|l| {
                let v = l["evaluation"][metric].as_f64().unwrap();
                ((l["kimg"].as_f64().unwrap() * 1000.0).round() as u64, v)
            })
            .reduce(|a, b| {
                let better = if lowest { b.1 < a.1 } else { b.1 > a.1 };
                if better {
                    b
                } else {
                    a
                }
            })
            .unwrap()
    };
    let kept = |metric: &str| {
        let path = out.join(avatargen::training::BEST_CHECKPOINT_FILE);
        let meta = checkpoint::read_metadata(&path).unwrap();
        assert_eq!(meta[avatargen::training::BEST_METRIC_KEY], metric);
        let value: f64 = meta[avatargen::training::BEST_VALUE_KEY].parse().unwrap();
        let images = Trainer::resume(&path, Device::Cpu).unwrap().images_seen;
        (images, value)
    };
    let (images, value) = best_of(&lines, "depth_body", true);
    assert_eq!(kept("depth_body"), (images, value));
    // What a run resumed there takes up: only a best by its own first metric, from at
    // most its own images.
    assert_eq!(kept_best(&out, Metric::DepthBody, 16), Some(value));
    assert_eq!(kept_best(&out, Metric::Iou, 16), None);
    assert_eq!(kept_best(&out, Metric::DepthBody, images - 1), None);
    let resumed = TrainOptions {
        kimg: 8.0 * 4.0 / 1000.0,
        resume: true,
        evaluation: options.evaluation.clone().map(|mut e| {
            e.metrics = vec![Metric::Iou, Metric::DepthBody];
            e
        }),
        ..options.clone()
    };
    run(&resumed).unwrap();
    let after: Vec<_> = read_metrics(&out)
        .into_iter()
        .filter(|l| l.get("evaluation").is_some() && l["kimg"].as_f64().unwrap() > 0.016)
        .collect();
    assert_eq!(after.len(), 2);
    assert_eq!(kept("iou"), best_of(&after, "iou", false));
}

#[test]
fn every_ablation_variant_trains_and_the_sweep_resumes() {
    use avatargen::apps::ablate::{run as ablate, variants, AblateRequest};
    use avatargen::evaluation::Metric;
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let out = dir.path().join("ablate");
    let request = AblateRequest {
        data,
        config: micro_config(),
        // One step of 4 images per variant.
        kimg: 0.004,
        out: out.clone(),
        seed: 2,
        only: None,
        metrics: vec![Metric::DepthBody, Metric::Iou],
        num: 2,
        inception: None,
        depth_model: None,
        device: Device::Cpu,
        progress: false,
    };
    let results = ablate(&request).unwrap();
    assert_eq!(results.len(), variants().len());
    for r in &results {
        let iou = r.report.value(Metric::Iou).unwrap();
        assert!((0.0..=1.0).contains(&iou), "{}: {iou}", r.variant);
        assert!(r.kimg >= 0.004);
    }
    // The variants differ where they should: the stored configs carry the change.
    let config_of = |v: &str| {
        let meta = checkpoint::read_metadata(&out.join(v).join("checkpoint.safetensors")).unwrap();
        serde_json::from_str::<Config>(&meta["config"]).unwrap()
    };
    assert!(!config_of("sdf_raw").generator.sdf_residual);
    assert!(!config_of("rd_only").generator.inverse_skinning);
    assert_eq!(config_of("knn_4").generator.knn_k, 4);
    assert!(config_of("base").generator.sdf_residual);
    let md = std::fs::read_to_string(out.join("ablation.md")).unwrap();
    for title in [
        "### Geo.",
        "### Deform.",
        "### SDF Scheme",
        "### Ray Steps",
        "### KNN",
        "| Obs.+raw |",
    ] {
        assert!(md.contains(title), "{title} missing from\n{md}");
    }
    assert!(out.join("ablation.html").is_file());
    // Run again: everything is read back, nothing retrained.
    let before = std::fs::metadata(out.join("base/checkpoint.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    let again = ablate(&request).unwrap();
    let after = std::fs::metadata(out.join("base/checkpoint.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);
    assert_eq!(again.len(), results.len());
    // Unknown variants are refused by name.
    let bad = AblateRequest {
        only: Some(vec!["nope".into()]),
        ..request
    };
    assert!(format!("{}", ablate(&bad).err().unwrap()).contains("nope"));
}

/// ADA's overfitting check sees each set through the discriminator exactly as a
/// training step does: the run's data given as its own held-out set is judged the same
/// to the last digit, and other images of the same kind are judged differently.
#[test]
fn the_discriminator_check_compares_training_held_out_and_generated_images() {
    use avatargen::data::{Dataset, OpenOptions};
    use avatargen::evaluation::overfitting::discriminator_logits;
    use std::sync::Arc;
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let other = dir.path().join("other");
    synthesize(&SynthOptions {
        out: other.clone(),
        count: 8,
        resolution: 32,
        seed: 2,
        ..SynthOptions::default()
    })
    .unwrap();
    let open = |p: &Path| Arc::new(Dataset::open(p, &OpenOptions::default()).unwrap());
    let trainer = Trainer::new(&micro_config(), 0, Device::Cpu).unwrap();
    let same = discriminator_logits(&trainer, open(&data), open(&data), 6, 1, false).unwrap();
    assert_eq!(same.training.count, 6);
    assert_eq!(same.generated.count, 6);
    assert_eq!(same.training.mean, same.held_out.mean);
    assert_eq!(same.training.std, same.held_out.std);
    assert_eq!(same.held_out_towards_generated, 0.0);
    assert_eq!(same.r_t, same.training.mean_sign);
    assert!(same.generated.mean.is_finite() && same.generated.std > 0.0);
    let held = discriminator_logits(&trainer, open(&data), open(&other), 6, 1, false).unwrap();
    assert_eq!(held.training.mean, same.training.mean);
    assert_ne!(held.held_out.mean, same.held_out.mean);
    assert!(discriminator_logits(&trainer, open(&data), open(&other), 0, 1, false).is_err());
    // The final images are judged through the training blur of the checkpoint's kimg.
    assert_eq!(same.blur_sigma, trainer.config.loss.blur_sigma_at(0.0));
    assert!(same.blur_sigma > 0.0 && same.outline.is_none());
}

/// The outline probe moves the outlines of the images the check already judges and
/// leaves every other figure as it was; an empty mask has no outline to move (a change
/// of exactly 0), and data without masks is refused, naming them.
#[test]
fn the_outline_probe_moves_the_outlines_and_nothing_else() {
    use avatargen::data::{Dataset, OpenOptions};
    use avatargen::evaluation::overfitting::discriminator_logits;
    use std::sync::Arc;
    let _turn = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let open = |p: &Path| Arc::new(Dataset::open(p, &OpenOptions::default()).unwrap());
    let trainer = Trainer::new(&micro_config(), 0, Device::Cpu).unwrap();
    let plain = discriminator_logits(&trainer, open(&data), open(&data), 6, 1, false).unwrap();
    let probed = discriminator_logits(&trainer, open(&data), open(&data), 6, 1, true).unwrap();
    for (a, b) in [
        (&plain.training, &probed.training),
        (&plain.held_out, &probed.held_out),
        (&plain.generated, &probed.generated),
    ] {
        assert_eq!((a.mean, a.std), (b.mean, b.std));
    }
    let outline = probed.outline.unwrap();
    for change in [
        outline.real.grown,
        outline.real.shrunk,
        outline.generated.grown,
        outline.generated.shrunk,
    ] {
        assert!(change.is_finite() && change != 0.0, "{outline:?}");
    }

    let blank_dir = tempfile::tempdir().unwrap();
    let blank = dataset(blank_dir.path());
    for entry in std::fs::read_dir(blank.join("masks")).unwrap() {
        let path = entry.unwrap().path();
        image::GrayImage::new(32, 32).save(&path).unwrap();
    }
    let empty = discriminator_logits(&trainer, open(&blank), open(&blank), 6, 1, true)
        .unwrap()
        .outline
        .unwrap();
    assert_eq!((empty.real.grown, empty.real.shrunk), (0.0, 0.0));
    assert_eq!(empty.generated.grown, outline.generated.grown);

    std::fs::remove_dir_all(blank.join("masks")).unwrap();
    let refused = discriminator_logits(&trainer, open(&blank), open(&blank), 6, 1, true)
        .err()
        .unwrap();
    assert!(format!("{refused:#}").contains("masks"), "{refused:#}");
}
