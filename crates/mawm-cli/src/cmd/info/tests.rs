use super::*;
use crate::cmd::parse_flags;

fn plan(args: &[&str]) -> Result<InfoPlan> {
    resolve(&parse_flags::<InfoArgs>(args)?)
}

#[test]
fn the_default_is_the_paper_preset_for_six_actions() {
    let p = plan(&[]).unwrap();
    assert_eq!(p.preset, Preset::Paper);
    assert_eq!(p.space, ActionSpace::Discrete { n: 6 });
    assert_eq!(p.cfg, Config::preset(Preset::Paper));
    assert!(p.protocol_note.is_none() && !p.json);
}

#[test]
fn the_environment_gives_the_action_space_and_a_protocol_line() {
    let p = plan(&["--preset", "tiny", "--env", "dot", "--json"]).unwrap();
    assert_eq!(p.preset, Preset::Tiny);
    assert_eq!(p.space, registry::make("dot", 0).unwrap().action_space());
    assert!(p.protocol_note.is_some());
    assert!(p.json);
}

#[test]
fn overrides_are_applied_and_bad_ones_refused() {
    let p = plan(&["--preset", "small", "--set", "wm.loss.amas=false"]).unwrap();
    assert!(!p.cfg.wm.loss.amas);
    let e = plan(&["--set", "wm.no_such_key=1"]).unwrap_err();
    assert!(format!("{e:#}").contains("no_such_key"), "{e:#}");
    assert!(plan(&["--env", "no-such-env"]).is_err());
}

#[test]
fn the_dreamerv3_mode_shows_the_one_baseline_definition() {
    for preset in ["paper", "small", "tiny"] {
        let p = plan(&["--preset", preset, "--mode", "dreamerv3"]).unwrap();
        let mut want = Config::preset(preset.parse().unwrap());
        want.wm = want.wm.plain_dreamerv3();
        assert_eq!(p.cfg, want, "{preset}");
        assert_eq!(p.mode, mawm_core::config::Mode::Dreamerv3);
    }
    // The file and --set still layer over the mode.
    let p = plan(&["--mode", "dreamerv3", "--set", "wm.loss.motion_weight=0.25"]).unwrap();
    assert_eq!(p.cfg.wm.loss.motion_weight, 0.25);
    assert!(plan(&["--mode", "dreamer"]).is_err());
}
