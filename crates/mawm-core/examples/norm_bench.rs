//! Times the per-pixel channel LayerNorm + SiLU stage, forward and backward, fused
//! (`mawm_kernels`) against the ATen composition, at the conv-stage shapes of each preset.
//! `cargo run --release -p mawm-core --example norm_bench [threads]`
#[path = "common/timing.rs"]
mod timing;

use mawm_core::internals::channels_last;
use mawm_core::internals::Norm;
use tch::{nn, Device, Kind, Tensor};

fn main() {
    mawm_core::runtime::tune_allocator();
    if let Some(n) = std::env::args().nth(1).and_then(|s| s.parse().ok()) {
        tch::set_num_threads(n);
    }
    println!(
        "fused kernel available: {}; {} threads; medians of {}",
        mawm_kernels::cpu_supported(),
        tch::get_num_threads(),
        timing::TIMED
    );
    println!(
        "{:>6} {:>5} {:>4} {:>12} {:>12} {:>7}",
        "N", "C", "HW", "fused ms", "aten ms", "ratio"
    );
    // (preset, images per update (B·T), depth): stages C = depth·2^k at 32, 16, 8, 4 px.
    for (name, n, depth) in [("tiny", 128, 8), ("small", 512, 16), ("paper", 1024, 32)] {
        println!("{name}:");
        for k in 0..4 {
            let (c, hw) = (depth << k, 32 >> k);
            let vs = nn::VarStore::new(Device::Cpu);
            let norm = Norm::new(&vs.root(), c);
            let x = channels_last(&Tensor::randn([n, c, hw, hw], (Kind::Float, Device::Cpu)))
                .set_requires_grad(true);
            let g = channels_last(&Tensor::randn([n, c, hw, hw], (Kind::Float, Device::Cpu)));
            let fused = timing::median_ms(&mut || {
                let y = norm.forward_channels_silu(&x);
                let _ = Tensor::run_backward(&[&(&y * &g).sum(Kind::Float)], &[&x], false, false);
            });
            let aten = timing::median_ms(&mut || {
                let y = norm.forward_channels(&x).silu();
                let _ = Tensor::run_backward(&[&(&y * &g).sum(Kind::Float)], &[&x], false, false);
            });
            println!(
                "{n:>6} {c:>5} {hw:>4} {fused:>12.2} {aten:>12.2} {:>7.2}",
                aten / fused
            );
        }
    }
}
