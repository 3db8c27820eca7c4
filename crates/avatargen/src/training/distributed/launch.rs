//! How a process learns its place in a job: torchrun's environment (`RANK`,
//! `WORLD_SIZE`, `LOCAL_RANK`, `MASTER_ADDR`, `MASTER_PORT`, which `torchrun`, the
//! Kubernetes PyTorchJob operator and a `srun` line that exports them all provide), and
//! `--nproc N`, which starts N local workers of this very binary with that environment
//! and watches them as torchrun does: when one fails, the others are stopped and the
//! job fails naming the rank.

use super::group::Rendezvous;
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::ffi::OsString;
use std::process::{Child, Command, ExitStatus};
use std::time::Duration;

/// The longest a collective waits by default, as torch.distributed's own default: long
/// enough for rank 0's snapshot evaluations, which the others wait out at their next
/// collective.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(30 * 60);

/// A rank of a job started by torchrun (or anything that sets its variables).
#[derive(Debug, Clone)]
pub struct Launch {
    pub rendezvous: Rendezvous,
    /// This process's index among the ranks on its machine (its GPU).
    pub local_rank: usize,
}

fn parse_count(name: &str, text: &str) -> Result<usize> {
    text.trim()
        .parse::<usize>()
        .with_context(|| format!("{name}={text:?} is not a whole number"))
}

/// This process's place from `variables` (the environment): None when `WORLD_SIZE` is
/// not set (a process alone); otherwise every variable must be there and consistent,
/// and the error names the one that is not.
pub fn from_variables(
    variables: &HashMap<String, String>,
    timeout: Duration,
) -> Result<Option<Launch>> {
    let Some(world) = variables.get("WORLD_SIZE") else {
        return Ok(None);
    };
    let world_size = parse_count("WORLD_SIZE", world)?;
    anyhow::ensure!(world_size >= 1, "WORLD_SIZE=0: a job has at least one rank");
    let get = |name: &str| -> Result<&String> {
        variables.get(name).with_context(|| {
            format!("WORLD_SIZE is set ({world_size}) but {name} is not: a distributed launch sets RANK, WORLD_SIZE, MASTER_ADDR and MASTER_PORT (torchrun does)")
        })
    };
    let rank = parse_count("RANK", get("RANK")?)?;
    anyhow::ensure!(
        rank < world_size,
        "RANK={rank} is not below WORLD_SIZE={world_size}"
    );
    let local_rank = match variables.get("LOCAL_RANK") {
        Some(text) => parse_count("LOCAL_RANK", text)?,
        None => 0,
    };
    let master_addr = get("MASTER_ADDR")?.trim().to_string();
    anyhow::ensure!(!master_addr.is_empty(), "MASTER_ADDR is empty");
    let port_text = get("MASTER_PORT")?;
    let master_port = match port_text.trim().parse::<u16>() {
        Ok(p) if p > 0 => p,
        _ => bail!("MASTER_PORT={port_text:?} is not a port in 1..=65535"),
    };
    Ok(Some(Launch {
        rendezvous: Rendezvous {
            master_addr,
            master_port,
            rank,
            world_size,
            timeout,
        },
        local_rank,
    }))
}

/// [`from_variables`] on this process's environment.
pub fn from_environment(timeout: Duration) -> Result<Option<Launch>> {
    from_variables(&std::env::vars().collect(), timeout)
}

/// A port free on this machine now, for a local job's rendezvous (torchrun's choice
/// too: a race with another program taking it in between is possible and would fail
/// the rendezvous with a clear message, never silently).
fn free_port() -> Result<u16> {
    let listener =
        std::net::TcpListener::bind("127.0.0.1:0").context("cannot find a free local port")?;
    Ok(listener.local_addr()?.port())
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with status {code}"),
        (None, Some(signal)) => format!("was killed by signal {signal}"),
        _ => "ended".to_string(),
    }
}

/// Starts `workers` copies of this binary with `arguments` on this machine, ranks 0 to
/// N−1 meeting on a free loopback port, and waits for them. The first that fails stops
/// the others, and the error names it; Ok once every rank has succeeded.
pub fn spawn_local_workers(workers: usize, arguments: &[OsString]) -> Result<()> {
    anyhow::ensure!(
        (1..=1024).contains(&workers),
        "--nproc {workers} is outside 1..=1024"
    );
    let program =
        std::env::current_exe().context("cannot find this program to start its workers")?;
    let port = free_port()?;
    // torchrun's rule: one intra-op thread per worker unless the user chose.
    let threads = std::env::var_os("OMP_NUM_THREADS").is_none().then(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        (cores / workers).max(1).to_string()
    });
    let mut children: Vec<Option<Child>> = Vec::with_capacity(workers);
    for rank in 0..workers {
        let mut command = Command::new(&program);
        command
            .args(arguments)
            .env("RANK", rank.to_string())
            .env("LOCAL_RANK", rank.to_string())
            .env("WORLD_SIZE", workers.to_string())
            .env("LOCAL_WORLD_SIZE", workers.to_string())
            .env("MASTER_ADDR", "127.0.0.1")
            .env("MASTER_PORT", port.to_string());
        if let Some(t) = &threads {
            command.env("OMP_NUM_THREADS", t);
        }
        end_with_launcher(&mut command);
        match command.spawn() {
            Ok(child) => children.push(Some(child)),
            Err(e) => {
                stop_all(&mut children);
                bail!("cannot start rank {rank} ({}): {e}", program.display());
            }
        }
    }
    let mut running = workers;
    while running > 0 {
        // Every rank that ended since the last look: when one dies, the others soon
        // fail in their collectives too, and the one killed by a signal (or, among
        // equals, the lowest rank) is the cause to name first.
        let mut failed: Vec<(bool, usize, u32, ExitStatus)> = Vec::new();
        for (rank, slot) in children.iter_mut().enumerate() {
            let Some(child) = slot.as_mut() else {
                continue;
            };
            match child.try_wait() {
                Ok(None) => {}
                Ok(Some(status)) => {
                    if !status.success() {
                        failed.push((status.code().is_some(), rank, child.id(), status));
                    }
                    *slot = None;
                    running -= 1;
                }
                Err(e) => {
                    stop_all(&mut children);
                    bail!("cannot watch rank {rank}: {e}");
                }
            }
        }
        if !failed.is_empty() {
            stop_all(&mut children);
            failed.sort_by_key(|f| (f.0, f.1));
            let named: Vec<String> = failed
                .iter()
                .map(|(_, rank, pid, status)| {
                    format!(
                        "rank {rank} of {workers} (process {pid}) {}",
                        describe(*status)
                    )
                })
                .collect();
            bail!(
                "{}; stopped the other ranks (a failing rank's own message, if it left one, is above)",
                named.join("; ")
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

/// Makes the worker end when the launcher does (killed by a scheduler, `timeout` or a
/// user), so that no rank trains on as an orphan.
fn end_with_launcher(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    let launcher = std::process::id() as libc::pid_t;
    // SAFETY: the closure runs in the child between fork and exec and calls only
    // async-signal-safe functions (prctl, getppid, _exit).
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher may have ended before the request took hold.
            if libc::getppid() != launcher {
                libc::_exit(1);
            }
            Ok(())
        });
    }
}

/// Kills and reaps every worker still running.
fn stop_all(children: &mut [Option<Child>]) {
    for child in children.iter_mut().flatten() {
        let _ = child.kill();
    }
    for child in children.iter_mut().flatten() {
        let _ = child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn variables(pairs: &[(&str, &str)]) -> HashMap<String, String> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn torchrun_variables_give_the_rank_and_bad_ones_are_named() {
        let t = DEFAULT_TIMEOUT;
        assert!(from_variables(&variables(&[]), t).unwrap().is_none());
        let good = [
            ("WORLD_SIZE", "4"),
            ("RANK", "3"),
            ("LOCAL_RANK", "1"),
            ("MASTER_ADDR", "node0"),
            ("MASTER_PORT", "29500"),
        ];
        let launch = from_variables(&variables(&good), t).unwrap().unwrap();
        let r = &launch.rendezvous;
        assert_eq!(
            (
                r.rank,
                r.world_size,
                launch.local_rank,
                r.master_addr.as_str(),
                r.master_port
            ),
            (3, 4, 1, "node0", 29500)
        );
        let cases: [(&str, &str, &str); 5] = [
            ("RANK", "4", "RANK=4 is not below WORLD_SIZE=4"),
            ("RANK", "x", "RANK=\"x\""),
            ("MASTER_PORT", "70000", "MASTER_PORT=\"70000\""),
            ("WORLD_SIZE", "-1", "WORLD_SIZE=\"-1\""),
            ("LOCAL_RANK", "one", "LOCAL_RANK=\"one\""),
        ];
        for (name, value, expected) in cases {
            let mut v = variables(&good);
            v.insert(name.to_string(), value.to_string());
            let e = from_variables(&v, t).unwrap_err().to_string();
            assert!(e.contains(expected), "{name}={value}: {e}");
        }
        let mut v = variables(&good);
        v.remove("MASTER_ADDR");
        let e = from_variables(&v, t).unwrap_err().to_string();
        assert!(e.contains("MASTER_ADDR is not"), "{e}");
    }
}
