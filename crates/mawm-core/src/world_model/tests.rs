use super::*;
use crate::config::Preset;
use crate::optim::AdamW;
use tch::Device;

/// B × T random steps of `cfg`'s image size over `a` actions ([`Batch::random`]).
fn random_batch(cfg: &WorldModelConfig, b: i64, t: i64, a: i64) -> Batch {
    Batch::random(b, t, a, cfg.image_size, &mut Rng::new(7))
}

#[test]
fn paper_preset_counts_and_shapes() {
    // Spec §11.1: 42,135,664 + 512·A; A = 6 → 42,138,736.
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = Preset::Paper.world_model();
    let wm = WorldModel::new(&(vs.root() / "wm"), &cfg, &ActionSpace::Discrete { n: 6 }).unwrap();
    let c = wm.param_counts(&vs);
    assert_eq!(c.encoder, 756_198);
    assert_eq!(c.rssm, 7_350_784 + 512 * 6);
    assert_eq!(c.video_predictor, 11_179_971);
    assert_eq!(c.motion_predictor, 19_567_553);
    assert_eq!(c.reward_head, 1_705_727);
    assert_eq!(c.continue_head, 1_575_425);
    assert_eq!(c.harmonizers, 6);
    assert_eq!(c.total, 42_138_736);
    assert_eq!(
        wm.variables(&vs)
            .iter()
            .map(|(_, t)| t.numel() as i64)
            .sum::<i64>(),
        c.total
    );

    // Every stage's output at the paper preset (Tables 3–7; spec §11.3), on a 2 × 3 batch.
    let batch = random_batch(&cfg, 2, 3, 6);
    let obs = tch::no_grad(|| {
        wm.observe(
            &batch.frames,
            &batch.actions,
            &batch.is_first,
            &mut Rng::new(0),
        )
    });
    assert_eq!(obs.deter.size(), vec![2, 3, 512]);
    assert_eq!(obs.prior_logits.size(), vec![2, 3, 64, 32]);
    assert_eq!(obs.post_logits.size(), vec![2, 3, 64, 32]);
    assert_eq!(obs.post_stoch.size(), vec![2, 3, 2048]);
    assert_eq!(obs.post_feat().size(), vec![2, 3, 2560]);
    let pred = tch::no_grad(|| wm.predict(&obs));
    assert_eq!(pred.video.size(), vec![2, 3, 3, 64, 64]);
    assert_eq!(
        pred.motion_logits.as_ref().unwrap().size(),
        vec![2, 3, 64, 64]
    );
    assert_eq!(pred.reward_logits.size(), vec![2, 3, 255]);
    assert_eq!(pred.cont_logit.size(), vec![2, 3]);
    let next = tch::no_grad(|| {
        wm.imagine_step(
            &obs.posterior_states(),
            &Tensor::zeros([6, 6], (Kind::Float, Device::Cpu)),
            &mut Rng::new(1),
        )
    });
    assert_eq!(next.feat().size(), vec![6, 2560]);
}

#[test]
fn video_prediction_does_not_see_the_frame_it_predicts() {
    // RSSM-VP (eq. 7): ô_t comes from the prior of step t, so perturbing o_t leaves ô_t
    // unchanged (same sampling seed), while ô_{t+1} does change.
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = Preset::Tiny.world_model();
    let wm = WorldModel::new(&vs.root(), &cfg, &ActionSpace::Discrete { n: 3 }).unwrap();
    let batch = random_batch(&cfg, 2, 5, 3);
    let run = |frames: &Tensor| {
        tch::no_grad(|| {
            wm.predict(&wm.observe(frames, &batch.actions, &batch.is_first, &mut Rng::new(7)))
                .video
        })
    };
    let base = run(&batch.frames);
    let again = run(&batch.frames);
    assert_eq!(
        (&base - &again).abs().max().double_value(&[]),
        0.0,
        "sampling must be reproducible under a seed"
    );
    let perturbed = batch.frames.copy();
    let _ = perturbed.narrow(1, 2, 1).fill_(0);
    let other = run(&perturbed);
    let diff = |t: i64| {
        (base.select(1, t) - other.select(1, t))
            .abs()
            .max()
            .double_value(&[])
    };
    assert_eq!(diff(0), 0.0);
    assert_eq!(diff(1), 0.0);
    assert_eq!(diff(2), 0.0, "ô_2 must not depend on o_2");
    assert!(diff(3) > 1e-4, "ô_3 should depend on o_2 through z_2");

    // The reconstruction ablation does see o_t.
    let vs = nn::VarStore::new(Device::Cpu);
    let rc = WorldModelConfig {
        video_target: VideoTarget::Reconstruction,
        ..cfg
    };
    let wm = WorldModel::new(&vs.root(), &rc, &ActionSpace::Discrete { n: 3 }).unwrap();
    let run = |frames: &Tensor| {
        tch::no_grad(|| {
            wm.predict(&wm.observe(frames, &batch.actions, &batch.is_first, &mut Rng::new(7)))
                .video
        })
    };
    let d = (run(&batch.frames).select(1, 2) - run(&perturbed).select(1, 2))
        .abs()
        .max()
        .double_value(&[]);
    assert!(d > 1e-4);
}

#[test]
fn ablation_switches_change_the_model() {
    let a = ActionSpace::Discrete { n: 4 };
    let count = |cfg: WorldModelConfig| {
        let vs = nn::VarStore::new(Device::Cpu);
        let wm = WorldModel::new(&vs.root(), &cfg, &a).unwrap();
        wm.param_counts(&vs)
    };
    let base = Preset::Tiny.world_model();
    let full = count(base);
    let no_motion = count(WorldModelConfig {
        motion_predictor: false,
        ..base
    });
    assert_eq!(no_motion.motion_predictor, 0);
    assert_eq!(no_motion.harmonizers, 5);
    let mut no_cbam = base;
    no_cbam.encoder.cbam = false;
    assert!(count(no_cbam).encoder < full.encoder);
    let mut no_h = base;
    no_h.loss.harmonizers = false;
    assert_eq!(count(no_h).harmonizers, 0);

    // Losses: every switch yields a finite loss; without harmonizers the total is Σβ·L.
    // unimix = 0 (allowed) too: ln p of the latents is their log-softmax, never ln 0.
    let mut no_unimix = base;
    no_unimix.rssm.unimix = 0.0;
    let batch = random_batch(&base, 2, 4, 4);
    for cfg in [
        base,
        no_cbam,
        no_h,
        no_unimix,
        WorldModelConfig {
            motion_predictor: false,
            ..base
        },
    ] {
        let vs = nn::VarStore::new(Device::Cpu);
        let wm = WorldModel::new(&vs.root(), &cfg, &a).unwrap();
        let (total, rep, _) = wm.loss(&batch, &mut Rng::new(0)).unwrap();
        assert!(total.double_value(&[]).is_finite());
        assert!(rep.kl.is_finite());
        assert!(rep.prior_entropy.is_finite());
        assert!(rep.post_entropy.is_finite());
        if !cfg.loss.harmonizers {
            let s = cfg.loss.scales;
            let t = rep.terms;
            let want = s.video * t.video
                + s.motion * t.motion
                + s.reward * t.reward
                + s.cont * t.cont
                + s.dyn_ * t.dyn_
                + s.rep * t.rep;
            assert!(
                (rep.total - want).abs() < 1e-3 * want.abs().max(1.0),
                "{rep:?}"
            );
        }
        if !cfg.motion_predictor {
            assert_eq!(rep.terms.motion, 0.0);
        }
    }
    // No AMAS: the gate is 1 everywhere.
    let mut no_amas = base;
    no_amas.loss.amas = false;
    no_amas.loss.amas_rule = crate::world_model::losses::AmasRule::Above;
    let vs = nn::VarStore::new(Device::Cpu);
    let wm = WorldModel::new(&vs.root(), &no_amas, &a).unwrap();
    assert_eq!(wm.loss(&batch, &mut Rng::new(0)).unwrap().1.amas_on, 1.0);
}

#[test]
fn bad_batches_are_errors() {
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = Preset::Tiny.world_model();
    let wm = WorldModel::new(&vs.root(), &cfg, &ActionSpace::Discrete { n: 3 }).unwrap();
    let mut b = random_batch(&cfg, 2, 3, 3);
    b.actions = Tensor::zeros([2, 3, 5], (Kind::Float, Device::Cpu));
    let err = wm.loss(&b, &mut Rng::new(0)).unwrap_err().to_string();
    assert!(err.contains("actions"), "{err}");
    let mut b = random_batch(&cfg, 2, 3, 3);
    b.frames = Tensor::zeros([2, 3, 3, 32, 32], (Kind::Uint8, Device::Cpu));
    assert!(wm
        .loss(&b, &mut Rng::new(0))
        .unwrap_err()
        .to_string()
        .contains("frames"));
}

/// A `tiny` world model under `wm/` in `vs` (3 discrete actions) and its optimiser.
fn tiny_trainable(vs: &nn::VarStore) -> (WorldModelConfig, WorldModel, AdamW) {
    let cfg = Preset::Tiny.world_model();
    let wm = WorldModel::new(&(vs.root() / "wm"), &cfg, &ActionSpace::Discrete { n: 3 }).unwrap();
    let opt = AdamW::from_vars(wm.variables(vs), cfg.optim);
    (cfg, wm, opt)
}

#[test]
fn a_batch_without_motion_holds_s_m_and_its_moments_still_under_the_guard() {
    // Every pixel moving (masks all 1, far above r_dizzy·HW): AMAS switches the motion term
    // off on every frame. With `wm.loss.motion_guard` the motion harmonizer s_m, its AdamW
    // moments and its weight decay stay bit for bit as they were; under eq. 2 as printed
    // (the paper's default) the regulariser alone moves s_m.
    let run = |guard: bool| {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut cfg = Preset::Tiny.world_model();
        cfg.loss.motion_guard = guard;
        let wm =
            WorldModel::new(&(vs.root() / "wm"), &cfg, &ActionSpace::Discrete { n: 3 }).unwrap();
        let mut opt = AdamW::from_vars(wm.variables(&vs), cfg.optim);
        let mut rng = Rng::new(0);
        // A batch with motion first, so that s_m and both its moments are non-zero.
        let moving = random_batch(&cfg, 1, 3, 3);
        wm.train_step(&moving, &mut opt, &mut rng).unwrap();
        let state = |opt: &AdamW| -> Vec<f64> {
            let mut out = vec![vs.variables()["wm.harmonizers.m"].double_value(&[])];
            for (name, t) in opt.state_tensors() {
                if name == "m/wm.harmonizers.m" || name == "v/wm.harmonizers.m" {
                    out.push(t.double_value(&[]));
                }
            }
            out
        };
        let before = state(&opt);
        assert_eq!(before.len(), 3);
        assert!(before.iter().all(|x| *x != 0.0), "{before:?}");
        let mut still = random_batch(&cfg, 1, 3, 3);
        still.masks = still.masks.ones_like();
        for _ in 0..5 {
            let step = wm.train_step(&still, &mut opt, &mut rng).unwrap();
            assert_eq!(step.report.amas_on, 0.0);
        }
        (before, state(&opt))
    };
    let (before, after) = run(true);
    assert_eq!(
        before.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        after.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        "guarded: s_m, m, v before {before:?}, after {after:?}"
    );
    // Eq. 2: the regulariser's gradient β_m·σ(s_m) > 0 reaches s_m on every such batch, so
    // its first moment rises (s_m itself first coasts on the momentum of the moving batch).
    let (before, after) = run(false);
    assert!(
        after[0] != before[0],
        "eq. 2 moves s_m: {before:?} → {after:?}"
    );
    assert!(
        after[1] > before[1],
        "eq. 2: positive gradients: {before:?} → {after:?}"
    );
}

#[test]
fn train_step_changes_parameters_and_reports_every_term() {
    let vs = nn::VarStore::new(Device::Cpu);
    let (cfg, wm, mut opt) = tiny_trainable(&vs);
    let batch = random_batch(&cfg, 2, 4, 3);
    let before = wm.rssm.config().deter;
    let s0 = vs.variables()["wm.harmonizers.o"].double_value(&[]);
    let step = wm.train_step(&batch, &mut opt, &mut Rng::new(0)).unwrap();
    assert_eq!(before, 64);
    assert!(step.grad_norm > 0.0 && step.grad_norm.is_finite());
    assert_eq!(step.starts.deter.size(), vec![8, 64]);
    let s1 = vs.variables()["wm.harmonizers.o"].double_value(&[]);
    assert!(s1 != s0, "the video harmonizer must train");
    let t = step.report.terms;
    for v in [t.video, t.motion, t.reward, t.cont, t.dyn_, t.rep] {
        assert!(v.is_finite() && v >= 0.0, "{t:?}");
    }
    // Free bits: dyn and rep are at least 1.
    assert!(t.dyn_ >= 1.0 - 1e-6 && t.rep >= 1.0 - 1e-6);
}
