//! Progress display: a bar on a terminal, plain periodic lines otherwise.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use mawm_core::trainer::Progress;

pub struct Reporter {
    bar: Option<ProgressBar>,
    last_line: Instant,
    last_steps: u64,
    /// Agent steps per second over the recent lines (smoothed); the ETA uses it, because the
    /// whole-run average is inflated by the fast random prefill.
    recent_rate: Option<f64>,
    /// The update count at start, until updating begins: the rate window restarts then, so the
    /// ETA does not carry the prefill's speed into the training phase.
    updates_at_start: Option<u64>,
    every: Duration,
}

impl Reporter {
    pub fn new(total: u64, start: u64, start_updates: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = ProgressBar::new(total);
            b.set_style(
                ProgressStyle::with_template("{bar:30} {pos}/{len} steps | {msg} | ETA {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b.set_position(start);
            b
        });
        Self {
            bar,
            last_line: Instant::now(),
            last_steps: start,
            recent_rate: None,
            updates_at_start: Some(start_updates),
            // MAWM_PROGRESS_SECS (e.g. 0: a line per step, for `mawm bench soak`).
            every: Duration::from_secs_f64(
                std::env::var("MAWM_PROGRESS_SECS")
                    .ok()
                    .and_then(|s| s.parse::<f64>().ok())
                    .filter(|s| s.is_finite() && *s >= 0.0)
                    .unwrap_or(15.0),
            ),
        }
    }

    fn message(p: &Progress) -> String {
        let ret = p
            .last_return
            .map(|r| format!("{r:.2}"))
            .unwrap_or_else(|| "–".into());
        format!(
            "{:.1} upd/s, {:.1} env steps/s, {} episodes, last return {ret}",
            p.updates_per_sec, p.env_steps_per_sec, p.episodes
        )
    }

    pub fn update(&mut self, p: &Progress) {
        match &self.bar {
            Some(b) => {
                b.set_position(p.env_steps);
                if p.env_steps.is_multiple_of(10) {
                    b.set_message(Self::message(p));
                }
            }
            None => {
                if self.updates_at_start.is_some_and(|u| p.updates > u) {
                    self.updates_at_start = None;
                    self.last_line = Instant::now();
                    self.last_steps = p.env_steps;
                    self.recent_rate = None;
                }
                let dt = self.last_line.elapsed();
                if dt >= self.every || p.env_steps == p.total_steps {
                    let now = p.env_steps.saturating_sub(self.last_steps) as f64 / dt.as_secs_f64();
                    let rate = match self.recent_rate {
                        Some(r) => 0.5 * r + 0.5 * now,
                        None => now,
                    };
                    self.recent_rate = Some(rate);
                    self.last_line = Instant::now();
                    self.last_steps = p.env_steps;
                    let eta = if rate > 0.0 {
                        (p.total_steps - p.env_steps) as f64 / rate
                    } else {
                        f64::NAN
                    };
                    eprintln!(
                        "step {}/{} | {} | ETA {:.0} s",
                        p.env_steps,
                        p.total_steps,
                        Self::message(p),
                        eta
                    );
                }
            }
        }
    }

    pub fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}

/// A count towards a total (recorded steps, offline updates): a bar with its rate and ETA on a
/// terminal, a line every 15 s otherwise.
pub struct Counter {
    bar: Option<ProgressBar>,
    start: Instant,
    at_start: u64,
    last_line: Instant,
    total: u64,
    unit: &'static str,
}

impl Counter {
    pub fn new(total: u64, at: u64, unit: &'static str) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = ProgressBar::new(total);
            let template = format!("{{bar:30}} {{pos}}/{{len}} {unit} | {{per_sec}} | ETA {{eta}}");
            b.set_style(
                ProgressStyle::with_template(&template)
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b.set_position(at);
            b.reset_eta();
            b
        });
        Self {
            bar,
            start: Instant::now(),
            at_start: at,
            last_line: Instant::now(),
            total,
            unit,
        }
    }

    /// Per second since the start.
    pub fn rate(&self, at: u64) -> f64 {
        at.saturating_sub(self.at_start) as f64 / self.start.elapsed().as_secs_f64().max(1e-9)
    }

    pub fn update(&mut self, at: u64) {
        match &self.bar {
            Some(b) => b.set_position(at),
            None if self.last_line.elapsed() >= Duration::from_secs(15) => {
                self.last_line = Instant::now();
                let rate = self.rate(at);
                let eta = self.total.saturating_sub(at) as f64 / rate.max(1e-9);
                eprintln!(
                    "{at}/{} {} ({rate:.1}/s, ETA {eta:.0} s)",
                    self.total, self.unit
                );
            }
            None => {}
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
