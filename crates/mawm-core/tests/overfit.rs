//! The `tiny` world model memorises one fixed batch: video, motion and reward losses fall
//! substantially within a few hundred updates on a CPU.

use mawm_core::config::Preset;
use mawm_core::env::space::ActionSpace;
use mawm_core::internals::with_init_seed;
use mawm_core::internals::AdamW;
use mawm_core::internals::Rng;
use mawm_core::world_model::Batch;
use mawm_core::world_model::WorldModel;
use tch::{nn, Device, Kind, Tensor};

/// B sequences of T frames: a 3×3 white square moving one pixel per step (direction by
/// action) over a dark checkerboard; the mask marks the square, the reward is its x position.
fn moving_square_batch(b: i64, t: i64) -> Batch {
    let (mut frames, mut masks, mut actions, mut rewards) = (vec![], vec![], vec![], vec![]);
    for i in 0..b {
        let (mut x, mut y) = (10 + 7 * i, 20 + 3 * i);
        for s in 0..t {
            let act = (i + s / 4) % 2; // 0: right, 1: down
            if s > 0 {
                if act == 0 {
                    x = (x + 1) % 60
                } else {
                    y = (y + 1) % 60
                }
            }
            let mut f = vec![0u8; 3 * 64 * 64];
            let mut m = vec![0u8; 64 * 64];
            for r in 0..64 {
                for c in 0..64 {
                    let bg = if (r / 8 + c / 8) % 2 == 0 { 40 } else { 70 };
                    let on = r >= y && r < y + 3 && c >= x && c < x + 3;
                    for ch in 0..3 {
                        f[(ch * 64 * 64 + r * 64 + c) as usize] = if on { 250 } else { bg };
                    }
                    if on && s > 0 {
                        m[(r * 64 + c) as usize] = 1;
                    }
                }
            }
            frames.extend(f);
            masks.extend(m);
            let mut a = vec![0f32; 2];
            if s > 0 {
                a[act as usize] = 1.0;
            }
            actions.extend(a);
            rewards.push(x as f32 / 10.0);
        }
    }
    let mut is_first = vec![0f32; (b * t) as usize];
    for i in 0..b {
        is_first[(i * t) as usize] = 1.0;
    }
    Batch {
        frames: Tensor::from_slice(&frames).view([b, t, 3, 64, 64]),
        masks: Tensor::from_slice(&masks).view([b, t, 64, 64]),
        actions: Tensor::from_slice(&actions).view([b, t, 2]),
        rewards: Tensor::from_slice(&rewards).view([b, t]),
        is_first: Tensor::from_slice(&is_first).view([b, t]),
        is_terminal: Tensor::zeros([b, t], (Kind::Float, Device::Cpu)),
    }
}

#[test]
fn tiny_world_model_overfits_one_batch() {
    // libtorch threads: MAWM_THREADS (one under `make test`, beside the dot test), else one per core.
    mawm_core::runtime::tune_process(Device::Cpu);
    let cfg = Preset::Tiny.world_model();
    let vs = nn::VarStore::new(Device::Cpu);
    let wm = with_init_seed(1, || {
        WorldModel::new(&(vs.root() / "wm"), &cfg, &ActionSpace::Discrete { n: 2 })
    })
    .unwrap();
    let mut opt = AdamW::from_vars(wm.variables(&vs), cfg.optim);
    let mut rng = Rng::new(0);
    let batch = moving_square_batch(4, 12);
    let steps = 300;
    let mut history = Vec::new();
    let start = std::time::Instant::now();
    for _ in 0..steps {
        let s = wm.train_step(&batch, &mut opt, &mut rng).unwrap();
        history.push(s.report.terms);
    }
    let secs = start.elapsed().as_secs_f64();
    let avg = |range: std::ops::Range<usize>,
               f: &dyn Fn(&mawm_core::world_model::Terms<f64>) -> f64| {
        let n = range.len() as f64;
        history[range].iter().map(f).sum::<f64>() / n
    };
    let (first, last) = (0..10, steps - 10..steps);
    let o = (
        avg(first.clone(), &|t| t.video),
        avg(last.clone(), &|t| t.video),
    );
    let m = (
        avg(first.clone(), &|t| t.motion),
        avg(last.clone(), &|t| t.motion),
    );
    let r = (
        avg(first.clone(), &|t| t.reward),
        avg(last.clone(), &|t| t.reward),
    );
    eprintln!("{steps} updates in {secs:.1} s; video {:.2} → {:.2}, motion {:.3} → {:.3}, reward {:.3} → {:.3}", o.0, o.1, m.0, m.1, r.0, r.1);
    // The reward cross-entropy cannot go below the entropy of the two-hot targets themselves.
    let th = mawm_core::internals::TwoHot::new(cfg.heads.two_hot, Device::Cpu);
    let target = th.encode(&batch.rewards);
    let floor = -(&target * target.clamp_min(1e-12).log())
        .sum_dim_intlist(-1, false, Kind::Float)
        .mean(Kind::Float);
    let floor = floor.double_value(&[]);
    eprintln!("reward floor (two-hot target entropy) {floor:.3}");
    // Thresholds from measured runs (video ÷21, motion ÷17, reward excess over the floor ÷1.9):
    // each must at least halve (the reward's excess over its floor must fall by 40 %).
    assert!(o.1 < 0.5 * o.0, "video loss {o:?}");
    assert!(m.1 < 0.5 * m.0, "motion loss {m:?}");
    assert!(
        r.1 - floor < 0.6 * (r.0 - floor),
        "reward loss {r:?}, floor {floor}"
    );
}
