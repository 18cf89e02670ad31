//! World-model-only training on random-policy `dot` data, probing every 100 updates whether the
//! posterior has picked up the dot: reward prediction in-zone vs out-of-zone, embed sensitivity.
//! Also prints gradient norms per module and at the latent (post_stoch, deter, prior_stoch).
//! `cargo run --release -p mawm-core --example wm_probe -- [updates] [key=value ...]` (keys as
//! `mawm train --set`; the tiny preset with wm.optim.lr=1e-3 is the base).
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::env::frame_tensor;
use mawm_core::env::motion::Mog2;
use mawm_core::env::motion::MotionMasker;
use mawm_core::env::space::ActionSpace;
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::internals::AdamW;
use mawm_core::internals::Replay;
use mawm_core::internals::Rng;
use mawm_core::internals::Transition;
use mawm_core::world_model::{Batch, WorldModel};
use rand::{Rng as _, SeedableRng};
use tch::{nn, Device, Kind, Tensor};

/// The updates at which gradients are printed.
const GRADIENTS_AT: [usize; 6] = [1, 50, 500, 1000, 1500, 2000];

/// 40 random-policy `dot` episodes in a replay (masks from MOG2), and the frames and rewards of
/// the last four as a probe set.
fn record() -> (Replay, Tensor, Vec<f32>) {
    let mut replay = Replay::new(Default::default(), 5).unwrap();
    let mut env = DotEnv::new(DotKind::Dot, 0);
    let mut masker = Mog2::new(Default::default());
    let mut pick = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut probe_frames = Vec::new();
    let mut probe_rewards = Vec::new();
    for ep in 0..40u64 {
        let f = env.reset(Some(ep)).unwrap();
        masker.reset(&f).unwrap();
        let m = vec![0u8; 64 * 64];
        replay
            .add(&Transition {
                frame: &f,
                mask: &m,
                action: &[0.0; 5],
                reward: 0.0,
                is_first: true,
                is_terminal: false,
                is_last: false,
            })
            .unwrap();
        for _ in 0..64 {
            let a = pick.random_range(0..5);
            let s = env.step(&Action::Discrete(a)).unwrap();
            let m = masker.mask(&s.frame).unwrap();
            let mut oh = [0.0f32; 5];
            oh[a] = 1.0;
            replay
                .add(&Transition {
                    frame: &s.frame,
                    mask: &m,
                    action: &oh,
                    reward: s.reward,
                    is_first: false,
                    is_terminal: false,
                    is_last: s.is_last(),
                })
                .unwrap();
            if ep >= 36 {
                probe_frames.push(frame_tensor(&s.frame).squeeze_dim(0));
                probe_rewards.push(s.reward);
            }
        }
    }
    (replay, Tensor::stack(&probe_frames, 0), probe_rewards)
}

/// The loss's gradient at the latent and how peaked the posterior is.
fn print_latent_gradients(wm: &WorldModel, b: &Batch, rng: &mut Rng, u: usize) {
    let (total, _, obs) = wm.loss(b, rng).unwrap();
    let at = [
        &obs.post_stoch,
        &obs.post_logits,
        &obs.deter,
        &obs.prior_stoch,
    ];
    let g = Tensor::run_backward(&[&total], &at, true, false);
    let probs = obs.post_logits.softmax(-1, Kind::Float);
    let maxp = probs
        .amax(&[-1i64][..], false)
        .mean(Kind::Float)
        .double_value(&[]);
    let lg = &obs.post_logits;
    let spread = (lg.amax(&[-1i64][..], false) - lg.amin(&[-1i64][..], false))
        .mean(Kind::Float)
        .double_value(&[]);
    println!("u={u} d/d post_stoch {:.2e}, d/d post_logits {:.2e}, d/d deter {:.2e}, d/d prior_stoch {:.2e} | posterior mean max-prob {:.3}, logit spread {:.1}",
        g[0].norm().double_value(&[]), g[1].norm().double_value(&[]), g[2].norm().double_value(&[]), g[3].norm().double_value(&[]), maxp, spread);
}

/// The last update's gradient norm per module (the parameter name's first two parts).
fn print_grad_norms(opt: &AdamW, u: usize) {
    let mut norms: std::collections::BTreeMap<String, f64> = Default::default();
    for (n, g) in opt.last_grads() {
        let key = n.split('.').take(2).collect::<Vec<_>>().join(".");
        *norms.entry(key).or_default() += g.square().sum(Kind::Float).double_value(&[]);
    }
    println!(
        "u={u} grad norms: {}",
        norms
            .iter()
            .map(|(k, v)| format!("{k} {:.2e}", v.sqrt()))
            .collect::<Vec<_>>()
            .join(", ")
    );
}

/// The encoder's sensitivity to the probe frames and the reward predicted from a posterior
/// that has only the frame to go on (the initial state, is_first): in-zone against out.
fn probe_posterior(wm: &WorldModel, probe: &Tensor, rewards: &[f32], rng: &mut Rng) -> [f64; 3] {
    tch::no_grad(|| {
        let e = wm.encoder().forward(&WorldModel::preprocess(probe));
        let sens = e
            .std_dim(0, true, false)
            .mean(Kind::Float)
            .double_value(&[])
            / e.abs().mean(Kind::Float).double_value(&[]);
        let n = probe.size()[0];
        let init = wm.rssm().initial(n);
        let (_, post) = wm.rssm().obs_step(
            &init,
            &Tensor::zeros([n, 5], (Kind::Float, Device::Cpu)),
            &e,
            &Tensor::ones([n], (Kind::Float, Device::Cpu)),
            rng,
        );
        let pred = wm.reward_head().predict(&post.feat());
        let inz = Tensor::from_slice(rewards).gt(0.5);
        let mean_in = pred.masked_select(&inz).mean(Kind::Float).double_value(&[]);
        let mean_out = pred
            .masked_select(&inz.logical_not())
            .mean(Kind::Float)
            .double_value(&[]);
        [sens, mean_in, mean_out]
    })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let updates: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(600);
    let mut cfg = Config::preset(Preset::Tiny);
    cfg.wm.optim.lr = 1e-3;
    for kv in &args[2..] {
        cfg = cfg.set(kv).expect("key=value");
    }
    let space = ActionSpace::Discrete { n: 5 };
    let vs = nn::VarStore::new(Device::Cpu);
    let wm = WorldModel::new(&(vs.root() / "wm"), &cfg.wm, &space).unwrap();
    let mut opt = AdamW::new(&vs, cfg.wm.optim);
    let (replay, probe, probe_rewards) = record();
    let mut rng = Rng::new(3);
    let start = std::time::Instant::now();
    for u in 1..=updates {
        let (n, len) = (cfg.train.batch_size, cfg.train.batch_length);
        let b = replay
            .sample(n as usize, len as usize, &mut rng, Device::Cpu)
            .unwrap();
        if GRADIENTS_AT.contains(&u) {
            print_latent_gradients(&wm, &b, &mut rng, u);
        }
        let step = wm.train_step(&b, &mut opt, &mut rng).unwrap();
        if GRADIENTS_AT.contains(&u) {
            print_grad_norms(&opt, u);
        }
        if u % 250 == 0 {
            let [sens, mean_in, mean_out] = probe_posterior(&wm, &probe, &probe_rewards, &mut rng);
            println!(
                "update {u} ({:.0} s): video {:.2} motion {:.2} reward {:.3} kl {:.2} | embed sensitivity {:.4} | reward pred in-zone {:.3} out {:.3}",
                start.elapsed().as_secs_f64(), step.report.terms.video, step.report.terms.motion, step.report.terms.reward, step.report.kl, sens, mean_in, mean_out
            );
        }
    }
}
