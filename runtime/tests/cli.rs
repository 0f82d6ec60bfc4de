//! The `runtime` binary on the sim backend with policies exported from seeded random weights
//! (no trained policy exists yet): identical runs give byte-identical logs, replay verifies
//! them, and a swapped policy or a truncated log is refused with a clear message.

mod common;
use common::{random_policy, runtime, sim_run};

use std::path::Path;
use std::process::Output;

use g1_model::task::Task;
use policy_export::{Checkpoint, PolicyConfig, onnx};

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
    random_policy(1, &policy);
    random_policy(2, &other);
    let logs = [dir.join("a.log"), dir.join("b.log")];
    for log in &logs {
        let out = sim_run(&policy, None, "2", log);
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
    random_policy(3, &policy);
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

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn tau_comes_from_the_policy_file_a_spec_sets_the_run_and_eval_agrees_with_it_random_weights() {
    let dir = std::env::temp_dir().join(format!("tracc-runtime-spec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let config = PolicyConfig {
        layers: 1,
        head_hidden: vec![128],
        ..PolicyConfig::paper(Task::BoxJump)
    };
    let (with_tau, without) = (dir.join("tau.onnx"), dir.join("none.onnx"));
    let mut ckpt = Checkpoint::random(config, 5, 0.05);
    ckpt.tau_star_s = Some(0.5);
    ckpt.ponr_window_s = Some((2.0, 2.6));
    onnx::export_to_file(&ckpt, &with_tau).expect("export");
    ckpt.tau_star_s = None;
    ckpt.ponr_window_s = None;
    onnx::export_to_file(&ckpt, &without).expect("export");
    let reference = dir.join("crouch.ref");
    motion::synthetic::crouch(2.0, 0.1, 30.0)
        .expect("crouch")
        .save(&reference)
        .expect("save");
    let log = dir.join("run.log");
    let run = |policy: &Path, extra: &[&str]| {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "--spec".as_ref(),
            "box-jump".as_ref(),
            "--policy".as_ref(),
            policy.as_os_str(),
            "--reference".as_ref(),
            reference.as_os_str(),
            "--log".as_ref(),
            log.as_os_str(),
        ];
        args.extend(extra.iter().map(std::ffi::OsStr::new));
        runtime(&args)
    };
    // τ = the file's τ*; the spec's episode: τ + completion 2.5 s + the 2 s hold = 5 s.
    let out = run(&with_tau, &[]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout
            .contains("τ = 0.5 s (the policy's measured point of no return τ* (tracc.tau_star_s))"),
        "{stdout}"
    );
    assert!(stdout.contains("150 records"), "{stdout}");
    assert!(
        stdout.contains(
            "start: at the reference's first frame with the joint noise of evaluation episode 0"
        ),
        "{stdout}"
    );
    let task_line = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("task: box-jump ("))
        .expect("the task layer's verdict")
        .trim()
        .to_string();
    // `runtime eval` on the log says the same, from the log alone.
    let json = dir.join("verdict.json");
    let out = runtime(&[
        "eval".as_ref(),
        log.as_os_str(),
        "--spec".as_ref(),
        "box-jump".as_ref(),
        "--json".as_ref(),
        json.as_os_str(),
    ]);
    let (eval_out, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(
        eval_out.contains(&task_line),
        "{eval_out}\nvs the run's {task_line}"
    );
    assert!(
        eval_out.contains("judged from the task layer's reports"),
        "{eval_out}"
    );
    assert!(eval_out.contains("the log covers it"), "{eval_out}");
    let json = std::fs::read_to_string(&json).expect("json");
    assert!(
        json.contains("\"judged_from\": \"task-layer-report\"") && json.contains("\"success\": "),
        "{json}"
    );
    // `--tau` wins over the file; without either the run refuses to start.
    let out = run(&with_tau, &["--tau", "0.25", "--duration", "0.5"]);
    assert!(
        text(&out).0.contains("τ = 0.25 s (from --tau)"),
        "{}",
        text(&out).1
    );
    let out = run(&without, &["--duration", "0.5"]);
    let (_, stderr) = text(&out);
    assert!(
        !out.status.success() && stderr.contains("pass --tau") && stderr.contains("none.onnx"),
        "{stderr}"
    );
    // A task that is not the spec's.
    let out = run(&with_tau, &["--task", "football"]);
    let (_, stderr) = text(&out);
    assert!(
        !out.status.success() && stderr.contains("--task football conflicts with --spec"),
        "{stderr}"
    );
    let out = runtime(&[
        "eval".as_ref(),
        log.as_os_str(),
        "--task".as_ref(),
        "football".as_ref(),
    ]);
    let (_, stderr) = text(&out);
    assert!(
        !out.status.success() && stderr.contains("not `football`"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
