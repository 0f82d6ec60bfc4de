//! End-to-end tests of `trainer propose-task` against a tiny chat-completions server on
//! 127.0.0.1 (no internet): the request it sends (key, model, images, schema), good replies
//! written as specs that load, malformed replies and server errors refused with nothing written.

mod common;
use common::s;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::mpsc;
use std::time::Duration;

use base64::Engine as _;
use serde_json::{Value, json};

const KEY: &str = "sk-test-5ecret-key-0123456789";
const MODEL: &str = "vlm-test-model";

/// One recorded request.
struct Request {
    /// `(name in lower case, value)`.
    headers: Vec<(String, String)>,
    path: String,
    body: Value,
}

impl Request {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }
}

/// A one-shot HTTP/1.1 server: answers the first request with `status` and `body`, sends the
/// request back on the channel. Returns its base URL.
fn serve(status: &'static str, body: String) -> (String, mpsc::Receiver<Request>) {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    let port = listener.local_addr().expect("local address").port();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let Ok((stream, _)) = listener.accept() else {
            return;
        };
        let _ = stream.set_read_timeout(Some(Duration::from_secs(20)));
        let mut reader = BufReader::new(stream);
        let mut line = String::new();
        if reader.read_line(&mut line).is_err() {
            return;
        }
        let path = line.split_whitespace().nth(1).unwrap_or("").to_string();
        let mut headers = Vec::new();
        loop {
            let mut h = String::new();
            if reader.read_line(&mut h).is_err() || h.trim().is_empty() {
                break;
            }
            if let Some((n, v)) = h.split_once(':') {
                headers.push((n.trim().to_ascii_lowercase(), v.trim().to_string()));
            }
        }
        let len: usize = headers
            .iter()
            .find(|(n, _)| n == "content-length")
            .and_then(|(_, v)| v.parse().ok())
            .unwrap_or(0);
        let mut raw = vec![0; len];
        if reader.read_exact(&mut raw).is_err() {
            return;
        }
        let request: Value = serde_json::from_slice(&raw).unwrap_or(Value::Null);
        let mut stream = reader.into_inner();
        let reply = format!(
            "HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        let _ = stream.write_all(reply.as_bytes());
        let _ = stream.flush();
        let _ = tx.send(Request {
            headers,
            path,
            body: request,
        });
    });
    (format!("http://127.0.0.1:{port}/v1"), rx)
}

/// A chat-completions reply whose message content is `content`.
fn completion(content: &str) -> String {
    json!({
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "model": MODEL,
        "choices": [{
            "index": 0,
            "message": {"role": "assistant", "content": content},
            "finish_reason": "stop"
        }]
    })
    .to_string()
}

/// A 2.5 s crouch reference (76 frames at 30 fps) as a `.ref` file.
fn crouch_ref(dir: &Path) -> PathBuf {
    let path = dir.join("crouch.ref");
    motion::synthetic::crouch(2.5, 0.15, 30.0)
        .expect("crouch")
        .save(&path)
        .expect("save the reference");
    path
}

/// A good reply for the kick target, with the nulls a strict schema produces.
fn good_reply() -> Value {
    let term = |term: &str, name: Value, weight: f64, params: Value, after: Value| {
        let mut t =
            json!({"term": term, "name": name, "weight": weight, "after": after, "until": null});
        if let (Some(o), Some(p)) = (t.as_object_mut(), params.as_object()) {
            o.extend(p.clone());
        }
        t
    };
    let cand = |name: &str, strike_w: f64, extra: Value| {
        let mut terms = vec![
            term(
                "approach",
                json!("pad_approach"),
                0.10,
                json!({"body": "either-foot", "target": "pad", "sigma_m": 0.3, "planar": null}),
                Value::Null,
            ),
            term(
                "latched",
                json!("strike"),
                strike_w,
                json!({"event": "strike"}),
                Value::Null,
            ),
            term(
                "stability",
                Value::Null,
                0.15,
                json!({"sigma_m_s": 0.5, "sigma_rad_s": 1.0}),
                json!("strike"),
            ),
            term("not-fallen", Value::Null, 0.05, json!({}), Value::Null),
        ];
        terms.push(extra);
        json!({"name": name, "note": format!("{name} note"), "set_to_one_on_success": false, "terms": terms})
    };
    json!({
        "task": "kick-target",
        "outcome": "Kick the pad hard with the right foot, then stand still.",
        "ponr_window_s": [1.0, 2.0],
        "completion_s": 2.0,
        "candidates": [
            cand("strike-and-recover", 0.30, term("invalid-contact", Value::Null, -0.1, json!({"allow_hands": null}), Value::Null)),
            cand("fast", 0.20, term("strike-speed", Value::Null, 0.2, json!({"speed_m_s": 2.5}), Value::Null)),
            cand("upright", 0.25, term("upright", json!("uprightness"), 0.1, json!({"min": 0.5}), Value::Null)),
        ]
    })
}

/// Run `trainer propose-task` with the test key and model in the environment.
fn propose(base_url: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .arg("propose-task")
        .args(args)
        .env_remove("LD_LIBRARY_PATH")
        .env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .env_remove("TRACC_LLM_BASE_URL")
        .env_remove("HTTP_PROXY")
        .env_remove("http_proxy")
        .env_remove("HTTPS_PROXY")
        .env_remove("https_proxy")
        .env_remove("ALL_PROXY")
        .env_remove("all_proxy")
        .env("TRACC_LLM_API_KEY", KEY)
        .env("TRACC_LLM_MODEL", MODEL)
        .args(["--base-url", base_url])
        .output()
        .expect("run trainer")
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs a request whose reply must be refused; returns stderr after checking that nothing was
/// written and the key was not shown.
fn refused(dir: &Path, status: &'static str, body: String) -> String {
    let input = crouch_ref(dir);
    let spec = dir.join("spec.toml");
    let (url, _rx) = serve(status, body);
    let out = propose(
        &url,
        &[
            s(&input),
            "--task-hint",
            "kick the pad",
            "-o",
            s(&spec),
            "--timeout-s",
            "30",
        ],
    );
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success(), "should fail:\n{stdout}\n{stderr}");
    assert!(!spec.exists(), "nothing may be written");
    assert!(!spec.with_extension("toml.tmp").exists());
    assert!(
        !stdout.contains(KEY) && !stderr.contains(KEY),
        "the key leaked:\n{stdout}\n{stderr}"
    );
    stderr
}

#[test]
fn a_good_reply_becomes_a_spec_that_loads_and_the_request_carries_key_model_images_and_schema() {
    let dir = common::tmp("propose", "good");
    let input = crouch_ref(&dir);
    let spec_path = dir.join("kick.toml");
    let (url, rx) = serve("200 OK", completion(&good_reply().to_string()));
    let out = propose(
        &url,
        &[
            s(&input),
            "--task-hint",
            "the person tried to kick the pad and fell",
            "--task",
            "kick-target",
            "-o",
            s(&spec_path),
        ],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "trainer failed:\n{stdout}\n{stderr}");
    assert!(
        !stdout.contains(KEY) && !stderr.contains(KEY),
        "the key leaked:\n{stdout}\n{stderr}"
    );
    assert!(
        stdout.contains("kick-target") && stdout.contains("[1.000, 2.000]"),
        "{stdout}"
    );
    assert!(
        stdout.contains("strike-and-recover") && stdout.contains("pad_approach, strike"),
        "{stdout}"
    );

    // The spec loads with tracc's loader and says what the reply said.
    let spec = task::TaskSpec::load(&spec_path).expect("the written spec loads");
    assert_eq!(spec.task, "kick-target");
    assert_eq!(spec.ponr_window_s, [1.0, 2.0]);
    assert_eq!(spec.candidates.len(), 3);
    assert_eq!(spec.candidates[0].name, "strike-and-recover");
    let names: Vec<&str> = spec.candidates[0]
        .terms
        .iter()
        .map(|t| t.name.as_str())
        .collect();
    assert_eq!(
        names,
        [
            "pad_approach",
            "strike",
            "stability",
            "not-fallen",
            "invalid-contact"
        ]
    );
    assert_eq!(spec.candidates[0].terms[2].after, Some(task::Event::Strike));
    assert_eq!(spec.candidates[2].terms[4].name, "uprightness");
    spec.validate_for_clip(2.5).expect("inside the clip");
    let written = std::fs::read_to_string(&spec_path).expect("read the spec");
    assert!(!written.contains(KEY));

    // The request.
    let req = rx
        .recv_timeout(Duration::from_secs(5))
        .expect("the server saw a request");
    assert_eq!(req.path, "/v1/chat/completions");
    assert_eq!(
        req.header("authorization"),
        Some(format!("Bearer {KEY}").as_str())
    );
    assert!(
        req.header("content-type")
            .is_some_and(|c| c.contains("application/json"))
    );
    let b = &req.body;
    assert_eq!(b["model"], MODEL);
    let rf = &b["response_format"];
    assert_eq!(rf["type"], "json_schema");
    assert_eq!(rf["json_schema"]["strict"], true);
    assert!(rf["json_schema"]["name"].is_string());
    let schema = &rf["json_schema"]["schema"];
    assert_eq!(schema["properties"]["candidates"]["minItems"], 3);
    assert_eq!(schema["properties"]["task"]["enum"], json!(["kick-target"]));
    let messages = b["messages"].as_array().expect("messages");
    let user = messages
        .iter()
        .find(|m| m["role"] == "user")
        .expect("a user message");
    let parts = user["content"].as_array().expect("content parts");
    let prompt = parts
        .iter()
        .find(|p| p["type"] == "text")
        .and_then(|p| p["text"].as_str())
        .expect("a text part");
    for needle in [
        "kick the pad and fell",
        "2.500 s",
        "exactly 3",
        "never propose them",
        "`hover` (PENALTY",
        "`sigma_m` (number",
        "`box-jump`",
        "`on-box-top`",
        "`either-foot`",
        "`landing-region`",
    ] {
        assert!(
            prompt.contains(needle),
            "the prompt lacks {needle:?}:\n{prompt}"
        );
    }
    let images: Vec<&str> = parts
        .iter()
        .filter(|p| p["type"] == "image_url")
        .filter_map(|p| p["image_url"]["url"].as_str())
        .collect();
    assert_eq!(images.len(), 6, "the default is 6 frames");
    for url in images {
        let data = url
            .strip_prefix("data:image/png;base64,")
            .expect("a base64 PNG data URL");
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(data)
            .expect("valid base64");
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let reader = decoder.read_info().expect("a valid PNG");
        let info = reader.info();
        assert!(
            info.width >= 200 && info.height >= 200,
            "{}×{}",
            info.width,
            info.height
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_reply_with_an_unknown_term_is_refused_naming_it() {
    let dir = common::tmp("propose", "unknown-term");
    let mut reply = good_reply();
    reply["candidates"][1]["terms"][1]["term"] = json!("kick-really-hard");
    let stderr = refused(&dir, "200 OK", completion(&reply.to_string()));
    assert!(
        stderr.contains("unknown term `kick-really-hard`")
            && stderr.contains("candidates[1].terms[1].term"),
        "{stderr}"
    );
    assert!(stderr.contains("nothing written"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_window_outside_the_clip_is_refused_with_the_reason() {
    let dir = common::tmp("propose", "window");
    let mut reply = good_reply();
    reply["ponr_window_s"] = json!([2.0, 3.4]);
    let stderr = refused(&dir, "200 OK", completion(&reply.to_string()));
    assert!(
        stderr.contains("ponr_window_s")
            && stderr.contains("outside the clip")
            && stderr.contains("2.500 s"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn non_json_replies_and_server_errors_are_refused_clearly() {
    let dir = common::tmp("propose", "errors");
    let stderr = refused(
        &dir,
        "200 OK",
        completion("I think the person wanted to kick the pad."),
    );
    assert!(stderr.contains("not JSON"), "{stderr}");

    // The server's own error message, with the key it echoed scrubbed.
    let body = json!({"error": {"message": format!("model overloaded (key {KEY})"), "type": "server_error"}});
    let stderr = refused(&dir, "500 Internal Server Error", body.to_string());
    assert!(
        stderr.contains("HTTP 500") && stderr.contains("model overloaded"),
        "{stderr}"
    );
    assert!(stderr.contains("[redacted]"), "{stderr}");

    let stderr = refused(&dir, "200 OK", "<html>gateway</html>".into());
    assert!(
        stderr.contains("reply is not JSON") && stderr.contains("gateway"),
        "{stderr}"
    );

    let stderr = refused(&dir, "200 OK", json!({"choices": []}).to_string());
    assert!(stderr.contains("choices[0].message.content"), "{stderr}");

    let mut reply = good_reply();
    reply["task"] = json!("football");
    let stderr = refused(&dir, "200 OK", completion(&reply.to_string()));
    assert!(
        stderr.contains("target `pad` is part of the kick-target scene"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn images_are_sent_as_they_are_and_inputs_without_a_duration_or_ffmpeg_are_refused() {
    let dir = common::tmp("propose", "images");
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).expect("create frames/");
    let mut written = Vec::new();
    for i in 0..10u8 {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, 8, 8);
            enc.set_color(png::ColorType::Rgb);
            let mut w = enc.write_header().expect("PNG header");
            w.write_image_data(&[i * 20; 8 * 8 * 3]).expect("PNG data");
        }
        std::fs::write(frames.join(format!("f{i:02}.png")), &bytes).expect("write a frame");
        written.push(bytes);
    }
    let spec = dir.join("spec.toml");
    let (url, rx) = serve("200 OK", completion(&good_reply().to_string()));
    let out = propose(
        &url,
        &[
            s(&frames),
            "--task-hint",
            "kick",
            "-o",
            s(&spec),
            "--duration",
            "2.5",
            "--frames",
            "4",
        ],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let req = rx.recv_timeout(Duration::from_secs(5)).expect("a request");
    let sent: Vec<Vec<u8>> = req.body["messages"][1]["content"]
        .as_array()
        .expect("parts")
        .iter()
        .filter_map(|p| p["image_url"]["url"].as_str())
        .filter_map(|u| u.strip_prefix("data:image/png;base64,"))
        .filter_map(|d| base64::engine::general_purpose::STANDARD.decode(d).ok())
        .collect();
    // Four of the ten, first and last included, byte for byte.
    assert_eq!(sent.len(), 4);
    assert_eq!(sent[0], written[0]);
    assert_eq!(sent[3], written[9]);
    assert!(task::TaskSpec::load(&spec).is_ok());

    // No server is needed to refuse these.
    let (url, _rx) = serve("200 OK", String::new());
    let out = propose(
        &url,
        &[
            s(&frames),
            "--task-hint",
            "kick",
            "-o",
            s(&dir.join("x.toml")),
        ],
    );
    assert!(!out.status.success());
    assert!(text(&out).1.contains("--duration"), "{}", text(&out).1);

    let video = dir.join("attempt.mp4");
    std::fs::write(&video, b"not really a video").expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args([
            "propose-task",
            s(&video),
            "--task-hint",
            "kick",
            "-o",
            s(&dir.join("v.toml")),
        ])
        .args(["--model", MODEL, "--base-url", &url])
        .env_remove("LD_LIBRARY_PATH")
        .env("PATH", s(&dir))
        .output()
        .expect("run trainer");
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("ffmpeg") && stderr.contains("install"),
        "{stderr}"
    );
    assert!(!dir.join("v.toml").exists() && !dir.join("x.toml").exists());

    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args([
            "propose-task",
            s(&frames),
            "--task-hint",
            "kick",
            "-o",
            s(&dir.join("m.toml")),
        ])
        .args(["--duration", "2.5"])
        .env_remove("LD_LIBRARY_PATH")
        .env_remove("TRACC_LLM_MODEL")
        .output()
        .expect("run trainer");
    assert!(text(&out).1.contains("TRACC_LLM_MODEL"), "{}", text(&out).1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg_attr(
    not(tracc_ffmpeg),
    ignore = "ffmpeg/ffprobe were not on PATH when this was built: the video input cannot be exercised here"
)]
fn a_video_is_read_through_ffmpeg_where_it_is_installed() {
    let dir = common::tmp("propose", "video");
    let video = dir.join("attempt.mp4");
    // A 3 s test pattern, with a built-in encoder (no codec library needed).
    let made = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-y", "-f", "lavfi", "-i"])
        .arg("testsrc=duration=3:size=320x240:rate=25")
        .args(["-c:v", "mpeg4"])
        .arg(&video)
        .status()
        .expect("run ffmpeg");
    assert!(made.success());
    let spec = dir.join("spec.toml");
    let (url, rx) = serve("200 OK", completion(&good_reply().to_string()));
    let out = propose(
        &url,
        &[
            s(&video),
            "--task-hint",
            "kick",
            "-o",
            s(&spec),
            "--frames",
            "4",
        ],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(task::TaskSpec::load(&spec).is_ok());
    let req = rx.recv_timeout(Duration::from_secs(5)).expect("a request");
    let parts = req.body["messages"][1]["content"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let prompt = parts[0]["text"].as_str().unwrap_or_default();
    assert!(prompt.contains("The clip lasts 3.0"), "{prompt}");
    let pngs = parts
        .iter()
        .filter_map(|p| p["image_url"]["url"].as_str())
        .filter_map(|u| u.strip_prefix("data:image/png;base64,"))
        .filter_map(|d| base64::engine::general_purpose::STANDARD.decode(d).ok())
        .filter(|b| b.starts_with(b"\x89PNG"))
        .count();
    assert_eq!(pngs, 4);
    let _ = std::fs::remove_dir_all(&dir);
}
