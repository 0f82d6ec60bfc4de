//! Rotation conversions used by the human readers and the retargeter. Quaternions are **wxyz**
//! (MuJoCo's order) unless a name says otherwise; matrices are row-major and act on column
//! vectors; axis-angle vectors are `angle · unit axis`, rad.

use crate::smpl::Mat3;

/// Quaternion (wxyz) of an axis-angle vector.
pub fn quat_from_axis_angle(aa: [f64; 3]) -> [f64; 4] {
    let theta = (aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2]).sqrt();
    if theta < 1e-12 {
        return normalise([1.0, 0.5 * aa[0], 0.5 * aa[1], 0.5 * aa[2]]);
    }
    let s = (0.5 * theta).sin() / theta;
    [(0.5 * theta).cos(), s * aa[0], s * aa[1], s * aa[2]]
}

/// Axis-angle vector of a quaternion (wxyz), angle in [0, π].
pub fn axis_angle_from_quat(q: [f64; 4]) -> [f64; 3] {
    let q = if q[0] < 0.0 { q.map(|x| -x) } else { q };
    let s = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if s < 1e-12 {
        return [2.0 * q[1], 2.0 * q[2], 2.0 * q[3]];
    }
    let angle = 2.0 * s.atan2(q[0]);
    [angle * q[1] / s, angle * q[2] / s, angle * q[3] / s]
}

/// Unit quaternion.
pub fn normalise(q: [f64; 4]) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    q.map(|x| x / n)
}

/// Conjugate (the inverse of a unit quaternion).
pub fn conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Rotation matrix of a unit quaternion (wxyz).
pub fn matrix_from_quat(q: [f64; 4]) -> Mat3 {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Unit quaternion (wxyz, w ≥ 0) of a rotation matrix (Shepperd's method).
pub fn quat_from_matrix(m: &Mat3) -> [f64; 4] {
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = 2.0 * (1.0 + tr).sqrt();
        [
            0.25 * s,
            (m[2][1] - m[1][2]) / s,
            (m[0][2] - m[2][0]) / s,
            (m[1][0] - m[0][1]) / s,
        ]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = 2.0 * (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt();
        [
            (m[2][1] - m[1][2]) / s,
            0.25 * s,
            (m[0][1] + m[1][0]) / s,
            (m[0][2] + m[2][0]) / s,
        ]
    } else if m[1][1] > m[2][2] {
        let s = 2.0 * (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt();
        [
            (m[0][2] - m[2][0]) / s,
            (m[0][1] + m[1][0]) / s,
            0.25 * s,
            (m[1][2] + m[2][1]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt();
        [
            (m[1][0] - m[0][1]) / s,
            (m[0][2] + m[2][0]) / s,
            (m[1][2] + m[2][1]) / s,
            0.25 * s,
        ]
    };
    let q = normalise(q);
    if q[0] < 0.0 { q.map(|x| -x) } else { q }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit(v: [f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n > 1e-9 && n.is_finite()).then(|| v.map(|x| x / n))
}

/// The frame (quaternion wxyz) whose +y axis points along `left` and whose +z axis is `up`
/// made orthogonal to it, +x = y × z (forward): how a body frame follows from landmarks (hip to
/// hip or shoulder to shoulder, and pelvis to chest). `None` when the vectors are degenerate.
pub fn frame_from_left_up(left: [f64; 3], up: [f64; 3]) -> Option<[f64; 4]> {
    let y = unit(left)?;
    let d = up[0] * y[0] + up[1] * y[1] + up[2] * y[2];
    let z = unit(sub(up, y.map(|c| c * d)))?;
    let x = cross(y, z);
    let m = [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]];
    Some(quat_from_matrix(&m))
}

/// Rotation about world z by `yaw_rad` (wxyz).
pub fn quat_from_yaw(yaw_rad: f64) -> [f64; 4] {
    [(0.5 * yaw_rad).cos(), 0.0, 0.0, (0.5 * yaw_rad).sin()]
}

/// Yaw (rotation about world z) of a frame: the heading of its +x axis, rad.
pub fn yaw_of(q: [f64; 4]) -> f64 {
    let m = matrix_from_quat(q);
    m[1][0].atan2(m[0][0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smpl::{axis_angle_to_matrix, mat_vec};
    use proptest::prelude::*;

    fn aa() -> impl Strategy<Value = [f64; 3]> {
        proptest::array::uniform3(-1.8f64..1.8)
    }

    proptest! {
        #[test]
        fn quaternion_and_rodrigues_agree(a in aa(), v in proptest::array::uniform3(-2.0f64..2.0)) {
            let q = quat_from_axis_angle(a);
            let by_quat = g1_model::contract::rotate(&q, &v);
            let by_matrix = mat_vec(&matrix_from_quat(q), &v);
            let by_rodrigues = mat_vec(&axis_angle_to_matrix(a), &v);
            for k in 0..3 {
                prop_assert!((by_quat[k] - by_rodrigues[k]).abs() < 1e-12);
                prop_assert!((by_matrix[k] - by_rodrigues[k]).abs() < 1e-12);
            }
        }

        #[test]
        fn conversions_round_trip(a in aa()) {
            prop_assume!((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt() < 3.1);
            let back = axis_angle_from_quat(quat_from_axis_angle(a));
            for k in 0..3 {
                prop_assert!((back[k] - a[k]).abs() < 1e-9);
            }
            let q = quat_from_axis_angle(a);
            let q = if q[0] < 0.0 { q.map(|x| -x) } else { q };
            let q2 = quat_from_matrix(&axis_angle_to_matrix(a));
            for k in 0..4 {
                prop_assert!((q[k] - q2[k]).abs() < 1e-9);
            }
        }

        #[test]
        fn landmark_frames_have_the_asked_axes(a in aa()) {
            // Rotate a reference frame and recover it from its own y and z axes.
            let q = quat_from_axis_angle(a);
            let q = if q[0] < 0.0 { q.map(|x| -x) } else { q };
            let y = g1_model::contract::rotate(&q, &[0.0, 1.0, 0.0]);
            let z = g1_model::contract::rotate(&q, &[0.0, 0.0, 1.0]);
            let got = frame_from_left_up(y, [z[0] + 0.3 * y[0], z[1] + 0.3 * y[1], z[2] + 0.3 * y[2]]).unwrap();
            for k in 0..4 {
                prop_assert!((got[k] - q[k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn yaw_and_degenerate_frames() {
        let q = frame_from_left_up([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]).unwrap();
        assert!((yaw_of(q) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let q = quat_from_yaw(-0.7);
        assert!((yaw_of(q) + 0.7).abs() < 1e-12);
        assert!(frame_from_left_up([0.0, 0.0, 1.0], [0.0, 0.0, 2.0]).is_none());
        assert!(frame_from_left_up([0.0; 3], [0.0, 0.0, 1.0]).is_none());
    }
}
