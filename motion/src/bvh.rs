//! BVH motion-capture files to human keypoints.
//!
//! The file is parsed by `bvh_anim`; forward kinematics is done here, honouring each joint's
//! channel list: any of the X/Y/Z position channels (added to the joint's offset) and X/Y/Z
//! rotation channels in degrees, composed intrinsically in the listed order (`Zrotation
//! Xrotation Yrotation` gives R = R_z · R_x · R_y). End sites are placed too.
//!
//! Joints are mapped to [`Keypoint`]s by name, case-insensitively, with the common aliases of
//! mocap rigs (CMU, Mixamo, MotionBuilder, SMPL-style: see [`keypoint_joints`]); a missing
//! landmark is an error naming it and listing the joints found. Positions are then turned from
//! the file's Y-up world into tracc's Z-up one ([`crate::smpl::y_up_to_z_up`]: a skeleton
//! facing +Z with its left at +X ends facing −Y with its left at +X), scaled to metres and
//! re-grounded from the feet ([`crate::human::reground`]).

use std::path::{Path, PathBuf};

use crate::human::{HumanKeypoints, Keypoint, KeypointFrame, NUM_KEYPOINTS, reground};
use crate::smpl::{Mat3, mat_mul, mat_vec, y_up_to_z_up};
use crate::{MotionError, format_error};

/// `Frame Time` is written with a few decimals (0.033333 for 30 fps): a rate within 0.01 % of
/// a whole number is that whole number.
fn snap_fps(fps: f64) -> f64 {
    let r = fps.round();
    if r > 0.0 && ((fps - r) / r).abs() < 1e-4 {
        r
    } else {
        fps
    }
}

/// How to interpret a BVH file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BvhOptions {
    /// Metres per file unit; `None`: detect from the rest skeleton (hip-to-ankle length over
    /// 300 units: millimetres, over 3 units: centimetres, else metres).
    pub scale_to_m: Option<f64>,
    /// Whether the file's world is Y-up (the BVH convention) rather than Z-up.
    pub y_up: bool,
}

impl Default for BvhOptions {
    fn default() -> Self {
        BvhOptions {
            scale_to_m: None,
            y_up: true,
        }
    }
}

/// Environment variable naming the BVH test fixture ([`fixture_path`]).
pub const FIXTURE_ENV: &str = "TRACC_BVH_FIXTURE";

/// The BVH clip bundled with the `bvh_anim` 0.4.0 crate (`data/test_mocapbank.bvh`: 19 joints,
/// 455 frames, `Frame Time` 0.033333 s, centimetres, `Zrotation Xrotation Yrotation`, Y-up,
/// facing +Z, the subject's left at +X), used as a test fixture: the path in the environment
/// variable `TRACC_BVH_FIXTURE` if that is set (whether or not the file exists, so a wrong
/// setting fails loudly), else the first
/// `$CARGO_HOME/registry/src/*/bvh_anim-0.4.0/data/test_mocapbank.bvh` that exists
/// (`CARGO_HOME` defaults to `$HOME/.cargo`; the file is there once the crate has been
/// fetched). `None` when neither gives a path.
pub fn fixture_path() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os(FIXTURE_ENV) {
        return Some(PathBuf::from(p));
    }
    let cargo_home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")))?;
    let mut registries: Vec<PathBuf> = std::fs::read_dir(cargo_home.join("registry/src"))
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    registries.sort();
    registries
        .into_iter()
        .map(|r| r.join("bvh_anim-0.4.0/data/test_mocapbank.bvh"))
        .find(|p| p.is_file())
}

/// Read a BVH file to grounded Z-up keypoints in metres.
pub fn read(path: &Path, options: &BvhOptions) -> Result<HumanKeypoints, MotionError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| MotionError::Io {
        path: name.clone(),
        source,
    })?;
    from_bytes(&bytes, &name, options)
}

/// Parse BVH text already in memory; `name` is used in errors and as the source.
pub fn from_bytes(
    bytes: &[u8],
    name: &str,
    options: &BvhOptions,
) -> Result<HumanKeypoints, MotionError> {
    let skeleton = Skeleton::parse(bytes, name)?;
    let joints = keypoint_joints(&skeleton).map_err(|m| format_error(name, "HIERARCHY", m))?;
    let scale_m = match options.scale_to_m {
        Some(s) if s.is_finite() && s > 0.0 => s,
        Some(s) => {
            return Err(format_error(
                name,
                "scale_to_m",
                format!("{s} is not a positive scale"),
            ));
        }
        None => detect_scale_m(&skeleton, &joints),
    };
    let mut at = [0usize; NUM_KEYPOINTS];
    for (k, p) in joints.iter().enumerate() {
        at[k] = skeleton.point_index(*p).ok_or_else(|| {
            format_error(
                name,
                "HIERARCHY",
                format!("no skeleton point {p:?} for `{}`", Keypoint::ALL[k].name()),
            )
        })?;
    }
    let mut frames: Vec<KeypointFrame> = Vec::with_capacity(skeleton.num_frames);
    let mut world = Vec::new();
    for f in 0..skeleton.num_frames {
        skeleton.forward(f, &mut world);
        let frame: KeypointFrame = core::array::from_fn(|k| {
            let p = world[at[k]];
            let p = if options.y_up { y_up_to_z_up(p) } else { p };
            p.map(|x| x * scale_m)
        });
        if let Some(k) = frame.iter().position(|p| p.iter().any(|x| !x.is_finite())) {
            return Err(format_error(
                name,
                format!("frame {f}"),
                format!("non-finite position of `{}`", Keypoint::ALL[k].name()),
            ));
        }
        frames.push(frame);
    }
    reground(&mut frames).ok_or_else(|| format_error(name, "MOTION", "no frames"))?;
    Ok(HumanKeypoints {
        fps: skeleton.fps,
        source: name.into(),
        frames,
    })
}

/// A point of the skeleton: a joint's origin or its end site.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkeletonPoint {
    /// The origin of the joint with this index (file order).
    Joint(usize),
    /// The end site of the joint with this index.
    EndSite(usize),
}

/// A BVH channel: what it moves, about or along which axis (0 = X, 1 = Y, 2 = Z).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Channel {
    Position(usize),
    Rotation(usize),
}

/// One joint of the hierarchy, in file units.
#[derive(Debug, Clone, PartialEq)]
struct Joint {
    name: String,
    parent: Option<usize>,
    offset: [f64; 3],
    /// Channels in file order, each with its column in a frame's values.
    channels: Vec<(Channel, usize)>,
    end_site: Option<[f64; 3]>,
}

/// A parsed BVH file.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    joints: Vec<Joint>,
    num_channels: usize,
    num_frames: usize,
    /// Frame rate, frames/s (1 / `Frame Time`).
    pub fps: f64,
    /// Motion values, frame-major.
    values: Vec<f64>,
}

/// Most channels a BVH joint has (three positions, three rotations).
const MAX_JOINT_CHANNELS: usize = 6;

/// Check the hierarchy's braces (bvh_anim 0.4.0 underflows on a stray `}`) and drop joint-name
/// namespaces (`JOINT mixamorig:LeftArm` → `JOINT LeftArm`: bvh_anim splits names at `:`),
/// keeping every line where it is. Also bound what bvh_anim allocates from counts in the file
/// before it reads what they count (found by fuzzing: `CHANNELS 4294967296` or `Frames:
/// 99999999999` made it reserve 64 GB and abort): a `CHANNELS` count above 6 or other than the
/// channels listed, and a `Frames` count whose values the file does not hold, are errors
/// naming the line (`MOTION` for the frames). The sections are found as bvh_anim finds them:
/// the hierarchy ends where the root's brace closes, keywords are split at whitespace and `:`.
fn prepare(bytes: &[u8], name: &str) -> Result<Vec<u8>, MotionError> {
    /// Where the scan is, after the hierarchy: bvh_anim's order of lines.
    #[derive(PartialEq)]
    enum After {
        Hierarchy,
        Motion,
        Frames,
        FrameTime,
        Values,
        /// bvh_anim refuses what follows: nothing to bound.
        Refused,
    }
    let mut out = Vec::with_capacity(bytes.len());
    let mut depth = 0usize;
    let mut section = After::Hierarchy;
    let mut in_hierarchy = true;
    let (mut channels, mut values) = (0usize, 0usize);
    let mut frames = None::<(usize, usize)>;
    for (n, line) in bytes.split_inclusive(|&b| b == b'\n').enumerate() {
        let body = line.trim_ascii_start();
        let indent = &line[..line.len() - body.len()];
        let first = body
            .split(|b| b.is_ascii_whitespace())
            .next()
            .unwrap_or_default();
        let mut keywords = body
            .split(|&b| b.is_ascii_whitespace() || b == b':')
            .filter(|t| !t.is_empty());
        let keyword = keywords.next();
        if !in_hierarchy {
            section = match (section, keyword) {
                (s, None) if s != After::Values => s,
                (After::Motion, Some(k)) if k == b"MOTION" && body.trim_ascii() == b"MOTION" => {
                    After::Frames
                }
                (After::Frames, Some(k)) if k == b"Frames" => {
                    match keywords
                        .next()
                        .and_then(|t| std::str::from_utf8(t).ok()?.parse::<usize>().ok())
                    {
                        Some(count) => {
                            frames = Some((count, n + 1));
                            After::FrameTime
                        }
                        None => After::Refused,
                    }
                }
                (After::FrameTime, Some(_)) => After::Values,
                (After::Values, _) => {
                    values += body
                        .split(|b| b.is_ascii_whitespace())
                        .filter(|t| !t.is_empty())
                        .count();
                    After::Values
                }
                _ => After::Refused,
            };
        }
        if in_hierarchy {
            match keyword.unwrap_or_default() {
                b"{" => depth += 1,
                b"}" => {
                    depth = depth.checked_sub(1).ok_or_else(|| {
                        format_error(name, format!("line {}", n + 1), "unbalanced `}`")
                    })?;
                    if depth == 0 {
                        in_hierarchy = false;
                        section = After::Motion;
                    }
                }
                b"CHANNELS" => {
                    let count = keywords.next().unwrap_or_default();
                    let listed = keywords.count();
                    let declared = std::str::from_utf8(count)
                        .ok()
                        .and_then(|c| c.parse::<usize>().ok());
                    if declared.is_none_or(|c| c > MAX_JOINT_CHANNELS || c != listed) {
                        return Err(format_error(
                            name,
                            format!("line {}", n + 1),
                            format!(
                                "`CHANNELS {}` with {listed} channels listed (a joint has at most \
                                 {MAX_JOINT_CHANNELS})",
                                String::from_utf8_lossy(count)
                            ),
                        ));
                    }
                    channels += listed;
                }
                _ => {}
            }
            if matches!(first, b"ROOT" | b"JOINT") {
                let rest = body[first.len()..].trim_ascii();
                if let Some(colon) = rest.iter().rposition(|&b| b == b':') {
                    out.extend_from_slice(indent);
                    out.extend_from_slice(first);
                    out.push(b' ');
                    out.extend_from_slice(&rest[colon + 1..]);
                    out.push(b'\n');
                    continue;
                }
            }
        }
        out.extend_from_slice(line);
    }
    if let Some((declared, line)) = frames
        && channels
            .checked_mul(declared)
            .is_none_or(|want| want > values)
    {
        return Err(format_error(
            name,
            "MOTION",
            format!(
                "`Frames: {declared}` (line {line}) × {channels} channels, but the file holds \
                 {values} values (truncated file?)"
            ),
        ));
    }
    Ok(out)
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "malformed file".into())
}

impl Skeleton {
    /// Parse BVH text; errors name `name` and the line (1-based) where `bvh_anim` reports one.
    pub fn parse(bytes: &[u8], name: &str) -> Result<Skeleton, MotionError> {
        let text = prepare(bytes, name)?;
        // bvh_anim 0.4.0 panics on some malformed hierarchies (a misplaced keyword, a missing
        // name): such a panic is turned into an error.
        let bvh = std::panic::catch_unwind(|| bvh_anim::from_bytes(&text))
            .map_err(|p| {
                format_error(
                    name,
                    "HIERARCHY",
                    format!("malformed hierarchy ({})", panic_message(p.as_ref())),
                )
            })?
            .map_err(|e| {
                let location = match (e.line(), e.kind()) {
                    (Some(l), _) => format!("line {}", l + 1),
                    (None, bvh_anim::errors::LoadErrorKind::Joints(_)) => "HIERARCHY".into(),
                    (None, bvh_anim::errors::LoadErrorKind::Motion(_)) => "MOTION".into(),
                };
                let mut message = e.to_string();
                if let bvh_anim::errors::LoadErrorKind::Motion(
                    bvh_anim::errors::LoadMotionError::MotionCountMismatch { .. },
                ) = e.kind()
                {
                    message.push_str(" (truncated file?)");
                }
                format_error(name, location, message)
            })?;
        let mut joints = Vec::new();
        for (i, j) in bvh.joints().enumerate() {
            let d = j.data();
            let parent = d.parent_index().filter(|_| i > 0);
            if d.index() != i || parent.is_some_and(|p| p >= i) || (i > 0 && parent.is_none()) {
                return Err(format_error(
                    name,
                    "HIERARCHY",
                    format!("joint {i} (`{}`) is out of order", d.name()),
                ));
            }
            let channels = d
                .channels()
                .iter()
                .map(|c| {
                    use bvh_anim::ChannelType::*;
                    let ch = match c.channel_type() {
                        PositionX => Channel::Position(0),
                        PositionY => Channel::Position(1),
                        PositionZ => Channel::Position(2),
                        RotationX => Channel::Rotation(0),
                        RotationY => Channel::Rotation(1),
                        RotationZ => Channel::Rotation(2),
                    };
                    (ch, c.motion_index())
                })
                .collect();
            joints.push(Joint {
                name: d.name().to_string(),
                parent,
                offset: {
                    let o = d.offset();
                    [f64::from(o.x), f64::from(o.y), f64::from(o.z)]
                },
                channels,
                end_site: d
                    .end_site()
                    .map(|o| [f64::from(o.x), f64::from(o.y), f64::from(o.z)]),
            });
        }
        if joints.is_empty() {
            return Err(format_error(name, "HIERARCHY", "no joints"));
        }
        let num_channels = bvh.num_channels();
        if let Some(j) = joints
            .iter()
            .find(|j| j.channels.iter().any(|&(_, c)| c >= num_channels))
        {
            return Err(format_error(
                name,
                "HIERARCHY",
                format!(
                    "joint `{}` has a channel past the {num_channels} columns",
                    j.name
                ),
            ));
        }
        let frame_time_s = bvh.frame_time().as_secs_f64();
        if !(frame_time_s.is_finite() && frame_time_s > 0.0) {
            return Err(format_error(
                name,
                "Frame Time",
                format!("{frame_time_s} s is not a positive frame time"),
            ));
        }
        let num_frames = bvh.num_frames();
        if num_frames == 0 {
            return Err(format_error(name, "Frames", "no frames"));
        }
        let values: Vec<f64> = bvh
            .frames()
            .flat_map(|f| f.as_slice().iter().map(|&x| f64::from(x)))
            .collect();
        if values.len() != num_frames * num_channels {
            return Err(format_error(
                name,
                "MOTION",
                format!(
                    "{} values for {num_frames} frames × {num_channels} channels",
                    values.len()
                ),
            ));
        }
        if let Some(i) = values.iter().position(|x| !x.is_finite()) {
            return Err(format_error(
                name,
                format!("frame {}", i / num_channels.max(1)),
                format!("non-finite value in column {}", i % num_channels.max(1)),
            ));
        }
        Ok(Skeleton {
            joints,
            num_channels,
            num_frames,
            fps: snap_fps(1.0 / frame_time_s),
            values,
        })
    }

    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.num_frames
    }

    /// Joint names, file order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Parent of each joint (`None`: the root), file order.
    pub fn parents(&self) -> Vec<Option<usize>> {
        self.joints.iter().map(|j| j.parent).collect()
    }

    /// Whether joint `a` is a strict ancestor of joint `b`.
    fn is_ancestor(&self, a: usize, b: usize) -> bool {
        let mut at = self.joints[b].parent;
        while let Some(p) = at {
            if p == a {
                return true;
            }
            at = self.joints[p].parent;
        }
        false
    }

    fn depth(&self, j: usize) -> usize {
        let mut d = 0;
        let mut at = self.joints[j].parent;
        while let Some(p) = at {
            d += 1;
            at = self.joints[p].parent;
        }
        d
    }

    /// Rest length of the chain from joint `from` down to joint `to` (sum of offset lengths),
    /// file units; 0 when `from` is not an ancestor of `to`.
    fn chain_length(&self, from: usize, to: usize) -> f64 {
        let mut len = 0.0;
        let mut at = to;
        while at != from {
            let o = self.joints[at].offset;
            len += (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt();
            match self.joints[at].parent {
                Some(p) => at = p,
                None => return 0.0,
            }
        }
        len
    }

    /// World positions (file frame and units) of every skeleton point of frame `frame`:
    /// `out[i]` for joint `i`, then one entry per end site in joint order (see
    /// [`Skeleton::point_index`]).
    ///
    /// # Panics
    ///
    /// If `frame` is not below [`Skeleton::num_frames`].
    pub fn forward(&self, frame: usize, out: &mut Vec<[f64; 3]>) {
        let n = self.joints.len();
        out.clear();
        out.resize(n, [0.0; 3]);
        let mut rot: Vec<Mat3> = vec![IDENTITY; n];
        let row = &self.values[frame * self.num_channels..(frame + 1) * self.num_channels];
        for (i, j) in self.joints.iter().enumerate() {
            let (local_pos, local_rot) = local_transform(j, row);
            match j.parent {
                None => {
                    out[i] = local_pos;
                    rot[i] = local_rot;
                }
                Some(p) => {
                    let o = mat_vec(&rot[p], &local_pos);
                    out[i] = [out[p][0] + o[0], out[p][1] + o[1], out[p][2] + o[2]];
                    rot[i] = mat_mul(&rot[p], &local_rot);
                }
            }
        }
        for i in 0..n {
            if let Some(e) = self.joints[i].end_site {
                let o = mat_vec(&rot[i], &e);
                out.push([out[i][0] + o[0], out[i][1] + o[1], out[i][2] + o[2]]);
            }
        }
    }

    /// Index into [`Skeleton::forward`]'s output of a skeleton point (`None`: no such point).
    pub fn point_index(&self, point: SkeletonPoint) -> Option<usize> {
        match point {
            SkeletonPoint::Joint(i) => (i < self.joints.len()).then_some(i),
            SkeletonPoint::EndSite(i) => {
                self.joints.get(i)?.end_site?;
                Some(
                    self.joints.len()
                        + self.joints[..i]
                            .iter()
                            .filter(|j| j.end_site.is_some())
                            .count(),
                )
            }
        }
    }
}

const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// The rotation of `angle_deg` degrees about axis `axis` (0 = X, 1 = Y, 2 = Z).
fn axis_rotation(axis: usize, angle_deg: f64) -> Mat3 {
    let (s, c) = angle_deg.to_radians().sin_cos();
    match axis {
        0 => [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
        1 => [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        _ => [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
    }
}

/// A joint's translation from its parent (offset plus position channels) and its rotation
/// (rotation channels composed in the listed order), file units.
fn local_transform(j: &Joint, row: &[f64]) -> ([f64; 3], Mat3) {
    let mut pos = j.offset;
    let mut rot = IDENTITY;
    for &(ch, col) in &j.channels {
        match ch {
            Channel::Position(a) => pos[a] += row[col],
            Channel::Rotation(a) => rot = mat_mul(&rot, &axis_rotation(a, row[col])),
        }
    }
    (pos, rot)
}

/// A joint name reduced for matching: the part after any namespace (`mixamorig:`), lower
/// case, without `_`, `-`, `.` and spaces.
fn normalised(name: &str) -> String {
    let base = name.rsplit(':').next().unwrap_or(name);
    base.chars()
        .filter(|c| !matches!(c, '_' | '-' | '.' | ' '))
        .flat_map(char::to_lowercase)
        .collect()
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

/// The side and the side-less part of a normalised joint name (`leftupleg`, `lhip`,
/// `hipleft`, `upleg_l` …).
fn sided(original: &str, norm: &str) -> Option<(Side, String)> {
    let base = original
        .rsplit(':')
        .next()
        .unwrap_or(original)
        .to_lowercase();
    for (side, long, short) in [(Side::Left, "left", 'l'), (Side::Right, "right", 'r')] {
        if let Some(rest) = norm.strip_prefix(long) {
            return Some((side, rest.into()));
        }
        if let Some(rest) = norm.strip_suffix(long) {
            return Some((side, rest.into()));
        }
        for sep in ['_', '.', '-', ' '] {
            if base.ends_with(&format!("{sep}{short}")) {
                return Some((side, norm[..norm.len() - 1].into()));
            }
        }
        if let Some(rest) = norm.strip_prefix(short)
            && LIMB_PARTS.iter().any(|p| p.contains(&rest))
        {
            return Some((side, rest.into()));
        }
    }
    None
}

/// Side-less limb names, per limb keypoint (hip, knee, ankle, toe, shoulder, elbow, wrist), in
/// order of preference.
const LIMB_PARTS: [&[&str]; 7] = [
    &["hip", "upleg", "thigh", "upperleg"],
    &["knee", "leg", "shin", "lowerleg", "calf"],
    &["ankle", "foot"],
    &["toe", "toebase", "toes", "ball"],
    &["arm", "upperarm", "shoulder", "humerus"],
    &["elbow", "forearm", "lowerarm"],
    &["wrist", "hand"],
];

/// The skeleton point of each keypoint ([`Keypoint`] index order), or a message naming the
/// first keypoint with no joint and listing the joints found.
///
/// Aliases (case-insensitive, separators and namespaces ignored; left/right as a `Left`/`L`
/// prefix, a `Left` suffix or an `_L` suffix): pelvis `Hips`/`Pelvis`/`Root` (else the root
/// joint); hips `Hip`/`UpLeg`/`Thigh`/`UpperLeg`; knees `Knee`/`Leg`/`Shin`/`LowerLeg`/`Calf`;
/// ankles `Ankle`/`Foot`; toes `Toe`/`ToeBase`/`Toes`/`Ball`, else the ankle's only child
/// joint, else its end site; chest the deepest `Spine*`/`Chest*`/`UpperChest`/`Torso`/`Thorax`
/// joint that is an ancestor of the neck; neck `Neck`/`Neck1`; head `Head`; shoulders
/// `Arm`/`UpperArm`/`Shoulder`/`Humerus`, elbows `Elbow`/`ForeArm`/`LowerArm`, wrists
/// `Wrist`/`Hand`. Where several joints match a hip or shoulder (Mixamo's `LeftShoulder` is the
/// collar, its child `LeftArm` the gleno-humeral joint; CMU's `LHipJoint` sits at the pelvis),
/// the one nearest the knee or elbow among its ancestors is taken.
pub fn keypoint_joints(skeleton: &Skeleton) -> Result<[SkeletonPoint; NUM_KEYPOINTS], String> {
    let names: Vec<(String, Option<(Side, String)>)> = skeleton
        .joints
        .iter()
        .map(|j| {
            let n = normalised(&j.name);
            let s = sided(&j.name, &n);
            (n, s)
        })
        .collect();
    let find_plain = |aliases: &[&str]| -> Option<usize> {
        aliases
            .iter()
            .find_map(|a| names.iter().position(|(n, s)| s.is_none() && n == a))
    };
    let find_sided = |side: Side, parts: &[&str]| -> Vec<usize> {
        parts
            .iter()
            .flat_map(|p| {
                names.iter().enumerate().filter_map(move |(i, (_, s))| {
                    s.as_ref()
                        .filter(|(sd, rest)| *sd == side && rest == p)
                        .map(|_| i)
                })
            })
            .collect()
    };
    let missing = |k: Keypoint, looked_for: String| -> String {
        format!(
            "no joint for keypoint `{}` (looked for {looked_for}); joints in the file: {}",
            k.name(),
            skeleton.joint_names().join(", ")
        )
    };
    // Among candidates (in preference order), the deepest one that is an ancestor of `child`
    // (or the first candidate when none is).
    let nearest_ancestor = |cands: &[usize], child: usize| -> Option<usize> {
        cands
            .iter()
            .copied()
            .filter(|&c| skeleton.is_ancestor(c, child))
            .max_by_key(|&c| skeleton.depth(c))
            .or_else(|| cands.first().copied())
    };
    let mut out = [SkeletonPoint::Joint(0); NUM_KEYPOINTS];
    let pelvis = find_plain(&["hips", "pelvis", "hip", "root"]).unwrap_or(0);
    out[Keypoint::Pelvis.index()] = SkeletonPoint::Joint(pelvis);
    let neck = find_plain(&["neck", "neck1", "neckbase", "neck01"])
        .ok_or_else(|| missing(Keypoint::Neck, "Neck, Neck1".into()))?;
    out[Keypoint::Neck.index()] = SkeletonPoint::Joint(neck);
    let head = find_plain(&["head"]).ok_or_else(|| missing(Keypoint::Head, "Head".into()))?;
    out[Keypoint::Head.index()] = SkeletonPoint::Joint(head);
    let chest = names
        .iter()
        .enumerate()
        .filter(|(i, (n, s))| {
            s.is_none()
                && ["spine", "chest", "upperchest", "torso", "thorax"]
                    .iter()
                    .any(|a| n.starts_with(a))
                && skeleton.is_ancestor(*i, neck)
        })
        .map(|(i, _)| i)
        .max_by_key(|&i| skeleton.depth(i))
        .ok_or_else(|| {
            missing(
                Keypoint::Chest,
                "a Spine*/Chest* joint above the neck".into(),
            )
        })?;
    out[Keypoint::Chest.index()] = SkeletonPoint::Joint(chest);
    let side_name = |side: Side, part: &str| {
        let s = if side == Side::Left { "Left" } else { "Right" };
        format!("{s}{part}")
    };
    let looked = |side: Side, parts: &[&str]| {
        parts
            .iter()
            .map(|p| side_name(side, p))
            .collect::<Vec<_>>()
            .join(", ")
    };
    use Keypoint::*;
    for (side, [hip, knee, ankle, toe, shoulder, elbow, wrist]) in [
        (
            Side::Left,
            [
                LeftHip,
                LeftKnee,
                LeftAnkle,
                LeftToe,
                LeftShoulder,
                LeftElbow,
                LeftWrist,
            ],
        ),
        (
            Side::Right,
            [
                RightHip,
                RightKnee,
                RightAnkle,
                RightToe,
                RightShoulder,
                RightElbow,
                RightWrist,
            ],
        ),
    ] {
        let first = |k: Keypoint, parts: &[&str]| -> Result<usize, String> {
            find_sided(side, parts)
                .first()
                .copied()
                .ok_or_else(|| missing(k, looked(side, parts)))
        };
        let knee_j = first(knee, LIMB_PARTS[1])?;
        let hip_j = nearest_ancestor(&find_sided(side, LIMB_PARTS[0]), knee_j)
            .ok_or_else(|| missing(hip, looked(side, LIMB_PARTS[0])))?;
        let ankle_j = first(ankle, LIMB_PARTS[2])?;
        let toe_p = match find_sided(side, LIMB_PARTS[3]).first() {
            Some(&t) => SkeletonPoint::Joint(t),
            None => {
                let children: Vec<usize> = (0..skeleton.joints.len())
                    .filter(|&c| skeleton.joints[c].parent == Some(ankle_j))
                    .collect();
                match children[..] {
                    [only] => SkeletonPoint::Joint(only),
                    _ if skeleton.joints[ankle_j].end_site.is_some() => {
                        SkeletonPoint::EndSite(ankle_j)
                    }
                    _ => {
                        return Err(missing(
                            toe,
                            format!("{} or an end site", looked(side, LIMB_PARTS[3])),
                        ));
                    }
                }
            }
        };
        let elbow_j = first(elbow, LIMB_PARTS[5])?;
        let shoulder_j = nearest_ancestor(&find_sided(side, LIMB_PARTS[4]), elbow_j)
            .ok_or_else(|| missing(shoulder, looked(side, LIMB_PARTS[4])))?;
        let wrist_j = first(wrist, LIMB_PARTS[6])?;
        for (k, p) in [
            (hip, SkeletonPoint::Joint(hip_j)),
            (knee, SkeletonPoint::Joint(knee_j)),
            (ankle, SkeletonPoint::Joint(ankle_j)),
            (toe, toe_p),
            (shoulder, SkeletonPoint::Joint(shoulder_j)),
            (elbow, SkeletonPoint::Joint(elbow_j)),
            (wrist, SkeletonPoint::Joint(wrist_j)),
        ] {
            out[k.index()] = p;
        }
    }
    Ok(out)
}

/// Metres per unit from the rest skeleton: the left hip-to-ankle length (thigh + shin) is
/// about 0.85 m for an adult, so over 300 units means millimetres, over 3 centimetres.
fn detect_scale_m(skeleton: &Skeleton, joints: &[SkeletonPoint; NUM_KEYPOINTS]) -> f64 {
    let idx = |k: Keypoint| match joints[k.index()] {
        SkeletonPoint::Joint(i) | SkeletonPoint::EndSite(i) => i,
    };
    // Hips and ankles are always joints (only toes may be end sites).
    let leg = skeleton
        .chain_length(idx(Keypoint::LeftHip), idx(Keypoint::LeftAnkle))
        .max(skeleton.chain_length(idx(Keypoint::RightHip), idx(Keypoint::RightAnkle)));
    if leg > 300.0 {
        0.001
    } else if leg > 3.0 {
        0.01
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use g1_model::contract::rotate;
    use g1_model::kinematics::{quat_from_axis_angle, quat_mul};
    use proptest::prelude::*;

    /// A joint of a hand-written hierarchy: name, parent (index into the list), offset,
    /// channel list, end site.
    type Spec = (
        &'static str,
        Option<usize>,
        [f64; 3],
        &'static str,
        Option<[f64; 3]>,
    );

    /// BVH text for a hierarchy (parents listed before children) and its frames.
    fn bvh_text(joints: &[Spec], frames: &[Vec<f64>], frame_time_s: f64) -> String {
        fn block(joints: &[Spec], i: usize, depth: usize, out: &mut String) {
            let pad = "  ".repeat(depth);
            let (name, parent, o, channels, end) = joints[i];
            let kw = if parent.is_none() { "ROOT" } else { "JOINT" };
            let n = channels.split_whitespace().count();
            out.push_str(&format!(
                "{pad}{kw} {name}\n{pad}{{\n{pad}  OFFSET {} {} {}\n",
                o[0], o[1], o[2]
            ));
            if n > 0 {
                out.push_str(&format!("{pad}  CHANNELS {n} {channels}\n"));
            }
            for c in (0..joints.len()).filter(|&c| joints[c].1 == Some(i)) {
                block(joints, c, depth + 1, out);
            }
            if let Some(e) = end {
                out.push_str(&format!(
                    "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {} {} {}\n{pad}  }}\n",
                    e[0], e[1], e[2]
                ));
            }
            out.push_str(&format!("{pad}}}\n"));
        }
        let mut s = String::from("HIERARCHY\n");
        block(joints, 0, 0, &mut s);
        s.push_str(&format!(
            "MOTION\nFrames: {}\nFrame Time: {frame_time_s}\n",
            frames.len()
        ));
        for f in frames {
            let row: Vec<String> = f.iter().map(|x| x.to_string()).collect();
            s.push_str(&row.join(" "));
            s.push('\n');
        }
        s
    }

    const ROOT_CHANNELS: &str = "Xposition Yposition Zposition Zrotation Xrotation Yrotation";
    const ZXY: &str = "Zrotation Xrotation Yrotation";

    /// A standing body, T-pose, centimetres (scaled by `unit_per_cm`), Y-up, facing +Z, left at
    /// +X; `mixamo` picks Mixamo joint names (collar `LeftShoulder`, then `LeftArm`), `legs`
    /// whether it has legs. Two frames; the pelvis 95 cm up (the toes touch y = 0).
    fn body(mixamo: bool, legs: bool, unit_per_cm: f64) -> String {
        let n = |a: &'static str, b: &'static str| if mixamo { b } else { a };
        let s = |v: [f64; 3]| v.map(|x| x * unit_per_cm);
        let mut j: Vec<Spec> = vec![
            ("Hips", None, [0.0; 3], ROOT_CHANNELS, None),
            (
                n("Spine", "mixamorig:Spine"),
                Some(0),
                s([0.0, 10.0, 0.0]),
                ZXY,
                None,
            ),
            (
                n("Chest", "mixamorig:Spine1"),
                Some(1),
                s([0.0, 15.0, 0.0]),
                ZXY,
                None,
            ),
            (
                n("Neck", "mixamorig:Neck"),
                Some(2),
                s([0.0, 20.0, 0.0]),
                ZXY,
                None,
            ),
            (
                n("Head", "mixamorig:Head"),
                Some(3),
                s([0.0, 10.0, 0.0]),
                ZXY,
                Some(s([0.0, 15.0, 0.0])),
            ),
        ];
        for (x, [collar, shoulder, elbow, wrist]) in [
            (
                1.0,
                [
                    n("LeftCollar", "LeftShoulder"),
                    n("LeftShoulder", "LeftArm"),
                    n("LeftElbow", "LeftForeArm"),
                    n("LeftWrist", "LeftHand"),
                ],
            ),
            (
                -1.0,
                [
                    n("RightCollar", "RightShoulder"),
                    n("RightShoulder", "RightArm"),
                    n("RightElbow", "RightForeArm"),
                    n("RightWrist", "RightHand"),
                ],
            ),
        ] {
            let c = j.len();
            j.push((collar, Some(2), s([3.0 * x, 18.0, 0.0]), ZXY, None));
            j.push((shoulder, Some(c), s([12.0 * x, 0.0, 0.0]), ZXY, None));
            j.push((elbow, Some(c + 1), s([28.0 * x, 0.0, 0.0]), ZXY, None));
            j.push((
                wrist,
                Some(c + 2),
                s([25.0 * x, 0.0, 0.0]),
                ZXY,
                Some(s([8.0 * x, 0.0, 0.0])),
            ));
        }
        if legs {
            for (x, [hip, knee, ankle, toe]) in [
                (
                    1.0,
                    [
                        n("LeftHip", "LeftUpLeg"),
                        n("LeftKnee", "LeftLeg"),
                        n("LeftAnkle", "LeftFoot"),
                        n("LeftToe", "LeftToeBase"),
                    ],
                ),
                (
                    -1.0,
                    [
                        n("RightHip", "RightUpLeg"),
                        n("RightKnee", "RightLeg"),
                        n("RightAnkle", "RightFoot"),
                        n("RightToe", "RightToeBase"),
                    ],
                ),
            ] {
                let h = j.len();
                j.push((hip, Some(0), s([9.0 * x, -5.0, 0.0]), ZXY, None));
                j.push((knee, Some(h), s([0.0, -42.0, 0.0]), ZXY, None));
                j.push((ankle, Some(h + 1), s([0.0, -42.0, 0.0]), ZXY, None));
                j.push((
                    toe,
                    Some(h + 2),
                    s([0.0, -6.0, 12.0]),
                    ZXY,
                    Some(s([0.0, 0.0, 5.0])),
                ));
            }
        }
        let channels = 6 + 3 * (j.len() - 1);
        let mut f = vec![0.0; channels];
        f[1] = 95.0 * unit_per_cm;
        bvh_text(&j, &[f.clone(), f], 1.0 / 30.0)
    }

    fn at(f: &KeypointFrame, k: Keypoint) -> [f64; 3] {
        f[k.index()]
    }

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() < tol)
    }

    #[test]
    fn a_hand_written_body_lands_where_computed_by_hand_in_any_unit_and_naming() {
        let opts = BvhOptions::default();
        let k = from_bytes(body(false, true, 1.0).as_bytes(), "cm.bvh", &opts).unwrap();
        assert_eq!(k.frames.len(), 2);
        assert!((k.fps - 30.0).abs() < 1e-6, "{}", k.fps);
        assert_eq!(k.source, "cm.bvh");
        let f = &k.frames[0];
        // Z-up, metres, grounded on the toes; facing −Y, left at +X.
        let tol = 1e-9;
        assert!(close(at(f, Keypoint::Pelvis), [0.0, 0.0, 0.95], tol));
        assert!(close(at(f, Keypoint::LeftHip), [0.09, 0.0, 0.90], tol));
        assert!(close(at(f, Keypoint::RightKnee), [-0.09, 0.0, 0.48], tol));
        assert!(close(at(f, Keypoint::LeftAnkle), [0.09, 0.0, 0.06], tol));
        assert!(close(at(f, Keypoint::LeftToe), [0.09, -0.12, 0.0], tol));
        assert!(close(at(f, Keypoint::Chest), [0.0, 0.0, 1.20], tol));
        assert!(close(at(f, Keypoint::Neck), [0.0, 0.0, 1.40], tol));
        assert!(close(at(f, Keypoint::Head), [0.0, 0.0, 1.50], tol));
        assert!(close(at(f, Keypoint::LeftShoulder), [0.15, 0.0, 1.38], tol));
        assert!(close(at(f, Keypoint::RightElbow), [-0.43, 0.0, 1.38], tol));
        assert!(close(at(f, Keypoint::LeftWrist), [0.68, 0.0, 1.38], tol));
        // The same body in metres or millimetres (detected), or with an explicit scale, and with
        // Mixamo names (whose `LeftShoulder` is the collar, `LeftArm` the shoulder).
        for (text, scale) in [
            (body(false, true, 0.01), None),
            (body(false, true, 10.0), None),
            (body(false, true, 1.0), Some(0.01)),
            (body(true, true, 1.0), None),
        ] {
            let o = BvhOptions {
                scale_to_m: scale,
                y_up: true,
            };
            let g = from_bytes(text.as_bytes(), "b.bvh", &o).unwrap();
            // The file stores f32 values.
            for (p, q) in g.frames[0].iter().zip(f) {
                assert!(close(*p, *q, 1e-6), "{p:?} vs {q:?}");
            }
        }
        // Read as Z-up, the file's +Y stays +Y (the body lies along +y, "grounded" on its toes).
        let z = BvhOptions {
            scale_to_m: None,
            y_up: false,
        };
        let g = from_bytes(body(false, true, 1.0).as_bytes(), "z.bvh", &z).unwrap();
        assert!(at(&g.frames[0], Keypoint::Head)[1] > 1.4);
        let e = from_bytes(
            body(false, true, 1.0).as_bytes(),
            "s.bvh",
            &BvhOptions {
                scale_to_m: Some(0.0),
                y_up: true,
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("s.bvh: scale_to_m"), "{e}");
    }

    #[test]
    fn joint_names_are_matched_with_their_side() {
        for (name, want) in [
            ("LeftUpLeg", Some((Side::Left, "upleg"))),
            ("L_Hip", Some((Side::Left, "hip"))),
            ("lknee", Some((Side::Left, "knee"))),
            ("hip.R", Some((Side::Right, "hip"))),
            ("Foot_L", Some((Side::Left, "foot"))),
            ("ShoulderRight", Some((Side::Right, "shoulder"))),
            ("mixamorig:RightForeArm", Some((Side::Right, "forearm"))),
            ("RightHandThumb1", Some((Side::Right, "handthumb1"))),
            ("LHipJoint", None),
            ("Spine1", None),
            ("Root", None),
            ("Leg", None),
        ] {
            let got = sided(name, &normalised(name));
            assert_eq!(got.as_ref().map(|(s, r)| (*s, r.as_str())), want, "{name}");
        }
        assert_eq!(normalised("mixamorig:Left_Fore-Arm"), "leftforearm");
    }

    #[test]
    fn channel_order_and_position_channels_by_hand() {
        // Root at (1, 2, 3), turned 90° about Z (listed first) then 0° about X; the child
        // bends 90° about X. Rz90 takes the child's offset (0, −10, 0) to (10, 0, 0); the end
        // site's (0, −10, 0) goes through Rx90 to (0, 0, −10), which Rz90 leaves alone.
        let j: [Spec; 2] = [
            (
                "Hips",
                None,
                [0.0; 3],
                "Xposition Yposition Zposition Zrotation Xrotation",
                None,
            ),
            (
                "Knee",
                Some(0),
                [0.0, -10.0, 0.0],
                "Xrotation",
                Some([0.0, -10.0, 0.0]),
            ),
        ];
        let text = bvh_text(&j, &[vec![1.0, 2.0, 3.0, 90.0, 0.0, 90.0]], 0.01);
        let s = Skeleton::parse(text.as_bytes(), "tiny.bvh").unwrap();
        assert_eq!(s.joint_names(), ["Hips", "Knee"]);
        assert_eq!(s.parents(), [None, Some(0)]);
        assert_eq!(s.num_frames(), 1);
        assert!((s.fps - 100.0).abs() < 1e-6);
        let mut w = Vec::new();
        s.forward(0, &mut w);
        assert_eq!(s.point_index(SkeletonPoint::EndSite(1)), Some(2));
        assert_eq!(s.point_index(SkeletonPoint::EndSite(0)), None);
        for (p, q) in w
            .iter()
            .zip([[1.0, 2.0, 3.0], [11.0, 2.0, 3.0], [11.0, 2.0, -7.0]])
        {
            assert!(close(*p, q, 1e-9), "{p:?} vs {q:?}");
        }
        // Listing X before Z composes the other way round: Rx90 first leaves the child offset
        // at (0, 0, −10)·… — the knee lands elsewhere.
        let j2: [Spec; 2] = [
            (
                "Hips",
                None,
                [0.0; 3],
                "Xposition Yposition Zposition Xrotation Zrotation",
                None,
            ),
            j[1],
        ];
        let text = bvh_text(&j2, &[vec![1.0, 2.0, 3.0, 90.0, 90.0, 0.0]], 0.01);
        let s = Skeleton::parse(text.as_bytes(), "tiny2.bvh").unwrap();
        s.forward(0, &mut w);
        // Rx90 · Rz90 · (0, −10, 0) = Rx90 · (10, 0, 0) = (10, 0, 0); the end site adds
        // Rx90 · Rz90 · (0, −10, 0) again (the knee's own rotation is 0 here).
        assert!(close(w[1], [11.0, 2.0, 3.0], 1e-9), "{:?}", w[1]);
        assert!(close(w[2], [21.0, 2.0, 3.0], 1e-9), "{:?}", w[2]);
    }

    proptest! {
        #[test]
        fn fk_matches_an_independent_quaternion_composition(
            angles in proptest::array::uniform3(-180.0f64..180.0),
            child in proptest::array::uniform3(-180.0f64..180.0),
            order in 0usize..6,
            root_pos in proptest::array::uniform3(-50.0f64..50.0),
        ) {
            const ORDERS: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
            const NAMES: [&str; 3] = ["Xrotation", "Yrotation", "Zrotation"];
            let ord = ORDERS[order];
            let rot_list: Vec<&str> = ord.iter().map(|&a| NAMES[a]).collect();
            let root_channels: &'static str = Box::leak(
                format!("Xposition Yposition Zposition {}", rot_list.join(" ")).into_boxed_str(),
            );
            let child_channels: &'static str = Box::leak(rot_list.join(" ").into_boxed_str());
            let offset = [3.0, -20.0, 4.0];
            let end = [1.0, -7.0, 9.0];
            let j: [Spec; 2] = [
                ("Hips", None, [0.5, 0.25, -0.5], root_channels, None),
                ("Leg", Some(0), offset, child_channels, Some(end)),
            ];
            let row: Vec<f64> = root_pos.iter().chain(&angles).chain(&child).copied().collect();
            let text = bvh_text(&j, &[row], 1.0 / 30.0);
            let s = Skeleton::parse(text.as_bytes(), "p.bvh").unwrap();
            let mut w = Vec::new();
            s.forward(0, &mut w);
            // The file stores f32: compare against the values as parsed.
            let f = |x: f64| f64::from(x as f32);
            let axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            let quat = |a: &[f64; 3]| {
                ord.iter().zip(a).fold([1.0, 0.0, 0.0, 0.0], |q, (&ax, &deg)| {
                    quat_mul(&q, &quat_from_axis_angle(&axes[ax], f(deg).to_radians()))
                })
            };
            let q_root = quat(&angles);
            let q_leg = quat_mul(&q_root, &quat(&child));
            let root = [0.5 + f(root_pos[0]), 0.25 + f(root_pos[1]), -0.5 + f(root_pos[2])];
            let o = rotate(&q_root, &offset);
            let leg = [root[0] + o[0], root[1] + o[1], root[2] + o[2]];
            let e = rotate(&q_leg, &end);
            let tip = [leg[0] + e[0], leg[1] + e[1], leg[2] + e[2]];
            for (p, q) in w.iter().zip([root, leg, tip]) {
                prop_assert!(close(*p, q, 1e-9), "{:?} vs {:?}", p, q);
            }
        }
    }

    #[test]
    fn bad_files_are_refused_with_the_file_and_the_place() {
        let opts = BvhOptions::default();
        // No legs: the first missing keypoint is named with the joints found.
        let e = from_bytes(body(false, false, 1.0).as_bytes(), "nolegs.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("nolegs.bvh: HIERARCHY: no joint for keypoint `left_knee`")
                && e.contains("joints in the file: Hips, Spine, Chest, Neck, Head, LeftCollar"),
            "{e}"
        );
        // Truncated in the motion section, and in the hierarchy.
        let text = body(false, true, 1.0);
        let cut = &text[..text.len() - 20];
        let e = from_bytes(cut.as_bytes(), "cut.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("cut.bvh: MOTION:") && e.contains("truncated"),
            "{e}"
        );
        let cut = &text[..text.len() / 3];
        let e = from_bytes(cut.as_bytes(), "half.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("half.bvh: "), "{e}");
        // A bad number names its line (1-based).
        let bad = text.replacen("OFFSET 0 10 0", "OFFSET 0 ten 0", 1);
        let line = 1 + bad.lines().position(|l| l.contains("ten")).unwrap();
        let e = from_bytes(bad.as_bytes(), "num.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with(&format!("num.bvh: line {line}:")), "{e}");
        // A stray brace is named by its line; a hierarchy that makes bvh_anim panic is an
        // error too.
        let e = from_bytes(b"HIERARCHY\n}\n}\n", "brace.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "brace.bvh: line 2: unbalanced `}`");
        let e = from_bytes(b"HIERARCHY\nHIERARCHY\n", "twice.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("twice.bvh: HIERARCHY: malformed hierarchy"),
            "{e}"
        );
        // Zero frame time.
        let zero: String = text
            .lines()
            .map(|l| {
                if l.starts_with("Frame Time:") {
                    "Frame Time: 0"
                } else {
                    l
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        assert_ne!(zero, text);
        let e = from_bytes(zero.as_bytes(), "ft.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("ft.bvh: Frame Time:"), "{e}");
        let e = read(Path::new("/nonexistent/x.bvh"), &opts).unwrap_err();
        assert!(matches!(e, MotionError::Io { .. }) && e.to_string().contains("x.bvh"));
        let e = from_bytes(b"junk", "junk.bvh", &opts)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("junk.bvh: "), "{e}");
    }

    /// The fixture clip: tests that call this are compiled as ignored where the build found
    /// none (`build/test_data.rs`).
    fn fixture() -> PathBuf {
        fixture_path().expect("the build found the bvh_anim fixture clip; it is gone")
    }

    #[test]
    #[cfg_attr(
        not(tracc_bvh_fixture),
        ignore = "the bvh_anim 0.4.0 test clip is not in the cargo registry (set TRACC_BVH_FIXTURE)"
    )]
    fn the_bundled_clip_stands_upright_on_the_floor() {
        let path = fixture();
        let k = read(&path, &BvhOptions::default()).unwrap();
        assert_eq!(k.frames.len(), 455);
        assert_eq!(k.fps, 30.0, "`Frame Time: 0.033333` is 30 fps");
        let f = &k.frames[0];
        let (head, pelvis) = (at(f, Keypoint::Head)[2], at(f, Keypoint::Pelvis)[2]);
        let foot = crate::human::lowest_foot_z(f);
        let heads: Vec<f64> = k.frames.iter().map(|f| at(f, Keypoint::Head)[2]).collect();
        let lows: Vec<f64> = k.frames.iter().map(crate::human::lowest_foot_z).collect();
        eprintln!(
            "fps {:.4}; frame 0: head {head:.3} m, pelvis {pelvis:.3} m, lowest foot {foot:.3} m; \
             head over the clip {:.3}..{:.3} m, lowest foot {:.3}..{:.3} m",
            k.fps,
            heads.iter().copied().fold(f64::INFINITY, f64::min),
            heads.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            lows.iter().copied().fold(f64::INFINITY, f64::min),
            lows.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
        assert!((1.4..2.0).contains(&head), "head at {head} m");
        assert!((0.8..1.2).contains(&pelvis), "pelvis at {pelvis} m");
        assert!(foot.abs() < 0.05, "lowest foot at {foot} m");
        // In the subject's own frame (up: pelvis → neck; forward: where the feet point), the
        // left hip is on the left in every frame: up × forward is the subject's left.
        for (i, f) in k.frames.iter().enumerate() {
            let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
            let up = sub(at(f, Keypoint::Neck), at(f, Keypoint::Pelvis));
            let fwd_l = sub(at(f, Keypoint::LeftToe), at(f, Keypoint::LeftAnkle));
            let fwd_r = sub(at(f, Keypoint::RightToe), at(f, Keypoint::RightAnkle));
            let fwd = [
                fwd_l[0] + fwd_r[0],
                fwd_l[1] + fwd_r[1],
                fwd_l[2] + fwd_r[2],
            ];
            let left = [
                up[1] * fwd[2] - up[2] * fwd[1],
                up[2] * fwd[0] - up[0] * fwd[2],
                up[0] * fwd[1] - up[1] * fwd[0],
            ];
            let hips = sub(at(f, Keypoint::LeftHip), at(f, Keypoint::RightHip));
            let d: f64 = (0..3).map(|c| hips[c] * left[c]).sum();
            assert!(d > 0.0, "frame {i}: left hip on the right");
        }
        // Detected centimetres: the same as asking for them.
        let cm = BvhOptions {
            scale_to_m: Some(0.01),
            y_up: true,
        };
        assert_eq!(read(&path, &cm).unwrap(), k);
    }

    #[test]
    #[cfg_attr(
        not(tracc_bvh_fixture),
        ignore = "the bvh_anim 0.4.0 test clip is not in the cargo registry (set TRACC_BVH_FIXTURE)"
    )]
    fn the_bundled_clip_maps_its_joints_and_keeps_its_bones() {
        let path = fixture();
        let bytes = std::fs::read(&path).unwrap();
        let s = Skeleton::parse(&bytes, "fixture").unwrap();
        assert_eq!(s.joint_names().len(), 19);
        let names = s.joint_names();
        let id = |n: &str| names.iter().position(|m| *m == n).unwrap();
        let parents = s.parents();
        assert_eq!(parents[id("LeftShoulder")], Some(id("LeftCollar")));
        assert_eq!(parents[id("LeftCollar")], Some(id("Chest2")));
        assert_eq!(parents[id("RightHip")], Some(id("Hips")));
        let kp = keypoint_joints(&s).unwrap();
        assert_eq!(
            kp[Keypoint::Chest.index()],
            SkeletonPoint::Joint(id("Chest2"))
        );
        assert_eq!(
            kp[Keypoint::LeftShoulder.index()],
            SkeletonPoint::Joint(id("LeftShoulder"))
        );
        assert_eq!(
            kp[Keypoint::RightToe.index()],
            SkeletonPoint::EndSite(id("RightAnkle"))
        );
        assert_eq!(kp[Keypoint::Pelvis.index()], SkeletonPoint::Joint(0));
        // Bone lengths (joint to parent, end site to its joint) are the same in every frame.
        let mut w = Vec::new();
        s.forward(0, &mut w);
        let lengths = |w: &[[f64; 3]]| -> Vec<f64> {
            let d = |a: [f64; 3], b: [f64; 3]| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            };
            let mut out: Vec<f64> = (1..names.len())
                .filter_map(|i| parents[i].map(|p| d(w[i], w[p])))
                .collect();
            for i in 0..names.len() {
                if let Some(e) = s.point_index(SkeletonPoint::EndSite(i)) {
                    out.push(d(w[e], w[i]));
                }
            }
            out
        };
        let rest = lengths(&w);
        assert_eq!(rest.len(), 18 + 5, "18 bones and 5 end sites");
        let mut worst = 0.0f64;
        for f in 1..s.num_frames() {
            s.forward(f, &mut w);
            for (a, b) in lengths(&w).iter().zip(&rest) {
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst < 1e-9, "bone length varies by {worst} units");
    }
}
