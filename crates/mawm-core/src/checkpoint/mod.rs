//! Checkpoints: a run's `checkpoint/` directory holds versioned checkpoints
//! `step-NNNNNNN/`, a `latest` pointer replaced atomically, and the replay as append-only
//! segments in `replay/` that each checkpoint extends with only what is new.
//!
//! - `files`: one checkpoint directory (tensor file + manifest), written atomically.
//! - `store`: the versioned directory: `latest`, keeping the last K, finding a checkpoint.
//! - `segments`: the replay as segment files.
//! - `tensors`: checked reading of tensors (name, kind, shape) with errors naming the file.
//! - `bulk`: long numeric arrays of JSON state kept in the tensor file, not the manifest.
//! - `checksum`: the CRC-32C of every file, recorded in the manifest and checked on reading.

pub(crate) mod bulk;
pub(crate) mod checksum;
pub(crate) mod files;
pub(crate) mod io;
pub(crate) mod segments;
pub(crate) mod store;
pub(crate) mod tensors;

pub use files::{read_checkpoint, read_manifest, write_checkpoint, Manifest, FORMAT_VERSION};
pub use segments::{ReplayIndex, Segment};
pub use store::{
    commit, has_checkpoint, latest_step, locate, open, open_newest_good, verify_root, FileCheck,
    FileStatus, Located, Skipped,
};
pub use tensors::Loaded;
