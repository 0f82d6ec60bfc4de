#![no_main]
//! libFuzzer target `gvhmr_pt` (see `tracc_fuzz::targets::gvhmr_pt`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::gvhmr_pt, data)
});
