//! `trainer bench-train`'s PPO-update table: the time of one [`train::ppo_update`] (4,096
//! samples, [`PpoConfig::default`]'s epochs × minibatches) of our `tch` network beside a
//! PyTorch script doing the same update on the same CPU in the same run.
//!
//! Both sides start from the same weights, the same batch and the same minibatch indices (files
//! written here and read by the peer), so the warm-up update's mean losses and gradient norm
//! must agree: the table's note prints both, as the check that the peer computes the same
//! update. The peer is idiomatic PyTorch over the same ops (`torch.optim.Adam`,
//! `clip_grad_norm_`, `zero_grad()` to `None`); its minibatch index tensors come precomputed
//! (ours shuffle inside the timed update, microseconds).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use g1_model::task::Task;
use policy_export::PolicyConfig;
use rand::{Rng, SeedableRng};
use trainer::policy::Policy;
use trainer::ppo::{self, PpoConfig};
use trainer::train::{self, Adam, Batch, UpdateScope};

/// Samples per update.
const SAMPLES: usize = 4096;
/// Timed updates after the warm-up; the table keeps the fastest.
const TIMED: usize = 3;

/// A synthetic rollout, sample-major like [`Batch`].
struct Data {
    obs: Vec<f32>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

impl Data {
    fn batch(&self) -> Batch<'_> {
        Batch {
            obs: &self.obs,
            critic: &[],
            actions: &self.actions,
            logp: &self.logp,
            values: &self.values,
            advantages: &self.advantages,
            returns: &self.returns,
        }
    }

    /// Everything as little-endian f32, in field order (the peer's `data` file).
    fn bytes(&self) -> Vec<u8> {
        [
            &self.obs,
            &self.actions,
            &self.logp,
            &self.values,
            &self.advantages,
            &self.returns,
        ]
        .iter()
        .flat_map(|v| v.iter().flat_map(|x| x.to_le_bytes()))
        .collect()
    }
}

/// One standard normal draw (Box–Muller), f32.
fn gaussian(rng: &mut impl Rng) -> f32 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// A deterministic rollout of realistic scale: standard normal observations with `ref_active`
/// = 1 in every sample (the whole network is exercised), actions drawn from the fresh policy's
/// spread around zero, their log-probabilities under it plus noise (ratios near 1, as in a
/// real update), standard normal advantages and values, returns = values + noise.
fn synthetic(config: &PolicyConfig, n: usize) -> Data {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x7570_6461_7465);
    let d = config.obs_dim();
    let a = config.action_dim;
    let active = config.proprio_dim + config.task_dim + g1_model::contract::REF_ACTIVE_IN_BLOCK;
    let mut obs: Vec<f32> = (0..n * d).map(|_| gaussian(&mut rng)).collect();
    for row in obs.chunks_mut(d) {
        row[active] = 1.0;
    }
    let std = config.init_log_std.exp() as f32;
    let half_ln_2pi = 0.5 * (std::f32::consts::TAU).ln();
    let mut actions = Vec::with_capacity(n * a);
    let mut logp = Vec::with_capacity(n);
    for _ in 0..n {
        let mut lp = 0.0f32;
        for _ in 0..a {
            let z = gaussian(&mut rng);
            actions.push(std * z);
            lp += -0.5 * z * z - config.init_log_std as f32 - half_ln_2pi;
        }
        logp.push(lp + 0.1 * gaussian(&mut rng));
    }
    let values: Vec<f32> = (0..n).map(|_| gaussian(&mut rng)).collect();
    let advantages = (0..n).map(|_| gaussian(&mut rng)).collect();
    let returns = values.iter().map(|v| v + gaussian(&mut rng)).collect();
    Data {
        obs,
        actions,
        logp,
        values,
        advantages,
        returns,
    }
}

/// One side's result: the fastest timed update (s), its parameter count and the warm-up
/// update's per-minibatch means (policy loss, value loss, entropy, approx KL, clip fraction,
/// gradient norm).
struct Side {
    seconds: f64,
    params: usize,
    means: [f64; 6],
}

fn ours(config: &PolicyConfig, threads: usize, data: &Data, ppo: &PpoConfig) -> Result<Side> {
    tch::set_num_threads(threads as i32);
    let policy = Policy::new(config.clone(), 0)?;
    let params = policy.vs.variables().values().map(|t| t.numel()).sum();
    let mut adam = Adam::new(&policy);
    let batch = data.batch();
    let warm = train::ppo_update(
        &policy,
        &mut adam,
        &batch,
        ppo,
        0,
        ppo.learning_rate,
        UpdateScope::All,
    )?;
    let mut best = f64::INFINITY;
    for seed in 1..=TIMED as u64 {
        let t0 = Instant::now();
        train::ppo_update(
            &policy,
            &mut adam,
            &batch,
            ppo,
            seed,
            ppo.learning_rate,
            UpdateScope::All,
        )?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    let k = warm.minibatches.max(1) as f64;
    Ok(Side {
        seconds: best,
        params,
        means: warm.sums.map(|s| s / k),
    })
}

/// The files the peer reads: initial weights (seed 0, in [`PolicyConfig::param_shapes`] order),
/// the batch, and the minibatch indices of the warm-up and timed updates (seeds 0..=TIMED,
/// each epoch `e` shuffled by `seed ^ e` as [`train::ppo_update`] does).
fn write_peer_files(config: &PolicyConfig, data: &Data, ppo: &PpoConfig, dir: &Path) -> Result<()> {
    let c = Policy::new(config.clone(), 0)?.to_checkpoint()?;
    let mut weights = Vec::new();
    for (name, shape) in config.param_shapes() {
        let p = c.param(&name, &shape).map_err(|e| anyhow!(e))?;
        weights.extend(p.data.iter().flat_map(|x| x.to_le_bytes()));
    }
    std::fs::write(dir.join("weights.f32"), weights)?;
    std::fs::write(dir.join("data.f32"), data.bytes())?;
    let mut indices = Vec::new();
    for seed in 0..=TIMED as u64 {
        for epoch in 0..ppo.epochs {
            for part in ppo::minibatch_indices(SAMPLES, ppo.minibatches, seed ^ epoch as u64) {
                indices.extend(part.iter().flat_map(|i| i.to_le_bytes()));
            }
        }
    }
    std::fs::write(dir.join("indices.i64"), indices)?;
    Ok(())
}

fn peer(
    python: &Path,
    config: &PolicyConfig,
    threads: usize,
    ppo: &PpoConfig,
    dir: &Path,
) -> Result<(Side, String)> {
    let args = serde_json::json!({
        "threads": threads,
        "samples": SAMPLES,
        "timed": TIMED,
        "obs_dim": config.obs_dim(),
        "action_dim": config.action_dim,
        "block_names": policy_export::config::TOKEN_BLOCKS,
        "block_dims": config.block_dims(),
        "ref_offset": config.proprio_dim + config.task_dim,
        "ref_active_in_block": g1_model::contract::REF_ACTIVE_IN_BLOCK,
        "reference_dim": config.reference_dim,
        "token_dim": config.token_dim,
        "encoder_hidden": config.encoder_hidden,
        "layers": config.layers,
        "heads": config.heads,
        "ff_dim": config.ff_dim,
        "head_hidden": config.head_hidden,
        "critic_hidden": config.critic_hidden,
        "init_log_std": config.init_log_std,
        "obs_clip": config.obs_clip,
        "obs_eps": config.obs_eps,
        "ln_eps": config.ln_eps,
        "param_shapes": config.param_shapes(),
        "clip": ppo.clip,
        "value_clip": ppo.value_clip,
        "value_coef": ppo.value_coef,
        "entropy_coef": ppo.entropy_coef,
        "max_grad_norm": ppo.max_grad_norm,
        "lr": ppo.learning_rate,
        "epochs": ppo.epochs,
        "minibatches": ppo.minibatches,
        "weights": dir.join("weights.f32"),
        "data": dir.join("data.f32"),
        "indices": dir.join("indices.i64"),
    });
    let text = crate::bench::run_python(python, PEER, &[args.to_string()])?;
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| format!("unexpected peer output: {text}"))?;
    let v: serde_json::Value =
        serde_json::from_str(line).with_context(|| format!("unexpected peer output: {line}"))?;
    let seconds = v["seconds"]
        .as_f64()
        .context("peer output has no seconds")?;
    let params = v["params"].as_u64().context("peer output has no params")? as usize;
    let means: Vec<f64> = v["means"]
        .as_array()
        .context("peer output has no means")?
        .iter()
        .filter_map(serde_json::Value::as_f64)
        .collect();
    let means: [f64; 6] = means
        .try_into()
        .map_err(|m| anyhow!("peer means: {m:?} is not 6 numbers"))?;
    let got_threads = v["threads"].as_u64().unwrap_or(0) as usize;
    if got_threads != threads {
        bail!("peer ran {got_threads} threads, asked for {threads}");
    }
    let version = v["version"].as_str().unwrap_or("?").to_string();
    Ok((
        Side {
            seconds,
            params,
            means,
        },
        version,
    ))
}

/// Print the PPO-update table (Task::Flat, 4,096 samples, [`PpoConfig::default`]) for the
/// Small preset's network and the method's, at each thread count; the PyTorch column when
/// `python` is given (an interpreter with torch 2.13 and numpy), else it says why it is empty.
pub fn update_table(python: Option<&Path>, threads: &[usize]) -> Result<()> {
    let task = Task::Flat;
    let ppo = PpoConfig::default();
    let networks = [
        ("small (Small preset)", train::small_policy(task)),
        ("method (`PolicyConfig::paper`)", PolicyConfig::paper(task)),
    ];
    let dir = std::env::temp_dir().join(format!("tracc-bench-update-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    println!(
        "\nPPO update: {task}, {SAMPLES} samples, {} epochs × {} minibatches, same weights, batch and minibatch indices on both sides; warm-up, then the fastest of {TIMED}",
        ppo.epochs, ppo.minibatches
    );
    println!(
        "| network | parameters | threads | ours (tch) s/update | PyTorch 2.13 s/update | ours / peer |"
    );
    println!("|---|---:|---:|---:|---:|---:|");
    let mut notes = Vec::new();
    let mut versions = std::collections::BTreeSet::new();
    for (name, config) in &networks {
        let data = synthetic(config, SAMPLES);
        if python.is_some() {
            write_peer_files(config, &data, &ppo, &dir)?;
        }
        for &t in threads {
            let us = ours(config, t, &data, &ppo)?;
            let peer = match python {
                None => Err(anyhow!(
                    "no --python given (e.g. `--python .deps/peer-venv/bin/python`)"
                )),
                Some(py) => peer(py, config, t, &ppo, &dir),
            };
            match peer {
                Ok((them, version)) => {
                    versions.insert(version);
                    let params = if us.params == them.params {
                        us.params.to_string()
                    } else {
                        notes.push(format!(
                            "PARAMETER COUNTS DIFFER for {name}: ours {}, peer {} — the peer is not the same network",
                            us.params, them.params
                        ));
                        format!("ours {} ≠ peer {}", us.params, them.params)
                    };
                    println!(
                        "| {name} | {params} | {t} | {:.3} | {:.3} | {:.2} |",
                        us.seconds,
                        them.seconds,
                        us.seconds / them.seconds
                    );
                    let f = |m: &[f64; 6]| {
                        format!(
                            "policy {:.5}, value {:.5}, KL {:.2e}, clip {:.4}, grad norm {:.4}",
                            m[0], m[1], m[3], m[4], m[5]
                        )
                    };
                    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs()).max(1e-12);
                    let worst = [0, 1, 5]
                        .iter()
                        .map(|&k| rel(us.means[k], them.means[k]))
                        .fold(0.0, f64::max);
                    notes.push(format!(
                        "{name}, {t} thread(s), warm-up update means — ours: {}; peer: {}{}",
                        f(&us.means),
                        f(&them.means),
                        if worst > 1e-3 {
                            format!(" — DIFFER (worst relative {worst:.1e}): not the same update")
                        } else {
                            format!(" (agree, worst relative {worst:.1e})")
                        }
                    ));
                }
                Err(e) => println!(
                    "| {name} | {} | {t} | {:.3} | skipped: {e:#} | – |",
                    us.params, us.seconds
                ),
            }
        }
    }
    if !versions.is_empty() {
        println!(
            "\npeer: torch {} (`torch.optim.Adam`, `clip_grad_norm_`, `torch.set_num_threads`)",
            versions.into_iter().collect::<Vec<_>>().join(", ")
        );
    }
    for n in notes {
        println!("{n}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

const PEER: &str = r#"
import sys, json, time, math
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

a = json.loads(sys.argv[1])
torch.set_num_threads(a["threads"])
torch.manual_seed(0)
HALF_LN_2PI = 0.9189385332046728
N, D, A = a["samples"], a["obs_dim"], a["action_dim"]
t, heads, eh = a["token_dim"], a["heads"], a["encoder_hidden"]
dh = t // heads
scale = float(np.float32(1.0) / np.sqrt(np.float32(dh)))
eps_ln = a["ln_eps"]

class Enc(nn.Module):
    def __init__(s, d):
        super().__init__()
        s.l0, s.l1 = nn.Linear(d, eh), nn.Linear(eh, t)

class Block(nn.Module):
    def __init__(s):
        super().__init__()
        s.ln1 = nn.LayerNorm(t, eps=eps_ln)
        s.attn_q, s.attn_k, s.attn_v, s.attn_o = (nn.Linear(t, t) for _ in range(4))
        s.ln2 = nn.LayerNorm(t, eps=eps_ln)
        s.ff1, s.ff2 = nn.Linear(t, a["ff_dim"]), nn.Linear(a["ff_dim"], t)

class Mlp(nn.Module):
    def __init__(s, inp, hidden, out):
        super().__init__()
        s.hidden = []
        for k, w in enumerate(hidden):
            setattr(s, f"l{k}", nn.Linear(inp, w))
            s.hidden.append(getattr(s, f"l{k}"))
            inp = w
        s.out = nn.Linear(inp, out)
    def forward(s, y):
        for l in s.hidden:
            y = F.elu(l(y))
        return s.out(y)

class Actor(nn.Module):
    def __init__(s):
        super().__init__()
        s.encs = []
        for name, d in zip(a["block_names"], a["block_dims"]):
            setattr(s, f"enc_{name}", Enc(d))
            s.encs.append((getattr(s, f"enc_{name}"), d))
        s.token_embed = nn.Parameter(torch.randn(3, t) * 0.02)
        s.blocks = []
        for i in range(a["layers"]):
            setattr(s, f"block{i}", Block())
            s.blocks.append(getattr(s, f"block{i}"))
        s.ln_f = nn.LayerNorm(t, eps=eps_ln)
        s.head = Mlp(3 * t, a["head_hidden"], A)
        s.log_std = nn.Parameter(torch.full((A,), a["init_log_std"]))

class Policy(nn.Module):
    def __init__(s):
        super().__init__()
        s.actor = Actor()
        s.critic = Mlp(D, a["critic_hidden"], 1)

policy = Policy()
named = dict(policy.named_parameters())
got = sorted((n, list(p.shape)) for n, p in named.items())
want = sorted((n, list(s)) for n, s in a["param_shapes"])
if got != want:
    sys.exit(f"peer network differs: {sorted(set(map(str, got)) ^ set(map(str, want)))}")
w = np.fromfile(a["weights"], dtype=np.float32)
off = 0
with torch.no_grad():
    for n, s in a["param_shapes"]:
        k = int(np.prod(s))
        named[n].copy_(torch.from_numpy(w[off:off + k].copy()).view(s))
        off += k
assert off == w.size, "weights file size"
params = sum(p.numel() for p in policy.parameters())

raw = np.fromfile(a["data"], dtype=np.float32)
sizes = [N * D, N * A, N, N, N, N]
parts, off = [], 0
for k in sizes:
    parts.append(raw[off:off + k])
    off += k
assert off == raw.size, "data file size"
E, M = a["epochs"], a["minibatches"]
flat = np.fromfile(a["indices"], dtype=np.int64).reshape(a["timed"] + 1, E, N)
base, extra = N // M, N % M
def split(row):
    out, start = [], 0
    for p in range(M):
        n = base + (1 if p < extra else 0)
        out.append(torch.from_numpy(row[start:start + n].copy()))
        start += n
    return out
indices = [[split(flat[s, e]) for e in range(E)] for s in range(a["timed"] + 1)]

mean = torch.zeros(D)
inv_std = torch.full((D,), float(np.float32(1.0 / math.sqrt(1.0 + a["obs_eps"]))))
c, r0, R = a["obs_clip"], a["ref_offset"], a["reference_dim"]
ra = r0 + a["ref_active_in_block"]
actor, critic = policy.actor, policy.critic

def network_input(obs):
    x = ((obs - mean) * inv_std).clamp(-c, c)
    active = obs.narrow(1, ra, 1)
    ref = x.narrow(1, r0, R) * active
    return torch.cat([x.narrow(1, 0, r0), ref], 1)

def actor_mean(obs):
    x = network_input(obs)
    b = x.shape[0]
    toks, start = [], 0
    for enc, d in actor.encs:
        part = x.narrow(1, start, d)
        start += d
        toks.append(enc.l1(F.elu(enc.l0(part))).unsqueeze(1))
    x = torch.cat(toks, 1) + actor.token_embed
    for blk in actor.blocks:
        h = blk.ln1(x)
        q, k, v = (l(h).view(b, 3, heads, dh).transpose(1, 2) for l in (blk.attn_q, blk.attn_k, blk.attn_v))
        att = (q.matmul(k.transpose(-2, -1)) * scale).softmax(-1, dtype=torch.float32)
        ctx = att.matmul(v).transpose(1, 2).reshape(b, 3, t)
        x = x + blk.attn_o(ctx)
        h = blk.ln2(x)
        x = x + blk.ff2(F.relu(blk.ff1(h)))
    y = actor.ln_f(x).reshape(b, 3 * t)
    return actor.head(y)

def value(obs):
    return critic(network_input(obs)).squeeze(-1)

opt = torch.optim.Adam(policy.parameters(), lr=a["lr"], betas=(0.9, 0.999), eps=1e-8)
plist = list(policy.parameters())
eps, vc = a["clip"], a["value_clip"]

def update(slot):
    obs_all = torch.tensor(parts[0]).view(N, D)
    act_all = torch.tensor(parts[1]).view(N, A)
    logp_all, val_all, adv_all, ret_all = (torch.tensor(p) for p in parts[2:])
    acc, count = [0.0] * 6, 0
    for e in range(E):
        for idx in indices[slot][e]:
            o = obs_all.index_select(0, idx)
            mu = actor_mean(o)
            log_std = actor.log_std
            z = (act_all.index_select(0, idx) - mu) * (-log_std).exp()
            new_logp = (z.square() * -0.5 - log_std - HALF_LN_2PI).sum(-1)
            entropy = (log_std + (0.5 + HALF_LN_2PI)).sum()
            new_v = value(o)
            adv = adv_all.index_select(0, idx)
            log_ratio = new_logp - logp_all.index_select(0, idx)
            ratio = log_ratio.exp()
            pol = torch.maximum(-adv * ratio, -adv * ratio.clamp(1.0 - eps, 1.0 + eps)).mean()
            ret, old_v = ret_all.index_select(0, idx), val_all.index_select(0, idx)
            unclipped = (new_v - ret).square()
            if vc is None:
                val = unclipped.mean() * 0.5
            else:
                v_clipped = old_v + (new_v - old_v).clamp(-vc, vc)
                val = torch.maximum(unclipped, (v_clipped - ret).square()).mean() * 0.5
            total = pol + val * a["value_coef"] - entropy * a["entropy_coef"]
            with torch.no_grad():
                kl = ((ratio - 1.0) - log_ratio).mean(dtype=torch.float64).item()
                cf = ((ratio - 1.0).abs() > eps).to(torch.float64).mean().item()
            terms = [pol.item(), val.item(), entropy.item()]
            if not all(map(math.isfinite, terms + [total.item()])):
                sys.exit("non-finite loss")
            opt.zero_grad()
            total.backward()
            norm = torch.nn.utils.clip_grad_norm_(plist, a["max_grad_norm"]).item()
            if not math.isfinite(norm):
                sys.exit("non-finite gradient norm")
            opt.step()
            for k, x in enumerate(terms + [kl, cf, norm]):
                acc[k] += x
            count += 1
    return [x / count for x in acc]

means = update(0)
best = float("inf")
for slot in range(1, a["timed"] + 1):
    t0 = time.perf_counter()
    update(slot)
    best = min(best, time.perf_counter() - t0)
print(json.dumps({"seconds": best, "params": params, "means": means,
                  "threads": torch.get_num_threads(), "version": torch.__version__}))
"#;
