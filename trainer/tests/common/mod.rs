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

/// `trainer pipeline` on the synthetic box-jump attempt at the tiny preset (2 evaluation
/// episodes, 3 sweep points) into `out_dir`, with `extra` after: the settings every pipeline
/// test builds its folder with.
pub fn tiny_pipeline<'a>(out_dir: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "pipeline",
        "synthetic",
        "--spec",
        "box-jump",
        "--preset",
        "tiny",
        "--out",
        s(out_dir),
        "--episodes",
        "2",
        "--sweep-points",
        "3",
    ];
    args.extend_from_slice(extra);
    args
}

/// `trainer pipeline SOURCE --spec TASK` at its quickest: the tiny preset at a third of its
/// budget (one iteration per stage), one episode per evaluation point, one sweep point, no
/// ablations, nothing drawn.
pub fn quickest_pipeline<'a>(source: &'a str, task: &'a str, out_dir: &'a Path) -> [&'a str; 16] {
    [
        "pipeline",
        source,
        "--spec",
        task,
        "--preset",
        "tiny",
        "--budget",
        "0.34",
        "--out",
        s(out_dir),
        "--episodes",
        "1",
        "--sweep-points",
        "1",
        "--no-ablations",
        "--no-render",
    ]
}

/// A PNG file's (width, height) in pixels.
pub fn png_size(path: &Path) -> (u32, u32) {
    let r = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(path).expect("open the PNG"),
    ))
    .read_info()
    .expect("a PNG");
    (r.info().width, r.info().height)
}

/// A JSON file.
pub fn json(p: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(p).expect("read the JSON file");
    serde_json::from_str(&text).expect("the file is JSON")
}
