//! The bad-input corpus (issue 13): one table of what users and files on disk get wrong —
//! config files, `--set` values, environment ids, run directories, truncated, corrupted and
//! mismatched checkpoints, broken MCAP logs, and Python environments that raise or return a
//! wrong frame or a NaN reward. Every case must exit with an error status (never a panic, 101,
//! or an abort, 134, or a signal), print a message naming the problem, and leave every file
//! that existed before it byte-for-byte as it was.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

mod common;
use common::{mawm, QUICK};

/// Environments of a user's own that misbehave, loaded as `py:badenvs:<Class>`.
const BAD_ENVS: &str = r#"
import numpy as np

class Base:
    def __init__(self, seed):
        self.t = 0
    def action_space(self):
        return {"kind": "discrete", "n": 2}
    def protocol(self):
        return {"id": "py:badenvs:" + type(self).__name__}
    def reset(self, seed=None):
        self.t = 0
        return np.zeros((64, 64, 3), np.uint8)
    def step(self, action):
        self.t += 1
        return np.full((64, 64, 3), self.t % 255, np.uint8), 0.0, False, self.t >= 10

class Raises(Base):
    def step(self, action):
        if self.t >= 3:
            raise RuntimeError("simulator exploded")
        return super().step(action)

class WrongShape(Base):
    def step(self, action):
        return np.zeros((32, 32, 3), np.uint8), 0.0, False, False

class WrongDtype(Base):
    def step(self, action):
        return np.zeros((64, 64, 3), np.float32), 0.0, False, False

class NanReward(Base):
    def step(self, action):
        frame, _, term, trunc = super().step(action)
        return frame, float("nan"), term, trunc

class BadReset(Base):
    def reset(self, seed=None):
        return "not a frame"

def no_frames(seed):
    import gymnasium as gym
    return gym.make("CartPole-v1")

def cartpole(seed):
    import gymnasium as gym
    return gym.make("CartPole-v1", render_mode="rgb_array")
"#;

/// Every file under `root` and its content.
fn snapshot(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        let q = to.join(e.file_name());
        if p.is_dir() {
            copy_dir(&p, &q);
        } else {
            fs::copy(&p, &q).unwrap();
        }
    }
}

/// The directory `checkpoint/latest` of run `run` names (its first line; the second is the
/// name's checksum).
fn latest(run: &Path) -> PathBuf {
    let text = fs::read_to_string(run.join("checkpoint/latest")).unwrap();
    run.join("checkpoint")
        .join(text.lines().next().unwrap_or("").trim())
}

/// Every checkpoint of run `run` (a resume falls back over a damaged one, so a case that must
/// fail damages them all).
fn checkpoints(run: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(run.join("checkpoint"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("step-")
        })
        .collect();
    v.sort();
    assert!(!v.is_empty());
    v
}

/// Edits every checkpoint's manifest and seals it again with its own checksum, so the edit
/// itself (not the checksum) is what the load must refuse.
fn edit_manifest(run: &Path, f: impl Fn(&mut serde_json::Value)) {
    for ck in checkpoints(run) {
        let p = ck.join("manifest.json");
        let mut m: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(&p).unwrap()).unwrap();
        f(&mut m);
        m["manifest_crc32c"] = mawm_core::internals::SEAL_BLANK.into();
        let text = serde_json::to_string_pretty(&m).unwrap();
        let sealed = mawm_core::internals::seal(&text).unwrap();
        fs::write(&p, sealed).unwrap();
    }
}

fn truncate(p: &Path, keep: usize) {
    let b = fs::read(p).unwrap();
    fs::write(p, &b[..keep.min(b.len())]).unwrap();
}

fn first_segment(run: &Path) -> PathBuf {
    let mut v: Vec<PathBuf> = fs::read_dir(run.join("checkpoint/replay"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v.remove(0)
}

struct Case {
    name: &'static str,
    /// Prepares the case's directory `dir` (a copy of a trained run is at `dir/run`).
    setup: fn(&Path),
    /// Arguments; `{dir}` becomes the case's directory.
    args: &'static [&'static str],
    /// The message must contain this.
    needle: &'static str,
    /// Train flags (QUICK) appended.
    quick: bool,
}

fn none(_: &Path) {}

fn cases() -> Vec<Case> {
    let c = |name, setup: fn(&Path), args, needle, quick| Case {
        name,
        setup,
        args,
        needle,
        quick,
    };
    vec![
        // Config files.
        c(
            "config file missing",
            none,
            &[
                "train",
                "--out",
                "{dir}/new",
                "--config",
                "{dir}/missing.toml",
            ],
            "missing.toml",
            true,
        ),
        c(
            "config file not TOML",
            |d| fs::write(d.join("c.toml"), "[train\nsteps = ").unwrap(),
            &["train", "--out", "{dir}/new", "--config", "{dir}/c.toml"],
            "c.toml",
            true,
        ),
        c(
            "config file unknown key",
            |d| fs::write(d.join("c.toml"), "[wm.loss]\namsa = true\n").unwrap(),
            &["train", "--out", "{dir}/new", "--config", "{dir}/c.toml"],
            "wm.loss.amsa",
            true,
        ),
        c(
            "config file wrong type",
            |d| fs::write(d.join("c.toml"), "[train]\nsteps = \"many\"\n").unwrap(),
            &["train", "--out", "{dir}/new", "--config", "{dir}/c.toml"],
            "train.steps",
            true,
        ),
        c(
            "config file bad value",
            |d| fs::write(d.join("c.toml"), "[behavior.critic]\nslow_fraction = 2.0\n").unwrap(),
            &["train", "--out", "{dir}/new", "--config", "{dir}/c.toml"],
            "behavior.critic.slow_fraction",
            true,
        ),
        // --set values.
        c(
            "--set unknown key",
            none,
            &["train", "--out", "{dir}/new", "--set", "wm.loss.amsa=false"],
            "wm.loss.amsa",
            true,
        ),
        c(
            "--set wrong type",
            none,
            &["train", "--out", "{dir}/new", "--set", "train.steps=lots"],
            "train.steps",
            true,
        ),
        c(
            "--set without =",
            none,
            &["train", "--out", "{dir}/new", "--set", "train.steps"],
            "key=value",
            true,
        ),
        c(
            "--set out of range",
            none,
            &["train", "--out", "{dir}/new", "--set", "wm.rssm.unimix=1.5"],
            "wm.rssm.unimix",
            true,
        ),
        c(
            "--set NaN",
            none,
            &["train", "--out", "{dir}/new", "--set", "wm.optim.lr=nan"],
            "wm.optim.lr",
            true,
        ),
        c(
            "--set negative clip",
            none,
            &["train", "--out", "{dir}/new", "--set", "wm.optim.clip=-5"],
            "wm.optim.clip",
            true,
        ),
        c(
            "--set image size frames do not have",
            none,
            &["train", "--out", "{dir}/new", "--set", "wm.image_size=128"],
            "wm.image_size",
            true,
        ),
        c(
            "--set keep no checkpoint",
            none,
            &[
                "train",
                "--out",
                "{dir}/new",
                "--set",
                "train.keep_checkpoints=0",
            ],
            "train.keep_checkpoints",
            true,
        ),
        c(
            "unknown preset",
            none,
            &["train", "--out", "{dir}/new", "--preset", "huge"],
            "preset",
            false,
        ),
        c(
            "unknown device",
            none,
            &["train", "--out", "{dir}/new", "--device", "tpu"],
            "device",
            false,
        ),
        // Environment ids.
        c(
            "unknown env id",
            none,
            &["train", "--out", "{dir}/new", "--env", "nope"],
            "unknown environment",
            true,
        ),
        c(
            "unknown Atari game",
            none,
            &["train", "--out", "{dir}/new", "--env", "atari:notagame"],
            "notagame",
            true,
        ),
        c(
            "unknown DMC task",
            none,
            &["train", "--out", "{dir}/new", "--env", "dmc:nosuch_task"],
            "nosuch_task",
            true,
        ),
        c(
            "unknown gymnasium id",
            none,
            &["train", "--out", "{dir}/new", "--env", "gym:NoSuchEnv-v0"],
            "NoSuchEnv-v0",
            true,
        ),
        c(
            "missing Python module",
            none,
            &[
                "train",
                "--out",
                "{dir}/new",
                "--env",
                "py:nosuchmodule:Env",
            ],
            "nosuchmodule",
            true,
        ),
        // Python environments that misbehave.
        c(
            "Python env raises",
            none,
            &["train", "--out", "{dir}/new", "--env", "py:badenvs:Raises"],
            "simulator exploded",
            true,
        ),
        c(
            "Python env wrong frame shape",
            none,
            &[
                "train",
                "--out",
                "{dir}/new",
                "--env",
                "py:badenvs:WrongShape",
            ],
            "[32, 32, 3]",
            true,
        ),
        c(
            "Python env wrong frame dtype",
            none,
            &[
                "train",
                "--out",
                "{dir}/new",
                "--env",
                "py:badenvs:WrongDtype",
            ],
            "uint8",
            true,
        ),
        c(
            "Python env NaN reward",
            none,
            &[
                "train",
                "--out",
                "{dir}/new",
                "--env",
                "py:badenvs:NanReward",
            ],
            "non-finite reward",
            true,
        ),
        c(
            "Python env reset not a frame",
            none,
            &[
                "train",
                "--out",
                "{dir}/new",
                "--env",
                "py:badenvs:BadReset",
            ],
            "reset",
            true,
        ),
        // Run directories.
        c(
            "--out exists",
            none,
            &["train", "--out", "{dir}/run"],
            "already exists",
            true,
        ),
        c(
            "--out under a file",
            |d| fs::write(d.join("afile"), "x").unwrap(),
            &["train", "--out", "{dir}/afile/run"],
            "afile",
            true,
        ),
        c(
            "--resume missing dir",
            none,
            &["train", "--resume", "{dir}/nope", "--device", "cpu"],
            "nope",
            false,
        ),
        c(
            "--resume without run.json",
            |d| fs::remove_file(d.join("run/run.json")).unwrap(),
            &["train", "--resume", "{dir}/run", "--device", "cpu"],
            "run.json",
            false,
        ),
        c(
            "--resume another env",
            none,
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--env",
                "dot-scroll",
                "--device",
                "cpu",
            ],
            "dot-scroll",
            false,
        ),
        c(
            "--resume another model",
            none,
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--set",
                "wm.rssm.deter=32",
                "--device",
                "cpu",
            ],
            "wm.rssm.deter",
            false,
        ),
        // Checkpoints.
        c(
            "truncated tensor files (every checkpoint)",
            |d| {
                for ck in checkpoints(&d.join("run")) {
                    truncate(&ck.join("tensors.safetensors"), 5000)
                }
            },
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--steps",
                "40",
                "--device",
                "cpu",
            ],
            "tensors.safetensors",
            false,
        ),
        c(
            "corrupted manifests (every checkpoint)",
            |d| {
                for ck in checkpoints(&d.join("run")) {
                    fs::write(ck.join("manifest.json"), "{ not json").unwrap()
                }
            },
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--steps",
                "40",
                "--device",
                "cpu",
            ],
            "manifest.json",
            false,
        ),
        c(
            "eval: latest names a missing checkpoint",
            |d| fs::write(d.join("run/checkpoint/latest"), "step-0099999\n").unwrap(),
            &[
                "eval",
                "--run",
                "{dir}/run",
                "--episodes",
                "1",
                "--device",
                "cpu",
            ],
            "step-0099999",
            false,
        ),
        c(
            "tensor of the wrong shape",
            |d| {
                edit_manifest(&d.join("run"), |m| {
                    m["config"]["wm"]["rssm"]["deter"] = 32.into()
                })
            },
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--steps",
                "40",
                "--device",
                "cpu",
            ],
            "expected Float",
            false,
        ),
        c(
            "manifest lists a tensor the file lacks",
            |d| {
                edit_manifest(&d.join("run"), |m| {
                    m["tensors"]
                        .as_array_mut()
                        .unwrap()
                        .push("params/extra".into())
                })
            },
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--steps",
                "40",
                "--device",
                "cpu",
            ],
            "params/extra",
            false,
        ),
        c(
            "replay segment missing",
            |d| fs::remove_file(first_segment(&d.join("run"))).unwrap(),
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--steps",
                "40",
                "--device",
                "cpu",
            ],
            "replay",
            false,
        ),
        c(
            "replay segment truncated",
            |d| truncate(&first_segment(&d.join("run")), 3000),
            &[
                "train",
                "--resume",
                "{dir}/run",
                "--steps",
                "40",
                "--device",
                "cpu",
            ],
            "replay/",
            false,
        ),
        c(
            "eval of a truncated checkpoint",
            |d| truncate(&latest(&d.join("run")).join("tensors.safetensors"), 5000),
            &[
                "eval",
                "--run",
                "{dir}/run",
                "--episodes",
                "1",
                "--device",
                "cpu",
            ],
            "tensors.safetensors",
            false,
        ),
        c(
            "eval of a missing checkpoint",
            none,
            &[
                "eval",
                "--checkpoint",
                "{dir}/nothing",
                "--env",
                "dot",
                "--episodes",
                "1",
                "--device",
                "cpu",
            ],
            "nothing",
            false,
        ),
        // MCAP logs.
        c(
            "inspect a truncated log",
            |d| truncate(&d.join("run/log.mcap"), 5),
            &["inspect", "{dir}/run/log.mcap"],
            "log.mcap",
            false,
        ),
        c(
            "inspect a file that is not MCAP",
            |d| fs::write(d.join("x.mcap"), vec![7u8; 4096]).unwrap(),
            &["inspect", "{dir}/x.mcap"],
            "x.mcap",
            false,
        ),
        c(
            "inspect a missing log",
            none,
            &["inspect", "{dir}/none.mcap"],
            "none.mcap",
            false,
        ),
    ]
}

#[test]
fn every_bad_input_fails_clearly_and_overwrites_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path().join("base");
    let mut args: Vec<&str> = vec!["train", "--steps", "30", "--out", base.to_str().unwrap()];
    args.extend_from_slice(QUICK);
    let out = mawm().args(&args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pydir = tmp.path().join("py");
    fs::create_dir(&pydir).unwrap();
    fs::write(pydir.join("badenvs.py"), BAD_ENVS).unwrap();
    let python_path = match std::env::var("PYTHONPATH") {
        Ok(p) if !p.is_empty() => format!("{}:{p}", pydir.display()),
        _ => pydir.display().to_string(),
    };
    // A gymnasium-style factory (rgb_array render) trains like gym:CartPole-v1.
    let good = tmp.path().join("cartpole");
    let out = mawm()
        .args([
            "train",
            "--env",
            "py:badenvs:cartpole",
            "--out",
            good.to_str().unwrap(),
            "--steps",
            "30",
        ])
        .args(QUICK)
        .env("PYTHONPATH", &python_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let all = cases();
    assert!(all.len() >= 30, "{} cases", all.len());
    // Two cases at a time (each is one short `mawm` process): the corpus takes half as long.
    let check = |i: usize, case: &Case| -> Option<String> {
        let dir = tmp.path().join(format!("case{i}"));
        copy_dir(&base, &dir.join("run"));
        (case.setup)(&dir);
        let before = snapshot(&dir);
        let d = dir.to_str().unwrap();
        let mut args: Vec<String> = case.args.iter().map(|a| a.replace("{dir}", d)).collect();
        if case.quick {
            args.extend(QUICK.iter().map(|s| s.to_string()));
            args.extend(["--steps".to_string(), "40".to_string()]);
        }
        let out = mawm()
            .args(&args)
            .env("PYTHONPATH", &python_path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        let problem = match out.status.code() {
            None => Some(format!("killed by a signal ({:?})", out.status)),
            Some(0) => Some("succeeded".into()),
            Some(101) => Some("panicked (101)".into()),
            Some(134) => Some("aborted (134)".into()),
            Some(_) if !err.contains(case.needle) => {
                Some(format!("message lacks `{}`", case.needle))
            }
            Some(_) if err.contains("panicked") || err.contains("RUST_BACKTRACE") => {
                Some("a panic message".into())
            }
            Some(_) => None,
        };
        let after = snapshot(&dir);
        let changed: Vec<String> = before
            .iter()
            .filter(|(p, b)| after.get(*p) != Some(*b))
            .map(|(p, _)| p.strip_prefix(&dir).unwrap_or(p).display().to_string())
            .collect();
        match problem {
            Some(p) => Some(format!(
                "[{i}] {}: {p}\n  args {:?}\n  stderr: {}",
                case.name,
                case.args,
                err.trim()
            )),
            None if !changed.is_empty() => Some(format!(
                "[{i}] {}: changed or removed {changed:?}",
                case.name
            )),
            None => None,
        }
    };
    let failures: Vec<String> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|w| {
                let (all, check) = (&all, &check);
                s.spawn(move || {
                    all.iter()
                        .enumerate()
                        .skip(w)
                        .step_by(2)
                        .filter_map(|(i, c)| check(i, c))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        all.len(),
        failures.join("\n")
    );
}
