//! `trainer render` and `trainer eval --html` through the binary, headless (EGL with Mesa's
//! software rasteriser, or OSMesa): a reference played back and a policy's evaluation drawn
//! into a video with one frame per step, a still and frames of the size asked for, the player
//! written, and bad sizes refused naming the flag.

mod common;
use common::{ok, png_size, s, trainer};

#[test]
#[cfg_attr(
    not(tracc_headless_gl),
    ignore = "no headless OpenGL is installed (Debian libegl1 libegl-mesa0 libgl1-mesa-dri, or libosmesa6; `cargo xtask setup` installs them): nothing can be drawn offscreen"
)]
fn a_reference_and_a_policy_evaluation_are_drawn_into_videos_stills_and_players() {
    let d = common::tmp("render-cli", "box-jump");
    // The synthetic attempt played back, every 3rd step: ⌈frames / 3⌉ frames.
    let reference = d.join("attempt.ref");
    let attempt = motion::synthetic::attempt(g1_model::mjcf::Task::BoxJump, 30.0).expect("attempt");
    attempt.save(&reference).expect("save");
    let steps = (attempt.duration_s() / g1_model::CONTROL_DT_S + 1e-9).floor() as usize + 1;
    let played = d.join("played");
    let html = d.join("played.html");
    let out = ok(&trainer(&[
        "render",
        s(&reference),
        "--task",
        "box-jump",
        "--out",
        s(&played),
        "--width",
        "160",
        "--height",
        "120",
        "--every",
        "3",
        "--format",
        "apng",
        "--frames",
        "--html",
        s(&html),
    ]));
    let want = steps.div_ceil(3);
    assert!(
        out.contains(&format!("rendered {want} frames of 160×120")),
        "{out}"
    );
    assert_eq!(
        render::video::count_frames(&played.join("video.png")).expect("apng"),
        want
    );
    assert_eq!(png_size(&played.join("frame.png")), (160, 120));
    assert_eq!(
        std::fs::read_dir(played.join("frames"))
            .expect("frames")
            .count(),
        want
    );
    assert!(
        std::fs::read_to_string(&html)
            .expect("player")
            .contains("played back")
    );

    // A freshly initialised policy's evaluation at τ = 0.5 s: episode 0 until it falls or
    // the horizon; the still is at τ.
    // The policy and its episode, the same for `render` and `eval --html` below.
    let policy = [
        "untrained:3",
        "--reference",
        s(&reference),
        "--spec",
        "box-jump",
        "--tau",
        "0.5",
    ];
    let drawn = d.join("policy");
    let out = ok(&trainer(
        &[
            &["render"][..],
            &policy,
            &[
                "--out",
                s(&drawn),
                "--width",
                "160",
                "--height",
                "120",
                "--format",
                "apng",
            ],
        ]
        .concat(),
    ));
    assert!(out.contains("episode 0 of untrained:3"), "{out}");
    let n = render::video::count_frames(&drawn.join("video.png")).expect("apng");
    assert!(out.contains(&format!("rendered {n} frames")), "{out}");
    assert!(n >= 10, "{n} steps drawn");
    assert_eq!(png_size(&drawn.join("frame.png")), (160, 120));

    // `eval --html`: the same episode 0 in the player, beside the usual report.
    let eval_html = d.join("eval.html");
    let out = ok(&trainer(
        &[
            &["eval"][..],
            &policy,
            &["--episodes", "2", "--html", s(&eval_html)],
        ]
        .concat(),
    ));
    assert!(
        out.contains("survival") && out.contains("wrote the player"),
        "{out}"
    );
    let page = std::fs::read_to_string(&eval_html).expect("player");
    assert!(
        page.contains("tracking pose") && page.contains("task reward"),
        "the terms are named"
    );

    // Odd or tiny sizes are refused naming the flag; nothing is drawn.
    for (flag, v) in [("--width", "161"), ("--height", "8")] {
        let r = trainer(&[
            "render",
            s(&reference),
            "--task",
            "box-jump",
            "--out",
            s(&d.join("bad")),
            flag,
            v,
        ]);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(flag), "{err}");
    }
    assert!(!d.join("bad").exists());
    let _ = std::fs::remove_dir_all(&d);
}
