//! Several Python environments stepped in parallel by subprocess workers
//! (`python/mawm_bridge/vector.py`): each worker process owns one environment with exactly the
//! single-environment protocol, so no GIL is shared between them, and the embedded
//! interpreter releases its GIL while it waits on the workers' pipes.

use mawm_core::env::check_reset_args;
use mawm_core::env::check_step_args;
use mawm_core::env::space::ActionSpace;
use mawm_core::env::Action;
use mawm_core::env::Step;
use mawm_core::env::VecEnv;
use mawm_core::env::FRAME_BYTES;
use mawm_core::MawmError;
use mawm_core::Result;
use pyo3::prelude::*;

use crate::bridge::{bridge_module, env_err, project_python};
use crate::env::{action_space_of, action_to_py, call_json, u8_array};

/// `n` workers running `id`; worker `i` is seeded with `seed + i`.
pub struct PyVecEnv {
    obj: Py<PyAny>,
    space: ActionSpace,
    n: usize,
    id: String,
}

/// Splits a (k, 64, 64, 3) uint8 array into k frames.
fn frames_from(obj: &Bound<'_, PyAny>, k: usize, what: &str) -> Result<Vec<Vec<u8>>> {
    let flat = u8_array(obj, &[k, 64, 64, 3], what)?;
    Ok(flat.chunks(FRAME_BYTES).map(<[u8]>::to_vec).collect())
}

impl PyVecEnv {
    pub fn make(id: &str, n: usize, seed: u64) -> Result<Self> {
        if n == 0 {
            return Err(MawmError::Env(
                "a vector environment needs at least one worker".into(),
            ));
        }
        let python = project_python()?.venv.join("bin").join("python");
        Python::attach(|py| {
            let m = bridge_module(py)?;
            let obj = m
                .getattr("vector")
                .and_then(|v| v.getattr("VectorEnv"))
                .and_then(|c| c.call1((id, n, seed, python.to_string_lossy().to_string())))
                .map_err(|e| env_err(py, &format!("starting {n} workers for `{id}`"), e))?;
            let space = action_space_of(py, &obj)?;
            Ok(Self {
                obj: obj.unbind(),
                space,
                n,
                id: id.to_string(),
            })
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }
}

impl VecEnv for PyVecEnv {
    fn num_envs(&self) -> usize {
        self.n
    }

    fn action_space(&self) -> ActionSpace {
        self.space.clone()
    }

    fn reset(&mut self, which: &[usize], seeds: &[Option<u64>]) -> Result<Vec<Vec<u8>>> {
        check_reset_args(which, seeds, self.n)?;
        let what = format!("{}: reset", self.id);
        Python::attach(|py| {
            let f = self
                .obj
                .bind(py)
                .call_method1("reset", (which.to_vec(), seeds.to_vec()))
                .map_err(|e| env_err(py, &what, e))?;
            frames_from(&f, which.len(), &what)
        })
    }

    fn step(&mut self, actions: &[Action]) -> Result<Vec<Step>> {
        check_step_args(actions, self.n)?;
        let what = format!("{}: step", self.id);
        Python::attach(|py| {
            let acts = actions
                .iter()
                .map(|a| action_to_py(py, a))
                .collect::<PyResult<Vec<_>>>()
                .map_err(|e| env_err(py, &what, e))?;
            let r = self
                .obj
                .bind(py)
                .call_method1("step", (acts,))
                .map_err(|e| env_err(py, &what, e))?;
            let (frames, rewards, terminated, truncated): (
                Bound<'_, PyAny>,
                Vec<f64>,
                Vec<bool>,
                Vec<bool>,
            ) = r.extract().map_err(|e| env_err(py, &what, e))?;
            let frames = frames_from(&frames, self.n, &what)?;
            Ok(frames
                .into_iter()
                .zip(rewards)
                .zip(terminated.into_iter().zip(truncated))
                .map(|((frame, reward), (terminated, truncated))| Step {
                    frame,
                    reward: reward as f32,
                    terminated,
                    truncated,
                })
                .collect())
        })
    }

    fn protocol(&self) -> serde_json::Value {
        call_json(&self.obj, "protocol")
    }
}

impl Drop for PyVecEnv {
    fn drop(&mut self) {
        Python::attach(|py| {
            let _ = self.obj.bind(py).call_method0("close");
        });
    }
}
