//! [`TaskTracker`]: one world's task layer — samples the world after every physics step
//! ([`g1_sim::SubstepObserver`]), keeps the [`TaskState`], evaluates a candidate reward at
//! physics rate and averages it over the control period, and writes the task block. The
//! trainer's environment and the runtime's simulation backends both drive one per world.
//! Nothing allocates after construction.

use g1_model::mjcf::Scene;
use g1_sim::{SimError, SubstepObserver, World};
use mujoco::Model;

use crate::geometry::Geometry;
use crate::obs::{BlockLength, write_task_block};
use crate::sample::{Sample, Sampler};
use crate::state::TaskState;
use crate::terms::Candidate;

/// One world's task layer.
#[derive(Debug, Clone)]
pub struct TaskTracker {
    sampler: Sampler,
    state: TaskState,
    last: Sample,
    reward: Option<Candidate>,
    values: Vec<f64>,
    sums: Vec<f64>,
    reward_sum: f64,
    substeps: u32,
    dt_s: f64,
}

/// The task reward of one control period: means over its physics steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodReward {
    /// Mean task reward.
    pub reward: f64,
    /// Physics steps in the period.
    pub substeps: u32,
}

impl TaskTracker {
    /// A tracker for worlds of `scene` compiled as `model`, evaluating `reward` if given.
    pub fn new(scene: &Scene, model: &Model, reward: Option<Candidate>) -> Result<Self, SimError> {
        let n = reward.as_ref().map_or(0, |c| c.terms.len());
        Ok(TaskTracker {
            sampler: Sampler::new(scene, model)?,
            state: TaskState::default(),
            last: Sample::default(),
            reward,
            values: vec![0.0; n],
            sums: vec![0.0; n],
            reward_sum: 0.0,
            substeps: 0,
            dt_s: model.timestep_s(),
        })
    }

    /// The scene's geometry.
    pub fn geometry(&self) -> &Geometry {
        self.sampler.geometry()
    }
    /// The task state.
    pub fn state(&self) -> &TaskState {
        &self.state
    }
    /// The latest sample.
    pub fn last(&self) -> &Sample {
        &self.last
    }
    /// The candidate reward evaluated, if any.
    pub fn reward(&self) -> Option<&Candidate> {
        self.reward.as_ref()
    }

    /// A new episode at the world's current (just reset) state.
    pub fn reset(&mut self, world: &World) -> Result<(), SimError> {
        self.state = TaskState::default();
        self.last = self.sampler.sample(world, None, 0.0)?;
        self.clear_period();
        Ok(())
    }

    /// Continue a saved episode: its state, the world restored to its physics state.
    pub fn restore(&mut self, state: TaskState, world: &World) -> Result<(), SimError> {
        self.last = self.sampler.sample(world, None, 0.0)?;
        self.state = state;
        self.clear_period();
        Ok(())
    }

    fn clear_period(&mut self) {
        self.sums.iter_mut().for_each(|s| *s = 0.0);
        self.reward_sum = 0.0;
        self.substeps = 0;
    }

    /// The period's mean task reward; each term's mean value goes into `term_means`
    /// (`term_means.len()` = the number of terms). Starts the next period.
    pub fn take_period(&mut self, term_means: &mut [f64]) -> PeriodReward {
        let k = f64::from(self.substeps.max(1));
        for (m, s) in term_means.iter_mut().zip(&self.sums) {
            *m = s / k;
        }
        let out = PeriodReward {
            reward: self.reward_sum / k,
            substeps: self.substeps,
        };
        self.clear_period();
        out
    }

    /// Write the task block for the latest sample.
    pub fn write_block(&self, out: &mut [f32]) -> Result<(), BlockLength> {
        write_task_block(self.sampler.geometry(), &self.state, &self.last, out)
    }
}

impl SubstepObserver for TaskTracker {
    fn after_substep(&mut self, world: &World) -> Result<(), SimError> {
        let s = self
            .sampler
            .sample(world, self.state.prev_feet_in_world_m.as_ref(), self.dt_s)?;
        self.state.update(self.sampler.geometry(), &s, self.dt_s);
        if let Some(c) = &self.reward {
            let r = c.evaluate(self.sampler.geometry(), &self.state, &s, &mut self.values);
            for (sum, v) in self.sums.iter_mut().zip(&self.values) {
                *sum += v;
            }
            self.reward_sum += r;
        }
        self.substeps += 1;
        self.last = s;
        Ok(())
    }

    fn after_reset(&mut self, world: &World) -> Result<(), SimError> {
        self.reset(world)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample::{Part, Surface};
    use g1_model::contract::Layout;
    use g1_model::mjcf::{RobotOptions, Task};
    use g1_model::pose::DEFAULT_STANDING;
    use g1_model::{DECIMATION, motor};
    use g1_sim::{G1Sim, RobotState};

    fn sim(scene: &Scene) -> G1Sim {
        G1Sim::from_scene(scene, &RobotOptions::default()).unwrap()
    }

    /// A world standing at `pelvis` (default pose) with the stiff standing gains, its tracker.
    fn standing(scene: &Scene, pelvis: [f64; 3], yaw_rad: f64) -> (World, TaskTracker) {
        let g1 = sim(scene);
        let mut state = RobotState::at_rest(&DEFAULT_STANDING);
        state.pelvis_in_world_m = pelvis;
        state.pelvis_quat_wxyz = [(0.5 * yaw_rad).cos(), 0.0, 0.0, (0.5 * yaw_rad).sin()];
        let mut w = g1.world(&state).unwrap();
        w.set_command(&motor::stand_hold(&DEFAULT_STANDING.q_rad));
        let mut t = TaskTracker::new(scene, g1.model(), None).unwrap();
        t.reset(&w).unwrap();
        (w, t)
    }

    #[test]
    fn every_task_writes_its_block_and_refuses_a_wrong_length() {
        for task in Task::ALL {
            let scene = Scene::default_for(task);
            let (mut w, mut t) = standing(&scene, DEFAULT_STANDING.pelvis_in_world_m, 0.0);
            w.step_observed(DECIMATION, &mut t).unwrap();
            let dim = Layout::new(task).task_dim();
            let mut block = vec![f32::NAN; dim];
            t.write_block(&mut block).unwrap();
            assert!(block.iter().all(|x| x.is_finite()), "{task}: {block:?}");
            assert!(t.write_block(&mut block[1..]).is_err());
            assert_eq!(t.state().samples, DECIMATION as u64);
            assert!(!t.state().fallen, "{task}: standing is not a fall");
        }
    }

    #[test]
    fn the_box_top_carries_the_robot_and_counts_as_its_top_face() {
        let scene = Scene::default_for(Task::BoxJump);
        let g = crate::Geometry::of(&scene);
        let top = g.box_top_center_m;
        let z0 = top[2] + DEFAULT_STANDING.pelvis_in_world_m[2];
        let (mut w, mut t) = standing(&scene, [top[0] - 0.04, 0.0, z0], 0.0);
        w.step_observed(30 * DECIMATION, &mut t).unwrap();
        let s = t.last();
        assert!(
            (s.pelvis_in_world_m[2] - z0).abs() < 0.03,
            "pelvis {}",
            s.pelvis_in_world_m[2]
        );
        assert!(crate::success::feet_on_box_top(s) == [true, true]);
        assert!(!s.contacts.touches(Part::LeftFoot, Surface::ObjectSide));
        assert!(t.state().on_box_top_latched && !t.state().fallen);
        let mut block = [0f32; 9];
        t.write_block(&mut block).unwrap();
        assert_eq!(&block[6..8], &[1.0, 1.0], "feet_on_box_top");
        assert!(block[8] > 0.0, "the box-top hold has started");
    }

    #[test]
    fn the_log_is_solid_under_the_feet() {
        let scene = Scene::default_for(Task::LogWalk);
        let g = crate::Geometry::of(&scene);
        // Turned 90° so that both feet stand on the log's axis, one behind the other.
        let z0 = g.log_start_top_m[2] + DEFAULT_STANDING.pelvis_in_world_m[2];
        let (mut w, mut t) = standing(&scene, [1.0, -0.04, z0], std::f64::consts::FRAC_PI_2);
        w.step_observed(6 * DECIMATION, &mut t).unwrap();
        let s = *t.last();
        assert!(
            crate::success::feet_on_log(&s).contains(&true),
            "{:?}",
            s.contacts
        );
        for f in s.feet_in_world_m {
            assert!(
                f[2] > g.log_start_top_m[2] - 0.02,
                "foot sank into the log: {f:?}"
            );
        }
        assert!(t.state().log_start_along_m.is_some());
    }

    #[test]
    fn the_kick_pad_registers_the_force_of_a_foot() {
        let scene = Scene::default_for(Task::KickTarget);
        let g = crate::Geometry::of(&scene);
        // Float the robot so that its right foot's sole site is 3 cm inside the pad's face.
        let feet = g1_model::kinematics::hands_feet(
            &g1_model::kinematics::Frame {
                pos_m: [0.0; 3],
                quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            },
            &DEFAULT_STANDING.q_rad,
        );
        let right = feet[3];
        let face_x = g.pad_center_m[0] - g.pad_half_size_m[0];
        let pelvis = [
            face_x + 0.03 - right[0],
            g.pad_center_m[1] - right[1],
            g.pad_center_m[2] - right[2],
        ];
        let (mut w, mut t) = standing(&scene, pelvis, 0.0);
        w.step_observed(1, &mut t).unwrap();
        let f = t.last().contacts.force_n[Part::RightFoot as usize][Surface::Object as usize];
        assert!(f > 1.0, "pad force {f} N");
        assert!(t.state().strike_latched);
    }

    #[test]
    fn the_ball_rolls_and_a_short_touch_between_control_steps_latches() {
        let scene = Scene::default_for(Task::Football);
        let (mut w, mut t) = standing(&scene, DEFAULT_STANDING.pelvis_in_world_m, 0.0);
        let ball = w.data().model().joint_id("ball_joint").unwrap();
        let (qa, da) = (
            w.data().model().joint_qpos_adr(ball).unwrap(),
            w.data().model().joint_dof_adr(ball).unwrap(),
        );
        // A free body: rolled forward at 2 m/s it travels and slows.
        w.data_mut().qpos_mut()[qa] = 1.0;
        w.data_mut().qpos_mut()[qa + 1] = 1.0;
        w.data_mut().qvel_mut()[da] = 2.0;
        w.data_mut().qvel_mut()[da + 4] = 2.0 / 0.11;
        w.step_observed(30 * DECIMATION, &mut t).unwrap();
        let s = t.last();
        assert!(
            s.ball_in_world_m[0] > 2.0,
            "rolled to {:?}",
            s.ball_in_world_m
        );
        let v = s.ball_vel_in_world_m_s[0];
        assert!(v > 0.5 && v < 2.0, "slowed to {v}");
        assert!(!t.state().ball_contact_latched);
        // Shot across the toes at 10 m/s: a glancing touch of 3 physics steps (12.5 ms) in the
        // middle of the second control period.
        let (mut w, t) = standing(&scene, DEFAULT_STANDING.pelvis_in_world_m, 0.0);
        let q = w.data_mut().qpos_mut();
        q[qa..qa + 3].copy_from_slice(&[0.17, 0.35, 0.11]);
        let qv = w.data_mut().qvel_mut();
        qv[da..da + 3].copy_from_slice(&[-0.5, -10.0, 0.0]);
        w.data_mut().forward().unwrap();
        let mut seen_at_control_steps = false;
        let mut touches = 0;
        let mut counter = Touches {
            tracker: t,
            steps: 0,
        };
        for _ in 0..6 {
            w.step_observed(DECIMATION, &mut counter).unwrap();
            seen_at_control_steps |= counter.tracker.last().contacts.robot_on_ball;
            touches = counter.steps;
        }
        let t = counter.tracker;
        assert!(t.state().ball_contact_latched, "the touch latched");
        assert_eq!(touches, 3, "physics steps of contact");
        assert!(
            !seen_at_control_steps,
            "a control-rate look would have missed it"
        );
    }

    /// A tracker that also counts the physics steps with robot–ball contact.
    struct Touches {
        tracker: TaskTracker,
        steps: usize,
    }

    impl SubstepObserver for Touches {
        fn after_substep(&mut self, world: &World) -> Result<(), SimError> {
            self.tracker.after_substep(world)?;
            if self.tracker.last().contacts.robot_on_ball {
                self.steps += 1;
            }
            Ok(())
        }
    }
}
