//! The generated G1 and its scenes, compiled and simulated by MuJoCo.

use g1_model::JOINTS;
use g1_model::mjcf::{ObjectKind, RobotOptions, Scene, Task};
use g1_model::pose::{self, DEFAULT_STANDING};
use g1_sim::{G1Sim, RobotState};
use mujoco::{Data, ObjType};

fn flat() -> G1Sim {
    G1Sim::from_scene(&Scene::Flat, &RobotOptions::default()).expect("flat scene compiles")
}

#[test]
fn g1_has_36_qpos_35_dofs_and_29_motors_in_motor_order() {
    let sim = flat();
    let m = sim.model();
    assert_eq!((m.nq(), m.nv(), m.nu()), (36, 35, 29));
    let l = sim.layout();
    for (i, j) in JOINTS.iter().enumerate() {
        assert_eq!(l.qpos[i], 7 + i, "{}", j.name);
        assert_eq!(l.dof[i], 6 + i, "{}", j.name);
        assert_eq!(l.ctrl[i], i, "{}", j.name);
        let joint = m.actuator_joint(i).expect("actuator");
        assert_eq!(m.name(ObjType::Joint, joint).as_deref(), Some(j.name));
        let range = m.joint_range(joint).expect("joint").expect("limited");
        assert_eq!(range, j.range_rad);
        assert_eq!(m.dof_armature(6 + i).expect("dof"), j.armature_kg_m2);
    }
    for s in g1_model::SITES {
        m.site_id(s.name).expect("robot site");
    }
    for site in [g1_model::IMU_PELVIS.name, g1_model::IMU_TORSO.name] {
        for name in g1_model::mjcf::imu_sensor_names(site) {
            m.sensor_id(&name).expect("IMU sensor");
        }
    }
}

#[test]
fn total_mass_is_33_34_kg() {
    let sim = flat();
    let mass: f64 = sim.model().body_mass().iter().sum();
    assert!((mass - 33.34).abs() < 0.05, "{mass}");
}

/// Lowest sole point (z, world) over all foot capsules.
fn lowest_sole_z(d: &Data) -> f64 {
    let m = d.model();
    let mut lowest = f64::INFINITY;
    for c in g1_model::COLLIDERS
        .iter()
        .filter(|c| c.kind == g1_model::ColliderKind::Foot)
    {
        let g = m.geom_id(c.name).expect("foot geom");
        let p = d.geom_pos_in_world(g).expect("pos");
        let r = d.geom_rot_in_world(g).expect("rot");
        let [radius, half_len, _] = m.geom_size(g).expect("size");
        // Capsule axis is the geom's local z (third column of the row-major matrix).
        let axis_z = r[8];
        lowest = lowest.min(p[2] - half_len * axis_z.abs() - radius);
    }
    lowest
}

fn sole_height_at(sim: &G1Sim, key: &pose::Keyframe) -> f64 {
    let mut w = sim.world(&RobotState::at_rest(key)).expect("world");
    w.data_mut().qpos_mut()[2] = 0.0;
    w.data_mut().forward().expect("forward");
    -lowest_sole_z(w.data())
}

#[test]
fn zero_pose_soles_touch_the_floor_at_pelvis_0_792() {
    let h = sole_height_at(&flat(), &pose::ZERO);
    assert!(
        (h - 0.7919).abs() < 5e-4,
        "pelvis height for flat soles: {h}"
    );
}

#[test]
fn keyframe_heights_put_the_soles_on_the_floor() {
    let sim = flat();
    for key in pose::KEYFRAMES {
        let h = sole_height_at(&sim, &key);
        assert!(
            (h - key.pelvis_in_world_m[2]).abs() < 1e-3,
            "{}: soles flat at {h}",
            key.name
        );
    }
}

/// Hold the default standing pose with the commands `gains` makes from its joint angles.
fn stand(
    gains: fn(
        &[f64; g1_model::NUM_JOINTS],
    ) -> [g1_model::motor::MotorCommand; g1_model::NUM_JOINTS],
    seconds: f64,
) -> g1_sim::StandReport {
    let sim = flat();
    let state = RobotState::at_rest(&DEFAULT_STANDING);
    let mut w = sim.world(&state).expect("world");
    g1_sim::stand_trial(&mut w, &state, &gains(&state.q_rad), seconds, |_, _| {}).expect("trial")
}

#[test]
fn stands_under_pd_for_10_s() {
    let r = stand(g1_model::motor::stand_hold, 10.0);
    assert_eq!(r.duration_s, 10.0);
    assert!(r.max_height_deviation_m < 0.02, "{r:?}");
    assert!(r.min_uprightness > 0.99, "{r:?}");
    assert!(r.sole_contacts_at_end >= 4, "{r:?}");
}

#[test]
fn convention_gains_alone_do_not_hold_a_stand() {
    // Documents why the stand hold stiffens the support chain (see g1_model::motor).
    let r = stand(g1_model::motor::hold, 3.0);
    assert!(r.max_height_deviation_m > 0.1, "{r:?}");
}

#[test]
fn every_scene_loads_with_its_task_objects() {
    for task in Task::ALL {
        let sim = G1Sim::from_scene(&Scene::default_for(task), &RobotOptions::default())
            .unwrap_or_else(|e| panic!("{task}: {e}"));
        let m = sim.model();
        for &(kind, name) in task.objects() {
            let kind = match kind {
                ObjectKind::Body => ObjType::Body,
                ObjectKind::Geom => ObjType::Geom,
                ObjectKind::Site => ObjType::Site,
            };
            m.id(kind, name).unwrap_or_else(|e| panic!("{task}: {e}"));
        }
        assert_eq!(m.nkey(), pose::KEYFRAMES.len());
        // The robot starts standing clear of every task object.
        let w = sim
            .world(&RobotState::at_rest(&DEFAULT_STANDING))
            .expect("world");
        for c in w.data().contacts() {
            let c = c.expect("contact");
            assert!(c.dist_m > -0.01, "{task}: deep initial contact {c:?}");
        }
    }
    let football = G1Sim::from_scene(
        &Scene::default_for(Task::Football),
        &RobotOptions::default(),
    )
    .expect("football");
    assert_eq!(football.model().nq(), 36 + 7, "the ball is a free body");
}

#[test]
fn malformed_mjcf_returns_mujocos_message() {
    let xml = Scene::Flat.to_mjcf(&RobotOptions::default());
    // Break one attribute MuJoCo must parse.
    let bad = xml.replacen("armature=\"0.01017752\"", "armature=\"zero\"", 1);
    let e = mujoco::Model::from_xml_str(&bad).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("armature") || text.contains("number"),
        "{text}"
    );
    let truncated = &xml[..xml.len() / 2];
    let e = mujoco::Model::from_xml_str(truncated).unwrap_err();
    assert!(matches!(e, mujoco::Error::Load { .. }), "{e}");
    // A model without the G1 layout is refused by name.
    let e = G1Sim::from_model(
        mujoco::Model::from_xml_str(&xml.replace("left_knee_joint", "left_knee_hinge"))
            .expect("compiles"),
    )
    .unwrap_err();
    assert!(e.to_string().contains("left_knee_joint"), "{e}");
}

#[test]
fn g1_model_forward_kinematics_matches_mujoco() {
    use g1_model::kinematics::{Frame, hands_feet};
    use rand::Rng;
    let sim = flat();
    let m = sim.model();
    let sites = [
        g1_model::LEFT_PALM,
        g1_model::RIGHT_PALM,
        g1_model::LEFT_FOOT,
        g1_model::RIGHT_FOOT,
    ]
    .map(|s| m.site_id(s.name).expect("site"));
    let mut rng = g1_sim::world_rng(3, 0);
    let mut worst: f64 = 0.0;
    for _ in 0..50 {
        let mut state = RobotState::at_rest(&DEFAULT_STANDING);
        for (q, j) in state.q_rad.iter_mut().zip(JOINTS.iter()) {
            *q = rng.random_range(j.range_rad.0..j.range_rad.1);
        }
        let axis: [f64; 3] = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ];
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let quat = g1_model::kinematics::quat_from_axis_angle(
            &[axis[0] / n, axis[1] / n, axis[2] / n],
            rng.random_range(-3.0..3.0),
        );
        state.pelvis_quat_wxyz = quat;
        state.pelvis_in_world_m = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            1.5,
        ];
        let w = sim.world(&state).expect("world");
        let ours = hands_feet(
            &Frame {
                pos_m: state.pelvis_in_world_m,
                quat_wxyz: quat,
            },
            &state.q_rad,
        );
        for (p, &site) in ours.iter().zip(&sites) {
            let theirs = w.data().site_pos_in_world(site).expect("site pos");
            for k in 0..3 {
                worst = worst.max((p[k] - theirs[k]).abs());
            }
        }
    }
    assert!(worst < 1e-9, "max |FK − MuJoCo| = {worst}");
}
