//! The math of proximal policy optimisation (Schulman et al. 2017), as rsl_rl runs it:
//! generalised advantage estimation, diagonal-Gaussian log-probabilities and entropy, the
//! clipped surrogate and clipped value losses, the KL-adaptive learning rate, minibatch
//! shuffling and gradient-norm clipping.
//!
//! Nothing here owns a network or an optimiser: the training loop gathers a rollout, calls
//! [`gae`], then for [`PpoConfig::epochs`] passes over [`minibatch_indices`] evaluates the policy,
//! calls [`ppo_loss`], back-propagates [`LossTerms::total`], calls [`clip_grad_norm`] and steps.
//!
//! Rollouts are stored time-major: the sample of env `i` at step `t` is at index
//! `t * n_envs + i`. No function here draws from libtorch's process-global generator; the
//! shuffle uses its own [`SplitMix64`].

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// `0.5 · ln 2π`, the per-dimension constant of the Gaussian log-density.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Errors of the PPO module.
#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    /// An input value or a loss term is NaN or infinite. `index` is the flat (time-major) index
    /// into the named input, or `None` for a scalar loss term.
    #[error(
        "non-finite `{name}`{}",
        index.map(|i| format!(" at index {i}")).unwrap_or_default()
    )]
    NonFinite {
        /// The input (`rewards`, `values`, `last_values`) or loss term (`policy`, `value`,
        /// `entropy`, `total`).
        name: &'static str,
        /// Flat index into the input; `None` for a scalar.
        index: Option<usize>,
    },
    /// A slice has the wrong number of elements.
    #[error("`{name}` has {got} elements, expected {expected}")]
    LengthMismatch {
        /// The input.
        name: &'static str,
        /// Required length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A tensor has the wrong shape.
    #[error("`{name}` has shape {got:?}, expected {expected:?}")]
    Shape {
        /// The input.
        name: &'static str,
        /// Required shape.
        expected: Vec<i64>,
        /// Actual shape.
        got: Vec<i64>,
    },
    /// A bad argument or configuration value.
    #[error("{0}")]
    Invalid(String),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, PpoError>;

/// Generalised advantage estimation (Schulman et al. 2016) over a time-major `[T, N]` rollout.
///
/// - `rewards`, `values`, `dones`: `T · n_envs` entries each, index `t * n_envs + i`.
///   `values[k]` is V(s_t) of the state the action was taken in.
/// - `dones[t * n_envs + i]`: the episode of env `i` ended after step `t`, so nothing is
///   bootstrapped across it. Time-outs are passed as done too: the caller has already added
///   γ·V(final state) to their reward.
/// - `last_values[i]`: V(s_T) of the state after the last step (`n_envs` entries).
///
/// δ_t = r_t + γ·V_{t+1}·(1 − d_t) − V_t and A_t = δ_t + γλ·(1 − d_t)·A_{t+1}, accumulated in f64.
/// Returns `(advantages, returns)` with `returns = advantages + values` (the value targets).
/// An empty rollout (`T = 0`) gives two empty vectors.
///
/// Errors: `n_envs == 0`, γ or λ outside `[0, 1]`, a length that does not fit (named), or a
/// non-finite entry of `rewards`, `values` or `last_values` (named, with its flat index).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    n_envs: usize,
    gamma: f64,
    lambda: f64,
) -> Result<(Vec<f32>, Vec<f32>)> {
    if n_envs == 0 {
        return Err(PpoError::Invalid("gae: n_envs must be at least 1".into()));
    }
    for (name, x) in [("gamma", gamma), ("lambda", lambda)] {
        if !(0.0..=1.0).contains(&x) {
            return Err(PpoError::Invalid(format!(
                "gae: {name} = {x} is outside [0, 1]"
            )));
        }
    }
    let len = rewards.len();
    if !len.is_multiple_of(n_envs) {
        return Err(PpoError::Invalid(format!(
            "gae: `rewards` has {len} elements, not a multiple of n_envs = {n_envs}"
        )));
    }
    check_len("values", values.len(), len)?;
    check_len("dones", dones.len(), len)?;
    check_len("last_values", last_values.len(), n_envs)?;
    check_finite("rewards", rewards)?;
    check_finite("values", values)?;
    check_finite("last_values", last_values)?;

    let steps = len / n_envs;
    let mut advantages = vec![0.0f32; len];
    let mut returns = vec![0.0f32; len];
    for (i, &last) in last_values.iter().enumerate() {
        let mut next_value = f64::from(last);
        let mut next_adv = 0.0f64;
        for t in (0..steps).rev() {
            let k = t * n_envs + i;
            let not_done = if dones[k] { 0.0 } else { 1.0 };
            let v = f64::from(values[k]);
            let delta = f64::from(rewards[k]) + gamma * next_value * not_done - v;
            let a = delta + gamma * lambda * not_done * next_adv;
            advantages[k] = a as f32;
            returns[k] = (a + v) as f32;
            next_adv = a;
            next_value = v;
        }
    }
    Ok((advantages, returns))
}

fn check_len(name: &'static str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(PpoError::LengthMismatch {
            name,
            expected,
            got,
        })
    }
}

fn check_finite(name: &'static str, xs: &[f32]) -> Result<()> {
    match xs.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => Err(PpoError::NonFinite {
            name,
            index: Some(index),
        }),
    }
}

/// Log-density of `actions` `[B, A]` under diagonal Gaussians with means `mean` `[B, A]` and the
/// shared log standard deviations `log_std` `[A]`, summed over the action dimensions → `[B]`:
/// Σ_a −½((a − μ)/σ)² − log σ − ½ ln 2π. Differentiable in `mean` and `log_std`.
pub fn gaussian_log_prob(mean: &Tensor, log_std: &Tensor, actions: &Tensor) -> Tensor {
    let z = (actions - mean) * (-log_std).exp();
    (z.square() * -0.5 - log_std - HALF_LN_2PI).sum_dim_intlist(-1, false, None::<Kind>)
}

/// Entropy of a diagonal Gaussian with log standard deviations `log_std` `[A]` (independent of
/// the mean) → scalar: Σ_a ½ + ½ ln 2π + log σ_a. Differentiable in `log_std`.
pub fn gaussian_entropy(log_std: &Tensor) -> Tensor {
    (log_std + (0.5 + HALF_LN_2PI)).sum(None::<Kind>)
}

/// How the learning rate evolves between minibatches.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum LrSchedule {
    /// Keep [`PpoConfig::learning_rate`].
    #[default]
    Fixed,
    /// rsl_rl's KL-adaptive rate (see [`adapt_learning_rate`]).
    AdaptiveKl {
        /// The KL divergence per update aimed at.
        target_kl: f64,
        /// Floor of the learning rate.
        min_lr: f64,
        /// Ceiling of the learning rate.
        max_lr: f64,
    },
}

impl LrSchedule {
    /// rsl_rl's KL-adaptive rate aimed at `target_kl`, within its range ([1e-5, 1e-2]).
    pub fn rsl_rl(target_kl: f64) -> LrSchedule {
        let [min_lr, max_lr] = RSL_RL_LR_RANGE;
        LrSchedule::AdaptiveKl {
            target_kl,
            min_lr,
            max_lr,
        }
    }
}

/// The floor and ceiling of rsl_rl's adaptive learning rate.
pub const RSL_RL_LR_RANGE: [f64; 2] = [1e-5, 1e-2];

/// PPO hyper-parameters. [`Default`] gives the method's values; missing fields in a serialised
/// configuration take their default, unknown fields are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Surrogate clip ε: the ratio is clamped to `[1 − ε, 1 + ε]` (0.2).
    pub clip: f64,
    /// Value clip: the new value may move at most this far from the old one before the clipped
    /// loss takes over; `None` is the plain squared error (`Some(0.2)`).
    pub value_clip: Option<f64>,
    /// Weight of the value loss in the total (1.0).
    pub value_coef: f64,
    /// Weight of the entropy bonus, subtracted from the total (0.005).
    pub entropy_coef: f64,
    /// Largest global gradient L2 norm before clipping (1.0).
    pub max_grad_norm: f64,
    /// Passes over each rollout (6).
    pub epochs: usize,
    /// Minibatches per pass (8).
    pub minibatches: usize,
    /// Initial (or fixed) learning rate (2e-5).
    pub learning_rate: f64,
    /// Learning-rate schedule ([`LrSchedule::Fixed`]).
    pub schedule: LrSchedule,
    /// Normalise the advantages with [`normalize`] before the loss, over the whole rollout as
    /// rsl_rl does by default (true).
    pub normalize_advantages: bool,
    /// Largest exploration standard deviation per action dimension, in action units: the
    /// policy's `log_std` is clamped to `ln(max)` at the start of a stage (a later stage
    /// inherits its predecessor's std) and after every Adam step; `None`: unbounded. The method
    /// states none (`None`). Reason for a bound at small scale, measured on 2 cores: under the
    /// entropy bonus at 128 worlds the std drifts up (0.5 → 1.2 over the tracker's 60 min,
    /// 1.65 by the end of the kick's unified stage, 4.8 in its task-only ablation) and the
    /// training episodes end by noise long before the release time.
    pub max_action_std: Option<f64>,
    /// A critic warm-up: this many first iterations of a stage update the critic alone (by
    /// the value loss; the actor, its std and the learning rate stay as they are), so that a
    /// stage with a new reward (a completion stage inheriting the tracker's critic, fitted to
    /// the tracking return) does not move its actor on advantages of the wrong value
    /// function. The method states none (0). Reason for it at small scale, measured on the
    /// kick's unified stage: from the tracker's critic the first iterations' clip fraction is
    /// 0.7–0.8 and the approximate KL 0.3–0.9 per iteration — the inherited attempt is
    /// moved hardest exactly when the advantages mean least. With 20 of them and the rate at
    /// 1e-5 the same stage kept the attempt (`small`'s completion default:
    /// `complete::completion_recipe` in the trainer binary).
    pub critic_warmup_iterations: usize,
    /// Discount γ (0.99).
    pub gamma: f64,
    /// GAE λ (0.95).
    pub lambda: f64,
}

impl Default for PpoConfig {
    fn default() -> PpoConfig {
        PpoConfig {
            clip: 0.2,
            value_clip: Some(0.2),
            value_coef: 1.0,
            entropy_coef: 0.005,
            max_grad_norm: 1.0,
            epochs: 6,
            minibatches: 8,
            learning_rate: 2e-5,
            schedule: LrSchedule::Fixed,
            normalize_advantages: true,
            max_action_std: None,
            critic_warmup_iterations: 0,
            gamma: 0.99,
            lambda: 0.95,
        }
    }
}

impl PpoConfig {
    /// Check that every value is usable: positive finite `clip`, `value_clip`, `max_grad_norm`
    /// and `learning_rate` (and `max_action_std` when set); finite non-negative coefficients; at least one epoch and one
    /// minibatch; γ and λ in `[0, 1]`; for the adaptive schedule a positive `target_kl` and
    /// `0 < min_lr ≤ max_lr`.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(PpoError::Invalid(format!("ppo.{name} = {x} must be > 0")))
            }
        };
        let non_negative = |name: &str, x: f64| {
            if x.is_finite() && x >= 0.0 {
                Ok(())
            } else {
                Err(PpoError::Invalid(format!("ppo.{name} = {x} must be ≥ 0")))
            }
        };
        let unit = |name: &str, x: f64| {
            if (0.0..=1.0).contains(&x) {
                Ok(())
            } else {
                Err(PpoError::Invalid(format!(
                    "ppo.{name} = {x} must be in [0, 1]"
                )))
            }
        };
        positive("clip", self.clip)?;
        if let Some(c) = self.value_clip {
            positive("value_clip", c)?;
        }
        non_negative("value_coef", self.value_coef)?;
        non_negative("entropy_coef", self.entropy_coef)?;
        positive("max_grad_norm", self.max_grad_norm)?;
        positive("learning_rate", self.learning_rate)?;
        if let Some(s) = self.max_action_std {
            positive("max_action_std", s)?;
        }
        unit("gamma", self.gamma)?;
        unit("lambda", self.lambda)?;
        if self.epochs == 0 || self.minibatches == 0 {
            return Err(PpoError::Invalid(
                "ppo.epochs and ppo.minibatches must be at least 1".into(),
            ));
        }
        if let LrSchedule::AdaptiveKl {
            target_kl,
            min_lr,
            max_lr,
        } = self.schedule
        {
            positive("target_kl", target_kl)?;
            positive("min_lr", min_lr)?;
            positive("max_lr", max_lr)?;
            if min_lr > max_lr {
                return Err(PpoError::Invalid(format!(
                    "ppo.schedule: min_lr = {min_lr} exceeds max_lr = {max_lr}"
                )));
            }
        }
        Ok(())
    }
}

/// The next learning rate after an update whose KL divergence was `kl`, by rsl_rl's rule:
/// `kl > 2·target` → `lr / 1.5` (not below `min_lr`); `0 < kl < target / 2` → `lr · 1.5` (not
/// above `max_lr`); otherwise unchanged. [`LrSchedule::Fixed`] and a NaN `kl` leave `lr` as is.
/// Like rsl_rl, a KL of exactly 0 (the first minibatch, before the policy moved) does not raise
/// the rate.
pub fn adapt_learning_rate(lr: f64, kl: f64, schedule: &LrSchedule) -> f64 {
    match *schedule {
        LrSchedule::Fixed => lr,
        LrSchedule::AdaptiveKl {
            target_kl,
            min_lr,
            max_lr,
        } => {
            if kl > 2.0 * target_kl {
                (lr / 1.5).max(min_lr)
            } else if kl < target_kl / 2.0 && kl > 0.0 {
                (lr * 1.5).min(max_lr)
            } else {
                lr
            }
        }
    }
}

/// Advantages normalised to mean 0 and standard deviation 1: `(a − mean) / (std + 1e-8)` with
/// the population standard deviation, computed in f64. Empty in, empty out; a single element
/// (or a constant batch) becomes zeros.
pub fn normalize(adv: &[f32]) -> Vec<f32> {
    if adv.is_empty() {
        return Vec::new();
    }
    let n = adv.len() as f64;
    let mean = adv.iter().map(|&a| f64::from(a)).sum::<f64>() / n;
    let var = adv
        .iter()
        .map(|&a| (f64::from(a) - mean).powi(2))
        .sum::<f64>()
        / n;
    let scale = 1.0 / (var.sqrt() + 1e-8);
    adv.iter()
        .map(|&a| ((f64::from(a) - mean) * scale) as f32)
        .collect()
}

/// The loss of one minibatch and its diagnostics.
#[derive(Debug)]
pub struct LossTerms {
    /// `policy + value_coef · value − entropy_coef · entropy`, a scalar with the graph attached:
    /// call `backward` on it.
    pub total: Tensor,
    /// `value_coef · value`, a scalar with the graph attached: what a critic-only update
    /// (a critic warm-up) calls `backward` on.
    pub value_total: Tensor,
    /// Clipped surrogate loss (to minimise).
    pub policy: f64,
    /// Value loss, `½ · mean` of the (clipped) squared error.
    pub value: f64,
    /// The entropy passed in (before the coefficient).
    pub entropy: f64,
    /// Schulman's k3 estimate of KL(old ‖ new): `mean((ratio − 1) − ln ratio)`.
    pub approx_kl: f64,
    /// Fraction of samples with `|ratio − 1| > ε`.
    pub clip_fraction: f64,
}

/// The PPO loss of one minibatch of `B` samples.
///
/// `new_log_prob`, `new_values` and `entropy` carry the graph of the current policy;
/// `old_log_prob`, `advantages`, `old_values` and `returns` are rollout data (their gradients
/// are not wanted). The per-sample tensors must all have shape `[B]` (no broadcasting) and
/// `entropy` must hold one value. `advantages` are used as given: normalise them beforehand
/// (see [`normalize`] and [`PpoConfig::normalize_advantages`]).
///
/// - ratio = exp(new − old);
/// - policy = mean(max(−A·ratio, −A·clamp(ratio, 1 − ε, 1 + ε)));
/// - value = ½·mean(max((V − R)², (V_old + clamp(V − V_old, −c, c) − R)²)) with
///   `value_clip = Some(c)`, else ½·mean((V − R)²);
/// - total = policy + value_coef·value − entropy_coef·entropy.
///
/// Errors: a shape mismatch (named), or a non-finite policy, value, entropy or total term
/// (named).
#[allow(clippy::too_many_arguments)]
pub fn ppo_loss(
    new_log_prob: &Tensor,
    old_log_prob: &Tensor,
    advantages: &Tensor,
    new_values: &Tensor,
    old_values: &Tensor,
    returns: &Tensor,
    entropy: &Tensor,
    cfg: &PpoConfig,
) -> Result<LossTerms> {
    let shape = new_log_prob.size();
    if shape.len() != 1 {
        return Err(PpoError::Shape {
            name: "new_log_prob",
            expected: vec![shape.iter().product()],
            got: shape,
        });
    }
    for (name, t) in [
        ("old_log_prob", old_log_prob),
        ("advantages", advantages),
        ("new_values", new_values),
        ("old_values", old_values),
        ("returns", returns),
    ] {
        if t.size() != shape {
            return Err(PpoError::Shape {
                name,
                expected: shape,
                got: t.size(),
            });
        }
    }
    if entropy.numel() != 1 {
        return Err(PpoError::Shape {
            name: "entropy",
            expected: Vec::new(),
            got: entropy.size(),
        });
    }
    let entropy = entropy.f_reshape([0i64; 0])?;

    let eps = cfg.clip;
    let log_ratio = new_log_prob - old_log_prob;
    let ratio = log_ratio.exp();
    let surrogate = -advantages * &ratio;
    let surrogate_clipped = -advantages * ratio.clamp(1.0 - eps, 1.0 + eps);
    let policy = surrogate.maximum(&surrogate_clipped).mean(None::<Kind>);

    let unclipped = (new_values - returns).square();
    let value = match cfg.value_clip {
        Some(c) => {
            let v_clipped = old_values + (new_values - old_values).clamp(-c, c);
            let clipped = (v_clipped - returns).square();
            unclipped.maximum(&clipped).mean(None::<Kind>) * 0.5
        }
        None => unclipped.mean(None::<Kind>) * 0.5,
    };
    let value_total = &value * cfg.value_coef;
    let total = &policy + &value_total - &entropy * cfg.entropy_coef;

    let (approx_kl, clip_fraction) = tch::no_grad(|| -> Result<(f64, f64)> {
        let kl = ((&ratio - 1.0) - &log_ratio)
            .mean(Kind::Double)
            .f_double_value(&[])?;
        let clipped = (&ratio - 1.0)
            .abs()
            .gt(eps)
            .to_kind(Kind::Double)
            .mean(Kind::Double)
            .f_double_value(&[])?;
        Ok((kl, clipped))
    })?;
    let scalar = |name: &'static str, t: &Tensor| -> Result<f64> {
        let x = t.f_double_value(&[])?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(PpoError::NonFinite { name, index: None })
        }
    };
    let policy = scalar("policy", &policy)?;
    let value = scalar("value", &value)?;
    let entropy = scalar("entropy", &entropy)?;
    scalar("total", &total)?;
    Ok(LossTerms {
        total,
        value_total,
        policy,
        value,
        entropy,
        approx_kl,
        clip_fraction,
    })
}

/// SplitMix64 (Steele, Lea & Flood 2014; Vigna's reference constants): a tiny, fast,
/// deterministic 64-bit generator, here for shuffling without libtorch's global generator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator whose sequence is fixed by `seed`.
    pub fn new(seed: u64) -> SplitMix64 {
        SplitMix64 { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform integer in `0..bound` (Lemire's multiply-and-reject, unbiased); 0 when
    /// `bound` is 0.
    pub fn below(&mut self, bound: u64) -> u64 {
        if bound == 0 {
            return 0;
        }
        let threshold = bound.wrapping_neg() % bound;
        loop {
            let m = u128::from(self.next_u64()) * u128::from(bound);
            if (m as u64) >= threshold {
                return (m >> 64) as u64;
            }
        }
    }
}

/// A deterministic shuffle of `0..n` (Fisher–Yates driven by [`SplitMix64`] seeded with `seed`)
/// cut into `minibatches` contiguous parts whose sizes differ by at most one (the first
/// `n % minibatches` parts hold one more). Every index appears exactly once.
///
/// Edge cases: `minibatches == 0` or `n == 0` gives no minibatches (an empty vector; reject
/// `minibatches == 0` up front with [`PpoConfig::validate`]); `minibatches > n` gives `n`
/// minibatches of one index each, so none is empty.
pub fn minibatch_indices(n: usize, minibatches: usize, seed: u64) -> Vec<Vec<i64>> {
    let parts = minibatches.min(n);
    if parts == 0 {
        return Vec::new();
    }
    let mut idx: Vec<i64> = (0..n as i64).collect();
    let mut rng = SplitMix64::new(seed);
    for i in (1..n).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        idx.swap(i, j);
    }
    let (base, extra) = (n / parts, n % parts);
    let mut out = Vec::with_capacity(parts);
    let mut start = 0;
    for p in 0..parts {
        let len = base + usize::from(p < extra);
        out.push(idx[start..start + len].to_vec());
        start += len;
    }
    out
}

/// Clip gradients by their global L2 norm, like `torch.nn.utils.clip_grad_norm_`.
///
/// Computes the L2 norm over the `.grad()` of every parameter (undefined gradients are skipped)
/// in f64; when it exceeds `max_norm`, scales every gradient in place by
/// `max_norm / (norm + 1e-6)`. Returns the norm before clipping (0 when no gradient is defined).
/// A non-finite norm is returned as is and leaves the gradients untouched: the caller should
/// skip that optimiser step.
pub fn clip_grad_norm(params: &[Tensor], max_norm: f64) -> Result<f64> {
    tch::no_grad(|| {
        let grads: Vec<Tensor> = params
            .iter()
            .map(Tensor::grad)
            .filter(Tensor::defined)
            .collect();
        // Per-gradient sums stay on the device; one read for all (one synchronisation per
        // minibatch on a GPU, half the time on the CPU: `trainer bench-train`).
        let sums: Vec<Tensor> = grads.iter().map(|g| g.square().sum(Kind::Double)).collect();
        let sq = if sums.is_empty() {
            0.0
        } else {
            Tensor::stack(&sums, 0)
                .sum(Kind::Double)
                .f_double_value(&[])?
        };
        let norm = sq.sqrt();
        if norm > max_norm {
            let coef = max_norm / (norm + 1e-6);
            for mut g in grads {
                let _ = g.f_mul_scalar_(coef)?;
            }
        }
        Ok(norm)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    fn assert_all_close(got: &[f32], want: &[f64], tol: f64) {
        assert_eq!(got.len(), want.len());
        for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(close(f64::from(g), w, tol), "index {k}: got {g}, want {w}");
        }
    }

    fn vec_of(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.detach().flatten(0, -1)).unwrap()
    }

    #[test]
    fn gae_by_hand_three_steps_two_envs_one_termination() {
        // γ = 0.9, λ = 0.5 (γλ = 0.45); env 0 terminates after t = 1.
        //   t | r0    r1   | V0   V1  | done0
        //   0 | 1.0   0.5  | 0.5  0.2 |
        //   1 | 0.0   1.0  | 1.0  0.4 | yes
        //   2 | 2.0  -1.0  | 0.3  0.6 |
        //   V(s_3) = (0.7, 0.1)
        // env 0: δ2 = 2 + 0.9·0.7 − 0.3 = 2.33           A2 = 2.33
        //        δ1 = 0 − 1.0 = −1.0 (done: no bootstrap) A1 = −1.0 (no carry)
        //        δ0 = 1 + 0.9·1.0 − 0.5 = 1.4           A0 = 1.4 + 0.45·(−1.0) = 0.95
        // env 1: δ2 = −1 + 0.9·0.1 − 0.6 = −1.51         A2 = −1.51
        //        δ1 = 1 + 0.9·0.6 − 0.4 = 1.14          A1 = 1.14 + 0.45·(−1.51) = 0.4605
        //        δ0 = 0.5 + 0.9·0.4 − 0.2 = 0.66        A0 = 0.66 + 0.45·0.4605 = 0.867225
        // returns = A + V: env 0 (1.45, 0.0, 2.63), env 1 (1.067225, 0.8605, −0.91).
        let rewards = [1.0, 0.5, 0.0, 1.0, 2.0, -1.0];
        let values = [0.5, 0.2, 1.0, 0.4, 0.3, 0.6];
        let dones = [false, false, true, false, false, false];
        let (adv, ret) = gae(&rewards, &values, &dones, &[0.7, 0.1], 2, 0.9, 0.5).unwrap();
        assert_all_close(&adv, &[0.95, 0.867225, -1.0, 0.4605, 2.33, -1.51], 1e-6);
        assert_all_close(&ret, &[1.45, 1.067225, 0.0, 0.8605, 2.63, -0.91], 1e-6);
    }

    #[test]
    fn gae_with_unit_gamma_lambda_is_reward_to_go_plus_bootstrap() {
        // γ = λ = 1, no dones: A_t = Σ_{k ≥ t} r_k + V(s_T) − V_t, returns = Σ_{k ≥ t} r_k + V(s_T).
        // env 0: r = (1, 2, 3), V(s_3) = 10 → returns (16, 15, 13)
        // env 1: r = (−1, 0, 4), V(s_3) = −2 → returns (1, 2, 2)
        let rewards = [1.0, -1.0, 2.0, 0.0, 3.0, 4.0];
        let values = [0.5, 1.5, -0.25, 2.0, 4.0, 0.0];
        let dones = [false; 6];
        let last = [10.0, -2.0];
        let (adv, ret) = gae(&rewards, &values, &dones, &last, 2, 1.0, 1.0).unwrap();
        let want_ret = [16.0, 1.0, 15.0, 2.0, 13.0, 2.0];
        assert_all_close(&ret, &want_ret, 1e-6);
        // Same numbers from the definition.
        for i in 0..2 {
            for t in 0..3 {
                let to_go: f64 = (t..3).map(|k| f64::from(rewards[k * 2 + i])).sum();
                let want = to_go + f64::from(last[i]) - f64::from(values[t * 2 + i]);
                assert!(close(f64::from(adv[t * 2 + i]), want, 1e-6));
            }
        }
    }

    #[test]
    fn gae_rejects_nan_reward_naming_it() {
        let err = gae(
            &[0.0, 1.0, f32::NAN, 0.0],
            &[0.0; 4],
            &[false; 4],
            &[0.0; 2],
            2,
            0.99,
            0.95,
        )
        .unwrap_err();
        assert!(matches!(
            err,
            PpoError::NonFinite {
                name: "rewards",
                index: Some(2)
            }
        ));
        assert_eq!(err.to_string(), "non-finite `rewards` at index 2");
    }

    #[test]
    fn gae_rejects_bad_lengths_and_non_finite_values() {
        let ok = [0.0f32; 4];
        let d = [false; 4];
        let err = gae(&ok, &[0.0; 3], &d, &[0.0; 2], 2, 0.9, 0.9).unwrap_err();
        assert!(matches!(
            err,
            PpoError::LengthMismatch {
                name: "values",
                expected: 4,
                got: 3
            }
        ));
        let err = gae(&ok, &ok, &d[..2], &[0.0; 2], 2, 0.9, 0.9).unwrap_err();
        assert!(matches!(
            err,
            PpoError::LengthMismatch { name: "dones", .. }
        ));
        let err = gae(&ok, &ok, &d, &[0.0; 3], 2, 0.9, 0.9).unwrap_err();
        assert!(matches!(
            err,
            PpoError::LengthMismatch {
                name: "last_values",
                ..
            }
        ));
        assert!(gae(&[0.0; 3], &[0.0; 3], &[false; 3], &[0.0; 2], 2, 0.9, 0.9).is_err());
        assert!(gae(&ok, &ok, &d, &[0.0; 2], 0, 0.9, 0.9).is_err());
        let err = gae(
            &ok,
            &[0.0, 0.0, 0.0, f32::INFINITY],
            &d,
            &[0.0; 2],
            2,
            0.9,
            0.9,
        )
        .unwrap_err();
        assert!(matches!(
            err,
            PpoError::NonFinite {
                name: "values",
                index: Some(3)
            }
        ));
        let err = gae(&ok, &ok, &d, &[0.0, f32::NAN], 2, 0.9, 0.9).unwrap_err();
        assert!(matches!(
            err,
            PpoError::NonFinite {
                name: "last_values",
                index: Some(1)
            }
        ));
        let (a, r) = gae(&[], &[], &[], &[0.0; 2], 2, 0.9, 0.9).unwrap();
        assert!(a.is_empty() && r.is_empty());
    }

    #[test]
    fn gaussian_log_prob_and_entropy_match_closed_form() {
        // μ = (0.5, −1), log σ = (0, ln 2), a = (1.5, 0) → z = (1, 0.5).
        // log p = (−0.5·1 − 0 − ½ln2π) + (−0.5·0.25 − ln 2 − ½ln2π)
        //       = −0.625 − ln 2 − ln 2π = −3.156024247
        // H = 2·(½ + ½ln2π) + 0 + ln 2 = 1 + ln 2π + ln 2 = 3.531024247
        let mean = Tensor::from_slice(&[0.5f32, -1.0]).view([1, 2]);
        let log_std = Tensor::from_slice(&[0.0f32, 2.0f32.ln()]);
        let actions = Tensor::from_slice(&[1.5f32, 0.0]).view([1, 2]);
        let lp = gaussian_log_prob(&mean, &log_std, &actions);
        assert_eq!(lp.size(), vec![1]);
        assert!(close(lp.double_value(&[0]), -3.156_024_247, 1e-6));
        let h = gaussian_entropy(&log_std);
        assert_eq!(h.size(), Vec::<i64>::new());
        assert!(close(h.double_value(&[]), 3.531_024_247, 1e-6));
    }

    /// The 4-sample batch of the loss tests (ε = 0.2, value clip 0.2).
    ///
    /// log ratio = (0, ln 1.5, ln 0.5, ln 1.1) → ratio = (1, 1.5, 0.5, 1.1); A = (1, 2, −1, −2).
    ///   s0: −A·r = −1,   −A·clamp = −1    → −1
    ///   s1: −A·r = −3,   −A·1.2   = −2.4  → −2.4 (clipped)
    ///   s2: −A·r = 0.5,  −A·0.8   = 0.8   → 0.8  (clipped)
    ///   s3: −A·r = 2.2,  −A·1.1   = 2.2   → 2.2
    ///   policy = (−1 − 2.4 + 0.8 + 2.2) / 4 = −0.1; clip fraction = 2/4 = 0.5
    ///   approx KL = mean(r − 1 − ln r) = (0 + 0.0945349 + 0.1931472 + 0.0046898) / 4 = 0.0730930
    /// V_old = (0, 1, 0.5, −1), V = (0.1, 1.5, 0.5, −1.3), R = (0, 2, 1, −1).
    ///   s0: (V−R)² = 0.01, clipped V = 0.1 → 0.01                 → 0.01
    ///   s1: (V−R)² = 0.25, clipped V = 1 + 0.2 = 1.2 → 0.64       → 0.64 (clipped)
    ///   s2: (V−R)² = 0.25, clipped V = 0.5 → 0.25                 → 0.25
    ///   s3: (V−R)² = 0.09, clipped V = −1 − 0.2 = −1.2 → 0.04     → 0.09
    ///   value = ½ · 0.99 / 4 = 0.12375 (unclipped: ½ · 0.6 / 4 = 0.075)
    /// entropy = 3 → total = −0.1 + 1·0.12375 − 0.005·3 = 0.00875.
    fn batch() -> [Tensor; 7] {
        let old_lp = Tensor::from_slice(&[-1.0f32, -2.0, -0.5, 0.25]);
        let log_r = Tensor::from_slice(&[0.0f32, 1.5f32.ln(), 0.5f32.ln(), 1.1f32.ln()]);
        let new_lp = (&old_lp + log_r).detach().set_requires_grad(true);
        [
            new_lp,
            old_lp,
            Tensor::from_slice(&[1.0f32, 2.0, -1.0, -2.0]),
            Tensor::from_slice(&[0.1f32, 1.5, 0.5, -1.3]),
            Tensor::from_slice(&[0.0f32, 1.0, 0.5, -1.0]),
            Tensor::from_slice(&[0.0f32, 2.0, 1.0, -1.0]),
            Tensor::from(3.0f32),
        ]
    }

    #[test]
    fn ppo_loss_terms_by_hand() {
        let [new_lp, old_lp, adv, v, v_old, ret, h] = batch();
        let cfg = PpoConfig::default();
        let l = ppo_loss(&new_lp, &old_lp, &adv, &v, &v_old, &ret, &h, &cfg).unwrap();
        assert!(close(l.policy, -0.1, 1e-6), "{}", l.policy);
        assert!(close(l.value, 0.12375, 1e-6), "{}", l.value);
        assert!(close(l.entropy, 3.0, 1e-12));
        assert!(close(l.approx_kl, 0.073_093, 1e-6), "{}", l.approx_kl);
        assert!(close(l.clip_fraction, 0.5, 1e-12));
        assert_eq!(l.total.size(), Vec::<i64>::new());
        assert!(close(l.total.double_value(&[]), 0.00875, 1e-6));

        let unclipped = PpoConfig {
            value_clip: None,
            ..PpoConfig::default()
        };
        let l = ppo_loss(&new_lp, &old_lp, &adv, &v, &v_old, &ret, &h, &unclipped).unwrap();
        assert!(close(l.value, 0.075, 1e-6), "{}", l.value);
    }

    #[test]
    fn ppo_loss_gradient_flows_to_new_log_prob() {
        // ∂policy/∂new_lp_i = −A_i·r_i/4 where unclipped, 0 where the clipped term is taken:
        // (−1·1/4, 0, 0, 2·1.1/4) = (−0.25, 0, 0, 0.55). The value and entropy terms do not
        // depend on new_lp.
        let [new_lp, old_lp, adv, v, v_old, ret, h] = batch();
        let l = ppo_loss(
            &new_lp,
            &old_lp,
            &adv,
            &v,
            &v_old,
            &ret,
            &h,
            &PpoConfig::default(),
        )
        .unwrap();
        l.total.backward();
        let g = vec_of(&new_lp.grad());
        assert_all_close(&g, &[-0.25, 0.0, 0.0, 0.55], 1e-6);
    }

    #[test]
    fn ppo_loss_reports_non_finite_terms_and_bad_shapes() {
        let [new_lp, old_lp, adv, v, v_old, ret, h] = batch();
        let cfg = PpoConfig::default();
        let nan_adv = Tensor::from_slice(&[1.0f32, f32::NAN, 0.0, 0.0]);
        let err = ppo_loss(&new_lp, &old_lp, &nan_adv, &v, &v_old, &ret, &h, &cfg).unwrap_err();
        assert!(matches!(
            err,
            PpoError::NonFinite {
                name: "policy",
                index: None
            }
        ));
        assert_eq!(err.to_string(), "non-finite `policy`");
        let nan_ret = Tensor::from_slice(&[0.0f32, f32::INFINITY, 0.0, 0.0]);
        let err = ppo_loss(&new_lp, &old_lp, &adv, &v, &v_old, &nan_ret, &h, &cfg).unwrap_err();
        assert!(matches!(err, PpoError::NonFinite { name: "value", .. }));
        let nan_h = Tensor::from(f32::NAN);
        let err = ppo_loss(&new_lp, &old_lp, &adv, &v, &v_old, &ret, &nan_h, &cfg).unwrap_err();
        assert!(matches!(
            err,
            PpoError::NonFinite {
                name: "entropy",
                ..
            }
        ));
        // [B, 1] values would broadcast to [B, B]: rejected.
        let err = ppo_loss(
            &new_lp,
            &old_lp,
            &adv,
            &v.unsqueeze(1),
            &v_old,
            &ret,
            &h,
            &cfg,
        )
        .unwrap_err();
        assert!(matches!(
            err,
            PpoError::Shape {
                name: "new_values",
                ..
            }
        ));
        let err = ppo_loss(&new_lp, &old_lp, &adv, &v, &v_old, &ret, &adv, &cfg).unwrap_err();
        assert!(matches!(
            err,
            PpoError::Shape {
                name: "entropy",
                ..
            }
        ));
    }

    #[test]
    fn normalize_gives_zero_mean_unit_std() {
        // (1, 2, 3, 6): mean 3, population var (4 + 1 + 0 + 9)/4 = 3.5, std 1.8708287
        // → (−1.0690450, −0.5345225, 0, 1.6035675).
        let n = normalize(&[1.0, 2.0, 3.0, 6.0]);
        assert_all_close(&n, &[-1.069_045, -0.534_522_5, 0.0, 1.603_567_5], 1e-6);
        assert!(normalize(&[]).is_empty());
        assert_eq!(normalize(&[5.0]), vec![0.0]);
    }

    #[test]
    fn adapt_learning_rate_follows_rsl_rl() {
        let s = LrSchedule::AdaptiveKl {
            target_kl: 0.01,
            min_lr: 1e-5,
            max_lr: 1e-2,
        };
        // kl > 2·target → ÷1.5
        assert!(close(adapt_learning_rate(3e-4, 0.03, &s), 2e-4, 1e-15));
        // … but not below min_lr
        assert_eq!(adapt_learning_rate(1.2e-5, 0.03, &s), 1e-5);
        // kl < target/2 → ×1.5
        assert!(close(adapt_learning_rate(2e-4, 0.001, &s), 3e-4, 1e-15));
        // … but not above max_lr
        assert_eq!(adapt_learning_rate(9e-3, 0.001, &s), 1e-2);
        // in between, exactly zero, or NaN → unchanged
        assert_eq!(adapt_learning_rate(2e-4, 0.01, &s), 2e-4);
        assert_eq!(adapt_learning_rate(2e-4, 0.02, &s), 2e-4);
        assert_eq!(adapt_learning_rate(2e-4, 0.005, &s), 2e-4);
        assert_eq!(adapt_learning_rate(2e-4, 0.0, &s), 2e-4);
        assert_eq!(adapt_learning_rate(2e-4, f64::NAN, &s), 2e-4);
        // Fixed never changes
        assert_eq!(adapt_learning_rate(2e-5, 1.0, &LrSchedule::Fixed), 2e-5);
        assert_eq!(adapt_learning_rate(2e-5, 1e-9, &LrSchedule::Fixed), 2e-5);
    }

    #[test]
    fn splitmix64_matches_reference_sequence() {
        // Vigna's splitmix64.c seeded with 1234567.
        let mut r = SplitMix64::new(1_234_567);
        assert_eq!(r.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(r.next_u64(), 3_203_168_211_198_807_973);
        assert_eq!(r.next_u64(), 9_817_491_932_198_370_423);
        let mut r = SplitMix64::new(7);
        assert!((0..1000).all(|_| r.below(3) < 3));
        assert_eq!(r.below(0), 0);
    }

    #[test]
    fn minibatch_indices_cover_each_index_once_and_are_seeded() {
        let mb = minibatch_indices(10, 3, 42);
        let sizes: Vec<usize> = mb.iter().map(Vec::len).collect();
        assert_eq!(sizes, vec![4, 3, 3]);
        let mut all: Vec<i64> = mb.concat();
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<i64>>());
        assert_eq!(minibatch_indices(10, 3, 42), mb);
        assert_ne!(minibatch_indices(10, 3, 43), mb);
        // Actually shuffled (the identity has probability 1/10!).
        assert_ne!(mb.concat(), (0..10).collect::<Vec<i64>>());
        // Larger case: every index exactly once.
        let mb = minibatch_indices(1000, 8, 1);
        assert_eq!(mb.len(), 8);
        assert!(mb.iter().all(|m| m.len() == 125));
        let mut seen = vec![0u8; 1000];
        for &k in mb.iter().flatten() {
            seen[k as usize] += 1;
        }
        assert!(seen.iter().all(|&c| c == 1));
    }

    #[test]
    fn minibatch_indices_edge_cases() {
        assert!(minibatch_indices(5, 0, 1).is_empty());
        assert!(minibatch_indices(0, 4, 1).is_empty());
        let mb = minibatch_indices(3, 8, 1);
        assert_eq!(mb.len(), 3);
        assert!(mb.iter().all(|m| m.len() == 1));
        let mut all = mb.concat();
        all.sort_unstable();
        assert_eq!(all, vec![0, 1, 2]);
        assert_eq!(minibatch_indices(1, 1, 9), vec![vec![0]]);
    }

    #[test]
    fn clip_grad_norm_by_hand() {
        // Gradient (3, 4) split over two parameters: norm 5 > 1 → scaled by 1/(5 + 1e-6)
        // → (0.6, 0.8) (to ~1e-7). A parameter without a gradient is skipped.
        let a = Tensor::from_slice(&[1.0f32]).set_requires_grad(true);
        let b = Tensor::from_slice(&[2.0f32]).set_requires_grad(true);
        let unused = Tensor::from_slice(&[0.0f32]).set_requires_grad(true);
        (&a * 3.0 + &b * 4.0).sum(None::<Kind>).backward();
        let params = [a, b, unused];
        let norm = clip_grad_norm(&params, 1.0).unwrap();
        assert!(close(norm, 5.0, 1e-6));
        assert_all_close(&vec_of(&params[0].grad()), &[0.6], 1e-6);
        assert_all_close(&vec_of(&params[1].grad()), &[0.8], 1e-6);
        // Below the limit nothing changes: norm 1 ≤ 10.
        let norm = clip_grad_norm(&params, 10.0).unwrap();
        assert!(close(norm, 1.0, 1e-6));
        assert_all_close(&vec_of(&params[0].grad()), &[0.6], 1e-6);
        // No gradients at all → 0.
        let fresh = [Tensor::from_slice(&[1.0f32]).set_requires_grad(true)];
        assert_eq!(clip_grad_norm(&fresh, 1.0).unwrap(), 0.0);
    }

    #[test]
    fn config_defaults_validate_and_round_trip() {
        let c = PpoConfig::default();
        assert_eq!(c.clip, 0.2);
        assert_eq!(c.value_clip, Some(0.2));
        assert_eq!((c.epochs, c.minibatches), (6, 8));
        assert_eq!(c.learning_rate, 2e-5);
        c.validate().unwrap();
        let adaptive = PpoConfig {
            schedule: LrSchedule::AdaptiveKl {
                target_kl: 0.01,
                min_lr: 1e-5,
                max_lr: 1e-2,
            },
            ..c.clone()
        };
        adaptive.validate().unwrap();
        let json = serde_json::to_string(&adaptive).unwrap();
        let back: PpoConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, adaptive);
        // Missing fields take defaults; unknown ones are rejected.
        let partial: PpoConfig = serde_json::from_str(r#"{"epochs": 5}"#).unwrap();
        assert_eq!(partial.epochs, 5);
        assert_eq!(partial.minibatches, 8);
        assert!(serde_json::from_str::<PpoConfig>(r#"{"epoch": 5}"#).is_err());
        for bad in [
            PpoConfig {
                minibatches: 0,
                ..c.clone()
            },
            PpoConfig {
                clip: 0.0,
                ..c.clone()
            },
            PpoConfig {
                gamma: 1.5,
                ..c.clone()
            },
            PpoConfig {
                schedule: LrSchedule::AdaptiveKl {
                    target_kl: 0.01,
                    min_lr: 1e-2,
                    max_lr: 1e-5,
                },
                ..c.clone()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
