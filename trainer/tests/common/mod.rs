//! Helpers shared by the `trainer` binary's end-to-end tests.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Run the `trainer` binary (no `LD_LIBRARY_PATH`: the rpaths must suffice).
pub fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("run trainer")
}

/// Its standard output, after checking that it succeeded.
pub fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "trainer failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// A fresh temporary folder for one test.
pub fn tmp(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tracc-{prefix}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create a temporary folder");
    d
}

/// A path as a string argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

/// A JSON file.
pub fn json(p: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(p).expect("read the JSON file");
    serde_json::from_str(&text).expect("the file is JSON")
}
