#![no_main]
//! libFuzzer target `g1_csv` (see `tracc_fuzz::targets::g1_csv`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::g1_csv, data)
});
