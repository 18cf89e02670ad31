//! Recorded datasets: whole episodes of an environment — frames, the motion masks computed
//! online as training computes them, actions, rewards and the episode flags — for offline
//! training and world-model evaluation.
//!
//! On disk a dataset is a directory:
//! - `manifest.json`: [`Manifest`] — the format and its version, the environment id and
//!   protocol, the action space, the masker, the seed and policy that recorded it, the counts,
//!   each episode's return and length, and the episode files with their checksums;
//! - `episodes/FIRST-LAST.safetensors`: episodes FIRST..=LAST, one row per stored step in the
//!   replay's own segment layout (`frames` (n, 12288) u8 HWC, `masks` (n, 512) u8 bit-packed
//!   least significant bit first, `actions` (n, A) f32, `rewards` (n) f32, `flags` (n) u8 with
//!   1 = first, 2 = terminal, 4 = last step of an episode). A row holds o_t, m_t, a_{t−1}, r_t
//!   (spec §2.1): an episode's first row has a zero action and reward and an empty mask.
//!
//! Files are written whole under a temporary name, renamed, and only then listed in the
//! manifest, itself replaced atomically: an interrupted recording keeps every episode the
//! manifest lists, and recording again with the same arguments continues it.

mod format;
mod reader;
mod record;
mod writer;

#[cfg(test)]
mod tests;

pub(crate) use format::data_err;
pub use format::{EpisodeFile, Header, Manifest, EPISODES_DIR, FORMAT, MANIFEST, VERSION};
pub use reader::{Dataset, Episode};
pub use record::{record, Actor, Recorded};
pub use writer::DatasetWriter;
