//! The end-to-end tests' build script: the shared rpath embedding (`build/rpath.rs`), which
//! test data is present (`build/test_data.rs`), so tests of absent data are compiled as
//! ignored, with the reason, and counted as skipped, and whether Chromium and ChromeDriver run
//! (`tracc_chromium`, for the HTML player's browser test).

#[path = "../build/rpath.rs"]
mod rpath;
#[path = "../build/test_data.rs"]
mod test_data;

fn main() {
    rpath::main();
    test_data::main();
    // The HTML player's browser test needs Debian's Chromium and its driver (`cargo xtask
    // setup` installs them); without both it is compiled as ignored, with the reason.
    println!("cargo::rustc-check-cfg=cfg(tracc_chromium)");
    // (Only files that exist: a missing one would rerun this every build; installing them
    // later: `touch tests/build.rs`.)
    for program in ["/usr/bin/chromium", "/usr/bin/chromedriver"] {
        if std::path::Path::new(program).exists() {
            println!("cargo:rerun-if-changed={program}");
        }
    }
    if test_data::runs("/usr/bin/chromium", "--version")
        && test_data::runs("/usr/bin/chromedriver", "--version")
    {
        println!("cargo:rustc-cfg=tracc_chromium");
    }
}
