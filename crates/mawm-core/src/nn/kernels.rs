//! The fused CPU kernels (crate `mawm-kernels`) where this build has them (the default
//! `cpu-kernels` feature); without it every kernel says it does not apply and its caller runs
//! the ATen composition, which computes the same function.

#[cfg(all(test, feature = "cpu-kernels"))]
pub(crate) use mawm_kernels::BUILT;
#[cfg(feature = "cpu-kernels")]
pub(crate) use present::*;

/// Each kernel behind its speed-path switch ([`crate::runtime::speed_paths`]).
#[cfg(feature = "cpu-kernels")]
mod present {
    use tch::Tensor;

    use crate::runtime::speed_paths::{is_on, SpeedPath};

    /// The encoder's stride-2 convolutions' packed weight.
    #[derive(Debug, Default)]
    pub(crate) struct PackedWeight(mawm_kernels::PackedWeight);

    impl PackedWeight {
        /// The packed convolution, where it applies and its path is on.
        pub(crate) fn conv(&self, x: &Tensor, w: &Tensor) -> Option<Tensor> {
            is_on(SpeedPath::ConvS2)
                .then(|| self.0.conv(x, w))
                .flatten()
        }
    }

    /// [`mawm_kernels::cbam_gate`], where its path is on.
    pub(crate) fn cbam_gate(f: &Tensor, g: &Tensor, w: &Tensor) -> Option<Tensor> {
        is_on(SpeedPath::CbamGate)
            .then(|| mawm_kernels::cbam_gate(f, g, w))
            .flatten()
    }
    /// [`mawm_kernels::channel_norm_silu`], where its path is on.
    pub(crate) fn channel_norm_silu(
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        eps: f64,
    ) -> Option<Tensor> {
        is_on(SpeedPath::ChannelNorm)
            .then(|| mawm_kernels::channel_norm_silu(x, w, b, eps))
            .flatten()
    }
    /// [`mawm_kernels::conv_in`], where its path is on.
    pub(crate) fn conv_in(x: &Tensor, w: &Tensor) -> Option<Tensor> {
        is_on(SpeedPath::ConvIn)
            .then(|| mawm_kernels::conv_in(x, w))
            .flatten()
    }
    /// [`mawm_kernels::deconv_mid`], where its path is on.
    pub(crate) fn deconv_mid(x: &Tensor, w: &Tensor) -> Option<Tensor> {
        is_on(SpeedPath::DeconvMid)
            .then(|| mawm_kernels::deconv_mid(x, w))
            .flatten()
    }
    /// [`mawm_kernels::deconv_out`], where its path is on.
    pub(crate) fn deconv_out(x: &Tensor, w: &Tensor, b: &Tensor) -> Option<Tensor> {
        is_on(SpeedPath::DeconvOut)
            .then(|| mawm_kernels::deconv_out(x, w, b))
            .flatten()
    }
    /// [`mawm_kernels::motion_loss`], where its path is on.
    pub(crate) fn motion_loss(
        l: &Tensor,
        m: &Tensor,
        g: &Tensor,
        a: f64,
        gamma: f64,
    ) -> Option<Tensor> {
        is_on(SpeedPath::FocalLoss)
            .then(|| mawm_kernels::motion_loss(l, m, g, a, gamma))
            .flatten()
    }
    /// [`mawm_kernels::video_loss`], where its path is on.
    pub(crate) fn video_loss(
        p: &Tensor,
        f: &Tensor,
        m: &Tensor,
        g: &Tensor,
        w: f64,
    ) -> Option<Tensor> {
        is_on(SpeedPath::VideoLoss)
            .then(|| mawm_kernels::video_loss(p, f, m, g, w))
            .flatten()
    }
}

#[cfg(not(feature = "cpu-kernels"))]
pub(crate) use absent::*;

/// The kernels' signatures, none of them applying.
#[cfg(not(feature = "cpu-kernels"))]
#[allow(dead_code)]
mod absent {
    use tch::Tensor;

    /// This build compiled no kernels.
    pub(crate) const BUILT: bool = false;

    /// A convolution's weight for a kernel this build does not have.
    #[derive(Debug, Default)]
    pub(crate) struct PackedWeight;

    impl PackedWeight {
        /// Never applies.
        pub(crate) fn conv(&self, _x: &Tensor, _w: &Tensor) -> Option<Tensor> {
            None
        }
    }

    /// Never applies.
    pub(crate) fn cbam_gate(_f: &Tensor, _g: &Tensor, _w: &Tensor) -> Option<Tensor> {
        None
    }
    /// Never applies.
    pub(crate) fn channel_norm_silu(
        _x: &Tensor,
        _w: &Tensor,
        _b: &Tensor,
        _eps: f64,
    ) -> Option<Tensor> {
        None
    }
    /// Never applies.
    pub(crate) fn conv_in(_x: &Tensor, _w: &Tensor) -> Option<Tensor> {
        None
    }
    /// Never applies.
    pub(crate) fn deconv_mid(_x: &Tensor, _w: &Tensor) -> Option<Tensor> {
        None
    }
    /// Never applies.
    pub(crate) fn deconv_out(_x: &Tensor, _w: &Tensor, _b: &Tensor) -> Option<Tensor> {
        None
    }
    /// Never applies.
    pub(crate) fn motion_loss(
        _l: &Tensor,
        _m: &Tensor,
        _g: &Tensor,
        _a: f64,
        _gamma: f64,
    ) -> Option<Tensor> {
        None
    }
    /// Never applies.
    pub(crate) fn video_loss(
        _p: &Tensor,
        _f: &Tensor,
        _m: &Tensor,
        _g: &Tensor,
        _w: f64,
    ) -> Option<Tensor> {
        None
    }
}
