//! The `policy-export` binary: export a checkpoint, check the file, refuse a corrupt one.
//! The checkpoint holds seeded random weights (`Checkpoint::random`; no trained policy exists
//! yet).

use std::process::Command;

use g1_model::task::Task;
use policy_export::PolicyConfig;
use policy_export::checkpoint::Checkpoint;

fn random_checkpoint(task: Task) -> Checkpoint {
    let config = PolicyConfig {
        layers: 1,
        head_hidden: vec![64],
        ..PolicyConfig::paper(task)
    };
    Checkpoint {
        ponr_window_s: Some((1.0, 1.5)),
        ..Checkpoint::random(config, 1, 0.1)
    }
}

#[test]
fn export_then_check_and_refuse_corrupt_files() {
    let dir = std::env::temp_dir().join(format!("tracc-export-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = dir.join("box.safetensors");
    random_checkpoint(Task::BoxJump).save(&ckpt).unwrap();
    let onnx = dir.join("box.onnx");
    let exe = env!("CARGO_BIN_EXE_policy-export");
    let out = Command::new(exe)
        .env_remove("LD_LIBRARY_PATH")
        .arg(&ckpt)
        .arg("-o")
        .arg(&onnx)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = Command::new(exe)
        .arg("--check")
        .arg(&onnx)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success()
            && text.contains("task box-jump")
            && text.contains("PoNR window [1, 1.5] s"),
        "{text}"
    );

    let mut bytes = std::fs::read(&onnx).unwrap();
    bytes.truncate(bytes.len() * 2 / 3);
    let cut = dir.join("cut.onnx");
    std::fs::write(&cut, &bytes).unwrap();
    let out = Command::new(exe).arg("--check").arg(&cut).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("cut.onnx"), "{err}");

    let mut bytes = std::fs::read(&ckpt).unwrap();
    bytes[20..60].fill(b'x');
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, &bytes).unwrap();
    let out = Command::new(exe)
        .arg(&bad)
        .arg("-o")
        .arg(dir.join("bad.onnx"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("bad.safetensors"),
        "{err}"
    );
    assert!(
        !dir.join("bad.onnx").exists(),
        "nothing is written for a bad checkpoint"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
