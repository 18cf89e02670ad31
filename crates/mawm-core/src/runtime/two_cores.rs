//! Two independent pieces of work on two cores at once, where the update has them (the world
//! model's two predictors, imagination's two halves of rows, the acting step's split layers).
//! With the `cpu-kernels` feature it is `mawm_kernels::two_cores`; without it both pieces run in
//! turn on the calling thread (the same results).

#[cfg(feature = "cpu-kernels")]
pub(crate) use mawm_kernels::two_cores::{available, join};

/// Always `false`: this build has no two-core glue.
#[cfg(not(feature = "cpu-kernels"))]
pub(crate) fn available() -> bool {
    false
}

/// Runs `a`, then `b`, on the calling thread.
///
/// # Safety
/// None needed here; the signature is that of the two-core version, whose callers promise
/// that what the pieces share may be read from two threads at once.
#[cfg(not(feature = "cpu-kernels"))]
pub(crate) unsafe fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA,
    B: FnOnce() -> RB,
{
    let ra = a();
    (ra, b())
}
