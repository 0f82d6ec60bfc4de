//! Synthetic G1 references made by driving the G1 model itself (no human in the loop): used to
//! test and benchmark the tracker on motions that are exactly feasible kinematically.

use g1_model::{NUM_JOINTS, body_index, pose};

use crate::ik::{self, Config, Target};
use crate::{ContactRule, MotionError, Pose, Reference, format_error};

/// A standing-to-crouch-and-back motion: both feet flat where they stand in the default pose,
/// the pelvis lowered by `depth_m` and raised again along a raised-cosine profile over
/// `duration_s`, pelvis and torso kept level, solved frame by frame with the G1 IK.
pub fn crouch(duration_s: f64, depth_m: f64, fps: f64) -> Result<Reference, MotionError> {
    if !(duration_s > 0.0 && fps > 0.0 && depth_m.is_finite() && (0.0..0.4).contains(&depth_m)) {
        return Err(format_error(
            "crouch",
            "parameters",
            format!("duration {duration_s} s, depth {depth_m} m, {fps} fps"),
        ));
    }
    let stand = Config {
        pelvis_in_world_m: pose::DEFAULT_STANDING.pelvis_in_world_m,
        pelvis_quat_wxyz: pose::DEFAULT_STANDING.pelvis_quat_wxyz,
        q_rad: pose::DEFAULT_STANDING.q_rad,
    };
    let frames0 = stand.body_frames();
    let body = |n: &str| body_index(n).ok_or_else(|| format_error("g1-model", n, "no such body"));
    let feet = [
        body("left_ankle_roll_link")?,
        body("right_ankle_roll_link")?,
    ];
    let (pelvis, torso) = (body("pelvis")?, body("torso_link")?);
    let n = (duration_s * fps).round() as usize + 1;
    let settings = ik::Settings::default();
    let mut prev = stand;
    let mut poses: Vec<Pose> = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 / fps;
        let s = 0.5 * (1.0 - (2.0 * core::f64::consts::PI * t / duration_s).cos());
        let mut p = stand.pelvis_in_world_m;
        p[2] -= depth_m * s;
        let mut targets: Vec<Target> = feet
            .iter()
            .map(|&b| Target {
                body: b,
                point_in_body_m: [0.0; 3],
                position: Some((frames0[b].pos_m, [10.0; 3])),
                orientation: Some((frames0[b].quat_wxyz, 10.0)),
                floor: None,
            })
            .collect();
        targets.push(Target {
            body: pelvis,
            point_in_body_m: [0.0; 3],
            position: Some((p, [10.0; 3])),
            orientation: Some((stand.pelvis_quat_wxyz, 10.0)),
            floor: None,
        });
        targets.push(Target {
            body: torso,
            point_in_body_m: [0.0; 3],
            position: None,
            orientation: Some((frames0[torso].quat_wxyz, 1.0)),
            floor: None,
        });
        let bounds = ik::joint_bounds(None, &settings);
        let out = ik::solve(
            &prev,
            &prev,
            &targets,
            &bounds,
            &ik::Settings {
                iterations: 50,
                ..settings
            },
        );
        prev = out.config;
        let c = out.config;
        let q: [f64; NUM_JOINTS] = c.q_rad;
        poses.push((c.pelvis_in_world_m, c.pelvis_quat_wxyz, q));
    }
    let mut r = Reference::from_poses(fps, "synthetic crouch", &poses, ContactRule::default())?;
    for f in &mut r.frames {
        f.foot_contact = [true, true];
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crouch_keeps_the_feet_planted_and_reaches_its_depth() {
        let r = crouch(2.5, 0.15, 30.0).unwrap();
        assert_eq!(r.frames.len(), 76);
        let z0 = r.frames[0].pelvis_in_world_m[2];
        let zmid = r.frames[37].pelvis_in_world_m[2];
        assert!((z0 - zmid - 0.15).abs() < 2e-3, "{z0} {zmid}");
        for f in &r.frames {
            for (k, b) in [4, 5].iter().enumerate() {
                let d = f.bodies_in_world_m[*b][0] - r.frames[0].bodies_in_world_m[*b][0];
                assert!(d.abs() < 2e-3, "foot {k} slid {d}");
            }
        }
        // Sampling between frames interpolates; velocities are finite and small at the ends.
        let mid = r.sample(0.5 / 30.0);
        assert!(
            mid.pelvis_in_world_m[2] <= z0
                && mid.pelvis_in_world_m[2] >= r.frames[1].pelvis_in_world_m[2]
        );
        let (lin, ang) = r.root_velocity(1.25);
        assert!(
            lin[2].abs() < 1e-2 && ang.iter().all(|w| w.abs() < 1e-3),
            "{lin:?} {ang:?}"
        );
        let (lin, _) = r.root_velocity(0.6);
        assert!(lin[2] < -0.05, "going down at 0.6 s: {lin:?}");
    }
}
