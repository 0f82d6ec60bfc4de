//! The exported ONNX policy under ONNX Runtime against the `tch` forward pass, on freshly
//! initialised weights (no trained policy exists yet), and the loader's refusals.

use g1_model::contract::{self, Layout, ReferenceClock, ReferenceTargets};
use g1_model::mjcf::{RobotOptions, Scene, Task};
use g1_model::pose::DEFAULT_STANDING;
use g1_model::{LEFT_FOOT, LEFT_PALM, NUM_JOINTS, RIGHT_FOOT, RIGHT_PALM};
use g1_sim::{G1Sim, RobotState, world_rng};
use policy_export::{OnnxPolicy, PolicyConfig, SessionOptions, onnx};
use rand::Rng;
use tch::{Kind, Tensor};
use trainer::policy::Policy;

const TASK: Task = Task::Football;
const TOL: f32 = 1e-5;

/// A freshly initialised paper-size policy with a non-trivial normaliser (so the baked
/// normaliser is exercised, clipping included).
fn fresh_policy(seed: i64) -> Policy {
    let mut p = Policy::new(PolicyConfig::paper(TASK), seed).expect("policy");
    let mut rng = world_rng(seed as u64, 0);
    for k in 0..p.norm.mean.len() {
        p.norm.mean[k] = rng.random_range(-0.5..0.5);
        p.norm.var[k] = rng.random_range(0.05..4.0);
    }
    p.norm.count = 1000.0;
    p.refresh_norm();
    // Undo the small PPO initialisation of the last layer so actions are O(1), as after training.
    let vars = p.vs.variables();
    let w = vars.get("actor.head.out.weight").expect("head weight");
    tch::no_grad(|| w.shallow_clone().f_mul_scalar_(100.0))
        .map(drop)
        .expect("scale");
    p
}

fn random_observations(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = world_rng(seed, 1);
    (0..n * dim)
        .map(|_| rng.random_range(-8.0f32..8.0))
        .collect()
}

/// Observations of the G1 in the football scene under random PD targets, built through the
/// shared contract, with a reference that drifts from the robot and a release time τ that is
/// passed in about half of them (masked reference blocks).
fn realistic_observations(n: usize, seed: u64) -> Vec<f32> {
    let sim =
        G1Sim::from_scene(&Scene::default_for(TASK), &RobotOptions::default()).expect("scene");
    let model = sim.model().clone();
    let sites = [LEFT_PALM, RIGHT_PALM, LEFT_FOOT, RIGHT_FOOT]
        .map(|s| model.site_id(s.name).expect("site"));
    let (ball, goal) = (
        model.body_id("ball").expect("ball"),
        model.site_id("goal_center").expect("goal"),
    );
    let layout = Layout::new(TASK);
    let mut rng = world_rng(seed, 2);
    let state = RobotState::at_rest(&DEFAULT_STANDING);
    let mut world = sim.world(&state).expect("world");
    let mut prev_action = [0f32; NUM_JOINTS];
    let mut out = vec![0f32; n * layout.obs_dim()];
    for (i, obs) in out.chunks_exact_mut(layout.obs_dim()).enumerate() {
        if i % 60 == 0 {
            world.reset(&state).expect("reset");
        }
        let mut action = [0f32; NUM_JOINTS];
        for a in &mut action {
            *a = rng.random_range(-1.0..1.0);
        }
        let mut q = [0.0; NUM_JOINTS];
        contract::action_to_targets(&action, &mut q).expect("targets");
        world.set_command(&g1_model::motor::stand_hold(&q));
        world.step(g1_model::DECIMATION).expect("step");
        let s = world.state();
        let d = world.data();
        let p = s.proprio(prev_action);
        contract::write_proprio(&p, obs).expect("proprio");
        // Task block: ball position and velocity, goal centre (heading frame), contact flag.
        let rel = |x: [f64; 3]| {
            contract::world_to_heading(
                &s.pelvis_quat_wxyz,
                &[
                    x[0] - s.pelvis_in_world_m[0],
                    x[1] - s.pelvis_in_world_m[1],
                    x[2] - s.pelvis_in_world_m[2],
                ],
            )
        };
        let ball_pos = rel(d.body_pos_in_world(ball).expect("ball"));
        let qv = d.qvel();
        let ball_vel = contract::world_to_heading(&s.pelvis_quat_wxyz, &[qv[35], qv[36], qv[37]]);
        let goal_pos = rel(d.site_pos_in_world(goal).expect("goal"));
        let task: Vec<f32> = ball_pos
            .iter()
            .chain(&ball_vel)
            .chain(&goal_pos)
            .map(|&x| x as f32)
            .chain([0.0])
            .collect();
        let t0 = layout.task_offset();
        obs[t0..t0 + layout.task_dim()].copy_from_slice(&task);
        // Reference: the current end effectors displaced a little, τ in [1, 3] s, t in [0, 4] s.
        let ee = sites.map(|site| d.site_pos_in_world(site).expect("site"));
        let robot = ReferenceTargets {
            root_in_world_m: s.pelvis_in_world_m,
            hands_feet_in_world_m: ee,
        };
        let mut reference = robot;
        reference.root_in_world_m[0] += rng.random_range(-0.2..0.2);
        for p in &mut reference.hands_feet_in_world_m {
            p[2] += rng.random_range(-0.1..0.1);
        }
        let clock = ReferenceClock {
            t_s: rng.random_range(0.0..4.0),
            tau_s: rng.random_range(1.0..3.0),
            duration_s: 4.0,
        };
        let r0 = layout.reference_offset();
        contract::write_reference(
            &clock,
            &reference,
            &s.pelvis_quat_wxyz,
            &robot,
            &mut obs[r0..],
        )
        .expect("reference");
        prev_action = action;
    }
    out
}

/// Largest |ONNX − tch| over all observations (rows of `obs`).
fn max_parity_error(policy: &Policy, onnx: &mut OnnxPolicy, obs: &[f32]) -> f32 {
    let d = policy.config.obs_dim();
    let n = obs.len() / d;
    let want =
        tch::no_grad(|| policy.actor_mean(&Tensor::from_slice(obs).view([n as i64, d as i64])));
    let want = Vec::<f32>::try_from(want.flatten(0, -1)).expect("to vec");
    let mut action = [0f32; NUM_JOINTS];
    let mut worst = 0f32;
    for (row, expected) in obs.chunks_exact(d).zip(want.chunks_exact(NUM_JOINTS)) {
        onnx.infer(row, &mut action).expect("inference");
        for (a, b) in action.iter().zip(expected) {
            worst = worst.max((a - b).abs());
        }
    }
    worst
}

fn load_exported(policy: &Policy) -> OnnxPolicy {
    let bytes = onnx::export(&policy.to_checkpoint().expect("checkpoint")).expect("export");
    OnnxPolicy::from_bytes(&bytes, "fresh.onnx", SessionOptions::default()).expect("load")
}

#[test]
fn onnx_matches_tch_on_random_and_realistic_observations_fresh_weights() {
    let policy = fresh_policy(11);
    let mut onnx = load_exported(&policy);
    let d = policy.config.obs_dim();
    let random = random_observations(1000, d, 5);
    let realistic = realistic_observations(1000, 6);
    let layout = Layout::new(TASK);
    let masked = realistic
        .chunks_exact(d)
        .filter(|o| o[layout.reference_offset()..].iter().all(|&x| x == 0.0))
        .count();
    assert!(
        (200..800).contains(&masked),
        "{masked} of 1000 realistic observations are masked"
    );
    // The outputs must not be trivially equal (e.g. all zero).
    let t = Tensor::from_slice(&realistic[..d]).view([1, d as i64]);
    let magnitude = f64::try_from(policy.actor_mean(&t).abs().mean(Kind::Float)).expect("mean");
    assert!(magnitude > 0.05, "mean |action| {magnitude}");
    let e_random = max_parity_error(&policy, &mut onnx, &random);
    let e_real = max_parity_error(&policy, &mut onnx, &realistic);
    eprintln!("max |onnx − tch|: random {e_random:e}, realistic {e_real:e} ({masked} masked)");
    assert!(
        e_random < TOL && e_real < TOL,
        "max |onnx − tch|: random {e_random}, realistic {e_real}"
    );
}

#[test]
fn onnx_matches_tch_after_checkpoint_save_load_fresh_weights() {
    let dir = std::env::temp_dir().join(format!("tracc-parity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("policy.safetensors");
    let original = fresh_policy(12);
    original.save(&path).expect("save");
    let loaded = Policy::load(&path).expect("load");
    let d = loaded.config.obs_dim();
    let obs = [
        random_observations(1000, d, 7),
        realistic_observations(1000, 8),
    ]
    .concat();
    // The round trip is exact in tch …
    let x = Tensor::from_slice(&obs).view([2000, d as i64]);
    assert!(tch::no_grad(|| original
        .actor_mean(&x)
        .equal(&loaded.actor_mean(&x))));
    // … and the loaded checkpoint exports to the same numbers.
    let onnx_path = dir.join("policy.onnx");
    onnx::export_to_file(
        &policy_export::Checkpoint::load(&path).expect("ckpt"),
        &onnx_path,
    )
    .expect("export");
    let mut onnx = OnnxPolicy::load(&onnx_path, SessionOptions::default()).expect("load onnx");
    let e = max_parity_error(&loaded, &mut onnx, &obs);
    eprintln!("max |onnx − tch| after save/load: {e:e}");
    assert!(e < TOL, "max |onnx − tch| after save/load: {e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_task_exports_and_loads() {
    for task in Task::ALL {
        let cfg = PolicyConfig {
            layers: 1,
            head_hidden: vec![32],
            ..PolicyConfig::paper(task)
        };
        let p = Policy::new(cfg, 1).expect("policy");
        let onnx = load_exported(&p);
        assert_eq!(onnx.task(), task);
        assert_eq!(onnx.metadata().obs_dim, Layout::new(task).obs_dim());
    }
}

#[test]
fn onnx_session_options_give_the_same_actions() {
    let policy = fresh_policy(13);
    let bytes = onnx::export(&policy.to_checkpoint().expect("checkpoint")).expect("export");
    let obs = random_observations(50, policy.config.obs_dim(), 9);
    let mut outputs = Vec::new();
    for (cpu_arena, memory_pattern, io_binding) in [
        (true, true, true),
        (false, false, false),
        (true, false, true),
    ] {
        let opts = SessionOptions {
            intra_threads: 1,
            cpu_arena,
            memory_pattern,
            io_binding,
        };
        let mut p = OnnxPolicy::from_bytes(&bytes, "opts.onnx", opts).expect("load");
        let mut acts = Vec::new();
        let mut a = [0f32; NUM_JOINTS];
        for row in obs.chunks_exact(policy.config.obs_dim()) {
            p.infer(row, &mut a).expect("infer");
            acts.extend(a.iter().map(|x| x.to_bits()));
        }
        outputs.push(acts);
    }
    assert_eq!(outputs[0], outputs[1]);
    assert_eq!(outputs[0], outputs[2]);
}

#[test]
fn bad_policy_files_are_refused_with_a_clear_message() {
    let policy = Policy::new(
        PolicyConfig {
            layers: 1,
            ..PolicyConfig::paper(TASK)
        },
        2,
    )
    .expect("policy");
    let ckpt = policy.to_checkpoint().expect("checkpoint");
    let good = onnx::export(&ckpt).expect("export");
    let refuse = |bytes: &[u8], name: &str| -> String {
        OnnxPolicy::from_bytes(bytes, name, SessionOptions::default())
            .expect_err("must be refused")
            .to_string()
    };

    // Corrupt: bytes overwritten in the middle of the weights.
    let mut corrupt = good.clone();
    let mid = corrupt.len() / 3;
    corrupt[mid..mid + 64].fill(0xff);
    corrupt[..16].fill(0xff);
    let e = refuse(&corrupt, "corrupt.onnx");
    assert!(
        e.contains("corrupt.onnx") && e.contains("ONNX Runtime"),
        "{e}"
    );
    // Truncated.
    let e = refuse(&good[..good.len() / 2], "truncated.onnx");
    assert!(
        e.contains("truncated.onnx") && e.contains("cannot load the model"),
        "{e}"
    );

    // 28 joints.
    let mut meta = policy_export::PolicyMetadata::for_task(TASK, None, None);
    meta.joint_names.pop();
    let bytes = onnx::to_bytes(&onnx::build(&ckpt, &meta).expect("build")).expect("encode");
    let e = refuse(&bytes, "28joints.onnx");
    assert!(
        e.contains("28joints.onnx") && e.contains("joint count differs: file has 28 joints"),
        "{e}"
    );

    // Another layout version.
    let mut meta = policy_export::PolicyMetadata::for_task(TASK, None, None);
    meta.layout_version = contract::LAYOUT_VERSION + 1;
    let bytes = onnx::to_bytes(&onnx::build(&ckpt, &meta).expect("build")).expect("encode");
    let e = refuse(&bytes, "v2.onnx");
    assert!(
        e.contains("v2.onnx")
            && e.contains("observation layout version differs: file has 2, this build expects 1"),
        "{e}"
    );

    // Not a tracc policy at all (valid ONNX without our metadata).
    let mut model = onnx::build(
        &ckpt,
        &policy_export::PolicyMetadata::for_task(TASK, None, None),
    )
    .expect("build");
    model.metadata_props.clear();
    let e = refuse(&onnx::to_bytes(&model).expect("encode"), "foreign.onnx");
    assert!(
        e.contains("foreign.onnx") && e.contains("tracc.format` is missing")
            || e.contains("is missing"),
        "{e}"
    );

    // A corrupt checkpoint names the file and field.
    let mut bytes = ckpt.to_bytes().expect("bytes");
    bytes.truncate(bytes.len() - 100);
    let e = policy_export::Checkpoint::from_bytes(&bytes, "cut.safetensors")
        .expect_err("refused")
        .to_string();
    assert!(e.contains("cut.safetensors"), "{e}");
}

#[test]
fn observation_buffer_sizes_are_checked() {
    let policy = Policy::new(
        PolicyConfig {
            layers: 1,
            ..PolicyConfig::paper(TASK)
        },
        4,
    )
    .expect("policy");
    let mut onnx = load_exported(&policy);
    let mut a = [0f32; NUM_JOINTS];
    let e = onnx
        .infer(&vec![0.0; policy.config.obs_dim() - 1], &mut a)
        .expect_err("short obs");
    assert!(
        e.to_string()
            .contains("observation has 127 values, the policy needs 128"),
        "{e}"
    );
}
