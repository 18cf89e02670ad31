//! The versioned checkpoint directory of a run:
//!
//! ```text
//! checkpoint/
//!   latest              the name of the newest complete checkpoint (replaced atomically)
//!   step-0005000/       manifest.json + tensors.safetensors
//!   step-0010000/
//!   replay/             segment files shared by the checkpoints (see `segments`)
//! ```
//!
//! [`commit`] writes a new `step-*` directory completely (fsynced) before `latest` moves to it,
//! and only then removes what the newest K checkpoints no longer need, so at every moment
//! `latest` names a complete checkpoint. [`open`] follows `latest`, or takes a `step-*`
//! directory or a format-1 checkpoint directory directly.

use std::collections::BTreeSet;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use tch::Device;

use crate::checkpoint::files::{
    read_checkpoint, read_manifest, write_checkpoint, Manifest, MANIFEST,
};
use crate::checkpoint::io::{ck_err, sync_dir};
use crate::checkpoint::tensors::Loaded;
use crate::checkpoint::{checksum, segments};
use crate::error::Result;
use tch::Tensor;

/// The pointer file.
pub const LATEST: &str = "latest";

/// Where a checkpoint was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Located {
    /// The directory holding `latest` and `replay/` (the run's `checkpoint/`).
    pub root: PathBuf,
    /// The checkpoint directory itself (`root/step-…`, or `root` for format 1).
    pub dir: PathBuf,
}

fn valid_name(name: &str) -> bool {
    name.starts_with("step-") && !name.contains('/') && !name.contains('\\') && name != "step-"
}

/// The checkpoint `latest` in `root` names, if any.
fn read_latest(root: &Path) -> Result<Option<String>> {
    let p = root.join(LATEST);
    match fs::read(&p) {
        Ok(bytes) => {
            let s = String::from_utf8_lossy(&bytes);
            let mut lines = s.lines();
            let name = lines.next().unwrap_or("").trim().to_string();
            // The name's checksum on the second line (pointers written before checksums
            // have only the name).
            if let Some(sum) = lines.next().map(str::trim).filter(|l| !l.is_empty()) {
                crate::checkpoint::checksum::verify(
                    &p,
                    "the name of the newest checkpoint",
                    name.as_bytes(),
                    sum,
                )?;
            }
            if !valid_name(&name) {
                return Err(ck_err(
                    &p,
                    format!("`{LATEST}` names `{name}`, not a step-… checkpoint"),
                ));
            }
            Ok(Some(name))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(ck_err(&p, format!("cannot read: {e}"))),
    }
}

/// Finds the checkpoint at `path`: a run's checkpoint root (its `latest`), one `step-*`
/// directory, or a format-1 checkpoint directory.
pub fn locate(path: &Path) -> Result<Located> {
    if let Some(name) = read_latest(path)? {
        let dir = path.join(&name);
        if !dir.join(MANIFEST).is_file() {
            return Err(ck_err(
                path,
                format!("`{LATEST}` names {name}, which is missing or incomplete"),
            ));
        }
        return Ok(Located {
            root: path.to_path_buf(),
            dir,
        });
    }
    if path.join(MANIFEST).is_file() {
        let is_step = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(valid_name);
        let root = match (is_step, path.parent()) {
            (true, Some(p)) => p.to_path_buf(),
            _ => path.to_path_buf(),
        };
        return Ok(Located {
            root,
            dir: path.to_path_buf(),
        });
    }
    Err(ck_err(
        path,
        format!("no checkpoint here (neither a `{LATEST}` pointer nor a {MANIFEST})"),
    ))
}

/// Finds and reads the checkpoint at `path` (see [`locate`]) onto `device`.
pub fn open(path: &Path, device: Device) -> Result<(Located, Manifest, Loaded)> {
    let at = locate(path)?;
    let (m, t) = read_checkpoint(&at.dir, device)?;
    Ok((at, m, t))
}

/// A checkpoint that [`open_newest_good`] passed over.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// Its directory's name (`step-…`).
    pub name: String,
    /// Why it was not used (the damaged file and what it held).
    pub reason: String,
}

/// The agent step a `step-NNNNNNN[.k]` name stands for.
pub fn step_of(name: &str) -> Option<u64> {
    name.strip_prefix("step-")?.split('.').next()?.parse().ok()
}

/// [`open`], falling back over damage: at a run's checkpoint root, the checkpoint `latest`
/// names if it reads and verifies, else the newest other `step-*` checkpoint that does
/// (newest by agent step). Returns what it skipped, newest first. An error only when none
/// verifies: then the one of the checkpoint `latest` names (or of the newest).
pub fn open_newest_good(
    path: &Path,
    device: Device,
) -> Result<(Located, Manifest, Loaded, Vec<Skipped>)> {
    let latest = match read_latest(path) {
        Ok(l) => l,
        // A damaged pointer: fall back over every step-* directory.
        Err(_) if path.is_dir() && has_steps(path) => None,
        Err(e) => return Err(e),
    };
    if latest.is_none() && !has_steps(path) {
        let (at, m, t) = open(path, device)?;
        return Ok((at, m, t, Vec::new()));
    }
    let mut names: Vec<String> = fs::read_dir(path)?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| valid_name(n) && path.join(n).is_dir())
        .collect();
    names.sort_by_key(|n| std::cmp::Reverse((step_of(n), n.clone())));
    if let Some(l) = &latest {
        names.retain(|n| n != l);
        names.insert(0, l.clone());
    }
    let mut skipped = Vec::new();
    let mut first_err = None;
    for name in names {
        let dir = path.join(&name);
        match read_checkpoint(&dir, device) {
            Ok((m, t)) => {
                let at = Located {
                    root: path.to_path_buf(),
                    dir,
                };
                return Ok((at, m, t, skipped));
            }
            Err(e) => {
                skipped.push(Skipped {
                    name,
                    reason: e.to_string(),
                });
                first_err.get_or_insert(e);
            }
        }
    }
    Err(first_err.unwrap_or_else(|| ck_err(path, "no checkpoint here")))
}

/// The newest `step-*` checkpoint under `root` older than `name` (by agent step, then name).
fn older_than(root: &Path, name: &str) -> Option<String> {
    let key = |n: &str| (step_of(n), n.to_string());
    let this = key(name);
    fs::read_dir(root)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| valid_name(n) && key(n) < this)
        .max_by_key(|n| key(n))
}

/// Whether `root` holds something to resume from: a readable `latest`, or any `step-*`
/// checkpoint (a damaged pointer does not make a run start over).
pub fn has_checkpoint(root: &Path) -> bool {
    locate(root).is_ok() || has_steps(root)
}

fn has_steps(root: &Path) -> bool {
    fs::read_dir(root)
        .is_ok_and(|mut d| d.any(|e| e.is_ok_and(|e| valid_name(&e.file_name().to_string_lossy()))))
}

/// How one file of a checkpoint root checked out ([`verify_root`]).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FileStatus {
    /// Read back as written (its checksum matches).
    Verified,
    /// Read, but written without a checksum (before they were recorded).
    Unverified,
    /// Not as written: the reason.
    Damaged(String),
}

/// One file of a checkpoint root and its status.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct FileCheck {
    /// Relative to the root.
    pub file: String,
    /// What it holds.
    pub holds: String,
    /// What reading it back found.
    pub status: FileStatus,
}

/// Checks every file of the checkpoint root `root` (a run's `checkpoint/`): the `latest`
/// pointer, each `step-*` checkpoint's manifest and tensor file, and every replay segment a
/// readable manifest lists (each once), against their checksums. Reads everything once.
pub fn verify_root(root: &Path) -> Result<Vec<FileCheck>> {
    let mut out = Vec::new();
    // The reason alone: the table already names the file and what it holds.
    let why = |e: crate::error::MawmError| match e {
        crate::error::MawmError::Damaged { reason, .. } => reason,
        e => e.to_string(),
    };
    let status_of = |r: std::result::Result<bool, String>| match r {
        Ok(true) => FileStatus::Verified,
        Ok(false) => FileStatus::Unverified,
        Err(e) => FileStatus::Damaged(e),
    };
    let mut names: Vec<String> = fs::read_dir(root)
        .map_err(|e| ck_err(root, format!("cannot list: {e}")))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| valid_name(n) && root.join(n).is_dir())
        .collect();
    names.sort_by_key(|n| (step_of(n), n.clone()));
    let latest = match read_latest(root) {
        Ok(Some(n)) if names.contains(&n) => FileStatus::Verified,
        Ok(Some(n)) => FileStatus::Damaged(format!("names {n}, which is missing")),
        Ok(None) => FileStatus::Damaged(format!("missing (no `{LATEST}` pointer)")),
        Err(e) => FileStatus::Damaged(e.to_string()),
    };
    out.push(FileCheck {
        file: LATEST.into(),
        holds: "the name of the newest checkpoint".into(),
        status: latest,
    });
    let mut segments_seen: BTreeSet<String> = BTreeSet::new();
    for name in &names {
        let dir = root.join(name);
        let manifest = read_manifest(&dir).map_err(why);
        out.push(FileCheck {
            file: format!("{name}/{MANIFEST}"),
            holds: "the checkpoint's manifest".into(),
            status: status_of(
                manifest
                    .as_ref()
                    .map(|m| m.verified())
                    .map_err(Clone::clone),
            ),
        });
        let Ok(m) = manifest else { continue };
        let tensors = crate::checkpoint::files::TENSORS;
        let expect = m
            .checksums
            .get(tensors)
            .map(|s| (crate::checkpoint::files::TENSORS_HOLD, s.as_str()));
        let read = check_file(&dir.join(tensors), expect).map_err(why);
        out.push(FileCheck {
            file: format!("{name}/{tensors}"),
            holds: crate::checkpoint::files::TENSORS_HOLD.into(),
            status: status_of(read),
        });
        for s in m.replay.iter().flat_map(|ix| &ix.segments) {
            if !segments_seen.insert(s.file.clone()) {
                continue;
            }
            let holds = s.holds();
            let expect = s.crc32c.as_deref().map(|c| (holds.as_str(), c));
            let read = check_file(&root.join(&s.file), expect).map_err(why);
            out.push(FileCheck {
                file: s.file.clone(),
                holds,
                status: status_of(read),
            });
        }
    }
    Ok(out)
}

/// One tensor file against its checksum (`expect`: what it holds, the checksum): the bytes
/// alone decide, nothing is parsed; without a checksum (written before them) it is parsed to
/// see that it reads. `Ok(true)`: verified, `Ok(false)`: readable but unverified.
fn check_file(path: &Path, expect: Option<(&str, &str)>) -> Result<bool> {
    match expect {
        Some((holds, sum)) => {
            let bytes = fs::read(path)
                .map_err(|e| checksum::damaged(path, holds, format!("cannot read it: {e}")))?;
            checksum::verify(path, holds, &bytes, sum).map(|()| true)
        }
        None => Loaded::read(path, Device::Cpu).map(|_| false),
    }
}

/// The agent step of the newest checkpoint under `root`, if one can be read.
pub fn latest_step(root: &Path) -> Option<u64> {
    let at = locate(root).ok()?;
    read_manifest(&at.dir)
        .ok()?
        .counters
        .get("env_steps")
        .copied()
}

/// A `step-*` name for `step` not taken in `root`.
fn fresh_name(root: &Path, step: u64) -> String {
    let base = format!("step-{step:07}");
    if !root.join(&base).exists() {
        return base;
    }
    (1..)
        .map(|k| format!("{base}.{k}"))
        .find(|n| !root.join(n).exists())
        .unwrap_or(base)
}

/// What [`commit`] wrote.
#[derive(Debug, Clone)]
pub struct Committed {
    pub dir: PathBuf,
    pub index: Option<segments::ReplayIndex>,
    /// Bytes written: the tensor file, the manifest and new replay segments.
    pub bytes: u64,
}

/// Writes a checkpoint of agent step `step` under `root`: the new replay segments (after
/// `prev`, this run's index of its last commit to `root`), the `step-*` directory, then the
/// `latest` pointer; then removes the checkpoints beyond the newest `keep` of this run and the
/// segments none of the kept ones uses.
pub fn commit(
    root: &Path,
    step: u64,
    tensors: &[(String, Tensor)],
    mut manifest: Manifest,
    replay: Option<(&crate::replay::Replay, Option<&segments::ReplayIndex>)>,
    keep: usize,
) -> Result<Committed> {
    fs::create_dir_all(root).map_err(|e| ck_err(root, format!("cannot create: {e}")))?;
    let name = fresh_name(root, step);
    let mut bytes = 0;
    manifest.replay = match replay {
        Some((r, prev)) => {
            let w = segments::write(root, r, prev, &name)?;
            bytes += w.bytes;
            Some(w.index)
        }
        None => None,
    };
    manifest.previous = read_latest(root).ok().flatten();
    let dir = root.join(&name);
    write_checkpoint(&dir, tensors, &manifest)?;
    for f in fs::read_dir(&dir)? {
        bytes += f?.metadata()?.len();
    }
    let tmp = root.join(format!(".{LATEST}.tmp-{}", std::process::id()));
    let mut f = File::create(&tmp)?;
    let sum = crate::checkpoint::checksum::of(name.as_bytes());
    f.write_all(format!("{name}\n{sum}\n").as_bytes())?;
    f.sync_all()?;
    drop(f);
    fs::rename(&tmp, root.join(LATEST))?;
    sync_dir(root)?;
    prune(root, keep)?;
    Ok(Committed {
        dir,
        index: manifest.replay,
        bytes,
    })
}

/// Keeps `latest` and the `keep − 1` checkpoints before it in its run (following
/// `previous`); removes every other `step-*` directory, leftovers of interrupted writes, and
/// replay segments no kept checkpoint lists.
fn prune(root: &Path, keep: usize) -> Result<()> {
    let mut kept: Vec<String> = Vec::new();
    let mut used: BTreeSet<String> = BTreeSet::new();
    let mut next = read_latest(root)?;
    while let Some(name) = next.take() {
        if kept.len() >= keep.max(1) || kept.contains(&name) {
            break;
        }
        let Ok(m) = read_manifest(&root.join(&name)) else {
            // A damaged link (a run resumed past it): not kept; the chain goes on at the
            // newest checkpoint before it.
            next = older_than(root, &name);
            continue;
        };
        if let Some(ix) = &m.replay {
            used.extend(ix.segments.iter().map(|s| s.file.clone()));
        }
        kept.push(name);
        next = m.previous.filter(|p| valid_name(p));
    }
    for e in fs::read_dir(root)? {
        let e = e?;
        let n = e.file_name().to_string_lossy().to_string();
        let stale_step = valid_name(&n) && !kept.contains(&n);
        let leftover = n.starts_with(".step-") || n.starts_with(&format!(".{LATEST}.tmp"));
        if stale_step || leftover {
            let p = e.path();
            if p.is_dir() {
                fs::remove_dir_all(&p)?;
            } else {
                fs::remove_file(&p)?;
            }
        }
    }
    let seg_dir = root.join(segments::DIR);
    if seg_dir.is_dir() {
        for e in fs::read_dir(&seg_dir)? {
            let e = e?;
            let rel = format!("{}/{}", segments::DIR, e.file_name().to_string_lossy());
            if !used.contains(&rel) {
                fs::remove_file(e.path())?;
            }
        }
    }
    sync_dir(root)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::motion::MASK_PIXELS;
    use crate::env::FRAME_BYTES;
    use crate::replay::{Replay, ReplayConfig, Transition};

    fn add(r: &mut Replay, n: usize) {
        for _ in 0..n {
            let k = r.added();
            let frame = vec![(k % 251) as u8; FRAME_BYTES];
            r.add(&Transition {
                frame: &frame,
                mask: &vec![(k % 2) as u8; MASK_PIXELS],
                action: &[k as f32],
                reward: k as f32,
                is_first: k.is_multiple_of(50),
                is_terminal: false,
                is_last: false,
            })
            .unwrap();
        }
    }

    fn replay_files(root: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(root.join("replay"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn commits_write_only_new_steps_keep_k_and_resume_reads_them_back() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("checkpoint");
        let mut r = Replay::new(ReplayConfig { capacity: 200 }, 1).unwrap();
        let mut prev: Option<segments::ReplayIndex> = None;
        let t = vec![("x".to_string(), Tensor::from_slice(&[1.0f32]))];
        for (i, n) in [120usize, 100, 150, 10].into_iter().enumerate() {
            add(&mut r, n);
            let mut m = Manifest::new(serde_json::Value::Null);
            m.counters.insert("env_steps".into(), r.added());
            let c = commit(&root, r.added(), &t, m, Some((&r, prev.as_ref())), 2).unwrap();
            let ix = c.index.clone().unwrap();
            // Only the new steps were written: the newest segment ends at `added` and starts at
            // the previous commit's end.
            let last = ix.segments.last().unwrap();
            assert_eq!(last.end, r.added());
            if let Some(p) = &prev {
                assert_eq!(last.start, p.added, "commit {i}");
            }
            prev = Some(ix);
            // A resume from `latest` has exactly the replay's content.
            let (at, man, _) = open(&root, Device::Cpu).unwrap();
            assert_eq!(at.dir, c.dir);
            let mut back = Replay::new(ReplayConfig { capacity: 200 }, 1).unwrap();
            segments::read(&at.root, man.replay.as_ref().unwrap(), &mut back).unwrap();
            assert_eq!((back.len(), back.added()), (r.len(), r.added()));
            let all = |x: &Replay| x.rows(x.first_stored(), x.added()).unwrap();
            for ((n, a), (_, b)) in all(&r).iter().zip(all(&back).iter()) {
                assert!(a.equal(b), "{n} after commit {i}");
            }
        }
        // Two checkpoints kept, the older reachable through `previous`.
        let mut steps: Vec<String> = fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .filter(|n| n.starts_with("step-"))
            .collect();
        steps.sort();
        assert_eq!(steps, vec!["step-0000370", "step-0000380"]);
        assert_eq!(latest_step(&root), Some(380));
        // The segment older than both kept checkpoints' replays (steps 0..120; they store
        // 170.. and 180..) was removed; the others are shared.
        let files: Vec<String> = replay_files(&root)
            .iter()
            .map(|f| f[..25].to_string())
            .collect();
        assert_eq!(
            files,
            vec![
                "000000000120-000000000220",
                "000000000220-000000000370",
                "000000000370-000000000380"
            ]
        );
    }

    /// Zeroes `n` bytes in the middle of `path`.
    fn zero_middle(path: &Path, n: usize) {
        let mut b = fs::read(path).unwrap();
        let mid = b.len() / 2;
        let end = (mid + n).min(b.len());
        b[mid.saturating_sub(n / 2)..end]
            .iter_mut()
            .for_each(|x| *x = 0);
        fs::write(path, b).unwrap();
    }

    /// Three checkpoints (steps 100, 200, 300) of a run with a replay, kept all.
    fn three_checkpoints(root: &Path) -> Replay {
        let mut r = Replay::new(ReplayConfig { capacity: 1000 }, 1).unwrap();
        let mut prev: Option<segments::ReplayIndex> = None;
        for k in 1..=3u64 {
            add(&mut r, 100);
            let t = vec![("x".to_string(), Tensor::from_slice(&[k as f32; 64]))];
            let mut m = Manifest::new(serde_json::Value::Null);
            m.counters.insert("env_steps".into(), 100 * k);
            let c = commit(root, 100 * k, &t, m, Some((&r, prev.as_ref())), 5).unwrap();
            prev = c.index;
        }
        r
    }

    #[test]
    fn damage_to_any_file_is_found_and_the_newest_good_checkpoint_is_used() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("checkpoint");
        let r = three_checkpoints(&root);
        assert!(verify_root(&root)
            .unwrap()
            .iter()
            .all(|f| f.status == FileStatus::Verified));
        // The newest tensor file: the error names the file and what it holds.
        zero_middle(&root.join("step-0000300/tensors.safetensors"), 16);
        let e = open(&root, Device::Cpu).unwrap_err().to_string();
        assert!(
            e.contains("step-0000300") && e.contains("model, optimiser") && e.contains("checksum"),
            "{e}"
        );
        let (at, m, t, skipped) = open_newest_good(&root, Device::Cpu).unwrap();
        assert_eq!(at.dir, root.join("step-0000200"));
        assert_eq!(m.counters["env_steps"], 200);
        assert_eq!(t.get("x").unwrap().double_value(&[0]), 2.0);
        assert_eq!(skipped.len(), 1);
        assert_eq!(skipped[0].name, "step-0000300");
        // The next one's manifest too (one flipped bit): the oldest remains.
        let man = root.join("step-0000200/manifest.json");
        let mut b = fs::read(&man).unwrap();
        b[40] ^= 0x01;
        fs::write(&man, b).unwrap();
        let (at, ..) = open_newest_good(&root, Device::Cpu).unwrap();
        assert_eq!(at.dir, root.join("step-0000100"));
        let damaged: Vec<String> = verify_root(&root)
            .unwrap()
            .into_iter()
            .filter(|f| matches!(f.status, FileStatus::Damaged(_)))
            .map(|f| f.file)
            .collect();
        assert_eq!(
            damaged,
            [
                "step-0000200/manifest.json",
                "step-0000300/tensors.safetensors"
            ]
        );
        // A truncated replay segment: an error naming its steps, or with the loss allowed the
        // rest of the replay, the step after the gap marked as a first step.
        let ix = read_manifest(&root.join("step-0000300"))
            .unwrap()
            .replay
            .unwrap();
        let seg = &ix.segments[1];
        let p = root.join(&seg.file);
        let len = fs::metadata(&p).unwrap().len();
        fs::OpenOptions::new()
            .write(true)
            .open(&p)
            .unwrap()
            .set_len(len / 2)
            .unwrap();
        let mut back = Replay::new(ReplayConfig { capacity: 1000 }, 1).unwrap();
        let e = segments::read(&root, &ix, &mut back)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&seg.file) && e.contains("replay steps 100..200"),
            "{e}"
        );
        let mut back = Replay::new(ReplayConfig { capacity: 1000 }, 1).unwrap();
        let lost = segments::read_allowing_loss(&root, &ix, &mut back, true).unwrap();
        assert_eq!(lost.len(), 1);
        assert_eq!((lost[0].start, lost[0].end), (100, 200));
        assert_eq!((back.len(), back.added()), (200, 300));
        assert_eq!(r.len(), 300);
        let b = back.recent(101, Device::Cpu).unwrap();
        let first = Vec::<f32>::try_from(b.is_first.flatten(0, -1)).unwrap();
        assert_eq!(first[1], 1.0, "the step after the gap starts an episode");
        let status: Vec<(String, bool)> = verify_root(&root)
            .unwrap()
            .into_iter()
            .map(|f| (f.file, matches!(f.status, FileStatus::Damaged(_))))
            .filter(|(_, d)| *d)
            .collect();
        assert!(status.iter().any(|(f, _)| f == &seg.file), "{status:?}");
    }

    #[test]
    fn a_checkpoint_without_checksums_loads_unverified() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("step-0000010");
        let t = vec![("x".to_string(), Tensor::from_slice(&[3.0f32]))];
        write_checkpoint(&dir, &t, &Manifest::new(serde_json::Value::Null)).unwrap();
        // As a build before checksums wrote it: no checksum fields.
        let mut m = read_manifest(&dir).unwrap();
        assert!(m.verified());
        m.checksums.clear();
        m.manifest_crc32c = None;
        fs::write(
            dir.join(MANIFEST),
            serde_json::to_string_pretty(&m).unwrap(),
        )
        .unwrap();
        let (_, m, t) = open(&dir, Device::Cpu).unwrap();
        assert!(!m.verified());
        assert_eq!(t.get("x").unwrap().double_value(&[0]), 3.0);
        let checks = verify_root(tmp.path()).unwrap();
        assert!(
            checks.iter().any(|f| f.status == FileStatus::Unverified),
            "{checks:?}"
        );
    }

    #[test]
    fn an_interrupted_commit_leaves_the_previous_one_reachable_and_is_cleaned_up() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("checkpoint");
        let mut r = Replay::new(ReplayConfig { capacity: 1000 }, 1).unwrap();
        add(&mut r, 40);
        let t = vec![("x".to_string(), Tensor::from_slice(&[1.0f32]))];
        let m = Manifest::new(serde_json::Value::Null);
        let c = commit(&root, 40, &t, m.clone(), Some((&r, None)), 3).unwrap();
        // A later commit killed after its segment and directory but before `latest` moved,
        // plus a half-written directory and segment.
        add(&mut r, 20);
        segments::write(&root, &r, c.index.as_ref(), "step-0000060").unwrap();
        write_checkpoint(&root.join("step-0000060"), &t, &m).unwrap();
        fs::create_dir(root.join(".step-0000060.tmp-1")).unwrap();
        fs::write(root.join("replay/.x.tmp"), b"half").unwrap();
        assert_eq!(locate(&root).unwrap().dir, root.join("step-0000040"));
        // The resumed run writes 60 again: a fresh name, and the lost attempt is removed.
        let c2 = commit(&root, 60, &t, m, Some((&r, c.index.as_ref())), 3).unwrap();
        assert_eq!(c2.dir, root.join("step-0000060.1"));
        assert!(!root.join("step-0000060").exists() && !root.join(".step-0000060.tmp-1").exists());
        let files = replay_files(&root);
        assert_eq!(files.len(), 2, "{files:?}");
        assert!(
            files.iter().all(|f| !f.contains("-step-0000060.safe")),
            "{files:?}"
        );
        // A broken pointer is an error naming it, not a panic.
        fs::write(root.join(LATEST), "../etc\n").unwrap();
        assert!(locate(&root).unwrap_err().to_string().contains("latest"));
        fs::write(root.join(LATEST), "step-0000099\n").unwrap();
        assert!(locate(&root).unwrap_err().to_string().contains("missing"));
    }
}
