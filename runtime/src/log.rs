//! The tick log.
//!
//! ```text
//! file    = header record* trailer
//! header  = MAGIC (8 bytes "TRACCLOG") | FORMAT_VERSION (u32 LE) | len (u32 LE) | meta (postcard) | crc32(meta) (u32 LE)
//! record  = len (u32 LE, ≤ MAX_RECORD_BYTES) | TickRecord (postcard, len bytes) | crc32(TickRecord bytes) (u32 LE)
//! trailer = 0xFFFF_FFFF (u32 LE, where a record's len would be) | TRAILER_MAGIC (8 bytes "TRACCEND")
//!           | records (u64 LE) | checksum (u32 LE: CRC-32 over every record's bytes, len and CRC
//!           included, in order) | crc32(the 20 bytes from TRAILER_MAGIC on) (u32 LE)
//! ```
//! CRC-32 is the IEEE polynomial (`crc32fast`). Records are encoded into a caller-owned
//! buffer of [`MAX_RECORD_BYTES`], so logging a tick allocates nothing.
//!
//! **Completeness.** A record's own CRC names a damaged record; what it cannot tell is whether
//! records are missing at the end: a log cut exactly at a record boundary (a crash, a kill, a
//! full disk) is a valid prefix. So a clean shutdown ([`LogWriter::finish`]) writes the trailer,
//! and a reader knows the log is whole only when the trailer is there, ends the file and agrees
//! with the records before it (their count and their running checksum). [`Records`] yields the
//! intact prefix in every case; [`Records::end`] then says how the log ended ([`LogEnd`]):
//! complete, or not — cut at record N with no trailer ([`LogError::Cut`]), a trailer that does
//! not match ([`LogError::TrailerMismatch`], [`LogError::BadTrailer`]), a broken record — and for
//! formats before 4, which had no trailer, that completeness cannot be checked.
//!
//! ## Format versions
//! - 1: the first format.
//! - 2: each record ends with the backend's task-layer report ([`TickRecord::task`], `None`
//!   where the backend has no task layer), and the reference motion is sampled as the trainer
//!   samples it (interpolated between frames; version 1 took the frame at or before the tick).
//! - 3: the state grows what the robot's start-up and safety rules need (per motor: casing and
//!   winding temperature and the error word; the robot's status: remote buttons, mode_machine,
//!   its own tick — [`hal::RobotStatus`]), each record ends with the operator's terminal inputs
//!   ([`TickRecord::operator`]), and [`Safety`] and [`DampingReason`] gained variants (appended,
//!   so older records decode unchanged). Version-1 and -2 states read with those fields zero.
//! - 4: a clean shutdown ends the log with the trailer (above), and each record ends with the
//!   link's faults of its tick ([`TickRecord::link_faults`]: a command the backend refused, a
//!   task block of the wrong size or with a NaN), the inputs replay needs to reproduce the
//!   damping they caused. Version-3 records read with no link faults.
//!
//! This build writes version [`FORMAT_VERSION`] and reads every version from
//! [`OLDEST_READABLE_VERSION`] on (version-1 records read with no task report); others are
//! refused with [`LogError::Version`] naming the file's version.

use g1_model::contract::{ACTION_DIM, MAX_OBS_DIM};
use hal::{LowCommand, LowState};
use serde::{Deserialize, Serialize};

/// File magic.
pub const MAGIC: [u8; 8] = *b"TRACCLOG";
/// Log format version; bump on any change of the header or record layout (module docs).
pub const FORMAT_VERSION: u32 = 4;
/// The oldest format version this build still reads.
pub const OLDEST_READABLE_VERSION: u32 = 1;
/// Upper bound of one encoded record (postcard varints make records smaller).
pub const MAX_RECORD_BYTES: usize = 8192;
/// Upper bound of the encoded header metadata.
pub const MAX_META_BYTES: usize = 1024;
/// Where a record's length would be, the trailer's mark (format 4; no record is this long).
pub const TRAILER_MARK: u32 = u32::MAX;
/// The trailer's magic, after its mark.
pub const TRAILER_MAGIC: [u8; 8] = *b"TRACCEND";
/// Bytes of the trailer: mark, magic, record count, checksum, the trailer's own CRC.
pub const TRAILER_BYTES: usize = 4 + 8 + 8 + 4 + 4;
/// The first format version with a trailer.
pub const FIRST_VERSION_WITH_TRAILER: u32 = 4;

/// What a log is about: enough to re-run the controller on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogMeta {
    /// Task name.
    pub task: heapless::String<32>,
    /// SHA-256 of the policy file, hex.
    pub policy_sha256: heapless::String<64>,
    /// Release time τ, s.
    pub tau_s: f64,
    /// Control period, s.
    pub control_dt_s: f64,
    /// Backend name (`sim`, `shm`, …).
    pub backend: heapless::String<16>,
    /// SHA-256 of the reference motion file, hex (empty: the standing pose).
    pub reference_sha256: heapless::String<64>,
}

/// Safety state of the controller at a tick. New variants are only ever appended (postcard
/// encodes the variant index, so older logs keep decoding).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Safety {
    /// Running the policy.
    Running,
    /// Damping, with the reason it was entered (never left by itself).
    Damping(DampingReason),
    /// Deploy start-up: zero torque until the operator starts (format 3).
    Passive,
    /// Deploy start-up: the timed ramp from the measured pose to the default pose (format 3).
    Ramp,
    /// Deploy start-up: holding the default pose until the operator enables the policy
    /// (format 3).
    Hold,
}

/// Why the controller entered damping.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DampingReason {
    /// No fresh state within the watchdog bound.
    StaleState,
    /// A NaN or infinity in the state (field group named by index: 0 motors, 1 IMU, 2 base).
    NonFiniteState(u8),
    /// The policy produced a non-finite action or failed.
    PolicyFault,
    /// The pelvis tilted beyond the bound.
    Tilt,
    /// An e-stop was requested.
    EStop,
    /// The HAL refused or failed to send a command.
    CommandFailed,
    /// The state carries no valid base estimate (pelvis position / velocity).
    NoBaseEstimate,
    /// A joint moved faster than its velocity limit allows.
    JointVelocity(u8),
    /// The task observation given to the controller has the wrong size.
    TaskObservation,
    /// The operator pressed an e-stop button on the wireless remote (Select or B; format 3).
    RemoteEStop,
    /// The pelvis turned faster than the deploy bound on some axis (format 3).
    AngularVelocity,
    /// A motor's winding is hotter than the deploy bound (motor index; format 3).
    WindingTemperature(u8),
    /// A motor's casing is hotter than the deploy bound (motor index; format 3).
    CasingTemperature(u8),
    /// The run ended (its duration, or the operator quit): the robot is left damped, never
    /// under an active command nobody sends any more (format 3).
    RunEnded,
}

/// Names of the events in [`TaskReport::events`]: bit `i` is the event named `EVENT_NAMES[i]`
/// (the task layer's `task::Event` names; frozen with the log format).
pub const EVENT_NAMES: [&str; 7] = [
    "strike",
    "ball-contact",
    "ball-in-goal",
    "inversion",
    "bilateral-palm-contact",
    "on-box-top",
    "on-log",
];

/// What the backend's task layer (the in-process simulation's `task::TaskTracker`, judging at
/// physics rate) reports **after** a tick's command ran its control period: the state a run's
/// task verdict is taken from. Not an input of the controller (replay ignores it).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TaskReport {
    /// Time of the task layer's episode, s (physics steps × physics period).
    pub t_s: f64,
    /// The robot has fallen (latched: a trunk collider touched the floor or an object, or the
    /// pelvis came within 0.3 m of the support under it).
    pub fallen: bool,
    /// Table IV's success hold was reached (latched; a success also needs `!fallen`).
    pub success_latched: bool,
    /// When it latched, s of the task layer's episode.
    pub success_t_s: Option<f64>,
    /// Consecutive time the success condition has held, s.
    pub hold_s: f64,
    /// Latched events, one bit each in [`EVENT_NAMES`] order.
    pub events: u8,
}

/// Everything about one control tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    /// Controller tick (0, 1, …).
    pub tick: u64,
    /// Controller time, ns (tick × control period).
    pub t_ns: u64,
    /// The state read this tick (`None`: no fresh state).
    pub state: Option<LowState>,
    /// Whether an e-stop was requested this tick (an input, logged for replay).
    pub estop: bool,
    /// The observation given to the policy (empty when the policy did not run).
    pub obs: heapless::Vec<f32, MAX_OBS_DIM>,
    /// The policy's action (zeros when it did not run).
    pub action: [f32; ACTION_DIM],
    /// The command written.
    pub command: LowCommand,
    /// Safety state after this tick.
    pub safety: Safety,
    /// The backend's task-layer report after this tick's control period (format 2; `None`
    /// from a backend without a task layer, e.g. shared memory, and in version-1 logs).
    pub task: Option<TaskReport>,
    /// The operator's terminal inputs this tick ([`operator`] bits; format 3, 0 before): with
    /// the state's remote buttons, what the deploy start-up reacted to (logged for replay).
    pub operator: u8,
    /// What the backend link failed at this tick ([`link_fault`] bits; format 4, 0 before):
    /// inputs of the controller like the state, logged so replay reproduces the damping they
    /// caused.
    pub link_faults: u8,
}

/// Bits of [`TickRecord::link_faults`].
pub mod link_fault {
    /// The backend refused or failed to send this tick's command (the controller damps with
    /// `CommandFailed` from this tick on; the record's command is the one that failed).
    pub const COMMAND_FAILED: u8 = 1 << 0;
    /// The task block that came with the state was unusable (the wrong size, a NaN or
    /// infinity, or the task layer failed to produce it): the controller was given none and
    /// damps with `TaskObservation`.
    pub const TASK_BLOCK: u8 = 1 << 1;
}

/// Bits of [`TickRecord::operator`]: the operator's terminal (keyboard) inputs.
pub mod operator {
    /// Start: leave zero torque, ramp to the default pose.
    pub const START: u8 = 1 << 0;
    /// Enable the policy (from the hold).
    pub const ENABLE: u8 = 1 << 1;
}

/// A motor's state as formats 1 and 2 logged it (no temperatures, no error word).
#[derive(Serialize, Deserialize)]
struct MotorStateV2 {
    q_rad: f32,
    dq_rad_s: f32,
    tau_est_nm: f32,
}

/// The state as formats 1 and 2 logged it (no robot status).
#[derive(Serialize, Deserialize)]
struct LowStateV2 {
    tick: u64,
    stamp_ns: u64,
    motors: [MotorStateV2; g1_model::NUM_JOINTS],
    imu: hal::ImuState,
    base: hal::BaseEstimate,
}

impl From<LowStateV2> for LowState {
    fn from(s: LowStateV2) -> LowState {
        let mut out = LowState {
            tick: s.tick,
            stamp_ns: s.stamp_ns,
            imu: s.imu,
            base: s.base,
            ..Default::default()
        };
        for (o, m) in out.motors.iter_mut().zip(&s.motors) {
            o.q_rad = m.q_rad;
            o.dq_rad_s = m.dq_rad_s;
            o.tau_est_nm = m.tau_est_nm;
        }
        out
    }
}

/// A version-1 record (no task report) and, with `task`, a version-2 record.
#[derive(Serialize, Deserialize)]
struct TickRecordV1 {
    tick: u64,
    t_ns: u64,
    state: Option<LowStateV2>,
    estop: bool,
    obs: heapless::Vec<f32, MAX_OBS_DIM>,
    action: [f32; ACTION_DIM],
    command: LowCommand,
    safety: Safety,
}

/// A version-2 record (postcard has no `flatten`: the fields are spelled out).
#[derive(Serialize, Deserialize)]
struct TickRecordV2 {
    tick: u64,
    t_ns: u64,
    state: Option<LowStateV2>,
    estop: bool,
    obs: heapless::Vec<f32, MAX_OBS_DIM>,
    action: [f32; ACTION_DIM],
    command: LowCommand,
    safety: Safety,
    task: Option<TaskReport>,
}

/// A version-3 record (no link faults).
#[derive(Serialize, Deserialize)]
struct TickRecordV3 {
    tick: u64,
    t_ns: u64,
    state: Option<LowState>,
    estop: bool,
    obs: heapless::Vec<f32, MAX_OBS_DIM>,
    action: [f32; ACTION_DIM],
    command: LowCommand,
    safety: Safety,
    task: Option<TaskReport>,
    operator: u8,
}

impl From<TickRecordV3> for TickRecord {
    fn from(r: TickRecordV3) -> TickRecord {
        TickRecord {
            tick: r.tick,
            t_ns: r.t_ns,
            state: r.state,
            estop: r.estop,
            obs: r.obs,
            action: r.action,
            command: r.command,
            safety: r.safety,
            task: r.task,
            operator: r.operator,
            link_faults: 0,
        }
    }
}

impl From<TickRecordV1> for TickRecord {
    fn from(r: TickRecordV1) -> TickRecord {
        TickRecord {
            tick: r.tick,
            t_ns: r.t_ns,
            state: r.state.map(LowState::from),
            estop: r.estop,
            obs: r.obs,
            action: r.action,
            command: r.command,
            safety: r.safety,
            task: None,
            operator: 0,
            link_faults: 0,
        }
    }
}

impl From<TickRecordV2> for TickRecord {
    fn from(r: TickRecordV2) -> TickRecord {
        let task = r.task;
        TickRecord {
            task,
            ..TickRecord::from(TickRecordV1 {
                tick: r.tick,
                t_ns: r.t_ns,
                state: r.state,
                estop: r.estop,
                obs: r.obs,
                action: r.action,
                command: r.command,
                safety: r.safety,
            })
        }
    }
}

pub use heapless;

impl Default for TickRecord {
    /// An empty record (no allocation): reuse one across ticks.
    fn default() -> Self {
        TickRecord {
            tick: 0,
            t_ns: 0,
            state: None,
            estop: false,
            obs: heapless::Vec::new(),
            action: [0.0; ACTION_DIM],
            command: LowCommand::default(),
            safety: Safety::Running,
            task: None,
            operator: 0,
            link_faults: 0,
        }
    }
}

/// Why a log could not be read (past the intact prefix), or why it is not complete.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogError {
    /// The file does not start with the magic.
    BadMagic,
    /// Written by another format version.
    Version {
        /// The file's version.
        found: u32,
    },
    /// The header is cut short or fails its checksum.
    BadHeader,
    /// The log ends inside record `record` (0-based) at byte `offset`.
    Truncated {
        /// Index of the broken record.
        record: u64,
        /// Byte offset where it starts.
        offset: u64,
    },
    /// Record `record` at byte `offset` fails its checksum (CRC-32).
    Corrupt {
        /// Index of the broken record.
        record: u64,
        /// Byte offset where it starts.
        offset: u64,
    },
    /// Record `record` at byte `offset` passes its checksum but does not decode in the log's
    /// format version (or claims a length no record has).
    Undecodable {
        /// Index of the broken record.
        record: u64,
        /// Byte offset where it starts.
        offset: u64,
    },
    /// The log ends at a record boundary after `records` records with no trailer (format 4
    /// on): its writer did not shut down cleanly, so later records may be missing.
    Cut {
        /// Records present (all intact).
        records: u64,
    },
    /// The trailer after `records` records does not agree with them.
    TrailerMismatch {
        /// Records present (all intact).
        records: u64,
        /// Records the trailer counts.
        trailer_records: u64,
        /// Whether the running checksum over the records matches the trailer's.
        checksum_matches: bool,
    },
    /// The trailer after `records` records fails its own checksum.
    BadTrailer {
        /// Records present (all intact).
        records: u64,
    },
    /// Bytes follow the trailer, from byte `offset`.
    AfterTrailer {
        /// Byte offset of the first byte after the trailer.
        offset: u64,
    },
    /// A record or header does not fit the encoding buffer.
    TooLarge,
}

impl core::fmt::Display for LogError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LogError::BadMagic => write!(f, "not a tracc log (bad magic)"),
            LogError::Version { found } => write!(
                f,
                "log format version {found}: this build reads versions {OLDEST_READABLE_VERSION} to {FORMAT_VERSION}"
            ),
            LogError::BadHeader => write!(f, "log header is truncated or corrupt"),
            LogError::Truncated { record, offset } => {
                write!(f, "log is truncated in record {record} (byte {offset})")
            }
            LogError::Corrupt { record, offset } => write!(
                f,
                "log record {record} (byte {offset}) is corrupt: it fails its checksum (CRC-32)"
            ),
            LogError::Undecodable { record, offset } => write!(
                f,
                "log record {record} (byte {offset}) is corrupt: it does not decode as this format version"
            ),
            LogError::Cut { records } => write!(
                f,
                "log is cut at record {records}: no trailer (its writer did not shut down cleanly; records after {records} may be missing)"
            ),
            LogError::TrailerMismatch {
                records,
                trailer_records,
                checksum_matches,
            } => {
                write!(
                    f,
                    "log is cut at record {records}: its trailer counts {trailer_records} records"
                )?;
                if !checksum_matches {
                    write!(f, " and its checksum does not match the records")?;
                }
                Ok(())
            }
            LogError::BadTrailer { records } => write!(
                f,
                "log is cut at record {records}: the trailer after it fails its checksum"
            ),
            LogError::AfterTrailer { offset } => {
                write!(f, "log has bytes after its trailer (from byte {offset})")
            }
            LogError::TooLarge => write!(f, "record larger than {MAX_RECORD_BYTES} bytes"),
        }
    }
}

impl core::error::Error for LogError {}

/// How a log ended, once [`Records`] has read it to the end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogEnd {
    /// Not read to the end yet.
    Reading,
    /// The trailer is there, ends the file and agrees with the `records` records before it.
    Complete {
        /// Records.
        records: u64,
    },
    /// A format before 4 (no trailer): it ends at a record boundary after `records` records;
    /// whether its writer finished cannot be checked.
    Unchecked {
        /// Records.
        records: u64,
    },
    /// Not complete: the intact prefix was yielded, `0` says why it ends there (cut with no
    /// trailer, a trailer that does not match, a broken record).
    Incomplete(LogError),
}

impl LogEnd {
    /// Whether the log is verifiably complete.
    pub fn is_complete(&self) -> bool {
        matches!(self, LogEnd::Complete { .. })
    }
}

impl core::fmt::Display for LogEnd {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LogEnd::Reading => write!(f, "not read to the end"),
            LogEnd::Complete { records } => {
                write!(f, "complete ({records} records, trailer verified)")
            }
            LogEnd::Unchecked { records } => write!(
                f,
                "{records} records; completeness not checkable (a format before {FIRST_VERSION_WITH_TRAILER} has no trailer)"
            ),
            LogEnd::Incomplete(e) => write!(f, "{e}"),
        }
    }
}

fn crc(bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(bytes);
    h.finalize()
}

/// Encode the header into `out`; returns the bytes used.
pub fn encode_header(meta: &LogMeta, out: &mut [u8]) -> Result<usize, LogError> {
    if out.len() < 20 {
        return Err(LogError::TooLarge);
    }
    let end = out.len() - 4;
    let body = postcard::to_slice(meta, &mut out[16..end]).map_err(|_| LogError::TooLarge)?;
    let n = body.len();
    let c = crc(body);
    out[..8].copy_from_slice(&MAGIC);
    out[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[12..16].copy_from_slice(&(n as u32).to_le_bytes());
    out[16 + n..20 + n].copy_from_slice(&c.to_le_bytes());
    Ok(20 + n)
}

/// Encode one record (length, postcard body, CRC) into `out`; returns the bytes used.
pub fn encode_record(rec: &TickRecord, out: &mut [u8]) -> Result<usize, LogError> {
    if out.len() < 8 {
        return Err(LogError::TooLarge);
    }
    let end = out.len() - 4;
    let body = postcard::to_slice(rec, &mut out[4..end]).map_err(|_| LogError::TooLarge)?;
    let n = body.len();
    let c = crc(body);
    out[..4].copy_from_slice(&(n as u32).to_le_bytes());
    out[4 + n..8 + n].copy_from_slice(&c.to_le_bytes());
    Ok(8 + n)
}

/// Encode the trailer of a log of `records` records whose record bytes have the running
/// checksum `checksum` into `out`; returns the bytes used ([`TRAILER_BYTES`]).
pub fn encode_trailer(records: u64, checksum: u32, out: &mut [u8]) -> Result<usize, LogError> {
    let out = out.get_mut(..TRAILER_BYTES).ok_or(LogError::TooLarge)?;
    out[..4].copy_from_slice(&TRAILER_MARK.to_le_bytes());
    out[4..12].copy_from_slice(&TRAILER_MAGIC);
    out[12..20].copy_from_slice(&records.to_le_bytes());
    out[20..24].copy_from_slice(&checksum.to_le_bytes());
    let c = crc(&out[4..24]);
    out[24..28].copy_from_slice(&c.to_le_bytes());
    Ok(TRAILER_BYTES)
}

fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at + 4)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// Decode the header; returns the metadata and where the records start.
pub fn decode_header(bytes: &[u8]) -> Result<(LogMeta, usize), LogError> {
    decode_header_versioned(bytes).map(|(meta, start, _)| (meta, start))
}

/// Decode the header; returns the metadata, where the records start and the format version.
pub fn decode_header_versioned(bytes: &[u8]) -> Result<(LogMeta, usize, u32), LogError> {
    if bytes.len() < 8 || bytes[..8] != MAGIC {
        return Err(LogError::BadMagic);
    }
    let version = u32_at(bytes, 8).ok_or(LogError::BadHeader)?;
    if !(OLDEST_READABLE_VERSION..=FORMAT_VERSION).contains(&version) {
        return Err(LogError::Version { found: version });
    }
    let n = u32_at(bytes, 12).ok_or(LogError::BadHeader)? as usize;
    let body = bytes.get(16..16 + n).ok_or(LogError::BadHeader)?;
    let c = u32_at(bytes, 16 + n).ok_or(LogError::BadHeader)?;
    if c != crc(body) {
        return Err(LogError::BadHeader);
    }
    let meta = postcard::from_bytes(body).map_err(|_| LogError::BadHeader)?;
    Ok((meta, 20 + n, version))
}

/// Iterator over the records of a log body; yields the intact prefix, then at most one error
/// (a broken record). A trailer ends the records; after the last one, [`Records::end`] says
/// how the log ended (complete, cut, …).
#[derive(Debug, Clone)]
pub struct Records<'a> {
    bytes: &'a [u8],
    at: usize,
    index: u64,
    done: bool,
    version: u32,
    checksum: crc32fast::Hasher,
    end: LogEnd,
}

/// Iterate over the records starting at byte `start` (from [`decode_header`]). The records are
/// read in the format version of the header `bytes` starts with (this build's version when
/// `bytes` holds records only).
pub fn records(bytes: &[u8], start: usize) -> Records<'_> {
    let version = match decode_header_versioned(bytes) {
        Ok((_, _, v)) => v,
        Err(_) => FORMAT_VERSION,
    };
    records_of_version(bytes, start, version)
}

/// Iterate over records of format `version` starting at byte `start`.
pub fn records_of_version(bytes: &[u8], start: usize, version: u32) -> Records<'_> {
    Records {
        bytes,
        at: start,
        index: 0,
        done: false,
        version,
        checksum: crc32fast::Hasher::new(),
        end: LogEnd::Reading,
    }
}

impl Records<'_> {
    /// How the log ended: [`LogEnd::Reading`] until the iterator has returned `None` (or its
    /// error), then complete, unchecked (formats before 4) or incomplete with the reason.
    pub fn end(&self) -> LogEnd {
        self.end
    }

    /// Records read so far.
    pub fn records_read(&self) -> u64 {
        self.index
    }

    fn finish(&mut self, end: LogEnd) -> Option<Result<TickRecord, LogError>> {
        self.done = true;
        self.end = end;
        match end {
            LogEnd::Incomplete(
                e @ (LogError::Truncated { .. }
                | LogError::Corrupt { .. }
                | LogError::Undecodable { .. }),
            ) => Some(Err(e)),
            _ => None,
        }
    }

    /// The end of the records at `self.at`: the bytes' end or (format 4) the trailer.
    fn end_here(&mut self) -> Option<Result<TickRecord, LogError>> {
        let records = self.index;
        if self.version < FIRST_VERSION_WITH_TRAILER {
            return self.finish(LogEnd::Unchecked { records });
        }
        let rest = &self.bytes[self.at..];
        if rest.is_empty() || rest.len() < TRAILER_BYTES {
            // No trailer, or one cut short: the writer did not finish.
            return self.finish(LogEnd::Incomplete(LogError::Cut { records }));
        }
        let t = &rest[..TRAILER_BYTES];
        let claimed_crc = u32_at(t, 24).unwrap_or(0);
        if t[4..12] != TRAILER_MAGIC || claimed_crc != crc(&t[4..24]) {
            return self.finish(LogEnd::Incomplete(LogError::BadTrailer { records }));
        }
        let mut n = [0u8; 8];
        n.copy_from_slice(&t[12..20]);
        let trailer_records = u64::from_le_bytes(n);
        let checksum_matches = u32_at(t, 20) == Some(self.checksum.clone().finalize());
        if trailer_records != records || !checksum_matches {
            return self.finish(LogEnd::Incomplete(LogError::TrailerMismatch {
                records,
                trailer_records,
                checksum_matches,
            }));
        }
        if rest.len() > TRAILER_BYTES {
            return self.finish(LogEnd::Incomplete(LogError::AfterTrailer {
                offset: (self.at + TRAILER_BYTES) as u64,
            }));
        }
        self.finish(LogEnd::Complete { records })
    }
}

impl Iterator for Records<'_> {
    type Item = Result<TickRecord, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        if self.at >= self.bytes.len() {
            return self.end_here();
        }
        let (record, offset) = (self.index, self.at as u64);
        let Some(n) = u32_at(self.bytes, self.at) else {
            // Fewer than 4 bytes: the start of the trailer's mark (format 4), else of a record.
            if self.version >= FIRST_VERSION_WITH_TRAILER
                && self.bytes[self.at..].iter().all(|b| *b == 0xFF)
            {
                return self.end_here();
            }
            return self.finish(LogEnd::Incomplete(LogError::Truncated { record, offset }));
        };
        if n == TRAILER_MARK && self.version >= FIRST_VERSION_WITH_TRAILER {
            return self.end_here();
        }
        let n = n as usize;
        if n > MAX_RECORD_BYTES {
            return self.finish(LogEnd::Incomplete(LogError::Undecodable { record, offset }));
        }
        let (Some(body), Some(c)) = (
            self.bytes.get(self.at + 4..self.at + 4 + n),
            u32_at(self.bytes, self.at + 4 + n),
        ) else {
            return self.finish(LogEnd::Incomplete(LogError::Truncated { record, offset }));
        };
        if c != crc(body) {
            return self.finish(LogEnd::Incomplete(LogError::Corrupt { record, offset }));
        }
        let decoded = match self.version {
            1 => postcard::from_bytes::<TickRecordV1>(body).map(TickRecord::from),
            2 => postcard::from_bytes::<TickRecordV2>(body).map(TickRecord::from),
            3 => postcard::from_bytes::<TickRecordV3>(body).map(TickRecord::from),
            _ => postcard::from_bytes(body),
        };
        match decoded {
            Ok(rec) => {
                self.checksum.update(&self.bytes[self.at..self.at + 8 + n]);
                self.at += 8 + n;
                self.index += 1;
                Some(Ok(rec))
            }
            Err(_) => self.finish(LogEnd::Incomplete(LogError::Undecodable { record, offset })),
        }
    }
}

/// A log file being written: header first, then one record per tick, each flushed to the OS
/// before the next tick (a crash loses at most the tick in progress), and the trailer at a
/// clean shutdown ([`LogWriter::finish`]; without it the log reads as cut).
#[cfg(feature = "std")]
#[derive(Debug)]
pub struct LogWriter<W: std::io::Write> {
    out: W,
    buf: [u8; MAX_RECORD_BYTES],
    records: u64,
    checksum: crc32fast::Hasher,
}

#[cfg(feature = "std")]
impl<W: std::io::Write> LogWriter<W> {
    /// Start a log with its header.
    pub fn new(mut out: W, meta: &LogMeta) -> std::io::Result<LogWriter<W>> {
        let mut buf = [0u8; MAX_RECORD_BYTES];
        let n = encode_header(meta, &mut buf[..MAX_META_BYTES]).map_err(std::io::Error::other)?;
        out.write_all(&buf[..n])?;
        Ok(LogWriter {
            out,
            buf,
            records: 0,
            checksum: crc32fast::Hasher::new(),
        })
    }

    /// Append one record (no heap allocation).
    pub fn write(&mut self, rec: &TickRecord) -> std::io::Result<()> {
        let n = encode_record(rec, &mut self.buf).map_err(std::io::Error::other)?;
        self.out.write_all(&self.buf[..n])?;
        self.out.flush()?;
        self.checksum.update(&self.buf[..n]);
        self.records += 1;
        Ok(())
    }

    /// The clean shutdown: write the trailer (the record count and the running checksum), flush,
    /// and return the writer. A log without it reads as cut ([`LogError::Cut`]).
    pub fn finish(mut self) -> std::io::Result<W> {
        let n = encode_trailer(
            self.records,
            self.checksum.clone().finalize(),
            &mut self.buf,
        )
        .map_err(std::io::Error::other)?;
        self.out.write_all(&self.buf[..n])?;
        self.out.flush()?;
        Ok(self.out)
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// The underlying writer, **without** the trailer (the log reads as cut after the records
    /// written: what a crash leaves; [`LogWriter::finish`] is the clean shutdown).
    pub fn into_inner(self) -> W {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::{Mode, MotorCommand};
    use proptest::prelude::*;

    fn meta() -> LogMeta {
        LogMeta {
            task: "football".try_into().unwrap(),
            policy_sha256: "ab".repeat(32).as_str().try_into().unwrap(),
            tau_s: 1.5,
            control_dt_s: g1_model::CONTROL_DT_S,
            backend: "sim".try_into().unwrap(),
            reference_sha256: heapless::String::new(),
        }
    }

    fn record(tick: u64, x: f32) -> TickRecord {
        let mut state = LowState {
            tick,
            stamp_ns: tick.wrapping_mul(33_333_333),
            ..Default::default()
        };
        state.motors[3].q_rad = x;
        state.imu.quat_wxyz = [1.0, 0.0, 0.0, x];
        TickRecord {
            tick,
            t_ns: tick.wrapping_mul(33_333_333),
            state: Some(state),
            estop: tick == 3,
            obs: heapless::Vec::from_slice(&[x; 128]).unwrap(),
            action: [x * 0.5; ACTION_DIM],
            command: LowCommand {
                tick,
                mode: Mode::Enabled,
                motors: [MotorCommand {
                    q_target_rad: x,
                    kp: 40.0,
                    kd: 2.0,
                    ..Default::default()
                }; 29],
            },
            safety: if tick > 5 {
                Safety::Damping(DampingReason::Tilt)
            } else {
                Safety::Running
            },
            task: tick.is_multiple_of(2).then_some(TaskReport {
                t_s: tick as f64 / 30.0,
                hold_s: f64::from(x),
                events: tick as u8,
                ..TaskReport::default()
            }),
            operator: 0,
            link_faults: if tick == 4 { link_fault::TASK_BLOCK } else { 0 },
        }
    }

    /// A log of `n` records, cut after them (no trailer).
    fn log(n: u64) -> Vec<u8> {
        let mut w = LogWriter::new(Vec::new(), &meta()).unwrap();
        for t in 0..n {
            w.write(&record(t, t as f32 * 0.25)).unwrap();
        }
        w.into_inner()
    }

    /// A log of `n` records with its trailer (a clean shutdown).
    fn finished_log(n: u64) -> Vec<u8> {
        let mut w = LogWriter::new(Vec::new(), &meta()).unwrap();
        for t in 0..n {
            w.write(&record(t, t as f32 * 0.25)).unwrap();
        }
        w.finish().unwrap()
    }

    /// Read to the end: the records (prefix) and how the log ended.
    fn read(bytes: &[u8]) -> (Vec<Result<TickRecord, LogError>>, LogEnd) {
        let (_, start) = decode_header(bytes).unwrap();
        let mut it = records(bytes, start);
        let got: Vec<_> = it.by_ref().collect();
        (got, it.end())
    }

    /// Byte offset of record `k`.
    fn offset_of(bytes: &[u8], k: usize) -> usize {
        let (_, mut at) = decode_header(bytes).unwrap();
        for _ in 0..k {
            at += 8 + u32_at(bytes, at).unwrap() as usize;
        }
        at
    }

    #[test]
    fn a_finished_log_is_complete_and_a_log_cut_at_a_record_boundary_is_not() {
        let whole = finished_log(10);
        let (got, end) = read(&whole);
        assert_eq!(got.len(), 10);
        assert!(got.iter().all(Result::is_ok));
        assert_eq!(end, LogEnd::Complete { records: 10 });
        assert_eq!(end.to_string(), "complete (10 records, trailer verified)");
        // Cut exactly after record 6 (a kill between two ticks): the 6 records are the prefix,
        // the end says cut at record 6, not complete.
        let cut = &whole[..offset_of(&whole, 6)];
        let (got, end) = read(cut);
        assert_eq!(got.len(), 6);
        assert!(got.iter().all(Result::is_ok));
        assert_eq!(end, LogEnd::Incomplete(LogError::Cut { records: 6 }));
        assert!(
            end.to_string()
                .starts_with("log is cut at record 6: no trailer"),
            "{end}"
        );
        // A trailer cut short is no trailer.
        for keep in [1, 4, 12, TRAILER_BYTES - 1] {
            let (got, end) = read(&whole[..whole.len() - TRAILER_BYTES + keep]);
            assert_eq!(got.len(), 10);
            assert_eq!(
                end,
                LogEnd::Incomplete(LogError::Cut { records: 10 }),
                "{keep}"
            );
        }
        // No records at all, no trailer.
        assert_eq!(
            read(&log(0)).1,
            LogEnd::Incomplete(LogError::Cut { records: 0 })
        );
        assert_eq!(read(&finished_log(0)).1, LogEnd::Complete { records: 0 });
    }

    #[test]
    fn the_trailer_is_checked_against_the_records() {
        let whole = finished_log(5);
        // A corrupted byte in a record: named by that record's checksum.
        let mut bad = whole.clone();
        let at = offset_of(&bad, 3);
        bad[at + 11] ^= 0x08;
        let (got, end) = read(&bad);
        assert_eq!(got.len(), 4);
        let want = LogError::Corrupt {
            record: 3,
            offset: at as u64,
        };
        assert_eq!(got[3], Err(want));
        assert_eq!(end, LogEnd::Incomplete(want));
        assert!(want.to_string().contains("record 3") && want.to_string().contains("checksum"));
        // A record removed whole (every CRC still valid): the trailer's count and checksum say so.
        let (r2, r3) = (offset_of(&whole, 2), offset_of(&whole, 3));
        let mut missing = whole[..r2].to_vec();
        missing.extend_from_slice(&whole[r3..]);
        let (got, end) = read(&missing);
        assert_eq!(got.len(), 4);
        assert_eq!(
            end,
            LogEnd::Incomplete(LogError::TrailerMismatch {
                records: 4,
                trailer_records: 5,
                checksum_matches: false
            })
        );
        // Two records swapped: the count agrees, the running checksum does not.
        let (r4, r5) = (offset_of(&whole, 4), offset_of(&whole, 5));
        let mut swapped = whole[..r3].to_vec();
        swapped.extend_from_slice(&whole[r4..r5]);
        swapped.extend_from_slice(&whole[r3..r4]);
        swapped.extend_from_slice(&whole[r5..]);
        assert_eq!(
            read(&swapped).1,
            LogEnd::Incomplete(LogError::TrailerMismatch {
                records: 5,
                trailer_records: 5,
                checksum_matches: false
            })
        );
        // The trailer's own bytes damaged; bytes after it.
        let mut t = whole.clone();
        let n = t.len();
        t[n - 10] ^= 1;
        assert_eq!(
            read(&t).1,
            LogEnd::Incomplete(LogError::BadTrailer { records: 5 })
        );
        let mut after = whole.clone();
        after.push(0);
        assert_eq!(
            read(&after).1,
            LogEnd::Incomplete(LogError::AfterTrailer { offset: n as u64 })
        );
    }

    #[test]
    fn golden_header_bytes() {
        let mut buf = [0u8; 256];
        let n = encode_header(&meta(), &mut buf).unwrap();
        assert_eq!(&buf[..12], b"TRACCLOG\x04\x00\x00\x00");
        let len = u32::from_le_bytes([buf[12], buf[13], buf[14], buf[15]]) as usize;
        assert_eq!(n, 20 + len);
        // task (len 8 + "football"), sha (len 64 + hex), τ as f64 LE, dt, backend (len 3 + "sim").
        assert_eq!(&buf[16..25], b"\x08football");
        assert_eq!(buf[25], 64);
        assert_eq!(&buf[90..98], &1.5f64.to_le_bytes());
        assert_eq!(&buf[106..110], b"\x03sim");
        assert_eq!(buf[110], 0, "no reference file");
        assert_eq!(len, 95);
        let crc = u32::from_le_bytes([buf[111], buf[112], buf[113], buf[114]]);
        assert_eq!(crc, crc32fast::hash(&buf[16..111]));
    }

    #[test]
    fn round_trip_and_prefix_on_truncation() {
        let bytes = log(10);
        let (m, start) = decode_header(&bytes).unwrap();
        assert_eq!(m, meta());
        let all: Vec<_> = records(&bytes, start).collect::<Result<_, _>>().unwrap();
        assert_eq!(all.len(), 10);
        assert_eq!(all[7], record(7, 1.75));
        // Cut in the middle of record 6: records 0…5 survive, then the break is named.
        let cut = &bytes[..bytes.len() - 3 * (bytes.len() - start) / 10 - 7];
        let got: Vec<_> = records(cut, start).collect();
        assert_eq!(got.len(), 7);
        assert!(got[..6].iter().all(Result::is_ok));
        assert!(
            matches!(got[6], Err(LogError::Truncated { record: 6, .. })),
            "{:?}",
            got[6]
        );
    }

    #[test]
    fn corruption_is_found_at_its_record() {
        let mut bytes = log(8);
        let (_, start) = decode_header(&bytes).unwrap();
        // Records have varint-dependent lengths: walk them to find record 3.
        let mut at = start;
        for _ in 0..3 {
            at += 8 + u32_at(&bytes, at).unwrap() as usize;
        }
        bytes[at + 20] ^= 0x40;
        let got: Vec<_> = records(&bytes, start).collect();
        assert_eq!(got.len(), 4);
        assert_eq!(
            got[3],
            Err(LogError::Corrupt {
                record: 3,
                offset: at as u64
            })
        );
        assert_eq!(decode_header(b"NOTALOG!xxxx"), Err(LogError::BadMagic));
        for version in [0u8, 5] {
            let mut other = log(1);
            other[8] = version;
            let e = decode_header(&other).unwrap_err();
            assert_eq!(
                e,
                LogError::Version {
                    found: u32::from(version)
                }
            );
            assert!(
                e.to_string().contains(&format!(
                    "version {version}: this build reads versions 1 to 4"
                )),
                "{e}"
            );
        }
    }

    #[test]
    fn task_reports_round_trip_and_version_1_to_3_logs_still_read() {
        let mut rec = record(4, 0.5);
        rec.task = Some(TaskReport {
            t_s: 5.0 / 30.0,
            fallen: true,
            success_latched: true,
            success_t_s: Some(0.125),
            hold_s: 0.0,
            events: 0b010_0001,
        });
        let mut buf = [0u8; MAX_RECORD_BYTES];
        let n = encode_record(&rec, &mut buf).unwrap();
        let back: Vec<_> = records(&buf[..n], 0).collect::<Result<_, _>>().unwrap();
        assert_eq!(back, vec![rec.clone()]);
        // Version-1 and -2 logs: the same header with the old version, records in the old
        // layouts (the state without temperatures, error words and robot status; no operator
        // inputs; version 1 without the task report) read as records with those fields zero.
        let mut old = record(7, 1.75);
        old.task = Some(TaskReport {
            t_s: 0.25,
            ..Default::default()
        });
        old.operator = operator::ENABLE;
        for version in [1u8, 2, 3] {
            let mut bytes = log(0);
            bytes[8] = version;
            let (_, start, v) = decode_header_versioned(&bytes).unwrap();
            assert_eq!(v, u32::from(version));
            let body = legacy_body(&old, version);
            bytes.extend_from_slice(&(body.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&body);
            bytes.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
            let mut it = records(&bytes, start);
            let got: Vec<_> = it.by_ref().collect::<Result<_, _>>().unwrap();
            // No trailer before format 4: the end cannot be checked, and is not called cut.
            assert_eq!(it.end(), LogEnd::Unchecked { records: 1 });
            let mut want = old.clone();
            if version == 1 {
                want.task = None;
            }
            if version < 3 {
                want.operator = 0;
            }
            assert_eq!(got, vec![want], "version {version}");
            // Read as this build's version, the same bytes do not decode.
            let strict: Vec<_> = records_of_version(&bytes, start, FORMAT_VERSION).collect();
            assert!(matches!(
                strict[0],
                Err(LogError::Undecodable { record: 0, .. })
            ));
        }
    }

    /// `rec` encoded as format `version` (1, 2 or 3) wrote it.
    fn legacy_body(rec: &TickRecord, version: u8) -> Vec<u8> {
        if version == 3 {
            return postcard::to_allocvec(&TickRecordV3 {
                tick: rec.tick,
                t_ns: rec.t_ns,
                state: rec.state,
                estop: rec.estop,
                obs: rec.obs.clone(),
                action: rec.action,
                command: rec.command,
                safety: rec.safety,
                task: rec.task,
                operator: rec.operator,
            })
            .unwrap();
        }
        let state = rec.state.map(|s| LowStateV2 {
            tick: s.tick,
            stamp_ns: s.stamp_ns,
            motors: s.motors.map(|m| MotorStateV2 {
                q_rad: m.q_rad,
                dq_rad_s: m.dq_rad_s,
                tau_est_nm: m.tau_est_nm,
            }),
            imu: s.imu,
            base: s.base,
        });
        if version == 1 {
            postcard::to_allocvec(&TickRecordV1 {
                tick: rec.tick,
                t_ns: rec.t_ns,
                state,
                estop: rec.estop,
                obs: rec.obs.clone(),
                action: rec.action,
                command: rec.command,
                safety: rec.safety,
            })
            .unwrap()
        } else {
            postcard::to_allocvec(&TickRecordV2 {
                tick: rec.tick,
                t_ns: rec.t_ns,
                state,
                estop: rec.estop,
                obs: rec.obs.clone(),
                action: rec.action,
                command: rec.command,
                safety: rec.safety,
                task: rec.task,
            })
            .unwrap()
        }
    }

    #[test]
    fn format_3_records_carry_the_robot_status_and_the_operator() {
        let mut rec = record(9, 0.5);
        if let Some(s) = rec.state.as_mut() {
            s.motors[5].temp_winding_c = 121;
            s.motors[5].temp_casing_c = 60;
            s.motors[5].error_code = 0x10;
            s.robot = hal::RobotStatus {
                robot_tick: 123_456,
                remote_buttons: hal::unitree::button::A,
                mode_machine: 6,
                reported: 1,
            };
        }
        rec.operator = operator::START | operator::ENABLE;
        rec.safety = Safety::Damping(DampingReason::WindingTemperature(5));
        let mut buf = [0u8; MAX_RECORD_BYTES];
        let n = encode_record(&rec, &mut buf).unwrap();
        let back: Vec<_> = records(&buf[..n], 0).collect::<Result<_, _>>().unwrap();
        assert_eq!(back, vec![rec]);
        // Appended variants keep the old indices: `Damping(Tilt)` is encoded as before.
        let mut b = [0u8; 8];
        let old = postcard::to_slice(&Safety::Damping(DampingReason::Tilt), &mut b).unwrap();
        assert_eq!(old, &[1, 3]);
    }

    proptest! {
        #[test]
        fn any_record_round_trips(tick in any::<u64>(), x in any::<f32>(), n in 0usize..=128, damp in any::<bool>()) {
            let mut rec = record(tick, x);
            rec.obs.truncate(n);
            rec.state = if damp { None } else { rec.state };
            rec.safety = if damp { Safety::Damping(DampingReason::StaleState) } else { Safety::Running };
            let mut buf = [0u8; MAX_RECORD_BYTES];
            let len = encode_record(&rec, &mut buf).unwrap();
            let back: Vec<_> = records(&buf[..len], 0).collect();
            prop_assert_eq!(back.len(), 1);
            let got = back[0].clone().unwrap();
            // Compare bitwise (NaN ≠ NaN under PartialEq).
            prop_assert_eq!(got.action.map(f32::to_bits), rec.action.map(f32::to_bits));
            prop_assert_eq!(got.obs.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), rec.obs.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
            prop_assert_eq!(got.tick, rec.tick);
            prop_assert_eq!(got.safety, rec.safety);
            prop_assert_eq!(got.task.map(|t| (t.t_s.to_bits(), t.hold_s.to_bits(), t.events)), rec.task.map(|t| (t.t_s.to_bits(), t.hold_s.to_bits(), t.events)));
        }
    }
}
