//! `mawm data`: recorded datasets — `mawm data record` (episodes of any environment, with
//! their motion masks) and `mawm data info` (what one holds).

mod info;
mod record;

use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Subcommand};

#[derive(Args, Debug)]
pub(crate) struct DataArgs {
    #[command(subcommand)]
    command: DataCommand,
}

#[derive(Subcommand, Debug)]
enum DataCommand {
    /// Record whole episodes of an environment (frames, motion masks, actions, rewards,
    /// episode flags) into a dataset directory; Ctrl-C keeps the episodes finished so far and
    /// the same command continues.
    Record(record::RecordArgs),
    /// Summarise a dataset: environment, policy, seed, episodes, steps, returns, size.
    Info(info::InfoArgs),
}

pub(crate) fn main(a: DataArgs) -> Result<ExitCode> {
    match a.command {
        DataCommand::Record(a) => record::execute(record::resolve(a)?),
        DataCommand::Info(a) => info::info(a),
    }
}
