//! The end-to-end tests' build script: the shared rpath embedding (`build/rpath.rs`), and which
//! test data is present (`build/test_data.rs`), so tests of absent data are compiled as
//! ignored, with the reason, and counted as skipped.

#[path = "../build/rpath.rs"]
mod rpath;
#[path = "../build/test_data.rs"]
mod test_data;

fn main() {
    rpath::main();
    test_data::main();
}
