//! The HTML player: one self-contained HTML file (no server, no network, opens from `file://`)
//! that plays rollouts in 3-D with three.js.
//!
//! [`to_html`] takes one or more [`Rollout`]s ("takes", e.g. a sweep over τ, chosen in a
//! drop-down) and writes, into one page:
//!
//! - three.js [`THREE_VERSION`] (from the npm registry, verified and extracted by
//!   `cargo xtask setup`; `build.rs` finds it), as a base64 `data:` URL in an import map, with
//!   its MIT licence in a comment;
//! - the player's script, style and markup (`render/assets/`);
//! - the takes as JSON in a `<script type="application/json">` block, `<` written `\u003c` so
//!   no title can close the block.
//!
//! Per take, MuJoCo's kinematics of the scene's model gives every drawn geom's world pose per
//! frame: the G1's colliders (bodies under the pelvis, geom group 3) and the scene's moving
//! objects (the ball) at each frame's `qpos`, the G1 again at the frame's `reference_qpos` (the
//! ghost; objects stay where they are), and the static world geoms (floor, box, markers) once.
//! Poses are little-endian `f32`, base64, each `pos_in_world_m` xyz then `quat_wxyz`
//! (MuJoCo's order; the script reorders for three.js, whose quaternions are xyzw).
//!
//! The page exposes `window.traccPlayer = { ready, error, frame, playing, frames, take,
//! play(), pause(), seek(frame), setTake(index) }` for tests; `#autoplay` in the URL starts
//! playing.

use std::path::Path;

use base64::Engine as _;
use serde::Serialize;

use crate::rollout::ROBOT_NQ;
use crate::{Error, Result, Rollout};

/// The three.js version inlined (`cargo xtask setup` installs `three@` this).
pub const THREE_VERSION: &str = "0.170.0";

/// three.js's self-contained ES module build, from `.deps/three-0.170.0/` (see `build.rs`).
const THREE_JS: &str = include_str!(env!("TRACC_THREE_JS"));
/// three.js's MIT licence, shipped in the page.
const THREE_LICENSE: &str = include_str!(env!("TRACC_THREE_LICENSE"));
const TEMPLATE_HTML: &str = include_str!("../assets/player.html");
const PLAYER_JS: &str = include_str!("../assets/player.js");
const PLAYER_CSS: &str = include_str!("../assets/player.css");

/// The data's format tag (`format` in the JSON).
pub const DATA_FORMAT: &str = "tracc-player/1";
/// `f32`s per pose in the encoded arrays: `pos_in_world_m` xyz, then `quat_wxyz`.
pub const POSE_F32S: usize = 7;

/// The robot's colours (its colliders have MuJoCo's default grey): torso and pelvis, left
/// limbs, right limbs. sRGB.
const ROBOT_BODY_RGBA: [f32; 4] = [0.80, 0.83, 0.87, 1.0];
const ROBOT_LEFT_RGBA: [f32; 4] = [0.36, 0.62, 0.88, 1.0];
const ROBOT_RIGHT_RGBA: [f32; 4] = [0.94, 0.58, 0.36, 1.0];

/// The whole page's data.
#[derive(Debug, Serialize)]
struct PlayerData<'a> {
    format: &'static str,
    title: &'a str,
    takes: Vec<TakeData>,
}

/// What a geom is to the player.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
enum Role {
    /// A G1 collider (under the pelvis): posed per frame, and drawn again as the ghost.
    Robot,
    /// A scene object that moves (a free body): posed per frame.
    Object,
    /// Fixed to the world: posed once.
    World,
}

/// One drawn geom's static description.
#[derive(Debug, Serialize)]
struct GeomData {
    name: String,
    /// `plane`, `sphere`, `capsule`, `ellipsoid`, `cylinder` or `box`.
    kind: &'static str,
    /// MuJoCo's size parameters, m.
    size: [f64; 3],
    /// sRGB colour and opacity.
    rgba: [f32; 4],
    role: Role,
    /// World pose of a [`Role::World`] geom (none for moving ones).
    #[serde(skip_serializing_if = "Option::is_none")]
    pos_in_world_m: Option<[f64; 3]>,
    /// Orientation of a [`Role::World`] geom, MuJoCo's wxyz.
    #[serde(skip_serializing_if = "Option::is_none")]
    quat_wxyz: Option<[f64; 4]>,
}

/// One take.
#[derive(Debug, Serialize)]
struct TakeData {
    title: String,
    source: String,
    task: String,
    dt_s: f64,
    tau_s: Option<f64>,
    frames: usize,
    t_s: Vec<f64>,
    term_names: Vec<String>,
    /// frames × terms values, f32 LE, base64.
    terms_f32_b64: String,
    geoms: Vec<GeomData>,
    /// Indices into `geoms` of the geoms posed per frame (robot, then objects), in the order
    /// of `poses_f32_b64`.
    moving: Vec<usize>,
    /// Indices into `geoms` of the robot's geoms, in the order of `ghost_poses_f32_b64`.
    robot: Vec<usize>,
    /// frames × `moving` × [`POSE_F32S`] (pos_in_world_m xyz, quat_wxyz), f32 LE, base64.
    poses_f32_b64: String,
    /// frames × `robot` × [`POSE_F32S`] at the reference pose (zeros where there is none).
    ghost_poses_f32_b64: String,
    /// Whether frame k has a reference pose (the ghost is drawn).
    reference_present: Vec<bool>,
    /// frames × 3: the pelvis origin in the world, m (the camera follows it).
    pelvis_pos_in_world_m_f32_b64: String,
}

/// The player's name for a MuJoCo geom type; `None` for types it does not draw (meshes,
/// height fields, SDFs: the task scenes have none).
fn kind_name(kind: i32) -> Option<&'static str> {
    let kind = u32::try_from(kind).ok()?;
    Some(match kind {
        mujoco::sys::mjGEOM_PLANE => "plane",
        mujoco::sys::mjGEOM_SPHERE => "sphere",
        mujoco::sys::mjGEOM_CAPSULE => "capsule",
        mujoco::sys::mjGEOM_ELLIPSOID => "ellipsoid",
        mujoco::sys::mjGEOM_CYLINDER => "cylinder",
        mujoco::sys::mjGEOM_BOX => "box",
        _ => return None,
    })
}

/// A robot collider's colour: by side, from its name.
fn robot_rgba(name: &str) -> [f32; 4] {
    if name.starts_with("left_") {
        ROBOT_LEFT_RGBA
    } else if name.starts_with("right_") {
        ROBOT_RIGHT_RGBA
    } else {
        ROBOT_BODY_RGBA
    }
}

/// Unit quaternion, **wxyz** with w ≥ 0, of a row-major rotation matrix (as MuJoCo's
/// `xmat`; `motion::rotation::quat_from_matrix`, Shepperd's method).
pub fn quat_wxyz_of_rot(rot: &[f64; 9]) -> [f64; 4] {
    motion::rotation::quat_from_matrix(&[
        [rot[0], rot[1], rot[2]],
        [rot[3], rot[4], rot[5]],
        [rot[6], rot[7], rot[8]],
    ])
}

/// Append geom `geom`'s world pose in `data` (after kinematics) as [`POSE_F32S`] f32s.
fn push_pose(out: &mut Vec<f32>, data: &mujoco::Data, geom: usize) -> Result<()> {
    let pos_in_world_m = data.geom_pos_in_world(geom)?;
    let quat_wxyz = quat_wxyz_of_rot(&data.geom_rot_in_world(geom)?);
    out.extend(pos_in_world_m.iter().chain(&quat_wxyz).map(|&v| v as f32));
    Ok(())
}

fn f32_base64(values: &[f32]) -> String {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// One take's data: check the rollout against its model, then the poses of every frame.
fn take_data(rollout: &Rollout) -> Result<TakeData> {
    let model = rollout.model()?;
    rollout.check(&model)?;
    let bad = |message: String| Error::Rollout {
        title: rollout.title.clone(),
        message,
    };
    if model.nq() < ROBOT_NQ {
        return Err(bad(format!(
            "the scene's model has {} qpos entries, fewer than the G1's {ROBOT_NQ}",
            model.nq()
        )));
    }
    let pelvis = model.body_id(g1_model::ROOT_BODY)?;
    let robot_geom = crate::rollout::robot_geoms(&model)?;
    let mut data = mujoco::Data::new(&model)?;
    let (types, groups, bodies, rgbas) = (
        model.geom_types(),
        model.geom_groups(),
        model.geom_body_ids(),
        model.geom_rgba(),
    );
    // Bodies welded to the world and not mocap never move.
    let (welds, mocaps) = (model.body_weld_ids(), model.body_mocap_ids());
    let body_static = |b: usize| welds.get(b) == Some(&0) && mocaps.get(b).is_none_or(|&m| m < 0);

    // Which geoms are drawn, and how.
    let mut geoms = Vec::new();
    let mut geom_ids = Vec::new();
    for g in 0..model.ngeom() {
        let (Some(kind), Some(&group), Some(body), Some(rgba)) = (
            types.get(g).copied().and_then(kind_name),
            groups.get(g),
            bodies.get(g).and_then(|&b| usize::try_from(b).ok()),
            rgbas.get(4 * g..4 * g + 4),
        ) else {
            continue;
        };
        let rgba = [rgba[0], rgba[1], rgba[2], rgba[3]];
        // MuJoCo's groups 0–2 are shown by default; 3 holds the G1's colliders. Higher groups
        // are not drawn.
        if group > 3 {
            continue;
        }
        let name = model
            .name(mujoco::ObjType::Geom, g)
            .unwrap_or_else(|| format!("geom {g}"));
        let role = if robot_geom.get(g).copied().unwrap_or(false) {
            Role::Robot
        } else if body_static(body) {
            Role::World
        } else {
            Role::Object
        };
        // The G1's colliders carry MuJoCo's default grey: give them the player's colours.
        let rgba = if role == Role::Robot && rgba == [0.5, 0.5, 0.5, 1.0] {
            robot_rgba(&name)
        } else {
            rgba
        };
        geoms.push(GeomData {
            name,
            kind,
            size: model.geom_size(g)?,
            rgba,
            role,
            pos_in_world_m: None,
            quat_wxyz: None,
        });
        geom_ids.push(g);
    }
    let robot: Vec<usize> = (0..geoms.len())
        .filter(|&i| geoms[i].role == Role::Robot)
        .collect();
    let objects = (0..geoms.len()).filter(|&i| geoms[i].role == Role::Object);
    let moving: Vec<usize> = robot.iter().copied().chain(objects).collect();
    if robot.is_empty() {
        return Err(bad("the scene's model has no G1 geoms to draw".into()));
    }

    let n = rollout.frames.len();
    let mut poses = Vec::with_capacity(n * moving.len() * POSE_F32S);
    let mut ghost_poses = Vec::with_capacity(n * robot.len() * POSE_F32S);
    let mut reference_present = Vec::with_capacity(n);
    let mut pelvis_pos = Vec::with_capacity(3 * n);
    let mut terms = Vec::with_capacity(n * rollout.term_names.len());
    for (k, frame) in rollout.frames.iter().enumerate() {
        data.qpos_mut().copy_from_slice(&frame.qpos);
        data.kinematics()?;
        if k == 0 {
            for (geom, &g) in geoms.iter_mut().zip(&geom_ids) {
                if geom.role == Role::World {
                    geom.pos_in_world_m = Some(data.geom_pos_in_world(g)?);
                    geom.quat_wxyz = Some(quat_wxyz_of_rot(&data.geom_rot_in_world(g)?));
                }
            }
        }
        for &i in &moving {
            push_pose(&mut poses, &data, geom_ids[i])?;
        }
        pelvis_pos.extend(data.body_pos_in_world(pelvis)?.map(|v| v as f32));
        terms.extend(frame.terms.iter().map(|&v| v as f32));
        match &frame.reference_qpos {
            Some(reference) => {
                data.qpos_mut()[..ROBOT_NQ].copy_from_slice(reference);
                data.kinematics()?;
                for &i in &robot {
                    push_pose(&mut ghost_poses, &data, geom_ids[i])?;
                }
                reference_present.push(true);
            }
            None => {
                ghost_poses.extend(std::iter::repeat_n(0.0, robot.len() * POSE_F32S));
                reference_present.push(false);
            }
        }
    }

    Ok(TakeData {
        title: rollout.title.clone(),
        source: rollout.source.clone(),
        task: rollout.scene.task().name().to_string(),
        dt_s: rollout.dt_s,
        tau_s: rollout.tau_s,
        frames: n,
        t_s: rollout.frames.iter().map(|f| f.t_s).collect(),
        term_names: rollout.term_names.clone(),
        terms_f32_b64: f32_base64(&terms),
        geoms,
        moving,
        robot,
        poses_f32_b64: f32_base64(&poses),
        ghost_poses_f32_b64: f32_base64(&ghost_poses),
        reference_present,
        pelvis_pos_in_world_m_f32_b64: f32_base64(&pelvis_pos),
    })
}

/// Text for HTML element content and attribute values.
pub fn html_escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

/// Whether `text` holds `</script` (any case), which would end an inline script early.
fn closes_script(text: &str) -> bool {
    text.to_ascii_lowercase().contains("</script")
}

/// Fill `{{NAME}}` markers in one pass (inserted text is never scanned again).
fn fill_template(template: &str, values: &[(&str, &str)]) -> Result<String> {
    let mut out =
        String::with_capacity(template.len() + values.iter().map(|v| v.1.len()).sum::<usize>());
    let mut rest = template;
    while let Some(start) = rest.find("{{") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after
            .find("}}")
            .ok_or_else(|| Error::Player("unclosed `{{` in the page template".into()))?;
        let name = &after[..end];
        let value = values.iter().find(|(n, _)| *n == name).ok_or_else(|| {
            Error::Player(format!("the page template's `{{{{{name}}}}}` has no value"))
        })?;
        out.push_str(value.1);
        rest = &after[end + 2..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The self-contained HTML page that plays `takes` (at least one), titled `title`. Each take
/// is checked ([`Rollout::check`]) first: the error names the take and what is wrong.
pub fn to_html(takes: &[Rollout], title: &str) -> Result<String> {
    if takes.is_empty() {
        return Err(Error::Player("no rollouts to play".into()));
    }
    let data = PlayerData {
        format: DATA_FORMAT,
        title,
        takes: takes.iter().map(take_data).collect::<Result<_>>()?,
    };
    let json = serde_json::to_string(&data)
        .map_err(|e| Error::Player(format!("the data does not serialise: {e}")))?;
    // `<` only occurs inside JSON strings, where `\u003c` means the same: no `</script>` or
    // `<!--` can then appear in the block.
    let json = json.replace('<', "\\u003c");
    let import_map = format!(
        "{{\"imports\":{{\"three\":\"data:text/javascript;base64,{}\"}}}}",
        base64::engine::general_purpose::STANDARD.encode(THREE_JS)
    );
    if closes_script(PLAYER_JS) {
        return Err(Error::Player(
            "the player script holds `</script` and would end its block early".into(),
        ));
    }
    if PLAYER_CSS.to_ascii_lowercase().contains("</style") {
        return Err(Error::Player("the player style holds `</style`".into()));
    }
    // An HTML comment ends at `--`.
    let license = THREE_LICENSE.trim().replace("--", "- -");
    let title_html = html_escape(title);
    fill_template(
        TEMPLATE_HTML,
        &[
            ("TITLE", &title_html),
            ("CSS", PLAYER_CSS.trim_end()),
            ("THREE_VERSION", THREE_VERSION),
            ("THREE_LICENSE", &license),
            ("IMPORT_MAP", &import_map),
            ("DATA", &json),
            ("PLAYER_JS", PLAYER_JS.trim_end()),
        ],
    )
}

/// Write [`to_html`]'s page to `path`: into a temporary file in the same folder, then renamed
/// over `path`, so a failed write never leaves half a page.
pub fn write_html(path: &Path, takes: &[Rollout], title: &str) -> Result<()> {
    let html = to_html(takes, title)?;
    crate::frames::write_atomically(path, html.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Frame;
    use g1_model::mjcf::{Scene, Task};

    /// A short rollout of the football scene (the G1 plus a free ball): the stand keyframe,
    /// the pelvis and two joints moving, the ball rolling, a reference on all but the last
    /// frame, two terms.
    fn football() -> Rollout {
        let scene = Scene::default_for(Task::Football);
        let rollout = Rollout {
            title: "test take".into(),
            source: "unit test".into(),
            scene,
            dt_s: 0.02,
            tau_s: Some(0.04),
            term_names: vec!["track".into(), "alive".into()],
            frames: Vec::new(),
        };
        let model = rollout.model().expect("model");
        let rest = mujoco::Data::new(&model).expect("data").qpos().to_vec();
        let frames = (0..5)
            .map(|k| {
                let s = k as f64;
                let mut qpos = rest.clone();
                qpos[0] += 0.05 * s;
                qpos[2] = 0.78;
                qpos[7] = -0.3 + 0.1 * s; // left hip pitch
                qpos[7 + 3] = 0.2 * s; // left knee
                qpos[ROBOT_NQ] += 0.1 * s; // ball x
                let mut reference = [0.0; ROBOT_NQ];
                reference.copy_from_slice(&qpos[..ROBOT_NQ]);
                reference[7 + 15] = 0.5; // left shoulder pitch
                Frame {
                    t_s: 0.02 * s,
                    qpos,
                    reference_qpos: (k < 4).then_some(reference),
                    terms: vec![0.5 - 0.1 * s, 1.0],
                }
            })
            .collect();
        Rollout { frames, ..rollout }
    }

    fn data_json(html: &str) -> serde_json::Value {
        let open = "<script type=\"application/json\" id=\"tracc-data\">";
        let start = html.find(open).expect("data block") + open.len();
        let end = start + html[start..].find("</script>").expect("data block end");
        serde_json::from_str(&html[start..end]).expect("data JSON")
    }

    fn f32s(v: &serde_json::Value) -> Vec<f32> {
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(v.as_str().expect("base64 string"))
            .expect("base64");
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }

    #[test]
    fn player_html_holds_every_frame_and_geom() {
        let take = football();
        let html = to_html(&[take.clone(), take.every(2)], "two <takes>").expect("html");
        let data = data_json(&html);
        assert_eq!(data["format"], DATA_FORMAT);
        assert_eq!(data["title"], "two <takes>");
        let takes = data["takes"].as_array().expect("takes");
        assert_eq!(takes.len(), 2);
        let model = take.model().expect("model");
        let t0 = &takes[0];
        assert_eq!(t0["frames"], 5);
        assert_eq!(takes[1]["frames"], 3);
        assert_eq!(t0["t_s"].as_array().expect("t_s").len(), 5);
        let geoms = t0["geoms"].as_array().expect("geoms");
        // Every geom of the scene is drawn: the floor, the ball, the goal, the G1's colliders.
        assert_eq!(geoms.len(), model.ngeom());
        let robot = t0["robot"].as_array().expect("robot").len();
        let moving = t0["moving"].as_array().expect("moving").len();
        let colliders = model.geom_groups().iter().filter(|&&g| g == 3).count();
        assert_eq!(robot, colliders, "every G1 collider (group 3)");
        assert!(robot >= 20, "{robot} robot geoms");
        assert_eq!(moving, robot + 1, "the robot and the ball move");
        assert_eq!(f32s(&t0["poses_f32_b64"]).len(), 5 * moving * POSE_F32S);
        assert_eq!(
            f32s(&t0["ghost_poses_f32_b64"]).len(),
            5 * robot * POSE_F32S
        );
        assert_eq!(f32s(&t0["pelvis_pos_in_world_m_f32_b64"]).len(), 5 * 3);
        assert_eq!(
            f32s(&t0["terms_f32_b64"]),
            take.frames
                .iter()
                .flat_map(|f| f.terms.iter().map(|&v| v as f32))
                .collect::<Vec<_>>()
        );
        assert_eq!(
            t0["reference_present"],
            serde_json::json!([true, true, true, true, false])
        );
        let kinds: Vec<&str> = geoms
            .iter()
            .map(|g| g["kind"].as_str().expect("kind"))
            .collect();
        for kind in ["plane", "sphere", "capsule", "box"] {
            assert!(kinds.contains(&kind), "no {kind} in {kinds:?}");
        }
        let goal = geoms
            .iter()
            .find(|g| g["name"] == "goal_region")
            .expect("goal region");
        assert_eq!(goal["role"], "world");
        assert!(
            (goal["rgba"][3].as_f64().expect("alpha") - 0.2).abs() < 1e-6,
            "markers keep their alpha"
        );
        assert!(goal["pos_in_world_m"].is_array());
        let ball = geoms.iter().find(|g| g["name"] == "ball").expect("ball");
        assert_eq!(ball["role"], "object");
        let robot_geom = geoms
            .iter()
            .find(|g| g["name"] == "left_shin_collision")
            .expect("left shin");
        assert_eq!(robot_geom["role"], "robot");
        assert_ne!(robot_geom["rgba"], serde_json::json!([0.5, 0.5, 0.5, 1.0]));
        // three.js and the licence are inline.
        assert!(html.contains("\"three\":\"data:text/javascript;base64,"));
        assert!(html.contains("Copyright © 2010-2024 three.js authors"));
        assert!(html.contains("<title>two &lt;takes&gt;</title>"));
    }

    #[test]
    fn player_poses_decode_to_mujoco_bit_for_bit() {
        let take = football();
        let html = to_html(std::slice::from_ref(&take), "t").expect("html");
        let data = data_json(&html);
        let t0 = &data["takes"][0];
        let model = take.model().expect("model");
        let mut mj = mujoco::Data::new(&model).expect("data");
        let k = 3;
        let names: Vec<String> = t0["geoms"]
            .as_array()
            .expect("geoms")
            .iter()
            .map(|g| g["name"].as_str().expect("name").to_string())
            .collect();
        let check = |poses: &[f32], order: &serde_json::Value, mj: &mujoco::Data| {
            let order = order.as_array().expect("order");
            for (j, i) in order.iter().enumerate() {
                let name = &names[i.as_u64().expect("index") as usize];
                let g = model.geom_id(name).expect("geom id");
                let o = (k * order.len() + j) * POSE_F32S;
                let pos = mj.geom_pos_in_world(g).expect("pos").map(|v| v as f32);
                let rot = mj.geom_rot_in_world(g).expect("rot");
                let quat = quat_wxyz_of_rot(&rot).map(|v| v as f32);
                assert_eq!(
                    poses[o..o + 3]
                        .iter()
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>(),
                    pos.map(f32::to_bits).to_vec(),
                    "{name} position"
                );
                assert_eq!(
                    poses[o + 3..o + 7]
                        .iter()
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>(),
                    quat.map(f32::to_bits).to_vec(),
                    "{name} quaternion"
                );
                // And the quaternion is the rotation MuJoCo has.
                let q: Vec<f64> = poses[o + 3..o + 7].iter().map(|&v| f64::from(v)).collect();
                let m = motion::rotation::matrix_from_quat([q[0], q[1], q[2], q[3]]);
                let from_q: Vec<f64> = m.iter().flatten().copied().collect();
                for (a, b) in from_q.iter().zip(&rot) {
                    assert!((a - b).abs() < 1e-6, "{name}: {from_q:?} vs {rot:?}");
                }
            }
        };
        mj.qpos_mut().copy_from_slice(&take.frames[k].qpos);
        mj.kinematics().expect("kinematics");
        check(&f32s(&t0["poses_f32_b64"]), &t0["moving"], &mj);
        let reference = take.frames[k].reference_qpos.expect("reference");
        mj.qpos_mut()[..ROBOT_NQ].copy_from_slice(&reference);
        mj.kinematics().expect("kinematics");
        check(&f32s(&t0["ghost_poses_f32_b64"]), &t0["robot"], &mj);
        // The ghost differs from the robot where the reference does (the left arm).
        assert_ne!(t0["poses_f32_b64"], t0["ghost_poses_f32_b64"]);
        // The pelvis the camera follows.
        let pelvis = f32s(&t0["pelvis_pos_in_world_m_f32_b64"]);
        let qpos = &take.frames[k].qpos;
        assert_eq!(
            pelvis[3 * k..3 * k + 3],
            [qpos[0] as f32, qpos[1] as f32, qpos[2] as f32]
        );
    }

    #[test]
    fn player_payloads_cannot_close_their_script() {
        let mut take = football();
        take.title = "</script><script>alert(1)</script>".into();
        take.source = "<!-- </SCRIPT".into();
        take.term_names = vec!["</script>".into(), "b".into()];
        let html = to_html(&[take], "</script>").expect("html");
        // Each inline script block ends at the first `</script`: exactly the three blocks'
        // closing tags are there, one per `<script` opening.
        let lower = html.to_ascii_lowercase();
        assert_eq!(
            lower.matches("</script").count(),
            3,
            "import map, data, player"
        );
        assert_eq!(lower.matches("<script").count(), 3);
        assert!(!closes_script(PLAYER_JS));
        let data = data_json(&html);
        assert_eq!(
            data["takes"][0]["title"],
            "</script><script>alert(1)</script>"
        );
        assert_eq!(data["takes"][0]["term_names"][0], "</script>");
    }

    #[test]
    fn player_refuses_a_rollout_that_fails_its_check() {
        let mut take = football();
        take.frames[2].qpos.pop();
        let err = to_html(&[take.clone()], "t").expect_err("short qpos");
        let model = take.model().expect("model");
        let expected = take.check(&model).expect_err("check").to_string();
        assert_eq!(err.to_string(), expected);
        assert!(expected.contains("frame 2: qpos has"), "{expected}");
        assert!(to_html(&[], "t").is_err());
    }

    #[test]
    fn player_output_is_deterministic() {
        let take = football();
        let a = to_html(&[take.clone(), take.every(2)], "same").expect("a");
        let b = to_html(&[take.clone(), take.every(2)], "same").expect("b");
        assert!(a == b, "same input, different pages");
    }

    #[test]
    fn player_writes_the_file_whole() {
        let dir = std::env::temp_dir().join(format!("tracc-player-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("player.html");
        write_html(&path, &[football()], "file").expect("write");
        let html = std::fs::read_to_string(&path).expect("read");
        assert_eq!(html, to_html(&[football()], "file").expect("html"));
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .expect("list")
            .flatten()
            .filter(|e| e.file_name() != "player.html")
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        // A failed write names the file and leaves nothing.
        let missing = dir.join("no such folder").join("player.html");
        let err = write_html(&missing, &[football()], "file").expect_err("missing folder");
        assert!(err.to_string().contains("no such folder"), "{err}");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn player_quaternion_of_rotation_matrix() {
        // 180° about x (trace < 0 branch) and a small rotation about z.
        let q = quat_wxyz_of_rot(&[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]);
        assert_eq!(q, [0.0, 1.0, 0.0, 0.0]);
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let q = quat_wxyz_of_rot(&[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]);
        assert!((q[0] - 0.15f64.cos()).abs() < 1e-12 && (q[3] - 0.15f64.sin()).abs() < 1e-12);
    }
}
