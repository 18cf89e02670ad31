//! One acting step (spec §5.8), shared by the training agent ([`crate::agent::Agent::act`]) and the
//! deployable [`crate::agent::policy::Policy`]: encode o_t, filter with the sampled posterior from the
//! carried state (reset where `is_first`), then sample the actor (`explore`) or take its mode.
//! `is_first` is read on the host, so a step where no environment starts an episode skips the
//! reset arithmetic (its result is the carried state exactly) and never copies the flags to the
//! device. It runs in libtorch's inference mode ([`crate::runtime::inference`]): no graph, and less
//! dispatcher work per op than `no_grad`; there its large layers at a few frames split their
//! output features over two cores ([`crate::nn::split_linear`], the same values).

use tch::{Kind, Tensor};

use crate::behavior::actor::Actor;
use crate::rng::{Noise, Rng};
use crate::runtime::inference::inference_mode;
use crate::world_model::encoder::Encoder;
use crate::world_model::rssm::{Rssm, RssmState};
use crate::world_model::WorldModel;

/// The recurrent state an acting agent carries between environment steps.
#[derive(Debug)]
pub struct ActCarry {
    pub(crate) state: RssmState,
    /// The action taken at the previous step, (E, A).
    pub(crate) action: Tensor,
}

impl ActCarry {
    /// The posterior state after the last observed frame.
    pub fn state(&self) -> &RssmState {
        &self.state
    }

    /// The action taken at the previous step, (E, A).
    pub fn action(&self) -> &Tensor {
        &self.action
    }

    /// Replaces the previous action, e.g. when another controller acted this step.
    pub fn set_action(&mut self, action: Tensor) {
        self.action = action;
    }
}

/// The networks acting reads.
pub struct ActingNets<'a> {
    pub encoder: &'a Encoder,
    pub rssm: &'a Rssm,
    pub actor: &'a Actor,
    /// Latent variables Z_num (the noise tape holds two draws per variable).
    pub z_num: i64,
    pub action_dim: i64,
}

/// One step for E environments: `frames` (E, 3, 64, 64) u8 on the networks' device, one
/// `is_first` flag per frame → actions (E, A) and the new carry.
pub fn act(
    nets: &ActingNets<'_>,
    frames: &Tensor,
    is_first: &[bool],
    carry: Option<&ActCarry>,
    explore: bool,
    rng: &mut Rng,
) -> (Tensor, ActCarry) {
    inference_mode(|| {
        let dev = frames.device();
        let e = frames.size()[0];
        debug_assert_eq!(is_first.len() as i64, e, "one is_first flag per frame");
        let embed = nets.encoder.forward(&WorldModel::preprocess(frames));
        let rssm = nets.rssm;
        // Prior and posterior samples, then the action: one noise tape per step.
        let z = nets.z_num;
        let actor_noise = if explore { nets.actor.noise_len(e) } else { 0 };
        let mut noise = Noise::draw(rng, 2 * e * z + actor_noise, dev);
        let post = match carry {
            Some(c) if !is_first.iter().any(|f| *f) => {
                rssm.posterior_step_from(&c.state, &c.action, &embed, &mut noise)
            }
            Some(c) => {
                // Reset the rows that start an episode (only here are the flags uploaded).
                let flags: Vec<f32> = is_first.iter().map(|f| *f as u8 as f32).collect();
                let first = Tensor::from_slice(&flags).to_device(dev).unsqueeze(-1);
                let keep = -&first + 1.0;
                let init = rssm.initial(e);
                let prev = RssmState {
                    deter: &c.state.deter * &keep + &init.deter * &first,
                    stoch: &c.state.stoch * &keep + &init.stoch * &first,
                    logits: c.state.logits.shallow_clone(),
                };
                rssm.posterior_step_from(&prev, &(&c.action * &keep), &embed, &mut noise)
            }
            None => {
                let init = rssm.initial(e);
                let action = Tensor::zeros([e, nets.action_dim], (Kind::Float, dev));
                rssm.posterior_step_from(&init, &action, &embed, &mut noise)
            }
        };
        let policy = nets.actor.policy(&post.feat());
        let action = if explore {
            policy.sample_from(&mut noise)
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
