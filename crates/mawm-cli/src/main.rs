//! `mawm`: train, evaluate and inspect MAWM agents.
//!
//! Flags are first turned into a resolved plan (merged config, device, paths), then run.

mod bench;
mod csv_export;
mod doctor;
mod layers;
mod mcap_log;
mod progress;
mod registry;
mod study;
mod tensorboard;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use mawm_core::evaluation::{
    eval_seed, evaluate_agent, evaluate_policy, evaluate_random, EvalStats,
};
use mawm_core::recorder::{Recorder, Tee};
use mawm_core::rng::Rng;
use mawm_core::space::ActionSpace;
use mawm_core::trainer::load_agent;
use mawm_core::{Agent, DeviceSpec, Preset, Trainer};
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::mcap_log::{read_log, McapRecorder};
use crate::tensorboard::TensorBoardRecorder;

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
    /// Train an agent. With no arguments: the synthetic `dot` environment, `tiny` preset, 5,000 steps (≈11 min on 2 CPU cores; 4 of 5 seeds learn).
    Train(TrainArgs),
    /// Evaluate a trained agent (or a random policy) for some episodes.
    Eval(EvalArgs),
    /// Summarise an MCAP log: channels, message counts, time span, last value of each metric.
    Inspect(InspectArgs),
    /// Show the resolved configuration and the parameter count of every module.
    Info(InfoArgs),
    /// Measure what costs time: `mawm bench update` (one training update), `mawm bench logging` (the MCAP log), `mawm bench checkpoint` (a large replay's checkpoints), `mawm bench soak` (SIGKILLs and resumes).
    Bench(BenchArgs),
    /// Write the acting part of a trained run (encoder, RSSM, actor; a few MB) to a directory
    /// that `mawm_core::policy::Policy::load` reads without the training stack or Python.
    ExportPolicy {
        /// A run directory (its newest checkpoint) or a checkpoint directory.
        run: PathBuf,
        /// The directory to write; must not exist yet.
        #[arg(long)]
        out: PathBuf,
    },
    /// Check this installation: libtorch and CUDA, the venv and its pins, the bridge's Python
    /// packages, Atari ROMs, headless DMC rendering, OpenCV MOG2, free disk; each ✔ or ✘ with
    /// the command that fixes it. Exit status 1 if a required check fails.
    Doctor {
        /// Where runs go (its free disk is checked).
        #[arg(long, default_value = "runs")]
        dir: PathBuf,
        /// Print exactly one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Studies: environments × variants × seeds (`mawm study run FILE`), and their report with
    /// bootstrap confidence intervals (`mawm study report DIR`).
    Study(study::StudyArgs),
    /// List the available environments.
    Envs {
        /// Print exactly one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args, Debug, Clone)]
struct ConfigArgs {
    /// Model/schedule preset: paper (Table 8, GPU-sized), small, tiny.
    #[arg(long)]
    preset: Option<String>,
    /// TOML file merged over the preset (only the keys it names change).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one key after the file, e.g. --set wm.loss.amas=false (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

#[derive(Args, Debug)]
struct TrainArgs {
    /// Environment id (see `mawm envs`; default dot). With --resume, the run's own.
    #[arg(long)]
    env: Option<String>,
    #[command(flatten)]
    config: ConfigArgs,
    /// Agent-step budget (overrides train.steps).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed (overrides train.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Device: auto (CUDA if available), cpu, cuda, cuda:N.
    #[arg(long, default_value = "auto")]
    device: String,
    /// Run directory (default runs/<env>-<time>); must not exist yet.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory from its last checkpoint. Only the schedule can
    /// change (--steps, or --set of train.steps, eval_every, eval_episodes,
    /// final_eval_episodes, log_every, image_clip, image_every_secs, image_every, checkpoint_every, keep_checkpoints,
    /// max_nonfinite_updates).
    #[arg(long, conflicts_with_all = ["out", "preset", "config", "seed"])]
    resume: Option<PathBuf>,
    /// Also write TensorBoard event files, live, to RUN/tensorboard/ (`tensorboard --logdir RUN`).
    #[arg(long)]
    tensorboard: bool,
}

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum BenchKind {
    /// The same seeded run with a discarding recorder (no images) and with the MCAP log.
    Logging,
    /// One training update (world model, actor-critic, both) and one acting step: times,
    /// FLOPs, GFLOP/s against this machine's matmul rate, peak RSS.
    Update,
    /// Checkpoints of a replay of `--stored` synthetic steps: the first, an incremental one
    /// after `--new` more, and the read-back of a resume (time, transient memory, bytes).
    Checkpoint,
    /// A tiny training SIGKILLed `--kills` times at random moments and resumed each time;
    /// checks checkpoints, logs, work lost and the final state against an uninterrupted run.
    Soak,
    /// Resident memory over `--updates` updates of a training with the MCAP log, against the
    /// replay's allocation (a leak shows as growth beyond it).
    Memory,
}

#[derive(Args, Debug)]
struct BenchArgs {
    #[arg(value_enum)]
    what: BenchKind,
    #[arg(long, default_value = "dot")]
    env: String,
    #[command(flatten)]
    config: ConfigArgs,
    /// Agent steps per run (`logging`, `soak`; default: 1,000).
    #[arg(long, default_value_t = 1000)]
    steps: u64,
    #[arg(long, default_value = "cpu")]
    device: String,
    /// `update`: mawm (the preset as it is) or dreamerv3 (every MAWM addition off).
    #[arg(long, value_enum, default_value = "mawm")]
    mode: bench::update::Mode,
    /// libtorch intra-op threads (default: the trainer's choice for the preset and device).
    #[arg(long)]
    threads: Option<i32>,
    /// `update`: timed rounds (each: one world-model step, one actor-critic step, one whole
    /// update, `--act-steps` acting steps); the median is reported.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// `update`: acting steps per round.
    #[arg(long, default_value_t = 50)]
    act_steps: usize,
    /// `checkpoint`: steps in the replay (its capacity) and steps added before the second
    /// checkpoint.
    #[arg(long, default_value_t = 100_000)]
    stored: u64,
    #[arg(long, default_value_t = 10_000)]
    new: u64,
    /// `checkpoint`, `soak`: where to write (default: the system's temporary directory).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// `memory`: updates to run.
    #[arg(long, default_value_t = 10_000)]
    updates: u64,
    /// `soak`: kills (each followed by a resume).
    #[arg(long, default_value_t = 20)]
    kills: usize,
    /// `soak`: seed of the run and of the kill moments.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum PolicyKind {
    Agent,
    Random,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// A run directory (uses its checkpoint and environment).
    #[arg(long)]
    run: Option<PathBuf>,
    /// A checkpoint directory.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Environment id (default: the run's).
    #[arg(long)]
    env: Option<String>,
    /// agent (the checkpoint's actor, mode actions) or random (uniform actions, same protocol).
    #[arg(long, value_enum, default_value = "agent")]
    policy: PolicyKind,
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    #[arg(long, default_value_t = 12345)]
    seed: u64,
    #[arg(long, default_value = "auto")]
    device: String,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct InspectArgs {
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

#[derive(Args, Debug)]
struct InfoArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Take the action space from this environment (default: 6 discrete actions, as Pong).
    #[arg(long)]
    env: Option<String>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// What a run directory records about itself (`run.json`).
#[derive(Debug, Serialize, Deserialize)]
struct RunInfo {
    env: String,
    preset: String,
    seed: u64,
    /// The suite protocol applied under the user's settings (`paper` on Atari or DMC).
    #[serde(default)]
    protocol: Option<mawm_core::Protocol>,
    mawm_version: String,
    created_unix: u64,
}

fn resolve_device(s: &str) -> Result<tch::Device> {
    let spec: DeviceSpec = s.parse().context("parsing --device")?;
    spec.resolve()
        .with_context(|| format!("selecting device `{spec}`"))
}

/// Preset, then file, then `--set` overrides.
fn resolve_config(
    args: &ConfigArgs,
    default: Preset,
    env: Option<&str>,
) -> Result<layers::Layered> {
    let preset = match &args.preset {
        Some(p) => p.parse::<Preset>().context("--preset")?,
        None => default,
    };
    let text = match &args.config {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("reading config file {}", path.display()))?,
        ),
        None => None,
    };
    let file = args.config.as_deref().zip(text.as_deref());
    layers::layer(preset, env, file, &args.sets)
}

fn now_unix() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

fn default_run_dir(env: &str) -> PathBuf {
    let t = now_unix();
    let safe: String = env
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    PathBuf::from("runs").join(format!("{safe}-{t}"))
}

fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)?)
        .with_context(|| format!("writing {}", path.display()))
}

fn read_run_info(dir: &Path) -> Result<RunInfo> {
    let p = dir.join("run.json");
    let text = std::fs::read_to_string(&p).with_context(|| {
        format!(
            "{} is not a mawm run directory (no run.json)",
            dir.display()
        )
    })?;
    serde_json::from_str(&text).with_context(|| format!("reading {}", p.display()))
}

fn print_eval(label: &str, e: &EvalStats) {
    println!(
        "{label}: mean {:.2}, median {:.2}, std {:.2} over {} episodes",
        e.mean, e.median, e.std, e.episodes
    );
}

fn train(a: TrainArgs) -> Result<ExitCode> {
    let device = resolve_device(&a.device)?;
    mawm_core::runtime::tune_process(device);
    // Resolve everything that can be wrong before anything is written.
    let (mut trainer, dir, env_id, log_name) = if let Some(dir) = &a.resume {
        let run = read_run_info(dir)?;
        if let Some(e) = a.env.as_deref().filter(|e| *e != run.env) {
            bail!(
                "the run in {} trains `{}`, not `{e}`: a checkpoint continues only its own environment (drop --env, or start a new run with --out)",
                dir.display(),
                run.env
            );
        }
        let env = registry::make(&run.env, run.seed)?;
        let eval = registry::make(&run.env, eval_seed(run.seed))?;
        let (sets, steps) = (a.config.sets.clone(), a.steps);
        let t = Trainer::resume_with(
            &dir.join("checkpoint"),
            env,
            registry::masker(&run.env)?,
            device,
            |saved| {
                let mut c = saved.clone();
                for s in &sets {
                    c = c.set(s)?;
                }
                if let Some(s) = steps {
                    c.train.steps = s;
                }
                Ok(c)
            },
        )
        .with_context(|| format!("resuming {}", dir.display()))?
        .with_eval_env(eval);
        let mut k = 1;
        while dir.join(format!("log-resume-{k}.mcap")).exists() {
            k += 1;
        }
        eprintln!(
            "resuming {} at step {} of {}",
            dir.display(),
            t.counters().env_steps,
            t.config().train.steps
        );
        (t, dir.clone(), run.env, format!("log-resume-{k}.mcap"))
    } else {
        let env_id = a.env.clone().unwrap_or_else(|| "dot".to_string());
        let mut layered = resolve_config(&a.config, Preset::Tiny, Some(&env_id))?;
        if let Some(s) = a.steps {
            layered.cfg.train.steps = s;
        }
        if let Some(s) = a.seed {
            layered.cfg.train.seed = s;
        }
        let (cfg, preset) = (layered.cfg.clone(), layered.preset);
        cfg.validate()?;
        eprintln!("{}", layers::protocol_line(&layered, &env_id));
        let env = registry::make(&env_id, cfg.train.seed)?;
        let eval = registry::make(&env_id, eval_seed(cfg.train.seed))?;
        let dir = a.out.clone().unwrap_or_else(|| default_run_dir(&env_id));
        if dir.exists()
            && std::fs::read_dir(&dir)
                .map(|mut d| d.next().is_some())
                .unwrap_or(true)
        {
            bail!("run directory {} already exists; continue it with `mawm train --resume {}` or choose another --out", dir.display(), dir.display());
        }
        let t =
            Trainer::new(cfg.clone(), env, registry::masker(&env_id)?, device)?.with_eval_env(eval);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        write_json(
            &dir.join("run.json"),
            &RunInfo {
                env: env_id.clone(),
                preset: preset.to_string(),
                seed: cfg.train.seed,
                protocol: layered.protocol,
                mawm_version: env!("CARGO_PKG_VERSION").into(),
                created_unix: now_unix(),
            },
        )?;
        write_json(&dir.join("config.json"), &cfg)?;
        (t, dir, env_id, "log.mcap".to_string())
    };

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    let cfg = trainer.config().clone();
    let mut rec = McapRecorder::create(
        &dir.join(&log_name),
        &[
            ("config", serde_json::to_value(&cfg)?),
            ("env_protocol", trainer.env_protocol()),
            ("motion_masker", trainer.masker_description()),
            (
                "run",
                json!({"env": env_id, "device": format!("{device:?}"), "params": trainer.agent().param_counts()}),
            ),
        ],
    )?;
    let params = trainer.agent().param_counts().total;
    eprintln!(
        "training on {env_id} for {} agent steps, {} parameters, device {device:?}; run directory {}",
        cfg.train.steps,
        params,
        dir.display()
    );
    let mut reporter = progress::Reporter::new(
        cfg.train.steps,
        trainer.counters().env_steps,
        trainer.counters().updates,
    );
    let mut tensorboard = a
        .tensorboard
        .then(|| TensorBoardRecorder::create(&dir.join("tensorboard")))
        .transpose()?;
    let ck = dir.join("checkpoint");
    let result = {
        let mut sinks: Vec<&mut dyn Recorder> = vec![&mut rec];
        if let Some(tb) = tensorboard.as_mut() {
            sinks.push(tb);
        }
        trainer.run(
            &mut Tee(sinks),
            Some(&ck),
            &|| stop.load(Ordering::SeqCst),
            &mut |p| reporter.update(p),
        )
    };
    reporter.finish();
    let log_result = rec
        .finish()
        .and(tensorboard.as_mut().map_or(Ok(()), |tb| tb.finish()));
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            log_result.ok();
            let step = trainer.counters().env_steps;
            let context = if e.is_resumable() {
                format!(
                    "training stopped at step {step}; a checkpoint was written to {} — once the cause is fixed, continue with `mawm train --resume {}`",
                    ck.display(),
                    dir.display()
                )
            } else {
                let kept = mawm_core::checkpoint::latest_step(&ck)
                    .map(|s| format!("its last checkpoint (step {s}) in {} is kept", ck.display()))
                    .unwrap_or_else(|| "it has no checkpoint yet".into());
                format!(
                    "training stopped at step {step}; {kept}. Resuming would repeat this error: fix its cause (config, learning rate, environment) first"
                )
            };
            return Err(anyhow::Error::new(e).context(context));
        }
    };
    log_result?;
    if summary.interrupted {
        eprintln!(
            "interrupted at step {} of {}: checkpoint written to {}, log closed ({}). Continue with: mawm train --resume {}",
            summary.counters.env_steps,
            cfg.train.steps,
            ck.display(),
            dir.join(&log_name).display(),
            dir.display()
        );
        return Ok(ExitCode::from(130));
    }
    // The comparison the default demo ends with: the trained agent vs a random policy.
    let mut random_env = registry::make(&env_id, eval_seed(cfg.train.seed))?;
    let random = evaluate_random(
        random_env.as_mut(),
        cfg.train.final_evaluation_episodes().max(1),
        &mut Rng::new(eval_seed(cfg.train.seed)),
    )?;
    println!(
        "finished {} agent steps, {} updates in {:.0} s (run directory {})",
        summary.counters.env_steps,
        summary.counters.updates,
        summary.wall_secs,
        dir.display()
    );
    if let Some(r) = summary.train_return {
        println!("recent training episodes: mean return {r:.2}");
    }
    if let Some(e) = &summary.final_eval {
        print_eval("agent (actor mode)", e);
    }
    print_eval("random policy     ", &random);
    if let Some(e) = &summary.final_eval {
        println!("agent − random: {:+.2}", e.mean - random.mean);
    }
    write_json(
        &dir.join("summary.json"),
        &json!({"summary": summary, "random": random}),
    )?;
    Ok(ExitCode::SUCCESS)
}

fn eval(a: EvalArgs) -> Result<ExitCode> {
    let device = resolve_device(&a.device)?;
    let run = a.run.as_ref().map(|d| read_run_info(d)).transpose()?;
    let env_id = match (&a.env, &run) {
        (Some(e), _) => e.clone(),
        (None, Some(r)) => r.env.clone(),
        (None, None) => {
            let from_ck = a
                .checkpoint
                .as_ref()
                .and_then(|c| c.parent())
                .and_then(|p| read_run_info(p).ok());
            from_ck
                .map(|r| r.env)
                .context("name the environment with --env (or pass --run DIR)")?
        }
    };
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut env = registry::make(&env_id, a.seed)?;
    let mut rng = Rng::new(a.seed);
    let stats = match a.policy {
        PolicyKind::Random => evaluate_random(env.as_mut(), a.episodes, &mut rng)?,
        PolicyKind::Agent => {
            let ck = match (&a.checkpoint, &a.run) {
                (Some(c), _) => c.clone(),
                (None, Some(_)) => a
                    .run
                    .as_ref()
                    .map(|d| d.join("checkpoint"))
                    .unwrap_or_default(),
                (None, None) => bail!("pass --run DIR or --checkpoint DIR (or --policy random)"),
            };
            let exported = mawm_core::checkpoint::read_manifest(&ck)
                .map(|m| m.extra["kind"] == "policy")
                .unwrap_or(false);
            if exported {
                // A directory from `mawm export-policy`: the acting networks only.
                let mut p = mawm_core::policy::Policy::load(&ck, device)
                    .with_context(|| format!("loading the policy {}", ck.display()))?
                    .with_seed(a.seed);
                evaluate_policy(&mut p, env.as_mut(), a.episodes, &mut rng)?
            } else {
                let space: ActionSpace = env.action_space();
                let (agent, _, _): (Agent, _, _) = load_agent(&ck, &space, device)
                    .with_context(|| format!("loading checkpoint {}", ck.display()))?;
                evaluate_agent(&agent, env.as_mut(), a.episodes, &mut rng)?
            }
        }
    };
    let hns = registry::atari_game(&env_id)
        .and_then(|g| mawm_core::scores::human_normalized(g, stats.mean));
    if a.json {
        let mut v = json!({"env": env_id, "policy": format!("{:?}", a.policy).to_lowercase(), "episodes": stats.episodes, "mean": stats.mean, "median": stats.median, "std": stats.std, "returns": stats.returns});
        if let Some(h) = hns {
            v["hns"] = json!(h);
        }
        println!("{v}");
    } else {
        print_eval(&format!("{env_id} ({:?} policy)", a.policy), &stats);
        if let Some(h) = hns {
            println!("human-normalised score: {h:.3}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn inspect(a: InspectArgs) -> Result<ExitCode> {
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

fn info(a: InfoArgs) -> Result<ExitCode> {
    let layered = resolve_config(&a.config, Preset::Paper, a.env.as_deref())?;
    let (cfg, preset) = (layered.cfg.clone(), layered.preset);
    let protocol = a.env.as_deref().map(|e| layers::protocol_line(&layered, e));
    let space = match &a.env {
        Some(id) => registry::make(id, 0)?.action_space(),
        None => ActionSpace::Discrete { n: 6 },
    };
    let agent = Agent::new(&cfg, &space, tch::Device::Cpu, cfg.train.seed)?;
    let c = agent.param_counts();
    let w = c.world_model;
    let params = json!({
        "encoder": w.encoder, "rssm": w.rssm, "video_predictor": w.video_predictor, "motion_predictor": w.motion_predictor,
        "reward_head": w.reward_head, "continue_head": w.continue_head, "harmonizers": w.harmonizers,
        "world_model": w.total, "actor": c.actor, "critic": c.critic, "slow_critic": c.slow_critic, "total": c.total,
    });
    if a.json {
        println!(
            "{}",
            json!({"preset": preset.to_string(), "action_space": space, "params": params, "config": cfg,
                   "protocol": layered.protocol, "protocol_note": protocol,
                   "device": format!("{:?}", DeviceSpec::Auto.resolve()?)})
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "mawm {} — preset {preset}, action space {space:?}",
        env!("CARGO_PKG_VERSION")
    );
    if let Some(p) = &protocol {
        println!("{p}");
    }
    println!(
        "{}",
        toml::to_string_pretty(&cfg)
            .unwrap_or_else(|_| serde_json::to_string_pretty(&cfg).unwrap_or_default())
    );
    println!("parameters:");
    for (k, v) in [
        ("encoder", w.encoder),
        ("rssm", w.rssm),
        ("video predictor", w.video_predictor),
        ("motion predictor", w.motion_predictor),
        ("reward head", w.reward_head),
        ("continue head", w.continue_head),
        ("harmonizers", w.harmonizers),
        ("world model", w.total),
        ("actor", c.actor),
        ("critic", c.critic),
        ("total (trained)", c.total),
        ("slow critic (EMA copy)", c.slow_critic),
    ] {
        println!("  {k:<24} {v:>12}");
    }
    println!(
        "device: {:?} (CUDA available: {})",
        DeviceSpec::Auto.resolve()?,
        tch::Cuda::is_available()
    );
    Ok(ExitCode::SUCCESS)
}

fn envs(json_out: bool) -> Result<ExitCode> {
    let list = registry::list();
    if json_out {
        println!("{}", json!({"envs": list}));
    } else {
        for e in list {
            println!(
                "{:<28} {:<10} {}{}",
                e.id,
                e.suite,
                e.description,
                if e.available {
                    ""
                } else {
                    "  [needs the Python bridge]"
                }
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn bench_cmd(a: BenchArgs) -> Result<ExitCode> {
    let device = resolve_device(&a.device)?;
    mawm_core::runtime::tune_process(device);
    let layered = resolve_config(&a.config, Preset::Tiny, None)?;
    let (mut cfg, preset) = (layered.cfg, layered.preset);
    cfg.train.steps = a.steps;
    cfg.train.eval_every = 0;
    cfg.validate()?;
    if let Some(n) = a.threads {
        if n < 1 {
            bail!("--threads must be at least 1");
        }
        tch::set_num_threads(n);
    }
    match a.what {
        BenchKind::Logging => bench::logging(cfg, &a.env, device, a.json)?,
        BenchKind::Memory => {
            let report = bench::memory::run(cfg, &a.env, device, a.updates)?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                bench::memory::print(&report);
            }
        }
        BenchKind::Soak => {
            let report = bench::soak::run(&bench::soak::Plan {
                kills: a.kills,
                steps: a.steps,
                seed: a.seed,
                dir: a.dir.clone(),
            })?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                bench::soak::print(&report);
            }
            if !report.passed {
                return Ok(ExitCode::from(1));
            }
        }
        BenchKind::Checkpoint => {
            let report = bench::checkpoint::run(a.stored, a.new, a.dir.clone())?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                bench::checkpoint::print(&report);
            }
        }
        BenchKind::Update => {
            let report = bench::update::run(&bench::update::Plan {
                preset: preset.to_string(),
                cfg,
                mode: a.mode,
                device,
                rounds: a.rounds,
                act_steps: a.act_steps,
            })?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                bench::update::print(&report);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn export_policy(run: &Path, out: &Path) -> Result<ExitCode> {
    if out.exists() {
        bail!("{} already exists; choose another --out", out.display());
    }
    let from = if run.join("checkpoint").is_dir() {
        run.join("checkpoint")
    } else {
        run.to_path_buf()
    };
    let n = mawm_core::policy::export(&from, out)
        .with_context(|| format!("exporting the policy of {}", run.display()))?;
    let bytes: u64 = std::fs::read_dir(out)?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
    println!(
        "wrote {n} tensors ({:.1} MiB) to {}; load it with mawm_core::policy::Policy::load",
        bytes as f64 / 1048576.0,
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn doctor_cmd(dir: &Path, json: bool) -> Result<ExitCode> {
    let checks = doctor::run(dir);
    let ok = checks.iter().all(|c| c.ok || !c.required);
    if json {
        println!(
            "{}",
            serde_json::to_string(&json!({ "ok": ok, "checks": checks }))?
        );
    } else {
        doctor::print(&checks);
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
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

fn main() -> ExitCode {
    unblock_stop_signals();
    let cli = Cli::parse();
    mawm_core::runtime::tune_allocator();
    let r = match cli.command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Inspect(a) => inspect(a),
        Command::Info(a) => info(a),
        Command::Envs { json } => envs(json),
        Command::Bench(a) => bench_cmd(a),
        Command::Study(a) => study::main(a),
        Command::Doctor { dir, json } => doctor_cmd(&dir, json),
        Command::ExportPolicy { run, out } => export_policy(&run, &out),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
