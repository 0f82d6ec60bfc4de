//! The render crate's build script: the shared rpath embedding (`build/rpath.rs`) for its
//! tests, and three.js for the HTML player.
//!
//! three.js (`three@0.170.0` from the npm registry) is extracted by `cargo xtask setup` into
//! `.deps/three-0.170.0/`; its path and its licence's are exported to the crate as
//! `TRACC_THREE_JS` and `TRACC_THREE_LICENSE`, so the player can inline them
//! (`include_str!(env!("TRACC_THREE_JS"))`). `TRACC_THREE_DIR` overrides the folder.

#[path = "../build/deps.rs"]
mod deps;
#[path = "../build/rpath.rs"]
mod rpath;
#[path = "../build/test_data.rs"]
mod test_data;

use deps::fail;

/// The pinned three.js version (`xtask/src/main.rs` installs it).
const THREE_VERSION: &str = "0.170.0";

fn main() {
    rpath::main();
    // `tracc_headless_gl`: the frame tests are compiled as ignored, with the reason, without
    // a headless OpenGL.
    test_data::main();
    three_js();
}

fn three_js() {
    let dir = deps::folder("TRACC_THREE_DIR", "three", THREE_VERSION);
    let js = dir.join("three.module.min.js");
    let license = dir.join("LICENSE");
    if !js.is_file() || !license.is_file() {
        fail(&format!(
            "three.js {THREE_VERSION} was not found at {} (expected three.module.min.js and LICENSE).\n\
             Run `cargo xtask setup` from the repository root: it downloads the pinned npm tarball \
             three@{THREE_VERSION}, verifies it and extracts those two files into .deps/ \
             (or set TRACC_THREE_DIR to such a folder).",
            dir.display()
        ));
    }
    let js = js.canonicalize().unwrap_or(js);
    let license = license.canonicalize().unwrap_or(license);
    println!("cargo:rerun-if-changed={}", js.display());
    println!("cargo:rerun-if-changed={}", license.display());
    println!("cargo:rustc-env=TRACC_THREE_JS={}", js.display());
    println!("cargo:rustc-env=TRACC_THREE_LICENSE={}", license.display());
}
