//! # trainer (library)
//!
//! The learning side of tracc: the policy network in `tch` ([`policy`]). PPO, environments and
//! the training stages come in later issues; the `trainer` binary wraps this library.

pub mod policy;
