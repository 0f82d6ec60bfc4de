//! End-to-end tests of the training stages through the binary (tiny preset): a run folder with
//! config, metrics, curves and checkpoints; evaluation; fine-tuning from the first frame; and a
//! run killed mid-way that, re-run, ends at the same parameters as one never interrupted.

mod common;
use common::{json, ok, s, trainer};

use std::path::Path;
use std::process::{Command, Stdio};

fn params(checkpoint: &Path) -> Vec<u32> {
    let c = policy_export::checkpoint::Checkpoint::load(checkpoint).expect("checkpoint");
    c.params
        .values()
        .flat_map(|p| p.data.iter().map(|x| x.to_bits()))
        .collect()
}

/// `trainer track` on the synthetic crouch with the tiny preset.
const TINY_TRACK: [&str; 7] = [
    "track",
    "--task",
    "flat",
    "--reference",
    "crouch",
    "--preset",
    "tiny",
];

#[test]
fn track_eval_and_finetune_write_their_run_folders() {
    let d = common::tmp("train-cli", "stages");
    let run = d.join("run");
    let mut args = TINY_TRACK.to_vec();
    args.extend(["--out", s(&run)]);
    let out = ok(&trainer(&args));
    assert!(out.contains("done: iteration 3"), "{out}");
    for f in [
        "config.json",
        "metrics.csv",
        "curves.png",
        "resume.safetensors",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
    assert!(csv.starts_with("iteration,env_steps,mean_reward"));
    let ck = run.join("checkpoints/iter_000003.safetensors");
    let eval_json = d.join("eval.json");
    let out = ok(&trainer(&[
        "eval",
        s(&ck),
        "--episodes",
        "3",
        "--json",
        s(&eval_json),
    ]));
    assert!(
        out.contains("survival") && out.contains("end_effector"),
        "{out}"
    );
    let report: serde_json::Value = json(&eval_json);
    assert_eq!(report["episodes"], 3);
    assert!(report["survival_rate"].as_f64().unwrap() <= 1.0);
    // Deterministic: the same evaluation twice gives the same numbers.
    let again = d.join("again.json");
    ok(&trainer(&[
        "eval",
        s(&ck),
        "--episodes",
        "3",
        "--json",
        s(&again),
    ]));
    assert_eq!(
        std::fs::read_to_string(&eval_json).unwrap(),
        std::fs::read_to_string(&again).unwrap()
    );
    // A run from an edited configuration file.
    let mut cfg: serde_json::Value = json(&run.join("config.json"));
    cfg["n_envs"] = 2.into();
    cfg["ppo"]["schedule"] =
        serde_json::json!({"adaptive_kl": {"target_kl": 0.01, "min_lr": 1e-5, "max_lr": 1e-2}});
    let edited = d.join("edited.json");
    std::fs::write(&edited, cfg.to_string()).unwrap();
    let other = d.join("other");
    ok(&trainer(&[
        "track",
        "--task",
        "flat",
        "--reference",
        "crouch",
        "--config",
        s(&edited),
        "--out",
        s(&other),
        "--iterations",
        "1",
    ]));
    let saved: serde_json::Value = json(&other.join("config.json"));
    assert_eq!(saved["n_envs"], 2);
    assert!(
        saved["ppo"]["schedule"]["adaptive_kl"].is_object(),
        "{saved}"
    );
    let start = d.join("start");
    let out = ok(&trainer(&[
        "finetune-start",
        "--from",
        s(&run),
        "--out",
        s(&start),
        "--iterations",
        "2",
    ]));
    assert!(out.contains("continuing"), "{out}");
    let cfg: serde_json::Value = json(&start.join("config.json"));
    assert_eq!(cfg["stage"], "finetune-start");
    assert_eq!(cfg["tracking"]["reset"], "first-frame");
    assert!(start.join("checkpoints/iter_000002.safetensors").is_file());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_killed_run_resumes_to_the_same_parameters() {
    let d = common::tmp("train-cli", "kill");
    let args = |run: &Path| -> Vec<String> {
        TINY_TRACK
            .iter()
            .chain(&["--iterations", "24", "--out", s(run)])
            .map(|x| x.to_string())
            .collect()
    };
    let straight = d.join("straight");
    ok(&trainer(
        &args(&straight)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    ));
    let killed = d.join("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args(&killed))
        .env_remove("LD_LIBRARY_PATH")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill it once a few checkpoints exist but before it finishes.
    let first = killed.join("checkpoints/iter_000003.safetensors");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while !first.is_file() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    let _ = child.wait();
    let done_before_kill = killed.join("checkpoints/iter_000024.safetensors").is_file();
    let out = ok(&trainer(
        &args(&killed).iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    if !done_before_kill {
        assert!(out.contains("resuming"), "{out}");
    }
    assert_eq!(
        params(&killed.join("checkpoints/iter_000024.safetensors")),
        params(&straight.join("checkpoints/iter_000024.safetensors")),
        "a killed and resumed run ended elsewhere than an uninterrupted one"
    );
    let _ = std::fs::remove_dir_all(&d);
}
