//! Bridge overhead: agent steps per second through the Rust bridge vs the same environment
//! stepped in a pure-Python loop inside the embedded interpreter, and MOG2 time per frame.
//!
//! Then collection throughput of `n` subprocess workers ([`PyVecEnv`]) for n = 1, 2, 4
//! (MAWM_BENCH_WORKERS overrides the list, e.g. `1,8`).
//!
//! `cargo bench -p mawm-py --bench bridge` (MAWM_BENCH_STEPS sets the steps per env, 300).

use std::time::Instant;

use mawm_core::env::motion::MotionMasker;
use mawm_core::env::space::ActionSpace;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::env::VecEnv;
use mawm_py::{CvMog2, PyEnv, PyVecEnv};
use pyo3::prelude::*;

fn rust_loop(id: &str, steps: usize) -> (f64, Vec<Vec<u8>>) {
    let mut env = PyEnv::make(id, 0).expect("env");
    let space = env.action_space();
    let mut frames = vec![env.reset(Some(0)).expect("reset")];
    let start = Instant::now();
    for i in 0..steps {
        let a = match &space {
            ActionSpace::Discrete { n } => Action::Discrete(i % n),
            ActionSpace::Continuous { low, .. } => Action::Continuous(vec![0.3; low.len()]),
        };
        let s = env.step(&a).expect("step");
        let last = s.is_last();
        frames.push(s.frame);
        if last {
            frames.push(env.reset(None).expect("reset"));
        }
    }
    (steps as f64 / start.elapsed().as_secs_f64(), frames)
}

/// Agent steps per second summed over `n` workers (each episode end resets that worker).
fn vector_loop(id: &str, n: usize, steps: usize) -> f64 {
    let mut v = PyVecEnv::make(id, n, 0).expect("vector env");
    let space = v.action_space();
    let all: Vec<usize> = (0..n).collect();
    v.reset(&all, &vec![None; n]).expect("reset");
    let start = Instant::now();
    for i in 0..steps {
        let acts: Vec<Action> = (0..n)
            .map(|k| match &space {
                ActionSpace::Discrete { n } => Action::Discrete((i + k) % n),
                ActionSpace::Continuous { low, .. } => Action::Continuous(vec![0.3; low.len()]),
            })
            .collect();
        let out = v.step(&acts).expect("step");
        let done: Vec<usize> = (0..n).filter(|&k| out[k].is_last()).collect();
        if !done.is_empty() {
            v.reset(&done, &vec![None; done.len()]).expect("reset");
        }
    }
    (n * steps) as f64 / start.elapsed().as_secs_f64()
}

fn python_loop(id: &str, steps: usize) -> f64 {
    Python::attach(|py| {
        let code = c"
import time, mawm_bridge
def run(env_id, steps):
    env = mawm_bridge.make(env_id, 0)
    space = env.action_space()
    env.reset(0)
    t = time.perf_counter()
    for i in range(steps):
        a = i % space['n'] if space['kind'] == 'discrete' else [0.3] * len(space['low'])
        f, r, term, trunc = env.step(a)
        if term or trunc:
            env.reset(None)
    return steps / (time.perf_counter() - t)
";
        let m = PyModule::from_code(py, code, c"bench.py", c"bench").expect("code");
        m.getattr("run")
            .and_then(|f| f.call1((id, steps)))
            .and_then(|v| v.extract())
            .expect("python loop")
    })
}

fn main() {
    mawm_py::bridge::init().expect("the Python bridge (run `make setup`)");
    let steps: usize = std::env::var("MAWM_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    for id in ["atari:pong", "dmc:cheetah_run"] {
        let py = python_loop(id, steps);
        let (rs, frames) = rust_loop(id, steps);
        let overhead_us = (1.0 / rs - 1.0 / py) * 1e6;
        println!("{id:>16}: {rs:8.1} agent steps/s through the bridge, {py:8.1} in pure Python (overhead {overhead_us:+.0} µs/step)");
        let mut m = CvMog2::new(Default::default()).expect("mog2");
        m.reset(&frames[0]).expect("reset");
        let start = Instant::now();
        for f in &frames[1..] {
            m.mask(f).expect("mask");
        }
        let per = start.elapsed().as_secs_f64() / (frames.len() - 1) as f64;
        println!(
            "{id:>16}: MOG2 (cv2 through the bridge) {:.3} ms per 64×64 frame",
            per * 1e3
        );
        let mut rust = mawm_core::env::motion::Mog2::new(Default::default());
        rust.reset(&frames[0]).expect("reset");
        let start = Instant::now();
        for f in &frames[1..] {
            rust.mask(f).expect("mask");
        }
        let per = start.elapsed().as_secs_f64() / (frames.len() - 1) as f64;
        println!("{id:>16}: MOG2 (Rust port) {:.3} ms per frame", per * 1e3);
    }
    let workers: Vec<usize> = std::env::var("MAWM_BENCH_WORKERS")
        .ok()
        .map(|s| s.split(',').filter_map(|w| w.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![1, 2, 4]);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!("collection through subprocess workers ({cores} CPU cores):");
    for id in ["atari:pong", "dmc:cheetah_run"] {
        for &n in &workers {
            let fps = vector_loop(id, n, steps);
            println!("{id:>16}: {n:2} workers {fps:8.1} agent steps/s in total");
        }
    }
}
