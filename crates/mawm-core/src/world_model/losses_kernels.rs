//! The fused loss kernels (crate `mawm-kernels`) against this module's compositions: the same
//! values and gradients, on random inputs and at the edges.

mod focal_loss {
    use mawm_kernels::{cpu_supported, kernels_missing, motion_loss, motion_loss_applies};
    use tch::{Device, Kind, Tensor};

    #[test]
    fn fused_motion_loss_equals_the_composition_with_gradients() {
        if kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        // The default (α 0.15, γ 4), γ = 0 (plain weighted BCE), γ = 1, a fractional γ, and
        // logits from near zero to ±30 (where e^{−|x|} underflows 1 + e).
        for (b, t, h, w, alpha, gamma, spread) in [
            (2, 3, 8, 8, 0.15, 4.0, 3.0),
            (1, 2, 5, 7, 0.5, 0.0, 3.0),
            (2, 2, 6, 6, 0.25, 1.0, 1.0),
            (2, 1, 9, 4, 0.15, 2.5, 5.0),
            (3, 1, 64, 64, 0.15, 4.0, 30.0),
        ] {
            let logits0 = Tensor::randn([b, t, h, w], opts) * spread;
            let mask = Tensor::rand([b, t, h, w], opts)
                .gt(0.7)
                .to_kind(Kind::Float);
            let gate = Tensor::rand([b, t], opts).gt(0.3).to_kind(Kind::Float);
            let up = Tensor::randn([b, t], opts);
            let run = |op: &dyn Fn(&Tensor) -> Tensor| {
                let x = logits0.detach().set_requires_grad(true);
                let l = op(&x);
                let g = Tensor::run_backward(&[(&l * &up).sum(Kind::Float)], &[&x], false, false);
                (l.detach(), g[0].shallow_clone())
            };
            let (la, ga) = run(&|x| motion_loss(x, &mask, &gate, alpha, gamma).expect("applies"));
            let (lb, gb) =
                run(&|x| crate::world_model::losses::motion_loss(x, &mask, &gate, alpha, gamma));
            let what = format!("({b}, {t}, {h}, {w}), α {alpha}, γ {gamma}, spread {spread}");
            assert!(
                la.allclose(&lb, 1e-4, 1e-4, false),
                "loss, {what}: {la:?} vs {lb:?}"
            );
            let gdiff = (&ga - &gb).abs().max().double_value(&[]);
            assert!(
                ga.allclose(&gb, 1e-4, 1e-6, false),
                "gradient, {what}: max |diff| {gdiff}"
            );
        }
    }

    #[test]
    fn a_non_finite_logit_makes_its_frame_non_finite() {
        if kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        let mask = Tensor::rand([1, 3, 4, 4], opts)
            .gt(0.5)
            .to_kind(Kind::Float);
        let gate = Tensor::ones([1, 3], opts);
        let logits = Tensor::randn([1, 3, 4, 4], opts);
        let _ = logits.get(0).get(0).get(1).get(2).fill_(f64::NAN);
        let _ = logits.get(0).get(1).get(3).get(0).fill_(f64::INFINITY);
        let l = motion_loss(&logits, &mask, &gate, 0.15, 4.0).expect("applies");
        let finite: Vec<bool> = (0..3)
            .map(|t| l.double_value(&[0, t]).is_finite())
            .collect();
        assert_eq!(finite, [false, false, true], "{l:?}");
    }

    #[test]
    fn motion_loss_refuses_what_it_does_not_compute() {
        let opts = (Kind::Float, Device::Cpu);
        let logits = Tensor::randn([2, 3, 4, 4], opts);
        let mask = Tensor::zeros([2, 3, 4, 4], opts);
        let gate = Tensor::ones([2, 3], opts);
        assert_eq!(
            motion_loss_applies(&logits, &mask, &gate, 4.0),
            cpu_supported()
        );
        let byte_mask = mask.to_kind(Kind::Uint8);
        assert!(
            motion_loss(&logits, &byte_mask, &gate, 0.15, 4.0).is_none(),
            "u8 mask"
        );
        assert!(motion_loss(&logits, &mask.narrow(3, 0, 2), &gate, 0.15, 4.0).is_none());
        assert!(
            motion_loss(&logits, &mask, &gate, 0.15, -1.0).is_none(),
            "γ < 0"
        );
        let learnt_gate = gate.set_requires_grad(true);
        assert!(motion_loss(&logits, &mask, &learnt_gate, 0.15, 4.0).is_none());
    }
}

mod video_loss {
    use mawm_kernels::{cpu_supported, kernels_missing, video_loss, video_loss_applies};
    use tch::{Device, Kind, Tensor};

    /// The kernel's loss and gradient against the composition's on `pred0` (NaN where either
    /// has one must be NaN in both).
    fn compare(
        pred0: &Tensor,
        frames: &Tensor,
        mask: &Tensor,
        gate: &Tensor,
        omega: f64,
        what: &str,
    ) {
        let up = Tensor::randn(gate.size(), (Kind::Float, Device::Cpu));
        let run = |op: &dyn Fn(&Tensor) -> Tensor| {
            let pred = pred0.detach().set_requires_grad(true);
            let l = op(&pred);
            let g = Tensor::run_backward(&[(&l * &up).sum(Kind::Float)], &[&pred], false, false);
            (l.detach(), g[0].shallow_clone())
        };
        let (la, ga) = run(&|p| video_loss(p, frames, mask, gate, omega).expect("applies"));
        let target = frames.to_kind(Kind::Float) / 255.0;
        let (lb, gb) =
            run(&|p| crate::world_model::losses::video_loss(p, &target, mask, gate, omega));
        assert!(
            la.allclose(&lb, 1e-4, 1e-4, true),
            "loss, {what}: {la:?} vs {lb:?}"
        );
        assert!(ga.allclose(&gb, 1e-5, 1e-5, true), "gradient, {what}");
    }

    #[test]
    fn fused_video_loss_equals_the_composition_with_gradients() {
        if kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        for (b, t, c, h, w, omega) in [
            (2, 3, 3, 8, 8, 0.9),
            (1, 2, 1, 5, 7, 0.3),
            (3, 1, 3, 64, 64, 1.0),
        ] {
            let pred = Tensor::rand([b, t, c, h, w], opts);
            let frames = Tensor::randint(256, [b, t, c, h, w], (Kind::Uint8, Device::Cpu));
            let mask = Tensor::rand([b, t, h, w], opts)
                .gt(0.7)
                .to_kind(Kind::Float);
            let gate = Tensor::rand([b, t], opts).gt(0.3).to_kind(Kind::Float);
            compare(
                &pred,
                &frames,
                &mask,
                &gate,
                omega,
                &format!("({b}, {t}, {c}, {h}, {w}), ω {omega}"),
            );
        }
    }

    #[test]
    fn fused_video_loss_on_empty_and_full_masks_and_non_finite_predictions() {
        if kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        let (b, t, c, h, w) = (2, 3, 3, 9, 7);
        let frames = Tensor::randint(256, [b, t, c, h, w], (Kind::Uint8, Device::Cpu));
        let gate = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 1.0, 1.0, 0.0]).view([b, t]);
        let pred = Tensor::rand([b, t, c, h, w], opts);
        for omega in [0.0, 0.5, 1.0] {
            for (fill, name) in [(0.0, "0"), (1.0, "1")] {
                let mask = Tensor::full([b, t, h, w], fill, opts);
                compare(
                    &pred,
                    &frames,
                    &mask,
                    &gate,
                    omega,
                    &format!("mask all {name}, ω {omega}"),
                );
            }
        }
        let mask = Tensor::rand([b, t, h, w], opts)
            .gt(0.6)
            .to_kind(Kind::Float);
        for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            let p = pred.copy();
            let _ = p.get(0).get(2).get(1).get(4).get(3).fill_(bad);
            let _ = p.get(1).get(1).get(0).get(0).get(0).fill_(bad);
            compare(
                &p,
                &frames,
                &mask,
                &gate,
                0.5,
                &format!("{bad} in two frames"),
            );
        }
    }

    #[test]
    fn video_loss_refuses_what_it_does_not_compute() {
        let opts = (Kind::Float, Device::Cpu);
        let pred = Tensor::rand([2, 3, 3, 4, 4], opts);
        let frames = Tensor::zeros([2, 3, 3, 4, 4], (Kind::Uint8, Device::Cpu));
        let mask = Tensor::zeros([2, 3, 4, 4], opts);
        let gate = Tensor::ones([2, 3], opts);
        assert_eq!(
            video_loss_applies(&pred, &frames, &mask, &gate),
            cpu_supported()
        );
        let float_frames = frames.to_kind(Kind::Float);
        assert!(
            video_loss(&pred, &float_frames, &mask, &gate, 0.9).is_none(),
            "float frames"
        );
        assert!(video_loss(&pred, &frames, &mask.narrow(3, 0, 2), &gate, 0.9).is_none());
        let learnt_gate = gate.set_requires_grad(true);
        assert!(video_loss(&pred, &frames, &mask, &learnt_gate, 0.9).is_none());
    }
}
