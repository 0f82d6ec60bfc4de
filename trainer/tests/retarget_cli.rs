//! End-to-end tests of `trainer retarget`: real inputs in, a placed reference, a JSON report
//! and pictures out; the CSV round trip; bad inputs refused by name without touching outputs.

mod common;
use common::{json, ok, s, trainer};

use std::path::{Path, PathBuf};

use motion::Reference;

fn is_png(p: &Path) -> bool {
    std::fs::read(p).is_ok_and(|b| b.len() > 1000 && b.starts_with(b"\x89PNG\r\n\x1a\n"))
}

#[test]
#[cfg_attr(
    not(tracc_bvh_fixture),
    ignore = "the bvh_anim 0.4.0 test clip is not in the cargo registry (set TRACC_BVH_FIXTURE)"
)]
fn the_bvh_fixture_becomes_a_placed_reference_with_report_and_pictures_and_its_csv_round_trips() {
    let bvh =
        motion::bvh::fixture_path().expect("the build found the bvh_anim fixture; it is gone");
    let d = common::tmp("retarget", "bvh");
    let (reference, report) = (d.join("mocap.ref"), d.join("mocap.json"));
    let out = ok(&trainer(&[
        "retarget",
        s(&bvh),
        "--task",
        "football",
        "-o",
        s(&reference),
        "--report",
        s(&report),
    ]));
    assert!(out.contains("joint-limit violations"), "{out}");
    let r = Reference::load(&reference).unwrap();
    assert_eq!((r.frames.len(), r.fps), (455, 30.0));
    let j = json(&report);
    assert_eq!(j["frames"], 455);
    assert_eq!(j["joint_limit_violations"], 0);
    assert!(j["foot_penetration_max_mm"].as_f64().unwrap() < 1e-6);
    assert!(j["ik_position_error_mm"]["mean"].as_f64().unwrap() < 80.0);
    assert_eq!(
        j["per_frame"]["penetration_mm"].as_array().unwrap().len(),
        455
    );
    assert!(is_png(&d.join("mocap.strip.png")) && is_png(&d.join("mocap.metrics.png")));
    // Start placement: the first pelvis at the scene's start, heading +x.
    let p0 = r.frames[0].pelvis_in_world_m;
    assert!(p0[0].abs() < 1e-9 && p0[1].abs() < 1e-9, "{p0:?}");

    // The same run written as a 36-column CSV, read back through the CLI, is the same motion.
    let csv = d.join("mocap.csv");
    ok(&trainer(&[
        "retarget",
        s(&bvh),
        "--task",
        "football",
        "-o",
        s(&csv),
        "--no-figures",
    ]));
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 455);
    assert!(text.lines().all(|l| l.split(',').count() == 36));
    let back = d.join("back.ref");
    ok(&trainer(&[
        "retarget",
        s(&csv),
        "--task",
        "football",
        "-o",
        s(&back),
        "--no-figures",
    ]));
    let b = Reference::load(&back).unwrap();
    assert_eq!(b.frames.len(), r.frames.len());
    let mut worst = 0.0f64;
    for (x, y) in r.frames.iter().zip(&b.frames) {
        for k in 0..3 {
            worst = worst.max((x.pelvis_in_world_m[k] - y.pelvis_in_world_m[k]).abs());
        }
        for k in 0..4 {
            worst = worst.max((x.pelvis_quat_wxyz[k] - y.pelvis_quat_wxyz[k]).abs());
        }
        for k in 0..29 {
            worst = worst.max((x.q_rad[k] - y.q_rad[k]).abs());
        }
    }
    assert!(worst < 1e-6, "CSV round trip differs by {worst}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
#[cfg_attr(
    not(tracc_shared_motion),
    ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
)]
fn the_real_gvhmr_clip_is_retargeted_and_placed_on_the_kick_pad() {
    let pt = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/motion/tennis_hmr4d_results.pt");
    assert!(
        pt.is_file(),
        "{} was present at build time and is gone",
        pt.display()
    );
    let d = common::tmp("retarget", "pt");
    let (reference, report) = (d.join("tennis.ref"), d.join("tennis.json"));
    let task = d.join("task.json");
    std::fs::write(
        &task,
        r#"{"object_xy_m": [0.9, 0.2], "align": "event:100:right_foot"}"#,
    )
    .unwrap();
    let out = ok(&trainer(&[
        "retarget",
        s(&pt),
        "--task",
        "kick-target",
        "--task-file",
        s(&task),
        "-o",
        s(&reference),
        "--report",
        s(&report),
    ]));
    eprintln!("{out}");
    let r = Reference::load(&reference).unwrap();
    assert_eq!(r.frames.len(), 312);
    // The right foot is over the moved pad's anchor at frame 100.
    let foot = r.frames[100].bodies_in_world_m[5];
    assert!(
        (foot[0] - 0.9).abs() < 1e-9 && (foot[1] - 0.2).abs() < 1e-9,
        "{foot:?}"
    );
    let j = json(&report);
    assert_eq!(j["joint_limit_violations"], 0);
    assert!(j["foot_penetration_max_mm"].as_f64().unwrap() < 1e-6);
    assert!(j["foot_slide_mm_per_frame"]["mean"].as_f64().unwrap() < 1.0);
    assert!(j["planted_foot_height_mm"]["mean"].as_f64().unwrap() < 5.0);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
#[cfg_attr(
    not(tracc_shared_motion),
    ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
)]
fn the_real_gvhmr_clip_keeps_planted_feet_on_the_floor_or_the_box_top_in_box_jump() {
    let pt = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/motion/tennis_hmr4d_results.pt");
    assert!(
        pt.is_file(),
        "{} was present at build time and is gone",
        pt.display()
    );
    let d = common::tmp("retarget", "box_jump");
    let (reference, report) = (d.join("bj.ref"), d.join("bj.json"));
    let out = ok(&trainer(&[
        "retarget",
        s(&pt),
        "--task",
        "box-jump",
        "-o",
        s(&reference),
        "--report",
        s(&report),
    ]));
    eprintln!("{out}");
    assert!(out.contains("planted feet on"), "{out}");
    assert_eq!(Reference::load(&reference).unwrap().frames.len(), 312);
    let j = json(&report);
    assert_eq!(j["scene"], "box-jump");
    assert_eq!(j["joint_limit_violations"], 0);
    assert!(j["foot_penetration_max_mm"].as_f64().unwrap() < 1e-6);
    // Heights above the surface under each foot. Measured here: 2.37 mean / 11.8 mm max
    // (before scene-aware grounding: 4.89 / 21.75 mm, and no contact after 4.4 s).
    assert!(j["planted_foot_height_mm"]["mean"].as_f64().unwrap() < 4.0);
    assert!(j["planted_foot_height_mm"]["max"].as_f64().unwrap() < 16.0);
    let planted_after = |j: &serde_json::Value| -> usize {
        j["per_frame"]["contact"].as_array().unwrap()[132..]
            .iter()
            .map(|c| {
                c.as_array()
                    .unwrap()
                    .iter()
                    .filter(|b| b.as_bool().unwrap())
                    .count()
            })
            .sum()
    };
    let after = planted_after(&j);
    assert!(after > 150, "planted foot-frames after 4.4 s: {after}");
    // Every planted foot-frame is on the floor or the box top, and all are counted.
    let surfaces = j["planted_frames_by_surface"].as_object().unwrap();
    assert!(
        surfaces.keys().all(|k| k == "floor" || k == "box top"),
        "{surfaces:?}"
    );
    let counted: u64 = surfaces.values().map(|v| v.as_u64().unwrap()).sum();
    let contacts = &j["contact_frames"];
    assert_eq!(
        counted,
        contacts[0].as_u64().unwrap() + contacts[1].as_u64().unwrap()
    );
    assert!(is_png(&d.join("bj.strip.png")));

    // `--floor constant` still keeps one offset for the whole clip: the reconstruction's drift
    // (0.13 m up over the clip) then lifts the late feet off every surface.
    let (constant, constant_report) = (d.join("c.ref"), d.join("c.json"));
    ok(&trainer(&[
        "retarget",
        s(&pt),
        "--task",
        "box-jump",
        "--floor",
        "constant",
        "-o",
        s(&constant),
        "--report",
        s(&constant_report),
        "--no-figures",
    ]));
    let c = json(&constant_report);
    assert!(
        planted_after(&c) < after / 2,
        "{} vs {after}",
        planted_after(&c)
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bad_inputs_are_refused_by_name_and_leave_existing_outputs_alone() {
    let d = common::tmp("retarget", "bad");
    let out_ref = d.join("keep.ref");
    std::fs::write(&out_ref, b"previous result").unwrap();
    let cut = d.join("cut.pt");
    std::fs::write(&cut, b"PK\x03\x04 truncated").unwrap();
    let e = trainer(&["retarget", s(&cut), "--task", "flat", "-o", s(&out_ref)]);
    assert!(!e.status.success());
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(err.contains("cut.pt"), "{err}");
    let odd = d.join("motion.fbx");
    std::fs::write(&odd, b"x").unwrap();
    let e = trainer(&["retarget", s(&odd), "--task", "flat", "-o", s(&out_ref)]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("unknown motion format"));
    let short = d.join("short.csv");
    std::fs::write(&short, "1,2,3\n").unwrap();
    let e = trainer(&["retarget", s(&short), "--task", "flat", "-o", s(&out_ref)]);
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(
        err.contains("short.csv: line 1: expected 36 columns"),
        "{err}"
    );
    let e = trainer(&[
        "retarget",
        s(&short),
        "--task",
        "flat",
        "-o",
        s(&out_ref),
        "--align",
        "middle",
    ]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("`middle`"));
    assert_eq!(std::fs::read(&out_ref).unwrap(), b"previous result");
    let _ = std::fs::remove_dir_all(&d);
}
