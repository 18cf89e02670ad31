//! Reading a dataset: the manifest checked on opening, each episode file against its checksum
//! and its tensors' kinds and shapes when read.

use std::fs;
use std::path::{Path, PathBuf};

use tch::{Device, Kind, Tensor};

use super::format::{data_err, Manifest, FORMAT, MANIFEST, VERSION};
use crate::checkpoint::tensors::Loaded;
use crate::env::space::ActionSpace;
use crate::env::FRAME_BYTES;
use crate::error::Result;
use crate::replay::{Replay, MASK_BYTES};

/// One recorded episode's rows (L = its steps + 1), as tensors.
#[derive(Debug)]
pub struct Episode {
    /// Frames, (L, 3, 64, 64) u8.
    pub frames: Tensor,
    /// GMM masks in {0, 1}, (L, 64, 64) u8.
    pub masks: Tensor,
    /// The action that led to each row, (L, A).
    pub actions: Tensor,
    /// The reward on arriving at each row, (L).
    pub rewards: Tensor,
    /// Whether the environment ended the episode at each row, (L) bool.
    pub terminal: Tensor,
}

/// A recorded dataset, its manifest read and checked.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    manifest: Manifest,
}

impl Dataset {
    /// Opens the dataset in `dir`: its manifest must exist, parse, be of [`FORMAT`] and
    /// [`VERSION`], and list files that exist (their contents are checked when read).
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            return Err(data_err(
                dir,
                "no such directory; record one with `mawm data record`",
            ));
        }
        let path = dir.join(MANIFEST);
        let text = fs::read_to_string(&path).map_err(|e| {
            data_err(
                &path,
                format!("cannot read it ({e}): not a dataset, or its recording was interrupted before the first episodes were written"),
            )
        })?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| data_err(&path, format!("not valid JSON: {e}")))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
            return Err(data_err(
                &path,
                format!("not a mawm dataset (its `format` is not \"{FORMAT}\")"),
            ));
        }
        let version = value.get("version").and_then(|v| v.as_u64());
        if version != Some(u64::from(VERSION)) {
            let got = version.map_or("none".to_string(), |v| v.to_string());
            return Err(data_err(
                &path,
                format!("format version {got}; this mawm reads version {VERSION} — record the dataset again with this mawm"),
            ));
        }
        let manifest: Manifest =
            serde_json::from_value(value).map_err(|e| data_err(&path, format!("manifest: {e}")))?;
        let ds = Self {
            dir: dir.to_path_buf(),
            manifest,
        };
        ds.check_files()?;
        Ok(ds)
    }

    fn check_files(&self) -> Result<()> {
        let m = &self.manifest;
        let mut next = 0;
        let (mut steps, mut rows) = (0, 0);
        for f in &m.files {
            let path = self.dir.join(&f.file);
            if !path.is_file() {
                return Err(data_err(&path, "listed in the manifest but missing: the dataset is partial (copied in part, or a file was removed); record it again"));
            }
            let n = f.returns.len() as u64;
            if f.first_episode != next || n == 0 || f.lengths.len() as u64 != n {
                return Err(data_err(
                    &path,
                    "the manifest's episode counts do not add up",
                ));
            }
            next += n;
            let len: u64 = f.lengths.iter().sum();
            if f.rows != len + n {
                return Err(data_err(
                    &path,
                    "the manifest's row count does not match its episode lengths",
                ));
            }
            steps += len;
            rows += f.rows;
        }
        if next != m.episodes || steps != m.steps {
            return Err(data_err(
                &self.dir.join(MANIFEST),
                format!(
                    "the manifest says {} episodes and {} steps, its files hold {next} and {steps}",
                    m.episodes, m.steps
                ),
            ));
        }
        let _ = rows;
        Ok(())
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Rows stored (agent steps plus one per episode).
    pub fn rows(&self) -> u64 {
        self.manifest.files.iter().map(|f| f.rows).sum()
    }

    /// Bytes of the episode files on disk.
    pub fn bytes(&self) -> u64 {
        let m = &self.manifest;
        m.files
            .iter()
            .filter_map(|f| fs::metadata(self.dir.join(&f.file)).ok())
            .map(|md| md.len())
            .sum()
    }

    /// Reads episode file `k`, checking its checksum and every tensor's kind and shape.
    pub fn read_file(&self, k: usize) -> Result<Loaded> {
        let f = self.manifest.files.get(k).ok_or_else(|| {
            data_err(
                &self.dir,
                format!("no episode file {k} (it has {})", self.manifest.files.len()),
            )
        })?;
        let path = self.dir.join(&f.file);
        let holds = format!(
            "episodes {}..={}",
            f.first_episode,
            f.first_episode + f.returns.len() as u64 - 1
        );
        let t = Loaded::read_checked(&path, Device::Cpu, Some((&holds, &f.crc32c)))
            .map_err(|e| data_err(&path, format!("{e}; record the dataset again")))?;
        let n = f.rows as i64;
        let a = self.manifest.header.action_space.dim();
        t.checked("frames", Kind::Uint8, &[n, FRAME_BYTES as i64])?;
        t.checked("masks", Kind::Uint8, &[n, MASK_BYTES as i64])?;
        t.checked("actions", Kind::Float, &[n, a])?;
        t.checked("rewards", Kind::Float, &[n])?;
        t.checked("flags", Kind::Uint8, &[n])?;
        Ok(t)
    }

    /// The whole episodes of episode file `k`, in order.
    pub fn episodes_in_file(&self, k: usize) -> Result<Vec<Episode>> {
        let t = self.read_file(k)?;
        let f = &self.manifest.files[k];
        let frames = t.get("frames")?.view([-1, 64, 64, 3]).permute([0, 3, 1, 2]);
        let packed = Vec::<u8>::try_from(t.get("masks")?.flatten(0, -1))?;
        let mut bits = vec![0u8; packed.len() * 8];
        crate::replay::unpack_mask(&packed, &mut bits);
        let masks = Tensor::from_slice(&bits).view([-1, 64, 64]);
        let flags = t.get("flags")?;
        let terminal = flags.bitwise_and(i64::from(crate::replay::TERMINAL)).ne(0);
        let mut out = Vec::with_capacity(f.lengths.len());
        let mut at = 0i64;
        for &len in &f.lengths {
            let n = len as i64 + 1;
            out.push(Episode {
                frames: frames.narrow(0, at, n).contiguous(),
                masks: masks.narrow(0, at, n),
                actions: t.get("actions")?.narrow(0, at, n),
                rewards: t.get("rewards")?.narrow(0, at, n),
                terminal: terminal.narrow(0, at, n),
            });
            at += n;
        }
        Ok(out)
    }

    /// Checks that the dataset fits an agent acting in `space`, naming both where it does not.
    pub fn check_fits(&self, space: &ActionSpace) -> Result<()> {
        let own = &self.manifest.header.action_space;
        if own != space {
            return Err(data_err(
                &self.dir,
                format!("recorded with actions {own:?}, the model acts in {space:?}"),
            ));
        }
        Ok(())
    }

    /// A replay holding the whole dataset, for offline training.
    pub fn to_replay(&self) -> Result<Replay> {
        let capacity = usize::try_from(self.rows()).unwrap_or(usize::MAX).max(1);
        let dim = self.manifest.header.action_space.dim() as usize;
        let mut replay = Replay::new(crate::replay::ReplayConfig { capacity }, dim)?;
        for k in 0..self.manifest.files.len() {
            replay.push_rows(&self.read_file(k)?, "", 0)?;
        }
        Ok(replay)
    }
}
