//! MJCF generation: the G1 and its six task scenes, from typed, parameterised descriptions.
//!
//! The generated XML is self-contained (no meshes, no includes). How the physics is integrated
//! (rate, solver, sole colliders, actuation) is a [`Physics`]: the 30 Hz policy is always an
//! integer decimation of the physics rate. With [`Actuation::Motor`] every actuator is a torque
//! `motor` on one joint, in motor order, with `ctrlrange` = ±effort limit: the joint PD
//! ([`crate::motor::pd_torque`]) is computed by the caller at physics rate and written to
//! `ctrl`, like the G1's motor drivers. With [`Actuation::Position`] MuJoCo closes the same PD
//! (convention gains, `forcerange` = ±effort limit) itself, its damping implicitly.
//!
//! Output is deterministic: floats are written with Rust's shortest round-trip formatting, so the
//! same description always produces byte-identical XML that MuJoCo parses back to the same values.

use core::fmt::Write;

pub use crate::task::{ObjectKind, Task, UnknownTask};

use crate::{BODIES, BodySpec, COLLIDERS, ColliderKind, JOINTS, ROOT_JOINT, SITES, Shape, pose};

/// Options for the robot part of a model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotOptions {
    /// Coulomb friction of every joint, N·m (menagerie g1_mjx: 0.1).
    pub joint_frictionloss_nm: f64,
    /// Whether robot links collide with each other (mjlab's full-collision set, with its excludes).
    pub self_collision: bool,
    /// How the physics is integrated.
    pub physics: Physics,
}

impl Default for RobotOptions {
    fn default() -> Self {
        Self {
            joint_frictionloss_nm: 0.1,
            self_collision: true,
            physics: Physics::REFERENCE,
        }
    }
}

impl RobotOptions {
    /// The default robot under other physics.
    pub fn with_physics(physics: Physics) -> Self {
        Self {
            physics,
            ..Self::default()
        }
    }
}

/// MuJoCo's constraint solver (`<option solver>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Solver {
    /// Newton's method (quadratic convergence; MuJoCo's default).
    Newton,
    /// Conjugate gradient.
    Cg,
}

/// MuJoCo's friction cone (`<option cone>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cone {
    /// Pyramidal (MuJoCo's default): 2 × (condim − 1) edges per contact.
    Pyramidal,
    /// Elliptic: exact Coulomb cone, one constraint row per friction direction.
    Elliptic,
}

/// Which of the 7 sole capsules per foot (the mjlab / menagerie set, `footK_collision`) the
/// model keeps. A capsule lying on a plane makes 2 contacts, so standing costs 4 × (capsules per
/// foot) contact points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Soles {
    /// All 7 (28 contacts standing).
    Seven,
    /// The outer pair and the centre line, capsules 2, 4, 6 (12 contacts standing; the same
    /// heel-to-toe length, 6 of the 7 capsules' ±18 mm of width without the two short toe tips
    /// at ±26 mm).
    Three,
    /// The outer pair, capsules 2 and 6 (8 contacts standing; same support rectangle as
    /// `Three`).
    Two,
}

impl Soles {
    /// Whether a foot collider of this name (`…_footK_collision`) is kept.
    pub fn keeps(self, collider_name: &str) -> bool {
        let k = collider_name
            .split("foot")
            .nth(1)
            .and_then(|r| r.chars().next())
            .and_then(|c| c.to_digit(10));
        match (self, k) {
            (Soles::Seven, _) | (_, None) => true,
            (Soles::Three, Some(k)) => matches!(k, 2 | 4 | 6),
            (Soles::Two, Some(k)) => matches!(k, 2 | 6),
        }
    }
    /// Capsules per foot.
    pub fn per_foot(self) -> usize {
        match self {
            Soles::Seven => 7,
            Soles::Three => 3,
            Soles::Two => 2,
        }
    }
}

/// Who closes the joint PD.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Actuation {
    /// The caller evaluates the motor PD before every physics step and writes torques to
    /// `motor` actuators (explicit in time, any gains per command: the G1's drivers).
    Motor,
    /// MuJoCo `position` actuators with the convention gains (`kp`, `kv`): `ctrl` is the joint
    /// target and the damping is integrated implicitly (`implicitfast`), which stays stable at
    /// lower physics rates. Only commands with the convention gains, no velocity target and no
    /// feed-forward can be applied (the trainer's); the runtime's damping mode cannot.
    Position,
}

/// How the physics is integrated. The trainer's choice and its measurement live with
/// [`Physics::TRAINING`]; [`Physics::REFERENCE`] is the high-fidelity setting the runtime's
/// simulator, the demo and the tests use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Physics {
    /// Physics steps per 30 Hz control period (8: 240 Hz).
    pub substeps: u32,
    /// Constraint solver.
    pub solver: Solver,
    /// Solver iterations (`<option iterations>`).
    pub iterations: u32,
    /// Line-search iterations (`<option ls_iterations>`).
    pub ls_iterations: u32,
    /// Friction cone.
    pub cone: Cone,
    /// Sole colliders.
    pub soles: Soles,
    /// Who closes the PD.
    pub actuation: Actuation,
}

impl Physics {
    /// 240 Hz × 8, Newton 10 / 20 iterations, pyramidal cone, 7 sole capsules, explicit motor
    /// PD: tracc's first setting, with which everything up to issue 10 was measured. The
    /// explicit PD needs this rate for the stand's stiff support chain
    /// ([`crate::motor::STAND_HOLD_STIFFNESS_SCALE`]: unstable at 180 Hz, measured).
    pub const REFERENCE: Physics = Physics {
        substeps: 8,
        solver: Solver::Newton,
        iterations: 10,
        ls_iterations: 20,
        cone: Cone::Pyramidal,
        soles: Soles::Seven,
        actuation: Actuation::Motor,
    };

    /// The trainer's physics, chosen by `trainer bench-sim --physics` on the training workload
    /// (speed and fidelity; the table is in the README): 120 Hz × 4, Newton 4 / 8 iterations,
    /// 2 capsules per sole, the PD as position servos. Measured here (2-core Xeon, 64 worlds,
    /// 2 threads, the real clip's stumbling workload): 2.7× the reference's env steps per
    /// second, open-loop replay within 2.5 mm of the reference physics over 0.5 s (chaos floor
    /// 0.7 mm). Why each part: 120 Hz is where the explicit motor PD at the convention gains
    /// goes unstable and the implicit servo damping does not; 2 sole capsules make 8 contacts
    /// standing instead of 28 with the same heel-to-toe support; 4 / 8 iterations replay within
    /// the chaos floor at 240 Hz. Not chosen: CG (3.5× but 126 mm off in 0.5 s), 90 Hz (3.4×,
    /// 4.3 mm). The runtime's simulator keeps [`Physics::REFERENCE`] (its damping mode needs
    /// motor torques), so every policy crosses from this physics to that one: `trainer eval
    /// --physics reference` measures the crossing.
    pub const TRAINING: Physics = Physics {
        substeps: 4,
        solver: Solver::Newton,
        iterations: 4,
        ls_iterations: 8,
        cone: Cone::Pyramidal,
        soles: Soles::Two,
        actuation: Actuation::Position,
    };

    /// Physics time step, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / (30.0 * self.substeps as f64)
    }

    /// Physics rate, Hz.
    pub fn rate_hz(&self) -> u32 {
        30 * self.substeps
    }

    /// A short name: the preset's (`reference`, `training`) or the settings as
    /// [`Physics::parse`] reads them.
    pub fn name(&self) -> String {
        if *self == Physics::REFERENCE {
            return "reference".into();
        }
        if *self == Physics::TRAINING {
            return "training".into();
        }
        self.settings()
    }

    /// The settings as `key=value` pairs ([`Physics::parse`] reads them back).
    pub fn settings(&self) -> String {
        format!(
            "hz={},solver={},iter={},ls={},cone={},soles={},act={}",
            self.rate_hz(),
            match self.solver {
                Solver::Newton => "newton",
                Solver::Cg => "cg",
            },
            self.iterations,
            self.ls_iterations,
            match self.cone {
                Cone::Pyramidal => "pyramidal",
                Cone::Elliptic => "elliptic",
            },
            self.soles.per_foot(),
            match self.actuation {
                Actuation::Motor => "motor",
                Actuation::Position => "position",
            }
        )
    }

    /// Parse a preset name (`reference`, `training`) or comma-separated overrides of the
    /// reference, e.g. `hz=120,iter=4,ls=8,soles=2,act=position` (keys: `hz` (a multiple of 30),
    /// `solver` (newton|cg), `iter`, `ls`, `cone` (pyramidal|elliptic), `soles` (7|3|2), `act`
    /// (motor|position)); a leading preset name may be overridden: `training,hz=240`.
    pub fn parse(text: &str) -> Result<Physics, String> {
        let mut p = Physics::REFERENCE;
        for (i, item) in text.split(',').map(str::trim).enumerate() {
            match item {
                "reference" if i == 0 => p = Physics::REFERENCE,
                "training" if i == 0 => p = Physics::TRAINING,
                _ => {
                    let (k, val) = item.split_once('=').ok_or_else(|| {
                        format!("physics `{text}`: `{item}` is not a preset or key=value")
                    })?;
                    let num = |what: &str| {
                        val.parse::<u32>().ok().filter(|&n| n > 0).ok_or_else(|| {
                            format!("physics `{text}`: {what} `{val}` is not a positive integer")
                        })
                    };
                    match k {
                        "hz" => {
                            let hz = num("hz")?;
                            if hz % 30 != 0 {
                                return Err(format!(
                                    "physics `{text}`: hz={hz} is not a multiple of the 30 Hz control rate"
                                ));
                            }
                            p.substeps = hz / 30;
                        }
                        "iter" => p.iterations = num("iter")?,
                        "ls" => p.ls_iterations = num("ls")?,
                        "solver" => {
                            p.solver = match val {
                                "newton" => Solver::Newton,
                                "cg" => Solver::Cg,
                                _ => {
                                    return Err(format!(
                                        "physics `{text}`: solver `{val}` is not newton|cg"
                                    ));
                                }
                            }
                        }
                        "cone" => {
                            p.cone = match val {
                                "pyramidal" => Cone::Pyramidal,
                                "elliptic" => Cone::Elliptic,
                                _ => {
                                    return Err(format!(
                                        "physics `{text}`: cone `{val}` is not pyramidal|elliptic"
                                    ));
                                }
                            }
                        }
                        "soles" => {
                            p.soles = match val {
                                "7" => Soles::Seven,
                                "3" => Soles::Three,
                                "2" => Soles::Two,
                                _ => {
                                    return Err(format!(
                                        "physics `{text}`: soles `{val}` is not 7|3|2"
                                    ));
                                }
                            }
                        }
                        "act" => {
                            p.actuation = match val {
                                "motor" => Actuation::Motor,
                                "position" => Actuation::Position,
                                _ => {
                                    return Err(format!(
                                        "physics `{text}`: act `{val}` is not motor|position"
                                    ));
                                }
                            }
                        }
                        _ => return Err(format!("physics `{text}`: unknown key `{k}`")),
                    }
                }
            }
        }
        Ok(p)
    }

    fn option_line(&self) -> String {
        format!(
            "<option timestep=\"{}\" integrator=\"implicitfast\" solver=\"{}\" cone=\"{}\" iterations=\"{}\" ls_iterations=\"{}\"/>",
            self.dt_s(),
            match self.solver {
                Solver::Newton => "Newton",
                Solver::Cg => "CG",
            },
            match self.cone {
                Cone::Pyramidal => "pyramidal",
                Cone::Elliptic => "elliptic",
            },
            self.iterations,
            self.ls_iterations
        )
    }
}

/// Kick target: a rigid pad on a post in front of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KickTarget {
    /// Pad centre in the world, m.
    pub pad_center_m: [f64; 3],
    /// Pad half-extents (x thickness, y width, z height), m.
    pub pad_half_size_m: [f64; 3],
}

impl Default for KickTarget {
    fn default() -> Self {
        Self {
            pad_center_m: [0.55, 0.0, 0.45],
            pad_half_size_m: [0.03, 0.2, 0.15],
        }
    }
}

/// Football: a free ball in front of the robot and a goal (region + posts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Football {
    /// Ball centre at rest, m (z is set from the radius if below it).
    pub ball_pos_m: [f64; 3],
    /// Ball radius, m (size 5: 0.11).
    pub ball_radius_m: f64,
    /// Ball mass, kg (size 5: 0.43).
    pub ball_mass_kg: f64,
    /// Goal mouth centre on the floor line, m.
    pub goal_center_m: [f64; 3],
    /// Goal region half-extents (depth, half width, half height), m.
    pub goal_half_size_m: [f64; 3],
}

impl Default for Football {
    fn default() -> Self {
        Self {
            ball_pos_m: [0.3, -0.1, 0.11],
            ball_radius_m: 0.11,
            ball_mass_kg: 0.43,
            goal_center_m: [4.0, 0.0, 0.0],
            goal_half_size_m: [0.3, 1.0, 0.5],
        }
    }
}

/// Backflip: a marked landing region on the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backflip {
    /// Region centre on the floor, m.
    pub landing_center_m: [f64; 3],
    /// Region half-extents in x and y, m.
    pub landing_half_size_m: [f64; 2],
}

impl Default for Backflip {
    fn default() -> Self {
        Self {
            landing_center_m: [-0.3, 0.0, 0.0],
            landing_half_size_m: [0.4, 0.35],
        }
    }
}

/// Box jump: a rigid box standing on the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxJump {
    /// Box centre in x, y, m (it stands on the floor).
    pub box_center_xy_m: [f64; 2],
    /// Box half-extents, m (z half-extent = half the box height).
    pub box_half_size_m: [f64; 3],
}

impl Default for BoxJump {
    fn default() -> Self {
        Self {
            box_center_xy_m: [0.7, 0.0],
            box_half_size_m: [0.3, 0.4, 0.15],
        }
    }
}

/// Handstand: a thin high-friction patch for the hands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Handstand {
    /// Patch centre in x, y, m (it lies on the floor).
    pub patch_center_xy_m: [f64; 2],
    /// Patch half-extents, m.
    pub patch_half_size_m: [f64; 3],
    /// Sliding friction of the patch.
    pub friction: f64,
}

impl Default for Handstand {
    fn default() -> Self {
        Self {
            patch_center_xy_m: [0.45, 0.0],
            patch_half_size_m: [0.3, 0.4, 0.01],
            friction: 1.2,
        }
    }
}

/// Log walk: a fixed cylinder lying along +x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogWalk {
    /// Start of the log axis (x, y), m.
    pub start_xy_m: [f64; 2],
    /// Log length along +x, m.
    pub length_m: f64,
    /// Log radius, m.
    pub radius_m: f64,
    /// Height of the log axis above the floor, m (≥ radius: it rests on the floor or on blocks).
    pub axis_height_m: f64,
}

impl Default for LogWalk {
    fn default() -> Self {
        Self {
            start_xy_m: [0.3, 0.0],
            length_m: 3.0,
            radius_m: 0.1,
            axis_height_m: 0.1,
        }
    }
}

/// A scene: the G1 on a floor plus one task's objects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scene {
    /// Floor only.
    Flat,
    /// Kick target.
    KickTarget(KickTarget),
    /// Football.
    Football(Football),
    /// Backflip.
    Backflip(Backflip),
    /// Box jump.
    BoxJump(BoxJump),
    /// Handstand.
    Handstand(Handstand),
    /// Log walk.
    LogWalk(LogWalk),
}

impl Scene {
    /// The task's scene with default parameters.
    pub fn default_for(task: Task) -> Scene {
        match task {
            Task::Flat => Scene::Flat,
            Task::KickTarget => Scene::KickTarget(KickTarget::default()),
            Task::Football => Scene::Football(Football::default()),
            Task::Backflip => Scene::Backflip(Backflip::default()),
            Task::BoxJump => Scene::BoxJump(BoxJump::default()),
            Task::Handstand => Scene::Handstand(Handstand::default()),
            Task::LogWalk => Scene::LogWalk(LogWalk::default()),
        }
    }

    /// Which task this scene is for.
    pub fn task(&self) -> Task {
        match self {
            Scene::Flat => Task::Flat,
            Scene::KickTarget(_) => Task::KickTarget,
            Scene::Football(_) => Task::Football,
            Scene::Backflip(_) => Task::Backflip,
            Scene::BoxJump(_) => Task::BoxJump,
            Scene::Handstand(_) => Task::Handstand,
            Scene::LogWalk(_) => Task::LogWalk,
        }
    }

    /// Height of the static surface a foot (or hand) would stand on at `xy_m` in the world, m:
    /// the floor (0), the box top over the box's footprint, the patch top over the hand patch,
    /// the log's upper surface over the log's footprint (`axis height + √(r² − dy²)`). Moving
    /// objects (the ball) and markers (regions, the goal) are not surfaces; the kick pad is a
    /// vertical target, not a support. Retargeting grounds feet on this, the task layer measures
    /// heights above it.
    pub fn support_height_m(&self, xy_m: [f64; 2]) -> f64 {
        self.support_surface_m(xy_m).0
    }

    /// [`Scene::support_height_m`] and the name of that surface: `floor`, `box top`,
    /// `patch top` or `log top` (the retargeting report counts planted frames per surface).
    pub fn support_surface_m(&self, xy_m: [f64; 2]) -> (f64, &'static str) {
        const FLOOR: (f64, &str) = (0.0, "floor");
        let [x, y] = xy_m;
        // A box standing on the floor: its top over its footprint.
        let top = |center: [f64; 2], h: [f64; 3], name: &'static str| {
            if (x - center[0]).abs() <= h[0] && (y - center[1]).abs() <= h[1] {
                (2.0 * h[2], name)
            } else {
                FLOOR
            }
        };
        match self {
            Scene::BoxJump(b) => top(b.box_center_xy_m, b.box_half_size_m, "box top"),
            Scene::Handstand(hs) => top(hs.patch_center_xy_m, hs.patch_half_size_m, "patch top"),
            Scene::LogWalk(l) => {
                let [sx, sy] = l.start_xy_m;
                let dy = y - sy;
                if x >= sx && x <= sx + l.length_m && dy.abs() < l.radius_m {
                    (
                        l.axis_height_m.max(l.radius_m)
                            + (l.radius_m * l.radius_m - dy * dy).sqrt(),
                        "log top",
                    )
                } else {
                    FLOOR
                }
            }
            Scene::Flat | Scene::KickTarget(_) | Scene::Football(_) | Scene::Backflip(_) => FLOOR,
        }
    }

    /// Extra `qpos` entries the scene adds after the robot's 36 (free objects), at rest.
    fn object_qpos(&self) -> Vec<f64> {
        match self {
            Scene::Football(f) => {
                let p = f.ball_pos_m;
                vec![p[0], p[1], p[2].max(f.ball_radius_m), 1.0, 0.0, 0.0, 0.0]
            }
            _ => Vec::new(),
        }
    }

    /// The complete MJCF of this scene.
    pub fn to_mjcf(&self, robot: &RobotOptions) -> String {
        let mut x = Xml::default();
        x.line(&format!(
            "<mujoco model=\"g1_{}\">",
            self.task().name().replace('-', "_")
        ));
        x.indent += 1;
        x.line("<compiler angle=\"radian\" autolimits=\"true\"/>");
        x.line(&robot.physics.option_line());

        x.line("<asset>");
        x.indent += 1;
        x.line("<texture name=\"grid\" type=\"2d\" builtin=\"checker\" rgb1=\".2 .3 .4\" rgb2=\".1 .2 .3\" width=\"512\" height=\"512\"/>");
        x.line("<material name=\"grid\" texture=\"grid\" texrepeat=\"1 1\" texuniform=\"true\" reflectance=\".2\"/>");
        x.indent -= 1;
        x.line("</asset>");
        x.line("<worldbody>");
        x.indent += 1;
        x.line("<light name=\"sun\" pos=\"0 0 4\" dir=\"0 0 -1\" directional=\"true\"/>");
        x.line("<geom name=\"floor\" type=\"plane\" size=\"0 0 0.05\" material=\"grid\" condim=\"3\"/>");
        robot_body(&mut x, 0, robot);
        self.objects(&mut x);
        x.indent -= 1;
        x.line("</worldbody>");
        robot_contacts(&mut x, robot);
        robot_actuators(&mut x, robot.physics.actuation);
        robot_sensors(&mut x);
        let extra = self.object_qpos();
        x.line("<keyframe>");
        x.indent += 1;
        for key in pose::KEYFRAMES {
            let mut qpos = key.qpos().to_vec();
            qpos.extend_from_slice(&extra);
            x.line(&format!(
                "<key name=\"{}\" qpos=\"{}\"/>",
                key.name,
                v(&qpos)
            ));
        }
        x.indent -= 1;
        x.line("</keyframe>");
        x.indent -= 1;
        x.line("</mujoco>");
        x.out
    }

    fn objects(&self, x: &mut Xml) {
        const MARKER: &str = "contype=\"0\" conaffinity=\"0\" group=\"2\"";
        match self {
            Scene::Flat => {}
            Scene::KickTarget(k) => {
                let c = k.pad_center_m;
                x.line(&format!(
                    "<geom name=\"kick_pad\" type=\"box\" pos=\"{}\" size=\"{}\" rgba=\"0.9 0.4 0.1 1\" condim=\"3\"/>",
                    v(&c),
                    v(&k.pad_half_size_m)
                ));
                let post_half = (c[2] - k.pad_half_size_m[2]) / 2.0;
                if post_half > 0.0 {
                    x.line(&format!(
                        "<geom name=\"kick_pad_post\" type=\"box\" pos=\"{}\" size=\"0.02 0.02 {}\" rgba=\"0.5 0.5 0.5 1\"/>",
                        v(&[c[0] + k.pad_half_size_m[0] + 0.02, c[1], post_half]),
                        post_half
                    ));
                }
                x.line(&format!(
                    "<site name=\"kick_pad_center\" pos=\"{}\"/>",
                    v(&c)
                ));
            }
            Scene::Football(f) => {
                let r = f.ball_radius_m;
                let p = f.ball_pos_m;
                x.line(&format!(
                    "<body name=\"ball\" pos=\"{}\">",
                    v(&[p[0], p[1], p[2].max(r)])
                ));
                x.indent += 1;
                x.line("<freejoint name=\"ball_joint\"/>");
                // Hollow sphere inertia: 2/3 m r².
                let i = 2.0 / 3.0 * f.ball_mass_kg * r * r;
                x.line(&format!(
                    "<geom name=\"ball\" type=\"sphere\" size=\"{r}\" mass=\"{}\" condim=\"6\" friction=\"0.7 0.01 0.01\" rgba=\"1 1 1 1\"/>",
                    f.ball_mass_kg
                ));
                x.line(&format!(
                    "<inertial pos=\"0 0 0\" mass=\"{}\" diaginertia=\"{i} {i} {i}\"/>",
                    f.ball_mass_kg
                ));
                x.indent -= 1;
                x.line("</body>");
                let g = f.goal_center_m;
                let h = f.goal_half_size_m;
                x.line(&format!(
                    "<geom name=\"goal_region\" type=\"box\" pos=\"{}\" size=\"{}\" rgba=\"0.2 0.9 0.2 0.2\" {MARKER}/>",
                    v(&[g[0] + h[0], g[1], g[2] + h[2]]),
                    v(&h)
                ));
                x.line(&format!(
                    "<site name=\"goal_center\" pos=\"{}\"/>",
                    v(&[g[0], g[1], g[2] + h[2]])
                ));
                let post = 0.04;
                for (name, y) in [
                    ("goal_post_left", g[1] + h[1]),
                    ("goal_post_right", g[1] - h[1]),
                ] {
                    x.line(&format!(
                        "<geom name=\"{name}\" type=\"capsule\" fromto=\"{}\" size=\"{post}\" rgba=\"1 1 1 1\"/>",
                        v(&[g[0], y, 0.0, g[0], y, g[2] + 2.0 * h[2]])
                    ));
                }
                x.line(&format!(
                    "<geom name=\"goal_crossbar\" type=\"capsule\" fromto=\"{}\" size=\"{post}\" rgba=\"1 1 1 1\"/>",
                    v(&[g[0], g[1] - h[1], g[2] + 2.0 * h[2], g[0], g[1] + h[1], g[2] + 2.0 * h[2]])
                ));
            }
            Scene::Backflip(b) => {
                let c = b.landing_center_m;
                x.line(&format!(
                    "<geom name=\"landing_region\" type=\"box\" pos=\"{}\" size=\"{} {} 0.001\" rgba=\"0.2 0.6 1 0.4\" {MARKER}/>",
                    v(&[c[0], c[1], c[2] + 0.001]),
                    b.landing_half_size_m[0],
                    b.landing_half_size_m[1]
                ));
                x.line(&format!(
                    "<site name=\"landing_center\" pos=\"{}\"/>",
                    v(&c)
                ));
            }
            Scene::BoxJump(b) => {
                let [cx, cy] = b.box_center_xy_m;
                let h = b.box_half_size_m;
                x.line(&format!(
                    "<geom name=\"jump_box\" type=\"box\" pos=\"{}\" size=\"{}\" rgba=\"0.6 0.45 0.3 1\" condim=\"3\" friction=\"1 0.005 0.0001\"/>",
                    v(&[cx, cy, h[2]]),
                    v(&h)
                ));
                x.line(&format!(
                    "<site name=\"jump_box_top\" pos=\"{}\"/>",
                    v(&[cx, cy, 2.0 * h[2]])
                ));
            }
            Scene::Handstand(hs) => {
                let [cx, cy] = hs.patch_center_xy_m;
                let h = hs.patch_half_size_m;
                x.line(&format!(
                    "<geom name=\"hand_patch\" type=\"box\" pos=\"{}\" size=\"{}\" rgba=\"0.8 0.2 0.6 1\" condim=\"3\" priority=\"2\" friction=\"{} 0.005 0.0001\"/>",
                    v(&[cx, cy, h[2]]),
                    v(&h),
                    hs.friction
                ));
                x.line(&format!(
                    "<site name=\"hand_patch_center\" pos=\"{}\"/>",
                    v(&[cx, cy, 2.0 * h[2]])
                ));
            }
            Scene::LogWalk(l) => {
                let [sx, sy] = l.start_xy_m;
                let z = l.axis_height_m.max(l.radius_m);
                x.line(&format!(
                    "<geom name=\"log\" type=\"cylinder\" fromto=\"{}\" size=\"{}\" rgba=\"0.45 0.3 0.15 1\" condim=\"3\" friction=\"1 0.005 0.0001\"/>",
                    v(&[sx, sy, z, sx + l.length_m, sy, z]),
                    l.radius_m
                ));
                let top = z + l.radius_m;
                x.line(&format!(
                    "<site name=\"log_start\" pos=\"{}\"/>",
                    v(&[sx, sy, top])
                ));
                x.line(&format!(
                    "<site name=\"log_end\" pos=\"{}\"/>",
                    v(&[sx + l.length_m, sy, top])
                ));
            }
        }
    }
}

/// MJCF of the robot alone on a flat floor (the `flat` scene).
pub fn robot_mjcf(robot: &RobotOptions) -> String {
    Scene::Flat.to_mjcf(robot)
}

#[derive(Default)]
struct Xml {
    out: String,
    indent: usize,
}

impl Xml {
    fn line(&mut self, s: &str) {
        for _ in 0..self.indent {
            self.out.push_str("  ");
        }
        self.out.push_str(s);
        self.out.push('\n');
    }
}

/// Space-separated floats with shortest round-trip formatting.
fn v(xs: &[f64]) -> String {
    let mut s = String::new();
    for (i, x) in xs.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        // Writing to a String cannot fail.
        let _ = write!(s, "{x}");
    }
    s
}

fn robot_body(x: &mut Xml, index: usize, robot: &RobotOptions) {
    let b: &BodySpec = &BODIES[index];
    let quat = if b.quat_in_parent_wxyz == [1.0, 0.0, 0.0, 0.0] {
        String::new()
    } else {
        format!(" quat=\"{}\"", v(&b.quat_in_parent_wxyz))
    };
    x.line(&format!(
        "<body name=\"{}\" pos=\"{}\"{quat}>",
        b.name,
        v(&b.pos_in_parent_m)
    ));
    x.indent += 1;
    match b.joint {
        None => x.line(&format!("<freejoint name=\"{ROOT_JOINT}\"/>")),
        Some(id) => {
            let j = id.spec();
            x.line(&format!(
                "<joint name=\"{}\" axis=\"{}\" range=\"{} {}\" armature=\"{}\" frictionloss=\"{}\" actuatorfrcrange=\"{} {}\"/>",
                j.name,
                v(&j.axis.vector()),
                j.range_rad.0,
                j.range_rad.1,
                j.armature_kg_m2,
                robot.joint_frictionloss_nm,
                -j.effort_limit_nm,
                j.effort_limit_nm
            ));
        }
    }
    x.line(&format!(
        "<inertial pos=\"{}\" quat=\"{}\" mass=\"{}\" diaginertia=\"{}\"/>",
        v(&b.com_in_body_m),
        v(&b.inertia_frame_wxyz),
        b.mass_kg,
        v(&b.diag_inertia_kg_m2)
    ));
    let mask = if robot.self_collision {
        "contype=\"1\" conaffinity=\"1\""
    } else {
        "contype=\"2\" conaffinity=\"1\""
    };
    for c in COLLIDERS
        .iter()
        .filter(|c| c.body == index)
        .filter(|c| c.kind != ColliderKind::Foot || robot.physics.soles.keeps(c.name))
    {
        let contact = match c.kind {
            ColliderKind::Foot => "condim=\"3\" priority=\"1\" friction=\"0.6 0.005 0.0001\"",
            ColliderKind::Hand => "condim=\"3\" priority=\"1\" friction=\"1 0.005 0.0001\"",
            ColliderKind::Body => "condim=\"1\"",
        };
        let shape = match c.shape {
            Shape::Sphere { radius_m, center_m } => {
                format!(
                    "type=\"sphere\" size=\"{radius_m}\" pos=\"{}\"",
                    v(&center_m)
                )
            }
            Shape::Capsule {
                radius_m,
                from_m,
                to_m,
            } => {
                let mut ft = from_m.to_vec();
                ft.extend_from_slice(&to_m);
                format!("type=\"capsule\" size=\"{radius_m}\" fromto=\"{}\"", v(&ft))
            }
        };
        x.line(&format!(
            "<geom name=\"{}\" {shape} {contact} {mask} group=\"3\" density=\"0\"/>",
            c.name
        ));
    }
    for s in SITES.iter().filter(|s| s.body == b.name) {
        x.line(&format!(
            "<site name=\"{}\" pos=\"{}\" size=\"0.01\"/>",
            s.name,
            v(&s.pos_in_body_m)
        ));
    }
    for child in (0..BODIES.len()).filter(|&c| BODIES[c].parent == Some(index)) {
        robot_body(x, child, robot);
    }
    x.indent -= 1;
    x.line("</body>");
}

fn robot_contacts(x: &mut Xml, robot: &RobotOptions) {
    if !robot.self_collision {
        return;
    }
    // mjlab's excludes for the full-collision set (parent-child pairs are excluded by MuJoCo).
    x.line("<contact>");
    x.indent += 1;
    for side in ["left", "right"] {
        x.line(&format!(
            "<exclude body1=\"pelvis\" body2=\"{side}_hip_roll_link\"/>"
        ));
        x.line(&format!(
            "<exclude body1=\"{side}_elbow_link\" body2=\"{side}_wrist_pitch_link\"/>"
        ));
    }
    x.indent -= 1;
    x.line("</contact>");
}

fn robot_actuators(x: &mut Xml, actuation: Actuation) {
    x.line("<actuator>");
    x.indent += 1;
    for j in &JOINTS {
        match actuation {
            Actuation::Motor => x.line(&format!(
                "<motor name=\"{}\" joint=\"{}\" ctrlrange=\"{} {}\"/>",
                actuator_name(j.name),
                j.name,
                -j.effort_limit_nm,
                j.effort_limit_nm
            )),
            Actuation::Position => x.line(&format!(
                "<position name=\"{}\" joint=\"{}\" kp=\"{}\" kv=\"{}\" forcerange=\"{} {}\"/>",
                actuator_name(j.name),
                j.name,
                j.kp(),
                j.kd(),
                -j.effort_limit_nm,
                j.effort_limit_nm
            )),
        }
    }
    x.indent -= 1;
    x.line("</actuator>");
}

/// Actuator name of a joint: the joint name without its `_joint` suffix.
pub fn actuator_name(joint_name: &str) -> &str {
    joint_name.strip_suffix("_joint").unwrap_or(joint_name)
}

/// Sensor names at an IMU site: orientation (wxyz, world), gyro (rad/s, site frame),
/// accelerometer (m/s², site frame, includes gravity), velocimeter (m/s, site frame).
pub fn imu_sensor_names(site: &str) -> [String; 4] {
    [
        format!("{site}_quat"),
        format!("{site}_gyro"),
        format!("{site}_acc"),
        format!("{site}_linvel"),
    ]
}

fn robot_sensors(x: &mut Xml) {
    x.line("<sensor>");
    x.indent += 1;
    for site in [crate::IMU_PELVIS.name, crate::IMU_TORSO.name] {
        let [q, g, a, lv] = imu_sensor_names(site);
        x.line(&format!(
            "<framequat name=\"{q}\" objtype=\"site\" objname=\"{site}\"/>"
        ));
        x.line(&format!("<gyro name=\"{g}\" site=\"{site}\"/>"));
        x.line(&format!("<accelerometer name=\"{a}\" site=\"{site}\"/>"));
        x.line(&format!("<velocimeter name=\"{lv}\" site=\"{site}\"/>"));
    }
    x.indent -= 1;
    x.line("</sensor>");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_names_round_trip() {
        for t in Task::ALL {
            assert_eq!(t.name().parse::<Task>(), Ok(t));
            assert_eq!(Scene::default_for(t).task(), t);
        }
        assert!(
            "jump"
                .parse::<Task>()
                .unwrap_err()
                .to_string()
                .contains("box-jump")
        );
    }

    #[test]
    fn mjcf_is_deterministic_and_names_objects() {
        for t in Task::ALL {
            let a = Scene::default_for(t).to_mjcf(&RobotOptions::default());
            let b = Scene::default_for(t).to_mjcf(&RobotOptions::default());
            assert_eq!(a, b);
            for (_, name) in t.objects() {
                assert!(a.contains(&format!("name=\"{name}\"")), "{t}: {name}");
            }
        }
    }

    #[test]
    fn support_heights_follow_the_objects() {
        let b = Scene::default_for(Task::BoxJump);
        assert_eq!(b.support_height_m([0.0, 0.0]), 0.0);
        assert_eq!(b.support_height_m([0.7, 0.3]), 0.3);
        assert_eq!(b.support_height_m([1.01, 0.0]), 0.0);
        let l = Scene::default_for(Task::LogWalk);
        assert!((l.support_height_m([1.0, 0.0]) - 0.2).abs() < 1e-12);
        assert!((l.support_height_m([1.0, 0.06]) - (0.1 + 0.08)).abs() < 1e-12);
        assert_eq!(l.support_height_m([1.0, 0.2]), 0.0);
        assert_eq!(l.support_height_m([0.2, 0.0]), 0.0);
        let h = Scene::default_for(Task::Handstand);
        assert!((h.support_height_m([0.45, 0.0]) - 0.02).abs() < 1e-12);
        for t in [Task::Flat, Task::KickTarget, Task::Football, Task::Backflip] {
            assert_eq!(Scene::default_for(t).support_height_m([0.5, 0.0]), 0.0);
        }
    }

    #[test]
    fn floats_round_trip() {
        let s = v(&[crate::PHYSICS_DT_S, 0.1, -2.5307]);
        let back: Vec<f64> = s.split(' ').map(|t| t.parse().unwrap()).collect();
        assert_eq!(back, vec![crate::PHYSICS_DT_S, 0.1, -2.5307]);
    }

    #[test]
    fn physics_settings_round_trip_and_bad_ones_are_named() {
        assert_eq!(Physics::REFERENCE.dt_s(), crate::PHYSICS_DT_S);
        assert_eq!(Physics::REFERENCE.substeps as usize, crate::DECIMATION);
        let p = Physics::parse("hz=120,iter=4,ls=8,soles=2,act=position,cone=elliptic,solver=cg")
            .unwrap();
        assert_eq!(p.substeps, 4);
        assert_eq!(
            (p.iterations, p.ls_iterations, p.soles, p.actuation),
            (4, 8, Soles::Two, Actuation::Position)
        );
        assert_eq!((p.cone, p.solver), (Cone::Elliptic, Solver::Cg));
        assert_eq!(Physics::parse(&p.settings()), Ok(p));
        assert_eq!(Physics::parse(&p.name()), Ok(p));
        assert_eq!(Physics::parse("reference"), Ok(Physics::REFERENCE));
        assert_eq!(Physics::parse("training"), Ok(Physics::TRAINING));
        assert_eq!(
            Physics::parse(&Physics::TRAINING.name()),
            Ok(Physics::TRAINING)
        );
        for bad in [
            "hz=100",
            "hz=0",
            "iter=x",
            "soles=5",
            "act=torque",
            "fast",
            "speed=1",
        ] {
            let e = Physics::parse(bad).unwrap_err();
            assert!(e.contains(bad.split('=').next().unwrap()), "{bad}: {e}");
        }
    }

    #[test]
    fn physics_settings_reach_the_xml() {
        let p = Physics::parse("hz=120,iter=4,ls=8,soles=2,act=position").unwrap();
        let x = Scene::Flat.to_mjcf(&RobotOptions::with_physics(p));
        assert!(x.contains("timestep=\"0.008333333333333333\""));
        assert!(x.contains("iterations=\"4\" ls_iterations=\"8\""));
        // Soles 2 and 6 only, per foot; no other collider dropped.
        let capsules = |x: &str| {
            (1..=7)
                .map(|k| x.matches(&format!("_foot{k}_collision")).count())
                .sum::<usize>()
        };
        let soles = capsules(&x);
        assert_eq!(soles, 4, "{soles} sole capsules");
        assert!(x.contains("left_foot2_collision") && x.contains("right_foot6_collision"));
        assert!(!x.contains("left_foot4_collision"));
        assert_eq!(x.matches("<position ").count(), crate::NUM_JOINTS);
        assert!(!x.contains("<motor "));
        let r = Scene::Flat.to_mjcf(&RobotOptions::default());
        assert_eq!(capsules(&r), 14);
        assert_eq!(r.matches("<motor ").count(), crate::NUM_JOINTS);
        assert!(r.contains("iterations=\"10\" ls_iterations=\"20\""));
    }
}
