//! The runtime and the sim server as two processes over iceoryx2, with policies exported from
//! seeded random weights (no trained policy exists yet): the same records as the in-process sim
//! backend (apart from the sim backend's task-layer reports, which the link does not carry),
//! damping within the watchdog bound when the server is killed, and a clean start
//! after a killed process left its shared-memory files behind.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use g1_model::task::Task;
use runtime::log::{DampingReason, Safety, TickRecord, decode_header, records};

const EXE: &str = env!("CARGO_BIN_EXE_runtime");

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tracc-shm-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("dir");
    d
}

fn policy(dir: &Path) -> PathBuf {
    let path = dir.join("p.onnx");
    common::random_policy(7, &path);
    path
}

fn server(link: &str, idle_s: &str) -> Child {
    Command::new(EXE)
        .args([
            "sim-server",
            "--task",
            "box-jump",
            "--link",
            link,
            "--idle-timeout",
            idle_s,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start sim-server")
}

/// `timeout_ms`: how long a lockstep read waits for the server (short where a dead server must
/// be noticed quickly, generous where a loaded 2-core machine must not miss a tick).
fn run(
    backend: &str,
    link: &str,
    policy: &Path,
    log: &Path,
    duration: &str,
    timeout_ms: &str,
) -> Command {
    let mut c = Command::new(EXE);
    c.args([
        "--backend",
        backend,
        "--link",
        link,
        "--task",
        "box-jump",
        "--tau",
        "0.5",
        "--duration",
        duration,
    ])
    .args(["--state-timeout-ms", timeout_ms, "--policy"])
    .arg(policy)
    .arg("--log")
    .arg(log)
    .env("RUST_BACKTRACE", "0");
    c
}

fn parsed(log: &Path) -> Vec<TickRecord> {
    let bytes = std::fs::read(log).expect("log");
    let (_, start) = decode_header(&bytes).expect("header");
    records(&bytes, start)
        .collect::<Result<_, _>>()
        .expect("records")
}

#[test]
fn two_processes_log_the_same_ticks_as_the_in_process_backend_random_weights() {
    let d = dir("same");
    let p = policy(&d);
    let link = format!("same_{}", std::process::id());
    let mut srv = server(&link, "10");
    let out = run("shm", &link, &p, &d.join("shm.log"), "2", "5000")
        .output()
        .expect("runtime shm");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = run("sim", &link, &p, &d.join("sim.log"), "2", "5000")
        .output()
        .expect("runtime sim");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The sim backend's task layer reports after every tick; shared memory carries no such
    // report. Everything else (states, observations, actions, commands) is bit-identical:
    // compare the re-encoded records with the reports taken out.
    let shm = parsed(&d.join("shm.log"));
    let sim = parsed(&d.join("sim.log"));
    assert_eq!(shm.len(), 60);
    assert!(shm.iter().all(|r| r.task.is_none()));
    assert!(sim.iter().all(|r| r.task.is_some()));
    let encoded = |recs: &[TickRecord]| -> Vec<Vec<u8>> {
        recs.iter()
            .map(|r| {
                let mut buf = [0u8; runtime::log::MAX_RECORD_BYTES];
                let r = TickRecord {
                    task: None,
                    ..r.clone()
                };
                let n = runtime::log::encode_record(&r, &mut buf).expect("encode");
                buf[..n].to_vec()
            })
            .collect()
    };
    assert!(
        encoded(&shm) == encoded(&sim),
        "records differ between shm and sim backends"
    );
    // `runtime eval`: the sim log from its task-layer reports, the shm log from its
    // observations alone (no fall record); both see the same run.
    let eval = |name: &str| {
        let bytes = std::fs::read(d.join(name)).expect("log");
        runtime::app::evaluate_log(&bytes, name, Task::BoxJump, None).expect("eval")
    };
    let (v_shm, v_sim) = (eval("shm.log"), eval("sim.log"));
    assert_eq!(v_sim.judged_from, runtime::app::Judged::TaskLayerReport);
    assert_eq!(v_shm.judged_from, runtime::app::Judged::Observations);
    assert_eq!(v_shm.task.fallen, None);
    assert_eq!(v_shm.task.success, v_sim.task.success);
    assert_eq!(v_shm.damping, v_sim.damping);
    let _ = srv.kill();
    let _ = srv.wait();
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn killing_the_server_puts_the_runtime_into_damping_within_the_watchdog_random_weights() {
    let d = dir("kill");
    let p = policy(&d);
    let link = format!("kill_{}", std::process::id());
    let log = d.join("run.log");
    let mut srv = server(&link, "10");
    let mut rt = run("shm", &link, &p, &log, "3", "20")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("runtime");
    // Kill the server (SIGKILL) once ~12 ticks are logged, before the untrained policy falls.
    let started = Instant::now();
    while std::fs::metadata(&log).map(|m| m.len()).unwrap_or(0) < 12 * 1600 {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "runtime made no progress"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    srv.kill().expect("kill server");
    let _ = srv.wait();
    let status = rt.wait().expect("runtime exits");
    assert!(status.success());
    let recs = parsed(&log);
    let first_missing = recs
        .iter()
        .position(|r| r.state.is_none())
        .expect("a tick without state after the kill");
    assert!(
        recs[..first_missing]
            .iter()
            .all(|r| r.safety == Safety::Running),
        "running until the kill"
    );
    let damped = recs
        .iter()
        .position(|r| r.safety != Safety::Running)
        .expect("damping");
    assert_eq!(
        recs[damped].safety,
        Safety::Damping(DampingReason::StaleState)
    );
    // Watchdog: 3 ticks without a fresh state are tolerated, the 4th damps.
    assert_eq!(
        damped,
        first_missing + 3,
        "damping {damped} vs first missing state {first_missing}"
    );
    assert!(
        recs[damped..]
            .iter()
            .all(|r| r.command.motors.iter().all(|m| m.kp == 0.0 && m.kd > 0.0))
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn stale_shared_memory_of_a_killed_process_does_not_block_the_next_start_random_weights() {
    let d = dir("stale");
    let p = policy(&d);
    let link = format!("stale_{}", std::process::id());
    // A server killed with SIGKILL right after it opened the link leaves its files behind.
    let mut first = server(&link, "10");
    std::thread::sleep(Duration::from_millis(300));
    first.kill().expect("kill");
    let _ = first.wait();
    let mut second = server(&link, "3");
    let out = run("shm", &link, &p, &d.join("run.log"), "1", "5000")
        .output()
        .expect("runtime");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recs = parsed(&d.join("run.log"));
    assert_eq!(recs.len(), 30);
    assert!(
        recs.iter().all(|r| r.state.is_some()),
        "every tick got a fresh state from the new server"
    );
    let _ = second.kill();
    let _ = second.wait();
    let _ = std::fs::remove_dir_all(&d);
}
