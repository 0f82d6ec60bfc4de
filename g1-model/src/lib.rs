//! # g1-model: the 29-DoF Unitree G1 (rev_1_0) as typed data
//!
//! Everything here is transcribed from the public rev_1_0 model facts (Unitree `g1_29dof_rev_1_0`,
//! MuJoCo Menagerie `g1_mjx.xml`, mjlab `g1.xml`, which share one body tree, inertials, axes and
//! ranges). The tables are `no_std`, allocation-free and have no simulator dependency; the
//! MJCF generator ([`mjcf`], feature `std`) turns them into a MuJoCo model and task scenes.
//!
//! ## Conventions (stated once, used everywhere)
//! - **Joint order** is the Unitree SDK motor order 0…28 ([`JointId`]); the DFS body order of
//!   the tree equals it. Every per-joint array in tracc is in this order.
//! - **Frames**: world is Z-up, gravity −Z, metres, radians. Body poses are relative to the parent
//!   body. Quaternions in this crate are **wxyz** (MuJoCo order).
//! - **PD gains and action scale** follow the armature × ωₙ² convention (BeyondMimic / mjlab):
//!   `kp = armature · ωₙ²`, `kd = 2 · ζ · armature · ωₙ` with ωₙ = 2π · 10 Hz and ζ = 2, and
//!   `action_scale = 0.25 · effort_limit / kp`. We chose it because it ties stiffness to the
//!   reflected rotor inertia of each motor (a 10 Hz closed-loop bandwidth, overdamped), which is
//!   what published G1 whole-body tracking policies (BeyondMimic, mjlab tracking) train and deploy
//!   with; the fixed per-joint gains of `unitree_rl_gym` were tuned for 12-DoF walking only and
//!   menagerie's kp = 500 servos are far stiffer than the real motors.
//! - **Motor controller**: τ = kp·(q* − q) + kd·(dq* − dq) + τ_ff, clamped to ±effort limit
//!   ([`motor::pd_torque`]); the simulator applies it at physics rate, like the motor drivers.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

// The tables hold the published values verbatim (e.g. 0.5236 rad), not approximations of π/6.
#[allow(clippy::approx_constant)]
mod tables;
pub use tables::{BODIES, COLLIDERS, JOINTS, JointId};

pub mod contract;
#[cfg(feature = "std")]
pub mod flags;
pub mod kinematics;
#[cfg(feature = "std")]
pub mod mjcf;
pub mod motor;
pub mod pose;
pub mod task;

/// Number of actuated joints (motors).
pub const NUM_JOINTS: usize = 29;
/// Number of rigid bodies (pelvis + 29 links).
pub const NUM_BODIES: usize = 30;
/// Number of primitive colliders on the robot.
pub const NUM_COLLIDERS: usize = 33;
/// Generalised position size of the floating-base robot: 7 (free joint, pos + wxyz) + 29.
pub const NQ: usize = 7 + NUM_JOINTS;
/// Generalised velocity size: 6 (free joint) + 29.
pub const NV: usize = 6 + NUM_JOINTS;

/// Physics rate: 240 Hz.
pub const PHYSICS_DT_S: f64 = 1.0 / 240.0;
/// Policy (control) rate: 30 Hz.
pub const CONTROL_DT_S: f64 = 1.0 / 30.0;
/// Physics steps per control step (exactly 8).
pub const DECIMATION: usize = 8;

/// Natural frequency of the PD convention, ωₙ = 2π · 10 Hz (rad/s).
pub const PD_NATURAL_FREQ_RAD_S: f64 = 2.0 * core::f64::consts::PI * 10.0;
/// Damping ratio of the PD convention.
pub const PD_DAMPING_RATIO: f64 = 2.0;
/// Fraction of the effort limit one unit of action may command at kp (`0.25 · τ_max / kp`).
pub const ACTION_SCALE_EFFORT_FRACTION: f64 = 0.25;

/// Name of the free joint of the floating base.
pub const ROOT_JOINT: &str = "floating_base_joint";
/// Name of the root body.
pub const ROOT_BODY: &str = "pelvis";

/// Joint rotation axis in the child body frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Roll, +x.
    X,
    /// Pitch, +y.
    Y,
    /// Yaw, +z.
    Z,
}

impl Axis {
    /// The axis as a unit vector.
    pub const fn vector(self) -> [f64; 3] {
        match self {
            Axis::X => [1.0, 0.0, 0.0],
            Axis::Y => [0.0, 1.0, 0.0],
            Axis::Z => [0.0, 0.0, 1.0],
        }
    }
}

/// Unitree actuator type driving a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motor {
    /// 7520-14 (hip pitch, hip yaw, waist yaw).
    M7520_14,
    /// 7520-22 (hip roll, knee).
    M7520_22,
    /// Two 5020 motors through a linkage (ankles, waist roll/pitch).
    Dual5020,
    /// 5020 (shoulders, elbow, wrist roll).
    M5020,
    /// 4010 (wrist pitch and yaw).
    M4010,
}

/// One actuated hinge joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSpec {
    /// Motor index.
    pub id: JointId,
    /// MJCF / URDF joint name.
    pub name: &'static str,
    /// Body the joint moves (its child link).
    pub child_body: &'static str,
    /// Rotation axis in the child frame.
    pub axis: Axis,
    /// Position range (min, max), rad.
    pub range_rad: (f64, f64),
    /// Peak motor torque, N·m (the motor PD output is clamped to ±this).
    pub effort_limit_nm: f64,
    /// Velocity limit, rad/s.
    pub velocity_limit_rad_s: f64,
    /// Reflected rotor inertia, kg·m².
    pub armature_kg_m2: f64,
    /// Actuator type.
    pub motor: Motor,
}

impl JointSpec {
    /// Proportional gain, N·m/rad: armature · ωₙ².
    pub const fn kp(&self) -> f64 {
        self.armature_kg_m2 * PD_NATURAL_FREQ_RAD_S * PD_NATURAL_FREQ_RAD_S
    }
    /// Derivative gain, N·m·s/rad: 2 · ζ · armature · ωₙ.
    pub const fn kd(&self) -> f64 {
        2.0 * PD_DAMPING_RATIO * self.armature_kg_m2 * PD_NATURAL_FREQ_RAD_S
    }
    /// Action scale, rad per unit action: 0.25 · effort limit / kp.
    pub const fn action_scale(&self) -> f64 {
        ACTION_SCALE_EFFORT_FRACTION * self.effort_limit_nm / self.kp()
    }
    /// Clamp a position to the joint range.
    pub fn clamp_q(&self, q_rad: f64) -> f64 {
        q_rad.clamp(self.range_rad.0, self.range_rad.1)
    }
}

impl JointId {
    /// Motor index (0…28).
    pub const fn index(self) -> usize {
        self as usize
    }
    /// The joint's table entry.
    pub const fn spec(self) -> &'static JointSpec {
        &JOINTS[self as usize]
    }
    /// MJCF joint name.
    pub const fn name(self) -> &'static str {
        self.spec().name
    }
    /// Joint at a motor index, if any.
    pub const fn from_index(index: usize) -> Option<JointId> {
        if index < NUM_JOINTS {
            Some(Self::ALL[index])
        } else {
            None
        }
    }
    /// Joint by MJCF name.
    pub fn from_name(name: &str) -> Option<JointId> {
        JOINTS.iter().find(|j| j.name == name).map(|j| j.id)
    }
}

/// One rigid body of the tree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodySpec {
    /// Body name.
    pub name: &'static str,
    /// Parent index in [`BODIES`]; `None` for the root (attached to the world by a free joint).
    pub parent: Option<usize>,
    /// Body origin in the parent frame, m.
    pub pos_in_parent_m: [f64; 3],
    /// Body orientation in the parent frame, wxyz.
    pub quat_in_parent_wxyz: [f64; 4],
    /// The hinge joint between this body and its parent (`None` for the root).
    pub joint: Option<JointId>,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass in the body frame, m.
    pub com_in_body_m: [f64; 3],
    /// Principal inertia frame in the body frame, wxyz.
    pub inertia_frame_wxyz: [f64; 4],
    /// Principal moments of inertia about the COM, kg·m².
    pub diag_inertia_kg_m2: [f64; 3],
}

/// What a collider is for (sets its contact parameters in the MJCF).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColliderKind {
    /// Sole capsule: condim 3, friction 0.6, priority 1 (as mjlab / menagerie).
    Foot,
    /// Hand capsule: condim 3 so palms can hold friction (handstands, falls).
    Hand,
    /// Any other link: condim 1 (frictionless), as mjlab's full-collision set.
    Body,
}

/// Collider geometry in its body frame (MuJoCo conventions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Sphere.
    Sphere {
        /// Radius, m.
        radius_m: f64,
        /// Centre in the body frame, m.
        center_m: [f64; 3],
    },
    /// Capsule between two points.
    Capsule {
        /// Radius, m.
        radius_m: f64,
        /// First end point, m.
        from_m: [f64; 3],
        /// Second end point, m.
        to_m: [f64; 3],
    },
}

/// One primitive collider.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColliderSpec {
    /// Geom name.
    pub name: &'static str,
    /// Index of the owning body in [`BODIES`].
    pub body: usize,
    /// Contact class.
    pub kind: ColliderKind,
    /// Geometry.
    pub shape: Shape,
}

/// A named frame on a body (IMU, foot, palm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiteSpec {
    /// Site name.
    pub name: &'static str,
    /// Owning body name.
    pub body: &'static str,
    /// Position in the body frame, m.
    pub pos_in_body_m: [f64; 3],
}

/// IMU site on the pelvis (the Unitree low-level state's IMU).
pub const IMU_PELVIS: SiteSpec = SiteSpec {
    name: "imu_in_pelvis",
    body: "pelvis",
    pos_in_body_m: [0.04525, 0.0, -0.08339],
};
/// IMU site on the torso.
pub const IMU_TORSO: SiteSpec = SiteSpec {
    name: "imu_in_torso",
    body: "torso_link",
    pos_in_body_m: [-0.03959, -0.00224, 0.14792],
};
/// Left sole centre (g1_mjx / mjlab position).
pub const LEFT_FOOT: SiteSpec = SiteSpec {
    name: "left_foot",
    body: "left_ankle_roll_link",
    pos_in_body_m: [0.04, 0.0, -0.037],
};
/// Right sole centre.
pub const RIGHT_FOOT: SiteSpec = SiteSpec {
    name: "right_foot",
    body: "right_ankle_roll_link",
    pos_in_body_m: [0.04, 0.0, -0.037],
};
/// Left palm.
pub const LEFT_PALM: SiteSpec = SiteSpec {
    name: "left_palm",
    body: "left_wrist_yaw_link",
    pos_in_body_m: [0.08, 0.0, 0.0],
};
/// Right palm.
pub const RIGHT_PALM: SiteSpec = SiteSpec {
    name: "right_palm",
    body: "right_wrist_yaw_link",
    pos_in_body_m: [0.08, 0.0, 0.0],
};
/// All robot sites.
pub const SITES: [SiteSpec; 6] = [
    IMU_PELVIS, IMU_TORSO, LEFT_FOOT, RIGHT_FOOT, LEFT_PALM, RIGHT_PALM,
];

/// Lowest point of every sole collider in the ankle_roll_link frame, m (z).
pub const SOLE_Z_IN_ANKLE_ROLL_M: f64 = -0.035;

/// Total mass of the robot, kg (sum of [`BODIES`]).
pub fn total_mass_kg() -> f64 {
    BODIES.iter().map(|b| b.mass_kg).sum()
}

/// Index of a body in [`BODIES`] by name.
pub fn body_index(name: &str) -> Option<usize> {
    BODIES.iter().position(|b| b.name == name)
}

/// Per-joint kp in motor order.
pub fn kp_all() -> [f64; NUM_JOINTS] {
    core::array::from_fn(|i| JOINTS[i].kp())
}
/// Per-joint kd in motor order.
pub fn kd_all() -> [f64; NUM_JOINTS] {
    core::array::from_fn(|i| JOINTS[i].kd())
}
/// Per-joint effort limit in motor order, N·m.
pub fn effort_limits_nm() -> [f64; NUM_JOINTS] {
    core::array::from_fn(|i| JOINTS[i].effort_limit_nm)
}
/// Per-joint action scale in motor order, rad.
pub fn action_scales() -> [f64; NUM_JOINTS] {
    core::array::from_fn(|i| JOINTS[i].action_scale())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motor_order_matches_enum_and_tree() {
        for (i, j) in JOINTS.iter().enumerate() {
            assert_eq!(j.id.index(), i);
            assert_eq!(JointId::from_index(i), Some(j.id));
            assert_eq!(JointId::from_name(j.name), Some(j.id));
        }
        // DFS body order equals motor order: body i+1 carries joint i.
        for (b, body) in BODIES.iter().enumerate().skip(1) {
            assert_eq!(body.joint.map(JointId::index), Some(b - 1), "{}", body.name);
            assert_eq!(JOINTS[b - 1].child_body, body.name);
            let parent = body.parent.expect("non-root body has a parent");
            assert!(parent < b, "parents precede children");
        }
        assert!(BODIES[0].parent.is_none());
        assert_eq!(JointId::from_index(NUM_JOINTS), None);
    }

    #[test]
    fn mass_is_rev_1_0() {
        assert!(
            (total_mass_kg() - 33.341).abs() < 1e-3,
            "{}",
            total_mass_kg()
        );
    }

    #[test]
    fn gains_follow_armature_convention() {
        // Reference values from pd_gains.csv (mjlab / BeyondMimic columns).
        let hip_pitch = JointId::LeftHipPitch.spec();
        assert!((hip_pitch.kp() - 40.179239).abs() < 1e-5);
        assert!((hip_pitch.kd() - 2.557890).abs() < 1e-5);
        assert!((hip_pitch.action_scale() - 0.547546).abs() < 1e-5);
        let wrist = JointId::RightWristYaw.spec();
        assert!((wrist.kp() - 16.778327).abs() < 1e-5);
        assert!((wrist.action_scale() - 0.074501).abs() < 1e-5);
        assert_eq!(DECIMATION as f64 * PHYSICS_DT_S, CONTROL_DT_S);
    }

    #[test]
    fn ranges_are_ordered_and_clamp() {
        for j in &JOINTS {
            assert!(j.range_rad.0 < j.range_rad.1, "{}", j.name);
            assert_eq!(j.clamp_q(10.0), j.range_rad.1);
            assert_eq!(j.clamp_q(-10.0), j.range_rad.0);
        }
    }

    #[test]
    fn colliders_reference_existing_bodies() {
        for c in &COLLIDERS {
            assert!(c.body < NUM_BODIES);
        }
        let feet = COLLIDERS
            .iter()
            .filter(|c| c.kind == ColliderKind::Foot)
            .count();
        assert_eq!(feet, 14);
        for s in &SITES {
            assert!(body_index(s.body).is_some(), "{}", s.name);
        }
    }
}
