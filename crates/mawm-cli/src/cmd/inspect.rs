//! `mawm inspect`: a log's channels and last values, or its metrics as CSV or TensorBoard.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;

use crate::logs::mcap::{read_log, LogSummary};

use crate::logs::{csv, tensorboard};

#[derive(Args, Debug)]
pub(crate) struct InspectArgs {
    /// The .mcap file.
    file: PathBuf,
    /// Export every metric as CSV to this file ('-' for stdout): one row per step, one column
    /// per channel/field (e.g. train/world_model/loss), empty where a channel has no value.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Convert the log to TensorBoard event files in this directory (scalars, episode and
    /// evaluation returns, the image channels as images): `tensorboard --logdir DIR`.
    #[arg(long)]
    tensorboard: Option<PathBuf>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Where the CSV export goes.
#[derive(Debug, PartialEq)]
pub(crate) enum CsvOut {
    Stdout,
    File(PathBuf),
}

/// What `mawm inspect` reads and writes.
#[derive(Debug, PartialEq)]
pub(crate) struct InspectPlan {
    pub(crate) file: PathBuf,
    pub(crate) csv: Option<CsvOut>,
    pub(crate) tensorboard: Option<PathBuf>,
    pub(crate) json: bool,
}

/// `mawm inspect`: [`resolve`], then [`execute`].
pub(crate) fn inspect(a: InspectArgs) -> Result<ExitCode> {
    execute(resolve(&a)?)
}

/// Flags into an [`InspectPlan`]: the log must be a file, and no output may be the log itself
/// (an export over its own input would lose the run's log); touches nothing.
pub(crate) fn resolve(a: &InspectArgs) -> Result<InspectPlan> {
    if !a.file.is_file() {
        bail!(
            "{} is not a file; pass a run's log, e.g. runs/NAME/log.mcap",
            a.file.display()
        );
    }
    let same = |p: &Path| {
        let canon = |q: &Path| std::fs::canonicalize(q).ok();
        canon(p).is_some() && canon(p) == canon(&a.file)
    };
    let csv = match &a.csv {
        Some(p) if p.as_os_str() == "-" => Some(CsvOut::Stdout),
        Some(p) if same(p) => bail!("--csv {} is the log being read", p.display()),
        Some(p) if p.is_dir() => bail!("--csv {} is a directory; name a file", p.display()),
        Some(p) => Some(CsvOut::File(p.clone())),
        None => None,
    };
    if let Some(dir) = &a.tensorboard {
        if dir.exists() && !dir.is_dir() {
            bail!(
                "--tensorboard {} exists and is not a directory",
                dir.display()
            );
        }
    }
    Ok(InspectPlan {
        file: a.file.clone(),
        csv,
        tensorboard: a.tensorboard.clone(),
        json: a.json,
    })
}

/// Reads the log, writes the exports and prints the summary (CSV on stdout prints only that).
pub(crate) fn execute(plan: InspectPlan) -> Result<ExitCode> {
    let s = read_log(&plan.file, plan.csv.is_some())?;
    match &plan.csv {
        Some(CsvOut::Stdout) => {
            csv::write(&s, std::io::stdout().lock())?;
            return Ok(ExitCode::SUCCESS);
        }
        Some(CsvOut::File(csv)) => {
            let file = std::fs::File::create(csv)
                .with_context(|| format!("creating {}", csv.display()))?;
            csv::write(&s, std::io::BufWriter::new(file))
                .with_context(|| format!("writing {}", csv.display()))?;
        }
        None => {}
    }
    let converted = plan
        .tensorboard
        .as_deref()
        .map(|dir| tensorboard::convert(&plan.file, dir))
        .transpose()?;
    if plan.json {
        println!("{}", serde_json::to_string(&s)?);
        return Ok(ExitCode::SUCCESS);
    }
    print_summary(&s);
    if let Some(CsvOut::File(csv)) = &plan.csv {
        println!("metrics written to {}", csv.display());
    }
    if let Some(c) = &converted {
        println!(
            "TensorBoard events written to {} ({} metric messages, {} images): tensorboard --logdir {}",
            c.path.display(),
            c.scalar_messages,
            c.images,
            c.path.parent().map_or(String::new(), |p| p.display().to_string())
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Channels, message counts and each metric's last value.
fn print_summary(s: &LogSummary) {
    let span = match (s.start_ns, s.end_ns) {
        (Some(a), Some(b)) => format!("{:.1} s", (b - a) as f64 / 1e9),
        _ => "empty".into(),
    };
    println!(
        "{}: {} messages on {} channels, time span {span}",
        s.path,
        s.messages,
        s.channels.len()
    );
    if let Some(t) = &s.truncated {
        println!("note: the file ends early ({t}); messages up to there are shown");
    }
    for (topic, ch) in &s.channels {
        println!("  {topic} [{}]: {} messages", ch.schema, ch.messages);
        for (k, v) in &ch.last {
            if k != "step" {
                println!("      {k} = {v}");
            }
        }
    }
    if !s.metadata.is_empty() {
        println!(
            "metadata: {}",
            s.metadata.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    }
}

#[cfg(test)]
mod tests;
