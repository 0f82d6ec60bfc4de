//! The method end to end through the binary at the tiny preset: `trainer pipeline` on the
//! synthetic box-jump attempt (reference → track → finetune-start → select-reward → unified →
//! sweep → export → task-only), a re-run that skips every finished stage, `trainer chain` at a
//! release the tiny tracker reaches, and `--dry-run` at the paper preset.

mod common;
use common::{json, ok, png_size, s, tiny_pipeline, trainer};

#[test]
fn the_pipeline_runs_every_stage_resumes_as_a_no_op_and_exports_tau_star() {
    let d = common::tmp("pipeline-cli", "box-jump");
    let out_dir = d.join("p");
    let args = tiny_pipeline(&out_dir, &["--video-width", "160", "--video-height", "120"]);
    let out = ok(&trainer(&args));
    assert!(
        out.contains("synthetic"),
        "the reference is labelled: {out}"
    );
    for f in [
        "reference.ref",
        "track/metrics.csv",
        "track-start/metrics.csv",
        "select-reward/selection.json",
        "select-reward/selection.png",
        "unified/metrics.csv",
        "unified/curves.png",
        "sweep/sweep.json",
        "sweep/sweep.csv",
        "sweep/sweep.png",
        "unified.onnx",
        "task-only/metrics.csv",
        "summary.md",
        "summary.json",
    ] {
        assert!(out_dir.join(f).is_file(), "{f} missing");
    }
    let player = std::fs::read_to_string(out_dir.join("player.html")).expect("player");
    assert!(
        player.contains("unified policy"),
        "the player's takes are named"
    );
    drawn_clip(&out_dir, &out);
    fn drawn_clip(out_dir: &std::path::Path, out: &str) {
        if cfg!(not(tracc_headless_gl)) {
            // Without a headless OpenGL (the render tests count as skipped) the pipeline
            // says what it did not draw and why, and goes on.
            assert!(out.contains("not drawn"), "{out}");
            return;
        }
        // The clip of the unified policy released at τ*, drawn offscreen: MP4 where ffmpeg is
        // installed, else an animated PNG; the still at τ* is of the size asked for.
        let video = ["video.mp4", "video.png"]
            .iter()
            .map(|f| out_dir.join(f))
            .find(|p| p.is_file())
            .expect("video.mp4 or video.png");
        let frames = render::video::count_frames(&video).expect("count the video's frames");
        assert!(frames > 0, "{frames} frames");
        assert!(
            out.contains(&format!("drew {frames} frames at τ*")),
            "{out}"
        );
        assert_eq!(png_size(&out_dir.join("frame.png")), (160, 120));
    }
    // Every candidate of the spec had a run folder with the same budget.
    let sel = json(&out_dir.join("select-reward/selection.json"));
    let cands = sel["candidates"].as_array().expect("candidates");
    assert_eq!(cands.len(), 3);
    for c in cands {
        let run = std::path::PathBuf::from(c["run"].as_str().expect("run"));
        let csv = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics");
        assert_eq!(csv.lines().count(), 4, "3 iterations each");
    }
    assert!(
        cands
            .iter()
            .any(|c| c["name"].as_str() == sel["best"].as_str())
    );
    // The unified metrics carry every task term of the kept candidate.
    let header = std::fs::read_to_string(out_dir.join("unified/metrics.csv")).expect("csv");
    let header = header.lines().next().expect("header");
    assert!(
        header.contains("task_reward,success_rate,task."),
        "{header}"
    );
    // τ* is in the sweep, the checkpoint and the exported file's metadata.
    let sweep = json(&out_dir.join("sweep/sweep.json"));
    let tau_star = sweep["tau_star_s"].as_f64().expect("tau_star_s");
    let points = sweep["points"].as_array().expect("points");
    assert_eq!(points.len(), 5, "3 grid points + the window's two ends");
    assert!(points.iter().any(|p| p["tau_s"].as_f64() == Some(tau_star)));
    let ck = out_dir.join("unified/checkpoints/iter_000003.safetensors");
    let c = policy_export::checkpoint::Checkpoint::load(&ck).expect("checkpoint");
    assert_eq!(c.tau_star_s, Some(tau_star));
    let check = ok(&std::process::Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["eval", s(&ck), "--episodes", "1"])
        .output()
        .expect("eval"));
    assert!(check.contains("success"), "{check}");
    let onnx = policy_export::OnnxPolicy::load(
        &out_dir.join("unified.onnx"),
        policy_export::SessionOptions::default(),
    )
    .expect("onnx");
    assert_eq!(onnx.metadata().tau_star_s, Some(tau_star));
    let summary = json(&out_dir.join("summary.json"));
    assert!(summary["ablation"].as_array().map_or(0, Vec::len) >= 2);

    // Re-run: every stage is found finished; nothing retrains, the parameters stay.
    let before = std::fs::read(&ck).expect("read");
    let again = ok(&trainer(&args));
    assert!(again.contains("reward selection done"), "{again}");
    assert_eq!(std::fs::read(&ck).expect("read"), before);

    // `sweep --html`: the player with the window's ends and τ* as takes (measure only).
    let html = d.join("sweep.html");
    let out = ok(&trainer(&[
        "sweep",
        s(&ck),
        "--out",
        s(&d.join("sweep-again")),
        "--points",
        "1",
        "--episodes",
        "1",
        "--no-write",
        "--html",
        s(&html),
    ]));
    assert!(out.contains("wrote the player"), "{out}");
    let page = std::fs::read_to_string(&html).expect("sweep player");
    assert!(page.contains("τ*"), "the sweep's player names τ*");
    assert_eq!(
        std::fs::read(&ck).expect("read"),
        before,
        "--no-write kept the checkpoint"
    );

    // Chaining at a release the tiny tracker reaches: start states, a completion policy, the
    // jerk comparison.
    let chain_dir = d.join("chain");
    let out = ok(&trainer(&[
        "chain",
        "--from",
        s(&out_dir.join("track-start")),
        "--out",
        s(&chain_dir),
        "--unified",
        s(&ck),
        "--tau-star",
        "0.3",
        "--iterations",
        "2",
        "--episodes",
        "2",
        "--pool",
        "4",
    ]));
    assert!(out.contains("chaining / unified"), "{out}");
    let r = json(&chain_dir.join("chain.json"));
    assert!(r["pool"].as_u64().unwrap_or(0) > 0);
    assert!(chain_dir.join("jerk.png").is_file());
    assert!(chain_dir.join("completion/metrics.csv").is_file());
    let ratio = r["jerk"]["ratio_after"].as_f64().expect("ratio");
    assert!(ratio.is_finite() && ratio > 0.0, "{ratio}");

    // The paper preset: the same command checked and priced, nothing trained.
    let dry = ok(&trainer(&[
        "pipeline",
        "synthetic",
        "--spec",
        "box-jump",
        "--preset",
        "paper",
        "--envs",
        "64",
        "--out",
        s(&d.join("paper")),
        "--dry-run",
    ]));
    assert!(
        dry.contains("select-reward") && dry.contains("900 iterations"),
        "{dry}"
    );
    assert!(!d.join("paper/track").exists());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn every_task_runs_the_pipeline_end_to_end_on_its_synthetic_attempt() {
    // The other five tasks (box jump runs the whole pipeline above): one iteration per stage,
    // one episode per evaluation point, no ablations — each task's attempt, spec, scene, task
    // layer, reward candidates, sweep and export work together.
    let d = common::tmp("pipeline-cli", "all-tasks");
    for task in [
        "kick-target",
        "football",
        "backflip",
        "handstand",
        "log-walk",
    ] {
        let out_dir = d.join(task);
        let out = ok(&trainer(&common::quickest_pipeline(
            "synthetic",
            task,
            &out_dir,
        )));
        assert!(
            out.contains(&format!("synthetic {task} attempt")),
            "{task}: {out}"
        );
        let summary = json(&out_dir.join("summary.json"));
        assert_eq!(summary["task"].as_str(), Some(task));
        assert!(
            summary["reference_source"]
                .as_str()
                .is_some_and(|r| r.starts_with("synthetic")),
            "{task}: the reference is labelled synthetic"
        );
        let sweep = json(&out_dir.join("sweep/sweep.json"));
        assert!(
            sweep["tau_star_s"].as_f64().is_some_and(f64::is_finite),
            "{task}"
        );
        assert!(out_dir.join("unified.onnx").is_file(), "{task}");
    }
    let _ = std::fs::remove_dir_all(&d);
}
