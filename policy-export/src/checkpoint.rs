//! Training checkpoints: one safetensors file holding the network parameters (f32), the running
//! observation normaliser (f64) and, in the header metadata, the format version, the network
//! configuration, the observation layout descriptor, the PoNR window and τ* when known.
//!
//! Files are written to a temporary name and renamed into place, so a crash mid-write never
//! destroys the previous checkpoint.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use g1_model::contract::{LAYOUT_VERSION, Layout, RICH_LAYOUT_VERSION};
use safetensors::tensor::{Dtype, TensorView};

use crate::config::PolicyConfig;
use crate::{Error, Result};

/// Format tag of tracc checkpoints.
pub const FORMAT: &str = "tracc-checkpoint/1";

/// A named f32 tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// Values.
    pub data: Vec<f32>,
}

/// A policy checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Network configuration.
    pub config: PolicyConfig,
    /// Parameters by name (and any other f32 state, e.g. optimiser moments).
    pub params: BTreeMap<String, Param>,
    /// Running mean of the raw observation.
    pub obs_mean: Vec<f64>,
    /// Running variance of the raw observation.
    pub obs_var: Vec<f64>,
    /// Number of samples behind the statistics.
    pub obs_count: f64,
    /// Point-of-no-return window [τmin, τmax], s, if the task spec gave one.
    pub ponr_window_s: Option<(f64, f64)>,
    /// Measured point of no return τ*, s, once known.
    pub tau_star_s: Option<f64>,
    /// Free-form string metadata of the stage that wrote it (iteration, seed, …).
    pub extra: BTreeMap<String, String>,
}

const MEAN: &str = "obs_norm.mean";
const VAR: &str = "obs_norm.var";
const COUNT: &str = "obs_norm.count";

fn bytes_f32(xs: &[f32]) -> Vec<u8> {
    xs.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn bytes_f64(xs: &[f64]) -> Vec<u8> {
    xs.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Checkpoint {
    /// A checkpoint with every parameter of `config` drawn uniformly from ±`scale` by a seeded
    /// generator, identity normaliser: a stand-in for freshly initialised weights where libtorch
    /// is not wanted (tools, tests of the file path).
    pub fn random(config: PolicyConfig, seed: u64, scale: f32) -> Checkpoint {
        let mut state = seed ^ 0x2545_f491_4f6c_dd1d;
        let mut next = move || {
            // xorshift64*, top 24 bits mapped to [-scale, scale).
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            let u = (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32;
            (2.0 * u - 1.0) * scale
        };
        let params = config
            .param_shapes()
            .into_iter()
            .map(|(name, shape)| {
                let n = shape.iter().product();
                (
                    name,
                    Param {
                        shape,
                        data: (0..n).map(|_| next()).collect(),
                    },
                )
            })
            .collect();
        let d = config.obs_dim();
        Checkpoint {
            config,
            params,
            obs_mean: vec![0.0; d],
            obs_var: vec![1.0; d],
            obs_count: 0.0,
            ponr_window_s: None,
            tau_star_s: None,
            extra: BTreeMap::new(),
        }
    }

    /// The observation layout this checkpoint was built for.
    pub fn layout(&self) -> std::result::Result<Layout, String> {
        self.config.layout()
    }

    /// The normaliser as the exported graph and the `tch` forward pass both use it, in f32:
    /// `(mean, 1 / sqrt(var + eps))`, computed in f64 and rounded once.
    pub fn normaliser_f32(&self) -> (Vec<f32>, Vec<f32>) {
        let mean = self.obs_mean.iter().map(|&m| m as f32).collect();
        let inv_std = self
            .obs_var
            .iter()
            .map(|&v| (1.0 / (v + self.config.obs_eps).sqrt()) as f32)
            .collect();
        (mean, inv_std)
    }

    /// A parameter by name, with its expected shape checked.
    pub fn param(&self, name: &str, shape: &[usize]) -> std::result::Result<&Param, String> {
        let p = self
            .params
            .get(name)
            .ok_or_else(|| format!("missing tensor `{name}`"))?;
        if p.shape != shape {
            return Err(format!(
                "tensor `{name}` has shape {:?}, expected {shape:?}",
                p.shape
            ));
        }
        Ok(p)
    }

    /// Serialise to safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let err = |field: &str, message: String| Error::Checkpoint {
            path: "<memory>".into(),
            field: field.into(),
            message,
        };
        let d = self.config.obs_dim();
        if self.obs_mean.len() != d || self.obs_var.len() != d {
            return Err(err(
                MEAN,
                format!(
                    "normaliser has {} / {} entries, obs_dim is {d}",
                    self.obs_mean.len(),
                    self.obs_var.len()
                ),
            ));
        }
        let mut data: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = self
            .params
            .iter()
            .map(|(name, p)| {
                (
                    name.clone(),
                    Dtype::F32,
                    p.shape.clone(),
                    bytes_f32(&p.data),
                )
            })
            .collect();
        data.push((MEAN.into(), Dtype::F64, vec![d], bytes_f64(&self.obs_mean)));
        data.push((VAR.into(), Dtype::F64, vec![d], bytes_f64(&self.obs_var)));
        data.push((
            COUNT.into(),
            Dtype::F64,
            vec![1],
            bytes_f64(&[self.obs_count]),
        ));
        let views = data
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes)
                    .map(|v| (name.clone(), v))
                    .map_err(|e| err(name, e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut meta: HashMap<String, String> = HashMap::new();
        meta.insert("tracc.format".into(), FORMAT.into());
        meta.insert(
            "tracc.config".into(),
            serde_json::to_string(&self.config).map_err(|e| err("tracc.config", e.to_string()))?,
        );
        let layout = self.layout().map_err(|e| err("tracc.config.task", e))?;
        meta.insert("tracc.layout_version".into(), layout.version().to_string());
        meta.insert("tracc.layout".into(), layout.descriptor());
        if let Some(w) = self.ponr_window_s {
            meta.insert("tracc.ponr_window_s".into(), format!("{},{}", w.0, w.1));
        }
        if let Some(t) = self.tau_star_s {
            meta.insert("tracc.tau_star_s".into(), t.to_string());
        }
        for (k, v) in &self.extra {
            meta.insert(format!("tracc.extra.{k}"), v.clone());
        }
        safetensors::serialize(views, Some(meta)).map_err(|e| err("<file>", e.to_string()))
    }

    /// Write atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes().map_err(|e| match e {
            Error::Checkpoint { field, message, .. } => Error::Checkpoint {
                path: path.display().to_string(),
                field,
                message,
            },
            other => other,
        })?;
        crate::write_atomically(path, &bytes)
    }

    /// Read a checkpoint; a malformed one is refused naming the file and the field.
    pub fn load(path: &Path) -> Result<Checkpoint> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parse checkpoint bytes; `name` is used in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Checkpoint> {
        let err = |field: &str, message: String| Error::Checkpoint {
            path: name.into(),
            field: field.into(),
            message,
        };
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| err("<header>", format!("not a safetensors file: {e}")))?;
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| err("<header>", format!("not a safetensors file: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| meta.get(k).ok_or_else(|| err(k, "missing".into()));
        if get("tracc.format")? != FORMAT {
            return Err(err(
                "tracc.format",
                format!("is {:?}, expected {FORMAT:?}", meta.get("tracc.format")),
            ));
        }
        let version: u32 = get("tracc.layout_version")?
            .parse()
            .map_err(|e| err("tracc.layout_version", format!("{e}")))?;
        if version != LAYOUT_VERSION && version != RICH_LAYOUT_VERSION {
            return Err(err(
                "tracc.layout_version",
                format!(
                    "is {version}, this build reads layout versions {LAYOUT_VERSION} and {RICH_LAYOUT_VERSION}"
                ),
            ));
        }
        let config: PolicyConfig = serde_json::from_str(get("tracc.config")?)
            .map_err(|e| err("tracc.config", e.to_string()))?;
        config.validate().map_err(|e| err("tracc.config", e))?;
        let layout = config.layout().map_err(|e| err("tracc.config", e))?;
        if version != layout.version() {
            return Err(err(
                "tracc.layout_version",
                format!(
                    "is {version}, the network's reference block is layout version {}",
                    layout.version()
                ),
            ));
        }
        if get("tracc.layout")? != &layout.descriptor() {
            return Err(err(
                "tracc.layout",
                "differs from this build's observation layout".into(),
            ));
        }
        // Release times: finite, ≥ 0, the window ordered (a `NaN` would parse as `f64`).
        let ponr_window_s = meta
            .get("tracc.ponr_window_s")
            .map(|s| {
                g1_model::flags::window_s(s)
                    .map_err(|e| err("tracc.ponr_window_s", format!("`{s}`: {e}")))
            })
            .transpose()?;
        let tau_star_s = meta
            .get("tracc.tau_star_s")
            .map(|s| {
                g1_model::flags::non_negative_s(s)
                    .map_err(|e| err("tracc.tau_star_s", format!("`{s}`: {e}")))
            })
            .transpose()?;
        let extra = meta
            .iter()
            .filter_map(|(k, v)| {
                k.strip_prefix("tracc.extra.")
                    .map(|k| (k.to_string(), v.clone()))
            })
            .collect();

        let mut params = BTreeMap::new();
        let (mut mean, mut var, mut count) = (None, None, None);
        for (tname, view) in st.tensors() {
            let data = view.data();
            match view.dtype() {
                Dtype::F32 => {
                    let xs = data
                        .chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect();
                    params.insert(
                        tname.clone(),
                        Param {
                            shape: view.shape().to_vec(),
                            data: xs,
                        },
                    );
                }
                Dtype::F64 => {
                    let xs: Vec<f64> = data
                        .chunks_exact(8)
                        .map(|c| {
                            f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])
                        })
                        .collect();
                    match tname.as_str() {
                        MEAN => mean = Some(xs),
                        VAR => var = Some(xs),
                        COUNT => count = xs.first().copied(),
                        _ => return Err(err(&tname, "unexpected f64 tensor".into())),
                    }
                }
                other => return Err(err(&tname, format!("unsupported dtype {other:?}"))),
            }
        }
        let d = config.obs_dim();
        let mean = mean.ok_or_else(|| err(MEAN, "missing".into()))?;
        let var = var.ok_or_else(|| err(VAR, "missing".into()))?;
        for (field, xs) in [(MEAN, &mean), (VAR, &var)] {
            if xs.len() != d {
                return Err(err(
                    field,
                    format!("has {} entries, obs_dim is {d}", xs.len()),
                ));
            }
            if let Some(i) = xs.iter().position(|x| !x.is_finite()) {
                return Err(err(field, format!("non-finite value at {i}")));
            }
        }
        if let Some(i) = var.iter().position(|&v| v < 0.0) {
            return Err(err(VAR, format!("negative variance at {i}")));
        }
        for (tname, p) in &params {
            if let Some(i) = p.data.iter().position(|x| !x.is_finite()) {
                return Err(err(tname, format!("non-finite value at {i}")));
            }
        }
        Ok(Checkpoint {
            config,
            params,
            obs_mean: mean,
            obs_var: var,
            obs_count: count.ok_or_else(|| err(COUNT, "missing".into()))?,
            ponr_window_s,
            tau_star_s,
            extra,
        })
    }
}
