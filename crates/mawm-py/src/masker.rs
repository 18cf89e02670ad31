//! OpenCV's MOG2 through the bridge: the paper's motion masks.

use mawm_core::env::check_frame;
use mawm_core::env::motion::MotionMasker;
use mawm_core::env::motion::MASK_PIXELS;
use mawm_core::env::FRAME_SIDE;
use mawm_core::MawmError;
use mawm_core::Result;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::bridge::{bridge_module, env_err, init};
use crate::env::call_json;

/// MOG2 settings (OpenCV defaults; shadows treated as background).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CvMog2Config {
    pub history: u32,
    pub var_threshold: f64,
    /// With shadow detection on, shadow pixels (127) still count as background.
    pub detect_shadows: bool,
}

impl Default for CvMog2Config {
    fn default() -> Self {
        Self {
            history: 500,
            var_threshold: 16.0,
            detect_shadows: false,
        }
    }
}

/// `cv2.createBackgroundSubtractorMOG2`, one model per episode.
pub struct CvMog2 {
    obj: Py<PyAny>,
}

fn to_numpy<'py>(py: Python<'py>, frame: &[u8]) -> Result<Bound<'py, PyAny>> {
    let s = FRAME_SIDE;
    let a = PyArray1::from_slice(py, frame)
        .reshape([s, s, 3])
        .map_err(|e| env_err(py, "frame to numpy", e))?;
    Ok(a.into_any())
}

impl CvMog2 {
    pub fn new(cfg: CvMog2Config) -> Result<Self> {
        init()?;
        Python::attach(|py| {
            let m = bridge_module(py)?;
            let obj = m
                .getattr("Mog2Masker")
                .and_then(|c| c.call1((cfg.history, cfg.var_threshold, cfg.detect_shadows)))
                .map_err(|e| env_err(py, "creating the MOG2 masker", e))?;
            Ok(Self { obj: obj.unbind() })
        })
    }
}

impl MotionMasker for CvMog2 {
    fn reset(&mut self, first: &[u8]) -> Result<()> {
        check_frame(first)?;
        Python::attach(|py| {
            let f = to_numpy(py, first)?;
            self.obj
                .bind(py)
                .call_method1("reset", (f,))
                .map_err(|e| env_err(py, "MOG2 reset", e))?;
            Ok(())
        })
    }

    fn mask(&mut self, frame: &[u8]) -> Result<Vec<u8>> {
        check_frame(frame)?;
        Python::attach(|py| {
            let f = to_numpy(py, frame)?;
            let m = self
                .obj
                .bind(py)
                .call_method1("mask", (f,))
                .map_err(|e| env_err(py, "MOG2 mask", e))?;
            let arr = m
                .cast::<PyArray2<u8>>()
                .map_err(|_| MawmError::Env("MOG2 mask: expected a uint8 (64, 64) array".into()))?;
            if arr.shape() != [FRAME_SIDE, FRAME_SIDE] {
                return Err(MawmError::Env(format!(
                    "MOG2 mask has shape {:?}",
                    arr.shape()
                )));
            }
            let v = arr
                .readonly()
                .as_slice()
                .map(|s| s.to_vec())
                .map_err(|e| MawmError::Env(format!("MOG2 mask: {e}")))?;
            debug_assert_eq!(v.len(), MASK_PIXELS);
            Ok(v)
        })
    }

    fn describe(&self) -> serde_json::Value {
        call_json(&self.obj, "describe")
    }
}
