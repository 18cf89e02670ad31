//! Where a world-model step's time goes: its three stages — the encoder (CBAM and the conv
//! stack), the RSSM's posterior pass over the sequence, the predictors and heads — each timed
//! forward alone and forward + backward to every weight, beside the whole training step
//! (losses, backward, gradient norm and optimiser included), and the actor-critic step, on
//! random data at a preset's batch.
//! `cargo run --release -p mawm-core --example wm_stages -- [tiny|small|paper] [threads]`
//!
//! Each stage's backward starts from a random linear function of its outputs, so it costs one
//! extra multiply over them; the stages' sum is therefore a little above what they cost inside
//! the step. The difference between the step and that sum is the losses, the gradient norm and
//! the optimiser.
#[path = "common/timing.rs"]
mod timing;

use mawm_core::agent::Agent;
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::env::space::ActionSpace;
use mawm_core::internals::Rng;
use mawm_core::world_model::{Batch, Observed, Predictions, WorldModel};
use tch::{Device, Kind, Tensor};

/// Σ (out · r) for a fixed random r of each output's shape: a scalar whose gradient reaches
/// every input of the outputs.
struct Probe(Vec<Tensor>);

impl Probe {
    fn of(outputs: &[&Tensor]) -> Self {
        Probe(outputs.iter().map(|t| Tensor::randn_like(t)).collect())
    }

    fn loss(&self, outputs: &[&Tensor]) -> Tensor {
        outputs
            .iter()
            .zip(&self.0)
            .map(|(o, r)| (*o * r).sum(Kind::Float))
            .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |a, b| a + b)
    }
}

/// `r`'s value, or its error printed after `what` and exit status `code`.
fn or_exit<T>(r: Result<T, impl std::fmt::Display>, what: &str, code: i32) -> T {
    r.unwrap_or_else(|e| {
        eprintln!("wm_stages: {what}{e}");
        std::process::exit(code)
    })
}

/// Back-propagates `loss` to every world-model parameter and to `extra`.
fn backward(params: &[Tensor], loss: &Tensor, extra: &[&Tensor]) {
    let mut inputs: Vec<&Tensor> = params.iter().collect();
    inputs.extend_from_slice(extra);
    let _ = Tensor::run_backward(&[loss], &inputs, false, false);
}

/// (name, forward ms, forward + backward ms) of the encoder and the RSSM's posterior pass, and
/// that pass's output.
fn time_encoder_and_rssm(
    wm: &WorldModel,
    params: &[Tensor],
    batch: &Batch,
    rng: &mut Rng,
) -> ([(&'static str, f64, f64); 2], Observed) {
    let (actions, first) = (&batch.actions, &batch.is_first);
    let embed = tch::no_grad(|| wm.encode(&batch.frames));
    let probe = Probe::of(&[&embed]);
    let enc_f = timing::median_ms(&mut || {
        let _ = tch::no_grad(|| wm.encode(&batch.frames));
    });
    let enc_fb = timing::median_ms(&mut || {
        backward(params, &probe.loss(&[&wm.encode(&batch.frames)]), &[]);
    });

    let obs0 = tch::no_grad(|| wm.rssm().observe(&embed, actions, first, rng));
    let probe = Probe::of(&[&obs0.deter, &obs0.post_logits, &obs0.prior_logits]);
    let rssm_f = timing::median_ms(&mut || {
        let _ = tch::no_grad(|| wm.rssm().observe(&embed, actions, first, rng));
    });
    let rssm_fb = timing::median_ms(&mut || {
        let e = embed.detach().set_requires_grad(true);
        let obs = wm.rssm().observe(&e, actions, first, rng);
        let loss = probe.loss(&[&obs.deter, &obs.post_logits, &obs.prior_logits]);
        backward(params, &loss, &[&e]);
    });
    let stages = [
        ("encoder", enc_f, enc_fb),
        ("RSSM posterior pass", rssm_f, rssm_fb),
    ];
    (stages, obs0)
}

/// (forward ms, forward + backward ms) of the predictors and heads on the posterior pass.
fn time_predictors(wm: &WorldModel, params: &[Tensor], obs0: &Observed) -> (f64, f64) {
    // The predictors read the posterior pass: a graph-free copy that needs a gradient, so that
    // their backward ends at its tensors.
    let leaf = |t: &Tensor| t.detach().set_requires_grad(true);
    let obs = Observed {
        deter: leaf(&obs0.deter),
        prior_logits: leaf(&obs0.prior_logits),
        prior_stoch: leaf(&obs0.prior_stoch),
        post_logits: leaf(&obs0.post_logits),
        post_stoch: leaf(&obs0.post_stoch),
    };
    let outputs = |p: &Predictions| {
        let mut v = vec![
            p.video.shallow_clone(),
            p.reward_logits.shallow_clone(),
            p.cont_logit.shallow_clone(),
        ];
        v.extend(p.motion_logits.as_ref().map(|m| m.shallow_clone()));
        v
    };
    let first_outputs = outputs(&tch::no_grad(|| wm.predict(&obs)));
    let probe = Probe::of(&first_outputs.iter().collect::<Vec<_>>());
    let pred_f = timing::median_ms(&mut || {
        let _ = tch::no_grad(|| wm.predict(&obs));
    });
    let pred_fb = timing::median_ms(&mut || {
        let out = outputs(&wm.predict(&obs));
        let loss = probe.loss(&out.iter().collect::<Vec<_>>());
        backward(
            params,
            &loss,
            &[&obs.deter, &obs.prior_stoch, &obs.post_stoch],
        );
    });
    (pred_f, pred_fb)
}

/// (world-model step ms, actor-critic step ms).
fn time_steps(agent: &mut Agent, batch: &Batch, rng: &mut Rng) -> (f64, f64) {
    let mut starts = None;
    let step = timing::median_ms(&mut || {
        let s = agent.train_world_model(batch, rng);
        starts = Some(or_exit(s, "world-model step: ", 1).starts);
    });
    let Some(starts) = starts else {
        eprintln!("wm_stages: no world-model step ran");
        std::process::exit(1);
    };
    let ac = timing::median_ms(&mut || {
        or_exit(agent.train_behavior(&starts, rng), "actor-critic step: ", 1);
    });
    (step, ac)
}

fn main() {
    mawm_core::runtime::tune_allocator();
    let mut args = std::env::args().skip(1);
    let preset: Preset = or_exit(args.next().as_deref().unwrap_or("small").parse(), "", 2);
    let threads = args.next().and_then(|s| s.parse().ok()).unwrap_or(2);
    mawm_core::runtime::set_threads(threads);
    let cfg = Config::preset(preset);
    let space = ActionSpace::Discrete { n: 6 };
    let mut agent = or_exit(Agent::new(&cfg, &space, Device::Cpu, 0), "", 1);
    let mut rng = Rng::new(0);
    let batch = Batch::random(
        cfg.train.batch_size,
        cfg.train.batch_length,
        space.dim(),
        cfg.wm.image_size,
        &mut rng,
    );
    let params: Vec<Tensor> = agent
        .world_model()
        .variables(agent.var_store())
        .into_iter()
        .map(|(_, t)| t)
        .collect();
    let wm = agent.world_model();
    let ([enc, rssm], obs0) = time_encoder_and_rssm(wm, &params, &batch, &mut rng);
    let (pred_f, pred_fb) = time_predictors(wm, &params, &obs0);
    let (step, ac) = time_steps(&mut agent, &batch, &mut rng);

    println!(
        "preset {preset}, {} threads, batch {} × {}; medians of {}, ms",
        tch::get_num_threads(),
        cfg.train.batch_size,
        cfg.train.batch_length,
        timing::TIMED
    );
    println!("{:<32} {:>9} {:>9}", "stage", "forward", "fwd+bwd");
    let stages = [enc, rssm, ("predictors and heads", pred_f, pred_fb)];
    for (name, f, fb) in stages {
        println!("{name:<32} {f:>9.1} {fb:>9.1}");
    }
    let sum: f64 = stages.iter().map(|s| s.2).sum();
    println!("{:<32} {:>9} {:>9.1}", "sum of the stages", "", sum);
    println!(
        "{:<32} {:>9} {:>9.1}",
        "world-model training step", "", step
    );
    println!("{:<32} {:>9} {:>9.1}", "actor-critic training step", "", ac);
}
