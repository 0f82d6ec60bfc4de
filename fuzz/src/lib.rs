//! libFuzzer glue of tracc's decoder fuzzing (`cargo xtask fuzz`, cargo-fuzz, nightly).
//!
//! The targets are the built-in engine's, compiled from the same file (by path: the `tests`
//! crate that owns them links libtorch, which fuzzing no decoder needs); each `fuzz_targets/`
//! binary runs one of them under [`targets::guarded`]: a panic that escapes a decoder aborts,
//! which libFuzzer records as a crash with its input.

#[path = "../../tests/src/fuzz/targets.rs"]
pub mod targets;
