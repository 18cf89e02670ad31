//! The bad-input corpus: the table in `bad_input/cases.toml` of what users and files on disk get
//! wrong — config files, `--set` values, environment ids, run directories, truncated, corrupted
//! and mismatched checkpoints, broken MCAP logs, and Python environments (`bad_input/badenvs.py`)
//! that raise or return a wrong frame or a NaN reward. Every case must exit with an error status
//! (never a panic, 101, or an abort, 134, or a signal), print a message naming the problem, and
//! leave every file that existed before it byte-for-byte as it was.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::Deserialize;

mod common;
use common::{mawm, QUICK};

/// One row of `bad_input/cases.toml` (its header says what each field means).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    #[serde(default)]
    setup: Vec<Step>,
    args: String,
    needle: String,
    #[serde(default)]
    quick: bool,
}

/// A setup step of a case; paths are relative to the case's directory.
#[derive(Deserialize)]
#[serde(untagged, deny_unknown_fields)]
enum Step {
    Write {
        write: String,
        text: String,
    },
    Fill {
        fill: String,
        byte: u8,
        len: usize,
    },
    Remove {
        remove: String,
    },
    Truncate {
        truncate: String,
        keep: usize,
    },
    ManifestSet {
        manifest_set: String,
        value: serde_json::Value,
    },
    ManifestPush {
        manifest_push: String,
        value: serde_json::Value,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Table {
    case: Vec<Case>,
}

fn cases() -> Vec<Case> {
    let table: Table = toml::from_str(include_str!("bad_input/cases.toml"))
        .unwrap_or_else(|e| panic!("tests/bad_input/cases.toml: {e}"));
    table.case
}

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

/// The checkpoint (relative to the run) that `checkpoint/latest` names: its first line; the
/// second is the name's checksum.
fn latest(run: &Path) -> String {
    let text = fs::read_to_string(run.join("checkpoint/latest")).unwrap();
    format!("checkpoint/{}", text.lines().next().unwrap_or("").trim())
}

/// Every checkpoint of the run, relative to it.
fn checkpoints(run: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(run.join("checkpoint"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .filter_map(|p| {
            let name = p.file_name()?.to_string_lossy().to_string();
            name.starts_with("step-")
                .then(|| format!("checkpoint/{name}"))
        })
        .collect();
    v.sort();
    assert!(!v.is_empty());
    v
}

/// The first file of the checkpoint's replay, relative to the run.
fn first_segment(run: &Path) -> String {
    let mut v: Vec<String> = fs::read_dir(run.join("checkpoint/replay"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    v.sort();
    format!("checkpoint/replay/{}", v[0])
}

/// The files a step's path stands for in case directory `dir`.
fn expand(dir: &Path, path: &str) -> Vec<PathBuf> {
    let run = dir.join("run");
    let paths = if path.contains("{every-checkpoint}") {
        checkpoints(&run)
            .iter()
            .map(|c| path.replace("{every-checkpoint}", c))
            .collect()
    } else {
        vec![path
            .replace("{latest-checkpoint}", &latest(&run))
            .replace("{first-segment}", &first_segment(&run))]
    };
    paths.iter().map(|p| dir.join(p)).collect()
}

/// Edits every checkpoint's manifest and seals it again with its own checksum, so the edit
/// itself (not the checksum) is what the load must refuse.
fn edit_manifests(dir: &Path, f: impl Fn(&mut serde_json::Value)) {
    for p in expand(dir, "run/{every-checkpoint}/manifest.json") {
        let mut m: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(&p).unwrap()).unwrap();
        f(&mut m);
        m["manifest_crc32c"] = mawm_core::internals::SEAL_BLANK.into();
        let text = serde_json::to_string_pretty(&m).unwrap();
        fs::write(&p, mawm_core::internals::seal(&text).unwrap()).unwrap();
    }
}

fn run_step(dir: &Path, step: &Step) {
    match step {
        Step::Write { write, text } => {
            for p in expand(dir, write) {
                fs::create_dir_all(p.parent().unwrap()).unwrap();
                fs::write(p, text).unwrap()
            }
        }
        Step::Fill { fill, byte, len } => {
            for p in expand(dir, fill) {
                fs::write(p, vec![*byte; *len]).unwrap()
            }
        }
        Step::Remove { remove } => {
            for p in expand(dir, remove) {
                fs::remove_file(p).unwrap()
            }
        }
        Step::Truncate { truncate, keep } => {
            for p in expand(dir, truncate) {
                let b = fs::read(&p).unwrap();
                fs::write(&p, &b[..(*keep).min(b.len())]).unwrap();
            }
        }
        Step::ManifestSet {
            manifest_set,
            value,
        } => edit_manifests(dir, |m| {
            *m.pointer_mut(manifest_set)
                .unwrap_or_else(|| panic!("no {manifest_set} in the manifest")) = value.clone()
        }),
        Step::ManifestPush {
            manifest_push,
            value,
        } => edit_manifests(dir, |m| {
            m.pointer_mut(manifest_push)
                .and_then(|a| a.as_array_mut())
                .unwrap_or_else(|| panic!("no array {manifest_push} in the manifest"))
                .push(value.clone())
        }),
    }
}

/// Runs `mawm ARGS` and panics with its stderr unless it succeeds.
fn train_ok(args: &[&str], python_path: &str) {
    let out = mawm()
        .args(args)
        .args(QUICK)
        .env("PYTHONPATH", python_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// What is wrong with how `mawm` handled case `i`, if anything.
fn check(tmp: &Path, python_path: &str, i: usize, case: &Case) -> Option<String> {
    let dir = tmp.join(format!("case{i}"));
    copy_dir(&tmp.join("base"), &dir.join("run"));
    for step in &case.setup {
        run_step(&dir, step);
    }
    let before = snapshot(&dir);
    let d = dir.to_str().unwrap();
    let mut args: Vec<String> = case
        .args
        .split_whitespace()
        .map(|a| a.replace("{dir}", d))
        .collect();
    if case.quick {
        args.extend(QUICK.iter().map(|s| s.to_string()));
        args.extend(["--steps".to_string(), "40".to_string()]);
    }
    let out = mawm()
        .args(&args)
        .env("PYTHONPATH", python_path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let problem = match out.status.code() {
        None => Some(format!("killed by a signal ({:?})", out.status)),
        Some(0) => Some("succeeded".into()),
        Some(101) => Some("panicked (101)".into()),
        Some(134) => Some("aborted (134)".into()),
        Some(_) if !err.contains(&case.needle) => Some(format!("message lacks `{}`", case.needle)),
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
}

#[test]
fn the_case_table_parses_and_names_each_case_once() {
    let all = cases();
    let names: std::collections::BTreeSet<&str> = all.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names.len(), all.len(), "a case name appears twice");
    assert!(all.len() >= 30, "{} cases", all.len());
}

#[test]
fn every_bad_input_fails_clearly_and_overwrites_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let pydir = tmp.path().join("py");
    fs::create_dir(&pydir).unwrap();
    fs::write(
        pydir.join("badenvs.py"),
        include_str!("bad_input/badenvs.py"),
    )
    .unwrap();
    let python_path = match std::env::var("PYTHONPATH") {
        Ok(p) if !p.is_empty() => format!("{}:{p}", pydir.display()),
        _ => pydir.display().to_string(),
    };
    let base = tmp.path().join("base");
    train_ok(
        &["train", "--steps", "30", "--out", base.to_str().unwrap()],
        &python_path,
    );
    // A gymnasium-style factory (rgb_array render) trains like gym:CartPole-v1.
    let good = tmp.path().join("cartpole");
    let good = good.to_str().unwrap();
    train_ok(
        &[
            "train",
            "--env",
            "py:badenvs:cartpole",
            "--out",
            good,
            "--steps",
            "30",
        ],
        &python_path,
    );
    let all = cases();
    // Two cases at a time (each is one short `mawm` process): the corpus takes half as long.
    let failures: Vec<String> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|w| {
                let (all, py, root) = (&all, python_path.as_str(), tmp.path());
                s.spawn(move || {
                    all.iter()
                        .enumerate()
                        .skip(w)
                        .step_by(2)
                        .filter_map(|(i, c)| check(root, py, i, c))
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
