//! Helpers shared by tracc's end-to-end tests (in `tests/`).

use std::path::PathBuf;

pub mod fuzz;

/// The `shared/` folder of facts and real data beside the repository root, if present.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "note: {} is absent; tests that read shared data are skipped",
            dir.display()
        );
        None
    }
}
