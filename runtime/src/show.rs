//! Seeing a runtime log: `runtime render LOG` (a video, a still, frames) and
//! `runtime replay LOG --html FILE` (the interactive 3-D player), through the `render` crate.
//!
//! A log holds what the controller saw, not the world: each tick's state gives the G1's pose
//! (the base estimate's pelvis position — the simulator's ground truth on `sim`/`shm` runs,
//! the estimator's on the robot — the IMU's orientation, quaternion **wxyz**, and the motors'
//! angles, motor order = the model's joint order). The scene's objects are drawn at rest (a
//! log does not carry a ball's flight). The reference, when given, is drawn as the ghost from
//! the first tick the policy ran, as the controller follows it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use g1_model::mjcf::{Scene, Task};
use runtime::log::{Safety, decode_header_versioned, records_of_version};

/// Names of the per-tick values a log's rollout shows.
const TERMS: [&str; 5] = [
    "policy running",
    "damping",
    "task hold_s",
    "task success latched",
    "task fallen",
];

/// A log as a rollout (the intact prefix of a cut log; says how far it read).
pub fn rollout_of_log(
    log: &Path,
    reference: Option<&Path>,
    scene: Option<Scene>,
) -> Result<render::Rollout> {
    let bytes = std::fs::read(log).with_context(|| format!("read {}", log.display()))?;
    let (meta, start, version) =
        decode_header_versioned(&bytes).map_err(|e| anyhow!("{}: {e}", log.display()))?;
    let task: Task = meta
        .task
        .parse()
        .map_err(|e| anyhow!("{}: task: {e}", log.display()))?;
    let scene = scene.unwrap_or_else(|| Scene::default_for(task));
    if scene.task() != task {
        bail!(
            "{} is a run of `{task}`, the scene given is `{}`",
            log.display(),
            scene.task()
        );
    }
    let reference = reference
        .map(|p| motion::Reference::read_any(p).map_err(|e| anyhow!("{}: {e}", p.display())))
        .transpose()?;
    let model = render::rollout::drawn_model(&scene)?;
    let rest = mujoco::Data::new(&model)?.qpos().to_vec();
    let mut it = records_of_version(&bytes, start, version);
    let mut frames = Vec::new();
    let mut first_running: Option<u64> = None;
    let mut without_base = 0usize;
    let mut last_pelvis = [rest[0], rest[1], rest[2]];
    for rec in it.by_ref() {
        let Ok(rec) = rec else { break };
        let Some(state) = rec.state else { continue };
        if rec.safety == Safety::Running && first_running.is_none() {
            first_running = Some(rec.tick);
        }
        let f32s = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
        let pelvis = if state.base.valid != 0 {
            let p = f32s(&state.base.pelvis_in_world_m);
            [p[0], p[1], p[2]]
        } else {
            without_base += 1;
            last_pelvis
        };
        last_pelvis = pelvis;
        let q = f32s(&state.imu.quat_wxyz);
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let quat = if norm.is_finite() && norm > 1e-6 {
            [q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm]
        } else {
            [1.0, 0.0, 0.0, 0.0]
        };
        let joints: [f64; g1_model::NUM_JOINTS] =
            core::array::from_fn(|j| f64::from(state.motors[j].q_rad));
        if pelvis.iter().chain(&joints).any(|v| !v.is_finite()) {
            // A non-finite state (the controller damped on it): nothing to draw at this tick.
            continue;
        }
        let pose = render::rollout::robot_qpos(pelvis, quat, &joints);
        let mut qpos = rest.clone();
        qpos[..render::rollout::ROBOT_NQ].copy_from_slice(&pose);
        let t_s = rec.tick as f64 * meta.control_dt_s;
        let reference_qpos = match (&reference, first_running) {
            (Some(r), Some(t0)) => {
                let t_ref = (rec.tick - t0) as f64 * meta.control_dt_s;
                (t_ref <= r.duration_s() + 1e-9).then(|| {
                    let f = r.sample(t_ref);
                    render::rollout::robot_qpos(f.pelvis_in_world_m, f.pelvis_quat_wxyz, &f.q_rad)
                })
            }
            _ => None,
        };
        let report = rec.task.unwrap_or_default();
        let terms = vec![
            f64::from(u8::from(rec.safety == Safety::Running)),
            f64::from(u8::from(matches!(rec.safety, Safety::Damping(_)))),
            report.hold_s,
            f64::from(u8::from(report.success_latched)),
            f64::from(u8::from(report.fallen)),
        ];
        frames.push(render::Frame {
            t_s,
            qpos,
            reference_qpos,
            terms,
        });
    }
    println!(
        "{}: {} ticks drawn ({}){}",
        log.display(),
        frames.len(),
        it.end(),
        if without_base > 0 {
            format!(
                "; {without_base} ticks carry no base estimate: the pelvis is drawn where it was last known"
            )
        } else {
            String::new()
        }
    );
    if frames.is_empty() {
        bail!("{}: no tick with a state to draw", log.display());
    }
    Ok(render::Rollout {
        title: format!(
            "{} run of {task} (τ = {:.2} s)",
            meta.backend.as_str(),
            meta.tau_s
        ),
        source: log.display().to_string(),
        scene,
        dt_s: meta.control_dt_s,
        tau_s: Some(meta.tau_s),
        term_names: TERMS.iter().map(|s| s.to_string()).collect(),
        frames,
    })
}

/// `runtime render`'s options.
pub struct RenderOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Frame size, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Write every frame as PNG too.
    pub frames: bool,
    /// Draw every N-th tick.
    pub every: usize,
    /// Draw the reference ghost.
    pub ghost: bool,
    /// The container (`None`: MP4 where ffmpeg runs, else APNG).
    pub format: Option<render::video::VideoFormat>,
    /// Also write the player here.
    pub html: Option<PathBuf>,
}

/// `runtime render`.
pub fn render_log(rollout: &render::Rollout, o: &RenderOptions) -> Result<()> {
    let r = rollout.every(o.every);
    let options = render::frames::FrameOptions {
        width: o.width,
        height: o.height,
        ghost: o.ghost,
        ..render::frames::FrameOptions::default()
    };
    let format = o.format.unwrap_or_else(render::video::best_format);
    let frames_dir = o.frames.then(|| o.out.join("frames"));
    let clip =
        render::video::write_clip(&r, &o.out, format, options, frames_dir.as_deref(), |_| {})?;
    println!("{clip}");

    if let Some(p) = &o.html {
        write_player(p, &r)?;
    }
    Ok(())
}

/// Write the player of a log's rollout.
pub fn write_player(path: &Path, rollout: &render::Rollout) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    }
    render::player::write_html(
        path,
        std::slice::from_ref(rollout),
        &format!("tracc: {}", rollout.source),
    )
    .with_context(|| format!("write the player {}", path.display()))?;
    println!("wrote the player {}", path.display());
    Ok(())
}
