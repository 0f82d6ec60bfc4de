//! `tracc-fuzz`: the built-in fuzzing engine over every decoder, time-bounded (what
//! `cargo xtask fuzz --engine builtin` runs), and the seed writer of the libFuzzer corpus.
//!
//! ```text
//! tracc-fuzz [--seconds N] [--execs N] [--seed S] [--target NAME]... [--artifacts DIR]
//! tracc-fuzz --write-seeds DIR      # DIR/<target>/seed-<k>: the seeds, and the real files
//! tracc-fuzz --list                 # the target names
//! ```
//! Each target is fuzzed for `--seconds` (default 10) or `--execs`; every crash is written to
//! `DIR/<target>/crash-<hash>` (the input as found), `…-min` (minimised) and `….txt` (what
//! failed, the minimised input as a byte string). One line per target goes to stdout, tab
//! separated, prefixed `row`: name, executions, seconds, crashes, corpus size.

use std::path::PathBuf;
use std::process::ExitCode;

use tracc_tests::fuzz::{self, Config, TARGETS, TrackingAlloc};

#[global_allocator]
static ALLOC: TrackingAlloc = TrackingAlloc;

fn main() -> ExitCode {
    match run() {
        Ok(0) => ExitCode::SUCCESS,
        Ok(_) => ExitCode::from(2),
        Err(e) => {
            eprintln!("tracc-fuzz: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<usize, String> {
    let mut args = std::env::args().skip(1);
    let (mut seconds, mut execs, mut seed) = (10.0f64, None::<u64>, 14u64);
    let (mut names, mut artifacts, mut write_seeds) = (Vec::new(), None, None);
    while let Some(a) = args.next() {
        let mut value = |what: &str| args.next().ok_or(format!("{what} needs a value"));
        match a.as_str() {
            "--seconds" => {
                seconds = value("--seconds")?
                    .parse()
                    .map_err(|e| format!("--seconds: {e}"))?
            }
            "--execs" => {
                execs = Some(
                    value("--execs")?
                        .parse()
                        .map_err(|e| format!("--execs: {e}"))?,
                )
            }
            "--seed" => {
                seed = value("--seed")?
                    .parse()
                    .map_err(|e| format!("--seed: {e}"))?
            }
            "--target" => names.push(value("--target")?),
            "--artifacts" => artifacts = Some(PathBuf::from(value("--artifacts")?)),
            "--write-seeds" => write_seeds = Some(PathBuf::from(value("--write-seeds")?)),
            "--list" => {
                for t in TARGETS {
                    println!("{}", t.name);
                }
                return Ok(0);
            }
            other => {
                return Err(format!(
                    "unknown argument `{other}` (see the source's docs)"
                ));
            }
        }
    }
    let targets: Vec<&fuzz::Target> = if names.is_empty() {
        TARGETS.iter().collect()
    } else {
        names
            .iter()
            .map(|n| fuzz::target(n).ok_or(format!("no target `{n}`")))
            .collect::<Result<_, _>>()?
    };
    let shared = tracc_tests::shared_dir();
    if let Some(dir) = write_seeds {
        for t in &targets {
            let d = dir.join(t.name);
            std::fs::create_dir_all(&d).map_err(|e| format!("{}: {e}", d.display()))?;
            let real = (t.real_seeds)(shared.as_deref());
            let seeds = (t.seeds)()
                .into_iter()
                .chain(real.into_iter().map(|(_, b)| b));
            for (k, bytes) in seeds.enumerate() {
                let p = d.join(format!("seed-{k}"));
                std::fs::write(&p, bytes).map_err(|e| format!("{}: {e}", p.display()))?;
            }
        }
        return Ok(0);
    }
    let mut total = 0;
    for t in targets {
        let mut cfg = match execs {
            Some(n) => Config::execs(seed, n),
            None => Config::seconds(seed, seconds),
        };
        cfg.extra_seeds = (t.real_seeds)(shared.as_deref())
            .into_iter()
            .map(|(_, b)| b)
            .collect();
        let r = fuzz::fuzz(t, &cfg);
        for c in &r.crashes {
            eprintln!("{}: CRASH {}", t.name, c.failure);
            eprintln!("  minimised: {}", fuzz::escape(&c.minimised));
            if let Some(dir) = &artifacts {
                let d = dir.join(t.name);
                let id = format!("crash-{:016x}", fuzz::fnv(&c.minimised));
                let write = |name: String, bytes: &[u8]| {
                    std::fs::create_dir_all(&d)
                        .and_then(|()| std::fs::write(d.join(&name), bytes))
                        .map_err(|e| format!("{}: {e}", d.join(&name).display()))
                };
                write(id.clone(), &c.input)?;
                write(format!("{id}-min"), &c.minimised)?;
                write(
                    format!("{id}.txt"),
                    format!("{}\nminimised: {}\n", c.failure, fuzz::escape(&c.minimised))
                        .as_bytes(),
                )?;
            }
        }
        total += r.crashes.len();
        println!(
            "row\t{}\t{}\t{:.3}\t{}\t{}",
            t.name,
            r.execs,
            r.elapsed.as_secs_f64(),
            r.crashes.len(),
            r.corpus
        );
    }
    Ok(total)
}
