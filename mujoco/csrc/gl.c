#include "gl.h"

#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "shim.h"

// EGL and OSMesa as far as this file uses them (no -dev headers needed at build time).
typedef void* EGLDisplay;
typedef void* EGLConfig;
typedef void* EGLContext;
typedef void* EGLSurface;
typedef int32_t EGLint;
typedef unsigned int EGLBoolean;
typedef unsigned int EGLenum;
#define EGL_NONE 0x3038
#define EGL_SURFACE_TYPE 0x3033
#define EGL_PBUFFER_BIT 0x0001
#define EGL_RED_SIZE 0x3024
#define EGL_GREEN_SIZE 0x3023
#define EGL_BLUE_SIZE 0x3022
#define EGL_ALPHA_SIZE 0x3021
#define EGL_DEPTH_SIZE 0x3025
#define EGL_STENCIL_SIZE 0x3026
#define EGL_RENDERABLE_TYPE 0x3040
#define EGL_OPENGL_BIT 0x0008
#define EGL_OPENGL_API 0x30A2
#define EGL_PLATFORM_SURFACELESS_MESA 0x31DD
#define EGL_PLATFORM_DEVICE_EXT 0x313F

typedef void* (*egl_get_proc_fn)(const char*);
typedef EGLDisplay (*egl_get_platform_display_fn)(EGLenum, void*, const EGLint*);
typedef EGLBoolean (*egl_query_devices_fn)(EGLint, void**, EGLint*);
typedef EGLBoolean (*egl_initialize_fn)(EGLDisplay, EGLint*, EGLint*);
typedef EGLBoolean (*egl_choose_config_fn)(EGLDisplay, const EGLint*, EGLConfig*, EGLint, EGLint*);
typedef EGLBoolean (*egl_bind_api_fn)(EGLenum);
typedef EGLContext (*egl_create_context_fn)(EGLDisplay, EGLConfig, EGLContext, const EGLint*);
typedef EGLBoolean (*egl_make_current_fn)(EGLDisplay, EGLSurface, EGLSurface, EGLContext);
typedef EGLBoolean (*egl_destroy_context_fn)(EGLDisplay, EGLContext);
typedef EGLBoolean (*egl_terminate_fn)(EGLDisplay);
typedef EGLint (*egl_get_error_fn)(void);

typedef void* OSMesaContext;
#define OSMESA_RGBA 0x1908
#define GL_UNSIGNED_BYTE_ 0x1401
typedef OSMesaContext (*osmesa_create_fn)(unsigned int, int, int, int, OSMesaContext);
typedef unsigned char (*osmesa_make_current_fn)(OSMesaContext, void*, unsigned int, int, int);
typedef void (*osmesa_destroy_fn)(OSMesaContext);

struct tracc_gl {
  int backend;  // 1 EGL, 2 OSMesa
  void* lib;
  // EGL
  EGLDisplay display;
  EGLContext context;
  egl_make_current_fn egl_make_current;
  egl_destroy_context_fn egl_destroy_context;
  egl_terminate_fn egl_terminate;
  // OSMesa
  OSMesaContext osmesa;
  void* buffer;
  int width, height;
  osmesa_make_current_fn osmesa_make_current;
  osmesa_destroy_fn osmesa_destroy;
};

static void set_err(char* err, int err_sz, const char* fmt, const char* a, long b) {
  if (err && err_sz > 0) snprintf(err, (size_t)err_sz, fmt, a, b);
}

static int open_egl(tracc_gl* gl, char* err, int err_sz) {
  const char* names[] = {"libEGL.so.1", "libEGL.so"};
  for (int i = 0; i < 2 && !gl->lib; i++) gl->lib = dlopen(names[i], RTLD_NOW | RTLD_GLOBAL);
  if (!gl->lib) {
    set_err(err, err_sz, "EGL: cannot open libEGL.so.1 (%s); install libegl1 libegl-mesa0 libgl1-mesa-dri%.0ld",
            dlerror(), 0);
    return 1;
  }
  egl_get_proc_fn get_proc = (egl_get_proc_fn)dlsym(gl->lib, "eglGetProcAddress");
  egl_initialize_fn initialize = (egl_initialize_fn)dlsym(gl->lib, "eglInitialize");
  egl_choose_config_fn choose = (egl_choose_config_fn)dlsym(gl->lib, "eglChooseConfig");
  egl_bind_api_fn bind_api = (egl_bind_api_fn)dlsym(gl->lib, "eglBindAPI");
  egl_create_context_fn create = (egl_create_context_fn)dlsym(gl->lib, "eglCreateContext");
  egl_get_error_fn get_error = (egl_get_error_fn)dlsym(gl->lib, "eglGetError");
  gl->egl_make_current = (egl_make_current_fn)dlsym(gl->lib, "eglMakeCurrent");
  gl->egl_destroy_context = (egl_destroy_context_fn)dlsym(gl->lib, "eglDestroyContext");
  gl->egl_terminate = (egl_terminate_fn)dlsym(gl->lib, "eglTerminate");
  if (!get_proc || !initialize || !choose || !bind_api || !create || !get_error ||
      !gl->egl_make_current || !gl->egl_destroy_context || !gl->egl_terminate) {
    set_err(err, err_sz, "EGL: libEGL.so.1 lacks a core EGL 1.4 entry point%s%.0ld", "", 0);
    return 1;
  }
  egl_get_platform_display_fn get_display =
      (egl_get_platform_display_fn)get_proc("eglGetPlatformDisplayEXT");
  if (!get_display) {
    set_err(err, err_sz, "EGL: no eglGetPlatformDisplayEXT (EGL_EXT_platform_base)%s%.0ld", "", 0);
    return 1;
  }
  // A GPU's device platform first (EGL_EXT_platform_device), else Mesa's surfaceless platform
  // (llvmpipe on the CPU).
  EGLint major = 0, minor = 0;
  egl_query_devices_fn query_devices = (egl_query_devices_fn)get_proc("eglQueryDevicesEXT");
  const char* forced = getenv("TRACC_EGL_PLATFORM");
  int surfaceless_only = forced && strcmp(forced, "surfaceless") == 0;
  if (query_devices && !surfaceless_only) {
    void* devices[8];
    EGLint n = 0;
    if (query_devices(8, devices, &n) && n > 0) {
      for (EGLint i = 0; i < n && !gl->display; i++) {
        EGLDisplay d = get_display(EGL_PLATFORM_DEVICE_EXT, devices[i], NULL);
        if (d && initialize(d, &major, &minor)) gl->display = d;
      }
    }
  }
  if (!gl->display) {
    EGLDisplay d = get_display(EGL_PLATFORM_SURFACELESS_MESA, NULL, NULL);
    if (d && initialize(d, &major, &minor)) gl->display = d;
  }
  if (!gl->display) {
    set_err(err, err_sz, "EGL: no display on the device or the surfaceless platform (%s, EGL error 0x%lx); install libegl-mesa0 libgl1-mesa-dri",
            "eglInitialize failed", (long)get_error());
    return 1;
  }
  const EGLint attribs[] = {EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_RED_SIZE, 8, EGL_GREEN_SIZE, 8,
                            EGL_BLUE_SIZE, 8, EGL_ALPHA_SIZE, 8, EGL_DEPTH_SIZE, 24,
                            EGL_STENCIL_SIZE, 8, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
  EGLConfig config = NULL;
  EGLint count = 0;
  if (!choose(gl->display, attribs, &config, 1, &count) || count < 1) {
    set_err(err, err_sz, "EGL: no RGBA8 / depth 24 / stencil 8 desktop-OpenGL config%s (EGL error 0x%lx)", "",
            (long)get_error());
    return 1;
  }
  if (!bind_api(EGL_OPENGL_API)) {
    set_err(err, err_sz, "EGL: desktop OpenGL is not available%s (EGL error 0x%lx)", "", (long)get_error());
    return 1;
  }
  gl->context = create(gl->display, config, NULL, NULL);
  if (!gl->context) {
    set_err(err, err_sz, "EGL: eglCreateContext failed%s (EGL error 0x%lx)", "", (long)get_error());
    return 1;
  }
  if (!gl->egl_make_current(gl->display, NULL, NULL, gl->context)) {
    set_err(err, err_sz, "EGL: the context cannot be made current without a surface%s (EGL error 0x%lx)", "",
            (long)get_error());
    return 1;
  }
  return 0;
}

static int open_osmesa(tracc_gl* gl, int width, int height, char* err, int err_sz) {
  const char* names[] = {"libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"};
  for (int i = 0; i < 3 && !gl->lib; i++) gl->lib = dlopen(names[i], RTLD_NOW | RTLD_GLOBAL);
  if (!gl->lib) {
    set_err(err, err_sz, "OSMesa: cannot open libOSMesa.so.8 (%s); install libosmesa6%.0ld", dlerror(), 0);
    return 1;
  }
  osmesa_create_fn create = (osmesa_create_fn)dlsym(gl->lib, "OSMesaCreateContextExt");
  gl->osmesa_make_current = (osmesa_make_current_fn)dlsym(gl->lib, "OSMesaMakeCurrent");
  gl->osmesa_destroy = (osmesa_destroy_fn)dlsym(gl->lib, "OSMesaDestroyContext");
  if (!create || !gl->osmesa_make_current || !gl->osmesa_destroy) {
    set_err(err, err_sz, "OSMesa: libOSMesa lacks OSMesaCreateContextExt%s%.0ld", "", 0);
    return 1;
  }
  gl->osmesa = create(OSMESA_RGBA, 24, 8, 0, NULL);
  if (!gl->osmesa) {
    set_err(err, err_sz, "OSMesa: OSMesaCreateContextExt failed%s%.0ld", "", 0);
    return 1;
  }
  // The window-system buffer is unused (MuJoCo draws into its own offscreen framebuffer), but
  // OSMesa needs one to make the context current.
  gl->width = width > 0 ? width : 1;
  gl->height = height > 0 ? height : 1;
  gl->buffer = calloc((size_t)gl->width * (size_t)gl->height, 4);
  if (!gl->buffer) {
    set_err(err, err_sz, "OSMesa: cannot allocate the %s buffer (%ld bytes)", "window",
            (long)gl->width * gl->height * 4);
    return 1;
  }
  if (!gl->osmesa_make_current(gl->osmesa, gl->buffer, GL_UNSIGNED_BYTE_, gl->width, gl->height)) {
    set_err(err, err_sz, "OSMesa: OSMesaMakeCurrent failed%s%.0ld", "", 0);
    return 1;
  }
  return 0;
}

void tracc_gl_close(tracc_gl* gl) {
  if (!gl) return;
  if (gl->backend == 1 && gl->display) {
    if (gl->egl_make_current) gl->egl_make_current(gl->display, NULL, NULL, NULL);
    if (gl->context && gl->egl_destroy_context) gl->egl_destroy_context(gl->display, gl->context);
    // The display is left initialised: EGL displays are per process and shared.
  }
  if (gl->backend == 2 && gl->osmesa && gl->osmesa_destroy) gl->osmesa_destroy(gl->osmesa);
  free(gl->buffer);
  // The library stays loaded: MuJoCo's loader keeps the GL entry points it resolved.
  free(gl);
}

int tracc_gl_open(int which, int width, int height, tracc_gl** out, char* err, int err_sz) {
  *out = NULL;
  if (err && err_sz > 0) err[0] = '\0';
  char egl_err[512] = "";
  if (which == 0 || which == 1) {
    tracc_gl* gl = calloc(1, sizeof(tracc_gl));
    if (!gl) return 1;
    gl->backend = 1;
    if (open_egl(gl, egl_err, (int)sizeof egl_err) == 0) {
      *out = gl;
      return 0;
    }
    gl->display = NULL;  // nothing to release beyond the struct on failure
    tracc_gl_close(gl);
    if (which == 1) {
      set_err(err, err_sz, "%s%.0ld", egl_err, 0);
      return 1;
    }
  }
  tracc_gl* gl = calloc(1, sizeof(tracc_gl));
  if (!gl) return 1;
  gl->backend = 2;
  char os_err[512] = "";
  if (open_osmesa(gl, width, height, os_err, (int)sizeof os_err) == 0) {
    *out = gl;
    return 0;
  }
  tracc_gl_close(gl);
  if (which == 2) {
    set_err(err, err_sz, "%s%.0ld", os_err, 0);
  } else if (err && err_sz > 0) {
    snprintf(err, (size_t)err_sz, "%s; %s", egl_err, os_err);
  }
  return 1;
}

int tracc_gl_make_current(tracc_gl* gl) {
  if (gl->backend == 1) return gl->egl_make_current(gl->display, NULL, NULL, gl->context) ? 0 : 1;
  return gl->osmesa_make_current(gl->osmesa, gl->buffer, GL_UNSIGNED_BYTE_, gl->width, gl->height)
             ? 0
             : 1;
}

const char* tracc_gl_backend(const tracc_gl* gl) { return gl->backend == 1 ? "egl" : "osmesa"; }

typedef const unsigned char* (*gl_get_string_fn)(unsigned int);
static const char* gl_string(unsigned int name) {
  gl_get_string_fn f = (gl_get_string_fn)dlsym(RTLD_DEFAULT, "glGetString");
  if (!f) {
    egl_get_proc_fn get_proc = (egl_get_proc_fn)dlsym(RTLD_DEFAULT, "eglGetProcAddress");
    if (get_proc) f = (gl_get_string_fn)get_proc("glGetString");
  }
  if (!f) {
    egl_get_proc_fn get_proc = (egl_get_proc_fn)dlsym(RTLD_DEFAULT, "OSMesaGetProcAddress");
    if (get_proc) f = (gl_get_string_fn)get_proc("glGetString");
  }
  const unsigned char* s = f ? f(name) : NULL;
  return s ? (const char*)s : "";
}
const char* tracc_gl_renderer(void) { return gl_string(0x1F01); }
const char* tracc_gl_version(void) { return gl_string(0x1F02); }
