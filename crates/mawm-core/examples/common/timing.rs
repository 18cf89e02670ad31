//! The kernel benches' timer (shared by `norm_bench`, `cbam_bench` and `deconv_bench`, each of
//! which includes this file as a module).

use std::time::Instant;

/// Median wall time of `f` in milliseconds: three warm-up calls, then eleven timed ones.
pub fn median_ms(f: &mut dyn FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut v: Vec<f64> = (0..11)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
