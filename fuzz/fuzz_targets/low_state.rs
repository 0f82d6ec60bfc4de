#![no_main]
//! libFuzzer target `low_state` (see `tracc_fuzz::targets::low_state`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::low_state, data)
});
