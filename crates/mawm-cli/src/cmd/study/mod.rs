//! `mawm study run|report`: environments × variants × seeds as ordinary runs, and one table.

pub mod local;
pub mod plan;
pub mod plot;
pub mod ray;
pub mod report;
pub mod windows;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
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
    /// Where the runs go: local processes, or Ray tasks (needs `make setup-ray`).
    #[arg(long, value_enum, default_value_t = Executor::Local)]
    executor: Executor,
    /// Ray: an existing cluster (`auto`, `HOST:PORT`, `ray://HOST:PORT`); default: a local
    /// one on loopback, started for the study and stopped after it.
    #[arg(long)]
    ray_address: Option<String>,
    /// Ray: GPUs of each run's task (default: 1 with a CUDA --device, else 0).
    #[arg(long)]
    gpus_per_run: Option<f64>,
    /// Run only these environments of the study (repeat or comma-separate); the others are
    /// left as they are, and the report covers whatever has finished.
    #[arg(long = "env", value_delimiter = ',')]
    envs: Vec<String>,
    /// Run only these variants (repeat or comma-separate), e.g. the headline pair first.
    #[arg(long = "variant", value_delimiter = ',')]
    variants: Vec<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Executor {
    Local,
    Ray,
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
    let selected = select(&plan, &a.envs, &a.variants)?;
    plan.check_datasets(&selected)?;
    let python = executor_python(&a)?;
    record_plan(&plan, &a.study)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let slots = Slots::for_machine(cores, a.jobs, a.threads_per_run);
    let start = local::initial(&plan, &selected);
    let left_out = announce(&plan, &start, &a, slots);
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    let exe = std::env::current_exe().context("locating the mawm binary")?;
    let bar = progress_bar(start.queue.len());
    bar.tick();
    let mut on_line = |line: &str, _| {
        // indicatif drops println when stderr is not a terminal (a log file, a test).
        if bar.is_hidden() {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
        bar.inc(1);
    };
    let logs = plan.root.join("logs");
    let outcomes = match &python {
        None => local::run_all(
            &plan,
            &exe,
            &a.device,
            start,
            slots,
            &logs,
            &stop,
            &mut on_line,
        )?,
        Some(py) => {
            let opts = ray_options(&a, slots, cores);
            ray::run_all(
                &plan,
                &exe,
                py,
                &a.device,
                start,
                &opts,
                &logs,
                &stop,
                &mut on_line,
            )?
        }
    };
    bar.finish_and_clear();
    conclude(&plan, &outcomes, left_out)
}

/// The venv's Python for `--executor ray` (checked to import Ray), none for the local executor.
fn executor_python(a: &RunArgs) -> Result<Option<PathBuf>> {
    if a.ray_address.is_some() && a.executor != Executor::Ray {
        bail!("--ray-address needs --executor ray");
    }
    if a.executor == Executor::Local {
        return Ok(None);
    }
    let py = ray::venv_python()?;
    let version = ray::check(&py)?;
    eprintln!(
        "executor: Ray {version} ({})",
        a.ray_address
            .as_deref()
            .unwrap_or("a local cluster on loopback")
    );
    Ok(Some(py))
}

/// What each Ray task asks for: the slot's threads and, on CUDA, one GPU unless told otherwise.
fn ray_options(a: &RunArgs, slots: Slots, cores: usize) -> ray::RayOptions {
    let cuda = a.device.starts_with("cuda");
    ray::RayOptions {
        address: a.ray_address.clone(),
        cpus_per_run: slots.threads_per_run,
        gpus_per_run: a.gpus_per_run.unwrap_or(if cuda { 1.0 } else { 0.0 }),
        local_cpus: cores,
        local_gpus: if cuda {
            tch::Cuda::device_count().max(0) as usize
        } else {
            0
        },
    }
}

/// One tick per finished run.
fn progress_bar(runs: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(runs as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "[{elapsed_precise}] {bar:30} {pos}/{len} runs, ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// Writes `study.json` into a new output directory, or checks that an existing one holds this
/// study (so that a rerun continues it and never mixes two studies).
fn record_plan(plan: &Plan, study_file: &Path) -> Result<()> {
    let out = &plan.root;
    let recorded = out.join("study.json");
    if recorded.exists() {
        let before: Plan = read_plan(out)?;
        if before != *plan {
            bail!(
                "{} holds another study (its study.json differs from {}): pass another --out, \
                 or restore the study file it was started with",
                out.display(),
                study_file.display()
            );
        }
        return Ok(());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(&recorded, &serde_json::to_string_pretty(plan)?)
}

/// The line a study starts with: how many runs are finished, to resume and to start, and how
/// they run. Returns the number of runs the selection leaves out.
fn announce(plan: &Plan, start: &local::Initial, a: &RunArgs, slots: Slots) -> usize {
    let todo = start.queue.len();
    let resume = start
        .queue
        .iter()
        .filter(|&&i| local::start_of(&plan.dir_of(&plan.runs[i])) == Start::Resume)
        .count();
    let finished = start
        .outcomes
        .iter()
        .filter(|o| **o == Outcome::Skipped)
        .count();
    let left_out = plan.runs.len() - finished - todo;
    eprintln!(
        "study `{}`: {} runs{} ({} finished, {} to resume, {} to start) — {}, device {}; output {}",
        plan.name,
        finished + todo,
        if left_out > 0 {
            format!(" selected of {}", plan.runs.len())
        } else {
            String::new()
        },
        finished,
        resume,
        todo - resume,
        match a.executor {
            Executor::Local => format!(
                "{} at once × {} thread(s)",
                slots.jobs, slots.threads_per_run
            ),
            Executor::Ray => format!("Ray tasks of {} CPU(s) each", slots.threads_per_run),
        },
        a.device,
        plan.root.display()
    );
    left_out
}

/// Writes `status.json`, prints the tally, and the exit status: 130 while runs are left to
/// finish, failure if any failed.
fn conclude(plan: &Plan, outcomes: &[Outcome], left_out: usize) -> Result<ExitCode> {
    let out = &plan.root;
    let status: Vec<RunStatus> = plan
        .runs
        .iter()
        .zip(outcomes)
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
        "study `{}`: {} finished now, {} finished before, {} failed, {} not finished{} (status: {})",
        plan.name,
        n(|o| matches!(o, Outcome::Finished { .. })),
        n(|o| matches!(o, Outcome::Skipped)),
        failed,
        unfinished,
        if left_out > 0 {
            format!(", {left_out} not selected")
        } else {
            String::new()
        },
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

/// Which runs of `plan` to run: those of the named environments and variants (all when none
/// is named). A name the study does not have is an error, not an empty selection.
fn select(plan: &Plan, envs: &[String], variants: &[String]) -> Result<Vec<bool>> {
    for e in envs {
        if !plan.envs.contains(e) {
            bail!(
                "--env {e}: the study's environments are {}",
                plan.envs.join(", ")
            );
        }
    }
    for v in variants {
        if plan.variant(v).is_none() {
            let names: Vec<&str> = plan.variants.iter().map(|v| v.name.as_str()).collect();
            bail!(
                "--variant {v}: the study's variants are {}",
                names.join(", ")
            );
        }
    }
    Ok(plan
        .runs
        .iter()
        .map(|r| {
            (envs.is_empty() || envs.contains(&r.env))
                && (variants.is_empty() || variants.contains(&r.variant))
        })
        .collect())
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
    let seeds = plot::draw_seeds(&r, &a.dir.join("seeds"))?;
    let mut md = report::markdown(&r);
    match (drawn.png.is_some(), seeds.png.is_some()) {
        (true, true) => {
            md += "\n| learning curves | final score per seed |\n|---|---|\n\
                   | ![learning curves](curves.png) | ![final score per seed](seeds.png) |\n\n\
                   (also `curves.svg`, `seeds.svg`)\n"
        }
        (true, false) => md += "\n![learning curves](curves.png)\n\n(also `curves.svg`)\n",
        (false, true) => md += "\n![final score per seed](seeds.png)\n\n(also `seeds.svg`)\n",
        (false, false) => {}
    }
    let wm = plot::draw_wm(&r, &a.dir.join("world-model"))?;
    if wm.png.is_some() {
        md += "\n![moving-pixel error against the open-loop horizon](world-model.png)\n\n\
               (also `world-model.svg`)\n";
    }
    let windows = windows::draw(&plan, &a.dir)?;
    md += &windows::markdown(&windows, &a.dir);
    write_atomic(&a.dir.join("report.md"), &md)?;
    let mut pictures = vec![
        ("learning curves".to_string(), &drawn),
        ("final score per seed".to_string(), &seeds),
        ("world-model error per horizon".to_string(), &wm),
    ];
    pictures.extend(windows.iter().map(|(what, w)| (what.clone(), w)));
    for (what, w) in pictures {
        for p in w.svg.iter().chain(&w.png) {
            eprintln!("{what}: {}", p.display());
        }
        if let Some(why) = &w.skipped {
            eprintln!("{what} not drawn: {why}");
        }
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
