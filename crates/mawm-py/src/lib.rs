//! # mawm-py
//!
//! The embedded-Python side of mawm. This version only locates the project's venv and starts
//! the interpreter inside it; the Atari / DeepMind Control environments and the MOG2 masker
//! come with the bridge issue.

pub mod venv;

pub use venv::{ProjectPython, PythonError};
