//! Retargeting quality, measured: IK position error of the mapped bodies, joint-limit
//! violations, foot penetration, foot sliding during contact, joint-speed peaks and root jerk,
//! per frame and summarised, as a table and as JSON.
//!
//! Heights (penetration, planted sole height) are measured above the support surface under
//! each sole point — the floor, or the scene's box top, log or hand patch
//! ([`crate::retarget::Ground`]) — and the report counts on which surface the planted feet
//! stood. Without a scene ([`Report::of_reference`]) the support is the floor at z = 0.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use g1_model::{JOINTS, NUM_JOINTS};
use serde::Serialize;

use crate::Reference;
use crate::ik::Config;
use crate::retarget::{
    BODY_MAP, ChainScales, Ground, Placement, Retargeted, SOLE_POINTS_IN_FOOT_M,
    joint_limit_violations, lowest_sole_clearance_m, sole_points_in_world_m,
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
    /// Depth of the deepest sole point below the support under it, mm (0 when above).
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
    /// The scene whose surfaces heights are measured above (its task's name; `flat`: the floor
    /// at z = 0 only).
    pub scene: String,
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
    /// Deepest sole point below the support under it over the clip, mm.
    pub foot_penetration_max_mm: f64,
    /// Height of a planted foot's lowest sole point above the support under that point, mm
    /// (floating feet).
    pub planted_foot_height_mm: Stat,
    /// Planted foot-frames (a frame with both feet planted counts twice) by the surface the
    /// foot stood on: the surface under its lowest sole point relative to the support (`floor`,
    /// `box top`, `log top`, `patch top`).
    pub planted_frames_by_surface: BTreeMap<String, usize>,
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

/// Per foot (left, right), the smallest height of a sole point above the support under it, m,
/// and the name of that support.
fn sole_clearance(c: &Config, ground: &Ground) -> [(f64, &'static str); 2] {
    let points = sole_points_in_world_m(c);
    let n = SOLE_POINTS_IN_FOOT_M.len();
    [0, 1].map(|side| {
        points[side * n..(side + 1) * n]
            .iter()
            .map(|p| {
                let (h, name) = ground.surface_m([p[0], p[1]]);
                (p[2] - h, name)
            })
            .fold(
                (f64::INFINITY, "floor"),
                |a, b| if b.0 < a.0 { b } else { a },
            )
    })
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Report {
    /// Measure a reference alone (an imported CSV: no IK terms) above the flat floor.
    pub fn of_reference(r: &Reference) -> Report {
        Report::of_reference_on(r, &Ground::FLAT)
    }

    /// Measure a reference alone above `ground`'s surfaces (a reference placed in a scene:
    /// `Ground::new(scene, Placement::IDENTITY)`).
    pub fn of_reference_on(r: &Reference, ground: &Ground) -> Report {
        let n = r.frames.len();
        let penetration_mm: Vec<f64> = r
            .frames
            .iter()
            .map(|f| (-lowest_sole_clearance_m(&config(f), ground)).max(0.0) * 1e3)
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
        let mut planted_frames_by_surface = BTreeMap::new();
        for f in &r.frames {
            if !(f.foot_contact[0] || f.foot_contact[1]) {
                continue;
            }
            let clearance = sole_clearance(&config(f), ground);
            for (side, (height_m, surface)) in clearance.iter().enumerate() {
                if f.foot_contact[side] {
                    planted.push(height_m * 1e3);
                    *planted_frames_by_surface
                        .entry((*surface).to_string())
                        .or_insert(0) += 1;
                }
            }
        }
        let slides: Vec<f64> = slide_mm.iter().copied().filter(|x| x.is_finite()).collect();
        Report {
            source: r.source.clone(),
            frames: n,
            fps: r.fps,
            scene: ground.scene.task().to_string(),
            scales: None,
            placement: None,
            ik_position_error_mm: None,
            ik_position_error_worst_mm: None,
            ik_error_by_body: Vec::new(),
            joint_limit_violations: joint_limit_violations(r),
            foot_penetration_max_mm: penetration_mm.iter().copied().fold(0.0, f64::max),
            planted_foot_height_mm: Stat::of(&planted),
            planted_frames_by_surface,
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

    /// Measure a retargeting result (adds the IK terms), above the surfaces it was grounded on
    /// ([`Retargeted::ground`]).
    pub fn of_retarget(rt: &Retargeted) -> Report {
        let mut rep = Report::of_reference_on(&rt.reference, &rt.ground);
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
        line("scene", self.scene.clone());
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
            "planted feet on (foot-frames)",
            if self.planted_frames_by_surface.is_empty() {
                "none".into()
            } else {
                self.planted_frames_by_surface
                    .iter()
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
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

#[cfg(test)]
mod tests {
    use super::*;
    use g1_model::mjcf::{Scene, Task};

    #[test]
    fn heights_are_measured_above_the_surface_under_the_feet() {
        // The synthetic crouch stands with both feet planted on the floor at the origin.
        let on_floor = crate::synthetic::crouch(1.0, 0.1, 30.0).unwrap();
        let flat = Report::of_reference(&on_floor);
        assert_eq!(flat.scene, "flat");
        assert_eq!(
            flat.planted_frames_by_surface,
            BTreeMap::from([("floor".to_string(), 2 * on_floor.frames.len())])
        );
        // The same motion raised 0.3 m and moved onto the box-jump scene's box (x 0.4–1.0 m).
        let mut on_box = on_floor.clone();
        for f in &mut on_box.frames {
            f.pelvis_in_world_m[0] += 0.7;
            f.pelvis_in_world_m[2] += 0.3;
            for b in &mut f.bodies_in_world_m {
                b[0] += 0.7;
                b[2] += 0.3;
            }
        }
        let ground = Ground::new(Scene::default_for(Task::BoxJump), Placement::IDENTITY);
        let boxed = Report::of_reference_on(&on_box, &ground);
        assert_eq!(boxed.scene, "box-jump");
        assert_eq!(
            boxed.planted_frames_by_surface,
            BTreeMap::from([("box top".to_string(), 2 * on_box.frames.len())])
        );
        let same = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(same(
            boxed.planted_foot_height_mm.mean,
            flat.planted_foot_height_mm.mean
        ));
        assert!(same(
            boxed.foot_penetration_max_mm,
            flat.foot_penetration_max_mm
        ));
        // Measured above z = 0, the feet on the box float 0.3 m; lowered by 5 cm into the box,
        // they penetrate its top by 5 cm.
        assert!(Report::of_reference(&on_box).planted_foot_height_mm.mean > 299.0);
        for f in &mut on_box.frames {
            f.pelvis_in_world_m[2] -= 0.05;
        }
        let sunk = Report::of_reference_on(&on_box, &ground);
        assert!(
            (sunk.foot_penetration_max_mm - 50.0 - flat.foot_penetration_max_mm).abs() < 1e-6,
            "{}",
            sunk.foot_penetration_max_mm
        );
        let table = boxed.table();
        assert!(table.contains("box top 62"), "{table}");
    }
}
