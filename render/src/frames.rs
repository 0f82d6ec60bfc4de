//! A rollout drawn frame by frame with MuJoCo's own renderer, offscreen.
//!
//! The camera follows the pelvis (it looks at the pelvis from a fixed distance, azimuth and
//! elevation, so the robot stays in the middle of every frame). The G1's colliders sit in geom
//! group 3, which MuJoCo hides by default: they are shown and coloured. The reference's pose is
//! drawn as a translucent orange ghost of the same colliders. Each frame carries the time, τ
//! and whether the reference is masked in its top-left corner.

use std::path::Path;
use std::sync::Arc;

use mujoco::render::{Camera, GlBackend, GlContext, Renderer};
use mujoco::{Data, Model, sys};

use crate::rollout::ROBOT_NQ;
use crate::{Error, Frame, Result, Rollout, io_err};

/// The robot's colliders' colour, RGBA.
pub const ROBOT_RGBA: [f32; 4] = [0.62, 0.68, 0.78, 1.0];
/// The reference ghost's colour, RGBA (translucent).
pub const GHOST_RGBA: [f32; 4] = [1.0, 0.55, 0.15, 0.35];
/// Geom group of the G1's colliders in tracc's MJCF (`g1_model::mjcf`).
pub const ROBOT_GEOM_GROUP: i32 = 3;

/// How frames are drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameOptions {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Draw the robot (off: the scene alone, as the camera sees it with the robot there).
    pub robot: bool,
    /// Draw the reference as a ghost where a frame has one.
    pub ghost: bool,
    /// Write time and τ into the frame.
    pub label: bool,
    /// Shadows (costly on a software rasteriser: see `trainer bench-render`).
    pub shadows: bool,
    /// The floor's reflection of the robot (costly likewise).
    pub reflection: bool,
    /// Distance of the camera from the pelvis, m.
    pub distance_m: f64,
    /// Camera azimuth, degrees (MuJoCo's convention).
    pub azimuth_deg: f64,
    /// Camera elevation, degrees (negative: from above).
    pub elevation_deg: f64,
    /// Which headless GL to open.
    pub backend: GlBackend,
}

impl Default for FrameOptions {
    /// 640 × 480, the robot, the ghost, the label and shadows on, no reflection, a side view from 3.2 m, slightly
    /// from behind and above.
    fn default() -> Self {
        FrameOptions {
            width: 640,
            height: 480,
            robot: true,
            ghost: true,
            label: true,
            shadows: true,
            // The floor's reflection costs about a third of a frame on llvmpipe (bench-render).
            reflection: false,
            distance_m: 3.2,
            azimuth_deg: 110.0,
            elevation_deg: -12.0,
            backend: GlBackend::Any,
        }
    }
}

/// Draws frames of rollouts in one scene: a GL context's renderer plus the two states (the
/// rollout's and the ghost's).
pub struct FrameRenderer<'gl> {
    renderer: Renderer<'gl>,
    data: Data,
    ghost: Data,
    robot: Vec<bool>,
    options: FrameOptions,
}

/// Room in MuJoCo's scene: the world's geoms twice (the ghost) plus decorations.
fn max_geoms(model: &Model) -> usize {
    2 * model.ngeom() + 64
}

impl<'gl> FrameRenderer<'gl> {
    /// A renderer for `model` (the scene of the rollouts to draw).
    pub fn new(
        gl: &'gl GlContext,
        model: Arc<Model>,
        options: FrameOptions,
    ) -> Result<FrameRenderer<'gl>> {
        let mut renderer = Renderer::new(
            gl,
            Arc::clone(&model),
            options.width,
            options.height,
            max_geoms(&model),
        )?;
        renderer.set_geom_group(ROBOT_GEOM_GROUP as usize, options.robot);
        renderer.set_shadows(options.shadows);
        renderer.set_reflection(options.reflection);
        Ok(FrameRenderer {
            renderer,
            data: Data::new(&model)?,
            ghost: Data::new(&model)?,
            robot: crate::rollout::robot_geoms(&model)?,
            options,
        })
    }

    /// Frame size in bytes (RGB).
    pub fn frame_bytes(&self) -> usize {
        3 * self.options.width as usize * self.options.height as usize
    }

    /// Draw one frame of `rollout` into `rgb` (top row first).
    pub fn draw(&mut self, rollout: &Rollout, frame: &Frame, rgb: &mut [u8]) -> Result<()> {
        let nq = self.data.model().nq();
        if frame.qpos.len() != nq {
            return Err(Error::Rollout {
                title: rollout.title.clone(),
                message: format!(
                    "a frame's qpos has {} entries, the model drawn has {nq}",
                    frame.qpos.len()
                ),
            });
        }
        self.data.qpos_mut().copy_from_slice(&frame.qpos);
        self.data.kinematics()?;
        let pelvis = [frame.qpos[0], frame.qpos[1], frame.qpos[2]];
        let camera = Camera {
            lookat_in_world_m: pelvis,
            distance_m: self.options.distance_m,
            azimuth_deg: self.options.azimuth_deg,
            elevation_deg: self.options.elevation_deg,
        };
        self.renderer.update(&mut self.data, &camera)?;
        let robot = &self.robot;
        let is_robot = |g: &sys::mjvGeom| {
            g.objtype == sys::mjOBJ_GEOM as i32
                && usize::try_from(g.objid)
                    .ok()
                    .and_then(|i| robot.get(i).copied())
                    .unwrap_or(false)
        };
        for g in self.renderer.scene_geoms_mut() {
            if is_robot(g) {
                g.rgba = ROBOT_RGBA;
            }
        }
        if self.options.ghost
            && let Some(r) = &frame.reference_qpos
        {
            self.ghost.qpos_mut().copy_from_slice(&frame.qpos);
            self.ghost.qpos_mut()[..ROBOT_NQ].copy_from_slice(r);
            self.ghost.kinematics()?;
            let added = self.renderer.add_geoms(&mut self.ghost)?;
            self.renderer.retain_geoms(added.clone(), is_robot);
            let n = self.renderer.scene_geoms_mut().len();
            for g in &mut self.renderer.scene_geoms_mut()[added.start.min(n)..] {
                g.rgba = GHOST_RGBA;
                // Transparent geoms are drawn after the opaque ones, without shadows.
                g.transparent = 1;
            }
        }
        let text = self.options.label.then(|| label(rollout, frame));
        self.renderer.draw_with_text(rgb, text.as_deref())?;
        Ok(())
    }
}

/// The frame's caption: time, and τ with whether the reference is masked now.
pub fn label(rollout: &Rollout, frame: &Frame) -> String {
    let mut s = format!("t = {:.2} s", frame.t_s);
    if let Some(tau) = rollout.tau_s {
        let state = if frame.t_s + 1e-9 >= tau {
            "released: reference masked"
        } else {
            "tracking"
        };
        s.push_str(&format!("\ntau = {tau:.2} s ({state})"));
    }
    if frame.reference_qpos.is_some() {
        s.push_str("\nghost: reference");
    }
    s
}

/// What drawing a rollout cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawStats {
    /// Frames drawn.
    pub frames: usize,
    /// Wall time, s.
    pub wall_s: f64,
    /// The GL backend used (`egl`, `osmesa`).
    pub backend: &'static str,
}

/// Draw every frame of `rollout`, handing each (index, RGB top row first) to `sink`.
pub fn draw_rollout(
    rollout: &Rollout,
    options: FrameOptions,
    mut sink: impl FnMut(usize, &[u8]) -> Result<()>,
) -> Result<DrawStats> {
    let model = rollout.model()?;
    rollout.check(&model)?;
    let gl = GlContext::new(options.backend, options.width, options.height)?;
    let mut r = FrameRenderer::new(&gl, model, options)?;
    let mut rgb = vec![0u8; r.frame_bytes()];
    let t0 = std::time::Instant::now();
    for (k, f) in rollout.frames.iter().enumerate() {
        r.draw(rollout, f, &mut rgb)?;
        sink(k, &rgb)?;
    }
    Ok(DrawStats {
        frames: rollout.frames.len(),
        wall_s: t0.elapsed().as_secs_f64(),
        backend: gl.backend(),
    })
}

/// Write an RGB frame (top row first) as a PNG, atomically (a temporary file renamed).
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let bytes = encode_png(width, height, rgb).map_err(|message| Error::Png {
        path: path.display().to_string(),
        message,
    })?;
    write_atomically(path, &bytes)
}

/// An RGB frame as PNG bytes.
pub fn encode_png(width: u32, height: u32, rgb: &[u8]) -> std::result::Result<Vec<u8>, String> {
    if rgb.len() != 3 * width as usize * height as usize {
        return Err(format!(
            "{} bytes for a {width}×{height} RGB frame",
            rgb.len()
        ));
    }
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(|e| e.to_string())?;
    w.write_image_data(rgb).map_err(|e| e.to_string())?;
    w.finish().map_err(|e| e.to_string())?;
    Ok(out)
}

/// Write `bytes` to `path` through a temporary file in the same folder (named by the process,
/// so two writers never share one), renamed over it: a failed write never leaves half a file
/// under the name, and the temporary file is removed where it can be.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path.file_name().ok_or_else(|| Error::Io {
        path: path.display().to_string(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path"),
    })?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}.partial", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(path)(e));
    }
    Ok(())
}
