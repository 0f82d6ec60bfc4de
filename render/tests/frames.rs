//! Offscreen frames and videos of a real rollout (the synthetic box-jump attempt), headless.

use g1_model::mjcf::{Scene, Task};
use render::frames::{FrameOptions, FrameRenderer, ROBOT_RGBA};
use render::video::{VideoFormat, VideoWriter, count_frames};
use render::{Rollout, video};

fn rollout() -> Rollout {
    let reference = motion::synthetic::attempt(Task::BoxJump, 30.0).expect("synthetic attempt");
    Rollout::from_reference(
        &reference,
        Scene::default_for(Task::BoxJump),
        "box-jump attempt",
        1.0 / 30.0,
    )
    .expect("rollout")
}

fn draw(rollout: &Rollout, k: usize, options: FrameOptions) -> Vec<u8> {
    let gl = mujoco::render::GlContext::new(options.backend, options.width, options.height)
        .expect("a headless GL context (cargo xtask setup installs libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6)");
    let model = rollout.model().expect("model");
    let mut r = FrameRenderer::new(&gl, model, options).expect("renderer");
    let mut rgb = vec![0u8; r.frame_bytes()];
    r.draw(rollout, &rollout.frames[k], &mut rgb).expect("draw");
    rgb
}

/// Pixels close to the robot's colour (lit or in shade: the hue, not the brightness).
fn robot_like(p: &[u8]) -> bool {
    let [r, g, b] = [p[0] as f32, p[1] as f32, p[2] as f32];
    let want = ROBOT_RGBA;
    let s = r + g + b;
    if s < 60.0 {
        return false;
    }
    let ws = want[0] + want[1] + want[2];
    (0..3).all(|i| ((([r, g, b][i]) / s) - want[i] / ws).abs() < 0.02)
}

#[test]
#[cfg_attr(
    not(tracc_headless_gl),
    ignore = "no headless OpenGL is installed (Debian libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6; `cargo xtask setup` installs them): nothing can be drawn offscreen"
)]
fn a_frame_has_its_size_the_robot_in_the_middle_and_differs_from_the_empty_scene() {
    let r = rollout();
    let opts = FrameOptions {
        width: 320,
        height: 240,
        ghost: false,
        label: false,
        ..FrameOptions::default()
    };
    let with = draw(&r, 0, opts);
    assert_eq!(with.len(), 320 * 240 * 3);
    // The same view without the robot: only the floor and the box.
    let without = draw(
        &r,
        0,
        FrameOptions {
            robot: false,
            ..opts
        },
    );
    if let Ok(dir) = std::env::var("TRACC_RENDER_DUMP") {
        let dir = std::path::Path::new(&dir);
        render::frames::write_png(&dir.join("with.png"), 320, 240, &with).expect("png");
        render::frames::write_png(&dir.join("without.png"), 320, 240, &without).expect("png");
    }
    let (w, h) = (320usize, 240usize);
    let mut changed = 0usize;
    let mut inside = 0usize;
    for y in 0..h {
        for x in 0..w {
            let i = 3 * (y * w + x);
            let d: i32 = (0..3)
                .map(|c| (with[i + c] as i32 - without[i + c] as i32).abs())
                .sum();
            if d > 30 {
                changed += 1;
                // The camera looks at the pelvis: the robot stands in the middle third.
                if (w / 3..2 * w / 3).contains(&x) && (h / 8..7 * h / 8).contains(&y) {
                    inside += 1;
                }
            }
        }
    }
    // A 1.3 m robot 3.2 m away covers about 1,800 of the 76,800 pixels.
    assert!(changed > 1200, "the robot changes {changed} pixels");
    assert!(
        inside as f64 > 0.8 * changed as f64,
        "{inside} of the {changed} changed pixels lie in the middle of the frame"
    );
    let robot = with.chunks_exact(3).filter(|p| robot_like(p)).count();
    assert!(robot > 1000, "{robot} pixels have the robot's colour");
    let distinct: std::collections::BTreeSet<[u8; 3]> =
        with.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    assert!(
        distinct.len() > 200,
        "{} colours: a blank frame?",
        distinct.len()
    );
}

#[test]
#[cfg_attr(
    not(tracc_headless_gl),
    ignore = "no headless OpenGL is installed (Debian libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6; `cargo xtask setup` installs them): nothing can be drawn offscreen"
)]
fn the_ghost_and_the_label_are_drawn_and_drawing_is_repeatable() {
    let mut r = rollout();
    r.tau_s = Some(0.5);
    let k = r.frames.len() / 2;
    // Move the robot away from its reference so the ghost stands apart.
    r.frames[k].qpos[1] += 0.8;
    let opts = FrameOptions {
        width: 320,
        height: 240,
        ..FrameOptions::default()
    };
    let plain = draw(
        &r,
        k,
        FrameOptions {
            ghost: false,
            label: false,
            ..opts
        },
    );
    let full = draw(&r, k, opts);
    let again = draw(&r, k, opts);
    assert_eq!(full, again, "the same frame drawn twice is the same bytes");
    let differ = plain
        .chunks_exact(3)
        .zip(full.chunks_exact(3))
        .filter(|(a, b)| a != b)
        .count();
    assert!(differ > 500, "the ghost and label change {differ} pixels");
    // The label's corner (top left) is where text was drawn.
    let corner = (0..30)
        .flat_map(|y| (0..150).map(move |x| 3 * (y * 320 + x)))
        .filter(|&i| plain[i..i + 3] != full[i..i + 3])
        .count();
    assert!(corner > 50, "{corner} label pixels in the top-left corner");
}

#[test]
#[cfg_attr(
    not(tracc_headless_gl),
    ignore = "no headless OpenGL is installed (Debian libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6; `cargo xtask setup` installs them): nothing can be drawn offscreen"
)]
fn videos_have_the_expected_frame_count_as_apng_and_as_mp4() {
    let r = rollout().every(6);
    let n = r.frames.len();
    let dir = std::env::temp_dir().join(format!("tracc-render-video-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let opts = FrameOptions {
        width: 160,
        height: 120,
        ..FrameOptions::default()
    };
    let apng =
        video::write_clip(&r, &dir.join("a"), VideoFormat::Apng, opts, None, |_| {}).expect("apng");
    assert_eq!(apng.stats.frames, n);
    assert_eq!(apng.video.frames, n);
    assert_eq!(apng.video.path, dir.join("a/video.png"));
    assert_eq!(count_frames(&apng.video.path).expect("decode"), n);
    assert!(apng.still.is_file());
    // A video cut short leaves nothing under its name.
    let mut cut = VideoWriter::create(&dir.join("cut"), VideoFormat::Apng, 160, 120, 30.0, 3)
        .expect("create");
    cut.push(&vec![0u8; 160 * 120 * 3]).expect("push");
    assert!(cut.push(&[0u8; 5]).is_err(), "a frame of the wrong size");
    assert!(cut.finish().is_err());
    assert!(!dir.join("cut.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg_attr(
    not(all(tracc_headless_gl, tracc_ffmpeg)),
    ignore = "needs a headless OpenGL and ffmpeg/ffprobe on PATH (`cargo xtask setup` installs libegl1 libegl-mesa0 libgl1-mesa-dri ffmpeg)"
)]
fn an_mp4_through_ffmpeg_has_the_expected_frame_count() {
    let r = rollout().every(6);
    let dir = std::env::temp_dir().join(format!("tracc-render-mp4-{}", std::process::id()));
    let opts = FrameOptions {
        width: 160,
        height: 120,
        ..FrameOptions::default()
    };
    let mp4 = video::write_clip(&r, &dir, VideoFormat::Mp4, opts, None, |_| {}).expect("mp4");
    assert_eq!(mp4.video.path, dir.join("video.mp4"));
    assert_eq!(
        count_frames(&mp4.video.path).expect("ffprobe"),
        r.frames.len()
    );
    // An odd side cannot be H.264 4:2:0: refused before ffmpeg starts.
    assert!(VideoWriter::create(&dir.join("odd"), VideoFormat::Mp4, 161, 120, 30.0, 1).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}
