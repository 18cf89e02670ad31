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

#[test]
fn imagination_in_two_row_halves_equals_the_whole_batch_bit_for_bit() {
    use crate::runtime::inference::inference_mode;
    // Two intra-op threads (this test thread's own setting), so that the halves do run on two
    // cores where the build has the glue.
    crate::runtime::set_threads(2);
    for space in both_spaces() {
        let (_vs, wm, mut ac) = setup(space.clone());
        // Parts of 32 and 5 rows. With 18 and 19 (no alignment) the continuous rollout's
        // states differed by up to 2e-7: its noise's pieces of 2 × rows floats end in a
        // part-vector, on other elements than in the whole batch.
        let n = 37;
        let starts = random_starts(&wm, n, 4);
        let mut run = |halves: bool| {
            ac.row_halves_max_macs = if halves { i64::MAX } else { 0 };
            let split = ac.row_halves(&wm, n, Device::Cpu);
            assert_eq!(
                split.is_some(),
                halves && crate::nn::kernels::BUILT,
                "{space:?}"
            );
            let mut rng = Rng::new(9);
            let (feats, actions) = inference_mode(|| ac.imagine(&wm, &starts, &mut rng));
            (feats, actions, rng.state())
        };
        let (f1, a1, r1) = run(false);
        let (f2, a2, r2) = run(true);
        assert_eq!(r1, r2, "{space:?}: both draw the same numbers");
        let h = ac.cfg.horizon;
        assert_eq!(f2.size(), [h, n, wm.config().rssm.feat_dim()]);
        assert_eq!(a2.size(), [h, n, space.dim()]);
        assert!(f1.equal(&f2), "{space:?}: imagined states differ");
        assert!(a1.equal(&a2), "{space:?}: actions differ");
        // The rows' rollouts are distinct (a swapped or repeated window would show).
        let last = f1.get(h - 1);
        assert!(!last.get(0).equal(&last.get(n - 1)));
        assert!(!last.get(31).equal(&last.get(32)));
    }
}

#[test]
fn the_update_from_row_halves_is_the_same_numbers() {
    crate::runtime::set_threads(2);
    let (vs, wm, mut ac) = setup(ActionSpace::Discrete { n: 3 });
    let starts = random_starts(&wm, 64, 5);
    let actor = vars_under(&vs, "actor");
    let critic = vars_under(&vs, "critic");
    ac.reuse_min_macs = i64::MAX;
    let mut run = |halves: bool| {
        ac.row_halves_max_macs = if halves { i64::MAX } else { 0 };
        let split = ac.row_halves(&wm, 64, Device::Cpu);
        assert_eq!(split, (halves && crate::nn::kernels::BUILT).then_some(32));
        let mut rng = Rng::new(7);
        let l = ac.losses(&wm, &starts, &mut rng);
        let grads = |loss: &Tensor, vars: &[(String, Tensor)]| {
            let v: Vec<&Tensor> = vars.iter().map(|(_, t)| t).collect();
            Tensor::run_backward(&[loss], &v, false, false)
        };
        let mut g = grads(&l.actor_loss, &actor);
        g.extend(grads(&l.critic_loss, &critic));
        (l, g)
    };
    let (a, ga) = run(false);
    let (b, gb) = run(true);
    for (x, y, what) in [
        (&a.actor_loss, &b.actor_loss, "actor loss"),
        (&a.critic_loss, &b.critic_loss, "critic loss"),
        (&a.returns, &b.returns, "returns"),
        (&a.entropy, &b.entropy, "entropy"),
    ] {
        assert!(x.equal(y), "{what} differs");
    }
    for (i, (x, y)) in ga.iter().zip(&gb).enumerate() {
        assert!(x.equal(y), "gradient {i} differs");
    }
}

#[test]
fn imagination_runs_in_row_halves_at_tiny_not_at_small() {
    crate::runtime::set_threads(2);
    for (preset, rows, expected) in [
        (Preset::Tiny, 8 * 16, crate::nn::kernels::BUILT),
        (Preset::Small, 16 * 32, false),
    ] {
        let (_vs, wm, ac) = preset_models(preset);
        let split = ac.row_halves(&wm, rows, Device::Cpu);
        assert_eq!(split, expected.then_some(rows / 2), "{preset}");
    }
    crate::runtime::set_threads(1);
    let (_vs, wm, ac) = setup(ActionSpace::Discrete { n: 3 });
    assert_eq!(ac.row_halves(&wm, 128, Device::Cpu), None, "one thread");
}
