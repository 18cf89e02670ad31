//! The one-hot categorical draw of [`super::OneHotCategorical::sample_with`] on the CPU in one
//! pass: class k = #{j : cdf_j < u} (at most K − 1), one-hot as floats.
//!
//! ATen composes it from six ops (cumsum, compare, count, clamp, one-hot, to float), each with
//! its dispatch and a full-size intermediate; one loop is several times faster at the `tiny`
//! and `small` shapes (`docs/speed.md`). The same
//! numbers: ATen's CPU cumsum of floats adds in double and rounds each partial sum to float, and
//! that float is what is compared with u — so the class, and the one-hot, are the composition's
//! exactly (tested against it, with u on and beside the partial sums, NaNs and rows whose sum
//! falls short of u).

use tch::{Device, Kind, Tensor};

/// The one-hot draw (…, K) for probabilities `probs` (…, K) and uniforms `u` (…): the loop
/// below for float CPU tensors, the ATen composition for anything else.
pub(super) fn one_hot_draw(probs: &Tensor, u: &Tensor) -> Tensor {
    let on = crate::runtime::speed_paths::is_on(crate::runtime::SpeedPath::OneHotDraw);
    on.then(|| cpu_draw(probs, u))
        .flatten()
        .unwrap_or_else(|| composed(probs, u))
}

/// The ATen ops the loop replaces (other devices and dtypes still run them).
fn composed(probs: &Tensor, u: &Tensor) -> Tensor {
    let k = *probs.size().last().unwrap_or(&1);
    probs
        .cumsum(-1, Kind::Float)
        .lt_tensor(&u.unsqueeze(-1))
        .sum_dim_intlist(-1, false, Kind::Int64)
        .clamp_max(k - 1)
        .one_hot(k)
        .to_kind(Kind::Float)
}

/// The draw for float CPU tensors `probs` (…, K) and `u` of its leading shape; `None` for
/// anything else.
fn cpu_draw(probs: &Tensor, u: &Tensor) -> Option<Tensor> {
    let size = probs.size();
    let (&k, lead) = size.split_last()?;
    let on_cpu_float = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
    if !on_cpu_float(probs) || !on_cpu_float(u) || u.size() != lead || k <= 0 {
        return None;
    }
    let rows = Some(u.numel()).filter(|&r| r > 0)?;
    let k = k as usize;
    let (probs, u) = (probs.contiguous(), u.contiguous());
    let out = Tensor::zeros(size.as_slice(), (Kind::Float, Device::Cpu));
    // SAFETY: `probs` and `u` are contiguous float CPU tensors of rows·K and rows elements
    // (checked above; `data_ptr` includes the storage offset), only read here; `out` is a new
    // contiguous float tensor of rows·K elements that nothing else references yet.
    let (p, u_s, o) = unsafe {
        (
            std::slice::from_raw_parts(probs.data_ptr() as *const f32, rows * k),
            std::slice::from_raw_parts(u.data_ptr() as *const f32, rows),
            std::slice::from_raw_parts_mut(out.data_ptr() as *mut f32, rows * k),
        )
    };
    // Four rows at a time (each row's partial sums are one chain of dependent additions, and
    // four independent chains keep the adder busy), then the rest one by one.
    let whole = rows / 4 * 4;
    let (p4, p1) = p.split_at(whole * k);
    let (u4, u1) = u_s.split_at(whole);
    let (o4, o1) = o.split_at_mut(whole * k);
    draw_rows::<4>(p4, u4, o4, k);
    draw_rows::<1>(p1, u1, o1, k);
    Some(out)
}

/// Rows of `p` (K floats each) against their uniforms in `u`, `R` rows at a time, into the
/// zeroed one-hot rows of `o`; `u.len()` is a multiple of `R`.
fn draw_rows<const R: usize>(p: &[f32], u: &[f32], o: &mut [f32], k: usize) {
    for ((rows, us), dst) in p
        .chunks_exact(R * k)
        .zip(u.chunks_exact(R))
        .zip(o.chunks_exact_mut(R * k))
    {
        let (mut sum, mut below) = ([0f64; R], [0usize; R]);
        for j in 0..k {
            for r in 0..R {
                sum[r] += f64::from(rows[r * k + j]);
                // Counted over the whole row, as the composition's sum of comparisons is (a
                // NaN partial sum compares false and later ones stay NaN).
                below[r] += usize::from((sum[r] as f32) < us[r]);
            }
        }
        for r in 0..R {
            dst[r * k + below[r].min(k - 1)] = 1.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(probs: &Tensor, u: &Tensor, what: &str) {
        let fused = cpu_draw(probs, u).expect("applies");
        let reference = composed(probs, u);
        assert_eq!(fused.size(), reference.size(), "{what}");
        assert!(fused.equal(&reference), "{what}");
    }

    #[test]
    fn the_draw_is_the_composition_exactly() {
        let o = (Kind::Float, Device::Cpu);
        for (shape, k) in [
            (vec![7i64, 5], 9i64),
            (vec![8, 8], 8),
            (vec![512, 16], 16),
            (vec![3], 6),
        ] {
            let mut full = shape.clone();
            full.push(k);
            let probs = (Tensor::randn(full.as_slice(), o) * 2.0).softmax(-1, Kind::Float) * 0.99
                + 0.01 / k as f64;
            check(&probs, &Tensor::rand(shape.as_slice(), o), "random u");
            // u exactly on a partial sum (ATen's own cumsum) and one float step either side.
            let cdf = probs.cumsum(-1, Kind::Float);
            let pick = Tensor::randint(k, shape.as_slice(), (Kind::Int64, Device::Cpu));
            let on = cdf.gather(-1, &pick.unsqueeze(-1), false).squeeze_dim(-1);
            check(&probs, &on, "u on a partial sum");
            let up = on.nextafter(&Tensor::ones_like(&on).fill_(2.0));
            check(&probs, &up, "u just above a partial sum");
            let down = on.nextafter(&Tensor::zeros_like(&on).fill_(-1.0));
            check(&probs, &down, "u just below a partial sum");
            // Rows whose sum falls short of u (the clamp) and u beyond any sum.
            check(
                &(&probs * 0.5),
                &(Tensor::rand(shape.as_slice(), o) * 0.2 + 0.7),
                "short",
            );
            check(&probs, &Tensor::ones(shape.as_slice(), o), "u = 1");
        }
        // A NaN in a row: the comparisons from there on are false.
        let probs = Tensor::rand([4, 6], o);
        let _ = probs.get(1).narrow(0, 2, 1).fill_(f64::NAN);
        let _ = probs.get(3).narrow(0, 0, 1).fill_(f64::NAN);
        check(&probs, &(Tensor::ones([4], o) * 2.5), "NaN");
        // Non-contiguous inputs are read as their values.
        let probs = Tensor::rand([6, 5, 4], o).transpose(0, 1);
        let u = Tensor::rand([6, 5], o).transpose(0, 1) * 2.0;
        check(&probs, &u, "transposed");
    }

    #[test]
    fn other_inputs_are_left_to_the_composition() {
        let o = (Kind::Float, Device::Cpu);
        let probs = Tensor::rand([4, 6], o);
        assert!(cpu_draw(&probs.to_kind(Kind::Double), &Tensor::rand([4], o)).is_none());
        assert!(cpu_draw(&probs, &Tensor::rand([4], (Kind::Double, Device::Cpu))).is_none());
        assert!(cpu_draw(&probs, &Tensor::rand([5], o)).is_none(), "shapes");
        assert!(cpu_draw(&Tensor::rand([0, 6], o), &Tensor::rand([0], o)).is_none());
    }
}
