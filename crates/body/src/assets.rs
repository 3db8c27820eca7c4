//! Finding the bundled assets (the default body) without the user setting anything.

use crate::error::{BodyError, Result};
use std::path::PathBuf;

/// Relative path of the default body inside `assets/`.
pub const DEFAULT_BODY: &str = "body/default_body.npz";

/// Candidate `assets/` folders, first match wins: `$AVATARGEN_ASSETS`, `assets/` beside
/// the running executable or up to three folders above it (a release binary in
/// `target/release/`), and the source tree this crate was built from.
pub fn asset_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(dir) = std::env::var_os("AVATARGEN_ASSETS") {
        dirs.push(PathBuf::from(dir));
    }
    if let Ok(exe) = std::env::current_exe() {
        let mut dir = exe.parent().map(|p| p.to_path_buf());
        for _ in 0..4 {
            let Some(d) = dir else { break };
            dirs.push(d.join("assets"));
            dir = d.parent().map(|p| p.to_path_buf());
        }
    }
    dirs.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets"));
    dirs
}

/// Path of an asset, or an error listing where it was looked for.
pub fn asset_path(relative: &str) -> Result<PathBuf> {
    let dirs = asset_dirs();
    dirs.iter()
        .map(|d| d.join(relative))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            let tried: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
            BodyError::Invalid(format!(
                "asset `{relative}` not found; looked in {} (set AVATARGEN_ASSETS to the assets folder)",
                tried.join(", ")
            ))
        })
}

pub fn default_body_path() -> Result<PathBuf> {
    asset_path(DEFAULT_BODY)
}

/// A pose file bundled under `assets/poses/` (`t_pose`, `a_pose`, `walk`, `wave`,
/// `contrapposto`, `squat`), by name.
pub fn asset_pose(name: &str) -> Result<crate::BodyPose> {
    crate::BodyPose::from_json_file(&asset_path(&format!("poses/{name}.json"))?)
}
