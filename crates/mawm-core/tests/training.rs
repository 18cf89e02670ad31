//! End-to-end tests of the training loop on environments written in Rust: counting, same-seed
//! determinism and exact resume. The learning checks are in `learning.rs`.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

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
    fn reset(&mut self, _seed: Option<u64>) -> mawm_core::Result<Vec<u8>> {
        self.t = 0;
        Ok(vec![100; FRAME_BYTES])
    }
    fn step(&mut self, _a: &Action) -> mawm_core::Result<Step> {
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

/// `cargo test` runs these side by side: one libtorch thread each, so that the tests' OpenMP
/// teams do not outnumber the cores (a spinning team that waits for a descheduled peer slowed
/// concurrent runs several-fold). The setting is per test thread.
fn one_thread() {
    tch::set_num_threads(1);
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
    c.train.image_clip = 0;
    c.train.checkpoint_every = 0;
    c
}

/// The world-model loss per step. A run also logs at its end, so a step can appear twice: one
/// entry per step.
fn losses_per_step(rec: &MemoryRecorder) -> Vec<(u64, f64)> {
    let mut v = rec.series("train/world_model", "loss");
    v.dedup_by_key(|(s, _)| *s);
    v
}

#[test]
fn counts_steps_updates_and_replay_ratio() {
    one_thread();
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
    assert_eq!(t.replay().len() as u64, 60 + 1 + 60 / 7);
    let ratio = t.replay_ratio();
    assert!((ratio - s.counters.updates as f64 * 16.0 / 60.0).abs() < 1e-9);
}

#[test]
fn same_seed_same_losses() {
    one_thread();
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
    one_thread();
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ckpt");
    let env = || Box::new(DotEnv::new(DotKind::Dot, 9));
    let masker = || Box::new(Mog2::new(Mog2Config::default()));
    // Straight: 50 steps.
    let mut straight = MemoryRecorder::default();
    let mut t = Trainer::new(tiny(50), env(), masker(), Device::Cpu).unwrap();
    t.run(&mut straight, None, &|| false, &mut |_| {}).unwrap();
    // Split in three: 30 steps with a checkpoint every 10 (two of them kept), resume to 40
    // with checkpoints (the replay segments grow by what is new), resume again for the rest.
    let mut split = MemoryRecorder::default();
    let mut first = tiny(30);
    first.train.checkpoint_every = 10;
    first.train.keep_checkpoints = 2;
    let mut t = Trainer::new(first, env(), masker(), Device::Cpu).unwrap();
    t.run(&mut split, Some(&ck), &|| false, &mut |_| {})
        .unwrap();
    drop(t);
    let steps: Vec<String> = std::fs::read_dir(&ck)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with("step-"))
        .collect();
    assert_eq!(steps.len(), 2, "{steps:?}");
    let mut t = Trainer::resume(&ck, env(), masker(), Device::Cpu, Some(40)).unwrap();
    assert_eq!(t.counters().env_steps, 30);
    t.run(&mut split, Some(&ck), &|| false, &mut |_| {})
        .unwrap();
    drop(t);
    // A checkpoint written before the trainer state held the counters (they were only the
    // manifest's `counters`), and before checksums, resumes the same way (unverified).
    let latest = std::fs::read_to_string(ck.join("latest")).unwrap();
    let name = latest.lines().next().unwrap().trim();
    let path = ck.join(name).join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let c = m["extra"]
        .as_object_mut()
        .unwrap()
        .remove("counters")
        .unwrap();
    for k in ["updates", "episodes", "skipped_updates"] {
        m["counters"][k] = c[k].clone();
    }
    m["counters"]["pretrained"] = serde_json::json!(c["pretrained"].as_bool().unwrap() as u64);
    let old = m.as_object_mut().unwrap();
    old.remove("checksums");
    old.remove("manifest_crc32c");
    std::fs::write(&path, m.to_string()).unwrap();
    let mut t = Trainer::resume(&ck, env(), masker(), Device::Cpu, Some(50)).unwrap();
    assert_eq!(t.counters().env_steps, 40);
    let report = t.resume_report().unwrap();
    assert!(!report.verified && report.skipped.is_empty(), "{report:?}");
    t.run(&mut split, None, &|| false, &mut |_| {}).unwrap();
    // The manifest stays small: the MOG2 model is in the tensor file.
    let latest = std::fs::read_to_string(ck.join("latest")).unwrap();
    let name = latest.lines().next().unwrap().trim();
    let manifest = std::fs::metadata(ck.join(name).join("manifest.json")).unwrap();
    assert!(
        manifest.len() < 40_000,
        "manifest.json has {} bytes",
        manifest.len()
    );
    let (a, b) = (losses_per_step(&straight), losses_per_step(&split));
    let a: Vec<_> = a.into_iter().filter(|(s, _)| *s >= 21).collect();
    let b: Vec<_> = b.into_iter().filter(|(s, _)| *s >= 21).collect();
    assert_eq!(a.len(), 30);
    assert_eq!(
        a, b,
        "losses after resume must equal the uninterrupted run's"
    );
}

/// The dot learning test's `EXTRA_STEPS`: a finished run given a larger budget
/// (`set_total_steps`) and run again in the same process goes on as one run with that budget
/// would — the same losses, and its evaluations (the first run's final one included) the same.
#[test]
fn a_larger_budget_run_again_in_process_continues_exactly() {
    one_thread();
    let make = |steps: u64| {
        let mut cfg = tiny(steps);
        cfg.train.eval_every = 10;
        cfg.train.eval_episodes = 1;
        Trainer::new(
            cfg,
            Box::new(DotEnv::new(DotKind::Dot, 5)),
            Box::new(Mog2::new(Mog2Config::default())),
            Device::Cpu,
        )
        .unwrap()
        .with_eval_env(Box::new(DotEnv::new(DotKind::Dot, 6)))
    };
    let mut straight = MemoryRecorder::default();
    let s = make(40).run(&mut straight, None, &|| false, &mut |_| {});
    let straight_final = s.unwrap().final_eval.unwrap();
    let mut split = MemoryRecorder::default();
    let mut t = make(30);
    let first = t.run(&mut split, None, &|| false, &mut |_| {}).unwrap();
    assert!(first.final_eval.is_some());
    t.set_total_steps(40);
    let second = t.run(&mut split, None, &|| false, &mut |_| {}).unwrap();
    assert_eq!(second.counters.env_steps, 40);
    assert_eq!(second.final_eval.unwrap(), straight_final);
    let (a, b) = (losses_per_step(&straight), losses_per_step(&split));
    assert!(a.len() >= 15, "{}", a.len());
    assert_eq!(a, b);
    let evals = |r: &MemoryRecorder| -> Vec<(u64, String)> {
        r.events
            .iter()
            .filter(|(c, _, _)| c == "eval")
            .map(|(_, step, v)| (*step, v.to_string()))
            .collect()
    };
    assert_eq!(evals(&straight).len(), 4);
    assert_eq!(evals(&straight), evals(&split));
}

/// Issue 13: a non-finite update is skipped and counted; `max_nonfinite_updates` in a row stop
/// the run with an error naming the term, and no checkpoint replaces the last good one.
#[test]
fn nonfinite_updates_are_skipped_then_stop_the_run_keeping_the_last_good_checkpoint() {
    one_thread();
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("checkpoint");
    let mut cfg = tiny(30);
    cfg.train.checkpoint_every = 10;
    let mut t = Trainer::new(
        cfg,
        Box::new(DotEnv::new(DotKind::Dot, 2)),
        Box::new(FrameDiff::new(10)),
        Device::Cpu,
    )
    .unwrap();
    t.run(&mut NullRecorder, Some(&ck), &|| false, &mut |_| {})
        .unwrap();
    let mut t = Trainer::resume(
        &ck,
        Box::new(DotEnv::new(DotKind::Dot, 2)),
        Box::new(FrameDiff::new(10)),
        Device::Cpu,
        Some(100),
    )
    .unwrap();
    let updates = t.counters().updates;
    // Poison the video predictor (training only; acting never reads it).
    let vars = t.agent().var_store().variables();
    let name = vars
        .keys()
        .find(|k| k.starts_with("wm.video."))
        .unwrap()
        .clone();
    tch::no_grad(|| {
        let _ = vars[&name].shallow_clone().fill_(f64::NAN);
    });
    let mut rec = MemoryRecorder::default();
    let err = t
        .run(&mut rec, Some(&ck), &|| false, &mut |_| {})
        .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, mawm_core::MawmError::NonFinite(_)), "{msg}");
    assert!(
        msg.contains("10 updates in a row") && msg.contains("video loss"),
        "{msg}"
    );
    assert!(!err.is_resumable());
    assert_eq!(t.counters().skipped_updates, 10);
    assert_eq!(
        t.counters().updates,
        updates,
        "no skipped update counts as applied"
    );
    let events = rec
        .events
        .iter()
        .filter(|(c, _, _)| c == "nonfinite")
        .count();
    assert_eq!(events, 10);
    // The run stopped at step 40, before that step's checkpoint: step 30 is still the latest.
    assert_eq!(t.counters().env_steps, 40);
    assert_eq!(mawm_core::checkpoint::latest_step(&ck), Some(30));
}

/// Issue 13: a resume may change the schedule, not the model or the environment.
#[test]
fn resume_refuses_a_different_model_or_environment_and_allows_schedule_changes() {
    one_thread();
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("checkpoint");
    let dot = || Box::new(DotEnv::new(DotKind::Dot, 4));
    let masker = || Box::new(FrameDiff::new(10));
    let mut t = Trainer::new(tiny(25), dot(), masker(), Device::Cpu).unwrap();
    t.run(&mut NullRecorder, Some(&ck), &|| false, &mut |_| {})
        .unwrap();
    let edit = |f: fn(&mut Config)| {
        move |c: &Config| -> mawm_core::Result<Config> {
            let mut c = c.clone();
            f(&mut c);
            Ok(c)
        }
    };
    let e = Trainer::resume_with(
        &ck,
        dot(),
        masker(),
        Device::Cpu,
        edit(|c| c.wm.rssm.deter = 32),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("`wm.rssm.deter`") && e.contains("64") && e.contains("32"),
        "{e}"
    );
    let e = Trainer::resume_with(
        &ck,
        dot(),
        masker(),
        Device::Cpu,
        edit(|c| c.train.seed = 9),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("`train.seed`"), "{e}");
    let scroll = Box::new(DotEnv::new(DotKind::DotScroll, 4));
    let e = Trainer::resume(&ck, scroll, masker(), Device::Cpu, None)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("`id`") && e.contains("dot-scroll"), "{e}");
    let t = Trainer::resume_with(
        &ck,
        dot(),
        masker(),
        Device::Cpu,
        edit(|c| {
            c.train.steps = 40;
            c.train.eval_every = 5;
            c.train.log_every = 3;
        }),
    )
    .unwrap();
    assert_eq!(
        (t.config().train.steps, t.config().train.eval_every),
        (40, 5)
    );
}

/// A Rust environment that misbehaves in one way.
#[derive(Clone, Copy, Debug)]
enum Fault {
    ShortResetFrame,
    ShortStepFrame,
    NanReward,
    InfiniteReward,
    StepError,
    ResetError,
    DeclaresAnotherShape,
}

struct FaultyEnv {
    fault: Fault,
    t: usize,
}

impl Env for FaultyEnv {
    fn action_space(&self) -> ActionSpace {
        ActionSpace::Discrete { n: 2 }
    }
    fn frame_shape(&self) -> [usize; 3] {
        match self.fault {
            Fault::DeclaresAnotherShape => [84, 84, 1],
            _ => mawm_core::env::FRAME_SHAPE,
        }
    }
    fn reset(&mut self, _seed: Option<u64>) -> mawm_core::Result<Vec<u8>> {
        self.t = 0;
        match self.fault {
            Fault::ShortResetFrame => Ok(vec![0; 100]),
            Fault::ResetError => Err(mawm_core::MawmError::Env(
                "the emulator did not start".into(),
            )),
            _ => Ok(vec![0; FRAME_BYTES]),
        }
    }
    fn step(&mut self, _a: &Action) -> mawm_core::Result<Step> {
        self.t += 1;
        let late = self.t >= 5;
        let frame = if late && matches!(self.fault, Fault::ShortStepFrame) {
            vec![0; 64 * 64]
        } else {
            vec![0; FRAME_BYTES]
        };
        let reward = match self.fault {
            Fault::NanReward if late => f32::NAN,
            Fault::InfiniteReward if late => f32::INFINITY,
            _ => 0.0,
        };
        if late && matches!(self.fault, Fault::StepError) {
            return Err(mawm_core::MawmError::Env("lost the simulator".into()));
        }
        Ok(Step {
            frame,
            reward,
            terminated: false,
            truncated: self.t.is_multiple_of(8),
        })
    }
}

/// Issue 13, the bad-input corpus's Rust side: each fault is an error naming it — from
/// `Trainer::new`, from `run` (training) or from an evaluation — never a panic.
#[test]
fn a_misbehaving_rust_env_is_an_error_naming_the_problem() {
    one_thread();
    let cases = [
        (Fault::ShortResetFrame, "100 bytes"),
        (Fault::ShortStepFrame, "4096 bytes"),
        (Fault::NanReward, "non-finite reward (NaN)"),
        (Fault::InfiniteReward, "non-finite reward (inf)"),
        (Fault::StepError, "lost the simulator"),
        (Fault::ResetError, "did not start"),
        (Fault::DeclaresAnotherShape, "[84, 84, 1]"),
    ];
    for (fault, needle) in cases {
        let env = || Box::new(FaultyEnv { fault, t: 0 });
        let msg = match Trainer::new(tiny(30), env(), Box::new(FrameDiff::new(10)), Device::Cpu) {
            Err(e) => e.to_string(),
            Ok(mut t) => t
                .run(&mut NullRecorder, None, &|| false, &mut |_| {})
                .unwrap_err()
                .to_string(),
        };
        assert!(msg.contains(needle), "{fault:?}: {msg}");
        if matches!(fault, Fault::DeclaresAnotherShape) {
            assert!(msg.contains("[64, 64, 3]"), "both shapes: {msg}");
            continue;
        }
        // The same environment in an evaluation.
        let agent = mawm_core::agent::Agent::new(
            &tiny(30),
            &ActionSpace::Discrete { n: 2 },
            Device::Cpu,
            0,
        )
        .unwrap();
        let e = mawm_core::trainer::evaluation::evaluate_agent(
            &agent,
            env().as_mut(),
            1,
            &mut mawm_core::internals::Rng::new(0),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(needle), "{fault:?} in evaluation: {e}");
    }
}
