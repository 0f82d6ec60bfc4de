//! `runtime soak`: the fault soak — the runtime against the real-time shared-memory sim server
//! (`sim-server --realtime`, `--backend shm --realtime`: two processes on loopback shared
//! memory, 30 Hz on the wall clock), for a given time, with faults injected at seeded ticks:
//!
//! | fault | how | caught by | bound |
//! |---|---|---|---|
//! | server killed | SIGKILL of the sim server once the log holds the fault tick; the next segment's server is started on the same link (its dead predecessor's shared memory cleaned) | the controller's state watchdog (`StaleState`) | 3 ticks after the first tick without a fresh state |
//! | NaN / inf in the state | one field of the published state (a motor's q, dq or τ, the IMU's quaternion, gyro or accelerometer, the base estimate) from the fault period on | the controller's finiteness check (`NonFiniteState`) | 0 ticks: the tick that reads it |
//! | stale sequence numbers | the server's slot counter stops advancing (every new state reuses the last sequence number) | the link's freshness test, then the watchdog (`StaleState`) | 3 ticks |
//! | frozen state | the same state (same source tick) republished with fresh sequence numbers | the watchdog on the state's own tick (`StaleState`) | 3 ticks |
//! | corrupted task block | the published block's `len` wrong, or a NaN in it (alternately) | the run loop's task-block check (`TaskObservation`) | 0 ticks |
//! | controller gone | every segment's runtime exits (cleanly, or not at all: the killed-server segments excepted) while its server runs on | the robot side's command watchdog (damping, kp 0, kd 8) | 3 periods after the first period without a command |
//!
//! **Segments, not re-arming.** Damping is sticky by design: a controller that has damped is
//! never re-armed by itself, and re-arming it from the outside would be a soak of a mechanism
//! the robot does not have. So the soak runs *segments*: each is a fresh start — a new sim
//! server (robot at rest in its standing pose) and a new runtime process on the same link —
//! with exactly one fault, as an operator would restart the robot after an e-stop. Between
//! segments nothing is shared but the link's name, so every segment also tests a clean start
//! after the previous one (after a SIGKILL: a start over the dead server's shared memory). The
//! policy holds the default pose (zero weights) and the robot hangs in the server's gantry
//! (pelvis pinned, legs driven: the DDS tests' first power-on; the pose alone does not balance),
//! so any damping before the fault is a false alarm and is reported as one.
//!
//! Per segment the log is judged alone: the tick the fault became visible to the controller (the
//! first state with a NaN, the first record with a task-block fault, the first repeated state
//! tick, the first tick after the last fresh state), the tick it damped and why; the log must
//! be complete (its trailer) and replay bit for bit, and neither process may panic. The kinds
//! cycle in a seeded order, so any soak of at least one round (6 segments, about 30 s) injects
//! each once. Results: a markdown table on standard output, `soak.csv` (the table) and
//! `segments.csv` (every segment) in the output folder; the command fails if anything was not
//! caught within its bound, a log did not replay, or a process panicked.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use g1_model::mjcf::Task;
use hal::shm::ShmRobot;
use hal::{LowState, TaskState};
use policy_export::{Checkpoint, PolicyConfig, onnx};
use runtime::log::{DampingReason, LogEnd, Safety, TickRecord, decode_header, link_fault, records};

/// A fault the sim server injects into what it publishes (`sim-server --inject KIND@PERIOD`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InjectKind {
    /// A NaN in one field of the state.
    Nan,
    /// An infinity in one field of the state.
    Inf,
    /// The slot's sequence number stops advancing.
    StaleSeq,
    /// The state stops changing (same source tick), sequence numbers still fresh.
    Frozen,
    /// The task block's `len` wrong (even periods) or a NaN in it (odd periods).
    TaskBlock,
}

/// An injection: a kind from a control period of the server on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    /// What.
    pub kind: InjectKind,
    /// From this server period on.
    pub period: u64,
}

/// The state fields a NaN or infinity goes into (chosen by the injection's period).
const FIELDS: [&str; 8] = [
    "motor q",
    "motor dq",
    "motor tau_est",
    "imu quaternion",
    "imu gyro",
    "imu accelerometer",
    "base position",
    "base velocity",
];

impl Injection {
    /// Parse `KIND@PERIOD` (kinds: nan, inf, stale-seq, frozen, task-block).
    pub fn parse(s: &str) -> Result<Injection> {
        let (kind, period) = s
            .split_once('@')
            .ok_or_else(|| anyhow!("--inject `{s}`: expected KIND@PERIOD"))?;
        let kind = match kind.trim() {
            "nan" => InjectKind::Nan,
            "inf" => InjectKind::Inf,
            "stale-seq" => InjectKind::StaleSeq,
            "frozen" => InjectKind::Frozen,
            "task-block" => InjectKind::TaskBlock,
            other => bail!(
                "--inject `{s}`: no fault `{other}` (nan, inf, stale-seq, frozen, task-block)"
            ),
        };
        let period = period
            .trim()
            .parse::<u64>()
            .ok()
            .filter(|p| *p <= 1 << 32)
            .ok_or_else(|| anyhow!("--inject `{s}`: the period must be an integer 0 to 2^32"))?;
        Ok(Injection { kind, period })
    }

    /// What is injected, in words.
    pub fn describe(&self) -> String {
        let field = FIELDS[(self.period % FIELDS.len() as u64) as usize];
        match self.kind {
            InjectKind::Nan => format!("a NaN in the state's {field} from period {}", self.period),
            InjectKind::Inf => format!(
                "an infinity in the state's {field} from period {}",
                self.period
            ),
            InjectKind::StaleSeq => format!(
                "stale sequence numbers (the counter stops) from period {}",
                self.period
            ),
            InjectKind::Frozen => format!("a frozen state from period {}", self.period),
            InjectKind::TaskBlock => {
                format!("a corrupted task block from period {}", self.period)
            }
        }
    }

    /// Apply to the state and task block of server period `period` (≥ the injection's).
    pub fn apply(
        &self,
        period: u64,
        state: &mut LowState,
        task: &mut TaskState,
        link: &mut ShmRobot,
        frozen: &mut Option<LowState>,
    ) {
        let bad = match self.kind {
            InjectKind::Nan => f32::NAN,
            InjectKind::Inf => f32::INFINITY,
            InjectKind::StaleSeq => {
                // The next publication reuses the last sequence number.
                link.rewind_sequence(1);
                return;
            }
            InjectKind::Frozen => {
                *state = *frozen.get_or_insert(*state);
                return;
            }
            InjectKind::TaskBlock => {
                if period.is_multiple_of(2) {
                    task.len = (task.len + 1).min(16);
                    if task.len == 16 {
                        task.len = 0;
                    }
                } else {
                    task.values[0] = f32::NAN;
                }
                return;
            }
        };
        let p = self.period as usize;
        let (m, j) = (p % g1_model::NUM_JOINTS, p % 3);
        match p % FIELDS.len() {
            0 => state.motors[m].q_rad = bad,
            1 => state.motors[m].dq_rad_s = bad,
            2 => state.motors[m].tau_est_nm = bad,
            3 => state.imu.quat_wxyz[p % 4] = bad,
            4 => state.imu.gyro_rad_s[j] = bad,
            5 => state.imu.acc_m_s2[j] = bad,
            6 => state.base.pelvis_in_world_m[j] = bad,
            _ => state.base.lin_vel_in_world_m_s[j] = bad,
        }
    }
}

/// The soak's fault kinds (the table's rows, the robot side's watchdog last).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    ServerKill,
    Nan,
    Inf,
    StaleSeq,
    Frozen,
    TaskBlock,
}

const KINDS: [Kind; 6] = [
    Kind::ServerKill,
    Kind::Nan,
    Kind::Inf,
    Kind::StaleSeq,
    Kind::Frozen,
    Kind::TaskBlock,
];

/// The controller's state watchdog: damping on the 4th tick in a row without a fresh state.
const WATCHDOG_BOUND_TICKS: u64 = 3;
/// Ticks a segment runs after its fault tick.
const TAIL_TICKS: u64 = 45;

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::ServerKill => "server killed (SIGKILL), restarted for the next segment",
            Kind::Nan => "NaN in a state field",
            Kind::Inf => "inf in a state field",
            Kind::StaleSeq => "stale sequence numbers",
            Kind::Frozen => "frozen state",
            Kind::TaskBlock => "corrupted task block",
        }
    }

    fn slug(self) -> &'static str {
        match self {
            Kind::ServerKill => "server-killed",
            Kind::Nan => "nan",
            Kind::Inf => "inf",
            Kind::StaleSeq => "stale-seq",
            Kind::Frozen => "frozen",
            Kind::TaskBlock => "task-block",
        }
    }

    fn injection(self) -> Option<InjectKind> {
        match self {
            Kind::ServerKill => None,
            Kind::Nan => Some(InjectKind::Nan),
            Kind::Inf => Some(InjectKind::Inf),
            Kind::StaleSeq => Some(InjectKind::StaleSeq),
            Kind::Frozen => Some(InjectKind::Frozen),
            Kind::TaskBlock => Some(InjectKind::TaskBlock),
        }
    }

    /// Ticks from the fault's first visible tick to damping, at most.
    fn bound_ticks(self) -> u64 {
        match self {
            Kind::Nan | Kind::Inf | Kind::TaskBlock => 0,
            Kind::ServerKill | Kind::StaleSeq | Kind::Frozen => WATCHDOG_BOUND_TICKS,
        }
    }

    fn expects(self, reason: DampingReason) -> bool {
        match self {
            Kind::Nan | Kind::Inf => matches!(reason, DampingReason::NonFiniteState(_)),
            Kind::TaskBlock => reason == DampingReason::TaskObservation,
            Kind::ServerKill | Kind::StaleSeq | Kind::Frozen => reason == DampingReason::StaleState,
        }
    }

    /// The first tick at which the fault is visible in the log.
    fn visible_at(self, recs: &[TickRecord]) -> Option<u64> {
        match self {
            Kind::Nan | Kind::Inf => recs
                .iter()
                .find(|r| r.state.is_some_and(|s| s.first_non_finite().is_some()))
                .map(|r| r.tick),
            Kind::TaskBlock => recs
                .iter()
                .find(|r| r.link_faults & link_fault::TASK_BLOCK != 0)
                .map(|r| r.tick),
            Kind::Frozen => frozen_onset(recs.iter().map(|r| (r.tick, r.state.map(|s| s.tick)))),
            // After the last fresh state nothing comes again.
            Kind::ServerKill | Kind::StaleSeq => {
                let last = recs.iter().rposition(|r| r.state.is_some())?;
                recs.get(last + 1).map(|r| r.tick)
            }
        }
    }
}

/// The tick at which the freeze that lasts began: the first record of the last run of states
/// no newer than the newest before them (records without a state neither start nor end a run).
/// A state that repeats once and then advances again — the server a tick late under load, which
/// the controller's watchdog rightly tolerates — is not the injected fault, which freezes the
/// state until the segment ends.
fn frozen_onset(ticks: impl Iterator<Item = (u64, Option<u64>)>) -> Option<u64> {
    let (mut newest, mut onset) = (None::<u64>, None);
    for (tick, state_tick) in ticks {
        let Some(s) = state_tick else { continue };
        if newest.is_some_and(|n| s <= n) {
            onset.get_or_insert(tick);
        } else {
            newest = Some(s);
            onset = None;
        }
    }
    onset
}

/// SplitMix64: the fault schedule's generator (seeded, no dependency).
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// One segment's result.
#[derive(Debug, Clone)]
struct Segment {
    index: usize,
    kind: Kind,
    fault_tick: u64,
    records: u64,
    visible_at: Option<u64>,
    damped: Option<(u64, DampingReason)>,
    caught: bool,
    ticks_to_damping: Option<u64>,
    early_damping: bool,
    complete: bool,
    replayed: bool,
    panicked: bool,
    runtime_ok: bool,
    /// The robot side's watchdog: periods from the first silent period to the trip after the
    /// last command (servers that were not killed).
    server_watchdog: Option<Option<u64>>,
    /// Watchdog trips while the controller was still commanding (false alarms).
    server_early_trips: u64,
    problems: Vec<String>,
}

/// Kill a child process on drop (a segment that fails leaves nothing running).
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

impl Reaped {
    /// SIGTERM, then wait up to `patience` (then SIGKILL); whether it exited by itself.
    fn terminate(&mut self, patience: Duration) -> bool {
        if let Ok(Some(_)) = self.0.try_wait() {
            return true;
        }
        // SAFETY: sending a signal to our own child's pid.
        unsafe {
            libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM);
        }
        let until = Instant::now() + patience;
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
        false
    }
}

fn intact_records(path: &Path) -> Vec<TickRecord> {
    let Ok(bytes) = std::fs::read(path) else {
        return Vec::new();
    };
    let Ok((_, start)) = decode_header(&bytes) else {
        return Vec::new();
    };
    records(&bytes, start).map_while(Result::ok).collect()
}

fn text_of(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// A flat-task policy with zero weights: the default pose (the robot hangs in the gantry).
fn hold_policy(dir: &Path) -> Result<PathBuf> {
    let path = dir.join("hold.onnx");
    let config = PolicyConfig {
        layers: 1,
        head_hidden: vec![64],
        ..PolicyConfig::paper(Task::Flat)
    };
    onnx::export_to_file(&Checkpoint::random(config, 1, 0.0), &path)
        .with_context(|| format!("export {}", path.display()))?;
    Ok(path)
}

#[allow(clippy::too_many_arguments)]
fn run_segment(
    exe: &Path,
    dir: &Path,
    link: &str,
    policy: &Path,
    index: usize,
    kind: Kind,
    fault_tick: u64,
) -> Result<Segment> {
    let name = format!("seg{index:03}-{}", kind.slug());
    let log = dir.join(format!("{name}.log"));
    let stats = dir.join(format!("{name}.server.json"));
    let (server_out, runtime_out) = (
        dir.join(format!("{name}.server.txt")),
        dir.join(format!("{name}.runtime.txt")),
    );
    let file =
        |p: &Path| std::fs::File::create(p).with_context(|| format!("create {}", p.display()));
    // Nothing of an earlier soak in this folder may pass for this segment's.
    for p in [&log, &stats] {
        if p.exists() {
            std::fs::remove_file(p).with_context(|| format!("remove {}", p.display()))?;
        }
    }
    let so = file(&server_out)?;
    let mut server = Command::new(exe);
    server
        .args(["sim-server", "--task", "flat", "--link", link, "--realtime"])
        .args([
            "--idle-timeout",
            "600",
            "--gantry-until",
            "1000000",
            "--stats",
        ])
        .arg(&stats)
        .stdin(Stdio::null())
        .stdout(so.try_clone()?)
        .stderr(so)
        .env("RUST_BACKTRACE", "1");
    if let Some(k) = kind.injection() {
        let slug = match k {
            InjectKind::Nan => "nan",
            InjectKind::Inf => "inf",
            InjectKind::StaleSeq => "stale-seq",
            InjectKind::Frozen => "frozen",
            InjectKind::TaskBlock => "task-block",
        };
        server.args(["--inject", &format!("{slug}@{fault_tick}")]);
    }
    let mut server = Reaped(server.spawn().context("start sim-server")?);
    let duration_s = (fault_tick + TAIL_TICKS) as f64 * g1_model::CONTROL_DT_S;
    let ro = file(&runtime_out)?;
    let mut rt = Reaped(
        Command::new(exe)
            .args([
                "--backend",
                "shm",
                "--link",
                link,
                "--task",
                "flat",
                "--realtime",
            ])
            .args(["--tau", "1000", "--duration", &format!("{duration_s}")])
            .arg("--policy")
            .arg(policy)
            .arg("--log")
            .arg(&log)
            .stdin(Stdio::null())
            .stdout(ro.try_clone()?)
            .stderr(ro)
            .env("RUST_BACKTRACE", "1")
            .spawn()
            .context("start runtime")?,
    );
    let limit = Instant::now() + Duration::from_secs_f64(duration_s + 30.0);
    let mut killed = false;
    let status = loop {
        if let Some(st) = rt.0.try_wait()? {
            break Some(st);
        }
        if Instant::now() > limit {
            break None;
        }
        if kind == Kind::ServerKill && !killed && intact_records(&log).len() as u64 >= fault_tick {
            server.0.kill().context("kill the sim server")?;
            let _ = server.0.wait();
            killed = true;
        }
        std::thread::sleep(Duration::from_millis(if kind == Kind::ServerKill {
            5
        } else {
            50
        }));
    };
    let runtime_ok = status.is_some_and(|s| s.success());
    if status.is_none() {
        let _ = rt.0.kill();
    }
    let _ = rt.0.wait();
    // The runtime is gone: the server's watchdog damps; give it a few periods, then stop it.
    if !killed {
        std::thread::sleep(Duration::from_millis(300));
        server.terminate(Duration::from_secs(5));
    }
    let mut problems = Vec::new();
    let (rt_text, server_text) = (text_of(&runtime_out), text_of(&server_out));
    let panicked = rt_text.contains("panicked") || server_text.contains("panicked");
    if panicked {
        problems.push("a process panicked".to_string());
    }
    if !runtime_ok {
        problems.push(format!(
            "the runtime failed ({status:?}): {}",
            rt_text.lines().last().unwrap_or("")
        ));
    }
    if kind == Kind::ServerKill && !killed {
        problems.push(format!("the log never reached tick {fault_tick}: no kill"));
    }
    let recs = intact_records(&log);
    let visible_at = kind.visible_at(&recs);
    let damped = recs.iter().find_map(|r| match r.safety {
        Safety::Damping(reason) => Some((r.tick, reason)),
        _ => None,
    });
    let early_damping = match (damped, visible_at) {
        (Some((d, _)), Some(v)) => d < v,
        (Some(_), None) => true,
        _ => false,
    };
    let ticks_to_damping = match (damped, visible_at) {
        (Some((d, _)), Some(v)) if d >= v => Some(d - v),
        _ => None,
    };
    let caught = match (damped, ticks_to_damping) {
        (Some((_, reason)), Some(t)) => kind.expects(reason) && t <= kind.bound_ticks(),
        _ => false,
    };
    if !caught {
        problems.push(format!(
            "not caught: fault visible at {visible_at:?}, damping {damped:?}"
        ));
    }
    let (mut complete, mut replayed) = (false, false);
    match runtime::app::replay_report(&log, policy, None) {
        Ok(r) => {
            complete =
                matches!(r.end, LogEnd::Complete { records } if records == recs.len() as u64);
            replayed = complete && r.verified == recs.len() as u64;
            if !complete {
                problems.push(format!("log: {}", r.end));
            }
        }
        Err(e) => problems.push(format!("replay: {e:#}")),
    }
    let (server_watchdog, server_early_trips) = if killed {
        (None, 0)
    } else {
        let v: Option<serde_json::Value> = std::fs::read_to_string(&stats)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let g = v.as_ref().map(|v| &v["guard"]);
        let last = g.and_then(|g| g["last_command_period"].as_u64());
        let trip = g.and_then(|g| g["last_trip_period"].as_u64());
        let trips = g.and_then(|g| g["watchdog_trips"].as_u64()).unwrap_or(0);
        let after = match (last, trip) {
            (Some(l), Some(t)) if t > l => Some(t - l - 1),
            _ => None,
        };
        if after.is_none() {
            problems.push(format!(
                "the server's watchdog did not damp after the last command ({last:?}, trip {trip:?})"
            ));
        }
        let early = trips.saturating_sub(u64::from(after.is_some()));
        (Some(after), early)
    };
    Ok(Segment {
        index,
        kind,
        fault_tick,
        records: recs.len() as u64,
        visible_at,
        damped,
        caught,
        ticks_to_damping,
        early_damping,
        complete,
        replayed,
        panicked,
        runtime_ok,
        server_watchdog,
        server_early_trips,
        problems,
    })
}

/// One row of the table.
struct Row {
    name: String,
    injected: u64,
    caught: u64,
    max_ticks: Option<u64>,
    bound: u64,
}

/// Run the soak (module docs) for `minutes` of real time.
pub fn run(minutes: f64, seed: u64, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    let exe = std::env::current_exe().context("the runtime's own path")?;
    let policy = hold_policy(out)?;
    let link = format!("soak{}", std::process::id());
    let mut rng = SplitMix(seed);
    let budget = Duration::from_secs_f64(minutes * 60.0);
    let started = Instant::now();
    println!(
        "soak: {minutes} min of real time, seed {seed}, link `{link}`, into {}",
        out.display()
    );
    let mut segments: Vec<Segment> = Vec::new();
    let mut order: Vec<Kind> = Vec::new();
    while segments.len() < KINDS.len() || started.elapsed() < budget {
        if order.is_empty() {
            // A new round: every kind once, in a seeded order (Fisher–Yates).
            order = KINDS.to_vec();
            for i in (1..order.len()).rev() {
                order.swap(i, rng.below(i as u64 + 1) as usize);
            }
        }
        let kind = order.remove(0);
        let fault_tick = 45 + rng.below(46);
        let s = run_segment(&exe, out, &link, &policy, segments.len(), kind, fault_tick)?;
        let verdict = if s.problems.is_empty() {
            "ok".to_string()
        } else {
            s.problems.join("; ")
        };
        println!(
            "  segment {:3} {:14} fault tick {:3}: visible {:?}, damping {:?}: {verdict}",
            s.index,
            kind.slug(),
            fault_tick,
            s.visible_at,
            s.damped.map(|(t, r)| format!("{t} {r:?}")),
        );
        segments.push(s);
    }
    let mut rows: Vec<Row> = KINDS
        .iter()
        .map(|&k| {
            let of: Vec<&Segment> = segments.iter().filter(|s| s.kind == k).collect();
            Row {
                name: k.name().to_string(),
                injected: of.len() as u64,
                caught: of.iter().filter(|s| s.caught).count() as u64,
                max_ticks: of.iter().filter_map(|s| s.ticks_to_damping).max(),
                bound: k.bound_ticks(),
            }
        })
        .collect();
    let watched: Vec<&Option<u64>> = segments
        .iter()
        .filter_map(|s| s.server_watchdog.as_ref())
        .collect();
    rows.push(Row {
        name: "controller gone (robot-side command watchdog, periods)".to_string(),
        injected: watched.len() as u64,
        caught: watched.iter().filter(|w| w.is_some()).count() as u64,
        max_ticks: watched.iter().filter_map(|w| **w).max(),
        bound: WATCHDOG_BOUND_TICKS,
    });
    let mut table = String::from(
        "| fault | injected | caught | max ticks to damping | bound (ticks) |\n|---|---:|---:|---:|---:|\n",
    );
    let mut csv = String::from("fault,injected,caught,max_ticks_to_damping,bound_ticks\n");
    for r in &rows {
        let max = r.max_ticks.map_or("–".to_string(), |t| t.to_string());
        writeln!(
            table,
            "| {} | {} | {} | {} | {} |",
            r.name, r.injected, r.caught, max, r.bound
        )?;
        writeln!(
            csv,
            "{},{},{},{},{}",
            r.name.replace(',', ";"),
            r.injected,
            r.caught,
            r.max_ticks.map_or(String::new(), |t| t.to_string()),
            r.bound
        )?;
    }
    let mut seg_csv = String::from(
        "segment,fault,fault_tick,records,visible_at,damped_at,reason,ticks_to_damping,caught,early_damping,complete,replayed,panicked,runtime_ok,server_watchdog_periods,server_early_trips,problems\n",
    );
    for s in &segments {
        let opt = |x: Option<u64>| x.map_or(String::new(), |v| v.to_string());
        writeln!(
            seg_csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},\"{}\"",
            s.index,
            s.kind.slug(),
            s.fault_tick,
            s.records,
            opt(s.visible_at),
            opt(s.damped.map(|d| d.0)),
            s.damped.map_or(String::new(), |d| format!("{:?}", d.1)),
            opt(s.ticks_to_damping),
            s.caught,
            s.early_damping,
            s.complete,
            s.replayed,
            s.panicked,
            s.runtime_ok,
            s.server_watchdog
                .flatten()
                .map_or(String::new(), |v| v.to_string()),
            s.server_early_trips,
            s.problems.join("; ").replace('"', "'")
        )?;
    }
    std::fs::write(out.join("soak.csv"), &csv)?;
    std::fs::write(out.join("segments.csv"), &seg_csv)?;
    let n = segments.len();
    let ticks: u64 = segments.iter().map(|s| s.records).sum();
    let count = |f: &dyn Fn(&Segment) -> bool| segments.iter().filter(|s| f(s)).count();
    let replayed = count(&|s| s.replayed);
    let complete = count(&|s| s.complete);
    let panics = count(&|s| s.panicked);
    let early = count(&|s| s.early_damping);
    let early_trips: u64 = segments.iter().map(|s| s.server_early_trips).sum();
    println!();
    print!("{table}");
    println!();
    println!(
        "{n} segments, {ticks} ticks ({:.1} min of real time): logs complete {complete}/{n}, replayed bit-exactly {replayed}/{n}, panics {panics}, damping before the fault {early}, robot-side watchdog trips while commanded {early_trips}",
        started.elapsed().as_secs_f64() / 60.0
    );
    println!(
        "  csv: {}, {}",
        out.join("soak.csv").display(),
        out.join("segments.csv").display()
    );
    let failed: Vec<&Segment> = segments.iter().filter(|s| !s.problems.is_empty()).collect();
    if !failed.is_empty() {
        bail!(
            "soak: {} of {n} segments failed (first: segment {}: {})",
            failed.len(),
            failed[0].index,
            failed[0].problems.join("; ")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::frozen_onset;

    fn onset(states: &[Option<u64>]) -> Option<u64> {
        frozen_onset(states.iter().enumerate().map(|(i, s)| (i as u64, *s)))
    }

    #[test]
    fn the_frozen_fault_is_the_freeze_that_lasts_not_a_state_one_tick_late() {
        // Advancing throughout: never frozen; a missing state is not a freeze.
        assert_eq!(onset(&[Some(0), Some(1), None, Some(2), Some(3)]), None);
        // Frozen from record 3 to the end.
        assert_eq!(
            onset(&[Some(0), Some(1), Some(2), Some(2), Some(2)]),
            Some(3)
        );
        // The server a tick late at record 1 (a repeat, then advancing again), then the
        // injected freeze from record 5: the fault is the one at 5.
        let late_then_frozen = [
            Some(0),
            Some(0),
            Some(1),
            Some(2),
            Some(3),
            Some(3),
            None,
            Some(3),
        ];
        assert_eq!(onset(&late_then_frozen), Some(5));
        // A stale (older) state counts like a repeated one.
        assert_eq!(onset(&[Some(0), Some(5), Some(4), Some(4)]), Some(2));
    }
}
