//! A run's configuration as layers, each over the last: the preset, the suite protocol of the
//! environment (only for `paper`: the CPU presets keep their own schedules), the mode (MAWM or
//! plain DreamerV3, [`Mode::apply`]), the `--config` file, then each `--set`. Anything the user names therefore overrides the protocol.

use std::path::Path;

use anyhow::{Context, Result};
use mawm_core::{Config, Mode, Preset, Protocol};

use crate::registry;

/// The layered configuration and the protocol that was applied under the user's layers.
#[derive(Debug, Clone)]
pub struct Layered {
    pub cfg: Config,
    pub preset: Preset,
    pub mode: Mode,
    pub protocol: Option<Protocol>,
}

/// `file` is the path and text of a `--config` file.
pub fn layer(
    preset: Preset,
    mode: Mode,
    env: Option<&str>,
    file: Option<(&Path, &str)>,
    sets: &[String],
) -> Result<Layered> {
    let mut cfg = Config::preset(preset);
    let protocol = match (preset, env) {
        (Preset::Paper, Some(id)) => registry::protocol_of(id),
        _ => None,
    };
    if let Some(p) = &protocol {
        p.apply(&mut cfg.train);
    }
    cfg = mode.apply(cfg);
    if let Some((path, text)) = file {
        cfg = cfg
            .merge_toml(text)
            .with_context(|| format!("in config file {}", path.display()))?;
    }
    for s in sets {
        cfg = cfg.set(s).with_context(|| format!("--set {s}"))?;
    }
    Ok(Layered {
        cfg,
        preset,
        mode,
        protocol,
    })
}

/// What `mawm info` and `mawm train` say about the protocol of `env` under `l`.
pub fn protocol_line(l: &Layered, env: &str) -> String {
    match (&l.protocol, registry::protocol_of(env)) {
        (Some(p), _) => {
            let o = p.overridden(&l.cfg.train);
            if o.is_empty() {
                format!("protocol: {}, paper §4.1–4.2", p.describe())
            } else {
                format!(
                    "protocol: {}, paper §4.1–4.2; overridden: {}",
                    p.describe(),
                    o.join(", ")
                )
            }
        }
        (None, Some(p)) => format!(
            "protocol: none applied (the `{}` preset keeps its own schedule; the {} protocol applies to `paper`)",
            l.preset,
            p.name()
        ),
        (None, None) => format!("protocol: none ({env} belongs to no benchmark suite)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_protocol_applies_to_paper_only_and_the_user_overrides_it() {
        let a = layer(Preset::Paper, Mode::Mawm, Some("atari:pong"), None, &[]).unwrap();
        assert_eq!(a.protocol, Some(Protocol::ATARI_100K));
        assert_eq!(a.cfg.train.final_evaluation_episodes(), 100);
        let d = layer(
            Preset::Paper,
            Mode::Mawm,
            Some("dmc:cheetah_run"),
            None,
            &[],
        )
        .unwrap();
        assert_eq!(d.cfg.train.steps, 500_000);
        assert!(protocol_line(&d, "dmc:cheetah_run").contains("DeepMind Control"));
        let o = layer(
            Preset::Paper,
            Mode::Mawm,
            Some("dmc:cheetah_run"),
            None,
            &["train.steps=1000".into()],
        )
        .unwrap();
        assert_eq!(o.cfg.train.steps, 1000);
        assert!(protocol_line(&o, "dmc:cheetah_run").contains("overridden: train.steps = 1000"));
        let t = layer(Preset::Tiny, Mode::Mawm, Some("atari:pong"), None, &[]).unwrap();
        assert_eq!(t.protocol, None);
        assert_eq!(t.cfg.train.steps, Config::preset(Preset::Tiny).train.steps);
        assert!(protocol_line(&t, "atari:pong").contains("none applied"));
        let dot = layer(Preset::Paper, Mode::Mawm, Some("dot"), None, &[]).unwrap();
        assert_eq!(dot.protocol, None);
    }
}
