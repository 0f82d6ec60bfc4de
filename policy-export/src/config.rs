//! The network's shape: everything the trainer's `tch` model and the ONNX graph must agree on.

use g1_model::contract::{self, Layout};
use g1_model::task::Task;
use serde::{Deserialize, Serialize};

/// Configuration of the tokenised-transformer policy (TokenHSI-style) and its critic.
///
/// Actor: three MLP encoders (Linear → ELU → Linear) map the proprioception, task and reference
/// blocks to `token_dim` tokens; a learned per-token embedding is added; `layers` pre-norm
/// transformer encoder layers (`heads`-head self-attention, ReLU feed-forward of `ff_dim`) and a
/// final LayerNorm process the three tokens; the flattened tokens go through the ELU head
/// `head_hidden` to the 29 action means. A state-independent learned log-std gives the Gaussian.
///
/// Critic: a separate ELU MLP (`critic_hidden`) on the whole normalised observation. Kept
/// separate so value regression cannot disturb the actor's features (PPO with shared trunks
/// needs a tuned value-loss weight), and cheap enough that it never dominates an update.
///
/// [`Arch::Mlp`] replaces the actor by an ELU MLP on the whole normalised observation
/// (`head_hidden` its hidden widths; the token fields unused): the network of the public G1
/// trackers (512-256-128), for small budgets. `critic_extra_dim` > 0 makes the critic
/// asymmetric: it also reads that many privileged values the environment writes beside the
/// observation (never exported; the actor alone goes into the ONNX file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// The actor's architecture (older files: the transformer).
    #[serde(default)]
    pub arch: Arch,
    /// Privileged inputs of the critic beyond the observation (older files: none).
    #[serde(default)]
    pub critic_extra_dim: usize,
    /// Task name (selects the task block).
    pub task: String,
    /// Proprioception block size.
    pub proprio_dim: usize,
    /// Task block size.
    pub task_dim: usize,
    /// Reference block size.
    pub reference_dim: usize,
    /// Number of actions.
    pub action_dim: usize,
    /// Token width.
    pub token_dim: usize,
    /// Hidden width of each encoder MLP.
    pub encoder_hidden: usize,
    /// Transformer layers.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Feed-forward width.
    pub ff_dim: usize,
    /// Action head hidden widths.
    pub head_hidden: Vec<usize>,
    /// Critic hidden widths.
    pub critic_hidden: Vec<usize>,
    /// Initial log standard deviation of the action distribution.
    pub init_log_std: f64,
    /// Normalised observations are clipped to ±this.
    pub obs_clip: f64,
    /// Added to the running variance before the square root.
    pub obs_eps: f64,
    /// LayerNorm epsilon.
    pub ln_eps: f64,
}

/// The actor's architecture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arch {
    /// The method's tokenised transformer.
    #[default]
    Transformer,
    /// An ELU MLP over the whole observation.
    Mlp,
}

impl PolicyConfig {
    /// The trackers' small-budget network for a task: an ELU MLP actor 512-256-128 and an
    /// ELU MLP critic of the same widths that also reads `critic_extra_dim` privileged values.
    pub fn mlp(task: Task, critic_extra_dim: usize) -> PolicyConfig {
        PolicyConfig {
            arch: Arch::Mlp,
            critic_extra_dim,
            head_hidden: vec![512, 256, 128],
            critic_hidden: vec![512, 256, 128],
            // The trackers' initial action std of 1.0.
            init_log_std: 0.0,
            ..PolicyConfig::paper(task)
        }
    }

    /// The method's network for a task: 64-d tokens, 4 layers, 2 heads, 512 feed-forward,
    /// a [1024, 512] head.
    pub fn paper(task: Task) -> PolicyConfig {
        let layout = Layout::new(task);
        PolicyConfig {
            arch: Arch::Transformer,
            critic_extra_dim: 0,
            task: task.name().into(),
            proprio_dim: contract::PROPRIO_DIM,
            task_dim: layout.task_dim(),
            reference_dim: contract::REFERENCE_DIM,
            action_dim: contract::ACTION_DIM,
            token_dim: 64,
            encoder_hidden: 256,
            layers: 4,
            heads: 2,
            ff_dim: 512,
            head_hidden: vec![1024, 512],
            critic_hidden: vec![512, 256],
            init_log_std: -1.0,
            obs_clip: 5.0,
            obs_eps: 1e-8,
            ln_eps: 1e-5,
        }
    }

    /// Total observation size.
    pub fn obs_dim(&self) -> usize {
        self.proprio_dim + self.task_dim + self.reference_dim
    }

    /// The task, parsed.
    pub fn task(&self) -> Result<Task, String> {
        self.task
            .parse()
            .map_err(|_| format!("unknown task `{}`", self.task))
    }

    /// The observation layout the network reads: its task, and the reference block its
    /// `reference_dim` names ([`contract::ReferenceBlock::of_dim`]).
    pub fn layout(&self) -> Result<Layout, String> {
        let task = self.task()?;
        let block = contract::ReferenceBlock::of_dim(self.reference_dim).ok_or_else(|| {
            format!(
                "reference_dim is {}, a reference block has {} (the method's) or {} (rich)",
                self.reference_dim,
                contract::REFERENCE_DIM,
                contract::RICH_REFERENCE_DIM
            )
        })?;
        Ok(Layout::with_reference(task, block))
    }

    /// Check the configuration is internally consistent and matches the contract's layout.
    pub fn validate(&self) -> Result<(), String> {
        let layout = self.layout()?;
        let task = layout.task;
        let want = [
            ("proprio_dim", self.proprio_dim, contract::PROPRIO_DIM),
            ("task_dim", self.task_dim, layout.task_dim()),
            ("action_dim", self.action_dim, contract::ACTION_DIM),
        ];
        for (name, got, expected) in want {
            if got != expected {
                return Err(format!(
                    "{name} is {got}, the {task} layout needs {expected}"
                ));
            }
        }
        if self.head_hidden.is_empty() || self.critic_hidden.is_empty() {
            return Err("head_hidden and critic_hidden must be non-empty".into());
        }
        if self.arch == Arch::Mlp {
            return Ok(());
        }
        if self.heads == 0 || !self.token_dim.is_multiple_of(self.heads) {
            return Err(format!(
                "token_dim {} is not divisible by heads {}",
                self.token_dim, self.heads
            ));
        }
        if self.layers == 0 || self.head_hidden.is_empty() || self.critic_hidden.is_empty() {
            return Err("layers, head_hidden and critic_hidden must be non-empty".into());
        }
        Ok(())
    }
}

/// The three token blocks, in token order.
pub const TOKEN_BLOCKS: [&str; 3] = ["proprio", "task", "reference"];

impl PolicyConfig {
    /// Input size of each token block's encoder, in token order.
    pub fn block_dims(&self) -> [usize; 3] {
        [self.proprio_dim, self.task_dim, self.reference_dim]
    }

    /// Every parameter of the actor and critic: name and shape. The `tch` model creates exactly
    /// these variables and the ONNX exporter reads exactly these tensors (both check it).
    pub fn param_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut v: Vec<(String, Vec<usize>)> = Vec::new();
        let linear = |v: &mut Vec<(String, Vec<usize>)>, name: String, inp: usize, out: usize| {
            v.push((format!("{name}.weight"), vec![out, inp]));
            v.push((format!("{name}.bias"), vec![out]));
        };
        if self.arch == Arch::Mlp {
            let mut prev = self.obs_dim();
            for (k, &h) in self.head_hidden.iter().enumerate() {
                linear(&mut v, format!("actor.mlp.l{k}"), prev, h);
                prev = h;
            }
            linear(&mut v, "actor.mlp.out".into(), prev, self.action_dim);
            v.push(("actor.log_std".into(), vec![self.action_dim]));
            self.critic_params(&mut v);
            return v;
        }
        let t = self.token_dim;
        for (block, dim) in TOKEN_BLOCKS.iter().zip(self.block_dims()) {
            linear(
                &mut v,
                format!("actor.enc_{block}.l0"),
                dim,
                self.encoder_hidden,
            );
            linear(
                &mut v,
                format!("actor.enc_{block}.l1"),
                self.encoder_hidden,
                t,
            );
        }
        v.push(("actor.token_embed".into(), vec![3, t]));
        for i in 0..self.layers {
            let b = format!("actor.block{i}");
            for ln in ["ln1", "ln2"] {
                v.push((format!("{b}.{ln}.weight"), vec![t]));
                v.push((format!("{b}.{ln}.bias"), vec![t]));
            }
            for p in ["attn_q", "attn_k", "attn_v", "attn_o"] {
                linear(&mut v, format!("{b}.{p}"), t, t);
            }
            linear(&mut v, format!("{b}.ff1"), t, self.ff_dim);
            linear(&mut v, format!("{b}.ff2"), self.ff_dim, t);
        }
        v.push(("actor.ln_f.weight".into(), vec![t]));
        v.push(("actor.ln_f.bias".into(), vec![t]));
        let mut prev = 3 * t;
        for (k, &h) in self.head_hidden.iter().enumerate() {
            linear(&mut v, format!("actor.head.l{k}"), prev, h);
            prev = h;
        }
        linear(&mut v, "actor.head.out".into(), prev, self.action_dim);
        v.push(("actor.log_std".into(), vec![self.action_dim]));
        self.critic_params(&mut v);
        v
    }

    /// The critic's parameters: an ELU MLP on the observation and the privileged block.
    fn critic_params(&self, v: &mut Vec<(String, Vec<usize>)>) {
        let mut prev = self.obs_dim() + self.critic_extra_dim;
        for (k, &h) in self.critic_hidden.iter().enumerate() {
            v.push((format!("critic.l{k}.weight"), vec![h, prev]));
            v.push((format!("critic.l{k}.bias"), vec![h]));
            prev = h;
        }
        v.push(("critic.out.weight".into(), vec![1, prev]));
        v.push(("critic.out.bias".into(), vec![1]));
    }

    /// Multiply-accumulate count of one actor forward pass (batch 1), for the benchmark's
    /// arithmetic lower bound (FLOPs = 2 × MACs; LayerNorm/softmax/activations excluded).
    pub fn actor_macs(&self) -> u64 {
        if self.arch == Arch::Mlp {
            let mut prev = self.obs_dim() as u64;
            let mut macs = 0;
            for &w in self
                .head_hidden
                .iter()
                .chain(std::iter::once(&self.action_dim))
            {
                macs += prev * w as u64;
                prev = w as u64;
            }
            return macs;
        }
        let t = self.token_dim as u64;
        let h = self.encoder_hidden as u64;
        let enc: u64 = self
            .block_dims()
            .iter()
            .map(|&d| d as u64 * h + h * t)
            .sum();
        let tokens = 3u64;
        let attn_proj = 4 * tokens * t * t;
        let attn_scores = 2 * tokens * tokens * t;
        let ff = 2 * tokens * t * self.ff_dim as u64;
        let blocks = self.layers as u64 * (attn_proj + attn_scores + ff);
        let mut prev = tokens * t;
        let mut head = 0;
        for &w in self
            .head_hidden
            .iter()
            .chain(std::iter::once(&self.action_dim))
        {
            head += prev * w as u64;
            prev = w as u64;
        }
        enc + blocks + head
    }
}
