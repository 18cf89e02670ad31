//! `eval.shifts`: after the final evaluation, the trained agent played clean and under each
//! visual shift on the same episodes (the same environment seed and acting seed), so that the
//! change a shift makes is paired episode by episode.

use anyhow::{Context, Result};
use mawm_core::agent::Agent;
use mawm_core::config::Config;
use mawm_core::internals::Rng;
use mawm_core::trainer::evaluation::{eval_seed, evaluate_agent};
use serde::{Deserialize, Serialize};

use crate::registry;

/// One evaluation of `summary.json`'s `shifts`: the clean one first, then one per shift.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct ShiftEval {
    /// The environment played (`ID` clean, `ID@SHIFT`).
    pub env: String,
    /// The shift's name; `None` for the clean evaluation.
    pub shift: Option<String>,
    pub mean: f64,
    pub returns: Vec<f64>,
}

/// The evaluations `cfg.eval.shifts` asks for (none when it names no shift).
pub(crate) fn evaluate(agent: &Agent, cfg: &Config, env_id: &str) -> Result<Vec<ShiftEval>> {
    let ids = cfg.eval.shifted_ids(env_id)?;
    if ids.is_empty() {
        return Ok(Vec::new());
    }
    let clean = cfg.eval.env_id(env_id)?;
    let seed = eval_seed(cfg.train.seed);
    let episodes = cfg.train.final_evaluation_episodes().max(1);
    let mut out = Vec::new();
    let names = cfg
        .eval
        .shifts
        .iter()
        .map(|s| Some(s.trim_start_matches('@').to_string()));
    for (id, shift) in std::iter::once((clean, None)).chain(ids.into_iter().zip(names)) {
        let mut env = registry::make(&id, seed)?;
        let st = evaluate_agent(agent, env.as_mut(), episodes, &mut Rng::new(seed))
            .with_context(|| format!("evaluating under `{id}` (eval.shifts)"))?;
        out.push(ShiftEval {
            env: id,
            shift,
            mean: st.mean,
            returns: st.returns,
        });
    }
    Ok(out)
}

/// `eval.shifts`'s lines of the run's closing report.
pub(crate) fn print(rows: &[ShiftEval]) {
    let Some(clean) = rows.first() else { return };
    println!(
        "under visual shifts (eval.shifts; the same {} episodes each):",
        clean.returns.len()
    );
    for r in rows {
        println!(
            "  {:<32} mean {:>9.2}  vs clean {:+9.2}",
            r.env,
            r.mean,
            r.mean - clean.mean
        );
    }
}
