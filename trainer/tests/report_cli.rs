//! `trainer report DIR` through the binary: a real tiny pipeline folder (the synthetic box-jump
//! attempt with both ablations, built once per test binary at the pipeline test's smallest
//! settings and copied by every test that writes), a retargeted pipeline without ablations, a
//! single run folder, the clip and player when present, escaping, byte-identical reruns, and
//! refusals that name the folder or the file.

mod common;
use common::{json, ok, s, tiny_pipeline, trainer};

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use base64::Engine as _;

/// The synthetic box-jump pipeline with ablations, built once (the pipeline test's settings;
/// no clip or player, so the folder is the same wherever a GL context is or is not).
fn pipeline() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let out_dir = common::tmp("report-cli", "shared").join("p");
        let out = ok(&trainer(&tiny_pipeline(&out_dir, &["--no-render"])));
        assert!(out.contains("report.html"), "the pipeline says so: {out}");
        out_dir
    })
}

/// Copy a folder tree (without the resume files, which no report reads).
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("create the copy");
    for e in std::fs::read_dir(from).expect("list the folder") {
        let e = e.expect("a folder entry");
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if src.is_dir() {
            copy_tree(&src, &dst);
        } else if e.file_name() != "resume.safetensors" {
            std::fs::copy(&src, &dst).expect("copy a file");
        }
    }
}

/// A private copy of the shared pipeline folder.
fn pipeline_copy(name: &str) -> (PathBuf, PathBuf) {
    let d = common::tmp("report-cli", name);
    let p = d.join("p");
    copy_tree(pipeline(), &p);
    (d, p)
}

/// Run `trainer report DIR` and read the page.
fn report(dir: &Path) -> String {
    let out = ok(&trainer(&["report", s(dir)]));
    let path = dir.join("report.html");
    assert!(
        out.contains("wrote the report") && out.contains(&path.display().to_string()),
        "{out}"
    );
    std::fs::read_to_string(&path).expect("report.html")
}

/// Every embedded picture, decoded: (width, height) each.
fn embedded_pngs(html: &str) -> Vec<(u32, u32)> {
    const PREFIX: &str = "data:image/png;base64,";
    let mut sizes = Vec::new();
    let mut rest = html;
    while let Some(i) = rest.find(PREFIX) {
        let tail = &rest[i + PREFIX.len()..];
        let end = tail.find('"').expect("the data URI ends in a quote");
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(&tail[..end])
            .expect("valid base64");
        assert!(bytes.starts_with(&[0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a]));
        let reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .expect("a PNG");
        let info = reader.info();
        assert!(info.width > 0 && info.height > 0);
        sizes.push((info.width, info.height));
        rest = &tail[end..];
    }
    sizes
}

/// The rows of the page's tables with a class (`star`, `kept`).
fn rows_of_class<'a>(html: &'a str, class: &str) -> Vec<&'a str> {
    let open = format!("<tr class=\"{class}\">");
    html.match_indices(&open)
        .map(|(i, _)| {
            let row = &html[i..];
            &row[..row.find("</tr>").expect("the row ends")]
        })
        .collect()
}

#[test]
fn a_pipeline_folder_gets_every_section_with_its_pictures_and_tables() {
    let src = pipeline();
    assert!(
        src.join("report.html").is_file(),
        "the pipeline writes its report at the end"
    );
    let (d, p) = pipeline_copy("sections");
    let html = report(&p);
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(html.contains("<h1 id=\"top\">tracc report: box-jump</h1>"));
    for id in [
        "retarget",
        "training",
        "selection",
        "sweep",
        "ablations",
        "clip",
    ] {
        assert!(html.contains(&format!("<h2 id=\"{id}\">")), "section {id}");
    }
    // Self-contained: no script, no network.
    assert!(!html.contains("<script") && !html.contains("http://") && !html.contains("https://"));
    // The synthetic label, prominently, and why there is no retarget report.
    assert!(html.contains("<p class=\"synthetic\"><strong>Synthetic reference.</strong>"));
    assert!(html.contains("Not run: the reference is the task&#39;s synthetic attempt"));
    assert!(html.contains("preset × budget</th><td>tiny × 1</td>"));
    assert!(html.contains("<a href=\"unified.onnx\">unified.onnx</a>"));
    // Curves of track, track-start, 3 candidates, unified, task-only and the completion
    // policy; selection, sweep and jerk: every picture embedded and decodable.
    let pictures = embedded_pngs(&html);
    assert_eq!(pictures.len(), 11, "{pictures:?}");
    for stage in [
        "track",
        "track-start (finetune-start)",
        "unified",
        "task-only (ablation)",
        "chain/completion (ablation)",
    ] {
        assert!(html.contains(&format!("<h3>{stage}</h3>")), "{stage}");
    }
    // The last metrics row: 3 of 3 iterations at the tiny preset, for the 8 trained stages.
    assert_eq!(html.matches("<td>3 of 3</td>").count(), 8);
    // The kept candidate is marked, once, with its terms.
    let sel = json(&p.join("select-reward/selection.json"));
    let best = sel["best"].as_str().expect("best");
    let kept = rows_of_class(&html, "kept");
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(kept[0].starts_with(&format!("<tr class=\"kept\"><td>{best}</td>")));
    assert!(
        kept[0].contains("✓ kept") && kept[0].contains(" × "),
        "{}",
        kept[0]
    );
    // τ* from sweep.json is the highlighted row of the sweep table.
    let sweep = json(&p.join("sweep/sweep.json"));
    let tau = sweep["tau_star_s"].as_f64().expect("tau_star_s");
    let star = rows_of_class(&html, "star");
    assert_eq!(star.len(), 1, "{star:?}");
    assert!(
        star[0].starts_with(&format!("<tr class=\"star\"><td>{tau:.3}</td><td>τ*</td>")),
        "{}",
        star[0]
    );
    assert!(html.contains(&format!("<strong>τ* = {tau:.3} s</strong>")));
    assert!(html.contains("PoNR window [2.000, 2.600] s"));
    // The ablations at τ* and the jerk comparison.
    for row in [
        "<td>unified</td>",
        "<td>task reward only</td>",
        "<td>two-policy chaining</td>",
    ] {
        assert!(html.contains(row), "{row}");
    }
    assert!(html.contains("Jerk after the release, chaining / unified"));
    // No clip or player in this folder: said so.
    assert!(html.contains("Not run: no video.mp4 or video.png: the pipeline ran with --no-render"));
    assert!(html.contains("Not run: no player.html: the pipeline ran with --no-render"));
    // Nothing names where the folder is (or was): the page moves with it.
    assert!(
        !html.contains(s(&d)) && !html.contains(s(src)),
        "absolute paths"
    );

    // Deterministic: again, and on another copy, the same bytes.
    let again = report(&p);
    assert!(again == html, "the same folder gives the same bytes");
    let (d2, p2) = pipeline_copy("sections-2");
    assert!(
        report(&p2) == html,
        "a copy of the folder gives the same bytes"
    );
    eprintln!("report of the test pipeline: {} bytes", html.len());
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&d2);
}

#[test]
fn strings_from_the_files_are_escaped() {
    let (d, p) = pipeline_copy("escape");
    let hostile = r#"<script>alert('x')</script> & "q""#;
    let mut summary = json(&p.join("summary.json"));
    summary["reference_source"] = hostile.into();
    // And the chaining ablation failed, with a message that has markup in it.
    summary["chain"] = serde_json::Value::Null;
    summary["chain_error"] = "no start states <at τ*>".into();
    std::fs::remove_file(p.join("chain/chain.json")).unwrap();
    std::fs::write(p.join("summary.json"), summary.to_string()).unwrap();
    let mut sel = json(&p.join("select-reward/selection.json"));
    let best = sel["best"].as_str().expect("best").to_string();
    for c in sel["candidates"].as_array_mut().expect("candidates") {
        if c["name"].as_str() == Some(&best) {
            c["name"] = "<b>kept</b>".into();
        }
    }
    sel["best"] = "<b>kept</b>".into();
    std::fs::write(p.join("select-reward/selection.json"), sel.to_string()).unwrap();
    let html = report(&p);
    assert!(
        !html.contains("<script") && !html.contains("<b>kept"),
        "raw markup"
    );
    assert!(
        html.contains("&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; &quot;q&quot;"),
        "the source, escaped"
    );
    assert!(html.contains("<tr class=\"kept\"><td>&lt;b&gt;kept&lt;/b&gt;</td>"));
    assert!(
        html.contains("Not run: two-policy chaining did not run: no start states &lt;at τ*&gt;")
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn the_clip_and_the_player_are_shown_when_present() {
    let (d, p) = pipeline_copy("clip");
    std::fs::write(p.join("video.mp4"), b"not really an mp4").unwrap();
    std::fs::copy(p.join("sweep/sweep.png"), p.join("frame.png")).unwrap();
    std::fs::write(p.join("player.html"), "<html>player</html>").unwrap();
    let html = report(&p);
    assert!(html.contains(
        "<video controls preload=\"metadata\" src=\"video.mp4\" poster=\"data:image/png;base64,"
    ));
    assert!(html.contains("<iframe src=\"player.html\""));
    assert!(html.contains("<a href=\"player.html\">"));
    assert_eq!(embedded_pngs(&html).len(), 12, "the still is the poster");
    // The animated-PNG fallback where ffmpeg was missing.
    std::fs::remove_file(p.join("video.mp4")).unwrap();
    std::fs::copy(p.join("sweep/sweep.png"), p.join("video.png")).unwrap();
    let html = report(&p);
    assert!(!html.contains("<video"));
    assert!(html.contains("<img class=\"clip\" src=\"video.png\""));
    // Only the still: shown embedded, with the note that no clip was rendered.
    std::fs::remove_file(p.join("video.png")).unwrap();
    std::fs::remove_file(p.join("player.html")).unwrap();
    let html = report(&p);
    assert!(html.contains("Not run: no video.mp4 or video.png"));
    assert!(html.contains("a still of the rendered clip"));
    assert!(html.contains("Not run: no player.html"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_single_run_folder_gets_its_own_report() {
    let d = common::tmp("report-cli", "run");
    let run = d.join("track");
    copy_tree(&pipeline().join("track"), &run);
    let html = report(&run);
    assert!(html.contains("<h1 id=\"top\">tracc report: track run (box-jump)</h1>"));
    assert!(html.contains("<h2 id=\"training\">") && html.contains("<h2 id=\"retarget\">"));
    assert!(
        html.contains("<p class=\"synthetic\">"),
        "its reference is labelled"
    );
    assert!(html.contains("<td>3 of 3</td>"));
    assert!(html.contains("3, the latest checkpoints/iter_000003.safetensors"));
    assert_eq!(embedded_pngs(&html).len(), 1, "its curves");
    assert!(html.contains("Not run: no evaluation report"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_retargeted_pipeline_reports_the_retarget_quality_and_what_did_not_run() {
    // The real GVHMR clip when it is there (2 s), else the BVH clip bvh_anim ships.
    let input = if cfg!(tracc_shared_motion) {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/motion/tennis_hmr4d_results.pt")
    } else {
        motion::bvh::fixture_path().expect("the bvh_anim fixture")
    };
    let d = common::tmp("report-cli", "retarget");
    let p = d.join("p");
    ok(&trainer(&common::quickest_pipeline(
        s(&input),
        "box-jump",
        &p,
    )));
    let html = std::fs::read_to_string(p.join("report.html")).expect("the pipeline's report");
    assert!(!html.contains("class=\"synthetic\""));
    for row in [
        "<td>IK position error (mean / max over frames)</td>",
        "<td>joint-limit violations</td><td>0</td>",
        "<td>foot penetration, max</td>",
        "<td>planted feet on</td>",
        "<td>root jerk (mean / max)</td><td>",
    ] {
        assert!(html.contains(row), "{row}");
    }
    let source = json(&p.join("reference.json"))["source"]
        .as_str()
        .expect("source")
        .to_string();
    assert!(html.contains(&format!("<td>source</td><td>{source}</td>")));
    assert!(html.contains("(reference.strip.png)") && html.contains("(reference.metrics.png)"));
    // Strip and metrics; track, track-start, 3 candidates, unified; selection and sweep.
    assert_eq!(embedded_pngs(&html).len(), 10);
    assert!(html.contains("<h2 id=\"ablations\">"));
    assert!(
        html.contains(
            "Not run: no task-only/ or chain/ folder: the pipeline ran with --no-ablations"
        )
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn folders_of_neither_kind_and_corrupt_files_are_refused_by_name() {
    let d = common::tmp("report-cli", "refuse");
    let other = d.join("photos");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("cat.txt"), "meow").unwrap();
    let out = trainer(&["report", s(&other)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains(s(&other)), "{err}");
    assert!(
        err.contains("pipeline folder") && err.contains("run folder"),
        "{err}"
    );
    assert!(!other.join("report.html").exists());
    // A corrupt sweep.json in a pipeline folder: named.
    let (d2, p) = pipeline_copy("corrupt");
    let bad = p.join("sweep").join("sweep.json");
    std::fs::write(&bad, "{ \"tau_star_s\": ").unwrap();
    let out = trainer(&["report", s(&p)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains(&bad.display().to_string()) && err.contains("corrupt"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&d2);
}
