//! `trainer track --dry-run`: check a stage's configuration and project its cost on this
//! machine from measured parts, without training.
//!
//! Measured: the memory of the worlds (resident-set growth while a share of them is built,
//! scaled to all), the environment step on the training workload (random actions, so worlds
//! stumble and reset as early training does) at the configured threads, one batched forward
//! pass over all worlds, and one minibatch of the PPO update (forward, backward, gradient clip,
//! Adam) at the configured minibatch size. Projected: one iteration = rollout steps × (env
//! step plus forward) plus epochs × minibatches × minibatch step; memory = worlds, rollout
//! buffers, network with Adam moments and the measured activation growth.

use std::time::Instant;

use anyhow::{Context, Result};
use g1_model::contract::ACTION_DIM;
use tch::Tensor;
use trainer::env::TrackingEnv;
use trainer::policy::Policy;
use trainer::train::{self, Adam, Batch, TrainConfig, UpdateScope};

/// Timed update minibatches (after one warm-up) whose median the projection uses.
const MINIBATCH_REPEATS: usize = 5;

/// Resident set size of this process, bytes.
fn rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| {
            s.split_whitespace()
                .nth(1)
                .and_then(|p| p.parse::<u64>().ok())
        })
        .map_or(0, |pages| pages * 4096)
}

fn gib(b: f64) -> String {
    format!("{:.2} GiB", b / (1u64 << 30) as f64)
}

/// Deterministic standard-normal values (the trainer's own noise stream).
fn fill(v: &mut [f32], seed: u64) {
    use rand::SeedableRng;
    train::standard_normal(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed), v);
}

/// Run the dry run for `cfg` on `reference`; returns the projected seconds per iteration.
pub fn run(cfg: &TrainConfig, reference: &motion::Reference) -> Result<f64> {
    cfg.ppo.validate().context("ppo")?;
    cfg.tracking
        .validate(reference.duration_s())
        .map_err(anyhow::Error::msg)?;
    let device = cfg.device.tch()?;
    let n = cfg.n_envs;
    let sample = n.min(512);
    let total = n * cfg.rollout_steps;
    let minibatch = total / cfg.ppo.minibatches.max(1);
    println!(
        "dry run of {:?} / {:?}: {} worlds × {} steps = {} samples per iteration, {} epochs × {} minibatches of {}, {} iterations; physics {}; {} physics threads, {} torch threads, network on {:?}",
        cfg.stage,
        cfg.preset,
        n,
        cfg.rollout_steps,
        total,
        cfg.ppo.epochs,
        cfg.ppo.minibatches,
        minibatch,
        cfg.iterations,
        cfg.tracking.physics.settings(),
        cfg.threads,
        cfg.torch_threads,
        device
    );
    tch::set_num_threads(cfg.torch_threads.max(1) as i32);
    let mut policy = Policy::new(cfg.policy.clone(), cfg.seed as i64)?;
    policy.set_device(device);
    let params: i64 = policy
        .vs
        .variables()
        .values()
        .map(Tensor::numel)
        .map(|x| x as i64)
        .sum();
    println!(
        "  network: {params} parameters, {} observations",
        cfg.policy.obs_dim()
    );

    // Worlds: memory and the environment step.
    let before = rss_bytes();
    let mut env = TrackingEnv::with_scene(
        &cfg.scene()?,
        reference.clone(),
        cfg.tracking,
        cfg.reward_candidate()?,
        sample,
        cfg.threads,
        cfg.seed,
    )?;
    let per_world = (rss_bytes().saturating_sub(before)) as f64 / sample as f64;
    let mut actions = vec![0f32; sample * ACTION_DIM];
    env.step(&actions)?;
    let steps = 20;
    let t0 = Instant::now();
    for k in 0..steps {
        fill(&mut actions, k as u64);
        env.step(&actions)?;
    }
    let env_step_s = t0.elapsed().as_secs_f64() / steps as f64 * n as f64 / sample as f64;
    drop(env);

    // One batched forward pass over all worlds.
    let d = cfg.policy.obs_dim();
    let mut obs = vec![0f32; n * d];
    fill(&mut obs, 7);
    let obs_t = Tensor::from_slice(&obs)
        .view([n as i64, d as i64])
        .to_device(device);
    let cd = cfg.policy.critic_extra_dim;
    let mut extra = vec![0f32; n * cd];
    fill(&mut extra, 8);
    let extra_t = (cd > 0).then(|| {
        Tensor::from_slice(&extra)
            .view([n as i64, cd as i64])
            .to_device(device)
    });
    let _ = tch::no_grad(|| {
        (
            policy.actor_mean(&obs_t),
            policy.value(&obs_t, extra_t.as_ref()),
        )
    });
    let t0 = Instant::now();
    let reps = 3;
    for _ in 0..reps {
        let (m, v) = tch::no_grad(|| {
            (
                policy.actor_mean(&obs_t),
                policy.value(&obs_t, extra_t.as_ref()),
            )
        });
        let v = v?;
        let _ = (
            Vec::<f32>::try_from(m.flatten(0, -1).to_device(tch::Device::Cpu))?,
            v,
        );
    }
    let forward_s = t0.elapsed().as_secs_f64() / reps as f64;

    // One minibatch of the update.
    let before_update = rss_bytes();
    let mut o = vec![0f32; minibatch * d];
    fill(&mut o, 11);
    let mut act = vec![0f32; minibatch * ACTION_DIM];
    fill(&mut act, 12);
    let mut r = vec![0f32; minibatch];
    fill(&mut r, 13);
    let logp = vec![-30.0f32; minibatch];
    let mut crit = vec![0f32; minibatch * cd];
    fill(&mut crit, 14);
    let batch = Batch {
        obs: &o,
        critic: &crit,
        actions: &act,
        logp: &logp,
        values: &r,
        advantages: &r,
        returns: &r,
    };
    let one = trainer::ppo::PpoConfig {
        epochs: 1,
        minibatches: 1,
        ..cfg.ppo
    };
    let mut adam = Adam::new(&policy);
    train::ppo_update(
        &policy,
        &mut adam,
        &batch,
        &one,
        1,
        cfg.ppo.learning_rate,
        UpdateScope::All,
    )?;
    let activations = rss_bytes().saturating_sub(before_update) as f64;
    // The median of several timed minibatches after the warm-up: one timing is at the mercy of
    // whatever else the machine does in that second (two earlier dry runs of the same update
    // read 1.58 s and 9.44 s), and the spread is printed beside it.
    let mut times: Vec<f64> = (0..MINIBATCH_REPEATS)
        .map(|k| {
            let t0 = Instant::now();
            train::ppo_update(
                &policy,
                &mut adam,
                &batch,
                &one,
                2 + k as u64,
                cfg.ppo.learning_rate,
                UpdateScope::All,
            )
            .map(|_| t0.elapsed().as_secs_f64())
        })
        .collect::<std::result::Result<_, _>>()?;
    times.sort_by(f64::total_cmp);
    let minibatch_s = times[times.len() / 2];
    let (fastest_s, slowest_s) = (times[0], times[times.len() - 1]);

    let rollout_s = cfg.rollout_steps as f64 * (env_step_s + forward_s);
    let update_s = (cfg.ppo.epochs * cfg.ppo.minibatches) as f64 * minibatch_s;
    let iteration_s = rollout_s + update_s;
    let buffers = (total * (d + 2 * ACTION_DIM + 6)) as f64 * 4.0;
    let network = params as f64 * 4.0 * 4.0; // weights, gradients, two Adam moments
    let worlds = per_world * n as f64;
    println!("  measured on this machine:");
    println!(
        "    worlds       {:.2} MiB per world ({} for {n})",
        per_world / (1u64 << 20) as f64,
        gib(worlds)
    );
    println!(
        "    env step     {:.3} s for {n} worlds (measured on {sample}, scaled)",
        env_step_s
    );
    println!("    forward      {:.3} s for {n} observations", forward_s);
    println!(
        "    minibatch    {:.3} s for {minibatch} samples (forward, backward, clip, Adam; median of {MINIBATCH_REPEATS}, {:.3}–{:.3} s)",
        minibatch_s, fastest_s, slowest_s
    );
    println!("  projected:");
    println!(
        "    iteration    {:.1} s = rollout {:.1} s ({} × (env step + forward)) + update {:.1} s ({} minibatches); {:.0} env steps/s",
        iteration_s,
        rollout_s,
        cfg.rollout_steps,
        update_s,
        cfg.ppo.epochs * cfg.ppo.minibatches,
        total as f64 / iteration_s
    );
    println!(
        "    stage        {:.1} h for {} iterations ({:.2e} env steps)",
        iteration_s * cfg.iterations as f64 / 3600.0,
        cfg.iterations,
        (total * cfg.iterations) as f64
    );
    println!(
        "    memory       {} = worlds {} + rollout buffers {} + network and Adam {} + update activations {}",
        gib(worlds + buffers + network + activations),
        gib(worlds),
        gib(buffers),
        gib(network),
        gib(activations)
    );
    Ok(iteration_s)
}
