use super::*;
use crate::cmd::parse_flags;

fn plan(args: &[&str]) -> Result<TrainPlan> {
    resolve(&parse_flags::<TrainArgs>(args)?)
}

fn listing(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = walk(dir);
    v.sort();
    v
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .flat_map(|e| {
                    let p = e.path();
                    let mut v = vec![p.clone()];
                    if p.is_dir() {
                        v.extend(walk(&p));
                    }
                    v
                })
                .collect()
        })
        .unwrap_or_default()
}

fn fresh(p: &TrainPlan) -> (&Config, &RunInfo) {
    match &p.start {
        Start::Fresh { cfg, info, .. } => (cfg, info),
        Start::Resume { .. } => panic!("a fresh plan was expected"),
    }
}

#[test]
fn no_flags_is_the_default_demo() {
    let p = plan(&[]).unwrap();
    let (cfg, info) = fresh(&p);
    let want = crate::cmd::layer(
        Preset::Tiny,
        mawm_core::config::Mode::Mawm,
        Some("dot"),
        None,
        &[],
    )
    .unwrap();
    assert_eq!(*cfg, want.cfg);
    assert_eq!((p.env_id.as_str(), info.preset.as_str()), ("dot", "tiny"));
    assert_eq!(p.log_name, "log.mcap");
    assert!(p.dir.starts_with("runs"), "{}", p.dir.display());
    assert!(!p.tensorboard);
}

#[test]
fn flags_layer_over_the_preset_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let p = plan(&[
        "--steps",
        "10",
        "--seed",
        "3",
        "--set",
        "train.eval_every=5",
        "--preset",
        "small",
        "--out",
        out.to_str().unwrap(),
        "--device",
        "cpu",
        "--tensorboard",
    ])
    .unwrap();
    let (cfg, info) = fresh(&p);
    assert_eq!(
        (cfg.train.steps, cfg.train.seed, cfg.train.eval_every),
        (10, 3, 5)
    );
    assert_eq!((info.seed, info.preset.as_str()), (3, "small"));
    assert_eq!(p.dir, out);
    assert!(p.tensorboard);
    assert!(listing(tmp.path()).is_empty(), "resolving wrote files");
}

#[test]
fn bad_flags_are_errors_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let taken = tmp.path().join("taken");
    std::fs::create_dir(&taken).unwrap();
    std::fs::write(taken.join("log.mcap"), b"x").unwrap();
    let before = listing(tmp.path());
    let err = |args: &[&str]| format!("{:#}", plan(args).unwrap_err());
    let e = err(&["--out", taken.to_str().unwrap()]);
    assert!(
        e.contains("already exists") && e.contains("--resume"),
        "{e}"
    );
    let e = err(&["--env", "nope"]);
    assert!(e.contains("unknown environment `nope`"), "{e}");
    let e = err(&["--set", "train.batch_size=0"]);
    assert!(e.contains("batch_size"), "{e}");
    let e = err(&["--set", "wm.no_such_key=1"]);
    assert!(e.contains("no_such_key"), "{e}");
    let e = err(&["--device", "tpu"]);
    assert!(e.contains("--device"), "{e}");
    // A zero budget is refused, as `eval --episodes 0` is.
    for zero in [&["--steps", "0"][..], &["--set", "train.steps=0"]] {
        let e = err(zero);
        assert!(e.contains("at least 1"), "{zero:?}: {e}");
    }
    let e = err(&["--allow-replay-loss"]);
    assert!(e.contains("--resume"), "{e}");
    assert_eq!(listing(tmp.path()), before);
    // An empty directory may be the run's.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    assert_eq!(
        plan(&["--out", empty.to_str().unwrap()]).unwrap().dir,
        empty
    );
}

/// A run directory as `execute` leaves it, without training.
fn run_dir(root: &Path) -> PathBuf {
    let dir = root.join("run");
    std::fs::create_dir(&dir).unwrap();
    let p = plan(&["--out", dir.to_str().unwrap(), "--seed", "7"]).unwrap();
    let (cfg, info) = fresh(&p);
    write_json(&dir.join("run.json"), info).unwrap();
    write_json(&dir.join("config.json"), cfg).unwrap();
    std::fs::write(dir.join("log.mcap"), b"").unwrap();
    dir
}

#[test]
fn a_resume_keeps_the_runs_environment_and_names_a_new_log() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = run_dir(tmp.path());
    let d = dir.to_str().unwrap();
    let p = plan(&[
        "--resume",
        d,
        "--steps",
        "99",
        "--set",
        "train.eval_every=7",
    ])
    .unwrap();
    assert_eq!(
        (p.env_id.as_str(), p.log_name.as_str()),
        ("dot", "log-resume-1.mcap")
    );
    match &p.start {
        Start::Resume {
            seed, sets, steps, ..
        } => {
            assert_eq!((*seed, steps.as_ref()), (7, Some(&99)));
            assert_eq!(sets, &["train.eval_every=7".to_string()]);
        }
        Start::Fresh { .. } => panic!("a resume was expected"),
    }
    std::fs::write(dir.join("log-resume-1.mcap"), b"").unwrap();
    assert_eq!(
        plan(&["--resume", d]).unwrap().log_name,
        "log-resume-2.mcap"
    );

    let err = |args: &[&str]| format!("{:#}", plan(args).unwrap_err());
    let e = err(&["--resume", d, "--env", "dot-scroll"]);
    assert!(e.contains("trains `dot`, not `dot-scroll`"), "{e}");
    let e = err(&["--resume", d, "--set", "wm.loss.focal_alpha=0.3"]);
    assert!(
        e.contains("only its schedule") && e.contains("focal_alpha"),
        "{e}"
    );
    let e = err(&["--resume", d, "--seed", "1"]);
    assert!(e.contains("--seed"), "{e}");
    let e = err(&["--resume", tmp.path().to_str().unwrap()]);
    assert!(e.contains("not a mawm run directory"), "{e}");
}
