#![no_main]
//! libFuzzer target `checkpoint` (see `tracc_fuzz::targets::checkpoint`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::checkpoint, data)
});
