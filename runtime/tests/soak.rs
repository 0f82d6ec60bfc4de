//! The fault soak, short: `runtime soak` for half a minute (one round: every fault kind once,
//! each in its own segment against the real-time shared-memory sim server). Every fault is
//! caught within its bound in ticks, every log is complete and replays bit for bit, nothing
//! panics; the table is printed and written as CSV. (`runtime soak --minutes 10` is the full
//! soak; README, "Faults and the soak".)

use std::process::Command;

#[test]
fn a_short_fault_soak_catches_every_fault_within_its_bound() {
    let dir = std::env::temp_dir().join(format!("tracc-soak-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_runtime"))
        .args(["soak", "--minutes", "0.5", "--seed", "11", "--out"])
        .arg(&dir)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("runtime soak");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("| fault | injected | caught | max ticks to damping | bound (ticks) |"),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(dir.join("soak.csv")).expect("soak.csv");
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(
        rows.len(),
        7,
        "six fault kinds and the robot side's watchdog: {csv}"
    );
    for r in &rows {
        let num = |i: usize| r[i].parse::<u64>().expect("a count");
        let (injected, caught, bound) = (num(1), num(2), num(4));
        assert!(injected >= 1, "{r:?}");
        assert_eq!(caught, injected, "{r:?}");
        assert!(num(3) <= bound, "{r:?}");
    }
    let n = csv_segments(&dir);
    assert!(n >= 6, "{n} segments");
    assert!(
        stdout.contains(&format!("logs complete {n}/{n}, replayed bit-exactly {n}/{n}, panics 0, damping before the fault 0")),
        "{stdout}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn csv_segments(dir: &std::path::Path) -> usize {
    std::fs::read_to_string(dir.join("segments.csv"))
        .expect("segments.csv")
        .lines()
        .count()
        - 1
}
