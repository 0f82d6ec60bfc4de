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

use crate::{Hal, HalError, LowCommand, LowState, TaskState};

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

/// Read the robot's state and publish it with its task block.
fn publish_current<R: Hal>(
    robot: &mut R,
    link: &mut ShmRobot,
    task_block: &mut impl FnMut(&R, &mut [f32; 16]) -> u32,
    state: &mut LowState,
) -> Result<(), HalError> {
    robot.read(state)?;
    let mut task = TaskState {
        tick: state.tick,
        ..Default::default()
    };
    task.len = task_block(robot, &mut task.values);
    link.publish(state, &task);
    Ok(())
}

/// Serve a robot-side [`Hal`] (e.g. the simulator) over a link in **lockstep**: publish the
/// state and task block, wait for the command answering that state's tick, apply it (one control
/// period), repeat — deterministic, for replay and tests. Stops after `max_commands`, when
/// `stop` returns true, or when no command arrives for `idle_timeout` (the controller is gone).
/// Returns the commands served.
pub fn serve_lockstep<R: Hal>(
    robot: &mut R,
    link: &mut ShmRobot,
    mut task_block: impl FnMut(&R, &mut [f32; 16]) -> u32,
    idle_timeout: Duration,
    max_commands: u64,
    mut stop: impl FnMut() -> bool,
) -> Result<u64, HalError> {
    let mut state = LowState::default();
    let mut served = 0;
    while served < max_commands {
        publish_current(robot, link, &mut task_block, &mut state)?;
        let deadline = Instant::now() + idle_timeout;
        let cmd = loop {
            if stop() {
                return Ok(served);
            }
            if let Some(cmd) = link.newest_command()
                && cmd.tick == state.tick
            {
                break cmd;
            }
            if Instant::now() >= deadline {
                return Ok(served);
            }
            std::thread::sleep(Duration::from_micros(200));
        };
        match robot.write(&cmd) {
            Ok(()) | Err(HalError::InvalidCommand) => {}
            Err(e) => return Err(e),
        }
        served += 1;
    }
    Ok(served)
}

/// Serve a robot-side [`Hal`] over a link in **real time**: every `period` (absolute
/// deadlines, no drift) apply the newest command — damping (kd 8) until the first one arrives —
/// advance one control period, publish the state and task block. Stops after `duration` or when
/// `stop` returns true. Returns the periods served.
pub fn serve_realtime<R: Hal>(
    robot: &mut R,
    link: &mut ShmRobot,
    mut task_block: impl FnMut(&R, &mut [f32; 16]) -> u32,
    period: Duration,
    duration: Duration,
    mut stop: impl FnMut() -> bool,
) -> Result<u64, HalError> {
    let mut state = LowState::default();
    let mut cmd = LowCommand::damping(0, 8.0);
    let start = Instant::now();
    let mut n: u64 = 0;
    while !stop() && start.elapsed() < duration {
        publish_current(robot, link, &mut task_block, &mut state)?;
        n += 1;
        let deadline = start + period.mul_f64(n as f64);
        if let Some(sleep) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(sleep);
        }
        if let Some(c) = link.newest_command() {
            cmd = c;
        }
        match robot.write(&cmd) {
            Ok(()) | Err(HalError::InvalidCommand) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}
