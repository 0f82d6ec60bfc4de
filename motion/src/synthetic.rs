//! Synthetic G1 references made by driving the G1 model itself (no human in the loop): used to
//! test and benchmark the tracker on motions that are exactly feasible kinematically.
//!
//! - [`crouch`]: stand, crouch and stand up again, both feet planted.
//! - [`attempt`]: for each of the six tasks, a keyframed *prefix of a failed attempt* (the
//!   approach, the wind-up, a hop that falls short, …) in the task's default scene. Only one real
//!   failed-attempt clip ships, so these stand in for the human video of every other task; their
//!   [`Reference::source`] starts with `synthetic ` and says so.
//!
//! Both are made the same way: per frame, world targets for the feet, the pelvis and the torso
//! are read off keyframed channels, and [`ik::solve`] finds the G1 configuration, warm-started
//! from the previous frame's solution, with the joint ranges as bounds (so every frame is
//! kinematically feasible by construction).

use g1_model::mjcf::{Scene, Task};
use g1_model::{COLLIDERS, ColliderKind, JOINTS, NUM_JOINTS, Shape, body_index, pose};

use crate::ik::{self, Config, Target};
use crate::{ContactRule, MotionError, Pose, Reference, format_error};

/// A standing-to-crouch-and-back motion: both feet flat where they stand in the default pose,
/// the pelvis lowered by `depth_m` and raised again along a raised-cosine profile over
/// `duration_s`, pelvis and torso kept level, solved frame by frame with the G1 IK.
pub fn crouch(duration_s: f64, depth_m: f64, fps: f64) -> Result<Reference, MotionError> {
    if !(duration_s > 0.0 && fps > 0.0 && depth_m.is_finite() && (0.0..0.4).contains(&depth_m)) {
        return Err(format_error(
            "crouch",
            "parameters",
            format!("duration {duration_s} s, depth {depth_m} m, {fps} fps"),
        ));
    }
    let stand = Config {
        pelvis_in_world_m: pose::DEFAULT_STANDING.pelvis_in_world_m,
        pelvis_quat_wxyz: pose::DEFAULT_STANDING.pelvis_quat_wxyz,
        q_rad: pose::DEFAULT_STANDING.q_rad,
    };
    let frames0 = stand.body_frames();
    let body = |n: &str| body_index(n).ok_or_else(|| format_error("g1-model", n, "no such body"));
    let feet = [
        body("left_ankle_roll_link")?,
        body("right_ankle_roll_link")?,
    ];
    let (pelvis, torso) = (body("pelvis")?, body("torso_link")?);
    let n = (duration_s * fps).round() as usize + 1;
    let settings = ik::Settings::default();
    let mut prev = stand;
    let mut poses: Vec<Pose> = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 / fps;
        let s = 0.5 * (1.0 - (2.0 * core::f64::consts::PI * t / duration_s).cos());
        let mut p = stand.pelvis_in_world_m;
        p[2] -= depth_m * s;
        let mut targets: Vec<Target> = feet
            .iter()
            .map(|&b| Target {
                body: b,
                point_in_body_m: [0.0; 3],
                position: Some((frames0[b].pos_m, [10.0; 3])),
                orientation: Some((frames0[b].quat_wxyz, 10.0)),
                floor: None,
            })
            .collect();
        targets.push(Target {
            body: pelvis,
            point_in_body_m: [0.0; 3],
            position: Some((p, [10.0; 3])),
            orientation: Some((stand.pelvis_quat_wxyz, 10.0)),
            floor: None,
        });
        targets.push(Target {
            body: torso,
            point_in_body_m: [0.0; 3],
            position: None,
            orientation: Some((frames0[torso].quat_wxyz, 1.0)),
            floor: None,
        });
        let bounds = ik::joint_bounds(None, &settings);
        let out = ik::solve(
            &prev,
            &prev,
            &targets,
            &bounds,
            &ik::Settings {
                iterations: 50,
                ..settings
            },
        );
        prev = out.config;
        let c = out.config;
        let q: [f64; NUM_JOINTS] = c.q_rad;
        poses.push((c.pelvis_in_world_m, c.pelvis_quat_wxyz, q));
    }
    let mut r = Reference::from_poses(fps, "synthetic crouch", &poses, ContactRule::default())?;
    for f in &mut r.frames {
        f.foot_contact = [true, true];
    }
    Ok(r)
}

/// A synthetic *failed attempt* at `task` in the task's default scene
/// ([`Scene::default_for`]; the bundled task specs place no object elsewhere): the keyframed
/// prefix of an attempt that goes wrong, from the default standing pose at rest up to and a
/// little past the moment where a human's attempt fails, and then held, solved frame by frame
/// through the G1 IK exactly as [`crouch`] is.
///
/// | task | the attempt | length |
/// |---|---|---|
/// | [`Task::BoxJump`] | crouch with the arms back, arm swing, a small hop that lands on the floor short of the box, absorb, stand (`box_jump_plan`) | 3.7 s |
/// | [`Task::LogWalk`] | three short steps forward up to the log's end, stopping short of it (`log_walk_plan`) | 4.2 s |
/// | [`Task::Backflip`] | crouch with the arms back, then extend with the arms swung overhead, no flip (`backflip_plan`) | 3.5 s |
/// | [`Task::Handstand`] | arms overhead, then a forward lean from the hips with the arms reaching down towards the hand patch, the hands stopping above it (`handstand_plan`) | 3.9 s |
/// | [`Task::KickTarget`] | a step towards the pad with the left foot, weight onto it, the right leg swung back (wind-up), no strike (`step_and_wind_up_plan`) | 4.1 s |
/// | [`Task::Football`] | a step beside the ball with the left foot, weight onto it, the right leg swung back, no contact (`step_and_wind_up_plan`) | 3.9 s |
///
/// Every length is at least the bundled spec's `ponr_window_s[1]` + 1 s, so the whole
/// Point-of-No-Return window lies inside the clip with a second of the attempt after it.
///
/// How a frame is made. Every quantity is a keyframed channel (min-jerk blends
/// between keys, zero velocity and acceleration at each key, so there is no velocity jump
/// anywhere, and every motion starts at rest). The channels are offsets from the default
/// standing pose ([`pose::DEFAULT_STANDING`]) for the pelvis (position, pitch) and both feet
/// (the ankle-roll-link origin, and its pitch), the torso's world pitch, and the arm joints
/// (shoulder pitch, roll, yaw, elbow; the wrists stay at their default). Per frame the feet,
/// pelvis and torso become IK targets (feet and pelvis weight 10 in position and orientation as
/// in [`crouch`]; a foot in the air holds its pitch with weight 2; torso orientation weight 1),
/// the arm joints are pinned to their keyframed angles through the IK's bounds (clamped to the
/// joint ranges), and [`ik::solve`] (50 iterations) is warm-started from the previous frame's
/// solution. A foot is in support — labelled in contact, flat, not moving — exactly while its
/// height channel is zero; the others are labelled off the ground.
///
/// The scene sets where the motion stops: the hop's length and the last step end short of the
/// box edge and of the log's near end by a margin measured from the sole's toe (the foot colliders'
/// front); the plant foot of a kick is placed by the pad, of a football kick beside the ball.
///
/// `fps` must be finite, positive and at most 1000. [`Task::Flat`] has no task and no failed
/// attempt: an error. The result's [`Reference::source`] is `synthetic <task> attempt
/// (keyframed prefix through the G1 IK, not a human video)`.
pub fn attempt(task: Task, fps: f64) -> Result<Reference, MotionError> {
    if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
        return Err(format_error(
            "synthetic attempt",
            "fps",
            format!("{fps} is not a frame rate in (0, 1000]"),
        ));
    }
    Ok(solve_plan(task, &plan_for(task)?, fps)?.0)
}

/// The keyframed plan of [`attempt`]'s motion for `task`, in its default scene.
fn plan_for(task: Task) -> Result<Plan, MotionError> {
    let frames0 = standing().body_frames();
    let [left, _] = foot_bodies()?;
    let foot = FootGeometry {
        ankle_x_m: frames0[left].pos_m[0],
        ankle_y_m: frames0[left].pos_m[1],
        toe_m: sole_front_m(),
    };
    Ok(match Scene::default_for(task) {
        Scene::BoxJump(b) => box_jump_plan(b, foot),
        Scene::LogWalk(l) => log_walk_plan(l, foot),
        Scene::Backflip(_) => backflip_plan(),
        Scene::Handstand(_) => handstand_plan(),
        Scene::KickTarget(k) => {
            // Plant the left ankle 0.34 m before the pad's face, 0.13 m to the left of its
            // centre line: the right leg, swung through, would reach the pad there.
            let face_x = k.pad_center_m[0] - k.pad_half_size_m[0];
            let plant = [face_x - 0.34, k.pad_center_m[1] + 0.13];
            step_and_wind_up_plan(plant, foot, [2.3, 3.0], 4.1)
        }
        Scene::Football(f) => {
            // Plant the left ankle beside the ball: 0.10 m behind its centre, 0.25 m to its
            // left (the sole's inner edge clears the ball by more than 0.1 m).
            let plant = [f.ball_pos_m[0] - 0.10, f.ball_pos_m[1] + 0.25];
            step_and_wind_up_plan(plant, foot, [2.1, 2.8], 3.9)
        }
        Scene::Flat => {
            return Err(format_error(
                "synthetic attempt",
                "task",
                "flat has no task and so no failed attempt (expected one of: kick-target, \
                 football, backflip, box-jump, handstand, log-walk)",
            ));
        }
    })
}

/// The default pose's left arm: shoulder pitch, roll, yaw, elbow, rad (the right arm mirrors the
/// roll). Arm keys start from it (a unit test checks it against [`pose::DEFAULT_STANDING`]).
const ARM_REST: [f64; 4] = [0.2, 0.2, 0.0, 1.28];

/// The arm joints a plan drives, per arm, in [`Plan::arms`] order; then the wrists, held.
const ARM_JOINTS: [[&str; 7]; 2] = [
    [
        "left_shoulder_pitch_joint",
        "left_shoulder_roll_joint",
        "left_shoulder_yaw_joint",
        "left_elbow_joint",
        "left_wrist_roll_joint",
        "left_wrist_pitch_joint",
        "left_wrist_yaw_joint",
    ],
    [
        "right_shoulder_pitch_joint",
        "right_shoulder_roll_joint",
        "right_shoulder_yaw_joint",
        "right_elbow_joint",
        "right_wrist_roll_joint",
        "right_wrist_pitch_joint",
        "right_wrist_yaw_joint",
    ],
];

/// One keyframed scalar channel: `(time s, value)` keys in increasing time, blended between
/// consecutive keys by the min-jerk profile `10u³ − 15u⁴ + 6u⁵` (zero velocity and acceleration
/// at every key: no velocity jump, and a motion that starts or ends at a key is at rest there),
/// held before the first key and after the last.
#[derive(Debug, Clone, PartialEq)]
struct Track(Vec<(f64, f64)>);

impl Track {
    /// A channel through `keys` (`(time s, value)`, times increasing).
    fn new(keys: &[(f64, f64)]) -> Track {
        Track(keys.to_vec())
    }

    /// A channel that stays at `value`.
    fn constant(value: f64) -> Track {
        Track(vec![(0.0, value)])
    }

    /// The value at `t_s`.
    fn at(&self, t_s: f64) -> f64 {
        let Some(&(t0, v0)) = self.0.first() else {
            return 0.0;
        };
        if t_s <= t0 {
            return v0;
        }
        for w in self.0.windows(2) {
            let ((ta, va), (tb, vb)) = (w[0], w[1]);
            if t_s < tb {
                let u = (t_s - ta) / (tb - ta);
                return va + (vb - va) * u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
            }
        }
        self.0[self.0.len() - 1].1
    }
}

/// Offsets of one foot (its `ankle_roll_link` origin) from where it stands in the default pose.
#[derive(Debug, Clone, PartialEq)]
struct FootTracks {
    /// World x, y, z offset, m. The foot is in support (in contact, flat) while z is 0.
    offset_m: [Track; 3],
    /// Pitch about the world y axis (+: toe down), rad.
    pitch_rad: Track,
}

impl FootTracks {
    /// A foot that stays where it stands.
    fn planted() -> FootTracks {
        FootTracks {
            offset_m: [
                Track::constant(0.0),
                Track::constant(0.0),
                Track::constant(0.0),
            ],
            pitch_rad: Track::constant(0.0),
        }
    }
}

/// The keyframed channels of one attempt, as offsets from the default standing pose.
#[derive(Debug, Clone, PartialEq)]
struct Plan {
    /// Clip length, s (the last keys are held to it).
    duration_s: f64,
    /// Pelvis origin offset, world x, y, z, m: each the sum of its tracks (so the pelvis can
    /// follow a moving foot plus its own motion).
    pelvis_m: [Vec<Track>; 3],
    /// Pelvis pitch about the world y axis (+: leaning forward), rad.
    pelvis_pitch_rad: Track,
    /// Torso (`torso_link`) pitch about the world y axis, rad.
    torso_pitch_rad: Track,
    /// Left, then right foot.
    feet: [FootTracks; 2],
    /// Left, then right arm: shoulder pitch (+: arm back), shoulder roll, shoulder yaw, elbow,
    /// joint angles, rad. The G1's elbow is straight near π/2 (the default 1.28 rad hangs the arm
    /// almost straight); smaller angles bend the forearm forward.
    arms: [[Track; 4]; 2],
}

impl Plan {
    /// Pelvis offset at `t_s`, m.
    fn pelvis_offset_m(&self, t_s: f64) -> [f64; 3] {
        self.pelvis_m
            .each_ref()
            .map(|tracks| tracks.iter().map(|tr| tr.at(t_s)).sum())
    }
}

/// Where a foot stands in the default pose and how far its sole reaches forward.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FootGeometry {
    /// x of the left `ankle_roll_link` origin standing, m (both feet are level).
    ankle_x_m: f64,
    /// y of the left `ankle_roll_link` origin standing, m (the right foot mirrors it).
    ankle_y_m: f64,
    /// Front of the sole ahead of the ankle-roll-link origin, m.
    toe_m: f64,
}

/// Both arms mirrored (the right arm's roll is the left's negated), shoulder yaw 0.
fn mirrored_arms(
    pitch: &[(f64, f64)],
    roll: &[(f64, f64)],
    elbow: &[(f64, f64)],
) -> [[Track; 4]; 2] {
    let neg: Vec<(f64, f64)> = roll.iter().map(|&(t, v)| (t, -v)).collect();
    [
        [
            Track::new(pitch),
            Track::new(roll),
            Track::constant(0.0),
            Track::new(elbow),
        ],
        [
            Track::new(pitch),
            Track::new(&neg),
            Track::constant(0.0),
            Track::new(elbow),
        ],
    ]
}

/// Arms at rest throughout.
fn resting_arms() -> [[Track; 4]; 2] {
    mirrored_arms(
        &[(0.0, ARM_REST[0])],
        &[(0.0, ARM_REST[1])],
        &[(0.0, ARM_REST[3])],
    )
}

/// Box jump (the bundled clip: the person jumped short and hit the box's edge), 3.7 s:
///
/// | t (s) | keyframe | why |
/// |---|---|---|
/// | 0–0.5 | standing at rest | the clip starts at rest in the default pose |
/// | 1.4 | crouch bottom: pelvis 0.19 m lower and 5 cm back, pelvis pitched 0.45 rad and torso 0.55 rad forward, arms swung back straight (shoulder pitch 0.9 rad) | the counter-movement loads the legs and the arms for the jump |
/// | 1.9 | take-off: legs almost straight (pelvis 1 cm under standing height at 2.0 s), arms swinging forward | the feet leave the floor here, flat |
/// | 2.0 | arms forward-up (shoulder pitch −1.5 rad, elbows slightly bent) | the arm swing that lifts the body |
/// | 2.05 | apex: feet 9 cm up, pelvis ≈ 7 cm above its standing height | a small hop, far lower than the 0.3 m box |
/// | 2.2 | touch-down, the feet flat on the floor `hop` forward (0.15 m, or less so the toes land ≥ 0.12 m short of the box edge) | the hop falls short: the failure |
/// | 2.6 | landing absorbed: pelvis 0.17 m low, leaning forward, arms coming down | the knees take the landing |
/// | 3.3 | standing again in front of the box | |
/// | 3.3–3.7 | held | the clip runs past the window's end (2.6 s) by more than 1 s |
fn box_jump_plan(b: g1_model::mjcf::BoxJump, foot: FootGeometry) -> Plan {
    let edge_x = b.box_center_xy_m[0] - b.box_half_size_m[0];
    let hop = (edge_x - 0.12 - (foot.ankle_x_m + foot.toe_m)).clamp(0.0, 0.15);
    // Both feet together: in flight from 1.9 s to 2.2 s, apex at 2.05 s.
    let lift = Track::new(&[(1.9, 0.0), (2.05, 0.09), (2.2, 0.0)]);
    let forward = Track::new(&[(1.9, 0.0), (2.2, hop)]);
    let feet = FootTracks {
        offset_m: [forward.clone(), Track::constant(0.0), lift.clone()],
        pitch_rad: Track::constant(0.0),
    };
    Plan {
        duration_s: 3.7,
        pelvis_m: [
            vec![
                forward,
                Track::new(&[
                    (0.5, 0.0),
                    (1.4, -0.05),
                    (1.9, 0.03),
                    (2.6, -0.03),
                    (3.3, 0.0),
                ]),
            ],
            vec![Track::constant(0.0)],
            // Leg extension (pelvis height over the feet) plus the feet's own lift.
            vec![
                Track::new(&[
                    (0.5, 0.0),
                    (1.4, -0.19),
                    (2.0, -0.01),
                    (2.6, -0.17),
                    (3.3, 0.0),
                ]),
                lift,
            ],
        ],
        pelvis_pitch_rad: Track::new(&[
            (0.5, 0.0),
            (1.4, 0.45),
            (1.9, 0.15),
            (2.05, 0.05),
            (2.6, 0.4),
            (3.3, 0.0),
        ]),
        torso_pitch_rad: Track::new(&[
            (0.5, 0.0),
            (1.4, 0.55),
            (1.9, 0.2),
            (2.05, 0.05),
            (2.6, 0.5),
            (3.3, 0.0),
        ]),
        feet: [feet.clone(), feet],
        arms: mirrored_arms(
            &[
                (0.5, ARM_REST[0]),
                (1.4, 0.9),
                (2.0, -1.5),
                (2.6, -0.3),
                (3.3, ARM_REST[0]),
            ],
            &[(0.0, ARM_REST[1])],
            &[
                (0.5, ARM_REST[3]),
                (1.4, 1.35),
                (2.0, 1.2),
                (2.6, 1.1),
                (3.3, ARM_REST[3]),
            ],
        ),
    }
}

/// Log walk (the bundled clip: the person stepped onto the log and off it after two steps),
/// 4.2 s. The log lies along +x from its start; the feet straddle its width, so the approach
/// must stop before its end face: the last step puts the toes 4 cm short of it. Three short
/// steps (left to half way, right to the end, left beside it), each a weight shift onto the
/// stance foot (pelvis 6 cm towards it) and then a 0.5 s swing lifting the foot 5 cm:
///
/// | t (s) | keyframe |
/// |---|---|
/// | 0–0.3 | standing at rest |
/// | 0.8 | weight over the right foot, pelvis 1.5 cm lower, leaning 0.05 rad forward |
/// | 0.8–1.3 | left swing to half way (apex 1.05 s) |
/// | 1.9 | weight over the left foot, pelvis forward over it |
/// | 1.9–2.4 | right swing to the end position (apex 2.15 s) |
/// | 3.0 | weight over the right foot |
/// | 3.0–3.5 | left swing beside the right (apex 3.25 s) |
/// | 4.0 | standing square in front of the log, upright |
/// | 4.0–4.2 | held (the window ends at 3.0 s) |
fn log_walk_plan(l: g1_model::mjcf::LogWalk, foot: FootGeometry) -> Plan {
    let end = (l.start_xy_m[0] - 0.04 - foot.toe_m - foot.ankle_x_m).max(0.0);
    let mid = 0.5 * end;
    let left = FootTracks {
        offset_m: [
            Track::new(&[(0.8, 0.0), (1.3, mid), (3.0, mid), (3.5, end)]),
            Track::constant(0.0),
            Track::new(&[
                (0.8, 0.0),
                (1.05, 0.05),
                (1.3, 0.0),
                (3.0, 0.0),
                (3.25, 0.05),
                (3.5, 0.0),
            ]),
        ],
        pitch_rad: Track::constant(0.0),
    };
    let right = FootTracks {
        offset_m: [
            Track::new(&[(1.9, 0.0), (2.4, end)]),
            Track::constant(0.0),
            Track::new(&[(1.9, 0.0), (2.15, 0.05), (2.4, 0.0)]),
        ],
        pitch_rad: Track::constant(0.0),
    };
    Plan {
        duration_s: 4.2,
        pelvis_m: [
            vec![Track::new(&[
                (0.8, 0.0),
                (1.3, 0.3 * mid),
                (1.9, mid),
                (2.4, 0.5 * (mid + end)),
                (3.0, 0.95 * end),
                (3.5, end),
            ])],
            vec![Track::new(&[
                (0.3, 0.0),
                (0.8, -0.06),
                (1.3, -0.06),
                (1.9, 0.06),
                (2.4, 0.06),
                (3.0, -0.06),
                (3.5, -0.06),
                (4.0, 0.0),
            ])],
            vec![Track::new(&[
                (0.3, 0.0),
                (0.8, -0.015),
                (3.5, -0.015),
                (4.0, 0.0),
            ])],
        ],
        pelvis_pitch_rad: Track::new(&[(0.3, 0.0), (0.8, 0.05), (3.5, 0.05), (4.0, 0.0)]),
        torso_pitch_rad: Track::constant(0.0),
        feet: [left, right],
        arms: resting_arms(),
    }
}

/// Backflip (the bundled clip: the person did not rotate far enough), 3.5 s — the set-up only:
///
/// | t (s) | keyframe | why |
/// |---|---|---|
/// | 0–0.4 | standing at rest | |
/// | 1.3 | crouch bottom: pelvis 0.20 m lower and 6 cm back, pelvis 0.45 rad and torso 0.5 rad forward, arms swung back straight (shoulder pitch 1.0 rad) | the counter-movement |
/// | 2.0 | extended: pelvis back at standing height, chest up (torso 0.15 rad back), arms swung forward and overhead, straight (shoulder pitch −2.6 rad) | the upward arm swing that would start the flip, inside the window [1.8, 2.4] s |
/// | 2.0–3.5 | held, feet flat: no flip | |
fn backflip_plan() -> Plan {
    Plan {
        duration_s: 3.5,
        pelvis_m: [
            vec![Track::new(&[(0.4, 0.0), (1.3, -0.06), (2.0, -0.01)])],
            vec![Track::constant(0.0)],
            vec![Track::new(&[(0.4, 0.0), (1.3, -0.20), (2.0, -0.005)])],
        ],
        pelvis_pitch_rad: Track::new(&[(0.4, 0.0), (1.3, 0.45), (2.0, -0.05)]),
        torso_pitch_rad: Track::new(&[(0.4, 0.0), (1.3, 0.5), (2.0, -0.15)]),
        feet: [FootTracks::planted(), FootTracks::planted()],
        arms: mirrored_arms(
            &[(0.4, ARM_REST[0]), (1.3, 1.0), (2.0, -2.6)],
            &[(0.4, ARM_REST[1]), (2.0, 0.25)],
            &[(0.4, ARM_REST[3]), (1.3, 1.35), (2.0, 1.45)],
        ),
    }
}

/// Handstand (the bundled clip: the person kicked up but fell back to the feet), 3.9 s — the
/// reach towards the hand patch, before any kick-up:
///
/// | t (s) | keyframe | why |
/// |---|---|---|
/// | 0–0.4 | standing at rest | |
/// | 1.2 | arms raised overhead, straight (shoulder pitch −2.6 rad) | a handstand entry starts with the arms up |
/// | 2.7 | forward lean: pelvis pitched 1.0 rad and 0.18 m lower, hips 0.10 m back, torso 1.45 rad forward, arms straight, pointing at the floor ahead of the feet (shoulder pitch −1.55 rad), the hands above the patch | reaching down for the patch, at the end of the window [2.5, 2.8] s |
/// | 2.7–3.9 | held, the hands short of the patch, the feet flat | no handstand |
fn handstand_plan() -> Plan {
    Plan {
        duration_s: 3.9,
        pelvis_m: [
            vec![Track::new(&[(1.2, 0.0), (2.7, -0.10)])],
            vec![Track::constant(0.0)],
            vec![Track::new(&[(1.2, 0.0), (2.7, -0.18)])],
        ],
        pelvis_pitch_rad: Track::new(&[(1.2, 0.0), (2.7, 1.0)]),
        torso_pitch_rad: Track::new(&[(1.2, 0.0), (2.7, 1.45)]),
        feet: [FootTracks::planted(), FootTracks::planted()],
        arms: mirrored_arms(
            &[(0.4, ARM_REST[0]), (1.2, -2.6), (2.7, -1.55)],
            &[(0.4, ARM_REST[1]), (1.2, 0.15)],
            &[(0.4, ARM_REST[3]), (1.2, 1.45)],
        ),
    }
}

/// The approach and wind-up of a right-footed kick (kick target: the person lost balance at
/// the strike; football: the person mis-hit the ball), `duration_s` long: the left foot steps
/// to `plant_xy_m` (its ankle-roll-link origin, world), the weight moves onto it, the right leg
/// swings back over `wind_up_s`, and that wind-up is held — no strike, no contact.
///
/// | t (s) | keyframe |
/// |---|---|
/// | 0–0.4 | standing at rest |
/// | 0.9 | weight over the right foot (pelvis 7 cm right, 2 cm lower) |
/// | 0.9–1.5 | left step to the plant point, 6 cm lift (apex 1.2 s); the pelvis starts forward |
/// | `wind_up_s[0]` | weight onto the left foot: pelvis 5 cm lower, 70 % of the way to it in x and 5 cm inside it in y (the right foot, still planted, limits how far it can go) |
/// | `wind_up_s[1]` | wind-up: right ankle 0.42 m behind the left and 0.22 m up, foot 0.7 rad toe-down; pelvis forward over the left foot, leaning 0.2 rad forward, left arm out (roll 0.8 rad) and forward, right arm back — the end of the PONR window (kick target [2.4, 3.0] s: 2.3–3.0 s; football [2.2, 2.8] s: 2.1–2.8 s) |
/// | to the end | held on the left foot, > 1 s |
fn step_and_wind_up_plan(
    plant_xy_m: [f64; 2],
    foot: FootGeometry,
    wind_up_s: [f64; 2],
    duration_s: f64,
) -> Plan {
    let [ws, we] = wind_up_s;
    let step = [
        plant_xy_m[0] - foot.ankle_x_m,
        plant_xy_m[1] - foot.ankle_y_m,
    ];
    let left = FootTracks {
        offset_m: [
            Track::new(&[(0.9, 0.0), (1.5, step[0])]),
            Track::new(&[(0.9, 0.0), (1.5, step[1])]),
            Track::new(&[(0.9, 0.0), (1.2, 0.06), (1.5, 0.0)]),
        ],
        pitch_rad: Track::constant(0.0),
    };
    // The right ankle ends 0.42 m behind the plant ankle.
    let back = plant_xy_m[0] - 0.42 - foot.ankle_x_m;
    let right = FootTracks {
        offset_m: [
            Track::new(&[(ws, 0.0), (we, back)]),
            Track::new(&[(ws, 0.0), (we, 0.02)]),
            Track::new(&[(ws, 0.0), (we, 0.22)]),
        ],
        pitch_rad: Track::new(&[(ws, 0.0), (we, 0.7)]),
    };
    let over_left_y = plant_xy_m[1] - 0.05;
    Plan {
        duration_s,
        pelvis_m: [
            vec![Track::new(&[
                (0.9, 0.0),
                (1.5, 0.35 * step[0]),
                (ws, 0.7 * step[0]),
                (we, step[0] + 0.03),
            ])],
            vec![Track::new(&[
                (0.4, 0.0),
                (0.9, -0.07),
                (1.5, -0.07),
                (ws, over_left_y),
            ])],
            vec![Track::new(&[
                (0.4, 0.0),
                (0.9, -0.02),
                (ws, -0.05),
                (we, -0.05),
            ])],
        ],
        pelvis_pitch_rad: Track::new(&[(0.4, 0.0), (ws, 0.05), (we, 0.2)]),
        torso_pitch_rad: Track::new(&[(0.4, 0.0), (ws, 0.05), (we, 0.15)]),
        feet: [left, right],
        arms: [
            [
                Track::new(&[(ws, ARM_REST[0]), (we, -0.3)]),
                Track::new(&[(ws, ARM_REST[1]), (we, 0.8)]),
                Track::constant(0.0),
                Track::new(&[(ws, ARM_REST[3]), (we, 0.9)]),
            ],
            [
                Track::new(&[(ws, ARM_REST[0]), (we, 0.5)]),
                Track::new(&[(ws, -ARM_REST[1]), (we, -0.3)]),
                Track::constant(0.0),
                Track::new(&[(ws, ARM_REST[3]), (we, 1.0)]),
            ],
        ],
    }
}

/// The default standing configuration.
fn standing() -> Config {
    Config {
        pelvis_in_world_m: pose::DEFAULT_STANDING.pelvis_in_world_m,
        pelvis_quat_wxyz: pose::DEFAULT_STANDING.pelvis_quat_wxyz,
        q_rad: pose::DEFAULT_STANDING.q_rad,
    }
}

fn body(name: &str) -> Result<usize, MotionError> {
    body_index(name).ok_or_else(|| format_error("g1-model", name, "no such body"))
}

/// The left and right `ankle_roll_link` indices.
fn foot_bodies() -> Result<[usize; 2], MotionError> {
    Ok([
        body("left_ankle_roll_link")?,
        body("right_ankle_roll_link")?,
    ])
}

/// How far the sole reaches ahead of the `ankle_roll_link` origin, m: the front of the foot
/// colliders (capsule end plus radius).
fn sole_front_m() -> f64 {
    COLLIDERS
        .iter()
        .filter(|c| c.kind == ColliderKind::Foot)
        .map(|c| match c.shape {
            Shape::Capsule {
                radius_m,
                from_m,
                to_m,
            } => from_m[0].max(to_m[0]) + radius_m,
            Shape::Sphere { radius_m, center_m } => center_m[0] + radius_m,
        })
        .fold(0.0, f64::max)
}

/// A standing orientation pitched about the world y axis by `pitch_rad`.
fn pitched(standing_wxyz: [f64; 4], pitch_rad: f64) -> [f64; 4] {
    g1_model::kinematics::quat_mul(
        &crate::rotation::quat_from_axis_angle([0.0, pitch_rad, 0.0]),
        &standing_wxyz,
    )
}

/// How far one solved frame is from its targets.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Residual {
    /// Left and right foot position error, m.
    feet_m: [f64; 2],
    /// Left and right foot orientation error, rad.
    feet_rad: [f64; 2],
    /// Pelvis position error, m.
    pelvis_m: f64,
    /// Pelvis orientation error, rad.
    pelvis_rad: f64,
    /// Torso orientation error, rad.
    torso_rad: f64,
}

/// Solve a plan frame by frame through the G1 IK (see [`attempt`]), with each frame's
/// distance from its targets.
fn solve_plan(
    task: Task,
    plan: &Plan,
    fps: f64,
) -> Result<(Reference, Vec<Residual>), MotionError> {
    let stand = standing();
    let frames0 = stand.body_frames();
    let feet = foot_bodies()?;
    let (pelvis, torso) = (body("pelvis")?, body("torso_link")?);
    let joint = |n: &str| {
        JOINTS
            .iter()
            .position(|j| j.name == n)
            .ok_or_else(|| format_error("g1-model", n, "no such joint"))
    };
    let mut arm_joints = [[0usize; 7]; 2];
    for (ids, names) in arm_joints.iter_mut().zip(&ARM_JOINTS) {
        for (id, name) in ids.iter_mut().zip(names) {
            *id = joint(name)?;
        }
    }
    // At least the planned length, whatever the frame rate.
    let n = (plan.duration_s * fps - 1e-9).ceil() as usize + 1;
    let settings = ik::Settings {
        iterations: 50,
        ..ik::Settings::default()
    };
    let range = ik::joint_bounds(None, &settings);
    let mut prev = stand;
    let mut poses: Vec<Pose> = Vec::with_capacity(n);
    let mut contacts = Vec::with_capacity(n);
    let mut residuals = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 / fps;
        let mut targets: Vec<Target> = Vec::with_capacity(4);
        let mut contact = [false; 2];
        for (side, (foot, &b)) in plan.feet.iter().zip(&feet).enumerate() {
            let d = foot.offset_m.each_ref().map(|tr| tr.at(t));
            contact[side] = d[2] <= 0.0;
            let p0 = frames0[b].pos_m;
            targets.push(Target {
                body: b,
                point_in_body_m: [0.0; 3],
                position: Some(([p0[0] + d[0], p0[1] + d[1], p0[2] + d[2]], [10.0; 3])),
                orientation: Some((
                    pitched(frames0[b].quat_wxyz, foot.pitch_rad.at(t)),
                    if contact[side] { 10.0 } else { 2.0 },
                )),
                floor: None,
            });
        }
        let d = plan.pelvis_offset_m(t);
        let p0 = stand.pelvis_in_world_m;
        targets.push(Target {
            body: pelvis,
            point_in_body_m: [0.0; 3],
            position: Some(([p0[0] + d[0], p0[1] + d[1], p0[2] + d[2]], [10.0; 3])),
            orientation: Some((
                pitched(stand.pelvis_quat_wxyz, plan.pelvis_pitch_rad.at(t)),
                10.0,
            )),
            floor: None,
        });
        targets.push(Target {
            body: torso,
            point_in_body_m: [0.0; 3],
            position: None,
            orientation: Some((
                pitched(frames0[torso].quat_wxyz, plan.torso_pitch_rad.at(t)),
                1.0,
            )),
            floor: None,
        });
        // The arms follow their keyframed angles (clamped to the joint ranges), the wrists stay
        // at their default: both pinned through the bounds.
        let mut bounds = range;
        for (tracks, ids) in plan.arms.iter().zip(&arm_joints) {
            for (i, &j) in ids.iter().enumerate() {
                let (lo, hi) = range[j];
                let v = tracks.get(i).map_or(stand.q_rad[j], |tr| tr.at(t));
                let v = v.clamp(lo, hi);
                bounds[j] = (v, v);
            }
        }
        let out = ik::solve(&prev, &prev, &targets, &bounds, &settings);
        prev = out.config;
        let c = out.config;
        let frames = c.body_frames();
        let miss = |t: &Target| {
            let f = &frames[t.body];
            let dp = t.position.map_or(0.0, |(p, _)| {
                (0..3)
                    .map(|i| (p[i] - f.pos_m[i]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            });
            let dr = t.orientation.map_or(0.0, |(q, _)| {
                let e = ik::rotation_error(q, f.quat_wxyz);
                (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
            });
            (dp, dr)
        };
        let (lf, rf, pv, to) = (
            miss(&targets[0]),
            miss(&targets[1]),
            miss(&targets[2]),
            miss(&targets[3]),
        );
        residuals.push(Residual {
            feet_m: [lf.0, rf.0],
            feet_rad: [lf.1, rf.1],
            pelvis_m: pv.0,
            pelvis_rad: pv.1,
            torso_rad: to.1,
        });
        poses.push((c.pelvis_in_world_m, c.pelvis_quat_wxyz, c.q_rad));
        contacts.push(contact);
    }
    let source = format!(
        "synthetic {} attempt (keyframed prefix through the G1 IK, not a human video)",
        task.name()
    );
    let mut r = Reference::from_poses(fps, &source, &poses, ContactRule::default())?;
    for (f, c) in r.frames.iter_mut().zip(contacts) {
        f.foot_contact = c;
    }
    Ok((r, residuals))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crouch_keeps_the_feet_planted_and_reaches_its_depth() {
        let r = crouch(2.5, 0.15, 30.0).unwrap();
        assert_eq!(r.frames.len(), 76);
        let z0 = r.frames[0].pelvis_in_world_m[2];
        let zmid = r.frames[37].pelvis_in_world_m[2];
        assert!((z0 - zmid - 0.15).abs() < 2e-3, "{z0} {zmid}");
        for f in &r.frames {
            for (k, b) in [4, 5].iter().enumerate() {
                let d = f.bodies_in_world_m[*b][0] - r.frames[0].bodies_in_world_m[*b][0];
                assert!(d.abs() < 2e-3, "foot {k} slid {d}");
            }
        }
        // Sampling between frames interpolates; velocities are finite and small at the ends.
        let mid = r.sample(0.5 / 30.0);
        assert!(
            mid.pelvis_in_world_m[2] <= z0
                && mid.pelvis_in_world_m[2] >= r.frames[1].pelvis_in_world_m[2]
        );
        let (lin, ang) = r.root_velocity(1.25);
        assert!(
            lin[2].abs() < 1e-2 && ang.iter().all(|w| w.abs() < 1e-3),
            "{lin:?} {ang:?}"
        );
        let (lin, _) = r.root_velocity(0.6);
        assert!(lin[2] < -0.05, "going down at 0.6 s: {lin:?}");
    }

    use crate::RefFrame;
    use g1_model::mjcf;

    const TASKS: [Task; 6] = [
        Task::BoxJump,
        Task::LogWalk,
        Task::Backflip,
        Task::Handstand,
        Task::KickTarget,
        Task::Football,
    ];
    const FPS: f64 = 30.0;

    fn solved(task: Task) -> (Reference, Vec<Residual>) {
        solve_plan(task, &plan_for(task).unwrap(), FPS).unwrap()
    }

    fn frame_at(r: &Reference, t_s: f64) -> &RefFrame {
        &r.frames[(t_s * r.fps).round() as usize]
    }

    fn config(f: &RefFrame) -> Config {
        Config {
            pelvis_in_world_m: f.pelvis_in_world_m,
            pelvis_quat_wxyz: f.pelvis_quat_wxyz,
            q_rad: f.q_rad,
        }
    }

    /// The two `ankle_roll_link` origins of a frame, world, m.
    fn ankles(f: &RefFrame) -> [[f64; 3]; 2] {
        let frames = config(f).body_frames();
        foot_bodies().unwrap().map(|b| frames[b].pos_m)
    }

    /// Points on the bottom, front and back of every sole capsule of both feet, world, m.
    fn sole_points(f: &RefFrame) -> Vec<[f64; 3]> {
        let frames = config(f).body_frames();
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

    #[test]
    fn arm_rest_is_the_default_pose() {
        let q = pose::DEFAULT_STANDING.q_rad;
        for (side, names) in ARM_JOINTS.iter().enumerate() {
            for (i, name) in names.iter().take(4).enumerate() {
                let j = JOINTS.iter().position(|s| s.name == *name).unwrap();
                let sign = if side == 1 && i == 1 { -1.0 } else { 1.0 };
                assert!((q[j] - sign * ARM_REST[i]).abs() < 1e-12, "{name}");
            }
        }
    }

    #[test]
    fn a_track_passes_its_keys_at_rest_and_holds_its_ends() {
        let tr = Track::new(&[(1.0, 0.0), (2.0, 1.0), (3.0, -1.0)]);
        for (t, v) in [
            (0.0, 0.0),
            (1.0, 0.0),
            (1.5, 0.5),
            (2.0, 1.0),
            (3.0, -1.0),
            (9.0, -1.0),
        ] {
            assert!((tr.at(t) - v).abs() < 1e-12, "{t}: {}", tr.at(t));
        }
        let h = 1e-6;
        let speed = |t: f64| (tr.at(t + h) - tr.at(t - h)) / (2.0 * h);
        for t in [1.0, 2.0, 3.0] {
            assert!(speed(t).abs() < 1e-5, "moving at the key {t}: {}", speed(t));
        }
        // Min-jerk peak speed: 15/8 of the mean.
        assert!((speed(1.5) - 1.875).abs() < 1e-5 && (speed(2.5) + 3.75).abs() < 1e-5);
        assert!((Track::constant(0.3).at(5.0) - 0.3).abs() < 1e-15);
    }

    #[test]
    fn every_plan_starts_at_rest_in_the_default_pose_and_its_keys_run_forward() {
        for task in TASKS {
            let plan = plan_for(task).unwrap();
            let mut tracks: Vec<&Track> = plan.pelvis_m.iter().flatten().collect();
            tracks.extend([&plan.pelvis_pitch_rad, &plan.torso_pitch_rad]);
            for f in &plan.feet {
                tracks.extend(f.offset_m.iter().chain([&f.pitch_rad]));
            }
            tracks.extend(plan.arms.iter().flatten());
            for tr in tracks {
                let keys = &tr.0;
                assert!(
                    keys.windows(2).all(|w| w[1].0 > w[0].0),
                    "{task}: keys out of order: {keys:?}"
                );
                // Nothing moves in the first 0.3 s, and the final pose is held ≥ 0.2 s.
                assert!(keys.len() == 1 || keys[0].0 >= 0.3, "{task}: {keys:?}");
                assert!(keys[keys.len() - 1].0 <= plan.duration_s - 0.2, "{task}");
            }
            assert!(plan.pelvis_offset_m(0.0).iter().all(|d| d.abs() < 1e-15));
            assert!(plan.pelvis_pitch_rad.at(0.0).abs() < 1e-15);
            assert!(plan.torso_pitch_rad.at(0.0).abs() < 1e-15);
            for f in &plan.feet {
                assert!(f.offset_m.iter().all(|tr| tr.at(0.0).abs() < 1e-15));
                assert!(f.pitch_rad.at(0.0).abs() < 1e-15);
            }
            for (side, arm) in plan.arms.iter().enumerate() {
                for (i, tr) in arm.iter().enumerate() {
                    let sign = if side == 1 && i == 1 { -1.0 } else { 1.0 };
                    assert!((tr.at(0.0) - sign * ARM_REST[i]).abs() < 1e-15, "{task}");
                }
            }
        }
    }

    #[test]
    fn the_ik_meets_every_keyframed_target() {
        for task in TASKS {
            let (r, res) = solved(task);
            for (k, e) in res.iter().enumerate() {
                assert!(
                    e.feet_m.iter().all(|d| *d < 1e-3) && e.pelvis_m < 1e-3,
                    "{task} frame {k}: {e:?}"
                );
                assert!(
                    e.feet_rad.iter().all(|d| *d < 0.01)
                        && e.pelvis_rad < 0.01
                        && e.torso_rad < 0.02,
                    "{task} frame {k}: {e:?}"
                );
            }
            // The first frame is the default standing pose.
            let f0 = &r.frames[0];
            let stand = standing();
            assert!(
                (0..3).all(|i| (f0.pelvis_in_world_m[i] - stand.pelvis_in_world_m[i]).abs() < 1e-9)
            );
            assert!((0..NUM_JOINTS).all(|j| (f0.q_rad[j] - stand.q_rad[j]).abs() < 1e-9));
            assert!(
                f0.dq_rad_s.iter().all(|v| v.abs() < 1e-9),
                "{task} not at rest"
            );
        }
    }

    #[test]
    fn the_attempts_move_as_keyframed() {
        let z0 = pose::DEFAULT_STANDING.pelvis_in_world_m[2];
        let plan = plan_for(Task::BoxJump).unwrap();
        let foot_x0 = ankles(&solved(Task::LogWalk).0.frames[0])[0][0];

        // Box jump: crouch depth, a flight with both feet off the floor and the pelvis above
        // its standing height, a landing 0.15 m forward.
        let (r, _) = solved(Task::BoxJump);
        let crouch = frame_at(&r, 1.4).pelvis_in_world_m[2];
        assert!((z0 - 0.19 - crouch).abs() < 3e-3, "crouch at {crouch}");
        let apex = frame_at(&r, 2.05);
        assert_eq!(apex.foot_contact, [false, false]);
        assert!(
            apex.pelvis_in_world_m[2] > z0 + 0.05,
            "apex {:?}",
            apex.pelvis_in_world_m
        );
        assert!(ankles(apex).iter().all(|a| a[2] > 0.035 + 0.08));
        let hop = plan.feet[0].offset_m[0].at(10.0);
        assert!((hop - 0.15).abs() < 1e-12);
        let last = &r.frames[r.frames.len() - 1];
        assert_eq!(last.foot_contact, [true, true]);
        for a in ankles(last) {
            assert!((a[0] - foot_x0 - hop).abs() < 1e-3 && (a[2] - 0.035).abs() < 1e-3);
        }

        // Log walk: three steps, both feet 0.144 m forward at the end.
        let (r, _) = solved(Task::LogWalk);
        let lifts: usize = (0..2)
            .map(|s| {
                r.frames
                    .windows(2)
                    .filter(|w| w[0].foot_contact[s] && !w[1].foot_contact[s])
                    .count()
            })
            .sum();
        assert_eq!(lifts, 3, "three steps");
        for a in ankles(&r.frames[r.frames.len() - 1]) {
            assert!((a[0] - foot_x0 - 0.144).abs() < 2e-3, "{a:?}");
        }

        // Backflip: crouch, then the arms overhead, the feet never leaving the floor.
        let (r, _) = solved(Task::Backflip);
        let crouch = frame_at(&r, 1.3);
        assert!((z0 - 0.20 - crouch.pelvis_in_world_m[2]).abs() < 3e-3);
        for palm in [2, 3] {
            // Arms back at the crouch, overhead at the extension.
            assert!(crouch.bodies_in_world_m[palm][0] < crouch.pelvis_in_world_m[0] - 0.2);
            let up = frame_at(&r, 2.0);
            assert!(up.bodies_in_world_m[palm][2] > up.bodies_in_world_m[1][2] + 0.5);
        }
        assert!(r.frames.iter().all(|f| f.foot_contact == [true, true]));

        // Handstand: the hands low, ahead of the feet, over the patch but not on it.
        let (r, _) = solved(Task::Handstand);
        let Scene::Handstand(patch) = Scene::default_for(Task::Handstand) else {
            unreachable!()
        };
        let end = &r.frames[r.frames.len() - 1];
        for palm in [2, 3] {
            let p = end.bodies_in_world_m[palm];
            assert!(p[2] < end.pelvis_in_world_m[2] - 0.3, "{p:?}");
            assert!(p[2] > 2.0 * patch.patch_half_size_m[2] + 0.1, "{p:?}");
            assert!(
                (p[0] - patch.patch_center_xy_m[0]).abs() < patch.patch_half_size_m[0],
                "{p:?}"
            );
        }

        // Kick and football: a step forward, then the right foot behind the left, in the air.
        for (task, plant_x) in [(Task::KickTarget, 0.18), (Task::Football, 0.20)] {
            let (r, _) = solved(task);
            let end = &r.frames[r.frames.len() - 1];
            let [l, rt] = ankles(end);
            assert!((l[0] - plant_x).abs() < 1e-3, "{task}: {l:?}");
            assert!((rt[0] - (l[0] - 0.42)).abs() < 2e-3, "{task}: {rt:?}");
            assert!((rt[2] - 0.035 - 0.22).abs() < 2e-3, "{task}: {rt:?}");
            assert_eq!(end.foot_contact, [true, false]);
            assert!(end.pelvis_in_world_m[0] > 0.2, "{task}: moved forward");
        }
    }

    #[test]
    fn the_feet_stay_on_the_floor_and_clear_of_the_objects() {
        for task in TASKS {
            let (r, _) = solved(task);
            let scene = Scene::default_for(task);
            let mut start: [Option<[f64; 3]>; 2] = [None; 2];
            for (k, f) in r.frames.iter().enumerate() {
                for p in sole_points(f) {
                    assert!(p[2] >= -5e-3, "{task} frame {k}: sole at {p:?}");
                    match scene {
                        mjcf::Scene::BoxJump(b) => {
                            let over = (p[0] - b.box_center_xy_m[0]).abs() <= b.box_half_size_m[0]
                                && (p[1] - b.box_center_xy_m[1]).abs() <= b.box_half_size_m[1];
                            assert!(!over, "{task} frame {k}: a foot over the box at {p:?}");
                        }
                        mjcf::Scene::LogWalk(l) => {
                            assert!(p[0] < l.start_xy_m[0] - 0.03, "{task} frame {k}: {p:?}");
                        }
                        mjcf::Scene::KickTarget(t) => {
                            let face = t.pad_center_m[0] - t.pad_half_size_m[0];
                            assert!(p[0] < face - 0.1, "{task} frame {k}: {p:?}");
                        }
                        mjcf::Scene::Football(b) => {
                            let c = b.ball_pos_m;
                            let d = ((p[0] - c[0]).powi(2)
                                + (p[1] - c[1]).powi(2)
                                + (p[2] - c[2]).powi(2))
                            .sqrt();
                            assert!(d > b.ball_radius_m + 0.05, "{task} frame {k}: {p:?}");
                        }
                        _ => {}
                    }
                }
                for (j, q) in f.q_rad.iter().enumerate() {
                    let (lo, hi) = JOINTS[j].range_rad;
                    assert!(
                        *q >= lo - 1e-9 && *q <= hi + 1e-9,
                        "{task}: {}",
                        JOINTS[j].name
                    );
                }
                // A foot in support is flat on the floor and does not slide.
                let a = ankles(f);
                for side in 0..2 {
                    if f.foot_contact[side] {
                        let s = *start[side].get_or_insert(a[side]);
                        let slide =
                            ((a[side][0] - s[0]).powi(2) + (a[side][1] - s[1]).powi(2)).sqrt();
                        assert!(slide < 1e-3, "{task} frame {k}: foot {side} slid {slide}");
                        assert!((a[side][2] - 0.035).abs() < 1e-3, "{task} frame {k}");
                    } else {
                        start[side] = None;
                    }
                }
            }
        }
    }

    #[test]
    fn the_attempts_have_no_velocity_jumps() {
        // A velocity jump shows as an acceleration growing with the frame rate; a smooth motion's
        // finite-difference acceleration converges.
        let worst = |r: &Reference| {
            r.frames
                .windows(2)
                .flat_map(|w| {
                    (0..NUM_JOINTS).map(move |j| (w[1].dq_rad_s[j] - w[0].dq_rad_s[j]).abs())
                })
                .fold(0.0f64, f64::max)
                * r.fps
        };
        for task in TASKS {
            let plan = plan_for(task).unwrap();
            let coarse = worst(&solve_plan(task, &plan, 60.0).unwrap().0);
            let fine = worst(&solve_plan(task, &plan, 240.0).unwrap().0);
            assert!(
                fine < 1.2 * coarse + 2.0 && fine < 100.0,
                "{task}: {coarse} rad/s² at 60 fps, {fine} at 240"
            );
        }
    }

    #[test]
    fn attempts_are_deterministic_labelled_and_refuse_flat() {
        for task in TASKS {
            let a = attempt(task, FPS).unwrap();
            let b = attempt(task, FPS).unwrap();
            assert_eq!(a.to_bytes().unwrap(), b.to_bytes().unwrap(), "{task}");
            assert!(a.source.starts_with(&format!("synthetic {task} attempt")));
            assert!(a.source.contains("keyframed prefix"), "{}", a.source);
            let plan = plan_for(task).unwrap();
            assert!(a.duration_s() >= plan.duration_s - 1e-9);
            assert_eq!(a.frames.len(), (plan.duration_s * FPS).round() as usize + 1);
            let odd = attempt(task, 47.0).unwrap();
            assert!(odd.fps == 47.0 && odd.duration_s() >= plan.duration_s);
        }
        let e = attempt(Task::Flat, FPS).unwrap_err().to_string();
        assert!(e.contains("flat"), "{e}");
        for fps in [0.0, -30.0, f64::NAN, f64::INFINITY, 5000.0] {
            assert!(attempt(Task::Backflip, fps).is_err(), "{fps}");
        }
    }
}
