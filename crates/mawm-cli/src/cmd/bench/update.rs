//! `mawm bench update`: the cost of one training update at a preset's sizes and batch.
//!
//! Times, on a random batch of the preset's B × T (the update does not depend on what the
//! frames show): the world-model step, the actor-critic step (imagination from the B·T posterior
//! states), both together as the trainer runs them, and one acting step for a single frame.
//! Rounds alternate the step kinds so that a drifting machine affects all of them alike; the
//! median of the rounds is reported. FLOPs come from the layer shapes; the same run measures
//! this machine's fp32 matmul rate, so the achieved rate reads as a fraction of what the CPU or
//! GPU can do. Peak RSS is the process's high-water mark at the end.

use std::time::Instant;

use anyhow::{Context, Result};
use mawm_core::agent::policy::Policy;
use mawm_core::agent::ActCarry;
use mawm_core::agent::Agent;
use mawm_core::config::Config;
use mawm_core::config::Mode;
use mawm_core::env::space::ActionSpace;
use mawm_core::internals::Rng;
use mawm_core::runtime::SpeedPath;
use mawm_core::world_model::Batch;
use serde::Serialize;
use tch::{Device, Kind, Tensor};

/// What to measure.
#[derive(Debug, Clone)]
pub struct Plan {
    pub preset: String,
    pub cfg: Config,
    pub mode: Mode,
    pub device: Device,
    pub rounds: usize,
    pub act_steps: usize,
}

/// Median and minimum of a timed quantity, in seconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Timing {
    pub median_s: f64,
    pub min_s: f64,
}

impl Timing {
    /// The median and minimum of `v` (non-empty).
    pub(crate) fn of(mut v: Vec<f64>) -> Self {
        v.sort_by(|a, b| a.total_cmp(b));
        let n = v.len();
        let median_s = if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        };
        Self {
            median_s,
            min_s: v[0],
        }
    }
}

/// Everything `mawm bench update` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub preset: String,
    pub mode: Mode,
    pub device: String,
    pub threads: i64,
    pub batch_size: i64,
    pub batch_length: i64,
    pub horizon: i64,
    pub action_dim: i64,
    pub params_world_model: i64,
    pub params_total: i64,
    pub rounds: usize,
    pub world_model: Timing,
    pub actor_critic: Timing,
    pub update: Timing,
    /// One acting step for one frame (B = 1): encode, filter, sample the actor.
    pub act: Timing,
    /// The same through the deployable [`mawm_core::agent::policy::Policy`] (frame bytes in, an
    /// `Action` out: what an embedder's control loop pays per frame).
    pub act_policy: Timing,
    pub gflop_world_model: f64,
    pub gflop_actor_critic: f64,
    pub gflop_update: f64,
    pub gflops_world_model: f64,
    pub gflops_update: f64,
    /// fp32 matmul rate measured in this run, same threads and device.
    pub matmul_gflops: f64,
    /// Achieved world-model GFLOP/s as a fraction of the matmul rate.
    pub world_model_fraction_of_matmul: f64,
    pub peak_rss_mib: Option<f64>,
    /// The speed paths switched off for this run (`--without`).
    pub without: Vec<String>,
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

fn time(device: Device, f: impl FnOnce() -> Result<()>) -> Result<f64> {
    sync(device);
    let start = Instant::now();
    f()?;
    sync(device);
    Ok(start.elapsed().as_secs_f64())
}

/// fp32 matmul GFLOP/s: the best of a few timed runs of n × n · n × n products.
fn matmul_rate(device: Device) -> f64 {
    let n: i64 = if device.is_cuda() { 8192 } else { 1024 };
    let x = Tensor::randn([n, n], (Kind::Float, device));
    let y = Tensor::randn([n, n], (Kind::Float, device));
    let reps = if device.is_cuda() { 20 } else { 8 };
    let _ = x.matmul(&y);
    let mut best = 0.0f64;
    for _ in 0..5 {
        sync(device);
        let start = Instant::now();
        for _ in 0..reps {
            let _ = x.matmul(&y);
        }
        sync(device);
        let secs = start.elapsed().as_secs_f64();
        best = best.max(2.0 * (n * n * n) as f64 * reps as f64 / secs / 1e9);
    }
    best
}

/// The process's peak resident set (VmHWM), in MiB; `None` where /proc is not available.
pub fn peak_rss_mib() -> Option<f64> {
    super::memory::proc_status_mib("VmHWM:")
}

/// Warm-up (allocator, kernel selection, oneDNN primitive caches): two updates, a few acting
/// steps of the agent and of a [`Policy`] copied from it. Returns the acting carry, the policy
/// and the frame as bytes.
fn warm_up(
    cfg: &Config,
    agent: &mut Agent,
    batch: &Batch,
    frame: &Tensor,
    rng: &mut Rng,
) -> Result<(ActCarry, Policy, Vec<u8>)> {
    for _ in 0..2 {
        agent.update(batch, rng)?;
    }
    let (_, mut carry) = agent.act(frame, &[true], None, true, rng);
    for _ in 0..5 {
        carry = agent.act(frame, &[false], Some(&carry), true, rng).1;
    }
    let mut policy = Policy::from_agent(cfg, agent)
        .context("copying the agent's acting part")?
        .sampled(cfg.train.seed);
    let frame_bytes: Vec<u8> = Vec::try_from(frame.permute([0, 2, 3, 1]).flatten(0, -1))?;
    for _ in 0..5 {
        policy.act(&frame_bytes)?;
    }
    Ok((carry, policy, frame_bytes))
}

/// What a measurement times: the agent, its random batch and acting frame, warmed up.
pub(crate) struct Rig {
    pub(crate) cfg: Config,
    pub(crate) agent: Agent,
    pub(crate) batch: Batch,
    pub(crate) frame: Tensor,
    pub(crate) frame_bytes: Vec<u8>,
    pub(crate) carry: ActCarry,
    pub(crate) policy: Policy,
    pub(crate) rng: Rng,
    pub(crate) space: ActionSpace,
}

impl Rig {
    /// Builds the agent at the plan's sizes and warms it up ([`warm_up`]).
    pub(crate) fn new(plan: &Plan) -> Result<Self> {
        // The mode is already applied: `plan.cfg` comes from the layering (`--mode`).
        let cfg = plan.cfg.clone();
        cfg.validate()?;
        let space = ActionSpace::Discrete { n: 6 };
        let mut agent =
            Agent::new(&cfg, &space, plan.device, cfg.train.seed).context("building the agent")?;
        let mut rng = Rng::new(cfg.train.seed);
        let (b, t) = (cfg.train.batch_size, cfg.train.batch_length);
        let batch = Batch::random(b, t, space.dim(), cfg.wm.image_size, &mut rng);
        let frame = (rng.uniform(&[1, 3, cfg.wm.image_size, cfg.wm.image_size], Device::Cpu)
            * 255.0)
            .to_kind(Kind::Uint8);
        let (carry, policy, frame_bytes) = warm_up(&cfg, &mut agent, &batch, &frame, &mut rng)?;
        Ok(Self {
            cfg,
            agent,
            batch,
            frame,
            frame_bytes,
            carry,
            policy,
            rng,
            space,
        })
    }

    /// One whole update, timed.
    pub(crate) fn time_update(&mut self, device: Device) -> Result<f64> {
        let (agent, batch, rng) = (&mut self.agent, &self.batch, &mut self.rng);
        time(device, || Ok(agent.update(batch, rng).map(|_| ())?))
    }

    /// The mean time of one acting step of the agent over `steps`.
    pub(crate) fn time_act(&mut self, device: Device, steps: usize) -> Result<f64> {
        let (agent, frame, carry, rng) =
            (&mut self.agent, &self.frame, &mut self.carry, &mut self.rng);
        let total = time(device, || {
            for _ in 0..steps {
                let (action, c) = agent.act(frame, &[false], Some(carry), true, rng);
                // The trainer reads every action back to the host; so does the benchmark.
                let _ = Vec::<f32>::try_from(action.flatten(0, -1).to_device(Device::Cpu))?;
                *carry = c;
            }
            Ok(())
        })?;
        Ok(total / steps as f64)
    }
}

/// Runs the measurement.
pub fn run(plan: &Plan, without: &[SpeedPath]) -> Result<Report> {
    let device = plan.device;
    let mut rig = Rig::new(plan)?;
    let mut rounds = Vec::new();
    for _ in 0..plan.rounds.max(1) {
        rounds.push(time_round(&mut rig, plan.act_steps.max(1), device)?);
    }
    let column = |k: usize| rounds.iter().map(|r| r[k]).collect::<Vec<f64>>();
    let (wm_t, ac_t, up_t, act_t, policy_t) =
        (column(0), column(1), column(2), column(3), column(4));

    let cfg = &rig.cfg;
    let (b, t) = (cfg.train.batch_size, cfg.train.batch_length);
    let flops = rig.agent.update_flops(b, t);
    let params = rig.agent.param_counts();
    let world_model = Timing::of(wm_t);
    let update = Timing::of(up_t);
    let matmul = matmul_rate(device);
    let gflops_wm = flops.world_model / world_model.median_s / 1e9;
    Ok(Report {
        preset: plan.preset.clone(),
        mode: plan.mode,
        device: format!("{device:?}"),
        threads: tch::get_num_threads() as i64,
        batch_size: b,
        batch_length: t,
        horizon: cfg.behavior.horizon,
        action_dim: rig.space.dim(),
        params_world_model: params.world_model.total,
        params_total: params.total,
        rounds: plan.rounds.max(1),
        world_model,
        actor_critic: Timing::of(ac_t),
        update,
        act: Timing::of(act_t),
        act_policy: Timing::of(policy_t),
        gflop_world_model: flops.world_model / 1e9,
        gflop_actor_critic: flops.actor_critic / 1e9,
        gflop_update: flops.total() / 1e9,
        gflops_world_model: gflops_wm,
        gflops_update: flops.total() / update.median_s / 1e9,
        matmul_gflops: matmul,
        world_model_fraction_of_matmul: gflops_wm / matmul,
        peak_rss_mib: peak_rss_mib(),
        without: without.iter().map(|p| p.name().to_string()).collect(),
    })
}

/// One timed round, in seconds: a world-model step, an actor-critic step from its states, a
/// whole update, then one acting step of the agent and one of the exported policy (each the
/// mean over `steps`).
fn time_round(rig: &mut Rig, steps: usize, device: Device) -> Result<[f64; 5]> {
    let mut starts = None;
    let wm = time(device, || {
        starts = Some(
            rig.agent
                .train_world_model(&rig.batch, &mut rig.rng)?
                .starts,
        );
        Ok(())
    })?;
    let starts = starts.context("world-model step returned no states")?;
    let ac = time(device, || {
        rig.agent.train_behavior(&starts, &mut rig.rng)?;
        Ok(())
    })?;
    let up = rig.time_update(device)?;
    let act = rig.time_act(device, steps)?;
    let policy = time(device, || {
        for _ in 0..steps {
            rig.policy.act(&rig.frame_bytes)?;
        }
        Ok(())
    })?;
    Ok([wm, ac, up, act, policy / steps as f64])
}

/// The report as a few readable lines.
pub fn print(r: &Report) {
    println!(
        "mawm bench update: preset {}, mode {:?}, device {}, {} threads; batch {} × {}, imagination {} from {} starts, A = {}",
        r.preset,
        r.mode,
        r.device,
        r.threads,
        r.batch_size,
        r.batch_length,
        r.horizon,
        r.batch_size * r.batch_length,
        r.action_dim
    );
    if !r.without.is_empty() {
        println!("  speed paths switched off: {}", r.without.join(", "));
    }
    println!(
        "parameters: world model {}, trained total {}; median of {} rounds",
        r.params_world_model, r.params_total, r.rounds
    );
    println!("  step            median        min      GFLOP    GFLOP/s");
    let row = |name: &str, t: &Timing, gflop: f64| {
        println!(
            "  {name:<14} {:>8.4} s {:>8.4} s {:>10.2} {:>10.1}",
            t.median_s,
            t.min_s,
            gflop,
            gflop / t.median_s
        );
    };
    row("world model", &r.world_model, r.gflop_world_model);
    row("actor-critic", &r.actor_critic, r.gflop_actor_critic);
    row("update (both)", &r.update, r.gflop_update);
    println!(
        "  act (B = 1)    {:>8.3} ms {:>7.3} ms",
        r.act.median_s * 1e3,
        r.act.min_s * 1e3
    );
    println!(
        "  act (Policy)   {:>8.3} ms {:>7.3} ms",
        r.act_policy.median_s * 1e3,
        r.act_policy.min_s * 1e3
    );
    println!(
        "fp32 matmul rate here: {:.1} GFLOP/s → world-model step at {:.0} % of it",
        r.matmul_gflops,
        r.world_model_fraction_of_matmul * 100.0
    );
    if let Some(m) = r.peak_rss_mib {
        println!("peak RSS: {m:.0} MiB");
    }
}
