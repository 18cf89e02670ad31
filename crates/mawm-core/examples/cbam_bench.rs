//! Times CBAM's spatial gate on the encoder's input images (channel scaling, eq. 10's pooling,
//! 2 → 1 convolution and sigmoid), forward and backward to the gate and the kernel, fused
//! (`mawm_kernels::cbam_gate`) against the ATen composition, for the B·T images of one
//! update of each preset (3 × 64 × 64, k = 3).
//! `cargo run --release -p mawm-core --example cbam_bench [threads]`
#[path = "common/timing.rs"]
mod timing;

use mawm_core::internals::channels_last;
use mawm_kernels::cbam_gate;
use tch::{Device, Kind, Tensor};

/// `Cbam::spatial_attention` of f·g, as ATen ops.
fn composed(f: &Tensor, g: &Tensor, w: &Tensor) -> Tensor {
    let fc = f * g.unsqueeze(-1).unsqueeze(-1);
    let avg = fc.mean_dim([1i64].as_slice(), true, Kind::Float);
    let max = fc.amax([1i64].as_slice(), true);
    let pooled = channels_last(&Tensor::cat(&[avg, max], 1));
    let s = pooled
        .conv2d::<&Tensor>(w, None, [1, 1], [1, 1], [1, 1], 1)
        .sigmoid();
    fc * s
}

fn main() {
    mawm_core::runtime::tune_allocator();
    if let Some(n) = std::env::args().nth(1).and_then(|s| s.parse().ok()) {
        tch::set_num_threads(n);
    }
    println!(
        "fused kernels available: {}; {} threads; medians of {}",
        mawm_kernels::cpu_supported(),
        tch::get_num_threads(),
        timing::TIMED
    );
    println!(
        "{:>6} {:>10} {:>10} {:>12} {:>12} {:>7}",
        "N", "fused fwd", "aten fwd", "fused f+b", "aten f+b", "ratio"
    );
    let opts = (Kind::Float, Device::Cpu);
    for (name, n) in [
        ("tiny", 128),
        ("small", 512),
        ("paper", 1024),
        ("acting", 1),
    ] {
        let f = Tensor::randint(256, [n, 3, 64, 64], opts) / 255.0 - 0.5;
        let g = Tensor::rand([n, 3], opts).set_requires_grad(true);
        let w = (Tensor::randn([1, 2, 3, 3], opts) * 0.3).set_requires_grad(true);
        // The upstream gradient in the layout conv1's backward delivers it.
        let up = channels_last(&Tensor::randn([n, 3, 64, 64], opts));
        let fused = |f: &Tensor, g: &Tensor, w: &Tensor| cbam_gate(f, g, w).expect("kernel");
        let run = |op: &dyn Fn(&Tensor, &Tensor, &Tensor) -> Tensor| {
            let fwd = timing::median_ms(&mut || {
                let _ = tch::no_grad(|| op(&f, &g, &w));
            });
            let both = timing::median_ms(&mut || {
                let y = op(&f, &g, &w);
                let _ =
                    Tensor::run_backward(&[(&y * &up).sum(Kind::Float)], &[&g, &w], false, false);
            });
            (fwd, both)
        };
        let (ff, fb) = run(&fused);
        let (af, ab) = run(&composed);
        println!(
            "{n:>6} {ff:>10.2} {af:>10.2} {fb:>12.2} {ab:>12.2} {:>7.2}   {name}",
            ab / fb
        );
    }
}
