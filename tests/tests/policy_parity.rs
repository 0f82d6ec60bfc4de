//! The exported ONNX policy under ONNX Runtime against the `tch` forward pass, on freshly
//! initialised weights (no trained policy exists yet), and the loader's refusals.

use g1_model::contract::{self, Layout, ReferenceClock, ReferenceTargets};
use g1_model::mjcf::{RobotOptions, Scene, Task};
use g1_model::pose::DEFAULT_STANDING;
use g1_model::{LEFT_FOOT, LEFT_PALM, NUM_JOINTS, RIGHT_FOOT, RIGHT_PALM};
use g1_sim::{G1Sim, RobotState, world_rng};
use policy_export::{OnnxPolicy, PolicyConfig, SessionOptions, onnx};
use rand::Rng;
use task::TaskTracker;
use tch::{Kind, Tensor};
use trainer::policy::Policy;

const TASK: Task = Task::Football;
const TOL: f32 = 1e-5;

/// The kinds of policy file tested: the method's transformer with the method's reference
/// block, the trackers' MLP with it, and the MLP with the richer reference block.
fn variants() -> Vec<(&'static str, PolicyConfig)> {
    let mlp = PolicyConfig::mlp(TASK, 0);
    vec![
        ("transformer", PolicyConfig::paper(TASK)),
        ("mlp", mlp.clone()),
        (
            "mlp+rich-reference",
            PolicyConfig {
                reference_dim: contract::RICH_REFERENCE_DIM,
                ..mlp
            },
        ),
    ]
}

fn layout_of(cfg: &PolicyConfig) -> Layout {
    cfg.layout().expect("layout")
}

/// A freshly initialised paper-size policy with a non-trivial normaliser (so the baked
/// normaliser is exercised, clipping included).
fn fresh_policy(seed: i64) -> Policy {
    fresh_policy_of(PolicyConfig::paper(TASK), seed)
}

/// As [`fresh_policy`] for any configuration.
fn fresh_policy_of(cfg: PolicyConfig, seed: i64) -> Policy {
    let out_layer = if cfg.arch == policy_export::config::Arch::Mlp {
        "actor.mlp.out.weight"
    } else {
        "actor.head.out.weight"
    };
    let mut p = Policy::new(cfg, seed).expect("policy");
    let mut rng = world_rng(seed as u64, 0);
    for k in 0..p.norm.mean.len() {
        p.norm.mean[k] = rng.random_range(-0.5..0.5);
        p.norm.var[k] = rng.random_range(0.05..4.0);
    }
    p.norm.count = 1000.0;
    p.refresh_norm();
    // Undo the small PPO initialisation of the last layer so actions are O(1), as after training.
    let vars = p.vs.variables();
    let w = vars.get(out_layer).expect("head weight");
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
/// shared contract and the task layer (the runtime's and the trainer's task block), with a
/// reference that drifts from the robot and a release time τ that is passed in about half of
/// them (masked reference blocks).
fn realistic_observations(n: usize, seed: u64) -> Vec<f32> {
    realistic_observations_of(Layout::new(TASK), n, seed)
}

/// As [`realistic_observations`] for a layout (the richer block's reference joints are the
/// robot's, perturbed, and its root turned a little).
fn realistic_observations_of(layout: Layout, n: usize, seed: u64) -> Vec<f32> {
    let scene = Scene::default_for(TASK);
    let sim = G1Sim::from_scene(&scene, &RobotOptions::default()).expect("scene");
    let model = sim.model().clone();
    let sites = [LEFT_PALM, RIGHT_PALM, LEFT_FOOT, RIGHT_FOOT]
        .map(|s| model.site_id(s.name).expect("site"));
    let mut rng = world_rng(seed, 2);
    let state = RobotState::at_rest(&DEFAULT_STANDING);
    let mut world = sim.world(&state).expect("world");
    let mut tracker = TaskTracker::new(&scene, &model, None).expect("tracker");
    let mut prev_action = [0f32; NUM_JOINTS];
    let mut out = vec![0f32; n * layout.obs_dim()];
    for (i, obs) in out.chunks_exact_mut(layout.obs_dim()).enumerate() {
        if i % 60 == 0 {
            world.reset(&state).expect("reset");
            tracker.reset(&world).expect("tracker reset");
        }
        let mut action = [0f32; NUM_JOINTS];
        for a in &mut action {
            *a = rng.random_range(-1.0..1.0);
        }
        let mut q = [0.0; NUM_JOINTS];
        contract::action_to_targets(&action, &mut q).expect("targets");
        world.set_command(&g1_model::motor::stand_hold(&q));
        world.step_control_observed(&mut tracker).expect("step");
        let s = world.state();
        let d = world.data();
        let p = s.proprio(prev_action);
        contract::write_proprio(&p, obs).expect("proprio");
        let t0 = layout.task_offset();
        tracker
            .write_block(&mut obs[t0..t0 + layout.task_dim()])
            .expect("task block");
        // Reference: the current end effectors displaced a little, τ in [1, 3] s, t in [0, 4] s.
        let ee = sites.map(|site| d.site_pos_in_world(site).expect("site"));
        let robot = ReferenceTargets {
            root_in_world_m: s.pelvis_in_world_m,
            root_quat_wxyz: s.pelvis_quat_wxyz,
            hands_feet_in_world_m: ee,
            q_rad: s.q_rad,
            dq_rad_s: s.dq_rad_s,
        };
        let mut reference = robot;
        reference.root_in_world_m[0] += rng.random_range(-0.2..0.2);
        for p in &mut reference.hands_feet_in_world_m {
            p[2] += rng.random_range(-0.1..0.1);
        }
        for (q, dq) in reference.q_rad.iter_mut().zip(&mut reference.dq_rad_s) {
            *q += rng.random_range(-0.3..0.3);
            *dq += rng.random_range(-2.0..2.0);
        }
        let yaw: f64 = rng.random_range(-0.5..0.5);
        reference.root_quat_wxyz = g1_model::kinematics::quat_mul(
            &[(0.5 * yaw).cos(), 0.0, 0.0, (0.5 * yaw).sin()],
            &s.pelvis_quat_wxyz,
        );
        let clock = ReferenceClock {
            t_s: rng.random_range(0.0..4.0),
            tau_s: rng.random_range(1.0..3.0),
            duration_s: 4.0,
        };
        let r0 = layout.reference_offset();
        contract::write_reference(
            layout.reference,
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

/// The same observations with the clock set around a PoNR window's edges: for each row,
/// t = τmin − one control period, τmin, τmax − one period and τmax, with τ = τmin and τmax
/// (rows at t ≥ τ are masked).
fn window_edge_observations(layout: Layout, base: &[f32], window: (f64, f64)) -> Vec<f32> {
    let d = layout.obs_dim();
    let r0 = layout.reference_offset();
    let dt = g1_model::CONTROL_DT_S;
    let mut out = Vec::new();
    for (k, row) in base.chunks_exact(d).enumerate().take(64) {
        let tau_s = if k % 2 == 0 { window.0 } else { window.1 };
        for t_s in [tau_s - dt, tau_s, tau_s + dt] {
            let mut obs = row.to_vec();
            let robot = ReferenceTargets {
                root_in_world_m: [0.0, 0.0, 0.78],
                root_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
                hands_feet_in_world_m: [
                    [0.1, 0.2, 0.9],
                    [0.1, -0.2, 0.9],
                    [0.0, 0.1, 0.0],
                    [0.0, -0.1, 0.0],
                ],
                q_rad: g1_model::pose::DEFAULT_STANDING.q_rad,
                dq_rad_s: [0.0; NUM_JOINTS],
            };
            let mut reference = robot;
            reference.root_in_world_m[0] += 0.05 * (k % 5) as f64;
            reference.q_rad[k % NUM_JOINTS] += 0.2;
            let clock = ReferenceClock {
                t_s,
                tau_s,
                duration_s: 4.0,
            };
            contract::write_reference(
                layout.reference,
                &clock,
                &reference,
                &[1.0, 0.0, 0.0, 0.0],
                &robot,
                &mut obs[r0..],
            )
            .expect("reference");
            out.extend(obs);
        }
    }
    out
}

/// Largest |ONNX − tch| over all observations (rows of `obs`), in units of the row's action
/// scale where that exceeds 1: `|onnx − tch| / max(1, maxⱼ |tchⱼ|)`. A policy whose actions are
/// of order 1 (a trained one's) is held to the absolute tolerance; the fresh 512-wide MLP on
/// out-of-range random inputs gives action vectors reaching 54, where one f32 ulp is already
/// 4e-6 and the two libraries' f32 summation orders differ by a few (measured: 2.1e-5 absolute,
/// 4e-7 of the row's scale; 5e-6 absolute on realistic observations).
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
        let scale = expected.iter().fold(1f32, |m, x| m.max(x.abs()));
        for (a, b) in action.iter().zip(expected) {
            worst = worst.max((a - b).abs() / scale);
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
    for (name, cfg) in variants() {
        eprintln!("{name}:");
        parity_on_random_and_realistic(fresh_policy_of(cfg, 11));
    }
}

fn parity_on_random_and_realistic(policy: Policy) {
    let mut onnx = load_exported(&policy);
    let d = policy.config.obs_dim();
    let layout = layout_of(&policy.config);
    let random = random_observations(1000, d, 5);
    let realistic = realistic_observations_of(layout, 1000, 6);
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
    meta.layout_version = contract::RICH_LAYOUT_VERSION + 1;
    let bytes = onnx::to_bytes(&onnx::build(&ckpt, &meta).expect("build")).expect("encode");
    let e = refuse(&bytes, "v4.onnx");
    assert!(
        e.contains("v4.onnx")
            && e.contains(
                "observation layout version differs: file has 4, this build expects 2 or 3"
            ),
        "{e}"
    );
    // The richer block's version with the method block's descriptor: refused by the layout.
    let mut meta = policy_export::PolicyMetadata::for_task(TASK, None, None);
    meta.layout_version = contract::RICH_LAYOUT_VERSION;
    let bytes = onnx::to_bytes(&onnx::build(&ckpt, &meta).expect("build")).expect("encode");
    let e = refuse(&bytes, "v3.onnx");
    assert!(
        e.contains("v3.onnx") && e.contains("observation layout differs"),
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
        e.contains("foreign.onnx") && e.contains("metadata key `tracc.format` is missing"),
        "{e}"
    );

    // A corrupt checkpoint names the file and field.
    let mut bytes = ckpt.to_bytes().expect("bytes");
    bytes.truncate(bytes.len() - 100);
    let e = policy_export::Checkpoint::from_bytes(&bytes, "cut.safetensors")
        .expect_err("refused")
        .to_string();
    assert!(e.contains("cut.safetensors"), "{e}");
    // So does a release time that is not a time (a NaN parses as f64).
    let mut nan = ckpt.clone();
    nan.tau_star_s = Some(f64::NAN);
    let e =
        policy_export::Checkpoint::from_bytes(&nan.to_bytes().expect("bytes"), "nan.safetensors")
            .expect_err("refused")
            .to_string();
    assert!(
        e.contains("nan.safetensors") && e.contains("tracc.tau_star_s"),
        "{e}"
    );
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
            .contains("observation has 132 values, the policy needs 133"),
        "{e}"
    );
}

fn masked(layout: &Layout, row: &[f32]) -> bool {
    row[layout.reference_offset()] == 0.0
}

#[test]
fn a_masked_reference_block_reaches_the_network_as_exact_zeros_in_tch_and_onnx_runtime() {
    for (name, cfg) in variants() {
        eprintln!("{name}:");
        masked_rows_are_exact_zeros(fresh_policy_of(cfg, 14));
    }
}

fn masked_rows_are_exact_zeros(policy: Policy) {
    let ckpt = policy.to_checkpoint().expect("checkpoint");
    let layout = layout_of(&policy.config);
    let d = layout.obs_dim();
    let r0 = layout.reference_offset();
    let obs = realistic_observations_of(layout, 300, 15);
    let n = obs.len() / d;
    let x = Tensor::from_slice(&obs).view([n as i64, d as i64]);
    let tch_input = Vec::<f32>::try_from(tch::no_grad(|| policy.network_input(&x)).flatten(0, -1))
        .expect("to vec");
    // The statistics are not trivial: without the mask a zero row would not normalise to zero.
    let (mean, inv_std) = ckpt.normaliser_f32();
    assert!((r0..d).any(|k| (0.0 - mean[k]) * inv_std[k] != 0.0));
    let mut masked_rows = 0;
    let mut worst = 0f32;
    for (row, tch_row) in obs.chunks_exact(d).zip(tch_input.chunks_exact(d)) {
        let ort_row = policy_export::load::network_input(&ckpt, row).expect("input stage");
        let mut plain = vec![0f32; d];
        for k in 0..d {
            plain[k] = ((row[k] - mean[k]) * inv_std[k]).clamp(-5.0, 5.0);
        }
        contract::apply_reference_mask(&layout, row, &mut plain).expect("mask");
        for k in 0..d {
            worst = worst
                .max((ort_row[k] - tch_row[k]).abs())
                .max((plain[k] - tch_row[k]).abs());
        }
        if masked(&layout, row) {
            masked_rows += 1;
            assert!(
                tch_row[r0..].iter().all(|&v| v == 0.0),
                "tch: {:?}",
                &tch_row[r0..]
            );
            assert!(
                ort_row[r0..].iter().all(|&v| v == 0.0),
                "ORT: {:?}",
                &ort_row[r0..]
            );
        } else {
            assert!(tch_row[r0..].iter().any(|&v| v != 0.0));
        }
    }
    eprintln!("network input: max |ORT − tch| {worst:e} over {n} rows ({masked_rows} masked)");
    assert!(
        masked_rows > 50 && masked_rows < n - 50,
        "{masked_rows} masked of {n}"
    );
    assert!(worst < 1e-6, "input stage differs by {worst}");

    // Whatever the normaliser holds for the reference columns, a masked row's action is the
    // same bit for bit in ONNX Runtime; an unmasked row's is not.
    let mut shifted = ckpt.clone();
    for k in r0..d {
        shifted.obs_mean[k] += 3.0;
        shifted.obs_var[k] *= 9.0;
    }
    let load = |c: &policy_export::Checkpoint| {
        OnnxPolicy::from_bytes(
            &onnx::export(c).expect("export"),
            "p.onnx",
            SessionOptions::default(),
        )
        .expect("load")
    };
    let (mut a, mut b) = (load(&ckpt), load(&shifted));
    let (mut out_a, mut out_b) = ([0f32; NUM_JOINTS], [0f32; NUM_JOINTS]);
    let (mut same, mut differ) = (0, 0);
    for row in obs.chunks_exact(d) {
        a.infer(row, &mut out_a).expect("infer");
        b.infer(row, &mut out_b).expect("infer");
        let identical = out_a
            .iter()
            .zip(&out_b)
            .all(|(x, y)| x.to_bits() == y.to_bits());
        if masked(&layout, row) {
            assert!(
                identical,
                "a masked row depends on the reference statistics"
            );
            same += 1;
        } else if !identical {
            differ += 1;
        }
    }
    assert!(
        same > 0 && differ > 0,
        "{same} masked rows identical, {differ} unmasked differ"
    );
}

#[test]
fn onnx_matches_tch_at_the_edges_of_the_release_window() {
    for (name, cfg) in variants() {
        eprintln!("{name}:");
        parity_at_the_window_edges(fresh_policy_of(cfg, 16));
    }
}

fn parity_at_the_window_edges(policy: Policy) {
    let mut onnx = load_exported(&policy);
    let layout = layout_of(&policy.config);
    let base = realistic_observations_of(layout, 64, 17);
    // The bundled football spec's window.
    let spec = task::TaskSpec::bundled(TASK).expect("spec");
    let window = (spec.ponr_window_s[0], spec.ponr_window_s[1]);
    let obs = window_edge_observations(layout, &base, window);
    let d = layout.obs_dim();
    let masked_rows = obs.chunks_exact(d).filter(|r| masked(&layout, r)).count();
    assert_eq!(
        masked_rows,
        2 * obs.len() / d / 3,
        "t = τ and τ + dt are masked, τ − dt is not"
    );
    let e = max_parity_error(&policy, &mut onnx, &obs);
    eprintln!("max |onnx − tch| at the window's edges {window:?}: {e:e}");
    assert!(e < TOL, "{e}");
}
