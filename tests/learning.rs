//! Learning check: on the `dot` environment with the `tiny` preset and a fixed seed, the trained
//! agent's evaluation return clearly beats a uniform random policy.

use mawm::motion::{Mog2, Mog2Config};
use mawm::recorder::MemoryRecorder;
use mawm::synthetic::{DotEnv, DotKind};
use mawm::{Config, Preset, Trainer};
use tch::Device;

fn env_u64(k: &str, d: u64) -> u64 {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

#[test]
fn agent_beats_random_on_dot() {
    tch::set_num_threads(2);
    let mut cfg = Config::preset(Preset::Tiny);
    cfg.train.steps = env_u64("MAWM_LEARN_STEPS", 3000);
    cfg.train.prefill = 500;
    cfg.train.pretrain = 50;
    cfg.train.updates_per_step = 0.5;
    cfg.train.eval_every = env_u64("MAWM_LEARN_EVAL_EVERY", 1000);
    cfg.train.eval_episodes = 5;
    cfg.train.log_every = 250;
    cfg.train.image_every = 0;
    cfg.train.seed = env_u64("MAWM_LEARN_SEED", 0);
    let mut t = Trainer::new(
        cfg,
        Box::new(DotEnv::new(DotKind::Dot, 1)),
        Box::new(Mog2::new(Mog2Config::default())),
        Device::Cpu,
    )
    .unwrap()
    .with_eval_env(Box::new(DotEnv::new(DotKind::Dot, 2)));
    let mut rec = MemoryRecorder::default();
    let start = std::time::Instant::now();
    let s = t.run(&mut rec, None, &|| false, &mut |_| {}).unwrap();
    let secs = start.elapsed().as_secs_f64();
    for (_, step, ev) in rec.events.iter().filter(|(c, _, _)| c == "eval") {
        eprintln!(
            "eval at step {step}: mean {:.2}",
            ev["mean"].as_f64().unwrap_or(f64::NAN)
        );
    }
    for (step, r) in rec.series("train/stats", "train_return") {
        eprintln!("step {step}: train return {r:.2}");
    }
    let mut env = DotEnv::new(DotKind::Dot, 3);
    let eval = t.evaluate(&mut env, 10).unwrap();
    let (random, optimal) = DotKind::Dot.reference_returns();
    eprintln!(
        "{} steps, {} updates in {secs:.0} s ({:.0} ms/update incl. acting); final eval {:.2} ± {:.2} over 10 episodes (random {random}, optimal {optimal})",
        s.counters.env_steps,
        s.counters.updates,
        1000.0 * secs / s.counters.updates.max(1) as f64,
        eval.mean,
        eval.std
    );
    assert!(
        eval.mean > random + 8.0,
        "eval {:.2} vs random {random}",
        eval.mean
    );
}
