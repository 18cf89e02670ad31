//! Explicit, savable randomness.
//!
//! torch's generator is one global per process, shared by every thread, and tch cannot read
//! its state back; sampling through it would make runs depend on whatever else draws numbers
//! and would make exact resume impossible. Instead:
//! - sampling (latents, actions, replay) draws from an [`Rng`] passed explicitly, whose state
//!   is three numbers that a checkpoint stores;
//! - parameter initialisation draws from a stream derived from (init seed, variable name), so a
//!   model's initial weights depend only on the seed and the names, not on construction order or
//!   on other threads. The init seed is per thread ([`with_init_seed`]).

use std::cell::Cell;

use rand::{Rng as _, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

/// A seedable random stream (ChaCha8) that produces tensors.
#[derive(Debug, Clone)]
pub struct Rng {
    inner: ChaCha8Rng,
    seed: u64,
}

/// The complete state of an [`Rng`]: restoring it continues the same stream exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    pub seed: u64,
    pub stream: u64,
    /// Position in the stream, in 32-bit words (as a decimal string: JSON numbers are f64).
    pub word_pos: String128,
}

/// A u128 that serialises as a decimal string.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct String128(pub u128);

impl Serialize for String128 {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.0.to_string())
    }
}

impl<'de> Deserialize<'de> for String128 {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map(String128).map_err(serde::de::Error::custom)
    }
}

impl Rng {
    /// A stream seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            inner: ChaCha8Rng::seed_from_u64(seed),
            seed,
        }
    }

    /// An independent stream for a named purpose (e.g. "replay", "env"), derived from the seed.
    pub fn fork(&self, purpose: &str) -> Self {
        Self::new(mix(self.seed, purpose))
    }

    /// The stream's state, for checkpoints.
    pub fn state(&self) -> RngState {
        RngState {
            seed: self.seed,
            stream: self.inner.get_stream(),
            word_pos: String128(self.inner.get_word_pos()),
        }
    }

    /// The stream at a saved state.
    pub fn from_state(s: &RngState) -> Self {
        let mut inner = ChaCha8Rng::seed_from_u64(s.seed);
        inner.set_stream(s.stream);
        inner.set_word_pos(s.word_pos.0);
        Self {
            inner,
            seed: s.seed,
        }
    }

    /// A u64 (for seeding environments and the like).
    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// Uniform integer in [0, n).
    pub fn below(&mut self, n: u64) -> u64 {
        self.inner.random_range(0..n.max(1))
    }

    /// Uniform f64 in [0, 1).
    pub fn unit(&mut self) -> f64 {
        self.inner.random::<f64>()
    }

    /// Uniform floats strictly inside (0, 1), shape `size`.
    pub fn uniform(&mut self, size: &[i64], device: Device) -> Tensor {
        let n: i64 = size.iter().product();
        // 24 random bits, centred in their cell: never exactly 0 or 1.
        let v: Vec<f32> = (0..n)
            .map(|_| ((self.inner.next_u32() >> 8) as f32 + 0.5) / 16_777_216.0)
            .collect();
        Tensor::from_slice(&v).view(size).to_device(device)
    }

    /// Standard normal floats (Box–Muller on two uniforms), shape `size`.
    pub fn normal(&mut self, size: &[i64], device: Device) -> Tensor {
        let u1 = self.uniform(size, device);
        let u2 = self.uniform(size, device);
        box_muller(&u1, &u2)
    }

    /// Uniform sampling noise strictly inside (0, 1), shape `size`, made where it is used: on
    /// the CPU exactly [`Rng::uniform`]; on any other device [`hash_uniform`] of one key drawn
    /// from this stream, computed on that device — no host↔device copy, and the stream
    /// advances by one word pair per call, so a saved [`RngState`] still resumes exactly.
    pub fn noise(&mut self, size: &[i64], device: Device) -> Tensor {
        if device == Device::Cpu && !HASHED_NOISE.with(|h| h.get()) {
            self.uniform(size, device)
        } else {
            let key = self.next_u64();
            hash_uniform(key, size, device)
        }
    }
}

/// Box–Muller: standard normals from two uniform tensors of one shape.
pub fn box_muller(u1: &Tensor, u2: &Tensor) -> Tensor {
    (u1.log() * -2.0).sqrt() * (u2 * (2.0 * std::f64::consts::PI)).cos()
}

/// One 32-bit mixing round on int64 tensors holding values below 2³² (the "lowbias32" hash
/// shape: xor-shift, multiply, xor-shift, multiply, xor-shift). The multipliers are below
/// 2³¹, so every product stays below 2⁶³: plain int64 arithmetic, identical on every device.
fn mix32(x: &Tensor) -> Tensor {
    const MASK: i64 = 0xffff_ffff;
    let x = x.bitwise_xor_tensor(&x.bitwise_right_shift_tensor_scalar(16));
    let x = (x * 0x21f0_aaad_i64).bitwise_and(MASK);
    let x = x.bitwise_xor_tensor(&x.bitwise_right_shift_tensor_scalar(15));
    let x = (x * 0x735a_2d97_i64).bitwise_and(MASK);
    x.bitwise_xor_tensor(&x.bitwise_right_shift_tensor_scalar(15))
}

/// Counter-based uniforms: element i is a hash of (key, i), 24 bits centred in their cell as
/// in [`Rng::uniform`], so never exactly 0 or 1. Computed entirely on `device`.
pub fn hash_uniform(key: u64, size: &[i64], device: Device) -> Tensor {
    let n: i64 = size.iter().product();
    let (k0, k1) = ((key & 0xffff_ffff) as i64, (key >> 32) as i64);
    let i = Tensor::arange(n, (tch::Kind::Int64, device));
    let h = mix32(&mix32(&i.bitwise_xor(k0)).bitwise_xor(k1));
    let bits = h
        .bitwise_right_shift_tensor_scalar(8)
        .to_kind(tch::Kind::Float);
    ((bits + 0.5) / 16_777_216.0).view(size)
}

/// Sampling noise drawn in one go and handed out piece by piece in order. On the CPU the
/// pieces are exactly what drawing each of them from the [`Rng`] in turn would give (one
/// stream, consumed in the same order); on a GPU the whole tape is one hashed draw, so a
/// recurrent loop costs one noise call instead of one per step.
pub struct Noise {
    flat: Tensor,
    pos: i64,
}

impl Noise {
    /// `total` uniforms from `rng` on `device` ([`Rng::noise`]).
    pub fn draw(rng: &mut Rng, total: i64, device: Device) -> Self {
        Self {
            flat: rng.noise(&[total], device),
            pos: 0,
        }
    }

    /// The next uniforms, shape `size`.
    pub fn uniform(&mut self, size: &[i64]) -> Tensor {
        let n: i64 = size.iter().product();
        debug_assert!(
            self.pos + n <= self.flat.size()[0],
            "noise tape too short: {} + {n} > {}",
            self.pos,
            self.flat.size()[0]
        );
        let piece = self.flat.narrow(0, self.pos, n).view(size);
        self.pos += n;
        piece
    }

    /// The next standard normals, shape `size` (Box–Muller on the next two pieces, as
    /// [`Rng::normal`]).
    pub fn normal(&mut self, size: &[i64]) -> Tensor {
        let u1 = self.uniform(size);
        let u2 = self.uniform(size);
        box_muller(&u1, &u2)
    }
}

/// A 64-bit mix of a seed and a name (FNV-1a over the name, then SplitMix64 finalisation).
pub fn mix(seed: u64, name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

thread_local! {
    static INIT_SEED: Cell<u64> = const { Cell::new(0) };
    static HASHED_NOISE: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with [`Rng::noise`] on this thread drawing device-style hashed noise on the CPU
/// too: the code path a GPU run takes, so tests exercise it here, and a CPU run can
/// reproduce a GPU run's random numbers.
pub fn with_hashed_noise<R>(f: impl FnOnce() -> R) -> R {
    let old = HASHED_NOISE.with(|h| h.replace(true));
    let out = f();
    HASHED_NOISE.with(|h| h.set(old));
    out
}

/// Runs `f` (typically model construction) with parameter-initialisation seed `seed` on this
/// thread, restoring the previous seed afterwards.
pub fn with_init_seed<R>(seed: u64, f: impl FnOnce() -> R) -> R {
    let old = INIT_SEED.with(|s| s.replace(seed));
    let out = f();
    INIT_SEED.with(|s| s.set(old));
    out
}

/// The stream that initialises the variable called `name` (its full var-store path).
pub fn init_rng(name: &str) -> Rng {
    Rng::new(mix(INIT_SEED.with(|s| s.get()), name))
}

impl Rng {
    /// Uniform floats in [lo, hi), shape `size` (for initialisation).
    pub fn uniform_range(&mut self, size: &[i64], lo: f64, hi: f64, device: Device) -> Tensor {
        self.uniform(size, device) * (hi - lo) + lo
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn state_round_trip_continues_the_stream() {
        let mut a = Rng::new(42);
        let _ = a.uniform(&[100], Device::Cpu);
        let st = a.state();
        let json = serde_json::to_string(&st).unwrap();
        let mut b = Rng::from_state(&serde_json::from_str(&json).unwrap());
        assert!(a
            .uniform(&[7], Device::Cpu)
            .equal(&b.uniform(&[7], Device::Cpu)));
        assert_eq!(a.next_u64(), b.next_u64());
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = Rng::new(1);
        let u = r.uniform(&[100_000], Device::Cpu);
        assert!(u.min().double_value(&[]) > 0.0 && u.max().double_value(&[]) < 1.0);
        assert!((u.mean(Kind::Float).double_value(&[]) - 0.5).abs() < 0.01);
        let n = r.normal(&[100_000], Device::Cpu);
        assert!(n.mean(Kind::Float).double_value(&[]).abs() < 0.01);
        assert!((n.std(true).double_value(&[]) - 1.0).abs() < 0.01);
    }

    #[test]
    fn hashed_uniforms_are_uniform_independent_and_deterministic() {
        let n = 200_000;
        let u = hash_uniform(0x1234_5678_9abc_def0, &[n], Device::Cpu);
        assert!(u.min().double_value(&[]) > 0.0 && u.max().double_value(&[]) < 1.0);
        let mean = u.mean(Kind::Float).double_value(&[]);
        let var = u.var(true).double_value(&[]);
        assert!((mean - 0.5).abs() < 0.005, "{mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.002, "{var}");
        // 20 equal bins: χ² with 19 degrees of freedom stays far below 60 for a uniform source.
        let counts = (&u * 20.0)
            .to_kind(Kind::Int64)
            .bincount::<&Tensor>(None, 20);
        let e = n as f64 / 20.0;
        let chi2: f64 = Vec::<i64>::try_from(&counts)
            .unwrap()
            .iter()
            .map(|c| (*c as f64 - e).powi(2) / e)
            .sum();
        assert!(chi2 < 60.0, "χ² = {chi2}");
        // Neighbouring indices are uncorrelated.
        let a = u.narrow(0, 0, n - 1) - 0.5;
        let b = u.narrow(0, 1, n - 1) - 0.5;
        let corr = (&a * &b).mean(Kind::Float).double_value(&[]) / var;
        assert!(corr.abs() < 0.01, "lag-1 correlation {corr}");
        // Same key → same numbers; another key → other numbers.
        assert!(u.equal(&hash_uniform(0x1234_5678_9abc_def0, &[n], Device::Cpu)));
        let other = hash_uniform(0x1234_5678_9abc_def1, &[n], Device::Cpu);
        let same = u.eq_tensor(&other).to_kind(Kind::Float).mean(Kind::Float);
        assert!(same.double_value(&[]) < 0.001);
    }

    #[test]
    fn a_noise_tape_hands_out_the_stream_in_order() {
        let mut a = Rng::new(9);
        let mut tape = Noise::draw(&mut a, 2 * 3 + 4 + 2 * 5, Device::Cpu);
        let mut b = Rng::new(9);
        assert!(tape
            .uniform(&[2, 3])
            .equal(&b.uniform(&[2, 3], Device::Cpu)));
        assert!(tape.uniform(&[4]).equal(&b.uniform(&[4], Device::Cpu)));
        assert!(tape.normal(&[5]).equal(&b.normal(&[5], Device::Cpu)));
        assert_eq!(a.state(), b.state());
    }

    #[test]
    fn init_streams_depend_on_seed_and_name_only() {
        let a = with_init_seed(3, || init_rng("wm.encoder.conv1.weight").next_u64());
        let b = with_init_seed(3, || init_rng("wm.encoder.conv1.weight").next_u64());
        let c = with_init_seed(4, || init_rng("wm.encoder.conv1.weight").next_u64());
        let d = with_init_seed(3, || init_rng("wm.encoder.conv2.weight").next_u64());
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        assert_ne!(
            Rng::new(5).fork("replay").next_u64(),
            Rng::new(5).fork("env").next_u64()
        );
    }
}
