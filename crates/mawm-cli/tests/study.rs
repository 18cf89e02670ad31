//! `mawm study`: the shipped 2-variant × 2-seed study (`studies/dot-mini.toml`) through the
//! local executor, stopped midway and run again (finished runs skipped, the interrupted ones
//! resumed from their checkpoints), then its report; then the same study through the Ray
//! executor on a local Ray cluster, which must give the same table.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

fn mawm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mawm"))
}

fn study_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies/dot-mini.toml")
}

fn runs(out: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for variant in ["mawm", "dreamerv3"] {
        for seed in [0, 1] {
            v.push(out.join("dot").join(variant).join(format!("seed-{seed}")));
        }
    }
    v
}

fn status(out: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(out.join("status.json")).expect("status.json");
    serde_json::from_str(&text).expect("status.json is JSON")
}

#[test]
fn a_study_stops_resumes_and_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("study");
    let file = study_file();
    let args = [
        "study",
        "run",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "2",
        "--threads-per-run",
        "1",
    ];
    // First pass: stop it (SIGTERM, as a scheduler would) once the first two runs are done and
    // the next ones have written a checkpoint.
    let child = mawm()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let dirs = runs(&out);
    loop {
        let done = dirs
            .iter()
            .filter(|d| d.join("summary.json").exists())
            .count();
        let ckpt = dirs
            .iter()
            .filter(|d| !d.join("summary.json").exists() && d.join("checkpoint/latest").exists())
            .count();
        if done >= 2 && ckpt >= 1 {
            break;
        }
        assert!(
            done < 4,
            "the whole study finished before it could be stopped"
        );
        assert!(
            start.elapsed() < Duration::from_secs(900),
            "the study made no progress"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let ok = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let first = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&first.stderr);
    assert_eq!(first.status.code(), Some(130), "{err}");
    assert!(err.contains("continue with the same command"), "{err}");
    let s = status(&out);
    let count =
        |s: &[serde_json::Value], state: &str| s.iter().filter(|r| r["state"] == state).count();
    assert_eq!(count(&s, "finished"), 2, "{s:?}");
    assert!(count(&s, "interrupted") >= 1, "{s:?}");

    // Second pass: the two finished runs are skipped, the rest resume or start, all finish.
    let second = mawm().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{err}");
    assert!(err.contains("2 finished, "), "{err}");
    let s = status(&out);
    assert_eq!(count(&s, "skipped"), 2, "{s:?}");
    assert_eq!(count(&s, "finished"), 2, "{s:?}");
    assert!(s.iter().any(|r| r["resumed"] == true), "{s:?}");
    for d in &dirs {
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(
            m["summary"]["counters"]["env_steps"],
            160,
            "{}",
            d.display()
        );
        assert!(m["summary"]["final_eval"]["mean"]
            .as_f64()
            .unwrap()
            .is_finite());
    }

    // A third pass has nothing to do.
    let third = mawm().args(args).output().unwrap();
    assert!(third.status.success());
    assert_eq!(count(&status(&out), "skipped"), 4);

    // The report: every statistic finite, intervals around their points.
    let csv = tmp.path().join("r.csv");
    let rep = mawm()
        .args([
            "study",
            "report",
            out.to_str().unwrap(),
            "--json",
            "--reps",
            "2000",
        ])
        .args(["--csv", csv.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        rep.status.success(),
        "{}",
        String::from_utf8_lossy(&rep.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&rep.stdout).expect("one JSON object");
    let envs = r["envs"].as_array().unwrap();
    assert_eq!(envs.len(), 2);
    for e in envs {
        assert_eq!(e["seeds"], 2);
        for k in ["mean", "median", "iqm", "optimality_gap"] {
            let (p, lo, hi) = (
                e[k]["point"].as_f64().unwrap(),
                e[k]["lo"].as_f64().unwrap(),
                e[k]["hi"].as_f64().unwrap(),
            );
            assert!(p.is_finite() && lo <= p && p <= hi, "{k}: {e}");
        }
    }
    let p = &r["improvement"][0];
    assert_eq!(
        (p["variant"].as_str(), p["baseline"].as_str()),
        (Some("mawm"), Some("dreamerv3"))
    );
    let prob = p["probability"]["point"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&prob), "{p}");
    // Evaluations at 80 and 160 steps: a curve of two points per variant.
    assert_eq!(r["curves"].as_array().unwrap().len(), 4, "{}", r["curves"]);
    assert!(r["missing"].as_array().unwrap().is_empty());
    assert!(out.join("report.md").exists());
    // The picture, SVG and PNG (one line per variant, named in the legend), wherever a font
    // for its labels exists (it does on this project's machines); else the report says why.
    let font = std::path::Path::new("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf").exists();
    if font {
        let svg = std::fs::read_to_string(out.join("curves.svg")).expect("curves.svg");
        assert!(
            svg.contains("mawm") && svg.contains("dreamerv3"),
            "legend missing"
        );
        let png = std::fs::read(out.join("curves.png")).expect("curves.png");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        // Beside it, every seed's final score, labelled with its seed.
        let strip = std::fs::read_to_string(out.join("seeds.svg")).expect("seeds.svg");
        assert!(
            strip.contains("mawm") && strip.contains("dreamerv3"),
            "variants missing"
        );
        // One dot per finished run (2 seeds × 2 variants).
        assert_eq!(strip.matches("<circle").count(), 4, "one dot per seed");
        let png = std::fs::read(out.join("seeds.png")).expect("seeds.png");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(
            md.contains("](seeds.png)") && md.contains("P(> dreamerv3)"),
            "{md}"
        );
    } else {
        let err = String::from_utf8_lossy(&rep.stderr);
        assert!(err.contains("MAWM_FONT"), "{err}");
    }
    assert_eq!(csv::Reader::from_path(&csv).unwrap().records().count(), 2);

    // The same study on a private local Ray cluster: the same runs (same seeds, same binary,
    // exact resume) must give the same table.
    if !ray_available() {
        return;
    }
    let ray_out = tmp.path().join("ray");
    let ray = mawm()
        .args(["study", "run", file.to_str().unwrap()])
        .args(["--out", ray_out.to_str().unwrap(), "--executor", "ray"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&ray.stderr);
    assert!(ray.status.success(), "{err}");
    assert!(err.contains("executor: Ray 2.60.0"), "{err}");
    assert_eq!(count(&status(&ray_out), "finished"), 4, "{err}");
    let rep = mawm()
        .args(["study", "report", ray_out.to_str().unwrap(), "--json"])
        .args(["--reps", "2000"])
        .output()
        .unwrap();
    assert!(rep.status.success());
    let rr: serde_json::Value = serde_json::from_slice(&rep.stdout).expect("one JSON object");
    assert_eq!(rr["envs"], r["envs"], "Ray and local tables differ");
    assert_eq!(rr["improvement"], r["improvement"]);
    assert_eq!(rr["curves"], r["curves"]);
}

/// Whether the project venv has Ray (`make setup-ray`); `make test` sets MAWM_REQUIRE_RAY so
/// that there a missing Ray fails instead of skipping the Ray half of the study test.
fn ray_available() -> bool {
    common::python_has("ray", "MAWM_REQUIRE_RAY", "make setup-ray")
}

#[test]
fn a_bad_study_file_starts_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("bad.toml");
    let text = std::fs::read_to_string(study_file()).unwrap().replace(
        "mode = \"dreamerv3\"",
        "mode = \"dreamerv3\"\nset = [\"wm.encoder.nokey=false\"]",
    );
    std::fs::write(&file, text).unwrap();
    let out = tmp.path().join("o");
    let r = mawm()
        .args([
            "study",
            "run",
            file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(err.contains("dreamerv3") && err.contains("nokey"), "{err}");
    assert!(!out.exists(), "nothing may be written for a bad study");
    let r = mawm()
        .args(["study", "report", tmp.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&r.stderr).contains("not a study directory"));
}

#[test]
fn an_offline_study_reports_its_world_models_against_the_baseline() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    for (env, name, steps, seed) in [
        ("dot", "dot", "300", "0"),
        ("dot", "dot-heldout", "200", "1"),
        ("dot@palette", "dot-palette-heldout", "200", "1"),
    ] {
        let out = root.join("data").join(name);
        common::run_ok(&[
            "data",
            "record",
            "--env",
            env,
            "--steps",
            steps,
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
        ]);
    }
    let file = root.join("wm.toml");
    std::fs::write(
        &file,
        r#"
name = "wm-mini"
envs = ["dot"]
seeds = [0, 1]
baseline = "dreamerv3"
preset = "tiny"
set = ["train.batch_size=4", "train.batch_length=16"]
[offline]
data = "data/{env}"
heldout = "data/{env}-heldout"
updates = 6
shifts = ["palette"]
[[variants]]
name = "mawm"
[[variants]]
name = "dreamerv3"
mode = "dreamerv3"
"#,
    )
    .unwrap();
    let out = root.join("out");
    let st = mawm()
        .current_dir(root)
        .args(["study", "run", "wm.toml", "--out", "out"])
        .env("MAWM_THREADS", "1")
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let args = |d: &str| {
        let cmd = std::fs::read_to_string(out.join(d).join("run.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&cmd).unwrap()
    };
    assert_eq!(args("dot/mawm/seed-1")["offline"]["updates"], 6);
    let st = mawm()
        .current_dir(root)
        .args(["study", "report", "out"])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let rows = report["world_model"].as_array().unwrap();
    assert_eq!(rows.len(), 3, "k = 1, 5, 15 on dot: {rows:?}");
    for r in rows {
        assert_eq!(r["seeds"], serde_json::json!([2, 2]));
        let ratio = r["ratio"]["point"].as_f64().unwrap();
        assert!(ratio > 0.0 && ratio.is_finite());
    }
    assert!(report["missing"].as_array().unwrap().is_empty());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("World model, open loop") && md.contains("mawm ÷ dreamerv3"),
        "{md}"
    );
    // The error at every horizon 1..=15 for each variant, over both seeds.
    let curve = report["world_model_curves"].as_array().unwrap();
    assert_eq!(curve.len(), 2 * 15, "{curve:?}");
    assert!(curve
        .iter()
        .all(|c| c["runs"] == 2 && c["step"].as_u64() >= Some(1)));
    let font = std::path::Path::new("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf").exists();
    if font {
        let svg = std::fs::read_to_string(out.join("world-model.svg")).expect("world-model.svg");
        assert!(svg.contains("mawm") && svg.contains("dreamerv3") && svg.contains("horizon"));
        // The same window from both variants' seed-0 runs: recorded, two predictions, two
        // errors, the GMM mask and MAWM's predicted mask (DreamerV3 has no motion predictor),
        // four horizons wide.
        let png = std::fs::read(out.join("windows-dot.png")).expect("windows-dot.png");
        let img = png_size(&png);
        assert_eq!(img, (200 + 4 * 132, 56 + 7 * 132), "7 bands of 4 tiles");
        assert!(
            md.contains("](world-model.png)") && md.contains("](windows-dot.png)"),
            "{md}"
        );
        // Under the shift: a row per held-out set (clean, palette), the recorded frames and
        // each variant's prediction at k = 1, 5, 15.
        let png = std::fs::read(out.join("shifts-dot.png")).expect("shifts-dot.png");
        assert_eq!(png_size(&png), (200 + 9 * 132, 56 + 2 * 132));
        assert!(md.contains("](shifts-dot.png)"), "{md}");
    }
}

/// Width and height from a PNG's header.
fn png_size(png: &[u8]) -> (u32, u32) {
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&png[16..20]), be(&png[20..24]))
}
