//! The shared-memory backend: states and commands cross process boundaries over iceoryx2,
//! zero-copy, as the `repr(C)` types of this crate.
//!
//! A link `NAME` is two iceoryx2 **blackboards** (latest-value stores in shared memory):
//! `tracc/NAME/robot`, written by the robot side (the sim server, a hardware bridge) with the
//! newest [`LowState`] and the task block observed with it ([`TaskState`]) in one slot, and
//! `tracc/NAME/controller`, written by the controller with the newest [`LowCommand`]. Every slot
//! carries a sequence number (0 = never written), so a reader knows a value is new without
//! trusting the payload. Latest-value semantics is what a control loop wants (a slow reader never
//! works through a backlog), and updating or reading a slot allocates nothing, unlike iceoryx2
//! 0.10's publish-subscribe loans (one `Arc` per sample).
//!
//! The servers ([`serve_lockstep_with`], [`serve_realtime_with`]) put a [`CommandGuard`]
//! between the link and the robot: a command with a NaN or infinity is refused and the damping
//! command applied in its place, and in real time a controller that sends nothing for more
//! than [`ServeOptions::command_watchdog_periods`] periods is damped (kp 0, the deploy kd) until
//! it commands again; both are counted ([`ServeStats`]) and reported to the caller's
//! [`Serving::on_guard`] to log.
//!
//! Each side creates its own board and opens its peer's (waiting for it to appear). Opening a link
//! first removes the shared-memory resources of dead nodes, so a process killed with SIGKILL
//! never blocks the next start. Peers are trusted processes of this project: payloads are used in
//! place after the finiteness checks, the enum field is not re-validated.

use core::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::blackboard::PortFactory;

use crate::{CommandGuard, GuardEvent, GuardStats, Hal, HalError, LowCommand, LowState, TaskState};

/// Errors opening a link (at start-up; the per-tick calls use [`HalError`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmError(pub String);

impl core::fmt::Display for ShmError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "shared memory: {}", self.0)
    }
}

impl std::error::Error for ShmError {}

fn err(what: &str, e: impl Debug) -> ShmError {
    ShmError(format!("{what}: {e:?}"))
}

/// The robot side's slot: the newest state and the task block observed with it.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct RobotSlot {
    /// Publication counter (0: never written).
    pub seq: u64,
    /// The state.
    pub state: LowState,
    /// The task block for this state.
    pub task: TaskState,
}

/// The controller's slot: the newest command.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct CommandSlot {
    /// Publication counter (0: never written).
    pub seq: u64,
    /// The command.
    pub command: LowCommand,
}

const KEY: u64 = 0;

/// Remove the resources of dead iceoryx2 nodes (e.g. a process killed with SIGKILL).
/// Returns how many dead nodes were cleaned.
pub fn remove_stale_resources() -> Result<usize, ShmError> {
    let mut cleaned = 0;
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing nodes", e))?;
    Ok(cleaned)
}

/// One side of a link: writes `Own` into its board, reads `Peer` from the other side's.
struct Side<
    Own: Copy + ZeroCopySend + Debug + Default + 'static,
    Peer: Copy + ZeroCopySend + Debug + 'static,
> {
    out: EntryHandleMut<ipc::Service, u64, Own>,
    inp: EntryHandle<ipc::Service, u64, Peer>,
    _writer: Writer<ipc::Service, u64>,
    _reader: Reader<ipc::Service, u64>,
    _own: PortFactory<ipc::Service, u64>,
    _peer: PortFactory<ipc::Service, u64>,
    _node: Node<ipc::Service>,
}

impl<
    Own: Copy + ZeroCopySend + Debug + Default + 'static,
    Peer: Copy + ZeroCopySend + Debug + 'static,
> Side<Own, Peer>
{
    fn open(link: &str, own: &str, peer: &str, wait: Duration) -> Result<Self, ShmError> {
        // iceoryx2 warns about its absent config file on every start; keep errors only unless
        // the user asks for more (IOX2_LOG_LEVEL).
        set_log_level_from_env_or(LogLevel::Error);
        remove_stale_resources()?;
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| err("creating node", e))?;
        let name = |board: &str| -> Result<ServiceName, ShmError> {
            format!("tracc/{link}/{board}")
                .as_str()
                .try_into()
                .map_err(|e| err("service name", e))
        };
        let own_board = node
            .service_builder(&name(own)?)
            .blackboard_creator::<u64>()
            .add::<Own>(KEY, Own::default())
            .create()
            .map_err(|e| {
                err(
                    &format!(
                        "creating tracc/{link}/{own} (is another process using link `{link}`?)"
                    ),
                    e,
                )
            })?;
        let writer = own_board
            .writer_builder()
            .create()
            .map_err(|e| err("writer", e))?;
        let out = writer
            .entry::<Own>(&KEY)
            .map_err(|e| err("writer entry", e))?;
        let deadline = Instant::now() + wait;
        let peer_board = loop {
            match node
                .service_builder(&name(peer)?)
                .blackboard_opener::<u64>()
                .open()
            {
                Ok(b) => break b,
                Err(e) if Instant::now() >= deadline => {
                    return Err(err(
                        &format!("no peer on tracc/{link}/{peer} within {wait:?}"),
                        e,
                    ));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        };
        let reader = peer_board
            .reader_builder()
            .create()
            .map_err(|e| err("reader", e))?;
        let inp = reader
            .entry::<Peer>(&KEY)
            .map_err(|e| err("reader entry", e))?;
        Ok(Side {
            out,
            inp,
            _writer: writer,
            _reader: reader,
            _own: own_board,
            _peer: peer_board,
            _node: node,
        })
    }
}

/// The controller's end of a link.
pub struct ShmHal {
    side: Side<CommandSlot, RobotSlot>,
    seq: u64,
    last_seen: u64,
    last: RobotSlot,
    lockstep: Option<Duration>,
}

impl core::fmt::Debug for ShmHal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ShmHal")
            .field("last_seen", &self.last_seen)
            .finish()
    }
}

impl ShmHal {
    /// Open the link `name`, waiting up to `wait` for the robot side to appear.
    pub fn open(name: &str, wait: Duration) -> Result<ShmHal, ShmError> {
        Ok(ShmHal {
            side: Side::open(name, "controller", "robot", wait)?,
            seq: 0,
            last_seen: 0,
            last: RobotSlot::default(),
            lockstep: None,
        })
    }

    /// Lockstep mode: `read` waits up to `timeout` (polling every millisecond, never spinning)
    /// for a state newer than the last one read before reporting `NoData`; the controller's
    /// watchdog turns a run of those into damping. Without it `read` returns at once.
    pub fn lockstep(mut self, timeout: Duration) -> ShmHal {
        self.lockstep = Some(timeout);
        self
    }

    /// The task block published with the state last read (empty before the first).
    pub fn task_block(&self) -> &[f32] {
        self.last.task.block()
    }

    /// The task slot published with the state last read, as published (its `len` unchecked:
    /// a `len` over 16 is a corrupt block, which [`ShmHal::task_block`] would clip).
    pub fn task_slot(&self) -> &TaskState {
        &self.last.task
    }

    /// Wait up to `timeout` for the robot side's first state without consuming it (a real-time
    /// loop starts once its robot publishes; its watchdog counts from there). Returns whether
    /// one came.
    pub fn wait_first_state(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            if self.side.inp.get().seq > self.last_seen {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Publish a command **without** the finiteness check of [`Hal::write`]: fault injection
    /// only (tests of the robot side's guard, which must refuse it). A controller uses `write`.
    pub fn publish_unchecked(&mut self, cmd: &LowCommand) {
        self.seq += 1;
        self.side.out.update_with_copy(CommandSlot {
            seq: self.seq,
            command: *cmd,
        });
    }

    fn poll(&mut self) -> bool {
        let slot = *self.side.inp.get();
        if slot.seq > self.last_seen {
            self.last = slot;
            self.last_seen = slot.seq;
            true
        } else {
            false
        }
    }
}

impl Hal for ShmHal {
    fn read(&mut self, state: &mut LowState) -> Result<(), HalError> {
        let mut fresh = self.poll();
        if let Some(timeout) = self.lockstep {
            let deadline = Instant::now() + timeout;
            while !fresh && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(1));
                fresh = self.poll();
            }
        }
        if !fresh {
            return Err(HalError::NoData);
        }
        *state = self.last.state;
        Ok(())
    }

    fn write(&mut self, cmd: &LowCommand) -> Result<(), HalError> {
        if !cmd.is_finite() {
            return Err(HalError::InvalidCommand);
        }
        self.seq += 1;
        self.side.out.update_with_copy(CommandSlot {
            seq: self.seq,
            command: *cmd,
        });
        Ok(())
    }
}

/// The robot's end of a link (the sim server, a hardware bridge).
pub struct ShmRobot {
    side: Side<RobotSlot, CommandSlot>,
    seq: u64,
    last_seen: u64,
}

impl core::fmt::Debug for ShmRobot {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ShmRobot").field("seq", &self.seq).finish()
    }
}

impl ShmRobot {
    /// Open the link `name`, waiting up to `wait` for the controller to appear.
    pub fn open(name: &str, wait: Duration) -> Result<ShmRobot, ShmError> {
        Ok(ShmRobot {
            side: Side::open(name, "robot", "controller", wait)?,
            seq: 0,
            last_seen: 0,
        })
    }
    /// Publish a state with the task block observed with it.
    pub fn publish(&mut self, state: &LowState, task: &TaskState) {
        self.seq += 1;
        self.side.out.update_with_copy(RobotSlot {
            seq: self.seq,
            state: *state,
            task: *task,
        });
    }
    /// Fault injection (the soak, tests): set the publication counter back by `by` (at least
    /// to 0), so the next states carry sequence numbers a reader has already seen — what a
    /// robot side that restarted its counter, or replays old slots, looks like.
    pub fn rewind_sequence(&mut self, by: u64) {
        self.seq = self.seq.saturating_sub(by);
    }

    /// The newest command, if one arrived since the last call.
    pub fn newest_command(&mut self) -> Option<LowCommand> {
        let slot = *self.side.inp.get();
        if slot.seq > self.last_seen {
            self.last_seen = slot.seq;
            Some(slot.command)
        } else {
            None
        }
    }
}

/// What a server's caller adds to its loop: the task block, fault injection, logging, stop.
pub trait Serving<R> {
    /// Fill the task block for the state just read; returns the values used (0: none —
    /// the controller treats a block of the wrong size as a fault and damps).
    fn task_block(&mut self, robot: &R, values: &mut [f32; 16]) -> u32;
    /// Called with each period's state and task block just before they are published (fault
    /// injection: the soak corrupts them, freezes them or rewinds the link's counter); default:
    /// nothing.
    fn before_publish(
        &mut self,
        _period: u64,
        _state: &mut LowState,
        _task: &mut TaskState,
        _link: &mut ShmRobot,
    ) {
    }
    /// Called after each control period the robot ran (a gantry pins the simulated pelvis
    /// here); an error stops the server. Default: nothing.
    fn after_write(&mut self, _robot: &mut R) -> Result<(), HalError> {
        Ok(())
    }
    /// The command guard's decision of a period that is not routine (a refused non-finite
    /// command, a watchdog trip): the server logs it. Default: nothing.
    fn on_guard(&mut self, _period: u64, _event: GuardEvent) {}
    /// Whether to stop now (a signal, a test). Default: never.
    fn stop(&mut self) -> bool {
        false
    }
}

/// The closure pair of [`serve_lockstep`] / [`serve_realtime`] as a [`Serving`].
struct Plain<F, S> {
    task_block: F,
    stop: S,
}

impl<R, F: FnMut(&R, &mut [f32; 16]) -> u32, S: FnMut() -> bool> Serving<R> for Plain<F, S> {
    fn task_block(&mut self, robot: &R, values: &mut [f32; 16]) -> u32 {
        (self.task_block)(robot, values)
    }
    fn stop(&mut self) -> bool {
        (self.stop)()
    }
}

/// The robot side's safety settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServeOptions {
    /// kd of the damping command the server applies on its own, N·m·s/rad (the deploy
    /// config's, 8).
    pub damping_kd: f32,
    /// Real time: damp after more than this many control periods without a fresh command.
    pub command_watchdog_periods: u32,
}

impl Default for ServeOptions {
    /// kd 8 (the deploy damping), a 3-period (100 ms) command watchdog (the controller's state
    /// watchdog mirrored).
    fn default() -> Self {
        ServeOptions {
            damping_kd: 8.0,
            command_watchdog_periods: 3,
        }
    }
}

/// What a server did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ServeStats {
    /// Control periods stepped (lockstep: commands served).
    pub periods: u64,
    /// The command guard's counters (non-finite commands refused, watchdog trips).
    pub guard: GuardStats,
}

/// Read the robot's state and publish it with its task block.
fn publish_current<R: Hal, S: Serving<R>>(
    robot: &mut R,
    link: &mut ShmRobot,
    serving: &mut S,
    period: u64,
    state: &mut LowState,
) -> Result<(), HalError> {
    robot.read(state)?;
    let mut task = TaskState {
        tick: state.tick,
        ..Default::default()
    };
    task.len = serving.task_block(robot, &mut task.values);
    serving.before_publish(period, state, &mut task, link);
    link.publish(state, &task);
    Ok(())
}

/// Serve a robot-side [`Hal`] (e.g. the simulator) over a link in **lockstep**: publish the
/// state and task block, wait for the command answering that state's tick, apply it (one control
/// period), repeat — deterministic, for replay and tests. Stops after `max_commands`, when
/// `stop` returns true, or when no command arrives for `idle_timeout` (the controller is gone).
/// A command with a NaN or infinity is refused and the damping command (kd 8) applied for its
/// period ([`serve_lockstep_with`] counts and reports them). Returns the commands served.
pub fn serve_lockstep<R: Hal>(
    robot: &mut R,
    link: &mut ShmRobot,
    task_block: impl FnMut(&R, &mut [f32; 16]) -> u32,
    idle_timeout: Duration,
    max_commands: u64,
    stop: impl FnMut() -> bool,
) -> Result<u64, HalError> {
    serve_lockstep_with(
        robot,
        link,
        &mut Plain { task_block, stop },
        idle_timeout,
        max_commands,
        ServeOptions::default().damping_kd,
    )
    .map(|s| s.periods)
}

/// [`serve_lockstep`] with the caller's [`Serving`] hooks and damping kd; returns what it did.
/// (Lockstep has no command watchdog: the world does not advance without a command.)
pub fn serve_lockstep_with<R: Hal, S: Serving<R>>(
    robot: &mut R,
    link: &mut ShmRobot,
    serving: &mut S,
    idle_timeout: Duration,
    max_commands: u64,
    damping_kd: f32,
) -> Result<ServeStats, HalError> {
    let mut state = LowState::default();
    let mut guard = CommandGuard::new(damping_kd, None);
    let mut served = 0;
    while served < max_commands {
        publish_current(robot, link, serving, served, &mut state)?;
        let deadline = Instant::now() + idle_timeout;
        let cmd = loop {
            if serving.stop() {
                return Ok(ServeStats {
                    periods: served,
                    guard: guard.stats(),
                });
            }
            if let Some(cmd) = link.newest_command()
                && cmd.tick == state.tick
            {
                break cmd;
            }
            if Instant::now() >= deadline {
                return Ok(ServeStats {
                    periods: served,
                    guard: guard.stats(),
                });
            }
            std::thread::sleep(Duration::from_micros(200));
        };
        let (event, apply) = guard.period(Some(&cmd));
        if event != GuardEvent::Applied {
            serving.on_guard(served, event);
        }
        robot.write(&apply)?;
        serving.after_write(robot)?;
        served += 1;
    }
    Ok(ServeStats {
        periods: served,
        guard: guard.stats(),
    })
}

/// Serve a robot-side [`Hal`] over a link in **real time**: every `period` (absolute
/// deadlines, no drift) apply the newest command — damping (kd 8) in place of one with a NaN
/// or infinity, and after more than 3 periods without a fresh one (the robot side's watchdog: a
/// dead controller's last command is not applied for ever) — advance one control period,
/// publish the state and task block. Until the first command the robot is held where it
/// starts (not stepped). Stops after `duration` or
/// when `stop` returns true. Returns the periods served ([`serve_realtime_with`] also counts
/// what the guard caught).
pub fn serve_realtime<R: Hal>(
    robot: &mut R,
    link: &mut ShmRobot,
    task_block: impl FnMut(&R, &mut [f32; 16]) -> u32,
    period: Duration,
    duration: Duration,
    stop: impl FnMut() -> bool,
) -> Result<u64, HalError> {
    serve_realtime_with(
        robot,
        link,
        &mut Plain { task_block, stop },
        period,
        duration,
        &ServeOptions::default(),
    )
    .map(|s| s.periods)
}

/// [`serve_realtime`] with the caller's [`Serving`] hooks and safety settings; returns what it
/// did.
pub fn serve_realtime_with<R: Hal, S: Serving<R>>(
    robot: &mut R,
    link: &mut ShmRobot,
    serving: &mut S,
    period: Duration,
    duration: Duration,
    opts: &ServeOptions,
) -> Result<ServeStats, HalError> {
    let mut state = LowState::default();
    let mut guard = CommandGuard::new(opts.damping_kd, Some(opts.command_watchdog_periods));
    let start = Instant::now();
    let mut n: u64 = 0;
    while !serving.stop() && start.elapsed() < duration {
        publish_current(robot, link, serving, n, &mut state)?;
        n += 1;
        let deadline = start + period.mul_f64(n as f64);
        if let Some(sleep) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(sleep);
        }
        let fresh = link.newest_command();
        let (event, apply) = guard.period(fresh.as_ref());
        if !matches!(
            event,
            GuardEvent::Applied | GuardEvent::Repeated | GuardEvent::Damping
        ) {
            serving.on_guard(n - 1, event);
        }
        // The world starts with its controller: until the first command it is held where it
        // is (not stepped, the same state published), as a robot hangs in its gantry until
        // its controller takes over; from then on it runs on the wall clock whatever comes.
        if guard.stats().last_command_period.is_some() {
            robot.write(&apply)?;
            serving.after_write(robot)?;
        }
    }
    Ok(ServeStats {
        periods: n,
        guard: guard.stats(),
    })
}
