//! The method's completion stages: `select-reward` (each reward candidate with the same budget,
//! the best by terminal success kept), `unified` (the τ-conditioned policy), `sweep` (success
//! against fixed release times over the whole clip, the measured point of no return τ*), and
//! the ablations `task-only` and `chain` (two-policy chaining, compared with the unified policy
//! by normalised joint jerk aligned at τ*).
//!
//! Every stage starts from a previous run folder (`--from`: the fine-tuned tracker) and writes
//! its own run folder with the tracker's conventions (config, checkpoints, exact resume,
//! metrics CSV with every task term, curves).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use trainer::env::{ReleaseTime, ResetMode, StartState, TrackingEnv};
use trainer::policy::Policy;
use trainer::ppo::LrSchedule;
use trainer::train::{self, RunDir, Stage, TrainConfig};

use crate::stages::{self, EvalPolicy, EvalReport, EvalRun, QTrace, run_of};

/// Arguments shared by the stages that continue a run.
#[derive(clap::Args, Debug, Clone)]
pub struct FromArgs {
    /// The run folder to start from (the fine-tuned tracker, `finetune-start`'s output).
    #[arg(long)]
    pub from: PathBuf,
    /// Task spec (bundled task name or TOML file; default: the run's).
    #[arg(long)]
    pub spec: Option<String>,
    /// Run folder of this stage.
    #[arg(long)]
    pub out: PathBuf,
    /// Override the preset's iterations of this stage.
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub iterations: Option<usize>,
    /// Where the network runs: `cpu` or `cuda` (physics stays on the CPU threads).
    #[arg(long, value_enum)]
    pub device: Option<train::ComputeDevice>,
    /// Print the configuration and its projected cost instead of training.
    #[arg(long)]
    pub dry_run: bool,
    /// How this stage's training episodes start (default: the preset's, the method's first
    /// reference frame). `reference-state-init` starts each episode at a reference frame drawn
    /// uniformly from the prefix before its τ (`tracking.rsi_prefix` of it), so that the
    /// release and the completion are reached in every episode, not only by the ones that keep
    /// the attempt from the first frame. Evaluations always start from the first frame.
    #[arg(long, value_enum)]
    pub start: Option<ResetMode>,
    /// Bound on the policy's action std (`ppo.max_action_std`; default: the run's). An
    /// inherited std above it is clamped to it as the stage starts.
    #[arg(long, value_parser = g1_model::flags::positive_f64)]
    pub max_action_std: Option<f64>,
    /// The stage's starting Adam learning rate (`ppo.learning_rate`; default: the run's).
    #[arg(long, value_parser = g1_model::flags::positive_f64)]
    pub learning_rate: Option<f64>,
    /// Adapt the learning rate to this approximate KL per minibatch, by rsl_rl's rule (÷ 1.5
    /// above twice it, × 1.5 below half of it, within [1e-5, 1e-2]: `ppo.schedule`; default:
    /// the run's schedule).
    #[arg(long, value_parser = g1_model::flags::positive_f64)]
    pub target_kl: Option<f64>,
    /// Update only the critic for this many first iterations (`ppo.critic_warmup_iterations`;
    /// default: the run's, 0), so that the actor is not moved on the advantages of a critic
    /// fitted to the previous stage's reward.
    #[arg(long)]
    pub critic_warmup: Option<usize>,
}

/// Arguments of `trainer select-reward`.
#[derive(clap::Args, Debug, Clone)]
pub struct SelectArgs {
    /// Where to start, the spec, the output folder (one run folder per candidate inside it).
    #[command(flatten)]
    pub base: FromArgs,
    /// Evaluation episodes per release time (τ at the window's start, middle and end).
    #[arg(long, default_value_t = 16, value_parser = g1_model::flags::positive_usize)]
    pub episodes: usize,
}

/// Arguments of `trainer unified` and `trainer task-only`.
#[derive(clap::Args, Debug, Clone)]
pub struct UnifiedArgs {
    /// Where to start, the spec, the run folder.
    #[command(flatten)]
    pub base: FromArgs,
    /// The reward candidate (name; default: `--selection`'s best, else the spec's first).
    #[arg(long)]
    pub candidate: Option<String>,
    /// `select-reward`'s `selection.json`: its best candidate is used.
    #[arg(long)]
    pub selection: Option<PathBuf>,
}

/// Arguments of `trainer sweep`.
#[derive(clap::Args, Debug, Clone)]
pub struct SweepArgs {
    /// The policy checkpoint (a unified run's `checkpoints/iter_N.safetensors`); τ* is written
    /// into it.
    pub checkpoint: PathBuf,
    /// Task spec (default: the run's).
    #[arg(long)]
    pub spec: Option<String>,
    /// The run folder whose config gives the scene, reference and physics (default: the
    /// checkpoint's).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Grid points over the whole clip (τᵢ = i·T/N, i = 1..N; the window's ends are added).
    #[arg(long, default_value_t = 12, value_parser = g1_model::flags::positive_usize)]
    pub points: usize,
    /// Seeded evaluation episodes per release time.
    #[arg(long, default_value_t = 16, value_parser = g1_model::flags::positive_usize)]
    pub episodes: usize,
    /// Output folder (`sweep.json`, `sweep.csv`, `sweep.png`).
    #[arg(long)]
    pub out: PathBuf,
    /// Measure only: do not write τ* into the checkpoint.
    #[arg(long)]
    pub no_write: bool,
    /// Also write an interactive 3-D player here, with episode 0 released at the window's
    /// ends and at τ* as its takes.
    #[arg(long, value_name = "FILE")]
    pub html: Option<PathBuf>,
}

/// Arguments of `trainer chain`.
#[derive(clap::Args, Debug, Clone)]
pub struct ChainArgs {
    /// The tracker run folder (fine-tuned) whose policy runs until τ*, and the stage's start.
    #[command(flatten)]
    pub base: FromArgs,
    /// The unified policy checkpoint it is compared with (its τ* is used unless `--tau-star`).
    #[arg(long)]
    pub unified: PathBuf,
    /// The release time where the completion policy takes over, s (default: the unified
    /// checkpoint's τ*).
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::non_negative_s)]
    pub tau_star: Option<f64>,
    /// The reward candidate of the completion policy (default: the unified run's).
    #[arg(long)]
    pub candidate: Option<String>,
    /// Start states to collect from the tracker at τ* (default: 4 per world).
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub pool: Option<usize>,
    /// Evaluation episodes of each policy (jerk, success).
    #[arg(long, default_value_t = 16, value_parser = g1_model::flags::positive_usize)]
    pub episodes: usize,
}

/// A stage's configuration continued from run `from`: its network, worlds, threads, physics,
/// PPO settings and tilt rule; the stage's budget, resets and reward; τ per episode from the
/// spec's window and episodes lasting τ + the spec's completion time and success hold.
pub fn stage_config(
    from: &Path,
    stage: Stage,
    spec: Option<&str>,
    candidate: Option<String>,
) -> Result<(TrainConfig, Policy)> {
    let prev = stages::read_config(from)?;
    let ck = RunDir {
        path: from.to_path_buf(),
    }
    .policy_checkpoint()
    .with_context(|| format!("{}: no checkpoint to start from", from.display()))?;
    let policy = Policy::load(&ck).with_context(|| format!("load {}", ck.display()))?;
    let spec = match spec {
        Some(s) => task::TaskSpec::resolve(s)?,
        None => prev.spec.clone().with_context(|| {
            format!(
                "{}: the run has no task spec; give --spec",
                from.join("config.json").display()
            )
        })?,
    };
    let task = prev.task()?;
    if spec.task() != task {
        bail!(
            "the spec {} is for {}, the run {} for {task}",
            spec.source_name,
            spec.task,
            from.display()
        );
    }
    let reference = train::load_reference(&prev)?;
    spec.validate_for_clip(reference.duration_s())?;
    let mut cfg = TrainConfig::preset(prev.preset, stage, task, &prev.reference);
    cfg.n_envs = prev.n_envs;
    cfg.threads = prev.threads;
    cfg.torch_threads = prev.torch_threads;
    cfg.rollout_steps = prev.rollout_steps;
    cfg.checkpoint_every = prev.checkpoint_every;
    cfg.seed = prev.seed.wrapping_add(match stage {
        Stage::Track | Stage::FinetuneStart => 0,
        Stage::SelectReward => 2,
        Stage::Unified => 3,
        Stage::TaskOnly => 4,
        Stage::Completion => 5,
    });
    cfg.ppo = prev.ppo;
    cfg.device = prev.device;
    cfg.policy = prev.policy.clone();
    cfg.reward_scale = prev.reward_scale;
    let [min_s, max_s] = spec.ponr_window_s;
    cfg.tracking = trainer::env::TrackingConfig {
        reset: cfg.tracking.reset,
        reward: stage.reward(),
        release: ReleaseTime::Uniform { min_s, max_s },
        after_release_s: spec.after_release_s(),
        horizon_s: None,
        ..prev.tracking
    };
    completion_recipe(prev.preset, &mut cfg);
    cfg.spec = Some(spec);
    cfg.candidate = candidate;
    // Check the candidate exists now, not after the first iteration.
    cfg.reward_candidate()?;
    cfg.from_run = Some(from.to_path_buf());
    Ok((cfg, policy))
}

/// The completion stages' critic warm-up at `small`, iterations (at most a tenth of the stage).
pub const SMALL_CRITIC_WARMUP: usize = 20;

/// The `small` preset's settings for the completion stages (reward selection, unified,
/// task-only, chaining's completion policy), on top of what they inherit from the tracker; the
/// method states none of them and `paper` and `small-method` keep the tracker's:
///
/// | setting | `small` | why (measured on the kick's unified stage, 350 iterations, README) |
/// |---|---|---|
/// | `ppo.learning_rate`, `ppo.schedule` | 1e-4, KL-adapted to 0.01 in [1e-5, 1e-2] | the tracker's fixed 3e-4 × 48 Adam steps moved the inherited policy by an approximate KL of 0.2 per iteration (0.5–1.8 under the std bound), clip fraction 0.6–0.75: the attempt was unlearned; the adapted rate sits at its floor (KL 0.03–0.06) |
/// | `ppo.critic_warmup_iterations` | [`SMALL_CRITIC_WARMUP`] (at most a tenth of the stage) | the inherited critic is fitted to the tracking return, not the stage's reward |
/// | `ppo.max_action_std` | 0.5 | the std inherited from the tracker (0.75) drifts up under the entropy bonus (1.27 after 350 iterations) and the training episodes end by noise before the release |
/// | `tracking.reset` | reference-state-init (not chaining's, which starts from its pool) | every training episode reaches its release |
///
/// Together: from the first frame over the whole 4.1 s attempt 59–69 % of the in-run
/// evaluations survive against 3–19 % without the smaller step and warm-up, 0–3 % at the
/// method's settings; released at τ = 2.4 / 2.7 / 3.0 s, 100 / 94 / 94 % survive against
/// 19 / 13 / 0 % (no strike in either: success stays 0 %).
pub fn completion_recipe(preset: train::Preset, cfg: &mut TrainConfig) {
    if preset != train::Preset::Small {
        return;
    }
    cfg.ppo.learning_rate = 1e-4;
    cfg.ppo.schedule = LrSchedule::rsl_rl(0.01);
    cfg.ppo.critic_warmup_iterations = SMALL_CRITIC_WARMUP.min(cfg.iterations / 10);
    cfg.ppo.max_action_std = Some(0.5);
    if cfg.stage != Stage::Completion {
        cfg.tracking.reset = ResetMode::ReferenceStateInit;
    }
}

fn apply_overrides(cfg: &mut TrainConfig, a: &FromArgs) -> Result<()> {
    if let Some(n) = a.iterations {
        cfg.iterations = n;
        // A preset's warm-up stays within a tenth of a shortened stage.
        cfg.ppo.critic_warmup_iterations = cfg.ppo.critic_warmup_iterations.min(n / 10);
    }
    if let Some(d) = a.device {
        cfg.device = d;
    }
    if let Some(start) = a.start {
        if start == ResetMode::StatePool || cfg.stage == Stage::Completion {
            bail!(
                "--start {start:?}: only `chain`'s completion policy starts from a state pool, \
                 and it starts from nothing else"
            );
        }
        cfg.tracking.reset = start;
    }
    if let Some(s) = a.max_action_std {
        cfg.ppo.max_action_std = Some(s);
    }
    if let Some(lr) = a.learning_rate {
        cfg.ppo.learning_rate = lr;
    }
    if let Some(target_kl) = a.target_kl {
        let [min_lr, max_lr] = trainer::ppo::RSL_RL_LR_RANGE;
        if !(min_lr..=max_lr).contains(&cfg.ppo.learning_rate) {
            bail!(
                "--target-kl {target_kl}: the starting learning rate {} lies outside the \
                 adaptive range [{min_lr}, {max_lr}] (give --learning-rate)",
                cfg.ppo.learning_rate
            );
        }
        cfg.ppo.schedule = LrSchedule::rsl_rl(target_kl);
    }
    if let Some(n) = a.critic_warmup {
        if n >= cfg.iterations {
            bail!(
                "--critic-warmup {n}: the stage has {} iterations; the actor would never train",
                cfg.iterations
            );
        }
        cfg.ppo.critic_warmup_iterations = n;
    }
    Ok(())
}

/// One candidate's score in `select-reward`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateScore {
    /// Candidate name.
    pub name: String,
    /// Its run folder.
    pub run: PathBuf,
    /// Terminal success over the evaluation episodes and release times.
    pub success_rate: f64,
    /// Survival over the same episodes.
    pub survival_rate: f64,
    /// Mean undiscounted task return (its own reward: not comparable across candidates).
    pub task_return: f64,
}

/// `select-reward`'s result (`selection.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// The task.
    pub task: String,
    /// Iterations each candidate trained.
    pub iterations: usize,
    /// Release times evaluated, s.
    pub taus_s: Vec<f64>,
    /// Episodes per release time.
    pub episodes: usize,
    /// Every candidate, in the spec's order.
    pub candidates: Vec<CandidateScore>,
    /// The kept candidate's name.
    pub best: String,
}

/// The kept candidate: the highest terminal success; ties broken by survival, then by the
/// spec's order (the first). Success and survival are exact fractions of the same episode
/// count, so equality is exact.
pub fn pick_best(scores: &[CandidateScore]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, s) in scores.iter().enumerate() {
        let better = match best {
            None => true,
            Some(b) => {
                let c = &scores[b];
                s.success_rate > c.success_rate
                    || (s.success_rate == c.success_rate && s.survival_rate > c.survival_rate)
            }
        };
        if better {
            best = Some(i);
        }
    }
    best
}

/// The release times a candidate is scored at: the window's start, middle and end.
pub fn selection_taus(window: [f64; 2]) -> Vec<f64> {
    let [a, b] = window;
    let mut t = vec![a, 0.5 * (a + b), b];
    t.dedup();
    t
}

/// Evaluate at several release times; success and survival pooled over all of them.
fn score(
    policy: &EvalPolicy,
    cfg: &TrainConfig,
    taus: &[f64],
    episodes: usize,
    label: &str,
) -> Result<(f64, f64, f64)> {
    let (mut success, mut survival, mut ret) = (0.0, 0.0, 0.0);
    for &tau in taus {
        let r = stages::evaluate(policy, cfg, episodes, label, Some(tau))?;
        success += r.success_rate;
        survival += r.survival_rate;
        ret += r.task_return;
    }
    let k = taus.len().max(1) as f64;
    Ok((success / k, survival / k, ret / k))
}

/// A folder name for a candidate (its name, filesystem-safe).
fn candidate_dir(index: usize, name: &str) -> String {
    let safe: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("{index}-{safe}")
}

/// `trainer select-reward`.
pub fn select_reward(a: &SelectArgs) -> Result<Selection> {
    let (probe, _) = stage_config(
        &a.base.from,
        Stage::SelectReward,
        a.base.spec.as_deref(),
        None,
    )?;
    let spec = probe.spec.clone().context("spec")?;
    if spec.candidates.is_empty() {
        bail!("the spec {} has no reward candidates", spec.source_name);
    }
    let taus = selection_taus(spec.ponr_window_s);
    println!(
        "tracc select-reward: {} candidates of {}, {} iterations each from {}, scored at τ = {:?} s × {} episodes",
        spec.candidates.len(),
        spec.source_name,
        a.base.iterations.unwrap_or(probe.iterations),
        a.base.from.display(),
        taus,
        a.episodes
    );
    let mut scores = Vec::new();
    for (k, c) in spec.candidates.iter().enumerate() {
        let (mut cfg, init) = stage_config(
            &a.base.from,
            Stage::SelectReward,
            a.base.spec.as_deref(),
            Some(c.name.clone()),
        )?;
        apply_overrides(&mut cfg, &a.base)?;
        if a.base.dry_run {
            return crate::dry_run::run(&cfg, &train::load_reference(&cfg)?).map(|_| Selection {
                task: cfg.task.clone(),
                iterations: cfg.iterations,
                taus_s: taus.clone(),
                episodes: a.episodes,
                candidates: Vec::new(),
                best: String::new(),
            });
        }
        let run_dir = a.base.out.join(candidate_dir(k, &c.name));
        println!("  candidate {} ({}):", c.name, run_dir.display());
        stages::run(&run_dir, cfg.clone(), Some(init))?;
        let ck = RunDir {
            path: run_dir.clone(),
        }
        .latest_checkpoint()
        .with_context(|| format!("{}: no checkpoint", run_dir.display()))?;
        let policy = EvalPolicy::Net(Box::new(Policy::load(&ck)?));
        let (success_rate, survival_rate, task_return) =
            score(&policy, &cfg, &taus, a.episodes, &c.name)?;
        scores.push(CandidateScore {
            name: c.name.clone(),
            run: run_dir,
            success_rate,
            survival_rate,
            task_return,
        });
    }
    let best = pick_best(&scores).context("no candidates")?;
    let sel = Selection {
        task: probe.task.clone(),
        iterations: a.base.iterations.unwrap_or(probe.iterations),
        taus_s: taus,
        episodes: a.episodes,
        best: scores[best].name.clone(),
        candidates: scores,
    };
    print_selection(&sel);
    std::fs::create_dir_all(&a.base.out)?;
    let json = a.base.out.join("selection.json");
    policy_export::write_atomically(&json, serde_json::to_string_pretty(&sel)?.as_bytes())?;
    let png = a.base.out.join("selection.png");
    plot::bar_chart(
        &png,
        &plot::BarChart {
            title: format!(
                "{}: reward candidates ({} iterations each)",
                sel.task, sel.iterations
            ),
            y_label: "rate".into(),
            series_names: vec!["success".into(), "survival".into()],
            colors: vec![[40, 110, 200], [150, 150, 150]],
            groups: sel
                .candidates
                .iter()
                .map(|c| plot::BarGroup {
                    label: c.name.clone(),
                    values: vec![c.success_rate, c.survival_rate],
                })
                .collect(),
            y_range: Some((0.0, 1.0)),
        },
    )?;
    println!("  wrote {} and {}", json.display(), png.display());
    Ok(sel)
}

/// Print a selection table.
pub fn print_selection(s: &Selection) {
    println!(
        "  {:<28} {:>9} {:>9} {:>12}",
        "candidate", "success", "survival", "task return"
    );
    for c in &s.candidates {
        println!(
            "  {:<28} {:>8.1}% {:>8.1}% {:>12.2}{}",
            c.name,
            100.0 * c.success_rate,
            100.0 * c.survival_rate,
            c.task_return,
            if c.name == s.best { "  ← kept" } else { "" }
        );
    }
}

/// Read a `selection.json`.
pub fn read_selection(p: &Path) -> Result<Selection> {
    let text = std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a selection file", p.display()))
}

/// `trainer unified` (`stage` Unified) and `trainer task-only` (`stage` TaskOnly, the ablation:
/// initialised from the same fine-tuned tracker, the reference masked throughout, λ ≡ 0).
pub fn unified(a: &UnifiedArgs, stage: Stage) -> Result<()> {
    let candidate = match (&a.candidate, &a.selection) {
        (Some(c), _) => Some(c.clone()),
        (None, Some(p)) => Some(read_selection(p)?.best),
        (None, None) => None,
    };
    let (mut cfg, init) = stage_config(&a.base.from, stage, a.base.spec.as_deref(), candidate)?;
    apply_overrides(&mut cfg, &a.base)?;
    if a.base.dry_run {
        return crate::dry_run::run(&cfg, &train::load_reference(&cfg)?).map(|_| ());
    }
    println!(
        "tracc {stage:?}: reward candidate `{}`, τ ~ U{:?} s, from {}",
        cfg.reward_candidate()?.map(|c| c.name).unwrap_or_default(),
        cfg.spec
            .as_ref()
            .map(|s| s.ponr_window_s)
            .unwrap_or_default(),
        a.base.from.display()
    );
    stages::run(&a.base.out, cfg, Some(init))
}

/// One point of a release-time sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    /// Release time, s.
    pub tau_s: f64,
    /// Terminal success.
    pub success_rate: f64,
    /// Survival.
    pub survival_rate: f64,
    /// Episodes still running at τ (the policy got to the release).
    #[serde(default)]
    pub reached_tau_rate: f64,
}

/// A sweep's result (`sweep.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    /// The checkpoint swept.
    pub checkpoint: PathBuf,
    /// The task.
    pub task: String,
    /// Episodes per point.
    pub episodes: usize,
    /// The spec's PoNR window, s.
    pub window_s: [f64; 2],
    /// The points, by τ.
    pub points: Vec<SweepPoint>,
    /// The measured point of no return, s.
    pub tau_star_s: f64,
    /// The physics evaluated under.
    pub physics: String,
}

/// The sweep's grid: `T·i/N` for i = 1..N over the clip of duration `T`, plus the window's
/// ends, sorted, without duplicates (within 1 ms).
pub fn sweep_grid(duration_s: f64, points: usize, window: [f64; 2]) -> Vec<f64> {
    let n = points.max(1);
    let mut g: Vec<f64> = (1..=n).map(|i| duration_s * i as f64 / n as f64).collect();
    g.extend(window.iter().copied().filter(|t| *t <= duration_s));
    g.sort_by(f64::total_cmp);
    g.dedup_by(|a, b| (*a - *b).abs() < 1e-3);
    g
}

/// The measured PoNR (the method): the latest tested τ with the best terminal success. When
/// several release times share the best success — in particular when none succeeds — the
/// ties are broken by survival, then by the share of episodes that got to τ at all, and the
/// latest of what remains is τ*: a policy that never succeeds gets the latest release it
/// survives best, and one that never survives the latest release it reaches most often (not
/// the clip's end, which it never sees).
pub fn tau_star(points: &[SweepPoint]) -> Option<f64> {
    let mut top: Vec<&SweepPoint> = points.iter().collect();
    for key in [
        |p: &SweepPoint| p.success_rate,
        |p: &SweepPoint| p.survival_rate,
        |p: &SweepPoint| p.reached_tau_rate,
    ] {
        let best = top.iter().map(|p| key(p)).reduce(f64::max)?;
        top.retain(|p| key(p) == best);
    }
    top.iter().map(|p| p.tau_s).reduce(f64::max)
}

/// Run a sweep of `policy` under `cfg`.
pub fn run_sweep(
    policy: &EvalPolicy,
    cfg: &TrainConfig,
    grid: &[f64],
    episodes: usize,
    label: &str,
) -> Result<(Vec<SweepPoint>, String)> {
    let b = stages::bar(grid.len());
    let mut points = Vec::new();
    let mut physics = String::new();
    for &tau_s in grid {
        b.set_message(format!("τ = {tau_s:.2} s"));
        let r: EvalReport = stages::evaluate(policy, cfg, episodes, label, Some(tau_s))?;
        physics = r.physics.clone();
        points.push(SweepPoint {
            tau_s,
            success_rate: r.success_rate,
            survival_rate: r.survival_rate,
            reached_tau_rate: r.reached_tau_rate,
        });
        b.inc(1);
    }
    b.finish_and_clear();
    Ok((points, physics))
}

/// `trainer sweep`.
pub fn sweep(a: &SweepArgs) -> Result<Sweep> {
    let run = a
        .run
        .clone()
        .or_else(|| run_of(&a.checkpoint))
        .with_context(|| {
            format!(
                "{}: not in a run folder; give --run",
                a.checkpoint.display()
            )
        })?;
    let mut cfg = stages::read_config(&run)?;
    if let Some(s) = &a.spec {
        cfg.spec = Some(task::TaskSpec::resolve(s)?);
    }
    let spec = cfg
        .spec
        .clone()
        .context("the run has no task spec; give --spec")?;
    let reference = train::load_reference(&cfg)?;
    let mut policy =
        Policy::load(&a.checkpoint).with_context(|| format!("load {}", a.checkpoint.display()))?;
    let grid = sweep_grid(reference.duration_s(), a.points, spec.ponr_window_s);
    println!(
        "tracc sweep: {} at {} release times over the {:.2} s clip × {} episodes",
        a.checkpoint.display(),
        grid.len(),
        reference.duration_s(),
        a.episodes
    );
    let eval_policy = EvalPolicy::Net(Box::new(Policy::load(&a.checkpoint)?));
    let (points, physics) = run_sweep(
        &eval_policy,
        &cfg,
        &grid,
        a.episodes,
        &a.checkpoint.display().to_string(),
    )?;
    let tau_star_s = tau_star(&points).context("empty sweep")?;
    let s = Sweep {
        checkpoint: a.checkpoint.clone(),
        task: cfg.task.clone(),
        episodes: a.episodes,
        window_s: spec.ponr_window_s,
        points,
        tau_star_s,
        physics,
    };
    print_sweep(&s);
    write_sweep(&s, &a.out)?;
    if let Some(html) = &a.html {
        let takes = crate::show::takes_at(
            &eval_policy,
            &cfg,
            &crate::show::sweep_taus(&s),
            &a.checkpoint.display().to_string(),
        )?;
        crate::show::write_player(
            html,
            &takes,
            &format!(
                "tracc: release-time sweep of {} (τ* = {:.2} s)",
                a.checkpoint.display(),
                s.tau_star_s
            ),
        )?;
    }
    if !a.no_write {
        policy.tau_star_s = Some(tau_star_s);
        policy.save(&a.checkpoint)?;
        println!(
            "  τ* = {tau_star_s:.3} s written into {}",
            a.checkpoint.display()
        );
    }
    Ok(s)
}

/// Print a sweep table.
pub fn print_sweep(s: &Sweep) {
    println!(
        "  {:>8} {:>9} {:>9} {:>10}",
        "τ (s)", "success", "survival", "reached τ"
    );
    for p in &s.points {
        let inside = (s.window_s[0]..=s.window_s[1]).contains(&p.tau_s);
        println!(
            "  {:>8.3} {:>8.1}% {:>8.1}% {:>9.1}%{}{}",
            p.tau_s,
            100.0 * p.success_rate,
            100.0 * p.survival_rate,
            100.0 * p.reached_tau_rate,
            if inside { "  (window)" } else { "" },
            if p.tau_s == s.tau_star_s {
                "  ← τ*"
            } else {
                ""
            }
        );
    }
    println!(
        "  τ* = {:.3} s (the latest τ with the best success, ties: survival, then reaching τ); the spec's window [{}, {}] s",
        s.tau_star_s, s.window_s[0], s.window_s[1]
    );
}

/// Write `sweep.json`, `sweep.csv` and `sweep.png` (success and survival against τ, the window
/// shaded, τ* dashed: the method's Fig. 3).
pub fn write_sweep(s: &Sweep, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    policy_export::write_atomically(
        &out.join("sweep.json"),
        serde_json::to_string_pretty(s)?.as_bytes(),
    )?;
    let mut csv = String::from("tau_s,success_rate,survival_rate,reached_tau_rate\n");
    for p in &s.points {
        csv.push_str(&format!(
            "{},{},{},{}\n",
            p.tau_s, p.success_rate, p.survival_rate, p.reached_tau_rate
        ));
    }
    policy_export::write_atomically(&out.join("sweep.csv"), csv.as_bytes())?;
    plot::annotated_charts(
        &out.join("sweep.png"),
        &[plot::AnnotatedChart {
            chart: plot::Chart {
                title: format!(
                    "{}: release-time sweep ({} episodes per tau)",
                    s.task, s.episodes
                ),
                x_label: "release time tau (s)".into(),
                y_label: "rate".into(),
                series: vec![
                    plot::Series {
                        name: "success".into(),
                        points: s.points.iter().map(|p| (p.tau_s, p.success_rate)).collect(),
                        color: [40, 110, 200],
                    },
                    plot::Series {
                        name: "survival".into(),
                        points: s
                            .points
                            .iter()
                            .map(|p| (p.tau_s, p.survival_rate))
                            .collect(),
                        color: [150, 150, 150],
                    },
                    plot::Series {
                        name: "reached tau".into(),
                        points: s
                            .points
                            .iter()
                            .map(|p| (p.tau_s, p.reached_tau_rate))
                            .collect(),
                        color: [120, 180, 120],
                    },
                ],
            },
            bands: vec![plot::Band {
                x: (s.window_s[0], s.window_s[1]),
                color: [255, 236, 200],
                label: "VLM window".into(),
            }],
            vlines: vec![plot::VLine {
                x: s.tau_star_s,
                color: [200, 60, 40],
                dashed: true,
                label: format!("tau* {:.2} s", s.tau_star_s),
            }],
            y_range: Some((0.0, 1.0)),
            markers: true,
        }],
        1,
    )?;
    println!(
        "  wrote {}/sweep.json, sweep.csv and sweep.png",
        out.display()
    );
    Ok(())
}

/// Per control step, the root-mean-square joint jerk of a joint trajectory sampled at the
/// control rate (third backward difference / dt³, rad/s³): entry k is at trace index k (0 for
/// the first three, which have no third difference).
pub fn jerk_rms(trace: &QTrace, dt_s: f64) -> Vec<f64> {
    let mut out = vec![0.0; trace.len()];
    for k in 3..trace.len() {
        let (a, b, c, d) = (&trace[k], &trace[k - 1], &trace[k - 2], &trace[k - 3]);
        let mut sq = 0.0;
        for j in 0..g1_model::NUM_JOINTS {
            let d3 = a[j] - 3.0 * b[j] + 3.0 * c[j] - d[j];
            sq += (d3 / (dt_s * dt_s * dt_s)).powi(2);
        }
        out[k] = (sq / g1_model::NUM_JOINTS as f64).sqrt();
    }
    out
}

/// Mean jerk curve over episodes: entry k averages the episodes that lasted past index k.
pub fn mean_jerk(traces: &[QTrace], dt_s: f64) -> Vec<f64> {
    let curves: Vec<Vec<f64>> = traces.iter().map(|t| jerk_rms(t, dt_s)).collect();
    let len = curves.iter().map(Vec::len).max().unwrap_or(0);
    (0..len)
        .map(|k| {
            let v: Vec<f64> = curves.iter().filter_map(|c| c.get(k).copied()).collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        })
        .collect()
}

/// Normalised jerk of two policies aligned at the release (the method's Fig. 6), defined here:
/// each curve is the episode-mean RMS joint jerk per control step; both are divided by the
/// largest value either reaches within ±1 s of τ*, so the larger peak is 1; "before" and
/// "after" are the means over [τ* − 0.5 s, τ*) and [τ*, τ* + 0.5 s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JerkComparison {
    /// The release both are aligned at, s.
    pub tau_star_s: f64,
    /// Time relative to τ* of each curve point, s.
    pub t_rel_s: Vec<f64>,
    /// The unified policy's normalised jerk.
    pub unified: Vec<f64>,
    /// The chained policies' normalised jerk.
    pub chained: Vec<f64>,
    /// The normaliser, rad/s³.
    pub scale_rad_s3: f64,
    /// Unified: mean before and after the release.
    pub unified_before_after: [f64; 2],
    /// Chained: mean before and after the release.
    pub chained_before_after: [f64; 2],
    /// Chained over unified, after the release.
    pub ratio_after: f64,
}

/// Compare two sets of joint trajectories (index k at time (k + 1)·dt) aligned at `tau_star_s`.
pub fn compare_jerk(
    unified: &[QTrace],
    chained: &[QTrace],
    tau_star_s: f64,
    dt_s: f64,
) -> JerkComparison {
    let (u, c) = (mean_jerk(unified, dt_s), mean_jerk(chained, dt_s));
    let t_of = |k: usize| (k + 1) as f64 * dt_s - tau_star_s;
    let window = |k: usize| k >= 3 && t_of(k).abs() <= 1.0 + 1e-9;
    let len = u.len().max(c.len());
    let idx: Vec<usize> = (0..len).filter(|&k| window(k)).collect();
    let scale = idx
        .iter()
        .flat_map(|&k| [u.get(k).copied(), c.get(k).copied()])
        .flatten()
        .fold(0.0, f64::max)
        .max(1e-12);
    let pick = |v: &[f64]| -> Vec<f64> {
        idx.iter()
            .map(|&k| v.get(k).map_or(f64::NAN, |x| x / scale))
            .collect()
    };
    let (un, ch) = (pick(&u), pick(&c));
    let t_rel: Vec<f64> = idx.iter().map(|&k| t_of(k)).collect();
    let mean_in = |v: &[f64], lo: f64, hi: f64| {
        let s: Vec<f64> = t_rel
            .iter()
            .zip(v)
            .filter(|(t, x)| **t >= lo - 1e-9 && **t < hi - 1e-9 && x.is_finite())
            .map(|(_, x)| *x)
            .collect();
        if s.is_empty() {
            f64::NAN
        } else {
            s.iter().sum::<f64>() / s.len() as f64
        }
    };
    let ub = [mean_in(&un, -0.5, 0.0), mean_in(&un, 0.0, 0.5)];
    let cb = [mean_in(&ch, -0.5, 0.0), mean_in(&ch, 0.0, 0.5)];
    JerkComparison {
        tau_star_s,
        t_rel_s: t_rel,
        unified: un,
        chained: ch,
        scale_rad_s3: scale,
        unified_before_after: ub,
        chained_before_after: cb,
        ratio_after: cb[1] / ub[1],
    }
}

/// `chain`'s result (`chain.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ChainReport {
    /// The release, s.
    pub tau_star_s: f64,
    /// Start states collected from the tracker at τ*.
    pub pool: usize,
    /// Of how many tracker episodes.
    pub pool_attempts: usize,
    /// Unified: success and survival released at τ*.
    pub unified: [f64; 2],
    /// Chained: success and survival with the switch at τ*.
    pub chained: [f64; 2],
    /// The jerk comparison.
    pub jerk: JerkComparison,
}

/// Collect up to `target` start states: the tracker (sampled actions, seeded) from the first
/// frame until the first control step at or after `tau_s`, keeping the episodes that got there.
pub fn collect_pool(
    tracker: &Policy,
    cfg: &TrainConfig,
    tau_s: f64,
    target: usize,
) -> Result<(Vec<StartState>, usize)> {
    use tch::Tensor;
    let reference = train::load_reference(cfg)?;
    let tracking = trainer::env::TrackingConfig {
        reset: ResetMode::FirstFrame,
        release: ReleaseTime::Fixed { tau_s },
        reward: trainer::env::RewardMode::Tracking,
        ..cfg.tracking
    };
    let n = cfg.n_envs.clamp(1, target.max(1));
    let mut env = TrackingEnv::with_scene(
        &cfg.scene()?,
        reference,
        tracking,
        cfg.reward_candidate()?,
        n,
        cfg.threads.max(1),
        cfg.seed ^ 0x706f_6f6c,
    )?;
    let steps = (tau_s / g1_model::CONTROL_DT_S - 1e-9).ceil() as usize;
    let d = env.obs_dim();
    let a = g1_model::contract::ACTION_DIM;
    let mut pool = Vec::new();
    let mut attempts = 0;
    let mut obs = Vec::new();
    let mut noise = vec![0f32; n * a];
    let rounds = target.div_ceil(n) * 4;
    for round in 0..rounds {
        if pool.len() >= target {
            break;
        }
        env.reset_all()?;
        let mut alive = vec![true; n];
        for step in 0..steps {
            env.observations_into(&mut obs);
            let o = Tensor::from_slice(&obs).view([n as i64, d as i64]);
            let mean = tch::no_grad(|| tracker.actor_mean(&o));
            let mut rng = g1_sim::world_rng(cfg.seed ^ 0x706f_6f6c, round * 100_000 + step);
            train::standard_normal(&mut rng, &mut noise);
            let noise_t = Tensor::from_slice(&noise).view([n as i64, a as i64]);
            let act = tch::no_grad(|| &mean + tracker.log_std.exp() * &noise_t);
            let act = Vec::<f32>::try_from(act.flatten(0, -1))?;
            let out = env.step(&act)?;
            for (i, a) in alive.iter_mut().enumerate() {
                if out.terminated[i] || out.truncated[i] {
                    *a = false;
                }
            }
        }
        attempts += n;
        for (i, ok) in alive.iter().enumerate() {
            if *ok && pool.len() < target {
                pool.push(env.snapshot(i)?);
            }
        }
    }
    Ok((pool, attempts))
}

/// `trainer chain`: the two-policy chaining ablation against the unified policy.
pub fn chain(a: &ChainArgs) -> Result<ChainReport> {
    let unified_ck =
        Policy::load(&a.unified).with_context(|| format!("load {}", a.unified.display()))?;
    let tau_s = match (a.tau_star, unified_ck.tau_star_s) {
        (Some(t), _) | (None, Some(t)) => t,
        (None, None) => bail!(
            "{} has no τ* (run `trainer sweep` on it) and no --tau-star was given",
            a.unified.display()
        ),
    };
    let unified_run = run_of(&a.unified);
    let unified_cfg = unified_run
        .as_deref()
        .map(stages::read_config)
        .transpose()?;
    let candidate = a
        .candidate
        .clone()
        .or_else(|| unified_cfg.as_ref().and_then(|c| c.candidate.clone()));
    let (mut cfg, init) = stage_config(
        &a.base.from,
        Stage::Completion,
        a.base.spec.as_deref(),
        candidate,
    )?;
    apply_overrides(&mut cfg, &a.base)?;
    cfg.tracking.release = ReleaseTime::Fixed { tau_s };
    if a.base.dry_run {
        return crate::dry_run::run(&cfg, &train::load_reference(&cfg)?).map(|_| ChainReport {
            tau_star_s: tau_s,
            pool: 0,
            pool_attempts: 0,
            unified: [0.0; 2],
            chained: [0.0; 2],
            jerk: compare_jerk(&[], &[], tau_s, g1_model::CONTROL_DT_S),
        });
    }
    let tracker = Policy::load(
        &RunDir {
            path: a.base.from.clone(),
        }
        .latest_checkpoint()
        .context("tracker checkpoint")?,
    )?;
    let run = RunDir {
        path: a.base.out.join("completion"),
    };
    // How many tracker episodes the pool came from, kept beside the run for a resumed chain.
    let pool_file = a.base.out.join("pool.json");
    let pool = if run.resume().is_file() {
        let attempts = std::fs::read_to_string(&pool_file)
            .ok()
            .and_then(|t| serde_json::from_str::<[usize; 2]>(&t).ok())
            .map_or(0, |[_, attempts]| attempts);
        (Vec::new(), attempts)
    } else {
        let target = a.pool.unwrap_or(cfg.n_envs * 4);
        println!(
            "tracc chain: collecting {target} start states from the tracker at τ* = {tau_s:.3} s"
        );
        let (p, attempts) = collect_pool(&tracker, &cfg, tau_s, target)?;
        if p.is_empty() {
            bail!(
                "the tracker {} reaches τ* = {tau_s:.3} s in none of {attempts} episodes: no start states for the completion policy",
                a.base.from.display()
            );
        }
        println!("  {} of {attempts} tracker episodes reached τ*", p.len());
        std::fs::create_dir_all(&a.base.out)?;
        policy_export::write_atomically(
            &pool_file,
            serde_json::to_string(&[p.len(), attempts])?.as_bytes(),
        )?;
        (p, attempts)
    };
    let (pool_len, attempts) = (pool.0.len(), pool.1);
    let b = stages::bar(cfg.iterations);
    let mut t = train::run_stage_from(&run, cfg.clone(), Some(init), pool.0, |m, c| {
        b.set_length(c.iterations as u64);
        b.set_position(m.iteration as u64);
        b.set_message(format!(
            "reward {:.3} success {:.2} fall {:.2}",
            m.mean_reward, m.success_rate, m.fall_rate
        ));
    })?;
    b.finish_and_clear();
    let pool_len = if pool_len == 0 {
        t.env_mut().start_pool().len()
    } else {
        pool_len
    };
    drop(t);
    let completion = Policy::load(&run.latest_checkpoint().context("completion checkpoint")?)?;
    // Both from the first frame, released at τ*: the tracker's config (reference followed
    // before τ*) for the chain, the unified run's for the unified policy.
    let tracker_cfg = stages::read_config(&a.base.from)?;
    let mut chain_cfg = cfg.clone();
    chain_cfg.tracking.reward = trainer::env::RewardMode::Tracking;
    chain_cfg.tracking.tilt_rule = tracker_cfg.tracking.tilt_rule;
    let (tracker_p, completion_p) = (
        EvalPolicy::Net(Box::new(tracker)),
        EvalPolicy::Net(Box::new(completion)),
    );
    let (chained_r, chained_q, _) = stages::evaluate_with(
        &EvalRun {
            policy: &tracker_p,
            after: Some((&completion_p, tau_s)),
            record_q: true,
            record_rollout: false,
        },
        &chain_cfg,
        a.episodes,
        "chained",
        Some(tau_s),
    )?;
    let u_cfg = unified_cfg.unwrap_or_else(|| chain_cfg.clone());
    let unified_p = EvalPolicy::Net(Box::new(unified_ck));
    let (unified_r, unified_q, _) = stages::evaluate_with(
        &EvalRun {
            policy: &unified_p,
            after: None,
            record_q: true,
            record_rollout: false,
        },
        &u_cfg,
        a.episodes,
        "unified",
        Some(tau_s),
    )?;
    let jerk = compare_jerk(&unified_q, &chained_q, tau_s, g1_model::CONTROL_DT_S);
    let report = ChainReport {
        tau_star_s: tau_s,
        pool: pool_len,
        pool_attempts: attempts,
        unified: [unified_r.success_rate, unified_r.survival_rate],
        chained: [chained_r.success_rate, chained_r.survival_rate],
        jerk,
    };
    print_chain(&report);
    write_chain(&report, &a.base.out)?;
    Ok(report)
}

/// Print the chaining comparison.
pub fn print_chain(r: &ChainReport) {
    let j = &r.jerk;
    println!(
        "  released at τ* = {:.3} s      success  survival  jerk before  jerk after (normalised)",
        r.tau_star_s
    );
    for (name, sr, ba) in [
        ("unified", r.unified, j.unified_before_after),
        ("two-policy chaining", r.chained, j.chained_before_after),
    ] {
        println!(
            "  {:<28} {:>6.1}% {:>8.1}%  {:>11.3}  {:>10.3}",
            name,
            100.0 * sr[0],
            100.0 * sr[1],
            ba[0],
            ba[1]
        );
    }
    println!(
        "  jerk after the release: chaining / unified = {:.2} (normaliser {:.1} rad/s³)",
        j.ratio_after, j.scale_rad_s3
    );
}

/// Write `chain.json` and `jerk.png` (the method's Fig. 6).
pub fn write_chain(r: &ChainReport, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out)?;
    policy_export::write_atomically(
        &out.join("chain.json"),
        serde_json::to_string_pretty(r)?.as_bytes(),
    )?;
    let j = &r.jerk;
    let series = |name: &str, v: &[f64], color| plot::Series {
        name: name.into(),
        points: j.t_rel_s.iter().copied().zip(v.iter().copied()).collect(),
        color,
    };
    plot::annotated_charts(
        &out.join("jerk.png"),
        &[plot::AnnotatedChart {
            chart: plot::Chart {
                title: format!(
                    "normalised joint jerk aligned at tau* = {:.2} s",
                    r.tau_star_s
                ),
                x_label: "t - tau* (s)".into(),
                y_label: "normalised jerk".into(),
                series: vec![
                    series("unified", &j.unified, [40, 110, 200]),
                    series("two-policy chaining", &j.chained, [200, 60, 40]),
                ],
            },
            bands: Vec::new(),
            vlines: vec![plot::VLine {
                x: 0.0,
                color: [80, 80, 80],
                dashed: true,
                label: "release".into(),
            }],
            y_range: Some((0.0, 1.0)),
            markers: false,
        }],
        1,
    )?;
    println!("  wrote {}/chain.json and jerk.png", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(name: &str, success: f64, survival: f64) -> CandidateScore {
        CandidateScore {
            name: name.into(),
            run: PathBuf::new(),
            success_rate: success,
            survival_rate: survival,
            task_return: 0.0,
        }
    }

    fn args(start: Option<ResetMode>, max_action_std: Option<f64>) -> FromArgs {
        FromArgs {
            from: PathBuf::from("runs/x-start"),
            spec: None,
            out: PathBuf::from("runs/x"),
            iterations: None,
            device: None,
            dry_run: false,
            start,
            max_action_std,
            learning_rate: None,
            target_kl: None,
            critic_warmup: None,
        }
    }

    /// A tiny kick unified stage's preset configuration (nothing read).
    fn tiny_unified() -> TrainConfig {
        TrainConfig::preset(
            train::Preset::Tiny,
            Stage::Unified,
            g1_model::mjcf::Task::KickTarget,
            Path::new("runs/x.ref"),
        )
    }

    #[test]
    fn small_completion_stages_take_the_measured_settings_and_the_others_keep_the_trackers() {
        let reference = Path::new("runs/x.ref");
        let task = g1_model::mjcf::Task::KickTarget;
        for stage in [
            Stage::SelectReward,
            Stage::Unified,
            Stage::TaskOnly,
            Stage::Completion,
        ] {
            let mut cfg = TrainConfig::preset(train::Preset::Small, stage, task, reference);
            let before = cfg.clone();
            completion_recipe(train::Preset::Small, &mut cfg);
            assert_eq!(cfg.ppo.learning_rate, 1e-4, "{stage:?}");
            assert!(cfg.ppo.schedule == LrSchedule::rsl_rl(0.01));
            assert_eq!(cfg.ppo.max_action_std, Some(0.5));
            let warmup = cfg.ppo.critic_warmup_iterations;
            assert!(
                warmup > 0 && warmup <= cfg.iterations / 10,
                "{stage:?}: {warmup}"
            );
            cfg.ppo.validate().unwrap();
            if stage == Stage::Completion {
                assert_eq!(cfg.tracking.reset, ResetMode::StatePool, "chaining's pool");
            } else {
                assert_eq!(cfg.tracking.reset, ResetMode::ReferenceStateInit);
            }
            for preset in [train::Preset::SmallMethod, train::Preset::Paper] {
                let mut other = before.clone();
                completion_recipe(preset, &mut other);
                assert_eq!(other, before, "{preset:?} keeps the tracker's settings");
            }
        }
        // A shortened stage keeps its warm-up within a tenth of it.
        let mut cfg = TrainConfig::preset(train::Preset::Small, Stage::Unified, task, reference);
        completion_recipe(train::Preset::Small, &mut cfg);
        assert_eq!(cfg.ppo.critic_warmup_iterations, SMALL_CRITIC_WARMUP);
        let mut a = args(None, None);
        a.iterations = Some(35);
        apply_overrides(&mut cfg, &a).unwrap();
        assert_eq!(cfg.ppo.critic_warmup_iterations, 3);
    }

    #[test]
    fn a_stage_takes_its_rate_kl_target_and_critic_warm_up_from_the_flags() {
        let mut cfg = tiny_unified();
        let (lr, schedule) = (cfg.ppo.learning_rate, cfg.ppo.schedule);
        apply_overrides(&mut cfg, &args(None, None)).unwrap();
        assert_eq!(cfg.ppo.learning_rate, lr);
        assert_eq!(cfg.ppo.schedule, schedule);
        assert_eq!(cfg.ppo.critic_warmup_iterations, 0, "the method's: none");
        let mut a = args(None, None);
        a.learning_rate = Some(1e-4);
        a.target_kl = Some(0.01);
        a.iterations = Some(10);
        a.critic_warmup = Some(3);
        let mut cfg = tiny_unified();
        apply_overrides(&mut cfg, &a).unwrap();
        assert_eq!(cfg.ppo.learning_rate, 1e-4);
        assert_eq!(
            cfg.ppo.schedule,
            LrSchedule::AdaptiveKl {
                target_kl: 0.01,
                min_lr: 1e-5,
                max_lr: 1e-2
            }
        );
        assert_eq!(cfg.ppo.critic_warmup_iterations, 3);
        cfg.ppo.validate().unwrap();
        // A warm-up as long as the stage would never train the actor; a starting rate outside
        // the adaptive range could not be adapted.
        let mut a = args(None, None);
        a.iterations = Some(4);
        a.critic_warmup = Some(4);
        let e = apply_overrides(&mut tiny_unified(), &a)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--critic-warmup 4") && e.contains("4 iterations"),
            "{e}"
        );
        a.critic_warmup = Some(3);
        apply_overrides(&mut tiny_unified(), &a).unwrap();
        let mut a = args(None, None);
        a.learning_rate = Some(0.5);
        a.target_kl = Some(0.01);
        let e = apply_overrides(&mut tiny_unified(), &a)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--target-kl") && e.contains("0.5"), "{e}");
    }

    #[test]
    fn a_stage_takes_its_start_and_std_bound_from_the_flags_and_refuses_a_state_pool() {
        let mut cfg = tiny_unified();
        apply_overrides(&mut cfg, &args(None, None)).unwrap();
        assert_eq!(
            cfg.tracking.reset,
            ResetMode::FirstFrame,
            "the method's start"
        );
        assert_eq!(cfg.ppo.max_action_std, None);
        let mut cfg = tiny_unified();
        apply_overrides(
            &mut cfg,
            &args(Some(ResetMode::ReferenceStateInit), Some(0.5)),
        )
        .unwrap();
        assert_eq!(cfg.tracking.reset, ResetMode::ReferenceStateInit);
        assert_eq!(cfg.ppo.max_action_std, Some(0.5));
        let mut cfg = tiny_unified();
        assert!(apply_overrides(&mut cfg, &args(Some(ResetMode::StatePool), None)).is_err());
        let mut chain = TrainConfig::preset(
            train::Preset::Tiny,
            Stage::Completion,
            g1_model::mjcf::Task::KickTarget,
            Path::new("runs/x.ref"),
        );
        let err = apply_overrides(&mut chain, &args(Some(ResetMode::FirstFrame), None));
        assert!(err.is_err(), "chain starts from its pool only");
        assert_eq!(chain.tracking.reset, ResetMode::StatePool);
    }

    #[test]
    fn selection_keeps_the_highest_success_then_survival_then_the_first() {
        let s = [
            score("a", 0.25, 1.0),
            score("b", 0.5, 0.5),
            score("c", 0.5, 0.75),
        ];
        assert_eq!(pick_best(&s), Some(2));
        let tie = [score("a", 0.0, 0.5), score("b", 0.0, 0.5)];
        assert_eq!(pick_best(&tie), Some(0));
        let first_best = [score("a", 1.0, 0.0), score("b", 0.75, 1.0)];
        assert_eq!(pick_best(&first_best), Some(0));
        assert_eq!(pick_best(&[]), None);
    }

    fn pt(tau_s: f64, success: f64, survival: f64) -> SweepPoint {
        SweepPoint {
            tau_s,
            success_rate: success,
            survival_rate: survival,
            reached_tau_rate: 1.0,
        }
    }

    #[test]
    fn tau_star_is_the_latest_release_with_the_best_success() {
        // A constructed curve like the method's Fig. 3: success rises, plateaus, collapses.
        let curve = [
            pt(1.0, 0.1, 1.0),
            pt(2.0, 0.6, 1.0),
            pt(3.0, 0.8, 1.0),
            pt(4.0, 0.8, 0.9),
            pt(5.0, 0.8, 0.9),
            pt(6.0, 0.2, 0.5),
        ];
        // The best success 0.8 at 3, 4 and 5 s; survival breaks the tie towards 3 s first.
        assert_eq!(tau_star(&curve), Some(3.0));
        let plateau = [
            pt(1.0, 0.5, 1.0),
            pt(2.0, 0.9, 1.0),
            pt(3.0, 0.9, 1.0),
            pt(4.0, 0.1, 1.0),
        ];
        assert_eq!(tau_star(&plateau), Some(3.0));
        // No success anywhere: the latest best-surviving release.
        let none = [pt(1.0, 0.0, 1.0), pt(2.0, 0.0, 1.0), pt(3.0, 0.0, 0.5)];
        assert_eq!(tau_star(&none), Some(2.0));
        // Neither success nor survival: the latest release the policy reaches most often.
        let reach = |tau_s, r| SweepPoint {
            reached_tau_rate: r,
            ..pt(tau_s, 0.0, 0.0)
        };
        let falls = [
            reach(0.5, 1.0),
            reach(1.0, 1.0),
            reach(1.5, 0.75),
            reach(4.0, 0.0),
        ];
        assert_eq!(tau_star(&falls), Some(1.0));
        assert_eq!(tau_star(&[]), None);
    }

    #[test]
    fn the_sweep_grid_covers_the_clip_and_the_window() {
        let g = sweep_grid(6.0, 6, [2.5, 2.8]);
        assert_eq!(g, vec![1.0, 2.0, 2.5, 2.8, 3.0, 4.0, 5.0, 6.0]);
        let g = sweep_grid(6.0, 3, [2.0, 4.0]);
        assert_eq!(g, vec![2.0, 4.0, 6.0]);
    }

    #[test]
    fn jerk_of_a_cubic_is_its_constant_third_derivative_and_normalises_to_one_at_the_peak() {
        let dt = 1.0 / 30.0;
        // q(t) = t³ on every joint: jerk 6 rad/s³ on every joint, so RMS 6.
        let cubic: QTrace = (0..60)
            .map(|k| [((k + 1) as f64 * dt).powi(3); g1_model::NUM_JOINTS])
            .collect();
        let j = jerk_rms(&cubic, dt);
        assert!(j[..3].iter().all(|x| *x == 0.0));
        assert!(
            j[3..].iter().all(|x| (x - 6.0).abs() < 1e-6),
            "{:?}",
            &j[3..6]
        );
        // A smooth trajectory against one with a step at the release: the step's jerk is the
        // peak (1.0 after normalisation), the smooth one is far below it.
        let tau = 1.0;
        let smooth: QTrace = (0..60)
            .map(|k| [0.1 * ((k + 1) as f64 * dt).sin(); g1_model::NUM_JOINTS])
            .collect();
        let mut stepped = smooth.clone();
        for q in stepped.iter_mut().skip(30) {
            q.iter_mut().for_each(|x| *x += 0.05);
        }
        let c = compare_jerk(&[smooth], &[stepped], tau, dt);
        let peak = c.chained.iter().copied().fold(0.0, f64::max);
        assert!((peak - 1.0).abs() < 1e-12);
        assert!(c.unified.iter().all(|x| *x < 0.01));
        assert!(c.chained_before_after[1] > 10.0 * c.unified_before_after[1]);
        assert!(c.ratio_after > 10.0);
        assert!(c.t_rel_s.iter().all(|t| t.abs() <= 1.0 + 1e-9));
    }
}
