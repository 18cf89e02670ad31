//! Embedding mawm-core: a corridor environment of our own, a short training run with a
//! checkpoint, then the trained policy loaded back and played without the trainer.

use mawm_core::env::FRAME_BYTES;
use mawm_core::prelude::*;

/// A 64×64 corridor: the agent (a bright column) moves left or right; reaching the right end
/// gives +1 and ends the episode.
struct Corridor {
    x: usize,
    t: usize,
}

impl Corridor {
    fn frame(&self) -> Vec<u8> {
        let mut f = vec![20u8; FRAME_BYTES];
        for y in 28..36 {
            for c in 0..3 {
                f[(y * 64 + self.x * 4) * 3 + c] = 250;
            }
        }
        f
    }
}

impl Env for Corridor {
    fn action_space(&self) -> ActionSpace {
        ActionSpace::Discrete { n: 2 }
    }
    fn reset(&mut self, _seed: Option<u64>) -> Result<Vec<u8>> {
        (self.x, self.t) = (2, 0);
        Ok(self.frame())
    }
    fn step(&mut self, a: &Action) -> Result<Step> {
        self.t += 1;
        match a {
            Action::Discrete(1) => self.x = (self.x + 1).min(15),
            _ => self.x = self.x.saturating_sub(1),
        }
        let done = self.x == 15;
        Ok(Step {
            frame: self.frame(),
            reward: done as u8 as f32,
            terminated: done,
            truncated: self.t >= 40,
        })
    }
}

fn main() -> Result<()> {
    let mut cfg = Config::preset(Preset::Tiny);
    cfg.train.steps = 200;
    cfg.train.prefill = 60;
    cfg.train.pretrain = 5;
    cfg.train.batch_size = 2;
    cfg.train.batch_length = 8;
    cfg.train.eval_episodes = 2;
    let dir = std::env::temp_dir().join(format!("embed-example-{}", std::process::id()));
    let ck = dir.join("checkpoint");
    let mut trainer = Trainer::builder(cfg, |_seed| Ok(Box::new(Corridor { x: 2, t: 0 }) as Box<dyn Env>)).build()?;
    let summary = trainer.run_with(RunOptions { checkpoint_dir: Some(&ck), ..Default::default() })?;
    let eval = summary.final_eval.ok_or_else(|| MawmError::Env("no final evaluation".into()))?;
    println!("trained {} steps, {} updates; evaluation mean {:.2}", summary.counters.env_steps, summary.counters.updates, eval.mean);

    let mut policy = Policy::load(&ck, tch::Device::Cpu)?;
    let mut env = Corridor { x: 2, t: 0 };
    let mut frame = env.reset(None)?;
    policy.reset();
    let mut total = 0.0;
    loop {
        let s = env.step(&policy.act(&frame)?)?;
        total += s.reward;
        let last = s.is_last();
        frame = s.frame;
        if last {
            break;
        }
    }
    println!("the loaded policy played one episode: return {total}");
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
