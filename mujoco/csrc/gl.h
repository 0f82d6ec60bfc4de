// A headless OpenGL context for MuJoCo's renderer, without a display or a GPU.
//
// EGL (surfaceless Mesa: Debian's libegl1 + libegl-mesa0 + libgl1-mesa-dri, drawn by the
// llvmpipe software rasteriser on a machine without a GPU) or OSMesa (libosmesa6). The
// libraries are opened at run time with dlopen(RTLD_GLOBAL), so nothing links them at build
// time and MuJoCo's own GL loader (glad) finds eglGetProcAddress / OSMesaGetProcAddress in the
// process. A context is current on the thread that made it.
#ifndef TRACC_MUJOCO_GL_H_
#define TRACC_MUJOCO_GL_H_

#include <mujoco/mujoco.h>

typedef struct tracc_gl tracc_gl;

// Which backend: 0 any (EGL, then OSMesa), 1 EGL, 2 OSMesa.
// Returns 0 and *out on success; otherwise 1 with a message in err (NUL-terminated).
int tracc_gl_open(int which, int width, int height, tracc_gl** out, char* err, int err_sz);
// Make the context current on the calling thread: 0 ok, 1 failed.
int tracc_gl_make_current(tracc_gl* gl);
// "egl" or "osmesa".
const char* tracc_gl_backend(const tracc_gl* gl);
// The GL_RENDERER and GL_VERSION strings of the current context ("" if unknown).
const char* tracc_gl_renderer(void);
const char* tracc_gl_version(void);
void tracc_gl_close(tracc_gl* gl);

// Guarded MuJoCo rendering calls (0 ok, 1 a MuJoCo fatal error: see tracc_last_error).
int tracc_make_render_context(const mjModel* m, mjrContext* con, int fontscale);
// mjv_updateScene + mjr_render + mjr_readPixels into rgb (3*w*h bytes, bottom row first).
// text (NULL: none) is drawn in the top-left corner with MuJoCo's own font.
int tracc_render_scene(mjrRect viewport, mjvScene* scn, const mjrContext* con,
                       const char* text, unsigned char* rgb);
int tracc_update_scene(const mjModel* m, mjData* d, const mjvOption* opt, mjvCamera* cam,
                       int catmask, mjvScene* scn);
int tracc_add_geoms(const mjModel* m, mjData* d, const mjvOption* opt, int catmask,
                    mjvScene* scn);
int tracc_kinematics(const mjModel* m, mjData* d);

#endif  // TRACC_MUJOCO_GL_H_
