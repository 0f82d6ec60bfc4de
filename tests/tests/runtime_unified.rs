//! The unified policy in the runtime, with policies exported from freshly initialised tiny
//! networks (no trained policy exists yet): τ from the policy file (`--tau` > τ* > the middle
//! of the PoNR window > an error), the reference block masked online from τ with a bit-exact
//! replay, the runtime's verdict from its log against the in-process task layer's, and the
//! runtime's simulated run against the trainer's evaluation episode on the same seed.

use std::path::{Path, PathBuf};

use g1_model::CONTROL_DT_S;
use g1_model::contract::{ACTION_DIM, Layout, REFERENCE_DIM};
use g1_model::mjcf::{Physics, Task};
use g1_sim::RobotState;
use policy_export::{OnnxPolicy, PolicyConfig, SessionOptions, onnx};
use runtime::app::{self, RunOptions, TaskVerdict, TauSource, motion};
use runtime::log::{LogMeta, Safety, TickRecord, decode_header, records};
use task::TaskSpec;
use tch::Tensor;
use trainer::env::{ReleaseTime, ResetMode, TrackingConfig, TrackingEnv};
use trainer::policy::Policy;

const TASK: Task = Task::BoxJump;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tracc-unified-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// A freshly initialised tiny policy; `head_gain` scales the last layer (1: the PPO
/// initialisation's small actions).
fn tiny_policy(task: Task, seed: i64, head_gain: f64) -> Policy {
    let config = PolicyConfig {
        token_dim: 16,
        encoder_hidden: 32,
        layers: 1,
        heads: 2,
        ff_dim: 32,
        head_hidden: vec![32],
        critic_hidden: vec![32],
        ..PolicyConfig::paper(task)
    };
    let p = Policy::new(config, seed).expect("policy");
    if head_gain != 1.0 {
        let vars = p.vs.variables();
        let w = vars.get("actor.head.out.weight").expect("head weight");
        tch::no_grad(|| w.shallow_clone().f_mul_scalar_(head_gain))
            .map(drop)
            .expect("scale");
    }
    p
}

/// Export `p` with the given τ* and PoNR window in its metadata.
fn export(p: &Policy, tau_star_s: Option<f64>, window: Option<(f64, f64)>, path: &Path) {
    let mut ckpt = p.to_checkpoint().expect("checkpoint");
    ckpt.tau_star_s = tau_star_s;
    ckpt.ponr_window_s = window;
    onnx::export_to_file(&ckpt, path).expect("export");
}

/// The synthetic crouch (2 s, 10 cm, 30 fps), saved as a reference file.
fn crouch(dir: &Path) -> (motion::Reference, PathBuf) {
    let r = motion::synthetic::crouch(2.0, 0.1, 30.0).expect("crouch");
    let path = dir.join("crouch.ref");
    r.save(&path).expect("save reference");
    (r, path)
}

fn read_log(path: &Path) -> (LogMeta, Vec<TickRecord>) {
    let bytes = std::fs::read(path).expect("log");
    let (meta, start) = decode_header(&bytes).expect("header");
    let recs = records(&bytes, start)
        .collect::<Result<Vec<_>, _>>()
        .expect("records");
    (meta, recs)
}

#[test]
fn tau_comes_from_the_flag_then_tau_star_then_the_window_middle_else_an_error() {
    let d = dir("tau");
    let p = tiny_policy(TASK, 1, 1.0);
    let (both, window, neither) = (d.join("both.onnx"), d.join("win.onnx"), d.join("no.onnx"));
    export(&p, Some(1.25), Some((1.0, 2.0)), &both);
    export(&p, None, Some((1.0, 2.0)), &window);
    export(&p, None, None, &neither);
    let meta = |path: &Path| {
        OnnxPolicy::load(path, SessionOptions::default())
            .expect("load")
            .metadata()
            .clone()
    };
    let (m_both, m_window, m_neither) = (meta(&both), meta(&window), meta(&neither));
    assert_eq!(
        m_both.tau_star_s,
        Some(1.25),
        "τ* reaches the ONNX metadata"
    );
    let resolve = |flag, m| app::resolve_tau(flag, m, "p.onnx").expect("τ");
    assert_eq!(resolve(Some(0.7), &m_both), (0.7, TauSource::Flag));
    assert_eq!(resolve(Some(0.7), &m_neither), (0.7, TauSource::Flag));
    assert_eq!(resolve(None, &m_both), (1.25, TauSource::TauStar));
    assert_eq!(
        resolve(None, &m_window),
        (
            1.5,
            TauSource::WindowMiddle {
                min_s: 1.0,
                max_s: 2.0
            }
        )
    );
    let e = app::resolve_tau(None, &m_neither, "no.onnx")
        .expect_err("no τ")
        .to_string();
    assert!(
        e.contains("--tau")
            && e.contains("tracc.tau_star_s")
            && e.contains("tracc.ponr_window_s")
            && e.contains("no.onnx"),
        "{e}"
    );
    assert!(app::resolve_tau(Some(f64::NAN), &m_both, "p.onnx").is_err());

    // A run logs the τ it used; without one it does not start.
    let run = |policy: &Path, tau_s: Option<f64>| {
        app::run(&RunOptions {
            tau_s,
            duration_s: Some(0.2),
            ..RunOptions::sim(TASK, policy.into(), d.join("run.log"))
        })
    };
    for (policy, flag, want, source) in [
        (&both, None, 1.25, TauSource::TauStar),
        (
            &window,
            None,
            1.5,
            TauSource::WindowMiddle {
                min_s: 1.0,
                max_s: 2.0,
            },
        ),
        (&both, Some(0.4), 0.4, TauSource::Flag),
    ] {
        let s = run(policy, flag).expect("run");
        assert_eq!((s.tau_s, s.tau_source), (want, source));
        assert_eq!(read_log(&d.join("run.log")).0.tau_s, want, "logged τ");
    }
    let e = run(&neither, None).expect_err("no τ").to_string();
    assert!(e.contains("--tau"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}

/// The kinds of policy file the runtime runs: the method's transformer, the trackers' MLP, and
/// the MLP reading the richer reference block (layout version 3).
fn policy_kinds(task: Task, seed: i64) -> Vec<(&'static str, Policy)> {
    let mlp = PolicyConfig {
        head_hidden: vec![32, 16],
        critic_hidden: vec![16],
        ..PolicyConfig::mlp(task, 0)
    };
    let rich = PolicyConfig {
        reference_dim: g1_model::contract::RICH_REFERENCE_DIM,
        ..mlp.clone()
    };
    vec![
        ("transformer", tiny_policy(task, seed, 1.0)),
        ("mlp", Policy::new(mlp, seed).expect("mlp")),
        ("mlp+rich-reference", Policy::new(rich, seed).expect("rich")),
    ]
}

#[test]
fn a_sim_run_masks_the_reference_online_from_tau_and_replays_bit_exactly() {
    for (kind, p) in policy_kinds(TASK, 2) {
        eprintln!("{kind}:");
        masks_online_and_replays(kind, &p);
    }
}

fn masks_online_and_replays(kind: &str, p: &Policy) {
    let d = dir(&format!("mask-{kind}"));
    let (reference_m, reference) = crouch(&d);
    let policy = d.join("p.onnx");
    // τ from the file: 0.5 s, inside the 1 s run.
    export(p, Some(0.5), None, &policy);
    let layout = OnnxPolicy::load(&policy, SessionOptions::default())
        .expect("load")
        .layout();
    assert_eq!(layout, p.config.layout().expect("layout"), "{kind}");
    let log = d.join("run.log");
    let spec = TaskSpec::bundled(TASK).expect("spec");
    let s = app::run(&RunOptions {
        scene: spec.scene(),
        reference: Some(reference.clone()),
        duration_s: Some(1.0),
        ..RunOptions::sim(TASK, policy.clone(), log.clone())
    })
    .expect("run");
    assert_eq!(s.tau_s, 0.5);
    let (meta, recs) = read_log(&log);
    assert_eq!(meta.tau_s, 0.5);
    assert_eq!(recs.len(), 30);
    let r0 = layout.reference_offset();
    assert_eq!(recs[0].obs.len(), layout.obs_dim(), "{kind}");
    let mut before = 0;
    let mut after = 0;
    for r in &recs {
        assert_eq!(r.safety, Safety::Running, "tick {}", r.tick);
        let block = &r.obs[r0..r0 + layout.reference_dim()];
        if (r.tick as f64) * CONTROL_DT_S < 0.5 - 1e-9 {
            assert_eq!(block[0], 1.0, "ref_active at tick {}", r.tick);
            assert_eq!(block[2], 0.5, "τ observed at tick {}", r.tick);
            assert!(block[3..].iter().any(|&x| x != 0.0));
            if layout.reference_dim() > REFERENCE_DIM {
                // The reference's joints as the runtime samples them (the trainer's
                // interpolation), relative to the default pose.
                let t = r.tick as f64 * CONTROL_DT_S;
                let f = reference_m.sample(t);
                let j0 = REFERENCE_DIM;
                for i in 0..g1_model::NUM_JOINTS {
                    let want = (f.q_rad[i] - g1_model::pose::DEFAULT_STANDING.q_rad[i]) as f32;
                    assert_eq!(
                        block[j0 + i].to_bits(),
                        want.to_bits(),
                        "tick {} joint {i}",
                        r.tick
                    );
                }
            }
            before += 1;
        } else {
            assert!(
                block.iter().all(|x| x.to_bits() == 0),
                "masked at tick {}: {block:?}",
                r.tick
            );
            after += 1;
        }
    }
    assert_eq!((before, after), (15, 15));
    let verified = app::replay(&log, &policy, Some(&reference)).expect("replay");
    assert_eq!(verified, 30);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn runtime_episode_i_starts_where_trainer_eval_episode_i_starts() {
    assert_eq!(
        app::DEFAULT_RESET_NOISE_RAD,
        TrackingConfig::default().reset_noise_rad,
        "the trainer's reset noise"
    );
    let d = dir("start");
    let (reference, reference_path) = crouch(&d);
    let spec = TaskSpec::bundled(TASK).expect("spec");
    // `trainer eval`: first-frame resets, a fixed τ, one world per episode under EVAL_SEED.
    let cfg = TrackingConfig {
        reset: ResetMode::FirstFrame,
        release: ReleaseTime::Fixed { tau_s: 1.0 },
        physics: Physics::REFERENCE,
        ..TrackingConfig::default()
    };
    let mut env = TrackingEnv::with_scene(
        &spec.scene(),
        reference.clone(),
        cfg,
        None,
        3,
        1,
        g1_sim::EVAL_SEED,
    )
    .expect("env");
    env.reset_all().expect("reset");
    let bits = |s: &RobotState| -> Vec<u64> {
        [
            &s.pelvis_in_world_m[..],
            &s.pelvis_quat_wxyz,
            &s.pelvis_lin_vel_in_world_m_s,
            &s.pelvis_ang_vel_in_body_rad_s,
            &s.q_rad,
            &s.dq_rad_s,
        ]
        .concat()
        .iter()
        .map(|x| x.to_bits())
        .collect()
    };
    let policy = d.join("p.onnx");
    export(&tiny_policy(TASK, 4, 1.0), None, None, &policy);
    for i in 0..3 {
        let trainer = env.world_mut(i).expect("world").state();
        let start = app::start_state(&reference, i, app::DEFAULT_RESET_NOISE_RAD);
        assert_eq!(bits(&trainer), bits(&start), "episode {i}");
        // … and the runtime's world starts there: its first logged state is that state.
        let log = d.join(format!("ep{i}.log"));
        app::run(&RunOptions {
            scene: spec.scene(),
            reference: Some(reference_path.clone()),
            tau_s: Some(1.0),
            duration_s: Some(CONTROL_DT_S),
            episode: i,
            ..RunOptions::sim(TASK, policy.clone(), log.clone())
        })
        .expect("run");
        let first = read_log(&log).1[0].state.expect("state");
        for j in 0..g1_model::NUM_JOINTS {
            assert_eq!(
                first.motors[j].q_rad, trainer.q_rad[j] as f32,
                "ep {i} q[{j}]"
            );
            assert_eq!(
                first.motors[j].dq_rad_s, trainer.dq_rad_s[j] as f32,
                "ep {i} dq[{j}]"
            );
        }
        assert_eq!(
            first.base.pelvis_in_world_m,
            trainer.pelvis_in_world_m.map(|x| x as f32)
        );
        assert_eq!(
            first.base.lin_vel_in_world_m_s,
            trainer.pelvis_lin_vel_in_world_m_s.map(|x| x as f32)
        );
    }
    let s0 = bits(&app::start_state(&reference, 0, 0.02));
    assert_ne!(s0, bits(&app::start_state(&reference, 1, 0.02)));
    assert_ne!(s0, bits(&app::reference_state(&reference, 0.0)), "noise");
    let _ = std::fs::remove_dir_all(&d);
}

/// Tolerance of the runtime–trainer trajectory agreement over the first second: pelvis
/// position, m, and joint angles, rad. Both run the same physics (`Physics::REFERENCE`) from the same start on the same
/// observation contract, so they differ only by float rounding: the policy in tch against
/// ONNX Runtime (actions ~1e-7 apart, `policy_parity`), the runtime's f32 state and command
/// (`LowState`, `LowCommand`) against the trainer's f64, which the dynamics amplify over the
/// episode — measured over the first second ≤ 1e-7 with the fresh PPO initialisation and
/// ≤ 6e-6 rad with a 10× head. 1e-4 leaves room for other CPUs' kernels and is far below what
/// a real difference gives: the IMU one physics step stale moved the joints by 1e-4 rad
/// within 5 ticks and ~1e-3 rad within the second; a tick of delay or a missing clamp more.
const TRAJECTORY_TOL: f64 = 1e-4;
/// The same for the rest of the trainer's episode, where a fall amplifies rounding (measured
/// ≤ 2.3e-5 rad with the 10× head).
const TRAJECTORY_TOL_TO_END: f64 = 1e-3;
/// Observation fields except the velocities (which amplify rounding the most), per element.
const OBSERVATION_TOL: f32 = 1e-4;

/// The largest |a − b| per observation field.
fn field_differences(layout: &Layout, a: &[f32], b: &[f32], worst: &mut [f32]) {
    for (i, (offset, f)) in layout.fields().enumerate() {
        for k in offset..offset + f.size {
            let e = (a[k] - b[k]).abs();
            if e > worst[i] || e.is_nan() {
                worst[i] = e;
            }
        }
    }
}

/// Run the trainer's evaluation episode 0 and the runtime's `--episode 0` with the same tiny
/// policy and compare trajectories and verdicts.
fn agree(seed: i64, head_gain: f64) {
    const TAU_S: f64 = 1.0;
    const AFTER_S: f64 = 1.0;
    let d = dir(&format!("agree-{seed}-x{head_gain}"));
    let (reference, reference_path) = crouch(&d);
    let spec = TaskSpec::bundled(TASK).expect("spec");
    let policy = tiny_policy(TASK, seed, head_gain);
    let onnx_path = d.join("p.onnx");
    export(
        &policy,
        Some(TAU_S),
        Some((spec.ponr_window_s[0], spec.ponr_window_s[1])),
        &onnx_path,
    );
    let layout = Layout::new(TASK);
    let dim = layout.obs_dim();

    // The trainer's evaluation (`trainer eval`'s settings: first frame, fixed τ, episode τ + the
    // time after the release, EVAL_SEED, the spec's scene and first candidate), under the
    // runtime's physics.
    let cfg = TrackingConfig {
        reset: ResetMode::FirstFrame,
        release: ReleaseTime::Fixed { tau_s: TAU_S },
        after_release_s: AFTER_S,
        physics: Physics::REFERENCE,
        ..TrackingConfig::default()
    };
    let mut env = TrackingEnv::with_scene(
        &spec.scene(),
        reference.clone(),
        cfg,
        Some(spec.candidates[0].clone()),
        1,
        1,
        g1_sim::EVAL_SEED,
    )
    .expect("env");
    env.reset_all().expect("reset");
    // Observation and state at tick k (the state after k control periods).
    let mut trainer_obs: Vec<Vec<f32>> = Vec::new();
    let mut trainer_states: Vec<RobotState> = vec![env.world_mut(0).expect("world").state()];
    let mut obs = Vec::new();
    let mut episode = None;
    for _ in 0..200 {
        env.observations_into(&mut obs);
        trainer_obs.push(obs.clone());
        let x = Tensor::from_slice(&obs).view([1, dim as i64]);
        let a = Vec::<f32>::try_from(tch::no_grad(|| policy.actor_mean(&x)).flatten(0, -1))
            .expect("action");
        assert_eq!(a.len(), ACTION_DIM);
        let mut out = env.step(&a).expect("step");
        if out.terminated[0] || out.truncated[0] {
            // The world is reset already: the last observation is the final one.
            trainer_obs.push(out.final_obs.clone());
            episode = out.episodes.pop();
            break;
        }
        trainer_states.push(env.world_mut(0).expect("world").state());
    }
    let episode = episode.expect("the episode ends");
    let k_end = episode.steps as usize;

    // The runtime: the same policy through ONNX Runtime from episode 0's start, in the spec's
    // scene, τ from the file (τ*), the duration of the trainer's episode.
    let log = d.join("run.log");
    let summary = app::run(&RunOptions {
        scene: spec.scene(),
        reference: Some(reference_path.clone()),
        after_release_s: Some(AFTER_S),
        episode: 0,
        ..RunOptions::sim(TASK, onnx_path.clone(), log.clone())
    })
    .expect("run");
    assert_eq!(summary.tau_source, TauSource::TauStar);
    assert_eq!(
        summary.ticks,
        app::episode_ticks(TAU_S + AFTER_S),
        "the trainer's episode length"
    );
    let (_, recs) = read_log(&log);

    // Trajectories, tick by tick, over the whole trainer episode (it lasts at least 1 s).
    assert!(k_end >= 30, "the trainer's episode lasted {k_end} steps");
    let mut worst = vec![0f32; layout.fields().count()];
    let (mut pelvis, mut joints) = (0f64, 0f64);
    let mut first_second = (0f64, 0f64);
    for (k, (t_obs, r)) in trainer_obs.iter().zip(&recs).enumerate() {
        let s = r.state.as_ref().expect("fresh state");
        if k == 31 {
            first_second = (pelvis, joints);
        }
        if k < trainer_states.len() {
            let t = &trainer_states[k];
            for i in 0..3 {
                pelvis = pelvis
                    .max((t.pelvis_in_world_m[i] - f64::from(s.base.pelvis_in_world_m[i])).abs());
            }
            for i in 0..g1_model::NUM_JOINTS {
                joints = joints.max((t.q_rad[i] - f64::from(s.motors[i].q_rad)).abs());
            }
        }
        if r.obs.is_empty() {
            // Damping: only where the trainer's episode ends (checked below).
            assert_eq!(k, k_end, "the runtime damped at tick {k}");
            continue;
        }
        field_differences(&layout, t_obs, &r.obs, &mut worst);
    }
    eprintln!(
        "seed {seed}, head ×{head_gain}: {k_end} trainer steps; max |Δ pelvis| {:.2e} m, max |Δ q| {:.2e} rad over the first second (ticks 0–30), {pelvis:.2e} m and {joints:.2e} rad to the episode's end",
        first_second.0, first_second.1
    );
    for ((_, f), e) in layout.fields().zip(&worst) {
        eprintln!("  observation {:<36} max |Δ| {e:.2e}", f.name);
    }
    assert!(
        first_second.0 < TRAJECTORY_TOL && first_second.1 < TRAJECTORY_TOL,
        "first second: pelvis {:e} m, joints {:e} rad",
        first_second.0,
        first_second.1
    );
    assert!(
        pelvis < TRAJECTORY_TOL_TO_END && joints < TRAJECTORY_TOL_TO_END,
        "to the end: pelvis {pelvis:e} m, joints {joints:e} rad"
    );
    for ((_, f), e) in layout.fields().zip(&worst) {
        if !matches!(
            f.name,
            "root_lin_vel_in_body_m_s" | "root_ang_vel_in_body_rad_s" | "dq_rad_s"
        ) {
            assert!(*e < OBSERVATION_TOL, "{}: {e:e}", f.name);
        }
    }

    // Verdicts. The runtime's task layer after the trainer's last step (the report of tick
    // k_end − 1) is the trainer's episode's task state.
    let report = recs[k_end - 1].task.expect("task report");
    let trainer_verdict = TaskVerdict::of_state(TASK, &episode.task);
    let runtime_verdict = TaskVerdict::of_report(TASK, &report);
    eprintln!("  trainer {trainer_verdict}; runtime {runtime_verdict}");
    assert_eq!(trainer_verdict.success, runtime_verdict.success);
    assert_eq!(trainer_verdict.fallen, runtime_verdict.fallen);
    assert_eq!(trainer_verdict.events, runtime_verdict.events);
    assert_eq!(episode.task.success_latched, report.success_latched);
    assert!((episode.task.hold_s - report.hold_s).abs() <= 1.0 / 240.0 + 1e-12);
    assert!((episode.task.t_s - report.t_s).abs() < 1e-9);
    // Survival: the trainer ends an episode early on a fall — the task layer's, or the tilt
    // test, which the runtime's safety layer applies at the same threshold (damping at the
    // tick that reads the tilted state). Its tracking-loss terminations have no runtime
    // counterpart: the test's policy and reference must not trigger them.
    let damped_at = summary.damping.map(|(tick, _)| tick as usize);
    if episode.terminated {
        let tilt = summary.damping == Some((k_end as u64, runtime::log::DampingReason::Tilt));
        assert!(
            report.fallen || tilt,
            "the trainer ended at step {k_end} by tracking loss (runtime damping {:?})",
            summary.damping
        );
        assert!(damped_at.is_none_or(|t| t >= k_end));
    } else {
        assert!(!report.fallen && damped_at.is_none_or(|t| t >= k_end));
    }

    // The runtime's verdict from its log alone is the in-process task layer's.
    let bytes = std::fs::read(&log).expect("log");
    let from_log = app::evaluate_log(&bytes, "run.log", TASK, Some(&spec)).expect("eval");
    assert_eq!(Some(&from_log.task), summary.verdict.as_ref());
    assert_eq!(from_log.judged_from, app::Judged::TaskLayerReport);
    assert_eq!(
        from_log.damping.as_ref().map(|d| d.tick),
        summary.damping.map(|(t, _)| t)
    );
    assert_eq!(
        from_log.survived,
        Some(
            summary.damping.is_none()
                && summary.verdict.as_ref().and_then(|v| v.fallen) == Some(false)
        )
    );
    let spec_verdict = from_log.spec.expect("spec verdict");
    assert!(
        !spec_verdict.covers_episode,
        "this test's episode is shorter than the spec's"
    );
    assert_eq!(spec_verdict.horizon_s, TAU_S + spec.after_release_s());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn the_runtime_and_the_trainer_evaluation_agree_on_the_same_seed_fresh_weights() {
    agree(3, 1.0);
}

#[test]
fn the_runtime_and_the_trainer_evaluation_agree_on_the_same_seed_ten_times_the_head() {
    agree(3, 10.0);
}

#[test]
fn a_log_whose_reports_contradict_its_observations_is_refused() {
    let d = dir("tamper");
    let (_, reference) = crouch(&d);
    let policy = d.join("p.onnx");
    export(&tiny_policy(TASK, 5, 1.0), Some(0.5), None, &policy);
    let log = d.join("run.log");
    let s = app::run(&RunOptions {
        reference: Some(reference),
        duration_s: Some(0.5),
        ..RunOptions::sim(TASK, policy, log.clone())
    })
    .expect("run");
    let (meta, mut recs) = read_log(&log);
    let bytes = std::fs::read(&log).expect("log");
    let v = app::evaluate_log(&bytes, "run.log", TASK, None).expect("eval");
    assert_eq!(Some(&v.task), s.verdict.as_ref());
    // A report that claims a hold the next observation does not show.
    let mut tampered = runtime::log::LogWriter::new(Vec::new(), &meta).expect("log");
    if let Some(t) = recs[5].task.as_mut() {
        t.hold_s = 1.0;
    }
    for r in &recs {
        tampered.write(r).expect("write");
    }
    let e = app::evaluate_log(&tampered.into_inner(), "tampered.log", TASK, None)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("tick 6") && e.contains("hold_progress"), "{e}");
    // Another task than the log's is refused by name.
    let e = app::evaluate_log(&bytes, "run.log", Task::Football, None)
        .expect_err("wrong task")
        .to_string();
    assert!(e.contains("is a run of `box-jump`, not `football`"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}
