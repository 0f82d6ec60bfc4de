#include "shim.h"
#include "gl.h"

#include <setjmp.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static _Thread_local jmp_buf* tracc_recovery = NULL;
static _Thread_local char tracc_error_msg[1024];
static _Thread_local char tracc_warning_msg[1024];
static atomic_ullong tracc_warnings = 0;
static atomic_int tracc_installed = 0;

// Copy at most 1023 characters and NUL-terminate (dst holds 1024).
static void tracc_copy(char* dst, const char* src) {
  size_t n = 0;
  if (src) {
    while (n < 1023 && src[n] != '\0') {
      dst[n] = src[n];
      n++;
    }
  }
  dst[n] = '\0';
}

static void tracc_log_handler(const mjLogMessage* msg) {
  if (msg->level == mjLOG_ERROR) {
    tracc_copy(tracc_error_msg, msg->subject);
    if (tracc_recovery) {
      jmp_buf* target = tracc_recovery;
      tracc_recovery = NULL;
      longjmp(*target, 1);
    }
    // No recovery point: a MuJoCo call that tracc did not guard. Never return into MuJoCo.
    fprintf(stderr, "MuJoCo fatal error outside a guarded call: %s\n", msg->subject);
    abort();
  }
  if (msg->level == mjLOG_WARNING) {
    tracc_copy(tracc_warning_msg, msg->subject);
    atomic_fetch_add(&tracc_warnings, 1);
  }
}

void tracc_install_log_handler(void) {
  int expected = 0;
  if (atomic_compare_exchange_strong(&tracc_installed, &expected, 1)) {
    mju_setLogHandler(tracc_log_handler);
  }
}

const char* tracc_last_error(void) { return tracc_error_msg; }
const char* tracc_last_warning(void) { return tracc_warning_msg; }
unsigned long long tracc_warning_count(void) { return atomic_load(&tracc_warnings); }

// One guarded call: set the recovery point, run CALL, clear it.
#define TRACC_GUARD(CALL)              \
  do {                                 \
    jmp_buf env;                       \
    tracc_error_msg[0] = '\0';         \
    if (setjmp(env) != 0) {            \
      return 1;                        \
    }                                  \
    tracc_recovery = &env;             \
    CALL;                              \
    tracc_recovery = NULL;             \
    return 0;                          \
  } while (0)

int tracc_step(const mjModel* m, mjData* d) { TRACC_GUARD(mj_step(m, d)); }

int tracc_step_n(const mjModel* m, mjData* d, int n) {
  TRACC_GUARD(for (int i = 0; i < n; i++) mj_step(m, d));
}

int tracc_forward(const mjModel* m, mjData* d) { TRACC_GUARD(mj_forward(m, d)); }

int tracc_reset_data(const mjModel* m, mjData* d) { TRACC_GUARD(mj_resetData(m, d)); }

int tracc_reset_data_keyframe(const mjModel* m, mjData* d, int key) {
  TRACC_GUARD(mj_resetDataKeyframe(m, d, key));
}

int tracc_make_data(const mjModel* m, mjData** out) { TRACC_GUARD(*out = mj_makeData(m)); }

int tracc_get_state(const mjModel* m, const mjData* d, mjtNum* state, int sig) {
  TRACC_GUARD(mj_getState(m, d, state, sig));
}

int tracc_set_state(const mjModel* m, mjData* d, const mjtNum* state, int sig) {
  TRACC_GUARD(mj_setState(m, d, state, sig));
}

int tracc_jac_body(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr, int body) {
  TRACC_GUARD(mj_jacBody(m, d, jacp, jacr, body));
}

int tracc_jac_site(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr, int site) {
  TRACC_GUARD(mj_jacSite(m, d, jacp, jacr, site));
}

int tracc_contact_force(const mjModel* m, const mjData* d, int id, mjtNum result[6]) {
  TRACC_GUARD(mj_contactForce(m, d, id, result));
}

int tracc_load_xml(const char* filename, const mjVFS* vfs, char* error, int error_sz,
                   mjModel** out) {
  *out = NULL;
  TRACC_GUARD(*out = mj_loadXML(filename, vfs, error, error_sz));
}

int tracc_raise_error_for_test(const char* msg) { TRACC_GUARD(mju_error("%s", msg)); }

// Rendering (a GL context must be current on this thread: gl.h).
int tracc_make_render_context(const mjModel* m, mjrContext* con, int fontscale) {
  TRACC_GUARD(mjr_makeContext(m, con, fontscale); mjr_setBuffer(mjFB_OFFSCREEN, con));
}

int tracc_update_scene(const mjModel* m, mjData* d, const mjvOption* opt, mjvCamera* cam,
                       int catmask, mjvScene* scn) {
  TRACC_GUARD(mjv_updateScene(m, d, opt, NULL, cam, catmask, scn));
}

int tracc_add_geoms(const mjModel* m, mjData* d, const mjvOption* opt, int catmask,
                    mjvScene* scn) {
  TRACC_GUARD(mjv_addGeoms(m, d, opt, NULL, catmask, scn));
}

int tracc_kinematics(const mjModel* m, mjData* d) { TRACC_GUARD(mj_kinematics(m, d)); }

int tracc_render_scene(mjrRect viewport, mjvScene* scn, const mjrContext* con,
                       const char* text, unsigned char* rgb) {
  TRACC_GUARD(mjr_render(viewport, scn, con);
              if (text) mjr_overlay(mjFONT_NORMAL, mjGRID_TOPLEFT, viewport, text, NULL, con);
              mjr_readPixels(rgb, NULL, viewport, con));
}
