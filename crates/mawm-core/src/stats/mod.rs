//! Aggregate scores over runs × tasks with stratified-bootstrap confidence intervals: the
//! protocol of Agarwal et al. (2021), "Deep RL at the Edge of the Statistical Precipice",
//! computed as its reference library rliable computes it (checked against rliable's own
//! numbers in `tests/study_stats.rs`).
//!
//! A study's result for one variant is a [`Scores`]: one list of final scores (one per seed)
//! for each task (environment). The aggregates ([`Aggregate`]) reduce it to one number; a
//! [`Bootstrap`] gives each its 95 % interval by resampling the seeds of every task
//! independently (stratified by task), and [`Bootstrap::improvement`] does the same for the
//! probability that one variant beats another.

pub mod scores;

use rand::{Rng as _, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{MawmError, Result};

/// Final scores per task: `tasks()[m]` holds one score per run (seed) of task `m`. Tasks may
/// have different numbers of runs (a study with a failed run); rliable's `runs × tasks` matrix
/// is the case of equal counts ([`Scores::from_runs`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Scores {
    tasks: Vec<Vec<f64>>,
}

impl Scores {
    /// Scores grouped by task. Every task needs at least one run and every score must be
    /// finite (a NaN evaluation is a broken run: leave it out and report it instead).
    pub fn new(tasks: Vec<Vec<f64>>) -> Result<Self> {
        if tasks.is_empty() {
            return Err(MawmError::Stats("no tasks to aggregate".into()));
        }
        for (m, runs) in tasks.iter().enumerate() {
            if runs.is_empty() {
                return Err(MawmError::Stats(format!("task {m} has no runs")));
            }
            if let Some(x) = runs.iter().find(|x| !x.is_finite()) {
                return Err(MawmError::Stats(format!(
                    "task {m} has a non-finite score ({x})"
                )));
            }
        }
        Ok(Self { tasks })
    }

    /// rliable's layout: `rows[n][m]` is run `n` of task `m` (all rows of one length).
    pub fn from_runs(rows: &[Vec<f64>]) -> Result<Self> {
        let m = rows.first().map_or(0, Vec::len);
        if rows.iter().any(|r| r.len() != m) {
            return Err(MawmError::Stats("rows of different lengths".into()));
        }
        Self::new(
            (0..m)
                .map(|j| rows.iter().map(|r| r[j]).collect())
                .collect(),
        )
    }

    /// The runs of each task.
    pub fn tasks(&self) -> &[Vec<f64>] {
        &self.tasks
    }

    fn all(&self) -> impl Iterator<Item = f64> + '_ {
        self.tasks.iter().flatten().copied()
    }

    fn task_means(&self) -> Vec<f64> {
        self.tasks.iter().map(|r| mean_of(r)).collect()
    }
}

fn mean_of(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Median as numpy takes it: the middle value, or the mean of the two middle ones.
fn median_of(mut x: Vec<f64>) -> f64 {
    x.sort_by(f64::total_cmp);
    let n = x.len();
    if n % 2 == 1 {
        x[n / 2]
    } else {
        0.5 * (x[n / 2 - 1] + x[n / 2])
    }
}

/// Mean over tasks of each task's mean over runs.
pub fn mean(s: &Scores) -> f64 {
    mean_of(&s.task_means())
}

/// Median over tasks of each task's mean over runs.
pub fn median(s: &Scores) -> f64 {
    median_of(s.task_means())
}

/// Median of all runs of all tasks. Not one of rliable's aggregates: for a single task its
/// median (of task means) is the mean, so one environment's row reports this one instead.
pub fn run_median(s: &Scores) -> f64 {
    median_of(s.all().collect())
}

/// Interquartile mean: the mean of all runs of all tasks after dropping the lowest and the
/// highest ⌊n/4⌋ of the n scores (scipy's `trim_mean(·, 0.25)`, as rliable uses it).
pub fn iqm(s: &Scores) -> f64 {
    let mut x: Vec<f64> = s.all().collect();
    x.sort_by(f64::total_cmp);
    let cut = x.len() / 4;
    mean_of(&x[cut..x.len() - cut])
}

/// Optimality gap: how far the scores fall short of `gamma` on average, scores above it
/// counting as `gamma` (`gamma` = 1 for human-normalised scores).
pub fn optimality_gap(s: &Scores, gamma: f64) -> f64 {
    let (sum, n) = s
        .all()
        .fold((0.0, 0usize), |(a, n), x| (a + x.min(gamma), n + 1));
    gamma - sum / n as f64
}

/// Probability that a run of `x` scores higher than a run of `y` on the same task (ties count
/// half: the Mann–Whitney U statistic over all pairs), averaged over tasks. Tasks are matched
/// by position; a task whose runs are identical in both counts 0.5.
pub fn probability_of_improvement(x: &Scores, y: &Scores) -> Result<f64> {
    if x.tasks.len() != y.tasks.len() {
        return Err(MawmError::Stats(format!(
            "probability of improvement needs the same tasks: {} vs {}",
            x.tasks.len(),
            y.tasks.len()
        )));
    }
    let per_task: Vec<f64> = x
        .tasks
        .iter()
        .zip(&y.tasks)
        .map(|(a, b)| {
            if a == b {
                return 0.5;
            }
            let u: f64 = a
                .iter()
                .map(|&xa| {
                    b.iter()
                        .map(|&yb| match xa.total_cmp(&yb) {
                            std::cmp::Ordering::Greater => 1.0,
                            std::cmp::Ordering::Equal => 0.5,
                            std::cmp::Ordering::Less => 0.0,
                        })
                        .sum::<f64>()
                })
                .sum();
            u / (a.len() * b.len()) as f64
        })
        .collect();
    Ok(mean_of(&per_task))
}

/// A statistic that reduces one variant's scores to a number.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Aggregate {
    /// The mean over runs.
    Mean,
    /// The median over runs.
    Median,
    /// [`run_median`]: the median over runs (for one task's row).
    RunMedian,
    /// The interquartile mean.
    Iqm,
    /// The optimality gap: the mean shortfall below `gamma`.
    OptimalityGap {
        /// The normalised score counted as optimal.
        gamma: f64,
    },
}

impl Aggregate {
    /// The four aggregates of Agarwal et al. (2021), the gap at `gamma`.
    pub fn all(gamma: f64) -> [Aggregate; 4] {
        [
            Aggregate::Mean,
            Aggregate::Median,
            Aggregate::Iqm,
            Aggregate::OptimalityGap { gamma },
        ]
    }

    /// The statistic of `s`.
    pub fn of(&self, s: &Scores) -> f64 {
        match *self {
            Aggregate::Mean => mean(s),
            Aggregate::Median => median(s),
            Aggregate::RunMedian => run_median(s),
            Aggregate::Iqm => iqm(s),
            Aggregate::OptimalityGap { gamma } => optimality_gap(s, gamma),
        }
    }

    /// Short name for tables and JSON keys.
    pub fn name(&self) -> &'static str {
        match self {
            Aggregate::Mean => "mean",
            Aggregate::Median => "median",
            Aggregate::RunMedian => "run_median",
            Aggregate::Iqm => "iqm",
            Aggregate::OptimalityGap { .. } => "optimality_gap",
        }
    }
}

/// A point estimate with its confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The point estimate.
    pub point: f64,
    /// The interval's lower end.
    pub lo: f64,
    /// The interval's upper end.
    pub hi: f64,
}

/// Percentile stratified bootstrap: each replicate draws, for every task separately, as many
/// runs as it has, with replacement; the interval is the (1 − c)/2 and (1 + c)/2 percentiles of
/// the replicates' statistic (linear interpolation, as numpy's `percentile`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bootstrap {
    /// Replicates (rliable's default: 50,000).
    pub reps: usize,
    /// Coverage of the interval.
    pub confidence: f64,
    /// Seed of the resampling, so a report is reproducible.
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Self {
            reps: 50_000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

impl Bootstrap {
    fn check(&self) -> Result<()> {
        if self.reps == 0 || !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(MawmError::Stats(format!(
                "bootstrap needs reps ≥ 1 and 0 < confidence < 1 (got {} and {})",
                self.reps, self.confidence
            )));
        }
        Ok(())
    }

    /// Intervals of several aggregates of `s`, from one set of replicates.
    pub fn intervals(&self, s: &Scores, aggregates: &[Aggregate]) -> Result<Vec<Interval>> {
        self.check()?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut draw = s.clone();
        let mut reps = vec![Vec::with_capacity(self.reps); aggregates.len()];
        for _ in 0..self.reps {
            resample_into(s, &mut draw, &mut rng);
            for (r, a) in reps.iter_mut().zip(aggregates) {
                r.push(a.of(&draw));
            }
        }
        Ok(aggregates
            .iter()
            .zip(reps)
            .map(|(a, r)| self.interval_from(a.of(s), r))
            .collect())
    }

    /// Probability of improvement of `x` over `y` with its interval; the runs of both are
    /// resampled independently, task by task.
    pub fn improvement(&self, x: &Scores, y: &Scores) -> Result<Interval> {
        self.check()?;
        let point = probability_of_improvement(x, y)?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let (mut dx, mut dy) = (x.clone(), y.clone());
        let mut reps = Vec::with_capacity(self.reps);
        for _ in 0..self.reps {
            resample_into(x, &mut dx, &mut rng);
            resample_into(y, &mut dy, &mut rng);
            reps.push(probability_of_improvement(&dx, &dy)?);
        }
        Ok(self.interval_from(point, reps))
    }

    /// The ratio of `x` to `y` (e.g. an error of a variant over the baseline's): per task the
    /// mean of `x`'s runs over the mean of `y`'s, then the geometric mean over tasks (one task:
    /// the ratio itself). Both are resampled independently, task by task.
    pub fn ratio(&self, x: &Scores, y: &Scores) -> Result<Interval> {
        self.check()?;
        if x.tasks.len() != y.tasks.len() {
            return Err(MawmError::Stats(format!(
                "a ratio of {} tasks to {}",
                x.tasks.len(),
                y.tasks.len()
            )));
        }
        let of = |x: &Scores, y: &Scores| -> f64 {
            let logs: f64 = x
                .tasks
                .iter()
                .zip(&y.tasks)
                .map(|(a, b)| (mean_of(a) / mean_of(b)).ln())
                .sum();
            (logs / x.tasks.len() as f64).exp()
        };
        let point = of(x, y);
        if !point.is_finite() {
            return Err(MawmError::Stats(format!(
                "the ratio is not finite ({point}): a task's mean is 0"
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let (mut dx, mut dy) = (x.clone(), y.clone());
        let mut reps = Vec::with_capacity(self.reps);
        for _ in 0..self.reps {
            resample_into(x, &mut dx, &mut rng);
            resample_into(y, &mut dy, &mut rng);
            reps.push(of(&dx, &dy));
        }
        Ok(self.interval_from(point, reps))
    }

    fn interval_from(&self, point: f64, mut reps: Vec<f64>) -> Interval {
        reps.sort_by(f64::total_cmp);
        let tail = 100.0 * (1.0 - self.confidence) / 2.0;
        Interval {
            point,
            lo: percentile(&reps, tail),
            hi: percentile(&reps, 100.0 - tail),
        }
    }
}

/// One stratified replicate of `s` written into `out` (same shape).
fn resample_into(s: &Scores, out: &mut Scores, rng: &mut ChaCha8Rng) {
    for (src, dst) in s.tasks.iter().zip(out.tasks.iter_mut()) {
        for d in dst.iter_mut() {
            *d = src[rng.random_range(0..src.len())];
        }
    }
}

/// The `q`-th percentile (0–100) of sorted values, interpolating linearly between ranks.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q / 100.0 * (sorted.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos.fract());
    match sorted.get(i + 1) {
        Some(&next) => sorted[i] + frac * (next - sorted[i]),
        None => sorted[i],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ratio_by_hand_and_its_interval() {
        let b = Bootstrap {
            reps: 2000,
            ..Bootstrap::default()
        };
        // One task: means 2 and 4 → 0.5; constant runs → a point interval.
        let x = Scores::new(vec![vec![2.0, 2.0]]).unwrap();
        let y = Scores::new(vec![vec![4.0, 4.0, 4.0]]).unwrap();
        let i = b.ratio(&x, &y).unwrap();
        assert_eq!((i.point, i.lo, i.hi), (0.5, 0.5, 0.5));
        // Two tasks: ratios 0.5 and 2 → geometric mean 1.
        let x = Scores::new(vec![vec![1.0, 3.0], vec![8.0]]).unwrap();
        let y = Scores::new(vec![vec![4.0], vec![4.0]]).unwrap();
        let i = b.ratio(&x, &y).unwrap();
        assert!((i.point - 1.0).abs() < 1e-12);
        // Task 1's x runs are 1 or 3: replicates' ratio over 1/4..3/4 → (√(1/2)..√(3/2)).
        assert!(i.lo >= 0.5f64.sqrt() - 1e-12 && i.hi <= 1.5f64.sqrt() + 1e-12 && i.lo < i.hi);
        assert!(b.ratio(&x, &Scores::new(vec![vec![1.0]]).unwrap()).is_err());
    }

    #[test]
    fn aggregates_by_hand() {
        // Two tasks, four runs: task means 2.5 and 25.
        let s = Scores::from_runs(&[
            vec![1.0, 10.0],
            vec![2.0, 20.0],
            vec![3.0, 30.0],
            vec![4.0, 40.0],
        ])
        .unwrap();
        assert_eq!(mean(&s), 13.75);
        assert_eq!(median(&s), 13.75);
        // Sorted: 1 2 3 4 10 20 30 40; drop 2 at each end → mean of 3 4 10 20.
        assert_eq!(iqm(&s), 9.25);
        assert_eq!(run_median(&s), 7.0);
        // min(x, 3): 1 2 3 3 3 3 3 3 → mean 2.625.
        assert_eq!(optimality_gap(&s, 3.0), 3.0 - 2.625);
    }

    #[test]
    fn improvement_counts_ties_half() {
        let x = Scores::new(vec![vec![1.0, 3.0]]).unwrap();
        let y = Scores::new(vec![vec![1.0, 2.0]]).unwrap();
        // Pairs: (1,1) tie, (1,2) no, (3,1) yes, (3,2) yes → (0.5 + 2) / 4.
        assert_eq!(probability_of_improvement(&x, &y).unwrap(), 0.625);
        assert_eq!(probability_of_improvement(&x, &x).unwrap(), 0.5);
        let two = Scores::new(vec![vec![1.0], vec![2.0]]).unwrap();
        assert!(probability_of_improvement(&x, &two).is_err());
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(Scores::new(vec![]).is_err());
        assert!(Scores::new(vec![vec![]]).is_err());
        assert!(Scores::new(vec![vec![1.0, f64::NAN]]).is_err());
        assert!(Scores::from_runs(&[vec![1.0, 2.0], vec![1.0]]).is_err());
        let s = Scores::new(vec![vec![1.0]]).unwrap();
        let b = Bootstrap {
            reps: 0,
            ..Bootstrap::default()
        };
        assert!(b.intervals(&s, &[Aggregate::Mean]).is_err());
    }

    #[test]
    fn interval_brackets_the_point_and_is_reproducible() {
        let s = Scores::new(vec![vec![1.0, 5.0, 2.0, 8.0, 3.0]]).unwrap();
        let b = Bootstrap {
            reps: 2_000,
            ..Bootstrap::default()
        };
        let a = b.intervals(&s, &Aggregate::all(1.0)).unwrap();
        for i in &a {
            assert!(i.lo <= i.point && i.point <= i.hi, "{i:?}");
        }
        assert_eq!(a, b.intervals(&s, &Aggregate::all(1.0)).unwrap());
        // One run per task: nothing to resample, the interval is the point.
        let one = Scores::new(vec![vec![4.0], vec![6.0]]).unwrap();
        let i = b.intervals(&one, &[Aggregate::Mean]).unwrap()[0];
        assert_eq!((i.lo, i.point, i.hi), (5.0, 5.0, 5.0));
    }

    #[test]
    fn percentile_interpolates_like_numpy() {
        let x = [1.0, 2.0, 4.0, 8.0];
        assert_eq!(percentile(&x, 0.0), 1.0);
        assert_eq!(percentile(&x, 100.0), 8.0);
        // numpy.percentile([1,2,4,8], 50) = 3.0; 2.5 → 1 + 0.075·1.
        assert_eq!(percentile(&x, 50.0), 3.0);
        assert!((percentile(&x, 2.5) - 1.075).abs() < 1e-12);
    }
}
