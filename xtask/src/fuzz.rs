//! `cargo xtask fuzz [--seconds N] [--engine libfuzzer|builtin] [--target NAME]...`: every
//! decoder that takes a file or a message, fuzzed for N seconds each (default 60), then one
//! table: decoder | engine | executions | exec/s | crashes found | corpus size.
//!
//! - `libfuzzer` (the default where `cargo +nightly` works): the cargo-fuzz crate `fuzz/`
//!   (outside the workspace), with cargo-fuzz installed if missing, pinned, into the git-ignored
//!   `.deps/cargo-fuzz` (`cargo install --locked cargo-fuzz --version 0.13.2`). The corpus
//!   (`fuzz/corpus/<target>`, seeded by `tracc-fuzz --write-seeds`: seeds built in code and the
//!   real files where present) grows across runs; crashes land in `fuzz/artifacts/<target>/`.
//! - `builtin` (stable; the fallback without nightly): the `tracc-fuzz` binary of the `tests`
//!   crate, the seeded mutation engine of `tracc_tests::fuzz`; crashes (as found and minimised)
//!   land in `fuzz/artifacts/builtin/<target>/`.
//!
//! The command fails when any decoder crashed, after printing the table.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};

/// The cargo-fuzz release installed when none is found.
const CARGO_FUZZ_VERSION: &str = "0.13.2";

struct Row {
    target: String,
    engine: &'static str,
    execs: u64,
    per_s: f64,
    crashes: usize,
    corpus: usize,
}

/// Parse the arguments and run the chosen engine.
pub fn fuzz(root: &Path, args: &[String]) -> Result<()> {
    let (mut seconds, mut engine, mut targets) = (60u64, None::<String>, Vec::new());
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || it.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--seconds" => {
                seconds = value()?
                    .parse()
                    .context("--seconds takes whole seconds per decoder")?
            }
            "--engine" => engine = Some(value()?.clone()),
            "--target" => targets.push(value()?.clone()),
            other => bail!(
                "fuzz: unknown argument `{other}` (--seconds N, --engine libfuzzer|builtin, --target NAME)"
            ),
        }
    }
    let engine = match engine.as_deref() {
        Some("builtin") => "builtin",
        Some("libfuzzer") => {
            if !nightly_works(root) {
                bail!("fuzz: --engine libfuzzer needs `cargo +nightly` (rustup toolchain nightly)");
            }
            "libfuzzer"
        }
        Some(other) => bail!("fuzz: unknown engine `{other}` (libfuzzer or builtin)"),
        None if nightly_works(root) => "libfuzzer",
        None => {
            println!("fuzz: no nightly toolchain (`cargo +nightly`): using the built-in engine");
            "builtin"
        }
    };
    let rows = match engine {
        "libfuzzer" => libfuzzer(root, seconds, &targets)?,
        _ => builtin(root, seconds, &targets)?,
    };
    print_table(&rows);
    let crashed: Vec<&str> = rows
        .iter()
        .filter(|r| r.crashes > 0)
        .map(|r| r.target.as_str())
        .collect();
    if !crashed.is_empty() {
        bail!(
            "fuzz: crashes in {} (inputs under fuzz/artifacts/)",
            crashed.join(", ")
        );
    }
    Ok(())
}

fn print_table(rows: &[Row]) {
    println!();
    println!("| decoder | engine | executions | exec/s | crashes found | corpus size |");
    println!("|---|---|---:|---:|---:|---:|");
    for r in rows {
        println!(
            "| {} | {} | {} | {:.0} | {} | {} |",
            r.target, r.engine, r.execs, r.per_s, r.crashes, r.corpus
        );
    }
    let total: u64 = rows.iter().map(|r| r.execs).sum();
    let crashes: usize = rows.iter().map(|r| r.crashes).sum();
    println!("| **all {}** | | {total} | | {crashes} | |", rows.len());
}

/// `cargo` for the project's own (stable) toolchain.
fn cargo_bin() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".into())
}

/// The `tracc-fuzz` binary with these arguments; its stdout.
fn tracc_fuzz(root: &Path, args: &[&str]) -> Result<(bool, String)> {
    let out = Command::new(cargo_bin())
        .current_dir(root)
        // The dev profile (opt-level 1, dependencies 2) with overflow checks and debug
        // assertions on, which turn silent wrap-arounds into crashes; it shares the test
        // suite's build.
        .args([
            "run",
            "--quiet",
            "--package",
            "tracc-tests",
            "--bin",
            "tracc-fuzz",
            "--",
        ])
        .args(args)
        .stderr(std::process::Stdio::inherit())
        .output()
        .context("cannot start cargo run --bin tracc-fuzz")?;
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    // Exit code 2: it ran and found crashes.
    if !out.status.success() && out.status.code() != Some(2) {
        bail!("tracc-fuzz failed with {}", out.status);
    }
    Ok((out.status.success(), stdout))
}

fn builtin(root: &Path, seconds: u64, targets: &[String]) -> Result<Vec<Row>> {
    let secs = seconds.to_string();
    let artifacts = root.join("fuzz/artifacts/builtin");
    let artifacts = artifacts.to_string_lossy();
    let mut args = vec!["--seconds", secs.as_str(), "--artifacts", &artifacts];
    for t in targets {
        args.extend(["--target", t.as_str()]);
    }
    let (_, stdout) = tracc_fuzz(root, &args)?;
    let rows = stdout
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.strip_prefix("row\t")?.split('\t').collect();
            Some(Row {
                target: f.first()?.to_string(),
                engine: "builtin",
                execs: f.get(1)?.parse().ok()?,
                per_s: {
                    let (n, s): (f64, f64) = (f.get(1)?.parse().ok()?, f.get(2)?.parse().ok()?);
                    n / s.max(1e-9)
                },
                crashes: f.get(3)?.parse().ok()?,
                corpus: f.get(4)?.parse().ok()?,
            })
        })
        .collect();
    Ok(rows)
}

fn nightly_works(root: &Path) -> bool {
    Command::new("rustup")
        .current_dir(root)
        .args(["run", "nightly", "cargo", "--version"])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The folder holding `cargo-fuzz`: on PATH, else `.deps/cargo-fuzz/bin`, installed there
/// (pinned) if missing.
fn cargo_fuzz(root: &Path) -> Result<Option<PathBuf>> {
    let on_path = Command::new("cargo-fuzz")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if on_path {
        return Ok(None);
    }
    let dir = root.join(".deps/cargo-fuzz");
    let bin = dir.join("bin");
    if !bin.join("cargo-fuzz").is_file() {
        println!(
            "fuzz: installing cargo-fuzz {CARGO_FUZZ_VERSION} into {}",
            dir.display()
        );
        crate::run(Command::new(cargo_bin()).current_dir(root).args([
            "install",
            "--locked",
            "cargo-fuzz",
            "--version",
            CARGO_FUZZ_VERSION,
            "--root",
            &dir.to_string_lossy(),
        ]))?;
    }
    Ok(Some(bin))
}

/// `cargo +nightly fuzz ARGS` from the repository root (cargo-fuzz finds `fuzz/`).
fn cargo_fuzz_command(root: &Path, bin: Option<&Path>) -> Command {
    let mut cmd = Command::new("rustup");
    cmd.current_dir(root)
        .args(["run", "nightly", "cargo", "fuzz"])
        // The stable cargo that runs xtask must not leak into the nightly build.
        .env_remove("CARGO")
        .env_remove("RUSTUP_TOOLCHAIN");
    if let Some(bin) = bin {
        let path = std::env::var_os("PATH").unwrap_or_default();
        let mut dirs = vec![bin.to_path_buf()];
        dirs.extend(std::env::split_paths(&path));
        if let Ok(joined) = std::env::join_paths(dirs) {
            cmd.env("PATH", joined);
        }
    }
    cmd
}

fn count_files(dir: &Path, prefixes: &[&str]) -> usize {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .filter_map(|e| e.ok())
            .filter(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                prefixes.is_empty() || prefixes.iter().any(|p| name.starts_with(p))
            })
            .count()
    })
}

fn libfuzzer(root: &Path, seconds: u64, targets: &[String]) -> Result<Vec<Row>> {
    let bin = cargo_fuzz(root)?;
    let corpus = root.join("fuzz/corpus");
    let mut seed_args = vec!["--write-seeds".to_string(), corpus.to_string_lossy().into()];
    for t in targets {
        seed_args.extend(["--target".to_string(), t.clone()]);
    }
    let seed_refs: Vec<&str> = seed_args.iter().map(String::as_str).collect();
    tracc_fuzz(root, &seed_refs)?;
    let names: Vec<String> = if targets.is_empty() {
        tracc_fuzz(root, &["--list"])?
            .1
            .lines()
            .map(str::to_string)
            .collect()
    } else {
        targets.to_vec()
    };
    crate::run(cargo_fuzz_command(root, bin.as_deref()).args(["build", "--release"]))?;
    let mut rows = Vec::new();
    for name in names {
        let dir = corpus.join(&name);
        let artifacts = root.join("fuzz/artifacts").join(&name);
        std::fs::create_dir_all(&artifacts)
            .with_context(|| format!("creating {}", artifacts.display()))?;
        let crash_kinds = ["crash-", "oom-", "timeout-", "leak-", "slow-unit-"];
        let before = count_files(&artifacts, &crash_kinds);
        let start = Instant::now();
        println!("fuzz: {name}, {seconds} s (libFuzzer)");
        let out = cargo_fuzz_command(root, bin.as_deref())
            .args(["run", "--release", &name])
            .arg(&dir)
            .arg("--")
            .args([
                format!("-max_total_time={seconds}"),
                "-print_final_stats=1".into(),
                "-rss_limit_mb=4096".into(),
                "-malloc_limit_mb=256".into(),
                "-timeout=20".into(),
                format!("-artifact_prefix={}/", artifacts.display()),
            ])
            .output()
            .with_context(|| format!("cannot start cargo fuzz run {name}"))?;
        let elapsed = start.elapsed().as_secs_f64();
        let stderr = String::from_utf8_lossy(&out.stderr);
        let stat = |key: &str| -> Option<f64> {
            stderr
                .lines()
                .find_map(|l| l.strip_prefix(key))
                .and_then(|n| n.trim().parse().ok())
        };
        let execs = stat("stat::number_of_executed_units:").unwrap_or(0.0) as u64;
        let per_s = stat("stat::average_exec_per_sec:").unwrap_or(execs as f64 / elapsed.max(1e-3));
        let found = count_files(&artifacts, &crash_kinds).saturating_sub(before);
        if !out.status.success() {
            // The tail of libFuzzer's report: the panic message and the input it saved.
            let tail: Vec<&str> = stderr.lines().rev().take(25).collect();
            for l in tail.iter().rev() {
                eprintln!("  {l}");
            }
            if found == 0 {
                bail!(
                    "cargo fuzz run {name} failed with {} and saved no input",
                    out.status
                );
            }
        }
        rows.push(Row {
            target: name,
            engine: "libfuzzer",
            execs,
            per_s,
            crashes: found,
            corpus: count_files(&dir, &[]),
        });
    }
    Ok(rows)
}
