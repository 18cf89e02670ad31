//! Layering: a run's configuration as layers, each over the last — the preset, the benchmark
//! protocol, the mode, a TOML file, then `key=value` overrides — with unknown keys as errors that
//! name them; and what a resumed run may change (the schedule).

use std::path::Path;

use super::{Config, Mode, Preset};
use crate::env::protocol::Protocol;
use crate::error::{MawmError, Result};

/// The layers of a run's configuration, in the order [`Config::layered`] applies them.
#[derive(Debug, Clone, Copy)]
pub struct Layers<'a> {
    /// The preset the layers start from.
    pub preset: Preset,
    /// The environment's benchmark protocol, applied to the training schedule under the
    /// user's layers (so anything the user names overrides it).
    pub protocol: Option<Protocol>,
    /// MAWM or plain DreamerV3 ([`Mode::apply`]).
    pub mode: Mode,
    /// A TOML file: its path (for messages) and its text.
    pub file: Option<(&'a Path, &'a str)>,
    /// `key=value` overrides, applied in order.
    pub sets: &'a [String],
}

impl Config {
    /// The configuration the layers give: the preset, the protocol, the mode, the file, then
    /// each override.
    pub fn layered(l: &Layers) -> Result<Self> {
        let mut cfg = Config::preset(l.preset);
        if let Some(p) = &l.protocol {
            p.apply(&mut cfg.train);
        }
        cfg = l.mode.apply(cfg);
        if let Some((path, text)) = l.file {
            cfg = cfg.merge_toml(text).map_err(|e| match e {
                MawmError::Config(m) => {
                    MawmError::Config(format!("in config file {}: {m}", path.display()))
                }
                other => other,
            })?;
        }
        for s in l.sets {
            cfg = cfg.set(s)?;
        }
        Ok(cfg)
    }

    /// Merges a TOML document over this configuration (only the keys it names change).
    pub fn merge_toml(&self, text: &str) -> Result<Self> {
        let overlay: toml::Value =
            toml::from_str(text).map_err(|e| MawmError::Config(format!("config file: {e}")))?;
        let mut base = serde_json::to_value(self)?;
        merge_json(&mut base, serde_json::to_value(overlay)?, "")?;
        Self::from_json(base)
    }

    /// Applies one `key=value` override, e.g. `wm.loss.amas=false` or `train.steps=5000`.
    /// The value is read as TOML (numbers, booleans, strings, arrays); unknown keys are errors.
    pub fn set(&self, assignment: &str) -> Result<Self> {
        let (key, value) = assignment.split_once('=').ok_or_else(|| {
            MawmError::Config(format!("override `{assignment}`: expected key=value"))
        })?;
        let key = legacy_key(key.trim());
        let key = key.as_str();
        let parsed: toml::Value = toml::from_str(&format!("v = {}", value.trim()))
            .or_else(|_| toml::from_str(&format!("v = {:?}", value.trim())))
            .map_err(|e| MawmError::Config(format!("override `{key}`: bad value: {e}")))?;
        let v = serde_json::to_value(
            parsed
                .get("v")
                .cloned()
                .unwrap_or(toml::Value::Boolean(false)),
        )?;
        let mut base = serde_json::to_value(self)?;
        let mut node = &mut base;
        let parts: Vec<&str> = key.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            let obj = node.as_object_mut().ok_or_else(|| {
                MawmError::Config(format!(
                    "override `{key}`: `{}` is not a section",
                    parts[..i].join(".")
                ))
            })?;
            if !obj.contains_key(*part) {
                return Err(MawmError::Config(format!("unknown config key `{key}`")));
            }
            node = obj.get_mut(*part).expect("checked above");
        }
        if node.is_object() {
            return Err(MawmError::Config(format!(
                "override `{key}`: is a section, name a field inside it"
            )));
        }
        *node = v;
        Self::from_json(base).map_err(|e| MawmError::Config(format!("override `{key}`: {e}")))
    }

    pub(crate) fn from_json(v: serde_json::Value) -> Result<Self> {
        let c: Config = serde_path_to_error::deserialize(v)
            .map_err(|e| MawmError::Config(format!("{}: {}", e.path(), e.inner())))?;
        c.validate()?;
        Ok(c)
    }
}

/// Keys a resumed run may change (the schedule); everything else is the model and what it
/// learns, and stays as the checkpoint has it.
pub const RESUMABLE_KEYS: &[&str] = &[
    "train.steps",
    "train.eval_every",
    "train.eval_episodes",
    "train.final_eval_episodes",
    "train.log_every",
    "train.image_clip",
    "train.image_every_secs",
    "train.image_every",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.max_nonfinite_updates",
    "eval.env",
    "eval.shifts",
];

fn flatten(
    v: &serde_json::Value,
    path: &str,
    out: &mut std::collections::BTreeMap<String, serde_json::Value>,
) {
    match v {
        serde_json::Value::Object(o) if !o.is_empty() => {
            for (k, x) in o {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                flatten(x, &p, out);
            }
        }
        _ => {
            out.insert(path.to_string(), v.clone());
        }
    }
}

/// The first key (dotted path, in sorted order) whose value differs between `a` and `b`, with
/// both values as JSON text (`absent` where a side lacks it).
pub fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
) -> Option<(String, String, String)> {
    let (mut fa, mut fb) = (
        std::collections::BTreeMap::new(),
        std::collections::BTreeMap::new(),
    );
    flatten(a, "", &mut fa);
    flatten(b, "", &mut fb);
    let show =
        |v: Option<&serde_json::Value>| v.map(|x| x.to_string()).unwrap_or_else(|| "absent".into());
    let keys: std::collections::BTreeSet<String> = fa.keys().chain(fb.keys()).cloned().collect();
    let key = keys.into_iter().find(|k| fa.get(k) != fb.get(k))?;
    let (was, now) = (show(fa.get(&key)), show(fb.get(&key)));
    Some((key, was, now))
}

/// The first key outside [`RESUMABLE_KEYS`] that differs between `saved` and `now`.
pub fn non_schedule_change(saved: &Config, now: &Config) -> Option<(String, String, String)> {
    let mut a = serde_json::to_value(saved).ok()?;
    let mut b = serde_json::to_value(now).ok()?;
    for key in RESUMABLE_KEYS {
        let (section, field) = key.split_once('.')?;
        for v in [&mut a, &mut b] {
            if let Some(o) = v.get_mut(section).and_then(|s| s.as_object_mut()) {
                o.remove(field);
            }
        }
    }
    first_difference(&a, &b)
}

/// `wm.loss.scales.o` etc. (the paper's subscripts) as the names the configuration uses.
fn legacy_key(key: &str) -> String {
    match key.strip_prefix("wm.loss.scales.") {
        Some(term) => format!("wm.loss.scales.{}", term_name(term)),
        None => key.to_string(),
    }
}

/// A loss term's name for its paper subscript (`o` → `video`), else `term` itself.
fn term_name(term: &str) -> &str {
    crate::world_model::losses::TERM_ALIASES
        .iter()
        .find(|(alias, _)| *alias == term)
        .map_or(term, |(_, name)| name)
}

/// Recursive merge of `overlay` into `base`; keys absent from `base` are errors naming the path.
fn merge_json(base: &mut serde_json::Value, overlay: serde_json::Value, path: &str) -> Result<()> {
    match (base, overlay) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                // A config file's `[wm.loss.scales] o = …`.
                let k = if path == "wm.loss.scales" {
                    term_name(&k).to_string()
                } else {
                    k
                };
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() => merge_json(slot, v, &p)?,
                    Some(slot) => *slot = v,
                    None => return Err(MawmError::Config(format!("unknown config key `{p}`"))),
                }
            }
            Ok(())
        }
        (b, o) => {
            *b = o;
            Ok(())
        }
    }
}
