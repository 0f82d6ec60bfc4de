//! The HTML player (`render::player`) in a real browser: Debian's headless Chromium driven over
//! W3C WebDriver (chromedriver as a child process, HTTP through `ureq`). The page is written
//! from a keyframed box-jump attempt played back (plus a second take with τ and reward terms),
//! opened from `file://`, and must: become ready (WebGL through SwiftShader, no GPU), draw the
//! robot (its colours, many distinct colours in the canvas), play when `#play` is clicked (the
//! frame advances, the picture changes), scrub with the `#scrub` slider, switch takes, and log
//! no errors or warnings to the browser console. Every wait is bounded, so a hung browser
//! fails the test instead of hanging it.
//!
//! Compiled as ignored, with the reason, where `/usr/bin/chromium` or `/usr/bin/chromedriver`
//! does not run (`tests/build.rs` sets `tracc_chromium`).

use std::io::Cursor;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use g1_model::mjcf::{Scene, Task};
use render::Rollout;
use serde_json::{Value, json};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
/// W3C WebDriver's key of an element reference.
const ELEMENT_KEY: &str = "element-6066-11e4-a52e-4f735466cecf";
/// The longest any one wait may take.
const WAIT: Duration = Duration::from_secs(60);

/// A folder under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("tracc-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create temp dir");
        TempDir(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// chromedriver on a free local port, killed on drop.
struct Driver {
    child: Child,
    base: String,
    agent: ureq::Agent,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Driver {
    fn start(log: &Path) -> Driver {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let child = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .arg(format!("--log-path={}", log.display()))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver");
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(WAIT))
            .build()
            .into();
        let driver = Driver {
            child,
            base: format!("http://127.0.0.1:{port}"),
            agent,
        };
        let started = Instant::now();
        loop {
            let ready = driver
                .agent
                .get(format!("{}/status", driver.base))
                .call()
                .ok()
                .and_then(|mut r| r.body_mut().read_to_string().ok())
                .and_then(|s| serde_json::from_str::<Value>(&s).ok())
                .is_some_and(|v| v["value"]["ready"] == true);
            if ready {
                return driver;
            }
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "chromedriver did not answer on port {port} within 20 s"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// One WebDriver command; its `value`. A WebDriver error fails the test with its message.
    fn call(&self, method: &str, path: &str, body: Option<&Value>) -> Value {
        let url = format!("{}{path}", self.base);
        let reply = match (method, body) {
            ("GET", _) => self.agent.get(&url).call(),
            ("DELETE", _) => self.agent.delete(&url).call(),
            (_, body) => self
                .agent
                .post(&url)
                .header("Content-Type", "application/json")
                .send(serde_json::to_string(body.unwrap_or(&json!({}))).expect("JSON")),
        };
        let mut reply = reply.unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        let status = reply.status();
        let text = reply
            .body_mut()
            .with_config()
            .limit(64 << 20)
            .read_to_string()
            .unwrap_or_else(|e| panic!("{method} {path}: reading the reply: {e}"));
        let value: Value = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{method} {path}: {e}: {text:.400}"));
        // W3C WebDriver answers errors with a 4xx/5xx status (a script's result may itself
        // hold an `error` key).
        if !status.is_success() {
            panic!(
                "{method} {path}: HTTP {status}: {} {}",
                value["value"]["error"], value["value"]["message"]
            );
        }
        value["value"].clone()
    }
}

/// A browser session, deleted on drop (which closes Chromium).
struct Session<'a> {
    driver: &'a Driver,
    id: String,
}

impl Drop for Session<'_> {
    fn drop(&mut self) {
        let _ = self
            .driver
            .agent
            .delete(format!("{}/session/{}", self.driver.base, self.id))
            .call();
    }
}

impl<'a> Session<'a> {
    fn new(driver: &'a Driver, profile: &Path) -> Session<'a> {
        let args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--window-size=1000,800",
            // WebGL without a GPU: ANGLE on SwiftShader, opted into explicitly (Chromium
            // warns on the console when it falls back to it on its own).
            "--enable-unsafe-swiftshader",
        ]
        .iter()
        .map(|a| a.to_string())
        .chain([format!("--user-data-dir={}", profile.display())])
        .collect::<Vec<_>>();
        let caps = json!({
            "capabilities": {
                "alwaysMatch": {
                    "browserName": "chrome",
                    "goog:chromeOptions": { "binary": CHROMIUM, "args": args },
                    "goog:loggingPrefs": { "browser": "ALL" },
                    "timeouts": { "script": 20000, "pageLoad": 60000 }
                }
            }
        });
        let value = driver.call("POST", "/session", Some(&caps));
        let id = value["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no session id in {value}"))
            .to_string();
        Session { driver, id }
    }

    fn call(&self, method: &str, path: &str, body: Option<&Value>) -> Value {
        self.driver
            .call(method, &format!("/session/{}{path}", self.id), body)
    }

    /// Run `script` (a function body) in the page; what it returns.
    fn js(&self, script: &str) -> Value {
        self.call(
            "POST",
            "/execute/sync",
            Some(&json!({ "script": script, "args": [] })),
        )
    }

    /// Poll `script` until it returns something truthy, at most `WAIT`; that value.
    fn wait_for(&self, what: &str, script: &str) -> Value {
        let started = Instant::now();
        loop {
            let v = self.js(script);
            if !(v.is_null() || v == false) {
                return v;
            }
            assert!(
                started.elapsed() < WAIT,
                "{what}: not within {} s (the page: {})",
                WAIT.as_secs(),
                self.js(
                    "const p = window.traccPlayer; return [location.href.slice(0, 200), p ? \
                     { ready: p.ready, error: p.error, frame: p.frame, playing: p.playing } : null];"
                )
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The page as RGBA pixels: (width, height, pixels). With `TRACC_PLAYER_TEST_OUT` set,
    /// the PNG is also kept there as `NAME.png`.
    fn screenshot(&self, name: &str) -> (usize, usize, Vec<u8>) {
        let b64 = self.call("GET", "/screenshot", None);
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(b64.as_str().expect("screenshot base64"))
            .expect("screenshot is base64");
        if let Some(out) = keep_dir() {
            std::fs::write(out.join(format!("{name}.png")), &bytes).expect("keep the screenshot");
        }
        let mut decoder = png::Decoder::new(Cursor::new(bytes));
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::ALPHA);
        let mut reader = decoder.read_info().expect("screenshot PNG");
        let mut buf = vec![0; reader.output_buffer_size().expect("PNG size")];
        let info = reader.next_frame(&mut buf).expect("screenshot PNG frame");
        assert_eq!(
            (info.color_type, info.bit_depth),
            (png::ColorType::Rgba, png::BitDepth::Eight),
            "screenshot pixel format"
        );
        buf.truncate(info.line_size * info.height as usize);
        (info.width as usize, info.height as usize, buf)
    }

    /// The WebDriver reference of the element `css` selects.
    fn element(&self, css: &str) -> String {
        let el = self.call(
            "POST",
            "/element",
            Some(&json!({ "using": "css selector", "value": css })),
        );
        el[ELEMENT_KEY]
            .as_str()
            .unwrap_or_else(|| panic!("no element {css}: {el}"))
            .to_string()
    }

    fn click(&self, css: &str) {
        let id = self.element(css);
        self.call("POST", &format!("/element/{id}/click"), Some(&json!({})));
    }

    /// Input actions (W3C `actions`: pointer drags, wheel turns), then released.
    fn actions(&self, sources: Value) {
        self.call("POST", "/actions", Some(&json!({ "actions": sources })));
        self.call("DELETE", "/actions", None);
    }

    /// The browser console's entries so far (Selenium's log endpoint, else the legacy one).
    fn browser_log(&self) -> Vec<Value> {
        let body = json!({ "type": "browser" });
        let url = format!("{}/session/{}/se/log", self.driver.base, self.id);
        let reply = self
            .driver
            .agent
            .post(&url)
            .header("Content-Type", "application/json")
            .send(body.to_string())
            .ok()
            .filter(|r| r.status().is_success());
        let value = match reply {
            Some(mut r) => {
                let text = r.body_mut().read_to_string().expect("log reply");
                serde_json::from_str::<Value>(&text).expect("log JSON")["value"].clone()
            }
            None => self.call("POST", "/log", Some(&body)),
        };
        value.as_array().cloned().unwrap_or_default()
    }
}

/// Where to keep the page and the screenshots (`TRACC_PLAYER_TEST_OUT`), if anywhere.
fn keep_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(std::env::var_os("TRACC_PLAYER_TEST_OUT")?);
    std::fs::create_dir_all(&dir).expect("create TRACC_PLAYER_TEST_OUT");
    Some(dir)
}

/// The canvas's rectangle in screenshot pixels: (x, y, width, height).
fn canvas_rect(session: &Session, width: usize, height: usize) -> (usize, usize, usize, usize) {
    let r = session.js(
        "const r = document.getElementById('view').getBoundingClientRect();\
         return [r.left, r.top, r.width, r.height, window.devicePixelRatio || 1];",
    );
    let v: Vec<f64> = r
        .as_array()
        .expect("rect")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect();
    let s = v[4];
    let x0 = ((v[0] * s).round() as usize).min(width);
    let y0 = ((v[1] * s).round() as usize).min(height);
    let w = ((v[2] * s).round() as usize).min(width - x0);
    let h = ((v[3] * s).round() as usize).min(height - y0);
    assert!(w > 100 && h > 100, "canvas of {w} × {h} px");
    (x0, y0, w, h)
}

/// What the canvas region shows: distinct colours (5 bits a channel), the robot's left-side
/// (blue) and right-side (orange) pixels, and their centroid relative to the canvas (0..1).
struct CanvasStats {
    distinct: usize,
    blue: usize,
    orange: usize,
    centroid: (f64, f64),
    pixels: Vec<u8>,
}

fn canvas_stats(shot: &(usize, usize, Vec<u8>), rect: (usize, usize, usize, usize)) -> CanvasStats {
    let (width, _, rgba) = shot;
    let (x0, y0, w, h) = rect;
    let mut colours = std::collections::HashSet::new();
    let (mut blue, mut orange) = (0, 0);
    let (mut sx, mut sy) = (0.0, 0.0);
    let mut pixels = Vec::with_capacity(w * h * 4);
    for y in y0..y0 + h {
        for x in x0..x0 + w {
            let o = 4 * (y * width + x);
            let [r, g, b] = [rgba[o], rgba[o + 1], rgba[o + 2]].map(i32::from);
            pixels.extend_from_slice(&rgba[o..o + 4]);
            colours.insert((r >> 3, g >> 3, b >> 3));
            let is_blue = b > 140 && b > r + 50 && g > r;
            let is_orange = r > 140 && r > b + 60 && r > g;
            if is_blue {
                blue += 1;
            }
            if is_orange {
                orange += 1;
            }
            if is_blue || is_orange {
                sx += (x - x0) as f64;
                sy += (y - y0) as f64;
            }
        }
    }
    let n = (blue + orange).max(1) as f64;
    CanvasStats {
        distinct: colours.len(),
        blue,
        orange,
        centroid: (sx / n / w as f64, sy / n / h as f64),
        pixels,
    }
}

/// The two takes: the box-jump attempt played back, and the same with a release time and two
/// reward terms.
fn takes() -> Vec<Rollout> {
    let reference =
        motion::synthetic::attempt(Task::BoxJump, 30.0).expect("synthetic box-jump attempt");
    let played = Rollout::from_reference(
        &reference,
        Scene::default_for(Task::BoxJump),
        "box-jump attempt, played back",
        1.0 / 30.0,
    )
    .expect("rollout from the reference");
    let mut released = played.clone();
    released.title = "box-jump attempt, τ = 1.00 s".into();
    released.tau_s = Some(1.0);
    released.term_names = vec!["tracking".into(), "alive".into()];
    for f in &mut released.frames {
        f.terms = vec![(-f.t_s).exp(), if f.t_s < 1.0 { 1.0 } else { -0.5 }];
        if f.t_s >= 1.0 {
            f.reference_qpos = None;
        }
    }
    vec![played, released]
}

#[test]
#[cfg_attr(
    not(tracc_chromium),
    ignore = "needs Chromium and ChromeDriver (/usr/bin/chromium, /usr/bin/chromedriver; \
              Debian packages chromium chromium-driver, which `cargo xtask setup` installs)"
)]
fn player_plays_in_headless_chromium() {
    let dir = TempDir::new("player-test");
    let takes = takes();
    let path = dir.0.join("player.html");
    render::player::write_html(&path, &takes, "tracc player test").expect("write the player");
    let html_bytes = std::fs::metadata(&path).expect("player file").len();
    if let Some(out) = keep_dir() {
        std::fs::copy(&path, out.join("player.html")).expect("keep the player");
    }
    eprintln!(
        "player: {} ({html_bytes} bytes, {:.2} MiB) for {} takes of {} and {} frames",
        path.display(),
        html_bytes as f64 / (1024.0 * 1024.0),
        takes.len(),
        takes[0].frames.len(),
        takes[1].frames.len()
    );

    let driver = Driver::start(&dir.0.join("chromedriver.log"));
    let profile = dir.0.join("chromium-profile");
    std::fs::create_dir_all(&profile).expect("profile dir");
    let session = Session::new(&driver, &profile);
    let url = format!("file://{}", path.display());
    session.call("POST", "/url", Some(&json!({ "url": url })));

    let state = session.wait_for(
        "window.traccPlayer.ready (or .error)",
        "const p = window.traccPlayer; return p && (p.ready || p.error) ? \
         { ready: p.ready, error: p.error, frames: p.frames, frame: p.frame, playing: p.playing } : null;",
    );
    eprintln!("player state: {state}");
    assert_eq!(state["error"], Value::Null, "the player failed: {state}");
    assert_eq!(state["ready"], true);
    assert_eq!(state["frames"], takes[0].frames.len());
    assert_eq!(state["frame"], 0);
    assert_eq!(state["playing"], false, "autoplay is off without #autoplay");
    let renderer = session.js(
        "const gl = document.createElement('canvas').getContext('webgl2');\
         const i = gl && gl.getExtension('WEBGL_debug_renderer_info');\
         return gl ? (i ? gl.getParameter(i.UNMASKED_RENDERER_WEBGL) : 'webgl2') : 'none';",
    );
    eprintln!("WebGL renderer: {renderer}");

    // The robot is drawn, where the camera looks (it follows the pelvis).
    let first = session.screenshot("first");
    let rect = canvas_rect(&session, first.0, first.1);
    let a = canvas_stats(&first, rect);
    eprintln!(
        "canvas {rect:?}: {} distinct colours, {} blue and {} orange robot pixels, centroid {:.2?}",
        a.distinct, a.blue, a.orange, a.centroid
    );
    assert!(a.distinct >= 40, "a blank canvas: {} colours", a.distinct);
    assert!(
        a.blue >= 100 && a.orange >= 100,
        "no robot: {} blue (left side), {} orange (right side) pixels",
        a.blue,
        a.orange
    );
    assert!(
        (0.2..0.8).contains(&a.centroid.0) && (0.1..0.9).contains(&a.centroid.1),
        "the robot is off centre: {:?}",
        a.centroid
    );

    // Play: the frame advances and the picture changes.
    let clicked = session.js("return performance.now();");
    session.click("#play");
    std::thread::sleep(Duration::from_millis(1500));
    let playing = session.js(&format!(
        "const p = window.traccPlayer;\
         return {{ frame: p.frame, playing: p.playing, since_click_s: (performance.now() - {clicked}) / 1000 }};"
    ));
    eprintln!("after 1.5 s of play: {playing}");
    let frame = playing["frame"].as_u64().expect("frame");
    assert!(frame > 0, "the frame did not advance: {playing}");
    let second = session.screenshot("playing");
    let b = canvas_stats(&second, rect);
    let changed = a
        .pixels
        .chunks_exact(4)
        .zip(b.pixels.chunks_exact(4))
        .filter(|(p, q)| p != q)
        .count();
    eprintln!("{changed} canvas pixels changed");
    assert!(
        changed > 500,
        "the picture did not change: {changed} pixels"
    );
    // The button toggles: play, then pause. The real (WebDriver) click that starts playing is
    // checked above; the toggle itself is checked in one script, with the DOM's `click()` (a
    // click event to the same handler, though not a trusted one), because while the page
    // plays it draws every frame in software, and on a loaded 2-core runner WebDriver's
    // commands then wait for seconds (measured: a second click held back until the take had
    // played to its end and paused itself, 37 s at 0.1×), so two commands cannot bracket a
    // state.
    let toggled = session.js(
        "const p = window.traccPlayer; p.seek(0); const b = document.getElementById('play');\
         const paused = p.playing; b.click(); const on = [p.playing, b.textContent];\
         b.click(); return [paused, on, [p.playing, b.textContent]];",
    );
    assert_eq!(
        toggled,
        json!([false, [true, "❚❚ Pause"], [false, "▶ Play"]]),
        "#play does not toggle"
    );

    // Dragging on the view orbits the camera, the wheel zooms: the picture changes each time
    // (paused, so only the camera moves).
    session.js("window.traccPlayer.seek(0); return null;");
    let canvas = session.element("#view");
    let origin = json!({ ELEMENT_KEY: canvas });
    let still = canvas_stats(&session.screenshot("before-orbit"), rect);
    session.actions(json!([{
        "type": "pointer",
        "id": "mouse",
        "parameters": { "pointerType": "mouse" },
        "actions": [
            { "type": "pointerMove", "duration": 0, "origin": origin, "x": 0, "y": 0 },
            { "type": "pointerDown", "button": 0 },
            { "type": "pointerMove", "duration": 300, "origin": "pointer", "x": 150, "y": 40 },
            { "type": "pointerUp", "button": 0 }
        ]
    }]));
    let orbited = canvas_stats(&session.screenshot("orbited"), rect);
    let differ = |p: &CanvasStats, q: &CanvasStats| {
        p.pixels
            .chunks_exact(4)
            .zip(q.pixels.chunks_exact(4))
            .filter(|(a, b)| a != b)
            .count()
    };
    let by_orbit = differ(&still, &orbited);
    session.actions(json!([{
        "type": "wheel",
        "id": "wheel",
        "actions": [
            { "type": "scroll", "duration": 0, "origin": origin, "x": 0, "y": 0, "deltaX": 0, "deltaY": 400 }
        ]
    }]));
    let zoomed = canvas_stats(&session.screenshot("zoomed"), rect);
    let by_zoom = differ(&orbited, &zoomed);
    eprintln!("orbit changed {by_orbit} pixels, zoom {by_zoom}");
    assert!(
        by_orbit > 1000,
        "dragging did not orbit: {by_orbit} pixels changed"
    );
    assert!(
        by_zoom > 1000,
        "the wheel did not zoom: {by_zoom} pixels changed"
    );
    assert_eq!(
        session.js("return window.traccPlayer.frame;"),
        0,
        "the camera alone moved"
    );

    // The slider scrubs; seek() too.
    let n = takes[0].frames.len();
    let target = n / 2;
    let scrubbed = session.js(&format!(
        "const s = document.getElementById('scrub'); s.value = '{target}';\
         s.dispatchEvent(new Event('input', {{ bubbles: true }}));\
         return window.traccPlayer.frame;"
    ));
    assert_eq!(scrubbed, target, "the scrub slider moves the frame");
    let sought = session.js(&format!(
        "window.traccPlayer.seek({}); return [window.traccPlayer.frame, document.getElementById('scrub').value];",
        n - 1
    ));
    assert_eq!(sought, json!([n - 1, (n - 1).to_string()]));

    // The second take: τ, the released state and the terms under the view.
    let second_take = session.js("const t = document.getElementById('take'); t.value = '1';\
         t.dispatchEvent(new Event('change', { bubbles: true }));\
         window.traccPlayer.seek(window.traccPlayer.frames - 1);\
         return { take: window.traccPlayer.take, frames: window.traccPlayer.frames,\
                  tau: document.getElementById('tau').textContent,\
                  mask: document.getElementById('mask').textContent,\
                  rows: document.querySelectorAll('#terms tbody tr').length,\
                  ghost: document.getElementById('ghost').checked };");
    eprintln!("second take: {second_take}");
    session.screenshot("second-take");
    assert_eq!(second_take["take"], 1);
    assert_eq!(second_take["frames"], takes[1].frames.len());
    assert_eq!(second_take["rows"], 2, "one row per reward term");
    assert!(
        second_take["tau"]
            .as_str()
            .is_some_and(|s| s.contains("1.00")),
        "{second_take}"
    );
    assert!(
        second_take["mask"]
            .as_str()
            .is_some_and(|s| s.contains("released")),
        "{second_take}"
    );
    let ghost_toggle = session.js(
        "window.traccPlayer.seek(0); const g = document.getElementById('ghost');\
         g.click(); const off = g.checked; g.click(); return [off, g.checked];",
    );
    assert_eq!(ghost_toggle, json!([false, true]));
    // `#autoplay` starts playing on its own.
    session.call("POST", "/url", Some(&json!({ "url": "about:blank" })));
    session.call(
        "POST",
        "/url",
        Some(&json!({ "url": format!("{url}#autoplay") })),
    );
    let autoplay = session.wait_for(
        "#autoplay: playing",
        "const p = window.traccPlayer;\
         return p && p.ready && (p.playing || p.frame > 0) ? { frame: p.frame, playing: p.playing } : null;",
    );
    eprintln!("#autoplay: {autoplay}");
    // Let the last draws happen before reading the console.
    std::thread::sleep(Duration::from_millis(300));

    let log = session.browser_log();
    for entry in &log {
        eprintln!(
            "console {}: {}",
            entry["level"].as_str().unwrap_or("?"),
            entry["message"].as_str().unwrap_or("")
        );
    }
    // No errors at all; no warnings from the page's scripts (the player's own, three.js's
    // `console.warn`) or from JavaScript. Chromium's GL driver notes that reading the canvas
    // back for a screenshot stalls the (software) GPU: those are the screenshots', not the page's.
    let screenshot_stall = |e: &Value| {
        e["source"] == "rendering"
            && e["message"]
                .as_str()
                .is_some_and(|m| m.contains("GPU stall due to ReadPixels"))
    };
    let bad: Vec<&Value> = log
        .iter()
        .filter(|e| match e["level"].as_str() {
            Some("SEVERE") => true,
            Some("WARNING") => !screenshot_stall(e),
            _ => false,
        })
        .collect();
    assert!(
        bad.is_empty(),
        "the browser console has errors or warnings: {bad:?}"
    );
    drop(session);
}
