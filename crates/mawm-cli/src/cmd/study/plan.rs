//! A study file (TOML) resolved into a validated plan: every run of environments × variants ×
//! seeds, with its directory and its `mawm train` arguments, checked before anything starts.
//!
//! ```toml
//! name = "dot-mini"
//! envs = ["dot"]
//! seeds = [0, 1]
//! baseline = "dreamerv3"          # optional: probability of improvement over it
//! preset = "tiny"                 # default of every variant
//! steps = 300                     # default of every variant
//! set = ["train.eval_episodes=10"]  # overrides common to every variant
//!
//! [[variants]]
//! name = "mawm"
//!
//! [[variants]]
//! name = "dreamerv3"
//! mode = "dreamerv3"              # plain DreamerV3 at the same sizes (mawm_core::config::Mode)
//! ```
//!
//! `shifts = ["palette", "moving_bg"]` also evaluates every finished run's agent under those
//! visual shifts of its environment (`eval.shifts`), and the report gains a table per shift.
//!
//! An offline study trains every run from a recorded dataset instead (`mawm train --offline`)
//! and evaluates its world model open loop on a held-out one (`mawm eval-wm`); `{env}` is the
//! environment id as a directory name (`atari:pong` → `atari-pong`):
//!
//! ```toml
//! [offline]
//! data = "data/{env}"             # recorded by `mawm data record`
//! heldout = "data/{env}-heldout"  # optional
//! updates = 2000                  # each run's budget
//! shifts = ["palette"]            # optional: also held-out sets recorded under these shifts
//! ```
//!
//! With `shifts`, each run's world model is also evaluated on the held-out set of each shift its
//! environment takes — the same trajectories recorded under the shift, at the `heldout` path of
//! `ID@SHIFT` (`data/atari-pong-palette-heldout`) — and the report compares the errors.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use mawm_core::config::Config;
use mawm_core::config::Mode;
use mawm_core::config::Preset;
use serde::{Deserialize, Serialize};

/// The study file as written.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    pub name: String,
    pub envs: Vec<String>,
    pub seeds: Vec<u64>,
    #[serde(default)]
    pub baseline: Option<String>,
    #[serde(default)]
    pub preset: Option<String>,
    #[serde(default)]
    pub steps: Option<u64>,
    #[serde(default)]
    pub set: Vec<String>,
    pub variants: Vec<VariantFile>,
    /// Visual shifts every run's agent is also evaluated under at its end (`eval.shifts`).
    #[serde(default)]
    pub shifts: Vec<String>,
    /// Train from recorded datasets instead of environments.
    #[serde(default)]
    pub offline: Option<Offline>,
}

/// Where an offline study's datasets are and how long each run trains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Offline {
    /// Each environment's training dataset; `{env}` becomes its id as a directory name.
    pub data: String,
    /// Each environment's held-out dataset for `mawm eval-wm`, if any.
    #[serde(default)]
    pub heldout: Option<String>,
    /// Updates per run.
    pub updates: u64,
    /// Visual shifts whose held-out recordings each run's world model is also evaluated on.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shifts: Vec<String>,
}

impl Offline {
    /// The training dataset of `env`.
    pub fn data_of(&self, env: &str) -> PathBuf {
        PathBuf::from(self.data.replace("{env}", &dir_name(env)))
    }

    /// The shifts of `shifts` that `env` takes, each with its held-out dataset.
    pub fn shifted_heldouts_of(&self, env: &str) -> Vec<(String, PathBuf)> {
        self.shifts
            .iter()
            .filter_map(|s| {
                let id = format!("{env}@{s}");
                mawm_core::env::shift::Shift::split(&id).ok()?;
                Some((s.clone(), self.heldout_of(&id)?))
            })
            .collect()
    }

    /// The held-out dataset of `env`, if the study names one.
    pub fn heldout_of(&self, env: &str) -> Option<PathBuf> {
        self.heldout
            .as_ref()
            .map(|h| PathBuf::from(h.replace("{env}", &dir_name(env))))
    }
}

/// One variant as written: a name, and what it changes.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantFile {
    pub name: String,
    /// `mawm` (default) or `dreamerv3`: the one definition of the plain-DreamerV3 baseline.
    #[serde(default)]
    pub mode: Mode,
    #[serde(default)]
    pub preset: Option<String>,
    #[serde(default)]
    pub steps: Option<u64>,
    #[serde(default)]
    pub set: Vec<String>,
}

/// A variant with its defaults applied.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub name: String,
    /// MAWM or plain DreamerV3 (a `study.json` from before modes reads as `mawm`).
    #[serde(default)]
    pub mode: Mode,
    pub preset: String,
    /// The variant's or the study's budget; when neither names one, each run gets its
    /// environment's protocol budget (`paper` on Atari/DMC) or the preset's.
    pub steps: Option<u64>,
    /// The study's common overrides, then the variant's own.
    pub set: Vec<String>,
}

/// One run of the study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    pub env: String,
    pub variant: String,
    pub seed: u64,
    /// Its agent-step budget (absent from the `study.json` of studies started before
    /// budgets were per run: read as 0, which only `study run` would use, and it refuses a
    /// recorded plan that differs from the study file's).
    #[serde(default)]
    pub steps: u64,
    /// Its run directory (an ordinary `mawm train` run directory), relative to the study's
    /// directory, so that a study directory can be moved or copied off a cluster whole.
    pub dir: PathBuf,
}

/// The resolved study: what `study.json` in the output directory records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub name: String,
    pub envs: Vec<String>,
    pub seeds: Vec<u64>,
    pub baseline: Option<String>,
    pub variants: Vec<Variant>,
    pub runs: Vec<RunSpec>,
    /// The visual shifts each run is evaluated under (absent: none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shifts: Vec<String>,
    /// An offline study's datasets (absent: runs train in their environments).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offline: Option<Offline>,
    /// The study's directory (not recorded: it is wherever `study.json` is).
    #[serde(skip)]
    pub root: PathBuf,
}

impl Plan {
    /// Reads and resolves a study file; `out` is the study's output directory (default:
    /// `studies-out/<study name>`).
    pub fn load(path: &Path, out: Option<&Path>) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading study file {}", path.display()))?;
        let file: StudyFile =
            toml::from_str(&text).with_context(|| format!("in study file {}", path.display()))?;
        let out = out.map_or_else(
            || PathBuf::from("studies-out").join(dir_name(&file.name)),
            Path::to_path_buf,
        );
        Self::resolve(file, &out).with_context(|| format!("in study file {}", path.display()))
    }

    /// Applies the defaults and checks every part: names, environments, presets and every
    /// variant's overrides (each variant's configuration is built and validated once).
    pub fn resolve(f: StudyFile, out: &Path) -> Result<Self> {
        if f.envs.is_empty() || f.seeds.is_empty() || f.variants.is_empty() {
            bail!("a study needs at least one entry in `envs`, `seeds` and `variants`");
        }
        for e in &f.envs {
            crate::registry::check_id(e)?;
        }
        unique("envs", f.envs.iter().map(String::as_str))?;
        unique("seeds", f.seeds.iter())?;
        unique("variants", f.variants.iter().map(|v| v.name.as_str()))?;
        let variants = variants_of(&f)?;
        if let Some(b) = &f.baseline {
            if !variants.iter().any(|v| &v.name == b) {
                bail!("baseline `{b}` is not one of the variants");
            }
        }
        // Seed-major: a study stopped early has the same seeds of every variant on every
        // environment, so what has finished can already be compared.
        // Each variant's configuration is built and validated once per environment (the
        // protocol, and so the budget, depends on the environment).
        let mut budget = std::collections::BTreeMap::new();
        for env in &f.envs {
            for v in &variants {
                let cfg = v
                    .config(env)
                    .with_context(|| format!("variant `{}` on {env}", v.name))?;
                cfg.eval
                    .shifted_ids(env)
                    .with_context(|| format!("`shifts` on {env}"))?;
                let b = f.offline.as_ref().map_or(cfg.train.steps, |o| o.updates);
                budget.insert((env.as_str(), v.name.as_str()), b);
            }
        }
        check_offline(&f)?;
        let mut runs = Vec::new();
        for &seed in &f.seeds {
            for env in &f.envs {
                for v in &variants {
                    runs.push(RunSpec {
                        env: env.clone(),
                        variant: v.name.clone(),
                        seed,
                        steps: budget[&(env.as_str(), v.name.as_str())],
                        dir: PathBuf::from(dir_name(env))
                            .join(&v.name)
                            .join(format!("seed-{seed}")),
                    });
                }
            }
        }
        Ok(Self {
            name: f.name,
            envs: f.envs,
            seeds: f.seeds,
            baseline: f.baseline,
            variants,
            runs,
            shifts: f.shifts,
            offline: f.offline,
            root: out.to_path_buf(),
        })
    }

    /// An offline study's datasets all exist for the environments of the selected runs (checked
    /// before `study run` starts anything, not when a plan is read: a report needs no datasets).
    pub fn check_datasets(&self, selected: &[bool]) -> Result<()> {
        let Some(o) = &self.offline else {
            return Ok(());
        };
        let wanted = |env: &String| {
            self.runs
                .iter()
                .enumerate()
                .any(|(i, r)| &r.env == env && selected.get(i).copied().unwrap_or(true))
        };
        for env in self.envs.iter().filter(|e| wanted(e)) {
            let mut sets = vec![(env.clone(), o.data_of(env))];
            sets.extend(o.heldout_of(env).map(|d| (env.clone(), d)));
            for (shift, d) in o.shifted_heldouts_of(env) {
                sets.push((format!("{env}@{shift}"), d));
            }
            for (id, d) in sets {
                if !d.join(mawm_core::data::MANIFEST).is_file() {
                    bail!(
                        "[offline]: no dataset at {} for {id}; record it with `mawm data record --env {id} --steps N --out {}`",
                        d.display(),
                        d.display()
                    );
                }
            }
        }
        Ok(())
    }

    /// Where `run`'s directory is.
    pub fn dir_of(&self, run: &RunSpec) -> PathBuf {
        self.root.join(&run.dir)
    }

    pub fn variant(&self, name: &str) -> Option<&Variant> {
        self.variants.iter().find(|v| v.name == name)
    }
}

/// The study's variants with its defaults applied (the study's `set`, then the variant's own).
fn variants_of(f: &StudyFile) -> Result<Vec<Variant>> {
    let mut variants = Vec::new();
    for v in &f.variants {
        if v.name.is_empty()
            || !v
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            bail!(
                "variant name `{}`: use letters, digits, `-`, `_` or `.` (it names a directory)",
                v.name
            );
        }
        let preset = v
            .preset
            .clone()
            .or_else(|| f.preset.clone())
            .unwrap_or_else(|| "tiny".into());
        let mut set: Vec<String> = f.set.iter().chain(&v.set).cloned().collect();
        if !f.shifts.is_empty() {
            set.push(format!("eval.shifts={:?}", f.shifts));
        }
        variants.push(Variant {
            name: v.name.clone(),
            mode: v.mode,
            preset,
            steps: v.steps.or(f.steps),
            set,
        });
    }
    Ok(variants)
}

/// The `[offline]` table and `shifts` fit together.
fn check_offline(f: &StudyFile) -> Result<()> {
    if f.offline.is_some() && !f.shifts.is_empty() {
        bail!("`shifts` evaluates agents in their environments; an offline study's runs have none (`[offline] shifts` evaluates their world models on shifted recordings)");
    }
    if let Some(o) = &f.offline {
        for s in &o.shifts {
            if mawm_core::env::shift::Shift::from_name(s).is_none() {
                bail!("[offline] shifts: unknown shift `{s}` (see `mawm envs`)");
            }
            if !f
                .envs
                .iter()
                .any(|e| crate::registry::check_id(&format!("{e}@{s}")).is_ok())
            {
                bail!("[offline] shifts: no environment of the study takes `{s}`");
            }
        }
        if !o.shifts.is_empty() && o.heldout.is_none() {
            bail!("[offline] shifts need `heldout`: the shifted sets are found at its path");
        }
    }
    if f.offline.as_ref().is_some_and(|o| o.updates == 0) {
        bail!("[offline] updates must be at least 1");
    }
    Ok(())
}

impl Variant {
    /// The configuration its runs on `env` train with (the seed aside): the same layers as
    /// `mawm train --env env --preset … --mode … --set …`, then the explicit budget.
    pub fn config(&self, env: &str) -> Result<Config> {
        let preset: Preset = self.preset.parse().context("preset")?;
        let mut cfg = crate::cmd::layer(preset, self.mode, Some(env), None, &self.set)?.cfg;
        if let Some(s) = self.steps {
            cfg.train.steps = s;
        }
        cfg.validate()?;
        if cfg.train.steps == 0 {
            bail!("steps must be at least 1");
        }
        Ok(cfg)
    }
}

/// An environment id as a directory name (`atari:pong` → `atari-pong`).
pub fn dir_name(env: &str) -> String {
    env.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '-'
            }
        })
        .collect()
}

fn unique<T: std::fmt::Display + Ord>(what: &str, items: impl Iterator<Item = T>) -> Result<()> {
    let mut seen = BTreeSet::new();
    for i in items {
        if seen.contains(&i) {
            bail!("`{what}` lists `{i}` twice");
        }
        seen.insert(i);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> StudyFile {
        toml::from_str(text).unwrap()
    }

    const MINI: &str = r#"
        name = "mini"
        envs = ["dot", "dot-scroll"]
        seeds = [0, 1]
        baseline = "plain"
        steps = 300
        set = ["train.eval_episodes=5"]
        [[variants]]
        name = "mawm"
        [[variants]]
        name = "plain"
        preset = "tiny"
        set = ["wm.loss.amas=false"]
    "#;

    #[test]
    fn resolves_every_run_with_defaults_applied() {
        let p = Plan::resolve(file(MINI), Path::new("/o")).unwrap();
        assert_eq!(p.runs.len(), 2 * 2 * 2);
        assert_eq!(p.dir_of(&p.runs[0]), Path::new("/o/dot/mawm/seed-0"));
        // Seed-major: the second run is the other variant on the same seed.
        assert_eq!(p.dir_of(&p.runs[1]), Path::new("/o/dot/plain/seed-0"));
        // Seeds outermost: every environment gets seed 0 before any gets seed 1.
        assert_eq!(p.dir_of(&p.runs[2]), Path::new("/o/dot-scroll/mawm/seed-0"));
        // Recorded relative to the study directory, also when that directory is relative.
        let rel = Plan::resolve(file(MINI), Path::new("studies-out/mini")).unwrap();
        assert_eq!(rel.runs[0].dir, Path::new("dot/mawm/seed-0"));
        assert_eq!(
            rel.dir_of(&rel.runs[0]),
            Path::new("studies-out/mini/dot/mawm/seed-0")
        );
        let plain = p.variant("plain").unwrap();
        assert_eq!(plain.steps, Some(300));
        assert!(p.runs.iter().all(|r| r.steps == 300));
        assert_eq!(plain.set, ["train.eval_episodes=5", "wm.loss.amas=false"]);
        assert_eq!(p.variant("mawm").unwrap().preset, "tiny");
        assert_eq!(dir_name("atari:pong"), "atari-pong");
    }

    #[test]
    fn without_a_budget_paper_runs_get_their_suite_protocol() {
        let text = r#"
            name = "suites"
            envs = ["atari:pong", "dmc:cheetah_run", "dot"]
            seeds = [0]
            preset = "paper"
            [[variants]]
            name = "mawm"
            [[variants]]
            name = "short"
            set = ["train.steps=2000"]
        "#;
        let p = Plan::resolve(file(text), Path::new("/o")).unwrap();
        let steps = |env: &str, v: &str| {
            p.runs
                .iter()
                .find(|r| r.env == env && r.variant == v)
                .map(|r| r.steps)
                .unwrap()
        };
        assert_eq!(steps("atari:pong", "mawm"), 100_000);
        assert_eq!(steps("dmc:cheetah_run", "mawm"), 500_000);
        assert_eq!(steps("dot", "mawm"), Config::default().train.steps);
        assert_eq!(steps("dmc:cheetah_run", "short"), 2000);
    }

    #[test]
    fn the_shipped_studies_resolve() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies");
        let load = |name: &str| Plan::load(&dir.join(name), Some(Path::new("/o"))).unwrap();
        let atari = load("atari100k.toml");
        assert_eq!((atari.envs.len(), atari.seeds.len()), (26, 5));
        assert!(atari.runs.iter().all(|r| r.steps == 100_000));
        let dmc = load("dmc.toml");
        assert_eq!((dmc.envs.len(), dmc.seeds.len()), (8, 5));
        assert!(dmc.runs.iter().all(|r| r.steps == 500_000));
        let dot = load("dot-ablation.toml");
        assert_eq!(dot.runs.len(), 8 * 5);
        assert_eq!(dot.baseline.as_deref(), Some("dreamerv3"));
        load("dot-mini.toml");
    }

    #[test]
    fn every_shipped_baseline_is_plain_dreamerv3_exactly() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies");
        let mut checked = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().and_then(|e| e.to_str()) != Some("toml") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let file: StudyFile = toml::from_str(&text).unwrap();
            let plan = Plan::load(&path, Some(Path::new("/o"))).unwrap();
            let name = plan
                .baseline
                .clone()
                .unwrap_or_else(|| panic!("{} names no baseline", path.display()));
            let own = file.variants.iter().find(|v| v.name == name).unwrap();
            // Nothing but the mode distinguishes the baseline: no overrides of its own.
            assert!(own.set.is_empty(), "{}: {:?}", path.display(), own.set);
            let base = plan.variant(&name).unwrap();
            assert_eq!(base.mode, Mode::Dreamerv3, "{}", path.display());
            let mawm = plan
                .variant("mawm")
                .expect("every study has a `mawm` variant");
            for env in &plan.envs {
                let got = base.config(env).unwrap();
                // The whole configuration: the world model is `plain_dreamerv3()` of the
                // preset's, behaviour and schedule are those of the full-MAWM variant.
                let mut want = mawm.config(env).unwrap();
                let preset: Preset = base.preset.parse().unwrap();
                want.wm = Config::preset(preset).wm.plain_dreamerv3();
                assert_eq!(got, want, "{} on {env}", path.display());
                checked += 1;
            }
        }
        assert!(
            checked >= 4,
            "only {checked} baselines found in {}",
            dir.display()
        );
    }

    #[test]
    fn only_the_selected_environments_need_their_datasets() {
        let tmp = tempfile::tempdir().unwrap();
        let data = tmp.path().join("dot");
        std::fs::create_dir_all(&data).unwrap();
        std::fs::write(data.join(mawm_core::data::MANIFEST), "{}").unwrap();
        let text = format!(
            "{MINI}\n[offline]\ndata = \"{}/{{env}}\"\nupdates = 5\n",
            tmp.path().display()
        );
        let p = Plan::resolve(file(&text), Path::new("/o")).unwrap();
        let only_dot: Vec<bool> = p.runs.iter().map(|r| r.env == "dot").collect();
        p.check_datasets(&only_dot).unwrap();
        let e = p.check_datasets(&[]).unwrap_err();
        assert!(format!("{e:#}").contains("for dot-scroll"), "{e:#}");
    }

    #[test]
    fn bad_studies_are_refused_with_the_reason() {
        let bad = [
            (
                MINI.replace("baseline = \"plain\"", "baseline = \"nope\""),
                "baseline",
            ),
            (MINI.replace("\"dot-scroll\"", "\"dot\""), "twice"),
            (
                MINI.replace("wm.loss.amas=false", "wm.loss.nokey=1"),
                "plain",
            ),
            (MINI.replace("\"dot-scroll\"", "\"nowhere\""), "nowhere"),
            (MINI.replace("seeds = [0, 1]", "seeds = []"), "at least one"),
            (
                MINI.replace("name = \"mawm\"", "name = \"a/b\""),
                "directory",
            ),
            (
                format!("{MINI}\n[offline]\ndata = \"/nonexistent/{{env}}\"\nupdates = 5\n"),
                "no dataset at /nonexistent/dot for dot; record it with `mawm data record",
            ),
        ];
        for (text, needle) in bad {
            let e = Plan::resolve(file(&text), Path::new("/o"))
                .and_then(|p| p.check_datasets(&[]))
                .unwrap_err();
            assert!(format!("{e:#}").contains(needle), "{needle}: {e:#}");
        }
        assert!(toml::from_str::<StudyFile>(&format!("{MINI}\nunknown = 1")).is_err());
    }
}
