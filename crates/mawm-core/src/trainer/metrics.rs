//! The typed records a run logs: one definition per channel, serialised by serde and described
//! by its JSON schema (schemars). The trainer fills them, every [`Recorder`] receives them (the
//! MCAP log announces each schema as its channel's schema, TensorBoard takes the numbers as
//! `channel/field` tags, `mawm inspect` reads them back). One vocabulary from config to logs: the
//! loss terms are `video, motion, reward, cont, dyn, rep`.

use schemars::JsonSchema;
use serde::Serialize;
use serde_json::Value;

use crate::agent::UpdateReport;
use crate::trainer::evaluation::EvalStats;
use crate::trainer::recorder::Recorder;

/// A record logged on one channel.
pub trait Record: Serialize + JsonSchema {
    /// The channel: the MCAP topic without its `/`, the TensorBoard tag prefix.
    const CHANNEL: &'static str;

    /// The channel's JSON schema.
    fn schema() -> Value {
        serde_json::to_value(schemars::schema_for!(Self)).unwrap_or(Value::Null)
    }
}

/// Numeric fields of a serialised record as named scalars (`None` options left out).
fn numbers(v: &Value) -> Vec<(String, f64)> {
    v.as_object()
        .map(|o| {
            o.iter()
                .filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x)))
                .collect()
        })
        .unwrap_or_default()
}

/// Logs a metric record as scalars on its channel.
pub fn log_metrics<R: Record>(rec: &mut dyn Recorder, step: u64, record: &R) {
    let v = serde_json::to_value(record).unwrap_or(Value::Null);
    let values = numbers(&v);
    let named: Vec<(&str, f64)> = values.iter().map(|(k, x)| (k.as_str(), *x)).collect();
    rec.scalars(R::CHANNEL, step, &named);
}

/// Logs an event record (structured: strings, flags and arrays kept) on its channel.
pub fn log_event<R: Record>(rec: &mut dyn Recorder, step: u64, record: &R) {
    let v = serde_json::to_value(record).unwrap_or(Value::Null);
    rec.event(R::CHANNEL, step, &v);
}

/// Announces the schema of every channel the trainer writes (before its first message).
pub fn announce(rec: &mut dyn Recorder) {
    rec.schema(WorldModelRecord::CHANNEL, &WorldModelRecord::schema());
    rec.schema(BehaviorRecord::CHANNEL, &BehaviorRecord::schema());
    rec.schema(StatsRecord::CHANNEL, &StatsRecord::schema());
    rec.schema(EpisodeRecord::CHANNEL, &EpisodeRecord::schema());
    rec.schema(EvalStats::CHANNEL, &EvalStats::schema());
    rec.schema(NonFiniteRecord::CHANNEL, &NonFiniteRecord::schema());
}

/// The world model's last update (eq. 2): total loss, each batch-averaged term, each
/// harmonizer's σ, the KL and entropies, the AMAS rate and the gradient norm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct WorldModelRecord {
    /// L_WM of eq. 2.
    pub loss: f64,
    /// Video prediction L_o (eq. 8), batch mean.
    pub video: f64,
    /// Motion prediction L_m (eq. 6), batch mean.
    pub motion: f64,
    /// Reward prediction loss, batch mean.
    pub reward: f64,
    /// Continue prediction loss, batch mean.
    pub cont: f64,
    #[serde(rename = "dyn")]
    /// Dynamics KL L_dyn (eq. 3), batch mean.
    pub dyn_: f64,
    /// Representation KL L_rep (eq. 3), batch mean.
    pub rep: f64,
    /// Harmonizer σ of the video term (eq. 2).
    pub sigma_video: f64,
    /// Harmonizer σ of the motion term.
    pub sigma_motion: f64,
    /// Harmonizer σ of the reward term.
    pub sigma_reward: f64,
    /// Harmonizer σ of the continue term.
    pub sigma_cont: f64,
    /// Harmonizer σ of the dynamics term.
    pub sigma_dyn: f64,
    /// Harmonizer σ of the representation term.
    pub sigma_rep: f64,
    /// Mean unclipped KL[q ‖ p].
    pub kl: f64,
    /// Mean entropy of the prior's latent categoricals.
    pub prior_entropy: f64,
    /// Mean entropy of the posterior's latent categoricals.
    pub post_entropy: f64,
    /// Fraction of (b, t) where AMAS let the motion term in.
    pub amas_on: f64,
    /// Before clipping.
    pub grad_norm: f64,
}

impl Record for WorldModelRecord {
    const CHANNEL: &'static str = "train/world_model";
}

impl From<&UpdateReport> for WorldModelRecord {
    fn from(u: &UpdateReport) -> Self {
        let (t, s) = (u.wm.terms, u.wm.sigma);
        Self {
            loss: u.wm.total,
            video: t.video,
            motion: t.motion,
            reward: t.reward,
            cont: t.cont,
            dyn_: t.dyn_,
            rep: t.rep,
            sigma_video: s.video,
            sigma_motion: s.motion,
            sigma_reward: s.reward,
            sigma_cont: s.cont,
            sigma_dyn: s.dyn_,
            sigma_rep: s.rep,
            kl: u.wm.kl,
            prior_entropy: u.wm.prior_entropy,
            post_entropy: u.wm.post_entropy,
            amas_on: u.wm.amas_on,
            grad_norm: u.wm_grad_norm,
        }
    }
}

/// The actor-critic's last update in imagination.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct BehaviorRecord {
    /// The actor's loss (REINFORCE or dynamics backpropagation, with the entropy bonus).
    pub actor_loss: f64,
    /// The critic's two-hot loss against the λ-returns.
    pub critic_loss: f64,
    /// Mean policy entropy over imagined states.
    pub entropy: f64,
    /// Mean λ-return and reward of the imagined trajectories.
    pub imag_return: f64,
    /// Mean imagined reward.
    pub imag_reward: f64,
    /// Mean critic value.
    pub value: f64,
    /// The return normaliser's scale S.
    pub return_scale: f64,
    /// The actor's gradient norm before clipping.
    pub actor_grad_norm: f64,
    /// The critic's gradient norm before clipping.
    pub critic_grad_norm: f64,
}

impl Record for BehaviorRecord {
    const CHANNEL: &'static str = "train/behavior";
}

impl From<&UpdateReport> for BehaviorRecord {
    fn from(u: &UpdateReport) -> Self {
        let a = u.ac;
        Self {
            actor_loss: a.actor_loss,
            critic_loss: a.critic_loss,
            entropy: a.entropy,
            imag_return: a.imag_return,
            imag_reward: a.imag_reward,
            value: a.value,
            return_scale: a.return_scale,
            actor_grad_norm: a.actor_grad_norm,
            critic_grad_norm: a.critic_grad_norm,
        }
    }
}

/// Progress, throughput and the replay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct StatsRecord {
    /// Agent steps taken.
    pub env_steps: u64,
    /// Updates applied.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Updates skipped because a loss or gradient was not finite.
    pub skipped_updates: u64,
    /// Since this run (or resumed leg) started.
    pub env_steps_per_sec: f64,
    /// Updates per second since this run (or resumed leg) started.
    pub updates_per_sec: f64,
    /// Steps held in the replay.
    pub replay_steps: u64,
    /// Bytes the replay's arrays take.
    pub replay_bytes: u64,
    /// Steps trained on per agent step so far.
    pub replay_ratio: f64,
    /// Mean return of the last 10 training episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train_return: Option<f64>,
}

impl Record for StatsRecord {
    const CHANNEL: &'static str = "train/stats";
}

/// One finished training episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct EpisodeRecord {
    #[serde(rename = "return")]
    /// The episode's return.
    pub return_: f64,
    /// Agent steps.
    pub length: u64,
    /// Its number, from 1.
    pub episode: u64,
    /// Ended by the environment (not by a time limit).
    pub terminated: bool,
}

impl Record for EpisodeRecord {
    const CHANNEL: &'static str = "episodes";
}

/// An evaluation (periodic, and the final one).
impl Record for EvalStats {
    const CHANNEL: &'static str = "eval";
}

/// A skipped non-finite update.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct NonFiniteRecord {
    /// Updates skipped so far.
    pub skipped_updates: u64,
    /// Skipped updates in a row, this one included.
    pub in_a_row: u32,
    /// The terms that were not finite.
    pub reason: String,
}

impl Record for NonFiniteRecord {
    const CHANNEL: &'static str = "nonfinite";
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trainer::recorder::MemoryRecorder;

    fn properties(schema: &Value) -> Vec<String> {
        let mut p: Vec<String> = schema["properties"]
            .as_object()
            .expect("an object schema")
            .keys()
            .cloned()
            .collect();
        p.sort();
        p
    }

    #[test]
    fn the_loss_vocabulary_is_the_same_in_every_record() {
        let wm = properties(&WorldModelRecord::schema());
        for term in ["video", "motion", "reward", "cont", "dyn", "rep"] {
            assert!(wm.contains(&term.to_string()), "{wm:?}");
            assert!(wm.contains(&format!("sigma_{term}")), "{wm:?}");
        }
        assert_eq!(properties(&EpisodeRecord::schema()).len(), 4);
        assert!(properties(&EvalStats::schema()).contains(&"returns".to_string()));
    }

    #[test]
    fn metrics_go_out_as_scalars_and_events_keep_their_structure() {
        let mut rec = MemoryRecorder::default();
        let stats = StatsRecord {
            env_steps: 5,
            updates: 2,
            episodes: 0,
            skipped_updates: 0,
            env_steps_per_sec: 1.5,
            updates_per_sec: 0.5,
            replay_steps: 6,
            replay_bytes: 100,
            replay_ratio: 0.4,
            train_return: None,
        };
        log_metrics(&mut rec, 5, &stats);
        assert_eq!(rec.series("train/stats", "updates"), [(5, 2.0)]);
        // An absent option is no scalar (and not in the record).
        assert!(rec.series("train/stats", "train_return").is_empty());
        log_event(
            &mut rec,
            7,
            &NonFiniteRecord {
                skipped_updates: 1,
                in_a_row: 1,
                reason: "video loss".into(),
            },
        );
        assert_eq!(rec.events[0].0, "nonfinite");
        assert_eq!(rec.events[0].2["reason"], "video loss");
    }
}
