//! # motion: reference motions for the G1
//!
//! [`Reference`] is what the tracker follows and the runtime's reference block reads: per frame
//! the pelvis pose (position in the world, quaternion **wxyz**), the 29 joint angles in motor
//! order, their velocities, the body positions the tracking reward needs (pelvis, torso, both
//! palms, both feet, from the G1's forward kinematics) and foot-contact labels, at a stated frame
//! rate. It is stored in a versioned, checksummed file ([`Reference::save`], [`Reference::load`]),
//! and converts to and from the 36-column G1 CSV that other pipelines exchange ([`csv`]).

pub mod align;
pub mod bvh;
pub mod csv;
pub mod human;
pub mod ik;
pub mod npz;
pub mod pt;
pub mod report;
pub mod retarget;
pub mod rotation;
pub mod smpl;
pub mod synthetic;

use std::path::Path;

use g1_model::kinematics::{Frame, body_frames, site_position};
use g1_model::{LEFT_FOOT, LEFT_PALM, NUM_JOINTS, RIGHT_FOOT, RIGHT_PALM, body_index};
use serde::{Deserialize, Serialize};

/// File magic of a reference file.
pub const MAGIC: [u8; 8] = *b"TRACCREF";
/// Reference file format version.
pub const FORMAT_VERSION: u32 = 1;

/// Errors reading or building a motion; each names the file and what is wrong where.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// An I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Malformed content.
    #[error("{path}: {location}: {message}")]
    Format {
        /// The file (or `<memory>`).
        path: String,
        /// Where: a line, frame, field or header part.
        location: String,
        /// What is wrong.
        message: String,
    },
}

pub(crate) fn format_error(
    path: &str,
    location: impl Into<String>,
    message: impl Into<String>,
) -> MotionError {
    MotionError::Format {
        path: path.into(),
        location: location.into(),
        message: message.into(),
    }
}

/// A whole-body pose: pelvis position in the world (m), pelvis quaternion (**wxyz**), the 29
/// joint angles in motor order (rad).
pub type Pose = ([f64; 3], [f64; 4], [f64; NUM_JOINTS]);

/// Bodies whose positions the reference carries, in this order.
pub const TRACKED_BODIES: [&str; 6] = [
    "pelvis",
    "torso",
    "left_palm",
    "right_palm",
    "left_foot",
    "right_foot",
];

/// One frame of a reference motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RefFrame {
    /// Pelvis origin in the world (Z-up), m.
    pub pelvis_in_world_m: [f64; 3],
    /// Pelvis orientation in the world, quaternion **wxyz**, unit norm.
    pub pelvis_quat_wxyz: [f64; 4],
    /// Joint angles, motor order, rad.
    pub q_rad: [f64; NUM_JOINTS],
    /// Joint velocities, motor order, rad/s.
    pub dq_rad_s: [f64; NUM_JOINTS],
    /// World positions of [`TRACKED_BODIES`], m.
    pub bodies_in_world_m: [[f64; 3]; 6],
    /// Left and right foot in contact with the ground.
    pub foot_contact: [bool; 2],
}

impl RefFrame {
    /// What the observation's reference block compares the robot with: the pelvis pose and
    /// the hands and feet ([`TRACKED_BODIES`] 2–5), in the world frame. The trainer and the
    /// runtime both build their reference targets here.
    pub fn targets(&self) -> g1_model::contract::ReferenceTargets {
        let b = &self.bodies_in_world_m;
        g1_model::contract::ReferenceTargets {
            root_in_world_m: self.pelvis_in_world_m,
            root_quat_wxyz: self.pelvis_quat_wxyz,
            hands_feet_in_world_m: [b[2], b[3], b[4], b[5]],
            q_rad: self.q_rad,
            dq_rad_s: self.dq_rad_s,
        }
    }
}

/// A reference motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Frame rate, frames/s.
    pub fps: f64,
    /// Where it came from (file name, pipeline).
    pub source: String,
    /// The frames.
    pub frames: Vec<RefFrame>,
}

/// Foot-contact labelling from the motion itself: a foot is in contact when its sole site is
/// within `height_m` of the ground and moves slower than `speed_m_s` horizontally.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactRule {
    /// Height threshold of the foot site, m.
    pub height_m: f64,
    /// Horizontal speed threshold, m/s.
    pub speed_m_s: f64,
}

impl Default for ContactRule {
    fn default() -> Self {
        ContactRule {
            height_m: 0.03,
            speed_m_s: 0.3,
        }
    }
}

fn normalise(q: [f64; 4]) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// World positions of the tracked bodies for a pose.
pub fn tracked_bodies(
    pelvis_in_world_m: [f64; 3],
    pelvis_quat_wxyz: [f64; 4],
    q_rad: &[f64; NUM_JOINTS],
) -> [[f64; 3]; 6] {
    let frames = body_frames(
        &Frame {
            pos_m: pelvis_in_world_m,
            quat_wxyz: pelvis_quat_wxyz,
        },
        q_rad,
    );
    let torso = body_index("torso_link").map_or(pelvis_in_world_m, |i| frames[i].pos_m);
    let site = |s| site_position(&frames, s).unwrap_or(pelvis_in_world_m);
    [
        pelvis_in_world_m,
        torso,
        site(&LEFT_PALM),
        site(&RIGHT_PALM),
        site(&LEFT_FOOT),
        site(&RIGHT_FOOT),
    ]
}

impl Reference {
    /// Build a reference from poses (pelvis position, pelvis quaternion wxyz, joint angles):
    /// quaternions are normalised, joint velocities are central differences (one-sided at the
    /// ends), body positions come from forward kinematics, contacts from `rule`.
    pub fn from_poses(
        fps: f64,
        source: &str,
        poses: &[Pose],
        rule: ContactRule,
    ) -> Result<Reference, MotionError> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(format_error(
                source,
                "fps",
                format!("{fps} is not a positive frame rate"),
            ));
        }
        if poses.is_empty() {
            return Err(format_error(source, "frames", "no frames"));
        }
        let n = poses.len();
        let mut frames = Vec::with_capacity(n);
        for (k, (p, quat, q)) in poses.iter().enumerate() {
            let norm2: f64 = quat.iter().map(|x| x * x).sum();
            if !(norm2.is_finite() && norm2 > 1e-12) {
                return Err(format_error(
                    source,
                    format!("frame {k}"),
                    "root quaternion has zero or non-finite norm",
                ));
            }
            if let Some(i) = p.iter().chain(q.iter()).position(|x| !x.is_finite()) {
                return Err(format_error(
                    source,
                    format!("frame {k}"),
                    format!("non-finite value at column {i} of root position / joints"),
                ));
            }
            let quat = normalise(*quat);
            frames.push(RefFrame {
                pelvis_in_world_m: *p,
                pelvis_quat_wxyz: quat,
                q_rad: *q,
                dq_rad_s: [0.0; NUM_JOINTS],
                bodies_in_world_m: tracked_bodies(*p, quat, q),
                foot_contact: [false; 2],
            });
        }
        for k in 0..n {
            let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
            let dt = (b - a) as f64 / fps;
            if dt > 0.0 {
                frames[k].dq_rad_s = core::array::from_fn(|i| (poses[b].2[i] - poses[a].2[i]) / dt);
            }
            for (side, body) in [(0, 4), (1, 5)] {
                let pa = frames[a].bodies_in_world_m[body];
                let pb = frames[b].bodies_in_world_m[body];
                let speed = if dt > 0.0 {
                    ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt() / dt
                } else {
                    0.0
                };
                let z = frames[k].bodies_in_world_m[body][2];
                frames[k].foot_contact[side] = z < rule.height_m && speed < rule.speed_m_s;
            }
        }
        Ok(Reference {
            fps,
            source: source.into(),
            frames,
        })
    }

    /// The reference at time `t_s` (clamped to the clip): positions, joint angles and
    /// velocities interpolated linearly between the neighbouring frames, the pelvis quaternion
    /// by normalised linear interpolation (sign-aligned), contacts from the nearer frame.
    pub fn sample(&self, t_s: f64) -> RefFrame {
        let n = self.frames.len();
        let x = (t_s * self.fps).clamp(0.0, (n - 1) as f64);
        let k = (x.floor() as usize).min(n - 1);
        let (a, b) = (&self.frames[k], &self.frames[(k + 1).min(n - 1)]);
        let u = x - k as f64;
        if u == 0.0 {
            return *a;
        }
        let lerp = |p: f64, q: f64| p + u * (q - p);
        let lerp3 = |p: [f64; 3], q: [f64; 3]| core::array::from_fn(|i| lerp(p[i], q[i]));
        let dot: f64 = (0..4)
            .map(|i| a.pelvis_quat_wxyz[i] * b.pelvis_quat_wxyz[i])
            .sum();
        let sign = if dot < 0.0 { -1.0 } else { 1.0 };
        RefFrame {
            pelvis_in_world_m: lerp3(a.pelvis_in_world_m, b.pelvis_in_world_m),
            pelvis_quat_wxyz: normalise(core::array::from_fn(|i| {
                lerp(a.pelvis_quat_wxyz[i], sign * b.pelvis_quat_wxyz[i])
            })),
            q_rad: core::array::from_fn(|i| lerp(a.q_rad[i], b.q_rad[i])),
            dq_rad_s: core::array::from_fn(|i| lerp(a.dq_rad_s[i], b.dq_rad_s[i])),
            bodies_in_world_m: core::array::from_fn(|i| {
                lerp3(a.bodies_in_world_m[i], b.bodies_in_world_m[i])
            }),
            foot_contact: if u < 0.5 {
                a.foot_contact
            } else {
                b.foot_contact
            },
        }
    }

    /// Pelvis velocity at `t_s` by central differences of [`Reference::sample`] over one frame:
    /// linear in the world frame (m/s) and angular in the pelvis frame (rad/s), as MuJoCo's
    /// free joint stores them.
    pub fn root_velocity(&self, t_s: f64) -> ([f64; 3], [f64; 3]) {
        let h = 0.5 / self.fps;
        let (t0, t1) = ((t_s - h).max(0.0), (t_s + h).min(self.duration_s()));
        let dt = t1 - t0;
        if dt <= 0.0 {
            return ([0.0; 3], [0.0; 3]);
        }
        let (a, b) = (self.sample(t0), self.sample(t1));
        let lin = core::array::from_fn(|i| (b.pelvis_in_world_m[i] - a.pelvis_in_world_m[i]) / dt);
        // q_b = q_a ⊗ exp(ω_body dt): ω_body = log(q_a⁻¹ ⊗ q_b) / dt.
        let rel = g1_model::kinematics::quat_mul(
            &rotation::conj(a.pelvis_quat_wxyz),
            &b.pelvis_quat_wxyz,
        );
        let aa = rotation::axis_angle_from_quat(rel);
        (lin, aa.map(|x| x / dt))
    }

    /// Duration, s (time of the last frame).
    pub fn duration_s(&self) -> f64 {
        self.frames.len().saturating_sub(1) as f64 / self.fps
    }

    /// Serialise: magic, format version, body length, postcard body, CRC-32 of the body.
    pub fn to_bytes(&self) -> Result<Vec<u8>, MotionError> {
        let body = postcard::to_stdvec(self)
            .map_err(|e| format_error("<memory>", "body", e.to_string()))?;
        let mut out = Vec::with_capacity(body.len() + 20);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(body.len() as u32).to_le_bytes());
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
        Ok(out)
    }

    /// Parse a reference file's bytes; `name` is used in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Reference, MotionError> {
        let u32_at = |at: usize, what: &str| -> Result<u32, MotionError> {
            bytes
                .get(at..at + 4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .ok_or_else(|| format_error(name, what, "file is truncated"))
        };
        if bytes.get(..8) != Some(&MAGIC[..]) {
            return Err(format_error(name, "magic", "not a tracc reference file"));
        }
        let version = u32_at(8, "format version")?;
        if version != FORMAT_VERSION {
            return Err(format_error(
                name,
                "format version",
                format!("{version}, this build reads {FORMAT_VERSION}"),
            ));
        }
        let len = u32_at(12, "body length")? as usize;
        let body = bytes.get(16..16 + len).ok_or_else(|| {
            format_error(
                name,
                "body",
                format!(
                    "file is truncated ({} of {len} bytes)",
                    bytes.len().saturating_sub(16)
                ),
            )
        })?;
        if u32_at(16 + len, "checksum")? != crc32fast::hash(body) {
            return Err(format_error(
                name,
                "checksum",
                "body does not match its CRC-32 (corrupt file)",
            ));
        }
        let r: Reference =
            postcard::from_bytes(body).map_err(|e| format_error(name, "body", e.to_string()))?;
        if !(r.fps.is_finite() && r.fps > 0.0) || r.frames.is_empty() {
            return Err(format_error(
                name,
                "fps / frames",
                "a reference needs a positive frame rate and at least one frame",
            ));
        }
        // The checksum only proves the body is what was written: a file written from NaN poses
        // (or by another tool) is refused here, not where the tracker or the runtime samples it.
        for (k, f) in r.frames.iter().enumerate() {
            let fields: [(&str, &[f64]); 5] = [
                ("pelvis_in_world_m", &f.pelvis_in_world_m),
                ("pelvis_quat_wxyz", &f.pelvis_quat_wxyz),
                ("q_rad", &f.q_rad),
                ("dq_rad_s", &f.dq_rad_s),
                ("bodies_in_world_m", f.bodies_in_world_m.as_flattened()),
            ];
            if let Some((field, _)) = fields
                .iter()
                .find(|(_, xs)| xs.iter().any(|x| !x.is_finite()))
            {
                return Err(format_error(
                    name,
                    format!("frame {k}"),
                    format!("non-finite value in `{field}`"),
                ));
            }
        }
        Ok(r)
    }

    /// Write a reference file atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<(), MotionError> {
        let io = |source| MotionError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        std::fs::write(&tmp, self.to_bytes()?).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Read a reference the pipeline exchanges: a tracc reference file, or a 36-column G1 CSV
    /// (`.csv`, any case) at 30 fps with the default contact rule.
    pub fn read_any(path: &Path) -> Result<Reference, MotionError> {
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            csv::read(path, 30.0, ContactRule::default())
        } else {
            Self::load(path)
        }
    }

    /// Read a reference file.
    pub fn load(path: &Path) -> Result<Reference, MotionError> {
        let bytes = std::fs::read(path).map_err(|source| MotionError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }
}

/// A file of `../shared/motion` for tests, or `None` (with a note) when it is absent.
#[cfg(test)]
pub(crate) fn shared_motion(file: &str) -> std::path::PathBuf {
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/motion")
        .join(file);
    // Tests that call this are compiled as ignored where the build found no clip
    // (`build/test_data.rs`); a clip that vanished since is a failure, not a pass.
    assert!(
        p.is_file(),
        "{} was present at build time and is gone",
        p.display()
    );
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use g1_model::pose;

    pub(crate) fn squat(frames: usize) -> Vec<Pose> {
        (0..frames)
            .map(|k| {
                let s = (k as f64 / frames as f64 * std::f64::consts::PI).sin();
                let mut q = pose::DEFAULT_STANDING.q_rad;
                for leg in [0, 6] {
                    q[leg] -= 0.4 * s; // hip pitch
                    q[leg + 3] += 0.8 * s; // knee
                    q[leg + 4] -= 0.4 * s; // ankle pitch
                }
                (
                    [0.01 * k as f64, 0.0, 0.7842 - 0.1 * s],
                    [1.0, 0.0, 0.0, 0.0],
                    q,
                )
            })
            .collect()
    }

    #[test]
    fn builds_bodies_velocities_and_contacts() {
        let r = Reference::from_poses(
            30.0,
            "squat",
            &squat(60),
            ContactRule {
                height_m: 0.5,
                speed_m_s: 10.0,
            },
        )
        .unwrap();
        assert_eq!(r.frames.len(), 60);
        assert!((r.duration_s() - 59.0 / 30.0).abs() < 1e-12);
        let f = &r.frames[10];
        assert_eq!(f.bodies_in_world_m[0], f.pelvis_in_world_m);
        assert!(
            f.bodies_in_world_m[1][2] > f.pelvis_in_world_m[2],
            "torso above pelvis"
        );
        assert!(f.dq_rad_s[3] > 0.0, "knee bends in the first half");
        assert!(r.frames.iter().all(|f| f.foot_contact == [true, true]));
        let strict = Reference::from_poses(
            30.0,
            "squat",
            &squat(60),
            ContactRule {
                height_m: -1.0,
                speed_m_s: 10.0,
            },
        )
        .unwrap();
        assert!(
            strict
                .frames
                .iter()
                .all(|f| f.foot_contact == [false, false])
        );
    }

    #[test]
    fn file_round_trip_and_refusals() {
        let r = Reference::from_poses(30.0, "squat", &squat(20), ContactRule::default()).unwrap();
        let bytes = r.to_bytes().unwrap();
        assert_eq!(Reference::from_bytes(&bytes, "a.ref").unwrap(), r);
        let e = Reference::from_bytes(&bytes[..bytes.len() / 2], "cut.ref")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cut.ref") && e.contains("truncated"), "{e}");
        let mut bad = bytes.clone();
        bad[40] ^= 1;
        let e = Reference::from_bytes(&bad, "bad.ref")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.ref: checksum"), "{e}");
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert!(
            Reference::from_bytes(&v2, "v2.ref")
                .unwrap_err()
                .to_string()
                .contains("format version: 2")
        );
        assert!(Reference::from_poses(0.0, "x", &squat(2), ContactRule::default()).is_err());
        let mut nan = squat(3);
        nan[1].2[5] = f64::NAN;
        let e = Reference::from_poses(30.0, "x.csv", &nan, ContactRule::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("frame 1"), "{e}");
    }
}
