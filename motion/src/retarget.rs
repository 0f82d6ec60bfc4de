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
//!   contact the toe point is pinned to one position on the surface under it (no sliding) with
//!   the sole flat on it; after IK a frame whose sole would still go below a surface is lifted
//!   (no penetration).
//! - The surfaces are the scene's ([`Ground`]: the floor, a box top, a log, the hand patch), seen
//!   through the placement the motion will get in the scene, so contact labels, pinned toes, the
//!   one-sided penalty on the soles and the lift all measure heights above the support under each
//!   point rather than above z = 0. With the flat floor every one of these reduces, bit for bit,
//!   to the z = 0 rule.
//! - The solver is tracc's own damped Gauss–Newton ([`crate::ik`]) with a proximal term towards
//!   the previous frame, and the human keypoints are Gaussian-smoothed in time before IK.

use g1_model::mjcf::Scene;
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

impl Placement {
    /// No rotation, no translation.
    pub const IDENTITY: Placement = Placement {
        yaw_rad: 0.0,
        translation_m: [0.0; 3],
    };

    /// A horizontal point `xy_m` after the placement, m.
    pub fn apply_xy(&self, xy_m: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        [
            c * xy_m[0] - s * xy_m[1] + self.translation_m[0],
            s * xy_m[0] + c * xy_m[1] + self.translation_m[1],
        ]
    }
}

/// The support surfaces the feet stand on, seen from the frame a motion is retargeted in: the
/// scene (in its world) and the planar placement that takes the retargeting frame into that
/// world. The retargeter works in the human's own frame and the motion is placed afterwards
/// ([`crate::align`]), so each height is looked up at the point's placed position; once a
/// result is placed ([`crate::align::apply`]) the placement is the identity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ground {
    /// The scene, in its world frame.
    pub scene: Scene,
    /// From the retargeting frame to the scene's world.
    pub placement: Placement,
}

impl Ground {
    /// The flat floor at z = 0, in any frame.
    pub const FLAT: Ground = Ground {
        scene: Scene::Flat,
        placement: Placement::IDENTITY,
    };

    /// The scene's surfaces for a motion that `placement` will put into the scene.
    pub fn new(scene: Scene, placement: Placement) -> Ground {
        Ground { scene, placement }
    }

    /// Height of the support under the horizontal point `xy_m` of the retargeting frame, in that
    /// frame (z), m, and the surface's name (`floor`, `box top`, `log top`, `patch top`).
    pub fn surface_m(&self, xy_m: [f64; 2]) -> (f64, &'static str) {
        let (h, name) = self.scene.support_surface_m(self.placement.apply_xy(xy_m));
        (h - self.placement.translation_m[2], name)
    }

    /// Height of the support under `xy_m` (retargeting frame), m.
    pub fn height_m(&self, xy_m: [f64; 2]) -> f64 {
        self.surface_m(xy_m).0
    }

    /// Height of the world's floor in the retargeting frame, m.
    pub fn floor_m(&self) -> f64 {
        -self.placement.translation_m[2]
    }

    /// The surface a human foot at height `z_m` over `xy_m` stands on: of the two surfaces
    /// there — the floor and, over an object, its top — the nearer one (a foot below half the
    /// object's height is beside it, on the floor: the human's video had no such object there,
    /// or the reconstruction put it a little off). The scenes' objects all stand on the floor,
    /// so these are the only two. Returns the height, m, and the name.
    pub fn nearest_surface_m(&self, xy_m: [f64; 2], z_m: f64) -> (f64, &'static str) {
        let (top, name) = self.surface_m(xy_m);
        let floor = self.floor_m();
        if top > floor && z_m < 0.5 * (top + floor) {
            (floor, "floor")
        } else {
            (top, name)
        }
    }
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
    /// The surfaces the feet were grounded on, seen from the frame `reference` is in (the
    /// report measures heights above them).
    pub ground: Ground,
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

/// Contact labels of the scaled human, per frame, left and right, on the flat floor.
pub fn human_contacts(
    frames: &[KeypointFrame],
    fps: f64,
    rule: &HumanContactRule,
) -> Vec<[bool; 2]> {
    human_contacts_on(frames, fps, rule, |_| 0.0)
}

/// Contact labels of the scaled human, per frame, left and right: the toe's height is measured
/// above `support_m(toe)`, the surface it stands on (a foot on a box top is low there;
/// [`Ground::nearest_surface_m`]).
pub fn human_contacts_on(
    frames: &[KeypointFrame],
    fps: f64,
    rule: &HumanContactRule,
    support_m: impl Fn([f64; 3]) -> f64,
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
                let p = frames[k][toe.index()];
                p[2] - support_m(p) < rule.toe_height_m && speed < rule.toe_speed_m_s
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

/// The sole points of both feet in the world for a configuration, m (left, then right; each
/// [`SOLE_POINTS_IN_FOOT_M`] order).
pub fn sole_points_in_world_m(c: &Config) -> [[f64; 3]; 2 * SOLE_POINTS_IN_FOOT_M.len()] {
    let frames = c.body_frames();
    let mut out = [[f64::NAN; 3]; 2 * SOLE_POINTS_IN_FOOT_M.len()];
    for (side, name) in ["left_ankle_roll_link", "right_ankle_roll_link"]
        .iter()
        .enumerate()
    {
        if let Some(b) = body_index(name) {
            let f = frames[b];
            for (i, p) in SOLE_POINTS_IN_FOOT_M.iter().enumerate() {
                out[side * SOLE_POINTS_IN_FOOT_M.len() + i] =
                    add(f.pos_m, g1_model::contract::rotate(&f.quat_wxyz, p));
            }
        }
    }
    out
}

/// Smallest height of a sole point above the support under it, both feet, m (negative: the
/// depth of the deepest point below its surface).
pub fn lowest_sole_clearance_m(c: &Config, ground: &Ground) -> f64 {
    sole_points_in_world_m(c)
        .iter()
        .map(|p| p[2] - ground.height_m([p[0], p[1]]))
        .fold(f64::INFINITY, f64::min)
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

/// Step of the search for a planted foot's place clear of an object, m.
const PLANT_SHIFT_STEP_M: f64 = 0.005;

/// Directions of that search (every 22.5°).
const PLANT_SHIFT_DIRECTIONS: usize = 16;

/// Clearance a planted sole keeps from a higher object's edge, m: more than the IK's typical
/// foot error (a few mm), so the solved sole does not clip the object's top.
pub const PLANT_MARGIN_M: f64 = 0.02;

/// A planted foot may always move this far to clear an object, however thin, m: stepping up
/// onto the 2 cm hand patch is a smaller change than a 5 cm move, but a sole half on it rests
/// crooked, so a thin object gets the swinging foot's reach ([`SWING_MAX_SHIFT_M`]).
pub const PLANT_MIN_REACH_M: f64 = SWING_MAX_SHIFT_M;

/// Another surface counts as higher under a planted sole when it is this much above the planted
/// one, m (any object's top; the variation across one curved surface, the log, is not another
/// surface).
const PLANT_STEP_M: f64 = 0.01;

/// A swinging foot moves at most this far to keep its G1 sole off an object's side, m: the
/// G1 sole reaches 3.2 cm past the toe point (and 1.8 cm to each side), plus the margin, so a
/// human toe passing just outside an object's edge no longer clips it with the G1's longer
/// foot; a toe deeper in than that goes over the object (the sole penalty lifts it).
pub const SWING_MAX_SHIFT_M: f64 = 0.05;

/// The flat G1 sole's points and its toe point (x, y) with the toe point at `toe_xy_m` and
/// the foot at heading `yaw_rad`.
fn sole_outline_xy(
    toe_xy_m: [f64; 2],
    yaw_rad: f64,
) -> [[f64; 2]; SOLE_POINTS_IN_FOOT_M.len() + 1] {
    let (s, c) = yaw_rad.sin_cos();
    core::array::from_fn(|i| {
        let Some(p) = SOLE_POINTS_IN_FOOT_M.get(i) else {
            return toe_xy_m;
        };
        let d = [p[0] - TOE_POINT_IN_FOOT_M[0], p[1] - TOE_POINT_IN_FOOT_M[1]];
        [
            toe_xy_m[0] + c * d[0] - s * d[1],
            toe_xy_m[1] + s * d[0] + c * d[1],
        ]
    })
}

/// The nearest place for a flat sole (toe point near `toe_xy_m`, heading `yaw_rad`) that keeps
/// it, widened by [`PLANT_MARGIN_M`], off every surface other than `surface` at or above
/// `blocked_from_m`: the smallest horizontal move on a 5 mm × 22.5° search, at most
/// `max_shift_m`. Returns the toe point there and the height at which the sole rests on
/// `surface` (its highest point under the sole; `default_m` where none of the sole is over
/// it), or `None`.
fn clear_spot(
    ground: &Ground,
    toe_xy_m: [f64; 2],
    yaw_rad: f64,
    surface: &str,
    blocked_from_m: f64,
    default_m: f64,
    max_shift_m: f64,
) -> Option<([f64; 2], f64)> {
    let fits = |toe: [f64; 2]| -> Option<f64> {
        let mut rest_m = f64::NEG_INFINITY;
        for p in sole_outline_xy(toe, yaw_rad) {
            let probes = [
                p,
                [p[0] + PLANT_MARGIN_M, p[1]],
                [p[0] - PLANT_MARGIN_M, p[1]],
                [p[0], p[1] + PLANT_MARGIN_M],
                [p[0], p[1] - PLANT_MARGIN_M],
            ];
            for q in probes {
                let (h, name) = ground.surface_m(q);
                if name != surface && h >= blocked_from_m {
                    return None;
                }
            }
            let (h, name) = ground.surface_m(p);
            if name == surface {
                rest_m = rest_m.max(h);
            }
        }
        Some(if rest_m.is_finite() {
            rest_m
        } else {
            default_m
        })
    };
    if let Some(h) = fits(toe_xy_m) {
        return Some((toe_xy_m, h));
    }
    let steps = (max_shift_m / PLANT_SHIFT_STEP_M).floor() as usize;
    for i in 1..=steps {
        let d = i as f64 * PLANT_SHIFT_STEP_M;
        for j in 0..PLANT_SHIFT_DIRECTIONS {
            let a = core::f64::consts::TAU * j as f64 / PLANT_SHIFT_DIRECTIONS as f64;
            let toe = [toe_xy_m[0] + d * a.cos(), toe_xy_m[1] + d * a.sin()];
            if let Some(h) = fits(toe) {
                return Some((toe, h));
            }
        }
    }
    None
}

/// Where a planted foot stands: its toe point near `toe_xy_m` (retargeting frame), the human's
/// toe at height `toe_z_m`, the foot flat at heading `yaw_rad`. The surface is the one the human
/// toe is nearest ([`Ground::nearest_surface_m`]: the floor, or an object's top), the sole
/// resting on its highest point under it (the log's crest; parts of the sole over lower ground
/// overhang). If the flat G1 sole (which reaches 3.2 cm past the toe point and 15.4 cm behind
/// it), kept [`PLANT_MARGIN_M`] clear, would overlap a higher object there — a foot planted
/// on the floor against a box face, or where the scene has an object the human's video did not
/// — the pin moves by the smallest horizontal shift that clears it (a 5 mm × 22.5° search),
/// unless that shift is longer than stepping up onto the object would be (and than
/// [`PLANT_MIN_REACH_M`]), in which case the foot stands on the object's top if its toe is
/// over it, else on its own surface with the sole's end on the object's edge. Returns the
/// pinned toe point (x, y) and the surface height, m. On the flat floor it returns
/// `(toe_xy_m, 0.0)`.
pub fn plant(ground: &Ground, toe_xy_m: [f64; 2], toe_z_m: f64, yaw_rad: f64) -> ([f64; 2], f64) {
    let (wanted_m, wanted) = ground.nearest_surface_m(toe_xy_m, toe_z_m);
    let top_m = sole_outline_xy(toe_xy_m, yaw_rad)
        .iter()
        .map(|p| ground.height_m(*p))
        .fold(wanted_m, f64::max);
    clear_spot(
        ground,
        toe_xy_m,
        yaw_rad,
        wanted,
        wanted_m + PLANT_STEP_M,
        wanted_m,
        (top_m - wanted_m).max(PLANT_MIN_REACH_M),
    )
    .unwrap_or_else(|| {
        // No place clear within reach: with the toe over the object, the foot stands on its
        // top; with the toe beside it, on the toe's surface, the sole's end resting on the
        // object's edge (the sole penalty keeps it above).
        if ground.height_m(toe_xy_m) >= wanted_m + PLANT_STEP_M {
            (toe_xy_m, top_m)
        } else {
            (toe_xy_m, wanted_m)
        }
    })
}

/// A swinging foot's toe target at `toe_m`, heading `yaw_rad`, moved (at most
/// [`SWING_MAX_SHIFT_M`]) so its flat G1 sole stays off the sides of objects whose top is
/// above the toe; unchanged where nothing is in the way or the toe itself is deeper in.
pub fn swing_clear(ground: &Ground, toe_m: [f64; 3], yaw_rad: f64) -> [f64; 3] {
    let xy = [toe_m[0], toe_m[1]];
    let (h, name) = ground.surface_m(xy);
    match clear_spot(
        ground,
        xy,
        yaw_rad,
        name,
        toe_m[2].max(h + PLANT_STEP_M),
        h,
        SWING_MAX_SHIFT_M,
    ) {
        Some((p, _)) => [p[0], p[1], toe_m[2]],
        None => toe_m,
    }
}

/// A planted contact of one foot.
#[derive(Debug, Clone, Copy)]
struct Pin {
    /// Its frames, `[start, end)`.
    frames: (usize, usize),
    /// The pinned toe point (x, y), retargeting frame, m.
    toe_xy_m: [f64; 2],
    /// The height of the surface it stands on, m.
    height_m: f64,
    /// The foot's heading, rad.
    yaw_rad: f64,
    /// How far [`plant`] moved it from the human's mean toe (x, y), m.
    shift_m: [f64; 2],
}

/// One-sided penalties keeping each sole point of both feet above the support under where it
/// is in `at`.
fn sole_floor_targets(at: &Config, feet: [usize; 2], ground: &Ground, weight: f64) -> Vec<Target> {
    let points = sole_points_in_world_m(at);
    feet.iter()
        .enumerate()
        .flat_map(|(side, &body)| {
            SOLE_POINTS_IN_FOOT_M
                .iter()
                .enumerate()
                .map(move |(i, p)| (side * SOLE_POINTS_IN_FOOT_M.len() + i, body, *p))
        })
        .map(|(i, body, p)| Target {
            body,
            point_in_body_m: p,
            position: None,
            orientation: None,
            floor: Some(ik::Floor {
                weight,
                height_m: ground.height_m([points[i][0], points[i][1]]),
            }),
        })
        .collect()
}

/// How often a frame's second stage is solved again when a sole point ended over a different
/// surface than it started over (a foot crossing an object's edge within the frame).
const FLOOR_RESOLVES: usize = 2;

/// A sole point counts as over a different surface when the support under it changed by more
/// than this, m: any object's step, not the log's curvature across a frame's foot motion.
const FLOOR_RESOLVE_STEP_M: f64 = 1e-3;

/// The human, smoothed, placed and scaled to the G1, as the retargeter sees it.
struct Prepared {
    /// The raw keypoints placed (for pictures).
    placed_raw: Vec<KeypointFrame>,
    /// The chain scales.
    scales: ChainScales,
    /// Scaled keypoints: the IK's targets.
    scaled: Vec<KeypointFrame>,
    /// The placement applied.
    placement: Placement,
}

/// Check, smooth, place and scale a human motion.
fn prepare(
    human: &HumanKeypoints,
    placement: Option<Placement>,
    settings: &Settings,
) -> Result<Prepared, MotionError> {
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
    let placement = placement.unwrap_or(Placement::IDENTITY);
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
    Ok(Prepared {
        placed_raw,
        scales,
        scaled,
        placement,
    })
}

/// Remove the slow floor drift of a human motion relative to the scene's surfaces
/// ([`crate::human::remove_floor_drift_above`]). Each foot keypoint is looked up where the
/// retargeter will put it — smoothed, placed by `placement`, scaled to the G1 (the same
/// [`Settings`] as [`retarget_on`]) and seen through `ground` — and the surface it stands on
/// there ([`Ground::nearest_surface_m`]: an object's top, or the floor beside or under it),
/// divided by the leg scale (the scaling multiplies heights by it), is the human's floor under
/// that foot. So a human standing on what will be the box top has no drift there, one whose
/// reconstruction creeps up on it is brought back onto it, and one standing on the floor where
/// the scene has a box is not lifted onto it (the retargeter moves that foot clear, [`plant`]).
/// Which surface a foot is on is decided twice: on the heights as they are, then on the
/// heights with the first estimate of the drift removed, so a drift of up to half an object's
/// height does not put a foot on the wrong surface. The drift is found on the raw keypoints,
/// as the flat version does, and with [`Ground::FLAT`] the result is bit for bit
/// [`crate::human::remove_floor_drift`]. Returns the largest correction, m.
pub fn remove_floor_drift_in_scene(
    human: &mut HumanKeypoints,
    placement: Option<Placement>,
    ground: &Ground,
    settings: &Settings,
    window_s: f64,
) -> Result<f64, MotionError> {
    let prepared = prepare(human, placement, settings)?;
    let legs = prepared.scales.legs;
    // Per frame and foot (left, right), the support in the human's height units. A foot is
    // on one surface as a whole: the one its toe (the ball, which carries the weight) is over,
    // chosen for the foot's lowest keypoint at G1 scale minus `drift_m` (the human-unit drift
    // estimate); its ankle counts against the same surface. A foot moving faster than a
    // planted toe may ([`HumanContactRule::toe_speed_m_s`]) is not standing on anything: over
    // an object it is a foot swinging over (or through) where the scene has one, and counts
    // against the floor as the flat version counts it — against the object's top, a swing that
    // skims it would look lower than a stance foot the drift has raised.
    let fps = human.fps;
    let supports = |drift_m: &[f64]| -> Vec<[f64; 2]> {
        let n = prepared.scaled.len();
        prepared
            .scaled
            .iter()
            .zip(drift_m)
            .enumerate()
            .map(|(k, (f, g))| {
                [
                    (Keypoint::LeftToe, Keypoint::LeftAnkle),
                    (Keypoint::RightToe, Keypoint::RightAnkle),
                ]
                .map(|(toe, ankle)| {
                    let p = f[toe.index()];
                    let low_m = p[2].min(f[ankle.index()][2]) - legs * g;
                    let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
                    let (pa, pb) = (
                        prepared.scaled[a][toe.index()],
                        prepared.scaled[b][toe.index()],
                    );
                    let speed_m_s = if b > a {
                        ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt() * fps
                            / (b - a) as f64
                    } else {
                        0.0
                    };
                    let h = if speed_m_s > settings.contact.toe_speed_m_s {
                        ground.floor_m()
                    } else {
                        ground.nearest_surface_m([p[0], p[1]], low_m).0
                    };
                    h / legs
                })
            })
            .collect()
    };
    let side = |kp: Keypoint| match kp {
        Keypoint::LeftToe | Keypoint::LeftAnkle => Some(0),
        Keypoint::RightToe | Keypoint::RightAnkle => Some(1),
        _ => None,
    };
    let first = supports(&vec![0.0; human.frames.len()]);
    let drift = crate::human::floor_drift_above(&human.frames, human.fps, window_s, |k, kp| {
        side(kp).map_or(0.0, |i| first[k][i])
    });
    let second = supports(&drift);
    Ok(crate::human::remove_floor_drift_above(
        &mut human.frames,
        human.fps,
        window_s,
        |k, kp| side(kp).map_or(0.0, |i| second[k][i]),
    ))
}

/// Retarget human keypoints (already grounded) to the G1 on the flat floor. `placement` puts
/// the motion in the scene (see [`crate::align`]); `None` keeps the human's own world placement.
pub fn retarget(
    human: &HumanKeypoints,
    placement: Option<Placement>,
    settings: &Settings,
    progress: impl FnMut(usize, usize),
) -> Result<Retargeted, MotionError> {
    retarget_on(human, placement, &Ground::FLAT, settings, progress)
}

/// Retarget human keypoints (already grounded) to the G1, the feet on `ground`'s surfaces:
/// `placement` (`None`: none) places the human first, and `ground` sees the scene from that
/// placed frame ([`Ground::placement`]: what [`crate::align::apply`] will apply afterwards).
/// Contact labels, pinned toes, toe heights, the sole penalty and the lift all take the support
/// under each point ([`crate::align::retarget_in_scene`] chooses the placement).
pub fn retarget_on(
    human: &HumanKeypoints,
    placement: Option<Placement>,
    ground: &Ground,
    settings: &Settings,
    mut progress: impl FnMut(usize, usize),
) -> Result<Retargeted, MotionError> {
    let n = human.frames.len();
    let Prepared {
        placed_raw,
        scales,
        scaled,
        placement,
    } = prepare(human, placement, settings)?;
    let contacts = human_contacts_on(&scaled, human.fps, &settings.contact, |p| {
        ground.nearest_surface_m([p[0], p[1]], p[2]).0
    });
    let feet_rot = foot_orientations(&scaled, &contacts);

    // Position targets per frame; planted toes are pinned to one point per contact, on the
    // surface under it.
    let mut targets: Vec<[[f64; 3]; BODY_MAP.len()]> = scaled
        .iter()
        .map(|f| core::array::from_fn(|m| f[BODY_MAP[m].keypoint.index()]))
        .collect();
    // The surface height under each planted toe (NaN: not planted).
    let mut planted_height_m = vec![[f64::NAN; 2]; n];
    // Foot orientation targets as (yaw, pitch, roll) and weight; contacts override them.
    let w_foot = settings.orientation_weights[2];
    let w_flat = settings.orientation_weights[3];
    let mut feet: Vec<[Option<FootTarget>; 2]> = feet_rot
        .iter()
        .map(|sides| sides.map(|q| q.map(|q| (euler_zyx(q), w_foot))))
        .collect();
    for (side, map_index) in [(0usize, 5usize), (1, 6)] {
        // Each contact's pin: the mean human toe over the contact, put on its surface.
        let pins: Vec<Pin> = segments(&contacts, side)
            .into_iter()
            .map(|(s, e)| {
                let len = (e - s) as f64;
                let (mut x, mut y, mut z, mut sy, mut cy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for k in s..e {
                    x += targets[k][map_index][0] / len;
                    y += targets[k][map_index][1] / len;
                    z += targets[k][map_index][2] / len;
                    if let Some((ypr, _)) = feet[k][side] {
                        sy += ypr[0].sin();
                        cy += ypr[0].cos();
                    }
                }
                let yaw = sy.atan2(cy);
                let (toe_xy_m, height_m) = plant(ground, [x, y], z, yaw);
                Pin {
                    frames: (s, e),
                    toe_xy_m,
                    height_m,
                    yaw_rad: yaw,
                    shift_m: [toe_xy_m[0] - x, toe_xy_m[1] - y],
                }
            })
            .collect();
        // A pin moved clear of an object ([`plant`]) moves the swing into and out of it too:
        // each flight frame's toe target is shifted by the shifts of the contacts before and
        // after it, interpolated in time (held before the first and after the last), so the
        // foot approaches its moved pin from where the pin is rather than through the object.
        if pins.iter().any(|p| p.shift_m != [0.0, 0.0]) {
            for k in 0..n {
                if contacts[k][side] {
                    continue;
                }
                let before = pins.iter().rev().find(|p| p.frames.1 <= k);
                let after = pins.iter().find(|p| p.frames.0 > k);
                let shift = match (before, after) {
                    (Some(b), Some(a)) => {
                        let w = (k + 1 - b.frames.1) as f64 / (a.frames.0 + 1 - b.frames.1) as f64;
                        [
                            (1.0 - w) * b.shift_m[0] + w * a.shift_m[0],
                            (1.0 - w) * b.shift_m[1] + w * a.shift_m[1],
                        ]
                    }
                    (Some(p), None) | (None, Some(p)) => p.shift_m,
                    (None, None) => [0.0, 0.0],
                };
                targets[k][map_index][0] += shift[0];
                targets[k][map_index][1] += shift[1];
            }
        }
        for &Pin {
            frames: (s, e),
            toe_xy_m: [x, y],
            height_m: h,
            yaw_rad: yaw,
            ..
        } in &pins
        {
            // Planted: the toe point stays put on its surface, the foot keeps one heading and
            // no roll; the heel may rise (toe-off) but not sink (pitch ≥ 0 is toe down).
            for k in s..e {
                targets[k][map_index] = [x, y, h];
                planted_height_m[k][side] = h;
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

    // A swinging foot keeps its sole off the sides of objects its toe passes just outside.
    for (side, map_index) in [(0usize, 5usize), (1, 6)] {
        for k in 0..n {
            if let (false, Some((ypr, _))) = (contacts[k][side], feet[k][side]) {
                targets[k][map_index] = swing_clear(ground, targets[k][map_index], ypr[0]);
            }
        }
    }

    // No toe target below the support under it (a planted toe: its planted surface), and high
    // enough that the foot, at its target pitch, keeps its sole's front edge (pitch > 0, heel
    // up) or heel (pitch < 0) on or above it.
    for (side, map_index) in [(0usize, 5usize), (1, 6)] {
        for k in 0..n {
            let pitch = feet[k][side].map_or(0.0, |(ypr, _)| ypr[1]);
            let t = &mut targets[k][map_index];
            let h = if planted_height_m[k][side].is_nan() {
                ground.height_m([t[0], t[1]])
            } else {
                planted_height_m[k][side]
            };
            t[2] = t[2].max(h + toe_height_for_pitch(pitch));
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
        // The soles stay on or above the support under them (a one-sided penalty, in both
        // stages), its height taken where each point is when the stage starts.
        let feet_b = [lfoot_b, rfoot_b];
        let mut stage1 = positions(true);
        stage1.extend_from_slice(&orient);
        stage1.extend(sole_floor_targets(
            &start,
            feet_b,
            ground,
            settings.floor_weight,
        ));
        let warm = prev.unwrap_or(start);
        let s1 = ik::solve(&start, &warm, &stage1, &bounds, &ik_settings);
        let stage2 = |at: &Config| -> Vec<Target> {
            let mut t = positions(false);
            t.extend_from_slice(&orient);
            t.extend(sole_floor_targets(
                at,
                feet_b,
                ground,
                settings.floor_weight,
            ));
            t.push(torso);
            t
        };
        let mut floors_at = s1.config;
        let mut c = ik::solve(
            &s1.config,
            &warm,
            &stage2(&floors_at),
            &bounds,
            &ik_settings,
        )
        .config;
        // A sole point that ended over another surface (a foot crossing an object's edge in
        // this frame) is solved again with the support where it ended; 1 mm ignores the
        // log's curvature.
        for _ in 0..FLOOR_RESOLVES {
            let moved = sole_points_in_world_m(&floors_at)
                .iter()
                .zip(sole_points_in_world_m(&c).iter())
                .any(|(a, b)| {
                    (ground.height_m([a[0], a[1]]) - ground.height_m([b[0], b[1]])).abs()
                        > FLOOR_RESOLVE_STEP_M
                });
            if !moved {
                break;
            }
            floors_at = c;
            c = ik::solve(&c, &warm, &stage2(&floors_at), &bounds, &ik_settings).config;
        }
        required_lift.push((-lowest_sole_clearance_m(&c, ground)).max(0.0));
        solved.push(c);
        prev = Some(c);
        progress(k + 1, n);
    }
    // No penetration: lift frames whose soles would go below the support under them, with the
    // lift tapered over neighbouring frames (a tent dilation, never below what a frame needs)
    // so the fix adds no jerk of its own.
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
        ground: *ground,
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
pub(crate) mod tests {
    use super::*;
    use crate::report::Report;

    /// Human thigh and shin of [`step_up_human`], m.
    const THIGH_M: f64 = 0.42;
    const SHIN_M: f64 = 0.41;

    fn smoothstep(x: f64) -> f64 {
        let x = x.clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    }

    /// The height of a step, in the human's own units, that the retargeter's leg scale turns
    /// into `robot_height_m` (the scaled human lands exactly on a box of that height).
    pub(crate) fn human_step_m(robot_height_m: f64) -> f64 {
        robot_height_m * (THIGH_M + SHIN_M) / robot_chain_lengths()[0]
    }

    /// A human (its own frame: Z-up, facing +x, 30 fps, 130 frames) that stands on the floor for
    /// a second, steps forward `step_m` (toe to toe) up onto something `height_m` high — left
    /// foot first (frames 30–55, a high arc that clears the top by 0.1 m before moving over
    /// it), the body shifting forward and up (45–90), the right foot following (60–85) — and
    /// stands there. Legs are two-link chains of fixed length (thigh 0.42 m, shin 0.41 m) with
    /// the knee forward; feet flat (ankle 0.14 m behind and 0.09 m above the toe).
    pub(crate) fn step_up_human(step_m: f64, height_m: f64) -> HumanKeypoints {
        use Keypoint::*;
        let swing = |k: usize, start: usize, y: f64| -> [f64; 3] {
            let s = (k as f64 - start as f64) / 25.0;
            let x = 0.14 + step_m * smoothstep((s - 0.3) / 0.7);
            let z = (height_m + 0.1) * smoothstep(s / 0.5) - 0.1 * smoothstep((s - 0.7) / 0.3);
            [x, y, if s <= 0.0 { 0.0 } else { z }]
        };
        let f = |k: usize| -> KeypointFrame {
            let pelvis = [
                step_m * smoothstep((k as f64 - 45.0) / 45.0),
                0.0,
                0.93 + height_m * smoothstep((k as f64 - 62.0) / 28.0),
            ];
            let toes = [swing(k, 30, 0.1), swing(k, 60, -0.1)];
            let mut p = [[0.0; 3]; NUM_KEYPOINTS];
            let at = |d: [f64; 3]| add(pelvis, d);
            p[Pelvis.index()] = pelvis;
            for (side, (hip, knee, ankle, toe)) in [
                (LeftHip, LeftKnee, LeftAnkle, LeftToe),
                (RightHip, RightKnee, RightAnkle, RightToe),
            ]
            .into_iter()
            .enumerate()
            {
                let y = if side == 0 { 0.09 } else { -0.09 };
                let h = at([0.0, y, -0.05]);
                let t = toes[side];
                let a = [t[0] - 0.14, t[1], t[2] + 0.09];
                // Two-link leg: the knee in the plane of hip, ankle and +x, bent forward.
                let v = sub(a, h);
                let d = norm(v).min(THIGH_M + SHIN_M - 1e-9);
                let u = scale(v, 1.0 / norm(v));
                let fwd = sub([1.0, 0.0, 0.0], scale(u, u[0]));
                let fwd = scale(fwd, 1.0 / norm(fwd));
                let along = (THIGH_M * THIGH_M - SHIN_M * SHIN_M + d * d) / (2.0 * d);
                let off = (THIGH_M * THIGH_M - along * along).max(0.0).sqrt();
                p[hip.index()] = h;
                p[knee.index()] = add(add(h, scale(u, along)), scale(fwd, off));
                p[ankle.index()] = a;
                p[toe.index()] = t;
            }
            p[Chest.index()] = at([0.0, 0.0, 0.4]);
            p[Neck.index()] = at([0.0, 0.0, 0.55]);
            p[Head.index()] = at([0.02, 0.0, 0.67]);
            p[LeftShoulder.index()] = at([0.0, 0.19, 0.47]);
            p[RightShoulder.index()] = at([0.0, -0.19, 0.47]);
            p[LeftElbow.index()] = at([0.0, 0.21, 0.19]);
            p[RightElbow.index()] = at([0.0, -0.21, 0.19]);
            p[LeftWrist.index()] = at([0.1, 0.22, -0.05]);
            p[RightWrist.index()] = at([0.1, -0.22, -0.05]);
            p
        };
        HumanKeypoints {
            fps: 30.0,
            source: "step-up".into(),
            frames: (0..130).map(f).collect(),
        }
    }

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
    fn planted_feet_stand_on_the_surface_they_are_nearest_and_keep_off_object_sides() {
        use g1_model::mjcf::Task;
        // The box: x 0.4 to 1.0 m, y ±0.4 m, top 0.3 m.
        let ground = Ground::new(Scene::default_for(Task::BoxJump), Placement::IDENTITY);
        assert_eq!(ground.nearest_surface_m([0.7, 0.0], 0.1), (0.0, "floor"));
        assert_eq!(ground.nearest_surface_m([0.7, 0.0], 0.2), (0.3, "box top"));
        assert_eq!(ground.nearest_surface_m([0.2, 0.0], 0.3), (0.0, "floor"));
        // On the flat floor nothing moves.
        assert_eq!(
            plant(&Ground::FLAT, [0.41, 0.02], 0.01, 0.3),
            ([0.41, 0.02], 0.0)
        );
        // A floor foot whose toe is 1 cm into the box footprint (facing it): moved back until
        // its sole's front (3.2 cm past the toe point) keeps the 2 cm margin from the face.
        let (pin, h) = plant(&ground, [0.41, 0.0], 0.0, 0.0);
        assert_eq!(h, 0.0);
        assert!(pin[0] <= 0.4 - 0.032 - PLANT_MARGIN_M + 1e-9, "{pin:?}");
        assert!(pin[0] > 0.4 - 0.032 - PLANT_MARGIN_M - 0.01, "{pin:?}");
        assert!(pin[1].abs() < 1e-9, "{pin:?}");
        // A human toe at the box top's height stands on it, heel overhanging the near face.
        assert_eq!(plant(&ground, [0.45, 0.0], 0.29, 0.0), ([0.45, 0.0], 0.3));
        // A floor foot deep inside the footprint would need a longer move than the 0.3 m step
        // up: it stands on the top where it is.
        assert_eq!(plant(&ground, [0.7, 0.0], 0.0, 0.0), ([0.7, 0.0], 0.3));
        // On the log (axis 0.1 m high, radius 0.1 m along x from 0.3 m), a sole off its crest
        // rests on the highest point of the log under it.
        let log = Ground::new(Scene::default_for(Task::LogWalk), Placement::IDENTITY);
        let (pin, h) = plant(&log, [1.0, 0.03], 0.2, 0.0);
        assert_eq!(pin, [1.0, 0.03]);
        assert!(
            (h - (0.1 + (0.01f64 - 0.012 * 0.012).sqrt())).abs() < 1e-9,
            "{h}"
        );
        // A swing whose toe passes 1 cm outside the box's side keeps its sole off it; a swing
        // above the top is left alone.
        let t = swing_clear(&ground, [0.7, -0.41, 0.05], core::f64::consts::FRAC_PI_2);
        assert!(
            t[1] <= -0.4 - 0.018 - PLANT_MARGIN_M + 1e-9 && t[2] == 0.05,
            "{t:?}"
        );
        assert_eq!(
            swing_clear(&ground, [0.7, -0.41, 0.35], 0.0),
            [0.7, -0.41, 0.35]
        );
        // The ground seen through a placement: a point of the retargeting frame is looked up
        // where the placement puts it.
        let turned = Ground::new(
            Scene::default_for(Task::BoxJump),
            Placement {
                yaw_rad: core::f64::consts::FRAC_PI_2,
                translation_m: [0.7, 0.0, 0.0],
            },
        );
        assert_eq!(turned.surface_m([0.0, 0.0]), (0.3, "box top"));
        assert_eq!(turned.surface_m([0.0, 0.35]).1, "floor");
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
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn the_real_gvhmr_clip_retargets_within_the_quality_bounds() {
        let p = crate::shared_motion("tennis_hmr4d_results.npz");
        let (k, _) = crate::npz::read(&p)
            .unwrap()
            .to_keypoints("tennis")
            .unwrap();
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
