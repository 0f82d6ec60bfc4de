//! `trainer`: tracc's pipeline binary.
//!
//! - `trainer demo`: the main job on its embedded default: retarget the bundled sample motion
//!   into a task scene, hold the G1 standing there under PD for 10 s and report, then run the
//!   whole pipeline on the reference at a fraction of the `small` budget.
//! - `trainer scene --task T -o scene.xml`: write a task scene's MJCF.
//! - `trainer bench-sim`: the simulation benchmark (raw `mj_step`, batched worlds, Python peer).
//! - `trainer retarget INPUT --task T -o REF --report report.json`: human motion → G1 reference
//!   placed in the task scene, with a quality report and pictures.
//! - `trainer bench-retarget`: retargeting speed on one core, beside `mink` (Python).
//! - `trainer track`, `trainer finetune-start`, `trainer eval`: the tracker's training stages
//!   and its evaluation; `trainer bench-train`: training throughput.
//! - `trainer render SOURCE --out DIR`: a video, a still and frames of a checkpoint's
//!   evaluation or a reference, drawn by MuJoCo's renderer offscreen (headless EGL/OSMesa).
//! - `trainer select-reward`, `unified`, `sweep`, `task-only`, `chain`: reward selection, the
//!   unified τ-conditioned policy, the release-time sweep (τ*), and the two ablations;
//!   `trainer pipeline INPUT --spec SPEC --preset P --out DIR` runs the whole method.
//! - `trainer propose-task INPUT --task-hint TEXT -o SPEC.toml`: a vision-language model looks
//!   at frames of the failed attempt and proposes the task spec, validated by tracc's loader.

mod bench;
mod bench_physics;
mod bench_render;
mod bench_retarget;
mod bench_update;
mod compare;
mod complete;
mod dry_run;
mod pipeline;
mod propose;
mod report;
mod retarget;
mod show;
mod stages;

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use g1_model::mjcf::{RobotOptions, Scene, Task};
use g1_sim::{G1Sim, RobotState};

#[derive(Parser)]
#[command(
    name = "trainer",
    about = "tracc: learn a G1 skill from one failed human video"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The main job on the embedded default: retarget the sample motion into a task scene and
    /// hold the G1 standing there.
    Demo {
        /// Task scene to load.
        #[arg(long, default_value = "box-jump")]
        task: Task,
        /// Simulated seconds to stand.
        #[arg(long, default_value_t = 10.0, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
        seconds: f64,
        /// Output folder (scene MJCF and a per-control-step CSV trace).
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Fraction of the `small` preset's iterations the demo's pipeline trains (0.05: about 6
        /// minutes of training; with the excerpt's 150-iteration tracker 15–20 minutes in all on 2 cores).
        #[arg(long, default_value_t = 0.05, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
        budget: f64,
        /// Only the stand: skip the pipeline.
        #[arg(long)]
        no_pipeline: bool,
    },
    /// Write the MJCF of a task scene.
    Scene {
        /// Task: flat, kick-target, football, backflip, box-jump, handstand or log-walk.
        #[arg(long)]
        task: Task,
        /// Output file.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Benchmark raw and batched stepping, with the Python `mujoco` package as the peer.
    BenchSim(bench::Args),
    /// Retarget a human motion (.pt, .npz, .bvh; or read a G1 .csv) to a G1 reference placed in
    /// a task scene, with a quality report and pictures.
    Retarget(retarget::Args),
    /// Benchmark retargeting speed on one core, with `mink` (GMR's IK) as the Python peer.
    BenchRetarget(bench_retarget::Args),
    /// Benchmark offscreen drawing (frames/s per size and quality) and the video encoders,
    /// with Python's `mujoco.Renderer` as the peer.
    BenchRender(bench_render::Args),
    /// Train the prefix tracker (PPO, reference-state init) on a reference motion.
    Track(stages::TrackArgs),
    /// Continue a tracker with resets at the first reference frame only.
    FinetuneStart(stages::FinetuneArgs),
    /// Roll a checkpoint out deterministically from the first frame and report tracking.
    Eval(stages::EvalArgs),
    /// Draw a checkpoint's evaluation (episode 0) or a reference played back with MuJoCo's
    /// renderer offscreen: a video (MP4, or an animated PNG without ffmpeg), a still, frames.
    Render(show::RenderArgs),
    /// Benchmark training throughput (1 and 2 threads) and where an iteration's time goes.
    BenchTrain(stages::BenchArgs),
    /// Train each of the spec's reward candidates from the fine-tuned tracker with the same
    /// budget; keep the one with the highest terminal success.
    SelectReward(complete::SelectArgs),
    /// Train the unified τ-conditioned policy from the fine-tuned tracker.
    Unified(complete::UnifiedArgs),
    /// Ablation: the task reward only, the reference masked throughout, unified's budget.
    TaskOnly(complete::UnifiedArgs),
    /// Sweep fixed release times over the clip; measure τ* and write it into the checkpoint.
    Sweep(complete::SweepArgs),
    /// Ablation: two-policy chaining (the tracker until τ*, then a completion policy trained
    /// from the states it reaches), compared with the unified policy by jerk and success.
    Chain(complete::ChainArgs),
    /// The whole method: reference → track → finetune-start → select-reward → unified →
    /// sweep → export (→ ablations), resumable stage by stage, with a summary.
    Pipeline(pipeline::PipelineArgs),
    /// Ask a vision-language model (OpenAI-compatible chat completions) for the task spec of a
    /// failed attempt: outcome, 3 reward candidates, the PoNR window; validated, then written.
    ProposeTask(propose::Args),
    /// Write `DIR/report.html`: one self-contained page with everything about a pipeline
    /// folder (or a single run folder): reference, retarget quality, training curves, reward
    /// candidates, the release-time sweep and τ*, the ablations, the rendered clip.
    Report(report::Args),
    /// The in-run evaluations of several runs side by side: one figure (survival, tracking-lost
    /// time, curriculum horizon against training wall time) and a table at a common wall time.
    Compare(compare::CompareArgs),
    /// Write a freshly initialised policy checkpoint (the method's network) for a task.
    Init {
        /// Task: flat, kick-target, football, backflip, box-jump, handstand or log-walk.
        #[arg(long)]
        task: Task,
        /// Output checkpoint (safetensors).
        #[arg(short, long)]
        output: PathBuf,
        /// Seed of the initial weights.
        #[arg(long, default_value_t = 0)]
        seed: i64,
        /// Point-of-no-return window `MIN,MAX` in seconds, if the task spec gives one.
        #[arg(long, value_name = "MIN,MAX", allow_negative_numbers = true, value_parser = g1_model::flags::window_s)]
        ponr_window: Option<(f64, f64)>,
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Cmd::Demo {
            task,
            seconds,
            out,
            budget,
            no_pipeline,
        } => {
            let clip = demo(task, seconds, &out)?;
            if no_pipeline {
                return Ok(());
            }
            demo_excerpt(&out, clip.as_deref())?;
            demo_pipeline(task, budget, &out)
        }
        Cmd::Scene { task, output } => {
            let xml = Scene::default_for(task).to_mjcf(&RobotOptions::default());
            // Check it compiles before writing it out.
            G1Sim::from_model(mujoco::Model::from_xml_str(&xml)?)?;
            std::fs::write(&output, xml).with_context(|| format!("write {}", output.display()))?;
            println!("wrote the {task} scene to {}", output.display());
            Ok(())
        }
        Cmd::BenchSim(args) => bench::run(&args),
        Cmd::Retarget(args) => retarget::run(&args).map(|_| ()),
        Cmd::BenchRetarget(args) => bench_retarget::run(&args),
        Cmd::BenchRender(args) => bench_render::run(&args),
        Cmd::Track(args) => stages::track(&args),
        Cmd::FinetuneStart(args) => stages::finetune(&args),
        Cmd::Eval(args) => stages::eval(&args),
        Cmd::Render(args) => show::run(&args),
        Cmd::BenchTrain(args) => stages::bench(&args),
        Cmd::SelectReward(args) => complete::select_reward(&args).map(|_| ()),
        Cmd::Unified(args) => complete::unified(&args, trainer::train::Stage::Unified),
        Cmd::TaskOnly(args) => complete::unified(&args, trainer::train::Stage::TaskOnly),
        Cmd::Sweep(args) => complete::sweep(&args).map(|_| ()),
        Cmd::Chain(args) => complete::chain(&args).map(|_| ()),
        Cmd::Pipeline(args) => pipeline::run(&args).map(|_| ()),
        Cmd::ProposeTask(args) => propose::run(&args).map(|_| ()),
        Cmd::Report(args) => report::run(&args).map(|_| ()),
        Cmd::Compare(args) => compare::run(&args),
        Cmd::Init {
            task,
            output,
            seed,
            ponr_window,
        } => {
            let mut policy =
                trainer::policy::Policy::new(policy_export::PolicyConfig::paper(task), seed)?;
            if let Some(w) = ponr_window {
                policy.ponr_window_s = Some(w);
            }
            policy.save(&output)?;
            println!(
                "wrote a freshly initialised {task} policy (seed {seed}) to {}",
                output.display()
            );
            Ok(())
        }
    }
}

/// The excerpt of the retargeted clip the demo's tracker holds, s: the part of the real clip a
/// tracker learns to hold from the first frame in a few minutes on 2 cores (measured: 100 % of
/// 32 episodes after 4.4 min, README "Learning that works on two cores").
const DEMO_EXCERPT_S: f64 = 1.0;

/// Iterations of training the demo gives its tracker of the excerpt (0.61 M env steps; every
/// 20 an in-run evaluation, the best one's policy kept). An iteration budget, not a wall-time
/// one: the same seed and iterations give the same policy on any machine, and so the same
/// verdict — 5 minutes of training bought 147 iterations and 91 % on one 2-core VM and 76
/// iterations and 3 % on a slower one. About 5 minutes on the first, 10 on the second.
const DEMO_EXCERPT_ITERATIONS: usize = 150;

/// The demo's tracker: the `small` recipe on the first [`DEMO_EXCERPT_S`] of the retargeted
/// clip (flat ground), for [`DEMO_EXCERPT_ITERATIONS`] iterations, then judged from the first
/// frame and drawn: `out/excerpt/` with its curves, `eval.json`, `video.mp4`, `frame.png` and
/// `player.html`, and a verdict line (`verdict.txt`) that says whether the excerpt is held.
fn demo_excerpt(out: &std::path::Path, clip: Option<&std::path::Path>) -> Result<()> {
    let reference = out.join("reference.ref");
    let Some(clip) = clip.filter(|_| reference.is_file()) else {
        println!("tracc demo: no retargeted clip; the excerpt's tracker is skipped");
        return Ok(());
    };
    let clip = clip.file_name().map_or_else(
        || clip.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let run = out.join("excerpt");
    println!(
        "\ntracc demo: a tracker for the first {DEMO_EXCERPT_S} s of the retargeted clip (the small recipe, {DEMO_EXCERPT_ITERATIONS} iterations)"
    );
    stages::track(&stages::TrackArgs {
        task: Some(Task::Flat),
        spec: None,
        release: None,
        reference: reference.display().to_string(),
        preset: trainer::train::Preset::Small,
        out: run.clone(),
        iterations: Some(DEMO_EXCERPT_ITERATIONS),
        envs: None,
        threads: None,
        seed: None,
        config: None,
        clip: Some(DEMO_EXCERPT_S),
        reset: None,
        physics: None,
        device: None,
        init_from: None,
        dry_run: false,
        domain_randomization: None,
        recipe: None,
        minutes: None,
        eval_every: Some(20),
        eval_episodes: None,
    })?;
    let run_dir = trainer::train::RunDir { path: run.clone() };
    let checkpoint = run_dir
        .policy_checkpoint()
        .context("the excerpt's tracker wrote no checkpoint")?;
    let eval = stages::EvalArgs {
        checkpoint: checkpoint.display().to_string(),
        episodes: 32,
        reference: None,
        run: Some(run.clone()),
        spec: None,
        candidate: None,
        tau: None,
        task: None,
        preset: trainer::train::Preset::Small,
        json: Some(run.join("eval.json")),
        physics: None,
        device: None,
        html: Some(run.join("player.html")),
    };
    stages::eval(&eval)?;
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval.json"))?)?;
    let survival = report["survival_rate"].as_f64().unwrap_or(0.0);
    let held = (survival * 32.0).round() as usize;
    let verdict = if survival >= 0.9 {
        "held"
    } else if survival > 0.0 {
        "held in part"
    } else {
        "not held"
    };
    let which = if checkpoint == run_dir.best() {
        "the best in-run evaluation's policy, best.safetensors"
    } else {
        "the last checkpoint"
    };
    let line = format!(
        "the first {DEMO_EXCERPT_S} s of the retargeted clip ({clip}) {verdict} from the first frame: {held} of 32 episodes ({:.0} % survival; {which})",
        100.0 * survival
    );
    std::fs::write(run.join("verdict.txt"), format!("{line}\n"))?;
    println!("tracc demo: {line}");
    let drawn = show::run(&show::RenderArgs {
        eval: stages::EvalArgs {
            episodes: 1,
            json: None,
            html: None,
            ..eval
        },
        out: run.clone(),
        width: 640,
        height: 480,
        frames: false,
        every: 1,
        no_ghost: false,
        format: show::FormatArg::Auto,
        gl: mujoco::render::GlBackend::Any,
    });
    if let Err(e) = drawn {
        println!("tracc demo: the excerpt's clip was not drawn: {e:#}");
    }
    Ok(())
}

/// The demo's last step: the whole method on the task's synthetic attempt at a fraction of the
/// `small` budget (`out/pipeline`), ending in the exported `unified.onnx` with τ* in it, which
/// `cargo xtask demo` then drives in the runtime's simulated loop and replays.
fn demo_pipeline(task: Task, budget: f64, out: &std::path::Path) -> Result<()> {
    if task::TaskSpec::bundled(task).is_none() {
        println!("tracc demo: the {task} scene has no task spec; the pipeline is skipped");
        return Ok(());
    }
    // The task's keyframed attempt: the one clip that suits the task (the bundled real clip is
    // a tennis player stepping and turning, not a failed box jump; its excerpt is the tracker's
    // demonstration above).
    let input = "synthetic".to_string();
    println!("\ntracc demo: the pipeline on {input} ({budget} of the small budget)");
    pipeline::run(&pipeline::PipelineArgs {
        budget,
        episodes: 8,
        no_ablations: true,
        ..pipeline::PipelineArgs::new(input, task.name().into(), out.join("pipeline"))
    })
    .map(|_| ())
}

/// The demo's first step: retarget the bundled sample motion (the real GVHMR clip when
/// `../shared/motion` is present, else the BVH clip that ships with `bvh_anim`) into the scene
/// as `out/reference.ref`; which clip it was (`None`: neither is here).
fn demo_retarget(task: Task, out: &std::path::Path) -> Result<Option<std::path::PathBuf>> {
    let pt = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/motion/tennis_hmr4d_results.pt");
    let input = if pt.is_file() {
        pt
    } else if let Some(bvh) = motion::bvh::fixture_path() {
        bvh
    } else {
        println!(
            "tracc demo: no sample motion found (no ../shared/motion, no bvh_anim clip); retargeting skipped"
        );
        return Ok(None);
    };
    println!("tracc demo: retargeting {} to the G1", input.display());
    retarget::run(&retarget::Args::new(
        input.clone(),
        task,
        out.join("reference.ref"),
        Some(out.join("reference.json")),
    ))?;
    println!();
    Ok(Some(input))
}

/// The stand in the task's scene, after retargeting the demo's clip; which clip it was.
fn demo(task: Task, seconds: f64, out: &std::path::Path) -> Result<Option<std::path::PathBuf>> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    let clip = demo_retarget(task, out)?;
    let scene = Scene::default_for(task);
    let robot = RobotOptions::default();
    let xml = scene.to_mjcf(&robot);
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    let scene_path = out.join("scene.xml");
    std::fs::write(&scene_path, &xml).with_context(|| format!("write {}", scene_path.display()))?;
    let sim = G1Sim::from_model(mujoco::Model::from_xml_str(&xml)?)?;
    let model = sim.model();
    let pose = g1_model::pose::DEFAULT_STANDING;
    let state = RobotState::at_rest(&pose);
    let cmd = g1_model::motor::stand_hold(&pose.q_rad);
    let mut world = sim.world(&state)?;
    // The task layer over the stand: the bundled spec of the scene's task, checked against the
    // retargeted reference, its Table III reward and Table IV criterion at physics rate.
    let spec = task::TaskSpec::bundled(task);
    if let Some(spec) = &spec {
        let reference = out.join("reference.ref");
        let fits = if reference.is_file() {
            let r = motion::Reference::load(&reference)?;
            spec.validate_for_clip(r.duration_s())?;
            format!("fits the {:.1} s reference", r.duration_s())
        } else {
            "(no reference to check it against)".into()
        };
        println!(
            "tracc demo: task spec {} — \"{}\"\n  window  [{:?}, {:?}] s {fits}; candidates {}",
            spec.source_name,
            spec.outcome,
            spec.ponr_window_s[0],
            spec.ponr_window_s[1],
            spec.candidates
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let candidate = spec.as_ref().and_then(|s| s.candidates.first().cloned());
    let mut tracker = task::TaskTracker::new(&scene, model, candidate)?;

    println!("tracc demo: the G1 standing under PD in the `{task}` scene");
    println!(
        "  model   nq {} nv {} nu {} bodies {} geoms {}, mass {:.3} kg, physics {} Hz, control {} Hz",
        model.nq(),
        model.nv(),
        model.nu(),
        model.nbody(),
        model.ngeom(),
        g1_model::total_mass_kg(),
        (1.0 / model.timestep_s()).round(),
        (1.0 / g1_model::CONTROL_DT_S).round()
    );
    let objects: Vec<&str> = task.objects().iter().map(|(_, n)| *n).collect();
    println!(
        "  objects {}",
        if objects.is_empty() {
            "(none)".into()
        } else {
            objects.join(", ")
        }
    );
    println!(
        "  pose    `{}` (pelvis at {:.4} m); motor PD with the support chain at {}× the armature-convention stiffness",
        pose.name,
        pose.pelvis_in_world_m[2],
        g1_model::motor::STAND_HOLD_STIFFNESS_SCALE
    );

    let steps = (seconds / g1_model::CONTROL_DT_S).round() as u64;
    let bar = indicatif::ProgressBar::new(steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template("  {bar:40} {pos}/{len} control steps {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut trace = String::from("t_s,pelvis_z_m,uprightness,pelvis_x_m,pelvis_y_m\n");
    let wall = std::time::Instant::now();
    let report =
        g1_sim::stand_trial_observed(&mut world, &state, &cmd, seconds, &mut tracker, |k, s| {
            let _ = writeln!(
                trace,
                "{},{},{},{},{}",
                (k + 1) as f64 * g1_model::CONTROL_DT_S,
                s.pelvis_in_world_m[2],
                s.uprightness(),
                s.pelvis_in_world_m[0],
                s.pelvis_in_world_m[1]
            );
            bar.inc(1);
        })?;
    let wall_s = wall.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let trace_path = out.join("trace.csv");
    std::fs::write(&trace_path, trace)
        .with_context(|| format!("write {}", trace_path.display()))?;

    println!(
        "  result  over {:.2} s simulated in {:.3} s wall ({:.0}× real time):",
        report.duration_s,
        wall_s,
        report.duration_s / wall_s
    );
    println!(
        "          pelvis height {:.4} → {:.4} m, max deviation {:.1} mm",
        report.start_height_m,
        report.end_height_m,
        report.max_height_deviation_m * 1e3
    );
    println!(
        "          min uprightness {:.5}, horizontal drift {:.1} mm, peak torque {:.0}% of limit",
        report.min_uprightness,
        report.horizontal_drift_m * 1e3,
        report.max_torque_fraction * 100.0
    );
    println!(
        "          sole contacts at the end: {}",
        report.sole_contacts_at_end
    );
    if let Some(c) = tracker.reward().cloned() {
        let mut means = vec![0.0; c.terms.len()];
        let period = tracker.take_period(&mut means);
        let st = tracker.state();
        println!(
            "  task    {task} by Table IV: success {} (hold {:.2} s of {} s), fallen {}; {} reward {:.3} per step over {} physics steps",
            if st.succeeded() { "yes" } else { "no" },
            st.hold_s,
            task::success::hold_s(task),
            if st.fallen { "yes" } else { "no" },
            c.name,
            period.reward,
            period.substeps
        );
        let terms: Vec<String> = c
            .terms
            .iter()
            .zip(&means)
            .map(|(t, m)| format!("{} {m:.2}", t.name))
            .collect();
        println!("          terms: {}", terms.join(", "));
    }
    let standing = report.max_height_deviation_m < 0.02 && report.min_uprightness > 0.95;
    println!(
        "  verdict {}",
        if standing {
            "stood for the whole run"
        } else {
            "FELL or sagged"
        }
    );
    println!(
        "  wrote   {} and {}",
        scene_path.display(),
        trace_path.display()
    );
    if !standing {
        anyhow::bail!("the robot did not hold its stand");
    }
    Ok(clip)
}
