//! Evaluation of a policy from the first frame: survival, success, the termination rules by
//! which episodes ended (how many, when), tracking errors and task terms — what `trainer eval`
//! prints, what the sweep and the ablations compare, and what a training run measures every
//! `eval_every` iterations (its learning curves).

use g1_model::contract::ACTION_DIM;
use serde::Serialize;
use tch::Tensor;

use crate::env::{ResetMode, Rule, TERMS, TrackingEnv};
use crate::policy::Policy;
use crate::train::{self, TrainConfig, TrainError};

/// Result alias.
pub type Result<T> = std::result::Result<T, TrainError>;

/// An environment error of an evaluation (named as such, with the environment's message).
fn env_err(e: crate::env::EnvError) -> TrainError {
    TrainError::Invalid(format!("evaluation: {e}"))
}

/// The policy `trainer eval` runs.
pub enum EvalPolicy {
    /// A network (trained or freshly initialised).
    Net(Box<Policy>),
    /// Zero actions: the default pose held by the motor PD.
    Zero,
    /// The reference's own joint positions as targets while it is followed (read from the
    /// richer reference block of the layout), the default pose once released: what the
    /// motor PD does with the reference alone.
    Reference(g1_model::contract::Layout),
}

/// The normalised action whose joint targets are `q_rad` (clamped to the joint ranges, as
/// [`g1_model::contract::action_to_targets`] clamps its targets).
pub fn action_for_targets(q_rad: &[f64; g1_model::NUM_JOINTS]) -> [f32; ACTION_DIM] {
    let default = &g1_model::pose::DEFAULT_STANDING.q_rad;
    core::array::from_fn(|i| {
        let j = &g1_model::JOINTS[i];
        ((j.clamp_q(q_rad[i]) - default[i]) / j.action_scale()) as f32
    })
}

impl EvalPolicy {
    fn act(&self, obs: &[f32], n: usize, d: usize) -> Result<Vec<f32>> {
        Ok(match self {
            EvalPolicy::Net(p) => {
                let o = Tensor::from_slice(obs)
                    .view([n as i64, d as i64])
                    .to_device(p.device());
                Vec::<f32>::try_from(
                    tch::no_grad(|| p.actor_mean(&o))
                        .flatten(0, -1)
                        .to_device(tch::Device::Cpu),
                )?
            }
            EvalPolicy::Zero => vec![0.0; n * ACTION_DIM],
            EvalPolicy::Reference(layout) => {
                let (r0, j0) = (
                    layout.reference_offset(),
                    layout.field("ref_q_minus_default_rad").map(|(o, _)| o),
                );
                let j0 = j0.ok_or_else(|| {
                    TrainError::Invalid(
                        "scripted:reference needs the richer reference block (the run's layout has no reference joints)".into(),
                    )
                })?;
                let default = &g1_model::pose::DEFAULT_STANDING.q_rad;
                let mut out = vec![0f32; n * ACTION_DIM];
                for (row, a) in obs.chunks_exact(d).zip(out.chunks_exact_mut(ACTION_DIM)) {
                    if row[r0] == 1.0 {
                        let q = core::array::from_fn(|i| default[i] + f64::from(row[j0 + i]));
                        a.copy_from_slice(&action_for_targets(&q));
                    }
                }
                out
            }
        })
    }
}

/// A task term's mean value in an evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct TermReport {
    /// Column name.
    pub name: String,
    /// Its weight in the candidate.
    pub weight: f64,
    /// Mean value per control step over every step of every episode.
    pub mean: f64,
}

/// The evaluation report.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// The checkpoint evaluated.
    pub checkpoint: String,
    /// The task.
    pub task: String,
    /// Episodes run.
    pub episodes: usize,
    /// The release time, s (`None`: the reference was followed to its end).
    pub tau_s: Option<f64>,
    /// Episode length, s (τ + completion + success hold, or the reference's duration).
    pub horizon_s: f64,
    /// Episodes that ran the whole horizon without a termination (fall, tracking loss).
    pub survival_rate: f64,
    /// Episodes still running at τ (not terminated before the release; all of them without
    /// a release).
    pub reached_tau_rate: f64,
    /// Episodes that succeeded by the task's Table IV criterion (held, and never fallen).
    pub success_rate: f64,
    /// Fraction of episodes in which each of the task's events latched.
    pub events: Vec<(String, f64)>,
    /// The candidate whose terms are reported.
    pub candidate: Option<String>,
    /// Mean task reward per control step.
    pub task_reward: f64,
    /// Mean undiscounted task return.
    pub task_return: f64,
    /// Every term of the candidate.
    pub task_terms: Vec<TermReport>,
    /// Root-mean-square error per tracking term over the steps before τ: joint pose (rad),
    /// joint velocity (rad/s), end effectors (m), root (m, with the orientation share).
    pub rms_errors: [f64; 4],
    /// Mean per-step reward of each tracking term before τ.
    pub term_rewards: [f64; 4],
    /// Mean undiscounted tracking return.
    pub mean_return: f64,
    /// Mean time of the terminations, s.
    pub mean_time_lost_s: Option<f64>,
    /// Earliest termination, s.
    pub first_time_lost_s: Option<f64>,
    /// Reference duration, s.
    pub reference_duration_s: f64,
    /// The physics evaluated under (`Physics::settings`).
    pub physics: String,
    /// For each termination rule that ended an episode: how many, and when.
    pub terminations: Vec<RuleReport>,
}

/// How often one termination rule ended an evaluation's episodes, and when. An episode ended by
/// two rules at once counts under both.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RuleReport {
    /// The rule ([`Rule::name`]).
    pub rule: String,
    /// Episodes it ended.
    pub episodes: usize,
    /// Mean episode time at which it fired, s.
    pub mean_s: f64,
    /// Earliest, s.
    pub first_s: f64,
}

/// The per-rule breakdown of finished episodes, in [`Rule::ALL`] order (rules that ended none
/// are left out).
pub fn termination_breakdown(episodes: &[crate::env::Episode]) -> Vec<RuleReport> {
    Rule::ALL
        .iter()
        .filter_map(|&rule| {
            let times: Vec<f64> = episodes
                .iter()
                .filter(|e| e.terminated && e.rules.has(rule))
                .map(|e| e.end_t_s)
                .collect();
            (!times.is_empty()).then(|| RuleReport {
                rule: rule.name().into(),
                episodes: times.len(),
                mean_s: times.iter().sum::<f64>() / times.len() as f64,
                first_s: times.iter().copied().fold(f64::INFINITY, f64::min),
            })
        })
        .collect()
}

/// The joint noise of an evaluation's starts, rad: the method's small seeded noise, whatever a
/// run trained with, so every run is measured on the same episodes.
pub const EVAL_JOINT_NOISE_RAD: f64 = 0.02;

/// Evaluate a policy deterministically from the first frame, released at `tau_s` (never if
/// `None`), over the whole horizon, in the run's scene with its task layer.
pub fn evaluate(
    policy: &EvalPolicy,
    cfg: &TrainConfig,
    episodes: usize,
    label: &str,
    tau_s: Option<f64>,
) -> Result<EvalReport> {
    Ok(evaluate_with(
        &EvalRun {
            policy,
            after: None,
            record_q: false,
            record_rollout: false,
        },
        cfg,
        episodes,
        label,
        tau_s,
    )?
    .0)
}

/// What an evaluation runs: one policy, or two chained (`after`: the policy that acts from
/// episode time `switch_s` on), optionally recording every episode's joint positions.
pub struct EvalRun<'a> {
    /// The policy (before the switch, if chained).
    pub policy: &'a EvalPolicy,
    /// The policy after the switch and the switch time, s.
    pub after: Option<(&'a EvalPolicy, f64)>,
    /// Record joint positions per control step (for jerk).
    pub record_q: bool,
    /// Record the first episode as a [`render::Rollout`] (the world's `qpos` per control step,
    /// the reference ghost, the reward terms) for a video or the player.
    pub record_rollout: bool,
}

/// What [`evaluate_with`] returns: the report, each episode's joint trajectory when recorded,
/// and the first episode as a rollout when recorded.
pub type EvalOutput = (EvalReport, Vec<QTrace>, Option<render::Rollout>);

/// Joint positions per control step of one episode (after each step, while it ran), rad.
pub type QTrace = Vec<[f64; g1_model::NUM_JOINTS]>;

/// As [`evaluate`], for an [`EvalRun`]; also returns each episode's joint trajectory when
/// recorded (in episode order), and episode 0 (world 0 of the first round, which starts where
/// the runtime's simulated run does) as a rollout when recorded.
pub fn evaluate_with(
    run: &EvalRun<'_>,
    cfg: &TrainConfig,
    episodes: usize,
    label: &str,
    tau_s: Option<f64>,
) -> Result<EvalOutput> {
    let policy = run.policy;
    let reference = train::load_reference(cfg)?;
    let duration = reference.duration_s();
    let after = cfg.spec.as_ref().map_or(
        cfg.tracking.after_release_s,
        task::TaskSpec::after_release_s,
    );
    let tracking = crate::env::TrackingConfig {
        reset: ResetMode::FirstFrame,
        release: match tau_s {
            Some(tau_s) => crate::env::ReleaseTime::Fixed { tau_s },
            None => crate::env::ReleaseTime::Never,
        },
        after_release_s: after,
        // Evaluation measures the policy in the nominal scene, deterministically (episode 0
        // starts where the runtime's simulated run does), from the same starts whatever it was
        // trained under.
        domain_randomization: crate::domain::DomainRandomization::OFF,
        start_noise: crate::env::StartNoise::NONE,
        reset_noise_rad: EVAL_JOINT_NOISE_RAD,
        ..cfg.tracking
    };
    // Followed to its end: the reference's, or a clip curriculum's current horizon.
    let end = cfg.tracking.horizon_s.map_or(duration, |h| h.min(duration));
    let horizon = tau_s.map_or(end, |t| t + after);
    let candidate = cfg.reward_candidate()?;
    let n = episodes.clamp(1, 256);
    let env_scene = cfg.scene()?;
    let mut env = TrackingEnv::with_scene(
        &env_scene,
        reference,
        tracking,
        candidate.clone(),
        n,
        cfg.threads.max(1),
        g1_sim::EVAL_SEED,
    )
    .map_err(env_err)?;
    let k_terms = env.task_term_names().len();
    let d = env.obs_dim();
    let mut obs = Vec::new();
    let mut finished: Vec<Option<crate::env::Episode>> = vec![None; n];
    let mut sq = [0.0f64; 4];
    let mut rew = [0.0f64; 4];
    let mut tracked_steps = 0.0f64;
    let mut task_sums = vec![0.0f64; k_terms];
    let mut task_reward_sum = 0.0f64;
    let mut task_steps = 0.0f64;
    let max_steps = (horizon / g1_model::CONTROL_DT_S).ceil() as usize + 2;
    let mut done = 0;
    let mut rounds = 0;
    let mut results: Vec<crate::env::Episode> = Vec::new();
    let mut q_traces: Vec<QTrace> = Vec::new();
    let term_names: Vec<String> = TERMS
        .iter()
        .map(|t| format!("tracking {t}"))
        .chain(env.task_term_names().iter().map(|t| format!("task {t}")))
        .chain(std::iter::once("task reward".to_string()))
        .collect();
    let mut rollout = run.record_rollout.then(|| render::Rollout {
        title: match tau_s {
            Some(t) => format!("{label}, released at τ = {t:.2} s, episode 0"),
            None => format!("{label}, never released, episode 0"),
        },
        source: label.to_string(),
        scene: env_scene,
        dt_s: g1_model::CONTROL_DT_S,
        tau_s,
        term_names,
        frames: Vec::new(),
    });
    while done < episodes && rounds < episodes.div_ceil(n) + 1 {
        rounds += 1;
        finished.iter_mut().for_each(|f| *f = None);
        env.reset_all().map_err(env_err)?;
        let mut traces: Vec<QTrace> = vec![Vec::new(); n];
        for step in 0..max_steps {
            env.observations_into(&mut obs);
            let now = step as f64 * g1_model::CONTROL_DT_S;
            let acting = match run.after {
                Some((after, switch_s)) if now + 1e-9 >= switch_s => after,
                _ => policy,
            };
            let a = acting.act(&obs, n, d)?;
            let out = env.step(&a).map_err(env_err)?;
            if rounds == 1
                && finished[0].is_none()
                && !(out.terminated[0] || out.truncated[0])
                && let (Some(r), Some(world)) = (rollout.as_mut(), env.world(0))
            {
                record_frame(r, &env, world.data().qpos(), &out, k_terms);
            }
            if run.record_q {
                for (i, trace) in traces.iter_mut().enumerate() {
                    if finished[i].is_none()
                        && !(out.terminated[i] || out.truncated[i])
                        && let Some(s) = env.robot_state(i)
                    {
                        trace.push(s.q_rad);
                    }
                }
            }
            let t = (step + 1) as f64 * g1_model::CONTROL_DT_S;
            let before_tau = tau_s.is_none_or(|tau| t <= tau + 1e-9);
            for (i, f) in finished.iter().enumerate() {
                if f.is_none() {
                    if before_tau {
                        for m in 0..4 {
                            sq[m] += out.errors[i][m];
                            rew[m] += out.terms[i][m];
                        }
                        tracked_steps += 1.0;
                    }
                    for (s, v) in task_sums
                        .iter_mut()
                        .zip(&out.task_terms[i * k_terms..(i + 1) * k_terms])
                    {
                        *s += v;
                    }
                    task_reward_sum += f64::from(out.task_rewards[i]);
                    task_steps += 1.0;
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
        for (e, trace) in finished.iter().zip(traces) {
            if let Some(e) = e
                && done < episodes
            {
                results.push(e.clone());
                if run.record_q {
                    q_traces.push(trace);
                }
                done += 1;
            }
        }
    }
    let count = results.len().max(1) as f64;
    let rate = |f: &dyn Fn(&crate::env::Episode) -> bool| {
        results.iter().filter(|e| f(e)).count() as f64 / count
    };
    let lost: Vec<f64> = results
        .iter()
        .filter(|e| e.terminated)
        .map(|e| e.end_t_s)
        .collect();
    let task = cfg.task()?;
    let events = task::Event::ALL
        .into_iter()
        .filter(|e| e.task() == task)
        .map(|e| (e.name().to_string(), rate(&|ep| ep.task.latched(e))))
        .collect();
    let report = EvalReport {
        checkpoint: label.into(),
        task: task.name().into(),
        episodes: results.len(),
        tau_s,
        horizon_s: horizon,
        survival_rate: rate(&|e| !e.terminated),
        reached_tau_rate: rate(&|e| {
            !e.terminated || tau_s.is_none_or(|tau| e.end_t_s + 1e-9 >= tau)
        }),
        success_rate: rate(&|e| e.succeeded),
        events,
        candidate: candidate.as_ref().map(|c| c.name.clone()),
        task_reward: task_reward_sum / task_steps.max(1.0),
        task_return: results.iter().map(|e| e.task_ret).sum::<f64>() / count,
        task_terms: candidate
            .iter()
            .flat_map(|c| c.terms.iter())
            .zip(&task_sums)
            .map(|(t, s)| TermReport {
                name: t.name.clone(),
                weight: t.weight,
                mean: s / task_steps.max(1.0),
            })
            .collect(),
        rms_errors: sq.map(|s| (s / tracked_steps.max(1.0)).sqrt()),
        term_rewards: rew.map(|r| r / tracked_steps.max(1.0)),
        mean_return: results.iter().map(|e| e.ret).sum::<f64>() / count,
        mean_time_lost_s: (!lost.is_empty()).then(|| lost.iter().sum::<f64>() / lost.len() as f64),
        first_time_lost_s: lost.iter().copied().reduce(f64::min),
        reference_duration_s: duration,
        physics: tracking.physics.settings(),
        terminations: termination_breakdown(&results),
    };
    Ok((report, q_traces, rollout))
}

/// One control step of world 0 into `rollout`: its `qpos`, the reference at the episode's time
/// (the ghost; none past the reference's end) and the step's reward terms.
fn record_frame(
    rollout: &mut render::Rollout,
    env: &TrackingEnv,
    qpos: &[f64],
    out: &crate::env::StepOut,
    k_terms: usize,
) {
    let Some(t_s) = env.episode_time_s(0) else {
        return;
    };
    let reference = env.reference();
    let reference_qpos = (t_s <= reference.duration_s() + 1e-9).then(|| {
        let r = reference.sample(t_s);
        render::rollout::robot_qpos(r.pelvis_in_world_m, r.pelvis_quat_wxyz, &r.q_rad)
    });
    let terms = out.terms[0]
        .iter()
        .copied()
        .chain(out.task_terms[..k_terms].iter().copied())
        .chain(std::iter::once(f64::from(out.task_rewards[0])))
        .collect();
    if rollout.frames.last().is_some_and(|f| f.t_s >= t_s) {
        return;
    }
    rollout.frames.push(render::Frame {
        t_s,
        qpos: qpos.to_vec(),
        reference_qpos,
        terms,
    });
}
