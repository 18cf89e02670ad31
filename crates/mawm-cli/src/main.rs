//! `mawm`: train, evaluate and inspect MAWM agents.
//!
//! Flags are first turned into a resolved plan (merged config, device, paths), then run: each
//! subcommand is one file of `cmd/` (`cmd/train.rs`: `resolve` → `TrainPlan` → `execute`).
//! What they share lives beside `cmd/`: the environments (`registry`), the logs (`logs/`: MCAP,
//! TensorBoard, CSV) and the progress display (`progress`); benchmarks and studies are
//! `cmd/bench/` and `cmd/study/`.

mod cmd;
mod logs;
mod progress;
mod registry;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use cmd::{eval, export_policy, info, inspect, study, train};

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
    /// Train an agent. With no arguments: the synthetic `dot` environment, the `tiny` preset,
    /// 5,000 steps (minutes on two CPU cores).
    Train(train::TrainArgs),
    /// Evaluate a trained agent (or a random policy) for some episodes.
    Eval(eval::EvalArgs),
    /// Evaluate a trained world model on recorded episodes open loop: per horizon, the error
    /// on moving and static pixels, the predicted mask's F1, reward and continue errors.
    EvalWm(cmd::eval_wm::EvalWmArgs),
    /// Summarise an MCAP log: channels, message counts, time span, last value of each metric.
    Inspect(inspect::InspectArgs),
    /// Show the resolved configuration and the parameter count of every module.
    Info(info::InfoArgs),
    /// Measure what costs time: `mawm bench update` (one training update), `mawm bench logging` (the MCAP log), `mawm bench checkpoint` (a large replay's checkpoints), `mawm bench soak` (SIGKILLs and resumes).
    Bench(cmd::bench::BenchArgs),
    /// Write the acting part of a trained run (encoder, RSSM, actor; a few MB) to a directory
    /// that `mawm_core::agent::policy::Policy::load` reads without the training stack or Python.
    ExportPolicy(export_policy::ExportPolicyArgs),
    /// Verify a run directory: every checkpoint file and replay segment against its checksum,
    /// the `latest` pointer and the MCAP logs; a table, exit status 1 on damage.
    Check(cmd::check::CheckArgs),
    /// Check this installation: libtorch and CUDA, the venv and its pins, the bridge's Python
    /// packages, Atari ROMs, headless DMC rendering, OpenCV MOG2, free disk; each ✔ or ✘ with
    /// the command that fixes it. Exit status 1 if a required check fails.
    Doctor(cmd::doctor::DoctorArgs),
    /// Studies: environments × variants × seeds (`mawm study run FILE`), and their report with
    /// bootstrap confidence intervals (`mawm study report DIR`).
    Study(study::StudyArgs),
    /// List the available environments.
    Envs(cmd::envs::EnvsArgs),
    /// Recorded datasets: `mawm data record` (whole episodes of an environment with their
    /// motion masks, for offline training) and `mawm data info DIR`.
    Data(cmd::data::DataArgs),
}

/// Launchers may start us with SIGINT blocked (a Ray worker does, and a blocked mask survives
/// `exec`): a stop would then never reach the handler that writes the checkpoint.
fn unblock_stop_signals() {
    // SAFETY: plain libc calls on a local, initialised signal set; only this thread's mask
    // changes, before any other thread exists.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
    }
}

/// Output piped into a reader that stops early (`mawm data info DIR | head`) ends the process
/// quietly, as for any Unix tool, instead of a panic at the next print.
fn default_sigpipe() {
    // SAFETY: restores the default disposition of one signal before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> ExitCode {
    unblock_stop_signals();
    default_sigpipe();
    let cli = Cli::parse();
    mawm_core::runtime::tune_allocator();
    let r = match cli.command {
        Command::Train(a) => train::train(a),
        Command::Eval(a) => eval::eval(a),
        Command::EvalWm(a) => cmd::eval_wm::eval_wm(a),
        Command::Inspect(a) => inspect::inspect(a),
        Command::Info(a) => info::info(a),
        Command::Envs(a) => cmd::envs::envs(a),
        Command::Data(a) => cmd::data::main(a),
        Command::Bench(a) => cmd::bench::bench_cmd(a),
        Command::Study(a) => study::main(a),
        Command::Doctor(a) => cmd::doctor::doctor(a),
        Command::Check(a) => cmd::check::check(a),
        Command::ExportPolicy(a) => export_policy::export_policy(a),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
