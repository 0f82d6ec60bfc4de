//! The policy network in `tch`: a tokenised transformer actor, an MLP critic and a running
//! observation normaliser, with checkpoints in the format of [`policy_export::checkpoint`].
//!
//! The architecture is defined by [`PolicyConfig`] (shared with the ONNX exporter); the
//! variables created here are exactly [`PolicyConfig::param_shapes`] (tested), so the exporter
//! reads the same tensors this forward pass uses.

use std::path::Path;

use policy_export::PolicyConfig;
use policy_export::checkpoint::{Checkpoint, Param};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

/// Errors of the policy module.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// Bad configuration or checkpoint content.
    #[error("{0}")]
    Invalid(String),
    /// The checkpoint file format.
    #[error(transparent)]
    File(#[from] policy_export::Error),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, PolicyError>;

static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Running mean and variance of raw observations (parallel Welford / Chan et al.), in f64.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningNorm {
    /// Mean.
    pub mean: Vec<f64>,
    /// Variance (population).
    pub var: Vec<f64>,
    /// Samples seen.
    pub count: f64,
}

impl RunningNorm {
    /// Identity statistics (mean 0, variance 1, no samples).
    pub fn new(dim: usize) -> RunningNorm {
        RunningNorm {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 0.0,
        }
    }

    /// Merge a batch of rows (`rows.len()` must be a multiple of the dimension).
    pub fn update(&mut self, rows: &[f32]) -> Result<()> {
        let d = self.mean.len();
        if d == 0 || !rows.len().is_multiple_of(d) {
            return Err(PolicyError::Invalid(format!(
                "normaliser update: {} values is not a multiple of {d}",
                rows.len()
            )));
        }
        let n = (rows.len() / d) as f64;
        if n == 0.0 {
            return Ok(());
        }
        for k in 0..d {
            let col = rows.iter().skip(k).step_by(d).map(|&x| f64::from(x));
            let (mut s, mut s2) = (0.0, 0.0);
            for x in col {
                if !x.is_finite() {
                    return Err(PolicyError::Invalid(format!(
                        "normaliser update: non-finite observation in column {k}"
                    )));
                }
                s += x;
                s2 += x * x;
            }
            let bm = s / n;
            let bv = (s2 / n - bm * bm).max(0.0);
            if self.count == 0.0 {
                self.mean[k] = bm;
                self.var[k] = bv;
            } else {
                let total = self.count + n;
                let delta = bm - self.mean[k];
                self.mean[k] += delta * n / total;
                let m2 = self.var[k] * self.count + bv * n + delta * delta * self.count * n / total;
                self.var[k] = m2 / total;
            }
        }
        self.count += n;
        Ok(())
    }
}

struct Block {
    ln1: nn::LayerNorm,
    q: nn::Linear,
    k: nn::Linear,
    v: nn::Linear,
    o: nn::Linear,
    ln2: nn::LayerNorm,
    ff1: nn::Linear,
    ff2: nn::Linear,
}

/// The actor's layers, by architecture ([`policy_export::config::Arch`]).
enum Actor {
    Transformer {
        encoders: Vec<(nn::Linear, nn::Linear)>,
        token_embed: Tensor,
        blocks: Vec<Block>,
        ln_f: nn::LayerNorm,
        head: Vec<nn::Linear>,
        head_out: nn::Linear,
    },
    Mlp {
        layers: Vec<nn::Linear>,
        out: nn::Linear,
    },
}

/// Actor, critic and normaliser.
pub struct Policy {
    /// The configuration.
    pub config: PolicyConfig,
    /// All trainable variables.
    pub vs: nn::VarStore,
    actor: Actor,
    /// Learned log standard deviation of the actions.
    pub log_std: Tensor,
    critic: Vec<nn::Linear>,
    critic_out: nn::Linear,
    /// Observation statistics.
    pub norm: RunningNorm,
    norm_mean: Tensor,
    norm_inv_std: Tensor,
    /// PoNR window carried into checkpoints and exports.
    pub ponr_window_s: Option<(f64, f64)>,
    /// Measured τ* carried into checkpoints and exports.
    pub tau_star_s: Option<f64>,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("config", &self.config)
            .finish()
    }
}

fn layer_norm(p: nn::Path, dim: usize, eps: f64) -> nn::LayerNorm {
    nn::layer_norm(
        p,
        vec![dim as i64],
        nn::LayerNormConfig {
            eps,
            ..Default::default()
        },
    )
}

fn linear(p: nn::Path, inp: usize, out: usize) -> nn::Linear {
    nn::linear(p, inp as i64, out as i64, Default::default())
}

impl Policy {
    /// A freshly initialised policy; `seed` fixes libtorch's generator for the initial weights.
    ///
    /// libtorch's generator is process-global: concurrent `Policy::new` calls are serialised by a
    /// lock, but any other code drawing from that generator (`Tensor::randn`, dropout, …) while
    /// a policy is being initialised changes its weights. Keep such draws out of processes that
    /// initialise policies concurrently.
    pub fn new(config: PolicyConfig, seed: i64) -> Result<Policy> {
        config.validate().map_err(PolicyError::Invalid)?;
        // libtorch's generator is process-global: hold a lock from seeding to the last initial
        // value so concurrent initialisations cannot interleave (same seed → same weights).
        let _init = INIT_LOCK
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        tch::manual_seed(seed);
        let vs = nn::VarStore::new(Device::Cpu);
        let root = vs.root();
        let actor = &root / "actor";
        let net = if config.arch == policy_export::config::Arch::Mlp {
            let p = &actor / "mlp";
            let mut prev = config.obs_dim();
            let layers = config
                .head_hidden
                .iter()
                .enumerate()
                .map(|(k, &w)| {
                    let l = linear(&p / format!("l{k}"), prev, w);
                    prev = w;
                    l
                })
                .collect();
            Actor::Mlp {
                layers,
                out: linear(&p / "out", prev, config.action_dim),
            }
        } else {
            Self::transformer(&actor, &config)
        };
        let log_std = actor.var(
            "log_std",
            &[config.action_dim as i64],
            nn::Init::Const(config.init_log_std),
        );
        let critic_path = &root / "critic";
        let mut prev = config.obs_dim() + config.critic_extra_dim;
        let critic = config
            .critic_hidden
            .iter()
            .enumerate()
            .map(|(k, &w)| {
                let l = linear(&critic_path / format!("l{k}"), prev, w);
                prev = w;
                l
            })
            .collect();
        let critic_out = linear(&critic_path / "out", prev, 1);
        // Small initial actions: PPO starts near the default pose.
        let last = match &net {
            Actor::Transformer { head_out, .. } => head_out,
            Actor::Mlp { out, .. } => out,
        };
        tch::no_grad(|| last.ws.shallow_clone().f_mul_scalar_(0.01)).map(drop)?;
        let norm = RunningNorm::new(config.obs_dim());
        let mut p = Policy {
            norm_mean: Tensor::zeros([1], (Kind::Float, Device::Cpu)),
            norm_inv_std: Tensor::ones([1], (Kind::Float, Device::Cpu)),
            config,
            vs,
            actor: net,
            log_std,
            critic,
            critic_out,
            norm,
            ponr_window_s: None,
            tau_star_s: None,
        };
        p.refresh_norm();
        Ok(p)
    }

    /// The transformer actor's layers under `actor`.
    fn transformer(actor: &nn::Path, config: &PolicyConfig) -> Actor {
        let t = config.token_dim;
        let encoders = policy_export::config::TOKEN_BLOCKS
            .iter()
            .zip(config.block_dims())
            .map(|(block, dim)| {
                let p = actor / format!("enc_{block}");
                (
                    linear(&p / "l0", dim, config.encoder_hidden),
                    linear(&p / "l1", config.encoder_hidden, t),
                )
            })
            .collect();
        let token_embed = actor.var(
            "token_embed",
            &[3, t as i64],
            nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        );
        let blocks = (0..config.layers)
            .map(|i| {
                let p = actor / format!("block{i}");
                Block {
                    ln1: layer_norm(&p / "ln1", t, config.ln_eps),
                    q: linear(&p / "attn_q", t, t),
                    k: linear(&p / "attn_k", t, t),
                    v: linear(&p / "attn_v", t, t),
                    o: linear(&p / "attn_o", t, t),
                    ln2: layer_norm(&p / "ln2", t, config.ln_eps),
                    ff1: linear(&p / "ff1", t, config.ff_dim),
                    ff2: linear(&p / "ff2", config.ff_dim, t),
                }
            })
            .collect();
        let ln_f = layer_norm(actor / "ln_f", t, config.ln_eps);
        let mut prev = 3 * t;
        let head_path = actor / "head";
        let head = config
            .head_hidden
            .iter()
            .enumerate()
            .map(|(k, &w)| {
                let l = linear(&head_path / format!("l{k}"), prev, w);
                prev = w;
                l
            })
            .collect();
        let head_out = linear(&head_path / "out", prev, config.action_dim);
        Actor::Transformer {
            encoders,
            token_embed,
            blocks,
            ln_f,
            head,
            head_out,
        }
    }

    /// Recompute the f32 normaliser tensors from [`Policy::norm`] (after updating it).
    pub fn refresh_norm(&mut self) {
        let (mean, inv_std) = self.checkpoint_header().normaliser_f32();
        let dev = self.device();
        self.norm_mean = Tensor::from_slice(&mean).to_device(dev);
        self.norm_inv_std = Tensor::from_slice(&inv_std).to_device(dev);
    }

    /// Where the network's variables live.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// Move the network (and its normaliser tensors) to `device`. Policies are always
    /// initialised on the CPU (libtorch's CPU generator), so a seed gives the same initial
    /// weights whatever the training device.
    pub fn set_device(&mut self, device: Device) {
        self.vs.set_device(device);
        self.refresh_norm();
    }

    /// Clamp the exploration standard deviation to at most `max_std` in every action
    /// dimension (in place, outside the autograd graph; smaller values are kept).
    pub fn cap_action_std(&self, max_std: f64) {
        let mut log_std = self.log_std.shallow_clone();
        tch::no_grad(|| {
            let _ = log_std.clamp_max_(max_std.ln());
        });
    }

    /// Normalise raw observations `[B, D]` exactly as the exported graph does (no mask).
    pub fn normalise(&self, obs: &Tensor) -> Tensor {
        let c = self.config.obs_clip as f32;
        ((obs - &self.norm_mean) * &self.norm_inv_std).clamp(f64::from(-c), f64::from(c))
    }

    /// What the actor and the critic receive for raw observations `[B, D]`: normalised and
    /// clipped, the reference block multiplied by the raw `ref_active` (exact zeros from τ on;
    /// [`g1_model::contract::apply_reference_mask`], as the exported graph does).
    pub fn network_input(&self, obs: &Tensor) -> Tensor {
        let x = self.normalise(obs);
        let r0 = (self.config.proprio_dim + self.config.task_dim) as i64;
        let active = obs.narrow(1, r0 + g1_model::contract::REF_ACTIVE_IN_BLOCK as i64, 1);
        let reference = x.narrow(1, r0, self.config.reference_dim as i64) * active;
        Tensor::cat(&[x.narrow(1, 0, r0), reference], 1)
    }

    /// Deterministic action (the Gaussian mean) for raw observations `[B, D]` → `[B, 29]`.
    pub fn actor_mean(&self, obs: &Tensor) -> Tensor {
        let x = self.network_input(obs);
        let (encoders, token_embed, blocks, ln_f, head, head_out) = match &self.actor {
            Actor::Mlp { layers, out } => {
                let mut y = x;
                for l in layers {
                    y = y.apply(l).elu();
                }
                return out.forward(&y);
            }
            Actor::Transformer {
                encoders,
                token_embed,
                blocks,
                ln_f,
                head,
                head_out,
            } => (encoders, token_embed, blocks, ln_f, head, head_out),
        };
        let b = x.size()[0];
        let t = self.config.token_dim as i64;
        let mut start = 0;
        let tokens: Vec<Tensor> = encoders
            .iter()
            .zip(self.config.block_dims())
            .map(|((l0, l1), dim)| {
                let part = x.narrow(1, start, dim as i64);
                start += dim as i64;
                part.apply(l0).elu().apply(l1).unsqueeze(1)
            })
            .collect();
        let mut x = Tensor::cat(&tokens, 1) + token_embed;
        let heads = self.config.heads as i64;
        let dh = t / heads;
        let scale = f64::from(1.0f32 / (dh as f32).sqrt());
        for blk in blocks {
            let h = x.apply(&blk.ln1);
            let split = |l: &nn::Linear| h.apply(l).view([b, 3, heads, dh]).transpose(1, 2);
            let (q, k, v) = (split(&blk.q), split(&blk.k), split(&blk.v));
            let att = (q.matmul(&k.transpose(-2, -1)) * scale).softmax(-1, Kind::Float);
            let ctx = att.matmul(&v).transpose(1, 2).reshape([b, 3, t]);
            x = &x + ctx.apply(&blk.o);
            let h = x.apply(&blk.ln2);
            x = &x + h.apply(&blk.ff1).relu().apply(&blk.ff2);
        }
        let mut y = x.apply(ln_f).reshape([b, 3 * t]);
        for l in head {
            y = y.apply(l).elu();
        }
        head_out.forward(&y)
    }

    /// State values for raw observations `[B, D]` and, for an asymmetric critic, the
    /// privileged block `[B, critic_extra_dim]` → `[B]`. A missing or mis-sized block is an
    /// error, never a silent zero.
    pub fn value(&self, obs: &Tensor, extra: Option<&Tensor>) -> Result<Tensor> {
        let x = self.network_input(obs);
        let want = self.config.critic_extra_dim as i64;
        let mut y = match extra {
            None if want == 0 => x,
            Some(e) if want > 0 && e.size().get(1) == Some(&want) => {
                Tensor::cat(&[x, e.to_kind(Kind::Float)], 1)
            }
            _ => {
                return Err(PolicyError::Invalid(format!(
                    "critic: expected {want} privileged values per row, got {:?}",
                    extra.map(Tensor::size)
                )));
            }
        };
        for l in &self.critic {
            y = y.apply(l).elu();
        }
        Ok(self.critic_out.forward(&y).squeeze_dim(-1))
    }

    /// The checkpoint without parameters (configuration, normaliser, PoNR).
    fn checkpoint_header(&self) -> Checkpoint {
        Checkpoint {
            config: self.config.clone(),
            params: Default::default(),
            obs_mean: self.norm.mean.clone(),
            obs_var: self.norm.var.clone(),
            obs_count: self.norm.count,
            ponr_window_s: self.ponr_window_s,
            tau_star_s: self.tau_star_s,
            extra: Default::default(),
        }
    }

    /// The full checkpoint.
    pub fn to_checkpoint(&self) -> Result<Checkpoint> {
        let mut c = self.checkpoint_header();
        for (name, t) in self.vs.variables() {
            let shape = t.size().iter().map(|&d| d as usize).collect();
            let data = Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).flatten(0, -1))?;
            c.params.insert(name, Param { shape, data });
        }
        Ok(c)
    }

    /// Rebuild a policy from a checkpoint (every variable must be present with its shape).
    pub fn from_checkpoint(c: &Checkpoint) -> Result<Policy> {
        let mut p = Policy::new(c.config.clone(), 0)?;
        let mut vars = p.vs.variables();
        for (name, shape) in c.config.param_shapes() {
            let param = c.param(&name, &shape).map_err(PolicyError::Invalid)?;
            let var = vars
                .get_mut(&name)
                .ok_or_else(|| PolicyError::Invalid(format!("network has no variable `{name}`")))?;
            let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
            tch::no_grad(|| var.f_copy_(&Tensor::from_slice(&param.data).view(dims.as_slice())))?;
        }
        p.norm = RunningNorm {
            mean: c.obs_mean.clone(),
            var: c.obs_var.clone(),
            count: c.obs_count,
        };
        p.ponr_window_s = c.ponr_window_s;
        p.tau_star_s = c.tau_star_s;
        p.refresh_norm();
        Ok(p)
    }

    /// Save a checkpoint file (atomic).
    pub fn save(&self, path: &Path) -> Result<()> {
        Ok(self.to_checkpoint()?.save(path)?)
    }

    /// Load a checkpoint file.
    pub fn load(path: &Path) -> Result<Policy> {
        Self::from_checkpoint(&Checkpoint::load(path)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use g1_model::task::Task;

    fn tiny(task: Task) -> PolicyConfig {
        PolicyConfig {
            encoder_hidden: 16,
            layers: 2,
            ff_dim: 32,
            head_hidden: vec![32, 16],
            critic_hidden: vec![16],
            ..PolicyConfig::paper(task)
        }
    }

    #[test]
    fn variables_are_exactly_the_config_params() {
        let c = PolicyConfig::paper(Task::KickTarget);
        let p = Policy::new(c.clone(), 1).unwrap();
        let mut got: Vec<(String, Vec<usize>)> =
            p.vs.variables()
                .into_iter()
                .map(|(n, t)| (n, t.size().iter().map(|&d| d as usize).collect()))
                .collect();
        got.sort();
        let mut want = c.param_shapes();
        want.sort();
        assert_eq!(got, want);
    }

    #[test]
    fn forward_shapes_and_checkpoint_round_trip() {
        let p = Policy::new(tiny(Task::Football), 3).unwrap();
        // Deterministic inputs: libtorch's global generator is left to the initialisation (see
        // `Policy::new`), so concurrent tests cannot perturb each other's seeded weights.
        let d = p.config.obs_dim();
        let values: Vec<f32> = (0..5 * d)
            .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
            .collect();
        let obs = Tensor::from_slice(&values).view([5, d as i64]);
        let a = p.actor_mean(&obs);
        assert_eq!(a.size(), vec![5, 29]);
        assert_eq!(p.value(&obs, None).unwrap().size(), vec![5]);
        let c = p.to_checkpoint().unwrap();
        let bytes = c.to_bytes().unwrap();
        let back = Checkpoint::from_bytes(&bytes, "mem").unwrap();
        assert_eq!(back, c);
        let q = Policy::from_checkpoint(&back).unwrap();
        assert!(q.actor_mean(&obs).equal(&a));
    }

    #[test]
    fn same_seed_same_weights_even_under_concurrent_initialisation() {
        let weights = |seed: i64| -> Vec<f32> {
            let p = Policy::new(tiny(Task::Flat), seed).unwrap();
            let c = p.to_checkpoint().unwrap();
            c.params.values().flat_map(|p| p.data.clone()).collect()
        };
        let a = weights(5);
        let handles: Vec<_> = (0..4)
            .map(|i| std::thread::spawn(move || weights(5 + (i % 2))))
            .collect();
        let got: Vec<Vec<f32>> = handles.into_iter().map(|h| h.join().unwrap()).collect();
        assert_eq!(got[0], a);
        assert_eq!(got[2], a);
        assert_ne!(got[1], a);
    }

    #[test]
    fn running_norm_matches_two_pass_statistics() {
        let mut n = RunningNorm::new(2);
        let rows: Vec<f32> = (0..20)
            .flat_map(|i| [i as f32, (i * i) as f32 * 0.5])
            .collect();
        n.update(&rows[..14]).unwrap();
        n.update(&rows[14..]).unwrap();
        for k in 0..2 {
            let col: Vec<f64> = rows
                .iter()
                .skip(k)
                .step_by(2)
                .map(|&x| f64::from(x))
                .collect();
            let m = col.iter().sum::<f64>() / col.len() as f64;
            let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / col.len() as f64;
            assert!(
                (n.mean[k] - m).abs() < 1e-9 && (n.var[k] - v).abs() < 1e-6,
                "{k}"
            );
        }
        assert_eq!(n.count, 20.0);
        assert!(n.update(&[f32::NAN, 0.0]).is_err());
    }
}
