//! Motion masks (paper §3.2, Algorithm 1): a [`MotionMasker`] is reset with each episode's
//! first frame and then returns one binary mask per frame.
//!
//! [`Mog2`] is a Rust port of the adaptive Gaussian-mixture background subtractor of Zivkovic
//! (2004/2006) following the algorithm as OpenCV's MOG2 implements it (spec §2.4), with
//! OpenCV's defaults and shadow detection off. It is not claimed bit-identical to OpenCV; the
//! Python bridge offers OpenCV itself. [`FrameDiff`] is a simpler alternative.

use serde::{Deserialize, Serialize};

use crate::env::{FRAME_BYTES, FRAME_SIDE};
use crate::error::{MawmError, Result};

/// Pixels of one mask (64·64); masks hold 0 or 1 per pixel.
pub const MASK_PIXELS: usize = FRAME_SIDE * FRAME_SIDE;

/// Per-episode motion segmentation.
pub trait MotionMasker: Send {
    /// Starts a new episode: re-creates the background model and feeds it the first frame o_0
    /// ("Initialize parameters of GMM using o_0"). The mask of o_0 is all zeros (spec §2.4).
    fn reset(&mut self, first: &[u8]) -> Result<()>;
    /// m_t for the next frame of the episode: [`MASK_PIXELS`] values in {0, 1}.
    fn mask(&mut self, frame: &[u8]) -> Result<Vec<u8>>;
    /// Name and parameters, for logs.
    fn describe(&self) -> serde_json::Value;
    /// Full state for exact resume (`None` if not supported).
    fn snapshot(&self) -> Option<serde_json::Value> {
        None
    }
    /// Restores a state that [`MotionMasker::snapshot`] returned (the default cannot).
    fn restore(&mut self, _state: &serde_json::Value) -> Result<()> {
        Err(MawmError::Env(
            "this motion masker cannot restore snapshots".into(),
        ))
    }
}

fn check(frame: &[u8]) -> Result<()> {
    crate::env::check_frame(frame)
}

/// MOG2 parameters (OpenCV's `createBackgroundSubtractorMOG2()` defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mog2Config {
    /// Frames of history: the learning rate is 1/min(2n, history) (500).
    pub history: u32,
    /// Squared Mahalanobis threshold T_b for "background" (16).
    pub var_threshold: f32,
    /// Threshold T_g for "matches an existing component" (9).
    pub var_threshold_gen: f32,
    /// Initial, minimum and maximum component variance (15, 4, 75).
    pub var_init: f32,
    /// Lower bound of a component's variance.
    pub var_min: f32,
    /// Upper bound of a component's variance.
    pub var_max: f32,
    /// Cumulative weight T_B of the components that form the background (0.9).
    pub background_ratio: f32,
    /// Complexity reduction prior c_T (0.05).
    pub ct: f32,
    /// Components per pixel K (5).
    pub mixtures: usize,
}

impl Default for Mog2Config {
    fn default() -> Self {
        Self {
            history: 500,
            var_threshold: 16.0,
            var_threshold_gen: 9.0,
            var_init: 15.0,
            var_min: 4.0,
            var_max: 75.0,
            background_ratio: 0.9,
            ct: 0.05,
            mixtures: 5,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
struct Component {
    weight: f32,
    mean: [f32; 3],
    var: f32,
}

/// Adaptive GMM background subtraction, one model per episode.
#[derive(Debug, Clone)]
pub struct Mog2 {
    cfg: Mog2Config,
    /// K components per pixel, sorted by descending weight.
    comps: Vec<Component>,
    used: Vec<u8>,
    frames: u32,
}

#[derive(Serialize, Deserialize)]
struct Mog2State {
    comps: Vec<f32>,
    used: Vec<u8>,
    frames: u32,
}

impl Mog2 {
    /// A subtractor with these settings and no history.
    pub fn new(cfg: Mog2Config) -> Self {
        Self {
            comps: vec![Component::default(); MASK_PIXELS * cfg.mixtures],
            used: vec![0; MASK_PIXELS],
            frames: 0,
            cfg,
        }
    }

    /// Updates the model with one frame and returns its raw mask (0 background, 1 foreground).
    pub fn apply(&mut self, frame: &[u8]) -> Vec<u8> {
        self.frames += 1;
        let alpha = 1.0 / (2 * self.frames).min(self.cfg.history) as f32;
        let k = self.cfg.mixtures;
        let mut out = vec![0u8; MASK_PIXELS];
        for (px, o) in out.iter_mut().enumerate() {
            let x = [
                frame[3 * px] as f32,
                frame[3 * px + 1] as f32,
                frame[3 * px + 2] as f32,
            ];
            let g = &mut self.comps[px * k..(px + 1) * k];
            let used = &mut self.used[px];
            *o = Self::update_pixel(&self.cfg, g, used, x, alpha) as u8;
        }
        out
    }

    /// One pixel of Zivkovic's update; returns true for foreground.
    fn update_pixel(
        c: &Mog2Config,
        g: &mut [Component],
        used: &mut u8,
        x: [f32; 3],
        alpha: f32,
    ) -> bool {
        let alpha1 = 1.0 - alpha;
        let prune = -alpha * c.ct;
        let mut nmodes = *used as usize;
        let mut background = false;
        let mut fits = false;
        let mut total = 0.0f32;
        let mut mode = 0;
        while mode < nmodes {
            let mut weight = alpha1 * g[mode].weight + prune;
            let mut swaps = 0;
            if !fits {
                let var = g[mode].var;
                let d = [
                    g[mode].mean[0] - x[0],
                    g[mode].mean[1] - x[1],
                    g[mode].mean[2] - x[2],
                ];
                let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                if total < c.background_ratio && d2 < c.var_threshold * var {
                    background = true;
                }
                if d2 < c.var_threshold_gen * var {
                    fits = true;
                    weight += alpha;
                    let kk = alpha / weight;
                    for (m, dc) in g[mode].mean.iter_mut().zip(d) {
                        *m -= kk * dc;
                    }
                    g[mode].var = (var + kk * (d2 - var)).clamp(c.var_min, c.var_max);
                    // Move the component up while it outweighs its predecessor.
                    let mut i = mode;
                    while i > 0 && weight >= g[i - 1].weight {
                        g.swap(i, i - 1);
                        swaps += 1;
                        i -= 1;
                    }
                }
            }
            if weight < -prune {
                weight = 0.0;
                nmodes -= 1;
            }
            g[mode - swaps].weight = weight;
            total += weight;
            mode += 1;
        }
        if total > 0.0 {
            let inv = 1.0 / total;
            for comp in g.iter_mut().take(nmodes) {
                comp.weight *= inv;
            }
        }
        if !fits && alpha > 0.0 {
            let m = if nmodes == c.mixtures {
                c.mixtures - 1
            } else {
                nmodes += 1;
                nmodes - 1
            };
            if nmodes == 1 {
                g[m].weight = 1.0;
            } else {
                g[m].weight = alpha;
                for comp in g.iter_mut().take(nmodes - 1) {
                    comp.weight *= alpha1;
                }
            }
            g[m].mean = x;
            g[m].var = c.var_init;
            let mut i = nmodes - 1;
            while i > 0 && alpha >= g[i - 1].weight {
                g.swap(i, i - 1);
                i -= 1;
            }
        }
        *used = nmodes as u8;
        !background
    }
}

impl MotionMasker for Mog2 {
    fn reset(&mut self, first: &[u8]) -> Result<()> {
        check(first)?;
        *self = Mog2::new(self.cfg);
        let _ = self.apply(first);
        Ok(())
    }
    fn mask(&mut self, frame: &[u8]) -> Result<Vec<u8>> {
        check(frame)?;
        Ok(self.apply(frame))
    }
    fn describe(&self) -> serde_json::Value {
        serde_json::json!({ "kind": "mog2-rust", "params": self.cfg, "shadows": false })
    }
    /// The per-pixel model as flat arrays (5 values per component: weight, mean RGB,
    /// variance), which a checkpoint stores as tensors (see `crate::checkpoint::bulk`).
    fn snapshot(&self) -> Option<serde_json::Value> {
        let comps: Vec<f32> = self
            .comps
            .iter()
            .flat_map(|c| [c.weight, c.mean[0], c.mean[1], c.mean[2], c.var])
            .collect();
        serde_json::to_value(Mog2State {
            comps,
            used: self.used.clone(),
            frames: self.frames,
        })
        .ok()
    }
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        let s: Mog2State = serde_json::from_value(state.clone())?;
        if s.comps.len() != 5 * self.comps.len() || s.used.len() != MASK_PIXELS {
            return Err(MawmError::Env("MOG2 snapshot has the wrong size".into()));
        }
        for (c, v) in self.comps.iter_mut().zip(s.comps.chunks_exact(5)) {
            *c = Component {
                weight: v[0],
                mean: [v[1], v[2], v[3]],
                var: v[4],
            };
        }
        self.used = s.used;
        self.frames = s.frames;
        Ok(())
    }
}

/// Foreground where any channel changed by more than `threshold` since the previous frame.
#[derive(Debug, Clone)]
pub struct FrameDiff {
    threshold: u8,
    prev: Vec<u8>,
}

impl FrameDiff {
    /// A frame-difference masker: a pixel moves where a channel changed by more than `threshold`.
    pub fn new(threshold: u8) -> Self {
        Self {
            threshold,
            prev: vec![0; FRAME_BYTES],
        }
    }
}

impl MotionMasker for FrameDiff {
    fn reset(&mut self, first: &[u8]) -> Result<()> {
        check(first)?;
        self.prev.copy_from_slice(first);
        Ok(())
    }
    fn mask(&mut self, frame: &[u8]) -> Result<Vec<u8>> {
        check(frame)?;
        let m = (0..MASK_PIXELS)
            .map(|p| {
                (0..3).any(|c| frame[3 * p + c].abs_diff(self.prev[3 * p + c]) > self.threshold)
                    as u8
            })
            .collect();
        self.prev.copy_from_slice(frame);
        Ok(m)
    }
    fn describe(&self) -> serde_json::Value {
        serde_json::json!({ "kind": "frame-diff", "threshold": self.threshold })
    }
    fn snapshot(&self) -> Option<serde_json::Value> {
        Some(serde_json::json!({ "prev": self.prev }))
    }
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        let prev: Vec<u8> = serde_json::from_value(state["prev"].clone())?;
        check(&prev)?;
        self.prev = prev;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_with_square(x: usize, y: usize, bg: u8) -> Vec<u8> {
        let mut f = vec![0u8; FRAME_BYTES];
        for r in 0..FRAME_SIDE {
            for c in 0..FRAME_SIDE {
                let on = r >= y && r < y + 3 && c >= x && c < x + 3;
                let v = if on {
                    230
                } else {
                    bg.wrapping_add(((r * 7 + c * 13) % 23) as u8)
                };
                f[3 * (r * FRAME_SIDE + c)..3 * (r * FRAME_SIDE + c) + 3]
                    .copy_from_slice(&[v, v, v]);
            }
        }
        f
    }

    #[test]
    fn static_scene_is_empty_from_the_second_frame() {
        let mut m = Mog2::new(Mog2Config::default());
        let f = frame_with_square(10, 10, 40);
        // First frame: no components yet → everything foreground (the raw OpenCV behaviour).
        assert_eq!(
            m.apply(&f).iter().map(|&v| v as usize).sum::<usize>(),
            MASK_PIXELS
        );
        for _ in 0..5 {
            assert_eq!(m.apply(&f).iter().map(|&v| v as usize).sum::<usize>(), 0);
        }
    }

    #[test]
    fn moving_object_pixels_are_marked() {
        let mut m = Mog2::new(Mog2Config::default());
        m.reset(&frame_with_square(5, 30, 40)).unwrap();
        let mut last = vec![];
        for s in 1..=20 {
            last = m.mask(&frame_with_square(5 + s, 30, 40)).unwrap();
        }
        // The square now covers columns 25..28 of rows 30..33; its pixels are foreground.
        let mut on = 0;
        for r in 30..33 {
            for c in 25..28 {
                on += last[r * FRAME_SIDE + c] as usize;
            }
        }
        assert_eq!(on, 9);
        // Far from the path of the square nothing moves.
        let far: usize = (0..20)
            .flat_map(|r| (0..FRAME_SIDE).map(move |c| r * FRAME_SIDE + c))
            .map(|p| last[p] as usize)
            .sum();
        assert_eq!(far, 0);
        let total: usize = last.iter().map(|&v| v as usize).sum();
        assert!(
            total < 40,
            "only the square and a short ghost trail: {total}"
        );
    }

    #[test]
    fn shift_of_20_per_channel_is_foreground_against_a_fresh_component() {
        // Spec §11.4: d² = 3·20² = 1200 > 16·15 = 240.
        let mut m = Mog2::new(Mog2Config::default());
        let a = vec![100u8; FRAME_BYTES];
        let b = vec![120u8; FRAME_BYTES];
        m.apply(&a);
        assert!(m.apply(&b).iter().all(|&v| v == 1));
        // …while a change of 2 (d² = 12 < 240) is background.
        let mut m = Mog2::new(Mog2Config::default());
        m.apply(&a);
        assert!(m.apply(&vec![102u8; FRAME_BYTES]).iter().all(|&v| v == 0));
    }

    #[test]
    fn snapshot_restores_identically_and_bad_frames_are_errors() {
        let mut m = Mog2::new(Mog2Config::default());
        m.reset(&frame_with_square(5, 5, 40)).unwrap();
        m.mask(&frame_with_square(6, 5, 40)).unwrap();
        let snap = m.snapshot().unwrap();
        let mut n = Mog2::new(Mog2Config::default());
        n.restore(&snap).unwrap();
        assert_eq!(
            m.mask(&frame_with_square(7, 5, 40)).unwrap(),
            n.mask(&frame_with_square(7, 5, 40)).unwrap()
        );
        assert!(m.mask(&[0u8; 10]).is_err());
        let mut d = FrameDiff::new(10);
        d.reset(&frame_with_square(5, 5, 40)).unwrap();
        let mask = d.mask(&frame_with_square(6, 5, 40)).unwrap();
        assert_eq!(mask.iter().map(|&v| v as usize).sum::<usize>(), 6); // leading and trailing columns
    }
}
