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

/// A `/proc/self/status` memory field (`VmRSS:`, `VmHWM:`) in MiB; `None` without /proc.
pub fn proc_status_mib(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
