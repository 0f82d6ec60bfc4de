//! Human forward kinematics on the neutral SMPL skeleton (24 joints; SMPL-X shares joints 0–21).
//!
//! The skeleton table holds facts only — names, parents and the neutral body's rest offsets at
//! betas = 0, in metres, in the template frame (+Y up, +X the subject's left, +Z forward) — no
//! licensed model file. Poses are per-joint axis-angle rotations (SMPL's `global_orient` for the
//! pelvis and `body_pose` for joints 1–21; the hands, 22–23, follow the wrists rigidly), plus
//! the pelvis translation. [`y_up_to_z_up`] turns GVHMR's Y-up world into tracc's Z-up one, and
//! [`ground_offset`] re-grounds a motion from its feet (GVHMR's translation refers to the SMPL-X
//! pelvis, so a neutral SMPL skeleton does not put the soles at 0).

/// Number of SMPL joints.
pub const NUM_JOINTS: usize = 24;

/// Joint names, SMPL order.
pub const NAMES: [&str; NUM_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
];

/// Parent of each joint (`-1`: the root).
pub const PARENTS: [i8; NUM_JOINTS] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
];

/// Rest offset of each joint from its parent (the pelvis: its absolute rest position), m,
/// template frame, neutral body, betas = 0.
pub const REST_OFFSETS_M: [[f64; 3]; NUM_JOINTS] = [
    [-0.0018, -0.2233, 0.0282],
    [0.0695, -0.0914, -0.0068],
    [-0.0677, -0.0905, -0.0043],
    [-0.0025, 0.1090, -0.0267],
    [0.0343, -0.3752, -0.0045],
    [-0.0383, -0.3826, -0.0089],
    [0.0055, 0.1352, 0.0011],
    [-0.0136, -0.3980, -0.0437],
    [0.0158, -0.3984, -0.0423],
    [0.0015, 0.0529, 0.0254],
    [0.0264, -0.0558, 0.1193],
    [-0.0254, -0.0481, 0.1233],
    [-0.0028, 0.2139, -0.0429],
    [0.0788, 0.1217, -0.0341],
    [-0.0818, 0.1188, -0.0386],
    [0.0052, 0.0650, 0.0513],
    [0.0910, 0.0305, -0.0089],
    [-0.0960, 0.0326, -0.0091],
    [0.2596, -0.0128, -0.0275],
    [-0.2537, -0.0133, -0.0214],
    [0.2492, 0.0090, -0.0012],
    [-0.2553, 0.0078, -0.0056],
    [0.0840, -0.0082, -0.0149],
    [-0.0846, -0.0061, -0.0103],
];

/// A row-major 3×3 rotation.
pub type Mat3 = [[f64; 3]; 3];

/// Rodrigues' formula: the rotation of `|aa|` rad about `aa / |aa|`.
pub fn axis_angle_to_matrix(aa: [f64; 3]) -> Mat3 {
    let theta = (aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2]).sqrt();
    if theta < 1e-12 {
        // First order: I + [aa]×.
        return [
            [1.0, -aa[2], aa[1]],
            [aa[2], 1.0, -aa[0]],
            [-aa[1], aa[0], 1.0],
        ];
    }
    let [x, y, z] = [aa[0] / theta, aa[1] / theta, aa[2] / theta];
    let (s, c) = theta.sin_cos();
    let t = 1.0 - c;
    [
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ]
}

/// Matrix product.
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    core::array::from_fn(|i| core::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// Matrix × vector.
pub fn mat_vec(a: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    core::array::from_fn(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

/// World joint positions of one frame: `rotations_aa[j]` is joint `j`'s axis-angle rotation
/// relative to its parent (joints 22–23 may be zero), `transl_m` the pelvis translation. Frame:
/// the template's (Y-up for GVHMR).
pub fn forward(
    rotations_aa: &[[f64; 3]; NUM_JOINTS],
    transl_m: [f64; 3],
) -> [[f64; 3]; NUM_JOINTS] {
    let mut rot = [[[0.0; 3]; 3]; NUM_JOINTS];
    let mut pos = [[0.0; 3]; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let local = axis_angle_to_matrix(rotations_aa[j]);
        match usize::try_from(PARENTS[j]) {
            Err(_) => {
                rot[j] = local;
                pos[j] = [
                    REST_OFFSETS_M[j][0] + transl_m[0],
                    REST_OFFSETS_M[j][1] + transl_m[1],
                    REST_OFFSETS_M[j][2] + transl_m[2],
                ];
            }
            Ok(p) => {
                rot[j] = mat_mul(&rot[p], &local);
                let o = mat_vec(&rot[p], &REST_OFFSETS_M[j]);
                pos[j] = [pos[p][0] + o[0], pos[p][1] + o[1], pos[p][2] + o[2]];
            }
        }
    }
    pos
}

/// GVHMR's Y-up world to tracc's Z-up: (x, y, z) → (x, −z, y).
pub fn y_up_to_z_up(p: [f64; 3]) -> [f64; 3] {
    [p[0], -p[2], p[1]]
}

/// Height to subtract so the motion stands on z = 0 (Z-up joint positions): a low percentile
/// (5th) of the lowest foot joint (ankles and toes) over the clip, robust to the few frames
/// where a reconstruction sinks a foot through the floor.
pub fn ground_offset(frames_z_up: &[[[f64; 3]; NUM_JOINTS]]) -> Option<f64> {
    floor_percentile(frames_z_up.iter().map(|f| {
        [7, 8, 10, 11]
            .iter()
            .map(|&j| f[j][2])
            .fold(f64::INFINITY, f64::min)
    }))
}

/// The 5th percentile of per-frame lowest-foot heights (non-finite ones skipped): the floor
/// height both groundings use.
pub(crate) fn floor_percentile(lowest_foot_z: impl Iterator<Item = f64>) -> Option<f64> {
    let mut lows: Vec<f64> = lowest_foot_z.filter(|z| z.is_finite()).collect();
    if lows.is_empty() {
        return None;
    }
    lows.sort_by(f64::total_cmp);
    Some(lows[(lows.len() - 1) * 5 / 100])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn rest_pose_puts_feet_below_the_pelvis_and_left_at_plus_x() {
        let p = forward(&[[0.0; 3]; NUM_JOINTS], [0.0; 3]);
        assert!(
            p[10][1] < p[0][1] - 0.8,
            "toes about 0.9 m below the pelvis"
        );
        assert!(p[20][0] > 0.5 && p[21][0] < -0.5, "left wrist at +x");
        // Bone lengths are preserved whatever the pose.
        let q = forward(&[[0.3, -0.2, 0.1]; NUM_JOINTS], [1.0, 2.0, 3.0]);
        for j in 1..NUM_JOINTS {
            let par = PARENTS[j] as usize;
            let len = |x: &[[f64; 3]; NUM_JOINTS]| {
                ((x[j][0] - x[par][0]).powi(2)
                    + (x[j][1] - x[par][1]).powi(2)
                    + (x[j][2] - x[par][2]).powi(2))
                .sqrt()
            };
            assert!((len(&p) - len(&q)).abs() < 1e-12, "{}", NAMES[j]);
        }
    }

    #[test]
    fn z_up_conversion_and_grounding() {
        assert_eq!(y_up_to_z_up([1.0, 2.0, 3.0]), [1.0, -3.0, 2.0]);
        let rest: Vec<_> = (0..20)
            .map(|_| forward(&[[0.0; 3]; NUM_JOINTS], [0.0, 1.0, 0.0]).map(y_up_to_z_up))
            .collect();
        let g = ground_offset(&rest).unwrap();
        let toe = rest[0][10][2]
            .min(rest[0][7][2])
            .min(rest[0][8][2])
            .min(rest[0][11][2]);
        assert_eq!(g, toe);
        assert_eq!(ground_offset(&[]), None);
    }

    /// Independent formula: the rotation of quaternion (cos θ/2, sin θ/2 · n) applied to v.
    fn rotate_by_quaternion(aa: [f64; 3], v: [f64; 3]) -> [f64; 3] {
        let theta = (aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2]).sqrt();
        let n = [aa[0] / theta, aa[1] / theta, aa[2] / theta];
        let (s, w) = ((theta / 2.0).sin(), (theta / 2.0).cos());
        g1_model::contract::rotate(&[w, s * n[0], s * n[1], s * n[2]], &v)
    }

    proptest! {
        #[test]
        fn rodrigues_matches_the_quaternion_rotation(ax in -3.0f64..3.0, ay in -3.0f64..3.0, az in -3.0f64..3.0, v in proptest::array::uniform3(-2.0f64..2.0)) {
            prop_assume!(ax * ax + ay * ay + az * az > 1e-6);
            let m = axis_angle_to_matrix([ax, ay, az]);
            let a = mat_vec(&m, &v);
            let b = rotate_by_quaternion([ax, ay, az], v);
            for k in 0..3 {
                prop_assert!((a[k] - b[k]).abs() < 1e-12);
            }
            // Orthonormal with determinant 1.
            let mt: Mat3 = core::array::from_fn(|i| core::array::from_fn(|j| m[j][i]));
            let i3 = mat_mul(&m, &mt);
            for (i, row) in i3.iter().enumerate() {
                for (j, x) in row.iter().enumerate() {
                    prop_assert!((x - f64::from(u8::from(i == j))).abs() < 1e-12);
                }
            }
        }
    }
}
