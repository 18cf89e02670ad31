//! `mawm envs`: the environments this build knows.

use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use serde_json::json;

use mawm_core::env::shift::Shift;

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
    let shifts: Vec<_> = Shift::ALL
        .iter()
        .map(|s| json!({"name": s.name(), "description": s.describe()}))
        .collect();
    if json_out {
        println!("{}", json!({"envs": list, "shifts": shifts}));
    } else {
        for e in list {
            let note = if e.available {
                ""
            } else {
                "  [needs the Python bridge]"
            };
            println!("{:<28} {:<10} {}{note}", e.id, e.suite, e.description);
        }
        println!("\nvisual shifts, as ID@SHIFT (e.g. dot@moving_bg; `mawm eval --shifts all`):");
        for s in Shift::ALL {
            println!("  @{:<26} {}", s.name(), s.describe());
        }
    }
    Ok(ExitCode::SUCCESS)
}
