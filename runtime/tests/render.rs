//! `runtime render LOG` and `runtime replay LOG --html`: a sim run's log drawn offscreen
//! (headless EGL/OSMesa) into a video with one frame per tick and a still of the expected
//! size, the player written, and a log that is not one refused by name.

mod common;
use common::{ok, random_policy, runtime, sim_run};

use std::path::Path;

use g1_model::task::Task;

fn png_size(path: &Path) -> (u32, u32) {
    let file = std::fs::File::open(path).expect("open png");
    let reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .expect("a PNG");
    (reader.info().width, reader.info().height)
}

#[test]
#[cfg_attr(
    not(tracc_headless_gl),
    ignore = "no headless OpenGL is installed (Debian libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6; `cargo xtask setup` installs them): nothing can be drawn offscreen"
)]
fn a_sim_log_is_drawn_one_frame_per_tick_with_its_reference_ghost_and_played() {
    let dir = std::env::temp_dir().join(format!("tracc-runtime-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let policy = dir.join("p.onnx");
    random_policy(7, &policy);
    let reference = dir.join("attempt.ref");
    motion::synthetic::attempt(Task::BoxJump, 30.0)
        .expect("attempt")
        .save(&reference)
        .expect("save");
    let log = dir.join("run.log");
    ok(&sim_run(&policy, Some(&reference), "1", &log));
    let out = dir.join("drawn");
    let html = dir.join("run.html");
    let stdout = ok(&runtime(&[
        "render".as_ref(),
        log.as_os_str(),
        "--reference".as_ref(),
        reference.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--width".as_ref(),
        "160".as_ref(),
        "--height".as_ref(),
        "120".as_ref(),
        "--apng".as_ref(),
        "--frames".as_ref(),
        "--html".as_ref(),
        html.as_os_str(),
    ]));
    assert!(stdout.contains("30 ticks drawn"), "{stdout}");
    assert!(stdout.contains("rendered 30 frames of 160×120"), "{stdout}");
    let video = out.join("video.png");
    assert_eq!(render::video::count_frames(&video).expect("apng"), 30);
    assert_eq!(png_size(&out.join("frame.png")), (160, 120));
    let frames = std::fs::read_dir(out.join("frames"))
        .expect("frames")
        .count();
    assert_eq!(frames, 30);
    // The still is at τ = 0.5 s: the 15th tick's frame, byte for byte.
    assert_eq!(
        std::fs::read(out.join("frame.png")).expect("still"),
        std::fs::read(out.join("frames/00015.png")).expect("frame 15")
    );
    let page = std::fs::read_to_string(&html).expect("player");
    assert!(page.starts_with("<!DOCTYPE html>") || page.starts_with("<!doctype html>"));
    assert!(
        page.contains("policy running"),
        "the log's per-tick values are in the player"
    );

    // Replay verifies, then writes the player.
    let html2 = dir.join("replay.html");
    let stdout = ok(&runtime(&[
        "replay".as_ref(),
        log.as_os_str(),
        "--policy".as_ref(),
        policy.as_os_str(),
        "--reference".as_ref(),
        reference.as_os_str(),
        "--html".as_ref(),
        html2.as_os_str(),
    ]));
    assert!(
        stdout.contains("30 ticks") && stdout.contains("wrote the player"),
        "{stdout}"
    );
    assert_eq!(
        std::fs::read(&html).expect("render's player"),
        std::fs::read(&html2).expect("replay's player"),
        "the same log gives the same player"
    );

    // Not a log: refused, naming the file; nothing is written.
    let bogus = dir.join("bogus.log");
    std::fs::write(&bogus, b"not a log at all").expect("write");
    let out2 = dir.join("bogus-out");
    let r = runtime(&[
        "render".as_ref(),
        bogus.as_os_str(),
        "--out".as_ref(),
        out2.as_os_str(),
    ]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("bogus.log"), "{err}");
    assert!(!out2.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
