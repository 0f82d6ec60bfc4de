//! Seeing a rollout: `trainer render` (a video, a still and optionally every frame as PNG, of a
//! checkpoint's evaluation or a reference played back) and the player written by
//! `trainer eval --html`, `trainer sweep --html` and the pipeline. The drawing itself is the
//! `render` crate's (MuJoCo's renderer offscreen, headless EGL or OSMesa).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use g1_model::mjcf::Task;
use render::frames::FrameOptions;
use render::video::VideoFormat;

use crate::stages::{self, EvalArgs, EvalRun, EvalSetup};

/// Video container choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FormatArg {
    /// MP4 where ffmpeg is installed, else an animated PNG.
    Auto,
    /// H.264 MP4 through ffmpeg.
    Mp4,
    /// Animated PNG (no ffmpeg needed).
    Apng,
}

impl FormatArg {
    fn resolve(self) -> VideoFormat {
        match self {
            FormatArg::Auto => render::video::best_format(),
            FormatArg::Mp4 => VideoFormat::Mp4,
            FormatArg::Apng => VideoFormat::Apng,
        }
    }
}

/// Arguments of `trainer render`.
#[derive(clap::Args, Debug, Clone)]
pub struct RenderArgs {
    /// What to draw and how it is evaluated, as `trainer eval` takes it. SOURCE (its first
    /// argument) may also be a reference (`.ref`, a G1 `.csv`) or `synthetic` (the task's
    /// keyframed attempt), played back kinematically with `--spec` or `--task` naming the scene.
    #[command(flatten)]
    pub eval: EvalArgs,
    /// Output folder: `video.mp4` (or `video.png`), `frame.png`, and with `--frames` every frame.
    #[arg(long, default_value = "out/render")]
    pub out: PathBuf,
    /// Frame width, pixels (even, for H.264).
    #[arg(long, default_value_t = 640, value_parser = g1_model::flags::even_pixels)]
    pub width: u32,
    /// Frame height, pixels (even, for H.264).
    #[arg(long, default_value_t = 480, value_parser = g1_model::flags::even_pixels)]
    pub height: u32,
    /// Also write every frame as `frames/NNNNN.png`.
    #[arg(long)]
    pub frames: bool,
    /// Draw every N-th control step only (a shorter, faster clip).
    #[arg(long, default_value_t = 1, value_parser = g1_model::flags::positive_usize)]
    pub every: usize,
    /// Do not draw the reference ghost.
    #[arg(long)]
    pub no_ghost: bool,
    /// Video container.
    #[arg(long, value_enum, default_value = "auto")]
    pub format: FormatArg,
    /// Headless OpenGL: `any` (EGL, then OSMesa), `egl` or `osmesa`.
    #[arg(long, default_value = "any")]
    pub gl: mujoco::render::GlBackend,
}

/// Whether `source` names a reference to play back rather than a policy.
fn is_reference(source: &str) -> bool {
    let ext = Path::new(source)
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    source == "synthetic" || source == "crouch" || ext == "ref" || ext == "csv"
}

/// The rollout `trainer render` draws.
fn rollout_of(a: &EvalArgs) -> Result<render::Rollout> {
    if is_reference(&a.checkpoint) {
        let spec = a.spec.as_deref().map(task::TaskSpec::resolve).transpose()?;
        let task: Task = match (&spec, a.task) {
            (Some(s), _) => s.task(),
            (None, Some(t)) => t,
            (None, None) => bail!(
                "{}: playing a reference back needs --spec or --task to name the scene",
                a.checkpoint
            ),
        };
        let scene = spec
            .as_ref()
            .map_or_else(|| g1_model::mjcf::Scene::default_for(task), |s| s.scene());
        let reference = match a.checkpoint.as_str() {
            "synthetic" => motion::synthetic::attempt(task, 30.0)?,
            "crouch" => motion::synthetic::crouch(2.5, 0.15, 30.0)?,
            path => trainer::train::read_reference(Path::new(path))?,
        };
        let mut r = render::Rollout::from_reference(
            &reference,
            scene,
            &format!("reference {} played back", a.checkpoint),
            g1_model::CONTROL_DT_S,
        )?;
        r.tau_s = a.tau;
        return Ok(r);
    }
    let EvalSetup {
        policy,
        cfg,
        tau_s,
        scratch,
    } = stages::eval_setup(a)?;
    let evaluated = stages::evaluate_with(
        &EvalRun {
            policy: &policy,
            after: None,
            record_q: false,
            record_rollout: true,
        },
        &cfg,
        1,
        &a.checkpoint,
        tau_s,
    );
    let _ = std::fs::remove_dir_all(&scratch);
    let (report, _, rollout) = evaluated?;
    println!(
        "episode 0 of {}: {}, {}",
        a.checkpoint,
        if report.survival_rate > 0.0 {
            "survived"
        } else {
            "fell"
        },
        if report.success_rate > 0.0 {
            "succeeded"
        } else {
            "did not succeed"
        }
    );
    rollout.context("the evaluation recorded no rollout")
}

/// Draw `rollout` into `out/video.{mp4,png}` and `out/frame.png` (and with `frames_dir` every
/// frame), with a progress bar.
pub fn write_clip(
    rollout: &render::Rollout,
    out: &Path,
    format: VideoFormat,
    options: FrameOptions,
    frames_dir: Option<&Path>,
) -> Result<render::video::Clip> {
    let bar = stages::bar(rollout.frames.len());
    bar.set_message("frames");
    let clip = render::video::write_clip(rollout, out, format, options, frames_dir, |_| bar.inc(1));
    bar.finish_and_clear();
    Ok(clip?)
}

/// Write the interactive player of `takes` to `path`.
pub fn write_player(path: &Path, takes: &[render::Rollout], title: &str) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    }
    render::player::write_html(path, takes, title)
        .with_context(|| format!("write the player {}", path.display()))?;
    println!("  wrote the player {}", path.display());
    Ok(())
}

/// `trainer render`.
pub fn run(a: &RenderArgs) -> Result<()> {
    let rollout = rollout_of(&a.eval)?.every(a.every);
    let options = FrameOptions {
        width: a.width,
        height: a.height,
        ghost: !a.no_ghost,
        backend: a.gl,
        ..FrameOptions::default()
    };
    let frames_dir = a.frames.then(|| a.out.join("frames"));
    let clip = write_clip(
        &rollout,
        &a.out,
        a.format.resolve(),
        options,
        frames_dir.as_deref(),
    )?;
    println!("{clip}");
    if let Some(d) = &frames_dir {
        println!("  every frame in {}", d.display());
    }
    if let Some(p) = &a.eval.html {
        write_player(p, &[rollout], &format!("tracc: {}", a.eval.checkpoint))?;
    }
    Ok(())
}

/// The takes a sweep's player shows: released at the PoNR window's ends and at τ*, in time
/// order, without repeats.
pub fn sweep_taus(s: &crate::complete::Sweep) -> Vec<f64> {
    let mut taus = vec![s.window_s[0], s.tau_star_s, s.window_s[1]];
    taus.sort_by(f64::total_cmp);
    taus.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    taus
}

/// Episode 0 of `policy` released at each of `taus`, recorded as rollouts.
pub fn takes_at(
    policy: &stages::EvalPolicy,
    cfg: &trainer::train::TrainConfig,
    taus: &[f64],
    label: &str,
) -> Result<Vec<render::Rollout>> {
    taus.iter()
        .map(|&tau| {
            let (_, _, rollout) = stages::evaluate_with(
                &EvalRun {
                    policy,
                    after: None,
                    record_q: false,
                    record_rollout: true,
                },
                cfg,
                1,
                label,
                Some(tau),
            )?;
            rollout.context("the evaluation recorded no rollout")
        })
        .collect()
}
