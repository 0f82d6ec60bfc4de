//! `trainer pipeline INPUT --spec SPEC --preset P --out DIR`: the whole method in one command —
//! reference (retarget, or the task's synthetic attempt) → track → finetune-start →
//! select-reward → unified → sweep → export, then the ablations (task reward only, two-policy
//! chaining) — resumable stage by stage (a finished stage is skipped, a killed one resumes from
//! its last checkpoint), with one summary at the end (`summary.md`, `summary.json`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use trainer::policy::Policy;
use trainer::train::{self, Preset, RunDir, Stage, TrainConfig};

use crate::complete::{
    self, ChainArgs, ChainReport, FromArgs, SelectArgs, Selection, Sweep, SweepArgs, UnifiedArgs,
};
use crate::stages::{self, EvalPolicy};

/// Arguments of `trainer pipeline`.
#[derive(clap::Args, Debug, Clone)]
pub struct PipelineArgs {
    /// The failed attempt: a human motion (`.pt`, `.npz`, `.bvh`), a G1 reference (`.ref`,
    /// 36-column `.csv`), or `synthetic` (the spec's task's keyframed synthetic attempt,
    /// labelled synthetic in every report).
    pub input: String,
    /// Task spec: a bundled task name (`box-jump`) or a TOML file.
    #[arg(long)]
    pub spec: String,
    /// Budget preset of every training stage.
    #[arg(long, value_enum, default_value = "small")]
    pub preset: Preset,
    /// Output folder (one sub-folder per stage).
    #[arg(long)]
    pub out: PathBuf,
    /// Fraction of each stage's preset iterations to run (at least 1 each), e.g. 0.1 for a
    /// quick run; 1 is the preset's budget.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub budget: f64,
    /// Override the preset's number of worlds.
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub envs: Option<usize>,
    /// Physics threads (default: all cores).
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub threads: Option<usize>,
    /// Seeded evaluation episodes per release time (selection, sweep, ablations).
    #[arg(long, default_value_t = 16, value_parser = g1_model::flags::positive_usize)]
    pub episodes: usize,
    /// Sweep grid points over the clip.
    #[arg(long, default_value_t = 12, value_parser = g1_model::flags::positive_usize)]
    pub sweep_points: usize,
    /// Skip the ablations (task reward only, two-policy chaining).
    #[arg(long)]
    pub no_ablations: bool,
    /// Check every stage's configuration and project its cost on this machine; train nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Skip the rendered clip (`video.mp4` or `video.png`, `frame.png`) and the player
    /// (`player.html`) of the unified policy.
    #[arg(long)]
    pub no_render: bool,
    /// Width of the rendered clip, pixels (even).
    #[arg(long, default_value_t = 640, value_parser = g1_model::flags::even_pixels)]
    pub video_width: u32,
    /// Height of the rendered clip, pixels (even).
    #[arg(long, default_value_t = 480, value_parser = g1_model::flags::even_pixels)]
    pub video_height: u32,
    /// Domain randomisation of every training stage: `off` (the default, and the method's)
    /// or `robot` (see `trainer track --domain-randomization`).
    #[arg(long, value_enum)]
    pub domain_randomization: Option<trainer::domain::DomainPreset>,
    /// The trackers' recipe for the tracker (and so every later stage, which inherits its
    /// reward terms, terminations, network and PPO settings): as `trainer track --recipe`.
    #[arg(long)]
    pub recipe: Option<String>,
    /// How the completion stages' training episodes start (reward selection, unified,
    /// task-only; not chaining's completion policy, which starts where the tracker is at τ*):
    /// as `trainer unified --start`. Default: the preset's, the method's first frame.
    #[arg(long, value_enum)]
    pub completion_start: Option<trainer::env::ResetMode>,
    /// Bound on the action std of the completion stages: as `trainer unified
    /// --max-action-std`.
    #[arg(long, value_parser = g1_model::flags::positive_f64)]
    pub max_action_std: Option<f64>,
    /// The completion stages' starting learning rate: as `trainer unified --learning-rate`.
    #[arg(long, value_parser = g1_model::flags::positive_f64)]
    pub completion_learning_rate: Option<f64>,
    /// The completion stages' KL-adapted learning rate: as `trainer unified --target-kl`.
    #[arg(long, value_parser = g1_model::flags::positive_f64)]
    pub completion_target_kl: Option<f64>,
    /// The completion stages' critic warm-up, iterations (scaled by `--budget` like the
    /// stages): as `trainer unified --critic-warmup`; refused before anything trains when at
    /// this budget it would fill a whole stage (reward selection is the shortest).
    #[arg(long)]
    pub critic_warmup: Option<usize>,
}

impl PipelineArgs {
    /// The command line's defaults for this input, spec and output folder: what `trainer
    /// pipeline INPUT --spec SPEC --out OUT` parses to (a unit test holds the two equal).
    pub fn new(input: String, spec: String, out: PathBuf) -> Self {
        PipelineArgs {
            input,
            spec,
            preset: Preset::Small,
            out,
            budget: 1.0,
            envs: None,
            threads: None,
            episodes: 16,
            sweep_points: 12,
            no_ablations: false,
            dry_run: false,
            no_render: false,
            video_width: 640,
            video_height: 480,
            domain_randomization: None,
            recipe: None,
            completion_start: None,
            max_action_std: None,
            completion_learning_rate: None,
            completion_target_kl: None,
            critic_warmup: None,
        }
    }
}

/// One stage's line of the summary.
#[derive(Debug, Clone, Serialize)]
pub struct StageSummary {
    /// Stage name.
    pub stage: String,
    /// Its folder or file.
    pub path: PathBuf,
    /// Iterations trained (0 for evaluation-only stages).
    pub iterations: usize,
    /// Wall time of this invocation, s (small when the stage was already done).
    pub wall_s: f64,
    /// The last iteration's metrics: mean reward, success rate, fall rate.
    pub last: Option<[f64; 3]>,
    /// Whether it was already complete (skipped).
    pub skipped: bool,
}

/// An ablation row: a policy evaluated at τ*.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyRow {
    /// Which policy.
    pub policy: String,
    /// Survival at τ*.
    pub survival_rate: f64,
    /// Success at τ*.
    pub success_rate: f64,
}

/// The pipeline's summary (`summary.json`).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The task.
    pub task: String,
    /// The reference's source (says `synthetic` for a synthetic attempt).
    pub reference_source: String,
    /// Reference duration, s.
    pub reference_duration_s: f64,
    /// The preset and budget fraction.
    pub preset: String,
    /// Budget fraction.
    pub budget: f64,
    /// Every stage.
    pub stages: Vec<StageSummary>,
    /// Reward selection.
    pub selection: Option<Selection>,
    /// The sweep.
    pub sweep: Option<Sweep>,
    /// Unified vs task reward only vs chaining at τ*.
    pub ablation: Vec<PolicyRow>,
    /// The chaining comparison, or why it did not run.
    pub chain: Option<ChainReport>,
    /// Why the chaining ablation did not run, if it did not.
    pub chain_error: Option<String>,
    /// The exported policy.
    pub onnx: Option<PathBuf>,
    /// Total wall time of this invocation, s.
    pub wall_s: f64,
}

fn scaled(preset: Preset, stage: Stage, budget: f64) -> usize {
    ((stage.iterations(preset) as f64 * budget).round() as usize).max(1)
}

/// The completion stages' critic warm-up at this budget (`--critic-warmup` × `--budget`),
/// refused by name when it would fill a whole stage: the shortest completion stage
/// (reward selection) must still train its actor.
fn scaled_critic_warmup(a: &PipelineArgs) -> Result<Option<usize>> {
    let Some(n) = a.critic_warmup else {
        return Ok(None);
    };
    let warm = (n as f64 * a.budget).round() as usize;
    for stage in [
        Stage::SelectReward,
        Stage::Unified,
        Stage::TaskOnly,
        Stage::Completion,
    ] {
        let its = scaled(a.preset, stage, a.budget);
        if warm >= its {
            let stage = format!("{stage:?}");
            bail!(
                "--critic-warmup {n} (× --budget {} = {warm} iterations) fills the whole {} stage \
                 ({its} iterations at this budget): its actor would never train",
                a.budget,
                stage
            );
        }
    }
    Ok(Some(warm))
}

fn last_metrics(run: &Path) -> Option<[f64; 3]> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let last: Vec<&str> = lines.last()?.split(',').collect();
    let col = |name: &str| -> Option<f64> {
        let i = header.iter().position(|h| *h == name)?;
        last.get(i)?.parse().ok()
    };
    Some([col("mean_reward")?, col("success_rate")?, col("fall_rate")?])
}

fn iterations_done(run: &Path) -> usize {
    std::fs::read_to_string(run.join("metrics.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// Make the pipeline's reference `out/reference.ref` (kept if it exists).
fn make_reference(a: &PipelineArgs, spec: &task::TaskSpec, path: &Path) -> Result<()> {
    if path.is_file() {
        println!("tracc pipeline: reference {} exists, kept", path.display());
        return Ok(());
    }
    let task = spec.task();
    let input = Path::new(&a.input);
    let ext = input
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if a.input == "synthetic" {
        println!("tracc pipeline: the synthetic {task} attempt (keyframed through the G1 IK)");
        motion::synthetic::attempt(task, 30.0)?.save(path)?;
    } else if ext == "ref" {
        train::read_reference(input)?.save(path)?;
    } else {
        crate::retarget::run(&crate::retarget::Args::new(
            input.to_path_buf(),
            task,
            path.to_path_buf(),
            Some(path.with_extension("json")),
        ))?;
    }
    Ok(())
}

/// `trainer pipeline`.
pub fn run(a: &PipelineArgs) -> Result<Summary> {
    let wall = Instant::now();
    if !(a.budget.is_finite() && a.budget > 0.0) {
        bail!("--budget {}: must be a positive fraction", a.budget);
    }
    let critic_warmup = scaled_critic_warmup(a)?;
    let spec = task::TaskSpec::resolve(&a.spec)?;
    let task = spec.task();
    std::fs::create_dir_all(&a.out).with_context(|| format!("create {}", a.out.display()))?;
    let ref_path = a.out.join("reference.ref");
    make_reference(a, &spec, &ref_path)?;
    let reference = train::read_reference(&ref_path)?;
    spec.validate_for_clip(reference.duration_s())?;
    let ref_arg = std::fs::canonicalize(&ref_path).unwrap_or(ref_path.clone());
    if a.dry_run {
        return dry_run(a, &spec, &ref_arg, &reference).map(|_| Summary {
            task: task.name().into(),
            reference_source: reference.source.clone(),
            reference_duration_s: reference.duration_s(),
            preset: format!("{:?}", a.preset),
            budget: a.budget,
            stages: Vec::new(),
            selection: None,
            sweep: None,
            ablation: Vec::new(),
            chain: None,
            chain_error: None,
            onnx: None,
            wall_s: wall.elapsed().as_secs_f64(),
        });
    }
    let mut stages_done: Vec<StageSummary> = Vec::new();
    fn record(done: &mut Vec<StageSummary>, name: &str, path: &Path, t0: Instant, before: usize) {
        let n = iterations_done(path);
        done.push(StageSummary {
            stage: name.into(),
            path: path.to_path_buf(),
            iterations: n,
            wall_s: t0.elapsed().as_secs_f64(),
            last: last_metrics(path),
            skipped: before == n && n > 0,
        });
    }

    // Track and fine-tune.
    let track = a.out.join("track");
    let t0 = Instant::now();
    let before = iterations_done(&track);
    stages::track(&stages::TrackArgs {
        task: Some(task),
        spec: Some(a.spec.clone()),
        release: None,
        reference: ref_arg.display().to_string(),
        preset: a.preset,
        out: track.clone(),
        iterations: Some(scaled(a.preset, Stage::Track, a.budget)),
        envs: a.envs,
        threads: a.threads,
        seed: None,
        config: None,
        clip: None,
        reset: None,
        physics: None,
        device: None,
        init_from: None,
        dry_run: false,
        domain_randomization: a.domain_randomization,
        recipe: a.recipe.clone(),
        minutes: None,
        eval_every: None,
        eval_episodes: None,
    })?;
    record(&mut stages_done, "track", &track, t0, before);
    let start = a.out.join("track-start");
    let t0 = Instant::now();
    let before = iterations_done(&start);
    stages::finetune(&stages::FinetuneArgs {
        from: track.clone(),
        out: Some(start.clone()),
        iterations: Some(scaled(a.preset, Stage::FinetuneStart, a.budget)),
        device: None,
    })?;
    record(&mut stages_done, "finetune-start", &start, t0, before);
    let from = |out: PathBuf, stage: Stage| FromArgs {
        from: start.clone(),
        spec: Some(a.spec.clone()),
        out,
        iterations: Some(scaled(a.preset, stage, a.budget)),
        device: None,
        dry_run: false,
        start: a.completion_start.filter(|_| stage != Stage::Completion),
        max_action_std: a.max_action_std,
        learning_rate: a.completion_learning_rate,
        target_kl: a.completion_target_kl,
        critic_warmup,
    };

    // Reward selection.
    let sel_dir = a.out.join("select-reward");
    let t0 = Instant::now();
    let sel_file = sel_dir.join("selection.json");
    let selection = if sel_file.is_file() {
        let s = complete::read_selection(&sel_file)?;
        println!(
            "tracc pipeline: reward selection done ({})",
            sel_file.display()
        );
        complete::print_selection(&s);
        s
    } else {
        complete::select_reward(&SelectArgs {
            base: from(sel_dir.clone(), Stage::SelectReward),
            episodes: a.episodes,
        })?
    };
    stages_done.push(StageSummary {
        stage: "select-reward".into(),
        path: sel_dir.clone(),
        iterations: selection.iterations * selection.candidates.len(),
        wall_s: t0.elapsed().as_secs_f64(),
        last: None,
        skipped: false,
    });

    // The unified policy.
    let unified_dir = a.out.join("unified");
    let t0 = Instant::now();
    let before = iterations_done(&unified_dir);
    complete::unified(
        &UnifiedArgs {
            base: from(unified_dir.clone(), Stage::Unified),
            candidate: Some(selection.best.clone()),
            selection: None,
        },
        Stage::Unified,
    )?;
    record(&mut stages_done, "unified", &unified_dir, t0, before);
    let unified_ck = RunDir {
        path: unified_dir.clone(),
    }
    .latest_checkpoint()
    .context("unified checkpoint")?;

    // The sweep, τ* into the checkpoint.
    let sweep_dir = a.out.join("sweep");
    let t0 = Instant::now();
    let sweep_file = sweep_dir.join("sweep.json");
    let have_tau = Policy::load(&unified_ck)?.tau_star_s.is_some();
    let sweep: Sweep = if sweep_file.is_file() && have_tau {
        let text = std::fs::read_to_string(&sweep_file)?;
        let s: Sweep = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a sweep file", sweep_file.display()))?;
        complete::print_sweep(&s);
        s
    } else {
        complete::sweep(&SweepArgs {
            checkpoint: unified_ck.clone(),
            spec: Some(a.spec.clone()),
            run: None,
            points: a.sweep_points,
            episodes: a.episodes,
            out: sweep_dir.clone(),
            no_write: false,
            html: None,
        })?
    };
    stages_done.push(StageSummary {
        stage: "sweep".into(),
        path: sweep_dir.clone(),
        iterations: 0,
        wall_s: t0.elapsed().as_secs_f64(),
        last: None,
        skipped: false,
    });

    // Export.
    let onnx = a.out.join("unified.onnx");
    let t0 = Instant::now();
    let policy = Policy::load(&unified_ck)?;
    policy_export::onnx::export_to_file(&policy.to_checkpoint()?, &onnx)
        .with_context(|| format!("export {}", onnx.display()))?;
    println!(
        "tracc pipeline: exported {} (τ* = {:.3} s in its metadata)",
        onnx.display(),
        sweep.tau_star_s
    );
    stages_done.push(StageSummary {
        stage: "export".into(),
        path: onnx.clone(),
        iterations: 0,
        wall_s: t0.elapsed().as_secs_f64(),
        last: None,
        skipped: false,
    });

    // Seeing it: the player with the unified policy's episode 0 released at the window's ends
    // and at τ* as takes, and the take at τ* drawn into a video and a still. Drawing needs a
    // headless GL context: where there is none, the pipeline says why and goes on (the player
    // needs none, and the policy is made).
    if !a.no_render {
        let t0 = Instant::now();
        let size = (a.video_width, a.video_height);
        match render_unified(&unified_ck, &unified_dir, &sweep, &a.out, size) {
            Ok(line) => println!("tracc pipeline: {line}"),
            Err(e) => println!("tracc pipeline: not drawn: {e:#}"),
        }
        stages_done.push(StageSummary {
            stage: "render".into(),
            path: a.out.join("player.html"),
            iterations: 0,
            wall_s: t0.elapsed().as_secs_f64(),
            last: None,
            skipped: false,
        });
    }

    // Ablations.
    let mut ablation = Vec::new();
    let (mut chain, mut chain_error) = (None, None);
    if !a.no_ablations {
        let cfg: TrainConfig = stages::read_config(&unified_dir)?;
        let tau = sweep.tau_star_s;
        let eval = |p: &Path, c: &TrainConfig, name: &str| -> Result<PolicyRow> {
            let pol = EvalPolicy::Net(Box::new(Policy::load(p)?));
            let r = stages::evaluate(&pol, c, a.episodes, name, Some(tau))?;
            Ok(PolicyRow {
                policy: name.into(),
                survival_rate: r.survival_rate,
                success_rate: r.success_rate,
            })
        };
        ablation.push(eval(&unified_ck, &cfg, "unified")?);
        let task_only = a.out.join("task-only");
        let t0 = Instant::now();
        let before = iterations_done(&task_only);
        complete::unified(
            &UnifiedArgs {
                base: from(task_only.clone(), Stage::TaskOnly),
                candidate: Some(selection.best.clone()),
                selection: None,
            },
            Stage::TaskOnly,
        )?;
        record(&mut stages_done, "task-only", &task_only, t0, before);
        let to_ck = RunDir {
            path: task_only.clone(),
        }
        .latest_checkpoint()
        .context("task-only checkpoint")?;
        ablation.push(eval(
            &to_ck,
            &stages::read_config(&task_only)?,
            "task reward only",
        )?);
        let chain_dir = a.out.join("chain");
        let t0 = Instant::now();
        let before = iterations_done(&chain_dir.join("completion"));
        match complete::chain(&ChainArgs {
            base: from(chain_dir.clone(), Stage::Completion),
            unified: unified_ck.clone(),
            tau_star: None,
            candidate: Some(selection.best.clone()),
            pool: None,
            episodes: a.episodes,
        }) {
            Ok(r) => {
                ablation.push(PolicyRow {
                    policy: "two-policy chaining".into(),
                    success_rate: r.chained[0],
                    survival_rate: r.chained[1],
                });
                chain = Some(r);
            }
            Err(e) => {
                println!("tracc pipeline: the chaining ablation did not run: {e:#}");
                chain_error = Some(format!("{e:#}"));
            }
        }
        record(
            &mut stages_done,
            "chain",
            &chain_dir.join("completion"),
            t0,
            before,
        );
    }

    let summary = Summary {
        task: task.name().into(),
        reference_source: reference.source.clone(),
        reference_duration_s: reference.duration_s(),
        preset: format!("{:?}", a.preset).to_lowercase(),
        budget: a.budget,
        stages: stages_done,
        selection: Some(selection),
        sweep: Some(sweep),
        ablation,
        chain,
        chain_error,
        onnx: Some(onnx),
        wall_s: wall.elapsed().as_secs_f64(),
    };
    write_summary(&summary, &a.out)?;
    crate::report::write(&a.out)?;
    Ok(summary)
}

/// The pipeline's clip and player of the unified policy (see [`run`]); returns what it wrote.
fn render_unified(
    checkpoint: &Path,
    run_dir: &Path,
    sweep: &complete::Sweep,
    out: &Path,
    (width, height): (u32, u32),
) -> Result<String> {
    let cfg: TrainConfig = stages::read_config(run_dir)?;
    let policy = EvalPolicy::Net(Box::new(Policy::load(checkpoint)?));
    let label = "unified policy";
    let taus = crate::show::sweep_taus(sweep);
    let takes = crate::show::takes_at(&policy, &cfg, &taus, label)?;
    let at_star = taus
        .iter()
        .position(|t| (t - sweep.tau_star_s).abs() < 1e-9)
        .and_then(|k| takes.get(k))
        .context("no take at τ*")?;
    crate::show::write_player(
        &out.join("player.html"),
        &takes,
        &format!(
            "tracc: the unified {} policy (τ* = {:.2} s)",
            cfg.task, sweep.tau_star_s
        ),
    )?;
    let clip = crate::show::write_clip(
        at_star,
        out,
        render::video::best_format(),
        render::frames::FrameOptions {
            width,
            height,
            ..render::frames::FrameOptions::default()
        },
        None,
    )
    .context("the clip of the take at τ* (the player is written)")?;
    Ok(format!(
        "drew {} frames at τ* = {:.2} s into {} ({:.1} frames/s, {}), still {}, player {}",
        clip.video.frames,
        sweep.tau_star_s,
        clip.video.path.display(),
        clip.frames_per_s(),
        clip.stats.backend,
        clip.still.display(),
        out.join("player.html").display()
    ))
}

/// The dry run of every stage: the tracker's configuration measured and projected, every
/// other stage's iterations priced at the same per-iteration cost (same worlds, network and
/// rollout).
fn dry_run(
    a: &PipelineArgs,
    spec: &task::TaskSpec,
    reference_path: &Path,
    reference: &motion::Reference,
) -> Result<()> {
    let task = spec.task();
    let mut cfg =
        TrainConfig::preset(a.preset, Stage::Track, task, reference_path).with_spec(spec.clone());
    if let Some(n) = a.envs {
        cfg.n_envs = n;
    }
    if let Some(n) = a.threads {
        cfg.threads = n;
    }
    cfg.iterations = scaled(a.preset, Stage::Track, a.budget);
    if let Some(d) = a.domain_randomization {
        cfg.tracking.domain_randomization = d.settings();
    }
    let per_iteration_s = crate::dry_run::run(&cfg, reference)?;
    let k = spec.candidates.len();
    let rows = [
        ("track", scaled(a.preset, Stage::Track, a.budget)),
        (
            "finetune-start",
            scaled(a.preset, Stage::FinetuneStart, a.budget),
        ),
        (
            "select-reward",
            k * scaled(a.preset, Stage::SelectReward, a.budget),
        ),
        ("unified", scaled(a.preset, Stage::Unified, a.budget)),
        ("task-only", scaled(a.preset, Stage::TaskOnly, a.budget)),
        (
            "chain (completion)",
            scaled(a.preset, Stage::Completion, a.budget),
        ),
    ];
    println!(
        "tracc pipeline --dry-run ({:?}): every stage at {:.1} s per iteration on this machine",
        a.preset, per_iteration_s
    );
    let mut total = 0.0;
    for (name, its) in rows {
        let s = its as f64 * per_iteration_s;
        total += s;
        println!("  {name:<20} {its:>6} iterations  {:>8.1} h", s / 3600.0);
    }
    println!(
        "  {:<20} {:>6}             {:>8.1} h",
        "total",
        "",
        total / 3600.0
    );
    Ok(())
}

fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

/// Write `summary.md` and `summary.json`, and print the summary.
pub fn write_summary(s: &Summary, out: &Path) -> Result<()> {
    use std::fmt::Write as _;
    let mut md = String::new();
    writeln!(
        md,
        "# tracc pipeline: {} ({} preset × {} budget)\n",
        s.task, s.preset, s.budget
    )?;
    writeln!(
        md,
        "Reference: {} ({:.2} s){}\n",
        s.reference_source,
        s.reference_duration_s,
        if s.reference_source.starts_with("synthetic") {
            " — **synthetic**: a keyframed prefix, not a human video"
        } else {
            ""
        }
    )?;
    writeln!(
        md,
        "| stage | iterations | wall (s) | last reward | last success | last fall rate |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    for st in &s.stages {
        let (r, su, f) = match st.last {
            Some([r, su, f]) => (format!("{r:.3}"), pct(su), pct(f)),
            None => ("".into(), "".into(), "".into()),
        };
        writeln!(
            md,
            "| {}{} | {} | {:.0} | {r} | {su} | {f} |",
            st.stage,
            if st.skipped { " (done before)" } else { "" },
            st.iterations,
            st.wall_s
        )?;
    }
    if let Some(sel) = &s.selection {
        writeln!(
            md,
            "\n## Reward selection ({} iterations each, τ = {:?} s × {} episodes)\n",
            sel.iterations, sel.taus_s, sel.episodes
        )?;
        writeln!(
            md,
            "| candidate | success | survival | kept |\n|---|---|---|---|"
        )?;
        for c in &sel.candidates {
            writeln!(
                md,
                "| {} | {} | {} | {} |",
                c.name,
                pct(c.success_rate),
                pct(c.survival_rate),
                if c.name == sel.best { "yes" } else { "" }
            )?;
        }
        writeln!(md, "\n![selection](select-reward/selection.png)")?;
    }
    if let Some(sw) = &s.sweep {
        writeln!(
            md,
            "\n## Release-time sweep ({} episodes per τ; window [{}, {}] s)\n",
            sw.episodes, sw.window_s[0], sw.window_s[1]
        )?;
        writeln!(
            md,
            "| τ (s) | success | survival | reached τ |\n|---|---|---|---|"
        )?;
        for p in &sw.points {
            writeln!(
                md,
                "| {:.3}{} | {} | {} | {} |",
                p.tau_s,
                if p.tau_s == sw.tau_star_s {
                    " (τ*)"
                } else {
                    ""
                },
                pct(p.success_rate),
                pct(p.survival_rate),
                pct(p.reached_tau_rate)
            )?;
        }
        writeln!(
            md,
            "\nτ* = {:.3} s\n\n![sweep](sweep/sweep.png)",
            sw.tau_star_s
        )?;
    }
    if !s.ablation.is_empty() {
        writeln!(
            md,
            "\n## Ablations at τ*\n\n| policy | survival | success |\n|---|---|---|"
        )?;
        for r in &s.ablation {
            writeln!(
                md,
                "| {} | {} | {} |",
                r.policy,
                pct(r.survival_rate),
                pct(r.success_rate)
            )?;
        }
    }
    if let Some(c) = &s.chain {
        let j = &c.jerk;
        writeln!(
            md,
            "\nNormalised joint jerk across the release (before → after): unified {:.2} → {:.2}, chaining {:.2} → {:.2}; chaining / unified after the release {:.2}×. Start states: {} of {} tracker episodes reached τ*.\n\n![jerk](chain/jerk.png)",
            j.unified_before_after[0],
            j.unified_before_after[1],
            j.chained_before_after[0],
            j.chained_before_after[1],
            j.ratio_after,
            c.pool,
            c.pool_attempts
        )?;
    }
    if let Some(e) = &s.chain_error {
        writeln!(md, "\nTwo-policy chaining did not run: {e}")?;
    }
    writeln!(md, "\nTotal wall time of this run: {:.0} s", s.wall_s)?;
    policy_export::write_atomically(&out.join("summary.md"), md.as_bytes())?;
    policy_export::write_atomically(
        &out.join("summary.json"),
        serde_json::to_string_pretty(s)?.as_bytes(),
    )?;
    println!("\n{md}");
    println!("wrote {}/summary.md and summary.json", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(budget: f64, critic_warmup: Option<usize>) -> PipelineArgs {
        PipelineArgs {
            budget,
            critic_warmup,
            ..PipelineArgs::new("synthetic".into(), "kick-target".into(), "unused".into())
        }
    }

    #[test]
    fn the_defaults_are_the_command_lines() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            a: PipelineArgs,
        }
        let parsed = <Cli as clap::Parser>::try_parse_from([
            "pipeline",
            "synthetic",
            "--spec",
            "kick-target",
            "--out",
            "runs/x",
        ])
        .unwrap()
        .a;
        let built = PipelineArgs::new("synthetic".into(), "kick-target".into(), "runs/x".into());
        assert_eq!(format!("{parsed:?}"), format!("{built:?}"));
    }

    #[test]
    fn the_critic_warm_up_scales_with_the_budget_and_one_that_fills_a_stage_is_refused() {
        assert_eq!(scaled_critic_warmup(&args(1.0, None)).unwrap(), None);
        assert_eq!(
            scaled_critic_warmup(&args(1.0, Some(20))).unwrap(),
            Some(20)
        );
        // A tenth of the budget: 20 → 2, reward selection 140 → 14.
        assert_eq!(scaled_critic_warmup(&args(0.1, Some(20))).unwrap(), Some(2));
        assert_eq!(
            scaled_critic_warmup(&args(0.1, Some(130))).unwrap(),
            Some(13)
        );
        // 140 × 0.1 = 14 warm-up iterations fill reward selection's 14: refused by name, not
        // silently cut to 13.
        let e = scaled_critic_warmup(&args(0.1, Some(140)))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--critic-warmup 140") && e.contains("SelectReward") && e.contains("14"),
            "{e}"
        );
    }
}
