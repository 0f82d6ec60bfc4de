//! The tick log.
//!
//! ```text
//! file   = header record*
//! header = MAGIC (8 bytes "TRACCLOG") | FORMAT_VERSION (u32 LE) | len (u32 LE) | meta (postcard) | crc32(meta) (u32 LE)
//! record = len (u32 LE) | TickRecord (postcard, len bytes) | crc32(TickRecord bytes) (u32 LE)
//! ```
//! CRC-32 is the IEEE polynomial (`crc32fast`). Records are encoded into a caller-owned
//! buffer of [`MAX_RECORD_BYTES`], so logging a tick allocates nothing.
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
pub const FORMAT_VERSION: u32 = 3;
/// The oldest format version this build still reads.
pub const OLDEST_READABLE_VERSION: u32 = 1;
/// Upper bound of one encoded record (postcard varints make records smaller).
pub const MAX_RECORD_BYTES: usize = 8192;
/// Upper bound of the encoded header metadata.
pub const MAX_META_BYTES: usize = 1024;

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
        }
    }
}

/// Why a log could not be read (past the intact prefix).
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
    /// Record `record` at byte `offset` fails its checksum or does not decode.
    Corrupt {
        /// Index of the broken record.
        record: u64,
        /// Byte offset where it starts.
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
            LogError::Corrupt { record, offset } => {
                write!(f, "log record {record} (byte {offset}) is corrupt")
            }
            LogError::TooLarge => write!(f, "record larger than {MAX_RECORD_BYTES} bytes"),
        }
    }
}

impl core::error::Error for LogError {}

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

/// Iterator over the records of a log body; yields the intact prefix, then at most one error.
#[derive(Debug)]
pub struct Records<'a> {
    bytes: &'a [u8],
    at: usize,
    index: u64,
    done: bool,
    version: u32,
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
    }
}

impl Iterator for Records<'_> {
    type Item = Result<TickRecord, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done || self.at == self.bytes.len() {
            return None;
        }
        let (record, offset) = (self.index, self.at as u64);
        let fail = |s: &mut Self, e| {
            s.done = true;
            Some(Err(e))
        };
        let Some(n) = u32_at(self.bytes, self.at) else {
            return fail(self, LogError::Truncated { record, offset });
        };
        let n = n as usize;
        if n > MAX_RECORD_BYTES {
            return fail(self, LogError::Corrupt { record, offset });
        }
        let (Some(body), Some(c)) = (
            self.bytes.get(self.at + 4..self.at + 4 + n),
            u32_at(self.bytes, self.at + 4 + n),
        ) else {
            return fail(self, LogError::Truncated { record, offset });
        };
        if c != crc(body) {
            return fail(self, LogError::Corrupt { record, offset });
        }
        let decoded = match self.version {
            1 => postcard::from_bytes::<TickRecordV1>(body).map(TickRecord::from),
            2 => postcard::from_bytes::<TickRecordV2>(body).map(TickRecord::from),
            _ => postcard::from_bytes(body),
        };
        match decoded {
            Ok(rec) => {
                self.at += 8 + n;
                self.index += 1;
                Some(Ok(rec))
            }
            Err(_) => fail(self, LogError::Corrupt { record, offset }),
        }
    }
}

/// A log file being written: header first, then one record per tick, each flushed to the OS
/// before the next tick (a crash loses at most the tick in progress).
#[cfg(feature = "std")]
#[derive(Debug)]
pub struct LogWriter<W: std::io::Write> {
    out: W,
    buf: [u8; MAX_RECORD_BYTES],
    records: u64,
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
        })
    }

    /// Append one record (no heap allocation).
    pub fn write(&mut self, rec: &TickRecord) -> std::io::Result<()> {
        let n = encode_record(rec, &mut self.buf).map_err(std::io::Error::other)?;
        self.out.write_all(&self.buf[..n])?;
        self.out.flush()?;
        self.records += 1;
        Ok(())
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// The underlying writer.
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
        }
    }

    fn log(n: u64) -> Vec<u8> {
        let mut w = LogWriter::new(Vec::new(), &meta()).unwrap();
        for t in 0..n {
            w.write(&record(t, t as f32 * 0.25)).unwrap();
        }
        w.into_inner()
    }

    #[test]
    fn golden_header_bytes() {
        let mut buf = [0u8; 256];
        let n = encode_header(&meta(), &mut buf).unwrap();
        assert_eq!(&buf[..12], b"TRACCLOG\x03\x00\x00\x00");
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
        for version in [0u8, 4] {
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
                    "version {version}: this build reads versions 1 to 3"
                )),
                "{e}"
            );
        }
    }

    #[test]
    fn task_reports_round_trip_and_version_1_logs_still_read() {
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
        for version in [1u8, 2] {
            let mut bytes = log(0);
            bytes[8] = version;
            let (_, start, v) = decode_header_versioned(&bytes).unwrap();
            assert_eq!(v, u32::from(version));
            let body = legacy_body(&old, version);
            bytes.extend_from_slice(&(body.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&body);
            bytes.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
            let got: Vec<_> = records(&bytes, start).collect::<Result<_, _>>().unwrap();
            let mut want = old.clone();
            if version == 1 {
                want.task = None;
            }
            assert_eq!(got, vec![want], "version {version}");
            // Read as this build's version, the same bytes are corrupt.
            let strict: Vec<_> = records_of_version(&bytes, start, FORMAT_VERSION).collect();
            assert!(matches!(
                strict[0],
                Err(LogError::Corrupt { record: 0, .. })
            ));
        }
    }

    /// `rec` encoded as format `version` (1 or 2) wrote it.
    fn legacy_body(rec: &TickRecord, version: u8) -> Vec<u8> {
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
