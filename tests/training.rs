//! End-to-end tests of the training loop on environments written in Rust.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use mawm::env::{Action, Env, Step, FRAME_BYTES};
use mawm::motion::{FrameDiff, Mog2, Mog2Config};
use mawm::recorder::{MemoryRecorder, NullRecorder};
use mawm::space::ActionSpace;
use mawm::synthetic::{DotEnv, DotKind};
use mawm::{Config, Preset, Trainer};
use tch::Device;

/// How far above a random policy the `dot` agent must score (mean return over 50 episodes).
/// The `tiny` preset's default budget (5,000 steps) gave +48.3 (seed 0), +46.5 (seed 1 at
/// 4,500), +47.4, +43.4 (seeds 2, 3) on this project's machine — and +0.9 for seed 4, which
/// does not learn in this budget (see `Config::preset`); the test runs seed 0. A policy that
/// has only begun to use the dot (+10 to +20, seen 500 steps before the jump) fails.
const MARGIN: f64 = 25.0;

/// Episodes of fixed length with constant frames; counts its steps.
struct CountingEnv {
    len: usize,
    t: usize,
    steps: Arc<AtomicUsize>,
}

impl Env for CountingEnv {
    fn action_space(&self) -> ActionSpace {
        ActionSpace::Discrete { n: 2 }
    }
    fn reset(&mut self, _seed: Option<u64>) -> mawm::Result<Vec<u8>> {
        self.t = 0;
        Ok(vec![100; FRAME_BYTES])
    }
    fn step(&mut self, _a: &Action) -> mawm::Result<Step> {
        self.t += 1;
        self.steps.fetch_add(1, Ordering::SeqCst);
        Ok(Step {
            frame: vec![100; FRAME_BYTES],
            reward: 1.0,
            terminated: self.t == self.len,
            truncated: false,
        })
    }
}

fn tiny(steps: u64) -> Config {
    let mut c = Config::preset(Preset::Tiny);
    c.train.steps = steps;
    c.train.batch_size = 2;
    c.train.batch_length = 8;
    c.train.prefill = 20;
    c.train.pretrain = 5;
    c.train.eval_every = 0;
    c.train.log_every = 1;
    c.train.image_every = 0;
    c.train.checkpoint_every = 0;
    c
}

#[test]
fn counts_steps_updates_and_replay_ratio() {
    // The official DreamerV3 counting test, in our terms: steps, updates and ratio follow the config.
    let steps = Arc::new(AtomicUsize::new(0));
    let mut cfg = tiny(60);
    cfg.train.updates_per_step = 0.5;
    let env = CountingEnv {
        len: 7,
        t: 0,
        steps: steps.clone(),
    };
    let mut t = Trainer::new(
        cfg.clone(),
        Box::new(env),
        Box::new(FrameDiff::new(10)),
        Device::Cpu,
    )
    .unwrap();
    let s = t
        .run(&mut NullRecorder, None, &|| false, &mut |_| {})
        .unwrap();
    assert_eq!(s.counters.env_steps, 60);
    assert_eq!(steps.load(Ordering::SeqCst), 60);
    // 5 pretrain updates, then 0.5 per step for the 41 steps from step 20 on (debt starts at step 20).
    assert_eq!(s.counters.updates, 5 + (41.0f64 * 0.5).floor() as u64);
    assert_eq!(s.counters.episodes, 60 / 7);
    // Replay holds every step plus one first frame per episode started.
    assert_eq!(t.replay.len() as u64, 60 + 1 + 60 / 7);
    let ratio = t.replay_ratio();
    assert!((ratio - s.counters.updates as f64 * 16.0 / 60.0).abs() < 1e-9);
}

#[test]
fn same_seed_same_losses() {
    let run = || {
        let cfg = tiny(40);
        let mut rec = MemoryRecorder::default();
        let mut t = Trainer::new(
            cfg,
            Box::new(DotEnv::new(DotKind::Dot, 3)),
            Box::new(Mog2::new(Mog2Config::default())),
            Device::Cpu,
        )
        .unwrap();
        t.run(&mut rec, None, &|| false, &mut |_| {}).unwrap();
        rec.series("train/world_model", "loss")
    };
    let (a, b) = (run(), run());
    assert!(a.len() >= 15, "{}", a.len());
    assert_eq!(a, b);
}

#[test]
fn resume_continues_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ckpt");
    let env = || Box::new(DotEnv::new(DotKind::Dot, 9));
    let masker = || Box::new(Mog2::new(Mog2Config::default()));
    // Straight: 50 steps.
    let mut straight = MemoryRecorder::default();
    let mut t = Trainer::new(tiny(50), env(), masker(), Device::Cpu).unwrap();
    t.run(&mut straight, None, &|| false, &mut |_| {}).unwrap();
    // Split: 30 steps, save, resume in a fresh trainer, 20 more.
    let mut split = MemoryRecorder::default();
    let mut t = Trainer::new(tiny(30), env(), masker(), Device::Cpu).unwrap();
    t.run(&mut split, Some(&ck), &|| false, &mut |_| {})
        .unwrap();
    drop(t);
    let mut t = Trainer::resume(&ck, env(), masker(), Device::Cpu, Some(50)).unwrap();
    assert_eq!(t.counters.env_steps, 30);
    t.run(&mut split, None, &|| false, &mut |_| {}).unwrap();
    let mut a = straight.series("train/world_model", "loss");
    let mut b = split.series("train/world_model", "loss");
    // A run also logs at its end, so a step can appear twice: keep one entry per step.
    a.dedup_by_key(|(s, _)| *s);
    b.dedup_by_key(|(s, _)| *s);
    let a: Vec<_> = a.into_iter().filter(|(s, _)| *s >= 21).collect();
    let b: Vec<_> = b.into_iter().filter(|(s, _)| *s >= 21).collect();
    assert_eq!(a.len(), 30);
    assert_eq!(
        a, b,
        "losses after resume must equal the uninterrupted run's"
    );
}

/// Reward 1 for action 2, else 0; constant frames; 16-step episodes. Random return 16/3 ≈ 5.3.
struct BanditEnv {
    t: usize,
}

impl Env for BanditEnv {
    fn action_space(&self) -> ActionSpace {
        ActionSpace::Discrete { n: 3 }
    }
    fn reset(&mut self, _seed: Option<u64>) -> mawm::Result<Vec<u8>> {
        self.t = 0;
        Ok(vec![80; FRAME_BYTES])
    }
    fn step(&mut self, a: &Action) -> mawm::Result<Step> {
        self.t += 1;
        let r = if *a == Action::Discrete(2) { 1.0 } else { 0.0 };
        Ok(Step {
            frame: vec![80; FRAME_BYTES],
            reward: r,
            terminated: false,
            truncated: self.t == 16,
        })
    }
}

#[test]
fn learns_the_rewarded_action_of_a_bandit() {
    // The whole loop (replay, world model, imagination, REINFORCE) must find the one rewarded
    // action: its reward is only visible through the action the RSSM was fed. With the paper's
    // learning rates the tiny world model needs thousands of updates to pick up the action's
    // effect; 1e-3 for the world model and the critic makes it happen within ~800 updates
    // (measured), so this test fits in minutes on a CPU.
    let mut cfg = tiny(1100);
    cfg.train.batch_size = 8;
    cfg.train.batch_length = 16;
    cfg.train.prefill = 200;
    cfg.train.pretrain = 100;
    cfg.train.updates_per_step = 1.0;
    cfg.train.log_every = 100;
    cfg.train.eval_episodes = 10;
    cfg.wm.optim.lr = 1e-3;
    cfg.behavior.critic_optim.lr = 1e-3;
    let mut t = Trainer::new(
        cfg,
        Box::new(BanditEnv { t: 0 }),
        Box::new(FrameDiff::new(10)),
        Device::Cpu,
    )
    .unwrap()
    .with_eval_env(Box::new(BanditEnv { t: 0 }));
    let start = std::time::Instant::now();
    let s = t
        .run(&mut NullRecorder, None, &|| false, &mut |_| {})
        .unwrap();
    let eval = s.final_eval.unwrap();
    eprintln!(
        "bandit: {} updates in {:.0} s, eval return {:.2} (random 5.33, optimal 16)",
        s.counters.updates,
        start.elapsed().as_secs_f64(),
        eval.mean
    );
    assert!(eval.mean > 12.0, "{eval:?}");
}

#[test]
fn learns_the_dot_task() {
    // The learning check: synthetic environment (1) — a 3×3 dot on a fixed texture,
    // reward inside the central zone — with the default `tiny` preset (its CPU recipe and its
    // whole default budget) and a fixed seed. The trained agent (actor mode) must beat a random
    // policy by a clear margin, both evaluated on the same evaluation seed the CLI uses.
    // `MAWM_DOT_SEED=S cargo test --release --test training learns_the_dot -- --nocapture`
    // repeats the check for another seed; `MAWM_THREADS` sets the libtorch threads.
    let mut cfg = Config::preset(Preset::Tiny);
    if let Some(seed) = std::env::var("MAWM_DOT_SEED")
        .ok()
        .and_then(|s| s.trim().parse().ok())
    {
        cfg.train.seed = seed;
    }
    if let Some(n) = mawm::runtime::cpu_threads(Device::Cpu) {
        tch::set_num_threads(n);
    }
    let eval_seed = mawm::trainer::eval_seed(cfg.train.seed);
    let episodes = 50;
    cfg.train.eval_episodes = episodes;
    cfg.train.checkpoint_every = 0;
    cfg.train.image_every = 0;
    let mut t = Trainer::new(
        cfg.clone(),
        Box::new(DotEnv::new(DotKind::Dot, cfg.train.seed)),
        Box::new(Mog2::new(Mog2Config::default())),
        Device::Cpu,
    )
    .unwrap()
    .with_eval_env(Box::new(DotEnv::new(DotKind::Dot, eval_seed)));
    let mut rec = MemoryRecorder::default();
    // This test runs for minutes: show where it is (`cargo test -- --nocapture`).
    let start = std::time::Instant::now();
    let mut shown = 0;
    let s = t
        .run(&mut rec, None, &|| false, &mut |p| {
            if p.env_steps >= shown + 250 {
                shown = p.env_steps;
                eprintln!(
                    "dot: step {}/{}, {} updates, {:.0} s",
                    p.env_steps,
                    p.total_steps,
                    p.updates,
                    start.elapsed().as_secs_f64()
                );
            }
        })
        .unwrap();
    let agent = s.final_eval.unwrap();
    let random = mawm::trainer::evaluate_random(
        &mut DotEnv::new(DotKind::Dot, eval_seed),
        episodes,
        &mut mawm::rng::Rng::new(eval_seed),
    )
    .unwrap();
    let curve: Vec<String> = rec
        .events
        .iter()
        .filter(|(c, _, _)| c == "eval")
        .map(|(_, step, v)| format!("{step}: {:.2}", v["mean"].as_f64().unwrap_or(f64::NAN)))
        .collect();
    eprintln!(
        "dot: {} steps, {} updates in {:.0} s; evaluations (mean of {episodes} episodes) [{}]; \
         agent {:.2} (median {:.1}) vs random {:.2} (median {:.1}); optimal ≈ 56.9",
        s.counters.env_steps,
        s.counters.updates,
        s.wall_secs,
        curve.join(", "),
        agent.mean,
        agent.median,
        random.mean,
        random.median
    );
    assert!(
        agent.mean > random.mean + MARGIN,
        "agent {agent:?} vs random {random:?}"
    );
}
