use super::*;
use crate::cmd::parse_flags;

fn plan(args: &[&str]) -> Result<BenchPlan> {
    resolve(&parse_flags::<BenchArgs>(args)?)
}

#[test]
fn update_takes_the_preset_mode_and_rounds() {
    let p = plan(&[
        "update",
        "--preset",
        "small",
        "--mode",
        "dreamerv3",
        "--rounds",
        "3",
        "--threads",
        "1",
    ])
    .unwrap();
    assert_eq!(p.threads, Some(1));
    assert_eq!(p.device, tch::Device::Cpu);
    let Job::Update(u) = p.job else {
        panic!("not an update benchmark: {:?}", p.job)
    };
    assert_eq!(u.preset, "small");
    assert_eq!(u.mode, mawm_core::config::Mode::Dreamerv3);
    assert_eq!(u.rounds, 3);
    assert_eq!(u.cfg.train.eval_every, 0);
}

#[test]
fn a_run_benchmark_gets_the_steps_and_no_evaluation() {
    let p = plan(&["logging", "--steps", "600", "--set", "train.seed=7"]).unwrap();
    let Job::Logging { cfg, env } = p.job else {
        panic!("not the logging benchmark: {:?}", p.job)
    };
    assert_eq!(env, "dot");
    assert_eq!(
        (cfg.train.steps, cfg.train.eval_every, cfg.train.seed),
        (600, 0, 7)
    );
    let mut expected = Config::preset(Preset::Tiny);
    expected.train.steps = 600;
    expected.train.eval_every = 0;
    expected.train.seed = 7;
    assert_eq!(cfg, expected);
}

#[test]
fn impossible_settings_are_refused_before_anything_runs() {
    for (args, says) in [
        (&["update", "--threads", "0"][..], "--threads"),
        (&["update", "--rounds", "0"][..], "--rounds"),
        (&["checkpoint", "--stored", "0"][..], "--stored"),
        (
            &["memory", "--env", "no-such-env"][..],
            "unknown environment",
        ),
        (&["update", "--device", "tpu"][..], "--device"),
        (&["update", "--without", "deconv"][..], "deconv-out"),
        (&["paths", "--paths", "deconv"][..], "deconv-out"),
        (&["paths", "--without", "deconv-out"][..], "--paths"),
        (&["update", "--paths", "deconv-out"][..], "--without"),
    ] {
        let e = plan(args).unwrap_err();
        assert!(format!("{e:#}").contains(says), "{args:?}: {e:#}");
    }
}

#[test]
fn without_names_the_speed_paths_to_switch_off() {
    let p = plan(&["update", "--without", "deconv-out,one-hot-draw"]).unwrap();
    assert_eq!(p.without, vec![SpeedPath::DeconvOut, SpeedPath::OneHotDraw]);
    assert!(plan(&["update"]).unwrap().without.is_empty());
}

#[test]
fn paths_measures_every_path_unless_told_which() {
    let Job::Paths(_, all) = plan(&["paths"]).unwrap().job else {
        panic!("not the paths benchmark")
    };
    assert_eq!(all, SpeedPath::ALL.to_vec());
    let p = plan(&[
        "paths",
        "--paths",
        "focal-loss,one-hot-draw",
        "--rounds",
        "4",
    ])
    .unwrap();
    let Job::Paths(u, some) = p.job else {
        panic!("not the paths benchmark: {:?}", p.job)
    };
    assert_eq!(some, vec![SpeedPath::FocalLoss, SpeedPath::OneHotDraw]);
    assert_eq!(u.rounds, 4);
}
