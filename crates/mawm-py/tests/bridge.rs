//! The Python bridge against the real packages of the project venv.

use mawm_core::env::motion::MotionMasker;
use mawm_core::env::space::ActionSpace;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::env::VecEnv;
use mawm_core::env::FRAME_BYTES;
use mawm_py::masker::CvMog2Config;
use mawm_py::{CvMog2, PyEnv, PyVecEnv};
use pyo3::prelude::*;

fn run_episode_steps(env: &mut PyEnv, steps: usize) -> Vec<Vec<u8>> {
    let mut frames = vec![env.reset(Some(7)).unwrap()];
    for i in 0..steps {
        let a = match env.action_space() {
            ActionSpace::Discrete { n } => Action::Discrete(i % n),
            ActionSpace::Continuous { low, .. } => {
                Action::Continuous(vec![((i % 3) as f32 - 1.0) * 0.5; low.len()])
            }
        };
        let s = env.step(&a).unwrap();
        assert_eq!(s.frame.len(), FRAME_BYTES);
        assert!(s.reward.is_finite());
        let last = s.is_last();
        frames.push(s.frame);
        if last {
            break;
        }
    }
    frames
}

#[test]
fn atari_reset_and_step_for_two_games() {
    for (id, n) in [("atari:pong", 6), ("ALE/Breakout-v5", 4)] {
        let mut env = PyEnv::make(id, 0).unwrap();
        assert_eq!(
            env.action_space(),
            ActionSpace::Discrete { n },
            "{id} minimal action set"
        );
        let frames = run_episode_steps(&mut env, 30);
        assert_eq!(frames.len(), 31);
        assert!(
            frames.iter().any(|f| f != &frames[0]),
            "{id}: the screen never changed"
        );
        let p = env.protocol();
        assert_eq!(p["sticky_action_probability"], 0.0, "{p}");
        assert_eq!(p["frameskip"], 1);
        assert_eq!(p["action_repeat"], 4);
        assert_eq!(p["max_agent_steps"], 27000);
        assert!(p["ale_py"].as_str().unwrap().starts_with("0.12"));
    }
}

#[test]
fn same_seed_same_atari_frames() {
    let a = run_episode_steps(&mut PyEnv::make("atari:breakout", 3).unwrap(), 20);
    let b = run_episode_steps(&mut PyEnv::make("atari:breakout", 3).unwrap(), 20);
    assert_eq!(a, b);
}

#[test]
fn dmc_reset_and_step_for_two_tasks() {
    for (id, dim) in [("dmc:cheetah_run", 6), ("dmc:walker_walk", 6)] {
        let mut env = PyEnv::make(id, 0).unwrap();
        match env.action_space() {
            ActionSpace::Continuous { low, high } => {
                assert_eq!(low.len(), dim);
                assert!(low.iter().all(|&l| l == -1.0) && high.iter().all(|&h| h == 1.0));
            }
            s => panic!("{id}: {s:?}"),
        }
        let frames = run_episode_steps(&mut env, 5);
        assert_eq!(frames.len(), 6);
        assert!(
            frames.iter().any(|f| f.iter().any(|&v| v > 0)),
            "{id}: black frames (rendering failed?)"
        );
        let p = env.protocol();
        assert_eq!(p["action_repeat"], 2);
        assert_eq!(p["camera"], 0);
    }
}

/// Rewards of `steps` steps of `env` (reset with seed 7, fixed actions), and its frames.
fn rewards_and_frames(env: &mut PyEnv, steps: usize) -> (Vec<f32>, Vec<Vec<u8>>) {
    let mut frames = vec![env.reset(Some(7)).unwrap()];
    let mut rewards = Vec::new();
    for i in 0..steps {
        let s = env
            .step(&Action::Continuous(vec![(i as f32 * 0.7).sin()]))
            .unwrap();
        rewards.push(s.reward);
        frames.push(s.frame);
    }
    (rewards, frames)
}

#[test]
fn dmc_shifts_change_the_pixels_not_the_dynamics() {
    let (clean_r, clean_f) =
        rewards_and_frames(&mut PyEnv::make("dmc:cartpole_swingup", 0).unwrap(), 30);
    // Every shift the registry says DeepMind Control takes (the bridge's MODES must match).
    let modes = mawm_core::env::shift::Shift::of("dmc:cartpole_swingup");
    assert_eq!(modes.len(), 6, "{modes:?}");
    for mode in modes.iter().map(|s| s.name()) {
        let id = format!("dmc:cartpole_swingup@{mode}");
        let mut env = PyEnv::make(&id, 0).unwrap();
        assert_eq!(env.protocol()["shift"]["name"], mode);
        let (r, f) = rewards_and_frames(&mut env, 30);
        assert_eq!(r, clean_r, "{id}: the same rewards");
        assert!(
            f.iter().zip(&clean_f).all(|(a, b)| a != b),
            "{id}: other pixels"
        );
        // The same environment seed draws the same colour sets.
        let (_, again) = rewards_and_frames(&mut PyEnv::make(&id, 0).unwrap(), 2);
        assert_eq!(again[..], f[..3], "{id}: reproducible");
        if mode.contains("moving_bg") {
            // The background moves where the clean sky stands still.
            let moved = |a: &[u8], b: &[u8]| a.iter().zip(b).filter(|(x, y)| x != y).count();
            assert!(
                moved(&f[5], &f[6]) > 4 * moved(&clean_f[5], &clean_f[6]),
                "{id}: a moving background"
            );
        }
    }
    let e = PyEnv::make("dmc:cartpole_swingup@sepia", 0)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("sepia") && e.contains("color_easy"), "{e}");
}

#[test]
fn unknown_ids_list_the_valid_names() {
    let e = PyEnv::make("atari:notagame", 0).err().unwrap().to_string();
    assert!(e.contains("Pong") && e.contains("Breakout"), "{e}");
    let e = PyEnv::make("dmc:cheetah_fly", 0).err().unwrap().to_string();
    assert!(e.contains("cheetah_run"), "{e}");
    let e = PyEnv::make("nonsense", 0).err().unwrap().to_string();
    assert!(e.contains("atari:"), "{e}");
}

#[test]
fn python_exceptions_carry_their_traceback() {
    let mut env = PyEnv::make("gym:CartPole-v1", 0).unwrap();
    env.reset(Some(0)).unwrap();
    let e = env.step(&Action::Discrete(7)).err().unwrap().to_string();
    assert!(
        e.contains("step") && e.contains("Traceback") || e.contains("File \""),
        "{e}"
    );
}

#[test]
fn masks_are_bit_identical_to_cv2_in_python() {
    let mut env = PyEnv::make("atari:breakout", 1).unwrap();
    let frames = run_episode_steps(&mut env, 40);
    let mut m = CvMog2::new(CvMog2Config::default()).unwrap();
    m.reset(&frames[0]).unwrap();
    let ours: Vec<Vec<u8>> = frames[1..].iter().map(|f| m.mask(f).unwrap()).collect();
    // The same sequence straight through cv2 in the embedded interpreter.
    let direct: Vec<Vec<u8>> = Python::attach(|py| {
        let code = c"
import cv2, numpy as np
def masks(frames):
    sub = cv2.createBackgroundSubtractorMOG2(history=500, varThreshold=16, detectShadows=False)
    out = []
    for i, f in enumerate(frames):
        a = np.frombuffer(f, dtype=np.uint8).reshape(64, 64, 3)
        r = sub.apply(a)
        if i > 0:
            out.append(bytes((r == 255).astype(np.uint8).ravel()))
    return out
";
        let module = PyModule::from_code(py, code, c"direct.py", c"direct").unwrap();
        let py_frames: Vec<Bound<'_, pyo3::types::PyBytes>> = frames
            .iter()
            .map(|f| pyo3::types::PyBytes::new(py, f))
            .collect();
        module
            .getattr("masks")
            .unwrap()
            .call1((py_frames,))
            .unwrap()
            .extract()
            .unwrap()
    });
    assert_eq!(ours.len(), direct.len());
    assert!(
        ours.iter().zip(&direct).all(|(a, b)| a == b),
        "bridge masks differ from cv2's"
    );
    assert!(
        ours.iter().any(|m| m.contains(&1)),
        "Breakout's ball/paddle should move"
    );
}

#[test]
fn static_scene_is_empty_and_a_moving_square_is_marked() {
    let bg: Vec<u8> = (0..FRAME_BYTES)
        .map(|i| (40 + (i * 7) % 30) as u8)
        .collect();
    let with_square = |x: usize| {
        let mut f = bg.clone();
        for r in 20..24 {
            for c in x..x + 4 {
                f[3 * (r * 64 + c)..3 * (r * 64 + c) + 3].copy_from_slice(&[250, 250, 250]);
            }
        }
        f
    };
    let mut m = CvMog2::new(CvMog2Config::default()).unwrap();
    m.reset(&bg).unwrap();
    for _ in 0..5 {
        assert!(
            m.mask(&bg).unwrap().iter().all(|&v| v == 0),
            "static scene must give empty masks"
        );
    }
    let mut last = vec![];
    for x in 5..25 {
        last = m.mask(&with_square(x)).unwrap();
    }
    let on: usize = (20..24)
        .flat_map(|r| (24..28).map(move |c| r * 64 + c))
        .map(|p| last[p] as usize)
        .sum();
    assert_eq!(on, 16, "every pixel of the square is foreground");
    assert!(m.describe()["opencv"].is_string());
}

#[test]
fn short_training_runs_on_atari_and_dmc() {
    use mawm_core::config::Config;
    use mawm_core::config::Preset;
    use mawm_core::trainer::recorder::MemoryRecorder;
    use mawm_core::trainer::Trainer;
    for id in ["atari:pong", "dmc:cartpole_swingup"] {
        let mut cfg = Config::preset(Preset::Tiny);
        cfg.train.steps = 200;
        cfg.train.batch_size = 4;
        cfg.train.batch_length = 8;
        cfg.train.prefill = 100;
        cfg.train.pretrain = 5;
        cfg.train.updates_per_step = 0.25;
        cfg.train.eval_every = 0;
        cfg.train.log_every = 50;
        cfg.train.image_clip = 0;
        let env = PyEnv::make(id, 0).unwrap();
        let masker = CvMog2::new(CvMog2Config::default()).unwrap();
        let mut t = Trainer::new(cfg, Box::new(env), Box::new(masker), tch::Device::Cpu).unwrap();
        let mut rec = MemoryRecorder::default();
        let s = t.run(&mut rec, None, &|| false, &mut |_| {}).unwrap();
        assert_eq!(s.counters.env_steps, 200, "{id}");
        assert_eq!(s.counters.updates, 5 + 25, "{id}");
        let losses = rec.series("train/world_model", "loss");
        assert!(
            !losses.is_empty() && losses.iter().all(|(_, v)| v.is_finite()),
            "{id}: {losses:?}"
        );
        assert!(
            t.env_protocol()["id"]
                .as_str()
                .unwrap()
                .starts_with(id.split(':').next().unwrap()),
            "{id}"
        );
    }
}

#[test]
fn rust_mog2_port_agrees_with_opencv() {
    // Spec §2.4: a native port is checked against OpenCV by agreement rate, not equality.
    let mut env = PyEnv::make("atari:breakout", 2).unwrap();
    let frames = run_episode_steps(&mut env, 60);
    let mut cv = CvMog2::new(CvMog2Config::default()).unwrap();
    let mut rs = mawm_core::env::motion::Mog2::new(Default::default());
    cv.reset(&frames[0]).unwrap();
    rs.reset(&frames[0]).unwrap();
    let (mut same, mut total, mut fg_cv, mut fg_both) = (0usize, 0usize, 0usize, 0usize);
    for f in &frames[1..] {
        let (a, b) = (cv.mask(f).unwrap(), rs.mask(f).unwrap());
        for (x, y) in a.iter().zip(&b) {
            same += (x == y) as usize;
            total += 1;
            fg_cv += *x as usize;
            fg_both += (*x == 1 && *y == 1) as usize;
        }
    }
    let agreement = same as f64 / total as f64;
    let recall = fg_both as f64 / fg_cv.max(1) as f64;
    eprintln!(
        "Rust MOG2 vs OpenCV: pixel agreement {agreement:.5}, OpenCV-foreground recall {recall:.3}"
    );
    assert!(agreement > 0.99, "{agreement}");
    assert!(recall > 0.8, "{recall}");
}

/// Subprocess workers keep the single-environment protocol: worker i (seed s + i) produces
/// exactly the frames and rewards of a `PyEnv` seeded s + i, for Atari and DMC; errors inside a
/// worker come back with its traceback.
#[test]
fn vector_env_workers_match_single_envs() {
    for (id, steps) in [("atari:breakout", 25), ("dmc:cartpole_swingup", 10)] {
        let n = 2;
        let mut v = PyVecEnv::make(id, n, 5).unwrap();
        assert_eq!(v.num_envs(), n);
        assert_eq!(v.protocol()["workers"], 2, "{}", v.protocol());
        let mut singles: Vec<PyEnv> = (0..n)
            .map(|i| PyEnv::make(id, 5 + i as u64).unwrap())
            .collect();
        assert_eq!(v.action_space(), singles[0].action_space());
        let seeds: Vec<Option<u64>> = (0..n).map(|i| Some(11 + i as u64)).collect();
        let first = v.reset(&[0, 1], &seeds).unwrap();
        for i in 0..n {
            assert_eq!(
                first[i],
                singles[i].reset(seeds[i]).unwrap(),
                "{id} reset {i}"
            );
        }
        for t in 0..steps {
            let acts: Vec<Action> = (0..n)
                .map(|i| match v.action_space() {
                    ActionSpace::Discrete { n } => Action::Discrete((t + i) % n),
                    ActionSpace::Continuous { low, .. } => {
                        Action::Continuous(vec![((t + i) % 3) as f32 - 1.0; low.len()])
                    }
                })
                .collect();
            let steps = v.step(&acts).unwrap();
            for i in 0..n {
                let s = singles[i].step(&acts[i]).unwrap();
                assert_eq!(steps[i].frame, s.frame, "{id} step {t} env {i}");
                assert_eq!(steps[i].reward, s.reward);
                assert_eq!(
                    (steps[i].terminated, steps[i].truncated),
                    (s.terminated, s.truncated)
                );
            }
        }
    }
    let mut v = PyVecEnv::make("gym:CartPole-v1", 2, 0).unwrap();
    v.reset(&[0, 1], &[Some(0), Some(1)]).unwrap();
    let e = v
        .step(&[Action::Discrete(0), Action::Discrete(7)])
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("worker 1") && e.contains("Traceback"), "{e}");
    assert!(v.step(&[Action::Discrete(0)]).is_err());
    let e = PyVecEnv::make("atari:nosuchgame", 1, 0)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("Pong"), "{e}");
}
