//! CBAM, the convolutional block attention module (eqs. 9–10; spec §3.1): channel attention
//! with reduction r, then spatial attention with kernel k. No biases (eqs. 9–10 have none).

use tch::{nn, Kind, Tensor};

use crate::nn::layers::{trunc_normal, Conv, ConvSpec, WeightInit};
use crate::rng::init_rng;
use serde::{Deserialize, Serialize};

/// How a CBAM spatial gate's convolution starts (`encoder.cbam_spatial_init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateInit {
    /// Truncated normal, fan-avg (spec §3.7).
    TruncNormal,
    /// All zeros: σ(0) = ½ at every pixel.
    Zeros,
}

/// Channel then spatial attention over a (N, C, H, W) map.
#[derive(Debug)]
pub struct Cbam {
    /// W1 ∈ R^{(C/r)×C}, shared by the average- and max-pooled branches.
    w1: Tensor,
    /// W2 ∈ R^{C×(C/r)}.
    w2: Tensor,
    /// The 2 → 1 channel k×k convolution of the spatial gate.
    spatial: Conv,
}

impl Cbam {
    /// Variables `p/channel/w1`, `p/channel/w2`, `p/spatial/weight`.
    pub fn new(
        p: &nn::Path,
        channels: i64,
        reduction: i64,
        kernel: i64,
        spatial_init: GateInit,
    ) -> Self {
        let hidden = channels / reduction;
        let pc = p / "channel";
        let w1 = trunc_normal(
            &[hidden, channels],
            channels,
            hidden,
            &mut init_rng(&pc.path("w1")),
            p.device(),
        );
        let w2 = trunc_normal(
            &[channels, hidden],
            hidden,
            channels,
            &mut init_rng(&pc.path("w2")),
            p.device(),
        );
        let (w1, w2) = (pc.var_copy("w1", &w1), pc.var_copy("w2", &w2));
        let spatial = Conv::new(
            &(p / "spatial"),
            ConvSpec {
                inp: 2,
                out: 1,
                kernel,
                stride: 1,
                padding: (kernel - 1) / 2,
                bias: false,
                init: match spatial_init {
                    GateInit::TruncNormal => WeightInit::TruncNormal,
                    // Uniform with scale 0 is all zeros (spec §3.7).
                    GateInit::Zeros => WeightInit::Uniform(0.0),
                },
            },
        );
        Self { w1, w2, spatial }
    }

    /// Eq. 9: g = σ(W2·ReLU(W1·AvgPool(F)) + W2·ReLU(W1·MaxPool(F))), F^c = g ⊙ F.
    /// (N, C, H, W) → (N, C, H, W).
    /// (The tests' composition of [`Cbam::channel_gate`] and `scale`; [`Cbam::forward`] hands
    /// the gate to the fused kernel where it applies.)
    #[cfg(test)]
    pub fn channel_attention(&self, f: &Tensor) -> Tensor {
        scale(f, &self.channel_gate(f))
    }

    /// Eq. 9's gate g, (N, C, H, W) → (N, C).
    pub fn channel_gate(&self, f: &Tensor) -> Tensor {
        let avg = f.mean_dim([2i64, 3].as_slice(), false, Kind::Float);
        let max = f.amax([2i64, 3].as_slice(), false);
        let mlp = |x: &Tensor| {
            x.linear::<&Tensor>(&self.w1, None)
                .relu()
                .linear::<&Tensor>(&self.w2, None)
        };
        (mlp(&avg) + mlp(&max)).sigmoid()
    }

    /// Eq. 10: s = σ(Conv_k([mean_c F^c ; max_c F^c])), F^s = s ⊙ F^c. (N, C, H, W) → same.
    pub fn spatial_attention(&self, f: &Tensor) -> Tensor {
        let avg = f.mean_dim([1i64].as_slice(), true, Kind::Float);
        let max = f.amax([1i64].as_slice(), true);
        let pooled = Tensor::cat(&[avg, max], 1);
        // A 2 → 1-channel convolution: channels-last is much faster from 2 images on (oneDNN's
        // NCHW path for one output channel is slow), NCHW for a single image (acting).
        let s = if pooled.size()[0] == 1 {
            self.spatial.forward_in_layout(&pooled)
        } else {
            self.spatial.forward(&pooled)
        }
        .sigmoid();
        f * s
    }

    /// Channel attention, then spatial attention. On a CPU, for an `f` that needs no gradient
    /// (the encoder's input image), the scaling and the spatial gate run as one fused kernel
    /// ([`crate::nn::kernels::cbam_gate`]; output channels-last); otherwise as the composition.
    pub fn forward(&self, f: &Tensor) -> Tensor {
        let g = self.channel_gate(f);
        crate::nn::kernels::cbam_gate(f, &g, &self.spatial.weight)
            .unwrap_or_else(|| self.spatial_attention(&scale(f, &g)))
    }
}

/// Eq. 9's F^c = g ⊙ F: the gate g (N, C) over every pixel of F (N, C, H, W).
fn scale(f: &Tensor, g: &Tensor) -> Tensor {
    f * g.unsqueeze(-1).unsqueeze(-1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn set(t: &Tensor, v: &[f32]) {
        tch::no_grad(|| {
            let mut t = t.shallow_clone();
            t.copy_(&Tensor::from_slice(v).view_as(&t));
        });
    }

    /// Hand-worked eq. 9–10 on a 2-channel 1×2 map with r = 1, k = 1.
    /// F = [[1, 3]], [[−2, 0]] (channel 0, channel 1). W1 = I, W2 = I.
    /// avg = (2, −1), max = (3, 0); ReLU(W1·avg) = (2, 0), ReLU(W1·max) = (3, 0);
    /// g = σ(5, 0) = (0.993307, 0.5); F^c = [[0.993307, 2.979921]], [[−1, 0]].
    /// Spatial with w = (1, −1): per pixel mean_c − max_c:
    ///   pixel 0: mean = −0.003346, max = 0.993307 → σ(−0.996654) = 0.269600;
    ///   pixel 1: mean = 1.489960, max = 2.979921 → σ(−1.489960) = 0.183928.
    /// F^s = F^c·s: [[0.267795, 0.548090]], [[−0.269600, 0]].
    #[test]
    fn cbam_by_hand() {
        let vs = nn::VarStore::new(Device::Cpu);
        let c = Cbam::new(&vs.root(), 2, 1, 1, GateInit::TruncNormal);
        set(&c.w1, &[1.0, 0.0, 0.0, 1.0]);
        set(&c.w2, &[1.0, 0.0, 0.0, 1.0]);
        set(&c.spatial.weight, &[1.0, -1.0]);
        let f = Tensor::from_slice(&[1.0f32, 3.0, -2.0, 0.0]).view([1, 2, 1, 2]);
        let fc = c.channel_attention(&f);
        let v: Vec<f32> = Vec::try_from(fc.flatten(0, -1)).unwrap();
        let want = [0.993307, 2.979921, -1.0, 0.0];
        for (a, b) in v.iter().zip(want) {
            assert!((*a as f64 - b).abs() < 1e-5, "{v:?}");
        }
        let fs = c.forward(&f);
        let v: Vec<f32> = Vec::try_from(fs.flatten(0, -1)).unwrap();
        let want = [0.267795, 0.548090, -0.269600, 0.0];
        for (a, b) in v.iter().zip(want) {
            assert!((*a as f64 - b).abs() < 1e-5, "{v:?}");
        }
    }

    /// The fused image path of `forward` (an input without gradient on a CPU) against the
    /// composition, values and the gradients of all three weights, on u8-grid images.
    #[test]
    fn forward_on_an_image_equals_the_composition_with_gradients() {
        let vs = nn::VarStore::new(Device::Cpu);
        let c = Cbam::new(&vs.root(), 3, 1, 3, GateInit::TruncNormal);
        let f = Tensor::randint(256, [4, 3, 64, 64], (Kind::Float, Device::Cpu)) / 255.0 - 0.5;
        let up = Tensor::randn([4, 3, 64, 64], (Kind::Float, Device::Cpu));
        let weights = [&c.w1, &c.w2, &c.spatial.weight];
        let run = |y: Tensor| {
            let g = Tensor::run_backward(&[(&y * &up).sum(Kind::Float)], &weights, false, false);
            (y.detach().contiguous(), g)
        };
        let (ya, ga) = run(c.forward(&f));
        let (yb, gb) = run(c.spatial_attention(&c.channel_attention(&f)));
        assert!(ya.allclose(&yb, 1e-5, 1e-5, false));
        for (k, (a, b)) in ga.iter().zip(&gb).enumerate() {
            let err = (a - b).abs().max().double_value(&[]);
            let scale = b.abs().max().double_value(&[]);
            assert!(err <= 1e-4 * (1.0 + scale), "weight {k}: off by {err}");
        }
    }

    #[test]
    fn parameter_counts_match_the_paper_shapes() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = Cbam::new(&(vs.root() / "in"), 3, 1, 3, GateInit::TruncNormal);
        let _ = Cbam::new(&(vs.root() / "out"), 256, 2, 1, GateInit::TruncNormal);
        // Spec §11.1: CBAM-in 18 + 18, CBAM-out 65,536 + 2.
        assert_eq!(crate::nn::layers::count_params(&vs, "in"), 36);
        assert_eq!(crate::nn::layers::count_params(&vs, "out"), 65_538);
    }

    /// `zeros`: the spatial gate starts at σ(0) = ½ on every pixel, whatever the seed, and the
    /// channel MLP keeps its random start.
    #[test]
    fn a_zero_initialised_spatial_gate_starts_half_open() {
        let vs = nn::VarStore::new(Device::Cpu);
        let c = Cbam::new(&vs.root(), 4, 2, 3, GateInit::Zeros);
        assert_eq!(
            c.spatial.weight.abs().sum(Kind::Float).double_value(&[]),
            0.0
        );
        assert!(c.w1.abs().sum(Kind::Float).double_value(&[]) > 0.0);
        let f = Tensor::randn([2, 4, 5, 5], (Kind::Float, Device::Cpu));
        let fc = c.channel_attention(&f);
        let diff = (c.forward(&f) - fc * 0.5).abs().max().double_value(&[]);
        assert!(diff < 1e-6, "{diff}");
    }
}
