//! The tasks tracc learns and the named objects each task's scene must contain.

/// The task scenes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    /// Floor only.
    Flat,
    /// A pad to strike with a foot.
    KickTarget,
    /// A ball and a goal region.
    Football,
    /// A landing region behind the robot.
    Backflip,
    /// A box to jump onto.
    BoxJump,
    /// A hand-support patch.
    Handstand,
    /// A narrow log to walk along.
    LogWalk,
}

impl Task {
    /// All tasks, flat first.
    pub const ALL: [Task; 7] = [
        Task::Flat,
        Task::KickTarget,
        Task::Football,
        Task::Backflip,
        Task::BoxJump,
        Task::Handstand,
        Task::LogWalk,
    ];

    /// Command-line name (`kick-target`, …).
    pub const fn name(self) -> &'static str {
        match self {
            Task::Flat => "flat",
            Task::KickTarget => "kick-target",
            Task::Football => "football",
            Task::Backflip => "backflip",
            Task::BoxJump => "box-jump",
            Task::Handstand => "handstand",
            Task::LogWalk => "log-walk",
        }
    }

    /// Names of the task objects this scene must contain, with their MuJoCo object kind.
    pub const fn objects(self) -> &'static [(ObjectKind, &'static str)] {
        match self {
            Task::Flat => &[],
            Task::KickTarget => &[
                (ObjectKind::Geom, "kick_pad"),
                (ObjectKind::Site, "kick_pad_center"),
            ],
            Task::Football => &[
                (ObjectKind::Body, "ball"),
                (ObjectKind::Geom, "ball"),
                (ObjectKind::Geom, "goal_region"),
                (ObjectKind::Site, "goal_center"),
            ],
            Task::Backflip => &[
                (ObjectKind::Geom, "landing_region"),
                (ObjectKind::Site, "landing_center"),
            ],
            Task::BoxJump => &[
                (ObjectKind::Geom, "jump_box"),
                (ObjectKind::Site, "jump_box_top"),
            ],
            Task::Handstand => &[
                (ObjectKind::Geom, "hand_patch"),
                (ObjectKind::Site, "hand_patch_center"),
            ],
            Task::LogWalk => &[
                (ObjectKind::Geom, "log"),
                (ObjectKind::Site, "log_start"),
                (ObjectKind::Site, "log_end"),
            ],
        }
    }
}

impl core::fmt::Display for Task {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown task name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownTask;

impl core::fmt::Display for UnknownTask {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(
            "unknown task (expected one of: flat, kick-target, football, backflip, box-jump, handstand, log-walk)",
        )
    }
}

impl core::error::Error for UnknownTask {}

impl core::str::FromStr for Task {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or(UnknownTask)
    }
}

/// MuJoCo object kinds used by scene descriptions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    /// A body.
    Body,
    /// A geom.
    Geom,
    /// A site.
    Site,
}
