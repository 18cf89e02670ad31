//! The MAWM agent: world model, actor-critic, their optimisers, acting and updating
//! (Algorithm 1's "update θ" and "update ψ, ξ"), and its state for checkpoints.

pub(crate) mod acting;
pub mod policy;

pub use acting::ActCarry;

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Tensor};

use crate::behavior::{AcReport, ActorCritic};
use crate::checkpoint::Loaded;
use crate::config::Config;
use crate::env::space::ActionSpace;
use crate::error::Result;
use crate::nn::layers::count_params;
use crate::optim::AdamW;
use crate::rng::{with_init_seed, Rng};
use crate::world_model::losses::LossReport;
use crate::world_model::rssm::RssmState;
use crate::world_model::{Batch, WmParamCounts, WmStep, WorldModel};

/// What one update (world model, then actor-critic) reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateReport {
    /// The world model's loss terms, harmonizers and entropies.
    pub wm: LossReport,
    /// The world model's global gradient norm before clipping.
    pub wm_grad_norm: f64,
    /// The actor-critic's losses and imagined returns.
    pub ac: AcReport,
}

/// Floating-point operations of one update (see [`Agent::update_flops`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateFlops {
    /// FLOPs of the world-model step.
    pub world_model: f64,
    /// FLOPs of the actor-critic step (imagination and both networks' updates).
    pub actor_critic: f64,
}

impl UpdateFlops {
    /// FLOPs of the whole update.
    pub fn total(&self) -> f64 {
        self.world_model + self.actor_critic
    }
}

/// Parameter counts of the whole agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamCounts {
    /// The world model's parts.
    pub world_model: WmParamCounts,
    /// The actor network.
    pub actor: i64,
    /// The critic network (its slow copy not counted).
    pub critic: i64,
    /// The slow critic (an EMA copy, not trained; not in `total`).
    pub slow_critic: i64,
    /// World model + actor + critic (the trained parameters).
    pub total: i64,
}

/// World model + actor-critic.
pub struct Agent {
    pub(crate) vs: nn::VarStore,
    pub(crate) wm: WorldModel,
    pub(crate) ac: ActorCritic,
    pub(crate) wm_opt: AdamW,
    wm_vars: Vec<(String, Tensor)>,
    space: ActionSpace,
}

impl Agent {
    /// Builds every network on `device`, initialised from `seed` (parameter names `wm/…`,
    /// `actor/…`, `critic/…`, `slow_critic/…`).
    pub fn new(cfg: &Config, space: &ActionSpace, device: Device, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let vs = nn::VarStore::new(device);
        let (wm, ac) = with_init_seed(seed, || -> Result<_> {
            let wm = WorldModel::new(&(vs.root() / "wm"), &cfg.wm, space)?;
            let ac = ActorCritic::new(
                &vs,
                cfg.wm.rssm.feat_dim(),
                space,
                &cfg.behavior,
                cfg.wm.heads.two_hot,
            );
            Ok((wm, ac))
        })?;
        let wm_vars = wm.variables(&vs);
        let mut wm_opt = AdamW::from_vars(
            wm_vars
                .iter()
                .map(|(n, t)| (n.clone(), t.shallow_clone()))
                .collect(),
            cfg.wm.optim,
        );
        if cfg.wm.encoder.cbam_lr_scale != 1.0 {
            for stage in ["cbam_in", "cbam_out"] {
                wm_opt.scale_lr(
                    &format!("wm.encoder.{stage}."),
                    cfg.wm.encoder.cbam_lr_scale,
                );
            }
        }
        Ok(Self {
            vs,
            wm,
            ac,
            wm_opt,
            wm_vars,
            space: space.clone(),
        })
    }

    /// The world model.
    pub fn world_model(&self) -> &WorldModel {
        &self.wm
    }

    /// Every variable of the agent (`wm/…`, `actor/…`, `critic/…`, `slow_critic/…`).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The device the agent's tensors live on.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The environment's action space the agent acts in.
    pub fn action_space(&self) -> &ActionSpace {
        &self.space
    }

    /// Trainable parameters of every part.
    pub fn param_counts(&self) -> ParamCounts {
        let world_model = self.wm.param_counts(&self.vs);
        let actor = count_params(&self.vs, "actor");
        let critic = count_params(&self.vs, "critic");
        let slow_critic = self
            .vs
            .variables()
            .iter()
            .filter(|(n, _)| n.starts_with("slow_critic."))
            .map(|(_, t)| t.numel() as i64)
            .sum();
        ParamCounts {
            world_model,
            actor,
            critic,
            slow_critic,
            total: world_model.total + actor + critic,
        }
    }

    /// One world-model update on `batch`, then one actor-critic update from its posterior
    /// states (spec §2.6). Every reported value stays on the device until the end, where all
    /// of them are read back at once: on a GPU this is the update's only synchronisation.
    /// A non-finite loss or gradient skips that step on the device and is reported as
    /// [`crate::MawmError::NonFinite`] here.
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<UpdateReport> {
        let batch = batch.to_device(self.device());
        let wm = self
            .wm
            .train_step_on_device(&batch, &mut self.wm_opt, rng)?;
        // The actor-critic step counts only if the world model's did.
        let wm_ok = wm.finite.gt(0.5);
        let ac = self
            .ac
            .train_on_device(&self.wm, &self.wm_vars, &wm.starts, &wm_ok, rng);
        let mut all: Vec<&Tensor> = Vec::new();
        let _ = wm.report.map(|t| all.push(t));
        all.extend([&wm.grad_norm, &wm.finite]);
        let _ = ac.report.map(|t| all.push(t));
        all.extend([&ac.finite, &ac.norm.lo, &ac.norm.hi]);
        let values = crate::runtime::readback::read_scalars(&all)?;
        let mut it = values.into_iter();
        let mut next = || it.next().unwrap_or(f64::NAN);
        let wm_report = wm.report.map(|_| next());
        let (wm_grad_norm, wm_finite) = (next(), next());
        let ac_report = ac.report.map(|_| next());
        let (ac_finite, lo, hi) = (next(), next(), next());
        if wm_finite == 0.0 {
            // The actor-critic step was skipped with it (guarded by the same flag).
            self.wm_opt.uncount_step();
            self.ac.actor_opt.uncount_step();
            self.ac.critic_opt.uncount_step();
            return Err(crate::nn::finite::non_finite(
                "world-model",
                &wm_report,
                Some(wm_grad_norm),
            ));
        }
        self.ac.finish(&ac_report, ac_finite, lo, hi)?;
        Ok(UpdateReport {
            wm: wm_report,
            wm_grad_norm,
            ac: ac_report,
        })
    }

    /// [`Agent::update`] without the actor-critic (`train.behavior = false`): the world-model
    /// step alone; the report's actor-critic values are NaN.
    pub fn update_world_model(&mut self, batch: &Batch, rng: &mut Rng) -> Result<UpdateReport> {
        let step = self.train_world_model(batch, rng)?;
        Ok(UpdateReport {
            wm: step.report,
            wm_grad_norm: step.grad_norm,
            ac: AcReport::none(),
        })
    }

    /// The world-model half of [`Agent::update`] (Algorithm 1, "update θ"), read back on its
    /// own.
    pub fn train_world_model(&mut self, batch: &Batch, rng: &mut Rng) -> Result<WmStep> {
        let batch = batch.to_device(self.device());
        self.wm.train_step(&batch, &mut self.wm_opt, rng)
    }

    /// The actor-critic half of [`Agent::update`] (Algorithm 1, "update ψ, ξ"): imagination
    /// from `starts` with the world model frozen, read back on its own.
    pub fn train_behavior(&mut self, starts: &RssmState, rng: &mut Rng) -> Result<AcReport> {
        self.ac.train(&self.wm, &self.wm_vars, starts, rng)
    }

    /// Floating-point operations of one update on a `batch` × `length` batch, from the layer
    /// shapes (a multiply–accumulate counts 2; a backward pass 2 forwards).
    pub fn update_flops(&self, batch: i64, length: i64) -> UpdateFlops {
        let n = batch * length;
        let world_model = 6.0 * self.wm.forward_macs_per_step() as f64 * n as f64;
        let (forward_only, trained) = self.ac.update_macs(&self.wm, n);
        UpdateFlops {
            world_model,
            actor_critic: 2.0 * forward_only as f64 + 6.0 * trained as f64,
        }
    }

    /// One acting step for E environments (spec §5.8), in libtorch's inference mode: the
    /// actions and the carry are read-only inference tensors (use them in any op; `copy` them
    /// before changing them in place or feeding them to a gradient).
    /// # Shapes
    /// frames (E, 3, 64, 64) u8, is_first: E flags → actions (E, A) and the new carry.
    pub fn act(
        &self,
        frames: &Tensor,
        is_first: &[bool],
        carry: Option<&ActCarry>,
        explore: bool,
        rng: &mut Rng,
    ) -> (Tensor, ActCarry) {
        let nets = crate::agent::acting::ActingNets {
            encoder: &self.wm.encoder,
            rssm: &self.wm.rssm,
            actor: &self.ac.actor,
            z_num: self.wm.config().rssm.z_num,
            action_dim: self.space.dim(),
        };
        crate::agent::acting::act(
            &nets,
            &frames.to_device(self.device()),
            is_first,
            carry,
            explore,
            rng,
        )
    }

    /// Every variable and optimiser moment as named tensors (`params/wm/encoder/conv1/weight`,
    /// `opt/wm/m/wm.encoder.conv1.weight`), plus the return normaliser.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .map(|(n, t)| (format!("params/{}", n.replace('.', "/")), t))
            .collect();
        for (prefix, opt) in [
            ("wm", &self.wm_opt),
            ("actor", &self.ac.actor_opt),
            ("critic", &self.ac.critic_opt),
        ] {
            for (n, t) in opt.state_tensors() {
                out.push((format!("opt/{prefix}/{n}"), t));
            }
        }
        let rn = &self.ac.return_norm;
        out.push(("return_norm".into(), Tensor::from_slice(&[rn.lo, rn.hi])));
        out
    }

    /// Restores [`Agent::state_tensors`]; every variable must be present with its kind and
    /// shape, else the error names the file, the tensor, what was expected and what was found.
    pub fn load_state(&mut self, t: &Loaded) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for (n, v) in self.vs.variables() {
                let key = format!("params/{}", n.replace('.', "/"));
                let src = t.checked_like(&key, &v)?;
                v.shallow_clone().f_copy_(src)?;
            }
            Ok(())
        })?;
        for (prefix, opt) in [
            ("wm", &mut self.wm_opt),
            ("actor", &mut self.ac.actor_opt),
            ("critic", &mut self.ac.critic_opt),
        ] {
            opt.load_state(&t.with_prefix(&format!("opt/{prefix}/")))?;
        }
        let rn = t.f64s("return_norm", 2)?;
        self.ac.return_norm.lo = rn[0];
        self.ac.return_norm.hi = rn[1];
        Ok(())
    }
}

#[cfg(test)]
mod tests;
