//! Whole-body inverse kinematics of the G1 on its own forward kinematics
//! ([`g1_model::kinematics`]): damped, weighted Gauss–Newton over the floating base (position,
//! world-frame rotation increment) and the 29 joints, with analytic Jacobians, box limits on the
//! joints (range, and a velocity bound around the previous frame), and a proximal term that pulls
//! towards the warm start (the previous frame's solution), which is what removes per-frame jitter
//! from redundant directions.

use g1_model::kinematics::{Frame, body_frames};
use g1_model::{BODIES, JOINTS, NUM_BODIES, NUM_JOINTS};
use nalgebra::{SMatrix, SVector};

use crate::rotation::{axis_angle_from_quat, conj, normalise, quat_from_axis_angle};

/// Degrees of freedom: base translation (3), base rotation (3), joints (29).
pub const NDOF: usize = 6 + NUM_JOINTS;

type Mat = SMatrix<f64, NDOF, NDOF>;
type Vector = SVector<f64, NDOF>;

/// A whole-body configuration: pelvis frame in the world (quaternion **wxyz**) and the 29 joint
/// angles in motor order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Pelvis origin in the world, m.
    pub pelvis_in_world_m: [f64; 3],
    /// Pelvis orientation in the world, wxyz.
    pub pelvis_quat_wxyz: [f64; 4],
    /// Joint angles, motor order, rad.
    pub q_rad: [f64; NUM_JOINTS],
}

impl Config {
    /// World frames of all bodies.
    pub fn body_frames(&self) -> [Frame; NUM_BODIES] {
        body_frames(
            &Frame {
                pos_m: self.pelvis_in_world_m,
                quat_wxyz: self.pelvis_quat_wxyz,
            },
            &self.q_rad,
        )
    }
}

/// One IK objective on a body: a point fixed in the body should be at a world position, and/or
/// the body frame should have a world orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Body index in [`BODIES`].
    pub body: usize,
    /// The point, in the body frame, m.
    pub point_in_body_m: [f64; 3],
    /// Where the point should be (world), m, and the weight of each world axis of the error.
    pub position: Option<([f64; 3], [f64; 3])>,
    /// The body orientation wanted (world, wxyz) and the weight of the rotation error.
    pub orientation: Option<([f64; 4], f64)>,
    /// Keep the point at or above a horizontal support surface (the floor, a box top): a
    /// one-sided penalty on its depth below it.
    pub floor: Option<Floor>,
}

/// A one-sided penalty `weight·(height_m − z)²` while a point's world height `z` is below
/// `height_m`. The height is fixed for one solve: the retargeter looks up the scene's support
/// under the point (`g1_model::mjcf::Scene::support_height_m`) where the point starts the solve
/// and re-solves when the point ends over a different surface, so the penalty stays smooth (a
/// height that changed with the iterate would make the cost jump at an object's edge).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floor {
    /// Weight of the penalty, m⁻².
    pub weight: f64,
    /// Height of the surface, world z, m (0: the floor).
    pub height_m: f64,
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Gauss–Newton iterations per solve.
    pub iterations: usize,
    /// Levenberg damping added to the normal matrix.
    pub damping: f64,
    /// Weight of the proximal pull towards the warm start, per joint (rad⁻²).
    pub proximal_joint: f64,
    /// Weight of the proximal pull towards the warm start for the base (m⁻², rad⁻²).
    pub proximal_base: f64,
    /// Largest joint speed allowed between frames, rad/s (applied when `dt_s` is given).
    pub max_joint_speed_rad_s: f64,
    /// Stop when a step lowers the cost by less than this fraction.
    pub tolerance: f64,
    /// Largest change of any coordinate in one step (m or rad).
    pub max_step: f64,
    /// Weight of the pull towards the nominal posture, per joint (rad⁻²): resolves joints no
    /// target constrains (the wrists when only positions are given).
    pub posture: f64,
    /// The nominal posture, motor order, rad.
    pub nominal_q_rad: [f64; NUM_JOINTS],
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            iterations: 20,
            damping: 1e-6,
            proximal_joint: 1e-3,
            proximal_base: 1e-4,
            max_joint_speed_rad_s: 3.0 * core::f64::consts::PI,
            tolerance: 1e-12,
            max_step: 0.3,
            posture: 1e-4,
            nominal_q_rad: g1_model::pose::DEFAULT_STANDING.q_rad,
        }
    }
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn world_point(f: &Frame, p: &[f64; 3]) -> [f64; 3] {
    let r = g1_model::contract::rotate(&f.quat_wxyz, p);
    [f.pos_m[0] + r[0], f.pos_m[1] + r[1], f.pos_m[2] + r[2]]
}

/// Orientation error `target ⊗ current⁻¹` as a world-frame rotation vector, rad.
pub fn rotation_error(target_wxyz: [f64; 4], current_wxyz: [f64; 4]) -> [f64; 3] {
    axis_angle_from_quat(g1_model::kinematics::quat_mul(
        &target_wxyz,
        &conj(current_wxyz),
    ))
}

/// Joint bounds for a frame: the joint range, intersected with ±`max speed · dt` around
/// `previous` when given.
pub fn joint_bounds(
    previous: Option<(&[f64; NUM_JOINTS], f64)>,
    settings: &Settings,
) -> [(f64, f64); NUM_JOINTS] {
    core::array::from_fn(|j| {
        let (lo, hi) = JOINTS[j].range_rad;
        match previous {
            Some((q, dt_s)) => {
                let step = settings.max_joint_speed_rad_s * dt_s;
                let (a, b) = (lo.max(q[j] - step), hi.min(q[j] + step));
                if a <= b { (a, b) } else { (lo, hi) }
            }
            None => (lo, hi),
        }
    })
}

/// Result of a solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solve {
    /// The solution.
    pub config: Config,
    /// Iterations used.
    pub iterations: usize,
    /// Weighted squared residual at the solution.
    pub cost: f64,
}

/// The targets' weighted residuals and Jacobian rows, accumulated into the normal equations
/// (the cost itself is [`total_cost`]'s).
fn accumulate(
    frames: &[Frame; NUM_BODIES],
    pelvis_m: [f64; 3],
    targets: &[Target],
    h: &mut Mat,
    g: &mut Vector,
) {
    for t in targets {
        let f = &frames[t.body];
        let p = world_point(f, &t.point_in_body_m);
        // Bodies on the chain from the pelvis to this one, and their joints.
        let mut chain = [usize::MAX; NUM_BODIES];
        let mut n = 0;
        let mut b = Some(t.body);
        while let Some(i) = b {
            chain[n] = i;
            n += 1;
            b = BODIES[i].parent;
        }
        let mut row = |e: f64, w: f64, jac: &dyn Fn(usize) -> f64| {
            if w == 0.0 {
                return;
            }
            let mut jrow = Vector::zeros();
            for (d, v) in jrow.iter_mut().enumerate() {
                *v = jac(d);
            }
            *h += w * jrow * jrow.transpose();
            *g += w * e * jrow;
        };
        if let Some((target, w)) = t.position {
            let r = [p[0] - pelvis_m[0], p[1] - pelvis_m[1], p[2] - pelvis_m[2]];
            for axis in 0..3 {
                let e = target[axis] - p[axis];
                row(e, w[axis], &|d| match d {
                    0..3 => f64::from(u8::from(d == axis)),
                    3..6 => {
                        // ∂p/∂ω = ω × r: column k is e_k × r.
                        let mut ek = [0.0; 3];
                        ek[d - 3] = 1.0;
                        cross(ek, r)[axis]
                    }
                    _ => joint_column(frames, &chain[..n], d - 6).map_or(0.0, |(a, o)| {
                        cross(a, [p[0] - o[0], p[1] - o[1], p[2] - o[2]])[axis]
                    }),
                });
            }
        }
        if let Some(fl) = t.floor.filter(|fl| p[2] < fl.height_m) {
            let r = [p[0] - pelvis_m[0], p[1] - pelvis_m[1], p[2] - pelvis_m[2]];
            row(fl.height_m - p[2], fl.weight, &|d| match d {
                2 => 1.0,
                0 | 1 => 0.0,
                3..6 => {
                    let mut ek = [0.0; 3];
                    ek[d - 3] = 1.0;
                    cross(ek, r)[2]
                }
                _ => joint_column(frames, &chain[..n], d - 6).map_or(0.0, |(a, o)| {
                    cross(a, [p[0] - o[0], p[1] - o[1], p[2] - o[2]])[2]
                }),
            });
        }
        if let Some((target, w)) = t.orientation {
            let e = rotation_error(target, f.quat_wxyz);
            for (axis, e_axis) in e.iter().enumerate() {
                row(*e_axis, w, &|d| match d {
                    0..3 => 0.0,
                    3..6 => f64::from(u8::from(d - 3 == axis)),
                    _ => joint_column(frames, &chain[..n], d - 6).map_or(0.0, |(a, _)| a[axis]),
                });
            }
        }
    }
}

/// World axis and origin of joint `j` if its body lies on `chain`.
fn joint_column(
    frames: &[Frame; NUM_BODIES],
    chain: &[usize],
    j: usize,
) -> Option<([f64; 3], [f64; 3])> {
    chain.iter().find_map(|&b| {
        let joint = BODIES[b].joint?;
        (joint.index() == j).then(|| {
            let f = &frames[b];
            (
                g1_model::contract::rotate(&f.quat_wxyz, &joint.spec().axis.vector()),
                f.pos_m,
            )
        })
    })
}

/// Proximal and posture terms: weight and residual of each dof.
fn priors(x: &Config, warm: &Config, settings: &Settings) -> [(f64, f64, f64, f64); NDOF] {
    let base_rot = rotation_error(warm.pelvis_quat_wxyz, x.pelvis_quat_wxyz);
    core::array::from_fn(|d| match d {
        0..3 => (
            settings.proximal_base,
            warm.pelvis_in_world_m[d] - x.pelvis_in_world_m[d],
            0.0,
            0.0,
        ),
        3..6 => (settings.proximal_base, base_rot[d - 3], 0.0, 0.0),
        _ => (
            settings.proximal_joint,
            warm.q_rad[d - 6] - x.q_rad[d - 6],
            settings.posture,
            settings.nominal_q_rad[d - 6] - x.q_rad[d - 6],
        ),
    })
}

/// The full cost at `x` (targets, proximal and posture terms).
fn total_cost(x: &Config, warm: &Config, targets: &[Target], settings: &Settings) -> f64 {
    let frames = x.body_frames();
    let mut cost = 0.0;
    for t in targets {
        let f = &frames[t.body];
        if let Some((target, w)) = t.position {
            let p = world_point(f, &t.point_in_body_m);
            cost += (0..3)
                .map(|k| w[k] * (target[k] - p[k]).powi(2))
                .sum::<f64>();
        }
        if let Some(fl) = t.floor {
            let depth = fl.height_m - world_point(f, &t.point_in_body_m)[2];
            if depth > 0.0 {
                cost += fl.weight * depth * depth;
            }
        }
        if let Some((target, w)) = t.orientation {
            cost += w * rotation_error(target, f.quat_wxyz)
                .iter()
                .map(|e| e * e)
                .sum::<f64>();
        }
    }
    cost + priors(x, warm, settings)
        .iter()
        .map(|(w, e, wp, ep)| w * e * e + wp * ep * ep)
        .sum::<f64>()
}

fn step(x: &Config, dx: &Vector, bounds: &[(f64, f64); NUM_JOINTS]) -> Config {
    let mut y = *x;
    for k in 0..3 {
        y.pelvis_in_world_m[k] += dx[k];
    }
    let dq = quat_from_axis_angle([dx[3], dx[4], dx[5]]);
    y.pelvis_quat_wxyz = normalise(g1_model::kinematics::quat_mul(&dq, &x.pelvis_quat_wxyz));
    for (j, (q, (lo, hi))) in y.q_rad.iter_mut().zip(bounds).enumerate() {
        *q = (*q + dx[6 + j]).clamp(*lo, *hi);
    }
    y
}

/// Solve for the configuration that best meets `targets`, starting from `start` and pulled
/// towards `warm` (the previous frame's solution), with joints kept within `bounds`.
///
/// Levenberg–Marquardt: a step is kept only if it lowers the full cost, otherwise the damping
/// grows tenfold; each step is capped at [`Settings::max_step`]. Bounds are enforced by
/// projection, and a joint at a bound whose step points outwards is frozen for that step.
pub fn solve(
    start: &Config,
    warm: &Config,
    targets: &[Target],
    bounds: &[(f64, f64); NUM_JOINTS],
    settings: &Settings,
) -> Solve {
    let mut x = *start;
    for (q, (lo, hi)) in x.q_rad.iter_mut().zip(bounds) {
        *q = q.clamp(*lo, *hi);
    }
    let mut cost = total_cost(&x, warm, targets, settings);
    let mut lambda = settings.damping;
    let mut iterations = 0;
    for it in 0..settings.iterations {
        iterations = it + 1;
        let frames = x.body_frames();
        let mut h = Mat::zeros();
        let mut g = Vector::zeros();
        accumulate(&frames, x.pelvis_in_world_m, targets, &mut h, &mut g);
        for (d, (w, e, wp, ep)) in priors(&x, warm, settings).iter().enumerate() {
            h[(d, d)] += w + wp;
            g[d] += w * e + wp * ep;
        }
        // Joints at a bound that the gradient pushes outwards are held.
        for (j, &(lo, hi)) in bounds.iter().enumerate() {
            let d = 6 + j;
            if (x.q_rad[j] <= lo && g[d] < 0.0) || (x.q_rad[j] >= hi && g[d] > 0.0) {
                for k in 0..NDOF {
                    h[(d, k)] = 0.0;
                    h[(k, d)] = 0.0;
                }
                h[(d, d)] = 1.0;
                g[d] = 0.0;
            }
        }
        let mut accepted = false;
        for _ in 0..8 {
            let mut hd = h;
            for d in 0..NDOF {
                hd[(d, d)] += lambda * (1.0 + h[(d, d)]);
            }
            let Some(chol) = hd.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let mut dx = chol.solve(&g);
            let big = dx.amax();
            if big > settings.max_step {
                dx *= settings.max_step / big;
            }
            let y = step(&x, &dx, bounds);
            let c = total_cost(&y, warm, targets, settings);
            if c <= cost {
                let converged = cost - c <= settings.tolerance * (1.0 + cost);
                x = y;
                cost = c;
                lambda = (lambda * 0.3).max(settings.damping);
                accepted = !converged;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    Solve {
        config: x,
        iterations,
        cost,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use g1_model::pose;

    /// Targets that pin every body's origin and orientation, read off a known configuration.
    fn targets_of(c: &Config) -> Vec<Target> {
        let frames = c.body_frames();
        (0..NUM_BODIES)
            .map(|b| Target {
                body: b,
                point_in_body_m: [0.0; 3],
                position: Some((frames[b].pos_m, [1.0; 3])),
                orientation: Some((frames[b].quat_wxyz, 0.1)),
                floor: None,
            })
            .collect()
    }

    #[test]
    fn the_analytic_jacobian_matches_finite_differences() {
        let mut c = Config {
            pelvis_in_world_m: [0.1, -0.2, 0.75],
            pelvis_quat_wxyz: normalise([0.9, 0.1, -0.2, 0.3]),
            q_rad: pose::DEFAULT_STANDING.q_rad,
        };
        for (j, q) in c.q_rad.iter_mut().enumerate() {
            *q += 0.05 * (j as f64).sin();
        }
        // One position target on the right wrist with an offset point: compare G = JᵀWe
        // direction by perturbing each dof and watching the error change.
        let body = g1_model::body_index("right_wrist_yaw_link").unwrap();
        let point = [0.05, 0.01, -0.02];
        let p_of = |c: &Config| world_point(&c.body_frames()[body], &point);
        let frames = c.body_frames();
        let p = p_of(&c);
        let mut chain = Vec::new();
        let mut b = Some(body);
        while let Some(i) = b {
            chain.push(i);
            b = BODIES[i].parent;
        }
        let h = 1e-6;
        for j in 0..NUM_JOINTS {
            let mut c2 = c;
            c2.q_rad[j] += h;
            let p2 = p_of(&c2);
            let fd: Vec<f64> = (0..3).map(|k| (p2[k] - p[k]) / h).collect();
            let an = joint_column(&frames, &chain, j).map_or([0.0; 3], |(a, o)| {
                cross(a, [p[0] - o[0], p[1] - o[1], p[2] - o[2]])
            });
            for k in 0..3 {
                assert!(
                    (fd[k] - an[k]).abs() < 1e-5,
                    "joint {j} axis {k}: {} vs {}",
                    fd[k],
                    an[k]
                );
            }
        }
        // Base rotation about world z moves the point by e_z × r.
        let mut c2 = c;
        c2.pelvis_quat_wxyz = normalise(g1_model::kinematics::quat_mul(
            &quat_from_axis_angle([0.0, 0.0, h]),
            &c.pelvis_quat_wxyz,
        ));
        let p2 = p_of(&c2);
        let r = [
            p[0] - c.pelvis_in_world_m[0],
            p[1] - c.pelvis_in_world_m[1],
            p[2] - c.pelvis_in_world_m[2],
        ];
        let an = cross([0.0, 0.0, 1.0], r);
        for k in 0..3 {
            assert!(((p2[k] - p[k]) / h - an[k]).abs() < 1e-5);
        }
    }

    #[test]
    fn recovers_a_known_pose_from_its_body_frames() {
        let mut truth = Config {
            pelvis_in_world_m: [0.3, 0.1, 0.72],
            pelvis_quat_wxyz: normalise([0.98, 0.02, 0.05, 0.2]),
            q_rad: pose::DEFAULT_STANDING.q_rad,
        };
        for (j, q) in truth.q_rad.iter_mut().enumerate() {
            let (lo, hi) = JOINTS[j].range_rad;
            *q = (*q + 0.3 * (1.7 * j as f64).sin()).clamp(lo + 0.05, hi - 0.05);
        }
        let warm = Config {
            pelvis_in_world_m: [0.25, 0.05, 0.75],
            pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            q_rad: pose::DEFAULT_STANDING.q_rad,
        };
        let s = Settings {
            iterations: 50,
            proximal_joint: 0.0,
            proximal_base: 0.0,
            posture: 0.0,
            ..Settings::default()
        };
        let out = solve(
            &warm,
            &warm,
            &targets_of(&truth),
            &joint_bounds(None, &s),
            &s,
        );
        for (j, spec) in JOINTS.iter().enumerate() {
            assert!(
                (out.config.q_rad[j] - truth.q_rad[j]).abs() < 1e-6,
                "{}: {} vs {}",
                spec.name,
                out.config.q_rad[j],
                truth.q_rad[j]
            );
        }
        assert!(out.cost < 1e-12, "cost {}", out.cost);
    }

    #[test]
    fn a_motion_driven_through_known_joint_angles_is_recovered_frame_by_frame() {
        // The G1 itself moves through a smooth whole-body motion; the IK, warm-started from
        // each previous frame with the default (proximal, posture, speed-limited) settings,
        // must give the joint angles back from the body frames.
        let s = Settings::default();
        let truth = |k: usize| {
            let t = k as f64 / 30.0;
            let mut c = Config {
                pelvis_in_world_m: [
                    0.2 * t,
                    0.05 * (2.0 * t).sin(),
                    0.74 + 0.03 * (3.0 * t).cos(),
                ],
                pelvis_quat_wxyz: quat_from_axis_angle([
                    0.05 * t.sin(),
                    0.1 * (2.0 * t).sin(),
                    0.3 * t,
                ]),
                q_rad: pose::DEFAULT_STANDING.q_rad,
            };
            for (j, q) in c.q_rad.iter_mut().enumerate() {
                let (lo, hi) = JOINTS[j].range_rad;
                let a = 0.4 * (0.7 * j as f64 + 2.5 * t).sin();
                *q = (*q + a).clamp(lo + 0.02, hi - 0.02);
            }
            c
        };
        let mut prev = truth(0);
        prev.q_rad = pose::DEFAULT_STANDING.q_rad;
        let mut worst = 0.0f64;
        for k in 0..45 {
            let target = truth(k);
            let bounds = if k == 0 {
                joint_bounds(None, &s)
            } else {
                joint_bounds(Some((&prev.q_rad, 1.0 / 30.0)), &s)
            };
            // The first frame has no previous solution to stay near.
            let settings = if k == 0 {
                Settings {
                    iterations: 100,
                    proximal_joint: 0.0,
                    proximal_base: 0.0,
                    ..s
                }
            } else {
                s
            };
            let out = solve(&prev, &prev, &targets_of(&target), &bounds, &settings);
            for j in 0..NUM_JOINTS {
                worst = worst.max((out.config.q_rad[j] - target.q_rad[j]).abs());
            }
            prev = out.config;
        }
        eprintln!("worst joint error over 45 frames: {worst:.2e} rad");
        assert!(worst < 1e-3, "worst joint error {worst} rad");
    }

    #[test]
    fn joint_ranges_and_speed_bounds_hold() {
        let c = Config {
            pelvis_in_world_m: [0.0, 0.0, 0.75],
            pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            q_rad: pose::DEFAULT_STANDING.q_rad,
        };
        // Ask the left wrist to be far above the head: the arm saturates inside its ranges.
        let body = g1_model::body_index("left_wrist_yaw_link").unwrap();
        let t = [Target {
            body,
            point_in_body_m: [0.0; 3],
            position: Some(([0.0, 0.0, 3.0], [1.0; 3])),
            orientation: None,
            floor: None,
        }];
        let s = Settings::default();
        let bounds = joint_bounds(Some((&c.q_rad, 1.0 / 30.0)), &s);
        let out = solve(&c, &c, &t, &bounds, &s);
        for (j, spec) in JOINTS.iter().enumerate() {
            let (lo, hi) = spec.range_rad;
            let q = out.config.q_rad[j];
            assert!(q >= lo && q <= hi);
            assert!((q - c.q_rad[j]).abs() <= s.max_joint_speed_rad_s / 30.0 + 1e-12);
        }
    }
}
