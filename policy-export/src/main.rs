//! `policy-export CHECKPOINT -o policy.onnx` writes an ONNX policy from a checkpoint;
//! `policy-export --check FILE` runs the runtime's load-time check on a policy file.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use policy_export::{Checkpoint, OnnxPolicy, SessionOptions};

#[derive(Parser)]
#[command(
    name = "policy-export",
    about = "Export a tracc checkpoint to ONNX, or check a policy file"
)]
struct Cli {
    /// Checkpoint to export (safetensors, from `trainer`).
    checkpoint: Option<PathBuf>,
    /// Output ONNX file.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Check a policy file the way the runtime does at start-up, and print its metadata.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["checkpoint", "output"])]
    check: Option<PathBuf>,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    if let Some(file) = cli.check {
        let p = OnnxPolicy::load(&file, SessionOptions::default())?;
        let m = p.metadata();
        println!("{}: OK", file.display());
        println!(
            "  task {}, layout v{}, obs {} → action {}",
            m.task, m.layout_version, m.obs_dim, m.action_dim
        );
        println!(
            "  joints {} (motor order, first {}, last {})",
            m.joint_names.len(),
            m.joint_names[0],
            m.joint_names[m.joint_names.len() - 1]
        );
        println!("  control dt {} s", m.control_dt_s);
        match m.ponr_window_s {
            Some((a, b)) => println!("  PoNR window [{a}, {b}] s"),
            None => println!("  PoNR window: not set"),
        }
        match m.tau_star_s {
            Some(t) => println!("  τ* {t} s"),
            None => println!("  τ*: not measured yet"),
        }
        return Ok(());
    }
    let (Some(ckpt), Some(out)) = (cli.checkpoint, cli.output) else {
        bail!("usage: policy-export CHECKPOINT -o policy.onnx   |   policy-export --check FILE");
    };
    let c = Checkpoint::load(&ckpt)?;
    policy_export::onnx::export_to_file(&c, &out)
        .with_context(|| format!("export {}", ckpt.display()))?;
    // The same check the runtime runs, so a file that leaves here also loads there.
    OnnxPolicy::load(&out, SessionOptions::default())?;
    println!(
        "wrote {} ({} task, obs {})",
        out.display(),
        c.config.task,
        c.config.obs_dim()
    );
    Ok(())
}
