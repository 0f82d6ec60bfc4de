//! Start-up and safety on the real robot, around the [`Controller`] (`no_std`,
//! allocation-free): the sequence the manufacturer's and published G1 deployers use
//! (`../shared/g1/hal.md`), and the manufacturer's termination set.
//!
//! ```text
//!  Passive ──Start──▶ Ramp ──(ramp_s)──▶ Hold ──A / enable──▶ Policy
//!  (zero torque)      (measured pose →    (default pose,     (the controller, its
//!                      default pose)       PD)                 reference re-anchored)
//!        any phase ──trigger──▶ Damping (kp 0, kd 8), never left by itself
//! ```
//!
//! - **Operator.** Start and enable are *rising edges* of the remote's Start and A buttons
//!   (a button already held when the first state arrives does nothing) or the terminal's
//!   keys ([`crate::log::operator`]). Enable is accepted only in Hold.
//! - **Triggers** (checked on every fresh state in every phase, before the policy runs): the
//!   remote's e-stop buttons (Select or B; L2+B contains B), the terminal's or a signal's e-stop
//!   (`estop`), tilt > 1 rad (acos of the body z axis' world z), any |dq| > 10 rad/s, any
//!   |gyro| > 6 rad/s, a winding > 120 °C, a casing > 85 °C, a NaN or infinity, and no fresh
//!   state for more than [`DeployConfig::watchdog_ticks`] ticks once the first state came.
//!   In Policy the controller's own checks (its tilt rule, its velocity bound, the base
//!   estimate, policy faults) apply as well. The manufacturer's watchdog is 1 s without a
//!   state; this one is 100 ms (3 ticks at 30 Hz), the controller's, because a policy that
//!   acts on a 100 ms-old state is already unsafe.
//! - **Re-anchoring.** The reference was recorded in its own world frame; at enable it is moved
//!   (about the vertical) so that its first frame's pelvis position and heading are the robot's
//!   current ones ([`Anchor`]); the policy's clock starts at 0 then.
//!
//! Every input the supervisor reacts to is in the tick record (the state with its remote
//! buttons, the terminal bits, the e-stop flag), so a deploy log replays bit for bit.

use g1_model::contract::{self, ReferenceTargets};
use g1_model::{CONTROL_DT_S, JOINTS, NUM_JOINTS, pose};
use hal::unitree::button;
use hal::{LowCommand, LowState, Mode, MotorCommand};

use crate::controller::{Controller, ControllerConfig, Policy};
use crate::log::{DampingReason, Safety, TickRecord, operator};

/// The deploy rules' numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeployConfig {
    /// Duration of the linear ramp from the measured pose to the default pose, s (published
    /// deployers use 2–3 s).
    pub ramp_s: f64,
    /// Ticks without a fresh state before damping, once the first state came.
    pub watchdog_ticks: u32,
    /// Damping above this tilt of the pelvis from upright, rad.
    pub max_tilt_rad: f64,
    /// Damping above this speed of any joint, rad/s.
    pub max_joint_speed_rad_s: f32,
    /// Damping above this angular speed of the pelvis about any axis, rad/s.
    pub max_gyro_rad_s: f32,
    /// Damping above this winding temperature, °C.
    pub max_winding_c: i16,
    /// Damping above this casing temperature, °C.
    pub max_casing_c: i16,
    /// kd of the damping command, N·m·s/rad.
    pub damping_kd: f32,
    /// Remote buttons that e-stop (any of them).
    pub estop_buttons: u16,
    /// The remote's start button.
    pub start_button: u16,
    /// The remote's enable button.
    pub enable_button: u16,
}

impl Default for DeployConfig {
    /// The manufacturer's G1 termination set (`hal.md`), Start / A / Select-or-B as in the
    /// published deployers, a 2.5 s ramp (the middle of their 2–3 s), kd 8 damping.
    fn default() -> Self {
        DeployConfig {
            ramp_s: 2.5,
            watchdog_ticks: 3,
            max_tilt_rad: 1.0,
            max_joint_speed_rad_s: 10.0,
            max_gyro_rad_s: 6.0,
            max_winding_c: 120,
            max_casing_c: 85,
            damping_kd: 8.0,
            estop_buttons: button::SELECT | button::B,
            start_button: button::START,
            enable_button: button::A,
        }
    }
}

impl DeployConfig {
    /// Ticks of the ramp (at least 1).
    pub fn ramp_ticks(&self) -> u32 {
        (libm::round(self.ramp_s / CONTROL_DT_S) as u32).max(1)
    }
}

/// A rigid motion about the vertical: rotate by `yaw_rad` about the world z axis through the
/// origin, then translate by `shift_m` (x, y). Moves a reference recorded elsewhere onto the
/// robot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Anchor {
    /// Rotation about world z, rad.
    pub yaw_rad: f64,
    /// Translation in the world's x and y, m.
    pub shift_m: [f64; 2],
}

impl Anchor {
    /// The anchor that maps a reference's first pelvis pose (`from_m`, `from_quat_wxyz`) onto
    /// the robot's (`to_m`, `to_quat_wxyz`) in position (x, y) and heading.
    pub fn between(
        from_m: &[f64; 3],
        from_quat_wxyz: &[f64; 4],
        to_m: &[f64; 3],
        to_quat_wxyz: &[f64; 4],
    ) -> Anchor {
        let yaw_rad = contract::heading_rad(to_quat_wxyz) - contract::heading_rad(from_quat_wxyz);
        let (s, c) = (libm::sin(yaw_rad), libm::cos(yaw_rad));
        let rotated = [c * from_m[0] - s * from_m[1], s * from_m[0] + c * from_m[1]];
        Anchor {
            yaw_rad,
            shift_m: [to_m[0] - rotated[0], to_m[1] - rotated[1]],
        }
    }

    /// A world point moved by the anchor.
    pub fn point(&self, p: &[f64; 3]) -> [f64; 3] {
        let (s, c) = (libm::sin(self.yaw_rad), libm::cos(self.yaw_rad));
        [
            c * p[0] - s * p[1] + self.shift_m[0],
            s * p[0] + c * p[1] + self.shift_m[1],
            p[2],
        ]
    }

    /// Reference targets moved by the anchor (positions, and the orientation turned by the yaw).
    pub fn targets(&self, t: &ReferenceTargets) -> ReferenceTargets {
        let h = 0.5 * self.yaw_rad;
        let yaw = [libm::cos(h), 0.0, 0.0, libm::sin(h)];
        ReferenceTargets {
            root_in_world_m: self.point(&t.root_in_world_m),
            root_quat_wxyz: quat_mul(&yaw, &t.root_quat_wxyz),
            hands_feet_in_world_m: t.hands_feet_in_world_m.map(|p| self.point(&p)),
            q_rad: t.q_rad,
            dq_rad_s: t.dq_rad_s,
        }
    }
}

fn quat_mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Where the start-up is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// Zero torque until the operator starts.
    Passive,
    /// Ramping to the default pose (`k` of the ramp's ticks done).
    Ramp {
        /// Ticks done.
        k: u32,
    },
    /// Holding the default pose until the operator enables the policy.
    Hold,
    /// The policy runs.
    Policy,
    /// Damping, never left by itself.
    Damping(DampingReason),
}

/// The supervisor: owns the controller it starts at enable.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: DeployConfig,
    ctl_cfg: ControllerConfig,
    controller: Controller,
    phase: Phase,
    tick: u64,
    last_state_tick: Option<u64>,
    stale: u32,
    prev_buttons: Option<u16>,
    prev_operator: u8,
    ramp_from_q: [f32; NUM_JOINTS],
    reference_origin: Option<([f64; 3], [f64; 4])>,
    anchor: Anchor,
    enabled_at: Option<u64>,
}

impl Supervisor {
    /// A supervisor in Passive. `reference_origin` is the reference motion's first pelvis pose
    /// (position, quaternion wxyz) in its own frame (`None`: the standing reference, which the
    /// controller takes where the robot is at enable).
    pub fn new(
        cfg: DeployConfig,
        ctl_cfg: ControllerConfig,
        reference_origin: Option<([f64; 3], [f64; 4])>,
    ) -> Supervisor {
        Supervisor {
            cfg,
            ctl_cfg,
            controller: Controller::new(ctl_cfg),
            phase: Phase::Passive,
            tick: 0,
            last_state_tick: None,
            stale: 0,
            prev_buttons: None,
            prev_operator: 0,
            ramp_from_q: [0.0; NUM_JOINTS],
            reference_origin,
            anchor: Anchor::default(),
            enabled_at: None,
        }
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The anchor set at enable (identity before).
    pub fn anchor(&self) -> Anchor {
        self.anchor
    }

    /// The policy's clock: time since enable, s (0 before) — sample the reference at this.
    pub fn policy_time_s(&self) -> f64 {
        match self.phase {
            Phase::Policy => self.controller.time_s(),
            _ => 0.0,
        }
    }

    /// The supervisor tick the policy was enabled at.
    pub fn enabled_at(&self) -> Option<u64> {
        self.enabled_at
    }

    /// The controller (its layout, its time).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    fn damp(&mut self, reason: DampingReason) {
        if !matches!(self.phase, Phase::Damping(_)) {
            self.phase = Phase::Damping(reason);
        }
    }

    /// The first trigger a fresh state fires, if any.
    fn trigger(&self, s: &LowState) -> Option<DampingReason> {
        if let Some(group) = s.first_non_finite() {
            return Some(DampingReason::NonFiniteState(match group {
                "motors" => 0,
                "imu" => 1,
                _ => 2,
            }));
        }
        if s.robot.remote_buttons & self.cfg.estop_buttons != 0 {
            return Some(DampingReason::RemoteEStop);
        }
        let up = contract::uprightness(&s.imu.quat_wxyz.map(f64::from));
        if libm::acos(up.clamp(-1.0, 1.0)) > self.cfg.max_tilt_rad {
            return Some(DampingReason::Tilt);
        }
        for (i, m) in s.motors.iter().enumerate() {
            if m.dq_rad_s.abs() > self.cfg.max_joint_speed_rad_s {
                return Some(DampingReason::JointVelocity(i as u8));
            }
        }
        if s.imu
            .gyro_rad_s
            .iter()
            .any(|w| w.abs() > self.cfg.max_gyro_rad_s)
        {
            return Some(DampingReason::AngularVelocity);
        }
        for (i, m) in s.motors.iter().enumerate() {
            if m.temp_winding_c > self.cfg.max_winding_c {
                return Some(DampingReason::WindingTemperature(i as u8));
            }
            if m.temp_casing_c > self.cfg.max_casing_c {
                return Some(DampingReason::CasingTemperature(i as u8));
            }
        }
        None
    }

    /// The hold command: default pose (or the ramp's blend), the controller's PD gains.
    fn pose_command(&self, tick: u64, alpha: f32) -> LowCommand {
        LowCommand {
            tick,
            mode: Mode::Enabled,
            motors: core::array::from_fn(|i| {
                let target = pose::DEFAULT_STANDING.q_rad[i] as f32;
                let from = self.ramp_from_q[i];
                MotorCommand {
                    q_target_rad: from + (target - from) * alpha,
                    dq_target_rad_s: 0.0,
                    kp: JOINTS[i].kp() as f32,
                    kd: JOINTS[i].kd() as f32,
                    tau_ff_nm: 0.0,
                }
            }),
        }
    }

    /// End the run: damping from the next command on (the run's duration is over, or the
    /// operator quit), so the motors never keep an active command unattended.
    pub fn finish(&mut self) {
        self.damp(DampingReason::RunEnded);
    }

    /// Enter damping for a fault outside the tick (the link refused the command just
    /// computed: `CommandFailed`) from the next command on, in any phase; returns the safety
    /// state for the tick's record (the first reason stays).
    pub fn fault(&mut self, reason: DampingReason) -> Safety {
        self.damp(reason);
        match self.phase {
            Phase::Damping(r) => Safety::Damping(r),
            _ => Safety::Running,
        }
    }

    /// Run one tick. `state` is this tick's read (`None`: none), `operator` the terminal's
    /// [`operator`] bits, `estop` a terminal or signal e-stop, `reference` the reference
    /// targets at [`Supervisor::policy_time_s`] in the reference's own frame (`None`: the
    /// standing reference). The command to send is `rec.command`.
    #[allow(clippy::too_many_arguments)]
    pub fn tick<P: Policy>(
        &mut self,
        state: Option<&LowState>,
        task_obs: &[f32],
        operator_bits: u8,
        estop: bool,
        reference: Option<ReferenceTargets>,
        policy: &mut P,
        rec: &mut TickRecord,
    ) {
        let tick = self.tick;
        self.tick += 1;
        let fresh = match (state, self.last_state_tick) {
            (Some(s), Some(last)) => s.tick != last,
            (Some(_), None) => true,
            (None, _) => false,
        };
        if fresh {
            self.stale = 0;
        } else if self.last_state_tick.is_some() {
            self.stale += 1;
            if self.stale > self.cfg.watchdog_ticks {
                self.damp(DampingReason::StaleState);
            }
        }
        let fresh_state = state.filter(|_| fresh);
        if estop {
            self.damp(DampingReason::EStop);
        }
        let (mut start, mut enable) = (false, false);
        if let Some(s) = fresh_state {
            self.last_state_tick = Some(s.tick);
            if let Some(reason) = self.trigger(s) {
                self.damp(reason);
            }
            let b = s.robot.remote_buttons;
            let rising = self.prev_buttons.map_or(0, |p| b & !p);
            self.prev_buttons = Some(b);
            start |= rising & self.cfg.start_button != 0;
            enable |= rising & self.cfg.enable_button != 0;
        }
        let op_rising = operator_bits & !self.prev_operator;
        self.prev_operator = operator_bits;
        start |= op_rising & operator::START != 0;
        enable |= op_rising & operator::ENABLE != 0;

        // Without the policy: no observation, no action, no task report.
        let idle = |rec: &mut TickRecord| {
            rec.task = None;
            rec.obs.clear();
            rec.action = [0.0; contract::ACTION_DIM];
        };
        let answer = state.map_or(0, |s| s.tick);
        // Transitions on this tick's inputs.
        match (self.phase, fresh_state) {
            (Phase::Passive, Some(s)) if start => {
                self.ramp_from_q = core::array::from_fn(|i| s.motors[i].q_rad);
                self.phase = Phase::Ramp { k: 0 };
            }
            (Phase::Hold, Some(s)) if enable => {
                self.controller = Controller::new(self.ctl_cfg);
                self.anchor = match self.reference_origin {
                    Some((p, q)) => Anchor::between(
                        &p,
                        &q,
                        &s.base.pelvis_in_world_m.map(f64::from),
                        &s.imu.quat_wxyz.map(f64::from),
                    ),
                    None => Anchor::default(),
                };
                self.enabled_at = Some(tick);
                self.phase = Phase::Policy;
            }
            _ => {}
        }
        match self.phase {
            Phase::Damping(reason) => {
                idle(rec);
                rec.command = LowCommand::damping(answer, self.cfg.damping_kd);
                rec.safety = Safety::Damping(reason);
            }
            Phase::Passive => {
                idle(rec);
                // Zero torque: every slot enabled with all gains and targets zero.
                rec.command = LowCommand {
                    tick: answer,
                    mode: Mode::Enabled,
                    motors: [MotorCommand::default(); NUM_JOINTS],
                };
                rec.safety = Safety::Passive;
            }
            Phase::Ramp { k } => {
                idle(rec);
                let n = self.cfg.ramp_ticks();
                let k = k + 1;
                rec.command = self.pose_command(answer, (k as f32 / n as f32).min(1.0));
                rec.safety = Safety::Ramp;
                self.phase = if k >= n {
                    Phase::Hold
                } else {
                    Phase::Ramp { k }
                };
            }
            Phase::Hold => {
                idle(rec);
                rec.command = self.pose_command(answer, 1.0);
                rec.safety = Safety::Hold;
            }
            Phase::Policy => {
                let anchor = self.anchor;
                self.controller
                    .set_reference(reference.map(|t| anchor.targets(&t)));
                self.controller
                    .tick(fresh_state, task_obs, false, policy, rec);
                if let Safety::Damping(reason) = rec.safety {
                    self.phase = Phase::Damping(reason);
                }
            }
        }
        // The record's clock and inputs are the supervisor's (under the policy the
        // observation's clock is the policy's).
        rec.tick = tick;
        rec.t_ns = libm::round(tick as f64 * CONTROL_DT_S * 1e9) as u64;
        rec.state = state.copied();
        rec.estop = estop;
        rec.operator = operator_bits;
        rec.link_faults = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::PolicyFault;
    use g1_model::contract::ACTION_DIM;
    use g1_model::task::Task;

    /// The flat task's block (its size; the values do not matter here).
    const TASK: [f32; 16] = [0.0; 16];

    struct Zero;
    impl Policy for Zero {
        fn infer(&mut self, _: &[f32], a: &mut [f32; ACTION_DIM]) -> Result<(), PolicyFault> {
            *a = [0.0; ACTION_DIM];
            Ok(())
        }
    }

    /// A robot hanging upright at `q` = the standing pose, status reported.
    fn state(tick: u64, buttons: u16) -> LowState {
        let mut s = LowState {
            tick,
            ..Default::default()
        };
        for (m, q) in s.motors.iter_mut().zip(pose::DEFAULT_STANDING.q_rad) {
            m.q_rad = (q + 0.3) as f32;
            m.temp_casing_c = 40;
            m.temp_winding_c = 45;
        }
        s.imu.quat_wxyz = [1.0, 0.0, 0.0, 0.0];
        s.imu.acc_m_s2 = [0.0, 0.0, 9.81];
        s.base.pelvis_in_world_m = [0.0, 0.0, 0.79];
        s.base.valid = 1;
        s.robot = hal::RobotStatus {
            robot_tick: tick as u32,
            remote_buttons: buttons,
            mode_machine: 6,
            reported: 1,
        };
        s
    }

    fn supervisor() -> Supervisor {
        Supervisor::new(
            DeployConfig::default(),
            ControllerConfig::new(Task::Flat, 2.0),
            None,
        )
    }

    /// Tick with a state whose buttons are `buttons`; returns the record.
    fn step(
        sup: &mut Supervisor,
        tick: u64,
        buttons: u16,
        f: impl Fn(&mut LowState),
    ) -> TickRecord {
        let mut s = state(tick, buttons);
        f(&mut s);
        let mut rec = TickRecord::default();
        sup.tick(
            Some(&s),
            &TASK[..g1_model::contract::Layout::new(Task::Flat).task_dim()],
            0,
            false,
            None,
            &mut Zero,
            &mut rec,
        );
        rec
    }

    /// Passive → Ramp → Hold → Policy through the remote; returns the next state tick.
    fn to_policy(sup: &mut Supervisor) -> u64 {
        let t = to_hold(sup);
        step(sup, t, button::A, |_| {});
        assert_eq!(sup.phase(), Phase::Policy);
        t + 1
    }

    /// Passive → Ramp → Hold through the remote; returns the next state tick.
    fn to_hold(sup: &mut Supervisor) -> u64 {
        step(sup, 0, 0, |_| {});
        step(sup, 1, button::START, |_| {});
        let mut t = 2;
        for _ in 0..DeployConfig::default().ramp_ticks() + 2 {
            step(sup, t, 0, |_| {});
            t += 1;
        }
        assert_eq!(sup.phase(), Phase::Hold);
        t
    }

    #[test]
    fn zero_torque_until_start_then_a_timed_ramp_then_hold_until_enable() {
        let mut sup = supervisor();
        // A held Start at the first state is not a press; A before the hold does nothing.
        let r = step(&mut sup, 0, button::START, |_| {});
        assert_eq!(r.safety, Safety::Passive);
        assert!(r.command.motors.iter().all(|m| m.kp == 0.0 && m.kd == 0.0));
        let r = step(&mut sup, 1, button::START | button::A, |_| {});
        assert_eq!((r.safety, sup.phase()), (Safety::Passive, Phase::Passive));
        step(&mut sup, 2, 0, |_| {});
        // Start pressed: the ramp runs ramp_ticks ticks from the measured pose.
        let n = DeployConfig::default().ramp_ticks();
        assert_eq!(n, 75);
        let r = step(&mut sup, 3, button::START, |_| {});
        assert_eq!(r.safety, Safety::Ramp);
        let from = pose::DEFAULT_STANDING.q_rad[3] as f32 + 0.3;
        let target = pose::DEFAULT_STANDING.q_rad[3] as f32;
        let first = r.command.motors[3].q_target_rad;
        assert!((first - (from + (target - from) / n as f32)).abs() < 1e-6);
        assert_eq!(r.command.motors[3].kp, JOINTS[3].kp() as f32);
        let mut last = r;
        for k in 1..n {
            // Enable during the ramp is ignored.
            last = step(
                &mut sup,
                3 + u64::from(k),
                button::A * (k % 2 == 0) as u16,
                |_| {},
            );
            assert_eq!(last.safety, Safety::Ramp, "tick {k}");
        }
        assert!((last.command.motors[3].q_target_rad - target).abs() < 1e-6);
        let r = step(&mut sup, 100, 0, |_| {});
        assert_eq!(r.safety, Safety::Hold);
        // Enable: the policy runs, its clock from 0, the observation built.
        let r = step(&mut sup, 101, button::A, |_| {});
        assert_eq!((r.safety, sup.phase()), (Safety::Running, Phase::Policy));
        assert!(!r.obs.is_empty());
        assert_eq!(sup.enabled_at(), Some(r.tick));
        assert!((sup.policy_time_s() - CONTROL_DT_S).abs() < 1e-12);
    }

    #[test]
    fn the_terminal_starts_and_enables_too() {
        let mut sup = supervisor();
        let mut rec = TickRecord::default();
        let mut t = 0;
        let mut go = |sup: &mut Supervisor, bits: u8, rec: &mut TickRecord| {
            sup.tick(
                Some(&state(t, 0)),
                &TASK[..g1_model::contract::Layout::new(Task::Flat).task_dim()],
                bits,
                false,
                None,
                &mut Zero,
                rec,
            );
            t += 1;
        };
        go(&mut sup, 0, &mut rec);
        go(&mut sup, operator::START, &mut rec);
        assert_eq!(rec.safety, Safety::Ramp);
        assert_eq!(rec.operator, operator::START);
        for _ in 0..80 {
            go(&mut sup, operator::START, &mut rec);
        }
        assert_eq!(rec.safety, Safety::Hold);
        go(&mut sup, operator::ENABLE, &mut rec);
        assert_eq!(rec.safety, Safety::Running);
    }

    #[test]
    fn each_trigger_damps_in_every_phase() {
        type Fault = fn(&mut LowState);
        let cases: [(Fault, DampingReason); 9] = [
            (
                |s| s.robot.remote_buttons = button::SELECT,
                DampingReason::RemoteEStop,
            ),
            (
                |s| s.robot.remote_buttons = button::L2 | button::B,
                DampingReason::RemoteEStop,
            ),
            (
                // 1.05 rad about x.
                |s| s.imu.quat_wxyz = [0.863_415_6, 0.504_527_5, 0.0, 0.0],
                DampingReason::Tilt,
            ),
            (
                |s| s.motors[4].dq_rad_s = -10.5,
                DampingReason::JointVelocity(4),
            ),
            (
                |s| s.imu.gyro_rad_s[2] = 6.5,
                DampingReason::AngularVelocity,
            ),
            (
                |s| s.motors[7].temp_winding_c = 121,
                DampingReason::WindingTemperature(7),
            ),
            (
                |s| s.motors[9].temp_casing_c = 86,
                DampingReason::CasingTemperature(9),
            ),
            (
                |s| s.motors[2].q_rad = f32::NAN,
                DampingReason::NonFiniteState(0),
            ),
            (
                |s| s.imu.gyro_rad_s[0] = f32::INFINITY,
                DampingReason::NonFiniteState(1),
            ),
        ];
        for (fault, reason) in cases {
            // In Passive, in Hold (after the ramp) and under the policy.
            for phase in 0..3 {
                let mut sup = supervisor();
                let t = match phase {
                    0 => {
                        step(&mut sup, 0, 0, |_| {});
                        1
                    }
                    1 => to_hold(&mut sup),
                    _ => to_policy(&mut sup),
                };
                let r = step(&mut sup, t, 0, fault);
                assert_eq!(
                    r.safety,
                    Safety::Damping(reason),
                    "{reason:?} in phase {phase}"
                );
                assert!(r.command.motors.iter().all(|m| m.kp == 0.0 && m.kd == 8.0));
                // Damping is never left: not by a clean state, not by the buttons.
                for k in 1..5 {
                    let r = step(&mut sup, t + k, button::START | button::A, |_| {});
                    assert_eq!(r.safety, Safety::Damping(reason));
                }
            }
        }
        // Just inside every bound: no damping.
        let mut sup = supervisor();
        let t = to_policy(&mut sup);
        let r = step(&mut sup, t, 0, |s| {
            s.motors[4].dq_rad_s = 9.9;
            s.imu.gyro_rad_s = [5.9, -5.9, 0.0];
            s.motors[7].temp_winding_c = 120;
            s.motors[9].temp_casing_c = 85;
        });
        assert_eq!(r.safety, Safety::Running);
    }

    #[test]
    fn the_watchdog_and_the_terminal_estop_damp() {
        // No state at all before the first: Passive waits (the robot may be booting).
        let mut sup = supervisor();
        let mut rec = TickRecord::default();
        for _ in 0..10 {
            sup.tick(
                None,
                &TASK[..g1_model::contract::Layout::new(Task::Flat).task_dim()],
                0,
                false,
                None,
                &mut Zero,
                &mut rec,
            );
        }
        assert_eq!(rec.safety, Safety::Passive);
        // Once states came, more than 3 ticks without a fresh one damp (a repeated tick is
        // not fresh).
        let t = to_policy(&mut sup);
        let s = state(t, 0);
        for k in 0..4 {
            sup.tick(
                Some(&s),
                &TASK[..g1_model::contract::Layout::new(Task::Flat).task_dim()],
                0,
                false,
                None,
                &mut Zero,
                &mut rec,
            );
            assert_eq!(rec.safety, Safety::Running, "stale tick {k}");
        }
        sup.tick(
            None,
            &TASK[..g1_model::contract::Layout::new(Task::Flat).task_dim()],
            0,
            false,
            None,
            &mut Zero,
            &mut rec,
        );
        assert_eq!(rec.safety, Safety::Damping(DampingReason::StaleState));
        // The terminal's e-stop, even in Passive.
        let mut sup = supervisor();
        sup.tick(
            Some(&state(0, 0)),
            &TASK[..g1_model::contract::Layout::new(Task::Flat).task_dim()],
            0,
            true,
            None,
            &mut Zero,
            &mut rec,
        );
        assert_eq!(rec.safety, Safety::Damping(DampingReason::EStop));
        assert!(rec.estop);
    }

    #[test]
    fn enable_re_anchors_the_reference_onto_the_robot() {
        // The reference starts at (1, 2) facing +y; the robot stands at (-3, 0.5) facing +x.
        let h = core::f64::consts::FRAC_PI_4;
        let from_q = [libm::cos(h), 0.0, 0.0, libm::sin(h)];
        let a = Anchor::between(
            &[1.0, 2.0, 0.8],
            &from_q,
            &[-3.0, 0.5, 0.75],
            &[1.0, 0.0, 0.0, 0.0],
        );
        let p = a.point(&[1.0, 2.0, 0.8]);
        assert!((p[0] + 3.0).abs() < 1e-12 && (p[1] - 0.5).abs() < 1e-12 && p[2] == 0.8);
        // One metre ahead of the reference's start (+y) is one metre ahead of the robot (+x).
        let q = a.point(&[1.0, 3.0, 0.0]);
        assert!((q[0] + 2.0).abs() < 1e-12 && (q[1] - 0.5).abs() < 1e-12);
        let t = a.targets(&ReferenceTargets {
            root_in_world_m: [1.0, 2.0, 0.8],
            root_quat_wxyz: from_q,
            hands_feet_in_world_m: [[1.0, 3.0, 0.0]; 4],
            q_rad: [0.0; g1_model::NUM_JOINTS],
            dq_rad_s: [0.0; g1_model::NUM_JOINTS],
        });
        assert!(contract::heading_rad(&t.root_quat_wxyz).abs() < 1e-12);
        assert!((t.hands_feet_in_world_m[2][0] + 2.0).abs() < 1e-12);
        // In the supervisor: the anchor is taken from the state at enable.
        let mut sup = Supervisor::new(
            DeployConfig::default(),
            ControllerConfig::new(Task::Flat, 2.0),
            Some(([1.0, 2.0, 0.8], from_q)),
        );
        let t = to_hold(&mut sup);
        step(&mut sup, t, button::A, |s| {
            s.base.pelvis_in_world_m = [-3.0, 0.5, 0.75];
        });
        let got = sup.anchor();
        assert!((got.yaw_rad + 2.0 * h).abs() < 1e-9, "{got:?}");
        assert!((got.point(&[1.0, 2.0, 0.0])[0] + 3.0).abs() < 1e-9);
    }

    #[test]
    fn finishing_damps() {
        let mut sup = supervisor();
        let t = to_policy(&mut sup);
        sup.finish();
        let r = step(&mut sup, t, 0, |_| {});
        assert_eq!(r.safety, Safety::Damping(DampingReason::RunEnded));
    }
}
