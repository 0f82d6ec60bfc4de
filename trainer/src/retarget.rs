//! `trainer retarget`: a human motion (GVHMR `.pt`, AMASS-style `.npz`, BVH, or an already
//! retargeted 36-column G1 `.csv`) → a G1 reference placed in a task scene, with a quality
//! report (table, JSON) and two pictures (a strip of frames, per-frame metric curves).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use g1_model::mjcf::{Scene, Task};
use motion::align::{self, Anchor, FloorMode};
use motion::human::{HumanKeypoints, Keypoint, KeypointFrame};
use motion::ik::Config;
use motion::report::Report;
use motion::retarget::{self, Ground, Placement, Retargeted};
use motion::{Reference, csv};
use serde::Deserialize;

/// Arguments of `trainer retarget`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Input motion: GVHMR `hmr4d_results.pt`, AMASS-style `.npz`, `.bvh`, or a 36-column G1
    /// `.csv` (read as it is: no IK).
    pub input: PathBuf,
    /// Task whose scene the motion is placed in: flat, kick-target, football, backflip,
    /// box-jump, handstand or log-walk.
    #[arg(long)]
    pub task: Task,
    /// Output reference: a tracc reference file, or a 36-column G1 CSV if it ends in `.csv`.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Write the quality report as JSON here (and the pictures beside it).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Frame rate of inputs that do not carry one (`.pt`, `.csv`), frames/s.
    #[arg(long, default_value_t = 30.0, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub fps: f64,
    /// Placement: `start` (first frame at the scene's start, facing +x) or
    /// `event:FRAME:BODY` (BODY over the task object at FRAME; BODY one of pelvis, torso,
    /// left_palm, right_palm, left_foot, right_foot).
    #[arg(long)]
    pub align: Option<String>,
    /// Task file (JSON) giving the object's position and the placement:
    /// `{"object_xy_m": [x, y], "align": "event:40:right_foot"}` (both optional).
    #[arg(long)]
    pub task_file: Option<PathBuf>,
    /// BVH units in metres per unit (default: detected).
    #[arg(long, allow_negative_numbers = true, value_parser = g1_model::flags::positive_f64)]
    pub bvh_scale: Option<f64>,
    /// Floor: `drift` (the default, every scene) removes a slow drift of the reconstruction's
    /// floor height (±1 s windows), measured above the scene's surface under each foot, so
    /// people standing on a box or a log stay on it; `constant` keeps one ground offset for the
    /// whole clip.
    #[arg(long)]
    pub floor: Option<Floor>,
    /// Do not write the pictures.
    #[arg(long)]
    pub no_figures: bool,
}

impl Args {
    /// Retarget `input` into `task`'s scene, writing `output` and, if given, the report (and
    /// its pictures beside it); every other option at its command-line default.
    pub fn new(input: PathBuf, task: Task, output: PathBuf, report: Option<PathBuf>) -> Args {
        Args {
            input,
            task,
            output,
            report,
            fps: 30.0,
            align: None,
            task_file: None,
            bvh_scale: None,
            floor: None,
            no_figures: false,
        }
    }
}

/// How the floor height is found.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Floor {
    /// One offset for the whole clip.
    Constant,
    /// Follow a slow drift of the floor height, measured above the scene's surface under each
    /// foot (`motion::retarget::remove_floor_drift_in_scene`).
    Drift,
}

/// Half-width of the floor-drift window, s: longer than a jump's flight (kept), shorter than
/// the time the reconstruction takes to drift noticeably (the real clip: 0.13 m over 10 s).
const DRIFT_WINDOW_S: f64 = 1.0;

/// The task file's placement fields.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskFile {
    /// Anchor of the task object in the floor plane, m (see `motion::align::anchor_xy`).
    object_xy_m: Option<[f64; 2]>,
    /// `start` or `event:FRAME:BODY`.
    align: Option<String>,
}

/// What was read.
enum Input {
    Human(HumanKeypoints),
    Robot(Reference),
}

fn load(args: &Args) -> Result<Input> {
    let path = &args.input;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let name = path.display().to_string();
    Ok(match ext.as_str() {
        "pt" | "pth" => Input::Human(motion::pt::read(path, args.fps)?.to_keypoints(&name)?.0),
        "npz" => Input::Human(motion::npz::read(path)?.to_keypoints(&name)?.0),
        "bvh" => Input::Human(motion::bvh::read(
            path,
            &motion::bvh::BvhOptions {
                scale_to_m: args.bvh_scale,
                ..Default::default()
            },
        )?),
        "csv" => Input::Robot(csv::read(path, args.fps, motion::ContactRule::default())?),
        _ => bail!("{name}: unknown motion format `.{ext}` (expected .pt, .npz, .bvh or .csv)"),
    })
}

/// Write text atomically (temporary file, then rename).
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, bytes)
        .with_context(|| format!("write {}", PathBuf::from(&tmp).display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("write {}", path.display()))
}

/// Run `trainer retarget`; returns the report.
pub fn run(args: &Args) -> Result<Report> {
    let task_file: TaskFile = match &args.task_file {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a task file", p.display()))?
        }
        None => TaskFile::default(),
    };
    let mut scene = Scene::default_for(args.task);
    if let Some(xy) = task_file.object_xy_m {
        scene = align::with_anchor_xy(&scene, xy);
    }
    let anchor = Anchor::parse(
        args.align
            .as_deref()
            .or(task_file.align.as_deref())
            .unwrap_or("start"),
    )?;

    let input = load(args)?;
    // Drift removal relative to the surface under each foot is right in every scene (a foot on
    // the box top has no drift there), so it is the default everywhere.
    let floor = match args.floor.unwrap_or(Floor::Drift) {
        Floor::Drift => FloorMode::Drift {
            window_s: DRIFT_WINDOW_S,
        },
        Floor::Constant => FloorMode::Constant,
    };
    let wall = std::time::Instant::now();
    let (rt, placement, passes) = match input {
        Input::Human(h) => {
            let bar = indicatif::ProgressBar::new(h.frames.len() as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "  retargeting, pass {msg} {bar:40} {pos}/{len} frames {per_sec}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let placed = align::retarget_in_scene(
                &h,
                &scene,
                anchor,
                floor,
                &retarget::Settings::default(),
                |pass, k, _| {
                    bar.set_message(pass.to_string());
                    bar.set_position(k as u64);
                },
            )?;
            bar.finish_and_clear();
            if let FloorMode::Drift { .. } = floor {
                println!(
                    "  floor drift removed: up to {:.1} mm (above the scene's surfaces)",
                    placed.drift_removed_m * 1e3
                );
            }
            let passes = (placed.passes, placed.placement_change);
            (placed.retargeted, placed.placement, Some(passes))
        }
        Input::Robot(reference) => {
            let mut rt = Retargeted {
                human: HumanKeypoints {
                    fps: reference.fps,
                    source: reference.source.clone(),
                    frames: Vec::new(),
                },
                targets_m: Vec::new(),
                achieved_m: Vec::new(),
                lift_m: vec![0.0; reference.frames.len()],
                scales: retarget::ChainScales {
                    legs: 1.0,
                    torso: 1.0,
                    arms: 1.0,
                    human_lengths_m: retarget::robot_chain_lengths(),
                },
                placement: Placement::IDENTITY,
                ground: Ground::new(scene, Placement::IDENTITY),
                reference,
            };
            // An imported G1 motion is placed as it is (no IK to ground it again); its report
            // measures it above the scene's surfaces where it lands.
            let placement = align::placement(&rt, &scene, anchor)?;
            align::apply(&mut rt, &placement);
            (rt, placement, None)
        }
    };
    let retarget_s = wall.elapsed().as_secs_f64();

    let is_csv = args
        .output
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    if is_csv {
        write_atomically(&args.output, csv::to_csv(&rt.reference).as_bytes())?;
    } else {
        rt.reference.save(&args.output)?;
    }
    let report = if rt.targets_m.is_empty() {
        let mut r = Report::of_reference_on(&rt.reference, &rt.ground);
        r.placement = Some(rt.placement);
        r
    } else {
        Report::of_retarget(&rt)
    };
    println!(
        "retargeted {} ({} frames at {} fps) for the `{}` scene in {:.2} s ({:.0} frames/s)",
        args.input.display(),
        rt.reference.frames.len(),
        rt.reference.fps,
        args.task,
        retarget_s,
        rt.reference.frames.len() as f64 / retarget_s.max(1e-9)
    );
    print!("{}", report.table());
    println!(
        "  placement                              yaw {:.3} rad, shift ({:.3}, {:.3}) m; scene anchor at ({:.3}, {:.3}) m",
        placement.yaw_rad,
        placement.translation_m[0],
        placement.translation_m[1],
        align::anchor_xy(&scene)[0],
        align::anchor_xy(&scene)[1]
    );
    if let Some((count, (moved_m, moved_rad))) = passes {
        println!(
            "  placement passes                       {count} (1 flat, then the scene; anchor off by {:.2} mm, {:.2} mrad)",
            moved_m * 1e3,
            moved_rad * 1e3
        );
    }
    println!("  wrote {}", args.output.display());
    let base = args.report.clone().unwrap_or_else(|| args.output.clone());
    if let Some(p) = &args.report {
        let json = serde_json::to_string_pretty(&report).context("serialise the report")?;
        write_atomically(p, json.as_bytes())?;
        println!("  wrote {}", p.display());
    }
    if !args.no_figures {
        let strip = base.with_extension("strip.png");
        let metrics = base.with_extension("metrics.png");
        figure_strip(&rt, &strip)?;
        metric_plots(&report, &metrics)?;
        println!("  wrote {} and {}", strip.display(), metrics.display());
    }
    Ok(report)
}

const HUMAN: [u8; 3] = [31, 119, 180];
const ROBOT: [u8; 3] = [255, 127, 14];
const CONTACT: [u8; 3] = [214, 39, 40];
const SURFACE: [u8; 3] = [127, 127, 127];

/// The raised surfaces under the robot in a side view (x forward, z up): the support height
/// along x at the pelvis's y (a box's top and faces, the log's profile), shifted by `dx`.
/// Nothing is drawn over the bare floor (the view draws the floor line).
fn surface_profile(rt: &Retargeted, centre_xy_m: [f64; 2], dx: f64) -> Vec<plot::Segment> {
    /// Sampling step along x, m: finer than any object edge needs in a 320-pixel panel.
    const STEP_M: f64 = 0.01;
    /// Half-width of the profile around the pelvis, m (the robot's half of a panel).
    const HALF_WIDTH_M: f64 = 0.8;
    let steps = (2.0 * HALF_WIDTH_M / STEP_M).round() as usize;
    let at = |i: usize| {
        let x = centre_xy_m[0] - HALF_WIDTH_M + i as f64 * STEP_M;
        (x, rt.ground.height_m([x, centre_xy_m[1]]))
    };
    let segment = |a: [f64; 2], b: [f64; 2]| plot::Segment {
        a: [a[0] + dx, a[1]],
        b: [b[0] + dx, b[1]],
        color: SURFACE,
        width_px: 2,
    };
    // Runs of one height are drawn as one top; a change of height (a box face) vertically.
    let mut out = Vec::new();
    let (mut run_x, mut run_h) = at(0);
    for i in 1..=steps {
        let (x, h) = at(i);
        if h != run_h || i == steps {
            if run_h > 0.0 {
                out.push(segment([run_x, run_h], [x, run_h]));
            }
            if h != run_h && (h > 0.0 || run_h > 0.0) {
                out.push(segment([x, run_h], [x, h]));
            }
            (run_x, run_h) = (x, h);
        }
    }
    out
}

fn bones(f: &KeypointFrame, dx: f64, color: [u8; 3], width_px: u32) -> Vec<plot::Segment> {
    Keypoint::ALL
        .iter()
        .filter_map(|k| {
            let p = k.parent()?;
            let (a, b) = (f[p.index()], f[k.index()]);
            Some(plot::Segment {
                a: [a[0] + dx, a[2]],
                b: [b[0] + dx, b[2]],
                color,
                width_px,
            })
        })
        .collect()
}

/// A strip of frames seen from the side (x forward, z up): the human (blue, left) beside the
/// G1 (orange, right), planted feet in red, the floor line and, under the G1, the scene's raised
/// surfaces (grey).
pub fn figure_strip(rt: &Retargeted, path: &Path) -> Result<()> {
    let n = rt.reference.frames.len();
    let count = n.min(8);
    let panels: Vec<plot::Panel> = (0..count)
        .map(|i| {
            let k = if count > 1 {
                i * (n - 1) / (count - 1)
            } else {
                0
            };
            let f = &rt.reference.frames[k];
            let c = Config {
                pelvis_in_world_m: f.pelvis_in_world_m,
                pelvis_quat_wxyz: f.pelvis_quat_wxyz,
                q_rad: f.q_rad,
            };
            let robot = retarget::robot_keypoints(&c);
            let centre = f.pelvis_in_world_m[0];
            let mut segments = Vec::new();
            let mut points = Vec::new();
            if let Some(h) = rt.human.frames.get(k) {
                segments.extend(bones(h, -0.55 - h[0][0], HUMAN, 2));
            }
            segments.extend(surface_profile(
                rt,
                [centre, f.pelvis_in_world_m[1]],
                0.45 - centre,
            ));
            segments.extend(bones(&robot, 0.45 - centre, ROBOT, 3));
            for (side, toe) in [(0, Keypoint::LeftToe), (1, Keypoint::RightToe)] {
                if f.foot_contact[side] {
                    let p = robot[toe.index()];
                    points.push(([p[0] + 0.45 - centre, p[2]], CONTACT));
                }
            }
            plot::Panel {
                title: format!("t {:.2} s", k as f64 / rt.reference.fps),
                segments,
                points,
            }
        })
        .collect();
    plot::figure_strip(
        path,
        &panels,
        4,
        plot::View {
            x_range_m: (-1.25, 1.25),
            y_range_m: (-0.1, 2.0),
            ground_y_m: Some(0.0),
            panel_px: (320, 280),
        },
    )
    .with_context(|| format!("draw {}", path.display()))
}

/// Per-frame quality curves.
pub fn metric_plots(r: &Report, path: &Path) -> Result<()> {
    let t = |k: usize| k as f64 / r.fps;
    let series = |name: &str, v: &[f64], color: [u8; 3]| plot::Series {
        name: name.into(),
        points: v.iter().enumerate().map(|(k, y)| (t(k), *y)).collect(),
        color,
    };
    let chart = |title: &str, y: &str, s: Vec<plot::Series>| plot::Chart {
        title: title.into(),
        x_label: "time, s".into(),
        y_label: y.into(),
        series: s,
    };
    let pf = &r.per_frame;
    let contact = |side: usize, offset: f64| -> Vec<f64> {
        pf.contact
            .iter()
            .map(|c| f64::from(u8::from(c[side])) + offset)
            .collect()
    };
    let limit =
        vec![motion::ik::Settings::default().max_joint_speed_rad_s; pf.max_joint_speed_rad_s.len()];
    let mut charts = Vec::new();
    if !pf.ik_error_mm.is_empty() {
        charts.push(chart(
            "IK position error (mean of mapped bodies)",
            "mm",
            vec![series("error", &pf.ik_error_mm, plot::PALETTE[0])],
        ));
    }
    charts.extend([
        chart(
            "Foot penetration below the floor",
            "mm",
            vec![series("depth", &pf.penetration_mm, plot::PALETTE[3])],
        ),
        chart(
            "Foot slide while planted",
            "mm/frame",
            vec![series("slide", &pf.slide_mm, plot::PALETTE[2])],
        ),
        chart(
            "Largest joint speed",
            "rad/s",
            vec![
                series("speed", &pf.max_joint_speed_rad_s, plot::PALETTE[1]),
                series("limit", &limit, plot::PALETTE[7]),
            ],
        ),
        chart(
            "Root jerk",
            "m/s^3",
            vec![series("jerk", &pf.root_jerk_m_s3, plot::PALETTE[4])],
        ),
        chart(
            "Foot contact",
            "planted",
            vec![
                series("left", &contact(0, 0.0), plot::PALETTE[0]),
                series("right", &contact(1, 0.05), plot::PALETTE[1]),
            ],
        ),
    ]);
    plot::line_charts(path, &charts, 2).with_context(|| format!("draw {}", path.display()))
}
