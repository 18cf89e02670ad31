//! Visual shifts for evaluation (the paper's Appendix L tests visual generalisation): the same
//! environment — the same dynamics, rewards and episode ends for the same seed and actions —
//! seen with other pixels. An environment id takes one as a suffix, `ID@SHIFT`, wherever an id
//! goes (`mawm eval --env dot@moving_bg`, `mawm data record`, a study's `envs`), and
//! `mawm eval --run RUN --shift NAME` (or `--shifts all`) evaluates a trained agent under them.
//!
//! The shifts here act on frames, so any environment of their family can take them:
//! - `palette` (Atari, the synthetic tasks): each episode its own colour map — the channels
//!   permuted, each scaled by a gain in [0.5, 1.5] and offset by a bias in [−60, 60], clamped —
//!   drawn from the episode's reset seed (reproducible for a given evaluation seed);
//! - `moving_bg` (the synthetic tasks): every pixel but the dot's (the tasks' only pure
//!   (255, 60, 60) pixels) replaced by a procedural background of diagonal colour bands that
//!   drift each step, its colours, band width and drift drawn per episode. It is mawm's own
//!   moving background, not DMC-GB2's natural videos.
//!
//! DeepMind Control's shifts are applied inside the simulator by the Python bridge
//! (`python/mawm_bridge/dmc_shift.py`), and [`ShiftedEnv`] does not take them: `color_easy` and
//! `color_hard` are DMC-GB2's colour sets; `moving_bg_easy` and `moving_bg_hard` are mawm's
//! procedural moving background behind the sky (easy) or the sky and the floor (hard), standing in
//! for DMC-GB2's natural videos; `color_moving_bg_easy` and `color_moving_bg_hard` are both.

use serde_json::json;

use crate::env::space::ActionSpace;
use crate::env::synthetic::DotKind;
use crate::env::{Action, Env, Step, FRAME_SIDE};
use crate::error::{MawmError, Result};
use crate::rng::{mix, Rng};

/// A visual shift.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shift {
    /// A per-episode colour map of every pixel.
    Palette,
    /// A drifting procedural background behind the dot.
    MovingBg,
    /// DMC-GB2's `color_easy` colour sets (DeepMind Control, in the simulator).
    ColorEasy,
    /// DMC-GB2's `color_hard` colour sets (DeepMind Control, in the simulator).
    ColorHard,
    /// A procedural moving background in the sky (DeepMind Control, in the simulator).
    MovingBgEasy,
    /// A faster procedural moving background with discs in the sky and on the floor (DMC).
    MovingBgHard,
    /// `color_easy` and `moving_bg_easy` together (DMC).
    ColorMovingBgEasy,
    /// `color_hard` and `moving_bg_hard` together (DMC).
    ColorMovingBgHard,
}

/// The dot's colour in every synthetic task.
const DOT_RGB: [u8; 3] = [255, 60, 60];

impl Shift {
    /// Every shift, for listings and `--shifts all`.
    pub const ALL: [Shift; 8] = [
        Shift::Palette,
        Shift::MovingBg,
        Shift::ColorEasy,
        Shift::ColorHard,
        Shift::MovingBgEasy,
        Shift::MovingBgHard,
        Shift::ColorMovingBgEasy,
        Shift::ColorMovingBgHard,
    ];

    /// Its name in an id (`…@palette`).
    pub fn name(self) -> &'static str {
        match self {
            Shift::Palette => "palette",
            Shift::MovingBg => "moving_bg",
            Shift::ColorEasy => "color_easy",
            Shift::ColorHard => "color_hard",
            Shift::MovingBgEasy => "moving_bg_easy",
            Shift::MovingBgHard => "moving_bg_hard",
            Shift::ColorMovingBgEasy => "color_moving_bg_easy",
            Shift::ColorMovingBgHard => "color_moving_bg_hard",
        }
    }

    /// What it does and what takes it, for `mawm envs`.
    pub fn describe(self) -> &'static str {
        match self {
            Shift::Palette => "a per-episode colour map of every pixel (Atari, synthetic)",
            Shift::MovingBg => "a drifting procedural background behind the dot (synthetic)",
            Shift::ColorEasy => "DMC-GB2's easy colour sets for floor, body and sky (DMC)",
            Shift::ColorHard => "DMC-GB2's hard colour sets for floor, body and sky (DMC)",
            Shift::MovingBgEasy => "mawm's procedural moving background in the sky (DMC)",
            Shift::MovingBgHard => {
                "mawm's faster moving background with discs, sky and floor (DMC)"
            }
            Shift::ColorMovingBgEasy => "color_easy and moving_bg_easy together (DMC)",
            Shift::ColorMovingBgHard => "color_hard and moving_bg_hard together (DMC)",
        }
    }

    /// Whether the simulator applies it (the Python bridge), not [`ShiftedEnv`].
    pub fn in_simulator(self) -> bool {
        !matches!(self, Shift::Palette | Shift::MovingBg)
    }

    /// The shift of that name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Whether an environment of base id `base` can take it.
    pub fn applies_to(self, base: &str) -> bool {
        let dot = DotKind::from_id(base).is_some();
        let atari = base.starts_with("atari:") || base.starts_with("ALE/");
        match self {
            Shift::Palette => dot || atari,
            Shift::MovingBg => dot,
            _ => base.starts_with("dmc:"),
        }
    }

    /// The shifts that environment `base` can take.
    pub fn of(base: &str) -> Vec<Shift> {
        Self::ALL
            .into_iter()
            .filter(|s| s.applies_to(base))
            .collect()
    }

    /// Splits `ID@SHIFT` into its base id and shift, checking both go together; an id without
    /// `@` has none.
    pub fn split(id: &str) -> Result<(&str, Option<Shift>)> {
        let Some((base, name)) = id.split_once('@') else {
            return Ok((id, None));
        };
        let names = || Self::ALL.map(|s| s.name()).join(", ");
        let shift = Self::from_name(name).ok_or_else(|| {
            MawmError::Env(format!(
                "`{id}`: unknown shift `{name}`; the shifts are {} (see `mawm envs`)",
                names()
            ))
        })?;
        if !shift.applies_to(base) {
            let takes = Self::of(base);
            let hint = if takes.is_empty() {
                format!("`{base}` takes none")
            } else {
                format!(
                    "`{base}` takes {}",
                    takes
                        .iter()
                        .map(|s| s.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            return Err(MawmError::Env(format!(
                "`{id}`: the shift `{name}` does not apply to `{base}` ({}; {hint})",
                shift.describe()
            )));
        }
        Ok((base, Some(shift)))
    }
}

/// What a shift draws at an episode's start.
#[derive(Debug, Clone, Copy)]
struct Draw {
    perm: [usize; 3],
    gain: [f32; 3],
    bias: [f32; 3],
    /// Two band colours, the band period (px) and the drift (px per step) of `moving_bg`.
    colours: [[f32; 3]; 2],
    period: f32,
    drift: f32,
}

impl Draw {
    fn new(seed: u64) -> Self {
        let mut rng = Rng::new(mix(seed, "visual shift"));
        let mut perm = [0, 1, 2];
        for i in (1..3).rev() {
            perm.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let mut u = |lo: f64, hi: f64| (lo + (hi - lo) * rng.unit()) as f32;
        let gain = [u(0.5, 1.5), u(0.5, 1.5), u(0.5, 1.5)];
        let bias = [u(-60.0, 60.0), u(-60.0, 60.0), u(-60.0, 60.0)];
        // Band colours avoid strong reds, so the dot stays the only one.
        let mut colour = || [u(0.0, 150.0), u(30.0, 230.0), u(30.0, 230.0)];
        let colours = [colour(), colour()];
        Self {
            perm,
            gain,
            bias,
            colours,
            period: u(6.0, 20.0),
            drift: u(1.0, 3.0),
        }
    }
}

/// An environment seen through a [`Shift`].
pub struct ShiftedEnv {
    inner: Box<dyn Env>,
    shift: Shift,
    draw: Draw,
    t: u64,
    resets: u64,
}

impl ShiftedEnv {
    /// `inner` (whose id `Shift::split` checked) seen through `shift`, a frame-level shift.
    pub fn new(inner: Box<dyn Env>, shift: Shift) -> Result<Self> {
        if shift.in_simulator() {
            return Err(MawmError::Env(format!(
                "the shift `{}` is applied inside the simulator: build the environment with it in its id",
                shift.name()
            )));
        }
        Ok(Self {
            inner,
            shift,
            draw: Draw::new(0),
            t: 0,
            resets: 0,
        })
    }

    fn apply(&self, frame: &mut [u8]) {
        let d = &self.draw;
        match self.shift {
            Shift::Palette => {
                for px in frame.chunks_exact_mut(3) {
                    let c = [px[0], px[1], px[2]];
                    for i in 0..3 {
                        let v = d.gain[i] * f32::from(c[d.perm[i]]) + d.bias[i];
                        px[i] = v.clamp(0.0, 255.0) as u8;
                    }
                }
            }
            Shift::MovingBg => {
                let offset = d.drift * self.t as f32;
                for (k, px) in frame.chunks_exact_mut(3).enumerate() {
                    if px == DOT_RGB {
                        continue;
                    }
                    let (r, c) = ((k / FRAME_SIDE) as f32, (k % FRAME_SIDE) as f32);
                    let phase = ((r + c + offset) / d.period).rem_euclid(1.0);
                    let w = 0.5 + 0.5 * (std::f32::consts::TAU * phase).sin();
                    for (out, (a, b)) in px.iter_mut().zip(d.colours[0].iter().zip(&d.colours[1])) {
                        *out = (w * a + (1.0 - w) * b).clamp(0.0, 255.0) as u8;
                    }
                }
            }
            // Refused by `new`: the simulator applies them.
            _ => {}
        }
    }
}

impl Env for ShiftedEnv {
    fn action_space(&self) -> ActionSpace {
        self.inner.action_space()
    }

    fn frame_shape(&self) -> [usize; 3] {
        self.inner.frame_shape()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<u8>> {
        let mut frame = self.inner.reset(seed)?;
        self.resets += 1;
        // Reproducible per reset seed; without one, per episode count.
        self.draw = Draw::new(seed.unwrap_or(self.resets));
        self.t = 0;
        self.apply(&mut frame);
        Ok(frame)
    }

    fn step(&mut self, action: &Action) -> Result<Step> {
        let mut step = self.inner.step(action)?;
        self.t += 1;
        self.apply(&mut step.frame);
        Ok(step)
    }

    fn protocol(&self) -> serde_json::Value {
        let mut p = self.inner.protocol();
        let shift = json!({"name": self.shift.name(), "what": self.shift.describe()});
        match p.as_object_mut() {
            Some(o) => {
                o.insert("shift".into(), shift);
                p
            }
            None => json!({"env": p, "shift": shift}),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::synthetic::DotEnv;

    fn play(env: &mut dyn Env, seed: u64) -> (Vec<Vec<u8>>, Vec<f32>) {
        let mut frames = vec![env.reset(Some(seed)).unwrap()];
        let mut rewards = Vec::new();
        for t in 0..40 {
            let s = env.step(&Action::Discrete(t % 5)).unwrap();
            frames.push(s.frame);
            rewards.push(s.reward);
        }
        (frames, rewards)
    }

    #[test]
    fn a_shift_changes_the_pixels_not_the_dynamics_and_repeats_per_seed() {
        for shift in Shift::of("dot") {
            let (clean_f, clean_r) = play(&mut DotEnv::new(DotKind::Dot, 3), 11);
            let mut shifted =
                ShiftedEnv::new(Box::new(DotEnv::new(DotKind::Dot, 3)), shift).unwrap();
            let (f, r) = play(&mut shifted, 11);
            assert_eq!(r, clean_r, "{shift:?}: the same rewards");
            assert!(
                f.iter().zip(&clean_f).all(|(a, b)| a != b),
                "{shift:?}: other pixels"
            );
            let (again, _) = play(&mut shifted, 11);
            assert_eq!(again, f, "{shift:?}: the same draw for the same seed");
            let (other, _) = play(&mut shifted, 12);
            assert_ne!(other[0], f[0], "{shift:?}: another seed, another draw");
        }
        // The moving background moves, and the dot keeps its pixels.
        let mut e =
            ShiftedEnv::new(Box::new(DotEnv::new(DotKind::Dot, 3)), Shift::MovingBg).unwrap();
        let (f, _) = play(&mut e, 5);
        assert_ne!(f[1], f[2]);
        let dots = |fr: &[u8]| fr.chunks_exact(3).filter(|p| *p == DOT_RGB).count();
        assert_eq!(dots(&f[3]), 9);
    }

    #[test]
    fn a_bad_shift_or_a_shift_on_the_wrong_environment_names_both() {
        assert_eq!(Shift::split("dot").unwrap(), ("dot", None));
        assert_eq!(
            Shift::split("atari:pong@palette").unwrap(),
            ("atari:pong", Some(Shift::Palette))
        );
        let e = Shift::split("dot@sepia").unwrap_err().to_string();
        assert!(
            e.contains("sepia") && e.contains("palette, moving_bg"),
            "{e}"
        );
        let e = Shift::split("atari:pong@moving_bg")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("moving_bg") && e.contains("`atari:pong` takes palette"),
            "{e}"
        );
        let e = Shift::split("gym:CartPole-v1@palette")
            .unwrap_err()
            .to_string();
        assert!(e.contains("takes none"), "{e}");
    }
}
