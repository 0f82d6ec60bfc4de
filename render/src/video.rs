//! Frames into a video: an MP4 (H.264) through `ffmpeg` where it is installed (Debian's
//! `ffmpeg`; `cargo xtask setup` installs it), else an animated PNG (APNG) written by the `png`
//! crate, which every browser plays in an `<img>`.
//!
//! Both are written to a temporary file beside the target and renamed once complete, so a
//! failed or interrupted encode never leaves a truncated video under the final name.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use crate::{Error, Result, io_err};

/// The container written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoFormat {
    /// H.264 in MP4, by ffmpeg.
    Mp4,
    /// Animated PNG, by the `png` crate.
    Apng,
}

impl VideoFormat {
    /// The file extension (`mp4`, `png`).
    pub fn extension(self) -> &'static str {
        match self {
            VideoFormat::Mp4 => "mp4",
            VideoFormat::Apng => "png",
        }
    }
}

/// Whether `ffmpeg` runs (on `PATH`).
pub fn ffmpeg_available() -> bool {
    Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// MP4 where ffmpeg runs, else APNG.
pub fn best_format() -> VideoFormat {
    if ffmpeg_available() {
        VideoFormat::Mp4
    } else {
        VideoFormat::Apng
    }
}

enum Sink {
    Ffmpeg {
        child: Child,
        stdin: Option<ChildStdin>,
    },
    Apng {
        writer: Box<png::Writer<std::io::BufWriter<std::fs::File>>>,
    },
}

/// A video being written, one RGB frame (top row first) at a time.
pub struct VideoWriter {
    sink: Sink,
    path: PathBuf,
    tmp: PathBuf,
    width: u32,
    height: u32,
    frames: usize,
    expected: usize,
    format: VideoFormat,
}

/// A finished video.
#[derive(Debug, Clone, PartialEq)]
pub struct Video {
    /// Its file.
    pub path: PathBuf,
    /// Its container.
    pub format: VideoFormat,
    /// Frames written.
    pub frames: usize,
}

impl VideoWriter {
    /// Start `stem` + `.mp4` or `.png` (by `format`) of `frames` frames of `width` × `height`
    /// at `fps` frames/s. MP4 needs even sides (H.264 4:2:0).
    pub fn create(
        stem: &Path,
        format: VideoFormat,
        width: u32,
        height: u32,
        fps: f64,
        frames: usize,
    ) -> Result<VideoWriter> {
        let path = stem.with_extension(format.extension());
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = path.with_file_name(format!(".{name}.partial"));
        if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
            return Err(Error::Ffmpeg(format!("{fps} frames/s is not a frame rate")));
        }
        if frames == 0 || width == 0 || height == 0 {
            return Err(Error::Png {
                path: path.display().to_string(),
                message: format!("a video of {frames} frames of {width}×{height}"),
            });
        }
        let sink = match format {
            VideoFormat::Mp4 => {
                if !width.is_multiple_of(2) || !height.is_multiple_of(2) {
                    return Err(Error::Ffmpeg(format!(
                        "{}: an H.264 MP4 needs even sides, not {width}×{height}",
                        path.display()
                    )));
                }
                let mut child = Command::new("ffmpeg")
                    .args(["-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo"])
                    .args(["-pix_fmt", "rgb24", "-s", &format!("{width}x{height}")])
                    .args(["-framerate", &format!("{fps}"), "-i", "-", "-an"])
                    .args(["-c:v", "libx264", "-preset", "veryfast", "-crf", "20"])
                    .args(["-pix_fmt", "yuv420p", "-movflags", "+faststart", "-f", "mp4"])
                    .arg(&tmp)
                    .stdin(Stdio::piped())
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .map_err(|e| {
                        Error::Ffmpeg(format!(
                            "cannot start ffmpeg ({e}): install it (`apt-get install ffmpeg`, which `cargo xtask setup` does) or write an animated PNG"
                        ))
                    })?;
                let stdin = child.stdin.take();
                Sink::Ffmpeg { child, stdin }
            }
            VideoFormat::Apng => {
                let file = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
                let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
                enc.set_color(png::ColorType::Rgb);
                enc.set_depth(png::BitDepth::Eight);
                let png_err = |e: png::EncodingError| Error::Png {
                    path: path.display().to_string(),
                    message: e.to_string(),
                };
                let n = u32::try_from(frames).map_err(|_| Error::Png {
                    path: path.display().to_string(),
                    message: format!("{frames} frames"),
                })?;
                enc.set_animated(n, 0).map_err(png_err)?;
                // The delay as a fraction: 1000/ (1000·fps) s per frame, exact for 30 frames/s.
                let den = (fps * 1000.0).round().clamp(1.0, f64::from(u16::MAX)) as u16;
                enc.set_frame_delay(1000, den).map_err(png_err)?;
                let writer = enc.write_header().map_err(png_err)?;
                Sink::Apng {
                    writer: Box::new(writer),
                }
            }
        };
        Ok(VideoWriter {
            sink,
            path,
            tmp,
            width,
            height,
            frames: 0,
            expected: frames,
            format,
        })
    }

    /// Append one frame (3·width·height bytes, top row first).
    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        let need = 3 * self.width as usize * self.height as usize;
        if rgb.len() != need {
            return Err(Error::Png {
                path: self.path.display().to_string(),
                message: format!("a frame of {} bytes, not {need}", rgb.len()),
            });
        }
        if self.frames >= self.expected {
            return Err(Error::Png {
                path: self.path.display().to_string(),
                message: format!("more than the {} frames announced", self.expected),
            });
        }
        match &mut self.sink {
            Sink::Ffmpeg { stdin, .. } => {
                let s = stdin
                    .as_mut()
                    .ok_or_else(|| Error::Ffmpeg("its input is closed".into()))?;
                s.write_all(rgb)
                    .map_err(|e| Error::Ffmpeg(format!("writing a frame: {e}")))?;
            }
            Sink::Apng { writer } => {
                writer.write_image_data(rgb).map_err(|e| Error::Png {
                    path: self.path.display().to_string(),
                    message: e.to_string(),
                })?;
            }
        }
        self.frames += 1;
        Ok(())
    }

    /// Finish the file and move it to its name. Fewer frames than announced is an error (and
    /// nothing is left under the final name).
    pub fn finish(self) -> Result<Video> {
        let VideoWriter {
            sink,
            path,
            tmp,
            frames,
            expected,
            format,
            ..
        } = self;
        if frames != expected {
            drop(sink);
            let _ = std::fs::remove_file(&tmp);
            return Err(Error::Png {
                path: path.display().to_string(),
                message: format!("{frames} of the {expected} frames announced were written"),
            });
        }
        match sink {
            Sink::Ffmpeg { child, stdin } => {
                drop(stdin);
                let out = child
                    .wait_with_output()
                    .map_err(|e| Error::Ffmpeg(format!("waiting for it: {e}")))?;
                if !out.status.success() {
                    let _ = std::fs::remove_file(&tmp);
                    return Err(Error::Ffmpeg(format!(
                        "{} ({}): {}",
                        path.display(),
                        out.status,
                        String::from_utf8_lossy(&out.stderr).trim()
                    )));
                }
            }
            Sink::Apng { writer } => {
                writer.finish().map_err(|e| Error::Png {
                    path: path.display().to_string(),
                    message: e.to_string(),
                })?;
            }
        }
        std::fs::rename(&tmp, &path).map_err(io_err(&path))?;
        Ok(Video {
            path,
            format,
            frames,
        })
    }
}

/// Frames in a video file: an APNG's by decoding every frame, an MP4's by `ffprobe`
/// (`-count_frames`).
pub fn count_frames(path: &Path) -> Result<usize> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext == "png" {
        let file = std::fs::File::open(path).map_err(io_err(path))?;
        let png_err = |e: png::DecodingError| Error::Png {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .map_err(png_err)?;
        let announced = reader
            .info()
            .animation_control()
            .map_or(1, |a| a.num_frames as usize);
        let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
        let mut decoded = 0;
        while decoded < announced {
            reader.next_frame(&mut buf).map_err(png_err)?;
            decoded += 1;
        }
        return Ok(decoded);
    }
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=nb_read_frames", "-of", "csv=p=0"])
        .arg(path)
        .output()
        .map_err(|e| Error::Ffmpeg(format!("cannot run ffprobe on {}: {e}", path.display())))?;
    let text = String::from_utf8_lossy(&out.stdout);
    text.trim().parse().map_err(|_| {
        Error::Ffmpeg(format!(
            "ffprobe on {}: `{}` {}",
            path.display(),
            text.trim(),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    })
}

/// The files of a drawn clip ([`write_clip`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// The video.
    pub video: Video,
    /// The still: the first frame at or after τ, else the middle frame.
    pub still: PathBuf,
    /// What drawing cost (not counting the encoder).
    pub stats: crate::frames::DrawStats,
    /// Frame size, pixels.
    pub size: (u32, u32),
}

impl Clip {
    /// Frames drawn per second of wall time (not counting the encoder).
    pub fn frames_per_s(&self) -> f64 {
        self.stats.frames as f64 / self.stats.wall_s.max(1e-9)
    }
}

impl std::fmt::Display for Clip {
    /// `rendered N frames of W×H (egl, F frames/s): VIDEO, still STILL`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "rendered {} frames of {}×{} ({}, {:.1} frames/s): {}, still {}",
            self.video.frames,
            self.size.0,
            self.size.1,
            self.stats.backend,
            self.frames_per_s(),
            self.video.path.display(),
            self.still.display()
        )
    }
}

/// Draw `rollout` into `out/video.{mp4,png}` and the still `out/frame.png`, and with
/// `frames_dir` every frame as `NNNNN.png` there; `progress` sees each frame's index.
pub fn write_clip(
    rollout: &crate::Rollout,
    out: &Path,
    format: VideoFormat,
    options: crate::frames::FrameOptions,
    frames_dir: Option<&Path>,
    mut progress: impl FnMut(usize),
) -> Result<Clip> {
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    if let Some(d) = frames_dir {
        std::fs::create_dir_all(d).map_err(io_err(d))?;
    }
    let n = rollout.frames.len();
    let still_at = rollout
        .tau_s
        .and_then(|tau| rollout.frames.iter().position(|f| f.t_s + 1e-9 >= tau))
        .unwrap_or(n / 2);
    let mut video = VideoWriter::create(
        &out.join("video"),
        format,
        options.width,
        options.height,
        1.0 / rollout.dt_s,
        n,
    )?;
    let still = out.join("frame.png");
    let (w, h) = (options.width, options.height);
    let stats = crate::frames::draw_rollout(rollout, options, |k, rgb| {
        video.push(rgb)?;
        if k == still_at {
            crate::frames::write_png(&still, w, h, rgb)?;
        }
        if let Some(d) = frames_dir {
            crate::frames::write_png(&d.join(format!("{k:05}.png")), w, h, rgb)?;
        }
        progress(k);
        Ok(())
    })?;
    Ok(Clip {
        video: video.finish()?,
        still,
        stats,
        size: (w, h),
    })
}
