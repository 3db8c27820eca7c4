//! `avatargen train` killed (SIGKILL) in the middle of writing a checkpoint, as a user's
//! machine could kill it, then resumed: the checkpoint on disk is a whole one, the
//! temporary the killed writer left goes at the next start, and the metrics log ends
//! with one row per step. The kill lands at the one moment that matters, the new
//! checkpoint complete in its temporary and not yet renamed, through the writer's test
//! hook (`AVATARGEN_TEST_HOLD_WRITE`), not by timing.

use avatargen::config::Config;
use avatargen::data::{synthesize, SynthOptions};
use avatargen::io::atomic::TEST_HOLD_WRITE_VAR;
use avatargen::training::checkpoint;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The tiny config shrunk to train a step in a second or two on one core, with a
/// snapshot (and so a checkpoint) after every step of four images.
fn micro_config() -> Config {
    let mut c = Config::micro();
    c.train.snapshot_kimg = 0.004;
    c
}

const STEPS: u64 = 3;

fn train(data: &Path, run: &Path, config: Option<&Path>, resume: bool) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_avatargen"));
    command
        .args(["train", "--data"])
        .arg(data)
        .arg("--out")
        .arg(run)
        .args([
            "--kimg",
            &format!("{}", STEPS as f64 * 0.004),
            "--seed",
            "5",
        ])
        .env("OMP_NUM_THREADS", "1")
        .env("RAYON_NUM_THREADS", "1")
        .env_remove(TEST_HOLD_WRITE_VAR);
    if let Some(config) = config {
        command.arg("--config").arg(config);
    }
    if resume {
        command.arg("--resume");
    }
    command
}

/// Kills the child if the test fails before it does.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn step_of(path: &Path) -> u64 {
    checkpoint::read_metadata(path).unwrap()["step"]
        .parse()
        .unwrap()
}

#[test]
fn a_kill_during_a_checkpoint_write_loses_nothing_and_resume_tidies_up() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synthesize(&SynthOptions {
        out: data.clone(),
        count: 8,
        resolution: 32,
        seed: 1,
        ..SynthOptions::default()
    })
    .unwrap();
    let config = dir.path().join("micro.json");
    std::fs::write(&config, serde_json::to_string(&micro_config()).unwrap()).unwrap();
    let run = dir.path().join("run");

    // The second checkpoint write (after step 2) holds before its rename; step 1's
    // checkpoint is in place by then.
    let mut child = Killed(
        train(&data, &run, Some(&config), false)
            .env(TEST_HOLD_WRITE_VAR, "checkpoint.safetensors:2")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the binary runs"),
    );
    let mut said = Vec::new();
    let mut held = None;
    for line in BufReader::new(child.0.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        if let Some(rest) = line.strip_prefix(&format!("{TEST_HOLD_WRITE_VAR}: holding ")) {
            held = Some(PathBuf::from(rest.trim_end_matches(" before its rename")));
            break;
        }
        said.push(line);
    }
    let temporary = held.unwrap_or_else(|| {
        panic!(
            "train ended without reaching the second checkpoint write: {}",
            said.join("\n")
        )
    });
    child.0.kill().unwrap();
    let status = child.0.wait().unwrap();
    assert!(!status.success());

    // What the kill left: the previous checkpoint, whole, and the new one complete in a
    // temporary beside it; rows for both steps in the log, the second past the
    // checkpoint.
    let checkpoint_path = run.join("checkpoint.safetensors");
    assert_eq!(step_of(&checkpoint_path), 1);
    checkpoint::read(&checkpoint_path).expect("the checkpoint on disk loads");
    assert!(
        temporary.starts_with(&run)
            && temporary
                .file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(".checkpoint.safetensors.tmp"),
        "{}",
        temporary.display()
    );
    assert_eq!(step_of(&temporary), 2);
    assert_eq!(logged_steps(&run), vec![1, 2]);

    // Resumed without --config (the run's own), to the end.
    let resumed = train(&data, &run, None, true).output().unwrap();
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let left: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".checkpoint.safetensors.tmp"))
        .collect();
    assert!(left.is_empty(), "temporaries left: {left:?}");
    assert_eq!(step_of(&checkpoint_path), STEPS);
    checkpoint::read(&checkpoint_path).expect("the final checkpoint loads");
    assert_eq!(logged_steps(&run), (1..=STEPS).collect::<Vec<_>>());
}

/// The `step` of every row of the run's metrics log, in order.
fn logged_steps(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let row: serde_json::Value = serde_json::from_str(l).unwrap();
            row["step"].as_u64().unwrap()
        })
        .collect()
}
