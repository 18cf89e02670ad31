//! On a GPU, sampling noise is hashed on the device instead of drawn on the host
//! (`rng::Rng::noise`). No GPU is needed to check that path: `with_hashed_noise` selects it on
//! the CPU. Same seed → same run, and a resumed run continues exactly, as with host noise.

use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::env::motion::Mog2;
use mawm_core::env::motion::Mog2Config;
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::internals::with_hashed_noise;
use mawm_core::trainer::recorder::MemoryRecorder;
use mawm_core::trainer::Trainer;
use tch::Device;

fn tiny(steps: u64) -> Config {
    let mut c = Config::preset(Preset::Tiny);
    c.train.steps = steps;
    c.train.batch_size = 2;
    c.train.batch_length = 8;
    c.train.prefill = 20;
    c.train.pretrain = 5;
    c.train.eval_every = 0;
    c.train.log_every = 1;
    c.train.image_clip = 0;
    c.train.checkpoint_every = 0;
    c
}

fn losses(rec: &MemoryRecorder) -> Vec<(u64, f64)> {
    let mut v = rec.series("train/world_model", "loss");
    v.dedup_by_key(|(s, _)| *s);
    v
}

#[test]
fn hashed_noise_runs_are_reproducible_and_resume_exactly() {
    let hashed = with_hashed_noise(|| {
        let env = || Box::new(DotEnv::new(DotKind::Dot, 4));
        let masker = || Box::new(Mog2::new(Mog2Config::default()));
        let run = |steps: u64| {
            let mut rec = MemoryRecorder::default();
            let mut t = Trainer::new(tiny(steps), env(), masker(), Device::Cpu).unwrap();
            t.run(&mut rec, None, &|| false, &mut |_| {}).unwrap();
            losses(&rec)
        };
        let (a, b) = (run(45), run(45));
        assert!(a.len() >= 20, "{}", a.len());
        assert_eq!(a, b, "same seed, same hashed noise, same losses");

        let dir = tempfile::tempdir().unwrap();
        let ck = dir.path().join("ckpt");
        let mut split = MemoryRecorder::default();
        let mut t = Trainer::new(tiny(30), env(), masker(), Device::Cpu).unwrap();
        t.run(&mut split, Some(&ck), &|| false, &mut |_| {})
            .unwrap();
        drop(t);
        let mut t = Trainer::resume(&ck, env(), masker(), Device::Cpu, Some(45)).unwrap();
        t.run(&mut split, None, &|| false, &mut |_| {}).unwrap();
        let keep = |v: Vec<(u64, f64)>| v.into_iter().filter(|(s, _)| *s >= 21).collect::<Vec<_>>();
        assert_eq!(
            keep(losses(&split)),
            keep(a.clone()),
            "resume continues exactly"
        );
        a
    });
    // And the host-noise run of the same seed is a different (equally valid) run.
    let mut rec = MemoryRecorder::default();
    let mut t = Trainer::new(
        tiny(45),
        Box::new(DotEnv::new(DotKind::Dot, 4)),
        Box::new(Mog2::new(Mog2Config::default())),
        Device::Cpu,
    )
    .unwrap();
    t.run(&mut rec, None, &|| false, &mut |_| {}).unwrap();
    let host = losses(&rec);
    assert_eq!(host.len(), hashed.len());
    assert_ne!(
        host, hashed,
        "the hashed path must really draw other numbers"
    );
}
