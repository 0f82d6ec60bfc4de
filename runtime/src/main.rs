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
//! - `runtime soak --minutes M --seed S --out DIR`: the fault soak (`soak.rs`).
//!
//! SIGINT and SIGTERM (and `q` with `--keyboard`) e-stop every run: the controller damps with
//! the reason logged, sends damping for a second and ends with its log complete. Every numeric
//! flag is range-checked before anything runs; the message names the flag and its range.

mod bench;
mod show;
mod soak;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use g1_model::mjcf::{Scene, Task};
use hal::shm::{ServeOptions, ServeStats, Serving, ShmRobot};
use hal::{GuardEvent, LowState, TaskState};
use runtime::app::{self, BackendOptions, EStopInput, RunOptions};
use task::TaskSpec;

// The range checks of every numeric flag (`g1_model::flags`, shared with the trainer).
use g1_model::flags as check;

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
    #[arg(long, allow_negative_numbers = true, value_parser = check::non_negative_s)]
    tau: Option<f64>,
    /// Run length, s (default: τ + the spec's time after the release with a spec, else 5 s).
    #[arg(long, allow_negative_numbers = true, value_parser = check::positive_s)]
    duration: Option<f64>,
    /// With a reference, the sim world starts where `trainer eval`'s episode I starts (the
    /// reference's first frame plus that episode's seeded joint noise).
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = check::episode)]
    episode: usize,
    /// Half-width of the start's joint noise, rad (the trainer's default).
    #[arg(long, default_value_t = app::DEFAULT_RESET_NOISE_RAD, allow_negative_numbers = true, value_parser = check::noise_rad)]
    reset_noise_rad: f64,
    /// Tick log to write.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Shared-memory link name (`--backend shm`).
    #[arg(long, default_value = "g1")]
    link: String,
    /// Lockstep shm: how long a read waits for the next state, ms.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true, value_parser = check::timeout_ms)]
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
    /// Read the operator's keys from standard input (`q` e-stop; `--backend g1`: `s` start,
    /// `e` enable too); Ctrl-C and SIGTERM e-stop every run.
    #[arg(long)]
    keyboard: bool,
    /// `--backend g1`: damp and exit if the policy is not enabled within this, s.
    #[arg(long, default_value_t = 120.0, allow_negative_numbers = true, value_parser = check::positive_s)]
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
        #[arg(long, default_value_t = 5.0, allow_negative_numbers = true, value_parser = check::positive_s)]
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
        #[arg(long, default_value_t = hal::unitree::MODE_MACHINE_G1_29DOF_REV_1_0, allow_negative_numbers = true, value_parser = check::mode_machine)]
        mode_machine: u8,
        /// DDS: run this long, s.
        #[arg(long, default_value_t = 60.0, allow_negative_numbers = true, value_parser = check::positive_s)]
        duration: f64,
        /// Hang the robot in a gantry (pelvis pinned at its start pose after every control
        /// period) until this time, s (DDS: on the operator's clock, from the first command;
        /// shared memory: of the served periods; 0: no gantry).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = check::non_negative_s)]
        gantry_until: f64,
        /// DDS: the wireless remote's script, `TIME:BUTTON[+BUTTON],…` (e.g. `1:start,4:a`).
        #[arg(long, default_value = "")]
        remote: String,
        /// DDS: corrupt the CRC of every n-th state (0: never).
        #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = check::count)]
        corrupt_every: u64,
        /// DDS: inject a fault from a time on: `T:winding=MOTOR=C`, `T:casing=MOTOR=C`,
        /// `T:silence` (repeatable).
        #[arg(long)]
        fault: Vec<String>,
        /// Write the run's counters here (JSON; shared memory: at exit, with what the command
        /// guard caught).
        #[arg(long)]
        stats: Option<PathBuf>,
        /// Shared memory, real time: damp (kp 0, the deploy damping kd) after more than this
        /// many control periods without a fresh command (the controller died or hung).
        #[arg(long, default_value_t = 3, allow_negative_numbers = true, value_parser = check::periods)]
        command_watchdog_periods: u32,
        /// Shared memory: inject a fault into the published states from a control period on,
        /// `KIND@PERIOD` (kinds: nan, inf, stale-seq, frozen, task-block; the soak's).
        #[arg(long)]
        inject: Option<String>,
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
        #[arg(long, default_value_t = 1.5, allow_negative_numbers = true, value_parser = check::non_negative_s)]
        discovery: f64,
        /// Exit when the controller sent nothing for this long, s.
        #[arg(long, default_value_t = 2.0, allow_negative_numbers = true, value_parser = check::positive_s)]
        idle: f64,
    },
    /// Benchmark: tick compute time, shared-memory round trip, 30 Hz loop jitter.
    Bench {
        /// Seconds of the real-time jitter measurement.
        #[arg(long, default_value_t = 60.0, allow_negative_numbers = true, value_parser = check::positive_s)]
        seconds: f64,
    },
    /// The fault soak: the runtime against the real-time shared-memory sim server, segment
    /// after segment, each with one fault injected at a seeded tick (server killed and
    /// restarted, NaN / inf in the state, stale sequence numbers, a frozen state, a corrupted
    /// task block); prints faults injected vs caught as a markdown table and writes it as CSV.
    Soak {
        /// Real time to soak for, min (at least one segment of every fault kind runs).
        #[arg(long, default_value_t = 10.0, allow_negative_numbers = true, value_parser = check::minutes)]
        minutes: f64,
        /// Seed of the fault schedule.
        #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = check::seed)]
        seed: u64,
        /// Folder for the segments' logs, the servers' counters and `soak.csv`.
        #[arg(long, default_value = "out/soak")]
        out: PathBuf,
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
        /// Also write the run as an interactive 3-D player (one self-contained HTML file).
        #[arg(long, value_name = "FILE")]
        html: Option<PathBuf>,
        /// Task spec the run used (its scene is drawn in the player; default: the log's task's
        /// default scene).
        #[arg(long)]
        spec: Option<String>,
    },
    /// Draw a log with MuJoCo's renderer offscreen (headless EGL/OSMesa): a video (MP4, or an
    /// animated PNG without ffmpeg), a still at τ, optionally every frame and the player.
    Render {
        /// The log.
        log: PathBuf,
        /// The reference motion the log followed (drawn as a translucent ghost).
        #[arg(long)]
        reference: Option<PathBuf>,
        /// Task spec the run used (its scene; default: the log's task's default scene).
        #[arg(long)]
        spec: Option<String>,
        /// Output folder: `video.mp4` (or `video.png`), `frame.png`, `frames/`.
        #[arg(long, default_value = "out/render")]
        out: PathBuf,
        /// Frame width, pixels (even).
        #[arg(long, default_value_t = 640, value_parser = check::even_pixels)]
        width: u32,
        /// Frame height, pixels (even).
        #[arg(long, default_value_t = 480, value_parser = check::even_pixels)]
        height: u32,
        /// Also write every frame as `frames/NNNNN.png`.
        #[arg(long)]
        frames: bool,
        /// Draw every N-th tick only.
        #[arg(long, default_value_t = 1, value_parser = check::positive_usize)]
        every: usize,
        /// Do not draw the reference ghost.
        #[arg(long)]
        no_ghost: bool,
        /// Write an animated PNG even where ffmpeg is installed.
        #[arg(long)]
        apng: bool,
        /// Also write the interactive 3-D player here.
        #[arg(long, value_name = "FILE")]
        html: Option<PathBuf>,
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
            html,
            spec,
        }) => {
            let r = app::replay_report(&log, &policy, reference.as_deref())?;
            println!(
                "replay: {} ticks of {} verified bit-identical",
                r.verified,
                log.display()
            );
            println!("  log: {}", r.end);
            if let Some(html) = &html {
                let scene = spec_of(spec.as_deref())?.map(|s| s.scene());
                let rollout = show::rollout_of_log(&log, reference.as_deref(), scene)?;
                show::write_player(html, &rollout)?;
            }
            match r.end {
                runtime::log::LogEnd::Complete { .. } | runtime::log::LogEnd::Unchecked { .. } => {
                    Ok(())
                }
                end => bail!(
                    "{}: verified {} records bit-identical, then: {end}",
                    log.display(),
                    r.verified
                ),
            }
        }
        Some(Cmd::Render {
            log,
            reference,
            spec,
            out,
            width,
            height,
            frames,
            every,
            no_ghost,
            apng,
            html,
        }) => {
            let scene = spec_of(spec.as_deref())?.map(|s| s.scene());
            let rollout = show::rollout_of_log(&log, reference.as_deref(), scene)?;
            show::render_log(
                &rollout,
                &show::RenderOptions {
                    out,
                    width,
                    height,
                    frames,
                    every,
                    ghost: !no_ghost,
                    format: apng.then_some(render::video::VideoFormat::Apng),
                    html,
                },
            )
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
            command_watchdog_periods,
            inject,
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
                    "sim-server: {} periods, {} states ({} corrupted), {} commands applied, {} ignored for mode_machine, {} corrupt, {} non-finite (damped)",
                    s.periods,
                    s.states_published,
                    s.states_corrupted,
                    s.commands_applied,
                    s.commands_wrong_mode_machine,
                    s.commands_corrupt,
                    s.commands_non_finite
                );
                return Ok(());
            }
            let inject = inject.as_deref().map(soak::Injection::parse).transpose()?;
            sim_server(&ShmServer {
                task,
                scene: &scene,
                link: &link,
                idle_timeout_s: idle_timeout,
                realtime,
                stats: stats.as_deref(),
                command_watchdog_periods,
                inject,
                gantry_until_s: gantry_until,
            })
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
                "bridge: {} states forwarded, {} dropped (bad CRC), {} commands sent, {} held, {} non-finite (damping sent instead)",
                s.states_forwarded,
                s.states_dropped,
                s.commands_sent,
                s.commands_held,
                s.commands_non_finite
            );
            Ok(())
        }
        Some(Cmd::Bench { seconds }) => bench::run(seconds),
        Some(Cmd::Soak { minutes, seed, out }) => soak::run(minutes, seed, &out),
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
        estop: EStopInput::on(estop_source(args.keyboard, None)),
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
    println!("  faults: {}", s.faults);
    println!(
        "  log: {} ({} records, complete: trailer written)",
        opts.log.display(),
        s.records
    );
    if let Some(v) = &s.verdict {
        println!("  {v}");
    }
    Ok(())
}

/// The e-stop flag of a run: SIGINT/SIGTERM, and with `keyboard` the operator's `q` (the
/// deploy run's `s`/`e` go to `bits` when given).
fn estop_source(keyboard: bool, bits: Option<Arc<AtomicU8>>) -> Arc<AtomicBool> {
    let flag = runtime::robot::signal_flag();
    if keyboard {
        runtime::deploy_run::keyboard(
            bits.unwrap_or_else(|| Arc::new(AtomicU8::new(0))),
            Arc::clone(&flag),
        );
    }
    flag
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
    println!("  faults: {}", s.faults);
    println!(
        "  log: {} ({} records, complete: trailer written)",
        log.display(),
        s.records
    );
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
    if !verdict.complete && verdict.format_version >= runtime::log::FIRST_VERSION_WITH_TRAILER {
        bail!(
            "{name}: {}: the verdict above covers the {} records before it only",
            verdict.log_end,
            verdict.ticks
        );
    }
    Ok(())
}

/// `runtime sim-server` over shared memory.
struct ShmServer<'a> {
    task: Task,
    scene: &'a Scene,
    link: &'a str,
    idle_timeout_s: f64,
    realtime: bool,
    stats: Option<&'a Path>,
    command_watchdog_periods: u32,
    inject: Option<soak::Injection>,
    gantry_until_s: f64,
}

/// The shm sim server's hooks: the task layer's block (a failure is counted and logged, and the
/// block published empty, so the controller damps), fault injection, the guard's log, a signal.
struct ServerHooks {
    dim: usize,
    stop: Arc<AtomicBool>,
    task_block_faults: u64,
    inject: Option<soak::Injection>,
    injected_at: Option<u64>,
    frozen: Option<LowState>,
    /// Periods the gantry holds the pelvis, and where.
    gantry: Option<(u64, g1_sim::RobotState)>,
    periods_run: u64,
}

impl Serving<app::SimRobot> for ServerHooks {
    fn task_block(&mut self, robot: &app::SimRobot, values: &mut [f32; 16]) -> u32 {
        match robot.tracker().write_block(&mut values[..self.dim]) {
            Ok(()) => self.dim as u32,
            Err(e) => {
                self.task_block_faults += 1;
                if self.task_block_faults == 1 {
                    eprintln!(
                        "sim-server: the task layer failed ({e}): publishing no task block (the controller damps)"
                    );
                }
                0
            }
        }
    }

    fn before_publish(
        &mut self,
        period: u64,
        state: &mut LowState,
        task: &mut TaskState,
        link: &mut ShmRobot,
    ) {
        if let Some(inj) = self.inject
            && period >= inj.period
        {
            if self.injected_at.is_none() {
                self.injected_at = Some(period);
                eprintln!("sim-server: period {period}: injecting {}", inj.describe());
            }
            inj.apply(period, state, task, link, &mut self.frozen);
        }
    }

    fn after_write(&mut self, robot: &mut app::SimRobot) -> Result<(), hal::HalError> {
        self.periods_run += 1;
        if let Some((until, pinned)) = &self.gantry
            && self.periods_run <= *until
        {
            robot
                .pin_pelvis(pinned)
                .map_err(|_| hal::HalError::Backend)?;
        }
        Ok(())
    }

    fn on_guard(&mut self, period: u64, event: GuardEvent) {
        match event {
            GuardEvent::NonFinite => eprintln!(
                "sim-server: period {period}: a command with a NaN or infinity: damping instead"
            ),
            GuardEvent::WatchdogTrip { periods } => eprintln!(
                "sim-server: period {period}: no command for {periods} periods: damping (kp 0) until one comes"
            ),
            GuardEvent::Applied | GuardEvent::Repeated | GuardEvent::Damping => {}
        }
    }

    fn stop(&mut self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// What the shm sim server did (`--stats`).
#[derive(serde::Serialize)]
struct ShmServerStats {
    mode: &'static str,
    periods: u64,
    guard: hal::GuardStats,
    damping_kd: f32,
    command_watchdog_periods: Option<u32>,
    task_block_faults: u64,
    injected: Option<String>,
    injected_at: Option<u64>,
}

fn sim_server(o: &ShmServer) -> Result<()> {
    let start = g1_sim::RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING);
    let mut hal = app::SimRobot::new(o.scene, &start)?;
    let mut end = ShmRobot::open(o.link, std::time::Duration::from_secs_f64(o.idle_timeout_s))?;
    let mode = if o.realtime {
        "real time, 30 Hz"
    } else {
        "lockstep"
    };
    println!("sim-server: `{}` on link `{}` ({mode})", o.task, o.link);
    let mut hooks = ServerHooks {
        dim: g1_model::contract::Layout::new(o.task).task_dim(),
        stop: runtime::robot::signal_flag(),
        task_block_faults: 0,
        inject: o.inject,
        injected_at: None,
        frozen: None,
        gantry: (o.gantry_until_s > 0.0).then(|| {
            (
                (o.gantry_until_s / g1_model::CONTROL_DT_S).round() as u64,
                start,
            )
        }),
        periods_run: 0,
    };
    let opts = ServeOptions {
        damping_kd: runtime::deploy::DeployConfig::default().damping_kd,
        command_watchdog_periods: o.command_watchdog_periods,
    };
    let idle = std::time::Duration::from_secs_f64(o.idle_timeout_s);
    let served: ServeStats = if o.realtime {
        hal::shm::serve_realtime_with(
            &mut hal,
            &mut end,
            &mut hooks,
            std::time::Duration::from_secs_f64(g1_model::CONTROL_DT_S),
            idle,
            &opts,
        )
    } else {
        hal::shm::serve_lockstep_with(
            &mut hal,
            &mut end,
            &mut hooks,
            idle,
            u64::MAX,
            opts.damping_kd,
        )
    }
    .map_err(|e| anyhow::anyhow!("sim-server: {e}"))?;
    let g = served.guard;
    println!(
        "sim-server: served {} periods ({mode}): {} commands applied, {} non-finite refused (damped), {} watchdog trips ({} periods damped), {} task-block faults",
        served.periods,
        g.applied,
        g.non_finite,
        g.watchdog_trips,
        g.watchdog_damped_periods,
        hooks.task_block_faults
    );
    if let Some(path) = o.stats {
        let stats = ShmServerStats {
            mode: if o.realtime { "realtime" } else { "lockstep" },
            periods: served.periods,
            guard: g,
            damping_kd: opts.damping_kd,
            command_watchdog_periods: o.realtime.then_some(opts.command_watchdog_periods),
            task_block_faults: hooks.task_block_faults,
            injected: o.inject.map(|i| i.describe()),
            injected_at: hooks.injected_at,
        };
        std::fs::write(path, serde_json::to_string_pretty(&stats)? + "\n")
            .with_context(|| format!("write {}", path.display()))?;
    }
    Ok(())
}
