//! The task block of the observation, computed from a simulated world: task objects relative
//! to the pelvis in its heading frame, their sizes, and the task's latched events. The field
//! order is [`g1_model::contract::task_fields`]; the trainer's environments and the runtime's
//! simulation backend both use this one implementation.

use g1_model::contract::{Layout, world_to_heading};
use g1_model::mjcf::Task;
use g1_model::{COLLIDERS, ColliderKind};
use mujoco::Model;

use crate::{Result, SimError, World};

/// Ids of a task's objects in a compiled scene, and the episode's latched events.
#[derive(Debug, Clone)]
pub struct TaskObserver {
    task: Task,
    /// Site positions used by the task, in task-field order.
    sites: [usize; 2],
    /// The task's main geom (pad, box, patch, log, ball) for sizes and contacts.
    geom: usize,
    /// Free-joint dof address of the ball (football).
    ball_dof: usize,
    ball_body: usize,
    feet: [bool; 64],
    hands: [Option<usize>; 2],
    robot_geom: [bool; 64],
    latched: bool,
    size: [f64; 3],
}

fn flags(model: &Model, kind: Option<ColliderKind>) -> Result<[bool; 64]> {
    let mut f = [false; 64];
    for c in COLLIDERS
        .iter()
        .filter(|c| kind.is_none_or(|k| c.kind == k))
    {
        let g = model.geom_id(c.name)?;
        let slot = f
            .get_mut(g)
            .ok_or_else(|| SimError::Layout(format!("geom id {g} of {} exceeds 63", c.name)))?;
        *slot = true;
    }
    Ok(f)
}

impl TaskObserver {
    /// Look up the task's objects in a compiled scene.
    pub fn new(task: Task, model: &Model) -> Result<TaskObserver> {
        let site = |n: &str| model.site_id(n).map_err(SimError::from);
        let geom = |n: &str| model.geom_id(n).map_err(SimError::from);
        let (sites, main) = match task {
            Task::Flat => ([0, 0], geom("floor")?),
            Task::KickTarget => ([site("kick_pad_center")?, 0], geom("kick_pad")?),
            Task::Football => ([site("goal_center")?, 0], geom("ball")?),
            Task::Backflip => ([site("landing_center")?, 0], geom("landing_region")?),
            Task::BoxJump => ([site("jump_box_top")?, 0], geom("jump_box")?),
            Task::Handstand => ([site("hand_patch_center")?, 0], geom("hand_patch")?),
            Task::LogWalk => ([site("log_start")?, site("log_end")?], geom("log")?),
        };
        let (ball_body, ball_dof) = if task == Task::Football {
            let b = model.body_id("ball")?;
            (b, model.joint_dof_adr(model.joint_id("ball_joint")?)?)
        } else {
            (0, 0)
        };
        let hand = |n: &str| model.geom_id(n).ok();
        Ok(TaskObserver {
            task,
            sites,
            geom: main,
            ball_dof,
            ball_body,
            feet: flags(model, Some(ColliderKind::Foot))?,
            hands: [hand("left_hand_collision"), hand("right_hand_collision")],
            robot_geom: flags(model, None)?,
            latched: false,
            size: model.geom_size(main)?,
        })
    }

    /// Forget the latched events (new episode).
    pub fn reset(&mut self) {
        self.latched = false;
    }

    /// Restore the latch (resuming a saved episode).
    pub fn set_latched(&mut self, latched: bool) {
        self.latched = latched;
    }

    /// Whether the task's latched event has happened this episode.
    pub fn latched(&self) -> bool {
        self.latched
    }

    fn update_latch(&mut self, world: &World) -> Result<()> {
        let d = world.data();
        let robot = |g: usize| self.robot_geom.get(g).copied().unwrap_or(false);
        let foot = |g: usize| self.feet.get(g).copied().unwrap_or(false);
        match self.task {
            Task::KickTarget | Task::Football => {
                for c in d.contacts() {
                    let c = c?;
                    let [a, b] = c.geom;
                    let hit = |x: usize, y: usize| {
                        y == self.geom
                            && (if self.task == Task::KickTarget {
                                foot(x)
                            } else {
                                robot(x)
                            })
                    };
                    if hit(a, b) || hit(b, a) {
                        self.latched = true;
                    }
                }
            }
            Task::Backflip => {
                let [_, x, y, _] = world.state().pelvis_quat_wxyz;
                if 1.0 - 2.0 * (x * x + y * y) < -0.5 {
                    self.latched = true;
                }
            }
            Task::Handstand => {
                let mut touching = [false; 2];
                for c in d.contacts() {
                    let c = c?;
                    for (k, h) in self.hands.iter().enumerate() {
                        if let Some(h) = *h
                            && c.geom.contains(&h)
                            && c.geom.contains(&self.geom)
                        {
                            touching[k] = true;
                        }
                    }
                }
                if touching == [true, true] {
                    self.latched = true;
                }
            }
            Task::Flat | Task::BoxJump | Task::LogWalk => {}
        }
        Ok(())
    }

    /// Update the latches from the world and write the task block (`out.len()` = the task's
    /// `task_dim`).
    pub fn write(&mut self, world: &World, out: &mut [f32]) -> Result<()> {
        let dim = Layout::new(self.task).task_dim();
        if out.len() != dim {
            return Err(SimError::Invalid(format!(
                "task block has {} values, {} needs {dim}",
                out.len(),
                self.task
            )));
        }
        self.update_latch(world)?;
        let s = world.state();
        let d = world.data();
        let q = s.pelvis_quat_wxyz;
        let p = s.pelvis_in_world_m;
        let rel = |x: [f64; 3]| world_to_heading(&q, &[x[0] - p[0], x[1] - p[1], x[2] - p[2]]);
        let site = |i: usize| d.site_pos_in_world(self.sites[i]).map_err(SimError::from);
        let flag = if self.latched { 1.0 } else { 0.0 };
        let h = self.size;
        let mut v: [f64; 10] = [0.0; 10];
        let n = match self.task {
            Task::Flat => 1,
            Task::KickTarget => {
                let c = rel(site(0)?);
                v[..7].copy_from_slice(&[c[0], c[1], c[2], h[0], h[1], h[2], flag]);
                7
            }
            Task::Football => {
                let b = rel(d.body_pos_in_world(self.ball_body)?);
                let qv = d.qvel();
                let bv = world_to_heading(
                    &q,
                    &[
                        qv[self.ball_dof],
                        qv[self.ball_dof + 1],
                        qv[self.ball_dof + 2],
                    ],
                );
                let g = rel(site(0)?);
                v = [
                    b[0], b[1], b[2], bv[0], bv[1], bv[2], g[0], g[1], g[2], flag,
                ];
                10
            }
            Task::Backflip => {
                let c = rel(site(0)?);
                v[..6].copy_from_slice(&[c[0], c[1], c[2], h[0], h[1], flag]);
                6
            }
            Task::BoxJump => {
                let c = rel(site(0)?);
                v[..6].copy_from_slice(&[c[0], c[1], c[2], h[0], h[1], h[2]]);
                6
            }
            Task::Handstand => {
                let c = rel(site(0)?);
                v[..6].copy_from_slice(&[c[0], c[1], c[2], h[0], h[1], flag]);
                6
            }
            Task::LogWalk => {
                let a = rel(site(0)?);
                let b = rel(site(1)?);
                v[..7].copy_from_slice(&[a[0], a[1], a[2], b[0], b[1], b[2], h[0]]);
                7
            }
        };
        for (o, x) in out.iter_mut().zip(&v[..n]) {
            *o = *x as f32;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{G1Sim, RobotState};
    use g1_model::mjcf::{RobotOptions, Scene};
    use g1_model::pose::DEFAULT_STANDING;

    #[test]
    fn every_task_writes_its_block() {
        for task in Task::ALL {
            let sim =
                G1Sim::from_scene(&Scene::default_for(task), &RobotOptions::default()).unwrap();
            let w = sim.world(&RobotState::at_rest(&DEFAULT_STANDING)).unwrap();
            let mut obs = TaskObserver::new(task, sim.model()).unwrap();
            let mut block = vec![f32::NAN; Layout::new(task).task_dim()];
            obs.write(&w, &mut block).unwrap();
            assert!(block.iter().all(|x| x.is_finite()), "{task}: {block:?}");
            assert!(obs.write(&w, &mut block[1..]).is_err());
        }
    }

    #[test]
    fn box_top_is_ahead_in_the_heading_frame() {
        let sim = G1Sim::from_scene(&Scene::default_for(Task::BoxJump), &RobotOptions::default())
            .unwrap();
        let w = sim.world(&RobotState::at_rest(&DEFAULT_STANDING)).unwrap();
        let mut obs = TaskObserver::new(Task::BoxJump, sim.model()).unwrap();
        let mut block = [0f32; 6];
        obs.write(&w, &mut block).unwrap();
        // Default box: centre x 0.7, top 0.3 m; pelvis at 0.7842 m.
        assert!((block[0] - 0.7).abs() < 1e-6 && block[1].abs() < 1e-6);
        assert!((block[2] - (0.3 - 0.7842)).abs() < 1e-5);
        assert_eq!(&block[3..], &[0.3, 0.4, 0.15]);
    }
}
