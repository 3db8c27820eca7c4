//! Data-parallel training through the built binary on CPU ranks with Gloo, as a user
//! runs it (`avatargen train --nproc N`): two ranks of batch B train as one process of
//! batch 2B, a two-rank checkpoint resumes on one process and continues as the
//! two-rank run does, and a killed or hung worker (rank 0, which serves the job's store,
//! included) ends the job naming its rank.
//!
//! The config is the micro one of the training tests with the two batch statistics that
//! stay within a rank by design (as in StyleGAN2-ADA and EG3D, whose GPUs each keep
//! their own) switched off: the minibatch-std groups (group 1) and the partner of the
//! conditioning swap (probability 0). Everything else is compared as it trains.

use avatargen::config::Config;
use avatargen::data::{synthesize, SynthOptions};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};
use tch::Tensor;

/// Global batch of every run here, and steps per run.
const BATCH: usize = 4;
const STEPS: usize = 4;

fn micro_config() -> Config {
    let mut c = Config::micro();
    c.train.batch_size = BATCH;
    c.train.snapshot_kimg = 1000.0;
    c.train.face_discriminator = true;
    c.train.mbstd_group = 1;
    c.train.swap_probability = 0.0;
    // R1 on steps 0 and 2: both the plain and the regularised discriminator pass.
    c.loss.r1_interval = 2;
    c
}

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    data: PathBuf,
    config: PathBuf,
}

fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let data = root.join("data");
    synthesize(&SynthOptions {
        out: data.clone(),
        count: 16,
        resolution: 32,
        seed: 1,
        ..SynthOptions::default()
    })
    .unwrap();
    let config = root.join("micro.json");
    std::fs::write(&config, serde_json::to_string(&micro_config()).unwrap()).unwrap();
    Fixture {
        _dir: dir,
        root,
        data,
        config,
    }
}

fn avatargen(args: &[String]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_avatargen"));
    command
        .args(args)
        .env("OMP_NUM_THREADS", "1")
        .env("RAYON_NUM_THREADS", "1")
        .env_remove("WORLD_SIZE")
        .env_remove("RANK");
    command
}

/// `avatargen train` of `steps` global batches into `out`, on `nproc` ranks (None: one
/// process, no launcher).
fn train(f: &Fixture, out: &str, steps: usize, nproc: Option<usize>, resume: bool) -> PathBuf {
    let out = f.root.join(out);
    let mut args: Vec<String> = [
        "train",
        "--data",
        f.data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--kimg",
        &format!("{}", (steps * BATCH) as f64 / 1000.0),
        "--seed",
        "3",
        "--batch",
        &BATCH.to_string(),
        "--collective-timeout",
        "120",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if resume {
        args.push("--resume".into());
    } else {
        args.extend(["--config".into(), f.config.to_str().unwrap().into()]);
    }
    if let Some(n) = nproc {
        args.extend(["--nproc".into(), n.to_string()]);
    }
    let output: Output = avatargen(&args).output().unwrap();
    assert!(
        output.status.success(),
        "train {out:?} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    out
}

/// The step rows of a run's metrics log, by step.
fn step_rows(run: &Path) -> BTreeMap<u64, serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter_map(|row| Some((row.get("step")?.as_u64()?, row)))
        .collect()
}

const LOSSES: [&str; 8] = [
    "generator",
    "discriminator",
    "adversarial_g",
    "r1",
    "eikonal",
    "prior",
    "real_logit",
    "fake_logit",
];

/// Every logged loss of every step agrees within `tolerance` (relative to 1 + |value|).
fn assert_same_losses(a: &Path, b: &Path, tolerance: f64) {
    let (ra, rb) = (step_rows(a), step_rows(b));
    assert_eq!(
        ra.keys().collect::<Vec<_>>(),
        rb.keys().collect::<Vec<_>>(),
        "{a:?} and {b:?} logged different steps"
    );
    for (step, row) in &ra {
        for name in LOSSES {
            let x = row[name].as_f64().unwrap();
            let y = rb[step][name].as_f64().unwrap();
            assert!(
                (x - y).abs() <= tolerance * (1.0 + x.abs()),
                "step {step} {name}: {x} in {a:?} against {y} in {b:?}"
            );
        }
    }
}

/// Every tensor of the two checkpoints (both generators, the discriminators, Adam's
/// moments) agrees within `tolerance`, relative to the tensor's own scale; returns the
/// largest difference found, for the message of a caller.
fn assert_same_checkpoints(a: &Path, b: &Path, tolerance: f64) -> f64 {
    let load = |run: &Path| -> BTreeMap<String, Tensor> {
        Tensor::read_safetensors(run.join("checkpoint.safetensors"))
            .unwrap()
            .into_iter()
            .collect()
    };
    let (ta, tb) = (load(a), load(b));
    assert_eq!(
        ta.keys().collect::<Vec<_>>(),
        tb.keys().collect::<Vec<_>>(),
        "the checkpoints hold different tensors"
    );
    let mut largest: f64 = 0.0;
    for (name, x) in &ta {
        let y = &tb[name];
        assert_eq!(x.size(), y.size(), "{name}");
        if !x.is_floating_point() {
            assert!(x.equal(y), "{name}");
            continue;
        }
        let scale = 1.0 + x.abs().max().double_value(&[]);
        let difference = (x - y).abs().max().double_value(&[]) / scale;
        largest = largest.max(difference);
        assert!(
            difference <= tolerance,
            "{name}: differs by {difference} (relative) between {a:?} and {b:?}"
        );
    }
    largest
}

#[test]
fn two_ranks_of_batch_two_train_as_one_process_of_batch_four() {
    let f = fixture();
    let alone = train(&f, "alone", STEPS, None, false);
    let ranks = train(&f, "ranks", STEPS, Some(2), false);
    assert_eq!(step_rows(&ranks).len(), STEPS);
    assert_same_losses(&alone, &ranks, 1e-4);
    let largest = assert_same_checkpoints(&alone, &ranks, 1e-4);
    eprintln!("largest relative difference of a checkpoint tensor: {largest:e}");
}

#[test]
fn a_two_rank_checkpoint_resumes_on_one_process_as_the_two_rank_run_continues() {
    let f = fixture();
    let continuous = train(&f, "continuous", STEPS, Some(2), false);
    let halfway = train(&f, "resumed", STEPS / 2, Some(2), false);
    assert_eq!(step_rows(&halfway).len(), STEPS / 2);
    // One process at the same global batch takes over the two ranks' checkpoint.
    let resumed = train(&f, "resumed", STEPS, None, true);
    assert_same_losses(&continuous, &resumed, 1e-4);
    let largest = assert_same_checkpoints(&continuous, &resumed, 1e-4);
    eprintln!("largest relative difference of a checkpoint tensor: {largest:e}");
}

/// The processes whose parent is `pid` (Linux `/proc`).
fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The `RANK` in a process's environment.
fn rank_of(pid: u32) -> Option<String> {
    let environ = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
    environ
        .split(|&b| b == 0)
        .filter_map(|v| std::str::from_utf8(v).ok())
        .find_map(|v| v.strip_prefix("RANK=").map(str::to_string))
}

/// Starts a long two-rank job, waits until it trains, then sends rank `rank` `signal`;
/// returns the job's exit status and stderr (bounded waits, so that a broken launcher or
/// a job that hangs fails the test instead of hanging it), that rank's process id and the
/// workers' ids.
fn signal_rank(
    f: &Fixture,
    rank: usize,
    name: &str,
    signal: &str,
    timeout: &str,
) -> (std::process::ExitStatus, String, u32, Vec<u32>) {
    let out = f.root.join(name);
    let mut job = avatargen(&[
        "train".into(),
        "--data".into(),
        f.data.to_str().unwrap().into(),
        "--out".into(),
        out.to_str().unwrap().into(),
        "--kimg".into(),
        "10".into(),
        "--config".into(),
        f.config.to_str().unwrap().into(),
        "--nproc".into(),
        "2".into(),
        "--collective-timeout".into(),
        timeout.into(),
    ])
    .stderr(Stdio::piped())
    .stdout(Stdio::null())
    .spawn()
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(600);
    while step_rows_if_any(&out) == 0 {
        assert!(Instant::now() < deadline, "the job never trained");
        assert!(job.try_wait().unwrap().is_none(), "the job ended early");
        std::thread::sleep(Duration::from_millis(200));
    }
    let workers = children_of(job.id());
    let victim = workers
        .iter()
        .copied()
        .find(|&pid| rank_of(pid) == Some(rank.to_string()))
        .expect("the rank is a child of the launcher");
    let sent = Command::new("kill")
        .args([signal, &victim.to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let deadline = Instant::now() + Duration::from_secs(300);
    let status = loop {
        if let Some(status) = job.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = job.kill();
            for pid in &workers {
                let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            }
            panic!("the job went on after its rank {rank} got {signal}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(job.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    // The launcher stopped (and reaped) every worker: none is left.
    for pid in &workers {
        assert!(
            !Path::new(&format!("/proc/{pid}")).exists(),
            "worker {pid} outlived the job"
        );
    }
    (status, stderr, victim, workers)
}

#[test]
fn a_killed_worker_stops_the_job_naming_its_rank() {
    let f = fixture();
    let (status, stderr, victim, _) = signal_rank(&f, 1, "killed", "-KILL", "60");
    assert!(!status.success(), "the job succeeded: {stderr}");
    assert!(
        stderr.contains(&format!(
            "rank 1 of 2 (process {victim}) was killed by signal 9"
        )),
        "{stderr}"
    );
}

#[test]
fn a_hung_worker_ends_the_job_after_the_collective_timeout_naming_its_rank() {
    let f = fixture();
    // Stopped, rank 1 neither dies nor answers: only the timeout can end the job.
    let (status, stderr, _, _) = signal_rank(&f, 1, "hung", "-STOP", "5");
    assert!(!status.success(), "the job succeeded: {stderr}");
    assert!(
        stderr.contains("rank 0 of 2: ")
            && stderr.contains("failed within the 5 s collective timeout")
            && stderr.contains("not answering: rank 1 (no sign of life in"),
        "{stderr}"
    );
    assert!(stderr.contains("rank 0 of 2 (process"), "{stderr}");
}

#[test]
fn a_hung_rank_zero_ends_the_job_although_the_store_it_serves_stops_answering() {
    let f = fixture();
    // Stopped, rank 0 takes the job's store with it: every read of it would wait for
    // good, so the other rank's diagnosis must give up on the store and still end.
    let (status, stderr, _, _) = signal_rank(&f, 0, "hung0", "-STOP", "5");
    assert!(!status.success(), "the job succeeded: {stderr}");
    assert!(
        stderr.contains("rank 1 of 2: ")
            && stderr.contains("failed within the 5 s collective timeout")
            && stderr.contains(
                "not answering: rank 0 (the job's store, which it serves, did not answer within"
            ),
        "{stderr}"
    );
}

fn step_rows_if_any(run: &Path) -> usize {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .map(|t| t.lines().filter(|l| l.contains("\"step\"")).count())
        .unwrap_or(0)
}

/// Runs `args` with the extra environment `variables`; the command must fail cleanly (a
/// non-zero exit, no panic) with a message holding every one of `names`.
fn expect_clean_failure(case: &str, args: &[&str], variables: &[(&str, &str)], names: &[&str]) {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let mut command = avatargen(&args);
    command.envs(variables.iter().copied());
    let out = command.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{case}: accepted ({stderr})");
    assert!(
        !matches!(out.status.code(), Some(101) | Some(134) | None) && !stderr.contains("panicked"),
        "{case}: crashed: {stderr}"
    );
    for name in names {
        assert!(
            stderr.contains(name),
            "{case}: does not name {name:?}: {stderr}"
        );
    }
}

#[test]
fn bad_launch_input_is_one_clear_error_naming_the_flag_or_variable() {
    let f = fixture();
    let out = f.root.join("bad");
    let (data, out, config) = (
        f.data.to_str().unwrap(),
        out.to_str().unwrap(),
        f.config.to_str().unwrap(),
    );
    let train = [
        "train", "--data", data, "--out", out, "--kimg", "1", "--config", config,
    ];
    let with = |extra: &[&'static str]| -> Vec<&str> {
        train.iter().copied().chain(extra.iter().copied()).collect()
    };
    let torchrun = [
        ("WORLD_SIZE", "2"),
        ("RANK", "0"),
        ("MASTER_ADDR", "127.0.0.1"),
        ("MASTER_PORT", "1"),
    ];
    expect_clean_failure(
        "indivisible batch",
        &with(&["--nproc", "2", "--batch", "3"]),
        &[],
        &["--batch 3", "2 ranks"],
    );
    expect_clean_failure("no workers", &with(&["--nproc", "0"]), &[], &["--nproc 0"]);
    expect_clean_failure(
        "zero timeout",
        &with(&["--collective-timeout", "0"]),
        &[],
        &["--collective-timeout 0"],
    );
    expect_clean_failure(
        "--nproc under torchrun",
        &with(&["--nproc", "2"]),
        &torchrun,
        &["--nproc", "WORLD_SIZE"],
    );
    expect_clean_failure(
        "rank beyond the world",
        &with(&[]),
        &[
            ("WORLD_SIZE", "2"),
            ("RANK", "2"),
            ("MASTER_ADDR", "x"),
            ("MASTER_PORT", "1"),
        ],
        &["RANK=2", "WORLD_SIZE=2"],
    );
    expect_clean_failure(
        "indivisible batch under torchrun",
        &with(&["--batch", "5"]),
        &torchrun,
        &["--batch 5", "2 ranks"],
    );
    // Rank 0 of two, alone: the rendezvous gives up after the timeout instead of
    // waiting for ever, naming where it waited.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
        .to_string();
    let port: &'static str = Box::leak(port.into_boxed_str());
    expect_clean_failure(
        "a rank that never comes",
        &with(&["--collective-timeout", "2"]),
        &[
            ("WORLD_SIZE", "2"),
            ("RANK", "0"),
            ("MASTER_ADDR", "127.0.0.1"),
            ("MASTER_PORT", port),
        ],
        &[
            "rank 0: cannot join the gloo process group of 2 ranks",
            "within 2 s",
        ],
    );
}

#[test]
fn workers_end_with_their_launcher() {
    let f = fixture();
    // A launcher stopped from outside (a scheduler, `timeout`) takes its ranks along.
    let out = f.root.join("orphans");
    let mut job = avatargen(&[
        "train".into(),
        "--data".into(),
        f.data.to_str().unwrap().into(),
        "--out".into(),
        out.to_str().unwrap().into(),
        "--kimg".into(),
        "10".into(),
        "--config".into(),
        f.config.to_str().unwrap().into(),
        "--nproc".into(),
        "2".into(),
    ])
    .stderr(Stdio::null())
    .stdout(Stdio::null())
    .spawn()
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(600);
    while step_rows_if_any(&out) == 0 {
        assert!(Instant::now() < deadline, "the job never trained");
        std::thread::sleep(Duration::from_millis(200));
    }
    let workers = children_of(job.id());
    assert_eq!(workers.len(), 2);
    job.kill().unwrap();
    job.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let alive = |pid: &u32| {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .is_ok_and(|stat| !stat.contains(") Z "))
    };
    while workers.iter().any(alive) {
        if Instant::now() > deadline {
            for pid in &workers {
                let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            }
            panic!("workers {workers:?} outlived their launcher");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}
