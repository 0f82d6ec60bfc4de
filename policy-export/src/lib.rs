//! # policy-export: the policy file format
//!
//! One crate owns both ends of the file that carries a trained policy to the robot:
//! - [`checkpoint`]: training checkpoints (safetensors: weights, observation normaliser, the
//!   network configuration and the layout descriptor in the header metadata);
//! - [`onnx`]: the ONNX graph, built by hand from standard operators (opset 17): normaliser
//!   baked in, deterministic action (the Gaussian mean) out, fixed names and shapes;
//! - [`meta`]: the metadata properties every file carries and the check against `g1-model`;
//! - [`load`]: the runtime's loader: an ONNX Runtime session created once, inference into
//!   preallocated buffers with no Rust heap allocation per call, the metadata checked on open.
//!
//! ONNX protobuf bindings come from the maintained `onnx-protobuf` crate (generated from the
//! official `onnx.proto` with rust-protobuf 3.4): generating our own from the `.proto` would
//! need `protoc` at build time, which no registry here ships as a binary for cargo to use.

pub mod checkpoint;
pub mod config;
pub mod load;
pub mod meta;
pub mod onnx;

pub use checkpoint::Checkpoint;
pub use config::PolicyConfig;
pub use load::{OnnxPolicy, SessionOptions};
pub use meta::{NEED_LIN_VEL, NEED_PELVIS_POSITION, PolicyMetadata};

/// Input name of the exported graph: the raw observation, `[1, obs_dim]`, f32.
pub const INPUT_NAME: &str = "obs";
/// Output name: the deterministic action (the policy mean), `[1, 29]`, f32.
pub const OUTPUT_NAME: &str = "action";

/// Errors of the policy file format.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An I/O failure on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A checkpoint is malformed; names the file and the field.
    #[error("checkpoint {path}: {field}: {message}")]
    Checkpoint {
        /// The file.
        path: String,
        /// The field (tensor or metadata key).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A policy file's metadata disagrees with this build; names the file and what differs.
    #[error("policy {path}: {source}")]
    Metadata {
        /// The file.
        path: String,
        /// What differs.
        #[source]
        source: meta::MetaError,
    },
    /// ONNX Runtime refused the file or a call failed.
    #[error("policy {path}: ONNX Runtime: {message}")]
    Runtime {
        /// The file.
        path: String,
        /// ONNX Runtime's message.
        message: String,
    },
    /// The graph could not be built (missing or misshapen tensor).
    #[error("export: {0}")]
    Export(String),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, Error>;

/// Write `bytes` to `path` through a temporary file in the same folder and a rename, so a crash
/// mid-write never leaves a partial file where a good one was.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let io = |source| Error::Io {
        path: path.display().to_string(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}
