//! The runtime's build script: the shared rpath embedding (`build/rpath.rs`) and which test
//! data and system parts are present (`build/test_data.rs`: `tracc_headless_gl` for the tests
//! that draw logs offscreen), so those tests are compiled as ignored, with the reason, where
//! they cannot run.

#[path = "../build/rpath.rs"]
mod rpath;
#[path = "../build/test_data.rs"]
mod test_data;

fn main() {
    rpath::main();
    test_data::main();
}
