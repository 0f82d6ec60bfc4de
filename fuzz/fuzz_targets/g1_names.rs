#![no_main]
//! libFuzzer target `g1_names` (see `tracc_fuzz::targets::g1_names`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::g1_names, data)
});
