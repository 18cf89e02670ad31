//! `mawm bench …`: what a feature or an update costs, printed as numbers.
//!
//! - [`logging`]: the same seeded run with and without the MCAP log;
//! - [`update`]: one training update (world model, actor-critic, both) and one acting step,
//!   with FLOPs from the layer shapes, achieved GFLOP/s against this machine's matmul rate,
//!   and peak memory;
//! - [`checkpoint`]: checkpoints of a large replay (first, incremental, read back);
//! - [`soak`]: a training SIGKILLed at random moments and resumed each time;
//! - [`memory`]: resident memory over a long run, against what the replay allocates.

pub mod checkpoint;
pub mod logging;
pub mod memory;
pub mod soak;
pub mod update;

pub use logging::logging;
