//! Helpers shared by the integration tests.

use std::path::{Path, PathBuf};

/// `../shared/<marker>`'s parent folder `../shared` if `marker` exists there; otherwise
/// `None` with a "skipped" line, or a panic when `WBUMI_REQUIRE_SHARED` is set (as `.ci/run`
/// does), which turns missing reference material into a failure.
pub fn shared_with(marker: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    if dir.join(marker).exists() {
        return Some(dir);
    }
    if std::env::var("WBUMI_REQUIRE_SHARED").is_ok() {
        panic!(
            "WBUMI_REQUIRE_SHARED is set but {} is missing",
            dir.join(marker).display()
        );
    }
    eprintln!("skipped: {} not found", dir.join(marker).display());
    None
}
