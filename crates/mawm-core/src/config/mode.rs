//! Which agent a configuration describes: MAWM as configured, or plain DreamerV3 at the same
//! sizes. The one definition of the baseline: studies (`mode = "dreamerv3"`), `mawm train
//! --mode`, `mawm info --mode` and the update benchmark all go through [`Mode::apply`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::Config;
use crate::error::{MawmError, Result};

/// The agent a run trains.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// MAWM: the configuration as layered, every addition as its switches say (default).
    #[default]
    Mawm,
    /// Plain DreamerV3: [`super::WorldModelConfig::plain_dreamerv3`] over the preset's world
    /// model; behaviour learning and the schedule unchanged.
    Dreamerv3,
}

impl Mode {
    /// Every mode, for listings.
    pub const ALL: [Mode; 2] = [Mode::Mawm, Mode::Dreamerv3];

    /// `cfg` as this mode trains it.
    pub fn apply(self, mut cfg: Config) -> Config {
        if self == Mode::Dreamerv3 {
            cfg.wm = cfg.wm.plain_dreamerv3();
        }
        cfg
    }

    /// The name flags and files use (`mawm`, `dreamerv3`).
    pub fn name(self) -> &'static str {
        match self {
            Mode::Mawm => "mawm",
            Mode::Dreamerv3 => "dreamerv3",
        }
    }
}

impl FromStr for Mode {
    type Err = MawmError;
    fn from_str(s: &str) -> Result<Self> {
        let s = s.trim().to_ascii_lowercase();
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                MawmError::Config(format!("unknown mode `{s}` (expected mawm or dreamerv3)"))
            })
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;
    use crate::config::VideoTarget;

    #[test]
    fn dreamerv3_switches_off_every_addition_and_nothing_else() {
        for p in Preset::ALL {
            let base = Config::preset(p);
            assert_eq!(Mode::Mawm.apply(base.clone()), base);
            let plain = Mode::Dreamerv3.apply(base.clone());
            assert_eq!(plain.wm, base.wm.plain_dreamerv3());
            assert!(!plain.wm.motion_predictor && !plain.wm.encoder.cbam);
            assert!(!plain.wm.loss.harmonizers && !plain.wm.loss.amas);
            assert_eq!(plain.wm.loss.motion_weight, 0.0);
            assert_eq!(plain.wm.video_target, VideoTarget::Reconstruction);
            assert_eq!((plain.behavior, plain.train), (base.behavior, base.train));
        }
        assert_eq!("DreamerV3".parse::<Mode>().unwrap(), Mode::Dreamerv3);
        assert!(format!("{}", "dreamer".parse::<Mode>().unwrap_err()).contains("expected"));
    }
}
