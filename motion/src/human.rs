//! Human keypoints: the common form every human-motion reader ends in and the retargeter starts
//! from. Per frame, the world positions of 18 landmarks ([`Keypoint`]) in tracc's world frame
//! (**Z-up**, metres), grounded so the feet stand on z = 0.
//!
//! SMPL-parameter motions ([`HumanMotion`], from GVHMR `.pt` or AMASS `.npz`) get there by the
//! neutral-skeleton forward kinematics of [`crate::smpl`]; BVH files by their own skeleton.

use crate::smpl;
use crate::{MotionError, format_error};

/// Number of keypoints.
pub const NUM_KEYPOINTS: usize = 18;

/// A human landmark. Left/right are the subject's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Keypoint {
    /// Pelvis (root).
    Pelvis = 0,
    /// Left hip joint.
    LeftHip,
    /// Right hip joint.
    RightHip,
    /// Left knee.
    LeftKnee,
    /// Right knee.
    RightKnee,
    /// Left ankle.
    LeftAnkle,
    /// Right ankle.
    RightAnkle,
    /// Left toe (ball of the foot: SMPL `left_foot`, a BVH foot end site or toe joint).
    LeftToe,
    /// Right toe.
    RightToe,
    /// Upper chest (SMPL `spine3`, the top spine joint of a BVH skeleton).
    Chest,
    /// Neck base.
    Neck,
    /// Head.
    Head,
    /// Left shoulder (gleno-humeral joint).
    LeftShoulder,
    /// Right shoulder.
    RightShoulder,
    /// Left elbow.
    LeftElbow,
    /// Right elbow.
    RightElbow,
    /// Left wrist.
    LeftWrist,
    /// Right wrist.
    RightWrist,
}

impl Keypoint {
    /// All keypoints, index order.
    pub const ALL: [Keypoint; NUM_KEYPOINTS] = [
        Keypoint::Pelvis,
        Keypoint::LeftHip,
        Keypoint::RightHip,
        Keypoint::LeftKnee,
        Keypoint::RightKnee,
        Keypoint::LeftAnkle,
        Keypoint::RightAnkle,
        Keypoint::LeftToe,
        Keypoint::RightToe,
        Keypoint::Chest,
        Keypoint::Neck,
        Keypoint::Head,
        Keypoint::LeftShoulder,
        Keypoint::RightShoulder,
        Keypoint::LeftElbow,
        Keypoint::RightElbow,
        Keypoint::LeftWrist,
        Keypoint::RightWrist,
    ];

    /// Index into a keypoint frame.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The keypoint it hangs from in the landmark tree (`None`: the pelvis). Shoulders hang
    /// from the chest (the collar is skipped).
    pub const fn parent(self) -> Option<Keypoint> {
        use Keypoint::*;
        match self {
            Pelvis => None,
            LeftHip | RightHip | Chest => Some(Pelvis),
            LeftKnee => Some(LeftHip),
            RightKnee => Some(RightHip),
            LeftAnkle => Some(LeftKnee),
            RightAnkle => Some(RightKnee),
            LeftToe => Some(LeftAnkle),
            RightToe => Some(RightAnkle),
            Neck | LeftShoulder | RightShoulder => Some(Chest),
            Head => Some(Neck),
            LeftElbow => Some(LeftShoulder),
            RightElbow => Some(RightShoulder),
            LeftWrist => Some(LeftElbow),
            RightWrist => Some(RightElbow),
        }
    }

    /// Snake-case name.
    pub const fn name(self) -> &'static str {
        use Keypoint::*;
        match self {
            Pelvis => "pelvis",
            LeftHip => "left_hip",
            RightHip => "right_hip",
            LeftKnee => "left_knee",
            RightKnee => "right_knee",
            LeftAnkle => "left_ankle",
            RightAnkle => "right_ankle",
            LeftToe => "left_toe",
            RightToe => "right_toe",
            Chest => "chest",
            Neck => "neck",
            Head => "head",
            LeftShoulder => "left_shoulder",
            RightShoulder => "right_shoulder",
            LeftElbow => "left_elbow",
            RightElbow => "right_elbow",
            LeftWrist => "left_wrist",
            RightWrist => "right_wrist",
        }
    }
}

/// One frame: keypoint positions in the world (Z-up), m, [`Keypoint`] index order.
pub type KeypointFrame = [[f64; 3]; NUM_KEYPOINTS];

/// A human motion as keypoints.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanKeypoints {
    /// Frame rate, frames/s.
    pub fps: f64,
    /// Where it came from.
    pub source: String,
    /// Per frame, world positions (Z-up, grounded), m.
    pub frames: Vec<KeypointFrame>,
}

/// A human motion in SMPL parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanMotion {
    /// Frame rate, frames/s.
    pub fps: f64,
    /// Shape coefficients (as many as the file has).
    pub betas: Vec<f64>,
    /// Per frame, each joint's axis-angle rotation relative to its parent (joint 0: the
    /// pelvis's global orientation), rad. Joints the file lacks are zero.
    pub rotations_aa: Vec<[[f64; 3]; smpl::NUM_JOINTS]>,
    /// Per frame, the pelvis translation, m (the file's world frame).
    pub transl_m: Vec<[f64; 3]>,
    /// Whether the file's world is Y-up (GVHMR `.pt`) rather than Z-up (AMASS `.npz`).
    pub y_up: bool,
}

/// SMPL joint of each keypoint.
pub const SMPL_JOINT_OF_KEYPOINT: [usize; NUM_KEYPOINTS] = [
    0, 1, 2, 4, 5, 7, 8, 10, 11, 9, 12, 15, 16, 17, 18, 19, 20, 21,
];

impl HumanMotion {
    /// Estimated standing height from the first shape coefficient, m (the usual SMPL rule of
    /// thumb 1.66 + 0.1·β₀; the neutral skeleton table itself is not reshaped).
    pub fn estimated_height_m(&self) -> f64 {
        1.66 + 0.1 * self.betas.first().copied().unwrap_or(0.0)
    }

    /// Forward kinematics, Y-up → Z-up if needed, then grounding from the feet
    /// ([`smpl::ground_offset`]). Returns the keypoints and the ground offset removed, m.
    pub fn to_keypoints(&self, source: &str) -> Result<(HumanKeypoints, f64), MotionError> {
        if self.rotations_aa.len() != self.transl_m.len() || self.rotations_aa.is_empty() {
            return Err(format_error(
                source,
                "frames",
                format!(
                    "{} rotation frames and {} translation frames",
                    self.rotations_aa.len(),
                    self.transl_m.len()
                ),
            ));
        }
        let joints: Vec<[[f64; 3]; smpl::NUM_JOINTS]> = self
            .rotations_aa
            .iter()
            .zip(&self.transl_m)
            .map(|(r, t)| {
                let p = smpl::forward(r, *t);
                if self.y_up {
                    p.map(smpl::y_up_to_z_up)
                } else {
                    p
                }
            })
            .collect();
        let ground = smpl::ground_offset(&joints)
            .ok_or_else(|| format_error(source, "feet", "no finite foot position"))?;
        let frames = joints
            .iter()
            .map(|j| {
                core::array::from_fn(|k| {
                    let p = j[SMPL_JOINT_OF_KEYPOINT[k]];
                    [p[0], p[1], p[2] - ground]
                })
            })
            .collect();
        Ok((
            HumanKeypoints {
                fps: self.fps,
                source: source.into(),
                frames,
            },
            ground,
        ))
    }
}

/// Lowest foot keypoint (ankles, toes) of a frame, m.
pub fn lowest_foot_z(f: &KeypointFrame) -> f64 {
    FOOT_KEYPOINTS
        .iter()
        .map(|k| f[k.index()][2])
        .fold(f64::INFINITY, f64::min)
}

/// Subtract a robust ground height (5th percentile of the lowest foot keypoint over the clip)
/// so the feet stand on z = 0; returns the offset removed, m.
pub fn reground(frames: &mut [KeypointFrame]) -> Option<f64> {
    let g = smpl::floor_percentile(frames.iter().map(lowest_foot_z))?;
    for f in frames.iter_mut() {
        for p in f.iter_mut() {
            p[2] -= g;
        }
    }
    Some(g)
}

/// Feet within this height of a window's lowest foot count as standing, m.
const STANCE_BAND_M: f64 = 0.05;

/// The foot keypoints the floor is found from.
pub const FOOT_KEYPOINTS: [Keypoint; 4] = [
    Keypoint::LeftAnkle,
    Keypoint::RightAnkle,
    Keypoint::LeftToe,
    Keypoint::RightToe,
];

/// Remove a slow drift of the floor height, as monocular reconstructions accumulate (GVHMR's
/// translation creeps up or down over a clip): per frame, the 10th percentile of the lowest foot
/// keypoint within ±`window_s`, smoothed over the same scale, is taken as that frame's floor
/// and subtracted. Jumps shorter than the window keep their flight. The floor is flat (z = 0);
/// [`remove_floor_drift_above`] measures the feet above a scene's surfaces instead (a box, a
/// log), so that people who really stand on raised objects keep standing on them.
/// Returns the largest correction, m.
pub fn remove_floor_drift(frames: &mut [KeypointFrame], fps: f64, window_s: f64) -> f64 {
    remove_floor_drift_above(frames, fps, window_s, |_, _| 0.0)
}

/// [`remove_floor_drift`] with the foot heights measured above the support under each foot:
/// `support_m(frame, keypoint)` is the height of the surface under that foot keypoint in that
/// frame, in the frames' own height units, m (the retargeter maps each keypoint to where it
/// lands in the scene, [`crate::retarget::remove_floor_drift_in_scene`]). The drift of a frame
/// is then `foot height − support height` of its lowest foot, so a foot on a box top is at
/// drift 0, not 0.3 m up; with a support of 0 everywhere this is bit for bit the flat version.
/// Returns the largest correction, m.
pub fn remove_floor_drift_above(
    frames: &mut [KeypointFrame],
    fps: f64,
    window_s: f64,
    support_m: impl Fn(usize, Keypoint) -> f64,
) -> f64 {
    let floor = floor_drift_above(frames, fps, window_s, support_m);
    let mut worst = 0.0f64;
    for (f, g) in frames.iter_mut().zip(&floor) {
        worst = worst.max(g.abs());
        for p in f.iter_mut() {
            p[2] -= g;
        }
    }
    worst
}

/// The per-frame floor offset [`remove_floor_drift_above`] subtracts, m (empty for no frames,
/// zeros for a bad frame rate or window).
pub fn floor_drift_above(
    frames: &[KeypointFrame],
    fps: f64,
    window_s: f64,
    support_m: impl Fn(usize, Keypoint) -> f64,
) -> Vec<f64> {
    let n = frames.len();
    if n == 0 || !(fps > 0.0 && window_s > 0.0) {
        return vec![0.0; n];
    }
    let w = ((window_s * fps).round() as usize).max(1);
    let lows: Vec<f64> = frames
        .iter()
        .enumerate()
        .map(|(k, f)| {
            FOOT_KEYPOINTS
                .iter()
                .map(|kp| f[kp.index()][2] - support_m(k, *kp))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    // Per window, the feet that are near the window's lowest are on the floor: their median
    // is the floor (unbiased on a steady drift; flight phases are left out).
    let raw: Vec<f64> = (0..n)
        .map(|k| {
            let window = &lows[k.saturating_sub(w)..(k + w + 1).min(n)];
            let lowest = window.iter().copied().fold(f64::INFINITY, f64::min);
            let mut v: Vec<f64> = window
                .iter()
                .copied()
                .filter(|z| z.is_finite() && *z < lowest + STANCE_BAND_M)
                .collect();
            if v.is_empty() {
                return 0.0;
            }
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        })
        .collect();
    let sigma = w as f64 / 2.0;
    (0..n)
        .map(|k| {
            let (mut acc, mut total) = (0.0, 0.0);
            for (i, g) in raw
                .iter()
                .enumerate()
                .take((k + w + 1).min(n))
                .skip(k.saturating_sub(w))
            {
                let d = i as f64 - k as f64;
                let wt = (-0.5 * (d / sigma).powi(2)).exp();
                acc += wt * g;
                total += wt;
            }
            acc / total
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_landmark_tree_is_rooted_and_parents_come_first() {
        for k in Keypoint::ALL {
            assert_eq!(Keypoint::ALL[k.index()], k);
            if let Some(p) = k.parent() {
                assert!(p.index() < k.index(), "{}", k.name());
            }
        }
        assert_eq!(
            Keypoint::ALL
                .iter()
                .filter(|k| k.parent().is_none())
                .count(),
            1
        );
    }

    #[test]
    fn a_drifting_floor_is_levelled_and_a_short_jump_kept() {
        // Feet on a floor that creeps up 0.12 m over 10 s (the real GVHMR clip drifts by
        // 0.13 m), with a 0.3 s jump of 0.25 m at 5 s.
        let mut frames: Vec<KeypointFrame> = (0..300)
            .map(|k| {
                let drift = 0.12 * k as f64 / 300.0;
                let jump = if (150..159).contains(&k) { 0.25 } else { 0.0 };
                let mut f = [[0.0, 0.0, 1.0 + drift + jump]; NUM_KEYPOINTS];
                for kp in [Keypoint::LeftToe, Keypoint::RightToe] {
                    f[kp.index()][2] = drift + jump;
                }
                f
            })
            .collect();
        let worst = remove_floor_drift(&mut frames, 30.0, 1.0);
        assert!(worst > 0.1, "{worst}");
        for (k, f) in frames.iter().enumerate() {
            let z = lowest_foot_z(f);
            if (150..159).contains(&k) {
                assert!((z - 0.25).abs() < 0.01, "frame {k}: flight kept, {z}");
            } else {
                assert!(z.abs() < 0.01, "frame {k}: on the floor, {z}");
            }
        }
    }

    #[test]
    fn rest_smpl_stands_on_the_floor_facing_minus_y_after_z_up() {
        let m = HumanMotion {
            fps: 30.0,
            betas: vec![0.0; 10],
            rotations_aa: vec![[[0.0; 3]; smpl::NUM_JOINTS]; 5],
            transl_m: vec![[0.0, 1.0, 0.0]; 5],
            y_up: true,
        };
        let (k, _) = m.to_keypoints("rest").unwrap();
        let f = &k.frames[0];
        assert!(lowest_foot_z(f).abs() < 1e-12);
        assert!(f[Keypoint::Head.index()][2] > 1.3);
        // Left is +x; the toes point forward, which is −y in the Z-up world.
        assert!(f[Keypoint::LeftHip.index()][0] > f[Keypoint::RightHip.index()][0]);
        assert!(f[Keypoint::LeftToe.index()][1] < f[Keypoint::LeftAnkle.index()][1]);
    }
}
