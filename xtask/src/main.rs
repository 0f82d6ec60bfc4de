//! `cargo xtask <command>`: everything a fresh machine needs, in the project's own files.
//!
//! - `setup`: install what is missing, idempotently: libclang (apt) for bindgen; the Debian
//!   packages the tests and the renderer need (apt: headless GL `libegl1 libegl-mesa0
//!   libgl1-mesa-dri libosmesa6`, `ffmpeg`, `chromium chromium-driver fonts-dejavu-core` for
//!   the HTML player's browser test); three.js (`three@0.170.0`, the HTML player's 3-D
//!   library) from the npm registry, sha512- and sha256-pinned, into `.deps/three-0.170.0/`;
//!   and from
//!   sha256-pinned PyPI wheels, unpacked (never imported) into `.deps/`: MuJoCo
//!   (`mujoco-core==4.0.1`), ONNX Runtime (`onnxruntime==1.31.1`) and the CPU part of libtorch
//!   (`torch==2.13.0` plus the two small CUDA runtime libraries `libtorch_cpu` links).
//!   `setup --cuda` unpacks the CUDA build instead (the same wheel's `libtorch_cuda` and the
//!   pinned `nvidia-*` wheels it links), for `--device cuda`; a later plain `setup` keeps it.
//! - `demo`: setup, then the main job on its embedded default (`trainer demo`).
//! - `test`: setup, then format check, clippy (`-D warnings`), the whole test suite and the docs.
//! - `bench`: setup plus the Python peers (`mujoco==4.0.1`, `mink`, `daqp` in a venv under
//!   `.deps/`), then `trainer bench-sim`, `trainer bench-retarget`, `trainer bench-train`
//!   (training throughput at 1 and 2 threads and where an iteration's time goes), `trainer
//!   bench-render` (offscreen drawing and the video encoders), the policy inference
//!   benchmark (`cargo bench --bench policy`) and `runtime bench` (tick compute, shared-memory
//!   round trip, 60 s of 30 Hz loop jitter).
//! - `fuzz`: setup, then every decoder that takes a file or a message fuzzed for a bounded
//!   time, with libFuzzer (cargo-fuzz, nightly) or the built-in engine (module `fuzz`).

mod fuzz;

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};

/// A pinned wheel from PyPI.
struct Wheel {
    requirement: &'static str,
    file: &'static str,
    sha256: &'static str,
}

const MUJOCO_VERSION: &str = "4.0.1";

/// A native library unpacked from pinned wheels into `.deps/<folder>`.
struct Dep {
    /// Folder under `.deps/`.
    folder: &'static str,
    /// What it is, for messages.
    what: &'static str,
    wheels: &'static [Wheel],
    /// (wheel index, member, destination under the folder). A member ending in `/` is a prefix
    /// whose files go below the destination folder; any other member is one file.
    members: &'static [(usize, &'static str, &'static str)],
    /// (link under the folder, its target) symlinks to make.
    symlinks: &'static [(&'static str, &'static str)],
    /// (file under the folder, contents) to write.
    files: &'static [(&'static str, &'static str)],
}

const MUJOCO: Dep = Dep {
    folder: "mujoco-4.0.1",
    what: "MuJoCo 4.0.1",
    wheels: &[Wheel {
        requirement: "mujoco-core==4.0.1",
        file: "mujoco_core-4.0.1-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
        sha256: "be28c0c7587347ef996b4de0487264e9da296282082b092bae211a9163e9aed6",
    }],
    members: &[
        (0, "mujoco/include/", "include"),
        (0, "mujoco/libmujoco.so.4.0.1", "lib/libmujoco.so.4.0.1"),
    ],
    // No libmujoco.so ships: make the link-time name.
    symlinks: &[("lib/libmujoco.so", "libmujoco.so.4.0.1")],
    files: &[],
};

const ONNXRUNTIME: Dep = Dep {
    folder: "onnxruntime-1.31.1",
    what: "ONNX Runtime 1.31.1",
    wheels: &[Wheel {
        requirement: "onnxruntime==1.31.1",
        file: "onnxruntime-1.31.1-cp311-cp311-manylinux_2_28_x86_64.whl",
        sha256: "5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f",
    }],
    members: &[
        (
            0,
            "onnxruntime/capi/libonnxruntime.so.1.31.1",
            "lib/libonnxruntime.so.1.31.1",
        ),
        (
            0,
            "onnxruntime/capi/libonnxruntime_providers_shared.so",
            "lib/libonnxruntime_providers_shared.so",
        ),
    ],
    symlinks: &[
        ("lib/libonnxruntime.so", "libonnxruntime.so.1.31.1"),
        ("lib/libonnxruntime.so.1", "libonnxruntime.so.1.31.1"),
    ],
    files: &[],
};

/// The wheels both libtorch builds come from: `torch` itself and the two CUDA runtime
/// libraries `libtorch_cpu` links even on CPU-only use.
const TORCH_WHEEL: Wheel = Wheel {
    requirement: "torch==2.13.0",
    file: "torch-2.13.0-cp311-cp311-manylinux_2_28_x86_64.whl",
    sha256: "60fcdcb2f3876e21146cb4524ef06397d727ca9ad5f020818547e25075fe3cb7",
};
const CUDA_RUNTIME_WHEEL: Wheel = Wheel {
    requirement: "nvidia-cuda-runtime==13.0.96",
    file: "nvidia_cuda_runtime-13.0.96-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
    sha256: "7f82250d7782aa23b6cfe765ecc7db554bd3c2870c43f3d1821f1d18aebf0548",
};
const CUDA_CUPTI_WHEEL: Wheel = Wheel {
    requirement: "nvidia-cuda-cupti==13.0.85",
    file: "nvidia_cuda_cupti-13.0.85-py3-none-manylinux_2_25_x86_64.whl",
    sha256: "4eb01c08e859bf924d222250d2e8f8b8ff6d3db4721288cf35d14252a4d933c8",
};

const LIBTORCH: Dep = Dep {
    folder: "libtorch-2.13.0",
    what: "libtorch 2.13.0 (CPU)",
    wheels: &[TORCH_WHEEL, CUDA_RUNTIME_WHEEL, CUDA_CUPTI_WHEEL],
    members: &[
        (0, "torch/include/", "include"),
        (0, "torch/lib/libtorch_cpu.so", "lib/libtorch_cpu.so"),
        (0, "torch/lib/libtorch.so", "lib/libtorch.so"),
        (0, "torch/lib/libc10.so", "lib/libc10.so"),
        (0, "torch/lib/libgomp.so.1", "lib/libgomp.so.1"),
        // libtorch_cpu links these even on CPU-only use.
        (1, "nvidia/cu13/lib/libcudart.so.13", "lib/libcudart.so.13"),
        (2, "nvidia/cu13/lib/libcupti.so.13", "lib/libcupti.so.13"),
    ],
    symlinks: &[],
    // torch-sys checks this file against the version it was written for.
    files: &[("build-version", "2.13.0\n")],
};

/// `setup --cuda`: the CUDA build of the same libtorch, into the same folder (so `LIBTORCH`
/// and the rpath do not change): [`LIBTORCH`]'s wheels and files plus `libtorch_cuda` and the
/// libraries it links (readelf's NEEDED closure of `libtorch_cuda.so`, `libtorch_cuda_linalg.so`
/// and `libtorch_nvshmem.so`, checked here) and those it opens at run time (cuDNN's sub-libraries,
/// NVRTC's builtins, NVSHMEM's bootstrap plugins), from the `nvidia-*` wheels `torch==2.13.0`
/// requires, at the versions pip resolves for it. About 3 GB unpacked; the GPU driver
/// (`libcuda.so`) comes from the machine.
const LIBTORCH_CUDA: Dep = Dep {
    folder: "libtorch-2.13.0",
    what: "libtorch 2.13.0 (CUDA 13)",
    wheels: &[
        TORCH_WHEEL,
        CUDA_RUNTIME_WHEEL,
        CUDA_CUPTI_WHEEL,
        Wheel {
            requirement: "nvidia-cublas==13.1.1.3",
            file: "nvidia_cublas-13.1.1.3-py3-none-manylinux_2_27_x86_64.whl",
            sha256: "37936a16db8fe4ac1f065c2139360608a543a09275cb1a1af612e08cfa065436",
        },
        Wheel {
            requirement: "nvidia-cudnn-cu13==9.20.0.48",
            file: "nvidia_cudnn_cu13-9.20.0.48-py3-none-manylinux_2_27_x86_64.whl",
            sha256: "0c45dd8eeb50b603f07995b1b300c62ffe6a1980482b82b3bcf94a4ca9d49304",
        },
        Wheel {
            requirement: "nvidia-cufft==12.0.0.61",
            file: "nvidia_cufft-12.0.0.61-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
            sha256: "6c44f692dce8fd5ffd3e3df134b6cdb9c2f72d99cf40b62c32dde45eea9ddad3",
        },
        Wheel {
            requirement: "nvidia-cufile==1.15.1.6",
            file: "nvidia_cufile-1.15.1.6-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
            sha256: "08a3ecefae5a01c7f5117351c64f17c7c62efa5fffdbe24fc7d298da19cd0b44",
        },
        Wheel {
            requirement: "nvidia-curand==10.4.0.35",
            file: "nvidia_curand-10.4.0.35-py3-none-manylinux_2_27_x86_64.whl",
            sha256: "1aee33a5da6e1db083fe2b90082def8915f30f3248d5896bcec36a579d941bfc",
        },
        Wheel {
            requirement: "nvidia-cusolver==12.0.4.66",
            file: "nvidia_cusolver-12.0.4.66-py3-none-manylinux_2_27_x86_64.whl",
            sha256: "0a759da5dea5c0ea10fd307de75cdeb59e7ea4fcb8add0924859b944babf1112",
        },
        Wheel {
            requirement: "nvidia-cusparse==12.6.3.3",
            file: "nvidia_cusparse-12.6.3.3-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
            sha256: "2b3c89c88d01ee0e477cb7f82ef60a11a4bcd57b6b87c33f789350b59759360b",
        },
        Wheel {
            requirement: "nvidia-cusparselt-cu13==0.8.1",
            file: "nvidia_cusparselt_cu13-0.8.1-py3-none-manylinux2014_x86_64.whl",
            sha256: "786ce87568c303fadb5afcc7102d454cd3040d75f6f8626f5db460d1871f4dd0",
        },
        Wheel {
            requirement: "nvidia-nccl-cu13==2.29.7",
            file: "nvidia_nccl_cu13-2.29.7-py3-none-manylinux_2_18_x86_64.whl",
            sha256: "edd81538446786ec3b73972543e53bb43bcaf0bfc8ef76cb679fcc390ffe136d",
        },
        Wheel {
            requirement: "nvidia-nvjitlink==13.5.79",
            file: "nvidia_nvjitlink-13.5.79-py3-none-manylinux2010_x86_64.manylinux_2_12_x86_64.whl",
            sha256: "a5921ccc7a3b110952e60bfac6b4886d296f526d51c07beeef7e51113651dcf0",
        },
        Wheel {
            requirement: "nvidia-cuda-nvrtc==13.0.88",
            file: "nvidia_cuda_nvrtc-13.0.88-py3-none-manylinux2010_x86_64.manylinux_2_12_x86_64.whl",
            sha256: "ad9b6d2ead2435f11cbb6868809d2adeeee302e9bb94bcf0539c7a40d80e8575",
        },
        Wheel {
            requirement: "nvidia-nvshmem-cu13==3.4.5",
            file: "nvidia_nvshmem_cu13-3.4.5-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl",
            sha256: "290f0a2ee94c9f3687a02502f3b9299a9f9fe826e6d0287ee18482e78d495b80",
        },
    ],
    members: &[
        (0, "torch/include/", "include"),
        (0, "torch/lib/libtorch_cpu.so", "lib/libtorch_cpu.so"),
        (0, "torch/lib/libtorch.so", "lib/libtorch.so"),
        (0, "torch/lib/libc10.so", "lib/libc10.so"),
        (0, "torch/lib/libgomp.so.1", "lib/libgomp.so.1"),
        (1, "nvidia/cu13/lib/libcudart.so.13", "lib/libcudart.so.13"),
        (2, "nvidia/cu13/lib/libcupti.so.13", "lib/libcupti.so.13"),
        (0, "torch/lib/libtorch_cuda.so", "lib/libtorch_cuda.so"),
        (
            0,
            "torch/lib/libtorch_cuda_linalg.so",
            "lib/libtorch_cuda_linalg.so",
        ),
        (0, "torch/lib/libc10_cuda.so", "lib/libc10_cuda.so"),
        (
            0,
            "torch/lib/libtorch_nvshmem.so",
            "lib/libtorch_nvshmem.so",
        ),
        (0, "torch/lib/libcaffe2_nvrtc.so", "lib/libcaffe2_nvrtc.so"),
        (3, "nvidia/cu13/lib/libcublas.so.13", "lib/libcublas.so.13"),
        (
            3,
            "nvidia/cu13/lib/libcublasLt.so.13",
            "lib/libcublasLt.so.13",
        ),
        (4, "nvidia/cudnn/lib/", "lib"),
        (5, "nvidia/cu13/lib/libcufft.so.12", "lib/libcufft.so.12"),
        (6, "nvidia/cu13/lib/libcufile.so.0", "lib/libcufile.so.0"),
        (7, "nvidia/cu13/lib/libcurand.so.10", "lib/libcurand.so.10"),
        (
            8,
            "nvidia/cu13/lib/libcusolver.so.12",
            "lib/libcusolver.so.12",
        ),
        (
            9,
            "nvidia/cu13/lib/libcusparse.so.12",
            "lib/libcusparse.so.12",
        ),
        (
            10,
            "nvidia/cusparselt/lib/libcusparseLt.so.0",
            "lib/libcusparseLt.so.0",
        ),
        (11, "nvidia/nccl/lib/libnccl.so.2", "lib/libnccl.so.2"),
        (
            12,
            "nvidia/cu13/lib/libnvJitLink.so.13",
            "lib/libnvJitLink.so.13",
        ),
        (13, "nvidia/cu13/lib/libnvrtc.so.13", "lib/libnvrtc.so.13"),
        (
            13,
            "nvidia/cu13/lib/libnvrtc-builtins.so.13.0",
            "lib/libnvrtc-builtins.so.13.0",
        ),
        (14, "nvidia/nvshmem/lib/", "lib"),
    ],
    symlinks: &[],
    files: &[("build-version", "2.13.0\n")],
};

/// Python peers for the benchmarks: the simulation (same MuJoCo version) and retargeting
/// (`mink`, the differential IK GMR uses, with the `daqp` QP solver).
/// `torch==2.13.0` is the PyTorch peer of `bench-train`'s PPO update (the same libtorch as
/// ours; pip brings its CUDA wheels, unused on a CPU).
const PEER_REQUIREMENTS: &[&str] = &[
    "mujoco==4.0.1",
    "numpy",
    "mink==1.3.0",
    "daqp==0.11.0",
    "torch==2.13.0",
    // `mujoco.Renderer`'s EGL context (`MUJOCO_GL=egl`), the peer of `bench-render`.
    "PyOpenGL==3.1.9",
];

/// The demo's end: drive the pipeline's exported unified policy in the runtime's simulated
/// loop (τ* from the file, the task spec's scene, the episode the trainer's evaluation
/// starts first), judge the run from its log, and replay the log bit for bit.
fn demo_runtime(root: &Path, task: &str) -> Result<()> {
    let out = root.join("out/demo");
    let (policy, reference) = (
        out.join("pipeline/unified.onnx"),
        out.join("pipeline/reference.ref"),
    );
    if !policy.is_file() || !reference.is_file() {
        println!(
            "xtask demo: no exported policy (the pipeline did not run); the runtime step is skipped"
        );
        return Ok(());
    }
    let log = out.join("unified.log");
    let (p, r, l) = (
        policy.to_string_lossy().into_owned(),
        reference.to_string_lossy().into_owned(),
        log.to_string_lossy().into_owned(),
    );
    let runtime = ["run", "--release", "--package", "runtime", "--"];
    let mut run = runtime.to_vec();
    run.extend([
        "--backend",
        "sim",
        "--spec",
        task,
        "--policy",
        &p,
        "--reference",
        &r,
        "--log",
        &l,
    ]);
    cargo(root, &run, &[])?;
    let mut eval = runtime.to_vec();
    eval.extend(["eval", &l, "--spec", task]);
    cargo(root, &eval, &[])?;
    // The replay also writes the run as the interactive player, and the log is drawn into a
    // video: what the runtime did, beside the pipeline's report, clip and player.
    let html = out.join("unified-run.html").to_string_lossy().into_owned();
    let drawn = out.join("unified-run").to_string_lossy().into_owned();
    let mut replay = runtime.to_vec();
    replay.extend([
        "replay",
        &l,
        "--policy",
        &p,
        "--reference",
        &r,
        "--spec",
        task,
        "--html",
        &html,
    ]);
    cargo(root, &replay, &[])?;
    let mut render = runtime.to_vec();
    render.extend([
        "render",
        &l,
        "--reference",
        &r,
        "--spec",
        task,
        "--out",
        &drawn,
    ]);
    cargo(root, &render, &[])
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = repo_root()?;
    let (cmd, rest) = match args.split_first() {
        Some((c, r)) => (c.as_str(), r),
        None => ("help", &[][..]),
    };
    match cmd {
        "setup" => {
            if let Some(bad) = rest.iter().find(|a| a.as_str() != "--cuda") {
                bail!("setup: unknown argument `{bad}` (only --cuda)");
            }
            setup(&root, rest.iter().any(|a| a == "--cuda"))
        }
        "demo" => {
            setup(&root, false)?;
            cargo(
                &root,
                &["run", "--release", "--package", "trainer", "--", "demo"],
                rest,
            )?;
            // The runtime step follows the demo's `--task` (default box-jump).
            let task = rest
                .iter()
                .position(|a| a == "--task")
                .and_then(|i| rest.get(i + 1))
                .map_or("box-jump", String::as_str);
            demo_runtime(&root, task)
        }
        "test" => {
            setup(&root, false)?;
            test(&root, rest)
        }
        "fuzz" => {
            setup(&root, false)?;
            fuzz::fuzz(&root, rest)
        }
        "bench" => {
            setup(&root, false)?;
            let python = peer_python(&root)?;
            let python = python.to_string_lossy().into_owned();
            let with_peer = ["--python", python.as_str()];
            for (bench, args, extra) in [
                ("bench-sim", &with_peer[..], rest),
                ("bench-retarget", &with_peer[..], &[][..]),
                ("bench-train", &with_peer[..], &[][..]),
                ("bench-render", &with_peer[..], &[][..]),
            ] {
                let mut cmd = vec!["run", "--release", "--package", "trainer", "--", bench];
                cmd.extend_from_slice(args);
                cargo(&root, &cmd, extra)?;
            }
            cargo(
                &root,
                &["bench", "--package", "trainer", "--bench", "policy"],
                &[],
            )?;
            cargo(
                &root,
                &[
                    "run",
                    "--release",
                    "--package",
                    "runtime",
                    "--",
                    "bench",
                    "--seconds",
                    "60",
                ],
                &[],
            )
        }
        _ => {
            eprintln!(
                "usage: cargo xtask <setup|demo|test|bench|fuzz> [args]\n\
                 \n  setup   install libclang, GL, ffmpeg, Chromium (apt); three.js (npm), MuJoCo {MUJOCO_VERSION},\
                 \n          ONNX Runtime, libtorch into .deps/\
                 \n          (--cuda: the CUDA 13 build of libtorch and its NVIDIA libraries, about 3 GB)\
                 \n  demo    setup, then run the main job on the embedded default\
                 \n  test    setup, then fmt --check, clippy -D warnings, cargo test, cargo doc\
                 \n  bench   setup + Python peer, then the simulation and policy benchmarks\
                 \n  fuzz    setup, then fuzz every decoder [--seconds N per decoder, default 60]\
                 \n          [--engine libfuzzer|builtin] [--target NAME]... (fuzz/, README Fuzzing)"
            );
            if cmd == "help" || cmd == "--help" {
                Ok(())
            } else {
                bail!("unknown command `{cmd}`")
            }
        }
    }
}

fn repo_root() -> Result<PathBuf> {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    manifest
        .parent()
        .map(Path::to_path_buf)
        .context("xtask manifest has no parent directory")
}

fn run(cmd: &mut Command) -> Result<()> {
    let shown = format!("{cmd:?}");
    let status = cmd
        .status()
        .with_context(|| format!("cannot start {shown}"))?;
    if !status.success() {
        bail!("{shown} failed with {status}");
    }
    Ok(())
}

fn cargo(root: &Path, args: &[&str], extra: &[String]) -> Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    run(Command::new(cargo).current_dir(root).args(args).args(extra))
}

fn test(root: &Path, extra: &[String]) -> Result<()> {
    cargo(root, &["fmt", "--all", "--check"], &[])?;
    // The G1 tables, the contract, the HAL core and the controller core must build without std.
    for package in ["g1-model", "hal", "runtime"] {
        cargo(
            root,
            &[
                "build",
                "--quiet",
                "--package",
                package,
                "--no-default-features",
            ],
            &[],
        )?;
    }
    cargo(
        root,
        &[
            "clippy",
            "--workspace",
            "--all-targets",
            "--",
            "-D",
            "warnings",
        ],
        &[],
    )?;
    let (passed, failed, ignored, skips) = cargo_test(root, extra)?;
    let cargo_bin = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    run(Command::new(cargo_bin)
        .current_dir(root)
        .env("RUSTDOCFLAGS", "-D warnings")
        .args(["doc", "--workspace", "--no-deps", "--quiet"]))?;
    // One closing line for the whole suite (cargo's last line is that of its last test binary),
    // after the reason for each skip.
    for skip in &skips {
        println!("skipped: {skip}");
    }
    println!("tracc: {passed} passed, {failed} failed, {ignored} skipped");
    Ok(())
}

/// `cargo test --workspace`, echoing its output and adding up its `test result:` lines; also
/// each skipped test with its reason (`test NAME ... ignored, REASON`: tests of data, tools or
/// hardware absent here are compiled as ignored with the reason, never passed by an early return).
fn cargo_test(root: &Path, extra: &[String]) -> Result<(u64, u64, u64, Vec<String>)> {
    use std::io::BufRead;
    let cargo_bin = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut child = Command::new(cargo_bin)
        .current_dir(root)
        .args(["test", "--workspace"])
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .context("cannot start cargo test")?;
    let (mut passed, mut failed, mut ignored) = (0, 0, 0);
    let mut skips = Vec::new();
    if let Some(out) = child.stdout.take() {
        for line in std::io::BufReader::new(out).lines() {
            let line = line?;
            println!("{line}");
            if let Some((name, reason)) = line
                .strip_prefix("test ")
                .and_then(|rest| rest.split_once(" ... ignored"))
            {
                let reason = reason.trim_start_matches(',').trim();
                skips.push(if reason.is_empty() {
                    format!("{name} (no reason given)")
                } else {
                    format!("{name}: {reason}")
                });
            }
            if let Some(rest) = line.strip_prefix("test result: ") {
                let count = |word: &str| -> u64 {
                    rest.split(';')
                        .find_map(|part| {
                            part.trim()
                                .trim_start_matches("ok. ")
                                .trim_start_matches("FAILED. ")
                                .strip_suffix(word)
                        })
                        .and_then(|n| n.trim().parse().ok())
                        .unwrap_or(0)
                };
                passed += count(" passed");
                failed += count(" failed");
                ignored += count(" ignored");
            }
        }
    }
    let status = child.wait()?;
    if !status.success() {
        println!("tracc: {passed} passed, {failed} failed, {ignored} skipped");
        bail!("cargo test failed with {status}");
    }
    Ok((passed, failed, ignored, skips))
}

fn setup(root: &Path, cuda: bool) -> Result<()> {
    ensure_libclang()?;
    ensure_apt_packages()?;
    ensure_npm(root, &THREE)?;
    for dep in [&MUJOCO, &ONNXRUNTIME] {
        ensure_dep(root, dep)?;
    }
    // The CUDA libtorch is a superset of the CPU one: once installed, a plain set-up keeps it.
    let libtorch = if cuda || dep_installed(root, &LIBTORCH_CUDA) {
        &LIBTORCH_CUDA
    } else {
        &LIBTORCH
    };
    if ensure_dep(root, libtorch)? {
        // torch-sys decides at build time whether to link libtorch_cuda (it looks for the file):
        // rebuild it against what is there now.
        cargo(root, &["clean", "--quiet", "--package", "torch-sys"], &[])?;
        cargo(
            root,
            &["clean", "--quiet", "--release", "--package", "torch-sys"],
            &[],
        )?;
    }
    Ok(())
}

// ---------------------------------------------------------------- libclang (bindgen)

fn libclang_present() -> bool {
    if std::env::var("LIBCLANG_PATH").is_ok_and(|p| Path::new(&p).exists()) {
        return true;
    }
    let mut dirs: Vec<PathBuf> = vec![
        "/usr/lib/x86_64-linux-gnu".into(),
        "/usr/lib64".into(),
        "/usr/lib".into(),
    ];
    if let Ok(entries) = fs::read_dir("/usr/lib") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with("llvm-") {
                dirs.push(e.path().join("lib"));
            }
        }
    }
    dirs.iter().any(|d| {
        fs::read_dir(d)
            .map(|rd| {
                rd.flatten().any(|e| {
                    // bindgen (clang-sys) loads libclang.so* / libclang-N.so*, never
                    // libclang-cpp (the C++ API, which some images ship without libclang).
                    let name = e.file_name().to_string_lossy().into_owned();
                    name.starts_with("libclang")
                        && !name.starts_with("libclang-cpp")
                        && name.contains(".so")
                })
            })
            .unwrap_or(false)
    })
}

fn ensure_libclang() -> Result<()> {
    if libclang_present() {
        return Ok(());
    }
    eprintln!("xtask: libclang not found; installing libclang-dev with apt-get (bindgen needs it)");
    apt(&["update", "-qq"]).context("apt-get update (needed to install libclang-dev)")?;
    apt(&["install", "-y", "-qq", "libclang-dev"]).context("apt-get install libclang-dev")?;
    if !libclang_present() {
        bail!("libclang-dev was installed but no libclang*.so was found; set LIBCLANG_PATH");
    }
    Ok(())
}

// ---------------------------------------------------------------- Debian packages

/// Debian packages the tests and the renderer need: headless OpenGL for MuJoCo's offscreen
/// renderer (EGL with Mesa, or OSMesa), ffmpeg for videos, Chromium and its driver for the
/// HTML player's browser test.
const APT_PACKAGES: &[&str] = &[
    "libegl1",
    "libegl-mesa0",
    "libgl1-mesa-dri",
    "libosmesa6",
    "ffmpeg",
    "chromium",
    "chromium-driver",
    // A font for Chromium's text (installed without recommends, it may have none).
    "fonts-dejavu-core",
];

/// Whether dpkg has `package` installed (`None`: dpkg-query cannot be started, not Debian).
fn dpkg_installed(package: &str) -> Option<bool> {
    let out = Command::new("dpkg-query")
        .args(["-W", "-f=${Status}", package])
        .output()
        .ok()?;
    Some(out.status.success() && String::from_utf8_lossy(&out.stdout).ends_with(" installed"))
}

/// Install the [`APT_PACKAGES`] that are missing (one `apt-get update`, then only those, without
/// recommends); nothing to do, no apt at all, when all are there.
fn ensure_apt_packages() -> Result<()> {
    let mut missing = Vec::new();
    for &package in APT_PACKAGES {
        match dpkg_installed(package) {
            Some(true) => {}
            Some(false) => missing.push(package),
            None => {
                eprintln!(
                    "xtask: dpkg-query not found (not Debian?); install the equivalents of {} yourself",
                    APT_PACKAGES.join(" ")
                );
                return Ok(());
            }
        }
    }
    if missing.is_empty() {
        return Ok(());
    }
    let list = missing.join(" ");
    eprintln!(
        "xtask: installing {list} with apt-get (headless GL, ffmpeg, Chromium for the tests and the renderer)"
    );
    apt(&["update", "-qq"])
        .with_context(|| format!("apt-get update (needed to install {list})"))?;
    let mut args = vec!["install", "-y", "-qq", "--no-install-recommends"];
    args.extend_from_slice(&missing);
    apt(&args).with_context(|| format!("apt-get install {list}"))?;
    if let Some(still) = missing.iter().find(|p| dpkg_installed(p) != Some(true)) {
        bail!("apt-get install {list} succeeded but {still} is still not installed");
    }
    Ok(())
}

/// `apt-get ARGS` non-interactively, through sudo unless root.
fn apt(args: &[&str]) -> Result<()> {
    let mut cmd = if is_root() {
        Command::new("apt-get")
    } else {
        let mut c = Command::new("sudo");
        c.arg("apt-get");
        c
    };
    run(cmd.args(args).env("DEBIAN_FRONTEND", "noninteractive"))
}

// ---------------------------------------------------------------- npm packages

/// A pinned package tarball from the npm registry, of which a few files are extracted.
struct NpmTarball {
    /// `name@version`, for messages.
    spec: &'static str,
    /// The registry's tarball URL.
    url: &'static str,
    /// The registry's `dist.integrity` (`npm view SPEC dist`): sha512, base64.
    integrity_sha512: &'static str,
    /// The tarball's sha256, hex, computed once from the verified download.
    sha256: &'static str,
    /// Folder under `.deps/`.
    folder: &'static str,
    /// (member in the tarball, file name under the folder).
    members: &'static [(&'static str, &'static str)],
}

/// three.js 0.170.0, the HTML player's 3-D library (`render/build.rs` reads it from here):
/// the last version whose `build/three.module.min.js` is self-contained (later ones import a
/// separate `three.core` file). MIT licence, shipped alongside.
const THREE: NpmTarball = NpmTarball {
    spec: "three@0.170.0",
    url: "https://registry.npmjs.org/three/-/three-0.170.0.tgz",
    integrity_sha512: "sha512-FQK+LEpYc0fBD+J8g6oSEyyNzjp+Q7Ks1C568WWaoMRLW+TkNNWmenWeGgJjV105Gd+p/2ql1ZcjYvNiPZBhuQ==",
    sha256: "4a608a355dcaba72e0e5383cdc814303f5b6060b43c238cdf6932dceb699238d",
    folder: "three-0.170.0",
    members: &[
        ("package/build/three.module.min.js", "three.module.min.js"),
        ("package/LICENSE", "LICENSE"),
    ],
};

/// Standard base64 (with padding), for comparing against npm's `integrity` strings.
fn base64(bytes: &[u8]) -> String {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// Check a downloaded tarball against both pins; the error names the file and the mismatch.
fn verify_tarball(path: &Path, pkg: &NpmTarball) -> Result<()> {
    let bytes = fs::read(path).with_context(|| format!("read {}", path.display()))?;
    let integrity = format!("sha512-{}", base64(&sha2::Sha512::digest(&bytes)));
    if integrity != pkg.integrity_sha512 {
        bail!(
            "{}: integrity {integrity} does not match the npm registry's pinned {} for {}",
            path.display(),
            pkg.integrity_sha512,
            pkg.spec
        );
    }
    let sha256: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    if sha256 != pkg.sha256 {
        bail!(
            "{}: sha256 {sha256} does not match the pinned {} for {}",
            path.display(),
            pkg.sha256,
            pkg.spec
        );
    }
    Ok(())
}

/// Download (curl), verify and extract (tar) a pinned npm tarball's members into
/// `.deps/<folder>` unless the same pinned tarball already is there.
fn ensure_npm(root: &Path, pkg: &NpmTarball) -> Result<()> {
    let deps = root.join(".deps");
    let dir = deps.join(pkg.folder);
    let stamp = format!("{}\n{}\n", pkg.integrity_sha512, pkg.sha256);
    let installed = fs::read_to_string(dir.join(".installed")).is_ok_and(|s| s == stamp)
        && pkg.members.iter().all(|(_, file)| dir.join(file).is_file());
    if installed {
        return Ok(());
    }
    let downloads = deps.join("npm");
    fs::create_dir_all(&downloads).with_context(|| format!("create {}", downloads.display()))?;
    let tarball = downloads.join(
        pkg.url
            .rsplit('/')
            .next()
            .with_context(|| format!("{}: no file name in the URL {}", pkg.spec, pkg.url))?,
    );
    if !(tarball.is_file() && verify_tarball(&tarball, pkg).is_ok()) {
        eprintln!("xtask: downloading {} from the npm registry", pkg.spec);
        let partial = tarball.with_extension("tgz.partial");
        run(Command::new("curl")
            .args([
                "--fail",
                "--silent",
                "--show-error",
                "--location",
                "--retry",
                "3",
            ])
            .arg("--output")
            .arg(&partial)
            .arg(pkg.url))
        .with_context(|| format!("download {} from {} (curl is required)", pkg.spec, pkg.url))?;
        verify_tarball(&partial, pkg)?;
        fs::rename(&partial, &tarball)
            .with_context(|| format!("rename {} to {}", partial.display(), tarball.display()))?;
    }
    let tmp = deps.join(format!("{}.partial", pkg.folder));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).with_context(|| format!("remove {}", tmp.display()))?;
    }
    let unpacked = tmp.join("unpacked");
    fs::create_dir_all(&unpacked).with_context(|| format!("create {}", unpacked.display()))?;
    run(Command::new("tar")
        .arg("-xzf")
        .arg(&tarball)
        .arg("-C")
        .arg(&unpacked)
        .args(pkg.members.iter().map(|(member, _)| member)))
    .with_context(|| {
        format!(
            "extract {} from {} (tar is required)",
            pkg.members
                .iter()
                .map(|(m, _)| *m)
                .collect::<Vec<_>>()
                .join(", "),
            tarball.display()
        )
    })?;
    for &(member, file) in pkg.members {
        let from = unpacked.join(member);
        if !from.is_file() {
            bail!(
                "{}: the {} tarball holds no {member}",
                tarball.display(),
                pkg.spec
            );
        }
        fs::rename(&from, tmp.join(file))
            .with_context(|| format!("move {} into {}", from.display(), tmp.display()))?;
    }
    fs::remove_dir_all(&unpacked).with_context(|| format!("remove {}", unpacked.display()))?;
    fs::write(tmp.join(".installed"), &stamp)?;
    if dir.exists() {
        fs::remove_dir_all(&dir).with_context(|| format!("remove {}", dir.display()))?;
    }
    fs::rename(&tmp, &dir)
        .with_context(|| format!("rename {} to {}", tmp.display(), dir.display()))?;
    eprintln!("xtask: {} extracted into {}", pkg.spec, dir.display());
    Ok(())
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| o.stdout.starts_with(b"0"))
        .unwrap_or(false)
}

// ---------------------------------------------------------------- pinned wheels

fn sha256_file(path: &Path) -> Result<String> {
    let mut f = fs::File::open(path).with_context(|| format!("open {}", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Download a pinned wheel with pip (no install, no import) and verify its hash.
fn fetch_wheel(root: &Path, wheel: &Wheel) -> Result<PathBuf> {
    let dir = root.join(".deps").join("wheels");
    fs::create_dir_all(&dir)?;
    let path = dir.join(wheel.file);
    if !(path.is_file() && sha256_file(&path)? == wheel.sha256) {
        eprintln!("xtask: downloading {} from PyPI", wheel.requirement);
        run(Command::new("python3")
            .args([
                "-m",
                "pip",
                "download",
                "--quiet",
                "--disable-pip-version-check",
                "--no-deps",
                "--only-binary=:all:",
                "--platform",
                "manylinux_2_28_x86_64",
                "--platform",
                "manylinux_2_27_x86_64",
                "--platform",
                "manylinux_2_25_x86_64",
                "--platform",
                "manylinux_2_18_x86_64",
                "--platform",
                "manylinux_2_17_x86_64",
                "--platform",
                "manylinux_2_12_x86_64",
                "--platform",
                "manylinux2014_x86_64",
                "--python-version",
                "3.11",
                "--implementation",
                "cp",
                "--abi",
                "cp311",
                "--abi",
                "none",
                "--dest",
            ])
            .arg(&dir)
            .arg(wheel.requirement))
        .with_context(|| {
            format!(
                "pip download {} (python3 with pip is required)",
                wheel.requirement
            )
        })?;
    }
    let got = sha256_file(&path).with_context(|| format!("{} not downloaded", wheel.file))?;
    if got != wheel.sha256 {
        bail!(
            "{}: sha256 {got} does not match the pinned {}",
            path.display(),
            wheel.sha256
        );
    }
    Ok(path)
}

/// Unpack the members of a wheel that `dest_for` maps to a destination path.
fn unpack(wheel: &Path, dest_for: impl Fn(&str) -> Option<PathBuf>) -> Result<usize> {
    let file = fs::File::open(wheel)?;
    let mut zip =
        zip::ZipArchive::new(file).with_context(|| format!("{} is not a zip", wheel.display()))?;
    let mut n = 0;
    for i in 0..zip.len() {
        let mut entry = zip.by_index(i)?;
        let name = entry.name().to_string();
        if entry.is_dir() || name.split('/').any(|c| c == "..") {
            continue;
        }
        if let Some(out) = dest_for(&name) {
            if let Some(parent) = out.parent() {
                fs::create_dir_all(parent)?;
            }
            let mut f = fs::File::create(&out)?;
            std::io::copy(&mut entry, &mut f)?;
            n += 1;
        }
    }
    Ok(n)
}

/// The stamp of a dependency: its wheels' hashes.
fn dep_stamp(dep: &Dep) -> String {
    dep.wheels
        .iter()
        .map(|w| format!("{}\n", w.sha256))
        .collect()
}

/// Whether `.deps/<folder>` holds exactly this dependency's wheels.
fn dep_installed(root: &Path, dep: &Dep) -> bool {
    fs::read_to_string(root.join(".deps").join(dep.folder).join(".installed"))
        .is_ok_and(|s| s == dep_stamp(dep))
}

/// Unpack a native dependency into `.deps/<folder>` unless the same pinned wheels already are;
/// whether it unpacked.
fn ensure_dep(root: &Path, dep: &Dep) -> Result<bool> {
    if std::env::consts::ARCH != "x86_64" || std::env::consts::OS != "linux" {
        bail!(
            "the pinned {} wheels are for x86_64 Linux; this is {}-{}",
            dep.what,
            std::env::consts::ARCH,
            std::env::consts::OS
        );
    }
    let deps = root.join(".deps");
    let dir = deps.join(dep.folder);
    let stamp = dep_stamp(dep);
    if dep_installed(root, dep) {
        return Ok(false);
    }
    let wheels = dep
        .wheels
        .iter()
        .map(|w| fetch_wheel(root, w))
        .collect::<Result<Vec<_>>>()?;
    let tmp = deps.join(format!("{}.partial", dep.folder));
    if tmp.exists() {
        fs::remove_dir_all(&tmp)?;
    }
    for (i, wheel) in wheels.iter().enumerate() {
        let members: Vec<_> = dep.members.iter().filter(|m| m.0 == i).collect();
        unpack(wheel, |name| {
            members.iter().find_map(|&&(_, member, dest)| {
                if let Some(prefix) = member.strip_suffix('/') {
                    name.strip_prefix(prefix)
                        .and_then(|rel| rel.strip_prefix('/'))
                        .map(|rel| tmp.join(dest).join(rel))
                } else {
                    (name == member).then(|| tmp.join(dest))
                }
            })
        })?;
    }
    for &(_, member, dest) in dep.members {
        if !tmp.join(dest).exists() {
            bail!("the {} wheels hold no {member}", dep.what);
        }
    }
    for &(link, target) in dep.symlinks {
        std::os::unix::fs::symlink(target, tmp.join(link))?;
    }
    for &(file, contents) in dep.files {
        fs::write(tmp.join(file), contents)?;
    }
    fs::write(tmp.join(".installed"), &stamp)?;
    if dir.exists() {
        fs::remove_dir_all(&dir)?;
    }
    fs::rename(&tmp, &dir)?;
    eprintln!("xtask: {} unpacked into {}", dep.what, dir.display());
    Ok(true)
}

// ---------------------------------------------------------------- benchmark peer

fn peer_python(root: &Path) -> Result<PathBuf> {
    let venv = root.join(".deps").join("peer-venv");
    let python = venv.join("bin").join("python");
    let marker = venv.join(".installed");
    let want = PEER_REQUIREMENTS.join(" ");
    if fs::read_to_string(&marker)
        .map(|s| s == want)
        .unwrap_or(false)
        && python.exists()
    {
        return Ok(python);
    }
    eprintln!("xtask: creating the benchmark peer venv ({want})");
    run(Command::new("python3").args(["-m", "venv"]).arg(&venv))?;
    run(Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
        ])
        .args(PEER_REQUIREMENTS))?;
    fs::write(&marker, want)?;
    Ok(python)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npm_tarball_pins_are_checked_both() {
        let dir = std::env::temp_dir().join(format!("xtask-npm-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("dir");
        let file = dir.join("not-three.tgz");
        fs::write(&file, b"not the tarball").expect("write");
        let err = verify_tarball(&file, &THREE).expect_err("a wrong file");
        let message = format!("{err:#}");
        assert!(
            message.contains("integrity") && message.contains("three@0.170.0"),
            "{message}"
        );
        // The sha512 of this file, with a wrong sha256 pin: the sha256 check names itself.
        let integrity = format!(
            "sha512-{}",
            base64(&sha2::Sha512::digest(b"not the tarball"))
        );
        let pkg = NpmTarball {
            integrity_sha512: Box::leak(integrity.into_boxed_str()),
            ..THREE
        };
        let message = format!(
            "{:#}",
            verify_tarball(&file, &pkg).expect_err("wrong sha256")
        );
        assert!(message.contains("sha256"), "{message}");
        fs::remove_dir_all(&dir).expect("clean up");
    }
}
