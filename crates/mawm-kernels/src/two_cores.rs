//! Two independent pieces of work on two cores at once (`csrc/two_cores.cpp`).
//!
//! At the CPU presets much of an update is made of ops too small for ATen to split well over
//! two threads (and the rest of it runs on one), so the second core spends much of a step
//! waiting. Where two pieces of work do not depend on each other — the world model's video and
//! motion predictors, forward and backward — [`join`] runs each on its own core, each
//! single-threaded inside. Which core runs which piece is fixed, and neither reads what the
//! other writes, so the result does not depend on timing: same-seed runs stay identical.

use std::panic::{catch_unwind, AssertUnwindSafe};

/// Whether [`join`] would run its two pieces at once: a build with the kernels' glue and
/// exactly two intra-op threads (with more, one piece per thread would leave cores idle that
/// ATen's intra-op threads use; this split is for two-core machines).
pub fn available() -> bool {
    cfg!(mawm_kernels) && tch::get_num_threads() == 2
}

/// A piece of work and, once it has run, its result or its panic.
struct Task<F, R> {
    work: Option<F>,
    result: Option<std::thread::Result<R>>,
}

/// Runs the task behind `data` (a `Task<F, R>`); never unwinds into C.
#[cfg(mawm_kernels)]
extern "C" fn run_task<F: FnOnce() -> R, R>(data: *mut std::ffi::c_void) {
    // SAFETY: `join` passes a pointer to a live `Task<F, R>` that only this call touches.
    let task = unsafe { &mut *(data as *mut Task<F, R>) };
    if let Some(work) = task.work.take() {
        task.result = Some(catch_unwind(AssertUnwindSafe(work)));
    }
}

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_two_cores(
        run_first: extern "C" fn(*mut std::ffi::c_void),
        first: *mut std::ffi::c_void,
        run_second: extern "C" fn(*mut std::ffi::c_void),
        second: *mut std::ffi::c_void,
    );
}

/// Runs `a` on the calling thread and `b` on a second core at the same time (or both in turn
/// on this thread where only one is available), and returns both results; a panic in either is
/// resumed here after both have finished.
///
/// # Safety
/// `b` may run on another thread while `a` runs, though neither needs to be `Send`: the caller
/// promises that what they share is safe to use from two threads at once — tensors and modules
/// only read (libtorch tensors may be read concurrently; their reference counts are atomic),
/// each piece with its own outputs, and no `Rc`, `RefCell` or the like.
pub unsafe fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA,
    B: FnOnce() -> RB,
{
    let mut ta = Task {
        work: Some(a),
        result: None,
    };
    let mut tb = Task {
        work: Some(b),
        result: None,
    };
    #[cfg(mawm_kernels)]
    if available() {
        // SAFETY: each pointer is a live `Task` of the trampoline given with it; the region
        // returns only after running each exactly once.
        unsafe {
            mawm_two_cores(
                run_task::<A, RA>,
                &mut ta as *mut Task<A, RA> as *mut std::ffi::c_void,
                run_task::<B, RB>,
                &mut tb as *mut Task<B, RB> as *mut std::ffi::c_void,
            );
        }
    }
    // Serially where the region did not run (or the build has no glue).
    if let Some(work) = ta.work.take() {
        ta.result = Some(catch_unwind(AssertUnwindSafe(work)));
    }
    if let Some(work) = tb.work.take() {
        tb.result = Some(catch_unwind(AssertUnwindSafe(work)));
    }
    (finish(ta.result), finish(tb.result))
}

/// A task's result, or its panic resumed.
fn finish<R>(r: Option<std::thread::Result<R>>) -> R {
    match r {
        Some(Ok(v)) => v,
        Some(Err(p)) => std::panic::resume_unwind(p),
        None => unreachable!("join runs every task before it reads the results"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_results_come_back_in_order() {
        let x = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        // SAFETY: both pieces only read `x`.
        let (a, b) = unsafe {
            join(
                || (&x * 2.0).sum(tch::Kind::Float),
                || (&x + 1.0).sum(tch::Kind::Float),
            )
        };
        assert_eq!(a.double_value(&[]), 12.0);
        assert_eq!(b.double_value(&[]), 9.0);
    }

    #[test]
    fn a_panic_in_either_piece_reaches_the_caller() {
        // SAFETY: the pieces share nothing.
        let r = catch_unwind(|| unsafe { join(|| 1, || -> i32 { panic!("second") }) });
        assert!(r.is_err());
        let r = catch_unwind(|| unsafe { join(|| -> i32 { panic!("first") }, || 2) });
        assert!(r.is_err());
    }
}
