//! The `track`, `finetune-start`, `eval` and `bench-train` commands.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use g1_model::mjcf::Task;
use trainer::env::{ResetMode, TERMS};
use trainer::policy::Policy;
use trainer::train::{self, Preset, RunDir, Stage, TrainConfig};

/// Arguments of `trainer track`.
#[derive(clap::Args, Debug, Clone)]
pub struct TrackArgs {
    /// Task scene (default: the spec's task).
    #[arg(long)]
    pub task: Option<Task>,
    /// Task spec: a bundled task name (`box-jump`) or a TOML file. Gives the scene's object
    /// placement, the PoNR window τ is drawn from per episode, and the reward candidate whose
    /// terms are logged.
    #[arg(long)]
    pub spec: Option<String>,
    /// Release time per episode: `never`, `fixed:S` or `uniform:MIN,MAX` (default: uniform
    /// over the spec's window, or never without a spec).
    #[arg(long)]
    pub release: Option<String>,
    /// Reference motion (tracc reference file or 36-column G1 CSV), or `crouch` for the
    /// built-in synthetic standing-to-crouch motion (2.5 s, 0.15 m).
    #[arg(long)]
    pub reference: String,
    /// Budget preset.
    #[arg(long, value_enum, default_value = "small")]
    pub preset: Preset,
    /// Run folder (resumed if it holds a resume file).
    #[arg(long)]
    pub out: PathBuf,
    /// Override the preset's iterations.
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub iterations: Option<usize>,
    /// Override the preset's number of worlds.
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub envs: Option<usize>,
    /// Threads for the physics and for libtorch (default: all cores).
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub threads: Option<usize>,
    /// Seed (default 0, or the `--config` file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// A complete stage configuration (JSON, e.g. an edited `config.json` of another run):
    /// replaces the preset; `--reference`, `--task` and the overrides above still apply.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Train on the reference's first S seconds only (written as `reference-clip.ref` into the
    /// run folder).
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub clip: Option<f64>,
    /// How episodes start (default: reference-state-init).
    #[arg(long, value_enum)]
    pub reset: Option<ResetMode>,
    /// Physics of the worlds: `training` (default), `reference` or `key=value,…`
    /// (`g1_model::mjcf::Physics::parse`).
    #[arg(long)]
    pub physics: Option<String>,
    /// Where the network runs: `cpu` or `cuda` (physics stays on the CPU threads).
    #[arg(long, value_enum)]
    pub device: Option<train::ComputeDevice>,
    /// Domain randomisation: `off` (the default, and the method's) or `robot` (friction, link
    /// masses, PD gains, motor latency and IMU noise for sim-to-real; see
    /// `trainer::domain::DomainRandomization::robot`). The later stages inherit it.
    #[arg(long, value_enum)]
    pub domain_randomization: Option<trainer::domain::DomainPreset>,
    /// Start from the latest checkpoint of this run folder (its network and normaliser; e.g.
    /// a tracker of the clip's beginning continued on the whole clip) instead of a fresh policy.
    #[arg(long)]
    pub init_from: Option<PathBuf>,
    /// Check the configuration and project its iteration time and memory on this machine from
    /// measured parts (worlds, env step, forward pass, one update minibatch); train nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// The trackers' recipe, lever by lever, on top of the preset: `all`, `none`, or a comma
    /// list (`terminations,reward,exploration,adaptive-lr,batch,start-noise,mlp,critic`), each
    /// optionally `-name` to take it out again (`all,-critic`).
    #[arg(long)]
    pub recipe: Option<String>,
    /// Stop once this many minutes of training wall time are spent (in-run evaluations
    /// excluded), even before the iterations.
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub minutes: Option<f64>,
    /// Evaluate from the first frame every N iterations into `eval.csv`/`eval.png` (0: never).
    #[arg(long)]
    pub eval_every: Option<usize>,
    /// Episodes of each in-run evaluation.
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub eval_episodes: Option<usize>,
}

/// Arguments of `trainer finetune-start`.
#[derive(clap::Args, Debug, Clone)]
pub struct FinetuneArgs {
    /// The tracker's run folder.
    #[arg(long)]
    pub from: PathBuf,
    /// Run folder of this stage (default: `<from>-start`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override the preset's iterations.
    #[arg(long, value_parser = g1_model::flags::positive_usize)]
    pub iterations: Option<usize>,
    /// Where the network runs: `cpu` or `cuda` (physics stays on the CPU threads).
    #[arg(long, value_enum)]
    pub device: Option<train::ComputeDevice>,
}

/// Arguments of `trainer eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// Policy checkpoint (`runs/x/checkpoints/iter_N.safetensors`), `untrained:SEED` for a
    /// freshly initialised policy, or `scripted:zero` (zero actions: the default pose under the
    /// motor PD), the baselines.
    pub checkpoint: String,
    /// Episodes (from the first frame, small seeded joint noise; deterministic actions).
    #[arg(long, default_value_t = 32, value_parser = g1_model::flags::positive_usize)]
    pub episodes: usize,
    /// Reference (default: the one in the run folder's config.json); `crouch` for the
    /// synthetic one.
    #[arg(long)]
    pub reference: Option<String>,
    /// Run folder whose config gives the task, reference, spec and network (default: the
    /// checkpoint's run folder, if it is in one).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Task spec (bundled name or TOML file): the scene, the success criterion's task, the
    /// candidate whose terms are reported, the time allowed after τ.
    #[arg(long)]
    pub spec: Option<String>,
    /// The spec's candidate to report (name or index; default its first).
    #[arg(long)]
    pub candidate: Option<String>,
    /// Release time τ, s (default: the middle of the spec's window; without a spec the
    /// reference is followed to its end). Episodes last τ + completion + the success hold.
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::non_negative_s)]
    pub tau: Option<f64>,
    /// Task, without a run folder or spec.
    #[arg(long)]
    pub task: Option<Task>,
    /// Network of `untrained:SEED` without a run folder.
    #[arg(long, value_enum, default_value = "small")]
    pub preset: Preset,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Evaluate under this physics instead of the run's (`reference` checks a policy trained
    /// under the faster training physics in the runtime's world).
    #[arg(long)]
    pub physics: Option<String>,
    /// Where the network runs: `cpu` or `cuda` (physics stays on the CPU threads).
    #[arg(long, value_enum)]
    pub device: Option<train::ComputeDevice>,
    /// Also write episode 0 as a self-contained interactive 3-D player (HTML) here.
    #[arg(long, value_name = "FILE")]
    pub html: Option<PathBuf>,
}

pub(crate) fn resolve_reference(spec: &str, out: &Path) -> Result<PathBuf> {
    if spec == "crouch" {
        std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
        let p = out.join("crouch.ref");
        motion::synthetic::crouch(2.5, 0.15, 30.0)?.save(&p)?;
        return Ok(p);
    }
    let p = PathBuf::from(spec);
    if !p.is_file() {
        bail!("{spec}: no such reference file");
    }
    Ok(std::fs::canonicalize(&p).unwrap_or(p))
}

pub(crate) fn bar(total: usize) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(total as u64);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "  {bar:30} iter {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

pub(crate) fn run(run_dir: &Path, cfg: TrainConfig, init: Option<Policy>) -> Result<()> {
    let run = RunDir {
        path: run_dir.to_path_buf(),
    };
    let resuming = run.resume().is_file();
    println!(
        "tracc {:?}: {} worlds × {} steps, {} iterations, {} physics threads, run folder {}{}",
        cfg.stage,
        cfg.n_envs,
        cfg.rollout_steps,
        cfg.iterations,
        cfg.threads,
        run_dir.display(),
        if resuming { " (resuming)" } else { "" }
    );
    let b = bar(cfg.iterations);
    let t = train::run_stage(&run, cfg, init, |m, cfg| {
        b.set_length(cfg.iterations as u64);
        b.set_position(m.iteration as u64);
        b.set_message(format!(
            "reward {:.3} len {:.0} fall {:.2} {:.0} steps/s",
            m.mean_reward, m.episode_length, m.fall_rate, m.env_steps_per_s
        ));
    })?;
    b.finish_and_clear();
    if let Some(m) = t.metrics().last() {
        println!(
            "  done: iteration {}, mean reward {:.3}, episode length {:.1}, fall rate {:.2}, {:.0} env steps/s",
            m.iteration, m.mean_reward, m.episode_length, m.fall_rate, m.env_steps_per_s
        );
    }
    println!(
        "  wrote {}, {}, {} and checkpoints/",
        run.config().display(),
        run.metrics().display(),
        run.curves().display()
    );
    Ok(())
}

/// The spec of `--spec`, checked against the reference it will be used with.
fn load_spec(arg: &str, reference: &motion::Reference) -> Result<task::TaskSpec> {
    let spec = task::TaskSpec::resolve(arg)?;
    spec.validate_for_clip(reference.duration_s())?;
    Ok(spec)
}

/// The task: `--task`, the spec's, or an error when they disagree or neither is given.
fn pick_task(task: Option<Task>, spec: Option<&task::TaskSpec>) -> Result<Task> {
    match (task, spec) {
        (Some(t), Some(s)) if t != s.task() => {
            bail!(
                "--task {t} disagrees with the spec {} ({})",
                s.source_name,
                s.task
            )
        }
        (Some(t), _) => Ok(t),
        (None, Some(s)) => Ok(s.task()),
        (None, None) => bail!("--task or --spec is required"),
    }
}

/// `trainer track`.
pub fn track(a: &TrackArgs) -> Result<()> {
    let mut reference = resolve_reference(&a.reference, &a.out)?;
    let mut reference_m = train::read_reference(&reference)?;
    if let Some(clip_s) = a.clip {
        let frames = (clip_s * reference_m.fps).round() as usize + 1;
        if clip_s.is_nan() || clip_s <= 0.0 || frames < 2 || frames > reference_m.frames.len() {
            bail!(
                "--clip {clip_s}: the reference {} has {:.2} s",
                reference.display(),
                reference_m.duration_s()
            );
        }
        reference_m.frames.truncate(frames);
        reference_m.source = format!("{} (first {clip_s} s)", reference_m.source);
        std::fs::create_dir_all(&a.out).with_context(|| format!("create {}", a.out.display()))?;
        let p = a.out.join("reference-clip.ref");
        reference_m.save(&p)?;
        reference = std::fs::canonicalize(&p).unwrap_or(p);
    }
    let spec = a
        .spec
        .as_deref()
        .map(|s| load_spec(s, &reference_m))
        .transpose()?;
    let task = pick_task(a.task, spec.as_ref())?;
    let mut cfg = match &a.config {
        Some(p) => {
            let mut c = read_config_file(p)?;
            c.task = task.name().into();
            c.reference = reference.clone();
            c
        }
        None => TrainConfig::preset(a.preset, Stage::Track, task, &reference),
    };
    if let Some(spec) = spec {
        cfg = cfg.with_spec(spec);
    }
    if let Some(r) = &a.recipe {
        for lever in train::Lever::parse_list(r).map_err(|e| anyhow::anyhow!("--recipe: {e}"))? {
            lever.apply(&mut cfg);
        }
    }
    if let Some(m) = a.minutes {
        cfg.max_wall_s = Some(60.0 * m);
    }
    if let Some(n) = a.eval_every {
        cfg.eval_every = n;
    }
    if let Some(n) = a.eval_episodes {
        cfg.eval_episodes = n;
    }
    if let Some(r) = &a.release {
        cfg.tracking.release =
            trainer::env::ReleaseTime::parse(r).map_err(|e| anyhow::anyhow!("--release {e}"))?;
    }
    if let Some(n) = a.iterations {
        cfg.iterations = n;
    }
    if let Some(r) = a.reset {
        cfg.tracking.reset = r;
    }
    if let Some(d) = a.device {
        cfg.device = d;
    }
    if let Some(p) = &a.physics {
        cfg.tracking.physics = g1_model::mjcf::Physics::parse(p).map_err(anyhow::Error::msg)?;
    }
    if let Some(d) = a.domain_randomization {
        cfg.tracking.domain_randomization = d.settings();
    }
    if let Some(n) = a.envs {
        cfg.n_envs = n;
    }
    if let Some(n) = a.threads {
        // The run's cores: physics and libtorch alike (libtorch's pool spins when it shares
        // cores, so two runs side by side each get their own).
        cfg.threads = n;
        cfg.torch_threads = n;
    }
    if let Some(seed) = a.seed {
        cfg.seed = seed;
    } else if a.config.is_none() {
        cfg.seed = 0;
    }
    if a.dry_run {
        return crate::dry_run::run(&cfg, &reference_m).map(|_| ());
    }
    let init = match &a.init_from {
        None => None,
        Some(from) => {
            let ck = RunDir { path: from.clone() }
                .policy_checkpoint()
                .with_context(|| format!("{}: no checkpoint to start from", from.display()))?;
            let policy = Policy::load(&ck).with_context(|| format!("load {}", ck.display()))?;
            if policy.config != cfg.policy {
                bail!(
                    "--init-from {}: its network ({} task, {} observations) is not this run's ({} task, {} observations)",
                    ck.display(),
                    policy.config.task,
                    policy.config.obs_dim(),
                    cfg.policy.task,
                    cfg.policy.obs_dim()
                );
            }
            println!("tracc track: starting from {}", ck.display());
            Some(policy)
        }
    };
    run(&a.out, cfg, init)
}

/// A run config from a file, parsed and checked field by field (the reference's duration is
/// checked again when the run starts); errors name the file and the field.
fn read_config_file(p: &Path) -> Result<TrainConfig> {
    let text = std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
    let cfg: TrainConfig = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a run config", p.display()))?;
    cfg.validate(f64::INFINITY)
        .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    Ok(cfg)
}

pub(crate) fn read_config(run: &Path) -> Result<TrainConfig> {
    read_config_file(&run.join("config.json"))
}

/// `trainer finetune-start`.
pub fn finetune(a: &FinetuneArgs) -> Result<()> {
    let from = RunDir {
        path: a.from.clone(),
    };
    let prev = read_config(&a.from)?;
    let ck = from
        .policy_checkpoint()
        .with_context(|| format!("{}: no checkpoint to continue from", a.from.display()))?;
    let policy = Policy::load(&ck).with_context(|| format!("load {}", ck.display()))?;
    let mut cfg = TrainConfig::preset(
        prev.preset,
        Stage::FinetuneStart,
        prev.task()?,
        &prev.reference,
    );
    cfg.n_envs = prev.n_envs;
    cfg.policy = prev.policy.clone();
    cfg.rollout_steps = prev.rollout_steps;
    cfg.eval_every = prev.eval_every;
    cfg.eval_episodes = prev.eval_episodes;
    cfg.threads = prev.threads;
    cfg.seed = prev.seed.wrapping_add(1);
    cfg.ppo = trainer::ppo::PpoConfig {
        learning_rate: prev.ppo.learning_rate,
        ..prev.ppo
    };
    cfg.tracking = trainer::env::TrackingConfig {
        reset: ResetMode::FirstFrame,
        // From the first frame over the whole reference: the tracker's curriculum is over.
        horizon_s: None,
        ..prev.tracking
    };
    cfg.spec = prev.spec.clone();
    cfg.candidate = prev.candidate.clone();
    cfg.from_run = Some(a.from.clone());
    cfg.device = a.device.unwrap_or(prev.device);
    if let Some(n) = a.iterations {
        cfg.iterations = n;
    }
    println!("tracc finetune-start: continuing {}", ck.display());
    let out = a.out.clone().unwrap_or_else(|| {
        let mut s = a.from.as_os_str().to_owned();
        s.push("-start");
        PathBuf::from(s)
    });
    run(&out, cfg, Some(policy))
}

pub use trainer::evaluate::{EvalPolicy, EvalReport, EvalRun, QTrace, evaluate, evaluate_with};

/// Print an evaluation report.
pub fn print_report(r: &EvalReport) {
    let released = match r.tau_s {
        Some(t) => format!("released at τ = {t:.3} s, horizon {:.2} s", r.horizon_s),
        None => format!("never released, horizon {:.2} s", r.horizon_s),
    };
    println!(
        "evaluation of {} on {} ({} episodes from the first frame, {released}; physics {})",
        r.checkpoint, r.task, r.episodes, r.physics
    );
    println!(
        "  survival                 {:.1} %",
        100.0 * r.survival_rate
    );
    println!("  success                  {:.1} %", 100.0 * r.success_rate);
    for (name, rate) in &r.events {
        println!("  event {:<18} {:.1} % of episodes", name, 100.0 * rate);
    }
    if let Some(c) = &r.candidate {
        println!(
            "  task reward ({c})  {:.4} per step, return {:.2}",
            r.task_reward, r.task_return
        );
        for t in &r.task_terms {
            println!(
                "    {:<28} weight {:>6.2}  mean {:.4}",
                t.name, t.weight, t.mean
            );
        }
    }
    println!("  tracking return          {:.2}", r.mean_return);
    for (m, name) in TERMS.iter().enumerate() {
        println!(
            "  {:<24} rms error {:.4}, reward {:.3} (before τ)",
            name, r.rms_errors[m], r.term_rewards[m]
        );
    }
    match (r.mean_time_lost_s, r.first_time_lost_s) {
        (Some(mean), Some(first)) => println!(
            "  terminated at            {mean:.2} s on average, first at {first:.2} s (reference {:.2} s)",
            r.reference_duration_s
        ),
        _ => println!(
            "  terminated               never (reference {:.2} s)",
            r.reference_duration_s
        ),
    }
    for t in &r.terminations {
        println!(
            "    by {:<22} {:>4} episodes, at {:.2} s on average, first at {:.2} s",
            t.rule, t.episodes, t.mean_s, t.first_s
        );
    }
}

/// The run folder of a checkpoint, if it is in one: `runs/x` for
/// `runs/x/checkpoints/iter_N.safetensors` and for `runs/x/best.safetensors`.
pub(crate) fn run_of(checkpoint: &Path) -> Option<PathBuf> {
    // `run/checkpoints/iter_N.safetensors`, or a policy kept in the run folder itself
    // (`run/best.safetensors`, `run/resume.safetensors`).
    let parent = checkpoint.parent()?;
    let run = if parent.file_name() == Some(std::ffi::OsStr::new("checkpoints")) {
        parent.parent()?
    } else {
        parent
    };
    Some(run.to_path_buf()).filter(|r| r.join("config.json").is_file())
}

/// What `trainer eval` (and `trainer render` of a checkpoint) evaluates: the policy, the
/// configuration and the release time, from the arguments.
pub(crate) struct EvalSetup {
    /// The policy.
    pub policy: EvalPolicy,
    /// The run's configuration with the arguments applied.
    pub cfg: TrainConfig,
    /// Release time, s (`None`: never released).
    pub tau_s: Option<f64>,
    /// Where a scratch reference (`crouch`) was written: remove it once evaluated.
    pub scratch: PathBuf,
}

/// `trainer eval`.
pub fn eval(a: &EvalArgs) -> Result<()> {
    let EvalSetup {
        policy,
        cfg,
        tau_s,
        scratch,
    } = eval_setup(a)?;
    let evaluated = evaluate_with(
        &EvalRun {
            policy: &policy,
            after: None,
            record_q: false,
            record_rollout: a.html.is_some(),
        },
        &cfg,
        a.episodes,
        &a.checkpoint,
        tau_s,
    );
    let _ = std::fs::remove_dir_all(&scratch);
    let (r, _, rollout) = evaluated?;
    print_report(&r);
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("write {}", p.display()))?;
        println!("  wrote {}", p.display());
    }
    if let (Some(p), Some(rollout)) = (&a.html, rollout) {
        crate::show::write_player(
            p,
            &[rollout],
            &format!("tracc: evaluation of {}", a.checkpoint),
        )?;
    }
    Ok(())
}

/// The evaluation the arguments describe.
pub(crate) fn eval_setup(a: &EvalArgs) -> Result<EvalSetup> {
    let scripted = a.checkpoint.strip_prefix("scripted:");
    let untrained = a.checkpoint.strip_prefix("untrained:");
    let run = a.run.clone().or_else(|| {
        (scripted.is_none() && untrained.is_none())
            .then(|| run_of(Path::new(&a.checkpoint)))
            .flatten()
    });
    let scratch = std::env::temp_dir().join(format!("tracc-eval-{}", std::process::id()));
    let spec = a.spec.as_deref().map(task::TaskSpec::resolve).transpose()?;
    let mut cfg = match &run {
        Some(r) => read_config(r)?,
        None => {
            let reference = a.reference.as_deref().context(
                "without a run folder, --reference (and --spec or --task) say what to evaluate on",
            )?;
            let reference = resolve_reference(reference, &scratch)?;
            let task = pick_task(a.task, spec.as_ref())?;
            TrainConfig::preset(a.preset, Stage::Track, task, &reference)
        }
    };
    if let (Some(r), Some(_)) = (&a.reference, &run) {
        cfg.reference = resolve_reference(r, &scratch)?;
    }
    if let Some(p) = &a.physics {
        cfg.tracking.physics = g1_model::mjcf::Physics::parse(p).map_err(anyhow::Error::msg)?;
    }
    // `trainer eval` follows the whole reference, whatever horizon a clip curriculum had
    // reached when the run folder was written.
    cfg.tracking.horizon_s = None;
    let reference = train::load_reference(&cfg)?;
    if let Some(spec) = spec {
        if spec.task() != cfg.task()? {
            bail!(
                "the spec {} is for {}, the run for {}",
                spec.source_name,
                spec.task,
                cfg.task
            );
        }
        cfg.spec = Some(spec);
    }
    if let Some(spec) = &cfg.spec {
        spec.validate_for_clip(reference.duration_s())?;
    }
    if let Some(c) = &a.candidate {
        cfg.candidate = Some(c.clone());
    }
    let tau = a.tau.or_else(|| {
        cfg.spec
            .as_ref()
            .map(|s| 0.5 * (s.ponr_window_s[0] + s.ponr_window_s[1]))
    });
    if let Some(t) = tau
        && !(t.is_finite() && t > 0.0)
    {
        bail!("--tau {t}: must be a positive time");
    }
    let mut policy = match (scripted, untrained) {
        (Some("zero"), _) => EvalPolicy::Zero,
        (Some("reference"), _) => EvalPolicy::Reference(
            g1_model::contract::Layout::with_reference(cfg.task()?, cfg.tracking.reference_block),
        ),
        (Some(other), _) => bail!("unknown scripted policy `{other}` (known: zero, reference)"),
        (None, Some(seed)) => EvalPolicy::Net(Box::new(Policy::new(
            cfg.policy.clone(),
            seed.parse().context("untrained:SEED")?,
        )?)),
        (None, None) => EvalPolicy::Net(Box::new(
            Policy::load(Path::new(&a.checkpoint))
                .with_context(|| format!("load {}", a.checkpoint))?,
        )),
    };
    if let EvalPolicy::Net(p) = &policy
        && p.config.task != cfg.task
    {
        bail!(
            "{} is a {} policy; the evaluation is for {}",
            a.checkpoint,
            p.config.task,
            cfg.task
        );
    }
    if let (EvalPolicy::Net(p), Some(d)) = (&mut policy, a.device) {
        p.set_device(d.tch()?);
    }
    Ok(EvalSetup {
        policy,
        cfg,
        tau_s: tau,
        scratch,
    })
}

/// Arguments of `trainer bench-train`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// Worlds.
    #[arg(long, default_value_t = 64, value_parser = g1_model::flags::positive_usize)]
    pub envs: usize,
    /// Timed iterations per configuration.
    #[arg(long, default_value_t = 3, value_parser = g1_model::flags::positive_usize)]
    pub iterations: usize,
    /// Python interpreter with `torch==2.13.0` and numpy for the PPO-update peer (`cargo xtask
    /// bench` makes one in `.deps/peer-venv`); without it the peer column is skipped and says so.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Reference of the throughput rows (default: the synthetic crouch).
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Task scene of that reference.
    #[arg(long, default_value = "flat")]
    pub task: Task,
}

/// What the task layer adds to a physics step: the same standing world of each scene stepped
/// with and without a [`task::TaskTracker`] evaluating the spec's first candidate after every
/// step (contacts with forces, latches, hold timer, every term), one thread; both worlds stand
/// under the stiff standing gains, so they make the same contacts.
fn task_layer_cost(steps: usize) -> Result<()> {
    println!(
        "{:<12} {:>16} {:>18} {:>13}",
        "task layer", "mj_step+PD µs", "+ task layer µs", "overhead"
    );
    for task in Task::ALL.into_iter().filter(|t| *t != Task::Flat) {
        let spec = task::TaskSpec::bundled(task).context("bundled spec")?;
        let scene = spec.scene();
        let sim = g1_sim::G1Sim::from_scene(&scene, &Default::default())?;
        let state = g1_sim::RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING);
        let cmd = g1_model::motor::stand_hold(&g1_model::pose::DEFAULT_STANDING.q_rad);
        let mut plain = sim.world(&state)?;
        plain.set_command(&cmd);
        let mut world = sim.world(&state)?;
        world.set_command(&cmd);
        let mut tracker =
            task::TaskTracker::new(&scene, sim.model(), spec.candidates.first().cloned())?;
        tracker.reset(&world)?;
        // Interleaved rounds, the fastest of each kind: the least disturbed by other load.
        let (mut bare, mut with) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..5 {
            let t0 = Instant::now();
            plain.step(steps)?;
            bare = bare.min(t0.elapsed().as_secs_f64() / steps as f64);
            let t0 = Instant::now();
            world.step_observed(steps, &mut tracker)?;
            with = with.min(t0.elapsed().as_secs_f64() / steps as f64);
        }
        println!(
            "{:<12} {:>16.2} {:>18.2} {:>12.1}%",
            task.name(),
            bare * 1e6,
            with * 1e6,
            100.0 * (with - bare) / bare
        );
    }
    Ok(())
}

/// `trainer bench-train`: rollout collection at 1 and 2 threads, PPO update time, and where an
/// iteration's time goes, beside the raw `mj_step` rate.
pub fn bench(a: &BenchArgs) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("tracc-bench-train-{}", std::process::id()));
    let reference = resolve_reference("crouch", &dir)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    // Raw physics rate: the same worlds stepped with no policy or environment code.
    let sim = g1_sim::G1Sim::from_scene(&g1_model::mjcf::Scene::Flat, &Default::default())?;
    let state = g1_sim::RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING);
    let mut world = sim.world(&state)?;
    let t0 = Instant::now();
    let raw_steps = 4000;
    world.step(raw_steps)?;
    let raw_rate = raw_steps as f64 / t0.elapsed().as_secs_f64();
    println!(
        "training throughput, small network, {} worlds × 32 steps, crouch reference; raw mj_step+PD: {:.0} physics steps/s on one thread",
        a.envs, raw_rate
    );
    task_layer_cost(raw_steps / 2)?;
    println!(
        "{:<11} {:<9} {:>13} {:>10} {:>9} {:>8} {:>8} {:>6} {:>17} {:>16}",
        "physics",
        "threads",
        "env steps/s",
        "collect s",
        "update s",
        "physics",
        "network",
        "glue",
        "physics steps/s",
        "rollout mj_step/s"
    );
    let thread_counts: Vec<usize> = if cores >= 2 { vec![1, 2] } else { vec![1] };
    let reference_m = match &a.reference {
        Some(p) => train::read_reference(p)?,
        None => train::read_reference(&reference)?,
    };
    for physics in [
        g1_model::mjcf::Physics::REFERENCE,
        g1_model::mjcf::Physics::TRAINING,
    ] {
        for &threads in &thread_counts {
            let mut cfg = TrainConfig::preset(Preset::Small, Stage::Track, a.task, &reference);
            cfg.n_envs = a.envs;
            cfg.threads = threads;
            cfg.torch_threads = threads;
            cfg.tracking.physics = physics;
            let mut t = train::Trainer::new(cfg, reference_m.clone(), None)?;
            t.iterate()?; // warm-up
            let mut sums = [0.0f64; 5];
            for _ in 0..a.iterations {
                let m = t.iterate()?.clone();
                for (s, x) in sums.iter_mut().zip([
                    m.env_steps_per_s,
                    m.collect_s,
                    m.update_s,
                    m.physics_thread_s,
                    m.network_s,
                ]) {
                    *s += x;
                }
            }
            let k = a.iterations.max(1) as f64;
            let [rate, collect, update, physics_thread_s, net_s] = sums.map(|s| s / k);
            let total = collect + update;
            // Physics: thread-seconds inside mj_step spread over the pool.
            let physics_s = physics_thread_s / threads as f64;
            let network = net_s + update;
            let glue = (total - physics_s - network).max(0.0);
            let substeps = physics.substeps as f64;
            println!(
                "{:<11} {:<9} {:>13.0} {:>10.3} {:>9.3} {:>7.0}% {:>7.0}% {:>5.0}% {:>17.0} {:>16.0}",
                physics.name(),
                threads,
                rate,
                collect,
                update,
                100.0 * physics_s / total,
                100.0 * network / total,
                100.0 * glue / total,
                rate * substeps,
                (a.envs * 32) as f64 * substeps / physics_thread_s.max(1e-9)
            );
        }
    }
    println!(
        "env steps/s = collection rate (env steps ÷ collection wall time); physics steps/s = that × physics steps per env step; rollout mj_step/s = physics steps per thread-second inside the rollout (falling, contact-rich worlds step slower than a standing robot); physics = time inside mj_step (its thread-seconds ÷ threads), network = forward passes + PPO update, glue = the rest (observation assembly, rewards, resets, buffers); shares are of collection + update"
    );
    let _ = std::fs::remove_dir_all(&dir);
    crate::bench_update::update_table(a.python.as_deref(), &thread_counts)
}

#[cfg(test)]
mod tests {
    use super::run_of;

    #[test]
    fn a_checkpoint_names_its_run_folder_from_checkpoints_or_the_folder_itself() {
        let root = std::env::temp_dir().join(format!("tracc-run-of-{}", std::process::id()));
        let run = root.join("x");
        std::fs::create_dir_all(run.join("checkpoints")).unwrap();
        let iter = run.join("checkpoints/iter_000010.safetensors");
        let best = run.join("best.safetensors");
        // No config.json: not a run folder.
        assert_eq!(run_of(&iter), None);
        assert_eq!(run_of(&best), None);
        std::fs::write(run.join("config.json"), "{}").unwrap();
        // A config.json above the run folder is never taken for it.
        std::fs::write(root.join("config.json"), "{}").unwrap();
        assert_eq!(run_of(&iter), Some(run.clone()));
        assert_eq!(run_of(&best), Some(run.clone()));
        assert_eq!(run_of(&run.join("resume.safetensors")), Some(run.clone()));
        std::fs::remove_dir_all(&root).unwrap();
    }
}
