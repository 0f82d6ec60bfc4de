//! The seeded fuzz pass of every decoder that takes a file or a message (issue 14): the
//! built-in engine of `tracc_tests::fuzz` from a fixed seed, a few thousand executions per
//! decoder over seeds built in code (so the pass needs no data beside the repository), plus the
//! real files where present, and one regression test per crash the fuzzing found (its minimised
//! input as bytes). `cargo xtask fuzz` runs the same targets for longer (libFuzzer where the
//! toolchain allows). `TRACC_FUZZ_EXECS` overrides the executions per decoder.

use tracc_tests::fuzz::{self, Config, TARGETS, TrackingAlloc};

#[global_allocator]
static ALLOC: TrackingAlloc = TrackingAlloc;

/// Seed of the mutation stream: the pass is the same on every run.
const SEED: u64 = 14;

fn execs(default: u64) -> u64 {
    std::env::var("TRACC_FUZZ_EXECS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn pass(name: &str, cfg: Config) -> fuzz::Report {
    let target = fuzz::target(name).expect("a target of that name");
    let report = fuzz::fuzz(target, &cfg);
    eprintln!(
        "{name}: {} executions in {:.2} s ({:.0}/s), corpus {}, {} outcome classes, slowest {:.1} ms, {} crashes",
        report.execs,
        report.elapsed.as_secs_f64(),
        report.execs_per_s(),
        report.corpus,
        report.outcomes,
        report.slowest.as_secs_f64() * 1e3,
        report.crashes.len()
    );
    let described: Vec<String> = report
        .crashes
        .iter()
        .map(|c| {
            format!(
                "{}\n  minimised input ({} bytes): {}",
                c.failure,
                c.minimised.len(),
                fuzz::escape(&c.minimised[..c.minimised.len().min(2000)])
            )
        })
        .collect();
    assert!(
        described.is_empty(),
        "{name}: {} crash(es):\n{}",
        described.len(),
        described.join("\n")
    );
    report
}

fn seeded(name: &str) {
    let report = pass(name, Config::execs(SEED, execs(10_000)));
    let (accepted, seeds) = report.seeds_accepted;
    assert_eq!(
        accepted, seeds,
        "{name}: every seed built in code must decode"
    );
    assert!(
        report.outcomes >= 2,
        "{name}: the mutants never reached an error path"
    );
}

/// One seeded pass per target, named after it.
mod seeded_pass {
    macro_rules! seeded {
        ($($name:ident),* $(,)?) => {
            $(
                #[test]
                fn $name() {
                    super::seeded(stringify!($name));
                }
            )*
            /// The names above, to check against the target list.
            pub const NAMES: &[&str] = &[$(stringify!($name)),*];
        };
    }
    seeded!(
        tick_log,
        reference,
        g1_csv,
        bvh,
        gvhmr_pt,
        amass_npz,
        onnx_metadata,
        checkpoint,
        task_spec,
        low_state,
        low_cmd,
        dds_frames,
        shm_slots,
        g1_names,
    );
}

#[test]
fn every_target_has_a_seeded_pass_and_the_engine_catches_panics_and_huge_allocations() {
    let mut names: Vec<&str> = TARGETS.iter().map(|t| t.name).collect();
    let mut tested = seeded_pass::NAMES.to_vec();
    names.sort_unstable();
    tested.sort_unstable();
    assert_eq!(names, tested);
    assert!(
        fuzz::allocations_tracked(),
        "the tracking allocator is installed"
    );
    // The harness itself: a target that panics on a byte and one that allocates without
    // bound are crashes with a minimised input; the default hook is back afterwards.
    fn panics(data: &[u8]) -> fuzz::Outcome {
        if data.contains(&b'!') {
            panic!("bang");
        }
        fuzz::Outcome::OK
    }
    fn allocates(data: &[u8]) -> fuzz::Outcome {
        if data.first() == Some(&b'A') {
            let big = std::hint::black_box(Vec::<u8>::with_capacity(fuzz::MAX_ALLOC_BYTES + 1));
            drop(big);
        }
        fuzz::Outcome::OK
    }
    fn seeds() -> Vec<Vec<u8>> {
        vec![b"hello world!".to_vec(), b"Abc".to_vec()]
    }
    for (run, kind) in [
        (panics as fn(&[u8]) -> fuzz::Outcome, "panic"),
        (allocates, "allocation"),
    ] {
        let t = fuzz::Target {
            name: "self-test",
            decoder: "none",
            run,
            seeds,
            real_seeds: |_| Vec::new(),
            dictionary: &[],
        };
        let r = fuzz::fuzz(&t, &Config::execs(1, 50));
        assert_eq!(r.crashes.len(), 1, "{kind}: {:?}", r.crashes);
        let c = &r.crashes[0];
        assert_eq!(c.failure.kind, kind);
        assert_eq!(
            c.minimised.len(),
            1,
            "minimised to one byte: {:?}",
            c.minimised
        );
    }
}

fn real(name: &str, execs_default: u64) {
    let target = fuzz::target(name).expect("target");
    let shared = tracc_tests::shared_dir();
    let files = (target.real_seeds)(shared.as_deref());
    assert!(
        !files.is_empty(),
        "{name}: the real files were present at build time"
    );
    let mut cfg = Config::execs(SEED, execs(execs_default));
    cfg.extra_seeds = files.into_iter().map(|(_, bytes)| bytes).collect();
    let report = pass(name, cfg);
    let (accepted, seeds) = report.seeds_accepted;
    assert!(accepted >= 1, "{name}: {accepted} of {seeds} seeds decode");
}

#[test]
#[cfg_attr(
    not(tracc_shared_motion),
    ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
)]
fn the_real_gvhmr_pt_seeds_its_decoder() {
    real("gvhmr_pt", 60);
}

#[test]
#[cfg_attr(
    not(tracc_shared_motion),
    ignore = "../shared/motion/ (the real GVHMR clip) is absent when this was built"
)]
fn the_real_npz_seeds_its_decoder() {
    real("amass_npz", 60);
}

#[test]
#[cfg_attr(
    not(tracc_bvh_fixture),
    ignore = "the bvh_anim 0.4.0 test clip is not in the cargo registry (nor TRACC_BVH_FIXTURE)"
)]
fn the_real_bvh_clip_seeds_its_decoder() {
    real("bvh", 150);
}

#[test]
#[cfg_attr(
    not(tracc_shared_g1),
    ignore = "../shared/g1/ (the G1 fact tables) is absent when this was built"
)]
fn real_csv_tables_seed_the_g1_csv_decoder() {
    real("g1_csv", 400);
}

// ------------------------------------------------------------ regressions: crashes found

/// A crash input must now run through its target without failing.
fn survives(name: &str, input: &[u8]) -> fuzz::Outcome {
    let target = fuzz::target(name).expect("target");
    match fuzz::execute(target, input) {
        Ok(outcome) => outcome,
        Err(f) => panic!("{name}: {f}"),
    }
}

/// A zip archive of stored entries (what `numpy.savez` writes).
fn zip_of(entries: &[(&str, &[u8])]) -> Vec<u8> {
    use std::io::Write;
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, bytes) in entries {
        zip.start_file(*name, stored).expect("zip entry");
        zip.write_all(bytes).expect("zip data");
    }
    zip.finish().expect("zip archive").into_inner()
}

/// Found by the seeded pass: a reference file whose body holds a NaN (checksum intact) was
/// accepted, and the tracker and the runtime sampled NaN targets from it.
#[test]
fn regression_reference_file_with_a_nan_is_refused_by_frame_and_field() {
    let poses: Vec<motion::Pose> = (0..3)
        .map(|k| {
            (
                [0.0, 0.0, 0.78],
                [1.0, 0.0, 0.0, 0.0],
                [0.01 * k as f64; g1_model::NUM_JOINTS],
            )
        })
        .collect();
    let mut r =
        motion::Reference::from_poses(30.0, "x", &poses, motion::ContactRule::default()).unwrap();
    r.frames[1].dq_rad_s[4] = f64::NAN;
    let bytes = r.to_bytes().unwrap();
    let e = motion::Reference::from_bytes(&bytes, "nan.ref")
        .unwrap_err()
        .to_string();
    assert_eq!(e, "nan.ref: frame 1: non-finite value in `dq_rad_s`");
    assert!(!survives("reference", &bytes).accepted);
}

/// Found by the seeded pass: `CHANNELS 4294967296` made bvh_anim reserve 64 GB and abort the
/// process (no `catch_unwind` survives an allocation failure).
#[test]
fn regression_bvh_channel_count_beyond_six_is_refused_by_line() {
    let input = b"HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 4294967296 Zrotation\n}\n";
    let e = motion::bvh::Skeleton::parse(input, "c.bvh")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("c.bvh: line 5: `CHANNELS 4294967296` with 1 channels listed"),
        "{e}"
    );
    assert!(!survives("bvh", input).accepted);
    // The count split from the keyword at `:`, as bvh_anim splits it, and a count that does
    // not match the channels listed.
    for bad in [
        &b"CHANNELS:4294967296 Zrotation"[..],
        b"CHANNELS 2 Zrotation",
    ] {
        let mut text = b"HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  ".to_vec();
        text.extend_from_slice(bad);
        text.extend_from_slice(b"\n}\n");
        let e = motion::bvh::Skeleton::parse(&text, "c.bvh")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.bvh: line 5: `CHANNELS"), "{e}");
    }
}

/// Found with the channel count: `Frames: 99999999999` made bvh_anim reserve the values of
/// every declared frame before reading any (a terabyte here), and a count whose product with
/// the channels overflows made it panic.
#[test]
fn regression_bvh_frame_count_the_file_does_not_hold_is_refused() {
    for frames in ["99999999999", "18446744073709551615"] {
        let input = format!(
            "HIERARCHY\nROOT Hips\n{{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n\
             }}\nMOTION\nFrames: {frames}\nFrame Time: 0.033333\n0 95 0\n"
        );
        let e = motion::bvh::Skeleton::parse(input.as_bytes(), "f.bvh")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!(
                "f.bvh: MOTION: `Frames: {frames}` (line 8) × 3 channels"
            )) && e.contains("holds 3 values (truncated file?)"),
            "{e}"
        );
        assert!(!survives("bvh", input.as_bytes()).accepted);
    }
}

/// Found by the seeded pass: an `.npy` entry of version 2 whose header length field reads
/// 662 MB (npyz allocates the stated length before reading it).
#[test]
fn regression_npz_header_longer_than_its_entry_is_refused() {
    let mut poses = b"\x93NUMPY\x02\x00v\x00{'".to_vec();
    poses.extend_from_slice(b"descr': '<f8', 'fortran_order': False, 'shape': (2, 72), }\n");
    let npz = zip_of(&[("poses.npy", &poses)]);
    let e = motion::npz::from_bytes(&npz, "h.npz")
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        format!(
            "h.npz: `poses`: a header of 662372470 bytes runs past the entry's {} bytes",
            poses.len()
        )
    );
    assert!(!survives("amass_npz", &npz).accepted);
}
