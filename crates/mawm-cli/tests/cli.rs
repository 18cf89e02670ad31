//! CLI integration tests: a tiny `train` run, its MCAP log, resume, SIGINT, and bad input.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{mawm, run_ok, QUICK};

/// Decodes every message of a log with its schema; returns (topic, schema name, JSON) rows.
fn decode(path: &Path) -> Vec<(String, String, serde_json::Value)> {
    let bytes = std::fs::read(path).unwrap();
    let mut rows = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.channel.message_encoding, "json");
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        rows.push((m.channel.topic.clone(), schema.name.clone(), v));
    }
    // A summary section with chunk indexes: a standard reader can seek.
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section");
    assert!(!summary.chunk_indexes.is_empty());
    rows
}

/// Every channel of a typed record has that record's schema: its title and fields, plus `step`.
fn check_schemas(path: &Path) {
    use mawm_core::trainer::evaluation::EvalStats;
    use mawm_core::trainer::metrics::BehaviorRecord;
    use mawm_core::trainer::metrics::EpisodeRecord;
    use mawm_core::trainer::metrics::Record;
    use mawm_core::trainer::metrics::StatsRecord;
    use mawm_core::trainer::metrics::WorldModelRecord;
    let bytes = std::fs::read(path).unwrap();
    let mut seen = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let s = m.channel.schema.as_ref().unwrap();
        let v: serde_json::Value = serde_json::from_slice(&s.data).unwrap();
        seen.insert(m.channel.topic.clone(), v);
    }
    let fields = |v: &serde_json::Value| {
        let mut k: Vec<String> = v["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        k.sort();
        k
    };
    for (channel, record) in [
        (WorldModelRecord::CHANNEL, WorldModelRecord::schema()),
        (BehaviorRecord::CHANNEL, BehaviorRecord::schema()),
        (StatsRecord::CHANNEL, StatsRecord::schema()),
        (EpisodeRecord::CHANNEL, EpisodeRecord::schema()),
        (EvalStats::CHANNEL, EvalStats::schema()),
    ] {
        let got = seen
            .get(&format!("/{channel}"))
            .unwrap_or_else(|| panic!("no channel /{channel}: {:?}", seen.keys()));
        let mut want = fields(&record);
        want.push("step".into());
        want.sort();
        assert_eq!(fields(got), want, "{channel}");
        assert_eq!(got["title"], record["title"], "{channel}");
    }
}

#[test]
fn tiny_train_writes_a_readable_run_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let mut args = vec!["train", "--steps", "70", "--out", d];
    args.extend_from_slice(QUICK);
    let out = run_ok(&args);
    assert!(out.contains("random policy"), "{out}");
    for f in [
        "run.json",
        "config.json",
        "log.mcap",
        "summary.json",
        "checkpoint/latest",
        "checkpoint/replay",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let rows = decode(&dir.join("log.mcap"));
    check_schemas(&dir.join("log.mcap"));
    let wm: Vec<_> = rows
        .iter()
        .filter(|(t, _, _)| t == "/train/world_model")
        .collect();
    assert!(!wm.is_empty());
    for (_, _, v) in &wm {
        for k in [
            "loss",
            "video",
            "motion",
            "reward",
            "cont",
            "dyn",
            "rep",
            "sigma_video",
        ] {
            assert!(
                v[k].as_f64().map(f64::is_finite).unwrap_or(false),
                "{k} not finite in {v}"
            );
        }
    }
    assert!(rows
        .iter()
        .any(|(t, s, _)| t == "/images/predicted_frame" && s == "foxglove.CompressedImage"));
    // Observation and GMM mask from the first agent step on (the prefill included).
    let first_obs = rows
        .iter()
        .find(|(t, _, _)| t == "/images/observation")
        .map(|(_, _, v)| v["frame_id"].clone());
    assert_eq!(first_obs, Some(serde_json::json!("env_step_1")));
    assert!(rows.iter().any(|(t, _, _)| t == "/episodes"));
    // inspect reads it back.
    let j: serde_json::Value = serde_json::from_str(&run_ok(&[
        "inspect",
        dir.join("log.mcap").to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert!(j["messages"].as_u64().unwrap() as usize == rows.len());
    assert!(j["metadata"]["config"]["wm"]["loss"]["r_dizzy"].as_f64() == Some(0.05));

    // An existing run directory is refused without --resume.
    let mut again = vec!["train", "--steps", "70", "--out", d];
    again.extend_from_slice(QUICK);
    let out = mawm().args(&again).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--resume"));

    // The acting part exports to a directory of its own, which a second export refuses.
    let policy = tmp.path().join("policy");
    let out = run_ok(&["export-policy", d, "--out", policy.to_str().unwrap()]);
    assert!(
        out.contains("tensors") && policy.join("manifest.json").exists(),
        "{out}"
    );
    let again = mawm()
        .args(["export-policy", d, "--out", policy.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        !again.status.success()
            && String::from_utf8_lossy(&again.stderr).contains("already exists")
    );
    // `mawm eval` plays the exported policy.
    let e: serde_json::Value = serde_json::from_str(&run_ok(&[
        "eval",
        "--checkpoint",
        policy.to_str().unwrap(),
        "--env",
        "dot",
        "--episodes",
        "2",
        "--device",
        "cpu",
        "--json",
    ]))
    .unwrap();
    assert_eq!(e["episodes"], 2, "{e}");

    // --resume continues the step count.
    run_ok(&["train", "--resume", d, "--steps", "90", "--device", "cpu"]);
    let m = latest_manifest(&dir);
    assert_eq!(m["counters"]["env_steps"], 90);
    assert!(dir.join("log-resume-1.mcap").exists());
    let rows = decode(&dir.join("log-resume-1.mcap"));
    let steps: Vec<u64> = rows
        .iter()
        .filter(|(t, _, _)| t == "/train/stats")
        .filter_map(|(_, _, v)| v["step"].as_u64())
        .collect();
    assert!(
        steps.iter().all(|&s| s > 70) && steps.contains(&90),
        "{steps:?}"
    );

    // eval on the run, JSON for scripts.
    let e: serde_json::Value = serde_json::from_str(&run_ok(&[
        "eval",
        "--run",
        d,
        "--episodes",
        "2",
        "--json",
        "--device",
        "cpu",
    ]))
    .unwrap();
    assert_eq!(e["episodes"], 2);
    assert!(
        e["mean"].as_f64().is_some()
            && e["median"].as_f64().is_some()
            && e["std"].as_f64().is_some()
    );
    let r: serde_json::Value = serde_json::from_str(&run_ok(&[
        "eval",
        "--policy",
        "random",
        "--env",
        "dot",
        "--episodes",
        "3",
        "--json",
    ]))
    .unwrap();
    assert_eq!(r["episodes"], 3);
}

#[test]
fn sigint_leaves_a_checkpoint_and_a_finished_log() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut args = vec!["train", "--steps", "100000", "--out", dir.to_str().unwrap()];
    args.extend_from_slice(QUICK);
    let child = mawm()
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until training has produced a first checkpoint, then interrupt.
    let start = Instant::now();
    while !dir.join("checkpoint/latest").exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(500));
    unsafe_kill(child.id(), 2);
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("mawm train --resume"), "{err}");
    decode(&dir.join("log.mcap"));
    // The checkpoint loads: evaluation from it works.
    run_ok(&[
        "eval",
        "--run",
        dir.to_str().unwrap(),
        "--episodes",
        "1",
        "--device",
        "cpu",
    ]);
}

/// SIGKILL (no chance to clean up): the last checkpoint still resumes and the log is readable
/// up to its last complete chunk.
#[test]
fn sigkill_leaves_a_usable_checkpoint_and_a_readable_log() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let mut args = vec!["train", "--steps", "100000", "--out", d];
    args.extend_from_slice(QUICK);
    let mut child = mawm()
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // A checkpoint, and a log longer than one 256 KiB chunk (images every 5 updates).
    let start = Instant::now();
    let log = dir.join("log.mcap");
    while !(dir.join("checkpoint/latest").exists()
        && std::fs::metadata(&log).map_or(0, |m| m.len()) > 400 * 1024)
    {
        assert!(
            start.elapsed() < Duration::from_secs(180),
            "no checkpoint / no full chunk appeared"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let j: serde_json::Value =
        serde_json::from_str(&run_ok(&["inspect", log.to_str().unwrap(), "--json"])).unwrap();
    assert!(j["messages"].as_u64().unwrap() > 0, "{j}");
    assert!(j["channels"]["/train/world_model"].is_object(), "{j}");
    let m = latest_manifest(&dir);
    let at = m["counters"]["env_steps"].as_u64().unwrap();
    // Resume from it and run a few more steps.
    let target = (at + 10).to_string();
    run_ok(&[
        "train", "--resume", d, "--steps", &target, "--device", "cpu",
    ]);
    let m = latest_manifest(&dir);
    assert_eq!(m["counters"]["env_steps"].as_u64(), Some(at + 10));
}

/// The manifest of the checkpoint `checkpoint/latest` of run `dir` names.
fn latest_manifest(dir: &std::path::Path) -> serde_json::Value {
    // Its first line; the second is the name's checksum.
    let text = std::fs::read_to_string(dir.join("checkpoint/latest")).unwrap();
    let path = dir
        .join("checkpoint")
        .join(text.lines().next().unwrap_or("").trim())
        .join("manifest.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn unsafe_kill(pid: u32, sig: i32) {
    let ok = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .status()
        .unwrap()
        .success();
    assert!(ok);
}

#[test]
fn info_and_envs_print_one_json_object() {
    let j: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", "--preset", "paper", "--json"])).unwrap();
    assert_eq!(j["params"]["total"], 45_422_453);
    assert_eq!(j["params"]["world_model"], 42_138_736);
    assert_eq!(j["params"]["motion_predictor"], 19_567_553);
    let e: serde_json::Value = serde_json::from_str(&run_ok(&["envs", "--json"])).unwrap();
    let ids: Vec<&str> = e["envs"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| x["id"].as_str())
        .collect();
    assert!(
        ids.contains(&"dot") && ids.contains(&"atari:pong") && ids.contains(&"dmc:cheetah_run")
    );
    assert_eq!(ids.iter().filter(|i| i.starts_with("atari:")).count(), 26);
}

#[test]
fn bench_update_prints_every_step_kind_and_the_dreamerv3_switch_shrinks_the_model() {
    let run = |mode: &str| -> serde_json::Value {
        let out = run_ok(&[
            "bench",
            "update",
            "--preset",
            "tiny",
            "--mode",
            mode,
            "--rounds",
            "1",
            "--act-steps",
            "2",
            "--threads",
            "1",
            "--json",
        ]);
        serde_json::from_str(&out).unwrap()
    };
    let m = run("mawm");
    for k in ["world_model", "actor_critic", "update", "act"] {
        let t = m[k]["median_s"].as_f64().unwrap();
        assert!(t > 0.0 && t.is_finite(), "{k}: {t}");
    }
    assert_eq!(
        (m["batch_size"].as_i64(), m["batch_length"].as_i64()),
        (Some(8), Some(16))
    );
    assert_eq!(m["threads"], 1);
    assert!(m["gflop_world_model"].as_f64().unwrap() > 1.0);
    assert!(m["matmul_gflops"].as_f64().unwrap() > 0.0);
    let d = run("dreamerv3");
    assert!(d["params_world_model"].as_i64() < m["params_world_model"].as_i64());
    assert!(d["gflop_world_model"].as_f64() < m["gflop_world_model"].as_f64());
    // The text form names every row.
    let text = run_ok(&[
        "bench",
        "update",
        "--preset",
        "tiny",
        "--rounds",
        "1",
        "--act-steps",
        "2",
    ]);
    for row in [
        "world model",
        "actor-critic",
        "update (both)",
        "act (B = 1)",
        "matmul rate",
    ] {
        assert!(text.contains(row), "{text}");
    }
}

#[test]
fn bench_paths_pairs_each_path_with_every_path_on() {
    let out = run_ok(&[
        "bench",
        "paths",
        "--paths",
        "focal-loss,one-hot-draw",
        "--rounds",
        "2",
        "--act-steps",
        "2",
        "--threads",
        "1",
        "--json",
    ]);
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rows = r["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|x| x["path"].as_str().unwrap()).collect();
    assert_eq!(names, ["focal-loss", "one-hot-draw"]);
    for row in rows {
        for k in ["update", "act"] {
            let x = &row[k];
            let (on, off) = (
                x["on_median_s"].as_f64().unwrap(),
                x["off_median_s"].as_f64().unwrap(),
            );
            assert!(on > 0.0 && off > 0.0, "{row}");
            let (lo, pt, hi) = (
                x["ratio"]["lo"].as_f64().unwrap(),
                x["ratio"]["point"].as_f64().unwrap(),
                x["ratio"]["hi"].as_f64().unwrap(),
            );
            assert!(lo <= pt && pt <= hi && pt > 0.0, "{row}");
        }
    }
    assert_eq!(r["rounds"], 2);
}

#[test]
fn bench_checkpoint_writes_only_new_steps_and_reads_back_the_same_replay() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run_ok(&[
        "bench",
        "checkpoint",
        "--stored",
        "3000",
        "--new",
        "500",
        "--dir",
        tmp.path().to_str().unwrap(),
        "--json",
    ]);
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(j["resume_identical"], true, "{j}");
    let ratio = j["incremental_written_per_new_byte"].as_f64().unwrap();
    assert!((0.99..=1.1).contains(&ratio), "{j}");
    assert!(j["first"]["written_mib"].as_f64().unwrap() > 36.0, "{j}");
    // Nothing is left behind in the directory it was given.
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn doctor_passes_here_and_names_the_fix_when_the_venv_is_broken() {
    let out = mawm().args(["doctor", "--json"]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    // One JSON object on stdout, even though the ALE prints a banner while it is checked.
    let j: serde_json::Value =
        serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    let names: Vec<&str> = j["checks"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|c| c["name"].as_str())
        .collect();
    for n in [
        "libtorch",
        "CUDA",
        "disk",
        "python",
        "venv pins",
        "bridge imports",
        "Atari ROMs",
        "DMC rendering (headless)",
        "OpenCV MOG2",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    for c in j["checks"].as_array().unwrap() {
        if c["required"] == true {
            assert_eq!(c["ok"], true, "{c}");
        }
    }
    assert!(out.status.success() && j["ok"] == true, "{j}");

    // A venv without the bridge's packages: a ✘ line with the fix, and exit status 1.
    let tmp = tempfile::tempdir().unwrap();
    let real = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/pyvenv.cfg"),
    )
    .unwrap();
    let version = real
        .lines()
        .find_map(|l| l.strip_prefix("version = "))
        .unwrap()
        .trim()
        .to_string();
    let short: Vec<&str> = version.split('.').take(2).collect();
    std::fs::create_dir_all(
        tmp.path()
            .join(format!("lib/python{}/site-packages", short.join("."))),
    )
    .unwrap();
    std::fs::write(
        tmp.path().join("pyvenv.cfg"),
        format!("version = {version}\ninclude-system-site-packages = false\n"),
    )
    .unwrap();
    let out = mawm()
        .args(["doctor"])
        .env("MAWM_VENV", tmp.path())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.contains("✘ python bridge") && text.contains("fix: make setup"),
        "{text}"
    );
    assert!(text.contains("✔ libtorch"), "{text}");
}

#[test]
fn bench_memory_samples_rss_and_the_replay_over_the_run() {
    let out = run_ok(&[
        "bench",
        "memory",
        "--updates",
        "40",
        "--preset",
        "tiny",
        "--set",
        "train.batch_size=2",
        "--set",
        "train.batch_length=8",
        "--set",
        "train.prefill=20",
        "--set",
        "train.pretrain=2",
        "--json",
    ]);
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    let s = j["samples"].as_array().unwrap();
    assert!(s.len() >= 20, "{j}");
    let updates: Vec<u64> = s.iter().map(|x| x["updates"].as_u64().unwrap()).collect();
    assert!(updates.windows(2).all(|w| w[1] > w[0]), "{updates:?}");
    assert!(s.iter().all(|x| x["rss_mib"].as_f64().unwrap() > 10.0));
    assert!(j["growth_beyond_replay_mib"].as_f64().unwrap().is_finite());
}
