//! `mawm bench checkpoint`: what a checkpoint of a large replay costs. A replay is
//! filled with `stored` synthetic steps and checkpointed (the first checkpoint writes it all),
//! then `new` more steps are added and checkpointed again (only they are written), then the
//! checkpoint is read back into an empty replay as a resume does. For each: wall time,
//! transient memory (the peak resident set during the step above the resident set before it;
//! the peak is reset through `/proc/self/clear_refs`), and bytes written.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use mawm_core::checkpoint;
use mawm_core::checkpoint::Manifest;
use mawm_core::config::ReplayConfig;
use mawm_core::env::motion::MASK_PIXELS;
use mawm_core::env::FRAME_BYTES;
use mawm_core::internals::read_segments;
use mawm_core::internals::Replay;
use mawm_core::internals::Transition;
use serde::Serialize;

/// Bytes one stored step takes (frame, packed mask, one action value, reward, flags).
const ROW_BYTES: u64 = (FRAME_BYTES + MASK_PIXELS / 8 + 4 + 4 + 1) as u64;

#[derive(Debug, Serialize)]
pub struct Phase {
    pub secs: f64,
    /// Peak resident set during the phase above the resident set before it.
    pub transient_mib: Option<f64>,
    pub written_mib: f64,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub stored: u64,
    pub new: u64,
    pub replay_mib: f64,
    pub first: Phase,
    pub incremental: Phase,
    /// Bytes the incremental checkpoint wrote per byte of new replay data.
    pub incremental_written_per_new_byte: f64,
    pub resume: Phase,
    pub resume_identical: bool,
}

fn status_kib(key: &str) -> Option<f64> {
    super::memory::proc_status_mib(key).map(|m| m * 1024.0)
}

/// The step counter written into the first frame bytes and the reward of the oldest and the
/// newest stored step, to compare a replay with its read-back.
fn probe(r: &Replay) -> Vec<(u64, f32)> {
    [r.first_stored(), r.added() - 1]
        .iter()
        .map(|&k| {
            let rows = r.rows(k, k + 1).ok();
            let f = rows
                .as_ref()
                .and_then(|t| Vec::<u8>::try_from(&t[0].1).ok());
            let rew = rows
                .as_ref()
                .and_then(|t| Vec::<f32>::try_from(&t[3].1).ok());
            (
                f.map(|f| u64::from_le_bytes(f[..8].try_into().unwrap_or([0; 8])))
                    .unwrap_or(u64::MAX),
                rew.map(|v| v[0]).unwrap_or(f32::NAN),
            )
        })
        .collect()
}

/// Runs `f`, measuring time and the transient memory it needed.
fn measure<T>(f: impl FnOnce() -> Result<T>) -> Result<(T, f64, Option<f64>)> {
    let before = status_kib("VmRSS:");
    // "5" resets the peak resident set to the current one (Linux ≥ 4.0).
    let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    let t = Instant::now();
    let out = f()?;
    let secs = t.elapsed().as_secs_f64();
    let peak = status_kib("VmHWM:");
    let transient = match (reset, before, peak) {
        (true, Some(b), Some(p)) => Some(((p - b) / 1024.0).max(0.0)),
        _ => None,
    };
    Ok((out, secs, transient))
}

fn fill(r: &mut Replay, n: u64) -> Result<()> {
    let mut frame = vec![0u8; FRAME_BYTES];
    let mut mask = vec![0u8; MASK_PIXELS];
    for _ in 0..n {
        let k = r.added();
        // Distinct frames: a counter in the first bytes over a slowly changing fill.
        frame.fill((k / 97 % 251) as u8);
        frame[..8].copy_from_slice(&k.to_le_bytes());
        mask[(k % MASK_PIXELS as u64) as usize] ^= 1;
        r.add(&Transition {
            frame: &frame,
            mask: &mask,
            action: &[(k % 7) as f32],
            reward: (k % 5) as f32,
            is_first: k.is_multiple_of(1000),
            is_terminal: false,
            is_last: false,
        })?;
    }
    Ok(())
}

/// Fills, checkpoints twice and reads back under `dir` (a temporary directory by default).
/// `stored` and `new` are at least 1 (`mawm bench`'s resolving checks them).
pub fn run(stored: u64, new: u64, dir: Option<PathBuf>) -> Result<Report> {
    let tmp = tempfile::tempdir_in(dir.unwrap_or_else(std::env::temp_dir))
        .context("creating the benchmark's directory")?;
    let root = tmp.path().join("checkpoint");
    let capacity = stored as usize;
    let mut r = Replay::new(ReplayConfig { capacity }, 1)?;
    eprintln!(
        "filling a replay of {stored} steps ({:.0} MiB)…",
        (stored * ROW_BYTES) as f64 / 1048576.0
    );
    fill(&mut r, stored)?;
    let m = || Manifest::new(serde_json::Value::Null);
    let mib = |b: u64| b as f64 / 1048576.0;
    eprintln!("first checkpoint…");
    let (c1, s1, t1) = measure(|| {
        Ok(checkpoint::commit(
            &root,
            r.added(),
            &[],
            m(),
            Some((&r, None)),
            2,
        )?)
    })?;
    fill(&mut r, new)?;
    eprintln!("incremental checkpoint of {new} new steps…");
    let (c2, s2, t2) = measure(|| {
        Ok(checkpoint::commit(
            &root,
            r.added(),
            &[],
            m(),
            Some((&r, c1.index.as_ref())),
            2,
        )?)
    })?;
    let ix = c2
        .index
        .clone()
        .context("the checkpoint has a replay index")?;
    let check = probe(&r);
    drop(r);
    eprintln!("reading it back…");
    let (back, s3, t3) = measure(|| {
        let mut b = Replay::new(ReplayConfig { capacity }, 1)?;
        read_segments(&root, &ix, &mut b)?;
        Ok(b)
    })?;
    let again = probe(&back);
    Ok(Report {
        stored,
        new,
        replay_mib: mib(stored * ROW_BYTES),
        first: Phase {
            secs: s1,
            transient_mib: t1,
            written_mib: mib(c1.bytes),
        },
        incremental: Phase {
            secs: s2,
            transient_mib: t2,
            written_mib: mib(c2.bytes),
        },
        incremental_written_per_new_byte: c2.bytes as f64 / (new * ROW_BYTES) as f64,
        resume: Phase {
            secs: s3,
            transient_mib: t3.map(|t| (t - mib(stored * ROW_BYTES)).max(0.0)),
            written_mib: 0.0,
        },
        resume_identical: back.len() as u64 == stored && again == check,
    })
}

pub fn print(r: &Report) {
    println!(
        "replay: {} steps stored ({:.0} MiB), then {} new",
        r.stored, r.replay_mib, r.new
    );
    let line = |name: &str, p: &Phase| {
        let t = p
            .transient_mib
            .map(|t| format!("{t:.0} MiB"))
            .unwrap_or_else(|| "n/a".into());
        println!(
            "{name:<24} {:>8.2} s   transient {t:>9}   written {:>9.1} MiB",
            p.secs, p.written_mib
        );
    };
    line("first checkpoint", &r.first);
    line("incremental checkpoint", &r.incremental);
    line("resume (read back)", &r.resume);
    println!(
        "incremental checkpoint wrote {:.3}× the new data; resumed replay identical: {}",
        r.incremental_written_per_new_byte, r.resume_identical
    );
}
