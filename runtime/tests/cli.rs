//! The `runtime` binary on the sim backend with policies exported from seeded random weights
//! (no trained policy exists yet): identical runs give byte-identical logs, replay verifies
//! them, and a swapped policy or a truncated log is refused with a clear message.

use std::path::Path;
use std::process::{Command, Output};

use g1_model::task::Task;
use policy_export::{Checkpoint, PolicyConfig, onnx};

fn export(seed: u64, path: &Path) {
    let config = PolicyConfig {
        layers: 1,
        head_hidden: vec![128],
        ..PolicyConfig::paper(Task::BoxJump)
    };
    onnx::export_to_file(&Checkpoint::random(config, seed, 0.05), path).expect("export");
}

fn runtime(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_runtime"))
        .env_remove("LD_LIBRARY_PATH")
        .env("RUST_BACKTRACE", "0")
        .args(args)
        .output()
        .expect("run runtime")
}

/// `runtime replay LOG --policy P [--reference R]`.
fn replay(log: &Path, policy: &Path, reference: Option<&Path>) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "replay".as_ref(),
        log.as_os_str(),
        "--policy".as_ref(),
        policy.as_os_str(),
    ];
    if let Some(r) = reference {
        args.extend(["--reference".as_ref(), r.as_os_str()]);
    }
    runtime(&args)
}

#[test]
fn sim_runs_are_byte_identical_and_replay_verifies_them_random_weights() {
    let dir = std::env::temp_dir().join(format!("tracc-runtime-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let (policy, other) = (dir.join("p.onnx"), dir.join("q.onnx"));
    export(1, &policy);
    export(2, &other);
    let logs = [dir.join("a.log"), dir.join("b.log")];
    for log in &logs {
        let out = runtime(&[
            "--backend".as_ref(),
            "sim".as_ref(),
            "--task".as_ref(),
            "box-jump".as_ref(),
            "--policy".as_ref(),
            policy.as_os_str(),
            "--tau".as_ref(),
            "0.5".as_ref(),
            "--duration".as_ref(),
            "2".as_ref(),
            "--log".as_ref(),
            log.as_os_str(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(stdout.contains("60 records"), "{stdout}");
        assert!(
            stdout.contains("tilt rule absolute (from the policy file)"),
            "{stdout}"
        );
        assert!(stdout.contains("task: box-jump (success no"), "{stdout}");
    }
    let a = std::fs::read(&logs[0]).expect("log");
    assert!(
        a == std::fs::read(&logs[1]).expect("log"),
        "two identical runs wrote different logs"
    );

    let out = replay(&logs[0], &policy, None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("60 ticks"));

    let out = replay(&logs[0], &other, None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("is not the policy"),
        "{err}"
    );

    let cut = dir.join("cut.log");
    std::fs::write(&cut, &a[..a.len() * 2 / 3]).expect("write");
    let out = replay(&cut, &policy, None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("truncated in record") && err.contains("verified"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_reference_csv_is_followed_logged_and_required_for_replay_random_weights() {
    let dir = std::env::temp_dir().join(format!("tracc-runtime-ref-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let policy = dir.join("p.onnx");
    export(3, &policy);
    // A 2 s reference: the standing pose walking its pelvis forward by 10 cm.
    let poses: Vec<_> = (0..60)
        .map(|k| {
            let mut p = g1_model::pose::DEFAULT_STANDING.pelvis_in_world_m;
            p[0] += 0.1 * k as f64 / 59.0;
            (
                p,
                [1.0, 0.0, 0.0, 0.0],
                g1_model::pose::DEFAULT_STANDING.q_rad,
            )
        })
        .collect();
    let r = motion::Reference::from_poses(30.0, "walk", &poses, motion::ContactRule::default())
        .expect("reference");
    let csv = dir.join("walk.csv");
    motion::csv::write(&r, &csv).expect("csv");
    let log = dir.join("ref.log");
    let out = runtime(&[
        "--task".as_ref(),
        "box-jump".as_ref(),
        "--policy".as_ref(),
        policy.as_os_str(),
        "--reference".as_ref(),
        csv.as_os_str(),
        "--tau".as_ref(),
        "1.0".as_ref(),
        "--duration".as_ref(),
        "1".as_ref(),
        "--log".as_ref(),
        log.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ok = replay(&log, &policy, Some(&csv));
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let missing = replay(&log, &policy, None);
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(
        !missing.status.success() && err.contains("was recorded with reference"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
