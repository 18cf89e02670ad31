//! Issue 14: the deployable policy (loaded, exported, or copied from the agent in memory) acts
//! exactly as the trained agent does.

use mawm_core::agent::policy;
use mawm_core::agent::policy::Policy;
use mawm_core::checkpoint;
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::env::frame_tensor;
use mawm_core::env::motion::FrameDiff;
use mawm_core::env::synthetic::DotEnv;
use mawm_core::env::synthetic::DotKind;
use mawm_core::env::Env;
use mawm_core::env::FRAME_BYTES;
use mawm_core::internals::Rng;
use mawm_core::trainer::recorder::NullRecorder;
use mawm_core::trainer::Trainer;
use std::path::Path;
use tch::Device;

fn cfg() -> Config {
    let mut c = Config::preset(Preset::Tiny);
    c.train.steps = 40;
    c.train.batch_size = 2;
    c.train.batch_length = 8;
    c.train.prefill = 20;
    c.train.pretrain = 3;
    c.train.eval_every = 0;
    c.train.image_clip = 0;
    c
}

#[test]
fn a_loaded_or_exported_policy_acts_like_the_trained_agent() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("checkpoint");
    for kind in [DotKind::Dot, DotKind::DotContinuous] {
        let mut t = Trainer::new(
            cfg(),
            Box::new(DotEnv::new(kind, 1)),
            Box::new(FrameDiff::new(10)),
            Device::Cpu,
        )
        .unwrap();
        t.run(&mut NullRecorder, Some(&ck), &|| false, &mut |_| {})
            .unwrap();
        let exported = dir.path().join(format!("policy-{}", kind.id()));
        assert!(policy::export(&ck, &exported).unwrap() > 10);
        // Frames of two episodes.
        let mut env = DotEnv::new(kind, 5);
        let mut frames = vec![(env.reset(Some(1)).unwrap(), true)];
        for _ in 0..12 {
            let s = env
                .step(&mawm_core::env::Action::from_vec(
                    &vec![0.0; t.agent().action_space().dim() as usize],
                    t.agent().action_space(),
                ))
                .unwrap();
            frames.push((s.frame, false));
        }
        frames.push((env.reset(Some(2)).unwrap(), true));
        for explore in [false, true] {
            // The trainer's agent, by hand.
            let mut rng = Rng::new(7);
            let mut carry = None;
            let mut want = Vec::new();
            for (f, first) in &frames {
                let (a, c) = t.agent().act(
                    &frame_tensor(f),
                    &[*first],
                    carry.as_ref(),
                    explore,
                    &mut rng,
                );
                carry = Some(c);
                want.push(Vec::<f32>::try_from(a.squeeze_dim(0)).unwrap());
            }
            let in_memory = Path::new("(in memory)");
            for source in [ck.as_path(), exported.as_path(), in_memory] {
                let p = if source == in_memory {
                    Policy::from_agent(t.config(), t.agent()).unwrap()
                } else {
                    Policy::load(source, Device::Cpu).unwrap()
                };
                let mut p = if explore {
                    p.sampled(7)
                } else {
                    p.with_seed(7)
                };
                let got: Vec<Vec<f32>> = frames
                    .iter()
                    .map(|(f, first)| {
                        if *first {
                            p.reset();
                        }
                        p.act(f).unwrap().to_vec(t.agent().action_space())
                    })
                    .collect();
                assert_eq!(
                    got,
                    want,
                    "{kind:?}, explore {explore}, from {}",
                    source.display()
                );
            }
        }
        // An agent with other sizes than the configuration is an error naming the variable.
        let mut other = cfg();
        other.wm.rssm.deter = 32;
        let e = Policy::from_agent(&other, t.agent())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("the agent has") && e.contains("the configuration gives"),
            "{e}"
        );
        // A frame of the wrong size is an error naming it.
        let mut p = Policy::load(&exported, Device::Cpu).unwrap();
        let e = p.act(&vec![0u8; FRAME_BYTES - 3]).unwrap_err().to_string();
        assert!(e.contains("12285 bytes"), "{e}");
        std::fs::remove_dir_all(&ck).unwrap();
        // The exported directory holds only what acting reads.
        let (_, m, _) = checkpoint::open(&exported, Device::Cpu).unwrap();
        assert!(
            m.tensors.iter().all(|n| n.starts_with("params/wm/encoder/")
                || n.starts_with("params/wm/rssm/")
                || n.starts_with("params/actor/")),
            "{:?}",
            m.tensors
        );
    }
}
