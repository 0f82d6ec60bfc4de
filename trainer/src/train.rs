//! Training stages: PPO over the batched tracking environment, with a run folder.
//!
//! A stage (`track`: the prefix tracker with reference-state init; `finetune-start`: the same
//! policy continued with resets at the first frame only) writes into its run folder:
//! `config.json` (everything needed to repeat it), `metrics.csv` (one row per iteration),
//! `curves.png`, `checkpoints/iter_NNNNNN.safetensors` (policy checkpoints that
//! `policy-export` reads) and `resume.safetensors`, the complete training state — policy,
//! normaliser, optimiser moments, every world's physics state and episode, generator
//! positions — so a killed run continues exactly where its last checkpoint left it.
//!
//! Randomness never comes from libtorch's global generator: action noise and minibatch order
//! are drawn from ChaCha/SplitMix streams keyed by (seed, iteration, step), so the same seed and
//! thread counts give bit-identical runs.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use g1_model::contract::ACTION_DIM;
use g1_model::mjcf::Task;
use motion::Reference;
use policy_export::PolicyConfig;
use policy_export::checkpoint::Checkpoint;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
pub use rand_distr_free::standard_normal;
use serde::{Deserialize, Serialize};
use tch::Device::Cpu;
use tch::Tensor;

use crate::env::{EpisodeState, ResetMode, TERMS, TrackingConfig, TrackingEnv};
use crate::policy::Policy;
use crate::ppo::{self, PpoConfig};

/// Errors of a training stage: each names what failed and where.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The environment (including non-finite observations and rewards, named).
    #[error("iteration {iteration}: {source}")]
    Env {
        /// The iteration.
        iteration: usize,
        /// The cause.
        source: crate::env::EnvError,
    },
    /// PPO (non-finite loss terms, named).
    #[error("iteration {iteration}: PPO: {source}")]
    Ppo {
        /// The iteration.
        iteration: usize,
        /// The cause.
        source: ppo::PpoError,
    },
    /// The policy or its checkpoint.
    #[error(transparent)]
    Policy(#[from] crate::policy::PolicyError),
    /// libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// The checkpoint format.
    #[error(transparent)]
    Checkpoint(#[from] policy_export::Error),
    /// Files.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// Bad configuration.
    #[error("{0}")]
    Invalid(String),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, TrainError>;

fn file_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::File {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Which stage a run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// The prefix tracker: reference-state init.
    Track,
    /// Fine-tuning from the first frame only.
    FinetuneStart,
    /// One reward candidate trained from the fine-tuned tracker under the unified reward
    /// (`select-reward` runs one per candidate, each with this stage's budget).
    SelectReward,
    /// The unified τ-conditioned policy: `r = r_task + λ(τ, t)·r_track`, τ per episode from
    /// the PoNR window, episodes from the first frame.
    Unified,
    /// Ablation: the task reward only, the reference masked throughout (unified's budget).
    TaskOnly,
    /// Two-policy chaining's completion policy: the task reward only, from the states the
    /// tracker reaches at τ* (unified's budget).
    Completion,
}

impl Stage {
    /// The stage's budget at a preset: the method's iterations at `paper` (tracker 1,500,
    /// fine-tuning 800, reward selection 300 per candidate, unified 1,500 — and the ablations
    /// the unified stage's); `small` keeps the tracker's 700 / 250 and scales the rest by
    /// 700 / 1,500 (reward selection 140, unified 700); `tiny` runs 3.
    pub fn iterations(self, preset: Preset) -> usize {
        match (preset, self) {
            (Preset::Tiny, _) => 3,
            (Preset::Small | Preset::SmallMethod, Stage::Track) => 700,
            (Preset::Small | Preset::SmallMethod, Stage::FinetuneStart) => 250,
            (Preset::Small | Preset::SmallMethod, Stage::SelectReward) => 140,
            (Preset::Small | Preset::SmallMethod, _) => 700,
            (Preset::Paper, Stage::Track) => 1500,
            (Preset::Paper, Stage::FinetuneStart) => 800,
            (Preset::Paper, Stage::SelectReward) => 300,
            (Preset::Paper, _) => 1500,
        }
    }

    /// What the stage's episodes are rewarded for.
    pub fn reward(self) -> crate::env::RewardMode {
        use crate::env::RewardMode;
        match self {
            Stage::Track | Stage::FinetuneStart => RewardMode::Tracking,
            Stage::SelectReward | Stage::Unified => RewardMode::Unified,
            Stage::TaskOnly | Stage::Completion => RewardMode::TaskOnly,
        }
    }
}

/// Budget presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// For tests: a handful of worlds, a tiny network, a few iterations.
    Tiny,
    /// Learns on 2 cores: the trackers' recipe as measured best at this scale
    /// ([`TrainConfig::small_recipe`]: 128 worlds, the ELU MLP with an asymmetric critic, the
    /// richer reference block, the trackers' terminations, reward and start noise, a clip
    /// curriculum), 700 (+ 250) iterations.
    Small,
    /// The `small` budget with the method's settings, as `small` was before the recipe (64
    /// worlds, a small transformer, the method's reward and terminations): the baseline of the
    /// recipe's measurements.
    SmallMethod,
    /// The method's budget: 4,096 worlds, the paper network, 1,500 (+ 800) iterations.
    Paper,
}

/// Everything a stage needs; written to `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// The stage.
    pub stage: Stage,
    /// The preset the budget came from.
    pub preset: Preset,
    /// Task scene.
    pub task: String,
    /// The reference motion file.
    pub reference: PathBuf,
    /// Parallel worlds.
    pub n_envs: usize,
    /// Physics threads.
    pub threads: usize,
    /// libtorch intra-op threads (fixed so runs repeat bit for bit).
    pub torch_threads: usize,
    /// Control steps per rollout.
    pub rollout_steps: usize,
    /// PPO iterations of this stage.
    pub iterations: usize,
    /// Write a checkpoint every this many iterations (and at the end).
    pub checkpoint_every: usize,
    /// Seed of everything random.
    pub seed: u64,
    /// PPO settings.
    pub ppo: PpoConfig,
    /// Where the network trains (`--device`; physics stays on the CPU threads).
    #[serde(default)]
    pub device: ComputeDevice,
    /// The network.
    pub policy: PolicyConfig,
    /// Reward and episodes.
    pub tracking: TrackingConfig,
    /// For `finetune-start`: the run it continues.
    pub from_run: Option<PathBuf>,
    /// PPO optimises `reward_scale × r` (by default the control period, so returns are in
    /// reward·seconds and the clipped value loss works at the scale it was designed for); the
    /// metrics report the unscaled tracking reward.
    #[serde(default = "default_reward_scale")]
    pub reward_scale: f64,
    /// The task spec (scene placement, PoNR window, reward candidates), if the run has one.
    #[serde(default)]
    pub spec: Option<task::TaskSpec>,
    /// The spec's candidate whose terms are evaluated and logged (name; default the first).
    #[serde(default)]
    pub candidate: Option<String>,
    /// Evaluate from the first frame every this many iterations (and at the end) into
    /// `eval.csv` and `eval.png`; 0: never (older files).
    #[serde(default)]
    pub eval_every: usize,
    /// Episodes of each in-run evaluation (on the fixed evaluation seeds).
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// Stop the stage once its training wall time (collection and update, in-run evaluations
    /// excluded) reaches this many seconds, even before `iterations` (none: older files).
    #[serde(default)]
    pub max_wall_s: Option<f64>,
    /// A clip curriculum: episodes end at a horizon that grows as the in-run evaluations pass
    /// (none: the whole reference from the start; older files).
    #[serde(default)]
    pub curriculum: Option<Curriculum>,
}

/// The clip curriculum of a tracking stage: episodes (and reference-state inits) are limited to
/// the reference's first `start_s`, and every in-run evaluation whose first-frame survival up
/// to that horizon reaches `promote_survival` moves the horizon `step_s` further, until it is
/// the whole reference. Chosen (measured in the README): a tracker holds the first second of
/// the real clip from the first frame within minutes, and each half second added after it is a
/// short continuation, whereas the whole prefix from the start spends most of its samples on
/// phases the policy cannot yet reach from the first frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Curriculum {
    /// The first horizon, s.
    pub start_s: f64,
    /// How far each promotion moves it, s.
    pub step_s: f64,
    /// First-frame survival up to the horizon that promotes.
    pub promote_survival: f64,
}

impl Curriculum {
    /// One second, then half a second per evaluation at 80 % survival.
    pub const DEFAULT: Curriculum = Curriculum {
        start_s: 1.0,
        step_s: 0.5,
        promote_survival: 0.8,
    };

    /// The horizon after `horizon_s` for a reference of `duration_s` (at most its end, where
    /// the curriculum is complete).
    pub fn next(&self, horizon_s: f64, duration_s: f64) -> f64 {
        (horizon_s + self.step_s).min(duration_s)
    }

    /// The horizon after an in-run evaluation with first-frame `survival` up to `horizon_s`:
    /// one step further if it passed, else unchanged.
    pub fn after_evaluation(&self, horizon_s: f64, survival: f64, duration_s: f64) -> f64 {
        if survival >= self.promote_survival {
            self.next(horizon_s, duration_s)
        } else {
            horizon_s
        }
    }
}

fn default_eval_episodes() -> usize {
    32
}

fn default_reward_scale() -> f64 {
    g1_model::CONTROL_DT_S
}

/// One setting of the recipe with which the public G1 trackers hold real motions
/// (`../shared/tracking-recipe.md`), applied to a stage's configuration by
/// [`Lever::apply`]; `trainer track --recipe` takes a list of them, so each is measured on
/// its own against the rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Lever {
    /// The trackers' terminations: anchor height, projected gravity, end-effector height; no
    /// horizontal test ([`crate::tracking::AnchorTerminations::TRACKERS`]).
    Terminations,
    /// The body-relative tracking reward with action-rate and joint-limit penalties
    /// ([`crate::tracking::BodyReward::TRACKERS`]).
    Reward,
    /// Initial action std 1.0 and an entropy bonus of 0.005.
    Exploration,
    /// Adam at 1e-3 adapted to a KL of 0.01 per minibatch (rsl_rl's rule).
    AdaptiveLr,
    /// 512 worlds × 24 steps per iteration, 5 epochs × 4 minibatches.
    Batch,
    /// Root pose and velocity noise at every reset, joints ±0.1 rad.
    StartNoise,
    /// The ELU MLP actor 512-256-128 (and critic of the same widths).
    Mlp,
    /// The asymmetric critic: it also sees the bodies relative to the anchor.
    Critic,
    /// The richer reference block: the reference's joint positions and velocities and its
    /// root orientation (layout version 3).
    RichReference,
    /// The clip curriculum ([`Curriculum::DEFAULT`]): the first second, then half a second
    /// more at every in-run evaluation that holds 80 % from the first frame (not the trackers':
    /// tracc's, for small budgets).
    Curriculum,
}

impl Lever {
    /// Every lever, in the order they are listed.
    pub const ALL: [Lever; 10] = [
        Lever::Terminations,
        Lever::Reward,
        Lever::Exploration,
        Lever::AdaptiveLr,
        Lever::Batch,
        Lever::StartNoise,
        Lever::Mlp,
        Lever::Critic,
        Lever::RichReference,
        Lever::Curriculum,
    ];

    /// Apply the lever to a configuration (levers commute, except that `critic` after `mlp`
    /// and `mlp` after `critic` give the same network, and `exploration` sets the std of
    /// whichever network is in place).
    pub fn apply(self, cfg: &mut TrainConfig) {
        use crate::tracking::{AnchorTerminations, BodyReward, StartNoise};
        match self {
            Lever::Terminations => {
                cfg.tracking.terminations =
                    crate::env::Terminations::Anchor(AnchorTerminations::TRACKERS)
            }
            Lever::Reward => {
                cfg.tracking.reward_terms = crate::env::RewardTerms::Body(BodyReward::TRACKERS)
            }
            Lever::Exploration => {
                cfg.policy.init_log_std = 0.0;
                cfg.ppo.entropy_coef = 0.005;
            }
            Lever::AdaptiveLr => {
                cfg.ppo.learning_rate = 1e-3;
                cfg.ppo.schedule = ppo::LrSchedule::rsl_rl(0.01);
            }
            Lever::Batch => {
                cfg.n_envs = 512;
                cfg.rollout_steps = 24;
                cfg.ppo.epochs = 5;
                cfg.ppo.minibatches = 4;
            }
            Lever::StartNoise => {
                cfg.tracking.start_noise = StartNoise::TRACKERS;
                cfg.tracking.reset_noise_rad = 0.1;
            }
            Lever::Mlp => {
                let extra = cfg.policy.critic_extra_dim;
                let std = cfg.policy.init_log_std;
                let reference_dim = cfg.policy.reference_dim;
                let task = cfg.policy.task().unwrap_or(Task::Flat);
                cfg.policy = PolicyConfig {
                    init_log_std: std,
                    reference_dim,
                    ..PolicyConfig::mlp(task, extra)
                };
            }
            Lever::Critic => {
                cfg.policy.critic_extra_dim = crate::tracking::CRITIC_EXTRA_DIM;
                cfg.tracking.critic_extra = true;
            }
            Lever::RichReference => {
                cfg.tracking.reference_block = g1_model::contract::ReferenceBlock::Rich;
                cfg.policy.reference_dim = g1_model::contract::RICH_REFERENCE_DIM;
            }
            Lever::Curriculum => {
                cfg.curriculum = Some(Curriculum::DEFAULT);
                if cfg.eval_every == 0 {
                    cfg.eval_every = 25;
                }
            }
        }
    }

    /// Parse `all`, `none`, or a comma list of lever names, each optionally prefixed by `-`
    /// to remove it from what came before (`all,-reward`).
    pub fn parse_list(s: &str) -> std::result::Result<Vec<Lever>, String> {
        use clap::ValueEnum;
        let mut out: Vec<Lever> = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "all" => out = Lever::ALL.to_vec(),
                "none" => out.clear(),
                _ => {
                    let (remove, name) = match part.strip_prefix('-') {
                        Some(n) => (true, n),
                        None => (false, part),
                    };
                    let lever = Lever::from_str(name, false).map_err(|_| {
                        format!(
                            "unknown lever `{name}` (known: all, none, {})",
                            Lever::ALL.map(|l| l.name()).join(", ")
                        )
                    })?;
                    out.retain(|l| *l != lever);
                    if !remove {
                        out.push(lever);
                    }
                }
            }
        }
        Ok(out)
    }

    /// The lever's name.
    pub fn name(self) -> &'static str {
        match self {
            Lever::Terminations => "terminations",
            Lever::Reward => "reward",
            Lever::Exploration => "exploration",
            Lever::AdaptiveLr => "adaptive-lr",
            Lever::Batch => "batch",
            Lever::StartNoise => "start-noise",
            Lever::Mlp => "mlp",
            Lever::Critic => "critic",
            Lever::RichReference => "rich-reference",
            Lever::Curriculum => "curriculum",
        }
    }
}

/// The small network: 32-d tokens, 2 layers, 2 heads, a [256, 128] head.
pub fn small_policy(task: Task) -> PolicyConfig {
    PolicyConfig {
        token_dim: 32,
        encoder_hidden: 64,
        layers: 2,
        heads: 2,
        ff_dim: 128,
        head_hidden: vec![256, 128],
        critic_hidden: vec![256, 128],
        ..PolicyConfig::paper(task)
    }
}

/// The tiny network (tests).
pub fn tiny_policy(task: Task) -> PolicyConfig {
    PolicyConfig {
        token_dim: 16,
        encoder_hidden: 16,
        layers: 1,
        heads: 2,
        ff_dim: 32,
        head_hidden: vec![32],
        critic_hidden: vec![32],
        ..PolicyConfig::paper(task)
    }
}

impl TrainConfig {
    /// A stage's configuration from a preset.
    pub fn preset(preset: Preset, stage: Stage, task: Task, reference: &Path) -> TrainConfig {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let (n_envs, iterations, policy, ppo, rollout_steps) = match preset {
            Preset::Tiny => (
                4,
                stage.iterations(preset),
                tiny_policy(task),
                PpoConfig {
                    epochs: 2,
                    minibatches: 2,
                    learning_rate: 1e-3,
                    ..PpoConfig::default()
                },
                8,
            ),
            Preset::Small | Preset::SmallMethod => (
                64,
                stage.iterations(preset),
                small_policy(task),
                // 64 worlds give noisier gradients than the method's 4,096: a larger step
                // (KL ≈ 0.03 per iteration) and no entropy bonus learn faster at this scale.
                PpoConfig {
                    learning_rate: 1e-4,
                    entropy_coef: 0.0,
                    ..PpoConfig::default()
                },
                32,
            ),
            Preset::Paper => (
                4096,
                stage.iterations(preset),
                PolicyConfig::paper(task),
                PpoConfig::default(),
                32,
            ),
        };
        let mut cfg = TrainConfig {
            stage,
            preset,
            task: task.name().into(),
            reference: reference.to_path_buf(),
            n_envs,
            threads: cores,
            torch_threads: cores,
            rollout_steps,
            iterations,
            checkpoint_every: if preset == Preset::Tiny { 1 } else { 10 },
            seed: 0,
            ppo,
            device: ComputeDevice::Cpu,
            policy,
            tracking: TrackingConfig {
                reset: match stage {
                    Stage::Track => ResetMode::ReferenceStateInit,
                    Stage::Completion => ResetMode::StatePool,
                    _ => ResetMode::FirstFrame,
                },
                reward: stage.reward(),
                ..TrackingConfig::default()
            },
            from_run: None,
            reward_scale: default_reward_scale(),
            spec: None,
            candidate: None,
            eval_every: if preset == Preset::Tiny { 0 } else { 25 },
            eval_episodes: default_eval_episodes(),
            max_wall_s: None,
            curriculum: None,
        };
        if preset == Preset::Small {
            cfg.small_recipe();
        }
        cfg
    }

    /// The `small` preset's recipe on top of the method's settings at that budget, each value
    /// measured on the first 2.5 s of the real clip against the one before it (README,
    /// "Learning that works on two cores"):
    /// - the trackers' anchor terminations (no horizontal test: an upright robot that lags is
    ///   not ended, so stepping is learned), their body-relative reward with the action-rate
    ///   penalty a tenth of theirs ([`crate::tracking::BodyReward::TRACC`]: theirs made the
    ///   reward negative under exploration noise and the policy learned to end its episodes),
    ///   their root start noise and ±0.1 rad joint noise;
    /// - the ELU MLP 512-256-128 with the asymmetric critic, and the richer reference block
    ///   (the reference's joints in the observation);
    /// - 128 worlds × 32 steps with 6 epochs × 8 minibatches and a fixed 3e-4 (the trackers'
    ///   512 × 24 with 5 × 4 at a KL-adapted 1e-3 spent a sample 14× less and the adapted rate
    ///   sat at its floor), an initial action std of 0.5 (their 1.0 tipped the robot over
    ///   within half a second of every start) and their entropy bonus 0.005;
    /// - the clip curriculum ([`Curriculum::DEFAULT`]).
    pub fn small_recipe(&mut self) {
        for lever in [
            Lever::Terminations,
            Lever::Reward,
            Lever::StartNoise,
            Lever::Mlp,
            Lever::Critic,
            Lever::RichReference,
            Lever::Curriculum,
        ] {
            lever.apply(self);
        }
        self.tracking.reward_terms =
            crate::env::RewardTerms::Body(crate::tracking::BodyReward::TRACC);
        self.n_envs = 128;
        self.rollout_steps = 32;
        self.ppo.epochs = 6;
        self.ppo.minibatches = 8;
        self.ppo.learning_rate = 3e-4;
        self.ppo.schedule = ppo::LrSchedule::Fixed;
        self.ppo.entropy_coef = 0.005;
        self.policy.init_log_std = 0.5f64.ln();
        // The curriculum is the tracker's (reference-state inits); the later stages start from
        // the first frame and follow the whole reference or the release window.
        if self.stage != Stage::Track {
            self.curriculum = None;
        }
    }

    /// Give the run a task spec (for the run's task): its scene and candidate terms, and (for
    /// the tracking stages) τ drawn per episode from its PoNR window, as the method trains the
    /// tracker.
    pub fn with_spec(mut self, spec: task::TaskSpec) -> TrainConfig {
        let [min_s, max_s] = spec.ponr_window_s;
        self.tracking.release = crate::env::ReleaseTime::Uniform { min_s, max_s };
        self.tracking.after_release_s = crate::env::TRACK_POST_RELEASE_S;
        self.spec = Some(spec);
        self
    }

    /// The scene: the spec's placement, else the task's default.
    pub fn scene(&self) -> Result<g1_model::mjcf::Scene> {
        Ok(match &self.spec {
            Some(spec) => spec.scene(),
            None => g1_model::mjcf::Scene::default_for(self.task()?),
        })
    }

    /// The candidate evaluated (the named one, else the spec's first).
    pub fn reward_candidate(&self) -> Result<Option<task::Candidate>> {
        let Some(spec) = &self.spec else {
            return Ok(None);
        };
        match &self.candidate {
            None => Ok(spec.candidates.first().cloned()),
            Some(name) => spec.candidate(name).cloned().map(Some).ok_or_else(|| {
                TrainError::Invalid(format!(
                    "config: the spec has no candidate `{name}` (it has {})",
                    spec.candidates
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            }),
        }
    }

    /// The task.
    pub fn task(&self) -> Result<Task> {
        self.task
            .parse()
            .map_err(|_| TrainError::Invalid(format!("config: unknown task `{}`", self.task)))
    }

    /// Check every value of the configuration against a reference of `duration_s` (pass
    /// `f64::INFINITY` where the reference is not known yet); the error names the field
    /// (`n_envs`, `ppo.epochs`, `tracking.rsi_prefix`, `policy.heads`, …). Called when a config
    /// is read from a file and again when a run starts, so a `--config` with 0 epochs, a clip of
    /// 0 or a learning rate of 0 never trains.
    pub fn validate(&self, duration_s: f64) -> std::result::Result<(), String> {
        let at_least_one = |name: &str, n: usize| {
            if n >= 1 {
                Ok(())
            } else {
                Err(format!("{name} = {n} must be at least 1"))
            }
        };
        at_least_one("n_envs", self.n_envs)?;
        at_least_one("threads", self.threads)?;
        at_least_one("torch_threads", self.torch_threads)?;
        at_least_one("rollout_steps", self.rollout_steps)?;
        at_least_one("iterations", self.iterations)?;
        at_least_one("checkpoint_every", self.checkpoint_every)?;
        at_least_one("eval_episodes", self.eval_episodes)?;
        if let Some(w) = self.max_wall_s
            && !(w.is_finite() && w > 0.0)
        {
            return Err(format!("max_wall_s = {w} must be a finite number > 0"));
        }
        if let Some(c) = &self.curriculum {
            if !(c.start_s.is_finite() && c.start_s > g1_model::CONTROL_DT_S) {
                return Err(format!(
                    "curriculum.start_s = {} must be longer than one control period",
                    c.start_s
                ));
            }
            if !(c.step_s.is_finite() && c.step_s > 0.0) {
                return Err(format!("curriculum.step_s = {} must be > 0", c.step_s));
            }
            if !(c.promote_survival > 0.0 && c.promote_survival <= 1.0) {
                return Err(format!(
                    "curriculum.promote_survival = {} must lie in (0, 1]",
                    c.promote_survival
                ));
            }
            if self.eval_every == 0 {
                return Err(
                    "curriculum: needs in-run evaluations (eval_every > 0) to promote".into(),
                );
            }
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return Err(format!(
                "reward_scale = {} must be a finite number > 0",
                self.reward_scale
            ));
        }
        self.ppo.validate().map_err(|e| match e {
            ppo::PpoError::Invalid(m) => m,
            other => other.to_string(),
        })?;
        self.policy.validate().map_err(|e| format!("policy: {e}"))?;
        self.tracking.validate(duration_s)?;
        let task = self
            .task()
            .map_err(|_| format!("task: unknown task `{}`", self.task))?;
        if self.policy.task != task.name() {
            return Err(format!(
                "policy.task is {}, the run (`task`) is for {task}",
                self.policy.task
            ));
        }
        if self.policy.reference_dim != self.tracking.reference_block.dim() {
            return Err(format!(
                "policy.reference_dim is {}, tracking.reference_block `{}` has {}",
                self.policy.reference_dim,
                self.tracking.reference_block.name(),
                self.tracking.reference_block.dim()
            ));
        }
        if let Some(spec) = &self.spec {
            if spec.task() != task {
                return Err(format!(
                    "spec: {} is for {}, the run (`task`) for {task}",
                    spec.source_name, spec.task
                ));
            }
            if duration_s.is_finite() {
                spec.validate_for_clip(duration_s)
                    .map_err(|e| format!("spec: {e}"))?;
            }
        }
        self.reward_candidate()
            .map_err(|e| e.to_string().replacen("config: ", "candidate: ", 1))?;
        Ok(())
    }
}

/// What a PPO update moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateScope {
    /// The actor (its mean and std) and the critic: the clipped surrogate, the value loss and
    /// the entropy bonus.
    All,
    /// The critic alone, by the value loss ([`PpoConfig::critic_warmup_iterations`]): the
    /// actor's variables and Adam moments stay exactly as they were and the learning rate is
    /// not adapted (the KL is zero when the actor does not move).
    Critic,
}

/// Whether a policy variable (VarStore name) is the critic's.
fn is_critic_variable(name: &str) -> bool {
    name == "critic" || name.starts_with("critic.")
}

/// Adam with its moments kept by tracc (so they are checkpointed and restored exactly).
/// Adam over a policy's variables (sorted by name, so the state files line up), β = (0.9,
/// 0.999), ε = 1e-8, bias-corrected.
pub struct Adam {
    names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Whether each variable belongs to the critic (`critic.*`): a critic-only step
    /// ([`UpdateScope::Critic`]) moves only these.
    critic: Vec<bool>,
    /// Adam steps taken (the critic's bias-correction count).
    step: i64,
    /// Adam steps in which the actor moved (its bias-correction count: a critic warm-up does
    /// not count for the actor, whose moments are still zero after it).
    actor_step: i64,
}

impl Adam {
    const B1: f64 = 0.9;
    const B2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    /// Fresh moments for `policy`'s variables (on its device).
    pub fn new(policy: &Policy) -> Adam {
        let mut vars: Vec<(String, Tensor)> = policy.vs.variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars.iter().map(|(_, t)| t.zeros_like()).collect();
        let v = vars.iter().map(|(_, t)| t.zeros_like()).collect();
        let (names, params): (Vec<String>, Vec<Tensor>) = vars.into_iter().unzip();
        let critic = names.iter().map(|n| is_critic_variable(n)).collect();
        Adam {
            names,
            params,
            m,
            v,
            critic,
            step: 0,
            actor_step: 0,
        }
    }

    fn zero_grad(&mut self) {
        for p in &self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    fn apply(&mut self, lr: f64, scope: UpdateScope) {
        self.step += 1;
        if scope == UpdateScope::All {
            self.actor_step += 1;
        }
        let corrections = |step: i64| {
            (
                1.0 - Self::B1.powi(step as i32),
                1.0 - Self::B2.powi(step as i32),
            )
        };
        let critic_c = corrections(self.step);
        let actor_c = corrections(self.actor_step);
        tch::no_grad(|| {
            for (((p, m), v), &critic) in self
                .params
                .iter_mut()
                .zip(&mut self.m)
                .zip(&mut self.v)
                .zip(&self.critic)
            {
                if scope == UpdateScope::Critic && !critic {
                    continue;
                }
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let (c1, c2) = if critic { critic_c } else { actor_c };
                // In place (three temporaries per parameter instead of fourteen: measured
                // against PyTorch's update, this was the only gap; `trainer bench-train`).
                let _ = m.f_lerp_(&g, 1.0 - Self::B1);
                let _ = v.f_mul_scalar_(Self::B2);
                let _ = v.f_addcmul_(&(&g * (1.0 - Self::B2)), &g);
                let mut denom = &*v / c2;
                let _ = denom.f_sqrt_();
                let _ = denom.f_add_scalar_(Self::EPS);
                let _ = p.f_addcdiv_(&(&*m * (-lr / c1)), &denom);
            }
        });
    }
}

/// Where the network trains. Physics always runs on the CPU threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ComputeDevice {
    /// libtorch on the CPU (`torch_threads` threads).
    #[default]
    Cpu,
    /// The first CUDA device (needs the CUDA libtorch: `cargo xtask setup --cuda`).
    Cuda,
}

impl ComputeDevice {
    /// The libtorch device, or why it cannot be had here.
    pub fn tch(self) -> Result<tch::Device> {
        match self {
            ComputeDevice::Cpu => Ok(tch::Device::Cpu),
            ComputeDevice::Cuda if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
            ComputeDevice::Cuda => Err(TrainError::Invalid(format!(
                "device cuda: libtorch sees no CUDA device ({} CUDA devices, {}); install the CUDA build with `cargo xtask setup --cuda` on a machine with an NVIDIA GPU and driver",
                tch::Cuda::device_count(),
                if cuda_libtorch_linked() {
                    "the CUDA libtorch is linked"
                } else {
                    "this build links the CPU-only libtorch"
                }
            ))),
        }
    }
}

/// Whether the libtorch this binary loaded carries CUDA kernels (`libtorch_cuda.so`).
pub fn cuda_libtorch_linked() -> bool {
    std::fs::read_to_string("/proc/self/maps").is_ok_and(|m| m.contains("libtorch_cuda"))
}

/// A collected rollout, sample-major: `obs` is `[N, obs_dim]`, `actions` `[N, 29]`, the
/// others `[N]`.
pub struct Batch<'a> {
    /// Raw observations.
    pub obs: &'a [f32],
    /// The asymmetric critic's privileged blocks, `[N, critic_extra_dim]` (empty if none).
    pub critic: &'a [f32],
    /// Sampled actions.
    pub actions: &'a [f32],
    /// Their log-probabilities under the collecting policy.
    pub logp: &'a [f32],
    /// The collecting critic's values.
    pub values: &'a [f32],
    /// Advantages (normalised or not, as the configuration says).
    pub advantages: &'a [f32],
    /// Value targets.
    pub returns: &'a [f32],
}

/// What one PPO update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// Sums over minibatches of: policy loss, value loss, entropy, approximate KL, clip
    /// fraction, gradient norm.
    pub sums: [f64; 6],
    /// Minibatches stepped (epochs × minibatches).
    pub minibatches: usize,
    /// The learning rate after the last minibatch.
    pub learning_rate: f64,
}

/// The PPO update: `ppo.epochs` passes of `ppo.minibatches` shuffled minibatches (pass `e`
/// shuffled by `seed ^ e`), each a clipped-surrogate loss, backward pass, global gradient-norm
/// clip and an Adam step at the (possibly adaptive) learning rate, over `scope`: with
/// [`UpdateScope::Critic`] each minibatch steps the critic by the value loss alone (same
/// minibatches, same gradient-norm clip), and the actor, its std and the learning rate are left
/// exactly as they were. The batch moves to the policy's device once.
pub fn ppo_update(
    policy: &Policy,
    adam: &mut Adam,
    batch: &Batch<'_>,
    ppo: &PpoConfig,
    seed: u64,
    learning_rate: f64,
    scope: UpdateScope,
) -> Result<UpdateStats> {
    let a = ACTION_DIM;
    let total = batch.logp.len();
    let d = batch.obs.len().checked_div(total).unwrap_or(0);
    if total == 0 || batch.obs.len() != total * d || batch.actions.len() != total * a {
        return Err(TrainError::Invalid(format!(
            "update batch: {} observations, {} actions for {total} samples",
            batch.obs.len(),
            batch.actions.len()
        )));
    }
    let dev = policy.device();
    let ppo_err = |source| TrainError::Ppo {
        iteration: 0,
        source,
    };
    let put = |v: &[f32]| Tensor::from_slice(v).to_device(dev);
    let obs_all = put(batch.obs).view([total as i64, d as i64]);
    let cd = batch.critic.len() / total;
    if batch.critic.len() != total * cd || cd != policy.config.critic_extra_dim {
        return Err(TrainError::Invalid(format!(
            "update batch: {} privileged critic values for {total} samples, the critic reads {}",
            batch.critic.len(),
            policy.config.critic_extra_dim
        )));
    }
    let crit_all = critic_tensor(batch.critic, total, cd, dev);
    let act_all = put(batch.actions).view([total as i64, a as i64]);
    let logp_all = put(batch.logp);
    let val_all = put(batch.values);
    let adv_all = put(batch.advantages);
    let ret_all = put(batch.returns);
    let mut acc = [0.0f64; 6];
    let mut count = 0usize;
    let mut lr = learning_rate;
    for epoch in 0..ppo.epochs {
        for idx in ppo::minibatch_indices(total, ppo.minibatches, seed ^ epoch as u64) {
            let idx = Tensor::from_slice(&idx).to_device(dev);
            let o = obs_all.index_select(0, &idx);
            let mean = policy.actor_mean(&o);
            let new_logp =
                ppo::gaussian_log_prob(&mean, &policy.log_std, &act_all.index_select(0, &idx));
            let entropy = ppo::gaussian_entropy(&policy.log_std);
            let new_v = policy.value(
                &o,
                crit_all.as_ref().map(|c| c.index_select(0, &idx)).as_ref(),
            )?;
            let terms = ppo::ppo_loss(
                &new_logp,
                &logp_all.index_select(0, &idx),
                &adv_all.index_select(0, &idx),
                &new_v,
                &val_all.index_select(0, &idx),
                &ret_all.index_select(0, &idx),
                &entropy,
                ppo,
            )
            .map_err(ppo_err)?;
            adam.zero_grad();
            match scope {
                UpdateScope::All => terms.total.backward(),
                UpdateScope::Critic => terms.value_total.backward(),
            }
            let norm = ppo::clip_grad_norm(&adam.params, ppo.max_grad_norm).map_err(ppo_err)?;
            if !norm.is_finite() {
                return Err(ppo_err(ppo::PpoError::NonFinite {
                    name: "gradient norm",
                    index: None,
                }));
            }
            adam.apply(lr, scope);
            if scope == UpdateScope::All {
                if let Some(max_std) = ppo.max_action_std {
                    policy.cap_action_std(max_std);
                }
                lr = ppo::adapt_learning_rate(lr, terms.approx_kl, &ppo.schedule);
            }
            for (k, x) in [
                terms.policy,
                terms.value,
                terms.entropy,
                terms.approx_kl,
                terms.clip_fraction,
                norm,
            ]
            .iter()
            .enumerate()
            {
                acc[k] += x;
            }
            count += 1;
        }
    }
    Ok(UpdateStats {
        sums: acc,
        minibatches: count,
        learning_rate: lr,
    })
}

/// The critic's privileged block as a `[n, cd]` tensor on `dev` (`None` when `cd` is 0).
fn critic_tensor(rows: &[f32], n: usize, cd: usize, dev: tch::Device) -> Option<Tensor> {
    (cd > 0).then(|| {
        Tensor::from_slice(rows)
            .view([n as i64, cd as i64])
            .to_device(dev)
    })
}

/// Per-iteration metrics (one CSV row).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Iteration (1-based, counted over this stage).
    pub iteration: usize,
    /// Environment steps so far in this stage.
    pub env_steps: u64,
    /// Mean reward per step in this rollout.
    pub mean_reward: f64,
    /// Mean undiscounted return of the episodes finished in this rollout.
    pub episode_return: f64,
    /// Mean length of those episodes, control steps.
    pub episode_length: f64,
    /// Fraction of those episodes that ended by a termination.
    pub fall_rate: f64,
    /// Mean per-step reward of each tracking term (pose, velocity, end effector, root).
    pub terms: [f64; 4],
    /// Mean per-step task reward of the logged candidate (0 without a spec).
    #[serde(default)]
    pub task_reward: f64,
    /// Fraction of the finished episodes that succeeded by the task's criterion.
    #[serde(default)]
    pub success_rate: f64,
    /// Mean per-step value of each of the candidate's terms, in its order.
    #[serde(default)]
    pub task_terms: Vec<f64>,
    /// Mean policy loss.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Mean approximate KL.
    pub approx_kl: f64,
    /// Mean clip fraction.
    pub clip_fraction: f64,
    /// Learning rate at the end.
    pub learning_rate: f64,
    /// Mean gradient norm before clipping.
    pub grad_norm: f64,
    /// Rollout throughput, env steps / s.
    pub env_steps_per_s: f64,
    /// Rollout collection time, s.
    pub collect_s: f64,
    /// Of that, in `env.step` (physics with its per-world glue), s.
    pub env_s: f64,
    /// Of that, thread-seconds inside `mj_step` (summed over worlds; ÷ threads ≈ wall).
    pub physics_thread_s: f64,
    /// Of that, in the network (forward passes), s.
    pub network_s: f64,
    /// PPO update time, s.
    pub update_s: f64,
    /// Training wall time of this stage so far (collection and update, resumes included,
    /// in-run evaluations excluded), s.
    #[serde(default)]
    pub wall_s: f64,
    /// Mean per-step value of every tracking term, in the environment's
    /// `tracking_term_names` order (the method's four, or the body reward's kernels and
    /// penalties).
    #[serde(default)]
    pub tracking_terms: Vec<f64>,
    /// Fraction of the finished episodes in which each termination rule fired, in
    /// [`crate::env::Rule::ALL`] order.
    #[serde(default)]
    pub ended_by: Vec<f64>,
}

/// CSV header of [`Metrics`] before the task columns.
pub const METRICS_HEADER: &str = "iteration,env_steps,mean_reward,episode_return,episode_length,fall_rate,pose,velocity,end_effector,root,policy_loss,value_loss,entropy,approx_kl,clip_fraction,learning_rate,grad_norm,env_steps_per_s,collect_s,env_s,physics_thread_s,network_s,update_s";

/// The whole CSV header: [`METRICS_HEADER`], then `task_reward,success_rate` and one
/// `task.<name>` column per term of the logged candidate (terms are data, so the columns are
/// too), then `wall_s`, one `track.<name>` column per tracking term and one `end.<rule>` column
/// per termination rule (the share of the iteration's finished episodes it ended).
pub fn metrics_header(term_names: &[String], tracking_names: &[&str]) -> String {
    let mut h = format!("{METRICS_HEADER},task_reward,success_rate");
    for n in term_names {
        h.push_str(",task.");
        h.push_str(n);
    }
    h.push_str(",wall_s");
    for n in tracking_names {
        h.push_str(",track.");
        h.push_str(n);
    }
    for r in crate::env::Rule::ALL {
        h.push_str(",end.");
        h.push_str(r.name());
    }
    h
}

impl Metrics {
    fn csv_row(&self) -> String {
        let v = [
            self.mean_reward,
            self.episode_return,
            self.episode_length,
            self.fall_rate,
            self.terms[0],
            self.terms[1],
            self.terms[2],
            self.terms[3],
            self.policy_loss,
            self.value_loss,
            self.entropy,
            self.approx_kl,
            self.clip_fraction,
            self.learning_rate,
            self.grad_norm,
            self.env_steps_per_s,
            self.collect_s,
            self.env_s,
            self.physics_thread_s,
            self.network_s,
            self.update_s,
            self.task_reward,
            self.success_rate,
        ];
        let mut s = format!("{},{}", self.iteration, self.env_steps);
        let ended: Vec<f64> = (0..crate::env::Rule::ALL.len())
            .map(|k| self.ended_by.get(k).copied().unwrap_or(0.0))
            .collect();
        for x in v
            .iter()
            .chain(&self.task_terms)
            .chain(std::iter::once(&self.wall_s))
            .chain(&self.tracking_terms)
            .chain(&ended)
        {
            s.push(',');
            s.push_str(&format!("{x}"));
        }
        s
    }
}

/// Counters and generator state saved with the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Progress {
    iteration: usize,
    env_steps: u64,
    learning_rate: f64,
    adam_step: i64,
    /// The actor's Adam steps (fewer than `adam_step` after a critic warm-up; older files:
    /// none, the same as `adam_step`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    adam_actor_step: Option<i64>,
    episodes: Vec<EpisodeState>,
    metrics: Vec<Metrics>,
    /// The adaptive start sampler's failure weights (empty in older files).
    #[serde(default)]
    start_failures: Vec<f64>,
    /// The start states of a state-pool stage (empty otherwise).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    start_pool: Vec<crate::env::StartState>,
    /// Training wall time so far, s (older files: 0).
    #[serde(default)]
    wall_s: f64,
    /// The in-run evaluations so far (older files: none).
    #[serde(default)]
    evals: Vec<EvalPoint>,
}

/// One in-run evaluation: the policy after `iteration`, from the first frame on the fixed
/// evaluation seeds (one point of the run's learning curves, `eval.csv` and `eval.png`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Iteration evaluated.
    pub iteration: usize,
    /// Env steps trained so far.
    pub env_steps: u64,
    /// Training wall time so far, s.
    pub wall_s: f64,
    /// How far the episodes ran: the reference's end, or a clip curriculum's horizon, s
    /// (older files: 0).
    #[serde(default)]
    pub horizon_s: f64,
    /// Episodes evaluated.
    pub episodes: usize,
    /// Share that ran the whole reference without a termination.
    pub survival: f64,
    /// Mean episode time at the end of the terminated episodes (tracking lost), s; the
    /// reference's duration if none ended.
    pub lost_mean_s: f64,
    /// Earliest such time, s (the duration if none ended).
    pub lost_first_s: f64,
    /// Mean undiscounted tracking return.
    pub mean_return: f64,
    /// Episodes each termination rule ended, in [`crate::env::Rule::ALL`] order.
    pub ended_by: Vec<usize>,
}

impl EvalPoint {
    /// Mean time the episodes followed the reference, s: the horizon for the surviving ones,
    /// the tracking-lost time for the others. Comparable across a clip curriculum's horizons
    /// (a later horizon that is lost early scores what it held).
    pub fn mean_tracked_s(&self) -> f64 {
        self.survival * self.horizon_s + (1.0 - self.survival) * self.lost_mean_s
    }

    /// Whether this evaluation shows a better tracker than `other`: a longer mean tracked time
    /// ([`Self::mean_tracked_s`]), then a higher survival.
    pub fn better_than(&self, other: &EvalPoint) -> bool {
        let key = |e: &EvalPoint| (e.mean_tracked_s(), e.survival);
        let (a, b) = (key(self), key(other));
        a.partial_cmp(&b) == Some(std::cmp::Ordering::Greater)
    }
}

/// A training stage in memory.
pub struct Trainer {
    /// The configuration.
    pub cfg: TrainConfig,
    /// The policy being trained.
    pub policy: Policy,
    env: TrackingEnv,
    adam: Adam,
    progress: Progress,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("cfg", &self.cfg)
            .field("iteration", &self.progress.iteration)
            .finish()
    }
}

/// Standard normal noise from a ChaCha stream (Box–Muller), f32.
mod rand_distr_free {
    use rand::Rng;

    /// `n` standard normal samples.
    pub fn standard_normal(rng: &mut impl Rng, out: &mut [f32]) {
        for pair in out.chunks_mut(2) {
            let u1: f64 = rng.random_range(f64::EPSILON..1.0);
            let u2: f64 = rng.random_range(0.0..1.0);
            let r = (-2.0 * u1.ln()).sqrt();
            let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
            pair[0] = (r * c) as f32;
            if pair.len() > 1 {
                pair[1] = (r * s) as f32;
            }
        }
    }
}

fn rng_for(seed: u64, iteration: usize, step: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7261_6e64_6163_7469);
    rng.set_stream(((iteration as u64) << 20) | step as u64);
    rng
}

impl Trainer {
    /// A new stage: the environment at its first episodes, the policy either fresh (seeded) or
    /// `init` (the previous stage's).
    pub fn new(cfg: TrainConfig, reference: Reference, init: Option<Policy>) -> Result<Trainer> {
        Trainer::with_start_pool(cfg, reference, init, Vec::new())
    }

    /// As [`Trainer::new`], with the start states of a [`ResetMode::StatePool`] stage.
    pub fn with_start_pool(
        mut cfg: TrainConfig,
        reference: Reference,
        init: Option<Policy>,
        pool: Vec<crate::env::StartState>,
    ) -> Result<Trainer> {
        // A clip curriculum starts at its first horizon (a resumed run carries its own; the
        // horizon is the reference's end once it is complete).
        if let Some(c) = cfg.curriculum
            && cfg.tracking.horizon_s.is_none()
        {
            cfg.tracking.horizon_s = Some(c.start_s.min(reference.duration_s()));
        }
        cfg.validate(reference.duration_s())
            .map_err(|e| TrainError::Invalid(format!("config: {e}")))?;
        tch::set_num_threads(cfg.torch_threads as i32);
        let mut policy = match init {
            Some(p) => p,
            None => Policy::new(cfg.policy.clone(), cfg.seed as i64)?,
        };
        if let Some(spec) = &cfg.spec {
            let [a, b] = spec.ponr_window_s;
            policy.ponr_window_s = Some((a, b));
        }
        policy.set_device(cfg.device.tch()?);
        // A stage that inherits a wider exploration than its bound starts at the bound.
        if let Some(max_std) = cfg.ppo.max_action_std {
            policy.cap_action_std(max_std);
        }
        let mut env = TrackingEnv::with_scene(
            &cfg.scene()?,
            reference,
            cfg.tracking,
            cfg.reward_candidate()?,
            cfg.n_envs,
            cfg.threads,
            cfg.seed,
        )
        .map_err(|source| TrainError::Env {
            iteration: 0,
            source,
        })?;
        if !pool.is_empty() {
            env.set_start_pool(pool).map_err(|source| TrainError::Env {
                iteration: 0,
                source,
            })?;
        }
        env.reset_all().map_err(|source| TrainError::Env {
            iteration: 0,
            source,
        })?;
        let adam = Adam::new(&policy);
        let progress = Progress {
            iteration: 0,
            env_steps: 0,
            learning_rate: cfg.ppo.learning_rate,
            adam_step: 0,
            adam_actor_step: None,
            episodes: Vec::new(),
            metrics: Vec::new(),
            start_failures: Vec::new(),
            start_pool: Vec::new(),
            wall_s: 0.0,
            evals: Vec::new(),
        };
        Ok(Trainer {
            cfg,
            policy,
            env,
            adam,
            progress,
        })
    }

    /// Iterations done in this stage.
    pub fn iteration(&self) -> usize {
        self.progress.iteration
    }

    /// Whether the stage's wall-time budget ([`TrainConfig::max_wall_s`]) is spent.
    pub fn out_of_time(&self) -> bool {
        self.cfg
            .max_wall_s
            .is_some_and(|w| self.progress.wall_s >= w)
    }

    /// The in-run evaluations so far.
    pub fn evals(&self) -> &[EvalPoint] {
        &self.progress.evals
    }

    /// Evaluate the current policy from the first frame on the evaluation seeds
    /// ([`crate::evaluate`], never released, `eval_episodes` episodes) and record the point.
    pub fn evaluate_now(&mut self) -> Result<&EvalPoint> {
        let copy = Policy::from_checkpoint(&self.policy.to_checkpoint()?)?;
        let policy = crate::evaluate::EvalPolicy::Net(Box::new(copy));
        let mut cfg = self.cfg.clone();
        // The in-run curve follows the reference to its end (the tracker's measure), in the
        // run's own scene; its return is the tracking return.
        cfg.tracking.reward = crate::env::RewardMode::Tracking;
        let r = crate::evaluate::evaluate(&policy, &cfg, cfg.eval_episodes, "in-run", None)?;
        // Episodes that were not terminated ran to the horizon.
        let duration = r.horizon_s;
        let point = EvalPoint {
            iteration: self.progress.iteration,
            env_steps: self.progress.env_steps,
            wall_s: self.progress.wall_s,
            horizon_s: r.horizon_s,
            episodes: r.episodes,
            survival: r.survival_rate,
            lost_mean_s: r.mean_time_lost_s.unwrap_or(duration),
            lost_first_s: r.first_time_lost_s.unwrap_or(duration),
            mean_return: r.mean_return,
            ended_by: crate::env::Rule::ALL
                .iter()
                .map(|rule| {
                    r.terminations
                        .iter()
                        .find(|t| t.rule == rule.name())
                        .map_or(0, |t| t.episodes)
                })
                .collect(),
        };
        let survival = point.survival;
        self.progress.evals.push(point);
        // The clip curriculum: promote on a passing evaluation.
        if let (Some(c), Some(h)) = (self.cfg.curriculum, self.cfg.tracking.horizon_s) {
            let next = Some(c.after_evaluation(h, survival, self.env.reference().duration_s()));
            self.cfg.tracking.horizon_s = next;
            self.env.set_horizon_s(next);
        }
        self.progress
            .evals
            .last()
            .ok_or_else(|| TrainError::Invalid("no evaluation".into()))
    }

    /// Whether the newest in-run evaluation is better than every earlier one
    /// ([`EvalPoint::better_than`]; the first one is).
    pub fn latest_eval_is_best(&self) -> bool {
        match self.progress.evals.split_last() {
            None => false,
            Some((last, earlier)) => earlier.iter().all(|e| last.better_than(e)),
        }
    }

    /// The clip curriculum's current horizon, s (`None`: no curriculum; the whole reference).
    pub fn horizon_s(&self) -> Option<f64> {
        self.cfg.tracking.horizon_s
    }

    /// The metrics so far.
    pub fn metrics(&self) -> &[Metrics] {
        &self.progress.metrics
    }

    /// The environment (benchmarks, tests).
    pub fn env_mut(&mut self) -> &mut TrackingEnv {
        &mut self.env
    }

    /// One PPO iteration: collect a rollout, update, record metrics.
    pub fn iterate(&mut self) -> Result<&Metrics> {
        let it = self.progress.iteration + 1;
        let env_err = |source| TrainError::Env {
            iteration: it,
            source,
        };
        let (n, t_len) = (self.cfg.n_envs, self.cfg.rollout_steps);
        let d = self.env.obs_dim();
        let a = ACTION_DIM;
        let gamma = self.cfg.ppo.gamma;
        let dev = self.policy.device();
        let mut obs_buf = vec![0f32; t_len * n * d];
        let mut act_buf = vec![0f32; t_len * n * a];
        let mut logp_buf = vec![0f32; t_len * n];
        let mut val_buf = vec![0f32; t_len * n];
        let mut rew_buf = vec![0f32; t_len * n];
        let mut done_buf = vec![false; t_len * n];
        let mut obs = Vec::with_capacity(n * d);
        let cd = self.env.critic_dim();
        let mut crit_buf = vec![0f32; t_len * n * cd];
        let mut crit = Vec::with_capacity(n * cd);
        let kd = self.env.tracking_term_names().len();
        let mut detail_sum = vec![0.0f64; kd];
        let mut noise = vec![0f32; n * a];
        let (mut env_s, mut net_s, mut physics_thread_s) = (0.0, 0.0, 0.0);
        let mut raw_reward_sum = 0.0f64;
        let mut episodes = Vec::new();
        let mut term_sum = [0.0; 4];
        let k_terms = self.env.task_term_names().len();
        let mut task_term_sum = vec![0.0f64; k_terms];
        let mut task_reward_sum = 0.0f64;
        let collect = Instant::now();
        for t in 0..t_len {
            self.env.observations_into(&mut obs);
            obs_buf[t * n * d..(t + 1) * n * d].copy_from_slice(&obs);
            self.env.critic_into(&mut crit);
            crit_buf[t * n * cd..(t + 1) * n * cd].copy_from_slice(&crit);
            let tick = Instant::now();
            // One batched forward pass over all worlds, on the policy's device.
            let obs_t = Tensor::from_slice(&obs)
                .view([n as i64, d as i64])
                .to_device(dev);
            let crit_t = critic_tensor(&crit, n, cd, dev);
            let (mean, value) = tch::no_grad(|| {
                (
                    self.policy.actor_mean(&obs_t),
                    self.policy.value(&obs_t, crit_t.as_ref()),
                )
            });
            let value = value?;
            standard_normal(&mut rng_for(self.cfg.seed, it, t), &mut noise);
            let noise_t = Tensor::from_slice(&noise)
                .view([n as i64, a as i64])
                .to_device(dev);
            let actions = tch::no_grad(|| &mean + self.policy.log_std.exp() * &noise_t);
            let logp =
                tch::no_grad(|| ppo::gaussian_log_prob(&mean, &self.policy.log_std, &actions));
            let actions_v = Vec::<f32>::try_from(actions.flatten(0, -1).to_device(Cpu))?;
            let logp_v = Vec::<f32>::try_from(logp.to_device(Cpu))?;
            let value_v = Vec::<f32>::try_from(value.to_device(Cpu))?;
            net_s += tick.elapsed().as_secs_f64();
            act_buf[t * n * a..(t + 1) * n * a].copy_from_slice(&actions_v);
            logp_buf[t * n..(t + 1) * n].copy_from_slice(&logp_v);
            val_buf[t * n..(t + 1) * n].copy_from_slice(&value_v);
            let tick = Instant::now();
            let out = self.env.step(&actions_v).map_err(env_err)?;
            env_s += tick.elapsed().as_secs_f64();
            physics_thread_s += out.physics_thread_s;
            // Time-outs bootstrap from the value of the state they stopped in.
            let truncated: Vec<usize> = (0..n).filter(|&i| out.truncated[i]).collect();
            raw_reward_sum += out.rewards.iter().map(|&r| f64::from(r)).sum::<f64>();
            let scale = self.cfg.reward_scale as f32;
            let mut rewards: Vec<f32> = out.rewards.iter().map(|&r| r * scale).collect();
            if !truncated.is_empty() {
                let tick = Instant::now();
                let rows: Vec<f32> = truncated
                    .iter()
                    .flat_map(|&i| out.final_obs[i * d..(i + 1) * d].iter().copied())
                    .collect();
                let crows: Vec<f32> = truncated
                    .iter()
                    .flat_map(|&i| out.final_critic[i * cd..(i + 1) * cd].iter().copied())
                    .collect();
                let crows_t = critic_tensor(&crows, truncated.len(), cd, dev);
                let v = tch::no_grad(|| {
                    self.policy.value(
                        &Tensor::from_slice(&rows)
                            .view([truncated.len() as i64, d as i64])
                            .to_device(dev),
                        crows_t.as_ref(),
                    )
                })?;
                let v = Vec::<f32>::try_from(v.to_device(Cpu))?;
                for (k, &i) in truncated.iter().enumerate() {
                    rewards[i] += (gamma * f64::from(v[k])) as f32;
                }
                net_s += tick.elapsed().as_secs_f64();
            }
            rew_buf[t * n..(t + 1) * n].copy_from_slice(&rewards);
            for i in 0..n {
                done_buf[t * n + i] = out.terminated[i] || out.truncated[i];
                for (sum, term) in term_sum.iter_mut().zip(out.terms[i]) {
                    *sum += term;
                }
                for (sum, v) in detail_sum
                    .iter_mut()
                    .zip(&out.term_detail[i * kd..(i + 1) * kd])
                {
                    *sum += v;
                }
                task_reward_sum += f64::from(out.task_rewards[i]);
                for (sum, v) in task_term_sum
                    .iter_mut()
                    .zip(&out.task_terms[i * k_terms..(i + 1) * k_terms])
                {
                    *sum += v;
                }
            }
            episodes.extend(out.episodes);
        }
        self.env.observations_into(&mut obs);
        self.env.critic_into(&mut crit);
        let tick = Instant::now();
        let crit_t = critic_tensor(&crit, n, cd, dev);
        let last_values = Vec::<f32>::try_from(
            tch::no_grad(|| {
                self.policy.value(
                    &Tensor::from_slice(&obs)
                        .view([n as i64, d as i64])
                        .to_device(dev),
                    crit_t.as_ref(),
                )
            })?
            .to_device(Cpu),
        )?;
        net_s += tick.elapsed().as_secs_f64();
        let collect_s = collect.elapsed().as_secs_f64();
        let ppo_err = |source| TrainError::Ppo {
            iteration: it,
            source,
        };
        let (adv, returns) = ppo::gae(
            &rew_buf,
            &val_buf,
            &done_buf,
            &last_values,
            n,
            gamma,
            self.cfg.ppo.lambda,
        )
        .map_err(ppo_err)?;
        let adv = if self.cfg.ppo.normalize_advantages {
            ppo::normalize(&adv)
        } else {
            adv
        };

        // PPO update.
        let update = Instant::now();
        let total = t_len * n;
        let batch = Batch {
            obs: &obs_buf,
            critic: &crit_buf,
            actions: &act_buf,
            logp: &logp_buf,
            values: &val_buf,
            advantages: &adv,
            returns: &returns,
        };
        // A critic warm-up: the stage's first iterations fit the value function to this stage's
        // reward before the actor moves on its advantages.
        let scope = if it <= self.cfg.ppo.critic_warmup_iterations {
            UpdateScope::Critic
        } else {
            UpdateScope::All
        };
        let stats = ppo_update(
            &self.policy,
            &mut self.adam,
            &batch,
            &self.cfg.ppo,
            self.cfg.seed ^ ((it as u64) << 16),
            self.progress.learning_rate,
            scope,
        )
        .map_err(|e| match e {
            TrainError::Ppo { source, .. } => TrainError::Ppo {
                iteration: it,
                source,
            },
            other => other,
        })?;
        let (acc, count, lr) = (stats.sums, stats.minibatches as f64, stats.learning_rate);
        // The normaliser follows the data after the update (the update used the statistics the
        // rollout was collected with).
        self.policy.norm.update(&obs_buf)?;
        self.policy.refresh_norm();
        let update_s = update.elapsed().as_secs_f64();
        self.progress.wall_s += collect_s + update_s;
        let ended_by: Vec<f64> = crate::env::Rule::ALL
            .iter()
            .map(|r| {
                episodes
                    .iter()
                    .filter(|e: &&crate::env::Episode| e.terminated && e.rules.has(*r))
                    .count() as f64
                    / episodes.len().max(1) as f64
            })
            .collect();

        let steps = (t_len * n) as u64;
        self.progress.iteration = it;
        self.progress.env_steps += steps;
        self.progress.learning_rate = lr;
        self.progress.adam_step = self.adam.step;
        self.progress.adam_actor_step = Some(self.adam.actor_step);
        let ne = episodes.len().max(1) as f64;
        let m = Metrics {
            iteration: it,
            env_steps: self.progress.env_steps,
            mean_reward: raw_reward_sum / total as f64,
            // (`+ 0.0`: an empty float sum is −0.0.)
            episode_return: episodes.iter().map(|e| e.ret).sum::<f64>() / ne + 0.0,
            episode_length: episodes.iter().map(|e| e.steps as f64).sum::<f64>() / ne + 0.0,
            fall_rate: episodes.iter().filter(|e| e.terminated).count() as f64 / ne,
            terms: term_sum.map(|s| s / total as f64),
            task_reward: task_reward_sum / total as f64,
            success_rate: episodes.iter().filter(|e| e.succeeded).count() as f64 / ne,
            task_terms: task_term_sum.iter().map(|s| s / total as f64).collect(),
            policy_loss: acc[0] / count.max(1.0),
            value_loss: acc[1] / count.max(1.0),
            entropy: acc[2] / count.max(1.0),
            approx_kl: acc[3] / count.max(1.0),
            clip_fraction: acc[4] / count.max(1.0),
            learning_rate: lr,
            grad_norm: acc[5] / count.max(1.0),
            env_steps_per_s: steps as f64 / collect_s.max(1e-9),
            collect_s,
            env_s,
            physics_thread_s,
            network_s: net_s,
            update_s,
            wall_s: self.progress.wall_s,
            tracking_terms: detail_sum.iter().map(|s| s / total as f64).collect(),
            ended_by,
        };
        self.progress.metrics.push(m);
        self.progress
            .metrics
            .last()
            .ok_or_else(|| TrainError::Invalid("no metrics".into()))
    }

    /// Serialise the complete training state (see the module docs).
    pub fn resume_bytes(&self) -> Result<Vec<u8>> {
        use safetensors::tensor::{Dtype, TensorView};
        let policy = self.policy.to_checkpoint()?.to_bytes()?;
        let (physics, episodes, obs) = self.env.save_state().map_err(|source| TrainError::Env {
            iteration: self.progress.iteration,
            source,
        })?;
        let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        owned.push(("policy".into(), Dtype::U8, vec![policy.len()], policy));
        for (k, name) in self.adam.names.iter().enumerate() {
            for (which, t) in [("m", &self.adam.m[k]), ("v", &self.adam.v[k])] {
                let data = Vec::<f32>::try_from(t.flatten(0, -1).to_device(Cpu))?;
                let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
                owned.push((
                    format!("adam.{which}.{name}"),
                    Dtype::F32,
                    vec![data.len()],
                    bytes,
                ));
            }
        }
        let flat64: Vec<u8> = physics
            .iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let width = physics.first().map_or(0, Vec::len);
        owned.push((
            "env.physics".into(),
            Dtype::F64,
            vec![physics.len(), width],
            flat64,
        ));
        let flat32: Vec<u8> = obs.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
        let dim = obs.first().map_or(0, Vec::len);
        owned.push(("env.obs".into(), Dtype::F32, vec![obs.len(), dim], flat32));
        let progress = Progress {
            episodes,
            start_failures: self.env.start_failures().to_vec(),
            start_pool: self.env.start_pool().to_vec(),
            ..self.progress.clone()
        };
        let mut meta = std::collections::HashMap::new();
        meta.insert(
            "progress".to_string(),
            serde_json::to_string(&progress).map_err(|e| TrainError::Invalid(e.to_string()))?,
        );
        meta.insert(
            "config".to_string(),
            serde_json::to_string(&self.cfg).map_err(|e| TrainError::Invalid(e.to_string()))?,
        );
        let views = owned
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes)
                    .map(|v| (name.clone(), v))
                    .map_err(|e| TrainError::Invalid(format!("resume tensor {name}: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        safetensors::serialize(views, Some(meta))
            .map_err(|e| TrainError::Invalid(format!("resume file: {e}")))
    }

    /// Rebuild a trainer from [`Trainer::resume_bytes`] (the reference is loaded by the caller
    /// from the configuration's path).
    pub fn from_resume_bytes(bytes: &[u8], name: &str, reference: Reference) -> Result<Trainer> {
        let bad = |m: String| TrainError::File {
            path: name.into(),
            message: m,
        };
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| bad(format!("not a resume file: {e}")))?;
        let meta = header
            .metadata()
            .clone()
            .ok_or_else(|| bad("no metadata".into()))?;
        let get = |k: &str| {
            meta.get(k)
                .ok_or_else(|| bad(format!("metadata `{k}` missing")))
        };
        let cfg: TrainConfig = serde_json::from_str(get("config")?)
            .map_err(|e| bad(format!("metadata `config`: {e}")))?;
        let progress: Progress = serde_json::from_str(get("progress")?)
            .map_err(|e| bad(format!("metadata `progress`: {e}")))?;
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("tensors: {e}")))?;
        let tensor = |k: &str| st.tensor(k).map_err(|e| bad(format!("tensor `{k}`: {e}")));
        let policy = Policy::from_checkpoint(&Checkpoint::from_bytes(
            tensor("policy")?.data(),
            &format!("{name}: policy"),
        )?)?;
        let mut t =
            Trainer::with_start_pool(cfg, reference, Some(policy), progress.start_pool.clone())?;
        let f32s = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        for k in 0..t.adam.names.len() {
            let name = t.adam.names[k].clone();
            let shape = t.adam.params[k].size();
            for which in ["m", "v"] {
                let data = f32s(tensor(&format!("adam.{which}.{name}"))?.data());
                let restored = Tensor::from_slice(&data)
                    .view(shape.as_slice())
                    .to_device(t.policy.device());
                if which == "m" {
                    t.adam.m[k] = restored;
                } else {
                    t.adam.v[k] = restored;
                }
            }
        }
        t.adam.step = progress.adam_step;
        t.adam.actor_step = progress.adam_actor_step.unwrap_or(progress.adam_step);
        let phys = tensor("env.physics")?;
        let width = phys.shape().get(1).copied().unwrap_or(0);
        let values: Vec<f64> = phys
            .data()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect();
        let physics: Vec<Vec<f64>> = values.chunks(width.max(1)).map(<[f64]>::to_vec).collect();
        let obs_t = tensor("env.obs")?;
        let dim = obs_t.shape().get(1).copied().unwrap_or(0);
        let obs: Vec<Vec<f32>> = f32s(obs_t.data())
            .chunks(dim.max(1))
            .map(<[f32]>::to_vec)
            .collect();
        t.env
            .set_start_failures(&progress.start_failures)
            .map_err(|source| TrainError::Env {
                iteration: progress.iteration,
                source,
            })?;
        t.env
            .restore_state(&physics, &progress.episodes, &obs)
            .map_err(|source| TrainError::Env {
                iteration: progress.iteration,
                source,
            })?;
        t.progress = Progress {
            episodes: Vec::new(),
            start_pool: Vec::new(),
            ..progress
        };
        Ok(t)
    }
}

/// Write bytes atomically.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let mut f = std::fs::File::create(&tmp).map_err(|e| file_err(&tmp, e))?;
    f.write_all(bytes).map_err(|e| file_err(&tmp, e))?;
    f.sync_all().map_err(|e| file_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| file_err(path, e))
}

/// A run folder.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// Its path.
    pub path: PathBuf,
}

impl RunDir {
    /// `config.json`.
    pub fn config(&self) -> PathBuf {
        self.path.join("config.json")
    }
    /// `resume.safetensors`.
    pub fn resume(&self) -> PathBuf {
        self.path.join("resume.safetensors")
    }
    /// `metrics.csv`.
    pub fn metrics(&self) -> PathBuf {
        self.path.join("metrics.csv")
    }
    /// `curves.png`.
    pub fn curves(&self) -> PathBuf {
        self.path.join("curves.png")
    }
    /// The checkpoint of an iteration.
    pub fn checkpoint(&self, iteration: usize) -> PathBuf {
        self.path
            .join("checkpoints")
            .join(format!("iter_{iteration:06}.safetensors"))
    }
    /// `best.safetensors`: the policy of the tracking stage's best in-run evaluation
    /// ([`EvalPoint::better_than`]).
    pub fn best(&self) -> PathBuf {
        self.path.join("best.safetensors")
    }
    /// The run's policy for what follows it (a later stage, an evaluation, an export): its best
    /// in-run evaluation's checkpoint where it kept one, else its newest checkpoint. PPO at
    /// small batches oscillates — the measured tracker on the real clip's first second went from
    /// 91 % survival at iteration 140 to 0 % at 150 — so the last iteration is not the best.
    pub fn policy_checkpoint(&self) -> Option<PathBuf> {
        let best = self.best();
        if best.is_file() {
            Some(best)
        } else {
            self.latest_checkpoint()
        }
    }
    /// The newest checkpoint, if any.
    pub fn latest_checkpoint(&self) -> Option<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(self.path.join("checkpoints"))
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
            .collect();
        v.sort();
        v.pop()
    }
}

/// Write the metrics CSV and the curves PNG.
pub fn write_metrics(
    run: &RunDir,
    metrics: &[Metrics],
    term_names: &[String],
    tracking_names: &[&str],
) -> Result<()> {
    let mut s = metrics_header(term_names, tracking_names);
    s.push('\n');
    for m in metrics {
        s.push_str(&m.csv_row());
        s.push('\n');
    }
    write_atomic(&run.metrics(), s.as_bytes())?;
    let series = |name: &str, f: &dyn Fn(&Metrics) -> f64, color: usize| plot::Series {
        name: name.into(),
        points: metrics.iter().map(|m| (m.iteration as f64, f(m))).collect(),
        color: plot::PALETTE[color % plot::PALETTE.len()],
    };
    let chart = |title: &str, y: &str, s: Vec<plot::Series>| plot::Chart {
        title: title.into(),
        x_label: "iteration".into(),
        y_label: y.into(),
        series: s,
    };
    let charts = vec![
        chart(
            "Mean tracking reward per step",
            "reward",
            vec![series("reward", &|m| m.mean_reward, 0)],
        ),
        chart(
            "Tracking terms exp(-k e)",
            "term",
            (0..4)
                .map(|k| series(TERMS[k], &move |m: &Metrics| m.terms[k], k))
                .collect(),
        ),
        chart(
            "Episodes",
            "steps",
            vec![series("length", &|m| m.episode_length, 2)],
        ),
        chart(
            "Fall rate",
            "fraction",
            vec![series("fall rate", &|m| m.fall_rate, 3)],
        ),
        chart(
            "PPO",
            "value",
            vec![
                series("approx KL x100", &|m| 100.0 * m.approx_kl, 4),
                series("clip fraction", &|m| m.clip_fraction, 5),
                series("entropy / 100", &|m| m.entropy / 100.0, 6),
            ],
        ),
        chart(
            "Throughput",
            "env steps / s",
            vec![series("collection", &|m| m.env_steps_per_s, 7)],
        ),
    ];
    let mut charts = charts;
    if !term_names.is_empty() {
        charts.push(chart(
            "Task reward and success",
            "value",
            vec![
                series("task reward", &|m| m.task_reward, 0),
                series("success rate", &|m| m.success_rate, 2),
            ],
        ));
        charts.push(chart(
            "Task terms (mean value)",
            "term",
            (0..term_names.len())
                .map(|k| {
                    series(
                        &term_names[k],
                        &move |m: &Metrics| m.task_terms.get(k).copied().unwrap_or(0.0),
                        k,
                    )
                })
                .collect(),
        ));
    }
    plot::line_charts(&run.curves(), &charts, 2).map_err(|e| file_err(&run.curves(), e))
}

/// Save everything of a trainer into its run folder: resume state, a policy checkpoint,
/// metrics and curves.
pub fn save(run: &RunDir, t: &Trainer) -> Result<()> {
    let ck_dir = run.path.join("checkpoints");
    std::fs::create_dir_all(&ck_dir).map_err(|e| file_err(&ck_dir, e))?;
    let ck = stage_checkpoint(t)?;
    let path = run.checkpoint(t.iteration());
    write_atomic(&path, &ck.to_bytes()?)?;
    write_atomic(&run.resume(), &t.resume_bytes()?)?;
    write_metrics(
        run,
        t.metrics(),
        t.env.task_term_names(),
        &t.env.tracking_term_names(),
    )
}

/// Whether a stage keeps its best in-run evaluation's policy as `best.safetensors`: the
/// tracking stages, whose in-run evaluation (following the reference from the first frame) is
/// their objective. The completion stages' objective is the task's success, which the sweep
/// and the ablations measure on their last checkpoint.
pub fn keeps_best(stage: Stage) -> bool {
    matches!(stage, Stage::Track | Stage::FinetuneStart)
}

/// Write the trainer's policy as the run's `best.safetensors`.
pub fn save_best(run: &RunDir, t: &Trainer) -> Result<()> {
    let mut ck = stage_checkpoint(t)?;
    ck.extra.insert("best".into(), "in-run evaluation".into());
    write_atomic(&run.best(), &ck.to_bytes()?)
}

/// The trainer's policy as a checkpoint, with the stage, iteration, seed and reference it came
/// from in its metadata.
fn stage_checkpoint(t: &Trainer) -> Result<Checkpoint> {
    let mut ck = t.policy.to_checkpoint()?;
    ck.extra = BTreeMap::from([
        ("stage".into(), format!("{:?}", t.cfg.stage)),
        ("iteration".into(), t.iteration().to_string()),
        ("seed".into(), t.cfg.seed.to_string()),
        ("reference".into(), t.cfg.reference.display().to_string()),
    ]);
    Ok(ck)
}

/// Load a run's reference.
pub fn load_reference(cfg: &TrainConfig) -> Result<Reference> {
    read_reference(&cfg.reference)
}

/// Read a reference: a tracc reference file, or a 36-column G1 CSV at 30 fps (`.csv`).
pub fn read_reference(p: &Path) -> Result<Reference> {
    Reference::read_any(p).map_err(|e| TrainError::Invalid(e.to_string()))
}

/// Start a stage in `run` (or resume it when `run` holds a resume file), and run it to its
/// configured iterations; `on_iteration` sees each iteration's metrics.
pub fn run_stage(
    run: &RunDir,
    cfg: TrainConfig,
    init: Option<Policy>,
    on_iteration: impl FnMut(&Metrics, &TrainConfig),
) -> Result<Trainer> {
    run_stage_from(run, cfg, init, Vec::new(), on_iteration)
}

/// As [`run_stage`], with the start states of a [`ResetMode::StatePool`] stage (used when the
/// stage starts; a resumed stage has them in its resume file).
pub fn run_stage_from(
    run: &RunDir,
    cfg: TrainConfig,
    init: Option<Policy>,
    pool: Vec<crate::env::StartState>,
    mut on_iteration: impl FnMut(&Metrics, &TrainConfig),
) -> Result<Trainer> {
    std::fs::create_dir_all(&run.path).map_err(|e| file_err(&run.path, e))?;
    let mut trainer = if run.resume().is_file() {
        let bytes = std::fs::read(run.resume()).map_err(|e| file_err(&run.resume(), e))?;
        let saved: TrainConfig = {
            let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
                .map_err(|e| file_err(&run.resume(), e))?;
            let meta = header.metadata().clone().unwrap_or_default();
            serde_json::from_str(meta.get("config").map_or("", String::as_str))
                .map_err(|e| file_err(&run.resume(), e))?
        };
        let reference = load_reference(&saved)?;
        let mut t =
            Trainer::from_resume_bytes(&bytes, &run.resume().display().to_string(), reference)?;
        // A resumed run may be extended.
        t.cfg.iterations = cfg.iterations.max(t.cfg.iterations);
        t
    } else {
        // A fresh start in a used folder: an earlier run's best policy is not this run's.
        if run.best().is_file() {
            std::fs::remove_file(run.best()).map_err(|e| file_err(&run.best(), e))?;
        }
        let reference = load_reference(&cfg)?;
        let json =
            serde_json::to_string_pretty(&cfg).map_err(|e| TrainError::Invalid(e.to_string()))?;
        write_atomic(&run.config(), json.as_bytes())?;
        Trainer::with_start_pool(cfg, reference, init, pool)?
    };
    while trainer.iteration() < trainer.cfg.iterations && !trainer.out_of_time() {
        trainer.iterate()?;
        if let Some(m) = trainer.metrics().last() {
            on_iteration(m, &trainer.cfg);
        }
        let it = trainer.iteration();
        let last = it == trainer.cfg.iterations || trainer.out_of_time();
        let every = trainer.cfg.eval_every;
        if every > 0 && (it % every == 0 || last) {
            trainer.evaluate_now()?;
            write_evals(run, &trainer.progress.evals)?;
            if keeps_best(trainer.cfg.stage) && trainer.latest_eval_is_best() {
                save_best(run, &trainer)?;
            }
        }
        if it % trainer.cfg.checkpoint_every.max(1) == 0 || last {
            save(run, &trainer)?;
        }
    }
    Ok(trainer)
}

/// Write the in-run evaluations as `eval.csv` and `eval.png` (survival and tracking-lost time
/// against training wall time and env steps, and the share each termination rule ended).
pub fn write_evals(run: &RunDir, evals: &[EvalPoint]) -> Result<()> {
    let mut s = String::from(
        "iteration,env_steps,wall_s,horizon_s,episodes,survival,lost_mean_s,lost_first_s,mean_return",
    );
    for r in crate::env::Rule::ALL {
        s.push_str(",end.");
        s.push_str(r.name());
    }
    s.push('\n');
    for e in evals {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}",
            e.iteration,
            e.env_steps,
            e.wall_s,
            e.horizon_s,
            e.episodes,
            e.survival,
            e.lost_mean_s,
            e.lost_first_s,
            e.mean_return
        ));
        for k in 0..crate::env::Rule::ALL.len() {
            s.push_str(&format!(",{}", e.ended_by.get(k).copied().unwrap_or(0)));
        }
        s.push('\n');
    }
    let csv = run.path.join("eval.csv");
    write_atomic(&csv, s.as_bytes())?;
    let png = run.path.join("eval.png");
    let pts = |f: &dyn Fn(&EvalPoint) -> f64| -> Vec<(f64, f64)> {
        evals.iter().map(|e| (e.wall_s / 60.0, f(e))).collect()
    };
    let series = |name: &str, points: Vec<(f64, f64)>, color: usize| plot::Series {
        name: name.into(),
        points,
        color: plot::PALETTE[color % plot::PALETTE.len()],
    };
    let rules: Vec<plot::Series> = crate::env::Rule::ALL
        .iter()
        .enumerate()
        .filter(|(k, _)| {
            evals
                .iter()
                .any(|e| e.ended_by.get(*k).copied().unwrap_or(0) > 0)
        })
        .map(|(k, r)| {
            series(
                r.name(),
                pts(&move |e: &EvalPoint| {
                    e.ended_by.get(k).copied().unwrap_or(0) as f64 / e.episodes.max(1) as f64
                }),
                k,
            )
        })
        .collect();
    let charts = vec![
        plot::Chart {
            title: "Survival from the first frame".into(),
            x_label: "training wall time, min".into(),
            y_label: "share of episodes".into(),
            series: vec![series("survival", pts(&|e| e.survival), 0)],
        },
        plot::Chart {
            title: "Tracking lost at (terminated episodes)".into(),
            x_label: "training wall time, min".into(),
            y_label: "episode time, s".into(),
            series: vec![
                series("mean", pts(&|e| e.lost_mean_s), 1),
                series("first", pts(&|e| e.lost_first_s), 2),
                series("horizon", pts(&|e| e.horizon_s), 3),
            ],
        },
        plot::Chart {
            title: "Episodes ended by each rule".into(),
            x_label: "training wall time, min".into(),
            y_label: "share of episodes".into(),
            series: rules,
        },
        plot::Chart {
            title: "Survival against env steps".into(),
            x_label: "env steps, millions".into(),
            y_label: "share of episodes".into(),
            series: vec![series(
                "survival",
                evals
                    .iter()
                    .map(|e| (e.env_steps as f64 / 1e6, e.survival))
                    .collect(),
                0,
            )],
        },
    ];
    plot::line_charts(&png, &charts, 2).map_err(|e| file_err(&png, e))
}

/// Flatten the policy's parameters (tests compare iterates bit for bit).
pub fn parameter_bits(policy: &Policy) -> Result<Vec<u32>> {
    let c = policy.to_checkpoint()?;
    Ok(c.params
        .values()
        .flat_map(|p| p.data.iter().map(|x| x.to_bits()))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(horizon_s: f64, survival: f64, lost_mean_s: f64) -> EvalPoint {
        EvalPoint {
            iteration: 0,
            env_steps: 0,
            wall_s: 0.0,
            horizon_s,
            episodes: 32,
            survival,
            lost_mean_s,
            lost_first_s: lost_mean_s,
            mean_return: 0.0,
            ended_by: Vec::new(),
        }
    }

    #[test]
    fn the_best_evaluation_is_the_longest_mean_tracked_time_then_the_higher_survival() {
        // 91 % of a 1 s horizon held beats none of it (the demo excerpt's oscillation).
        assert!(point(1.0, 0.91, 0.9).better_than(&point(1.0, 0.0, 0.84)));
        assert!(!point(1.0, 0.0, 0.84).better_than(&point(1.0, 0.91, 0.9)));
        // A later horizon lost early does not beat a shorter one held.
        assert!(point(1.0, 1.0, 1.0).better_than(&point(1.5, 0.0, 0.9)));
        assert!(point(2.5, 0.5, 1.6).mean_tracked_s() > point(1.5, 1.0, 1.5).mean_tracked_s());
        // Equal tracked time: the higher survival; an equal point is not better.
        assert!(point(2.0, 0.5, 1.0).better_than(&point(2.0, 0.25, 1.3333333333333333)));
        assert!(!point(1.0, 0.5, 0.8).better_than(&point(1.0, 0.5, 0.8)));
        // NaN is never better.
        assert!(!point(1.0, f64::NAN, 0.8).better_than(&point(1.0, 0.5, 0.8)));
    }

    /// A synthetic crouch of `duration_s` saved into a fresh temporary folder
    /// `tracc-NAME-PID`: (reference, folder, file).
    fn saved_crouch(duration_s: f64, name: &str) -> (Reference, PathBuf, PathBuf) {
        let reference = motion::synthetic::crouch(duration_s, 0.1, 30.0).expect("crouch");
        let dir = std::env::temp_dir().join(format!("tracc-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("crouch.ref");
        reference.save(&path).unwrap();
        (reference, dir, path)
    }

    #[test]
    fn a_tracking_run_keeps_its_best_evaluation_and_hands_it_on() {
        let (_, dir, path) = saved_crouch(1.0, "best");
        let run = RunDir {
            path: dir.join("run"),
        };
        assert_eq!(run.policy_checkpoint(), None, "nothing yet");
        let mut cfg = TrainConfig::preset(Preset::Tiny, Stage::Track, Task::Flat, &path);
        cfg.iterations = 3;
        cfg.eval_every = 1;
        cfg.eval_episodes = 2;
        let t = run_stage(&run, cfg.clone(), None, |_, _| {}).expect("stage");
        assert!(
            run.best().is_file(),
            "the first evaluation is the best so far"
        );
        let best = Policy::load(&run.best()).expect("best loads");
        let evals = &t.progress.evals;
        assert_eq!(evals.len(), 3);
        // The saved best is the last evaluation that beat every earlier one.
        let k = (0..evals.len())
            .rev()
            .find(|&k| evals[..k].iter().all(|e| evals[k].better_than(e)))
            .unwrap();
        let ck = Policy::load(&run.checkpoint(evals[k].iteration)).expect("checkpoint");
        assert_eq!(
            parameter_bits(&best).unwrap(),
            parameter_bits(&ck).unwrap(),
            "best.safetensors is iteration {}'s policy",
            evals[k].iteration
        );
        assert_eq!(run.policy_checkpoint(), Some(run.best()));
        // A completion stage keeps none: its objective is the task, measured after it.
        assert!(keeps_best(Stage::FinetuneStart) && !keeps_best(Stage::Unified));
        // A fresh start in the same folder (no resume file) drops the earlier run's best.
        std::fs::remove_file(run.resume()).unwrap();
        let mut fresh = cfg.clone();
        fresh.eval_every = 0;
        run_stage(&run, fresh, None, |_, _| {}).expect("fresh stage");
        assert!(
            !run.best().is_file(),
            "a stale best.safetensors is not handed on"
        );
        assert_eq!(run.policy_checkpoint(), run.latest_checkpoint());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_exploration_bound_holds_the_std_and_caps_an_inherited_one() {
        let (reference, dir, path) = saved_crouch(1.0, "std-cap");
        let mut cfg = TrainConfig::preset(Preset::Tiny, Stage::Track, Task::Flat, &path);
        // A strong entropy bonus and a large step: the std rises unless bounded.
        cfg.ppo.entropy_coef = 10.0;
        cfg.ppo.learning_rate = 1e-2;
        cfg.policy.init_log_std = 0.5f64.ln();
        let max_std = |t: &Trainer| -> f64 {
            let v: Vec<f32> = Vec::try_from(t.policy.log_std.exp()).unwrap();
            v.iter().copied().fold(f32::MIN, f32::max).into()
        };
        let mut free = Trainer::new(cfg.clone(), reference.clone(), None).expect("free");
        free.iterate().expect("iterate");
        assert!(
            max_std(&free) > 0.51,
            "unbounded std rose to {}",
            max_std(&free)
        );
        let mut bounded_cfg = cfg.clone();
        bounded_cfg.ppo.max_action_std = Some(0.5);
        let mut bounded =
            Trainer::new(bounded_cfg.clone(), reference.clone(), None).expect("bounded");
        bounded.iterate().expect("iterate");
        assert!(max_std(&bounded) <= 0.5 + 1e-6, "{}", max_std(&bounded));
        // A stage inheriting the wider policy starts at the bound.
        let wide = Policy::from_checkpoint(&free.policy.to_checkpoint().unwrap()).expect("copy");
        let inherited = Trainer::new(bounded_cfg, reference, Some(wide)).expect("inherited");
        assert!(max_std(&inherited) <= 0.5 + 1e-6, "{}", max_std(&inherited));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_curriculum_promotes_on_a_passing_evaluation_and_stops_at_the_reference_end() {
        let c = Curriculum::DEFAULT;
        assert_eq!(
            c.after_evaluation(1.0, 0.79, 2.5),
            1.0,
            "below the bar: unchanged"
        );
        assert_eq!(c.after_evaluation(1.0, 0.8, 2.5), 1.5);
        assert_eq!(c.after_evaluation(2.0, 1.0, 2.5), 2.5);
        assert_eq!(c.after_evaluation(2.5, 1.0, 2.5), 2.5, "complete");
        // A run starts at the first horizon, not at the reference's end.
        let (reference, dir, path) = saved_crouch(2.0, "curriculum");
        let mut cfg = TrainConfig::preset(Preset::Tiny, Stage::Track, Task::Flat, &path);
        cfg.curriculum = Some(c);
        assert!(cfg.validate(2.0).unwrap_err().contains("eval_every"));
        cfg.eval_every = 1;
        cfg.eval_episodes = 2;
        let mut t = Trainer::new(cfg, reference, None).expect("trainer");
        assert_eq!(t.horizon_s(), Some(1.0));
        t.iterate().expect("iterate");
        // An untrained tiny policy holds the crouch's first second (its 10 cm are slow): the
        // evaluation runs to the horizon and promotes it.
        let p = t.evaluate_now().expect("evaluation").clone();
        assert_eq!(p.horizon_s, 1.0, "evaluated up to the horizon");
        assert_eq!(p.survival, 1.0, "{p:?}");
        assert_eq!(t.horizon_s(), Some(1.5));
        assert_eq!(
            t.env.config().horizon_s,
            Some(1.5),
            "the worlds' horizon moved too"
        );
        // The next evaluation runs to 1.5 s and moves on only if it holds.
        let p = t.evaluate_now().expect("evaluation").clone();
        assert_eq!(p.horizon_s, 1.5);
        assert_eq!(
            t.horizon_s(),
            Some(c.after_evaluation(1.5, p.survival, 2.0))
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn levers_parse_apply_and_validate_and_unknown_ones_are_named() {
        assert_eq!(Lever::parse_list("all").unwrap(), Lever::ALL.to_vec());
        assert_eq!(Lever::parse_list("none").unwrap(), Vec::<Lever>::new());
        assert_eq!(
            Lever::parse_list("all,-reward,-critic").unwrap().len(),
            Lever::ALL.len() - 2
        );
        assert_eq!(
            Lever::parse_list("mlp, rich-reference").unwrap(),
            vec![Lever::Mlp, Lever::RichReference]
        );
        let e = Lever::parse_list("all,-rewards").unwrap_err();
        assert!(
            e.contains("unknown lever `rewards`") && e.contains("rich-reference"),
            "{e}"
        );
        let base = TrainConfig::preset(
            Preset::SmallMethod,
            Stage::Track,
            Task::BoxJump,
            Path::new("x"),
        );
        for lever in Lever::ALL {
            let mut cfg = base.clone();
            lever.apply(&mut cfg);
            assert_ne!(cfg, base, "{lever:?} changes the configuration");
            cfg.validate(10.0)
                .unwrap_or_else(|e| panic!("{lever:?}: {e}"));
        }
        let mut all = base.clone();
        for lever in Lever::ALL {
            lever.apply(&mut all);
        }
        all.validate(10.0).expect("every lever together");
        assert_eq!(all.policy.arch, policy_export::config::Arch::Mlp);
        assert_eq!(
            all.policy.reference_dim,
            g1_model::contract::RICH_REFERENCE_DIM
        );
        assert_eq!(
            all.policy.critic_extra_dim,
            crate::tracking::CRITIC_EXTRA_DIM
        );
        assert!(all.tracking.critic_extra);
        // A network that does not read the environment's reference block is refused by name.
        let mut bad = base.clone();
        bad.tracking.reference_block = g1_model::contract::ReferenceBlock::Rich;
        let e = bad.validate(10.0).unwrap_err();
        assert!(e.contains("policy.reference_dim"), "{e}");
    }

    /// A run folder's `config.json` written before the recipe's settings existed loads with the
    /// method's values for them; a bad value in one of them is refused naming it.
    #[test]
    fn an_older_run_config_loads_with_the_method_settings_and_bad_new_fields_are_named() {
        let cfg = TrainConfig::preset(
            Preset::SmallMethod,
            Stage::Track,
            Task::BoxJump,
            Path::new("x"),
        );
        let mut v = serde_json::to_value(&cfg).unwrap();
        let o = v.as_object_mut().unwrap();
        for k in ["eval_every", "eval_episodes", "max_wall_s"] {
            assert!(o.remove(k).is_some(), "{k}");
        }
        let t = o["tracking"].as_object_mut().unwrap();
        for k in [
            "reward_terms",
            "terminations",
            "start_noise",
            "critic_extra",
            "reference_block",
        ] {
            assert!(t.remove(k).is_some(), "{k}");
        }
        let p = o["policy"].as_object_mut().unwrap();
        for k in ["arch", "critic_extra_dim"] {
            assert!(p.remove(k).is_some(), "{k}");
        }
        let old: TrainConfig = serde_json::from_value(v.clone()).expect("an older config loads");
        assert_eq!(old.tracking, cfg.tracking);
        assert_eq!(old.policy, cfg.policy);
        assert_eq!(old.eval_every, 0, "older runs had no in-run evaluation");
        let mut bad = v.clone();
        bad["tracking"]["reference_block"] = "richer".into();
        let e = serde_json::from_value::<TrainConfig>(bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown reference block `richer`"), "{e}");
        let mut bad = v;
        bad["tracking"]["terminations"] =
            serde_json::json!({"kind": "anchor", "anchor_height_m": 0.25});
        let e = serde_json::from_value::<TrainConfig>(bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("gravity_z"), "{e}");
    }

    /// Every preset of every stage, with and without each task's bundled spec, is valid, and
    /// each bad value is refused naming its field.
    #[test]
    fn presets_validate_and_each_bad_field_is_named() {
        let reference = Path::new("unused.ref");
        for preset in [
            Preset::Tiny,
            Preset::Small,
            Preset::SmallMethod,
            Preset::Paper,
        ] {
            for stage in [Stage::Track, Stage::FinetuneStart] {
                let cfg = TrainConfig::preset(preset, stage, Task::Flat, reference);
                cfg.validate(10.0)
                    .unwrap_or_else(|e| panic!("{preset:?} {stage:?}: {e}"));
            }
            for task in Task::ALL.into_iter().filter(|t| *t != Task::Flat) {
                let spec = task::TaskSpec::bundled(task).expect("bundled spec");
                for stage in [
                    Stage::Track,
                    Stage::SelectReward,
                    Stage::Unified,
                    Stage::TaskOnly,
                    Stage::Completion,
                ] {
                    let cfg =
                        TrainConfig::preset(preset, stage, task, reference).with_spec(spec.clone());
                    cfg.validate(10.0)
                        .unwrap_or_else(|e| panic!("{preset:?} {stage:?} {task}: {e}"));
                }
            }
        }
        let good = TrainConfig::preset(Preset::Tiny, Stage::Track, Task::Flat, reference);
        type Edit = fn(&mut TrainConfig);
        let cases: [(&str, Edit); 14] = [
            ("n_envs", |c| c.n_envs = 0),
            ("threads", |c| c.threads = 0),
            ("torch_threads", |c| c.torch_threads = 0),
            ("rollout_steps", |c| c.rollout_steps = 0),
            ("iterations", |c| c.iterations = 0),
            ("checkpoint_every", |c| c.checkpoint_every = 0),
            ("reward_scale", |c| c.reward_scale = f64::NAN),
            ("ppo.epochs", |c| c.ppo.epochs = 0),
            ("ppo.clip", |c| c.ppo.clip = 0.0),
            ("ppo.learning_rate", |c| c.ppo.learning_rate = 0.0),
            ("ppo.gamma", |c| c.ppo.gamma = 1.5),
            ("tracking.rsi_prefix", |c| c.tracking.rsi_prefix = -0.1),
            ("policy", |c| c.policy.heads = 0),
            ("task", |c| c.task = "moonwalk".into()),
        ];
        for (field, edit) in cases {
            let mut bad = good.clone();
            edit(&mut bad);
            let e = bad.validate(10.0).expect_err(field);
            assert!(e.contains(field), "{field}: {e}");
        }
        // Against the reference: a release window past its end.
        let spec = task::TaskSpec::bundled(Task::KickTarget).expect("spec");
        let c = TrainConfig::preset(Preset::Tiny, Stage::Unified, Task::KickTarget, reference)
            .with_spec(spec);
        assert!(c.validate(0.5).expect_err("short clip").contains("release"));
        let mut c2 = c.clone();
        c2.candidate = Some("no-such-candidate".into());
        assert!(
            c2.validate(10.0)
                .expect_err("candidate")
                .contains("candidate")
        );
    }

    fn setup(name: &str) -> (RunDir, TrainConfig) {
        let dir = std::env::temp_dir().join(format!("tracc-train-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let reference = dir.join("crouch.ref");
        motion::synthetic::crouch(1.0, 0.1, 30.0)
            .unwrap()
            .save(&reference)
            .unwrap();
        let mut cfg = TrainConfig::preset(Preset::Tiny, Stage::Track, Task::Flat, &reference);
        cfg.threads = 2;
        cfg.torch_threads = 1;
        cfg.checkpoint_every = 1;
        (
            RunDir {
                path: dir.join("run"),
            },
            cfg,
        )
    }

    #[test]
    fn same_seed_same_iterates_and_a_resumed_run_continues_exactly() {
        let (run, cfg) = setup("resume");
        // Uninterrupted: 3 iterations.
        let reference = load_reference(&cfg).unwrap();
        let mut a = Trainer::new(cfg.clone(), reference.clone(), None).unwrap();
        for _ in 0..3 {
            a.iterate().unwrap();
        }
        // Same seed, again (physics on 1 thread this time): bit-identical.
        let mut one_thread = cfg.clone();
        one_thread.threads = 1;
        let mut b = Trainer::new(one_thread, reference, None).unwrap();
        for _ in 0..3 {
            b.iterate().unwrap();
        }
        assert_eq!(
            parameter_bits(&a.policy).unwrap(),
            parameter_bits(&b.policy).unwrap()
        );
        assert_eq!(
            a.metrics()[2].mean_reward.to_bits(),
            b.metrics()[2].mean_reward.to_bits()
        );
        // Killed after iteration 2 (its checkpoint written), then resumed to 3.
        let mut two = cfg.clone();
        two.iterations = 2;
        run_stage(&run, two, None, |_, _| {}).unwrap();
        assert!(run.checkpoint(2).is_file() && run.resume().is_file());
        let resumed = run_stage(&run, cfg, None, |_, _| {}).unwrap();
        assert_eq!(resumed.iteration(), 3);
        assert_eq!(
            parameter_bits(&resumed.policy).unwrap(),
            parameter_bits(&a.policy).unwrap(),
            "the resumed run's next iterate differs from the uninterrupted run's"
        );
        let csv = std::fs::read_to_string(run.metrics()).unwrap();
        assert_eq!(csv.lines().count(), 4, "{csv}");
        assert!(run.curves().is_file());
        let _ = std::fs::remove_dir_all(run.path.parent().unwrap());
    }

    /// Each variable's bits, by VarStore name, split into (critic, actor).
    fn bits_by_part(policy: &Policy) -> (Vec<u32>, Vec<u32>) {
        let c = policy.to_checkpoint().unwrap();
        let (mut critic, mut actor) = (Vec::new(), Vec::new());
        for (name, p) in &c.params {
            let bits = p.data.iter().map(|x| x.to_bits());
            if is_critic_variable(name) {
                critic.extend(bits);
            } else {
                actor.extend(bits);
            }
        }
        assert!(!critic.is_empty() && !actor.is_empty());
        (critic, actor)
    }

    #[test]
    fn a_critic_warm_up_leaves_the_actor_and_rate_exact_and_resumes_exactly() {
        let (run, mut cfg) = setup("warmup");
        cfg.ppo.critic_warmup_iterations = 2;
        cfg.ppo.learning_rate = 1e-3;
        cfg.ppo.schedule = ppo::LrSchedule::rsl_rl(0.01);
        let reference = load_reference(&cfg).unwrap();
        let mut a = Trainer::new(cfg.clone(), reference.clone(), None).unwrap();
        let (critic0, actor0) = bits_by_part(&a.policy);
        for it in 1..=2 {
            let m = a.iterate().unwrap().clone();
            let (critic, actor) = bits_by_part(&a.policy);
            assert_eq!(
                actor, actor0,
                "iteration {it}: the actor moved in the warm-up"
            );
            assert_ne!(critic, critic0, "iteration {it}: the critic did not train");
            assert_eq!(
                m.learning_rate, 1e-3,
                "the rate is not adapted in the warm-up"
            );
            assert!(m.approx_kl.abs() < 1e-9 && m.clip_fraction == 0.0, "{m:?}");
        }
        let per_iteration = (cfg.ppo.epochs * cfg.ppo.minibatches) as i64;
        assert_eq!((a.adam.step, a.adam.actor_step), (2 * per_iteration, 0));
        let m = a.iterate().unwrap().clone();
        assert_ne!(
            bits_by_part(&a.policy).1,
            actor0,
            "the actor trains after it"
        );
        assert!(m.approx_kl > 0.0);
        assert_eq!(
            a.adam.actor_step, per_iteration,
            "the actor's own step count"
        );
        // Without the warm-up the actor moves at once.
        let mut plain_cfg = cfg.clone();
        plain_cfg.ppo.critic_warmup_iterations = 0;
        let mut plain = Trainer::new(plain_cfg, reference, None).unwrap();
        plain.iterate().unwrap();
        assert_ne!(bits_by_part(&plain.policy).1, actor0);
        // Killed inside the warm-up, resumed past it: the uninterrupted run's bits.
        let mut one = cfg.clone();
        one.iterations = 1;
        run_stage(&run, one, None, |_, _| {}).unwrap();
        let resumed = run_stage(&run, cfg, None, |_, _| {}).unwrap();
        assert_eq!(resumed.iteration(), 3);
        assert_eq!(
            parameter_bits(&resumed.policy).unwrap(),
            parameter_bits(&a.policy).unwrap(),
            "the resumed warm-up run differs from the uninterrupted one"
        );
        let _ = std::fs::remove_dir_all(run.path.parent().unwrap());
    }

    #[test]
    fn domain_randomisation_is_recorded_in_the_run_and_a_randomised_run_resumes_exactly() {
        let (run, mut cfg) = setup("domain");
        // The method's presets train without it.
        assert!(!cfg.tracking.domain_randomization.is_active());
        let paper = TrainConfig::preset(Preset::Paper, Stage::Track, Task::Flat, &cfg.reference);
        assert!(!paper.tracking.domain_randomization.is_active());
        cfg.tracking.domain_randomization = crate::domain::DomainRandomization::robot();
        let reference = load_reference(&cfg).unwrap();
        let mut a = Trainer::new(cfg.clone(), reference, None).unwrap();
        for _ in 0..3 {
            a.iterate().unwrap();
        }
        let mut two = cfg.clone();
        two.iterations = 2;
        run_stage(&run, two, None, |_, _| {}).unwrap();
        // config.json and the resume file both carry the settings.
        let written: TrainConfig =
            serde_json::from_str(&std::fs::read_to_string(run.config()).unwrap()).unwrap();
        assert_eq!(written.tracking, cfg.tracking);
        let bytes = std::fs::read(run.resume()).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().clone().unwrap();
        let saved: TrainConfig = serde_json::from_str(&meta["config"]).unwrap();
        assert_eq!(saved.tracking, cfg.tracking);
        assert!(
            meta["progress"].contains("held_q_target_rad"),
            "episode draws saved"
        );
        let resumed = run_stage(&run, cfg, None, |_, _| {}).unwrap();
        assert_eq!(
            parameter_bits(&resumed.policy).unwrap(),
            parameter_bits(&a.policy).unwrap(),
            "the resumed randomised run's next iterate differs from the uninterrupted run's"
        );
        let _ = std::fs::remove_dir_all(run.path.parent().unwrap());
    }

    /// A tiny box-jump `stage` with the bundled spec on a 3 s synthetic crouch in a fresh
    /// temporary folder: (folder, spec, config).
    fn box_jump_stage(name: &str, stage: Stage) -> (PathBuf, task::TaskSpec, TrainConfig) {
        let dir = std::env::temp_dir().join(format!("tracc-train-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let reference = dir.join("crouch.ref");
        motion::synthetic::crouch(3.0, 0.1, 30.0)
            .unwrap()
            .save(&reference)
            .unwrap();
        let spec = task::TaskSpec::bundled(Task::BoxJump).unwrap();
        let cfg = TrainConfig::preset(Preset::Tiny, stage, Task::BoxJump, &reference)
            .with_spec(spec.clone());
        (dir, spec, cfg)
    }

    #[test]
    fn the_unified_stage_resumes_exactly_after_a_kill_and_logs_every_task_term() {
        let (dir, spec, mut cfg) = box_jump_stage("unified", Stage::Unified);
        cfg.tracking.after_release_s = 0.4;
        cfg.threads = 2;
        cfg.torch_threads = 1;
        cfg.rollout_steps = 16;
        assert_eq!(cfg.tracking.reward, crate::env::RewardMode::Unified);
        assert_eq!(cfg.tracking.reset, ResetMode::FirstFrame);
        let run = RunDir {
            path: dir.join("run"),
        };
        let reference_m = load_reference(&cfg).unwrap();
        let mut a = Trainer::new(cfg.clone(), reference_m, None).unwrap();
        for _ in 0..3 {
            a.iterate().unwrap();
        }
        // Task reward flows into the optimised reward: it differs from the tracking terms'.
        assert!(a.metrics().iter().all(|m| m.task_reward.is_finite()));
        let mut two = cfg.clone();
        two.iterations = 2;
        run_stage(&run, two, None, |_, _| {}).unwrap();
        let resumed = run_stage(&run, cfg, None, |_, _| {}).unwrap();
        assert_eq!(
            parameter_bits(&resumed.policy).unwrap(),
            parameter_bits(&a.policy).unwrap(),
            "the resumed unified stage differs from the uninterrupted one"
        );
        assert_eq!(
            resumed.metrics()[2].mean_reward.to_bits(),
            a.metrics()[2].mean_reward.to_bits()
        );
        let csv = std::fs::read_to_string(run.metrics()).unwrap();
        let header = csv.lines().next().unwrap();
        for t in &spec.candidates[0].terms {
            assert!(header.contains(&format!("task.{}", t.name)), "{header}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_state_pool_stage_saves_its_pool_and_resumes_exactly() {
        let (dir, _, mut cfg) = box_jump_stage("pool", Stage::Completion);
        cfg.tracking.release = crate::env::ReleaseTime::Fixed { tau_s: 0.5 };
        cfg.tracking.after_release_s = 0.3;
        cfg.tracking.reset = ResetMode::StatePool;
        cfg.tracking.reward = crate::env::RewardMode::TaskOnly;
        cfg.threads = 1;
        cfg.torch_threads = 1;
        // The pool: two worlds of a tracking env at 2 s.
        let mut src = crate::env::TrackingEnv::with_scene(
            &cfg.scene().unwrap(),
            load_reference(&cfg).unwrap(),
            crate::env::TrackingConfig {
                reset: ResetMode::FirstFrame,
                reward: crate::env::RewardMode::Tracking,
                fall_uprightness: -2.0,
                max_root_error_m: 10.0,
                max_end_effector_error_m: 10.0,
                fall_height_m: 10.0,
                ..cfg.tracking
            },
            None,
            2,
            1,
            9,
        )
        .unwrap();
        src.reset_all().unwrap();
        for _ in 0..15 {
            src.step(&[0.0; 2 * ACTION_DIM]).unwrap();
        }
        let pool = vec![src.snapshot(0).unwrap(), src.snapshot(1).unwrap()];
        assert!((pool[0].t_s - 0.5).abs() < 1e-9, "{}", pool[0].t_s);
        let run = RunDir {
            path: dir.join("run"),
        };
        let mut a = Trainer::with_start_pool(
            cfg.clone(),
            load_reference(&cfg).unwrap(),
            None,
            pool.clone(),
        )
        .unwrap();
        for _ in 0..3 {
            a.iterate().unwrap();
        }
        let mut two = cfg.clone();
        two.iterations = 2;
        run_stage_from(&run, two, None, pool, |_, _| {}).unwrap();
        // Resumed without the pool: it comes from the resume file.
        let resumed = run_stage(&run, cfg, None, |_, _| {}).unwrap();
        assert_eq!(
            parameter_bits(&resumed.policy).unwrap(),
            parameter_bits(&a.policy).unwrap()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn non_finite_rewards_or_observations_stop_training_by_name() {
        let (run, mut cfg) = setup("nan");
        cfg.tracking.sensitivities[1] = f64::NAN;
        let e = run_stage(&run, cfg.clone(), None, |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("iteration 1") && e.contains("reward term `velocity`"),
            "{e}"
        );
        assert!(!run.resume().exists(), "nothing written after a NaN");
        // A NaN joint velocity in one world is caught when observed.
        cfg.tracking.sensitivities[1] = 0.1;
        let reference = load_reference(&cfg).unwrap();
        let mut t = Trainer::new(cfg, reference, None).unwrap();
        t.env_mut().world_mut(1).unwrap().data_mut().qvel_mut()[8] = f64::NAN;
        let e = t.env_mut().reobserve().unwrap_err().to_string();
        assert!(e.contains("dq_rad_s") && e.contains("env 1"), "{e}");
        let _ = std::fs::remove_dir_all(run.path.parent().unwrap());
    }

    #[test]
    fn with_a_zero_learning_rate_the_update_sees_ratio_one() {
        let (run, cfg) = setup("ratio");
        let r = load_reference(&cfg).unwrap();
        let mut t = Trainer::new(cfg, r, None).unwrap();
        // A configured rate of 0 is refused (`validate`); this diagnostic zeroes the running one.
        t.progress.learning_rate = 0.0;
        let m = t.iterate().unwrap().clone();
        assert!(m.approx_kl.abs() < 1e-6 && m.clip_fraction == 0.0, "{m:?}");
        let _ = std::fs::remove_dir_all(run.path.parent().unwrap());
    }

    #[test]
    fn a_run_with_a_spec_logs_one_column_per_task_term_and_carries_its_window() {
        let (run, base) = setup("spec");
        let mut spec = task::TaskSpec::bundled(Task::BoxJump).unwrap();
        spec.ponr_window_s = [0.5, 0.8]; // inside the 1 s crouch
        let mut cfg =
            TrainConfig::preset(Preset::Tiny, Stage::Track, Task::BoxJump, &base.reference)
                .with_spec(spec.clone());
        cfg.threads = 1;
        cfg.torch_threads = 1;
        cfg.iterations = 1;
        assert_eq!(
            cfg.tracking.release,
            crate::env::ReleaseTime::Uniform {
                min_s: 0.5,
                max_s: 0.8
            }
        );
        let t = run_stage(&run, cfg, None, |_, _| {}).unwrap();
        assert_eq!(t.policy.ponr_window_s, Some((0.5, 0.8)));
        let csv = std::fs::read_to_string(run.metrics()).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let names: Vec<String> = spec.candidates[0]
            .terms
            .iter()
            .map(|t| format!("task.{}", t.name))
            .collect();
        let task_cols: Vec<String> = header
            .iter()
            .filter(|h| h.starts_with("task."))
            .map(|h| h.to_string())
            .collect();
        assert_eq!(task_cols, names);
        // Then the wall time, every tracking term and every termination rule, named.
        let track: Vec<&&str> = header.iter().filter(|h| h.starts_with("track.")).collect();
        assert_eq!(track.len(), crate::env::TERMS.len());
        assert!(header.contains(&"wall_s") && header.contains(&"end.anchor_height"));
        assert!(header.contains(&"task_reward") && header.contains(&"success_rate"));
        let row: Vec<f64> = lines
            .next()
            .unwrap()
            .split(',')
            .map(|x| x.parse().unwrap())
            .collect();
        assert_eq!(row.len(), header.len());
        // The robot stands before the box: the standing-height term pays, the box terms do not.
        let col = |n: &str| row[header.iter().position(|h| *h == n).unwrap()];
        assert!(col("task.standing_height") > 0.1, "{csv}");
        assert_eq!(col("task.loaded_top_contact"), 0.0);
        // A spec for another task is refused.
        let mut wrong =
            TrainConfig::preset(Preset::Tiny, Stage::Track, Task::Flat, &base.reference);
        wrong.spec = Some(spec);
        let e = Trainer::new(wrong, load_reference(&base).unwrap(), None).unwrap_err();
        assert!(e.to_string().contains("is for box-jump"), "{e}");
        let _ = std::fs::remove_dir_all(run.path.parent().unwrap());
    }
}
