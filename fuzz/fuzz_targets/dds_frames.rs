#![no_main]
//! libFuzzer target `dds_frames` (see `tracc_fuzz::targets::dds_frames`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::dds_frames, data)
});
