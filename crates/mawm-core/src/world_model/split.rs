//! The world-model update with the video and motion predictors on two cores at once
//! ([`crate::runtime::two_cores`]): on the CPU with two or more threads, each predictor's forward and
//! backward run side by side, one core each; the encoder, the RSSM, the heads and the
//! harmonizers keep both cores' intra-op threads as before.
//!
//! The graph is cut at the predictors' inputs. Each predictor runs on a detached copy of its
//! input and returns its loss term; eq. 2's total is formed from detached copies of the two
//! terms, and d total / d term (the harmonizer's weight) is what each predictor's backward
//! starts from. The gradients at the two cuts enter the rest of the backward through `x · g`
//! terms, whose gradient is `g` exactly. Every parameter gets the gradient of the same loss as
//! with the single backward of [`WorldModel::loss_on_device`]; only the order in which float
//! contributions are summed, and the predictors' kernels' thread count, differ.

use tch::{Device, Kind, Tensor};

use super::{WmStep, WorldModel};
use crate::error::{MawmError, Result};
use crate::optim::AdamW;
use crate::rng::Rng;
use crate::runtime::two_cores::{self, join};
use crate::world_model::batch::Batch;

/// The largest video-predictor forward (multiply–accumulates per update) that is split: small
/// predictors gain from running side by side, arithmetic-bound ones run better on both cores
/// each (`docs/speed.md`).
const SPLIT_MAX_MACS: i64 = 1_000_000_000;

/// Which part of the world model a parameter belongs to, for the three backward passes.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Part {
    Video,
    Motion,
    Rest,
}

impl WorldModel {
    /// Whether [`WorldModel::train_step_split`] applies: both predictors, CPU tensors, a
    /// second core to run one of them, and predictors small enough that their ops are bound by
    /// per-op overhead rather than arithmetic (see [`SPLIT_MAX_MACS`]).
    pub(super) fn splits(&self, batch: &Batch) -> bool {
        let images = batch.frames.size().iter().take(2).product::<i64>();
        let feat = self.cfg.rssm.feat_dim();
        let macs = self.decoder_macs(feat, self.cfg.image_channels) * images;
        self.motion.is_some()
            && batch.frames.device() == Device::Cpu
            && macs <= SPLIT_MAX_MACS
            && two_cores::available()
            && crate::runtime::speed_paths::is_on(crate::runtime::SpeedPath::PredictorSplit)
    }

    /// [`WorldModel::train_step_on_device`] with the two predictors on two cores (see the
    /// module's comment).
    pub(super) fn train_step_split(
        &self,
        batch: &Batch,
        opt: &mut AdamW,
        rng: &mut Rng,
    ) -> Result<WmStep<Tensor>> {
        let Some(motion) = &self.motion else {
            return Err(MawmError::Config(
                "the split world-model step needs the motion predictor".into(),
            ));
        };
        batch.validate(&self.cfg, self.action_space.dim())?;
        let obs = self.observe(&batch.frames, &batch.actions, &batch.is_first, rng);
        let (b, t) = (obs.deter.size()[0], obs.deter.size()[1]);
        let img = self.cfg.image_size;
        let w = self.weights(batch);

        // Forward: the predictors on their cut inputs, side by side.
        let x_v = self.video_input(&obs).flatten(0, 1);
        let x_m = Self::motion_input(&obs);
        let cut_v = x_v.detach().set_requires_grad(true);
        let cut_m = x_m.detach().set_requires_grad(true);
        // SAFETY: both pieces only read the batch, the weights and their own predictor's
        // parameters; each builds its own graph from its own cut input.
        let (o, m) = unsafe {
            join(
                || self.video_term(&self.video_prediction(&cut_v, b, t), batch, &w),
                || {
                    let logits = Self::motion_prediction(motion, &cut_m, b, t, img);
                    self.motion_term(Some(&logits), &w)
                },
            )
        };
        let o_cut = o.detach().set_requires_grad(true);
        let m_cut = m.detach().set_requires_grad(true);
        let feat = obs.post_feat();
        let (r, c) = self.head_terms(batch, &self.reward.logits(&feat), &self.cont.logit(&feat));
        let terms = [o_cut.shallow_clone(), m_cut.shallow_clone(), r, c];
        let (total, report) = self.harmonized(&obs, &w, terms);

        // Backward: d total / d term for both terms, then each predictor from its term and
        // the rest of the model from the total and the gradients at the cuts.
        let dterm = Tensor::run_backward(&[&total], &[&o_cut, &m_cut], true, false);
        let parts: Vec<Part> = opt.named_params().map(|(n, _)| self.part_of(n)).collect();
        let params: Vec<&Tensor> = opt.named_params().map(|(_, p)| p).collect();
        let [video_params, motion_params, rest_params] =
            [Part::Video, Part::Motion, Part::Rest].map(|part| of_part(&params, &parts, part));
        let piece = |term: &Tensor, dterm: &Tensor, params: &[&Tensor], cut: &Tensor| {
            if !dterm.defined() {
                // The total does not depend on this term: no gradient for its predictor.
                return (params.iter().map(|_| Tensor::new()).collect(), None);
            }
            let mut inputs = params.to_vec();
            inputs.push(cut);
            let mut g = Tensor::run_backward(&[&(term * dterm)], &inputs, false, false);
            let at_cut = g.pop().filter(Tensor::defined);
            (g, at_cut)
        };
        // SAFETY: each piece back-propagates its own graph (built above on its own cut) into
        // its own new gradient tensors; the parameters are only read.
        let ((gv, at_v), (gm, at_m)) = unsafe {
            join(
                || piece(&o, &dterm[0], &video_params, &cut_v),
                || piece(&m, &dterm[1], &motion_params, &cut_m),
            )
        };
        // Not `+=`: that would add in place into `total`, whose storage the report shares.
        let rest = [(&x_v, at_v), (&x_m, at_m)]
            .into_iter()
            .filter_map(|(x, g)| g.map(|g| (x * g).sum(Kind::Float)))
            .fold(total.shallow_clone(), |acc, term| acc + term);
        let gr = Tensor::run_backward(&[&rest], &rest_params, false, false);

        let grads = in_optimiser_order(&parts, gv, gm, gr);
        let flat = opt.flat_from(&grads);
        self.hold_motion_harmonizer(opt, &report);
        let finite = total.isfinite().all();
        let stats = opt.step_with(flat, &finite);
        Ok(WmStep {
            report,
            grad_norm: stats.grad_norm,
            finite: stats.finite.to_kind(Kind::Double),
            starts: obs.posterior_states(),
        })
    }

    /// The part a world-model variable (named as in the var store) belongs to.
    fn part_of(&self, name: &str) -> Part {
        let local = if self.prefix.is_empty() {
            name
        } else {
            name.strip_prefix(&self.prefix)
                .and_then(|n| n.strip_prefix('.'))
                .unwrap_or(name)
        };
        if local.starts_with("video.") {
            Part::Video
        } else if local.starts_with("motion.") {
            Part::Motion
        } else {
            Part::Rest
        }
    }
}

/// The parameters of `params` (in the optimiser's order, `parts` beside them) that belong to
/// `part`.
fn of_part<'a>(params: &[&'a Tensor], parts: &[Part], part: Part) -> Vec<&'a Tensor> {
    params
        .iter()
        .zip(parts)
        .filter(|(_, q)| **q == part)
        .map(|(p, _)| *p)
        .collect()
}

/// The three parts' gradient lists merged back into the optimiser's order; an undefined
/// tensor where a part has no gradient.
fn in_optimiser_order(
    parts: &[Part],
    video: Vec<Tensor>,
    motion: Vec<Tensor>,
    rest: Vec<Tensor>,
) -> Vec<Tensor> {
    let (mut gv, mut gm, mut gr) = (video.into_iter(), motion.into_iter(), rest.into_iter());
    parts
        .iter()
        .map(|part| {
            match part {
                Part::Video => gv.next(),
                Part::Motion => gm.next(),
                Part::Rest => gr.next(),
            }
            .unwrap_or_else(Tensor::new)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use tch::nn;

    use super::*;
    use crate::config::Preset;
    use crate::env::space::ActionSpace;

    /// Two `tiny` world models with the same initial parameters, and their optimisers.
    fn twins() -> Vec<(nn::VarStore, WorldModel, AdamW)> {
        (0..2)
            .map(|_| {
                tch::manual_seed(3);
                let vs = nn::VarStore::new(Device::Cpu);
                let cfg = Preset::Tiny.world_model();
                let a = ActionSpace::Discrete { n: 3 };
                let wm = WorldModel::new(&(vs.root() / "wm"), &cfg, &a).unwrap();
                let opt = AdamW::from_vars(wm.variables(&vs), cfg.optim);
                (vs, wm, opt)
            })
            .collect()
    }

    fn batch(cfg: &crate::config::WorldModelConfig) -> Batch {
        Batch::random(2, 5, 3, cfg.image_size, &mut Rng::new(11))
    }

    #[test]
    fn the_split_step_computes_the_single_backwards_gradient() {
        // Two intra-op threads (this test thread's own setting), so that the predictors do run
        // on two cores where the build has the glue.
        crate::runtime::set_threads(2);
        assert_eq!(two_cores::available(), crate::nn::kernels::BUILT);
        let mut w = twins();
        let batch = batch(w[0].1.config());
        let (_, wm, opt) = &mut w[0];
        assert_eq!(
            wm.splits(&batch),
            crate::nn::kernels::BUILT,
            "tiny is split on two threads"
        );
        let (total, one_report, _) = wm.loss_on_device(&batch, &mut Rng::new(5)).unwrap();
        let one = opt.backward_step(&total);
        let (_, wm2, opt2) = &mut w[1];
        let two = wm2
            .train_step_split(&batch, opt2, &mut Rng::new(5))
            .unwrap();

        let (ga, gb) = (w[0].2.last_grads(), w[1].2.last_grads());
        assert_eq!(ga.len(), gb.len());
        // The largest gradient entry of each part (video, motion, rest).
        let mut largest = [0f64; 3];
        for ((name, a), (name_b, b)) in ga.iter().zip(&gb) {
            assert_eq!(name, name_b);
            let scale = a.abs().max().double_value(&[]);
            let diff = (a - b).abs().max().double_value(&[]);
            assert!(
                diff <= 1e-4 * scale.max(1e-6),
                "{name}: |Δ| {diff} of {scale}"
            );
            let part = &mut largest[w[0].1.part_of(name) as usize];
            *part = part.max(scale);
        }
        // Gradient flowed into every part (AMAS left the motion term on).
        assert!(largest.iter().all(|g| *g > 0.0), "{largest:?}");
        let norm = |s: &crate::optim::StepStats| s.grad_norm.double_value(&[]);
        let (na, nb) = (norm(&one), two.grad_norm.double_value(&[]));
        assert!(na > 0.0 && (na - nb).abs() <= 1e-5 * na, "{na} vs {nb}");
        assert_eq!(two.finite.double_value(&[]), 1.0);
        let (ra, rb) = (
            super::super::resolve_report(&one_report).unwrap(),
            super::super::resolve_report(&two.report).unwrap(),
        );
        assert_eq!(ra.total, rb.total);
        assert_eq!(format!("{:?}", ra.terms), format!("{:?}", rb.terms));
    }
}
