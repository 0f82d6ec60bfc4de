//! `runtime`: the G1 controller.
//!
//! - `runtime --backend sim --task T --policy P.onnx --tau S --duration S --log run.log`:
//!   run the 30 Hz loop against the in-process MuJoCo world (lockstep: deterministic), logging
//!   every tick. Without `--reference` the reference is the default standing pose.
//! - `runtime replay LOG --policy P.onnx`: re-run the controller on the logged states and check
//!   that every command is bit-identical.

use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use g1_model::mjcf::{Scene, Task};
use g1_sim::task_obs::TaskObserver;
use hal::sim::SimHal;
use hal::{Hal, LowState};
use policy_export::{OnnxPolicy, SessionOptions};
use runtime::controller::{Controller, ControllerConfig};
use runtime::log::{LogMeta, LogWriter, Safety, TickRecord, decode_header, records};
use sha2::{Digest, Sha256};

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
}

#[derive(Subcommand)]
enum Cmd {
    /// Re-run the controller on a log's states and verify every command bit for bit.
    Replay {
        /// The log.
        log: PathBuf,
        /// The policy the log was recorded with.
        #[arg(long)]
        policy: PathBuf,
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
        Some(Cmd::Replay { log, policy }) => replay(&log, &policy),
        None => run(&cli.run),
    }
}

fn run(args: &RunArgs) -> Result<()> {
    if args.reference.is_some() {
        bail!(
            "--reference: reading reference motion files is not built yet (the motion issue); omit it to track the standing pose"
        );
    }
    let Backend::Sim = args.backend else {
        bail!(
            "--backend shm: the iceoryx2 shared-memory backend is not built yet; use --backend sim"
        );
    };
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
        backend: "sim"
            .try_into()
            .map_err(|_| anyhow::anyhow!("backend name"))?,
    };
    let file = File::create(log_path).with_context(|| format!("create {}", log_path.display()))?;
    let mut log = LogWriter::new(file, &meta)?;

    let mut hal = SimHal::new(&Scene::default_for(args.task))?;
    let mut task_obs = TaskObserver::new(args.task, hal.world().data().model())?;
    let mut ctl = Controller::new(ControllerConfig::new(args.task, args.tau));
    let mut task_block = [0f32; g1_model::contract::MAX_TASK_DIM];
    let task_block = &mut task_block[..ctl.layout().task_dim()];
    let mut state = LowState::default();
    let mut rec = TickRecord::default();
    let ticks = (args.duration / g1_model::CONTROL_DT_S).round() as u64;
    let mut entered = None;
    for _ in 0..ticks {
        let fresh = hal.read(&mut state).ok().map(|()| &state);
        task_obs.write(hal.world(), task_block)?;
        ctl.tick(fresh, task_block, false, &mut policy, &mut rec);
        if let Err(e) = hal.write(&rec.command) {
            bail!("tick {}: the backend refused the command: {e}", rec.tick);
        }
        log.write(&rec)?;
        if let (None, Safety::Damping(reason)) = (entered, rec.safety) {
            entered = Some((rec.tick, reason));
        }
    }
    println!(
        "runtime: {} ticks of `{}` at 30 Hz in the sim backend, τ = {} s",
        ticks, args.task, args.tau
    );
    match entered {
        None => println!("  safety: running throughout"),
        Some((tick, reason)) => println!("  safety: damping from tick {tick} ({reason:?})"),
    }
    println!("  log: {} ({} records)", log_path.display(), log.records());
    Ok(())
}

fn replay(log_path: &Path, policy_path: &Path) -> Result<()> {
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
    let task: Task = meta
        .task
        .parse()
        .map_err(|e| anyhow::anyhow!("{}: {e}", log_path.display()))?;
    let mut policy = OnnxPolicy::load(policy_path, SessionOptions::default())?;
    let mut ctl = Controller::new(ControllerConfig::new(task, meta.tau_s));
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
