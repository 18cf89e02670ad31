//! The MAWM agent: world model, actor-critic, their optimisers, acting and updating
//! (Algorithm 1's "update θ" and "update ψ, ξ"), and its state for checkpoints.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

use crate::behavior::{AcReport, ActorCritic};
use crate::config::Config;
use crate::error::{MawmError, Result};
use crate::layers::count_params;
use crate::losses::LossReport;
use crate::optim::AdamW;
use crate::rng::{with_init_seed, Rng};
use crate::rssm::RssmState;
use crate::space::ActionSpace;
use crate::world_model::{Batch, WmParamCounts, WmStep, WorldModel};

/// What one update (world model, then actor-critic) reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateReport {
    pub wm: LossReport,
    pub wm_grad_norm: f64,
    pub ac: AcReport,
}

/// Floating-point operations of one update (see [`Agent::update_flops`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateFlops {
    pub world_model: f64,
    pub actor_critic: f64,
}

impl UpdateFlops {
    pub fn total(&self) -> f64 {
        self.world_model + self.actor_critic
    }
}

/// Parameter counts of the whole agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamCounts {
    pub world_model: WmParamCounts,
    pub actor: i64,
    pub critic: i64,
    /// The slow critic (an EMA copy, not trained; not in `total`).
    pub slow_critic: i64,
    /// World model + actor + critic (the trained parameters).
    pub total: i64,
}

/// The recurrent state an acting agent carries between environment steps.
#[derive(Debug)]
pub struct ActCarry {
    pub state: RssmState,
    /// The action taken at the previous step, (E, A).
    pub action: Tensor,
}

/// World model + actor-critic.
pub struct Agent {
    pub vs: nn::VarStore,
    pub wm: WorldModel,
    pub ac: ActorCritic,
    pub wm_opt: AdamW,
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
        let wm_opt = AdamW::from_vars(
            wm_vars
                .iter()
                .map(|(n, t)| (n.clone(), t.shallow_clone()))
                .collect(),
            cfg.wm.optim,
        );
        Ok(Self {
            vs,
            wm,
            ac,
            wm_opt,
            wm_vars,
            space: space.clone(),
        })
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    pub fn action_space(&self) -> &ActionSpace {
        &self.space
    }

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
    /// states (spec §2.6).
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<UpdateReport> {
        let step = self.train_world_model(batch, rng)?;
        let ac = self.train_behavior(&step.starts, rng);
        Ok(UpdateReport {
            wm: step.report,
            wm_grad_norm: step.grad_norm,
            ac,
        })
    }

    /// The world-model half of [`Agent::update`] (Algorithm 1, "update θ").
    pub fn train_world_model(&mut self, batch: &Batch, rng: &mut Rng) -> Result<WmStep> {
        let batch = batch.to_device(self.device());
        self.wm.train_step(&batch, &mut self.wm_opt, rng)
    }

    /// The actor-critic half of [`Agent::update`] (Algorithm 1, "update ψ, ξ"): imagination
    /// from `starts` with the world model frozen.
    pub fn train_behavior(&mut self, starts: &RssmState, rng: &mut Rng) -> AcReport {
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

    /// One acting step for E environments (spec §5.8): encode o_t, filter with the sampled
    /// posterior from the carried state (reset where `is_first`), then sample the actor
    /// (`explore`) or take its mode. `is_first` is read on the host, so a step where no
    /// environment starts an episode skips the reset arithmetic (its result is the carried state
    /// exactly) and never copies the flags to the device.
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
        tch::no_grad(|| {
            let dev = self.device();
            let frames = frames.to_device(dev);
            let e = frames.size()[0];
            debug_assert_eq!(is_first.len() as i64, e, "one is_first flag per frame");
            let embed = self.wm.encoder.forward(&WorldModel::preprocess(&frames));
            let rssm = &self.wm.rssm;
            let post = match carry {
                Some(c) if !is_first.iter().any(|f| *f) => {
                    rssm.filter_step(&c.state, &c.action, &embed, rng).1
                }
                Some(c) => {
                    let flags: Vec<f32> = is_first.iter().map(|f| *f as u8 as f32).collect();
                    let first = Tensor::from_slice(&flags).to_device(dev);
                    rssm.obs_step(&c.state, &c.action, &embed, &first, rng).1
                }
                None => {
                    let init = rssm.initial(e);
                    let action = Tensor::zeros([e, self.space.dim()], (Kind::Float, dev));
                    rssm.filter_step(&init, &action, &embed, rng).1
                }
            };
            let policy = self.ac.actor.policy(&post.feat());
            let action = if explore {
                policy.sample(rng)
            } else {
                policy.mode()
            }
            .detach();
            (
                action.shallow_clone(),
                ActCarry {
                    state: post.detach(),
                    action,
                },
            )
        })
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

    /// Restores [`Agent::state_tensors`]; every variable must be present with its shape.
    pub fn load_state(&mut self, t: &HashMap<String, Tensor>) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for (n, v) in self.vs.variables() {
                let key = format!("params/{}", n.replace('.', "/"));
                let src = t.get(&key).ok_or_else(|| {
                    MawmError::Shape(format!(
                        "checkpoint lacks `{key}` (different preset or action space?)"
                    ))
                })?;
                if src.size() != v.size() {
                    return Err(MawmError::Shape(format!(
                        "`{key}` has shape {:?} in the checkpoint, {:?} in this model",
                        src.size(),
                        v.size()
                    )));
                }
                v.shallow_clone().f_copy_(src)?;
            }
            Ok(())
        })?;
        for (prefix, opt) in [
            ("wm", &mut self.wm_opt),
            ("actor", &mut self.ac.actor_opt),
            ("critic", &mut self.ac.critic_opt),
        ] {
            let pre = format!("opt/{prefix}/");
            let sub: HashMap<String, Tensor> = t
                .iter()
                .filter_map(|(k, v)| {
                    k.strip_prefix(&pre)
                        .map(|rest| (rest.to_string(), v.shallow_clone()))
                })
                .collect();
            opt.load_state(&sub)?;
        }
        let rn = t
            .get("return_norm")
            .ok_or_else(|| MawmError::Shape("checkpoint lacks `return_norm`".into()))?;
        self.ac.return_norm.lo = rn.double_value(&[0]);
        self.ac.return_norm.hi = rn.double_value(&[1]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;

    #[test]
    fn paper_agent_counts() {
        // Spec §11.1: trainable total 45,422,453 for A = 6 (Pong), 45,425,531 for DMC A = 6.
        let cfg = Config::preset(Preset::Paper);
        let a = Agent::new(&cfg, &ActionSpace::Discrete { n: 6 }, Device::Cpu, 0).unwrap();
        let c = a.param_counts();
        assert_eq!(c.actor, 1_574_912 + 513 * 6);
        assert_eq!(c.critic, 1_705_727);
        assert_eq!(c.slow_critic, 1_705_727);
        assert_eq!(c.total, 45_422_453);
        let a = Agent::new(
            &cfg,
            &ActionSpace::Continuous {
                low: vec![-1.0; 6],
                high: vec![1.0; 6],
            },
            Device::Cpu,
            0,
        )
        .unwrap();
        assert_eq!(a.param_counts().total, 45_425_531);
    }

    /// `act` skips the reset when no flag is set; it must match the original formulation,
    /// which always ran `obs_step` with the flags as a tensor.
    #[test]
    fn act_matches_the_always_reset_formulation() {
        let cfg = Config::preset(Preset::Tiny);
        let space = ActionSpace::Discrete { n: 4 };
        let a = Agent::new(&cfg, &space, Device::Cpu, 3).unwrap();
        tch::no_grad(|| {
            let w = a.vs.variables()["wm.rssm.initial"].shallow_clone();
            let _ = w.shallow_clone().copy_(&Tensor::randn(
                [cfg.wm.rssm.deter],
                (Kind::Float, Device::Cpu),
            ));
        });
        let flags = [true, false, false, true, false, false];
        let frames: Vec<Tensor> = (0..flags.len())
            .map(|_| Tensor::randint(256, [1, 3, 64, 64], (Kind::Uint8, Device::Cpu)))
            .collect();
        let reference = || -> Vec<Tensor> {
            let mut rng = Rng::new(11);
            let mut carry: Option<ActCarry> = None;
            let mut out = Vec::new();
            tch::no_grad(|| {
                for (f, first) in frames.iter().zip(flags) {
                    let embed = a.wm.encoder.forward(&WorldModel::preprocess(f));
                    let (prev, act) = match &carry {
                        Some(c) => (c.state.detach(), c.action.shallow_clone()),
                        None => (
                            a.wm.rssm.initial(1),
                            Tensor::zeros([1, 4], (Kind::Float, Device::Cpu)),
                        ),
                    };
                    let flag = Tensor::from_slice(&[(first || carry.is_none()) as u8 as f32]);
                    let (_, post) = a.wm.rssm.obs_step(&prev, &act, &embed, &flag, &mut rng);
                    let action = a.ac.actor.policy(&post.feat()).sample(&mut rng);
                    out.push(Tensor::cat(&[post.feat(), action.shallow_clone()], -1));
                    carry = Some(ActCarry {
                        state: post,
                        action,
                    });
                }
            });
            out
        };
        let mut rng = Rng::new(11);
        let mut carry: Option<ActCarry> = None;
        for ((f, first), want) in frames.iter().zip(flags).zip(reference()) {
            let (action, c) = a.act(f, &[first], carry.as_ref(), true, &mut rng);
            let got = Tensor::cat(&[c.state.feat(), action], -1);
            assert!(got.allclose(&want, 1e-6, 1e-6, false));
            carry = Some(c);
        }
    }

    #[test]
    fn same_seed_same_weights_and_state_round_trip() {
        let cfg = Config::preset(Preset::Tiny);
        let space = ActionSpace::Discrete { n: 3 };
        let a = Agent::new(&cfg, &space, Device::Cpu, 5).unwrap();
        let b = Agent::new(&cfg, &space, Device::Cpu, 5).unwrap();
        let c = Agent::new(&cfg, &space, Device::Cpu, 6).unwrap();
        let w = |x: &Agent| x.vs.variables()["wm.encoder.conv1.weight"].copy();
        assert!(w(&a).equal(&w(&b)));
        assert!(!w(&a).equal(&w(&c)));
        let st: HashMap<String, Tensor> = a.state_tensors().into_iter().collect();
        assert!(st.contains_key("params/wm/encoder/conv1/weight"));
        assert!(st.contains_key("opt/wm/m/wm.encoder.conv1.weight"));
        let mut d = Agent::new(&cfg, &space, Device::Cpu, 6).unwrap();
        d.load_state(&st).unwrap();
        assert!(w(&a).equal(&w(&d)));
        let other = Agent::new(&cfg, &ActionSpace::Discrete { n: 4 }, Device::Cpu, 6).unwrap();
        let mut other = other;
        assert!(other.load_state(&st).is_err());
    }
}
