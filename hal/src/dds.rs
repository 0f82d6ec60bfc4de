//! The DDS transport to the G1 (feature `dds`): Unitree's `LowCmd_` on `rt/lowcmd` and
//! `LowState_` on `rt/lowstate`, domain 0, over [`rustdds`] (pure Rust RTPS).
//!
//! Why rustdds: it exchanged both messages with a CycloneDDS 0.10.5 peer (the G1's on-board
//! DDS) in both directions with every CRC valid, builds in about a minute with no native part
//! (the project's native parts are pinned registry wheels; `cyclors` would add cmake and a C
//! build), and `dust_dds` did not interoperate (`../shared/g1/hal.md`). Two rules come from
//! that exchange and are encoded here: the command writer is **reliable, keep-last 1** with a
//! short blocking time (a best-effort writer never matched the robot's reliable reader), and
//! every writer and reader gets its QoS passed explicitly (with `None` rustdds silently takes
//! the topic's). States are read best-effort, keep-last 1.
//!
//! Messages cross as their serialized bytes ([`Frame`]): [`crate::unitree`] owns the XCDR1
//! encoding and the CRC over the C image, so rustdds only moves bytes ([`RawCdr`]).
//!
//! rustdds runs its own threads and allocates per sample; the control loop must see neither.
//! The runtime therefore runs this transport in a separate **bridge process** between DDS and
//! the iceoryx2 link ([`crate::shm`]); [`DdsHal`] is the controller-side endpoint as a
//! [`Hal`] (the bridge's and the conformance suite's view), [`RobotSide`] the robot's side
//! (the DDS simulated G1).
//!
//! Only the robot-facing interface is announced ([`interface_ipv4`], `with_only_networks`); on
//! a machine without multicast on loopback, same-host participants find each other through
//! rustdds' unicast "localhost peers".

use std::net::{IpAddr, Ipv4Addr};
use std::time::{Duration, Instant};

use rustdds::no_key::{DataReader, DataWriter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{
    DomainParticipant, DomainParticipantBuilder, QosPolicies, QosPolicyBuilder,
    RepresentationIdentifier, TopicKind,
};

use crate::unitree::{
    CDR_LE_HEADER, LOW_CMD_PAYLOAD, LOW_STATE_PAYLOAD, LowCmdMsg, LowStateMsg, RobotLink,
};
use crate::{Hal, HalError, LowCommand, LowState, TaskState};

/// The DDS domain the G1 uses.
pub const DOMAIN_ID: u16 = 0;
/// The command topic.
pub const LOW_CMD_TOPIC: &str = "rt/lowcmd";
/// The state topic.
pub const LOW_STATE_TOPIC: &str = "rt/lowstate";
/// The task block from perception (tracc's own topic: the object's state as the task layer's
/// observation block needs it; on the robot a motion-capture or vision node publishes it, the
/// DDS simulated G1 publishes its scene's). Payload: `tick` u64, `len` u32, 16 × f32, LE.
pub const TASK_TOPIC: &str = "rt/tracc/task";
/// DDS type name of `LowCmd_`.
pub const LOW_CMD_TYPE: &str = "unitree_hg::msg::dds_::LowCmd_";
/// DDS type name of `LowState_`.
pub const LOW_STATE_TYPE: &str = "unitree_hg::msg::dds_::LowState_";
/// DDS type name of the task block.
pub const TASK_TYPE: &str = "tracc::msg::dds_::TaskBlock_";
/// Serialized size of a task block (header included).
pub const TASK_FRAME_LEN: usize = 4 + 8 + 4 + 16 * 4;

/// A DDS failure (opening participants, topics, endpoints; a refused start).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DdsError(pub String);

impl core::fmt::Display for DdsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "dds: {}", self.0)
    }
}

impl std::error::Error for DdsError {}

fn err(what: &str, e: impl core::fmt::Debug) -> DdsError {
    DdsError(format!("{what}: {e:?}"))
}

/// The IPv4 address of a network interface given by name (`lo`, `eth0`) or as an address.
pub fn interface_ipv4(name_or_addr: &str) -> Result<Ipv4Addr, DdsError> {
    if let Ok(ip) = name_or_addr.parse::<Ipv4Addr>() {
        return Ok(ip);
    }
    let ifaces = netdev::get_interfaces();
    let Some(iface) = ifaces.iter().find(|i| i.name == name_or_addr) else {
        let names: Vec<&str> = ifaces.iter().map(|i| i.name.as_str()).collect();
        return Err(DdsError(format!(
            "no network interface `{name_or_addr}` (have: {})",
            names.join(", ")
        )));
    };
    iface
        .ipv4
        .first()
        .map(|net| net.addr())
        .ok_or_else(|| DdsError(format!("interface `{name_or_addr}` has no IPv4 address")))
}

/// A serialized message as it crosses the wire: the 4-byte encapsulation header, then the
/// payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame(pub Vec<u8>);

/// rustdds adapter that moves [`Frame`]s unchanged (XCDR1 little-endian, header included).
#[derive(Debug, Clone, Copy)]
pub struct RawCdr;

impl rustdds::no_key::SerializerAdapter<Frame> for RawCdr {
    type Error = DdsError;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &Frame) -> Result<rustdds::bytes::Bytes, DdsError> {
        match value.0.get(..4) {
            Some(h) if h == CDR_LE_HEADER => {
                Ok(rustdds::bytes::Bytes::copy_from_slice(&value.0[4..]))
            }
            _ => Err(DdsError(
                "a frame must start with the CDR_LE encapsulation header".into(),
            )),
        }
    }
}

impl rustdds::no_key::DeserializerAdapter<Frame> for RawCdr {
    type Error = DdsError;
    type Decoded = Frame;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[RepresentationIdentifier::CDR_LE]
    }

    fn transform_decoded(decoded: Frame) -> Frame {
        decoded
    }
}

impl rustdds::no_key::DefaultDecoder<Frame> for RawCdr {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

/// The decoder of [`RawCdr`]: prepends the header rustdds strips.
#[derive(Debug, Clone, Copy)]
pub struct RawDecoder;

impl<'de> rustdds::no_key::Decode<'de, Frame> for RawDecoder {
    type Error = DdsError;

    fn decode_bytes(
        self,
        input_bytes: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<Frame, DdsError> {
        if encoding != RepresentationIdentifier::CDR_LE {
            return Err(DdsError(format!("unsupported encoding {encoding:?}")));
        }
        let mut bytes = Vec::with_capacity(4 + input_bytes.len());
        bytes.extend_from_slice(&CDR_LE_HEADER);
        bytes.extend_from_slice(input_bytes);
        Ok(Frame(bytes))
    }
}

/// QoS of the command writer (and the simulated robot's command reader): reliable, keep-last 1,
/// volatile, 5 ms blocking at most.
pub fn command_qos() -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_millis(5),
        })
        .history(History::KeepLast { depth: 1 })
        .durability(Durability::Volatile)
        .build()
}

/// QoS of states and task blocks: best effort, keep-last 1, volatile.
pub fn state_qos() -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(Reliability::BestEffort)
        .history(History::KeepLast { depth: 1 })
        .durability(Durability::Volatile)
        .build()
}

/// The three topics both sides use.
struct Topics {
    state: rustdds::Topic,
    task: rustdds::Topic,
    cmd: rustdds::Topic,
}

/// Join domain 0 on `interface` (announcing only it) and create the topics.
fn join(interface: Ipv4Addr) -> Result<(DomainParticipant, Topics), DdsError> {
    let dp = DomainParticipantBuilder::new(DOMAIN_ID)
        .with_only_networks([IpAddr::V4(interface)])
        .build()
        .map_err(|e| err("creating the domain participant", e))?;
    let topic = |name: &str, type_name: &str, qos: &QosPolicies| {
        dp.create_topic(name.into(), type_name.into(), qos, TopicKind::NoKey)
            .map_err(|e| err(&format!("creating topic {name}"), e))
    };
    let (cq, sq) = (command_qos(), state_qos());
    let topics = Topics {
        state: topic(LOW_STATE_TOPIC, LOW_STATE_TYPE, &sq)?,
        task: topic(TASK_TOPIC, TASK_TYPE, &sq)?,
        cmd: topic(LOW_CMD_TOPIC, LOW_CMD_TYPE, &cq)?,
    };
    Ok((dp, topics))
}

/// The newest frame a reader holds (older ones are taken and dropped).
fn newest(reader: &mut DataReader<Frame, RawCdr>) -> Option<Frame> {
    let mut last = None;
    // A sample that fails to deserialize is skipped; a failing take ends the drain.
    while let Ok(Some(s)) = reader.take_next_sample() {
        last = Some(s.into_value());
    }
    last
}

/// Writers of `rt/lowcmd` other than `own` that the participant has discovered.
fn command_publishers(dp: &DomainParticipant) -> usize {
    dp.discovered_writers()
        .iter()
        .filter(|w| w.publication_topic_data.topic_name == LOW_CMD_TOPIC)
        .count()
}

/// The controller's side of the robot's DDS link: writes `LowCmd_`, reads `LowState_` and the
/// task block, through a [`RobotLink`] (corrupt states dropped and counted, `mode_machine`
/// copied into every command, no command before the first valid state).
///
/// As a [`Hal`]: `read` yields the newest valid state (the base estimate invalid: the robot
/// measures neither pelvis position nor velocity; the bridge fills it from its estimator),
/// `write` sends the command with the robot's `mode_machine` (`Err(NoData)` before the first
/// valid state).
pub struct DdsHal {
    // Field order is drop order: endpoints before their participant.
    cmd: DataWriter<Frame, RawCdr>,
    state: DataReader<Frame, RawCdr>,
    task: DataReader<Frame, RawCdr>,
    participant: DomainParticipant,
    link: RobotLink,
    task_block: TaskState,
    lockstep: Option<Duration>,
    epoch: Instant,
    last_tick: Option<u64>,
}

impl core::fmt::Debug for DdsHal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("DdsHal")
            .field("received", &self.link.received())
            .field("dropped", &self.link.dropped())
            .finish()
    }
}

impl DdsHal {
    /// Join domain 0 on `interface`, listen for `discovery` (the robot's start-up practice:
    /// refuse to run while another process publishes `rt/lowcmd`), then create the command
    /// writer. Errors name what failed; a second commander is refused.
    pub fn open(interface: Ipv4Addr, discovery: Duration) -> Result<DdsHal, DdsError> {
        let (participant, topics) = join(interface)?;
        let (cq, sq) = (command_qos(), state_qos());
        let sub = participant
            .create_subscriber(&sq)
            .map_err(|e| err("creating the subscriber", e))?;
        let state = sub
            .create_datareader_no_key::<Frame, RawCdr>(&topics.state, Some(sq.clone()))
            .map_err(|e| err("creating the rt/lowstate reader", e))?;
        let task = sub
            .create_datareader_no_key::<Frame, RawCdr>(&topics.task, Some(sq.clone()))
            .map_err(|e| err("creating the task reader", e))?;
        let until = Instant::now() + discovery;
        loop {
            let n = command_publishers(&participant);
            if n > 0 {
                return Err(DdsError(format!(
                    "{n} other publisher(s) of {LOW_CMD_TOPIC} on domain {DOMAIN_ID}: another \
                     controller (or the robot's motion service) is commanding the motors; stop it \
                     first"
                )));
            }
            if Instant::now() >= until {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let publisher = participant
            .create_publisher(&cq)
            .map_err(|e| err("creating the publisher", e))?;
        let cmd = publisher
            .create_datawriter_no_key::<Frame, RawCdr>(&topics.cmd, Some(cq.clone()))
            .map_err(|e| err("creating the rt/lowcmd writer", e))?;
        Ok(DdsHal {
            cmd,
            state,
            task,
            participant,
            link: RobotLink::new(),
            task_block: TaskState::default(),
            lockstep: None,
            epoch: Instant::now(),
            last_tick: None,
        })
    }

    /// Lockstep: `read` waits up to `timeout` for a new valid state before `Err(NoData)`.
    pub fn lockstep(mut self, timeout: Duration) -> DdsHal {
        self.lockstep = Some(timeout);
        self
    }

    /// The link's counters and the latest message.
    pub fn link(&self) -> &RobotLink {
        &self.link
    }

    /// The newest task block received (`len` 0 before the first).
    pub fn task_block(&mut self) -> &TaskState {
        if let Some(f) = newest(&mut self.task)
            && let Some(t) = decode_task(&f.0)
        {
            self.task_block = t;
        }
        &self.task_block
    }

    /// Other publishers of `rt/lowcmd` discovered now (a second commander).
    pub fn other_command_publishers(&self) -> usize {
        // Our own writer is local, not discovered.
        command_publishers(&self.participant)
    }

    fn poll(&mut self, state: &mut LowState) -> bool {
        let mut fresh = false;
        while let Ok(Some(s)) = self.state.take_next_sample() {
            let stamp_ns = self.epoch.elapsed().as_nanos() as u64;
            let mut next = *state;
            // A repeated state (the same robot tick) is valid but not new.
            if self
                .link
                .on_state(&s.value().0, stamp_ns, &mut next)
                .is_ok()
                && self.last_tick != Some(next.tick)
            {
                self.last_tick = Some(next.tick);
                *state = next;
                fresh = true;
            }
        }
        fresh
    }
}

impl Hal for DdsHal {
    fn read(&mut self, state: &mut LowState) -> Result<(), HalError> {
        let mut fresh = self.poll(state);
        if let Some(timeout) = self.lockstep {
            let deadline = Instant::now() + timeout;
            while !fresh && Instant::now() < deadline {
                std::thread::sleep(Duration::from_micros(200));
                fresh = self.poll(state);
            }
        }
        if fresh { Ok(()) } else { Err(HalError::NoData) }
    }

    fn write(&mut self, cmd: &LowCommand) -> Result<(), HalError> {
        if !cmd.is_finite() {
            return Err(HalError::InvalidCommand);
        }
        self.publish_unchecked(cmd)
    }
}

impl DdsHal {
    /// Send a command **without** the finiteness check of [`Hal::write`]: fault injection only
    /// (tests of the robot side, which must refuse it). A controller uses `write`.
    pub fn publish_unchecked(&mut self, cmd: &LowCommand) -> Result<(), HalError> {
        let mut bytes = vec![0u8; 4 + LOW_CMD_PAYLOAD];
        let Some(out) = bytes.first_chunk_mut::<{ 4 + LOW_CMD_PAYLOAD }>() else {
            return Err(HalError::Backend);
        };
        self.link.command(cmd, out).ok_or(HalError::NoData)?;
        self.cmd
            .write(Frame(bytes), None)
            .map_err(|_| HalError::Backend)
    }
}

/// Encode a task block frame.
pub fn encode_task(t: &TaskState) -> Frame {
    let mut b = Vec::with_capacity(TASK_FRAME_LEN);
    b.extend_from_slice(&CDR_LE_HEADER);
    b.extend_from_slice(&t.tick.to_le_bytes());
    b.extend_from_slice(&t.len.to_le_bytes());
    for v in t.values {
        b.extend_from_slice(&v.to_le_bytes());
    }
    Frame(b)
}

/// Decode a task block frame (`None`: wrong length, header or `len`).
pub fn decode_task(b: &[u8]) -> Option<TaskState> {
    if b.len() != TASK_FRAME_LEN || b[..4] != CDR_LE_HEADER {
        return None;
    }
    let tick = u64::from_le_bytes(b[4..12].try_into().ok()?);
    let len = u32::from_le_bytes(b[12..16].try_into().ok()?);
    if len > 16 {
        return None;
    }
    let mut values = [0f32; 16];
    for (i, v) in values.iter_mut().enumerate() {
        *v = f32::from_le_bytes(b[16 + 4 * i..20 + 4 * i].try_into().ok()?);
    }
    Some(TaskState { tick, len, values })
}

/// The robot's side: publishes `LowState_` and task blocks, receives `LowCmd_` — what the DDS
/// simulated G1 (`runtime sim-server --transport dds`) speaks.
pub struct RobotSide {
    state: DataWriter<Frame, RawCdr>,
    task: DataWriter<Frame, RawCdr>,
    cmd: DataReader<Frame, RawCdr>,
    _participant: DomainParticipant,
}

impl core::fmt::Debug for RobotSide {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("RobotSide")
    }
}

impl RobotSide {
    /// Join domain 0 on `interface` as the robot.
    pub fn open(interface: Ipv4Addr) -> Result<RobotSide, DdsError> {
        let (participant, topics) = join(interface)?;
        let (cq, sq) = (command_qos(), state_qos());
        let publisher = participant
            .create_publisher(&sq)
            .map_err(|e| err("creating the publisher", e))?;
        let state = publisher
            .create_datawriter_no_key::<Frame, RawCdr>(&topics.state, Some(sq.clone()))
            .map_err(|e| err("creating the rt/lowstate writer", e))?;
        let task = publisher
            .create_datawriter_no_key::<Frame, RawCdr>(&topics.task, Some(sq.clone()))
            .map_err(|e| err("creating the task writer", e))?;
        let sub = participant
            .create_subscriber(&cq)
            .map_err(|e| err("creating the subscriber", e))?;
        let cmd = sub
            .create_datareader_no_key::<Frame, RawCdr>(&topics.cmd, Some(cq.clone()))
            .map_err(|e| err("creating the rt/lowcmd reader", e))?;
        Ok(RobotSide {
            state,
            task,
            cmd,
            _participant: participant,
        })
    }

    /// Publish a state (already sealed, or deliberately corrupted by a test).
    pub fn publish_state(&self, msg: &LowStateMsg) -> Result<(), DdsError> {
        let mut bytes = vec![0u8; 4 + LOW_STATE_PAYLOAD];
        if let Some(out) = bytes.first_chunk_mut::<{ 4 + LOW_STATE_PAYLOAD }>() {
            msg.encode_cdr(out);
        }
        self.state
            .write(Frame(bytes), None)
            .map_err(|e| err("writing rt/lowstate", e))
    }

    /// Publish the task block observed with a state.
    pub fn publish_task(&self, t: &TaskState) -> Result<(), DdsError> {
        self.task
            .write(encode_task(t), None)
            .map_err(|e| err("writing the task block", e))
    }

    /// Every command received since the last call, decoded (a bad CRC, length or header is an
    /// `Err`; the caller counts and ignores it, as the robot does).
    pub fn commands(&mut self) -> Vec<Result<LowCmdMsg, crate::unitree::CodecError>> {
        let mut out = Vec::new();
        while let Ok(Some(s)) = self.cmd.take_next_sample() {
            out.push(LowCmdMsg::decode_cdr(&s.value().0));
        }
        out
    }
}
