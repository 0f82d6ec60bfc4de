#![no_main]
//! libFuzzer target `onnx_metadata` (see `tracc_fuzz::targets::onnx_metadata`).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    tracc_fuzz::targets::guarded(tracc_fuzz::targets::onnx_metadata, data)
});
