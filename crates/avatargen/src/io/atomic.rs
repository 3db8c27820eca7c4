//! Writing outputs so that a crash or a bad input never leaves a half-written file in
//! place of a good one: write beside the target, then rename over it.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes).map_err(Into::into))
}

/// As [`write_atomic`], with the content produced by `fill` into a buffered writer.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let name = path
        .file_name()
        .with_context(|| format!("{} is not a file path", path.display()))?;
    let temporary = dir.join(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let file = std::fs::File::create(&temporary)
            .with_context(|| format!("cannot create {}", temporary.display()))?;
        let mut writer = std::io::BufWriter::new(file);
        fill(&mut writer)?;
        let file = writer.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        hold_for_tests(path, &temporary);
        std::fs::rename(&temporary, path)
            .with_context(|| format!("cannot move the new file into {}", path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    // Whatever failed (a full disk most often), the error names the file.
    result.with_context(|| format!("cannot write {}", path.display()))
}

/// A test hook, not a setting: with `AVATARGEN_TEST_HOLD_WRITE=NAME:N` in the
/// environment, the Nth atomic write of a file named NAME in this process stops with its
/// temporary complete and not yet renamed, says so on stderr (a line starting with the
/// variable's name) and waits to be killed. A test kills the writer there, at the one
/// moment a crash could tear a checkpoint, instead of guessing the moment by timing.
pub const TEST_HOLD_WRITE_VAR: &str = "AVATARGEN_TEST_HOLD_WRITE";

fn hold_for_tests(path: &Path, temporary: &Path) {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static WRITES: AtomicUsize = AtomicUsize::new(0);
    let Ok(spec) = std::env::var(TEST_HOLD_WRITE_VAR) else {
        return;
    };
    let Some((name, nth)) = spec.rsplit_once(':') else {
        return;
    };
    if path.file_name() != Some(std::ffi::OsStr::new(name)) {
        return;
    }
    let count = WRITES.fetch_add(1, Ordering::SeqCst) + 1;
    if nth.parse() != Ok(count) {
        return;
    }
    eprintln!(
        "{TEST_HOLD_WRITE_VAR}: holding {} before its rename",
        temporary.display()
    );
    loop {
        std::thread::park();
    }
}

/// Appends `value` as one JSON line to `file` (open for appending at `path`) in a single
/// write, so a failure leaves at most one torn line, which a resume drops; the error
/// names the file (a full disk says "No space left on device").
pub fn append_json_line(
    file: &mut std::fs::File,
    path: &Path,
    value: &impl serde::Serialize,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let mut line = serde_json::to_vec(value)?;
    line.push(b'\n');
    file.write_all(&line)
        .with_context(|| format!("cannot append to {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("checkpoint.safetensors");
        std::fs::write(&target, b"the good one").unwrap();
        let full = || -> anyhow::Result<()> { Err(std::io::Error::from_raw_os_error(28).into()) };
        let e = write_atomic_with(&target, |_| full()).unwrap_err();
        let chain = format!("{e:#}");
        assert!(
            chain.contains("checkpoint.safetensors") && chain.contains("No space left"),
            "{chain}"
        );
        assert_eq!(std::fs::read(&target).unwrap(), b"the good one");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

        // Linux's /dev/full fails every write with ENOSPC.
        let dev_full = Path::new("/dev/full");
        if let Ok(mut file) = std::fs::OpenOptions::new().append(true).open(dev_full) {
            let e =
                append_json_line(&mut file, dev_full, &serde_json::json!({"step": 1})).unwrap_err();
            let chain = format!("{e:#}");
            assert!(
                chain.contains("cannot append to /dev/full") && chain.contains("No space left"),
                "{chain}"
            );
        }
    }
}
