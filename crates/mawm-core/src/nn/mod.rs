//! TODO doc

pub(crate) mod dist;
pub(crate) mod finite;
pub(crate) mod kernels;
pub(crate) mod layers;
pub(crate) mod split_linear;
pub mod twohot;
