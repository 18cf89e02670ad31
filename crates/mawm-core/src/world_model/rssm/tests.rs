use super::*;
use tch::Device;

#[test]
fn gru_keeps_zero_state_on_zero_input() {
    // Spec §11.4: zero input and state → LN of zeros is 0, update gate σ(−1) = 0.268941 on a
    // zero candidate (tanh(σ(0)·0) = 0), so h stays exactly 0.
    let vs = nn::VarStore::new(Device::Cpu);
    let r = Rssm::new(
        &vs.root(),
        &RssmConfig {
            deter: 8,
            hidden: 6,
            z_num: 2,
            z_class: 3,
            unimix: 0.01,
        },
        2,
        5,
    );
    let h = r.gru_step(
        &Tensor::zeros([1, 6], (Kind::Float, Device::Cpu)),
        &Tensor::zeros([1, 8], (Kind::Float, Device::Cpu)),
    );
    assert_eq!(h.abs().sum(Kind::Float).double_value(&[]), 0.0);
    // With h = 1 and a zero candidate: h' = (1 − υ)·1 where υ = σ(LN(q)_update − 1).
    let h1 = Tensor::ones([1, 8], (Kind::Float, Device::Cpu));
    let u = Tensor::zeros([1, 6], (Kind::Float, Device::Cpu));
    let q = r
        .gru_norm
        .forward(&r.gru.forward(&Tensor::cat(&[&u, &h1], -1)));
    let p = q.chunk(3, -1);
    let want = (-(&p[2] - 1.0).sigmoid() + 1.0) * &h1
        + (&p[2] - 1.0).sigmoid() * (p[0].sigmoid() * &p[1]).tanh();
    let got = r.gru_step(&u, &h1);
    assert!(got.allclose(&want, 1e-6, 1e-6, false));
}

/// The small RSSM the filtering tests compare formulations on.
fn filter_cfg() -> RssmConfig {
    RssmConfig {
        deter: 16,
        hidden: 12,
        z_num: 4,
        z_class: 5,
        unimix: 0.01,
    }
}

/// `observe` hoists work out of the loop; it must compute what calling `obs_step` step by
/// step computes (the original formulation), values and gradients, up to float rounding.
#[test]
fn observe_equals_the_step_by_step_filter() {
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = filter_cfg();
    let r = Rssm::new(&vs.root(), &cfg, 3, 10);
    // Give the learned initial state a non-zero value so that resets matter.
    tch::no_grad(|| {
        r.initial
            .shallow_clone()
            .copy_(&Tensor::randn([16], (Kind::Float, Device::Cpu)));
    });
    let (b, t) = (3, 6);
    let embed = Tensor::randn([b, t, 10], (Kind::Float, Device::Cpu));
    let actions = Tensor::randn([b, t, 3], (Kind::Float, Device::Cpu));
    let first = Tensor::zeros([b, t], (Kind::Float, Device::Cpu));
    let _ = first.narrow(1, 0, 1).fill_(1.0);
    let _ = first.get(1).narrow(0, 3, 1).fill_(1.0);
    let weights: Vec<Tensor> = (0..5)
        .map(|_| Tensor::randn([b, t, 20], (Kind::Float, Device::Cpu)))
        .collect();
    let reference = |e: &Tensor, a: &Tensor| -> Observed {
        let mut rng = Rng::new(3);
        let mut state = r.initial(b);
        let mut parts: Vec<Vec<Tensor>> = (0..5).map(|_| Vec::new()).collect();
        for i in 0..t {
            let (prior, post) = r.obs_step(
                &state,
                &a.select(1, i),
                &e.select(1, i),
                &first.select(1, i),
                &mut rng,
            );
            parts[0].push(post.deter.shallow_clone());
            parts[1].push(prior.logits);
            parts[2].push(prior.stoch);
            parts[3].push(post.logits.shallow_clone());
            parts[4].push(post.stoch.shallow_clone());
            state = post;
        }
        let st = |k: usize| Tensor::stack(&parts[k], 1);
        Observed {
            deter: st(0),
            prior_logits: st(1),
            prior_stoch: st(2),
            post_logits: st(3),
            post_stoch: st(4),
        }
    };
    let run = |f: &dyn Fn(&Tensor, &Tensor) -> Observed| {
        let e = embed.shallow_clone().set_requires_grad(true);
        let a = actions.shallow_clone().set_requires_grad(true);
        let o = f(&e, &a);
        let outs = [
            o.deter.pad([0, 4], "constant", 0.0),
            o.prior_logits.flatten(2, 3),
            o.prior_stoch,
            o.post_logits.flatten(2, 3),
            o.post_stoch,
        ];
        let loss = outs
            .iter()
            .zip(&weights)
            .map(|(x, w)| (x * w).sum(Kind::Float))
            .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |a, b| a + b);
        let mut inputs = vec![e.shallow_clone(), a.shallow_clone()];
        let mut names = vec!["embed".to_string(), "actions".to_string()];
        let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        vars.sort_by(|x, y| x.0.cmp(&y.0));
        for (n, v) in vars {
            names.push(n);
            inputs.push(v);
        }
        let grads = Tensor::run_backward(&[&loss], &inputs, false, false);
        (
            outs.iter().map(|x| x.detach()).collect::<Vec<_>>(),
            names,
            grads,
        )
    };
    let (want, names, gw) = run(&reference);
    let (got, _, gg) = run(&|e, a| r.observe(e, a, &first, &mut Rng::new(3)));
    for (k, (x, y)) in got.iter().zip(&want).enumerate() {
        assert!(x.allclose(y, 1e-5, 1e-5, false), "output {k} differs");
    }
    for ((n, x), y) in names.iter().zip(&gg).zip(&gw) {
        assert!(x.allclose(y, 1e-4, 1e-5, false), "gradient of {n} differs");
    }
}

#[test]
fn paper_parameter_count() {
    // Spec §11.1: 7,350,784 + 512·A.
    for a in [6i64, 18] {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = Rssm::new(&(vs.root() / "rssm"), &RssmConfig::default(), a, 4096);
        assert_eq!(
            crate::nn::layers::count_params(&vs, "rssm"),
            7_350_784 + 512 * a
        );
    }
}

#[test]
fn is_first_resets_to_the_initial_state() {
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = RssmConfig {
        deter: 16,
        hidden: 16,
        z_num: 4,
        z_class: 4,
        unimix: 0.01,
    };
    let r = Rssm::new(&vs.root(), &cfg, 3, 10);
    let embed = Tensor::randn([2, 5, 10], (Kind::Float, Device::Cpu));
    let actions = Tensor::randn([2, 5, 3], (Kind::Float, Device::Cpu));
    let first = Tensor::zeros([2, 5], (Kind::Float, Device::Cpu));
    let _ = first.narrow(1, 0, 1).fill_(1.0);
    let _ = first.narrow(1, 3, 1).fill_(1.0);
    let obs = r.observe(&embed, &actions, &first, &mut Rng::new(0));
    assert_eq!(obs.deter.size(), vec![2, 5, 16]);
    assert_eq!(obs.post_logits.size(), vec![2, 5, 4, 4]);
    assert_eq!(obs.post_stoch.size(), vec![2, 5, 16]);
    // h_t after a reset depends only on the initial state (zero action): identical at t = 0 and t = 3,
    // and identical across the batch.
    let h0 = obs.deter.select(1, 0);
    let h3 = obs.deter.select(1, 3);
    assert!(h0.allclose(&h3, 1e-6, 1e-6, false));
    assert!(h0.get(0).allclose(&h0.get(1), 1e-6, 1e-6, false));
    // …and differs at t = 4 (a normal step).
    assert!(!obs.deter.select(1, 4).allclose(&h3, 1e-3, 1e-3, false));
    // Samples are one-hot per latent variable.
    let sums = obs
        .post_stoch
        .view([2, 5, 4, 4])
        .sum_dim_intlist(-1, false, Kind::Float);
    assert!(sums.allclose(&Tensor::ones_like(&sums), 1e-6, 1e-6, false));
}

/// Acting's posterior-only step skips the prior head but must give the posterior (and leave
/// the noise tape where) `filter_step_from` does, bit for bit.
#[test]
fn posterior_step_equals_the_filter_steps_posterior() {
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = filter_cfg();
    let r = Rssm::new(&vs.root(), &cfg, 3, 10);
    let b = 3;
    let cpu = (Kind::Float, Device::Cpu);
    let prev = RssmState {
        deter: Tensor::randn([b, 16], cpu),
        stoch: Tensor::randn([b, 20], cpu),
        logits: Tensor::randn([b, 4, 5], cpu),
    };
    let action = Tensor::randn([b, 3], cpu);
    let embed = Tensor::randn([b, 10], cpu);
    let draws = |seed| Noise::draw(&mut crate::rng::Rng::new(seed), 2 * b * 4 + 7, Device::Cpu);
    for seed in 0..4 {
        let (mut na, mut nb) = (draws(seed), draws(seed));
        let want = r.filter_step_from(&prev, &action, &embed, &mut na).1;
        let got = r.posterior_step_from(&prev, &action, &embed, &mut nb);
        for (w, g) in [
            (&want.deter, &got.deter),
            (&want.stoch, &got.stoch),
            (&want.logits, &got.logits),
        ] {
            assert!(w.equal(g), "seed {seed}: the posterior differs");
        }
        assert!(
            na.uniform(&[7]).equal(&nb.uniform(&[7])),
            "the tape moved differently"
        );
    }
}

#[test]
fn resets_are_read_per_step() {
    // Steps 0…3 of two rows: both reset, none, one of them, none.
    let f = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0]).view([2, 4]);
    let r = Resets::of(&f);
    let got: Vec<Reset> = (0..4).map(|i| r.at(i)).collect();
    assert_eq!(got, [Reset::All, Reset::None, Reset::Some, Reset::None]);
    // Past the end (never asked by observe) it masks.
    assert_eq!(r.at(9), Reset::Some);
}
