//! The runtime's base estimator (`runtime::estimator`) against simulation ground truth: the
//! G1 replays a gentle crouch reference (5 cm, 4 s cycles) under the stiff standing gains for
//! 20 s in MuJoCo (the in-process HAL at the 30 Hz control rate), the
//! estimator sees only what the robot measures (IMU orientation and specific force, joint
//! angles: `LowState_` has no base position or linear velocity), and its pelvis position and
//! velocity are compared with MuJoCo's, beside IMU-only dead reckoning (the peer).

use g1_model::mjcf::{Scene, Task};
use hal::sim::SimHal;
use hal::{Hal, LowCommand, LowState, Mode, MotorCommand};
use runtime::estimator::{BaseEstimator, EstimatorConfig};

fn f64s<const N: usize>(v: &[f32; N]) -> [f64; N] {
    v.map(f64::from)
}

#[test]
fn the_estimator_tracks_the_pelvis_over_a_20_s_reference_replay() {
    let dt = g1_model::CONTROL_DT_S;
    let cycle = motion::synthetic::crouch(4.0, 0.05, 30.0).expect("crouch");
    let mut hal = SimHal::new(&Scene::default_for(Task::Flat)).expect("sim");
    let mut s = LowState::default();
    hal.read(&mut s).expect("read");
    let q0: [f64; 29] = core::array::from_fn(|i| f64::from(s.motors[i].q_rad));
    let truth0 = hal.world().state();
    let mut est = BaseEstimator::new(
        EstimatorConfig::default(),
        truth0.pelvis_in_world_m,
        &f64s(&s.imu.quat_wxyz),
        &q0,
    );
    // Dead reckoning: the same accelerometer integrated alone.
    let (mut dr_p, mut dr_v) = (truth0.pelvis_in_world_m, [0.0f64; 3]);
    let ticks = (20.0 / dt).round() as usize;
    let mut rows = Vec::new();
    let (mut sq_v, mut sq_p, mut max_p) = (0.0f64, 0.0f64, 0.0f64);
    for k in 1..=ticks {
        let t = k as f64 * dt;
        let target = cycle.sample(t % cycle.duration_s()).q_rad;
        let hold = g1_model::motor::stand_hold(&target);
        let cmd = LowCommand {
            tick: k as u64,
            mode: Mode::Enabled,
            motors: core::array::from_fn(|i| MotorCommand {
                q_target_rad: hold[i].q_target_rad as f32,
                dq_target_rad_s: 0.0,
                kp: hold[i].kp as f32,
                kd: hold[i].kd as f32,
                tau_ff_nm: 0.0,
            }),
        };
        hal.write(&cmd).expect("write");
        hal.read(&mut s).expect("read");
        let q: [f64; 29] = core::array::from_fn(|i| f64::from(s.motors[i].q_rad));
        let quat = f64s(&s.imu.quat_wxyz);
        let acc = f64s(&s.imu.acc_m_s2);
        let e = est.update(dt, &quat, &acc, &q);
        let a = g1_model::contract::rotate(&quat, &acc);
        for i in 0..3 {
            let ai = a[i] - if i == 2 { 9.81 } else { 0.0 };
            dr_p[i] += dr_v[i] * dt + 0.5 * ai * dt * dt;
            dr_v[i] += ai * dt;
        }
        let truth = hal.world().state();
        let err =
            |x: &[f64; 3], y: &[f64; 3]| (0..3).map(|i| (x[i] - y[i]).powi(2)).sum::<f64>().sqrt();
        let ep = err(&e.pelvis_in_world_m, &truth.pelvis_in_world_m);
        let ev = err(&e.lin_vel_in_world_m_s, &truth.pelvis_lin_vel_in_world_m_s);
        sq_p += ep * ep;
        sq_v += ev * ev;
        max_p = max_p.max(ep);
        if k % (5 * 30) == 0 {
            rows.push((
                t,
                ep,
                ev,
                err(&dr_p, &truth.pelvis_in_world_m),
                err(&dr_v, &truth.pelvis_lin_vel_in_world_m_s),
                truth.pelvis_in_world_m[2],
            ));
        }
    }
    println!(
        "  t (s)  estimator |Δp| (m)  |Δv| (m/s)   dead reckoning |Δp| (m)  |Δv| (m/s)   pelvis z (m)"
    );
    for (t, ep, ev, dp, dv, z) in &rows {
        println!("  {t:5.1}  {ep:19.4}  {ev:10.4}   {dp:23.4}  {dv:10.4}   {z:.3}");
    }
    let n = ticks as f64;
    println!(
        "  over 20 s: estimator rms |Δp| {:.4} m (max {max_p:.4}), rms |Δv| {:.4} m/s",
        (sq_p / n).sqrt(),
        (sq_v / n).sqrt()
    );
    // The robot stayed up (the replay is meaningful), the estimator stays within centimetres
    // where dead reckoning drifts away.
    assert!(rows.iter().all(|r| r.5 > 0.5), "the G1 fell: {rows:?}");
    assert!(max_p < 0.05, "estimator position error {max_p} m");
    assert!(
        (sq_v / n).sqrt() < 0.1,
        "estimator velocity rms {}",
        (sq_v / n).sqrt()
    );
    let last = rows.last().expect("rows");
    assert!(
        last.3 > 10.0 * last.1,
        "dead reckoning should drift: {last:?}"
    );
}
