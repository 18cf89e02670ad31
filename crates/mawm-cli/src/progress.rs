//! Progress display: a bar on a terminal, plain periodic lines otherwise.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use mawm_core::trainer::Progress;

pub struct Reporter {
    bar: Option<ProgressBar>,
    last_line: Instant,
    every: Duration,
}

impl Reporter {
    pub fn new(total: u64, start: u64) -> Self {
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
            every: Duration::from_secs(15),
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
                if p.env_steps % 10 == 0 {
                    b.set_message(Self::message(p));
                }
            }
            None => {
                if self.last_line.elapsed() >= self.every || p.env_steps == p.total_steps {
                    self.last_line = Instant::now();
                    let eta = if p.env_steps_per_sec > 0.0 {
                        (p.total_steps - p.env_steps) as f64 / p.env_steps_per_sec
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
