//! Which frames a run logs, and when (the paper's Figure 3 rows: observation, predicted next
//! frame, GMM motion mask, predicted motion mask). A *clip* is `train.image_clip` consecutive
//! agent steps, each logging the newest stored step, so motion shows on the timeline. The first
//! clip starts at the first agent step (prefill included: observation and GMM mask only, the
//! model is untrained), the next at the first update (with predictions from then on), and then
//! whenever `train.image_every_secs` seconds or `train.image_every` updates have passed since
//! the last clip started. Logging only reads the model (no gradient, its own random stream), so
//! it never changes what the run computes.

use std::time::Instant;

use tch::{Device, Kind, Tensor};

use crate::env::FRAME_SIDE;
use crate::replay::Replay;
use crate::rng::Rng;
use crate::trainer::recorder::{Image, Recorder};
use crate::world_model::WorldModel;

/// Stored steps the world model filters before the logged one (its context).
const CONTEXT: usize = 16;

/// The clip schedule of one run (not checkpointed: a resumed run starts a clip at once).
#[derive(Debug)]
pub struct ImageSchedule {
    clip: u64,
    every_secs: f64,
    every_updates: u64,
    left: u64,
    started: Option<Instant>,
    updates_at_start: u64,
    predicted: bool,
}

impl ImageSchedule {
    /// `clip` steps per clip (0: no images), a clip at least every `every_secs` seconds (0: no
    /// time trigger) and every `every_updates` updates (0: no update trigger).
    pub fn new(clip: u64, every_secs: f64, every_updates: u64) -> Self {
        Self {
            clip,
            every_secs,
            every_updates,
            left: 0,
            started: None,
            updates_at_start: 0,
            predicted: false,
        }
    }

    /// After an agent step with `updates` updates done so far: whether that step is logged.
    pub fn on_step(&mut self, updates: u64) -> bool {
        if self.clip == 0 {
            return false;
        }
        if self.left == 0 && self.due(updates) {
            self.left = self.clip;
            self.started = Some(Instant::now());
            self.updates_at_start = updates;
            self.predicted |= updates > 0;
        }
        if self.left == 0 {
            return false;
        }
        self.left -= 1;
        true
    }

    fn due(&self, updates: u64) -> bool {
        let Some(started) = self.started else {
            return true;
        };
        (!self.predicted && updates > 0)
            || (self.every_secs > 0.0 && started.elapsed().as_secs_f64() >= self.every_secs)
            || (self.every_updates > 0 && updates - self.updates_at_start >= self.every_updates)
    }
}

fn rgb(x: &Tensor) -> Image {
    let side = FRAME_SIDE as u32;
    Image {
        width: side,
        height: side,
        channels: 3,
        data: Vec::<u8>::try_from(x.permute([1, 2, 0]).contiguous().flatten(0, -1))
            .unwrap_or_default(),
    }
}

fn mono(x: &Tensor) -> Image {
    let side = FRAME_SIDE as u32;
    Image {
        width: side,
        height: side,
        channels: 1,
        data: Vec::<u8>::try_from(x.contiguous().flatten(0, -1)).unwrap_or_default(),
    }
}

fn to_u8(x: Tensor) -> Tensor {
    (x.clamp(0.0, 1.0) * 255.0)
        .round()
        .to_kind(Kind::Uint8)
        .to_device(Device::Cpu)
}

/// Logs the newest stored step at agent step `step`: its observation and GMM mask, and, when
/// `predict`, the world model's prediction of that frame (from the prior, before seeing it)
/// and of its motion mask, after filtering the `CONTEXT` steps before it.
pub fn record_latest(
    rec: &mut dyn Recorder,
    step: u64,
    replay: &Replay,
    wm: Option<&WorldModel>,
    device: Device,
    rng: &mut Rng,
) {
    let Ok(seq) = replay.recent(CONTEXT + 1, device) else {
        return;
    };
    let t = seq.frames.size()[1] - 1;
    rec.image(
        "images/observation",
        step,
        &rgb(&seq.frames.get(0).get(t).to_device(Device::Cpu)),
    );
    rec.image(
        "images/gmm_mask",
        step,
        &mono(&to_u8(seq.masks.get(0).get(t).to_kind(Kind::Float))),
    );
    let Some(wm) = wm else {
        return;
    };
    let (video, motion) = tch::no_grad(|| {
        let obs = wm.observe(&seq.frames, &seq.actions, &seq.is_first, rng);
        let p = wm.predict(&obs);
        (p.video, p.motion_logits)
    });
    rec.image(
        "images/predicted_frame",
        step,
        &rgb(&to_u8(video.get(0).get(t))),
    );
    if let Some(m) = motion {
        rec.image(
            "images/predicted_mask",
            step,
            &mono(&to_u8(m.get(0).get(t).sigmoid())),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_start_at_the_first_step_the_first_update_and_every_n_updates() {
        let mut s = ImageSchedule::new(3, 0.0, 10);
        // Prefill: one clip of 3 steps, then nothing while no update is done.
        let logged: Vec<bool> = (0..6).map(|_| s.on_step(0)).collect();
        assert_eq!(logged, [true, true, true, false, false, false]);
        // The first update starts a clip at once.
        assert!(s.on_step(1) && s.on_step(2) && s.on_step(3));
        assert!(!s.on_step(4));
        // Every 10 updates after that clip's start (at 1 update): at 11.
        assert!(!s.on_step(10));
        assert!(s.on_step(11));
        let none = ImageSchedule::new(0, 60.0, 1).on_step(5);
        assert!(!none);
    }

    #[test]
    fn a_clip_at_least_every_so_many_seconds() {
        let mut s = ImageSchedule::new(1, 0.05, 0);
        assert!(s.on_step(0));
        assert!(!s.on_step(0));
        std::thread::sleep(std::time::Duration::from_millis(60));
        assert!(s.on_step(0));
    }
}
