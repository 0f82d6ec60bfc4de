//! AMASS-style `.npz` human motions: `poses` (L, 72: 24 SMPL joints × axis-angle, or L, 66 / 156
//! with only the first 22 / 24 used), `trans` (L, 3, pelvis translation, m), `betas` (shape
//! coefficients) and `mocap_framerate`. Arrays may be stored in C or Fortran order (GVHMR's export
//! stores `trans` column-major); both are read row-major here. Other keys are ignored.
//!
//! Exports that turn a Y-up motion Z-up by rotating `global_orient` and `trans` about the world
//! origin (as the `.npz` beside GVHMR's `.pt` in `shared/motion` was made) move the body by
//! R·j₀ − j₀, j₀ the pelvis rest position, because SMPL adds j₀ to `trans` unrotated: there
//! (0, +0.195, −0.252) m. Grounding removes the vertical part and scene alignment
//! ([`crate::align`]) the horizontal one; the `.pt` reader ([`crate::pt`]) has no such shift.

use std::path::Path;

pub use crate::human::HumanMotion;
use crate::smpl::NUM_JOINTS;
use crate::{MotionError, format_error};

/// A numeric array: its shape and its values in row-major order.
struct Array {
    shape: Vec<usize>,
    data: Vec<f64>,
}

fn array(
    archive: &mut npyz::npz::NpzArchive<std::io::BufReader<std::fs::File>>,
    key: &str,
    name: &str,
) -> Result<Array, MotionError> {
    let err = |m: String| format_error(name, format!("`{key}`"), m);
    let read = |archive: &mut npyz::npz::NpzArchive<_>| -> Result<Option<(Vec<usize>, npyz::Order, npyz::DType)>, MotionError> {
        Ok(archive
            .by_name(key)
            .map_err(|e| err(e.to_string()))?
            .map(|f| (f.shape().iter().map(|&d| d as usize).collect(), f.order(), f.dtype())))
    };
    let (shape, order, dtype) = read(archive)?.ok_or_else(|| err("missing".into()))?;
    let file = archive
        .by_name(key)
        .map_err(|e| err(e.to_string()))?
        .ok_or_else(|| err("missing".into()))?;
    let descr = dtype.descr();
    let raw: Vec<f64> = match descr.trim_matches('\'') {
        "<f4" => file
            .into_vec::<f32>()
            .map_err(|e| err(e.to_string()))?
            .into_iter()
            .map(f64::from)
            .collect(),
        "<f8" => file.into_vec::<f64>().map_err(|e| err(e.to_string()))?,
        "<i8" => file
            .into_vec::<i64>()
            .map_err(|e| err(e.to_string()))?
            .into_iter()
            .map(|v| v as f64)
            .collect(),
        "<i4" => file
            .into_vec::<i32>()
            .map_err(|e| err(e.to_string()))?
            .into_iter()
            .map(f64::from)
            .collect(),
        other => return Err(err(format!("unsupported dtype {other}"))),
    };
    let n: usize = shape.iter().product();
    if raw.len() != n {
        return Err(err(format!(
            "{} values for shape {shape:?} (truncated?)",
            raw.len()
        )));
    }
    let data = match (order, shape.as_slice()) {
        (npyz::Order::Fortran, [rows, cols]) => {
            // Column-major → row-major.
            let mut out = vec![0.0; n];
            for r in 0..*rows {
                for c in 0..*cols {
                    out[r * cols + c] = raw[c * rows + r];
                }
            }
            out
        }
        (npyz::Order::Fortran, s) if s.len() > 2 => {
            return Err(err(format!("Fortran-order array of rank {}", s.len())));
        }
        _ => raw,
    };
    Ok(Array { shape, data })
}

/// Read an AMASS-style `.npz`; bad files are refused naming the file and the key.
pub fn read(path: &Path) -> Result<HumanMotion, MotionError> {
    let name = path.display().to_string();
    let mut archive = npyz::npz::NpzArchive::open(path)
        .map_err(|e| format_error(&name, "archive", format!("not a readable .npz: {e}")))?;
    let poses = array(&mut archive, "poses", &name)?;
    let trans = array(&mut archive, "trans", &name)?;
    let betas = array(&mut archive, "betas", &name)?;
    let fps = array(&mut archive, "mocap_framerate", &name)?;
    let [frames, width] = poses.shape[..] else {
        return Err(format_error(
            &name,
            "`poses`",
            format!("shape {:?}, expected (L, 72)", poses.shape),
        ));
    };
    if width % 3 != 0 || width < 66 {
        return Err(format_error(
            &name,
            "`poses`",
            format!("shape {:?}: need at least 22 joints × 3", poses.shape),
        ));
    }
    if trans.shape != [frames, 3] {
        return Err(format_error(
            &name,
            "`trans`",
            format!(
                "shape {:?}, expected ({frames}, 3) to match `poses`",
                trans.shape
            ),
        ));
    }
    let fps = fps.data.first().copied().unwrap_or(0.0);
    if !(fps.is_finite() && fps > 0.0) {
        return Err(format_error(
            &name,
            "`mocap_framerate`",
            format!("{fps} is not a frame rate"),
        ));
    }
    if let Some(i) = poses
        .data
        .iter()
        .chain(&trans.data)
        .position(|x| !x.is_finite())
    {
        return Err(format_error(
            &name,
            "`poses`/`trans`",
            format!("non-finite value at flat index {i}"),
        ));
    }
    let joints = (width / 3).min(NUM_JOINTS);
    let rotations_aa = (0..frames)
        .map(|f| {
            core::array::from_fn(|j| {
                if j < joints {
                    let at = f * width + 3 * j;
                    [poses.data[at], poses.data[at + 1], poses.data[at + 2]]
                } else {
                    [0.0; 3]
                }
            })
        })
        .collect();
    let transl_m = (0..frames)
        .map(|f| {
            [
                trans.data[3 * f],
                trans.data[3 * f + 1],
                trans.data[3 * f + 2],
            ]
        })
        .collect();
    Ok(HumanMotion {
        fps,
        betas: betas.data,
        rotations_aa,
        transl_m,
        y_up: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smpl;

    #[test]
    fn reads_the_real_gvhmr_clip_and_its_column_major_translation() {
        let Some(path) = crate::shared_motion("tennis_hmr4d_results.npz") else {
            return;
        };
        let m = read(&path).unwrap();
        assert_eq!(m.rotations_aa.len(), 312);
        assert_eq!(m.fps, 30.0);
        assert_eq!(m.betas.len(), 10);
        // The values numpy reads for `trans[0]` and `trans[1]` (stored column-major).
        assert_eq!(m.transl_m[0], [0.0, 0.0, f64::from(1.340_856_1f32)]);
        assert!((m.transl_m[1][0] - 0.009_102_05).abs() < 1e-7);
        assert!((m.transl_m[1][1] - 0.021_641_95).abs() < 1e-7);
        // The translation moves smoothly (no scrambling across frames).
        for w in m.transl_m.windows(2) {
            let step: f64 = (0..3)
                .map(|k| (w[1][k] - w[0][k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(step < 0.2, "jump of {step} m between frames");
        }
        // This export is AMASS-style Z-up (`trans[0]` is (0, 0, 1.34)). After grounding from the
        // feet, the reconstructed person stands upright: head well above pelvis above feet, at a
        // human height.
        let frames: Vec<_> = m
            .rotations_aa
            .iter()
            .zip(&m.transl_m)
            .map(|(r, t)| smpl::forward(r, *t))
            .collect();
        let ground = smpl::ground_offset(&frames).unwrap();
        let f0 = &frames[0];
        let (head, pelvis, foot) = (
            f0[15][2] - ground,
            f0[0][2] - ground,
            f0[10][2].min(f0[11][2]) - ground,
        );
        eprintln!(
            "ground {ground:.3} m; frame 0 head {head:.3}, pelvis {pelvis:.3}, lowest toe {foot:.3}"
        );
        assert!((1.35..1.9).contains(&head), "head at {head} m");
        assert!((0.75..1.15).contains(&pelvis), "pelvis at {pelvis} m");
        assert!(foot.abs() < 0.1, "toes at {foot} m");
    }

    #[test]
    fn bad_files_are_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("tracc-npz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let junk = dir.join("junk.npz");
        std::fs::write(&junk, b"not a zip").unwrap();
        let e = read(&junk).unwrap_err().to_string();
        assert!(e.contains("junk.npz") && e.contains("archive"), "{e}");
        if let Some(real) = crate::shared_motion("tennis_hmr4d_results.npz") {
            let bytes = std::fs::read(real).unwrap();
            let cut = dir.join("cut.npz");
            std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
            let e = read(&cut).unwrap_err().to_string();
            assert!(e.contains("cut.npz"), "{e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
