//! `mawm data record` and `mawm data info` from the command line: a recording, its summary,
//! the Python reader on it, and a recording stopped by SIGINT and continued.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mawm_core::data::Dataset;

mod common;
use common::{mawm, run_ok, venv};

#[test]
fn record_info_and_the_python_reader_agree() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    let d = dir.to_str().unwrap();
    run_ok(&[
        "data", "record", "--env", "dot", "--steps", "300", "--seed", "3", "--out", d,
    ]);
    let info: serde_json::Value =
        serde_json::from_str(&run_ok(&["data", "info", d, "--json"])).unwrap();
    assert_eq!(info["complete"], true);
    assert_eq!(
        (info["episodes"].as_u64(), info["steps"].as_u64()),
        (Some(5), Some(320))
    );
    assert_eq!(info["rows"], 325);
    let table = run_ok(&["data", "info", d]);
    assert!(
        table.contains("complete") && table.contains("5  (320 agent steps"),
        "{table}"
    );

    // What the Rust reader holds, against what the Python reader loads.
    let ds = Dataset::open(&dir).unwrap();
    let t = ds.read_file(0).unwrap();
    let frames = t
        .get("frames")
        .unwrap()
        .sum(tch::Kind::Int64)
        .int64_value(&[]);
    let moving: i64 = {
        let packed = Vec::<u8>::try_from(t.get("masks").unwrap().flatten(0, -1)).unwrap();
        packed.iter().map(|b| i64::from(b.count_ones() as u8)).sum()
    };
    let rewards: f64 = ds.manifest().files.iter().flat_map(|f| &f.returns).sum();
    assert!(moving > 0, "the masks mark moving pixels");
    let script = format!(
        "from mawm_bridge import dataset\n\
         d = dataset.load({d:?})\n\
         assert d['frames'].shape == (325, 64, 64, 3) and d['masks'].shape == (325, 64, 64)\n\
         assert d['actions'].shape == (325, 5) and d['is_first'].sum() == 5 and d['is_last'].sum() == 5\n\
         assert (d['masks'][d['is_first']] == 0).all() and (d['actions'][d['is_first']] == 0).all()\n\
         print(int(d['frames'].astype('int64').sum()), int(d['masks'].astype('int64').sum()), float(d['rewards'].sum()))"
    );
    let out = Command::new(venv().join("bin/python"))
        .args(["-c", &script])
        .output()
        .expect("run the venv's python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = String::from_utf8_lossy(&out.stdout);
    let v: Vec<f64> = got.split_whitespace().map(|x| x.parse().unwrap()).collect();
    assert_eq!(v[0] as i64, frames, "frame bytes' sum");
    assert_eq!(v[1] as i64, moving, "moving pixels");
    assert!(
        (v[2] - rewards).abs() < 1e-6,
        "rewards {} vs {rewards}",
        v[2]
    );
}

#[test]
fn a_recording_stopped_by_sigint_keeps_its_episodes_and_the_same_command_finishes_it() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, cut) = (tmp.path().join("whole"), tmp.path().join("cut"));
    let args = |out: &std::path::Path| {
        let o = out.to_str().unwrap().to_string();
        [
            "data", "record", "--env", "dot", "--steps", "12000", "--out", &o,
        ]
        .map(String::from)
    };
    run_ok(&args(&whole).iter().map(String::as_str).collect::<Vec<_>>());
    let mut child = mawm()
        .args(args(&cut))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Once the first file of episodes is listed, stop it as Ctrl-C would.
    let t0 = Instant::now();
    while Dataset::open(&cut).map_or(true, |d| d.manifest().files.is_empty()) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no episodes written"
        );
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: a plain signal to our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    let m = Dataset::open(&cut).unwrap().manifest().clone();
    if out.status.code() == Some(130) {
        assert!(err.contains("run the same command to continue"), "{err}");
        assert!(
            !m.complete && m.steps < 12000 && m.steps.is_multiple_of(64),
            "{m:?}"
        );
        let info = run_ok(&["data", "info", cut.to_str().unwrap()]);
        assert!(info.contains("INCOMPLETE"), "{info}");
    } else {
        // It finished before the signal arrived; the continuation below is then a no-op.
        assert!(out.status.success(), "{err}");
    }
    run_ok(&args(&cut).iter().map(String::as_str).collect::<Vec<_>>());
    let (a, b) = (Dataset::open(&whole).unwrap(), Dataset::open(&cut).unwrap());
    assert!(b.manifest().complete);
    assert_eq!(a.manifest().steps, b.manifest().steps);
    let rows = |d: &Dataset| {
        (0..d.manifest().files.len())
            .map(|k| {
                d.read_file(k)
                    .unwrap()
                    .get("frames")
                    .unwrap()
                    .shallow_clone()
            })
            .collect::<Vec<_>>()
    };
    assert!(tch::Tensor::cat(&rows(&a), 0).equal(&tch::Tensor::cat(&rows(&b), 0)));
}
