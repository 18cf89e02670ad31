//! The world model's loss (eq. 2: video, motion, reward, continue and the balanced KL, each
//! harmonized) and its update step.

use tch::{Kind, Tensor};

use super::{WmStep, WorldModel};
use crate::error::Result;
use crate::nn::dist::bernoulli_log_prob;
use crate::optim::AdamW;
use crate::rng::Rng;
use crate::world_model::batch::Batch;
use crate::world_model::config::VideoTarget;
use crate::world_model::losses::{
    amas, kl_balance, masked_mean, motion_loss, video_loss, LossReport, Terms,
};
use crate::world_model::rssm::Observed;

impl WorldModel {
    /// The loss of eq. 2 on a batch, with every term by name (read back to the host); also
    /// returns the posterior pass.
    pub fn loss(&self, batch: &Batch, rng: &mut Rng) -> Result<(Tensor, LossReport, Observed)> {
        let (total, report, obs) = self.loss_on_device(batch, rng)?;
        let report = resolve_report(&report)?;
        Ok((total, report, obs))
    }

    /// [`WorldModel::loss`] with the report's values left on the device (no synchronisation).
    pub fn loss_on_device(
        &self,
        batch: &Batch,
        rng: &mut Rng,
    ) -> Result<(Tensor, LossReport<Tensor>, Observed)> {
        batch.validate(&self.cfg, self.action_space.dim())?;
        let obs = self.observe(&batch.frames, &batch.actions, &batch.is_first, rng);
        let pred = self.predict(&obs);
        let w = self.weights(batch);
        let o = self.video_term(&pred.video, batch, &w);
        let m = self.motion_term(pred.motion_logits.as_ref(), &w);
        let (r, c) = self.head_terms(batch, &pred.reward_logits, &pred.cont_logit);
        let (total, report) = self.harmonized(&obs, &w, [o, m, r, c]);
        Ok((total, report, obs))
    }

    /// The valid-frame weights and the AMAS gate of a batch.
    pub(super) fn weights(&self, batch: &Batch) -> Weights {
        let lc = &self.cfg.loss;
        let is_first = batch.is_first.to_kind(Kind::Float);
        let valid = -&is_first + 1.0;
        let all = valid.ones_like();
        let masks = batch.masks.to_kind(Kind::Float);
        // AMAS gate (eq. 5); ≡ 1 in the "No AMAS" ablation.
        let gate = if lc.amas {
            amas(&masks, lc.r_dizzy, lc.amas_rule)
        } else {
            valid.ones_like()
        };
        Weights {
            valid,
            all,
            masks,
            gate,
        }
    }

    /// Eq. 2's total from the video, motion, reward and continue terms and the balanced KL
    /// (eq. 3) of `obs`, with the report of every term.
    pub(super) fn harmonized(
        &self,
        obs: &Observed,
        w: &Weights,
        [o, m, r, c]: [Tensor; 4],
    ) -> (Tensor, LossReport<Tensor>) {
        let lc = &self.cfg.loss;
        // KL balancing with free bits (eq. 3).
        let post = self.rssm.dist(&obs.post_logits);
        let prior = self.rssm.dist(&obs.prior_logits);
        let kl = kl_balance(&post, &prior, lc.free_bits);
        let w_kl = if lc.kl_on_first_step {
            &w.all
        } else {
            &w.valid
        };
        let terms = Terms {
            video: o,
            motion: m,
            reward: r,
            cont: c,
            dyn_: masked_mean(&kl.dyn_, w_kl),
            rep: masked_mean(&kl.rep, w_kl),
        };
        // The share of valid frames AMAS left the motion term on (device-side, no sync).
        let amas_on = masked_mean(&w.gate, &w.valid);
        let share = lc.motion_guard.then_some(&amas_on);
        let total = self.harmonizers.total(&terms, &lc.scales, share);

        let ent = |d: &crate::nn::dist::OneHotCategorical| {
            d.entropy()
                .sum_dim_intlist(-1, false, Kind::Float)
                .mean(Kind::Float)
                .detach()
        };
        let report = LossReport {
            total: total.detach(),
            terms: terms.map(|t| t.detach()),
            sigma: self.harmonizers.sigmas(total.device()),
            kl: kl.kl.mean(Kind::Float),
            prior_entropy: ent(&prior),
            post_entropy: ent(&post),
            amas_on,
        };
        (total, report)
    }

    /// One world-model update: loss, backward, clipped AdamW step (Algorithm 1, "update θ"),
    /// with its report read back; an error if the loss was not finite (the step is then not
    /// applied). `opt` must be built over [`WorldModel::variables`].
    pub fn train_step(&self, batch: &Batch, opt: &mut AdamW, rng: &mut Rng) -> Result<WmStep> {
        let step = self.train_step_on_device(batch, opt, rng)?;
        let mut all: Vec<&Tensor> = Vec::new();
        let _ = step.report.map(|t| all.push(t));
        all.extend([&step.grad_norm, &step.finite]);
        let v = crate::runtime::readback::read_scalars(&all)?;
        let mut it = v.into_iter();
        let mut next = || it.next().unwrap_or(f64::NAN);
        let report = step.report.map(|_| next());
        let (grad_norm, finite) = (next(), next());
        let step = WmStep {
            report,
            grad_norm,
            finite,
            starts: step.starts,
        };
        if step.finite == 0.0 {
            opt.uncount_step();
            return Err(crate::nn::finite::non_finite(
                "world-model",
                &step.report,
                Some(step.grad_norm),
            ));
        }
        Ok(step)
    }

    /// [`WorldModel::train_step`] without reading anything back: every value stays a tensor,
    /// and a non-finite step is skipped on the device (see [`AdamW::step_with`]).
    pub fn train_step_on_device(
        &self,
        batch: &Batch,
        opt: &mut AdamW,
        rng: &mut Rng,
    ) -> Result<WmStep<Tensor>> {
        if self.splits(batch) {
            return self.train_step_split(batch, opt, rng);
        }
        let (total, report, obs) = self.loss_on_device(batch, rng)?;
        self.hold_motion_harmonizer(opt, &report);
        let stats = opt.backward_step(&total);
        Ok(WmStep {
            report,
            grad_norm: stats.grad_norm,
            finite: stats.finite.to_kind(Kind::Double),
            starts: obs.posterior_states(),
        })
    }

    /// Under `wm.loss.motion_guard`, a batch on which AMAS left the motion term on for no
    /// frame leaves s_m and its optimiser state exactly as they are (the term is absent).
    pub(super) fn hold_motion_harmonizer(&self, opt: &mut AdamW, report: &LossReport<Tensor>) {
        if let (true, Some(s_m)) = (self.cfg.loss.motion_guard, self.harmonizers.motion_logit()) {
            opt.hold_next(s_m, &report.amas_on.eq(0.0));
        }
    }

    /// The video loss (eq. 8), gated by AMAS. First frames are excluded unless asked for or
    /// when reconstructing.
    pub(super) fn video_term(&self, video: &Tensor, batch: &Batch, w: &Weights) -> Tensor {
        let lc = &self.cfg.loss;
        let omega = lc.motion_weight;
        let (masks, gate) = (&w.masks, &w.gate);
        let l_o = crate::nn::kernels::video_loss(video, &batch.frames, masks, gate, omega)
            .unwrap_or_else(|| {
                video_loss(video, &Self::preprocess(&batch.frames), masks, gate, omega)
            });
        let all_frames =
            lc.first_frame_prediction || self.cfg.video_target == VideoTarget::Reconstruction;
        if all_frames {
            masked_mean(&l_o, &w.all)
        } else {
            masked_mean(&l_o, &w.valid)
        }
    }

    /// The motion loss (eqs. 4–6), gated by AMAS; first frames are always excluded (m_0
    /// carries no motion). Zero without the motion predictor.
    pub(super) fn motion_term(&self, logits: Option<&Tensor>, w: &Weights) -> Tensor {
        let lc = &self.cfg.loss;
        match logits {
            Some(logits) => {
                let (a, g) = (lc.focal_alpha, lc.focal_gamma);
                let l_m = crate::nn::kernels::motion_loss(logits, &w.masks, &w.gate, a, g)
                    .unwrap_or_else(|| motion_loss(logits, &w.masks, &w.gate, a, g));
                masked_mean(&l_m, &w.valid)
            }
            None => Tensor::zeros([], (Kind::Float, w.valid.device())),
        }
    }

    /// Reward and continue NLLs, at every step.
    pub(super) fn head_terms(
        &self,
        batch: &Batch,
        reward_logits: &Tensor,
        cont_logit: &Tensor,
    ) -> (Tensor, Tensor) {
        let r = self
            .reward
            .two_hot
            .nll(reward_logits, &batch.rewards.to_kind(Kind::Float))
            .mean(Kind::Float);
        let cont_target = -batch.is_terminal.to_kind(Kind::Float) + 1.0;
        let c = -bernoulli_log_prob(cont_logit, &cont_target).mean(Kind::Float);
        (r, c)
    }
}

/// The per-frame weights of a batch's loss terms, (B, T) each.
pub(super) struct Weights {
    /// 1 except on first frames.
    valid: Tensor,
    /// All ones.
    all: Tensor,
    /// The motion masks m_t as floats, (B, T, H, W).
    masks: Tensor,
    /// The AMAS gate (eq. 5).
    gate: Tensor,
}

/// Reads a device report back to the host.
pub fn resolve_report(report: &LossReport<Tensor>) -> Result<LossReport> {
    let mut all: Vec<&Tensor> = Vec::new();
    let _ = report.map(|t| all.push(t));
    let v = crate::runtime::readback::read_scalars(&all)?;
    let mut it = v.into_iter();
    Ok(report.map(|_| it.next().unwrap_or(f64::NAN)))
}
