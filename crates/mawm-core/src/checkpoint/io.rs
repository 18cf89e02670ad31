//! File-system helpers that the checkpoint's writers share.

use std::fs::File;
use std::path::Path;

use crate::error::{MawmError, Result};

/// A checkpoint error naming the file or directory it concerns.
pub(crate) fn ck_err(path: &Path, reason: impl Into<String>) -> MawmError {
    MawmError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Makes a directory's entries (a rename, a new file) durable.
pub(crate) fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)?.sync_all()?;
    Ok(())
}
