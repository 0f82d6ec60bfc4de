//! # render: seeing what was learned
//!
//! A [`Rollout`] is what any source (a reference played back, a training evaluation's
//! episode, a runtime tick log) becomes before it is shown: the world's `qpos` per control
//! step (MuJoCo order, quaternions **wxyz**), the reference's G1 pose at the same time (drawn as
//! a ghost), the release time τ and the reward terms per step. From it:
//!
//! - [`frames`]: MuJoCo's own renderer through a headless OpenGL context (EGL with Mesa's
//!   software rasteriser, or OSMesa), a camera that follows the pelvis, the G1's colliders
//!   (geom group 3, hidden by MuJoCo by default) shown, the task objects, the reference as a
//!   translucent ghost; PNG frames.
//! - [`video`]: the frames as an MP4 through `ffmpeg`, or, where ffmpeg is missing, an animated
//!   PNG written by the `png` crate.
//! - [`player`]: one self-contained HTML file that plays the rollout in 3-D (three.js, bundled
//!   from the npm registry at set-up and inlined), scrubs time, shows τ and the reward terms,
//!   and overlays the reference.

pub mod frames;
pub mod player;
pub mod rollout;
pub mod video;

pub use rollout::{Frame, Rollout};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// MuJoCo (loading the scene, kinematics, the renderer or its GL context).
    #[error(transparent)]
    Mujoco(#[from] mujoco::Error),
    /// A rollout that cannot be shown (named field).
    #[error("rollout `{title}`: {message}")]
    Rollout {
        /// The rollout's title.
        title: String,
        /// What is wrong.
        message: String,
    },
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A PNG that cannot be written.
    #[error("{path}: PNG: {message}")]
    Png {
        /// The file.
        path: String,
        /// The encoder's message.
        message: String,
    },
    /// ffmpeg failed.
    #[error("ffmpeg: {0}")]
    Ffmpeg(String),
    /// The player's 3-D library is missing or unreadable.
    #[error("the HTML player: {0}")]
    Player(String),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.display().to_string(),
        source,
    }
}
