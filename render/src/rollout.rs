//! The rollout: what every source becomes before it is drawn or played.

use std::sync::Arc;

use g1_model::mjcf::{RobotOptions, Scene};

use crate::{Error, Result};

/// `qpos` entries of the G1 alone: the floating base (position, quaternion wxyz) and 29 joints.
pub const ROBOT_NQ: usize = 7 + g1_model::NUM_JOINTS;

/// The MJCF drawn for a scene: the physics scene (`Scene::to_mjcf` under the runtime's
/// options) plus what only drawing needs, a sky, a brighter headlight and haze. Nothing here
/// changes the physics; `qpos` means the same in both.
pub fn drawn_mjcf(scene: &Scene) -> String {
    let xml = scene.to_mjcf(&RobotOptions::default());
    let visual = "  <visual>\n    <headlight ambient=\"0.35 0.35 0.35\" diffuse=\"0.6 0.6 0.6\" specular=\"0.1 0.1 0.1\"/>\n    <rgba haze=\"0.15 0.25 0.35 1\"/>\n    <quality shadowsize=\"2048\"/>\n  </visual>\n";
    let sky = "<texture name=\"sky\" type=\"skybox\" builtin=\"gradient\" rgb1=\"0.45 0.6 0.75\" rgb2=\"0.05 0.07 0.1\" width=\"256\" height=\"1536\"/>";
    match xml.find("<asset>") {
        Some(at) => {
            let after = at + "<asset>".len();
            format!(
                "{}{visual}  {}\n    {sky}{}",
                &xml[..at],
                &xml[at..after],
                &xml[after..]
            )
        }
        None => xml,
    }
}

/// The compiled model of [`drawn_mjcf`].
pub fn drawn_model(scene: &Scene) -> Result<Arc<mujoco::Model>> {
    Ok(Arc::new(mujoco::Model::from_xml_str(&drawn_mjcf(scene))?))
}

/// Which geoms of a scene's model are the G1's: those on a body whose kinematic tree hangs
/// from the pelvis (the frames recolour them and draw them again as the ghost; the player
/// poses them per frame).
pub fn robot_geoms(model: &mujoco::Model) -> Result<Vec<bool>> {
    let pelvis = i32::try_from(model.body_id(g1_model::ROOT_BODY)?).unwrap_or(-1);
    let roots = model.body_root_ids();
    Ok(model
        .geom_body_ids()
        .iter()
        .map(|&b| {
            usize::try_from(b)
                .ok()
                .and_then(|b| roots.get(b))
                .is_some_and(|&r| r == pelvis)
        })
        .collect())
}

/// One control step of a rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Time since the episode started, s.
    pub t_s: f64,
    /// The world's `qpos` (the G1's 36 entries, then the scene's free objects), MuJoCo order,
    /// quaternions wxyz.
    pub qpos: Vec<f64>,
    /// The reference's G1 pose at `t_s` (pelvis position, quaternion wxyz, 29 joints), drawn as
    /// a ghost; `None` past the reference's end or where there is none.
    pub reference_qpos: Option<[f64; ROBOT_NQ]>,
    /// The values of [`Rollout::term_names`] at this step (reward terms, task-layer values).
    pub terms: Vec<f64>,
}

/// A rollout to draw or play: one episode (or a reference played back) in a task scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Rollout {
    /// What it shows (`unified policy, τ = 2.10 s, episode 0`).
    pub title: String,
    /// Where it came from (a checkpoint, a log, a reference file).
    pub source: String,
    /// The task scene (its objects are drawn; its MJCF under [`RobotOptions::default`] is the
    /// model drawn).
    pub scene: Scene,
    /// Control period, s (the frames' spacing).
    pub dt_s: f64,
    /// Release time τ, s, if the policy was released.
    pub tau_s: Option<f64>,
    /// Names of the per-frame values in [`Frame::terms`].
    pub term_names: Vec<String>,
    /// The steps, in time order.
    pub frames: Vec<Frame>,
}

impl Rollout {
    /// The scene's model, as drawn: the runtime's physics options and every collider.
    pub fn model(&self) -> Result<Arc<mujoco::Model>> {
        drawn_model(&self.scene)
    }

    /// Duration, s (the last frame's time).
    pub fn duration_s(&self) -> f64 {
        self.frames.last().map_or(0.0, |f| f.t_s)
    }

    fn bad(&self, message: String) -> Error {
        Error::Rollout {
            title: self.title.clone(),
            message,
        }
    }

    /// Check the rollout against its model: at least one frame, `qpos` of the model's size,
    /// finite, times increasing, one value per term name.
    pub fn check(&self, model: &mujoco::Model) -> Result<()> {
        if self.frames.is_empty() {
            return Err(self.bad("no frames".into()));
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return Err(self.bad(format!("dt_s {} is not a positive time", self.dt_s)));
        }
        let mut last = f64::NEG_INFINITY;
        for (k, f) in self.frames.iter().enumerate() {
            if f.qpos.len() != model.nq() {
                return Err(self.bad(format!(
                    "frame {k}: qpos has {} entries, the {} scene's model has {}",
                    f.qpos.len(),
                    self.scene.task(),
                    model.nq()
                )));
            }
            if let Some(i) = f.qpos.iter().position(|v| !v.is_finite()) {
                return Err(self.bad(format!("frame {k}: qpos[{i}] is {}", f.qpos[i])));
            }
            if let Some(r) = &f.reference_qpos
                && let Some(i) = r.iter().position(|v| !v.is_finite())
            {
                return Err(self.bad(format!("frame {k}: reference_qpos[{i}] is {}", r[i])));
            }
            if f.terms.len() != self.term_names.len() {
                return Err(self.bad(format!(
                    "frame {k}: {} term values for {} term names",
                    f.terms.len(),
                    self.term_names.len()
                )));
            }
            if !(f.t_s.is_finite() && f.t_s > last) {
                return Err(self.bad(format!("frame {k}: t_s {} does not follow {last}", f.t_s)));
            }
            last = f.t_s;
        }
        if let Some(tau) = self.tau_s
            && !(tau.is_finite() && tau >= 0.0)
        {
            return Err(self.bad(format!("tau_s {tau} is not a time")));
        }
        Ok(())
    }

    /// Every `step`-th frame (and always the last), for a shorter clip.
    pub fn every(&self, step: usize) -> Rollout {
        let step = step.max(1);
        let n = self.frames.len();
        let frames = self
            .frames
            .iter()
            .enumerate()
            .filter(|(k, _)| k % step == 0 || *k + 1 == n)
            .map(|(_, f)| f.clone())
            .collect();
        Rollout {
            frames,
            dt_s: self.dt_s * step as f64,
            ..self.clone()
        }
    }
}

/// The robot's 36 `qpos` entries from a pelvis pose and joint angles (motor order = the
/// model's joint order).
pub fn robot_qpos(
    pelvis_in_world_m: [f64; 3],
    pelvis_quat_wxyz: [f64; 4],
    q_rad: &[f64; g1_model::NUM_JOINTS],
) -> [f64; ROBOT_NQ] {
    let mut out = [0.0; ROBOT_NQ];
    out[..3].copy_from_slice(&pelvis_in_world_m);
    out[3..7].copy_from_slice(&pelvis_quat_wxyz);
    out[7..].copy_from_slice(q_rad);
    out
}

impl Rollout {
    /// A reference played back: the G1 at each reference frame (the scene's objects at rest),
    /// sampled at `dt_s`, with the reference itself as the ghost. No terms.
    pub fn from_reference(
        reference: &motion::Reference,
        scene: Scene,
        title: &str,
        dt_s: f64,
    ) -> Result<Rollout> {
        let rest = mujoco::Data::new(&drawn_model(&scene)?)?.qpos().to_vec();
        let bad = |message: String| Error::Rollout {
            title: title.into(),
            message,
        };
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(bad(format!("dt_s {dt_s} is not a positive time")));
        }
        if reference.frames.is_empty() {
            return Err(bad("the reference has no frames".into()));
        }
        let n = (reference.duration_s() / dt_s + 1e-9).floor() as usize + 1;
        let frames = (0..n)
            .map(|k| {
                let t_s = k as f64 * dt_s;
                let r = reference.sample(t_s);
                let pose = robot_qpos(r.pelvis_in_world_m, r.pelvis_quat_wxyz, &r.q_rad);
                let mut qpos = rest.clone();
                qpos[..ROBOT_NQ].copy_from_slice(&pose);
                Frame {
                    t_s,
                    qpos,
                    reference_qpos: Some(pose),
                    terms: Vec::new(),
                }
            })
            .collect();
        Ok(Rollout {
            title: title.into(),
            source: reference.source.clone(),
            scene,
            dt_s,
            tau_s: None,
            term_names: Vec::new(),
            frames,
        })
    }
}
