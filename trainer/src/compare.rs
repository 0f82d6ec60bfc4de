//! `trainer compare`: the in-run evaluations of several runs side by side — one figure of
//! survival, tracking-lost time and curriculum horizon against training wall time, and one table
//! row per run at a common wall time — for the A/B measurements of the recipe's levers.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// Arguments of `trainer compare`.
#[derive(clap::Args, Debug, Clone)]
pub struct CompareArgs {
    /// Run folders, each `LABEL=FOLDER` or `FOLDER` (then its name is the label); each must hold
    /// the `eval.csv` its in-run evaluations wrote.
    #[arg(required = true)]
    pub runs: Vec<String>,
    /// The figure (PNG); the table is also written beside it as CSV (`.csv`).
    #[arg(long)]
    pub out: PathBuf,
    /// Compare at this much training wall time, minutes: each run's last evaluation at or
    /// before it (default: each run's last evaluation).
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub at_minutes: Option<f64>,
}

/// One in-run evaluation as `eval.csv` records it.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// Env steps trained.
    pub env_steps: f64,
    /// Training wall time, s.
    pub wall_s: f64,
    /// The horizon evaluated up to, s (the reference's end without a curriculum).
    pub horizon_s: f64,
    /// First-frame survival up to the horizon.
    pub survival: f64,
    /// Mean and first time the terminated episodes ended, s.
    pub lost_mean_s: f64,
    /// Earliest.
    pub lost_first_s: f64,
    /// Episodes each rule ended (`end.<rule>` columns).
    pub ended_by: Vec<(String, f64)>,
}

/// Read a run's `eval.csv` by its column names; a missing column or a bad number is named
/// with the file and line.
pub fn read_evals(path: &Path) -> Result<Vec<Point>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .with_context(|| format!("{}: empty", path.display()))?
        .split(',')
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let need =
        |name: &str| col(name).with_context(|| format!("{}: no `{name}` column", path.display()));
    let (steps, wall, survival, lost_mean, lost_first) = (
        need("env_steps")?,
        need("wall_s")?,
        need("survival")?,
        need("lost_mean_s")?,
        need("lost_first_s")?,
    );
    let horizon = col("horizon_s");
    let rules: Vec<(usize, &str)> = header
        .iter()
        .enumerate()
        .filter_map(|(k, h)| h.strip_prefix("end.").map(|r| (k, r)))
        .collect();
    let mut out = Vec::new();
    for (n, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let num = |k: usize| -> Result<f64> {
            cells
                .get(k)
                .and_then(|c| c.parse::<f64>().ok())
                .with_context(|| {
                    format!(
                        "{} line {}: column `{}` is not a number",
                        path.display(),
                        n + 2,
                        header[k]
                    )
                })
        };
        out.push(Point {
            env_steps: num(steps)?,
            wall_s: num(wall)?,
            horizon_s: match horizon {
                Some(k) => num(k)?,
                None => f64::NAN,
            },
            survival: num(survival)?,
            lost_mean_s: num(lost_mean)?,
            lost_first_s: num(lost_first)?,
            ended_by: rules
                .iter()
                .map(|&(k, r)| Ok((r.to_string(), num(k)?)))
                .collect::<Result<_>>()?,
        });
    }
    Ok(out)
}

/// `trainer compare`.
pub fn run(a: &CompareArgs) -> Result<()> {
    let mut runs: Vec<(String, Vec<Point>)> = Vec::new();
    for arg in &a.runs {
        let (label, folder) = match arg.split_once('=') {
            Some((l, f)) => (l.to_string(), PathBuf::from(f)),
            None => {
                let f = PathBuf::from(arg);
                let l = f
                    .file_name()
                    .map_or_else(|| arg.clone(), |n| n.to_string_lossy().into_owned());
                (l, f)
            }
        };
        let evals = read_evals(&folder.join("eval.csv"))?;
        if evals.is_empty() {
            bail!("{}: no in-run evaluation yet", folder.display());
        }
        runs.push((label, evals));
    }
    let at = |evals: &[Point]| -> Option<Point> {
        match a.at_minutes {
            None => evals.last().cloned(),
            Some(m) => evals.iter().rev().find(|p| p.wall_s <= 60.0 * m).cloned(),
        }
    };
    let mut csv = String::from(
        "run,wall_min,env_steps_m,horizon_s,survival,lost_mean_s,lost_first_s,best_full_survival,ended_most_by\n",
    );
    println!(
        "| run | at (min) | env steps | horizon | survival | lost at (mean, first) | best survival over the whole clip | ended most by |"
    );
    println!("|---|---:|---:|---:|---:|---|---:|---|");
    // The whole clip: the longest horizon any run evaluated (the runs compared share a clip;
    // a run without a curriculum evaluates to its end from the start).
    let full = runs
        .iter()
        .flat_map(|(_, e)| e.iter().map(|p| p.horizon_s))
        .filter(|h| h.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    for (label, evals) in &runs {
        let Some(p) = at(evals) else {
            println!("| {label} | – | – | – | – | – | – | no evaluation by then |");
            continue;
        };
        let best_full = evals
            .iter()
            .filter(|e| {
                e.wall_s <= p.wall_s && (e.horizon_s.is_nan() || e.horizon_s >= full - 1e-9)
            })
            .map(|e| e.survival)
            .fold(0.0, f64::max);
        let most = p
            .ended_by
            .iter()
            .filter(|(_, n)| *n > 0.0)
            .max_by(|x, y| x.1.total_cmp(&y.1))
            .map_or_else(|| "–".to_string(), |(r, n)| format!("{r} ({n:.0})"));
        println!(
            "| {label} | {:.1} | {:.2} M | {:.1} s | {:.0} % | {:.2} s, {:.2} s | {:.0} % | {most} |",
            p.wall_s / 60.0,
            p.env_steps / 1e6,
            p.horizon_s,
            100.0 * p.survival,
            p.lost_mean_s,
            p.lost_first_s,
            100.0 * best_full
        );
        csv.push_str(&format!(
            "{label},{},{},{},{},{},{},{},{most}\n",
            p.wall_s / 60.0,
            p.env_steps / 1e6,
            p.horizon_s,
            p.survival,
            p.lost_mean_s,
            p.lost_first_s,
            best_full
        ));
    }
    let series = |f: &dyn Fn(&Point) -> f64| -> Vec<plot::Series> {
        runs.iter()
            .enumerate()
            .map(|(k, (label, evals))| plot::Series {
                name: label.clone(),
                points: evals.iter().map(|p| (p.wall_s / 60.0, f(p))).collect(),
                color: plot::PALETTE[k % plot::PALETTE.len()],
            })
            .collect()
    };
    let chart = |title: &str, y: &str, s: Vec<plot::Series>| plot::Chart {
        title: title.into(),
        x_label: "training wall time, min".into(),
        y_label: y.into(),
        series: s,
    };
    let charts = [
        chart(
            "Survival from the first frame (up to the horizon)",
            "share of episodes",
            series(&|p| p.survival),
        ),
        chart(
            "Tracking lost at (mean)",
            "episode time, s",
            series(&|p| p.lost_mean_s),
        ),
        chart(
            "Horizon evaluated (curriculum)",
            "s",
            series(&|p| p.horizon_s),
        ),
    ];
    plot::line_charts(&a.out, &charts, 3)?;
    let csv_path = a.out.with_extension("csv");
    std::fs::write(&csv_path, csv).with_context(|| format!("write {}", csv_path.display()))?;
    println!("wrote {} and {}", a.out.display(), csv_path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eval_files_are_read_by_column_name_and_bad_cells_are_named() {
        let dir = std::env::temp_dir().join(format!("tracc-compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("eval.csv");
        std::fs::write(
            &p,
            "iteration,env_steps,wall_s,horizon_s,episodes,survival,lost_mean_s,lost_first_s,mean_return,end.tilt,end.anchor_height\n\
             20,81920,35.5,1,32,0.25,0.9,0.8,13.6,2,22\n",
        )
        .unwrap();
        let e = read_evals(&p).unwrap();
        assert_eq!(e.len(), 1);
        assert_eq!(
            (e[0].wall_s, e[0].horizon_s, e[0].survival),
            (35.5, 1.0, 0.25)
        );
        assert_eq!(
            e[0].ended_by,
            vec![("tilt".into(), 2.0), ("anchor_height".into(), 22.0)]
        );
        std::fs::write(
            &p,
            "iteration,env_steps,wall_s,episodes,survival,lost_mean_s,lost_first_s\n1,2,x,4,5,6,7\n",
        )
        .unwrap();
        let err = read_evals(&p).unwrap_err().to_string();
        assert!(err.contains("line 2") && err.contains("`wall_s`"), "{err}");
        std::fs::write(&p, "iteration,env_steps\n").unwrap();
        let err = read_evals(&p).unwrap_err().to_string();
        assert!(err.contains("no `wall_s` column"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
