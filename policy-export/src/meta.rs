//! Metadata properties of an exported policy and their check against this build.
//!
//! Every exported file carries, as ONNX `metadata_props` (keys `tracc.*`): the file format, the
//! observation layout version and descriptor, the task, the joint names in motor order, the
//! default pose, kp / kd, action scales, the control period, input/output sizes, the tilt rule
//! the policy was trained under (the runtime applies it), the PoNR window and τ* when known. Numbers are written with Rust's shortest round-trip formatting, so the
//! check compares them exactly.

use g1_model::contract::{
    ACTION_DIM, LAYOUT_VERSION, Layout, RICH_LAYOUT_VERSION, ReferenceBlock, TiltRule,
};
use g1_model::task::Task;
use g1_model::{CONTROL_DT_S, JOINTS, NUM_JOINTS, pose};

/// Format tag of exported policies.
pub const FORMAT: &str = "tracc-policy/1";

/// The metadata of a policy file.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyMetadata {
    /// File format tag.
    pub format: String,
    /// Observation layout version.
    pub layout_version: u32,
    /// Observation layout descriptor.
    pub layout: String,
    /// Task name.
    pub task: String,
    /// Joint names in motor order.
    pub joint_names: Vec<String>,
    /// Default joint positions (the action offset), rad.
    pub default_q_rad: Vec<f64>,
    /// Motor stiffness per joint, N·m/rad.
    pub kp: Vec<f64>,
    /// Motor damping per joint, N·m·s/rad.
    pub kd: Vec<f64>,
    /// Action scale per joint, rad.
    pub action_scale: Vec<f64>,
    /// Control period, s.
    pub control_dt_s: f64,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub action_dim: usize,
    /// The tilt test the policy was trained under and the runtime applies
    /// ([`g1_model::contract::TiltRule`]).
    pub tilt_rule: TiltRule,
    /// PoNR window, s.
    pub ponr_window_s: Option<(f64, f64)>,
    /// Measured τ*, s.
    pub tau_star_s: Option<f64>,
    /// What the observation needs that a robot does not measure ([`NEED_PELVIS_POSITION`],
    /// [`NEED_LIN_VEL`]): the runtime refuses a backend that cannot supply them (a real G1
    /// supplies them only from a state estimator). Key `tracc.needs`; files without it need
    /// what their layout holds.
    pub needs: Vec<String>,
}

/// The observation holds the pelvis position in the world.
pub const NEED_PELVIS_POSITION: &str = "pelvis_in_world_m";
/// The observation holds the pelvis linear velocity.
pub const NEED_LIN_VEL: &str = "lin_vel_in_world_m_s";

/// What a layout's observation needs beyond the joints and the IMU: this build's proprio block
/// always holds the pelvis position and linear velocity (the reference block is relative to
/// them too).
pub fn needs_of(_layout: &Layout) -> Vec<String> {
    vec![NEED_PELVIS_POSITION.into(), NEED_LIN_VEL.into()]
}

/// How a file's metadata differs from what this build expects.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetaError {
    /// A key is missing.
    #[error("metadata key `{0}` is missing (not a tracc policy, or written by an older exporter)")]
    Missing(String),
    /// A value does not parse.
    #[error("metadata key `{key}`: cannot parse `{value}`")]
    Malformed {
        /// The key.
        key: String,
        /// Its value.
        value: String,
    },
    /// The bytes are not an ONNX model (protobuf `ModelProto`).
    #[error("not an ONNX model: {0}")]
    NotOnnx(String),
    /// A value differs from this build.
    #[error("{key} differs: file has {found}, this build expects {expected}")]
    Mismatch {
        /// What differs.
        key: String,
        /// The file's value.
        found: String,
        /// This build's value.
        expected: String,
    },
}

fn list(xs: &[f64]) -> String {
    xs.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

impl PolicyMetadata {
    /// The metadata this build writes for a task (the method's reference block).
    pub fn for_task(
        task: Task,
        ponr_window_s: Option<(f64, f64)>,
        tau_star_s: Option<f64>,
    ) -> PolicyMetadata {
        Self::for_layout(Layout::new(task), ponr_window_s, tau_star_s)
    }

    /// The metadata this build writes for a layout.
    pub fn for_layout(
        layout: Layout,
        ponr_window_s: Option<(f64, f64)>,
        tau_star_s: Option<f64>,
    ) -> PolicyMetadata {
        let task = layout.task;
        PolicyMetadata {
            format: FORMAT.into(),
            layout_version: layout.version(),
            layout: layout.descriptor(),
            task: task.name().into(),
            joint_names: JOINTS.iter().map(|j| j.name.to_string()).collect(),
            default_q_rad: pose::DEFAULT_STANDING.q_rad.to_vec(),
            kp: g1_model::kp_all().to_vec(),
            kd: g1_model::kd_all().to_vec(),
            action_scale: g1_model::action_scales().to_vec(),
            control_dt_s: CONTROL_DT_S,
            obs_dim: layout.obs_dim(),
            action_dim: ACTION_DIM,
            tilt_rule: TiltRule::for_task(task),
            ponr_window_s,
            tau_star_s,
            needs: needs_of(&layout),
        }
    }

    /// As `(key, value)` pairs.
    pub fn to_props(&self) -> Vec<(String, String)> {
        let mut v = vec![
            ("tracc.format", self.format.clone()),
            ("tracc.layout_version", self.layout_version.to_string()),
            ("tracc.layout", self.layout.clone()),
            ("tracc.task", self.task.clone()),
            ("tracc.joint_names", self.joint_names.join(",")),
            ("tracc.default_q_rad", list(&self.default_q_rad)),
            ("tracc.kp", list(&self.kp)),
            ("tracc.kd", list(&self.kd)),
            ("tracc.action_scale", list(&self.action_scale)),
            ("tracc.control_dt_s", self.control_dt_s.to_string()),
            ("tracc.obs_dim", self.obs_dim.to_string()),
            ("tracc.action_dim", self.action_dim.to_string()),
            ("tracc.tilt_rule", self.tilt_rule.name().to_string()),
        ];
        if let Some((a, b)) = self.ponr_window_s {
            v.push(("tracc.ponr_window_s", format!("{a},{b}")));
        }
        if let Some(t) = self.tau_star_s {
            v.push(("tracc.tau_star_s", t.to_string()));
        }
        v.push(("tracc.needs", self.needs.join(",")));
        v.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
    }

    /// Parse from properties (`get` returns a key's value).
    pub fn from_props(get: impl Fn(&str) -> Option<String>) -> Result<PolicyMetadata, MetaError> {
        let req = |k: &str| get(k).ok_or_else(|| MetaError::Missing(k.into()));
        let bad = |k: &str, v: &str| MetaError::Malformed {
            key: k.into(),
            value: v.into(),
        };
        let num = |k: &str| -> Result<f64, MetaError> {
            let v = req(k)?;
            v.parse().map_err(|_| bad(k, &v))
        };
        let count = |k: &str| -> Result<usize, MetaError> {
            let v = req(k)?;
            v.parse().map_err(|_| bad(k, &v))
        };
        let nums = |k: &str| -> Result<Vec<f64>, MetaError> {
            let v = req(k)?;
            v.split(',')
                .map(|t| t.parse().map_err(|_| bad(k, &v)))
                .collect()
        };
        // The format first: a file without it is not a tracc policy, and says so.
        let format = req("tracc.format")?;
        let version = req("tracc.layout_version")?;
        Ok(PolicyMetadata {
            format,
            layout_version: version
                .parse()
                .map_err(|_| bad("tracc.layout_version", &version))?,
            layout: req("tracc.layout")?,
            task: req("tracc.task")?,
            joint_names: req("tracc.joint_names")?
                .split(',')
                .map(str::to_string)
                .collect(),
            default_q_rad: nums("tracc.default_q_rad")?,
            kp: nums("tracc.kp")?,
            kd: nums("tracc.kd")?,
            action_scale: nums("tracc.action_scale")?,
            control_dt_s: num("tracc.control_dt_s")?,
            obs_dim: count("tracc.obs_dim")?,
            action_dim: count("tracc.action_dim")?,
            tilt_rule: {
                let v = req("tracc.tilt_rule")?;
                TiltRule::parse(&v).ok_or_else(|| bad("tracc.tilt_rule", &v))?
            },
            // Times the runtime releases at: finite, ≥ 0, the window ordered (a `NaN` would parse).
            ponr_window_s: match get("tracc.ponr_window_s") {
                None => None,
                Some(v) => Some(
                    g1_model::flags::window_s(&v).map_err(|_| bad("tracc.ponr_window_s", &v))?,
                ),
            },
            tau_star_s: match get("tracc.tau_star_s") {
                None => None,
                Some(v) => Some(
                    g1_model::flags::non_negative_s(&v).map_err(|_| bad("tracc.tau_star_s", &v))?,
                ),
            },
            needs: match get("tracc.needs") {
                Some(v) => v
                    .split(',')
                    .filter(|x| !x.is_empty())
                    .map(str::to_string)
                    .collect(),
                None => {
                    let task: Task = req("tracc.task")?
                        .parse()
                        .map_err(|_| bad("tracc.task", "unknown task"))?;
                    needs_of(&Layout::new(task))
                }
            },
        })
    }

    /// The metadata as an ONNX model's `metadata_props` ([`PolicyMetadata::to_props`]).
    pub fn to_onnx_props(&self) -> Vec<onnx_protobuf::StringStringEntryProto> {
        self.to_props()
            .into_iter()
            .map(|(key, value)| onnx_protobuf::StringStringEntryProto {
                key,
                value,
                ..Default::default()
            })
            .collect()
    }

    /// Read the metadata of a policy file's bytes without ONNX Runtime: decode the ONNX
    /// `ModelProto` (protobuf; nesting and lengths are bounded by rust-protobuf and the input)
    /// and parse its `metadata_props` ([`PolicyMetadata::from_props`]; of a key given twice the
    /// first counts). Only the metadata is read, not checked ([`PolicyMetadata::check`]) and not
    /// the graph: [`crate::OnnxPolicy::load`] stays the runtime's check of a file.
    pub fn from_onnx_bytes(bytes: &[u8]) -> Result<PolicyMetadata, MetaError> {
        use onnx_protobuf::Message;
        let model = onnx_protobuf::ModelProto::parse_from_bytes(bytes)
            .map_err(|e| MetaError::NotOnnx(e.to_string()))?;
        PolicyMetadata::from_props(|k| {
            model
                .metadata_props
                .iter()
                .find(|p| p.key == k)
                .map(|p| p.value.clone())
        })
    }

    /// Check against `g1-model` and the contract of this build. The order of checks puts the
    /// most fundamental difference first (format, layout version, joints, …).
    pub fn check(&self) -> Result<Layout, MetaError> {
        let mismatch = |key: &str, found: String, expected: String| MetaError::Mismatch {
            key: key.into(),
            found,
            expected,
        };
        if self.format != FORMAT {
            return Err(mismatch("format", self.format.clone(), FORMAT.into()));
        }
        let Some(block) = ReferenceBlock::of_version(self.layout_version) else {
            return Err(mismatch(
                "observation layout version",
                self.layout_version.to_string(),
                format!("{LAYOUT_VERSION} or {RICH_LAYOUT_VERSION}"),
            ));
        };
        let task: Task = self.task.parse().map_err(|_| MetaError::Malformed {
            key: "tracc.task".into(),
            value: self.task.clone(),
        })?;
        if self.joint_names.len() != NUM_JOINTS {
            return Err(mismatch(
                "joint count",
                format!("{} joints", self.joint_names.len()),
                format!("{NUM_JOINTS} joints (g1-model)"),
            ));
        }
        for (i, (name, j)) in self.joint_names.iter().zip(JOINTS.iter()).enumerate() {
            if name != j.name {
                return Err(mismatch(&format!("joint {i}"), name.clone(), j.name.into()));
            }
        }
        let expected = PolicyMetadata {
            tilt_rule: self.tilt_rule,
            needs: self.needs.clone(),
            ..PolicyMetadata::for_layout(
                Layout::with_reference(task, block),
                self.ponr_window_s,
                self.tau_star_s,
            )
        };
        if self.layout != expected.layout {
            let first = self
                .layout
                .split(';')
                .zip(expected.layout.split(';'))
                .find(|(a, b)| a != b)
                .map(|(a, b)| format!("first difference: file `{a}`, build `{b}`"))
                .unwrap_or_else(|| "different number of fields".into());
            return Err(mismatch(
                "observation layout",
                first,
                "this build's descriptor".into(),
            ));
        }
        for (key, got, want) in [
            (
                "default_q_rad",
                &self.default_q_rad,
                &expected.default_q_rad,
            ),
            ("kp", &self.kp, &expected.kp),
            ("kd", &self.kd, &expected.kd),
            ("action_scale", &self.action_scale, &expected.action_scale),
        ] {
            if got.len() != want.len() {
                return Err(mismatch(
                    key,
                    format!("{} values", got.len()),
                    format!("{} values", want.len()),
                ));
            }
            if let Some(i) = got
                .iter()
                .zip(want.iter())
                .position(|(a, b)| a.to_bits() != b.to_bits())
            {
                return Err(mismatch(
                    &format!("{key}[{i}] ({})", JOINTS[i].name),
                    got[i].to_string(),
                    want[i].to_string(),
                ));
            }
        }
        if self.control_dt_s != expected.control_dt_s {
            return Err(mismatch(
                "control_dt_s",
                self.control_dt_s.to_string(),
                expected.control_dt_s.to_string(),
            ));
        }
        if self.obs_dim != expected.obs_dim {
            return Err(mismatch(
                "obs_dim",
                self.obs_dim.to_string(),
                expected.obs_dim.to_string(),
            ));
        }
        if self.action_dim != expected.action_dim {
            return Err(mismatch(
                "action_dim",
                self.action_dim.to_string(),
                expected.action_dim.to_string(),
            ));
        }
        Ok(Layout::with_reference(task, block))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn props_round_trip_and_check() {
        let m = PolicyMetadata::for_task(Task::Handstand, Some((2.5, 2.8)), Some(6.7));
        let props = m.to_props();
        let back = PolicyMetadata::from_props(|k| {
            props.iter().find(|(kk, _)| kk == k).map(|(_, v)| v.clone())
        })
        .expect("parses");
        assert_eq!(back, m);
        assert_eq!(back.check(), Ok(Layout::new(Task::Handstand)));
        assert_eq!(
            back.tilt_rule,
            TiltRule::FollowReference,
            "handstands invert"
        );
        let bad = PolicyMetadata::from_props(|k| {
            if k == "tracc.tilt_rule" {
                Some("upright-ish".into())
            } else {
                props.iter().find(|(kk, _)| kk == k).map(|(_, v)| v.clone())
            }
        })
        .unwrap_err();
        assert!(bad.to_string().contains("tracc.tilt_rule"), "{bad}");
    }

    /// Release times the runtime would use must be finite and ordered: a `NaN` parses as `f64`.
    #[test]
    fn non_finite_or_unordered_release_times_are_refused_by_key() {
        let m = PolicyMetadata::for_task(Task::Handstand, Some((2.5, 2.8)), Some(6.7));
        let props = m.to_props();
        for (key, value) in [
            ("tracc.tau_star_s", "NaN"),
            ("tracc.tau_star_s", "inf"),
            ("tracc.tau_star_s", "-1"),
            ("tracc.ponr_window_s", "NaN,2.8"),
            ("tracc.ponr_window_s", "2.8,2.5"),
            ("tracc.ponr_window_s", "2.5,inf"),
        ] {
            let e = PolicyMetadata::from_props(|k| {
                if k == key {
                    Some(value.into())
                } else {
                    props.iter().find(|(kk, _)| kk == k).map(|(_, v)| v.clone())
                }
            })
            .expect_err(value);
            assert!(e.to_string().contains(key), "{key} = {value}: {e}");
        }
    }

    #[test]
    fn onnx_metadata_reads_without_onnx_runtime() {
        use onnx_protobuf::{Message, ModelProto};
        assert!(matches!(
            PolicyMetadata::from_onnx_bytes(b"\xff\xff"),
            Err(MetaError::NotOnnx(_))
        ));
        // An empty message is a model without metadata.
        assert!(matches!(
            PolicyMetadata::from_onnx_bytes(b""),
            Err(MetaError::Missing(_))
        ));
        let m = PolicyMetadata::for_task(Task::BoxJump, Some((2.0, 2.6)), None);
        let model = ModelProto {
            metadata_props: m.to_onnx_props(),
            ..Default::default()
        };
        let bytes = model.write_to_bytes().expect("encodes");
        assert_eq!(PolicyMetadata::from_onnx_bytes(&bytes), Ok(m));
    }

    #[test]
    fn differences_are_named() {
        let mut m = PolicyMetadata::for_task(Task::Football, None, None);
        m.joint_names.pop();
        let e = m.check().unwrap_err().to_string();
        assert!(e.contains("28 joints") && e.contains("29 joints"), "{e}");
        let mut m = PolicyMetadata::for_task(Task::Football, None, None);
        m.layout_version = RICH_LAYOUT_VERSION + 1;
        assert!(
            m.check()
                .unwrap_err()
                .to_string()
                .contains("layout version differs: file has 4")
        );
        let mut m = PolicyMetadata::for_task(Task::Football, None, None);
        m.kp[3] += 1.0;
        assert!(
            m.check()
                .unwrap_err()
                .to_string()
                .contains("kp[3] (left_knee_joint)")
        );
        let mut m = PolicyMetadata::for_task(Task::Football, None, None);
        m.layout = m.layout.replace("ball_vel_in_heading_m_s", "ball_vel");
        assert!(m.check().unwrap_err().to_string().contains("ball_vel@"));
    }
}
