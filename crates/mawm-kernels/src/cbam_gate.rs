//! CBAM's channel scaling and spatial gate (eq. 10) on the encoder's input image, fused
//! (`csrc/cbam_gate*.cpp`): as ATen ops, two channel poolings, a 2 → 1 k×k convolution, a
//! sigmoid and two products over full-resolution maps forward, and a dozen more passes
//! backward, cost about a fifth of a `tiny` world-model step. The image needs no gradient, so
//! the backward computes only those of the channel gate and the spatial kernel.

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
    fn mawm_cbam_gate(
        f: *const C_tensor,
        g: *const C_tensor,
        w: *const C_tensor,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// Whether [`cbam_gate`] takes its inputs: float CPU tensors on a CPU with AVX2 and FMA, `f`
/// (N, C, H, W) needing no gradient, `g` (N, C) and `w` (1, 2, k, k) with k odd.
pub fn cbam_gate_applies(f: &Tensor, g: &Tensor, w: &Tensor) -> bool {
    let (fs, gs, ws) = (f.size(), g.size(), w.size());
    let cpu_float = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
    cpu_supported()
        && cpu_float(f)
        && cpu_float(g)
        && cpu_float(w)
        && !f.requires_grad()
        && fs.len() == 4
        && fs[0] > 0
        && fs[1] > 0
        && gs == [fs[0], fs[1]]
        && ws.len() == 4
        && ws[..2] == [1, 2]
        && ws[2] == ws[3]
        && ws[3] % 2 == 1
}

/// Eq. 10 after eq. 9's scaling: (f·g)·σ(Conv_k([mean_c f·g ; max_c f·g])), for an `f` that
/// needs no gradient (see `cbam_gate_applies`); `None` where it does not apply. `g` (N, C) is
/// the channel gate, `w` the spatial kernel (1, 2, k, k). Output channels-last; gradients flow
/// to `g` and `w`.
pub fn cbam_gate(f: &Tensor, g: &Tensor, w: &Tensor) -> Option<Tensor> {
    if !cbam_gate_applies(f, g, w) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: the three handles are live tch tensors for the whole call; the kernel only
        // reads them and hands over a new handle or an error message.
        unsafe {
            call_kernel("cbam_gate", |out| {
                mawm_cbam_gate(f.as_ptr(), g.as_ptr(), w.as_ptr(), out)
            })
        }
    }
    #[cfg(not(mawm_kernels))]
    {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::channels_last;
    use crate::reference::{assert_equal, Floats};

    /// The composition [`cbam_gate`] replaces (`Cbam::spatial_attention` of f·g).
    fn gate_composed(f: &Tensor, g: &Tensor, w: &Tensor) -> Tensor {
        let fc = f * g.unsqueeze(-1).unsqueeze(-1);
        let avg = fc.mean_dim([1i64].as_slice(), true, Kind::Float);
        let max = fc.amax([1i64].as_slice(), true);
        let k = w.size()[3];
        let pooled = Tensor::cat(&[avg, max], 1);
        let s = pooled
            .conv2d::<&Tensor>(w, None, [1, 1], [(k - 1) / 2, (k - 1) / 2], [1, 1], 1)
            .sigmoid();
        fc * s
    }

    /// Images on the u8 grid (as the encoder sees them), with whole rows equal across the
    /// channels and a channel gate equal in channels 0 and 1 of image 0, so that the channel
    /// maximum has ties (whose gradient ATen splits evenly).
    fn gate_inputs(n: i64, c: i64, h: i64, w: i64, k: i64) -> (Tensor, Tensor, Tensor) {
        let opts = (Kind::Float, Device::Cpu);
        let f = Tensor::randint(256, [n, c, h, w], opts) / 255.0 - 0.5;
        let row = f.narrow(1, 0, 1).narrow(2, 0, 1).copy();
        f.narrow(2, 0, 1).copy_(&row.expand([n, c, 1, w], false));
        let g = Tensor::randn([n, c], opts).sigmoid();
        if c > 1 {
            let first = g.get(0).get(0).copy();
            g.get(0).get(1).copy_(&first);
        }
        let wt = Tensor::randn([1, 2, k, k], opts) * 0.7;
        (f, g, wt)
    }

    #[test]
    fn fused_cbam_gate_equals_the_composition_with_gradients() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        let cases = [
            (3, 3, 16, 16, 3),
            (2, 3, 64, 64, 3),
            (2, 1, 5, 7, 1),
            (4, 8, 6, 9, 5),
            (1, 3, 64, 64, 7),
        ];
        for (n, c, h, w, k) in cases {
            let (f, g0, w0) = gate_inputs(n, c, h, w, k);
            let up = Tensor::randn([n, c, h, w], (Kind::Float, Device::Cpu));
            // The kernel takes any upstream layout; give it channels-last half the time.
            let up = if n % 2 == 0 { channels_last(&up) } else { up };
            let run = |op: &dyn Fn(&Tensor, &Tensor, &Tensor) -> Tensor| {
                let (g, wt) = (
                    g0.detach().set_requires_grad(true),
                    w0.detach().set_requires_grad(true),
                );
                let y = op(&f, &g, &wt);
                let grads =
                    Tensor::run_backward(&[(&y * &up).sum(Kind::Float)], &[&g, &wt], false, false);
                (y.detach().contiguous(), grads)
            };
            let (ya, ga) = run(&|f, g, w| cbam_gate(f, g, w).expect("kernel applies"));
            let (yb, gb) = run(&gate_composed);
            let what = format!("N {n}, C {c}, {h}×{w}, k {k}");
            assert!(ya.allclose(&yb, 1e-5, 1e-5, false), "value, {what}");
            for (name, a, b) in [("g", &ga[0], &gb[0]), ("w", &ga[1], &gb[1])] {
                let err = (a - b).abs().max().double_value(&[]);
                let scale = b.abs().max().double_value(&[]);
                assert!(
                    err <= 1e-4 * (1.0 + scale),
                    "gradient of {name}, {what}: off by {err} (scale {scale})"
                );
            }
        }
    }

    /// `csrc/cephes_exp.h`'s logistic function with the contractions the compiler made of
    /// it (for |z| ≤ 87.3, where no clamp applies).
    fn sigmoid_reference(z: f32) -> f32 {
        let x = -z;
        let n = x.mul_add(std::f32::consts::LOG2_E, 0.5).floor();
        let r = (-n).mul_add(0.693_359_4, x);
        let r = n.mul_add(2.121_944_4e-4, r);
        let mut p = 1.987_569_1e-4_f32;
        for k in [
            1.398_199_9e-3_f32,
            8.333_452e-3,
            4.166_579_6e-2,
            1.666_666_5e-1,
            5e-1,
        ] {
            p = p.mul_add(r, k);
        }
        let p = p.mul_add(r * r, r) + 1.0;
        let scale = f32::from_bits(((n as i32 + 127) << 23) as u32);
        1.0 / p.mul_add(scale, 1.0)
    }

    /// The forward's float operations written out in their order: the channel sum (in channel
    /// order) times 1/C and the maximum, the k×k correlation as one fused multiply-add per
    /// (plane, kernel row, kernel column) in that order, the logistic function, (f·g)·s.
    fn forward_reference(f: &Tensor, g: &Tensor, w: &Tensor) -> Tensor {
        let (fs, k) = (f.size(), w.size()[3]);
        let (n, c, h, wd) = (fs[0], fs[1], fs[2], fs[3]);
        let (ff, wf) = (Floats::of(f), Floats::of(w));
        let gv: Vec<f32> = Vec::try_from(g.contiguous().flatten(0, -1)).expect("floats");
        let r = (k - 1) / 2;
        let inv_c = 1.0 / c as f32;
        let mut y = vec![0f32; (n * c * h * wd) as usize];
        for n_ in 0..n {
            let fc = |ch: i64, i: i64, j: i64| ff.at(n_, ch, i, j) * gv[(n_ * c + ch) as usize];
            // The pooled planes, zero outside the map.
            let pooled = |plane: i64, i: i64, j: i64| -> f32 {
                if i < 0 || j < 0 || i >= h || j >= wd {
                    return 0.0;
                }
                let (mut sum, mut max) = (0f32, f32::NEG_INFINITY);
                for ch in 0..c {
                    sum += fc(ch, i, j);
                    max = max.max(fc(ch, i, j));
                }
                if plane == 0 {
                    sum * inv_c
                } else {
                    max
                }
            };
            for i in 0..h {
                for j in 0..wd {
                    let mut z = 0f32;
                    for plane in 0..2 {
                        for dy in 0..k {
                            for dx in 0..k {
                                let v = pooled(plane, i + dy - r, j + dx - r);
                                z = wf.at(0, plane, dy, dx).mul_add(v, z);
                            }
                        }
                    }
                    let s = sigmoid_reference(z);
                    for ch in 0..c {
                        y[(((n_ * c + ch) * h + i) * wd + j) as usize] = fc(ch, i, j) * s;
                    }
                }
            }
        }
        Tensor::from_slice(&y).view([n, c, h, wd])
    }

    #[test]
    fn the_forward_is_its_float_operations_in_their_order() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        // The encoder's input gate (3 channels at 64 × 64, k 7), widths with vector
        // remainders, other channel counts and kernel sizes.
        for (n, c, h, w, k) in [
            (2, 3, 64, 64, 7),
            (2, 3, 16, 21, 3),
            (1, 5, 6, 9, 5),
            (2, 1, 5, 7, 1),
        ] {
            let (f, g, wt) = gate_inputs(n, c, h, w, k);
            let got = cbam_gate(&f, &g, &wt).expect("kernel applies").contiguous();
            let want = forward_reference(&f, &g, &wt);
            assert_equal(&got, &want, &format!("N {n}, C {c}, {h}×{w}, k {k}"));
        }
    }

    #[test]
    fn cbam_gate_refuses_what_it_does_not_compute() {
        let (f, g, w) = gate_inputs(2, 3, 4, 4, 3);
        assert_eq!(cbam_gate_applies(&f, &g, &w), cpu_supported());
        // f needing a gradient (the encoder's last map): the kernel has no df.
        assert!(cbam_gate(&f.set_requires_grad(true), &g, &w).is_none());
        assert!(
            cbam_gate(&f, &g, &w.narrow(2, 0, 2).narrow(3, 0, 2)).is_none(),
            "even kernel"
        );
        assert!(
            cbam_gate(&f, &g.narrow(1, 0, 2), &w).is_none(),
            "gate per channel"
        );
        assert!(cbam_gate(&f.to_kind(Kind::Double), &g, &w).is_none());
    }
}
