//! # g1-sim: the G1 simulated in MuJoCo
//!
//! - [`G1Sim`]: a compiled G1 scene with its layout checked against `g1-model` (29 hinge
//!   joints in motor order, one torque motor per joint, in the same order) and the index maps
//!   between motor order and MuJoCo's `qpos` / `qvel` / `ctrl`.
//! - [`World`]: one simulated world: its own `mjData` plus the current motor commands. Each
//!   physics step evaluates the G1 motor controller law ([`g1_model::motor::pd_torque`]) from
//!   the current joint state and writes the torques to `ctrl`, like the robot's motor drivers.
//! - [`BatchSim`]: N worlds over one shared `Model`, stepped in parallel on a fixed-size thread
//!   pool. Worlds never share mutable state and each is advanced by exactly one thread per call,
//!   so results are bit-identical for the same seed and inputs whatever the thread count.

use std::sync::Arc;

use g1_model::mjcf::{Actuation, RobotOptions, Scene};
use g1_model::motor::{MotorCommand, hold, pd_torque};
use g1_model::{JOINTS, NUM_JOINTS};
use mujoco::{Data, JointType, Model};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Errors of the G1 simulation layer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// MuJoCo failed (load, step, …).
    #[error(transparent)]
    MuJoCo(#[from] mujoco::Error),
    /// The model does not have the G1 layout tracc requires.
    #[error("model layout: {0}")]
    Layout(String),
    /// A world failed while stepping.
    #[error("world {world}: {source}")]
    World {
        /// Index of the failing world (the lowest one, if several failed).
        world: usize,
        /// What went wrong.
        source: Box<SimError>,
    },
    /// A state given to the simulator holds NaN or infinity.
    #[error("non-finite value in {field}[{index}]")]
    NonFinite {
        /// Field name.
        field: &'static str,
        /// Element index.
        index: usize,
    },
    /// Bad argument.
    #[error("{0}")]
    Invalid(String),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, SimError>;

/// Floating-base robot state in motor order.
///
/// Frames: the pelvis pose is in the world (Z-up); its linear velocity is in the world frame and
/// its angular velocity in the pelvis (body) frame, as MuJoCo's free-joint `qvel` stores them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Pelvis origin in the world, m.
    pub pelvis_in_world_m: [f64; 3],
    /// Pelvis orientation in the world, quaternion **wxyz**.
    pub pelvis_quat_wxyz: [f64; 4],
    /// Pelvis linear velocity in the world frame, m/s.
    pub pelvis_lin_vel_in_world_m_s: [f64; 3],
    /// Pelvis angular velocity in the pelvis frame, rad/s.
    pub pelvis_ang_vel_in_body_rad_s: [f64; 3],
    /// Joint positions in motor order, rad.
    pub q_rad: [f64; NUM_JOINTS],
    /// Joint velocities in motor order, rad/s.
    pub dq_rad_s: [f64; NUM_JOINTS],
}

impl RobotState {
    /// A resting state at a keyframe.
    pub fn at_rest(key: &g1_model::pose::Keyframe) -> RobotState {
        RobotState {
            pelvis_in_world_m: key.pelvis_in_world_m,
            pelvis_quat_wxyz: key.pelvis_quat_wxyz,
            pelvis_lin_vel_in_world_m_s: [0.0; 3],
            pelvis_ang_vel_in_body_rad_s: [0.0; 3],
            q_rad: key.q_rad,
            dq_rad_s: [0.0; NUM_JOINTS],
        }
    }

    /// Error naming the first non-finite field, if any.
    pub fn check_finite(&self) -> Result<()> {
        let fields: [(&'static str, &[f64]); 6] = [
            ("pelvis_in_world_m", &self.pelvis_in_world_m),
            ("pelvis_quat_wxyz", &self.pelvis_quat_wxyz),
            (
                "pelvis_lin_vel_in_world_m_s",
                &self.pelvis_lin_vel_in_world_m_s,
            ),
            (
                "pelvis_ang_vel_in_body_rad_s",
                &self.pelvis_ang_vel_in_body_rad_s,
            ),
            ("q_rad", &self.q_rad),
            ("dq_rad_s", &self.dq_rad_s),
        ];
        for (field, xs) in fields {
            if let Some(index) = xs.iter().position(|x| !x.is_finite()) {
                return Err(SimError::NonFinite { field, index });
            }
        }
        Ok(())
    }

    /// The proprioceptive block of the observation contract for this state (pelvis velocity
    /// turned into the pelvis frame, as the robot's estimator reports it).
    pub fn proprio(&self, prev_action: [f32; NUM_JOINTS]) -> g1_model::contract::Proprio {
        g1_model::contract::Proprio {
            root_pos_in_world_m: self.pelvis_in_world_m,
            root_quat_wxyz: self.pelvis_quat_wxyz,
            root_lin_vel_in_body_m_s: g1_model::contract::rotate_inverse(
                &self.pelvis_quat_wxyz,
                &self.pelvis_lin_vel_in_world_m_s,
            ),
            root_ang_vel_in_body_rad_s: self.pelvis_ang_vel_in_body_rad_s,
            q_rad: self.q_rad,
            dq_rad_s: self.dq_rad_s,
            prev_action,
        }
    }

    /// Uprightness of the pelvis: the world-z component of its body z axis (1 = upright).
    pub fn uprightness(&self) -> f64 {
        let [_, x, y, _] = self.pelvis_quat_wxyz;
        1.0 - 2.0 * (x * x + y * y)
    }
}

/// Index maps between motor order and MuJoCo arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// `qpos` address of the free joint (pelvis xyz + quat wxyz).
    pub root_qpos: usize,
    /// `qvel` address of the free joint.
    pub root_dof: usize,
    /// Pelvis body id.
    pub pelvis_body: usize,
    /// `qpos` address of each joint, motor order.
    pub qpos: [usize; NUM_JOINTS],
    /// `qvel` address of each joint, motor order.
    pub dof: [usize; NUM_JOINTS],
    /// `ctrl` index of each joint's motor, motor order.
    pub ctrl: [usize; NUM_JOINTS],
    /// Torque limit of each motor, N·m.
    pub effort_limit_nm: [f64; NUM_JOINTS],
    /// Physics steps per 30 Hz control period (from the model's time step).
    pub decimation: usize,
    /// Who closes the PD: torque `motor`s (the caller's PD) or MuJoCo `position` actuators.
    pub actuation: Actuation,
}

impl Layout {
    /// Derive and check the layout of a G1 model: the free joint, 29 hinges named as in
    /// `g1-model` in motor order, and one motor per joint with `ctrlrange` = ±effort limit.
    pub fn of(model: &Model) -> Result<Layout> {
        let root = model.joint_id(g1_model::ROOT_JOINT)?;
        if model.joint_type(root)? != JointType::Free {
            return Err(SimError::Layout(format!(
                "{} is not a free joint",
                g1_model::ROOT_JOINT
            )));
        }
        let mut layout = Layout {
            root_qpos: model.joint_qpos_adr(root)?,
            root_dof: model.joint_dof_adr(root)?,
            pelvis_body: model.body_id(g1_model::ROOT_BODY)?,
            qpos: [0; NUM_JOINTS],
            dof: [0; NUM_JOINTS],
            ctrl: [0; NUM_JOINTS],
            effort_limit_nm: g1_model::effort_limits_nm(),
            decimation: decimation_of(model.timestep_s())?,
            actuation: Actuation::Motor,
        };
        for (i, spec) in JOINTS.iter().enumerate() {
            let j = model.joint_id(spec.name)?;
            if model.joint_type(j)? != JointType::Hinge {
                return Err(SimError::Layout(format!("{} is not a hinge", spec.name)));
            }
            layout.qpos[i] = model.joint_qpos_adr(j)?;
            layout.dof[i] = model.joint_dof_adr(j)?;
            if i > 0 && layout.qpos[i] <= layout.qpos[i - 1] {
                return Err(SimError::Layout(format!(
                    "{} is out of motor order in qpos (address {} after {})",
                    spec.name,
                    layout.qpos[i],
                    layout.qpos[i - 1]
                )));
            }
            let a = model.actuator_id(g1_model::mjcf::actuator_name(spec.name))?;
            if model.actuator_joint(a)? != j {
                return Err(SimError::Layout(format!(
                    "actuator {a} does not drive {}",
                    spec.name
                )));
            }
            let (gain, bias) = model.actuator_gain_bias(a)?;
            let position = bias[1] != 0.0;
            if i == 0 && position {
                layout.actuation = Actuation::Position;
            }
            if position != (layout.actuation == Actuation::Position) {
                return Err(SimError::Layout(format!(
                    "actuator of {} is a {} but the first one is not: mixed actuation",
                    spec.name,
                    if position { "position servo" } else { "motor" }
                )));
            }
            if position {
                // The convention gains, so that a command with them is the same PD.
                let (kp, kd) = (spec.kp(), spec.kd());
                let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
                if !(close(gain[0], kp) && close(bias[1], -kp) && close(bias[2], -kd)) {
                    return Err(SimError::Layout(format!(
                        "position actuator of {} has kp {} kv {}, expected the convention gains {kp} {kd}",
                        spec.name, gain[0], -bias[2]
                    )));
                }
            } else {
                let (lo, hi) = model.actuator_ctrl_range(a)?;
                if lo != -spec.effort_limit_nm || hi != spec.effort_limit_nm {
                    return Err(SimError::Layout(format!(
                        "actuator of {} has ctrlrange [{lo}, {hi}], expected ±{}",
                        spec.name, spec.effort_limit_nm
                    )));
                }
            }
            layout.ctrl[i] = a;
        }
        Ok(layout)
    }
}

/// Physics steps per control period for a time step: 1/30 s must be an integer number of them
/// (to 1e-12 s).
pub fn decimation_of(timestep_s: f64) -> Result<usize> {
    let n = (g1_model::CONTROL_DT_S / timestep_s).round();
    if !(timestep_s > 0.0 && n >= 1.0 && (n * timestep_s - g1_model::CONTROL_DT_S).abs() < 1e-12) {
        return Err(SimError::Layout(format!(
            "timestep is {timestep_s} s, which does not divide the {} s control period",
            g1_model::CONTROL_DT_S
        )));
    }
    Ok(n as usize)
}

/// A compiled G1 scene and its layout, shareable across threads.
#[derive(Debug, Clone)]
pub struct G1Sim {
    model: Arc<Model>,
    layout: Arc<Layout>,
    scene: Option<Scene>,
}

impl G1Sim {
    /// Generate a scene's MJCF, compile it and check its layout.
    pub fn from_scene(scene: &Scene, robot: &RobotOptions) -> Result<G1Sim> {
        let model = Model::from_xml_str(&scene.to_mjcf(robot))?;
        let mut sim = Self::from_model(model)?;
        sim.scene = Some(*scene);
        Ok(sim)
    }

    /// Wrap an already compiled model (e.g. loaded from a user's MJCF file). Its time step
    /// must divide the 30 Hz control period exactly.
    pub fn from_model(model: Model) -> Result<G1Sim> {
        let layout = Layout::of(&model)?;
        Ok(G1Sim {
            model: Arc::new(model),
            layout: Arc::new(layout),
            scene: None,
        })
    }

    /// The shared model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }
    /// The index maps.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }
    /// The scene description this model was generated from, if any.
    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_ref()
    }
    /// A new world of this scene at a resting state.
    pub fn world(&self, state: &RobotState) -> Result<World> {
        let mut w = World {
            data: Data::new(&self.model)?,
            layout: Arc::clone(&self.layout),
            cmd: hold(&state.q_rad),
            cmd_unservable: None,
        };
        w.reset(state)?;
        Ok(w)
    }
}

/// One simulated world: MuJoCo data plus the motor commands its PD tracks.
#[derive(Debug)]
pub struct World {
    data: Data,
    layout: Arc<Layout>,
    cmd: [MotorCommand; NUM_JOINTS],
    /// Under position actuation: the first joint whose command the servos cannot apply.
    cmd_unservable: Option<usize>,
}

impl World {
    /// MuJoCo data (read-only: derived quantities are as of the last step).
    pub fn data(&self) -> &Data {
        &self.data
    }
    /// MuJoCo data, mutably (for task objects, perturbations).
    pub fn data_mut(&mut self) -> &mut Data {
        &mut self.data
    }
    /// Current motor commands.
    pub fn command(&self) -> &[MotorCommand; NUM_JOINTS] {
        &self.cmd
    }
    /// Set the motor commands held until the next call. Under [`Actuation::Position`] only
    /// commands with the convention gains, no velocity target and no feed-forward can be
    /// applied; the next step fails naming the joint of any other.
    pub fn set_command(&mut self, cmd: &[MotorCommand; NUM_JOINTS]) {
        self.cmd = *cmd;
        self.cmd_unservable = match self.layout.actuation {
            Actuation::Motor => None,
            Actuation::Position => cmd.iter().zip(&JOINTS).position(|(c, j)| {
                !(c.kp == j.kp()
                    && c.kd == j.kd()
                    && c.dq_target_rad_s == 0.0
                    && c.tau_ff_nm == 0.0)
            }),
        };
    }

    /// Physics steps per 30 Hz control period.
    pub fn decimation(&self) -> usize {
        self.layout.decimation
    }

    /// Advance one control period (all its physics steps) with `observer` seeing each.
    pub fn step_control_observed<O: SubstepObserver + ?Sized>(
        &mut self,
        observer: &mut O,
    ) -> Result<()> {
        self.step_observed(self.layout.decimation, observer)
    }

    /// Reset the physics (time 0, no warm start) to a robot state; the motors hold its joint
    /// positions with the convention gains until a command is set. Task objects return to their
    /// model defaults.
    pub fn reset(&mut self, state: &RobotState) -> Result<()> {
        state.check_finite()?;
        self.data.reset()?;
        let l = &self.layout;
        let qpos = self.data.qpos_mut();
        qpos[l.root_qpos..l.root_qpos + 3].copy_from_slice(&state.pelvis_in_world_m);
        let q = state.pelvis_quat_wxyz;
        let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if norm < 1e-9 {
            return Err(SimError::Invalid("pelvis_quat_wxyz has zero norm".into()));
        }
        for k in 0..4 {
            qpos[l.root_qpos + 3 + k] = q[k] / norm;
        }
        for i in 0..NUM_JOINTS {
            qpos[l.qpos[i]] = state.q_rad[i];
        }
        let qvel = self.data.qvel_mut();
        qvel[l.root_dof..l.root_dof + 3].copy_from_slice(&state.pelvis_lin_vel_in_world_m_s);
        qvel[l.root_dof + 3..l.root_dof + 6].copy_from_slice(&state.pelvis_ang_vel_in_body_rad_s);
        for i in 0..NUM_JOINTS {
            qvel[l.dof[i]] = state.dq_rad_s[i];
        }
        self.cmd = hold(&state.q_rad);
        self.data.forward()?;
        Ok(())
    }

    /// The robot state now.
    pub fn state(&self) -> RobotState {
        let l = &self.layout;
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let r = l.root_qpos;
        let d = l.root_dof;
        RobotState {
            pelvis_in_world_m: [qpos[r], qpos[r + 1], qpos[r + 2]],
            pelvis_quat_wxyz: [qpos[r + 3], qpos[r + 4], qpos[r + 5], qpos[r + 6]],
            pelvis_lin_vel_in_world_m_s: [qvel[d], qvel[d + 1], qvel[d + 2]],
            pelvis_ang_vel_in_body_rad_s: [qvel[d + 3], qvel[d + 4], qvel[d + 5]],
            q_rad: core::array::from_fn(|i| qpos[l.qpos[i]]),
            dq_rad_s: core::array::from_fn(|i| qvel[l.dof[i]]),
        }
    }

    /// The full integration state (`mj_getState` with `mjSTATE_INTEGRATION`): restoring it with
    /// [`World::restore_physics`] reproduces the following steps exactly (checkpoints).
    pub fn physics_state(&self) -> Result<Vec<f64>> {
        Ok(self.data.get_state(mujoco::StateSpec::INTEGRATION)?)
    }

    /// Restore a state saved by [`World::physics_state`] and recompute derived quantities.
    pub fn restore_physics(&mut self, state: &[f64]) -> Result<()> {
        self.data.set_state(mujoco::StateSpec::INTEGRATION, state)?;
        self.data.forward()?;
        Ok(())
    }

    /// The motor torques applied in the last physics step, motor order, N·m.
    pub fn applied_torques_nm(&self) -> [f64; NUM_JOINTS] {
        let force = match self.layout.actuation {
            Actuation::Motor => self.data.ctrl(),
            Actuation::Position => self.data.actuator_force(),
        };
        core::array::from_fn(|i| force[self.layout.ctrl[i]])
    }

    /// Write the motor PD torques for the current joint state into `ctrl` (position servos:
    /// the joint targets).
    fn apply_motor_pd(&mut self) -> Result<()> {
        let l = &self.layout;
        if l.actuation == Actuation::Position {
            if let Some(i) = self.cmd_unservable {
                return Err(SimError::Invalid(format!(
                    "{}: position actuators apply only the convention gains with no velocity target or feed-forward (command kp {} kd {} dq* {} τff {})",
                    JOINTS[i].name,
                    self.cmd[i].kp,
                    self.cmd[i].kd,
                    self.cmd[i].dq_target_rad_s,
                    self.cmd[i].tau_ff_nm
                )));
            }
            let ctrl = self.data.ctrl_mut();
            for i in 0..NUM_JOINTS {
                ctrl[l.ctrl[i]] = self.cmd[i].q_target_rad;
            }
            return Ok(());
        }
        let mut tau = [0.0; NUM_JOINTS];
        {
            let qpos = self.data.qpos();
            let qvel = self.data.qvel();
            for i in 0..NUM_JOINTS {
                tau[i] = pd_torque(
                    &self.cmd[i],
                    qpos[l.qpos[i]],
                    qvel[l.dof[i]],
                    l.effort_limit_nm[i],
                );
            }
        }
        let ctrl = self.data.ctrl_mut();
        for i in 0..NUM_JOINTS {
            ctrl[l.ctrl[i]] = tau[i];
        }
        Ok(())
    }

    /// Advance `n` physics steps, evaluating the motor PD before each.
    pub fn step(&mut self, n: usize) -> Result<()> {
        self.step_observed(n, &mut ())
    }

    /// Advance `n` physics steps, evaluating the motor PD before each and calling `observer`
    /// after each: what happens between two control steps (a 10 ms kick contact spans 2–3 of
    /// the 8 physics steps of one control period) is seen at physics rate. After `mj_step`
    /// the contacts and the derived positions (`xpos`, `site_xpos`) are those computed at the
    /// start of the step; `qpos` / `qvel` are the integrated ones.
    pub fn step_observed<O: SubstepObserver + ?Sized>(
        &mut self,
        n: usize,
        observer: &mut O,
    ) -> Result<()> {
        for _ in 0..n {
            self.apply_motor_pd()?;
            self.data.step()?;
            observer.after_substep(self)?;
        }
        Ok(())
    }
}

/// Something that looks at a world after every physics step (see [`World::step_observed`]).
pub trait SubstepObserver {
    /// Called after each physics step.
    fn after_substep(&mut self, world: &World) -> Result<()>;
    /// Called after the world was reset by code that steps it for the observer
    /// ([`stand_trial_observed`]): start over from its state. Nothing by default.
    fn after_reset(&mut self, _world: &World) -> Result<()> {
        Ok(())
    }
}

/// No observer.
impl SubstepObserver for () {
    fn after_substep(&mut self, _world: &World) -> Result<()> {
        Ok(())
    }
}

/// Uniform noise added to a reset state, per component (± half-width).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ResetNoise {
    /// Joint position noise, rad.
    pub q_rad: f64,
    /// Joint velocity noise, rad/s.
    pub dq_rad_s: f64,
}

/// N worlds over one model, stepped in parallel on a fixed-size thread pool.
pub struct BatchSim {
    sim: G1Sim,
    worlds: Vec<World>,
    errors: Vec<Option<SimError>>,
    pool: rayon::ThreadPool,
    threads: usize,
}

impl std::fmt::Debug for BatchSim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BatchSim")
            .field("worlds", &self.worlds.len())
            .field("threads", &self.threads)
            .finish()
    }
}

impl BatchSim {
    /// `n_worlds` worlds at `state`, on a pool of `n_threads` threads.
    pub fn new(
        sim: &G1Sim,
        n_worlds: usize,
        n_threads: usize,
        state: &RobotState,
    ) -> Result<BatchSim> {
        if n_worlds == 0 || n_threads == 0 {
            return Err(SimError::Invalid(format!(
                "need at least one world and one thread (got {n_worlds} worlds, {n_threads} threads)"
            )));
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n_threads)
            .thread_name(|i| format!("tracc-sim-{i}"))
            .build()
            .map_err(|e| {
                SimError::Invalid(format!("cannot start {n_threads} simulation threads: {e}"))
            })?;
        let worlds = (0..n_worlds)
            .map(|_| sim.world(state))
            .collect::<Result<Vec<_>>>()?;
        Ok(BatchSim {
            sim: sim.clone(),
            errors: vec![None; n_worlds],
            worlds,
            pool,
            threads: n_threads,
        })
    }

    /// The scene all worlds share.
    pub fn sim(&self) -> &G1Sim {
        &self.sim
    }
    /// Number of worlds.
    pub fn len(&self) -> usize {
        self.worlds.len()
    }
    /// Whether there are no worlds (never true for a constructed batch).
    pub fn is_empty(&self) -> bool {
        self.worlds.is_empty()
    }
    /// Threads in the pool.
    pub fn threads(&self) -> usize {
        self.threads
    }
    /// All worlds.
    pub fn worlds(&self) -> &[World] {
        &self.worlds
    }
    /// All worlds, mutably (to set commands between steps).
    pub fn worlds_mut(&mut self) -> &mut [World] {
        &mut self.worlds
    }
    /// One world.
    pub fn world(&self, i: usize) -> Option<&World> {
        self.worlds.get(i)
    }
    /// One world, mutably.
    pub fn world_mut(&mut self, i: usize) -> Option<&mut World> {
        self.worlds.get_mut(i)
    }

    /// Advance every world by `n` physics steps in parallel. If worlds fail, the error of the
    /// lowest-index one is returned (the others still advanced); a failed world stays poisoned
    /// until it is reset.
    pub fn step(&mut self, n: usize) -> Result<()> {
        let (worlds, errors) = (&mut self.worlds, &mut self.errors);
        self.pool.install(|| {
            worlds
                .par_iter_mut()
                .zip(errors.par_iter_mut())
                .for_each(|(w, e)| *e = w.step(n).err());
        });
        match self.errors.iter().position(Option::is_some) {
            None => Ok(()),
            Some(world) => {
                let source = self.errors[world]
                    .take()
                    .map(Box::new)
                    .unwrap_or_else(|| Box::new(SimError::Invalid("unknown world error".into())));
                Err(SimError::World { world, source })
            }
        }
    }

    /// Run `f(i, world_i, &mut items[i])` for every world on the pool (`items.len()` must equal
    /// the number of worlds). Each call sees only its own world and item, so the result does
    /// not depend on the thread count. The error of the lowest-index failing world is returned.
    pub fn for_each_with<T: Send, E: Send>(
        &mut self,
        items: &mut [T],
        f: impl Fn(usize, &mut World, &mut T) -> std::result::Result<(), E> + Sync,
    ) -> std::result::Result<(), (usize, Option<E>)> {
        if items.len() != self.worlds.len() {
            return Err((items.len(), None));
        }
        let worlds = &mut self.worlds;
        let mut results: Vec<Option<E>> = (0..items.len()).map(|_| None).collect();
        self.pool.install(|| {
            worlds
                .par_iter_mut()
                .zip(items.par_iter_mut())
                .zip(results.par_iter_mut())
                .enumerate()
                .for_each(|(i, ((w, item), r))| *r = f(i, w, item).err());
        });
        match results.iter().position(Option::is_some) {
            None => Ok(()),
            Some(i) => Err((i, results[i].take())),
        }
    }

    /// Advance one control period (1/30 s: 8 physics steps at 240 Hz).
    pub fn step_control(&mut self) -> Result<()> {
        self.step(self.sim.layout.decimation)
    }

    /// Reset world `i` to a state.
    pub fn reset(&mut self, i: usize, state: &RobotState) -> Result<()> {
        let n = self.worlds.len();
        self.worlds
            .get_mut(i)
            .ok_or_else(|| SimError::Invalid(format!("world {i} out of range ({n} worlds)")))?
            .reset(state)
    }

    /// Reset every world to `state` plus uniform joint noise. World `i` draws its noise from a
    /// generator seeded by `(seed, i)` alone, so the result does not depend on thread count.
    pub fn reset_all_with_noise(
        &mut self,
        state: &RobotState,
        noise: ResetNoise,
        seed: u64,
    ) -> Result<()> {
        for (i, w) in self.worlds.iter_mut().enumerate() {
            let mut rng = world_rng(seed, i);
            let mut s = *state;
            for ((q, dq), spec) in s.q_rad.iter_mut().zip(&mut s.dq_rad_s).zip(&JOINTS) {
                *q = spec.clamp_q(*q + noise.q_rad * rng.random_range(-1.0..=1.0));
                *dq += noise.dq_rad_s * rng.random_range(-1.0..=1.0);
            }
            w.reset(&s)?;
        }
        Ok(())
    }
}

/// The robot state of a reference motion at time `t_s`: the sampled frame's pose and joint
/// velocities, and the pelvis velocity by central difference (`motion::Reference::
/// root_velocity`). Where the trainer's episodes and the runtime's simulated runs start.
pub fn reference_state(reference: &motion::Reference, t_s: f64) -> RobotState {
    let f = reference.sample(t_s);
    let (lin, ang) = reference.root_velocity(t_s);
    RobotState {
        pelvis_in_world_m: f.pelvis_in_world_m,
        pelvis_quat_wxyz: f.pelvis_quat_wxyz,
        pelvis_lin_vel_in_world_m_s: lin,
        pelvis_ang_vel_in_body_rad_s: ang,
        q_rad: f.q_rad,
        dq_rad_s: f.dq_rad_s,
    }
}

/// Perturb joint positions by uniform noise of half-width `half_width_rad`, drawn joint by
/// joint in motor order from `rng`, clamped to the joint ranges: the reset noise of the
/// trainer's episodes, shared so that the runtime's simulated run can start exactly where an
/// evaluation episode starts.
pub fn perturb_joints(rng: &mut impl Rng, q_rad: &mut [f64; NUM_JOINTS], half_width_rad: f64) {
    for (q, spec) in q_rad.iter_mut().zip(&JOINTS) {
        *q = spec.clamp_q(*q + half_width_rad * rng.random_range(-1.0..=1.0));
    }
}

/// The seed of `trainer eval`'s episodes: episode `i` of its first round is world `i`, drawn
/// from [`world_rng`]`(EVAL_SEED, i)`.
pub const EVAL_SEED: u64 = 12_345;

/// The random generator of world `i` under `seed` (independent streams per world).
pub fn world_rng(seed: u64, i: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(i as u64);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use g1_model::mjcf::Task;
    use g1_model::pose::DEFAULT_STANDING;

    #[test]
    fn state_round_trips_through_a_world() {
        let sim = G1Sim::from_scene(&Scene::default_for(Task::Flat), &RobotOptions::default())
            .expect("scene");
        let mut s = RobotState::at_rest(&DEFAULT_STANDING);
        s.q_rad[3] = 0.4;
        s.dq_rad_s[5] = 0.1;
        s.pelvis_ang_vel_in_body_rad_s = [0.1, -0.2, 0.3];
        let w = sim.world(&s).expect("world");
        assert_eq!(w.state(), s);
        assert_eq!(w.command()[3].q_target_rad, 0.4);
    }

    #[test]
    fn nan_state_is_refused_by_name() {
        let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::default()).expect("scene");
        let mut s = RobotState::at_rest(&DEFAULT_STANDING);
        s.dq_rad_s[7] = f64::NAN;
        let e = sim.world(&s).unwrap_err();
        assert_eq!(
            e,
            SimError::NonFinite {
                field: "dq_rad_s",
                index: 7
            }
        );
    }

    #[test]
    fn pd_torques_reach_ctrl_clamped() {
        let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::default()).expect("scene");
        let mut w = sim
            .world(&RobotState::at_rest(&DEFAULT_STANDING))
            .expect("world");
        let mut cmd = *w.command();
        cmd[0].q_target_rad += 100.0; // far beyond: saturates
        cmd[1].tau_ff_nm = 1.5;
        w.set_command(&cmd);
        w.apply_motor_pd().expect("pd");
        let l = sim.layout();
        assert_eq!(w.data().ctrl()[l.ctrl[0]], JOINTS[0].effort_limit_nm);
        assert_eq!(w.data().ctrl()[l.ctrl[1]], 1.5);
    }

    #[test]
    fn decimation_follows_the_time_step_and_refuses_odd_ones() {
        assert_eq!(decimation_of(1.0 / 240.0).unwrap(), 8);
        assert_eq!(decimation_of(1.0 / 120.0).unwrap(), 4);
        assert_eq!(decimation_of(1.0 / 30.0).unwrap(), 1);
        for bad in [1.0 / 100.0, 0.0, -1.0 / 240.0, 0.1] {
            let e = decimation_of(bad).unwrap_err().to_string();
            assert!(e.contains("does not divide"), "{bad}: {e}");
        }
        let p = g1_model::mjcf::Physics::parse("hz=120").unwrap();
        let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::with_physics(p)).expect("scene");
        assert_eq!(sim.layout().decimation, 4);
        let w = sim
            .world(&RobotState::at_rest(&DEFAULT_STANDING))
            .expect("world");
        assert_eq!(w.decimation(), 4);
    }

    /// Position servos close the same PD as the motor law: from the same state, one physics
    /// step under each applies the same actuator torque (the servo's damping is integrated
    /// implicitly, so the states after the step differ).
    #[test]
    fn position_servos_apply_the_motor_law_and_refuse_other_commands() {
        use g1_model::mjcf::{Actuation, Physics};
        let servo = Physics {
            actuation: Actuation::Position,
            ..Physics::REFERENCE
        };
        let a = G1Sim::from_scene(&Scene::Flat, &RobotOptions::default()).expect("motor");
        let b = G1Sim::from_scene(&Scene::Flat, &RobotOptions::with_physics(servo)).expect("servo");
        assert_eq!(b.layout().actuation, Actuation::Position);
        let mut s = RobotState::at_rest(&DEFAULT_STANDING);
        for (i, (q, dq)) in s.q_rad.iter_mut().zip(&mut s.dq_rad_s).enumerate() {
            *q += 0.05 * (i as f64).sin();
            *dq = 0.3 * (i as f64).cos();
        }
        let target = DEFAULT_STANDING.q_rad;
        let (mut wa, mut wb) = (a.world(&s).expect("a"), b.world(&s).expect("b"));
        wa.set_command(&hold(&target));
        wb.set_command(&hold(&target));
        wa.step(1).expect("a step");
        wb.step(1).expect("b step");
        let (ta, tb) = (wa.applied_torques_nm(), wb.applied_torques_nm());
        for i in 0..NUM_JOINTS {
            let expect = pd_torque(
                &hold(&target)[i],
                s.q_rad[i],
                s.dq_rad_s[i],
                JOINTS[i].effort_limit_nm,
            );
            assert!(
                (ta[i] - expect).abs() < 1e-9,
                "motor {i}: {} vs {expect}",
                ta[i]
            );
            assert!(
                (tb[i] - expect).abs() < 1e-9,
                "servo {i}: {} vs {expect}",
                tb[i]
            );
        }
        // Any other command is refused by name at the next step.
        let mut cmd = hold(&target);
        cmd[3].kp *= 2.0;
        wb.set_command(&cmd);
        let e = wb.step(1).unwrap_err().to_string();
        assert!(
            e.contains(JOINTS[3].name) && e.contains("convention gains"),
            "{e}"
        );
        let mut damp = hold(&target);
        damp[0].tau_ff_nm = 1.0;
        wb.set_command(&damp);
        assert!(wb.step(1).is_err());
        wb.set_command(&hold(&target));
        wb.step(1).expect("a convention command steps again");
    }

    /// Why the training physics uses position servos at 120 Hz: in zero gravity, lifted clear
    /// of the floor and started 0.2 rad off its targets, the robot under the explicit motor PD
    /// at the convention gains settles at 150 Hz but oscillates at 120 Hz (the damping term
    /// kd·Δt/I of the lightest joints passes the explicit limit), while the servos, whose damping
    /// MuJoCo integrates implicitly, settle at 120 Hz.
    #[test]
    fn explicit_pd_oscillates_at_120_hz_where_servos_settle() {
        use g1_model::mjcf::{Actuation, Physics};
        let max_speed_in_second_second = |hz: u32, actuation: Actuation| -> f64 {
            let p = Physics {
                substeps: hz / 30,
                actuation,
                ..Physics::REFERENCE
            };
            let xml = Scene::Flat
                .to_mjcf(&RobotOptions {
                    self_collision: false,
                    ..RobotOptions::with_physics(p)
                })
                .replacen("<option ", "<option gravity=\"0 0 0\" ", 1);
            let sim = G1Sim::from_model(Model::from_xml_str(&xml).expect("model")).expect("sim");
            let mut s = RobotState::at_rest(&DEFAULT_STANDING);
            s.pelvis_in_world_m[2] += 1.0;
            let target = s.q_rad;
            for (i, (q, spec)) in s.q_rad.iter_mut().zip(&JOINTS).enumerate() {
                *q = spec.clamp_q(*q + 0.2 * (i as f64).sin());
            }
            let mut w = sim.world(&s).expect("world");
            w.set_command(&hold(&target));
            w.step(hz as usize).expect("first second");
            let mut fastest: f64 = 0.0;
            for _ in 0..hz {
                w.step(1).expect("step");
                fastest = w
                    .state()
                    .dq_rad_s
                    .iter()
                    .fold(fastest, |a, v| a.max(v.abs()));
            }
            fastest
        };
        let motor_150 = max_speed_in_second_second(150, Actuation::Motor);
        let motor_120 = max_speed_in_second_second(120, Actuation::Motor);
        let servo_120 = max_speed_in_second_second(120, Actuation::Position);
        assert!(motor_150 < 1.0, "motor PD at 150 Hz: {motor_150} rad/s");
        assert!(servo_120 < 1.0, "servos at 120 Hz: {servo_120} rad/s");
        assert!(motor_120 > 10.0, "motor PD at 120 Hz: {motor_120} rad/s");
    }

    #[test]
    fn reduced_soles_stand_on_fewer_contacts() {
        use g1_model::mjcf::{Physics, Soles};
        let two = Physics {
            soles: Soles::Two,
            ..Physics::REFERENCE
        };
        let sim = G1Sim::from_scene(&Scene::Flat, &RobotOptions::with_physics(two)).expect("scene");
        let state = RobotState::at_rest(&DEFAULT_STANDING);
        let mut w = sim.world(&state).expect("world");
        let r = stand_trial(
            &mut w,
            &state,
            &g1_model::motor::stand_hold(&state.q_rad),
            3.0,
            |_, _| {},
        )
        .expect("stand");
        assert_eq!(r.sole_contacts_at_end, 8, "2 capsules × 2 ends × 2 feet");
        assert!(
            r.max_height_deviation_m < 0.01 && r.min_uprightness > 0.99,
            "{r:?}"
        );
    }

    #[test]
    fn rng_streams_differ_per_world() {
        let a: u64 = world_rng(7, 0).random();
        let b: u64 = world_rng(7, 1).random();
        let c: u64 = world_rng(7, 0).random();
        assert_ne!(a, b);
        assert_eq!(a, c);
    }
}

/// What happened while a world held a pose under PD ([`stand_trial`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StandReport {
    /// Simulated time, s.
    pub duration_s: f64,
    /// Pelvis height at the start, m.
    pub start_height_m: f64,
    /// Pelvis height at the end, m.
    pub end_height_m: f64,
    /// Largest |pelvis height − start height| over the trial, m.
    pub max_height_deviation_m: f64,
    /// Smallest pelvis uprightness over the trial (1 = upright).
    pub min_uprightness: f64,
    /// Horizontal pelvis drift from start to end, m.
    pub horizontal_drift_m: f64,
    /// Largest |τ| / τ_max commanded over the trial.
    pub max_torque_fraction: f64,
    /// Contacts between the robot's soles and anything, at the end.
    pub sole_contacts_at_end: usize,
}

/// Hold `state`'s joint positions with `cmd` for `duration_s` of simulated time, sampling the
/// pelvis after every control period. The world is reset to `state` first.
pub fn stand_trial(
    world: &mut World,
    state: &RobotState,
    cmd: &[MotorCommand; NUM_JOINTS],
    duration_s: f64,
    on_control_step: impl FnMut(usize, &RobotState),
) -> Result<StandReport> {
    stand_trial_observed(world, state, cmd, duration_s, &mut (), on_control_step)
}

/// [`stand_trial`] with `observer` seeing every physics step (reset with the world first).
pub fn stand_trial_observed<O: SubstepObserver + ?Sized>(
    world: &mut World,
    state: &RobotState,
    cmd: &[MotorCommand; NUM_JOINTS],
    duration_s: f64,
    observer: &mut O,
    mut on_control_step: impl FnMut(usize, &RobotState),
) -> Result<StandReport> {
    world.reset(state)?;
    observer.after_reset(world)?;
    world.set_command(cmd);
    let start = world.state();
    let z0 = start.pelvis_in_world_m[2];
    let steps = (duration_s / g1_model::CONTROL_DT_S).round() as usize;
    let mut max_dev: f64 = 0.0;
    let mut min_up: f64 = start.uprightness();
    let mut max_tau: f64 = 0.0;
    let layout = Arc::clone(&world.layout);
    for k in 0..steps {
        world.step_control_observed(observer)?;
        let s = world.state();
        max_dev = max_dev.max((s.pelvis_in_world_m[2] - z0).abs());
        min_up = min_up.min(s.uprightness());
        let tau = world.applied_torques_nm();
        for (t, limit) in tau.iter().zip(&layout.effort_limit_nm) {
            max_tau = max_tau.max(t.abs() / limit);
        }
        on_control_step(k, &s);
    }
    let end = world.state();
    let dx = end.pelvis_in_world_m[0] - start.pelvis_in_world_m[0];
    let dy = end.pelvis_in_world_m[1] - start.pelvis_in_world_m[1];
    let model = world.data().model();
    let sole_bodies = [
        model.body_id(g1_model::LEFT_FOOT.body)?,
        model.body_id(g1_model::RIGHT_FOOT.body)?,
    ];
    let mut sole_contacts = 0;
    for c in world.data().contacts() {
        let c = c?;
        if c.geom
            .iter()
            .any(|&g| model.geom_body(g).is_ok_and(|b| sole_bodies.contains(&b)))
        {
            sole_contacts += 1;
        }
    }
    Ok(StandReport {
        duration_s: steps as f64 * g1_model::CONTROL_DT_S,
        start_height_m: z0,
        end_height_m: end.pelvis_in_world_m[2],
        max_height_deviation_m: max_dev,
        min_uprightness: min_up,
        horizontal_drift_m: (dx * dx + dy * dy).sqrt(),
        max_torque_fraction: max_tau,
        sole_contacts_at_end: sole_contacts,
    })
}
