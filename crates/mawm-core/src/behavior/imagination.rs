//! Imagination for the actor-critic update (spec §5.1–5.2): rollouts of the actor in the
//! world model from every posterior state, scored by the reward, continue and critic heads.

use tch::Tensor;

use super::{ActorCritic, Rollout};
use crate::behavior::cost::mlp_macs;
use crate::rng::{Noise, Rng};
use crate::runtime::inference::inference_mode;
use crate::world_model::rssm::RssmState;
use crate::world_model::WorldModel;

impl ActorCritic {
    /// Imagines `horizon` states from `starts` with the current actor: features (H, N, F) and
    /// actions (H, N, A). The last action is never executed.
    pub(super) fn imagine(
        &self,
        wm: &WorldModel,
        starts: &RssmState,
        rng: &mut Rng,
    ) -> (Tensor, Tensor) {
        let mut state = starts.detach();
        let n = state.deter.size()[0];
        let mut noise = self.rollout_noise(wm, n, rng, state.deter.device());
        let h = self.cfg.horizon;
        let (mut feats, mut actions) = (Vec::new(), Vec::new());
        for k in 0..h {
            let f = state.feat();
            let a = self.actor.policy(&f.detach()).sample_from(&mut noise);
            if k + 1 < h {
                state = wm.rssm.prior_step(&state, &a, Some(&mut noise));
            }
            feats.push(f);
            actions.push(a);
        }
        (Tensor::stack(&feats, 0), Tensor::stack(&actions, 0))
    }

    /// Whether REINFORCE trains the actor through the forward that drew its actions
    /// ([`ActorCritic::imagine_reinforce`]) rather than a second forward over all imagined
    /// states at once. The same function either way (the actor's values and log-probabilities
    /// at the same states; the weight gradient summed per step instead of in one product:
    /// rounding only), but H − 1 separate backward graphs cost per-op overhead where each
    /// step's product is small: it pays at `small` and `paper`, not at `tiny`
    /// (`docs/speed.md`). So: from [`REUSE_MIN_MACS`] multiply–accumulates per imagination
    /// step.
    pub(super) fn trains_the_acting_forward(&self, rows: i64) -> bool {
        rows * self.actor_macs_per_row() >= self.reuse_min_macs
            && crate::runtime::speed_paths::is_on(crate::runtime::SpeedPath::ReinforceReuse)
    }

    /// Multiply–accumulates of one actor forward for one feature row.
    pub(super) fn actor_macs_per_row(&self) -> i64 {
        mlp_macs(
            self.actor.feat_dim(),
            self.cfg.actor.units,
            self.cfg.actor.layers,
            self.actor.output_dim(),
        )
    }

    /// One noise tape for a whole rollout from `n` starts: every step draws an action, every
    /// step but the last a prior sample (on the CPU the same numbers as drawing them in turn).
    fn rollout_noise(&self, wm: &WorldModel, n: i64, rng: &mut Rng, device: tch::Device) -> Noise {
        let h = self.cfg.horizon;
        let per_prior = n * wm.config().rssm.z_num;
        let total = h * self.actor.noise_len(n) + (h - 1) * per_prior;
        Noise::draw(rng, total, device)
    }

    /// REINFORCE's imagination: `horizon` states from `starts`, the world model in inference
    /// mode and the actor with its graph. Returns the features (H, N, F), the actions drawn at
    /// states 0…H−2 (H − 1, N, A) and the actor's outputs there, whose graph the actor's loss
    /// differentiates: the forward that chose the actions is the one trained, not a second pass
    /// over the imagined states. No action is drawn at the last state (it would be neither
    /// executed nor trained), but its uniforms stay on the tape: the stream, and every other
    /// number drawn from it, is [`ActorCritic::imagine`]'s.
    fn imagine_reinforce(
        &self,
        wm: &WorldModel,
        starts: &RssmState,
        rng: &mut Rng,
    ) -> (Tensor, Tensor, Tensor) {
        let mut state = starts.detach();
        let (n, h) = (state.deter.size()[0], self.cfg.horizon);
        let mut noise = inference_mode(|| self.rollout_noise(wm, n, rng, state.deter.device()));
        let (mut feats, mut actions, mut outputs) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..h {
            // Outside inference mode: a normal tensor (from the inference-mode state), which
            // the actor's graph may save.
            let f = state.feat();
            if k + 1 < h {
                let out = self.actor.outputs(&f);
                let a = inference_mode(|| {
                    let a = self.actor.policy_of(&out.detach()).sample_from(&mut noise);
                    state = wm.rssm.prior_step(&state, &a, Some(&mut noise));
                    a
                });
                actions.push(a);
                outputs.push(out);
            }
            feats.push(f);
        }
        (
            Tensor::stack(&feats, 0),
            Tensor::stack(&actions, 0),
            Tensor::stack(&outputs, 0),
        )
    }

    /// Imagines `horizon` steps from `starts` and scores them: rewards, continuation, values
    /// and the critic's logits over states 0…H−2.
    pub(super) fn rollout(&self, wm: &WorldModel, starts: &RssmState, rng: &mut Rng) -> Rollout {
        let h = self.cfg.horizon;
        // REINFORCE needs no gradient through imagination, rewards, continuation or values:
        // the world model runs without a graph (the actor's acting forward keeps its own where
        // it is trained, see `trains_the_acting_forward`), and the critic runs once over every
        // imagined state (its logits of states 0…H−2 train it, their decoded values are the
        // baselines).
        // Dynamics backpropagation differentiates the returns through the world model.
        if self.reinforce {
            let (feats, reward, cont, entropy, log_prob) =
                if self.trains_the_acting_forward(starts.deter.size()[0]) {
                    let (feats, actions, outputs) = self.imagine_reinforce(wm, starts, rng);
                    let (reward, cont) = crate::runtime::inference::inference_mode(|| {
                        (wm.reward.predict(&feats), wm.cont.prob(&feats))
                    });
                    let policy = self.actor.policy_of(&outputs);
                    (
                        feats,
                        reward,
                        cont,
                        policy.entropy(),
                        policy.log_prob(&actions),
                    )
                } else {
                    let (feats, actions, reward, cont) =
                        crate::runtime::inference::inference_mode(|| {
                            let (feats, actions) = self.imagine(wm, starts, rng);
                            let reward = wm.reward.predict(&feats);
                            let cont = wm.cont.prob(&feats);
                            (feats, actions, reward, cont)
                        });
                    // Inference tensors cannot be saved for a gradient: the critic's and the
                    // actor's graphs read normal copies (one copy each, the same values).
                    let (feats, actions) = (feats.copy(), actions.copy());
                    let policy = self.actor.policy(&feats);
                    let entropy = policy.entropy().narrow(0, 0, h - 1);
                    let log_prob = policy.log_prob(&actions).narrow(0, 0, h - 1);
                    (feats, reward, cont, entropy, log_prob)
                };
            let logits = self.critic.logits(&feats);
            let value = self.critic.two_hot.decode(&logits.detach());
            Rollout {
                feats,
                reward,
                cont,
                value,
                critic_logits: logits.narrow(0, 0, h - 1),
                entropy,
                log_prob: Some(log_prob),
            }
        } else {
            let (feats, _actions) = self.imagine(wm, starts, rng);
            let reward = wm.reward.predict(&feats);
            let cont = wm.cont.prob(&feats);
            let value = self.critic.predict(&feats);
            let logits = self.critic.logits(&feats.narrow(0, 0, h - 1).detach());
            let policy = self.actor.policy(&feats.detach());
            Rollout {
                entropy: policy.entropy().narrow(0, 0, h - 1),
                log_prob: None,
                feats,
                reward,
                cont,
                value,
                critic_logits: logits,
            }
        }
    }
}
