//! `mawm study run|report`: environments × variants × seeds as ordinary runs, and one table.

pub mod local;
pub mod plan;
pub mod plot;
pub mod report;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use mawm_core::stats::Bootstrap;

use local::{Outcome, RunStatus, Slots, Start};
use plan::Plan;

#[derive(Args, Debug)]
pub struct StudyArgs {
    #[command(subcommand)]
    command: StudyCommand,
}

#[derive(Subcommand, Debug)]
enum StudyCommand {
    /// Run every unfinished run of a study file (finished runs are skipped, interrupted ones
    /// resumed from their checkpoints), a few at a time as local processes.
    Run(RunArgs),
    /// Aggregate a study's final evaluations: mean, median, IQM, optimality gap with 95 %
    /// stratified-bootstrap intervals, probability of improvement, learning curves.
    Report(ReportArgs),
}

#[derive(Args, Debug)]
struct RunArgs {
    /// The study file (TOML; see studies/).
    study: PathBuf,
    /// Output directory (default: studies-out/<study name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Runs at once (default: one per core).
    #[arg(long)]
    jobs: Option<usize>,
    /// libtorch threads of each run (default: the cores divided among the runs, else 1).
    #[arg(long)]
    threads_per_run: Option<usize>,
    /// Device of every run: cpu, cuda, cuda:N, auto.
    #[arg(long, default_value = "cpu")]
    device: String,
}

#[derive(Args, Debug)]
struct ReportArgs {
    /// A study's output directory (holds study.json).
    dir: PathBuf,
    /// Print exactly one JSON object on stdout instead of the tables.
    #[arg(long)]
    json: bool,
    /// Also write the per-environment table as CSV.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Bootstrap replicates.
    #[arg(long, default_value_t = 50_000)]
    reps: usize,
    /// Seed of the bootstrap resampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn main(a: StudyArgs) -> Result<ExitCode> {
    match a.command {
        StudyCommand::Run(r) => run(r),
        StudyCommand::Report(r) => report(r),
    }
}

fn run(a: RunArgs) -> Result<ExitCode> {
    // Resolve first: the study file, the output directory and the slots, before any run starts.
    let plan = Plan::load(&a.study, a.out.as_deref())?;
    let out = plan.root.clone();
    let recorded = out.join("study.json");
    if recorded.exists() {
        let before: Plan = read_plan(&out)?;
        if before != plan {
            bail!(
                "{} holds another study (its study.json differs from {}): pass another --out, \
                 or restore the study file it was started with",
                out.display(),
                a.study.display()
            );
        }
    } else {
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        write_atomic(&recorded, &serde_json::to_string_pretty(&plan)?)?;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let slots = Slots::for_machine(cores, a.jobs, a.threads_per_run);
    let starts: Vec<Start> = plan
        .runs
        .iter()
        .map(|r| local::start_of(&plan.dir_of(r)))
        .collect();
    let count = |s: Start| starts.iter().filter(|&&x| x == s).count();
    let todo = plan.runs.len() - count(Start::Finished);
    eprintln!(
        "study `{}`: {} runs ({} finished, {} to resume, {} to start) — {} at once × {} thread(s), device {}; output {}",
        plan.name,
        plan.runs.len(),
        count(Start::Finished),
        count(Start::Resume),
        count(Start::Fresh),
        slots.jobs,
        slots.threads_per_run,
        a.device,
        out.display()
    );
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    let exe = std::env::current_exe().context("locating the mawm binary")?;
    let bar = indicatif::ProgressBar::new(todo as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "[{elapsed_precise}] {bar:30} {pos}/{len} runs, ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.tick();
    let outcomes = local::run_all(
        &plan,
        &exe,
        &a.device,
        slots,
        &out.join("logs"),
        &stop,
        &mut |line, _| {
            // indicatif drops println when stderr is not a terminal (a log file, a test).
            if bar.is_hidden() {
                eprintln!("{line}");
            } else {
                bar.println(line);
            }
            bar.inc(1);
        },
    )?;
    bar.finish_and_clear();
    let status: Vec<RunStatus> = plan
        .runs
        .iter()
        .zip(&outcomes)
        .map(|(r, o)| RunStatus {
            env: r.env.clone(),
            variant: r.variant.clone(),
            seed: r.seed,
            outcome: o.clone(),
        })
        .collect();
    write_atomic(
        &out.join("status.json"),
        &serde_json::to_string_pretty(&status)?,
    )?;
    let n = |f: fn(&Outcome) -> bool| outcomes.iter().filter(|o| f(o)).count();
    let failed = n(|o| matches!(o, Outcome::Failed { .. }));
    let unfinished = n(|o| matches!(o, Outcome::Interrupted | Outcome::Pending));
    eprintln!(
        "study `{}`: {} finished now, {} finished before, {} failed, {} not finished (status: {})",
        plan.name,
        n(|o| matches!(o, Outcome::Finished { .. })),
        n(|o| matches!(o, Outcome::Skipped)),
        failed,
        unfinished,
        out.join("status.json").display()
    );
    if unfinished > 0 {
        eprintln!(
            "continue with the same command: finished runs are skipped, interrupted ones resume"
        );
        return Ok(ExitCode::from(130));
    }
    eprintln!("report: mawm study report {}", out.display());
    Ok(if failed > 0 {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn report(a: ReportArgs) -> Result<ExitCode> {
    let plan = read_plan(&a.dir)?;
    let boot = Bootstrap {
        reps: a.reps,
        confidence: 0.95,
        seed: a.seed,
    };
    let results = report::collect(&plan)?;
    let r = report::build(&plan, &results, boot)?;
    let drawn = plot::draw(&r, &a.dir.join("curves"))?;
    let mut md = report::markdown(&r);
    if drawn.png.is_some() {
        md += "\n![learning curves](curves.png)\n\n(also `curves.svg`)\n";
    }
    write_atomic(&a.dir.join("report.md"), &md)?;
    for p in drawn.svg.iter().chain(&drawn.png) {
        eprintln!("learning curves: {}", p.display());
    }
    if let Some(why) = &drawn.skipped {
        eprintln!("learning curves not drawn: {why}");
    }
    write_atomic(
        &a.dir.join("report.json"),
        &serde_json::to_string_pretty(&r)?,
    )?;
    if let Some(p) = &a.csv {
        report::write_csv(&r, p)?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{md}");
    }
    Ok(ExitCode::SUCCESS)
}

fn read_plan(dir: &Path) -> Result<Plan> {
    let p = dir.join("study.json");
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("{} is not a study directory (no study.json)", dir.display()))?;
    let mut plan: Plan =
        serde_json::from_str(&text).with_context(|| format!("reading {}", p.display()))?;
    plan.root = dir.to_path_buf();
    Ok(plan)
}

/// Writes through a temporary file and a rename, so a reader never sees half a file.
fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}
