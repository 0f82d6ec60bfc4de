//! The deploy runtime against a simulated G1 that speaks the robot's DDS messages on loopback
//! (`runtime sim-server --transport dds`), as three processes: sim ⇄ DDS ⇄ `runtime bridge`
//! ⇄ iceoryx2 ⇄ `runtime --backend g1`. The policy holds the default pose (an exported policy
//! with zero weights: no trained policy is needed to test the plumbing and the safety rules);
//! it does not balance, so the simulated robot stays in its gantry (pelvis pinned, feet on
//! the floor) as a first power-on on a real one would.
//!
//! All scenarios share DDS domain 0 on `lo`, so they run one after another (one lock), and no
//! other test of this workspace uses DDS.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use runtime::log::{DampingReason, Safety, TickRecord, decode_header_versioned, records};

mod common;
use common::hold_policy;

const EXE: &str = env!("CARGO_BIN_EXE_runtime");
static DOMAIN_0: Mutex<()> = Mutex::new(());

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tracc-dds-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("dir");
    d
}

fn sim(args: &[&str], stats: &Path) -> Child {
    common::dds_sim(args, stats, Stdio::inherit())
}

fn deploy(policy: &Path, log: &Path, duration_s: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(EXE);
    c.args([
        "--backend",
        "g1",
        "--network-interface",
        "lo",
        "--task",
        "flat",
        "--policy",
    ])
    .arg(policy)
    // τ past the run: the standing reference is followed throughout.
    .args([
        "--tau",
        "1000",
        "--duration",
        duration_s,
        "--max-wait",
        "20",
        "--log",
    ])
    .arg(log)
    .args(extra);
    c
}

fn read_log(path: &Path) -> Vec<TickRecord> {
    let bytes = std::fs::read(path).expect("log");
    let (meta, start, version) = decode_header_versioned(&bytes).expect("header");
    assert_eq!(meta.backend.as_str(), "g1");
    assert_eq!(version, runtime::log::FORMAT_VERSION);
    records(&bytes, start)
        .collect::<Result<_, _>>()
        .expect("records")
}

fn stats(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).expect("stats");
    serde_json::from_str(&text).expect("stats json")
}

fn finish(mut c: Child, within: Duration) {
    let until = Instant::now() + within;
    while Instant::now() < until {
        if let Ok(Some(_)) = c.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = c.kill();
    let _ = c.wait();
}

fn first(recs: &[TickRecord], f: impl Fn(&TickRecord) -> bool) -> Option<u64> {
    recs.iter().find(|r| f(r)).map(|r| r.tick)
}

fn output(c: &mut Command) -> Output {
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .expect("run")
}

#[test]
fn the_runtime_drives_the_dds_g1_for_60_s_and_damps_when_it_dies() {
    let _domain = DOMAIN_0.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("drive");
    let policy = hold_policy(&d);
    let (log, st) = (d.join("run.log"), d.join("sim.json"));
    // The robot hangs in its gantry throughout (the zero-action policy holds the default pose
    // but does not balance: free standing needs a trained policy); Start at 1 s, A at 4 s on
    // the operator's clock; a unit that reports mode_machine 6; every 7th state with a
    // corrupted CRC.
    let mut robot = sim(
        &[
            "--duration",
            "120",
            "--mode-machine",
            "6",
            "--gantry-until",
            "1000",
            "--remote",
            "1:start,4:a",
            "--corrupt-every",
            "7",
        ],
        &st,
    );
    let mut rt = deploy(&policy, &log, "100", &[])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the runtime");
    // A second commander on the same robot is refused while the first runs.
    std::thread::sleep(Duration::from_secs(8));
    let second = output(Command::new(EXE).args([
        "bridge",
        "--network-interface",
        "lo",
        "--link",
        "intruder",
    ]));
    assert!(!second.status.success(), "a second bridge started");
    let why = String::from_utf8_lossy(&second.stderr);
    assert!(why.contains("publisher(s) of rt/lowcmd"), "{why}");
    // 60 s of policy after enable (enable comes 4 s after the runtime's first command, itself
    // a few seconds after its start on a cold machine), then the robot dies.
    std::thread::sleep(Duration::from_secs(66));
    let _ = robot.kill();
    let _ = robot.wait();
    let killed = Instant::now();
    finish_runtime(&mut rt, Duration::from_secs(20));
    assert!(killed.elapsed() < Duration::from_secs(20));
    let recs = read_log(&log);
    let s = stats(&st);

    // The start-up sequence, in order: zero torque, the 2.5 s ramp, hold, the policy.
    let ramp = first(&recs, |r| r.safety == Safety::Ramp).expect("a ramp");
    let hold = first(&recs, |r| r.safety == Safety::Hold).expect("a hold");
    let run = first(&recs, |r| r.safety == Safety::Running).expect("the policy ran");
    assert!(
        recs[..ramp as usize]
            .iter()
            .all(|r| r.safety == Safety::Passive)
    );
    assert!(
        recs[..ramp as usize].iter().all(|r| r
            .command
            .motors
            .iter()
            .all(|m| m.kp == 0.0 && m.kd == 0.0)),
        "zero torque until Start"
    );
    assert_eq!(hold - ramp, 75, "the ramp lasts 2.5 s at 30 Hz");
    assert!(run > hold);
    // It ran at least 60 s, with the base estimated and standing.
    let damp = first(&recs, |r| matches!(r.safety, Safety::Damping(_))).expect("damping");
    assert!(damp - run >= 60 * 30, "policy ran {} ticks", damp - run);
    let policy_recs = &recs[run as usize..damp as usize];
    assert!(policy_recs.iter().all(|r| r.safety == Safety::Running));
    for r in policy_recs.iter().filter_map(|r| r.state.as_ref()) {
        assert_eq!(r.base.valid, 1);
        assert!(r.base.pelvis_in_world_m[2] > 0.5, "fell: {:?}", r.base);
    }
    // Killing the robot damps within the watchdog bound: at most 3 ticks without a fresh
    // state are tolerated, the 4th damps.
    assert_eq!(
        recs[damp as usize].safety,
        Safety::Damping(DampingReason::StaleState)
    );
    let last_fresh = recs[..damp as usize]
        .iter()
        .rev()
        .find(|r| r.state.is_some())
        .expect("states")
        .tick;
    assert!(
        damp - last_fresh <= 4,
        "damped {} ticks after the last state",
        damp - last_fresh
    );
    // No corrupted state reached the controller; states did come in every few ticks.
    assert!(s["states_corrupted"].as_u64().unwrap_or(0) > 250);
    assert!(
        recs.iter()
            .filter_map(|r| r.state.as_ref())
            .all(|st| st.motors[0].q_rad != 123.0),
        "a corrupted state reached the controller"
    );
    // Every command carried the state's mode_machine: the robot ignored none.
    assert_eq!(s["mode_machine"], 6);
    assert_eq!(s["commands_wrong_mode_machine"], 0);
    assert!(
        s["commands_applied"].as_u64().unwrap_or(0) > 60 * 30,
        "commands applied: {}",
        s["commands_applied"]
    );
    assert!(
        recs.iter()
            .filter_map(|r| r.state.as_ref())
            .all(|st| st.robot.mode_machine == 6 && st.robot.reported == 1)
    );
    // The deploy log replays bit for bit.
    let replay = output(
        Command::new(EXE)
            .arg("replay")
            .arg(&log)
            .arg("--policy")
            .arg(&policy),
    );
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
}

fn finish_runtime(rt: &mut Child, within: Duration) {
    let until = Instant::now() + within;
    while Instant::now() < until {
        if let Ok(Some(status)) = rt.try_wait() {
            assert!(status.success(), "the runtime failed: {status}");
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = rt.kill();
    panic!("the runtime did not stop within {within:?} of the robot's death");
}

/// Each remote or robot-side trigger over the wire: the remote's e-stop, an overheating
/// winding and casing, a robot that goes silent; each damps with its reason and the robot
/// then receives the damping command.
#[test]
fn remote_estop_and_overheating_damp_over_dds() {
    let _domain = DOMAIN_0.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("triggers");
    let policy = hold_policy(&d);
    let cases: [(&str, &str, DampingReason); 3] = [
        ("1:start,4:a,6:select", "", DampingReason::RemoteEStop),
        (
            "1:start,4:a",
            "6:winding=7=130",
            DampingReason::WindingTemperature(7),
        ),
        (
            "1:start,4:a",
            "6:casing=9=90",
            DampingReason::CasingTemperature(9),
        ),
    ];
    for (i, (remote, fault, reason)) in cases.into_iter().enumerate() {
        // Four processes share the machine (sim, bridge, runtime, this test); on a loaded
        // 2-core machine one of them can be starved for more than the state watchdog's 100 ms,
        // and the runtime then rightly damps for a stale state before the trigger. That is the
        // machine, not the rule under test: such an attempt (StaleState, before the trigger's
        // window) is run again, at most STARVED_RETRIES times; any other outcome is judged.
        const STARVED_RETRIES: usize = 2;
        let mut attempt = 0;
        loop {
            let (damp, run, got, s) = trigger_case(&d, &policy, i, attempt, remote, fault);
            if got == Safety::Damping(DampingReason::StaleState)
                && damp <= run + 40
                && reason != DampingReason::StaleState
                && attempt < STARVED_RETRIES
            {
                eprintln!(
                    "case {i} attempt {attempt}: stale state at tick {damp} before the trigger \
                     (policy from tick {run}): a starved process; run again"
                );
                attempt += 1;
                continue;
            }
            assert_eq!(got, Safety::Damping(reason), "case {i} attempt {attempt}");
            // The trigger fires at 6 s of the robot's clock, 2 s after enable (± the start-up).
            assert!(
                damp > run + 40 && damp < run + 80,
                "case {i}: damp {damp}, run {run}"
            );
            assert_eq!(s["last_command_damping"], true, "case {i}: {s}");
            break;
        }
    }
}

/// One run of [`remote_estop_and_overheating_damp_over_dds`]'s case `i`: the first damping
/// tick, the first policy tick, the first damping's safety and the robot's counters.
fn trigger_case(
    d: &Path,
    policy: &Path,
    i: usize,
    attempt: usize,
    remote: &str,
    fault: &str,
) -> (u64, u64, Safety, serde_json::Value) {
    let (log, st) = (
        d.join(format!("t{i}-{attempt}.log")),
        d.join(format!("t{i}-{attempt}.json")),
    );
    let mut args = vec![
        // Long enough that a slow start-up (a cold first run) never ends the robot before
        // the fault; the robot is stopped once the runtime is done.
        "--duration",
        "60",
        "--gantry-until",
        "1000",
        "--remote",
        remote,
    ];
    if !fault.is_empty() {
        args.extend(["--fault", fault]);
    }
    let robot = sim(&args, &st);
    let out = output(&mut deploy(policy, &log, "30", &[]));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The robot keeps receiving the damping command for 2 s more, then stops (its counters
    // are written every second).
    finish(robot, Duration::from_secs(2));
    let recs = read_log(&log);
    let damp = first(&recs, |r| matches!(r.safety, Safety::Damping(_))).expect("damping");
    let run = first(&recs, |r| r.safety == Safety::Running).expect("the policy ran");
    (damp, run, recs[damp as usize].safety, stats(&st))
}

/// The policy file says what it observes; a g1 backend without its estimator cannot supply the
/// pelvis position and velocity and refuses before touching the robot.
#[test]
fn a_policy_whose_needs_the_backend_cannot_meet_is_refused() {
    let d = dir("needs");
    let policy = hold_policy(&d);
    let out = output(&mut deploy(
        &policy,
        &d.join("x.log"),
        "1",
        &["--no-estimator", "--no-bridge", "--link", "nobody"],
    ));
    assert!(!out.status.success());
    let why = String::from_utf8_lossy(&out.stderr);
    assert!(
        why.contains("pelvis_in_world_m") && why.contains("tracc.needs"),
        "{why}"
    );
    assert!(
        !d.join("x.log").exists(),
        "nothing written before the refusal"
    );
}
