// Shared build script of tracc's crates that produce executables (binaries, tests, benches):
// embed an rpath to each native library folder, so nothing needs LD_LIBRARY_PATH.
// - libmujoco: from the `mujoco` crate (`links = "mujoco"`) as DEP_MUJOCO_LIB_DIR;
// - libtorch: from torch-sys (`links = "tch"`) as DEP_TCH_LIBTORCH_LIB;
// - ONNX Runtime: ORT_LIB_LOCATION, set for every build in .cargo/config.toml.
// A DEP_* variable is visible only to direct dependents of the crate that exports it.
pub fn main() {
    println!("cargo:rerun-if-env-changed=ORT_LIB_LOCATION");
    for var in [
        "DEP_MUJOCO_LIB_DIR",
        "DEP_TCH_LIBTORCH_LIB",
        "ORT_LIB_LOCATION",
    ] {
        if let Ok(dir) = std::env::var(var) {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        }
    }
    // The CUDA libtorch (`cargo xtask setup --cuda`): nothing calls into libtorch_cuda by
    // symbol (its kernels register themselves when it loads), so the default --as-needed would
    // drop it and libtorch would see no GPU; keep it as a dependency of the executable.
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB")
        && std::path::Path::new(&dir)
            .join("libtorch_cuda.so")
            .is_file()
    {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-ltorch_cuda");
        println!("cargo:rustc-link-arg=-Wl,--as-needed");
    }
}
