//! # hal: the G1's joint-level hardware abstraction
//!
//! `no_std`, allocation-free, no simulator or async runtime in the core:
//! - [`LowState`] and [`LowCommand`]: fixed-size `repr(C)` types (they cross shared memory),
//!   per motor in Unitree motor order, mirroring Unitree's `LowState_` / `LowCmd_` fields that
//!   matter for control, plus a base estimate the simulator fills exactly and a real robot fills
//!   from a state estimator;
//! - [`Hal`]: one fallible `read` and one fallible `write` per tick into caller-owned buffers
//!   (embedded-hal style), with a small `Copy` error type;
//! - [`CommandGuard`]: the robot side's guard (servers, bridges): a command with a NaN or
//!   infinity is refused and damping applied instead, and, in real time, a controller silent
//!   for longer than the watchdog's bound is damped, all of it counted;
//! - [`unitree`]: Unitree's CRC32 over the C layout of `LowCmd_` / `LowState_` (golden vectors);
//! - backends in modules behind features: `sim` (feature `sim`: the MuJoCo world in-process,
//!   the motor PD at 240 Hz) and `shm` (feature `shm`: another process over iceoryx2 shared
//!   memory, zero-copy `repr(C)` payloads) and `dds` (feature `dds`: the robot's own DDS
//!   messages over rustdds, for the bridge process between the robot and the shared-memory
//!   link).
//!
//! [`conformance`] is the one test suite every backend must pass.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

pub mod conformance;
#[cfg(feature = "dds")]
pub mod dds;
#[cfg(feature = "shm")]
pub mod shm;
#[cfg(feature = "sim")]
pub mod sim;
pub mod unitree;

use g1_model::NUM_JOINTS;
#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;

/// Why a backend call failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HalError {
    /// No fresh state is available yet (the caller's watchdog decides when this is fatal).
    NoData,
    /// The peer (robot, simulator process) is gone.
    Disconnected,
    /// A message failed its integrity check.
    Corrupt,
    /// The backend itself failed (simulator error, OS error).
    Backend,
    /// A command was refused (non-finite value, wrong mode).
    InvalidCommand,
}

impl core::fmt::Display for HalError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            HalError::NoData => "no fresh state",
            HalError::Disconnected => "peer disconnected",
            HalError::Corrupt => "message failed its integrity check",
            HalError::Backend => "backend failure",
            HalError::InvalidCommand => "invalid command",
        })
    }
}

impl core::error::Error for HalError {}

/// One motor's measured state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct MotorState {
    /// Joint position, rad.
    pub q_rad: f32,
    /// Joint velocity, rad/s.
    pub dq_rad_s: f32,
    /// Estimated joint torque, N·m.
    pub tau_est_nm: f32,
    /// Casing (housing) temperature, °C (`MotorState_.temperature[0]`; 0 where the backend
    /// has no thermal model).
    pub temp_casing_c: i16,
    /// Winding temperature, °C (`MotorState_.temperature[1]`).
    pub temp_winding_c: i16,
    /// The drive's error word (`MotorState_.motorstate`; nonzero: an error).
    pub error_code: u32,
}

/// The pelvis IMU.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct ImuState {
    /// Orientation in the world, quaternion **wxyz** (Unitree's `IMUState_.quaternion` order).
    pub quat_wxyz: [f32; 4],
    /// Angular velocity in the IMU (pelvis) frame, rad/s.
    pub gyro_rad_s: [f32; 3],
    /// Specific force in the IMU frame (includes gravity), m/s².
    pub acc_m_s2: [f32; 3],
}

/// Pelvis position and velocity: exact in simulation, from a state estimator on the robot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct BaseEstimate {
    /// Pelvis origin in the world, m.
    pub pelvis_in_world_m: [f32; 3],
    /// Pelvis linear velocity in the world frame, m/s.
    pub lin_vel_in_world_m_s: [f32; 3],
    /// 1 if the estimate is valid, 0 if none is available.
    pub valid: u32,
}

/// What the robot reports about itself beyond the joints and the IMU: what start-up and safety
/// need (the operator's remote, the message's robot type, the robot's own clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct RobotStatus {
    /// The robot's own tick (`LowState_.tick`, ms on the G1; 0 from simulated backends).
    pub robot_tick: u32,
    /// The wireless remote's button bits (`wireless_remote` bytes 2–3, [`unitree::button`]).
    pub remote_buttons: u16,
    /// `LowState_.mode_machine`: the robot type every command must carry back.
    pub mode_machine: u8,
    /// 1 if this status came from the robot (or a simulated robot speaking its messages), 0
    /// from a backend without one (the in-process simulation): the remote and the temperatures
    /// are then not measured.
    pub reported: u8,
}

/// The robot's low-level state for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct LowState {
    /// Monotonic counter of the state source (increments every published state).
    pub tick: u64,
    /// Time of the state on the source's clock, ns.
    pub stamp_ns: u64,
    /// Motors in motor order.
    pub motors: [MotorState; NUM_JOINTS],
    /// Pelvis IMU.
    pub imu: ImuState,
    /// Base estimate.
    pub base: BaseEstimate,
    /// Remote, robot type and the robot's tick.
    pub robot: RobotStatus,
}

/// Task observations from the robot side (perception on a robot, the world in simulation):
/// the task block of the observation, for the state of the same tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct TaskState {
    /// The state tick these observations belong to.
    pub tick: u64,
    /// Number of values used.
    pub len: u32,
    /// The task block (first `len` values).
    pub values: [f32; 16],
}

impl TaskState {
    /// The used values.
    pub fn block(&self) -> &[f32] {
        &self.values[..(self.len as usize).min(16)]
    }
}

/// Command mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub enum Mode {
    /// Motors unpowered (zero torque).
    #[default]
    Disabled = 0,
    /// PD control per [`MotorCommand`].
    Enabled = 1,
}

/// One motor's command (Unitree `MotorCmd_`): τ = kp·(q* − q) + kd·(dq* − dq) + τ_ff.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct MotorCommand {
    /// Position target, rad.
    pub q_target_rad: f32,
    /// Velocity target, rad/s.
    pub dq_target_rad_s: f32,
    /// Stiffness, N·m/rad.
    pub kp: f32,
    /// Damping, N·m·s/rad.
    pub kd: f32,
    /// Feed-forward torque, N·m.
    pub tau_ff_nm: f32,
}

/// The command for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct LowCommand {
    /// The state tick this command answers (lets a lockstep peer match them).
    pub tick: u64,
    /// Mode for all motors.
    pub mode: Mode,
    /// Motors in motor order.
    pub motors: [MotorCommand; NUM_JOINTS],
}

impl LowState {
    /// Index of the first non-finite value, named, if any.
    pub fn first_non_finite(&self) -> Option<&'static str> {
        let bad = |xs: &[f32]| xs.iter().any(|x| !x.is_finite());
        for m in &self.motors {
            if bad(&[m.q_rad, m.dq_rad_s, m.tau_est_nm]) {
                return Some("motors");
            }
        }
        if bad(&self.imu.quat_wxyz) || bad(&self.imu.gyro_rad_s) || bad(&self.imu.acc_m_s2) {
            return Some("imu");
        }
        if bad(&self.base.pelvis_in_world_m) || bad(&self.base.lin_vel_in_world_m_s) {
            return Some("base");
        }
        None
    }
}

impl LowCommand {
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.motors.iter().all(|m| {
            [m.q_target_rad, m.dq_target_rad_s, m.kp, m.kd, m.tau_ff_nm]
                .iter()
                .all(|x| x.is_finite())
        })
    }

    /// The damping command: kp = 0, kd as given, no feed-forward, mode enabled.
    pub fn damping(tick: u64, kd: f32) -> LowCommand {
        LowCommand {
            tick,
            mode: Mode::Enabled,
            motors: [MotorCommand {
                kd,
                ..Default::default()
            }; NUM_JOINTS],
        }
    }
}

/// What the robot side's [`CommandGuard`] did with one control period's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuardEvent {
    /// A fresh, finite command: applied.
    Applied,
    /// No fresh command, within the watchdog bound: the last command is applied again.
    Repeated,
    /// A fresh command with a NaN or infinity: refused, the damping command applied instead.
    NonFinite,
    /// The watchdog's bound passed without a fresh command: damping from this period on
    /// (`periods`: periods since the last fresh command).
    WatchdogTrip {
        /// Control periods since the last fresh command.
        periods: u32,
    },
    /// Still no fresh command after a trip: damping again.
    Damping,
}

/// Counters of a [`CommandGuard`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct GuardStats {
    /// Control periods guarded.
    pub periods: u64,
    /// Fresh finite commands applied.
    pub applied: u64,
    /// Fresh commands with a NaN or infinity, refused (damping applied instead).
    pub non_finite: u64,
    /// Times the watchdog tripped (no fresh command within its bound).
    pub watchdog_trips: u64,
    /// Periods damped by the watchdog (the trip's included).
    pub watchdog_damped_periods: u64,
    /// The period (0-based) of the last fresh command (`None`: none yet).
    pub last_command_period: Option<u64>,
    /// The period of the last watchdog trip (`None`: never).
    pub last_trip_period: Option<u64>,
    /// Most periods from the last fresh command to the trip that followed it.
    pub max_periods_to_trip: u32,
}

/// The robot side's last line of defence between a controller and the motors (`no_std`,
/// allocation-free): every control period it is given the fresh command, if one came, and
/// returns the command to apply. A command with a NaN or infinity is refused and the damping
/// command (kp 0, kd as configured) applied instead; with a watchdog bound, no fresh command for
/// more than `bound` periods (the controller died, hung or lost its link) damps until a fresh
/// command arrives again (a controller that comes back — restarted, or its link restored —
/// commands again; it has its own watchdog on the states). Before the first command the robot
/// is damped. Everything is counted ([`GuardStats`]) and each period's decision returned
/// ([`GuardEvent`]) for the server to log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandGuard {
    damping_kd: f32,
    watchdog_periods: Option<u32>,
    since_fresh: u32,
    tripped: bool,
    current: LowCommand,
    stats: GuardStats,
}

impl CommandGuard {
    /// A guard damping with `damping_kd` (N·m·s/rad), tripping after more than
    /// `watchdog_periods` periods without a fresh command (`None`: no watchdog, e.g. a
    /// lockstep server, which waits for each command and does not advance without one).
    pub fn new(damping_kd: f32, watchdog_periods: Option<u32>) -> CommandGuard {
        CommandGuard {
            damping_kd,
            watchdog_periods,
            since_fresh: 0,
            tripped: false,
            current: LowCommand::damping(0, damping_kd),
            stats: GuardStats::default(),
        }
    }

    /// One control period: `fresh` is the command that arrived since the last period, if any.
    /// Returns what happened and the command to apply now.
    pub fn period(&mut self, fresh: Option<&LowCommand>) -> (GuardEvent, LowCommand) {
        let period = self.stats.periods;
        self.stats.periods += 1;
        let event = match fresh {
            Some(c) if c.is_finite() => {
                self.current = *c;
                self.since_fresh = 0;
                self.tripped = false;
                self.stats.applied += 1;
                self.stats.last_command_period = Some(period);
                GuardEvent::Applied
            }
            Some(c) => {
                // A controller that sends garbage is not a controller that is gone: the
                // watchdog restarts, the motors damp.
                self.current = LowCommand::damping(c.tick, self.damping_kd);
                self.since_fresh = 0;
                self.stats.non_finite += 1;
                self.stats.last_command_period = Some(period);
                GuardEvent::NonFinite
            }
            None => {
                self.since_fresh = self.since_fresh.saturating_add(1);
                match self.watchdog_periods {
                    // Armed by the first command: before it the robot is damped anyway.
                    Some(bound)
                        if self.stats.last_command_period.is_some() && self.since_fresh > bound =>
                    {
                        self.current = LowCommand::damping(self.current.tick, self.damping_kd);
                        self.stats.watchdog_damped_periods += 1;
                        if self.tripped {
                            GuardEvent::Damping
                        } else {
                            self.tripped = true;
                            self.stats.watchdog_trips += 1;
                            self.stats.last_trip_period = Some(period);
                            self.stats.max_periods_to_trip =
                                self.stats.max_periods_to_trip.max(self.since_fresh);
                            GuardEvent::WatchdogTrip {
                                periods: self.since_fresh,
                            }
                        }
                    }
                    _ => GuardEvent::Repeated,
                }
            }
        };
        (event, self.current)
    }

    /// The counters.
    pub fn stats(&self) -> GuardStats {
        self.stats
    }

    /// Whether the watchdog holds the robot damped now.
    pub fn tripped(&self) -> bool {
        self.tripped
    }
}

/// The joint-level interface: one read and one write per tick, into caller-owned buffers.
pub trait Hal {
    /// Fill `state` with the latest state. `Err(NoData)` if nothing new arrived.
    fn read(&mut self, state: &mut LowState) -> Result<(), HalError>;
    /// Send a command.
    fn write(&mut self, cmd: &LowCommand) -> Result<(), HalError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed() {
        assert_eq!(core::mem::size_of::<MotorState>(), 20);
        assert_eq!(core::mem::size_of::<MotorCommand>(), 20);
        assert_eq!(core::mem::size_of::<RobotStatus>(), 8);
        assert_eq!(
            core::mem::size_of::<LowState>(),
            8 + 8 + 29 * 20 + 40 + 28 + 8
        );
        assert_eq!(core::mem::size_of::<LowCommand>(), 8 + 4 + 29 * 20);
        assert_eq!(core::mem::align_of::<LowState>(), 8);
    }

    #[test]
    fn the_command_guard_damps_non_finite_commands_and_a_silent_controller() {
        let damped = |c: &LowCommand| c.motors.iter().all(|m| m.kp == 0.0 && m.kd == 8.0);
        let mut g = CommandGuard::new(8.0, Some(3));
        for _ in 0..5 {
            let (e, c) = g.period(None);
            assert_eq!(
                e,
                GuardEvent::Repeated,
                "the watchdog arms at the first command"
            );
            assert!(damped(&c), "damped before the first command");
        }
        let mut good = LowCommand::damping(1, 1.0);
        good.motors[0].kp = 40.0;
        assert_eq!(g.period(Some(&good)), (GuardEvent::Applied, good));
        let mut bad = good;
        bad.motors[3].q_target_rad = f32::INFINITY;
        let (e, c) = g.period(Some(&bad));
        assert_eq!(e, GuardEvent::NonFinite);
        assert!(damped(&c));
        assert_eq!(g.period(Some(&good)).1, good);
        for _ in 0..3 {
            assert_eq!(g.period(None), (GuardEvent::Repeated, good));
        }
        let (e, c) = g.period(None);
        assert_eq!(e, GuardEvent::WatchdogTrip { periods: 4 });
        assert!(damped(&c) && g.tripped());
        assert_eq!(g.period(None).0, GuardEvent::Damping);
        let s = g.stats();
        assert_eq!((s.applied, s.non_finite, s.watchdog_trips), (2, 1, 1));
        assert_eq!(
            (s.last_command_period, s.last_trip_period),
            (Some(7), Some(11))
        );
        assert_eq!(s.watchdog_damped_periods, 2);
        // A controller that comes back commands again.
        assert_eq!(g.period(Some(&good)), (GuardEvent::Applied, good));
        assert!(!g.tripped());
    }

    #[test]
    fn non_finite_state_is_named() {
        let mut s = LowState::default();
        assert_eq!(s.first_non_finite(), None);
        s.imu.gyro_rad_s[1] = f32::NAN;
        assert_eq!(s.first_non_finite(), Some("imu"));
        assert!(LowCommand::damping(3, 8.0).is_finite());
    }
}
