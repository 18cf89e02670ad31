//! The image encoder (Table 3): CBAM on the centred image, four 4×4 stride-2 convolutions with
//! per-pixel channel LayerNorm and SiLU, CBAM on the last map, flattened.

use tch::{nn, Tensor};

use crate::world_model::cbam::Cbam;
use serde::{Deserialize, Serialize};

use crate::nn::layers::{Conv, ConvSpec, Norm};
use crate::world_model::cbam::GateInit;

/// The CBAM image encoder (Table 3, eqs. 9–10).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderConfig {
    /// Filters of the first conv; doubled at each of the four stages (32 → 256).
    pub depth: i64,
    /// Both CBAM stages on (Table 9 "− CBAM" is `false`).
    pub cbam: bool,
    /// Channel-attention reduction r of the input CBAM (1).
    pub cbam_in_reduction: i64,
    /// Spatial-attention kernel k of the input CBAM (3).
    pub cbam_in_kernel: i64,
    /// Channel-attention reduction r of the output CBAM (2).
    pub cbam_out_reduction: i64,
    /// Spatial-attention kernel k of the output CBAM (1).
    pub cbam_out_kernel: i64,
    /// Learning-rate multiplier of the CBAM parameters (1: the paper trains every parameter at
    /// the world model's rate).
    pub cbam_lr_scale: f64,
    /// Initial weights of both CBAM spatial-gate convolutions: `trunc_normal` (spec §3.7, every
    /// hidden weight) or `zeros` (each gate starts at ½ everywhere, whatever the seed; the
    /// output gate has only two weights, and an unlucky draw can start it shut).
    pub cbam_spatial_init: GateInit,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self {
            depth: 32,
            cbam: true,
            cbam_in_reduction: 1,
            cbam_in_kernel: 3,
            cbam_out_reduction: 2,
            cbam_out_kernel: 1,
            cbam_lr_scale: 1.0,
            cbam_spatial_init: GateInit::TruncNormal,
        }
    }
}

impl EncoderConfig {
    /// Channels after the last conv stage (8·depth).
    pub fn out_channels(&self) -> i64 {
        8 * self.depth
    }
    /// Size of the flattened embedding e_t for a square image of side `image` (4 stride-2 stages).
    pub fn embed_dim(&self, image: i64) -> i64 {
        self.out_channels() * (image / 16) * (image / 16)
    }
}

#[derive(Debug)]
struct ConvStage {
    conv: Conv,
    norm: Norm,
}

/// Frames → embeddings e_t.
#[derive(Debug)]
pub struct Encoder {
    cbam_in: Option<Cbam>,
    stages: Vec<ConvStage>,
    cbam_out: Option<Cbam>,
    embed_dim: i64,
}

impl Encoder {
    /// Variables `p/cbam_in/…`, `p/conv{1..4}/weight`, `p/conv{i}/norm/…`, `p/cbam_out/…`.
    pub fn new(p: &nn::Path, cfg: &EncoderConfig, image_size: i64, channels: i64) -> Self {
        let cbam_in = cfg.cbam.then(|| {
            Cbam::new(
                &(p / "cbam_in"),
                channels,
                cfg.cbam_in_reduction,
                cfg.cbam_in_kernel,
                cfg.cbam_spatial_init,
            )
        });
        let mut stages = Vec::new();
        let mut c_in = channels;
        for i in 0..4 {
            let c_out = cfg.depth << i;
            let ps = p / format!("conv{}", i + 1);
            // TF "same" padding for k = 4, s = 2 on even sizes is 1 pixel on every side; no bias (LN follows).
            let conv = Conv::new(&ps, ConvSpec::stride2(c_in, c_out));
            let norm = Norm::new(&(&ps / "norm"), c_out);
            stages.push(ConvStage { conv, norm });
            c_in = c_out;
        }
        let cbam_out = cfg.cbam.then(|| {
            Cbam::new(
                &(p / "cbam_out"),
                c_in,
                cfg.cbam_out_reduction,
                cfg.cbam_out_kernel,
                cfg.cbam_spatial_init,
            )
        });
        Self {
            cbam_in,
            stages,
            cbam_out,
            embed_dim: cfg.embed_dim(image_size),
        }
    }

    /// Width of e_t.
    pub fn embed_dim(&self) -> i64 {
        self.embed_dim
    }

    /// Feature maps of every stage, for shape checks: input → CBAM-in → conv1…conv4 → CBAM-out.
    /// `images`: (N, C, H, W) floats in [0, 1].
    pub fn stages(&self, images: &Tensor) -> Vec<Tensor> {
        let mut out = Vec::new();
        let mut x = images - 0.5;
        if let Some(c) = &self.cbam_in {
            x = c.forward(&x);
        }
        out.push(x.shallow_clone());
        for s in &self.stages {
            x = s.norm.forward_channels_silu(&s.conv.forward(&x));
            out.push(x.shallow_clone());
        }
        if let Some(c) = &self.cbam_out {
            x = c.forward(&x);
        }
        out.push(x);
        out
    }

    /// # Shapes
    /// images (N, C, H, W) floats in [0, 1] → embed (N, 8·depth·H/16·W/16), channel-major.
    pub fn forward(&self, images: &Tensor) -> Tensor {
        debug_assert_eq!(images.dim(), 4, "encoder expects (N, C, H, W)");
        let last = self.stages(images).pop().expect("encoder has stages");
        last.flatten(1, -1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn paper_stage_shapes_and_count() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = EncoderConfig::default();
        let enc = Encoder::new(&(vs.root() / "encoder"), &cfg, 64, 3);
        let x = Tensor::rand([2, 3, 64, 64], (Kind::Float, Device::Cpu));
        let shapes: Vec<Vec<i64>> = enc.stages(&x).iter().map(|t| t.size()).collect();
        assert_eq!(
            shapes,
            vec![
                vec![2, 3, 64, 64],
                vec![2, 32, 32, 32],
                vec![2, 64, 16, 16],
                vec![2, 128, 8, 8],
                vec![2, 256, 4, 4],
                vec![2, 256, 4, 4]
            ]
        );
        assert_eq!(enc.forward(&x).size(), vec![2, 4096]);
        // Spec §11.1: 756,198 parameters.
        assert_eq!(crate::nn::layers::count_params(&vs, "encoder"), 756_198);
        let vs2 = nn::VarStore::new(Device::Cpu);
        let _ = Encoder::new(&vs2.root(), &EncoderConfig { cbam: false, ..cfg }, 64, 3);
        assert_eq!(
            crate::nn::layers::count_params(&vs2, ""),
            756_198 - 36 - 65_538
        );
    }
}
