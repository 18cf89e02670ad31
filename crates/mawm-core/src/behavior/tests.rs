use super::*;
use crate::config::Preset;
use tch::Device;

fn setup(space: ActionSpace) -> (nn::VarStore, WorldModel, ActorCritic) {
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = Preset::Tiny.world_model();
    let wm = WorldModel::new(&(vs.root() / "wm"), &cfg, &space).unwrap();
    let bc = BehaviorConfig {
        actor: ActorConfig {
            units: 32,
            ..Default::default()
        },
        critic: CriticConfig {
            units: 32,
            ..Default::default()
        },
        ..Default::default()
    };
    let ac = ActorCritic::new(&vs, cfg.rssm.feat_dim(), &space, &bc, cfg.heads.two_hot);
    (vs, wm, ac)
}

/// A discrete and a continuous action space (REINFORCE and dynamics backpropagation).
fn both_spaces() -> [ActionSpace; 2] {
    [
        ActionSpace::Discrete { n: 3 },
        ActionSpace::Continuous {
            low: vec![-1.0; 2],
            high: vec![1.0; 2],
        },
    ]
}

/// A preset's world model and actor-critic for six discrete actions.
fn preset_models(preset: Preset) -> (nn::VarStore, WorldModel, ActorCritic) {
    let cfg = crate::config::Config::preset(preset);
    let vs = nn::VarStore::new(Device::Cpu);
    let space = ActionSpace::Discrete { n: 6 };
    let wm = WorldModel::new(&(vs.root() / "wm"), &cfg.wm, &space).unwrap();
    let feat = cfg.wm.rssm.feat_dim();
    let ac = ActorCritic::new(&vs, feat, &space, &cfg.behavior, cfg.wm.heads.two_hot);
    (vs, wm, ac)
}

fn starts(wm: &WorldModel, n: i64) -> RssmState {
    wm.rssm.initial(n).detach()
}

#[test]
fn ac_update_trains_actor_and_critic_but_not_the_world_model() {
    for space in both_spaces() {
        let (vs, wm, mut ac) = setup(space.clone());
        let wm_vars = wm.variables(&vs);
        let before: Vec<Tensor> = wm_vars.iter().map(|(_, t)| t.copy()).collect();
        let actor_before = vs.variables()["actor.out.weight"].copy();
        let mut rng = Rng::new(0);
        let r = ac.train(&wm, &wm_vars, &starts(&wm, 8), &mut rng).unwrap();
        assert!(
            r.actor_loss.is_finite() && r.critic_loss.is_finite(),
            "{r:?}"
        );
        assert!(r.actor_grad_norm > 0.0, "{space:?}: {r:?}");
        assert!(!actor_before.equal(&vs.variables()["actor.out.weight"]));
        for ((n, t), b) in wm_vars.iter().zip(&before) {
            assert!(t.equal(b), "{n} changed");
            assert!(t.requires_grad(), "{n} left frozen");
            assert!(
                !t.grad().defined() || t.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0,
                "{n} got a gradient"
            );
        }
        // The slow critic is not trainable and moved towards the critic by the EMA.
        assert!(!vs.variables()["slow_critic.out.weight"].requires_grad());
    }
}

/// Start states with distinct rows: random h and one-hot z.
fn random_starts(wm: &WorldModel, n: i64, seed: i64) -> RssmState {
    tch::manual_seed(seed);
    let r = wm.config().rssm;
    let logits = Tensor::randn([n, r.z_num, r.z_class], (Kind::Float, Device::Cpu));
    let stoch = logits
        .argmax(-1, false)
        .one_hot(r.z_class)
        .to_kind(Kind::Float)
        .reshape([n, -1]);
    RssmState {
        deter: Tensor::randn([n, r.deter], (Kind::Float, Device::Cpu)),
        stoch,
        logits,
    }
}

#[test]
fn training_the_acting_forward_computes_the_second_forwards_losses_and_gradients() {
    let (vs, wm, mut ac) = setup(ActionSpace::Discrete { n: 3 });
    let starts = random_starts(&wm, 16, 3);
    let actor: Vec<(String, Tensor)> = vars_under(&vs, "actor");
    let critic: Vec<(String, Tensor)> = vars_under(&vs, "critic");
    let mut run = |reuse: bool| {
        ac.reuse_min_macs = if reuse { 0 } else { i64::MAX };
        assert_eq!(ac.trains_the_acting_forward(16), reuse);
        let mut rng = Rng::new(5);
        let l = ac.losses(&wm, &starts, &mut rng);
        let grads = |loss: &Tensor, vars: &[(String, Tensor)]| {
            let v: Vec<&Tensor> = vars.iter().map(|(_, t)| t).collect();
            Tensor::run_backward(&[loss], &v, true, false)
        };
        let ga = grads(&l.actor_loss, &actor);
        let gc = grads(&l.critic_loss, &critic);
        (l, ga, gc, rng.state())
    };
    let (a, a_actor, a_critic, a_rng) = run(true);
    let (b, b_actor, b_critic, b_rng) = run(false);
    assert_eq!(a_rng, b_rng, "both paths draw the same numbers");
    // The imagined trajectory is the same numbers: actions are drawn from the same logits.
    for (x, y, what) in [
        (&a.reward, &b.reward, "reward"),
        (&a.value, &b.value, "value"),
        (&a.returns, &b.returns, "returns"),
    ] {
        assert!(x.equal(y), "{what} differs");
    }
    let close = |x: &Tensor, y: &Tensor, what: &str| {
        let scale = y.abs().max().double_value(&[]).max(1e-12);
        let diff = (x - y).abs().max().double_value(&[]);
        assert!(diff <= 1e-5 * scale, "{what}: {diff} vs scale {scale}");
    };
    close(&a.actor_loss, &b.actor_loss, "actor loss");
    close(&a.critic_loss, &b.critic_loss, "critic loss");
    close(&a.entropy, &b.entropy, "entropy");
    for (((n, _), x), y) in actor.iter().zip(&a_actor).zip(&b_actor) {
        assert!(
            x.abs().sum(Kind::Float).double_value(&[]) > 0.0,
            "{n}: no gradient"
        );
        close(x, y, n);
    }
    for (((n, _), x), y) in critic.iter().zip(&a_critic).zip(&b_critic) {
        close(x, y, n);
    }
}

#[test]
fn the_acting_forward_is_trained_at_small_sizes_not_at_tiny() {
    for (preset, rows, expected) in [
        (Preset::Tiny, 8 * 16, false),
        (Preset::Small, 16 * 32, true),
    ] {
        let (_vs, _wm, ac) = preset_models(preset);
        assert_eq!(ac.trains_the_acting_forward(rows), expected, "{preset}");
    }
}
