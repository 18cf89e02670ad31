//! One checkpoint directory: named tensors in a safetensors file plus a small JSON manifest
//! (config, versions, counters, where its replay segments are), written atomically. No pickle.
//!
//! Layout of a checkpoint directory `DIR`: `DIR/tensors.safetensors` and `DIR/manifest.json`.
//! [`write_checkpoint`] fills a hidden sibling directory, fsyncs both files and the directory,
//! then renames it into place, so a reader sees either the old or the new checkpoint, never a
//! half-written one, even if the process is killed.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

use crate::checkpoint::checksum;
use crate::checkpoint::io::{ck_err, sync_dir};
use crate::checkpoint::segments::ReplayIndex;
use crate::checkpoint::tensors::Loaded;
use crate::error::Result;

/// Version of the on-disk layout; bumped on incompatible changes. Format 1 (one directory,
/// the replay inside the tensor file) is still read.
pub const FORMAT_VERSION: u32 = 2;
pub(crate) const TENSORS: &str = "tensors.safetensors";
pub(crate) const MANIFEST: &str = "manifest.json";

/// Everything about a checkpoint except its tensors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The on-disk format version ([`FORMAT_VERSION`] when written).
    pub format: u32,
    /// Version of the `mawm-core` crate that wrote it.
    pub mawm_version: String,
    /// Seconds since the Unix epoch when it was written.
    pub created_unix: u64,
    /// The resolved run configuration.
    pub config: serde_json::Value,
    /// Progress counters (env steps, updates, episodes, …).
    pub counters: BTreeMap<String, u64>,
    /// Anything else a caller needs to resume (normaliser state, RNG seeds, env protocol).
    pub extra: serde_json::Value,
    /// Names of the tensors stored next to the manifest, sorted.
    pub tensors: Vec<String>,
    /// The replay segments this checkpoint continues from (format 2; none without a replay).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay: Option<ReplayIndex>,
    /// The checkpoint written before this one in the same run (format 2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub previous: Option<String>,
    /// The checksum of each file of the checkpoint directory, by name (the replay segments
    /// carry theirs in [`ReplayIndex`]); empty in checkpoints written before checksums.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub checksums: BTreeMap<String, String>,
    /// The manifest's own checksum (see `crate::checkpoint::checksum`); `None` in
    /// checkpoints written before checksums, which load unverified.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manifest_crc32c: Option<String>,
}

impl Manifest {
    /// A manifest for `config`, stamped with this crate's version and the current time.
    pub fn new(config: serde_json::Value) -> Self {
        let created_unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        Self {
            format: FORMAT_VERSION,
            mawm_version: env!("CARGO_PKG_VERSION").to_string(),
            created_unix,
            config,
            counters: BTreeMap::new(),
            extra: serde_json::Value::Null,
            tensors: Vec::new(),
            replay: None,
            previous: None,
            checksums: BTreeMap::new(),
            manifest_crc32c: None,
        }
    }

    /// Whether this checkpoint was written with checksums, so that reading it checked them;
    /// `false`: written before checksums, loaded unverified.
    pub fn verified(&self) -> bool {
        self.manifest_crc32c.is_some()
    }
}

/// What the tensor file of a checkpoint holds, for messages about it.
pub(crate) const TENSORS_HOLD: &str = "the model, optimiser and trainer state";

fn sibling(dir: &Path, tag: &str) -> Result<PathBuf> {
    let name = dir
        .file_name()
        .ok_or_else(|| ck_err(dir, "checkpoint path has no final component"))?;
    Ok(dir.with_file_name(format!(
        ".{}.{tag}-{}",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Writes `tensors` and `manifest` as the checkpoint directory `dir`, atomically replacing
/// any checkpoint already there. Tensors are copied to the CPU first; names must be unique.
pub fn write_checkpoint(
    dir: &Path,
    tensors: &[(String, Tensor)],
    manifest: &Manifest,
) -> Result<()> {
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    fs::create_dir_all(&parent)
        .map_err(|e| ck_err(dir, format!("cannot create parent directory: {e}")))?;
    let mut names: Vec<String> = tensors.iter().map(|(n, _)| n.clone()).collect();
    names.sort();
    if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
        return Err(ck_err(dir, format!("tensor name `{}` appears twice", w[0])));
    }

    let tmp = sibling(dir, "tmp")?;
    if tmp.exists() {
        fs::remove_dir_all(&tmp)?;
    }
    fs::create_dir(&tmp)?;

    let cpu: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.detach().to_device(Device::Cpu).contiguous()))
        .collect();
    let bytes = crate::checkpoint::tensors::serialize(&cpu)
        .map_err(|e| ck_err(dir, format!("writing tensors: {e}")))?;
    let sum = checksum::write_file(&tmp.join(TENSORS), &bytes)?;
    drop(bytes);

    let mut manifest = manifest.clone();
    manifest.tensors = names;
    manifest.checksums.insert(TENSORS.to_string(), sum);
    manifest.manifest_crc32c = Some(checksum::SEAL_BLANK.to_string());
    let text = checksum::seal(&serde_json::to_string_pretty(&manifest)?)?;
    checksum::write_file(&tmp.join(MANIFEST), text.as_bytes())?;
    sync_dir(&tmp)?;

    if dir.exists() {
        let old = sibling(dir, "old")?;
        if old.exists() {
            fs::remove_dir_all(&old)?;
        }
        fs::rename(dir, &old)?;
        fs::rename(&tmp, dir)?;
        sync_dir(&parent)?;
        fs::remove_dir_all(&old)?;
    } else {
        fs::rename(&tmp, dir)?;
    }
    sync_dir(&parent)?;
    Ok(())
}

/// Reads only the manifest of the checkpoint in `dir`, checking its own checksum where it has
/// one.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST);
    let bytes = fs::read(&path).map_err(|e| ck_err(dir, format!("cannot read {MANIFEST}: {e}")))?;
    let text = String::from_utf8_lossy(&bytes);
    let sealed = checksum::check_seal(&path, &text)?;
    let manifest: Manifest = serde_json::from_str(&text)
        .map_err(|e| ck_err(dir, format!("{MANIFEST} is not a mawm manifest: {e}")))?;
    if sealed != manifest.manifest_crc32c.is_some() {
        return Err(checksum::damaged(
            &path,
            "the checkpoint's manifest",
            "its checksum field is malformed",
        ));
    }
    if manifest.format > FORMAT_VERSION {
        return Err(ck_err(
            dir,
            format!("written in checkpoint format {} by mawm {}; this build reads up to format {FORMAT_VERSION}",
                manifest.format, manifest.mawm_version),
        ));
    }
    Ok(manifest)
}

/// Reads the checkpoint in `dir` onto `device`; checks that the tensors are the ones the
/// manifest lists (each is checked again, for kind and shape, where it is used).
pub fn read_checkpoint(dir: &Path, device: Device) -> Result<(Manifest, Loaded)> {
    let manifest = read_manifest(dir)?;
    let expect = manifest
        .checksums
        .get(TENSORS)
        .map(|s| (TENSORS_HOLD, s.as_str()));
    if manifest.verified() && expect.is_none() {
        return Err(checksum::damaged(
            &dir.join(MANIFEST),
            "the checkpoint's manifest",
            format!("it lists no checksum for {TENSORS}"),
        ));
    }
    let tensors = Loaded::read_checked(&dir.join(TENSORS), device, expect)?;
    let found = tensors.names();
    if found != manifest.tensors {
        let missing: Vec<&String> = manifest
            .tensors
            .iter()
            .filter(|n| !found.contains(n))
            .collect();
        let extra: Vec<&String> = found
            .iter()
            .filter(|n| !manifest.tensors.contains(n))
            .collect();
        return Err(ck_err(
            dir,
            format!("{TENSORS} does not match the manifest's tensor list (missing {missing:?}, unlisted {extra:?})"),
        ));
    }
    Ok((manifest, tensors))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    fn sample() -> Vec<(String, Tensor)> {
        vec![
            (
                "wm/encoder/conv1/weight".into(),
                Tensor::arange(24, (Kind::Float, Device::Cpu)).view([2, 3, 4]),
            ),
            ("opt/step".into(), Tensor::from_slice(&[7i64])),
            ("replay/frames".into(), Tensor::from_slice(&[1u8, 2, 255])),
        ]
    }

    #[test]
    fn round_trip_preserves_tensors_and_manifest() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ckpt");
        let mut m = Manifest::new(serde_json::json!({"preset": "tiny", "seed": 3}));
        m.counters.insert("env_steps".into(), 1234);
        m.extra = serde_json::json!({"return_norm": {"lo": 0.5, "hi": 2.0}});
        write_checkpoint(&dir, &sample(), &m).unwrap();
        let (back, t) = read_checkpoint(&dir, Device::Cpu).unwrap();
        assert_eq!(back.config, m.config);
        assert_eq!(back.counters["env_steps"], 1234);
        assert_eq!(back.extra, m.extra);
        assert_eq!(back.tensors.len(), 3);
        for (name, orig) in sample() {
            let got = t.get(&name).unwrap();
            assert_eq!(got.kind(), orig.kind(), "{name}");
            assert_eq!(got.size(), orig.size(), "{name}");
            assert!(got.equal(&orig), "{name}");
        }
        // Nothing but the two files; no temporary left behind.
        let mut files: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        files.sort();
        assert_eq!(files, vec!["manifest.json", "tensors.safetensors"]);
        assert_eq!(fs::read_dir(tmp.path()).unwrap().count(), 1);
    }

    #[test]
    fn overwrite_replaces_atomically() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("last");
        let m = Manifest::new(serde_json::Value::Null);
        write_checkpoint(&dir, &sample(), &m).unwrap();
        let newer = vec![("x".to_string(), Tensor::from_slice(&[9.0f32]))];
        write_checkpoint(&dir, &newer, &m).unwrap();
        let (back, t) = read_checkpoint(&dir, Device::Cpu).unwrap();
        assert_eq!(back.tensors, vec!["x".to_string()]);
        assert_eq!(t.get("x").unwrap().double_value(&[0]), 9.0);
        assert_eq!(fs::read_dir(tmp.path()).unwrap().count(), 1);
    }

    #[test]
    fn rejects_bad_input_with_the_path() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("nope");
        let err = read_checkpoint(&dir, Device::Cpu).unwrap_err().to_string();
        assert!(
            err.contains("nope") && err.contains("manifest.json"),
            "{err}"
        );
        let dup = vec![
            ("a".to_string(), Tensor::from_slice(&[1.0f32])),
            ("a".to_string(), Tensor::from_slice(&[2.0f32])),
        ];
        assert!(write_checkpoint(&dir, &dup, &Manifest::new(serde_json::Value::Null)).is_err());
        // A manifest from the future is refused.
        let mut m = Manifest::new(serde_json::Value::Null);
        write_checkpoint(&dir, &sample(), &m).unwrap();
        m.format = FORMAT_VERSION + 1;
        fs::write(
            dir.join("manifest.json"),
            serde_json::to_string(&m).unwrap(),
        )
        .unwrap();
        assert!(read_manifest(&dir)
            .unwrap_err()
            .to_string()
            .contains("format"));
        // A corrupted tensor file is an error, not a panic.
        m.format = FORMAT_VERSION;
        m.tensors = vec![
            "opt/step".into(),
            "replay/frames".into(),
            "wm/encoder/conv1/weight".into(),
        ];
        fs::write(
            dir.join("manifest.json"),
            serde_json::to_string(&m).unwrap(),
        )
        .unwrap();
        fs::write(dir.join("tensors.safetensors"), b"garbage").unwrap();
        assert!(read_checkpoint(&dir, Device::Cpu).is_err());
    }
}
