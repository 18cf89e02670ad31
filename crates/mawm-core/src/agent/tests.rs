use super::*;
use crate::config::Preset;
use crate::MawmError;
use std::collections::HashMap;
use tch::Kind;

#[test]
fn paper_agent_counts() {
    // Spec §11.1: trainable total 45,422,453 for A = 6 (Pong), 45,425,531 for DMC A = 6.
    let cfg = Config::preset(Preset::Paper);
    let a = Agent::new(&cfg, &ActionSpace::Discrete { n: 6 }, Device::Cpu, 0).unwrap();
    let c = a.param_counts();
    assert_eq!(c.actor, 1_574_912 + 513 * 6);
    assert_eq!(c.critic, 1_705_727);
    assert_eq!(c.slow_critic, 1_705_727);
    assert_eq!(c.total, 45_422_453);
    let a = Agent::new(
        &cfg,
        &ActionSpace::Continuous {
            low: vec![-1.0; 6],
            high: vec![1.0; 6],
        },
        Device::Cpu,
        0,
    )
    .unwrap();
    assert_eq!(a.param_counts().total, 45_425_531);
}

/// A random batch of `cfg`'s shape over `a` actions ([`Batch::random`]).
fn random_batch(cfg: &Config, a: i64) -> Batch {
    let (b, t) = (cfg.train.batch_size, cfg.train.batch_length);
    Batch::random(b, t, a, cfg.wm.image_size, &mut Rng::new(7))
}

#[test]
fn an_update_reads_back_once() {
    let cfg = Config::preset(Preset::Tiny);
    let mut a = Agent::new(&cfg, &ActionSpace::Discrete { n: 3 }, Device::Cpu, 0).unwrap();
    let batch = random_batch(&cfg, 3);
    let before = crate::runtime::readback::reads();
    let r = a.update(&batch, &mut Rng::new(0)).unwrap();
    assert_eq!(
        crate::runtime::readback::reads() - before,
        1,
        "one synchronisation per update"
    );
    assert!(r.wm.total.is_finite() && r.ac.actor_loss.is_finite() && r.wm_grad_norm > 0.0);
}

#[test]
fn a_non_finite_update_is_an_error_and_changes_no_parameter() {
    let cfg = Config::preset(Preset::Tiny);
    let mut a = Agent::new(&cfg, &ActionSpace::Discrete { n: 3 }, Device::Cpu, 0).unwrap();
    let mut rng = Rng::new(0);
    a.update(&random_batch(&cfg, 3), &mut rng).unwrap();
    let snapshot: Vec<(String, Tensor)> = a
        .state_tensors()
        .into_iter()
        .map(|(k, t)| (k, t.copy()))
        .collect();
    let mut bad = random_batch(&cfg, 3);
    bad.rewards = bad.rewards.full_like(f64::NAN);
    let err = a.update(&bad, &mut rng).unwrap_err();
    assert!(matches!(err, MawmError::NonFinite(_)), "{err}");
    assert!(err.to_string().contains("world-model"), "{err}");
    let now: HashMap<String, Tensor> = a.state_tensors().into_iter().collect();
    for (k, t) in &snapshot {
        assert!(now[k].equal(t), "{k} changed");
    }
    assert_eq!(a.wm_opt.steps(), 1);
    // Training goes on normally afterwards.
    a.update(&random_batch(&cfg, 3), &mut rng).unwrap();
    assert_eq!(a.wm_opt.steps(), 2);
}

/// `act` skips the reset when no flag is set; it must match the original formulation,
/// which always ran `obs_step` with the flags as a tensor.
#[test]
fn act_matches_the_always_reset_formulation() {
    let cfg = Config::preset(Preset::Tiny);
    let space = ActionSpace::Discrete { n: 4 };
    let a = Agent::new(&cfg, &space, Device::Cpu, 3).unwrap();
    tch::no_grad(|| {
        let w = a.vs.variables()["wm.rssm.initial"].shallow_clone();
        w.shallow_clone().copy_(&Tensor::randn(
            [cfg.wm.rssm.deter],
            (Kind::Float, Device::Cpu),
        ));
    });
    let flags = [true, false, false, true, false, false];
    let frames: Vec<Tensor> = (0..flags.len())
        .map(|_| Tensor::randint(256, [1, 3, 64, 64], (Kind::Uint8, Device::Cpu)))
        .collect();
    let reference = || -> Vec<Tensor> {
        let mut rng = Rng::new(11);
        let mut carry: Option<ActCarry> = None;
        let mut out = Vec::new();
        tch::no_grad(|| {
            for (f, first) in frames.iter().zip(flags) {
                let embed = a.wm.encoder.forward(&WorldModel::preprocess(f));
                let (prev, act) = match &carry {
                    Some(c) => (c.state.detach(), c.action.shallow_clone()),
                    None => (
                        a.wm.rssm.initial(1),
                        Tensor::zeros([1, 4], (Kind::Float, Device::Cpu)),
                    ),
                };
                let flag = Tensor::from_slice(&[(first || carry.is_none()) as u8 as f32]);
                let (_, post) = a.wm.rssm.obs_step(&prev, &act, &embed, &flag, &mut rng);
                let action = a.ac.actor.policy(&post.feat()).sample(&mut rng);
                out.push(Tensor::cat(&[post.feat(), action.shallow_clone()], -1));
                carry = Some(ActCarry {
                    state: post,
                    action,
                });
            }
        });
        out
    };
    let mut rng = Rng::new(11);
    let mut carry: Option<ActCarry> = None;
    for ((f, first), want) in frames.iter().zip(flags).zip(reference()) {
        let (action, c) = a.act(f, &[first], carry.as_ref(), true, &mut rng);
        let got = Tensor::cat(&[c.state.feat(), action], -1);
        assert!(got.allclose(&want, 1e-6, 1e-6, false));
        carry = Some(c);
    }
}

#[test]
fn same_seed_same_weights_and_state_round_trip() {
    let cfg = Config::preset(Preset::Tiny);
    let space = ActionSpace::Discrete { n: 3 };
    let a = Agent::new(&cfg, &space, Device::Cpu, 5).unwrap();
    let b = Agent::new(&cfg, &space, Device::Cpu, 5).unwrap();
    let c = Agent::new(&cfg, &space, Device::Cpu, 6).unwrap();
    let w = |x: &Agent| x.vs.variables()["wm.encoder.conv1.weight"].copy();
    assert!(w(&a).equal(&w(&b)));
    assert!(!w(&a).equal(&w(&c)));
    let st = Loaded::from_tensors(std::path::Path::new("t"), a.state_tensors());
    assert!(st.contains("params/wm/encoder/conv1/weight"));
    assert!(st.contains("opt/wm/m/wm.encoder.conv1.weight"));
    let mut d = Agent::new(&cfg, &space, Device::Cpu, 6).unwrap();
    d.load_state(&st).unwrap();
    assert!(w(&a).equal(&w(&d)));
    let other = Agent::new(&cfg, &ActionSpace::Discrete { n: 4 }, Device::Cpu, 6).unwrap();
    let mut other = other;
    assert!(other.load_state(&st).is_err());
}
