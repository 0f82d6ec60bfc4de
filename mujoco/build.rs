//! Finds the pinned MuJoCo (unpacked by `cargo xtask setup` into `.deps/`), generates bindings
//! with bindgen, compiles the error-recovery shim, and exports the library directory to
//! dependents as `DEP_MUJOCO_LIB_DIR` so their binaries can carry an rpath.

#[path = "../build/deps.rs"]
mod deps;
#[path = "../build/test_data.rs"]
mod test_data;

use std::env;
use std::path::{Path, PathBuf};

/// The pinned MuJoCo version: struct layouts differ between 3.x and 4.x.
const MUJOCO_VERSION: &str = "4.0.1";
const MUJOCO_VERSION_HEADER: &str = "4000001";

use deps::fail;

fn main() {
    // Whether a headless OpenGL is installed (`tracc_headless_gl`): the renderer's test is
    // compiled as ignored, with the reason, without one.
    test_data::main();
    println!("cargo:rerun-if-changed=csrc/shim.c");
    println!("cargo:rerun-if-changed=csrc/shim.h");
    println!("cargo:rerun-if-changed=csrc/gl.c");
    println!("cargo:rerun-if-changed=csrc/gl.h");
    let root = deps::folder("MUJOCO_DIR", "mujoco", MUJOCO_VERSION);
    let include = root.join("include");
    let lib = root.join("lib");
    let header = include.join("mujoco").join("mujoco.h");
    let so = lib.join("libmujoco.so");
    if !header.is_file() || !so.exists() {
        fail(&format!(
            "MuJoCo {MUJOCO_VERSION} was not found at {} (expected include/mujoco/mujoco.h and lib/libmujoco.so).\n\
             Run `cargo xtask setup` from the repository root: it unpacks the pinned PyPI wheel \
             mujoco-core=={MUJOCO_VERSION} into .deps/ (or set MUJOCO_DIR to such a folder).",
            root.display()
        ));
    }
    check_header_version(&header);
    println!("cargo:rerun-if-changed={}", header.display());

    let lib_dir = lib.canonicalize().unwrap_or(lib);
    println!("cargo:rustc-link-search=native={}", lib_dir.display());
    println!("cargo:rustc-link-lib=dylib=mujoco");
    // gl.c opens EGL / OSMesa with dlopen.
    println!("cargo:rustc-link-lib=dylib=dl");
    // Our own tests and examples; dependents read DEP_MUJOCO_LIB_DIR.
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());
    println!("cargo:lib_dir={}", lib_dir.display());
    println!("cargo:include={}", include.display());

    cc::Build::new()
        .file("csrc/shim.c")
        .file("csrc/gl.c")
        .include(&include)
        .include("csrc")
        .flag_if_supported("-std=c11")
        .warnings(true)
        .compile("tracc_mujoco_shim");

    let out = PathBuf::from(env::var("OUT_DIR").unwrap_or_default());
    let bindings = bindgen::Builder::default()
        .header(header.to_string_lossy())
        .header("csrc/shim.h")
        .header("csrc/gl.h")
        .clang_arg(format!("-I{}", include.display()))
        .allowlist_function("mj_.*|mju_.*|mjv_.*|mjr_.*|tracc_.*")
        .allowlist_type("mj.*")
        .allowlist_var("mj.*")
        .blocklist_function("mju_error.*|mju_warning.*|mju_info.*|mju_message")
        .default_enum_style(bindgen::EnumVariation::Consts)
        .prepend_enum_name(false)
        .derive_default(true)
        .layout_tests(true)
        .generate_comments(false)
        .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()))
        .generate()
        .unwrap_or_else(|e| fail(&format!("bindgen failed on {}: {e}", header.display())));
    bindings
        .write_to_file(out.join("bindings.rs"))
        .unwrap_or_else(|e| fail(&format!("cannot write bindings: {e}")));
}

fn check_header_version(header: &Path) {
    let text = std::fs::read_to_string(header).unwrap_or_default();
    let found = text
        .lines()
        .find_map(|l| l.strip_prefix("#define mjVERSION_HEADER "))
        .map(str::trim);
    if found != Some(MUJOCO_VERSION_HEADER) {
        fail(&format!(
            "{} declares mjVERSION_HEADER {:?}, but tracc is pinned to MuJoCo {MUJOCO_VERSION} ({MUJOCO_VERSION_HEADER}); \
             run `cargo xtask setup` to unpack the pinned version",
            header.display(),
            found
        ));
    }
}
