//! The replay as append-only segment files in `checkpoint/replay/`. A checkpoint writes only
//! the steps added since the previous checkpoint of the same run (at most
//! [`SEGMENT_ROWS`] per file, so no second copy of the replay is ever held in memory) and lists
//! the segments that hold what the replay stores now; a resume reads them back in order.
//!
//! Segment `FROM-TO-TAG.safetensors` holds the steps FROM..TO of all steps ever added
//! ([`Replay::rows`]); TAG is the checkpoint that wrote it, so names never collide.

use std::fs::{self, File};
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

use crate::checkpoint::files::{ck_err, sync_dir};
use crate::checkpoint::tensors::Loaded;
use crate::error::Result;
use crate::replay::Replay;

/// Steps per segment file at most (≈ 52 MB of frames).
pub const SEGMENT_ROWS: u64 = 4096;
/// The segments' directory, inside the checkpoint root.
pub const DIR: &str = "replay";

/// One segment file: steps `start..end`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    /// Path relative to the checkpoint root (`replay/…`).
    pub file: String,
    pub start: u64,
    pub end: u64,
}

/// What a checkpoint's replay is: the last `stored` of `added` steps, held by `segments`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayIndex {
    pub added: u64,
    pub stored: u64,
    pub action_dim: usize,
    pub segments: Vec<Segment>,
}

/// What [`write()`] did.
#[derive(Debug, Clone)]
pub struct Written {
    pub index: ReplayIndex,
    /// Bytes of the segment files written now.
    pub bytes: u64,
}

/// Writes the steps of `replay` that `prev` (the index of this run's previous checkpoint in
/// the same root, if any) does not hold, and returns the index of all that the replay stores.
pub fn write(
    root: &Path,
    replay: &Replay,
    prev: Option<&ReplayIndex>,
    tag: &str,
) -> Result<Written> {
    let dir = root.join(DIR);
    fs::create_dir_all(&dir).map_err(|e| ck_err(&dir, format!("cannot create: {e}")))?;
    let need = replay.first_stored();
    let added = replay.added();
    let mut segments: Vec<Segment> = Vec::new();
    let mut from = need;
    if let Some(p) =
        prev.filter(|p| p.action_dim == replay.action_dim() && p.added <= added && p.added >= need)
    {
        segments.extend(p.segments.iter().filter(|s| s.end > need).cloned());
        from = p.added;
    }
    let mut bytes = 0;
    while from < added {
        let to = (from + SEGMENT_ROWS).min(added);
        let name = format!("{from:012}-{to:012}-{tag}.safetensors");
        let tmp = dir.join(format!(".{name}.tmp"));
        Tensor::write_safetensors(&replay.rows(from, to)?, &tmp)
            .map_err(|e| ck_err(&tmp, format!("writing a replay segment: {e}")))?;
        File::open(&tmp)?.sync_all()?;
        let path = dir.join(&name);
        fs::rename(&tmp, &path)?;
        bytes += fs::metadata(&path)?.len();
        segments.push(Segment {
            file: format!("{DIR}/{name}"),
            start: from,
            end: to,
        });
        from = to;
    }
    sync_dir(&dir)?;
    Ok(Written {
        index: ReplayIndex {
            added,
            stored: replay.len() as u64,
            action_dim: replay.action_dim(),
            segments,
        },
        bytes,
    })
}

/// Refills the empty `replay` from the segments of `index` under `root`. Every segment and
/// tensor is checked; a gap, an overlap or a missing file is an error naming it.
pub fn read(root: &Path, index: &ReplayIndex, replay: &mut Replay) -> Result<()> {
    if index.action_dim != replay.action_dim() {
        return Err(ck_err(
            root,
            format!(
                "the replay has actions of size {}, this environment {}",
                index.action_dim,
                replay.action_dim()
            ),
        ));
    }
    let need = index
        .added
        .checked_sub(index.stored)
        .ok_or_else(|| ck_err(root, "replay index: more stored than added"))?;
    let mut at = need;
    for s in &index.segments {
        if s.start > at || s.end <= at || s.end > index.added {
            return Err(ck_err(
                &root.join(&s.file),
                format!(
                    "replay segment {}..{} does not continue at step {at}",
                    s.start, s.end
                ),
            ));
        }
        let t = Loaded::read(&root.join(&s.file), Device::Cpu)?;
        let got = replay.push_rows(&t, "", (at - s.start) as i64)?;
        if got as u64 != s.end - at {
            return Err(ck_err(
                t.file(),
                format!(
                    "holds {} rows from step {at}, the manifest says {}",
                    got,
                    s.end - at
                ),
            ));
        }
        at = s.end;
    }
    if at != index.added || replay.len() as u64 != index.stored {
        return Err(ck_err(
            root,
            format!(
                "the replay segments end at step {at} with {} steps; the manifest says {} with {}",
                replay.len(),
                index.added,
                index.stored
            ),
        ));
    }
    replay.set_added(index.added)
}
