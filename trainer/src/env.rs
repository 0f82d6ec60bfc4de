//! The tracking environment: N G1 worlds in a task scene following one reference motion.
//!
//! Control runs at 30 Hz over the physics of [`TrackingConfig::physics`] (by default
//! [`g1_model::mjcf::Physics::TRAINING`]: 120 Hz with the convention-gain PD as position servos;
//! [`g1_model::mjcf::Physics::REFERENCE`] is the runtime's 240 Hz explicit motor PD) on
//! [`g1_sim::BatchSim`]; observations are assembled by the shared contract
//! ([`g1_model::contract::write_observation`], the same function the runtime's controller
//! calls), actions become joint-position targets by [`g1_model::contract::action_to_targets`]
//! and motor commands with the convention gains ([`g1_model::motor::hold`]), as on the robot.
//!
//! Reward (DeepMimic style): `r = Σₘ wₘ·exp(−kₘ·eₘ) / Σₘ wₘ` over joint pose, joint velocity,
//! end effectors (hands and feet relative to the pelvis, each in its own heading frame) and root
//! (pelvis position, plus a tenth of the squared orientation error), each `eₘ` a mean-squared
//! error. Episodes end on a fall (uprightness or pelvis height), on a large root or
//! end-effector error (terminations), or at the end of the reference (a time-out, which PPO
//! bootstraps). Resets are by reference-state init — a frame drawn uniformly from the usable
//! prefix, the robot put in that frame's pose and velocity — or at the first frame only.
//!
//! **Release time τ per episode** ([`ReleaseTime`]): never (the reference is followed to its
//! end), fixed, or drawn uniformly from a window at each episode's start from the world's own
//! seeded stream, as the method does during tracking and unified training. From τ on the
//! reference block of the observation is masked, and the episode lasts until
//! `τ + after_release_s` (tracking: a short post-release window, so the network and its
//! normaliser see masked rows; task stages: completion time + the task's success hold), which
//! may run past the reference's end (the reference then holds its last frame).
//! Reference-relative terminations (pelvis below the reference, tracking loss) apply only
//! before τ; the tilt test follows [`TiltRule`] (absolute for upright tasks; relative to the
//! reference, and off after τ, for the backflip and the handstand); the task layer's fall
//! (a trunk collider on the ground, the pelvis within 0.3 m of the support) applies always.
//!
//! **Task layer**: each world has a [`task::TaskTracker`] observing every physics step (latches,
//! hold timers, contacts), which writes the task block and, given a reward candidate, its
//! terms (averaged over the control period) and the task reward; episodes report success by
//! Table IV's criteria.
//!
//! **Domain randomisation** ([`TrackingConfig::domain_randomization`], off by default; see
//! [`crate::domain`]): per episode at reset, friction, link masses, PD gains, motor latency and
//! IMU biases are drawn from the world's own stream after the reset's draws, and each
//! observation gets IMU white noise; the terms that live in the model give every world its own
//! model copy. Off, nothing is drawn and every world shares the scene's model, as before.

use crate::domain::{self, DomainEpisode, DomainRandomization, Nominal};
use g1_model::NUM_JOINTS;
use g1_model::contract::ACTION_DIM;
use g1_model::contract::{
    self, Layout, ReferenceBlock, ReferenceClock, ReferenceTargets, TiltRule, action_to_targets,
};
use g1_model::kinematics::{Frame, hands_feet};
use g1_model::mjcf::{Physics, RobotOptions, Scene, Task};
use g1_sim::{BatchSim, G1Sim, RobotState, World};
use motion::Reference;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use task::{Candidate, TaskState, TaskTracker};

use crate::tracking::{BodyMotion, BodyPoses};
pub use crate::tracking::{RewardTerms, Rule, Rules, StartNoise, Terminations};

/// Names of the tracking terms, in reward order.
pub const TERMS: [&str; 4] = ["pose", "velocity", "end_effector", "root"];

/// How episodes start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ResetMode {
    /// Reference-state init: a frame drawn uniformly from the usable prefix.
    ReferenceStateInit,
    /// Reference-state init weighted by where episodes fail ([`AdaptiveStarts`]).
    AdaptiveStateInit,
    /// The first reference frame only.
    FirstFrame,
    /// From states another policy reached ([`StartState`], set with
    /// [`TrackingEnv::set_start_pool`]): the completion policy of two-policy chaining starts
    /// where the tracker is at τ*.
    StatePool,
}

/// What an episode is rewarded for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RewardMode {
    /// `r = r_track` (the tracker stages).
    #[default]
    Tracking,
    /// The method's unified reward, `r = r_task + λ(τ, t)·r_track` with λ from the shared
    /// contract ([`ReferenceClock::tracking_weight`]); needs a reward candidate.
    Unified,
    /// `r = r_task` with the reference block masked from the episode's first step (τ is
    /// observed and masked as 0; the reference-relative terminations never apply); the episode
    /// still lasts until the drawn τ + the post-release time, as a unified episode does. The
    /// task-reward-only ablation and the completion policy of two-policy chaining.
    TaskOnly,
}

/// A saved start: where another policy's episode was at `t_s` (physics state, task state and
/// the previous action), for [`ResetMode::StatePool`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartState {
    /// Episode time of the state, s.
    pub t_s: f64,
    /// The world's physics state (`World::physics_state`).
    pub physics: Vec<f64>,
    /// The task layer's state (latches, hold timer).
    pub task: TaskState,
    /// The previous action.
    pub prev_action: Vec<f32>,
}

/// Failure-weighted start sampling, as motion-tracking trainers do (BeyondMimic's adaptive
/// sampling, in a simple form): the reference is cut into bins of [`AdaptiveStarts::BIN_S`];
/// every termination adds a failure to the bin it happened in and, decaying by
/// [`AdaptiveStarts::KERNEL`], to the bins before it (start a little before where it goes
/// wrong); counts decay by [`AdaptiveStarts::DECAY`] per env step so the weights follow the
/// policy. A start bin is drawn with probability
/// `UNIFORM_MIX / bins + (1 − UNIFORM_MIX) · failures / Σ failures` over the usable prefix, then a
/// frame uniformly inside it. The counts are updated between env steps, in world order, so the
/// draws do not depend on the thread count; they are saved in the resume file.
///
/// Chosen: 1/3 s bins (10 frames at 30 fps: a motion phase, not a frame), a 1 s backward kernel
/// (0.6 per bin), a half-life of about 5 PPO iterations of 32 steps (0.996 per step) and 20 %
/// uniform so that mastered parts are still revisited.
#[derive(Debug, Clone, PartialEq)]
pub struct AdaptiveStarts {
    failures: Vec<f64>,
}

impl AdaptiveStarts {
    /// Bin width, s.
    pub const BIN_S: f64 = 1.0 / 3.0;
    /// Weight of a failure in the bins before it: the bin itself, one before, …
    pub const KERNEL: [f64; 3] = [1.0, 0.6, 0.36];
    /// Decay of the counts per env step.
    pub const DECAY: f64 = 0.996;
    /// Share of the uniform draw.
    pub const UNIFORM_MIX: f64 = 0.2;

    fn new(duration_s: f64) -> Self {
        let bins = (duration_s / Self::BIN_S).ceil().max(1.0) as usize;
        AdaptiveStarts {
            failures: vec![0.0; bins],
        }
    }

    /// The failure weight of each bin.
    pub fn failures(&self) -> &[f64] {
        &self.failures
    }

    fn decay(&mut self) {
        self.failures.iter_mut().for_each(|f| *f *= Self::DECAY);
    }

    fn add_failure(&mut self, t_s: f64) {
        let b = ((t_s / Self::BIN_S) as usize).min(self.failures.len() - 1);
        for (k, w) in Self::KERNEL.iter().enumerate() {
            if let Some(i) = b.checked_sub(k) {
                self.failures[i] += w;
            }
        }
    }

    /// Draw a start frame index in `0..=last_frame` (frames at `fps`).
    fn draw(&self, rng: &mut ChaCha8Rng, last_frame: u64, fps: f64) -> u64 {
        let frames_per_bin = Self::BIN_S * fps;
        let bins = (((last_frame + 1) as f64 / frames_per_bin).ceil() as usize)
            .clamp(1, self.failures.len());
        let used = &self.failures[..bins];
        let total: f64 = used.iter().sum();
        let weight = |i: usize| {
            if total > 0.0 {
                Self::UNIFORM_MIX / bins as f64 + (1.0 - Self::UNIFORM_MIX) * used[i] / total
            } else {
                1.0 / bins as f64
            }
        };
        let mut u: f64 = rng.random_range(0.0..1.0);
        let mut bin = bins - 1;
        for i in 0..bins {
            let w = weight(i);
            if u < w {
                bin = i;
                break;
            }
            u -= w;
        }
        let lo = (bin as f64 * frames_per_bin).ceil() as u64;
        let hi = ((((bin + 1) as f64 * frames_per_bin).ceil() as u64).saturating_sub(1))
            .min(last_frame)
            .max(lo.min(last_frame));
        rng.random_range(lo.min(last_frame)..=hi)
    }
}

/// When the reference is released (τ), per episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "mode")]
pub enum ReleaseTime {
    /// Never: the reference is followed to its end (τ is observed as the duration + 1 s).
    #[default]
    Never,
    /// The same τ every episode, s.
    Fixed {
        /// τ, s.
        tau_s: f64,
    },
    /// τ drawn uniformly from [min, max] at each episode's start (the PoNR window).
    Uniform {
        /// τmin, s.
        min_s: f64,
        /// τmax, s.
        max_s: f64,
    },
}

impl ReleaseTime {
    /// Parse `never`, `fixed:S` or `uniform:MIN,MAX`.
    pub fn parse(s: &str) -> std::result::Result<ReleaseTime, String> {
        let num = |t: &str| {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| format!("`{t}` is not a time in seconds"))
        };
        match s.split_once(':') {
            None if s == "never" => Ok(ReleaseTime::Never),
            Some(("fixed", t)) => Ok(ReleaseTime::Fixed { tau_s: num(t)? }),
            Some(("uniform", w)) => {
                let (a, b) = w
                    .split_once(',')
                    .ok_or_else(|| format!("`{s}`: expected uniform:MIN,MAX"))?;
                let (min_s, max_s) = (num(a)?, num(b)?);
                if min_s > max_s {
                    return Err(format!("`{s}`: MIN exceeds MAX"));
                }
                Ok(ReleaseTime::Uniform { min_s, max_s })
            }
            _ => Err(format!(
                "`{s}`: expected never, fixed:SECONDS or uniform:MIN,MAX"
            )),
        }
    }

    /// The latest τ it can produce (`None`: never).
    pub fn latest_s(&self) -> Option<f64> {
        match *self {
            ReleaseTime::Never => None,
            ReleaseTime::Fixed { tau_s } => Some(tau_s),
            ReleaseTime::Uniform { max_s, .. } => Some(max_s),
        }
    }
}

/// The post-release window of the tracking stages, s: long enough (15 control steps) that the
/// masked regime is a real part of every episode — the network and its normaliser see
/// `ref_active = 0` rows, and the reference-free continuation is learned from momentum — and
/// short enough that the tracker is not taught the failure that follows τ in the human video.
pub const TRACK_POST_RELEASE_S: f64 = 0.5;

fn default_after_release_s() -> f64 {
    TRACK_POST_RELEASE_S
}

/// Serde for an optional [`TiltRule`] by its name.
mod tilt_serde {
    use g1_model::contract::TiltRule;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(r: &Option<TiltRule>, s: S) -> Result<S::Ok, S::Error> {
        match r {
            Some(r) => s.serialize_some(r.name()),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<TiltRule>, D::Error> {
        let name: Option<String> = Option::deserialize(d)?;
        name.map(|n| {
            TiltRule::parse(&n).ok_or_else(|| {
                serde::de::Error::custom(format!(
                    "unknown tilt rule `{n}` (expected absolute or follow-reference)"
                ))
            })
        })
        .transpose()
    }
}

/// Serde for a [`ReferenceBlock`] by its name.
mod reference_serde {
    use g1_model::contract::ReferenceBlock;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(r: &ReferenceBlock, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(r.name())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<ReferenceBlock, D::Error> {
        let name = String::deserialize(d)?;
        [ReferenceBlock::Method, ReferenceBlock::Rich]
            .into_iter()
            .find(|b| b.name() == name)
            .ok_or_else(|| {
                serde::de::Error::custom(format!(
                    "unknown reference block `{name}` (expected method or rich)"
                ))
            })
    }
}

mod physics_serde {
    use g1_model::mjcf::Physics;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(p: &Physics, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&p.settings())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Physics, D::Error> {
        let text = String::deserialize(d)?;
        Physics::parse(&text).map_err(serde::de::Error::custom)
    }
}

fn default_physics() -> Physics {
    Physics::TRAINING
}

/// Tracking reward and episode settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackingConfig {
    /// Term weights wₘ (pose, velocity, end effector, root).
    pub weights: [f64; 4],
    /// Term sensitivities kₘ (per unit of mean-squared error).
    pub sensitivities: [f64; 4],
    /// Resets.
    pub reset: ResetMode,
    /// Fraction of the usable prefix (the reference up to τ) a reference-state init may start
    /// in.
    pub rsi_prefix: f64,
    /// A fall: pelvis uprightness below this (or, under [`TiltRule::FollowReference`], the
    /// cosine of the tilt from the reference's).
    pub fall_uprightness: f64,
    /// A fall: pelvis this far below the reference pelvis, m (before τ only).
    pub fall_height_m: f64,
    /// Terminate when the pelvis is this far from the reference pelvis, m (before τ only).
    pub max_root_error_m: f64,
    /// Terminate when the mean end-effector error exceeds this, m (before τ only).
    pub max_end_effector_error_m: f64,
    /// The release time per episode.
    #[serde(default)]
    pub release: ReleaseTime,
    /// Episode time after τ, s (see the module docs).
    #[serde(default = "default_after_release_s")]
    pub after_release_s: f64,
    /// The tilt test (`None`: the task's, [`TiltRule::for_task`]).
    #[serde(default, with = "tilt_serde")]
    pub tilt_rule: Option<TiltRule>,
    /// Half-width of the uniform joint-angle noise added at each reset, rad.
    pub reset_noise_rad: f64,
    /// The physics the worlds integrate with (stored as its settings, so a run folder
    /// records exactly what it trained under).
    #[serde(default = "default_physics", with = "physics_serde")]
    pub physics: Physics,
    /// What episodes are rewarded for (older run files: tracking).
    #[serde(default)]
    pub reward: RewardMode,
    /// Domain randomisation (older run files, and the default: off).
    #[serde(default)]
    pub domain_randomization: DomainRandomization,
    /// The tracking reward's terms (older run files, and the `paper` preset: the method's).
    #[serde(default)]
    pub reward_terms: RewardTerms,
    /// The reference-relative terminations (older run files, and `paper`: the method's).
    #[serde(default)]
    pub terminations: Terminations,
    /// Noise on the start state's root at each reset (older run files, and `paper`: none).
    #[serde(default)]
    pub start_noise: StartNoise,
    /// Where episodes time out at the latest, s (`None`: at the reference's end or τ + the
    /// post-release time; older run files): the current end of a clip curriculum
    /// ([`crate::train::Curriculum`]). Reference-state inits start before it.
    #[serde(default)]
    pub horizon_s: Option<f64>,
    /// The observation's reference block (older run files, and `paper`: the method's 18
    /// values; the policy's `reference_dim` must match it).
    #[serde(default, with = "reference_serde")]
    pub reference_block: ReferenceBlock,
    /// Whether the environment also writes the asymmetric critic's privileged block
    /// ([`crate::tracking::CRITIC_EXTRA_DIM`] values per world; older run files: no).
    #[serde(default)]
    pub critic_extra: bool,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        TrackingConfig {
            weights: [0.5, 0.1, 0.2, 0.2],
            sensitivities: [20.0, 0.1, 40.0, 20.0],
            reset: ResetMode::ReferenceStateInit,
            rsi_prefix: 1.0,
            fall_uprightness: 0.5,
            fall_height_m: 0.3,
            max_root_error_m: 0.5,
            max_end_effector_error_m: 0.4,
            release: ReleaseTime::Never,
            after_release_s: TRACK_POST_RELEASE_S,
            tilt_rule: None,
            reset_noise_rad: 0.02,
            physics: Physics::TRAINING,
            reward: RewardMode::Tracking,
            domain_randomization: DomainRandomization::OFF,
            reward_terms: RewardTerms::Method,
            terminations: Terminations::Method,
            start_noise: StartNoise::NONE,
            critic_extra: false,
            reference_block: ReferenceBlock::Method,
            horizon_s: None,
        }
    }
}

impl TrackingConfig {
    /// Check the settings against a reference of `duration_s`; the error names the field.
    pub fn validate(&self, duration_s: f64) -> std::result::Result<(), String> {
        let finite_pos = |name: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(format!("tracking.{name} must be positive, got {x}"))
            }
        };
        // (Non-finite sensitivities are caught by name when the reward is first computed.)
        for (m, w) in self.weights.iter().enumerate() {
            if !(w.is_finite() && *w >= 0.0) {
                return Err(format!(
                    "tracking.weights[{m}] ({}) must be ≥ 0, got {w}",
                    TERMS[m]
                ));
            }
        }
        if self.weights.iter().sum::<f64>() <= 0.0 {
            return Err("tracking.weights: at least one must be positive".into());
        }
        if !(self.rsi_prefix.is_finite() && (0.0..=1.0).contains(&self.rsi_prefix)) {
            return Err(format!(
                "tracking.rsi_prefix must lie in [0, 1], got {}",
                self.rsi_prefix
            ));
        }
        finite_pos("after_release_s", self.after_release_s)?;
        match self.release {
            ReleaseTime::Never => {}
            ReleaseTime::Fixed { tau_s } => {
                if !(tau_s.is_finite() && tau_s > 0.0) {
                    return Err(format!("tracking.release: τ {tau_s} must be positive"));
                }
            }
            ReleaseTime::Uniform { min_s, max_s } => {
                if !(min_s.is_finite() && max_s.is_finite() && 0.0 < min_s && min_s <= max_s) {
                    return Err(format!(
                        "tracking.release: [{min_s}, {max_s}] is not a window 0 < min ≤ max"
                    ));
                }
            }
        }
        if let Some(latest) = self.release.latest_s()
            && latest > duration_s + 1e-9
        {
            return Err(format!(
                "tracking.release: τ up to {latest} s lies outside the reference ({duration_s:.3} s)"
            ));
        }
        self.domain_randomization
            .validate(self.physics.substeps as usize)?;
        if let RewardTerms::Body(b) = &self.reward_terms {
            b.validate()?;
        }
        if let Terminations::Anchor(a) = &self.terminations {
            for (name, x) in [
                ("anchor_height_m", a.anchor_height_m),
                ("gravity_z", a.gravity_z),
                ("end_effector_height_m", a.end_effector_height_m),
            ] {
                if !(x.is_finite() && x > 0.0) {
                    return Err(format!("tracking.terminations.{name} must be > 0, got {x}"));
                }
            }
        }
        self.start_noise.validate()?;
        if let Some(h) = self.horizon_s
            && !(h.is_finite() && h > g1_model::CONTROL_DT_S)
        {
            return Err(format!(
                "tracking.horizon_s = {h} must be longer than one control period"
            ));
        }
        Ok(())
    }
}

/// Errors of the environment, naming what went wrong where.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The simulation failed.
    #[error("simulation: {0}")]
    Sim(#[from] g1_sim::SimError),
    /// A non-finite value.
    #[error("non-finite {what} in env {env}")]
    NonFinite {
        /// What (an observation field or a reward term).
        what: String,
        /// Which environment.
        env: usize,
    },
    /// Bad configuration or input.
    #[error("{0}")]
    Invalid(String),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, EnvError>;

/// Per-environment episode state (saved in training checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeState {
    /// Reference time at the episode's start, s.
    pub start_t_s: f64,
    /// Control steps taken in this episode.
    pub steps: u64,
    /// The release time drawn for this episode, s (`None`: never released).
    #[serde(default)]
    pub tau_s: Option<f64>,
    /// The previous action.
    pub prev_action: Vec<f32>,
    /// Undiscounted return so far.
    pub ret: f64,
    /// Sums of the tracking terms' rewards so far.
    pub term_sums: [f64; 4],
    /// Undiscounted task reward so far.
    #[serde(default)]
    pub task_ret: f64,
    /// Sums of the task terms' mean values so far.
    #[serde(default)]
    pub task_term_sums: Vec<f64>,
    /// The task layer's state.
    #[serde(default)]
    pub task: TaskState,
    /// Position of the reset generator (ChaCha8 word position).
    pub rng_word_pos: u128,
    /// The episode's domain randomisation (`None`: off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub domain: Option<DomainEpisode>,
}

/// A saved environment: per env the physics state, the episode state and the observation.
pub type SavedEnv = (Vec<Vec<f64>>, Vec<EpisodeState>, Vec<Vec<f32>>);

/// A finished episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Control steps.
    pub steps: u64,
    /// Undiscounted return.
    pub ret: f64,
    /// Mean per-step reward of each tracking term.
    pub term_means: [f64; 4],
    /// Ended by a termination (fall or tracking loss) rather than a time-out.
    pub terminated: bool,
    /// Episode time at the end, s.
    pub end_t_s: f64,
    /// The release time, s (`None`: never).
    pub tau_s: Option<f64>,
    /// Succeeded by the task's Table IV criterion.
    pub succeeded: bool,
    /// Undiscounted task reward.
    pub task_ret: f64,
    /// Mean value of each task term per control step.
    pub task_term_means: Vec<f64>,
    /// The task state at the end.
    pub task: TaskState,
    /// The termination rules that fired at the end (empty for a time-out).
    pub rules: Rules,
}

struct Slot {
    ep: EpisodeState,
    rng: ChaCha8Rng,
    tracker: TaskTracker,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    action: [f32; ACTION_DIM],
    reward: f32,
    task_reward: f32,
    task_terms: Vec<f64>,
    errors: [f64; 4],
    terms: [f64; 4],
    terminated: bool,
    truncated: bool,
    finished: Option<Episode>,
    physics_s: f64,
    /// The step's tracking terms in [`TrackingEnv::tracking_term_names`] order.
    detail: Vec<f64>,
    /// The asymmetric critic's privileged block now (empty unless configured).
    critic: Vec<f32>,
    /// The same at the end of an episode that just ended.
    final_critic: Vec<f32>,
}

/// The batched tracking environment.
pub struct TrackingEnv {
    batch: BatchSim,
    sh: Shared,
    seed: u64,
    slots: Vec<Slot>,
    term_names: Vec<String>,
}

impl std::fmt::Debug for TrackingEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackingEnv")
            .field("envs", &self.slots.len())
            .field("layout", &self.sh.layout)
            .finish()
    }
}

/// One step's outputs, per environment.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepOut {
    /// Rewards.
    pub rewards: Vec<f32>,
    /// The episode ended by a termination after this step.
    pub terminated: Vec<bool>,
    /// The episode ended by a time-out after this step.
    pub truncated: Vec<bool>,
    /// For ended episodes, the last observation before the reset (row-major, `obs_dim` each;
    /// zeros for the others): time-outs bootstrap from it.
    pub final_obs: Vec<f32>,
    /// Mean-squared errors of the four terms, per environment.
    pub errors: Vec<[f64; 4]>,
    /// Each term's reward exp(−k·e), per environment.
    pub terms: Vec<[f64; 4]>,
    /// Task rewards of the control period (0 without a candidate), per environment.
    pub task_rewards: Vec<f32>,
    /// Task terms' mean values over the control period, row-major `[N, terms]`.
    pub task_terms: Vec<f64>,
    /// Every tracking term of the step, row-major `[N, tracking_term_names().len()]`: the
    /// method's four terms, or the body reward's six kernels and two penalties' raw values.
    pub term_detail: Vec<f64>,
    /// For ended episodes, the critic's privileged block before the reset (row-major,
    /// [`crate::tracking::CRITIC_EXTRA_DIM`] each; zeros for the others; empty unless
    /// configured).
    pub final_critic: Vec<f32>,
    /// Episodes that ended in this step.
    pub episodes: Vec<Episode>,
    /// Time spent in `mj_step` with the motor PD, summed over the worlds (thread-seconds).
    pub physics_thread_s: f64,
}

fn robot_targets(s: &RobotState) -> ReferenceTargets {
    ReferenceTargets {
        root_in_world_m: s.pelvis_in_world_m,
        root_quat_wxyz: s.pelvis_quat_wxyz,
        hands_feet_in_world_m: hands_feet(
            &Frame {
                pos_m: s.pelvis_in_world_m,
                quat_wxyz: s.pelvis_quat_wxyz,
            },
            &s.q_rad,
        ),
        q_rad: s.q_rad,
        dq_rad_s: s.dq_rad_s,
    }
}

/// Tracking errors (mean-squared) of a robot state against a reference frame.
pub fn tracking_errors(s: &RobotState, r: &motion::RefFrame) -> [f64; 4] {
    let n = NUM_JOINTS as f64;
    let pose = (0..NUM_JOINTS)
        .map(|i| (s.q_rad[i] - r.q_rad[i]).powi(2))
        .sum::<f64>()
        / n;
    let vel = (0..NUM_JOINTS)
        .map(|i| (s.dq_rad_s[i] - r.dq_rad_s[i]).powi(2))
        .sum::<f64>()
        / n;
    let robot = robot_targets(s);
    let refr = r.targets();
    let mut ee = 0.0;
    for k in 0..4 {
        let rel = |t: &ReferenceTargets, q: &[f64; 4]| {
            let p = t.hands_feet_in_world_m[k];
            let o = t.root_in_world_m;
            contract::world_to_heading(q, &[p[0] - o[0], p[1] - o[1], p[2] - o[2]])
        };
        let a = rel(&robot, &s.pelvis_quat_wxyz);
        let b = rel(&refr, &r.pelvis_quat_wxyz);
        ee += (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>();
    }
    ee /= 12.0;
    let pos = (0..3)
        .map(|i| (s.pelvis_in_world_m[i] - r.pelvis_in_world_m[i]).powi(2))
        .sum::<f64>()
        / 3.0;
    let q_err = motion::ik::rotation_error(r.pelvis_quat_wxyz, s.pelvis_quat_wxyz);
    let angle2 = q_err.iter().map(|x| x * x).sum::<f64>();
    [pose, vel, ee, pos + 0.1 * angle2]
}

/// Names of the tracking terms a reward reports per step ([`StepOut::term_detail`]): the
/// method's four, or the body reward's kernels then its penalties.
pub fn tracking_term_names(terms: &RewardTerms) -> Vec<&'static str> {
    match terms {
        RewardTerms::Method => TERMS.to_vec(),
        RewardTerms::Body(_) => crate::tracking::BODY_TERMS
            .iter()
            .chain(&crate::tracking::BODY_PENALTIES)
            .copied()
            .collect(),
    }
}

/// The tracked bodies of a robot state.
fn bodies_of(s: &RobotState) -> BodyPoses {
    BodyPoses::of(s.pelvis_in_world_m, s.pelvis_quat_wxyz, &s.q_rad)
}

/// The tracked bodies of the reference at `t_s`.
fn reference_bodies(reference: &Reference, t_s: f64) -> BodyPoses {
    reference_frame_bodies(&reference.sample(t_s))
}

/// The termination rules that fire for a robot state `s` against the reference frame `r`:
/// a non-finite pelvis, the task layer's fall (`task_fallen`) and the tilt test always; while
/// the reference is followed (`active`), the method's pelvis-below, pelvis-distance and
/// hands/feet-rms tests (`hands_feet_ms`: the mean-squared hands/feet error, m²) or the
/// trackers' anchor tests on the tracked bodies (`bodies`: the robot's and the reference's),
/// as `cfg.terminations` says.
#[allow(clippy::too_many_arguments)]
pub fn termination_rules(
    cfg: &TrackingConfig,
    tilt: TiltRule,
    s: &RobotState,
    r: &motion::RefFrame,
    hands_feet_ms: f64,
    bodies: Option<(&BodyPoses, &BodyPoses)>,
    active: bool,
    task_fallen: bool,
) -> Rules {
    let mut rules = Rules::default();
    rules.set(
        Rule::NonFinite,
        !s.pelvis_in_world_m.iter().all(|x| x.is_finite()),
    );
    rules.set(Rule::TaskFall, task_fallen);
    rules.set(
        Rule::Tilt,
        tilt.is_fault(
            &s.pelvis_quat_wxyz,
            &r.pelvis_quat_wxyz,
            active,
            cfg.fall_uprightness,
        ),
    );
    if !active {
        return rules;
    }
    match &cfg.terminations {
        Terminations::Method => {
            let root_err = (0..3)
                .map(|k| (s.pelvis_in_world_m[k] - r.pelvis_in_world_m[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            rules.set(
                Rule::PelvisBelow,
                s.pelvis_in_world_m[2] < r.pelvis_in_world_m[2] - cfg.fall_height_m,
            );
            rules.set(Rule::PelvisDistance, root_err > cfg.max_root_error_m);
            rules.set(
                Rule::HandsFeetRms,
                hands_feet_ms.sqrt() > cfg.max_end_effector_error_m,
            );
        }
        Terminations::Anchor(a) => {
            let owned;
            let (robot, reference) = match bodies {
                Some(b) => b,
                None => {
                    owned = (bodies_of(s), reference_frame_bodies(r));
                    (&owned.0, &owned.1)
                }
            };
            rules.0 |= crate::tracking::anchor_rules(a, robot, reference).0;
        }
    }
    rules
}

fn reference_frame_bodies(f: &motion::RefFrame) -> BodyPoses {
    BodyPoses::of(f.pelvis_in_world_m, f.pelvis_quat_wxyz, &f.q_rad)
}

/// The tracking reward and its terms from the errors.
pub fn tracking_reward(errors: &[f64; 4], cfg: &TrackingConfig) -> (f64, [f64; 4]) {
    let terms: [f64; 4] = core::array::from_fn(|m| (-cfg.sensitivities[m] * errors[m]).exp());
    let wsum: f64 = cfg.weights.iter().sum();
    let r = (0..4).map(|m| cfg.weights[m] * terms[m]).sum::<f64>() / wsum;
    (r, terms)
}

impl TrackingEnv {
    /// `n_envs` worlds in `task`'s default scene on `threads` threads, following `reference`.
    pub fn new(
        task: Task,
        reference: Reference,
        cfg: TrackingConfig,
        n_envs: usize,
        threads: usize,
        seed: u64,
    ) -> Result<TrackingEnv> {
        Self::with_scene(
            &Scene::default_for(task),
            reference,
            cfg,
            None,
            n_envs,
            threads,
            seed,
        )
    }

    /// As [`TrackingEnv::new`] in a given scene, evaluating the task reward `reward` (a spec's
    /// candidate) if given.
    pub fn with_scene(
        scene: &Scene,
        reference: Reference,
        cfg: TrackingConfig,
        reward: Option<Candidate>,
        n_envs: usize,
        threads: usize,
        seed: u64,
    ) -> Result<TrackingEnv> {
        if reference.frames.len() < 2 {
            return Err(EnvError::Invalid(format!(
                "{}: a reference needs at least 2 frames",
                reference.source
            )));
        }
        cfg.validate(reference.duration_s())
            .map_err(|e| EnvError::Invalid(format!("{}: {e}", reference.source)))?;
        if cfg.reward != RewardMode::Tracking && reward.is_none() {
            return Err(EnvError::Invalid(format!(
                "tracking.reward {:?}: needs a task-reward candidate (a spec)",
                cfg.reward
            )));
        }
        let sim = G1Sim::from_scene(scene, &RobotOptions::with_physics(cfg.physics))?;
        let task = scene.task();
        let layout = Layout::with_reference(task, cfg.reference_block);
        let first = reset_state(&reference, 0.0);
        let mut batch = BatchSim::new(&sim, n_envs, threads, &first)?;
        let dr = cfg.domain_randomization;
        let nominal = if dr.is_active() {
            Some(Nominal::of(&sim)?)
        } else {
            None
        };
        let own_models = dr.needs_own_models(sim.layout().actuation);
        if own_models {
            // Model parameters vary per world: each gets its own copy of the scene's model.
            let xml = scene.to_mjcf(&RobotOptions::with_physics(cfg.physics));
            for w in batch.worlds_mut() {
                *w = domain::own_world(&xml, &sim, &first)?;
            }
        }
        let term_names: Vec<String> = reward
            .as_ref()
            .map(|c| c.terms.iter().map(|t| t.name.clone()).collect())
            .unwrap_or_default();
        let k = term_names.len();
        let tracking_names = tracking_term_names(&cfg.reward_terms);
        let critic_dim = if cfg.critic_extra {
            crate::tracking::CRITIC_EXTRA_DIM
        } else {
            0
        };
        let slots = (0..n_envs)
            .map(|i| {
                Ok(Slot {
                    ep: EpisodeState {
                        start_t_s: 0.0,
                        steps: 0,
                        tau_s: None,
                        prev_action: vec![0.0; ACTION_DIM],
                        ret: 0.0,
                        term_sums: [0.0; 4],
                        task_ret: 0.0,
                        task_term_sums: vec![0.0; k],
                        task: TaskState::default(),
                        rng_word_pos: 0,
                        domain: None,
                    },
                    rng: g1_sim::world_rng(seed, i),
                    tracker: TaskTracker::new(scene, sim.model(), reward.clone())?,
                    obs: vec![0.0; layout.obs_dim()],
                    final_obs: vec![0.0; layout.obs_dim()],
                    action: [0.0; ACTION_DIM],
                    reward: 0.0,
                    task_reward: 0.0,
                    task_terms: vec![0.0; k],
                    errors: [0.0; 4],
                    terms: [0.0; 4],
                    terminated: false,
                    truncated: false,
                    finished: None,
                    physics_s: 0.0,
                    detail: vec![0.0; tracking_names.len()],
                    critic: vec![0.0; critic_dim],
                    final_critic: vec![0.0; critic_dim],
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(TrackingEnv {
            batch,
            sh: Shared {
                starts: AdaptiveStarts::new(reference.duration_s()),
                pool: Vec::new(),
                reference,
                task_dim: layout.task_dim(),
                layout,
                tilt: cfg.tilt_rule.unwrap_or(TiltRule::for_task(task)),
                cfg,
                nominal,
                own_models,
                actuation: sim.layout().actuation,
            },
            seed,
            slots,
            term_names,
        })
    }

    /// Names of the task reward's terms (empty without a candidate), in column order.
    pub fn task_term_names(&self) -> &[String] {
        &self.term_names
    }

    /// Names of the tracking terms in [`StepOut::term_detail`], in column order.
    pub fn tracking_term_names(&self) -> Vec<&'static str> {
        tracking_term_names(&self.sh.cfg.reward_terms)
    }

    /// Size of the asymmetric critic's privileged block (0 unless configured).
    pub fn critic_dim(&self) -> usize {
        self.slots.first().map_or(0, |s| s.critic.len())
    }

    /// The critic's privileged blocks now, row-major `[N, critic_dim]`, into `out`.
    pub fn critic_into(&self, out: &mut Vec<f32>) {
        out.clear();
        for s in &self.slots {
            out.extend_from_slice(&s.critic);
        }
    }

    /// The tilt rule in force.
    pub fn tilt_rule(&self) -> TiltRule {
        self.sh.tilt
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.sh.layout.obs_dim()
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether there are none (never, once constructed).
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The reference followed.
    pub fn reference(&self) -> &Reference {
        &self.sh.reference
    }

    /// The settings.
    pub fn config(&self) -> &TrackingConfig {
        &self.sh.cfg
    }

    /// Move the time-out of episodes that follow the reference to its end (a clip curriculum's
    /// promotion): episodes now running keep going and end at the new horizon.
    pub fn set_horizon_s(&mut self, horizon_s: Option<f64>) {
        self.sh.cfg.horizon_s = horizon_s;
    }

    /// Change the reset mode (the fine-tuning stage resets at the first frame only).
    pub fn set_reset_mode(&mut self, reset: ResetMode) {
        self.sh.cfg.reset = reset;
    }

    /// Current observations, row-major `[N, obs_dim]`, into `out`.
    pub fn observations_into(&self, out: &mut Vec<f32>) {
        out.clear();
        for s in &self.slots {
            out.extend_from_slice(&s.obs);
        }
    }

    /// Threads of the physics pool.
    pub fn threads(&self) -> usize {
        self.batch.threads()
    }

    /// Reset every environment (a new episode each, by the reset mode).
    pub fn reset_all(&mut self) -> Result<()> {
        let sh = &self.sh;
        self.batch
            .for_each_with(&mut self.slots, |i, w, slot| {
                begin_episode(w, slot, sh)?;
                observe(w, slot, sh, false).map_err(|e| in_env(e, i))
            })
            .map_err(batch_error)
    }

    /// Apply actions (row-major `[N, 29]`, normalised), advance one control period, compute
    /// rewards and terminations, reset ended episodes and observe.
    pub fn step(&mut self, actions: &[f32]) -> Result<StepOut> {
        let n = self.slots.len();
        if actions.len() != n * ACTION_DIM {
            return Err(EnvError::Invalid(format!(
                "actions: {} values for {n} envs × {ACTION_DIM}",
                actions.len()
            )));
        }
        for (slot, a) in self.slots.iter_mut().zip(actions.chunks_exact(ACTION_DIM)) {
            slot.action.copy_from_slice(a);
        }
        let sh = &self.sh;
        self.batch
            .for_each_with(&mut self.slots, |i, w, slot| step_one(i, w, slot, sh))
            .map_err(batch_error)?;
        let d = self.sh.layout.obs_dim();
        let k = self.term_names.len();
        let kd = self.slots.first().map_or(0, |s| s.detail.len());
        let cd = self.critic_dim();
        let mut out = StepOut {
            rewards: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            final_obs: vec![0.0; n * d],
            errors: Vec::with_capacity(n),
            terms: Vec::with_capacity(n),
            task_rewards: Vec::with_capacity(n),
            task_terms: Vec::with_capacity(n * k),
            term_detail: Vec::with_capacity(n * kd),
            final_critic: vec![0.0; n * cd],
            episodes: Vec::new(),
            physics_thread_s: 0.0,
        };
        for (i, s) in self.slots.iter_mut().enumerate() {
            out.physics_thread_s += s.physics_s;
            out.rewards.push(s.reward);
            out.terminated.push(s.terminated);
            out.truncated.push(s.truncated);
            out.errors.push(s.errors);
            out.terms.push(s.terms);
            out.task_rewards.push(s.task_reward);
            out.task_terms.extend_from_slice(&s.task_terms);
            out.term_detail.extend_from_slice(&s.detail);
            if s.terminated || s.truncated {
                out.final_obs[i * d..(i + 1) * d].copy_from_slice(&s.final_obs);
                out.final_critic[i * cd..(i + 1) * cd].copy_from_slice(&s.final_critic);
            }
            if let Some(e) = s.finished.take() {
                out.episodes.push(e);
            }
        }
        // Between steps and in world order: the next draws see the same counts on any pool.
        self.sh.starts.decay();
        for e in out.episodes.iter().filter(|e| e.terminated) {
            self.sh.starts.add_failure(e.end_t_s);
        }
        Ok(out)
    }

    /// Everything needed to continue exactly from here: per env the physics state and the
    /// episode state (with its release time and task state).
    pub fn save_state(&self) -> Result<SavedEnv> {
        let physics = self
            .batch
            .worlds()
            .iter()
            .map(World::physics_state)
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let episodes = self
            .slots
            .iter()
            .map(|s| EpisodeState {
                task: s.tracker.state().clone(),
                rng_word_pos: s.rng.get_word_pos(),
                ..s.ep.clone()
            })
            .collect();
        let obs = self.slots.iter().map(|s| s.obs.clone()).collect();
        Ok((physics, episodes, obs))
    }

    /// Restore a state from [`TrackingEnv::save_state`].
    pub fn restore_state(
        &mut self,
        physics: &[Vec<f64>],
        episodes: &[EpisodeState],
        obs: &[Vec<f32>],
    ) -> Result<()> {
        let n = self.slots.len();
        if physics.len() != n || episodes.len() != n || obs.len() != n {
            return Err(EnvError::Invalid(format!(
                "saved state for {} / {} / {} envs, this run has {n}",
                physics.len(),
                episodes.len(),
                obs.len()
            )));
        }
        let k = self.term_names.len();
        for (i, (w, s)) in self
            .batch
            .worlds_mut()
            .iter_mut()
            .zip(&mut self.slots)
            .enumerate()
        {
            s.ep = episodes[i].clone();
            match &self.sh.nominal {
                None => s.ep.domain = None,
                Some(nominal) => {
                    let d = match s.ep.domain.take() {
                        Some(d) => d,
                        // (A state saved without randomisation: nominal, holding the last action.)
                        None => DomainEpisode {
                            sample: domain::DomainSample::nominal(),
                            held_q_target_rad: targets_of(&s.ep.prev_action, i)?,
                        },
                    };
                    d.sample
                        .validate(nominal.links.len())
                        .map_err(|e| EnvError::Invalid(format!("saved episode of env {i}: {e}")))?;
                    if self.sh.own_models {
                        domain::apply(w, nominal, &d.sample)?;
                    }
                    s.ep.domain = Some(d);
                }
            }
            w.restore_physics(&physics[i])?;
            if s.ep.task_term_sums.len() != k {
                return Err(EnvError::Invalid(format!(
                    "saved episode of env {i} has {} task terms, this run has {k}",
                    s.ep.task_term_sums.len()
                )));
            }
            s.tracker.restore(episodes[i].task.clone(), w)?;
            s.rng = g1_sim::world_rng(self.seed, i);
            s.rng.set_word_pos(episodes[i].rng_word_pos);
            if obs[i].len() != s.obs.len() {
                return Err(EnvError::Invalid(format!(
                    "saved observation of env {i} has {} values, expected {}",
                    obs[i].len(),
                    s.obs.len()
                )));
            }
            s.obs.copy_from_slice(&obs[i]);
        }
        Ok(())
    }

    /// The adaptive start sampler's failure weights (saved with a run).
    pub fn start_failures(&self) -> &[f64] {
        self.sh.starts.failures()
    }

    /// Restore the failure weights saved by [`TrackingEnv::start_failures`] (an empty slice
    /// leaves them at zero: older resume files).
    pub fn set_start_failures(&mut self, failures: &[f64]) -> Result<()> {
        if failures.is_empty() {
            return Ok(());
        }
        let have = self.sh.starts.failures.len();
        if failures.len() != have || failures.iter().any(|f| !f.is_finite() || *f < 0.0) {
            return Err(EnvError::Invalid(format!(
                "saved start failures: {} finite non-negative values expected, got {:?}",
                have,
                failures.len()
            )));
        }
        self.sh.starts.failures.copy_from_slice(failures);
        Ok(())
    }

    /// Give [`ResetMode::StatePool`] its start states (checked: finite, of this world's physics
    /// size, with 29 previous actions). Takes effect at the next episode start.
    pub fn set_start_pool(&mut self, pool: Vec<StartState>) -> Result<()> {
        let size = self
            .batch
            .worlds()
            .first()
            .map(World::physics_state)
            .transpose()?
            .map_or(0, |p| p.len());
        for (k, s) in pool.iter().enumerate() {
            if s.physics.len() != size
                || s.prev_action.len() != ACTION_DIM
                || !s.t_s.is_finite()
                || s.physics.iter().any(|x| !x.is_finite())
            {
                return Err(EnvError::Invalid(format!(
                    "start state {k}: {} physics values (expected {size}), {} previous actions, t {} s",
                    s.physics.len(),
                    s.prev_action.len(),
                    s.t_s
                )));
            }
        }
        self.sh.pool = pool;
        Ok(())
    }

    /// The start states of [`ResetMode::StatePool`].
    pub fn start_pool(&self) -> &[StartState] {
        &self.sh.pool
    }

    /// Environment `i` as a start state (where its episode is now).
    pub fn snapshot(&self, i: usize) -> Result<StartState> {
        let (w, s) = self
            .batch
            .worlds()
            .get(i)
            .zip(self.slots.get(i))
            .ok_or_else(|| EnvError::Invalid(format!("snapshot: no env {i}")))?;
        Ok(StartState {
            t_s: episode_t(s),
            physics: w.physics_state()?,
            task: s.tracker.state().clone(),
            prev_action: s.ep.prev_action.clone(),
        })
    }

    /// The robot state of environment `i` now.
    pub fn robot_state(&self, i: usize) -> Option<RobotState> {
        self.batch.worlds().get(i).map(World::state)
    }

    /// Episode time of environment `i`, s.
    pub fn episode_time_s(&self, i: usize) -> Option<f64> {
        self.slots.get(i).map(episode_t)
    }

    /// World `i` (its data and model).
    pub fn world(&self, i: usize) -> Option<&World> {
        self.batch.world(i)
    }

    /// The domain randomisation of environment `i`'s current episode (`None`: off).
    pub fn domain_episode(&self, i: usize) -> Option<&DomainEpisode> {
        self.slots.get(i).and_then(|s| s.ep.domain.as_ref())
    }

    /// Mutable access to a world (tests inject faults through it).
    pub fn world_mut(&mut self, i: usize) -> Option<&mut World> {
        self.batch.world_mut(i)
    }

    /// The task layer of environment `i` (its state and latest sample).
    pub fn tracker(&self, i: usize) -> Option<&TaskTracker> {
        self.slots.get(i).map(|s| &s.tracker)
    }

    /// The release time of environment `i`'s current episode.
    pub fn tau_s(&self, i: usize) -> Option<f64> {
        self.slots.get(i).and_then(|s| s.ep.tau_s)
    }

    /// Re-observe every environment at its current state (after outside changes).
    pub fn reobserve(&mut self) -> Result<()> {
        let sh = &self.sh;
        self.batch
            .for_each_with(&mut self.slots, |i, w, slot| {
                observe(w, slot, sh, false).map_err(|e| in_env(e, i))
            })
            .map_err(batch_error)
    }
}

/// What every world's step reads (shared, read-only).
struct Shared {
    starts: AdaptiveStarts,
    pool: Vec<StartState>,
    reference: Reference,
    cfg: TrackingConfig,
    layout: Layout,
    task_dim: usize,
    tilt: TiltRule,
    /// The scene's nominal parameters (`Some` iff domain randomisation is on).
    nominal: Option<Nominal>,
    /// Whether every world has its own model (model parameters are randomised).
    own_models: bool,
    /// Who closes the PD (where the gains are scaled).
    actuation: g1_model::mjcf::Actuation,
}

/// The robot state of a reference frame at time `t_s` (pose and velocities): the shared
/// [`g1_sim::reference_state`], which the runtime's simulated runs start from too.
pub use g1_sim::reference_state as reset_state;

/// The error of a [`BatchSim::for_each_with`] pass.
fn batch_error((i, e): (usize, Option<EnvError>)) -> EnvError {
    e.unwrap_or_else(|| EnvError::Invalid(format!("env {i}: world and state counts differ")))
}

/// Attribute a non-finite-value error to environment `i`.
fn in_env(e: EnvError, i: usize) -> EnvError {
    match e {
        EnvError::NonFinite { what, .. } => EnvError::NonFinite { what, env: i },
        other => other,
    }
}

fn episode_t(slot: &Slot) -> f64 {
    slot.ep.start_t_s + slot.ep.steps as f64 * g1_model::CONTROL_DT_S
}

/// The release time τ observed and masked by: the episode's, or (never released) the
/// reference's duration + 1 s; 0 under [`RewardMode::TaskOnly`] (masked throughout).
fn tau_of(slot: &Slot, sh: &Shared) -> f64 {
    if sh.cfg.reward == RewardMode::TaskOnly {
        return 0.0;
    }
    slot.ep.tau_s.unwrap_or(sh.reference.duration_s() + 1.0)
}

/// The episode's end: τ + the post-release time, or the reference's end if never released.
fn horizon_of(slot: &Slot, sh: &Shared) -> f64 {
    let end = match slot.ep.tau_s {
        Some(tau) => tau + sh.cfg.after_release_s,
        None => sh.reference.duration_s(),
    };
    sh.cfg.horizon_s.map_or(end, |h| h.min(end))
}

fn begin_episode(w: &mut World, slot: &mut Slot, sh: &Shared) -> Result<()> {
    let (reference, cfg) = (&sh.reference, &sh.cfg);
    let duration = reference.duration_s();
    // τ first, from the world's own stream: the usable prefix of the reset depends on it.
    slot.ep.tau_s = match cfg.release {
        ReleaseTime::Never => None,
        ReleaseTime::Fixed { tau_s } => Some(tau_s),
        ReleaseTime::Uniform { min_s, max_s } => Some(if max_s > min_s {
            slot.rng.random_range(min_s..=max_s)
        } else {
            min_s
        }),
    };
    if cfg.reset == ResetMode::StatePool {
        let k = match sh.pool.len() {
            0 => {
                return Err(EnvError::Invalid(
                    "reset state-pool: no start states were given (set_start_pool)".into(),
                ));
            }
            1 => 0,
            n => slot.rng.random_range(0..n),
        };
        let start = &sh.pool[k];
        // The command in effect as the episode starts: the source policy's last.
        start_domain(w, slot, sh, || targets_of(&start.prev_action, 0))?;
        w.restore_physics(&start.physics)?;
        slot.tracker.restore(start.task.clone(), w)?;
        slot.ep.start_t_s = start.t_s;
        slot.ep.steps = 0;
        for (a, b) in slot.ep.prev_action.iter_mut().zip(&start.prev_action) {
            *a = *b;
        }
        slot.ep.ret = 0.0;
        slot.ep.term_sums = [0.0; 4];
        slot.ep.task_ret = 0.0;
        slot.ep.task_term_sums.iter_mut().for_each(|x| *x = 0.0);
        return Ok(());
    }
    let start_t_s = match cfg.reset {
        ResetMode::FirstFrame | ResetMode::StatePool => 0.0,
        ResetMode::ReferenceStateInit | ResetMode::AdaptiveStateInit => {
            // Frames of the usable prefix (up to τ) from which at least one control step
            // remains before the release.
            let prefix = slot.ep.tau_s.map_or(duration, |tau| tau.min(duration));
            let prefix = cfg.horizon_s.map_or(prefix, |h| h.min(prefix));
            let last = ((cfg.rsi_prefix.clamp(0.0, 1.0) * prefix - g1_model::CONTROL_DT_S)
                * reference.fps)
                .floor()
                .max(0.0) as u64;
            let frame = if cfg.reset == ResetMode::AdaptiveStateInit {
                sh.starts.draw(&mut slot.rng, last, reference.fps)
            } else {
                slot.rng.random_range(0..=last)
            };
            frame as f64 / reference.fps
        }
    };
    let mut state = reset_state(reference, start_t_s);
    g1_sim::perturb_joints(&mut slot.rng, &mut state.q_rad, cfg.reset_noise_rad);
    cfg.start_noise.apply(&mut slot.rng, &mut state);
    // The command in effect as the episode starts: the reset's hold of its pose.
    start_domain(w, slot, sh, || Ok(state.q_rad))?;
    w.reset(&state)?;
    slot.tracker.reset(w)?;
    slot.ep.start_t_s = start_t_s;
    slot.ep.steps = 0;
    slot.ep.prev_action.iter_mut().for_each(|a| *a = 0.0);
    slot.ep.ret = 0.0;
    slot.ep.term_sums = [0.0; 4];
    slot.ep.task_ret = 0.0;
    slot.ep.task_term_sums.iter_mut().for_each(|x| *x = 0.0);
    Ok(())
}

/// Joint targets of a saved previous action (29 values, checked).
fn targets_of(prev_action: &[f32], env: usize) -> Result<[f64; NUM_JOINTS]> {
    let a: [f32; ACTION_DIM] = prev_action.try_into().map_err(|_| {
        EnvError::Invalid(format!(
            "env {env}: {} previous actions, expected {ACTION_DIM}",
            prev_action.len()
        ))
    })?;
    let mut q = [0f64; NUM_JOINTS];
    action_to_targets(&a, &mut q).map_err(|e| EnvError::NonFinite {
        what: format!("previous action: {e}"),
        env,
    })?;
    Ok(q)
}

/// Draw the episode's domain randomisation (after the reset's own draws) and write its model
/// parameters into the world's own model, before the world is reset or restored. Off: nothing
/// is drawn or written.
fn start_domain(
    w: &mut World,
    slot: &mut Slot,
    sh: &Shared,
    held_q_target_rad: impl FnOnce() -> Result<[f64; NUM_JOINTS]>,
) -> Result<()> {
    let Some(nominal) = &sh.nominal else {
        return Ok(());
    };
    let sample = sh
        .cfg
        .domain_randomization
        .draw(&mut slot.rng, nominal.links.len());
    if sh.own_models {
        domain::apply(w, nominal, &sample)?;
    }
    slot.ep.domain = Some(DomainEpisode {
        sample,
        held_q_target_rad: held_q_target_rad()?,
    });
    Ok(())
}

fn observe(w: &World, slot: &mut Slot, sh: &Shared, into_final: bool) -> Result<()> {
    let s = w.state();
    let mut task = [0f32; contract::MAX_TASK_DIM];
    slot.tracker
        .write_block(&mut task[..sh.task_dim])
        .map_err(|e| EnvError::Invalid(e.to_string()))?;
    let t = episode_t(slot);
    let prev_action: [f32; ACTION_DIM] =
        core::array::from_fn(|i| slot.ep.prev_action.get(i).copied().unwrap_or(0.0));
    let mut p = s.proprio(prev_action);
    if let Some(d) = &slot.ep.domain {
        sh.cfg
            .domain_randomization
            .observe_imu(&mut slot.rng, &d.sample, &mut p);
    }
    let clock = ReferenceClock {
        t_s: t,
        tau_s: tau_of(slot, sh),
        duration_s: sh.reference.duration_s(),
    };
    let reference_now = sh.reference.sample(t).targets();
    if !slot.critic.is_empty() {
        let robot = bodies_of(&s);
        let refb = clock.active().then(|| reference_bodies(&sh.reference, t));
        let out = if into_final {
            &mut slot.final_critic
        } else {
            &mut slot.critic
        };
        crate::tracking::write_critic_extra(&robot, refb.as_ref(), out);
    }
    let out = if into_final {
        &mut slot.final_obs
    } else {
        &mut slot.obs
    };
    contract::write_observation(
        &sh.layout,
        &p,
        &task[..sh.task_dim],
        &clock,
        &reference_now,
        &robot_targets(&s),
        out,
    )
    .map_err(|(block, e)| EnvError::NonFinite {
        what: format!("observation ({} block): {e}", block.name()),
        env: 0,
    })
}

fn step_one(i: usize, w: &mut World, slot: &mut Slot, sh: &Shared) -> Result<()> {
    let (reference, cfg) = (&sh.reference, &sh.cfg);
    let with_env = |e: EnvError| in_env(e, i);
    let mut q_target = [0f64; NUM_JOINTS];
    action_to_targets(&slot.action, &mut q_target).map_err(|e| EnvError::NonFinite {
        what: format!("action: {e}"),
        env: i,
    })?;
    // The bodies before the step (their velocities over it are finite differences).
    let needs_bodies = matches!(cfg.reward_terms, RewardTerms::Body(_))
        || matches!(cfg.terminations, Terminations::Anchor(_));
    let robot_before = needs_bodies.then(|| bodies_of(&w.state()));
    let tick = std::time::Instant::now();
    match &mut slot.ep.domain {
        None => {
            w.set_command(&g1_model::motor::hold(&q_target));
            w.step_control_observed(&mut slot.tracker)?;
        }
        Some(d) => {
            // Latency: the previous command holds for the first k physics steps.
            let n = w.decimation();
            let k = (d.sample.latency_physics_steps as usize).min(n);
            if k > 0 {
                w.set_command(&d.command(&d.held_q_target_rad, sh.actuation));
                w.step_observed(k, &mut slot.tracker)?;
            }
            w.set_command(&d.command(&q_target, sh.actuation));
            w.step_observed(n - k, &mut slot.tracker)?;
            d.held_q_target_rad = q_target;
        }
    }
    slot.physics_s = tick.elapsed().as_secs_f64();
    slot.ep.steps += 1;
    let s = w.state();
    let t = episode_t(slot);
    let r = reference.sample(t);
    let errors = tracking_errors(&s, &r);
    let bodies = robot_before.map(|before| {
        let dt = g1_model::CONTROL_DT_S;
        let robot_now = bodies_of(&s);
        let ref_now = reference_bodies(reference, t);
        let ref_before = reference_bodies(reference, t - dt);
        (
            BodyMotion::between(&before, &robot_now, dt),
            BodyMotion::between(&ref_before, &ref_now, dt),
        )
    });
    let (reward, terms) = match (&cfg.reward_terms, &bodies) {
        (RewardTerms::Body(b), Some((robot, refm))) => {
            let bt = crate::tracking::body_terms(
                b,
                robot,
                refm,
                &slot.action,
                &slot.ep.prev_action,
                &s.q_rad,
            );
            for (d, v) in slot
                .detail
                .iter_mut()
                .zip(bt.kernels.iter().chain(&bt.penalties))
            {
                *d = *v;
            }
            (bt.reward, bt.families)
        }
        _ => {
            let (reward, terms) = tracking_reward(&errors, cfg);
            for (d, v) in slot.detail.iter_mut().zip(&terms) {
                *d = *v;
            }
            (reward, terms)
        }
    };
    slot.ep.prev_action.copy_from_slice(&slot.action);
    if let Some(m) = (0..slot.detail.len()).find(|&m| !slot.detail[m].is_finite()) {
        return Err(EnvError::NonFinite {
            what: format!(
                "reward term `{}`",
                tracking_term_names(&cfg.reward_terms)[m]
            ),
            env: i,
        });
    }
    if !reward.is_finite() {
        return Err(EnvError::NonFinite {
            what: "tracking reward".into(),
            env: i,
        });
    }
    let period = slot.tracker.take_period(&mut slot.task_terms);
    let clock = ReferenceClock {
        t_s: t,
        tau_s: tau_of(slot, sh),
        duration_s: reference.duration_s(),
    };
    if !period.reward.is_finite() {
        return Err(EnvError::NonFinite {
            what: "task reward".into(),
            env: i,
        });
    }
    let reward = match cfg.reward {
        RewardMode::Tracking => reward,
        RewardMode::Unified => period.reward + clock.tracking_weight() * reward,
        RewardMode::TaskOnly => period.reward,
    };
    slot.errors = errors;
    slot.terms = terms;
    slot.reward = reward as f32;
    slot.task_reward = period.reward as f32;
    slot.ep.ret += reward;
    slot.ep.task_ret += period.reward;
    for (sum, term) in slot.ep.term_sums.iter_mut().zip(terms) {
        *sum += term;
    }
    for (sum, v) in slot.ep.task_term_sums.iter_mut().zip(&slot.task_terms) {
        *sum += v;
    }
    // Reference-relative tests only while the reference is followed (t < τ).
    let active = clock.active();
    let rules = termination_rules(
        cfg,
        sh.tilt,
        &s,
        &r,
        errors[2],
        bodies.as_ref().map(|(robot, refm)| (&robot.now, &refm.now)),
        active,
        slot.tracker.state().fallen,
    );
    slot.terminated = !rules.is_empty();
    slot.truncated = !slot.terminated && t + g1_model::CONTROL_DT_S > horizon_of(slot, sh) + 1e-9;
    if slot.terminated || slot.truncated {
        observe(w, slot, sh, true).map_err(with_env)?;
        let steps = slot.ep.steps.max(1) as f64;
        let state = slot.tracker.state();
        slot.finished = Some(Episode {
            steps: slot.ep.steps,
            ret: slot.ep.ret,
            term_means: slot.ep.term_sums.map(|x| x / steps),
            terminated: slot.terminated,
            end_t_s: t,
            tau_s: slot.ep.tau_s,
            succeeded: state.succeeded(),
            task_ret: slot.ep.task_ret,
            task_term_means: slot.ep.task_term_sums.iter().map(|x| x / steps).collect(),
            task: state.clone(),
            rules,
        });
        begin_episode(w, slot, sh)?;
    }
    observe(w, slot, sh, false).map_err(with_env)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crouch() -> Reference {
        motion::synthetic::crouch(2.0, 0.12, 30.0).unwrap()
    }

    /// The robot exactly at the reference's frame `t_s`.
    fn at_frame(r: &Reference, t_s: f64) -> (RobotState, motion::RefFrame) {
        (reset_state(r, t_s), r.sample(t_s))
    }

    fn rules_of(cfg: &TrackingConfig, s: &RobotState, f: &motion::RefFrame, active: bool) -> Rules {
        let e = tracking_errors(s, f);
        termination_rules(cfg, TiltRule::Absolute, s, f, e[2], None, active, false)
    }

    #[test]
    fn each_method_termination_fires_just_past_its_bound_and_not_just_inside() {
        let r = crouch();
        let cfg = TrackingConfig::default();
        let (s, f) = at_frame(&r, 0.5);
        assert!(rules_of(&cfg, &s, &f, true).is_empty());
        let eps = 1e-6;
        // Pelvis distance (0.5 m), horizontally.
        for (d, fires) in [(0.5 - eps, false), (0.5 + eps, true)] {
            let mut m = s;
            m.pelvis_in_world_m[0] += d;
            let got = rules_of(&cfg, &m, &f, true);
            assert_eq!(got.has(Rule::PelvisDistance), fires, "{d}: {got:?}");
            // … only while the reference is followed.
            assert!(!rules_of(&cfg, &m, &f, false).has(Rule::PelvisDistance));
        }
        // Pelvis below the reference (0.3 m): lowered with the whole body, so the hands and feet
        // stay matched relative to the pelvis.
        for (d, fires) in [(0.3 - eps, false), (0.3 + eps, true)] {
            let mut m = s;
            m.pelvis_in_world_m[2] -= d;
            assert_eq!(
                rules_of(&cfg, &m, &f, true).has(Rule::PelvisBelow),
                fires,
                "{d}"
            );
        }
        // Hands/feet rms (0.4 m), on a constructed error.
        let e = tracking_errors(&s, &f);
        for (rms, fires) in [(0.4 - eps, false), (0.4 + eps, true)] {
            let got = termination_rules(
                &cfg,
                TiltRule::Absolute,
                &s,
                &f,
                rms * rms,
                None,
                true,
                false,
            );
            assert_eq!(got.has(Rule::HandsFeetRms), fires, "{rms}");
        }
        assert!(e[2] < 1e-20);
        // Tilt (uprightness 0.5: 60°), whatever the reference.
        for (deg, fires) in [(60.0 - 1e-4, false), (60.0 + 1e-4, true)] {
            let mut m = s;
            let h = 0.5 * f64::to_radians(deg);
            m.pelvis_quat_wxyz = [h.cos(), h.sin(), 0.0, 0.0];
            assert_eq!(
                rules_of(&cfg, &m, &f, false).has(Rule::Tilt),
                fires,
                "{deg}°"
            );
        }
        // The task layer's fall, always.
        let got = termination_rules(&cfg, TiltRule::Absolute, &s, &f, 0.0, None, false, true);
        assert!(got.has(Rule::TaskFall));
    }

    #[test]
    fn the_anchor_terminations_replace_the_method_tests_and_have_no_horizontal_one() {
        let r = crouch();
        let cfg = TrackingConfig {
            terminations: Terminations::Anchor(crate::tracking::AnchorTerminations::TRACKERS),
            ..TrackingConfig::default()
        };
        let (s, f) = at_frame(&r, 0.5);
        let mut far = s;
        far.pelvis_in_world_m[0] += 2.0;
        assert!(
            rules_of(&cfg, &far, &f, true).is_empty(),
            "2 m ahead, upright: no rule"
        );
        // The whole robot 0.25 m low: anchor and end effectors, just past and just inside.
        let eps = 1e-6;
        for (d, fires) in [(0.25 - eps, false), (0.25 + eps, true)] {
            let mut m = s;
            m.pelvis_in_world_m[2] -= d;
            let got = rules_of(&cfg, &m, &f, true);
            assert_eq!(got.has(Rule::AnchorHeight), fires, "{d}: {got:?}");
            assert_eq!(got.has(Rule::EndEffectorHeight), fires, "{d}: {got:?}");
            assert!(!got.has(Rule::PelvisBelow) && !got.has(Rule::PelvisDistance));
            assert!(rules_of(&cfg, &m, &f, false).is_empty(), "released: {d}");
        }
    }

    #[test]
    fn episodes_time_out_at_the_curriculum_horizon_and_start_before_it() {
        let r = crouch();
        let cfg = TrackingConfig {
            horizon_s: Some(0.5),
            ..lenient()
        };
        let mut env = TrackingEnv::new(Task::Flat, r, cfg, 2, 1, 3).unwrap();
        env.reset_all().unwrap();
        let zero = vec![0f32; 2 * ACTION_DIM];
        let mut ended = Vec::new();
        for _ in 0..40 {
            ended.extend(env.step(&zero).unwrap().episodes);
        }
        assert!(!ended.is_empty());
        for e in &ended {
            assert!(
                !e.terminated && e.end_t_s <= 0.5 + 1e-9 && e.end_t_s > 0.45,
                "{e:?}"
            );
        }
        // Moved on: episodes now run to the new horizon.
        env.set_horizon_s(Some(0.8));
        env.reset_all().unwrap();
        let mut ended = Vec::new();
        for _ in 0..30 {
            ended.extend(env.step(&zero).unwrap().episodes);
        }
        assert!(!ended.is_empty());
        assert!(
            ended
                .iter()
                .all(|e| !e.terminated && e.end_t_s > 0.75 && e.end_t_s <= 0.8 + 1e-9),
            "{ended:?}"
        );
        // Reference-state inits start before the horizon.
        let cfg = TrackingConfig {
            horizon_s: Some(0.5),
            reset: ResetMode::ReferenceStateInit,
            ..lenient()
        };
        let mut env = TrackingEnv::new(Task::Flat, crouch(), cfg, 16, 1, 4).unwrap();
        env.reset_all().unwrap();
        for i in 0..16 {
            assert!(env.episode_time_s(i).unwrap() < 0.5, "{i}");
        }
    }

    #[test]
    fn a_reset_at_a_reference_frame_tracks_it_perfectly() {
        let r = crouch();
        let f = r.sample(0.6);
        let s = reset_state(&r, 0.6);
        let e = tracking_errors(&s, &f);
        assert!(e.iter().all(|x| x.abs() < 1e-12), "{e:?}");
        let (rew, terms) = tracking_reward(&e, &TrackingConfig::default());
        assert!((rew - 1.0).abs() < 1e-12 && terms.iter().all(|t| (t - 1.0).abs() < 1e-12));
        // A known error lowers exactly the matching term.
        let mut s2 = s;
        s2.q_rad[3] += 0.29;
        let e2 = tracking_errors(&s2, &f);
        assert!((e2[0] - 0.29 * 0.29 / 29.0).abs() < 1e-12);
        let (_, t2) = tracking_reward(&e2, &TrackingConfig::default());
        assert!((t2[0] - (-20.0 * 0.29 * 0.29 / 29.0f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn episodes_time_out_at_the_end_of_the_reference_and_restart() {
        let cfg = TrackingConfig {
            reset: ResetMode::FirstFrame,
            // Never terminate: this test is about time-outs.
            fall_uprightness: -2.0,
            fall_height_m: 10.0,
            max_root_error_m: 10.0,
            max_end_effector_error_m: 10.0,
            ..TrackingConfig::default()
        };
        let r = motion::synthetic::crouch(0.5, 0.05, 30.0).unwrap();
        let mut env = TrackingEnv::new(Task::Flat, r, cfg, 2, 1, 7).unwrap();
        env.reset_all().unwrap();
        let zeros = vec![0.0; 2 * ACTION_DIM];
        let mut ended_at = None;
        for k in 1..=20 {
            let out = env.step(&zeros).unwrap();
            assert!(out.rewards.iter().all(|r| r.is_finite() && *r > 0.0));
            if out.truncated[0] {
                ended_at = Some(k);
                assert_eq!(out.episodes.len(), 2);
                assert!(out.final_obs.iter().any(|x| *x != 0.0));
                break;
            }
        }
        // 0.5 s at 30 Hz: 15 control steps.
        assert_eq!(ended_at, Some(15));
    }

    /// Never terminate by tracking error or height: these tests are about τ and tilt.
    fn lenient() -> TrackingConfig {
        TrackingConfig {
            reset: ResetMode::FirstFrame,
            fall_height_m: 10.0,
            max_root_error_m: 10.0,
            max_end_effector_error_m: 10.0,
            ..TrackingConfig::default()
        }
    }

    #[test]
    fn a_fixed_release_masks_the_reference_and_ends_the_episode_after_its_window() {
        let cfg = TrackingConfig {
            release: ReleaseTime::Fixed { tau_s: 0.5 },
            after_release_s: 0.3,
            fall_uprightness: -2.0,
            ..lenient()
        };
        let r = motion::synthetic::crouch(1.0, 0.05, 30.0).unwrap();
        let mut env = TrackingEnv::new(Task::Flat, r, cfg, 1, 1, 3).unwrap();
        env.reset_all().unwrap();
        let r0 = Layout::new(Task::Flat).reference_offset();
        let mut obs = Vec::new();
        let stand = [0.0f32; ACTION_DIM];
        let mut ended_at = None;
        for k in 1..=40 {
            let out = env.step(&stand).unwrap();
            if out.terminated[0] {
                panic!("terminated at step {k}");
            }
            if out.truncated[0] {
                ended_at = Some(k);
                assert_eq!(out.episodes[0].tau_s, Some(0.5));
                break;
            }
            env.observations_into(&mut obs);
            let t = k as f64 / 30.0;
            let block = &obs[r0..];
            if t < 0.5 - 1e-9 {
                assert_eq!(block[0], 1.0, "active at t = {t}");
                assert_eq!(block[2], 0.5, "τ observed");
            } else {
                assert!(block.iter().all(|&x| x == 0.0), "masked at t = {t}");
            }
        }
        // τ + 0.3 s = 0.8 s: 24 control steps, past nothing of the 1 s reference.
        assert_eq!(ended_at, Some(24));
    }

    /// A box-jump env on a 3 s crouch with the bundled spec's first candidate.
    fn box_jump_env(reward: RewardMode, n: usize) -> TrackingEnv {
        let spec = task::TaskSpec::bundled(Task::BoxJump).unwrap();
        let cfg = TrackingConfig {
            release: ReleaseTime::Fixed { tau_s: 0.6 },
            after_release_s: 0.2,
            fall_uprightness: -2.0,
            reward,
            ..lenient()
        };
        let r = motion::synthetic::crouch(3.0, 0.1, 30.0).unwrap();
        TrackingEnv::with_scene(
            &spec.scene(),
            r,
            cfg,
            spec.candidates.first().cloned(),
            n,
            1,
            5,
        )
        .unwrap()
    }

    #[test]
    fn the_unified_reward_is_task_plus_the_fading_tracking_weight_and_task_only_masks_throughout() {
        let mut unified = box_jump_env(RewardMode::Unified, 1);
        let mut task_only = box_jump_env(RewardMode::TaskOnly, 1);
        let mut tracking = box_jump_env(RewardMode::Tracking, 1);
        for e in [&mut unified, &mut task_only, &mut tracking] {
            e.reset_all().unwrap();
        }
        let r0 = Layout::new(Task::BoxJump).reference_offset();
        let stand = [0.0f32; ACTION_DIM];
        let mut obs = Vec::new();
        let mut seen_fade = false;
        // (Zero actions under the convention gains tip the G1 over after about 1 s: this test
        // stays within τ + 0.2 s = 0.8 s.)
        for k in 1..24 {
            let (u, o, t) = (
                unified.step(&stand).unwrap(),
                task_only.step(&stand).unwrap(),
                tracking.step(&stand).unwrap(),
            );
            if u.truncated[0] || u.terminated[0] {
                // τ + 0.2 s = 0.8 s: 24 steps, after this loop's 23.
                panic!(
                    "ended at step {k}: fallen {:?} terminated {:?}",
                    u.episodes.iter().map(|e| e.task.fallen).collect::<Vec<_>>(),
                    (u.terminated, o.terminated, t.terminated)
                );
            }
            let time = k as f64 / 30.0;
            let lambda = ReferenceClock {
                t_s: time,
                tau_s: 0.6,
                duration_s: 3.0,
            }
            .tracking_weight();
            seen_fade |= lambda > 0.0 && lambda < 0.5;
            // Same seed, same actions: the three worlds are identical, only rewards differ.
            assert_eq!(u.terms, t.terms);
            assert_eq!(u.task_rewards, o.task_rewards);
            let expect = (f64::from(u.task_rewards[0])
                + lambda * crate::env::tracking_reward(&u.errors[0], unified.config()).0)
                as f32;
            // (The task reward arrives rounded to f32; the env adds it in f64.)
            assert!(
                (u.rewards[0] - expect).abs() <= 1e-6 * expect.abs().max(1.0),
                "step {k}: {} vs {expect}",
                u.rewards[0]
            );
            assert_eq!(o.rewards[0], o.task_rewards[0]);
            assert_eq!(
                t.rewards[0].to_bits(),
                { crate::env::tracking_reward(&t.errors[0], tracking.config()).0 as f32 }.to_bits()
            );
            if time >= 0.6 - 1e-9 {
                assert_eq!(u.rewards[0], u.task_rewards[0], "λ = 0 from τ on");
            }
            // Task-only: the reference block is zero from the first step.
            task_only.observations_into(&mut obs);
            assert!(obs[r0..].iter().all(|&x| x == 0.0), "step {k}");
            unified.observations_into(&mut obs);
            assert_eq!(obs[r0] == 1.0, time < 0.6 - 1e-9, "step {k}");
        }
        assert!(
            seen_fade,
            "the fade between 0.54 s and 0.6 s was stepped through"
        );
        // Without a candidate there is no task reward to train on.
        let r = motion::synthetic::crouch(3.0, 0.1, 30.0).unwrap();
        let cfg = TrackingConfig {
            reward: RewardMode::Unified,
            ..lenient()
        };
        let e = TrackingEnv::new(Task::Flat, r, cfg, 1, 1, 0).unwrap_err();
        assert!(e.to_string().contains("candidate"), "{e}");
    }

    #[test]
    fn state_pool_episodes_start_where_the_snapshots_were_taken() {
        let mut src = box_jump_env(RewardMode::Tracking, 2);
        src.reset_all().unwrap();
        let stand = [0.0f32; 2 * ACTION_DIM];
        for _ in 0..9 {
            src.step(&stand).unwrap();
        }
        let snap = src.snapshot(1).unwrap();
        assert!((snap.t_s - 0.3).abs() < 1e-9);
        let mut dst = box_jump_env(RewardMode::TaskOnly, 1);
        dst.set_reset_mode(ResetMode::StatePool);
        // No pool: a clear error.
        let e = dst.reset_all().unwrap_err();
        assert!(e.to_string().contains("start states"), "{e}");
        let mut bad = snap.clone();
        bad.physics.pop();
        assert!(dst.set_start_pool(vec![bad]).is_err());
        dst.set_start_pool(vec![snap.clone()]).unwrap();
        dst.reset_all().unwrap();
        assert_eq!(dst.episode_time_s(0), Some(snap.t_s));
        let (a, b) = (dst.robot_state(0).unwrap(), src.robot_state(1).unwrap());
        assert_eq!(
            a.q_rad.map(f64::to_bits),
            b.q_rad.map(f64::to_bits),
            "restored exactly"
        );
        // And it steps on exactly as the source world does.
        let one = [0.0f32; ACTION_DIM];
        dst.step(&one).unwrap();
        src.step(&stand).unwrap();
        assert_eq!(
            dst.robot_state(0)
                .unwrap()
                .pelvis_in_world_m
                .map(f64::to_bits),
            src.robot_state(1)
                .unwrap()
                .pelvis_in_world_m
                .map(f64::to_bits)
        );
    }

    #[test]
    fn adaptive_starts_follow_failures_stay_in_the_prefix_and_mix_in_uniform() {
        let mut a = AdaptiveStarts::new(2.0);
        assert_eq!(a.failures().len(), 6);
        let mut rng = g1_sim::world_rng(3, 0);
        // No failures yet: uniform over the usable frames.
        let mut hist = [0usize; 6];
        for _ in 0..6000 {
            let f = a.draw(&mut rng, 59, 30.0);
            assert!(f <= 59);
            hist[(f / 10) as usize] += 1;
        }
        assert!(hist.iter().all(|&h| (800..1200).contains(&h)), "{hist:?}");
        // Failures at 1.5 s weigh bin 4 and, less, bins 3 and 2; bins 0–1 keep the uniform 20 %.
        for _ in 0..50 {
            a.add_failure(1.5);
        }
        assert_eq!(a.failures()[4], 50.0);
        assert!((a.failures()[3] - 30.0).abs() < 1e-9);
        assert!((a.failures()[2] - 18.0).abs() < 1e-9);
        let mut hist = [0usize; 6];
        for _ in 0..10_000 {
            hist[(a.draw(&mut rng, 59, 30.0) / 10) as usize] += 1;
        }
        let p = |b: usize| hist[b] as f64 / 10_000.0;
        let expect4 = 0.2 / 6.0 + 0.8 * 50.0 / 98.0;
        assert!((p(4) - expect4).abs() < 0.02, "{hist:?}");
        assert!((p(0) - 0.2 / 6.0).abs() < 0.01, "{hist:?}");
        // A shorter usable prefix (before τ) never draws past it.
        for _ in 0..2000 {
            assert!(a.draw(&mut rng, 17, 30.0) <= 17);
        }
        assert_eq!(a.draw(&mut rng, 0, 30.0), 0);
        a.decay();
        assert!((a.failures()[4] - 50.0 * AdaptiveStarts::DECAY).abs() < 1e-9);
    }

    #[test]
    fn adaptive_starts_are_thread_independent_and_restorable() {
        let cfg = TrackingConfig {
            reset: ResetMode::AdaptiveStateInit,
            ..TrackingConfig::default()
        };
        let run = |threads: usize| {
            let mut env = TrackingEnv::new(Task::Flat, crouch(), cfg, 6, threads, 9).unwrap();
            env.reset_all().unwrap();
            let mut rng = g1_sim::world_rng(1, 0);
            let mut starts = Vec::new();
            for _ in 0..60 {
                let a: Vec<f32> = (0..6 * ACTION_DIM)
                    .map(|_| rng.random_range(-2.0f32..2.0))
                    .collect();
                env.step(&a).unwrap();
                let (_, eps, _) = env.save_state().unwrap();
                starts.extend(eps.iter().map(|e| e.start_t_s.to_bits()));
            }
            (
                starts,
                env.start_failures()
                    .iter()
                    .map(|f| f.to_bits())
                    .collect::<Vec<_>>(),
                env,
            )
        };
        let (s1, f1, env) = run(1);
        let (s2, f2, _) = run(2);
        assert_eq!(s1, s2);
        assert_eq!(f1, f2);
        assert!(
            env.start_failures().iter().any(|&f| f > 0.0),
            "random actions fail somewhere"
        );
        let mut other = TrackingEnv::new(Task::Flat, crouch(), cfg, 6, 1, 9).unwrap();
        other.set_start_failures(env.start_failures()).unwrap();
        assert_eq!(other.start_failures(), env.start_failures());
        assert!(other.set_start_failures(&[1.0, f64::NAN]).is_err());
        assert!(other.set_start_failures(&[]).is_ok());
    }

    #[test]
    fn release_times_are_drawn_per_world_within_the_window_and_resets_stay_before_them() {
        let cfg = TrackingConfig {
            release: ReleaseTime::Uniform {
                min_s: 0.6,
                max_s: 1.4,
            },
            reset: ResetMode::ReferenceStateInit,
            ..lenient()
        };
        let mut env = TrackingEnv::new(Task::Flat, crouch(), cfg, 8, 2, 5).unwrap();
        env.reset_all().unwrap();
        let taus: Vec<f64> = (0..8).map(|i| env.tau_s(i).unwrap()).collect();
        assert!(taus.iter().all(|t| (0.6..=1.4).contains(t)), "{taus:?}");
        assert!(taus.windows(2).any(|w| w[0] != w[1]), "{taus:?}");
        let (_, episodes, _) = env.save_state().unwrap();
        for (e, tau) in episodes.iter().zip(&taus) {
            assert!(
                e.start_t_s < *tau,
                "a reset at {} after τ {tau}",
                e.start_t_s
            );
            assert_eq!(e.tau_s, Some(*tau));
        }
        // Same seed, same draws.
        let mut again = TrackingEnv::new(Task::Flat, crouch(), cfg, 8, 1, 5).unwrap();
        again.reset_all().unwrap();
        let bits = |e: &TrackingEnv| -> Vec<u64> {
            (0..8).map(|i| e.tau_s(i).unwrap().to_bits()).collect()
        };
        assert_eq!(bits(&env), bits(&again));
        // A window past the reference's end is refused by name.
        let bad = TrackingConfig {
            release: ReleaseTime::Uniform {
                min_s: 1.0,
                max_s: 2.5,
            },
            ..cfg
        };
        let e = TrackingEnv::new(Task::Flat, crouch(), bad, 1, 1, 5).unwrap_err();
        assert!(
            e.to_string().contains("tracking.release")
                && e.to_string().contains("outside the reference"),
            "{e}"
        );
        assert_eq!(ReleaseTime::parse("uniform:0.6,1.4"), Ok(cfg.release));
        assert_eq!(
            ReleaseTime::parse("fixed:2"),
            Ok(ReleaseTime::Fixed { tau_s: 2.0 })
        );
        assert_eq!(ReleaseTime::parse("never"), Ok(ReleaseTime::Never));
        assert!(ReleaseTime::parse("uniform:2,1").is_err());
        assert!(ReleaseTime::parse("sometimes").is_err());
    }

    #[test]
    fn an_inverted_reference_ends_nothing_under_the_follow_reference_tilt_rule() {
        // The G1 upside down in the air (1.2 m up), as a handstand reference is at its end.
        let q = g1_model::pose::DEFAULT_STANDING.q_rad;
        let poses: Vec<motion::Pose> = (0..30)
            .map(|_| ([0.0, 0.0, 1.2], [0.0, 1.0, 0.0, 0.0], q))
            .collect();
        let r = Reference::from_poses(30.0, "inverted", &poses, motion::ContactRule::default())
            .unwrap();
        let first_step = |tilt_rule: TiltRule| {
            let cfg = TrackingConfig {
                tilt_rule: Some(tilt_rule),
                release: ReleaseTime::Fixed { tau_s: 0.5 },
                ..lenient()
            };
            let mut env = TrackingEnv::new(Task::Handstand, r.clone(), cfg, 1, 1, 1).unwrap();
            env.reset_all().unwrap();
            env.step(&[0.0; ACTION_DIM]).unwrap().terminated[0]
        };
        assert!(
            first_step(TiltRule::Absolute),
            "absolute: inverted is a fall"
        );
        assert!(
            !first_step(TiltRule::FollowReference),
            "inverted with the reference"
        );
        let env = TrackingEnv::new(Task::Handstand, r, lenient(), 1, 1, 1).unwrap();
        assert_eq!(
            env.tilt_rule(),
            TiltRule::FollowReference,
            "the handstand's rule"
        );
    }
}

#[cfg(test)]
mod domain_tests {
    use super::*;
    use crate::domain::{DomainSample, ScaleRange};
    use std::sync::Arc;

    fn crouch() -> Reference {
        motion::synthetic::crouch(2.0, 0.12, 30.0).unwrap()
    }

    /// First-frame resets without joint noise, never ended by tracking error in a few steps.
    fn plain(dr: DomainRandomization) -> TrackingConfig {
        TrackingConfig {
            reset: ResetMode::FirstFrame,
            reset_noise_rad: 0.0,
            fall_height_m: 10.0,
            max_root_error_m: 10.0,
            max_end_effector_error_m: 10.0,
            domain_randomization: dr,
            ..TrackingConfig::default()
        }
    }

    fn actions(seed: u64, n: usize, steps: usize) -> Vec<Vec<f32>> {
        let mut rng = g1_sim::world_rng(seed, 0);
        (0..steps)
            .map(|_| {
                (0..n * ACTION_DIM)
                    .map(|_| rng.random_range(-1.5f32..1.5))
                    .collect()
            })
            .collect()
    }

    /// Observation, reward, final-observation and termination bits of a rollout.
    fn rollout_bits(env: &mut TrackingEnv, actions: &[Vec<f32>]) -> Vec<u32> {
        let mut bits = Vec::new();
        let mut obs = Vec::new();
        env.reset_all().unwrap();
        env.observations_into(&mut obs);
        bits.extend(obs.iter().map(|x| x.to_bits()));
        for a in actions {
            let out = env.step(a).unwrap();
            env.observations_into(&mut obs);
            bits.extend(obs.iter().map(|x| x.to_bits()));
            bits.extend(out.rewards.iter().map(|x| x.to_bits()));
            bits.extend(out.final_obs.iter().map(|x| x.to_bits()));
            bits.extend(out.terminated.iter().map(|&t| u32::from(t)));
        }
        bits
    }

    fn shares_model(env: &TrackingEnv, i: usize, j: usize) -> bool {
        let model = |k: usize| env.world(k).unwrap().data().model();
        Arc::ptr_eq(model(i), model(j))
    }

    #[test]
    fn off_is_bit_identical_to_a_config_without_the_field_and_draws_nothing() {
        // A run file written before domain randomisation existed.
        let mut json = serde_json::to_value(TrackingConfig::default()).unwrap();
        json.as_object_mut()
            .unwrap()
            .remove("domain_randomization")
            .unwrap();
        let old: TrackingConfig = serde_json::from_value(json).unwrap();
        assert_eq!(old.domain_randomization, DomainRandomization::OFF);
        assert_eq!(old, TrackingConfig::default());
        let acts = actions(3, 3, 40);
        let run = |cfg: TrackingConfig| {
            let mut env = TrackingEnv::new(Task::Flat, crouch(), cfg, 3, 2, 8).unwrap();
            let bits = rollout_bits(&mut env, &acts);
            assert!(env.domain_episode(0).is_none());
            assert!(shares_model(&env, 0, 2), "off: one shared model");
            let (_, eps, _) = env.save_state().unwrap();
            let saved = serde_json::to_string(&eps[0]).unwrap();
            assert!(!saved.contains("domain"), "{saved}");
            (bits, eps.iter().map(|e| e.rng_word_pos).collect::<Vec<_>>())
        };
        let a = run(TrackingConfig::default());
        let b = run(old);
        let c = run(TrackingConfig {
            domain_randomization: DomainRandomization::OFF,
            ..TrackingConfig::default()
        });
        assert_eq!(a, b);
        assert_eq!(a, c);
        // Off draws exactly what the environment drew before: the reset noise and start frame
        // per episode (the same stream positions as a config without the field).
        assert!(a.1.iter().all(|&p| p > 0));
    }

    #[test]
    fn mass_and_friction_scales_change_only_their_own_worlds_model() {
        let dr = DomainRandomization {
            friction_scale: ScaleRange::new(0.5, 1.25),
            link_mass_scale: ScaleRange::new(0.8, 1.2),
            ..DomainRandomization::OFF
        };
        let mut env = TrackingEnv::new(Task::Flat, crouch(), plain(dr), 2, 2, 4).unwrap();
        env.reset_all().unwrap();
        let shared = G1Sim::from_scene(
            &Scene::default_for(Task::Flat),
            &RobotOptions::with_physics(Physics::TRAINING),
        )
        .unwrap();
        let nominal = shared.model();
        let (_, nominal_inertia, nominal_friction) = crate::domain::read_params(nominal);
        let links = Nominal::of(&shared).unwrap().links;
        assert_eq!(
            links.len(),
            g1_model::NUM_BODIES,
            "every G1 link, no world body"
        );
        assert!(!shares_model(&env, 0, 1));
        let mut masses = Vec::new();
        for i in 0..2 {
            let d = env.domain_episode(i).unwrap().clone();
            let model = env.world(i).unwrap().data().model();
            let mass = model.body_mass();
            let (subtree, inertia, friction) = crate::domain::read_params(model);
            assert_eq!(d.sample.link_mass_scale.len(), links.len());
            assert!((0.5..=1.25).contains(&d.sample.friction_scale));
            for b in 0..model.nbody() {
                let s = links
                    .iter()
                    .position(|&l| l == b)
                    .map_or(1.0, |k| d.sample.link_mass_scale[k]);
                assert_eq!(mass[b].to_bits(), (nominal.body_mass()[b] * s).to_bits());
                for k in 0..3 {
                    assert_eq!(inertia[3 * b + k], nominal_inertia[3 * b + k] * s);
                }
            }
            let total: f64 = mass.iter().sum();
            assert!(
                (subtree[0] - total).abs() < 1e-9,
                "{} vs {total}",
                subtree[0]
            );
            for g in 0..model.ngeom() {
                assert_eq!(
                    friction[3 * g],
                    nominal_friction[3 * g] * d.sample.friction_scale
                );
                // Torsional and rolling friction are left alone.
                assert_eq!(friction[3 * g + 1], nominal_friction[3 * g + 1]);
            }
            masses.push(mass.to_vec());
        }
        assert_ne!(masses[0], masses[1], "each world its own draw");
        // The scene's model is untouched.
        let fresh = G1Sim::from_scene(
            &Scene::default_for(Task::Flat),
            &RobotOptions::with_physics(Physics::TRAINING),
        )
        .unwrap();
        assert_eq!(fresh.model().body_mass(), nominal.body_mass());
        // A new episode draws again, from the nominal values (not compounding).
        let before = env.domain_episode(0).unwrap().sample.clone();
        env.reset_all().unwrap();
        let after = env.domain_episode(0).unwrap().sample.clone();
        assert_ne!(before, after);
        let pelvis = links[0];
        assert_eq!(
            env.world(0).unwrap().data().model().body_mass()[pelvis],
            nominal.body_mass()[pelvis] * after.link_mass_scale[0]
        );
        // And a heavier robot moves differently from the same start.
        let zero = vec![0.0f32; 2 * ACTION_DIM];
        env.step(&zero).unwrap();
        let z = |e: &TrackingEnv, i| e.robot_state(i).unwrap().pelvis_in_world_m[2];
        let mut off = TrackingEnv::new(
            Task::Flat,
            crouch(),
            plain(DomainRandomization::OFF),
            2,
            1,
            4,
        )
        .unwrap();
        off.reset_all().unwrap();
        off.step(&zero).unwrap();
        assert_ne!(z(&env, 0), z(&off, 0));
    }

    #[test]
    fn gain_scales_reach_the_servos_model_or_the_motor_command() {
        let dr = DomainRandomization {
            kp_scale: ScaleRange::new(0.9, 1.1),
            kd_scale: ScaleRange::new(0.8, 1.2),
            ..DomainRandomization::OFF
        };
        // Position servos (the training physics): the gains are the model's, per world.
        let mut env = TrackingEnv::new(Task::Flat, crouch(), plain(dr), 2, 1, 6).unwrap();
        env.reset_all().unwrap();
        assert!(!shares_model(&env, 0, 1));
        for i in 0..2 {
            let s = env.domain_episode(i).unwrap().sample.clone();
            let model = env.world(i).unwrap().data().model();
            let layout = g1_sim::Layout::of(model);
            assert!(
                layout.is_err(),
                "scaled servos are not the convention gains"
            );
            for (j, spec) in g1_model::JOINTS.iter().enumerate() {
                let a = model
                    .actuator_id(g1_model::mjcf::actuator_name(spec.name))
                    .unwrap();
                let (gain, bias) = model.actuator_gain_bias(a).unwrap();
                assert_eq!(gain[0], spec.kp() * s.kp_scale[j]);
                assert_eq!(bias[1], -spec.kp() * s.kp_scale[j]);
                assert_eq!(bias[2], -spec.kd() * s.kd_scale[j]);
            }
            assert!(s.kp_scale.iter().all(|x| (0.9..=1.1).contains(x)));
        }
        env.step(&[0.0; 2 * ACTION_DIM]).unwrap();
        // The explicit motor PD: the gains are the command's; the model stays shared.
        let motor = TrackingConfig {
            physics: Physics::REFERENCE,
            ..plain(dr)
        };
        let mut env = TrackingEnv::new(Task::Flat, crouch(), motor, 2, 1, 6).unwrap();
        env.reset_all().unwrap();
        assert!(shares_model(&env, 0, 1));
        env.step(&[0.1; 2 * ACTION_DIM]).unwrap();
        for i in 0..2 {
            let s = &env.domain_episode(i).unwrap().sample;
            let cmd = env.world(i).unwrap().command();
            for (j, spec) in g1_model::JOINTS.iter().enumerate() {
                assert_eq!(cmd[j].kp, spec.kp() * s.kp_scale[j]);
                assert_eq!(cmd[j].kd, spec.kd() * s.kd_scale[j]);
            }
        }
    }

    #[test]
    fn latency_applies_each_command_the_drawn_physics_steps_late() {
        let dr = DomainRandomization {
            max_latency_physics_steps: 3,
            ..DomainRandomization::OFF
        };
        let n = 6;
        let mut env = TrackingEnv::new(Task::Flat, crouch(), plain(dr), n, 2, 2).unwrap();
        env.reset_all().unwrap();
        let sim = G1Sim::from_scene(
            &Scene::default_for(Task::Flat),
            &RobotOptions::with_physics(Physics::TRAINING),
        )
        .unwrap();
        let start = reset_state(&crouch(), 0.0);
        let mut manual: Vec<World> = (0..n).map(|_| sim.world(&start).unwrap()).collect();
        let mut held = vec![start.q_rad; n];
        let ks: Vec<usize> = (0..n)
            .map(|i| env.domain_episode(i).unwrap().sample.latency_physics_steps as usize)
            .collect();
        assert!(ks.iter().all(|&k| k <= 3), "{ks:?}");
        assert!(ks.contains(&0) && ks.iter().any(|&k| k > 0), "{ks:?}");
        for a in actions(5, n, 3) {
            env.step(&a).unwrap();
            for (i, w) in manual.iter_mut().enumerate() {
                let mut q = [0.0; NUM_JOINTS];
                action_to_targets(
                    a[i * ACTION_DIM..(i + 1) * ACTION_DIM].try_into().unwrap(),
                    &mut q,
                )
                .unwrap();
                // The previous command for k physics steps, then this one for the rest.
                w.set_command(&g1_model::motor::hold(&held[i]));
                w.step(ks[i]).unwrap();
                w.set_command(&g1_model::motor::hold(&q));
                w.step(4 - ks[i]).unwrap();
                held[i] = q;
                let (got, want) = (env.robot_state(i).unwrap(), w.state());
                assert_eq!(
                    got.q_rad.map(f64::to_bits),
                    want.q_rad.map(f64::to_bits),
                    "world {i}, k = {}",
                    ks[i]
                );
                assert_eq!(
                    env.domain_episode(i)
                        .unwrap()
                        .held_q_target_rad
                        .map(f64::to_bits),
                    q.map(f64::to_bits)
                );
            }
        }
        // Without latency the same actions give another motion (k > 0 did delay something).
        let mut on_time = TrackingEnv::new(
            Task::Flat,
            crouch(),
            plain(DomainRandomization::OFF),
            n,
            1,
            2,
        )
        .unwrap();
        on_time.reset_all().unwrap();
        for a in actions(5, n, 3) {
            on_time.step(&a).unwrap();
        }
        for (i, &k) in ks.iter().enumerate() {
            let same = env.robot_state(i).unwrap().q_rad == on_time.robot_state(i).unwrap().q_rad;
            assert_eq!(same, k == 0, "world {i}, k = {k}");
        }
        // A latency of a whole control period is refused by name.
        let bad = DomainRandomization {
            max_latency_physics_steps: 4,
            ..DomainRandomization::OFF
        };
        let e = TrackingEnv::new(Task::Flat, crouch(), plain(bad), 1, 1, 0).unwrap_err();
        assert!(e.to_string().contains("max_latency_physics_steps"), "{e}");
    }

    #[test]
    fn imu_biases_shift_and_noise_perturbs_the_observed_gyro_and_orientation() {
        let layout = Layout::new(Task::Flat);
        let (g0, _) = layout.field("root_ang_vel_in_body_rad_s").unwrap();
        let (q0, _) = layout.field("root_quat_wxyz").unwrap();
        let bias = DomainRandomization {
            gyro_bias_rad_s: 0.02,
            orientation_bias_rad: 0.02,
            ..DomainRandomization::OFF
        };
        let mut env = TrackingEnv::new(Task::Flat, crouch(), plain(bias), 2, 1, 3).unwrap();
        env.reset_all().unwrap();
        let mut obs = Vec::new();
        for step in 0..3 {
            if step > 0 {
                env.step(&[0.0; 2 * ACTION_DIM]).unwrap();
            }
            env.observations_into(&mut obs);
            for i in 0..2 {
                let s = env.domain_episode(i).unwrap().sample.clone();
                let st = env.robot_state(i).unwrap();
                let row = &obs[i * layout.obs_dim()..];
                for k in 0..3 {
                    assert!(s.gyro_bias_rad_s[k].abs() <= 0.02 && s.gyro_bias_rad_s[k] != 0.0);
                    assert_eq!(
                        row[g0 + k],
                        (st.pelvis_ang_vel_in_body_rad_s[k] + s.gyro_bias_rad_s[k]) as f32,
                        "step {step} world {i} axis {k}"
                    );
                }
                let q = motion::rotation::normalise(g1_model::kinematics::quat_mul(
                    &st.pelvis_quat_wxyz,
                    &motion::rotation::quat_from_axis_angle(s.orientation_bias_rad),
                ));
                let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
                for k in 0..4 {
                    assert_eq!(row[q0 + k], (sign * q[k]) as f32);
                }
                let tilt = motion::ik::rotation_error(st.pelvis_quat_wxyz, q);
                let angle = tilt.iter().map(|x| x * x).sum::<f64>().sqrt();
                assert!(
                    angle > 0.0 && angle <= 0.02 * 3f64.sqrt() + 1e-12,
                    "{angle}"
                );
            }
        }
        // White noise: a fresh error every observation, within its half-width.
        let noise = DomainRandomization {
            gyro_noise_rad_s: 0.05,
            ..DomainRandomization::OFF
        };
        let mut env = TrackingEnv::new(Task::Flat, crouch(), plain(noise), 1, 1, 3).unwrap();
        env.reset_all().unwrap();
        let mut errors = Vec::new();
        for _ in 0..4 {
            env.step(&[0.0; ACTION_DIM]).unwrap();
            env.observations_into(&mut obs);
            let st = env.robot_state(0).unwrap();
            let e = obs[g0] as f64 - st.pelvis_ang_vel_in_body_rad_s[0];
            assert!(e.abs() <= 0.05 + 1e-6, "{e}");
            assert_eq!(
                env.domain_episode(0).unwrap().sample.gyro_bias_rad_s,
                [0.0; 3]
            );
            errors.push(e);
        }
        assert!(errors.windows(2).all(|w| w[0] != w[1]), "{errors:?}");
    }

    #[test]
    fn randomised_runs_repeat_bit_for_bit_whatever_the_threads_and_resume_exactly() {
        let cfg = TrackingConfig {
            domain_randomization: DomainRandomization::robot(),
            ..TrackingConfig::default()
        };
        let acts = actions(9, 4, 30);
        let run = |threads: usize, seed: u64| {
            let mut env = TrackingEnv::new(Task::Flat, crouch(), cfg, 4, threads, seed).unwrap();
            let bits = rollout_bits(&mut env, &acts);
            let (_, eps, _) = env.save_state().unwrap();
            let samples =
                serde_json::to_string(&eps.iter().map(|e| e.domain.clone()).collect::<Vec<_>>())
                    .unwrap();
            (bits, samples, env)
        };
        let (b1, s1, env) = run(1, 7);
        let (b2, s2, _) = run(2, 7);
        assert_eq!(b1, b2, "observations and rewards, 1 vs 2 threads");
        assert_eq!(s1, s2, "draws, 1 vs 2 threads");
        let (b3, s3, _) = run(1, 8);
        assert_ne!(s1, s3, "another seed, other draws");
        assert_ne!(b1, b3);
        // Episodes ended and drew again within the rollout.
        assert!(
            env.save_state()
                .unwrap()
                .1
                .iter()
                .any(|e| e.start_t_s > 0.0 || e.steps < 30)
        );

        // Save mid-run, restore into a fresh environment, and both go on identically.
        let mut a = TrackingEnv::new(Task::Flat, crouch(), cfg, 4, 2, 7).unwrap();
        let _ = rollout_bits(&mut a, &acts[..12]);
        let (physics, episodes, obs) = a.save_state().unwrap();
        let json = serde_json::to_string(&episodes).unwrap();
        let episodes: Vec<EpisodeState> = serde_json::from_str(&json).unwrap();
        let mut b = TrackingEnv::new(Task::Flat, crouch(), cfg, 4, 1, 7).unwrap();
        b.restore_state(&physics, &episodes, &obs).unwrap();
        for i in 0..4 {
            assert_eq!(
                a.world(i).unwrap().data().model().body_mass(),
                b.world(i).unwrap().data().model().body_mass()
            );
        }
        let (mut oa, mut ob) = (Vec::new(), Vec::new());
        for act in &acts[12..] {
            let (ra, rb) = (a.step(act).unwrap(), b.step(act).unwrap());
            assert_eq!(
                ra.rewards.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                rb.rewards.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            a.observations_into(&mut oa);
            b.observations_into(&mut ob);
            assert_eq!(
                oa.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                ob.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
        }
        // A bad saved sample is refused by name.
        let mut bad = episodes.clone();
        if let Some(d) = bad[0].domain.as_mut() {
            d.sample.link_mass_scale.pop();
        }
        let e = b.restore_state(&physics, &bad, &obs).unwrap_err();
        assert!(e.to_string().contains("link mass scales"), "{e}");
    }

    #[test]
    fn the_settings_are_validated_and_travel_with_the_config() {
        let cfg = TrackingConfig {
            domain_randomization: DomainRandomization::robot(),
            ..TrackingConfig::default()
        };
        let text = serde_json::to_string(&cfg).unwrap();
        assert!(
            text.contains("\"friction_scale\":{\"min\":0.5,\"max\":1.25}"),
            "{text}"
        );
        let back: TrackingConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, cfg);
        // Partial settings: the missing terms are off.
        let mut json = serde_json::to_value(TrackingConfig::default()).unwrap();
        json["domain_randomization"] = serde_json::json!({"gyro_bias_rad_s": 0.01});
        let partial: TrackingConfig = serde_json::from_value(json).unwrap();
        assert_eq!(
            partial.domain_randomization,
            DomainRandomization {
                gyro_bias_rad_s: 0.01,
                ..DomainRandomization::OFF
            }
        );
        for (dr, field) in [
            (
                DomainRandomization {
                    friction_scale: ScaleRange::new(1.2, 0.8),
                    ..DomainRandomization::OFF
                },
                "friction_scale",
            ),
            (
                DomainRandomization {
                    link_mass_scale: ScaleRange::new(0.0, 1.0),
                    ..DomainRandomization::OFF
                },
                "link_mass_scale",
            ),
            (
                DomainRandomization {
                    gyro_noise_rad_s: f64::NAN,
                    ..DomainRandomization::OFF
                },
                "gyro_noise_rad_s",
            ),
        ] {
            let e = TrackingEnv::new(Task::Flat, crouch(), plain(dr), 1, 1, 0).unwrap_err();
            assert!(e.to_string().contains(field), "{e}");
        }
        // A fixed (degenerate) scale draws nothing but still applies.
        let fixed = DomainRandomization {
            friction_scale: ScaleRange::new(0.7, 0.7),
            ..DomainRandomization::OFF
        };
        let mut env = TrackingEnv::new(Task::Flat, crouch(), plain(fixed), 1, 1, 0).unwrap();
        env.reset_all().unwrap();
        assert_eq!(env.domain_episode(0).unwrap().sample.friction_scale, 0.7);
        assert_eq!(
            DomainSample {
                friction_scale: 0.7,
                ..DomainSample::nominal()
            },
            env.domain_episode(0).unwrap().sample
        );
    }
}
