//! The `mawm` facade: re-exports [`mawm_core`] and holds the end-to-end tests in `tests/`.
pub use mawm_core::*;
