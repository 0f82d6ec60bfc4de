//! The trainer's build script: the shared rpath embedding (`build/rpath.rs`), and whether
//! ffmpeg and ffprobe are on PATH. `propose-task` reads videos through them; its video test is
//! compiled as ignored, with the reason, where they are absent, so the suite counts it as
//! skipped instead of passing it silently. (Installing ffmpeg later: `touch trainer/build.rs`.)

#[path = "../build/rpath.rs"]
mod rpath;

fn main() {
    rpath::main();
    println!("cargo::rustc-check-cfg=cfg(tracc_ffmpeg)");
    println!("cargo:rerun-if-env-changed=PATH");
    let runs = |program: &str| {
        std::process::Command::new(program)
            .arg("-version")
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if runs("ffmpeg") && runs("ffprobe") {
        println!("cargo:rustc-cfg=tracc_ffmpeg");
    }
}
