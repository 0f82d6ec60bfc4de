//! `runtime --backend g1`: the 30 Hz loop against a real G1 (or the DDS simulated one) through
//! the DDS bridge process, under the deploy start-up and safety rules ([`crate::deploy`]), with
//! the base estimated from the IMU and leg kinematics ([`crate::estimator`]).
//!
//! The loop itself touches neither DDS nor the heap: it reads the newest state from the
//! iceoryx2 link (the bridge writes it), runs the estimator, the supervisor and the policy,
//! writes the command to the link and logs the tick. Before enable the estimator is re-seeded
//! every tick where the robot stands (the world frame is anchored on the floor under it at
//! enable); after enable it integrates.

use std::fs::File;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use g1_model::CONTROL_DT_S;
use g1_model::mjcf::Task;
use hal::shm::ShmHal;
use hal::{Hal, LowState};
use policy_export::{NEED_LIN_VEL, NEED_PELVIS_POSITION, OnnxPolicy};

use crate::app::{
    FaultCounts, ReferenceSampling, ReplayReport, TaskBlockFault, TauSource, check_task_block,
    command_bits, controller_config, load_policy, log_meta, reference_targets, resolve_tau,
};
use crate::deploy::{DeployConfig, Phase, Supervisor};
use crate::estimator::{BaseEstimator, EstimatorConfig};
use crate::log::{DampingReason, LogWriter, Safety, TickRecord, link_fault, operator};

/// Settings of a deploy run.
#[derive(Debug, Clone, PartialEq)]
pub struct DeployOptions {
    /// Task (observation layout; must be the policy's).
    pub task: Task,
    /// The exported policy.
    pub policy: PathBuf,
    /// Reference motion file (`None`: the standing pose).
    pub reference: Option<PathBuf>,
    /// `--tau`.
    pub tau_s: Option<f64>,
    /// How long the policy runs after enable, s.
    pub policy_s: f64,
    /// Give up (damp, exit) if the operator has not enabled within this, s.
    pub max_wait_s: f64,
    /// The robot-facing network interface (name or IPv4).
    pub interface: String,
    /// The iceoryx2 link to the bridge.
    pub link: String,
    /// Start `runtime bridge` as a child process (else one must be running on `link`).
    pub spawn_bridge: bool,
    /// Estimate the base (else the backend supplies no pelvis position / velocity and a
    /// policy that needs them is refused).
    pub estimator: bool,
    /// Read the operator's keys from standard input (`s` start, `e` enable, `q` e-stop).
    pub keyboard: bool,
    /// Start-up and safety numbers.
    pub deploy: DeployConfig,
    /// Tick log to write.
    pub log: PathBuf,
}

/// What a deploy run did.
#[derive(Debug, Clone, PartialEq)]
pub struct DeploySummary {
    /// Ticks run.
    pub ticks: u64,
    /// τ and its source.
    pub tau_s: f64,
    /// Where τ came from.
    pub tau_source: TauSource,
    /// Tick the policy was enabled at.
    pub enabled_at: Option<u64>,
    /// Tick damping began, and why.
    pub damping: Option<(u64, DampingReason)>,
    /// Records logged (the log ends with its trailer).
    pub records: u64,
    /// What went wrong on the link.
    pub faults: FaultCounts,
}

/// Kills the bridge child when the run ends (SIGTERM, then wait).
struct BridgeChild(Child);

impl Drop for BridgeChild {
    fn drop(&mut self) {
        // SAFETY: sending a signal to our own child's pid.
        unsafe {
            libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM);
        }
        let until = Instant::now() + Duration::from_secs(3);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The policy's needs the backend cannot meet, named (`estimator`: whether the base is
/// estimated).
pub fn unmet_needs(needs: &[String], estimator: bool) -> Vec<String> {
    needs
        .iter()
        .filter(|n| {
            let base = n.as_str() == NEED_PELVIS_POSITION || n.as_str() == NEED_LIN_VEL;
            !base || !estimator
        })
        .cloned()
        .collect()
}

/// Read the operator's keys from standard input in a thread: `s` start and `e` enable set
/// [`operator`] bits in `bits`, `q` (or `x`, `stop`, `estop`) sets `estop`.
pub fn keyboard(bits: Arc<AtomicU8>, estop: Arc<AtomicBool>) {
    std::thread::spawn(move || {
        let stdin = std::io::stdin();
        for line in stdin.lock().lines() {
            let Ok(line) = line else { break };
            match line.trim() {
                "s" | "start" => {
                    bits.fetch_or(operator::START, Ordering::SeqCst);
                }
                "e" | "enable" => {
                    bits.fetch_or(operator::ENABLE, Ordering::SeqCst);
                }
                "q" | "x" | "stop" | "estop" => estop.store(true, Ordering::SeqCst),
                _ => {}
            }
        }
    });
}

/// Run the deploy loop (module docs).
pub fn run(opts: &DeployOptions) -> Result<DeploySummary> {
    let reference = opts
        .reference
        .as_deref()
        .map(motion::Reference::read_any)
        .transpose()?;
    let policy_name = opts.policy.display().to_string();
    let mut policy = load_policy(&opts.policy, opts.task)?;
    let unmet = unmet_needs(&policy.metadata().needs, opts.estimator);
    if !unmet.is_empty() {
        bail!(
            "{policy_name} observes {} (tracc.needs), which the g1 backend cannot supply without \
             its base estimator: the robot measures neither; enable the estimator or use a \
             policy trained without them",
            unmet.join(", ")
        );
    }
    if !(opts.policy_s.is_finite() && opts.policy_s > 0.0) {
        bail!("--duration {}: must be a positive time", opts.policy_s);
    }
    let (tau_s, tau_source) = resolve_tau(opts.tau_s, policy.metadata(), &policy_name)?;
    let meta = log_meta(
        opts.task,
        &opts.policy,
        tau_s,
        "g1",
        opts.reference.as_deref(),
    )?;
    let _bridge = if opts.spawn_bridge {
        let exe =
            std::env::current_exe().context("the runtime's own path (to start the bridge)")?;
        let child = Command::new(exe)
            .args([
                "bridge",
                "--network-interface",
                &opts.interface,
                "--link",
                &opts.link,
            ])
            .stdin(Stdio::null())
            .spawn()
            .context("start `runtime bridge`")?;
        Some(BridgeChild(child))
    } else {
        None
    };
    let mut link = ShmHal::open(&opts.link, Duration::from_secs(15))
        .map_err(|e| anyhow!("the bridge's link `{}`: {e}", opts.link))?;
    let file = File::create(&opts.log).with_context(|| format!("create {}", opts.log.display()))?;
    let mut log = LogWriter::new(file, &meta)?;
    let sampling = ReferenceSampling::Interpolated;
    let origin = reference.as_ref().map(|r| {
        let t = reference_targets(r, 0.0, sampling);
        (t.root_in_world_m, t.root_quat_wxyz)
    });
    let mut sup = Supervisor::new(
        opts.deploy,
        controller_config(opts.task, tau_s, reference.as_ref(), policy.metadata()),
        origin,
    );
    let bits = Arc::new(AtomicU8::new(0));
    let estop = crate::robot::signal_flag();
    if opts.keyboard {
        keyboard(Arc::clone(&bits), Arc::clone(&estop));
    }
    let dim = sup.controller().layout().task_dim();
    let mut task_block = [0f32; g1_model::contract::MAX_TASK_DIM];
    let mut state = LowState::default();
    let mut rec = TickRecord::default();
    let mut est: Option<BaseEstimator> = None;
    let mut last_robot_tick: Option<u32> = None;
    let mut damping: Option<(u64, DampingReason)> = None;
    let mut damped_ticks = 0u32;
    let mut faults = FaultCounts::default();
    let period = Duration::from_secs_f64(CONTROL_DT_S);
    let started = Instant::now();
    let max_wait_ticks = (opts.max_wait_s / CONTROL_DT_S).round() as u64;
    let policy_ticks = (opts.policy_s / CONTROL_DT_S).round() as u64;
    let mut k: u64 = 0;
    loop {
        let deadline = started + period.mul_f64(k as f64);
        if let Some(sleep) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(sleep);
        }
        let read = link.read(&mut state);
        let fresh = read.is_ok();
        match read {
            Ok(()) => {}
            Err(hal::HalError::NoData) => faults.stale_ticks += 1,
            Err(e) => {
                faults.stale_ticks += 1;
                faults.read_errors += 1;
                if faults.read_errors == 1 {
                    eprintln!("runtime: tick {k}: the link failed to read ({e}): no state");
                }
            }
        }
        let mut block_fault = None;
        if fresh {
            let q: [f64; g1_model::NUM_JOINTS] =
                core::array::from_fn(|i| f64::from(state.motors[i].q_rad));
            let quat = state.imu.quat_wxyz.map(f64::from);
            let base = match (&mut est, sup.phase()) {
                (Some(e), Phase::Policy) => {
                    let dt_s = match last_robot_tick {
                        Some(t) if state.robot.reported == 1 && state.robot.robot_tick > t => {
                            f64::from(state.robot.robot_tick - t) * 1e-3
                        }
                        _ => CONTROL_DT_S,
                    };
                    e.update(dt_s, &quat, &state.imu.acc_m_s2.map(f64::from), &q)
                }
                _ => {
                    let e =
                        BaseEstimator::standing(EstimatorConfig::default(), [0.0; 2], &quat, &q);
                    let s = e.state();
                    est = Some(e);
                    s
                }
            };
            last_robot_tick = Some(state.robot.robot_tick);
            if opts.estimator {
                state.base.pelvis_in_world_m = base.pelvis_in_world_m.map(|x| x as f32);
                state.base.lin_vel_in_world_m_s = base.lin_vel_in_world_m_s.map(|x| x as f32);
                state.base.valid = 1;
            }
            let slot = link.task_slot();
            let got = if slot.len as usize == dim {
                task_block[..dim].copy_from_slice(slot.block());
                Ok(())
            } else {
                Err(TaskBlockFault::Size {
                    got: slot.len,
                    want: dim as u32,
                })
            };
            if let Err(e) = check_task_block(got, &task_block[..dim]) {
                faults.task_block += 1;
                if faults.task_block == 1 {
                    eprintln!("runtime: tick {k}: {e}: the policy gets none (damping)");
                }
                block_fault = Some(e);
            }
        }
        let estop_now = estop.load(Ordering::SeqCst);
        if estop_now && faults.estop_tick.is_none() {
            faults.estop_tick = Some(k);
        }
        let targets = reference
            .as_ref()
            .map(|r| reference_targets(r, sup.policy_time_s(), sampling));
        let ops = bits.swap(0, Ordering::SeqCst);
        let given: &[f32] = if block_fault.is_some() {
            &[]
        } else {
            &task_block[..dim]
        };
        sup.tick(
            fresh.then_some(&state),
            given,
            ops,
            estop_now,
            targets,
            &mut policy,
            &mut rec,
        );
        if block_fault.is_some() {
            rec.link_faults |= link_fault::TASK_BLOCK;
        }
        if let Err(e) = link.write(&rec.command) {
            faults.command_failed += 1;
            rec.link_faults |= link_fault::COMMAND_FAILED;
            rec.safety = sup.fault(DampingReason::CommandFailed);
            if faults.command_failed == 1 {
                eprintln!(
                    "runtime: tick {}: the link refused the command ({e}): damping, still sending it",
                    rec.tick
                );
            }
        }
        log.write(&rec)?;
        if let (None, Safety::Damping(reason)) = (damping, rec.safety) {
            damping = Some((rec.tick, reason));
            eprintln!("runtime: damping from tick {} ({reason:?})", rec.tick);
        }
        if damping.is_some() {
            // Keep sending damping for a second, then leave the robot damped.
            damped_ticks += 1;
            if damped_ticks > 30 {
                break;
            }
        } else {
            let over = match sup.enabled_at() {
                Some(at) => k >= at + policy_ticks,
                None => k >= max_wait_ticks,
            };
            if over {
                sup.finish();
            }
        }
        k += 1;
    }
    let records = log.records();
    log.finish()?;
    Ok(DeploySummary {
        ticks: k + 1,
        tau_s,
        tau_source,
        enabled_at: sup.enabled_at(),
        damping,
        records,
        faults,
    })
}

/// Re-run the supervisor on a deploy log's states and inputs and check every command bit for
/// bit (the states in the log carry the base estimate the controller saw); returns the records
/// verified and how the log ended.
#[allow(clippy::too_many_arguments)]
pub fn replay_report(
    bytes: &[u8],
    name: &Path,
    policy: &mut OnnxPolicy,
    reference: Option<&motion::Reference>,
    task: Task,
    tau_s: f64,
    start: usize,
    version: u32,
) -> Result<ReplayReport> {
    let sampling = ReferenceSampling::of_log_version(version);
    let origin = reference.map(|r| {
        let t = reference_targets(r, 0.0, sampling);
        (t.root_in_world_m, t.root_quat_wxyz)
    });
    let mut sup = Supervisor::new(
        DeployConfig::default(),
        controller_config(task, tau_s, reference, policy.metadata()),
        origin,
    );
    let dim = sup.controller().layout().task_dim();
    let offset = sup.controller().layout().task_offset();
    let mut task_block = [0f32; g1_model::contract::MAX_TASK_DIM];
    let mut rec = TickRecord::default();
    let mut verified = 0;
    let mut recs = crate::log::records_of_version(bytes, start, version);
    for logged in recs.by_ref() {
        let Ok(logged) = logged else {
            // A broken record: the end says which.
            break;
        };
        if !logged.obs.is_empty() {
            task_block[..dim].copy_from_slice(&logged.obs[offset..offset + dim]);
        }
        let given: &[f32] = if logged.link_faults & link_fault::TASK_BLOCK != 0 {
            &[]
        } else {
            &task_block[..dim]
        };
        if matches!(logged.safety, Safety::Damping(DampingReason::RunEnded)) {
            sup.finish();
        }
        let targets = reference.map(|r| reference_targets(r, sup.policy_time_s(), sampling));
        sup.tick(
            logged.state.as_ref(),
            given,
            logged.operator,
            logged.estop,
            targets,
            policy,
            &mut rec,
        );
        if logged.link_faults & link_fault::COMMAND_FAILED != 0 {
            rec.safety = sup.fault(DampingReason::CommandFailed);
        }
        let same = rec.safety == logged.safety
            && rec.command.mode == logged.command.mode
            && command_bits(&rec.command) == command_bits(&logged.command);
        if !same {
            bail!(
                "{}: tick {}: replayed command differs from the log (safety {:?} vs {:?})",
                name.display(),
                logged.tick,
                rec.safety,
                logged.safety
            );
        }
        verified += 1;
    }
    Ok(ReplayReport {
        verified,
        end: recs.end(),
    })
}
