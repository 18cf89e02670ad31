//! The replay buffer (spec §2.1, §2.5): a ring of steps stored as u8 frames, bit-packed masks,
//! actions, rewards and flags, allocated in chunks as it fills; uniform sequence sampling whose
//! cost does not depend on the buffer's size.

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::checkpoint::Loaded;
use crate::env::motion::MASK_PIXELS;
use crate::env::{FRAME_BYTES, FRAME_SIDE};
use crate::error::{MawmError, Result};
use crate::rng::Rng;
use crate::world_model::Batch;

/// Bytes of a bit-packed mask ([`pack_mask`]).
pub(crate) const MASK_BYTES: usize = MASK_PIXELS / 8;
/// Steps per allocation chunk.
const CHUNK: usize = 1024;
/// The flags byte of a stored step: its episode's first step,
pub(crate) const FIRST: u8 = 1;
/// … the environment ended the episode here (no bootstrap),
pub(crate) const TERMINAL: u8 = 2;
/// … the episode's last step (terminated or truncated).
pub(crate) const LAST: u8 = 4;
/// Draws of a sequence's start before one that is an episode's last step is accepted.
const START_TRIES: usize = 16;

/// Replay settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Steps kept; the oldest are overwritten beyond it (1e6, spec §2.5).
    pub capacity: usize,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity: 1_000_000,
        }
    }
}

/// One stored step (spec §2.1): o_t, m_t, a_{t−1}, r_t and the flags of index t.
#[derive(Debug, Clone, Copy)]
pub struct Transition<'a> {
    /// 64×64×3 u8, HWC.
    pub frame: &'a [u8],
    /// 64×64 values in {0, 1}.
    pub mask: &'a [u8],
    /// The action that led to this frame (zeros at an episode's first step).
    pub action: &'a [f32],
    /// The reward received on arriving at this step.
    pub reward: f32,
    /// The episode's first step.
    pub is_first: bool,
    /// The episode ended here by the environment (no bootstrap).
    pub is_terminal: bool,
    /// The episode's last step (terminated or truncated).
    pub is_last: bool,
}

struct Chunk {
    frames: Vec<u8>,
    masks: Vec<u8>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    flags: Vec<u8>,
    /// Steps back from each step to its episode's first step (0 at a first step), counted
    /// as the steps were added: a junction jumps there without a search.
    back: Vec<u32>,
}

impl Chunk {
    fn new(action_dim: usize) -> Self {
        Self {
            frames: vec![0; CHUNK * FRAME_BYTES],
            masks: vec![0; CHUNK * MASK_BYTES],
            actions: vec![0.0; CHUNK * action_dim],
            rewards: vec![0.0; CHUNK],
            flags: vec![0; CHUNK],
            back: vec![0; CHUNK],
        }
    }
}

/// A ring buffer of steps.
pub struct Replay {
    cfg: ReplayConfig,
    action_dim: usize,
    chunks: Vec<Chunk>,
    /// Stored steps (≤ capacity).
    len: usize,
    /// Next position to write.
    head: usize,
    /// Steps ever added.
    added: u64,
    /// Steps back from the newest step to its episode's first (its [`Chunk::back`]).
    run: u32,
}

/// Packs 0/1 values, 8 per byte, least significant bit first.
pub fn pack_mask(mask: &[u8], out: &mut [u8]) {
    for (i, byte) in out.iter_mut().enumerate() {
        let mut b = 0u8;
        for bit in 0..8 {
            b |= ((mask[8 * i + bit] != 0) as u8) << bit;
        }
        *byte = b;
    }
}

/// Inverse of [`pack_mask`].
pub fn unpack_mask(packed: &[u8], out: &mut [u8]) {
    for (i, &b) in packed.iter().enumerate() {
        for bit in 0..8 {
            out[8 * i + bit] = (b >> bit) & 1;
        }
    }
}

/// Host buffers of a (B, T) batch being gathered.
struct Rows {
    batch: usize,
    length: usize,
    action_dim: usize,
    frames: Vec<u8>,
    masks: Vec<u8>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    first: Vec<f32>,
    terminal: Vec<f32>,
}

impl Rows {
    fn new(batch: usize, length: usize, action_dim: usize) -> Self {
        let n = batch * length;
        Self {
            batch,
            length,
            action_dim,
            frames: vec![0u8; n * FRAME_BYTES],
            masks: vec![0u8; n * MASK_PIXELS],
            actions: vec![0f32; n * action_dim],
            rewards: vec![0f32; n],
            first: vec![0f32; n],
            terminal: vec![0f32; n],
        }
    }

    fn into_batch(self, device: Device) -> Batch {
        let (bt, lt) = (self.batch as i64, self.length as i64);
        let side = FRAME_SIDE as i64;
        Batch {
            frames: Tensor::from_slice(&self.frames)
                .view([bt, lt, side, side, 3])
                .permute([0, 1, 4, 2, 3])
                .contiguous()
                .to_device(device),
            masks: Tensor::from_slice(&self.masks)
                .view([bt, lt, side, side])
                .to_device(device),
            actions: Tensor::from_slice(&self.actions)
                .view([bt, lt, self.action_dim as i64])
                .to_device(device),
            rewards: Tensor::from_slice(&self.rewards)
                .view([bt, lt])
                .to_device(device),
            is_first: Tensor::from_slice(&self.first)
                .view([bt, lt])
                .to_device(device),
            is_terminal: Tensor::from_slice(&self.terminal)
                .view([bt, lt])
                .to_device(device),
        }
    }
}

impl Replay {
    /// An empty replay of `cfg.capacity` steps with actions of width `action_dim`.
    pub fn new(cfg: ReplayConfig, action_dim: usize) -> Result<Self> {
        if cfg.capacity < 2 {
            return Err(MawmError::Config(
                "replay.capacity must be at least 2".into(),
            ));
        }
        Ok(Self {
            cfg,
            action_dim,
            chunks: Vec::new(),
            len: 0,
            head: 0,
            added: 0,
            run: 0,
        })
    }

    /// Steps held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no step is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Steps it can hold.
    pub fn capacity(&self) -> usize {
        self.cfg.capacity
    }

    /// Values per stored action.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Steps ever added (including overwritten ones).
    pub fn added(&self) -> u64 {
        self.added
    }

    /// Bytes of step storage allocated so far.
    pub fn bytes(&self) -> usize {
        self.chunks.len() * CHUNK * (FRAME_BYTES + MASK_BYTES + 4 * self.action_dim + 4 + 1 + 4)
    }

    fn at(&self, pos: usize) -> (&Chunk, usize) {
        (&self.chunks[pos / CHUNK], pos % CHUNK)
    }

    /// Appends one step, overwriting the oldest when full.
    pub fn add(&mut self, t: &Transition) -> Result<()> {
        if t.frame.len() != FRAME_BYTES
            || t.mask.len() != MASK_PIXELS
            || t.action.len() != self.action_dim
        {
            return Err(MawmError::Shape(format!(
                "replay step has frame {} / mask {} / action {} values, expected {FRAME_BYTES} / {MASK_PIXELS} / {}",
                t.frame.len(),
                t.mask.len(),
                t.action.len(),
                self.action_dim
            )));
        }
        let pos = self.head;
        while pos / CHUNK >= self.chunks.len() {
            self.chunks.push(Chunk::new(self.action_dim));
        }
        let a = self.action_dim;
        let c = &mut self.chunks[pos / CHUNK];
        let i = pos % CHUNK;
        c.frames[i * FRAME_BYTES..(i + 1) * FRAME_BYTES].copy_from_slice(t.frame);
        pack_mask(t.mask, &mut c.masks[i * MASK_BYTES..(i + 1) * MASK_BYTES]);
        c.actions[i * a..(i + 1) * a].copy_from_slice(t.action);
        c.rewards[i] = t.reward;
        c.flags[i] = ((t.is_first as u8) * FIRST)
            | ((t.is_terminal as u8) * TERMINAL)
            | ((t.is_last as u8) * LAST);
        self.advance();
        Ok(())
    }

    /// Records the episode offset of the step about to be written at `head` (flags `flags`)
    /// and moves on: a first step starts a new count.
    fn advance(&mut self) {
        let pos = self.head;
        let first = self.chunks[pos / CHUNK].flags[pos % CHUNK] & FIRST != 0;
        self.run = if first || self.len == 0 {
            0
        } else {
            self.run.saturating_add(1)
        };
        self.chunks[pos / CHUNK].back[pos % CHUNK] = self.run;
        self.head = (self.head + 1) % self.cfg.capacity;
        self.len = (self.len + 1).min(self.cfg.capacity);
        self.added += 1;
    }

    /// Position of the oldest stored step.
    fn oldest(&self) -> usize {
        if self.len < self.cfg.capacity {
            0
        } else {
            self.head
        }
    }

    fn random_pos(&self, rng: &mut Rng) -> usize {
        (self.oldest() + rng.below(self.len as u64) as usize) % self.cfg.capacity
    }

    /// The newest stored step.
    fn newest(&self) -> usize {
        (self.head + self.cfg.capacity - 1) % self.cfg.capacity
    }

    /// A sequence's start (spec §2.5): an episode drawn in proportion to its length, a step
    /// of it uniformly but for its last (an episode's last stored step, or the newest step of
    /// the running one). A drawn stored step is redrawn while it is such a last step; after
    /// [`START_TRIES`] draws (a buffer of one-step episodes) the last draw stands.
    fn random_start(&self, rng: &mut Rng) -> usize {
        let mut pos = self.random_pos(rng);
        for _ in 1..START_TRIES {
            let (c, i) = self.at(pos);
            if c.flags[i] & LAST == 0 && pos != self.newest() {
                break;
            }
            pos = self.random_pos(rng);
        }
        pos
    }

    /// The first step of the episode that stored step `pos` belongs to, or the oldest stored
    /// step where that first step has been overwritten.
    fn episode_start(&self, pos: usize) -> usize {
        let cap = self.cfg.capacity;
        let (c, i) = self.at(pos);
        let since_oldest = (pos + cap - self.oldest()) % cap;
        let back = (c.back[i] as usize).min(since_oldest);
        (pos + cap - back) % cap
    }

    /// Samples `batch` sequences of `length` steps (spec §2.5): each starts in an episode drawn
    /// in proportion to its length, at a uniformly drawn step but its last; where the episode
    /// ends or the stored data runs out, the sequence continues at the first step of another
    /// episode drawn in proportion to its length (the running one included). is_first is set
    /// at index 0 of every sequence and at every such junction, so the RSSM never carries
    /// state across episodes. Cost: O(batch · length), whatever the size.
    pub fn sample(
        &self,
        batch: usize,
        length: usize,
        rng: &mut Rng,
        device: Device,
    ) -> Result<Batch> {
        if self.len == 0 {
            return Err(MawmError::Config(
                "cannot sample from an empty replay buffer".into(),
            ));
        }
        let mut rows = Rows::new(batch, length, self.action_dim);
        for b in 0..batch {
            let mut pos = self.random_start(rng);
            let mut junction = true;
            for t in 0..length {
                let flags = self.copy_row(pos, b * length + t, junction, &mut rows);
                let next = (pos + 1) % self.cfg.capacity;
                let ends = flags & LAST != 0 || next == self.head || {
                    let (nc, ni) = self.at(next);
                    nc.flags[ni] & FIRST != 0
                };
                if ends {
                    pos = self.episode_start(self.random_pos(rng));
                    junction = true;
                } else {
                    pos = next;
                    junction = false;
                }
            }
        }
        Ok(rows.into_batch(device))
    }

    /// The newest `length` stored steps (fewer if fewer are stored) as one sequence (B = 1),
    /// oldest first; is_first at index 0 and wherever an episode starts. For logging what the
    /// world model makes of the latest frames.
    pub fn recent(&self, length: usize, device: Device) -> Result<Batch> {
        let length = length.min(self.len);
        if length == 0 {
            return Err(MawmError::Config(
                "cannot read from an empty replay buffer".into(),
            ));
        }
        let cap = self.cfg.capacity;
        let mut rows = Rows::new(1, length, self.action_dim);
        for t in 0..length {
            let pos = (self.head + cap - length + t) % cap;
            self.copy_row(pos, t, t == 0, &mut rows);
        }
        Ok(rows.into_batch(device))
    }

    /// Copies stored step `pos` into row `k`; `start`: the row begins a sequence (is_first, and
    /// the stored a_{t−1} is not used). Returns the step's flags.
    fn copy_row(&self, pos: usize, k: usize, start: bool, rows: &mut Rows) -> u8 {
        let a = self.action_dim;
        let (c, i) = self.at(pos);
        rows.frames[k * FRAME_BYTES..(k + 1) * FRAME_BYTES]
            .copy_from_slice(&c.frames[i * FRAME_BYTES..(i + 1) * FRAME_BYTES]);
        unpack_mask(
            &c.masks[i * MASK_BYTES..(i + 1) * MASK_BYTES],
            &mut rows.masks[k * MASK_PIXELS..(k + 1) * MASK_PIXELS],
        );
        let flags = c.flags[i];
        if start || flags & FIRST != 0 {
            // A sequence start: the RSSM resets and the stored a_{t−1} is not used.
            rows.first[k] = 1.0;
        } else {
            rows.actions[k * a..(k + 1) * a].copy_from_slice(&c.actions[i * a..(i + 1) * a]);
        }
        rows.rewards[k] = c.rewards[i];
        rows.terminal[k] = (flags & TERMINAL != 0) as u8 as f32;
        flags
    }

    /// The oldest step still stored, as an index into every step ever added.
    pub fn first_stored(&self) -> u64 {
        self.added - self.len as u64
    }

    /// The stored steps `from..to` (indices into every step ever added) as the named tensors
    /// of a checkpoint segment, packed as stored: `frames` [n, 12288] u8, `masks` [n, 512] u8
    /// (bit-packed), `actions` (n, A) f32, `rewards` (n) f32, `flags` (n) u8.
    pub fn rows(&self, from: u64, to: u64) -> Result<Vec<(String, Tensor)>> {
        if from < self.first_stored() || to > self.added || from > to {
            return Err(MawmError::Shape(format!(
                "replay rows {from}..{to} requested; {}..{} are stored",
                self.first_stored(),
                self.added
            )));
        }
        let n = (to - from) as usize;
        let a = self.action_dim;
        let (mut f, mut m, mut act, mut r, mut fl) = (
            Vec::with_capacity(n * FRAME_BYTES),
            Vec::with_capacity(n * MASK_BYTES),
            Vec::with_capacity(n * a),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        let offset = (from - self.first_stored()) as usize;
        for k in 0..n {
            let pos = (self.oldest() + offset + k) % self.cfg.capacity;
            let (c, i) = self.at(pos);
            f.extend_from_slice(&c.frames[i * FRAME_BYTES..(i + 1) * FRAME_BYTES]);
            m.extend_from_slice(&c.masks[i * MASK_BYTES..(i + 1) * MASK_BYTES]);
            act.extend_from_slice(&c.actions[i * a..(i + 1) * a]);
            r.push(c.rewards[i]);
            fl.push(c.flags[i]);
        }
        let n = n as i64;
        Ok(vec![
            (
                "frames".into(),
                Tensor::from_slice(&f).view([n, FRAME_BYTES as i64]),
            ),
            (
                "masks".into(),
                Tensor::from_slice(&m).view([n, MASK_BYTES as i64]),
            ),
            (
                "actions".into(),
                Tensor::from_slice(&act).view([n, a as i64]),
            ),
            ("rewards".into(), Tensor::from_slice(&r)),
            ("flags".into(), Tensor::from_slice(&fl)),
        ])
    }

    /// Appends the rows of a segment written from [`Replay::rows`] (names after `prefix`),
    /// skipping its first `skip`; every tensor is checked for kind and shape. Returns the rows
    /// appended.
    pub fn push_rows(&mut self, t: &Loaded, prefix: &str, skip: i64) -> Result<i64> {
        self.push_rows_from(t, prefix, skip, false)
    }

    /// [`Replay::push_rows`]; with `gap`, the first row pushed is marked as an episode's first
    /// step (the rows before it in the buffer are not the ones that preceded it).
    pub fn push_rows_from(
        &mut self,
        t: &Loaded,
        prefix: &str,
        skip: i64,
        gap: bool,
    ) -> Result<i64> {
        let name = |k: &str| format!("{prefix}{k}");
        let a = self.action_dim as i64;
        let n = t.rows(&name("rewards"), Kind::Float, &[])?;
        t.checked(&name("frames"), Kind::Uint8, &[n, FRAME_BYTES as i64])?;
        t.checked(&name("masks"), Kind::Uint8, &[n, MASK_BYTES as i64])?;
        t.checked(&name("actions"), Kind::Float, &[n, a])?;
        t.checked(&name("flags"), Kind::Uint8, &[n])?;
        if !(0..=n).contains(&skip) {
            return Err(MawmError::Checkpoint {
                path: t.file().to_path_buf(),
                reason: format!("segment has {n} rows, {skip} of them to skip"),
            });
        }
        let frames = Vec::<u8>::try_from(
            t.get(&name("frames"))?
                .narrow(0, skip, n - skip)
                .flatten(0, -1),
        )?;
        let masks = Vec::<u8>::try_from(
            t.get(&name("masks"))?
                .narrow(0, skip, n - skip)
                .flatten(0, -1),
        )?;
        let actions = Vec::<f32>::try_from(
            t.get(&name("actions"))?
                .narrow(0, skip, n - skip)
                .flatten(0, -1),
        )?;
        let rewards = Vec::<f32>::try_from(t.get(&name("rewards"))?.narrow(0, skip, n - skip))?;
        let flags = Vec::<u8>::try_from(t.get(&name("flags"))?.narrow(0, skip, n - skip))?;
        let a = self.action_dim;
        for k in 0..rewards.len() {
            let pos = self.head;
            while pos / CHUNK >= self.chunks.len() {
                self.chunks.push(Chunk::new(a));
            }
            let c = &mut self.chunks[pos / CHUNK];
            let i = pos % CHUNK;
            c.frames[i * FRAME_BYTES..(i + 1) * FRAME_BYTES]
                .copy_from_slice(&frames[k * FRAME_BYTES..(k + 1) * FRAME_BYTES]);
            c.masks[i * MASK_BYTES..(i + 1) * MASK_BYTES]
                .copy_from_slice(&masks[k * MASK_BYTES..(k + 1) * MASK_BYTES]);
            c.actions[i * a..(i + 1) * a].copy_from_slice(&actions[k * a..(k + 1) * a]);
            c.rewards[i] = rewards[k];
            c.flags[i] = flags[k] | if gap && k == 0 { FIRST } else { 0 };
            self.advance();
        }
        Ok(n - skip)
    }

    /// Sets the count of steps ever added after a restore (the stored steps are its last ones).
    pub fn set_added(&mut self, added: u64) -> Result<()> {
        if added < self.len as u64 {
            return Err(MawmError::Shape(format!(
                "replay: {added} steps added but {} stored",
                self.len
            )));
        }
        self.added = added;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
