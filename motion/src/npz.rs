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

use std::io::{Read, Seek};
use std::path::Path;

pub use crate::human::HumanMotion;
use crate::smpl::NUM_JOINTS;
use crate::{MotionError, format_error};

/// Most bytes one array of a motion `.npz` may hold: the real clip's largest is 0.1 MB, an
/// AMASS clip of 10 000 frames × 156 values 12 MB. Entries are read into memory up to this
/// before npyz parses them, so neither a deflate bomb nor a header's counts make it allocate
/// more.
pub const MAX_ARRAY_BYTES: u64 = 64 << 20;

/// A numeric array: its shape and its values in row-major order.
struct Array {
    shape: Vec<usize>,
    data: Vec<f64>,
}

/// The dimensions of an `.npy` header's `'shape'` tuple, if it reads as one.
fn header_shape(header: &[u8]) -> Option<Vec<u64>> {
    let text = std::str::from_utf8(header).ok()?;
    let at = text.find("'shape'").or_else(|| text.find("\"shape\""))?;
    let rest = text.get(at + 7..)?;
    let open = rest.find('(')?;
    let close = open + rest.get(open..)?.find(')')?;
    rest.get(open + 1..close)?
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| d.parse().ok())
        .collect()
}

/// Check an `.npy` entry's pre-header and shape against its size before npyz reads it: npyz
/// 0.9.1 allocates the header length the file states (up to 4 GiB, found by fuzzing) and
/// multiplies the dimensions unchecked (an overflow panic in debug builds). `None`: fine, or
/// npyz's to refuse (bad magic, unknown version, a shape that does not read).
fn npy_bounds(b: &[u8]) -> Option<String> {
    if b.get(..6) != Some(&b"\x93NUMPY"[..]) {
        return None;
    }
    let (len, at) = match b.get(6) {
        Some(1) => (
            usize::from(u16::from_le_bytes([*b.get(8)?, *b.get(9)?])),
            10,
        ),
        Some(2 | 3) => {
            let l = b.get(8..12)?;
            (u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as usize, 12)
        }
        _ => return None,
    };
    let Some(header) = b.get(at..at + len) else {
        return Some(format!(
            "a header of {len} bytes runs past the entry's {} bytes",
            b.len()
        ));
    };
    let data = (b.len() - at - len) as u64;
    let dims = header_shape(header)?;
    let elements = dims
        .iter()
        .filter(|&&d| d != 0)
        .try_fold(1u64, |p, &d| p.checked_mul(d));
    match elements {
        Some(n) if n <= data => None,
        _ => Some(format!(
            "shape {dims:?} is larger than the {data} data bytes the entry holds"
        )),
    }
}

fn array<R: Read + Seek>(
    archive: &mut npyz::npz::NpzArchive<R>,
    key: &str,
    name: &str,
) -> Result<Array, MotionError> {
    let err = |m: String| format_error(name, format!("`{key}`"), m);
    if !archive.array_names().any(|n| n == key) {
        return Err(err("missing".into()));
    }
    let bytes = {
        let entry = archive
            .zip_archive()
            .by_name(&npyz::npz::file_name_from_array_name(key))
            .map_err(|e| err(e.to_string()))?;
        let mut bytes = Vec::with_capacity(entry.size().min(MAX_ARRAY_BYTES) as usize);
        entry
            .take(MAX_ARRAY_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| err(e.to_string()))?;
        if bytes.len() as u64 > MAX_ARRAY_BYTES {
            return Err(err(format!(
                "more than {MAX_ARRAY_BYTES} bytes (not a motion clip's array)"
            )));
        }
        bytes
    };
    if let Some(m) = npy_bounds(&bytes) {
        return Err(err(m));
    }
    let file = npyz::NpyFile::new(&bytes[..]).map_err(|e| err(e.to_string()))?;
    let shape: Vec<usize> = file.shape().iter().map(|&d| d as usize).collect();
    let order = file.order();
    let descr = file.dtype().descr();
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
    // Bounded by the entry's size (`npy_bounds`), so the product does not overflow.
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
    let archive = npyz::npz::NpzArchive::open(path)
        .map_err(|e| format_error(&name, "archive", format!("not a readable .npz: {e}")))?;
    from_archive(archive, &name)
}

/// Like [`read`], from the file's bytes; `name` is used in errors.
pub fn from_bytes(bytes: &[u8], name: &str) -> Result<HumanMotion, MotionError> {
    let archive = npyz::npz::NpzArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| format_error(name, "archive", format!("not a readable .npz: {e}")))?;
    from_archive(archive, name)
}

fn from_archive<R: Read + Seek>(
    mut archive: npyz::npz::NpzArchive<R>,
    name: &str,
) -> Result<HumanMotion, MotionError> {
    let name = name.to_string();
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
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn reads_the_real_gvhmr_clip_and_its_column_major_translation() {
        let path = crate::shared_motion("tennis_hmr4d_results.npz");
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
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    #[cfg_attr(
        not(tracc_shared_motion),
        ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
    )]
    fn the_real_clip_cut_in_half_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("tracc-npz-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bytes = std::fs::read(crate::shared_motion("tennis_hmr4d_results.npz")).unwrap();
        let cut = dir.join("cut.npz");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let e = read(&cut).unwrap_err().to_string();
        assert!(e.contains("cut.npz"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
