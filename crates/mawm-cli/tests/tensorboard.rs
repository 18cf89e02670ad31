//! Issue 15: a run's metrics open in TensorBoard's own reader with every tag — written live by
//! `mawm train --tensorboard` and converted by `mawm inspect --tensorboard` — and equal, value
//! for value, to the CSV export read back with a CSV parser.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

mod common;
use common::{python_has, run_ok, venv, QUICK};

type Series = BTreeMap<String, Vec<(u64, f64)>>;
/// Image tag → (step, width, height) of each image.
type Shots = BTreeMap<String, Vec<(u64, u64, u64)>>;

/// TensorBoard's reader on `dir`: (scalars, images as (step, width, height)).
fn read_tensorboard(dir: &Path) -> (Series, Shots) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_tensorboard.py");
    let out = Command::new(venv().join("bin/python"))
        .arg(&script)
        .arg(dir)
        .output()
        .expect("run the venv's python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let scalars = v["scalars"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, s)| {
            let pts = s
                .as_array()
                .unwrap()
                .iter()
                .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap()))
                .collect();
            (t.clone(), pts)
        })
        .collect();
    let images = v["images"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, s)| {
            let pts = s
                .as_array()
                .unwrap()
                .iter()
                .map(|p| {
                    (
                        p[0].as_u64().unwrap(),
                        p[1].as_u64().unwrap(),
                        p[2].as_u64().unwrap(),
                    )
                })
                .collect();
            (t.clone(), pts)
        })
        .collect();
    (scalars, images)
}

/// The CSV export, parsed: column → (step, value) for every non-empty cell.
fn read_csv(path: &Path) -> Series {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(header[0], "step");
    let mut cols: Series = BTreeMap::new();
    for rec in r.records() {
        let rec = rec.unwrap();
        assert_eq!(rec.len(), header.len(), "every row has every column");
        let step: u64 = rec[0].parse().unwrap();
        for (name, cell) in header.iter().zip(rec.iter()).skip(1) {
            if !cell.is_empty() {
                cols.entry(name.clone())
                    .or_default()
                    .push((step, cell.parse().unwrap()));
            }
        }
    }
    cols
}

#[test]
fn tensorboard_and_csv_carry_every_metric_of_a_run() {
    if !python_has(
        "tensorboard",
        "MAWM_REQUIRE_TENSORBOARD",
        "make setup-tensorboard",
    ) {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let mut args = vec![
        "train",
        "--steps",
        "70", // one 64-step dot episode ends
        "--tensorboard",
        "--out",
        run.to_str().unwrap(),
    ];
    args.extend_from_slice(QUICK);
    args.extend(["--set", "train.eval_every=30"]);
    run_ok(&args);
    let log = run.join("log.mcap");
    let csv = tmp.path().join("metrics.csv");
    let converted = tmp.path().join("converted");
    let out = run_ok(&[
        "inspect",
        log.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--tensorboard",
        converted.to_str().unwrap(),
    ]);
    assert!(out.contains("TensorBoard events written to"), "{out}");

    let table = read_csv(&csv);
    for want in [
        "train/world_model/loss",
        "train/world_model/sigma_video",
        "train/behavior/actor_loss",
        "train/stats/updates",
        "episodes/return",
        "eval/mean",
    ] {
        assert!(
            table.contains_key(want),
            "CSV has no {want}: {:?}",
            table.keys()
        );
    }
    for dir in [run.join("tensorboard"), converted] {
        let (scalars, images) = read_tensorboard(&dir);
        // Every CSV column is a TensorBoard tag with the same points (f32 in the event file).
        for (tag, pts) in &table {
            let got = scalars
                .get(tag)
                .unwrap_or_else(|| panic!("{}: no tag {tag}", dir.display()));
            let want: Vec<(u64, f64)> = pts.iter().copied().filter(|p| p.1.is_finite()).collect();
            assert_eq!(got.len(), want.len(), "{tag} in {}", dir.display());
            for ((s1, v1), (s2, v2)) in got.iter().zip(&want) {
                assert_eq!(s1, s2, "{tag}");
                assert!(
                    (v1 - v2).abs() <= 1e-6 * v2.abs().max(1.0),
                    "{tag} at {s1}: {v1} vs {v2}"
                );
            }
        }
        assert_eq!(
            scalars.keys().collect::<Vec<_>>(),
            table.keys().collect::<Vec<_>>(),
            "no tag beyond the CSV's columns"
        );
        for ch in [
            "images/observation",
            "images/predicted_frame",
            "images/gmm_mask",
            "images/predicted_mask",
        ] {
            let shots = images
                .get(ch)
                .unwrap_or_else(|| panic!("{}: no image tag {ch}", dir.display()));
            assert!(!shots.is_empty());
            assert!(
                shots.iter().all(|&(_, w, h)| (w, h) == (64, 64)),
                "{shots:?}"
            );
        }
    }
}
