//! Nothing swallowed (issue 14): every fault of the runtime's links is counted, logged and
//! damped, an e-stop works on every backend, a log says whether it is complete, and no numeric
//! flag takes a value outside its range. The policy holds the default pose (zero weights, flat
//! task); real-time shared-memory runs hang the robot in the sim server's gantry.
//!
//! | item | test |
//! |---|---|
//! | 3a e-stop source (signal, keyboard) | `a_signal_or_the_key_estops_sim_and_shm_runs_and_their_logs_replay` |
//! | 3b a failed command write | `a_failed_command_write_damps_keeps_sending_damping_and_replays` |
//! | 3c a bad task block | `a_task_block_of_the_wrong_size_or_with_a_nan_damps_and_replays`, `an_empty_task_block_from_the_server_damps_in_process` |
//! | 3d non-finite commands at the servers | `non_finite_commands_are_damped_and_counted_by_the_shm_server`, `non_finite_commands_are_damped_and_counted_by_the_dds_sim` |
//! | 3e robot-side watchdog | `killing_the_runtime_damps_the_realtime_server_within_its_watchdog` |
//! | 4 log completeness | `a_log_says_whether_it_is_complete_cut_or_corrupt_and_its_prefix_replays` |
//! | 8 numeric flags | `out_of_range_numeric_flags_are_refused_naming_the_flag_and_no_log_is_written` |

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use g1_model::task::Task;
use hal::shm::{Serving, ShmHal, ShmRobot};
use hal::{Hal, HalError, LowCommand, LowState};
use runtime::app::{self, LinkRead, RobotLink, RunOptions, SimRobot, Start};
use runtime::log::{
    DampingReason, LogEnd, Safety, TaskReport, TickRecord, decode_header, link_fault, records,
};

mod common;
use common::hold_policy;

const EXE: &str = env!("CARGO_BIN_EXE_runtime");

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tracc-faults-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("dir");
    d
}

/// The intact records of a log and how it ends.
fn read_log(path: &Path) -> (Vec<TickRecord>, LogEnd) {
    let bytes = std::fs::read(path).expect("log");
    let (_, start) = decode_header(&bytes).expect("header");
    let mut it = records(&bytes, start);
    let recs = it.by_ref().map_while(Result::ok).collect();
    (recs, it.end())
}

fn intact(path: &Path) -> usize {
    let Ok(bytes) = std::fs::read(path) else {
        return 0;
    };
    let Ok((_, start)) = decode_header(&bytes) else {
        return 0;
    };
    records(&bytes, start).map_while(Result::ok).count()
}

/// Wait until `log` holds `n` records (the child still running).
fn wait_records(log: &Path, n: usize, child: &mut Child) {
    let until = Instant::now() + Duration::from_secs(60);
    while intact(log) < n {
        assert!(
            child.try_wait().expect("wait").is_none(),
            "exited before {n} records"
        );
        assert!(Instant::now() < until, "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: a signal to our own child.
    unsafe {
        libc::kill(child.id() as libc::pid_t, sig);
    }
}

fn wait_exit(child: &mut Child, what: &str) -> std::process::ExitStatus {
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return s;
        }
        assert!(Instant::now() < until, "{what} did not exit");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn runtime(args: &[&str]) -> Output {
    Command::new(EXE)
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("run runtime")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn replay(log: &Path, policy: &Path) -> Output {
    runtime(&[
        "replay",
        log.to_str().expect("utf-8"),
        "--policy",
        policy.to_str().expect("utf-8"),
    ])
}

fn run_cmd(backend: &str, policy: &Path, log: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(EXE);
    c.args(["--backend", backend, "--task", "flat", "--tau", "1000"])
        .arg("--policy")
        .arg(policy)
        .arg("--log")
        .arg(log)
        .args(extra)
        .env("RUST_BACKTRACE", "0");
    c
}

/// A real-time shm sim server in its gantry, its counters written at exit.
fn realtime_server(link: &str, stats: &Path) -> Child {
    Command::new(EXE)
        .args(["sim-server", "--task", "flat", "--link", link, "--realtime"])
        .args(["--idle-timeout", "120", "--gantry-until", "1000", "--stats"])
        .arg(stats)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sim-server")
}

/// The e-stop: from its first record on the controller damps with `EStop`, the run ends
/// [`app::ESTOP_TAIL_TICKS`] later with its trailer, and the log replays.
fn check_estop(log: &Path, policy: &Path, status: std::process::ExitStatus) {
    assert!(status.success(), "{status:?}");
    let (recs, end) = read_log(log);
    assert_eq!(
        end,
        LogEnd::Complete {
            records: recs.len() as u64
        }
    );
    let e = recs.iter().position(|r| r.estop).expect("an e-stop record");
    assert!(e >= 5, "e-stop at {e}");
    assert!(recs[..e].iter().all(|r| r.safety == Safety::Running));
    assert!(
        recs[e..]
            .iter()
            .all(|r| r.safety == Safety::Damping(DampingReason::EStop)
                && r.command.motors.iter().all(|m| m.kp == 0.0 && m.kd > 0.0))
    );
    assert_eq!(recs.len() as u64, e as u64 + 1 + app::ESTOP_TAIL_TICKS);
    let out = replay(log, policy);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("complete ("), "{stdout}");
}

#[test]
fn a_signal_or_the_key_estops_sim_and_shm_runs_and_their_logs_replay() {
    let d = dir("estop");
    let p = hold_policy(&d);
    // SIGINT to the in-process sim backend (paced at 30 Hz so that it is still running).
    let log = d.join("sim.log");
    let mut rt = run_cmd("sim", &p, &log, &["--duration", "20", "--realtime"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("runtime");
    wait_records(&log, 6, &mut rt);
    signal(&rt, libc::SIGINT);
    let status = wait_exit(&mut rt, "sim run");
    check_estop(&log, &p, status);
    let out = rt.wait_with_output().expect("output");
    let (stdout, stderr) = text(&out);
    assert!(stderr.contains("e-stop"), "{stderr}");
    assert!(
        stdout.contains("(EStop)") && stdout.contains("e-stop at tick"),
        "{stdout}"
    );

    // `q` on the terminal with `--keyboard`.
    let log = d.join("key.log");
    let mut rt = run_cmd(
        "sim",
        &p,
        &log,
        &["--duration", "20", "--realtime", "--keyboard"],
    )
    .stdin(Stdio::piped())
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .expect("runtime");
    wait_records(&log, 6, &mut rt);
    rt.stdin
        .as_mut()
        .expect("stdin")
        .write_all(b"q\n")
        .expect("key");
    let status = wait_exit(&mut rt, "keyboard run");
    check_estop(&log, &p, status);

    // SIGTERM to a real-time shm run against the sim server.
    let link = format!("estop_{}", std::process::id());
    let mut srv = realtime_server(&link, &d.join("srv.json"));
    let log = d.join("shm.log");
    let mut rt = run_cmd(
        "shm",
        &p,
        &log,
        &["--link", &link, "--duration", "20", "--realtime"],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .expect("runtime");
    wait_records(&log, 10, &mut rt);
    signal(&rt, libc::SIGTERM);
    let status = wait_exit(&mut rt, "shm run");
    check_estop(&log, &p, status);
    signal(&srv, libc::SIGTERM);
    assert!(wait_exit(&mut srv, "server").success());
    let _ = std::fs::remove_dir_all(&d);
}

/// The sim world with a link whose command writes fail on some ticks.
struct FailingWrites {
    robot: SimRobot,
    fail: std::ops::Range<u64>,
    writes: u64,
    attempts: Vec<LowCommand>,
}

impl RobotLink for FailingWrites {
    fn read(&mut self, state: &mut LowState, task_block: &mut [f32]) -> LinkRead {
        RobotLink::read(&mut self.robot, state, task_block)
    }

    fn write(&mut self, cmd: &LowCommand) -> Result<(), HalError> {
        self.attempts.push(*cmd);
        let k = self.writes;
        self.writes += 1;
        if self.fail.contains(&k) {
            return Err(HalError::Disconnected);
        }
        RobotLink::write(&mut self.robot, cmd)
    }

    fn report(&self) -> Option<TaskReport> {
        self.robot.report()
    }
}

#[test]
fn a_failed_command_write_damps_keeps_sending_damping_and_replays() {
    let d = dir("write");
    let p = hold_policy(&d);
    let log = d.join("run.log");
    let opts = RunOptions {
        tau_s: Some(1000.0),
        duration_s: Some(1.0),
        ..RunOptions::sim(Task::Flat, p.clone(), log.clone())
    };
    let mut link = FailingWrites {
        robot: SimRobot::new(
            &opts.scene,
            &g1_sim::RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING),
        )
        .expect("sim"),
        fail: 10..15,
        writes: 0,
        attempts: Vec::new(),
    };
    let s = app::run_on(&opts, &mut link, Start::Standing).expect("the run ends cleanly");
    assert_eq!(s.ticks, 30);
    assert_eq!(s.faults.command_failed, 5);
    assert_eq!(s.damping, Some((10, DampingReason::CommandFailed)));
    // Every tick tried to send; from the failure on, the damping command.
    assert_eq!(link.attempts.len(), 30);
    assert!(link.attempts[10].motors.iter().any(|m| m.kp > 0.0));
    let damping = |c: &LowCommand| c.motors.iter().all(|m| m.kp == 0.0 && m.kd == 8.0);
    assert!(link.attempts[11..].iter().all(damping));
    let (recs, end) = read_log(&log);
    assert_eq!(end, LogEnd::Complete { records: 30 });
    for (k, r) in recs.iter().enumerate() {
        let failed = (10..15).contains(&k);
        assert_eq!(
            r.link_faults & link_fault::COMMAND_FAILED != 0,
            failed,
            "tick {k}"
        );
        let want = if k < 10 {
            Safety::Running
        } else {
            Safety::Damping(DampingReason::CommandFailed)
        };
        assert_eq!(r.safety, want, "tick {k}");
    }
    assert_eq!(app::replay(&log, &p, None).expect("replay"), 30);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_task_block_of_the_wrong_size_or_with_a_nan_damps_and_replays() {
    let d = dir("block");
    let p = hold_policy(&d);
    // Period 10: the block's len is wrong; period 11: a NaN in it (the injection alternates).
    for (i, period) in [10u64, 11].into_iter().enumerate() {
        let link = format!("block_{}_{i}", std::process::id());
        let mut srv = Command::new(EXE)
            .args(["sim-server", "--task", "flat", "--link", &link])
            .args([
                "--idle-timeout",
                "10",
                "--inject",
                &format!("task-block@{period}"),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("sim-server");
        let log = d.join(format!("run{i}.log"));
        let out = run_cmd(
            "shm",
            &p,
            &log,
            &[
                "--link",
                &link,
                "--duration",
                "1",
                "--state-timeout-ms",
                "5000",
            ],
        )
        .output()
        .expect("runtime");
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{stderr}");
        assert!(stderr.contains("task block"), "{stderr}");
        assert!(stdout.contains("(TaskObservation)"), "{stdout}");
        let (recs, end) = read_log(&log);
        assert_eq!(end, LogEnd::Complete { records: 30 });
        let bad = recs
            .iter()
            .position(|r| r.link_faults & link_fault::TASK_BLOCK != 0)
            .expect("a task-block fault");
        assert_eq!(recs[bad].state.map(|s| s.tick), Some(period));
        assert!(recs[..bad].iter().all(|r| r.safety == Safety::Running));
        assert!(
            recs[bad..]
                .iter()
                .all(|r| r.safety == Safety::Damping(DampingReason::TaskObservation))
        );
        let out = replay(&log, &p);
        assert!(out.status.success(), "{}", text(&out).1);
        let _ = srv.kill();
        let _ = srv.wait();
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// The sim server's task block when its task layer fails: none (`len` 0).
struct NoBlock;

impl Serving<hal::sim::SimHal> for NoBlock {
    fn task_block(&mut self, _: &hal::sim::SimHal, _: &mut [f32; 16]) -> u32 {
        0
    }
}

#[test]
fn an_empty_task_block_from_the_server_damps_in_process() {
    let d = dir("empty");
    let p = hold_policy(&d);
    let link = format!("empty_{}", std::process::id());
    let server_link = link.clone();
    let server = std::thread::spawn(move || {
        let mut sim = hal::sim::SimHal::new(&g1_model::mjcf::Scene::Flat).expect("sim");
        let mut end = ShmRobot::open(&server_link, Duration::from_secs(10)).expect("robot end");
        hal::shm::serve_lockstep_with(
            &mut sim,
            &mut end,
            &mut NoBlock,
            Duration::from_secs(2),
            u64::MAX,
            8.0,
        )
        .expect("serve")
    });
    let log = d.join("run.log");
    let opts = RunOptions {
        backend: app::BackendOptions::Shm {
            link: link.clone(),
            state_timeout: Some(Duration::from_secs(5)),
        },
        tau_s: Some(1000.0),
        duration_s: Some(0.5),
        ..RunOptions::sim(Task::Flat, p.clone(), log.clone())
    };
    let mut hal = ShmHal::open(&link, Duration::from_secs(10))
        .expect("controller end")
        .lockstep(Duration::from_secs(5));
    let s = app::run_on(&opts, &mut hal, Start::Backend).expect("run");
    assert_eq!(s.damping, Some((0, DampingReason::TaskObservation)));
    assert_eq!(s.faults.task_block, 15);
    drop(hal);
    let served = server.join().expect("server");
    assert_eq!(served.periods, 15);
    let (recs, _) = read_log(&log);
    assert!(
        recs.iter()
            .all(|r| r.link_faults & link_fault::TASK_BLOCK != 0 && r.obs.is_empty())
    );
    assert_eq!(app::replay(&log, &p, None).expect("replay"), 15);
    let _ = std::fs::remove_dir_all(&d);
}

/// A command with kp everywhere (not the damping command).
fn active(tick: u64) -> LowCommand {
    let mut c = LowCommand::damping(tick, 2.0);
    for m in &mut c.motors {
        m.kp = 40.0;
    }
    c
}

#[test]
fn non_finite_commands_are_damped_and_counted_by_the_shm_server() {
    let d = dir("nancmd");
    let link = format!("nancmd_{}", std::process::id());
    let stats = d.join("stats.json");
    let mut srv = Command::new(EXE)
        .args(["sim-server", "--task", "flat", "--link", &link])
        .args(["--idle-timeout", "10", "--stats"])
        .arg(&stats)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sim-server");
    let mut hal = ShmHal::open(&link, Duration::from_secs(10))
        .expect("controller end")
        .lockstep(Duration::from_secs(5));
    let mut state = LowState::default();
    let mut ticks = Vec::new();
    for k in 0..12u64 {
        Hal::read(&mut hal, &mut state).expect("a fresh state every period");
        ticks.push(state.tick);
        let mut c = active(state.tick);
        match k {
            4 => c.motors[2].q_target_rad = f32::NAN,
            5 => c.motors[7].kd = f32::INFINITY,
            _ => {}
        }
        if c.is_finite() {
            Hal::write(&mut hal, &c).expect("write");
        } else {
            assert_eq!(
                Hal::write(&mut hal, &c),
                Err(HalError::InvalidCommand),
                "refused here"
            );
            hal.publish_unchecked(&c);
        }
    }
    // The world advanced every period (a refused command does not freeze it: it damps).
    assert_eq!(ticks, (0..12).collect::<Vec<_>>());
    drop(hal);
    signal(&srv, libc::SIGTERM);
    let status = wait_exit(&mut srv, "server");
    assert!(status.success());
    let out = srv.wait_with_output().expect("output");
    let (stdout, stderr) = text(&out);
    assert!(stdout.contains("2 non-finite refused (damped)"), "{stdout}");
    assert_eq!(stderr.matches("NaN or infinity").count(), 2, "{stderr}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats")).expect("json");
    assert_eq!(v["guard"]["non_finite"], 2, "{v}");
    assert_eq!(v["guard"]["applied"], 10, "{v}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn non_finite_commands_are_damped_and_counted_by_the_dds_sim() {
    let d = dir("ddsnan");
    let stats = d.join("stats.json");
    let mut sim = common::dds_sim(
        &["--duration", "6", "--gantry-until", "100"],
        &stats,
        Stdio::piped(),
    );
    let ip = hal::dds::interface_ipv4("lo").expect("lo");
    let mut dds = hal::dds::DdsHal::open(ip, Duration::from_millis(300))
        .expect("dds")
        .lockstep(Duration::from_secs(5));
    let mut state = LowState::default();
    dds.read(&mut state).expect("a state from the DDS sim");
    let mut bad = active(state.tick);
    bad.motors[0].tau_ff_nm = f32::NAN;
    // Reliable writer, but the sim's reader may still be discovering it: send for a while.
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        let _ = dds.read(&mut state);
        dds.publish_unchecked(&bad).expect("sent");
        std::thread::sleep(Duration::from_millis(30));
    }
    drop(dds);
    assert!(wait_exit(&mut sim, "dds sim").success());
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats")).expect("json");
    let n = v["commands_non_finite"].as_u64().expect("counted");
    assert!(n >= 1, "{v}");
    assert_eq!(v["commands_applied"], 0, "{v}");
    assert_eq!(v["last_command_damping"], true, "{v}");
    let err = sim.wait_with_output().expect("output");
    assert!(String::from_utf8_lossy(&err.stderr).contains("NaN or infinity"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn killing_the_runtime_damps_the_realtime_server_within_its_watchdog() {
    let d = dir("gone");
    let p = hold_policy(&d);
    let link = format!("gone_{}", std::process::id());
    let stats = d.join("stats.json");
    let mut srv = realtime_server(&link, &stats);
    let log = d.join("run.log");
    let mut rt = run_cmd(
        "shm",
        &p,
        &log,
        &["--link", &link, "--duration", "60", "--realtime"],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .expect("runtime");
    wait_records(&log, 30, &mut rt);
    rt.kill().expect("SIGKILL the runtime");
    let _ = rt.wait();
    // A few periods for the watchdog (its bound is 3), then stop the server.
    std::thread::sleep(Duration::from_millis(500));
    signal(&srv, libc::SIGTERM);
    assert!(wait_exit(&mut srv, "server").success());
    let out = srv.wait_with_output().expect("output");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no command for 4 periods: damping"),
        "{stderr}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats")).expect("json");
    let g = &v["guard"];
    let last = g["last_command_period"].as_u64().expect("commands came");
    let trip = g["last_trip_period"]
        .as_u64()
        .expect("the watchdog tripped");
    assert!(trip > last, "{v}");
    // Periods 1, 2, 3 after the last command repeat it; the 4th damps.
    assert_eq!(trip - last - 1, 3, "{v}");
    assert_eq!(v["command_watchdog_periods"], 3);
    assert_eq!(v["damping_kd"], 8.0);
    assert!(
        g["watchdog_damped_periods"].as_u64().unwrap_or(0) >= 5,
        "{v}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// Byte offset of record `k`.
fn offset_of(bytes: &[u8], k: usize) -> usize {
    let (_, mut at) = decode_header(bytes).expect("header");
    for _ in 0..k {
        let n = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
        at += 8 + n as usize;
    }
    at
}

#[test]
fn a_log_says_whether_it_is_complete_cut_or_corrupt_and_its_prefix_replays() {
    let d = dir("cut");
    let p = hold_policy(&d);
    let log = d.join("run.log");
    let out = run_cmd("sim", &p, &log, &["--duration", "1"])
        .output()
        .expect("run");
    assert!(out.status.success(), "{}", text(&out).1);
    let path = |l: &Path| l.to_str().expect("utf-8").to_string();
    let eval = |l: &Path| runtime(&["eval", &path(l)]);
    // Complete.
    let (stdout, stderr) = text(&replay(&log, &p));
    assert!(
        stdout.contains("30 ticks")
            && stdout.contains("log: complete (30 records, trailer verified)"),
        "{stdout}{stderr}"
    );
    let (stdout, _) = text(&eval(&log));
    assert!(stdout.contains("log: complete (30 records"), "{stdout}");
    // Cut exactly after record 20: the prefix replays bit for bit, the log is reported cut.
    let bytes = std::fs::read(&log).expect("log");
    let cut = d.join("cut.log");
    std::fs::write(&cut, &bytes[..offset_of(&bytes, 20)]).expect("write");
    let out = replay(&cut, &p);
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stdout.contains("20 ticks of") && stdout.contains("verified bit-identical"),
        "{stdout}"
    );
    assert!(
        stdout.contains("log is cut at record 20: no trailer"),
        "{stdout}"
    );
    assert!(stderr.contains("cut at record 20"), "{stderr}");
    let out = eval(&cut);
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stdout.contains("log: log is cut at record 20"), "{stdout}");
    assert!(
        stderr.contains("covers the 20 records before it only"),
        "{stderr}"
    );
    // A byte corrupted inside record 12: its checksum names it; the 12 before replay.
    let mut bad = bytes.clone();
    bad[offset_of(&bytes, 12) + 30] ^= 0x10;
    let corrupt = d.join("corrupt.log");
    std::fs::write(&corrupt, &bad).expect("write");
    let out = replay(&corrupt, &p);
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stdout.contains("12 ticks of"), "{stdout}");
    assert!(
        stderr.contains("record 12") && stderr.contains("fails its checksum"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn out_of_range_numeric_flags_are_refused_naming_the_flag_and_no_log_is_written() {
    let d = dir("flags");
    let p = hold_policy(&d);
    let log = d.join("never.log");
    let (p, l) = (p.to_str().expect("utf-8"), log.to_str().expect("utf-8"));
    let run = [
        "--backend",
        "sim",
        "--task",
        "flat",
        "--policy",
        p,
        "--log",
        l,
    ];
    let cases: &[(&[&str], &[&str], &str)] = &[
        (&run, &["--tau", "nan"], "--tau"),
        (&run, &["--tau", "inf"], "--tau"),
        (&run, &["--tau", "-1"], "--tau"),
        (&run, &["--duration", "nan"], "--duration"),
        (&run, &["--duration", "0"], "--duration"),
        (&run, &["--duration", "-2"], "--duration"),
        (&run, &["--duration", "inf"], "--duration"),
        (&run, &["--duration", "1e9"], "--duration"),
        (&run, &["--episode", "-1"], "--episode"),
        (&run, &["--episode", "1.5"], "--episode"),
        (&run, &["--reset-noise-rad", "nan"], "--reset-noise-rad"),
        (&run, &["--reset-noise-rad", "3"], "--reset-noise-rad"),
        (&run, &["--state-timeout-ms", "0"], "--state-timeout-ms"),
        (&run, &["--max-wait", "nan"], "--max-wait"),
        (
            &["sim-server"],
            &["--idle-timeout", "nan"],
            "--idle-timeout",
        ),
        (&["sim-server"], &["--idle-timeout", "-1"], "--idle-timeout"),
        (&["sim-server"], &["--duration", "inf"], "--duration"),
        (&["sim-server"], &["--gantry-until", "-1"], "--gantry-until"),
        (
            &["sim-server"],
            &["--mode-machine", "300"],
            "--mode-machine",
        ),
        (
            &["sim-server"],
            &["--corrupt-every", "-3"],
            "--corrupt-every",
        ),
        (
            &["sim-server"],
            &["--command-watchdog-periods", "0"],
            "--command-watchdog-periods",
        ),
        (&["bridge"], &["--discovery", "nan"], "--discovery"),
        (&["bridge"], &["--idle", "0"], "--idle"),
        (&["bench"], &["--seconds", "nan"], "--seconds"),
        (&["soak"], &["--minutes", "0"], "--minutes"),
        (&["soak"], &["--minutes", "nan"], "--minutes"),
        (&["soak"], &["--seed", "-1"], "--seed"),
    ];
    for (base, bad, flag) in cases {
        let args: Vec<&str> = base.iter().chain(bad.iter()).copied().collect();
        let out = runtime(&args);
        let (_, stderr) = text(&out);
        assert!(!out.status.success(), "{args:?} ran");
        // clap names the flag; the parser says why and the range.
        assert!(
            stderr.contains(&format!("for '{flag} <")),
            "{args:?}: {stderr}"
        );
        assert!(
            stderr.contains("out of range: ") || stderr.contains("is not a"),
            "{args:?}: {stderr}"
        );
        assert!(
            stderr.contains(" to ") || stderr.contains("≤"),
            "{args:?}: no range in {stderr}"
        );
        assert!(!log.exists(), "{args:?} wrote a log");
    }
    let _ = std::fs::remove_dir_all(&d);
}
