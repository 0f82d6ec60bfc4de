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

/// A box-jump policy from seeded random weights (one trunk layer, a 128-wide head), exported
/// to `path`: no trained policy is needed to exercise the runtime.
pub fn random_policy(seed: u64, path: &Path) {
    let config = PolicyConfig {
        layers: 1,
        head_hidden: vec![128],
        ..PolicyConfig::paper(Task::BoxJump)
    };
    onnx::export_to_file(&Checkpoint::random(config, seed, 0.05), path).expect("export");
}

/// `runtime --backend sim --task box-jump --policy P [--reference R] --tau 0.5 --duration D
/// --log L`: a sim run released at τ = 0.5 s, logged.
pub fn sim_run(policy: &Path, reference: Option<&Path>, duration_s: &str, log: &Path) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "--backend".as_ref(),
        "sim".as_ref(),
        "--task".as_ref(),
        "box-jump".as_ref(),
        "--policy".as_ref(),
        policy.as_os_str(),
    ];
    if let Some(r) = reference {
        args.extend(["--reference".as_ref(), r.as_os_str()]);
    }
    args.extend([
        "--tau".as_ref(),
        "0.5".as_ref(),
        "--duration".as_ref(),
        duration_s.as_ref(),
        "--log".as_ref(),
        log.as_os_str(),
    ]);
    runtime(&args)
}

/// Its standard output, after checking that it succeeded.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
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
