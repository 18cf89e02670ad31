//! The examples' timer (shared by `norm_bench`, `cbam_bench`, `deconv_bench` and `wm_stages`,
//! each of which includes this file as a module).

use std::time::Instant;

/// Timed calls per median (what the examples' headers print).
pub const TIMED: usize = 11;

/// Median wall time of `f` in milliseconds: three warm-up calls, then [`TIMED`] timed ones.
pub fn median_ms(f: &mut dyn FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut v: Vec<f64> = (0..TIMED)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
