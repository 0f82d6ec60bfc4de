//! Forward kinematics of the G1 from the body tree (`no_std`, no simulator): body frames and the
//! hand/foot sites in the world, from the pelvis pose and the 29 joint angles.
//!
//! Quaternions are **wxyz**. Each body frame is its parent's frame moved by the body's fixed
//! offset (`pos_in_parent_m`, `quat_in_parent_wxyz`) and then rotated about the joint axis by
//! the joint angle, as in MuJoCo (the joint sits at the body origin for every G1 hinge).

use crate::{BODIES, NUM_BODIES, NUM_JOINTS, SiteSpec, body_index};

/// A rigid transform: position and orientation (wxyz) in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Origin in the world, m.
    pub pos_m: [f64; 3],
    /// Orientation in the world, wxyz.
    pub quat_wxyz: [f64; 4],
}

/// Hamilton product `a ⊗ b` (wxyz).
pub fn quat_mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = *a;
    let [bw, bx, by, bz] = *b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// Rotation of `angle_rad` about a unit `axis`, as a quaternion (wxyz).
pub fn quat_from_axis_angle(axis: &[f64; 3], angle_rad: f64) -> [f64; 4] {
    let (s, c) = (libm::sin(0.5 * angle_rad), libm::cos(0.5 * angle_rad));
    [c, s * axis[0], s * axis[1], s * axis[2]]
}

/// A quaternion scaled to unit norm.
pub fn normalized(q: &[f64; 4]) -> [f64; 4] {
    let n = libm::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// World frames of all bodies (index as in [`BODIES`]).
pub fn body_frames(pelvis: &Frame, q_rad: &[f64; NUM_JOINTS]) -> [Frame; NUM_BODIES] {
    let mut frames = [*pelvis; NUM_BODIES];
    for (b, body) in BODIES.iter().enumerate().skip(1) {
        // Parents precede children in the DFS table.
        let parent = frames[body.parent.unwrap_or(0)];
        let offset = crate::contract::rotate(&parent.quat_wxyz, &body.pos_in_parent_m);
        // The published quaternions are rounded to 6 digits; normalise them as MuJoCo's
        // compiler does.
        let mut quat = quat_mul(&parent.quat_wxyz, &normalized(&body.quat_in_parent_wxyz));
        if let Some(j) = body.joint {
            quat = quat_mul(
                &quat,
                &quat_from_axis_angle(&j.spec().axis.vector(), q_rad[j.index()]),
            );
        }
        frames[b] = Frame {
            pos_m: [
                parent.pos_m[0] + offset[0],
                parent.pos_m[1] + offset[1],
                parent.pos_m[2] + offset[2],
            ],
            quat_wxyz: quat,
        };
    }
    frames
}

/// World position of a site.
pub fn site_position(frames: &[Frame; NUM_BODIES], site: &SiteSpec) -> Option<[f64; 3]> {
    let f = frames[body_index(site.body)?];
    let p = crate::contract::rotate(&f.quat_wxyz, &site.pos_in_body_m);
    Some([f.pos_m[0] + p[0], f.pos_m[1] + p[1], f.pos_m[2] + p[2]])
}

/// World positions of the left palm, right palm, left foot and right foot sites (the reference
/// block's end effectors, in that order).
pub fn hands_feet(pelvis: &Frame, q_rad: &[f64; NUM_JOINTS]) -> [[f64; 3]; 4] {
    let frames = body_frames(pelvis, q_rad);
    let sites = [
        crate::LEFT_PALM,
        crate::RIGHT_PALM,
        crate::LEFT_FOOT,
        crate::RIGHT_FOOT,
    ];
    // Every site names a body of the table (checked by a unit test), so the fallback is unused.
    sites.map(|s| site_position(&frames, &s).unwrap_or(pelvis.pos_m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_pose_feet_are_below_the_hips() {
        let pelvis = Frame {
            pos_m: [0.0, 0.0, 0.7919],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        };
        let [lh, rh, lf, rf] = hands_feet(&pelvis, &[0.0; NUM_JOINTS]);
        assert!(lf[1] > 0.05 && rf[1] < -0.05, "left is +y");
        assert!(
            (lf[2] - (-0.037 + 0.035)).abs() < 2e-3,
            "foot site 2 mm below the sole plane at z≈0: {lf:?}"
        );
        assert!(lh[2] > 0.8 && rh[2] > 0.8 && lh[1] > 0.0 && rh[1] < 0.0);
        assert!(
            (lf[0] - rf[0]).abs() < 1e-12 && (lf[1] + rf[1]).abs() < 1e-3,
            "mirror symmetric"
        );
    }

    #[test]
    fn quaternion_product_composes_rotations() {
        let a = quat_from_axis_angle(&[0.0, 0.0, 1.0], 0.3);
        let b = quat_from_axis_angle(&[0.0, 0.0, 1.0], 0.4);
        let c = quat_mul(&a, &b);
        let d = quat_from_axis_angle(&[0.0, 0.0, 1.0], 0.7);
        for k in 0..4 {
            assert!((c[k] - d[k]).abs() < 1e-15);
        }
    }
}
