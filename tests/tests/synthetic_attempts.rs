//! The synthetic failed-attempt prefixes (`motion::synthetic::attempt`) against the bundled task
//! specs and their scenes: each is finite, starts at rest in the default standing pose, honours
//! the frame rate, lasts at least the PONR window's end + 1 s (so its spec accepts it), does what
//! its keyframes say (crouch, hop, steps, lean, wind-up), keeps the soles on or above the floor
//! and out of the objects (box top, log, pad, ball), keeps planted feet still, is labelled
//! synthetic, and comes out bit for bit the same every time.

use g1_model::kinematics::{Frame, body_frames};
use g1_model::mjcf::{Scene, Task};
use g1_model::{COLLIDERS, ColliderKind, JOINTS, NUM_JOINTS, Shape, body_index, pose};
use motion::synthetic::attempt;
use motion::{RefFrame, Reference};
use task::TaskSpec;

const TASKS: [Task; 6] = [
    Task::BoxJump,
    Task::LogWalk,
    Task::Backflip,
    Task::Handstand,
    Task::KickTarget,
    Task::Football,
];

// Rows of `bodies_in_world_m` (`motion::TRACKED_BODIES`).
const PELVIS: usize = 0;
const TORSO: usize = 1;
const LEFT_PALM: usize = 2;
const RIGHT_PALM: usize = 3;
const LEFT_FOOT: usize = 4;
const RIGHT_FOOT: usize = 5;

fn frames_of(f: &RefFrame) -> [Frame; g1_model::NUM_BODIES] {
    body_frames(
        &Frame {
            pos_m: f.pelvis_in_world_m,
            quat_wxyz: f.pelvis_quat_wxyz,
        },
        &f.q_rad,
    )
}

/// Points on the bottom, front and back of every sole capsule of both feet, world, m.
fn sole_points(f: &RefFrame) -> Vec<[f64; 3]> {
    let frames = frames_of(f);
    let mut out = Vec::new();
    for c in COLLIDERS.iter().filter(|c| c.kind == ColliderKind::Foot) {
        let (r, ends) = match c.shape {
            Shape::Capsule {
                radius_m,
                from_m,
                to_m,
            } => (radius_m, [from_m, to_m]),
            Shape::Sphere { radius_m, center_m } => (radius_m, [center_m, center_m]),
        };
        let fr = &frames[c.body];
        for e in ends {
            for d in [[r, 0.0, 0.0], [-r, 0.0, 0.0], [0.0, 0.0, -r]] {
                let p = [e[0] + d[0], e[1] + d[1], e[2] + d[2]];
                let w = g1_model::contract::rotate(&fr.quat_wxyz, &p);
                out.push([fr.pos_m[0] + w[0], fr.pos_m[1] + w[1], fr.pos_m[2] + w[2]]);
            }
        }
    }
    out
}

fn last(r: &Reference) -> &RefFrame {
    &r.frames[r.frames.len() - 1]
}

fn at(r: &Reference, t_s: f64) -> &RefFrame {
    &r.frames[(t_s * r.fps).round() as usize]
}

fn standing_z() -> f64 {
    pose::DEFAULT_STANDING.pelvis_in_world_m[2]
}

#[test]
fn every_attempt_fits_its_bundled_spec_and_starts_at_rest_standing() {
    for task in TASKS {
        let spec = TaskSpec::resolve(task.name()).expect("bundled spec");
        for fps in [30.0, 50.0] {
            let t0 = std::time::Instant::now();
            let r = attempt(task, fps).expect("attempt");
            eprintln!(
                "{task} at {fps} fps: {} frames, {:.3} s, made in {:.1} ms",
                r.frames.len(),
                r.duration_s(),
                t0.elapsed().as_secs_f64() * 1e3
            );
            assert_eq!(r.fps, fps);
            assert!(r.frames.len() >= 2);
            assert!(
                r.duration_s() >= spec.ponr_window_s[1] + 1.0 - 1e-9,
                "{task}: {} s is shorter than the window's end {} s + 1 s",
                r.duration_s(),
                spec.ponr_window_s[1]
            );
            spec.validate_for_clip(r.duration_s())
                .unwrap_or_else(|e| panic!("{task}: {e}"));
            assert!(
                r.source.starts_with("synthetic ")
                    && r.source.contains(task.name())
                    && r.source.contains("keyframed prefix"),
                "{task}: source `{}`",
                r.source
            );
            for (k, f) in r.frames.iter().enumerate() {
                let finite = f
                    .pelvis_in_world_m
                    .iter()
                    .chain(&f.pelvis_quat_wxyz)
                    .chain(&f.q_rad)
                    .chain(&f.dq_rad_s)
                    .chain(f.bodies_in_world_m.iter().flatten())
                    .all(|x| x.is_finite());
                assert!(finite, "{task} frame {k}: non-finite value");
                for (j, q) in f.q_rad.iter().enumerate() {
                    let (lo, hi) = JOINTS[j].range_rad;
                    assert!(
                        *q >= lo - 1e-9 && *q <= hi + 1e-9,
                        "{task} frame {k}: {}",
                        JOINTS[j].name
                    );
                }
            }
            let f0 = &r.frames[0];
            let p0 = pose::DEFAULT_STANDING.pelvis_in_world_m;
            assert!((0..3).all(|i| (f0.pelvis_in_world_m[i] - p0[i]).abs() < 1e-6));
            assert!(
                (0..NUM_JOINTS)
                    .all(|j| (f0.q_rad[j] - pose::DEFAULT_STANDING.q_rad[j]).abs() < 1e-6),
                "{task}: not in the default standing pose at the start"
            );
            assert!(
                f0.dq_rad_s.iter().all(|v| v.abs() < 1e-6),
                "{task}: not at rest"
            );
            assert_eq!(f0.foot_contact, [true, true]);
            let (lin, ang) = r.root_velocity(0.0);
            assert!(lin.iter().chain(&ang).all(|v| v.abs() < 1e-6));
        }
    }
}

#[test]
fn attempts_are_bit_identical_between_calls() {
    for task in TASKS {
        let (a, b) = (attempt(task, 30.0).unwrap(), attempt(task, 30.0).unwrap());
        assert_eq!(a, b, "{task}");
        assert_eq!(a.to_bytes().unwrap(), b.to_bytes().unwrap(), "{task}");
    }
    assert!(attempt(Task::Flat, 30.0).is_err());
    assert!(attempt(Task::KickTarget, 0.0).is_err());
}

#[test]
fn the_soles_stay_on_the_floor_out_of_the_objects_and_still_while_planted() {
    let ankle = |side: usize| {
        body_index(["left_ankle_roll_link", "right_ankle_roll_link"][side]).expect("ankle body")
    };
    for task in TASKS {
        let scene = TaskSpec::resolve(task.name()).unwrap().scene();
        let r = attempt(task, 30.0).unwrap();
        let mut planted: [Option<[f64; 3]>; 2] = [None; 2];
        for (k, f) in r.frames.iter().enumerate() {
            for foot in [LEFT_FOOT, RIGHT_FOOT] {
                assert!(
                    f.bodies_in_world_m[foot][2] >= -5e-3,
                    "{task} frame {k}: foot site below the floor"
                );
            }
            for p in sole_points(f) {
                assert!(
                    p[2] >= -5e-3,
                    "{task} frame {k}: sole below the floor at {p:?}"
                );
                match scene {
                    Scene::BoxJump(b) => {
                        let over = (p[0] - b.box_center_xy_m[0]).abs() <= b.box_half_size_m[0]
                            && (p[1] - b.box_center_xy_m[1]).abs() <= b.box_half_size_m[1];
                        assert!(!over, "{task} frame {k}: a sole over the box top at {p:?}");
                    }
                    Scene::LogWalk(l) => {
                        assert!(
                            p[0] < l.start_xy_m[0] - 0.02,
                            "{task} frame {k}: a sole at the log, {p:?}"
                        );
                    }
                    Scene::KickTarget(t) => {
                        let face = t.pad_center_m[0] - t.pad_half_size_m[0];
                        assert!(
                            p[0] < face - 0.1,
                            "{task} frame {k}: a sole at the pad, {p:?}"
                        );
                    }
                    Scene::Football(b) => {
                        let c = b.ball_pos_m;
                        let d =
                            ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2))
                                .sqrt();
                        assert!(
                            d > b.ball_radius_m + 0.05,
                            "{task} frame {k}: a sole at the ball, {p:?}"
                        );
                    }
                    _ => {}
                }
            }
            // A foot labelled in contact is flat on the floor and does not move.
            let frames = frames_of(f);
            for side in 0..2 {
                let fr = frames[ankle(side)];
                if f.foot_contact[side] {
                    let s = *planted[side].get_or_insert(fr.pos_m);
                    let slide =
                        ((fr.pos_m[0] - s[0]).powi(2) + (fr.pos_m[1] - s[1]).powi(2)).sqrt();
                    assert!(
                        slide < 2e-3,
                        "{task} frame {k}: planted foot {side} slid {slide} m"
                    );
                    assert!(
                        f.bodies_in_world_m[LEFT_FOOT + side][2].abs() < 5e-3,
                        "{task} frame {k}"
                    );
                    // Flat: the sole's normal within 0.02 rad of vertical.
                    let up = g1_model::contract::rotate(&fr.quat_wxyz, &[0.0, 0.0, 1.0]);
                    assert!(
                        up[2] > (0.02f64).cos(),
                        "{task} frame {k}: planted foot {side} tilted"
                    );
                } else {
                    planted[side] = None;
                }
            }
        }
    }
}

#[test]
fn box_jump_crouches_hops_and_lands_short_of_the_box() {
    let r = attempt(Task::BoxJump, 30.0).unwrap();
    let Scene::BoxJump(b) = TaskSpec::resolve("box-jump").unwrap().scene() else {
        unreachable!()
    };
    let z0 = standing_z();
    let crouch = at(&r, 1.4).pelvis_in_world_m[2];
    assert!(
        (crouch - (z0 - 0.19)).abs() < 5e-3,
        "crouch keyframe at {crouch} m"
    );
    // Arms back at the bottom of the crouch.
    let f = at(&r, 1.4);
    assert!(f.bodies_in_world_m[LEFT_PALM][0] < f.pelvis_in_world_m[0] - 0.2);
    let flight: Vec<&RefFrame> = r
        .frames
        .iter()
        .filter(|f| f.foot_contact == [false, false])
        .collect();
    assert!(flight.len() >= 5, "a flight phase: {} frames", flight.len());
    let apex = flight
        .iter()
        .map(|f| f.pelvis_in_world_m[2])
        .fold(0.0, f64::max);
    assert!(apex > z0 + 0.05, "hop apex {apex} m vs standing {z0} m");
    let feet_up = flight
        .iter()
        .map(|f| f.bodies_in_world_m[LEFT_FOOT][2])
        .fold(0.0, f64::max);
    assert!(
        feet_up > 0.05 && feet_up < 2.0 * b.box_half_size_m[2],
        "feet up {feet_up} m: a small hop"
    );
    let end = last(&r);
    assert_eq!(end.foot_contact, [true, true], "landed");
    let moved = end.bodies_in_world_m[LEFT_FOOT][0] - r.frames[0].bodies_in_world_m[LEFT_FOOT][0];
    assert!(moved > 0.1, "hopped forward {moved} m");
    assert!(
        (end.pelvis_in_world_m[2] - z0).abs() < 5e-3,
        "standing again at the end"
    );
    let edge = b.box_center_xy_m[0] - b.box_half_size_m[0];
    let toe = sole_points(end)
        .iter()
        .map(|p| p[0])
        .fold(f64::MIN, f64::max);
    assert!(toe < edge - 0.1, "landed {} m short of the box", edge - toe);
}

#[test]
fn log_walk_steps_up_to_the_log_and_stops() {
    let r = attempt(Task::LogWalk, 30.0).unwrap();
    let Scene::LogWalk(l) = TaskSpec::resolve("log-walk").unwrap().scene() else {
        unreachable!()
    };
    let steps: usize = (0..2)
        .map(|s| {
            r.frames
                .windows(2)
                .filter(|w| w[0].foot_contact[s] && !w[1].foot_contact[s])
                .count()
        })
        .sum();
    assert!(steps >= 2, "{steps} steps");
    // Never both feet in the air: a walk.
    assert!(r.frames.iter().all(|f| f.foot_contact != [false, false]));
    let (f0, end) = (&r.frames[0], last(&r));
    for foot in [LEFT_FOOT, RIGHT_FOOT] {
        let moved = end.bodies_in_world_m[foot][0] - f0.bodies_in_world_m[foot][0];
        assert!(moved > 0.1, "foot moved {moved} m forward");
    }
    assert!(end.pelvis_in_world_m[0] - f0.pelvis_in_world_m[0] > 0.1);
    let toe = sole_points(end)
        .iter()
        .map(|p| p[0])
        .fold(f64::MIN, f64::max);
    assert!(
        toe < l.start_xy_m[0] && toe > l.start_xy_m[0] - 0.1,
        "stops {} m before the log",
        l.start_xy_m[0] - toe
    );
}

#[test]
fn backflip_crouches_and_swings_the_arms_up_without_flipping() {
    let r = attempt(Task::Backflip, 30.0).unwrap();
    let z0 = standing_z();
    let low = r
        .frames
        .iter()
        .map(|f| f.pelvis_in_world_m[2])
        .fold(f64::MAX, f64::min);
    assert!(low < z0 - 0.15, "crouch to {low} m");
    let crouch = at(&r, 1.3);
    assert!((crouch.pelvis_in_world_m[2] - (z0 - 0.20)).abs() < 5e-3);
    let end = last(&r);
    for palm in [LEFT_PALM, RIGHT_PALM] {
        assert!(
            crouch.bodies_in_world_m[palm][0] < crouch.pelvis_in_world_m[0] - 0.2,
            "arms back"
        );
        assert!(
            end.bodies_in_world_m[palm][2] > end.bodies_in_world_m[TORSO][2] + 0.5,
            "arms overhead"
        );
    }
    // Feet planted throughout, the pelvis never more than 0.6 rad from upright: no flip.
    for f in &r.frames {
        assert_eq!(f.foot_contact, [true, true]);
        let up = g1_model::contract::rotate(&f.pelvis_quat_wxyz, &[0.0, 0.0, 1.0]);
        assert!(up[2] > (0.6f64).cos());
    }
}

#[test]
fn handstand_leans_forward_with_the_hands_down_but_not_on_the_patch() {
    let r = attempt(Task::Handstand, 30.0).unwrap();
    let Scene::Handstand(h) = TaskSpec::resolve("handstand").unwrap().scene() else {
        unreachable!()
    };
    let end = last(&r);
    let up = g1_model::contract::rotate(&end.pelvis_quat_wxyz, &[0.0, 0.0, 1.0]);
    assert!(up[0] > (0.8f64).sin(), "pelvis leaning forward: {up:?}");
    let patch_top = 2.0 * h.patch_half_size_m[2];
    for palm in [LEFT_PALM, RIGHT_PALM] {
        let p = end.bodies_in_world_m[palm];
        assert!(
            p[2] < end.bodies_in_world_m[PELVIS][2] - 0.3,
            "hands below the pelvis: {p:?}"
        );
        assert!(p[2] > patch_top + 0.1, "hands not on the patch: {p:?}");
        assert!(
            p[0] > end.bodies_in_world_m[LEFT_FOOT][0] + 0.15,
            "hands ahead of the feet: {p:?}"
        );
        assert!(
            (p[0] - h.patch_center_xy_m[0]).abs() < h.patch_half_size_m[0],
            "over the patch: {p:?}"
        );
    }
    assert!(r.frames.iter().all(|f| f.foot_contact == [true, true]));
}

#[test]
fn kicks_approach_and_wind_up_without_touching() {
    for task in [Task::KickTarget, Task::Football] {
        let r = attempt(task, 30.0).unwrap();
        let (f0, end) = (&r.frames[0], last(&r));
        let stance = end.bodies_in_world_m[LEFT_FOOT];
        let kick = end.bodies_in_world_m[RIGHT_FOOT];
        assert!(
            stance[0] - f0.bodies_in_world_m[LEFT_FOOT][0] > 0.15,
            "{task}: a step forward"
        );
        assert!(
            end.pelvis_in_world_m[0] - f0.pelvis_in_world_m[0] > 0.15,
            "{task}: approach"
        );
        assert_eq!(
            end.foot_contact,
            [true, false],
            "{task}: on the stance foot"
        );
        assert!(
            kick[0] < stance[0] - 0.3,
            "{task}: kicking foot behind: {kick:?} vs {stance:?}"
        );
        assert!(kick[2] > 0.1, "{task}: kicking foot up: {kick:?}");
        // The wind-up happens in the PONR window and is held: the kicking foot still behind at
        // the window's end.
        let spec = TaskSpec::resolve(task.name()).unwrap();
        let w = at(&r, spec.ponr_window_s[1]);
        assert!(
            w.bodies_in_world_m[RIGHT_FOOT][0] < w.bodies_in_world_m[LEFT_FOOT][0] - 0.3,
            "{task}"
        );
    }
}
