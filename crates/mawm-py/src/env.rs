//! Python-backed environments implementing the core [`Env`] trait.

use mawm_core::env::space::ActionSpace;
use mawm_core::env::Action;
use mawm_core::env::Env;
use mawm_core::env::Step;
use mawm_core::env::FRAME_BYTES;
use mawm_core::MawmError;
use mawm_core::Result;
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::bridge::{bridge_module, env_err, init};

/// An environment object of the `mawm_bridge` Python package (Atari, DMC or gymnasium).
pub struct PyEnv {
    obj: Py<PyAny>,
    space: ActionSpace,
    id: String,
}

/// Copies a uint8 numpy array of exactly `shape` (the only copy on the way in).
pub(crate) fn u8_array(obj: &Bound<'_, PyAny>, shape: &[usize], what: &str) -> Result<Vec<u8>> {
    let arr = obj.cast::<PyArrayDyn<u8>>().map_err(|_| {
        MawmError::Env(format!("{what}: expected a uint8 array of shape {shape:?}"))
    })?;
    if arr.shape() != shape {
        return Err(MawmError::Env(format!(
            "{what}: array has shape {:?}, expected {shape:?}",
            arr.shape()
        )));
    }
    let ro = arr.readonly();
    Ok(match ro.as_slice() {
        Ok(s) => s.to_vec(),
        Err(_) => ro.as_array().iter().copied().collect(),
    })
}

/// Copies one (64, 64, 3) frame.
pub(crate) fn frame_from(obj: &Bound<'_, PyAny>, what: &str) -> Result<Vec<u8>> {
    let v = u8_array(obj, &[64, 64, 3], what)?;
    debug_assert_eq!(v.len(), FRAME_BYTES);
    Ok(v)
}

/// An action as the Python side takes it: an int, or a list of floats.
pub(crate) fn action_to_py<'py>(py: Python<'py>, a: &Action) -> PyResult<Bound<'py, PyAny>> {
    Ok(match a {
        Action::Discrete(i) => i.into_pyobject(py)?.into_any(),
        Action::Continuous(v) => v.clone().into_pyobject(py)?.into_any(),
    })
}

/// Reads the `action_space()` description of a `mawm_bridge` environment object.
pub(crate) fn action_space_of(py: Python<'_>, obj: &Bound<'_, PyAny>) -> Result<ActionSpace> {
    let err = |e| env_err(py, "action_space", e);
    let space = obj.call_method0("action_space").map_err(err)?;
    let kind: String = space
        .get_item("kind")
        .and_then(|k| k.extract())
        .map_err(err)?;
    Ok(match kind.as_str() {
        "discrete" => ActionSpace::Discrete {
            n: space.get_item("n").and_then(|n| n.extract()).map_err(err)?,
        },
        _ => ActionSpace::Continuous {
            low: space
                .get_item("low")
                .and_then(|n| n.extract())
                .map_err(err)?,
            high: space
                .get_item("high")
                .and_then(|n| n.extract())
                .map_err(err)?,
        },
    })
}

impl PyEnv {
    /// Builds `id` (`atari:pong`, `ALE/Pong-v5`, `dmc:cheetah_run`, `gym:CartPole-v1`) seeded
    /// with `seed`. Unknown ids fail with the list of valid names.
    pub fn make(id: &str, seed: u64) -> Result<Self> {
        init()?;
        Python::attach(|py| {
            let m = bridge_module(py)?;
            let obj = m
                .call_method1("make", (id, seed))
                .map_err(|e| env_err(py, &format!("creating environment `{id}`"), e))?;
            let space = action_space_of(py, &obj)?;
            Ok(Self {
                obj: obj.unbind(),
                space,
                id: id.to_string(),
            })
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    /// The ids the Python side knows (Atari 100k games and DMC tasks).
    pub fn list() -> Result<serde_json::Value> {
        init()?;
        Python::attach(|py| {
            let m = bridge_module(py)?;
            let v = m
                .call_method0("list_envs")
                .map_err(|e| env_err(py, "list_envs", e))?;
            to_json(py, &v)
        })
    }
}

/// Calls a no-argument method and returns its result as JSON (`null` on any failure: used for
/// descriptions that go into logs).
pub(crate) fn call_json(obj: &Py<PyAny>, method: &str) -> serde_json::Value {
    Python::attach(|py| {
        obj.bind(py)
            .call_method0(method)
            .ok()
            .and_then(|v| to_json(py, &v).ok())
            .unwrap_or(serde_json::Value::Null)
    })
}

pub(crate) fn to_json(py: Python<'_>, v: &Bound<'_, PyAny>) -> Result<serde_json::Value> {
    let json = py
        .import("json")
        .map_err(|e| env_err(py, "import json", e))?;
    let s: String = json
        .call_method1("dumps", (v,))
        .and_then(|s| s.extract())
        .map_err(|e| env_err(py, "json.dumps", e))?;
    Ok(serde_json::from_str(&s)?)
}

impl Env for PyEnv {
    fn action_space(&self) -> ActionSpace {
        self.space.clone()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<u8>> {
        Python::attach(|py| {
            let f = self
                .obj
                .bind(py)
                .call_method1("reset", (seed,))
                .map_err(|e| env_err(py, &format!("{}: reset", self.id), e))?;
            frame_from(&f, &format!("{}: reset", self.id))
        })
    }

    fn step(&mut self, action: &Action) -> Result<Step> {
        Python::attach(|py| {
            let o = self.obj.bind(py);
            let r = action_to_py(py, action)
                .and_then(|a| o.call_method1("step", (a,)))
                .map_err(|e| env_err(py, &format!("{}: step", self.id), e))?;
            let (frame, reward, terminated, truncated): (Bound<'_, PyAny>, f64, bool, bool) = r
                .extract()
                .map_err(|e| env_err(py, &format!("{}: step result", self.id), e))?;
            Ok(Step {
                frame: frame_from(&frame, &format!("{}: step", self.id))?,
                reward: reward as f32,
                terminated,
                truncated,
            })
        })
    }

    fn protocol(&self) -> serde_json::Value {
        call_json(&self.obj, "protocol")
    }
}
