//! A trained agent for deployment: only what acting needs — the encoder, the RSSM
//! and the actor — loaded from a training checkpoint or from an exported policy
//! ([`export`]), with every tensor checked. No replay, optimiser or Python.
//!
//! ```no_run
//! use mawm_core::agent::policy::Policy;
//! let mut policy = Policy::load("runs/dot-1/checkpoint".as_ref(), tch::Device::Cpu)?;
//! policy.reset();
//! let frame = vec![0u8; 64 * 64 * 3];
//! let action = policy.act(&frame)?;
//! # Ok::<(), mawm_core::MawmError>(())
//! ```

use std::path::Path;

use tch::{nn, Device, Tensor};

use crate::agent::acting::{act, ActingNets};
use crate::agent::{ActCarry, Agent};
use crate::behavior::actor::Actor;
use crate::checkpoint::{self, write_checkpoint, Manifest};
use crate::config::Config;
use crate::env::frame_tensor;
use crate::env::space::ActionSpace;
use crate::env::{check_frame, Action};
use crate::error::{MawmError, Result};
use crate::rng::{with_init_seed, Rng};
use crate::world_model::encoder::Encoder;
use crate::world_model::rssm::Rssm;

/// Tensor-name prefixes acting reads.
const PREFIXES: [&str; 3] = ["params/wm/encoder/", "params/wm/rssm/", "params/actor/"];

/// The acting networks of a trained agent, and the state of the episode being played.
pub struct Policy {
    vs: nn::VarStore,
    encoder: Encoder,
    rssm: Rssm,
    actor: Actor,
    cfg: Config,
    space: ActionSpace,
    carry: Option<ActCarry>,
    first: bool,
    explore: bool,
    rng: Rng,
}

fn action_space_of(m: &Manifest, dir: &Path) -> Result<ActionSpace> {
    serde_json::from_value(m.extra["action_space"].clone()).map_err(|e| MawmError::Checkpoint {
        path: dir.to_path_buf(),
        reason: format!("no action space in the manifest: {e}"),
    })
}

impl Policy {
    /// Loads the policy at `path`: a run's checkpoint root (its `latest`), one checkpoint
    /// directory, or a directory written by [`export`]. Acts with the actor's mode (latents
    /// still sampled, seeded 0) until [`Policy::sampled`].
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let (at, manifest, tensors) = checkpoint::open(path, Device::Cpu)?;
        let cfg: Config =
            serde_json::from_value(manifest.config.clone()).map_err(|e| MawmError::Checkpoint {
                path: at.dir.clone(),
                reason: format!("config: {e}"),
            })?;
        cfg.validate()?;
        let space = action_space_of(&manifest, &at.dir)?;
        let policy = Self::build(cfg, space, device);
        load_into(&policy.vs, |key, like| tensors.checked_like(key, like))?;
        Ok(policy)
    }

    /// The acting part of an agent in memory (e.g. right after training), copied: the policy
    /// acts as [`Policy::load`] of that agent's checkpoint would. `cfg` is the agent's
    /// configuration; a variable whose shape differs from it is an error.
    pub fn from_agent(cfg: &Config, agent: &Agent) -> Result<Self> {
        cfg.validate()?;
        let policy = Self::build(cfg.clone(), agent.action_space().clone(), agent.device());
        let vars = agent.var_store().variables();
        load_into(&policy.vs, |key, like| {
            let name = key.trim_start_matches("params/").replace('/', ".");
            let src = vars
                .get(&name)
                .ok_or_else(|| MawmError::Shape(format!("the agent has no variable `{name}`")))?;
            if src.size() != like.size() || src.kind() != like.kind() {
                return Err(MawmError::Shape(format!(
                    "`{name}`: the agent has {:?} {:?}, the configuration gives {:?} {:?}",
                    src.kind(),
                    src.size(),
                    like.kind(),
                    like.size()
                )));
            }
            Ok(src)
        })?;
        Ok(policy)
    }

    /// The acting networks for `cfg` and `space`, initialised (to be overwritten).
    fn build(cfg: Config, space: ActionSpace, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let wm = &root / "wm";
        let (encoder, rssm, actor) = with_init_seed(0, || {
            let encoder = Encoder::new(
                &(&wm / "encoder"),
                &cfg.wm.encoder,
                cfg.wm.image_size,
                cfg.wm.image_channels,
            );
            let rssm = Rssm::new(
                &(&wm / "rssm"),
                &cfg.wm.rssm,
                space.dim(),
                encoder.embed_dim(),
            );
            let actor = Actor::new(
                &(&root / "actor"),
                cfg.wm.rssm.feat_dim(),
                &space,
                &cfg.behavior.actor,
            );
            (encoder, rssm, actor)
        });
        Self {
            vs,
            encoder,
            rssm,
            actor,
            cfg,
            space,
            carry: None,
            first: true,
            explore: false,
            rng: Rng::new(0),
        }
    }

    /// Samples actions from the actor (seeded), instead of its mode.
    pub fn sampled(mut self, seed: u64) -> Self {
        self.explore = true;
        self.rng = Rng::new(seed);
        self
    }

    /// Seeds the latent and action sampling.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.rng = Rng::new(seed);
        self
    }

    /// The action space it acts in.
    pub fn action_space(&self) -> &ActionSpace {
        &self.space
    }

    /// The configuration of the run it came from.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Starts a new episode: the next frame is its first.
    pub fn reset(&mut self) {
        self.carry = None;
        self.first = true;
    }

    /// The action for `frame` (64×64×3 u8, HWC), continuing the episode.
    pub fn act(&mut self, frame: &[u8]) -> Result<Action> {
        check_frame(frame).map_err(|e| MawmError::Shape(e.to_string()))?;
        let nets = ActingNets {
            encoder: &self.encoder,
            rssm: &self.rssm,
            actor: &self.actor,
            z_num: self.cfg.wm.rssm.z_num,
            action_dim: self.space.dim(),
        };
        let frames = frame_tensor(frame).to_device(self.vs.device());
        let (a, carry) = act(
            &nets,
            &frames,
            &[self.first],
            self.carry.as_ref(),
            self.explore,
            &mut self.rng,
        );
        self.carry = Some(carry);
        self.first = false;
        let v = Vec::<f32>::try_from(a.squeeze_dim(0).to_device(Device::Cpu))?;
        Ok(Action::from_vec(&v, &self.space))
    }
}

/// Copies every variable of `vs` from `source(key, like)` (keys `params/<path>`), which checks
/// kind and shape against `like`.
fn load_into<'a>(
    vs: &nn::VarStore,
    mut source: impl FnMut(&str, &Tensor) -> Result<&'a Tensor>,
) -> Result<()> {
    let mut vars: Vec<_> = vs.variables().into_iter().collect();
    // In name order, so that the first mismatch reported is always the same one.
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| {
        for (n, v) in vars {
            let key = format!("params/{}", n.replace('.', "/"));
            let src = source(&key, &v)?;
            v.shallow_clone().f_copy_(src)?;
        }
        Ok(())
    })
}

/// Writes the acting part of the checkpoint at `from` (see [`Policy::load`]) to `to`: the
/// encoder, RSSM and actor tensors and a manifest with the configuration and action space.
/// Returns the number of tensors written.
pub fn export(from: &Path, to: &Path) -> Result<usize> {
    let (at, manifest, tensors) = checkpoint::open(from, Device::Cpu)?;
    let space = action_space_of(&manifest, &at.dir)?;
    let keep: Vec<(String, tch::Tensor)> = tensors
        .names()
        .into_iter()
        .filter(|n| PREFIXES.iter().any(|p| n.starts_with(p)))
        .map(|n| Ok((n.clone(), tensors.get(&n)?.shallow_clone())))
        .collect::<Result<_>>()?;
    if keep.is_empty() {
        return Err(MawmError::Checkpoint {
            path: at.dir.clone(),
            reason: "holds no encoder, RSSM or actor tensors".into(),
        });
    }
    let mut m = Manifest::new(manifest.config.clone());
    m.counters = manifest.counters.clone();
    m.extra =
        serde_json::json!({ "kind": "policy", "action_space": space, "exported_from": at.dir });
    write_checkpoint(to, &keep, &m)?;
    Ok(keep.len())
}
