use super::*;
use std::collections::HashMap;
use tch::{nn, Device};

fn close(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() < tol, "{a} vs {b}");
}

/// Two AdamW steps on f(w) = ½·Σ c_i w_i², worked out by hand (lr 0.1, β 0.9/0.999,
/// ε 1e-8, wd 0.1). With w = (1, −2), c = (1, 3): g₁ = (1, −6).
/// Step 1: decay w ← w·(1 − 0.01) = (0.99, −1.98); m̂ = g, v̂ = g² → update = lr·sign(g)
///   ⇒ w = (0.89, −1.88).
/// Step 2: g₂ = (0.89, −5.64); m = 0.9·0.1·g₁ + 0.1·g₂ = (0.179, −1.104); bias 0.19 →
///   m̂ = (0.942105, −5.810526); v = 0.999·0.001·g₁² + 0.001·g₂² = (0.0017911, 0.0677736);
///   bias 0.001999 → v̂ = (0.895998, 33.903752), √ = (0.946572, 5.822693);
///   w ← w·0.99 − 0.1·m̂/√v̂ = (0.881100 − 0.099528, −1.861200 + 0.099791)
///   = (0.781572, −1.761409).
#[test]
fn two_steps_by_hand() {
    let vs = nn::VarStore::new(Device::Cpu);
    let w = vs
        .root()
        .var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0]));
    let c = Tensor::from_slice(&[1.0f32, 3.0]);
    let cfg = OptimConfig {
        lr: 0.1,
        weight_decay: 0.1,
        clip: None,
        ..OptimConfig::default()
    };
    let mut opt = AdamW::new(&vs, cfg);
    for _ in 0..2 {
        let loss = (&c * w.square()).sum(Kind::Float) * 0.5;
        opt.backward_step(&loss);
    }
    close(w.double_value(&[0]), 0.781572, 2e-6);
    close(w.double_value(&[1]), -1.761409, 2e-6);
    assert_eq!(opt.steps(), 2);
}

#[test]
fn clipping_scales_to_the_global_norm() {
    let vs = nn::VarStore::new(Device::Cpu);
    let a = vs.root().var_copy("a", &Tensor::from_slice(&[0.0f32, 0.0]));
    let b = vs.root().var_copy("b", &Tensor::from_slice(&[0.0f32]));
    let mut opt = AdamW::new(
        &vs,
        OptimConfig {
            clip: Some(1.0),
            weight_decay: 0.0,
            ..OptimConfig::default()
        },
    );
    // Gradients (3, 0) and (4): global norm 5, clipped to (0.6, 0) and (0.8).
    let loss =
        (&a * Tensor::from_slice(&[3.0f32, 0.0])).sum(Kind::Float) + (&b * 4.0).sum(Kind::Float);
    let stats = opt.backward_step(&loss);
    close(stats.grad_norm.double_value(&[]), 5.0, 1e-6);
    // The reported gradients are the unclipped ones; the first moment m = (1 − β1)·g_clipped.
    let grads: HashMap<String, Tensor> = opt.last_grads().into_iter().collect();
    close(grads["a"].double_value(&[0]), 3.0, 1e-6);
    let st: HashMap<String, Tensor> = opt.state_tensors().into_iter().collect();
    close(st["m/a"].double_value(&[0]), 0.1 * 0.6, 1e-6);
    close(st["m/b"].double_value(&[0]), 0.1 * 0.8, 1e-6);
    assert!(!a.grad().defined() || a.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0);
}

/// The per-parameter AdamW loop this crate used before the flat optimiser (clipping by the
/// global norm computed in f64, then p ← p·(1 − lr·wd) − lr·m̂/(√v̂ + ε)); the flat one must
/// follow it up to float rounding.
fn reference_steps(
    params: &[Tensor],
    grads_of: &dyn Fn(&[Tensor]) -> Vec<Tensor>,
    cfg: OptimConfig,
    steps: usize,
) -> Vec<Tensor> {
    let p: Vec<Tensor> = params.iter().map(|t| t.detach().copy()).collect();
    let mut m: Vec<Tensor> = p.iter().map(|t| t.zeros_like()).collect();
    let mut v: Vec<Tensor> = p.iter().map(|t| t.zeros_like()).collect();
    for step in 1..=steps {
        let mut g = grads_of(&p);
        let norm = g
            .iter()
            .map(|g| g.square().sum(Kind::Double).double_value(&[]))
            .sum::<f64>()
            .sqrt();
        if let Some(c) = cfg.clip {
            let coef = c / (norm + 1e-6);
            if coef < 1.0 {
                g = g.iter().map(|g| g * coef).collect();
            }
        }
        let bc1 = 1.0 - cfg.beta1.powi(step as i32);
        let bc2 = 1.0 - cfg.beta2.powi(step as i32);
        for i in 0..p.len() {
            let mut pi = p[i].shallow_clone();
            let _ = pi.g_mul_scalar_(1.0 - cfg.lr * cfg.weight_decay);
            m[i] = &m[i] * cfg.beta1 + &g[i] * (1.0 - cfg.beta1);
            v[i] = &v[i] * cfg.beta2 + g[i].square() * (1.0 - cfg.beta2);
            let update = (&m[i] / bc1) / ((&v[i] / bc2).sqrt() + cfg.eps) * cfg.lr;
            let _ = pi.g_sub_(&update);
        }
    }
    p
}

/// Variables `p0`, `p1`, … of `vs`, copies of `init`.
fn vars_from(vs: &nn::VarStore, init: &[Tensor]) -> Vec<Tensor> {
    init.iter()
        .enumerate()
        .map(|(i, t)| vs.root().var_copy(&format!("p{i}"), t))
        .collect()
}

#[test]
fn flat_optimiser_matches_the_per_parameter_reference() {
    // Three parameters of different shapes, a quadratic loss with random curvature, five
    // steps, clipping active on the first steps.
    let shapes: [&[i64]; 3] = [&[4, 3], &[7], &[2, 2, 2]];
    let init: Vec<Tensor> = shapes
        .iter()
        .map(|s| Tensor::randn(*s, (Kind::Float, Device::Cpu)))
        .collect();
    let curv: Vec<Tensor> = shapes
        .iter()
        .map(|s| Tensor::rand(*s, (Kind::Float, Device::Cpu)) * 20.0)
        .collect();
    let cfg = OptimConfig {
        lr: 0.01,
        weight_decay: 0.1,
        clip: Some(5.0),
        ..OptimConfig::default()
    };
    let loss_of = |p: &[Tensor]| -> Tensor {
        p.iter()
            .zip(&curv)
            .map(|(p, c)| (c * p.square()).sum(Kind::Float))
            .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |a, b| a + b)
    };
    let grads_of =
        |p: &[Tensor]| -> Vec<Tensor> { p.iter().zip(&curv).map(|(p, c)| c * p * 2.0).collect() };
    let want = reference_steps(&init, &grads_of, cfg, 5);
    let vs = nn::VarStore::new(Device::Cpu);
    let vars = vars_from(&vs, &init);
    let mut opt = AdamW::new(&vs, cfg);
    let mut first_norm = 0.0;
    for k in 0..5 {
        let s = opt.backward_step(&loss_of(&vars));
        if k == 0 {
            first_norm = s.grad_norm.double_value(&[]);
        }
    }
    assert!(first_norm > 5.0, "clipping must be exercised: {first_norm}");
    for (got, want) in vars.iter().zip(&want) {
        assert!(got.allclose(want, 1e-5, 1e-6, false), "{got:?} vs {want:?}");
    }
}

#[test]
fn the_in_place_step_equals_the_guarded_step_bit_for_bit() {
    // Parameters large enough that the element-wise kernels split them over threads, with
    // lengths that leave vector remainders; a learning-rate multiplier on one; steps with and
    // without clipping, and a non-finite one.
    let shapes: [&[i64]; 4] = [&[301, 257], &[70_001], &[3, 5, 7], &[1]];
    let cfg = OptimConfig {
        lr: 3e-3,
        weight_decay: 0.01,
        clip: Some(400.0),
        ..OptimConfig::default()
    };
    let init: Vec<Tensor> = shapes
        .iter()
        .map(|s| Tensor::randn(*s, (Kind::Float, Device::Cpu)))
        .collect();
    let grads: Vec<Vec<Tensor>> = (0..6)
        .map(|k| {
            shapes
                .iter()
                .map(|s| {
                    // Steps 0 and 3 have a norm far above the clip, the rest below it; step 4
                    // is not finite.
                    let scale = if k == 0 || k == 3 { 10.0 } else { 0.5 };
                    let g = Tensor::randn(*s, (Kind::Float, Device::Cpu)) * scale;
                    if k == 4 {
                        let _ = g.view([-1]).narrow(0, 0, 1).fill_(f64::NAN);
                    }
                    g
                })
                .collect()
        })
        .collect();
    let run = |in_place: bool| -> (Vec<Tensor>, Vec<(String, Tensor)>, Vec<f64>) {
        let vs = nn::VarStore::new(Device::Cpu);
        let vars = vars_from(&vs, &init);
        let mut opt = AdamW::new(&vs, cfg);
        opt.in_place = in_place;
        assert_eq!(opt.scale_lr("p1", 0.25), 1);
        let mut norms = Vec::new();
        for g in &grads {
            let flat = opt.flat_from(g);
            let s = opt.step_with(flat, &Tensor::from(true));
            norms.push(s.grad_norm.double_value(&[]));
            assert_eq!(
                bool::try_from(&s.finite).unwrap(),
                norms.last().unwrap().is_finite()
            );
        }
        (vars, opt.state_tensors(), norms)
    };
    let (p_new, st_new, n_new) = run(true);
    let (p_old, st_old, n_old) = run(false);
    assert!(
        n_new[0] > 400.0 && n_new[3] > 400.0 && n_new[1] < 400.0,
        "{n_new:?}"
    );
    assert!(n_new[4].is_nan());
    assert_eq!(
        n_new.iter().map(|n| n.to_bits()).collect::<Vec<_>>(),
        n_old.iter().map(|n| n.to_bits()).collect::<Vec<_>>()
    );
    for (i, (a, b)) in p_new.iter().zip(&p_old).enumerate() {
        assert!(a.equal(b), "parameter {i} differs");
        assert!(!a.equal(&init[i]), "parameter {i} did not move");
    }
    for ((k, a), (_, b)) in st_new.iter().zip(&st_old) {
        assert!(a.equal(b), "{k} differs");
    }
}

#[test]
fn a_non_finite_step_changes_nothing() {
    let vs = nn::VarStore::new(Device::Cpu);
    let w = vs
        .root()
        .var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0]));
    let mut opt = AdamW::new(&vs, OptimConfig::default());
    opt.backward_step(&w.square().sum(Kind::Float));
    let before: HashMap<String, Tensor> = opt
        .state_tensors()
        .into_iter()
        .map(|(k, t)| (k, t.copy()))
        .collect();
    let w_before = w.copy();
    // log of a negative number: NaN loss and NaN gradient.
    let stats = opt.backward_step(&(w.log().sum(Kind::Float)));
    assert!(!bool::try_from(&stats.finite).unwrap());
    assert!(w.equal(&w_before));
    // The step is counted until the caller, having read `finite`, takes it back.
    assert_eq!(opt.steps(), 2);
    opt.uncount_step();
    for (k, t) in opt.state_tensors() {
        assert!(t.equal(&before[&k]), "{k} changed");
    }
}

#[test]
fn a_scaled_learning_rate_scales_the_step() {
    // Adam's first step is lr·sign(g): a parameter at 0.1× moves a tenth as far.
    let vs = nn::VarStore::new(Device::Cpu);
    let a = (vs.root() / "enc").var_copy("a", &Tensor::from_slice(&[1.0f32]));
    let b = (vs.root() / "enc").var_copy("b", &Tensor::from_slice(&[1.0f32]));
    let cfg = OptimConfig {
        lr: 0.01,
        weight_decay: 0.0,
        ..OptimConfig::default()
    };
    let mut opt = AdamW::new(&vs, cfg);
    assert_eq!(opt.scale_lr("enc.b", 0.1), 1);
    opt.backward_step(&(&a + &b).sum(Kind::Float));
    close(a.double_value(&[0]), 1.0 - 0.01, 1e-6);
    close(b.double_value(&[0]), 1.0 - 0.001, 1e-6);
    assert_eq!(opt.scale_lr("nothing", 2.0), 0);
}

#[test]
fn parameters_without_a_gradient_are_left_alone() {
    let vs = nn::VarStore::new(Device::Cpu);
    let a = vs.root().var_copy("a", &Tensor::from_slice(&[1.0f32]));
    let b = vs.root().var_copy("b", &Tensor::from_slice(&[2.0f32]));
    let mut opt = AdamW::new(&vs, OptimConfig::default());
    opt.backward_step(&(&a * 3.0).sum(Kind::Float));
    assert_eq!(b.double_value(&[0]), 2.0, "no weight decay either");
    assert!(a.double_value(&[0]) < 1.0);
    let st: HashMap<String, Tensor> = opt.state_tensors().into_iter().collect();
    assert_eq!(st["m/b"].double_value(&[0]), 0.0);
}

#[test]
fn a_held_parameter_keeps_its_value_moments_and_decay_on_either_path() {
    // Three steps: the second holds `a` (weight decay on, so a missed factor would show), the
    // others do not; read on the CPU and kept on the device give the same bits.
    let run = |read: bool| {
        let vs = nn::VarStore::new(Device::Cpu);
        let a = vs
            .root()
            .var_copy("a", &Tensor::from_slice(&[1.0f32, -0.5]));
        let b = vs.root().var_copy("b", &Tensor::from_slice(&[2.0f32]));
        let cfg = OptimConfig {
            weight_decay: 0.1,
            ..OptimConfig::default()
        };
        let mut opt = AdamW::new(&vs, cfg);
        opt.read_holds = read;
        let loss =
            || (&a * &a).sum(Kind::Float) * 3.0 + (&b * &a.sum(Kind::Float)).sum(Kind::Float);
        let snapshot = |opt: &AdamW| -> Vec<u32> {
            let mut v: Vec<f32> = Vec::try_from(&a).unwrap();
            v.extend(Vec::<f32>::try_from(&b).unwrap());
            for (_, t) in opt.state_tensors() {
                if t.kind() == Kind::Float {
                    v.extend(Vec::<f32>::try_from(t.flatten(0, -1)).unwrap());
                }
            }
            v.into_iter().map(f32::to_bits).collect()
        };
        opt.backward_step(&loss());
        // Copies: the state tensors are views of the optimiser's flat buffers.
        let st0: HashMap<String, Tensor> = opt
            .state_tensors()
            .into_iter()
            .map(|(k, t)| (k, t.copy()))
            .collect();
        let (a0, m0) = (
            Vec::<f32>::try_from(&a).unwrap(),
            Vec::<f32>::try_from(&st0["m/a"]).unwrap(),
        );
        assert!(opt.hold_next(&a, &Tensor::from(true)));
        opt.backward_step(&loss());
        let st1: HashMap<String, Tensor> = opt.state_tensors().into_iter().collect();
        assert_eq!(Vec::<f32>::try_from(&a).unwrap(), a0, "held: value");
        assert_eq!(
            Vec::<f32>::try_from(&st1["m/a"]).unwrap(),
            m0,
            "held: first moment"
        );
        assert_ne!(
            st1["m/b"].double_value(&[0]),
            st0["m/b"].double_value(&[0]),
            "b trains on"
        );
        // A hold whose condition is false changes nothing.
        assert!(opt.hold_next(&a, &Tensor::from(false)));
        opt.backward_step(&loss());
        assert_ne!(Vec::<f32>::try_from(&a).unwrap(), a0);
        assert!(
            !opt.hold_next(&Tensor::from(1.0f32), &Tensor::from(true)),
            "not a parameter"
        );
        snapshot(&opt)
    };
    assert_eq!(run(true), run(false));
}

#[test]
fn state_round_trip_continues_identically() {
    let run = |split: bool| -> Vec<f32> {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs
            .root()
            .var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0, 0.5]));
        let mut opt = AdamW::new(
            &vs,
            OptimConfig {
                lr: 0.05,
                ..OptimConfig::default()
            },
        );
        let loss_of =
            |w: &Tensor| (w.square() * Tensor::from_slice(&[1.0f32, 2.0, 3.0])).sum(Kind::Float);
        for _ in 0..3 {
            opt.backward_step(&loss_of(&w));
        }
        if !split {
            for _ in 0..3 {
                opt.backward_step(&loss_of(&w));
            }
            return Vec::try_from(&w).unwrap();
        }
        let state: HashMap<String, Tensor> = opt
            .state_tensors()
            .into_iter()
            .map(|(k, t)| (k, t.copy()))
            .collect();
        let saved_w = w.detach().copy();
        // A fresh parameter and optimiser, restored from the saved state.
        let vs2 = nn::VarStore::new(Device::Cpu);
        let w2 = vs2.root().var_copy("w", &saved_w);
        let mut opt2 = AdamW::new(
            &vs2,
            OptimConfig {
                lr: 0.05,
                ..OptimConfig::default()
            },
        );
        opt2.load_state(&Loaded::from_tensors(
            std::path::Path::new("t"),
            state.into_iter().collect(),
        ))
        .unwrap();
        assert_eq!(opt2.steps(), 3);
        for _ in 0..3 {
            opt2.backward_step(&loss_of(&w2));
        }
        Vec::try_from(&w2).unwrap()
    };
    assert_eq!(run(false), run(true));
}

#[test]
fn load_state_rejects_missing_or_misshaped() {
    let vs = nn::VarStore::new(Device::Cpu);
    let _ = vs.root().var_copy("w", &Tensor::from_slice(&[1.0f32, 2.0]));
    let mut opt = AdamW::new(&vs, OptimConfig::default());
    let load = |st: Vec<(&str, Tensor)>| {
        let st = st.into_iter().map(|(k, t)| (k.to_string(), t)).collect();
        Loaded::from_tensors(std::path::Path::new("ck/tensors.safetensors"), st)
    };
    assert!(opt.load_state(&load(vec![])).is_err());
    let err = opt
        .load_state(&load(vec![
            ("m/w", Tensor::zeros([3], (Kind::Float, Device::Cpu))),
            ("v/w", Tensor::zeros([2], (Kind::Float, Device::Cpu))),
            ("step", Tensor::from_slice(&[1i64])),
        ]))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("m/w") && err.contains("ck/tensors.safetensors"),
        "{err}"
    );
    // A step counter of the wrong kind is an error, not an abort.
    let err = opt
        .load_state(&load(vec![
            ("m/w", Tensor::zeros([2], (Kind::Float, Device::Cpu))),
            ("v/w", Tensor::zeros([2], (Kind::Float, Device::Cpu))),
            ("step", Tensor::from_slice(&[1.5f32])),
        ]))
        .unwrap_err()
        .to_string();
    assert!(err.contains("`step`") && err.contains("Int64"), "{err}");
}

#[test]
fn the_in_place_step_bumps_the_parameters_versions() {
    // A graph that saved the parameter must see the in-place change, as with the ATen ops.
    let vs = nn::VarStore::new(Device::Cpu);
    let w = vs
        .root()
        .var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0]));
    let mut opt = AdamW::new(&vs, OptimConfig::default());
    let saved = (&w * &w).sum(Kind::Float);
    let _ = opt.backward_step(&(&w * 3.0).sum(Kind::Float));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        Tensor::run_backward(&[&saved], &[&w], false, false)
    }));
    assert!(r.is_err(), "the saved parameter's change went unnoticed");
}
