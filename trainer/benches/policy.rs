//! Policy inference benchmark (`cargo bench -p trainer --bench policy`, or `cargo xtask bench`).
//!
//! On the exported policy of a freshly initialised paper-size network (football task), in one
//! run: ONNX Runtime single-thread latency p50/p99/max over 10,000 calls, the same network's
//! `tch` forward latency, and the arithmetic lower bound (the network's FLOPs / a measured
//! single-core matmul peak); then heap allocations per steady-state call: Rust's (counted by a
//! global allocator; must be 0) and ONNX Runtime's own C/C++ ones (counted by interposing
//! `malloc` & co. in this executable), for each combination of session options.

use std::alloc::{GlobalAlloc, Layout, System};
use std::ffi::c_void;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use g1_model::task::Task;
use policy_export::{OnnxPolicy, PolicyConfig, SessionOptions, onnx};
use tch::{Kind, Tensor};
use trainer::policy::Policy;

// ------------------------------------------------------------------ allocation counting

static COUNTING: AtomicBool = AtomicBool::new(false);
static RUST_ALLOCS: AtomicU64 = AtomicU64::new(0);
static C_ALLOCS: AtomicU64 = AtomicU64::new(0);

struct CountingRust;

// SAFETY: forwards to the system allocator.
unsafe impl GlobalAlloc for CountingRust {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            RUST_ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            RUST_ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingRust = CountingRust;

unsafe extern "C" {
    fn __libc_malloc(size: usize) -> *mut c_void;
    fn __libc_calloc(n: usize, size: usize) -> *mut c_void;
    fn __libc_realloc(p: *mut c_void, size: usize) -> *mut c_void;
    fn __libc_memalign(align: usize, size: usize) -> *mut c_void;
}

fn count_c() {
    if COUNTING.load(Ordering::Relaxed) {
        C_ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// The interposer: this executable's definitions win over libc's for every shared library
// (ONNX Runtime's C++ `operator new` ends in `malloc`). Rust's System allocator also calls
// these, so C/C++ allocations = C_ALLOCS − RUST_ALLOCS.

/// Counting `malloc`.
///
/// # Safety
/// As libc's `malloc`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn malloc(size: usize) -> *mut c_void {
    count_c();
    // SAFETY: glibc's implementation.
    unsafe { __libc_malloc(size) }
}

/// Counting `calloc`.
///
/// # Safety
/// As libc's `calloc`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calloc(n: usize, size: usize) -> *mut c_void {
    count_c();
    // SAFETY: glibc's implementation.
    unsafe { __libc_calloc(n, size) }
}

/// Counting `realloc`.
///
/// # Safety
/// As libc's `realloc`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn realloc(p: *mut c_void, size: usize) -> *mut c_void {
    count_c();
    // SAFETY: glibc's implementation.
    unsafe { __libc_realloc(p, size) }
}

/// Counting `posix_memalign`.
///
/// # Safety
/// As libc's `posix_memalign`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn posix_memalign(out: *mut *mut c_void, align: usize, size: usize) -> i32 {
    count_c();
    // SAFETY: glibc's implementation; `out` is valid per the caller's contract.
    unsafe {
        let p = __libc_memalign(align, size);
        if p.is_null() {
            return 12; // ENOMEM
        }
        *out = p;
    }
    0
}

/// Counting `aligned_alloc`.
///
/// # Safety
/// As libc's `aligned_alloc`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aligned_alloc(align: usize, size: usize) -> *mut c_void {
    count_c();
    // SAFETY: glibc's implementation.
    unsafe { __libc_memalign(align, size) }
}

/// Count allocations made by `f`: (Rust, C/C++ excluding Rust's).
fn count_allocs(f: impl FnOnce()) -> (u64, u64) {
    RUST_ALLOCS.store(0, Ordering::SeqCst);
    C_ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    f();
    COUNTING.store(false, Ordering::SeqCst);
    let rust = RUST_ALLOCS.load(Ordering::SeqCst);
    let c = C_ALLOCS.load(Ordering::SeqCst);
    (rust, c.saturating_sub(rust))
}

// ------------------------------------------------------------------ timing

fn percentiles(mut ns: Vec<u64>) -> (f64, f64, f64) {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
    (at(0.5), at(0.99), at(1.0))
}

fn time_calls(n: usize, mut f: impl FnMut()) -> (f64, f64, f64) {
    let mut ns = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        f();
        ns.push(t.elapsed().as_nanos() as u64);
    }
    percentiles(ns)
}

fn main() -> anyhow::Result<()> {
    tch::set_num_threads(1);
    let task = Task::Football;
    let config = PolicyConfig::paper(task);
    let policy = Policy::new(config.clone(), 7)?;
    let bytes = onnx::export(&policy.to_checkpoint()?)?;
    let d = config.obs_dim();
    let obs: Vec<f32> = (0..d).map(|i| ((i * 37 % 17) as f32 - 8.0) * 0.1).collect();

    println!(
        "tracc policy benchmark: paper-size network ({} task, obs {d} → 29), batch 1, one thread",
        task
    );
    println!(
        "machine: {}\n",
        std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(
                |s| s.lines().find(|l| l.starts_with("model name")).map(|l| l
                    .split(':')
                    .nth(1)
                    .unwrap_or("")
                    .trim()
                    .to_string())
            )
            .unwrap_or_default()
    );

    // Latency.
    let calls = 10_000;
    let mut p = OnnxPolicy::from_bytes(&bytes, "bench.onnx", SessionOptions::default())?;
    p.input_mut().copy_from_slice(&obs);
    for _ in 0..500 {
        p.run()?;
    }
    let (ort50, ort99, ortmax) = time_calls(calls, || {
        let _ = p.run();
    });
    let x = Tensor::from_slice(&obs).view([1, d as i64]);
    let (tch50, tch99, tchmax) = tch::no_grad(|| {
        for _ in 0..200 {
            let _ = policy.actor_mean(&x);
        }
        time_calls(calls, || {
            let _ = policy.actor_mean(&x);
        })
    });
    // Single-core peak: a large f32 matmul in libtorch on one thread.
    let n = 1024i64;
    let a = Tensor::randn([n, n], (Kind::Float, tch::Device::Cpu));
    let b = Tensor::randn([n, n], (Kind::Float, tch::Device::Cpu));
    let _ = a.matmul(&b);
    let reps = 10;
    let t = Instant::now();
    for _ in 0..reps {
        let _ = a.matmul(&b);
    }
    let peak_flops = 2.0 * (n * n * n) as f64 * reps as f64 / t.elapsed().as_secs_f64();
    let flops = 2.0 * config.actor_macs() as f64;
    let bound_us = flops / peak_flops * 1e6;

    println!("| inference (10,000 calls) | p50 µs | p99 µs | max µs |");
    println!("|---|---:|---:|---:|");
    println!(
        "| ONNX Runtime 1.31.1 (IoBinding, arena, memory pattern) | {ort50:.1} | {ort99:.1} | {ortmax:.1} |"
    );
    println!("| tch 0.26 / libtorch 2.13 forward | {tch50:.1} | {tch99:.1} | {tchmax:.1} |");
    println!(
        "| arithmetic lower bound: {:.2} MFLOP / {:.1} GFLOP/s (1024³ matmul, 1 core) | {bound_us:.1} | | |",
        flops / 1e6,
        peak_flops / 1e9
    );

    // Allocations per steady-state call, by session options.
    println!("\n| session options | Rust allocs/call | ONNX Runtime C/C++ allocs/call |");
    println!("|---|---:|---:|");
    let per = 1000u64;
    for io_binding in [true, false] {
        for cpu_arena in [true, false] {
            for memory_pattern in [true, false] {
                let opts = SessionOptions {
                    intra_threads: 1,
                    cpu_arena,
                    memory_pattern,
                    io_binding,
                };
                let mut p = OnnxPolicy::from_bytes(&bytes, "bench.onnx", opts)?;
                p.input_mut().copy_from_slice(&obs);
                for _ in 0..100 {
                    p.run()?;
                }
                let mut ok = true;
                let (rust, c) = count_allocs(|| {
                    for _ in 0..per {
                        ok &= p.run().is_ok();
                    }
                });
                anyhow::ensure!(ok, "inference failed during counting");
                println!(
                    "| {} / arena {} / memory pattern {} | {} | {:.1} |",
                    if io_binding { "IoBinding" } else { "Run" },
                    if cpu_arena { "on" } else { "off" },
                    if memory_pattern { "on" } else { "off" },
                    rust as f64 / per as f64,
                    c as f64 / per as f64
                );
            }
        }
    }
    Ok(())
}
