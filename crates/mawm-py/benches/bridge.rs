//! Bridge overhead: agent steps per second through the Rust bridge vs the same environment
//! stepped in a pure-Python loop inside the embedded interpreter, and MOG2 time per frame.
//!
//! `cargo bench -p mawm-py --bench bridge` (MAWM_BENCH_STEPS sets the steps per env, 300).

use std::time::Instant;

use mawm_core::env::{Action, Env};
use mawm_core::motion::MotionMasker;
use mawm_core::space::ActionSpace;
use mawm_py::{CvMog2, PyEnv};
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
        let mut rust = mawm_core::motion::Mog2::new(Default::default());
        rust.reset(&frames[0]).expect("reset");
        let start = Instant::now();
        for f in &frames[1..] {
            rust.mask(f).expect("mask");
        }
        let per = start.elapsed().as_secs_f64() / (frames.len() - 1) as f64;
        println!("{id:>16}: MOG2 (Rust port) {:.3} ms per frame", per * 1e3);
    }
}
