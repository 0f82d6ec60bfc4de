//! The controller on the in-process MuJoCo backend and on the shared-memory backend, with an
//! ONNX policy exported from freshly initialised weights (no trained policy exists yet): no Rust
//! heap allocation in steady state, byte-identical logs for identical runs, and damping on an
//! injected NaN.
//!
//! The allocation counter is process-wide, so every test of this binary holds [`SERIAL`] for
//! its whole run (no test's reset or set-up can fall inside another's counting window), and
//! only allocations on threads that asked to be counted (the control loop, the in-process robot
//! end) count, not the test harness's own. A policy that allocates once inside the tick is
//! caught, which shows the counter can fail.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use g1_model::mjcf::{Scene, Task};
use hal::sim::SimHal;
use hal::{Hal, LowState};
use policy_export::{OnnxPolicy, PolicyConfig, SessionOptions, onnx};
use runtime::controller::{Controller, ControllerConfig, Policy, PolicyFault};
use runtime::log::{DampingReason, LogMeta, LogWriter, Safety, TickRecord, decode_header, records};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);
/// Held by every test of this binary for its whole run.
static SERIAL: Mutex<()> = Mutex::new(());

thread_local! {
    /// This thread's allocations count while [`COUNTING`] is on.
    static COUNTED_THREAD: Cell<bool> = const { Cell::new(false) };
}

fn counted() -> bool {
    COUNTING.load(Ordering::Relaxed) && COUNTED_THREAD.try_with(Cell::get).unwrap_or(false)
}

/// Take this binary's test lock (a failed test poisons it; the next one still runs alone).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Start counting: zero the counter and count this thread's allocations.
fn start_counting() {
    COUNTED_THREAD.with(|c| c.set(true));
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
}

/// Stop counting; the allocations counted since [`start_counting`].
fn stop_counting() -> u64 {
    COUNTING.store(false, Ordering::SeqCst);
    COUNTED_THREAD.with(|c| c.set(false));
    ALLOCS.load(Ordering::SeqCst)
}

// SAFETY: forwards to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if counted() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: caller's contract.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: caller's contract.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if counted() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: caller's contract.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn fresh_policy() -> OnnxPolicy {
    let p = trainer::policy::Policy::new(
        PolicyConfig {
            layers: 2,
            ..PolicyConfig::paper(Task::Flat)
        },
        21,
    )
    .expect("policy");
    let bytes = onnx::export(&p.to_checkpoint().expect("ckpt")).expect("export");
    OnnxPolicy::from_bytes(&bytes, "fresh.onnx", SessionOptions::default()).expect("load")
}

fn meta() -> LogMeta {
    LogMeta {
        task: "flat".try_into().expect("fits"),
        policy_sha256: runtime::log::heapless::String::new(),
        tau_s: 2.0,
        control_dt_s: g1_model::CONTROL_DT_S,
        backend: "sim".try_into().expect("fits"),
        reference_sha256: runtime::log::heapless::String::new(),
    }
}

/// A policy that allocates once, inside the tick, on its `at`-th call (then behaves as `inner`).
struct AllocatesOnce<'a> {
    inner: &'a mut OnnxPolicy,
    calls: usize,
    at: usize,
}

impl Policy for AllocatesOnce<'_> {
    fn infer(
        &mut self,
        obs: &[f32],
        action: &mut [f32; g1_model::contract::ACTION_DIM],
    ) -> Result<(), PolicyFault> {
        self.calls += 1;
        if self.calls == self.at {
            std::hint::black_box(Box::new(self.calls));
        }
        Policy::infer(&mut *self.inner, obs, action)
    }
}

/// Run `ticks` ticks; when the controller enters damping (the untrained policy falls), restart
/// the episode (fresh world state and controller, both allocation-free). Returns the log, the
/// allocations counted from tick `count_from` on, and the episodes.
fn run<P: Policy>(
    ticks: usize,
    policy: &mut P,
    count_from: Option<usize>,
) -> (Vec<u8>, u64, usize) {
    let mut hal = SimHal::new(&Scene::Flat).expect("sim");
    let start = hal.world().state();
    let mut log = LogWriter::new(Vec::with_capacity(ticks * 2048 + 4096), &meta()).expect("log");
    let mut ctl = Controller::new(ControllerConfig::new(Task::Flat, 2.0));
    let mut rec = TickRecord::default();
    let mut state = LowState::default();
    let mut episodes = 1;
    for k in 0..ticks {
        if Some(k) == count_from {
            start_counting();
        }
        let got = hal.read(&mut state).ok().map(|()| &state);
        ctl.tick(got, &[0.0], false, policy, &mut rec);
        hal.write(&rec.command).expect("write");
        log.write(&rec).expect("log");
        if rec.safety != Safety::Running {
            hal.world_mut().reset(&start).expect("reset");
            ctl = Controller::new(ControllerConfig::new(Task::Flat, 2.0));
            episodes += 1;
        }
    }
    let allocs = stop_counting();
    (log.into_inner(), allocs, episodes)
}

#[test]
fn ten_thousand_ticks_without_heap_allocation_sim_backend_fresh_weights() {
    let _serial = serial();
    let mut policy = fresh_policy();
    let (log, allocs, episodes) = run(10_100, &mut policy, Some(100));
    assert_eq!(
        allocs, 0,
        "Rust heap allocations over 10,000 steady-state ticks"
    );
    let (_, start) = decode_header(&log).expect("header");
    let recs: Vec<_> = records(&log, start)
        .collect::<Result<_, _>>()
        .expect("records");
    assert_eq!(recs.len(), 10_100);
    let ran = recs.iter().filter(|r| !r.obs.is_empty()).count();
    assert!(
        ran > 9_000,
        "the policy ran on {ran} ticks ({episodes} episodes)"
    );
}

/// The counter can fail: one allocation inside the tick, at tick 150 of the counted window,
/// is caught (and only that one).
#[test]
fn an_allocation_injected_inside_the_tick_is_caught() {
    let _serial = serial();
    let mut inner = fresh_policy();
    let mut policy = AllocatesOnce {
        inner: &mut inner,
        calls: 0,
        at: 150,
    };
    let (_, allocs, _) = run(300, &mut policy, Some(100));
    assert!(policy.calls > 150, "the policy ran {} times", policy.calls);
    assert_eq!(allocs, 1, "the injected allocation is counted once");
}

#[test]
fn identical_runs_give_byte_identical_logs_fresh_weights() {
    let _serial = serial();
    let mut policy = fresh_policy();
    let (a, _, _) = run(400, &mut policy, None);
    let mut policy = fresh_policy();
    let (b, _, _) = run(400, &mut policy, None);
    assert_eq!(a.len(), b.len());
    assert!(
        a == b,
        "logs differ first at byte {:?}",
        a.iter().zip(&b).position(|(x, y)| x != y)
    );
}

#[test]
fn injected_nan_puts_the_controller_into_damping_fresh_weights() {
    let _serial = serial();
    let mut policy = fresh_policy();
    let mut hal = SimHal::new(&Scene::Flat).expect("sim");
    let mut ctl = Controller::new(ControllerConfig::new(Task::Flat, 2.0));
    let mut rec = TickRecord::default();
    let mut state = LowState::default();
    for k in 0..20 {
        hal.read(&mut state).expect("read");
        if k == 10 {
            state.imu.gyro_rad_s[2] = f32::NAN;
        }
        ctl.tick(Some(&state), &[0.0], false, &mut policy, &mut rec);
        hal.write(&rec.command).expect("write");
        if k < 10 {
            assert_eq!(rec.safety, Safety::Running, "tick {k}");
        } else {
            assert_eq!(
                rec.safety,
                Safety::Damping(DampingReason::NonFiniteState(1)),
                "tick {k}"
            );
            assert!(rec.command.motors.iter().all(|m| m.kp == 0.0 && m.kd > 0.0));
        }
    }
}

#[test]
fn ten_thousand_ticks_without_heap_allocation_shm_backend_fresh_weights() {
    use hal::shm::{ShmHal, ShmRobot, serve_lockstep};
    use std::sync::Arc;
    use std::time::Duration;

    let _serial = serial();
    let mut policy = fresh_policy();
    let link = format!("alloc_{}", std::process::id());
    let stop = Arc::new(AtomicBool::new(false));
    let (server_link, flag) = (link.clone(), Arc::clone(&stop));
    // The robot end runs in a thread of this process, so its allocations would count too.
    let server = std::thread::spawn(move || {
        // Counted whenever the control loop counts.
        COUNTED_THREAD.with(|c| c.set(true));
        let mut sim = SimHal::new(&Scene::Flat).expect("sim");
        let start = sim.world().state();
        let mut end = ShmRobot::open(&server_link, Duration::from_secs(10)).expect("robot end");
        let mut served = 0u64;
        // Episodes of 60 ticks (2 s): the untrained policy falls before their end.
        while !flag.load(Ordering::Relaxed) {
            served += serve_lockstep(
                &mut sim,
                &mut end,
                |_, v| {
                    v[0] = 0.0;
                    1
                },
                Duration::from_secs(5),
                60,
                || flag.load(Ordering::Relaxed),
            )
            .expect("serve");
            sim.world_mut().reset(&start).expect("reset");
        }
        served
    });
    let mut hal = ShmHal::open(&link, Duration::from_secs(10))
        .expect("controller end")
        .lockstep(Duration::from_secs(5));
    let mut ctl = Controller::new(ControllerConfig::new(Task::Flat, 2.0));
    let mut rec = TickRecord::default();
    let mut state = LowState::default();
    let mut ran = 0;
    for k in 0..10_100 {
        if k == 100 {
            start_counting();
        }
        let got = hal.read(&mut state).ok().map(|()| &state);
        ctl.tick(got, hal.task_block(), false, &mut policy, &mut rec);
        hal.write(&rec.command).expect("write");
        if !rec.obs.is_empty() {
            ran += 1;
        }
        if rec.safety != Safety::Running {
            // A fresh controller (no allocation); the server keeps stepping the fallen robot.
            ctl = Controller::new(ControllerConfig::new(Task::Flat, 2.0));
        }
    }
    let allocs = stop_counting();
    stop.store(true, Ordering::Relaxed);
    let served = server.join().expect("server thread");
    assert_eq!(
        allocs, 0,
        "Rust heap allocations over 10,000 steady-state shm ticks (both ends)"
    );
    assert!(
        served >= 10_000 && ran > 5_000,
        "served {served}, policy ran {ran}"
    );
}
