//! What the task layer reads off a world after every physics step: a [`Sample`] (plain data,
//! so reward terms and success criteria are pure functions that tests can feed constructed
//! samples), and the [`Sampler`] that takes one from a MuJoCo world.

use g1_model::mjcf::{Scene, Task};
use g1_model::{COLLIDERS, ColliderKind, LEFT_FOOT, LEFT_PALM, RIGHT_FOOT, RIGHT_PALM};
use g1_sim::{SimError, World};
use mujoco::Model;

use crate::geometry::Geometry;

/// The robot's end effectors that touch things on purpose, in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// Left foot (its 7 sole capsules).
    LeftFoot = 0,
    /// Right foot.
    RightFoot = 1,
    /// Left hand (its hand sphere).
    LeftHand = 2,
    /// Right hand.
    RightHand = 3,
}

/// Number of [`Part`]s.
pub const NUM_PARTS: usize = 4;

/// What an end effector touches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// The floor plane.
    Floor = 0,
    /// The task object's working face: the kick pad (any face), the box's top face, the hand
    /// patch's top, the log's upper half.
    Object = 1,
    /// The task object elsewhere: a side of the box or patch, the lower half of the log.
    ObjectSide = 2,
    /// The ball.
    Ball = 3,
}

/// Number of [`Surface`]s.
pub const NUM_SURFACES: usize = 4;

/// Contacts of one physics step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Contacts {
    /// Normal force on each [`Part`] from each [`Surface`], N (0: no contact).
    pub force_n: [[f64; NUM_SURFACES]; NUM_PARTS],
    /// A trunk collider (pelvis, torso, head) touches the floor or a scene object.
    pub trunk_on_env: bool,
    /// Another robot collider that is not a foot or hand (hips, thighs, shins, arms, wrists)
    /// touches the floor or a scene object.
    pub limb_on_env: bool,
    /// Any robot collider touches the ball.
    pub robot_on_ball: bool,
}

impl Contacts {
    /// Whether `part` touches `surface`.
    pub fn touches(&self, part: Part, surface: Surface) -> bool {
        self.force_n[part as usize][surface as usize] > 0.0
    }
}

/// The world after one physics step, as the task layer sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Pelvis origin in the world, m.
    pub pelvis_in_world_m: [f64; 3],
    /// Pelvis orientation, **wxyz**.
    pub pelvis_quat_wxyz: [f64; 4],
    /// Pelvis linear velocity in the world frame, m/s.
    pub pelvis_lin_vel_in_world_m_s: [f64; 3],
    /// Pelvis angular velocity in the pelvis frame, rad/s.
    pub pelvis_ang_vel_in_body_rad_s: [f64; 3],
    /// Left and right foot sites (sole level, ankle roll links) in the world, m.
    pub feet_in_world_m: [[f64; 3]; 2],
    /// Their velocities in the world, m/s (finite difference over the last physics step).
    pub feet_vel_in_world_m_s: [[f64; 3]; 2],
    /// Left and right palm sites in the world, m.
    pub palms_in_world_m: [[f64; 3]; 2],
    /// Ball centre in the world, m (zero without a ball).
    pub ball_in_world_m: [f64; 3],
    /// Ball velocity in the world, m/s.
    pub ball_vel_in_world_m_s: [f64; 3],
    /// Contacts.
    pub contacts: Contacts,
}

impl Sample {
    /// Pelvis uprightness (world-z of its body z axis).
    pub fn uprightness(&self) -> f64 {
        g1_model::contract::uprightness(&self.pelvis_quat_wxyz)
    }
    /// Pelvis linear speed, m/s.
    pub fn lin_speed_m_s(&self) -> f64 {
        norm(&self.pelvis_lin_vel_in_world_m_s)
    }
    /// Pelvis angular speed, rad/s.
    pub fn ang_speed_rad_s(&self) -> f64 {
        norm(&self.pelvis_ang_vel_in_body_rad_s)
    }
}

/// Euclidean norm.
pub fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// What a geom is to the task layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum GeomRole {
    /// A robot end effector.
    Part(Part),
    /// A trunk collider.
    Trunk,
    /// Another robot collider.
    Limb,
    /// The floor.
    Floor,
    /// The task's main object (pad, box, patch, log).
    Object,
    /// The ball.
    Ball,
    /// Another static scene geom (goal posts, the pad's post).
    Scenery,
}

/// Takes [`Sample`]s from worlds of one compiled scene (ids looked up once).
#[derive(Debug, Clone)]
pub struct Sampler {
    geometry: Geometry,
    roles: Vec<GeomRole>,
    sites: [usize; 4],
    ball: Option<(usize, usize)>,
}

/// Above this height (m, relative to the top face) a box / patch contact point counts as the
/// top face; the capsule soles touch within millimetres of it.
const TOP_FACE_TOLERANCE_M: f64 = 0.02;

impl Sampler {
    /// Look up the scene's objects in its compiled model.
    pub fn new(scene: &Scene, model: &Model) -> Result<Sampler, SimError> {
        let task = scene.task();
        let mut roles = vec![GeomRole::Scenery; model.ngeom()];
        let mut set = |name: &str, role: GeomRole| -> Result<(), SimError> {
            let g = model.geom_id(name)?;
            roles[g] = role;
            Ok(())
        };
        set("floor", GeomRole::Floor)?;
        for c in &COLLIDERS {
            // Reduced sole sets (`g1_model::mjcf::Soles`) keep some of the 7 capsules per foot;
            // at least one per foot is required below.
            if c.kind == ColliderKind::Foot && model.geom_id(c.name).is_err() {
                continue;
            }
            let left = c.name.starts_with("left_");
            let role = match c.kind {
                ColliderKind::Foot if left => GeomRole::Part(Part::LeftFoot),
                ColliderKind::Foot => GeomRole::Part(Part::RightFoot),
                ColliderKind::Hand if left => GeomRole::Part(Part::LeftHand),
                ColliderKind::Hand => GeomRole::Part(Part::RightHand),
                ColliderKind::Body
                    if matches!(
                        c.name,
                        "pelvis_collision" | "torso_collision" | "head_collision"
                    ) =>
                {
                    GeomRole::Trunk
                }
                ColliderKind::Body => GeomRole::Limb,
            };
            set(c.name, role)?;
        }
        match task {
            Task::KickTarget => set("kick_pad", GeomRole::Object)?,
            Task::Football => set("ball", GeomRole::Ball)?,
            Task::BoxJump => set("jump_box", GeomRole::Object)?,
            Task::Handstand => set("hand_patch", GeomRole::Object)?,
            Task::LogWalk => set("log", GeomRole::Object)?,
            Task::Flat | Task::Backflip => {}
        }
        for foot in [Part::LeftFoot, Part::RightFoot] {
            if !roles.contains(&GeomRole::Part(foot)) {
                return Err(SimError::Layout(format!(
                    "no sole collider of the {foot:?} in the model"
                )));
            }
        }
        let ball = if task == Task::Football {
            let j = model.joint_id("ball_joint")?;
            Some((model.joint_qpos_adr(j)?, model.joint_dof_adr(j)?))
        } else {
            None
        };
        let site = |s: &g1_model::SiteSpec| model.site_id(s.name).map_err(SimError::from);
        Ok(Sampler {
            geometry: Geometry::of(scene),
            roles,
            sites: [
                site(&LEFT_FOOT)?,
                site(&RIGHT_FOOT)?,
                site(&LEFT_PALM)?,
                site(&RIGHT_PALM)?,
            ],
            ball,
        })
    }

    /// The scene's geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Which surface of the main object a contact point is on.
    fn object_face(&self, p: &[f64; 3]) -> Surface {
        let g = &self.geometry;
        let top = match g.task() {
            Task::BoxJump => p[2] >= g.box_top_center_m[2] - TOP_FACE_TOLERANCE_M,
            Task::Handstand => p[2] >= g.patch_top_center_m[2] - TOP_FACE_TOLERANCE_M / 4.0,
            Task::LogWalk => p[2] >= g.log_axis_z_m,
            _ => true,
        };
        if top {
            Surface::Object
        } else {
            Surface::ObjectSide
        }
    }

    /// Take a sample. `prev_feet_in_world_m` are the feet of the previous sample (none right
    /// after a reset: zero foot velocity), `dt_s` the time since it.
    pub fn sample(
        &self,
        world: &World,
        prev_feet_in_world_m: Option<&[[f64; 3]; 2]>,
        dt_s: f64,
    ) -> Result<Sample, SimError> {
        let s = world.state();
        let d = world.data();
        let site = |i: usize| d.site_pos_in_world(self.sites[i]).map_err(SimError::from);
        let feet = [site(0)?, site(1)?];
        let palms = [site(2)?, site(3)?];
        let feet_vel = match prev_feet_in_world_m {
            Some(prev) if dt_s > 0.0 => {
                core::array::from_fn(|k| core::array::from_fn(|i| (feet[k][i] - prev[k][i]) / dt_s))
            }
            _ => [[0.0; 3]; 2],
        };
        let (ball_pos, ball_vel) = match self.ball {
            Some((qa, da)) => {
                let (qp, qv) = (d.qpos(), d.qvel());
                (
                    [qp[qa], qp[qa + 1], qp[qa + 2]],
                    [qv[da], qv[da + 1], qv[da + 2]],
                )
            }
            None => ([0.0; 3], [0.0; 3]),
        };
        let mut contacts = Contacts::default();
        for c in d.contacts() {
            let c = c?;
            let role = |g: usize| self.roles.get(g).copied().unwrap_or(GeomRole::Scenery);
            let (a, b) = (role(c.geom[0]), role(c.geom[1]));
            let force = c.wrench_in_contact_frame[0].abs();
            for (robot, other) in [(a, b), (b, a)] {
                let env = matches!(
                    other,
                    GeomRole::Floor | GeomRole::Object | GeomRole::Scenery
                );
                match robot {
                    GeomRole::Part(part) => {
                        let surface = match other {
                            GeomRole::Floor => Some(Surface::Floor),
                            GeomRole::Object => Some(self.object_face(&c.pos_in_world_m)),
                            GeomRole::Ball => Some(Surface::Ball),
                            _ => None,
                        };
                        if let Some(surface) = surface {
                            // A zero-force contact is still a touch (penetration within the
                            // margin): count it with a token force so the flag is set.
                            contacts.force_n[part as usize][surface as usize] += force.max(1e-9);
                        }
                        if other == GeomRole::Ball {
                            contacts.robot_on_ball = true;
                        }
                    }
                    GeomRole::Trunk | GeomRole::Limb => {
                        if other == GeomRole::Ball {
                            contacts.robot_on_ball = true;
                        } else if env {
                            if robot == GeomRole::Trunk {
                                contacts.trunk_on_env = true;
                            } else {
                                contacts.limb_on_env = true;
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
        Ok(Sample {
            pelvis_in_world_m: s.pelvis_in_world_m,
            pelvis_quat_wxyz: s.pelvis_quat_wxyz,
            pelvis_lin_vel_in_world_m_s: s.pelvis_lin_vel_in_world_m_s,
            pelvis_ang_vel_in_body_rad_s: s.pelvis_ang_vel_in_body_rad_s,
            feet_in_world_m: feet,
            feet_vel_in_world_m_s: feet_vel,
            palms_in_world_m: palms,
            ball_in_world_m: ball_pos,
            ball_vel_in_world_m_s: ball_vel,
            contacts,
        })
    }
}
