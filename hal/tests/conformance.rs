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

    /// Stops its server thread when dropped.
    struct Guarded {
        hal: ShmHal,
        stop: Arc<AtomicBool>,
    }
    impl Drop for Guarded {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::Relaxed);
        }
    }
    impl hal::Hal for Guarded {
        fn read(&mut self, s: &mut hal::LowState) -> Result<(), hal::HalError> {
            self.hal.read(s)
        }
        fn write(&mut self, c: &hal::LowCommand) -> Result<(), hal::HalError> {
            self.hal.write(c)
        }
    }
}
