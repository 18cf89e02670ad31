//! The CPU speed paths — each a faster way to compute the same function at some presets — and
//! a switch per path, so that a side-by-side measurement can decide whether the path earns its
//! complexity (`mawm bench paths`, `mawm bench update --without PATH`). Every path is on
//! unless switched off; switching one off changes only how fast an update runs (and, for some,
//! the last bits of float rounding), never what it computes.

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicU32, Ordering};

use crate::error::{MawmError, Result};

/// One speed path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SpeedPath {
    /// Fused kernel: the conv stages' channel LayerNorm + affine + SiLU.
    ChannelNorm,
    /// Fused kernel: CBAM's channel scaling and spatial gate on the input image.
    CbamGate,
    /// Fused kernel: the decoders' last transposed convolution.
    DeconvOut,
    /// Fused kernel: the encoder's first convolution's input gradient.
    ConvIn,
    /// Fused kernel: the decoders' middle transposed convolutions.
    DeconvMid,
    /// Fused kernel: the encoder's stride-2 convolutions when acting (packed weights).
    ConvS2,
    /// Fused kernel: the motion-aware video loss (eq. 8).
    VideoLoss,
    /// Fused kernel: the motion predictor's focal loss (eqs. 4, 6).
    FocalLoss,
    /// AdamW's step in place on the CPU (fewer passes than the guarded step).
    AdamwInPlace,
    /// libtorch's inference mode (instead of `no_grad`) when acting and in REINFORCE's
    /// imagination.
    InferenceMode,
    /// The world model's two predictors on two cores.
    PredictorSplit,
    /// The acting step's large linear layers split over two cores.
    SplitLinear,
    /// REINFORCE trained through the forward that drew the actions.
    ReinforceReuse,
    /// The one-hot categorical draw in one loop.
    OneHotDraw,
}

impl SpeedPath {
    /// Every path, in the order of the measurement table.
    pub const ALL: [SpeedPath; 14] = [
        SpeedPath::ChannelNorm,
        SpeedPath::CbamGate,
        SpeedPath::DeconvOut,
        SpeedPath::ConvIn,
        SpeedPath::DeconvMid,
        SpeedPath::ConvS2,
        SpeedPath::VideoLoss,
        SpeedPath::FocalLoss,
        SpeedPath::AdamwInPlace,
        SpeedPath::InferenceMode,
        SpeedPath::PredictorSplit,
        SpeedPath::SplitLinear,
        SpeedPath::ReinforceReuse,
        SpeedPath::OneHotDraw,
    ];

    /// The path's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SpeedPath::ChannelNorm => "channel-norm",
            SpeedPath::CbamGate => "cbam-gate",
            SpeedPath::DeconvOut => "deconv-out",
            SpeedPath::ConvIn => "conv-in",
            SpeedPath::DeconvMid => "deconv-mid",
            SpeedPath::ConvS2 => "conv-s2",
            SpeedPath::VideoLoss => "video-loss",
            SpeedPath::FocalLoss => "focal-loss",
            SpeedPath::AdamwInPlace => "adamw-in-place",
            SpeedPath::InferenceMode => "inference-mode",
            SpeedPath::PredictorSplit => "predictor-split",
            SpeedPath::SplitLinear => "split-linear",
            SpeedPath::ReinforceReuse => "reinforce-reuse",
            SpeedPath::OneHotDraw => "one-hot-draw",
        }
    }

    fn bit(self) -> u32 {
        1 << (self as u32)
    }
}

impl fmt::Display for SpeedPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SpeedPath {
    type Err = MawmError;
    fn from_str(s: &str) -> Result<Self> {
        SpeedPath::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = SpeedPath::ALL.iter().map(|p| p.name()).collect();
                MawmError::Config(format!(
                    "unknown speed path `{s}`; the paths are {}",
                    names.join(", ")
                ))
            })
    }
}

/// The paths switched off (a bit per path).
static OFF: AtomicU32 = AtomicU32::new(0);

/// Whether `path` is on (every path is, unless [`switch_off`] said otherwise).
pub fn is_on(path: SpeedPath) -> bool {
    OFF.load(Ordering::Relaxed) & path.bit() == 0
}

/// Switches `paths` off for the rest of the process, and every other path on.
pub fn switch_off(paths: &[SpeedPath]) {
    let bits = paths.iter().fold(0, |acc, p| acc | p.bit());
    OFF.store(bits, Ordering::Relaxed);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_a_bad_name_lists_the_paths() {
        for p in SpeedPath::ALL {
            assert_eq!(p.name().parse::<SpeedPath>().expect("a known name"), p);
        }
        let e = "deconv"
            .parse::<SpeedPath>()
            .expect_err("not a path")
            .to_string();
        assert!(
            e.contains("deconv-out") && e.contains("one-hot-draw"),
            "{e}"
        );
    }
}
