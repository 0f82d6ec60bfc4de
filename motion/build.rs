//! The motion crate's build script: which test data is present (`build/test_data.rs`), so
//! tests of absent data are compiled as ignored, with the reason, and counted as skipped.

#[path = "../build/test_data.rs"]
mod test_data;

fn main() {
    test_data::main();
}
