//! Named whole-body poses (keyframes) and the default standing pose.
//!
//! Root heights are the pelvis heights at which the soles rest flat on the floor for that joint
//! configuration (computed from the sole plane, [`crate::SOLE_Z_IN_ANKLE_ROLL_M`]; the tests in
//! `tests/` re-check them in MuJoCo).

use crate::NUM_JOINTS;

/// A whole-body configuration: floating base + 29 joint angles in motor order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keyframe {
    /// Keyframe name (also the MJCF `<key>` name).
    pub name: &'static str,
    /// Pelvis position in the world, m.
    pub pelvis_in_world_m: [f64; 3],
    /// Pelvis orientation in the world, wxyz.
    pub pelvis_quat_wxyz: [f64; 4],
    /// Joint angles in motor order, rad.
    pub q_rad: [f64; NUM_JOINTS],
}

impl Keyframe {
    /// MuJoCo `qpos` for this keyframe: pelvis xyz, pelvis quat (wxyz), 29 joints.
    pub fn qpos(&self) -> [f64; crate::NQ] {
        let mut qpos = [0.0; crate::NQ];
        qpos[..3].copy_from_slice(&self.pelvis_in_world_m);
        qpos[3..7].copy_from_slice(&self.pelvis_quat_wxyz);
        qpos[7..].copy_from_slice(&self.q_rad);
        qpos
    }
}

const fn legs_arms(
    leg: [f64; 6],
    waist: [f64; 3],
    left_arm: [f64; 7],
    right_arm: [f64; 7],
) -> [f64; NUM_JOINTS] {
    let mut q = [0.0; NUM_JOINTS];
    let mut i = 0;
    while i < 6 {
        q[i] = leg[i];
        q[6 + i] = leg[i];
        i += 1;
    }
    let mut i = 0;
    while i < 3 {
        q[12 + i] = waist[i];
        i += 1;
    }
    let mut i = 0;
    while i < 7 {
        q[15 + i] = left_arm[i];
        q[22 + i] = right_arm[i];
        i += 1;
    }
    q
}

/// All joints at zero (the body-default configuration).
pub const ZERO: Keyframe = Keyframe {
    name: "zero",
    pelvis_in_world_m: [0.0, 0.0, 0.7919],
    pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
    q_rad: [0.0; NUM_JOINTS],
};

/// Menagerie `stand`: straight legs, elbows bent 1.28 rad.
pub const STAND: Keyframe = Keyframe {
    name: "stand",
    pelvis_in_world_m: [0.0, 0.0, 0.7919],
    pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
    q_rad: legs_arms(
        [0.0; 6],
        [0.0; 3],
        [0.2, 0.2, 0.0, 1.28, 0.0, 0.0, 0.0],
        [0.2, -0.2, 0.0, 1.28, 0.0, 0.0, 0.0],
    ),
};

/// Menagerie `home` / mjlab `HOME_KEYFRAME`: slightly bent knees.
pub const HOME: Keyframe = Keyframe {
    name: "home",
    pelvis_in_world_m: [0.0, 0.0, 0.7842],
    pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
    q_rad: legs_arms(
        [-0.1, 0.0, 0.0, 0.3, -0.2, 0.0],
        [0.0; 3],
        [0.2, 0.2, 0.0, 1.28, 0.0, 0.0, 0.0],
        [0.2, -0.2, 0.0, 1.28, 0.0, 0.0, 0.0],
    ),
};

/// mjlab `KNEES_BENT_KEYFRAME` / BeyondMimic initial state.
pub const KNEES_BENT: Keyframe = Keyframe {
    name: "knees_bent",
    pelvis_in_world_m: [0.0, 0.0, 0.757],
    pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
    q_rad: legs_arms(
        [-0.312, 0.0, 0.0, 0.669, -0.363, 0.0],
        [0.0; 3],
        [0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0],
        [0.2, -0.2, 0.0, 0.6, 0.0, 0.0, 0.0],
    ),
};

/// All keyframes written into the MJCF.
pub const KEYFRAMES: [Keyframe; 4] = [ZERO, STAND, HOME, KNEES_BENT];

/// The default standing pose: the reference for `q_default` in the action mapping, the hold pose
/// of the demo and of the runtime without a reference.
pub const DEFAULT_STANDING: Keyframe = HOME;
