//! The kill soak at CI size: `mawm bench soak --kills 4 --damage 2` SIGKILLs a tiny training
//! four times at random moments and resumes it, damaging a random file of the newest
//! checkpoint after two of the kills; the report's checks must all hold.

use std::process::Command;

#[test]
fn sigkills_and_damaged_files_lose_at_most_one_interval_and_resume_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mawm"))
        .args([
            "bench", "soak", "--kills", "4", "--damage", "2", "--steps", "120", "--json", "--dir",
        ])
        .arg(tmp.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let r: serde_json::Value =
        serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}"));
    assert_eq!(r["kills"].as_array().map(|k| k.len()), Some(4), "{r}");
    let damages = r["damages"].as_array().unwrap();
    assert_eq!(damages.len(), 2, "{r}");
    assert!(
        damages.iter().all(|d| d["detected"] == true),
        "{r}\n{stderr}"
    );
    assert_eq!(r["unreadable_checkpoints"], 0, "{r}");
    assert_eq!(r["unreadable_logs"], 0, "{r}");
    assert!(
        r["max_lost_steps"].as_u64().unwrap() <= r["checkpoint_every"].as_u64().unwrap(),
        "{r}"
    );
    assert_eq!(r["counters_match"], true, "{r}\n{stderr}");
    assert_eq!(r["final_eval_matches"], true, "{r}\n{stderr}");
    assert_eq!(r["passed"], true, "{r}");
    assert!(out.status.success());
    assert_eq!(
        std::fs::read_dir(tmp.path()).unwrap().count(),
        0,
        "the soak cleans up"
    );
}
