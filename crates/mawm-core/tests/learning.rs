//! Learning checks: the whole loop must learn a bandit and the `dot` task. They run one at a
//! time (a lock), each with libtorch's threads for this machine, so neither is slowed by the
//! other and their results do not depend on how `cargo test` schedules them.

use std::sync::{Mutex, MutexGuard};

use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::env::motion::FrameDiff;
use mawm_core::env::motion::Mog2;
use mawm_core::env::motion::Mog2Config;
use mawm_core::env::space::ActionSpace;
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::env::Step;
use mawm_core::env::FRAME_BYTES;
use mawm_core::trainer::recorder::MemoryRecorder;
use mawm_core::trainer::recorder::NullRecorder;
use mawm_core::trainer::Trainer;
use tch::Device;

/// Takes the one-at-a-time lock (a failed test does not poison it for the other) and sets the
/// libtorch threads (`MAWM_THREADS`, else one per core) for this test thread.
fn alone() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    let guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(n) = mawm_core::runtime::cpu_threads(Device::Cpu) {
        tch::set_num_threads(n);
    }
    guard
}

/// How far above a random policy the `dot` agent must score (mean return over 50 episodes).
/// This test is the default demo: the `tiny` preset as `mawm train` runs it (5,000 steps,
/// 4,551 updates on 16-step windows), seed 0 (`MAWM_DOT_SEED` another), one libtorch thread in
/// `make test` — it logs the same evaluations as `MAWM_THREADS=1 mawm train --seed S`, value for
/// value. With replay chunks that continue at an episode's first step (spec §2.5), seeds 0 and 1
/// (the `dot-headline` study's runs: one thread each, two at a time, 2-core AMD EPYC) ended
/// +40.3 and +48.5. Seeds 0–5 with the code before it (same procedure): +43.0, +48.5, +50.4,
/// +48.2, +44.5, +48.9 (seed 5 began to use the dot after 4,000 steps); the two builds before (other float rounding) +43.6,
/// +46.4, +47.6, +48.5, +45.5 and +45.4, +48.6, +50.9, +49.6, +46.9 with seed 5 at +27.3; with
/// the recipe before (entropy bonus 3e-4) seeds 0–6 ended +45.3 to +50.2 there and seeds 0–4
/// +29.7 to +50.3 on its Intel Xeon machine (README). So every seed measured clears this with ≥ 7
/// of room, most with > 20; a policy that has only begun to use the dot (+10 to +20) fails. The
/// room is smaller in time than in margin: a seed that began ~1,000 steps later would fail at
/// 5,000 steps, hence [`EXTRA_STEPS`]. Until 2026-12-18 the test ran 8-step windows (an update in
/// 57 % of the time): on the AMD machine they learned later, seeds 0–4 ended +25.3, +49.0, +15.2,
/// +47.9, +27.2, and seed 2 failed this margin — which CPU a landing ran on decided whether it
/// passed.
const MARGIN: f64 = 20.0;

/// Agent steps the dot test adds, once, for a seed that has not cleared [`MARGIN`] at the demo's
/// budget; the check is then repeated at the end of them. When the policy begins to use the dot
/// varies by thousands of steps from seed to seed and with float rounding (seeds on the AMD
/// machine: ~2,000 to ~4,500 steps), so 5,000 steps leave some seeds little room in time: the
/// fused focal-loss kernel (the same function, other rounding) moved seed 0 from +45.3 to +9.9
/// at 5,000 steps with the recipe then (evaluations 1.8 / 2.3 / 8.3 / 2.0 / 16.4), and +47.3 at
/// 6,000. A seed that passes at 5,000 steps (every seed of the current code measured so far)
/// costs nothing more; a late one ~20 % more test time instead of a failed landing.
const EXTRA_STEPS: u64 = 1_000;

/// Reward 1 for action 2, else 0; constant frames; 16-step episodes. Random return 16/3 ≈ 5.3.
struct BanditEnv {
    t: usize,
}

impl Env for BanditEnv {
    fn action_space(&self) -> ActionSpace {
        ActionSpace::Discrete { n: 3 }
    }
    fn reset(&mut self, _seed: Option<u64>) -> mawm_core::Result<Vec<u8>> {
        self.t = 0;
        Ok(vec![80; FRAME_BYTES])
    }
    fn step(&mut self, a: &Action) -> mawm_core::Result<Step> {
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
    // (measured), so this test fits in minutes on a CPU. Windows of 8 steps (half the preset's)
    // still see the action and its reward, and an update takes 57 % of the time (84 vs 147 ms,
    // `mawm bench update --preset tiny --set train.batch_length=8`): seeds 0, 1 and 2 all
    // reached 16.0 (one thread each, 1,001 updates).
    let _alone = alone();
    let mut cfg = Config::preset(Preset::Tiny);
    cfg.train.steps = 1100;
    cfg.train.eval_every = 0;
    cfg.train.image_clip = 0;
    cfg.train.checkpoint_every = 0;
    cfg.train.batch_size = 8;
    cfg.train.batch_length = 8;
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
    // whole default budget, as the default demo; see `MARGIN` and `EXTRA_STEPS`) and a fixed
    // seed. The trained agent (actor mode) must beat a random policy by a clear margin, both
    // evaluated on the same evaluation seed the CLI uses. `make test` runs it in the background
    // on one libtorch thread (scripts/test.sh).
    // `MAWM_DOT_SEED=S cargo test --release --test learning learns_the_dot -- --nocapture`
    // repeats the check for another seed; `MAWM_THREADS` sets the libtorch threads.
    let mut cfg = Config::preset(Preset::Tiny);
    if let Some(seed) = std::env::var("MAWM_DOT_SEED")
        .ok()
        .and_then(|s| s.trim().parse().ok())
    {
        cfg.train.seed = seed;
    }
    let _alone = alone();
    let eval_seed = mawm_core::trainer::evaluation::eval_seed(cfg.train.seed);
    let episodes = 50;
    cfg.train.eval_episodes = episodes;
    cfg.train.checkpoint_every = 0;
    cfg.train.image_clip = 0;
    let mut t = Trainer::new(
        cfg.clone(),
        Box::new(DotEnv::new(DotKind::Dot, cfg.train.seed)),
        Box::new(Mog2::new(Mog2Config::default())),
        Device::Cpu,
    )
    .unwrap()
    .with_eval_env(Box::new(DotEnv::new(DotKind::Dot, eval_seed)));
    let random = mawm_core::trainer::evaluation::evaluate_random(
        &mut DotEnv::new(DotKind::Dot, eval_seed),
        episodes,
        &mut mawm_core::internals::Rng::new(eval_seed),
    )
    .unwrap();
    let mut rec = MemoryRecorder::default();
    // This test runs for minutes: show where it is (`cargo test -- --nocapture`).
    let start = std::time::Instant::now();
    let mut shown = 0;
    let mut progress = |p: &mawm_core::trainer::Progress| {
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
    };
    let clears =
        |agent: &mawm_core::trainer::evaluation::EvalStats| agent.mean > random.mean + MARGIN;
    let mut s = t.run(&mut rec, None, &|| false, &mut progress).unwrap();
    let mut agent = s.final_eval.unwrap();
    if !clears(&agent) {
        let at = s.counters.env_steps;
        eprintln!(
            "dot: {:+.2} over random at {at} steps, under the margin of {MARGIN}: training on \
             for {EXTRA_STEPS} more steps (see EXTRA_STEPS)",
            agent.mean - random.mean
        );
        t.set_total_steps(at + EXTRA_STEPS);
        s = t.run(&mut rec, None, &|| false, &mut progress).unwrap();
        agent = s.final_eval.unwrap();
    }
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
        start.elapsed().as_secs_f64(),
        curve.join(", "),
        agent.mean,
        agent.median,
        random.mean,
        random.median
    );
    assert!(clears(&agent), "agent {agent:?} vs random {random:?}");
}
