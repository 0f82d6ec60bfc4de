//! The real robot's side of the runtime (feature `cli`): the DDS bridge process between the G1's
//! `rt/lowstate` / `rt/lowcmd` and the iceoryx2 link the controller reads, and a simulated G1
//! that speaks exactly the robot's DDS messages (`runtime sim-server --transport dds`).
//!
//! ```text
//!  runtime --backend g1 ──iceoryx2──▶ runtime bridge ──DDS (rt/lowcmd, rt/lowstate)──▶ G1
//!  (30 Hz loop, no DDS)               (rustdds threads)                                 or sim-server --transport dds
//! ```
//!
//! The bridge keeps DDS's threads and per-sample allocations out of the control loop's
//! process: it decodes and CRC-checks every state ([`hal::unitree::RobotLink`]: a corrupt
//! state is counted and dropped, never forwarded), publishes the valid ones with the task block
//! on the shared-memory link, and sends every new command with the latest state's
//! `mode_machine`.

use std::fs;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use g1_model::CONTROL_DT_S;
use g1_model::mjcf::Scene;
use g1_sim::RobotState;
use hal::dds::{DdsHal, RobotSide, interface_ipv4};
use hal::shm::ShmRobot;
use hal::unitree::{LowStateMsg, button};
use hal::{Hal, LowCommand, LowState, Mode, TaskState};
use serde::Serialize;

use crate::app::SimRobot;

/// What a bridge run did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BridgeStats {
    /// Valid states forwarded to the controller.
    pub states_forwarded: u64,
    /// States dropped (bad CRC, length or encapsulation).
    pub states_dropped: u64,
    /// Commands sent on `rt/lowcmd`.
    pub commands_sent: u64,
    /// Commands not sent (before the first valid state, or the link failed).
    pub commands_held: u64,
    /// Commands with a NaN or infinity from the controller: the damping command was sent in
    /// their place.
    pub commands_non_finite: u64,
}

/// What the bridge sends for a command from the controller: the command, or — one with a NaN
/// or infinity — the damping command (kp 0, the deploy damping kd) in its place; `true` when
/// it was refused.
pub fn bridge_command(cmd: &LowCommand) -> (LowCommand, bool) {
    if cmd.is_finite() {
        (*cmd, false)
    } else {
        (
            LowCommand::damping(cmd.tick, crate::deploy::DeployConfig::default().damping_kd),
            true,
        )
    }
}

/// Run the bridge until `stop` is set, or `idle` passes with no command after the controller's
/// first (the controller is gone). Refuses to start while another process publishes
/// `rt/lowcmd` (listening `discovery` first).
pub fn bridge(
    interface: &str,
    link: &str,
    discovery: Duration,
    idle: Duration,
    stop: &AtomicBool,
) -> Result<BridgeStats> {
    let ip = interface_ipv4(interface).map_err(|e| anyhow!("--network-interface: {e}"))?;
    let mut dds = DdsHal::open(ip, discovery).map_err(|e| anyhow!("bridge: {e}"))?;
    let mut shm = ShmRobot::open(link, Duration::from_secs(10))
        .map_err(|e| anyhow!("bridge: the controller's link `{link}`: {e}"))?;
    let mut stats = BridgeStats::default();
    let mut state = LowState::default();
    let mut last_command = Instant::now();
    let mut commanded = false;
    while !stop.load(Ordering::Relaxed) {
        let mut busy = false;
        if dds.read(&mut state).is_ok() {
            let mut task = *dds.task_block();
            task.tick = state.tick;
            shm.publish(&state, &task);
            stats.states_forwarded += 1;
            busy = true;
        }
        stats.states_dropped = dds.link().dropped();
        if let Some(cmd) = shm.newest_command() {
            // The controller never sends a non-finite command (its link refuses them); one that
            // arrives anyway is not dropped — the robot would keep its last command — but
            // answered with damping.
            let (send, refused) = bridge_command(&cmd);
            if refused {
                stats.commands_non_finite += 1;
                if stats.commands_non_finite == 1 {
                    eprintln!(
                        "bridge: a command with a NaN or infinity (tick {}): sending damping instead",
                        cmd.tick
                    );
                }
            }
            match dds.write(&send) {
                Ok(()) => stats.commands_sent += 1,
                Err(_) => stats.commands_held += 1,
            }
            last_command = Instant::now();
            commanded = true;
            busy = true;
        }
        if commanded && last_command.elapsed() > idle {
            break;
        }
        if !busy {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    Ok(stats)
}

/// A scripted wireless remote: button presses at times (each held [`PRESS_S`]), and the
/// gantry's release.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RemoteScript {
    /// (time s, buttons) presses.
    pub presses: Vec<(f64, u16)>,
}

/// How long a scripted press holds its button, s.
pub const PRESS_S: f64 = 0.2;

impl RemoteScript {
    /// Parse `T:BUTTON[+BUTTON],…` (buttons: start, select, a, b, x, y, l1, l2, r1, r2, f1,
    /// f2, up, down, left, right), e.g. `1:start,4:a,20:select`.
    pub fn parse(s: &str) -> Result<RemoteScript> {
        let mut presses = Vec::new();
        for item in s.split(',').map(str::trim).filter(|x| !x.is_empty()) {
            let (t, names) = item
                .split_once(':')
                .ok_or_else(|| anyhow!("--remote `{item}`: expected TIME:BUTTON"))?;
            let t: f64 = t
                .trim()
                .parse()
                .ok()
                .filter(|t: &f64| t.is_finite() && *t >= 0.0)
                .ok_or_else(|| {
                    anyhow!("--remote `{item}`: `{t}` is not a time in s (finite, ≥ 0)")
                })?;
            let mut bits = 0u16;
            for name in names.split('+') {
                bits |= match name.trim().to_ascii_lowercase().as_str() {
                    "start" => button::START,
                    "select" => button::SELECT,
                    "a" => button::A,
                    "b" => button::B,
                    "x" => button::X,
                    "y" => button::Y,
                    "l1" => button::L1,
                    "l2" => button::L2,
                    "r1" => button::R1,
                    "r2" => button::R2,
                    "f1" => button::F1,
                    "f2" => button::F2,
                    "up" => button::UP,
                    "down" => button::DOWN,
                    "left" => button::LEFT,
                    "right" => button::RIGHT,
                    other => bail!("--remote `{item}`: no button `{other}`"),
                };
            }
            presses.push((t, bits));
        }
        Ok(RemoteScript { presses })
    }

    /// The buttons held at `t_s`.
    pub fn buttons_at(&self, t_s: f64) -> u16 {
        self.presses
            .iter()
            .filter(|(t, _)| t_s >= *t && t_s < t + PRESS_S)
            .fold(0, |b, (_, bits)| b | bits)
    }
}

/// A fault the DDS simulated G1 injects from a time on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Motor `motor`'s winding at `c` °C.
    Winding {
        /// Motor index.
        motor: usize,
        /// Temperature, °C.
        c: i16,
    },
    /// Motor `motor`'s casing at `c` °C.
    Casing {
        /// Motor index.
        motor: usize,
        /// Temperature, °C.
        c: i16,
    },
    /// Stop publishing states (a cable pulled; the process keeps running).
    Silence,
}

impl Fault {
    /// Parse `T:winding=M=C`, `T:casing=M=C` or `T:silence`.
    pub fn parse(s: &str) -> Result<(f64, Fault)> {
        let (t, what) = s
            .split_once(':')
            .ok_or_else(|| anyhow!("--fault `{s}`: expected TIME:FAULT"))?;
        let t: f64 = t
            .parse()
            .ok()
            .filter(|t: &f64| t.is_finite() && *t >= 0.0)
            .ok_or_else(|| anyhow!("--fault `{s}`: `{t}` is not a time in s (finite, ≥ 0)"))?;
        let parts: Vec<&str> = what.split('=').collect();
        let num = |i: usize| -> Result<i64> {
            parts
                .get(i)
                .and_then(|x| x.parse().ok())
                .ok_or_else(|| anyhow!("--fault `{s}`: expected KIND=MOTOR=CELSIUS"))
        };
        let motor = |i: usize| -> Result<usize> {
            let m = num(i)?;
            usize::try_from(m)
                .ok()
                .filter(|m| *m < g1_model::NUM_JOINTS)
                .ok_or_else(|| anyhow!("--fault `{s}`: motor {m} is not 0 to 28"))
        };
        let celsius = |i: usize| -> Result<i16> {
            let c = num(i)?;
            i16::try_from(c)
                .ok()
                .filter(|c| (-50..=300).contains(c))
                .ok_or_else(|| anyhow!("--fault `{s}`: {c} °C is not -50 to 300"))
        };
        let f = match parts[0] {
            "winding" => Fault::Winding {
                motor: motor(1)?,
                c: celsius(2)?,
            },
            "casing" => Fault::Casing {
                motor: motor(1)?,
                c: celsius(2)?,
            },
            "silence" => Fault::Silence,
            other => bail!("--fault `{s}`: no fault `{other}` (winding, casing, silence)"),
        };
        Ok((t, f))
    }
}

/// Settings of the DDS simulated G1.
#[derive(Debug, Clone, PartialEq)]
pub struct DdsSimOptions {
    /// Interface (name or IPv4).
    pub interface: String,
    /// The robot type it reports (commands must carry it back; a real unit reports 5, 6, …).
    pub mode_machine: u8,
    /// Run this long, s.
    pub duration_s: f64,
    /// Hang the pelvis in a gantry (pinned at its start pose after every control period)
    /// until this time, s (0: no gantry). This, the remote's script and the faults run on the
    /// operator's clock: from the first command received (the operator acts once the
    /// controller is up). A robot under zero torque would otherwise fall
    /// before the operator starts, as a real one does off its gantry.
    pub gantry_until_s: f64,
    /// The remote's script.
    pub remote: RemoteScript,
    /// Corrupt the CRC of every n-th state (0: never); the corrupt copies carry a marker
    /// (`q` = 123 rad on motor 0) a test can look for downstream.
    pub corrupt_every: u64,
    /// Faults from a time on.
    pub faults: Vec<(f64, Fault)>,
    /// Write the run's counters here (JSON).
    pub stats: Option<PathBuf>,
}

/// What the DDS simulated G1 saw.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct DdsSimStats {
    /// Control periods simulated.
    pub periods: u64,
    /// States published (valid).
    pub states_published: u64,
    /// States published with a corrupted CRC.
    pub states_corrupted: u64,
    /// Commands applied.
    pub commands_applied: u64,
    /// Commands ignored for a wrong `mode_machine` (the robot ignores them).
    pub commands_wrong_mode_machine: u64,
    /// Commands ignored for a bad CRC / length.
    pub commands_corrupt: u64,
    /// Commands with a NaN or infinity (valid CRC): refused, the damping command applied in
    /// their place (kp 0, the deploy damping kd).
    pub commands_non_finite: u64,
    /// The `mode_machine` reported.
    pub mode_machine: u8,
    /// Whether the last applied command was the damping command (kp 0, kd > 0 everywhere).
    pub last_command_damping: bool,
    /// Time of the first applied damping command, s (none: `null`).
    pub first_damping_s: Option<f64>,
}

/// Casing and winding temperatures the simulated motors report, °C (a warm, healthy drive).
pub const SIM_TEMPERATURES_C: [i16; 2] = [40, 45];

/// Serve a MuJoCo world as a G1 on DDS in real time: every control period publish `LowState_`
/// (and the task block), then apply the newest valid command with the right `mode_machine`
/// (zero torque until the first), one control period of physics.
pub fn dds_sim_server(
    scene: &Scene,
    start: &RobotState,
    opts: &DdsSimOptions,
    stop: &AtomicBool,
) -> Result<DdsSimStats> {
    let ip = interface_ipv4(&opts.interface).map_err(|e| anyhow!("--network-interface: {e}"))?;
    let mut side = RobotSide::open(ip).map_err(|e| anyhow!("sim-server: {e}"))?;
    let mut robot = SimRobot::new(scene, start)?;
    let dim = g1_model::contract::Layout::new(scene.task()).task_dim();
    let mut stats = DdsSimStats {
        mode_machine: opts.mode_machine,
        ..Default::default()
    };
    let mut cmd = LowCommand {
        mode: Mode::Disabled,
        ..LowCommand::default()
    };
    let mut state = LowState::default();
    let period = Duration::from_secs_f64(CONTROL_DT_S);
    let started = Instant::now();
    let pinned = start;
    let periods = (opts.duration_s / CONTROL_DT_S).round() as u64;
    let mut operator_t0: Option<f64> = None;
    let write_stats = |stats: &DdsSimStats| -> Result<()> {
        if let Some(p) = &opts.stats {
            fs::write(p, serde_json::to_string_pretty(stats)? + "\n")
                .with_context(|| format!("write {}", p.display()))?;
        }
        Ok(())
    };
    for n in 0..periods {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let t_s = n as f64 * CONTROL_DT_S;
        // The operator's clock (module docs of the options): -1 until the first command.
        let op_s = operator_t0.map_or(-1.0, |t0| t_s - t0);
        robot
            .read(&mut state)
            .map_err(|e| anyhow!("sim-server: read: {e}"))?;
        for m in &mut state.motors {
            [m.temp_casing_c, m.temp_winding_c] = SIM_TEMPERATURES_C;
        }
        let mut silent = false;
        for (at, f) in &opts.faults {
            if op_s >= *at {
                match *f {
                    Fault::Winding { motor, c } => state.motors[motor].temp_winding_c = c,
                    Fault::Casing { motor, c } => state.motors[motor].temp_casing_c = c,
                    Fault::Silence => silent = true,
                }
            }
        }
        let robot_tick = (t_s * 1000.0).round() as u32;
        let mut msg = LowStateMsg::from_state(
            &state,
            opts.mode_machine,
            robot_tick,
            opts.remote.buttons_at(op_s),
        );
        if !silent {
            if opts.corrupt_every > 0 && n % opts.corrupt_every == opts.corrupt_every - 1 {
                msg.motor_state[0].q = 123.0;
                msg.crc ^= 0x5A5A_0001;
                stats.states_corrupted += 1;
            } else {
                stats.states_published += 1;
            }
            side.publish_state(&msg)
                .map_err(|e| anyhow!("sim-server: {e}"))?;
            let mut task = TaskState {
                tick: u64::from(robot_tick),
                ..Default::default()
            };
            if robot.tracker().write_block(&mut task.values[..dim]).is_ok() {
                task.len = dim as u32;
            }
            side.publish_task(&task)
                .map_err(|e| anyhow!("sim-server: {e}"))?;
        }
        let deadline = started + period.mul_f64((n + 1) as f64);
        if let Some(sleep) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(sleep);
        }
        for c in side.commands() {
            match c {
                Err(_) => stats.commands_corrupt += 1,
                Ok(m) if m.mode_machine != opts.mode_machine => {
                    stats.commands_wrong_mode_machine += 1
                }
                Ok(m) => {
                    operator_t0.get_or_insert(t_s);
                    let got = m.to_command(state.tick);
                    if got.is_finite() {
                        cmd = got;
                        stats.commands_applied += 1;
                    } else {
                        // Not dropped (the motors would keep the last command): damped.
                        cmd = LowCommand::damping(
                            state.tick,
                            crate::deploy::DeployConfig::default().damping_kd,
                        );
                        stats.commands_non_finite += 1;
                        eprintln!(
                            "sim-server: period {n}: a command with a NaN or infinity: damping instead ({} so far)",
                            stats.commands_non_finite
                        );
                    }
                    let damping = cmd.mode == Mode::Enabled
                        && cmd.motors.iter().all(|m| m.kp == 0.0 && m.kd > 0.0);
                    stats.last_command_damping = damping;
                    if damping && stats.first_damping_s.is_none() {
                        stats.first_damping_s = Some(started.elapsed().as_secs_f64());
                    }
                }
            }
        }
        robot
            .write(&cmd)
            .map_err(|e| anyhow!("sim-server: the simulation failed: {e}"))?;
        if opts.gantry_until_s > 0.0 && op_s < opts.gantry_until_s {
            robot
                .pin_pelvis(pinned)
                .map_err(|e| anyhow!("sim-server: gantry: {e}"))?;
        }
        stats.periods = n + 1;
        if n % 30 == 0 {
            write_stats(&stats)?;
        }
    }
    write_stats(&stats)?;
    Ok(stats)
}

/// A flag set by SIGINT or SIGTERM (the operator's terminal e-stop, a supervisor's stop).
pub fn signal_flag() -> Arc<AtomicBool> {
    static FLAG: AtomicBool = AtomicBool::new(false);
    extern "C" fn on_signal(_: libc::c_int) {
        FLAG.store(true, Ordering::SeqCst);
    }
    // SAFETY: `on_signal` only stores to an atomic (async-signal-safe); `signal` installs it.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    let out = Arc::new(AtomicBool::new(false));
    let mirror = Arc::clone(&out);
    std::thread::spawn(move || {
        while !FLAG.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(5));
        }
        mirror.store(true, Ordering::SeqCst);
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bridge_sends_damping_for_a_non_finite_command() {
        let mut cmd = LowCommand::damping(7, 2.0);
        cmd.motors[4].kp = 40.0;
        assert_eq!(bridge_command(&cmd), (cmd, false));
        cmd.motors[9].tau_ff_nm = f32::NEG_INFINITY;
        let (sent, refused) = bridge_command(&cmd);
        assert!(refused);
        assert_eq!(sent.tick, 7);
        assert!(sent.motors.iter().all(|m| m.kp == 0.0 && m.kd == 8.0));
        assert_eq!(sent.mode, Mode::Enabled);
    }

    #[test]
    fn remote_scripts_and_faults_parse() {
        let r = RemoteScript::parse("1:start, 4.5:a,20:l2+b").unwrap();
        assert_eq!(r.buttons_at(0.99), 0);
        assert_eq!(r.buttons_at(1.0), button::START);
        assert_eq!(r.buttons_at(1.19), button::START);
        assert_eq!(r.buttons_at(1.2), 0);
        assert_eq!(r.buttons_at(20.1), button::L2 | button::B);
        assert!(RemoteScript::parse("1:jump").is_err());
        assert!(RemoteScript::parse("x:a").is_err());
        assert_eq!(
            Fault::parse("3:winding=7=130").unwrap(),
            (3.0, Fault::Winding { motor: 7, c: 130 })
        );
        assert_eq!(Fault::parse("2.5:silence").unwrap(), (2.5, Fault::Silence));
        assert!(Fault::parse("2:melt").is_err());
        for bad in [
            "nan:silence",
            "-1:silence",
            "inf:silence",
            "1:winding=29=130",
            "1:casing=3=99999",
        ] {
            assert!(Fault::parse(bad).is_err(), "{bad}");
        }
        assert!(RemoteScript::parse("nan:start").is_err());
    }
}
