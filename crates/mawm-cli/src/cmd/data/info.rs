//! `mawm data info DIR`: what a dataset holds.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use mawm_core::data::Dataset;

/// Mean, minimum and maximum (zeros for none).
struct Spread {
    mean: f64,
    min: f64,
    max: f64,
}

fn summary(v: &[f64]) -> Spread {
    if v.is_empty() {
        return Spread {
            mean: 0.0,
            min: 0.0,
            max: 0.0,
        };
    }
    Spread {
        mean: v.iter().sum::<f64>() / v.len() as f64,
        min: v.iter().copied().fold(f64::INFINITY, f64::min),
        max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    }
}

#[derive(Args, Debug)]
pub(crate) struct InfoArgs {
    /// The dataset directory.
    dir: PathBuf,
    /// Print the manifest's summary as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub(crate) fn info(a: InfoArgs) -> Result<ExitCode> {
    let ds = Dataset::open(&a.dir)?;
    let m = ds.manifest();
    let h = &m.header;
    let returns: Vec<f64> = m
        .files
        .iter()
        .flat_map(|f| f.returns.iter().copied())
        .collect();
    let lengths: Vec<f64> = m
        .files
        .iter()
        .flat_map(|f| f.lengths.iter().map(|&l| l as f64))
        .collect();
    let (ret, len) = (summary(&returns), summary(&lengths));
    let mb = ds.bytes() as f64 / 1e6;
    if a.json {
        let v = serde_json::json!({
            "dir": a.dir, "env": h.env, "policy": h.policy, "seed": h.seed,
            "complete": m.complete, "episodes": m.episodes, "steps": m.steps,
            "target_steps": h.target_steps, "episodes_max": h.episodes_max,
            "rows": ds.rows(), "files": m.files.len(), "megabytes": mb,
            "return_mean": ret.mean, "return_min": ret.min, "return_max": ret.max,
            "length_mean": len.mean, "action_space": h.action_space,
            "protocol": h.protocol, "masker": h.masker, "mawm_version": h.mawm_version,
            "format_version": m.version,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
    }
    let state = if m.complete {
        "complete".to_string()
    } else {
        format!(
            "INCOMPLETE: {} of {} steps (an interrupted recording; the same `mawm data record` command continues it)",
            m.steps, h.target_steps
        )
    };
    println!("dataset      {}", a.dir.display());
    println!("environment  {}  (actions {:?})", h.env, h.action_space);
    println!("policy       {}  (seed {})", h.policy, h.seed);
    println!("recording    {state}");
    println!(
        "episodes     {}  ({} agent steps, {} rows in {} files, {mb:.1} MB)",
        m.episodes,
        m.steps,
        ds.rows(),
        m.files.len()
    );
    if m.episodes > 0 {
        println!(
            "return       mean {:.2}, min {:.2}, max {:.2}",
            ret.mean, ret.min, ret.max
        );
        println!(
            "length       mean {:.1}, min {:.0}, max {:.0} agent steps",
            len.mean, len.min, len.max
        );
    }
    println!(
        "recorded by  mawm {} (format version {})",
        h.mawm_version, m.version
    );
    Ok(ExitCode::SUCCESS)
}
