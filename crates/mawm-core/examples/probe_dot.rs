//! Diagnostic: how well a trained agent's world model predicts the `dot` reward, from the
//! posterior (filtering real frames) and open-loop in imagination (real actions, no frames),
//! and how much the encoder output and the posterior vary with the dot's position.
//!
//! `cargo run --release -p mawm-core --example probe_dot -- RUN_DIR/checkpoint [episodes] [task]`
//! (task: a discrete dot task id, `dot` by default, e.g. `dot-texture`).

use mawm_core::agent::Agent;
use mawm_core::env::frame_tensor;
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::internals::Rng;
use mawm_core::trainer::load_agent;
use rand::{Rng as _, SeedableRng};
use tch::{Device, Kind, Tensor};

/// What the probe gathers: reward predictions against the real reward, and each visited
/// state's features, posterior probabilities and encoder output.
#[derive(Default)]
struct Probe {
    /// (horizon k, predicted, real); k = 0: the posterior.
    rows: Vec<(usize, f64, f64)>,
    feats: Vec<Tensor>,
    probs: Vec<Tensor>,
    embed: Vec<Tensor>,
}

/// The states, one-hot actions and rewards of one filtered episode.
struct Episode {
    states: Vec<mawm_core::world_model::RssmState>,
    actions: Vec<Tensor>,
    rewards: Vec<f32>,
}

/// Filters one 64-step episode of random actions through the agent's world model.
fn filter_episode(
    agent: &Agent,
    env: &mut DotEnv,
    seed: u64,
    rng: &mut Rng,
    pick: &mut rand_chacha::ChaCha8Rng,
    probe: &mut Probe,
) -> Episode {
    let mut frame = env.reset(Some(seed)).unwrap();
    let mut carry = None;
    let mut reward = 0.0f32;
    let mut ep = Episode {
        states: Vec::new(),
        actions: Vec::new(),
        rewards: Vec::new(),
    };
    for t in 0..64 {
        let (_, mut c) = agent.act(&frame_tensor(&frame), &[t == 0], carry.as_ref(), true, rng);
        let a: usize = pick.random_range(0..5);
        let onehot = Tensor::zeros([1, 5], (Kind::Float, Device::Cpu));
        let _ = onehot.get(0).get(a as i64).fill_(1.0);
        c.set_action(onehot.shallow_clone());
        let wm = agent.world_model();
        let pred = wm
            .reward_head()
            .predict(&c.state().feat())
            .double_value(&[0]);
        probe.rows.push((0, pred, reward as f64));
        ep.states.push(c.state().detach());
        probe.feats.push(c.state().feat());
        let probs = c.state().logits.softmax(-1, Kind::Float);
        probe.probs.push(probs.flatten(0, -1).unsqueeze(0));
        let pixels = mawm_core::world_model::WorldModel::preprocess(&frame_tensor(&frame));
        probe.embed.push(wm.encoder().forward(&pixels));
        ep.actions.push(onehot);
        ep.rewards.push(reward);
        carry = Some(c);
        let s = env.step(&Action::Discrete(a)).unwrap();
        frame = s.frame;
        reward = s.reward;
    }
    ep
}

/// Open-loop reward predictions over 15 steps from three of the episode's states.
fn imagine_rewards(agent: &Agent, ep: &Episode, rng: &mut Rng, probe: &mut Probe) {
    let wm = agent.world_model();
    for t0 in [4usize, 20, 36] {
        let mut st = ep.states[t0].detach();
        for k in 1..=15 {
            st = wm.imagine_step(&st, &ep.actions[t0 + k - 1], rng);
            let pred = wm.reward_head().predict(&st.feat()).double_value(&[0]);
            probe.rows.push((k, pred, ep.rewards[t0 + k] as f64));
        }
    }
}

/// The mean over dimensions of the spread across states.
fn spread(x: &Tensor) -> f64 {
    x.std_dim(0, true, false)
        .mean(Kind::Float)
        .double_value(&[])
}

fn report(probe: &Probe, deter_dim: i64) {
    let feats = Tensor::cat(&probe.feats, 0);
    let probs = Tensor::cat(&probe.probs, 0);
    let embed = Tensor::cat(&probe.embed, 0);
    let mean = |x: &Tensor| x.mean(Kind::Float).double_value(&[]);
    println!(
        "posterior probs: std across states {:.4} (mean prob {:.4}, max prob mean {:.4}); embed std across states {:.4} vs |embed| {:.4}",
        spread(&probs),
        mean(&probs),
        mean(&probs.amax(&[1i64][..], false)),
        spread(&embed),
        mean(&embed.abs())
    );
    let (stoch, deter) = (
        feats.narrow(1, 0, feats.size()[1] - deter_dim),
        feats.narrow(1, feats.size()[1] - deter_dim, deter_dim),
    );
    println!(
        "posterior features over {} states: stoch std across states (mean over dims) {:.4}, deter std {:.4}, deter |mean| {:.4}",
        feats.size()[0],
        spread(&stoch),
        spread(&deter),
        mean(&deter.abs())
    );
    for k in [0usize, 1, 3, 5, 10, 15] {
        let r: Vec<_> = probe.rows.iter().filter(|x| x.0 == k).collect();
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
    let mut probe = Probe::default();
    tch::no_grad(|| {
        for ep in 0..episodes {
            let seed = 100 + ep as u64;
            let episode = filter_episode(&agent, &mut env, seed, &mut rng, &mut pick, &mut probe);
            imagine_rewards(&agent, &episode, &mut rng, &mut probe);
        }
    });
    report(&probe, cfg.wm.rssm.deter);
}
