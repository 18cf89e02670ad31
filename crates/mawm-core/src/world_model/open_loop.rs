//! Open-loop evaluation of a world model on recorded episodes (`mawm eval-wm`): observe a
//! context of C recorded frames, imagine K steps with the recorded actions and no frames, and
//! compare every imagined step with what was recorded.
//!
//! How each model's frame for row t + k is produced (the same for MAWM and plain DreamerV3):
//! the posterior pass over the context rows 0..C (row 0 starts the state, as an episode's first
//! step does) gives the state s_{C−1}; each imagined step is the prior step of the RSSM with the
//! action recorded in the next row (a row holds a_{t−1}), ẑ sampled; the frame is the video
//! head on the imagined feature [ẑ ; h] — MAWM's next-frame predictor, whose training input is
//! that prior feature, or DreamerV3's decoder, trained on the posterior feature, which in
//! imagination only the prior can stand in for. Predicted pixels are clamped to [0, 1].
//! The motion predictor, whose training input is [z ; ẑ ; h], gets [ẑ ; ẑ ; h] in imagination;
//! its mask is σ(logit) > 0.5. Horizon 0 is the filtered (teacher-forced) case: each context
//! row after the first as in training (the video head on its training input, the heads on the
//! posterior feature).
//!
//! Per horizon, summed over windows and then divided: the squared error on moving pixels (the
//! recorded GMM mask = 1; the three channels of each) and on static ones, their PSNR
//! 10·log10(1 / MSE); the predicted mask's precision, recall and F1 against the GMM mask; the
//! reward's absolute error; the continue flag's accuracy (σ(logit) > 0.5 against not terminal).

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::WorldModel;
use crate::rng::Rng;

/// One horizon's predictions for B windows, (B, …) each.
#[derive(Debug)]
pub struct Predicted {
    /// Frames in [0, 1], (B, 3, H, W).
    pub frames: Tensor,
    /// The motion predictor's probabilities, (B, H, W), if the model has one.
    pub mask_prob: Option<Tensor>,
    /// Predicted rewards, (B).
    pub reward: Tensor,
    /// Continue logits, (B).
    pub cont_logit: Tensor,
}

/// What one horizon's predictions are compared with: the recorded rows, (B, …) each.
#[derive(Debug)]
pub struct Recorded<'a> {
    /// u8 frames, (B, 3, H, W).
    pub frames: &'a Tensor,
    /// GMM masks in {0, 1}, (B, H, W).
    pub masks: &'a Tensor,
    /// Rewards, (B).
    pub rewards: &'a Tensor,
    /// Terminal flags in {0, 1}, (B).
    pub terminal: &'a Tensor,
}

impl WorldModel {
    /// The open-loop predictions of B windows of `context + horizon` recorded rows: index 0,
    /// the filtered rows 1..context flattened into the batch ((B·(context − 1), …)); index k,
    /// the imagined row context − 1 + k.
    /// # Shapes
    /// frames (B, C + K, 3, H, W) u8, actions (B, C + K, A).
    pub fn open_loop(
        &self,
        frames: &Tensor,
        actions: &Tensor,
        context: i64,
        horizon: i64,
        rng: &mut Rng,
    ) -> Vec<Predicted> {
        tch::no_grad(|| {
            let b = frames.size()[0];
            let dev = frames.device();
            let is_first = Tensor::zeros([b, context], (Kind::Float, dev));
            let _ = is_first.narrow(1, 0, 1).fill_(1.0);
            let ctx_frames = frames.narrow(1, 0, context);
            let obs = self.observe(&ctx_frames, &actions.narrow(1, 0, context), &is_first, rng);
            let p = self.predict(&obs);
            let (c1, img) = (context - 1, self.cfg.image_size);
            let rows = |t: &Tensor| t.narrow(1, 1, c1).flatten(0, 1);
            let mut out = vec![Predicted {
                frames: rows(&p.video).clamp(0.0, 1.0),
                mask_prob: p.motion_logits.as_ref().map(|m| rows(m).sigmoid()),
                reward: rows(&self.reward.two_hot.decode(&p.reward_logits)),
                cont_logit: rows(&p.cont_logit),
            }];
            // The posterior state at the last context row of each window (rows are b-major).
            let s = obs.posterior_states();
            let last =
                Tensor::arange_start_step(context - 1, b * context, context, (Kind::Int64, dev));
            let mut s = super::RssmState {
                deter: s.deter.index_select(0, &last),
                stoch: s.stoch.index_select(0, &last),
                logits: s.logits.index_select(0, &last),
            };
            for k in 1..=horizon {
                let a = actions.select(1, context - 1 + k).to_kind(Kind::Float);
                s = self.imagine_step(&s, &a, rng);
                // Next-frame predictor or reconstruction decoder alike: the imagined feature.
                let feat = s.feat();
                let video = self
                    .video_prediction(&feat, b, 1)
                    .squeeze_dim(1)
                    .clamp(0.0, 1.0);
                let mask_prob = self.motion.as_ref().map(|m| {
                    let x = Tensor::cat(&[&s.stoch, &s.stoch, &s.deter], -1);
                    Self::motion_prediction(m, &x, b, 1, img)
                        .squeeze_dim(1)
                        .sigmoid()
                });
                out.push(Predicted {
                    frames: video,
                    mask_prob,
                    reward: self.reward.predict(&feat),
                    cont_logit: self.cont.logit(&feat),
                });
            }
            out
        })
    }
}

/// Running sums of one horizon.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct Sums {
    rows: f64,
    moving_se: f64,
    moving_n: f64,
    static_se: f64,
    static_n: f64,
    tp: f64,
    fp: f64,
    fn_: f64,
    masks: bool,
    reward_ae: f64,
    cont_ok: f64,
}

/// One horizon's metrics (module docs say how each is computed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HorizonMetrics {
    /// k; 0 is the filtered case.
    pub horizon: usize,
    /// Rows compared.
    pub rows: u64,
    /// Mean squared error on moving and on static pixels.
    pub moving_mse: f64,
    /// PSNR (dB) of the moving pixels' MSE.
    pub moving_psnr: f64,
    /// Mean squared error on static pixels.
    pub static_mse: f64,
    /// PSNR (dB) of the static pixels' MSE.
    pub static_psnr: f64,
    /// The share of pixels the GMM marked moving.
    pub moving_share: f64,
    /// The motion predictor's precision, recall and F1 against the GMM mask (`None`
    /// without a motion predictor, or where it has nothing to score).
    pub mask_precision: Option<f64>,
    /// Recall of the predicted mask.
    pub mask_recall: Option<f64>,
    /// F1 of the predicted mask.
    pub mask_f1: Option<f64>,
    /// Mean absolute reward error.
    pub reward_mae: f64,
    /// Share of rows whose continue flag is predicted right.
    pub cont_accuracy: f64,
}

/// The metrics of every horizon, accumulated window batch by window batch.
#[derive(Debug, Clone)]
pub struct OpenLoopMetrics {
    sums: Vec<Sums>,
}

impl OpenLoopMetrics {
    /// Empty sums for horizons 0..=`horizon`.
    pub fn new(horizon: usize) -> Self {
        Self {
            sums: vec![Sums::default(); horizon + 1],
        }
    }

    /// Adds horizon `k`'s predictions against the recorded rows.
    pub fn add(&mut self, k: usize, p: &Predicted, r: &Recorded<'_>) {
        let s = &mut self.sums[k];
        let truth = r.frames.to_kind(Kind::Float) / 255.0;
        let mask = r.masks.to_kind(Kind::Float);
        let se = (&p.frames - truth)
            .square()
            .sum_dim_intlist(&[1i64][..], false, Kind::Float);
        let f = |t: Tensor| t.double_value(&[]);
        let channels = p.frames.size()[1] as f64;
        s.rows += p.frames.size()[0] as f64;
        s.moving_se += f((&se * &mask).sum(Kind::Double));
        s.static_se += f((&se * (-&mask + 1.0)).sum(Kind::Double));
        let moving = f(mask.sum(Kind::Double));
        s.moving_n += channels * moving;
        s.static_n += channels * (mask.numel() as f64 - moving);
        if let Some(prob) = &p.mask_prob {
            let pred = prob.gt(0.5).to_kind(Kind::Float);
            s.masks = true;
            s.tp += f((&pred * &mask).sum(Kind::Double));
            s.fp += f((&pred * (-&mask + 1.0)).sum(Kind::Double));
            s.fn_ += f(((-&pred + 1.0) * &mask).sum(Kind::Double));
        }
        let rewards = r.rewards.to_kind(Kind::Float);
        s.reward_ae += f((&p.reward - rewards).abs().sum(Kind::Double));
        let cont = r.terminal.to_kind(Kind::Float).lt(0.5);
        s.cont_ok += f(p.cont_logit.gt(0.0).eq_tensor(&cont).sum(Kind::Double));
    }

    /// The metrics of every horizon, 0 first.
    pub fn horizons(&self) -> Vec<HorizonMetrics> {
        let div = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
        let psnr = |mse: f64| 10.0 * (1.0 / mse).log10();
        self.sums
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let (moving_mse, static_mse) =
                    (div(s.moving_se, s.moving_n), div(s.static_se, s.static_n));
                let (precision, recall) = (div(s.tp, s.tp + s.fp), div(s.tp, s.tp + s.fn_));
                let f1 = div(2.0 * s.tp, 2.0 * s.tp + s.fp + s.fn_);
                let some = |x: f64| (s.masks && x.is_finite()).then_some(x);
                HorizonMetrics {
                    horizon: k,
                    rows: s.rows as u64,
                    moving_mse,
                    moving_psnr: psnr(moving_mse),
                    static_mse,
                    static_psnr: psnr(static_mse),
                    moving_share: div(s.moving_n, s.moving_n + s.static_n),
                    mask_precision: some(precision),
                    mask_recall: some(recall),
                    mask_f1: some(f1),
                    reward_mae: div(s.reward_ae, s.rows),
                    cont_accuracy: div(s.cont_ok, s.rows),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn the_metrics_of_a_tiny_case_are_the_hand_computed_ones() {
        // One 1×2×2 "RGB" row: the GMM marks pixel (0, 0) moving.
        let truth =
            Tensor::from_slice(&[255u8, 0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0]).view([1, 3, 2, 2]);
        let mask = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]).view([1, 2, 2]);
        // Prediction: 0.5 everywhere.
        let pred = Tensor::full([1, 3, 2, 2], 0.5, (Kind::Float, Device::Cpu));
        // Predicted mask: pixels (0, 0) and (0, 1).
        let prob = Tensor::from_slice(&[0.9f32, 0.8, 0.1, 0.2]).view([1, 2, 2]);
        let p = Predicted {
            frames: pred,
            mask_prob: Some(prob),
            reward: Tensor::from_slice(&[0.25f32]),
            cont_logit: Tensor::from_slice(&[-1.0f32]),
        };
        let rec = Recorded {
            frames: &truth,
            masks: &mask,
            rewards: &Tensor::from_slice(&[1.0f32]),
            terminal: &Tensor::from_slice(&[0.0f32]),
        };
        let mut m = OpenLoopMetrics::new(1);
        m.add(1, &p, &rec);
        let h = m.horizons()[1];
        // Moving pixel (0, 0): truth (1, 0, 1) → errors 0.25 each over 3 channels.
        assert!((h.moving_mse - 0.25).abs() < 1e-9, "{h:?}");
        // Static: 9 values, each 0.25 away (truth 0 or 1).
        assert!((h.static_mse - 0.25).abs() < 1e-9);
        assert!((h.moving_psnr - 10.0 * 4f64.log10()).abs() < 1e-9);
        assert!((h.moving_share - 0.25).abs() < 1e-12);
        // TP 1 (0, 0); FP 1 (0, 1); FN 0.
        assert_eq!(h.mask_precision, Some(0.5));
        assert_eq!(h.mask_recall, Some(1.0));
        assert!((h.mask_f1.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert!((h.reward_mae - 0.75).abs() < 1e-7);
        // Logit −1: "ends" predicted; the row continues: wrong.
        assert_eq!(h.cont_accuracy, 0.0);
        assert_eq!(h.rows, 1);
        // Horizon 0 saw nothing.
        assert!(m.horizons()[0].moving_mse.is_nan());
    }
}
