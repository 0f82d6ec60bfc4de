//! The trainer's build script: the shared rpath embedding (`build/rpath.rs`), and which test
//! data and system parts are present (`build/test_data.rs`), among them whether ffmpeg and
//! ffprobe are on PATH (`tracc_ffmpeg`): `propose-task` reads videos through them; its video
//! test is compiled as ignored, with the reason, where they are absent, so the suite counts it
//! as skipped instead of passing it silently (installing ffmpeg later: `touch
//! trainer/build.rs`), and whether a headless OpenGL is installed (`tracc_headless_gl`, the
//! render tests). Likewise `tracc_cuda`: the CUDA libtorch is installed (`cargo xtask setup --cuda`) and the
//! machine has an NVIDIA device node; without both, the CUDA training tests are compiled as
//! ignored with the reason.

#[path = "../build/rpath.rs"]
mod rpath;
#[path = "../build/test_data.rs"]
mod test_data;

fn main() {
    rpath::main();
    // Which test data is present: tests of absent data are compiled as ignored, with the reason.
    test_data::main();
    println!("cargo::rustc-check-cfg=cfg(tracc_cuda)");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let cuda_lib = std::env::var("LIBTORCH")
        .map(|l| {
            std::path::Path::new(&l)
                .join("lib")
                .join("libtorch_cuda.so")
        })
        .ok();
    // The lib folder (always there after set-up): a missing file would rerun this every build.
    if let Some(dir) = cuda_lib
        .as_ref()
        .and_then(|l| l.parent())
        .filter(|d| d.is_dir())
    {
        println!("cargo:rerun-if-changed={}", dir.display());
    }
    if cuda_lib.is_some_and(|l| l.is_file()) && std::path::Path::new("/dev/nvidiactl").exists() {
        println!("cargo:rustc-cfg=tracc_cuda");
    }
}
