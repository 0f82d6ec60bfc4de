#![no_main]
//! libFuzzer target `task_spec` (see `tracc_fuzz::targets::task_spec`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::task_spec, data)
});
