//! The conformance suite against every backend this build has.

#[cfg(feature = "sim")]
#[test]
fn sim_backend_conforms() {
    use g1_model::mjcf::{Scene, Task};
    hal::conformance::run_all(|| {
        hal::sim::SimHal::new(&Scene::default_for(Task::Flat)).expect("sim backend")
    })
    .unwrap_or_else(|f| panic!("{f}"));
}

/// The shared-memory backend against a simulator served over iceoryx2 in lockstep from a thread
/// (one process here; the runtime's tests run it across two).
#[cfg(all(feature = "shm", feature = "sim"))]
#[test]
fn shm_backend_conforms() {
    use g1_model::mjcf::{Scene, Task};
    use hal::shm::{ShmHal, ShmRobot, serve_lockstep};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::time::Duration;

    let mut n = 0;
    hal::conformance::run_all(|| {
        n += 1;
        // A unique link per backend instance: tests never share services.
        let link = format!("conformance_{}_{n}", std::process::id());
        let stop = Arc::new(AtomicBool::new(false));
        let (robot_link, flag) = (link.clone(), Arc::clone(&stop));
        std::thread::spawn(move || {
            let mut sim = hal::sim::SimHal::new(&Scene::default_for(Task::Flat)).expect("sim");
            let mut end = ShmRobot::open(&robot_link, Duration::from_secs(10)).expect("robot end");
            let _ = serve_lockstep(
                &mut sim,
                &mut end,
                |_, v| {
                    v[0] = 0.0;
                    1
                },
                Duration::from_secs(5),
                u64::MAX,
                || flag.load(Ordering::Relaxed),
            );
        });
        Guarded {
            hal: ShmHal::open(&link, Duration::from_secs(10))
                .expect("controller end")
                .lockstep(Duration::from_secs(2)),
            stop,
        }
    })
    .unwrap_or_else(|f| panic!("{f}"));
}

/// The DDS backend (the bridge's endpoint) against a simulator served as a G1 on DDS loopback
/// from a thread: the robot's own messages, CRC both ways, `mode_machine` copied. The server
/// republishes its state every 20 ms until a command answers it (states are best effort), then
/// applies the command for one control period.
#[cfg(all(feature = "dds", feature = "sim"))]
#[test]
fn dds_backend_conforms() {
    use g1_model::mjcf::{Scene, Task};
    use hal::Hal as _;
    use hal::dds::{DdsHal, RobotSide};
    use hal::unitree::LowStateMsg;
    use std::net::Ipv4Addr;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::time::{Duration, Instant};

    hal::conformance::run_all(|| {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut sim = hal::sim::SimHal::new(&Scene::default_for(Task::Flat)).expect("sim");
            let mut side = RobotSide::open(Ipv4Addr::LOCALHOST).expect("robot side");
            let mut s = hal::LowState::default();
            let mut tick: u32 = 1;
            while !flag.load(Ordering::Relaxed) {
                sim.read(&mut s).expect("read");
                let msg = LowStateMsg::from_state(&s, 5, tick, 0);
                let mut sent = Instant::now() - Duration::from_secs(1);
                let cmd = loop {
                    if flag.load(Ordering::Relaxed) {
                        return;
                    }
                    if sent.elapsed() > Duration::from_millis(20) {
                        side.publish_state(&msg).expect("publish");
                        sent = Instant::now();
                    }
                    if let Some(Ok(c)) = side.commands().pop() {
                        break c;
                    }
                    std::thread::sleep(Duration::from_micros(500));
                };
                assert_eq!(
                    cmd.mode_machine, 5,
                    "the command carries the state's mode_machine"
                );
                let _ = sim.write(&cmd.to_command(u64::from(tick)));
                tick += 1;
            }
        });
        Guarded {
            // No discovery wait: the refusal of a second commander is tested end to end in
            // runtime/tests/dds.rs.
            hal: DdsHal::open(Ipv4Addr::LOCALHOST, Duration::ZERO)
                .expect("controller side")
                .lockstep(Duration::from_secs(5)),
            stop,
        }
    })
    .unwrap_or_else(|f| panic!("{f}"));
}

/// A backend whose server thread stops when it is dropped.
#[cfg(all(any(feature = "shm", feature = "dds"), feature = "sim"))]
struct Guarded<H> {
    hal: H,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

#[cfg(all(any(feature = "shm", feature = "dds"), feature = "sim"))]
impl<H> Drop for Guarded<H> {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

#[cfg(all(any(feature = "shm", feature = "dds"), feature = "sim"))]
impl<H: hal::Hal> hal::Hal for Guarded<H> {
    fn read(&mut self, s: &mut hal::LowState) -> Result<(), hal::HalError> {
        self.hal.read(s)
    }
    fn write(&mut self, c: &hal::LowCommand) -> Result<(), hal::HalError> {
        self.hal.write(c)
    }
}
