//! What one world-model loss and two whole updates compute from a fixed seed (one thread):
//! the loss report, the gradient norm of every world-model parameter, both update reports and
//! the sum of squares of every parameter afterwards. `tests/equivalence.rs` compares the current
//! code with fixtures this function wrote at earlier commits; `examples/update_fixture.rs`
//! prints it. It uses only API that existed before the speed work (Agent::new, Agent::update,
//! WorldModel::loss, Tensor::run_backward), so the same file runs against the older commit.

use mawm_core::agent::Agent;
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::env::space::ActionSpace;
use mawm_core::internals::Rng;
use mawm_core::world_model::Batch;
use tch::{Device, Kind, Tensor};

/// A batch drawn from the crate's own explicit RNG, so it is the same on every version.
fn batch(b: i64, t: i64, a: i64, rng: &mut Rng) -> Batch {
    let u = |dims: &[i64], rng: &mut Rng| rng.uniform(dims, Device::Cpu);
    let is_first = Tensor::zeros([b, t], (Kind::Float, Device::Cpu));
    let _ = is_first.narrow(1, 0, 1).fill_(1.0);
    let _ = is_first.get(1).narrow(0, t / 2, 1).fill_(1.0);
    let is_terminal = Tensor::zeros([b, t], (Kind::Float, Device::Cpu));
    let _ = is_terminal.get(1).narrow(0, t / 2 - 1, 1).fill_(1.0);
    Batch {
        frames: (u(&[b, t, 3, 64, 64], rng) * 255.0).to_kind(Kind::Uint8),
        masks: u(&[b, t, 64, 64], rng).gt(0.98).to_kind(Kind::Uint8),
        actions: (u(&[b, t], rng) * a as f64)
            .to_kind(Kind::Int64)
            .clamp_max(a - 1)
            .one_hot(a)
            .to_kind(Kind::Float),
        rewards: (u(&[b, t], rng) - 0.5) * 4.0,
        is_first,
        is_terminal,
    }
}

/// The reference record for `preset` (see the module doc).
pub fn compute(preset: Preset) -> serde_json::Value {
    mawm_core::runtime::set_threads(1);
    let mut cfg = Config::preset(preset);
    // The fixtures predate the `tiny` recipe's zero-initialised CBAM spatial gates; they check
    // the code path of an update, so both sides start from spec §3.7's initialisation.
    cfg.wm.encoder.cbam_spatial_init = mawm_core::config::GateInit::TruncNormal;
    // Nor the `tiny` recipe's actor entropy bonus of 1e-2: Table 8's 3e-4, as when they were
    // written.
    cfg.behavior.entropy = 3e-4;
    let a = 5;
    let mut agent = Agent::new(
        &cfg,
        &ActionSpace::Discrete { n: a as usize },
        Device::Cpu,
        0,
    )
    .expect("agent");
    let data = batch(
        cfg.train.batch_size,
        cfg.train.batch_length,
        a,
        &mut Rng::new(1),
    );

    // The loss and its gradient for every world-model parameter, before any update.
    let (total, report, _) = agent
        .world_model()
        .loss(&data, &mut Rng::new(2))
        .expect("loss");
    let mut vars: Vec<(String, Tensor)> = agent
        .var_store()
        .variables()
        .into_iter()
        .filter(|(n, _)| n.starts_with("wm."))
        .collect();
    vars.sort_by(|x, y| x.0.cmp(&y.0));
    let params: Vec<&Tensor> = vars.iter().map(|(_, t)| t).collect();
    let grads = Tensor::run_backward(&[&total], &params, false, false);
    let grad_norms: serde_json::Map<String, serde_json::Value> = vars
        .iter()
        .zip(&grads)
        .map(|((n, _), g)| {
            let v = if g.defined() {
                g.norm().double_value(&[])
            } else {
                0.0
            };
            (n.clone(), v.into())
        })
        .collect();

    // Two whole updates (world model, then actor-critic).
    let u1 = agent.update(&data, &mut Rng::new(3)).expect("update 1");
    let u2 = agent.update(&data, &mut Rng::new(4)).expect("update 2");
    let mut params_after = serde_json::Map::new();
    let mut all: Vec<(String, Tensor)> = agent.var_store().variables().into_iter().collect();
    all.sort_by(|x, y| x.0.cmp(&y.0));
    for (n, t) in all {
        params_after.insert(n, t.square().sum(Kind::Double).double_value(&[]).into());
    }
    serde_json::json!({
            "preset": preset.to_string(),
            "loss_report": report,
            "loss_grad_norms": grad_norms,
            "update1": u1,
            "update2": u2,
            "param_sq_sums_after": params_after,
    })
}
