//! Base state estimation for the real robot: the G1 measures neither pelvis position nor linear
//! velocity, which the observation holds, so they are estimated from the pelvis IMU and leg
//! kinematics (`no_std`, allocation-free, fixed-size).
//!
//! A kinematic–inertial linear Kalman filter as open legged-robot controllers use it: the state
//! is the pelvis position and velocity and both feet's positions in the world; the IMU's
//! orientation is trusted, so the model is linear and the three world axes separate into three
//! identical 4-state filters `[p, v, foot_l, foot_r]`:
//!
//! - predict with the accelerometer rotated into the world minus gravity, `p += v·dt + ½a·dt²`,
//!   `v += a·dt`; a foot stays where it is, with little process noise while it is in contact
//!   and a lot while it swings (so a swing foot follows the kinematics and a stance foot
//!   anchors the base);
//! - correct with the leg kinematics: `foot − p = R·FK(q)` for both feet (what the joints
//!   say), and on the vertical axis a foot in contact is at its standing height (the world is
//!   anchored where the robot stands at start-up, on flat ground).
//!
//! Contact, without foot force sensors, is kinematic: a foot whose estimated height is within
//! [`EstimatorConfig::contact_height_m`] of the lower foot's is in contact.

use g1_model::NUM_JOINTS;
use g1_model::contract::rotate;
use g1_model::kinematics::{Frame, hands_feet};

/// Noise settings (standard deviations) and the contact rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    /// Accelerometer noise, m/s² (process noise of the velocity).
    pub accel_m_s2: f64,
    /// Process noise of a foot in contact, m/√s.
    pub stance_foot_m: f64,
    /// Process noise of a swinging foot, m/√s.
    pub swing_foot_m: f64,
    /// Leg-kinematics measurement noise, m.
    pub kinematics_m: f64,
    /// Measurement noise of a stance foot's height (the ground at 0), m.
    pub ground_m: f64,
    /// A foot within this height of the lower foot is in contact, m.
    pub contact_height_m: f64,
}

impl Default for EstimatorConfig {
    /// Chosen for the 30 Hz control rate: the accelerometer is sampled once per control period,
    /// and one instantaneous sample of a standing G1 in simulation is dominated by contact
    /// chatter (±1 m/s² horizontally, 8.5–11 m/s² vertically while the robot barely moves),
    /// so it is trusted little (3 m/s²; at 0.5 m/s² a 20 s replay drifted 0.36 m within 5 s);
    /// kinematics are good to about a centimetre (link flex, joint offsets); a stance foot may
    /// slip a millimetre per √s, a swing foot moves freely (1 m/√s); the ground is known to a
    /// centimetre.
    fn default() -> Self {
        EstimatorConfig {
            accel_m_s2: 3.0,
            stance_foot_m: 0.001,
            swing_foot_m: 1.0,
            kinematics_m: 0.01,
            ground_m: 0.01,
            contact_height_m: 0.03,
        }
    }
}

/// What the estimator says about the base.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseState {
    /// Pelvis origin in the world, m.
    pub pelvis_in_world_m: [f64; 3],
    /// Pelvis linear velocity in the world, m/s.
    pub lin_vel_in_world_m_s: [f64; 3],
    /// Feet (left, right) in contact, by the kinematic rule.
    pub contact: [bool; 2],
}

type V4 = [f64; 4];
type M4 = [[f64; 4]; 4];

/// The estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseEstimator {
    cfg: EstimatorConfig,
    x: [V4; 3],
    p: [M4; 3],
    contact: [bool; 2],
    /// Height of each foot frame's origin when it stands on the ground (the start pose's:
    /// the ankle frame sits above the sole).
    ground_z_m: [f64; 2],
}

/// Standard gravity, m/s².
const G_M_S2: f64 = 9.81;

impl BaseEstimator {
    /// Start at a known pelvis position and velocity (as the robot stands at start-up: the
    /// world frame is anchored where it stands), feet where the kinematics put them.
    pub fn new(
        cfg: EstimatorConfig,
        pelvis_in_world_m: [f64; 3],
        quat_wxyz: &[f64; 4],
        q_rad: &[f64; NUM_JOINTS],
    ) -> BaseEstimator {
        let feet = feet_in_world(&pelvis_in_world_m, quat_wxyz, q_rad);
        let mut x = [[0.0; 4]; 3];
        let mut p = [[[0.0; 4]; 4]; 3];
        for a in 0..3 {
            x[a] = [pelvis_in_world_m[a], 0.0, feet[0][a], feet[1][a]];
            for (k, s) in [0.01, 0.1, 0.01, 0.01].iter().enumerate() {
                p[a][k][k] = s * s;
            }
        }
        BaseEstimator {
            cfg,
            x,
            p,
            contact: [true; 2],
            ground_z_m: [feet[0][2], feet[1][2]],
        }
    }

    /// Start where the robot stands now, as the deploy runtime does before enable: the pelvis
    /// over the world's `xy_m`, at the height that puts the lower foot where the default
    /// standing pose's feet are on flat ground (the world is anchored on the floor under the
    /// robot), at rest.
    pub fn standing(
        cfg: EstimatorConfig,
        xy_m: [f64; 2],
        quat_wxyz: &[f64; 4],
        q_rad: &[f64; NUM_JOINTS],
    ) -> BaseEstimator {
        let key = &g1_model::pose::DEFAULT_STANDING;
        let stand = feet_in_world(&key.pelvis_in_world_m, &key.pelvis_quat_wxyz, &key.q_rad);
        let floor_z = stand[0][2].min(stand[1][2]);
        let rel = feet_relative(quat_wxyz, q_rad);
        let z = floor_z - rel[0][2].min(rel[1][2]);
        BaseEstimator::new(cfg, [xy_m[0], xy_m[1], z], quat_wxyz, q_rad)
    }

    /// One control period of `dt_s`: IMU orientation (wxyz) and specific force (body frame,
    /// m/s²), joint angles (motor order).
    pub fn update(
        &mut self,
        dt_s: f64,
        quat_wxyz: &[f64; 4],
        acc_in_body_m_s2: &[f64; 3],
        q_rad: &[f64; NUM_JOINTS],
    ) -> BaseState {
        let c = self.cfg;
        let acc = rotate(quat_wxyz, acc_in_body_m_s2);
        let a_world = [acc[0], acc[1], acc[2] - G_M_S2];
        // Kinematic contact from the current estimate of the feet heights.
        let (hl, hr) = (self.x[2][2], self.x[2][3]);
        let low = hl.min(hr);
        self.contact = [hl - low < c.contact_height_m, hr - low < c.contact_height_m];
        let rel = feet_relative(quat_wxyz, q_rad);
        for axis in 0..3 {
            let (x, p) = (&mut self.x[axis], &mut self.p[axis]);
            // Predict.
            x[0] += x[1] * dt_s + 0.5 * a_world[axis] * dt_s * dt_s;
            x[1] += a_world[axis] * dt_s;
            let f = [
                [1.0, dt_s, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ];
            let mut pn = mul(&mul(&f, p), &transpose(&f));
            let qa = (c.accel_m_s2 * dt_s) * (c.accel_m_s2 * dt_s);
            pn[0][0] += 0.25 * qa * dt_s * dt_s;
            pn[0][1] += 0.5 * qa * dt_s;
            pn[1][0] += 0.5 * qa * dt_s;
            pn[1][1] += qa;
            for (k, contact) in self.contact.iter().enumerate() {
                let s = if *contact {
                    c.stance_foot_m
                } else {
                    c.swing_foot_m
                };
                pn[2 + k][2 + k] += s * s * dt_s;
            }
            *p = pn;
            // Correct: foot − p = the kinematics' offset, both feet.
            for k in 0..2 {
                let mut h = [0.0; 4];
                h[0] = -1.0;
                h[2 + k] = 1.0;
                scalar_update(x, p, &h, rel[k][axis], c.kinematics_m * c.kinematics_m);
            }
            // The ground under a stance foot.
            if axis == 2 {
                for k in 0..2 {
                    if self.contact[k] {
                        let mut h = [0.0; 4];
                        h[2 + k] = 1.0;
                        scalar_update(x, p, &h, self.ground_z_m[k], c.ground_m * c.ground_m);
                    }
                }
            }
        }
        self.state()
    }

    /// The current estimate.
    pub fn state(&self) -> BaseState {
        BaseState {
            pelvis_in_world_m: [self.x[0][0], self.x[1][0], self.x[2][0]],
            lin_vel_in_world_m_s: [self.x[0][1], self.x[1][1], self.x[2][1]],
            contact: self.contact,
        }
    }
}

/// Feet (left, right) relative to the pelvis, world axes, from the joint angles.
fn feet_relative(quat_wxyz: &[f64; 4], q_rad: &[f64; NUM_JOINTS]) -> [[f64; 3]; 2] {
    let w = feet_in_world(&[0.0; 3], quat_wxyz, q_rad);
    [w[0], w[1]]
}

fn feet_in_world(
    pelvis_in_world_m: &[f64; 3],
    quat_wxyz: &[f64; 4],
    q_rad: &[f64; NUM_JOINTS],
) -> [[f64; 3]; 2] {
    let hf = hands_feet(
        &Frame {
            pos_m: *pelvis_in_world_m,
            quat_wxyz: *quat_wxyz,
        },
        q_rad,
    );
    [hf[2], hf[3]]
}

/// A Kalman update with one scalar measurement `z = h·x` of variance `r`.
fn scalar_update(x: &mut V4, p: &mut M4, h: &V4, z: f64, r: f64) {
    let ph: V4 = core::array::from_fn(|i| (0..4).map(|j| p[i][j] * h[j]).sum());
    let s = (0..4).map(|i| h[i] * ph[i]).sum::<f64>() + r;
    if s <= 0.0 || !s.is_finite() {
        return;
    }
    let k: V4 = core::array::from_fn(|i| ph[i] / s);
    let innovation = z - (0..4).map(|i| h[i] * x[i]).sum::<f64>();
    for i in 0..4 {
        x[i] += k[i] * innovation;
    }
    // P ← P − K·(H·P), then symmetrised against rounding.
    let hp: V4 = core::array::from_fn(|j| (0..4).map(|i| h[i] * p[i][j]).sum());
    for (row, ki) in p.iter_mut().zip(k) {
        for (v, hpj) in row.iter_mut().zip(hp) {
            *v -= ki * hpj;
        }
    }
    let pt = transpose(p);
    for (row, trow) in p.iter_mut().zip(&pt) {
        for (v, t) in row.iter_mut().zip(trow) {
            *v = 0.5 * (*v + t);
        }
    }
}

fn mul(a: &M4, b: &M4) -> M4 {
    core::array::from_fn(|i| core::array::from_fn(|j| (0..4).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(a: &M4) -> M4 {
    core::array::from_fn(|i| core::array::from_fn(|j| a[j][i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_still_robot_stays_put_and_a_known_acceleration_is_integrated() {
        let q = g1_model::pose::DEFAULT_STANDING.q_rad;
        let pelvis = g1_model::pose::DEFAULT_STANDING.pelvis_in_world_m;
        let up = [1.0, 0.0, 0.0, 0.0];
        let mut e = BaseEstimator::new(EstimatorConfig::default(), pelvis, &up, &q);
        // Standing still: the accelerometer reads +g, the joints do not move.
        for _ in 0..300 {
            e.update(1.0 / 30.0, &up, &[0.0, 0.0, G_M_S2], &q);
        }
        let s = e.state();
        for ((p, want), v) in s
            .pelvis_in_world_m
            .iter()
            .zip(pelvis)
            .zip(s.lin_vel_in_world_m_s)
        {
            assert!((p - want).abs() < 1e-6 && v.abs() < 1e-6, "{s:?}");
        }
        assert_eq!(s.contact, [true, true]);
        // Feet free to move (no anchor): a one-second push of 1 m/s² forward is integrated
        // from the accelerometer (1 m/s by integration; the kinematic updates, which tie the
        // base to feet that no longer hold still, take part of it back).
        let mut e = BaseEstimator::new(
            EstimatorConfig {
                stance_foot_m: 1.0,
                ..EstimatorConfig::default()
            },
            pelvis,
            &up,
            &q,
        );
        for _ in 0..30 {
            e.update(1.0 / 30.0, &up, &[1.0, 0.0, G_M_S2], &q);
        }
        let v = e.state().lin_vel_in_world_m_s[0];
        assert!(v > 0.7 && v <= 1.0 + 1e-9, "{v}");
    }
}

#[cfg(test)]
mod standing_tests {
    use super::*;

    #[test]
    fn a_standing_start_puts_the_pelvis_at_the_standing_height() {
        let key = &g1_model::pose::DEFAULT_STANDING;
        let e = BaseEstimator::standing(
            EstimatorConfig::default(),
            [0.5, -1.0],
            &key.pelvis_quat_wxyz,
            &key.q_rad,
        );
        let p = e.state().pelvis_in_world_m;
        assert!((p[0] - 0.5).abs() < 1e-12 && (p[1] + 1.0).abs() < 1e-12);
        assert!((p[2] - key.pelvis_in_world_m[2]).abs() < 1e-9, "{p:?}");
    }
}
