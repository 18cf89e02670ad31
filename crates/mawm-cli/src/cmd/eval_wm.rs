//! `mawm eval-wm RUN --data DIR`: a trained world model against recorded episodes, open loop
//! (`mawm_core::world_model::open_loop` defines how each frame is produced and measured):
//! a table per horizon, `--json`, and a picture per sampled window.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;
use mawm_core::data::{Dataset, Episode};
use mawm_core::internals::Rng;
use mawm_core::trainer::load_agent;
use mawm_core::trainer::recorder::{Image, Recorder};
use mawm_core::world_model::open_loop::{HorizonMetrics, OpenLoopMetrics, Predicted, Recorded};
use mawm_core::world_model::WorldModel;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::{resolve_device, write_json};
use crate::logs::mcap::McapRecorder;

#[derive(Args, Debug)]
pub(crate) struct EvalWmArgs {
    /// The run directory (online or offline) whose world model is evaluated.
    run: PathBuf,
    /// A dataset of held-out episodes (`mawm data record` with another seed).
    #[arg(long)]
    data: PathBuf,
    /// Recorded frames the model observes before imagining.
    #[arg(long, default_value_t = 5)]
    context: i64,
    /// Steps imagined open loop with the recorded actions.
    #[arg(long, default_value_t = 15)]
    horizon: i64,
    /// At most this many windows (context + horizon rows each, non-overlapping, in episode
    /// order).
    #[arg(long, default_value_t = 256)]
    windows: usize,
    /// Pictures of this many windows (truth, prediction, error, GMM mask, predicted mask at a
    /// few horizons) into RUN/eval-wm/.
    #[arg(long, default_value_t = 4)]
    pictures: usize,
    /// Seed of the imagined samples.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Device: auto, cpu, cuda, cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Print the metrics as JSON.
    #[arg(long)]
    json: bool,
}

/// What `--json` prints and RUN/eval-wm/DATASET/metrics.json holds.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct Report {
    pub(crate) run: PathBuf,
    pub(crate) data: PathBuf,
    pub(crate) env: String,
    pub(crate) context: i64,
    pub(crate) horizon: i64,
    pub(crate) windows: usize,
    pub(crate) horizons: Vec<HorizonMetrics>,
}

/// B windows of `len` rows, stacked.
struct Windows {
    frames: Tensor,
    masks: Tensor,
    actions: Tensor,
    rewards: Tensor,
    terminal: Tensor,
}

fn stack(ws: &[(&Episode, i64)], len: i64) -> Windows {
    let take = |f: &dyn Fn(&Episode) -> &Tensor| {
        Tensor::stack(
            &ws.iter()
                .map(|(e, s)| f(e).narrow(0, *s, len))
                .collect::<Vec<_>>(),
            0,
        )
    };
    Windows {
        frames: take(&|e| &e.frames),
        masks: take(&|e| &e.masks),
        actions: take(&|e| &e.actions),
        rewards: take(&|e| &e.rewards),
        terminal: take(&|e| &e.terminal),
    }
}

/// Adds a batch of windows' predictions to the metrics; returns them for pictures.
fn score(
    wm: &WorldModel,
    w: &Windows,
    (context, horizon): (i64, i64),
    m: &mut OpenLoopMetrics,
    rng: &mut Rng,
    device: Device,
) -> Vec<Predicted> {
    let preds = wm.open_loop(
        &w.frames.to_device(device),
        &w.actions.to_device(device),
        context,
        horizon,
        rng,
    );
    let cpu = |p: &Predicted| Predicted {
        frames: p.frames.to_device(Device::Cpu),
        mask_prob: p.mask_prob.as_ref().map(|t| t.to_device(Device::Cpu)),
        reward: p.reward.to_device(Device::Cpu),
        cont_logit: p.cont_logit.to_device(Device::Cpu),
    };
    let preds: Vec<Predicted> = preds.iter().map(cpu).collect();
    let ctx = |t: &Tensor| t.narrow(1, 1, context - 1).flatten(0, 1);
    m.add(
        0,
        &preds[0],
        &Recorded {
            frames: &ctx(&w.frames),
            masks: &ctx(&w.masks),
            rewards: &ctx(&w.rewards),
            terminal: &ctx(&w.terminal),
        },
    );
    for k in 1..=horizon {
        let at = |t: &Tensor| t.select(1, context - 1 + k);
        m.add(
            k as usize,
            &preds[k as usize],
            &Recorded {
                frames: &at(&w.frames),
                masks: &at(&w.masks),
                rewards: &at(&w.rewards),
                terminal: &at(&w.terminal),
            },
        );
    }
    preds
}

/// A picture of window `i` of the batch: the rows of [`PICTURE_ROWS`], a column per horizon in
/// `cols`.
fn picture(w: &Windows, preds: &[Predicted], i: i64, context: i64, cols: &[i64]) -> Image {
    let grey = |t: Tensor| t.unsqueeze(0).expand([3, 64, 64], false);
    let mut tiles: Vec<Vec<Tensor>> = PICTURE_ROWS.iter().map(|_| Vec::new()).collect();
    for &k in cols {
        let truth = w.frames.get(i).get(context - 1 + k).to_kind(Kind::Float) / 255.0;
        let p = &preds[k as usize];
        let pred = p.frames.get(i);
        let err = (&pred - &truth).abs();
        let mask = grey(w.masks.get(i).get(context - 1 + k).to_kind(Kind::Float));
        let pmask = p.mask_prob.as_ref().map_or_else(
            || Tensor::zeros([3, 64, 64], (Kind::Float, Device::Cpu)),
            |m| grey(m.get(i)),
        );
        for (row, t) in tiles.iter_mut().zip([truth, pred, err, mask, pmask]) {
            row.push(t);
        }
    }
    let rows: Vec<Tensor> = tiles.iter().map(|r| Tensor::cat(r, 2)).collect();
    // (3, 5·64, n·64), each pixel shown as 2 × 2.
    let img = Tensor::cat(&rows, 1)
        .repeat_interleave_self_int(2, 1, None)
        .repeat_interleave_self_int(2, 2, None);
    let (h, wd) = (img.size()[1], img.size()[2]);
    let bytes = (img * 255.0)
        .clamp(0.0, 255.0)
        .to_kind(Kind::Uint8)
        .permute([1, 2, 0])
        .contiguous();
    Image {
        width: wd as u32,
        height: h as u32,
        channels: 3,
        data: Vec::<u8>::try_from(bytes.flatten(0, -1)).unwrap_or_default(),
    }
}

fn print_table(r: &Report) {
    println!(
        "{} on {} ({} windows; context {}, horizon {}; k = 0: filtered)",
        r.run.display(),
        r.data.display(),
        r.windows,
        r.context,
        r.horizon
    );
    println!(
        "{:>3} {:>12} {:>11} {:>12} {:>11} {:>8} {:>10} {:>8}",
        "k", "moving MSE", "moving dB", "static MSE", "static dB", "mask F1", "reward AE", "cont"
    );
    let opt = |x: Option<f64>| x.map_or("–".to_string(), |v| format!("{v:.3}"));
    for h in &r.horizons {
        println!(
            "{:>3} {:>12.5} {:>11.2} {:>12.5} {:>11.2} {:>8} {:>10.4} {:>8.3}",
            h.horizon,
            h.moving_mse,
            h.moving_psnr,
            h.static_mse,
            h.static_psnr,
            opt(h.mask_f1),
            h.reward_mae,
            h.cont_accuracy
        );
    }
}

/// The metrics (one message per horizon, its step k) and the pictures (step i) as an MCAP log
/// beside them, replacing an earlier one, for Foxglove.
fn write_log(path: &Path, r: &Report, pictures: &[Image]) -> Result<()> {
    if path.exists() {
        std::fs::remove_file(path).with_context(|| format!("replacing {}", path.display()))?;
    }
    let meta = serde_json::json!({"run": r.run, "data": r.data, "context": r.context, "horizon": r.horizon});
    let mut log = McapRecorder::create(path, &[("eval_wm", meta)])?;
    for h in &r.horizons {
        let v = serde_json::to_value(h)?;
        let named: Vec<(&str, f64)> = v
            .as_object()
            .into_iter()
            .flatten()
            .filter_map(|(k, x)| x.as_f64().map(|x| (k.as_str(), x)))
            .collect();
        log.scalars("eval_wm/horizon", h.horizon as u64, &named);
    }
    for (i, p) in pictures.iter().enumerate() {
        log.image("eval_wm/window", i as u64, p);
    }
    log.finish()
}

fn name_of(p: &Path) -> String {
    p.file_name()
        .map_or("data".into(), |n| n.to_string_lossy().to_string())
}

/// Where the evaluation of `run` on the dataset at `data` goes: `RUN/eval-wm/DATASET/`.
pub(crate) fn out_dir_of(run: &Path, data: &Path) -> PathBuf {
    run.join("eval-wm").join(name_of(data))
}

/// The horizons of the pictures' columns, up to `horizon`.
pub(crate) fn picture_horizons(horizon: i64) -> Vec<i64> {
    [1, 5, 10, 15, 20, 30]
        .into_iter()
        .filter(|&k| k <= horizon)
        .collect()
}

/// The rows of each picture, top to bottom (each a 128-pixel band: a 64 × 64 frame at 2 × 2).
pub(crate) const PICTURE_ROWS: [&str; 5] = [
    "recorded",
    "prediction",
    "|error|",
    "GMM mask",
    "predicted mask",
];

/// What an open-loop evaluation is asked for (the flags of `mawm eval-wm`).
#[derive(Debug, Clone)]
pub(crate) struct Options {
    pub(crate) context: i64,
    pub(crate) horizon: i64,
    pub(crate) windows: usize,
    pub(crate) pictures: usize,
    pub(crate) seed: u64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            context: 5,
            horizon: 15,
            windows: 256,
            pictures: 4,
            seed: 0,
        }
    }
}

/// The world model of `run` against the dataset at `data`: the report, also written with
/// the pictures and a log to `RUN/eval-wm/DATASET/`; returns it and that directory.
pub(crate) fn evaluate(
    run: &Path,
    data: &Path,
    o: &Options,
    device: Device,
) -> Result<(Report, PathBuf)> {
    if o.context < 2 || o.horizon < 1 {
        bail!("--context must be at least 2 and --horizon at least 1");
    }
    let ds = Dataset::open(data)?;
    let space = ds.manifest().header.action_space.clone();
    let ck = run.join("checkpoint");
    let (agent, _, _) = load_agent(&ck, &space, device).with_context(|| {
        format!(
            "loading the world model of {} for the dataset {}",
            run.display(),
            data.display()
        )
    })?;
    let wm = agent.world_model();
    let len = o.context + o.horizon;
    let cols = picture_horizons(o.horizon);
    let out_dir = out_dir_of(run, data);
    let mut m = OpenLoopMetrics::new(o.horizon as usize);
    let mut rng = Rng::new(o.seed);
    let (mut done, mut pictures) = (0usize, Vec::new());
    'files: for f in 0..ds.manifest().files.len() {
        let episodes = ds.episodes_in_file(f)?;
        let mut starts: Vec<(&Episode, i64)> = Vec::new();
        for e in &episodes {
            let rows = e.frames.size()[0];
            let mut s = 0;
            while s + len <= rows && done + starts.len() < o.windows {
                starts.push((e, s));
                s += len;
            }
        }
        for batch in starts.chunks(16) {
            let w = stack(batch, len);
            let preds = score(wm, &w, (o.context, o.horizon), &mut m, &mut rng, device);
            for i in 0..batch.len() as i64 {
                if pictures.len() < o.pictures {
                    pictures.push(picture(&w, &preds, i, o.context, &cols));
                }
            }
            done += batch.len();
            if done >= o.windows {
                break 'files;
            }
        }
    }
    if done == 0 {
        bail!(
            "{}: no episode has {len} rows (--context + --horizon); record longer episodes or shorten them",
            data.display()
        );
    }
    let report = Report {
        run: run.to_path_buf(),
        data: data.to_path_buf(),
        env: ds.manifest().header.env.clone(),
        context: o.context,
        horizon: o.horizon,
        windows: done,
        horizons: m.horizons(),
    };
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    write_json(&out_dir.join("metrics.json"), &report)?;
    for (i, p) in pictures.iter().enumerate() {
        let path = out_dir.join(format!("window-{i}.png"));
        std::fs::write(&path, crate::logs::tensorboard::png(p)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    write_log(&out_dir.join("eval-wm.mcap"), &report, &pictures)?;
    Ok((report, out_dir))
}

pub(crate) fn eval_wm(a: EvalWmArgs) -> Result<ExitCode> {
    let device = resolve_device(&a.device)?;
    let o = Options {
        context: a.context,
        horizon: a.horizon,
        windows: a.windows,
        pictures: a.pictures,
        seed: a.seed,
    };
    let (report, out_dir) = evaluate(&a.run, &a.data, &o, device)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
        let cols: Vec<String> = picture_horizons(o.horizon)
            .iter()
            .map(i64::to_string)
            .collect();
        println!(
            "pictures (rows: {}; columns: horizons {}) and metrics.json in {}",
            PICTURE_ROWS.join(", "),
            cols.join(", "),
            out_dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
