//! # mawm-py
//!
//! The embedded-Python bridge of mawm: Atari 100k (gymnasium + ale-py), DeepMind Control
//! (dm_control) and generic gymnasium environments as [`mawm_core::env::Env`]s ([`PyEnv`]), and
//! OpenCV's MOG2 background subtractor as a [`mawm_core::env::motion::MotionMasker`] ([`CvMog2`]).
//!
//! The interpreter is the one linked into the binary (the project venv's base Python); on first
//! use [`bridge::init`] finds the project's venv, adds its site-packages, selects headless
//! MuJoCo rendering, and imports the `mawm_bridge` package from `python/`. Frames cross as numpy
//! arrays with one copy; torch is never imported in the embedded interpreter.
//!
//! ```no_run
//! use mawm_core::env::Env;
//! let mut env = mawm_py::PyEnv::make("atari:pong", 0)?;
//! let frame = env.reset(Some(1))?;
//! assert_eq!(frame.len(), 64 * 64 * 3);
//! # Ok::<(), mawm_core::MawmError>(())
//! ```

pub mod bridge;
pub mod env;
pub mod masker;
pub mod vec_env;
pub mod venv;

pub use env::PyEnv;
pub use masker::CvMog2;
pub use vec_env::PyVecEnv;
pub use venv::{ProjectPython, PythonError};
