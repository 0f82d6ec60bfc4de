//! `trainer report DIR`: one self-contained HTML page (`DIR/report.html`) with everything about
//! a pipeline folder (`trainer pipeline` / `trainer demo`) or a single run folder
//! (`trainer track`, `unified`, …): the header (task, reference — labelled when synthetic —,
//! budget, wall time, the exported ONNX), the retarget quality report, every stage's training
//! curves and last metrics, the reward candidates with the kept one marked, the release-time
//! sweep with τ* and the PoNR window, the ablations at τ*, and the rendered clip and 3-D player.
//!
//! Each section is written only when its data exists; otherwise a one-line note says what is
//! missing. Pictures are embedded as `data:image/png` URIs and the style sheet is inline, so
//! the page needs no network and no JavaScript; only the video and the player are referenced
//! relatively (they sit beside the page). Every string read from a file is HTML-escaped. The
//! page carries no timestamps and no absolute path of the folder: the same folder gives the
//! same bytes.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use base64::Engine as _;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::complete::{self, Selection, Sweep, SweepPoint};

/// Arguments of `trainer report`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// A pipeline folder (`trainer pipeline --out`, `trainer demo`'s `pipeline/`) or a single
    /// run folder (`trainer track --out`, …); the report is written into it as `report.html`.
    pub dir: PathBuf,
}

/// The report's file name inside the folder.
pub const FILE: &str = "report.html";

/// `trainer report`: write the report and say where.
pub fn run(a: &Args) -> Result<PathBuf> {
    write(&a.dir)
}

/// Write `dir/report.html` atomically and print where it went.
pub fn write(dir: &Path) -> Result<PathBuf> {
    let html = render(dir)?;
    let path = dir.join(FILE);
    policy_export::write_atomically(&path, html.as_bytes())
        .with_context(|| format!("write {}", path.display()))?;
    println!(
        "wrote the report {} ({:.0} KiB)",
        path.display(),
        html.len() as f64 / 1024.0
    );
    Ok(path)
}

/// What kind of folder a report is written for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// `trainer pipeline`'s output: `summary.json`, `reference.ref`, stage folders.
    Pipeline,
    /// One training stage's run folder: `config.json`, `metrics.csv`, `checkpoints/`.
    Run,
}

/// The folder's kind, or an error naming it and saying what was expected.
fn kind(dir: &Path) -> Result<Kind> {
    if !dir.is_dir() {
        bail!(
            "{}: not a folder (expected a pipeline folder or a run folder)",
            dir.display()
        );
    }
    let pipeline = ["summary.json", "reference.ref"]
        .iter()
        .any(|f| dir.join(f).is_file())
        || ["track", "track-start", "select-reward", "unified", "sweep"]
            .iter()
            .any(|d| dir.join(d).is_dir());
    let demo = dir.join("pipeline").join("summary.json").is_file()
        || dir.join("pipeline").join("track").is_dir();
    let stages = dir.join("summary.json").is_file()
        || ["track", "select-reward", "sweep"]
            .iter()
            .any(|d| dir.join(d).is_dir());
    if demo && !stages {
        bail!(
            "{}: `trainer demo`'s folder, not a pipeline folder; its pipeline folder is {} (`trainer report {}`)",
            dir.display(),
            dir.join("pipeline").display(),
            dir.join("pipeline").display()
        );
    }
    if pipeline {
        return Ok(Kind::Pipeline);
    }
    if dir.join("config.json").is_file()
        && (dir.join("metrics.csv").is_file() || dir.join("checkpoints").is_dir())
    {
        return Ok(Kind::Run);
    }
    bail!(
        "{}: neither a pipeline folder (summary.json, reference.ref, track/, select-reward/, sweep/ …, from `trainer pipeline`) nor a run folder (config.json with metrics.csv or checkpoints/, from `trainer track` …)",
        dir.display()
    )
}

/// The report of `dir`, as HTML.
pub fn render(dir: &Path) -> Result<String> {
    match kind(dir)? {
        Kind::Pipeline => pipeline_page(dir),
        Kind::Run => run_page(dir),
    }
}

// ---------------------------------------------------------------------------------------------
// HTML writing.

/// HTML-escape text from files (the five characters; shared with the player).
use render::player::html_escape as esc;

/// One table row: its cells (plain text, escaped when written) and an optional CSS class
/// (`star`: τ*, `kept`: the kept candidate).
#[derive(Debug, Clone, PartialEq)]
struct Row {
    cells: Vec<String>,
    class: Option<&'static str>,
}

impl Row {
    /// A plain row.
    fn new(cells: Vec<String>) -> Row {
        Row { cells, class: None }
    }
    /// The row with a CSS class.
    fn class(mut self, class: &'static str) -> Row {
        self.class = Some(class);
        self
    }
}

/// A table with a header row; every cell escaped.
fn table_html(header: &[&str], rows: &[Row]) -> String {
    let mut s = String::from("<table>\n<tr>");
    for h in header {
        let _ = write!(s, "<th>{}</th>", esc(h));
    }
    s.push_str("</tr>\n");
    for r in rows {
        match r.class {
            Some(c) => {
                let _ = write!(s, "<tr class=\"{}\">", esc(c));
            }
            None => s.push_str("<tr>"),
        }
        for c in &r.cells {
            let _ = write!(s, "<td>{}</td>", esc(c));
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</table>\n");
    s
}

/// A two-column key/value table; every cell escaped.
fn kv_html(rows: &[(String, String)]) -> String {
    let mut s = String::from("<table class=\"kv\">\n");
    for (k, v) in rows {
        let _ = writeln!(s, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
    }
    s.push_str("</table>\n");
    s
}

/// The PNG signature.
const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];

/// A `data:image/png;base64,…` URI of PNG bytes; `None` when the bytes are not a PNG.
fn png_data_uri(bytes: &[u8]) -> Option<String> {
    if !bytes.starts_with(&PNG_SIGNATURE) {
        return None;
    }
    Some(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes)
    ))
}

/// Where `p` lies inside `dir`, relative to it: by its prefix (as written, then canonical),
/// else by the longest tail of its components that exists inside `dir` — paths recorded in
/// the folder's files name it as it was when they were written (absolute, or relative to the
/// working directory then), and the folder may have moved since.
fn inside(dir: &Path, p: &Path) -> Option<PathBuf> {
    if let Ok(r) = p.strip_prefix(dir) {
        return Some(r.to_path_buf());
    }
    if let (Ok(d), Ok(q)) = (std::fs::canonicalize(dir), std::fs::canonicalize(p))
        && let Ok(r) = q.strip_prefix(&d)
    {
        return Some(r.to_path_buf());
    }
    let parts: Vec<&std::ffi::OsStr> = p
        .components()
        .filter_map(|c| match c {
            std::path::Component::Normal(s) => Some(s),
            _ => None,
        })
        .collect();
    (0..parts.len()).find_map(|i| {
        let tail: PathBuf = parts[i..].iter().collect();
        dir.join(&tail).exists().then_some(tail)
    })
}

/// `p` relative to `dir` with `/` separators when it lies inside it ([`inside`]); else `p` as
/// it is.
fn rel(dir: &Path, p: &Path) -> String {
    match inside(dir, p) {
        Some(r) if r.as_os_str().is_empty() => ".".into(),
        Some(r) => r
            .components()
            .map(|c| c.as_os_str().to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join("/"),
        None => p.display().to_string(),
    }
}

/// The page being written.
struct Page {
    /// The folder the report describes (pictures are named relative to it).
    dir: PathBuf,
    /// The body so far.
    body: String,
    /// The table of contents: (anchor, title).
    toc: Vec<(&'static str, &'static str)>,
}

impl Page {
    /// An empty page about `dir`.
    fn new(dir: &Path) -> Page {
        Page {
            dir: dir.to_path_buf(),
            body: String::new(),
            toc: Vec::new(),
        }
    }
    /// Raw HTML (already escaped).
    fn raw(&mut self, html: &str) {
        self.body.push_str(html);
    }
    /// A section heading (listed in the table of contents).
    fn h2(&mut self, id: &'static str, title: &'static str) {
        self.toc.push((id, title));
        let _ = writeln!(self.body, "<h2 id=\"{id}\">{}</h2>", esc(title));
    }
    /// A sub-heading.
    fn h3(&mut self, text: &str) {
        let _ = writeln!(self.body, "<h3>{}</h3>", esc(text));
    }
    /// A paragraph of text.
    fn p(&mut self, text: &str) {
        let _ = writeln!(self.body, "<p>{}</p>", esc(text));
    }
    /// The one-line note of something that did not run or is missing.
    fn not_run(&mut self, text: &str) {
        let _ = writeln!(self.body, "<p class=\"notrun\">Not run: {}</p>", esc(text));
    }
    /// A table.
    fn table(&mut self, header: &[&str], rows: &[Row]) {
        self.body.push_str(&table_html(header, rows));
    }
    /// A key/value table.
    fn kv(&mut self, rows: &[(String, String)]) {
        self.body.push_str(&kv_html(rows));
    }
    /// A picture embedded from `path`, captioned; a note when it is absent or not a PNG.
    fn png(&mut self, path: &Path, caption: &str) -> Result<()> {
        let name = rel(&self.dir, path);
        if !path.is_file() {
            self.not_run(&format!("no picture {name}"));
            return Ok(());
        }
        let bytes = std::fs::read(path).with_context(|| format!("read {}", path.display()))?;
        match png_data_uri(&bytes) {
            Some(uri) => {
                let _ = writeln!(
                    self.body,
                    "<figure><img alt=\"{}\" src=\"{uri}\"><figcaption>{} <span class=\"file\">({})</span></figcaption></figure>",
                    esc(caption),
                    esc(caption),
                    esc(&name)
                );
            }
            None => self.not_run(&format!("{name} is not a PNG picture")),
        }
        Ok(())
    }

    /// The whole document.
    fn finish(self, title: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{}</title>\n<style>\n{CSS}</style>\n</head>\n<body>",
            esc(title)
        );
        s.push_str("<nav><ul>");
        for (id, t) in &self.toc {
            let _ = write!(s, "<li><a href=\"#{id}\">{}</a></li>", esc(t));
        }
        s.push_str("</ul></nav>\n<main>\n");
        s.push_str(&self.body);
        s.push_str(
            "<footer>Written by <code>trainer report</code> from the files of this folder alone; pictures are embedded, the clip and the player are read from beside this page. No timestamps: the same folder gives the same page.</footer>\n</main>\n</body>\n</html>\n",
        );
        s
    }
}

/// The inline style sheet.
const CSS: &str = "body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 0; color: #222; background: #fafafa; }
nav { background: #20303f; padding: 0.4em 1em; position: sticky; top: 0; }
nav ul { list-style: none; margin: 0; padding: 0; display: flex; flex-wrap: wrap; gap: 1.2em; }
nav a { color: #dde6ee; text-decoration: none; font-size: 0.9em; }
main { max-width: 1150px; margin: 0 auto; padding: 0.5em 1.5em 2em; }
h1 { font-size: 1.6em; margin-top: 0.8em; }
h2 { border-bottom: 2px solid #20303f; padding-bottom: 0.15em; margin-top: 1.8em; }
h3 { margin-top: 1.4em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; white-space: pre-line; }
th { background: #eef1f4; }
table.kv th { width: 18em; font-weight: 600; }
tr.star td, tr.kept td { background: #fff1c2; }
tr.star td:first-child, tr.kept td:first-child, tr.star td:nth-child(2), tr.kept td:last-child { font-weight: 700; }
h1, h2 { scroll-margin-top: 2.5em; }
p.synthetic { border: 3px solid #d9822b; background: #fff4e8; padding: 0.6em 0.9em; font-size: 1.1em; }
p.notrun { color: #666; font-style: italic; }
figure { margin: 0.8em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; background: #fff; }
figcaption, .file { color: #555; font-size: 0.85em; }
video, img.clip { max-width: 100%; border: 1px solid #ddd; }
iframe { width: 100%; height: 760px; border: 1px solid #ccc; }
details { margin: 0.4em 0 1em; }
footer { margin-top: 3em; color: #777; font-size: 0.85em; }
";

// ---------------------------------------------------------------------------------------------
// Numbers.

/// A rate in percent.
fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

/// A number with about four significant digits (integers as integers).
fn num(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".into();
    }
    if x == x.trunc() && x.abs() < 1e15 {
        return format!("{x:.0}");
    }
    if x.abs() < 1e-3 {
        return format!("{x:.3e}");
    }
    let mag = x.abs().log10().floor() as i32;
    let decimals = (3 - mag).clamp(0, 6) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// An optional number with a fixed number of decimals, `—` when absent.
fn fixed(x: Option<f64>, decimals: usize) -> String {
    x.map_or_else(|| "—".into(), |x| format!("{x:.decimals$}"))
}

/// An optional number, `—` when absent (NaN in the file).
fn opt(x: Option<f64>) -> String {
    x.map_or_else(|| "—".into(), num)
}

/// A number from a JSON value, if it is one.
fn f(v: &Value) -> Option<f64> {
    v.as_f64()
}

/// A string from a JSON value (`—` when absent or null; other values in their JSON form).
fn text(v: &Value) -> String {
    match v {
        Value::Null => "—".into(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

// ---------------------------------------------------------------------------------------------
// Files.

/// Read and parse a JSON file; `None` when it does not exist; a parse error names the file.
fn read_json<T: DeserializeOwned>(p: &Path, what: &str) -> Result<Option<T>> {
    if !p.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
    serde_json::from_str(&text)
        .map(Some)
        .with_context(|| format!("{}: corrupt, or not a {what} file", p.display()))
}

/// The header and last row of a `metrics.csv`, and its number of rows.
#[derive(Debug, Clone, PartialEq)]
struct LastMetrics {
    /// Column names.
    header: Vec<String>,
    /// The last row's fields (empty without rows).
    last: Vec<String>,
    /// Data rows.
    rows: usize,
}

impl LastMetrics {
    /// Parse the CSV text.
    fn parse(text: &str) -> Option<LastMetrics> {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header: Vec<String> = lines.next()?.split(',').map(str::to_string).collect();
        let body: Vec<&str> = lines.collect();
        let last = body
            .last()
            .map(|l| l.split(',').map(str::to_string).collect())
            .unwrap_or_default();
        Some(LastMetrics {
            header,
            last,
            rows: body.len(),
        })
    }

    /// A column's value in the last row.
    fn get(&self, name: &str) -> Option<&str> {
        let i = self.header.iter().position(|h| h == name)?;
        self.last.get(i).map(String::as_str)
    }

    /// A column's value in the last row, as a number.
    fn num(&self, name: &str) -> Option<f64> {
        self.get(name)?.trim().parse().ok()
    }
}

/// Read a run folder's `metrics.csv`, if it has one.
fn read_metrics(run: &Path) -> Result<Option<LastMetrics>> {
    let p = run.join("metrics.csv");
    if !p.is_file() {
        return Ok(None);
    }
    let t = std::fs::read_to_string(&p).with_context(|| format!("read {}", p.display()))?;
    LastMetrics::parse(&t)
        .map(Some)
        .with_context(|| format!("{}: empty, not a metrics CSV", p.display()))
}

/// The unit (or kind) of a `metrics.csv` column.
fn column_unit(name: &str) -> &'static str {
    match name {
        "env_steps" => "env steps",
        "mean_reward" | "task_reward" | "pose" | "velocity" | "end_effector" | "root" => {
            "per control step"
        }
        "episode_return" => "undiscounted, per episode",
        "episode_length" => "control steps",
        "fall_rate" | "success_rate" | "clip_fraction" => "fraction of episodes",
        "env_steps_per_s" => "env steps/s",
        "collect_s" | "env_s" | "physics_thread_s" | "network_s" | "update_s" => "s",
        n if n.starts_with("task.") => "mean value per control step",
        _ => "",
    }
}

/// A `metrics.csv` value for display: rates in percent, numbers shortened, other text as is.
fn metric_value(name: &str, raw: &str) -> String {
    match raw.trim().parse::<f64>() {
        Ok(x) if column_unit(name) == "fraction of episodes" => pct(x),
        Ok(x) => num(x),
        Err(_) => raw.to_string(),
    }
}

/// A training stage's subsection: the headline of its last metrics row, its curves and every
/// column of that row.
fn stage_section(page: &mut Page, title: &str, note: &str, run: &Path) -> Result<()> {
    page.h3(title);
    let name = rel(&page.dir, run);
    let Some(m) = read_metrics(run)? else {
        page.not_run(&format!("no {name}/metrics.csv"));
        return Ok(());
    };
    if !note.is_empty() {
        page.p(note);
    }
    if m.rows == 0 {
        page.not_run(&format!("{name}/metrics.csv has no iterations yet"));
    } else {
        let planned = read_json::<Value>(&run.join("config.json"), "run config")?
            .and_then(|c| c["iterations"].as_u64());
        let iterations = match (m.num("iteration"), planned) {
            (Some(i), Some(p)) => format!("{} of {p}", num(i)),
            (Some(i), None) => num(i),
            (None, _) => m.rows.to_string(),
        };
        let cell = |c: &str| m.get(c).map_or_else(|| "—".into(), |v| metric_value(c, v));
        page.table(
            &[
                "iterations",
                "env steps",
                "mean reward (per step)",
                "success",
                "fall rate",
                "episode return",
                "episode length (control steps)",
                "task reward (per step)",
            ],
            &[Row::new(vec![
                iterations,
                cell("env_steps"),
                cell("mean_reward"),
                cell("success_rate"),
                cell("fall_rate"),
                cell("episode_return"),
                cell("episode_length"),
                cell("task_reward"),
            ])],
        );
    }
    page.png(
        &run.join("curves.png"),
        &format!("{title}: training curves"),
    )?;
    if m.rows > 0 {
        let rows: Vec<Row> = m
            .header
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let v = m.last.get(i).map_or("", String::as_str);
                Row::new(vec![
                    h.clone(),
                    metric_value(h, v),
                    column_unit(h).to_string(),
                ])
            })
            .collect();
        page.raw(&format!(
            "<details><summary>every column of the last row of {}</summary>\n",
            esc(&format!("{name}/metrics.csv"))
        ));
        page.table(&["column", "value", "unit"], &rows);
        page.raw("</details>\n");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The files' shapes (tolerant mirrors where the writer's type is not deserialisable or
// non-finite numbers may have been written as `null`).

/// A stage line of `summary.json`.
#[derive(Debug, Clone, Deserialize)]
struct StageLine {
    stage: String,
    #[serde(default)]
    iterations: usize,
    #[serde(default)]
    wall_s: Option<f64>,
    #[serde(default)]
    last: Option<[Option<f64>; 3]>,
    #[serde(default)]
    skipped: bool,
}

/// An ablation row of `summary.json`.
#[derive(Debug, Clone, Deserialize)]
struct AblationRow {
    policy: String,
    survival_rate: Option<f64>,
    success_rate: Option<f64>,
}

/// The jerk comparison of `chain.json`.
#[derive(Debug, Clone, Deserialize)]
struct JerkFile {
    #[serde(default)]
    scale_rad_s3: Option<f64>,
    unified_before_after: [Option<f64>; 2],
    chained_before_after: [Option<f64>; 2],
    #[serde(default)]
    ratio_after: Option<f64>,
}

/// `chain.json` (`complete::ChainReport`).
#[derive(Debug, Clone, Deserialize)]
struct ChainFile {
    tau_star_s: Option<f64>,
    pool: usize,
    pool_attempts: usize,
    unified: [Option<f64>; 2],
    chained: [Option<f64>; 2],
    jerk: JerkFile,
}

/// `summary.json` (`pipeline::Summary`).
#[derive(Debug, Clone, Deserialize)]
struct SummaryFile {
    task: String,
    reference_source: String,
    #[serde(default)]
    reference_duration_s: Option<f64>,
    #[serde(default)]
    preset: String,
    #[serde(default)]
    budget: Option<f64>,
    #[serde(default)]
    stages: Vec<StageLine>,
    #[serde(default)]
    selection: Option<Selection>,
    #[serde(default)]
    sweep: Option<Sweep>,
    #[serde(default)]
    ablation: Vec<AblationRow>,
    #[serde(default)]
    chain: Option<ChainFile>,
    #[serde(default)]
    chain_error: Option<String>,
    #[serde(default)]
    onnx: Option<PathBuf>,
    #[serde(default)]
    wall_s: Option<f64>,
}

/// A mean/max pair of the retarget report.
#[derive(Debug, Clone, Copy, Deserialize)]
struct Stat {
    mean: Option<f64>,
    max: Option<f64>,
}

impl Stat {
    /// `mean / max` with `decimals` decimals.
    fn mean_max(&self, decimals: usize) -> String {
        format!(
            "{} / {}",
            fixed(self.mean, decimals),
            fixed(self.max, decimals)
        )
    }
}

/// Chain scales of the retarget report.
#[derive(Debug, Clone, Deserialize)]
struct Scales {
    legs: f64,
    torso: f64,
    arms: f64,
    #[serde(default)]
    human_lengths_m: Option<[f64; 3]>,
}

/// Placement of the retarget report.
#[derive(Debug, Clone, Deserialize)]
struct PlacementFile {
    yaw_rad: f64,
    translation_m: [f64; 3],
}

/// A body's IK error in the retarget report.
#[derive(Debug, Clone, Deserialize)]
struct BodyErrorFile {
    mapping: String,
    error_mm: Stat,
}

/// The retarget quality report (`motion::report::Report`, `trainer retarget --report`).
#[derive(Debug, Clone, Deserialize)]
struct RetargetFile {
    source: String,
    frames: usize,
    fps: f64,
    #[serde(default)]
    scene: String,
    #[serde(default)]
    scales: Option<Scales>,
    #[serde(default)]
    placement: Option<PlacementFile>,
    #[serde(default)]
    ik_position_error_mm: Option<Stat>,
    #[serde(default)]
    ik_position_error_worst_mm: Option<f64>,
    #[serde(default)]
    ik_error_by_body: Vec<BodyErrorFile>,
    joint_limit_violations: usize,
    foot_penetration_max_mm: Option<f64>,
    planted_foot_height_mm: Stat,
    #[serde(default)]
    planted_frames_by_surface: BTreeMap<String, usize>,
    foot_slide_mm_per_frame: Stat,
    contact_frames: [usize; 2],
    joint_speed_peak_rad_s: Option<f64>,
    #[serde(default)]
    joint_speed_peak_joint: String,
    root_jerk_m_s3: Stat,
    #[serde(default)]
    lifted_frames: usize,
    #[serde(default)]
    lift_max_mm: Option<f64>,
}

// ---------------------------------------------------------------------------------------------
// Sections.

/// Section 2: the retarget quality report at `json` (pictures beside it), or why there is none.
fn retarget_section(page: &mut Page, json: Option<&Path>, why_none: &str) -> Result<()> {
    page.h2("retarget", "Retarget quality");
    let Some(json) = json else {
        page.not_run(why_none);
        return Ok(());
    };
    let Some(r) = read_json::<RetargetFile>(json, "retarget quality report")? else {
        page.not_run(why_none);
        return Ok(());
    };
    page.p(&format!(
        "The quality report of the retargeting ({}), measured above the {} scene's surfaces.",
        rel(&page.dir, json),
        if r.scene.is_empty() { "?" } else { &r.scene }
    ));
    let mut rows = vec![
        Row::new(vec!["source".into(), r.source.clone(), String::new()]),
        Row::new(vec!["scene".into(), r.scene.clone(), String::new()]),
        Row::new(vec![
            "frames".into(),
            format!(
                "{} at {} ({} s)",
                r.frames,
                num(r.fps),
                num((r.frames.max(1) - 1) as f64 / r.fps)
            ),
            "frames, frames/s".into(),
        ]),
    ];
    if let Some(sc) = &r.scales {
        rows.push(Row::new(vec![
            "scale legs / torso / arms".into(),
            format!("{:.3} / {:.3} / {:.3}", sc.legs, sc.torso, sc.arms),
            "G1 / human".into(),
        ]));
        if let Some(h) = sc.human_lengths_m {
            rows.push(Row::new(vec![
                "human leg / torso / arm length".into(),
                format!("{:.3} / {:.3} / {:.3}", h[0], h[1], h[2]),
                "m".into(),
            ]));
        }
    }
    if let Some(p) = &r.placement {
        rows.push(Row::new(vec![
            "placement yaw; shift".into(),
            format!(
                "{:.3}; ({:.3}, {:.3}, {:.3})",
                p.yaw_rad, p.translation_m[0], p.translation_m[1], p.translation_m[2]
            ),
            "rad; m".into(),
        ]));
    }
    if let Some(e) = r.ik_position_error_mm {
        rows.push(Row::new(vec![
            "IK position error (mean / max over frames)".into(),
            e.mean_max(1),
            "mm".into(),
        ]));
        rows.push(Row::new(vec![
            "IK error, worst single body".into(),
            fixed(r.ik_position_error_worst_mm, 1),
            "mm".into(),
        ]));
    }
    let surfaces = if r.planted_frames_by_surface.is_empty() {
        "none".to_string()
    } else {
        r.planted_frames_by_surface
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    rows.extend([
        Row::new(vec![
            "joint-limit violations".into(),
            r.joint_limit_violations.to_string(),
            "frames × joints (must be 0)".into(),
        ]),
        Row::new(vec![
            "foot penetration, max".into(),
            fixed(r.foot_penetration_max_mm, 2),
            "mm".into(),
        ]),
        Row::new(vec![
            "planted sole height (mean / max)".into(),
            r.planted_foot_height_mm.mean_max(2),
            "mm".into(),
        ]),
        Row::new(vec![
            "planted feet on".into(),
            surfaces,
            "foot-frames".into(),
        ]),
        Row::new(vec![
            "foot slide in contact (mean / max)".into(),
            r.foot_slide_mm_per_frame.mean_max(2),
            "mm/frame".into(),
        ]),
        Row::new(vec![
            "contact frames left / right".into(),
            format!("{} / {}", r.contact_frames[0], r.contact_frames[1]),
            "frames".into(),
        ]),
        Row::new(vec![
            "joint speed peak".into(),
            format!(
                "{} ({})",
                fixed(r.joint_speed_peak_rad_s, 2),
                r.joint_speed_peak_joint
            ),
            "rad/s".into(),
        ]),
        Row::new(vec![
            "root jerk (mean / max)".into(),
            r.root_jerk_m_s3.mean_max(1),
            "m/s³".into(),
        ]),
        Row::new(vec![
            "no-penetration lifts".into(),
            format!(
                "{} frames, max {}",
                r.lifted_frames,
                fixed(r.lift_max_mm, 1)
            ),
            "frames, mm".into(),
        ]),
    ]);
    page.table(&["quantity", "value", "unit"], &rows);
    if !r.ik_error_by_body.is_empty() {
        let rows: Vec<Row> = r
            .ik_error_by_body
            .iter()
            .map(|b| {
                Row::new(vec![
                    b.mapping.clone(),
                    fixed(b.error_mm.mean, 1),
                    fixed(b.error_mm.max, 1),
                ])
            })
            .collect();
        page.raw("<details><summary>IK error per mapped body</summary>\n");
        page.table(
            &["human keypoint → G1 body", "mean (mm)", "max (mm)"],
            &rows,
        );
        page.raw("</details>\n");
    }
    page.png(
        &json.with_extension("strip.png"),
        "frames from the side: the human (blue) beside the G1 (orange), planted feet red",
    )?;
    page.png(
        &json.with_extension("metrics.png"),
        "per-frame quality metrics",
    )?;
    Ok(())
}

/// One candidate's reward terms, a line each, from a run config's spec.
fn candidate_terms(cfg: &Value, name: &str) -> Option<String> {
    let cands = cfg["spec"]["candidates"].as_array()?;
    let c = cands.iter().find(|c| c["name"].as_str() == Some(name))?;
    let mut lines = Vec::new();
    if let Some(note) = c["note"].as_str().filter(|n| !n.is_empty()) {
        lines.push(note.to_string());
    }
    for t in c["terms"].as_array().into_iter().flatten() {
        let mut l = format!(
            "{} × {}",
            t["weight"]
                .as_f64()
                .map_or_else(|| "?".into(), |w| format!("{w:+.3}")),
            text(&t["name"])
        );
        if let Some(k) = t["kind"]["term"].as_str() {
            let _ = write!(l, " ({k})");
        }
        if !t["after"].is_null() {
            let _ = write!(l, ", after {}", text(&t["after"]));
        }
        if !t["until"].is_null() {
            let _ = write!(l, ", until {}", text(&t["until"]));
        }
        lines.push(l);
    }
    if c["set_to_one_on_success"].as_bool() == Some(true) {
        lines.push("= 1 while the success condition holds".into());
    }
    Some(lines.join("\n"))
}

/// A candidate's run folder: inside the pipeline folder ([`inside`]), else the recorded path.
fn candidate_run(dir: &Path, run: &Path) -> PathBuf {
    inside(dir, run).map_or_else(|| run.to_path_buf(), |r| dir.join(r))
}

/// Section 4: the reward candidates.
fn selection_section(page: &mut Page, dir: &Path, sel: Option<&Selection>) -> Result<()> {
    page.h2("selection", "Reward candidates");
    let Some(sel) = sel else {
        page.not_run("no select-reward/selection.json (reward selection did not finish)");
        return Ok(());
    };
    let taus: Vec<String> = sel.taus_s.iter().map(|t| format!("{t:.3}")).collect();
    page.p(&format!(
        "{} candidates, {} iterations each from the fine-tuned tracker, scored at τ = {} s × {} episodes. The highest terminal success is kept (ties: survival, then the spec's order). Task returns are each candidate's own reward, not comparable across candidates.",
        sel.candidates.len(),
        sel.iterations,
        taus.join(", "),
        sel.episodes
    ));
    let mut rows = Vec::new();
    for c in &sel.candidates {
        let run = candidate_run(dir, &c.run);
        let terms = match read_json::<Value>(&run.join("config.json"), "run config")? {
            Some(cfg) => candidate_terms(&cfg, &c.name),
            None => None,
        };
        let kept = c.name == sel.best;
        let row = Row::new(vec![
            c.name.clone(),
            terms.unwrap_or_else(|| format!("(no {}/config.json)", rel(dir, &run))),
            pct(c.success_rate),
            pct(c.survival_rate),
            num(c.task_return),
            if kept {
                "✓ kept".into()
            } else {
                String::new()
            },
        ]);
        rows.push(if kept { row.class("kept") } else { row });
    }
    page.table(
        &[
            "candidate",
            "reward terms (weight × term)",
            "success",
            "survival",
            "task return",
            "kept",
        ],
        &rows,
    );
    if !sel.candidates.iter().any(|c| c.name == sel.best) {
        page.p(&format!(
            "The kept candidate `{}` is not among the scored ones.",
            sel.best
        ));
    }
    page.png(
        &dir.join("select-reward").join("selection.png"),
        "success and survival of each reward candidate",
    )
}

/// The sweep from `sweep.csv` alone (τ* recomputed by the method's rule).
fn sweep_from_csv(p: &Path) -> Result<Option<Vec<SweepPoint>>> {
    if !p.is_file() {
        return Ok(None);
    }
    let t = std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
    let mut lines = t.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .with_context(|| format!("{}: no `{n}` column", p.display()))
    };
    let (ct, cs, cv) = (col("tau_s")?, col("success_rate")?, col("survival_rate")?);
    let cr = header.iter().position(|h| *h == "reached_tau_rate");
    let mut points = Vec::new();
    for (k, l) in lines.enumerate() {
        let v: Vec<&str> = l.split(',').collect();
        let get = |i: usize| -> Result<f64> {
            v.get(i)
                .and_then(|x| x.trim().parse().ok())
                .with_context(|| format!("{}: row {} is not numbers", p.display(), k + 1))
        };
        points.push(SweepPoint {
            tau_s: get(ct)?,
            success_rate: get(cs)?,
            survival_rate: get(cv)?,
            reached_tau_rate: cr.map(get).transpose()?.unwrap_or(0.0),
        });
    }
    Ok(Some(points))
}

/// Where τ* lies relative to the PoNR window.
fn window_position(tau: f64, w: [f64; 2]) -> &'static str {
    if tau < w[0] {
        "before the spec's window"
    } else if tau > w[1] {
        "after the spec's window"
    } else {
        "inside the spec's window"
    }
}

/// The sweep's rows, τ* highlighted.
fn sweep_rows(points: &[SweepPoint], tau_star: f64, window: Option<[f64; 2]>) -> Vec<Row> {
    points
        .iter()
        .map(|p| {
            let star = p.tau_s == tau_star;
            let inside = window.map_or(String::new(), |w| {
                if p.tau_s >= w[0] && p.tau_s <= w[1] {
                    "in window".into()
                } else {
                    String::new()
                }
            });
            let row = Row::new(vec![
                format!("{:.3}", p.tau_s),
                if star { "τ*".into() } else { String::new() },
                inside,
                pct(p.success_rate),
                pct(p.survival_rate),
                pct(p.reached_tau_rate),
            ]);
            if star { row.class("star") } else { row }
        })
        .collect()
}

/// Section 5: the release-time sweep.
fn sweep_section(page: &mut Page, dir: &Path, sweep: Option<&Sweep>) -> Result<()> {
    page.h2("sweep", "Release-time sweep");
    let header = [
        "τ (s)",
        "",
        "PoNR window",
        "success",
        "survival",
        "reached τ",
    ];
    if let Some(sw) = sweep {
        page.p(&format!(
            "{} release times × {} seeded episodes each, deterministic actions from the first frame, under the physics {}; checkpoint {}.",
            sw.points.len(),
            sw.episodes,
            sw.physics,
            rel(dir, &sw.checkpoint)
        ));
        page.raw(&format!(
            "<p><strong>τ* = {:.3} s</strong> (the latest tested release with the best terminal success), {}: PoNR window [{:.3}, {:.3}] s.</p>\n",
            sw.tau_star_s,
            window_position(sw.tau_star_s, sw.window_s),
            sw.window_s[0],
            sw.window_s[1]
        ));
        page.table(
            &header,
            &sweep_rows(&sw.points, sw.tau_star_s, Some(sw.window_s)),
        );
    } else if let Some(points) = sweep_from_csv(&dir.join("sweep").join("sweep.csv"))? {
        let Some(tau) = complete::tau_star(&points) else {
            page.not_run("sweep/sweep.csv has no points");
            return Ok(());
        };
        page.raw(&format!(
            "<p>No sweep/sweep.json: read from sweep/sweep.csv, τ* recomputed by the method's rule: <strong>τ* = {tau:.3} s</strong>.</p>\n"
        ));
        page.table(&header, &sweep_rows(&points, tau, None));
    } else {
        page.not_run("no sweep/sweep.json or sweep/sweep.csv (the sweep did not finish)");
        return Ok(());
    }
    page.png(
        &dir.join("sweep").join("sweep.png"),
        "success and survival against the release time τ",
    )
}

/// Section 6: the ablations at τ*.
fn ablation_section(
    page: &mut Page,
    dir: &Path,
    summary: Option<&SummaryFile>,
    chain: Option<&ChainFile>,
) -> Result<()> {
    page.h2("ablations", "Ablations at τ*");
    let ran_any = dir.join("task-only").is_dir() || dir.join("chain").is_dir();
    let rows: Vec<Row> = match summary.map(|s| &s.ablation).filter(|a| !a.is_empty()) {
        Some(a) => a
            .iter()
            .map(|r| {
                Row::new(vec![
                    r.policy.clone(),
                    r.survival_rate.map_or("—".into(), pct),
                    r.success_rate.map_or("—".into(), pct),
                ])
            })
            .collect(),
        None => match chain {
            Some(c) => vec![
                Row::new(vec![
                    "unified".into(),
                    c.unified[1].map_or("—".into(), pct),
                    c.unified[0].map_or("—".into(), pct),
                ]),
                Row::new(vec![
                    "two-policy chaining".into(),
                    c.chained[1].map_or("—".into(), pct),
                    c.chained[0].map_or("—".into(), pct),
                ]),
            ],
            None => Vec::new(),
        },
    };
    if rows.is_empty() && chain.is_none() {
        if ran_any {
            page.not_run(
                "the ablations did not finish (no rows in summary.json, no chain/chain.json)",
            );
        } else if summary.is_some() {
            page.not_run("no task-only/ or chain/ folder: the pipeline ran with --no-ablations");
        } else {
            page.not_run(
                "no task-only/ or chain/ folder: the pipeline did not get that far (or runs with --no-ablations)",
            );
        }
        return Ok(());
    }
    if !rows.is_empty() {
        page.p("Each policy evaluated from the first frame, released at τ*, with the same seeded episodes.");
        page.table(&["policy", "survival", "success"], &rows);
    }
    match chain {
        Some(c) => {
            let j = &c.jerk;
            page.p(&format!(
                "Two-policy chaining: the tracker until τ* = {} s, then a completion policy trained from the {} start states that {} of {} tracker episodes reached there.",
                opt(c.tau_star_s),
                c.pool,
                c.pool,
                c.pool_attempts
            ));
            page.table(
                &[
                    "policy",
                    "joint jerk before τ* (normalised)",
                    "joint jerk after τ* (normalised)",
                ],
                &[
                    Row::new(vec![
                        "unified".into(),
                        opt(j.unified_before_after[0]),
                        opt(j.unified_before_after[1]),
                    ]),
                    Row::new(vec![
                        "two-policy chaining".into(),
                        opt(j.chained_before_after[0]),
                        opt(j.chained_before_after[1]),
                    ]),
                ],
            );
            page.p(&format!(
                "Jerk after the release, chaining / unified: {}×. Each curve is the episode-mean RMS joint jerk per control step, divided by the largest value either reaches within ±1 s of τ* ({} rad/s³); before and after are its means over [τ* − 0.5 s, τ*) and [τ*, τ* + 0.5 s).",
                opt(j.ratio_after),
                opt(j.scale_rad_s3)
            ));
            page.png(
                &dir.join("chain").join("jerk.png"),
                "normalised joint jerk aligned at τ*",
            )?;
        }
        None => match summary.and_then(|s| s.chain_error.as_deref()) {
            Some(e) => page.not_run(&format!("two-policy chaining did not run: {e}")),
            None => page.not_run("two-policy chaining: no chain/chain.json"),
        },
    }
    Ok(())
}

/// Section 7: the rendered clip and the interactive player.
fn clip_section(page: &mut Page, dir: &Path, summary: Option<&SummaryFile>) -> Result<()> {
    // Why nothing is there: the pipeline was told not to draw, or drawing failed.
    let why = match summary.map(|s| s.stages.iter().any(|st| st.stage == "render")) {
        Some(true) => {
            "the pipeline tried to render but wrote nothing (no headless GL context? its output says why)"
        }
        Some(false) => "the pipeline ran with --no-render (or without a renderer)",
        None => "no summary.json: the pipeline did not get that far",
    };
    page.h2("clip", "Rendered clip and player");
    let still = dir.join("frame.png");
    let poster = if still.is_file() {
        let bytes = std::fs::read(&still).with_context(|| format!("read {}", still.display()))?;
        png_data_uri(&bytes)
    } else {
        None
    };
    if dir.join("video.mp4").is_file() {
        let poster_attr = poster
            .as_deref()
            .map_or(String::new(), |p| format!(" poster=\"{p}\""));
        page.raw(&format!(
            "<video controls preload=\"metadata\" src=\"video.mp4\"{poster_attr}>Your browser cannot play <a href=\"video.mp4\">video.mp4</a>.</video>\n<p class=\"file\">video.mp4 (beside this page)</p>\n"
        ));
    } else if dir.join("video.png").is_file() {
        page.raw(
            "<img class=\"clip\" src=\"video.png\" alt=\"the rendered clip (animated PNG)\">\n<p class=\"file\">video.png, an animated PNG (beside this page; ffmpeg was missing for an MP4)</p>\n",
        );
    } else {
        page.not_run(&format!("no video.mp4 or video.png: {why}"));
        if still.is_file() {
            page.png(&still, "a still of the rendered clip")?;
        }
    }
    if dir.join("player.html").is_file() {
        page.raw(
            "<iframe src=\"player.html\" title=\"interactive 3-D player\"></iframe>\n<p><a href=\"player.html\">Open the interactive 3-D player on its own</a></p>\n",
        );
    } else {
        page.not_run(&format!("no player.html: {why}"));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Pages.

/// The synthetic-reference banner, when the source says so.
fn synthetic_banner(page: &mut Page, source: &str) {
    if source.starts_with("synthetic") {
        page.raw(&format!(
            "<p class=\"synthetic\"><strong>Synthetic reference.</strong> {} — the results below are on a keyframed attempt, not on a human video.</p>\n",
            esc(source)
        ));
    }
}

/// The spec's lines of a run config: outcome, PoNR window, completion time.
fn spec_rows(cfg: &Value) -> Vec<(String, String)> {
    let s = &cfg["spec"];
    if s.is_null() {
        return Vec::new();
    }
    let mut rows = vec![("intended outcome".to_string(), text(&s["outcome"]))];
    if let (Some(a), Some(b)) = (f(&s["ponr_window_s"][0]), f(&s["ponr_window_s"][1])) {
        rows.push(("PoNR window (spec)".into(), format!("[{a:.3}, {b:.3}] s")));
    }
    if let Some(c) = f(&s["completion_s"]) {
        rows.push(("completion time after τ".into(), format!("{} s", num(c))));
    }
    rows
}

/// The report of a pipeline folder.
fn pipeline_page(dir: &Path) -> Result<String> {
    let mut page = Page::new(dir);
    let summary: Option<SummaryFile> = read_json(&dir.join("summary.json"), "pipeline summary")?;
    let selection: Option<Selection> = match read_json(
        &dir.join("select-reward").join("selection.json"),
        "reward selection",
    )? {
        Some(s) => Some(s),
        None => summary.as_ref().and_then(|s| s.selection.clone()),
    };
    let sweep: Option<Sweep> = match read_json(&dir.join("sweep").join("sweep.json"), "sweep")? {
        Some(s) => Some(s),
        None => summary.as_ref().and_then(|s| s.sweep.clone()),
    };
    let chain: Option<ChainFile> =
        match read_json(&dir.join("chain").join("chain.json"), "chaining report")? {
            Some(c) => Some(c),
            None => summary.as_ref().and_then(|s| s.chain.clone()),
        };
    // The spec and task of the run: the first stage config there is.
    let mut cfg: Option<Value> = None;
    for stage in ["unified", "track-start", "track"] {
        if let Some(c) = read_json::<Value>(&dir.join(stage).join("config.json"), "run config")? {
            cfg = Some(c);
            break;
        }
    }
    let cfg = cfg.unwrap_or(Value::Null);

    // 1. Header.
    let (task, source, duration) = match &summary {
        Some(s) => (
            s.task.clone(),
            s.reference_source.clone(),
            s.reference_duration_s,
        ),
        None => {
            let r = dir.join("reference.ref");
            let (source, duration) = if r.is_file() {
                let reference = trainer::train::read_reference(&r)
                    .with_context(|| format!("read {}", r.display()))?;
                (reference.source.clone(), Some(reference.duration_s()))
            } else {
                ("(no reference.ref)".to_string(), None)
            };
            (text(&cfg["task"]), source, duration)
        }
    };
    let title = format!("tracc report: {task}");
    page.raw(&format!(
        "<h1 id=\"top\">{}</h1>\n<p>The Track-and-Complete pipeline on one attempt: retarget, prefix tracker, reward selection, unified τ-conditioned policy, release-time sweep, ablations.</p>\n",
        esc(&title)
    ));
    synthetic_banner(&mut page, &source);
    let mut rows = vec![
        ("task".to_string(), task.clone()),
        (
            "reference".into(),
            match duration {
                Some(d) => format!("{source} ({d:.2} s)"),
                None => source.clone(),
            },
        ),
    ];
    rows.extend(spec_rows(&cfg));
    match &summary {
        Some(s) => {
            rows.push((
                "preset × budget".into(),
                format!(
                    "{} × {}",
                    s.preset,
                    s.budget.map_or_else(|| "?".into(), num)
                ),
            ));
            let skipped = s.stages.iter().any(|st| st.skipped);
            rows.push((
                "total wall time".into(),
                format!(
                    "{} s{}",
                    s.wall_s.map_or_else(|| "?".into(), |w| format!("{w:.0}")),
                    if skipped {
                        " (of the last invocation; stages done before were skipped)"
                    } else {
                        ""
                    }
                ),
            ));
        }
        None => {
            rows.push(("preset".into(), text(&cfg["preset"])));
            rows.push((
                "total wall time".into(),
                "unknown: no summary.json (the pipeline did not finish)".into(),
            ));
        }
    }
    if let Some(sw) = &sweep {
        rows.push(("measured τ*".into(), format!("{:.3} s", sw.tau_star_s)));
    }
    page.kv(&rows);
    let onnx = summary
        .as_ref()
        .and_then(|s| s.onnx.as_ref())
        .and_then(|p| p.file_name().map(|n| dir.join(n)))
        .filter(|p| p.is_file())
        .or_else(|| Some(dir.join("unified.onnx")).filter(|p| p.is_file()));
    match onnx {
        Some(p) => {
            let name = rel(dir, &p);
            let bytes = std::fs::metadata(&p)
                .with_context(|| format!("read {}", p.display()))?
                .len();
            page.raw(&format!(
                "<p>Exported policy: <a href=\"{}\">{}</a> ({bytes} bytes; τ* in its metadata), for the runtime.</p>\n",
                esc(&name),
                esc(&name)
            ));
        }
        None => page.not_run("no unified.onnx: the policy was not exported"),
    }
    if summary.is_none() {
        page.not_run(
            "no summary.json: the pipeline did not finish; the sections below are read from the stage folders",
        );
    }

    // 2. Retarget quality.
    let mut json = dir.join("reference.json");
    if !json.is_file() {
        // `trainer demo` retargets beside its pipeline folder.
        let parent = dir.join("..").join("reference.json");
        if let Some(Value::String(s)) =
            read_json::<Value>(&parent, "retarget quality report")?.map(|v| v["source"].clone())
            && s == source
        {
            json = parent;
        }
    }
    let why = if source.starts_with("synthetic") {
        "the reference is the task's synthetic attempt (keyframed through the G1 IK): nothing was retargeted, so there is no quality report".to_string()
    } else {
        "no reference.json: the reference was not retargeted in this folder (a G1 reference was given)".to_string()
    };
    retarget_section(
        &mut page,
        Some(json.as_path()).filter(|j| j.is_file()),
        &why,
    )?;

    // 3. Training curves.
    page.h2("training", "Training curves");
    if let Some(s) = summary.as_ref().filter(|s| !s.stages.is_empty()) {
        let rows: Vec<Row> = s
            .stages
            .iter()
            .map(|st| {
                let [r, su, fa] = st.last.map_or([None; 3], |l| l);
                Row::new(vec![
                    format!(
                        "{}{}",
                        st.stage,
                        if st.skipped { " (done before)" } else { "" }
                    ),
                    st.iterations.to_string(),
                    st.wall_s.map_or_else(|| "—".into(), |w| format!("{w:.1}")),
                    if st.last.is_some() {
                        opt(r)
                    } else {
                        String::new()
                    },
                    su.map_or(String::new(), pct),
                    fa.map_or(String::new(), pct),
                ])
            })
            .collect();
        page.p("Every stage of the last invocation (summary.json):");
        page.table(
            &[
                "stage",
                "iterations",
                "wall (s)",
                "last mean reward",
                "last success",
                "last fall rate",
            ],
            &rows,
        );
    }
    stage_section(
        &mut page,
        "track",
        "The prefix tracker: PPO with reference-state initialisation.",
        &dir.join("track"),
    )?;
    stage_section(
        &mut page,
        "track-start (finetune-start)",
        "The tracker continued with resets at the first reference frame only.",
        &dir.join("track-start"),
    )?;
    let mut candidates: Vec<(String, PathBuf)> = match &selection {
        Some(sel) => sel
            .candidates
            .iter()
            .map(|c| (c.name.clone(), candidate_run(dir, &c.run)))
            .collect(),
        None => Vec::new(),
    };
    // Without a selection, the candidate folders there are.
    if candidates.is_empty()
        && let Ok(rd) = std::fs::read_dir(dir.join("select-reward"))
    {
        let mut found: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("config.json").is_file())
            .collect();
        found.sort();
        candidates = found.into_iter().map(|p| (rel(dir, &p), p)).collect();
    }
    if candidates.is_empty() {
        page.h3("reward candidates");
        page.not_run("no select-reward/ candidate runs");
    }
    for (name, run) in &candidates {
        stage_section(
            &mut page,
            &format!("candidate {name}"),
            "A reward candidate trained from the fine-tuned tracker under the unified reward.",
            run,
        )?;
    }
    stage_section(
        &mut page,
        "unified",
        "The unified τ-conditioned policy: task reward plus the tracking reward until the release τ.",
        &dir.join("unified"),
    )?;
    if dir.join("task-only").is_dir() {
        stage_section(
            &mut page,
            "task-only (ablation)",
            "Ablation: the task reward only, the reference masked throughout, unified's budget.",
            &dir.join("task-only"),
        )?;
    }
    if dir.join("chain").join("completion").is_dir() {
        stage_section(
            &mut page,
            "chain/completion (ablation)",
            "Two-policy chaining's completion policy: the task reward only, from the states the tracker reaches at τ*.",
            &dir.join("chain").join("completion"),
        )?;
    }
    if !dir.join("task-only").is_dir() && !dir.join("chain").is_dir() {
        page.h3("ablation stages");
        page.not_run(if summary.is_some() {
            "no task-only/ or chain/completion/ (the pipeline ran with --no-ablations)"
        } else {
            "no task-only/ or chain/completion/ (the pipeline did not get that far, or runs with --no-ablations)"
        });
    }

    // 4.–7.
    selection_section(&mut page, dir, selection.as_ref())?;
    sweep_section(&mut page, dir, sweep.as_ref())?;
    ablation_section(&mut page, dir, summary.as_ref(), chain.as_ref())?;
    clip_section(&mut page, dir, summary.as_ref())?;
    Ok(page.finish(&title))
}

/// An evaluation report (`trainer eval --json`) saved in a run folder.
fn eval_rows(r: &Value) -> Vec<(String, String)> {
    let rate = |k: &str| f(&r[k]).map_or_else(|| "—".into(), pct);
    let mut rows = vec![
        ("checkpoint".to_string(), text(&r["checkpoint"])),
        ("episodes".into(), text(&r["episodes"])),
        (
            "release τ".into(),
            f(&r["tau_s"]).map_or_else(
                || "none (the reference to its end)".into(),
                |t| format!("{t:.3} s"),
            ),
        ),
        ("horizon".into(), format!("{} s", opt(f(&r["horizon_s"])))),
        ("survival".into(), rate("survival_rate")),
        ("reached τ".into(), rate("reached_tau_rate")),
        ("success".into(), rate("success_rate")),
        ("candidate".into(), text(&r["candidate"])),
        (
            "task reward (per step) / return".into(),
            format!(
                "{} / {}",
                opt(f(&r["task_reward"])),
                opt(f(&r["task_return"]))
            ),
        ),
    ];
    if let Some(e) = r["rms_errors"].as_array() {
        let v: Vec<String> = e.iter().map(|x| opt(f(x))).collect();
        rows.push((
            "RMS tracking error before τ: pose (rad), velocity (rad/s), end effectors (m), root (m)".into(),
            v.join(" / "),
        ));
    }
    for (k, label) in [
        ("mean_time_lost_s", "mean termination time"),
        ("first_time_lost_s", "first termination"),
    ] {
        if let Some(t) = f(&r[k]) {
            rows.push((label.into(), format!("{} s", num(t))));
        }
    }
    for e in r["events"].as_array().into_iter().flatten() {
        rows.push((
            format!("event {}", text(&e[0])),
            f(&e[1]).map_or("—".into(), pct),
        ));
    }
    rows.push(("physics".into(), text(&r["physics"])));
    rows
}

/// The report of a single run folder.
fn run_page(dir: &Path) -> Result<String> {
    let mut page = Page::new(dir);
    let cfg_path = dir.join("config.json");
    let cfg: Value = read_json(&cfg_path, "run config")?
        .with_context(|| format!("{}: missing", cfg_path.display()))?;
    let (stage, task) = (text(&cfg["stage"]), text(&cfg["task"]));
    let title = format!("tracc report: {stage} run ({task})");
    page.raw(&format!(
        "<h1 id=\"top\">{}</h1>\n<p>A single training run folder (config.json, metrics.csv, curves.png, checkpoints/).</p>\n",
        esc(&title)
    ));
    let reference = cfg["reference"].as_str().map(PathBuf::from);
    let loaded = reference
        .as_ref()
        .filter(|p| p.is_file())
        .map(|p| trainer::train::read_reference(p));
    let source = match &loaded {
        Some(Ok(r)) => r.source.clone(),
        _ => String::new(),
    };
    synthetic_banner(&mut page, &source);
    let metrics = read_metrics(dir)?;
    let mut rows = vec![
        ("stage".to_string(), stage.clone()),
        ("task".into(), task.clone()),
        (
            "reference".into(),
            match (&reference, &loaded) {
                (Some(p), Some(Ok(r))) => format!(
                    "{} ({:.2} s) from {}",
                    r.source,
                    r.duration_s(),
                    p.display()
                ),
                (Some(p), Some(Err(e))) => format!("{} (unreadable: {e})", p.display()),
                (Some(p), None) => format!("{} (not found)", p.display()),
                (None, _) => "—".into(),
            },
        ),
    ];
    rows.extend(spec_rows(&cfg));
    rows.extend([
        ("preset".to_string(), text(&cfg["preset"])),
        (
            "iterations (done of planned)".into(),
            format!(
                "{} of {}",
                metrics.as_ref().map_or(0, |m| m.rows),
                text(&cfg["iterations"])
            ),
        ),
        (
            "worlds × rollout steps".into(),
            format!("{} × {}", text(&cfg["n_envs"]), text(&cfg["rollout_steps"])),
        ),
        ("physics threads".into(), text(&cfg["threads"])),
        ("seed".into(), text(&cfg["seed"])),
        ("device".into(), text(&cfg["device"])),
        ("reward".into(), text(&cfg["tracking"]["reward"])),
        ("reward candidate".into(), text(&cfg["candidate"])),
        ("physics".into(), text(&cfg["tracking"]["physics"])),
        ("continued from".into(), text(&cfg["from_run"])),
    ]);
    let ck = trainer::train::RunDir {
        path: dir.to_path_buf(),
    }
    .latest_checkpoint();
    let count = std::fs::read_dir(dir.join("checkpoints"))
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter(|e| e.path().extension().is_some_and(|x| x == "safetensors"))
                .count()
        })
        .unwrap_or(0);
    match &ck {
        Some(p) => {
            rows.push((
                "checkpoints".into(),
                format!("{count}, the latest {}", rel(dir, p)),
            ));
            match policy_export::checkpoint::Checkpoint::load(p) {
                Ok(c) => {
                    rows.push((
                        "τ* in the latest checkpoint".into(),
                        c.tau_star_s
                            .map_or_else(|| "none (not swept)".into(), |t| format!("{t:.3} s")),
                    ));
                    if let Some((a, b)) = c.ponr_window_s {
                        rows.push((
                            "PoNR window in the checkpoint".into(),
                            format!("[{a:.3}, {b:.3}] s"),
                        ));
                    }
                }
                Err(e) => rows.push(("latest checkpoint".into(), format!("unreadable: {e}"))),
            }
        }
        None => rows.push(("checkpoints".into(), "none yet".into())),
    }
    page.kv(&rows);

    // The retarget report of its reference, when it was retargeted with `--report` beside it.
    let json = reference
        .as_ref()
        .map(|p| p.with_extension("json"))
        .filter(|p| p.is_file());
    let why = if source.starts_with("synthetic") {
        "the reference is a synthetic attempt (keyframed through the G1 IK): nothing was retargeted"
            .to_string()
    } else {
        "no retarget quality report beside the run's reference (`trainer retarget --report`)"
            .to_string()
    };
    retarget_section(&mut page, json.as_deref(), &why)?;

    page.h2("training", "Training curves");
    stage_section(&mut page, &stage, "", dir)?;

    page.h2("evaluation", "Evaluations");
    let mut evals: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|e| e == "json")
                && p.file_name().is_some_and(|n| n != "config.json")
        })
        .collect();
    evals.sort();
    let mut any = false;
    for p in &evals {
        let Some(v) = read_json::<Value>(p, "JSON")? else {
            continue;
        };
        if v.get("horizon_s").is_none() || v.get("survival_rate").is_none() {
            continue;
        }
        any = true;
        page.h3(&rel(dir, p));
        page.kv(&eval_rows(&v));
    }
    if !any {
        page.not_run(
            "no evaluation report in the folder (`trainer eval CHECKPOINT --json DIR/eval.json`)",
        );
    }
    page.raw("<p class=\"notrun\">A single run folder: the reward candidates, the release-time sweep, the ablations and the rendered clip belong to a pipeline folder (<code>trainer pipeline</code>).</p>\n");
    Ok(page.finish(&title))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_covers_the_five_characters_and_leaves_the_rest() {
        assert_eq!(
            esc(r#"<script>alert("a" & 'b')</script>"#),
            "&lt;script&gt;alert(&quot;a&quot; &amp; &#39;b&#39;)&lt;/script&gt;"
        );
        assert_eq!(esc("τ* = 1.5 s — ✓"), "τ* = 1.5 s — ✓");
        assert_eq!(esc(""), "");
        assert_eq!(esc("&amp;"), "&amp;amp;");
    }

    #[test]
    fn tables_escape_every_cell_and_mark_highlighted_rows() {
        let h = table_html(
            &["a<b", "c"],
            &[
                Row::new(vec!["<i>x</i>".into(), "1 & 2".into()]),
                Row::new(vec!["kept".into(), "\"q\"".into()]).class("kept"),
            ],
        );
        assert_eq!(
            h,
            "<table>\n<tr><th>a&lt;b</th><th>c</th></tr>\n<tr><td>&lt;i&gt;x&lt;/i&gt;</td><td>1 &amp; 2</td></tr>\n<tr class=\"kept\"><td>kept</td><td>&quot;q&quot;</td></tr>\n</table>\n"
        );
        let kv = kv_html(&[("k'".into(), "<v>".into())]);
        assert_eq!(
            kv,
            "<table class=\"kv\">\n<tr><th>k&#39;</th><td>&lt;v&gt;</td></tr>\n</table>\n"
        );
        assert_eq!(table_html(&[], &[]), "<table>\n<tr></tr>\n</table>\n");
    }

    #[test]
    fn the_sweep_table_highlights_tau_star_and_the_window() {
        let p = |tau_s, success_rate| SweepPoint {
            tau_s,
            success_rate,
            survival_rate: 1.0,
            reached_tau_rate: 1.0,
        };
        let points = [p(1.0, 0.0), p(2.0, 0.5), p(3.0, 0.25)];
        let rows = sweep_rows(&points, 2.0, Some([1.5, 2.5]));
        assert_eq!(rows[1].class, Some("star"));
        assert_eq!(rows[1].cells[0], "2.000");
        assert_eq!(rows[1].cells[1], "τ*");
        assert_eq!(rows[1].cells[2], "in window");
        assert_eq!(rows[1].cells[3], "50.0 %");
        assert!(rows[0].class.is_none() && rows[2].class.is_none());
        assert_eq!(rows[0].cells[2], "");
        assert_eq!(window_position(2.0, [1.5, 2.5]), "inside the spec's window");
        assert_eq!(window_position(1.0, [1.5, 2.5]), "before the spec's window");
        assert_eq!(window_position(3.0, [1.5, 2.5]), "after the spec's window");
    }

    #[test]
    fn numbers_are_short_and_rates_are_percent() {
        assert_eq!(num(3.0), "3");
        assert_eq!(num(0.0), "0");
        assert_eq!(num(0.69448), "0.6945");
        assert_eq!(num(12.1853), "12.19");
        assert_eq!(num(2082.83), "2083");
        assert_eq!(num(5.6e-6), "5.600e-6");
        assert_eq!(num(0.34), "0.34");
        assert_eq!(num(12.1), "12.1");
        assert_eq!(num(-0.5), "-0.5");
        assert_eq!(fixed(Some(2.706e-13), 2), "0.00");
        assert_eq!(fixed(None, 1), "—");
        assert_eq!(num(f64::NAN), "NaN");
        assert_eq!(pct(0.125), "12.5 %");
        assert_eq!(metric_value("fall_rate", "0.5"), "50.0 %");
        assert_eq!(metric_value("mean_reward", "0.7722"), "0.7722");
        assert_eq!(metric_value("x", "n/a"), "n/a");
        assert_eq!(column_unit("task.settling"), "mean value per control step");
    }

    #[test]
    fn the_last_metrics_row_is_read_by_column() {
        let m =
            LastMetrics::parse("iteration,mean_reward,fall_rate\n1,0.5,0\n2,0.75,0.25\n").unwrap();
        assert_eq!(m.rows, 2);
        assert_eq!(m.num("iteration"), Some(2.0));
        assert_eq!(m.get("fall_rate"), Some("0.25"));
        assert_eq!(m.get("missing"), None);
        let empty = LastMetrics::parse("iteration,mean_reward\n").unwrap();
        assert_eq!((empty.rows, empty.last.len()), (0, 0));
        assert!(LastMetrics::parse("").is_none());
    }

    #[test]
    fn only_png_bytes_become_data_uris() {
        let mut bytes = PNG_SIGNATURE.to_vec();
        bytes.extend_from_slice(b"rest");
        let uri = png_data_uri(&bytes).unwrap();
        assert!(uri.starts_with("data:image/png;base64,iVBORw0KGg"), "{uri}");
        assert!(png_data_uri(b"GIF89a").is_none());
    }

    #[test]
    fn candidate_terms_list_weights_kinds_and_gates() {
        let cfg: Value = serde_json::from_str(
            r#"{"spec": {"candidates": [{"name": "a", "note": "n<", "set_to_one_on_success": true,
                "terms": [{"name": "h", "weight": 0.25, "kind": {"term": "pelvis-height"}, "after": "on-box-top", "until": null},
                          {"name": "p", "weight": -0.5, "kind": {"term": "non-top-contact"}, "after": null, "until": null}]}]}}"#,
        )
        .unwrap();
        assert_eq!(
            candidate_terms(&cfg, "a").unwrap(),
            "n<\n+0.250 × h (pelvis-height), after on-box-top\n-0.500 × p (non-top-contact)\n= 1 while the success condition holds"
        );
        assert!(candidate_terms(&cfg, "b").is_none());
    }

    #[test]
    fn recorded_paths_are_found_inside_a_moved_folder() {
        let d = std::env::temp_dir().join(format!("tracc-report-rel-{}", std::process::id()));
        std::fs::create_dir_all(d.join("select-reward/0-a")).unwrap();
        assert_eq!(rel(&d, &d.join("select-reward/0-a")), "select-reward/0-a");
        assert_eq!(rel(&d, &d), ".");
        // Written elsewhere (absolute, or relative to another working directory).
        assert_eq!(
            rel(&d, Path::new("/old/place/p/select-reward/0-a")),
            "select-reward/0-a"
        );
        assert_eq!(
            rel(&d, Path::new("out/p/select-reward/0-a")),
            "select-reward/0-a"
        );
        assert_eq!(
            candidate_run(&d, Path::new("/old/p/select-reward/0-a")),
            d.join("select-reward/0-a")
        );
        // Not inside: shown as it is.
        assert_eq!(rel(&d, Path::new("/else/where.ref")), "/else/where.ref");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_folder_of_neither_kind_is_refused_by_name() {
        let d = std::env::temp_dir().join(format!("tracc-report-unit-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("notes.txt"), "x").unwrap();
        let e = format!("{:#}", render(&d).unwrap_err());
        assert!(e.contains(&d.display().to_string()), "{e}");
        assert!(
            e.contains("pipeline folder") && e.contains("run folder"),
            "{e}"
        );
        // `trainer demo`'s folder: pointed at its pipeline folder.
        std::fs::create_dir_all(d.join("pipeline")).unwrap();
        std::fs::write(d.join("pipeline/summary.json"), "{}").unwrap();
        std::fs::write(d.join("reference.ref"), "").unwrap();
        let e = format!("{:#}", render(&d).unwrap_err());
        assert!(e.contains("`trainer demo`'s folder"), "{e}");
        assert!(e.contains(&d.join("pipeline").display().to_string()), "{e}");
        let missing = d.join("nope");
        let e = format!("{:#}", render(&missing).unwrap_err());
        assert!(e.contains("not a folder"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
