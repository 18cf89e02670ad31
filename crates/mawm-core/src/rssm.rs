//! The recurrent state-space model (eq. 1, Table 4; spec §3.2): DreamerV3's GRU variant for
//! h_t, a prior p(ẑ_t | h_t) and a posterior q(z_t | h_t, e_t) over Z_num × Z_class one-hot
//! latents with 1 % unimix and straight-through samples, and a learned initial state.

use tch::{nn, Kind, Tensor};

use crate::config::RssmConfig;
use crate::dist::OneHotCategorical;
use crate::layers::{DenseNormAct, Linear, Norm, WeightInit};
use crate::rng::Rng;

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

/// Everything [`Rssm::observe`] computes over a (B, T) sequence.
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
        let u = self
            .img_in
            .forward(&Tensor::cat(&[&prev.stoch, action], -1));
        let deter = self.gru_step(&u, &prev.deter);
        let logits = self.prior_logits(&deter);
        let d = self.dist(&logits);
        let stoch = match rng {
            Some(rng) => d.sample(rng),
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
        let action = action * &keep;
        let prior = self.img_step(&prev, &action, Some(&mut *rng));
        let logits = self.post_logits(&prior.deter, embed);
        let stoch = self.dist(&logits).sample(rng).flatten(-2, -1);
        let post = RssmState {
            deter: prior.deter.shallow_clone(),
            stoch,
            logits,
        };
        (prior, post)
    }

    /// The posterior pass over a sequence, starting from the initial state (every chunk has
    /// is_first at index 0; it resets wherever is_first is set).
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
        let mut state = self.initial(b);
        let (mut deter, mut pl, mut ps, mut ql, mut qs) = (vec![], vec![], vec![], vec![], vec![]);
        for i in 0..t {
            let (prior, post) = self.obs_step(
                &state,
                &actions.select(1, i),
                &embed.select(1, i),
                &is_first.select(1, i),
                rng,
            );
            deter.push(post.deter.shallow_clone());
            pl.push(prior.logits);
            ps.push(prior.stoch);
            ql.push(post.logits.shallow_clone());
            qs.push(post.stoch.shallow_clone());
            state = post;
        }
        Observed {
            deter: Tensor::stack(&deter, 1),
            prior_logits: Tensor::stack(&pl, 1),
            prior_stoch: Tensor::stack(&ps, 1),
            post_logits: Tensor::stack(&ql, 1),
            post_stoch: Tensor::stack(&qs, 1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn gru_keeps_zero_state_on_zero_input() {
        // Spec §11.4: zero input and state → LN of zeros is 0, update gate σ(−1) = 0.268941 on a
        // zero candidate (tanh(σ(0)·0) = 0), so h stays exactly 0.
        let vs = nn::VarStore::new(Device::Cpu);
        let r = Rssm::new(
            &vs.root(),
            &RssmConfig {
                deter: 8,
                hidden: 6,
                z_num: 2,
                z_class: 3,
                unimix: 0.01,
            },
            2,
            5,
        );
        let h = r.gru_step(
            &Tensor::zeros([1, 6], (Kind::Float, Device::Cpu)),
            &Tensor::zeros([1, 8], (Kind::Float, Device::Cpu)),
        );
        assert_eq!(h.abs().sum(Kind::Float).double_value(&[]), 0.0);
        // With h = 1 and a zero candidate: h' = (1 − υ)·1 where υ = σ(LN(q)_update − 1).
        let h1 = Tensor::ones([1, 8], (Kind::Float, Device::Cpu));
        let u = Tensor::zeros([1, 6], (Kind::Float, Device::Cpu));
        let q = r
            .gru_norm
            .forward(&r.gru.forward(&Tensor::cat(&[&u, &h1], -1)));
        let p = q.chunk(3, -1);
        let want = (-(&p[2] - 1.0).sigmoid() + 1.0) * &h1
            + (&p[2] - 1.0).sigmoid() * (p[0].sigmoid() * &p[1]).tanh();
        let got = r.gru_step(&u, &h1);
        assert!(got.allclose(&want, 1e-6, 1e-6, false));
    }

    #[test]
    fn paper_parameter_count() {
        // Spec §11.1: 7,350,784 + 512·A.
        for a in [6i64, 18] {
            let vs = nn::VarStore::new(Device::Cpu);
            let _ = Rssm::new(&(vs.root() / "rssm"), &RssmConfig::default(), a, 4096);
            assert_eq!(
                crate::layers::count_params(&vs, "rssm"),
                7_350_784 + 512 * a
            );
        }
    }

    #[test]
    fn is_first_resets_to_the_initial_state() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = RssmConfig {
            deter: 16,
            hidden: 16,
            z_num: 4,
            z_class: 4,
            unimix: 0.01,
        };
        let r = Rssm::new(&vs.root(), &cfg, 3, 10);
        let embed = Tensor::randn([2, 5, 10], (Kind::Float, Device::Cpu));
        let actions = Tensor::randn([2, 5, 3], (Kind::Float, Device::Cpu));
        let first = Tensor::zeros([2, 5], (Kind::Float, Device::Cpu));
        let _ = first.narrow(1, 0, 1).fill_(1.0);
        let _ = first.narrow(1, 3, 1).fill_(1.0);
        let obs = r.observe(&embed, &actions, &first, &mut Rng::new(0));
        assert_eq!(obs.deter.size(), vec![2, 5, 16]);
        assert_eq!(obs.post_logits.size(), vec![2, 5, 4, 4]);
        assert_eq!(obs.post_stoch.size(), vec![2, 5, 16]);
        // h_t after a reset depends only on the initial state (zero action): identical at t = 0 and t = 3,
        // and identical across the batch.
        let h0 = obs.deter.select(1, 0);
        let h3 = obs.deter.select(1, 3);
        assert!(h0.allclose(&h3, 1e-6, 1e-6, false));
        assert!(h0.get(0).allclose(&h0.get(1), 1e-6, 1e-6, false));
        // …and differs at t = 4 (a normal step).
        assert!(!obs.deter.select(1, 4).allclose(&h3, 1e-3, 1e-3, false));
        // Samples are one-hot per latent variable.
        let sums = obs
            .post_stoch
            .view([2, 5, 4, 4])
            .sum_dim_intlist(-1, false, Kind::Float);
        assert!(sums.allclose(&Tensor::ones_like(&sums), 1e-6, 1e-6, false));
    }
}
