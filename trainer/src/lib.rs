//! # trainer (library)
//!
//! The learning side of tracc: the policy network in `tch` ([`policy`]), the batched tracking
//! environment ([`env`](mod@env)) and its domain randomisation ([`domain`]), PPO ([`ppo`]) and
//! the training stages ([`train`]); the `trainer` binary wraps this library.

pub mod domain;
pub mod env;
pub mod evaluate;
pub mod policy;
pub mod ppo;
pub mod tracking;
pub mod train;
