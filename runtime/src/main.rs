//! `runtime`: the G1 controller.
//!
//! - `runtime --backend sim --policy P.onnx [--spec SPEC | --task T] [--reference R] [--tau S]
//!   [--duration S] [--episode I] --log run.log`: run the 30 Hz loop against the in-process
//!   MuJoCo world (lockstep: deterministic), logging every tick. τ is `--tau`, else the policy
//!   file's measured τ* (`tracc.tau_star_s`), else the middle of its PoNR window; the run says
//!   which. A spec (bundled task name or TOML file) gives the task, the scene's object
//!   placement and the default duration (τ + the spec's time after the release: the trainer's
//!   evaluation episode). `--reference` takes a tracc reference file or a 36-column G1 CSV
//!   (30 fps); with it the world starts at the reference's first frame with the joint noise of
//!   `trainer eval`'s episode `--episode I`; without it the reference is the standing pose.
//! - `runtime --backend shm --link NAME …`: the same loop over iceoryx2 shared memory, against
//!   `runtime sim-server --task T --link NAME` (a MuJoCo world served in lockstep) or a robot
//!   bridge.
//! - `runtime replay LOG --policy P.onnx`: re-run the controller on the logged states and check
//!   that every command is bit-identical.
//! - `runtime eval LOG [--spec SPEC | --task T] [--json OUT]`: the run's verdict from its log
//!   alone (Table IV success, survival, when the hold was met; `runtime::app::evaluate_log`).

mod bench;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use g1_model::mjcf::{Scene, Task};
use hal::shm::{ShmRobot, serve_lockstep};
use runtime::app::{self, BackendOptions, RunOptions};
use task::TaskSpec;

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
    /// A Unitree G1 over its DDS messages (through a `runtime bridge` child process), under the
    /// robot's start-up and safety rules, the base estimated.
    G1,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum Transport {
    /// iceoryx2 shared memory (lockstep or real time).
    Shm,
    /// The G1's own DDS messages on `rt/lowstate` / `rt/lowcmd`, real time.
    Dds,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Where states come from and commands go.
    #[arg(long, value_enum, default_value = "sim")]
    backend: Backend,
    /// Task (selects the scene and the observation layout; default: the spec's, else flat).
    #[arg(long)]
    task: Option<Task>,
    /// Task spec (bundled task name or TOML file): the task, the sim world's object placement,
    /// and the default duration τ + the spec's time after the release.
    #[arg(long)]
    spec: Option<String>,
    /// Exported policy (ONNX, from `policy-export`).
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Reference motion file (default: the standing pose).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Release time τ, s: the reference block is masked from then on (default: the policy
    /// file's τ*, else the middle of its PoNR window).
    #[arg(long)]
    tau: Option<f64>,
    /// Run length, s (default: τ + the spec's time after the release with a spec, else 5 s).
    #[arg(long)]
    duration: Option<f64>,
    /// With a reference, the sim world starts where `trainer eval`'s episode I starts (the
    /// reference's first frame plus that episode's seeded joint noise).
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Half-width of the start's joint noise, rad (the trainer's default).
    #[arg(long, default_value_t = app::DEFAULT_RESET_NOISE_RAD)]
    reset_noise_rad: f64,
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
    /// `--backend g1`: the robot-facing network interface (name or IPv4; `lo` for the DDS
    /// simulated G1 on this machine).
    #[arg(long, default_value = "lo")]
    network_interface: String,
    /// `--backend g1`: use a bridge already running on `--link` instead of starting one.
    #[arg(long)]
    no_bridge: bool,
    /// `--backend g1`: do not estimate the base (a policy that observes pelvis position or
    /// velocity is then refused).
    #[arg(long)]
    no_estimator: bool,
    /// `--backend g1`: read the operator's keys from standard input (`s` start, `e` enable,
    /// `q` e-stop); Ctrl-C e-stops too.
    #[arg(long)]
    keyboard: bool,
    /// `--backend g1`: damp and exit if the policy is not enabled within this, s.
    #[arg(long, default_value_t = 120.0)]
    max_wait: f64,
}

#[derive(Subcommand)]
enum Cmd {
    /// Serve a MuJoCo task scene over shared memory in lockstep, as a robot would.
    SimServer {
        /// Task scene.
        #[arg(long)]
        task: Option<Task>,
        /// Task spec (bundled name or TOML file): the task and its object placement.
        #[arg(long)]
        spec: Option<String>,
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
        /// Transport: shared memory (default) or the G1's DDS messages (real time).
        #[arg(long, value_enum, default_value = "shm")]
        transport: Transport,
        /// DDS: the network interface (name or IPv4).
        #[arg(long, default_value = "lo")]
        network_interface: String,
        /// DDS: the robot type reported in `mode_machine` (commands must carry it back).
        #[arg(long, default_value_t = hal::unitree::MODE_MACHINE_G1_29DOF_REV_1_0)]
        mode_machine: u8,
        /// DDS: run this long, s.
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// DDS: hang the robot in a gantry until this time, s.
        #[arg(long, default_value_t = 0.0)]
        gantry_until: f64,
        /// DDS: the wireless remote's script, `TIME:BUTTON[+BUTTON],…` (e.g. `1:start,4:a`).
        #[arg(long, default_value = "")]
        remote: String,
        /// DDS: corrupt the CRC of every n-th state (0: never).
        #[arg(long, default_value_t = 0)]
        corrupt_every: u64,
        /// DDS: inject a fault from a time on: `T:winding=MOTOR=C`, `T:casing=MOTOR=C`,
        /// `T:silence` (repeatable).
        #[arg(long)]
        fault: Vec<String>,
        /// DDS: write the run's counters here (JSON).
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// The DDS bridge: the robot's `rt/lowstate` / `rt/lowcmd` on one side, the controller's
    /// iceoryx2 link on the other (started by `--backend g1`).
    Bridge {
        /// The robot-facing network interface (name or IPv4).
        #[arg(long, default_value = "lo")]
        network_interface: String,
        /// The controller's link.
        #[arg(long, default_value = "g1")]
        link: String,
        /// Listen this long for another `rt/lowcmd` publisher before starting, s.
        #[arg(long, default_value_t = 1.5)]
        discovery: f64,
        /// Exit when the controller sent nothing for this long, s.
        #[arg(long, default_value_t = 2.0)]
        idle: f64,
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
    /// A run's verdict from its log alone: Table IV success, survival, when the hold was met.
    Eval {
        /// The log.
        log: PathBuf,
        /// Task spec (bundled name or TOML file): its task must be the log's; adds the check
        /// against the spec's evaluation episode (τ + its time after the release).
        #[arg(long)]
        spec: Option<String>,
        /// Task (must be the log's; default: the spec's, else the log's).
        #[arg(long)]
        task: Option<Task>,
        /// Also write the verdict as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn spec_of(arg: Option<&str>) -> Result<Option<TaskSpec>> {
    arg.map(|s| TaskSpec::resolve(s).map_err(anyhow::Error::from))
        .transpose()
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Cmd::Replay {
            log,
            policy,
            reference,
        }) => {
            let verified = app::replay(&log, &policy, reference.as_deref())?;
            println!(
                "replay: {verified} ticks of {} verified bit-identical",
                log.display()
            );
            Ok(())
        }
        Some(Cmd::SimServer {
            task,
            spec,
            link,
            idle_timeout,
            realtime,
            transport,
            network_interface,
            mode_machine,
            duration,
            gantry_until,
            remote,
            corrupt_every,
            fault,
            stats,
        }) => {
            let spec = spec_of(spec.as_deref())?;
            let (task, scene) = app::task_and_scene(task, spec.as_ref())?;
            if transport == Transport::Dds {
                let opts = runtime::robot::DdsSimOptions {
                    interface: network_interface,
                    mode_machine,
                    duration_s: duration,
                    gantry_until_s: gantry_until,
                    remote: runtime::robot::RemoteScript::parse(&remote)?,
                    corrupt_every,
                    faults: fault
                        .iter()
                        .map(|f| runtime::robot::Fault::parse(f))
                        .collect::<Result<_>>()?,
                    stats,
                };
                println!(
                    "sim-server: `{task}` as a G1 on DDS domain 0 ({}), mode_machine {mode_machine}, real time",
                    opts.interface
                );
                let stop = runtime::robot::signal_flag();
                let s = runtime::robot::dds_sim_server(
                    &scene,
                    &g1_sim::RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING),
                    &opts,
                    &stop,
                )?;
                println!(
                    "sim-server: {} periods, {} states ({} corrupted), {} commands applied, {} ignored for mode_machine, {} corrupt",
                    s.periods,
                    s.states_published,
                    s.states_corrupted,
                    s.commands_applied,
                    s.commands_wrong_mode_machine,
                    s.commands_corrupt
                );
                return Ok(());
            }
            sim_server(task, &scene, &link, idle_timeout, realtime)
        }
        Some(Cmd::Bridge {
            network_interface,
            link,
            discovery,
            idle,
        }) => {
            let stop = runtime::robot::signal_flag();
            let s = runtime::robot::bridge(
                &network_interface,
                &link,
                std::time::Duration::from_secs_f64(discovery),
                std::time::Duration::from_secs_f64(idle),
                &stop,
            )?;
            eprintln!(
                "bridge: {} states forwarded, {} dropped (bad CRC), {} commands sent, {} held",
                s.states_forwarded, s.states_dropped, s.commands_sent, s.commands_held
            );
            Ok(())
        }
        Some(Cmd::Bench { seconds }) => bench::run(seconds),
        Some(Cmd::Eval {
            log,
            spec,
            task,
            json,
        }) => eval(&log, spec.as_deref(), task, json.as_deref()),
        None => run(&cli.run),
    }
}

fn run(args: &RunArgs) -> Result<()> {
    let spec = spec_of(args.spec.as_deref())?;
    let (task, scene) = app::task_and_scene(args.task, spec.as_ref())?;
    let policy = args.policy.clone().context("--policy is required")?;
    let log = args.log.clone().context("--log is required")?;
    let opts = RunOptions {
        backend: match args.backend {
            Backend::Sim => BackendOptions::Sim,
            Backend::G1 => return run_g1(args, task, policy, log),
            Backend::Shm => BackendOptions::Shm {
                link: args.link.clone(),
                state_timeout: (!args.realtime)
                    .then(|| std::time::Duration::from_millis(args.state_timeout_ms)),
            },
        },
        scene,
        reference: args.reference.clone(),
        tau_s: args.tau,
        duration_s: args.duration,
        after_release_s: spec.as_ref().map(TaskSpec::after_release_s),
        episode: args.episode,
        reset_noise_rad: args.reset_noise_rad,
        realtime: args.realtime,
        ..RunOptions::sim(task, policy, log)
    };
    let s = app::run(&opts)?;
    println!(
        "runtime: {} ticks of `{task}` at 30 Hz in the {} backend, τ = {} s ({}), tilt rule {} (from the policy file)",
        s.ticks,
        s.backend,
        s.tau_s,
        s.tau_source,
        s.tilt_rule.name()
    );
    if let Some(spec) = &spec {
        let placement = match spec.scene.object_xy_m {
            Some([x, y]) => format!("the object's anchor at ({x}, {y}) m"),
            None => "the task's default object placement".to_string(),
        };
        println!("  spec: {} ({placement})", spec.source_name);
    }
    println!("  start: {}", s.start);
    match s.damping {
        None => println!("  safety: running throughout"),
        Some((tick, reason)) => println!("  safety: damping from tick {tick} ({reason:?})"),
    }
    println!("  log: {} ({} records)", opts.log.display(), s.records);
    if let Some(v) = &s.verdict {
        println!("  {v}");
    }
    Ok(())
}

/// `--backend g1`: the deploy loop through the DDS bridge.
fn run_g1(args: &RunArgs, task: Task, policy: PathBuf, log: PathBuf) -> Result<()> {
    let link = if args.no_bridge {
        args.link.clone()
    } else {
        format!("{}-{}", args.link, std::process::id())
    };
    let opts = runtime::deploy_run::DeployOptions {
        task,
        policy,
        reference: args.reference.clone(),
        tau_s: args.tau,
        policy_s: args.duration.unwrap_or(app::DEFAULT_DURATION_S),
        max_wait_s: args.max_wait,
        interface: args.network_interface.clone(),
        link,
        spawn_bridge: !args.no_bridge,
        estimator: !args.no_estimator,
        keyboard: args.keyboard,
        deploy: runtime::deploy::DeployConfig::default(),
        log: log.clone(),
    };
    println!(
        "runtime: `{task}` on a G1 over DDS ({}): zero torque until Start, ramp, hold until A (Select or B: e-stop)",
        opts.interface
    );
    let s = runtime::deploy_run::run(&opts)?;
    println!(
        "runtime: {} ticks, τ = {} s ({}), policy enabled at tick {:?}",
        s.ticks, s.tau_s, s.tau_source, s.enabled_at
    );
    match s.damping {
        None => println!("  safety: running throughout"),
        Some((tick, reason)) => println!("  safety: damping from tick {tick} ({reason:?})"),
    }
    println!("  log: {} ({} records)", log.display(), s.records);
    Ok(())
}

fn eval(log: &Path, spec: Option<&str>, task: Option<Task>, json: Option<&Path>) -> Result<()> {
    let bytes = std::fs::read(log).with_context(|| format!("read {}", log.display()))?;
    let name = log.display().to_string();
    let spec = spec_of(spec)?;
    let task = match (task, &spec) {
        (Some(t), Some(s)) if s.task() != t => {
            bail!(
                "--task {t} conflicts with --spec {} (a `{}` spec)",
                s.source_name,
                s.task()
            )
        }
        (Some(t), _) => t,
        (None, Some(s)) => s.task(),
        (None, None) => {
            let (meta, _) =
                runtime::log::decode_header(&bytes).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
            meta.task
                .parse()
                .map_err(|e| anyhow::anyhow!("{name}: {e}"))?
        }
    };
    let verdict = app::evaluate_log(&bytes, &name, task, spec.as_ref())?;
    print!("{verdict}");
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&verdict)?;
        std::fs::write(path, text + "\n").with_context(|| format!("write {}", path.display()))?;
        println!("  json: {}", path.display());
    }
    Ok(())
}

fn sim_server(
    task: Task,
    scene: &Scene,
    link: &str,
    idle_timeout_s: f64,
    realtime: bool,
) -> Result<()> {
    let mut hal = app::SimRobot::new(
        scene,
        &g1_sim::RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING),
    )?;
    let mut end = ShmRobot::open(link, std::time::Duration::from_secs_f64(idle_timeout_s))?;
    let dim = g1_model::contract::Layout::new(task).task_dim();
    let mode = if realtime {
        "real time, 30 Hz"
    } else {
        "lockstep"
    };
    println!("sim-server: `{task}` on link `{link}` ({mode})");
    let mut task_block = |robot: &app::SimRobot, values: &mut [f32; 16]| match robot
        .tracker()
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
