//! Interpreter start-up and the one place Python errors become core errors.

use std::sync::OnceLock;

use mawm_core::MawmError;
use pyo3::prelude::*;
use pyo3::types::PyTracebackMethods;

use crate::venv::ProjectPython;

static READY: OnceLock<Result<ProjectPython, String>> = OnceLock::new();

/// Starts the embedded interpreter inside the project's venv and imports `mawm_bridge`.
/// Idempotent; the first failure is remembered and returned again.
pub fn init() -> Result<(), MawmError> {
    READY
        .get_or_init(|| {
            // Headless MuJoCo by default; must be set before dm_control is first imported.
            if std::env::var_os("MUJOCO_GL").is_none() {
                // SAFETY: called once, before the interpreter (or any thread of ours) reads the
                // environment.
                unsafe { std::env::set_var("MUJOCO_GL", "egl") };
            }
            let pp = ProjectPython::locate().map_err(|e| e.to_string())?;
            Python::attach(|py| -> Result<ProjectPython, String> {
                pp.activate(py).map_err(|e| e.to_string())?;
                let m = py.import("mawm_bridge").map_err(|e| {
                    format!(
                        "cannot import the mawm_bridge package from the venv {} ({}). Run `make setup` (it installs python/ into the venv)",
                        pp.venv.display(),
                        format_err(py, &e)
                    )
                })?;
                let _ = m;
                Ok(pp)
            })
        })
        .as_ref()
        .map(|_| ())
        .map_err(|e| MawmError::Env(format!("Python bridge: {e}")))
}

/// The venv the bridge runs in (after [`init`]).
pub fn project_python() -> Result<ProjectPython, MawmError> {
    init()?;
    match READY.get() {
        Some(Ok(pp)) => Ok(pp.clone()),
        _ => Err(MawmError::Env("Python bridge is not initialised".into())),
    }
}

/// "Type: message" plus the Python traceback, for error messages.
pub fn format_err(py: Python<'_>, e: &PyErr) -> String {
    let mut s = format!(
        "{}: {}",
        e.get_type(py)
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "Exception".into()),
        e.value(py)
    );
    if let Some(tb) = e.traceback(py) {
        if let Ok(t) = tb.format() {
            s.push('\n');
            s.push_str(t.trim_end());
        }
    }
    s
}

/// The imported `mawm_bridge` package (after [`init`]).
pub fn bridge_module(py: Python<'_>) -> Result<Bound<'_, PyModule>, MawmError> {
    py.import("mawm_bridge")
        .map_err(|e| env_err(py, "importing mawm_bridge", e))
}

/// Maps a Python exception to the core error type, keeping the traceback.
pub fn env_err(py: Python<'_>, what: &str, e: PyErr) -> MawmError {
    MawmError::Env(format!("{what}: Python raised {}", format_err(py, &e)))
}

/// The checks of `mawm doctor` that run in the interpreter (`mawm_bridge.doctor.checks`), as
/// JSON: a list of {name, ok, detail, fix, required}.
pub fn call_doctor(project_root: &str) -> Result<serde_json::Value, MawmError> {
    init()?;
    Python::attach(|py| {
        let m = py
            .import("mawm_bridge.doctor")
            .map_err(|e| env_err(py, "importing mawm_bridge.doctor", e))?;
        let r = m
            .call_method1("checks", (project_root,))
            .map_err(|e| env_err(py, "mawm_bridge.doctor.checks", e))?;
        crate::env::to_json(py, &r)
    })
}
