//! `mawm inspect`: a log's channels and last values, or its metrics as CSV or TensorBoard.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;

use crate::mcap_log::read_log;

use crate::{csv_export, tensorboard};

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

pub(crate) fn inspect(a: InspectArgs) -> Result<ExitCode> {
    let s = read_log(&a.file, a.csv.is_some())?;
    if let Some(csv) = &a.csv {
        if csv.as_os_str() == "-" {
            csv_export::write(&s, std::io::stdout().lock())?;
            return Ok(ExitCode::SUCCESS);
        }
        let file =
            std::fs::File::create(csv).with_context(|| format!("creating {}", csv.display()))?;
        csv_export::write(&s, std::io::BufWriter::new(file))
            .with_context(|| format!("writing {}", csv.display()))?;
    }
    let converted = a
        .tensorboard
        .as_deref()
        .map(|dir| tensorboard::convert(&a.file, dir))
        .transpose()?;
    if a.json {
        println!("{}", serde_json::to_string(&s)?);
        return Ok(ExitCode::SUCCESS);
    }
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
    if let Some(csv) = &a.csv {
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
