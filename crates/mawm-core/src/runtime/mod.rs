//! Process-wide settings that decide how fast an update runs on a CPU, chosen by measurement
//! (`mawm bench update`; the numbers are in `docs/speed.md`):
//!
//! - [`tune_allocator`]: glibc returns every freed block above 32 MiB (its default mmap
//!   threshold grows only up to that) and trims the heap top, so each update's large activation
//!   tensors are fresh mappings whose pages fault in again on first touch (kernel page-fault
//!   time was a visible share of a `tiny` update). Raising the mmap threshold keeps that memory
//!   in the process for reuse. Trimming is off altogether: a `paper` update's heap rises and
//!   falls by more than a GiB, so even a large trim threshold gives it back to the OS every
//!   world-model step, to be faulted in again; the heap now stays at the update's high-water
//!   mark, which the peak RSS already counts.
//! - [`cpu_threads`]: libtorch's intra-op threads for a preset's sizes.
//!
//! [`crate::trainer::Trainer::new`] applies the allocator setting; the `mawm` binary applies both
//! ([`tune_process`]); an embedder that builds an [`crate::agent::Agent`] directly can call either.

pub(crate) mod device;

pub use device::DeviceSpec;
pub use speed_paths::SpeedPath;
pub(crate) mod inference;
pub(crate) mod readback;
pub mod speed_paths;
pub(crate) mod two_cores;

use std::sync::OnceLock;

use tch::Device;

/// Blocks up to this size come from the heap, not from their own mapping.
pub const MMAP_THRESHOLD: usize = 256 << 20;
/// `M_TRIM_THRESHOLD` value that glibc's `mallopt` documents as "never trim the heap top".
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_NEVER: libc::c_int = -1;

/// Raises glibc's mmap threshold and turns its heap trimming off, once per process (no-op
/// elsewhere). Returns whether the allocator accepted the settings.
pub fn tune_allocator() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            // SAFETY: mallopt only adjusts allocator parameters; glibc serialises it with
            // allocations internally.
            let (a, b) = unsafe {
                (
                    libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD as libc::c_int),
                    libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_NEVER),
                )
            };
            a == 1 && b == 1
        }
        #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
        {
            false
        }
    })
}

/// libtorch intra-op threads for a CPU run: `MAWM_THREADS` if set, else one per core (the
/// update's convolutions and large element-wise ops split well over cores). `None` for a GPU, where libtorch's choice stands.
pub fn cpu_threads(device: Device) -> Option<i32> {
    if device != Device::Cpu {
        return None;
    }
    if let Some(n) = std::env::var("MAWM_THREADS")
        .ok()
        .and_then(|v| v.trim().parse::<i32>().ok())
        .filter(|n| *n > 0)
    {
        return Some(n);
    }
    std::thread::available_parallelism()
        .ok()
        .map(|n| n.get() as i32)
}

/// Sets the calling thread's libtorch intra-op threads to `n`, for good. ATen gives each thread
/// its count lazily, at the thread's first parallel op, from a process-wide value that the last
/// `set_num_threads` on *any* thread stored; a thread that sets its count before that first op
/// can have it reset to another thread's choice. Reading the count first does this thread's
/// initialisation, so the count set after it stays (tests that run side by side with different
/// counts depend on this).
pub fn set_threads(n: i32) {
    let _ = tch::get_num_threads();
    tch::set_num_threads(n);
}

/// [`tune_allocator`], then the thread count of [`cpu_threads`]. For programs that own the
/// process (the CLI, benchmarks); a library caller that manages threads itself calls
/// [`tune_allocator`] only.
pub fn tune_process(device: Device) {
    tune_allocator();
    if let Some(n) = cpu_threads(device) {
        if tch::get_num_threads() != n {
            set_threads(n);
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_accepts_the_thresholds() {
        assert!(super::tune_allocator());
        assert!(super::tune_allocator(), "idempotent");
    }
}
