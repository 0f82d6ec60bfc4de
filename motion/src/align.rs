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

use g1_model::mjcf::Scene;

use crate::retarget::{Placement, Retargeted};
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

/// Apply a placement to a retargeting result (reference, human, targets).
pub fn apply(rt: &mut Retargeted, p: &Placement) {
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
