//! The typed G1 tables against the fact sheets in `../shared/g1/` (compiled as ignored, with the
//! reason, when the folder is absent at build time: `build/test_data.rs`).

use g1_model::{BODIES, JOINTS};

fn csv(name: &str) -> Vec<Vec<String>> {
    let path = tracc_tests::shared_dir()
        .expect("the build found ../shared; it is gone")
        .join("g1")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // No quoted fields in the columns we compare precede a quoted one in joints.csv / bodies.csv.
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn nums(s: &str) -> Vec<f64> {
    s.split_whitespace()
        .map(|t| t.parse().expect("number"))
        .collect()
}

#[test]
#[cfg_attr(
    not(tracc_shared_g1),
    ignore = "../shared/g1/ (the G1 fact tables) is absent when this was built"
)]
fn joints_match_joints_csv() {
    let rows = csv("joints.csv");
    assert_eq!(rows.len(), JOINTS.len());
    for (row, j) in rows.iter().zip(&JOINTS) {
        assert_eq!(row[0].parse::<usize>().expect("index"), j.id.index());
        assert_eq!(row[1], j.name);
        assert_eq!(row[5], j.child_body);
        assert_eq!(nums(&row[6]), j.axis.vector().to_vec(), "{}", j.name);
        assert_eq!(
            row[7].parse::<f64>().expect("min"),
            j.range_rad.0,
            "{}",
            j.name
        );
        assert_eq!(
            row[8].parse::<f64>().expect("max"),
            j.range_rad.1,
            "{}",
            j.name
        );
        // g1_mjx prints 0.01017752004 where mjlab / BeyondMimic print 0.010177520 (used here).
        let armature: f64 = row[18].parse().expect("armature");
        assert!((armature - j.armature_kg_m2).abs() < 1e-10, "{}", j.name);
        assert_eq!(
            row[23].parse::<f64>().expect("effort"),
            j.effort_limit_nm,
            "{}",
            j.name
        );
    }
}

#[test]
#[cfg_attr(
    not(tracc_shared_g1),
    ignore = "../shared/g1/ (the G1 fact tables) is absent when this was built"
)]
fn gains_match_pd_gains_csv() {
    let rows = csv("pd_gains.csv");
    for (row, j) in rows.iter().zip(&JOINTS) {
        assert_eq!(row[1], j.name);
        let kp: f64 = row[11].parse().expect("kp");
        let kd: f64 = row[12].parse().expect("kd");
        let scale: f64 = row[15].parse().expect("scale");
        assert!((j.kp() - kp).abs() < 1e-5, "{}: {} vs {kp}", j.name, j.kp());
        assert!((j.kd() - kd).abs() < 1e-5, "{}", j.name);
        assert!((j.action_scale() - scale).abs() < 1e-5, "{}", j.name);
        assert_eq!(
            row[14].parse::<f64>().expect("vel"),
            j.velocity_limit_rad_s,
            "{}",
            j.name
        );
    }
}

#[test]
#[cfg_attr(
    not(tracc_shared_g1),
    ignore = "../shared/g1/ (the G1 fact tables) is absent when this was built"
)]
fn bodies_match_bodies_csv() {
    let rows = csv("bodies.csv");
    assert_eq!(rows.len(), BODIES.len());
    for (row, b) in rows.iter().zip(&BODIES) {
        assert_eq!(row[0], b.name);
        let parent = b.parent.map(|p| BODIES[p].name).unwrap_or("world");
        assert_eq!(row[1], parent);
        assert_eq!(nums(&row[2]), b.pos_in_parent_m.to_vec(), "{}", b.name);
        let quat = if row[3].trim().is_empty() {
            vec![1.0, 0.0, 0.0, 0.0]
        } else {
            nums(&row[3])
        };
        assert_eq!(quat, b.quat_in_parent_wxyz.to_vec(), "{}", b.name);
        assert_eq!(
            row[4].parse::<f64>().expect("mass"),
            b.mass_kg,
            "{}",
            b.name
        );
        assert_eq!(nums(&row[5]), b.com_in_body_m.to_vec(), "{}", b.name);
        assert_eq!(nums(&row[6]), b.inertia_frame_wxyz.to_vec(), "{}", b.name);
        assert_eq!(nums(&row[7]), b.diag_inertia_kg_m2.to_vec(), "{}", b.name);
    }
}
