//! The task block of the observation (layout [`g1_model::contract::task_fields`]), from the
//! scene geometry, the task state and the latest sample: object positions relative to the
//! pelvis in its heading frame, sizes, latched events, contact flags, the success hold's
//! progress.

use g1_model::contract::{Layout, world_to_heading};
use g1_model::mjcf::Task;

use crate::geometry::Geometry;
use crate::sample::Sample;
use crate::state::TaskState;
use crate::success;

/// A task block of the wrong length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("task block of {task} needs {expected} values, got {got}")]
pub struct BlockLength {
    /// The task.
    pub task: Task,
    /// Its block size.
    pub expected: usize,
    /// The buffer given.
    pub got: usize,
}

fn flag(b: bool) -> f64 {
    f64::from(u8::from(b))
}

/// Write the task block into `out` (exactly the task's `task_dim` values).
pub fn write_task_block(
    g: &Geometry,
    st: &TaskState,
    s: &Sample,
    out: &mut [f32],
) -> Result<(), BlockLength> {
    let task = g.task();
    let dim = Layout::new(task).task_dim();
    if out.len() != dim {
        return Err(BlockLength {
            task,
            expected: dim,
            got: out.len(),
        });
    }
    let q = s.pelvis_quat_wxyz;
    let p = s.pelvis_in_world_m;
    let rel = |x: [f64; 3]| world_to_heading(&q, &[x[0] - p[0], x[1] - p[1], x[2] - p[2]]);
    let hold = st.hold_progress(task);
    let mut v = [0f64; g1_model::contract::MAX_TASK_DIM];
    let mut n = 0;
    let mut put = |xs: &[f64]| {
        v[n..n + xs.len()].copy_from_slice(xs);
        n += xs.len();
    };
    match task {
        Task::Flat => put(&[0.0]),
        Task::KickTarget => {
            put(&rel(g.pad_center_m));
            put(&g.pad_half_size_m);
            put(&[flag(st.strike_latched), st.strike_speed_m_s, hold]);
        }
        Task::Football => {
            put(&rel(s.ball_in_world_m));
            put(&world_to_heading(&q, &s.ball_vel_in_world_m_s));
            put(&rel(g.goal_center_m));
            put(&g.goal_half_size_m);
            put(&[
                flag(st.ball_contact_latched),
                flag(st.ball_in_goal_latched),
                hold,
            ]);
        }
        Task::Backflip => {
            put(&rel(g.landing_center_m));
            put(&g.landing_half_size_m);
            let f = success::feet_in_landing(g, s);
            put(&[flag(st.inversion_latched), flag(f[0]), flag(f[1]), hold]);
        }
        Task::BoxJump => {
            put(&rel(g.box_top_center_m));
            put(&g.box_half_size_m);
            let f = success::feet_on_box_top(s);
            put(&[flag(f[0]), flag(f[1]), hold]);
        }
        Task::Handstand => {
            put(&rel(g.patch_top_center_m));
            put(&g.patch_half_size_m[..2]);
            let h = success::palms_on_patch(s);
            put(&[
                flag(h[0]),
                flag(h[1]),
                flag(st.bilateral_palm_latched),
                hold,
            ]);
        }
        Task::LogWalk => {
            put(&rel(g.log_start_top_m));
            put(&rel(g.log_end_top_m));
            let f = success::feet_on_log(s);
            put(&[g.log_radius_m, flag(f[0]), flag(f[1]), st.log_progress_m]);
        }
    }
    debug_assert_eq!(n, dim, "task block of {task}");
    for (o, x) in out.iter_mut().zip(&v[..dim]) {
        *o = *x as f32;
    }
    Ok(())
}
