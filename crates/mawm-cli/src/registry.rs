//! Environment ids the CLI knows, and how to build them.

use anyhow::{bail, Result};
use mawm_core::env::motion::Mog2;
use mawm_core::env::motion::Mog2Config;
use mawm_core::env::motion::MotionMasker;
use mawm_core::env::shift::{Shift, ShiftedEnv};
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::env::Env;

/// One row of `mawm envs`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EnvInfo {
    pub id: String,
    pub suite: &'static str,
    pub description: String,
    pub available: bool,
}

/// Every environment id: the synthetic ones, and the benchmark ones the Python bridge serves.
pub fn list() -> Vec<EnvInfo> {
    let mut v: Vec<EnvInfo> = DotKind::ALL
        .iter()
        .map(|k| {
            let (random, optimal) = k.reference_returns();
            EnvInfo {
                id: k.id().to_string(),
                suite: "synthetic",
                description: format!(
                    "3×3-px dot to steer to the centre; {} (random ≈ {random}, optimal ≈ {optimal})",
                    k.scene()
                ),
                available: true,
            }
        })
        .collect();
    for (game, random, human) in mawm_core::stats::scores::ATARI_100K {
        v.push(EnvInfo {
            id: format!("atari:{}", snake(game)),
            suite: "atari100k",
            description: format!(
                "ALE/{game}-v5, Atari 100k protocol (random {random}, human {human})"
            ),
            available: true,
        });
    }
    for task in DMC_TASKS {
        v.push(EnvInfo {
            id: format!("dmc:{task}"),
            suite: "dmc",
            description: "DeepMind Control, pixels 64×64, action repeat 2".into(),
            available: true,
        });
    }
    v.push(EnvInfo {
        id: "gym:<id>".into(),
        suite: "gymnasium",
        description: "any gymnasium id with rgb_array rendering, e.g. gym:CartPole-v1 (64×64)"
            .into(),
        available: true,
    });
    v.push(EnvInfo {
        id: "py:<module>:<factory>".into(),
        suite: "python",
        description: "an environment of your own (on PYTHONPATH): factory(seed) returns a \
                      gymnasium-style env (rgb_array render or image observations, as gym:<id>) \
                      or an object with mawm's protocol (action_space(), protocol(), reset(seed), \
                      step(action) -> (frame, reward, terminated, truncated))"
            .into(),
        available: true,
    });
    v
}

/// DeepMind Control tasks of the paper (Tables 2 and 12).
pub const DMC_TASKS: [&str; 20] = [
    "acrobot_swingup",
    "cartpole_balance",
    "cartpole_balance_sparse",
    "cartpole_swingup",
    "cartpole_swingup_sparse",
    "cheetah_run",
    "cup_catch",
    "finger_spin",
    "finger_turn_easy",
    "finger_turn_hard",
    "hopper_hop",
    "hopper_stand",
    "pendulum_swingup",
    "quadruped_run",
    "quadruped_walk",
    "reacher_easy",
    "reacher_hard",
    "walker_run",
    "walker_stand",
    "walker_walk",
];

fn snake(game: &str) -> String {
    let mut s = String::new();
    for (i, c) in game.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            s.push('_');
        }
        s.push(c.to_ascii_lowercase());
    }
    s
}

/// Builds the environment `id` seeded with `seed`; `ID@SHIFT` sees it through a visual shift
/// (`mawm_core::env::shift`).
pub fn make(id: &str, seed: u64) -> Result<Box<dyn Env>> {
    let (base, shift) = Shift::split(id)?;
    Ok(match shift {
        // DeepMind Control's colours are set in the simulator: the bridge reads the whole id.
        Some(s) if s.in_simulator() => python_env(id, seed)?,
        Some(s) => Box::new(ShiftedEnv::new(make_base(base, seed)?, s)?),
        None => make_base(base, seed)?,
    })
}

fn make_base(id: &str, seed: u64) -> Result<Box<dyn Env>> {
    if let Some(kind) = DotKind::from_id(id) {
        return Ok(Box::new(DotEnv::new(kind, seed)));
    }
    check_id(id)?;
    python_env(id, seed)
}

#[cfg(feature = "python")]
fn python_env(id: &str, seed: u64) -> Result<Box<dyn Env>> {
    Ok(Box::new(mawm_py::PyEnv::make(id, seed)?))
}

#[cfg(not(feature = "python"))]
fn python_env(id: &str, _seed: u64) -> Result<Box<dyn Env>> {
    bail!("`{id}` runs through the Python bridge, and this mawm was built without it (`--no-default-features`); rebuild with the default `python` feature, or use a Rust environment ({})", rust_ids())
}

#[cfg(not(feature = "python"))]
fn rust_ids() -> String {
    DotKind::ALL
        .iter()
        .map(|k| k.id())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Checks that `id` names an environment this binary knows, without building it (the Python
/// environments are only checked for their prefix).
pub fn check_id(id: &str) -> Result<()> {
    let (id, _) = Shift::split(id)?;
    if DotKind::from_id(id).is_some() || is_python(id) {
        return Ok(());
    }
    bail!(
        "unknown environment `{id}`; valid: {} (see `mawm envs`)",
        valid_ids()
    )
}

fn is_python(id: &str) -> bool {
    ["atari:", "dmc:", "gym:", "ALE/", "py:"]
        .iter()
        .any(|p| id.starts_with(p))
}

fn valid_ids() -> String {
    let v: Vec<&str> = DotKind::ALL.iter().map(|k| k.id()).collect();
    format!(
        "{}, atari:<game> (e.g. atari:pong or ALE/Pong-v5), dmc:<domain>_<task> \
         (e.g. dmc:cheetah_run), gym:<gymnasium id>, py:<module>:<factory>",
        v.join(", ")
    )
}

/// The motion masker for `id`: OpenCV's MOG2 through the bridge for the Python environments (the
/// paper's masks), the Rust MOG2 port for the synthetic ones.
pub fn masker(id: &str) -> Result<Box<dyn MotionMasker>> {
    if is_python(id) {
        python_masker()
    } else {
        Ok(Box::new(Mog2::new(Mog2Config::default())))
    }
}

#[cfg(feature = "python")]
fn python_masker() -> Result<Box<dyn MotionMasker>> {
    Ok(Box::new(mawm_py::CvMog2::new(Default::default())?))
}

#[cfg(not(feature = "python"))]
fn python_masker() -> Result<Box<dyn MotionMasker>> {
    bail!("OpenCV's MOG2 runs through the Python bridge, and this mawm was built without it (`--no-default-features`)")
}

/// The benchmark protocol of an environment id (Atari 100k or DeepMind Control), if any.
pub fn protocol_of(id: &str) -> Option<mawm_core::env::protocol::Protocol> {
    use mawm_core::env::protocol::Protocol;
    use mawm_core::env::protocol::Suite;
    if id.starts_with("atari:") || id.starts_with("ALE/") {
        Some(Protocol::of(Suite::Atari100k))
    } else if id.starts_with("dmc:") {
        Some(Protocol::of(Suite::Dmc))
    } else {
        None
    }
}

/// The Atari game of an id, for human-normalised scores.
pub fn atari_game(id: &str) -> Option<&'static str> {
    let id = id.split('@').next().unwrap_or(id);
    let name = id
        .strip_prefix("atari:")
        .or_else(|| id.strip_prefix("ALE/").map(|s| s.trim_end_matches("-v5")))?;
    mawm_core::stats::scores::atari_game(name).map(|(g, _, _)| g)
}
