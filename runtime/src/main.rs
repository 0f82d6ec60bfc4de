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
        }) => {
            let spec = spec_of(spec.as_deref())?;
            let (task, scene) = app::task_and_scene(task, spec.as_ref())?;
            sim_server(task, &scene, &link, idle_timeout, realtime)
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
