//! GVHMR results (`hmr4d_results.pt`): a PyTorch zip checkpoint whose `smpl_params_global`
//! dictionary holds the world-frame SMPL-X parameters of the clip: `global_orient` (L, 3) and
//! `body_pose` (L, 63, joints 1–21) as axis-angle, `betas` (L, 10, constant over frames) and
//! `transl` (L, 3, pelvis translation, m), in GVHMR's gravity-aligned **Y-up** world.
//!
//! Only those four tensors are required; every other key (`smpl_params_incam`, `K_fullimg`,
//! `net_outputs`, and what other GVHMR versions add) is ignored. Tensors may be float32 or
//! float64 and stored with any strides (GVHMR writes `transl` column-major): the reader gathers
//! them row-major. The file holds no frame rate; GVHMR keeps the video's (usually 30 fps).

use std::collections::HashMap;
use std::path::Path;

use pytorch_reader::{DType, PytorchReader};

use crate::human::HumanMotion;
use crate::smpl::NUM_JOINTS;
use crate::{MotionError, format_error};

/// Key of the pelvis's global orientation, (L, 3) axis-angle, rad.
pub const GLOBAL_ORIENT: &str = "smpl_params_global.global_orient";
/// Key of the body pose, (L, 63): joints 1–21, axis-angle, rad.
pub const BODY_POSE: &str = "smpl_params_global.body_pose";
/// Key of the shape coefficients, (L, 10).
pub const BETAS: &str = "smpl_params_global.betas";
/// Key of the pelvis translation, (L, 3), m, Y-up world.
pub const TRANSL: &str = "smpl_params_global.transl";
/// The tensors [`read`] requires.
pub const REQUIRED_KEYS: [&str; 4] = [GLOBAL_ORIENT, BODY_POSE, BETAS, TRANSL];

/// Number of body-pose joints (SMPL joints 1–21).
const BODY_JOINTS: usize = 21;
/// Number of shape coefficients GVHMR writes.
const NUM_BETAS: usize = 10;

/// A tensor in memory: its shape and its values in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct F64Tensor {
    /// Extents, outermost first.
    pub shape: Vec<usize>,
    /// Values, row-major, `shape.iter().product()` of them.
    pub values: Vec<f64>,
}

/// Read a GVHMR `hmr4d_results.pt`; `fps` is the source video's frame rate (the file does not
/// store it). The motion is Y-up ([`HumanMotion::y_up`]); joints 22–23 (hands) are zero. Bad
/// files are refused naming the file and the tensor.
pub fn read(path: &Path, fps: f64) -> Result<HumanMotion, MotionError> {
    let name = path.display().to_string();
    std::fs::metadata(path).map_err(|source| MotionError::Io {
        path: name.clone(),
        source,
    })?;
    let reader = PytorchReader::new(path).map_err(|e| {
        format_error(
            &name,
            "archive",
            format!("not a readable PyTorch checkpoint: {e}"),
        )
    })?;
    if let Some(missing) = REQUIRED_KEYS.iter().find(|k| reader.get(k).is_none()) {
        let mut present: Vec<&str> = reader
            .tensors()
            .keys()
            .map(String::as_str)
            .filter(|k| k.starts_with("smpl_params_global."))
            .collect();
        present.sort_unstable();
        return Err(format_error(
            &name,
            format!("`{missing}`"),
            format!(
                "missing (the file has {} tensors; under `smpl_params_global`: {})",
                reader.len(),
                if present.is_empty() {
                    "none".to_string()
                } else {
                    present.join(", ")
                }
            ),
        ));
    }
    let mut tensors = HashMap::new();
    for (key, tensor) in REQUIRED_KEYS
        .iter()
        .filter_map(|&k| reader.get(k).map(|t| (k, t)))
    {
        let err = |m: String| format_error(&name, format!("`{key}`"), m);
        if !matches!(tensor.dtype(), DType::F32 | DType::F64) {
            return Err(err(format!(
                "unsupported dtype {:?}, expected float32 or float64",
                tensor.dtype()
            )));
        }
        let bytes = tensor.read().map_err(|e| err(format!("unreadable: {e}")))?;
        // `Tensor::read` gathers any strides into row-major order and returns native-endian
        // bytes (the reader accepts only little-endian files).
        let values: Vec<f64> = match tensor.dtype() {
            DType::F32 => bytes
                .chunks_exact(4)
                .map(|b| f64::from(f32::from_ne_bytes([b[0], b[1], b[2], b[3]])))
                .collect(),
            _ => bytes
                .chunks_exact(8)
                .map(|b| f64::from_ne_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect(),
        };
        tensors.insert(
            key.to_string(),
            F64Tensor {
                shape: tensor.shape().to_vec(),
                values,
            },
        );
    }
    from_tensors(&name, fps, &tensors)
}

/// Build a motion from in-memory tensors keyed as in the file ([`REQUIRED_KEYS`]; others are
/// ignored), validating their shapes: `body_pose` (L, 63) with L ≥ 1, `global_orient` and
/// `transl` (L, 3), `betas` (L, 10) (the first row is used). `name` is used in errors.
pub fn from_tensors(
    name: &str,
    fps: f64,
    tensors: &HashMap<String, F64Tensor>,
) -> Result<HumanMotion, MotionError> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(format_error(
            name,
            "fps",
            format!("{fps} is not a positive frame rate"),
        ));
    }
    let get = |key: &str| -> Result<&F64Tensor, MotionError> {
        let t = tensors
            .get(key)
            .ok_or_else(|| format_error(name, format!("`{key}`"), "missing"))?;
        let n: usize = t.shape.iter().product();
        if t.values.len() != n {
            return Err(format_error(
                name,
                format!("`{key}`"),
                format!("{} values for shape {:?}", t.values.len(), t.shape),
            ));
        }
        Ok(t)
    };
    let body_pose = get(BODY_POSE)?;
    let frames = match body_pose.shape[..] {
        [l, w] if l >= 1 && w == 3 * BODY_JOINTS => l,
        _ => {
            return Err(format_error(
                name,
                format!("`{BODY_POSE}`"),
                format!(
                    "shape {:?}, expected (L, {}) with L ≥ 1",
                    body_pose.shape,
                    3 * BODY_JOINTS
                ),
            ));
        }
    };
    let with_rows = |key: &str, cols: usize| -> Result<&F64Tensor, MotionError> {
        let t = get(key)?;
        if t.shape != [frames, cols] {
            return Err(format_error(
                name,
                format!("`{key}`"),
                format!(
                    "shape {:?}, expected (L, {cols}) with L = {frames} as in `{BODY_POSE}`",
                    t.shape
                ),
            ));
        }
        Ok(t)
    };
    let global_orient = with_rows(GLOBAL_ORIENT, 3)?;
    let betas = with_rows(BETAS, NUM_BETAS)?;
    let transl = with_rows(TRANSL, 3)?;
    for (key, t, cols) in [
        (GLOBAL_ORIENT, global_orient, 3),
        (BODY_POSE, body_pose, 3 * BODY_JOINTS),
        (BETAS, betas, NUM_BETAS),
        (TRANSL, transl, 3),
    ] {
        if let Some(i) = t.values.iter().position(|x| !x.is_finite()) {
            return Err(format_error(
                name,
                format!("`{key}`"),
                format!(
                    "non-finite value {} at frame {}, column {}",
                    t.values[i],
                    i / cols,
                    i % cols
                ),
            ));
        }
    }
    let row3 =
        |t: &F64Tensor, f: usize| [t.values[3 * f], t.values[3 * f + 1], t.values[3 * f + 2]];
    let rotations_aa = (0..frames)
        .map(|f| {
            core::array::from_fn(|j| match j {
                0 => row3(global_orient, f),
                1..=BODY_JOINTS => {
                    let at = f * 3 * BODY_JOINTS + 3 * (j - 1);
                    [
                        body_pose.values[at],
                        body_pose.values[at + 1],
                        body_pose.values[at + 2],
                    ]
                }
                _ => [0.0; 3],
            })
        })
        .collect::<Vec<[[f64; 3]; NUM_JOINTS]>>();
    Ok(HumanMotion {
        fps,
        betas: betas.values[..NUM_BETAS].to_vec(),
        rotations_aa,
        transl_m: (0..frames).map(|f| row3(transl, f)).collect(),
        y_up: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smpl;

    fn tensors(frames: usize) -> HashMap<String, F64Tensor> {
        let t = |cols: usize| F64Tensor {
            shape: vec![frames, cols],
            values: (0..frames * cols)
                .map(|i| (1000 * cols + i) as f64)
                .collect(),
        };
        HashMap::from([
            (GLOBAL_ORIENT.to_string(), t(3)),
            (BODY_POSE.to_string(), t(63)),
            (BETAS.to_string(), t(10)),
            (TRANSL.to_string(), t(3)),
        ])
    }

    #[test]
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn reads_the_real_gvhmr_clip_with_its_column_major_translation() {
        let path = crate::shared_motion("tennis_hmr4d_results.pt");
        let m = read(&path, 30.0).unwrap();
        assert_eq!(m.rotations_aa.len(), 312);
        assert_eq!(m.transl_m.len(), 312);
        assert_eq!(m.betas.len(), 10);
        assert!(m.y_up);
        assert_eq!(m.fps, 30.0);
        assert!(
            m.rotations_aa
                .iter()
                .all(|r| r[22] == [0.0; 3] && r[23] == [0.0; 3])
        );
        // GVHMR starts at x = z = 0, Y-up; the .npz export (Z-up) has `trans[0]` = (0, 0, 1.3408561)
        // and `trans[1]` = (0.00910205, 0.02164195, ·): the same numbers through (x, −z, y).
        assert_eq!(m.transl_m[0], [0.0, f64::from(1.340_856_1f32), 0.0]);
        assert!((m.transl_m[1][0] - 0.009_102_05).abs() < 1e-7);
        assert!((m.transl_m[1][2] + 0.021_641_95).abs() < 1e-7);
        // Strides honoured: the translation moves smoothly.
        let max_step = m
            .transl_m
            .windows(2)
            .map(|w| {
                (0..3)
                    .map(|k| (w[1][k] - w[0][k]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(0.0, f64::max);
        eprintln!("largest translation step between frames: {max_step:.4} m");
        assert!(max_step < 0.2, "jump of {max_step} m between frames");
    }

    /// The `.npz` export is the `.pt` with `global_orient` and `transl` turned Y-up → Z-up
    /// about the world origin and `body_pose` and `betas` copied; but SMPL adds the pelvis's
    /// rest position j₀ to `transl` unrotated, so the exported body sits R·j₀ − j₀ away from
    /// the original (R: Y-up → Z-up), (0, +0.195, −0.252) m. Grounding removes the vertical
    /// part; the keypoints then agree up to the constant horizontal shift.
    #[test]
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn the_pt_and_the_npz_of_the_same_clip_agree_up_to_the_exports_pelvis_shift() {
        let pt = crate::shared_motion("tennis_hmr4d_results.pt");
        let npz = crate::shared_motion("tennis_hmr4d_results.npz");
        let a = read(&pt, 30.0).unwrap();
        let b = crate::npz::read(&npz).unwrap();
        assert_eq!(a.betas, b.betas);
        assert_eq!(a.transl_m.len(), b.transl_m.len());
        for (f, (ta, tb)) in a.transl_m.iter().zip(&b.transl_m).enumerate() {
            assert_eq!(smpl::y_up_to_z_up(*ta), *tb, "frame {f}");
            assert_eq!(a.rotations_aa[f][1..], b.rotations_aa[f][1..], "frame {f}");
        }
        let j0 = smpl::REST_OFFSETS_M[0];
        let r_j0 = smpl::y_up_to_z_up(j0);
        let shift_m = [r_j0[0] - j0[0], r_j0[1] - j0[1], r_j0[2] - j0[2]];
        let (ka, ga) = a.to_keypoints("pt").unwrap();
        let (kb, gb) = b.to_keypoints("npz").unwrap();
        assert_eq!(ka.frames.len(), kb.frames.len());
        let expected = [shift_m[0], shift_m[1], 0.0];
        let (mut worst, mut worst_raw) = (0.0f64, 0.0f64);
        for (fa, fb) in ka.frames.iter().zip(&kb.frames) {
            for (p, q) in fa.iter().zip(fb) {
                for k in 0..3 {
                    worst = worst.max((p[k] - q[k] - expected[k]).abs());
                    worst_raw = worst_raw.max((p[k] - q[k]).abs());
                }
            }
        }
        eprintln!(
            "ground offsets {ga:.6} (pt) / {gb:.6} (npz) m (difference {:.6}, R·j0 − j0 = \
             {shift_m:.4?}); keypoints differ by up to {worst_raw:.4} m, by {worst:.2e} m after \
             the constant shift",
            gb - ga
        );
        assert!(
            (gb - ga + shift_m[2]).abs() < 1e-5,
            "ground offsets {ga} / {gb}"
        );
        assert!(
            worst < 1e-5,
            "keypoints differ by up to {worst} m beyond the shift"
        );
    }

    #[test]
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn with_the_neutral_smpl_skeleton_the_lowest_joint_sits_at_about_0_205_m() {
        let path = crate::shared_motion("tennis_hmr4d_results.pt");
        let m = read(&path, 30.0).unwrap();
        let lowest_y_m = m
            .rotations_aa
            .iter()
            .zip(&m.transl_m)
            .flat_map(|(r, t)| smpl::forward(r, *t))
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min);
        eprintln!(
            "lowest joint over the clip (neutral SMPL, Y-up, not grounded): {lowest_y_m:.4} m"
        );
        // Measured 0.2053 m (FACTS.md: +0.205 m).
        assert!((lowest_y_m - 0.2053).abs() < 0.002, "{lowest_y_m}");
    }

    #[test]
    fn truncated_junk_and_missing_files_are_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("tracc-pt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let junk = dir.join("junk.pt");
        std::fs::write(&junk, b"not a zip at all").unwrap();
        let e = read(&junk, 30.0).unwrap_err().to_string();
        assert!(e.contains("junk.pt") && e.contains("archive"), "{e}");
        let e = read(&dir.join("absent.pt"), 30.0).unwrap_err();
        assert!(matches!(e, MotionError::Io { .. }), "{e}");
        assert!(e.to_string().contains("absent.pt"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn the_real_clip_cut_short_or_read_at_0_fps_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("tracc-pt-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let real = crate::shared_motion("tennis_hmr4d_results.pt");
        let bytes = std::fs::read(&real).unwrap();
        for (what, len) in [("half", bytes.len() / 2), ("tail", bytes.len() - 100)] {
            let cut = dir.join(format!("cut-{what}.pt"));
            std::fs::write(&cut, &bytes[..len]).unwrap();
            let e = read(&cut, 30.0).unwrap_err().to_string();
            assert!(e.contains(&format!("cut-{what}.pt")), "{e}");
        }
        let e = read(&real, 0.0).unwrap_err().to_string();
        assert!(e.contains("fps"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// How a hand-made checkpoint stores a tensor.
    enum Storage {
        F32,
        F64,
        I64,
    }

    /// A tensor of a hand-made checkpoint: key under `smpl_params_global`, storage type, shape,
    /// strides, values in storage order.
    type MadeTensor = (&'static str, Storage, [usize; 2], [usize; 2], Vec<f64>);

    /// Write a PyTorch zip checkpoint (protocol-2 pickle, as `torch.save` writes) holding
    /// `{"smpl_params_global": {key: tensor}}`; each tensor is (key, storage type, shape,
    /// strides, values in storage order).
    fn write_checkpoint(path: &Path, tensors: &[MadeTensor]) {
        use std::io::Write;
        fn text(out: &mut Vec<u8>, s: &str) {
            out.push(b'X');
            out.extend_from_slice(&(s.len() as u32).to_le_bytes());
            out.extend_from_slice(s.as_bytes());
        }
        fn int(out: &mut Vec<u8>, v: usize) {
            out.push(b'J');
            out.extend_from_slice(&(v as i32).to_le_bytes());
        }
        let mut pkl = b"\x80\x02}(".to_vec();
        text(&mut pkl, "smpl_params_global");
        pkl.extend_from_slice(b"}(");
        let mut storages = Vec::new();
        for (i, (key, kind, shape, stride, values)) in tensors.iter().enumerate() {
            text(&mut pkl, key);
            pkl.extend_from_slice(b"ctorch._utils\n_rebuild_tensor_v2\n((");
            text(&mut pkl, "storage");
            let (class, bytes): (&str, Vec<u8>) = match kind {
                Storage::F32 => (
                    "FloatStorage",
                    values
                        .iter()
                        .flat_map(|&v| (v as f32).to_le_bytes())
                        .collect(),
                ),
                Storage::F64 => (
                    "DoubleStorage",
                    values.iter().flat_map(|&v| v.to_le_bytes()).collect(),
                ),
                Storage::I64 => (
                    "LongStorage",
                    values
                        .iter()
                        .flat_map(|&v| (v as i64).to_le_bytes())
                        .collect(),
                ),
            };
            pkl.extend_from_slice(format!("ctorch\n{class}\n").as_bytes());
            text(&mut pkl, &i.to_string());
            text(&mut pkl, "cpu");
            int(&mut pkl, values.len());
            pkl.extend_from_slice(b"tQK\x00(");
            int(&mut pkl, shape[0]);
            int(&mut pkl, shape[1]);
            pkl.extend_from_slice(b"t(");
            int(&mut pkl, stride[0]);
            int(&mut pkl, stride[1]);
            pkl.extend_from_slice(b"t\x89ccollections\nOrderedDict\n)RtR");
            storages.push(bytes);
        }
        pkl.extend_from_slice(b"uu.");
        let mut zip = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
        let stored = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        for (entry, bytes) in [
            ("archive/data.pkl".to_string(), pkl),
            ("archive/byteorder".to_string(), b"little".to_vec()),
            ("archive/version".to_string(), b"3\n".to_vec()),
        ]
        .into_iter()
        .chain(
            storages
                .into_iter()
                .enumerate()
                .map(|(i, b)| (format!("archive/data/{i}"), b)),
        ) {
            zip.start_file(entry, stored).unwrap();
            zip.write_all(&bytes).unwrap();
        }
        zip.finish().unwrap();
    }

    #[test]
    fn hand_made_checkpoints_read_f32_f64_and_strides_and_bad_ones_are_named() {
        let dir = std::env::temp_dir().join(format!("tracc-pt-made-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let frames = 3;
        let seq = |n: usize, base: f64| (0..n).map(|i| base + i as f64).collect::<Vec<f64>>();
        // `transl` column-major: storage holds x0 x1 x2 y0 y1 y2 z0 z1 z2.
        let transl_col_major: Vec<f64> = (0..3)
            .flat_map(|c| (0..frames).map(move |r| (10 * r + c) as f64))
            .collect();
        let good = |betas: Storage| {
            vec![
                (
                    "global_orient",
                    Storage::F32,
                    [frames, 3],
                    [3, 1],
                    seq(3 * frames, 0.5),
                ),
                (
                    "body_pose",
                    Storage::F64,
                    [frames, 63],
                    [63, 1],
                    seq(63 * frames, 100.0),
                ),
                ("betas", betas, [frames, 10], [10, 1], seq(10 * frames, 7.0)),
                (
                    "transl",
                    Storage::F64,
                    [frames, 3],
                    [1, frames],
                    transl_col_major.clone(),
                ),
                ("unrelated", Storage::F32, [1, 1], [1, 1], vec![1.0]),
            ]
        };
        let path = dir.join("made.pt");
        write_checkpoint(&path, &good(Storage::F64));
        let m = read(&path, 25.0).unwrap();
        assert_eq!(m.fps, 25.0);
        assert_eq!(m.rotations_aa.len(), frames);
        assert_eq!(m.rotations_aa[2][0], [6.5, 7.5, 8.5]);
        assert_eq!(m.rotations_aa[1][1], [163.0, 164.0, 165.0]);
        assert_eq!(m.betas, seq(10, 7.0));
        for r in 0..frames {
            let r10 = (10 * r) as f64;
            assert_eq!(m.transl_m[r], [r10, r10 + 1.0, r10 + 2.0], "row {r}");
        }
        let ints = dir.join("ints.pt");
        write_checkpoint(&ints, &good(Storage::I64));
        let e = read(&ints, 30.0).unwrap_err().to_string();
        assert!(
            e.contains("ints.pt: `smpl_params_global.betas`: unsupported dtype I64"),
            "{e}"
        );
        let mut no_pose = good(Storage::F64);
        no_pose.remove(1);
        let lacking = dir.join("lacking.pt");
        write_checkpoint(&lacking, &no_pose);
        let e = read(&lacking, 30.0).unwrap_err().to_string();
        assert!(
            e.contains("lacking.pt: `smpl_params_global.body_pose`: missing")
                && e.contains("smpl_params_global.betas, smpl_params_global.global_orient"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn in_memory_tensors_are_validated_by_field() {
        let m = from_tensors("mem", 30.0, &tensors(4)).unwrap();
        assert_eq!(m.rotations_aa.len(), 4);
        // Values are 1000 × columns + the row-major index.
        assert_eq!(m.rotations_aa[1][0], [3003.0, 3004.0, 3005.0]);
        assert_eq!(m.rotations_aa[1][1][0], 63063.0);
        assert_eq!(m.rotations_aa[1][21][2], 63125.0);
        assert_eq!(m.rotations_aa[1][22], [0.0; 3]);
        assert_eq!(m.transl_m[2], [3006.0, 3007.0, 3008.0]);
        assert_eq!(m.betas, (10000..10010).map(f64::from).collect::<Vec<_>>());

        let mut bad = tensors(312);
        bad.insert(
            TRANSL.to_string(),
            F64Tensor {
                shape: vec![312, 2],
                values: vec![0.0; 624],
            },
        );
        let e = from_tensors("x.pt", 30.0, &bad).unwrap_err().to_string();
        assert_eq!(
            e,
            "x.pt: `smpl_params_global.transl`: shape [312, 2], expected (L, 3) with L = 312 as in \
             `smpl_params_global.body_pose`"
        );
        let mut short = tensors(5);
        short.insert(GLOBAL_ORIENT.to_string(), tensors(4)[GLOBAL_ORIENT].clone());
        let e = from_tensors("x.pt", 30.0, &short).unwrap_err().to_string();
        assert!(e.contains("global_orient") && e.contains("[4, 3]"), "{e}");
        let mut rank = tensors(3);
        rank.insert(
            BODY_POSE.to_string(),
            F64Tensor {
                shape: vec![3, 21, 3],
                values: vec![0.0; 189],
            },
        );
        let e = from_tensors("x.pt", 30.0, &rank).unwrap_err().to_string();
        assert!(
            e.contains("body_pose") && e.contains("expected (L, 63)"),
            "{e}"
        );
        let mut missing = tensors(3);
        missing.remove(BETAS);
        let e = from_tensors("x.pt", 30.0, &missing)
            .unwrap_err()
            .to_string();
        assert!(e.contains("betas") && e.contains("missing"), "{e}");
        let mut nan = tensors(3);
        if let Some(t) = nan.get_mut(BODY_POSE) {
            t.values[63 + 5] = f64::NAN;
        }
        let e = from_tensors("x.pt", 30.0, &nan).unwrap_err().to_string();
        assert!(
            e.contains("body_pose") && e.contains("frame 1, column 5"),
            "{e}"
        );
        let e = from_tensors("x.pt", -1.0, &tensors(3))
            .unwrap_err()
            .to_string();
        assert!(e.contains("fps"), "{e}");
        let empty = tensors(0);
        let e = from_tensors("x.pt", 30.0, &empty).unwrap_err().to_string();
        assert!(e.contains("L ≥ 1"), "{e}");
    }
}
