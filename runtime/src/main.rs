//! `runtime`: the G1 controller.
//!
//! - `runtime --backend sim --task T --policy P.onnx --reference R --tau S --duration S --log run.log`:
//!   run the 30 Hz loop against the in-process MuJoCo world (lockstep: deterministic), logging
//!   every tick. `--reference` takes a tracc reference file or a 36-column G1 CSV (30 fps);
//!   without it the reference is the default standing pose.
//! - `runtime --backend shm --link NAME …`: the same loop over iceoryx2 shared memory, against
//!   `runtime sim-server --task T --link NAME` (a MuJoCo world served in lockstep) or a robot
//!   bridge.
//! - `runtime replay LOG --policy P.onnx`: re-run the controller on the logged states and check
//!   that every command is bit-identical.

mod bench;

use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use g1_model::mjcf::{Scene, Task};
use hal::shm::{ShmHal, ShmRobot, serve_lockstep};
use hal::sim::SimHal;
use hal::{Hal, LowCommand, LowState};
use policy_export::{OnnxPolicy, SessionOptions};
use runtime::controller::{Controller, ControllerConfig};
use runtime::log::{LogMeta, LogWriter, Safety, TickRecord, decode_header, records};
use sha2::{Digest, Sha256};
use task::TaskTracker;

#[derive(Parser)]
#[command(
    name = "runtime",
    about = "tracc's G1 controller",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Clone, Copy, ValueEnum)]
enum Backend {
    /// In-process MuJoCo world (lockstep).
    Sim,
    /// Shared memory to a sim server or robot bridge (iceoryx2).
    Shm,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Where states come from and commands go.
    #[arg(long, value_enum, default_value = "sim")]
    backend: Backend,
    /// Task (selects the scene and the observation layout).
    #[arg(long, default_value = "flat")]
    task: Task,
    /// Exported policy (ONNX, from `policy-export`).
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Reference motion file (default: the standing pose).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Release time τ, s: the reference block is masked from then on.
    #[arg(long, default_value_t = 1.0)]
    tau: f64,
    /// Run length, s.
    #[arg(long, default_value_t = 5.0)]
    duration: f64,
    /// Tick log to write.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Shared-memory link name (`--backend shm`).
    #[arg(long, default_value = "g1")]
    link: String,
    /// Lockstep shm: how long a read waits for the next state, ms.
    #[arg(long, default_value_t = 100)]
    state_timeout_ms: u64,
    /// Real time: pace the loop at 30 Hz on the wall clock (absolute deadlines) and read the
    /// newest state without waiting (pair with `sim-server --realtime`). Without it the loop
    /// runs in lockstep on the tick clock.
    #[arg(long)]
    realtime: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Serve a MuJoCo task scene over shared memory in lockstep, as a robot would.
    SimServer {
        /// Task scene.
        #[arg(long, default_value = "flat")]
        task: Task,
        /// Link name.
        #[arg(long, default_value = "g1")]
        link: String,
        /// Exit after this long without a command, s (lockstep), or run this long (real time).
        #[arg(long, default_value_t = 5.0)]
        idle_timeout: f64,
        /// Real-time mode: step at 30 Hz on the wall clock with the newest command, instead of
        /// waiting for each command (lockstep).
        #[arg(long)]
        realtime: bool,
    },
    /// Benchmark: tick compute time, shared-memory round trip, 30 Hz loop jitter.
    Bench {
        /// Seconds of the real-time jitter measurement.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
    },
    /// Re-run the controller on a log's states and verify every command bit for bit.
    Replay {
        /// The log.
        log: PathBuf,
        /// The policy the log was recorded with.
        #[arg(long)]
        policy: PathBuf,
        /// The reference motion the log was recorded with, if any.
        #[arg(long)]
        reference: Option<PathBuf>,
    },
}

fn sha256_hex(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("read {}", path.display()))?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Cmd::Replay {
            log,
            policy,
            reference,
        }) => replay(&log, &policy, reference.as_deref()),
        Some(Cmd::SimServer {
            task,
            link,
            idle_timeout,
            realtime,
        }) => sim_server(task, &link, idle_timeout, realtime),
        Some(Cmd::Bench { seconds }) => bench::run(seconds),
        None => run(&cli.run),
    }
}

fn run(args: &RunArgs) -> Result<()> {
    let reference = args
        .reference
        .as_deref()
        .map(motion::Reference::read_any)
        .transpose()?;
    let policy_path = args.policy.as_ref().context("--policy is required")?;
    let mut policy = OnnxPolicy::load(policy_path, SessionOptions::default())?;
    if policy.task() != args.task {
        bail!(
            "{} was trained for `{}`, not `{}`",
            policy_path.display(),
            policy.task(),
            args.task
        );
    }
    let log_path = args.log.as_ref().context("--log is required")?;
    let backend = match args.backend {
        Backend::Sim => "sim",
        Backend::Shm => "shm",
    };
    let meta = LogMeta {
        task: args
            .task
            .name()
            .try_into()
            .map_err(|_| anyhow::anyhow!("task name too long"))?,
        policy_sha256: sha256_hex(policy_path)?
            .as_str()
            .try_into()
            .map_err(|_| anyhow::anyhow!("sha256"))?,
        tau_s: args.tau,
        control_dt_s: g1_model::CONTROL_DT_S,
        backend: backend
            .try_into()
            .map_err(|_| anyhow::anyhow!("backend name"))?,
        reference_sha256: match &args.reference {
            Some(p) => sha256_hex(p)?
                .as_str()
                .try_into()
                .map_err(|_| anyhow::anyhow!("sha256"))?,
            None => Default::default(),
        },
    };
    let mut link = match args.backend {
        Backend::Sim => Link::Sim(Box::new(task_world(&Scene::default_for(args.task))?)),
        Backend::Shm => {
            let hal = ShmHal::open(&args.link, std::time::Duration::from_secs(10))?;
            Link::Shm(Box::new(if args.realtime {
                hal
            } else {
                hal.lockstep(std::time::Duration::from_millis(args.state_timeout_ms))
            }))
        }
    };
    let file = File::create(log_path).with_context(|| format!("create {}", log_path.display()))?;
    let mut log = LogWriter::new(file, &meta)?;
    let mut cfg = controller_config(args.task, args.tau, reference.as_ref());
    cfg.tilt_rule = policy.metadata().tilt_rule;
    let mut ctl = Controller::new(cfg);
    let mut task_block = [0f32; g1_model::contract::MAX_TASK_DIM];
    let task_block = &mut task_block[..ctl.layout().task_dim()];
    let mut state = LowState::default();
    let mut rec = TickRecord::default();
    let ticks = (args.duration / g1_model::CONTROL_DT_S).round() as u64;
    let mut entered = None;
    let period = std::time::Duration::from_secs_f64(g1_model::CONTROL_DT_S);
    let start = std::time::Instant::now();
    for k in 0..ticks {
        if args.realtime {
            let deadline = start + period.mul_f64(k as f64);
            if let Some(sleep) = deadline.checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(sleep);
            }
        }
        let fresh = link.read(&mut state, task_block)?;
        ctl.set_reference(reference.as_ref().map(|r| reference_at(r, ctl.time_s())));
        ctl.tick(
            fresh.then_some(&state),
            task_block,
            false,
            &mut policy,
            &mut rec,
        );
        link.write(&rec.command, rec.tick)?;
        log.write(&rec)?;
        if let (None, Safety::Damping(reason)) = (entered, rec.safety) {
            entered = Some((rec.tick, reason));
        }
    }
    println!(
        "runtime: {ticks} ticks of `{}` at 30 Hz in the {backend} backend, τ = {} s, tilt rule {} (from the policy file)",
        args.task,
        args.tau,
        policy.metadata().tilt_rule.name()
    );
    match entered {
        None => println!("  safety: running throughout"),
        Some((tick, reason)) => println!("  safety: damping from tick {tick} ({reason:?})"),
    }
    println!("  log: {} ({} records)", log_path.display(), log.records());
    if let Link::Sim(hal) = &link {
        print_task(hal.observer());
    }
    Ok(())
}

/// A simulated world of `scene` whose task layer samples every physics step.
fn task_world(scene: &Scene) -> Result<SimHal<TaskTracker>> {
    let hal = SimHal::new(scene)?;
    let mut tracker = TaskTracker::new(scene, hal.world().data().model(), None)?;
    tracker.reset(hal.world())?;
    Ok(hal.with_observer(tracker))
}

/// The task layer's verdict on a simulated run (Table IV, judged at physics rate).
fn print_task(t: &TaskTracker) {
    let s = t.state();
    let task = t.geometry().task();
    if task == Task::Flat {
        return;
    }
    let events: Vec<&str> = task::Event::ALL
        .into_iter()
        .filter(|e| e.task() == task && s.latched(*e))
        .map(task::Event::name)
        .collect();
    println!(
        "  task: {} (success {}, fallen {}, hold {:.2} s, events: {})",
        task,
        if s.succeeded() { "yes" } else { "no" },
        if s.fallen { "yes" } else { "no" },
        s.hold_s,
        if events.is_empty() {
            "none".to_string()
        } else {
            events.join(", ")
        }
    );
}

/// The reference targets at controller time `t_s` (the frame at or before it; the last frame
/// after the end).
fn reference_at(r: &motion::Reference, t_s: f64) -> g1_model::contract::ReferenceTargets {
    let k = ((t_s * r.fps + 1e-9).floor() as usize).min(r.frames.len() - 1);
    let b = &r.frames[k].bodies_in_world_m;
    g1_model::contract::ReferenceTargets {
        root_in_world_m: b[0],
        root_quat_wxyz: r.frames[k].pelvis_quat_wxyz,
        hands_feet_in_world_m: [b[2], b[3], b[4], b[5]],
    }
}

fn controller_config(
    task: Task,
    tau_s: f64,
    reference: Option<&motion::Reference>,
) -> ControllerConfig {
    let mut cfg = ControllerConfig::new(task, tau_s);
    if let Some(r) = reference {
        cfg.reference_duration_s = r.duration_s().max(g1_model::CONTROL_DT_S);
    }
    cfg
}

/// Where states come from: the in-process world, or shared memory.
enum Link {
    Sim(Box<SimHal<TaskTracker>>),
    Shm(Box<ShmHal>),
}

impl Link {
    /// Read the state and the task block; `Ok(false)` when no fresh state came (the watchdog's
    /// business).
    fn read(&mut self, state: &mut LowState, task_block: &mut [f32]) -> Result<bool> {
        match self {
            Link::Sim(hal) => {
                let fresh = hal.read(state).is_ok();
                hal.observer().write_block(task_block)?;
                Ok(fresh)
            }
            Link::Shm(hal) => {
                let fresh = hal.read(state).is_ok();
                let block = hal.task_block();
                if block.len() == task_block.len() {
                    task_block.copy_from_slice(block);
                }
                Ok(fresh)
            }
        }
    }

    fn write(&mut self, cmd: &LowCommand, tick: u64) -> Result<()> {
        let r = match self {
            Link::Sim(hal) => hal.write(cmd),
            Link::Shm(hal) => hal.write(cmd),
        };
        r.map_err(|e| anyhow::anyhow!("tick {tick}: the backend refused the command: {e}"))
    }
}

fn sim_server(task: Task, link: &str, idle_timeout_s: f64, realtime: bool) -> Result<()> {
    let mut hal = task_world(&Scene::default_for(task))?;
    let mut end = ShmRobot::open(link, std::time::Duration::from_secs_f64(idle_timeout_s))?;
    let dim = g1_model::contract::Layout::new(task).task_dim();
    let mode = if realtime {
        "real time, 30 Hz"
    } else {
        "lockstep"
    };
    println!("sim-server: `{task}` on link `{link}` ({mode})");
    let mut task_block = |hal: &SimHal<TaskTracker>, values: &mut [f32; 16]| match hal
        .observer()
        .write_block(&mut values[..dim])
    {
        Ok(()) => dim as u32,
        Err(_) => 0,
    };
    if realtime {
        let n = hal::shm::serve_realtime(
            &mut hal,
            &mut end,
            &mut task_block,
            std::time::Duration::from_secs_f64(g1_model::CONTROL_DT_S),
            std::time::Duration::from_secs_f64(idle_timeout_s),
            || false,
        )
        .map_err(|e| anyhow::anyhow!("sim-server: {e}"))?;
        println!("sim-server: served {n} periods in real time: exiting");
        return Ok(());
    }
    let served = serve_lockstep(
        &mut hal,
        &mut end,
        &mut task_block,
        std::time::Duration::from_secs_f64(idle_timeout_s),
        u64::MAX,
        || false,
    )
    .map_err(|e| anyhow::anyhow!("sim-server: {e}"))?;
    println!("sim-server: served {served} commands, then idle for {idle_timeout_s} s: exiting");
    Ok(())
}

fn replay(log_path: &Path, policy_path: &Path, reference_path: Option<&Path>) -> Result<()> {
    let bytes = std::fs::read(log_path).with_context(|| format!("read {}", log_path.display()))?;
    let (meta, start) =
        decode_header(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", log_path.display()))?;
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
        .map_err(|e| anyhow::anyhow!("{}: {e}", log_path.display()))?;
    let mut policy = OnnxPolicy::load(policy_path, SessionOptions::default())?;
    let mut cfg = controller_config(task, meta.tau_s, reference.as_ref());
    cfg.tilt_rule = policy.metadata().tilt_rule;
    let mut ctl = Controller::new(cfg);
    let layout = *ctl.layout();
    let mut rec = TickRecord::default();
    let zeros = [0f32; g1_model::contract::MAX_TASK_DIM];
    let mut verified = 0u64;
    for logged in records(&bytes, start) {
        let logged = match logged {
            Ok(r) => r,
            Err(e) => bail!(
                "{}: verified {verified} records, then: {e}",
                log_path.display()
            ),
        };
        let task_block = if logged.obs.is_empty() {
            &zeros[..layout.task_dim()]
        } else {
            &logged.obs[layout.task_offset()..layout.task_offset() + layout.task_dim()]
        };
        ctl.set_reference(reference.as_ref().map(|r| reference_at(r, ctl.time_s())));
        ctl.tick(
            logged.state.as_ref(),
            task_block,
            logged.estop,
            &mut policy,
            &mut rec,
        );
        let bits = |c: &hal::LowCommand| -> Vec<u32> {
            c.motors
                .iter()
                .flat_map(|m| {
                    [m.q_target_rad, m.dq_target_rad_s, m.kp, m.kd, m.tau_ff_nm].map(f32::to_bits)
                })
                .collect()
        };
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
    println!(
        "replay: {verified} ticks of {} verified bit-identical",
        log_path.display()
    );
    Ok(())
}
