//! The MuJoCo simulation backend, in-process: a `g1_sim::World` of a task scene, the motor PD
//! at 240 Hz, one control period (8 physics steps) per accepted command (lockstep).
//!
//! State mapping: joints from `qpos`/`qvel`, `tau_est` = the motor torque applied in the last
//! physics step, the IMU from the pelvis IMU site's sensors (world orientation wxyz, gyro,
//! accelerometer), the base estimate exactly from the free joint.
//!
//! An optional physics-step observer ([`g1_sim::SubstepObserver`], e.g. the task layer's
//! tracker) sees the world after each of the 8 physics steps of a command, so events between
//! two control ticks are not missed; [`SimHal::with_observer`] attaches it.

use g1_model::NUM_JOINTS;
use g1_model::mjcf::{RobotOptions, Scene};
use g1_model::motor::MotorCommand as SimMotorCommand;
use g1_model::pose::DEFAULT_STANDING;
use g1_sim::{G1Sim, RobotState, SubstepObserver, World};

use crate::{Hal, HalError, LowCommand, LowState, Mode};

/// Sensor ids of the pelvis IMU.
#[derive(Debug, Clone, Copy)]
struct ImuSensors {
    quat: usize,
    gyro: usize,
    acc: usize,
}

/// The in-process simulation backend, with a physics-step observer `O` (none by default).
#[derive(Debug)]
pub struct SimHal<O = ()> {
    world: World,
    imu: ImuSensors,
    tick: u64,
    observer: O,
}

impl SimHal<()> {
    /// A world of `scene` with the robot at rest in the default standing pose.
    pub fn new(scene: &Scene) -> Result<SimHal, g1_sim::SimError> {
        let sim = G1Sim::from_scene(scene, &RobotOptions::default())?;
        Self::from_sim(&sim, &RobotState::at_rest(&DEFAULT_STANDING))
    }

    /// A world of an existing scene starting at `state`.
    pub fn from_sim(sim: &G1Sim, state: &RobotState) -> Result<SimHal, g1_sim::SimError> {
        let m = sim.model();
        let [q, g, a, _] = g1_model::mjcf::imu_sensor_names(g1_model::IMU_PELVIS.name);
        let imu = ImuSensors {
            quat: m.sensor_id(&q)?,
            gyro: m.sensor_id(&g)?,
            acc: m.sensor_id(&a)?,
        };
        Ok(SimHal {
            world: sim.world(state)?,
            imu,
            tick: 0,
            observer: (),
        })
    }
}

impl<O> SimHal<O> {
    /// The same backend with `observer` seeing every physics step from now on.
    pub fn with_observer<P: SubstepObserver>(self, observer: P) -> SimHal<P> {
        SimHal {
            world: self.world,
            imu: self.imu,
            tick: self.tick,
            observer,
        }
    }

    /// The simulated world (for tests and the sim server).
    pub fn world(&self) -> &World {
        &self.world
    }
    /// The simulated world, mutably.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// The observer.
    pub fn observer(&self) -> &O {
        &self.observer
    }

    /// The observer, mutably.
    pub fn observer_mut(&mut self) -> &mut O {
        &mut self.observer
    }

    /// The observer, mutably, beside the world it observes (to reset it at the world's state).
    pub fn observer_and_world(&mut self) -> (&mut O, &World) {
        (&mut self.observer, &self.world)
    }
}

fn vec3(s: &[f64]) -> [f32; 3] {
    [s[0] as f32, s[1] as f32, s[2] as f32]
}

impl<O: SubstepObserver> Hal for SimHal<O> {
    fn read(&mut self, state: &mut LowState) -> Result<(), HalError> {
        // MuJoCo evaluates sensors at the start of `mj_step`, so after a control period the
        // IMU's orientation and gyro would be one physics step older than the joints and the
        // base. `mj_forward` recomputes the derived quantities (sensors included) of the current
        // state without changing the state or the solver's warm start, so the robot is read as
        // the trainer observes it (the runtime agrees with `trainer eval` to float rounding,
        // `tests/tests/runtime_unified.rs`).
        self.world
            .data_mut()
            .forward()
            .map_err(|_| HalError::Backend)?;
        let s = self.world.state();
        let d = self.world.data();
        let tau = self.world.applied_torques_nm();
        for (i, m) in state.motors.iter_mut().enumerate() {
            m.q_rad = s.q_rad[i] as f32;
            m.dq_rad_s = s.dq_rad_s[i] as f32;
            m.tau_est_nm = tau[i] as f32;
        }
        let quat = d.sensor(self.imu.quat).map_err(|_| HalError::Backend)?;
        state.imu.quat_wxyz = [
            quat[0] as f32,
            quat[1] as f32,
            quat[2] as f32,
            quat[3] as f32,
        ];
        state.imu.gyro_rad_s = vec3(d.sensor(self.imu.gyro).map_err(|_| HalError::Backend)?);
        state.imu.acc_m_s2 = vec3(d.sensor(self.imu.acc).map_err(|_| HalError::Backend)?);
        state.base.pelvis_in_world_m = vec3(&s.pelvis_in_world_m);
        state.base.lin_vel_in_world_m_s = vec3(&s.pelvis_lin_vel_in_world_m_s);
        state.base.valid = 1;
        state.tick = self.tick;
        state.stamp_ns = (d.time_s() * 1e9).round() as u64;
        Ok(())
    }

    fn write(&mut self, cmd: &LowCommand) -> Result<(), HalError> {
        if !cmd.is_finite() {
            return Err(HalError::InvalidCommand);
        }
        let motors: [SimMotorCommand; NUM_JOINTS] = core::array::from_fn(|i| {
            let m = &cmd.motors[i];
            match cmd.mode {
                Mode::Enabled => SimMotorCommand {
                    q_target_rad: f64::from(m.q_target_rad),
                    dq_target_rad_s: f64::from(m.dq_target_rad_s),
                    kp: f64::from(m.kp),
                    kd: f64::from(m.kd),
                    tau_ff_nm: f64::from(m.tau_ff_nm),
                },
                Mode::Disabled => SimMotorCommand::default(),
            }
        });
        self.world.set_command(&motors);
        self.world
            .step_control_observed(&mut self.observer)
            .map_err(|_| HalError::Backend)?;
        self.tick += 1;
        Ok(())
    }
}
