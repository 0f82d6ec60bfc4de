//! `trainer bench-retarget`: retargeting speed on one core, beside a Python peer.
//!
//! tracc's retargeter (two-stage Levenberg–Marquardt IK per frame, see `motion::retarget`) runs
//! on the real GVHMR clip (when `../shared/motion` is present) and the BVH fixture. The peer is
//! `mink` (the differential-IK library GMR is built on) with the `daqp` QP solver over MuJoCo,
//! solving the same per-frame body targets on the same G1 MJCF with joint-range and velocity
//! limits and a posture task, a fixed number of iterations per frame.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use g1_model::mjcf::{RobotOptions, Scene};
use motion::human::HumanKeypoints;
use motion::retarget::{self, BODY_MAP, Retargeted};

/// Arguments of `trainer bench-retarget`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Python interpreter with `mujoco==4.0.1`, `mink` and `daqp` for the peer (`cargo xtask
    /// bench` makes one); without it the peer column says so.
    #[arg(long)]
    python: Option<PathBuf>,
    /// Timed repetitions per clip (the median is reported).
    #[arg(long, default_value_t = 5, value_parser = g1_model::flags::positive_usize)]
    repeats: usize,
    /// Peer IK iterations per frame.
    #[arg(long, default_value_t = 10, value_parser = g1_model::flags::positive_usize)]
    peer_iterations: usize,
}

const PEER: &str = r#"
import json, sys, time
import numpy as np, mujoco, mink
xml, data_path, iters = sys.argv[1], sys.argv[2], int(sys.argv[3])
d = json.load(open(data_path))
model = mujoco.MjModel.from_xml_path(xml)
cfg = mink.Configuration(model)
cfg.update(np.array(d["q0"]))
tasks = [mink.FrameTask(b, "body", position_cost=w, orientation_cost=r, lm_damping=1.0)
         for b, w, r in zip(d["bodies"], d["pos_w"], d["rot_w"])]
posture = mink.PostureTask(model, cost=1e-2)
posture.set_target(np.array(d["q0"]))
limits = [mink.ConfigurationLimit(model),
          mink.VelocityLimit(model, {j: d["max_speed"] for j in d["joints"]})]
pos, quat = np.array(d["pos"]), np.array(d["quat"])
n, dt = pos.shape[0], 1.0 / 30.0
err = 0.0
start = time.perf_counter()
for k in range(n):
    for i, t in enumerate(tasks):
        t.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat[k, i]), pos[k, i]))
    for _ in range(iters):
        v = mink.solve_ik(cfg, tasks + [posture], dt, "daqp", damping=1e-3, limits=limits)
        cfg.integrate_inplace(v, dt)
    for i, b in enumerate(d["bodies"]):
        err += np.linalg.norm(cfg.data.body(b).xpos - pos[k, i])
elapsed = time.perf_counter() - start
print(json.dumps({"frames_per_s": n / elapsed, "mean_err_mm": 1e3 * err / (n * len(tasks))}))
"#;

/// Body-origin targets for the peer, from tracc's targets: point targets off a body origin
/// (the toes) are moved to the origin with tracc's solved orientation; orientations are the
/// solved body orientations (tracc's own targets for pelvis, torso and feet).
fn peer_input(rt: &Retargeted, path: &Path) -> Result<()> {
    let names: Vec<&str> = BODY_MAP.iter().map(|m| m.body).collect();
    let mut pos = Vec::new();
    let mut quat = Vec::new();
    for (k, f) in rt.reference.frames.iter().enumerate() {
        let c = motion::ik::Config {
            pelvis_in_world_m: f.pelvis_in_world_m,
            pelvis_quat_wxyz: f.pelvis_quat_wxyz,
            q_rad: f.q_rad,
        };
        let frames = c.body_frames();
        let mut p = Vec::new();
        let mut q = Vec::new();
        for (m, map) in BODY_MAP.iter().enumerate() {
            let b = g1_model::body_index(map.body).context("body")?;
            let off = g1_model::contract::rotate(&frames[b].quat_wxyz, &map.point_in_body_m);
            let t = rt.targets_m[k][m];
            p.push([t[0] - off[0], t[1] - off[1], t[2] - off[2]]);
            q.push(frames[b].quat_wxyz);
        }
        pos.push(p);
        quat.push(q);
    }
    let f0 = &rt.reference.frames[0];
    let mut q0 = f0.pelvis_in_world_m.to_vec();
    q0.extend(f0.pelvis_quat_wxyz);
    q0.extend(f0.q_rad);
    let rot_w: Vec<f64> = names
        .iter()
        .map(|n| match *n {
            "pelvis" | "left_ankle_roll_link" | "right_ankle_roll_link" => 0.5,
            _ => 0.0,
        })
        .collect();
    let json = serde_json::json!({
        "bodies": names,
        "pos_w": BODY_MAP.iter().map(|m| m.weight_stage2).collect::<Vec<_>>(),
        "rot_w": rot_w,
        "q0": q0,
        "joints": g1_model::JOINTS.iter().map(|j| j.name).collect::<Vec<_>>(),
        "max_speed": motion::ik::Settings::default().max_joint_speed_rad_s,
        "pos": pos,
        "quat": quat,
    });
    std::fs::write(path, json.to_string()).with_context(|| format!("write {}", path.display()))
}

fn peer(python: &Path, xml: &Path, data: &Path, iterations: usize) -> Result<(f64, f64)> {
    let text = crate::bench::run_python(
        python,
        PEER,
        &[
            xml.display().to_string(),
            data.display().to_string(),
            iterations.to_string(),
        ],
    )?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("peer output: {text}"))?;
    Ok((
        v["frames_per_s"].as_f64().context("frames_per_s")?,
        v["mean_err_mm"].as_f64().context("mean_err_mm")?,
    ))
}

/// The clips: the real GVHMR `.pt` when present, and the BVH fixture.
fn clips() -> Result<Vec<(String, HumanKeypoints)>> {
    let mut out = Vec::new();
    let pt =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/motion/tennis_hmr4d_results.pt");
    if pt.is_file() {
        let name = pt.display().to_string();
        out.push((
            "GVHMR .pt (real clip)".into(),
            motion::pt::read(&pt, 30.0)?.to_keypoints(&name)?.0,
        ));
    } else {
        println!("note: {} is absent; the real clip is skipped", pt.display());
    }
    match motion::bvh::fixture_path() {
        Some(p) => out.push((
            "BVH fixture (mocapbank)".into(),
            motion::bvh::read(&p, &motion::bvh::BvhOptions::default())?,
        )),
        None => println!("note: the bvh_anim fixture was not found; it is skipped"),
    }
    if out.is_empty() {
        bail!("no clip to benchmark");
    }
    Ok(out)
}

/// Run the benchmark and print the table.
pub fn run(args: &Args) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("tracc-bench-retarget-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let xml = dir.join("g1.xml");
    std::fs::write(&xml, Scene::Flat.to_mjcf(&RobotOptions::default()))?;
    println!(
        "retargeting speed, one thread ({} repeats, median); peer: mink + daqp, {} iterations/frame",
        args.repeats, args.peer_iterations
    );
    println!(
        "{:<26} {:>7} {:>13} {:>10} {:>11} {:>15} {:>13} {:>12}",
        "clip",
        "frames",
        "tracc fr/s",
        "µs/frame",
        "×realtime",
        "tracc err mm",
        "peer fr/s",
        "peer err mm"
    );
    for (label, clip) in clips()? {
        let mut times = Vec::new();
        let mut last = None;
        for _ in 0..args.repeats.max(1) {
            let t = Instant::now();
            let rt = retarget::retarget(&clip, None, &retarget::Settings::default(), |_, _| {})?;
            times.push(t.elapsed().as_secs_f64());
            last = Some(rt);
        }
        let rt = last.context("no run")?;
        times.sort_by(f64::total_cmp);
        let t = times[times.len() / 2];
        let n = clip.frames.len() as f64;
        let report = motion::report::Report::of_retarget(&rt);
        let ours_err = report.ik_position_error_mm.map_or(f64::NAN, |s| s.mean);
        let peer_cols = match &args.python {
            Some(python) => {
                let data = dir.join("targets.json");
                peer_input(&rt, &data)?;
                match peer(python, &xml, &data, args.peer_iterations) {
                    Ok((fps, err)) => (format!("{fps:.0}"), format!("{err:.1}")),
                    Err(e) => {
                        println!("note: peer failed: {e:#}");
                        ("failed".into(), "-".into())
                    }
                }
            }
            None => ("no python".into(), "-".into()),
        };
        println!(
            "{:<26} {:>7} {:>13.0} {:>10.0} {:>11.0} {:>15.1} {:>13} {:>12}",
            label,
            clip.frames.len(),
            n / t,
            t / n * 1e6,
            n / t / clip.fps,
            ours_err,
            peer_cols.0,
            peer_cols.1
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
