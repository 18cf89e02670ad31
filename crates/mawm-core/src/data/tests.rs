use std::cell::Cell;
use std::path::Path;

use tch::Tensor;

use super::*;
use crate::env::motion::{Mog2, Mog2Config, MotionMasker, MASK_PIXELS};
use crate::env::space::ActionSpace;
use crate::env::synthetic::{DotEnv, DotKind};
use crate::env::Env;
use crate::replay::{Replay, Transition};

fn header(target_steps: u64) -> Header {
    let env = DotEnv::new(DotKind::Dot, 0);
    Header {
        env: "dot".into(),
        protocol: env.protocol(),
        action_space: env.action_space(),
        masker: Mog2::new(Mog2Config::default()).describe(),
        seed: 7,
        policy: "random".into(),
        target_steps,
        episodes_max: None,
        mawm_version: "test".into(),
    }
}

/// Records `dot` at random into `dir` until `stop_at` steps (or the target); returns how it ended.
fn record_dot(dir: &Path, target: u64, stop_at: Option<u64>) -> Recorded {
    let mut w = DatasetWriter::create_or_continue(dir, header(target)).unwrap();
    let mut env = DotEnv::new(DotKind::Dot, 0);
    let mut masker = Mog2::new(Mog2Config::default());
    let steps = Cell::new(0u64);
    let stop = || stop_at.is_some_and(|s| steps.get() >= s);
    let got = record(
        &mut env,
        &mut masker,
        &Actor::Random,
        &mut w,
        &stop,
        &mut |s| steps.set(s),
    )
    .unwrap();
    if got == Recorded::Complete {
        w.finish().unwrap();
    }
    got
}

/// Every row of the dataset, the files concatenated.
fn all_rows(ds: &Dataset) -> Vec<Tensor> {
    let files: Vec<_> = (0..ds.manifest().files.len())
        .map(|k| ds.read_file(k).unwrap())
        .collect();
    ["frames", "masks", "actions", "rewards", "flags"]
        .iter()
        .map(|name| {
            Tensor::cat(
                &files
                    .iter()
                    .map(|f| f.get(name).unwrap().shallow_clone())
                    .collect::<Vec<_>>(),
                0,
            )
        })
        .collect()
}

#[test]
fn a_recording_stores_what_the_trainers_replay_would() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    assert_eq!(record_dot(&dir, 300, None), Recorded::Complete);
    let ds = Dataset::open(&dir).unwrap();
    let m = ds.manifest();
    assert!(m.complete);
    // Whole 64-step episodes: the one that passes 300 steps is finished.
    assert_eq!((m.episodes, m.steps), (5, 320));
    assert_eq!(ds.rows(), 325);
    // The same episodes stepped by hand into a replay, as the trainer stores them.
    let mut replay = Replay::new(Default::default(), 5).unwrap();
    let mut env = DotEnv::new(DotKind::Dot, 0);
    let mut masker = Mog2::new(Mog2Config::default());
    for k in 0..5u64 {
        let root = crate::rng::Rng::new(7).fork(&format!("episode {k}"));
        let mut pick = root.fork("policy");
        let f = env.reset(Some(root.fork("env").next_u64())).unwrap();
        masker.reset(&f).unwrap();
        replay
            .add(&Transition {
                frame: &f,
                mask: &[0; MASK_PIXELS],
                action: &[0.0; 5],
                reward: 0.0,
                is_first: true,
                is_terminal: false,
                is_last: false,
            })
            .unwrap();
        loop {
            let a = crate::env::Action::Discrete(pick.below(5) as usize);
            let s = env.step(&a).unwrap();
            let mask = masker.mask(&s.frame).unwrap();
            replay
                .add(&Transition {
                    frame: &s.frame,
                    mask: &mask,
                    action: &a.to_vec(&env.action_space()),
                    reward: s.reward,
                    is_first: false,
                    is_terminal: s.terminated,
                    is_last: s.is_last(),
                })
                .unwrap();
            if s.is_last() {
                break;
            }
        }
    }
    let want = replay.rows(0, 325).unwrap();
    for ((name, w), got) in want.iter().zip(all_rows(&ds)) {
        assert!(w.equal(&got), "{name} differs");
    }
    let returns: f64 = m.files.iter().flat_map(|f| &f.returns).sum();
    let rewards = Vec::<f32>::try_from(&want[3].1).unwrap();
    assert!((returns - rewards.iter().map(|&r| f64::from(r)).sum::<f64>()).abs() < 1e-6);
    // And into a replay for offline training: every row.
    let r = ds.to_replay().unwrap();
    assert_eq!(r.len(), 325);
    for ((_, w), (_, g)) in want.iter().zip(r.rows(0, 325).unwrap()) {
        assert!(w.equal(&g));
    }
}

#[test]
fn an_interrupted_recording_keeps_whole_episodes_and_continues_to_the_same_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    record_dot(&whole, 600, None);
    // Stopped mid-episode: the whole episodes are written, the one under way dropped.
    let cut = tmp.path().join("cut");
    assert_eq!(record_dot(&cut, 600, Some(200)), Recorded::Stopped);
    let m = Dataset::open(&cut).unwrap().manifest().clone();
    assert!(!m.complete);
    assert_eq!((m.episodes, m.steps), (3, 192));
    // Killed: what was buffered and never written is lost, the manifest's episodes stay.
    {
        let mut w = DatasetWriter::create_or_continue(&cut, header(600)).unwrap();
        let mut env = DotEnv::new(DotKind::Dot, 0);
        let mut masker = Mog2::new(Mog2Config::default());
        // Two more whole episodes and beyond, all buffered (fewer rows than a file holds);
        // then the writer is dropped unflushed.
        let r = record(
            &mut env,
            &mut masker,
            &Actor::Random,
            &mut w,
            &|| false,
            &mut |_| {},
        );
        assert_eq!(r.unwrap(), Recorded::Complete);
        drop(w);
    }
    let m = Dataset::open(&cut).unwrap().manifest().clone();
    assert_eq!(m.steps, 192);
    assert_eq!(record_dot(&cut, 600, None), Recorded::Complete);
    let (a, b) = (Dataset::open(&whole).unwrap(), Dataset::open(&cut).unwrap());
    assert_eq!(a.manifest().steps, b.manifest().steps);
    assert_eq!(a.manifest().episodes, b.manifest().episodes);
    for (x, y) in all_rows(&a).iter().zip(all_rows(&b)) {
        assert!(x.equal(&y));
    }
    // Continuing with other settings is refused, naming them.
    let mut other = header(600);
    other.seed = 8;
    let e = DatasetWriter::create_or_continue(&cut, other)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("seed"), "{e}");
}

#[test]
fn a_dataset_of_another_version_or_partial_or_damaged_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    record_dot(&dir, 100, None);
    let manifest = std::fs::read_to_string(dir.join(MANIFEST)).unwrap();
    let e = Dataset::open(&tmp.path().join("nope"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no such directory"), "{e}");
    std::fs::write(
        dir.join(MANIFEST),
        manifest.replace("\"version\": 1", "\"version\": 2"),
    )
    .unwrap();
    let e = Dataset::open(&dir).unwrap_err().to_string();
    assert!(
        e.contains("format version 2") && e.contains("reads version 1"),
        "{e}"
    );
    std::fs::write(
        dir.join(MANIFEST),
        manifest.replace("mawm-dataset", "something-else"),
    )
    .unwrap();
    let e = Dataset::open(&dir).unwrap_err().to_string();
    assert!(e.contains("not a mawm dataset"), "{e}");
    std::fs::write(dir.join(MANIFEST), &manifest).unwrap();
    let ds = Dataset::open(&dir).unwrap();
    let file = dir.join(&ds.manifest().files[0].file);
    let bytes = std::fs::read(&file).unwrap();
    let mut flipped = bytes.clone();
    let at = flipped.len() / 2;
    flipped[at] ^= 1;
    std::fs::write(&file, &flipped).unwrap();
    let e = ds.read_file(0).unwrap_err().to_string();
    assert!(
        e.contains("000000-000001.safetensors") && e.contains("checksum"),
        "{e}"
    );
    std::fs::remove_file(&file).unwrap();
    let e = Dataset::open(&dir).unwrap_err().to_string();
    assert!(e.contains("missing") && e.contains("partial"), "{e}");
    let e = ds
        .check_fits(&ActionSpace::Discrete { n: 3 })
        .unwrap_err()
        .to_string();
    assert!(e.contains("n: 5") && e.contains("n: 3"), "{e}");
}
