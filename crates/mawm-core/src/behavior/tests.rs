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

fn starts(wm: &WorldModel, n: i64) -> RssmState {
    wm.rssm.initial(n).detach()
}

#[test]
fn ac_update_trains_actor_and_critic_but_not_the_world_model() {
    for space in [
        ActionSpace::Discrete { n: 3 },
        ActionSpace::Continuous {
            low: vec![-1.0; 2],
            high: vec![1.0; 2],
        },
    ] {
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
