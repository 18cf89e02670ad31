//! The transposed-conv decoder shared by the video predictor (Table 5) and the motion
//! predictor (Table 6): an affine layer to (8·depth, H/16, W/16), three 4×4 stride-2 deconvs with
//! channel LayerNorm and SiLU, and a last deconv with bias to the output channels.

use tch::{nn, Tensor};

use crate::nn::layers::{Conv, ConvSpec, Linear, Norm, WeightInit};
use serde::{Deserialize, Serialize};

/// The video and motion predictors' transposed-conv stack (Tables 5–6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecoderConfig {
    /// Filters before the last deconv (32); the stack runs 8·depth → 4·depth → 2·depth → depth.
    pub depth: i64,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        Self { depth: 32 }
    }
}

#[derive(Debug)]
struct DeconvStage {
    conv: Conv,
    norm: Norm,
}

/// Features → per-pixel maps.
#[derive(Debug)]
pub struct ConvDecoder {
    fc: Linear,
    stages: Vec<DeconvStage>,
    last: Conv,
    depth: i64,
    side: i64,
}

impl ConvDecoder {
    /// Variables `p/fc/…`, `p/deconv{1..3}/weight`, `p/deconv{i}/norm/…`, `p/deconv4/…`.
    pub fn new(
        p: &nn::Path,
        in_dim: i64,
        cfg: &DecoderConfig,
        out_channels: i64,
        image_size: i64,
    ) -> Self {
        let d = cfg.depth;
        let side = image_size / 16;
        let fc = Linear::new(
            &(p / "fc"),
            in_dim,
            8 * d * side * side,
            true,
            WeightInit::Uniform(1.0),
        );
        let mut stages = Vec::new();
        let mut c = 8 * d;
        for i in 0..3 {
            let ps = p / format!("deconv{}", i + 1);
            // k = 4, s = 2, padding 1, output padding 0 doubles H and W; no bias (LN follows).
            let conv = Conv::transposed(&ps, ConvSpec::stride2(c, c / 2));
            let norm = Norm::new(&(&ps / "norm"), c / 2);
            stages.push(DeconvStage { conv, norm });
            c /= 2;
        }
        let last = Conv::transposed(
            &(p / "deconv4"),
            ConvSpec {
                bias: true,
                init: WeightInit::Uniform(1.0),
                ..ConvSpec::stride2(c, out_channels)
            },
        );
        Self {
            fc,
            stages,
            last,
            depth: d,
            side,
        }
    }

    /// Maps of every stage, for shape checks: fc (reshaped) → deconv1…deconv4.
    pub fn stages(&self, x: &Tensor) -> Vec<Tensor> {
        let mut out = Vec::new();
        let h = self
            .fc
            .forward(x)
            .reshape([-1, 8 * self.depth, self.side, self.side]);
        let mut h = crate::nn::layers::channels_last(&h);
        out.push(h.shallow_clone());
        for s in &self.stages {
            h = s.norm.forward_channels_silu(&s.conv.forward(&h));
            out.push(h.shallow_clone());
        }
        out.push(self.last.forward(&h));
        out
    }

    /// # Shapes
    /// x (N, in_dim) → (N, out_channels, H, W), no output activation.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.stages(x).pop().expect("decoder has stages")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn paper_shapes_and_counts() {
        let vs = nn::VarStore::new(Device::Cpu);
        let video = ConvDecoder::new(
            &(vs.root() / "video"),
            2560,
            &DecoderConfig::default(),
            3,
            64,
        );
        let motion = ConvDecoder::new(
            &(vs.root() / "motion"),
            4608,
            &DecoderConfig::default(),
            1,
            64,
        );
        let x = Tensor::zeros([2, 2560], (Kind::Float, Device::Cpu));
        let shapes: Vec<Vec<i64>> = video.stages(&x).iter().map(|t| t.size()).collect();
        assert_eq!(
            shapes,
            vec![
                vec![2, 256, 4, 4],
                vec![2, 128, 8, 8],
                vec![2, 64, 16, 16],
                vec![2, 32, 32, 32],
                vec![2, 3, 64, 64]
            ]
        );
        assert_eq!(
            motion
                .forward(&Tensor::zeros([2, 4608], (Kind::Float, Device::Cpu)))
                .size(),
            vec![2, 1, 64, 64]
        );
        // Spec §11.1: 11,179,971 and 19,567,553.
        assert_eq!(crate::nn::layers::count_params(&vs, "video"), 11_179_971);
        assert_eq!(crate::nn::layers::count_params(&vs, "motion"), 19_567_553);
    }
}
