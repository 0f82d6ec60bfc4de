//! `trainer bench-render`: offscreen drawing speed (frames/s) of a real motion (the synthetic
//! box-jump attempt played back, every collider and the ghost drawn), per frame size and
//! quality, the two encoders, and the peer in the same run: the Python `mujoco` package's
//! `mujoco.Renderer` (the same MuJoCo 4.0.1, the same drawn scene and states, EGL) where
//! `--python` gives an interpreter with it (`cargo xtask bench` makes one).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use g1_model::mjcf::{Scene, Task};
use render::frames::{FrameOptions, FrameRenderer};
use render::video::{VideoFormat, VideoWriter};

/// Arguments of `trainer bench-render`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Frames drawn per row (the clip's first frames, cycled if needed).
    #[arg(long, default_value_t = 120, value_parser = g1_model::flags::positive_usize)]
    pub frames: usize,
    /// Python interpreter with `mujoco==4.0.1` and PyOpenGL for the peer row.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Folder for the scene, the states and `bench-render.csv`.
    #[arg(long, default_value = "out/bench-render")]
    pub out: PathBuf,
}

/// One row of the table.
struct Row {
    what: String,
    size: (u32, u32),
    frames_per_s: Option<f64>,
    note: String,
}

fn rollout() -> Result<render::Rollout> {
    let reference = motion::synthetic::attempt(Task::BoxJump, 30.0)?;
    Ok(render::Rollout::from_reference(
        &reference,
        Scene::default_for(Task::BoxJump),
        "bench",
        g1_model::CONTROL_DT_S,
    )?)
}

fn draw_rate(r: &render::Rollout, options: FrameOptions, n: usize) -> Result<(f64, &'static str)> {
    let gl = mujoco::render::GlContext::new(options.backend, options.width, options.height)?;
    let mut fr = FrameRenderer::new(&gl, r.model()?, options)?;
    let mut rgb = vec![0u8; fr.frame_bytes()];
    // One warm-up frame (shaders, shadow map, textures).
    fr.draw(r, &r.frames[0], &mut rgb)?;
    let t0 = Instant::now();
    for k in 0..n {
        fr.draw(r, &r.frames[k % r.frames.len()], &mut rgb)?;
    }
    Ok((n as f64 / t0.elapsed().as_secs_f64(), gl.backend()))
}

fn encode_rate(
    format: VideoFormat,
    w: u32,
    h: u32,
    n: usize,
    out: &std::path::Path,
) -> Result<f64> {
    // A real frame, repeated: the encoder's cost without the drawing's.
    let r = rollout()?;
    let gl = mujoco::render::GlContext::new(mujoco::render::GlBackend::Any, w, h)?;
    let options = FrameOptions {
        width: w,
        height: h,
        ..FrameOptions::default()
    };
    let mut fr = FrameRenderer::new(&gl, r.model()?, options)?;
    let mut frames = vec![vec![0u8; fr.frame_bytes()]; 8];
    for (k, f) in frames.iter_mut().enumerate() {
        fr.draw(&r, &r.frames[(k * 10) % r.frames.len()], f)?;
    }
    let t0 = Instant::now();
    let mut v = VideoWriter::create(&out.join("encode"), format, w, h, 30.0, n)?;
    for k in 0..n {
        v.push(&frames[k % frames.len()])?;
    }
    let v = v.finish()?;
    let rate = n as f64 / t0.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(v.path);
    Ok(rate)
}

const PEER: &str = r#"
import os, sys, time
os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np, mujoco
xml, states, w, h, n = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
m = mujoco.MjModel.from_xml_path(xml)
m.vis.global_.offwidth = max(m.vis.global_.offwidth, w)
m.vis.global_.offheight = max(m.vis.global_.offheight, h)
d = mujoco.MjData(m)
q = np.loadtxt(states, ndmin=2)
r = mujoco.Renderer(m, height=h, width=w, max_geom=2 * m.ngeom + 64)
opt = mujoco.MjvOption()
opt.geomgroup[3] = 1
cam = mujoco.MjvCamera()
cam.type = mujoco.mjtCamera.mjCAMERA_FREE
cam.distance, cam.azimuth, cam.elevation = 3.2, 110.0, -12.0
def frame(k):
    d.qpos[:] = q[k % len(q)]
    mujoco.mj_kinematics(m, d)
    cam.lookat[:] = d.qpos[:3]
    r.update_scene(d, camera=cam, scene_option=opt)
    r.render()
frame(0)
t0 = time.perf_counter()
for k in range(n):
    frame(k)
print(n / (time.perf_counter() - t0))
"#;

/// `trainer bench-render`.
pub fn run(a: &Args) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("create {}", a.out.display()))?;
    let r = rollout()?;
    let n = a.frames;
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    println!(
        "tracc bench-render: {n} frames of the synthetic box-jump attempt per row, {threads} cores"
    );
    let mut rows = Vec::new();
    let mut backend = "";
    for &(w, h) in &[(320u32, 240u32), (640, 480), (1280, 720)] {
        for (what, shadows, reflection, ghost) in [
            (
                "tracc: robot, objects, ghost, label, shadows, reflection",
                true,
                true,
                true,
            ),
            (
                "tracc: robot, objects, shadows, reflection",
                true,
                true,
                false,
            ),
            ("tracc: robot, objects, shadows", true, false, false),
            ("tracc: robot, objects, reflection", false, true, false),
            ("tracc: robot, objects", false, false, false),
        ] {
            let options = FrameOptions {
                width: w,
                height: h,
                ghost,
                label: ghost,
                shadows,
                reflection,
                ..FrameOptions::default()
            };
            let (rate, b) = draw_rate(&r, options, n)?;
            backend = b;
            rows.push(Row {
                what: what.into(),
                size: (w, h),
                frames_per_s: Some(rate),
                note: String::new(),
            });
        }
    }
    let (w, h) = (640, 480);
    for (format, what) in [
        (VideoFormat::Mp4, "encode: ffmpeg H.264 (veryfast, crf 20)"),
        (VideoFormat::Apng, "encode: APNG (png crate)"),
    ] {
        let row = match encode_rate(format, w, h, n, &a.out) {
            Ok(rate) => Row {
                what: what.into(),
                size: (w, h),
                frames_per_s: Some(rate),
                note: String::new(),
            },
            Err(e) => Row {
                what: what.into(),
                size: (w, h),
                frames_per_s: None,
                note: format!("not measured: {e}"),
            },
        };
        rows.push(row);
    }
    // The peer: the same drawn scene and states through Python's mujoco.Renderer.
    let xml = a.out.join("scene.xml");
    std::fs::write(&xml, render::rollout::drawn_mjcf(&r.scene))
        .with_context(|| format!("write {}", xml.display()))?;
    let states = a.out.join("states.txt");
    let text: String = r
        .frames
        .iter()
        .map(|f| {
            f.qpos
                .iter()
                .map(|v| format!("{v:?}"))
                .collect::<Vec<_>>()
                .join(" ")
                + "\n"
        })
        .collect();
    std::fs::write(&states, text).with_context(|| format!("write {}", states.display()))?;
    let peer_what = "peer: Python mujoco.Renderer (robot + objects, shadows, reflection)";
    match &a.python {
        Some(py) => {
            for &(w, h) in &[(320u32, 240u32), (640, 480), (1280, 720)] {
                let row = match crate::bench::run_python(
                    py,
                    PEER,
                    &[
                        xml.display().to_string(),
                        states.display().to_string(),
                        w.to_string(),
                        h.to_string(),
                        n.to_string(),
                    ],
                ) {
                    Ok(out) => Row {
                        what: peer_what.into(),
                        size: (w, h),
                        frames_per_s: out.trim().parse().ok(),
                        note: String::new(),
                    },
                    Err(e) => Row {
                        what: peer_what.into(),
                        size: (w, h),
                        frames_per_s: None,
                        note: format!("{e:#}"),
                    },
                };
                rows.push(row);
            }
        }
        None => rows.push(Row {
            what: peer_what.into(),
            size: (640, 480),
            frames_per_s: None,
            note: "skipped: no --python given (run `cargo xtask bench`)".into(),
        }),
    }
    println!("\nGL: {backend}");
    println!("| what | size | frames/s | note |\n|---|---|---:|---|");
    let mut csv = String::from("what,width,height,frames_per_s,note\n");
    for row in &rows {
        let rate = row
            .frames_per_s
            .map_or_else(|| "—".to_string(), |r| format!("{r:.1}"));
        println!(
            "| {} | {}×{} | {rate} | {} |",
            row.what, row.size.0, row.size.1, row.note
        );
        csv.push_str(&format!(
            "\"{}\",{},{},{},\"{}\"\n",
            row.what,
            row.size.0,
            row.size.1,
            row.frames_per_s
                .map_or(String::new(), |r| format!("{r:.3}")),
            row.note.replace('"', "'")
        ));
    }
    let path = a.out.join("bench-render.csv");
    std::fs::write(&path, csv).with_context(|| format!("write {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}
