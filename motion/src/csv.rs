//! The 36-column G1 CSV exchanged by retargeting pipelines: no header, one row per frame,
//! comma-separated, metres and radians, world Z-up, root = pelvis. Columns 0–2 root x, y, z;
//! 3–6 root quaternion **x, y, z, w (scalar last)**; 7–35 the 29 joints in Unitree motor order.
//! The file carries no frame rate: it is given (30 fps by convention).
//!
//! Export writes Rust's shortest round-trip decimal of each value, so export → import gives back
//! exactly the same poses.

use std::fmt::Write as _;
use std::path::Path;

use g1_model::NUM_JOINTS;

use crate::{ContactRule, MotionError, Pose, Reference, format_error};

/// Columns of a row.
pub const COLUMNS: usize = 7 + NUM_JOINTS;

/// Parse CSV text into poses `(pelvis position, pelvis quaternion wxyz, joints)`.
pub fn parse(text: &str, name: &str) -> Result<Vec<Pose>, MotionError> {
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != COLUMNS {
            return Err(format_error(
                name,
                format!("line {}", i + 1),
                format!("expected {COLUMNS} columns, got {}", cells.len()),
            ));
        }
        let mut v = [0.0f64; COLUMNS];
        for (c, (cell, out)) in cells.iter().zip(v.iter_mut()).enumerate() {
            *out = cell.parse().map_err(|_| {
                format_error(
                    name,
                    format!("line {} column {c}", i + 1),
                    format!("`{cell}` is not a number"),
                )
            })?;
        }
        let mut q = [0.0; NUM_JOINTS];
        q.copy_from_slice(&v[7..]);
        // CSV quaternion is xyzw; tracc is wxyz.
        poses.push(([v[0], v[1], v[2]], [v[6], v[3], v[4], v[5]], q));
    }
    if poses.is_empty() {
        return Err(format_error(name, "frames", "the CSV has no rows"));
    }
    Ok(poses)
}

/// Read a CSV file at `fps` into a reference (contacts labelled by `rule`).
pub fn read(path: &Path, fps: f64, rule: ContactRule) -> Result<Reference, MotionError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| MotionError::Io {
        path: name.clone(),
        source,
    })?;
    Reference::from_poses(fps, &name, &parse(&text, &name)?, rule)
}

/// The CSV text of a reference.
pub fn to_csv(r: &Reference) -> String {
    let mut s = String::with_capacity(r.frames.len() * COLUMNS * 12);
    for f in &r.frames {
        let [w, x, y, z] = f.pelvis_quat_wxyz;
        let quat_xyzw = [x, y, z, w];
        let row = f
            .pelvis_in_world_m
            .iter()
            .chain(quat_xyzw.iter())
            .chain(f.q_rad.iter());
        for (k, v) in row.enumerate() {
            if k > 0 {
                s.push(',');
            }
            // Writing into a String cannot fail.
            let _ = write!(s, "{v}");
        }
        s.push('\n');
    }
    s
}

/// Write a reference as CSV.
pub fn write(r: &Reference, path: &Path) -> Result<(), MotionError> {
    std::fs::write(path, to_csv(r)).map_err(|source| MotionError::Io {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::squat;
    use proptest::prelude::*;

    #[test]
    fn export_import_round_trip_is_exact() {
        let r = Reference::from_poses(30.0, "squat", &squat(40), ContactRule::default()).unwrap();
        let text = to_csv(&r);
        assert_eq!(text.lines().count(), 40);
        assert_eq!(text.lines().next().unwrap().split(',').count(), 36);
        let back = Reference::from_poses(
            30.0,
            "squat",
            &parse(&text, "s.csv").unwrap(),
            ContactRule::default(),
        )
        .unwrap();
        for (a, b) in r.frames.iter().zip(&back.frames) {
            assert_eq!(a, b);
        }
    }

    #[test]
    fn bad_rows_are_named() {
        let e = parse("1,2,3\n", "short.csv").unwrap_err().to_string();
        assert!(
            e.contains("short.csv: line 1: expected 36 columns, got 3"),
            "{e}"
        );
        let mut row = vec!["0"; 36];
        row[10] = "abc";
        let e = parse(&row.join(","), "nan.csv").unwrap_err().to_string();
        assert!(e.contains("line 1 column 10") && e.contains("`abc`"), "{e}");
        assert!(
            parse("\n\n", "empty.csv")
                .unwrap_err()
                .to_string()
                .contains("no rows")
        );
    }

    proptest! {
        #[test]
        fn any_finite_row_round_trips(vals in proptest::collection::vec(-10.0f64..10.0, 36)) {
            let row: Vec<String> = vals.iter().map(|v| v.to_string()).collect();
            let poses = parse(&row.join(","), "p.csv").unwrap();
            let (p, q, j) = poses[0];
            prop_assert_eq!(p, [vals[0], vals[1], vals[2]]);
            prop_assert_eq!(q, [vals[6], vals[3], vals[4], vals[5]]);
            prop_assert_eq!(&j[..], &vals[7..]);
        }
    }
}
