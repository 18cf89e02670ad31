//! The replay as append-only segment files in `checkpoint/replay/`. A checkpoint writes only
//! the steps added since the previous checkpoint of the same run (at most
//! [`SEGMENT_ROWS`] per file, so no second copy of the replay is ever held in memory) and lists
//! the segments that hold what the replay stores now; a resume reads them back in order.
//!
//! Segment `FROM-TO-TAG.safetensors` holds the steps FROM..TO of all steps ever added
//! ([`Replay::rows`]); TAG is the checkpoint that wrote it, so names never collide.

use std::fs;
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::Device;

use crate::checkpoint::checksum;
use crate::checkpoint::io::{ck_err, sync_dir};
use crate::checkpoint::tensors::{serialize, Loaded};
use crate::error::{MawmError, Result};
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
    /// First step it holds.
    pub start: u64,
    /// One past the last step it holds.
    pub end: u64,
    /// Its checksum when written (`crate::checkpoint::checksum`); absent in segments
    /// written before checksums.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crc32c: Option<String>,
}

impl Segment {
    /// What the file holds, for messages.
    pub fn holds(&self) -> String {
        format!("replay steps {}..{}", self.start, self.end)
    }
}

/// A replay segment left out of a resume because it was damaged.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Lost {
    pub file: String,
    pub start: u64,
    pub end: u64,
    pub reason: String,
}

/// What a checkpoint's replay is: the last `stored` of `added` steps, held by `segments`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayIndex {
    /// Steps ever added to the replay.
    pub added: u64,
    /// Steps it holds (the newest ones).
    pub stored: u64,
    /// Width of the stored actions.
    pub action_dim: usize,
    /// The segment files, oldest first.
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
        let data = serialize(&replay.rows(from, to)?)
            .map_err(|e| ck_err(&tmp, format!("writing a replay segment: {e}")))?;
        let sum = checksum::write_file(&tmp, &data)?;
        let path = dir.join(&name);
        fs::rename(&tmp, &path)?;
        bytes += data.len() as u64;
        segments.push(Segment {
            file: format!("{DIR}/{name}"),
            start: from,
            end: to,
            crc32c: Some(sum),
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
    read_allowing_loss(root, index, replay, false).map(|_| ())
}

/// [`read`]; with `allow_loss`, a damaged segment (its checksum differs, it is missing or
/// cannot be parsed) is left out and listed instead of failing the read: the replay then holds
/// the other segments' steps, the first step after each gap marked as an episode start.
/// Without it, a damaged segment is an error naming its file and the steps it holds.
pub fn read_allowing_loss(
    root: &Path,
    index: &ReplayIndex,
    replay: &mut Replay,
    allow_loss: bool,
) -> Result<Vec<Lost>> {
    let mut lost = Vec::new();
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
        let holds = s.holds();
        let expect = s.crc32c.as_deref().map(|c| (holds.as_str(), c));
        let t = match Loaded::read_checked(&root.join(&s.file), Device::Cpu, expect) {
            Ok(t) => t,
            Err(e @ (MawmError::Damaged { .. } | MawmError::Checkpoint { .. })) if allow_loss => {
                lost.push(Lost {
                    file: s.file.clone(),
                    start: at,
                    end: s.end,
                    reason: e.to_string(),
                });
                at = s.end;
                continue;
            }
            Err(e) => return Err(e),
        };
        let after_gap = lost.last().is_some_and(|l| l.end == at);
        let got = replay.push_rows_from(&t, "", (at - s.start) as i64, after_gap)?;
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
    let missing: u64 = lost.iter().map(|l| l.end - l.start).sum();
    if at != index.added || replay.len() as u64 + missing != index.stored {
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
    replay.set_added(index.added)?;
    Ok(lost)
}
