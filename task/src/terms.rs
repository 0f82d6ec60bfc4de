//! The reward-term library: every term of the method's Table III (and the variants the bundled
//! specs use), as data — a name, a weight, parameters, optional event gates — evaluated as pure
//! functions of the task state and the latest [`Sample`].
//!
//! Every term's value lies in [0, 1]; rewards have positive weights and penalties (hovering,
//! invalid contacts, non-top contacts) negative ones, which the spec loader checks. A term
//! gated `after = EVENT` counts only once the event has latched ("× after the strike" in
//! Table III), `until = EVENT` only before it. A candidate's task reward is
//! `r_task = Σ wₖ · gateₖ · vₖ`, or exactly 1 while the task's success condition holds when the
//! candidate says `set_to_one_on_success` (Table III's box jump). The environment evaluates it
//! at every physics step and averages it over the control period, so short events count.
//!
//! Kernels are `exp(−(d/σ)²)`: 1 at the target, 0.37 at one σ.

use g1_model::mjcf::Task;
use serde::{Deserialize, Serialize};

use crate::geometry::Geometry;
use crate::sample::{NUM_SURFACES, Part, Sample, Surface, norm};
use crate::state::{Event, TaskState};
use crate::success;

/// Which of the robot's points a term looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Body {
    /// The left foot site.
    LeftFoot,
    /// The right foot site.
    RightFoot,
    /// Whichever foot does best (nearest, touching, most loaded).
    EitherFoot,
    /// Both feet (the mean of their values).
    BothFeet,
    /// The left palm site.
    LeftPalm,
    /// The right palm site.
    RightPalm,
    /// Whichever palm does best.
    EitherPalm,
    /// Both palms (mean).
    BothPalms,
    /// The pelvis origin.
    Pelvis,
}

/// How a body selector combines its points' values.
enum Combine {
    One(usize),
    Best([usize; 2]),
    Mean([usize; 2]),
}

impl Body {
    /// Points as indices into [feet 0–1, palms 2–3, pelvis 4] and how they combine.
    fn points(self) -> Combine {
        match self {
            Body::LeftFoot => Combine::One(0),
            Body::RightFoot => Combine::One(1),
            Body::EitherFoot => Combine::Best([0, 1]),
            Body::BothFeet => Combine::Mean([0, 1]),
            Body::LeftPalm => Combine::One(2),
            Body::RightPalm => Combine::One(3),
            Body::EitherPalm => Combine::Best([2, 3]),
            Body::BothPalms => Combine::Mean([2, 3]),
            Body::Pelvis => Combine::One(4),
        }
    }

    fn combine(self, f: impl Fn(usize) -> f64) -> f64 {
        match self.points() {
            Combine::One(i) => f(i),
            Combine::Best([a, b]) => f(a).max(f(b)),
            Combine::Mean([a, b]) => 0.5 * (f(a) + f(b)),
        }
    }

    /// Whether the selector names end effectors that can touch things (not the pelvis).
    fn can_touch(self) -> bool {
        self != Body::Pelvis
    }
}

fn point(s: &Sample, i: usize) -> [f64; 3] {
    match i {
        0 | 1 => s.feet_in_world_m[i],
        2 | 3 => s.palms_in_world_m[i - 2],
        _ => s.pelvis_in_world_m,
    }
}

fn part(i: usize) -> Option<Part> {
    [
        Part::LeftFoot,
        Part::RightFoot,
        Part::LeftHand,
        Part::RightHand,
    ]
    .get(i)
    .copied()
}

/// A point of the scene a term measures distance to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Target {
    /// The kick pad's centre.
    Pad,
    /// The ball's centre (distance to its surface).
    Ball,
    /// The goal mouth's centre.
    Goal,
    /// The landing region's centre on the floor.
    LandingRegion,
    /// The centre of the box's top face.
    BoxTop,
    /// The centre of the hand patch's top.
    HandPatch,
    /// The top of the log's far end.
    LogEnd,
    /// The log's top line nearest to the point (distance to the log's upper surface).
    LogTop,
}

impl Target {
    /// The task it exists in.
    pub fn task(self) -> Task {
        match self {
            Target::Pad => Task::KickTarget,
            Target::Ball | Target::Goal => Task::Football,
            Target::LandingRegion => Task::Backflip,
            Target::BoxTop => Task::BoxJump,
            Target::HandPatch => Task::Handstand,
            Target::LogEnd | Target::LogTop => Task::LogWalk,
        }
    }

    /// The target point nearest to `p`, m.
    fn point_m(self, g: &Geometry, s: &Sample, p: &[f64; 3]) -> [f64; 3] {
        match self {
            Target::Pad => g.pad_center_m,
            Target::Ball => s.ball_in_world_m,
            Target::Goal => g.goal_center_m,
            Target::LandingRegion => g.landing_center_m,
            Target::BoxTop => g.box_top_center_m,
            Target::HandPatch => g.patch_top_center_m,
            Target::LogEnd => g.log_end_top_m,
            Target::LogTop => {
                let (u, len) = g.log_axis();
                let a = g.along_log_m(p).clamp(0.0, len);
                let o = g.log_start_top_m;
                [o[0] + a * u[0], o[1] + a * u[1], o[2]]
            }
        }
    }

    /// The unit vector from `p` to the target point (zero at it).
    fn direction(self, g: &Geometry, s: &Sample, p: &[f64; 3]) -> [f64; 3] {
        let c = self.point_m(g, s, p);
        let d = [c[0] - p[0], c[1] - p[1], c[2] - p[2]];
        let n = norm(&d);
        if n > 0.0 {
            [d[0] / n, d[1] / n, d[2] / n]
        } else {
            [0.0; 3]
        }
    }

    /// Distance from `p` to the target, m (`planar`: horizontal only).
    fn distance_m(self, g: &Geometry, s: &Sample, p: &[f64; 3], planar: bool) -> f64 {
        let c = self.point_m(g, s, p);
        let d = [
            p[0] - c[0],
            p[1] - c[1],
            if planar { 0.0 } else { p[2] - c[2] },
        ];
        let r = if self == Target::Ball && !planar {
            g.ball_radius_m
        } else {
            0.0
        };
        (norm(&d) - r).max(0.0)
    }
}

/// A surface a contact term counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SurfaceSel {
    /// The floor anywhere.
    Floor,
    /// The task object's working face (kick pad, box top, hand patch top, log top).
    Object,
    /// The ball.
    Ball,
    /// The floor inside the landing region.
    LandingRegion,
    /// Anything (floor, object, ball).
    Any,
}

impl SurfaceSel {
    /// The task it exists in (`None`: every task).
    pub fn task(self) -> Option<Task> {
        match self {
            SurfaceSel::Floor | SurfaceSel::Any => None,
            SurfaceSel::Ball => Some(Task::Football),
            SurfaceSel::LandingRegion => Some(Task::Backflip),
            SurfaceSel::Object => None,
        }
    }

    /// Normal force on point `i`'s part from this surface, N.
    fn force_n(self, g: &Geometry, s: &Sample, i: usize) -> f64 {
        let Some(p) = part(i) else { return 0.0 };
        let f = &s.contacts.force_n[p as usize];
        match self {
            SurfaceSel::Floor => f[Surface::Floor as usize],
            SurfaceSel::Object => f[Surface::Object as usize],
            SurfaceSel::Ball => f[Surface::Ball as usize],
            SurfaceSel::LandingRegion => {
                if g.in_landing_region(&point(s, i)) {
                    f[Surface::Floor as usize]
                } else {
                    0.0
                }
            }
            SurfaceSel::Any => (0..NUM_SURFACES).map(|k| f[k]).sum(),
        }
    }
}

fn kernel(d: f64, sigma: f64) -> f64 {
    (-(d / sigma).powi(2)).exp()
}

/// The term library. Parameters carry their units in their names.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "term", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TermKind {
    /// Approach kernel `exp(−(d/σ)²)` of the distance from a body point to a target.
    Approach {
        /// The robot's point(s).
        body: Body,
        /// The target.
        target: Target,
        /// Kernel width, m.
        sigma_m: f64,
        /// Horizontal distance only ("pelvis over the box").
        #[serde(default)]
        planar: bool,
    },
    /// 1 while the body touches the surface.
    Contact {
        /// Which end effector(s).
        body: Body,
        /// What it touches.
        surface: SurfaceSel,
    },
    /// Loaded contact: `min(1, F / (fraction · m · g))` of the normal force on the body from the
    /// surface (fraction 0.5 per foot: each carries half the weight when standing).
    LoadedContact {
        /// Which end effector(s).
        body: Body,
        /// What it touches.
        surface: SurfaceSel,
        /// The share of the robot's weight that counts as fully loaded.
        weight_fraction: f64,
    },
    /// 1 once the event has latched (the latched strike, the latched inversion bonus).
    Latched {
        /// The event.
        event: Event,
    },
    /// The strike's speed (the fastest a foot moved while touching the pad) over `speed_m_s`,
    /// clamped to [0, 1]: 0 before the strike.
    StrikeSpeed {
        /// The speed that scores 1, m/s.
        speed_m_s: f64,
    },
    /// A foot's swing at a target: its speed toward the target over `speed_m_s`, clamped to
    /// [0, 1], times the approach kernel `exp(−(d/σ)²)` of its distance — paid while the foot
    /// moves at the target near it (the kick's forward swing), nothing for moving away or for
    /// a foot far off. The strike's latch and speed are sparse; this is their dense lead-in.
    Swing {
        /// Which foot (or feet): only feet carry a velocity in the sample.
        body: Body,
        /// What it swings at.
        target: Target,
        /// The speed toward the target that scores 1, m/s.
        speed_m_s: f64,
        /// Width of the distance kernel, m.
        sigma_m: f64,
    },
    /// The ball's speed toward the goal, `clamp(v · û / speed, 0, 1)`.
    BallSpeedToGoal {
        /// The speed that scores 1, m/s.
        speed_m_s: f64,
    },
    /// Kernel of the ball's horizontal distance to the goal mouth.
    BallGoalDistance {
        /// Kernel width, m.
        sigma_m: f64,
    },
    /// Penalty: the body is within `distance_m` of the target without touching it (a foot
    /// hovering by the ball, feet hovering over the log instead of standing on it).
    Hover {
        /// Which end effector(s).
        body: Body,
        /// Near what.
        target: Target,
        /// How near counts as hovering, m.
        distance_m: f64,
    },
    /// Inversion progress `(1 − uprightness) / 2`: 0 upright, 1 upside down.
    InversionProgress,
    /// The lower foot's height above the pelvis over `height_m`, clamped to [0, 1].
    FeetAbovePelvis {
        /// The height that scores 1, m.
        height_m: f64,
    },
    /// Net displacement along the log since stepping on it over `distance_m`, in [0, 1].
    LogProgress {
        /// The displacement that scores 1, m.
        distance_m: f64,
    },
    /// Penalty: a collider that is neither a foot nor (with `allow_hands`) a hand touches the
    /// floor or a scene object.
    InvalidContact {
        /// Hands may touch (handstand).
        #[serde(default)]
        allow_hands: bool,
    },
    /// Penalty: a foot touches the task object off its working face (a box side, the log's
    /// lower half).
    NonTopContact,
    /// Uprightness above `min`, scaled: `clamp((up − min)/(1 − min), 0, 1)`.
    Upright {
        /// Uprightness that scores 0.
        #[serde(default)]
        min: f64,
    },
    /// Kernel of the pelvis height above the support under it around `target_m`.
    PelvisHeight {
        /// Target height, m.
        target_m: f64,
        /// Kernel width, m.
        sigma_m: f64,
    },
    /// Kernel of the pelvis linear speed.
    LowLinearVelocity {
        /// Kernel width, m/s.
        sigma_m_s: f64,
    },
    /// Kernel of the pelvis angular speed.
    LowAngularVelocity {
        /// Kernel width, rad/s.
        sigma_rad_s: f64,
    },
    /// Stability and uprightness: both speed kernels × `max(0, uprightness)`.
    Stability {
        /// Linear-speed kernel width, m/s.
        sigma_m_s: f64,
        /// Angular-speed kernel width, rad/s.
        sigma_rad_s: f64,
    },
    /// Controlled standing: both feet touch the surface × both speed kernels.
    ControlledStanding {
        /// What the feet stand on.
        surface: SurfaceSel,
        /// Linear-speed kernel width, m/s.
        sigma_m_s: f64,
        /// Angular-speed kernel width, rad/s.
        sigma_rad_s: f64,
    },
    /// 1 while settled ([`success::settled`]).
    Settled,
    /// 1 while the robot has not fallen ([`TaskState::fallen`]).
    NotFallen,
}

impl TermKind {
    /// The library name (the `term` key in specs).
    pub fn name(&self) -> &'static str {
        match self {
            TermKind::Approach { .. } => "approach",
            TermKind::Contact { .. } => "contact",
            TermKind::LoadedContact { .. } => "loaded-contact",
            TermKind::Latched { .. } => "latched",
            TermKind::StrikeSpeed { .. } => "strike-speed",
            TermKind::Swing { .. } => "swing",
            TermKind::BallSpeedToGoal { .. } => "ball-speed-to-goal",
            TermKind::BallGoalDistance { .. } => "ball-goal-distance",
            TermKind::Hover { .. } => "hover",
            TermKind::InversionProgress => "inversion-progress",
            TermKind::FeetAbovePelvis { .. } => "feet-above-pelvis",
            TermKind::LogProgress { .. } => "log-progress",
            TermKind::InvalidContact { .. } => "invalid-contact",
            TermKind::NonTopContact => "non-top-contact",
            TermKind::Upright { .. } => "upright",
            TermKind::PelvisHeight { .. } => "pelvis-height",
            TermKind::LowLinearVelocity { .. } => "low-linear-velocity",
            TermKind::LowAngularVelocity { .. } => "low-angular-velocity",
            TermKind::Stability { .. } => "stability",
            TermKind::ControlledStanding { .. } => "controlled-standing",
            TermKind::Settled => "settled",
            TermKind::NotFallen => "not-fallen",
        }
    }

    /// Every library name.
    pub const NAMES: [&'static str; 22] = [
        "approach",
        "contact",
        "loaded-contact",
        "latched",
        "strike-speed",
        "swing",
        "ball-speed-to-goal",
        "ball-goal-distance",
        "hover",
        "inversion-progress",
        "feet-above-pelvis",
        "log-progress",
        "invalid-contact",
        "non-top-contact",
        "upright",
        "pelvis-height",
        "low-linear-velocity",
        "low-angular-velocity",
        "stability",
        "controlled-standing",
        "settled",
        "not-fallen",
    ];

    /// Whether the term is a penalty (its weight must be negative).
    pub fn is_penalty(&self) -> bool {
        matches!(
            self,
            TermKind::Hover { .. } | TermKind::InvalidContact { .. } | TermKind::NonTopContact
        )
    }

    /// Check the parameters for `task`: positive widths, targets and surfaces that exist in the
    /// task's scene, selectors that can touch. The error names the parameter.
    pub fn check(&self, task: Task) -> Result<(), String> {
        let positive = |name: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(format!("`{name}` must be a positive number, got {x}"))
            }
        };
        let target_ok = |t: Target| {
            if t.task() == task {
                Ok(())
            } else {
                Err(format!(
                    "target `{}` is part of the {} scene, not {task}",
                    serde_name(&t),
                    t.task()
                ))
            }
        };
        let surface_ok = |s: SurfaceSel| match s.task() {
            Some(t) if t != task => Err(format!(
                "surface `{}` is part of the {t} scene, not {task}",
                serde_name(&s)
            )),
            _ if s == SurfaceSel::Object
                && matches!(task, Task::Flat | Task::Football | Task::Backflip) =>
            {
                Err(format!(
                    "surface `object`: the {task} scene has no solid task object"
                ))
            }
            _ => Ok(()),
        };
        let touching = |b: Body| {
            if b.can_touch() {
                Ok(())
            } else {
                Err("body `pelvis` cannot be in contact; use a foot or palm selector".to_string())
            }
        };
        let task_only = |t: Task, what: &str| {
            if t == task {
                Ok(())
            } else {
                Err(format!("`{what}` is a {t} term, not a {task} one"))
            }
        };
        match *self {
            TermKind::Approach {
                target, sigma_m, ..
            } => {
                target_ok(target)?;
                positive("sigma_m", sigma_m)
            }
            TermKind::Contact { body, surface } => {
                touching(body)?;
                surface_ok(surface)
            }
            TermKind::LoadedContact {
                body,
                surface,
                weight_fraction,
            } => {
                touching(body)?;
                surface_ok(surface)?;
                positive("weight_fraction", weight_fraction)?;
                if weight_fraction > 1.0 {
                    return Err(format!("`weight_fraction` {weight_fraction} exceeds 1"));
                }
                Ok(())
            }
            TermKind::Latched { event } => task_only(event.task(), event.name()),
            TermKind::StrikeSpeed { speed_m_s } => {
                task_only(Task::KickTarget, "strike-speed")?;
                positive("speed_m_s", speed_m_s)
            }
            TermKind::Swing {
                body,
                target,
                speed_m_s,
                sigma_m,
            } => {
                if !matches!(
                    body,
                    Body::LeftFoot | Body::RightFoot | Body::EitherFoot | Body::BothFeet
                ) {
                    return Err(format!(
                        "`swing` needs a foot selector (only feet carry a velocity), got `{}`",
                        serde_name(&body)
                    ));
                }
                target_ok(target)?;
                positive("speed_m_s", speed_m_s)?;
                positive("sigma_m", sigma_m)
            }
            TermKind::BallSpeedToGoal { speed_m_s } => {
                task_only(Task::Football, "ball-speed-to-goal")?;
                positive("speed_m_s", speed_m_s)
            }
            TermKind::BallGoalDistance { sigma_m } => {
                task_only(Task::Football, "ball-goal-distance")?;
                positive("sigma_m", sigma_m)
            }
            TermKind::Hover {
                body,
                target,
                distance_m,
            } => {
                touching(body)?;
                target_ok(target)?;
                positive("distance_m", distance_m)
            }
            TermKind::LogProgress { distance_m } => {
                task_only(Task::LogWalk, "log-progress")?;
                positive("distance_m", distance_m)
            }
            TermKind::FeetAbovePelvis { height_m } => positive("height_m", height_m),
            TermKind::NonTopContact => {
                if matches!(task, Task::BoxJump | Task::LogWalk | Task::Handstand) {
                    Ok(())
                } else {
                    Err(format!(
                        "`non-top-contact`: the {task} object has no top face"
                    ))
                }
            }
            TermKind::Upright { min } => {
                if min.is_finite() && (-1.0..1.0).contains(&min) {
                    Ok(())
                } else {
                    Err(format!("`min` must lie in [-1, 1), got {min}"))
                }
            }
            TermKind::PelvisHeight { target_m, sigma_m } => {
                positive("target_m", target_m)?;
                positive("sigma_m", sigma_m)
            }
            TermKind::LowLinearVelocity { sigma_m_s } => positive("sigma_m_s", sigma_m_s),
            TermKind::LowAngularVelocity { sigma_rad_s } => positive("sigma_rad_s", sigma_rad_s),
            TermKind::Stability {
                sigma_m_s,
                sigma_rad_s,
            } => {
                positive("sigma_m_s", sigma_m_s)?;
                positive("sigma_rad_s", sigma_rad_s)
            }
            TermKind::ControlledStanding {
                surface,
                sigma_m_s,
                sigma_rad_s,
            } => {
                surface_ok(surface)?;
                positive("sigma_m_s", sigma_m_s)?;
                positive("sigma_rad_s", sigma_rad_s)
            }
            TermKind::InversionProgress
            | TermKind::InvalidContact { .. }
            | TermKind::Settled
            | TermKind::NotFallen => Ok(()),
        }
    }

    /// The term's value in [0, 1] for this state and sample.
    pub fn value(&self, g: &Geometry, st: &TaskState, s: &Sample) -> f64 {
        let speeds =
            |sl: f64, sa: f64| kernel(s.lin_speed_m_s(), sl) * kernel(s.ang_speed_rad_s(), sa);
        let touches = |surface: SurfaceSel, i: usize| surface.force_n(g, s, i) > 0.0;
        match *self {
            TermKind::Approach {
                body,
                target,
                sigma_m,
                planar,
            } => body.combine(|i| kernel(target.distance_m(g, s, &point(s, i), planar), sigma_m)),
            TermKind::Contact { body, surface } => {
                body.combine(|i| if touches(surface, i) { 1.0 } else { 0.0 })
            }
            TermKind::LoadedContact {
                body,
                surface,
                weight_fraction,
            } => {
                let full = weight_fraction * g1_model::total_mass_kg() * GRAVITY_M_S2;
                body.combine(|i| (surface.force_n(g, s, i) / full).min(1.0))
            }
            TermKind::Latched { event } => f64::from(u8::from(st.latched(event))),
            TermKind::StrikeSpeed { speed_m_s } => {
                (st.strike_speed_m_s / speed_m_s).clamp(0.0, 1.0)
            }
            TermKind::Swing {
                body,
                target,
                speed_m_s,
                sigma_m,
            } => body.combine(|i| {
                let Some(v) = s.feet_vel_in_world_m_s.get(i) else {
                    return 0.0;
                };
                let p = point(s, i);
                let d = target.distance_m(g, s, &p, false);
                let to = target.direction(g, s, &p);
                let toward = v[0] * to[0] + v[1] * to[1] + v[2] * to[2];
                (toward / speed_m_s).clamp(0.0, 1.0) * kernel(d, sigma_m)
            }),
            TermKind::BallSpeedToGoal { speed_m_s } => {
                let b = s.ball_in_world_m;
                let to = [g.goal_center_m[0] - b[0], g.goal_center_m[1] - b[1], 0.0];
                let n = norm(&to);
                if n <= 0.0 {
                    return 0.0;
                }
                let v = s.ball_vel_in_world_m_s;
                ((v[0] * to[0] + v[1] * to[1]) / n / speed_m_s).clamp(0.0, 1.0)
            }
            TermKind::BallGoalDistance { sigma_m } => {
                let b = s.ball_in_world_m;
                let d = [g.goal_center_m[0] - b[0], g.goal_center_m[1] - b[1], 0.0];
                kernel(norm(&d), sigma_m)
            }
            TermKind::Hover {
                body,
                target,
                distance_m,
            } => {
                let surface = match target {
                    Target::Ball => SurfaceSel::Ball,
                    Target::LandingRegion => SurfaceSel::LandingRegion,
                    _ => SurfaceSel::Object,
                };
                let near = |i: usize| target.distance_m(g, s, &point(s, i), false) <= distance_m;
                let (any_near, any_touch) = match body.points() {
                    Combine::One(i) => (near(i), touches(surface, i)),
                    Combine::Best([a, b]) | Combine::Mean([a, b]) => (
                        near(a) || near(b),
                        touches(surface, a) || touches(surface, b),
                    ),
                };
                f64::from(u8::from(any_near && !any_touch))
            }
            TermKind::InversionProgress => ((1.0 - s.uprightness()) / 2.0).clamp(0.0, 1.0),
            TermKind::FeetAbovePelvis { height_m } => {
                (success::feet_above_pelvis_m(s) / height_m).clamp(0.0, 1.0)
            }
            TermKind::LogProgress { distance_m } => {
                (st.log_progress_m / distance_m).clamp(0.0, 1.0)
            }
            TermKind::InvalidContact { allow_hands } => {
                let c = &s.contacts;
                let hands = (2..4).any(|i| {
                    part(i).is_some_and(|p| {
                        c.touches(p, Surface::Floor)
                            || c.touches(p, Surface::Object)
                            || c.touches(p, Surface::ObjectSide)
                    })
                });
                f64::from(u8::from(
                    c.trunk_on_env || c.limb_on_env || (hands && !allow_hands),
                ))
            }
            TermKind::NonTopContact => {
                let c = &s.contacts;
                f64::from(u8::from(
                    c.touches(Part::LeftFoot, Surface::ObjectSide)
                        || c.touches(Part::RightFoot, Surface::ObjectSide),
                ))
            }
            TermKind::Upright { min } => ((s.uprightness() - min) / (1.0 - min)).clamp(0.0, 1.0),
            TermKind::PelvisHeight { target_m, sigma_m } => {
                let p = s.pelvis_in_world_m;
                let h = p[2] - g.support_height_m([p[0], p[1]]);
                kernel(h - target_m, sigma_m)
            }
            TermKind::LowLinearVelocity { sigma_m_s } => kernel(s.lin_speed_m_s(), sigma_m_s),
            TermKind::LowAngularVelocity { sigma_rad_s } => {
                kernel(s.ang_speed_rad_s(), sigma_rad_s)
            }
            TermKind::Stability {
                sigma_m_s,
                sigma_rad_s,
            } => speeds(sigma_m_s, sigma_rad_s) * s.uprightness().max(0.0),
            TermKind::ControlledStanding {
                surface,
                sigma_m_s,
                sigma_rad_s,
            } => {
                if touches(surface, 0) && touches(surface, 1) {
                    speeds(sigma_m_s, sigma_rad_s)
                } else {
                    0.0
                }
            }
            TermKind::Settled => f64::from(u8::from(success::settled(s))),
            TermKind::NotFallen => f64::from(u8::from(!st.fallen)),
        }
    }
}

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.81;

/// The kebab-case name serde writes for a unit enum value.
fn serde_name<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// One term of a candidate reward: its column name, weight, kind and gates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Term {
    /// Column name in metrics (unique within a candidate).
    pub name: String,
    /// Weight (negative for penalties).
    pub weight: f64,
    /// What it measures.
    pub kind: TermKind,
    /// Counts only once this event has latched.
    #[serde(default)]
    pub after: Option<Event>,
    /// Counts only until this event has latched.
    #[serde(default)]
    pub until: Option<Event>,
}

impl Term {
    /// The gate: 1 when the term counts now.
    pub fn gate(&self, st: &TaskState) -> f64 {
        let after = self.after.is_none_or(|e| st.latched(e));
        let until = self.until.is_none_or(|e| !st.latched(e));
        f64::from(u8::from(after && until))
    }
}

/// A candidate task reward: a named list of terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Its name (unique within a spec).
    pub name: String,
    /// What it is meant to encourage.
    #[serde(default)]
    pub note: String,
    /// The task reward is exactly 1 while the success condition holds.
    #[serde(default)]
    pub set_to_one_on_success: bool,
    /// The terms.
    pub terms: Vec<Term>,
}

impl Candidate {
    /// The task reward and each term's (ungated, unweighted) value, into `values`
    /// (`values.len()` = the number of terms).
    pub fn evaluate(&self, g: &Geometry, st: &TaskState, s: &Sample, values: &mut [f64]) -> f64 {
        let mut r = 0.0;
        for (term, v) in self.terms.iter().zip(values.iter_mut()) {
            *v = term.kind.value(g, st, s);
            r += term.weight * term.gate(st) * *v;
        }
        if self.set_to_one_on_success && success::condition(g, st, s) {
            1.0
        } else {
            r
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture::{geometry, roll, standing, standing_at};

    const E1: f64 = 0.367_879_441_171_442_3; // exp(−1)

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    fn v(kind: TermKind, task: Task, st: &TaskState, s: &Sample) -> f64 {
        kind.check(task)
            .unwrap_or_else(|e| panic!("{kind:?} in {task}: {e}"));
        let x = kind.value(&geometry(task), st, s);
        assert!((0.0..=1.0).contains(&x), "{kind:?}: {x}");
        x
    }

    #[test]
    fn approach_kernels_pick_combine_and_go_planar() {
        let g = geometry(Task::KickTarget);
        let mut s = standing();
        let st = TaskState::default();
        let approach = |body, sigma_m, planar| TermKind::Approach {
            body,
            target: Target::Pad,
            sigma_m,
            planar,
        };
        // Right foot on the pad centre, left foot 0.3 m off it.
        s.feet_in_world_m[1] = g.pad_center_m;
        s.feet_in_world_m[0] = [
            g.pad_center_m[0],
            g.pad_center_m[1] + 0.3,
            g.pad_center_m[2],
        ];
        assert!(close(
            v(
                approach(Body::RightFoot, 0.3, false),
                Task::KickTarget,
                &st,
                &s
            ),
            1.0
        ));
        assert!(close(
            v(
                approach(Body::LeftFoot, 0.3, false),
                Task::KickTarget,
                &st,
                &s
            ),
            E1
        ));
        assert!(close(
            v(
                approach(Body::EitherFoot, 0.3, false),
                Task::KickTarget,
                &st,
                &s
            ),
            1.0
        ));
        assert!(close(
            v(
                approach(Body::BothFeet, 0.3, false),
                Task::KickTarget,
                &st,
                &s
            ),
            0.5 * (1.0 + E1)
        ));
        // Planar: height does not count.
        s.feet_in_world_m[1][2] += 5.0;
        assert!(close(
            v(
                approach(Body::RightFoot, 0.3, true),
                Task::KickTarget,
                &st,
                &s
            ),
            1.0
        ));
        // The ball is measured to its surface.
        let mut s = standing();
        s.ball_in_world_m = [0.5, 0.0, 0.11];
        s.feet_in_world_m[0] = [0.5 - 0.11 - 0.2, 0.0, 0.11];
        let ball = TermKind::Approach {
            body: Body::LeftFoot,
            target: Target::Ball,
            sigma_m: 0.2,
            planar: false,
        };
        assert!(close(v(ball, Task::Football, &st, &s), E1));
        // The log's top line, nearest point.
        let lg = geometry(Task::LogWalk);
        let mut s = standing();
        s.feet_in_world_m[1] = [1.0, 0.0, lg.log_start_top_m[2] + 0.1];
        let top = TermKind::Approach {
            body: Body::RightFoot,
            target: Target::LogTop,
            sigma_m: 0.1,
            planar: false,
        };
        assert!(close(v(top, Task::LogWalk, &st, &s), E1));
    }

    #[test]
    fn contacts_and_loads() {
        let st = TaskState::default();
        let mut s = standing();
        let c = |body, surface| TermKind::Contact { body, surface };
        let l = |body, surface, weight_fraction| TermKind::LoadedContact {
            body,
            surface,
            weight_fraction,
        };
        assert_eq!(
            v(
                c(Body::BothFeet, SurfaceSel::Floor),
                Task::KickTarget,
                &st,
                &s
            ),
            1.0
        );
        assert_eq!(
            v(
                l(Body::BothFeet, SurfaceSel::Floor, 0.5),
                Task::KickTarget,
                &st,
                &s
            ),
            1.0
        );
        assert!(close(
            v(
                l(Body::LeftFoot, SurfaceSel::Floor, 1.0),
                Task::KickTarget,
                &st,
                &s
            ),
            0.5
        ));
        // Lift the right foot.
        s.contacts.force_n[Part::RightFoot as usize] = [0.0; NUM_SURFACES];
        assert_eq!(
            v(
                c(Body::BothFeet, SurfaceSel::Floor),
                Task::KickTarget,
                &st,
                &s
            ),
            0.5
        );
        assert_eq!(
            v(
                c(Body::EitherFoot, SurfaceSel::Floor),
                Task::KickTarget,
                &st,
                &s
            ),
            1.0
        );
        assert_eq!(
            v(
                c(Body::RightFoot, SurfaceSel::Any),
                Task::KickTarget,
                &st,
                &s
            ),
            0.0
        );
        // Palms on the patch.
        let mut s = standing();
        s.contacts.force_n[Part::LeftHand as usize][Surface::Object as usize] = 100.0;
        assert_eq!(
            v(
                c(Body::LeftPalm, SurfaceSel::Object),
                Task::Handstand,
                &st,
                &s
            ),
            1.0
        );
        assert_eq!(
            v(
                c(Body::BothPalms, SurfaceSel::Object),
                Task::Handstand,
                &st,
                &s
            ),
            0.5
        );
        // The landing region counts floor contacts inside it only.
        let g = geometry(Task::Backflip);
        let mut s = standing();
        s.feet_in_world_m[0] = g.landing_center_m;
        s.feet_in_world_m[1] = [0.5, -0.12, 0.0]; // outside the region
        let lr = l(Body::LeftFoot, SurfaceSel::LandingRegion, 0.5);
        assert_eq!(v(lr, Task::Backflip, &st, &s), 1.0);
        assert_eq!(
            v(
                l(Body::RightFoot, SurfaceSel::LandingRegion, 0.5),
                Task::Backflip,
                &st,
                &s
            ),
            0.0
        );
        // Ball contact.
        let mut s = standing();
        s.contacts.force_n[Part::RightFoot as usize][Surface::Ball as usize] = 5.0;
        assert_eq!(
            v(
                c(Body::EitherFoot, SurfaceSel::Ball),
                Task::Football,
                &st,
                &s
            ),
            1.0
        );
    }

    #[test]
    fn latches_speeds_ball_and_progress() {
        let s = standing();
        let mut st = TaskState::default();
        let latched = TermKind::Latched {
            event: Event::Strike,
        };
        assert_eq!(v(latched, Task::KickTarget, &st, &s), 0.0);
        st.strike_latched = true;
        st.strike_speed_m_s = 1.25;
        assert_eq!(v(latched, Task::KickTarget, &st, &s), 1.0);
        assert!(close(
            v(
                TermKind::StrikeSpeed { speed_m_s: 2.5 },
                Task::KickTarget,
                &st,
                &s
            ),
            0.5
        ));
        st.strike_speed_m_s = 9.0;
        assert_eq!(
            v(
                TermKind::StrikeSpeed { speed_m_s: 2.5 },
                Task::KickTarget,
                &st,
                &s
            ),
            1.0
        );

        let g = geometry(Task::Football);
        let mut s = standing();
        s.ball_in_world_m = [1.0, 0.0, 0.11];
        s.ball_vel_in_world_m_s = [1.5, 0.0, 0.0];
        let speed = TermKind::BallSpeedToGoal { speed_m_s: 3.0 };
        assert!(close(v(speed, Task::Football, &st, &s), 0.5));
        s.ball_vel_in_world_m_s = [-2.0, 0.0, 0.0];
        assert_eq!(v(speed, Task::Football, &st, &s), 0.0);
        s.ball_in_world_m = [g.goal_center_m[0], g.goal_center_m[1] + 2.0, 0.11];
        assert!(close(
            v(
                TermKind::BallGoalDistance { sigma_m: 2.0 },
                Task::Football,
                &st,
                &s
            ),
            E1
        ));

        let st = TaskState {
            log_progress_m: 0.75,
            ..TaskState::default()
        };
        assert!(close(
            v(
                TermKind::LogProgress { distance_m: 1.5 },
                Task::LogWalk,
                &st,
                &standing()
            ),
            0.5
        ));
    }

    #[test]
    fn hovering_without_contact_is_penalised_only_near_and_untouched() {
        let st = TaskState::default();
        let hover = TermKind::Hover {
            body: Body::EitherFoot,
            target: Target::Ball,
            distance_m: 0.1,
        };
        let mut s = standing();
        s.ball_in_world_m = [0.3, -0.12, 0.11];
        s.feet_in_world_m[1] = [0.3 - 0.11 - 0.05, -0.12, 0.11];
        assert_eq!(v(hover, Task::Football, &st, &s), 1.0);
        s.contacts.force_n[Part::RightFoot as usize][Surface::Ball as usize] = 3.0;
        assert_eq!(v(hover, Task::Football, &st, &s), 0.0, "touching");
        let mut far = standing();
        far.ball_in_world_m = [2.0, 0.0, 0.11];
        assert_eq!(v(hover, Task::Football, &st, &far), 0.0, "far");
        // Over the log.
        let lg = geometry(Task::LogWalk);
        let over = TermKind::Hover {
            body: Body::BothFeet,
            target: Target::LogTop,
            distance_m: 0.12,
        };
        let mut s = standing();
        s.feet_in_world_m[0] = [1.0, 0.0, lg.log_start_top_m[2] + 0.05];
        assert_eq!(v(over, Task::LogWalk, &st, &s), 1.0);
        s.contacts.force_n[Part::RightFoot as usize][Surface::Object as usize] = 100.0;
        assert_eq!(
            v(over, Task::LogWalk, &st, &s),
            0.0,
            "the other foot stands on the log"
        );
    }

    #[test]
    fn posture_terms() {
        let st = TaskState::default();
        let mut s = standing();
        assert_eq!(v(TermKind::InversionProgress, Task::Backflip, &st, &s), 0.0);
        s.pelvis_quat_wxyz = roll(std::f64::consts::PI);
        assert!(close(
            v(TermKind::InversionProgress, Task::Backflip, &st, &s),
            1.0
        ));
        s.pelvis_quat_wxyz = roll(std::f64::consts::FRAC_PI_2);
        assert!(close(
            v(TermKind::InversionProgress, Task::Backflip, &st, &s),
            0.5
        ));
        // Upright above 0.5: 60° roll gives 0.5 uprightness → 0; 41.4° gives 0.75 → 0.5.
        let mut s = standing();
        s.pelvis_quat_wxyz = roll(0.75f64.acos());
        assert!(close(
            v(TermKind::Upright { min: 0.5 }, Task::KickTarget, &st, &s),
            0.5
        ));
        assert!(close(
            v(TermKind::Upright { min: 0.0 }, Task::KickTarget, &st, &s),
            0.75
        ));
        // Feet 0.2 m above the pelvis: half of 0.4.
        let mut s = standing();
        s.feet_in_world_m[0][2] = s.pelvis_in_world_m[2] + 0.2;
        s.feet_in_world_m[1][2] = s.pelvis_in_world_m[2] + 0.3;
        assert!(close(
            v(
                TermKind::FeetAbovePelvis { height_m: 0.4 },
                Task::Handstand,
                &st,
                &s
            ),
            0.5
        ));
        // Pelvis height over the box top counts from the box.
        let bj = geometry(Task::BoxJump);
        let on_box = standing_at([bj.box_top_center_m[0], 0.0], bj.box_top_center_m[2]);
        let ph = TermKind::PelvisHeight {
            target_m: 0.78,
            sigma_m: 0.1,
        };
        assert!(close(v(ph, Task::BoxJump, &st, &on_box), 1.0));
        let mut low = standing();
        low.pelvis_in_world_m[2] = 0.68;
        assert!(close(v(ph, Task::BoxJump, &st, &low), E1));
    }

    #[test]
    fn speed_and_settling_terms() {
        let st = TaskState::default();
        let mut s = standing();
        assert_eq!(v(TermKind::Settled, Task::BoxJump, &st, &s), 1.0);
        s.pelvis_lin_vel_in_world_m_s = [0.0, 0.5, 0.0];
        s.pelvis_ang_vel_in_body_rad_s = [0.0, 0.0, 1.5];
        assert!(close(
            v(
                TermKind::LowLinearVelocity { sigma_m_s: 0.5 },
                Task::Backflip,
                &st,
                &s
            ),
            E1
        ));
        assert!(close(
            v(
                TermKind::LowAngularVelocity { sigma_rad_s: 1.5 },
                Task::Backflip,
                &st,
                &s
            ),
            E1
        ));
        let stab = TermKind::Stability {
            sigma_m_s: 0.5,
            sigma_rad_s: 1.5,
        };
        assert!(close(v(stab, Task::KickTarget, &st, &s), E1 * E1));
        assert_eq!(v(TermKind::Settled, Task::BoxJump, &st, &s), 0.0);
        let cs = TermKind::ControlledStanding {
            surface: SurfaceSel::Object,
            sigma_m_s: 0.3,
            sigma_rad_s: 1.0,
        };
        let bj = geometry(Task::BoxJump);
        let on_box = standing_at([bj.box_top_center_m[0], 0.0], bj.box_top_center_m[2]);
        assert_eq!(v(cs, Task::BoxJump, &st, &on_box), 1.0);
        assert_eq!(v(cs, Task::BoxJump, &st, &standing()), 0.0, "on the floor");
        let mut fallen = TaskState::default();
        assert_eq!(v(TermKind::NotFallen, Task::BoxJump, &fallen, &s), 1.0);
        fallen.fallen = true;
        assert_eq!(v(TermKind::NotFallen, Task::BoxJump, &fallen, &s), 0.0);
    }

    #[test]
    fn the_swing_pays_a_foot_moving_at_the_target_near_it_and_nothing_else() {
        let g = geometry(Task::KickTarget);
        let st = TaskState::default();
        let swing = |body| TermKind::Swing {
            body,
            target: Target::Pad,
            speed_m_s: 2.5,
            sigma_m: 0.5,
        };
        let mut s = standing();
        // The right foot 0.3 m behind the pad centre and level with it.
        let c = g.pad_center_m;
        s.feet_in_world_m[1] = [c[0] - 0.3, c[1], c[2]];
        let near = (-(0.3f64 / 0.5).powi(2)).exp();
        s.feet_vel_in_world_m_s = [[0.0; 3], [2.5, 0.0, 0.0]];
        assert!(close(
            v(swing(Body::RightFoot), Task::KickTarget, &st, &s),
            near
        ));
        // Faster than the full-score speed is clamped; half the speed pays half.
        s.feet_vel_in_world_m_s[1] = [6.0, 0.0, 0.0];
        assert!(close(
            v(swing(Body::RightFoot), Task::KickTarget, &st, &s),
            near
        ));
        s.feet_vel_in_world_m_s[1] = [1.25, 0.0, 0.0];
        assert!(close(
            v(swing(Body::RightFoot), Task::KickTarget, &st, &s),
            0.5 * near
        ));
        // Moving away, or across the line to the pad, pays nothing.
        s.feet_vel_in_world_m_s[1] = [-2.5, 0.0, 0.0];
        assert_eq!(v(swing(Body::RightFoot), Task::KickTarget, &st, &s), 0.0);
        s.feet_vel_in_world_m_s[1] = [0.0, 2.5, 0.0];
        assert!(v(swing(Body::RightFoot), Task::KickTarget, &st, &s).abs() < 1e-12);
        // The still left foot pays nothing; either foot takes the swinging one.
        s.feet_vel_in_world_m_s[1] = [2.5, 0.0, 0.0];
        assert_eq!(v(swing(Body::LeftFoot), Task::KickTarget, &st, &s), 0.0);
        assert!(close(
            v(swing(Body::EitherFoot), Task::KickTarget, &st, &s),
            near
        ));
        // The same swing 1 m farther off is paid by the kernel's tail only.
        s.feet_in_world_m[1][0] -= 1.0;
        let far = v(swing(Body::RightFoot), Task::KickTarget, &st, &s);
        assert!(close(far, (-(1.3f64 / 0.5).powi(2)).exp()), "{far}");
        // Only feet carry velocities; targets and widths are checked.
        for bad in [Body::RightPalm, Body::EitherPalm, Body::Pelvis] {
            let e = swing(bad).check(Task::KickTarget).unwrap_err();
            assert!(e.contains("foot selector"), "{e}");
        }
        assert!(swing(Body::RightFoot).check(Task::Football).is_err());
        let e = TermKind::Swing {
            body: Body::RightFoot,
            target: Target::Pad,
            speed_m_s: 0.0,
            sigma_m: 0.5,
        }
        .check(Task::KickTarget)
        .unwrap_err();
        assert!(e.contains("speed_m_s"), "{e}");
    }

    #[test]
    fn invalid_and_non_top_contacts() {
        let st = TaskState::default();
        let mut s = standing();
        let inv = TermKind::InvalidContact { allow_hands: false };
        let inv_hands = TermKind::InvalidContact { allow_hands: true };
        assert_eq!(v(inv, Task::BoxJump, &st, &s), 0.0);
        s.contacts.force_n[Part::LeftHand as usize][Surface::Floor as usize] = 40.0;
        assert_eq!(v(inv, Task::BoxJump, &st, &s), 1.0);
        assert_eq!(v(inv_hands, Task::Handstand, &st, &s), 0.0);
        s.contacts.limb_on_env = true; // a knee down
        assert_eq!(v(inv_hands, Task::Handstand, &st, &s), 1.0);
        let mut s = standing();
        assert_eq!(v(TermKind::NonTopContact, Task::BoxJump, &st, &s), 0.0);
        s.contacts.force_n[Part::RightFoot as usize][Surface::ObjectSide as usize] = 20.0;
        assert_eq!(v(TermKind::NonTopContact, Task::BoxJump, &st, &s), 1.0);
        assert!(TermKind::NonTopContact.check(Task::Football).is_err());
    }

    #[test]
    fn gates_weights_and_the_success_override() {
        let g = geometry(Task::KickTarget);
        let after = Term {
            name: "after".into(),
            weight: 0.4,
            kind: TermKind::NotFallen,
            after: Some(Event::Strike),
            until: None,
        };
        let until = Term {
            name: "until".into(),
            weight: 0.2,
            kind: TermKind::NotFallen,
            after: None,
            until: Some(Event::Strike),
        };
        let pen = Term {
            name: "pen".into(),
            weight: -0.5,
            kind: TermKind::InvalidContact { allow_hands: false },
            after: None,
            until: None,
        };
        let c = Candidate {
            name: "c".into(),
            note: String::new(),
            set_to_one_on_success: false,
            terms: vec![after, until, pen],
        };
        let mut s = standing();
        s.contacts.trunk_on_env = true;
        let mut st = TaskState::default();
        let mut vals = [0.0; 3];
        assert!(close(c.evaluate(&g, &st, &s, &mut vals), 0.2 - 0.5));
        assert_eq!(vals, [1.0, 1.0, 1.0], "values are ungated");
        st.strike_latched = true;
        assert!(close(c.evaluate(&g, &st, &s, &mut vals), 0.4 - 0.5));
        // Box jump: exactly 1 while the success condition holds.
        let bj = geometry(Task::BoxJump);
        let spec = crate::TaskSpec::bundled(Task::BoxJump).unwrap();
        let table = &spec.candidates[0];
        let on_box = standing_at([bj.box_top_center_m[0], 0.0], bj.box_top_center_m[2]);
        let mut vals = vec![0.0; table.terms.len()];
        let st = TaskState::default();
        assert_eq!(table.evaluate(&bj, &st, &on_box, &mut vals), 1.0);
        let r = spec.candidates[2].evaluate(&bj, &st, &on_box, &mut vals);
        assert!(r < 1.0 && r > 0.5, "without the override: {r}");
    }
}
