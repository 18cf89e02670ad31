//! The motion-aware video loss (eq. 8) fused (`csrc/video_loss*.cpp`): as ATen ops it turns
//! the u8 frames into targets (two passes), then difference, square, pixel weight, product and
//! sum over every frame, and most of those again backward. One pass forward, one backward.

#[cfg(mawm_kernels)]
use std::ffi::c_char;

use tch::{Device, Kind, Tensor};
#[cfg(mawm_kernels)]
use torch_sys::C_tensor;

#[cfg(mawm_kernels)]
use super::call_kernel;
use super::cpu_supported;

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_video_loss(
        pred: *const C_tensor,
        frames: *const C_tensor,
        mask: *const C_tensor,
        gate: *const C_tensor,
        omega: f64,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// Whether [`video_loss`] takes its inputs: on a CPU with AVX2 and FMA, `pred` float
/// (B, T, C, H, W), `frames` u8 of the same shape, `mask` float (B, T, H, W), `gate` float
/// (B, T), and no gradient needed but `pred`'s.
pub fn video_loss_applies(pred: &Tensor, frames: &Tensor, mask: &Tensor, gate: &Tensor) -> bool {
    let s = pred.size();
    let cpu = |t: &Tensor, k: Kind| t.device() == Device::Cpu && t.kind() == k;
    cpu_supported()
        && cpu(pred, Kind::Float)
        && cpu(frames, Kind::Uint8)
        && cpu(mask, Kind::Float)
        && cpu(gate, Kind::Float)
        && s.len() == 5
        && frames.size() == s
        && mask.size() == [s[0], s[1], s[3], s[4]]
        && gate.size() == s[..2]
        && !frames.requires_grad()
        && !mask.requires_grad()
        && !gate.requires_grad()
}

/// [`crate::world_model::losses::video_loss`] of `pred` against the u8 `frames` (targets frame / 255), per
/// frame (B, T); `None` where it does not apply (see `video_loss_applies`).
pub fn video_loss(
    pred: &Tensor,
    frames: &Tensor,
    mask: &Tensor,
    gate: &Tensor,
    omega: f64,
) -> Option<Tensor> {
    if !video_loss_applies(pred, frames, mask, gate) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: the four handles are live tch tensors for the whole call; the kernel only
        // reads them and hands over a new handle or an error message.
        unsafe {
            call_kernel("video_loss", |out| {
                let (p, f) = (pred.as_ptr(), frames.as_ptr());
                mawm_video_loss(p, f, mask.as_ptr(), gate.as_ptr(), omega, out)
            })
        }
    }
    #[cfg(not(mawm_kernels))]
    {
        let _ = omega;
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kernel's loss and gradient against the composition's on `pred0` (NaN where either
    /// has one must be NaN in both).
    fn compare(
        pred0: &Tensor,
        frames: &Tensor,
        mask: &Tensor,
        gate: &Tensor,
        omega: f64,
        what: &str,
    ) {
        let up = Tensor::randn(gate.size(), (Kind::Float, Device::Cpu));
        let run = |op: &dyn Fn(&Tensor) -> Tensor| {
            let pred = pred0.detach().set_requires_grad(true);
            let l = op(&pred);
            let g = Tensor::run_backward(&[(&l * &up).sum(Kind::Float)], &[&pred], false, false);
            (l.detach(), g[0].shallow_clone())
        };
        let (la, ga) = run(&|p| video_loss(p, frames, mask, gate, omega).expect("applies"));
        let target = frames.to_kind(Kind::Float) / 255.0;
        let (lb, gb) =
            run(&|p| crate::world_model::losses::video_loss(p, &target, mask, gate, omega));
        assert!(
            la.allclose(&lb, 1e-4, 1e-4, true),
            "loss, {what}: {la:?} vs {lb:?}"
        );
        assert!(ga.allclose(&gb, 1e-5, 1e-5, true), "gradient, {what}");
    }

    #[test]
    fn fused_video_loss_equals_the_composition_with_gradients() {
        if crate::fused::kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        for (b, t, c, h, w, omega) in [
            (2, 3, 3, 8, 8, 0.9),
            (1, 2, 1, 5, 7, 0.3),
            (3, 1, 3, 64, 64, 1.0),
        ] {
            let pred = Tensor::rand([b, t, c, h, w], opts);
            let frames = Tensor::randint(256, [b, t, c, h, w], (Kind::Uint8, Device::Cpu));
            let mask = Tensor::rand([b, t, h, w], opts)
                .gt(0.7)
                .to_kind(Kind::Float);
            let gate = Tensor::rand([b, t], opts).gt(0.3).to_kind(Kind::Float);
            compare(
                &pred,
                &frames,
                &mask,
                &gate,
                omega,
                &format!("({b}, {t}, {c}, {h}, {w}), ω {omega}"),
            );
        }
    }

    #[test]
    fn fused_video_loss_on_empty_and_full_masks_and_non_finite_predictions() {
        if crate::fused::kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        let (b, t, c, h, w) = (2, 3, 3, 9, 7);
        let frames = Tensor::randint(256, [b, t, c, h, w], (Kind::Uint8, Device::Cpu));
        let gate = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 1.0, 1.0, 0.0]).view([b, t]);
        let pred = Tensor::rand([b, t, c, h, w], opts);
        for omega in [0.0, 0.5, 1.0] {
            for (fill, name) in [(0.0, "0"), (1.0, "1")] {
                let mask = Tensor::full([b, t, h, w], fill, opts);
                compare(
                    &pred,
                    &frames,
                    &mask,
                    &gate,
                    omega,
                    &format!("mask all {name}, ω {omega}"),
                );
            }
        }
        let mask = Tensor::rand([b, t, h, w], opts)
            .gt(0.6)
            .to_kind(Kind::Float);
        for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            let p = pred.copy();
            let _ = p.get(0).get(2).get(1).get(4).get(3).fill_(bad);
            let _ = p.get(1).get(1).get(0).get(0).get(0).fill_(bad);
            compare(
                &p,
                &frames,
                &mask,
                &gate,
                0.5,
                &format!("{bad} in two frames"),
            );
        }
    }

    #[test]
    fn video_loss_refuses_what_it_does_not_compute() {
        let opts = (Kind::Float, Device::Cpu);
        let pred = Tensor::rand([2, 3, 3, 4, 4], opts);
        let frames = Tensor::zeros([2, 3, 3, 4, 4], (Kind::Uint8, Device::Cpu));
        let mask = Tensor::zeros([2, 3, 4, 4], opts);
        let gate = Tensor::ones([2, 3], opts);
        assert_eq!(
            video_loss_applies(&pred, &frames, &mask, &gate),
            cpu_supported()
        );
        let float_frames = frames.to_kind(Kind::Float);
        assert!(
            video_loss(&pred, &float_frames, &mask, &gate, 0.9).is_none(),
            "float frames"
        );
        assert!(video_loss(&pred, &frames, &mask.narrow(3, 0, 2), &gate, 0.9).is_none());
        let learnt_gate = gate.set_requires_grad(true);
        assert!(video_loss(&pred, &frames, &mask, &learnt_gate, 0.9).is_none());
    }
}
