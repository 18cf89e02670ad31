//! A run's logs: the MCAP log every run writes (`mcap`), TensorBoard event files (`tensorboard`)
//! and the CSV table `mawm inspect --csv` writes (`csv`).

pub(crate) mod csv;
pub(crate) mod mcap;
pub(crate) mod tensorboard;
