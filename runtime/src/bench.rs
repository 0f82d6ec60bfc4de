//! `runtime bench`: what the controller costs per tick, what the shared-memory link costs per
//! round trip, and how steady a 30 Hz loop is on this machine — all in one run.
//!
//! - Tick compute: `Controller::tick` alone (observation + ONNX inference + command), on states
//!   from the in-process simulator, policy exported from seeded random weights (paper-size
//!   network, box-jump task).
//! - Round trip: a robot thread publishes a state slot, the controller thread answers with a
//!   command slot, both over iceoryx2 blackboards, both spinning (a benchmark may use both cores).
//!   The peer is an unbuffered `std::sync::mpsc` channel pair between the same two threads.
//! - DDS: the same exchange as the robot's messages over rustdds on loopback (the deploy
//!   transport between the robot and the bridge process), measured at the robot and at the
//!   bridge's endpoint.
//! - Jitter: the whole loop (read, tick, write to the simulator) paced at 30 Hz with absolute
//!   deadlines and `thread::sleep`, for `seconds`; the period error of every tick.

use std::time::{Duration, Instant};

use anyhow::Result;
use g1_model::mjcf::{Scene, Task};
use hal::shm::{ShmHal, ShmRobot};
use hal::sim::SimHal;
use hal::{Hal, LowCommand, LowState, TaskState};
use policy_export::{Checkpoint, OnnxPolicy, PolicyConfig, SessionOptions, onnx};
use runtime::controller::{Controller, ControllerConfig};
use runtime::log::{Safety, TickRecord};
use task::TaskTracker;

fn stats_us(mut ns: Vec<u64>) -> (f64, f64, f64) {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
    (at(0.5), at(0.99), at(1.0))
}

struct Rig {
    hal: SimHal<TaskTracker>,
    ctl: Controller,
    policy: OnnxPolicy,
    state: LowState,
    rec: TickRecord,
    block: [f32; 16],
    start: g1_sim::RobotState,
}

impl Rig {
    fn new() -> Result<Rig> {
        let task = Task::BoxJump;
        let bytes = onnx::export(&Checkpoint::random(PolicyConfig::paper(task), 9, 0.05))?;
        let policy = OnnxPolicy::from_bytes(&bytes, "bench.onnx", SessionOptions::default())?;
        let scene = Scene::default_for(task);
        let hal = SimHal::new(&scene)?;
        let mut tracker = TaskTracker::new(&scene, hal.world().data().model(), None)?;
        tracker.reset(hal.world())?;
        let hal = hal.with_observer(tracker);
        let start = hal.world().state();
        Ok(Rig {
            hal,
            ctl: Controller::new(ControllerConfig::new(task, 1.0)),
            policy,
            state: LowState::default(),
            rec: TickRecord::default(),
            block: [0.0; 16],
            start,
        })
    }

    /// One tick; returns the nanoseconds spent in `Controller::tick`.
    fn tick(&mut self) -> Result<u64> {
        let fresh = self.hal.read(&mut self.state).is_ok();
        let dim = self.ctl.layout().task_dim();
        self.hal.observer().write_block(&mut self.block[..dim])?;
        let t = Instant::now();
        self.ctl.tick(
            fresh.then_some(&self.state),
            &self.block[..dim],
            false,
            &mut self.policy,
            &mut self.rec,
        );
        let ns = t.elapsed().as_nanos() as u64;
        self.hal
            .write(&self.rec.command)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if self.rec.safety != Safety::Running {
            // The untrained policy falls: start a new episode so the policy keeps running.
            self.hal.world_mut().reset(&self.start)?;
            let (tracker, world) = self.hal.observer_and_world();
            tracker.reset(world)?;
            self.ctl = Controller::new(ControllerConfig::new(Task::BoxJump, 1.0));
        }
        Ok(ns)
    }
}

fn round_trips(n: usize) -> Result<(Vec<u64>, Vec<u64>)> {
    let link = format!("bench_{}", std::process::id());
    let robot_link = link.clone();
    let robot = std::thread::spawn(move || -> Result<Vec<u64>> {
        let mut end = ShmRobot::open(&robot_link, Duration::from_secs(10))?;
        let mut rtt = Vec::with_capacity(n);
        let mut state = LowState::default();
        for k in 0..n as u64 + 100 {
            state.tick = k;
            let t = Instant::now();
            end.publish(&state, &TaskState::default());
            loop {
                if let Some(c) = end.newest_command()
                    && c.tick == k
                {
                    break;
                }
                std::hint::spin_loop();
            }
            if k >= 100 {
                rtt.push(t.elapsed().as_nanos() as u64);
            }
        }
        Ok(rtt)
    });
    let mut ctl = ShmHal::open(&link, Duration::from_secs(10))?;
    let mut state = LowState::default();
    let mut answered = 0;
    while answered < n + 100 {
        if ctl.read(&mut state).is_ok() {
            ctl.write(&LowCommand {
                tick: state.tick,
                ..LowCommand::damping(state.tick, 8.0)
            })
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            answered += 1;
        } else {
            std::hint::spin_loop();
        }
    }
    let shm = robot
        .join()
        .map_err(|_| anyhow::anyhow!("robot thread panicked"))??;

    // Peer: the same exchange over std channels.
    let (to_ctl, from_robot) = std::sync::mpsc::sync_channel::<LowState>(1);
    let (to_robot, from_ctl) = std::sync::mpsc::sync_channel::<LowCommand>(1);
    let echo = std::thread::spawn(move || {
        while let Ok(s) = from_robot.recv() {
            if to_robot.send(LowCommand::damping(s.tick, 8.0)).is_err() {
                break;
            }
        }
    });
    let mut chan = Vec::with_capacity(n);
    let mut state = LowState::default();
    for k in 0..n as u64 + 100 {
        state.tick = k;
        let t = Instant::now();
        to_ctl.send(state)?;
        from_ctl.recv()?;
        if k >= 100 {
            chan.push(t.elapsed().as_nanos() as u64);
        }
    }
    drop(to_ctl);
    let _ = echo.join();
    Ok((shm, chan))
}

/// DDS on loopback, the deploy transport: a robot thread publishes `LowState_` (rustdds,
/// best effort) and waits for the `LowCmd_` that answers it (reliable, keep-last 1); the
/// controller thread is the bridge's DDS endpoint ([`hal::dds::DdsHal`]: decode, CRC, then
/// encode, CRC, send a damping command). Returns the robot-side round trips and, on the
/// controller side, state received → command sent. A state lost on the way (best effort) is
/// republished after 50 ms and that exchange is not counted.
fn dds_round_trips(n: usize) -> Result<(Vec<u64>, Vec<u64>, u64)> {
    use hal::dds::{DdsHal, RobotSide};
    use hal::unitree::LowStateMsg;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let lo = std::net::Ipv4Addr::LOCALHOST;
    let done = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&done);
    let ctl = std::thread::spawn(move || -> Result<Vec<u64>> {
        let mut hal = DdsHal::open(lo, Duration::from_millis(200))
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .lockstep(Duration::from_millis(20));
        let mut state = LowState::default();
        let mut spans = Vec::with_capacity(n + 100);
        while !flag.load(Ordering::Relaxed) {
            if hal.read(&mut state).is_ok() {
                let t = Instant::now();
                hal.write(&LowCommand::damping(state.tick, 8.0))
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                spans.push(t.elapsed().as_nanos() as u64);
            }
        }
        Ok(spans)
    });
    let mut robot = RobotSide::open(lo).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut rtt = Vec::with_capacity(n);
    let mut lost = 0u64;
    let mut k: u32 = 0;
    // Discovery, then warm-up exchanges.
    let started = Instant::now();
    while rtt.len() < n + 100 && started.elapsed() < Duration::from_secs(120) {
        k += 1;
        let mut state = LowState::default();
        state.imu.quat_wxyz = [1.0, 0.0, 0.0, 0.0];
        let msg = LowStateMsg::from_state(&state, 5, k, 0);
        let t = Instant::now();
        robot
            .publish_state(&msg)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let answered = loop {
            if !robot.commands().is_empty() {
                break true;
            }
            if t.elapsed() > Duration::from_millis(50) {
                break false;
            }
            std::hint::spin_loop();
        };
        if answered {
            rtt.push(t.elapsed().as_nanos() as u64);
        } else if !rtt.is_empty() {
            lost += 1;
        }
    }
    done.store(true, Ordering::Relaxed);
    let mut spans = ctl
        .join()
        .map_err(|_| anyhow::anyhow!("controller thread panicked"))??;
    if rtt.len() <= 100 {
        anyhow::bail!("DDS on loopback: no exchange completed (discovery failed?)");
    }
    let rtt = rtt.split_off(100);
    let spans = spans.split_off(spans.len().min(100));
    Ok((rtt, spans, lost))
}

/// Run the benchmark and print the tables.
pub fn run(seconds: f64) -> Result<()> {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_default();
    println!(
        "tracc runtime benchmark on {cpu}, box-jump policy (paper-size network, seeded random weights)\n"
    );

    let mut rig = Rig::new()?;
    for _ in 0..100 {
        rig.tick()?;
    }
    let compute: Vec<u64> = (0..3000).map(|_| rig.tick()).collect::<Result<_>>()?;
    let (c50, c99, cmax) = stats_us(compute);

    let (shm, chan) = round_trips(10_000)?;
    let (s50, s99, smax) = stats_us(shm);
    let (m50, m99, mmax) = stats_us(chan);
    let (dds, dds_ctl, dds_lost) = dds_round_trips(2_000)?;
    let dds_n = dds.len();
    let (d50, d99, dmax) = stats_us(dds);
    let (e50, e99, emax) = stats_us(dds_ctl);

    // 30 Hz loop with absolute deadlines.
    let period = Duration::from_secs_f64(g1_model::CONTROL_DT_S);
    let ticks = (seconds / g1_model::CONTROL_DT_S).round() as u64;
    let start = Instant::now();
    let mut last = start;
    let mut errors = Vec::with_capacity(ticks as usize);
    let mut periods = Vec::with_capacity(ticks as usize);
    for k in 1..=ticks {
        rig.tick()?;
        let deadline = start + period.mul_f64(k as f64);
        if let Some(sleep) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(sleep);
        }
        let now = Instant::now();
        errors.push(now.duration_since(deadline).as_nanos() as u64);
        periods.push(now.duration_since(last).as_nanos() as u64);
        last = now;
    }
    let (j50, j99, jmax) = stats_us(errors);
    let (p50, p99, pmax) = stats_us(periods.clone());
    let pmin = periods.iter().copied().min().unwrap_or(0) as f64 / 1e3;

    println!("| measurement | p50 µs | p99 µs | max µs |");
    println!("|---|---:|---:|---:|");
    println!(
        "| tick compute (observation + inference + command), 3,000 ticks | {c50:.1} | {c99:.1} | {cmax:.1} |"
    );
    println!(
        "| iceoryx2 blackboard state→command round trip, 10,000 | {s50:.2} | {s99:.2} | {smax:.1} |"
    );
    println!(
        "| std::sync::mpsc channel round trip (peer), 10,000 | {m50:.2} | {m99:.2} | {mmax:.1} |"
    );
    println!(
        "| DDS loopback LowState_→LowCmd_ round trip (rustdds, CRC both ways), {dds_n} ({dds_lost} states lost) | {d50:.1} | {d99:.1} | {dmax:.1} |"
    );
    println!(
        "| DDS bridge endpoint: state received → command sent (encode, CRC, write) | {e50:.1} | {e99:.1} | {emax:.1} |"
    );
    println!(
        "| 30 Hz loop: wake-up lateness vs deadline, {ticks} ticks ({seconds} s) | {j50:.1} | {j99:.1} | {jmax:.1} |"
    );
    println!(
        "| 30 Hz loop: period (target 33,333.3), min {pmin:.1} | {p50:.1} | {p99:.1} | {pmax:.1} |"
    );
    Ok(())
}
