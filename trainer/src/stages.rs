//! The `track`, `finetune-start`, `eval` and `bench-train` commands.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use g1_model::contract::ACTION_DIM;
use g1_model::mjcf::Task;
use serde::Serialize;
use tch::Tensor;
use trainer::env::{ResetMode, TERMS, TrackingEnv};
use trainer::policy::Policy;
use trainer::train::{self, Preset, RunDir, Stage, TrainConfig};

/// Arguments of `trainer track`.
#[derive(clap::Args, Debug, Clone)]
pub struct TrackArgs {
    /// Task scene.
    #[arg(long)]
    pub task: Task,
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
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Override the preset's number of worlds.
    #[arg(long)]
    pub envs: Option<usize>,
    /// Physics threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed (default 0, or the `--config` file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// A complete stage configuration (JSON, e.g. an edited `config.json` of another run):
    /// replaces the preset; `--reference`, `--task` and the overrides above still apply.
    #[arg(long)]
    pub config: Option<PathBuf>,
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
    #[arg(long)]
    pub iterations: Option<usize>,
}

/// Arguments of `trainer eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// Policy checkpoint (`runs/x/checkpoints/iter_N.safetensors`), or `untrained:SEED` for a
    /// freshly initialised policy of the run's network.
    pub checkpoint: String,
    /// Episodes (from the first frame, small seeded joint noise; deterministic actions).
    #[arg(long, default_value_t = 32)]
    pub episodes: usize,
    /// Reference (default: the one in the run folder's config.json).
    #[arg(long)]
    pub reference: Option<String>,
    /// Run folder whose config gives the task, reference and network (default: the
    /// checkpoint's run folder).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

fn resolve_reference(spec: &str, out: &Path) -> Result<PathBuf> {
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

fn bar(total: usize) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(total as u64);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "  {bar:30} iter {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

fn run(run_dir: &Path, cfg: TrainConfig, init: Option<Policy>) -> Result<()> {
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

/// `trainer track`.
pub fn track(a: &TrackArgs) -> Result<()> {
    let reference = resolve_reference(&a.reference, &a.out)?;
    let mut cfg = match &a.config {
        Some(p) => {
            let mut c = read_config_file(p)?;
            c.task = a.task.name().into();
            c.reference = reference.clone();
            c
        }
        None => TrainConfig::preset(a.preset, Stage::Track, a.task, &reference),
    };
    if let Some(n) = a.iterations {
        cfg.iterations = n;
    }
    if let Some(n) = a.envs {
        cfg.n_envs = n;
    }
    if let Some(n) = a.threads {
        cfg.threads = n;
    }
    if let Some(seed) = a.seed {
        cfg.seed = seed;
    } else if a.config.is_none() {
        cfg.seed = 0;
    }
    run(&a.out, cfg, None)
}

fn read_config_file(p: &Path) -> Result<TrainConfig> {
    let text = std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a run config", p.display()))
}

fn read_config(run: &Path) -> Result<TrainConfig> {
    read_config_file(&run.join("config.json"))
}

/// `trainer finetune-start`.
pub fn finetune(a: &FinetuneArgs) -> Result<()> {
    let from = RunDir {
        path: a.from.clone(),
    };
    let prev = read_config(&a.from)?;
    let ck = from
        .latest_checkpoint()
        .with_context(|| format!("{}: no checkpoint to continue from", a.from.display()))?;
    let policy = Policy::load(&ck).with_context(|| format!("load {}", ck.display()))?;
    let mut cfg = TrainConfig::preset(
        prev.preset,
        Stage::FinetuneStart,
        prev.task()?,
        &prev.reference,
    );
    cfg.n_envs = prev.n_envs;
    cfg.threads = prev.threads;
    cfg.seed = prev.seed.wrapping_add(1);
    cfg.ppo = trainer::ppo::PpoConfig {
        learning_rate: prev.ppo.learning_rate,
        ..prev.ppo
    };
    cfg.tracking = trainer::env::TrackingConfig {
        reset: ResetMode::FirstFrame,
        ..prev.tracking
    };
    cfg.from_run = Some(a.from.clone());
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

/// The evaluation report.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// The checkpoint evaluated.
    pub checkpoint: String,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that reached the end of the reference.
    pub survival_rate: f64,
    /// Root-mean-square error per term over all steps: joint pose (rad), joint velocity
    /// (rad/s), end effectors (m), root (m, with the orientation share).
    pub rms_errors: [f64; 4],
    /// Mean per-step reward of each term.
    pub term_rewards: [f64; 4],
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Mean time at which tracking was lost (terminated episodes), s.
    pub mean_time_lost_s: Option<f64>,
    /// Earliest time tracking was lost, s.
    pub first_time_lost_s: Option<f64>,
    /// Reference duration, s.
    pub reference_duration_s: f64,
}

/// Evaluate a policy deterministically from the first frame.
pub fn evaluate(
    policy: &Policy,
    cfg: &TrainConfig,
    episodes: usize,
    label: &str,
) -> Result<EvalReport> {
    let reference = train::load_reference(cfg)?;
    let duration = reference.duration_s();
    let tracking = trainer::env::TrackingConfig {
        reset: ResetMode::FirstFrame,
        ..cfg.tracking
    };
    let n = episodes.clamp(1, 256);
    let mut env = TrackingEnv::new(
        cfg.task()?,
        reference,
        tracking,
        n,
        cfg.threads.max(1),
        12_345,
    )?;
    env.reset_all()?;
    let d = env.obs_dim();
    let mut obs = Vec::new();
    let mut finished: Vec<Option<trainer::env::Episode>> = vec![None; n];
    let mut sq = [0.0f64; 4];
    let mut rew = [0.0f64; 4];
    let mut steps = 0.0f64;
    let max_steps = (duration / g1_model::CONTROL_DT_S).ceil() as usize + 2;
    let mut done = 0;
    let mut rounds = 0;
    let mut results = Vec::new();
    while done < episodes && rounds < episodes.div_ceil(n) + 1 {
        rounds += 1;
        finished.iter_mut().for_each(|f| *f = None);
        env.reset_all()?;
        for _ in 0..max_steps {
            env.observations_into(&mut obs);
            let o = Tensor::from_slice(&obs).view([n as i64, d as i64]);
            let a = Vec::<f32>::try_from(tch::no_grad(|| policy.actor_mean(&o)).flatten(0, -1))?;
            debug_assert_eq!(a.len(), n * ACTION_DIM);
            let out = env.step(&a)?;
            for (i, f) in finished.iter().enumerate() {
                if f.is_none() {
                    for m in 0..4 {
                        sq[m] += out.errors[i][m];
                        rew[m] += out.terms[i][m];
                    }
                    steps += 1.0;
                }
            }
            // Episodes end in env order within a step; map them back by their flags.
            let mut ended = out.episodes.into_iter();
            for (i, f) in finished.iter_mut().enumerate() {
                if out.terminated[i] || out.truncated[i] {
                    let e = ended.next();
                    if f.is_none() {
                        *f = e;
                    }
                }
            }
            if finished.iter().all(Option::is_some) {
                break;
            }
        }
        for e in finished.iter().flatten() {
            if done < episodes {
                results.push(*e);
                done += 1;
            }
        }
    }
    let count = results.len().max(1) as f64;
    let lost: Vec<f64> = results
        .iter()
        .filter(|e| e.terminated)
        .map(|e| e.end_t_s)
        .collect();
    Ok(EvalReport {
        checkpoint: label.into(),
        episodes: results.len(),
        survival_rate: results.iter().filter(|e| !e.terminated).count() as f64 / count,
        rms_errors: sq.map(|s| (s / steps.max(1.0)).sqrt()),
        term_rewards: rew.map(|r| r / steps.max(1.0)),
        mean_return: results.iter().map(|e| e.ret).sum::<f64>() / count,
        mean_time_lost_s: (!lost.is_empty()).then(|| lost.iter().sum::<f64>() / lost.len() as f64),
        first_time_lost_s: lost.iter().copied().reduce(f64::min),
        reference_duration_s: duration,
    })
}

/// Print an evaluation report.
pub fn print_report(r: &EvalReport) {
    println!(
        "evaluation of {} ({} episodes from the first frame)",
        r.checkpoint, r.episodes
    );
    println!(
        "  survival                 {:.1} %",
        100.0 * r.survival_rate
    );
    println!("  mean return              {:.2}", r.mean_return);
    for (m, name) in TERMS.iter().enumerate() {
        println!(
            "  {:<24} rms error {:.4}, reward {:.3}",
            name, r.rms_errors[m], r.term_rewards[m]
        );
    }
    match (r.mean_time_lost_s, r.first_time_lost_s) {
        (Some(mean), Some(first)) => println!(
            "  tracking lost at         {mean:.2} s on average, first at {first:.2} s (reference {:.2} s)",
            r.reference_duration_s
        ),
        _ => println!(
            "  tracking lost            never (reference {:.2} s)",
            r.reference_duration_s
        ),
    }
}

/// `trainer eval`.
pub fn eval(a: &EvalArgs) -> Result<()> {
    let run = match (&a.run, a.checkpoint.strip_prefix("untrained:")) {
        (Some(r), _) => r.clone(),
        (None, Some(_)) => bail!("`untrained:SEED` needs --run to know the network and reference"),
        (None, None) => Path::new(&a.checkpoint)
            .parent()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .context("the checkpoint is not inside a run folder; pass --run")?,
    };
    let mut cfg = read_config(&run)?;
    if let Some(r) = &a.reference {
        cfg.reference = PathBuf::from(r);
    }
    let policy = match a.checkpoint.strip_prefix("untrained:") {
        Some(seed) => Policy::new(cfg.policy.clone(), seed.parse().context("untrained:SEED")?)?,
        None => Policy::load(Path::new(&a.checkpoint))
            .with_context(|| format!("load {}", a.checkpoint))?,
    };
    let r = evaluate(&policy, &cfg, a.episodes, &a.checkpoint)?;
    print_report(&r);
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("write {}", p.display()))?;
        println!("  wrote {}", p.display());
    }
    Ok(())
}

/// Arguments of `trainer bench-train`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// Worlds.
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// Timed iterations per configuration.
    #[arg(long, default_value_t = 3)]
    pub iterations: usize,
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
    println!(
        "{:<9} {:>13} {:>10} {:>9} {:>8} {:>8} {:>6} {:>11} {:>16}",
        "threads",
        "env steps/s",
        "collect s",
        "update s",
        "physics",
        "network",
        "glue",
        "efficiency",
        "rollout mj_step/s"
    );
    let thread_counts: Vec<usize> = if cores >= 2 { vec![1, 2] } else { vec![1] };
    for threads in thread_counts {
        let mut cfg = TrainConfig::preset(Preset::Small, Stage::Track, Task::Flat, &reference);
        cfg.n_envs = a.envs;
        cfg.threads = threads;
        cfg.torch_threads = threads;
        let reference_m = train::load_reference(&cfg)?;
        let mut t = train::Trainer::new(cfg, reference_m, None)?;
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
        let physics = physics_thread_s / threads as f64;
        let network = net_s + update;
        let glue = (total - physics - network).max(0.0);
        println!(
            "{:<9} {:>13.0} {:>10.3} {:>9.3} {:>7.0}% {:>7.0}% {:>5.0}% {:>11.2} {:>16.0}",
            threads,
            rate,
            collect,
            update,
            100.0 * physics / total,
            100.0 * network / total,
            100.0 * glue / total,
            rate * g1_model::DECIMATION as f64 / (raw_rate * threads as f64),
            (a.envs * 32 * g1_model::DECIMATION) as f64 / physics_thread_s.max(1e-9)
        );
    }
    println!(
        "efficiency = collection physics steps/s ÷ (raw mj_step rate × threads); rollout mj_step/s = physics steps per thread-second inside the rollout (falling, contact-rich worlds step slower than the standing raw case); physics = time inside mj_step (its thread-seconds ÷ threads), network = forward passes + PPO update, glue = the rest (observation assembly, rewards, resets, buffers)"
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
