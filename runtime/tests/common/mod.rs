//! Helpers shared by the runtime's end-to-end tests (each test binary uses some of them).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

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

/// `runtime sim-server --transport dds` on loopback (flat task), writing its counters to
/// `stats`, with `args` after; its stderr goes to `stderr`.
pub fn dds_sim(args: &[&str], stats: &Path, stderr: Stdio) -> Child {
    Command::new(env!("CARGO_BIN_EXE_runtime"))
        .args([
            "sim-server",
            "--transport",
            "dds",
            "--network-interface",
            "lo",
            "--task",
            "flat",
            "--stats",
        ])
        .arg(stats)
        .args(args)
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("start the DDS sim")
}

/// The `runtime` binary run to completion with `args` (no `LD_LIBRARY_PATH`: the rpath must
/// find every native library; no backtraces in the messages tests read).
pub fn runtime(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_runtime"))
        .env_remove("LD_LIBRARY_PATH")
        .env("RUST_BACKTRACE", "0")
        .args(args)
        .output()
        .expect("run runtime")
}
