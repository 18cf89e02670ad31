//! `mawm`: train, evaluate and inspect MAWM agents.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mawm_core::DeviceSpec;

#[derive(Parser, Debug)]
#[command(
    name = "mawm",
    version,
    about = "MAWM — the Motion-Aware World Model (DreamerV3 + motion prediction)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train an agent (default: a synthetic environment with a CPU-sized preset).
    Train {
        /// Device: auto (CUDA if available), cpu, cuda, cuda:N.
        #[arg(long, default_value = "auto")]
        device: String,
    },
    /// Show the build, the device that would be used and the configuration.
    Info {
        /// Device: auto (CUDA if available), cpu, cuda, cuda:N.
        #[arg(long, default_value = "auto")]
        device: String,
        /// Print exactly one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn resolve_device(s: &str) -> Result<tch::Device> {
    let spec: DeviceSpec = s.parse().context("parsing --device")?;
    spec.resolve()
        .with_context(|| format!("selecting device `{spec}`"))
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Train { device } => {
            let device = resolve_device(&device)?;
            anyhow::bail!(
                "the training loop is not built yet (device {device:?} is usable); \
                 see the open issues for behaviour learning and the CLI"
            )
        }
        Command::Info { device, json } => {
            let dev = resolve_device(&device)?;
            let info = serde_json::json!({
                "mawm_version": env!("CARGO_PKG_VERSION"),
                "device": format!("{dev:?}"),
                "cuda_available": tch::Cuda::is_available(),
                "cuda_devices": tch::Cuda::device_count(),
            });
            if json {
                println!("{info}");
            } else {
                println!("mawm {}", env!("CARGO_PKG_VERSION"));
                println!(
                    "device: {dev:?} (CUDA available: {}, devices: {})",
                    tch::Cuda::is_available(),
                    tch::Cuda::device_count()
                );
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
