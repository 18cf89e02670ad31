//! `mawm envs`: the environments this build knows.

use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use serde_json::json;

use crate::registry;

#[derive(Args, Debug)]
pub(crate) struct EnvsArgs {
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// `mawm envs`: the registry's environments (nothing to resolve).
pub(crate) fn envs(a: EnvsArgs) -> Result<ExitCode> {
    let json_out = a.json;
    let list = registry::list();
    if json_out {
        println!("{}", json!({"envs": list}));
    } else {
        for e in list {
            let note = if e.available {
                ""
            } else {
                "  [needs the Python bridge]"
            };
            println!("{:<28} {:<10} {}{note}", e.id, e.suite, e.description);
        }
    }
    Ok(ExitCode::SUCCESS)
}
