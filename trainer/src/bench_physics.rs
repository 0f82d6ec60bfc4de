//! `trainer bench-sim --physics A;B;…`: each physics candidate's cost per env step on the
//! training workload and its fidelity against [`Physics::REFERENCE`], and the `mujoco.rollout`
//! peer on the same model.
//!
//! - **Speed** is measured on the training workload, not a quiet stand: the tracking
//!   environment (reference-state init over the whole reference, its terminations and resets,
//!   the task layer) driven by seeded Gaussian actions of standard deviation 1 (the untrained
//!   policy's), so the worlds stumble, fall, collide and restart as early training does.
//! - **Fidelity** (a) open-loop replay: the reference's joint angles as PD targets from its
//!   first frame; the pelvis and joint trajectories are compared with the reference physics
//!   over the first 0.5 s and 1.0 s. The comparison's floor is the reference physics against
//!   itself started 1 µrad away: a candidate at that floor is as close as chaos allows.
//!   (b) the stand: the support-chain-stiff PD hold of the demo for 10 s (explicit motor PD
//!   only: position servos hold the convention gains, on which no bare PD stands).
//! - **Peer**: MuJoCo's own multithreaded C++ rollout on the candidate's model with position
//!   actuators (the same convention gains), the same worlds, threads and joint targets, against
//!   [`BatchSim`] on the same model in the same run.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use g1_model::mjcf::{Actuation, Physics, RobotOptions, Scene};
use g1_model::{NUM_JOINTS, motor};
use g1_sim::{BatchSim, G1Sim, RobotState};
use motion::Reference;
use rand::SeedableRng;
use trainer::env::{TrackingConfig, TrackingEnv, reset_state};

/// Worlds and threads of the speed rows.
pub struct Workload {
    /// Worlds.
    pub worlds: usize,
    /// Threads.
    pub threads: usize,
    /// Wall seconds per measurement.
    pub seconds: f64,
}

/// Env steps per second of the tracking environment under `physics` with random actions.
fn training_rate(
    physics: Physics,
    scene: &Scene,
    reference: &Reference,
    w: &Workload,
) -> Result<(f64, f64)> {
    let cfg = TrackingConfig {
        physics,
        ..TrackingConfig::default()
    };
    let mut env =
        TrackingEnv::with_scene(scene, reference.clone(), cfg, None, w.worlds, w.threads, 7)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut actions = vec![0f32; w.worlds * g1_model::contract::ACTION_DIM];
    let mut steps = 0usize;
    let mut episodes = 0usize;
    // One warm-up step (first contacts, caches).
    env.step(&actions)?;
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < w.seconds {
        trainer::train::standard_normal(&mut rng, &mut actions);
        let out = env.step(&actions)?;
        episodes += out.episodes.len();
        steps += w.worlds;
    }
    let secs = start.elapsed().as_secs_f64();
    Ok((steps as f64 / secs, steps as f64 / episodes.max(1) as f64))
}

/// Pelvis positions and joint angles after each control step of an open-loop replay.
fn replay(
    physics: Physics,
    scene: &Scene,
    reference: &Reference,
    duration_s: f64,
    perturb_rad: f64,
) -> Result<Vec<([f64; 3], [f64; NUM_JOINTS])>> {
    let sim = G1Sim::from_scene(scene, &RobotOptions::with_physics(physics))?;
    let mut state = reset_state(reference, 0.0);
    for (i, q) in state.q_rad.iter_mut().enumerate() {
        *q += perturb_rad * (i as f64 + 1.0).sin();
    }
    let mut world = sim.world(&state)?;
    let steps = (duration_s / g1_model::CONTROL_DT_S).round() as usize;
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * g1_model::CONTROL_DT_S;
        world.set_command(&motor::hold(&reference.sample(t).q_rad));
        world.step_control_observed(&mut ())?;
        let s = world.state();
        out.push((s.pelvis_in_world_m, s.q_rad));
    }
    Ok(out)
}

/// Max pelvis distance (mm) and max joint RMS difference (mrad) over the first `n` steps.
fn divergence(
    a: &[([f64; 3], [f64; NUM_JOINTS])],
    b: &[([f64; 3], [f64; NUM_JOINTS])],
    n: usize,
) -> (f64, f64) {
    let mut pelvis: f64 = 0.0;
    let mut joints: f64 = 0.0;
    for ((pa, qa), (pb, qb)) in a.iter().zip(b).take(n) {
        let d = (0..3).map(|k| (pa[k] - pb[k]).powi(2)).sum::<f64>().sqrt();
        let rms = (qa.iter().zip(qb).map(|(x, y)| (x - y).powi(2)).sum::<f64>()
            / NUM_JOINTS as f64)
            .sqrt();
        pelvis = pelvis.max(d * 1e3);
        joints = joints.max(rms * 1e3);
    }
    (pelvis, joints)
}

/// The demo's stand (10 s): max pelvis height deviation (mm), min uprightness, sole contacts.
fn stand(physics: Physics) -> Result<Option<(f64, f64, usize)>> {
    if physics.actuation == Actuation::Position {
        return Ok(None);
    }
    let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::with_physics(physics))?;
    let state = RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING);
    let mut world = sim.world(&state)?;
    let r = g1_sim::stand_trial(
        &mut world,
        &state,
        &motor::stand_hold(&state.q_rad),
        10.0,
        |_, _| {},
    )?;
    Ok(Some((
        r.max_height_deviation_m * 1e3,
        r.min_uprightness,
        r.sole_contacts_at_end,
    )))
}

/// Print the candidates' table.
pub fn candidates(
    candidates: &[Physics],
    scene: &Scene,
    reference: &Reference,
    w: &Workload,
) -> Result<()> {
    println!(
        "physics candidates: training workload = tracking env on `{}` ({:.1} s), {} worlds, {} threads, random actions (σ = 1), {} s each",
        reference.source,
        reference.duration_s(),
        w.worlds,
        w.threads,
        w.seconds
    );
    let horizon_s = 1.0_f64.min(reference.duration_s());
    let base = replay(Physics::REFERENCE, scene, reference, horizon_s, 0.0)?;
    let floor = replay(Physics::REFERENCE, scene, reference, horizon_s, 1e-6)?;
    let half = (0.5 / g1_model::CONTROL_DT_S).round() as usize;
    let full = base.len();
    let (f5, _) = divergence(&base, &floor, half);
    let (f10, fq10) = divergence(&base, &floor, full);
    println!(
        "open-loop replay floor (reference physics vs itself started 1 µrad away): pelvis {f5:.2} mm at 0.5 s, {f10:.2} mm / joints {fq10:.2} mrad RMS at 1.0 s\n"
    );
    println!(
        "| physics | env-steps/s | vs reference | steps/episode | replay pelvis Δ 0.5 s / 1.0 s (mm) | replay joints Δ 1.0 s (mrad RMS) | stand: max Δz (mm), min upright, sole contacts |"
    );
    println!("|---|---:|---:|---:|---:|---:|---|");
    let mut reference_rate = None;
    for &p in candidates {
        let (rate, per_episode) = training_rate(p, scene, reference, w)?;
        let reference_rate = *reference_rate.get_or_insert(if p == Physics::REFERENCE {
            rate
        } else {
            training_rate(Physics::REFERENCE, scene, reference, w)?.0
        });
        let run = replay(p, scene, reference, horizon_s, 0.0)?;
        let (d5, _) = divergence(&base, &run, half);
        let (d10, q10) = divergence(&base, &run, full);
        let stand = match stand(p)? {
            Some((dz, up, c)) => format!("{dz:.1}, {up:.4}, {c}"),
            None => "n/a (servos hold the convention gains only)".into(),
        };
        let label = match p.name() {
            n if n == p.settings() => format!("`{n}`"),
            n => format!("{n} `{}`", p.settings()),
        };
        println!(
            "| {label} | {rate:.0} | {:.2}× | {per_episode:.1} | {d5:.1} / {d10:.1} | {q10:.1} | {stand} |",
            rate / reference_rate
        );
    }
    println!(
        "\nsteps/episode: env steps per finished episode (the workload's fall-and-reset rhythm; similar values mean similar work)."
    );
    Ok(())
}

const ROLLOUT_PEER: &str = r#"
import sys, time, json
import numpy as np
import mujoco
from mujoco import rollout
xml, seconds, threads, worlds, nstep, key_name = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), sys.argv[6]
m = mujoco.MjModel.from_xml_path(xml)
key = m.key(key_name).id
spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
d = mujoco.MjData(m)
states = []
for i in range(worlds):
    mujoco.mj_resetDataKeyframe(m, d, key)
    for j in range(29):
        d.qpos[7 + j] += 0.02 * np.sin(i * 29 + j)
    mujoco.mj_forward(m, d)
    s = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, s, spec)
    states.append(s)
initial = np.stack(states)
control = np.tile(m.key_qpos[key][7:36], (worlds, 1, 1))
datas = [mujoco.MjData(m) for _ in range(threads)]
steps = 0
with rollout.Rollout(nthread=threads) as r:
    state, sens = r.rollout(m, datas, initial, control, nstep=nstep)
    t0 = time.perf_counter()
    while True:
        r.rollout(m, datas, initial, control, nstep=nstep, state=state, sensordata=sens)
        steps += worlds * nstep
        if time.perf_counter() - t0 > seconds:
            break
print(json.dumps({"steps_per_s": steps / (time.perf_counter() - t0), "version": mujoco.__version__}))
"#;

/// The same stumbling workload on [`BatchSim`]: every world from the home pose plus the peer's
/// joint offsets, the convention-gain PD holding the home pose, `nstep` physics steps per
/// episode. Physics steps per second.
fn batch_rate(
    sim: &G1Sim,
    worlds: usize,
    threads: usize,
    nstep: usize,
    seconds: f64,
) -> Result<f64> {
    let home = RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING);
    let starts: Vec<RobotState> = (0..worlds)
        .map(|i| {
            let mut s = home;
            for (j, q) in s.q_rad.iter_mut().enumerate() {
                *q += 0.02 * ((i * 29 + j) as f64).sin();
            }
            s
        })
        .collect();
    let mut batch = BatchSim::new(sim, worlds, threads, &home)?;
    let cmd = motor::hold(&home.q_rad);
    let start = Instant::now();
    let mut steps = 0usize;
    loop {
        for (i, s) in starts.iter().enumerate() {
            batch.reset(i, s)?;
        }
        for w in batch.worlds_mut() {
            w.set_command(&cmd);
        }
        batch.step(nstep)?;
        steps += worlds * nstep;
        if start.elapsed().as_secs_f64() > seconds {
            break;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// Print the `mujoco.rollout` peer beside [`BatchSim`] for each physics (as position servos).
pub fn rollout_peer(
    python: Option<&Path>,
    physics: &[Physics],
    w: &Workload,
    dir: &Path,
) -> Result<()> {
    println!(
        "\nmujoco.rollout peer: flat scene, position servos with the convention gains holding the home pose (the robot sags and stumbles), {} worlds, {} threads, 10 s episodes",
        w.worlds, w.threads
    );
    println!(
        "| physics | ours: BatchSim physics steps/s | peer: mujoco.rollout physics steps/s | ours / peer |"
    );
    println!("|---|---:|---:|---:|");
    for &p0 in physics {
        let p = Physics {
            actuation: Actuation::Position,
            ..p0
        };
        let xml = dir.join(format!("g1_flat_{}.xml", p.rate_hz()));
        std::fs::write(&xml, Scene::Flat.to_mjcf(&RobotOptions::with_physics(p)))?;
        let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::with_physics(p))?;
        let nstep = 10 * p.rate_hz() as usize;
        let ours = batch_rate(&sim, w.worlds, w.threads, nstep, w.seconds)?;
        let peer = match python {
            None => Err(anyhow::anyhow!(
                "no --python given (run `cargo xtask bench`)"
            )),
            Some(py) => crate::bench::run_python(
                py,
                ROLLOUT_PEER,
                &[
                    xml.display().to_string(),
                    w.seconds.to_string(),
                    w.threads.to_string(),
                    w.worlds.to_string(),
                    nstep.to_string(),
                    g1_model::pose::DEFAULT_STANDING.name.into(),
                ],
            )
            .and_then(|text| {
                text.split("\"steps_per_s\":")
                    .nth(1)
                    .and_then(|s| s.split([',', '}']).next())
                    .and_then(|s| s.trim().parse::<f64>().ok())
                    .with_context(|| format!("unexpected peer output: {text}"))
            }),
        };
        match peer {
            Ok(peer) => println!(
                "| `{}` | {ours:.0} | {peer:.0} | {:.2} |",
                p.settings(),
                ours / peer
            ),
            Err(e) => println!("| `{}` | {ours:.0} | skipped: {e:#} | – |", p.settings()),
        }
    }
    Ok(())
}
