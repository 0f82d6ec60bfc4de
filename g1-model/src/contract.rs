//! The observation and action contract between the trainer and the runtime.
//!
//! One `no_std`, allocation-free definition, used by both sides so they cannot drift: the
//! observation layout (with a versioned descriptor that files are checked against), the
//! τ-conditioned masking of the reference block, and the action → joint-target mapping.
//!
//! ## Observation layout, version [`LAYOUT_VERSION`]
//! `obs = [proprioception (100) | task (d_task) | reference (18)]`, `f32`, in this order:
//!
//! | field | size | frame, units |
//! |---|---|---|
//! | `root_pos_in_world_m` | 3 | pelvis origin, world (Z-up), m |
//! | `root_quat_wxyz` | 4 | pelvis orientation in the world, **wxyz**, sign fixed to w ≥ 0 |
//! | `root_lin_vel_in_body_m_s` | 3 | pelvis linear velocity, pelvis frame, m/s |
//! | `root_ang_vel_in_body_rad_s` | 3 | pelvis angular velocity, pelvis frame (IMU gyro), rad/s |
//! | `q_minus_default_rad` | 29 | joint positions − default standing pose, motor order, rad |
//! | `dq_rad_s` | 29 | joint velocities, motor order, rad/s |
//! | `prev_action` | 29 | the previous normalised action |
//! | task fields | d_task | per task, see [`task_fields`]; positions in the heading frame |
//! | `ref_active` | 1 | 1 while the reference is followed (t < τ) |
//! | `ref_phase` | 1 | t / reference duration, clamped to [0, 1] |
//! | `ref_release_time_s` | 1 | τ, s from episode start |
//! | `ref_root_offset_in_heading_m` | 3 | reference pelvis − pelvis, heading frame, m |
//! | `ref_{left,right}_{hand,foot}_offset_in_heading_m` | 4 × 3 | reference − current, heading frame, m |
//!
//! The **heading frame** is the pelvis yaw frame: world axes rotated about +Z by the pelvis
//! heading, origin at the pelvis. The reference block is **zeroed at and after τ** (`t ≥ τ`).
//!
//! ## The richer reference block, version [`RICH_LAYOUT_VERSION`] (opt-in)
//! [`ReferenceBlock::Rich`] appends to the 18 values what the public G1 trackers give their
//! policies — the reference's joint positions and velocities and its root orientation — masked
//! at τ exactly like the 18 (so `ref_active` stays the block's first value):
//!
//! | field | size | frame, units |
//! |---|---|---|
//! | `ref_q_minus_default_rad` | 29 | reference joint positions − default standing pose, rad |
//! | `ref_dq_rad_s` | 29 | reference joint velocities, rad/s |
//! | `ref_root_rot6d_in_root` | 6 | the reference pelvis orientation in the robot's pelvis frame: the first two columns of `R_robotᵀ·R_ref`, column-major |
//!
//! A layout is (task, reference block); its version and descriptor say which, and a policy
//! file carries them, so the runtime builds the observation the policy was trained on. The
//! method's block stays version [`LAYOUT_VERSION`] with the same descriptor as before.
//!
//! ## The network input (masking after normalisation)
//! The policy normalises the raw observation, `x = clip((obs − mean) · inv_std, ±c)`, and then
//! multiplies the reference block of `x` by the raw `ref_active` value (1 before τ, 0 from τ
//! on; [`apply_reference_mask`]). A masked reference block therefore reaches the network as
//! exact zeros whatever the normaliser's statistics: before this rule (layout 1) a masked row
//! became `−mean · inv_std`, and a tracker that never saw τ drove `ref_active`'s variance to
//! zero (inv-std 1e4, clipped at ±c). The `tch` forward pass and the ONNX graph implement this
//! same rule; tests hold them to it.
//!
//! ## Task blocks (frozen in layout 2)
//! Every task block carries the object geometry relative to the pelvis, the latched events and
//! contact flags the task layer measures at physics rate, and the progress of the task's
//! success hold (`hold_progress`: the success hold timer over the required hold, in [0, 1]), so
//! the policy sees what its success depends on. They were designed once for the task layer
//! (reward terms and success criteria of all six tasks) so that later checkpoints stay valid.
//!
//! ## Actions
//! Normalised joint-position targets `a` (29, motor order):
//! `q* = clamp(q_default + action_scale ⊙ a, joint range)` ([`action_to_targets`]).

use crate::task::Task;
use crate::{JOINTS, NUM_JOINTS, pose};

/// Version of the observation layout; bump on any change of fields, order or meaning.
///
/// - 1: the first layout.
/// - 2: the task blocks frozen for the task layer (contact flags, hold progress, strike speed,
///   log progress); the reference block is masked after normalisation at the network input.
pub const LAYOUT_VERSION: u32 = 2;
/// Version of a layout with the richer reference block ([`ReferenceBlock::Rich`]).
///
/// - 3: layout 2 with `ref_q_minus_default_rad`, `ref_dq_rad_s` and `ref_root_rot6d_in_root`
///   appended to the reference block.
pub const RICH_LAYOUT_VERSION: u32 = 3;

/// Size of the proprioception block.
pub const PROPRIO_DIM: usize = 13 + 3 * NUM_JOINTS;
/// Size of the method's reference block.
pub const REFERENCE_DIM: usize = 18;
/// Size of the richer reference block ([`ReferenceBlock::Rich`]).
pub const RICH_REFERENCE_DIM: usize = REFERENCE_DIM + 2 * NUM_JOINTS + 6;
/// Number of actions.
pub const ACTION_DIM: usize = NUM_JOINTS;
/// Largest task block of any task.
pub const MAX_TASK_DIM: usize = 15;
/// Largest observation of any task and reference block.
pub const MAX_OBS_DIM: usize = PROPRIO_DIM + MAX_TASK_DIM + RICH_REFERENCE_DIM;

/// Which block a field belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Block {
    /// Proprioception (always observed).
    Proprio,
    /// Task objects, goal and scene state (always observed).
    Task,
    /// Reference tracking (zeroed from τ on).
    Reference,
}

impl Block {
    /// Short name used in the descriptor.
    pub const fn name(self) -> &'static str {
        match self {
            Block::Proprio => "proprio",
            Block::Task => "task",
            Block::Reference => "reference",
        }
    }
}

/// One named field of the observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// Field name (carries frame and units).
    pub name: &'static str,
    /// Its block.
    pub block: Block,
    /// Number of `f32`s.
    pub size: usize,
}

const fn f(name: &'static str, block: Block, size: usize) -> Field {
    Field { name, block, size }
}

/// Proprioception fields, in order.
pub const PROPRIO_FIELDS: [Field; 7] = [
    f("root_pos_in_world_m", Block::Proprio, 3),
    f("root_quat_wxyz", Block::Proprio, 4),
    f("root_lin_vel_in_body_m_s", Block::Proprio, 3),
    f("root_ang_vel_in_body_rad_s", Block::Proprio, 3),
    f("q_minus_default_rad", Block::Proprio, NUM_JOINTS),
    f("dq_rad_s", Block::Proprio, NUM_JOINTS),
    f("prev_action", Block::Proprio, NUM_JOINTS),
];

/// Reference fields, in order.
pub const REFERENCE_FIELDS: [Field; 8] = [
    f("ref_active", Block::Reference, 1),
    f("ref_phase", Block::Reference, 1),
    f("ref_release_time_s", Block::Reference, 1),
    f("ref_root_offset_in_heading_m", Block::Reference, 3),
    f("ref_left_hand_offset_in_heading_m", Block::Reference, 3),
    f("ref_right_hand_offset_in_heading_m", Block::Reference, 3),
    f("ref_left_foot_offset_in_heading_m", Block::Reference, 3),
    f("ref_right_foot_offset_in_heading_m", Block::Reference, 3),
];

/// Reference fields of the richer block, in order: the method's 18, then the trackers'.
pub const RICH_REFERENCE_FIELDS: [Field; 11] = [
    REFERENCE_FIELDS[0],
    REFERENCE_FIELDS[1],
    REFERENCE_FIELDS[2],
    REFERENCE_FIELDS[3],
    REFERENCE_FIELDS[4],
    REFERENCE_FIELDS[5],
    REFERENCE_FIELDS[6],
    REFERENCE_FIELDS[7],
    f("ref_q_minus_default_rad", Block::Reference, NUM_JOINTS),
    f("ref_dq_rad_s", Block::Reference, NUM_JOINTS),
    f("ref_root_rot6d_in_root", Block::Reference, 6),
];

/// Which reference block a layout carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReferenceBlock {
    /// The method's 18 values (activity, phase, τ, root and hand/foot offsets).
    #[default]
    Method,
    /// The method's 18, then the reference joint positions and velocities and root
    /// orientation (module docs).
    Rich,
}

impl ReferenceBlock {
    /// Its size.
    pub const fn dim(self) -> usize {
        match self {
            ReferenceBlock::Method => REFERENCE_DIM,
            ReferenceBlock::Rich => RICH_REFERENCE_DIM,
        }
    }
    /// Its fields, in order.
    pub const fn fields(self) -> &'static [Field] {
        match self {
            ReferenceBlock::Method => &REFERENCE_FIELDS,
            ReferenceBlock::Rich => &RICH_REFERENCE_FIELDS,
        }
    }
    /// The layout version of a layout with this block.
    pub const fn version(self) -> u32 {
        match self {
            ReferenceBlock::Method => LAYOUT_VERSION,
            ReferenceBlock::Rich => RICH_LAYOUT_VERSION,
        }
    }
    /// The block of a layout version (`None`: a version this build does not read).
    pub const fn of_version(version: u32) -> Option<ReferenceBlock> {
        match version {
            LAYOUT_VERSION => Some(ReferenceBlock::Method),
            RICH_LAYOUT_VERSION => Some(ReferenceBlock::Rich),
            _ => None,
        }
    }
    /// The block of a size (`None`: no block has it).
    pub const fn of_dim(dim: usize) -> Option<ReferenceBlock> {
        match dim {
            REFERENCE_DIM => Some(ReferenceBlock::Method),
            RICH_REFERENCE_DIM => Some(ReferenceBlock::Rich),
            _ => None,
        }
    }
    /// Name in configurations (`method`, `rich`).
    pub const fn name(self) -> &'static str {
        match self {
            ReferenceBlock::Method => "method",
            ReferenceBlock::Rich => "rich",
        }
    }
}

/// A task-block field as a promotable constant expression.
macro_rules! task_field {
    ($name:literal, $size:literal) => {
        Field {
            name: $name,
            block: Block::Task,
            size: $size,
        }
    };
}

/// Task fields of a task, in order. Positions are relative to the pelvis in the heading frame;
/// latched flags are 0/1 and stay 1 once set within an episode; contact flags are 0/1 at the
/// latest physics step; `hold_progress` is the success hold timer over the required hold.
pub const fn task_fields(task: Task) -> &'static [Field] {
    match task {
        Task::Flat => &[task_field!("task_none", 1)],
        Task::KickTarget => &[
            task_field!("pad_center_in_heading_m", 3),
            task_field!("pad_half_size_m", 3),
            task_field!("strike_latched", 1),
            task_field!("strike_speed_m_s", 1),
            task_field!("hold_progress", 1),
        ],
        Task::Football => &[
            task_field!("ball_pos_in_heading_m", 3),
            task_field!("ball_vel_in_heading_m_s", 3),
            task_field!("goal_center_in_heading_m", 3),
            task_field!("goal_half_size_m", 3),
            task_field!("ball_contact_latched", 1),
            task_field!("ball_in_goal_latched", 1),
            task_field!("hold_progress", 1),
        ],
        Task::Backflip => &[
            task_field!("landing_center_in_heading_m", 3),
            task_field!("landing_half_size_m", 2),
            task_field!("inversion_latched", 1),
            task_field!("feet_in_landing_contact", 2),
            task_field!("hold_progress", 1),
        ],
        Task::BoxJump => &[
            task_field!("box_top_center_in_heading_m", 3),
            task_field!("box_half_size_m", 3),
            task_field!("feet_on_box_top", 2),
            task_field!("hold_progress", 1),
        ],
        Task::Handstand => &[
            task_field!("patch_center_in_heading_m", 3),
            task_field!("patch_half_size_m", 2),
            task_field!("palms_on_patch", 2),
            task_field!("bilateral_palm_contact_latched", 1),
            task_field!("hold_progress", 1),
        ],
        Task::LogWalk => &[
            task_field!("log_start_in_heading_m", 3),
            task_field!("log_end_in_heading_m", 3),
            task_field!("log_radius_m", 1),
            task_field!("feet_on_log", 2),
            task_field!("log_progress_m", 1),
        ],
    }
}

const fn sum(fields: &[Field]) -> usize {
    let mut n = 0;
    let mut i = 0;
    while i < fields.len() {
        n += fields[i].size;
        i += 1;
    }
    n
}

/// Size of a task's task block.
pub const fn task_dim(task: Task) -> usize {
    sum(task_fields(task))
}

/// The observation layout of one task and reference block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// The task.
    pub task: Task,
    /// The reference block.
    pub reference: ReferenceBlock,
}

impl Layout {
    /// Layout for a task, with the method's reference block.
    pub const fn new(task: Task) -> Layout {
        Layout {
            task,
            reference: ReferenceBlock::Method,
        }
    }
    /// Layout for a task with a given reference block.
    pub const fn with_reference(task: Task, reference: ReferenceBlock) -> Layout {
        Layout { task, reference }
    }
    /// The layout's version (files carry it).
    pub const fn version(&self) -> u32 {
        self.reference.version()
    }
    /// Reference block size.
    pub const fn reference_dim(&self) -> usize {
        self.reference.dim()
    }
    /// Task block size.
    pub const fn task_dim(&self) -> usize {
        task_dim(self.task)
    }
    /// Offset of the task block.
    pub const fn task_offset(&self) -> usize {
        PROPRIO_DIM
    }
    /// Offset of the reference block.
    pub const fn reference_offset(&self) -> usize {
        PROPRIO_DIM + self.task_dim()
    }
    /// Total observation size.
    pub const fn obs_dim(&self) -> usize {
        self.reference_offset() + self.reference.dim()
    }
    /// Every field with its offset, in order.
    pub fn fields(&self) -> impl Iterator<Item = (usize, Field)> + '_ {
        let mut offset = 0;
        PROPRIO_FIELDS
            .iter()
            .chain(task_fields(self.task))
            .chain(self.reference.fields().iter())
            .map(move |fld| {
                let at = offset;
                offset += fld.size;
                (at, *fld)
            })
    }
    /// The offset and size of a field by name.
    pub fn field(&self, name: &str) -> Option<(usize, usize)> {
        self.fields()
            .find(|(_, fld)| fld.name == name)
            .map(|(o, fld)| (o, fld.size))
    }

    /// The layout descriptor: `tracc-obs/<version>;task=<task>;<block>.<name>@<offset>+<size>;…`.
    /// Files carry it; a reader compares it verbatim.
    pub fn write_descriptor(&self, out: &mut impl core::fmt::Write) -> core::fmt::Result {
        write!(
            out,
            "tracc-obs/{};task={}",
            self.version(),
            self.task.name()
        )?;
        for (offset, fld) in self.fields() {
            write!(
                out,
                ";{}.{}@{}+{}",
                fld.block.name(),
                fld.name,
                offset,
                fld.size
            )?;
        }
        Ok(())
    }

    /// The descriptor as a `String`.
    #[cfg(feature = "std")]
    pub fn descriptor(&self) -> String {
        let mut s = String::new();
        // Writing into a String cannot fail.
        let _ = self.write_descriptor(&mut s);
        s
    }
}

/// A contract violation (small and `Copy`, for `no_std` callers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContractError {
    /// A buffer had the wrong length.
    Length {
        /// What the buffer is.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// A NaN or infinity in an input.
    NonFinite {
        /// The field.
        field: &'static str,
        /// Element index within it.
        index: usize,
    },
}

impl core::fmt::Display for ContractError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ContractError::Length {
                what,
                expected,
                got,
            } => {
                write!(f, "{what}: expected {expected} values, got {got}")
            }
            ContractError::NonFinite { field, index } => {
                write!(f, "non-finite value in {field}[{index}]")
            }
        }
    }
}

impl core::error::Error for ContractError {}

/// Proprioceptive input (what the robot measures). Frames as in the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proprio {
    /// Pelvis origin in the world, m.
    pub root_pos_in_world_m: [f64; 3],
    /// Pelvis orientation in the world, wxyz.
    pub root_quat_wxyz: [f64; 4],
    /// Pelvis linear velocity in the pelvis frame, m/s.
    pub root_lin_vel_in_body_m_s: [f64; 3],
    /// Pelvis angular velocity in the pelvis frame, rad/s.
    pub root_ang_vel_in_body_rad_s: [f64; 3],
    /// Joint positions, motor order, rad.
    pub q_rad: [f64; NUM_JOINTS],
    /// Joint velocities, motor order, rad/s.
    pub dq_rad_s: [f64; NUM_JOINTS],
    /// The previous normalised action.
    pub prev_action: [f32; NUM_JOINTS],
}

/// Reference targets at the current time, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceTargets {
    /// Reference pelvis origin, m.
    pub root_in_world_m: [f64; 3],
    /// Reference pelvis orientation, **wxyz** (the tilt rule compares against it; not part of
    /// the observation).
    pub root_quat_wxyz: [f64; 4],
    /// Reference left hand, right hand, left foot, right foot, m.
    pub hands_feet_in_world_m: [[f64; 3]; 4],
    /// Reference joint positions, motor order, rad (the richer block).
    pub q_rad: [f64; NUM_JOINTS],
    /// Reference joint velocities, motor order, rad/s (the richer block).
    pub dq_rad_s: [f64; NUM_JOINTS],
}

/// Reference timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceClock {
    /// Time since episode start, s.
    pub t_s: f64,
    /// Release time τ, s.
    pub tau_s: f64,
    /// Duration of the reference motion, s.
    pub duration_s: f64,
}

impl ReferenceClock {
    /// Whether the reference is still followed: `t < τ`.
    pub fn active(&self) -> bool {
        self.t_s < self.tau_s
    }
}

/// The unified reward's tracking weight before the fade (the method: 0.5).
pub const TRACKING_WEIGHT: f64 = 0.5;
/// The fade of the tracking weight: the last this fraction of the time before τ.
pub const TRACKING_FADE_FRACTION: f64 = 0.1;

impl ReferenceClock {
    /// The unified reward's tracking weight λ(τ, t) (the method): [`TRACKING_WEIGHT`] from the
    /// episode's start, falling linearly to 0 over the last [`TRACKING_FADE_FRACTION`] of the
    /// time before τ (from `0.9 τ` to `τ`), and 0 from τ on, so the weight reaches 0 exactly
    /// where [`ReferenceClock::active`] switches and the reference block is masked. `t_s` is
    /// episode time (the unified stage starts every episode at the reference's first frame).
    /// A τ ≤ 0 (a task-reward-only episode) gives 0 throughout.
    pub fn tracking_weight(&self) -> f64 {
        if !self.active() || self.tau_s <= 0.0 {
            return 0.0;
        }
        let fade_start = (1.0 - TRACKING_FADE_FRACTION) * self.tau_s;
        if self.t_s <= fade_start {
            TRACKING_WEIGHT
        } else {
            TRACKING_WEIGHT * (self.tau_s - self.t_s) / (self.tau_s - fade_start)
        }
    }
}

/// Rotate `v` by the inverse of a unit quaternion (wxyz): world → body.
pub fn rotate_inverse(q_wxyz: &[f64; 4], v: &[f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = *q_wxyz;
    rotate(&[w, -x, -y, -z], v)
}

/// Rotate `v` by a unit quaternion (wxyz): body → world.
pub fn rotate(q_wxyz: &[f64; 4], v: &[f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = *q_wxyz;
    // t = 2 q_vec × v; v' = v + w t + q_vec × t
    let t = [
        2.0 * (y * v[2] - z * v[1]),
        2.0 * (z * v[0] - x * v[2]),
        2.0 * (x * v[1] - y * v[0]),
    ];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

/// Heading (yaw about +Z) of an orientation, rad: the direction of its body x axis projected
/// onto the ground plane.
pub fn heading_rad(q_wxyz: &[f64; 4]) -> f64 {
    let [w, x, y, z] = *q_wxyz;
    libm::atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
}

/// Express a world-frame vector in the heading frame of `q_wxyz`.
pub fn world_to_heading(q_wxyz: &[f64; 4], v: &[f64; 3]) -> [f64; 3] {
    let h = heading_rad(q_wxyz);
    let (s, c) = (libm::sin(h), libm::cos(h));
    [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]
}

fn check_finite(field: &'static str, xs: &[f64]) -> Result<(), ContractError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(ContractError::NonFinite { field, index }),
        None => Ok(()),
    }
}

fn put(out: &mut [f32], at: &mut usize, xs: &[f64]) {
    for (o, x) in out[*at..*at + xs.len()].iter_mut().zip(xs) {
        *o = *x as f32;
    }
    *at += xs.len();
}

/// Write the proprioception block into `obs[..PROPRIO_DIM]`.
pub fn write_proprio(p: &Proprio, obs: &mut [f32]) -> Result<(), ContractError> {
    if obs.len() < PROPRIO_DIM {
        return Err(ContractError::Length {
            what: "observation",
            expected: PROPRIO_DIM,
            got: obs.len(),
        });
    }
    check_finite("root_pos_in_world_m", &p.root_pos_in_world_m)?;
    check_finite("root_quat_wxyz", &p.root_quat_wxyz)?;
    check_finite("root_lin_vel_in_body_m_s", &p.root_lin_vel_in_body_m_s)?;
    check_finite("root_ang_vel_in_body_rad_s", &p.root_ang_vel_in_body_rad_s)?;
    check_finite("q_rad", &p.q_rad)?;
    check_finite("dq_rad_s", &p.dq_rad_s)?;
    if let Some(index) = p.prev_action.iter().position(|a| !a.is_finite()) {
        return Err(ContractError::NonFinite {
            field: "prev_action",
            index,
        });
    }
    let mut at = 0;
    put(obs, &mut at, &p.root_pos_in_world_m);
    let q = p.root_quat_wxyz;
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    put(
        obs,
        &mut at,
        &[sign * q[0], sign * q[1], sign * q[2], sign * q[3]],
    );
    put(obs, &mut at, &p.root_lin_vel_in_body_m_s);
    put(obs, &mut at, &p.root_ang_vel_in_body_rad_s);
    let default = &pose::DEFAULT_STANDING.q_rad;
    for i in 0..NUM_JOINTS {
        obs[at + i] = (p.q_rad[i] - default[i]) as f32;
    }
    at += NUM_JOINTS;
    put(obs, &mut at, &p.dq_rad_s);
    obs[at..at + NUM_JOINTS].copy_from_slice(&p.prev_action);
    Ok(())
}

/// Write the reference block (`kind.dim()` values) into `block`: the offsets from the
/// robot's current pelvis and end effectors to the reference, in the robot's heading frame
/// (and for [`ReferenceBlock::Rich`] the reference's joints and root orientation), or all
/// zeros from τ on.
pub fn write_reference(
    kind: ReferenceBlock,
    clock: &ReferenceClock,
    reference: &ReferenceTargets,
    robot_root_quat_wxyz: &[f64; 4],
    robot: &ReferenceTargets,
    block: &mut [f32],
) -> Result<(), ContractError> {
    if block.len() != kind.dim() {
        return Err(ContractError::Length {
            what: "reference block",
            expected: kind.dim(),
            got: block.len(),
        });
    }
    if !clock.active() {
        block.fill(0.0);
        return Ok(());
    }
    check_finite("ref_root_in_world_m", &reference.root_in_world_m)?;
    check_finite("robot_root_quat_wxyz", robot_root_quat_wxyz)?;
    check_finite("robot_root_in_world_m", &robot.root_in_world_m)?;
    for k in 0..4 {
        check_finite(
            "ref_hands_feet_in_world_m",
            &reference.hands_feet_in_world_m[k],
        )?;
        check_finite(
            "robot_hands_feet_in_world_m",
            &robot.hands_feet_in_world_m[k],
        )?;
    }
    let phase = if clock.duration_s > 0.0 {
        (clock.t_s / clock.duration_s).clamp(0.0, 1.0)
    } else {
        1.0
    };
    let mut at = 0;
    put(block, &mut at, &[1.0, phase, clock.tau_s]);
    let offset = |a: &[f64; 3], b: &[f64; 3]| {
        world_to_heading(
            robot_root_quat_wxyz,
            &[a[0] - b[0], a[1] - b[1], a[2] - b[2]],
        )
    };
    put(
        block,
        &mut at,
        &offset(&reference.root_in_world_m, &robot.root_in_world_m),
    );
    for k in 0..4 {
        put(
            block,
            &mut at,
            &offset(
                &reference.hands_feet_in_world_m[k],
                &robot.hands_feet_in_world_m[k],
            ),
        );
    }
    if kind == ReferenceBlock::Rich {
        check_finite("ref_q_rad", &reference.q_rad)?;
        check_finite("ref_dq_rad_s", &reference.dq_rad_s)?;
        check_finite("ref_root_quat_wxyz", &reference.root_quat_wxyz)?;
        let default = &pose::DEFAULT_STANDING.q_rad;
        for i in 0..NUM_JOINTS {
            block[at + i] = (reference.q_rad[i] - default[i]) as f32;
        }
        at += NUM_JOINTS;
        put(block, &mut at, &reference.dq_rad_s);
        // R_robotᵀ·R_ref: the reference orientation seen from the robot's pelvis.
        let [w, x, y, z] = *robot_root_quat_wxyz;
        let rel = crate::kinematics::quat_mul(&[w, -x, -y, -z], &reference.root_quat_wxyz);
        put(block, &mut at, &rotate(&rel, &[1.0, 0.0, 0.0]));
        put(block, &mut at, &rotate(&rel, &[0.0, 1.0, 0.0]));
    }
    Ok(())
}

/// Assemble a whole observation `obs[..layout.obs_dim()]` — proprioception, the task block,
/// the reference block (zeros from τ on) — as both the trainer's environment and the runtime's
/// controller do: this is the one place the order is written down. The robot's hands and feet
/// are expected from [`crate::kinematics::hands_feet`] at the measured joint angles.
pub fn write_observation(
    layout: &Layout,
    proprio: &Proprio,
    task_obs: &[f32],
    clock: &ReferenceClock,
    reference: &ReferenceTargets,
    robot: &ReferenceTargets,
    obs: &mut [f32],
) -> Result<(), (Block, ContractError)> {
    if obs.len() < layout.obs_dim() {
        return Err((
            Block::Proprio,
            ContractError::Length {
                what: "observation",
                expected: layout.obs_dim(),
                got: obs.len(),
            },
        ));
    }
    write_proprio(proprio, obs).map_err(|e| (Block::Proprio, e))?;
    if task_obs.len() != layout.task_dim() {
        return Err((
            Block::Task,
            ContractError::Length {
                what: "task block",
                expected: layout.task_dim(),
                got: task_obs.len(),
            },
        ));
    }
    if let Some(index) = task_obs.iter().position(|x| !x.is_finite()) {
        return Err((
            Block::Task,
            ContractError::NonFinite {
                field: "task",
                index,
            },
        ));
    }
    let t0 = layout.task_offset();
    obs[t0..t0 + layout.task_dim()].copy_from_slice(task_obs);
    let r0 = layout.reference_offset();
    write_reference(
        layout.reference,
        clock,
        reference,
        &proprio.root_quat_wxyz,
        robot,
        &mut obs[r0..r0 + layout.reference_dim()],
    )
    .map_err(|e| (Block::Reference, e))
}

/// Zero the reference block of a whole observation (what the runtime does from τ on).
pub fn mask_reference(layout: &Layout, obs: &mut [f32]) {
    let start = layout.reference_offset();
    if let Some(block) = obs.get_mut(start..start + layout.reference_dim()) {
        block.fill(0.0);
    }
}

/// Offset of `ref_active` within the reference block (the mask the network input uses).
pub const REF_ACTIVE_IN_BLOCK: usize = 0;

/// The masking rule of the network input (module docs): multiply the reference block of the
/// normalised observation by the raw `ref_active` value. `raw` and `normalised` are whole
/// observations of `layout`. This is the rule's plain statement; the `tch` forward pass and
/// the exported ONNX graph implement it with their own operators and are tested against it.
pub fn apply_reference_mask(
    layout: &Layout,
    raw: &[f32],
    normalised: &mut [f32],
) -> Result<(), ContractError> {
    let d = layout.obs_dim();
    for (what, got) in [
        ("raw observation", raw.len()),
        ("normalised", normalised.len()),
    ] {
        if got != d {
            return Err(ContractError::Length {
                what,
                expected: d,
                got,
            });
        }
    }
    let r0 = layout.reference_offset();
    let active = raw[r0 + REF_ACTIVE_IN_BLOCK];
    for x in &mut normalised[r0..r0 + layout.reference_dim()] {
        *x *= active;
    }
    Ok(())
}

/// The world-z component of an orientation's body z axis (1 upright, −1 inverted).
pub fn uprightness(q_wxyz: &[f64; 4]) -> f64 {
    let [_, x, y, _] = *q_wxyz;
    1.0 - 2.0 * (x * x + y * y)
}

/// The cosine of the angle between the body z axes of two orientations (1: same tilt).
pub fn relative_uprightness(a_wxyz: &[f64; 4], b_wxyz: &[f64; 4]) -> f64 {
    let za = rotate(a_wxyz, &[0.0, 0.0, 1.0]);
    let zb = rotate(b_wxyz, &[0.0, 0.0, 1.0]);
    let n = libm::sqrt(
        (za[0] * za[0] + za[1] * za[1] + za[2] * za[2])
            * (zb[0] * zb[0] + zb[1] * zb[1] + zb[2] * zb[2]),
    );
    if n > 0.0 {
        (za[0] * zb[0] + za[1] * zb[1] + za[2] * zb[2]) / n
    } else {
        1.0
    }
}

/// Which tilt test ends an episode (trainer) or damps the robot (runtime). The policy file
/// records the rule it was trained under and the runtime applies that rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TiltRule {
    /// Tilt against the world: a fault when the pelvis uprightness falls below the threshold,
    /// whatever the reference does (tasks that stay upright: kick, football, box jump, log walk).
    Absolute,
    /// Tilt against the reference: while the reference is followed (`t < τ`), a fault when the
    /// angle between the robot's and the reference's pelvis z axes exceeds the threshold's
    /// angle (`cos < threshold`), so an inverted reference does not end the episode; from τ on
    /// no tilt test (the completion may invert: backflip, handstand), falls are judged by
    /// contact instead (the task layer's fall test).
    FollowReference,
}

impl TiltRule {
    /// The rule a task trains and runs under.
    pub const fn for_task(task: Task) -> TiltRule {
        match task {
            Task::Backflip | Task::Handstand => TiltRule::FollowReference,
            Task::Flat | Task::KickTarget | Task::Football | Task::BoxJump | Task::LogWalk => {
                TiltRule::Absolute
            }
        }
    }

    /// Name in files (`absolute`, `follow-reference`).
    pub const fn name(self) -> &'static str {
        match self {
            TiltRule::Absolute => "absolute",
            TiltRule::FollowReference => "follow-reference",
        }
    }

    /// Parse a name written by [`TiltRule::name`].
    pub fn parse(s: &str) -> Option<TiltRule> {
        [TiltRule::Absolute, TiltRule::FollowReference]
            .into_iter()
            .find(|r| r.name() == s)
    }

    /// Whether the robot's pelvis orientation is a tilt fault: `reference_active` is `t < τ`,
    /// `min_uprightness` the threshold (0.5 = 60°).
    pub fn is_fault(
        self,
        robot_quat_wxyz: &[f64; 4],
        reference_quat_wxyz: &[f64; 4],
        reference_active: bool,
        min_uprightness: f64,
    ) -> bool {
        match self {
            TiltRule::Absolute => uprightness(robot_quat_wxyz) < min_uprightness,
            TiltRule::FollowReference => {
                reference_active
                    && relative_uprightness(robot_quat_wxyz, reference_quat_wxyz) < min_uprightness
            }
        }
    }
}

/// Map a normalised action to joint-position targets:
/// `q* = clamp(q_default + action_scale ⊙ a, joint range)`.
pub fn action_to_targets(
    action: &[f32; ACTION_DIM],
    q_target_rad: &mut [f64; NUM_JOINTS],
) -> Result<(), ContractError> {
    if let Some(index) = action.iter().position(|a| !a.is_finite()) {
        return Err(ContractError::NonFinite {
            field: "action",
            index,
        });
    }
    let default = &pose::DEFAULT_STANDING.q_rad;
    for i in 0..NUM_JOINTS {
        let j = &JOINTS[i];
        q_target_rad[i] = j.clamp_q(default[i] + j.action_scale() * f64::from(action[i]));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_add_up() {
        for task in Task::ALL {
            let l = Layout::new(task);
            let total: usize = l.fields().map(|(_, f)| f.size).sum();
            assert_eq!(total, l.obs_dim());
            assert!(l.task_dim() <= MAX_TASK_DIM);
            assert_eq!(l.field("ref_active"), Some((l.reference_offset(), 1)));
            assert_eq!(l.field("prev_action"), Some((PROPRIO_DIM - 29, 29)));
        }
        assert_eq!(PROPRIO_DIM, 100);
        assert_eq!(sum(&REFERENCE_FIELDS), REFERENCE_DIM);
        assert_eq!(Layout::new(Task::Football).obs_dim(), 133);
    }

    #[test]
    fn descriptor_is_versioned_and_names_offsets() {
        let d = Layout::new(Task::BoxJump).descriptor();
        assert!(d.starts_with("tracc-obs/2;task=box-jump;proprio.root_pos_in_world_m@0+3;"));
        assert!(
            d.ends_with(";reference.ref_right_foot_offset_in_heading_m@124+3"),
            "{d}"
        );
        assert_ne!(d, Layout::new(Task::LogWalk).descriptor());
    }

    #[test]
    fn quaternion_rotation_matches_rotation_matrix() {
        // 90° about z maps x to y.
        let s = core::f64::consts::FRAC_1_SQRT_2;
        let q = [s, 0.0, 0.0, s];
        let v = rotate(&q, &[1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12);
        let back = rotate_inverse(&q, &v);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12);
        assert!((heading_rad(&q) - core::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // A world +y offset seen from a robot facing +y is straight ahead (+x).
        let h = world_to_heading(&q, &[0.0, 2.0, 0.5]);
        assert!((h[0] - 2.0).abs() < 1e-12 && h[1].abs() < 1e-12 && h[2] == 0.5);
    }

    fn robot() -> ReferenceTargets {
        ReferenceTargets {
            root_in_world_m: [1.0, 2.0, 0.8],
            root_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            hands_feet_in_world_m: [
                [1.0, 2.2, 1.0],
                [1.0, 1.8, 1.0],
                [1.0, 2.1, 0.0],
                [1.0, 1.9, 0.0],
            ],
            q_rad: pose::DEFAULT_STANDING.q_rad,
            dq_rad_s: [0.0; NUM_JOINTS],
        }
    }

    #[test]
    fn the_rich_layout_extends_the_reference_block_and_has_its_own_version_and_descriptor() {
        for task in Task::ALL {
            let m = Layout::new(task);
            let r = Layout::with_reference(task, ReferenceBlock::Rich);
            let total: usize = r.fields().map(|(_, f)| f.size).sum();
            assert_eq!(total, r.obs_dim());
            assert_eq!(r.obs_dim(), m.obs_dim() + 64);
            assert!(r.obs_dim() <= MAX_OBS_DIM);
            assert_eq!(r.reference_offset(), m.reference_offset());
            assert_eq!(r.field("ref_active"), m.field("ref_active"));
            assert_eq!(
                r.field("ref_q_minus_default_rad"),
                Some((m.obs_dim(), NUM_JOINTS))
            );
            assert!(r.descriptor().starts_with("tracc-obs/3;"));
            assert!(m.descriptor().starts_with("tracc-obs/2;"));
            assert!(
                r.descriptor()
                    .starts_with(&m.descriptor().replacen("/2;", "/3;", 1))
            );
        }
        for b in [ReferenceBlock::Method, ReferenceBlock::Rich] {
            assert_eq!(ReferenceBlock::of_version(b.version()), Some(b));
            assert_eq!(ReferenceBlock::of_dim(b.dim()), Some(b));
        }
        assert_eq!(ReferenceBlock::of_version(4), None);
        assert_eq!(ReferenceBlock::of_dim(19), None);
    }

    #[test]
    fn the_rich_block_writes_the_reference_joints_and_relative_root_and_masks_at_tau() {
        let mut reference = robot();
        reference.q_rad[3] += 0.25;
        reference.dq_rad_s[7] = -1.5;
        // The reference pelvis turned 90° about z.
        let s2 = core::f64::consts::FRAC_1_SQRT_2;
        reference.root_quat_wxyz = [s2, 0.0, 0.0, s2];
        let q = [1.0, 0.0, 0.0, 0.0];
        let mut block = [7.0f32; RICH_REFERENCE_DIM];
        let before = ReferenceClock {
            t_s: 1.0,
            tau_s: 2.0,
            duration_s: 4.0,
        };
        write_reference(
            ReferenceBlock::Rich,
            &before,
            &reference,
            &q,
            &robot(),
            &mut block,
        )
        .unwrap();
        let j0 = REFERENCE_DIM;
        assert!((block[j0 + 3] - 0.25).abs() < 1e-6);
        assert!(
            block[j0..j0 + NUM_JOINTS]
                .iter()
                .enumerate()
                .all(|(i, &v)| i == 3 || v == 0.0)
        );
        assert_eq!(block[j0 + NUM_JOINTS + 7], -1.5);
        let r6 = &block[j0 + 2 * NUM_JOINTS..];
        // Columns of Rz(90°): x → y, y → −x.
        let want = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0];
        for k in 0..6 {
            assert!((r6[k] - want[k]).abs() < 1e-6, "{r6:?}");
        }
        let mut short = [0f32; REFERENCE_DIM];
        write_reference(
            ReferenceBlock::Method,
            &before,
            &reference,
            &q,
            &robot(),
            &mut short,
        )
        .unwrap();
        assert_eq!(&block[..REFERENCE_DIM], &short[..]);
        let after = ReferenceClock { t_s: 2.0, ..before };
        write_reference(
            ReferenceBlock::Rich,
            &after,
            &reference,
            &q,
            &robot(),
            &mut block,
        )
        .unwrap();
        assert!(block.iter().all(|&x| x == 0.0));
        reference.dq_rad_s[0] = f64::NAN;
        assert_eq!(
            write_reference(
                ReferenceBlock::Rich,
                &before,
                &reference,
                &q,
                &robot(),
                &mut block
            ),
            Err(ContractError::NonFinite {
                field: "ref_dq_rad_s",
                index: 0
            })
        );
    }

    #[test]
    fn the_tracking_weight_is_half_then_fades_over_the_last_tenth_before_tau_and_is_zero_after() {
        let at = |t_s: f64| {
            ReferenceClock {
                t_s,
                tau_s: 2.0,
                duration_s: 4.0,
            }
            .tracking_weight()
        };
        assert_eq!(at(0.0).to_bits(), 0.5f64.to_bits());
        // t = 0.9 τ: the fade starts, the weight is still the full 0.5.
        assert_eq!(at(1.8).to_bits(), 0.5f64.to_bits());
        // Halfway through the fade, a quarter.
        assert!((at(1.9) - 0.25).abs() < 1e-12, "{}", at(1.9));
        // Just before τ, nearly 0; at τ and after, exactly 0 — where the mask starts.
        assert!(at(2.0 - 1e-9) > 0.0 && at(2.0 - 1e-9) < 1e-6);
        assert_eq!(at(2.0), 0.0);
        assert_eq!(at(3.0), 0.0);
        // Monotone non-increasing across the fade.
        let mut prev = f64::INFINITY;
        for k in 0..=200 {
            let w = at(k as f64 * 0.015);
            assert!(w <= prev && (0.0..=0.5).contains(&w));
            prev = w;
        }
        // The weight is zero exactly when the reference block is masked.
        for t_s in [1.99, 2.0, 2.01] {
            let c = ReferenceClock {
                t_s,
                tau_s: 2.0,
                duration_s: 4.0,
            };
            assert_eq!(c.tracking_weight() == 0.0, !c.active());
        }
        // τ = 0: a task-reward-only episode, no tracking weight at all.
        let c = ReferenceClock {
            t_s: 0.0,
            tau_s: 0.0,
            duration_s: 4.0,
        };
        assert_eq!(c.tracking_weight(), 0.0);
    }

    #[test]
    fn reference_is_masked_at_and_after_tau() {
        let mut reference = robot();
        reference.root_in_world_m[0] += 0.1;
        let q = [1.0, 0.0, 0.0, 0.0];
        let mut block = [7.0f32; REFERENCE_DIM];
        let before = ReferenceClock {
            t_s: 1.0,
            tau_s: 2.0,
            duration_s: 4.0,
        };
        write_reference(
            ReferenceBlock::Method,
            &before,
            &reference,
            &q,
            &robot(),
            &mut block,
        )
        .unwrap();
        assert_eq!(&block[..4], &[1.0, 0.25, 2.0, 0.1f64 as f32]);
        assert!(block[6..].iter().all(|&x| x == 0.0));
        for t_s in [2.0, 3.5] {
            let after = ReferenceClock { t_s, ..before };
            write_reference(
                ReferenceBlock::Method,
                &after,
                &reference,
                &q,
                &robot(),
                &mut block,
            )
            .unwrap();
            assert!(block.iter().all(|&x| x == 0.0), "t = {t_s}");
        }
        let e = write_reference(
            ReferenceBlock::Method,
            &before,
            &reference,
            &q,
            &robot(),
            &mut block[1..],
        )
        .unwrap_err();
        assert_eq!(
            e,
            ContractError::Length {
                what: "reference block",
                expected: 18,
                got: 17
            }
        );
    }

    #[test]
    fn proprio_writes_offsets_from_default_and_refuses_nan() {
        let mut p = Proprio {
            root_pos_in_world_m: [0.0, 0.0, 0.78],
            root_quat_wxyz: [-1.0, 0.0, 0.0, 0.0],
            root_lin_vel_in_body_m_s: [0.0; 3],
            root_ang_vel_in_body_rad_s: [0.0; 3],
            q_rad: pose::DEFAULT_STANDING.q_rad,
            dq_rad_s: [0.0; NUM_JOINTS],
            prev_action: [0.5; NUM_JOINTS],
        };
        let mut obs = [1.0f32; PROPRIO_DIM];
        write_proprio(&p, &mut obs).unwrap();
        assert_eq!(&obs[3..7], &[1.0, 0.0, 0.0, 0.0], "w >= 0 hemisphere");
        assert!(obs[13..42].iter().all(|&x| x == 0.0));
        assert!(obs[71..].iter().all(|&x| x == 0.5));
        p.dq_rad_s[4] = f64::INFINITY;
        assert_eq!(
            write_proprio(&p, &mut obs),
            Err(ContractError::NonFinite {
                field: "dq_rad_s",
                index: 4
            })
        );
    }

    #[test]
    fn the_mask_zeroes_the_normalised_reference_block_exactly() {
        let l = Layout::new(Task::Backflip);
        let d = l.obs_dim();
        let mut raw = [0.5f32; MAX_OBS_DIM];
        let mut x = [-3.25f32; MAX_OBS_DIM];
        let r0 = l.reference_offset();
        raw[r0] = 1.0;
        apply_reference_mask(&l, &raw[..d], &mut x[..d]).unwrap();
        assert!(x[..d].iter().all(|&v| v == -3.25), "active: unchanged");
        raw[r0] = 0.0;
        apply_reference_mask(&l, &raw[..d], &mut x[..d]).unwrap();
        assert!(
            x[r0..d]
                .iter()
                .all(|&v| v.to_bits() == 0.0f32.to_bits() || v == 0.0)
        );
        assert!(
            x[..r0].iter().all(|&v| v == -3.25),
            "other blocks untouched"
        );
        assert!(apply_reference_mask(&l, &raw[..d - 1], &mut x[..d]).is_err());
    }

    #[test]
    fn tilt_rules_follow_the_reference_only_before_release() {
        let up = [1.0, 0.0, 0.0, 0.0];
        // 180° about x: inverted.
        let inverted = [0.0, 1.0, 0.0, 0.0];
        let s = core::f64::consts::FRAC_1_SQRT_2;
        let tipped = [s, s, 0.0, 0.0]; // 90° roll
        let abs = TiltRule::Absolute;
        let rel = TiltRule::FollowReference;
        assert!(!abs.is_fault(&up, &up, true, 0.5));
        assert!(
            abs.is_fault(&inverted, &inverted, true, 0.5),
            "absolute ignores the reference"
        );
        assert!(
            !rel.is_fault(&inverted, &inverted, true, 0.5),
            "inverted with the reference"
        );
        assert!(
            rel.is_fault(&up, &inverted, true, 0.5),
            "upright against an inverted reference"
        );
        assert!(rel.is_fault(&tipped, &up, true, 0.5));
        assert!(
            !rel.is_fault(&tipped, &up, false, 0.5),
            "no tilt test from τ on"
        );
        assert!(abs.is_fault(&tipped, &up, false, 0.5));
        assert_eq!(TiltRule::for_task(Task::Handstand), rel);
        assert_eq!(TiltRule::for_task(Task::BoxJump), abs);
        for r in [abs, rel] {
            assert_eq!(TiltRule::parse(r.name()), Some(r));
        }
        assert_eq!(TiltRule::parse("upright"), None);
        assert!((relative_uprightness(&tipped, &up)).abs() < 1e-12);
    }

    #[test]
    fn actions_map_through_scale_and_clamp() {
        let mut q = [0.0; NUM_JOINTS];
        action_to_targets(&[0.0; ACTION_DIM], &mut q).unwrap();
        assert_eq!(q, pose::DEFAULT_STANDING.q_rad);
        let mut a = [0.0f32; ACTION_DIM];
        a[3] = 1.0;
        a[5] = 100.0;
        action_to_targets(&a, &mut q).unwrap();
        let knee = &JOINTS[3];
        assert_eq!(q[3], pose::DEFAULT_STANDING.q_rad[3] + knee.action_scale());
        assert_eq!(q[5], JOINTS[5].range_rad.1);
        a[0] = f32::NAN;
        assert!(action_to_targets(&a, &mut q).is_err());
    }
}
