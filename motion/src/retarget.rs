//! Human keypoints → G1 reference motion.
//!
//! The pipeline follows GMR (Araujo et al., "Retargeting Matters: General Motion Retargeting for
//! Humanoid Motion Tracking", 2025): the human is scaled to the robot, then each frame is solved
//! by differential IK warm-started from the previous frame in two stages (pelvis and feet first,
//! then every mapped body), with joint-range and joint-speed limits. Where tracc differs:
//!
//! - Scale factors are **measured**, per chain (legs, torso, arms), as the ratio of the G1's
//!   segment lengths to the median segment lengths of this human in this clip, and applied bone
//!   by bone down the landmark tree (so bone directions are kept), instead of a fixed table
//!   times height / 1.8 m. This works unchanged for BVH skeletons of any size or unit.
//! - Body orientations come from landmarks (hip-to-hip and pelvis-to-chest for the pelvis,
//!   shoulder-to-shoulder and pelvis-to-neck for the torso, ankle-to-toe for the feet), so every
//!   input format — SMPL parameters or a BVH skeleton — is retargeted the same way.
//! - Feet are contact-aware: contacts are labelled on the (smoothed, scaled) human, and during a
//!   contact the toe point is pinned to one floor position (no sliding) with the sole flat on the
//!   floor; after IK a frame whose sole would still go below the floor is lifted (no
//!   penetration).
//! - The solver is tracc's own damped Gauss–Newton ([`crate::ik`]) with a proximal term towards
//!   the previous frame, and the human keypoints are Gaussian-smoothed in time before IK.

use g1_model::{JOINTS, NUM_JOINTS, body_index, pose};

use crate::human::{HumanKeypoints, Keypoint, KeypointFrame, NUM_KEYPOINTS};
use crate::ik::{self, Config, Target};
use crate::rotation::{frame_from_left_up, matrix_from_quat, quat_from_yaw, yaw_of};
use crate::{ContactRule, MotionError, Pose, Reference, format_error};

/// Points on each G1 foot's sole (ankle-roll frame), m: the corners of the collision capsules at
/// the sole plane ([`g1_model::SOLE_Z_IN_ANKLE_ROLL_M`]).
pub const SOLE_POINTS_IN_FOOT_M: [[f64; 3]; 6] = [
    [-0.054, 0.0, g1_model::SOLE_Z_IN_ANKLE_ROLL_M],
    [0.132, 0.0, g1_model::SOLE_Z_IN_ANKLE_ROLL_M],
    [-0.044, 0.018, g1_model::SOLE_Z_IN_ANKLE_ROLL_M],
    [-0.044, -0.018, g1_model::SOLE_Z_IN_ANKLE_ROLL_M],
    [0.123, 0.018, g1_model::SOLE_Z_IN_ANKLE_ROLL_M],
    [0.123, -0.018, g1_model::SOLE_Z_IN_ANKLE_ROLL_M],
];

/// The toe point the human toe maps to: 0.1 m forward of the ankle-roll origin, on the sole.
pub const TOE_POINT_IN_FOOT_M: [f64; 3] = [0.1, 0.0, g1_model::SOLE_Z_IN_ANKLE_ROLL_M];

/// Height of [`TOE_POINT_IN_FOOT_M`] above the floor at which a foot pitched by `pitch_rad`
/// (positive: toe down) touches the floor with its lowest sole point, m.
pub fn toe_height_for_pitch(pitch_rad: f64) -> f64 {
    let s = pitch_rad.sin();
    SOLE_POINTS_IN_FOOT_M
        .iter()
        .map(|p| (p[0] - TOE_POINT_IN_FOOT_M[0]) * s)
        .fold(0.0, f64::max)
}

/// A human keypoint mapped to a point on a G1 body, with its position weight in stage 1 (pelvis
/// and feet) and stage 2 (all).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyMap {
    /// The human landmark.
    pub keypoint: Keypoint,
    /// The G1 body.
    pub body: &'static str,
    /// The point on the body, m, body frame.
    pub point_in_body_m: [f64; 3],
    /// Position weight in stage 1 (0: not used).
    pub weight_stage1: f64,
    /// Position weight in stage 2.
    pub weight_stage2: f64,
}

/// The position mapping (the published practice, see the module docs).
pub const BODY_MAP: [BodyMap; 13] = {
    const fn m(k: Keypoint, body: &'static str, w1: f64, w2: f64) -> BodyMap {
        BodyMap {
            keypoint: k,
            body,
            point_in_body_m: [0.0; 3],
            weight_stage1: w1,
            weight_stage2: w2,
        }
    }
    let mut left_toe = m(Keypoint::LeftToe, "left_ankle_roll_link", 10.0, 10.0);
    left_toe.point_in_body_m = TOE_POINT_IN_FOOT_M;
    let mut right_toe = m(Keypoint::RightToe, "right_ankle_roll_link", 10.0, 10.0);
    right_toe.point_in_body_m = TOE_POINT_IN_FOOT_M;
    [
        m(Keypoint::Pelvis, "pelvis", 5.0, 2.0),
        m(Keypoint::LeftHip, "left_hip_pitch_link", 0.0, 0.3),
        m(Keypoint::RightHip, "right_hip_pitch_link", 0.0, 0.3),
        m(Keypoint::LeftKnee, "left_knee_link", 0.0, 1.0),
        m(Keypoint::RightKnee, "right_knee_link", 0.0, 1.0),
        left_toe,
        right_toe,
        m(Keypoint::LeftShoulder, "left_shoulder_roll_link", 0.0, 0.5),
        m(
            Keypoint::RightShoulder,
            "right_shoulder_roll_link",
            0.0,
            0.5,
        ),
        m(Keypoint::LeftElbow, "left_elbow_link", 0.0, 1.0),
        m(Keypoint::RightElbow, "right_elbow_link", 0.0, 1.0),
        m(Keypoint::LeftWrist, "left_wrist_yaw_link", 0.0, 1.0),
        m(Keypoint::RightWrist, "right_wrist_yaw_link", 0.0, 1.0),
    ]
};

/// Foot-contact labelling on the scaled human.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanContactRule {
    /// The toe keypoint is below this height, m.
    pub toe_height_m: f64,
    /// … and moves slower than this horizontally, m/s.
    pub toe_speed_m_s: f64,
    /// Contacts and gaps shorter than this many frames are removed / filled.
    pub min_frames: usize,
    /// A contact ends when the toe has moved this far from where it landed, m.
    pub max_drift_m: f64,
}

impl Default for HumanContactRule {
    fn default() -> Self {
        HumanContactRule {
            toe_height_m: 0.06,
            toe_speed_m_s: 0.25,
            min_frames: 3,
            max_drift_m: 0.04,
        }
    }
}

/// Retargeting settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// IK solver settings per frame.
    pub ik: ik::Settings,
    /// Iterations for the first frame (solved from the default standing pose).
    pub first_frame_iterations: usize,
    /// Standard deviation of the Gaussian time smoothing of the keypoints, frames (0: none).
    pub smoothing_sigma_frames: f64,
    /// Contact labelling.
    pub contact: HumanContactRule,
    /// Orientation weights: pelvis, torso, foot in flight, foot in contact.
    pub orientation_weights: [f64; 4],
    /// Weight of the one-sided floor penalty on each sole point (m⁻²).
    pub floor_weight: f64,
    /// Frames over which a foot target eases into and out of its pinned contact point.
    pub contact_blend_frames: usize,
    /// Half-width of the taper of the no-penetration lift, frames.
    pub lift_taper_frames: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            ik: ik::Settings {
                iterations: 12,
                ..ik::Settings::default()
            },
            first_frame_iterations: 100,
            smoothing_sigma_frames: 1.0,
            contact: HumanContactRule::default(),
            orientation_weights: [0.5, 0.5, 0.5, 3.0],
            floor_weight: 100.0,
            contact_blend_frames: 4,
            lift_taper_frames: 6,
        }
    }
}

/// Per-chain scale factors, robot length / human length.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ChainScales {
    /// Legs (hip–knee–ankle), also the root trajectory.
    pub legs: f64,
    /// Torso (pelvis to shoulder midpoint), head and hips.
    pub torso: f64,
    /// Arms (shoulder–elbow–wrist).
    pub arms: f64,
    /// The human's leg, torso and arm lengths measured in the clip, m.
    pub human_lengths_m: [f64; 3],
}

/// Where a retargeted motion was placed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Placement {
    /// Rotation about world z applied to the human motion, rad.
    pub yaw_rad: f64,
    /// Translation applied after the rotation, m.
    pub translation_m: [f64; 3],
}

/// A retargeting result: the reference and what the report and pictures need.
#[derive(Debug, Clone, PartialEq)]
pub struct Retargeted {
    /// The G1 reference (contacts = the human's labels).
    pub reference: Reference,
    /// The human keypoints after placement (not scaled), for pictures.
    pub human: HumanKeypoints,
    /// The scaled, contact-corrected position targets per frame, [`BODY_MAP`] order, m.
    pub targets_m: Vec<[[f64; 3]; BODY_MAP.len()]>,
    /// What the robot reached for each target, m.
    pub achieved_m: Vec<[[f64; 3]; BODY_MAP.len()]>,
    /// Height each frame was lifted by the no-penetration fix, m.
    pub lift_m: Vec<f64>,
    /// The scale factors used.
    pub scales: ChainScales,
    /// The placement applied.
    pub placement: Placement,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn mid(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    scale(add(a, b), 0.5)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Leg, torso and arm lengths of a keypoint frame, m (mean of both sides).
fn chain_lengths(f: &KeypointFrame) -> [f64; 3] {
    use Keypoint::*;
    let d = |a: Keypoint, b: Keypoint| norm(sub(f[a.index()], f[b.index()]));
    let legs = 0.5
        * (d(LeftHip, LeftKnee)
            + d(LeftKnee, LeftAnkle)
            + d(RightHip, RightKnee)
            + d(RightKnee, RightAnkle));
    let torso = norm(sub(
        f[Pelvis.index()],
        mid(f[LeftShoulder.index()], f[RightShoulder.index()]),
    ));
    let arms = 0.5
        * (d(LeftShoulder, LeftElbow)
            + d(LeftElbow, LeftWrist)
            + d(RightShoulder, RightElbow)
            + d(RightElbow, RightWrist));
    [legs, torso, arms]
}

/// The G1's own leg, torso and arm lengths, m, from its zero pose.
pub fn robot_chain_lengths() -> [f64; 3] {
    let c = Config {
        pelvis_in_world_m: [0.0; 3],
        pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        q_rad: [0.0; NUM_JOINTS],
    };
    let frames = c.body_frames();
    let p = |name: &str| body_index(name).map_or([f64::NAN; 3], |i| frames[i].pos_m);
    let d = |a: &str, b: &str| norm(sub(p(a), p(b)));
    let legs = 0.5
        * (d("left_hip_pitch_link", "left_knee_link")
            + d("left_knee_link", "left_ankle_roll_link")
            + d("right_hip_pitch_link", "right_knee_link")
            + d("right_knee_link", "right_ankle_roll_link"));
    let torso = norm(sub(
        p("pelvis"),
        mid(p("left_shoulder_roll_link"), p("right_shoulder_roll_link")),
    ));
    let arms = 0.5
        * (d("left_shoulder_roll_link", "left_elbow_link")
            + d("left_elbow_link", "left_wrist_yaw_link")
            + d("right_shoulder_roll_link", "right_elbow_link")
            + d("right_elbow_link", "right_wrist_yaw_link"));
    [legs, torso, arms]
}

/// Measure the scale factors of a clip.
pub fn chain_scales(human: &HumanKeypoints) -> ChainScales {
    let lengths: Vec<[f64; 3]> = human.frames.iter().map(chain_lengths).collect();
    let h: [f64; 3] = core::array::from_fn(|k| median(lengths.iter().map(|l| l[k]).collect()));
    let r = robot_chain_lengths();
    ChainScales {
        legs: r[0] / h[0],
        torso: r[1] / h[1],
        arms: r[2] / h[2],
        human_lengths_m: h,
    }
}

/// Which chain scale a bone (keypoint ← parent) uses.
fn bone_scale(k: Keypoint, s: &ChainScales) -> f64 {
    use Keypoint::*;
    match k {
        LeftKnee | RightKnee | LeftAnkle | RightAnkle | LeftToe | RightToe => s.legs,
        LeftElbow | RightElbow | LeftWrist | RightWrist => s.arms,
        _ => s.torso,
    }
}

/// Scale a frame bone by bone down the landmark tree; the root is scaled by the leg factor
/// about `origin_xy` horizontally and about the floor vertically.
fn scale_frame(f: &KeypointFrame, s: &ChainScales, origin_xy: [f64; 2]) -> KeypointFrame {
    let mut out = [[0.0; 3]; NUM_KEYPOINTS];
    let p = f[0];
    out[0] = [
        origin_xy[0] + s.legs * (p[0] - origin_xy[0]),
        origin_xy[1] + s.legs * (p[1] - origin_xy[1]),
        s.legs * p[2],
    ];
    // Parents precede children in keypoint order.
    for k in Keypoint::ALL.iter().skip(1) {
        if let Some(parent) = k.parent() {
            let bone = sub(f[k.index()], f[parent.index()]);
            out[k.index()] = add(out[parent.index()], scale(bone, bone_scale(*k, s)));
        }
    }
    out
}

/// Gaussian smoothing in time (edge-normalised), σ in frames.
pub fn smooth(frames: &[KeypointFrame], sigma_frames: f64) -> Vec<KeypointFrame> {
    if sigma_frames <= 0.0 || frames.len() < 3 {
        return frames.to_vec();
    }
    let radius = (3.0 * sigma_frames).ceil() as isize;
    let w: Vec<f64> = (-radius..=radius)
        .map(|d| (-0.5 * (d as f64 / sigma_frames).powi(2)).exp())
        .collect();
    let n = frames.len() as isize;
    (0..n)
        .map(|i| {
            let mut acc = [[0.0; 3]; NUM_KEYPOINTS];
            let mut total = 0.0;
            for (k, d) in (-radius..=radius).enumerate() {
                let j = i + d;
                if (0..n).contains(&j) {
                    total += w[k];
                    for (a, p) in acc.iter_mut().zip(&frames[j as usize]) {
                        for c in 0..3 {
                            a[c] += w[k] * p[c];
                        }
                    }
                }
            }
            acc.map(|a| a.map(|x| x / total))
        })
        .collect()
}

/// Pelvis frame of a keypoint frame (wxyz): left = hip to hip, up = pelvis to chest.
fn pelvis_frame(f: &KeypointFrame) -> Option<[f64; 4]> {
    use Keypoint::*;
    frame_from_left_up(
        sub(f[LeftHip.index()], f[RightHip.index()]),
        sub(f[Chest.index()], f[Pelvis.index()]),
    )
}

/// Torso frame (wxyz): left = shoulder to shoulder, up = pelvis to neck.
fn torso_frame(f: &KeypointFrame) -> Option<[f64; 4]> {
    use Keypoint::*;
    frame_from_left_up(
        sub(f[LeftShoulder.index()], f[RightShoulder.index()]),
        sub(f[Neck.index()], f[Pelvis.index()]),
    )
}

/// Heading (yaw of the pelvis frame) of a clip's first `n` frames, circular mean, rad.
pub fn initial_heading_rad(frames: &[KeypointFrame], n: usize) -> f64 {
    let (mut s, mut c) = (0.0, 0.0);
    for f in frames.iter().take(n.max(1)) {
        if let Some(q) = pelvis_frame(f) {
            let y = yaw_of(q);
            s += y.sin();
            c += y.cos();
        }
    }
    s.atan2(c)
}

/// Apply a planar placement (yaw about z, then translation) to keypoints.
pub fn place(frames: &mut [KeypointFrame], placement: &Placement) {
    let (s, c) = placement.yaw_rad.sin_cos();
    for f in frames.iter_mut() {
        for p in f.iter_mut() {
            let (x, y) = (c * p[0] - s * p[1], s * p[0] + c * p[1]);
            *p = add([x, y, p[2]], placement.translation_m);
        }
    }
}

/// Contact labels of the scaled human, per frame, left and right.
pub fn human_contacts(
    frames: &[KeypointFrame],
    fps: f64,
    rule: &HumanContactRule,
) -> Vec<[bool; 2]> {
    let n = frames.len();
    let mut out = vec![[false; 2]; n];
    for (side, toe) in [(0, Keypoint::LeftToe), (1, Keypoint::RightToe)] {
        let mut c: Vec<bool> = (0..n)
            .map(|k| {
                let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
                let dt = (b - a) as f64 / fps;
                let pa = frames[a][toe.index()];
                let pb = frames[b][toe.index()];
                let speed = if dt > 0.0 {
                    ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt() / dt
                } else {
                    0.0
                };
                frames[k][toe.index()][2] < rule.toe_height_m && speed < rule.toe_speed_m_s
            })
            .collect();
        // Fill short gaps, then drop short contacts.
        for (value, min) in [(false, rule.min_frames), (true, rule.min_frames)] {
            let mut k = 0;
            while k < n {
                if c[k] == value {
                    let start = k;
                    while k < n && c[k] == value {
                        k += 1;
                    }
                    let interior = start > 0 && k < n;
                    if k - start < min && (interior || value) {
                        c[start..k].iter_mut().for_each(|x| *x = !value);
                    }
                } else {
                    k += 1;
                }
            }
        }
        // A planted toe stays within `max_drift_m` of where it landed: past that the human's
        // foot is moving (pivoting, sliding in the reconstruction) and the contact ends.
        let mut k = 0;
        while k < n {
            if c[k] {
                let anchor = frames[k][toe.index()];
                let mut i = k;
                while i < n && c[i] {
                    let p = frames[i][toe.index()];
                    if ((p[0] - anchor[0]).powi(2) + (p[1] - anchor[1]).powi(2)).sqrt()
                        > rule.max_drift_m
                    {
                        while i < n && c[i] {
                            c[i] = false;
                            i += 1;
                        }
                        break;
                    }
                    i += 1;
                }
                k = i;
            } else {
                k += 1;
            }
        }
        for (o, v) in out.iter_mut().zip(c) {
            o[side] = v;
        }
    }
    out
}

/// Segments `[start, end)` where `contacts[side]` holds.
fn segments(contacts: &[[bool; 2]], side: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut k = 0;
    while k < contacts.len() {
        if contacts[k][side] {
            let s = k;
            while k < contacts.len() && contacts[k][side] {
                k += 1;
            }
            out.push((s, k));
        } else {
            k += 1;
        }
    }
    out
}

/// Lowest sole point of both feet for a configuration, m.
pub fn lowest_sole_z(c: &Config) -> f64 {
    let frames = c.body_frames();
    ["left_ankle_roll_link", "right_ankle_roll_link"]
        .iter()
        .filter_map(|n| body_index(n))
        .flat_map(|b| {
            let f = frames[b];
            SOLE_POINTS_IN_FOOT_M
                .map(|p| f.pos_m[2] + g1_model::contract::rotate(&f.quat_wxyz, &p)[2])
        })
        .fold(f64::INFINITY, f64::min)
}

/// Foot orientation targets per frame and side (wxyz): +x along ankle → toe, +y (left)
/// perpendicular to the shank and the foot, then turned by the human foot's pitch when planted
/// (its "flat"), so a planted human foot gives a flat G1 sole.
fn foot_orientations(
    frames: &[KeypointFrame],
    contacts: &[[bool; 2]],
) -> Vec<[Option<[f64; 4]>; 2]> {
    let n = frames.len();
    let mut out = vec![[None; 2]; n];
    for (side, knee, ankle, toe) in [
        (
            0,
            Keypoint::LeftKnee,
            Keypoint::LeftAnkle,
            Keypoint::LeftToe,
        ),
        (
            1,
            Keypoint::RightKnee,
            Keypoint::RightAnkle,
            Keypoint::RightToe,
        ),
    ] {
        let foot = |f: &KeypointFrame| sub(f[toe.index()], f[ankle.index()]);
        let pitch = |v: [f64; 3]| (-v[2]).atan2((v[0] * v[0] + v[1] * v[1]).sqrt());
        let flat_pitch = {
            let planted: Vec<f64> = (0..n)
                .filter(|&k| contacts[k][side])
                .map(|k| pitch(foot(&frames[k])))
                .collect();
            let m = median(planted);
            if m.is_finite() {
                m
            } else {
                median((0..n).map(|k| pitch(foot(&frames[k]))).collect())
            }
        };
        let (s, c) = (-0.5 * flat_pitch).sin_cos();
        let unpitch = [c, 0.0, s, 0.0];
        for (k, f) in frames.iter().enumerate() {
            let x = foot(f);
            let shank = sub(f[knee.index()], f[ankle.index()]);
            let left = [
                shank[1] * x[2] - shank[2] * x[1],
                shank[2] * x[0] - shank[0] * x[2],
                shank[0] * x[1] - shank[1] * x[0],
            ];
            // frame_from_left_up gives +y = left, +z ⟂; its +x is then the foot direction.
            out[k][side] = frame_from_left_up(left, cross3(x, left))
                .map(|q| g1_model::kinematics::quat_mul(&q, &unpitch));
        }
    }
    out
}

/// A foot orientation target: (yaw, pitch, roll) in rad and its weight.
type FootTarget = ([f64; 3], f64);

/// (yaw, pitch, roll) of `R = Rz(yaw)·Ry(pitch)·Rx(roll)`, rad.
fn euler_zyx(q: [f64; 4]) -> [f64; 3] {
    let m = matrix_from_quat(q);
    [
        m[1][0].atan2(m[0][0]),
        (-m[2][0]).clamp(-1.0, 1.0).asin(),
        m[2][1].atan2(m[2][2]),
    ]
}

/// Quaternion (wxyz) of `Rz(yaw)·Ry(pitch)·Rx(roll)`.
fn from_euler_zyx(ypr: [f64; 3]) -> [f64; 4] {
    let h = |a: f64| (0.5 * a).sin_cos();
    let (sz, cz) = h(ypr[0]);
    let (sy, cy) = h(ypr[1]);
    let (sx, cx) = h(ypr[2]);
    let qz = [cz, 0.0, 0.0, sz];
    let qy = [cy, 0.0, sy, 0.0];
    let qx = [cx, sx, 0.0, 0.0];
    g1_model::kinematics::quat_mul(&g1_model::kinematics::quat_mul(&qz, &qy), &qx)
}

fn cross3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Retarget human keypoints (already grounded) to the G1. `placement` puts the motion in the
/// scene (see [`crate::align`]); `None` keeps the human's own world placement.
pub fn retarget(
    human: &HumanKeypoints,
    placement: Option<Placement>,
    settings: &Settings,
    mut progress: impl FnMut(usize, usize),
) -> Result<Retargeted, MotionError> {
    let n = human.frames.len();
    if n == 0 {
        return Err(format_error(&human.source, "frames", "no frames"));
    }
    if !(human.fps.is_finite() && human.fps > 0.0) {
        return Err(format_error(
            &human.source,
            "fps",
            format!("{} is not a frame rate", human.fps),
        ));
    }
    if let Some(k) = human
        .frames
        .iter()
        .position(|f| f.iter().flatten().any(|x| !x.is_finite()))
    {
        return Err(format_error(
            &human.source,
            format!("frame {k}"),
            "non-finite keypoint position",
        ));
    }
    let mut frames = smooth(&human.frames, settings.smoothing_sigma_frames);
    let placement = placement.unwrap_or(Placement {
        yaw_rad: 0.0,
        translation_m: [0.0; 3],
    });
    place(&mut frames, &placement);
    let mut placed_raw = human.frames.clone();
    place(&mut placed_raw, &placement);
    let scales = chain_scales(&HumanKeypoints {
        fps: human.fps,
        source: human.source.clone(),
        frames: frames.clone(),
    });
    if ![scales.legs, scales.torso, scales.arms]
        .iter()
        .all(|s| s.is_finite() && *s > 0.0)
    {
        return Err(format_error(
            &human.source,
            "skeleton",
            format!("degenerate limb lengths {:?} m", scales.human_lengths_m),
        ));
    }
    let origin = [frames[0][0][0], frames[0][0][1]];
    let scaled: Vec<KeypointFrame> = frames
        .iter()
        .map(|f| scale_frame(f, &scales, origin))
        .collect();
    let contacts = human_contacts(&scaled, human.fps, &settings.contact);
    let feet_rot = foot_orientations(&scaled, &contacts);

    // Position targets per frame; planted toes are pinned to one floor point per contact.
    let mut targets: Vec<[[f64; 3]; BODY_MAP.len()]> = scaled
        .iter()
        .map(|f| core::array::from_fn(|m| f[BODY_MAP[m].keypoint.index()]))
        .collect();
    // Foot orientation targets as (yaw, pitch, roll) and weight; contacts override them.
    let w_foot = settings.orientation_weights[2];
    let w_flat = settings.orientation_weights[3];
    let mut feet: Vec<[Option<FootTarget>; 2]> = feet_rot
        .iter()
        .map(|sides| sides.map(|q| q.map(|q| (euler_zyx(q), w_foot))))
        .collect();
    for (side, map_index) in [(0usize, 5usize), (1, 6)] {
        for (s, e) in segments(&contacts, side) {
            let len = (e - s) as f64;
            let (mut x, mut y, mut sy, mut cy) = (0.0, 0.0, 0.0, 0.0);
            for k in s..e {
                x += targets[k][map_index][0] / len;
                y += targets[k][map_index][1] / len;
                if let Some((ypr, _)) = feet[k][side] {
                    sy += ypr[0].sin();
                    cy += ypr[0].cos();
                }
            }
            let yaw = sy.atan2(cy);
            // Planted: the toe point stays put on the floor, the foot keeps one heading and no
            // roll; the heel may rise (toe-off) but not sink (pitch ≥ 0 is toe down).
            for k in s..e {
                targets[k][map_index] = [x, y, 0.0];
                let pitch = feet[k][side].map_or(0.0, |(ypr, _)| ypr[1].max(0.0));
                feet[k][side] = Some(([yaw, pitch, 0.0], w_flat));
            }
            // Ease in and out of the contact over a few frames on either side, so neither the
            // toe target nor the foot's heading and roll jump where the human's own foot had
            // drifted.
            let b = settings.contact_blend_frames;
            for d in 1..=b {
                let alpha = 1.0 - d as f64 / (b + 1) as f64;
                for k in [s.checked_sub(d), Some(e - 1 + d)].into_iter().flatten() {
                    if k < n && !contacts[k][side] {
                        let t = &mut targets[k][map_index];
                        t[0] += alpha * (x - t[0]);
                        t[1] += alpha * (y - t[1]);
                        if let Some((ypr, w)) = &mut feet[k][side] {
                            let dyaw = (yaw - ypr[0] + std::f64::consts::PI)
                                .rem_euclid(std::f64::consts::TAU)
                                - std::f64::consts::PI;
                            ypr[0] += alpha * dyaw;
                            ypr[2] *= 1.0 - alpha;
                            *w += alpha * (w_flat - *w);
                        }
                    }
                }
            }
        }
    }

    // No toe target below the floor, and high enough that the foot, at its target pitch, keeps
    // its sole's front edge (pitch > 0, heel up) or heel (pitch < 0) on or above the floor.
    for (side, map_index) in [(0usize, 5usize), (1, 6)] {
        for k in 0..n {
            let pitch = feet[k][side].map_or(0.0, |(ypr, _)| ypr[1]);
            let t = &mut targets[k][map_index];
            t[2] = t[2].max(toe_height_for_pitch(pitch));
        }
    }

    let body_of: Vec<usize> = BODY_MAP
        .iter()
        .map(|m| body_index(m.body).ok_or_else(|| format_error("g1-model", m.body, "no such body")))
        .collect::<Result<_, _>>()?;
    let (pelvis_b, torso_b, lfoot_b, rfoot_b) = (
        body_of[0],
        body_index("torso_link")
            .ok_or_else(|| format_error("g1-model", "torso_link", "no such body"))?,
        body_of[5],
        body_of[6],
    );
    let [w_pelvis, w_torso, _, _] = settings.orientation_weights;
    let dt_s = 1.0 / human.fps;
    let mut poses: Vec<Pose> = Vec::with_capacity(n);
    let mut achieved = Vec::with_capacity(n);
    let mut required_lift = Vec::with_capacity(n);
    let mut solved: Vec<Config> = Vec::with_capacity(n);
    let mut prev: Option<Config> = None;
    for k in 0..n {
        let f = &scaled[k];
        let mut orient: Vec<Target> = Vec::with_capacity(4);
        let with_orientation = |body: usize, q: Option<[f64; 4]>, w: f64| Target {
            body,
            point_in_body_m: [0.0; 3],
            position: None,
            orientation: q.map(|q| (q, w)),
            floor: None,
        };
        orient.push(with_orientation(pelvis_b, pelvis_frame(f), w_pelvis));
        for (side, b) in [(0, lfoot_b), (1, rfoot_b)] {
            let (q, w) = match feet[k][side] {
                Some((ypr, w)) => (Some(from_euler_zyx(ypr)), w),
                None => (None, 0.0),
            };
            orient.push(with_orientation(b, q, w));
        }
        let torso = with_orientation(torso_b, torso_frame(f), w_torso);
        let positions = |stage1: bool| -> Vec<Target> {
            BODY_MAP
                .iter()
                .zip(&body_of)
                .enumerate()
                .filter_map(|(m, (map, &body))| {
                    let w = if stage1 {
                        map.weight_stage1
                    } else {
                        map.weight_stage2
                    };
                    (w > 0.0).then_some(Target {
                        body,
                        point_in_body_m: map.point_in_body_m,
                        position: Some((targets[k][m], [w; 3])),
                        orientation: None,
                        floor: None,
                    })
                })
                .collect()
        };
        // The soles stay on or above the floor (a one-sided penalty, in both stages).
        let floor: Vec<Target> = [lfoot_b, rfoot_b]
            .iter()
            .flat_map(|&body| {
                SOLE_POINTS_IN_FOOT_M.map(|p| Target {
                    body,
                    point_in_body_m: p,
                    position: None,
                    orientation: None,
                    floor: Some(settings.floor_weight),
                })
            })
            .collect();
        let mut stage1 = positions(true);
        stage1.extend_from_slice(&orient);
        stage1.extend_from_slice(&floor);
        let mut stage2 = positions(false);
        stage2.extend_from_slice(&orient);
        stage2.extend_from_slice(&floor);
        stage2.push(torso);

        let (start, bounds, ik_settings) = match prev {
            Some(p) => (
                p,
                ik::joint_bounds(Some((&p.q_rad, dt_s)), &settings.ik),
                settings.ik,
            ),
            None => {
                let yaw = pelvis_frame(f).map_or(0.0, yaw_of);
                let start = Config {
                    pelvis_in_world_m: f[0],
                    pelvis_quat_wxyz: quat_from_yaw(yaw),
                    q_rad: pose::DEFAULT_STANDING.q_rad,
                };
                (
                    start,
                    ik::joint_bounds(None, &settings.ik),
                    ik::Settings {
                        iterations: settings.first_frame_iterations,
                        proximal_joint: 0.0,
                        proximal_base: 0.0,
                        ..settings.ik
                    },
                )
            }
        };
        let warm = prev.unwrap_or(start);
        let s1 = ik::solve(&start, &warm, &stage1, &bounds, &ik_settings);
        let s2 = ik::solve(&s1.config, &warm, &stage2, &bounds, &ik_settings);
        let c = s2.config;
        required_lift.push((-lowest_sole_z(&c)).max(0.0));
        solved.push(c);
        prev = Some(c);
        progress(k + 1, n);
    }
    // No penetration: lift frames whose soles would go below the floor, with the lift tapered
    // over neighbouring frames (a tent dilation, never below what a frame needs) so the fix adds
    // no jerk of its own.
    let lifts = taper(&required_lift, settings.lift_taper_frames);
    for (c, lift) in solved.iter_mut().zip(&lifts) {
        c.pelvis_in_world_m[2] += lift;
        let frames_c = c.body_frames();
        achieved.push(core::array::from_fn(|m| {
            let fr = frames_c[body_of[m]];
            add(
                fr.pos_m,
                g1_model::contract::rotate(&fr.quat_wxyz, &BODY_MAP[m].point_in_body_m),
            )
        }));
        poses.push((c.pelvis_in_world_m, c.pelvis_quat_wxyz, c.q_rad));
    }
    let mut reference =
        Reference::from_poses(human.fps, &human.source, &poses, ContactRule::default())?;
    for (f, c) in reference.frames.iter_mut().zip(&contacts) {
        f.foot_contact = *c;
    }
    Ok(Retargeted {
        reference,
        human: HumanKeypoints {
            fps: human.fps,
            source: human.source.clone(),
            frames: placed_raw,
        },
        targets_m: targets,
        achieved_m: achieved,
        lift_m: lifts,
        scales,
        placement,
    })
}

/// Tent dilation: `out[k] = max over |d| ≤ w of v[k+d]·(1 − |d|/(w+1))`, so `out ≥ v`.
pub fn taper(v: &[f64], w: usize) -> Vec<f64> {
    (0..v.len())
        .map(|k| {
            let lo = k.saturating_sub(w);
            let hi = (k + w).min(v.len().saturating_sub(1));
            (lo..=hi)
                .map(|i| v[i] * (1.0 - k.abs_diff(i) as f64 / (w + 1) as f64))
                .fold(0.0, f64::max)
        })
        .collect()
}

/// Joint values outside their range, counted over frames × joints.
pub fn joint_limit_violations(r: &Reference) -> usize {
    r.frames
        .iter()
        .map(|f| {
            f.q_rad
                .iter()
                .zip(JOINTS.iter())
                .filter(|(q, j)| **q < j.range_rad.0 || **q > j.range_rad.1)
                .count()
        })
        .sum()
}

/// The G1 keypoints matching [`Keypoint`] for drawing: body origins in the world, m.
pub fn robot_keypoints(c: &Config) -> KeypointFrame {
    use Keypoint::*;
    let frames = c.body_frames();
    let p = |name: &str| body_index(name).map_or(c.pelvis_in_world_m, |i| frames[i].pos_m);
    let toe = |name: &str| {
        body_index(name).map_or(c.pelvis_in_world_m, |i| {
            add(
                frames[i].pos_m,
                g1_model::contract::rotate(&frames[i].quat_wxyz, &TOE_POINT_IN_FOOT_M),
            )
        })
    };
    let torso = body_index("torso_link").map_or(c.pelvis_in_world_m, |i| frames[i].pos_m);
    let torso_q = body_index("torso_link").map_or(c.pelvis_quat_wxyz, |i| frames[i].quat_wxyz);
    let up = |h: f64| {
        let m = matrix_from_quat(torso_q);
        add(torso, [m[0][2] * h, m[1][2] * h, m[2][2] * h])
    };
    let mut out = [[0.0; 3]; NUM_KEYPOINTS];
    for k in Keypoint::ALL {
        out[k.index()] = match k {
            Pelvis => c.pelvis_in_world_m,
            LeftHip => p("left_hip_pitch_link"),
            RightHip => p("right_hip_pitch_link"),
            LeftKnee => p("left_knee_link"),
            RightKnee => p("right_knee_link"),
            LeftAnkle => p("left_ankle_roll_link"),
            RightAnkle => p("right_ankle_roll_link"),
            LeftToe => toe("left_ankle_roll_link"),
            RightToe => toe("right_ankle_roll_link"),
            Chest => up(0.2),
            Neck => up(0.3),
            Head => up(0.45),
            LeftShoulder => p("left_shoulder_roll_link"),
            RightShoulder => p("right_shoulder_roll_link"),
            LeftElbow => p("left_elbow_link"),
            RightElbow => p("right_elbow_link"),
            LeftWrist => p("left_wrist_yaw_link"),
            RightWrist => p("right_wrist_yaw_link"),
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::Report;

    /// A walking-in-place human made of straight segments: the feet alternate, the arms swing.
    fn synthetic_human(frames: usize) -> HumanKeypoints {
        use Keypoint::*;
        let f = |k: usize| -> KeypointFrame {
            let t = k as f64 / 30.0;
            let lift_l = (0.08 * (2.0 * t).sin()).max(0.0);
            let lift_r = (-0.08 * (2.0 * t).sin()).max(0.0);
            let mut p = [[0.0; 3]; NUM_KEYPOINTS];
            let set = |p: &mut KeypointFrame, k: Keypoint, v: [f64; 3]| p[k.index()] = v;
            set(&mut p, Pelvis, [0.0, 0.0, 0.95]);
            set(&mut p, LeftHip, [0.0, 0.09, 0.9]);
            set(&mut p, RightHip, [0.0, -0.09, 0.9]);
            set(&mut p, LeftKnee, [0.02 + lift_l, 0.09, 0.5 + lift_l]);
            set(&mut p, RightKnee, [0.02 + lift_r, -0.09, 0.5 + lift_r]);
            set(&mut p, LeftAnkle, [0.0, 0.09, 0.09 + lift_l]);
            set(&mut p, RightAnkle, [0.0, -0.09, 0.09 + lift_r]);
            set(&mut p, LeftToe, [0.14, 0.1, lift_l]);
            set(&mut p, RightToe, [0.14, -0.1, lift_r]);
            set(&mut p, Chest, [0.0, 0.0, 1.35]);
            set(&mut p, Neck, [0.0, 0.0, 1.5]);
            set(&mut p, Head, [0.02, 0.0, 1.62]);
            set(&mut p, LeftShoulder, [0.0, 0.19, 1.42]);
            set(&mut p, RightShoulder, [0.0, -0.19, 1.42]);
            let swing = 0.1 * (2.0 * t).sin();
            set(&mut p, LeftElbow, [swing, 0.21, 1.14]);
            set(&mut p, RightElbow, [-swing, -0.21, 1.14]);
            set(&mut p, LeftWrist, [0.1 + 2.0 * swing, 0.22, 0.9]);
            set(&mut p, RightWrist, [0.1 - 2.0 * swing, -0.22, 0.9]);
            p
        };
        HumanKeypoints {
            fps: 30.0,
            source: "synthetic".into(),
            frames: (0..frames).map(f).collect(),
        }
    }

    #[test]
    fn a_synthetic_human_retargets_cleanly() {
        let h = synthetic_human(90);
        let rt = retarget(&h, None, &Settings::default(), |_, _| {}).unwrap();
        let rep = Report::of_retarget(&rt);
        eprintln!("{}", rep.table());
        assert_eq!(rt.reference.frames.len(), 90);
        assert_eq!(rep.joint_limit_violations, 0);
        assert!(
            rep.foot_penetration_max_mm < 1e-6,
            "{}",
            rep.foot_penetration_max_mm
        );
        assert!(
            rep.foot_slide_mm_per_frame.max < 2.0,
            "{:?}",
            rep.foot_slide_mm_per_frame
        );
        assert!(rep.ik_position_error_mm.unwrap().mean < 40.0);
        // Feet alternate: each foot is planted while the other is lifted.
        assert!(
            rep.contact_frames[0] > 20 && rep.contact_frames[1] > 20,
            "{:?}",
            rep.contact_frames
        );
        let peak = rep.joint_speed_peak_rad_s;
        assert!(
            peak <= Settings::default().ik.max_joint_speed_rad_s + 1e-9,
            "{peak}"
        );
    }

    #[test]
    fn contacts_are_cleaned_and_pinned_feet_do_not_drift() {
        let mut frames = vec![[[0.0, 0.0, 1.0]; NUM_KEYPOINTS]; 20];
        for (k, f) in frames.iter_mut().enumerate() {
            // Left toe: down for frames 0–9 (a one-frame blip up at 4), then up.
            f[Keypoint::LeftToe.index()] = [0.0, 0.0, if k < 10 && k != 4 { 0.0 } else { 0.3 }];
            // Right toe: down but sliding 6 mm per frame (slower than the speed threshold): the
            // contact ends once it is more than 4 cm from where it landed.
            f[Keypoint::RightToe.index()] = [0.006 * k as f64, 0.0, 0.0];
        }
        let c = human_contacts(&frames, 30.0, &HumanContactRule::default());
        assert!(
            (0..10).all(|k| c[k][0]) && (10..20).all(|k| !c[k][0]),
            "{c:?}"
        );
        assert!(
            (0..7).all(|k| c[k][1]) && (7..20).all(|k| !c[k][1]),
            "{c:?}"
        );
        assert_eq!(taper(&[0.0, 0.0, 1.0, 0.0], 1), vec![0.0, 0.5, 1.0, 0.5]);
    }

    #[test]
    fn bad_input_is_named() {
        let mut h = synthetic_human(5);
        h.frames[3][2][1] = f64::NAN;
        let e = retarget(&h, None, &Settings::default(), |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("synthetic") && e.contains("frame 3"), "{e}");
        let mut h = synthetic_human(5);
        h.fps = 0.0;
        assert!(retarget(&h, None, &Settings::default(), |_, _| {}).is_err());
    }

    #[test]
    fn the_real_gvhmr_clip_retargets_within_the_quality_bounds() {
        let p = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/motion/tennis_hmr4d_results.npz"
        ));
        if !p.is_file() {
            eprintln!(
                "note: {} is absent; the real-clip test is skipped",
                p.display()
            );
            return;
        }
        let (k, _) = crate::npz::read(p).unwrap().to_keypoints("tennis").unwrap();
        let rt = retarget(&k, None, &Settings::default(), |_, _| {}).unwrap();
        let rep = Report::of_retarget(&rt);
        eprintln!("{}", rep.table());
        assert_eq!(rep.frames, 312);
        assert_eq!(rep.joint_limit_violations, 0);
        assert!(rep.foot_penetration_max_mm < 1e-6);
        assert!(
            rep.foot_slide_mm_per_frame.mean < 1.0,
            "{:?}",
            rep.foot_slide_mm_per_frame
        );
        assert!(rep.ik_position_error_mm.unwrap().mean < 50.0);
        assert!(rep.root_jerk_m_s3.mean < 300.0, "{:?}", rep.root_jerk_m_s3);
    }
}
