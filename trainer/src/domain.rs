//! Domain randomisation of the tracking environment, for sim-to-real transfer.
//!
//! [`DomainRandomization`] (in [`TrackingConfig`](crate::env::TrackingConfig), saved with every
//! run) says which terms vary and by how much; every term can be off and the default is all
//! off ([`DomainRandomization::OFF`], also the method's presets): with it off the environment
//! draws nothing more, touches no model and steps exactly as it did before this module existed.
//! [`DomainRandomization::robot`] is the setting for training a policy meant for the robot.
//!
//! What varies, and where it is applied ([`crate::env`]):
//! - **Per episode, at reset** ([`DomainSample`], drawn from the world's own seeded stream after
//!   the reset's own draws, so results do not depend on the thread count and a resumed run
//!   continues exactly — the sample is saved in the episode state): the floor/contact friction
//!   (one scale on every geom's sliding friction: MuJoCo takes a contact's friction from its
//!   geoms, by priority or the larger, so every contact's friction scales by it), the mass of
//!   each robot link (its inertia scaled alike: the same shape, denser or lighter), the PD gains
//!   per joint (kp and kd scales), the motor latency (the command of a control step reaches the
//!   motors `k` physics steps into the period; until then the previous command holds), and the
//!   IMU biases of the gyro and of the orientation.
//! - **Per observation**: white noise on the gyro (the pelvis angular velocity) and on the
//!   orientation (the pelvis quaternion; the heading frame of the reference block follows it, as
//!   it would follow the robot's estimate), on top of the episode's biases.
//!
//! **Per-world models.** The worlds of a [`g1_sim::BatchSim`] share one `mjModel` (an
//! `Arc<mujoco::Model>`, held by every world's `mjData`). Friction, masses and — under
//! position-servo actuation, whose gains live in the model — the PD gains are model
//! parameters, so when one of those terms is on every world gets its own copy of the scene's
//! model, compiled from the same MJCF ([`own_world`]), which no other world or object holds;
//! [`apply`] then writes the nominal value × the episode's scale into that copy at each reset.
//! The write goes through `params_mut`, which refuses a model with any other holder, so a
//! change can never reach another world. With those terms off (and with DR off) the worlds keep
//! the shared model. Under the explicit motor PD ([`Actuation::Motor`]) the gains are the
//! command's, and are scaled there ([`DomainEpisode::command`]). The cost, measured on the
//! 2-core VM: about 4 ms to compile and 0.86 MB per world's model (64 worlds: 0.3 s at
//! construction; extrapolated to 4,096 worlds: about 17 s and 3.5 GB), nothing per step.
//!
//! Not recomputed after a mass change (as `mj_setConst` would): the model's `*_invweight0`,
//! the scale of the constraint solver's regularisation, which stays that of the nominal masses,
//! and the visual statistics. The subtree masses, which the centre-of-mass positions are
//! divided by, are recomputed.

use std::sync::Arc;

use g1_model::NUM_JOINTS;
use g1_model::mjcf::Actuation;
use g1_model::motor::{MotorCommand, hold};
use g1_sim::{G1Sim, RobotState, SimError, World};
use mujoco::Model;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The named settings of `--domain-randomization`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DomainPreset {
    /// Nothing varies (the default; `DomainRandomization::OFF`).
    Off,
    /// The sim-to-real ranges of `DomainRandomization::robot`.
    Robot,
}

impl DomainPreset {
    /// The settings.
    pub fn settings(self) -> DomainRandomization {
        match self {
            DomainPreset::Off => DomainRandomization::OFF,
            DomainPreset::Robot => DomainRandomization::robot(),
        }
    }
}

/// A range `[min, max]` of a multiplicative scale, drawn uniformly; `[1, 1]` is nominal (off).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScaleRange {
    /// Smallest scale.
    pub min: f64,
    /// Largest scale.
    pub max: f64,
}

impl ScaleRange {
    /// No change.
    pub const NOMINAL: ScaleRange = ScaleRange { min: 1.0, max: 1.0 };

    /// `[min, max]`.
    pub const fn new(min: f64, max: f64) -> ScaleRange {
        ScaleRange { min, max }
    }

    /// Whether this leaves the value as it is.
    pub fn is_nominal(&self) -> bool {
        self.min == 1.0 && self.max == 1.0
    }

    /// One draw (no draw, and no random number used, for a single value).
    fn draw(&self, rng: &mut impl Rng) -> f64 {
        if self.max > self.min {
            rng.random_range(self.min..=self.max)
        } else {
            self.min
        }
    }

    fn validate(&self, name: &str) -> Result<(), String> {
        if self.min.is_finite() && self.max.is_finite() && 0.0 < self.min && self.min <= self.max {
            Ok(())
        } else {
            Err(format!(
                "tracking.domain_randomization.{name}: [{}, {}] is not a range 0 < min ≤ max",
                self.min, self.max
            ))
        }
    }
}

impl Default for ScaleRange {
    fn default() -> Self {
        ScaleRange::NOMINAL
    }
}

/// Which physical and sensor parameters vary, per episode or per observation (module docs).
/// Scales are drawn uniformly from their range; noises and biases uniformly from `±` their
/// half-width, per axis. A missing field (older run files) is off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DomainRandomization {
    /// Scale of every geom's sliding friction (one draw per episode).
    pub friction_scale: ScaleRange,
    /// Scale of each robot link's mass and inertia (one draw per link per episode).
    pub link_mass_scale: ScaleRange,
    /// Scale of each joint's stiffness kp (one draw per joint per episode).
    pub kp_scale: ScaleRange,
    /// Scale of each joint's damping kd (one draw per joint per episode).
    pub kd_scale: ScaleRange,
    /// Largest motor latency, physics steps: each episode draws `k` uniformly in `0..=max`
    /// and each control step's command reaches the motors `k` physics steps late (must be
    /// below the physics steps per control period).
    pub max_latency_physics_steps: u32,
    /// Gyro white noise per observation, half-width, rad/s.
    pub gyro_noise_rad_s: f64,
    /// Gyro bias per episode, half-width, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Orientation white noise per observation (a rotation about each pelvis axis),
    /// half-width, rad.
    pub orientation_noise_rad: f64,
    /// Orientation bias per episode (a rotation about each pelvis axis), half-width, rad.
    pub orientation_bias_rad: f64,
}

impl Default for DomainRandomization {
    fn default() -> Self {
        DomainRandomization::OFF
    }
}

impl DomainRandomization {
    /// Nothing varies: the default, and the method's presets.
    pub const OFF: DomainRandomization = DomainRandomization {
        friction_scale: ScaleRange::NOMINAL,
        link_mass_scale: ScaleRange::NOMINAL,
        kp_scale: ScaleRange::NOMINAL,
        kd_scale: ScaleRange::NOMINAL,
        max_latency_physics_steps: 0,
        gyro_noise_rad_s: 0.0,
        gyro_bias_rad_s: 0.0,
        orientation_noise_rad: 0.0,
        orientation_bias_rad: 0.0,
    };

    /// Ranges for a policy meant for the real G1, each chosen for this reason:
    /// - friction × [0.5, 1.25]: the sole–floor friction of 0.6 in the model becomes 0.3–0.75,
    ///   from a dusty or polished floor to a grippy mat; slipping is the likelier surprise, so
    ///   the range reaches further down than up.
    /// - link mass × [0.9, 1.1], per link: the model's masses against the robot's (cabling,
    ///   the battery, payloads, manufacturing spread); drawn per link, so the centre of mass
    ///   moves too.
    /// - kp, kd × [0.9, 1.1], per joint: the spread of motor constants and drivers, and their
    ///   drift with temperature.
    /// - latency 0..=2 physics steps (up to 17 ms at the 120 Hz training physics, 8 ms at the
    ///   240 Hz reference physics): the command path of the robot (transport to the motor
    ///   drivers and their cycle) delays each command by a few milliseconds to about a
    ///   control-period fraction, and the policy should not depend on its exact timing.
    /// - gyro noise ± 0.05 rad/s per observation and bias ± 0.02 rad/s per episode: the order of
    ///   a MEMS gyro's noise at this bandwidth and of its residual bias after calibration.
    /// - orientation noise ± 0.02 rad per observation and bias ± 0.02 rad per episode (about
    ///   1°): the estimator's attitude error and the IMU's mounting misalignment, which shift
    ///   the projected gravity the policy sees.
    pub const fn robot() -> DomainRandomization {
        DomainRandomization {
            friction_scale: ScaleRange::new(0.5, 1.25),
            link_mass_scale: ScaleRange::new(0.9, 1.1),
            kp_scale: ScaleRange::new(0.9, 1.1),
            kd_scale: ScaleRange::new(0.9, 1.1),
            max_latency_physics_steps: 2,
            gyro_noise_rad_s: 0.05,
            gyro_bias_rad_s: 0.02,
            orientation_noise_rad: 0.02,
            orientation_bias_rad: 0.02,
        }
    }

    /// Whether any term is on.
    pub fn is_active(&self) -> bool {
        *self != DomainRandomization::OFF
    }

    /// Whether a term that lives in the model is on (friction, masses, and the gains under
    /// position-servo actuation): then every world needs its own model.
    pub fn needs_own_models(&self, actuation: Actuation) -> bool {
        !self.friction_scale.is_nominal()
            || !self.link_mass_scale.is_nominal()
            || (actuation == Actuation::Position
                && !(self.kp_scale.is_nominal() && self.kd_scale.is_nominal()))
    }

    /// Whether the observation gets noise or bias.
    fn has_imu(&self) -> bool {
        self.gyro_noise_rad_s != 0.0
            || self.gyro_bias_rad_s != 0.0
            || self.orientation_noise_rad != 0.0
            || self.orientation_bias_rad != 0.0
    }

    /// Check the settings; the error names the field. `decimation`: physics steps per control
    /// period, which the latency must stay below.
    pub fn validate(&self, decimation: usize) -> Result<(), String> {
        self.friction_scale.validate("friction_scale")?;
        self.link_mass_scale.validate("link_mass_scale")?;
        self.kp_scale.validate("kp_scale")?;
        self.kd_scale.validate("kd_scale")?;
        for (name, x) in [
            ("gyro_noise_rad_s", self.gyro_noise_rad_s),
            ("gyro_bias_rad_s", self.gyro_bias_rad_s),
            ("orientation_noise_rad", self.orientation_noise_rad),
            ("orientation_bias_rad", self.orientation_bias_rad),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(format!(
                    "tracking.domain_randomization.{name} must be finite and ≥ 0, got {x}"
                ));
            }
        }
        if self.max_latency_physics_steps as usize >= decimation {
            return Err(format!(
                "tracking.domain_randomization.max_latency_physics_steps {} must be below the {decimation} physics steps of a control period",
                self.max_latency_physics_steps
            ));
        }
        Ok(())
    }

    /// Draw an episode's sample for a robot of `links` links, in a fixed order (friction, link
    /// masses in body order, kp and kd in motor order, latency, gyro bias, orientation bias),
    /// each term only if it is on.
    pub fn draw(&self, rng: &mut impl Rng, links: usize) -> DomainSample {
        let mut s = DomainSample::nominal();
        s.friction_scale = self.friction_scale.draw(rng);
        if !self.link_mass_scale.is_nominal() {
            s.link_mass_scale = (0..links).map(|_| self.link_mass_scale.draw(rng)).collect();
        }
        if !self.kp_scale.is_nominal() {
            s.kp_scale = core::array::from_fn(|_| self.kp_scale.draw(rng));
        }
        if !self.kd_scale.is_nominal() {
            s.kd_scale = core::array::from_fn(|_| self.kd_scale.draw(rng));
        }
        if self.max_latency_physics_steps > 0 {
            s.latency_physics_steps = rng.random_range(0..=self.max_latency_physics_steps);
        }
        let mut half = |h: f64| -> [f64; 3] {
            if h > 0.0 {
                core::array::from_fn(|_| rng.random_range(-h..=h))
            } else {
                [0.0; 3]
            }
        };
        s.gyro_bias_rad_s = half(self.gyro_bias_rad_s);
        s.orientation_bias_rad = half(self.orientation_bias_rad);
        s
    }

    /// The observed gyro and orientation: the true ones with the episode's biases and this
    /// observation's white noise (drawn from `rng`: gyro x, y, z, then orientation x, y, z,
    /// each term only if it is on). Nothing changes, and nothing is drawn, without IMU terms.
    pub fn observe_imu(
        &self,
        rng: &mut impl Rng,
        sample: &DomainSample,
        p: &mut g1_model::contract::Proprio,
    ) {
        if !self.has_imu() {
            return;
        }
        let mut noise = |h: f64| -> [f64; 3] {
            if h > 0.0 {
                core::array::from_fn(|_| rng.random_range(-h..=h))
            } else {
                [0.0; 3]
            }
        };
        let gyro = noise(self.gyro_noise_rad_s);
        let tilt = noise(self.orientation_noise_rad);
        for ((w, b), n) in p
            .root_ang_vel_in_body_rad_s
            .iter_mut()
            .zip(&sample.gyro_bias_rad_s)
            .zip(&gyro)
        {
            *w += b + n;
        }
        let error: [f64; 3] = core::array::from_fn(|k| sample.orientation_bias_rad[k] + tilt[k]);
        if error.iter().any(|e| *e != 0.0) {
            // An error rotation about the pelvis axes: q_observed = q ⊗ exp(error).
            let dq = motion::rotation::quat_from_axis_angle(error);
            p.root_quat_wxyz =
                motion::rotation::normalise(g1_model::kinematics::quat_mul(&p.root_quat_wxyz, &dq));
        }
    }
}

/// One episode's draws (see [`DomainRandomization`]); [`DomainSample::nominal`] changes nothing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DomainSample {
    /// Scale of every geom's sliding friction.
    pub friction_scale: f64,
    /// Scale of each robot link's mass and inertia, in body order (empty: all 1).
    pub link_mass_scale: Vec<f64>,
    /// Scale of each joint's kp, motor order.
    pub kp_scale: [f64; NUM_JOINTS],
    /// Scale of each joint's kd, motor order.
    pub kd_scale: [f64; NUM_JOINTS],
    /// Motor latency, physics steps.
    pub latency_physics_steps: u32,
    /// Gyro bias, pelvis frame, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Orientation bias, a rotation vector in the pelvis frame, rad.
    pub orientation_bias_rad: [f64; 3],
}

impl DomainSample {
    /// No change.
    pub fn nominal() -> DomainSample {
        DomainSample {
            friction_scale: 1.0,
            link_mass_scale: Vec::new(),
            kp_scale: [1.0; NUM_JOINTS],
            kd_scale: [1.0; NUM_JOINTS],
            latency_physics_steps: 0,
            gyro_bias_rad_s: [0.0; 3],
            orientation_bias_rad: [0.0; 3],
        }
    }

    /// Check a sample read back from a resume file against a robot of `links` links.
    pub fn validate(&self, links: usize) -> Result<(), String> {
        let scales = std::iter::once(&self.friction_scale)
            .chain(&self.link_mass_scale)
            .chain(&self.kp_scale)
            .chain(&self.kd_scale);
        let biases = self
            .gyro_bias_rad_s
            .iter()
            .chain(&self.orientation_bias_rad);
        if !(self.link_mass_scale.is_empty() || self.link_mass_scale.len() == links) {
            return Err(format!(
                "domain sample: {} link mass scales for {links} links",
                self.link_mass_scale.len()
            ));
        }
        if scales.into_iter().any(|s| !(s.is_finite() && *s > 0.0))
            || biases.into_iter().any(|b| !b.is_finite())
        {
            return Err("domain sample: a non-finite or non-positive value".into());
        }
        Ok(())
    }

    fn link_scale(&self, link: usize) -> f64 {
        self.link_mass_scale.get(link).copied().unwrap_or(1.0)
    }
}

/// The randomisation state of one episode (saved with it): its draws and the command in effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DomainEpisode {
    /// The episode's draws.
    pub sample: DomainSample,
    /// Joint targets of the command the motors hold when the next action arrives (what the
    /// latency delays the new command behind), motor order, rad.
    pub held_q_target_rad: [f64; NUM_JOINTS],
}

impl DomainEpisode {
    /// The motor command holding `q_target_rad`: the convention gains, scaled by the sample
    /// under the explicit motor PD (under position servos the scaled gains are the model's).
    pub fn command(
        &self,
        q_target_rad: &[f64; NUM_JOINTS],
        actuation: Actuation,
    ) -> [MotorCommand; NUM_JOINTS] {
        let mut cmd = hold(q_target_rad);
        if actuation == Actuation::Motor {
            for (i, c) in cmd.iter_mut().enumerate() {
                c.kp *= self.sample.kp_scale[i];
                c.kd *= self.sample.kd_scale[i];
            }
        }
        cmd
    }
}

/// The scene's nominal parameters that [`apply`] scales (read once from the shared model).
#[derive(Debug, Clone, PartialEq)]
pub struct Nominal {
    /// Bodies of the robot (the pelvis and everything below it), in body order.
    pub links: Vec<usize>,
    parent: Vec<usize>,
    body_mass_kg: Vec<f64>,
    /// Diagonal inertia per body, kg·m² (3 each).
    body_inertia_kg_m2: Vec<f64>,
    /// Sliding friction per geom.
    geom_friction: Vec<f64>,
    /// Actuator of each joint, motor order.
    ctrl: [usize; NUM_JOINTS],
    actuation: Actuation,
}

impl Nominal {
    /// Read the nominal parameters of a scene.
    pub fn of(sim: &G1Sim) -> Result<Nominal, SimError> {
        let model = sim.model();
        let nbody = model.nbody();
        let parent = (0..nbody)
            .map(|b| model.body_parent(b))
            .collect::<Result<Vec<_>, _>>()?;
        let pelvis = sim.layout().pelvis_body;
        let links = (0..nbody)
            .filter(|&b| {
                let mut at = b;
                // Walk up to the world (body 0, its own parent).
                for _ in 0..nbody {
                    if at == pelvis {
                        return true;
                    }
                    if at == 0 {
                        break;
                    }
                    at = parent[at];
                }
                false
            })
            .collect();
        let raw = model.raw();
        // SAFETY: a shared model is never written (only a world's own model is, through
        // `params_mut`, which refuses any model with a second holder); the arrays have the
        // lengths MuJoCo documents (nbody, 3·nbody, 3·ngeom).
        let (inertia, friction) = unsafe {
            (
                view(raw.body_inertia, 3 * nbody),
                view(raw.geom_friction, 3 * model.ngeom()),
            )
        };
        Ok(Nominal {
            links,
            parent,
            body_mass_kg: model.body_mass().to_vec(),
            body_inertia_kg_m2: inertia.to_vec(),
            geom_friction: friction.iter().step_by(3).copied().collect(),
            ctrl: sim.layout().ctrl,
            actuation: sim.layout().actuation,
        })
    }
}

/// A world at `state` over its own model compiled from `xml` (the MJCF `sim` was compiled
/// from), checked to have `sim`'s layout; no one else holds its model, so [`apply`] can change
/// it for this world alone.
pub fn own_world(xml: &str, sim: &G1Sim, state: &RobotState) -> Result<World, SimError> {
    let own = G1Sim::from_model(Model::from_xml_str(xml)?)?;
    if own.layout() != sim.layout() || own.model().nbody() != sim.model().nbody() {
        return Err(SimError::Layout(
            "a world's own model differs from the scene's".into(),
        ));
    }
    let mut w = own.world(state)?;
    // Without the temporary scene, the world's data holds its model alone.
    drop(own);
    if params_mut(&mut w).is_none() {
        return Err(SimError::Invalid(
            "a world's own model has another holder".into(),
        ));
    }
    Ok(w)
}

/// Write `sample`'s scales of the nominal parameters into the world's own model: friction,
/// link masses and inertias (and the subtree masses that follow from them), and, under
/// position servos, the actuator gains. Every value is written from the nominal one, so a
/// nominal sample restores the scene exactly. Fails for a world sharing its model.
pub fn apply(w: &mut World, nominal: &Nominal, sample: &DomainSample) -> Result<(), SimError> {
    let p = params_mut(w).ok_or_else(|| {
        SimError::Invalid("domain randomisation: the world shares its model with others".into())
    })?;
    if p.body_mass.len() != nominal.body_mass_kg.len()
        || p.geom_friction.len() != 3 * nominal.geom_friction.len()
    {
        return Err(SimError::Invalid(
            "domain randomisation: the world's model is not the scene's".into(),
        ));
    }
    p.body_mass.copy_from_slice(&nominal.body_mass_kg);
    p.body_inertia.copy_from_slice(&nominal.body_inertia_kg_m2);
    for (link, &b) in nominal.links.iter().enumerate() {
        let s = sample.link_scale(link);
        p.body_mass[b] = nominal.body_mass_kg[b] * s;
        for k in 0..3 {
            p.body_inertia[3 * b + k] = nominal.body_inertia_kg_m2[3 * b + k] * s;
        }
    }
    // As mj_setConst: each body's mass plus its children's subtrees, leaves first.
    p.body_subtreemass.copy_from_slice(&*p.body_mass);
    for b in (1..p.body_mass.len()).rev() {
        let parent = nominal.parent[b];
        let m = p.body_subtreemass[b];
        p.body_subtreemass[parent] += m;
    }
    for (g, mu) in nominal.geom_friction.iter().enumerate() {
        p.geom_friction[3 * g] = mu * sample.friction_scale;
    }
    if nominal.actuation == Actuation::Position {
        let (ng, nb) = (mujoco::sys::mjNGAIN as usize, mujoco::sys::mjNBIAS as usize);
        for (i, &a) in nominal.ctrl.iter().enumerate() {
            let (kp, kd) = (
                g1_model::JOINTS[i].kp() * sample.kp_scale[i],
                g1_model::JOINTS[i].kd() * sample.kd_scale[i],
            );
            if let (Some(g), Some(b)) = (
                p.actuator_gainprm.get_mut(ng * a),
                p.actuator_biasprm.get_mut(nb * a + 1..nb * a + 3),
            ) {
                *g = kp;
                b[0] = -kp;
                b[1] = -kd;
            }
        }
    }
    Ok(())
}

/// The parameter arrays of a world's model, writable.
struct ParamsMut<'a> {
    body_mass: &'a mut [f64],
    body_subtreemass: &'a mut [f64],
    body_inertia: &'a mut [f64],
    geom_friction: &'a mut [f64],
    actuator_gainprm: &'a mut [f64],
    actuator_biasprm: &'a mut [f64],
}

/// The model parameters of `w`, writable — only when its data is the model's sole holder (no
/// other world, scene or clone of the `Arc`, strong or weak): `None` otherwise.
///
/// (`mujoco`'s safe layer writes models only through `&mut Model`, before they are shared;
/// a world's data owns an `Arc` of its model, so this is the same uniqueness check as
/// `Arc::get_mut`, made through the data.)
fn params_mut(w: &mut World) -> Option<ParamsMut<'_>> {
    let model: &Arc<Model> = w.data_mut().model();
    if Arc::strong_count(model) != 1 || Arc::weak_count(model) != 0 {
        return None;
    }
    let (nbody, ngeom, nu) = (model.nbody(), model.ngeom(), model.nu());
    let (ng, nb) = (mujoco::sys::mjNGAIN as usize, mujoco::sys::mjNBIAS as usize);
    let raw = model.raw();
    // SAFETY: the data holds the only `Arc` of the model and is borrowed mutably for the
    // returned lifetime (through `w`), so no other reference to the model exists or can be
    // made meanwhile, on any thread. The six arrays are distinct allocations of MuJoCo's model
    // buffer, outside the `mjModel` struct that `raw` borrows, of the lengths MuJoCo documents.
    unsafe {
        Some(ParamsMut {
            body_mass: view_mut(raw.body_mass, nbody),
            body_subtreemass: view_mut(raw.body_subtreemass, nbody),
            body_inertia: view_mut(raw.body_inertia, 3 * nbody),
            geom_friction: view_mut(raw.geom_friction, 3 * ngeom),
            actuator_gainprm: view_mut(raw.actuator_gainprm, ng * nu),
            actuator_biasprm: view_mut(raw.actuator_biasprm, nb * nu),
        })
    }
}

/// The parameters of a model (tests read a world's model through it).
#[cfg(test)]
pub(crate) fn read_params(model: &Model) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let raw = model.raw();
    // SAFETY: as in `Nominal::of`; the caller's borrow excludes writes meanwhile.
    unsafe {
        (
            view(raw.body_subtreemass, model.nbody()).to_vec(),
            view(raw.body_inertia, 3 * model.nbody()).to_vec(),
            view(raw.geom_friction, 3 * model.ngeom()).to_vec(),
        )
    }
}

/// # Safety
/// `ptr` must point to `len` initialised values that are not written meanwhile.
unsafe fn view<'a>(ptr: *const f64, len: usize) -> &'a [f64] {
    if ptr.is_null() || len == 0 {
        &[]
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts(ptr, len) }
    }
}

/// # Safety
/// `ptr` must point to `len` initialised values that nothing else reads or writes meanwhile.
unsafe fn view_mut<'a>(ptr: *mut f64, len: usize) -> &'a mut [f64] {
    if ptr.is_null() || len == 0 {
        &mut []
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(ptr, len) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng() -> rand_chacha::ChaCha8Rng {
        g1_sim::world_rng(1, 0)
    }

    #[test]
    fn off_is_the_default_and_draws_nothing() {
        assert_eq!(DomainRandomization::default(), DomainRandomization::OFF);
        assert!(!DomainRandomization::OFF.is_active());
        assert!(DomainRandomization::robot().is_active());
        assert_eq!(DomainPreset::Off.settings(), DomainRandomization::OFF);
        assert_eq!(DomainPreset::Robot.settings(), DomainRandomization::robot());
        // Off, neither the episode's draw nor the observation uses a random number.
        let mut r = rng();
        let s = DomainRandomization::OFF.draw(&mut r, 30);
        assert_eq!(s, DomainSample::nominal());
        let mut p = g1_sim::RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING)
            .proprio([0.0; NUM_JOINTS]);
        let p0 = p;
        DomainRandomization::OFF.observe_imu(&mut r, &s, &mut p);
        assert_eq!(p, p0);
        assert_eq!(r.get_word_pos(), 0);
    }

    #[test]
    fn robot_draws_stay_in_their_ranges_and_cover_every_latency() {
        let dr = DomainRandomization::robot();
        let mut r = rng();
        let mut latencies = [0usize; 3];
        for _ in 0..300 {
            let s = dr.draw(&mut r, 30);
            assert!((0.5..=1.25).contains(&s.friction_scale));
            assert_eq!(s.link_mass_scale.len(), 30);
            assert!(s.link_mass_scale.iter().all(|m| (0.9..=1.1).contains(m)));
            assert!(
                s.kp_scale
                    .iter()
                    .chain(&s.kd_scale)
                    .all(|k| (0.9..=1.1).contains(k))
            );
            assert!(s.gyro_bias_rad_s.iter().all(|b| b.abs() <= 0.02));
            assert!(s.orientation_bias_rad.iter().all(|b| b.abs() <= 0.02));
            latencies[s.latency_physics_steps as usize] += 1;
            s.validate(30).unwrap();
        }
        assert!(latencies.iter().all(|&n| n > 50), "{latencies:?}");
        // Per link and per joint: the draws differ.
        let s = dr.draw(&mut r, 30);
        assert!(s.link_mass_scale.windows(2).any(|w| w[0] != w[1]));
        assert!(s.kp_scale.windows(2).any(|w| w[0] != w[1]));
    }

    #[test]
    fn the_robot_settings_fit_both_physics_and_bad_ones_are_named() {
        let dr = DomainRandomization::robot();
        dr.validate(4).unwrap();
        dr.validate(8).unwrap();
        let e = dr.validate(2).unwrap_err();
        assert!(e.contains("max_latency_physics_steps"), "{e}");
        let e = DomainRandomization {
            kd_scale: ScaleRange::new(-1.0, 1.0),
            ..DomainRandomization::OFF
        }
        .validate(4)
        .unwrap_err();
        assert!(e.contains("kd_scale"), "{e}");
        let e = DomainRandomization {
            orientation_bias_rad: -0.1,
            ..DomainRandomization::OFF
        }
        .validate(4)
        .unwrap_err();
        assert!(e.contains("orientation_bias_rad"), "{e}");
        let mut s = DomainSample::nominal();
        s.validate(30).unwrap();
        s.kp_scale[3] = f64::NAN;
        assert!(s.validate(30).is_err());
        let s = DomainSample {
            link_mass_scale: vec![1.0; 29],
            ..DomainSample::nominal()
        };
        assert!(s.validate(30).unwrap_err().contains("29 link mass scales"));
    }

    #[test]
    fn own_models_are_needed_only_for_the_terms_that_live_in_the_model() {
        let gains = DomainRandomization {
            kp_scale: ScaleRange::new(0.9, 1.1),
            ..DomainRandomization::OFF
        };
        assert!(gains.needs_own_models(Actuation::Position));
        assert!(!gains.needs_own_models(Actuation::Motor));
        let imu = DomainRandomization {
            gyro_noise_rad_s: 0.05,
            max_latency_physics_steps: 2,
            ..DomainRandomization::OFF
        };
        assert!(!imu.needs_own_models(Actuation::Position));
        let friction = DomainRandomization {
            friction_scale: ScaleRange::new(0.5, 1.25),
            ..DomainRandomization::OFF
        };
        assert!(friction.needs_own_models(Actuation::Motor));
        assert!(DomainRandomization::robot().needs_own_models(Actuation::Motor));
    }

    #[test]
    fn a_shared_model_is_never_written() {
        use g1_model::mjcf::{RobotOptions, Scene, Task};
        let sim =
            G1Sim::from_scene(&Scene::default_for(Task::Flat), &RobotOptions::default()).unwrap();
        let state = RobotState::at_rest(&g1_model::pose::DEFAULT_STANDING);
        let mut w = sim.world(&state).unwrap();
        let nominal = Nominal::of(&sim).unwrap();
        let s = DomainRandomization::robot().draw(&mut rng(), nominal.links.len());
        let e = apply(&mut w, &nominal, &s).unwrap_err();
        assert!(e.to_string().contains("shares its model"), "{e}");
        assert_eq!(
            sim.model().body_mass(),
            G1Sim::from_scene(&Scene::default_for(Task::Flat), &RobotOptions::default())
                .unwrap()
                .model()
                .body_mass()
        );
        // Its own model, once cloned elsewhere, is refused too.
        let xml = Scene::default_for(Task::Flat).to_mjcf(&RobotOptions::default());
        let mut own = own_world(&xml, &sim, &state).unwrap();
        apply(&mut own, &nominal, &s).unwrap();
        let held = Arc::clone(own.data().model());
        assert!(apply(&mut own, &nominal, &s).is_err());
        drop(held);
        // A nominal sample restores the scene's values exactly.
        apply(&mut own, &nominal, &DomainSample::nominal()).unwrap();
        let (a, b) = (read_params(own.data().model()), read_params(sim.model()));
        assert_eq!(own.data().model().body_mass(), sim.model().body_mass());
        assert_eq!(a.1, b.1);
        assert_eq!(a.2, b.2);
        for (x, y) in a.0.iter().zip(&b.0) {
            assert!(
                (x - y).abs() <= 1e-12 * y.abs().max(1.0),
                "subtree mass {x} vs {y}"
            );
        }
    }
}
