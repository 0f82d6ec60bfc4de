//! Determinism: thread-count independence of the batched simulation and exact state restore.

use g1_model::mjcf::{RobotOptions, Scene, Task};
use g1_model::motor::{MotorCommand, hold};
use g1_model::pose::DEFAULT_STANDING;
use g1_model::{JOINTS, NUM_JOINTS};
use g1_sim::{BatchSim, G1Sim, ResetNoise, RobotState, world_rng};
use mujoco::StateSpec;
use rand::Rng;

/// Random joint targets around the standing pose, per world, from the world's own stream.
fn random_commands(seed: u64, world: usize) -> [MotorCommand; NUM_JOINTS] {
    let mut rng = world_rng(seed, world);
    let mut q = DEFAULT_STANDING.q_rad;
    for (k, spec) in JOINTS.iter().enumerate() {
        q[k] = spec.clamp_q(q[k] + 0.3 * rng.random_range(-1.0..=1.0));
    }
    hold(&q)
}

/// The bits of a world's state vectors, in order.
fn bits(vectors: &[&[f64]]) -> Vec<u64> {
    vectors
        .iter()
        .flat_map(|v| v.iter().map(|x| x.to_bits()))
        .collect()
}

fn run(threads: usize) -> Vec<u64> {
    let sim = G1Sim::from_scene(
        &Scene::default_for(Task::Football),
        &RobotOptions::default(),
    )
    .expect("scene");
    let state = RobotState::at_rest(&DEFAULT_STANDING);
    let mut batch = BatchSim::new(&sim, 6, threads, &state).expect("batch");
    batch
        .reset_all_with_noise(
            &state,
            ResetNoise {
                q_rad: 0.05,
                dq_rad_s: 0.2,
            },
            1234,
        )
        .expect("reset");
    for (i, w) in batch.worlds_mut().iter_mut().enumerate() {
        w.set_command(&random_commands(99, i));
    }
    // 1,000 physics steps, commands changed every control period.
    for k in 0..125 {
        batch.step_control().expect("step");
        for (i, w) in batch.worlds_mut().iter_mut().enumerate() {
            w.set_command(&random_commands(1000 + k, i));
        }
    }
    let mut out = Vec::new();
    for w in batch.worlds() {
        let d = w.data();
        out.extend(bits(&[d.qpos(), d.qvel(), d.ctrl()]));
    }
    out
}

#[test]
fn one_and_two_threads_give_bit_identical_states_after_1000_steps() {
    let one = run(1);
    let two = run(2);
    assert_eq!(one.len(), 6 * (43 + 41 + 29));
    assert_eq!(one, two);
    // And the worlds really differ from each other (the test would be vacuous otherwise).
    assert_ne!(one[..43], one[113..113 + 43]);
}

#[test]
fn save_and_restore_reproduces_the_next_100_steps_exactly() {
    let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::default()).expect("scene");
    let state = RobotState::at_rest(&DEFAULT_STANDING);
    let mut w = sim.world(&state).expect("world");
    w.set_command(&random_commands(5, 0));
    w.step(37).expect("warm up");
    let saved = w.data().get_state(StateSpec::INTEGRATION).expect("save");
    let saved_cmd = *w.command();
    let record = |w: &mut g1_sim::World| -> Vec<u64> {
        let mut out = Vec::new();
        for _ in 0..100 {
            w.step(1).expect("step");
            let d = w.data();
            out.extend(bits(&[d.qpos(), d.qvel(), d.qacc()]));
        }
        out
    };
    let first = record(&mut w);
    w.data_mut()
        .set_state(StateSpec::INTEGRATION, &saved)
        .expect("restore");
    w.set_command(&saved_cmd);
    assert_eq!(record(&mut w), first);
}
