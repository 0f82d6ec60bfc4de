//! The controller core: one fixed-step tick, `no_std` and allocation-free.
//!
//! Each tick: check the state (watchdog, NaN/inf, base estimate, tilt, joint velocity, e-stop)
//! → build the observation through the shared contract (proprioception, the task block given
//! by the caller, the reference block with its τ-conditioned masking) → run the policy → map
//! the action to clamped joint targets → the motor command. Any fault enters **damping**
//! (kp = 0, kd > 0), which the controller never leaves by itself; the reason is recorded.
//! Time is the tick count × the control period (an injected clock: no wall time is read).

use g1_model::contract::{
    self, ACTION_DIM, Layout, MAX_OBS_DIM, Proprio, ReferenceBlock, ReferenceClock,
    ReferenceTargets, TiltRule,
};
use g1_model::kinematics::{Frame, hands_feet};
use g1_model::task::Task;
use g1_model::{CONTROL_DT_S, JOINTS, NUM_JOINTS, pose};
use hal::{LowCommand, LowState, Mode, MotorCommand};

use crate::log::{DampingReason, Safety, TickRecord};

/// A policy failed to produce an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PolicyFault;

/// The policy as the controller sees it.
pub trait Policy {
    /// Map an observation to a normalised action. Must not allocate in steady state.
    fn infer(&mut self, obs: &[f32], action: &mut [f32; ACTION_DIM]) -> Result<(), PolicyFault>;
}

/// Controller settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// Task (selects the observation layout).
    pub task: Task,
    /// Release time τ, s: the reference block is zeroed from then on.
    pub tau_s: f64,
    /// Duration of the reference, s (for the phase).
    pub reference_duration_s: f64,
    /// Ticks without a fresh state before damping (3 ticks = 100 ms at 30 Hz).
    pub watchdog_ticks: u32,
    /// Damping below this pelvis uprightness (world-z of the body z axis; 0.5 = 60° tilt), or,
    /// under [`TiltRule::FollowReference`], below this cosine of the tilt from the reference.
    pub min_uprightness: f32,
    /// Which tilt test damps: the policy file's `tracc.tilt_rule`, the rule the policy was
    /// trained under.
    pub tilt_rule: TiltRule,
    /// Damping above this multiple of a joint's velocity limit.
    pub velocity_limit_factor: f32,
    /// kd of the damping mode, N·m·s/rad (Unitree's damping command uses 8).
    pub damping_kd: f32,
    /// The observation's reference block: the policy file's (its layout version).
    pub reference_block: ReferenceBlock,
}

impl ControllerConfig {
    /// Defaults for a task and release time.
    pub fn new(task: Task, tau_s: f64) -> ControllerConfig {
        ControllerConfig {
            task,
            tau_s,
            reference_duration_s: tau_s.max(CONTROL_DT_S),
            watchdog_ticks: 3,
            min_uprightness: 0.5,
            tilt_rule: TiltRule::for_task(task),
            velocity_limit_factor: 1.5,
            damping_kd: 8.0,
            reference_block: ReferenceBlock::Method,
        }
    }
}

/// A standing reference: hold the pelvis where it started and the hands and feet where the
/// default standing pose puts them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StandingReference {
    /// Reference targets in the world.
    pub targets: ReferenceTargets,
}

impl StandingReference {
    /// The standing pose at the pelvis pose of `state`.
    pub fn at(state: &LowState) -> StandingReference {
        let p = state.base.pelvis_in_world_m.map(f64::from);
        let q = state.imu.quat_wxyz.map(f64::from);
        // Keep only the heading of the current orientation: the reference stands upright.
        let h = contract::heading_rad(&q);
        let upright = [libm::cos(0.5 * h), 0.0, 0.0, libm::sin(0.5 * h)];
        let root = [p[0], p[1], pose::DEFAULT_STANDING.pelvis_in_world_m[2]];
        let frame = Frame {
            pos_m: root,
            quat_wxyz: upright,
        };
        StandingReference {
            targets: ReferenceTargets {
                root_in_world_m: root,
                root_quat_wxyz: upright,
                hands_feet_in_world_m: hands_feet(&frame, &pose::DEFAULT_STANDING.q_rad),
                q_rad: pose::DEFAULT_STANDING.q_rad,
                dq_rad_s: [0.0; NUM_JOINTS],
            },
        }
    }
}

/// The controller.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    layout: Layout,
    obs: [f32; MAX_OBS_DIM],
    prev_action: [f32; ACTION_DIM],
    last_command: LowCommand,
    tick: u64,
    last_state_tick: Option<u64>,
    stale: u32,
    safety: Safety,
    reference: Option<StandingReference>,
    external: Option<ReferenceTargets>,
    kp: [f32; NUM_JOINTS],
    kd: [f32; NUM_JOINTS],
}

impl Controller {
    /// A controller that has not seen a state yet.
    pub fn new(cfg: ControllerConfig) -> Controller {
        Controller {
            layout: Layout::with_reference(cfg.task, cfg.reference_block),
            obs: [0.0; MAX_OBS_DIM],
            prev_action: [0.0; ACTION_DIM],
            last_command: LowCommand::damping(0, cfg.damping_kd),
            tick: 0,
            last_state_tick: None,
            stale: 0,
            safety: Safety::Running,
            reference: None,
            external: None,
            kp: core::array::from_fn(|i| JOINTS[i].kp() as f32),
            kd: core::array::from_fn(|i| JOINTS[i].kd() as f32),
            cfg,
        }
    }

    /// Follow these reference targets (world frame) from the next tick on, instead of the
    /// standing pose; the caller updates them every tick from its reference motion.
    pub fn set_reference(&mut self, targets: Option<ReferenceTargets>) {
        self.external = targets;
    }

    /// The observation layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }
    /// The safety state.
    pub fn safety(&self) -> Safety {
        self.safety
    }
    /// Controller time of the next tick, s.
    pub fn time_s(&self) -> f64 {
        self.tick as f64 * CONTROL_DT_S
    }

    fn damp(&mut self, reason: DampingReason) {
        if self.safety == Safety::Running {
            self.safety = Safety::Damping(reason);
        }
    }

    /// Enter damping for a fault outside the tick — the backend refused or failed to send the
    /// command just computed (`CommandFailed`) — from now on (the first reason stays: damping
    /// is never left). Returns the safety state, for the tick's record.
    pub fn fault(&mut self, reason: DampingReason) -> Safety {
        self.damp(reason);
        self.last_command = LowCommand::damping(self.last_command.tick, self.cfg.damping_kd);
        self.safety
    }

    /// Run one tick. `state` is the state read this tick (`None` if the read failed); the task
    /// block (`layout().task_dim()` values) is computed by the caller from the scene. The
    /// record is filled with everything that happened; the command to write is `rec.command`.
    pub fn tick<P: Policy>(
        &mut self,
        state: Option<&LowState>,
        task_obs: &[f32],
        estop: bool,
        policy: &mut P,
        rec: &mut TickRecord,
    ) {
        let t_s = self.time_s();
        rec.tick = self.tick;
        rec.t_ns = libm::round(t_s * 1e9) as u64;
        rec.state = state.copied();
        rec.estop = estop;
        // Filled by the caller after the command ran, where its backend has a task layer.
        rec.task = None;
        // Set by the caller from what its link failed at this tick.
        rec.link_faults = 0;
        rec.obs.clear();
        rec.action = [0.0; ACTION_DIM];
        self.tick += 1;

        if estop {
            self.damp(DampingReason::EStop);
        }
        // Watchdog: a state is fresh if its source tick advanced.
        let fresh = match (state, self.last_state_tick) {
            (Some(s), Some(last)) => s.tick > last,
            (Some(_), None) => true,
            (None, _) => false,
        };
        if fresh {
            self.stale = 0;
        } else {
            self.stale += 1;
            if self.stale > self.cfg.watchdog_ticks {
                self.damp(DampingReason::StaleState);
            }
        }
        if let (true, Some(s)) = (fresh, state) {
            self.last_state_tick = Some(s.tick);
            self.check_state(s, t_s);
        }
        if let Safety::Damping(_) = self.safety {
            self.last_command =
                LowCommand::damping(state.map_or(0, |s| s.tick), self.cfg.damping_kd);
            rec.command = self.last_command;
            rec.safety = self.safety;
            return;
        }
        let Some(s) = state.filter(|_| fresh) else {
            // Within the watchdog bound: repeat the last command.
            rec.command = self.last_command;
            rec.safety = self.safety;
            return;
        };
        match self.run_policy(s, t_s, task_obs, policy, rec) {
            Ok(()) => {}
            Err(reason) => {
                self.damp(reason);
                self.last_command = LowCommand::damping(s.tick, self.cfg.damping_kd);
            }
        }
        rec.command = self.last_command;
        rec.safety = self.safety;
    }

    /// The reference followed now: the caller's, else the standing pose taken at the first
    /// state.
    fn targets(&mut self, s: &LowState) -> ReferenceTargets {
        let standing = *self
            .reference
            .get_or_insert_with(|| StandingReference::at(s));
        self.external.unwrap_or(standing.targets)
    }

    fn check_state(&mut self, s: &LowState, t_s: f64) {
        if let Some(group) = s.first_non_finite() {
            let code = match group {
                "motors" => 0,
                "imu" => 1,
                _ => 2,
            };
            self.damp(DampingReason::NonFiniteState(code));
            return;
        }
        if s.base.valid == 0 {
            self.damp(DampingReason::NoBaseEstimate);
            return;
        }
        let reference_quat = self.targets(s).root_quat_wxyz;
        let active = t_s < self.cfg.tau_s;
        if self.cfg.tilt_rule.is_fault(
            &s.imu.quat_wxyz.map(f64::from),
            &reference_quat,
            active,
            f64::from(self.cfg.min_uprightness),
        ) {
            self.damp(DampingReason::Tilt);
            return;
        }
        for (i, (m, j)) in s.motors.iter().zip(JOINTS.iter()).enumerate() {
            if m.dq_rad_s.abs() > self.cfg.velocity_limit_factor * j.velocity_limit_rad_s as f32 {
                self.damp(DampingReason::JointVelocity(i as u8));
                return;
            }
        }
    }

    fn run_policy<P: Policy>(
        &mut self,
        s: &LowState,
        t_s: f64,
        task_obs: &[f32],
        policy: &mut P,
        rec: &mut TickRecord,
    ) -> Result<(), DampingReason> {
        let l = self.layout;
        if task_obs.len() != l.task_dim() {
            return Err(DampingReason::TaskObservation);
        }
        let targets = self.targets(s);
        let quat = s.imu.quat_wxyz.map(f64::from);
        let pelvis = s.base.pelvis_in_world_m.map(f64::from);
        let q: [f64; NUM_JOINTS] = core::array::from_fn(|i| f64::from(s.motors[i].q_rad));
        let p = Proprio {
            root_pos_in_world_m: pelvis,
            root_quat_wxyz: quat,
            root_lin_vel_in_body_m_s: contract::rotate_inverse(
                &quat,
                &s.base.lin_vel_in_world_m_s.map(f64::from),
            ),
            root_ang_vel_in_body_rad_s: s.imu.gyro_rad_s.map(f64::from),
            q_rad: q,
            dq_rad_s: core::array::from_fn(|i| f64::from(s.motors[i].dq_rad_s)),
            prev_action: self.prev_action,
        };
        let obs = &mut self.obs[..l.obs_dim()];
        let clock = ReferenceClock {
            t_s,
            tau_s: self.cfg.tau_s,
            duration_s: self.cfg.reference_duration_s,
        };
        let robot = ReferenceTargets {
            root_in_world_m: pelvis,
            root_quat_wxyz: quat,
            hands_feet_in_world_m: hands_feet(
                &Frame {
                    pos_m: pelvis,
                    quat_wxyz: quat,
                },
                &q,
            ),
            q_rad: q,
            dq_rad_s: p.dq_rad_s,
        };
        contract::write_observation(&l, &p, task_obs, &clock, &targets, &robot, obs).map_err(
            |(block, _)| match block {
                contract::Block::Proprio => DampingReason::NonFiniteState(0),
                contract::Block::Task => DampingReason::TaskObservation,
                contract::Block::Reference => DampingReason::NonFiniteState(2),
            },
        )?;
        // The heapless buffer holds MAX_OBS_DIM ≥ obs_dim values, so this cannot fail.
        let _ = rec.obs.extend_from_slice(obs);

        let mut action = [0f32; ACTION_DIM];
        policy
            .infer(obs, &mut action)
            .map_err(|PolicyFault| DampingReason::PolicyFault)?;
        let mut q_target = [0f64; NUM_JOINTS];
        contract::action_to_targets(&action, &mut q_target)
            .map_err(|_| DampingReason::PolicyFault)?;
        rec.action = action;
        self.prev_action = action;
        self.last_command = LowCommand {
            tick: s.tick,
            mode: Mode::Enabled,
            motors: core::array::from_fn(|i| MotorCommand {
                q_target_rad: q_target[i] as f32,
                dq_target_rad_s: 0.0,
                kp: self.kp[i],
                kd: self.kd[i],
                tau_ff_nm: 0.0,
            }),
        };
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A policy that returns a fixed action (the controller logic is what is tested here; the
    /// exported ONNX policy runs in the end-to-end tests).
    struct Constant(f32);
    impl Policy for Constant {
        fn infer(
            &mut self,
            _obs: &[f32],
            action: &mut [f32; ACTION_DIM],
        ) -> Result<(), PolicyFault> {
            action.fill(self.0);
            Ok(())
        }
    }

    fn standing(tick: u64) -> LowState {
        let mut s = LowState {
            tick,
            ..Default::default()
        };
        for (m, q) in s.motors.iter_mut().zip(pose::DEFAULT_STANDING.q_rad) {
            m.q_rad = q as f32;
        }
        s.imu.quat_wxyz = [1.0, 0.0, 0.0, 0.0];
        s.base.pelvis_in_world_m = [0.0, 0.0, 0.78];
        s.base.valid = 1;
        s
    }

    fn record() -> TickRecord {
        TickRecord::default()
    }

    fn run(c: &mut Controller, states: &[Option<LowState>]) -> TickRecord {
        let mut rec = record();
        let task = [0f32; 10];
        for s in states {
            c.tick(
                s.as_ref(),
                &task[..c.layout().task_dim()],
                false,
                &mut Constant(0.5),
                &mut rec,
            );
        }
        rec
    }

    #[test]
    fn runs_the_policy_and_masks_the_reference_from_tau() {
        let mut c = Controller::new(ControllerConfig::new(Task::BoxJump, 2.0 * CONTROL_DT_S));
        let rec = run(&mut c, &[Some(standing(1))]);
        assert_eq!(rec.safety, Safety::Running);
        let r0 = c.layout().reference_offset();
        assert_eq!(rec.obs[r0], 1.0, "reference active before τ");
        let knee = &JOINTS[3];
        let want = (pose::DEFAULT_STANDING.q_rad[3] + 0.5 * knee.action_scale()) as f32;
        assert_eq!(rec.command.motors[3].q_target_rad, want);
        assert_eq!(rec.command.motors[3].kp, knee.kp() as f32);
        let rec = run(&mut c, &[Some(standing(2)), Some(standing(3))]);
        assert!(rec.obs[r0..].iter().all(|&x| x == 0.0), "masked at t = τ");
        assert_eq!(rec.obs[r0 - 1], 0.0);
        assert_eq!(rec.obs.len(), c.layout().obs_dim());
    }

    #[test]
    fn an_external_reference_replaces_the_standing_pose() {
        let mut c = Controller::new(ControllerConfig::new(Task::Flat, 1.0));
        let mut targets = StandingReference::at(&standing(1)).targets;
        targets.root_in_world_m[0] += 0.25;
        c.set_reference(Some(targets));
        let rec = run(&mut c, &[Some(standing(1))]);
        let r0 = c.layout().reference_offset();
        assert_eq!(
            rec.obs[r0 + 3],
            0.25,
            "root offset ahead in the heading frame"
        );
    }

    #[test]
    fn nan_state_enters_damping_for_good() {
        let mut c = Controller::new(ControllerConfig::new(Task::Flat, 1.0));
        let mut bad = standing(2);
        bad.motors[4].dq_rad_s = f32::NAN;
        let rec = run(&mut c, &[Some(standing(1)), Some(bad)]);
        assert_eq!(
            rec.safety,
            Safety::Damping(DampingReason::NonFiniteState(0))
        );
        assert!(
            rec.command
                .motors
                .iter()
                .all(|m| m.kp == 0.0 && m.kd == 8.0)
        );
        let rec = run(&mut c, &[Some(standing(3)), Some(standing(4))]);
        assert_eq!(
            rec.safety,
            Safety::Damping(DampingReason::NonFiniteState(0)),
            "never leaves damping"
        );
        assert!(rec.obs.is_empty());
    }

    #[test]
    fn watchdog_repeats_then_damps() {
        let mut c = Controller::new(ControllerConfig::new(Task::Flat, 1.0));
        let first = run(&mut c, &[Some(standing(1))]);
        // Up to 3 ticks without a fresh state: the last command is repeated.
        let rec = run(&mut c, &[None, Some(standing(1)), None]);
        assert_eq!(rec.safety, Safety::Running);
        assert_eq!(rec.command, first.command);
        let rec = run(&mut c, &[None]);
        assert_eq!(rec.safety, Safety::Damping(DampingReason::StaleState));
    }

    #[test]
    fn tilt_velocity_estop_and_missing_base_each_damp() {
        let s = core::f32::consts::FRAC_1_SQRT_2;
        let mut tilted = standing(2);
        tilted.imu.quat_wxyz = [s, s, 0.0, 0.0]; // 90° roll
        let mut fast = standing(2);
        fast.motors[20].dq_rad_s = 40.0; // wrist pitch limit 22 rad/s
        let mut blind = standing(2);
        blind.base.valid = 0;
        for (state, reason) in [
            (tilted, DampingReason::Tilt),
            (fast, DampingReason::JointVelocity(20)),
            (blind, DampingReason::NoBaseEstimate),
        ] {
            let mut c = Controller::new(ControllerConfig::new(Task::Flat, 1.0));
            let rec = run(&mut c, &[Some(standing(1)), Some(state)]);
            assert_eq!(rec.safety, Safety::Damping(reason));
        }
        let mut c = Controller::new(ControllerConfig::new(Task::Flat, 1.0));
        let mut rec = record();
        c.tick(
            Some(&standing(1)),
            &[0.0],
            true,
            &mut Constant(0.0),
            &mut rec,
        );
        assert_eq!(rec.safety, Safety::Damping(DampingReason::EStop));
    }

    #[test]
    fn the_tilt_rule_follows_an_inverted_reference_until_release() {
        let inverted_quat = [0.0f32, 1.0, 0.0, 0.0];
        let mut inverted = standing(2);
        inverted.imu.quat_wxyz = inverted_quat;
        // Absolute (kick, box jump, …): an inverted pelvis damps.
        let mut c = Controller::new(ControllerConfig::new(Task::BoxJump, 1.0));
        let rec = run(&mut c, &[Some(standing(1)), Some(inverted)]);
        assert_eq!(rec.safety, Safety::Damping(DampingReason::Tilt));
        // Follow the reference (handstand): inverted with an inverted reference runs on …
        let mut cfg = ControllerConfig::new(Task::Handstand, 3.0 * CONTROL_DT_S);
        assert_eq!(cfg.tilt_rule, TiltRule::FollowReference);
        let mut c = Controller::new(cfg);
        let mut flipped = StandingReference::at(&standing(1)).targets;
        flipped.root_quat_wxyz = [0.0, 1.0, 0.0, 0.0];
        c.set_reference(Some(flipped));
        let rec = run(&mut c, &[Some(inverted), Some(standing(3))]);
        assert_eq!(
            rec.safety,
            Safety::Damping(DampingReason::Tilt),
            "upright against it"
        );
        let mut c = Controller::new(cfg);
        c.set_reference(Some(flipped));
        let mut later = inverted;
        let mut states = Vec::new();
        for tick in 1..=5 {
            later.tick = tick;
            states.push(Some(later));
        }
        let rec = run(&mut c, &states);
        assert_eq!(
            rec.safety,
            Safety::Running,
            "inverted with the reference, then past τ"
        );
        // … and from τ on there is no tilt test even against an upright reference.
        cfg.tau_s = 0.0;
        let mut c = Controller::new(cfg);
        let rec = run(&mut c, &states[..2]);
        assert_eq!(rec.safety, Safety::Running);
    }

    #[test]
    fn a_failed_command_write_damps_from_then_on() {
        let mut c = Controller::new(ControllerConfig::new(Task::Flat, 1.0));
        let rec = run(&mut c, &[Some(standing(1))]);
        assert_eq!(rec.safety, Safety::Running);
        assert_eq!(
            c.fault(DampingReason::CommandFailed),
            Safety::Damping(DampingReason::CommandFailed)
        );
        let rec = run(&mut c, &[Some(standing(2))]);
        assert_eq!(rec.safety, Safety::Damping(DampingReason::CommandFailed));
        assert!(
            rec.command
                .motors
                .iter()
                .all(|m| m.kp == 0.0 && m.kd == 8.0)
        );
        // The first reason stays.
        c.fault(DampingReason::EStop);
        assert_eq!(c.safety(), Safety::Damping(DampingReason::CommandFailed));
    }

    #[test]
    fn policy_faults_and_bad_task_blocks_damp() {
        struct Nan;
        impl Policy for Nan {
            fn infer(&mut self, _: &[f32], a: &mut [f32; ACTION_DIM]) -> Result<(), PolicyFault> {
                a[0] = f32::NAN;
                Ok(())
            }
        }
        let mut c = Controller::new(ControllerConfig::new(Task::Flat, 1.0));
        let mut rec = record();
        c.tick(Some(&standing(1)), &[0.0], false, &mut Nan, &mut rec);
        assert_eq!(rec.safety, Safety::Damping(DampingReason::PolicyFault));
        let mut c = Controller::new(ControllerConfig::new(Task::Football, 1.0));
        c.tick(
            Some(&standing(1)),
            &[0.0; 3],
            false,
            &mut Constant(0.0),
            &mut rec,
        );
        assert_eq!(rec.safety, Safety::Damping(DampingReason::TaskObservation));
    }
}
