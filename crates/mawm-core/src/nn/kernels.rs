//! The fused CPU kernels (crate `mawm-kernels`) where this build has them (the default
//! `cpu-kernels` feature); without it every kernel says it does not apply and its caller runs
//! the ATen composition, which computes the same function.

#[cfg(all(test, feature = "cpu-kernels"))]
pub(crate) use mawm_kernels::BUILT;
#[cfg(feature = "cpu-kernels")]
pub(crate) use mawm_kernels::{
    adamw, cbam_gate, channel_norm_silu, conv_in, conv_mid, deconv_mid, deconv_out, motion_loss,
    video_loss, PackedWeight,
};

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
    pub(crate) fn conv_mid(_x: &Tensor, _w: &Tensor) -> Option<Tensor> {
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

    /// AdamW's fused step, never applying.
    pub(crate) mod adamw {
        use tch::Tensor;

        /// The step's scalars.
        #[derive(Debug, Clone, Copy)]
        pub(crate) struct Factors {
            pub lerp_weight: f64,
            pub beta2: f64,
            pub bc2: f64,
            pub eps: f64,
            pub lr_bc1: f64,
        }

        /// Never applies.
        pub(crate) fn step(
            _m: &Tensor,
            _v: &Tensor,
            _g: &Tensor,
            _p: &[&Tensor],
            _s: &[f32],
            _d: &[f32],
            _f: Factors,
        ) -> bool {
            false
        }
    }
}
