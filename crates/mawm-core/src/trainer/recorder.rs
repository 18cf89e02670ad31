//! Where the training loop's metrics, images and events go. The trainer only writes through
//! [`Recorder`]; logging never decides what the trainer does. [`MemoryRecorder`] serves tests;
//! the MCAP recorder lives in the CLI crate.

use crate::error::Result;

/// An 8-bit image, row-major: `channels` = 3 (RGB) or 1 (mono).
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Channels (3: RGB, 1: grey).
    pub channels: u32,
    /// Row-major pixels, `channels` bytes each.
    pub data: Vec<u8>,
}

/// A sink for everything the trainer reports. `step` is the environment-step counter.
pub trait Recorder {
    /// Named scalars on a channel (e.g. "train/wm": every loss term and σ).
    fn scalars(&mut self, channel: &str, step: u64, values: &[(&str, f64)]);
    /// An image on a channel (e.g. "images/observation").
    fn image(&mut self, channel: &str, step: u64, image: &Image);
    /// A structured event (episode summaries, evaluation results).
    fn event(&mut self, channel: &str, step: u64, value: &serde_json::Value);
    /// The JSON schema of a channel's messages (see [`crate::trainer::metrics`]), announced before its
    /// first message; a recorder without schemas ignores it.
    fn schema(&mut self, _channel: &str, _schema: &serde_json::Value) {}
    /// Flushes buffered data (called at checkpoints and at the end).
    fn flush(&mut self) -> Result<()> {
        Ok(())
    }
}

/// Discards everything.
#[derive(Debug, Default)]
pub struct NullRecorder;

impl Recorder for NullRecorder {
    fn scalars(&mut self, _: &str, _: u64, _: &[(&str, f64)]) {}
    fn image(&mut self, _: &str, _: u64, _: &Image) {}
    fn event(&mut self, _: &str, _: u64, _: &serde_json::Value) {}
}

/// One scalar message's named values.
pub type Scalars = Vec<(String, f64)>;

/// Keeps everything in memory (for tests and notebooks).
#[derive(Debug, Default)]
pub struct MemoryRecorder {
    /// Every scalar record: channel, step and values.
    pub scalars: Vec<(String, u64, Scalars)>,
    /// Every image: channel, step and pixels.
    pub images: Vec<(String, u64, Image)>,
    /// Every event: channel, step and JSON.
    pub events: Vec<(String, u64, serde_json::Value)>,
}

impl MemoryRecorder {
    /// Every value of scalar `name` on `channel`, in order, with its step.
    pub fn series(&self, channel: &str, name: &str) -> Vec<(u64, f64)> {
        self.scalars
            .iter()
            .filter(|(c, _, _)| c == channel)
            .filter_map(|(_, s, v)| v.iter().find(|(n, _)| n == name).map(|(_, x)| (*s, *x)))
            .collect()
    }
}

impl Recorder for MemoryRecorder {
    fn scalars(&mut self, channel: &str, step: u64, values: &[(&str, f64)]) {
        self.scalars.push((
            channel.to_string(),
            step,
            values.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        ));
    }
    fn image(&mut self, channel: &str, step: u64, image: &Image) {
        self.images.push((channel.to_string(), step, image.clone()));
    }
    fn event(&mut self, channel: &str, step: u64, value: &serde_json::Value) {
        self.events.push((channel.to_string(), step, value.clone()));
    }
}

/// Sends everything to each of several recorders (e.g. an MCAP log and TensorBoard events).
pub struct Tee<'a>(pub Vec<&'a mut dyn Recorder>);

impl Recorder for Tee<'_> {
    fn scalars(&mut self, channel: &str, step: u64, values: &[(&str, f64)]) {
        for r in &mut self.0 {
            r.scalars(channel, step, values);
        }
    }
    fn image(&mut self, channel: &str, step: u64, image: &Image) {
        for r in &mut self.0 {
            r.image(channel, step, image);
        }
    }
    fn event(&mut self, channel: &str, step: u64, value: &serde_json::Value) {
        for r in &mut self.0 {
            r.event(channel, step, value);
        }
    }
    fn schema(&mut self, channel: &str, schema: &serde_json::Value) {
        for r in &mut self.0 {
            r.schema(channel, schema);
        }
    }
    /// Flushes every recorder; the first error is returned after all were flushed.
    fn flush(&mut self) -> Result<()> {
        let mut first = Ok(());
        for r in &mut self.0 {
            let e = r.flush();
            if first.is_ok() {
                first = e;
            }
        }
        first
    }
}
