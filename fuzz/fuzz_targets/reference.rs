#![no_main]
//! libFuzzer target `reference` (see `tracc_fuzz::targets::reference`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::reference, data)
});
