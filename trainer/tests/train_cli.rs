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
    // The rate is a share of the 3 episodes, and the same share as the per-episode outcomes.
    let rate = report["survival_rate"].as_f64().expect("survival_rate");
    assert!((0.0..=1.0).contains(&rate), "{rate}");
    assert!(
        [0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]
            .iter()
            .any(|r| (rate - r).abs() < 1e-9),
        "{rate} is not a share of 3 episodes"
    );
    // An episode lost ⇔ a termination time is reported.
    assert_eq!(
        rate < 1.0,
        report["first_time_lost_s"].is_number(),
        "survival {rate} against first loss {}",
        report["first_time_lost_s"]
    );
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
    // A configuration file with an unusable value is refused before anything runs, naming
    // the file and the field (0 epochs, a clip of 0, a learning rate of 0, no worlds).
    for (field, path, value) in [
        ("ppo.epochs", &["ppo", "epochs"][..], serde_json::json!(0)),
        ("ppo.clip", &["ppo", "clip"][..], serde_json::json!(0.0)),
        (
            "ppo.learning_rate",
            &["ppo", "learning_rate"][..],
            serde_json::json!(0.0),
        ),
        ("n_envs", &["n_envs"][..], serde_json::json!(0)),
    ] {
        let mut bad = cfg.clone();
        let mut slot = &mut bad;
        for key in path {
            slot = &mut slot[*key];
        }
        *slot = value;
        let file = d.join(format!("bad-{field}.json"));
        std::fs::write(&file, bad.to_string()).unwrap();
        let refused_run = d.join(format!("refused-{field}"));
        let o = trainer(&[
            "track",
            "--task",
            "flat",
            "--reference",
            "crouch",
            "--config",
            s(&file),
            "--out",
            s(&refused_run),
            "--iterations",
            "1",
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{field}: accepted");
        assert!(
            err.contains(&format!("bad-{field}.json")) && err.contains(field),
            "{field}: {err}"
        );
        assert!(
            !refused_run.join("checkpoints").exists(),
            "{field}: trained"
        );
    }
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
fn domain_randomization_is_turned_on_by_name_recorded_and_inherited() {
    let d = common::tmp("train-cli", "domain");
    let run = d.join("run");
    let mut args = TINY_TRACK.to_vec();
    args.extend([
        "--out",
        s(&run),
        "--iterations",
        "1",
        "--domain-randomization",
        "robot",
    ]);
    ok(&trainer(&args));
    let cfg: serde_json::Value = json(&run.join("config.json"));
    let dr = &cfg["tracking"]["domain_randomization"];
    assert_eq!(dr["friction_scale"]["min"], 0.5, "{dr}");
    assert_eq!(dr["link_mass_scale"]["max"], 1.1, "{dr}");
    assert_eq!(dr["max_latency_physics_steps"], 2, "{dr}");
    assert_eq!(dr["gyro_noise_rad_s"], 0.05, "{dr}");
    // The next stage trains under the same randomisation.
    let start = d.join("start");
    ok(&trainer(&[
        "finetune-start",
        "--from",
        s(&run),
        "--out",
        s(&start),
        "--iterations",
        "1",
    ]));
    let next: serde_json::Value = json(&start.join("config.json"));
    assert_eq!(&next["tracking"]["domain_randomization"], dr);
    // Without the flag it is off; an unknown name is refused.
    let off = d.join("off");
    let mut args = TINY_TRACK.to_vec();
    args.extend(["--out", s(&off), "--iterations", "1"]);
    ok(&trainer(&args));
    let cfg: serde_json::Value = json(&off.join("config.json"));
    let dr = &cfg["tracking"]["domain_randomization"];
    assert_eq!(dr["max_latency_physics_steps"], 0, "{dr}");
    assert_eq!(dr["friction_scale"]["min"], 1.0, "{dr}");
    let mut args = TINY_TRACK.to_vec();
    args.extend(["--out", s(&off), "--domain-randomization", "lots"]);
    let bad = trainer(&args);
    assert!(!bad.status.success());
    let _ = std::fs::remove_dir_all(&d);
}

/// The release times of a run's saved episodes (from its resume file).
fn saved_release_times(run: &Path) -> Vec<Option<f64>> {
    let bytes = std::fs::read(run.join("resume.safetensors")).expect("resume file");
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).expect("safetensors");
    let meta = header.metadata().clone().expect("metadata");
    let progress: serde_json::Value =
        serde_json::from_str(&meta["progress"]).expect("progress JSON");
    progress["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| e["tau_s"].as_f64())
        .collect()
}

#[test]
fn a_killed_run_with_release_times_resumes_to_the_same_parameters() {
    let d = common::tmp("train-cli", "kill");
    // τ drawn per episode from [0.8, 1.6] s of the 2.5 s crouch, as the method's tracker.
    let args = |run: &Path| -> Vec<String> {
        TINY_TRACK
            .iter()
            .chain(&[
                "--release",
                "uniform:0.8,1.6",
                "--iterations",
                "24",
                "--out",
                s(run),
            ])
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
    // The kill must have interrupted the run: a checkpoint was written before it, the last one
    // was not (else this would compare two uninterrupted runs).
    assert!(
        first.is_file(),
        "no checkpoint within 120 s: nothing to resume from"
    );
    assert!(
        !killed.join("checkpoints/iter_000024.safetensors").is_file(),
        "the run finished before the kill: the resume path was not exercised"
    );
    let rows_at_kill = std::fs::read_to_string(killed.join("metrics.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0);
    assert!(
        rows_at_kill < 24,
        "{rows_at_kill} iterations were logged before the kill"
    );
    let out = ok(&trainer(
        &args(&killed).iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    assert!(out.contains("resuming"), "{out}");
    assert_eq!(
        params(&killed.join("checkpoints/iter_000024.safetensors")),
        params(&straight.join("checkpoints/iter_000024.safetensors")),
        "a killed and resumed run ended elsewhere than an uninterrupted one"
    );
    // τ is part of each episode's saved state, drawn per world within the window.
    let taus: Vec<f64> = saved_release_times(&killed).into_iter().flatten().collect();
    assert_eq!(taus.len(), 4, "every world has a release time");
    assert!(taus.iter().all(|t| (0.8..=1.6).contains(t)), "{taus:?}");
    assert!(
        taus.windows(2).any(|w| w[0] != w[1]),
        "drawn, not fixed: {taus:?}"
    );
    assert_eq!(saved_release_times(&killed), saved_release_times(&straight));
    let cfg: serde_json::Value = json(&killed.join("config.json"));
    assert_eq!(cfg["tracking"]["release"]["mode"], "uniform");
    let _ = std::fs::remove_dir_all(&d);
}

/// A bundled spec with its window moved into the 2.5 s crouch, written to `dir`.
fn spec_for_the_crouch(dir: &Path, task: &str) -> std::path::PathBuf {
    let text = task::spec::bundled_text(task.parse().expect("task name")).expect("bundled");
    let moved: String = text
        .lines()
        .map(|l| {
            if l.starts_with("ponr_window_s") {
                "ponr_window_s = [0.8, 1.2]".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let p = dir.join(format!("{task}.toml"));
    std::fs::write(&p, moved).expect("write the spec");
    p
}

#[test]
fn eval_reports_success_survival_and_every_term_for_each_task() {
    let d = common::tmp("train-cli", "eval-tasks");
    for task in [
        "kick-target",
        "football",
        "backflip",
        "box-jump",
        "handstand",
        "log-walk",
    ] {
        let spec_path = spec_for_the_crouch(&d, task);
        let spec = task::TaskSpec::load(&spec_path).unwrap();
        let j = d.join(format!("{task}.json"));
        let out = ok(&trainer(&[
            "eval",
            "scripted:zero",
            "--spec",
            s(&spec_path),
            "--reference",
            "crouch",
            "--episodes",
            "2",
            "--tau",
            "1.0",
            "--json",
            s(&j),
        ]));
        assert!(
            out.contains("survival") && out.contains("success"),
            "{task}: {out}"
        );
        let report: serde_json::Value = json(&j);
        assert_eq!(report["task"], task);
        assert_eq!(report["tau_s"], 1.0);
        let horizon = 1.0 + spec.after_release_s();
        assert!((report["horizon_s"].as_f64().unwrap() - horizon).abs() < 1e-9);
        for key in ["success_rate", "survival_rate", "task_reward"] {
            let v = report[key].as_f64().unwrap();
            assert!(v.is_finite(), "{task}: {key} {v}");
        }
        // The scripted zero action cannot hold the G1 (the convention gains): nothing succeeds.
        assert_eq!(report["success_rate"], 0.0, "{task}");
        assert_eq!(report["survival_rate"], 0.0, "{task}: it falls");
        let terms = report["task_terms"].as_array().unwrap();
        assert_eq!(terms.len(), spec.candidates[0].terms.len(), "{task}");
        for (t, want) in terms.iter().zip(&spec.candidates[0].terms) {
            assert_eq!(t["name"], want.name.as_str());
            let m = t["mean"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&m), "{task} {}: {m}", want.name);
            assert!(
                out.contains(&want.name),
                "{task}: {} not printed",
                want.name
            );
        }
    }
    // An untrained network through the same path, another candidate by name.
    let spec_path = spec_for_the_crouch(&d, "box-jump");
    let out = ok(&trainer(&[
        "eval",
        "untrained:0",
        "--spec",
        s(&spec_path),
        "--candidate",
        "soft-penalties",
        "--reference",
        "crouch",
        "--preset",
        "tiny",
        "--episodes",
        "2",
    ]));
    assert!(
        out.contains("soft-penalties") && out.contains("τ = 1.000 s"),
        "{out}"
    );
    // A window outside the clip is refused by file, line and field.
    let out = trainer(&[
        "track",
        "--spec",
        "kick-target",
        "--reference",
        "crouch",
        "--preset",
        "tiny",
        "--out",
        s(&d.join("refused")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("<bundled kick-target>:")
            && err.contains("ponr_window_s")
            && err.contains("outside the clip"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// `--device cuda` where libtorch sees no GPU stops before training with the reason and the
/// way to get one, and writes no checkpoint.
#[cfg(not(tracc_cuda))]
#[test]
fn cuda_device_without_a_gpu_is_refused_with_the_reason() {
    let d = common::tmp("train-cli", "no-cuda");
    let run = d.join("run");
    let mut args = TINY_TRACK.to_vec();
    args.extend(["--out", s(&run), "--device", "cuda"]);
    let out = trainer(&args);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("device cuda") && err.contains("cargo xtask setup --cuda"),
        "{err}"
    );
    assert!(!run.join("checkpoints").exists());
}

/// On a CUDA machine (CUDA libtorch installed, an NVIDIA device present): the same tiny run
/// with the network on the GPU trains, and its first iteration's statistics agree with the
/// CPU run's to 1 % (GPU kernels are not bit-identical to the CPU's, and the worlds follow
/// the slightly different actions).
#[cfg_attr(
    not(tracc_cuda),
    ignore = "needs the CUDA libtorch (`cargo xtask setup --cuda`) and an NVIDIA GPU; this machine has neither"
)]
#[test]
fn cuda_training_matches_cpu_training_to_tolerance() {
    let d = common::tmp("train-cli", "cuda");
    let metrics = |device: &str| {
        let run = d.join(device);
        let mut args = TINY_TRACK.to_vec();
        args.extend(["--out", s(&run), "--iterations", "1", "--device", device]);
        ok(&trainer(&args));
        let csv = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics");
        let head: Vec<String> = csv
            .lines()
            .next()
            .unwrap_or("")
            .split(',')
            .map(String::from)
            .collect();
        let row: Vec<f64> = csv
            .lines()
            .nth(1)
            .expect("one row")
            .split(',')
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        (head, row)
    };
    let (head, cpu) = metrics("cpu");
    let (_, gpu) = metrics("cuda");
    for name in [
        "mean_reward",
        "episode_length",
        "policy_loss",
        "value_loss",
        "entropy",
    ] {
        let k = head.iter().position(|h| h == name).expect(name);
        let tol = 1e-2 * cpu[k].abs().max(1.0);
        assert!(
            (cpu[k] - gpu[k]).abs() < tol,
            "{name}: cpu {} cuda {}",
            cpu[k],
            gpu[k]
        );
    }
}
