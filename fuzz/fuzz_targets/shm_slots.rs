#![no_main]
//! libFuzzer target `shm_slots` (see `tracc_fuzz::targets::shm_slots`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::shm_slots, data)
});
