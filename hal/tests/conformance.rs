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
