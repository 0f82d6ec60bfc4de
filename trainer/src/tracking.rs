//! The tracking reward's body terms, the terminations by rule, and the start-state noise: the
//! settings with which the public G1 trackers that hold real human motions (BeyondMimic's
//! `whole_body_tracking`, mjlab's tracking task; `../shared/tracking-recipe.md`) shape an
//! episode, each a setting beside the method's own.
//!
//! **Bodies.** [`TRACKED_BODIES`] are the 14 links those trackers follow (pelvis, hips, knees,
//! ankles, torso, shoulders, elbows, wrists); the **anchor** is the torso ([`ANCHOR`]). Poses
//! come from the model's own forward kinematics ([`g1_model::kinematics::body_frames`]) for the
//! robot and the reference alike, so both sides are measured by the same code. Body velocities
//! are finite differences over the control period, on both sides: the reference's from its
//! frames one period apart, the robot's from its poses before and after the step.
//!
//! **Anchor-relative targets.** A reference body's target is the reference's shape carried to
//! the robot: `p̂_b = [robot anchor x, y; reference anchor z] + R_z(Δψ)·(p_b − p_anchor)` and
//! `q̂_b = q_z(Δψ) ⊗ q_b`, with Δψ the heading of the robot's anchor relative to the
//! reference's. A robot that lags or drifts is then judged by its posture, not by where it
//! stands; the anchor terms alone pay for the world position.
//!
//! **Reward** ([`BodyReward`], inside the method's four families, `r = Σₘ wₘ·exp(−eₘ/σₘ²) /
//! Σₘ wₘ` + penalties): root ← the anchor's world position and orientation; end effectors ←
//! the bodies' anchor-relative positions; joint pose ← the bodies' anchor-relative
//! orientations; joint velocity ← the bodies' linear and angular velocities. Each `eₘ` is the
//! mean over bodies of a squared error (m², rad², (m/s)², (rad/s)²). The penalties are the
//! action rate `‖aₜ − aₜ₋₁‖²` and the joint angles beyond 90 % of their range (rad), in the
//! normalised reward's units (the trackers' weights divided by their Σ w = 5).
//!
//! **Terminations** ([`Terminations`], each firing rule named by [`Rule`]): the method's
//! (pelvis 3-D distance, hands/feet rms, pelvis below the reference) or the trackers' (the
//! anchor's height error, the difference of the anchor's projected-gravity z, any hand or foot
//! link's height error; no horizontal test, so an upright robot that lags can still learn to
//! step). The tilt test and the task layer's fall apply under both.

use g1_model::kinematics::{Frame, body_frames, quat_mul};
use g1_model::{JOINTS, NUM_JOINTS, body_index};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The bodies tracked, in order (BeyondMimic's and mjlab's G1 list).
pub const TRACKED_BODIES: [&str; 14] = [
    "pelvis",
    "left_hip_roll_link",
    "left_knee_link",
    "left_ankle_roll_link",
    "right_hip_roll_link",
    "right_knee_link",
    "right_ankle_roll_link",
    "torso_link",
    "left_shoulder_roll_link",
    "left_elbow_link",
    "left_wrist_yaw_link",
    "right_shoulder_roll_link",
    "right_elbow_link",
    "right_wrist_yaw_link",
];
/// Number of tracked bodies.
pub const N_TRACKED: usize = TRACKED_BODIES.len();
/// The anchor body (index into [`TRACKED_BODIES`]): the torso.
pub const ANCHOR: usize = 7;
/// The end-effector links of the height termination (indices into [`TRACKED_BODIES`]): the
/// ankle-roll and wrist-yaw links.
pub const END_EFFECTORS: [usize; 4] = [3, 6, 10, 13];

/// Indices of [`TRACKED_BODIES`] in [`g1_model::BODIES`] (a unit test checks every name).
fn tracked_index() -> [usize; N_TRACKED] {
    core::array::from_fn(|k| body_index(TRACKED_BODIES[k]).unwrap_or(0))
}

/// World poses of the tracked bodies (positions m, orientations **wxyz**).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPoses {
    /// Positions in the world, m.
    pub pos_m: [[f64; 3]; N_TRACKED],
    /// Orientations in the world, wxyz.
    pub quat_wxyz: [[f64; 4]; N_TRACKED],
}

impl BodyPoses {
    /// The tracked bodies' poses for a pelvis pose and joint angles.
    pub fn of(
        pelvis_in_world_m: [f64; 3],
        pelvis_quat_wxyz: [f64; 4],
        q_rad: &[f64; NUM_JOINTS],
    ) -> Self {
        let frames = body_frames(
            &Frame {
                pos_m: pelvis_in_world_m,
                quat_wxyz: pelvis_quat_wxyz,
            },
            q_rad,
        );
        let idx = tracked_index();
        BodyPoses {
            pos_m: core::array::from_fn(|k| frames[idx[k]].pos_m),
            quat_wxyz: core::array::from_fn(|k| frames[idx[k]].quat_wxyz),
        }
    }
}

/// Poses now and the velocities over the last control period (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyMotion {
    /// Poses now.
    pub now: BodyPoses,
    /// Linear velocities, m/s.
    pub lin_vel_m_s: [[f64; 3]; N_TRACKED],
    /// Angular velocities in the world frame, rad/s.
    pub ang_vel_rad_s: [[f64; 3]; N_TRACKED],
}

impl BodyMotion {
    /// Finite-difference motion from `before` to `now` over `dt_s`.
    pub fn between(before: &BodyPoses, now: &BodyPoses, dt_s: f64) -> Self {
        BodyMotion {
            now: *now,
            lin_vel_m_s: core::array::from_fn(|k| {
                core::array::from_fn(|i| (now.pos_m[k][i] - before.pos_m[k][i]) / dt_s)
            }),
            ang_vel_rad_s: core::array::from_fn(|k| {
                // ω (world) from q_now ⊗ q_before⁻¹.
                let d = quat_mul(&now.quat_wxyz[k], &conj(&before.quat_wxyz[k]));
                let v = log_map(&d);
                [v[0] / dt_s, v[1] / dt_s, v[2] / dt_s]
            }),
        }
    }
}

fn conj(q: &[f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Rotation vector (axis × angle, rad) of a unit quaternion, the shorter way round.
fn log_map(q: &[f64; 4]) -> [f64; 3] {
    let s = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let (w, v) = (s * q[0], [s * q[1], s * q[2], s * q[3]]);
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n < 1e-12 {
        return [2.0 * v[0], 2.0 * v[1], 2.0 * v[2]];
    }
    let angle = 2.0 * n.atan2(w);
    [v[0] / n * angle, v[1] / n * angle, v[2] / n * angle]
}

/// The angle between two orientations, rad (in [0, π]).
pub fn angle_between(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let v = log_map(&quat_mul(a, &conj(b)));
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Yaw-only quaternion of a heading ψ (wxyz).
fn yaw_quat(psi: f64) -> [f64; 4] {
    [(0.5 * psi).cos(), 0.0, 0.0, (0.5 * psi).sin()]
}

/// The reference's bodies carried to the robot's anchor (module docs): positions with the
/// robot anchor's x, y and the reference anchor's height, orientations turned by the heading
/// difference.
pub fn anchor_relative(reference: &BodyPoses, robot: &BodyPoses) -> BodyPoses {
    use g1_model::contract::{heading_rad, rotate};
    let dpsi = heading_rad(&robot.quat_wxyz[ANCHOR]) - heading_rad(&reference.quat_wxyz[ANCHOR]);
    let turn = yaw_quat(dpsi);
    let ra = reference.pos_m[ANCHOR];
    let base = [robot.pos_m[ANCHOR][0], robot.pos_m[ANCHOR][1], ra[2]];
    BodyPoses {
        pos_m: core::array::from_fn(|k| {
            let p = reference.pos_m[k];
            let d = rotate(&turn, &[p[0] - ra[0], p[1] - ra[1], p[2] - ra[2]]);
            [base[0] + d[0], base[1] + d[1], base[2] + d[2]]
        }),
        quat_wxyz: core::array::from_fn(|k| quat_mul(&turn, &reference.quat_wxyz[k])),
    }
}

/// One kernel of the reward: `weight · exp(−e / σ²)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Kernel {
    /// Weight.
    pub weight: f64,
    /// Tolerance σ, in the error's unit (m, rad, m/s, rad/s).
    pub sigma: f64,
}

impl Kernel {
    /// `exp(−e / σ²)`.
    pub fn value(&self, mean_sq_error: f64) -> f64 {
        (-mean_sq_error / (self.sigma * self.sigma)).exp()
    }
}

/// The body-relative tracking reward (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyReward {
    /// The anchor's world position (root family).
    pub anchor_pos: Kernel,
    /// The anchor's world orientation (root family).
    pub anchor_ori: Kernel,
    /// Bodies' anchor-relative positions (end-effector family).
    pub body_pos: Kernel,
    /// Bodies' anchor-relative orientations (joint-pose family).
    pub body_ori: Kernel,
    /// Bodies' linear velocities (joint-velocity family).
    pub body_lin_vel: Kernel,
    /// Bodies' angular velocities (joint-velocity family).
    pub body_ang_vel: Kernel,
    /// Penalty per unit of `‖aₜ − aₜ₋₁‖²` (normalised reward units).
    pub action_rate: f64,
    /// Penalty per rad of joint angle beyond [`BodyReward::soft_limit`] of its range.
    pub joint_limit: f64,
    /// The share of each joint's range (about its middle) that is free of the limit penalty.
    pub soft_limit: f64,
}

impl BodyReward {
    /// BeyondMimic's and mjlab's weights and tolerances: anchor position σ 0.3 m and
    /// orientation σ 0.4 rad at weight 0.5; bodies' positions σ 0.3 m, orientations σ 0.4 rad,
    /// linear velocities σ 1.0 m/s, angular velocities σ π rad/s (their 3.14) at weight 1; action rate
    /// −0.1 and joint limits −10 (soft limit 90 %) — the penalties divided by the kernels'
    /// Σ w = 5, since tracc's reward is normalised by it.
    pub const TRACKERS: BodyReward = BodyReward {
        anchor_pos: Kernel {
            weight: 0.5,
            sigma: 0.3,
        },
        anchor_ori: Kernel {
            weight: 0.5,
            sigma: 0.4,
        },
        body_pos: Kernel {
            weight: 1.0,
            sigma: 0.3,
        },
        body_ori: Kernel {
            weight: 1.0,
            sigma: 0.4,
        },
        body_lin_vel: Kernel {
            weight: 1.0,
            sigma: 1.0,
        },
        body_ang_vel: Kernel {
            weight: 1.0,
            sigma: std::f64::consts::PI,
        },
        action_rate: 0.1 / 5.0,
        joint_limit: 10.0 / 5.0,
        soft_limit: 0.9,
    };

    /// tracc's: the trackers' kernels and joint-limit penalty with the action-rate penalty a
    /// tenth of theirs (0.002 per unit of `‖Δa‖²`). Measured on the real clip: under the
    /// exploration noise of a fresh policy `‖Δa‖²` is about 44–58 per step, so their 0.02
    /// costs more than the kernels pay (mean reward −0.77 per step), and with episodes that end
    /// on a termination the policy learned to end them (lost at 0.17 s after 60 iterations).
    pub const TRACC: BodyReward = BodyReward {
        action_rate: 0.1 / 5.0 / 10.0,
        ..BodyReward::TRACKERS
    };

    /// The six kernels, in [`BODY_TERMS`] order.
    pub fn kernels(&self) -> [Kernel; 6] {
        [
            self.anchor_pos,
            self.anchor_ori,
            self.body_pos,
            self.body_ori,
            self.body_lin_vel,
            self.body_ang_vel,
        ]
    }

    /// Check every value; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, k) in BODY_TERMS.iter().zip(self.kernels()) {
            if !(k.weight.is_finite() && k.weight >= 0.0) {
                return Err(format!(
                    "tracking.reward_terms.{name}.weight must be ≥ 0, got {}",
                    k.weight
                ));
            }
            if !(k.sigma.is_finite() && k.sigma > 0.0) {
                return Err(format!(
                    "tracking.reward_terms.{name}.sigma must be > 0, got {}",
                    k.sigma
                ));
            }
        }
        if self.kernels().iter().map(|k| k.weight).sum::<f64>() <= 0.0 {
            return Err(
                "tracking.reward_terms: at least one kernel weight must be positive".into(),
            );
        }
        for (name, x) in [
            ("action_rate", self.action_rate),
            ("joint_limit", self.joint_limit),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(format!("tracking.reward_terms.{name} must be ≥ 0, got {x}"));
            }
        }
        if !(self.soft_limit.is_finite() && self.soft_limit > 0.0 && self.soft_limit <= 1.0) {
            return Err(format!(
                "tracking.reward_terms.soft_limit must lie in (0, 1], got {}",
                self.soft_limit
            ));
        }
        Ok(())
    }
}

/// Names of the body reward's kernels, then its two penalties, in column order.
pub const BODY_TERMS: [&str; 6] = [
    "anchor_pos",
    "anchor_ori",
    "body_pos",
    "body_ori",
    "body_lin_vel",
    "body_ang_vel",
];
/// Names of the body reward's penalties.
pub const BODY_PENALTIES: [&str; 2] = ["action_rate", "joint_limit"];

/// Which tracking reward an episode is paid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum RewardTerms {
    /// The method's four DeepMimic terms over joint pose, joint velocity, hands/feet relative
    /// to the pelvis and the pelvis (`TrackingConfig::weights`, `sensitivities`).
    #[default]
    Method,
    /// The trackers' body-relative terms with their penalties.
    Body(BodyReward),
}

/// The body reward of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyTerms {
    /// Mean-squared errors of the six kernels, [`BODY_TERMS`] order.
    pub errors: [f64; 6],
    /// Kernel values `exp(−e/σ²)`, same order.
    pub kernels: [f64; 6],
    /// The two penalties' raw values: `‖Δa‖²` and the joint-limit excess (rad).
    pub penalties: [f64; 2],
    /// The reward: Σ w·kernel / Σ w − penalties.
    pub reward: f64,
    /// The four families' rewards (joint pose, joint velocity, end effectors, root): the
    /// weighted means of their kernels.
    pub families: [f64; 4],
}

/// The body reward of a step: the robot's and the reference's body motion, the action and the
/// previous action, the robot's joint angles.
pub fn body_terms(
    cfg: &BodyReward,
    robot: &BodyMotion,
    reference: &BodyMotion,
    action: &[f32],
    prev_action: &[f32],
    q_rad: &[f64; NUM_JOINTS],
) -> BodyTerms {
    let aligned = anchor_relative(&reference.now, &robot.now);
    let n = N_TRACKED as f64;
    let sq = |a: &[f64; 3], b: &[f64; 3]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>();
    let a = ANCHOR;
    let errors = [
        sq(&reference.now.pos_m[a], &robot.now.pos_m[a]),
        angle_between(&reference.now.quat_wxyz[a], &robot.now.quat_wxyz[a]).powi(2),
        (0..N_TRACKED)
            .map(|k| sq(&aligned.pos_m[k], &robot.now.pos_m[k]))
            .sum::<f64>()
            / n,
        (0..N_TRACKED)
            .map(|k| angle_between(&aligned.quat_wxyz[k], &robot.now.quat_wxyz[k]).powi(2))
            .sum::<f64>()
            / n,
        (0..N_TRACKED)
            .map(|k| sq(&reference.lin_vel_m_s[k], &robot.lin_vel_m_s[k]))
            .sum::<f64>()
            / n,
        (0..N_TRACKED)
            .map(|k| sq(&reference.ang_vel_rad_s[k], &robot.ang_vel_rad_s[k]))
            .sum::<f64>()
            / n,
    ];
    let ks = cfg.kernels();
    let kernels: [f64; 6] = core::array::from_fn(|m| ks[m].value(errors[m]));
    let rate = action
        .iter()
        .zip(prev_action)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum::<f64>();
    let limit = joint_limit_excess(q_rad, cfg.soft_limit);
    let wsum: f64 = ks.iter().map(|k| k.weight).sum();
    let reward = (0..6).map(|m| ks[m].weight * kernels[m]).sum::<f64>() / wsum
        - cfg.action_rate * rate
        - cfg.joint_limit * limit;
    let family = |ms: &[usize]| {
        let w: f64 = ms.iter().map(|&m| ks[m].weight).sum();
        if w > 0.0 {
            ms.iter().map(|&m| ks[m].weight * kernels[m]).sum::<f64>() / w
        } else {
            ms.iter().map(|&m| kernels[m]).sum::<f64>() / ms.len() as f64
        }
    };
    BodyTerms {
        errors,
        kernels,
        penalties: [rate, limit],
        reward,
        families: [family(&[3]), family(&[4, 5]), family(&[2]), family(&[0, 1])],
    }
}

/// How far the joints stand beyond the soft limits, summed, rad: each joint's soft range is
/// `soft` of its range about the range's middle.
pub fn joint_limit_excess(q_rad: &[f64; NUM_JOINTS], soft: f64) -> f64 {
    JOINTS
        .iter()
        .zip(q_rad)
        .map(|(j, &q)| {
            let (lo, hi) = j.range_rad;
            let (mid, half) = (0.5 * (lo + hi), 0.5 * soft * (hi - lo));
            (q - (mid + half)).max(0.0) + ((mid - half) - q).max(0.0)
        })
        .sum()
}

/// The rules by which an episode is terminated (reported per rule).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    /// A non-finite state.
    NonFinite,
    /// The task layer's fall (a trunk collider on the ground, the pelvis near the support).
    TaskFall,
    /// The tilt test ([`g1_model::contract::TiltRule`]).
    Tilt,
    /// Method: the pelvis this far below the reference's.
    PelvisBelow,
    /// Method: the pelvis this far (3-D) from the reference's.
    PelvisDistance,
    /// Method: the hands/feet rms error.
    HandsFeetRms,
    /// Trackers: the anchor's height error.
    AnchorHeight,
    /// Trackers: the difference of the anchor's projected-gravity z.
    AnchorGravity,
    /// Trackers: any end-effector link's height error.
    EndEffectorHeight,
}

impl Rule {
    /// Every rule, in report order.
    pub const ALL: [Rule; 9] = [
        Rule::NonFinite,
        Rule::TaskFall,
        Rule::Tilt,
        Rule::PelvisBelow,
        Rule::PelvisDistance,
        Rule::HandsFeetRms,
        Rule::AnchorHeight,
        Rule::AnchorGravity,
        Rule::EndEffectorHeight,
    ];

    /// The rule's name (CSV column and report label).
    pub fn name(self) -> &'static str {
        match self {
            Rule::NonFinite => "non_finite",
            Rule::TaskFall => "task_fall",
            Rule::Tilt => "tilt",
            Rule::PelvisBelow => "pelvis_below",
            Rule::PelvisDistance => "pelvis_distance",
            Rule::HandsFeetRms => "hands_feet_rms",
            Rule::AnchorHeight => "anchor_height",
            Rule::AnchorGravity => "anchor_gravity",
            Rule::EndEffectorHeight => "end_effector_height",
        }
    }

    /// The rule's bit in [`Rules`].
    pub fn bit(self) -> u16 {
        1 << (self as u16)
    }
}

/// A set of rules (the ones that fired at an episode's end), as bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Rules(pub u16);

impl Rules {
    /// Add a rule when `fired`.
    pub fn set(&mut self, rule: Rule, fired: bool) {
        if fired {
            self.0 |= rule.bit();
        }
    }
    /// Whether the rule is in the set.
    pub fn has(self, rule: Rule) -> bool {
        self.0 & rule.bit() != 0
    }
    /// Whether no rule is.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// The rules in the set, report order.
    pub fn iter(self) -> impl Iterator<Item = Rule> {
        Rule::ALL.into_iter().filter(move |r| self.has(*r))
    }
}

/// The trackers' terminations (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorTerminations {
    /// The anchor's height error beyond which an episode ends, m (0.25).
    pub anchor_height_m: f64,
    /// The difference of the anchor's projected-gravity z beyond which it ends (0.8).
    pub gravity_z: f64,
    /// Any end-effector link's height error beyond which it ends, m (0.25).
    pub end_effector_height_m: f64,
}

impl AnchorTerminations {
    /// BeyondMimic's and mjlab's bounds.
    pub const TRACKERS: AnchorTerminations = AnchorTerminations {
        anchor_height_m: 0.25,
        gravity_z: 0.8,
        end_effector_height_m: 0.25,
    };
}

/// Which reference-relative terminations apply (before τ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Terminations {
    /// The method's: `TrackingConfig::max_root_error_m`, `max_end_effector_error_m`,
    /// `fall_height_m`.
    #[default]
    Method,
    /// The trackers': no horizontal test.
    Anchor(AnchorTerminations),
}

/// The z component of gravity seen in a body's frame (−1 upright, +1 upside down).
pub fn projected_gravity_z(q_wxyz: &[f64; 4]) -> f64 {
    let [_, x, y, _] = *q_wxyz;
    -(1.0 - 2.0 * (x * x + y * y))
}

/// Which of the trackers' rules fire for the robot's and the reference's bodies.
pub fn anchor_rules(cfg: &AnchorTerminations, robot: &BodyPoses, reference: &BodyPoses) -> Rules {
    let mut r = Rules::default();
    let a = ANCHOR;
    r.set(
        Rule::AnchorHeight,
        (robot.pos_m[a][2] - reference.pos_m[a][2]).abs() > cfg.anchor_height_m,
    );
    r.set(
        Rule::AnchorGravity,
        (projected_gravity_z(&robot.quat_wxyz[a]) - projected_gravity_z(&reference.quat_wxyz[a]))
            .abs()
            > cfg.gravity_z,
    );
    r.set(
        Rule::EndEffectorHeight,
        END_EFFECTORS.iter().any(|&k| {
            (robot.pos_m[k][2] - reference.pos_m[k][2]).abs() > cfg.end_effector_height_m
        }),
    );
    r
}

/// Noise on the start state's root (added at each reference-state or first-frame reset).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct StartNoise {
    /// Half-widths of the uniform pelvis position offset (x, y, z in the world), m.
    pub pos_m: [f64; 3],
    /// Half-widths of the uniform roll, pitch, yaw offsets, rad.
    pub rpy_rad: [f64; 3],
    /// Half-widths of the uniform pelvis linear velocity offset (world x, y, z), m/s.
    pub lin_vel_m_s: [f64; 3],
    /// Half-widths of the uniform pelvis angular velocity offset (roll, pitch, yaw rates), rad/s.
    pub ang_vel_rad_s: [f64; 3],
}

impl StartNoise {
    /// None (the method's, and older run files).
    pub const NONE: StartNoise = StartNoise {
        pos_m: [0.0; 3],
        rpy_rad: [0.0; 3],
        lin_vel_m_s: [0.0; 3],
        ang_vel_rad_s: [0.0; 3],
    };
    /// BeyondMimic's: ±5 cm in x, y and ±1 cm in z; ±0.1 rad roll and pitch, ±0.2 rad yaw;
    /// ±0.5 m/s in x, y, ±0.2 m/s in z; ±0.52 rad/s roll and pitch rate, ±0.78 rad/s yaw rate.
    pub const TRACKERS: StartNoise = StartNoise {
        pos_m: [0.05, 0.05, 0.01],
        rpy_rad: [0.1, 0.1, 0.2],
        lin_vel_m_s: [0.5, 0.5, 0.2],
        ang_vel_rad_s: [0.52, 0.52, 0.78],
    };

    /// Whether any half-width is non-zero.
    pub fn is_active(&self) -> bool {
        *self != StartNoise::NONE
    }

    /// Check every half-width is finite and ≥ 0; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, xs) in [
            ("pos_m", self.pos_m),
            ("rpy_rad", self.rpy_rad),
            ("lin_vel_m_s", self.lin_vel_m_s),
            ("ang_vel_rad_s", self.ang_vel_rad_s),
        ] {
            if let Some(x) = xs.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
                return Err(format!(
                    "tracking.start_noise.{name}: half-width {x} must be ≥ 0"
                ));
            }
        }
        Ok(())
    }

    /// Perturb a start state (draws 12 numbers from `rng` when active, none otherwise). The
    /// rotation is applied in the world frame, roll then pitch then yaw; the angular-rate offset
    /// is added to the body-frame angular velocity.
    pub fn apply(&self, rng: &mut impl Rng, state: &mut g1_sim::RobotState) {
        if !self.is_active() {
            return;
        }
        let mut u = |h: f64| {
            if h > 0.0 {
                h * rng.random_range(-1.0..=1.0)
            } else {
                0.0
            }
        };
        for i in 0..3 {
            state.pelvis_in_world_m[i] += u(self.pos_m[i]);
        }
        let (r, p, y) = (u(self.rpy_rad[0]), u(self.rpy_rad[1]), u(self.rpy_rad[2]));
        let rot = quat_mul(
            &yaw_quat(y),
            &quat_mul(
                &[(0.5 * p).cos(), 0.0, (0.5 * p).sin(), 0.0],
                &[(0.5 * r).cos(), (0.5 * r).sin(), 0.0, 0.0],
            ),
        );
        state.pelvis_quat_wxyz =
            g1_model::kinematics::normalized(&quat_mul(&rot, &state.pelvis_quat_wxyz));
        for i in 0..3 {
            state.pelvis_lin_vel_in_world_m_s[i] += u(self.lin_vel_m_s[i]);
        }
        for i in 0..3 {
            state.pelvis_ang_vel_in_body_rad_s[i] += u(self.ang_vel_rad_s[i]);
        }
    }
}

/// The privileged block of the asymmetric critic: the robot's tracked bodies relative to its
/// anchor (position in the anchor frame, m, and the first two columns of the relative rotation
/// matrix), then the anchor-relative reference bodies minus the robot's, in the anchor frame
/// (zeros once the reference is released).
pub const CRITIC_EXTRA_DIM: usize = N_TRACKED * (3 + 6 + 3);

/// Write [`CRITIC_EXTRA_DIM`] values for the robot's and the reference's bodies.
pub fn write_critic_extra(robot: &BodyPoses, reference: Option<&BodyPoses>, out: &mut [f32]) {
    use g1_model::contract::rotate_inverse;
    let a = ANCHOR;
    let (pa, qa) = (robot.pos_m[a], robot.quat_wxyz[a]);
    let aligned = reference.map(|r| anchor_relative(r, robot));
    for k in 0..N_TRACKED {
        let p = robot.pos_m[k];
        let rel = rotate_inverse(&qa, &[p[0] - pa[0], p[1] - pa[1], p[2] - pa[2]]);
        let q = quat_mul(&conj(&qa), &robot.quat_wxyz[k]);
        let c0 = g1_model::contract::rotate(&q, &[1.0, 0.0, 0.0]);
        let c1 = g1_model::contract::rotate(&q, &[0.0, 1.0, 0.0]);
        let d = match &aligned {
            Some(al) => {
                let t = al.pos_m[k];
                rotate_inverse(&qa, &[t[0] - p[0], t[1] - p[1], t[2] - p[2]])
            }
            None => [0.0; 3],
        };
        let row = &mut out[k * 12..(k + 1) * 12];
        for (o, v) in row
            .iter_mut()
            .zip(rel.iter().chain(&c0).chain(&c1).chain(&d))
        {
            *o = *v as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use g1_model::pose::DEFAULT_STANDING;
    use rand::SeedableRng;

    fn standing() -> BodyPoses {
        let k = &DEFAULT_STANDING;
        BodyPoses::of(k.pelvis_in_world_m, k.pelvis_quat_wxyz, &k.q_rad)
    }

    fn still(p: &BodyPoses) -> BodyMotion {
        BodyMotion::between(p, p, g1_model::CONTROL_DT_S)
    }

    fn shifted(p: &BodyPoses, d: [f64; 3]) -> BodyPoses {
        let mut q = *p;
        for x in &mut q.pos_m {
            for i in 0..3 {
                x[i] += d[i];
            }
        }
        q
    }

    #[test]
    fn every_tracked_body_is_in_the_model_and_the_anchor_is_the_torso() {
        for name in TRACKED_BODIES {
            assert!(body_index(name).is_some(), "{name}");
        }
        assert_eq!(TRACKED_BODIES[ANCHOR], "torso_link");
        for k in END_EFFECTORS {
            let n = TRACKED_BODIES[k];
            assert!(n.contains("ankle_roll") || n.contains("wrist_yaw"), "{n}");
        }
    }

    #[test]
    fn a_perfect_match_pays_one_and_each_kernel_falls_with_its_own_error() {
        let cfg = BodyReward::TRACKERS;
        let p = standing();
        let zero = [0f32; 29];
        let t = body_terms(
            &cfg,
            &still(&p),
            &still(&p),
            &zero,
            &zero,
            &DEFAULT_STANDING.q_rad,
        );
        assert!(t.errors.iter().all(|e| e.abs() < 1e-20), "{:?}", t.errors);
        assert!((t.reward - 1.0).abs() < 1e-12, "{}", t.reward);
        // The whole reference 0.3 m ahead: only the anchor position kernel sees it (the bodies
        // are judged relative to the anchor), e = 0.09 m² → exp(−1).
        let ahead = shifted(&p, [0.3, 0.0, 0.0]);
        let t = body_terms(
            &cfg,
            &still(&p),
            &still(&ahead),
            &zero,
            &zero,
            &DEFAULT_STANDING.q_rad,
        );
        assert!(
            (t.kernels[0] - (-1.0f64).exp()).abs() < 1e-9,
            "{:?}",
            t.kernels
        );
        for m in 1..6 {
            assert!((t.kernels[m] - 1.0).abs() < 1e-9, "{m}: {:?}", t.kernels);
        }
        let want = 1.0 - 0.5 * (1.0 - (-1.0f64).exp()) / 5.0;
        assert!((t.reward - want).abs() < 1e-9, "{} vs {want}", t.reward);
        // Raised 0.1 m: the anchor-relative targets keep the reference's height, so the body
        // positions see it too (e = 0.01 m² for every body).
        let up = shifted(&p, [0.0, 0.0, 0.1]);
        let t = body_terms(
            &cfg,
            &still(&p),
            &still(&up),
            &zero,
            &zero,
            &DEFAULT_STANDING.q_rad,
        );
        assert!((t.errors[2] - 0.01).abs() < 1e-9, "{:?}", t.errors);
        assert!((t.kernels[2] - (-0.01f64 / 0.09).exp()).abs() < 1e-9);
        // A reference moving at 1 m/s: the linear-velocity kernel is exp(−1), the rest 1.
        let moving = BodyMotion::between(&p, &shifted(&p, [1.0 / 30.0, 0.0, 0.0]), 1.0 / 30.0);
        let t = body_terms(
            &cfg,
            &still(&p),
            &moving,
            &zero,
            &zero,
            &DEFAULT_STANDING.q_rad,
        );
        assert!((t.errors[4] - 1.0).abs() < 1e-9, "{:?}", t.errors);
        assert!((t.kernels[4] - (-1.0f64).exp()).abs() < 1e-9);
        assert!((t.kernels[5] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_turned_reference_is_judged_by_posture_after_the_heading_alignment() {
        let p = standing();
        // The same posture turned 90° about the anchor: anchor orientation kernel sees the
        // turn (e = (π/2)²), the aligned bodies match exactly.
        let turn = yaw_quat(std::f64::consts::FRAC_PI_2);
        let a = p.pos_m[ANCHOR];
        let mut r = p;
        for k in 0..N_TRACKED {
            let d = g1_model::contract::rotate(
                &turn,
                &[
                    p.pos_m[k][0] - a[0],
                    p.pos_m[k][1] - a[1],
                    p.pos_m[k][2] - a[2],
                ],
            );
            r.pos_m[k] = [a[0] + d[0], a[1] + d[1], a[2] + d[2]];
            r.quat_wxyz[k] = quat_mul(&turn, &p.quat_wxyz[k]);
        }
        let zero = [0f32; 29];
        let t = body_terms(
            &BodyReward::TRACKERS,
            &still(&p),
            &still(&r),
            &zero,
            &zero,
            &DEFAULT_STANDING.q_rad,
        );
        let q = std::f64::consts::FRAC_PI_2.powi(2);
        assert!((t.errors[1] - q).abs() < 1e-9, "{:?}", t.errors);
        assert!(t.errors[2] < 1e-18 && t.errors[3] < 1e-18, "{:?}", t.errors);
    }

    #[test]
    fn the_penalties_count_the_action_change_and_the_joints_past_the_soft_limit() {
        let cfg = BodyReward::TRACKERS;
        let p = standing();
        let a = [0.5f32; 29];
        let zero = [0f32; 29];
        let t = body_terms(
            &cfg,
            &still(&p),
            &still(&p),
            &a,
            &zero,
            &DEFAULT_STANDING.q_rad,
        );
        assert!((t.penalties[0] - 29.0 * 0.25).abs() < 1e-9);
        assert!(
            (t.reward - (1.0 - 0.02 * 7.25)).abs() < 1e-9,
            "{}",
            t.reward
        );
        let mut q = DEFAULT_STANDING.q_rad;
        let (lo, hi) = JOINTS[3].range_rad;
        let soft_hi = 0.5 * (lo + hi) + 0.45 * (hi - lo);
        q[3] = soft_hi - 1e-6;
        assert_eq!(joint_limit_excess(&q, 0.9), 0.0, "just inside");
        q[3] = soft_hi + 0.01;
        assert!(
            (joint_limit_excess(&q, 0.9) - 0.01).abs() < 1e-9,
            "just past"
        );
    }

    #[test]
    fn each_anchor_rule_fires_just_past_its_bound_and_not_just_inside() {
        let cfg = AnchorTerminations::TRACKERS;
        let p = standing();
        let eps = 1e-6;
        // Height: the whole reference raised.
        assert!(anchor_rules(&cfg, &p, &shifted(&p, [0.0, 0.0, 0.25 - eps])).is_empty());
        let r = anchor_rules(&cfg, &p, &shifted(&p, [0.0, 0.0, 0.25 + eps]));
        assert!(
            r.has(Rule::AnchorHeight) && r.has(Rule::EndEffectorHeight),
            "{r:?}"
        );
        // No horizontal rule: 2 m ahead ends nothing.
        assert!(anchor_rules(&cfg, &p, &shifted(&p, [2.0, 2.0, 0.0])).is_empty());
        // One end effector alone.
        for k in END_EFFECTORS {
            let mut r = p;
            r.pos_m[k][2] += 0.25 - eps;
            assert!(anchor_rules(&cfg, &p, &r).is_empty(), "{k} inside");
            r.pos_m[k][2] += 2.0 * eps;
            assert_eq!(anchor_rules(&cfg, &p, &r), {
                let mut w = Rules::default();
                w.set(Rule::EndEffectorHeight, true);
                w
            });
        }
        // Gravity: tilt the reference anchor about x until the projected z differs by 0.8:
        // −cos θ + 1 = 0.8 → θ = acos(0.2).
        let at = |theta: f64| {
            let mut r = p;
            r.quat_wxyz[ANCHOR] = [(0.5 * theta).cos(), (0.5 * theta).sin(), 0.0, 0.0];
            let mut robot = p;
            robot.quat_wxyz[ANCHOR] = [1.0, 0.0, 0.0, 0.0];
            anchor_rules(&cfg, &robot, &r)
        };
        let bound = 0.2f64.acos();
        assert!(at(bound - 1e-6).is_empty());
        assert!(at(bound + 1e-6).has(Rule::AnchorGravity));
    }

    #[test]
    fn angular_velocity_by_finite_difference_matches_a_known_spin() {
        let p = standing();
        let mut q = p;
        let w = 2.0; // rad/s about z
        let dt = 1.0 / 30.0;
        for k in 0..N_TRACKED {
            q.quat_wxyz[k] = quat_mul(&yaw_quat(w * dt), &p.quat_wxyz[k]);
        }
        let m = BodyMotion::between(&p, &q, dt);
        for k in 0..N_TRACKED {
            assert!(
                (m.ang_vel_rad_s[k][2] - w).abs() < 1e-9,
                "{:?}",
                m.ang_vel_rad_s[k]
            );
            assert!(m.ang_vel_rad_s[k][0].abs() < 1e-9 && m.ang_vel_rad_s[k][1].abs() < 1e-9);
        }
    }

    #[test]
    fn start_noise_stays_within_its_widths_and_none_draws_nothing() {
        let base = g1_sim::RobotState::at_rest(&DEFAULT_STANDING);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let before = rng.get_word_pos();
        let mut s = base;
        StartNoise::NONE.apply(&mut rng, &mut s);
        assert_eq!(s, base);
        assert_eq!(rng.get_word_pos(), before);
        let n = StartNoise::TRACKERS;
        for _ in 0..200 {
            let mut s = base;
            n.apply(&mut rng, &mut s);
            for i in 0..3 {
                assert!(
                    (s.pelvis_in_world_m[i] - base.pelvis_in_world_m[i]).abs()
                        <= n.pos_m[i] + 1e-12
                );
                assert!(s.pelvis_lin_vel_in_world_m_s[i].abs() <= n.lin_vel_m_s[i] + 1e-12);
                assert!(s.pelvis_ang_vel_in_body_rad_s[i].abs() <= n.ang_vel_rad_s[i] + 1e-12);
            }
            let tilt = angle_between(&s.pelvis_quat_wxyz, &base.pelvis_quat_wxyz);
            assert!(tilt <= 0.1 + 0.1 + 0.2 + 1e-9, "{tilt}");
            assert_eq!(s.q_rad, base.q_rad);
        }
        assert!(
            StartNoise {
                pos_m: [-1.0, 0.0, 0.0],
                ..StartNoise::NONE
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn the_critic_block_is_the_anchor_frame_posture_and_zeros_the_reference_part_when_released() {
        let p = standing();
        let mut a = [0f32; CRITIC_EXTRA_DIM];
        write_critic_extra(&p, Some(&p), &mut a);
        // The anchor's own row: at the origin, identity rotation columns.
        let row = &a[ANCHOR * 12..ANCHOR * 12 + 12];
        assert!(row[..3].iter().all(|x| x.abs() < 1e-6), "{row:?}");
        assert!((row[3] - 1.0).abs() < 1e-6 && (row[7] - 1.0).abs() < 1e-6);
        // A matching reference: zero differences; a moved one, non-zero; released: zeros.
        assert!((0..N_TRACKED).all(|k| a[k * 12 + 9..k * 12 + 12].iter().all(|x| x.abs() < 1e-6)));
        let mut b = [0f32; CRITIC_EXTRA_DIM];
        write_critic_extra(&p, Some(&shifted(&p, [0.0, 0.0, 0.1])), &mut b);
        // Raised 0.1 m: every body's target is 0.1 m above it, seen in the anchor's frame.
        let up = g1_model::contract::rotate_inverse(&p.quat_wxyz[ANCHOR], &[0.0, 0.0, 0.1]);
        for k in 0..N_TRACKED {
            for i in 0..3 {
                assert!((f64::from(b[k * 12 + 9 + i]) - up[i]).abs() < 1e-6, "{k}");
            }
        }
        let mut c = [1f32; CRITIC_EXTRA_DIM];
        write_critic_extra(&p, None, &mut c);
        assert!((0..N_TRACKED).all(|k| c[k * 12 + 9..k * 12 + 12] == [0.0; 3]));
        assert_eq!(c[..9], a[..9]);
    }
}
