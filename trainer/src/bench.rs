//! `trainer bench-sim`: how fast the G1 simulates, raw and batched, beside the Python peer.
//!
//! Workload everywhere: the G1 on the flat floor from the default standing pose, reset every
//! 10 s of simulated time. "held" keeps the controls fixed at the first PD torques (pure
//! `mj_step`); "PD" re-evaluates the motor PD before every physics step, which is what training
//! and the runtime do. The Python peer runs the same MJCF with the `mujoco` package (same
//! MuJoCo 4.0.1) in a plain loop, the PD in NumPy.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use g1_model::mjcf::{RobotOptions, Scene};
use g1_sim::{BatchSim, G1Sim, RobotState};

/// Benchmark options.
#[derive(clap::Args)]
pub struct Args {
    /// Python interpreter with `mujoco==4.0.1` and numpy for the peer (`cargo xtask bench` makes
    /// one); without it the peer rows are skipped and say so.
    #[arg(long)]
    python: Option<PathBuf>,
    /// Wall seconds per measurement.
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    seconds: f64,
    /// Batch sizes.
    #[arg(long, value_delimiter = ',', default_value = "64,512")]
    worlds: Vec<usize>,
    /// Thread counts.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<usize>,
    /// Physics candidates for the speed-and-fidelity table, `;`-separated (each a preset name
    /// or `key=value,…` overrides of the reference: see `g1_model::mjcf::Physics::parse`).
    #[arg(long, default_value = "reference;training")]
    physics: String,
    /// Reference for the candidates' training workload and replay (default: the synthetic
    /// crouch, 4 s).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Task scene of that reference.
    #[arg(long, default_value = "flat")]
    task: g1_model::mjcf::Task,
    /// Worlds and threads of the candidates' table and the rollout peer.
    #[arg(long, default_value_t = 64, value_parser = g1_model::flags::positive_usize)]
    candidate_worlds: usize,
    /// Threads of the candidates' table and the rollout peer.
    #[arg(long, default_value_t = 2, value_parser = g1_model::flags::positive_usize)]
    candidate_threads: usize,
    /// Only the candidates' table and the rollout peer.
    #[arg(long)]
    physics_only: bool,
}

const EPISODE_PHYSICS_STEPS: usize = 2400;

const PEER: &str = r#"
import sys, time, json
import numpy as np
import mujoco
xml, seconds, mode, key_name, kp, kd = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4], np.array(json.loads(sys.argv[5])), np.array(json.loads(sys.argv[6]))
m = mujoco.MjModel.from_xml_path(xml)
d = mujoco.MjData(m)
key = m.key(key_name).id
q0 = m.key_qpos[key][7:36].copy()
lim = m.actuator_ctrlrange[:, 1].copy()
def pd():
    return np.clip(kp * (q0 - d.qpos[7:36]) - kd * d.qvel[6:35], -lim, lim)
def reset():
    mujoco.mj_resetDataKeyframe(m, d, key)
    mujoco.mj_forward(m, d)
    d.ctrl[:] = pd()
reset()
steps = 0
t0 = time.perf_counter()
while True:
    for _ in range(2400):
        if mode == "pd":
            d.ctrl[:] = pd()
        mujoco.mj_step(m, d)
    steps += 2400
    reset()
    if time.perf_counter() - t0 > seconds:
        break
print(json.dumps({"steps_per_s": steps / (time.perf_counter() - t0), "version": mujoco.__version__}))
"#;

struct Row {
    case: String,
    threads: usize,
    worlds: usize,
    env_steps_per_s: Option<f64>,
    physics_steps_per_s: f64,
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Raw single-thread stepping of one world. Returns physics steps per second.
fn raw(sim: &G1Sim, state: &RobotState, with_pd: bool, seconds: f64) -> Result<f64> {
    let mut world = sim.world(state)?;
    let cmd = g1_model::motor::stand_hold(&state.q_rad);
    let start = Instant::now();
    let mut steps = 0usize;
    loop {
        world.reset(state)?;
        world.set_command(&cmd);
        // One PD evaluation fixes the held torques (also the first step of the PD run).
        world.step(1)?;
        if with_pd {
            world.step(EPISODE_PHYSICS_STEPS - 1)?;
        } else {
            world.data_mut().step_n(EPISODE_PHYSICS_STEPS - 1)?;
        }
        steps += EPISODE_PHYSICS_STEPS;
        if start.elapsed().as_secs_f64() > seconds {
            break;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// Batched stepping: env steps (8 physics steps each) per second across all worlds.
fn batched(
    sim: &G1Sim,
    state: &RobotState,
    worlds: usize,
    threads: usize,
    seconds: f64,
) -> Result<f64> {
    let mut batch = BatchSim::new(sim, worlds, threads, state)?;
    let cmd = g1_model::motor::stand_hold(&state.q_rad);
    let episode = EPISODE_PHYSICS_STEPS / g1_model::DECIMATION;
    let start = Instant::now();
    let mut env_steps = 0usize;
    loop {
        for i in 0..worlds {
            batch.reset(i, state)?;
        }
        for w in batch.worlds_mut() {
            w.set_command(&cmd);
        }
        for _ in 0..episode {
            batch.step_control()?;
        }
        env_steps += episode * worlds;
        if start.elapsed().as_secs_f64() > seconds {
            break;
        }
    }
    Ok(env_steps as f64 / start.elapsed().as_secs_f64())
}

/// Run a Python peer script with arguments; its standard output, or its standard error as the
/// failure.
pub fn run_python(python: &std::path::Path, script: &str, args: &[String]) -> Result<String> {
    let out = Command::new(python)
        .args(["-c", script])
        .args(args)
        .output()
        .with_context(|| format!("start {}", python.display()))?;
    if !out.status.success() {
        bail!(
            "peer failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn peer(python: &std::path::Path, xml: &std::path::Path, mode: &str, seconds: f64) -> Result<f64> {
    let cmd = g1_model::motor::stand_hold(&g1_model::pose::DEFAULT_STANDING.q_rad);
    let kp: Vec<f64> = cmd.iter().map(|c| c.kp).collect();
    let kd: Vec<f64> = cmd.iter().map(|c| c.kd).collect();
    let fmt = |v: &[f64]| {
        format!(
            "[{}]",
            v.iter()
                .map(|x| format!("{x:?}"))
                .collect::<Vec<_>>()
                .join(",")
        )
    };
    let text = run_python(
        python,
        PEER,
        &[
            xml.display().to_string(),
            seconds.to_string(),
            mode.into(),
            g1_model::pose::DEFAULT_STANDING.name.into(),
            fmt(&kp),
            fmt(&kd),
        ],
    )?;
    let rate = text
        .split("\"steps_per_s\":")
        .nth(1)
        .and_then(|s| s.split([',', '}']).next())
        .and_then(|s| s.trim().parse::<f64>().ok())
        .with_context(|| format!("unexpected peer output: {text}"))?;
    Ok(rate)
}

/// Run the benchmark and print the table.
pub fn run(args: &Args) -> Result<()> {
    let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::default())?;
    let state = RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING);
    let dir = std::env::temp_dir().join(format!("tracc-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let xml = dir.join("g1_flat.xml");
    std::fs::write(&xml, Scene::Flat.to_mjcf(&RobotOptions::default()))?;

    println!(
        "tracc bench-sim: G1 flat scene, physics {} Hz, env step = {} physics steps",
        (1.0 / g1_model::PHYSICS_DT_S).round(),
        g1_model::DECIMATION
    );
    println!(
        "machine: {} ({} cores visible), {} s per measurement\n",
        cpu_name(),
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        args.seconds
    );

    let candidates = args
        .physics
        .split(';')
        .map(|p| g1_model::mjcf::Physics::parse(p.trim()).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let reference = match &args.reference {
        Some(p) => trainer::train::read_reference(p)?,
        None => motion::synthetic::crouch(4.0, 0.15, 30.0)?,
    };
    let w = crate::bench_physics::Workload {
        worlds: args.candidate_worlds,
        threads: args.candidate_threads,
        seconds: args.seconds,
    };
    crate::bench_physics::candidates(&candidates, &Scene::default_for(args.task), &reference, &w)?;
    crate::bench_physics::rollout_peer(args.python.as_deref(), &candidates, &w, &dir)?;
    if args.physics_only {
        let _ = std::fs::remove_dir_all(&dir);
        return Ok(());
    }
    println!();

    let mut rows = Vec::new();
    let raw_held = raw(&sim, &state, false, args.seconds)?;
    rows.push(Row {
        case: "Rust raw mj_step, ctrl held".into(),
        threads: 1,
        worlds: 1,
        env_steps_per_s: None,
        physics_steps_per_s: raw_held,
    });
    let raw_pd = raw(&sim, &state, true, args.seconds)?;
    rows.push(Row {
        case: "Rust raw mj_step + motor PD".into(),
        threads: 1,
        worlds: 1,
        env_steps_per_s: None,
        physics_steps_per_s: raw_pd,
    });
    let mut peer_note = None;
    match &args.python {
        Some(py) => {
            for (mode, label) in [
                ("held", "Python mujoco, ctrl held"),
                ("pd", "Python mujoco + NumPy PD"),
            ] {
                match peer(py, &xml, mode, args.seconds) {
                    Ok(rate) => rows.push(Row {
                        case: label.into(),
                        threads: 1,
                        worlds: 1,
                        env_steps_per_s: None,
                        physics_steps_per_s: rate,
                    }),
                    Err(e) => peer_note = Some(format!("Python peer unavailable: {e:#}")),
                }
            }
        }
        None => {
            peer_note =
                Some("Python peer skipped: no --python given (run `cargo xtask bench`)".into())
        }
    }
    for &n in &args.worlds {
        for &t in &args.threads {
            let env = batched(&sim, &state, n, t, args.seconds)?;
            rows.push(Row {
                case: "Rust BatchSim + motor PD".into(),
                threads: t,
                worlds: n,
                env_steps_per_s: Some(env),
                physics_steps_per_s: env * g1_model::DECIMATION as f64,
            });
        }
    }

    println!("| case | threads | worlds | env-steps/s | physics steps/s | vs raw+PD × threads |");
    println!("|---|---:|---:|---:|---:|---:|");
    for r in &rows {
        let env = r
            .env_steps_per_s
            .map(|e| format!("{e:.0}"))
            .unwrap_or_else(|| "–".into());
        let ratio = r.physics_steps_per_s / (raw_pd * r.threads as f64);
        println!(
            "| {} | {} | {} | {} | {:.0} | {:.2} |",
            r.case, r.threads, r.worlds, env, r.physics_steps_per_s, ratio
        );
    }
    if let Some(note) = peer_note {
        println!("\n{note}");
    }
    println!(
        "\nThe last column is the batching efficiency: batched physics rate / (raw single-world rate × threads); 1.00 = no overhead."
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
