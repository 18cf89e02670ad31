//! World-model train-step benchmark: time per update and achieved GFLOP/s for a 16 × 64 batch.
//!
//! `cargo bench -p mawm-core --bench world_model` (all presets but `tiny`), or choose with
//! `MAWM_BENCH_PRESETS=small,paper MAWM_BENCH_STEPS=3 MAWM_BENCH_DEVICE=cuda`, and the batch with
//! `MAWM_BENCH_B`, `MAWM_BENCH_T`, the CPU threads with `MAWM_BENCH_THREADS`.

use std::time::Instant;

use mawm_core::config::Preset;
use mawm_core::env::space::ActionSpace;
use mawm_core::internals::with_init_seed;
use mawm_core::internals::AdamW;
use mawm_core::internals::Rng;
use mawm_core::runtime::DeviceSpec;
use mawm_core::world_model::Batch;
use mawm_core::world_model::WorldModel;
use tch::nn;

/// [`Batch::random`] on `device`.
fn batch(b: i64, t: i64, a: i64, device: tch::Device) -> Batch {
    Batch::random(b, t, a, 64, &mut Rng::new(1)).to_device(device)
}

fn main() {
    let presets = std::env::var("MAWM_BENCH_PRESETS").unwrap_or_else(|_| "small,paper".into());
    let steps: usize = std::env::var("MAWM_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let device: DeviceSpec = std::env::var("MAWM_BENCH_DEVICE")
        .unwrap_or_else(|_| "auto".into())
        .parse()
        .expect("MAWM_BENCH_DEVICE");
    let device = device.resolve().expect("device");
    let env_i64 = |k: &str, d: i64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (b, t, a) = (env_i64("MAWM_BENCH_B", 16), env_i64("MAWM_BENCH_T", 64), 6);
    if let Ok(n) = std::env::var("MAWM_BENCH_THREADS") {
        tch::set_num_threads(n.parse().expect("MAWM_BENCH_THREADS"));
    }
    println!(
        "world-model train step, batch {b} x {t}, A = {a}, device {device:?}, {} threads",
        tch::get_num_threads()
    );
    for name in presets.split(',').filter(|s| !s.is_empty()) {
        let preset: Preset = name.parse().expect("preset");
        let cfg = preset.world_model();
        let vs = nn::VarStore::new(device);
        let wm = with_init_seed(0, || {
            WorldModel::new(
                &(vs.root() / "wm"),
                &cfg,
                &ActionSpace::Discrete { n: a as usize },
            )
        })
        .unwrap();
        let params = wm.param_counts(&vs).total;
        let mut opt = AdamW::from_vars(wm.variables(&vs), cfg.optim);
        let mut rng = Rng::new(0);
        let data = batch(b, t, a, device);
        // One warm-up step (allocator, kernels), then the timed ones.
        wm.train_step(&data, &mut opt, &mut rng).unwrap();
        let mut times = Vec::new();
        for _ in 0..steps {
            let start = Instant::now();
            wm.train_step(&data, &mut opt, &mut rng).unwrap();
            if device.is_cuda() {
                tch::Cuda::synchronize(0);
            }
            times.push(start.elapsed().as_secs_f64());
        }
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        let min = times.iter().cloned().fold(f64::INFINITY, f64::min);
        let flops = 6.0 * wm.forward_macs_per_step() as f64 * (b * t) as f64;
        println!(
            "{name:>6}: {params:>11} params, {:.3} TFLOP/update, {mean:.3} s/update (min {min:.3}, {steps} steps), {:.1} GFLOP/s",
            flops / 1e12,
            flops / mean / 1e9
        );
    }
}
