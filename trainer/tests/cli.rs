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

/// Every numeric flag is range-checked before anything runs: NaN, ±inf, 0 where a count or a
/// duration must be positive, negative times; the message names the flag.
#[test]
fn out_of_range_numeric_flags_are_refused_naming_the_flag() {
    // Run in an empty folder: nothing may be written there.
    let dir = std::env::temp_dir().join(format!("tracc-cli-flags-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    // Positional arguments are left out: clap checks a value as it parses it, and reports
    // missing arguments only after. Values are given as `--flag=VALUE`
    // (`--flag -1` works too for numbers; `-inf` would read as a short flag).
    let cases: &[(&str, &str, &str)] = &[
        ("demo", "--seconds", "nan"),
        ("demo", "--budget", "inf"),
        ("demo", "--budget", "0"),
        ("bench-sim", "--seconds", "-1"),
        ("bench-sim", "--candidate-worlds", "0"),
        ("bench-retarget", "--repeats", "0"),
        ("retarget", "--fps", "nan"),
        ("retarget", "--bvh-scale", "-inf"),
        ("track", "--iterations", "0"),
        ("track", "--envs", "0"),
        ("track", "--threads", "0"),
        ("track", "--clip", "nan"),
        ("eval", "--episodes", "0"),
        ("eval", "--tau", "nan"),
        ("eval", "--tau", "-0.5"),
        ("sweep", "--points", "0"),
        ("chain", "--tau-star", "inf"),
        ("pipeline", "--budget", "nan"),
        ("pipeline", "--sweep-points", "0"),
        ("propose-task", "--duration", "nan"),
        ("propose-task", "--fps", "0"),
        ("propose-task", "--timeout-s", "0"),
        ("init", "--ponr-window", "1,nan"),
        ("init", "--ponr-window", "2,1"),
    ];
    for (command, flag, value) in cases {
        let o = Command::new(env!("CARGO_BIN_EXE_trainer"))
            .current_dir(&dir)
            .arg(command)
            .arg(format!("{flag}={value}"))
            .output()
            .expect("run trainer");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{command} {flag} {value} was accepted");
        assert!(
            err.contains(&format!("invalid value '{value}' for '{flag}")),
            "{command} {flag} {value}: {err}"
        );
        let written = std::fs::read_dir(&dir).map_or(0, |d| d.count());
        assert_eq!(written, 0, "{command} {flag} {value} wrote output");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
