#![no_main]
//! libFuzzer target `tick_log` (see `tracc_fuzz::targets::tick_log`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::tick_log, data)
});
