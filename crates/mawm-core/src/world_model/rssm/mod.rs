//! The recurrent state-space model (eq. 1, Table 4; spec §3.2): DreamerV3's GRU variant for
//! h_t, a prior p(ẑ_t | h_t) and a posterior q(z_t | h_t, e_t) over Z_num × Z_class one-hot
//! latents with 1 % unimix and straight-through samples, and a learned initial state.

use tch::{nn, Kind, Tensor};

use crate::nn::dist::OneHotCategorical;
use crate::nn::layers::{DenseNormAct, Linear, Norm, WeightInit};
use crate::rng::{Noise, Rng};
use serde::{Deserialize, Serialize};

/// The RSSM (eq. 1, Table 4, Table 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RssmConfig {
    /// Number of stochastic variables Z_num (64).
    pub z_num: i64,
    /// Classes per stochastic variable Z_class (32).
    pub z_class: i64,
    /// Deterministic units N_deter (512).
    pub deter: i64,
    /// RSSM hidden units N_hid (512).
    pub hidden: i64,
    /// Uniform mixed into every latent categorical (0.01).
    pub unimix: f64,
}

impl Default for RssmConfig {
    fn default() -> Self {
        Self {
            z_num: 64,
            z_class: 32,
            deter: 512,
            hidden: 512,
            unimix: 0.01,
        }
    }
}

impl RssmConfig {
    /// N_stoch = Z_num·Z_class (2048).
    pub fn stoch_dim(&self) -> i64 {
        self.z_num * self.z_class
    }
    /// Width of s_t = [z_t ; h_t] (2560).
    pub fn feat_dim(&self) -> i64 {
        self.stoch_dim() + self.deter
    }
}

/// The recurrent state of one step for a batch.
#[derive(Debug)]
pub struct RssmState {
    /// h, (B, N_deter).
    pub deter: Tensor,
    /// Flattened one-hot sample z (posterior) or ẑ (prior), (B, Z_num·Z_class).
    pub stoch: Tensor,
    /// Raw logits of the distribution the sample came from, (B, Z_num, Z_class).
    pub logits: Tensor,
}

impl RssmState {
    /// Another handle on the same tensors (no copy; gradients still flow).
    pub fn shallow_clone(&self) -> Self {
        Self {
            deter: self.deter.shallow_clone(),
            stoch: self.stoch.shallow_clone(),
            logits: self.logits.shallow_clone(),
        }
    }

    /// s = [z ; h], (B, N_stoch + N_deter) — stochastic part first.
    pub fn feat(&self) -> Tensor {
        Tensor::cat(&[&self.stoch, &self.deter], -1)
    }

    /// The same state with gradients stopped.
    pub fn detach(&self) -> Self {
        Self {
            deter: self.deter.detach(),
            stoch: self.stoch.detach(),
            logits: self.logits.detach(),
        }
    }
}

/// Everything the posterior pass ([`crate::world_model::WorldModel::observe`]) computes over a (B, T) sequence.
#[derive(Debug)]
pub struct Observed {
    /// h_t, (B, T, N_deter).
    pub deter: Tensor,
    /// Prior logits, (B, T, Z_num, Z_class).
    pub prior_logits: Tensor,
    /// Prior sample ẑ_t, (B, T, N_stoch).
    pub prior_stoch: Tensor,
    /// Posterior logits, (B, T, Z_num, Z_class).
    pub post_logits: Tensor,
    /// Posterior sample z_t, (B, T, N_stoch).
    pub post_stoch: Tensor,
}

impl Observed {
    /// s_t = [z_t ; h_t], (B, T, N_stoch + N_deter).
    pub fn post_feat(&self) -> Tensor {
        Tensor::cat(&[&self.post_stoch, &self.deter], -1)
    }

    /// Prior feature [ẑ_t ; h_t], (B, T, N_stoch + N_deter).
    pub fn prior_feat(&self) -> Tensor {
        Tensor::cat(&[&self.prior_stoch, &self.deter], -1)
    }

    /// All B·T posterior states, flattened and detached: the start states of imagination.
    pub fn posterior_states(&self) -> RssmState {
        let (b, t) = (self.deter.size()[0], self.deter.size()[1]);
        RssmState {
            deter: self.deter.detach().reshape([b * t, -1]),
            stoch: self.post_stoch.detach().reshape([b * t, -1]),
            logits: self.post_logits.detach().flatten(0, 1),
        }
    }
}

/// The RSSM's parameters.
#[derive(Debug)]
pub struct Rssm {
    cfg: RssmConfig,
    action_dim: i64,
    /// Learned initial-state vector w; h_init = tanh(w).
    initial: Tensor,
    img_in: DenseNormAct,
    gru: Linear,
    gru_norm: Norm,
    prior_hidden: DenseNormAct,
    prior_logits: Linear,
    post_hidden: DenseNormAct,
    post_logits: Linear,
}

impl Rssm {
    /// Variables `p/initial`, `p/img_in/…`, `p/gru/…`, `p/prior/{hidden,logits}/…`,
    /// `p/posterior/{hidden,logits}/…`.
    pub fn new(p: &nn::Path, cfg: &RssmConfig, action_dim: i64, embed_dim: i64) -> Self {
        let (s, d, h) = (cfg.stoch_dim(), cfg.deter, cfg.hidden);
        let pp = p / "prior";
        let pq = p / "posterior";
        Self {
            cfg: *cfg,
            action_dim,
            initial: p.zeros("initial", &[d]),
            img_in: DenseNormAct::new(&(p / "img_in"), s + action_dim, h),
            gru: Linear::new(&(p / "gru"), h + d, 3 * d, false, WeightInit::TruncNormal),
            gru_norm: Norm::new(&(p / "gru" / "norm"), 3 * d),
            prior_hidden: DenseNormAct::new(&(&pp / "hidden"), d, h),
            prior_logits: Linear::new(&(&pp / "logits"), h, s, true, WeightInit::Uniform(1.0)),
            post_hidden: DenseNormAct::new(&(&pq / "hidden"), d + embed_dim, h),
            post_logits: Linear::new(&(&pq / "logits"), h, s, true, WeightInit::Uniform(1.0)),
        }
    }

    pub fn config(&self) -> &RssmConfig {
        &self.cfg
    }

    pub fn action_dim(&self) -> i64 {
        self.action_dim
    }

    /// The latent distribution (with unimix) of raw logits (…, Z_num, Z_class).
    pub fn dist(&self, logits: &Tensor) -> OneHotCategorical {
        OneHotCategorical::new(logits, self.cfg.unimix)
    }

    fn reshape_logits(&self, flat: &Tensor) -> Tensor {
        let mut size = flat.size();
        size.pop();
        size.extend([self.cfg.z_num, self.cfg.z_class]);
        flat.reshape(size)
    }

    /// Prior logits from h, (B, N_deter) → (B, Z_num, Z_class).
    pub fn prior_logits(&self, deter: &Tensor) -> Tensor {
        self.reshape_logits(&self.prior_logits.forward(&self.prior_hidden.forward(deter)))
    }

    /// Posterior logits from [h ; e], → (B, Z_num, Z_class).
    pub fn post_logits(&self, deter: &Tensor, embed: &Tensor) -> Tensor {
        let x = Tensor::cat(&[deter, embed], -1);
        self.reshape_logits(&self.post_logits.forward(&self.post_hidden.forward(&x)))
    }

    /// The learned initial state for `batch` copies: h = tanh(w), z = mode of the prior of h
    /// (straight-through).
    pub fn initial(&self, batch: i64) -> RssmState {
        let deter = self
            .initial
            .tanh()
            .unsqueeze(0)
            .expand([batch, self.cfg.deter], false);
        let logits = self.prior_logits(&deter);
        let stoch = self.dist(&logits).mode().flatten(-2, -1);
        RssmState {
            deter,
            stoch,
            logits,
        }
    }

    /// DreamerV3's GRU (spec §3.2): q = LN(W_g·[u ; h]) split into (reset, candidate, update);
    /// c = tanh(σ(reset) ⊙ candidate), υ = σ(update − 1), h' = υ ⊙ c + (1 − υ) ⊙ h.
    pub fn gru_step(&self, u: &Tensor, h: &Tensor) -> Tensor {
        let q = self
            .gru_norm
            .forward(&self.gru.forward(&Tensor::cat(&[u, h], -1)));
        let parts = q.chunk(3, -1);
        let reset = parts[0].sigmoid();
        let cand = (reset * &parts[1]).tanh();
        let update = (&parts[2] - 1.0).sigmoid();
        &update * cand + (-&update + 1.0) * h
    }

    /// One prior step: h_t = f(h_{t−1}, z_{t−1}, a_{t−1}), ẑ_t ~ p(· | h_t) (sampled with `rng`,
    /// or the mode when `rng` is `None`).
    /// `prev` (B, …), `action` (B, A) → the prior state of step t.
    pub fn img_step(&self, prev: &RssmState, action: &Tensor, rng: Option<&mut Rng>) -> RssmState {
        match rng {
            Some(rng) => {
                let n = prev.deter.size()[0] * self.cfg.z_num;
                let mut noise = Noise::draw(rng, n, prev.deter.device());
                self.prior_step(prev, action, Some(&mut noise))
            }
            None => self.prior_step(prev, action, None),
        }
    }

    /// h_t = f(h_{t−1}, z_{t−1}, a_{t−1}): the input layer on [z ; a], then the GRU.
    fn deter_step(&self, prev: &RssmState, action: &Tensor) -> Tensor {
        let u = self
            .img_in
            .forward(&Tensor::cat(&[&prev.stoch, action], -1));
        self.gru_step(&u, &prev.deter)
    }

    /// [`Rssm::img_step`] with its sample drawn from a noise tape (B·Z_num uniforms).
    pub fn prior_step(
        &self,
        prev: &RssmState,
        action: &Tensor,
        noise: Option<&mut Noise>,
    ) -> RssmState {
        let deter = self.deter_step(prev, action);
        let logits = self.prior_logits(&deter);
        let d = self.dist(&logits);
        let stoch = match noise {
            Some(noise) => d.sample_with(&noise.uniform(&[deter.size()[0], self.cfg.z_num])),
            None => d.mode(),
        }
        .flatten(-2, -1);
        RssmState {
            deter,
            stoch,
            logits,
        }
    }

    /// Prior step used by imagination: sampled ẑ from (state, action).
    /// # Shapes
    /// state (B, …), action (B, A) → state (B, …)
    pub fn imagine_step(&self, state: &RssmState, action: &Tensor, rng: &mut Rng) -> RssmState {
        self.img_step(state, action, Some(rng))
    }

    /// One filtering step: reset where `is_first`, prior step, then the posterior from e_t.
    /// Returns (prior, posterior); both share h_t.
    /// # Shapes
    /// prev (B, …), action (B, A), embed (B, E), is_first (B) in {0, 1}.
    pub fn obs_step(
        &self,
        prev: &RssmState,
        action: &Tensor,
        embed: &Tensor,
        is_first: &Tensor,
        rng: &mut Rng,
    ) -> (RssmState, RssmState) {
        let first = is_first.to_kind(Kind::Float).unsqueeze(-1);
        let keep = -&first + 1.0;
        let init = self.initial(prev.deter.size()[0]);
        let prev = RssmState {
            deter: &prev.deter * &keep + &init.deter * &first,
            stoch: &prev.stoch * &keep + &init.stoch * &first,
            logits: prev.logits.shallow_clone(),
        };
        self.filter_step(&prev, &(action * &keep), embed, rng)
    }

    /// [`Rssm::obs_step`] where no row starts an episode: the reset is the identity there
    /// (h·1 + h₀·0 = h exactly), so this computes the same values without building the
    /// initial state. Returns (prior, posterior).
    pub fn filter_step(
        &self,
        prev: &RssmState,
        action: &Tensor,
        embed: &Tensor,
        rng: &mut Rng,
    ) -> (RssmState, RssmState) {
        let n = prev.deter.size()[0] * self.cfg.z_num;
        let mut noise = Noise::draw(rng, 2 * n, prev.deter.device());
        self.filter_step_from(prev, action, embed, &mut noise)
    }

    /// [`Rssm::filter_step`] with its two samples (prior, then posterior; 2·B·Z_num uniforms)
    /// from a noise tape.
    pub fn filter_step_from(
        &self,
        prev: &RssmState,
        action: &Tensor,
        embed: &Tensor,
        noise: &mut Noise,
    ) -> (RssmState, RssmState) {
        let prior = self.prior_step(prev, action, Some(&mut *noise));
        let post = self.posterior(prior.deter.shallow_clone(), embed, noise);
        (prior, post)
    }

    /// z_t ~ q(· | h_t, e_t), sampled from the next B·Z_num uniforms of the tape.
    fn posterior(&self, deter: Tensor, embed: &Tensor, noise: &mut Noise) -> RssmState {
        let logits = self.post_logits(&deter, embed);
        let b = deter.size()[0];
        let stoch = self
            .dist(&logits)
            .sample_with(&noise.uniform(&[b, self.cfg.z_num]))
            .flatten(-2, -1);
        RssmState {
            deter,
            stoch,
            logits,
        }
    }

    /// The posterior of [`Rssm::filter_step_from`] alone, for acting: h_t and the sampled z_t,
    /// without the prior head, whose ẑ_t acting never reads. It advances the noise tape past the
    /// prior's draws, so the posterior sample (and every later draw) is the one
    /// `filter_step_from` gives, bit for bit.
    pub fn posterior_step_from(
        &self,
        prev: &RssmState,
        action: &Tensor,
        embed: &Tensor,
        noise: &mut Noise,
    ) -> RssmState {
        let deter = self.deter_step(prev, action);
        let _prior_draws = noise.uniform(&[deter.size()[0], self.cfg.z_num]);
        self.posterior(deter, embed, noise)
    }

    /// The posterior pass over a sequence, starting from the initial state (every chunk has
    /// is_first at index 0; it resets wherever is_first is set).
    ///
    /// Computes the same steps as [`Rssm::obs_step`] with the work that does not depend on the
    /// recurrence hoisted out of the loop: the initial state once per sequence, and the
    /// action and embedding parts of the input layers (`img_in`, `posterior/hidden`) as one
    /// matrix product over all B·T steps instead of a concatenation and a product per step.
    /// # Shapes
    /// embed (B, T, E), actions (B, T, A) — a_{t−1} stored at t —, is_first (B, T) → [`Observed`].
    pub fn observe(
        &self,
        embed: &Tensor,
        actions: &Tensor,
        is_first: &Tensor,
        rng: &mut Rng,
    ) -> Observed {
        let (b, t) = (embed.size()[0], embed.size()[1]);
        debug_assert_eq!(actions.size()[..2], [b, t], "actions must be (B, T, A)");
        debug_assert_eq!(is_first.size(), [b, t], "is_first must be (B, T)");
        let (s, d) = (self.cfg.stoch_dim(), self.cfg.deter);
        let first_all = is_first.to_kind(Kind::Float).unsqueeze(-1);
        let keep_all = -&first_all + 1.0;
        let init = self.initial(b);
        // x·Wᵀ of a concatenation [x₁ ; x₂] is x₁·W₁ᵀ + x₂·W₂ᵀ over the weight's column blocks.
        let w_img_stoch = self.img_in.weight_columns(0, s);
        let w_img_action = self.img_in.weight_columns(s, self.action_dim);
        let w_post_deter = self.post_hidden.weight_columns(0, d);
        let w_post_embed = self.post_hidden.weight_columns(d, embed.size()[2]);
        // Actions are zeroed at resets, as in `obs_step`.
        let action_part = (actions * &keep_all).linear::<&Tensor>(&w_img_action, None);
        let embed_part = embed.linear::<&Tensor>(&w_post_embed, None);
        // One view per step, and one backward node for all of them (T `select`s would each
        // scatter their gradient into a zero tensor of the whole sequence).
        let (action_steps, embed_steps) = (action_part.unbind(1), embed_part.unbind(1));
        let resets = Resets::of(is_first);
        // Every step draws a prior and a posterior sample: one tape for the whole sequence
        // (on the CPU the same numbers as drawing per step), laid out step by step, prior
        // first: (T, 2, B, Z_num).
        let zn = self.cfg.z_num;
        let tape = Noise::draw(rng, t * 2 * b * zn, embed.device()).uniform(&[t, 2, b, zn]);
        let mut state = init.shallow_clone();
        let (mut deter, mut ql, mut qs) = (vec![], vec![], vec![]);
        for i in 0..t {
            let (prev_deter, prev_stoch) = match resets.at(i) {
                Reset::None => (state.deter.shallow_clone(), state.stoch.shallow_clone()),
                Reset::All => (init.deter.shallow_clone(), init.stoch.shallow_clone()),
                Reset::Some => {
                    let first = first_all.select(1, i);
                    let keep = keep_all.select(1, i);
                    (
                        &state.deter * &keep + &init.deter * &first,
                        &state.stoch * &keep + &init.stoch * &first,
                    )
                }
            };
            let u = self.img_in.activate(
                &(prev_stoch.linear::<&Tensor>(&w_img_stoch, None) + &action_steps[i as usize]),
            );
            let h = self.gru_step(&u, &prev_deter);
            let x = self
                .post_hidden
                .activate(&(h.linear::<&Tensor>(&w_post_deter, None) + &embed_steps[i as usize]));
            let post_logits = self.reshape_logits(&self.post_logits.forward(&x));
            let post_stoch = self
                .dist(&post_logits)
                .sample_with(&tape.select(0, i).select(0, 1))
                .flatten(-2, -1);
            deter.push(h.shallow_clone());
            ql.push(post_logits.shallow_clone());
            qs.push(post_stoch.shallow_clone());
            state = RssmState {
                deter: h,
                stoch: post_stoch,
                logits: post_logits,
            };
        }
        // The prior is not on the recurrence (the next step reads the posterior sample): all
        // steps at once, from the same uniforms. Each row's arithmetic is the per-step one.
        let deter = Tensor::stack(&deter, 1);
        let prior_logits = self.prior_logits(&deter);
        let prior_stoch = self
            .dist(&prior_logits)
            .sample_with(&tape.select(1, 0).transpose(0, 1))
            .flatten(-2, -1);
        Observed {
            deter,
            prior_logits,
            prior_stoch,
            post_logits: Tensor::stack(&ql, 1),
            post_stoch: Tensor::stack(&qs, 1),
        }
    }
}

/// Which rows of one step start an episode.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Reset {
    None,
    All,
    Some,
}

/// The resets of each step, read once from `is_first` on the CPU, where reading it costs
/// nothing: a step without resets then reads the previous state as it is, one where every row
/// resets the initial state (the masked sum `s·(1 − f) + s₀·f` is exactly that whenever `f` is
/// all 0 or all 1). Elsewhere `is_first` stays on the device and every step is masked.
struct Resets(Option<Vec<Reset>>);

impl Resets {
    fn of(is_first: &Tensor) -> Self {
        if is_first.device() != tch::Device::Cpu {
            return Self(None);
        }
        let f = is_first.to_kind(Kind::Float);
        let (any, all) = (f.amax(0, false), f.amin(0, false));
        let read = |t: &Tensor| Vec::<f32>::try_from(t.contiguous()).ok();
        let (Some(any), Some(all)) = (read(&any), read(&all)) else {
            return Self(None);
        };
        Self(Some(
            any.iter()
                .zip(&all)
                .map(|(a, l)| match (*a > 0.0, *l > 0.0) {
                    (false, _) => Reset::None,
                    (true, true) => Reset::All,
                    (true, false) => Reset::Some,
                })
                .collect(),
        ))
    }

    fn at(&self, step: i64) -> Reset {
        match &self.0 {
            Some(v) => v.get(step as usize).copied().unwrap_or(Reset::Some),
            None => Reset::Some,
        }
    }
}

#[cfg(test)]
mod tests;
