//! Shared helpers of the cross-crate scenario tests.

use std::path::PathBuf;

/// The workspace root (this crate lives in `tests/`).
pub fn workspace_root() -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    here.parent().map(PathBuf::from).unwrap_or(here)
}

/// A file or folder under `assets/`.
pub fn asset(relative: &str) -> PathBuf {
    workspace_root().join("assets").join(relative)
}
