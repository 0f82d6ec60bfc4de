//! The `trainer` binary: runs without LD_LIBRARY_PATH (rpath) and writes loadable scenes.

use std::process::Command;

#[test]
fn scene_command_writes_a_loadable_scene_without_ld_library_path() {
    let dir = std::env::temp_dir().join(format!("tracc-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let out = dir.join("log-walk.xml");
    let status = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .env_remove("LD_LIBRARY_PATH")
        .args(["scene", "--task", "log-walk", "-o"])
        .arg(&out)
        .status()
        .expect("run trainer");
    assert!(status.success());
    let model = mujoco::Model::from_xml_file(&out).expect("written scene loads");
    model.geom_id("log").expect("the log is there");
    let bad = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["scene", "--task", "moonwalk", "-o"])
        .arg(dir.join("x.xml"))
        .output()
        .expect("run trainer");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("invalid value 'moonwalk'"));
    let _ = std::fs::remove_dir_all(&dir);
}
