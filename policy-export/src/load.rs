//! The runtime's loader: one ONNX Runtime session, created once, checked against this build,
//! then inference into preallocated buffers.
//!
//! The hot path ([`OnnxPolicy::run`]) calls ONNX Runtime's C API directly on `OrtValue`s that
//! wrap this struct's own input and output buffers (bound once through an `OrtIoBinding`, or
//! passed to `Run`), so a steady-state call makes **no Rust heap allocation**. ONNX Runtime's
//! own C++ allocations per call are measured by the policy benchmark and reduced through the
//! session options here (arena, memory pattern, IoBinding).

use std::ffi::{CStr, CString};
use std::path::Path;
use std::ptr;
use std::sync::OnceLock;

use ort::AsPointer;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::sys as ortsys;

use crate::meta::PolicyMetadata;
use crate::{Error, INPUT_NAME, OUTPUT_NAME, Result};

/// Session options that shape ONNX Runtime's allocations and threading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionOptions {
    /// Intra-op threads (1: the controller owns its core).
    pub intra_threads: usize,
    /// Use ONNX Runtime's CPU memory arena.
    pub cpu_arena: bool,
    /// Pre-plan intermediate buffers from the first run's shapes.
    pub memory_pattern: bool,
    /// Bind input and output once (`RunWithBinding`) instead of passing them to every `Run`.
    pub io_binding: bool,
}

impl Default for SessionOptions {
    /// One thread, arena and memory pattern on, IoBinding (the fewest C++ allocations per call
    /// measured by the policy benchmark).
    fn default() -> Self {
        SessionOptions {
            intra_threads: 1,
            cpu_arena: true,
            memory_pattern: true,
            io_binding: true,
        }
    }
}

static ENV: OnceLock<std::result::Result<ort::environment::Environment, String>> = OnceLock::new();

fn environment() -> std::result::Result<&'static ort::environment::Environment, String> {
    ENV.get_or_init(|| {
        ort::init()
            .with_name("tracc")
            .build()
            .map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(Clone::clone)
}

fn api() -> &'static ortsys::OrtApi {
    ort::api()
}

/// Turn an `OrtStatus` into a `Result` (allocates only on the error path).
fn status(s: ortsys::OrtStatusPtr) -> std::result::Result<(), String> {
    if s.0.is_null() {
        return Ok(());
    }
    // SAFETY: non-null status from ONNX Runtime; message is a NUL-terminated string it owns.
    let msg = unsafe { CStr::from_ptr((api().GetErrorMessage)(s.0)) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: we own the status and release it once.
    unsafe { (api().ReleaseStatus)(s.0) };
    Err(msg)
}

/// An `OrtValue` over a caller-owned f32 buffer of the given shape.
///
/// # Safety
/// `info` must be a valid memory info, and `buf` must outlive the returned value (released with
/// `ReleaseValue`) without moving its data.
unsafe fn f32_value(
    info: *mut ortsys::OrtMemoryInfo,
    buf: &mut [f32],
    shape: &[i64],
) -> std::result::Result<*mut ortsys::OrtValue, String> {
    let mut value = ptr::null_mut();
    // SAFETY: guaranteed by the caller; the shape slice is read during the call only.
    status(unsafe {
        (api().CreateTensorWithDataAsOrtValue)(
            info,
            buf.as_mut_ptr().cast(),
            std::mem::size_of_val(buf),
            shape.as_ptr(),
            shape.len(),
            ortsys::ONNXTensorElementDataType::ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT,
            &mut value,
        )
    })?;
    Ok(value)
}

/// An exported policy loaded into ONNX Runtime.
pub struct OnnxPolicy {
    session: Session,
    meta: PolicyMetadata,
    layout: g1_model::contract::Layout,
    options: SessionOptions,
    input: Box<[f32]>,
    output: Box<[f32]>,
    memory_info: *mut ortsys::OrtMemoryInfo,
    input_value: *mut ortsys::OrtValue,
    output_value: *mut ortsys::OrtValue,
    binding: *mut ortsys::OrtIoBinding,
    input_name: CString,
    output_name: CString,
    path: String,
}

// SAFETY: the raw ONNX Runtime objects are owned by this value and used only through `&mut
// self`; ONNX Runtime allows sessions and values to move between threads.
unsafe impl Send for OnnxPolicy {}

impl std::fmt::Debug for OnnxPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPolicy")
            .field("path", &self.path)
            .field("layout", &self.layout)
            .field("options", &self.options)
            .finish()
    }
}

impl Drop for OnnxPolicy {
    fn drop(&mut self) {
        // SAFETY: each pointer is either null or owned by us and released exactly once; the
        // values are released before the buffers they wrap are freed (fields drop after this).
        unsafe {
            if !self.binding.is_null() {
                (api().ReleaseIoBinding)(self.binding);
            }
            if !self.input_value.is_null() {
                (api().ReleaseValue)(self.input_value);
            }
            if !self.output_value.is_null() {
                (api().ReleaseValue)(self.output_value);
            }
            if !self.memory_info.is_null() {
                (api().ReleaseMemoryInfo)(self.memory_info);
            }
        }
    }
}

impl OnnxPolicy {
    /// Open a policy file: read it, create the session, check the metadata against `g1-model`
    /// and the observation layout, check the graph's input and output, and preallocate the
    /// buffers. A truncated, corrupt or mismatched file is refused with an error naming the file
    /// and what differs.
    pub fn load(path: &Path, options: SessionOptions) -> Result<OnnxPolicy> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: name.clone(),
            source,
        })?;
        Self::from_bytes(&bytes, &name, options)
    }

    /// Like [`OnnxPolicy::load`] from bytes; `name` is used in errors.
    pub fn from_bytes(bytes: &[u8], name: &str, options: SessionOptions) -> Result<OnnxPolicy> {
        let rt = |message: String| Error::Runtime {
            path: name.into(),
            message,
        };
        let env = environment().map_err(rt)?;
        let mut builder = Session::builder(env).map_err(|e| rt(e.to_string()))?;
        if !options.cpu_arena {
            // SAFETY: valid session options owned by the builder.
            status(unsafe { (api().DisableCpuMemArena)(builder.ptr_mut()) }).map_err(rt)?;
        }
        let opt = |e: ort::Error<ort::session::builder::SessionBuilder>| rt(e.to_string());
        let session = builder
            .with_intra_threads(options.intra_threads)
            .map_err(opt)?
            .with_inter_threads(1)
            .map_err(opt)?
            .with_memory_pattern(options.memory_pattern)
            .map_err(opt)?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(opt)?
            .commit_from_memory(bytes)
            .map_err(|e| {
                rt(format!(
                    "cannot load the model (truncated or not ONNX?): {e}"
                ))
            })?;

        let md = session.metadata().map_err(|e| rt(e.to_string()))?;
        let meta =
            PolicyMetadata::from_props(|k| md.custom(k)).map_err(|source| Error::Metadata {
                path: name.into(),
                source,
            })?;
        drop(md);
        let layout = meta.check().map_err(|source| Error::Metadata {
            path: name.into(),
            source,
        })?;
        let io = |what: &str, found: String, expected: String| Error::Metadata {
            path: name.into(),
            source: crate::meta::MetaError::Mismatch {
                key: what.into(),
                found,
                expected,
            },
        };
        let dims = |outlet: &ort::value::Outlet| -> Vec<i64> {
            match outlet.dtype() {
                ort::value::ValueType::Tensor { shape, .. } => shape.iter().copied().collect(),
                other => vec![-1, other.to_string().len() as i64],
            }
        };
        let want_in = vec![1, meta.obs_dim as i64];
        let want_out = vec![1, meta.action_dim as i64];
        match (session.inputs(), session.outputs()) {
            ([i], [o]) => {
                if i.name() != INPUT_NAME || dims(i) != want_in {
                    return Err(io(
                        "graph input",
                        format!("{} {:?}", i.name(), dims(i)),
                        format!("{INPUT_NAME} {want_in:?}"),
                    ));
                }
                if o.name() != OUTPUT_NAME || dims(o) != want_out {
                    return Err(io(
                        "graph output",
                        format!("{} {:?}", o.name(), dims(o)),
                        format!("{OUTPUT_NAME} {want_out:?}"),
                    ));
                }
            }
            (i, o) => {
                return Err(io(
                    "graph inputs/outputs",
                    format!("{} / {}", i.len(), o.len()),
                    "1 / 1".into(),
                ));
            }
        }

        let mut p = OnnxPolicy {
            meta,
            layout,
            options,
            input: vec![0.0; want_in[1] as usize].into_boxed_slice(),
            output: vec![0.0; want_out[1] as usize].into_boxed_slice(),
            memory_info: ptr::null_mut(),
            input_value: ptr::null_mut(),
            output_value: ptr::null_mut(),
            binding: ptr::null_mut(),
            input_name: CString::new(INPUT_NAME).map_err(|e| rt(e.to_string()))?,
            output_name: CString::new(OUTPUT_NAME).map_err(|e| rt(e.to_string()))?,
            path: name.into(),
            session,
        };
        // SAFETY: creating ONNX Runtime objects over buffers owned by `p`, which outlive them
        // (released in Drop before the buffers are freed). Boxed slices never move their data.
        unsafe {
            status((api().CreateCpuMemoryInfo)(
                ortsys::OrtAllocatorType::OrtArenaAllocator,
                ortsys::OrtMemType::OrtMemTypeDefault,
                &mut p.memory_info,
            ))
            .map_err(rt)?;
            p.input_value = f32_value(p.memory_info, &mut p.input, &want_in).map_err(rt)?;
            p.output_value = f32_value(p.memory_info, &mut p.output, &want_out).map_err(rt)?;
            if options.io_binding {
                let session_ptr = p.session.ptr().cast_mut();
                status((api().CreateIoBinding)(session_ptr, &mut p.binding)).map_err(rt)?;
                status((api().BindInput)(
                    p.binding,
                    p.input_name.as_ptr(),
                    p.input_value,
                ))
                .map_err(rt)?;
                status((api().BindOutput)(
                    p.binding,
                    p.output_name.as_ptr(),
                    p.output_value,
                ))
                .map_err(rt)?;
            }
        }
        // One warm-up run plans the memory pattern before the steady state.
        p.run()?;
        Ok(p)
    }

    /// The file's metadata (checked).
    pub fn metadata(&self) -> &PolicyMetadata {
        &self.meta
    }
    /// The task the policy was trained for.
    pub fn task(&self) -> g1_model::task::Task {
        self.layout.task
    }
    /// The observation layout the policy reads (its task and reference block), from its
    /// checked metadata: what the runtime builds each observation by.
    pub fn layout(&self) -> g1_model::contract::Layout {
        self.layout
    }
    /// The session options in use.
    pub fn options(&self) -> SessionOptions {
        self.options
    }
    /// The observation buffer: write the next observation here, then call [`OnnxPolicy::run`].
    pub fn input_mut(&mut self) -> &mut [f32] {
        &mut self.input
    }

    /// Run the policy on the observation in [`OnnxPolicy::input_mut`]; returns the action.
    /// No Rust heap allocation on success.
    pub fn run(&mut self) -> Result<&[f32]> {
        let session = self.session.ptr().cast_mut();
        // SAFETY: all pointers were created in `from_bytes` and stay valid for `self`'s life;
        // the input/output values wrap our own buffers of the declared shapes.
        let s = unsafe {
            if self.options.io_binding {
                (api().RunWithBinding)(session, ptr::null(), self.binding)
            } else {
                let names_in = [self.input_name.as_ptr()];
                let names_out = [self.output_name.as_ptr()];
                let inputs = [self.input_value as *const ortsys::OrtValue];
                let mut outputs = [self.output_value];
                (api().Run)(
                    session,
                    ptr::null(),
                    names_in.as_ptr(),
                    inputs.as_ptr(),
                    1,
                    names_out.as_ptr(),
                    1,
                    outputs.as_mut_ptr(),
                )
            }
        };
        status(s).map_err(|message| Error::Runtime {
            path: self.path.clone(),
            message,
        })?;
        Ok(&self.output)
    }

    /// Copy `obs` in, run, copy the action out.
    pub fn infer(&mut self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        let size = |what: &str, expected: usize, got: usize| Error::Runtime {
            path: self.path.clone(),
            message: format!("{what} has {got} values, the policy needs {expected}"),
        };
        if obs.len() != self.input.len() {
            return Err(size("observation", self.input.len(), obs.len()));
        }
        if action.len() != self.output.len() {
            return Err(size("action buffer", self.output.len(), action.len()));
        }
        self.input.copy_from_slice(obs);
        let out = self.run()?;
        action.copy_from_slice(out);
        Ok(())
    }
}

/// What the network of `ckpt` receives for one observation, computed by ONNX Runtime on the
/// exported graph's input stage ([`crate::onnx::build_input_stage`]: normalisation, clipping,
/// the reference mask). Diagnostics and parity tests; the runtime uses [`OnnxPolicy`].
pub fn network_input(ckpt: &crate::Checkpoint, obs: &[f32]) -> Result<Vec<f32>> {
    let name = "<input stage>";
    let rt = |message: String| Error::Runtime {
        path: name.into(),
        message,
    };
    let d = ckpt.config.obs_dim();
    if obs.len() != d {
        return Err(rt(format!(
            "observation has {} values, the network takes {d}",
            obs.len()
        )));
    }
    let bytes = crate::onnx::to_bytes(&crate::onnx::build_input_stage(ckpt)?)?;
    let env = environment().map_err(rt)?;
    let mut session = Session::builder(env)
        .map_err(|e| rt(e.to_string()))?
        .with_intra_threads(1)
        .map_err(|e| rt(e.to_string()))?
        .commit_from_memory(&bytes)
        .map_err(|e| rt(e.to_string()))?;
    let input = ort::value::Tensor::from_array(([1usize, d], obs.to_vec()))
        .map_err(|e| rt(e.to_string()))?;
    let outputs = session
        .run(ort::inputs![INPUT_NAME => input])
        .map_err(|e| rt(e.to_string()))?;
    let (_, data) = outputs[crate::onnx::NETWORK_INPUT_NAME]
        .try_extract_tensor::<f32>()
        .map_err(|e| rt(e.to_string()))?;
    Ok(data.to_vec())
}
