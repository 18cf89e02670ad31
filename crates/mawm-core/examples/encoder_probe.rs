//! Reference point for the `dot` learning problem: how fast the tiny preset's encoder learns to
//! localise the dot when a linear head regresses its position directly (random-policy frames,
//! Adam lr 1e-3, batch 128). `cargo run --release -p mawm-core --example encoder_probe`
use mawm_core::config::OptimConfig;
use mawm_core::config::Preset;
use mawm_core::env::frame_tensor;
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::internals::AdamW;
use mawm_core::internals::Encoder;
use mawm_core::world_model::WorldModel;
use rand::{Rng as _, SeedableRng};
use tch::{nn, nn::Module, Device, Kind, Tensor};
fn main() {
    let cfg = Preset::Tiny.world_model();
    let vs = nn::VarStore::new(Device::Cpu);
    let enc = Encoder::new(&(vs.root() / "enc"), &cfg.encoder, 64, 3);
    let dim = enc
        .forward(&Tensor::zeros([1, 3, 64, 64], (Kind::Float, Device::Cpu)))
        .size()[1];
    let head = nn::linear(vs.root() / "head", dim, 2, Default::default());
    let mut opt = AdamW::new(
        &vs,
        OptimConfig {
            lr: 1e-3,
            ..OptimConfig::default()
        },
    );
    let mut env = DotEnv::new(DotKind::Dot, 0);
    let mut pick = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let (mut frames, mut pos) = (Vec::new(), Vec::new());
    for ep in 0..40u64 {
        env.reset(Some(ep)).unwrap();
        for _ in 0..64 {
            let s = env
                .step(&Action::Discrete(pick.random_range(0..5)))
                .unwrap();
            frames.push(frame_tensor(&s.frame).squeeze_dim(0));
            let (x, y) = env.position();
            pos.push(Tensor::from_slice(&[x / 61.0 - 0.5, y / 61.0 - 0.5]));
        }
    }
    let frames = Tensor::stack(&frames, 0);
    let pos = Tensor::stack(&pos, 0);
    let n = frames.size()[0];
    for step in 0..=600 {
        let idx = Tensor::from_slice(
            &(0..128)
                .map(|_| pick.random_range(0..n))
                .collect::<Vec<i64>>(),
        );
        let x = WorldModel::preprocess(&frames.index_select(0, &idx));
        let y = pos.index_select(0, &idx);
        let loss = (head.forward(&enc.forward(&x)) - y)
            .square()
            .mean(Kind::Float);
        opt.backward_step(&loss);
        if step % 50 == 0 {
            println!(
                "step {step}: position MSE {:.4} (predicting the mean: ~0.083)",
                loss.double_value(&[])
            );
        }
    }
}
