//! Behaviour learning (paper §3.1, DreamerV3 as in \[T\]; spec §5): imagination of `horizon`
//! states from every posterior state, λ-returns weighted by predicted continuation, percentile
//! return normalisation, REINFORCE (discrete) or dynamics backpropagation (continuous) for the
//! actor, a two-hot critic regularised towards its slow EMA copy. Neither the video nor the
//! motion predictor runs here.

pub(crate) mod actor;
mod cost;
pub(crate) mod critic;
pub(crate) mod returns;

pub use actor::ActorConfig;
pub use critic::CriticConfig;
pub use returns::ReturnNormConfig;

use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

use crate::behavior::actor::Actor;
use crate::behavior::cost::{mlp_macs, prior_step_macs, REUSE_MIN_MACS};
use crate::behavior::critic::{ema_update_if, value_net, ValueNet};
use crate::behavior::returns::{lambda_returns, ReturnNormalizer};
use crate::env::space::ActionSpace;
use crate::nn::twohot::TwoHotConfig;
use crate::optim::{AdamW, OptimConfig};
use crate::rng::Rng;
use crate::world_model::rssm::RssmState;
use crate::world_model::WorldModel;

/// How the actor's gradient is estimated (spec §5.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorGradient {
    /// REINFORCE for discrete actions, dynamics backpropagation for continuous ones.
    Auto,
    /// REINFORCE: the score-function gradient (DreamerV3's choice for discrete actions).
    Reinforce,
    /// Backpropagation through the world model's dynamics (continuous actions).
    Dynamics,
}

/// Actor-critic settings (spec §5, §7); `Default` is \[T\]'s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BehaviorConfig {
    /// The actor network.
    pub actor: ActorConfig,
    /// The critic network.
    pub critic: CriticConfig,
    /// Imagined states per start, the start included (15; Table 8 "imagination horizon").
    pub horizon: i64,
    /// Discount γ (0.997, Table 8).
    pub gamma: f64,
    /// λ of the λ-returns (0.95, Table 8).
    pub lambda: f64,
    /// Entropy coefficient η (3e-4).
    pub entropy: f64,
    /// The return normaliser (percentile scale).
    pub return_norm: ReturnNormConfig,
    /// Adam lr 3e-5, ε 1e-5, clipping 100, no weight decay (spec §5.7).
    pub actor_optim: OptimConfig,
    /// The critic's optimiser.
    pub critic_optim: OptimConfig,
    /// How the actor's gradient is estimated.
    pub actor_gradient: ActorGradient,
    /// Divide the REINFORCE advantage by the return scale S (the DreamerV3 paper; \[T\]: no).
    pub reinforce_normalize_advantage: bool,
}

impl Default for BehaviorConfig {
    fn default() -> Self {
        Self {
            actor: ActorConfig::default(),
            critic: CriticConfig::default(),
            horizon: 15,
            gamma: 0.997,
            lambda: 0.95,
            entropy: 3e-4,
            return_norm: ReturnNormConfig::default(),
            actor_optim: OptimConfig::actor_critic(),
            critic_optim: OptimConfig::actor_critic(),
            actor_gradient: ActorGradient::Auto,
            reinforce_normalize_advantage: false,
        }
    }
}

/// Metrics of one actor-critic update. `T` is `f64`, or a scalar tensor still on the device
/// inside [`crate::agent::Agent::update`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AcReport<T = f64> {
    pub actor_loss: T,
    pub critic_loss: T,
    /// Mean policy entropy over imagined states.
    pub entropy: T,
    /// Mean λ-return and mean imagined reward.
    pub imag_return: T,
    pub imag_reward: T,
    /// Mean critic value.
    pub value: T,
    /// Return scale S = max(1, P95 − P5) after this update.
    pub return_scale: T,
    pub actor_grad_norm: T,
    pub critic_grad_norm: T,
}

impl AcReport {
    /// Every value NaN: no actor-critic update ran.
    pub fn none() -> Self {
        let n = f64::NAN;
        AcReport {
            actor_loss: n,
            critic_loss: n,
            entropy: n,
            imag_return: n,
            imag_reward: n,
            value: n,
            return_scale: n,
            actor_grad_norm: n,
            critic_grad_norm: n,
        }
    }
}

impl<T> AcReport<T> {
    /// Applies `f` to every value, in declaration order.
    pub fn map<'a, U>(&'a self, mut f: impl FnMut(&'a T) -> U) -> AcReport<U> {
        AcReport {
            actor_loss: f(&self.actor_loss),
            critic_loss: f(&self.critic_loss),
            entropy: f(&self.entropy),
            imag_return: f(&self.imag_return),
            imag_reward: f(&self.imag_reward),
            value: f(&self.value),
            return_scale: f(&self.return_scale),
            actor_grad_norm: f(&self.actor_grad_norm),
            critic_grad_norm: f(&self.critic_grad_norm),
        }
    }
}

/// One actor-critic update whose values are still on the device.
#[derive(Debug)]
pub struct AcStep {
    pub(crate) report: AcReport<Tensor>,
    /// Both losses and gradients finite (1.0), as an f64 scalar.
    pub(crate) finite: Tensor,
    /// The return normaliser's new percentiles, to [`ReturnNormalizer::commit`] once read back.
    pub(crate) norm: crate::behavior::returns::NormStep,
}

fn vars_under(vs: &nn::VarStore, prefix: &str) -> Vec<(String, Tensor)> {
    let dot = format!("{prefix}.");
    let mut v: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(n, _)| n.starts_with(&dot))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Actor, critic and slow critic with their optimisers and the return normaliser.
pub struct ActorCritic {
    pub(crate) cfg: BehaviorConfig,
    pub(crate) actor: Actor,
    pub(crate) critic: ValueNet,
    slow: ValueNet,
    critic_vars: Vec<(String, Tensor)>,
    slow_vars: Vec<(String, Tensor)>,
    pub(crate) actor_opt: AdamW,
    pub(crate) critic_opt: AdamW,
    pub(crate) return_norm: ReturnNormalizer,
    reinforce: bool,
    /// [`REUSE_MIN_MACS`]; the tests choose either path.
    reuse_min_macs: i64,
}

impl ActorCritic {
    /// Builds `actor/…`, `critic/…` and the untrained `slow_critic/…` (a copy of the critic)
    /// in `vs`.
    pub fn new(
        vs: &nn::VarStore,
        feat_dim: i64,
        space: &ActionSpace,
        cfg: &BehaviorConfig,
        two_hot: TwoHotConfig,
    ) -> Self {
        let root = vs.root();
        let actor = Actor::new(&(&root / "actor"), feat_dim, space, &cfg.actor);
        let critic = value_net(&(&root / "critic"), feat_dim, &cfg.critic, two_hot);
        let slow = value_net(&(&root / "slow_critic"), feat_dim, &cfg.critic, two_hot);
        let actor_vars = vars_under(vs, "actor");
        let critic_vars = vars_under(vs, "critic");
        let slow_vars = vars_under(vs, "slow_critic");
        tch::no_grad(|| {
            for ((_, s), (_, c)) in slow_vars.iter().zip(&critic_vars) {
                let _ = s.set_requires_grad(false);
                s.shallow_clone().copy_(c);
            }
        });
        let reinforce = match cfg.actor_gradient {
            ActorGradient::Auto => space.is_discrete(),
            ActorGradient::Reinforce => true,
            ActorGradient::Dynamics => false,
        };
        Self {
            cfg: *cfg,
            actor,
            critic,
            slow,
            actor_opt: AdamW::from_vars(actor_vars, cfg.actor_optim),
            critic_opt: AdamW::from_vars(
                critic_vars
                    .iter()
                    .map(|(n, t)| (n.clone(), t.shallow_clone()))
                    .collect(),
                cfg.critic_optim,
            ),
            critic_vars,
            slow_vars,
            return_norm: ReturnNormalizer::new(cfg.return_norm),
            reinforce,
            reuse_min_macs: REUSE_MIN_MACS,
        }
    }

    /// Multiply–accumulates of one update from `starts` start states, from the layer shapes:
    /// (forward-only, trained forward), as `ActorCritic::rollout` runs them. REINFORCE:
    /// forward-only are the H − 1 prior steps of imagination, the reward and continue heads over
    /// H states and the slow critic over H − 1; trained (forward + backward) the critic over all
    /// H (its values are the baselines; states 0…H−2 train it) and the actor over the H − 1
    /// states it acts in where `trains_the_acting_forward`, else the actor's H
    /// draws are forward-only and it is trained over H states. Dynamics backpropagation:
    /// forward-only are imagination (H − 1 prior steps, H actor draws), the heads and the values
    /// over H states and the slow critic over H − 1, trained the actor over H states and the
    /// critic over H − 1; the backward through imagination to the actor is not counted.
    pub fn update_macs(&self, wm: &WorldModel, starts: i64) -> (i64, i64) {
        let wc = wm.config();
        let feat = wc.rssm.feat_dim();
        let mlp = |units: i64, layers: i64, out: i64| mlp_macs(feat, units, layers, out);
        let prior_step = prior_step_macs(wm);
        let actor = self.actor_macs_per_row();
        let critic = mlp(
            self.cfg.critic.units,
            self.cfg.critic.layers,
            wc.heads.two_hot.bins,
        );
        let heads = mlp(wc.heads.units, wc.heads.layers, wc.heads.two_hot.bins)
            + mlp(wc.heads.units, wc.heads.layers, 1);
        let h = self.cfg.horizon;
        if self.reinforce && self.trains_the_acting_forward(starts) {
            let forward_only = starts * ((h - 1) * (prior_step + critic) + h * heads);
            let trained = starts * ((h - 1) * actor + h * critic);
            return (forward_only, trained);
        }
        if self.reinforce {
            let forward_only = starts * ((h - 1) * (prior_step + critic) + h * (actor + heads));
            let trained = starts * (h * actor + h * critic);
            return (forward_only, trained);
        }
        let forward_only =
            starts * ((h - 1) * prior_step + h * (actor + heads + critic) + (h - 1) * critic);
        let trained = starts * (h * actor + (h - 1) * critic);
        (forward_only, trained)
    }

    /// One actor-critic update on imagined rollouts from `starts` (spec §5.7 order). The world
    /// model stays frozen: gradients are taken for the actor's and the critic's parameters only
    /// ([`AdamW::backward_step`] differentiates with respect to its own parameters), so none
    /// reaches `wm_vars`, whose `requires_grad` is never touched.
    pub fn train(
        &mut self,
        wm: &WorldModel,
        wm_vars: &[(String, Tensor)],
        starts: &RssmState,
        rng: &mut Rng,
    ) -> crate::error::Result<AcReport> {
        let always = Tensor::ones([], (Kind::Bool, starts.deter.device()));
        let step = self.train_on_device(wm, wm_vars, starts, &always, rng);
        let mut all: Vec<&Tensor> = Vec::new();
        let _ = step.report.map(|t| all.push(t));
        all.extend([&step.finite, &step.norm.lo, &step.norm.hi]);
        let v = crate::runtime::readback::read_scalars(&all)?;
        let mut it = v.into_iter();
        let mut next = || it.next().unwrap_or(f64::NAN);
        let report = step.report.map(|_| next());
        let (finite, lo, hi) = (next(), next(), next());
        self.finish(&report, finite, lo, hi)?;
        Ok(report)
    }

    /// Completes an update once its values are on the host: stores the return percentiles, or
    /// undoes the step counts of a non-finite update (whose parameter steps were skipped).
    pub fn finish(
        &mut self,
        report: &AcReport,
        finite: f64,
        lo: f64,
        hi: f64,
    ) -> crate::error::Result<()> {
        if finite == 0.0 {
            self.actor_opt.uncount_step();
            self.critic_opt.uncount_step();
            return Err(crate::nn::finite::non_finite("actor-critic", report, None));
        }
        self.return_norm.commit(lo, hi);
        Ok(())
    }

    /// [`ActorCritic::train`] without reading anything back (see [`AcStep`]). Nothing changes
    /// (slow critic, actor, critic) unless the bool scalar `guard` holds and the update is
    /// finite; [`crate::agent::Agent::update`] passes "the world model's step was finite".
    pub fn train_on_device(
        &mut self,
        wm: &WorldModel,
        wm_vars: &[(String, Tensor)],
        starts: &RssmState,
        guard: &Tensor,
        rng: &mut Rng,
    ) -> AcStep {
        debug_assert!(wm_vars.iter().all(|(_, t)| t.requires_grad()));
        ema_update_if(
            &self.slow_vars,
            &self.critic_vars,
            self.cfg.critic.slow_fraction,
            guard,
        );
        self.train_frozen(wm, starts, guard, rng)
    }

    fn train_frozen(
        &mut self,
        wm: &WorldModel,
        starts: &RssmState,
        guard: &Tensor,
        rng: &mut Rng,
    ) -> AcStep {
        let l = self.losses(wm, starts, rng);
        let actor_stats = self.actor_opt.backward_step_if(&l.actor_loss, guard);
        let critic_stats = self.critic_opt.backward_step_if(&l.critic_loss, guard);
        let finite = actor_stats
            .finite
            .logical_and(&critic_stats.finite)
            .to_kind(Kind::Double);
        let mean = |t: &Tensor| t.detach().mean(Kind::Float);
        AcStep {
            report: AcReport {
                actor_loss: l.actor_loss.detach(),
                critic_loss: l.critic_loss.detach(),
                entropy: mean(&l.entropy),
                imag_return: mean(&l.returns),
                imag_reward: mean(&l.reward),
                value: mean(&l.value),
                return_scale: l.norm.scale.shallow_clone(),
                actor_grad_norm: actor_stats.grad_norm,
                critic_grad_norm: critic_stats.grad_norm,
            },
            finite,
            norm: l.norm,
        }
    }

    /// The actor's and the critic's losses on rollouts imagined from `starts` (spec §5.2–5.6).
    fn losses(&self, wm: &WorldModel, starts: &RssmState, rng: &mut Rng) -> Losses {
        let c = self.cfg;
        let h = c.horizon;
        let Rollout {
            feats,
            reward,
            cont,
            value,
            critic_logits,
            entropy,
            log_prob,
        } = self.rollout(wm, starts, rng);
        // Rewards, continuation and values of every imagined state (spec §5.2).
        let discount = cont * c.gamma;
        let weights = Tensor::cat(
            &[
                discount.narrow(0, 0, 1).ones_like(),
                discount
                    .narrow(0, 0, h - 1)
                    .detach()
                    .cumprod(0, Kind::Float),
            ],
            0,
        )
        .detach();
        let returns = lambda_returns(&reward, &value, &discount, c.lambda);
        let norm = self.return_norm.update_on_device(&returns);
        let scale = &norm.scale;

        // Actor (spec §5.5), over states 0…H−2.
        let w = weights.narrow(0, 0, h - 1);
        let v = value.narrow(0, 0, h - 1);
        let pg = match &log_prob {
            Some(log_prob) => {
                let mut adv = (&returns - &v).detach();
                if c.reinforce_normalize_advantage {
                    adv /= scale;
                }
                -(&w * log_prob * adv)
            }
            None => -(&w * (&returns - &v) / scale),
        };
        let actor_loss = pg.mean(Kind::Float) - entropy.mean(Kind::Float) * c.entropy;

        // Critic (spec §5.6): two-hot NLL of sg(R) plus the slow-critic regulariser, weighted.
        let f = feats.narrow(0, 0, h - 1).detach();
        let slow_v = tch::no_grad(|| self.slow.predict(&f));
        let two_hot = &self.critic.two_hot;
        let critic_loss = (&w
            * (two_hot.nll(&critic_logits, &returns.detach())
                + two_hot.nll(&critic_logits, &slow_v) * c.critic.slow_reg))
            .mean(Kind::Float);
        Losses {
            actor_loss,
            critic_loss,
            entropy,
            returns,
            reward,
            value,
            norm,
        }
    }
}

/// What [`ActorCritic::losses`] gives the update: both losses with their graphs, and what the
/// report reads (entropy over states 0…H−2, λ-returns, imagined rewards and values).
struct Losses {
    actor_loss: Tensor,
    critic_loss: Tensor,
    entropy: Tensor,
    returns: Tensor,
    reward: Tensor,
    value: Tensor,
    norm: crate::behavior::returns::NormStep,
}

/// An imagined rollout of the actor in the world model (time-major, H states).
struct Rollout {
    feats: Tensor,
    reward: Tensor,
    cont: Tensor,
    value: Tensor,
    /// The critic's logits of states 0…H−2, which its loss trains.
    critic_logits: Tensor,
    /// The policy's entropy at states 0…H−2, with the actor's graph.
    entropy: Tensor,
    /// REINFORCE: ln π of the actions drawn at states 0…H−2, with the actor's graph.
    log_prob: Option<Tensor>,
}

mod imagination;
#[cfg(test)]
mod tests;
