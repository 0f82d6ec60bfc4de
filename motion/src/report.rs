//! Retargeting quality, measured: IK position error of the mapped bodies, joint-limit
//! violations, foot penetration, foot sliding during contact, joint-speed peaks and root jerk,
//! per frame and summarised, as a table and as JSON.

use std::fmt::Write as _;

use g1_model::{JOINTS, NUM_JOINTS};
use serde::Serialize;

use crate::Reference;
use crate::ik::Config;
use crate::retarget::{
    BODY_MAP, ChainScales, Placement, Retargeted, joint_limit_violations, lowest_sole_z,
};

/// Mean and maximum of a quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Maximum.
    pub max: f64,
}

impl Stat {
    fn of(v: &[f64]) -> Stat {
        let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if finite.is_empty() {
            return Stat {
                mean: 0.0,
                max: 0.0,
            };
        }
        Stat {
            mean: finite.iter().sum::<f64>() / finite.len() as f64,
            max: finite.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// IK error of one mapped body.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BodyError {
    /// Human keypoint → G1 body.
    pub mapping: String,
    /// Position error over the clip, mm.
    pub error_mm: Stat,
}

/// Per-frame series (for plots).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PerFrame {
    /// Mean IK position error of the mapped bodies, mm (empty without IK).
    pub ik_error_mm: Vec<f64>,
    /// Depth of the lowest sole point below the floor, mm (0 when above).
    pub penetration_mm: Vec<f64>,
    /// Horizontal foot displacement from the previous frame while in contact in both, mm
    /// (the larger of the two feet; NaN when neither foot is planted).
    pub slide_mm: Vec<f64>,
    /// Largest joint speed, rad/s.
    pub max_joint_speed_rad_s: Vec<f64>,
    /// Root (pelvis) jerk magnitude, m/s³ (third difference; NaN for the last three frames).
    pub root_jerk_m_s3: Vec<f64>,
    /// Feet in contact.
    pub contact: Vec<[bool; 2]>,
}

/// The quality report of a reference motion.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Where the motion came from.
    pub source: String,
    /// Frames.
    pub frames: usize,
    /// Frame rate, frames/s.
    pub fps: f64,
    /// Scale factors (retargeted motions only).
    pub scales: Option<ChainScales>,
    /// Placement in the scene (retargeted motions only).
    pub placement: Option<Placement>,
    /// Per-frame mean IK position error of the mapped bodies, mm: mean and max over frames.
    pub ik_position_error_mm: Option<Stat>,
    /// The largest single body error in any frame, mm.
    pub ik_position_error_worst_mm: Option<f64>,
    /// Per mapped body.
    pub ik_error_by_body: Vec<BodyError>,
    /// Joint values outside their range (frames × joints); must be 0.
    pub joint_limit_violations: usize,
    /// Deepest sole point below the floor over the clip, mm.
    pub foot_penetration_max_mm: f64,
    /// Height of a planted foot's lowest sole point above the floor, mm (floating feet).
    pub planted_foot_height_mm: Stat,
    /// Foot sliding while in contact, mm per frame.
    pub foot_slide_mm_per_frame: Stat,
    /// Frames with at least one foot in contact.
    pub contact_frames: [usize; 2],
    /// Largest joint speed, rad/s, and the joint.
    pub joint_speed_peak_rad_s: f64,
    /// The joint with the largest speed.
    pub joint_speed_peak_joint: String,
    /// Root jerk, m/s³.
    pub root_jerk_m_s3: Stat,
    /// Frames lifted by the no-penetration fix, and the largest lift, mm.
    pub lifted_frames: usize,
    /// The largest lift, mm.
    pub lift_max_mm: f64,
    /// Per-frame series.
    pub per_frame: PerFrame,
}

fn config(f: &crate::RefFrame) -> Config {
    Config {
        pelvis_in_world_m: f.pelvis_in_world_m,
        pelvis_quat_wxyz: f.pelvis_quat_wxyz,
        q_rad: f.q_rad,
    }
}

/// Lowest sole point of one foot above the floor, m.
fn sole_height(c: &Config, foot_body: &str) -> f64 {
    let frames = c.body_frames();
    g1_model::body_index(foot_body).map_or(f64::NAN, |b| {
        let f = frames[b];
        crate::retarget::SOLE_POINTS_IN_FOOT_M
            .iter()
            .map(|p| f.pos_m[2] + g1_model::contract::rotate(&f.quat_wxyz, p)[2])
            .fold(f64::INFINITY, f64::min)
    })
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Report {
    /// Measure a reference alone (an imported CSV: no IK terms).
    pub fn of_reference(r: &Reference) -> Report {
        let n = r.frames.len();
        let penetration_mm: Vec<f64> = r
            .frames
            .iter()
            .map(|f| (-lowest_sole_z(&config(f))).max(0.0) * 1e3)
            .collect();
        let slide_mm: Vec<f64> = (0..n)
            .map(|k| {
                if k == 0 {
                    return f64::NAN;
                }
                let (a, b) = (&r.frames[k - 1], &r.frames[k]);
                let mut worst = f64::NAN;
                for (side, body) in [(0, 4), (1, 5)] {
                    if a.foot_contact[side] && b.foot_contact[side] {
                        let pa = a.bodies_in_world_m[body];
                        let pb = b.bodies_in_world_m[body];
                        let d = ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt() * 1e3;
                        worst = if worst.is_nan() { d } else { worst.max(d) };
                    }
                }
                worst
            })
            .collect();
        let mut peak = (0.0f64, 0usize);
        let max_joint_speed_rad_s: Vec<f64> = r
            .frames
            .iter()
            .map(|f| {
                let mut m = 0.0f64;
                for j in 0..NUM_JOINTS {
                    let v = f.dq_rad_s[j].abs();
                    if v > peak.0 {
                        peak = (v, j);
                    }
                    m = m.max(v);
                }
                m
            })
            .collect();
        let fps3 = r.fps.powi(3);
        let root_jerk_m_s3: Vec<f64> = (0..n)
            .map(|k| {
                if k + 3 >= n {
                    return f64::NAN;
                }
                let p = |i: usize| r.frames[i].pelvis_in_world_m;
                let j: [f64; 3] = core::array::from_fn(|c| {
                    (p(k + 3)[c] - 3.0 * p(k + 2)[c] + 3.0 * p(k + 1)[c] - p(k)[c]) * fps3
                });
                (j[0] * j[0] + j[1] * j[1] + j[2] * j[2]).sqrt()
            })
            .collect();
        let mut planted = Vec::new();
        for f in &r.frames {
            let c = config(f);
            for (side, body) in [(0, "left_ankle_roll_link"), (1, "right_ankle_roll_link")] {
                if f.foot_contact[side] {
                    planted.push(sole_height(&c, body) * 1e3);
                }
            }
        }
        let slides: Vec<f64> = slide_mm.iter().copied().filter(|x| x.is_finite()).collect();
        Report {
            source: r.source.clone(),
            frames: n,
            fps: r.fps,
            scales: None,
            placement: None,
            ik_position_error_mm: None,
            ik_position_error_worst_mm: None,
            ik_error_by_body: Vec::new(),
            joint_limit_violations: joint_limit_violations(r),
            foot_penetration_max_mm: penetration_mm.iter().copied().fold(0.0, f64::max),
            planted_foot_height_mm: Stat::of(&planted),
            foot_slide_mm_per_frame: Stat::of(&slides),
            contact_frames: [0, 1].map(|s| r.frames.iter().filter(|f| f.foot_contact[s]).count()),
            joint_speed_peak_rad_s: peak.0,
            joint_speed_peak_joint: JOINTS[peak.1].name.into(),
            root_jerk_m_s3: Stat::of(&root_jerk_m_s3),
            lifted_frames: 0,
            lift_max_mm: 0.0,
            per_frame: PerFrame {
                ik_error_mm: Vec::new(),
                penetration_mm,
                slide_mm,
                max_joint_speed_rad_s,
                root_jerk_m_s3,
                contact: r.frames.iter().map(|f| f.foot_contact).collect(),
            },
        }
    }

    /// Measure a retargeting result (adds the IK terms).
    pub fn of_retarget(rt: &Retargeted) -> Report {
        let mut rep = Report::of_reference(&rt.reference);
        let per_frame: Vec<f64> = rt
            .targets_m
            .iter()
            .zip(&rt.achieved_m)
            .map(|(t, a)| {
                t.iter().zip(a).map(|(t, a)| dist(*t, *a)).sum::<f64>() / BODY_MAP.len() as f64
                    * 1e3
            })
            .collect();
        rep.ik_error_by_body = BODY_MAP
            .iter()
            .enumerate()
            .map(|(m, map)| {
                let e: Vec<f64> = rt
                    .targets_m
                    .iter()
                    .zip(&rt.achieved_m)
                    .map(|(t, a)| dist(t[m], a[m]) * 1e3)
                    .collect();
                BodyError {
                    mapping: format!("{} → {}", map.keypoint.name(), map.body),
                    error_mm: Stat::of(&e),
                }
            })
            .collect();
        rep.ik_position_error_worst_mm = Some(
            rep.ik_error_by_body
                .iter()
                .map(|b| b.error_mm.max)
                .fold(0.0, f64::max),
        );
        rep.ik_position_error_mm = Some(Stat::of(&per_frame));
        rep.per_frame.ik_error_mm = per_frame;
        rep.scales = Some(rt.scales);
        rep.placement = Some(rt.placement);
        rep.lifted_frames = rt.lift_m.iter().filter(|l| **l > 0.0).count();
        rep.lift_max_mm = rt.lift_m.iter().copied().fold(0.0, f64::max) * 1e3;
        rep
    }

    /// A printable table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let mut line = |k: &str, v: String| {
            let _ = writeln!(s, "  {k:<38} {v}");
        };
        line("source", self.source.clone());
        line(
            "frames",
            format!(
                "{} at {} fps ({:.2} s)",
                self.frames,
                self.fps,
                (self.frames.max(1) - 1) as f64 / self.fps
            ),
        );
        if let Some(sc) = self.scales {
            line(
                "scale legs / torso / arms",
                format!("{:.3} / {:.3} / {:.3}", sc.legs, sc.torso, sc.arms),
            );
        }
        if let Some(e) = self.ik_position_error_mm {
            line(
                "IK position error, mm (mean / max)",
                format!(
                    "{:.1} / {:.1} (worst body {:.1})",
                    e.mean,
                    e.max,
                    self.ik_position_error_worst_mm.unwrap_or(0.0)
                ),
            );
            for b in &self.ik_error_by_body {
                line(
                    &format!("  {}", b.mapping),
                    format!("{:.1} / {:.1}", b.error_mm.mean, b.error_mm.max),
                );
            }
        }
        line(
            "joint-limit violations",
            self.joint_limit_violations.to_string(),
        );
        line(
            "foot penetration max, mm",
            format!("{:.2}", self.foot_penetration_max_mm),
        );
        line(
            "planted sole height, mm (mean / max)",
            format!(
                "{:.2} / {:.2}",
                self.planted_foot_height_mm.mean, self.planted_foot_height_mm.max
            ),
        );
        line(
            "foot slide in contact, mm/frame",
            format!(
                "{:.2} mean / {:.2} max",
                self.foot_slide_mm_per_frame.mean, self.foot_slide_mm_per_frame.max
            ),
        );
        line(
            "contact frames left / right",
            format!("{} / {}", self.contact_frames[0], self.contact_frames[1]),
        );
        line(
            "joint speed peak, rad/s",
            format!(
                "{:.2} ({})",
                self.joint_speed_peak_rad_s, self.joint_speed_peak_joint
            ),
        );
        line(
            "root jerk, m/s³ (mean / max)",
            format!(
                "{:.1} / {:.1}",
                self.root_jerk_m_s3.mean, self.root_jerk_m_s3.max
            ),
        );
        line(
            "no-penetration lifts",
            format!(
                "{} frames, max {:.1} mm",
                self.lifted_frames, self.lift_max_mm
            ),
        );
        s
    }
}
