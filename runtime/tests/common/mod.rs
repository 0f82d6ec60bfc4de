//! Helpers shared by the runtime's end-to-end tests.

use std::path::{Path, PathBuf};

use g1_model::task::Task;
use policy_export::{Checkpoint, PolicyConfig, onnx};

/// A flat-task policy whose action is 0 everywhere (the default pose), written to `dir`.
pub fn hold_policy(dir: &Path) -> PathBuf {
    let path = dir.join("hold.onnx");
    let config = PolicyConfig {
        layers: 1,
        head_hidden: vec![64],
        ..PolicyConfig::paper(Task::Flat)
    };
    onnx::export_to_file(&Checkpoint::random(config, 1, 0.0), &path).expect("export");
    path
}
