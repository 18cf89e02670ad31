//! The embedding API of the trainer: [`Trainer::builder`] takes a configuration and
//! an environment *factory* — the trainer builds its training environment with the run's seed
//! and an evaluation copy with [`eval_seed`], so a run always ends with an evaluation — and
//! [`Trainer::run_with`] takes named [`RunOptions`] instead of positional closures.
//!
//! The crate documentation's example (a doctest at CI size) uses both.

use std::path::Path;

use tch::Device;

use crate::config::Config;
use crate::env::motion::{Mog2, MotionMasker};
use crate::env::Env;
use crate::error::Result;
use crate::trainer::evaluation::eval_seed;
use crate::trainer::recorder::{NullRecorder, Recorder};
use crate::trainer::{Progress, Summary, Trainer};

/// Builds an environment from a seed.
pub type EnvFactory = Box<dyn Fn(u64) -> Result<Box<dyn Env>>>;

/// See [`Trainer::builder`].
pub struct TrainerBuilder {
    cfg: Config,
    make_env: EnvFactory,
    masker: Option<Box<dyn MotionMasker>>,
    device: Device,
    evaluate: bool,
}

impl TrainerBuilder {
    /// The motion masker (default: the Rust MOG2 port with OpenCV's defaults).
    pub fn masker(mut self, m: Box<dyn MotionMasker>) -> Self {
        self.masker = Some(m);
        self
    }

    /// The device (default: CPU).
    pub fn device(mut self, d: Device) -> Self {
        self.device = d;
        self
    }

    /// No evaluation environment (periodic and final evaluations are skipped).
    pub fn without_evaluation(mut self) -> Self {
        self.evaluate = false;
        self
    }

    /// Validates the configuration, builds the training environment (seed `train.seed`) and
    /// its evaluation copy (seed [`eval_seed`]), and the trainer.
    pub fn build(self) -> Result<Trainer> {
        self.cfg.validate()?;
        if self.evaluate && !self.cfg.eval.env.trim().is_empty() {
            return Err(crate::error::MawmError::Config(format!(
                "eval.env `{}`: the builder evaluates on its environment factory; build the trainer with `Trainer::new` and pass the evaluation environment with `with_eval_env`",
                self.cfg.eval.env
            )));
        }
        let seed = self.cfg.train.seed;
        let env = (self.make_env)(seed)?;
        let masker = self
            .masker
            .unwrap_or_else(|| Box::new(Mog2::new(Default::default())));
        let t = Trainer::new(self.cfg, env, masker, self.device)?;
        Ok(if self.evaluate {
            t.with_eval_env((self.make_env)(eval_seed(seed))?)
        } else {
            t
        })
    }
}

/// How [`Trainer::run_with`] runs; every field is optional.
#[derive(Default)]
pub struct RunOptions<'a> {
    /// Where metrics, images and events go (default: nowhere).
    pub recorder: Option<&'a mut dyn Recorder>,
    /// The run's checkpoint directory (default: no checkpoints).
    pub checkpoint_dir: Option<&'a Path>,
    /// Asked between agent steps; `true` stops the run (it is then `interrupted`).
    pub stop: Option<&'a dyn Fn() -> bool>,
    /// Called after every agent step.
    pub on_progress: Option<&'a mut dyn FnMut(&Progress)>,
}

impl Trainer {
    /// A trainer for `cfg` on environments made by `make_env(seed)`; see [`TrainerBuilder`].
    pub fn builder(
        cfg: Config,
        make_env: impl Fn(u64) -> Result<Box<dyn Env>> + 'static,
    ) -> TrainerBuilder {
        TrainerBuilder {
            cfg,
            make_env: Box::new(make_env),
            masker: None,
            device: Device::Cpu,
            evaluate: true,
        }
    }

    /// [`Trainer::run`] with named options.
    pub fn run_with(&mut self, o: RunOptions<'_>) -> Result<Summary> {
        let mut null = NullRecorder;
        let rec: &mut dyn Recorder = match o.recorder {
            Some(r) => r,
            None => &mut null,
        };
        let never = || false;
        let stop: &dyn Fn() -> bool = o.stop.unwrap_or(&never);
        let mut ignore = |_: &Progress| {};
        let progress: &mut dyn FnMut(&Progress) = match o.on_progress {
            Some(p) => p,
            None => &mut ignore,
        };
        self.run(rec, o.checkpoint_dir, stop, progress)
    }
}
