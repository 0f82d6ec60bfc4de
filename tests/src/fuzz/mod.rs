//! Fuzzing of every decoder that takes a file or a message (issue 14).
//!
//! Two engines run the same targets ([`targets::TARGETS`]: one `fn(&[u8]) -> Outcome` per
//! decoder, each calling the real public decoder and asserting only that it returns `Ok` or a
//! named error — never a panic, an abort or an unbounded allocation — plus, where cheap, that
//! what decodes re-encodes to the same value):
//!
//! - **built in** ([`fuzz`], this module, stable Rust): a deterministic, seeded mutation fuzzer
//!   over seeds built in code (and the real files of `../shared` and the `bvh_anim` clip where
//!   present): bit flips, bytes and words set to interesting values, small arithmetic, chunk
//!   insertion / deletion / duplication, truncation, splices between corpus entries, tweaks of
//!   plausible length fields, text-number replacement and per-decoder dictionary tokens, 1–6
//!   stacked per input. Each execution runs under [`std::panic::catch_unwind`]; a panic is a
//!   crash, saved with its message and location and minimised by chunk removal. There is no
//!   coverage instrumentation: an input joins the corpus when it produces an outcome class
//!   (accepted, or the error's message with its numbers removed) not seen before, so the corpus
//!   grows towards every error path. With [`TrackingAlloc`] as the binary's global allocator,
//!   an execution that asks for more than [`MAX_ALLOC_BYTES`] in one allocation is a crash too.
//!   Used by the seeded test pass (`tests/tests/fuzz_decoders.rs`, a fixed seed and a few
//!   thousand executions per decoder) and by `cargo xtask fuzz --engine builtin` (the
//!   `tracc-fuzz` binary, time-bounded).
//! - **libFuzzer** (`fuzz/`, a cargo-fuzz crate outside the workspace, nightly): its targets
//!   include `targets.rs` itself (by path: the `tests` crate links libtorch, which the fuzz
//!   build does not need) and run each input under the same catch-unwind rule
//!   ([`targets::guarded`]), with coverage feedback, ASan and libFuzzer's memory limit.
//!
//! Checksummed formats (the tick log, the reference file, the G1's messages, zip entries of
//! `.pt` / `.npz`) would stop nearly every mutation at the checksum; so each such target decodes
//! the input as it is **and** a repaired copy (checksums recomputed where the framing allows),
//! which reaches the decoding behind the check. Inputs stay plain files: a saved crash is the
//! file that crashed.

pub mod targets;

use std::cell::{Cell, RefCell};
use std::collections::{HashMap, HashSet};
use std::panic::AssertUnwindSafe;
use std::time::{Duration, Instant};

pub use targets::{Outcome, TARGETS, Target};

/// One allocation larger than this in an execution is reported as a crash (where the binary
/// uses [`TrackingAlloc`]): no decoder here needs anywhere near it for inputs of fuzzing size.
pub const MAX_ALLOC_BYTES: usize = 256 << 20;

thread_local! {
    /// Largest single allocation request on this thread since the last reset.
    static PEAK_REQUEST: Cell<usize> = const { Cell::new(0) };
    /// Whether this thread is inside a fuzz execution (the panic hook stays quiet then).
    static IN_EXECUTION: Cell<bool> = const { Cell::new(false) };
    /// The message and location of the latest panic on this thread during an execution.
    static LAST_PANIC: RefCell<Option<(String, String)>> = const { RefCell::new(None) };
}

/// A global allocator that forwards to the system allocator and records, per thread, the
/// largest single request, so an execution that allocates without bound is caught as a crash
/// instead of exhausting the machine. Install it with
/// `#[global_allocator] static A: TrackingAlloc = TrackingAlloc;`.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackingAlloc;

fn note_request(size: usize) {
    // Const-initialised, destructor-free thread locals: no allocation, valid at thread exit.
    let _ = PEAK_REQUEST.try_with(|p| {
        if size > p.get() {
            p.set(size);
        }
    });
}

// SAFETY: every call forwards unchanged to `std::alloc::System`, which upholds the contract;
// the bookkeeping touches only a `Cell<usize>` thread local and never allocates or unwinds.
unsafe impl std::alloc::GlobalAlloc for TrackingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        note_request(layout.size());
        // SAFETY: the caller's contract is System's.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        note_request(layout.size());
        // SAFETY: as above.
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: as above.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        note_request(new_size);
        // SAFETY: as above.
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

/// Whether allocations are being tracked (the binary installed [`TrackingAlloc`]).
pub fn allocations_tracked() -> bool {
    PEAK_REQUEST.with(|p| p.set(0));
    let probe = std::hint::black_box(vec![0u8; 12_345]);
    drop(probe);
    PEAK_REQUEST.with(|p| p.replace(0)) >= 12_345
}

fn install_panic_hook() {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if IN_EXECUTION.with(Cell::get) {
                let message = info
                    .payload()
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| info.payload().downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "(non-string panic payload)".into());
                let location = info
                    .location()
                    .map(|l| format!("{}:{}", l.file(), l.line()))
                    .unwrap_or_default();
                LAST_PANIC.with(|p| *p.borrow_mut() = Some((message, location)));
            } else {
                default(info);
            }
        }));
    });
}

/// What went wrong in one execution.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Failure {
    /// `panic`, or `allocation` (one request over [`MAX_ALLOC_BYTES`]).
    pub kind: &'static str,
    /// The panic message, or the size asked for.
    pub message: String,
    /// `file:line` of the panic (empty for an allocation).
    pub location: String,
}

impl Failure {
    /// What identifies the bug (crashes with the same signature are one crash).
    pub fn signature(&self) -> String {
        if self.kind == "panic" {
            format!("panic at {}", self.location)
        } else {
            self.kind.to_string()
        }
    }
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.kind {
            "panic" => write!(f, "panic at {}: {}", self.location, self.message),
            _ => write!(f, "{}: {}", self.kind, self.message),
        }
    }
}

/// Environment variable naming a file each input is written to before it runs (opt-in: it
/// costs a write per execution), so an abort, which no `catch_unwind` survives, leaves its
/// input behind.
pub const LAST_INPUT_ENV: &str = "TRACC_FUZZ_LAST_INPUT";

/// Run `target` on one input: its outcome, or the failure (a panic or an oversized allocation).
pub fn execute(target: &Target, data: &[u8]) -> Result<Outcome, Failure> {
    thread_local! {
        static LAST: Option<std::path::PathBuf> = std::env::var_os(LAST_INPUT_ENV).map(Into::into);
    }
    LAST.with(|p| {
        if let Some(p) = p {
            let _ = std::fs::write(p, data);
        }
    });
    install_panic_hook();
    IN_EXECUTION.with(|f| f.set(true));
    LAST_PANIC.with(|p| p.borrow_mut().take());
    PEAK_REQUEST.with(|p| p.set(0));
    let result = std::panic::catch_unwind(AssertUnwindSafe(|| (target.run)(data)));
    IN_EXECUTION.with(|f| f.set(false));
    let peak = PEAK_REQUEST.with(|p| p.replace(0));
    match result {
        Ok(outcome) if peak <= MAX_ALLOC_BYTES => Ok(outcome),
        Ok(_) => Err(Failure {
            kind: "allocation",
            message: format!(
                "one allocation of {peak} bytes (limit {MAX_ALLOC_BYTES}) for a {}-byte input",
                data.len()
            ),
            location: String::new(),
        }),
        Err(_) => {
            let (message, location) = LAST_PANIC
                .with(|p| p.borrow_mut().take())
                .unwrap_or_else(|| ("(panic without a message)".into(), String::new()));
            Err(Failure {
                kind: "panic",
                message,
                location,
            })
        }
    }
}

/// A crash found by [`fuzz`].
#[derive(Debug, Clone)]
pub struct Crash {
    /// What happened.
    pub failure: Failure,
    /// The input as found.
    pub input: Vec<u8>,
    /// The smallest input found by chunk removal that fails the same way.
    pub minimised: Vec<u8>,
}

/// Settings of one [`fuzz`] run.
#[derive(Debug, Clone)]
pub struct Config {
    /// Seed of the mutation stream (the same seed, seeds and budget give the same run).
    pub seed: u64,
    /// Stop after this many executions (seeds included)...
    pub max_execs: u64,
    /// ...or after this long, whichever comes first.
    pub max_time: Duration,
    /// Seeds beyond the target's own (real files).
    pub extra_seeds: Vec<Vec<u8>>,
    /// Corpus entries kept at most (the seeds always stay).
    pub max_corpus: usize,
}

impl Config {
    /// `max_execs` executions from `seed`, no time bound.
    pub fn execs(seed: u64, max_execs: u64) -> Config {
        Config {
            seed,
            max_execs,
            max_time: Duration::from_secs(u64::MAX / 4),
            extra_seeds: Vec::new(),
            max_corpus: 512,
        }
    }

    /// `seconds` of fuzzing from `seed`.
    pub fn seconds(seed: u64, seconds: f64) -> Config {
        Config {
            max_execs: u64::MAX,
            max_time: Duration::from_secs_f64(seconds),
            ..Config::execs(seed, 0)
        }
    }
}

/// What a [`fuzz`] run did.
#[derive(Debug, Clone)]
pub struct Report {
    /// The target's name.
    pub target: &'static str,
    /// Executions (seeds and mutants; minimisation not counted).
    pub execs: u64,
    /// Wall time of the executions.
    pub elapsed: Duration,
    /// Distinct crashes (by [`Failure::signature`]).
    pub crashes: Vec<Crash>,
    /// Corpus size at the end (seeds included).
    pub corpus: usize,
    /// Distinct outcome classes seen.
    pub outcomes: usize,
    /// Seeds the target accepted / seeds given.
    pub seeds_accepted: (usize, usize),
    /// The slowest execution, and its input.
    pub slowest: Duration,
    /// The input of the slowest execution.
    pub slowest_input: Vec<u8>,
}

impl Report {
    /// Executions per second.
    pub fn execs_per_s(&self) -> f64 {
        self.execs as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }
}

/// A small deterministic generator (SplitMix64).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }
    /// True with probability 1/n.
    pub fn one_in(&mut self, n: usize) -> bool {
        self.below(n) == 0
    }
}

const INTERESTING_8: [u8; 9] = [0, 1, 0x7f, 0x80, 0xff, 0x20, 0x0a, 0x2c, 0x30];
const INTERESTING_32: [u32; 12] = [
    0,
    1,
    2,
    0x7f,
    0xff,
    0x100,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0xffff_fffe,
    0x0010_0000,
];
const INTERESTING_NUMBERS: [&str; 16] = [
    "0",
    "-0",
    "-1",
    "1e308",
    "-1e308",
    "1e309",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "4294967296",
    "18446744073709551616",
    "99999999999999999999999",
    "0.000000000000000000001",
    "1e-320",
    "",
];

/// Mutate `data` in place by one randomly chosen operation; `corpus` feeds splices,
/// `dictionary` token insertions. Inputs never grow past `max_len`.
pub fn mutate_once(
    rng: &mut Rng,
    data: &mut Vec<u8>,
    corpus: &[Vec<u8>],
    dictionary: &[&[u8]],
    max_len: usize,
) {
    let len = data.len();
    match rng.below(14) {
        // Flip 1–8 bits.
        0 if len > 0 => {
            for _ in 0..1 + rng.below(8) {
                let i = rng.below(len);
                data[i] ^= 1 << rng.below(8);
            }
        }
        // A byte set to an interesting value.
        1 if len > 0 => {
            let i = rng.below(len);
            data[i] = INTERESTING_8[rng.below(INTERESTING_8.len())];
        }
        // A 16/32/64-bit little-endian word set to an interesting value.
        2 if len >= 2 => {
            let v = INTERESTING_32[rng.below(INTERESTING_32.len())] as u64;
            let v = if rng.one_in(4) {
                u64::MAX - v
            } else if rng.one_in(4) {
                v << 32
            } else {
                v
            };
            let width = [2, 4, 8][rng.below(3)].min(len);
            let i = rng.below(len - width + 1);
            data[i..i + width].copy_from_slice(&v.to_le_bytes()[..width]);
        }
        // Small arithmetic on a byte.
        3 if len > 0 => {
            let i = rng.below(len);
            let d = 1 + rng.below(16) as u8;
            data[i] = if rng.one_in(2) {
                data[i].wrapping_add(d)
            } else {
                data[i].wrapping_sub(d)
            };
        }
        // Insert random bytes or a run of one byte.
        4 => {
            let n = (1 + rng.below(16)).min(max_len.saturating_sub(len));
            let at = rng.below(len + 1);
            let fill: Vec<u8> = if rng.one_in(2) {
                vec![rng.next_u64() as u8; n]
            } else {
                (0..n).map(|_| rng.next_u64() as u8).collect()
            };
            data.splice(at..at, fill);
        }
        // Delete a chunk.
        5 if len > 1 => {
            let n = 1 + rng.below((len / 4).clamp(1, 256));
            let at = rng.below(len - n.min(len) + 1);
            data.drain(at..(at + n).min(len));
        }
        // Duplicate a chunk (insert a copy elsewhere) or overwrite with another chunk.
        6 if len > 1 => {
            let n = 1 + rng.below((len / 2).clamp(1, 512));
            let from = rng.below(len - n.min(len) + 1);
            let chunk = data[from..(from + n).min(len)].to_vec();
            let to = rng.below(len + 1);
            if rng.one_in(2) && len + chunk.len() <= max_len {
                data.splice(to..to, chunk);
            } else {
                let end = (to + chunk.len()).min(len);
                let k = end - to;
                data[to..end].copy_from_slice(&chunk[..k]);
            }
        }
        // Truncate.
        7 if len > 0 => data.truncate(rng.below(len)),
        // Splice: a prefix of this input and a suffix of another corpus entry.
        8 if !corpus.is_empty() => {
            let other = &corpus[rng.below(corpus.len())];
            let cut = rng.below(len + 1);
            let from = rng.below(other.len() + 1);
            data.truncate(cut);
            let room = max_len.saturating_sub(data.len());
            let tail = &other[from..];
            data.extend_from_slice(&tail[..tail.len().min(room)]);
        }
        // A plausible length field (a 32-bit word no larger than the input) moved off by a
        // little, set to 0 or to a huge value.
        9 if len >= 4 => {
            let candidates: Vec<usize> = (0..len - 3)
                .filter(|&i| {
                    let v = u32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
                    v > 0 && (v as usize) <= len
                })
                .take(64)
                .collect();
            if !candidates.is_empty() {
                let i = candidates[rng.below(candidates.len())];
                let v = u32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
                let v = match rng.below(5) {
                    0 => v.wrapping_add(1 + rng.below(8) as u32),
                    1 => v.wrapping_sub(1 + rng.below(8) as u32),
                    2 => 0,
                    3 => u32::MAX - rng.below(8) as u32,
                    _ => v.wrapping_mul(2),
                };
                data[i..i + 4].copy_from_slice(&v.to_le_bytes());
            }
        }
        // A decimal number in text replaced with an interesting one.
        10 if len > 0 => {
            let starts: Vec<usize> = (0..len)
                .filter(|&i| data[i].is_ascii_digit() && (i == 0 || !data[i - 1].is_ascii_digit()))
                .take(256)
                .collect();
            if !starts.is_empty() {
                let s = starts[rng.below(starts.len())];
                let e = (s..len)
                    .find(|&i| !matches!(data[i], b'0'..=b'9' | b'.' | b'e' | b'E' | b'-' | b'+'))
                    .unwrap_or(len);
                let n = INTERESTING_NUMBERS[rng.below(INTERESTING_NUMBERS.len())].as_bytes();
                if len - (e - s) + n.len() <= max_len {
                    data.splice(s..e, n.iter().copied());
                }
            }
        }
        // A dictionary token inserted or written over.
        11 | 12 if !dictionary.is_empty() => {
            let token = dictionary[rng.below(dictionary.len())];
            let at = rng.below(len + 1);
            if rng.one_in(2) && len + token.len() <= max_len {
                data.splice(at..at, token.iter().copied());
            } else {
                let end = (at + token.len()).min(len);
                data[at..end].copy_from_slice(&token[..end - at]);
            }
        }
        // A line (text) or chunk duplicated many times: stresses counts and nesting.
        13 if len > 0 => {
            let at = rng.below(len);
            let end = (at + 1 + rng.below(64)).min(len);
            let chunk = data[at..end].to_vec();
            let times = 2 + rng.below(32);
            for _ in 0..times {
                if data.len() + chunk.len() > max_len {
                    break;
                }
                data.splice(at..at, chunk.iter().copied());
            }
        }
        _ => {
            if len > 0 {
                let i = rng.below(len);
                data[i] = rng.next_u64() as u8;
            } else {
                data.push(rng.next_u64() as u8);
            }
        }
    }
}

/// The smallest input found by removing chunks (halving their size) that still fails with the
/// same signature; at most `budget` executions.
pub fn minimise(target: &Target, input: &[u8], failure: &Failure, budget: u32) -> Vec<u8> {
    let sig = failure.signature();
    let mut best = input.to_vec();
    let mut tries = 0;
    let mut chunk = best.len().div_ceil(2).max(1);
    while chunk >= 1 && tries < budget {
        let mut at = 0;
        let mut progressed = false;
        while at < best.len() && tries < budget {
            let mut cand = best.clone();
            cand.drain(at..(at + chunk).min(best.len()));
            tries += 1;
            match execute(target, &cand) {
                Err(f) if f.signature() == sig => {
                    best = cand;
                    progressed = true;
                }
                _ => at += chunk,
            }
        }
        if !progressed {
            if chunk == 1 {
                break;
            }
            chunk /= 2;
        }
    }
    best
}

/// Fuzz one target with the built-in engine.
pub fn fuzz(target: &Target, cfg: &Config) -> Report {
    let start = Instant::now();
    let mut rng = Rng::new(cfg.seed ^ fnv(target.name.as_bytes()));
    let mut seeds = (target.seeds)();
    seeds.extend(cfg.extra_seeds.iter().cloned());
    let max_len = seeds
        .iter()
        .map(|s| 2 * s.len())
        .max()
        .unwrap_or(0)
        .clamp(4096, 4 << 20);
    let mut corpus: Vec<Vec<u8>> = Vec::new();
    let mut classes: HashSet<Outcome> = HashSet::new();
    let mut crashes: HashMap<String, Crash> = HashMap::new();
    let (mut execs, mut accepted) = (0u64, 0usize);
    let (mut slowest, mut slowest_input) = (Duration::ZERO, Vec::new());
    let mut record = |input: &[u8],
                      result: Result<Outcome, Failure>,
                      corpus: &mut Vec<Vec<u8>>,
                      force_keep: bool|
     -> bool {
        match result {
            Ok(outcome) => {
                let new = classes.insert(outcome);
                if force_keep || (new && corpus.len() < cfg.max_corpus) {
                    corpus.push(input.to_vec());
                }
                outcome.accepted
            }
            Err(failure) => {
                crashes.entry(failure.signature()).or_insert_with(|| Crash {
                    minimised: minimise(target, input, &failure, 3000),
                    input: input.to_vec(),
                    failure,
                });
                false
            }
        }
    };
    let n_seeds = seeds.len();
    for seed in &seeds {
        let t = Instant::now();
        let r = execute(target, seed);
        if t.elapsed() > slowest {
            (slowest, slowest_input) = (t.elapsed(), seed.clone());
        }
        execs += 1;
        if record(seed, r, &mut corpus, true) {
            accepted += 1;
        }
    }
    if corpus.is_empty() {
        corpus.push(Vec::new());
    }
    while execs < cfg.max_execs && start.elapsed() < cfg.max_time {
        let base = &corpus[rng.below(corpus.len())];
        let mut input = base.clone();
        for _ in 0..1 + rng.below(6) {
            mutate_once(&mut rng, &mut input, &corpus, target.dictionary, max_len);
        }
        let t = Instant::now();
        let r = execute(target, &input);
        if t.elapsed() > slowest {
            (slowest, slowest_input) = (t.elapsed(), input.clone());
        }
        execs += 1;
        record(&input, r, &mut corpus, false);
    }
    let mut crashes: Vec<Crash> = crashes.into_values().collect();
    crashes.sort_by_key(|c| c.failure.signature());
    Report {
        target: target.name,
        execs,
        elapsed: start.elapsed(),
        crashes,
        corpus: corpus.len(),
        outcomes: classes.len(),
        seeds_accepted: (accepted, n_seeds),
        slowest,
        slowest_input,
    }
}

/// FNV-1a of some bytes.
pub fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// A target by name.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// Bytes as a Rust byte-string literal (for regression tests and reports), printable ASCII kept.
pub fn escape(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(bytes.len() + 3);
    s.push_str("b\"");
    for &b in bytes {
        match b {
            b'"' => s.push_str("\\\""),
            b'\\' => s.push_str("\\\\"),
            b'\n' => s.push_str("\\n"),
            0x20..=0x7e => s.push(b as char),
            _ => s.push_str(&format!("\\x{b:02x}")),
        }
    }
    s.push('"');
    s
}
