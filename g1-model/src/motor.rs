//! The G1 motor controller law, shared by the simulator and the hardware layer.
//!
//! Unitree's low-level command carries, per motor, a position target `q*`, a velocity target
//! `dq*`, gains `kp`, `kd` and a feed-forward torque `τ_ff`; the motor driver closes
//! τ = kp·(q* − q) + kd·(dq* − dq) + τ_ff at its own (kHz) rate and saturates at the motor's
//! peak torque. The simulator evaluates exactly this function at physics rate.

use crate::{JOINTS, NUM_JOINTS};

/// One motor's command (the fields of Unitree's `MotorCmd_` that shape torque).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct MotorCommand {
    /// Position target, rad.
    pub q_target_rad: f64,
    /// Velocity target, rad/s.
    pub dq_target_rad_s: f64,
    /// Stiffness, N·m/rad.
    pub kp: f64,
    /// Damping, N·m·s/rad.
    pub kd: f64,
    /// Feed-forward torque, N·m.
    pub tau_ff_nm: f64,
}

/// Motor torque for one joint: τ = kp·(q* − q) + kd·(dq* − dq) + τ_ff, clamped to ±`effort_limit_nm`.
///
/// A NaN input yields a NaN torque (it is not hidden by the clamp's ordering): callers that must
/// stay safe check their inputs, as the runtime's safety layer does.
#[inline]
pub fn pd_torque(cmd: &MotorCommand, q_rad: f64, dq_rad_s: f64, effort_limit_nm: f64) -> f64 {
    let tau = cmd.kp * (cmd.q_target_rad - q_rad)
        + cmd.kd * (cmd.dq_target_rad_s - dq_rad_s)
        + cmd.tau_ff_nm;
    if tau.is_nan() {
        return tau;
    }
    tau.clamp(-effort_limit_nm, effort_limit_nm)
}

/// A hold command for every motor: position targets `q_rad`, zero velocity target, the model's
/// convention gains ([`crate::JointSpec::kp`], [`crate::JointSpec::kd`]), no feed-forward.
pub fn hold(q_rad: &[f64; NUM_JOINTS]) -> [MotorCommand; NUM_JOINTS] {
    core::array::from_fn(|i| MotorCommand {
        q_target_rad: q_rad[i],
        dq_target_rad_s: 0.0,
        kp: JOINTS[i].kp(),
        kd: JOINTS[i].kd(),
        tau_ff_nm: 0.0,
    })
}

/// Stiffness multiplier of [`stand_hold`] on the support chain (legs and waist).
///
/// Why the convention gains cannot hold the robot up on their own: standing, the body is an
/// inverted pendulum over the ankles whose gravitational "negative stiffness" is about
/// m·g·h_com = 33.3 kg · 9.81 m/s² · 0.69 m ≈ 225 N·m/rad, while the two ankle-pitch motors at
/// the convention gains give 2 · 28.5 = 57 N·m/rad; the robot tips forward within a second and a
/// policy must balance it. A bare PD hold (the demo, a safe stand before a policy starts) needs
/// the support chain stiffer: at ×10 (ωₙ ≈ 2π·31.6 Hz, ζ = 2 kept) the ankles give 570 N·m/rad
/// and the explicit 240 Hz PD stays stable (×16 does not); the arms keep the convention gains.
pub const STAND_HOLD_STIFFNESS_SCALE: f64 = 10.0;

/// Joints of the support chain (legs and waist, motors 0…14).
pub const SUPPORT_CHAIN: core::ops::Range<usize> = 0..15;

/// A PD stand at `q_rad`: [`hold`] with the support chain's kp scaled by
/// [`STAND_HOLD_STIFFNESS_SCALE`] and kd by its square root (same damping ratio).
pub fn stand_hold(q_rad: &[f64; NUM_JOINTS]) -> [MotorCommand; NUM_JOINTS] {
    let mut cmd = hold(q_rad);
    let kd_scale = libm::sqrt(STAND_HOLD_STIFFNESS_SCALE);
    for c in &mut cmd[SUPPORT_CHAIN] {
        c.kp *= STAND_HOLD_STIFFNESS_SCALE;
        c.kd *= kd_scale;
    }
    cmd
}

/// A damping command (kp = 0, kd given, no feed-forward): the safe state of the motors.
pub fn damping(kd: f64) -> [MotorCommand; NUM_JOINTS] {
    [MotorCommand {
        q_target_rad: 0.0,
        dq_target_rad_s: 0.0,
        kp: 0.0,
        kd,
        tau_ff_nm: 0.0,
    }; NUM_JOINTS]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_law_and_clamp() {
        let cmd = MotorCommand {
            q_target_rad: 1.0,
            dq_target_rad_s: 0.5,
            kp: 10.0,
            kd: 2.0,
            tau_ff_nm: 0.25,
        };
        // 10*(1-0.2) + 2*(0.5-(-1)) + 0.25 = 8 + 3 + 0.25
        assert_eq!(pd_torque(&cmd, 0.2, -1.0, 100.0), 11.25);
        assert_eq!(pd_torque(&cmd, 0.2, -1.0, 5.0), 5.0);
        assert_eq!(pd_torque(&cmd, 10.0, 0.0, 5.0), -5.0);
        assert!(pd_torque(&cmd, f64::NAN, 0.0, 5.0).is_nan());
    }

    #[test]
    fn hold_uses_convention_gains() {
        let q = [0.1; NUM_JOINTS];
        let h = hold(&q);
        for (i, c) in h.iter().enumerate() {
            assert_eq!(c.kp, JOINTS[i].kp());
            assert_eq!(c.kd, JOINTS[i].kd());
            assert_eq!(pd_torque(c, 0.1, 0.0, 1.0), 0.0);
        }
        let s = stand_hold(&q);
        assert_eq!(s[0].kp, JOINTS[0].kp() * STAND_HOLD_STIFFNESS_SCALE);
        assert!((s[3].kd - JOINTS[3].kd() * 10f64.sqrt()).abs() < 1e-12);
        assert_eq!(s[20], h[20]);
        assert!(damping(3.0).iter().all(|c| c.kp == 0.0 && c.kd == 3.0));
    }
}
