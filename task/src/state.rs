//! The per-world, per-episode task state: latched events, hold timers, the peak strike speed,
//! the start position on the log. Updated from every physics step's [`Sample`], reset at each
//! episode, serialisable (training resume files carry it).

use g1_model::mjcf::Task;
use serde::{Deserialize, Serialize};

use crate::geometry::Geometry;
use crate::sample::{Part, Sample, Surface, norm};
use crate::success;

/// Events that latch within an episode (reward gates and the task observation use them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Event {
    /// A foot touched the kick pad (kick target).
    Strike,
    /// The robot touched the ball (football).
    BallContact,
    /// The ball entered the goal region (football).
    BallInGoal,
    /// The pelvis was fully inverted (backflip): uprightness ≤ [`INVERTED_UPRIGHTNESS`].
    Inversion,
    /// Both hands touched the patch at once (handstand).
    BilateralPalmContact,
    /// Both feet stood on the box's top face at once (box jump).
    OnBoxTop,
    /// A foot stood on the log with neither foot on the floor (log walk).
    OnLog,
}

impl Event {
    /// Every event.
    pub const ALL: [Event; 7] = [
        Event::Strike,
        Event::BallContact,
        Event::BallInGoal,
        Event::Inversion,
        Event::BilateralPalmContact,
        Event::OnBoxTop,
        Event::OnLog,
    ];

    /// Name in specs.
    pub fn name(self) -> &'static str {
        match self {
            Event::Strike => "strike",
            Event::BallContact => "ball-contact",
            Event::BallInGoal => "ball-in-goal",
            Event::Inversion => "inversion",
            Event::BilateralPalmContact => "bilateral-palm-contact",
            Event::OnBoxTop => "on-box-top",
            Event::OnLog => "on-log",
        }
    }

    /// The task the event belongs to.
    pub fn task(self) -> Task {
        match self {
            Event::Strike => Task::KickTarget,
            Event::BallContact | Event::BallInGoal => Task::Football,
            Event::Inversion => Task::Backflip,
            Event::BilateralPalmContact => Task::Handstand,
            Event::OnBoxTop => Task::BoxJump,
            Event::OnLog => Task::LogWalk,
        }
    }
}

/// Fully inverted: the pelvis body z axis within ≈ 37° of straight down (the mirror of the
/// 0.80 upright bound).
pub const INVERTED_UPRIGHTNESS: f64 = -0.80;
/// A fall: the pelvis origin this close to the support surface under it, m (standing 0.78, a
/// deep landing crouch ≈ 0.45; sitting or lying on the floor < 0.3).
pub const FALLEN_PELVIS_HEIGHT_M: f64 = 0.30;

/// The task state of one world's episode.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TaskState {
    /// Time since the episode's start, s (physics steps × dt).
    pub t_s: f64,
    /// Physics steps sampled this episode.
    pub samples: u64,
    /// The feet of the last sample (finite-difference foot velocities).
    pub prev_feet_in_world_m: Option<[[f64; 3]; 2]>,
    /// The robot has fallen (latched): a trunk collider touched the floor or an object, or the
    /// pelvis came within [`FALLEN_PELVIS_HEIGHT_M`] of the support under it.
    pub fallen: bool,
    /// Kick: a foot touched the pad.
    pub strike_latched: bool,
    /// Kick: the fastest a foot moved while touching the pad, m/s (0 before the strike).
    pub strike_speed_m_s: f64,
    /// Kick: time of the strike, s.
    pub strike_t_s: Option<f64>,
    /// Football: the robot touched the ball.
    pub ball_contact_latched: bool,
    /// Football: the ball entered the goal region.
    pub ball_in_goal_latched: bool,
    /// Backflip: the pelvis was fully inverted.
    pub inversion_latched: bool,
    /// Handstand: both hands touched the patch at once.
    pub bilateral_palm_latched: bool,
    /// Box jump: both feet stood on the top face at once.
    pub on_box_top_latched: bool,
    /// Log walk: the pelvis position along the log when the robot first stood on it, m.
    pub log_start_along_m: Option<f64>,
    /// Log walk: net displacement along the log since then, at the last step on the log, m.
    pub log_progress_m: f64,
    /// Consecutive time the success condition has held, s.
    pub hold_s: f64,
    /// Success has latched (the hold was reached).
    pub success_latched: bool,
    /// When it latched, s.
    pub success_t_s: Option<f64>,
}

impl TaskState {
    /// Whether an event has latched.
    pub fn latched(&self, e: Event) -> bool {
        match e {
            Event::Strike => self.strike_latched,
            Event::BallContact => self.ball_contact_latched,
            Event::BallInGoal => self.ball_in_goal_latched,
            Event::Inversion => self.inversion_latched,
            Event::BilateralPalmContact => self.bilateral_palm_latched,
            Event::OnBoxTop => self.on_box_top_latched,
            Event::OnLog => self.log_start_along_m.is_some(),
        }
    }

    /// The episode succeeds: success latched and the robot never fell.
    pub fn succeeded(&self) -> bool {
        self.success_latched && !self.fallen
    }

    /// The success hold timer over the required hold, in [0, 1] (1 once succeeded).
    pub fn hold_progress(&self, task: Task) -> f64 {
        let need = success::hold_s(task);
        if self.success_latched {
            1.0
        } else if need > 0.0 && need.is_finite() {
            (self.hold_s / need).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    /// Advance by one physics step of `dt_s` that produced `s`.
    pub fn update(&mut self, g: &Geometry, s: &Sample, dt_s: f64) {
        self.t_s += dt_s;
        self.samples += 1;
        self.prev_feet_in_world_m = Some(s.feet_in_world_m);
        let c = &s.contacts;
        let p = s.pelvis_in_world_m;
        if c.trunk_on_env || p[2] - g.support_height_m([p[0], p[1]]) < FALLEN_PELVIS_HEIGHT_M {
            self.fallen = true;
        }
        match g.task() {
            Task::Flat => {}
            Task::KickTarget => {
                for (k, part) in [(0, Part::LeftFoot), (1, Part::RightFoot)] {
                    if c.touches(part, Surface::Object) {
                        if !self.strike_latched {
                            self.strike_latched = true;
                            self.strike_t_s = Some(self.t_s);
                        }
                        self.strike_speed_m_s =
                            self.strike_speed_m_s.max(norm(&s.feet_vel_in_world_m_s[k]));
                    }
                }
            }
            Task::Football => {
                self.ball_contact_latched |= c.robot_on_ball;
                self.ball_in_goal_latched |= g.in_goal(&s.ball_in_world_m);
            }
            Task::Backflip => {
                self.inversion_latched |= s.uprightness() <= INVERTED_UPRIGHTNESS;
            }
            Task::Handstand => {
                self.bilateral_palm_latched |= success::palms_on_patch(s) == [true, true];
            }
            Task::BoxJump => {
                self.on_box_top_latched |= success::feet_on_box_top(s) == [true, true];
            }
            Task::LogWalk => {
                let on_log = success::feet_on_log(s).contains(&true)
                    && !c.touches(Part::LeftFoot, Surface::Floor)
                    && !c.touches(Part::RightFoot, Surface::Floor);
                if on_log {
                    let along = g.along_log_m(&p);
                    let start = *self.log_start_along_m.get_or_insert(along);
                    self.log_progress_m = along - start;
                }
            }
        }
        let holds = success::condition(g, self, s);
        self.hold_s = if holds { self.hold_s + dt_s } else { 0.0 };
        // 1e-9 s absorbs the rounding of summed physics steps (480 × 1/240 s).
        if holds && !self.success_latched && self.hold_s + 1e-9 >= success::hold_s(g.task()) {
            self.success_latched = true;
            self.success_t_s = Some(self.t_s);
        }
    }
}
