//! # runtime: what runs on the robot
//!
//! - [`controller`]: the fixed-step tick with its safety layer (`no_std`, allocation-free);
//! - [`deploy`]: the real robot's start-up (zero torque, ramp, hold, enable) and damping
//!   triggers around the controller (`no_std`, allocation-free);
//! - [`log`]: the tick log: a magic + format-version header, then one checksummed postcard
//!   record per tick (state, observation, action, command, safety state, the backend's
//!   task-layer report, the link's faults) and, at a clean shutdown, a trailer (record count,
//!   running checksum); a reader of every format version from 1 on that reports a truncated or
//!   corrupt log at the record where it breaks, a log without its trailer as cut at record N,
//!   and still yields the intact prefix;
//! - `app` (feature `cli`): what the `runtime` command does — τ resolution, the simulated
//!   run's start state, the 30 Hz loop with its log, replay, and a run's verdict from its log.
//!
//! The record encoding is `no_std` and writes into caller-owned buffers; file I/O needs `std`.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

#[cfg(feature = "cli")]
pub mod app;
pub mod controller;
pub mod deploy;
#[cfg(feature = "cli")]
pub mod deploy_run;
pub mod estimator;
pub mod log;
#[cfg(feature = "cli")]
pub mod robot;

/// The exported ONNX policy drives the controller directly (its `run` does not allocate).
#[cfg(feature = "onnx")]
impl controller::Policy for policy_export::OnnxPolicy {
    fn infer(
        &mut self,
        obs: &[f32],
        action: &mut [f32; g1_model::contract::ACTION_DIM],
    ) -> Result<(), controller::PolicyFault> {
        let input = self.input_mut();
        if input.len() != obs.len() {
            return Err(controller::PolicyFault);
        }
        input.copy_from_slice(obs);
        let out = self.run().map_err(|_| controller::PolicyFault)?;
        if out.len() != action.len() {
            return Err(controller::PolicyFault);
        }
        action.copy_from_slice(out);
        Ok(())
    }
}
