//! The fuzz targets: one function per decoder, `fn(&[u8]) -> Outcome`, shared by the built-in
//! engine (`tracc_tests::fuzz`) and the libFuzzer targets of `fuzz/` (which include this file
//! by path, so it names only the decoders' crates, `std`, `crc32fast` and `zip`).
//!
//! Each target calls the real public decoder on the input and accepts any `Ok` or any named
//! error; it panics (a crash) only where the decoder panics or where a property fails: what
//! decodes must re-encode and decode to the same value (compared through `Debug`, so NaN equals
//! NaN), a repaired message must decode, an accepted file must hold what its consumers assume
//! (finite numbers). Checksummed formats are decoded twice, as given and repaired (the module
//! docs of `tracc_tests::fuzz`).

use std::fmt::{Debug, Display};
use std::path::{Path, PathBuf};

use g1_model::contract::{ACTION_DIM, Layout};
use g1_model::task::Task;
use g1_model::{CONTROL_DT_S, NUM_JOINTS, pose};
use hal::unitree::{
    CDR_LE_HEADER, CodecError, LOW_CMD_PAYLOAD, LOW_STATE_PAYLOAD, LowCmdMsg, LowStateMsg,
    RobotLink,
};
use hal::{LowCommand, LowState, Mode, MotorCommand, TaskState};
use motion::{ContactRule, Pose, Reference};
use policy_export::{Checkpoint, PolicyConfig, PolicyMetadata};
use runtime::controller::{Controller, ControllerConfig, Policy, PolicyFault};
use runtime::log::{self, LogMeta, LogWriter, TickRecord};

/// What one execution ended in: accepted, or which error (the message with its digits removed,
/// hashed): the built-in engine keeps inputs that reach a class not seen before.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Outcome {
    /// The decoder accepted the (first) input.
    pub accepted: bool,
    /// The outcome class.
    pub class: u64,
}

/// The class of an error message: its text without numbers (decimal or hex, whole tokens)
/// and without what it quotes between backticks (mostly the input itself).
fn hash_text(s: &str) -> u64 {
    let (mut h, mut quoted, mut number, mut prev) = (0xcbf2_9ce4_8422_2325u64, false, false, b' ');
    for b in s.bytes().take(200) {
        if b == b'`' {
            quoted = !quoted;
        }
        number = if number {
            b.is_ascii_alphanumeric() || b == b'.'
        } else {
            b.is_ascii_digit() && !prev.is_ascii_alphabetic()
        };
        prev = b;
        if !(quoted || number) {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

impl Outcome {
    /// An accepted input.
    pub const OK: Outcome = Outcome {
        accepted: true,
        class: 1,
    };

    /// A refusal with this error.
    pub fn err(e: &impl Display) -> Outcome {
        Outcome {
            accepted: false,
            class: hash_text(&e.to_string()),
        }
    }

    /// The outcome of a decoder's result.
    pub fn of<T, E: Display>(r: &Result<T, E>) -> Outcome {
        match r {
            Ok(_) => Outcome::OK,
            Err(e) => Outcome::err(e),
        }
    }

    /// This outcome followed by another stage's (the class tells both apart).
    pub fn and(self, next: Outcome) -> Outcome {
        Outcome {
            accepted: self.accepted,
            class: self.class.rotate_left(17) ^ next.class.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        }
    }
}

/// Real files found for a target: (path, bytes).
pub type RealFiles = Vec<(String, Vec<u8>)>;

/// One decoder under fuzzing.
#[derive(Debug)]
pub struct Target {
    /// Short name (the libFuzzer target's too).
    pub name: &'static str,
    /// The public decoder(s) it calls.
    pub decoder: &'static str,
    /// Run the decoder on one input.
    pub run: fn(&[u8]) -> Outcome,
    /// Seeds built in code (valid files and messages, written by the crates' own encoders).
    pub seeds: fn() -> Vec<Vec<u8>>,
    /// Real files, where present: `../shared` (its path given) and the `bvh_anim` clip.
    pub real_seeds: fn(Option<&Path>) -> RealFiles,
    /// Tokens the mutator inserts.
    pub dictionary: &'static [&'static [u8]],
}

/// Every target, in the report's order.
pub const TARGETS: &[Target] = &[
    Target {
        name: "tick_log",
        decoder: "runtime::log::{decode_header_versioned, records_of_version, Records::end}, runtime::app::evaluate_log",
        run: tick_log,
        seeds: tick_log_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"TRACCLOG",
            b"TRACCEND",
            b"\xff\xff\xff\xff",
            b"\x04\x00\x00\x00",
            b"\x01\x00\x00\x00",
            b"\x02\x00\x00\x00",
            b"\x03\x00\x00\x00",
            b"box-jump",
            b"football",
            b"sim",
            b"shm",
        ],
    },
    Target {
        name: "reference",
        decoder: "motion::Reference::from_bytes",
        run: reference,
        seeds: reference_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"TRACCREF",
            b"\x01\x00\x00\x00",
            b"\x00\x00\x00\x00\x00\x00\xf0\x7f",
            b"\x00\x00\x00\x00\x00\x00\xf8\x7f",
        ],
    },
    Target {
        name: "g1_csv",
        decoder: "motion::csv::parse, motion::Reference::from_poses",
        run: g1_csv,
        seeds: g1_csv_seeds,
        real_seeds: g1_csv_real_seeds,
        dictionary: &[
            b",", b"\n", b"\r\n", b"-", b".", b"e-", b"E+", b"NaN", b"inf", b" ", b"0,", b",,",
        ],
    },
    Target {
        name: "bvh",
        decoder: "motion::bvh::from_bytes (Skeleton::parse, keypoints, FK)",
        run: bvh,
        seeds: bvh_seeds,
        real_seeds: bvh_real_seeds,
        dictionary: &[
            b"HIERARCHY\n",
            b"ROOT ",
            b"JOINT ",
            b"End Site",
            b"OFFSET ",
            b"CHANNELS ",
            b"CHANNELS 0",
            b"CHANNELS 6 ",
            b"Xposition ",
            b"Yposition ",
            b"Zrotation ",
            b"Xrotation ",
            b"Yrotation ",
            b"MOTION\n",
            b"Frames: ",
            b"Frame Time: ",
            b"{\n",
            b"}\n",
            b"\n",
            b" ",
            b":",
            b"LeftUpLeg",
            b"Neck",
            b"Head",
        ],
    },
    Target {
        name: "gvhmr_pt",
        decoder: "motion::pt::read (pytorch-reader)",
        run: gvhmr_pt,
        seeds: pt_seeds,
        real_seeds: pt_real_seeds,
        dictionary: &[
            b"PK\x03\x04",
            b"PK\x01\x02",
            b"\x80\x02",
            b"ctorch._utils\n_rebuild_tensor_v2\n",
            b"ctorch\nFloatStorage\n",
            b"smpl_params_global",
            b"archive/data.pkl",
            b"archive/data/0",
            b"}(",
            b"tQK\x00(",
            b"J\xff\xff\xff\x7f",
            b"X\xff\xff\xff\x7f",
        ],
    },
    Target {
        name: "amass_npz",
        decoder: "motion::npz::from_bytes (npyz; `read` is it on a file)",
        run: amass_npz,
        seeds: npz_seeds,
        real_seeds: npz_real_seeds,
        dictionary: &[
            b"PK\x03\x04",
            b"\x93NUMPY\x01\x00",
            b"\x93NUMPY\x02\x00",
            b"'descr': '<f8'",
            b"'descr': '<f4'",
            b"'descr': '|O'",
            b"'fortran_order': True",
            b"'shape': (",
            b"18446744073709551615, ",
            b"poses.npy",
            b"trans.npy",
        ],
    },
    Target {
        name: "onnx_metadata",
        decoder: "policy_export::PolicyMetadata::{from_onnx_bytes, from_props, check}",
        run: onnx_metadata,
        seeds: onnx_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"tracc.",
            b"tracc.ponr_window_s",
            b"tracc.tau_star_s",
            b"tracc.needs",
            b"tracc.tilt_rule",
            b",",
            b"NaN",
            b"\x42\x00",
        ],
    },
    Target {
        name: "checkpoint",
        decoder: "policy_export::Checkpoint::from_bytes (safetensors), onnx::export",
        run: checkpoint,
        seeds: checkpoint_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"{\"",
            b"\"dtype\":\"F32\"",
            b"\"dtype\":\"F64\"",
            b"\"shape\":[",
            b"\"data_offsets\":[",
            b"__metadata__",
            b"tracc.config",
            b"obs_norm.mean",
            b"\"heads\":0",
            b"\"layers\":",
            b"18446744073709551615",
            b"]",
        ],
    },
    Target {
        name: "task_spec",
        decoder: "task::TaskSpec::parse (toml)",
        run: task_spec,
        seeds: task_spec_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"[[candidates]]\n",
            b"[scene]\n",
            b"terms = [",
            b"{ term = \"",
            b"weight = ",
            b"\"\"\"",
            b"'''",
            b"=",
            b"\n",
            b"after = \"strike\"",
            b"until = \"",
            b"ponr_window_s = [",
            b"completion_s = ",
            b"object_xy_m = [",
            b"nan",
            b"inf",
            b"1e400",
        ],
    },
    Target {
        name: "low_state",
        decoder: "hal::unitree::RobotLink::on_state (LowStateMsg::decode_cdr)",
        run: low_state,
        seeds: low_state_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[b"\x00\x01\x00\x00", b"\x00\x00\xc0\x7f"],
    },
    Target {
        name: "low_cmd",
        decoder: "hal::unitree::LowCmdMsg::{decode_cdr, to_command}",
        run: low_cmd,
        seeds: low_cmd_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[b"\x00\x01\x00\x00", b"\x00\x00\xc0\x7f"],
    },
    Target {
        name: "dds_frames",
        decoder: "hal::dds::{decode_task, RawDecoder::decode_bytes, RawCdr::to_bytes}",
        run: dds_frames,
        seeds: dds_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"\x00\x01\x00\x00",
            b"\x10\x00\x00\x00",
            b"\x11\x00\x00\x00",
        ],
    },
    Target {
        name: "shm_slots",
        decoder: "hal::shm::{RobotSlot, CommandSlot} as read from shared memory, then the controller tick",
        run: shm_slots,
        seeds: shm_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"\x00\x00\xc0\x7f",
            b"\x00\x00\x80\x7f",
            b"\x10\x00\x00\x00",
        ],
    },
    Target {
        name: "g1_names",
        decoder: "g1_model::mjcf::Physics::parse, Task / TiltRule / JointId names",
        run: g1_names,
        seeds: g1_names_seeds,
        real_seeds: no_real_seeds,
        dictionary: &[
            b"hz=",
            b"solver=",
            b"iter=",
            b"ls=",
            b"cone=",
            b"soles=",
            b"act=",
            b",",
            b"=",
            b"training",
            b"reference",
            b"cg",
            b"4294967295",
        ],
    },
];

/// Run `target` on `data` the way a libFuzzer target must: a panic that escapes the decoder
/// (one it catches itself is not a crash) prints its message and aborts, which libFuzzer
/// records as a crash with the input. The panic hook is silenced once, so decoders that catch
/// a dependency's panic do not look like crashes.
pub fn guarded(target: fn(&[u8]) -> Outcome, data: &[u8]) {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| std::panic::set_hook(Box::new(|_| {})));
    if let Err(p) = std::panic::catch_unwind(|| target(data)) {
        let message = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        eprintln!("tracc fuzz target panicked: {message}");
        std::process::abort();
    }
}

fn no_real_seeds(_shared: Option<&Path>) -> RealFiles {
    Vec::new()
}

fn read_files(paths: impl IntoIterator<Item = PathBuf>) -> RealFiles {
    paths
        .into_iter()
        .filter_map(|p| Some((p.display().to_string(), std::fs::read(&p).ok()?)))
        .collect()
}

/// Fail (a crash) when two values differ; compared through `Debug` so NaN equals NaN.
fn same<T: Debug>(what: &str, a: &T, b: &T) {
    let (a, b) = (format!("{a:?}"), format!("{b:?}"));
    if a != b {
        let at = a.bytes().zip(b.bytes()).take_while(|(x, y)| x == y).count();
        let lo = at.saturating_sub(60);
        panic!(
            "{what}: the round trip changed the value near `{}` → `{}`",
            a.get(lo..(at + 60).min(a.len())).unwrap_or_default(),
            b.get(lo..(at + 60).min(b.len())).unwrap_or_default()
        );
    }
}

fn u32_at(b: &[u8], at: usize) -> Option<usize> {
    let s = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize)
}

fn put_u32(b: &mut [u8], at: usize, v: u32) {
    if let Some(s) = at.checked_add(4).and_then(|end| b.get_mut(at..end)) {
        s.copy_from_slice(&v.to_le_bytes());
    }
}

/// Decode raw and, where `repair` makes one, a repaired copy.
fn raw_and_repaired(
    data: &[u8],
    decode: impl Fn(&[u8]) -> Outcome,
    repair: impl Fn(&[u8]) -> Option<Vec<u8>>,
) -> Outcome {
    let raw = decode(data);
    match repair(data) {
        Some(fixed) if fixed != data => raw.and(decode(&fixed)),
        _ => raw,
    }
}

// ---------------------------------------------------------------- tick log

struct ZeroPolicy;

impl Policy for ZeroPolicy {
    fn infer(&mut self, _obs: &[f32], action: &mut [f32; ACTION_DIM]) -> Result<(), PolicyFault> {
        action.fill(0.01);
        Ok(())
    }
}

fn standing_state(tick: u64) -> LowState {
    let mut s = LowState {
        tick,
        stamp_ns: tick * 33_333_333,
        ..Default::default()
    };
    for (m, q) in s.motors.iter_mut().zip(pose::DEFAULT_STANDING.q_rad) {
        m.q_rad = q as f32;
        m.temp_casing_c = 35;
        m.temp_winding_c = 40;
    }
    s.imu.quat_wxyz = [1.0, 0.0, 0.0, 0.0];
    s.imu.acc_m_s2 = [0.0, 0.0, 9.81];
    s.base.pelvis_in_world_m = pose::DEFAULT_STANDING.pelvis_in_world_m.map(|x| x as f32);
    s.base.valid = 1;
    s
}

fn log_seed(
    task: Task,
    backend: &str,
    with_reports: bool,
    ticks: u64,
    complete: bool,
) -> Option<Vec<u8>> {
    let meta = LogMeta {
        task: task.name().try_into().ok()?,
        policy_sha256: "ab".repeat(32).as_str().try_into().ok()?,
        tau_s: 1.0,
        control_dt_s: CONTROL_DT_S,
        backend: backend.try_into().ok()?,
        reference_sha256: Default::default(),
    };
    let mut w = LogWriter::new(Vec::new(), &meta).ok()?;
    let mut c = Controller::new(ControllerConfig::new(task, 1.0));
    let task_obs = vec![0.0f32; Layout::new(task).task_dim()];
    let mut rec = TickRecord::default();
    for t in 0..ticks {
        let state = standing_state(t);
        c.tick(Some(&state), &task_obs, false, &mut ZeroPolicy, &mut rec);
        rec.task = with_reports.then_some(log::TaskReport {
            t_s: (t + 1) as f64 * CONTROL_DT_S,
            hold_s: 0.0,
            events: if t > 1 { 1 << 5 } else { 0 },
            ..Default::default()
        });
        rec.operator = (t % 3) as u8;
        w.write(&rec).ok()?;
    }
    // A clean shutdown writes the trailer; a crashed run's log ends after its last record.
    if complete {
        w.finish().ok()
    } else {
        Some(w.into_inner())
    }
}

fn tick_log_seeds() -> Vec<Vec<u8>> {
    [
        log_seed(Task::BoxJump, "sim", true, 3, true),
        log_seed(Task::Football, "shm", false, 2, true),
        log_seed(Task::Flat, "g1", false, 1, false),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// The log with its magic and version made valid and every checksum recomputed along the
/// length fields (as far as they fit).
fn reseal_log(data: &[u8]) -> Option<Vec<u8>> {
    if data.len() < 20 {
        return None;
    }
    let mut out = data.to_vec();
    out[..8].copy_from_slice(&log::MAGIC);
    if !(log::OLDEST_READABLE_VERSION..=log::FORMAT_VERSION).contains(&(u32_at(&out, 8)? as u32)) {
        put_u32(&mut out, 8, log::FORMAT_VERSION);
    }
    let n = u32_at(&out, 12)?;
    let crc = crc32fast::hash(out.get(16..16usize.checked_add(n)?)?);
    put_u32(&mut out, 16 + n, crc);
    let mut at = 20 + n;
    let (mut records, mut running) = (0u64, crc32fast::Hasher::new());
    while let Some(len) = u32_at(&out, at) {
        if len == log::TRAILER_MARK as usize {
            // The trailer (format 4): mark, magic, record count, running checksum, its CRC.
            if at + 28 <= out.len() {
                out[at + 4..at + 12].copy_from_slice(&log::TRAILER_MAGIC);
                out[at + 12..at + 20].copy_from_slice(&records.to_le_bytes());
                put_u32(&mut out, at + 20, running.clone().finalize());
                let crc = crc32fast::hash(&out[at + 4..at + 24]);
                put_u32(&mut out, at + 24, crc);
            }
            break;
        }
        let Some(body) = out.get(at + 4..at + 4 + len) else {
            break;
        };
        let crc = crc32fast::hash(body);
        if at + 8 + len > out.len() {
            break;
        }
        put_u32(&mut out, at + 4 + len, crc);
        running.update(&out[at..at + 8 + len]);
        records += 1;
        at += 8 + len;
    }
    Some(out)
}

fn tick_log_once(data: &[u8]) -> Outcome {
    let header = log::decode_header_versioned(data);
    let mut out = Outcome::of(&header);
    let Ok((meta, start, version)) = header else {
        return out;
    };
    let mut buf = vec![0u8; log::MAX_RECORD_BYTES];
    let mut records = log::records_of_version(data, start, version);
    for rec in records.by_ref() {
        match rec {
            Ok(r) => {
                let n = log::encode_record(&r, &mut buf)
                    .unwrap_or_else(|e| panic!("a decoded tick record does not re-encode: {e}"));
                match log::records_of_version(&buf[..n], 0, log::FORMAT_VERSION).next() {
                    Some(Ok(back)) => same("tick record", &r, &back),
                    other => panic!("a re-encoded tick record does not decode: {other:?}"),
                }
            }
            Err(e) => {
                out = out.and(Outcome::err(&e));
                break;
            }
        }
    }
    // How the log ended (complete, cut, a trailer that disagrees): what replay and eval print.
    out = out.and(Outcome::err(&records.end()));
    let task = meta.task.parse().unwrap_or(Task::BoxJump);
    out.and(Outcome::of(&runtime::app::evaluate_log(
        data, "<fuzz>", task, None,
    )))
}

/// The tick log: header, records (re-encoded and compared), how the log ended (its trailer),
/// and the verdict from the log.
pub fn tick_log(data: &[u8]) -> Outcome {
    raw_and_repaired(data, tick_log_once, reseal_log)
}

// ---------------------------------------------------------------- reference file

fn squat(frames: usize) -> Vec<Pose> {
    (0..frames)
        .map(|k| {
            let s = (k as f64 / frames.max(1) as f64 * std::f64::consts::PI).sin();
            let mut q = pose::DEFAULT_STANDING.q_rad;
            for leg in [0, 6] {
                q[leg] -= 0.4 * s;
                q[leg + 3] += 0.8 * s;
                q[leg + 4] -= 0.4 * s;
            }
            (
                [0.01 * k as f64, 0.0, 0.7842 - 0.1 * s],
                [1.0, 0.0, 0.0, 0.02 * k as f64],
                q,
            )
        })
        .collect()
}

fn reference_value(frames: usize) -> Option<Reference> {
    Reference::from_poses(30.0, "squat", &squat(frames), ContactRule::default()).ok()
}

fn reference_seeds() -> Vec<Vec<u8>> {
    [1, 3, 6]
        .into_iter()
        .filter_map(|n| reference_value(n)?.to_bytes().ok())
        .collect()
}

fn reseal_reference(data: &[u8]) -> Option<Vec<u8>> {
    if data.len() < 20 {
        return None;
    }
    let mut out = data.to_vec();
    out[..8].copy_from_slice(&motion::MAGIC);
    put_u32(&mut out, 8, motion::FORMAT_VERSION);
    let n = u32_at(&out, 12)?;
    let crc = crc32fast::hash(out.get(16..16usize.checked_add(n)?)?);
    put_u32(&mut out, 16 + n, crc);
    Some(out)
}

/// What every consumer of a reference does first: its duration, samples and root velocity.
fn use_reference(r: &Reference) {
    let d = r.duration_s();
    for t in [0.0, 0.5 * d, d, d + 1.0] {
        let f = r.sample(t);
        let _ = r.root_velocity(t);
        let _ = f.targets();
    }
}

fn reference_once(data: &[u8]) -> Outcome {
    let r = Reference::from_bytes(data, "<fuzz>");
    if let Ok(r) = &r {
        let bytes = r
            .to_bytes()
            .unwrap_or_else(|e| panic!("a decoded reference does not re-encode: {e}"));
        let back = Reference::from_bytes(&bytes, "<re-encoded>")
            .unwrap_or_else(|e| panic!("a re-encoded reference does not decode: {e}"));
        same("reference file", r, &back);
        let finite = r.frames.iter().all(|f| {
            f.pelvis_in_world_m
                .iter()
                .chain(&f.pelvis_quat_wxyz)
                .chain(&f.q_rad)
                .chain(&f.dq_rad_s)
                .chain(f.bodies_in_world_m.iter().flatten())
                .all(|x| x.is_finite())
        });
        assert!(
            finite,
            "a reference file with non-finite values was accepted"
        );
        use_reference(r);
    }
    Outcome::of(&r)
}

/// The reference file (`.ref`): decoded, re-encoded and compared, then sampled.
pub fn reference(data: &[u8]) -> Outcome {
    raw_and_repaired(data, reference_once, reseal_reference)
}

// ---------------------------------------------------------------- G1 CSV

fn g1_csv_seeds() -> Vec<Vec<u8>> {
    let mut out: Vec<Vec<u8>> = [1, 4]
        .into_iter()
        .filter_map(|n| Some(motion::csv::to_csv(&reference_value(n)?).into_bytes()))
        .collect();
    if let Some(r) = reference_value(2) {
        // Spaces, a blank line and CRLF line ends, as other pipelines write them.
        out.push(
            motion::csv::to_csv(&r)
                .replace(',', ", ")
                .replace('\n', "\r\n\r\n")
                .into_bytes(),
        );
    }
    out
}

fn g1_csv_real_seeds(shared: Option<&Path>) -> RealFiles {
    // Not G1 motions, but real CSV text from the fact sheets: rows to splice from.
    let Some(shared) = shared else {
        return Vec::new();
    };
    read_files(["joints.csv", "keyframes.csv", "pd_gains.csv"].map(|f| shared.join("g1").join(f)))
}

/// The 36-column G1 CSV: parsed, built into a reference, exported and parsed back bit for bit.
pub fn g1_csv(data: &[u8]) -> Outcome {
    let text = String::from_utf8_lossy(data);
    let poses = motion::csv::parse(&text, "<fuzz>");
    let mut out = Outcome::of(&poses);
    let Ok(poses) = poses else {
        return out;
    };
    let r = Reference::from_poses(30.0, "<fuzz>", &poses, ContactRule::default());
    out = out.and(Outcome::of(&r));
    if let Ok(r) = r {
        let back = motion::csv::parse(&motion::csv::to_csv(&r), "<exported>")
            .unwrap_or_else(|e| panic!("an exported CSV does not parse: {e}"));
        let bits = |(p, q, j): &Pose| -> Vec<u64> {
            p.iter().chain(q).chain(j).map(|x| x.to_bits()).collect()
        };
        assert_eq!(back.len(), r.frames.len(), "CSV round trip: frame count");
        for (f, b) in r.frames.iter().zip(&back) {
            let a: Pose = (f.pelvis_in_world_m, f.pelvis_quat_wxyz, f.q_rad);
            assert_eq!(bits(&a), bits(b), "CSV round trip changed a pose");
        }
        use_reference(&r);
    }
    out
}

// ---------------------------------------------------------------- BVH

fn bvh_text(position_everywhere: bool, frames: usize) -> String {
    // (name, parent, offset in cm)
    let joints: [(&str, Option<usize>, [f64; 3]); 21] = [
        ("Hips", None, [0.0, 95.0, 0.0]),
        ("Spine", Some(0), [0.0, 10.0, 0.0]),
        ("Chest", Some(1), [0.0, 15.0, 0.0]),
        ("Neck", Some(2), [0.0, 20.0, 0.0]),
        ("Head", Some(3), [0.0, 10.0, 0.0]),
        ("LeftCollar", Some(2), [3.0, 18.0, 0.0]),
        ("LeftShoulder", Some(5), [12.0, 0.0, 0.0]),
        ("LeftElbow", Some(6), [28.0, 0.0, 0.0]),
        ("LeftWrist", Some(7), [25.0, 0.0, 0.0]),
        ("RightCollar", Some(2), [-3.0, 18.0, 0.0]),
        ("RightShoulder", Some(9), [-12.0, 0.0, 0.0]),
        ("RightElbow", Some(10), [-28.0, 0.0, 0.0]),
        ("RightWrist", Some(11), [-25.0, 0.0, 0.0]),
        ("LeftHip", Some(0), [9.0, -5.0, 0.0]),
        ("LeftKnee", Some(13), [0.0, -42.0, 0.0]),
        ("LeftAnkle", Some(14), [0.0, -40.0, 0.0]),
        ("LeftToe", Some(15), [0.0, -8.0, 12.0]),
        ("RightHip", Some(0), [-9.0, -5.0, 0.0]),
        ("RightKnee", Some(17), [0.0, -42.0, 0.0]),
        ("RightAnkle", Some(18), [0.0, -40.0, 0.0]),
        ("RightToe", Some(19), [0.0, -8.0, 12.0]),
    ];
    fn block(
        joints: &[(&str, Option<usize>, [f64; 3])],
        i: usize,
        depth: usize,
        six: bool,
        out: &mut String,
    ) -> usize {
        let pad = "  ".repeat(depth);
        let (name, parent, o) = joints[i];
        let kw = if parent.is_none() { "ROOT" } else { "JOINT" };
        out.push_str(&format!(
            "{pad}{kw} {name}\n{pad}{{\n{pad}  OFFSET {} {} {}\n",
            o[0], o[1], o[2]
        ));
        let mut channels = if parent.is_none() || six {
            out.push_str(&format!(
                "{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            ));
            6
        } else {
            out.push_str(&format!(
                "{pad}  CHANNELS 3 Zrotation Xrotation Yrotation\n"
            ));
            3
        };
        let children: Vec<usize> = (0..joints.len())
            .filter(|&c| joints[c].1 == Some(i))
            .collect();
        for &c in &children {
            channels += block(joints, c, depth + 1, six, out);
        }
        if children.is_empty() {
            out.push_str(&format!(
                "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET 0 5 0\n{pad}  }}\n"
            ));
        }
        out.push_str(&format!("{pad}}}\n"));
        channels
    }
    let mut s = String::from("HIERARCHY\n");
    let channels = block(&joints, 0, 0, position_everywhere, &mut s);
    s.push_str(&format!("MOTION\nFrames: {frames}\nFrame Time: 0.033333\n"));
    for f in 0..frames {
        let row: Vec<String> = (0..channels)
            .map(|c| match c {
                1 => "95".to_string(),
                _ if c < 3 => format!("{}", f as f64 * 0.5),
                _ => format!("{}", ((c * 7 + f * 3) % 11) as f64 - 5.0),
            })
            .collect();
        s.push_str(&row.join(" "));
        s.push('\n');
    }
    s
}

fn bvh_seeds() -> Vec<Vec<u8>> {
    vec![
        bvh_text(false, 2).into_bytes(),
        bvh_text(true, 1).into_bytes(),
    ]
}

fn bvh_real_seeds(_shared: Option<&Path>) -> RealFiles {
    read_files(motion::bvh::fixture_path())
}

/// BVH: parsed and turned into grounded keypoints.
pub fn bvh(data: &[u8]) -> Outcome {
    Outcome::of(&motion::bvh::from_bytes(
        data,
        "<fuzz>",
        &motion::bvh::BvhOptions::default(),
    ))
}

// ---------------------------------------------------------------- .pt and .npz (zip archives)

/// Write `data` to a file of this thread and run `f` on its path (the readers take paths).
fn with_temp_file(ext: &str, data: &[u8], f: impl FnOnce(&Path) -> Outcome) -> Outcome {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    thread_local! {
        static ID: u64 = NEXT.fetch_add(1, Ordering::Relaxed);
    }
    let id = ID.with(|i| *i);
    let path = std::env::temp_dir().join(format!("tracc-fuzz-{}-{id}.{ext}", std::process::id()));
    if let Err(e) = std::fs::write(&path, data) {
        return Outcome::err(&e);
    }
    let out = f(&path);
    let _ = std::fs::remove_file(&path);
    out
}

fn u16_at(b: &[u8], at: usize) -> Option<usize> {
    let s = b.get(at..at.checked_add(2)?)?;
    Some(u16::from_le_bytes([s[0], s[1]]) as usize)
}

/// A zip archive with the CRC-32 (and sizes) of every stored entry recomputed, in its local
/// header and its central-directory record.
fn reseal_zip(data: &[u8]) -> Option<Vec<u8>> {
    let mut out = data.to_vec();
    let mut entries: Vec<(Vec<u8>, u32, u32)> = Vec::new();
    let mut i = 0;
    while i + 46 <= out.len() {
        match out.get(i..i + 4) {
            Some(b"PK\x03\x04") => {
                let (flags, method) = (u16_at(&out, i + 6)?, u16_at(&out, i + 8)?);
                let size = u32_at(&out, i + 18)?;
                let (name_len, extra_len) = (u16_at(&out, i + 26)?, u16_at(&out, i + 28)?);
                let at = i + 30 + name_len + extra_len;
                if method == 0 && flags & 8 == 0 && at + size <= out.len() {
                    let crc = crc32fast::hash(&out[at..at + size]);
                    put_u32(&mut out, i + 14, crc);
                    put_u32(&mut out, i + 22, size as u32);
                    entries.push((out[i + 30..i + 30 + name_len].to_vec(), crc, size as u32));
                    i = at + size;
                    continue;
                }
            }
            Some(b"PK\x01\x02") => {
                let name_len = u16_at(&out, i + 28)?;
                let rest = name_len + u16_at(&out, i + 30)? + u16_at(&out, i + 32)?;
                if let Some(name) = out.get(i + 46..i + 46 + name_len)
                    && let Some((_, crc, size)) = entries.iter().find(|(n, _, _)| n == name)
                {
                    let (crc, size) = (*crc, *size);
                    put_u32(&mut out, i + 16, crc);
                    put_u32(&mut out, i + 20, size);
                    put_u32(&mut out, i + 24, size);
                }
                i += 46 + rest;
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    Some(out)
}

fn zip_stored(entries: &[(&str, Vec<u8>)]) -> Option<Vec<u8>> {
    use std::io::Write;
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, bytes) in entries {
        zip.start_file(*name, stored).ok()?;
        zip.write_all(bytes).ok()?;
    }
    Some(zip.finish().ok()?.into_inner())
}

/// A PyTorch zip checkpoint as `torch.save` writes it (protocol-2 pickle) holding
/// `{"smpl_params_global": {key: tensor}}` with f32 storages; `transl` stored column-major.
fn gvhmr_checkpoint(frames: usize) -> Option<Vec<u8>> {
    fn text(out: &mut Vec<u8>, s: &str) {
        out.push(b'X');
        out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        out.extend_from_slice(s.as_bytes());
    }
    fn int(out: &mut Vec<u8>, v: usize) {
        out.push(b'J');
        out.extend_from_slice(&(v as i32).to_le_bytes());
    }
    let mut pkl = b"\x80\x02}(".to_vec();
    text(&mut pkl, "smpl_params_global");
    pkl.extend_from_slice(b"}(");
    let mut storages = Vec::new();
    for (i, (key, cols, column_major)) in [
        ("global_orient", 3, false),
        ("body_pose", 63, false),
        ("betas", 10, false),
        ("transl", 3, true),
    ]
    .into_iter()
    .enumerate()
    {
        text(&mut pkl, key);
        pkl.extend_from_slice(b"ctorch._utils\n_rebuild_tensor_v2\n((");
        text(&mut pkl, "storage");
        pkl.extend_from_slice(b"ctorch\nFloatStorage\n");
        text(&mut pkl, &i.to_string());
        text(&mut pkl, "cpu");
        int(&mut pkl, frames * cols);
        pkl.extend_from_slice(b"tQK\x00(");
        int(&mut pkl, frames);
        int(&mut pkl, cols);
        pkl.extend_from_slice(b"t(");
        if column_major {
            int(&mut pkl, 1);
            int(&mut pkl, frames);
        } else {
            int(&mut pkl, cols);
            int(&mut pkl, 1);
        }
        pkl.extend_from_slice(b"t\x89ccollections\nOrderedDict\n)RtR");
        storages.push(
            (0..frames * cols)
                .flat_map(|k| (0.01 * (k % 17) as f32).to_le_bytes())
                .collect::<Vec<u8>>(),
        );
    }
    pkl.extend_from_slice(b"uu.");
    let names: Vec<String> = (0..storages.len())
        .map(|i| format!("archive/data/{i}"))
        .collect();
    let mut entries: Vec<(&str, Vec<u8>)> = vec![
        ("archive/data.pkl", pkl),
        ("archive/byteorder", b"little".to_vec()),
        ("archive/version", b"3\n".to_vec()),
    ];
    entries.extend(names.iter().map(String::as_str).zip(storages));
    zip_stored(&entries)
}

fn pt_seeds() -> Vec<Vec<u8>> {
    [1, 3].into_iter().filter_map(gvhmr_checkpoint).collect()
}

fn pt_real_seeds(shared: Option<&Path>) -> RealFiles {
    let Some(shared) = shared else {
        return Vec::new();
    };
    read_files([shared.join("motion").join("tennis_hmr4d_results.pt")])
}

/// GVHMR `.pt`: read from a file (the reader needs a path), as given and with its zip
/// checksums recomputed.
pub fn gvhmr_pt(data: &[u8]) -> Outcome {
    let decode = |d: &[u8]| {
        with_temp_file("pt", d, |p| {
            let m = motion::pt::read(p, 30.0);
            if let Ok(m) = &m {
                // What retargeting does first.
                let _ = m.to_keypoints("<fuzz>");
            }
            Outcome::of(&m)
        })
    };
    raw_and_repaired(data, decode, reseal_zip)
}

fn npy(descr: &str, fortran: bool, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let fortran = if fortran { "True" } else { "False" };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

fn amass_npz_file(frames: usize, width: usize) -> Option<Vec<u8>> {
    let f8 = |n: usize, scale: f64| -> Vec<u8> {
        (0..n)
            .flat_map(|k| (scale * (k % 13) as f64).to_le_bytes())
            .collect()
    };
    let f4 = |n: usize| -> Vec<u8> {
        (0..n)
            .flat_map(|k| (0.1 * (k % 7) as f32).to_le_bytes())
            .collect()
    };
    zip_stored(&[
        (
            "poses.npy",
            npy("<f8", false, &[frames, width], &f8(frames * width, 0.01)),
        ),
        ("trans.npy", npy("<f4", true, &[frames, 3], &f4(frames * 3))),
        ("betas.npy", npy("<f8", false, &[10], &f8(10, 0.1))),
        (
            "mocap_framerate.npy",
            npy("<f8", false, &[], &30.0f64.to_le_bytes()),
        ),
    ])
}

fn npz_seeds() -> Vec<Vec<u8>> {
    [(2, 72), (1, 66)]
        .into_iter()
        .filter_map(|(f, w)| amass_npz_file(f, w))
        .collect()
}

fn npz_real_seeds(shared: Option<&Path>) -> RealFiles {
    let Some(shared) = shared else {
        return Vec::new();
    };
    read_files([shared.join("motion").join("tennis_hmr4d_results.npz")])
}

/// AMASS-style `.npz`: as given and with its zip checksums recomputed.
pub fn amass_npz(data: &[u8]) -> Outcome {
    let decode = |d: &[u8]| {
        let m = motion::npz::from_bytes(d, "<fuzz>");
        if let Ok(m) = &m {
            let _ = m.to_keypoints("<fuzz>");
        }
        Outcome::of(&m)
    };
    raw_and_repaired(data, decode, reseal_zip)
}

// ---------------------------------------------------------------- policy files

/// The smallest network the configuration accepts, for small seed files.
fn tiny_config(task: Task) -> PolicyConfig {
    PolicyConfig {
        token_dim: 2,
        encoder_hidden: 2,
        layers: 1,
        heads: 1,
        ff_dim: 2,
        head_hidden: vec![2],
        critic_hidden: vec![2],
        ..PolicyConfig::paper(task)
    }
}

fn tiny_checkpoint(task: Task, windowed: bool) -> Checkpoint {
    let mut c = Checkpoint::random(tiny_config(task), 7, 0.1);
    if windowed {
        c.ponr_window_s = Some((2.0, 2.6));
        c.tau_star_s = Some(2.2);
        c.extra.insert("iteration".into(), "12".into());
    }
    c
}

fn checkpoint_seeds() -> Vec<Vec<u8>> {
    [(Task::BoxJump, true), (Task::Flat, false)]
        .into_iter()
        .filter_map(|(t, w)| tiny_checkpoint(t, w).to_bytes().ok())
        .collect()
}

/// Checkpoint (safetensors): decoded, re-encoded and compared, exported to ONNX, and the
/// export's metadata checked (what `policy-export` does with a checkpoint).
pub fn checkpoint(data: &[u8]) -> Outcome {
    let c = Checkpoint::from_bytes(data, "<fuzz>");
    let mut out = Outcome::of(&c);
    if let Ok(c) = &c {
        let bytes = c
            .to_bytes()
            .unwrap_or_else(|e| panic!("a decoded checkpoint does not re-encode: {e}"));
        let back = Checkpoint::from_bytes(&bytes, "<re-encoded>")
            .unwrap_or_else(|e| panic!("a re-encoded checkpoint does not decode: {e}"));
        same("checkpoint", c, &back);
        let _ = c.layout();
        let _ = c.normaliser_f32();
        let onnx = policy_export::onnx::export(c);
        out = out.and(Outcome::of(&onnx));
        if let Ok(onnx) = onnx {
            let meta = PolicyMetadata::from_onnx_bytes(&onnx)
                .unwrap_or_else(|e| panic!("an exported policy's metadata does not read: {e}"));
            if let Err(e) = meta.check() {
                panic!("an exported policy's metadata does not check: {e}");
            }
        }
    }
    out
}

fn onnx_seeds() -> Vec<Vec<u8>> {
    [(Task::BoxJump, true), (Task::Handstand, false)]
        .into_iter()
        .filter_map(|(t, w)| policy_export::onnx::export(&tiny_checkpoint(t, w)).ok())
        .collect()
}

/// ONNX policy metadata: the model's `metadata_props` read without ONNX Runtime, parsed,
/// checked against this build, and written back and parsed to the same properties.
pub fn onnx_metadata(data: &[u8]) -> Outcome {
    let m = PolicyMetadata::from_onnx_bytes(data);
    let mut out = Outcome::of(&m);
    if let Ok(m) = &m {
        let props = m.to_props();
        let back = PolicyMetadata::from_props(|k| {
            props
                .iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v.clone())
        })
        .unwrap_or_else(|e| panic!("written metadata does not parse back: {e}"));
        same("policy metadata", &props, &back.to_props());
        out = out.and(Outcome::of(&m.check()));
    }
    out
}

// ---------------------------------------------------------------- task specs

fn task_spec_seeds() -> Vec<Vec<u8>> {
    Task::ALL
        .into_iter()
        .filter_map(task::spec::bundled_text)
        .map(|t| t.as_bytes().to_vec())
        .collect()
}

/// Task spec (TOML): parsed and validated, written back and parsed to the same text, and used
/// as the trainer and the runtime use it.
pub fn task_spec(data: &[u8]) -> Outcome {
    let text = String::from_utf8_lossy(data);
    let s = task::TaskSpec::parse(&text, "<fuzz>");
    if let Ok(s) = &s {
        let toml = s.to_toml();
        let back = task::TaskSpec::parse(&toml, "<written>")
            .unwrap_or_else(|e| panic!("a written spec does not parse back: {e}\n{toml}"));
        same("task spec", &toml, &back.to_toml());
        let _ = s.validate_for_clip(10.0);
        let _ = s.scene();
        let _ = s.after_release_s();
        let _ = s.candidate("0");
    }
    Outcome::of(&s)
}

// ---------------------------------------------------------------- the G1's DDS messages

fn state_msg(tick: u32, buttons: u16) -> LowStateMsg {
    let mut s = standing_state(u64::from(tick));
    s.motors[4].error_code = 0x10;
    LowStateMsg::from_state(
        &s,
        hal::unitree::MODE_MACHINE_G1_29DOF_REV_1_0,
        tick,
        buttons,
    )
}

fn low_state_seeds() -> Vec<Vec<u8>> {
    [(7, 0), (123_456, 0x0420)]
        .into_iter()
        .map(|(t, b)| {
            let mut out = vec![0u8; 4 + LOW_STATE_PAYLOAD];
            if let Some(buf) = out.first_chunk_mut::<{ 4 + LOW_STATE_PAYLOAD }>() {
                state_msg(t, b).encode_cdr(buf);
            }
            out
        })
        .collect()
}

/// The message resized to `len`, with the XCDR1 header and the CRC `decode` computes.
fn reseal_cdr<T>(
    data: &[u8],
    len: usize,
    decode: impl Fn(&[u8]) -> Result<T, CodecError>,
) -> Option<Vec<u8>> {
    let mut out = data.to_vec();
    out.resize(len, 0);
    out[..4].copy_from_slice(&CDR_LE_HEADER);
    if let Err(CodecError::Crc { computed, .. }) = decode(&out) {
        put_u32(&mut out, len - 4, computed);
    }
    Some(out)
}

fn low_state_once(data: &[u8], must_decode: bool) -> Outcome {
    let mut link = RobotLink::new();
    let mut state = LowState::default();
    let r = link.on_state(data, 1, &mut state);
    if must_decode && let Err(e) = r {
        panic!("a resealed LowState_ does not decode: {e}");
    }
    if r.is_ok() {
        let m = link.last().copied().unwrap_or_default();
        let mut bytes = [0u8; 4 + LOW_STATE_PAYLOAD];
        m.encode_cdr(&mut bytes);
        let back = LowStateMsg::decode_cdr(&bytes)
            .unwrap_or_else(|e| panic!("a re-encoded LowState_ does not decode: {e}"));
        same("LowState_", &m, &back);
        let _ = state.first_non_finite();
    }
    Outcome::of(&r)
}

/// `LowState_` as the bridge receives it from `rt/lowstate`: as given, and resealed (header,
/// length and CRC made valid, so the fields behind the CRC are decoded and re-encoded).
pub fn low_state(data: &[u8]) -> Outcome {
    let raw = low_state_once(data, false);
    match reseal_cdr(data, 4 + LOW_STATE_PAYLOAD, LowStateMsg::decode_cdr) {
        Some(fixed) => raw.and(low_state_once(&fixed, true)),
        None => raw,
    }
}

fn command(tick: u64, q: f32) -> LowCommand {
    LowCommand {
        tick,
        mode: Mode::Enabled,
        motors: core::array::from_fn(|i| MotorCommand {
            q_target_rad: q + i as f32 * 0.01,
            dq_target_rad_s: 0.0,
            kp: 40.0,
            kd: 2.0,
            tau_ff_nm: 0.5,
        }),
    }
}

fn low_cmd_seeds() -> Vec<Vec<u8>> {
    [(3, 0.1, 5), (9, -0.4, 6)]
        .into_iter()
        .map(|(t, q, mm)| {
            let mut out = vec![0u8; 4 + LOW_CMD_PAYLOAD];
            if let Some(buf) = out.first_chunk_mut::<{ 4 + LOW_CMD_PAYLOAD }>() {
                LowCmdMsg::from_command(&command(t, q), mm).encode_cdr(buf);
            }
            out
        })
        .collect()
}

fn low_cmd_once(data: &[u8], must_decode: bool) -> Outcome {
    let r = LowCmdMsg::decode_cdr(data);
    if must_decode && let Err(e) = &r {
        panic!("a resealed LowCmd_ does not decode: {e}");
    }
    if let Ok(m) = &r {
        let mut bytes = [0u8; 4 + LOW_CMD_PAYLOAD];
        m.encode_cdr(&mut bytes);
        let back = LowCmdMsg::decode_cdr(&bytes)
            .unwrap_or_else(|e| panic!("a re-encoded LowCmd_ does not decode: {e}"));
        same("LowCmd_", m, &back);
        let _ = m.to_command(7).is_finite();
    }
    Outcome::of(&r)
}

/// `LowCmd_` as the simulated robot receives it from `rt/lowcmd`: as given, and resealed.
pub fn low_cmd(data: &[u8]) -> Outcome {
    let raw = low_cmd_once(data, false);
    match reseal_cdr(data, 4 + LOW_CMD_PAYLOAD, LowCmdMsg::decode_cdr) {
        Some(fixed) => raw.and(low_cmd_once(&fixed, true)),
        None => raw,
    }
}

fn task_state(tick: u64, len: u32) -> TaskState {
    TaskState {
        tick,
        len,
        values: core::array::from_fn(|i| i as f32 * 0.25 - 1.0),
    }
}

fn dds_seeds() -> Vec<Vec<u8>> {
    [(1, 3), (99, 16), (0, 0)]
        .into_iter()
        .map(|(t, n)| hal::dds::encode_task(&task_state(t, n)).0)
        .collect()
}

/// The bridge's DDS frames: the task block (`rt/tracc/task`) and the raw-frame adapter rustdds
/// hands every sample to.
pub fn dds_frames(data: &[u8]) -> Outcome {
    use rustdds::RepresentationIdentifier;
    use rustdds::no_key::{Decode, SerializerAdapter};
    let task = hal::dds::decode_task(data);
    if let Some(t) = &task {
        let again = hal::dds::encode_task(t);
        assert_eq!(again.0, data, "a decoded task frame re-encodes differently");
        let _ = t.block();
    }
    let payload = data.get(4..).unwrap_or_default();
    let out = match hal::dds::RawDecoder.decode_bytes(payload, RepresentationIdentifier::CDR_LE) {
        Ok(frame) => {
            let bytes = hal::dds::RawCdr::to_bytes(&frame)
                .unwrap_or_else(|e| panic!("a decoded raw frame does not encode: {e}"));
            assert_eq!(&bytes[..], payload, "raw frame round trip");
            Outcome::OK
        }
        Err(e) => Outcome::err(&e),
    };
    let _ = hal::dds::RawDecoder.decode_bytes(payload, RepresentationIdentifier::CDR_BE);
    let _ = hal::dds::RawCdr::to_bytes(&hal::dds::Frame(data.to_vec()));
    Outcome {
        accepted: task.is_some(),
        class: u64::from(task.is_some()),
    }
    .and(out)
}

// ---------------------------------------------------------------- shared-memory slots

/// Little-endian fields read in declaration order (missing bytes read as zero).
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let n = self.0.len().min(N);
        out[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        out
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

/// A [`hal::shm::RobotSlot`] from its fields' bytes: every field is an integer or a float, so
/// any bytes a peer (or a corruption) leaves in shared memory are a value the reader sees.
fn robot_slot(f: &mut Fields) -> hal::shm::RobotSlot {
    let mut s = hal::shm::RobotSlot {
        seq: f.u64(),
        ..Default::default()
    };
    let st = &mut s.state;
    st.tick = f.u64();
    st.stamp_ns = f.u64();
    for m in &mut st.motors {
        m.q_rad = f.f32();
        m.dq_rad_s = f.f32();
        m.tau_est_nm = f.f32();
        m.temp_casing_c = f.i16();
        m.temp_winding_c = f.i16();
        m.error_code = f.u32();
    }
    for v in st
        .imu
        .quat_wxyz
        .iter_mut()
        .chain(&mut st.imu.gyro_rad_s)
        .chain(&mut st.imu.acc_m_s2)
        .chain(&mut st.base.pelvis_in_world_m)
        .chain(&mut st.base.lin_vel_in_world_m_s)
    {
        *v = f.f32();
    }
    st.base.valid = f.u32();
    st.robot.robot_tick = f.u32();
    st.robot.remote_buttons = f.u16();
    st.robot.mode_machine = f.u8();
    st.robot.reported = f.u8();
    s.task.tick = f.u64();
    s.task.len = f.u32();
    for v in &mut s.task.values {
        *v = f.f32();
    }
    s
}

/// A [`hal::shm::CommandSlot`] from its fields' bytes. Its `mode` is a Rust enum, which no
/// reader can validate after the fact (a bit pattern other than 0 or 1 in shared memory is
/// already undefined behaviour when read as `Mode`); the value space fuzzed here is the one a
/// sound peer can produce.
fn command_slot(f: &mut Fields) -> hal::shm::CommandSlot {
    let seq = f.u64();
    let tick = f.u64();
    let mode = if f.u32() & 1 == 1 {
        Mode::Enabled
    } else {
        Mode::Disabled
    };
    let mut command = LowCommand {
        tick,
        mode,
        ..Default::default()
    };
    for m in &mut command.motors {
        m.q_target_rad = f.f32();
        m.dq_target_rad_s = f.f32();
        m.kp = f.f32();
        m.kd = f.f32();
        m.tau_ff_nm = f.f32();
    }
    hal::shm::CommandSlot { seq, command }
}

fn put_robot_slot(out: &mut Vec<u8>, s: &hal::shm::RobotSlot) {
    let st = &s.state;
    out.extend_from_slice(&s.seq.to_le_bytes());
    out.extend_from_slice(&st.tick.to_le_bytes());
    out.extend_from_slice(&st.stamp_ns.to_le_bytes());
    for m in &st.motors {
        for v in [m.q_rad, m.dq_rad_s, m.tau_est_nm] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&m.temp_casing_c.to_le_bytes());
        out.extend_from_slice(&m.temp_winding_c.to_le_bytes());
        out.extend_from_slice(&m.error_code.to_le_bytes());
    }
    for v in st
        .imu
        .quat_wxyz
        .iter()
        .chain(&st.imu.gyro_rad_s)
        .chain(&st.imu.acc_m_s2)
        .chain(&st.base.pelvis_in_world_m)
        .chain(&st.base.lin_vel_in_world_m_s)
    {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&st.base.valid.to_le_bytes());
    out.extend_from_slice(&st.robot.robot_tick.to_le_bytes());
    out.extend_from_slice(&st.robot.remote_buttons.to_le_bytes());
    out.push(st.robot.mode_machine);
    out.push(st.robot.reported);
    out.extend_from_slice(&s.task.tick.to_le_bytes());
    out.extend_from_slice(&s.task.len.to_le_bytes());
    for v in s.task.values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn shm_seeds() -> Vec<Vec<u8>> {
    [(Task::BoxJump, 5), (Task::Football, 0)]
        .into_iter()
        .map(|(task, tick)| {
            let mut out = vec![Task::ALL.iter().position(|&t| t == task).unwrap_or(0) as u8];
            let slot = hal::shm::RobotSlot {
                seq: tick + 1,
                state: standing_state(tick),
                task: task_state(tick, Layout::new(task).task_dim() as u32),
            };
            put_robot_slot(&mut out, &slot);
            out.extend_from_slice(&(tick + 1).to_le_bytes());
            out.extend_from_slice(&tick.to_le_bytes());
            out.extend_from_slice(&1u32.to_le_bytes());
            for m in command(tick, 0.2).motors {
                for v in [m.q_target_rad, m.dq_target_rad_s, m.kp, m.kd, m.tau_ff_nm] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
            out
        })
        .collect()
}

/// Shared-memory slots (byte 0: the task; then a robot slot, then a command slot, fields in
/// declaration order): what the controller does with a robot slot it reads (the finiteness
/// check, the task block, a few controller ticks over the state), and what the bridge does
/// with a command slot (encode as `LowCmd_`, which must decode to the same command).
pub fn shm_slots(data: &[u8]) -> Outcome {
    let task = Task::ALL[usize::from(data.first().copied().unwrap_or(0)) % Task::ALL.len()];
    let mut f = Fields(data.get(1..).unwrap_or_default());
    let slot = robot_slot(&mut f);
    let mut c = Controller::new(ControllerConfig::new(task, 1.0));
    let mut rec = TickRecord::default();
    let block = slot.task.block();
    for k in 0..3 {
        let mut s = slot.state;
        s.tick = s.tick.wrapping_add(k);
        c.tick(Some(&s), block, false, &mut ZeroPolicy, &mut rec);
    }
    let state = Outcome {
        accepted: slot.state.first_non_finite().is_none(),
        class: hash_text(&format!("{:?}", c.safety())),
    };
    let cmd = command_slot(&mut f).command;
    let mut bytes = [0u8; 4 + LOW_CMD_PAYLOAD];
    LowCmdMsg::from_command(&cmd, hal::unitree::MODE_MACHINE_G1_29DOF_REV_1_0)
        .encode_cdr(&mut bytes);
    let back = LowCmdMsg::decode_cdr(&bytes)
        .unwrap_or_else(|e| panic!("a command from shared memory encodes to a bad LowCmd_: {e}"));
    let again = back.to_command(cmd.tick);
    let bits = |c: &LowCommand| -> Vec<u32> {
        c.motors
            .iter()
            .flat_map(|m| [m.q_target_rad, m.dq_target_rad_s, m.kp, m.kd, m.tau_ff_nm])
            .map(f32::to_bits)
            .collect()
    };
    assert_eq!(bits(&again), bits(&cmd), "LowCmd_ changed a command");
    assert_eq!(again.mode, cmd.mode, "LowCmd_ changed the mode");
    state.and(Outcome {
        accepted: cmd.is_finite(),
        class: u64::from(cmd.is_finite()),
    })
}

// ---------------------------------------------------------------- g1-model names

fn g1_names_seeds() -> Vec<Vec<u8>> {
    let mut out: Vec<Vec<u8>> = [
        "reference",
        "training",
        "training,hz=240",
        "hz=120,iter=4,ls=8,soles=2,act=position",
        "hz=60,solver=cg,cone=elliptic,soles=3,act=motor",
        "box-jump",
        "follow-reference",
        "left_knee_joint",
    ]
    .iter()
    .map(|s| s.as_bytes().to_vec())
    .collect();
    out.push(g1_model::mjcf::Physics::TRAINING.settings().into_bytes());
    out
}

/// The names g1-model parses from files and command lines: physics settings (round-tripped
/// through their name and settings), task names, tilt rules, joint names.
pub fn g1_names(data: &[u8]) -> Outcome {
    use g1_model::mjcf::Physics;
    let text = String::from_utf8_lossy(data);
    let p = Physics::parse(&text);
    if let Ok(p) = &p {
        for written in [p.name(), p.settings()] {
            let back = Physics::parse(&written)
                .unwrap_or_else(|e| panic!("physics `{written}` does not parse back: {e}"));
            assert_eq!(&back, p, "physics round trip through `{written}`");
        }
        let _ = (p.dt_s(), p.rate_hz());
    }
    let task = text.parse::<Task>();
    if let Ok(t) = task {
        assert_eq!(
            t.name().parse::<Task>().ok(),
            Some(t),
            "task name round trip"
        );
    }
    let tilt = g1_model::contract::TiltRule::parse(&text);
    let joint = g1_model::JointId::from_name(&text);
    let _ = joint.map(|j| j.index() < NUM_JOINTS);
    let any = p.is_ok() || task.is_ok() || tilt.is_some() || joint.is_some();
    Outcome {
        accepted: any,
        class: Outcome::of(&p).class,
    }
    .and(Outcome {
        accepted: any,
        class: u64::from(task.is_ok())
            | u64::from(tilt.is_some()) << 1
            | u64::from(joint.is_some()) << 2,
    })
}
