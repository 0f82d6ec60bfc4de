// Error recovery for MuJoCo calls made from Rust.
//
// MuJoCo reports fatal errors through its log handler and assumes the handler never returns
// (its default calls exit()). Each tracc_* wrapper below sets a thread-local recovery point with
// setjmp before calling into MuJoCo; tracc's log handler copies the message and longjmps back
// to it, so the wrapper returns an error code instead of the process exiting. The jump only
// crosses C frames (the wrapper and MuJoCo's own), never Rust frames.
#ifndef TRACC_MUJOCO_SHIM_H_
#define TRACC_MUJOCO_SHIM_H_

#include <mujoco/mujoco.h>

// Install the log handler (idempotent). Warnings are counted and the last one kept per thread.
void tracc_install_log_handler(void);

// The message of the last fatal error caught on this thread ("" if none).
const char* tracc_last_error(void);
// The last warning seen on this thread ("" if none) and the process-wide warning count.
const char* tracc_last_warning(void);
unsigned long long tracc_warning_count(void);

// Guarded calls: return 0 on success, 1 if MuJoCo raised a fatal error (see tracc_last_error).
int tracc_step(const mjModel* m, mjData* d);
int tracc_step_n(const mjModel* m, mjData* d, int n);
int tracc_forward(const mjModel* m, mjData* d);
int tracc_reset_data(const mjModel* m, mjData* d);
int tracc_reset_data_keyframe(const mjModel* m, mjData* d, int key);
int tracc_make_data(const mjModel* m, mjData** out);
int tracc_get_state(const mjModel* m, const mjData* d, mjtNum* state, int sig);
int tracc_set_state(const mjModel* m, mjData* d, const mjtNum* state, int sig);
int tracc_jac_body(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr, int body);
int tracc_jac_site(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr, int site);
int tracc_contact_force(const mjModel* m, const mjData* d, int id, mjtNum result[6]);
// mj_loadXML under a recovery point: compile errors come back in `error` with *out NULL and
// return 0 (MuJoCo's own path); a fatal error raised while loading (e.g. an allocation that
// fails) returns 1 instead of aborting the process (what it had allocated is leaked).
int tracc_load_xml(const char* filename, const mjVFS* vfs, char* error, int error_sz,
                   mjModel** out);
// Raise a MuJoCo fatal error inside a guarded call (used by tests of the recovery path).
int tracc_raise_error_for_test(const char* msg);

#endif  // TRACC_MUJOCO_SHIM_H_
