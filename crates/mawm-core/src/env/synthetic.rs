//! Synthetic environments in the paper's spirit, deterministic per seed, written in Rust.
//!
//! All four show a 3×3-pixel red dot on a textured 64×64 background; the dot starts at a random
//! position and every step inside an unmarked 20×20 zone at the centre pays 1, every other step 0:
//! the dot's position alone decides the reward (it must find and stay in the zone). Seeing a
//! 9-pixel object (0.2 % of the frame) is what MAWM's motion focus is for and what a
//! reconstruction loss neglects.
//! Episodes last [`EPISODE_STEPS`] steps (truncation, never termination).
//!
//! | id | background | actions | random return | optimal return |
//! |---|---|---|---|---|
//! | `dot` | static texture | 5 discrete (stay, left, right, up, down), 2 px | ≈ 6.7 | ≈ 56.9 |
//! | `dot-scroll` | texture scrolling (3, 2) px per step: MOG2 masks flood, AMAS switches off | as `dot` | ≈ 6.7 | ≈ 56.9 |
//! | `dot-continuous` | static texture | velocity in [−1, 1]², ×3 px | ≈ 6.6 | ≈ 60.8 |
//! | `dot-texture` | static, high-detail texture drawn afresh each episode | as `dot` | ≈ 6.7 | ≈ 56.9 |
//!
//! `dot-texture` is where the paper's argument is sharpest: its background (2×2-pixel cells of
//! saturated colours with per-pixel noise, never as red as the dot) carries far more detail
//! than the dot, is useless for the reward, and changes every episode, so reconstructing it is
//! expensive and predicting it is pointless once seen.
//!
//! The returns are averages over 2,000 episodes measured by this module's tests (seeds 1 and 2) (uniform random
//! actions, and the greedy [`DotEnv::oracle_action`]), which check them with a tolerance.

use rand::{Rng as _, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::env::space::ActionSpace;
use crate::env::{Action, Env, Step, FRAME_BYTES, FRAME_SIDE};
use crate::error::{MawmError, Result};

/// Steps per episode.
pub const EPISODE_STEPS: usize = 64;
const DOT: usize = 3;
const CENTRE: f32 = (FRAME_SIDE - DOT) as f32 / 2.0;
const MAX_POS: f32 = (FRAME_SIDE - DOT) as f32;
/// Seeds the background texture (fixed: the scene is part of the environment, not of a run).
const TEXTURE_SEED: u64 = 0x7e57;
/// Half-width of the rewarded zone around the centre.
const ZONE: f32 = 10.0;

/// Which synthetic environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DotKind {
    /// Static textured background, discrete actions.
    Dot,
    /// Scrolling background (heavy camera-like motion), discrete actions.
    DotScroll,
    /// Static background, continuous velocity actions.
    DotContinuous,
    /// Static high-detail background drawn afresh at each reset, discrete actions.
    DotTexture,
}

impl DotKind {
    /// Every task, for listings.
    pub const ALL: [DotKind; 4] = [
        DotKind::Dot,
        DotKind::DotScroll,
        DotKind::DotContinuous,
        DotKind::DotTexture,
    ];

    /// Its environment id (`dot`, `dot-texture`, …).
    pub fn id(self) -> &'static str {
        match self {
            DotKind::Dot => "dot",
            DotKind::DotScroll => "dot-scroll",
            DotKind::DotContinuous => "dot-continuous",
            DotKind::DotTexture => "dot-texture",
        }
    }

    /// The task with environment id `id`.
    pub fn from_id(id: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.id() == id)
    }

    /// The scene and actions in a few words (`mawm envs`).
    pub fn scene(self) -> &'static str {
        match self {
            DotKind::Dot => "static texture",
            DotKind::DotScroll => "scrolling texture: AMAS switches the motion term off",
            DotKind::DotContinuous => "static texture, continuous velocity actions",
            DotKind::DotTexture => "high-detail texture drawn afresh each episode",
        }
    }

    /// Documented mean returns (random policy, greedy oracle) — see the module table.
    pub fn reference_returns(self) -> (f64, f64) {
        match self {
            DotKind::Dot | DotKind::DotScroll | DotKind::DotTexture => (6.7, 56.9),
            DotKind::DotContinuous => (6.6, 60.8),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct DotState {
    x: f32,
    y: f32,
    t: usize,
    scroll: (usize, usize),
    /// (seed, word position) of the episode-start stream.
    rng_seed: u64,
    rng_pos: String,
    /// `dot-texture`: the seed of this episode's background.
    #[serde(default)]
    texture_seed: Option<u64>,
}

/// The synthetic environment family described in the module docs.
#[derive(Debug, Clone)]
pub struct DotEnv {
    kind: DotKind,
    texture: Vec<u8>,
    rng: ChaCha8Rng,
    rng_seed: u64,
    x: f32,
    y: f32,
    t: usize,
    scroll: (usize, usize),
    /// `dot-texture`: the seed the current background was drawn from.
    texture_seed: Option<u64>,
}

/// A high-detail background (`dot-texture`): 2×2-pixel cells of colours drawn over most of
/// the RGB cube but for strong reds (red ≤ 150, green and blue ≥ 30), plus per-pixel noise.
fn detailed_texture(seed: u64) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let side = FRAME_SIDE / 2;
    let cells: Vec<[u8; 3]> = (0..side * side)
        .map(|_| {
            [
                rng.random_range(0..150),
                rng.random_range(30..200),
                rng.random_range(30..200),
            ]
        })
        .collect();
    let mut texture = vec![0u8; FRAME_BYTES];
    for r in 0..FRAME_SIDE {
        for c in 0..FRAME_SIDE {
            let cell = cells[(r / 2) * side + c / 2];
            for ch in 0..3 {
                texture[3 * (r * FRAME_SIDE + c) + ch] = cell[ch] + rng.random_range(0..25);
            }
        }
    }
    texture
}

impl DotEnv {
    /// `seed` fixes the episode starts. The background texture is part of the environment and
    /// the same for every seed, so training and evaluation copies show the same scene.
    pub fn new(kind: DotKind, seed: u64) -> Self {
        let mut tex_rng = ChaCha8Rng::seed_from_u64(TEXTURE_SEED);
        // A muted texture: 8×8-pixel cells of greens and browns, plus faint per-pixel noise.
        let cells: Vec<[u8; 3]> = (0..8 * 8)
            .map(|_| {
                [
                    tex_rng.random_range(40..75),
                    tex_rng.random_range(60..100),
                    tex_rng.random_range(35..65),
                ]
            })
            .collect();
        let mut texture = vec![0u8; FRAME_BYTES];
        for r in 0..FRAME_SIDE {
            for c in 0..FRAME_SIDE {
                let cell = cells[(r / 8) * 8 + c / 8];
                for ch in 0..3 {
                    texture[3 * (r * FRAME_SIDE + c) + ch] =
                        cell[ch].saturating_add(tex_rng.random_range(0..6));
                }
            }
        }
        Self {
            kind,
            texture,
            rng: ChaCha8Rng::seed_from_u64(seed),
            rng_seed: seed,
            x: 0.0,
            y: 0.0,
            t: 0,
            scroll: (0, 0),
            texture_seed: None,
        }
    }

    /// Which task this is.
    pub fn kind(&self) -> DotKind {
        self.kind
    }

    /// The dot's position (column, row of its top-left pixel).
    pub fn position(&self) -> (f32, f32) {
        (self.x, self.y)
    }

    /// 1 while the dot is inside the unmarked central 20×20 zone, else 0.
    fn reward(&self) -> f32 {
        ((self.x - CENTRE).abs() <= ZONE && (self.y - CENTRE).abs() <= ZONE) as u8 as f32
    }

    fn render(&self) -> Vec<u8> {
        let mut f = vec![0u8; FRAME_BYTES];
        let (sx, sy) = self.scroll;
        for r in 0..FRAME_SIDE {
            let tr = (r + sy) % FRAME_SIDE;
            for c in 0..FRAME_SIDE {
                let tc = (c + sx) % FRAME_SIDE;
                let src = 3 * (tr * FRAME_SIDE + tc);
                f[3 * (r * FRAME_SIDE + c)..3 * (r * FRAME_SIDE + c) + 3]
                    .copy_from_slice(&self.texture[src..src + 3]);
            }
        }
        let (x0, y0) = (self.x.round() as usize, self.y.round() as usize);
        for r in y0..(y0 + DOT).min(FRAME_SIDE) {
            for c in x0..(x0 + DOT).min(FRAME_SIDE) {
                f[3 * (r * FRAME_SIDE + c)..3 * (r * FRAME_SIDE + c) + 3]
                    .copy_from_slice(&[255, 60, 60]);
            }
        }
        f
    }

    /// The greedy optimal action: move towards the centre along the larger offset.
    pub fn oracle_action(&self) -> Action {
        let (dx, dy) = (CENTRE - self.x, CENTRE - self.y);
        match self.kind {
            DotKind::DotContinuous => Action::Continuous(vec![
                (dx / 3.0).clamp(-1.0, 1.0),
                (dy / 3.0).clamp(-1.0, 1.0),
            ]),
            _ => {
                if dx.abs() < 1.0 && dy.abs() < 1.0 {
                    Action::Discrete(0)
                } else if dx.abs() >= dy.abs() {
                    Action::Discrete(if dx < 0.0 { 1 } else { 2 })
                } else {
                    Action::Discrete(if dy < 0.0 { 3 } else { 4 })
                }
            }
        }
    }
}

impl Env for DotEnv {
    fn action_space(&self) -> ActionSpace {
        match self.kind {
            DotKind::DotContinuous => ActionSpace::Continuous {
                low: vec![-1.0; 2],
                high: vec![1.0; 2],
            },
            _ => ActionSpace::Discrete { n: 5 },
        }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<u8>> {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
            self.rng_seed = s;
        }
        self.x = self.rng.random_range(0..=MAX_POS as u32) as f32;
        self.y = self.rng.random_range(0..=MAX_POS as u32) as f32;
        self.t = 0;
        self.scroll = (0, 0);
        if self.kind == DotKind::DotTexture {
            let seed = self.rng.random::<u64>();
            self.texture = detailed_texture(seed);
            self.texture_seed = Some(seed);
        }
        Ok(self.render())
    }

    fn step(&mut self, action: &Action) -> Result<Step> {
        let (dx, dy) = match (self.kind, action) {
            (DotKind::DotContinuous, Action::Continuous(v)) if v.len() == 2 => {
                (3.0 * v[0].clamp(-1.0, 1.0), 3.0 * v[1].clamp(-1.0, 1.0))
            }
            (DotKind::Dot | DotKind::DotScroll | DotKind::DotTexture, Action::Discrete(i))
                if *i < 5 =>
            {
                [(0.0, 0.0), (-2.0, 0.0), (2.0, 0.0), (0.0, -2.0), (0.0, 2.0)][*i]
            }
            _ => {
                return Err(MawmError::Env(format!(
                    "{} got an invalid action {action:?}",
                    self.kind.id()
                )))
            }
        };
        self.x = (self.x + dx).clamp(0.0, MAX_POS);
        self.y = (self.y + dy).clamp(0.0, MAX_POS);
        if self.kind == DotKind::DotScroll {
            self.scroll = (
                (self.scroll.0 + 3) % FRAME_SIDE,
                (self.scroll.1 + 2) % FRAME_SIDE,
            );
        }
        self.t += 1;
        Ok(Step {
            frame: self.render(),
            reward: self.reward(),
            terminated: false,
            truncated: self.t >= EPISODE_STEPS,
        })
    }

    fn protocol(&self) -> serde_json::Value {
        serde_json::json!({ "id": self.kind.id(), "suite": "synthetic", "episode_steps": EPISODE_STEPS, "frame": [64, 64, 3] })
    }

    fn snapshot(&self) -> Option<serde_json::Value> {
        serde_json::to_value(DotState {
            x: self.x,
            y: self.y,
            t: self.t,
            scroll: self.scroll,
            rng_seed: self.rng_seed,
            rng_pos: self.rng.get_word_pos().to_string(),
            texture_seed: self.texture_seed,
        })
        .ok()
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        let s: DotState = serde_json::from_value(state.clone())?;
        let pos: u128 = s
            .rng_pos
            .parse()
            .map_err(|_| MawmError::Env("bad dot snapshot".into()))?;
        self.rng = ChaCha8Rng::seed_from_u64(s.rng_seed);
        self.rng.set_word_pos(pos);
        self.rng_seed = s.rng_seed;
        self.x = s.x;
        self.y = s.y;
        self.t = s.t;
        self.scroll = s.scroll;
        if let (DotKind::DotTexture, Some(seed)) = (self.kind, s.texture_seed) {
            self.texture = detailed_texture(seed);
        }
        self.texture_seed = s.texture_seed;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::motion::{Mog2, Mog2Config, MotionMasker};

    fn mean_return(kind: DotKind, episodes: usize, oracle: bool) -> f64 {
        let mut env = DotEnv::new(kind, 1);
        let mut pick = ChaCha8Rng::seed_from_u64(2);
        let mut total = 0.0;
        for _ in 0..episodes {
            env.reset(None).unwrap();
            loop {
                let a = if oracle {
                    env.oracle_action()
                } else if kind == DotKind::DotContinuous {
                    Action::Continuous(vec![
                        pick.random_range(-1.0..1.0),
                        pick.random_range(-1.0..1.0),
                    ])
                } else {
                    Action::Discrete(pick.random_range(0..5))
                };
                let s = env.step(&a).unwrap();
                total += s.reward as f64;
                if s.is_last() {
                    break;
                }
            }
        }
        total / episodes as f64
    }

    #[test]
    fn documented_returns_hold() {
        let measured: Vec<(DotKind, f64, f64)> = DotKind::ALL
            .iter()
            .map(|&k| (k, mean_return(k, 2000, false), mean_return(k, 2000, true)))
            .collect();
        for (kind, r, o) in &measured {
            eprintln!("{}: random {r:.2}, oracle {o:.2}", kind.id());
        }
        for (kind, r, o) in measured {
            let (random, optimal) = kind.reference_returns();
            assert!(
                (r - random).abs() < 0.8,
                "{}: random {r:.2} vs documented {random}",
                kind.id()
            );
            assert!(
                (o - optimal).abs() < 0.8,
                "{}: optimal {o:.2} vs documented {optimal}",
                kind.id()
            );
        }
    }

    #[test]
    fn deterministic_per_seed_and_snapshots_restore() {
        let run = |seed| {
            let mut e = DotEnv::new(DotKind::Dot, seed);
            let mut frames = vec![e.reset(None).unwrap()];
            for i in 0..10 {
                frames.push(e.step(&Action::Discrete(i % 5)).unwrap().frame);
            }
            frames
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
        // Seeds change the dot's start, never the scene: the first frames of two seeds differ
        // at most at the two dots' 2 × 9 pixels.
        let (a, b) = (&run(3)[0], &run(4)[0]);
        let differing = (0..FRAME_BYTES / 3)
            .filter(|&p| a[3 * p..3 * p + 3] != b[3 * p..3 * p + 3])
            .count();
        assert!((1..=18).contains(&differing), "{differing} pixels differ");
        let mut e = DotEnv::new(DotKind::DotScroll, 5);
        e.reset(None).unwrap();
        e.step(&Action::Discrete(2)).unwrap();
        let snap = e.snapshot().unwrap();
        let mut f = DotEnv::new(DotKind::DotScroll, 5);
        f.restore(&snap).unwrap();
        assert_eq!(
            e.step(&Action::Discrete(4)).unwrap().frame,
            f.step(&Action::Discrete(4)).unwrap().frame
        );
        assert_eq!(e.reset(None).unwrap(), f.reset(None).unwrap());
        assert!(e.step(&Action::Continuous(vec![0.0, 0.0])).is_err());
    }

    #[test]
    fn dot_texture_draws_a_detailed_background_each_episode_and_restores_it() {
        let mut e = DotEnv::new(DotKind::DotTexture, 9);
        let first = e.reset(None).unwrap();
        let second = e.reset(None).unwrap();
        let pixels = |f: &[u8]| f.chunks(3).map(|p| [p[0], p[1], p[2]]).collect::<Vec<_>>();
        let differing = pixels(&first)
            .iter()
            .zip(pixels(&second))
            .filter(|(a, b)| **a != *b)
            .count();
        assert!(
            differing > 4000,
            "only {differing} pixels changed between episodes"
        );
        // Far more detail than `dot`'s muted 8×8 cells: mean absolute difference of
        // horizontal neighbours.
        let detail = |f: &[u8]| {
            let mut sum = 0u64;
            for r in 0..FRAME_SIDE {
                for c in 0..FRAME_SIDE - 1 {
                    for ch in 0..3 {
                        let (a, b) = (
                            f[3 * (r * FRAME_SIDE + c) + ch],
                            f[3 * (r * FRAME_SIDE + c + 1) + ch],
                        );
                        sum += u64::from(a.abs_diff(b));
                    }
                }
            }
            sum as f64 / (FRAME_SIDE * (FRAME_SIDE - 1) * 3) as f64
        };
        let plain = DotEnv::new(DotKind::Dot, 9).reset(None).unwrap();
        assert!(
            detail(&second) > 10.0 * detail(&plain),
            "{} vs {}",
            detail(&second),
            detail(&plain)
        );
        // The dot's red appears nowhere in the background.
        assert!(pixels(&e.texture).iter().all(|p| p[0] <= 175 && p[1] >= 30));
        // Deterministic per seed; a snapshot restores the background with the rest.
        let mut f = DotEnv::new(DotKind::DotTexture, 9);
        f.reset(None).unwrap();
        assert_eq!(f.reset(None).unwrap(), second);
        e.step(&Action::Discrete(1)).unwrap();
        let mut g = DotEnv::new(DotKind::DotTexture, 1);
        g.reset(None).unwrap();
        g.restore(&e.snapshot().unwrap()).unwrap();
        assert_eq!(
            e.step(&Action::Discrete(3)).unwrap().frame,
            g.step(&Action::Discrete(3)).unwrap().frame
        );
        // The same dynamics and rewards as `dot` for the same seed and actions.
        let mut d = DotEnv::new(DotKind::Dot, 4);
        let mut t = DotEnv::new(DotKind::DotTexture, 4);
        d.reset(None).unwrap();
        t.reset(None).unwrap();
        for i in 0..64 {
            let (a, b) = (
                d.step(&Action::Discrete(i % 5)).unwrap(),
                t.step(&Action::Discrete(i % 5)).unwrap(),
            );
            assert_eq!(
                (a.reward, a.truncated, d.position()),
                (b.reward, b.truncated, t.position())
            );
        }
    }

    #[test]
    fn scrolling_background_floods_the_motion_mask() {
        let fg_fraction = |kind| {
            let mut e = DotEnv::new(kind, 0);
            let mut m = Mog2::new(Mog2Config::default());
            m.reset(&e.reset(None).unwrap()).unwrap();
            let mut fg = 0usize;
            for _ in 0..20 {
                fg += m
                    .mask(&e.step(&Action::Discrete(2)).unwrap().frame)
                    .unwrap()
                    .iter()
                    .map(|&v| v as usize)
                    .sum::<usize>();
            }
            fg as f64 / (20.0 * 4096.0)
        };
        let still = fg_fraction(DotKind::Dot);
        let scroll = fg_fraction(DotKind::DotScroll);
        // Static: only the dot and its trail (well under r_dizzy = 5 %); scrolling: far above.
        assert!(still < 0.01, "{still}");
        assert!(scroll > 0.05, "{scroll}");
    }
}
