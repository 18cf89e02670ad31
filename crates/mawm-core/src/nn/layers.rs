//! Layers with DreamerV3's initialisation (spec §3.7) and LayerNorm with ε = 1e-3.
//!
//! Every layer takes a `tch::nn::Path` and creates its variables under it, so names read as a
//! tree (`wm/encoder/conv1/weight`, `wm/encoder/conv1/norm/weight`).

use tch::{nn, Kind, Tensor};

use crate::rng::{init_rng, Rng};

/// LayerNorm ε everywhere (spec §0.2).
pub const LN_EPS: f64 = 1e-3;

/// fan_avg = (fan_in + fan_out)/2 with fan = receptive field × channels.
fn fan_avg(fan_in: i64, fan_out: i64) -> f64 {
    (fan_in + fan_out) as f64 / 2.0
}

/// Truncated normal on [−2σ, 2σ] whose realised std is sqrt(1/fan_avg) (spec §3.7), drawn by
/// inverse CDF: u ~ U[Φ(−2), Φ(2)], x = σ_w·√2·erfinv(2u − 1), σ_w = sqrt(1/fan_avg)/0.87962566.
pub fn trunc_normal(
    dims: &[i64],
    fan_in: i64,
    fan_out: i64,
    rng: &mut Rng,
    device: tch::Device,
) -> Tensor {
    const PHI_M2: f64 = 0.022_750_131_948_179_2; // Φ(−2)
    let std = (1.0 / fan_avg(fan_in, fan_out)).sqrt() / 0.879_625_66;
    let u = rng.uniform_range(dims, PHI_M2, 1.0 - PHI_M2, device);
    (u * 2.0 - 1.0).erfinv() * (std * std::f64::consts::SQRT_2)
}

/// U(−ℓ, ℓ) with ℓ = sqrt(3·scale/fan_avg); scale 0 gives zeros (spec §3.7).
pub fn uniform_scaled(
    dims: &[i64],
    fan_in: i64,
    fan_out: i64,
    scale: f64,
    rng: &mut Rng,
    device: tch::Device,
) -> Tensor {
    if scale == 0.0 {
        return Tensor::zeros(dims, (Kind::Float, device));
    }
    let limit = (3.0 * scale / fan_avg(fan_in, fan_out)).sqrt();
    rng.uniform_range(dims, -limit, limit, device)
}

/// How a layer's weight is initialised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightInit {
    /// Truncated normal, fan-avg (hidden layers).
    TruncNormal,
    /// Uniform with this scale (output-type layers).
    Uniform(f64),
}

fn init_weight(p: &nn::Path, dims: &[i64], fan_in: i64, fan_out: i64, init: WeightInit) -> Tensor {
    // Each variable draws from its own stream, keyed by its full name (see `rng`).
    let mut rng = init_rng(&p.path("weight"));
    let t = match init {
        WeightInit::TruncNormal => trunc_normal(dims, fan_in, fan_out, &mut rng, p.device()),
        WeightInit::Uniform(s) => uniform_scaled(dims, fan_in, fan_out, s, &mut rng, p.device()),
    };
    p.var_copy("weight", &t)
}

/// y = x·Wᵀ (+ b).
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    pub fn new(p: &nn::Path, inp: i64, out: i64, bias: bool, init: WeightInit) -> Self {
        let weight = init_weight(p, &[out, inp], inp, out, init);
        let bias = bias.then(|| p.zeros("bias", &[out]));
        Self { weight, bias }
    }

    /// (…, in) → (…, out); a large layer at one frame in inference on two cores
    /// ([`crate::nn::split_linear`]: the same values).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        crate::nn::split_linear::linear(x, &self.weight, self.bias.as_ref())
            .unwrap_or_else(|| x.linear(&self.weight, self.bias.as_ref()))
    }
}

const SMALL_NORM: i64 = 16;

/// The same (N, C, H, W) tensor in channels-last memory order (NHWC strides); no copy if it
/// already is.
pub fn channels_last(x: &Tensor) -> Tensor {
    let nhwc = x.permute([0, 2, 3, 1]);
    if nhwc.is_contiguous() {
        x.shallow_clone()
    } else {
        nhwc.contiguous().permute([0, 3, 1, 2])
    }
}

/// LayerNorm over the last dimension, learnable gain (1) and bias (0), ε = 1e-3.
#[derive(Debug)]
pub struct Norm {
    weight: Tensor,
    bias: Tensor,
    dim: i64,
}

impl Norm {
    /// A norm over `dim` channels with learnable scale and shift.
    pub fn new(p: &nn::Path, dim: i64) -> Self {
        Self {
            weight: p.ones("weight", &[dim]),
            bias: p.zeros("bias", &[dim]),
            dim,
        }
    }

    /// (…, dim) → (…, dim).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.layer_norm(
            [self.dim],
            Some(&self.weight),
            Some(&self.bias),
            LN_EPS,
            true,
        )
    }

    /// Per-pixel LayerNorm over the channels of a feature map (spec §12.3):
    /// (N, C, H, W) → (N, C, H, W), returned in channels-last memory order.
    pub fn forward_channels(&self, x: &Tensor) -> Tensor {
        let nhwc = channels_last(x).permute([0, 2, 3, 1]);
        let y = if self.dim < SMALL_NORM {
            nhwc.layer_norm::<&Tensor>([self.dim], None, None, LN_EPS, true) * &self.weight
                + &self.bias
        } else {
            nhwc.layer_norm(
                [self.dim],
                Some(&self.weight),
                Some(&self.bias),
                LN_EPS,
                true,
            )
        };
        y.permute([0, 3, 1, 2])
    }

    /// SiLU of [`Norm::forward_channels`], the stage every conv stack applies: one fused pass
    /// on a CPU ([`crate::nn::kernels::channel_norm_silu`]), the composition elsewhere.
    pub fn forward_channels_silu(&self, x: &Tensor) -> Tensor {
        let x = channels_last(x);
        crate::nn::kernels::channel_norm_silu(&x, &self.weight, &self.bias, LN_EPS)
            .unwrap_or_else(|| self.forward_channels(&x).silu())
    }
}

/// Linear (no bias) → LayerNorm → SiLU, the hidden layer used throughout DreamerV3.
#[derive(Debug)]
pub struct DenseNormAct {
    linear: Linear,
    norm: Norm,
}

impl DenseNormAct {
    pub fn new(p: &nn::Path, inp: i64, out: i64) -> Self {
        Self {
            linear: Linear::new(p, inp, out, false, WeightInit::TruncNormal),
            norm: Norm::new(&(p / "norm"), out),
        }
    }

    /// (…, in) → (…, out).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.activate(&self.linear.forward(x))
    }

    /// The weight's columns [start, start + len): the part of the affine map that reads one
    /// slice of a concatenated input. Take it once and reuse it across steps (one gradient
    /// node for all uses).
    pub fn weight_columns(&self, start: i64, len: i64) -> Tensor {
        self.linear.weight.narrow(1, start, len)
    }

    /// LayerNorm then SiLU of a pre-activation. With `pre` = Σ_k x_k·W_kᵀ over the parts of a
    /// concatenated input (see [`DenseNormAct::weight_columns`]) this equals `forward` of the
    /// concatenation up to float rounding.
    pub fn activate(&self, pre: &Tensor) -> Tensor {
        self.norm.forward(pre).silu()
    }
}

/// A multi-layer perceptron: `layers` × [`DenseNormAct`] then an affine output layer.
#[derive(Debug)]
pub struct Mlp {
    hidden: Vec<DenseNormAct>,
    out: Linear,
}

impl Mlp {
    /// Variables under `p/layer{i}` and `p/out`.
    pub fn new(p: &nn::Path, inp: i64, units: i64, layers: i64, out: i64, out_scale: f64) -> Self {
        let mut hidden = Vec::new();
        let mut d = inp;
        for i in 0..layers {
            hidden.push(DenseNormAct::new(&(p / format!("layer{i}")), d, units));
            d = units;
        }
        let out = Linear::new(&(p / "out"), d, out, true, WeightInit::Uniform(out_scale));
        Self { hidden, out }
    }

    /// (…, in) → (…, out).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = x.shallow_clone();
        for l in &self.hidden {
            h = l.forward(&h);
        }
        self.out.forward(&h)
    }
}

/// The shape and initialisation of a [`Conv`]: channels, square kernel, stride, padding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConvSpec {
    pub inp: i64,
    pub out: i64,
    pub kernel: i64,
    pub stride: i64,
    pub padding: i64,
    pub bias: bool,
    pub init: WeightInit,
}

impl ConvSpec {
    /// The encoder's and decoder's resampling stage: k = 4, stride 2, padding 1 (halves H and W,
    /// doubles them when transposed; TF "same" for even sizes), no bias (a LayerNorm follows), truncated-normal weights.
    pub fn stride2(inp: i64, out: i64) -> Self {
        Self {
            inp,
            out,
            kernel: 4,
            stride: 2,
            padding: 1,
            bias: false,
            init: WeightInit::TruncNormal,
        }
    }
}

/// 2-D convolution (optionally transposed) with a square kernel.
#[derive(Debug)]
pub struct Conv {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    stride: i64,
    padding: i64,
    transposed: bool,
    /// The weight packed for inference ([`crate::nn::kernels::PackedWeight`]).
    packed: crate::nn::kernels::PackedWeight,
}

impl Conv {
    /// Weight (out, in, k, k).
    pub fn new(p: &nn::Path, spec: ConvSpec) -> Self {
        Self::build(p, spec, false)
    }

    /// Transposed convolution; weight (in, out, k, k) as in PyTorch.
    pub fn transposed(p: &nn::Path, spec: ConvSpec) -> Self {
        Self::build(p, spec, true)
    }

    fn build(p: &nn::Path, spec: ConvSpec, transposed: bool) -> Self {
        let ConvSpec {
            inp,
            out,
            kernel: k,
            stride,
            padding,
            bias,
            init,
        } = spec;
        let dims = if transposed {
            [inp, out, k, k]
        } else {
            [out, inp, k, k]
        };
        let weight = init_weight(p, &dims, inp * k * k, out * k * k, init);
        let bias = bias.then(|| p.zeros("bias", &[out]));
        Self {
            weight,
            bias,
            stride,
            padding,
            transposed,
            packed: Default::default(),
        }
    }

    /// (N, C_in, H, W) → (N, C_out, H', W'). The input is taken in channels-last memory order
    /// (converted if it is not), the order oneDNN's CPU kernels run without reorders; the
    /// output comes in the same order — except for the decoders' last layer (4×4, stride 2,
    /// bias, ≤ 4 outputs) on a CPU, which runs as a fused kernel with a planar output
    /// ([`crate::nn::kernels::deconv_out`]). The encoder's first layer (4×4, stride 2, no bias, ≤ 4
    /// inputs that need a gradient) takes its input gradient from the same kernel
    /// ([`crate::nn::kernels::conv_in`]). The decoders' middle transposed convolutions to 8 or 16
    /// channels are another kernel ([`crate::nn::kernels::deconv_mid`]). Without autograd and on a few
    /// frames (acting, evaluation), the stride-2 convolutions run as
    /// [`crate::nn::kernels::PackedWeight::conv`].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        match (self.transposed, self.stride, self.padding, &self.bias) {
            (true, 2, 1, Some(b)) => {
                if let Some(y) = crate::nn::kernels::deconv_out(x, &self.weight, b) {
                    return y;
                }
            }
            (true, 2, 1, None) => {
                if let Some(y) = crate::nn::kernels::deconv_mid(x, &self.weight) {
                    return y;
                }
            }
            (false, 2, 1, None) => {
                if let Some(y) = crate::nn::kernels::conv_in(x, &self.weight) {
                    return y;
                }
                if let Some(y) = self.packed.conv(x, &self.weight) {
                    return y;
                }
            }
            _ => {}
        }
        self.forward_in_layout(&channels_last(x))
    }

    /// [`Conv::forward`] on `x` in whatever memory order it has (the kernel follows it).
    pub fn forward_in_layout(&self, x: &Tensor) -> Tensor {
        let s = [self.stride, self.stride];
        let pad = [self.padding, self.padding];
        if self.transposed {
            x.conv_transpose2d(&self.weight, self.bias.as_ref(), s, pad, [0, 0], 1, [1, 1])
        } else {
            x.conv2d(&self.weight, self.bias.as_ref(), s, pad, [1, 1], 1)
        }
    }
}

/// Total number of elements of the trainable variables whose name starts with `prefix`.
pub fn count_params(vs: &nn::VarStore, prefix: &str) -> i64 {
    vs.variables()
        .iter()
        .filter(|(n, t)| {
            t.requires_grad()
                && (prefix.is_empty() || *n == prefix || n.starts_with(&format!("{prefix}.")))
        })
        .map(|(_, t)| t.numel() as i64)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn trunc_normal_has_the_intended_std_and_bounds() {
        // fan_in = fan_out = 100 → fan_avg 100 → realised std 0.1, bound 2·0.1/0.8796 = 0.22737.
        let t = trunc_normal(&[200, 1000], 100, 100, &mut Rng::new(0), Device::Cpu);
        let std = t.std(true).double_value(&[]);
        assert!((std - 0.1).abs() < 0.002, "{std}");
        let max = t.abs().max().double_value(&[]);
        assert!(max <= 0.22737 + 1e-5 && max > 0.2, "{max}");
        assert!(t.mean(Kind::Float).double_value(&[]).abs() < 0.002);
    }

    #[test]
    fn uniform_init_limit_and_zero_scale() {
        // ℓ = sqrt(3·1/((30 + 10)/2)) = sqrt(0.15) = 0.387298.
        let t = uniform_scaled(&[10, 30], 30, 10, 1.0, &mut Rng::new(0), Device::Cpu);
        let max = t.abs().max().double_value(&[]);
        assert!(max <= 0.387298 + 1e-6 && max > 0.35, "{max}");
        let z = uniform_scaled(&[3, 3], 3, 3, 0.0, &mut Rng::new(0), Device::Cpu);
        assert_eq!(z.abs().sum(Kind::Float).double_value(&[]), 0.0);
    }

    #[test]
    fn channel_norm_normalises_each_pixel_over_channels() {
        let vs = nn::VarStore::new(Device::Cpu);
        let n = Norm::new(&vs.root(), 4);
        // One pixel with channels (1, 2, 3, 4): mean 2.5, var 1.25 → (x − 2.5)/sqrt(1.25 + 1e-3).
        let x = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0])
            .view([1, 4, 1, 1])
            .repeat([2, 1, 3, 5]);
        let y = n.forward_channels(&x);
        assert_eq!(y.size(), vec![2, 4, 3, 5]);
        let expect = (1.0 - 2.5) / (1.25f64 + 1e-3).sqrt();
        assert!((y.double_value(&[1, 0, 2, 4]) - expect).abs() < 1e-5);
    }

    /// The per-pixel norm in its original form: permute to NHWC, LayerNorm with the affine
    /// inside, permute back.
    fn channel_norm_reference(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
        let c = x.size()[1];
        x.permute([0, 2, 3, 1])
            .layer_norm([c], Some(w), Some(b), LN_EPS, true)
            .permute([0, 3, 1, 2])
    }

    #[test]
    fn channel_norm_equals_the_reference_with_gradients() {
        // Both code paths (affine outside LayerNorm for small C, inside for large C), inputs in
        // either memory order; outputs and the gradients of x, gain and bias must agree.
        for c in [3, 8, 16, 31, 32, 64] {
            for cl in [false, true] {
                let vs = nn::VarStore::new(Device::Cpu);
                let n = Norm::new(&vs.root(), c);
                tch::no_grad(|| {
                    n.weight
                        .shallow_clone()
                        .copy_(&Tensor::randn([c], (Kind::Float, Device::Cpu)));
                    n.bias
                        .shallow_clone()
                        .copy_(&Tensor::randn([c], (Kind::Float, Device::Cpu)));
                });
                let base = Tensor::randn([3, c, 5, 7], (Kind::Float, Device::Cpu)) * 2.0 + 0.5;
                let base = if cl { channels_last(&base) } else { base };
                let up = Tensor::randn([3, c, 5, 7], (Kind::Float, Device::Cpu));
                let run = |f: &dyn Fn(&Tensor) -> Tensor| {
                    let x = base.detach().set_requires_grad(true);
                    let y = f(&x);
                    let g = Tensor::run_backward(
                        &[(&y * &up).sum(Kind::Float)],
                        &[&x, &n.weight, &n.bias],
                        false,
                        false,
                    );
                    (y.detach().contiguous(), g)
                };
                let (ya, ga) = run(&|x| n.forward_channels(x));
                let (yb, gb) = run(&|x| channel_norm_reference(x, &n.weight, &n.bias));
                assert!(
                    ya.allclose(&yb, 1e-5, 1e-5, false),
                    "C = {c}, channels-last {cl}"
                );
                for (k, (a, b)) in ga.iter().zip(&gb).enumerate() {
                    assert!(
                        a.allclose(b, 1e-4, 1e-4, false),
                        "gradient {k}, C = {c}, channels-last {cl}"
                    );
                }
            }
        }
    }

    #[test]
    fn parameter_names_form_a_tree() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = Mlp::new(&(vs.root() / "wm" / "reward"), 6, 4, 2, 3, 0.0);
        let mut names: Vec<String> = vs.variables().into_keys().collect();
        names.sort();
        assert_eq!(
            names,
            vec![
                "wm.reward.layer0.norm.bias",
                "wm.reward.layer0.norm.weight",
                "wm.reward.layer0.weight",
                "wm.reward.layer1.norm.bias",
                "wm.reward.layer1.norm.weight",
                "wm.reward.layer1.weight",
                "wm.reward.out.bias",
                "wm.reward.out.weight"
            ]
        );
        // 6·4 + 8 + 4·4 + 8 + 4·3 + 3.
        assert_eq!(count_params(&vs, "wm.reward"), 24 + 8 + 16 + 8 + 12 + 3);
    }
}
