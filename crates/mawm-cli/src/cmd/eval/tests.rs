use super::*;
use crate::cmd::parse_flags;
use crate::cmd::write_json;
use crate::cmd::RunInfo;

fn plan(args: &[&str]) -> Result<EvalPlan> {
    resolve(&parse_flags::<EvalArgs>(args)?)
}

/// A run directory's `run.json` (no checkpoint: resolving does not read one).
fn run_dir(root: &std::path::Path, env: &str) -> PathBuf {
    let dir = root.join("run");
    std::fs::create_dir_all(dir.join("checkpoint")).unwrap();
    let info = RunInfo {
        env: env.into(),
        preset: "tiny".into(),
        seed: 0,
        protocol: None,
        mode: mawm_core::config::Mode::Mawm,
        mawm_version: "test".into(),
        created_unix: 0,
        offline: None,
    };
    write_json(&dir.join("run.json"), &info).unwrap();
    dir
}

#[test]
fn the_run_names_the_environment_and_the_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = run_dir(tmp.path(), "dot-scroll");
    let d = dir.to_str().unwrap();
    let p = plan(&[
        "--run",
        d,
        "--episodes",
        "7",
        "--seed",
        "3",
        "--device",
        "cpu",
    ])
    .unwrap();
    assert_eq!(
        p,
        EvalPlan {
            env_id: "dot-scroll".into(),
            player: Player::Agent(dir.join("checkpoint")),
            episodes: 7,
            seed: 3,
            device: Device::Cpu,
            json: false,
            shifted: Vec::new(),
        }
    );
    // A checkpoint inside a run: the environment from the run's run.json; --env overrides.
    let ck = dir.join("checkpoint");
    let c = ck.to_str().unwrap();
    assert_eq!(plan(&["--checkpoint", c]).unwrap().env_id, "dot-scroll");
    assert_eq!(
        plan(&["--checkpoint", c, "--env", "dot"]).unwrap().env_id,
        "dot"
    );
    let p = plan(&["--run", d, "--policy", "random", "--json"]).unwrap();
    assert_eq!((p.player, p.json), (Player::Random, true));
    assert!(
        std::fs::read_dir(&ck).unwrap().next().is_none(),
        "resolving wrote files"
    );
}

#[test]
fn what_is_missing_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let err = |args: &[&str]| format!("{:#}", plan(args).unwrap_err());
    let e = err(&["--policy", "random"]);
    assert!(e.contains("--env"), "{e}");
    let e = err(&["--env", "dot"]);
    assert!(e.contains("--run DIR or --checkpoint DIR"), "{e}");
    let e = err(&["--env", "dot", "--policy", "random", "--episodes", "0"]);
    assert!(e.contains("--episodes"), "{e}");
    let e = err(&["--env", "nope", "--policy", "random"]);
    assert!(e.contains("unknown environment `nope`"), "{e}");
    let e = err(&["--run", tmp.path().to_str().unwrap()]);
    assert!(e.contains("not a mawm run directory"), "{e}");
}
