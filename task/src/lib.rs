//! # task: what each skill is for, how it is rewarded, when it has succeeded
//!
//! The method's task layer, over the simulated world and free of `tch`, so that the trainer
//! and the runtime judge a run by the same code:
//!
//! - [`geometry`]: where a scene's objects, regions and support surfaces are;
//! - [`sample`]: what is read off a world after **every physics step** (a 10 ms kick contact
//!   lasts 2–3 of the 8 steps between two policy steps): the pelvis, the feet and palms, the
//!   ball, and the contacts of the feet and hands with the floor and the task object, with
//!   their normal forces;
//! - [`state`]: the per-episode task state — latched events, the success hold timer, the peak
//!   strike speed, the start position on the log — updated from each sample, serialisable;
//! - [`terms`]: the reward-term library (every term of Table III), terms as data;
//! - [`success`]: Table IV's criteria, by hand, and the definition of *settled*;
//! - [`spec`]: versioned TOML task specs (outcome, K reward candidates, the PoNR window, the
//!   object's placement); six bundled;
//! - [`obs`]: the task block of the observation;
//! - [`tracker`]: one world's task layer as a physics-step observer
//!   ([`g1_sim::SubstepObserver`]), used by the trainer's environment and the runtime's
//!   simulation backends.

pub mod geometry;
pub mod obs;
pub mod sample;
pub mod spec;
pub mod state;
pub mod success;
pub mod terms;
pub mod tracker;

pub use geometry::Geometry;
pub use sample::{Part, Sample, Sampler, Surface};
pub use spec::{SpecError, TaskSpec};
pub use state::{Event, TaskState};
pub use terms::{Candidate, Term, TermKind};
pub use tracker::TaskTracker;

/// Constructed states for the unit tests: a robot standing still at the origin.
#[cfg(test)]
pub(crate) mod fixture {
    use g1_model::mjcf::{Scene, Task};

    use crate::geometry::Geometry;
    use crate::sample::{Part, Sample, Surface};
    use crate::terms::GRAVITY_M_S2;

    /// Physics step, s.
    pub const DT: f64 = 1.0 / 240.0;

    /// The default scene's geometry of a task.
    pub fn geometry(task: Task) -> Geometry {
        Geometry::of(&Scene::default_for(task))
    }

    /// The robot standing still on the floor at `xy`, both feet loaded.
    pub fn standing_at(xy: [f64; 2], support_m: f64) -> Sample {
        let mut s = Sample {
            pelvis_in_world_m: [xy[0], xy[1], support_m + 0.78],
            pelvis_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            feet_in_world_m: [
                [xy[0] + 0.04, xy[1] + 0.12, support_m],
                [xy[0] + 0.04, xy[1] - 0.12, support_m],
            ],
            palms_in_world_m: [
                [xy[0] + 0.1, xy[1] + 0.2, support_m + 0.6],
                [xy[0] + 0.1, xy[1] - 0.2, support_m + 0.6],
            ],
            ..Sample::default()
        };
        let half = 0.5 * g1_model::total_mass_kg() * GRAVITY_M_S2;
        let surface = if support_m > 0.0 {
            Surface::Object
        } else {
            Surface::Floor
        };
        for p in [Part::LeftFoot, Part::RightFoot] {
            s.contacts.force_n[p as usize][surface as usize] = half;
        }
        s
    }

    /// Standing at the origin on the floor.
    pub fn standing() -> Sample {
        standing_at([0.0, 0.0], 0.0)
    }

    /// Rotation about x by `angle_rad`, wxyz.
    pub fn roll(angle_rad: f64) -> [f64; 4] {
        let (s, c) = (0.5 * angle_rad).sin_cos();
        [c, s, 0.0, 0.0]
    }
}
