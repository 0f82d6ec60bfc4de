// Binaries and tests of this crate find libmujoco through an rpath (no LD_LIBRARY_PATH).
fn main() {
    if let Ok(dir) = std::env::var("DEP_MUJOCO_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
