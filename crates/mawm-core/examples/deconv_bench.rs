//! Times the decoders' last layer (4×4 stride-2 transposed convolution with bias to 3 or 1
//! channels), forward and backward, fused (`mawm_kernels::deconv_out`) against ATen's
//! `conv_transpose2d` (oneDNN), for the B·T images of a `tiny` and a `small` update.
//! `cargo run --release -p mawm-core --example deconv_bench [threads]`
#[path = "common/timing.rs"]
mod timing;

use mawm_core::internals::channels_last;
use mawm_kernels::deconv_out;
use tch::{Device, Kind, Tensor};

fn main() {
    mawm_core::runtime::tune_allocator();
    if let Some(n) = std::env::args().nth(1).and_then(|s| s.parse().ok()) {
        tch::set_num_threads(n);
    }
    println!(
        "{} threads; medians of {}, ms",
        tch::get_num_threads(),
        timing::TIMED
    );
    println!(
        "{:>6} {:>9} {:>10} {:>10} {:>12} {:>12} {:>7}",
        "N", "channels", "fused fwd", "aten fwd", "fused f+b", "aten f+b", "ratio"
    );
    let opts = (Kind::Float, Device::Cpu);
    for (n, cin) in [(128, 8), (512, 16)] {
        for cout in [3, 1] {
            let x = channels_last(&Tensor::randn([n, cin, 32, 32], opts)).set_requires_grad(true);
            let w = (Tensor::randn([cin, cout, 4, 4], opts) * 0.3).set_requires_grad(true);
            let b = Tensor::randn([cout], opts).set_requires_grad(true);
            let up = Tensor::randn([n, cout, 64, 64], opts);
            let fused = || deconv_out(&x, &w, &b).expect("kernel");
            let aten = || x.conv_transpose2d(&w, Some(&b), [2, 2], [1, 1], [0, 0], 1, [1, 1]);
            let run = |op: &dyn Fn() -> Tensor| {
                let fwd = timing::median_ms(&mut || {
                    let _ = tch::no_grad(op);
                });
                let both = timing::median_ms(&mut || {
                    let y = op();
                    let _ = Tensor::run_backward(
                        &[(&y * &up).sum(Kind::Float)],
                        &[&x, &w, &b],
                        false,
                        false,
                    );
                });
                (fwd, both)
            };
            let (ff, fb) = run(&fused);
            let (af, ab) = run(&aten);
            println!(
                "{n:>6} {:>9} {ff:>10.2} {af:>10.2} {fb:>12.2} {ab:>12.2} {:>7.2}",
                format!("{cin}→{cout}"),
                ab / fb
            );
        }
    }
}
