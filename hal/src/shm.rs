//! The shared-memory backend: states and commands cross process boundaries over iceoryx2
//! publish-subscribe services, zero-copy, as the `repr(C)` types of this crate.
//!
//! A link `NAME` has three services: `tracc/NAME/state` ([`LowState`]) and `tracc/NAME/task`
//! ([`TaskState`], the task block observed with it), both published by the robot side, and
//! `tracc/NAME/command` ([`LowCommand`]), published by the controller. [`ShmHal`] is
//! the controller's end; [`ShmRobot`] is the robot's end (the sim server, a robot bridge).
//! Each subscriber keeps a small buffer and the reader takes the newest sample, so a slow reader
//! never sees stale data first. Opening a link first removes the shared-memory resources of dead
//! nodes (a killed process leaves its files in `/dev/shm`), so a crash never blocks the next start.
//!
//! Peers are trusted processes of this project: payloads are used in place after the usual
//! finiteness checks, with no further validation of the enum field.

use core::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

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

/// One end of a link: publishes `Tx`, subscribes to `Rx`.
struct End<Tx: Debug + ZeroCopySend + Copy + 'static, Rx: Debug + ZeroCopySend + Copy + 'static> {
    _node: Node<ipc::Service>,
    tx: Publisher<ipc::Service, Tx, ()>,
    rx: Subscriber<ipc::Service, Rx, ()>,
}

impl<Tx: Debug + ZeroCopySend + Copy + 'static, Rx: Debug + ZeroCopySend + Copy + 'static>
    End<Tx, Rx>
{
    fn open(link: &str, tx: &str, rx: &str) -> Result<Self, ShmError> {
        // iceoryx2 warns about its absent config file on every start; keep errors only unless
        // the user asks for more (IOX2_LOG_LEVEL).
        set_log_level_from_env_or(LogLevel::Error);
        remove_stale_resources()?;
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| err("creating node", e))?;
        let service = |suffix: &str| -> Result<ServiceName, ShmError> {
            format!("tracc/{link}/{suffix}")
                .as_str()
                .try_into()
                .map_err(|e| err("service name", e))
        };
        let tx_service = node
            .service_builder(&service(tx)?)
            .publish_subscribe::<Tx>()
            .subscriber_max_buffer_size(4)
            .history_size(1)
            .open_or_create()
            .map_err(|e| err(tx, e))?;
        let rx_service = node
            .service_builder(&service(rx)?)
            .publish_subscribe::<Rx>()
            .subscriber_max_buffer_size(4)
            .history_size(1)
            .open_or_create()
            .map_err(|e| err(rx, e))?;
        let tx = tx_service
            .publisher_builder()
            .create()
            .map_err(|e| err("publisher", e))?;
        let rx = rx_service
            .subscriber_builder()
            .buffer_size(4)
            .create()
            .map_err(|e| err("subscriber", e))?;
        Ok(End {
            _node: node,
            tx,
            rx,
        })
    }

    fn send(&self, value: Tx) -> Result<(), HalError> {
        let sample = self.tx.loan_uninit().map_err(|_| HalError::Backend)?;
        sample
            .write_payload(value)
            .send()
            .map_err(|_| HalError::Disconnected)?;
        Ok(())
    }

    /// The newest sample, if any arrived since the last call.
    fn newest(&self, out: &mut Rx) -> Result<bool, HalError> {
        let mut got = false;
        while let Some(sample) = self.rx.receive().map_err(|_| HalError::Disconnected)? {
            *out = *sample;
            got = true;
        }
        Ok(got)
    }
}

/// The controller's end of a link.
pub struct ShmHal {
    end: End<LowCommand, LowState>,
    task: End<LowCommand, TaskState>,
    newest: Option<LowState>,
    last_read_tick: Option<u64>,
    last_task: TaskState,
    task_received: bool,
    lockstep: Option<Duration>,
}

impl core::fmt::Debug for ShmHal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ShmHal")
            .field("last_read_tick", &self.last_read_tick)
            .finish()
    }
}

impl ShmHal {
    /// Open (or create) the link `name`.
    pub fn open(name: &str) -> Result<ShmHal, ShmError> {
        Ok(ShmHal {
            end: End::open(name, "command", "state")?,
            task: End::open(name, "task_ack", "task")?,
            newest: None,
            last_read_tick: None,
            last_task: TaskState::default(),
            task_received: false,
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
        self.last_task.block()
    }

    fn poll_task(&mut self) {
        let mut t = self.last_task;
        if self.task.newest(&mut t).unwrap_or(false) {
            self.last_task = t;
            self.task_received = true;
        }
    }

    /// Whether the task block of state `tick` has arrived.
    fn task_for(&self, tick: u64) -> bool {
        self.task_received && self.last_task.tick == tick
    }

    fn poll(&mut self) -> Result<bool, HalError> {
        let mut s = self.newest.unwrap_or_default();
        if self.end.newest(&mut s)? {
            self.newest = Some(s);
        }
        Ok(match (self.newest, self.last_read_tick) {
            (Some(s), Some(t)) => s.tick > t,
            (Some(_), None) => true,
            (None, _) => false,
        })
    }
}

impl Hal for ShmHal {
    fn read(&mut self, state: &mut LowState) -> Result<(), HalError> {
        let mut fresh = self.poll()?;
        if let Some(timeout) = self.lockstep {
            let deadline = std::time::Instant::now() + timeout;
            while !fresh && std::time::Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(1));
                fresh = self.poll()?;
            }
        }
        match (fresh, self.newest) {
            (true, Some(s)) => {
                self.last_read_tick = Some(s.tick);
                *state = s;
                self.poll_task();
                if let Some(timeout) = self.lockstep {
                    // The task block is published just before the state; it may land a moment
                    // later on its own service. Lockstep waits for the one of this tick.
                    let deadline = std::time::Instant::now() + timeout;
                    while !self.task_for(s.tick) && std::time::Instant::now() < deadline {
                        std::thread::sleep(Duration::from_millis(1));
                        self.poll_task();
                    }
                }
                Ok(())
            }
            _ => Err(HalError::NoData),
        }
    }

    fn write(&mut self, cmd: &LowCommand) -> Result<(), HalError> {
        if !cmd.is_finite() {
            return Err(HalError::InvalidCommand);
        }
        self.end.send(*cmd)
    }
}

/// The robot's end of a link (the sim server, a hardware bridge).
pub struct ShmRobot {
    end: End<LowState, LowCommand>,
    task: End<TaskState, LowCommand>,
}

impl core::fmt::Debug for ShmRobot {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ShmRobot").finish()
    }
}

impl ShmRobot {
    /// Open (or create) the link `name`.
    pub fn open(name: &str) -> Result<ShmRobot, ShmError> {
        Ok(ShmRobot {
            end: End::open(name, "state", "command")?,
            task: End::open(name, "task", "task_ack")?,
        })
    }
    /// Publish a state.
    pub fn publish(&self, state: &LowState) -> Result<(), HalError> {
        self.end.send(*state)
    }
    /// Publish the task block observed with a state.
    pub fn publish_task(&self, task: &TaskState) -> Result<(), HalError> {
        self.task.send(*task)
    }
    /// The newest command received since the last call, if any.
    pub fn newest_command(&self, out: &mut LowCommand) -> Result<bool, HalError> {
        self.end.newest(out)
    }
}

/// Serve a robot-side [`Hal`] (e.g. the simulator) over a link in **lockstep**: publish the
/// state and task block, wait for the command answering that state's tick, apply it (one control
/// period), repeat — deterministic, for replay and tests. Stops when `stop` returns true or when
/// no command arrives for `idle_timeout` (the controller is gone).
pub fn serve_lockstep<R: Hal>(
    robot: &mut R,
    link: &ShmRobot,
    mut task_block: impl FnMut(&R, &mut [f32; 16]) -> u32,
    idle_timeout: Duration,
    mut stop: impl FnMut() -> bool,
) -> Result<u64, HalError> {
    let mut state = LowState::default();
    let mut served = 0;
    loop {
        robot.read(&mut state)?;
        let mut task = TaskState {
            tick: state.tick,
            ..Default::default()
        };
        task.len = task_block(robot, &mut task.values);
        link.publish_task(&task)?;
        link.publish(&state)?;
        let deadline = std::time::Instant::now() + idle_timeout;
        let mut cmd = LowCommand::default();
        let mut polls = 0u32;
        loop {
            if stop() {
                return Ok(served);
            }
            if link.newest_command(&mut cmd)? && cmd.tick == state.tick {
                break;
            }
            if std::time::Instant::now() >= deadline {
                return Ok(served);
            }
            // A controller that connects late has missed the first publication: repeat the
            // state every 5 ms until it answers (it ignores ticks it has already read).
            polls += 1;
            if polls.is_multiple_of(25) {
                link.publish_task(&task)?;
                link.publish(&state)?;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        match robot.write(&cmd) {
            Ok(()) | Err(HalError::InvalidCommand) => {}
            Err(e) => return Err(e),
        }
        served += 1;
    }
}
