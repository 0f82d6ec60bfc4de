//! What the `runtime` command does, as a library (feature `cli`), so that tests drive exactly
//! the code paths of the binary in process:
//!
//! - [`resolve_tau`]: a run's release time τ — `--tau` if given, else the policy file's
//!   measured point of no return (`tracc.tau_star_s`), else the middle of its PoNR window
//!   (`tracc.ponr_window_s`), else an error naming the missing choice;
//! - [`start_state`]: where a simulated run with a reference starts — the reference's first
//!   frame (pose and velocities, `g1_sim::reference_state`, as the trainer's episodes start)
//!   plus the trainer's seeded joint noise of evaluation episode `I`
//!   (`g1_sim::perturb_joints(&mut g1_sim::world_rng(g1_sim::EVAL_SEED, I), …)`), so that
//!   `runtime --episode I` starts exactly where episode `I` of `trainer eval` starts;
//! - [`SimRobot`]: the simulated robot of the sim backend and of `runtime sim-server` — the
//!   runtime's physics, the task layer at physics rate, sensors current at every read;
//! - [`run`]: the 30 Hz loop against the in-process world (lockstep, deterministic) or shared
//!   memory, logging every tick; the sim backend's task layer reports after every tick;
//!   [`run_on`] is the same loop over any [`RobotLink`] (tests inject faults through one).
//!   Nothing the link does wrong is swallowed: a read error, a task block of the wrong size or
//!   with a NaN, a refused command are counted ([`FaultCounts`]), logged per tick
//!   ([`TickRecord::link_faults`]) and damp the controller; an e-stop ([`EStopInput`]: a
//!   signal, the operator's key) damps it and ends the run after [`ESTOP_TAIL_TICKS`] ticks of
//!   damping; a run that ends cleanly writes the log's trailer;
//! - [`replay`]: re-run the controller on a log's states and verify every command bit for bit;
//! - [`evaluate_log`]: a run's verdict — Table IV success, survival, when the hold was met —
//!   from its log alone (the rule is documented there).

use std::fmt;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use g1_model::CONTROL_DT_S;
use g1_model::contract::{Layout, ReferenceTargets, TiltRule};
use g1_model::mjcf::{RobotOptions, Scene, Task};
use g1_sim::{G1Sim, RobotState};
use hal::shm::ShmHal;
use hal::sim::SimHal;
use hal::{Hal, HalError, LowCommand, LowState};
use policy_export::{OnnxPolicy, PolicyMetadata, SessionOptions};
use serde::Serialize;
use sha2::{Digest, Sha256};
use task::{Event, TaskSpec, TaskState, TaskTracker};

use crate::controller::{Controller, ControllerConfig};
use crate::log::{
    DampingReason, EVENT_NAMES, LogEnd, LogMeta, LogWriter, Safety, TaskReport, TickRecord,
    decode_header_versioned, link_fault, records_of_version,
};

/// The reference-motion crate of this module's signatures ([`reference_state`],
/// [`start_state`], …), for callers without their own dependency on it.
pub use motion;

/// The trainer's reset noise, rad (`trainer::env::TrackingConfig::default().reset_noise_rad`).
pub const DEFAULT_RESET_NOISE_RAD: f64 = 0.02;
/// Run length without `--duration` or a spec, s.
pub const DEFAULT_DURATION_S: f64 = 5.0;

/// SHA-256 of a file, hex.
pub fn sha256_hex(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("read {}", path.display()))?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// Where a run's release time τ came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TauSource {
    /// `--tau`.
    Flag,
    /// The policy file's measured point of no return τ* (`tracc.tau_star_s`).
    TauStar,
    /// The middle of the policy file's PoNR window (`tracc.ponr_window_s`).
    WindowMiddle {
        /// τmin, s.
        min_s: f64,
        /// τmax, s.
        max_s: f64,
    },
}

impl fmt::Display for TauSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TauSource::Flag => write!(f, "from --tau"),
            TauSource::TauStar => write!(
                f,
                "the policy's measured point of no return τ* (tracc.tau_star_s)"
            ),
            TauSource::WindowMiddle { min_s, max_s } => write!(
                f,
                "the middle of the policy's PoNR window [{min_s}, {max_s}] s (tracc.ponr_window_s)"
            ),
        }
    }
}

/// The release time τ of a run: `flag` (`--tau`) if given, else the policy file's measured τ*,
/// else the middle of its PoNR window; an error naming the missing choice when the file has
/// neither. `policy_name` names the file in errors. τ must be finite and ≥ 0 (0: the reference
/// block is masked from the first tick).
pub fn resolve_tau(
    flag: Option<f64>,
    meta: &PolicyMetadata,
    policy_name: &str,
) -> Result<(f64, TauSource)> {
    let (tau_s, source) = match (flag, meta.tau_star_s, meta.ponr_window_s) {
        (Some(t), _, _) => (t, TauSource::Flag),
        (None, Some(t), _) => (t, TauSource::TauStar),
        (None, None, Some((min_s, max_s))) => (
            0.5 * (min_s + max_s),
            TauSource::WindowMiddle { min_s, max_s },
        ),
        (None, None, None) => bail!(
            "no release time τ: pass --tau SECONDS, or use a policy exported with a measured \
             point of no return (tracc.tau_star_s) or a PoNR window (tracc.ponr_window_s); \
             {policy_name} has neither"
        ),
    };
    if !(tau_s.is_finite() && tau_s >= 0.0) {
        bail!("τ = {tau_s} s ({source}) is not a time ≥ 0");
    }
    Ok((tau_s, source))
}

/// The robot state of a reference frame at time `t_s` (the trainer's episode start too).
pub use g1_sim::reference_state;

/// Where episode `episode` of `trainer eval` starts: the reference's first frame with the
/// trainer's joint noise of half-width `reset_noise_rad`, drawn from world `episode`'s stream
/// under [`g1_sim::EVAL_SEED`] (evaluation episodes release at a fixed τ or never, so the
/// noise is the first draw of the world's stream).
pub fn start_state(
    reference: &motion::Reference,
    episode: usize,
    reset_noise_rad: f64,
) -> RobotState {
    let mut s = reference_state(reference, 0.0);
    g1_sim::perturb_joints(
        &mut g1_sim::world_rng(g1_sim::EVAL_SEED, episode),
        &mut s.q_rad,
        reset_noise_rad,
    );
    s
}

/// How the reference motion is sampled at controller time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceSampling {
    /// The frame at or before the time (log format 1).
    FrameAtOrBefore,
    /// Interpolated between frames, as the trainer samples it (`motion::Reference::sample`;
    /// log format 2 on).
    Interpolated,
}

impl ReferenceSampling {
    /// The sampling a log of format `version` was recorded with.
    pub fn of_log_version(version: u32) -> ReferenceSampling {
        if version <= 1 {
            ReferenceSampling::FrameAtOrBefore
        } else {
            ReferenceSampling::Interpolated
        }
    }
}

/// The reference targets at controller time `t_s` (after the end: the last frame).
pub fn reference_targets(
    r: &motion::Reference,
    t_s: f64,
    sampling: ReferenceSampling,
) -> ReferenceTargets {
    match sampling {
        ReferenceSampling::FrameAtOrBefore => {
            let k = ((t_s * r.fps + 1e-9).floor() as usize).min(r.frames.len() - 1);
            let b = &r.frames[k].bodies_in_world_m;
            ReferenceTargets {
                root_in_world_m: b[0],
                root_quat_wxyz: r.frames[k].pelvis_quat_wxyz,
                hands_feet_in_world_m: [b[2], b[3], b[4], b[5]],
                q_rad: r.frames[k].q_rad,
                dq_rad_s: r.frames[k].dq_rad_s,
            }
        }
        // As the trainer samples it: interpolated, the targets from the shared `RefFrame::targets`.
        ReferenceSampling::Interpolated => r.sample(t_s).targets(),
    }
}

/// The controller settings of a run: the task, τ, the reference's duration (for the phase)
/// and the policy file's tilt rule and observation layout.
pub fn controller_config(
    task: Task,
    tau_s: f64,
    reference: Option<&motion::Reference>,
    policy: &policy_export::PolicyMetadata,
) -> ControllerConfig {
    let mut cfg = ControllerConfig::new(task, tau_s);
    cfg.reference_block =
        g1_model::contract::ReferenceBlock::of_version(policy.layout_version).unwrap_or_default();
    let tilt_rule = policy.tilt_rule;
    if let Some(r) = reference {
        cfg.reference_duration_s = r.duration_s().max(CONTROL_DT_S);
    }
    cfg.tilt_rule = tilt_rule;
    cfg
}

/// Control ticks of an episode that ends at `horizon_s`, by the trainer's rule: after each
/// step (episode time `t` = steps × the control period) the episode is over once
/// `t + period > horizon + 1e-9`.
pub fn episode_ticks(horizon_s: f64) -> u64 {
    let mut k = ((horizon_s / CONTROL_DT_S).floor() as u64)
        .saturating_sub(2)
        .max(1);
    while k as f64 * CONTROL_DT_S + CONTROL_DT_S <= horizon_s + 1e-9 {
        k += 1;
    }
    k
}

/// The task and scene of a run: the spec's task and object placement, or `--task` in its
/// default scene (flat without either); a `--task` that differs from the spec's is an error.
pub fn task_and_scene(task: Option<Task>, spec: Option<&TaskSpec>) -> Result<(Task, Scene)> {
    match (spec, task) {
        (Some(s), Some(t)) if s.task() != t => bail!(
            "--task {t} conflicts with --spec {} (a `{}` spec)",
            s.source_name,
            s.task()
        ),
        (Some(s), _) => Ok((s.task(), s.scene())),
        (None, t) => {
            let t = t.unwrap_or(Task::Flat);
            Ok((t, Scene::default_for(t)))
        }
    }
}

/// The runtime's simulated robot: a [`SimHal`] world of a scene under the runtime's physics
/// ([`RobotOptions::default`]: [`g1_model::mjcf::Physics::REFERENCE`]) with the task layer
/// sampling every physics step. (`SimHal::read` refreshes MuJoCo's sensors before reading
/// them, so the IMU is the current state's, as the trainer observes it: with the IMU one
/// physics step stale, measured against `trainer eval` on the same seed, the joints drifted
/// 8e-4 rad (fresh weights) to 3.5e-2 rad (a 10× policy head) apart within the first second;
/// refreshed they agree to 7e-8 and 6e-6 rad, `tests/tests/runtime_unified.rs`.)
#[derive(Debug)]
pub struct SimRobot {
    hal: SimHal<TaskTracker>,
}

impl SimRobot {
    /// A world of `scene` starting at `start`, the task layer at a fresh episode.
    pub fn new(scene: &Scene, start: &RobotState) -> Result<SimRobot> {
        let sim = G1Sim::from_scene(scene, &RobotOptions::default())?;
        let hal = SimHal::from_sim(&sim, start)?;
        let mut tracker = TaskTracker::new(scene, hal.world().data().model(), None)?;
        tracker.reset(hal.world())?;
        Ok(SimRobot {
            hal: hal.with_observer(tracker),
        })
    }

    /// The simulation backend.
    pub fn hal(&self) -> &SimHal<TaskTracker> {
        &self.hal
    }

    /// The simulation backend, mutably (tests inject faults through it).
    pub fn hal_mut(&mut self) -> &mut SimHal<TaskTracker> {
        &mut self.hal
    }

    /// The gantry: put the pelvis back where `pinned` has it, at rest; the joints move freely
    /// (the sim servers hang the robot in it while a test needs it upright).
    pub fn pin_pelvis(&mut self, pinned: &g1_sim::RobotState) -> g1_sim::Result<()> {
        let mut s = self.hal.world().state();
        s.pelvis_in_world_m = pinned.pelvis_in_world_m;
        s.pelvis_quat_wxyz = pinned.pelvis_quat_wxyz;
        s.pelvis_lin_vel_in_world_m_s = [0.0; 3];
        s.pelvis_ang_vel_in_body_rad_s = [0.0; 3];
        self.hal.world_mut().reset(&s)
    }

    /// The task layer.
    pub fn tracker(&self) -> &TaskTracker {
        self.hal.observer()
    }
}

impl Hal for SimRobot {
    fn read(&mut self, state: &mut LowState) -> std::result::Result<(), HalError> {
        self.hal.read(state)
    }

    fn write(&mut self, cmd: &LowCommand) -> std::result::Result<(), HalError> {
        self.hal.write(cmd)
    }
}

/// The task-layer report of a task state (log format 2).
pub fn task_report(s: &TaskState) -> TaskReport {
    let mut events = 0u8;
    for (bit, name) in EVENT_NAMES.iter().enumerate() {
        if Event::ALL
            .into_iter()
            .any(|e| e.name() == *name && s.latched(e))
        {
            events |= 1 << bit;
        }
    }
    TaskReport {
        t_s: s.t_s,
        fallen: s.fallen,
        success_latched: s.success_latched,
        success_t_s: s.success_t_s,
        hold_s: s.hold_s,
        events,
    }
}

/// The task layer's verdict on a run (Table IV, judged at physics rate).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskVerdict {
    /// The task.
    pub task: String,
    /// Succeeded: the success hold was reached and the robot never fell (without a fall record,
    /// see [`evaluate_log`]: the hold was reached).
    pub success: bool,
    /// When the hold was met, s from the run's start (`None`: never).
    pub success_t_s: Option<f64>,
    /// The robot fell (`None`: the log does not record it).
    pub fallen: Option<bool>,
    /// The success condition's consecutive hold time at the end, s (`None`: not recorded; from
    /// the observations alone: the last observed hold progress × the required hold, so at
    /// most the required hold).
    pub hold_s: Option<f64>,
    /// The task's latched events.
    pub events: Vec<String>,
}

impl TaskVerdict {
    /// The verdict of a task layer's state.
    pub fn of_state(task: Task, s: &TaskState) -> TaskVerdict {
        TaskVerdict {
            task: task.name().into(),
            success: s.succeeded(),
            success_t_s: s.success_t_s,
            fallen: Some(s.fallen),
            hold_s: Some(s.hold_s),
            events: Event::ALL
                .into_iter()
                .filter(|e| e.task() == task && s.latched(*e))
                .map(|e| e.name().to_string())
                .collect(),
        }
    }

    /// The verdict of a logged task-layer report: the same as [`TaskVerdict::of_state`] of the
    /// state it was made from.
    pub fn of_report(task: Task, r: &TaskReport) -> TaskVerdict {
        TaskVerdict {
            task: task.name().into(),
            success: r.success_latched && !r.fallen,
            success_t_s: r.success_t_s,
            fallen: Some(r.fallen),
            hold_s: Some(r.hold_s),
            events: Event::ALL
                .into_iter()
                .filter(|e| e.task() == task && report_latched(r, *e))
                .map(|e| e.name().to_string())
                .collect(),
        }
    }
}

fn report_latched(r: &TaskReport, e: Event) -> bool {
    EVENT_NAMES
        .iter()
        .position(|n| *n == e.name())
        .is_some_and(|bit| r.events & (1 << bit) != 0)
}

impl fmt::Display for TaskVerdict {
    /// `task: T (success yes|no, fallen yes|no, hold H s, events: …)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let yes = |b: bool| if b { "yes" } else { "no" };
        write!(
            f,
            "task: {} (success {}, fallen {}, hold {}, events: {})",
            self.task,
            yes(self.success),
            self.fallen.map_or("not recorded", yes),
            self.hold_s
                .map_or("not recorded".to_string(), |h| format!("{h:.2} s")),
            if self.events.is_empty() {
                "none".to_string()
            } else {
                self.events.join(", ")
            }
        )
    }
}

/// Ticks of damping a run still sends after an e-stop before it ends (1 s at 30 Hz): the
/// robot side sees the damping command, not a silent link.
pub const ESTOP_TAIL_TICKS: u64 = 30;

/// A run's e-stop input: a flag set by SIGINT/SIGTERM or the operator's key (`None`: no source,
/// an in-process run driven by a test).
#[derive(Debug, Clone, Default)]
pub struct EStopInput(pub Option<Arc<AtomicBool>>);

impl EStopInput {
    /// An input on `flag`.
    pub fn on(flag: Arc<AtomicBool>) -> EStopInput {
        EStopInput(Some(flag))
    }

    /// Whether the e-stop is requested now.
    pub fn requested(&self) -> bool {
        self.0.as_ref().is_some_and(|f| f.load(Ordering::SeqCst))
    }
}

impl PartialEq for EStopInput {
    /// The same source.
    fn eq(&self, other: &EStopInput) -> bool {
        match (&self.0, &other.0) {
            (None, None) => true,
            (Some(a), Some(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }
}

/// Why a task block was not usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskBlockFault {
    /// It has `got` values; the task's layout has `want`.
    Size {
        /// Values published.
        got: u32,
        /// Values of the layout's task block.
        want: u32,
    },
    /// Value `index` is a NaN or infinity.
    NonFinite {
        /// Index in the block.
        index: u32,
    },
    /// The task layer failed to produce it.
    Unavailable,
}

impl fmt::Display for TaskBlockFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TaskBlockFault::Size { got, want } => {
                write!(
                    f,
                    "the task block has {got} values, the task's layout {want}"
                )
            }
            TaskBlockFault::NonFinite { index } => {
                write!(f, "task block value {index} is not finite")
            }
            TaskBlockFault::Unavailable => write!(f, "the task layer produced no task block"),
        }
    }
}

/// What a [`RobotLink`] read gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkRead {
    /// The state read (`Err(NoData)`: no fresh state; any other error: the backend failed).
    pub state: std::result::Result<(), HalError>,
    /// The task block (copied into the caller's buffer when `Ok`).
    pub task_block: std::result::Result<(), TaskBlockFault>,
}

/// A backend as the run loop sees it: the state with its task block, the command, and (the
/// in-process simulation) the task layer.
pub trait RobotLink {
    /// Read the newest state into `state` and the task block observed with it into
    /// `task_block` (the task layout's size).
    fn read(&mut self, state: &mut LowState, task_block: &mut [f32]) -> LinkRead;
    /// Send a command.
    fn write(&mut self, cmd: &LowCommand) -> std::result::Result<(), HalError>;
    /// The task layer's report after the command just written (`None`: no task layer).
    fn report(&self) -> Option<TaskReport> {
        None
    }
    /// The task layer's verdict at the end (`None`: no task layer).
    fn verdict(&self, _task: Task) -> Option<TaskVerdict> {
        None
    }
}

impl RobotLink for SimRobot {
    fn read(&mut self, state: &mut LowState, task_block: &mut [f32]) -> LinkRead {
        LinkRead {
            state: Hal::read(self, state),
            task_block: self
                .tracker()
                .write_block(task_block)
                .map_err(|_| TaskBlockFault::Unavailable),
        }
    }

    fn write(&mut self, cmd: &LowCommand) -> std::result::Result<(), HalError> {
        Hal::write(self, cmd)
    }

    fn report(&self) -> Option<TaskReport> {
        Some(task_report(self.tracker().state()))
    }

    fn verdict(&self, task: Task) -> Option<TaskVerdict> {
        Some(TaskVerdict::of_state(task, self.tracker().state()))
    }
}

impl RobotLink for ShmHal {
    fn read(&mut self, state: &mut LowState, task_block: &mut [f32]) -> LinkRead {
        let read = Hal::read(self, state);
        let slot = self.task_slot();
        let task = if slot.len as usize == task_block.len() {
            task_block.copy_from_slice(slot.block());
            Ok(())
        } else {
            Err(TaskBlockFault::Size {
                got: slot.len,
                want: task_block.len() as u32,
            })
        };
        LinkRead {
            state: read,
            task_block: task,
        }
    }

    fn write(&mut self, cmd: &LowCommand) -> std::result::Result<(), HalError> {
        Hal::write(self, cmd)
    }
}

/// Check a task block the link delivered: its own fault, else the first non-finite value.
pub fn check_task_block(
    got: std::result::Result<(), TaskBlockFault>,
    block: &[f32],
) -> std::result::Result<(), TaskBlockFault> {
    got?;
    match block.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(TaskBlockFault::NonFinite { index: i as u32 }),
        None => Ok(()),
    }
}

/// What went wrong on a run's link, counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct FaultCounts {
    /// Ticks without a fresh state (the controller's watchdog damps after 3 in a row).
    pub stale_ticks: u64,
    /// Reads that failed other than with "no fresh state" (the backend itself failed).
    pub read_errors: u64,
    /// Ticks whose task block was unusable (wrong size, NaN, none): the controller was given
    /// none and damps.
    pub task_block: u64,
    /// Commands the backend refused or failed to send: the controller damps, and keeps sending
    /// the damping command.
    pub command_failed: u64,
    /// The tick the e-stop was requested at (a signal or the operator's key), if it was.
    pub estop_tick: Option<u64>,
}

impl fmt::Display for FaultCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ticks without a fresh state, {} read errors, {} unusable task blocks, {} commands refused",
            self.stale_ticks, self.read_errors, self.task_block, self.command_failed
        )?;
        match self.estop_tick {
            Some(t) => write!(f, ", e-stop at tick {t}"),
            None => write!(f, ", no e-stop"),
        }
    }
}

/// Where states come from and commands go.
#[derive(Debug, Clone, PartialEq)]
pub enum BackendOptions {
    /// The in-process MuJoCo world (lockstep: deterministic).
    Sim,
    /// Shared memory (iceoryx2) to `runtime sim-server` or a robot bridge.
    Shm {
        /// Link name.
        link: String,
        /// Lockstep: how long a read waits for the next state (`None`: real time, the newest
        /// state without waiting).
        state_timeout: Option<Duration>,
    },
}

/// A run's settings (the command line's).
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Backend.
    pub backend: BackendOptions,
    /// Task (observation layout; must be the policy's).
    pub task: Task,
    /// The simulated world's scene (sim backend).
    pub scene: Scene,
    /// The exported policy.
    pub policy: PathBuf,
    /// Reference motion file (`None`: the standing pose).
    pub reference: Option<PathBuf>,
    /// `--tau` ([`resolve_tau`]).
    pub tau_s: Option<f64>,
    /// `--duration`, s (`None`: τ + `after_release_s` if given, else [`DEFAULT_DURATION_S`]).
    pub duration_s: Option<f64>,
    /// The spec's time after the release (the trainer's evaluation episode: τ + this).
    pub after_release_s: Option<f64>,
    /// Evaluation episode whose start the simulated world takes (with a reference).
    pub episode: usize,
    /// Half-width of the joint noise at the start, rad.
    pub reset_noise_rad: f64,
    /// Pace the loop at 30 Hz on the wall clock.
    pub realtime: bool,
    /// Tick log to write.
    pub log: PathBuf,
    /// The e-stop input (a signal, the operator's key).
    pub estop: EStopInput,
}

impl RunOptions {
    /// A sim run of `task` in its default scene with the defaults of the command line.
    pub fn sim(task: Task, policy: PathBuf, log: PathBuf) -> RunOptions {
        RunOptions {
            backend: BackendOptions::Sim,
            task,
            scene: Scene::default_for(task),
            policy,
            reference: None,
            tau_s: None,
            duration_s: None,
            after_release_s: None,
            episode: 0,
            reset_noise_rad: DEFAULT_RESET_NOISE_RAD,
            realtime: false,
            log,
            estop: EStopInput::default(),
        }
    }
}

/// Where a run's robot started.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Start {
    /// At rest in the default standing pose (sim, no reference).
    Standing,
    /// At the reference's first frame with the joint noise of evaluation episode `episode`.
    ReferenceFirstFrame {
        /// The episode.
        episode: usize,
        /// Noise half-width, rad.
        reset_noise_rad: f64,
    },
    /// Wherever the shared-memory backend's robot is.
    Backend,
}

impl fmt::Display for Start {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Start::Standing => write!(f, "at rest in the standing pose"),
            Start::ReferenceFirstFrame {
                episode,
                reset_noise_rad,
            } => write!(
                f,
                "at the reference's first frame with the joint noise of evaluation episode {episode} (±{reset_noise_rad} rad, seed {})",
                g1_sim::EVAL_SEED
            ),
            Start::Backend => write!(f, "where the backend's robot is"),
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// Backend name.
    pub backend: &'static str,
    /// Ticks run.
    pub ticks: u64,
    /// τ used (logged).
    pub tau_s: f64,
    /// Where τ came from.
    pub tau_source: TauSource,
    /// The tilt rule (from the policy file).
    pub tilt_rule: TiltRule,
    /// Where the robot started.
    pub start: Start,
    /// The tick damping was entered at, and why.
    pub damping: Option<(u64, DampingReason)>,
    /// Records logged (the log ends with its trailer).
    pub records: u64,
    /// The sim backend's task layer at the end.
    pub verdict: Option<TaskVerdict>,
    /// What went wrong on the link.
    pub faults: FaultCounts,
}

fn fixed<const N: usize>(s: &str, what: &str) -> Result<heapless::String<N>> {
    s.try_into()
        .map_err(|_| anyhow!("{what} `{s}` is longer than {N} bytes"))
}

/// Load an exported policy and check it was trained for `task`.
pub fn load_policy(path: &Path, task: Task) -> Result<OnnxPolicy> {
    let policy = OnnxPolicy::load(path, SessionOptions::default())?;
    if policy.task() != task {
        bail!(
            "{} was trained for `{}`, not `{task}`",
            path.display(),
            policy.task()
        );
    }
    Ok(policy)
}

/// The header of a run's log: the task, the policy and reference files by SHA-256, τ, the
/// control period and the backend's name.
pub fn log_meta(
    task: Task,
    policy: &Path,
    tau_s: f64,
    backend: &str,
    reference: Option<&Path>,
) -> Result<LogMeta> {
    Ok(LogMeta {
        task: fixed(task.name(), "task name")?,
        policy_sha256: fixed(&sha256_hex(policy)?, "sha256")?,
        tau_s,
        control_dt_s: CONTROL_DT_S,
        backend: fixed(backend, "backend name")?,
        reference_sha256: match reference {
            Some(p) => fixed(&sha256_hex(p)?, "sha256")?,
            None => Default::default(),
        },
    })
}

/// A command's numbers as bits, motor by motor (q*, dq*, kp, kd, τ_ff): replay compares these.
pub fn command_bits(c: &LowCommand) -> Vec<u32> {
    c.motors
        .iter()
        .flat_map(|m| {
            [m.q_target_rad, m.dq_target_rad_s, m.kp, m.kd, m.tau_ff_nm].map(f32::to_bits)
        })
        .collect()
}

/// Run the 30 Hz loop and log every tick (module docs).
pub fn run(opts: &RunOptions) -> Result<RunSummary> {
    match &opts.backend {
        BackendOptions::Sim => {
            let (start_state, start) = match opts.reference.as_deref() {
                Some(path) => (
                    start_state(
                        &motion::Reference::read_any(path)?,
                        opts.episode,
                        opts.reset_noise_rad,
                    ),
                    Start::ReferenceFirstFrame {
                        episode: opts.episode,
                        reset_noise_rad: opts.reset_noise_rad,
                    },
                ),
                None => (
                    RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING),
                    Start::Standing,
                ),
            };
            let mut robot = SimRobot::new(&opts.scene, &start_state)?;
            run_on(opts, &mut robot, start)
        }
        BackendOptions::Shm {
            link,
            state_timeout,
        } => {
            let hal = ShmHal::open(link, Duration::from_secs(10))?;
            // The loop starts once the robot side publishes (its watchdog counts from there).
            if !hal.wait_first_state(Duration::from_secs(10)) {
                bail!("no state on link `{link}` within 10 s: is its robot side running?");
            }
            let mut hal = match state_timeout {
                Some(t) => hal.lockstep(*t),
                None => hal,
            };
            run_on(opts, &mut hal, Start::Backend)
        }
    }
}

/// The loop of [`run`] over any link (the backend's name for the log from `opts.backend`; the
/// sim backend's world is the caller's `link`): tests drive it with a link that fails.
pub fn run_on(opts: &RunOptions, link: &mut dyn RobotLink, start: Start) -> Result<RunSummary> {
    let reference = opts
        .reference
        .as_deref()
        .map(motion::Reference::read_any)
        .transpose()?;
    let policy_name = opts.policy.display().to_string();
    let mut policy = load_policy(&opts.policy, opts.task)?;
    let (tau_s, tau_source) = resolve_tau(opts.tau_s, policy.metadata(), &policy_name)?;
    let ticks = match (opts.duration_s, opts.after_release_s) {
        (Some(d), _) => {
            if !(d.is_finite() && d > 0.0) {
                bail!("--duration {d}: must be a positive time");
            }
            (d / CONTROL_DT_S).round() as u64
        }
        (None, Some(after)) => episode_ticks(tau_s + after),
        (None, None) => (DEFAULT_DURATION_S / CONTROL_DT_S).round() as u64,
    };
    if ticks == 0 {
        bail!("a run of 0 ticks: --duration must be at least half a control period");
    }
    let backend = match opts.backend {
        BackendOptions::Sim => "sim",
        BackendOptions::Shm { .. } => "shm",
    };
    let meta = log_meta(
        opts.task,
        &opts.policy,
        tau_s,
        backend,
        opts.reference.as_deref(),
    )?;
    let file = File::create(&opts.log).with_context(|| format!("create {}", opts.log.display()))?;
    let mut log = LogWriter::new(file, &meta)?;
    let sampling = ReferenceSampling::Interpolated;
    let mut ctl = Controller::new(controller_config(
        opts.task,
        tau_s,
        reference.as_ref(),
        policy.metadata(),
    ));
    let mut task_block = [0f32; g1_model::contract::MAX_TASK_DIM];
    let task_block = &mut task_block[..ctl.layout().task_dim()];
    let mut state = LowState::default();
    let mut rec = TickRecord::default();
    let mut damping = None;
    let mut faults = FaultCounts::default();
    let mut end_at = ticks;
    let period = Duration::from_secs_f64(CONTROL_DT_S);
    let started = Instant::now();
    let mut k = 0;
    while k < end_at {
        if opts.realtime {
            let deadline = started + period.mul_f64(k as f64);
            if let Some(sleep) = deadline.checked_duration_since(Instant::now()) {
                std::thread::sleep(sleep);
            }
        }
        let read = link.read(&mut state, task_block);
        let fresh = read.state.is_ok();
        match read.state {
            Ok(()) => {}
            Err(HalError::NoData) => faults.stale_ticks += 1,
            Err(e) => {
                faults.stale_ticks += 1;
                faults.read_errors += 1;
                if faults.read_errors == 1 {
                    eprintln!("runtime: tick {k}: the backend failed to read ({e}): no state");
                }
            }
        }
        // The block matters only with a fresh state (the policy runs on nothing else).
        let block_fault = match check_task_block(read.task_block, task_block) {
            Err(e) if fresh => Some(e),
            _ => None,
        };
        if let Some(e) = block_fault {
            faults.task_block += 1;
            if faults.task_block == 1 {
                eprintln!("runtime: tick {k}: {e}: the controller gets none (damping)");
            }
        }
        let estop = opts.estop.requested();
        if estop && faults.estop_tick.is_none() {
            faults.estop_tick = Some(k);
            end_at = end_at.min(k + 1 + ESTOP_TAIL_TICKS);
            eprintln!("runtime: tick {k}: e-stop (signal or key): damping, then ending the run");
        }
        ctl.set_reference(
            reference
                .as_ref()
                .map(|r| reference_targets(r, ctl.time_s(), sampling)),
        );
        let given: &[f32] = if block_fault.is_some() {
            &[]
        } else {
            task_block
        };
        ctl.tick(fresh.then_some(&state), given, estop, &mut policy, &mut rec);
        if block_fault.is_some() {
            rec.link_faults |= link_fault::TASK_BLOCK;
        }
        if let Err(e) = link.write(&rec.command) {
            faults.command_failed += 1;
            rec.link_faults |= link_fault::COMMAND_FAILED;
            rec.safety = ctl.fault(DampingReason::CommandFailed);
            if faults.command_failed == 1 {
                eprintln!(
                    "runtime: tick {}: the backend refused the command ({e}): damping, still sending it",
                    rec.tick
                );
            }
        }
        rec.task = link.report();
        log.write(&rec)?;
        if let (None, Safety::Damping(reason)) = (damping, rec.safety) {
            damping = Some((rec.tick, reason));
        }
        k += 1;
    }
    let records = log.records();
    log.finish()?;
    Ok(RunSummary {
        backend,
        ticks: k,
        tau_s,
        tau_source,
        tilt_rule: policy.metadata().tilt_rule,
        start,
        damping,
        records,
        verdict: link.verdict(opts.task),
        faults,
    })
}

/// What a replay verified.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReplayReport {
    /// Ticks verified bit-identical (the intact prefix, all of it).
    pub verified: u64,
    /// How the log ended: complete, or why not (cut at record N, …).
    pub end: LogEnd,
}

/// Re-run the controller on a log's states (its τ, the policy and reference it names) and check
/// that every command and safety state is bit-identical; returns the ticks verified. A log that
/// is not verifiably complete ([`LogEnd`]: cut at record N, a trailer that does not match, a
/// broken record) is an error naming how far it verified ([`replay_report`] returns both).
pub fn replay(log_path: &Path, policy_path: &Path, reference_path: Option<&Path>) -> Result<u64> {
    let r = replay_report(log_path, policy_path, reference_path)?;
    match r.end {
        LogEnd::Complete { .. } | LogEnd::Unchecked { .. } => Ok(r.verified),
        end => bail!(
            "{}: verified {} records bit-identical, then: {end}",
            log_path.display(),
            r.verified
        ),
    }
}

/// [`replay`], returning how far it verified and how the log ended instead of failing on a log
/// that is not complete (the intact prefix is replayed in every case; a mismatch is an error).
pub fn replay_report(
    log_path: &Path,
    policy_path: &Path,
    reference_path: Option<&Path>,
) -> Result<ReplayReport> {
    let bytes = std::fs::read(log_path).with_context(|| format!("read {}", log_path.display()))?;
    let (meta, start, version) =
        decode_header_versioned(&bytes).map_err(|e| anyhow!("{}: {e}", log_path.display()))?;
    let sha = sha256_hex(policy_path)?;
    if sha != meta.policy_sha256.as_str() {
        bail!(
            "{} is not the policy {} was recorded with (sha256 {} vs {})",
            policy_path.display(),
            log_path.display(),
            sha,
            meta.policy_sha256
        );
    }
    let reference_sha = reference_path
        .map(sha256_hex)
        .transpose()?
        .unwrap_or_default();
    if reference_sha != meta.reference_sha256.as_str() {
        bail!(
            "{} was recorded with reference {:?}, replay was given {:?}",
            log_path.display(),
            if meta.reference_sha256.is_empty() {
                "none (standing)"
            } else {
                meta.reference_sha256.as_str()
            },
            reference_path
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| "none".into())
        );
    }
    let reference = reference_path
        .map(motion::Reference::read_any)
        .transpose()?;
    let task: Task = meta
        .task
        .parse()
        .map_err(|e| anyhow!("{}: {e}", log_path.display()))?;
    let mut policy = OnnxPolicy::load(policy_path, SessionOptions::default())?;
    if meta.backend.as_str() == "g1" {
        return crate::deploy_run::replay_report(
            &bytes,
            log_path,
            &mut policy,
            reference.as_ref(),
            task,
            meta.tau_s,
            start,
            version,
        );
    }
    let sampling = ReferenceSampling::of_log_version(version);
    let mut ctl = Controller::new(controller_config(
        task,
        meta.tau_s,
        reference.as_ref(),
        policy.metadata(),
    ));
    let layout = *ctl.layout();
    let mut rec = TickRecord::default();
    let zeros = [0f32; g1_model::contract::MAX_TASK_DIM];
    let mut verified = 0u64;
    let mut recs = records_of_version(&bytes, start, version);
    for logged in recs.by_ref() {
        let Ok(logged) = logged else {
            // A broken record: the end says which.
            break;
        };
        let task_block = if logged.link_faults & link_fault::TASK_BLOCK != 0 {
            &[][..]
        } else if logged.obs.is_empty() {
            &zeros[..layout.task_dim()]
        } else {
            &logged.obs[layout.task_offset()..layout.task_offset() + layout.task_dim()]
        };
        ctl.set_reference(
            reference
                .as_ref()
                .map(|r| reference_targets(r, ctl.time_s(), sampling)),
        );
        ctl.tick(
            logged.state.as_ref(),
            task_block,
            logged.estop,
            &mut policy,
            &mut rec,
        );
        if logged.link_faults & link_fault::COMMAND_FAILED != 0 {
            rec.safety = ctl.fault(DampingReason::CommandFailed);
        }
        let bits = command_bits;
        if rec.safety != logged.safety
            || rec.command.mode != logged.command.mode
            || bits(&rec.command) != bits(&logged.command)
        {
            let joint = bits(&rec.command)
                .iter()
                .zip(bits(&logged.command))
                .position(|(a, b)| *a != b)
                .map(|i| i / 5);
            bail!(
                "{}: tick {}: replayed command differs from the log (safety {:?} vs {:?}, first differing joint {:?})",
                log_path.display(),
                logged.tick,
                rec.safety,
                logged.safety,
                joint.map(|j| g1_model::JOINTS[j].name)
            );
        }
        verified += 1;
    }
    Ok(ReplayReport {
        verified,
        end: recs.end(),
    })
}

/// What a verdict was judged from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Judged {
    /// The backend's task-layer reports (sim backend, log format 2), checked against the
    /// logged observations.
    TaskLayerReport,
    /// The logged observations' task block only (no task layer at the backend, or a
    /// version-1 log).
    Observations,
}

impl fmt::Display for Judged {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Judged::TaskLayerReport => {
                "the task layer's reports (checked against the logged observations)"
            }
            Judged::Observations => "the logged observations' task block (no task-layer report)",
        })
    }
}

/// When damping was entered.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DampingVerdict {
    /// Tick.
    pub tick: u64,
    /// Controller time, s.
    pub t_s: f64,
    /// Why.
    pub reason: String,
}

/// The run against a spec's evaluation episode (`trainer eval`: τ + the spec's time after the
/// release).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpecVerdict {
    /// The spec.
    pub spec: String,
    /// The episode's end, s (τ + completion + success hold).
    pub horizon_s: f64,
    /// Its ticks (the trainer's episode length rule).
    pub episode_ticks: u64,
    /// The log lasts at least that long.
    pub covers_episode: bool,
    /// The success hold was met within the episode (and the run succeeded).
    pub success_within_episode: bool,
}

/// A run's verdict from its log ([`evaluate_log`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogVerdict {
    /// The log.
    pub log: String,
    /// How the log ended ([`LogEnd`]): "complete (N records, trailer verified)", or "log is cut
    /// at record N: …" (the verdict is then the prefix's).
    pub log_end: String,
    /// Whether the log is verifiably complete (its trailer agrees).
    pub complete: bool,
    /// Its format version.
    pub format_version: u32,
    /// The backend it was recorded on.
    pub backend: String,
    /// Ticks logged.
    pub ticks: u64,
    /// Run length, s.
    pub duration_s: f64,
    /// The logged release time τ, s.
    pub tau_s: f64,
    /// What the verdict was judged from.
    pub judged_from: Judged,
    /// The task verdict (Table IV).
    pub task: TaskVerdict,
    /// When the controller entered damping, if it did.
    pub damping: Option<DampingVerdict>,
    /// Survived: no damping and no fall (`None`: no damping, and the fall is not recorded).
    pub survived: Option<bool>,
    /// Against a spec's evaluation episode.
    pub spec: Option<SpecVerdict>,
}

/// Latched event flags of the task blocks, by event.
const LATCHED_FIELDS: [(Event, &str); 5] = [
    (Event::Strike, "strike_latched"),
    (Event::BallContact, "ball_contact_latched"),
    (Event::BallInGoal, "ball_in_goal_latched"),
    (Event::Inversion, "inversion_latched"),
    (
        Event::BilateralPalmContact,
        "bilateral_palm_contact_latched",
    ),
];

fn field_value(layout: &Layout, obs: &[f32], name: &str) -> Option<f32> {
    layout
        .field(name)
        .and_then(|(offset, _)| obs.get(offset).copied())
}

/// The hold progress the task block carries for a report's state (as the task layer writes it).
fn report_hold_progress(task: Task, r: &TaskReport) -> f32 {
    TaskState {
        hold_s: r.hold_s,
        success_latched: r.success_latched,
        ..TaskState::default()
    }
    .hold_progress(task) as f32
}

/// A run's verdict from its log alone. `task` must be the log's task; `spec` adds the check
/// against its evaluation episode.
///
/// The rule:
/// - **Success** is Table IV's ([`task::success`]): the task's condition held for its hold time
///   at physics rate and the robot never fell. With the backend's task-layer reports (the sim
///   backend, log format 2: one per tick, taken after the tick's control period) the verdict is
///   the last report's — the task layer's state at the run's end, the state the sim run prints
///   — and every logged observation's task block is checked against the report before it (the
///   block read at tick k is the task layer's state after k periods: its `hold_progress` and
///   latched flags must be exactly what that report gives; a mismatch is an error, the log is
///   not what its task layer measured). Without reports (the shm backend, version-1 logs) the
///   observations are all there is: the hold was met once a logged task block's
///   `hold_progress` is 1 (it is exactly 1 from the latch on; log walk: `log_progress_m` ≥
///   1 m), at the latest by that tick; a fall is not recorded, so success means the hold was met.
/// - **Survival**: no damping (the controller's safety state) and no fall (the task layer's
///   latch: a trunk collider on the floor or an object, or the pelvis within 0.3 m of the
///   support).
/// - **When the hold was met**: the report's latch time (physics time from the run's start).
pub fn evaluate_log(
    bytes: &[u8],
    name: &str,
    task: Task,
    spec: Option<&TaskSpec>,
) -> Result<LogVerdict> {
    let (meta, start, version) =
        decode_header_versioned(bytes).map_err(|e| anyhow!("{name}: {e}"))?;
    let logged: Task = meta.task.parse().map_err(|e| anyhow!("{name}: {e}"))?;
    if logged != task {
        bail!("{name} is a run of `{logged}`, not `{task}`");
    }
    let mut it = records_of_version(bytes, start, version);
    let recs = it
        .by_ref()
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| anyhow!("{name}: {e}: a verdict needs the whole run"))?;
    let log_end = it.end();
    let Some(last) = recs.last() else {
        bail!("{name}: the log has no records");
    };
    let layout = Layout::new(task);
    let reported = recs.iter().filter(|r| r.task.is_some()).count();
    let (verdict, judged_from) = if reported == 0 {
        (
            verdict_from_observations(task, &layout, &recs),
            Judged::Observations,
        )
    } else if reported != recs.len() {
        bail!(
            "{name}: {reported} of {} records carry a task-layer report (a log has one on every tick or on none)",
            recs.len()
        );
    } else {
        check_observations(name, task, &layout, &recs)?;
        let report = last.task.unwrap_or_default();
        (
            TaskVerdict::of_report(task, &report),
            Judged::TaskLayerReport,
        )
    };
    let damping = recs.iter().find_map(|r| match r.safety {
        Safety::Damping(reason) => Some(DampingVerdict {
            tick: r.tick,
            t_s: r.tick as f64 * meta.control_dt_s,
            reason: format!("{reason:?}"),
        }),
        Safety::Running | Safety::Passive | Safety::Ramp | Safety::Hold => None,
    });
    let survived = match (&damping, verdict.fallen) {
        (Some(_), _) | (None, Some(true)) => Some(false),
        (None, Some(false)) => Some(true),
        (None, None) => None,
    };
    let ticks = recs.len() as u64;
    let spec = spec.map(|s| {
        let horizon_s = meta.tau_s + s.after_release_s();
        let n = episode_ticks(horizon_s);
        SpecVerdict {
            spec: s.source_name.clone(),
            horizon_s,
            episode_ticks: n,
            covers_episode: ticks >= n,
            success_within_episode: verdict.success
                && verdict
                    .success_t_s
                    .is_some_and(|t| t <= n as f64 * meta.control_dt_s + 1e-9),
        }
    });
    Ok(LogVerdict {
        log: name.into(),
        log_end: log_end.to_string(),
        complete: log_end.is_complete(),
        format_version: version,
        backend: meta.backend.to_string(),
        ticks,
        duration_s: ticks as f64 * meta.control_dt_s,
        tau_s: meta.tau_s,
        judged_from,
        task: verdict,
        damping,
        survived,
        spec,
    })
}

/// Every logged task block against the report before it ([`evaluate_log`]).
fn check_observations(name: &str, task: Task, layout: &Layout, recs: &[TickRecord]) -> Result<()> {
    for (k, r) in recs.iter().enumerate() {
        if r.obs.is_empty() {
            continue;
        }
        let before = match k {
            0 => TaskReport::default(),
            _ => recs[k - 1].task.unwrap_or_default(),
        };
        if let Some(got) = field_value(layout, &r.obs, "hold_progress") {
            let want = report_hold_progress(task, &before);
            if got.to_bits() != want.to_bits() {
                bail!(
                    "{name}: tick {}: the observed hold_progress {got} is not the task layer's {want}",
                    r.tick
                );
            }
        }
        for (event, field) in LATCHED_FIELDS {
            if let Some(got) = field_value(layout, &r.obs, field) {
                let want = report_latched(&before, event);
                if (got == 1.0) != want {
                    bail!(
                        "{name}: tick {}: the observed {field} ({got}) is not the task layer's ({want})",
                        r.tick
                    );
                }
            }
        }
    }
    Ok(())
}

/// The verdict of the logged task blocks alone ([`evaluate_log`]).
fn verdict_from_observations(task: Task, layout: &Layout, recs: &[TickRecord]) -> TaskVerdict {
    let observed: Vec<&TickRecord> = recs.iter().filter(|r| !r.obs.is_empty()).collect();
    let need = task::success::hold_s(task);
    let met = |r: &TickRecord| match task {
        Task::Flat => false,
        Task::LogWalk => field_value(layout, &r.obs, "log_progress_m")
            .is_some_and(|p| f64::from(p) >= task::success::LOG_DISTANCE_M),
        _ => field_value(layout, &r.obs, "hold_progress").is_some_and(|p| p == 1.0),
    };
    let success_t_s = observed
        .iter()
        .find(|r| met(r))
        .map(|r| r.tick as f64 * CONTROL_DT_S);
    let last = observed.last();
    TaskVerdict {
        task: task.name().into(),
        success: success_t_s.is_some(),
        success_t_s,
        fallen: None,
        hold_s: last.and_then(|r| {
            field_value(layout, &r.obs, "hold_progress")
                .filter(|_| need.is_finite())
                .map(|p| f64::from(p) * need)
        }),
        events: LATCHED_FIELDS
            .iter()
            .filter(|(e, field)| {
                e.task() == task
                    && last.is_some_and(|r| field_value(layout, &r.obs, field) == Some(1.0))
            })
            .map(|(e, _)| e.name().to_string())
            .collect(),
    }
}

impl fmt::Display for LogVerdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "eval: {} ({} backend, log format {}, {} ticks = {:.2} s, τ = {} s), judged from {}",
            self.log,
            self.backend,
            self.format_version,
            self.ticks,
            self.duration_s,
            self.tau_s,
            self.judged_from
        )?;
        writeln!(f, "  log: {}", self.log_end)?;
        writeln!(f, "  {}", self.task)?;
        match self.task.success_t_s {
            Some(t) => writeln!(f, "  hold met at {t:.3} s")?,
            None => writeln!(f, "  hold never met")?,
        }
        let survival = match self.survived {
            Some(true) => "yes".to_string(),
            Some(false) => "no".to_string(),
            None => "no damping; falls are not recorded".to_string(),
        };
        match &self.damping {
            Some(d) => writeln!(
                f,
                "  survival: {survival} (damping from tick {} at {:.3} s: {})",
                d.tick, d.t_s, d.reason
            )?,
            None => writeln!(f, "  survival: {survival} (running throughout)")?,
        }
        if let Some(s) = &self.spec {
            writeln!(
                f,
                "  spec {}: evaluation episode to {:.3} s ({} ticks): {}; success within it: {}",
                s.spec,
                s.horizon_s,
                s.episode_ticks,
                if s.covers_episode {
                    "the log covers it"
                } else {
                    "the log is shorter"
                },
                if s.success_within_episode {
                    "yes"
                } else {
                    "no"
                }
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn event_names_are_the_task_layers() {
        let names: Vec<&str> = Event::ALL.iter().map(|e| e.name()).collect();
        assert_eq!(names, EVENT_NAMES);
        let mut s = TaskState {
            on_box_top_latched: true,
            strike_latched: true,
            fallen: true,
            hold_s: 0.25,
            ..TaskState::default()
        };
        assert_eq!(task_report(&s).events, 0b010_0001);
        for task in Task::ALL {
            assert_eq!(
                TaskVerdict::of_report(task, &task_report(&s)),
                TaskVerdict::of_state(task, &s)
            );
        }
        s.success_latched = true;
        s.fallen = false;
        s.success_t_s = Some(3.5);
        let v = TaskVerdict::of_state(Task::BoxJump, &s);
        assert_eq!(v, TaskVerdict::of_report(Task::BoxJump, &task_report(&s)));
        assert_eq!(
            v.to_string(),
            "task: box-jump (success yes, fallen no, hold 0.25 s, events: on-box-top)"
        );
    }

    /// A box-jump log of `n` ticks whose task layer holds the success condition from period 30
    /// on (latching after 60 more), every observation's task block as the task layer writes it;
    /// `reports`: whether the records carry the reports (sim backend) or not (shm).
    fn success_log(n: u64, reports: bool, fallen_at: Option<u64>) -> Vec<u8> {
        let task = Task::BoxJump;
        let layout = Layout::new(task);
        let meta = LogMeta {
            task: fixed(task.name(), "task").unwrap(),
            policy_sha256: Default::default(),
            tau_s: 1.0,
            control_dt_s: CONTROL_DT_S,
            backend: fixed(if reports { "sim" } else { "shm" }, "backend").unwrap(),
            reference_sha256: Default::default(),
        };
        let mut w = LogWriter::new(Vec::new(), &meta).unwrap();
        let (hold_at, _) = layout.field("hold_progress").unwrap();
        let mut before = TaskReport::default();
        let mut latched_at = None;
        for k in 0..n {
            let periods = k + 1;
            let hold_s = periods.saturating_sub(30) as f64 * CONTROL_DT_S;
            if latched_at.is_none() && hold_s + 1e-9 >= 2.0 {
                latched_at = Some(periods as f64 * CONTROL_DT_S);
            }
            let after = TaskReport {
                t_s: periods as f64 * CONTROL_DT_S,
                fallen: fallen_at.is_some_and(|f| k >= f),
                success_latched: latched_at.is_some(),
                success_t_s: latched_at,
                hold_s,
                events: if hold_s > 0.0 { 1 << 5 } else { 0 },
            };
            let mut obs = vec![0f32; layout.obs_dim()];
            obs[hold_at] = report_hold_progress(task, &before);
            let rec = TickRecord {
                tick: k,
                obs: heapless::Vec::from_slice(&obs).unwrap(),
                task: reports.then_some(after),
                ..TickRecord::default()
            };
            w.write(&rec).unwrap();
            before = after;
        }
        w.finish().unwrap()
    }

    #[test]
    fn a_held_success_is_judged_from_the_reports_or_from_the_observations_alone() {
        let spec = TaskSpec::bundled(Task::BoxJump).expect("spec");
        let v = evaluate_log(
            &success_log(100, true, None),
            "a.log",
            Task::BoxJump,
            Some(&spec),
        )
        .unwrap();
        assert_eq!(v.judged_from, Judged::TaskLayerReport);
        assert!(v.complete, "{}", v.log_end);
        assert!(v.task.success && v.task.fallen == Some(false));
        assert_eq!(v.task.success_t_s, Some(90.0 * CONTROL_DT_S));
        assert_eq!(v.task.events, ["on-box-top"]);
        assert_eq!(v.survived, Some(true));
        let s = v.spec.as_ref().unwrap();
        assert_eq!(s.horizon_s, 1.0 + spec.after_release_s());
        assert!(!s.covers_episode && s.success_within_episode);
        // Without reports: the hold was met where an observation's hold_progress reached 1 (the
        // state after period 90 is read at tick 90); a fall is not known.
        let o = evaluate_log(&success_log(100, false, None), "b.log", Task::BoxJump, None).unwrap();
        assert_eq!(o.judged_from, Judged::Observations);
        assert!(o.task.success);
        assert_eq!(o.task.success_t_s, Some(90.0 * CONTROL_DT_S));
        assert_eq!((o.task.fallen, o.survived), (None, None));
        assert_eq!(
            o.task.hold_s,
            Some(2.0),
            "the observed progress × the hold, at most it"
        );
        // The latch in the last tick's period: in its report, in no observation (none follows).
        let last = |reports| {
            evaluate_log(
                &success_log(90, reports, None),
                "c.log",
                Task::BoxJump,
                None,
            )
            .unwrap()
            .task
            .success
        };
        assert!(last(true) && !last(false));
        let short = evaluate_log(&success_log(89, true, None), "e.log", Task::BoxJump, None);
        assert!(!short.unwrap().task.success, "one period short of the hold");
        // A fall after the latch: Table IV's success needs the robot never to have fallen.
        let f = evaluate_log(
            &success_log(100, true, Some(95)),
            "d.log",
            Task::BoxJump,
            None,
        )
        .unwrap();
        assert!(!f.task.success && f.task.fallen == Some(true) && f.survived == Some(false));
        assert!(
            f.to_string().contains(
                "task: box-jump (success no, fallen yes, hold 2.33 s, events: on-box-top)"
            ),
            "{f}"
        );
        // Reports on some ticks only: refused.
        let mut mixed = success_log(3, true, None);
        let (_, start, version) = decode_header_versioned(&mixed).unwrap();
        let recs: Vec<_> = records_of_version(&mixed, start, version)
            .collect::<std::result::Result<_, _>>()
            .unwrap();
        let (meta, _) = crate::log::decode_header(&mixed).unwrap();
        let mut w = LogWriter::new(Vec::new(), &meta).unwrap();
        for (k, r) in recs.into_iter().enumerate() {
            w.write(&TickRecord {
                task: if k == 1 { None } else { r.task },
                ..r
            })
            .unwrap();
        }
        mixed = w.finish().unwrap();
        let e = evaluate_log(&mixed, "m.log", Task::BoxJump, None).unwrap_err();
        assert!(e.to_string().contains("2 of 3 records"), "{e}");
    }

    #[test]
    fn episode_ticks_follow_the_trainers_truncation_rule() {
        // Mirror of the trainer's test: τ 0.5 s + 0.3 s → 24 control steps.
        assert_eq!(episode_ticks(0.8), 24);
        assert_eq!(episode_ticks(0.5), 15);
        assert_eq!(episode_ticks(2.3 + 4.5), 204);
        assert_eq!(episode_ticks(0.01), 1);
        for k in 1..400u64 {
            let h = k as f64 / 30.0;
            let n = episode_ticks(h);
            assert!(n as f64 * CONTROL_DT_S + CONTROL_DT_S > h + 1e-9);
            assert!(n == 1 || (n - 1) as f64 * CONTROL_DT_S + CONTROL_DT_S <= h + 1e-9);
        }
    }

    #[test]
    fn a_spec_sets_the_task_and_scene_and_a_conflicting_task_is_refused() {
        let spec = TaskSpec::bundled(Task::BoxJump).expect("bundled");
        let (t, scene) = task_and_scene(None, Some(&spec)).expect("spec");
        assert_eq!((t, scene), (Task::BoxJump, spec.scene()));
        assert!(task_and_scene(Some(Task::BoxJump), Some(&spec)).is_ok());
        let e = task_and_scene(Some(Task::Football), Some(&spec))
            .expect_err("conflict")
            .to_string();
        assert!(e.contains("--task football conflicts with --spec"), "{e}");
        assert_eq!(
            task_and_scene(None, None).expect("flat").0,
            Task::Flat,
            "flat without either"
        );
    }
}
