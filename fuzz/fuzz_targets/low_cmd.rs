#![no_main]
//! libFuzzer target `low_cmd` (see `tracc_fuzz::targets::low_cmd`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::low_cmd, data)
});
