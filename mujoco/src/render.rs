//! Offscreen rendering with MuJoCo's own renderer (`mjv_*` / `mjr_*`) through a headless
//! OpenGL context, on a machine without a display or a GPU.
//!
//! [`GlContext`] opens EGL (a GPU's device platform where there is one, else Mesa's surfaceless
//! platform drawn by llvmpipe on the CPU) or OSMesa, both loaded at run time from Debian's
//! packages (`libegl1 libegl-mesa0 libgl1-mesa-dri`, `libosmesa6`; `cargo xtask setup` installs
//! them). A context is current on the thread that made it, so neither type is `Send`.
//! [`Renderer`] owns MuJoCo's abstract scene and its GL resources for one model and draws
//! `mjData` states into top-row-first RGB buffers. Every MuJoCo call goes through the shim's
//! recovery point: a fatal error comes back as [`Error::Fatal`].

use std::ffi::CStr;
use std::marker::PhantomData;
use std::ptr::NonNull;
use std::sync::Arc;

use crate::{Data, Error, Model, Result, guard, init, sys};

/// Which headless OpenGL implementation to open.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GlBackend {
    /// EGL, then OSMesa.
    #[default]
    Any,
    /// EGL only (device platform, else Mesa's surfaceless platform).
    Egl,
    /// OSMesa only.
    OsMesa,
}

impl std::str::FromStr for GlBackend {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "any" | "auto" => Ok(Self::Any),
            "egl" => Ok(Self::Egl),
            "osmesa" => Ok(Self::OsMesa),
            _ => Err(format!("unknown GL backend `{s}` (any, egl, osmesa)")),
        }
    }
}

/// A headless OpenGL context, current on the thread that made it.
pub struct GlContext {
    ptr: NonNull<sys::tracc_gl>,
    /// Not `Send`/`Sync`: a GL context is bound to its thread.
    _thread: PhantomData<*mut ()>,
}

impl Drop for GlContext {
    fn drop(&mut self) {
        // SAFETY: we own the handle; close releases the context (the library stays loaded).
        unsafe { sys::tracc_gl_close(self.ptr.as_ptr()) };
    }
}

impl std::fmt::Debug for GlContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GlContext")
            .field("backend", &self.backend())
            .finish()
    }
}

impl GlContext {
    /// Open a context for offscreen drawing up to `width` × `height` pixels and make it
    /// current on this thread. The error says which library is missing and what installs it.
    pub fn new(backend: GlBackend, width: u32, height: u32) -> Result<GlContext> {
        init()?;
        let which = match backend {
            GlBackend::Any => 0,
            GlBackend::Egl => 1,
            GlBackend::OsMesa => 2,
        };
        let mut err = [0 as std::os::raw::c_char; 1024];
        let mut out = std::ptr::null_mut();
        // SAFETY: the out pointer and the error buffer of the stated size are valid.
        let code = unsafe {
            sys::tracc_gl_open(
                which,
                i32::try_from(width).unwrap_or(i32::MAX),
                i32::try_from(height).unwrap_or(i32::MAX),
                &mut out,
                err.as_mut_ptr(),
                err.len() as i32,
            )
        };
        let message = || {
            // SAFETY: the shim NUL-terminates the buffer.
            unsafe { CStr::from_ptr(err.as_ptr()) }
                .to_string_lossy()
                .into_owned()
        };
        match NonNull::new(out) {
            Some(ptr) if code == 0 => Ok(GlContext {
                ptr,
                _thread: PhantomData,
            }),
            _ => Err(Error::Gl(message())),
        }
    }

    /// `egl` or `osmesa`.
    pub fn backend(&self) -> &'static str {
        // SAFETY: returns a static string.
        match unsafe { CStr::from_ptr(sys::tracc_gl_backend(self.ptr.as_ptr())) }.to_bytes() {
            b"egl" => "egl",
            _ => "osmesa",
        }
    }

    /// Make this context current on the calling thread (it is after [`GlContext::new`]).
    pub fn make_current(&self) -> Result<()> {
        // SAFETY: valid handle.
        if unsafe { sys::tracc_gl_make_current(self.ptr.as_ptr()) } == 0 {
            Ok(())
        } else {
            Err(Error::Gl(format!(
                "cannot make the {} context current",
                self.backend()
            )))
        }
    }

    /// The current context's `GL_RENDERER` and `GL_VERSION` (e.g. `llvmpipe (LLVM 15.0.6,
    /// 256 bits)`, `4.5 (Compatibility Profile) Mesa 22.3.6`).
    pub fn renderer_info(&self) -> (String, String) {
        // SAFETY: both return NUL-terminated strings owned by the GL library (or "").
        unsafe {
            (
                CStr::from_ptr(sys::tracc_gl_renderer())
                    .to_string_lossy()
                    .into_owned(),
                CStr::from_ptr(sys::tracc_gl_version())
                    .to_string_lossy()
                    .into_owned(),
            )
        }
    }
}

/// A free camera looking at a point: MuJoCo's `mjvCamera` in `mjCAMERA_FREE` mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// The point looked at, world frame, m.
    pub lookat_in_world_m: [f64; 3],
    /// Distance from the point, m.
    pub distance_m: f64,
    /// Azimuth about world z, degrees (MuJoCo's convention: 90 looks along +y).
    pub azimuth_deg: f64,
    /// Elevation, degrees (negative: looking down).
    pub elevation_deg: f64,
}

/// MuJoCo's renderer for one model: its abstract scene, visual options and GL resources,
/// drawing into an offscreen framebuffer of `width` × `height`.
pub struct Renderer<'gl> {
    model: Arc<Model>,
    scene: Box<sys::mjvScene>,
    context: Box<sys::mjrContext>,
    option: sys::mjvOption,
    width: u32,
    height: u32,
    /// Bottom-row-first pixels as MuJoCo reads them.
    scratch: Vec<u8>,
    gl: &'gl GlContext,
}

impl Drop for Renderer<'_> {
    fn drop(&mut self) {
        let _ = self.gl.make_current();
        // SAFETY: both were made by mjv_makeScene / mjr_makeContext for this model, with this
        // context current.
        unsafe {
            sys::mjr_freeContext(&mut *self.context);
            sys::mjv_freeScene(&mut *self.scene);
        }
    }
}

impl<'gl> Renderer<'gl> {
    /// Make the scene (room for `max_geoms` geoms) and the GL resources for `model`.
    pub fn new(
        gl: &'gl GlContext,
        model: Arc<Model>,
        width: u32,
        height: u32,
        max_geoms: usize,
    ) -> Result<Renderer<'gl>> {
        init()?;
        if width == 0 || height == 0 || width > 8192 || height > 8192 {
            return Err(Error::Gl(format!(
                "a frame of {width}×{height} pixels (each side 1..=8192)"
            )));
        }
        gl.make_current()?;
        let mut scene: Box<sys::mjvScene> = Box::default();
        let mut context: Box<sys::mjrContext> = Box::default();
        let mut option = sys::mjvOption::default();
        // SAFETY: default initialisers on owned structs; mjv_makeScene allocates the geom
        // buffer (it raises only on allocation failure, which the model load guards against).
        unsafe {
            sys::mjv_defaultScene(&mut *scene);
            sys::mjv_defaultOption(&mut option);
            sys::mjr_defaultContext(&mut *context);
            sys::mjv_makeScene(
                model.ptr.as_ptr(),
                &mut *scene,
                i32::try_from(max_geoms).unwrap_or(i32::MAX),
            );
        }
        let mut r = Renderer {
            model,
            scene,
            context,
            option,
            width,
            height,
            scratch: vec![0; 3 * width as usize * height as usize],
            gl,
        };
        // SAFETY: a GL context is current; guarded call.
        guard("mjr_makeContext", unsafe {
            sys::tracc_make_render_context(r.model.ptr.as_ptr(), &mut *r.context, 100)
        })?;
        // SAFETY: context made above; resizes its offscreen buffer to the frame.
        unsafe { sys::mjr_resizeOffscreen(width as i32, height as i32, &mut *r.context) };
        if r.context.offWidth < width as i32 || r.context.offHeight < height as i32 {
            return Err(Error::Gl(format!(
                "the offscreen buffer is {}×{}, not the {width}×{height} asked for",
                r.context.offWidth, r.context.offHeight
            )));
        }
        Ok(r)
    }

    /// The frame size, pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The model drawn.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// Show or hide geom group `group` (0..6; MuJoCo shows 0–2 by default).
    pub fn set_geom_group(&mut self, group: usize, visible: bool) {
        if let Some(g) = self.option.geomgroup.get_mut(group) {
            *g = u8::from(visible);
        }
    }

    /// Turn shadows on or off (MuJoCo's `mjRND_SHADOW`; on by default).
    pub fn set_shadows(&mut self, on: bool) {
        self.set_flag(sys::mjRND_SHADOW as usize, on);
    }

    /// Turn reflections on or off (MuJoCo's `mjRND_REFLECTION`; on by default).
    pub fn set_reflection(&mut self, on: bool) {
        self.set_flag(sys::mjRND_REFLECTION as usize, on);
    }

    fn set_flag(&mut self, flag: usize, on: bool) {
        if let Some(f) = self.scene.flags.get_mut(flag) {
            *f = u8::from(on);
        }
    }

    /// Rebuild the scene from `data` (its kinematics must be current) seen by `camera`.
    pub fn update(&mut self, data: &mut Data, camera: &Camera) -> Result<()> {
        if !Arc::ptr_eq(&self.model, data.model()) {
            return Err(Error::Gl(
                "the data belongs to another model than the renderer's".into(),
            ));
        }
        data.live()?;
        let mut cam = sys::mjvCamera::default();
        // SAFETY: default initialiser on an owned struct.
        unsafe { sys::mjv_defaultCamera(&mut cam) };
        cam.type_ = sys::mjCAMERA_FREE as i32;
        cam.lookat = camera.lookat_in_world_m;
        cam.distance = camera.distance_m;
        cam.azimuth = camera.azimuth_deg;
        cam.elevation = camera.elevation_deg;
        // SAFETY: model/data pair checked above; guarded call.
        guard("mjv_updateScene", unsafe {
            sys::tracc_update_scene(
                self.model.ptr.as_ptr(),
                data.ptr.as_ptr(),
                &self.option,
                &mut cam,
                sys::mjCAT_ALL as i32,
                &mut *self.scene,
            )
        })
    }

    /// Append the dynamic geoms of a second state of the same model (a ghost); returns the
    /// range of scene geoms added.
    pub fn add_geoms(&mut self, data: &mut Data) -> Result<std::ops::Range<usize>> {
        if !Arc::ptr_eq(&self.model, data.model()) {
            return Err(Error::Gl(
                "the ghost data belongs to another model than the renderer's".into(),
            ));
        }
        data.live()?;
        let before = self.scene.ngeom.max(0) as usize;
        // SAFETY: model/data pair checked above; guarded call.
        guard("mjv_addGeoms", unsafe {
            sys::tracc_add_geoms(
                self.model.ptr.as_ptr(),
                data.ptr.as_ptr(),
                &self.option,
                sys::mjCAT_DYNAMIC as i32,
                &mut *self.scene,
            )
        })?;
        Ok(before..self.scene.ngeom.max(0) as usize)
    }

    /// The scene's geoms, to recolour before drawing (`objtype`/`objid` name the model geom).
    pub fn scene_geoms_mut(&mut self) -> &mut [sys::mjvGeom] {
        let n = self.scene.ngeom.max(0) as usize;
        // SAFETY: mjv_makeScene allocated maxgeom ≥ ngeom geoms, owned by the scene.
        unsafe { crate::view_mut(self.scene.geoms, n) }
    }

    /// Keep only the scene geoms in `range` for which `keep` holds (and every geom before or
    /// after the range), in order: e.g. a ghost's robot geoms without its objects.
    pub fn retain_geoms(
        &mut self,
        range: std::ops::Range<usize>,
        keep: impl Fn(&sys::mjvGeom) -> bool,
    ) {
        let n = self.scene.ngeom.max(0) as usize;
        let (start, end) = (range.start.min(n), range.end.min(n));
        let geoms = self.scene_geoms_mut();
        let mut w = start;
        for r in start..n {
            if r >= end || keep(&geoms[r]) {
                geoms[w] = geoms[r];
                w += 1;
            }
        }
        self.scene.ngeom = w as i32;
    }

    /// Draw the scene into `rgb` (3 bytes per pixel, top row first, `width` × `height`).
    pub fn draw(&mut self, rgb: &mut [u8]) -> Result<()> {
        self.draw_with_text(rgb, None)
    }

    /// As [`Renderer::draw`], with `text` (lines separated by `\n`) in the top-left corner.
    pub fn draw_with_text(&mut self, rgb: &mut [u8], text: Option<&str>) -> Result<()> {
        let text = text
            .map(|t| std::ffi::CString::new(t).map_err(|_| Error::Nul("overlay text".into())))
            .transpose()?;
        let need = 3 * self.width as usize * self.height as usize;
        if rgb.len() != need {
            return Err(Error::Size {
                what: "rgb frame",
                expected: need,
                got: rgb.len(),
            });
        }
        self.gl.make_current()?;
        let viewport = sys::mjrRect {
            left: 0,
            bottom: 0,
            width: self.width as i32,
            height: self.height as i32,
        };
        // SAFETY: context current, scratch holds 3·w·h bytes; guarded call.
        guard("mjr_render", unsafe {
            sys::tracc_render_scene(
                viewport,
                &mut *self.scene,
                &*self.context,
                text.as_ref().map_or(std::ptr::null(), |t| t.as_ptr()),
                self.scratch.as_mut_ptr(),
            )
        })?;
        let row = 3 * self.width as usize;
        for (dst, src) in rgb
            .chunks_exact_mut(row)
            .zip(self.scratch.chunks_exact(row).rev())
        {
            dst.copy_from_slice(src);
        }
        Ok(())
    }
}

impl Data {
    /// Position-dependent kinematics only (`mj_kinematics`): body, geom and site poses from
    /// `qpos`, enough to draw a state.
    pub fn kinematics(&mut self) -> Result<()> {
        self.live()?;
        // SAFETY: guarded call on a valid model/data pair.
        let code = unsafe { sys::tracc_kinematics(self.m(), self.ptr.as_ptr()) };
        self.guarded("mj_kinematics", code)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const XML: &str = r#"<mujoco>
  <visual><headlight ambient="0.4 0.4 0.4"/></visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="5 5 0.1" rgba="0.1 0.1 0.1 1"/>
    <body name="box" pos="0 0 0.5">
      <freejoint/>
      <geom name="red" type="box" size="0.3 0.3 0.3" rgba="1 0 0 1" group="3"/>
    </body>
  </worldbody>
</mujoco>"#;

    /// Pixels whose red channel dominates (the box), and their bounding box.
    fn red_pixels(rgb: &[u8], w: usize) -> (usize, [usize; 4]) {
        let mut n = 0;
        let mut bb = [usize::MAX, usize::MAX, 0, 0];
        for (i, p) in rgb.chunks_exact(3).enumerate() {
            if p[0] > 120 && p[1] < 60 && p[2] < 60 {
                n += 1;
                let (x, y) = (i % w, i / w);
                bb = [bb[0].min(x), bb[1].min(y), bb[2].max(x), bb[3].max(y)];
            }
        }
        (n, bb)
    }

    #[test]
    #[cfg_attr(
        not(tracc_headless_gl),
        ignore = "no headless OpenGL is installed (Debian libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6; `cargo xtask setup` installs them): nothing can be drawn offscreen"
    )]
    fn a_box_in_group_3_is_drawn_only_when_the_group_is_shown_and_where_the_camera_looks() {
        let gl = match GlContext::new(GlBackend::Any, 160, 120) {
            Ok(gl) => gl,
            Err(e) => panic!("{e} (cargo xtask setup installs the headless GL libraries)"),
        };
        let model = Arc::new(Model::from_xml_str(XML).expect("model"));
        let mut data = Data::new(&model).expect("data");
        data.kinematics().expect("kinematics");
        let mut r = Renderer::new(&gl, Arc::clone(&model), 160, 120, 100).expect("renderer");
        let camera = Camera {
            lookat_in_world_m: [0.0, 0.0, 0.5],
            distance_m: 3.0,
            azimuth_deg: 90.0,
            elevation_deg: -20.0,
        };
        let mut rgb = vec![0u8; 160 * 120 * 3];
        r.update(&mut data, &camera).expect("update");
        r.draw(&mut rgb).expect("draw");
        assert_eq!(red_pixels(&rgb, 160).0, 0, "group 3 is hidden by default");
        r.set_geom_group(3, true);
        r.update(&mut data, &camera).expect("update");
        r.draw(&mut rgb).expect("draw");
        let (n, bb) = red_pixels(&rgb, 160);
        assert!(n > 500, "the box covers {n} pixels");
        // Looked at from 3 m, the box is in the middle of the frame.
        assert!(
            bb[0] > 40 && bb[2] < 120 && bb[1] > 20 && bb[3] < 100,
            "{bb:?}"
        );
        // A ghost of a second state adds the box's geoms again.
        let mut ghost = Data::new(&model).expect("data");
        ghost.qpos_mut()[0] = 10.0;
        ghost.kinematics().expect("kinematics");
        let added = r.add_geoms(&mut ghost).expect("add");
        assert_eq!(added.len(), 1);
        assert!(r.draw(&mut [0u8; 3]).is_err(), "a buffer of the wrong size");
    }
}
