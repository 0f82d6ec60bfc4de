//! `trainer propose-task`: the method's step 2. A vision-language model looks at a few frames of
//! the failed attempt and proposes the task spec — the intended outcome, K = 3 reward
//! candidates built from tracc's term library ([`task::terms`]), the Point-of-No-Return window —
//! which is validated by tracc's own spec loader ([`TaskSpec::parse`],
//! [`TaskSpec::validate_for_clip`]) before anything is written.
//!
//! The model is any OpenAI-compatible chat-completions endpoint (`POST {base}/chat/completions`)
//! that takes images and a strict JSON schema (`response_format: json_schema`). The API key
//! comes only from the environment and goes only into the `Authorization` header: it is never
//! printed, logged or written, and server messages are scrubbed of it before they are shown.
//!
//! Inputs and what is sent:
//! - a tracc reference (`.ref`) or a 36-column G1 `.csv`: 4–8 stick-figure frames of the robot;
//! - a human motion (`.pt`, `.pth`, `.npz`, `.bvh`): 4–8 stick-figure frames of the person;
//! - images (`.png`, `.jpg`, `.jpeg`, `.webp`, or a folder of them): sent as they are;
//! - a video (`.mp4`, `.mov`, `.webm`, `.mkv`, `.avi`, `.m4v`): frames extracted with `ffmpeg`.
//!
//! The clip's duration goes into the prompt and bounds the window: from the frames and fps of a
//! motion, from `ffprobe` (or `--duration`) for a video, from `--duration` for images.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use base64::Engine as _;
use g1_model::mjcf::Task;
use motion::Reference;
use motion::human::{Keypoint, KeypointFrame};
use motion::ik::Config;
use serde_json::{Value, json};
use task::TaskSpec;
use task::spec::bundled_text;
use task::state::Event;
use task::success;
use task::terms::{Body, SurfaceSel, Target};

/// Arguments of `trainer propose-task`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// The failed attempt: a tracc reference (`.ref`) or G1 `.csv`; a human motion (`.pt`,
    /// `.npz`, `.bvh`); an image (`.png`, `.jpg`, `.webp`) or a folder of them; or a video
    /// (`.mp4`, `.mov`, `.webm`, …; needs `ffmpeg`).
    pub input: PathBuf,
    /// What the person was trying to do, in words (goes into the prompt).
    #[arg(long)]
    pub task_hint: String,
    /// Where to write the proposed spec (TOML, `tracc-task/1`).
    #[arg(short, long)]
    pub output: PathBuf,
    /// The task, if known: the reply must then be for it (flat is not a task).
    #[arg(long)]
    pub task: Option<Task>,
    /// Chat-completions base URL (`…/v1`); else `TRACC_LLM_BASE_URL`, else `OPENAI_BASE_URL`,
    /// else OpenAI's.
    #[arg(long)]
    pub base_url: Option<String>,
    /// Model name; else `TRACC_LLM_MODEL`.
    #[arg(long)]
    pub model: Option<String>,
    /// The clip's length in seconds: required for images, overrides `ffprobe` for a video;
    /// motions carry their own.
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub duration: Option<f64>,
    /// Frames to show the model (4–8): rendered from a motion, extracted from a video, or picked
    /// evenly from a folder of images.
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u8).range(4..=8))]
    pub frames: u8,
    /// Frame rate of inputs that do not carry one (`.pt`, `.csv`), frames/s.
    #[arg(long, default_value_t = 30.0, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub fps: f64,
    /// BVH units in metres per unit (default: detected).
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub bvh_scale: Option<f64>,
    /// Limit on the whole request (upload, the model's thinking, the reply), s.
    #[arg(long, default_value_t = 300, value_parser = g1_model::flags::positive_u64)]
    pub timeout_s: u64,
}

/// Environment variables read, in order of preference.
const BASE_URL_ENV: [&str; 2] = ["TRACC_LLM_BASE_URL", "OPENAI_BASE_URL"];
const MODEL_ENV: &str = "TRACC_LLM_MODEL";
const KEY_ENV: [&str; 2] = ["TRACC_LLM_API_KEY", "OPENAI_API_KEY"];
/// The base URL when neither the flag nor the environment gives one (the usual default of
/// OpenAI clients).
const DEFAULT_BASE_URL: &str = "https://api.openai.com/v1";
/// Reward candidates the method proposes (K).
const K: usize = 3;
/// Largest image file sent as it is, bytes (endpoints refuse far smaller ones in practice).
const MAX_IMAGE_BYTES: u64 = 20 << 20;
/// Largest reply body read, bytes.
const MAX_REPLY_BYTES: u64 = 16 << 20;
/// Width frames extracted from a video are scaled down to (at most), px.
const VIDEO_FRAME_WIDTH_PX: u32 = 640;
/// The name of the JSON schema in the request.
const SCHEMA_NAME: &str = "tracc_task_spec";

/// The API key: kept out of `Debug` and `Display` so that it cannot leak into a message.
struct ApiKey(String);

impl std::fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ApiKey(redacted)")
    }
}

impl ApiKey {
    /// `text` with every occurrence of the key replaced (servers sometimes echo it).
    fn scrub(&self, text: &str) -> String {
        if self.0.is_empty() {
            text.to_string()
        } else {
            text.replace(&self.0, "[redacted]")
        }
    }
}

/// The endpoint, the model and the key.
#[derive(Debug)]
struct Endpoint {
    base_url: String,
    model: String,
    /// `None`: no `Authorization` header (local servers need none).
    key: Option<ApiKey>,
    /// Which variable the key came from (named in the summary; the value never is).
    key_var: Option<&'static str>,
}

fn env_nonempty(name: &str) -> Option<String> {
    std::env::var(name)
        .ok()
        .map(|v| v.trim().to_string())
        .filter(|v| !v.is_empty())
}

impl Endpoint {
    fn from(args: &Args) -> Result<Endpoint> {
        let base_url = args
            .base_url
            .clone()
            .or_else(|| BASE_URL_ENV.iter().find_map(|v| env_nonempty(v)))
            .unwrap_or_else(|| DEFAULT_BASE_URL.to_string());
        let base_url = base_url.trim().trim_end_matches('/').to_string();
        if !(base_url.starts_with("http://") || base_url.starts_with("https://")) {
            bail!(
                "--base-url `{base_url}`: needs an http:// or https:// URL (e.g. https://api.openai.com/v1)"
            );
        }
        let Some(model) = args.model.clone().or_else(|| env_nonempty(MODEL_ENV)) else {
            bail!("no model: pass --model NAME or set {MODEL_ENV}");
        };
        let (key, key_var) = match KEY_ENV
            .iter()
            .find_map(|v| env_nonempty(v).map(|k| (k, *v)))
        {
            Some((k, v)) => (Some(ApiKey(k)), Some(v)),
            None => (None, None),
        };
        Ok(Endpoint {
            base_url,
            model,
            key,
            key_var,
        })
    }

    fn scrub(&self, text: &str) -> String {
        self.key
            .as_ref()
            .map_or_else(|| text.to_string(), |k| k.scrub(text))
    }
}

// ---------------------------------------------------------------------------------------------
// The clip: frames to show and its duration.

/// One picture sent to the model.
struct Frame {
    /// `image/png`, `image/jpeg`, `image/webp`.
    mime: &'static str,
    bytes: Vec<u8>,
    /// What it shows (its time, its file), for the prompt.
    label: String,
}

/// What the model is shown.
struct Clip {
    frames: Vec<Frame>,
    duration_s: f64,
    /// What the pictures are, for the prompt.
    description: String,
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

const IMAGE_EXTENSIONS: [&str; 4] = ["png", "jpg", "jpeg", "webp"];
const VIDEO_EXTENSIONS: [&str; 7] = ["mp4", "mov", "webm", "mkv", "avi", "m4v", "mpg"];

fn load_clip(args: &Args) -> Result<Clip> {
    let path = &args.input;
    let name = path.display().to_string();
    if path.is_dir() {
        return images_clip(args, &image_files_in(path)?);
    }
    if !path.is_file() {
        bail!("{name}: no such file or folder");
    }
    let ext = extension(path);
    let n = usize::from(args.frames);
    let no_duration = |what: &str, d: f64| -> Result<()> {
        if args.duration.is_some() {
            bail!(
                "--duration is for images and videos; {name} is {what} and lasts {d:.3} s by itself"
            );
        }
        Ok(())
    };
    match ext.as_str() {
        "ref" | "csv" => {
            let reference = if ext == "ref" {
                Reference::load(path)?
            } else {
                motion::csv::read(path, args.fps, motion::ContactRule::default())?
            };
            if reference.frames.is_empty() {
                bail!("{name}: the reference has no frames");
            }
            let duration_s = reference.duration_s();
            no_duration("a G1 reference", duration_s)?;
            let poses: Vec<Pose> = reference
                .frames
                .iter()
                .map(|f| Pose {
                    keypoints: motion::retarget::robot_keypoints(&Config {
                        pelvis_in_world_m: f.pelvis_in_world_m,
                        pelvis_quat_wxyz: f.pelvis_quat_wxyz,
                        q_rad: f.q_rad,
                    }),
                    contact: f.foot_contact,
                })
                .collect();
            let frames = render_frames(&poses, reference.fps, n)?;
            Ok(Clip {
                frames,
                duration_s,
                description: format!(
                    "stick figures of the Unitree G1 humanoid's reference motion, retargeted from the person's video ({} frames at {} fps); red dots mark feet in contact with the ground",
                    reference.frames.len(),
                    reference.fps
                ),
            })
        }
        "pt" | "pth" | "npz" | "bvh" => {
            let human = match ext.as_str() {
                "pt" | "pth" => motion::pt::read(path, args.fps)?.to_keypoints(&name)?.0,
                "npz" => motion::npz::read(path)?.to_keypoints(&name)?.0,
                _ => motion::bvh::read(
                    path,
                    &motion::bvh::BvhOptions {
                        scale_to_m: args.bvh_scale,
                        ..Default::default()
                    },
                )?,
            };
            if human.frames.is_empty() || !(human.fps.is_finite() && human.fps > 0.0) {
                bail!("{name}: no frames, or no frame rate");
            }
            let duration_s = (human.frames.len() - 1) as f64 / human.fps;
            no_duration("a human motion", duration_s)?;
            let poses: Vec<Pose> = human
                .frames
                .iter()
                .map(|k| Pose {
                    keypoints: *k,
                    contact: [false; 2],
                })
                .collect();
            let frames = render_frames(&poses, human.fps, n)?;
            Ok(Clip {
                frames,
                duration_s,
                description: format!(
                    "stick figures of the person's motion as reconstructed from the video ({} frames at {} fps)",
                    human.frames.len(),
                    human.fps
                ),
            })
        }
        e if IMAGE_EXTENSIONS.contains(&e) => images_clip(args, std::slice::from_ref(path)),
        e if VIDEO_EXTENSIONS.contains(&e) => video_clip(args),
        _ => bail!(
            "{name}: unknown input `.{ext}` (expected a reference .ref/.csv, a motion .pt/.npz/.bvh, images .png/.jpg/.webp or a folder of them, or a video .mp4/.mov/.webm/.mkv/.avi)"
        ),
    }
}

/// Image files of a folder, sorted by name.
fn image_files_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("read the folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && IMAGE_EXTENSIONS.contains(&extension(p).as_str()))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!(
            "{}: no images (.png, .jpg, .jpeg, .webp) in this folder",
            dir.display()
        );
    }
    Ok(files)
}

/// `n` indices spread evenly over `0..len`, first and last included.
fn spread(len: usize, n: usize) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    if n <= 1 {
        return vec![0];
    }
    let mut v: Vec<usize> = (0..n)
        .map(|i| ((i * (len - 1)) as f64 / (n - 1) as f64).round() as usize)
        .collect();
    v.dedup();
    v
}

/// The media type of an image by its first bytes, if it is one the endpoints take.
fn sniff(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("image/png")
    } else if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        Some("image/jpeg")
    } else if bytes.len() >= 12 && &bytes[..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        Some("image/webp")
    } else {
        None
    }
}

fn read_image(path: &Path, label: String) -> Result<Frame> {
    let name = path.display().to_string();
    let size = std::fs::metadata(path)
        .with_context(|| format!("read {name}"))?
        .len();
    if size > MAX_IMAGE_BYTES {
        bail!(
            "{name}: {size} bytes; images over {MAX_IMAGE_BYTES} bytes are not sent (scale it down)"
        );
    }
    let bytes = std::fs::read(path).with_context(|| format!("read {name}"))?;
    let Some(mime) = sniff(&bytes) else {
        bail!("{name}: not a PNG, JPEG or WebP image");
    };
    Ok(Frame { mime, bytes, label })
}

fn clip_duration(flag: Option<f64>, what: &str) -> Result<f64> {
    match flag {
        Some(d) if d.is_finite() && d > 0.0 => Ok(d),
        Some(d) => bail!("--duration {d}: needs a positive number of seconds"),
        None => bail!(
            "{what}: pass --duration SECONDS (the clip's length; the window is checked against it)"
        ),
    }
}

fn images_clip(args: &Args, files: &[PathBuf]) -> Result<Clip> {
    let duration_s = clip_duration(
        args.duration,
        &format!("{}: images carry no time", args.input.display()),
    )?;
    let picked = spread(files.len(), usize::from(args.frames).max(1));
    let frames = picked
        .iter()
        .filter_map(|&i| files.get(i))
        .map(|p| {
            let label = p.file_name().map_or_else(
                || p.display().to_string(),
                |f| f.to_string_lossy().into_owned(),
            );
            read_image(p, label)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Clip {
        description: format!(
            "{} picture(s) of the person's attempt, in time order (of {} given)",
            frames.len(),
            files.len()
        ),
        frames,
        duration_s,
    })
}

/// Whether a program runs (`PROGRAM -version`).
fn have(program: &str) -> bool {
    Command::new(program)
        .arg("-version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The length of a video by `ffprobe`, s.
fn probe_duration(path: &Path) -> Option<f64> {
    let out = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-show_entries",
            "format=duration",
            "-of",
            "default=noprint_wrappers=1:nokey=1",
        ])
        .arg(path)
        .output()
        .ok()?;
    let d: f64 = String::from_utf8_lossy(&out.stdout).trim().parse().ok()?;
    (out.status.success() && d.is_finite() && d > 0.0).then_some(d)
}

/// A temporary folder removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(what: &str) -> Result<TempDir> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let dir = std::env::temp_dir().join(format!(
            "tracc-propose-{what}-{}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
        Ok(TempDir(dir))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn video_clip(args: &Args) -> Result<Clip> {
    let path = &args.input;
    let name = path.display().to_string();
    if !have("ffmpeg") {
        bail!(
            "{name}: reading a video needs `ffmpeg` on PATH, and it is not there: install ffmpeg (e.g. `apt-get install ffmpeg`), or extract frames yourself and pass the folder of images with --duration SECONDS"
        );
    }
    let duration_s = match args.duration {
        Some(_) => clip_duration(args.duration, &name)?,
        None => match probe_duration(path) {
            Some(d) => d,
            None => bail!(
                "{name}: `ffprobe` could not tell the video's length (is it installed?): pass --duration SECONDS"
            ),
        },
    };
    let n = usize::from(args.frames);
    let tmp = TempDir::new("video")?;
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        // Frame centres of n equal slices: never past the last frame of the file.
        let t = duration_s * (i as f64 + 0.5) / n as f64;
        let out = tmp.0.join(format!("frame{i}.png"));
        let run = Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-nostdin",
                "-y",
                "-ss",
                &format!("{t:.3}"),
                "-i",
            ])
            .arg(path)
            .args([
                "-frames:v",
                "1",
                "-vf",
                &format!("scale='min({VIDEO_FRAME_WIDTH_PX},iw)':-2"),
                "-f",
                "image2",
                "-c:v",
                "png",
            ])
            .arg(&out)
            .output()
            .with_context(|| format!("{name}: run ffmpeg"))?;
        if !run.status.success() || !out.is_file() {
            bail!(
                "{name}: ffmpeg could not extract the frame at {t:.3} s: {}",
                String::from_utf8_lossy(&run.stderr).trim()
            );
        }
        frames.push(read_image(&out, format!("t {t:.2} s"))?);
    }
    Ok(Clip {
        description: format!(
            "{n} frames of the video of the person's attempt, evenly spaced in time"
        ),
        frames,
        duration_s,
    })
}

// ---------------------------------------------------------------------------------------------
// Stick figures.

/// One pose to draw: keypoints (Z-up, m) and the feet's ground contact.
struct Pose {
    keypoints: KeypointFrame,
    contact: [bool; 2],
}

const LEFT: [u8; 3] = [31, 119, 180];
const RIGHT: [u8; 3] = [255, 127, 14];
const TRUNK: [u8; 3] = [60, 60, 60];
const CONTACT: [u8; 3] = [214, 39, 40];
/// One picture per frame, px.
const PANEL_PX: (u32, u32) = (420, 400);

/// The subject's facing direction in the floor plane at its first frame: the hip line turned a
/// quarter right (left hip − right hip, × up), +x if the hips coincide.
fn facing(k: &KeypointFrame) -> [f64; 2] {
    let (l, r) = (k[Keypoint::LeftHip.index()], k[Keypoint::RightHip.index()]);
    let lateral = [l[0] - r[0], l[1] - r[1]];
    let n = lateral[0].hypot(lateral[1]);
    if n > 1e-6 && n.is_finite() {
        [lateral[1] / n, -lateral[0] / n]
    } else {
        [1.0, 0.0]
    }
}

/// Side views of `n` frames spread over the motion, one PNG each. The view looks at the
/// subject's right side (it faces right, as at its first frame), each panel centred on the
/// pelvis with its forward travel in the title; left limbs blue, right limbs orange.
fn render_frames(poses: &[Pose], fps: f64, n: usize) -> Result<Vec<Frame>> {
    let Some(first) = poses.first() else {
        bail!("no frames to draw");
    };
    let f = facing(&first.keypoints);
    let along = |p: [f64; 3]| p[0] * f[0] + p[1] * f[1];
    let start = along(first.keypoints[Keypoint::Pelvis.index()]);
    let tmp = TempDir::new("frames")?;
    let mut out = Vec::with_capacity(n);
    for (i, k) in spread(poses.len(), n).into_iter().enumerate() {
        let Some(pose) = poses.get(k) else { continue };
        let kp = &pose.keypoints;
        let centre = along(kp[Keypoint::Pelvis.index()]);
        let to_view = |p: [f64; 3]| [along(p) - centre, p[2]];
        let side = |kp: Keypoint| {
            let name = kp.name();
            if name.starts_with("left_") {
                0
            } else if name.starts_with("right_") {
                2
            } else {
                1
            }
        };
        // Far (left) limbs first, then the trunk, then the near (right) limbs on top.
        let mut bones: Vec<(u8, plot::Segment)> = Keypoint::ALL
            .iter()
            .filter_map(|&c| {
                let p = c.parent()?;
                let s = side(c);
                Some((
                    s,
                    plot::Segment {
                        a: to_view(kp[p.index()]),
                        b: to_view(kp[c.index()]),
                        color: [LEFT, TRUNK, RIGHT][usize::from(s)],
                        width_px: 3,
                    },
                ))
            })
            .collect();
        bones.sort_by_key(|(s, _)| *s);
        let mut points: Vec<([f64; 2], [u8; 3])> =
            vec![(to_view(kp[Keypoint::Head.index()]), TRUNK)];
        for (side, toe) in [(0, Keypoint::LeftToe), (1, Keypoint::RightToe)] {
            if pose.contact[side] {
                points.push((to_view(kp[toe.index()]), CONTACT));
            }
        }
        let t = k as f64 / fps;
        let title = format!("t {t:.2} s  forward {:+.2} m", centre - start);
        let png = tmp.0.join(format!("frame{i}.png"));
        plot::figure_strip(
            &png,
            &[plot::Panel {
                title: title.clone(),
                segments: bones.into_iter().map(|(_, s)| s).collect(),
                points,
            }],
            1,
            plot::View {
                x_range_m: (-1.3, 1.3),
                y_range_m: (-0.1, 2.3),
                ground_y_m: Some(0.0),
                panel_px: PANEL_PX,
            },
        )
        .with_context(|| format!("draw frame {k}"))?;
        let bytes = std::fs::read(&png).with_context(|| format!("read back {}", png.display()))?;
        out.push(Frame {
            mime: "image/png",
            bytes,
            label: title,
        });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// The term library as the model is told it. The names come from tracc itself (serde, `NAMES`,
// `Event::ALL`); the descriptions and parameter lists are kept in step with `task::terms` by the
// unit tests below (every name, every parameter, optional ones, penalties, task restrictions).

/// A parameter's value kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Number,
    Flag,
    Body,
    Target,
    Surface,
    Event,
}

/// One parameter of a term.
struct Param {
    key: &'static str,
    kind: Kind,
    /// May be left out (null in the reply): the loader's default applies.
    optional: bool,
    meaning: &'static str,
}

/// One term of the library.
struct TermDoc {
    name: &'static str,
    penalty: bool,
    /// The tasks it is valid in (empty: every task).
    only: &'static [Task],
    what: &'static str,
    params: &'static [Param],
}

const fn p(key: &'static str, kind: Kind, meaning: &'static str) -> Param {
    Param {
        key,
        kind,
        optional: false,
        meaning,
    }
}

const fn opt(key: &'static str, kind: Kind, meaning: &'static str) -> Param {
    Param {
        key,
        kind,
        optional: true,
        meaning,
    }
}

const SIGMA_M_S: Param = p("sigma_m_s", Kind::Number, "linear-speed kernel width, m/s");
const SIGMA_RAD_S: Param = p(
    "sigma_rad_s",
    Kind::Number,
    "angular-speed kernel width, rad/s",
);

const TERMS: [TermDoc; 22] = [
    TermDoc {
        name: "approach",
        penalty: false,
        only: &[],
        what: "kernel exp(-(d/sigma)^2) of the distance d from the body point(s) to a target: 1 at the target, 0.37 at one sigma",
        params: &[
            p("body", Kind::Body, "the robot's point(s)"),
            p("target", Kind::Target, "the scene point"),
            p("sigma_m", Kind::Number, "kernel width, m (> 0)"),
            opt(
                "planar",
                Kind::Flag,
                "horizontal distance only (default false), e.g. pelvis over the box",
            ),
        ],
    },
    TermDoc {
        name: "contact",
        penalty: false,
        only: &[],
        what: "1 while the body touches the surface",
        params: &[
            p("body", Kind::Body, "a foot or palm selector (not pelvis)"),
            p("surface", Kind::Surface, "what it touches"),
        ],
    },
    TermDoc {
        name: "loaded-contact",
        penalty: false,
        only: &[],
        what: "min(1, F / (weight_fraction * m * g)) of the normal force F on the body from the surface",
        params: &[
            p("body", Kind::Body, "a foot or palm selector (not pelvis)"),
            p("surface", Kind::Surface, "what it touches"),
            p(
                "weight_fraction",
                Kind::Number,
                "share of the robot's weight that counts as fully loaded, in (0, 1]; 0.5 per foot when standing",
            ),
        ],
    },
    TermDoc {
        name: "latched",
        penalty: false,
        only: &[],
        what: "1 once the event has latched in the episode (an event of the task's own)",
        params: &[p("event", Kind::Event, "the event")],
    },
    TermDoc {
        name: "strike-speed",
        penalty: false,
        only: &[Task::KickTarget],
        what: "the strike's speed (fastest a foot moved while touching the pad) over speed_m_s, clamped to [0, 1]; 0 before the strike",
        params: &[p("speed_m_s", Kind::Number, "the speed that scores 1, m/s")],
    },
    TermDoc {
        name: "swing",
        penalty: false,
        only: &[],
        what: "a foot's speed toward the target over speed_m_s, clamped to [0, 1], times the kernel exp(-(d/sigma)^2) of its distance: paid while the foot swings at the target near it (a kick's forward swing)",
        params: &[
            p(
                "body",
                Kind::Body,
                "a foot selector (only feet carry a velocity)",
            ),
            p("target", Kind::Target, "what it swings at"),
            p(
                "speed_m_s",
                Kind::Number,
                "the speed toward the target that scores 1, m/s",
            ),
            p("sigma_m", Kind::Number, "distance kernel width, m (> 0)"),
        ],
    },
    TermDoc {
        name: "ball-speed-to-goal",
        penalty: false,
        only: &[Task::Football],
        what: "the ball's speed toward the goal over speed_m_s, clamped to [0, 1]",
        params: &[p("speed_m_s", Kind::Number, "the speed that scores 1, m/s")],
    },
    TermDoc {
        name: "ball-goal-distance",
        penalty: false,
        only: &[Task::Football],
        what: "kernel of the ball's horizontal distance to the goal mouth",
        params: &[p("sigma_m", Kind::Number, "kernel width, m")],
    },
    TermDoc {
        name: "hover",
        penalty: true,
        only: &[],
        what: "1 while the body is within distance_m of the target without touching it (a foot hovering by the ball, over the log)",
        params: &[
            p("body", Kind::Body, "a foot or palm selector (not pelvis)"),
            p("target", Kind::Target, "near what"),
            p("distance_m", Kind::Number, "how near counts as hovering, m"),
        ],
    },
    TermDoc {
        name: "inversion-progress",
        penalty: false,
        only: &[],
        what: "(1 - uprightness) / 2: 0 upright, 1 upside down",
        params: &[],
    },
    TermDoc {
        name: "feet-above-pelvis",
        penalty: false,
        only: &[],
        what: "the lower foot's height above the pelvis over height_m, clamped to [0, 1]",
        params: &[p("height_m", Kind::Number, "the height that scores 1, m")],
    },
    TermDoc {
        name: "log-progress",
        penalty: false,
        only: &[Task::LogWalk],
        what: "net displacement along the log since stepping on it over distance_m, in [0, 1]",
        params: &[p(
            "distance_m",
            Kind::Number,
            "the displacement that scores 1, m",
        )],
    },
    TermDoc {
        name: "invalid-contact",
        penalty: true,
        only: &[],
        what: "1 while a collider that is neither a foot nor (with allow_hands) a hand touches the floor or a scene object",
        params: &[opt(
            "allow_hands",
            Kind::Flag,
            "hands may touch (default false), e.g. a handstand",
        )],
    },
    TermDoc {
        name: "non-top-contact",
        penalty: true,
        only: &[Task::BoxJump, Task::Handstand, Task::LogWalk],
        what: "1 while a foot touches the task object off its working face (a box side, the log's lower half)",
        params: &[],
    },
    TermDoc {
        name: "upright",
        penalty: false,
        only: &[],
        what: "clamp((uprightness - min) / (1 - min), 0, 1); uprightness is the pelvis z axis' world-z component (1 upright)",
        params: &[opt(
            "min",
            Kind::Number,
            "uprightness that scores 0, in [-1, 1) (default 0)",
        )],
    },
    TermDoc {
        name: "pelvis-height",
        penalty: false,
        only: &[],
        what: "kernel of the pelvis height above the support under it around target_m (standing: 0.78 m)",
        params: &[
            p("target_m", Kind::Number, "target height, m"),
            p("sigma_m", Kind::Number, "kernel width, m"),
        ],
    },
    TermDoc {
        name: "low-linear-velocity",
        penalty: false,
        only: &[],
        what: "kernel of the pelvis linear speed",
        params: &[SIGMA_M_S],
    },
    TermDoc {
        name: "low-angular-velocity",
        penalty: false,
        only: &[],
        what: "kernel of the pelvis angular speed",
        params: &[SIGMA_RAD_S],
    },
    TermDoc {
        name: "stability",
        penalty: false,
        only: &[],
        what: "both speed kernels times max(0, uprightness)",
        params: &[SIGMA_M_S, SIGMA_RAD_S],
    },
    TermDoc {
        name: "controlled-standing",
        penalty: false,
        only: &[],
        what: "both feet touch the surface, times both speed kernels",
        params: &[
            p("surface", Kind::Surface, "what the feet stand on"),
            SIGMA_M_S,
            SIGMA_RAD_S,
        ],
    },
    TermDoc {
        name: "settled",
        penalty: false,
        only: &[],
        what: "1 while settled: the pelvis moves slower than 0.3 m/s and turns slower than 1 rad/s",
        params: &[],
    },
    TermDoc {
        name: "not-fallen",
        penalty: false,
        only: &[],
        what: "1 while the robot has not fallen (no trunk contact, pelvis above 0.30 m)",
        params: &[],
    },
];

/// Every body selector, with what it means.
const BODIES: [(Body, &str); 9] = [
    (Body::LeftFoot, "the left foot"),
    (Body::RightFoot, "the right foot"),
    (Body::EitherFoot, "whichever foot does best"),
    (Body::BothFeet, "both feet (the mean of their values)"),
    (Body::LeftPalm, "the left palm"),
    (Body::RightPalm, "the right palm"),
    (Body::EitherPalm, "whichever palm does best"),
    (Body::BothPalms, "both palms (mean)"),
    (
        Body::Pelvis,
        "the pelvis origin (not for contact, loaded-contact or hover)",
    ),
];

/// Every target, with what it is.
const TARGETS: [(Target, &str); 8] = [
    (Target::Pad, "the kick pad's centre"),
    (Target::Ball, "the ball (distance to its surface)"),
    (Target::Goal, "the goal mouth's centre"),
    (
        Target::LandingRegion,
        "the landing region's centre on the floor",
    ),
    (Target::BoxTop, "the centre of the box's top face"),
    (Target::HandPatch, "the centre of the hand patch's top"),
    (Target::LogEnd, "the top of the log's far end"),
    (Target::LogTop, "the log's top line nearest to the point"),
];

/// Every contact surface, with what it is.
const SURFACES: [(SurfaceSel, &str); 5] = [
    (SurfaceSel::Floor, "the floor anywhere"),
    (
        SurfaceSel::Object,
        "the task object's working face (kick pad, box top, hand patch top, log top); not in football or backflip",
    ),
    (SurfaceSel::Ball, "the ball"),
    (
        SurfaceSel::LandingRegion,
        "the floor inside the landing region",
    ),
    (SurfaceSel::Any, "anything (floor, object, ball)"),
];

/// The spec name serde gives a unit enum value (`both-feet`, `box-top`, …).
fn serde_name<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// The tasks a spec may be for (flat is none).
fn tasks() -> impl Iterator<Item = Task> {
    Task::ALL.into_iter().filter(|t| *t != Task::Flat)
}

/// What a task is, its scene and its success criterion (fixed by tracc: Table IV).
fn task_doc(task: Task) -> String {
    let up = success::UPRIGHT_MIN;
    let hold = success::hold_s(task);
    let (what, criterion) = match task {
        Task::KickTarget => (
            "strike a kick pad with a foot, then recover",
            format!(
                "the strike has latched at >= {} m/s, upright >= {up}, settled",
                success::STRIKE_SPEED_MIN_M_S
            ),
        ),
        Task::Football => (
            "kick a ball into a goal region",
            format!("the ball has entered the goal region, upright >= {up}, settled"),
        ),
        Task::Backflip => (
            "a backflip onto a landing region behind the start",
            format!(
                "the pelvis has been fully inverted, both feet touch the floor inside the landing region, upright >= {up}, settled"
            ),
        ),
        Task::BoxJump => (
            "jump onto a box and stand on its top",
            format!("both feet touch the box's top face, upright >= {up}, settled"),
        ),
        Task::Handstand => (
            "a handstand on a hand-support patch",
            format!(
                "both hands touch the support patch, both feet >= {} m above the pelvis",
                success::FEET_ABOVE_PELVIS_M
            ),
        ),
        Task::LogWalk => (
            "walk along a narrow log",
            format!(
                "net displacement along the log since stepping on it >= {} m, never fallen",
                success::LOG_DISTANCE_M
            ),
        ),
        Task::Flat => ("floor only", String::from("none")),
    };
    let held = if hold > 0.0 && hold.is_finite() {
        format!(", held {hold} s")
    } else {
        String::new()
    };
    format!("- `{task}`: {what}. Success (fixed): {criterion}{held}.")
}

fn kind_doc(kind: Kind) -> &'static str {
    match kind {
        Kind::Number => "number",
        Kind::Flag => "true/false",
        Kind::Body => "body selector",
        Kind::Target => "target",
        Kind::Surface => "surface",
        Kind::Event => "event",
    }
}

fn term_doc(t: &TermDoc) -> String {
    let mut s = format!(
        "- `{}` ({}{}): {}.",
        t.name,
        if t.penalty {
            "PENALTY, weight < 0"
        } else {
            "reward, weight > 0"
        },
        if t.only.is_empty() {
            String::new()
        } else {
            let names: Vec<&str> = t.only.iter().map(|t| t.name()).collect();
            format!("; only in {}", names.join(", "))
        },
        t.what
    );
    if t.params.is_empty() {
        s.push_str(" No parameters.");
    }
    for prm in t.params {
        let _ = write!(
            s,
            "\n    - `{}` ({}{}): {}",
            prm.key,
            kind_doc(prm.kind),
            if prm.optional {
                ", optional: null for the default"
            } else {
                ""
            },
            prm.meaning
        );
    }
    s
}

/// The system and user texts of the request.
fn prompt(args: &Args, clip: &Clip) -> (String, String) {
    let system = String::from(
        "You are the task-proposal step of tracc, which teaches a Unitree G1 humanoid robot (29 joints, 1.3 m tall, pelvis 0.78 m above the floor when standing) a whole-body skill from one video of a person who tried the skill and failed. From the pictures of the attempt and the user's hint you infer what the person meant to achieve and write a task spec: the intended outcome, three reward candidates built only from tracc's reward-term library, and the Point-of-No-Return window. Reply with JSON that follows the given schema exactly, and nothing else.",
    );
    let mut u = String::new();
    let _ = writeln!(u, "Task hint from the user: {}", args.task_hint.trim());
    if let Some(t) = args.task {
        let _ = writeln!(
            u,
            "The task is `{t}` (given by the user): the reply's `task` must be `{t}`."
        );
    }
    let _ = writeln!(
        u,
        "\nThe clip lasts {:.3} s. The pictures are {}:",
        clip.duration_s, clip.description
    );
    for (i, f) in clip.frames.iter().enumerate() {
        let _ = writeln!(u, "  picture {}: {}", i + 1, f.label);
    }
    if clip.description.starts_with("stick figures") {
        let _ = writeln!(
            u,
            "Stick figures are seen from the subject's right side, facing right as at the first frame; each panel is centred on the pelvis (its forward travel since the first frame is in the title); heights are true, the grey line is the floor at 0 m; left limbs are blue, right limbs orange, trunk and head dark grey. Task objects are not drawn."
        );
    }
    u.push_str("\nTasks (pick the one the person attempted; each has its own scene):\n");
    for t in tasks() {
        let _ = writeln!(u, "{}", task_doc(t));
    }
    u.push_str(
        "Success criteria are fixed by tracc (the method's Table IV): never propose them; design rewards that lead to them.\n",
    );
    u.push_str(
        "\nReward-term library. A candidate's task reward is sum_k weight_k * gate_k * value_k, every value in [0, 1]. Each term has `term` (its library name), `weight` (non-zero, at most 1 in magnitude, positive for rewards, negative for penalties), an optional `name` (its column name; unique within the candidate, needed when a term is used twice; null: the library name), its parameters, and optional gates `after` (counts only once the event has latched) and `until` (only before it), each an event of the same task or null. Terms:\n",
    );
    for t in &TERMS {
        let _ = writeln!(u, "{}", term_doc(t));
    }
    u.push_str("\nBody selectors:\n");
    for (b, what) in &BODIES {
        let _ = writeln!(u, "- `{}`: {what}", serde_name(b));
    }
    u.push_str("\nTargets (each exists only in its task's scene):\n");
    for (t, what) in &TARGETS {
        let _ = writeln!(u, "- `{}` ({}): {what}", serde_name(t), t.task());
    }
    u.push_str("\nSurfaces:\n");
    for (s, what) in &SURFACES {
        let only = s
            .task()
            .map(|t| format!(" (only in {t})"))
            .unwrap_or_default();
        let _ = writeln!(u, "- `{}`{only}: {what}", serde_name(s));
    }
    u.push_str("\nEvents (latch once per episode; each belongs to one task):\n");
    for e in Event::ALL {
        let _ = writeln!(u, "- `{}` ({})", e.name(), e.task());
    }
    let _ = write!(
        u,
        "\nThe reply:
- `task`: the task's name; `outcome`: the intended outcome in one or two sentences.
- `ponr_window_s`: [tau_min, tau_max], seconds from the clip's start, 0 <= tau_min <= tau_max <= {d:.3} (the clip's end). The Point of No Return is the moment after which the person's failure could no longer be avoided; tracc has the robot track the person's motion up to a release time drawn from this window and then complete the task on its own, so the window brackets that moment: the motion before it is worth imitating, the failure after it is not. The window is a training prior: tracc measures the best release time itself later.
- `completion_s`: seconds allowed after the release to complete the task before the success hold starts counting (> 0; 1.5 to 3 s is typical).
- `candidates`: exactly {K} reward candidates with distinct names, the FIRST the closest to the intended behaviour, the others plausible alternatives (other weightings, gates or terms). Each has `name`, `note` (what it encourages), `set_to_one_on_success` (true: the task reward is exactly 1 while the success condition holds) and `terms` (at least one with a positive weight).\n",
        d = clip.duration_s
    );
    let example_task = args.task.unwrap_or(Task::KickTarget);
    if let Some(text) = bundled_text(example_task) {
        let _ = write!(
            u,
            "\nAn example: tracc's bundled spec for `{example_task}` (TOML, as tracc stores specs; its window is for another, 10.4 s clip). Your reply is JSON with the same fields (no `format`):\n```toml\n{}\n```\n",
            text.trim()
        );
    }
    (system, u)
}

// ---------------------------------------------------------------------------------------------
// The reply's JSON schema (strict: every property required, optional ones nullable).

fn string_enum(values: Vec<String>, nullable: bool) -> Value {
    if nullable {
        let mut v: Vec<Value> = values.into_iter().map(Value::String).collect();
        v.push(Value::Null);
        json!({"type": ["string", "null"], "enum": v})
    } else {
        json!({"type": "string", "enum": values})
    }
}

/// The schema of the reply. With a known task, targets, events and task-only terms of other
/// tasks are left out of it.
fn reply_schema(task: Option<Task>) -> Value {
    let in_task = |t: Task| task.is_none_or(|k| k == t);
    let events: Vec<String> = Event::ALL
        .iter()
        .filter(|e| in_task(e.task()))
        .map(|e| e.name().to_string())
        .collect();
    let targets: Vec<String> = TARGETS
        .iter()
        .filter(|(t, _)| in_task(t.task()))
        .map(|(t, _)| serde_name(t))
        .collect();
    let surfaces: Vec<String> = SURFACES
        .iter()
        .filter(|(s, _)| s.task().is_none_or(in_task))
        .map(|(s, _)| serde_name(s))
        .collect();
    let bodies: Vec<String> = BODIES.iter().map(|(b, _)| serde_name(b)).collect();
    let variants: Vec<Value> = TERMS
        .iter()
        .filter(|t| t.only.is_empty() || t.only.iter().any(|k| in_task(*k)))
        .map(|t| {
            let mut props = serde_json::Map::new();
            props.insert("term".into(), json!({"type": "string", "enum": [t.name]}));
            props.insert(
                "name".into(),
                json!({"type": ["string", "null"], "description": "column name, unique within the candidate; null: the term's name"}),
            );
            props.insert(
                "weight".into(),
                json!({"type": "number", "description": if t.penalty { "negative, at least -1 (a penalty)" } else { "positive, at most 1" }}),
            );
            for prm in t.params {
                let base = match prm.kind {
                    Kind::Number => json!({"type": if prm.optional { json!(["number", "null"]) } else { json!("number") }}),
                    Kind::Flag => json!({"type": if prm.optional { json!(["boolean", "null"]) } else { json!("boolean") }}),
                    Kind::Body => string_enum(bodies.clone(), prm.optional),
                    Kind::Target => string_enum(targets.clone(), prm.optional),
                    Kind::Surface => string_enum(surfaces.clone(), prm.optional),
                    Kind::Event => string_enum(events.clone(), prm.optional),
                };
                let mut base = base;
                if let Some(o) = base.as_object_mut() {
                    o.insert("description".into(), Value::String(prm.meaning.into()));
                }
                props.insert(prm.key.into(), base);
            }
            props.insert("after".into(), string_enum(events.clone(), true));
            props.insert("until".into(), string_enum(events.clone(), true));
            let required: Vec<String> = props.keys().cloned().collect();
            json!({
                "type": "object",
                "properties": props,
                "required": required,
                "additionalProperties": false,
            })
        })
        .collect();
    let task_names: Vec<String> = tasks()
        .filter(|t| in_task(*t))
        .map(|t| t.name().to_string())
        .collect();
    json!({
        "type": "object",
        "properties": {
            "task": {"type": "string", "enum": task_names},
            "outcome": {"type": "string"},
            "ponr_window_s": {
                "type": "array",
                "items": {"type": "number"},
                "minItems": 2,
                "maxItems": 2,
                "description": "[tau_min, tau_max], s from the clip's start"
            },
            "completion_s": {"type": "number"},
            "candidates": {
                "type": "array",
                "minItems": K,
                "maxItems": K,
                "items": {
                    "type": "object",
                    "properties": {
                        "name": {"type": "string"},
                        "note": {"type": "string"},
                        "set_to_one_on_success": {"type": "boolean"},
                        "terms": {"type": "array", "minItems": 1, "items": {"anyOf": variants}}
                    },
                    "required": ["name", "note", "set_to_one_on_success", "terms"],
                    "additionalProperties": false
                }
            }
        },
        "required": ["task", "outcome", "ponr_window_s", "completion_s", "candidates"],
        "additionalProperties": false
    })
}

fn request_body(endpoint: &Endpoint, args: &Args, clip: &Clip) -> Value {
    let (system, user) = prompt(args, clip);
    let b64 = base64::engine::general_purpose::STANDARD;
    let mut content = vec![json!({"type": "text", "text": user})];
    for f in &clip.frames {
        content.push(json!({
            "type": "image_url",
            "image_url": {"url": format!("data:{};base64,{}", f.mime, b64.encode(&f.bytes))}
        }));
    }
    json!({
        "model": endpoint.model,
        "messages": [
            {"role": "system", "content": system},
            {"role": "user", "content": content}
        ],
        "response_format": {
            "type": "json_schema",
            "json_schema": {"name": SCHEMA_NAME, "strict": true, "schema": reply_schema(args.task)}
        }
    })
}

// ---------------------------------------------------------------------------------------------
// The call.

/// At most `n` characters of `s`, marked when cut.
fn excerpt(s: &str, n: usize) -> String {
    let s = s.trim();
    match s.char_indices().nth(n) {
        Some((i, _)) => format!("{}…", &s[..i]),
        None => s.to_string(),
    }
}

/// POST the request; the reply's `choices[0].message.content`.
// rustls deprecates its `ring` provider for lacking post-quantum key exchange; tracc uses it
// anyway: TLS works the same, and `aws-lc-rs` (ureq's default) is a much larger C build.
#[allow(deprecated)]
fn complete(endpoint: &Endpoint, body: &Value, timeout_s: u64) -> Result<String> {
    // A base given with the endpoint's path already on it is taken as it is.
    let url = if endpoint.base_url.ends_with("/chat/completions") {
        endpoint.base_url.clone()
    } else {
        format!("{}/chat/completions", endpoint.base_url)
    };
    let tls = ureq::tls::TlsConfig::builder()
        .provider(ureq::tls::TlsProvider::Rustls)
        .unversioned_rustls_crypto_provider(Arc::new(rustls::crypto::ring::default_provider()))
        .build();
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .tls_config(tls)
        .http_status_as_error(false)
        .timeout_connect(Some(Duration::from_secs(30)))
        .timeout_global(Some(Duration::from_secs(timeout_s.max(1))))
        .build()
        .into();
    let text = serde_json::to_string(body).context("serialise the request")?;
    let mut req = agent.post(&url).header("Content-Type", "application/json");
    if let Some(k) = &endpoint.key {
        req = req.header("Authorization", &format!("Bearer {}", k.0));
    }
    let mut resp = req
        .send(&text)
        .map_err(|e| anyhow::anyhow!("POST {url}: {}", endpoint.scrub(&e.to_string())))?;
    let status = resp.status();
    let reply = resp
        .body_mut()
        .with_config()
        .limit(MAX_REPLY_BYTES)
        .read_to_string()
        .map_err(|e| {
            anyhow::anyhow!(
                "POST {url}: reading the reply: {}",
                endpoint.scrub(&e.to_string())
            )
        })?;
    let reply = endpoint.scrub(&reply);
    let json: Option<Value> = serde_json::from_str(&reply).ok();
    if status.as_u16() != 200 {
        // OpenAI-style `{"error": {"message": …}}`, else `{"error": "…"}`, else the body.
        let message = json
            .as_ref()
            .and_then(|j| {
                j.pointer("/error/message")
                    .or_else(|| j.get("error"))
                    .or_else(|| j.get("message"))
                    .or_else(|| j.get("detail"))
            })
            .map(|m| m.as_str().map_or_else(|| m.to_string(), str::to_string))
            .unwrap_or_else(|| reply.clone());
        bail!(
            "POST {url}: the server answered HTTP {status}: {}",
            excerpt(&message, 1000)
        );
    }
    let Some(json) = json else {
        bail!(
            "POST {url}: the server's reply is not JSON: {:?}",
            excerpt(&reply, 300)
        );
    };
    let message = json.pointer("/choices/0/message");
    if let Some(r) = message
        .and_then(|m| m.get("refusal"))
        .and_then(Value::as_str)
    {
        bail!("POST {url}: the model refused: {}", excerpt(r, 1000));
    }
    let content = match message.and_then(|m| m.get("content")) {
        Some(Value::String(s)) => s.clone(),
        // Some servers give a list of parts.
        Some(Value::Array(parts)) => parts
            .iter()
            .filter_map(|p| p.get("text").and_then(Value::as_str))
            .collect::<String>(),
        _ => bail!(
            "POST {url}: the server's reply has no choices[0].message.content: {}",
            excerpt(&reply, 300)
        ),
    };
    if content.trim().is_empty() {
        let why = json
            .pointer("/choices/0/finish_reason")
            .and_then(Value::as_str)
            .map(|r| format!(" (finish_reason `{r}`)"))
            .unwrap_or_default();
        bail!("POST {url}: the model's reply is empty{why}");
    }
    Ok(content)
}

// ---------------------------------------------------------------------------------------------
// The reply → a TaskSpec, through tracc's loader.

/// JSON → TOML: nulls (optional fields left out) are dropped, numbers become floats (every
/// number of a spec is one). `path` names the field in errors.
fn to_toml(v: &Value, path: &str) -> Result<Option<toml::Value>, String> {
    Ok(Some(match v {
        Value::Null => return Ok(None),
        Value::Bool(b) => toml::Value::Boolean(*b),
        Value::Number(n) => match n.as_f64() {
            Some(x) if x.is_finite() => toml::Value::Float(x),
            _ => return Err(format!("{path}: {n} is not a finite number")),
        },
        Value::String(s) => toml::Value::String(s.clone()),
        Value::Array(items) => {
            let mut out = Vec::with_capacity(items.len());
            for (i, x) in items.iter().enumerate() {
                match to_toml(x, &format!("{path}[{i}]"))? {
                    Some(t) => out.push(t),
                    None => return Err(format!("{path}[{i}]: null in a list")),
                }
            }
            toml::Value::Array(out)
        }
        Value::Object(map) => {
            let mut t = toml::Table::new();
            for (k, x) in map {
                let sub = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                if let Some(y) = to_toml(x, &sub)? {
                    t.insert(k.clone(), y);
                }
            }
            toml::Value::Table(t)
        }
    }))
}

/// Strip a Markdown code fence around the JSON (servers without strict schemas add one).
fn unfence(content: &str) -> &str {
    let t = content.trim();
    let Some(rest) = t.strip_prefix("```") else {
        return t;
    };
    let body = rest.split_once('\n').map_or("", |(_, b)| b);
    body.trim_end().strip_suffix("```").unwrap_or(body).trim()
}

/// Why a reply is refused.
#[derive(Debug)]
struct Refusal(String);

/// Validate the model's reply into a spec: JSON, then TOML text read by [`TaskSpec::parse`]
/// (every check of the loader), the task if one was given, K candidates, the window inside the
/// clip.
fn spec_from_reply(
    content: &str,
    task: Option<Task>,
    duration_s: f64,
) -> Result<TaskSpec, Refusal> {
    let json: Value = serde_json::from_str(unfence(content))
        .map_err(|e| Refusal(format!("the reply is not JSON ({e})")))?;
    if !json.is_object() {
        return Err(Refusal("the reply is JSON but not an object".into()));
    }
    let Some(toml::Value::Table(mut table)) = to_toml(&json, "").map_err(Refusal)? else {
        return Err(Refusal("the reply is JSON but not an object".into()));
    };
    table
        .entry("format")
        .or_insert_with(|| toml::Value::String(task::spec::FORMAT.into()));
    let text = toml::to_string(&table)
        .map_err(|e| Refusal(format!("the reply cannot be restated as TOML: {e}")))?;
    // Lines of the restated text mean nothing to the user: report field and reason.
    let why = |e: task::SpecError| Refusal(format!("{}: {}", e.field, e.message));
    let spec = TaskSpec::parse(&text, "<reply>").map_err(why)?;
    if let Some(t) = task
        && spec.task() != t
    {
        return Err(Refusal(format!(
            "task: the reply is for `{}`, not `{t}` (--task)",
            spec.task
        )));
    }
    if spec.candidates.len() != K {
        return Err(Refusal(format!(
            "candidates: the method uses K = {K} reward candidates, the reply has {}",
            spec.candidates.len()
        )));
    }
    spec.validate_for_clip(duration_s).map_err(why)?;
    Ok(spec)
}

/// One line: no control characters.
fn one_line(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect()
}

/// Write text atomically (temporary file beside it, then rename).
fn write_atomically(path: &Path, text: &str) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let result = std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .with_context(|| format!("write {}", path.display()));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Run `trainer propose-task`; returns the written spec.
pub fn run(args: &Args) -> Result<TaskSpec> {
    if args.task == Some(Task::Flat) {
        bail!("--task flat: the flat scene has no task to propose");
    }
    if args.task_hint.trim().is_empty() {
        bail!("--task-hint is empty: say in words what the person was trying to do");
    }
    let endpoint = Endpoint::from(args)?;
    let clip = load_clip(args)?;
    if clip.frames.is_empty() {
        bail!("{}: no frames to show the model", args.input.display());
    }
    let body = request_body(&endpoint, args, &clip);
    println!(
        "asking `{}` at {} ({}) about {} ({} picture(s), {:.3} s clip)",
        endpoint.model,
        endpoint.base_url,
        endpoint.key_var.map_or_else(
            || "no API key set: no Authorization header".to_string(),
            |v| format!("key from {v}")
        ),
        args.input.display(),
        clip.frames.len(),
        clip.duration_s
    );
    let content = complete(&endpoint, &body, args.timeout_s)?;
    let spec = match spec_from_reply(&content, args.task, clip.duration_s) {
        Ok(s) => s,
        Err(Refusal(why)) => {
            eprintln!(
                "the model's reply:\n{}",
                excerpt(&endpoint.scrub(&content), 4000)
            );
            bail!("the model's reply was refused, nothing written: {why}");
        }
    };
    let mut text = String::new();
    let _ = writeln!(
        text,
        "# Proposed by `trainer propose-task` with `{}` from {}.",
        one_line(&endpoint.model),
        one_line(&args.input.display().to_string())
    );
    let _ = writeln!(text, "# Hint: {}", one_line(args.task_hint.trim()));
    text.push_str(&spec.to_toml());
    let out_name = args.output.display().to_string();
    let again = TaskSpec::parse(&text, &out_name)
        .map_err(|e| anyhow::anyhow!("the spec does not read back before writing: {e}"))?;
    if again.candidates != spec.candidates || again.ponr_window_s != spec.ponr_window_s {
        bail!("{out_name}: the spec does not read back equal; not written");
    }
    write_atomically(&args.output, &text)?;
    println!("proposed task `{}`: {}", spec.task, spec.outcome);
    println!(
        "  PoNR window [{:.3}, {:.3}] s of the {:.3} s clip; completion {:.3} s",
        spec.ponr_window_s[0], spec.ponr_window_s[1], clip.duration_s, spec.completion_s
    );
    for (i, c) in spec.candidates.iter().enumerate() {
        let terms: Vec<&str> = c.terms.iter().map(|t| t.name.as_str()).collect();
        println!(
            "  candidate {i} `{}`{}: {}",
            c.name,
            if c.set_to_one_on_success {
                " (1 on success)"
            } else {
                ""
            },
            terms.join(", ")
        );
    }
    println!("  wrote {out_name}");
    Ok(spec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use task::terms::TermKind;

    /// Compile-time checks that the lists name every variant: a new variant breaks the match.
    #[allow(dead_code)]
    fn every_variant_listed(b: Body, t: Target, s: SurfaceSel) -> usize {
        let b = match b {
            Body::LeftFoot
            | Body::RightFoot
            | Body::EitherFoot
            | Body::BothFeet
            | Body::LeftPalm
            | Body::RightPalm
            | Body::EitherPalm
            | Body::BothPalms
            | Body::Pelvis => BODIES.len(),
        };
        let t = match t {
            Target::Pad
            | Target::Ball
            | Target::Goal
            | Target::LandingRegion
            | Target::BoxTop
            | Target::HandPatch
            | Target::LogEnd
            | Target::LogTop => TARGETS.len(),
        };
        let s = match s {
            SurfaceSel::Floor
            | SurfaceSel::Object
            | SurfaceSel::Ball
            | SurfaceSel::LandingRegion
            | SurfaceSel::Any => SURFACES.len(),
        };
        b + t + s
    }

    /// A term of the library with example parameters valid in `task`.
    fn example(t: &TermDoc, task: Task, skip: Option<&str>) -> toml::Table {
        let mut tb = toml::Table::new();
        tb.insert("term".into(), toml::Value::String(t.name.into()));
        let target = TARGETS
            .iter()
            .find(|(x, _)| x.task() == task)
            .map(|(x, _)| serde_name(x));
        let event = Event::ALL
            .iter()
            .find(|e| e.task() == task)
            .map(|e| e.name().to_string());
        for prm in t.params.iter().filter(|p| Some(p.key) != skip) {
            let v = match prm.kind {
                Kind::Number => toml::Value::Float(0.5),
                Kind::Flag => toml::Value::Boolean(false),
                Kind::Body => toml::Value::String("both-feet".into()),
                Kind::Target => toml::Value::String(target.clone().unwrap_or_default()),
                Kind::Surface => toml::Value::String("floor".into()),
                Kind::Event => toml::Value::String(event.clone().unwrap_or_default()),
            };
            tb.insert(prm.key.into(), v);
        }
        tb
    }

    fn kind(tb: toml::Table) -> Result<TermKind, String> {
        toml::Value::Table(tb)
            .try_into()
            .map_err(|e: toml::de::Error| e.to_string())
    }

    #[test]
    fn the_term_docs_match_the_library() {
        let names: Vec<&str> = TERMS.iter().map(|t| t.name).collect();
        assert_eq!(names, TermKind::NAMES);
        for t in &TERMS {
            let task = t.only.first().copied().unwrap_or(Task::KickTarget);
            let k = kind(example(t, task, None)).unwrap_or_else(|e| panic!("{}: {e}", t.name));
            assert_eq!(k.name(), t.name);
            assert_eq!(k.is_penalty(), t.penalty, "{}", t.name);
            // Every parameter the library has is documented, and only those.
            let Ok(toml::Value::Table(back)) = toml::Value::try_from(k) else {
                panic!("{}: does not serialise", t.name)
            };
            let mut keys: Vec<&str> = back
                .keys()
                .map(String::as_str)
                .filter(|k| *k != "term")
                .collect();
            let mut documented: Vec<&str> = t.params.iter().map(|p| p.key).collect();
            keys.sort_unstable();
            documented.sort_unstable();
            assert_eq!(keys, documented, "{}", t.name);
            // Optional means the loader has a default; required means it refuses the omission.
            for prm in t.params {
                let r = kind(example(t, task, Some(prm.key)));
                assert_eq!(r.is_ok(), prm.optional, "{}.{}: {r:?}", t.name, prm.key);
            }
            // The task restriction is the library's.
            for other in tasks() {
                let k = kind(example(t, other, None)).unwrap_or_else(|e| panic!("{}: {e}", t.name));
                let allowed = t.only.is_empty() || t.only.contains(&other);
                assert_eq!(
                    k.check(other).is_ok(),
                    allowed,
                    "{} in {other}: {:?}",
                    t.name,
                    k.check(other)
                );
            }
        }
        for (b, _) in &BODIES {
            let name = serde_name(b);
            assert_eq!(
                serde_json::from_value::<Body>(Value::String(name.clone())).ok(),
                Some(*b),
                "{name}"
            );
        }
        for (s, _) in &SURFACES {
            assert!(!serde_name(s).is_empty());
        }
        for (t, _) in &TARGETS {
            assert!(!serde_name(t).is_empty());
        }
    }

    /// A JSON reply built from a bundled spec (the way a model would write it).
    fn reply_of(spec: &TaskSpec) -> Value {
        let candidates: Vec<Value> = spec
            .candidates
            .iter()
            .map(|c| {
                let terms: Vec<Value> = c
                    .terms
                    .iter()
                    .map(|t| {
                        let mut o = serde_json::to_value(t.kind).unwrap_or_default();
                        if let Some(m) = o.as_object_mut() {
                            m.insert("name".into(), json!(t.name));
                            m.insert("weight".into(), json!(t.weight));
                            m.insert("after".into(), json!(t.after.map(Event::name)));
                            m.insert("until".into(), json!(t.until.map(Event::name)));
                        }
                        o
                    })
                    .collect();
                json!({"name": c.name, "note": c.note, "set_to_one_on_success": c.set_to_one_on_success, "terms": terms})
            })
            .collect();
        json!({
            "task": spec.task,
            "outcome": spec.outcome,
            "ponr_window_s": spec.ponr_window_s,
            "completion_s": spec.completion_s,
            "candidates": candidates,
        })
    }

    #[test]
    fn every_bundled_spec_passes_as_a_reply_and_comes_back_equal() {
        for t in tasks() {
            let Some(spec) = TaskSpec::bundled(t) else {
                panic!("{t}: no bundled spec")
            };
            let reply = reply_of(&spec).to_string();
            let got =
                spec_from_reply(&reply, Some(t), 10.4).unwrap_or_else(|e| panic!("{t}: {e:?}"));
            assert_eq!(got.candidates, spec.candidates, "{t}");
            assert_eq!(got.ponr_window_s, spec.ponr_window_s);
            // In a fence, too.
            let fenced = format!("```json\n{reply}\n```");
            assert!(spec_from_reply(&fenced, None, 10.4).is_ok(), "{t}");
            // The wrong task, a short clip.
            let other = if t == Task::Football {
                Task::KickTarget
            } else {
                Task::Football
            };
            let e = spec_from_reply(&reply, Some(other), 10.4).unwrap_err();
            assert!(e.0.contains("not `"), "{e:?}");
            let e = spec_from_reply(&reply, None, spec.ponr_window_s[1] - 0.1).unwrap_err();
            assert!(e.0.contains("outside the clip"), "{e:?}");
        }
    }

    #[test]
    fn malformed_replies_are_refused_with_the_field() {
        let Some(spec) = TaskSpec::bundled(Task::KickTarget) else {
            panic!("no bundled kick-target")
        };
        let good = reply_of(&spec);
        let refused = |v: &Value| spec_from_reply(&v.to_string(), None, 10.4).unwrap_err().0;
        let mut v = good.clone();
        v["candidates"][0]["terms"][1]["term"] = json!("kick-hard");
        let e = refused(&v);
        assert!(
            e.contains("unknown term `kick-hard`") && e.contains("candidates[0].terms[1].term"),
            "{e}"
        );
        let mut v = good.clone();
        v["candidates"][1]["terms"][0]["weight"] = json!(-0.2);
        assert!(refused(&v).contains("must be positive"));
        let mut v = good.clone();
        v["candidates"][2]["terms"][7]["weight"] = json!(0.1);
        assert!(refused(&v).contains("is a penalty"));
        let mut v = good.clone();
        v["candidates"][0]["terms"][0]["weight"] = json!(1.5);
        assert!(refused(&v).contains("at most 1"));
        let mut v = good.clone();
        if let Some(o) = v.as_object_mut() {
            o.remove("outcome");
        }
        assert!(refused(&v).contains("outcome"), "{}", refused(&v));
        let mut v = good.clone();
        v["ponr_window_s"] = json!([3.0, 2.0]);
        assert!(refused(&v).contains("ponr_window_s"));
        let mut v = good.clone();
        v["ponr_window_s"] = json!([2.0, null]);
        assert!(refused(&v).contains("null in a list"));
        let mut v = good.clone();
        v["candidates"] = json!([good["candidates"][0], good["candidates"][1]]);
        assert!(refused(&v).contains("K = 3"));
        let mut v = good.clone();
        v["horizon_s"] = json!(9);
        assert!(refused(&v).contains("horizon_s"), "{}", refused(&v));
        let mut v = good.clone();
        v["candidates"][0]["terms"][2]["after"] = json!("inversion");
        assert!(refused(&v).contains("belongs to backflip"));
        // Nulls for optional fields are the loader's defaults.
        let mut v = good.clone();
        v["candidates"][0]["terms"][0]["planar"] = Value::Null;
        v["candidates"][0]["terms"][0]["name"] = Value::Null;
        let s = spec_from_reply(&v.to_string(), None, 10.4).unwrap_or_else(|e| panic!("{e:?}"));
        assert_eq!(s.candidates[0].terms[0].name, "approach");
        assert!(
            spec_from_reply("The person wanted to kick.", None, 10.4)
                .unwrap_err()
                .0
                .contains("not JSON")
        );
        assert!(
            spec_from_reply("[1, 2]", None, 10.4)
                .unwrap_err()
                .0
                .contains("not an object")
        );
    }

    #[test]
    fn the_schema_is_strict_and_narrows_to_a_known_task() {
        fn check_strict(v: &Value, path: &str) {
            if let Some(o) = v.as_object() {
                if o.get("type") == Some(&json!("object")) {
                    let props = o["properties"]
                        .as_object()
                        .unwrap_or_else(|| panic!("{path}"));
                    let req: Vec<&str> = o["required"]
                        .as_array()
                        .unwrap_or_else(|| panic!("{path}"))
                        .iter()
                        .filter_map(Value::as_str)
                        .collect();
                    assert_eq!(req.len(), props.len(), "{path}");
                    assert!(props.keys().all(|k| req.contains(&k.as_str())), "{path}");
                    assert_eq!(o["additionalProperties"], json!(false), "{path}");
                }
                for (k, x) in o {
                    check_strict(x, &format!("{path}.{k}"));
                }
            } else if let Some(a) = v.as_array() {
                for (i, x) in a.iter().enumerate() {
                    check_strict(x, &format!("{path}[{i}]"));
                }
            }
        }
        let all = reply_schema(None);
        check_strict(&all, "schema");
        let variants = |s: &Value| {
            s.pointer("/properties/candidates/items/properties/terms/items/anyOf")
                .and_then(Value::as_array)
                .map_or(0, Vec::len)
        };
        assert_eq!(variants(&all), TERMS.len());
        let kick = reply_schema(Some(Task::KickTarget));
        check_strict(&kick, "kick");
        assert_eq!(
            kick.pointer("/properties/task/enum"),
            Some(&json!(["kick-target"]))
        );
        // strike-speed stays; log-progress, ball terms and non-top-contact go.
        assert_eq!(variants(&kick), TERMS.len() - 4);
        let text = kick.to_string();
        assert!(
            text.contains("\"strike\"")
                && !text.contains("\"inversion\"")
                && !text.contains("\"box-top\"")
        );
    }

    #[test]
    fn spread_picks_ends_and_evenly() {
        assert_eq!(spread(76, 6), vec![0, 15, 30, 45, 60, 75]);
        assert_eq!(spread(3, 6), vec![0, 1, 2]);
        assert_eq!(spread(10, 1), vec![0]);
        assert_eq!(unfence("```json\n{}\n```"), "{}");
        assert_eq!(unfence(" {} "), "{}");
        assert_eq!(excerpt("abcdef", 3), "abc…");
        assert_eq!(
            ApiKey("sk-1".into()).scrub("bad key sk-1!"),
            "bad key [redacted]!"
        );
        assert_eq!(format!("{:?}", ApiKey("sk-1".into())), "ApiKey(redacted)");
    }
}
