//! Reading an update's scalars back to the host.
//!
//! Every scalar an update reports (loss terms, σ of the harmonizers, gradient norms,
//! actor-critic metrics, the return percentiles, whether the step was finite) is computed on
//! the update's device and read back by one call of [`read_scalars`] at its end: on a GPU that
//! is the update's only synchronisation, and nothing inside it waits for the host.

use std::cell::Cell;

use tch::{Device, Kind, Tensor};

use crate::error::Result;

thread_local! {
    static READS: Cell<u64> = const { Cell::new(0) };
}

/// The values of scalar tensors (any kind, one element each), in order, with one transfer.
pub fn read_scalars(values: &[&Tensor]) -> Result<Vec<f64>> {
    if values.is_empty() {
        return Ok(Vec::new());
    }
    READS.with(|r| r.set(r.get() + 1));
    let flat: Vec<Tensor> = values
        .iter()
        .map(|t| t.detach().to_kind(Kind::Double).reshape([1]))
        .collect();
    let all = Tensor::f_cat(&flat, 0)?.f_to_device(Device::Cpu)?;
    Ok(Vec::<f64>::try_from(&all)?)
}

/// How many times this thread has called [`read_scalars`] (tests count synchronisations).
#[cfg(test)]
pub fn reads() -> u64 {
    READS.with(|r| r.get())
}
