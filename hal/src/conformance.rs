//! The conformance suite every [`Hal`] backend must pass (sim, shared memory, …).
//!
//! Each check takes a fresh backend from the caller's factory; a backend is expected to start
//! with the robot at rest in its default standing pose and to advance one control period per
//! accepted `write` (lockstep) or in real time.

use crate::{Hal, HalError, LowCommand, LowState, Mode, MotorCommand};
use g1_model::{JOINTS, JointId, NUM_JOINTS};

/// A failed conformance check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Failure {
    /// Which check.
    pub check: &'static str,
    /// What was wrong.
    pub what: &'static str,
    /// The backend error, if one caused it.
    pub error: Option<HalError>,
}

impl core::fmt::Display for Failure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "conformance check `{}` failed: {}",
            self.check, self.what
        )?;
        if let Some(e) = self.error {
            write!(f, " ({e})")?;
        }
        Ok(())
    }
}

fn fail(check: &'static str, what: &'static str) -> Failure {
    Failure {
        check,
        what,
        error: None,
    }
}

fn read<H: Hal>(h: &mut H, check: &'static str) -> Result<LowState, Failure> {
    let mut s = LowState::default();
    h.read(&mut s).map_err(|e| Failure {
        check,
        what: "read failed",
        error: Some(e),
    })?;
    Ok(s)
}

/// Hold every joint at the measured positions with the stand-hold gains
/// ([`g1_model::motor::stand_hold`]: the convention gains alone cannot hold a stand).
pub fn hold_command(state: &LowState) -> LowCommand {
    let q: [f64; NUM_JOINTS] = core::array::from_fn(|i| f64::from(state.motors[i].q_rad));
    let hold = g1_model::motor::stand_hold(&q);
    LowCommand {
        tick: state.tick,
        mode: Mode::Enabled,
        motors: core::array::from_fn(|i| MotorCommand {
            q_target_rad: state.motors[i].q_rad,
            dq_target_rad_s: 0.0,
            kp: hold[i].kp as f32,
            kd: hold[i].kd as f32,
            tau_ff_nm: 0.0,
        }),
    }
}

/// The first state is finite, its IMU quaternion has unit norm, and its joints lie within
/// their ranges (with 0.05 rad slack).
pub fn first_state_is_sane<H: Hal>(h: &mut H) -> Result<(), Failure> {
    const C: &str = "first_state_is_sane";
    let s = read(h, C)?;
    if s.first_non_finite().is_some() {
        return Err(fail(C, "state holds NaN or infinity"));
    }
    let q = s.imu.quat_wxyz;
    let n = q.iter().map(|x| x * x).sum::<f32>();
    if (n - 1.0).abs() > 1e-3 {
        return Err(fail(C, "IMU quaternion is not unit norm"));
    }
    for (m, j) in s.motors.iter().zip(JOINTS.iter()) {
        let (lo, hi) = j.range_rad;
        if f64::from(m.q_rad) < lo - 0.05 || f64::from(m.q_rad) > hi + 0.05 {
            return Err(fail(C, "joint position outside its range"));
        }
    }
    Ok(())
}

/// Every accepted write is answered by a state with a newer tick.
pub fn ticks_advance<H: Hal>(h: &mut H) -> Result<(), Failure> {
    const C: &str = "ticks_advance";
    let mut s = read(h, C)?;
    for _ in 0..5 {
        let before = s.tick;
        h.write(&hold_command(&s)).map_err(|e| Failure {
            check: C,
            what: "write failed",
            error: Some(e),
        })?;
        s = read(h, C)?;
        if s.tick <= before {
            return Err(fail(C, "tick did not advance after a write"));
        }
    }
    Ok(())
}

/// A command with a NaN is refused with `InvalidCommand`, and the backend keeps working.
pub fn non_finite_command_is_refused<H: Hal>(h: &mut H) -> Result<(), Failure> {
    const C: &str = "non_finite_command_is_refused";
    let s = read(h, C)?;
    let mut cmd = hold_command(&s);
    cmd.motors[7].kp = f32::NAN;
    match h.write(&cmd) {
        Err(HalError::InvalidCommand) => {}
        Err(e) => {
            return Err(Failure {
                check: C,
                what: "wrong error for a NaN command",
                error: Some(e),
            });
        }
        Ok(()) => return Err(fail(C, "a NaN command was accepted")),
    }
    h.write(&hold_command(&s)).map_err(|e| Failure {
        check: C,
        what: "write after refusal failed",
        error: Some(e),
    })?;
    read(h, C).map(|_| ())
}

/// The motors the damping check sets moving: both elbows.
const EXCITED: [usize; 2] = [JointId::LeftElbow as usize, JointId::RightElbow as usize];

/// Damping (kp = 0) with the joints given an initial velocity slows them down, and damping
/// every joint keeps the state finite and no joint faster than 20 rad/s.
///
/// The elbows are driven 0.6 rad past their measured angle with the stand-hold gains for 2
/// control periods, so they move at ≥ 1 rad/s (checked: a backend that ignores commands fails
/// here); then only they are damped (kp 0, kd 8) while the rest holds, so the robot stays up and
/// nothing else moves them: over the first damped period their speed must drop below a quarter
/// of the driven speed, and stay below half of it for 10 periods. (Measured on the in-process
/// simulator: driven 4.6 rad/s; damped 0.6 rad/s in the first period, ≤ 1.4 after; with kd 0
/// instead, 2.7 rad/s in the first period, so the check fails for a backend that drops kd.)
/// Speeds are the mean over a control period (Δq / period): the sampled joint velocity of a
/// lightly damped elbow rings at the physics rate. Last, 15 periods of damping on every joint.
pub fn damping_holds_the_robot_still<H: Hal>(h: &mut H) -> Result<(), Failure> {
    const C: &str = "damping_holds_the_robot_still";
    let write = |h: &mut H, cmd: &LowCommand| {
        h.write(cmd).map_err(|e| Failure {
            check: C,
            what: "write failed",
            error: Some(e),
        })
    };
    let elbow_speed = |before: &LowState, after: &LowState| {
        EXCITED
            .iter()
            .map(|&i| {
                (after.motors[i].q_rad - before.motors[i].q_rad).abs()
                    / g1_model::CONTROL_DT_S as f32
            })
            .fold(0.0f32, f32::max)
    };
    let s0 = read(h, C)?;
    let mut push = hold_command(&s0);
    for &i in &EXCITED {
        push.motors[i].q_target_rad = s0.motors[i].q_rad + 0.6;
    }
    let (mut prev, mut s) = (s0, s0);
    for _ in 0..2 {
        push.tick = s.tick;
        write(h, &push)?;
        prev = s;
        s = read(h, C)?;
    }
    let start_rad_s = elbow_speed(&prev, &s);
    if start_rad_s.is_nan() || start_rad_s < 1.0 {
        return Err(fail(
            C,
            "the elbows did not reach 1 rad/s when driven (the command was not applied)",
        ));
    }
    let mut damp = hold_command(&s);
    for &i in &EXCITED {
        damp.motors[i] = MotorCommand {
            q_target_rad: 0.0,
            dq_target_rad_s: 0.0,
            kp: 0.0,
            kd: 8.0,
            tau_ff_nm: 0.0,
        };
    }
    for period in 0..10 {
        damp.tick = s.tick;
        write(h, &damp)?;
        prev = s;
        s = read(h, C)?;
        if s.first_non_finite().is_some() {
            return Err(fail(C, "state became non-finite under damping"));
        }
        let speed = elbow_speed(&prev, &s);
        if period == 0 && (speed.is_nan() || speed >= 0.25 * start_rad_s) {
            return Err(fail(
                C,
                "damping did not bring the elbows below a quarter of their speed in one period",
            ));
        }
        if speed.is_nan() || speed >= 0.5 * start_rad_s {
            return Err(fail(
                C,
                "the damped elbows sped up again past half their driven speed",
            ));
        }
    }
    for _ in 0..15 {
        write(h, &LowCommand::damping(s.tick, 8.0))?;
        s = read(h, C)?;
        if s.first_non_finite().is_some() {
            return Err(fail(C, "state became non-finite under damping"));
        }
    }
    let fastest = s
        .motors
        .iter()
        .map(|m| m.dq_rad_s.abs())
        .fold(0.0f32, f32::max);
    if fastest > 20.0 {
        return Err(fail(C, "a joint moves faster than 20 rad/s under damping"));
    }
    Ok(())
}

/// Holding the measured pose with the stand-hold gains for 1 s keeps every joint within
/// 0.3 rad of its target.
pub fn hold_tracks_targets<H: Hal>(h: &mut H) -> Result<(), Failure> {
    const C: &str = "hold_tracks_targets";
    let s0 = read(h, C)?;
    let mut cmd = hold_command(&s0);
    let mut s = s0;
    for _ in 0..30 {
        cmd.tick = s.tick;
        h.write(&cmd).map_err(|e| Failure {
            check: C,
            what: "write failed",
            error: Some(e),
        })?;
        s = read(h, C)?;
    }
    for i in 0..NUM_JOINTS {
        if (s.motors[i].q_rad - cmd.motors[i].q_target_rad).abs() > 0.3 {
            return Err(fail(
                C,
                "a joint drifted more than 0.3 rad from its hold target",
            ));
        }
    }
    Ok(())
}

/// Run every check, each on a fresh backend from `make`.
pub fn run_all<H: Hal>(mut make: impl FnMut() -> H) -> Result<(), Failure> {
    first_state_is_sane(&mut make())?;
    ticks_advance(&mut make())?;
    non_finite_command_is_refused(&mut make())?;
    damping_holds_the_robot_still(&mut make())?;
    hold_tracks_targets(&mut make())?;
    Ok(())
}
