//! Visual shifts from the command line: `mawm envs` lists them, `mawm eval --shifts all` plays
//! a trained agent clean and under each, a bad shift is an error naming it.

mod common;
use common::{mawm, run_ok, QUICK};

#[test]
fn a_trained_agent_is_evaluated_clean_and_under_every_shift() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    let mut args = vec!["train", "--steps", "30", "--out", r];
    args.extend(QUICK);
    run_ok(&args);
    let out = run_ok(&[
        "eval",
        "--run",
        r,
        "--shifts",
        "all",
        "--episodes",
        "2",
        "--device",
        "cpu",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rows = v["rows"].as_array().unwrap();
    let ids: Vec<&str> = rows.iter().map(|r| r["env"].as_str().unwrap()).collect();
    assert_eq!(ids, ["dot", "dot@palette", "dot@moving_bg"]);
    for r in rows {
        assert_eq!(r["episodes"], 2);
        let (lo, m, hi) = (
            r["lo"].as_f64().unwrap(),
            r["mean"].as_f64().unwrap(),
            r["hi"].as_f64().unwrap(),
        );
        assert!(lo <= m && m <= hi, "{r}");
    }
    let table = run_ok(&[
        "eval",
        "--run",
        r,
        "--shift",
        "palette",
        "--episodes",
        "1",
        "--device",
        "cpu",
    ]);
    assert!(
        table.contains("dot@palette") && table.contains("vs clean"),
        "{table}"
    );
    // A training run that evaluates under a shift (eval.env).
    let shifted = tmp.path().join("shifted");
    let mut args = vec![
        "train",
        "--steps",
        "30",
        "--out",
        shifted.to_str().unwrap(),
        "--set",
        "eval.env=@palette",
    ];
    args.extend(QUICK);
    run_ok(&args);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shifted.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["eval_env"], "dot@palette");
    let envs = run_ok(&["envs"]);
    assert!(
        envs.contains("@palette") && envs.contains("@moving_bg"),
        "{envs}"
    );
    let bad = mawm()
        .args([
            "eval",
            "--run",
            r,
            "--shift",
            "sepia",
            "--episodes",
            "1",
            "--device",
            "cpu",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(1), "{err}");
    assert!(
        err.contains("dot@sepia") && err.contains("unknown shift"),
        "{err}"
    );
}
