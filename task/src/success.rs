//! The success criteria of the method's Table IV, written by hand (never taken from a model's
//! output), and the definitions they rest on.
//!
//! | task | instantaneous condition | held |
//! |---|---|---|
//! | kick target | the strike has latched at ≥ 2.0 m/s, upright ≥ 0.80, settled | 2.0 s |
//! | football | the ball has entered the goal region, upright ≥ 0.80, settled | 2.0 s |
//! | backflip | the root has been fully inverted, both feet touch the floor inside the landing region, upright ≥ 0.80, settled | 2.0 s |
//! | box jump | both feet touch the box's top face, upright ≥ 0.80, settled | 2.0 s |
//! | handstand | both hands touch the support patch, both feet ≥ 0.40 m above the pelvis | 0.5 s |
//! | log walk | net displacement along the log since stepping on it ≥ 1.0 m, never fallen | — |
//!
//! A hold timer ([`crate::state::TaskState::hold_s`]) counts the consecutive time the condition
//! holds at physics rate and restarts when it breaks; success latches once it reaches the hold.
//! An episode succeeds when success has latched and the robot has not fallen
//! ([`crate::state::TaskState::succeeded`]).
//!
//! **Settled** ([`settled`]): the pelvis moves slower than [`SETTLED_LIN_SPEED_M_S`] and turns
//! slower than [`SETTLED_ANG_SPEED_RAD_S`]. The method does not define it; these bounds are a
//! robot standing still with normal balance sway (measured here: the G1 standing under the stiff
//! standing gains for 10 s stays below 0.07 m/s and 0.12 rad/s after its first 0.1 s) but exclude walking, landing impacts and a tumble (a
//! backflip rotates at 5–8 rad/s, a landing sinks at > 1 m/s). Arms and joints may move.

use g1_model::mjcf::Task;

use crate::geometry::Geometry;
use crate::sample::{Part, Sample, Surface};
use crate::state::TaskState;

/// Upright: the pelvis body z axis within ≈ 37° of the world z (Table IV: 0.80).
pub const UPRIGHT_MIN: f64 = 0.80;
/// Settled: pelvis linear speed bound, m/s.
pub const SETTLED_LIN_SPEED_M_S: f64 = 0.3;
/// Settled: pelvis angular speed bound, rad/s.
pub const SETTLED_ANG_SPEED_RAD_S: f64 = 1.0;
/// Kick target: the strike speed a success needs, m/s.
pub const STRIKE_SPEED_MIN_M_S: f64 = 2.0;
/// Handstand: both feet this far above the pelvis, m.
pub const FEET_ABOVE_PELVIS_M: f64 = 0.40;
/// Log walk: the net displacement along the log a success needs, m.
pub const LOG_DISTANCE_M: f64 = 1.0;

/// How long the condition must hold, s (0 for the log walk: reaching the distance is enough;
/// infinite for the flat scene, which has no task).
pub fn hold_s(task: Task) -> f64 {
    match task {
        Task::KickTarget | Task::Football | Task::Backflip | Task::BoxJump => 2.0,
        Task::Handstand => 0.5,
        Task::LogWalk => 0.0,
        Task::Flat => f64::INFINITY,
    }
}

/// Settled (module docs).
pub fn settled(s: &Sample) -> bool {
    s.lin_speed_m_s() <= SETTLED_LIN_SPEED_M_S && s.ang_speed_rad_s() <= SETTLED_ANG_SPEED_RAD_S
}

/// Upright ≥ 0.80.
pub fn upright(s: &Sample) -> bool {
    s.uprightness() >= UPRIGHT_MIN
}

/// Both feet touch the box's top face.
pub fn feet_on_box_top(s: &Sample) -> [bool; 2] {
    [Part::LeftFoot, Part::RightFoot].map(|p| s.contacts.touches(p, Surface::Object))
}

/// Each foot touches the floor inside the landing region.
pub fn feet_in_landing(g: &Geometry, s: &Sample) -> [bool; 2] {
    [(Part::LeftFoot, 0), (Part::RightFoot, 1)].map(|(p, k)| {
        s.contacts.touches(p, Surface::Floor) && g.in_landing_region(&s.feet_in_world_m[k])
    })
}

/// Each hand touches the support patch.
pub fn palms_on_patch(s: &Sample) -> [bool; 2] {
    [Part::LeftHand, Part::RightHand].map(|p| s.contacts.touches(p, Surface::Object))
}

/// Each foot touches the log's upper half.
pub fn feet_on_log(s: &Sample) -> [bool; 2] {
    [Part::LeftFoot, Part::RightFoot].map(|p| s.contacts.touches(p, Surface::Object))
}

/// The lower foot's height above the pelvis, m.
pub fn feet_above_pelvis_m(s: &Sample) -> f64 {
    s.feet_in_world_m[0][2].min(s.feet_in_world_m[1][2]) - s.pelvis_in_world_m[2]
}

/// Table IV's instantaneous condition (module docs) given the latched state.
pub fn condition(g: &Geometry, state: &TaskState, s: &Sample) -> bool {
    let standing = || upright(s) && settled(s);
    match g.task() {
        Task::Flat => false,
        Task::KickTarget => {
            state.strike_latched && state.strike_speed_m_s >= STRIKE_SPEED_MIN_M_S && standing()
        }
        Task::Football => state.ball_in_goal_latched && standing(),
        Task::Backflip => {
            state.inversion_latched && feet_in_landing(g, s) == [true, true] && standing()
        }
        Task::BoxJump => feet_on_box_top(s) == [true, true] && standing(),
        Task::Handstand => {
            palms_on_patch(s) == [true, true] && feet_above_pelvis_m(s) >= FEET_ABOVE_PELVIS_M
        }
        Task::LogWalk => state.log_progress_m >= LOG_DISTANCE_M && !state.fallen,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture::{DT, geometry, roll, standing, standing_at};
    use crate::sample::NUM_SURFACES;

    /// Feed `n` physics steps of `s` to a state.
    fn feed(g: &Geometry, st: &mut TaskState, s: &Sample, n: usize) {
        for _ in 0..n {
            st.update(g, s, DT);
        }
    }

    /// 2.0 s and 0.5 s in physics steps, and one step fewer ("just short").
    const HOLD_2S: usize = 480;
    const HOLD_HALF_S: usize = 120;

    fn with_strike(speed_m_s: f64) -> (Geometry, TaskState) {
        let g = geometry(Task::KickTarget);
        let mut st = TaskState::default();
        // The right foot reaches the pad moving at `speed` (one physics step of travel).
        let mut before = standing();
        before.feet_in_world_m[1] = g.pad_center_m;
        before.contacts.force_n[Part::RightFoot as usize] = [0.0; NUM_SURFACES];
        st.update(&g, &before, DT);
        let mut hit = before;
        hit.feet_vel_in_world_m_s[1] = [speed_m_s, 0.0, 0.0];
        hit.contacts.force_n[Part::RightFoot as usize][Surface::Object as usize] = 150.0;
        st.update(&g, &hit, DT);
        (g, st)
    }

    #[test]
    fn kick_target_needs_a_fast_strike_and_two_settled_seconds() {
        let (g, mut st) = with_strike(STRIKE_SPEED_MIN_M_S);
        assert!(st.strike_latched && st.strike_speed_m_s == 2.0);
        // The hit's own step already counts (the robot is upright and still when it strikes).
        assert_eq!(st.hold_s, DT);
        feed(&g, &mut st, &standing(), HOLD_2S - 2);
        assert!(!st.success_latched, "just short of 2.0 s");
        feed(&g, &mut st, &standing(), 1);
        assert!(st.succeeded(), "held 2.0 s");
        let (g, mut slow) = with_strike(1.99);
        feed(&g, &mut slow, &standing(), 2 * HOLD_2S);
        assert!(!slow.success_latched, "a 1.99 m/s strike");
        // Tilted to 0.79 uprightness: not upright.
        let (g, mut st) = with_strike(3.0);
        let mut tilted = standing();
        tilted.pelvis_quat_wxyz = roll(0.79f64.acos());
        feed(&g, &mut st, &tilted, 2 * HOLD_2S);
        assert!(!st.success_latched);
        // Not settled: swaying at 0.31 m/s.
        let (g, mut st) = with_strike(3.0);
        let mut moving = standing();
        moving.pelvis_lin_vel_in_world_m_s = [0.31, 0.0, 0.0];
        feed(&g, &mut st, &moving, 2 * HOLD_2S);
        assert!(!st.success_latched);
        // A break in the hold restarts it.
        let (g, mut st) = with_strike(3.0);
        feed(&g, &mut st, &standing(), HOLD_2S - 10);
        feed(&g, &mut st, &moving, 1);
        assert_eq!(st.hold_s, 0.0);
        feed(&g, &mut st, &standing(), HOLD_2S - 1);
        assert!(!st.success_latched);
    }

    #[test]
    fn a_ten_millisecond_contact_between_two_policy_steps_latches() {
        let g = geometry(Task::KickTarget);
        let mut st = TaskState::default();
        let mut away = standing();
        away.contacts.force_n[Part::RightFoot as usize] = [0.0; NUM_SURFACES];
        let mut at_control_steps = Vec::new();
        // Two control periods of 8 physics steps: the foot touches the pad in steps 3–5 of the
        // first one (12.5 ms), never at a control step (the 8th).
        for k in 1..=16 {
            let mut s = away;
            if (3..=5).contains(&k) {
                s.feet_in_world_m[1] = g.pad_center_m;
                s.feet_vel_in_world_m_s[1] = [3.2, 0.0, 0.0];
                s.contacts.force_n[Part::RightFoot as usize][Surface::Object as usize] = 80.0;
            }
            st.update(&g, &s, DT);
            if k % 8 == 0 {
                at_control_steps.push(s.contacts.touches(Part::RightFoot, Surface::Object));
            }
        }
        assert_eq!(
            at_control_steps,
            [false, false],
            "a control-rate look misses it"
        );
        assert!(st.strike_latched && st.strike_speed_m_s == 3.2);
        assert!((st.strike_t_s.unwrap() - 3.0 * DT).abs() < 1e-12);
    }

    #[test]
    fn football_needs_the_ball_in_the_goal_and_a_settled_hold() {
        let g = geometry(Task::Football);
        let mut st = TaskState::default();
        let mut s = standing();
        s.ball_in_world_m = [g.goal_center_m[0] - 0.05, 0.0, 0.11];
        feed(&g, &mut st, &s, 3 * HOLD_2S);
        assert!(
            !st.ball_in_goal_latched && !st.success_latched,
            "just short of the goal"
        );
        s.ball_in_world_m = [g.goal_center_m[0] + 0.05, 0.0, 0.11];
        feed(&g, &mut st, &s, 1);
        assert!(st.ball_in_goal_latched);
        // The ball may roll on; the latch holds.
        s.ball_in_world_m = [9.0, 0.0, 0.11];
        feed(&g, &mut st, &s, HOLD_2S - 2);
        assert!(!st.success_latched);
        feed(&g, &mut st, &s, 1);
        assert!(st.succeeded());
    }

    #[test]
    fn backflip_needs_the_inversion_then_both_feet_in_the_region() {
        let g = geometry(Task::Backflip);
        let c = g.landing_center_m;
        let landed = standing_at([c[0] - 0.04, c[1]], 0.0);
        let mut st = TaskState::default();
        feed(&g, &mut st, &landed, 3 * HOLD_2S);
        assert!(!st.success_latched, "no inversion");
        let mut flip = landed;
        flip.pelvis_quat_wxyz = roll(std::f64::consts::PI * 0.8); // uprightness −0.81
        flip.contacts = Default::default();
        flip.pelvis_in_world_m[2] = 1.0;
        feed(&g, &mut st, &flip, 1);
        assert!(st.inversion_latched);
        feed(&g, &mut st, &landed, HOLD_2S);
        assert!(st.succeeded());
        // Short of fully inverted (uprightness −0.79), or one foot outside the region.
        let mut st = TaskState::default();
        flip.pelvis_quat_wxyz = roll((-0.79f64).acos());
        feed(&g, &mut st, &flip, 1);
        assert!(!st.inversion_latched);
        let mut st = TaskState {
            inversion_latched: true,
            ..TaskState::default()
        };
        let mut outside = landed;
        outside.feet_in_world_m[0][0] = c[0] + g.landing_half_size_m[0] + 0.01;
        feed(&g, &mut st, &outside, 3 * HOLD_2S);
        assert!(!st.success_latched);
    }

    #[test]
    fn box_jump_needs_both_feet_on_the_top_face() {
        let g = geometry(Task::BoxJump);
        let top = g.box_top_center_m;
        let on_box = standing_at([top[0], top[1]], top[2]);
        let mut st = TaskState::default();
        feed(&g, &mut st, &on_box, HOLD_2S - 1);
        assert!(!st.success_latched && st.on_box_top_latched);
        feed(&g, &mut st, &on_box, 1);
        assert!(st.succeeded());
        let mut one = on_box;
        one.contacts.force_n[Part::LeftFoot as usize][Surface::Object as usize] = 0.0;
        one.contacts.force_n[Part::LeftFoot as usize][Surface::ObjectSide as usize] = 50.0;
        let mut st = TaskState::default();
        feed(&g, &mut st, &one, 3 * HOLD_2S);
        assert!(!st.success_latched, "one foot on the box's side");
    }

    #[test]
    fn handstand_needs_both_hands_and_the_feet_040_m_above_the_pelvis_for_half_a_second() {
        let g = geometry(Task::Handstand);
        let p = g.patch_top_center_m;
        let mut hs = standing();
        hs.contacts = Default::default();
        hs.pelvis_in_world_m = [p[0], 0.0, 0.9];
        hs.pelvis_quat_wxyz = roll(std::f64::consts::PI);
        hs.palms_in_world_m = [[p[0], 0.15, p[2]], [p[0], -0.15, p[2]]];
        for part in [Part::LeftHand, Part::RightHand] {
            hs.contacts.force_n[part as usize][Surface::Object as usize] = 160.0;
        }
        hs.feet_in_world_m = [[p[0], 0.1, 1.3], [p[0], -0.1, 1.3]];
        let mut st = TaskState::default();
        feed(&g, &mut st, &hs, HOLD_HALF_S - 1);
        assert!(!st.success_latched && st.bilateral_palm_latched);
        feed(&g, &mut st, &hs, 1);
        assert!(st.succeeded(), "{st:?}");
        let mut low = hs;
        low.feet_in_world_m[1][2] = 0.9 + 0.39;
        let mut st = TaskState::default();
        feed(&g, &mut st, &low, 4 * HOLD_HALF_S);
        assert!(!st.success_latched, "a foot 0.39 m above the pelvis");
        let mut one = hs;
        one.contacts.force_n[Part::RightHand as usize] = [0.0; NUM_SURFACES];
        let mut st = TaskState::default();
        feed(&g, &mut st, &one, 4 * HOLD_HALF_S);
        assert!(!st.success_latched, "one hand");
    }

    #[test]
    fn log_walk_needs_a_metre_along_the_log_without_falling() {
        let g = geometry(Task::LogWalk);
        let z = g.log_start_top_m[2];
        let on_log = |x: f64| {
            let mut s = standing_at([x, 0.0], z);
            s.feet_in_world_m = [[x + 0.1, 0.0, z], [x - 0.1, 0.0, z]];
            s
        };
        let mut st = TaskState::default();
        // Before the log: on the floor.
        feed(&g, &mut st, &standing(), 10);
        assert!(st.log_start_along_m.is_none());
        feed(&g, &mut st, &on_log(0.5), 1);
        assert_eq!(st.log_start_along_m, Some(0.2));
        feed(&g, &mut st, &on_log(1.49), 1);
        assert!(!st.success_latched && (st.log_progress_m - 0.99).abs() < 1e-12);
        feed(&g, &mut st, &on_log(1.5), 1);
        assert!(st.succeeded());
        // Stepping off to the floor does not count as progress along the log.
        let mut st = TaskState::default();
        feed(&g, &mut st, &on_log(0.5), 1);
        let mut off = standing_at([2.5, 0.3], 0.0);
        off.feet_in_world_m[1][1] = 0.4;
        feed(&g, &mut st, &off, 1);
        assert!(!st.success_latched && st.log_progress_m == 0.0);
        // A fall spoils a success.
        let mut st = TaskState::default();
        feed(&g, &mut st, &on_log(0.5), 1);
        let mut down = on_log(0.9);
        down.contacts.trunk_on_env = true;
        feed(&g, &mut st, &down, 1);
        feed(&g, &mut st, &on_log(2.0), 1);
        assert!(st.fallen && !st.succeeded());
    }

    #[test]
    fn falls_are_trunk_contacts_or_a_low_pelvis_over_the_support() {
        let g = geometry(Task::BoxJump);
        let mut st = TaskState::default();
        let mut s = standing();
        s.pelvis_in_world_m[2] = 0.31;
        feed(&g, &mut st, &s, 1);
        assert!(!st.fallen, "a deep crouch");
        // On the box top a pelvis 0.29 m above the top is down.
        let top = g.box_top_center_m;
        let mut s = standing_at([top[0], 0.0], top[2]);
        s.pelvis_in_world_m[2] = top[2] + 0.29;
        feed(&g, &mut st, &s, 1);
        assert!(st.fallen);
        assert_eq!(hold_s(Task::Flat), f64::INFINITY);
        let mut st = TaskState::default();
        feed(&geometry(Task::Flat), &mut st, &standing(), 10);
        assert!(!st.success_latched, "flat has no task");
    }
}
