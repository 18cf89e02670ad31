//! `mawm train --offline`: a run trained from a recorded dataset, evaluated live, stopped by
//! its budget and resumed with a larger one; an incomplete dataset refused.

mod common;
use common::{run_ok, QUICK};

#[test]
fn record_then_train_offline_then_resume_and_evaluate() {
    let tmp = tempfile::tempdir().unwrap();
    let (ds, run) = (tmp.path().join("ds"), tmp.path().join("run"));
    let (d, r) = (ds.to_str().unwrap(), run.to_str().unwrap());
    run_ok(&[
        "data", "record", "--env", "dot", "--steps", "200", "--out", d,
    ]);
    // QUICK without its agent-step flags: the schedule's intervals count updates here.
    let quick: Vec<&str> = QUICK.to_vec();
    let mut args = vec![
        "train",
        "--offline",
        d,
        "--updates",
        "6",
        "--eval-env",
        "dot",
        "--out",
        r,
    ];
    args.extend(&quick);
    let out = run_ok(&args);
    assert!(out.contains("finished 6 updates"), "{out}");
    assert!(out.contains("agent in dot"), "{out}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["summary"]["counters"]["updates"], 6);
    assert_eq!(summary["summary"]["counters"]["env_steps"], 256);
    let info = run_ok(&["inspect", run.join("log.mcap").to_str().unwrap()]);
    assert!(
        info.contains("/train/world_model") && info.contains("/eval"),
        "{info}"
    );
    // A larger budget continues the run; its checkpoint plays like any other.
    let out = run_ok(&["train", "--resume", r, "--updates", "8", "--device", "cpu"]);
    assert!(out.contains("finished 8 updates"), "{out}");
    let eval = run_ok(&["eval", "--run", r, "--episodes", "1", "--device", "cpu"]);
    assert!(eval.contains("dot (Agent policy)"), "{eval}");
    // Its world model open loop on held-out episodes (another seed).
    let held = tmp.path().join("held");
    let h = held.to_str().unwrap();
    run_ok(&[
        "data", "record", "--env", "dot", "--steps", "100", "--seed", "9", "--out", h,
    ]);
    let args = [
        "eval-wm",
        r,
        "--data",
        h,
        "--horizon",
        "6",
        "--windows",
        "3",
        "--pictures",
        "2",
        "--json",
    ];
    let report: serde_json::Value = serde_json::from_str(&run_ok(&args)).unwrap();
    assert_eq!(report["windows"], 3);
    let horizons = report["horizons"].as_array().unwrap();
    assert_eq!(horizons.len(), 7, "k = 0..=6");
    assert_eq!(horizons[3]["rows"], 3);
    assert_eq!(
        horizons[0]["rows"],
        3 * 4,
        "the filtered context rows after the first"
    );
    for h in horizons {
        let (m, s) = (
            h["moving_mse"].as_f64().unwrap(),
            h["static_mse"].as_f64().unwrap(),
        );
        assert!((0.0..=1.0).contains(&m) && (0.0..=1.0).contains(&s), "{h}");
        assert!(h["mask_f1"].is_null() || h["mask_f1"].as_f64().is_some());
    }
    let out = run.join("eval-wm/held");
    assert!(out.join("metrics.json").is_file() && out.join("window-1.png").is_file());
    assert!(!out.join("window-2.png").exists());
    let log = run_ok(&["inspect", out.join("eval-wm.mcap").to_str().unwrap()]);
    assert!(
        log.contains("/eval_wm/horizon") && log.contains("7 messages"),
        "{log}"
    );
}

#[test]
fn an_interrupted_recording_is_not_trained_on() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let d = ds.to_str().unwrap();
    run_ok(&[
        "data", "record", "--env", "dot", "--steps", "100", "--out", d,
    ]);
    let m = ds.join("manifest.json");
    let text = std::fs::read_to_string(&m).unwrap();
    std::fs::write(
        &m,
        text.replace("\"complete\": true", "\"complete\": false"),
    )
    .unwrap();
    let run = tmp.path().join("run");
    let out = common::mawm()
        .args([
            "train",
            "--offline",
            d,
            "--updates",
            "2",
            "--device",
            "cpu",
            "--out",
        ])
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("stopped at 128 of 100 steps") || err.contains("finish it"),
        "{err}"
    );
    assert!(!run.exists(), "nothing written");
}
