//! Diagnostic: how well a trained agent's world model predicts the `dot` reward, from the
//! posterior (filtering real frames) and open-loop in imagination (real actions, no frames),
//! and how much the encoder output and the posterior vary with the dot's position.
//!
//! `cargo run --release -p mawm-core --example probe_dot -- RUN_DIR/checkpoint [episodes] [task]`
//! (task: a discrete dot task id, `dot` by default, e.g. `dot-texture`).

use mawm_core::env::frame_tensor;
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::internals::Rng;
use mawm_core::trainer::load_agent;
use rand::{Rng as _, SeedableRng};
use tch::{Device, Kind, Tensor};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let Some(dir) = args.get(1).map(std::path::PathBuf::from) else {
        eprintln!("usage: probe_dot RUN_DIR/checkpoint [episodes] [task]");
        std::process::exit(2);
    };
    let episodes: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(30);
    let task = args.get(3).map_or("dot", String::as_str);
    let Some(kind) = DotKind::from_id(task).filter(|k| *k != DotKind::DotContinuous) else {
        eprintln!("probe_dot: `{task}` is not a discrete dot task (dot, dot-scroll, dot-texture)");
        std::process::exit(2);
    };
    let mut env = DotEnv::new(kind, 777);
    let space = env.action_space();
    let (agent, cfg, _) = load_agent(&dir, &space, Device::Cpu).expect("a dot checkpoint");
    let mut rng = Rng::new(5);
    let mut pick = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    // (horizon k, predicted, real); k = 0: posterior.
    let mut rows: Vec<(usize, f64, f64)> = Vec::new();
    let mut all_feats: Vec<Tensor> = Vec::new();
    let mut all_probs: Vec<Tensor> = Vec::new();
    let mut all_embed: Vec<Tensor> = Vec::new();
    let deter_dim = cfg.wm.rssm.deter;
    tch::no_grad(|| {
        for ep in 0..episodes {
            let mut frame = env.reset(Some(100 + ep as u64)).unwrap();
            let mut carry = None;
            let mut reward = 0.0f32;
            let mut states = Vec::new();
            let mut actions = Vec::new();
            let mut rewards = Vec::new();
            for t in 0..64 {
                let (_, mut c) = agent.act(
                    &frame_tensor(&frame),
                    &[t == 0],
                    carry.as_ref(),
                    true,
                    &mut rng,
                );
                let a: usize = pick.random_range(0..5);
                let onehot = Tensor::zeros([1, 5], (Kind::Float, Device::Cpu));
                let _ = onehot.get(0).get(a as i64).fill_(1.0);
                c.set_action(onehot.shallow_clone());
                let pred = agent
                    .world_model()
                    .reward_head()
                    .predict(&c.state().feat())
                    .double_value(&[0]);
                rows.push((0, pred, reward as f64));
                states.push(c.state().detach());
                all_feats.push(c.state().feat());
                all_probs.push(
                    c.state()
                        .logits
                        .softmax(-1, Kind::Float)
                        .flatten(0, -1)
                        .unsqueeze(0),
                );
                all_embed.push(agent.world_model().encoder().forward(
                    &mawm_core::world_model::WorldModel::preprocess(&frame_tensor(&frame)),
                ));
                actions.push(onehot);
                rewards.push(reward);
                carry = Some(c);
                let s = env.step(&Action::Discrete(a)).unwrap();
                frame = s.frame;
                reward = s.reward;
            }
            for t0 in [4usize, 20, 36] {
                let mut st = states[t0].detach();
                for k in 1..=15 {
                    st = agent
                        .world_model()
                        .imagine_step(&st, &actions[t0 + k - 1], &mut rng);
                    let pred = agent
                        .world_model()
                        .reward_head()
                        .predict(&st.feat())
                        .double_value(&[0]);
                    rows.push((k, pred, rewards[t0 + k] as f64));
                }
            }
        }
    });
    let feats = Tensor::cat(&all_feats, 0);
    let probs = Tensor::cat(&all_probs, 0);
    let embed = Tensor::cat(&all_embed, 0);
    println!(
        "posterior probs: std across states {:.4} (mean prob {:.4}, max prob mean {:.4}); embed std across states {:.4} vs |embed| {:.4}",
        probs.std_dim(0, true, false).mean(Kind::Float).double_value(&[]),
        probs.mean(Kind::Float).double_value(&[]),
        probs.amax(&[1i64][..], false).mean(Kind::Float).double_value(&[]),
        embed.std_dim(0, true, false).mean(Kind::Float).double_value(&[]),
        embed.abs().mean(Kind::Float).double_value(&[])
    );
    let (stoch, deter) = (
        feats.narrow(1, 0, feats.size()[1] - deter_dim),
        feats.narrow(1, feats.size()[1] - deter_dim, deter_dim),
    );
    println!(
        "posterior features over {} states: stoch std across states (mean over dims) {:.4}, deter std {:.4}, deter |mean| {:.4}",
        feats.size()[0],
        stoch.std_dim(0, true, false).mean(Kind::Float).double_value(&[]),
        deter.std_dim(0, true, false).mean(Kind::Float).double_value(&[]),
        deter.abs().mean(Kind::Float).double_value(&[])
    );
    for k in [0usize, 1, 3, 5, 10, 15] {
        let r: Vec<_> = rows.iter().filter(|x| x.0 == k).collect();
        let pos: Vec<f64> = r.iter().filter(|x| x.2 > 0.5).map(|x| x.1).collect();
        let neg: Vec<f64> = r.iter().filter(|x| x.2 <= 0.5).map(|x| x.1).collect();
        let acc = r.iter().filter(|x| (x.1 > 0.5) == (x.2 > 0.5)).count() as f64 / r.len() as f64;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        println!(
            "k={k:2}: n={:5} in-zone {:4} mean pred {:.3} | out {:5} mean pred {:.3} | accuracy {:.3}",
            r.len(), pos.len(), mean(&pos), neg.len(), mean(&neg), acc
        );
    }
}
