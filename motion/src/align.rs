//! Scene alignment: place a retargeted motion relative to its task's object.
//!
//! Every scene has an **anchor** on its object, in the floor plane: the box's near face, the
//! log's start, the ball, the kick pad, the landing region's centre, the hand patch's centre. In
//! the default scenes the robot starts at the origin facing +x, the object in front of (or, for
//! the backflip, behind) it. A motion is placed by a planar rigid transform (a yaw about z, then
//! a translation), chosen in one of two ways ([`Anchor`]):
//!
//! - `Start`: the motion's initial heading (its pelvis yaw over the first half second) is
//!   turned to +x and its first pelvis position is put at the scene's start, which keeps its
//!   offset from the anchor when the object is moved ([`with_anchor_xy`]); the motion then
//!   approaches the object as the human approached their own.
//! - `Event`: the heading as above, but translated so that a tracked body (e.g. the kicking
//!   foot, the hands of a handstand) is over the anchor at a given frame: the moment of contact
//!   in the human's motion happens where the object is.
//!
//! ## Placement and grounding together
//!
//! Feet must plant on what is under them in the scene (the floor, the box top, the log), so the
//! retargeter has to know where the motion will be placed before it solves, while the placement
//! is defined on the retargeted robot (its pelvis heading and start, or a tracked body at an
//! event frame). [`retarget_in_scene`] resolves this by a fixed-point iteration on the placement:
//!
//! 1. A first pass retargets on the flat floor (the human's own frame, flat floor-drift removal),
//!    and [`placement`] is measured on it, exactly as a flat scene always did.
//! 2. Each further pass removes the floor drift and retargets again from the original human,
//!    this time seeing the scene's surfaces through that placement
//!    ([`crate::retarget::Ground`]), and measures the placement again on the result. The passes
//!    stop when the placement moves by less than [`PLACEMENT_TOLERANCE_M`] /
//!    [`PLACEMENT_TOLERANCE_RAD`] (at most [`MAX_SCENE_PASSES`]); the placement the last pass
//!    was grounded on is applied, so the feet stand exactly on the surfaces the IK saw and the
//!    anchor (a start, an event body) is off by less than the tolerance — exactly on it in a
//!    scene without raised surfaces.
//!
//! Why this way, rather than placing from the human's keypoints or placing once: the placement
//! is a property of the robot's motion (the G1's pelvis does not sit on the scaled human's, and
//! a tracked foot is a G1 site), so predicting it from the human is off by centimetres — too
//! much at a box edge — while a retargeted pass gives it exactly. The retargeter stays in the
//! human's frame and looks the scene up through the placement, instead of retargeting a rotated
//! copy of the human: the solve is the same up to rounding, and a scene without raised
//! surfaces (flat, kick-target, football, backflip) gives a second pass bit for bit equal to the
//! first, so flat scenes keep their results exactly. The grounding changes the robot's placement
//! measure only slightly (feet on a box top move the pelvis by millimetres), so the iteration
//! settles in one or two scene passes; the cost is one flat pass more than the scene passes
//! (the real 312-frame clip: about 0.2 s a pass, release build).

use g1_model::mjcf::Scene;

use crate::human::HumanKeypoints;
use crate::retarget::{self, Ground, Placement, Retargeted, Settings};
use crate::rotation::{quat_from_yaw, yaw_of};
use crate::{MotionError, TRACKED_BODIES, format_error};

/// How to place a motion in its scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Anchor {
    /// First frame at the scene's start, facing +x.
    Start,
    /// Tracked body `body` ([`TRACKED_BODIES`] index) over the anchor at frame `frame`.
    Event {
        /// Frame index.
        frame: usize,
        /// Index into [`TRACKED_BODIES`].
        body: usize,
    },
}

impl Anchor {
    /// Parse `start` or `event:FRAME:BODY` (BODY one of [`TRACKED_BODIES`]).
    pub fn parse(s: &str) -> Result<Anchor, MotionError> {
        if s == "start" {
            return Ok(Anchor::Start);
        }
        let parts: Vec<&str> = s.split(':').collect();
        match parts.as_slice() {
            ["event", frame, body] => {
                let frame = frame.parse().map_err(|_| {
                    format_error(
                        "--align",
                        "frame",
                        format!("`{frame}` is not a frame index"),
                    )
                })?;
                let body = TRACKED_BODIES
                    .iter()
                    .position(|b| b == body)
                    .ok_or_else(|| {
                        format_error(
                            "--align",
                            "body",
                            format!("`{body}` is not one of {TRACKED_BODIES:?}"),
                        )
                    })?;
                Ok(Anchor::Event { frame, body })
            }
            _ => Err(format_error(
                "--align",
                "mode",
                format!("`{s}`: expected `start` or `event:FRAME:BODY`"),
            )),
        }
    }
}

/// The scene's anchor in the floor plane, m.
pub fn anchor_xy(scene: &Scene) -> [f64; 2] {
    match scene {
        Scene::Flat => [0.0, 0.0],
        Scene::KickTarget(k) => [k.pad_center_m[0] - k.pad_half_size_m[0], k.pad_center_m[1]],
        Scene::Football(f) => [f.ball_pos_m[0], f.ball_pos_m[1]],
        Scene::Backflip(b) => [b.landing_center_m[0], b.landing_center_m[1]],
        Scene::BoxJump(b) => [
            b.box_center_xy_m[0] - b.box_half_size_m[0],
            b.box_center_xy_m[1],
        ],
        Scene::Handstand(h) => h.patch_center_xy_m,
        Scene::LogWalk(l) => l.start_xy_m,
    }
}

/// The scene with its object moved so the anchor is at `xy` (the task's file gives the object
/// position); the goal of the football scene moves with the ball.
pub fn with_anchor_xy(scene: &Scene, xy: [f64; 2]) -> Scene {
    let a = anchor_xy(scene);
    let d = [xy[0] - a[0], xy[1] - a[1]];
    let mut s = *scene;
    match &mut s {
        Scene::Flat => {}
        Scene::KickTarget(k) => {
            k.pad_center_m[0] += d[0];
            k.pad_center_m[1] += d[1];
        }
        Scene::Football(f) => {
            for p in [&mut f.ball_pos_m, &mut f.goal_center_m] {
                p[0] += d[0];
                p[1] += d[1];
            }
        }
        Scene::Backflip(b) => {
            b.landing_center_m[0] += d[0];
            b.landing_center_m[1] += d[1];
        }
        Scene::BoxJump(b) => {
            b.box_center_xy_m[0] += d[0];
            b.box_center_xy_m[1] += d[1];
        }
        Scene::Handstand(h) => {
            h.patch_center_xy_m[0] += d[0];
            h.patch_center_xy_m[1] += d[1];
        }
        Scene::LogWalk(l) => {
            l.start_xy_m[0] += d[0];
            l.start_xy_m[1] += d[1];
        }
    }
    s
}

fn transform(p: &Placement, v: [f64; 3]) -> [f64; 3] {
    let (s, c) = p.yaw_rad.sin_cos();
    [
        c * v[0] - s * v[1] + p.translation_m[0],
        s * v[0] + c * v[1] + p.translation_m[1],
        v[2] + p.translation_m[2],
    ]
}

/// Compose: first `a`, then `b`.
fn then(a: &Placement, b: &Placement) -> Placement {
    Placement {
        yaw_rad: a.yaw_rad + b.yaw_rad,
        translation_m: transform(b, a.translation_m),
    }
}

/// Apply a placement to a retargeting result (reference, human, targets). The result is then in
/// the scene's world, so its [`Ground`] sees the scene directly (identity placement).
pub fn apply(rt: &mut Retargeted, p: &Placement) {
    rt.ground.placement = Placement::IDENTITY;
    let yaw_q = quat_from_yaw(p.yaw_rad);
    for f in &mut rt.reference.frames {
        f.pelvis_in_world_m = transform(p, f.pelvis_in_world_m);
        f.pelvis_quat_wxyz = g1_model::kinematics::quat_mul(&yaw_q, &f.pelvis_quat_wxyz);
        for b in &mut f.bodies_in_world_m {
            *b = transform(p, *b);
        }
    }
    for f in &mut rt.human.frames {
        for k in f.iter_mut() {
            *k = transform(p, *k);
        }
    }
    for t in rt.targets_m.iter_mut().chain(rt.achieved_m.iter_mut()) {
        for k in t.iter_mut() {
            *k = transform(p, *k);
        }
    }
    rt.placement = then(&rt.placement, p);
}

/// The placement that puts a retargeted motion in `scene` by `anchor`, relative to the default
/// scene of the same task (so a moved object moves the start with it).
pub fn placement(rt: &Retargeted, scene: &Scene, anchor: Anchor) -> Result<Placement, MotionError> {
    let frames = &rt.reference.frames;
    let n = (rt.reference.fps * 0.5).round().max(1.0) as usize;
    let (mut s, mut c) = (0.0, 0.0);
    for f in frames.iter().take(n) {
        let y = yaw_of(f.pelvis_quat_wxyz);
        s += y.sin();
        c += y.cos();
    }
    let yaw_rad = -s.atan2(c);
    let turned = Placement {
        yaw_rad,
        translation_m: [0.0; 3],
    };
    let default_anchor = anchor_xy(&Scene::default_for(scene.task()));
    let a = anchor_xy(scene);
    let point = match anchor {
        Anchor::Start => {
            let p = transform(&turned, frames[0].pelvis_in_world_m);
            let start = [a[0] - default_anchor[0], a[1] - default_anchor[1]];
            return Ok(Placement {
                yaw_rad,
                translation_m: [start[0] - p[0], start[1] - p[1], 0.0],
            });
        }
        Anchor::Event { frame, body } => frames
            .get(frame)
            .map(|f| transform(&turned, f.bodies_in_world_m[body]))
            .ok_or_else(|| {
                format_error(
                    &rt.reference.source,
                    "--align",
                    format!(
                        "event frame {frame} is past the last frame {}",
                        frames.len() - 1
                    ),
                )
            })?,
    };
    Ok(Placement {
        yaw_rad,
        translation_m: [a[0] - point[0], a[1] - point[1], 0.0],
    })
}

/// Passes at most in [`retarget_in_scene`]: the flat pass and up to three scene passes.
pub const MAX_SCENE_PASSES: usize = 4;

/// The placement has settled when its translation moves less than this between passes, m: a
/// tenth of the 5 mm step of the planted-foot search, so it changes no contact's surface.
pub const PLACEMENT_TOLERANCE_M: f64 = 5e-4;

/// … and its yaw less than this, rad (0.5 mm at 1 m from the pivot).
pub const PLACEMENT_TOLERANCE_RAD: f64 = 5e-4;

/// How the human's floor height is found before retargeting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FloorMode {
    /// Keep the constant grounding of the reader (one offset for the whole clip).
    Constant,
    /// Also remove a slow drift of the floor height (windows of ±`window_s`), measured above
    /// the scene's surface under each foot
    /// ([`crate::retarget::remove_floor_drift_in_scene`]).
    Drift {
        /// Half-width of the window, s.
        window_s: f64,
    },
}

/// A motion retargeted into a scene and placed there.
#[derive(Debug, Clone, PartialEq)]
pub struct InScene {
    /// The result, placed in the scene's world.
    pub retargeted: Retargeted,
    /// The placement applied (the human's frame to the scene's world): the one the last pass
    /// was grounded on.
    pub placement: Placement,
    /// Passes run (the flat one included).
    pub passes: usize,
    /// How far the placement measured on the last pass is from the one applied: translation,
    /// m, and yaw, rad (how far the anchor is off).
    pub placement_change: (f64, f64),
    /// The largest floor-drift correction of the last pass, m (0 with [`FloorMode::Constant`]).
    pub drift_removed_m: f64,
}

fn change(a: &Placement, b: &Placement) -> (f64, f64) {
    let d = [
        a.translation_m[0] - b.translation_m[0],
        a.translation_m[1] - b.translation_m[1],
        a.translation_m[2] - b.translation_m[2],
    ];
    let dyaw = (a.yaw_rad - b.yaw_rad + core::f64::consts::PI).rem_euclid(core::f64::consts::TAU)
        - core::f64::consts::PI;
    ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(), dyaw.abs())
}

/// Retarget a human motion (grounded by its reader) into `scene`, placed by `anchor`, the feet
/// grounded on the scene's surfaces (see the module docs for how placement and grounding
/// interact). `progress(pass, frame, frames)` reports each pass's frames.
pub fn retarget_in_scene(
    human: &HumanKeypoints,
    scene: &Scene,
    anchor: Anchor,
    floor: FloorMode,
    settings: &Settings,
    mut progress: impl FnMut(usize, usize, usize),
) -> Result<InScene, MotionError> {
    // Pass 1: the flat floor, where the placement is measured first.
    let mut h = human.clone();
    if let FloorMode::Drift { window_s } = floor {
        crate::human::remove_floor_drift(&mut h.frames, h.fps, window_s);
    }
    let mut rt = retarget::retarget(&h, None, settings, |k, n| progress(1, k, n))?;
    let mut p = placement(&rt, scene, anchor)?;
    let mut passes = 1;
    let mut moved;
    let mut drift_removed_m;
    // Scene passes: ground on the scene seen through the last placement until it settles.
    loop {
        passes += 1;
        let ground = Ground::new(*scene, p);
        let mut h = human.clone();
        drift_removed_m = match floor {
            FloorMode::Drift { window_s } => {
                retarget::remove_floor_drift_in_scene(&mut h, None, &ground, settings, window_s)?
            }
            FloorMode::Constant => 0.0,
        };
        rt = retarget::retarget_on(&h, None, &ground, settings, |k, n| progress(passes, k, n))?;
        let next = placement(&rt, scene, anchor)?;
        moved = change(&next, &p);
        let settled = moved.0 < PLACEMENT_TOLERANCE_M && moved.1 < PLACEMENT_TOLERANCE_RAD;
        if settled || passes >= MAX_SCENE_PASSES {
            break;
        }
        p = next;
    }
    // The placement the last pass was grounded on is the one applied: the feet stand exactly on
    // the surfaces the IK saw, and the anchor is off by the last change (below the tolerance
    // once settled; 0 in a scene without raised surfaces, where the passes agree bit for bit).
    apply(&mut rt, &p);
    rt.ground = Ground::new(*scene, Placement::IDENTITY);
    Ok(InScene {
        retargeted: rt,
        placement: p,
        passes,
        placement_change: moved,
        drift_removed_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::Config;
    use crate::report::Report;
    use crate::retarget::sole_points_in_world_m;
    use crate::retarget::tests::{human_step_m, step_up_human};
    use g1_model::mjcf::Task;

    const DRIFT: FloorMode = FloorMode::Drift { window_s: 1.0 };

    /// Per frame and foot, the lowest sole point's height above the support under it, m, and
    /// that support's name (as the report measures it).
    fn sole_heights(rt: &Retargeted) -> Vec<[(f64, &'static str); 2]> {
        rt.reference
            .frames
            .iter()
            .map(|f| {
                let pts = sole_points_in_world_m(&Config {
                    pelvis_in_world_m: f.pelvis_in_world_m,
                    pelvis_quat_wxyz: f.pelvis_quat_wxyz,
                    q_rad: f.q_rad,
                });
                [0, 1].map(|side| {
                    pts[side * 6..side * 6 + 6]
                        .iter()
                        .map(|p| {
                            let (h, name) = rt.ground.surface_m([p[0], p[1]]);
                            (p[2] - h, name)
                        })
                        .fold(
                            (f64::INFINITY, "none"),
                            |a, b| if b.0 < a.0 { b } else { a },
                        )
                })
            })
            .collect()
    }

    /// The box-jump scene's box: x from 0.4 to 1.0 m, top 0.3 m; the motion starts at x = 0.
    fn box_jump() -> Scene {
        Scene::default_for(Task::BoxJump)
    }

    /// Toe to toe 0.69 m: the scaled G1 toe lands about 0.2 m past the box's near face, so
    /// the whole sole (15.4 cm behind the toe point) is on the top.
    const STEP_M: f64 = 0.69;

    /// Retarget into the default box-jump scene, print the report, check what every result
    /// must hold (no limit violations, no foot below the surface under it).
    fn placed_in_box_jump(h: &HumanKeypoints) -> (InScene, Report) {
        let placed = retarget_in_scene(
            h,
            &box_jump(),
            Anchor::Start,
            DRIFT,
            &Settings::default(),
            |_, _, _| {},
        )
        .unwrap();
        let rep = Report::of_retarget(&placed.retargeted);
        eprintln!(
            "{}passes {} change {:?}",
            rep.table(),
            placed.passes,
            placed.placement_change
        );
        assert_eq!(rep.scene, "box-jump");
        assert_eq!(rep.joint_limit_violations, 0);
        assert!(
            rep.foot_penetration_max_mm < 1e-6,
            "{}",
            rep.foot_penetration_max_mm
        );
        (placed, rep)
    }

    /// The step-up motion's planted feet: within 8 mm of the surface under them (measured
    /// 5.3 mm), on the floor before the step and on the box top after it.
    fn planted_on_the_floor_then_the_box_top(rep: &Report) {
        assert!(
            rep.planted_foot_height_mm.max < 8.0,
            "{:?}",
            rep.planted_foot_height_mm
        );
        let on = |s: &str| rep.planted_frames_by_surface.get(s).copied().unwrap_or(0);
        assert!(
            on("floor") > 80 && on("box top") > 100,
            "{:?}",
            rep.planted_frames_by_surface
        );
    }

    #[test]
    fn a_human_stepping_up_plants_on_the_floor_then_on_the_box_top() {
        let h = step_up_human(STEP_M, human_step_m(0.3));
        let (placed, rep) = placed_in_box_jump(&h);
        let rt = &placed.retargeted;
        // Measured: 1.8 mean / 5.3 mm max (the IK's compromise while the other foot swings).
        planted_on_the_floor_then_the_box_top(&rep);
        // Standing before the step: both feet planted on the floor; after it, on the box top.
        let heights = sole_heights(rt);
        for (range, surface) in [(0..25, "floor"), (95..130, "box top")] {
            for k in range {
                let f = &rt.reference.frames[k];
                assert_eq!(f.foot_contact, [true, true], "frame {k}");
                for (side, (height_m, name)) in heights[k].iter().enumerate() {
                    assert_eq!(*name, surface, "frame {k} foot {side}");
                    assert!(
                        (0.0..3e-3).contains(height_m),
                        "frame {k} foot {side}: {height_m} m above the {name}"
                    );
                }
            }
        }
        // The drift removal found nothing to remove: the human's step matches the box.
        assert!(placed.drift_removed_m < 5e-3, "{}", placed.drift_removed_m);
        assert!(placed.passes <= MAX_SCENE_PASSES);
        // On the flat floor the feet on the box are 0.3 m up, in the air: no contact there.
        let flat = retarget::retarget(&h, None, &Settings::default(), |_, _| {}).unwrap();
        assert!(
            flat.reference.frames[95..]
                .iter()
                .all(|f| f.foot_contact == [false, false])
        );
    }

    #[test]
    fn a_drifting_reconstruction_on_a_box_is_levelled_onto_the_box_top() {
        let clean = step_up_human(STEP_M, human_step_m(0.3));
        // The reconstruction creeps up by 0.1 m over the clip (the real clip: 0.13 m in 10 s).
        let mut drifting = clean.clone();
        let n = drifting.frames.len() as f64;
        for (k, f) in drifting.frames.iter_mut().enumerate() {
            for p in f.iter_mut() {
                p[2] += 0.1 * k as f64 / n;
            }
        }
        let scene = box_jump();
        let flat_pass = retarget::retarget(&clean, None, &Settings::default(), |_, _| {}).unwrap();
        let ground = Ground::new(scene, placement(&flat_pass, &scene, Anchor::Start).unwrap());
        let mut levelled = drifting.clone();
        let worst = retarget::remove_floor_drift_in_scene(
            &mut levelled,
            None,
            &ground,
            &Settings::default(),
            1.0,
        )
        .unwrap();
        assert!(worst > 0.08, "{worst}");
        // Every frame's lowest foot is back where the clean motion has it: on the floor, then
        // on the box top (0.3 m for the G1, human_step_m(0.3) for the human); within 1 cm, 2 cm
        // in the first and last second, where the window is one-sided (as on a flat floor).
        let low = crate::human::lowest_foot_z;
        for (k, (a, b)) in levelled.frames.iter().zip(&clean.frames).enumerate() {
            let e = low(a) - low(b);
            let bound = if (30..100).contains(&k) { 0.01 } else { 0.02 };
            assert!(e.abs() < bound, "frame {k}: {e} m off");
        }
        assert!((low(&levelled.frames[129]) - human_step_m(0.3)).abs() < 0.02);
        // The flat floor-drift removal takes the long stance on the box for the floor.
        let mut flat = drifting.clone();
        crate::human::remove_floor_drift(&mut flat.frames, flat.fps, 1.0);
        assert!(low(&flat.frames[129]) < 0.1, "{}", low(&flat.frames[129]));
        // End to end: the drifting human still plants on the floor, then on the box top.
        let placed = retarget_in_scene(
            &drifting,
            &scene,
            Anchor::Start,
            DRIFT,
            &Settings::default(),
            |_, _, _| {},
        )
        .unwrap();
        let rep = Report::of_retarget(&placed.retargeted);
        eprintln!("{}", rep.table());
        assert!(placed.drift_removed_m > 0.08);
        assert!(rep.foot_penetration_max_mm < 1e-6);
        planted_on_the_floor_then_the_box_top(&rep);
    }

    #[test]
    fn a_flat_scene_gives_the_flat_pipeline_bit_for_bit() {
        let mut h = step_up_human(0.3, 0.0);
        for (k, f) in h.frames.iter_mut().enumerate() {
            for p in f.iter_mut() {
                p[2] += 0.05 * k as f64 / 130.0;
            }
        }
        for task in [Task::Flat, Task::KickTarget, Task::Football, Task::Backflip] {
            let scene = Scene::default_for(task);
            let placed = retarget_in_scene(
                &h,
                &scene,
                Anchor::Start,
                DRIFT,
                &Settings::default(),
                |_, _, _| {},
            )
            .unwrap();
            // The pipeline before scene-aware grounding: flat drift removal, retarget, place.
            let mut old = h.clone();
            crate::human::remove_floor_drift(&mut old.frames, old.fps, 1.0);
            let mut rt = retarget::retarget(&old, None, &Settings::default(), |_, _| {}).unwrap();
            let p = placement(&rt, &scene, Anchor::Start).unwrap();
            apply(&mut rt, &p);
            assert_eq!(placed.passes, 2, "{task}");
            assert_eq!(placed.placement_change, (0.0, 0.0), "{task}");
            assert_eq!(placed.retargeted.reference, rt.reference, "{task}");
            assert_eq!(placed.retargeted.targets_m, rt.targets_m, "{task}");
            assert_eq!(
                Report::of_retarget(&placed.retargeted).planted_foot_height_mm,
                Report::of_retarget(&rt).planted_foot_height_mm
            );
        }
    }

    #[test]
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn the_real_clip_keeps_planted_feet_on_the_floor_or_the_box_top_in_box_jump() {
        let p = crate::shared_motion("tennis_hmr4d_results.pt");
        let (h, _) = crate::pt::read(&p, 30.0)
            .unwrap()
            .to_keypoints("tennis")
            .unwrap();
        let (placed, rep) = placed_in_box_jump(&h);
        assert_eq!(rep.frames, 312);
        // Measured here: 2.37 mean / 11.8 mm max (the flat scenes' own max is 11.1 mm);
        // before scene-aware grounding 4.89 / 21.75 mm with no contact after 4.4 s.
        assert!(
            rep.planted_foot_height_mm.mean < 4.0,
            "{:?}",
            rep.planted_foot_height_mm
        );
        assert!(
            rep.planted_foot_height_mm.max < 16.0,
            "{:?}",
            rep.planted_foot_height_mm
        );
        let after: usize = rep.per_frame.contact[132..]
            .iter()
            .map(|c| usize::from(c[0]) + usize::from(c[1]))
            .sum();
        assert!(after > 150, "planted foot-frames after 4.4 s: {after}");
        assert!(
            rep.planted_frames_by_surface
                .keys()
                .all(|s| s == "floor" || s == "box top"),
            "{:?}",
            rep.planted_frames_by_surface
        );
        assert!(placed.placement_change.0 < PLACEMENT_TOLERANCE_M);
    }
}
