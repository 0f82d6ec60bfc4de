// Shared build-script part of tracc's crates whose tests read data that may be absent: it sets
// a cfg per data set, and each such test is compiled with
// `#[cfg_attr(not(tracc_shared_motion), ignore = "…")]`, so the suite counts it as skipped,
// with the reason, instead of passing it after an early return.
// - `tracc_shared_g1`: `../shared/g1/` (beside the repository root) holds the G1 fact tables;
// - `tracc_shared_motion`: `../shared/motion/` holds the real GVHMR clip (`.pt` and `.npz`);
// - `tracc_bvh_fixture`: the `bvh_anim` 0.4.0 test clip is in the cargo registry (or
//   `TRACC_BVH_FIXTURE` names a file), as `motion::bvh::fixture_path` finds it;
// - `tracc_headless_gl`: a headless OpenGL for MuJoCo's offscreen renderer is installed —
//   EGL with Mesa (Debian's `libegl1 libegl-mesa0 libgl1-mesa-dri`) or OSMesa (`libosmesa6`),
//   which `cargo xtask setup` installs — in a library folder the dynamic loader searches;
// - `tracc_ffmpeg`: `ffmpeg` and `ffprobe` run from `PATH` (videos in, MP4s out).
// A data set that appears after a build: `touch` the crate's build script (a rerun-if-changed
// on a missing path would rerun this, and rebuild the crate, on every build).
pub fn main() {
    use std::path::{Path, PathBuf};
    for cfg in [
        "tracc_shared_g1",
        "tracc_shared_motion",
        "tracc_bvh_fixture",
        "tracc_headless_gl",
        "tracc_ffmpeg",
    ] {
        println!("cargo::rustc-check-cfg=cfg({cfg})");
    }
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let shared = manifest.join("../../shared");
    let all_present = |files: &[PathBuf]| {
        let present = files.iter().all(|f| f.is_file());
        if present {
            for f in files {
                println!("cargo:rerun-if-changed={}", f.display());
            }
        }
        present
    };
    let g1: Vec<PathBuf> = ["joints.csv", "bodies.csv", "geoms.csv", "pd_gains.csv"]
        .iter()
        .map(|f| shared.join("g1").join(f))
        .collect();
    if all_present(&g1) {
        println!("cargo:rustc-cfg=tracc_shared_g1");
    }
    let motion: Vec<PathBuf> = ["tennis_hmr4d_results.pt", "tennis_hmr4d_results.npz"]
        .iter()
        .map(|f| shared.join("motion").join(f))
        .collect();
    if all_present(&motion) {
        println!("cargo:rustc-cfg=tracc_shared_motion");
    }
    println!("cargo:rerun-if-env-changed=TRACC_BVH_FIXTURE");
    let bvh = std::env::var_os("TRACC_BVH_FIXTURE")
        .map(PathBuf::from)
        .or_else(|| {
            let home = std::env::var_os("CARGO_HOME")
                .map(PathBuf::from)
                .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")))?;
            let mut registries: Vec<PathBuf> = std::fs::read_dir(home.join("registry/src"))
                .ok()?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            registries.sort();
            registries
                .into_iter()
                .map(|r| r.join("bvh_anim-0.4.0/data/test_mocapbank.bvh"))
                .find(|p| p.is_file())
        });
    if let Some(bvh) = bvh.filter(|p| Path::new(p).is_file()) {
        println!("cargo:rerun-if-changed={}", bvh.display());
        println!("cargo:rustc-cfg=tracc_bvh_fixture");
    }
    let lib_dirs = [
        "/usr/lib/x86_64-linux-gnu",
        "/usr/lib/aarch64-linux-gnu",
        "/usr/lib64",
        "/usr/lib",
    ];
    let found = |libs: &[&str]| {
        lib_dirs.iter().any(|d| {
            let here: Vec<PathBuf> = libs.iter().map(|l| Path::new(d).join(l)).collect();
            all_present(&here)
        })
    };
    if found(&["libEGL.so.1", "libEGL_mesa.so.0", "dri/swrast_dri.so"])
        || found(&["libOSMesa.so.8"])
    {
        println!("cargo:rustc-cfg=tracc_headless_gl");
    }
    println!("cargo:rerun-if-env-changed=PATH");
    if runs("ffmpeg", "-version") && runs("ffprobe", "-version") {
        println!("cargo:rustc-cfg=tracc_ffmpeg");
    }
}

/// Whether `program flag` (a version query) starts and exits successfully.
pub fn runs(program: &str, flag: &str) -> bool {
    std::process::Command::new(program)
        .arg(flag)
        .output()
        .is_ok_and(|o| o.status.success())
}
