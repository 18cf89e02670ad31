//! Writing a dataset: whole episodes buffered in memory, written a file at a time, each file
//! listed in the manifest only once it is complete on disk.

use std::fs;
use std::path::{Path, PathBuf};

use tch::Tensor;

use super::format::{
    data_err, EpisodeFile, Header, Manifest, EPISODES_DIR, FORMAT, MANIFEST, VERSION,
};
use super::reader::Dataset;
use crate::checkpoint::checksum;
use crate::checkpoint::io::sync_dir;
use crate::checkpoint::tensors::serialize;
use crate::env::motion::MASK_PIXELS;
use crate::env::FRAME_BYTES;
use crate::error::Result;
use crate::replay::{pack_mask, Transition, FIRST, LAST, MASK_BYTES, TERMINAL};

/// Rows buffered before a file is written (≈ 25 MB of frames): an interruption that cannot
/// finish its write (a kill, a power cut) loses at most this many.
const FILE_ROWS: usize = 2048;

/// Steps of whole episodes waiting to be written, as the rows of an episode file.
#[derive(Default)]
struct Rows {
    frames: Vec<u8>,
    masks: Vec<u8>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    flags: Vec<u8>,
}

impl Rows {
    fn len(&self) -> usize {
        self.rewards.len()
    }

    fn push(&mut self, t: &Transition) {
        self.frames.extend_from_slice(t.frame);
        let at = self.masks.len();
        self.masks.resize(at + MASK_BYTES, 0);
        pack_mask(t.mask, &mut self.masks[at..]);
        self.actions.extend_from_slice(t.action);
        self.rewards.push(t.reward);
        self.flags.push(
            (u8::from(t.is_first) * FIRST)
                | (u8::from(t.is_terminal) * TERMINAL)
                | (u8::from(t.is_last) * LAST),
        );
    }

    fn append(&mut self, other: &mut Rows) {
        self.frames.append(&mut other.frames);
        self.masks.append(&mut other.masks);
        self.actions.append(&mut other.actions);
        self.rewards.append(&mut other.rewards);
        self.flags.append(&mut other.flags);
    }

    fn tensors(&self, action_dim: usize) -> Vec<(String, Tensor)> {
        let n = self.len() as i64;
        vec![
            (
                "frames".into(),
                Tensor::from_slice(&self.frames).view([n, FRAME_BYTES as i64]),
            ),
            (
                "masks".into(),
                Tensor::from_slice(&self.masks).view([n, MASK_BYTES as i64]),
            ),
            (
                "actions".into(),
                Tensor::from_slice(&self.actions).view([n, action_dim as i64]),
            ),
            ("rewards".into(), Tensor::from_slice(&self.rewards)),
            ("flags".into(), Tensor::from_slice(&self.flags)),
        ]
    }
}

/// Writes a dataset: [`DatasetWriter::begin`] an episode with its first frame,
/// [`DatasetWriter::step`] each transition, [`DatasetWriter::end`] it; [`DatasetWriter::finish`]
/// writes what is buffered and marks the dataset complete, [`DatasetWriter::flush`] writes
/// the buffered whole episodes (before stopping early).
pub struct DatasetWriter {
    dir: PathBuf,
    manifest: Manifest,
    /// Whole episodes not yet written, their returns and lengths.
    pending: Rows,
    returns: Vec<f64>,
    lengths: Vec<u64>,
    /// The episode being recorded.
    episode: Rows,
    episode_return: f64,
    action_dim: usize,
}

impl DatasetWriter {
    /// Starts a dataset in `dir`, which must not exist yet, or continues the interrupted
    /// recording there, whose header must equal `header` (the same environment, protocol,
    /// masker, seed, policy and target).
    pub fn create_or_continue(dir: &Path, header: Header) -> Result<Self> {
        let manifest = if dir.join(MANIFEST).exists() {
            let ds = Dataset::open(dir)?;
            let m = ds.manifest().clone();
            if m.header != header {
                let (a, b) = (
                    serde_json::to_value(&m.header)?,
                    serde_json::to_value(&header)?,
                );
                let differs: Vec<String> = a
                    .as_object()
                    .into_iter()
                    .flatten()
                    .filter(|(k, v)| b.get(k.as_str()) != Some(v))
                    .map(|(k, v)| {
                        format!(
                            "{k} (recorded {v}, now {})",
                            b.get(k.as_str()).unwrap_or(&serde_json::Value::Null)
                        )
                    })
                    .collect();
                return Err(data_err(
                    dir,
                    format!(
                    "already holds a recording made with other settings: {}; choose another --out",
                    differs.join(", ")
                ),
                ));
            }
            m
        } else {
            if dir.exists() && fs::read_dir(dir)?.next().is_some() {
                return Err(data_err(
                    dir,
                    "exists and is not a dataset; choose another --out",
                ));
            }
            Manifest {
                format: FORMAT.into(),
                version: VERSION,
                header,
                steps: 0,
                episodes: 0,
                complete: false,
                files: Vec::new(),
            }
        };
        fs::create_dir_all(dir.join(EPISODES_DIR))
            .map_err(|e| data_err(dir, format!("cannot create it: {e}")))?;
        let action_dim = manifest.header.action_space.dim() as usize;
        let w = Self {
            dir: dir.to_path_buf(),
            manifest,
            pending: Rows::default(),
            returns: Vec::new(),
            lengths: Vec::new(),
            episode: Rows::default(),
            episode_return: 0.0,
            action_dim,
        };
        if !w.manifest.complete {
            w.write_manifest()?;
        }
        Ok(w)
    }

    /// The manifest as written so far.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Whole episodes recorded, written or buffered: the index of the next one.
    pub fn episodes(&self) -> u64 {
        self.manifest.episodes + self.returns.len() as u64
    }

    /// Agent steps of the whole episodes recorded, written or buffered.
    pub fn steps(&self) -> u64 {
        self.manifest.steps + self.lengths.iter().sum::<u64>()
    }

    /// Whether the recording has what was asked for.
    pub fn is_done(&self) -> bool {
        let h = &self.manifest.header;
        self.manifest.complete
            || self.steps() >= h.target_steps
            || h.episodes_max.is_some_and(|m| self.episodes() >= m)
    }

    /// Starts an episode at its first frame (a zero action, no reward, an empty mask); an
    /// unfinished episode before it is dropped.
    pub fn begin(&mut self, frame: &[u8]) {
        self.episode = Rows::default();
        self.episode_return = 0.0;
        let zeros = vec![0.0; self.action_dim];
        self.episode.push(&Transition {
            frame,
            mask: &[0u8; MASK_PIXELS],
            action: &zeros,
            reward: 0.0,
            is_first: true,
            is_terminal: false,
            is_last: false,
        });
    }

    /// Adds one step of the episode.
    pub fn step(&mut self, t: &Transition) {
        self.episode.push(t);
        self.episode_return += f64::from(t.reward);
    }

    /// Ends the episode (its last step was added); writes a file when enough rows are
    /// buffered.
    pub fn end(&mut self) -> Result<()> {
        let len = self.episode.len().saturating_sub(1) as u64;
        let mut ep = std::mem::take(&mut self.episode);
        self.pending.append(&mut ep);
        self.returns.push(self.episode_return);
        self.lengths.push(len);
        if self.pending.len() >= FILE_ROWS {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the buffered whole episodes as one file and lists it in the manifest.
    pub fn flush(&mut self) -> Result<()> {
        if self.returns.is_empty() {
            return Ok(());
        }
        let first = self.manifest.episodes;
        let last = first + self.returns.len() as u64 - 1;
        let name = format!("{first:06}-{last:06}.safetensors");
        let dir = self.dir.join(EPISODES_DIR);
        let tmp = dir.join(format!(".{name}.tmp"));
        let bytes = serialize(&self.pending.tensors(self.action_dim))?;
        let crc32c = checksum::write_file(&tmp, &bytes)?;
        fs::rename(&tmp, dir.join(&name))?;
        sync_dir(&dir)?;
        let file = EpisodeFile {
            file: format!("{EPISODES_DIR}/{name}"),
            first_episode: first,
            rows: self.pending.len() as u64,
            returns: std::mem::take(&mut self.returns),
            lengths: std::mem::take(&mut self.lengths),
            crc32c,
        };
        self.manifest.episodes += file.returns.len() as u64;
        self.manifest.steps += file.lengths.iter().sum::<u64>();
        self.manifest.files.push(file);
        self.pending = Rows::default();
        self.write_manifest()
    }

    /// Writes what is buffered and marks the dataset complete.
    pub fn finish(mut self) -> Result<Manifest> {
        self.flush()?;
        self.manifest.complete = true;
        self.write_manifest()?;
        Ok(self.manifest)
    }

    fn write_manifest(&self) -> Result<()> {
        let text = serde_json::to_string_pretty(&self.manifest)?;
        let tmp = self.dir.join(format!(".{MANIFEST}.tmp"));
        checksum::write_file(&tmp, text.as_bytes())?;
        fs::rename(&tmp, self.dir.join(MANIFEST))?;
        sync_dir(&self.dir)
    }
}
