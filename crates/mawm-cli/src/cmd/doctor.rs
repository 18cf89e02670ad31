//! `mawm doctor`: checks of this installation.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;
use serde_json::json;

pub(crate) fn doctor_cmd(dir: &Path, json: bool) -> Result<ExitCode> {
    let checks = crate::doctor::run(dir);
    let ok = checks.iter().all(|c| c.ok || !c.required);
    if json {
        println!(
            "{}",
            serde_json::to_string(&json!({ "ok": ok, "checks": checks }))?
        );
    } else {
        crate::doctor::print(&checks);
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
