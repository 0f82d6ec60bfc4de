#![no_main]
//! libFuzzer target `amass_npz` (see `tracc_fuzz::targets::amass_npz`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::amass_npz, data)
});
