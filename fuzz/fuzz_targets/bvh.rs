#![no_main]
//! libFuzzer target `bvh` (see `tracc_fuzz::targets::bvh`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::bvh, data)
});
